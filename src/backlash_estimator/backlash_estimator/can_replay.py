"""A recorded CAN log decoded into stamped tooth edges and ECS samples (issue 11, section 5), ROS-free.

:func:`read_can_log` reads a log with :class:`can.LogReader` (candump
``.log``, Vector ``.asc``, Vector ``.blf``: :data:`CAN_LOG_EXTENSIONS`),
e.g. one recorded on the car with ``python -m can.logger`` or ``candump
-l``, or encoded from a data set by ``python -m powertrain_sim.can_log``,
and feeds every frame, in the log's order, to
:class:`~backlash_estimator.can_bridge_core.CanBridgeCore`: the very
decoding of the ``can_bridge`` node (frame checks, the sensor ECU timer
mapped onto the receive clock, the counted pulse decoder). The receive
clock is the log's ``msg.timestamp``; the core's clock (``now_ns``, its
staleness) is the current frame's timestamp, so it follows the log time,
not the wall clock. The core's queues are drained every ``drain_every``
frames; an overflow would be a bug here and raises. A second driven wheel
(``WHEEL2_PULSES``) is decoded and counted but not used (the chain has one
wheel sensor).

What comes out (:class:`CanLog`): per sensor the stamped edges (time s,
angle rad, next_angle rad: :class:`~backlash_estimator.can_bridge_core.Edge`),
the ECS samples (time s, torque request and engine torque Nm), on one time
base: the receive time minus :attr:`CanLog.time_origin` (the first frame's
timestamp floored to a whole second, so a log in Unix time keeps its
microseconds in float64), and the decode counters: frames rejected by
reason (``bad_crc``, ``counter_sequence``, ...; the first
:data:`MAX_LISTED_REJECTS` listed with their frame number in the log, time,
id and reason), frames lost, stream re-bases, timer and decoder resets.

:attr:`CanLog.chain_counters` puts the counted decoders' counters under the
keys the replay's quality gates read (:mod:`.quality`):
``<sensor>_accepted`` (stamped edges decoded), ``<sensor>_backwards``
(frames whose count went back), ``<sensor>_invalid`` (a stamp not after the
previous one, or not an integer), ``engine_gaps`` and ``engine_resyncs``
(the low-speed gap checks and the phase mismatches they found); besides,
``<sensor>_unstamped`` (edges counted without a time, several in one 1 ms
frame), ``<sensor>_waiting_for_sync`` (stamped edges before the gap phase
was known), ``<sensor>_decoder_resets`` (a stream re-based: the angle turned
meanwhile is unknown), ``<sensor>_wraps``. No edge is spurious or lost in
a count: ``spurious``, ``lost`` and ``duplicates`` stay 0.

Only stamped edges reach the estimators: one per 1 ms frame at most (the
latest edge of the frame); the prefilter's bound between edges is the
Edge's ``next_angle``. A 60-2 engine wheel gives no angle until its gap
phase was seen at low speed (fewer than one edge per frame). The tooth
pattern learner (``prefilter.<sensor>.learn_pattern``) sees the stamped
edges only: :meth:`CanLog.stamped_share` tells how many of a sensor's
edges that is (the ABS wheel below ~1000 edges/s: all).
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Dict, List, Optional, Union

import numpy as np

from backlash_common.vehicle import Vehicle

if TYPE_CHECKING:
    from .can_bridge_core import CanBridgeCore

__all__ = ['CAN_LOG_EXTENSIONS', 'CanLog', 'CanLogError', 'SensorEdges', 'is_can_log', 'read_can_log',
           'MAX_LISTED_REJECTS', 'print_progress']

#: extensions of the CAN logs read (python-can readers)
CAN_LOG_EXTENSIONS = ('.log', '.asc', '.blf')
#: rejected frames listed one by one in :attr:`CanLog.rejected_frames`
MAX_LISTED_REJECTS = 20
_SENSORS = ('engine', 'wheel')


class CanLogError(ValueError):
    """A CAN log cannot be read or gives nothing to estimate on (names the file and the frame)."""


def is_can_log(path: Union[str, Path]) -> bool:
    """True for a path with a CAN-log extension (:data:`CAN_LOG_EXTENSIONS`) that is not a folder."""
    p = Path(path)
    return p.suffix.lower() in CAN_LOG_EXTENSIONS and not p.is_dir()


@dataclasses.dataclass
class SensorEdges:
    """The stamped edges of one sensor.

    Attributes
    ----------
    t : ndarray of float
        Edge times (s, on the log's time base minus the origin), increasing.
    angle : ndarray of float
        Tooth angles (rad, cumulative, increasing).
    next_angle : ndarray of float
        The prefilter's bound after each edge: the next stamped edge's angle, or for the
        latest of a frame the next real tooth's (rad).
    """

    t: np.ndarray
    angle: np.ndarray
    next_angle: np.ndarray


@dataclasses.dataclass
class CanLog:
    """A decoded CAN log (:func:`read_can_log`).

    Attributes
    ----------
    path : Path
        The log file.
    dbc_path : Path
        The DBC it was decoded with.
    vehicle : Vehicle
        Tooth wheels of the decoding and the estimators' model.
    time_origin : float
        Receive time (s, the log's clock) of time 0 of :attr:`edges` and :attr:`ecs_t`.
    edges : dict of str to SensorEdges
        ``'engine'``, ``'wheel'``.
    ecs_t, ecs_u, ecs_torque : ndarray of float
        ECS_TORQUE receive times (s, from the origin), torque request and engine torque (Nm).
    frames : int
        Frames read from the log.
    health : dict
        :meth:`CanBridgeCore.health` values at the end (cumulative counters).
    problems : list of str
        :meth:`CanBridgeCore.health` problems at the end (what went wrong, in words).
    rejected_frames : list of dict
        The first :data:`MAX_LISTED_REJECTS` rejected frames: ``frame`` (1-based number in the log),
        ``t_s`` (receive time, the log's clock), ``id`` (hex), ``reason``.
    chain_counters : dict
        Decoder counters for the estimator chain and the quality gates (module docstring).
    timestamps_backwards : int
        Frames received before the previous frame (the log is not in time order).
    wall_s : float
        Reading and decoding time (s).
    """

    path: Path
    dbc_path: Path
    vehicle: Vehicle
    time_origin: float
    edges: Dict[str, SensorEdges]
    ecs_t: np.ndarray
    ecs_u: np.ndarray
    ecs_torque: np.ndarray
    frames: int
    health: dict
    problems: List[str]
    rejected_frames: List[dict]
    chain_counters: dict
    timestamps_backwards: int = 0
    wall_s: float = 0.0

    def stamped_share(self, sensor: str) -> float:
        """Stamped edges / edges counted of a sensor (-): the share the estimators see one by one."""
        stamped = int(self.health.get(f'edges_{sensor}', 0))
        total = stamped + int(self.health.get(f'unstamped_edges_{sensor}', 0))
        return stamped / total if total else 0.0

    def spans(self) -> dict:
        """First and last time (s, from the origin) of the decoded edges and ECS samples, by frame name."""
        out = {frame: (float(self.edges[s].t[0]), float(self.edges[s].t[-1]))
               for s, frame in (('engine', 'ENGINE_PULSES'), ('wheel', 'WHEEL_PULSES'))}
        out['ECS_TORQUE'] = (float(self.ecs_t[0]), float(self.ecs_t[-1]))
        return out

    def summary(self) -> dict:
        """JSON form of the decode: counters, rejects, time origin (for the replay's summary.json)."""
        values = {k: v for k, v in self.health.items() if not k.startswith('stale_')}
        return {'file': str(self.path), 'dbc': str(self.dbc_path), 'frames': self.frames,
                'time_origin_s': self.time_origin, 'decode': values, 'problems': list(self.problems),
                'rejected_frames': list(self.rejected_frames),
                'timestamps_backwards': self.timestamps_backwards,
                'stamped_share': {s: self.stamped_share(s) for s in _SENSORS},
                'edges': {s: int(len(self.edges[s].t)) for s in _SENSORS},
                'ecs_samples': int(len(self.ecs_t)), 'decode_wall_s': self.wall_s}


def _chain_counters(core: CanBridgeCore) -> dict:
    out = {}
    for sensor in _SENSORS:
        c = core.chains[sensor].decoder.counters
        h = {'accepted': c['accepted'], 'backwards': c['count_backwards'],
             'invalid': c['invalid'] + c['stamp_backwards'], 'gaps': c['gaps_found'], 'resyncs': c['resyncs'],
             'spurious': 0, 'lost': 0, 'duplicates': 0,
             'unstamped': core.chains[sensor].stream.unstamped, 'waiting_for_sync': c['waiting_for_sync'],
             'decoder_resets': core.chains[sensor].resets, 'wraps': c['wraps']}
        out.update({f'{sensor}_{k}': int(v) for k, v in h.items()})
    return out


def _reader(path: Path):
    import can
    try:
        return can.LogReader(str(path))
    except FileNotFoundError:
        raise CanLogError(f'{path}: no such CAN log') from None
    except Exception as exc:  # noqa: BLE001 - python-can raises many types on a bad file
        raise CanLogError(f'{path}: cannot open as a CAN log: {type(exc).__name__}: {exc}') from None


def read_can_log(path: Union[str, Path], vehicle: Vehicle, dbc: Union[str, Path, None] = None, *,
                 drain_every: int = 256, progress: Optional[Callable[[int, float], None]] = None,
                 progress_every: float = 5.0) -> CanLog:
    """Read a CAN log and decode it through :class:`CanBridgeCore` (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The log (:data:`CAN_LOG_EXTENSIONS`).
    vehicle : Vehicle
        Tooth wheels (``engine_teeth``, ``engine_missing_teeth``, ``wheel_teeth``).
    dbc : str or Path, optional
        The DBC; default the project's (``config/can/backlash.dbc``).
    drain_every : int
        Frames between two drains of the core's queues (-), within [1, 5000].
    progress : callable, optional
        ``progress(frames, log_seconds)`` about every ``progress_every`` wall seconds.
    progress_every : float
        Wall seconds between progress calls (s).

    Returns
    -------
    CanLog

    Raises
    ------
    CanLogError
        Unknown extension, missing or unreadable file (naming the file and the frame number where it
        broke), or too few decoded edges / ECS samples to estimate on (naming what is missing and the
        counters that say why).
    ValueError
        A bad DBC (naming the file).
    """
    wall = time.monotonic()
    path = Path(path)
    if path.suffix.lower() not in CAN_LOG_EXTENSIONS:
        raise CanLogError(f'{path}: unknown CAN log extension {path.suffix!r}; expected one of '
                          f'{", ".join(CAN_LOG_EXTENSIONS)}')
    if not path.is_file():
        raise CanLogError(f'{path}: no such CAN log')
    if not 1 <= int(drain_every) <= 5000:
        raise ValueError(f'drain_every must be within [1, 5000] frames, got {drain_every!r}')
    # python-can and cantools only when a log is read (0.15 s of import for the data-set replay otherwise)
    from backlash_common.can_codec import default_dbc_path, load_dbc

    from .can_bridge_core import CanBridgeCore
    dbc_path = Path(dbc) if dbc is not None else default_dbc_path()
    db = load_dbc(dbc_path)
    now = [0]
    core = CanBridgeCore(db, vehicle, now_ns=lambda: now[0])
    dec = core.decoder
    edges: Dict[str, list] = {s: [] for s in _SENSORS}
    ecs: list = []
    rejected: List[dict] = []
    n = 0
    backwards = 0
    origin: Optional[float] = None
    last = -math.inf
    rejects = 0
    seen = dict(dec.counters)
    next_report = wall + progress_every

    def drain() -> None:
        for sensor in core.chains:              # a second wheel (WHEEL2_PULSES) is drained, not used
            taken = core.take_edges(sensor)
            if sensor in edges:
                edges[sensor].extend(taken)
        ecs.extend(core.take_ecs())
        core.take_pedal()

    reader = _reader(path)
    try:
        it = iter(reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - a truncated BLF, a malformed line, ...
                raise CanLogError(f'{path}: unreadable after frame {n}: {type(exc).__name__}: {exc}') from None
            n += 1
            ts = float(msg.timestamp)
            if origin is None:
                origin = math.floor(ts) if ts > 0 else 0.0
            if ts < last:
                backwards += 1
            last = ts
            now[0] = round(ts * 1e9)
            core.on_message_received(msg)
            total = sum(dec.counters.values())
            if total != rejects:
                rejects = total
                if len(rejected) < MAX_LISTED_REJECTS:
                    reason = next(k for k, v in dec.counters.items() if v != seen[k])
                    rejected.append({'frame': n, 't_s': ts, 'id': f'0x{msg.arbitration_id:03X}', 'reason': reason})
                seen = dict(dec.counters)
            if n % drain_every == 0:
                drain()
                if progress is not None and time.monotonic() >= next_report:
                    progress(n, ts - origin)
                    next_report = time.monotonic() + progress_every
    finally:
        reader.stop()
    drain()
    values, problems = core.health(now[0])
    overflow = {k: v for k, v in values.items() if k.startswith('queue_overflow_') and v}
    if overflow:
        raise RuntimeError(f'{path}: CanBridgeCore queues overflowed while reading ({overflow}): drain more often')
    if values['handler_errors']:
        raise RuntimeError(f'{path}: CanBridgeCore failed on {values["handler_errors"]} frames: '
                           f'{values["last_handler_error"]}')
    origin = 0.0 if origin is None else origin
    sensors = {}
    for sensor in _SENSORS:
        e = edges[sensor]
        sensors[sensor] = SensorEdges(np.array([x.stamp_ns for x in e], dtype=np.int64) * 1e-9 - origin,
                                      np.array([x.angle for x in e], dtype=float),
                                      np.array([x.next_angle for x in e], dtype=float))
    log = CanLog(path=path, dbc_path=dbc_path, vehicle=vehicle, time_origin=origin, edges=sensors,
                 ecs_t=np.array([s.stamp_ns for s in ecs], dtype=np.int64) * 1e-9 - origin,
                 ecs_u=np.array([s.torque_request for s in ecs], dtype=float),
                 ecs_torque=np.array([s.engine_torque for s in ecs], dtype=float),
                 frames=n, health=values, problems=problems, rejected_frames=rejected,
                 chain_counters=_chain_counters(core), timestamps_backwards=backwards,
                 wall_s=time.monotonic() - wall)
    _check_usable(log)
    return log


def _check_usable(log: CanLog) -> None:
    """Refuse a log that gives too little to estimate on, saying which stream and why."""
    h = log.health
    missing = []
    for sensor, frame in (('engine', 'ENGINE_PULSES'), ('wheel', 'WHEEL_PULSES')):
        if len(log.edges[sensor].t) < 3:
            why = f'{h.get(f"accepted_{frame}", 0)} {frame} frames accepted'
            if sensor == 'engine' and log.vehicle.engine_missing_teeth:
                why += (f', {log.chain_counters["engine_waiting_for_sync"]} stamped edges waiting for the '
                        f'{log.vehicle.engine_teeth}-{log.vehicle.engine_missing_teeth} gap phase (found only at '
                        'low speed, fewer than one edge per frame; vehicle file right?)')
            missing.append(f'{len(log.edges[sensor].t)} {sensor} edges decoded ({why})')
    if len(log.ecs_t) < 1:
        missing.append(f'no ECS_TORQUE sample ({h.get("accepted_ECS_TORQUE", 0)} frames accepted)')
    if missing:
        rejects = {k[len('rejected_'):]: v for k, v in h.items() if k.startswith('rejected_') and v}
        raise CanLogError(f'{log.path}: nothing to estimate on: ' + '; '.join(missing)
                          + f' in {log.frames} frames' + (f'; frames rejected: {rejects}' if rejects else '')
                          + ' (a log of the frames of the DBC, 0x100/0x101/0x110?)')


def print_progress(frames: int, log_s: float) -> None:
    """A progress line on stderr: frames read, log seconds covered."""
    print(f'reading CAN log: {frames} frames, {log_s:.1f} s of log', file=sys.stderr, flush=True)
