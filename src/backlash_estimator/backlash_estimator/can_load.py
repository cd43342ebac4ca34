"""The CAN bench's loads (ROS-free): valid frames at a set rate, sent on a bus in real time.

- :class:`PulseLoad` -- ECS_TORQUE and DRIVER_PEDAL every 10 ms and the rest of ``rate`` as pulse
  frames of three tooth wheels turning at constant speed (each frame with its AliveCounter and CRC);
- :func:`nominal_plant` -- the nominal load's vehicle side (the CAN plant on a drive);
- :func:`generate` -- a load (``'nominal'``: the CAN plant in real time; a rate: a
  :class:`PulseLoad`) sent on a bus in 1 ms bursts, absolute deadlines on the monotonic clock;
- :func:`receive_only` -- a bus's own receive cost (a ``can.Notifier`` and a counting listener).

Used by :mod:`backlash_estimator.can_bench` (which documents the figures); split from it. Takes a
``can.BusABC``, never builds one.
"""
from __future__ import annotations

import math
import threading
import time
from typing import Callable, Dict, List, Optional

import can

__all__ = ['PulseLoad', 'generate', 'nominal_plant', 'receive_only', 'PULSE_FRAMES', 'WARMUP_S']

PULSE_FRAMES = ('ENGINE_PULSES', 'WHEEL_PULSES', 'WHEEL2_PULSES')
#: s after the first received frame left out of :func:`receive_only`'s window
WARMUP_S = 1.0
_NS = 1_000_000_000


