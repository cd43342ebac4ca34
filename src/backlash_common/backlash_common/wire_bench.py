"""What a message costs with rclpy's Python classes and as CDR bytes (:mod:`backlash_common.wire`).

``make bench`` suite ``wire`` (``results/bench/wire.json``); informational figures (the targets are
those of the graphs that use it).

- **tight loop**: microseconds per decode and per encode of the four hot message types (a pulse
  batch, an angle batch, a state batch, an ECS sample) with :mod:`.wire` and with rclpy's
  ``deserialize_message`` / ``serialize_message``;
- **between processes**: a publisher process sends four topics at 100 Hz each (the state, two angle
  batches, the ECS sample: what the state estimator and the arbiter take per 10 ms) to a subscriber
  process on the events executor; each process's CPU time per message over the window, in two
  variants, alternated ``repeats`` times: ``class`` (messages built with their rclpy class,
  subscriptions deliver them as such) and ``wire`` (light messages encoded by :mod:`.wire`, raw
  subscriptions decoded by it: what the in-vehicle nodes do).

Command line::

    python -m backlash_common.wire_bench [--seconds S] [--repeats N] [--out FILE.json]

Give it a DDS domain of its own (``ROS_DOMAIN_ID``) when other graphs run on the machine.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from array import array
from pathlib import Path
from typing import Dict, List

__all__ = ['bench_wire', 'tight_loop', 'between_processes', 'main']

TOPICS = (('wire_bench/state', 'PowertrainStates'), ('wire_bench/engine', 'AngleEstimates'),
          ('wire_bench/wheel', 'AngleEstimates'), ('wire_bench/ecs', 'EngineTorque'))
RATE = 100.0                 # Hz per topic
_SETTLE = 3.0                # s for discovery before the window
_QUIET = 1.0                 # s without a message: the subscriber's window has ended
_NS = 1_000_000_000


def _fill(msg, kind: str, k: int):
    """Fill a message (light or rclpy) like the graph's: 10 samples per batch."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(1_700_000_000 * _NS + k * 10_000_000, _NS)
    msg.header.frame_id = kind
    if kind == 'PowertrainStates':
        msg.seq = k
        msg.stamps_ns = array('q', range(k, k + 10))
        msg.x = array('d', [0.1] * 70)
        msg.theta_d, msg.alpha = array('d', [0.2] * 10), array('d', [0.03] * 10)
        msg.mode = array('B', [0] * 10)
    elif kind == 'AngleEstimates':
        msg.seq = k
        msg.stamps_ns = array('q', range(k, k + 10))
        msg.theta, msg.omega, msg.accel = array('d', [1.0] * 10), array('d', [2.0] * 10), array('d', [0.0] * 10)
        msg.stale = [False] * 10
    elif kind == 'PulseEvents':
        msg.seq, msg.edge_count, msg.teeth, msg.missing_teeth, msg.timer_resolution = k, 20 * k, 60, 2, 1e-6
        msg.edge_stamps_ns = array('q', range(k, k + 20))
    else:
        msg.counter, msg.torque_request, msg.engine_torque, msg.engine_speed = k, 10.0, 9.5, math.nan
    return msg


def tight_loop(n: int = 20000) -> Dict[str, Dict[str, float]]:
    """us per decode / encode, :mod:`.wire` and rclpy, per message type."""
    import backlash_msgs.msg as bm
    from rclpy.serialization import deserialize_message, serialize_message

    from .wire import codec
    out = {}
    for kind in ('PulseEvents', 'AngleEstimates', 'PowertrainStates', 'EngineTorque'):
        cls = getattr(bm, kind)
        c = codec(cls)
        msg = _fill(cls(), kind, 1)
        raw = serialize_message(msg)
        light = c.decode(raw)
        row = {}
        for name, fn, arg in (('wire_decode_us', c.decode, raw), ('wire_encode_us', c.encode, light),
                              ('rclpy_deserialize_us', lambda b: deserialize_message(b, cls), raw),
                              ('rclpy_serialize_us', serialize_message, msg)):
            t = time.perf_counter()
            for _ in range(n):
                fn(arg)
            row[name] = (time.perf_counter() - t) / n * 1e6
        out[kind] = row
    return out


def _role(role: str, variant: str, seconds: float) -> None:
    """One process of :func:`between_processes`; prints its figures as one JSON line."""
    import backlash_msgs.msg as bm
    import rclpy
    from rclpy.experimental import EventsExecutor

    from .ros import SENSOR_QOS
    from .ros_wire import WireIO
    rclpy.init()
    node = rclpy.create_node(f'wire_bench_{role}')
    wire = WireIO(node)
    if role == 'pub':
        pubs = []
        for topic, kind in TOPICS:
            cls = getattr(bm, kind)
            pubs.append((wire.publisher(cls, topic, SENSOR_QOS) if variant == 'wire'
                         else node.create_publisher(cls, topic, SENSOR_QOS), cls, kind))
        time.sleep(_SETTLE)
        c0, t0, k = time.process_time(), time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            k += 1
            for pub, cls, kind in pubs:
                pub.publish(_fill(pub.new() if variant == 'wire' else cls(), kind, k))
            delay = t0 + k / RATE - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        cpu, wall = time.process_time() - c0, time.monotonic() - t0
        print(json.dumps({'role': role, 'variant': variant, 'messages': k * len(pubs), 'cpu_s': cpu, 'wall_s': wall}))
    else:
        count = [0]
        last = [time.monotonic()]

        def cb(_msg) -> None:
            count[0] += 1
            last[0] = time.monotonic()
        for topic, kind in TOPICS:
            cls = getattr(bm, kind)
            if variant == 'wire':
                wire.subscribe(cls, topic, cb, SENSOR_QOS)
            else:
                node.create_subscription(cls, topic, cb, SENSOR_QOS)
        ex = EventsExecutor()
        ex.add_node(node)
        # until the publisher has been silent for _QUIET s (it starts a process later and settles first)
        end = time.monotonic() + seconds + _SETTLE + 60.0
        start = None
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.1)
            if start is None and count[0] >= 40:           # the first 10 periods are the warm-up
                start = (time.process_time(), time.monotonic(), count[0])
            if start is not None and time.monotonic() - last[0] > _QUIET:
                break
        if start is None:
            print(json.dumps({'role': role, 'variant': variant, 'messages': 0, 'cpu_s': 0.0, 'wall_s': 0.0}))
        else:
            c0, t0, n0 = start
            print(json.dumps({'role': role, 'variant': variant, 'messages': count[0] - n0,
                              'cpu_s': time.process_time() - c0, 'wall_s': last[0] - t0}))
    node.destroy_node()
    rclpy.try_shutdown()


