"""HIL: the closed loop on a CAN bus, in real time (issue 11, section 4) -- ``make hil``.

``python -m backlash_controller.hil --out results/hil`` runs the vehicle side
(:mod:`powertrain_sim.can_plant`: the plant core sending the frames of
``config/can/backlash.dbc`` from its own sensor-ECU timers) against the
in-vehicle graph ``config/graphs/can_closed_loop.yaml`` (``can_bridge`` ->
prefilters -> size and state estimators -> arbiter -> ``can_bridge`` ->
``TORQUE_REQUEST``), every one its own process (``--composed``: the six
in-vehicle nodes in one process on one executor, as a component container in
the car would run them), on the same drive as ``make demo`` (estimation drive,
seed, true and initial alpha), and writes

- ``OUT/summary.json`` -- the demo's per-manoeuvre table and totals, the
  real-time figures of Step 4 (``plant_lag_max_ms``,
  ``stale_fallback_periods``, ``cpu_cores`` per process,
  ``request_latency_p50_ms`` / ``_p99_ms``: from the ``ECS_TORQUE`` frame
  to the ``TORQUE_REQUEST`` frame answering it, both stamped by the bus),
  the bus and the bridge's frame counters, and the agreement with the
  lockstep demo (:data:`TOLERANCES`, each compared and marked);
- ``OUT/drive.png`` and the manoeuvre zooms (as ``make demo``);
- ``OUT/bus.blf`` -- every frame on the bus (python-can's BLF logger):
  ``python -m backlash_estimator.replay OUT/bus.blf --vehicle ...`` replays
  it, ``python -m can.player`` plays it onto a bus again;
- ``OUT/truth.csv``, ``OUT/ecs.csv``, ``OUT/can_plant.json`` (the vehicle
  side), ``OUT/reference/run_I/truth.csv`` and ``ecs.csv`` (each lockstep
  reference run's) and ``OUT/logs/`` (every process's log).

The bus (``--bus``):

- ``vcan``: SocketCAN ``vcan0`` (``--channel``) where it exists (a bench:
  ``sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip
  link set up vcan0``);
- ``remote``: a python-can-remote server on 127.0.0.1 serving a virtual bus
  (:class:`~backlash_common.can_remote.RemoteCanServer`, started and stopped
  here; every process is a ``remote`` client of it) -- what CI runs;
- ``auto`` (default): ``vcan`` if ``vcan0`` exists, else ``remote``.

The lockstep reference (``--reference-runs``, 3; ``--no-reference`` skips it) is the topic graph of
``make demo`` on the same drive, run first, with the actuation timing of the
vehicle side (``sim_closed_loop_ecs_hold.yaml``: a request acts from the ECS
period after the sample it answers, and the estimators take the request in
force, as over CAN; ``make demo``'s plant applies it from that sample, which in
the ROS-free loop halves the impact speed). The lockstep runs differ among
themselves (the order in which messages meet moves a tip-out), so HIL is
judged against the range the reference runs span, widened by the tolerance,
on each control metric's median per manoeuvre kind (:func:`agreement`; single
manoeuvres outside their own range are listed, not judged). ``OUT`` is written whole or not
at all. Exit code 0; 3 when a figure disagrees with the lockstep demo beyond
its tolerance (the result is written and says which); 2 on bad options; 1
when the graph failed (``OUT`` untouched, logs in ``OUT.failed-logs``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import EXIT_INVALID, bounded_int, run_main, seed_int, single_threaded_blas
from backlash_common.outdir import ResultDir, add_out_options, check_target

single_threaded_blas()
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import numpy as np  # noqa: E402

from .hil_figures import (TOLERANCES, BusMonitor, agreement, format_agreement, format_realtime,  # noqa: E402
                          realtime_figures)

__all__ = ['main', 'BusMonitor', 'TOLERANCES', 'agreement', 'choose_bus']

GRAPH = 'can_closed_loop.yaml'
#: real-time (SCHED_RR) priority of the vehicle side and the bus (the server) where chrt is permitted: above
#: the in-vehicle nodes' 50 (can_closed_loop.yaml). On a bench they are other hardware and never wait
#: for the controller's CPU; sharing this machine at normal priority, a busy moment of the nodes
#: starved the python-can-remote server and its relay fell up to 1 s behind (measured: a 12 s run
#: after 3.5 min of tests, 88 % of both cores busy), which no controller could survive.
VEHICLE_SIDE_PRIORITY = 60


def choose_bus(bus: str, channel: str) -> str:
    """The bus to use: 'vcan', 'remote' or 'virtual' (``auto``: vcan when ``channel`` exists, else remote)."""
    if bus == 'auto':
        return 'vcan' if Path(f'/sys/class/net/{channel}').exists() else 'remote'
    if bus == 'vcan' and not Path(f'/sys/class/net/{channel}').exists():
        raise ValueError(f'--bus vcan: there is no network interface {channel!r} (create it: sudo modprobe vcan '
                         f'&& sudo ip link add dev {channel} type vcan && sudo ip link set up {channel}; '
                         'or use --bus remote)')
    return bus


def _wait_ready(node, executor, runner, timeout: float, record: bool = False) -> None:
    """Spin until the graph's topics are matched (the plant must not start before the bridge listens;
    with ``record``, before the bag recorder says it is ready)."""
    from backlash_common.bag_topics import READY_TOPIC
    need = {'powertrain/engine/pulses': ('sub', 1), 'powertrain/wheel/pulses': ('sub', 1),
            'estimation/engine/angle': ('sub', 2), 'estimation/wheel/angle': ('sub', 2),
            'powertrain/engine/torque': ('pub', 1), 'control/status': ('pub', 1),
            'powertrain/torque_request': ('pub', 1), 'estimation/backlash/size': ('pub', 1),
            'estimation/powertrain/state': ('pub', 1), 'driver/pedal': ('sub', 1)}
    if record:
        need[READY_TOPIC] = ('sub', 1)
    end = time.monotonic() + timeout
    missing = list(need)
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
        gone = runner.poll()
        if gone is not None:
            raise RuntimeError(f'node {gone!r} exited while the graph was starting (code {runner.codes[gone]})')
        missing = [t for t, (kind, n) in need.items()
                   if (node.count_subscribers(t) if kind == 'sub' else node.count_publishers(t)) < n]
        if not missing:
            return
    raise RuntimeError(f'the graph did not come up within {timeout:g} s (waiting for {", ".join(missing)})')


def run_hil(args, tmp: Path, bus: str) -> dict:
    """The HIL run into ``tmp``: returns the recorder, observer, monitor, plant stats, CPU and exit code."""
    import can
    import rclpy

    from backlash_common.can_remote import RemoteCanServer
    from backlash_common.ros import drain, make_executor
    from powertrain_sim.graph import chrt_prefix, load_graph
    from powertrain_sim.procstat import CpuMeter
    from powertrain_sim.run_graph import GraphRunner, realtime_permitted

    from .demo import _recorder
    from .observer import Observer
    logs = tmp / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    server = None
    prio = VEHICLE_SIDE_PRIORITY if args.vehicle_priority and realtime_permitted() else 0
    if bus == 'remote':
        server = RemoteCanServer(channel='hil', log_file=logs / 'can_remote.log',
                                 prefix=chrt_prefix(prio)).start()
        iface, channel = 'remote', server.url
    else:
        iface, channel = 'socketcan', args.channel
    overrides = {'can_bridge': {'interface': iface, 'channel': channel},
                 'size_estimator': {'initial_alpha': args.initial_alpha},
                 'arbiter': {'controller': args.controller}}
    spec = load_graph(GRAPH, overrides)
    if args.record is not None:
        from powertrain_sim.graph_record import add_recorder
        spec = add_recorder(spec, args.record)
    plant_out = tmp / 'plant'
    plant_cmd = [sys.executable, '-m', 'powertrain_sim.can_plant', '--interface', iface, '--channel', channel,
                 '--seconds', repr(args.seconds), '--scenario', 'estimation_drive', '--seed', str(args.seed),
                 '--alpha', repr(args.alpha), '--engine-tooth-error', '0.0005', '--wheel-tooth-error', '0.0015',
                 '--out', str(plant_out)]
    meter = CpuMeter()
    monitor = BusMonitor()
    rclpy.init()
    rec = _recorder()
    obs = Observer('hil_observer')
    executor = make_executor('events')
    for n in (rec, obs):
        executor.add_node(n)
    mon_bus = notifier = logger = None
    code = 1
    try:
        mon_bus = can.Bus(interface=iface, channel=channel)
        logger = can.Logger(str(tmp / 'bus.blf'))
        notifier = can.Notifier(mon_bus, [monitor, logger])
        with GraphRunner(spec, log_dir=logs, echo=args.echo, composed=args.composed) as runner:
            _wait_ready(rec, executor, runner, timeout=60.0, record=args.record is not None)
            pids = {}
            if server is not None:
                pids['can_remote'] = server.proc.pid
            runner.spawn('can_plant', plant_cmd, priority=prio)
            end = time.monotonic() + args.seconds * 1.5 + 60
            first = None
            sampled = shown = time.monotonic()
            while first is None and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
                first = runner.poll()
                now = time.monotonic()
                if now - sampled >= 0.5:
                    sampled = now
                    pids.update({n: p.pid for n, p in runner.procs.items()})
                    meter.sample(pids, obs.sim_t)
                if now - shown >= 10.0:
                    shown = now
                    print(f'hil: {obs.sim_t:.1f} s of {args.seconds:g} s driven', file=sys.stderr, flush=True)
            if first == 'can_plant':
                _wait_monitor(monitor, plant_out / 'can_plant.json', executor)
            drain(rec, rec.count, executor=executor)
            if first != 'can_plant':
                why = 'timed out' if first is None else f'node {first!r} exited (code {runner.codes[first]})'
                raise RuntimeError(f'the HIL run failed: {why} before the vehicle side finished')
            plant_code = runner.codes['can_plant']
            runner.stop()
            code = runner.exit_code() if plant_code == 0 else plant_code
    finally:
        if notifier is not None:
            notifier.stop()              # stops its listeners too: the BLF file is closed
        elif logger is not None:
            logger.stop()
        if mon_bus is not None:
            try:
                mon_bus.shutdown()
            except Exception as exc:  # noqa: BLE001 - a remote server already gone refuses the goodbye
                print(f'hil: closing the monitor bus: {type(exc).__name__}: {exc}', file=sys.stderr)
        executor.shutdown()
        for n in (rec, obs):
            n.destroy_node()
        rclpy.try_shutdown()
        if server is not None:
            server.stop()
    return {'rec': rec, 'obs': obs, 'monitor': monitor, 'meter': meter, 'code': code, 'plant_out': plant_out,
            'iface': iface, 'channel': channel, 'vehicle_priority': prio}


def _wait_monitor(monitor: BusMonitor, plant_json: Path, executor, limit: float = 10.0) -> None:
    """After the vehicle side ended: until the monitor has read every frame it sent (its counts in
    ``plant_json``), at most ``limit`` s. On a slow machine the monitor's end of the bus is behind
    (seen: the last 80 ms of frames still queued when the Notifier was stopped)."""
    try:
        sent = json.loads(plant_json.read_text())
    except (OSError, ValueError):
        return                                   # no stats: the run fails on them later, named there
    from backlash_common.can_codec import load_dbc
    db = load_dbc()
    want = {db.get_message_by_name(name).frame_id: int(sent.get(f'sent_{name}', 0))
            for name in ('ENGINE_PULSES', 'WHEEL_PULSES', 'ECS_TORQUE', 'DRIVER_PEDAL')}
    end = time.monotonic() + limit
    while time.monotonic() < end and any(monitor.by_id.get(i, 0) < n for i, n in want.items()):
        executor.spin_once(timeout_sec=0.05)
    missing = {hex(i): n - monitor.by_id.get(i, 0) for i, n in want.items() if monitor.by_id.get(i, 0) < n}
    if missing:
        print(f'hil: the bus monitor still lacks frames {limit:g} s after the vehicle side ended: {missing}',
              file=sys.stderr, flush=True)


def run_in_process(args, tmp: Path) -> dict:
    """The HIL run on python-can's ``virtual`` bus, everything in this process (the vehicle side in the
    main thread, the graph's nodes composed on one executor in another); as :func:`run_hil`."""
    import threading

    import can
    import rclpy

    from backlash_common.container import build_node
    from backlash_common.ros import close_node, make_executor
    from powertrain_sim.can_plant import drive_plant
    from powertrain_sim.graph import load_graph
    from powertrain_sim.run_graph import inline_params, node_ros_args
    from powertrain_sim.procstat import CpuMeter

    from .demo import _recorder
    from .observer import Observer
    channel = f'hil-{os.getpid()}'
    overrides = {'can_bridge': {'interface': 'virtual', 'channel': channel},
                 'size_estimator': {'initial_alpha': args.initial_alpha},
                 'arbiter': {'controller': args.controller}}
    spec = load_graph(GRAPH, overrides)
    (tmp / 'logs').mkdir(parents=True, exist_ok=True)
    meter = CpuMeter()
    monitor = BusMonitor()
    rclpy.init()
    nodes = []
    for n in spec.nodes:
        nodes.append(build_node(n.module, node_ros_args(n, spec.namespace, inline_params(n, tmp / 'logs'))))
    rec = _recorder()
    obs = Observer('hil_observer')
    executor = make_executor('events')
    for n in nodes + [rec, obs]:
        executor.add_node(n)
    plant_bus = mon_bus = notifier = None
    code = 1
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and (rec.count_publishers('control/status') < 1
                                          or rec.count_subscribers('estimation/engine/angle') < 2):
            executor.spin_once(timeout_sec=0.1)
        mon_bus = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
        notifier = can.Notifier(mon_bus, [monitor, can.Logger(str(tmp / 'bus.blf'))])
        plant_bus = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
        plant, offset = drive_plant(plant_bus, args.seconds, scenario='estimation_drive', seed=args.seed,
                                    alpha=args.alpha, engine_tooth_error=0.0005, wheel_tooth_error=0.0015)
        # the executor spins in this (the main) thread: rclpy's events executor deadlocked when the
        # bridge's Notifier thread handed it work (now only a bus failure) while it spun in another
        result: dict = {}
        driver = threading.Thread(target=lambda: result.update(plant.run(args.seconds, realtime=True)),
                                  name='hil-vehicle', daemon=True)
        driver.start()
        sampled = time.monotonic()
        while driver.is_alive():
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - sampled >= 0.5:
                sampled = time.monotonic()
                meter.sample({'hil_process': os.getpid()}, obs.sim_t)
        stats = dict(result)
        stats.update({'interface': 'virtual', 'channel': channel, 'ecu_offset_us': offset, 'realtime': True})
        end = time.monotonic() + 0.5
        while time.monotonic() < end:          # the last replies
            executor.spin_once(timeout_sec=0.05)
        plant_out = tmp / 'plant'
        plant_out.mkdir()
        plant.save(plant_out)
        (plant_out / 'can_plant.json').write_text(json.dumps(stats, indent=2) + '\n')
        code = 0 if stats else 1
    finally:
        if notifier is not None:
            notifier.stop()
        for b in (mon_bus, plant_bus):
            if b is not None:
                b.shutdown()
        executor.shutdown()
        for n in nodes:
            close_node(n)
        for n in (rec, obs):
            n.destroy_node()
        rclpy.try_shutdown()
    return {'rec': rec, 'obs': obs, 'monitor': monitor, 'meter': meter, 'code': code, 'plant_out': tmp / 'plant',
            'iface': 'virtual', 'channel': channel}