class _Wheel:
    """A tooth wheel at constant speed: the count and the latest edge's time at a given time."""

    def __init__(self, teeth: int, missing: int, edges_per_s: float, offset_us: int):
        self.teeth = teeth
        self.real = teeth - missing
        self.pitch_ns = self.real / (teeth * edges_per_s) * 1e9      # ns per tooth position
        self.offset_us = offset_us
        self.t0_ns = 0.37 * self.pitch_ns

    def at(self, t_ns: float) -> tuple:
        """``(EdgeCount mod 2^16, LastEdgeTime mod 2^32 us)`` of a frame sent at ``t_ns`` (ns since start)."""
        pos = math.floor((t_ns - self.t0_ns) / self.pitch_ns)
        if pos < 0:
            return 0, self.offset_us % (1 << 32)
        rev, w = divmod(pos, self.teeth)
        count = rev * self.real + min(w, self.real - 1) + 1
        last = pos if w < self.real else rev * self.teeth + self.real - 1
        edge_us = self.offset_us + int((self.t0_ns + last * self.pitch_ns) // 1000)
        return count % 65536, edge_us % (1 << 32)


class PulseLoad:
    """Valid frames at ``rate`` frames/s: ECS and pedal every 10 ms, the rest pulse frames.

    Parameters
    ----------
    rate : float
        Frames per second in all (>= 300).
    dbc : cantools database, optional
        Default the project's DBC.

    :meth:`due` gives the frames whose send time (ns since the start) has come, in time order.
    """

    def __init__(self, rate: float, dbc=None):
        from backlash_common.can_codec import FrameEncoder, load_dbc
        from backlash_common.vehicle import default_vehicle
        if not rate >= 300:
            raise ValueError(f'rate must be >= 300 frames/s, got {rate!r}')
        self.rate = float(rate)
        self.encoder = FrameEncoder(load_dbc() if dbc is None else dbc)
        self.per_id = (self.rate - 200.0) / len(PULSE_FRAMES)       # pulse frames/s of each id
        v = default_vehicle()
        teeth = {'ENGINE_PULSES': (v.engine_teeth, v.engine_missing_teeth), 'WHEEL_PULSES': (v.wheel_teeth, 0),
                 'WHEEL2_PULSES': (v.wheel_teeth, 0)}
        self.wheels = {name: _Wheel(n, m, 0.8 * self.per_id, 123_456_789 * (k + 1))
                       for k, (name, (n, m)) in enumerate(teeth.items())}
        self.sent: Dict[str, int] = {name: 0 for name in PULSE_FRAMES + ('ECS_TORQUE', 'DRIVER_PEDAL')}
        self._ecs_k = 0

    def due(self, t_ns: int) -> List[can.Message]:
        """The frames due by ``t_ns`` (ns since the start) not given yet."""
        out = []
        enc = self.encoder
        period = _NS / self.per_id
        for name, wheel in self.wheels.items():
            n = self.sent[name]
            while (n + 1) * period <= t_ns:
                n += 1
                count, edge_us = wheel.at(n * period)
                out.append(enc.encode(name, {'EdgeCount': count, 'LastEdgeTime': edge_us}))
            self.sent[name] = n
        while (self._ecs_k + 1) * 10_000_000 <= t_ns:
            self._ecs_k += 1
            k = self._ecs_k
            out.append(enc.encode('ECS_TORQUE', {'TorqueRequest': 10.0 + k % 50, 'EngineTorque': 9.5 + k % 50}))
            out.append(enc.encode('DRIVER_PEDAL', {'PedalPosition': 20.0 + k % 10}))
            self.sent['ECS_TORQUE'] += 1
            self.sent['DRIVER_PEDAL'] += 1
        return out


def nominal_plant(bus: can.BusABC, seconds: float, record_truth: bool = False):
    """The nominal load's vehicle side: a :class:`~powertrain_sim.can_plant.CanPlant` of the reference
    car on the estimation drive (SPEC section 6, seed 0) for ``seconds`` (s), not started.

    Tip-ins and tip-outs between 3 and 10 m/s: engine about 1000-3500 rpm in first gear, 1-3.5 edges
    per pulse frame, as in a drive. (It was a tip-in for the whole run: past 11 000 rpm at 20 s, and
    at 29 s more edges per frame than the bridge accepts, every further engine frame rejected.)
    """
    from backlash_common.vehicle import default_vehicle
    from powertrain_sim.can_plant import CanPlant
    from powertrain_sim.scenarios import estimation_drive
    return CanPlant(bus, default_vehicle(), profile=estimation_drive(seconds + 1.0, seed=0), record_truth=record_truth)


def generate(bus: can.BusABC, load, seconds: float, on_start: Optional[Callable[[], None]] = None,
             stop: Optional[threading.Event] = None) -> dict:
    """Send a load on ``bus`` for ``seconds`` of wall time (in the calling thread).

    Parameters
    ----------
    bus : can.BusABC
        The bus (not shut down here).
    load : str or float
        ``'nominal'``: the CAN plant in real time (the estimation drive: tip-ins and tip-outs); a
        number: :class:`PulseLoad` at that rate
        (frames/s), 1 ms bursts on the monotonic clock (absolute deadlines: no drift).
    seconds : float
        Wall seconds to send (> 0).
    on_start : callable, optional
        Called right before the first frame.
    stop : threading.Event, optional
        Set: stop at the next 1 ms tick.

    Returns
    -------
    dict
        ``sent`` (frames per frame name), ``frames``, ``wall_s`` (first to last burst), ``rate``
        (frames/s sent), ``cpu_s`` (this thread's CPU), ``send_errors``, ``late_ms_max`` (latest burst
        behind its deadline, ms).
    """
    cpu0 = time.thread_time()
    if load == 'nominal':
        plant = nominal_plant(bus, seconds)
        if on_start is not None:
            on_start()
        t0 = time.monotonic()
        stats = plant.run(seconds, realtime=True, stop=stop)
        wall = time.monotonic() - t0
        sent = {k[5:]: v for k, v in plant.counters.items() if k.startswith('sent_')}
        late = stats.get('lag_ms_max', math.nan)
        errors = plant.counters['send_errors']
    else:
        gen = PulseLoad(float(load))
        errors = 0
        late = 0.0
        n_ticks = int(round(seconds * 1000))
        if on_start is not None:
            on_start()
        t0 = time.monotonic()
        start = time.monotonic_ns()
        for k in range(1, n_ticks + 1):
            if stop is not None and stop.is_set():
                break
            deadline = start + k * 1_000_000
            now = time.monotonic_ns()
            if now < deadline:
                time.sleep((deadline - now) * 1e-9)
            else:
                late = max(late, (now - deadline) * 1e-6)
            for msg in gen.due(k * 1_000_000):
                try:
                    bus.send(msg)
                except can.CanError:
                    errors += 1
        wall = time.monotonic() - t0
        sent = dict(gen.sent)
    frames = sum(sent.values()) - errors
    return {'load': load, 'sent': sent, 'frames': frames, 'wall_s': wall, 'rate': frames / wall if wall > 0 else 0.0,
            'cpu_s': time.thread_time() - cpu0, 'send_errors': errors, 'late_ms_max': late}


def receive_only(bus: can.BusABC, seconds: float) -> dict:
    """Receive with a Notifier and a counting listener for ``seconds``: the bus's own receive cost."""
    counts = {'frames': 0}

    class _Count(can.Listener):
        def on_message_received(self, msg):
            counts['frames'] += 1

    notifier = can.Notifier(bus, [_Count()], timeout=0.1)
    try:
        while counts['frames'] == 0:
            time.sleep(0.001)
        time.sleep(WARMUP_S)
        n0, c0, t0 = counts['frames'], time.process_time(), time.monotonic()
        time.sleep(seconds)
        n1, c1, t1 = counts['frames'], time.process_time(), time.monotonic()
    finally:
        notifier.stop()
    return {'frames': n1 - n0, 'cpu_s': c1 - c0, 'wall_s': t1 - t0,
            'us_per_frame': (c1 - c0) / max(n1 - n0, 1) * 1e6, 'cores': (c1 - c0) / (t1 - t0)}