def between_processes(seconds: float = 15.0, repeats: int = 2) -> List[dict]:
    """Publisher and subscriber processes per variant, alternated; their CPU per message."""
    runs = []
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    for r in range(repeats):
        for variant in ('class', 'wire'):
            cmd = [sys.executable, '-m', 'backlash_common.wire_bench', '--variant', variant,
                   '--seconds', str(seconds)]
            sub = subprocess.Popen(cmd + ['--role', 'sub'], stdout=subprocess.PIPE, text=True, env=env)
            time.sleep(1.0)
            pub = subprocess.run(cmd + ['--role', 'pub'], stdout=subprocess.PIPE, text=True, env=env,
                                 timeout=seconds + 60)
            out_sub, _ = sub.communicate(timeout=seconds + 60)
            if pub.returncode or sub.returncode:
                raise RuntimeError(f'wire_bench {variant}: publisher exit {pub.returncode}, subscriber exit '
                                   f'{sub.returncode}')
            p, s = json.loads(pub.stdout.strip().splitlines()[-1]), json.loads(out_sub.strip().splitlines()[-1])
            runs.append({'variant': variant, 'repeat': r,
                         'publisher_us_per_msg': p['cpu_s'] / max(p['messages'], 1) * 1e6,
                         'subscriber_us_per_msg': s['cpu_s'] / max(s['messages'], 1) * 1e6,
                         'publisher_cores': p['cpu_s'] / p['wall_s'], 'subscriber_cores': s['cpu_s'] / max(
                             s['wall_s'], 1e-9), 'messages_sent': p['messages'], 'messages_received': s['messages']})
            print(f"wire_bench: {variant} run {r + 1}: publisher {runs[-1]['publisher_us_per_msg']:.0f} us/msg, "
                  f"subscriber {runs[-1]['subscriber_us_per_msg']:.0f} us/msg", file=sys.stderr, flush=True)
    return runs


def bench_wire(seconds: float = 15.0, repeats: int = 2) -> dict:
    """The ``wire`` suite of ``make bench``."""
    from .bench import Figure, machine_info
    tight = tight_loop()
    runs = between_processes(seconds, repeats)
    figures = []
    for kind, row in tight.items():
        figures.append(Figure(f'tight loop {kind}: decode wire / rclpy', round(row['wire_decode_us'], 2), None, None,
                              f"us / {row['rclpy_deserialize_us']:.1f} us"))
        figures.append(Figure(f'tight loop {kind}: encode wire / rclpy', round(row['wire_encode_us'], 2), None, None,
                              f"us / {row['rclpy_serialize_us']:.1f} us"))
    for side in ('publisher', 'subscriber'):
        for variant in ('class', 'wire'):
            vals = [r[f'{side}_us_per_msg'] for r in runs if r['variant'] == variant]
            figures.append(Figure(f'between processes, {side} CPU per message, {variant} (runs)',
                                  round(min(vals), 1), None, None,
                                  'us (' + ', '.join(f'{v:.0f}' for v in vals) + ')'))
    return {'benchmark': 'wire', 'tight_loop': tight, 'runs': runs, 'seconds': seconds, 'repeats': repeats,
            'topics': [t for t, _ in TOPICS], 'rate_hz': RATE, 'figures': figures, 'machine': machine_info()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m backlash_common.wire_bench', description=__doc__.split('\n')[0])
    p.add_argument('--seconds', type=float, default=15.0, help='window of each between-process run (s), >= 2')
    p.add_argument('--repeats', type=int, default=2, help='alternations of the two variants, >= 1')
    p.add_argument('--out', type=Path, default=None, help='write the result to this JSON file')
    p.add_argument('--role', choices=('pub', 'sub'), default=None, help=argparse.SUPPRESS)
    p.add_argument('--variant', choices=('class', 'wire'), default='wire', help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if not (math.isfinite(a.seconds) and a.seconds >= 2):
        p.error(f'--seconds must be >= 2, got {a.seconds}')
    if a.repeats < 1:
        p.error(f'--repeats must be >= 1, got {a.repeats}')
    if a.role is not None:
        _role(a.role, a.variant, a.seconds)
        return 0
    res = bench_wire(a.seconds, a.repeats)
    text = json.dumps(res, indent=2)
    if a.out is not None:
        a.out.write_text(text + '\n')
    from .bench import print_table
    print_table([res])
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
