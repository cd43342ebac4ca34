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
from array import array
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Dict, List, Optional, Union

import numpy as np

from backlash_common.vehicle import Vehicle

from .quality import DEGRADED, INVALID, LEVELS, OK, Check, QualityThresholds, Verdict

if TYPE_CHECKING:
    from .can_bridge_core import CanBridgeCore

__all__ = ['CAN_LOG_EXTENSIONS', 'CanLog', 'CanLogError', 'SensorEdges', 'is_can_log', 'read_can_log',
           'MAX_LISTED_REJECTS', 'print_progress', 'can_log_verdict', 'tooth_pattern_note']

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


class SensorEdges:
    """The stamped edges of one sensor: arrays, or a column store on disk (a long log, read in blocks).

    Attributes
    ----------
    t : ndarray of float
        Edge times (s, on the log's time base minus the origin), increasing.
    angle : ndarray of float
        Tooth angles (rad, cumulative, increasing).
    next_angle : ndarray of float
        The prefilter's bound after each edge: the next stamped edge's angle, or for the
        latest of a frame the next real tooth's (rad).
    count : int
        Edges.
    first, last : float
        First and last edge time (s; NaN without edges).

    With a store, ``t``, ``angle`` and ``next_angle`` load the whole column (8 bytes an edge);
    :meth:`blocks` gives the edges a block at a time.
    """

    _COLUMNS = ('t', 'angle', 'next_angle')

    def __init__(self, t=None, angle=None, next_angle=None, *, store=None):
        self._store = store
        if store is None:
            self._cols = {'t': np.asarray(t, dtype=float), 'angle': np.asarray(angle, dtype=float),
                          'next_angle': np.asarray(next_angle, dtype=float)}
            self.count = len(self._cols['t'])
            self.first = float(self._cols['t'][0]) if self.count else math.nan
            self.last = float(self._cols['t'][-1]) if self.count else math.nan
        else:
            self.count = store.rows
            self.first = store.first()['t'] if self.count else math.nan
            self.last = store.last()['t'] if self.count else math.nan

    def _col(self, name: str) -> np.ndarray:
        return self._cols[name] if self._store is None else self._store[name]

    t = property(lambda self: self._col('t'))
    angle = property(lambda self: self._col('angle'))
    next_angle = property(lambda self: self._col('next_angle'))

    def blocks(self):
        """(t, angle, next_angle) arrays in time order: all at once, or a store's blocks."""
        if self._store is None:
            yield self._cols['t'], self._cols['angle'], self._cols['next_angle']
            return
        from .drive_input import EDGE_BLOCK
        for c in self._store.chunks(rows=EDGE_BLOCK):
            yield c['t'], c['angle'], c['next_angle']

    def close(self) -> None:
        """Delete the store's file (nothing for arrays)."""
        if self._store is not None:
            self._store.close()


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

    def close(self) -> None:
        """Delete the spilled edges (idempotent)."""
        for e in self.edges.values():
            e.close()

    def stamped_share(self, sensor: str) -> float:
        """Stamped edges / edges counted of a sensor (-): the share the estimators see one by one."""
        stamped = int(self.health.get(f'edges_{sensor}', 0))
        total = stamped + int(self.health.get(f'unstamped_edges_{sensor}', 0))
        return stamped / total if total else 0.0

    def spans(self) -> dict:
        """First and last time (s, from the origin) of the decoded edges and ECS samples, by frame name."""
        out = {frame: (self.edges[s].first, self.edges[s].last)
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
                'edges': {s: int(self.edges[s].count) for s in _SENSORS},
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
    dbc_path = Path(dbc) if dbc is not None else default_dbc_path()
    decode = _LogDecode(path, load_dbc(dbc_path), vehicle)
    try:
        decode.read(int(drain_every), progress, progress_every)
        log = decode.log(dbc_path, wall)
        _check_usable(log)
    except BaseException:
        decode.close()
        raise
    return log


class _LogDecode:
    """The frames of a log through :class:`CanBridgeCore`; the decoded edges into stores at each drain
    (a one-hour log has millions of edges: they never sit in memory as objects)."""

    def __init__(self, path: Path, db, vehicle: Vehicle):
        from .can_bridge_core import CanBridgeCore
        from .column_store import ColumnStore
        self.path, self.vehicle = path, vehicle
        self.now = [0]
        self.core = CanBridgeCore(db, vehicle, now_ns=lambda: self.now[0])
        self.stores = {s: ColumnStore(SensorEdges._COLUMNS) for s in _SENSORS}
        self.ecs_ns, self.ecs_u, self.ecs_tq = array('q'), array('d'), array('d')
        self.rejected: List[dict] = []
        self.frames = 0
        self.backwards = 0
        self.origin: Optional[float] = None

    def drain(self) -> None:
        core, o = self.core, (0.0 if self.origin is None else self.origin)
        for sensor in core.chains:              # a second wheel (WHEEL2_PULSES) is drained, not used
            taken = core.take_edges(sensor)
            if sensor in self.stores and taken:
                self.stores[sensor].append(np.column_stack([
                    np.array([x.stamp_ns for x in taken], dtype=np.int64) * 1e-9 - o,
                    np.array([x.angle for x in taken], dtype=float),
                    np.array([x.next_angle for x in taken], dtype=float)]))
        for x in core.take_ecs():
            self.ecs_ns.append(x.stamp_ns)
            self.ecs_u.append(x.torque_request)
            self.ecs_tq.append(x.engine_torque)
        core.take_pedal()

    def read(self, drain_every: int, progress, progress_every: float) -> None:
        path, core = self.path, self.core
        dec = core.decoder
        last, rejects = -math.inf, 0
        seen = dict(dec.counters)
        next_report = time.monotonic() + progress_every
        reader = _reader(path)
        try:
            it = iter(reader)
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - a truncated BLF, a malformed line, ...
                    raise CanLogError(f'{path}: unreadable after frame {self.frames}: {type(exc).__name__}: '
                                      f'{exc}') from None
                self.frames += 1
                n = self.frames
                ts = float(msg.timestamp)
                if self.origin is None:
                    self.origin = math.floor(ts) if ts > 0 else 0.0
                if ts < last:
                    self.backwards += 1
                last = ts
                self.now[0] = round(ts * 1e9)
                core.on_message_received(msg)
                total = sum(dec.counters.values())
                if total != rejects:
                    rejects = total
                    if len(self.rejected) < MAX_LISTED_REJECTS:
                        reason = next(k for k, v in dec.counters.items() if v != seen[k])
                        self.rejected.append({'frame': n, 't_s': ts, 'id': f'0x{msg.arbitration_id:03X}',
                                              'reason': reason})
                    seen = dict(dec.counters)
                if n % drain_every == 0:
                    self.drain()
                    if progress is not None and time.monotonic() >= next_report:
                        progress(n, ts - self.origin)
                        next_report = time.monotonic() + progress_every
        finally:
            reader.stop()
        self.drain()

    def log(self, dbc_path: Path, wall: float) -> CanLog:
        values, problems = self.core.health(self.now[0])
        overflow = {k: v for k, v in values.items() if k.startswith('queue_overflow_') and v}
        if overflow:
            raise RuntimeError(f'{self.path}: CanBridgeCore queues overflowed while reading ({overflow}): drain '
                               'more often')
        if values['handler_errors']:
            raise RuntimeError(f'{self.path}: CanBridgeCore failed on {values["handler_errors"]} frames: '
                               f'{values["last_handler_error"]}')
        origin = 0.0 if self.origin is None else self.origin
        ecs_ns = np.frombuffer(self.ecs_ns, dtype=np.int64) if len(self.ecs_ns) else np.zeros(0, dtype=np.int64)
        return CanLog(path=self.path, dbc_path=dbc_path, vehicle=self.vehicle, time_origin=origin,
                      edges={s: SensorEdges(store=st) for s, st in self.stores.items()},
                      ecs_t=ecs_ns * 1e-9 - origin, ecs_u=np.array(self.ecs_u, dtype=float),
                      ecs_torque=np.array(self.ecs_tq, dtype=float), frames=self.frames, health=values,
                      problems=problems, rejected_frames=self.rejected, chain_counters=_chain_counters(self.core),
                      timestamps_backwards=self.backwards, wall_s=time.monotonic() - wall)

    def close(self) -> None:
        for st in self.stores.values():
            st.close()


def _check_usable(log: CanLog) -> None:
    """Refuse a log that gives too little to estimate on, saying which stream and why."""
    h = log.health
    missing = []
    for sensor, frame in (('engine', 'ENGINE_PULSES'), ('wheel', 'WHEEL_PULSES')):
        if log.edges[sensor].count < 3:
            why = f'{h.get(f"accepted_{frame}", 0)} {frame} frames accepted'
            if sensor == 'engine' and log.vehicle.engine_missing_teeth:
                why += (f', {log.chain_counters["engine_waiting_for_sync"]} stamped edges waiting for the '
                        f'{log.vehicle.engine_teeth}-{log.vehicle.engine_missing_teeth} gap phase (found only at '
                        'low speed, fewer than one edge per frame; vehicle file right?)')
            missing.append(f'{log.edges[sensor].count} {sensor} edges decoded ({why})')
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


def tooth_pattern_note(log: CanLog, prefilter: dict) -> dict:
    """Per sensor: is the tooth pattern learnt, and on which share of the edges (a CAN log stamps only some)."""
    out = {}
    for sensor in ('engine', 'wheel'):
        learn = bool((prefilter.get(sensor) or {}).get('learn_pattern', False))
        share = log.stamped_share(sensor)
        if not learn:
            text = 'not learnt (prefilter.%s.learn_pattern off)' % sensor
        elif share >= 0.999:
            text = 'learnt on every edge (each edge stamped)'
        else:
            text = (f'learnt on the stamped edges only, {100 * share:.0f} % of the edges (the others share a '
                    '1 ms frame with a later edge and carry no time): the fit window spans more than a revolution')
        out[sensor] = {'learn_pattern': learn, 'stamped_share': share, 'text': text}
    return out


def can_log_verdict(verdict: Verdict, log: CanLog, th: QualityThresholds) -> Verdict:
    """The gates of a CAN log: ``ecs_speed`` not applicable, ``can_frames`` added."""
    na = Check('ecs_speed', OK, 'not applicable: the ECS_TORQUE frames are received on the clock of the pulse '
                                'frames (no ECS clock to align) and carry no engine speed')
    checks = [na if c.gate == 'ecs_speed' else c for c in verdict.checks] + [_can_frames_check(log, th)]
    return Verdict(max((c.level for c in checks), key=LEVELS.index), checks)


def _can_frames_check(log: CanLog, th: QualityThresholds) -> Check:
    """Frames missing from the pulse and ECS streams (rejected or not in the log), re-bases and resets."""
    h = log.health
    names = ('ENGINE_PULSES', 'WHEEL_PULSES', 'ECS_TORQUE')
    lost = sum(int(h.get(f'lost_{n}', 0)) for n in names)
    accepted = sum(int(h.get(f'accepted_{n}', 0)) for n in names)
    share = lost / (accepted + lost) if accepted + lost else 1.0
    rejects = {k[len('rejected_'):]: v for k, v in h.items()
               if k.startswith('rejected_') and v and k != 'rejected_unknown_id'}
    resets = sum(int(h.get(f'{k}_{s}', 0)) for k in ('decoder_resets', 'timer_resets') for s in ('engine', 'wheel'))
    text = (f'{log.frames} frames read; {lost} missing from the pulse and ECS streams ({100 * share:.3f} %, '
            f'limits {100 * th.edge_share_degraded:g} / {100 * th.edge_share_invalid:g} %); rejected: '
            + (', '.join(f'{v} {k}' for k, v in rejects.items()) or 'none'))
    if h.get('rejected_unknown_id'):
        text += f'; {h["rejected_unknown_id"]} frames of other ids ignored'
    if log.rejected_frames:
        r = log.rejected_frames[0]
        text += f' (first: frame {r["frame"]} of the log, id {r["id"]}, t = {r["t_s"]:.6f} s, {r["reason"]})'
    level = OK
    if share > th.edge_share_invalid:
        level = INVALID
    elif share > th.edge_share_degraded:
        level = DEGRADED
    if resets:
        text += f'; {resets} decoder or timer resets (stream re-based: the angle turned meanwhile is unknown)'
        level = max(level, DEGRADED, key=LEVELS.index)
    return Check('can_frames', level, text, share)
