"""The batch of runs steps through the same core lines as single runs: same answers."""
import numpy as np
import pytest

from formation_ros.analysis.metrics import score
from formation_ros.core.agent import Gains
from formation_ros.core.errors import FormationError
from formation_ros.sim.batch import batch_initial, simulate_batch
from formation_ros.sim.single import SimConfig, simulate


@pytest.mark.parametrize('cfg', [SimConfig(followers=2, duration=40.0),
                                 SimConfig(trajectory='lemniscate', followers=3, duration=30.0,
                                           gains=Gains(delay_a=5.0), latency=0.03, mocap_rate=100.0)])
def test_batch_matches_single_runs(cfg):
    runs = 3        # three different initial postures in one batch (5 took 3.4 s each case)
    init = batch_initial(cfg, runs, seed=11)
    b = simulate_batch(cfg, runs, initial=init)
    for r in range(runs):
        one = SimConfig(**{**cfg.__dict__, 'initial': [tuple(p) for p in init[r]]})
        m = score(simulate(one).robots)
        for j, rm in enumerate(m.robots):
            assert b.rms_distance[j, r] == pytest.approx(rm.rms_distance, rel=1e-9, abs=1e-12)
            assert b.rms_orientation[j, r] == pytest.approx(rm.rms_orientation, rel=1e-9, abs=1e-12)
            assert b.rms_observation[j, r] == pytest.approx(rm.rms_observation, rel=1e-9, abs=1e-12)
            assert b.converge_time[j, r] == pytest.approx(rm.converge_time)
        assert b.min_spacing[r] == pytest.approx(m.min_spacing, rel=1e-9)
        assert b.formed_time[r] == pytest.approx(m.formed_time)


def test_batch_is_seeded_and_noise_differs_between_runs():
    cfg = SimConfig(followers=2, duration=20.0, mocap_noise=0.001)
    a = simulate_batch(cfg, 20, seed=3)
    b = simulate_batch(cfg, 20, seed=3)
    np.testing.assert_array_equal(a.rms_distance, b.rms_distance)
    assert len(set(np.round(a.rms_observation[0], 12))) == 20
    with pytest.raises(FormationError, match='dropout'):
        simulate_batch(SimConfig(mocap_dropout=0.1), 2)
    with pytest.raises(FormationError, match='shape'):
        simulate_batch(cfg, 2, initial=np.zeros((3, 3, 3)))
