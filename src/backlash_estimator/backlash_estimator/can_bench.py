"""The CAN bridge measured: ``make bench`` ``can`` suite (``results/bench/can.json``).

The issue's targets: the bridge sustains >= 4000 frames/s (a fully loaded 500 kbit/s bus) for
60 s with no loss on the remote and the virtual bus; frame-to-topic latency p99 <= 2 ms; at the
nominal load (two pulse frames per ms, ECS and pedal every 10 ms: 2200 frames/s) it needs <= 0.1
core. Keys (per bus under ``remote`` and ``virtual``, and over both at the top: the worst):
``frames_per_s_max``, ``lost_frames``, ``latency_p50_ms``, ``latency_p99_ms``, ``cpu_cores_nominal``.

Set-up
------
- **remote** (python-can-remote on 127.0.0.1, the HIL set-up): a
  :class:`~backlash_common.can_remote.RemoteCanServer`, the bridge as its own process
  (``python -m backlash_estimator.nodes.can_bridge --ros-args -p interface:=remote -p
  channel:=ws://127.0.0.1:PORT/ -p autostart:=true``, the events executor as every node), the
  load generator as a third process (``python -m backlash_estimator.can_bench --generate LOAD
  ...``) and the subscriber in this process. CPU: the bridge process's user + system time from
  ``/proc/PID/stat``. The remote bus's own receive cost (the python-can-remote client: WebSocket,
  JSON/binary decoding) is measured apart: a process that only receives the nominal load with a
  ``can.Notifier`` and a counting listener (``remote_receive``).
- **virtual** (python-can's in-process bus): the bridge node on an events executor spinning in a
  thread of this process, the generator in a second thread, the subscriber on a third executor in
  the main thread. CPU per thread (``pthread_getcpuclockid``): the bridge's is its Notifier thread
  plus its executor thread; the generator, the subscriber and the DDS threads are reported apart
  and not counted. (The DDS delivery to a subscriber in the same process may run in the
  publishing thread, so this counts a little of the subscriber's side.)

Loads (:mod:`.can_load`): ``'nominal'`` is the :class:`~powertrain_sim.can_plant.CanPlant` in
real time (the estimation drive of SPEC section 6, seed 0: tip-ins and tip-outs between 3 and 10
m/s; pedal frames too); a rate ``R`` (frames/s) is :class:`PulseLoad`: ECS_TORQUE and
DRIVER_PEDAL every 10 ms and ``R - 200`` pulse frames/s spread evenly over ENGINE_PULSES,
WHEEL_PULSES and WHEEL2_PULSES, sent in 1 ms bursts, each frame with its AliveCounter and CRC
(FrameEncoder) and the count and latest-edge time of a tooth wheel turning at constant speed
(60-2 engine wheel, 48-tooth wheels; 0.8 edges per frame, so the engine's gap is found).

Figures of one run (window: from 1 s after the generator's first frame to 0.5 s before its end):

- ``lost_frames`` = frames sent - frames the bridge accepted (``accepted_<FRAME>`` deltas on its
  ``/diagnostics``: never received, or rejected) + the frames of messages the bridge published
  (``published_*``) that the subscriber did not receive (10 per PulseEvents); the subscriber also
  checks the ``seq`` / ``counter`` steps. Frames of an open pulse batch (< 10 per stream) at the end
  are not lost (``pending_frames``). The bridge runs with ``batch_on_ecs`` false here, so that
  every PulseEvents stands for 10 frames (cut at the ECS frames, as by default, a batch holds the
  frames since the previous ECS frame: about as many messages at the nominal load, a count the
  subscriber cannot tell).
- latency: receipt in the subscriber (``time.time_ns``) minus the message's header stamp, which on
  EngineTorque and DriverDemand is the frame's receive stamp: the interface's bus stamp (system
  time: the server's virtual bus on remote, the sender's on virtual). p50 / p99 over every ECS and
  pedal message of the window; they come last in each 10 ms burst of frames, after the pulse
  frames, so they wait for those too. A PulseEvents header is the time up to which the batch's
  edges are complete (the stream's latest edge + 1 ms, at most the last frame's receive time), not a
  receive stamp: its age at receipt is reported apart (``pulse_header_age_*``).
- CPU: CPU seconds per wall second of the window; ``us_per_frame`` per frame received.
- ``generator_late_ms_max``: the generator's longest delay behind its 1 ms clock -- the machine's
  stalls (on a shared machine other processes, real-time ones above all, starve these); a run
  with tens of ms or more has disturbed latencies.

Runs per bus, in this order: the nominal load for ``nominal_seconds`` (20) -- ``cpu_cores_nominal``;
the steps of ``frames_per_s_max``: the rates ``rates`` (2200, 4000, 6000, ...) for ``step_seconds``
(5) each, up to the first that loses a frame, misses the latency bounds (p50 <= 5 ms, p99 <= 20 ms:
the bridge keeps up) or that the generator cannot send (< 97 % of the rate: then the figure is a
lower bound, ``generator_limited``), the highest passed (a step that fails while the generator was
more than ``STALL_MS``, 50 ms, late -- the machine stalled -- is run once more); the headline run,
4000 frames/s for ``seconds`` (60) -- ``lost_frames`` (with the nominal run's) and the latencies;
on remote the receive-only measurement (``receive_seconds``, 10).

Command line::

    python -m backlash_estimator.can_bench [--seconds S] [--out FILE.json] [--bus remote|virtual|both]
        [--nominal-seconds S] [--step-seconds S] [--rates R,R,...] [--receive-seconds S]
        [--latency-bounds-ms P50,P99]

Give it a DDS domain of its own (``ROS_DOMAIN_ID``) when other graphs run on the machine: the
bridge publishes the in-vehicle topics.
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from array import array
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import can
import numpy as np

from backlash_common.bench import Figure, machine_info, print_table
from backlash_common.cli import run_main

from .can_load import WARMUP_S, PulseLoad, generate, receive_only

__all__ = ['PulseLoad', 'generate', 'bench_can', 'measure_bus', 'KEYS', 'main']

#: the figures of the issue
KEYS = ('frames_per_s_max', 'lost_frames', 'latency_p50_ms', 'latency_p99_ms', 'cpu_cores_nominal')
#: rates of the frames_per_s_max steps (frames/s)
RATES = (2200, 4000, 6000, 8000, 10000, 12000, 16000)
HEADLINE_RATE = 4000
#: ms: a generator this late behind its clock means the machine stalled the run (a failed step is repeated once)
STALL_MS = 50.0
NOMINAL_RATE = 2200                 # frames/s of the nominal load (2000 pulse, 100 ECS, 100 pedal)
#: frame name -> (topic key of the subscriber, frames per message)
_TOPIC_OF = {'ENGINE_PULSES': 'engine', 'WHEEL_PULSES': 'wheel', 'WHEEL2_PULSES': 'wheel2',
             'ECS_TORQUE': 'ecs', 'DRIVER_PEDAL': 'pedal'}
_BATCH = 10                         # pulse_batch_frames of the bridge (its default), batch_on_ecs false
_WARMUP = WARMUP_S                  # s after the first frame left out of the window
_TAIL = 0.5                         # s before the generator's end left out of the window
_SETTLE = 0.5                       # s without a new message: the bridge has published everything
_NS = 1_000_000_000


# --------------------------------------------------------------------------- subscriber (ROS)
class _Subscriber:
    """Counts, sequence steps and latencies of the bridge's topics; its /diagnostics values."""

    def __init__(self, node):
        from backlash_msgs.msg import DriverDemand, EngineTorque, PulseEvents
        from diagnostic_msgs.msg import DiagnosticArray

        from backlash_common.ros import COMMAND_QOS, DIAG_QOS, SENSOR_QOS
        self.node = node
        self.count = {k: 0 for k in ('engine', 'wheel', 'wheel2', 'ecs', 'pedal')}
        self.gaps = {k: 0 for k in self.count}          # seq / counter steps other than +1
        self._last: Dict[str, Optional[int]] = {k: None for k in self.count}
        self.arrival = array('q')                       # arrival (ns, system time) of every message
        self.latency = array('q')                       # arrival - header stamp (ns)
        self.kind = array('b')                          # 0 pulses, 1 ECS, 2 pedal
        self.diag: Optional[dict] = None
        self.diag_n = 0
        for s in ('engine', 'wheel', 'wheel2'):
            node.create_subscription(PulseEvents, f'powertrain/{s}/pulses', self._cb(s, 0, 'seq'), SENSOR_QOS)
        node.create_subscription(EngineTorque, 'powertrain/engine/torque', self._cb('ecs', 1, 'counter'), SENSOR_QOS)
        node.create_subscription(DriverDemand, 'driver/pedal', self._cb('pedal', 2, 'seq'), COMMAND_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DIAG_QOS)

    def _cb(self, key: str, kind: int, seq_field: str):
        count, gaps, last = self.count, self.gaps, self._last
        arrival, latency, kinds = self.arrival, self.latency, self.kind

        def cb(msg) -> None:
            now = time.time_ns()
            stamp = msg.header.stamp
            arrival.append(now)
            latency.append(now - (stamp.sec * _NS + stamp.nanosec))
            kinds.append(kind)
            count[key] += 1
            seq = getattr(msg, seq_field)
            if last[key] is not None and seq != (last[key] + 1) % (1 << 32):
                gaps[key] += 1
            last[key] = seq
        return cb

    def _on_diag(self, msg) -> None:
        if msg.status and msg.status[0].name.endswith('can_bridge'):
            values = {}
            for kv in msg.status[0].values:
                try:
                    values[kv.key] = int(kv.value)
                except ValueError:
                    try:
                        values[kv.key] = float(kv.value)
                    except ValueError:
                        values[kv.key] = kv.value
            self.diag = values
            self.diag_n += 1

    def restart(self) -> None:
        """A new run: its first message of each topic starts the sequence checks anew."""
        for key in self._last:
            self._last[key] = None

    def total(self) -> int:
        """Messages received so far."""
        return sum(self.count.values())

    def frames(self) -> int:
        """Frames the received messages stand for (10 per PulseEvents)."""
        c = self.count
        return _BATCH * (c['engine'] + c['wheel'] + c['wheel2']) + c['ecs'] + c['pedal']


