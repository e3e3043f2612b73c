"""The shipped sample bags (bags/*): a full lock-step run, as their READMEs say (issue 11, 8).

Read with the ``mcap`` reader and its ROS 2 decoder (not our reader): every control step
of the 60 s run is there for every robot, every receive time is its header stamp within
one control period, and each README's counts and table are what ``bag.counts`` and
``report`` compute from the bag.
"""
from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path

import pytest

from formation_ros.bag.counts import bag_counts, format_counts
from formation_ros.bag.open import open_bag
from formation_ros.bag.report import report
from formation_ros.bag.report.convoy import run_origin_ns

REPO = Path(__file__).resolve().parent.parent
BAGS = {'sim_circle_3robots': 'circle', 'sim_lemniscate_3robots': 'lemniscate'}
ROBOTS = ('khepera0', 'khepera1', 'khepera2')
PERIOD_NS = 20_000_000
#: control instants in t = 0..60 s at 50 Hz, both ends included (measured: 3001 each)
STEPS = 3001
pytestmark = pytest.mark.slow      # a report of each 60 s bag


def _code_block(text: str, after: str) -> list[str]:
    """The lines of the first ``` block after the line containing ``after``."""
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if after in ln)
    start = next(k for k in range(i, len(lines)) if lines[k].startswith('```')) + 1
    end = next(k for k in range(start, len(lines)) if lines[k].startswith('```'))
    return lines[start:end]


@pytest.fixture(scope='module', params=sorted(BAGS))
def shipped(request):
    name = request.param
    folder = REPO / 'bags' / name
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: Counter[str] = Counter()
    lags: dict[str, list[int]] = defaultdict(list)
    steps: dict[str, set[int]] = defaultdict(set)
    with (folder / f'{name}.mcap').open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            header = getattr(msg, 'header', None)
            if header is None:
                continue
            st = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
            lags[channel.topic].append(message.log_time - st)
            if channel.topic.endswith('/desired_pose'):
                steps[channel.topic.split('/')[1]].add(st)
    return name, folder, counts, lags, steps


def test_every_control_step_of_the_run_is_in_the_bag(shipped):
    name, folder, counts, _, steps = shipped
    with open_bag(folder) as bag:
        origin = run_origin_ns(bag, list(ROBOTS))      # t = 0: the reference's start
    for r in ROBOTS:
        ts = sorted(t for t in steps[r] if origin <= t <= origin + 60 * 1_000_000_000)
        assert len(ts) == STEPS, (name, r, len(ts))
        # on the 50 Hz grid from t = 0, none missing
        assert ts[0] == origin and ts[-1] == origin + 60 * 1_000_000_000, (name, r)
        assert max(b - a for a, b in zip(ts, ts[1:])) <= PERIOD_NS + 1, (name, r)
        for topic in (f'/{r}/delay', f'/{r}/tracking_error', f'/{r}/estimated_pose'):
            assert counts[topic] >= STEPS, (name, topic, counts[topic])
        assert counts[f'/vrpn_mocap/{r}/pose'] >= 2 * STEPS, (name, r)  # 100 Hz mocap


def test_receive_time_is_the_header_stamp_within_one_control_period(shipped):
    name, _, _, lags, _ = shipped
    # every topic with a header: 5 per robot, /diagnostics, the reference and the path
    assert len(lags) == 5 * len(ROBOTS) + 3, sorted(lags)
    for topic, ds in lags.items():
        assert min(ds) >= -PERIOD_NS and max(ds) <= PERIOD_NS, (name, topic, min(ds), max(ds))


def test_readme_counts_and_table_are_the_bags(shipped):
    name, folder, counts, lags, _ = shipped
    readme = (folder / 'README.md').read_text()
    with open_bag(folder) as bag:
        c = bag_counts(bag, 60.0)
    # bag.counts agrees with the independent reading above
    assert c.messages == dict(counts)
    assert c.steps == {r: STEPS for r in ROBOTS}
    assert c.worst_lag == pytest.approx(max(max(abs(min(d)), max(d)) for d in lags.values()) * 1e-9)
    block = format_counts(c)
    assert block in readme, f"{name}: README counts differ from the bag's:\n{block}"
    text = report([str(folder), '--duration', '60', '--paper', BAGS[name]])
    table = text[text.index('robot '):].splitlines()
    assert _code_block(readme, '## Table') == table, (name, table)
