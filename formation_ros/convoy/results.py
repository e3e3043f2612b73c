"""What the ``convoy`` runner prints and returns: progress lines, the RMS table, the figures
of the JSON result and the exit status."""
from __future__ import annotations

import math
import os
import time

import numpy as np

from formation_ros.analysis.metrics import format_table, score

from . import dds, domains, verdict
from .plan import robot_nodes
from .predict import offline_prediction

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2
#: DiagnosticStatus levels by value
LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
#: the columns ``--save-series`` writes per robot
SERIES_COLUMNS = ('t', 'x', 'y', 'theta', 'ref_x', 'ref_y', 'theta_d', 'theta_hat', 'nu',
                  'omega', 'tau')


def announce(run) -> None:
    """The first lines: the convoy, its clock, its domain and where its logs go; warnings
    about the domain and the DDS profile."""
    a, plan = run.a, run.plan
    mode = (f'simulated time at {a.speed:g}x real time' if plan.sim_time
            else 'the wall clock (real time)')
    domain = os.environ['ROS_DOMAIN_ID']
    run.say(f'convoy: {len(plan.robots)} robots {plan.robots} on the {plan.trajectory}, '
            f'{a.duration:g} s on {mode}; ROS_DOMAIN_ID={domain}'
            + ('' if run.domain_given else ' (random; set it to choose)')
            + f'; logs in {run.log_dir}')
    risk = domains.unsafe_reason(int(domain)) if domain.isdigit() else None
    if risk:
        run.say(f'convoy: WARNING: {risk}')
    if (run.dds_profile is None and run.participants > dds.LOCALHOST_PEERS
            and run.procs.env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'):
        run.say(f'convoy: WARNING: {run.participants} DDS participants on LOCALHOST '
                f'discovery and a Fast DDS profile of your own: past '
                f'{dds.LOCALHOST_PEERS} they only meet if its maxInitialPeersRange '
                f'covers them (config/{dds.PROFILE})')


def progress_line(run, mon) -> str:
    """One line a second: simulated time, each robot's ‖x̃‖ and delay τ, the closest pair
    and any robot whose status is ERROR or worse."""
    t = mon.now() - mon.t_start if mon.t_start is not None else math.nan
    errs = ' '.join(f'{e * 100:5.2f}' if math.isfinite(e) else '  -  ' for e in mon.err)
    taus = ' '.join(f'{x:4.2f}' if math.isfinite(x) else ' -  ' for x in mon.tau[1:])
    bad = [f'{run.plan.robots[j]}: {m}' for j, (lvl, m) in enumerate(mon.status) if lvl >= 2]
    line = (f't={t:6.1f} s (wall {time.monotonic() - run.t_motion_wall:5.1f} s) | '
            f"|x~| cm: {errs} | tau s: {taus or '-'} | closest {mon.min_gap():.3f} m")
    if bad:
        line += ' | ' + '; '.join(bad)
    return line


def why_silent(run, mon, silent: list[str]) -> str:
    """Each silent robot's last status and the last lines of its node's log: what a user
    (or a CI log) needs to see why it never moved."""
    lines = []
    for j, r in enumerate(run.plan.robots):
        if r not in silent:
            continue
        lvl, msg = mon.status[j]
        proc = next((spec.name for _, k, spec in robot_nodes(run.plan.children) if k == j), '?')
        lines.append(f"  {r} ({proc}): last status {LEVELS.get(lvl, 'none')}: {msg}")
        log = run.procs.logs.get(proc)
        try:
            tail = log.read_text(errors='replace').splitlines()[-4:] if log else []
        except OSError:
            tail = []
        lines += [f'    | {t}' for t in tail]
    return ('\n' + '\n'.join(lines)) if lines else ''


def _metrics_rows(robots) -> list[dict]:
    return [{'name': r.name, 'rms_distance': r.rms_distance, 'rms_orientation': r.rms_orientation,
             'rms_observation': r.rms_observation} for r in robots]


def _offline_comparison(run):
    """Print the offline figures of the same set-up; its series (None if unavailable)."""
    a = run.a
    try:
        series = offline_prediction(run.plan, a).robots
        off = score(series, threshold=a.form_threshold)
        run.say('offline simulation of the same set-up (sim.single, no DDS): distance '
                + ' '.join(f'{r.rms_distance:.4f}' for r in off.robots) + ', orientation '
                + ' '.join(f'{r.rms_orientation:.4f}' for r in off.robots)
                + ', observation ' + ' '.join(f'{r.rms_observation:.4f}' for r in off.robots))
        run.result['offline'] = _metrics_rows(off.robots)
        return series
    except Exception as e:  # noqa: BLE001 - a comparison only; never fail the run on it
        run.say(f'(no offline comparison: {e})')
        return None


def _node_counts(run, mon) -> None:
    own = []
    for name, _, _ in robot_nodes(run.plan.children):
        k = mon.node_counts.get(name, {})
        own.append((name, k.get('steps', '?'), k.get('own_pose.accepted', '?')))
    if own:
        run.say("robot nodes' own counts (last 1 Hz report): steps " + ' '.join(
            x[1] for x in own) + ', own mocap samples accepted ' + ' '.join(x[2] for x in own)
            + ' of ' + ' '.join(str(len(x)) for x in mon.mocap) + ' received here')
        run.result['node_counts'] = {n: {'steps': st, 'mocap_accepted': acc}
                                     for n, st, acc in own}


def _lock_step(run, mon, t0: float, robots, period: float, offline) -> list[str]:
    """Say whether the clock ever let go of a pace stream; in lock step (every robot steps
    at every instant: not with dropouts, nor on lab streams, whose delivery gaps silence a
    robot for seconds) what broke it."""
    a, plan = run.a, run.plan
    let_go = verdict.let_go(run.procs.logs.get('sim_clock'), t0 + a.duration)
    run.result['lock_step_let_go'] = let_go
    run.say('lock step: held throughout' if not let_go else
            f'lock step: LET GO {len(let_go)} time(s), so this run is not the offline '
            'one: ' + '; '.join(let_go))
    broken: list[str] = []
    if plan.paces_monitor() and not (a.lab or a.dropout):
        broken = (verdict.stalls(let_go, plan.robots, t0)
                  + verdict.missing_steps(plan.robots, [r.t for r in robots], a.duration, period))
        if offline is not None and not (a.noise or a.latency):
            # (the offline model has no latency, and draws the noise of all robots from one
            # generator; otherwise each step is the offline one)
            left = verdict.departures(robots, offline, period)
            run.result['offline_departures'] = left
            run.say('steps against offline: ' + ('; '.join(left) or 'every one equal'))
            if left and not (a.set or a.params_file):
                broken += left      # the offline model is this run's own: drift is a defect
            elif left:
                run.say('(not failed for it: --set / --params-file may set what the offline '
                        'model does not)')
        counts = mon.node_counts
        forced = {n: k.get('lockstep_forced') for n, k in counts.items()
                  if k.get('lockstep_forced', '0') != '0'}
        if forced:      # (the nodes' last 1 Hz report: a lower bound)
            run.say('held steps run without every input of their instant: ' + ', '.join(
                f"{n} {c} (the first at {counts[n].get('lockstep_first_forced')} s)"
                for n, c in forced.items()))
        run.result['lock_step_broken'] = broken
    return broken


def _cpu(run) -> None:
    cpu = dict(run.procs.cpu)
    if cpu:
        import resource
        ru = resource.getrusage(resource.RUSAGE_SELF)
        cpu['convoy (this runner)'] = ru.ru_utime + ru.ru_stime
        run.say(f'CPU seconds: {sum(cpu.values()):.1f} in all (' + ', '.join(
            f'{n} {c:.1f}' for n, c in cpu.items()) + ')')
    run.result['cpu_s'] = cpu


def finish(run, mon, interrupted: bool) -> int:
    """The end of a run (a :class:`~.runner.Runner` and its monitor): the RMS table and the
    comparisons printed, ``run.result`` filled in; the exit status."""
    a, plan = run.a, run.plan
    if mon.t_start is None:
        raise RuntimeError('no data: the trajectory never started')
    t0 = mon.t_start
    robots = mon.series(t0, t0 + a.duration, orientation_is_true=not a.random_orientation)
    if any(r.t.size == 0 for r in robots):
        raise RuntimeError('no data from ' + ', '.join(
            plan.robots[j] for j, r in enumerate(robots) if r.t.size == 0))
    m = score(robots, threshold=a.form_threshold)
    if a.save_series:
        np.savez(a.save_series, robots=np.array(plan.robots), **{
            f'{c}_{j}': getattr(r, c) for j, r in enumerate(robots) for c in SERIES_COLUMNS})
    paper = plan.trajectory if len(plan.robots) == 3 and plan.trajectory in (
        'circle', 'lemniscate') else None
    t_end_wall = run.t_end_wall if run.t_end_wall is not None else time.monotonic()
    wall_run = t_end_wall - run.t_motion_wall
    sim_run = min(mon.now() - t0, a.duration)
    run.say('')
    run.say(f'RMS over the run ({sim_run:.1f} s simulated in {wall_run:.1f} s wall, '
            f"{sim_run / wall_run:.2f}x real time; formed = every robot's final RMS "
            f'||x~|| < {a.form_threshold:g} m):')
    run.say(format_table(m, paper))
    offline = _offline_comparison(run)
    period = float(plan.merged.get('control_period', 0.02))
    rates = [s.t.size / a.duration for s in robots]
    run.say('control steps per second: ' + ' '.join(f'{x:.1f}' for x in rates)
            + f' (nominal {1.0 / period:g})')
    _node_counts(run, mon)
    formed = all(r.final_distance < a.form_threshold for r in m.robots)
    broken = _lock_step(run, mon, t0, robots, period, offline) if plan.sim_time else []
    run.say('faults seen (status ERROR): ' + ', '.join(
        f'{plan.robots[j]} {k}' for j, k in enumerate(mon.faults)))
    _cpu(run)
    run.result['received'] = {
        name: {'mocap': len(mon.mocap[j]), 'desired_pose': len(mon.desired[j]),
               'estimated_pose': len(mon.estimated[j]), 'cmd_vel': len(mon.cmd[j]),
               'delay': len(mon.delay[j])} for j, name in enumerate(plan.robots)}
    run.result.update({
        'robots': plan.robots, 'trajectory': plan.trajectory, 'speed': a.speed,
        'sim_time': plan.sim_time, 'duration': a.duration, 't_start': t0,
        'wall_run_s': wall_run, 'sim_run_s': sim_run,
        'wall_total_s': run.wall(), 'formed': formed, 'interrupted': interrupted,
        'faults': mon.faults, 'min_spacing': m.min_spacing,
        'min_spacing_formed': m.min_spacing_formed, 'formed_time': m.formed_time,
        'initial': plan.initial,
        'rows': [{**row, 'converge_time': r.converge_time, 'final_distance': r.final_distance,
                  'samples': int(s.t.size), 'steps_per_s': rate}
                 for row, r, s, rate in zip(_metrics_rows(m.robots), m.robots, robots, rates)],
    })
    if interrupted:
        return EXIT_FAIL
    if broken:
        run.failures.append('lock step broken')
        run.say('convoy: FAILED: lock step broke, so this run is not the offline one: '
                + '; '.join(broken))
        return EXIT_FAIL
    if not formed:
        run.failures.append('convoy did not form')
        run.say('convoy: the convoy did not form (final RMS ||x~|| '
                + ', '.join(f'{r.final_distance:.4f}' for r in m.robots) + ' m)')
        return EXIT_FAIL
    run.say(f'convoy: formed; {run.wall():.1f} s wall in all')
    return EXIT_OK