class _Spinner:
    """The subscriber's executor in this thread: spin until a condition, a timeout, or a failure."""

    def __init__(self, executor, alive: Callable[[], Optional[str]]):
        self.executor = executor
        self.alive = alive

    def until(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not done():
            why = self.alive()
            if why:
                raise RuntimeError(f'can_bench: {why} (waiting for {what})')
            if time.monotonic() > end:
                raise RuntimeError(f'can_bench: timed out after {timeout:g} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.01)

    def fresh_diag(self, sub: _Subscriber, n: int = 2, timeout: float = 10.0) -> dict:
        """The bridge's /diagnostics values after ``n`` more messages."""
        k = sub.diag_n
        self.until(lambda: sub.diag_n >= k + n, timeout, 'the bridge\'s /diagnostics')
        return dict(sub.diag)

    def settle(self, sub: _Subscriber, limit: float = 30.0) -> None:
        """Spin until no message arrived for _SETTLE s (the bridge has published what it got)."""
        end = time.monotonic() + limit
        last, seen = time.monotonic(), sub.total()
        while time.monotonic() - last < _SETTLE and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
            if sub.total() != seen:
                seen, last = sub.total(), time.monotonic()


def _thread_cpu(ident: int) -> float:
    """CPU seconds of a thread of this process (``threading.Thread.ident``)."""
    return time.clock_gettime(time.pthread_getcpuclockid(ident))


# --------------------------------------------------------------------------- one bus
class _Remote:
    """Server, bridge process and generator processes of the remote bus."""

    def __init__(self, tmp: Path):
        from backlash_common.can_remote import RemoteCanServer
        from powertrain_sim.procstat import cpu_seconds
        self.cpu_seconds = cpu_seconds
        self.tmp = tmp
        self.server = RemoteCanServer(channel=f'can-bench-{uuid.uuid4().hex[:6]}', log_file=tmp / 'server.log')
        self.server.start()
        self._log = open(tmp / 'can_bridge.log', 'w')
        self.bridge = subprocess.Popen(
            [sys.executable, '-m', 'backlash_estimator.nodes.can_bridge', '--ros-args', '-p', 'interface:=remote',
             '-p', f'channel:={self.server.url}', '-p', 'autostart:=true', '-p', 'batch_on_ecs:=false'],
            stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def alive(self) -> Optional[str]:
        if self.bridge.poll() is not None:
            return f'the bridge exited ({self.bridge.returncode}): ' + (self.tmp / 'can_bridge.log').read_text()[-2000:]
        if not self.server.alive():
            return 'the python-can-remote server exited'
        return None

    def cpu(self) -> Dict[str, float]:
        return {'bridge': self.cpu_seconds(self.bridge.pid) or math.nan,
                'server': self.cpu_seconds(self.server.proc.pid) or math.nan}

    def start_generator(self, load, seconds: float, mode: str = '--generate') -> '_Child':
        cmd = [sys.executable, '-m', 'backlash_estimator.can_bench', mode, str(load), '--channel', self.server.url,
               '--seconds', str(seconds)]
        return _Child(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                       stdin=subprocess.DEVNULL))

    def close(self) -> None:
        try:
            if self.bridge.poll() is None:
                self.bridge.send_signal(signal.SIGINT)
                try:
                    self.bridge.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    self.bridge.kill()
                    self.bridge.wait(timeout=10)
        finally:
            self._log.close()
            self.server.stop()


class _Child:
    """A generator process: its 'start' line and its JSON result line, read by a thread."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.lines: 'queue.Queue[str]' = queue.Queue()
        self.started: Optional[float] = None
        self.result: Optional[dict] = None
        self.output: List[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)

    def poll(self) -> None:
        while True:
            try:
                line = self.lines.get_nowait()
            except queue.Empty:
                return
            self.output.append(line)
            if line.startswith('can_bench: start') and self.started is None:
                self.started = time.monotonic()
            elif line.startswith('{'):
                self.result = json.loads(line)

    def done(self) -> bool:
        self.poll()
        return self.proc.poll() is not None and self.result is not None

    def failed(self) -> Optional[str]:
        self.poll()
        if self.proc.poll() is not None and self.proc.returncode != 0:
            return f'the generator exited ({self.proc.returncode}): ' + ''.join(self.output)[-2000:]
        return None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


class _Virtual:
    """The bridge node on its own executor thread and the generator thread, in this process."""

    def __init__(self, context):
        from rclpy.experimental import EventsExecutor
        from rclpy.parameter import Parameter

        from .nodes.can_bridge import CanBridgeNode
        self.channel = f'can-bench-{uuid.uuid4().hex[:6]}'
        self.node = CanBridgeNode(context=context, parameter_overrides=[
            Parameter('interface', value='virtual'), Parameter('channel', value=self.channel),
            Parameter('autostart', value=True), Parameter('batch_on_ecs', value=False)])
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._failure: Optional[str] = None
        self.thread = threading.Thread(target=self._spin, name='can_bench bridge executor', daemon=True)
        self.thread.start()
        self.gen_thread: Optional[threading.Thread] = None

    def _spin(self) -> None:
        try:
            while not self._stop.is_set():
                self.executor.spin_once(timeout_sec=0.1)
        except Exception as exc:  # noqa: BLE001 - reported to the main thread
            self._failure = f'the bridge executor failed: {type(exc).__name__}: {exc}'

    def alive(self) -> Optional[str]:
        return self._failure

    def _notifier_ident(self) -> Optional[int]:
        for t in threading.enumerate():
            if t.name.startswith('Notifier') and t.is_alive():
                return t.ident
        return None

    def cpu(self) -> Dict[str, float]:
        notifier = self._notifier_ident()
        out = {'bridge_executor': _thread_cpu(self.thread.ident),
               'bridge_notifier': _thread_cpu(notifier) if notifier else math.nan,
               'process': time.process_time()}
        if self.gen_thread is not None and self.gen_thread.is_alive():
            out['generator'] = _thread_cpu(self.gen_thread.ident)
        out['subscriber'] = _thread_cpu(threading.main_thread().ident)
        out['bridge'] = out['bridge_executor'] + out['bridge_notifier']
        return out

    def start_generator(self, load, seconds: float) -> '_GenThread':
        return _GenThread(self, load, seconds)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=10)
        self.executor.shutdown()
        self.node.destroy_node()


class _GenThread:
    """The generator in a thread of this process (virtual bus), with _Child's interface."""

    def __init__(self, owner: _Virtual, load, seconds: float):
        self.started: Optional[float] = None
        self.result: Optional[dict] = None
        self._error: Optional[str] = None
        self.bus = can.Bus(interface='virtual', channel=owner.channel, receive_own_messages=False)
        self.thread = threading.Thread(target=self._run, args=(load, seconds), name='can_bench generator',
                                       daemon=True)
        owner.gen_thread = self.thread
        self.thread.start()

    def _run(self, load, seconds: float) -> None:
        try:
            self.result = generate(self.bus, load, seconds, on_start=self._start)
        except Exception as exc:  # noqa: BLE001 - reported to the main thread
            self._error = f'the generator failed: {type(exc).__name__}: {exc}'
        finally:
            self.bus.shutdown()

    def _start(self) -> None:
        self.started = time.monotonic()

    def done(self) -> bool:
        return not self.thread.is_alive() and self.result is not None

    def failed(self) -> Optional[str]:
        return self._error

    def kill(self) -> None:
        self.thread.join(timeout=5)


def _run(host, spin: _Spinner, sub: _Subscriber, load, seconds: float) -> dict:
    """One load for ``seconds`` through the bridge: loss, latency, CPU (see the module docstring)."""
    before = spin.fresh_diag(sub, 1)
    sub.restart()
    n0 = dict(sub.count)
    k0 = len(sub.arrival)
    gen = host.start_generator(load, seconds)
    try:
        spin.until(lambda: gen.started is not None or gen.failed() is not None, 60, 'the generator to start')
        if gen.failed():
            raise RuntimeError(f'can_bench: {gen.failed()}')
        t_start = gen.started
        spin.until(lambda: time.monotonic() >= t_start + _WARMUP, 60, 'the warm-up')
        cpu0, f0, w0, wall0 = host.cpu(), sub.frames(), time.time_ns(), time.monotonic()
        spin.until(lambda: time.monotonic() >= t_start + seconds - _TAIL or gen.failed() is not None,
                   seconds + 60, 'the load')
        cpu1, f1, w1, wall1 = host.cpu(), sub.frames(), time.time_ns(), time.monotonic()
        spin.until(lambda: gen.done() or gen.failed() is not None, 60, 'the generator to end')
        if gen.failed():
            raise RuntimeError(f'can_bench: {gen.failed()}')
    finally:
        gen.kill()
    spin.settle(sub)
    after = spin.fresh_diag(sub, 2)
    res = gen.result
    window = wall1 - wall0
    frames = max(f1 - f0, 1)
    cores = {k: (cpu1[k] - cpu0[k]) / window for k in cpu1 if k in cpu0}
    # loss: sent - accepted (bus, rejects) + frames of the published messages not received (topics)
    accepted = {name: after.get(f'accepted_{name}', 0) - before.get(f'accepted_{name}', 0) for name in res['sent']}
    lost_bus = {name: res['sent'][name] - accepted[name] for name in res['sent']}
    published = {_TOPIC_OF[name]: after.get(f'published_{_TOPIC_OF[name]}', 0)
                 - before.get(f'published_{_TOPIC_OF[name]}', 0) for name in res['sent']}
    received = {t: sub.count[t] - n0[t] for t in published}
    per_msg = {t: _BATCH if t in ('engine', 'wheel', 'wheel2') else 1 for t in published}
    lost_topic = {t: (published[t] - received[t]) * per_msg[t] for t in published}
    pending = sum(accepted[n] - published[_TOPIC_OF[n]] * per_msg[_TOPIC_OF[n]] for n in res['sent'])
    rejected = sum(after.get(k, 0) - before.get(k, 0) for k in after if k.startswith('rejected_')
                   and isinstance(after[k], int))
    arrival = np.frombuffer(sub.arrival, dtype=np.int64)[k0:]
    lat = np.frombuffer(sub.latency, dtype=np.int64)[k0:] * 1e-6
    kind = np.frombuffer(sub.kind, dtype=np.int8)[k0:]
    inside = (arrival >= w0) & (arrival <= w1)

    def delta(key: str) -> int:
        return int(after.get(key, 0) - before.get(key, 0))

    frame_stamped = inside & (kind != 0)       # ECS and pedal: the header is the frame's receive stamp

    def pct(q: float, sel) -> float:
        x = lat[sel]
        return float(np.percentile(x, q)) if len(x) else math.nan
    out = {
        'load': load, 'seconds': seconds, 'window_s': window, 'loadavg_1min_after': os.getloadavg()[0],
        'sent': res['sent'], 'frames_sent': res['frames'],
        'rate_sent': res['rate'], 'generator_cpu_s': res['cpu_s'], 'generator_late_ms_max': res['late_ms_max'],
        'send_errors': res['send_errors'], 'frames_in_window': frames,
        'lost_frames': int(sum(lost_bus.values()) + sum(lost_topic.values())),
        'lost_on_bus': lost_bus, 'lost_on_topics': lost_topic, 'rejected_frames': rejected,
        'pending_frames': int(pending), 'seq_gaps': {k: sub.gaps[k] for k in sub.gaps},
        'messages': int(inside.sum()),
        'latency_p50_ms': pct(50, frame_stamped), 'latency_p99_ms': pct(99, frame_stamped),
        'latency_max_ms': float(lat[frame_stamped].max()) if frame_stamped.any() else math.nan,
        'latency_ecs_p99_ms': pct(99, inside & (kind == 1)), 'latency_pedal_p99_ms': pct(99, inside & (kind == 2)),
        # PulseEvents: header (the batch's edge horizon, at most its last frame's receive time) -> receipt
        'pulse_header_age_p50_ms': pct(50, inside & (kind == 0)),
        'pulse_header_age_p99_ms': pct(99, inside & (kind == 0)),
        'cpu_cores': cores, 'us_per_frame': {k: c * window / frames * 1e6 for k, c in cores.items()},
        # the decoder's view: frames missing from the counter sequences, new references, restamped frames
        'decoder_lost': {k[5:]: delta(k) for k in after if k.startswith('lost_')},
        'decoder_resyncs': {k[8:]: delta(k) for k in after if k.startswith('resyncs_')},
        'restamped_frames': delta('restamped_frames'),
        'bridge_wakeups': after.get('wakeups', 0) - before.get('wakeups', 0),
        'bridge_drains': after.get('drains', 0) - before.get('drains', 0),
        'bridge_drain_p99_ms': after.get('drain_p99_ms'),
        # the bridge's own receive stamp -> publish latency (its last 20000 messages: this run and before)
        'bridge_latency_ms': {k: after.get(k) for k in ('pulses_latency_ms_p50', 'pulses_latency_ms_p99',
                                                        'ecs_latency_ms_p50', 'ecs_latency_ms_p99')},
    }
    return out


def _ok_step(run: dict, rate: float, bounds_ms: Tuple[float, float]) -> Optional[str]:
    """Why a step failed (None: passed); ``bounds_ms`` the p50 and p99 latency bounds (ms)."""
    if run['lost_frames'] > 0:
        return f'lost {run["lost_frames"]} frames'
    for q, key, bound in ((50, 'latency_p50_ms', bounds_ms[0]), (99, 'latency_p99_ms', bounds_ms[1])):
        if not run[key] <= bound:
            return f'latency p{q} {run[key]:.2f} ms > {bound:g} ms'
    if run['rate_sent'] < 0.97 * rate:
        return f'generator sent only {run["rate_sent"]:.0f} frames/s'
    return None


def measure_bus(bus: str, seconds: float = 60.0, nominal_seconds: float = 20.0, step_seconds: float = 5.0,
                rates: Sequence[float] = RATES, latency_bounds_ms: Tuple[float, float] = (5.0, 20.0),
                receive_seconds: float = 10.0, log: Callable[[str], None] = print) -> dict:
    """Every run on one bus (``'remote'`` or ``'virtual'``): the figures of the module docstring.

    Parameters
    ----------
    bus : str
        ``'remote'`` or ``'virtual'``.
    seconds : float
        Length of the no-loss run at 4000 frames/s (s); 0: not run.
    nominal_seconds : float
        Length of the nominal-load run (s).
    step_seconds : float
        Length of each frames_per_s_max step (s).
    rates : sequence of float
        The steps (frames/s), increasing; empty: frames_per_s_max not measured (None).
    latency_bounds_ms : (float, float)
        A step passes only with a latency p50 and p99 at most these (ms): the bridge keeps up (its
        latency does not grow with a backlog), a short stall of the machine allowed.
    receive_seconds : float
        Remote: length of the receive-only measurement (s); 0: not run.
    log : callable
        Progress lines.

    Returns
    -------
    dict
        The :data:`KEYS` and every run (``nominal``, ``steps``, ``sustained``, ``remote_receive``).
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    if bus not in ('remote', 'virtual'):
        raise ValueError(f"bus must be 'remote' or 'virtual', got {bus!r}")
    tmp = Path(tempfile.mkdtemp(prefix='can_bench_'))
    context = Context()
    rclpy.init(context=context)
    host = None
    sub_node = None
    executor = None
    try:
        sub_node = rclpy.create_node(f'can_bench_{uuid.uuid4().hex[:6]}', context=context)
        sub = _Subscriber(sub_node)
        executor = EventsExecutor(context=context)
        executor.add_node(sub_node)
        host = _Remote(tmp) if bus == 'remote' else _Virtual(context)
        spin = _Spinner(executor, host.alive)
        spin.until(lambda: sub_node.count_publishers('powertrain/engine/torque') >= 1
                   and sub_node.count_publishers('/diagnostics') >= 1, 60, 'the bridge\'s topics')
        spin.until(lambda: sub.diag is not None and sub.diag.get('state') == 'active' and sub.diag.get('bus') == 'up',
                   60, 'the bridge active on an open bus')
        spin.until(lambda: all(p >= 1 for p in (sub_node.count_publishers(f'powertrain/{s}/pulses')
                                                for s in ('engine', 'wheel', 'wheel2'))), 30, 'the pulse topics')
        gc.collect()
        gc.freeze()                     # as the nodes do (backlash_common.ros.spin_nodes): short collections
        out: dict = {'bus': bus}
        log(f'can_bench: {bus}: nominal load (CAN plant in real time) for {nominal_seconds:g} s')
        nominal = _run(host, spin, sub, 'nominal', nominal_seconds)
        out['nominal'] = nominal
        out['cpu_cores_nominal'] = nominal['cpu_cores']['bridge']
        out['us_per_frame_nominal'] = nominal['us_per_frame']['bridge']
        steps = []
        best = None
        limited = False
        for rate in rates:
            for _ in range(2):              # a step that failed while the machine stalled is run once more
                log(f'can_bench: {bus}: {rate:g} frames/s for {step_seconds:g} s')
                run = _run(host, spin, sub, rate, step_seconds)
                why = _ok_step(run, rate, latency_bounds_ms)
                stalled = run['generator_late_ms_max'] > STALL_MS
                steps.append({'rate': rate, 'passed': why is None, 'why': why, 'stalled': stalled, 'run': run})
                log(f'can_bench: {bus}: {rate:g} frames/s: ' + (why or 'ok') + f' (sent {run["rate_sent"]:.0f}/s, '
                    f'lost {run["lost_frames"]}, p99 {run["latency_p99_ms"]:.2f} ms, bridge '
                    f'{run["cpu_cores"]["bridge"]:.3f} cores, generator late {run["generator_late_ms_max"]:.0f} ms)')
                if why is None or not stalled:
                    break
            if why is not None:
                limited = why.startswith('generator')
                break
            best = rate
        out['steps'] = steps
        out['frames_per_s_max'] = best
        out['generator_limited'] = limited
        out['latency_bounds_ms'] = list(latency_bounds_ms)
        if seconds > 0:
            log(f'can_bench: {bus}: {HEADLINE_RATE} frames/s for {seconds:g} s')
            sustained = _run(host, spin, sub, HEADLINE_RATE, seconds)
            out['sustained'] = sustained
            out['lost_frames'] = sustained['lost_frames'] + nominal['lost_frames']
            out['latency_p50_ms'] = sustained['latency_p50_ms']
            out['latency_p99_ms'] = sustained['latency_p99_ms']
        else:
            out['lost_frames'] = nominal['lost_frames']
            out['latency_p50_ms'] = nominal['latency_p50_ms']
            out['latency_p99_ms'] = nominal['latency_p99_ms']
        out['latency_p50_ms_nominal'] = nominal['latency_p50_ms']
        out['latency_p99_ms_nominal'] = nominal['latency_p99_ms']
        if bus == 'remote' and receive_seconds > 0:
            log(f'can_bench: remote: receive only (no bridge), nominal load, {receive_seconds:g} s')
            out['remote_receive'] = _remote_receive(host, receive_seconds)
        return out
    finally:
        gc.unfreeze()
        if host is not None:
            host.close()
        if executor is not None:
            executor.shutdown()
        if sub_node is not None:
            sub_node.destroy_node()
        rclpy.try_shutdown(context=context)


def _remote_receive(host: _Remote, seconds: float) -> dict:
    """The python-can-remote client's own cost: a receive-only process at the nominal load."""
    recv = host.start_generator('nominal', seconds + _WARMUP + 2.0, mode='--receive')
    time.sleep(0.5)
    gen = host.start_generator('nominal', seconds + _WARMUP + 3.0)
    try:
        end = time.monotonic() + seconds + 60
        while not recv.done():
            if recv.failed() or gen.failed() or time.monotonic() > end:
                raise RuntimeError(f'can_bench: remote receive: {recv.failed() or gen.failed() or "timed out"}')
            time.sleep(0.05)
        while not gen.done() and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        recv.kill()
        gen.kill()
    return recv.result


# --------------------------------------------------------------------------- the suite
def _figures(res: dict) -> list:
    rows = []
    for bus in res['buses']:
        b = res[bus]
        fmax = b['frames_per_s_max']
        bounds = '/'.join(f'{x:g}' for x in b['latency_bounds_ms'])
        rows += [
            Figure(f'{bus}: frames_per_s_max (no loss, p50/p99 <= {bounds} ms'
                   + (', generator-limited' if b['generator_limited'] else '') + ')', fmax, '>= 4000',
                   None if fmax is None else fmax >= 4000, 'frames/s'),
            Figure(f'{bus}: lost_frames ({HEADLINE_RATE}/s for {b.get("sustained", {}).get("seconds", 0):g} s + '
                   'nominal)', b['lost_frames'], '0', b['lost_frames'] == 0),
            Figure(f'{bus}: latency_p50_ms (frame -> subscriber)', b['latency_p50_ms'], None, None, 'ms'),
            Figure(f'{bus}: latency_p99_ms (frame -> subscriber)', b['latency_p99_ms'], '<= 2',
                   b['latency_p99_ms'] <= 2.0, 'ms'),
            Figure(f'{bus}: cpu_cores_nominal (2200 frames/s)', b['cpu_cores_nominal'], '<= 0.1',
                   b['cpu_cores_nominal'] <= 0.1, 'cores'),
            Figure(f'{bus}: CPU per frame, nominal', b['us_per_frame_nominal'], None, None, 'us'),
            Figure(f'{bus}: latency p99 at the nominal load', b['latency_p99_ms_nominal'], None, None, 'ms'),
        ]
        runs = [b['nominal']] + ([b['sustained']] if 'sustained' in b else [])
        rows.append(Figure(f'{bus}: generator\'s longest delay, nominal and {HEADLINE_RATE}/s runs (machine stalls)',
                           max(r['generator_late_ms_max'] for r in runs), None, None, 'ms'))
        if 'remote_receive' in b:
            rows.append(Figure(f'{bus}: of it the python-can-remote receive alone', b['remote_receive']['us_per_frame'],
                               None, None, 'us/frame'))
    return rows


def bench_can(seconds: float = 60.0, nominal_seconds: float = 20.0, step_seconds: float = 5.0,
              rates: Sequence[float] = RATES, buses: Sequence[str] = ('remote', 'virtual'),
              latency_bounds_ms: Tuple[float, float] = (5.0, 20.0), receive_seconds: float = 10.0,
              log: Callable[[str], None] = print) -> dict:
    """The ``can`` benchmark (``results/bench/can.json``): :func:`measure_bus` per bus, targets checked.

    The top-level :data:`KEYS` are the worst over the buses (lowest ``frames_per_s_max``, summed
    ``lost_frames``, highest latencies and CPU); the parameters are :func:`measure_bus`'s.
    """
    t = time.monotonic()
    res: dict = {'benchmark': 'can', 'buses': list(buses),
                 'load_nominal': 'CAN plant in real time: 2 pulse frames per ms, ECS and pedal every 10 ms'}
    for bus in buses:
        res[bus] = measure_bus(bus, seconds, nominal_seconds, step_seconds, rates, latency_bounds_ms,
                               receive_seconds, log)
    per = [res[b] for b in buses]
    fmax = [b['frames_per_s_max'] for b in per]
    res['frames_per_s_max'] = None if not fmax or any(f is None for f in fmax) else min(fmax)
    res['lost_frames'] = int(sum(b['lost_frames'] for b in per))
    for key in ('latency_p50_ms', 'latency_p99_ms', 'cpu_cores_nominal'):
        res[key] = max(b[key] for b in per)
    res['figures'] = _figures(res)
    res['machine'] = machine_info()
    res['run_wall_s'] = time.monotonic() - t
    return res


# --------------------------------------------------------------------------- command line
def _rates(text: str) -> tuple:
    try:
        out = tuple(float(x) for x in text.split(',') if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f'--rates: comma-separated numbers, got {text!r}') from None
    if any(not r >= 300 for r in out):
        raise argparse.ArgumentTypeError('--rates: every rate must be >= 300 frames/s')
    return out


def _rates_ms(text: str) -> tuple:
    try:
        out = tuple(float(x) for x in text.split(','))
    except ValueError:
        out = ()
    if len(out) != 2 or not all(x > 0 for x in out):
        raise argparse.ArgumentTypeError(f'--latency-bounds-ms: P50,P99 in ms (> 0), got {text!r}')
    return out


def _child(mode: str, load: str, channel: str, seconds: float) -> int:
    """``--generate LOAD`` / ``--receive nominal`` on a remote bus: prints 'can_bench: start', then a JSON line."""
    bus = can.Bus(interface='remote', channel=channel)
    try:
        if mode == 'receive':
            print('can_bench: start', flush=True)
            res = receive_only(bus, seconds - _WARMUP - 2.0)
        else:
            res = generate(bus, load if load == 'nominal' else float(load), seconds,
                           on_start=lambda: print('can_bench: start', flush=True))
    finally:
        bus.shutdown()
    print(json.dumps(res), flush=True)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m backlash_estimator.can_bench``: the suite; prints the table (exit 1 if a target is missed)."""
    p = argparse.ArgumentParser(prog='python -m backlash_estimator.can_bench', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--seconds', type=float, default=60.0, help='no-loss run at 4000 frames/s (s; 0: none)')
    p.add_argument('--nominal-seconds', type=float, default=20.0, help='nominal-load run (s)')
    p.add_argument('--step-seconds', type=float, default=5.0, help='each frames_per_s_max step (s)')
    p.add_argument('--rates', type=_rates, default=RATES, help='frames_per_s_max steps (frames/s, comma-separated)')
    p.add_argument('--bus', choices=('remote', 'virtual', 'both'), default='both')
    p.add_argument('--receive-seconds', type=float, default=10.0,
                   help='remote: the receive-only measurement of the python-can-remote client (s; 0: none)')
    p.add_argument('--latency-bounds-ms', type=_rates_ms, default=(5.0, 20.0),
                   help='P50,P99: a frames_per_s_max step passes with latencies at most these (ms; default 5,20)')
    p.add_argument('--out', type=Path, default=None, help='write the result to this JSON file')
    p.add_argument('--generate', default=None, help=argparse.SUPPRESS)
    p.add_argument('--receive', default=None, help=argparse.SUPPRESS)
    p.add_argument('--channel', default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.generate or args.receive:
        return _child('receive' if args.receive else 'generate', args.generate or args.receive, args.channel,
                      args.seconds)
    for name in ('seconds', 'nominal_seconds', 'step_seconds'):
        if not getattr(args, name) >= (0 if name == 'seconds' else 2):
            raise ValueError(f'--{name.replace("_", "-")} must be >= {0 if name == "seconds" else 2}')
    buses = ('remote', 'virtual') if args.bus == 'both' else (args.bus,)
    res = bench_can(args.seconds, args.nominal_seconds, args.step_seconds, args.rates, buses, args.latency_bounds_ms,
                    args.receive_seconds)
    print_table([res])
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2, default=float) + '\n')
        print(f'wrote {args.out}')
    return 1 if any(f['ok'] is False for f in res['figures']) else 0


if __name__ == '__main__':
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    sys.exit(run_main(main))