def _load_plant(run: dict, tmp: Path) -> tuple[dict, dict]:
    """The vehicle side's truth (recorder keys) and stats; its files moved into ``tmp``."""
    out = run['plant_out']
    stats = json.loads((out / 'can_plant.json').read_text())
    data = np.loadtxt(out / 'truth.csv', delimiter=',', skiprows=1, ndmin=2)
    header = (out / 'truth.csv').read_text().split('\n', 1)[0].split(',')
    truth = {('t_m' if h == 'T_m' else h): data[:, j] for j, h in enumerate(header)}
    for name in ('truth.csv', 'ecs.csv', 'can_plant.json'):
        os.replace(out / name, tmp / name)
    for f in out.iterdir():
        f.unlink()
    out.rmdir()
    return truth, stats


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    from .demo import ALPHA, INITIAL_ALPHA, SECONDS
    from .laws import CONTROLLERS
    p = argparse.ArgumentParser(prog='python -m backlash_controller.hil', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_out_options(p, 'results/hil')
    p.add_argument('--bus', choices=('auto', 'vcan', 'remote', 'virtual'), default='auto',
                   help='auto (default): vcan when --channel exists, else a python-can-remote server on 127.0.0.1; '
                   "virtual: python-can's virtual bus, everything in this one process")
    p.add_argument('--channel', default='vcan0', help='the SocketCAN interface of --bus vcan (default vcan0)')
    p.add_argument('--controller', default='lq', choices=sorted(CONTROLLERS))
    p.add_argument('--seconds', type=SECONDS, default=30.0, help=f'the drive ({SECONDS.text}; default 30)')
    p.add_argument('--seed', type=seed_int(), default=0, help='seed of the drive (as make demo)')
    p.add_argument('--alpha', type=ALPHA, default=0.029, help=f'true half gap of the plant ({ALPHA.text})')
    p.add_argument('--initial-alpha', type=INITIAL_ALPHA, default=0.0145,
                   help=f"the size estimator's initial guess ({INITIAL_ALPHA.text})")
    p.add_argument('--composed', action='store_true',
                   help='the in-vehicle nodes in one process (as a component container), not one process each')
    p.add_argument('--no-vehicle-priority', dest='vehicle_priority', action='store_false',
                   help='run the vehicle side and the bus at normal priority (default: SCHED_RR '
                   f'{VEHICLE_SIDE_PRIORITY}, above the nodes, where permitted)')
    p.add_argument('--reference-runs', type=bounded_int('--reference-runs', 1, 10), default=3,
                   help='lockstep reference runs (1-10; default 3): HIL is judged against the range they span')
    p.add_argument('--no-reference', action='store_true', help='skip the lockstep reference runs')
    p.add_argument('--echo', action='store_true', help='echo the node logs')
    p.add_argument('--record', type=Path, default=None, metavar='DIR',
                   help="record the bridge's and the estimators' topics into the rosbag2 bag DIR (must not exist; "
                        'a bag_recorder node as run_graph --record adds; not with --bus virtual)')
    args = p.parse_args(argv)
    out: Path = check_target(args.out, args.force)
    bus = choose_bus(args.bus, args.channel)
    if args.record is not None:
        args.record = args.record.resolve()
        if bus == 'virtual':
            raise ValueError('--record: not with --bus virtual (the graph runs in this one process there); '
                             'use --bus remote')
        if args.record.exists():
            raise ValueError(f'--record {args.record}: exists already (a bag is never overwritten)')
    from powertrain_sim.demo import GraphFailed
    try:
        with ResultDir(out, command='hil', force=args.force) as tmp:
            ok = _run(args, tmp, out, bus)
    except GraphFailed as exc:
        print(f'hil: {exc}', file=sys.stderr)
        return exc.code
    print(f'\nwrote {out / "summary.json"}, {out / "drive.png"}, {out / "bus.blf"}'
          + (f'; the bag {args.record}' if args.record is not None else ''))
    if not ok:
        print('hil: the HIL run disagrees with the lockstep demo beyond a tolerance (summary.json: agreement)',
              file=sys.stderr)
        return EXIT_INVALID
    return 0


#: the lockstep reference: the demo's loop with the ECS's one-period actuation delay
REFERENCE_GRAPH = 'sim_closed_loop_ecs_hold.yaml'


def _reference(args, tmp: Path, i: int = 0) -> tuple[list, Optional[float], float]:
    """Lockstep run ``i`` of the demo on the same drive: its manoeuvre rows, final alpha_hat, wall time."""
    from backlash_common.vehicle import default_vehicle
    from powertrain_sim.demo import GraphFailed
    from powertrain_sim.scenarios import make_profile

    from .demo import drive_overrides, manoeuvre_table, run_graph
    wall = time.monotonic()
    rec, code = run_graph(drive_overrides(args), args.seconds * 10 + 120, tmp / 'logs' / f'lockstep_{i}',
                          echo=args.echo, config=REFERENCE_GRAPH)
    truth = rec.truth_arrays()
    if code != 0 or not len(truth['t']):
        raise GraphFailed(f'the lockstep reference failed (exit code {code})')
    profile = make_profile('estimation_drive', args.seconds, seed=args.seed)
    rows = manoeuvre_table(truth, profile, rec.status, rec.size, rec.state, default_vehicle().i)
    rec.out_dir = str(tmp / 'reference' / f'run_{i}')     # its truth beside HIL's: where a manoeuvre parts
    rec.save()
    return rows, (rec.size[-1][2] if rec.size else None), time.monotonic() - wall


def _isolated(fn, *args):
    """``fn(*args)`` in a fresh (spawned) process: every lockstep reference gets its own ROS context.

    Run one after the other in this process, the fourth context (the HIL's own recorder, after three
    references) once discovered none of the graph's topics within 60 s (1 of 3 runs).
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context('spawn')) as pool:
        return pool.submit(fn, *args).result()


def _run(args, tmp: Path, out: Path, bus: str) -> bool:
    """Reference, HIL run, table, figures and files into ``tmp``; whether everything agrees."""
    from backlash_common.vehicle import default_vehicle
    from powertrain_sim.demo import GraphFailed, keep_failed_logs
    from powertrain_sim.scenarios import make_profile

    from .closed_loop import drive_summary
    from .demo import _plots, format_table, manoeuvre_table
    refs = []                        # (rows, alpha_hat_final, wall s) per reference run
    for i in range(0 if args.no_reference else args.reference_runs):
        print(f'hil: lockstep reference {i + 1} of {args.reference_runs} ({args.controller}, {args.seconds:g} s '
              'estimation drive, topic graph) ...', flush=True)
        refs.append(_isolated(_reference, args, tmp, i))
    where = {'remote': 'python-can-remote server on 127.0.0.1 (virtual bus)', 'vcan': f'SocketCAN {args.channel}',
             'virtual': "python-can's virtual bus, one process"}[bus]
    print(f'hil: closed loop on CAN ({where}): can_plant <-> can_bridge, 2 prefilters, size and state '
          f'estimators, arbiter ({args.controller}), {args.seconds:g} s in real time ...', flush=True)
    wall = time.monotonic()
    try:
        run = run_in_process(args, tmp) if bus == 'virtual' else run_hil(args, tmp, bus)
    except RuntimeError as exc:
        logs = keep_failed_logs(tmp / 'logs', out)
        raise GraphFailed(f'{exc}; {out} left as it was' + (f'; node logs in {logs}' if logs else '')) from None
    wall = time.monotonic() - wall
    rec = run['rec']
    if run['code'] != 0 or not rec.status:
        logs = keep_failed_logs(tmp / 'logs', out)
        raise GraphFailed(f'the HIL graph failed (exit code {run["code"]}, {len(rec.status)} status messages); '
                          f'{out} left as it was' + (f'; node logs in {logs}' if logs else ''))
    truth, stats = _load_plant(run, tmp)
    # the topics' stamps are on the bridge's clock (system time); the truth on the plant's:
    # the plant's epoch (system time at t = 0) puts both on one axis
    rec.epoch_ns = int(stats['epoch_ns'])
    rec.finish()
    v = default_vehicle()
    profile = make_profile('estimation_drive', args.seconds, seed=args.seed)
    rows = manoeuvre_table(truth, profile, rec.status, rec.size, rec.state, v.i)
    rt = realtime_figures(run, stats, args.seconds, args.controller)
    pngs = _plots(tmp, truth, rec, rows, args.controller)
    u = np.array([s[4] for s in rec.status])
    totals = drive_summary(rows, {'t': np.array([s[0] for s in rec.status]), 'u': u}, profile,
                           law=args.controller)
    alpha_final = rec.size[-1][2] if rec.size else None
    agree = agreement(rows, [r[0] for r in refs], alpha_final, [r[1] for r in refs], args.controller) \
        if refs else None
    summary = {
        'controller': args.controller, 'inputs': 'estimated, from CAN frames', 'seconds': args.seconds,
        'seed': args.seed, 'alpha_true': args.alpha, 'alpha_initial_guess': args.initial_alpha,
        'alpha_hat_final': alpha_final, 'manoeuvres': rows, 'totals': totals,
        'control_periods': len(rec.status), 'fallback_periods': sum(1 for s in rec.status if s[5]),
        'torque_request_range': [float(u.min()), float(u.max())], 'torque_limits': [v.u_min, v.T_m_max],
        'bus': {'kind': bus, 'interface': run['iface'], 'channel': run['channel'], 'log': 'bus.blf',
                'frames_seen_by_monitor': run['monitor'].frames},
        'bag': None if args.record is None else str(args.record),
        'vehicle_side_sched_fifo': run.get('vehicle_priority') or None,
        'in_vehicle_processes': ('one with the vehicle side' if bus == 'virtual' else
                                 'one (composed)' if args.composed else 'one per node'),
        'realtime': rt, 'wall_time_s': wall,
        'reference': None if not refs else {
            'mode': f'lockstep ({REFERENCE_GRAPH})', 'runs': len(refs),
            'manoeuvres': refs[0][0], 'alpha_hat_final': refs[0][1], 'wall_time_s': refs[0][2],   # the first run
            'all_runs': [{'manoeuvres': r[0], 'alpha_hat_final': r[1], 'wall_time_s': r[2]} for r in refs]},
        'agreement': agree, 'tolerances': {k: {'kind': a, 'tolerance': b} for k, (a, b) in TOLERANCES.items()},
        'decisions': [(s[0], s[6]) for s in rec.status if s[6]][:200],
    }
    (tmp / 'summary.json').write_text(json.dumps(summary, indent=2, default=str) + '\n')
    print('\nPer manoeuvre (control: SPEC section 5 from the truth; estimation: alpha_hat at the end of '
          'the manoeuvre, contact-time error of the state estimator):')
    print(format_table(rows))
    print(format_realtime(rt))
    if agree is not None:
        print(format_agreement(agree))
    a_txt = 'none' if alpha_final is None else f'{alpha_final:.5f}'
    print(f'\n  {len(rec.status)} control periods; alpha_hat {a_txt} rad (true {args.alpha}); {wall:.1f} s wall; '
          f'plots: {", ".join(p.name for p in pngs)}')
    return agree is None or bool(agree['ok'])


if __name__ == '__main__':
    sys.exit(run_main(main))
