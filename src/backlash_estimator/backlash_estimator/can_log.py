"""``can_log``: a raw pulse data set written as a CAN log of the vehicle contract (issue 11, section 5), ROS-free.

The frames are those a sensor ECU and the ECS would have put on the bus
during the drive of the data set (SPEC section 3), in the layout of
``config/can/backlash.dbc`` (docs/can.md), written with python-can's log
writers, chosen by the file's extension (:data:`LOG_EXTENSIONS`):
``.log`` (candump / ``can.CanutilsLogWriter``), ``.asc`` (Vector ASCII,
``can.ASCWriter``), ``.blf`` (Vector binary, ``can.BLFWriter``).

- Every 1 ms (a send tick on the data set's time base, from the first
  millisecond after the first edge to the one after the last):
  ``ENGINE_PULSES`` and ``WHEEL_PULSES`` with the cumulative edge count
  (mod 2^16) and the time of the latest edge up to the tick on the sensor
  ECU's free-running microsecond timer (:class:`~backlash_common.can_frames.EcuTimer`:
  offset and drift, wraps at 2^32 us), built by
  :class:`~backlash_common.can_frames.PulseFrames` exactly as the CAN plant
  builds them; both wheels on one sensor ECU (one timer). Before a sensor's
  first edge its frame carries the timer at time 0.
- At each ECS sample: ``ECS_TORQUE`` (``TorqueRequest``, ``EngineTorque``,
  0.1 Nm, saturated to +-3276.7 Nm). The ECS log's own clock is first
  aligned to the pulses as the replay aligns it (Paper VI section 3.3,
  :func:`backlash_estimator.ecs_sync.estimate_ecs_offset`, when the ECS log
  has ``engine_speed``; ``ecs_sync=False`` keeps the stamps): on a bus the
  frames are received on one clock. The ECS_TORQUE frame has no speed
  signal, so a CAN log carries no ECS speed.
- AliveCounter (+1 mod 16 per frame of an id) and CRC-8 SAE J1850 as the
  bridge checks them (:class:`~backlash_common.can_codec.FrameEncoder`).
- The receive time of each frame (``msg.timestamp``) is its send tick (or
  ECS sample time) plus ``time_offset``, without bus delay; the frames are
  written in receive-time order (at equal times the pulse frames first).

What the sensor ECU counts
--------------------------
``EdgeCount`` counts the wheel's real teeth (docs/can.md). A data set's
edges are what the sensor's wire carried, with rare spurious edges
(electrical noise) and lost ones. By default the sensor ECU is modelled
with tooth validation, as a crank-signal decoder has: the edges go through
the project's tooth decoder (:class:`backlash_estimator.pulses.PulseDecoder`,
the raw replay's): spurious edges are not counted, a lost tooth is counted
at its interpolated time, the missing teeth of a 60-2 gap are not counted
(:func:`real_teeth`). ``count_every_edge=True`` counts every data-set edge
instead (a sensor ECU without validation): each spurious or lost edge then
shifts the count for good, which the counted decoder of the bridge cannot
see at speed (only its low-speed gap check can re-place the gap): measured
on ``external_drive_a`` (5 spurious and 2 lost engine edges after the gap
phase was found), alpha_hat 11 % low and the replay's verdict ``invalid``.

Command line::

    python -m backlash_estimator.can_log DATASET --out FILE.blf [--ecu-offset-us N] [--ecu-drift-ppm X] [--force]

The log is written whole or not at all (a temporary file beside it, renamed
at the end); an existing file needs ``--force``. Replay it with
``python -m backlash_estimator.replay FILE.blf --vehicle DATASET/vehicle.yaml
--out DIR``. Cost here: 40 s of drive (84 000 frames) in about 2 s.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import can
import numpy as np

from backlash_common.can_codec import FrameEncoder, load_dbc

from backlash_common.can_frames import TIMER_MODULUS, EcuTimer, PulseFrames, clamp_torque

__all__ = ['LOG_EXTENSIONS', 'TICK_NS', 'real_teeth', 'iter_frames', 'write_log', 'check_log_path', 'main', 'cli']

#: file extensions of the logs written (python-can writers chosen by ``can.Logger``)
LOG_EXTENSIONS = ('.log', '.asc', '.blf')
#: send period of the pulse frames (ns)
TICK_NS = 1_000_000
_NS = 1_000_000_000


def check_log_path(path, force: bool = False) -> Path:
    """Refuse a log path before any work: a wrong extension, a folder, or an existing file without ``force``.

    Parameters
    ----------
    path : path-like
        The log file to write.
    force : bool
        Replace an existing file.

    Returns
    -------
    Path
        The path.

    Raises
    ------
    ValueError
        The message names the file and what to do.
    """
    out = Path(path)
    if out.suffix.lower() not in LOG_EXTENSIONS:
        raise ValueError(f'{out}: unknown CAN log extension {out.suffix!r}; use one of '
                         f'{", ".join(LOG_EXTENSIONS)} (candump, Vector ASC, Vector BLF)')
    if out.is_dir():
        raise ValueError(f'{out}: is a folder, expected a CAN log file path')
    if out.exists() and not force:
        raise ValueError(f'{out}: exists; use --force to replace it')
    return out


def real_teeth(stamps_ns: Sequence[int], teeth: int, missing: int, name: str = '',
               timer_resolution: float = 0.0) -> Tuple[List[int], Dict[str, int]]:
    """The edges a sensor ECU with tooth validation counts: real teeth, spurious edges dropped, lost ones added.

    The data set's edges go through :class:`backlash_estimator.pulses.PulseDecoder` one by one. Its
    accepted edges are real teeth. Of the teeth it re-inserts (interpolated stamps) the missing teeth
    of the gap are not counted and the others (lost edges) are. A re-inserted tooth is in the gap when
    it lies where the decoder places the gap: after each edge, its ``next_angle`` says whether that edge
    is the tooth before the gap (``missing + 1`` pitches to the next real tooth); teeth decoded before the
    first such edge are classified with the first gap position found. Without a gap position (the
    decoder never synchronised) only the accepted edges are counted.

    Parameters
    ----------
    stamps_ns : sequence of int
        Edge stamps (ns), increasing.
    teeth, missing : int
        Teeth per revolution including the missing ones, missing teeth (-).
    name : str
        Sensor name, for the decoder's messages.
    timer_resolution : float
        Stamp resolution (s), as the decoder takes it.

    Returns
    -------
    stamps : list of int
        The counted teeth's stamps (ns), increasing.
    counters : dict of str to int
        ``edges_in``, ``counted``, ``spurious_dropped``, ``lost_added``, ``gap_teeth`` (re-inserted
        teeth of the gap, not counted), ``unclassified_dropped`` (re-inserted teeth with no gap
        position known).
    """
    from .pulses import PulseDecoder
    dec = PulseDecoder(teeth, missing, name, timer_resolution)
    pitch = 2.0 * math.pi / teeth
    phase: Optional[int] = None       # tooth index (mod teeth) of the first missing tooth
    held: list = []                   # decoded before the first gap position
    out: List[int] = []
    c = {'edges_in': 0, 'counted': 0, 'spurious_dropped': 0, 'lost_added': 0, 'gap_teeth': 0,
         'unclassified_dropped': 0}

    def keep(items) -> None:
        for stamp, angle, virtual in items:
            if virtual:
                if missing and phase is None:
                    c['unclassified_dropped'] += 1
                    continue
                if missing and (round(angle / pitch) - phase) % teeth < missing:
                    c['gap_teeth'] += 1
                    continue
                c['lost_added'] += 1
            out.append(int(stamp))

    for s in stamps_ns:
        c['edges_in'] += 1
        items = dec.push_all([int(s)])
        if missing:
            nxt = dec.next_angle
            if dec.synchronised and nxt is not None and round(nxt / pitch) - dec.last_index == missing + 1:
                phase = (dec.last_index + 1) % teeth
            if phase is None:
                held.extend(items)
                continue
            if held:
                keep(held)
                held = []
        keep(items)
    keep(held + dec.flush())
    c['spurious_dropped'] = int(dec.counters['spurious'])
    c['counted'] = len(out)
    return out, c


def iter_frames(engine_ns: Sequence[int], wheel_ns: Sequence[int], ecs_t: np.ndarray, ecs_u: np.ndarray,
                ecs_torque: np.ndarray, encoder: FrameEncoder, timer: EcuTimer, *, time_offset: float = 0.0,
                counters: Optional[dict] = None,
                progress: Optional[Callable[[float], None]] = None) -> Iterator[can.Message]:
    """The frames of a drive, in receive-time order (see the module docstring).

    Parameters
    ----------
    engine_ns, wheel_ns : sequence of int
        Stamps of the counted edges (ns, data-set time), increasing.
    ecs_t : array of float
        ECS sample times (s, data-set time, on the pulse time base), increasing.
    ecs_u, ecs_torque : array of float
        Torque request and calculated engine torque (Nm).
    encoder : FrameEncoder
        Fills in the AliveCounter and CRC.
    timer : EcuTimer
        The sensor ECU's timer (both wheels).
    time_offset : float
        Added to every receive time (s).
    counters : dict, optional
        Filled in with ``frames_<FRAME>`` and ``torque_saturated`` (ECS values clamped to +-3276.7 Nm).
    progress : callable, optional
        Called with the data-set time reached (s), once per second of it.

    Yields
    ------
    can.Message
        ``timestamp`` the receive time (s).
    """
    c = counters if counters is not None else {}
    for key in ('frames_ENGINE_PULSES', 'frames_WHEEL_PULSES', 'frames_ECS_TORQUE', 'torque_saturated'):
        c.setdefault(key, 0)
    engine, wheel = list(engine_ns), list(wheel_ns)
    firsts = [x[0] for x in (engine, wheel) if x]
    lasts = [x[-1] for x in (engine, wheel) if x]
    k_first = min(firsts) // TICK_NS + 1 if firsts else 1
    k_last = -(-max(lasts) // TICK_NS) if lasts else 0
    ticks = np.arange(k_first, k_last + 1, dtype=np.int64) * TICK_NS
    ie = np.searchsorted(np.asarray(engine, dtype=np.int64), ticks, side='right').tolist()
    iw = np.searchsorted(np.asarray(wheel, dtype=np.int64), ticks, side='right').tolist()
    frames = (PulseFrames('ENGINE_PULSES', timer, 0, False), PulseFrames('WHEEL_PULSES', timer, 0, False))
    ecs_ns = np.round(np.asarray(ecs_t, dtype=float) * _NS).astype(np.int64).tolist()
    ecs_u = np.asarray(ecs_u, dtype=float)
    ecs_torque = np.asarray(ecs_torque, dtype=float)
    j, n_ecs = 0, len(ecs_ns)

    def ecs_frame(k: int) -> can.Message:
        u, tq = float(ecs_u[k]), float(ecs_torque[k])
        if clamp_torque(u) != u or clamp_torque(tq) != tq:
            c['torque_saturated'] += 1
        c['frames_ECS_TORQUE'] += 1
        return encoder.encode('ECS_TORQUE', {'TorqueRequest': clamp_torque(u), 'EngineTorque': clamp_torque(tq)},
                              timestamp=ecs_ns[k] / _NS + time_offset)

    pe = pw = 0
    next_report = (int(ticks[0]) // _NS + 1) * _NS if len(ticks) else 0
    for k, tick in enumerate(ticks.tolist()):
        while j < n_ecs and ecs_ns[j] < tick:
            yield ecs_frame(j)
            j += 1
        frames[0].add(engine[pe:ie[k]])
        frames[1].add(wheel[pw:iw[k]])
        pe, pw = ie[k], iw[k]
        stamp = tick / _NS + time_offset
        for f in frames:
            c[f'frames_{f.name}'] += 1
            yield encoder.encode(f.name, f.signals(), timestamp=stamp)
        if progress is not None and tick >= next_report:
            progress(tick / _NS)
            next_report += _NS
    while j < n_ecs:
        yield ecs_frame(j)
        j += 1


def write_log(dataset, out, *, ecu_offset_us: int = 0, ecu_drift_ppm: float = 0.0, count_every_edge: bool = False,
              ecs_sync: bool = True, time_offset: float = 0.0, dbc=None, force: bool = False,
              progress: Optional[Callable[[float], None]] = None) -> dict:
    """Encode a raw pulse data set into a CAN log (see the module docstring), whole or not at all.

    Parameters
    ----------
    dataset : path-like or Dataset
        The data-set folder (SPEC section 3; read and validated by
        :func:`backlash_estimator.dataset_io.load_dataset`) or a loaded data set.
    out : path-like
        The log file: ``.log``, ``.asc`` or ``.blf`` (:data:`LOG_EXTENSIONS`).
    ecu_offset_us : int
        Sensor ECU timer at data-set time 0 (us), within [0, 2^32).
    ecu_drift_ppm : float
        Its rate error (ppm), within [-1000, 1000].
    count_every_edge : bool
        Count every data-set edge (no tooth validation); default: :func:`real_teeth`.
    ecs_sync : bool
        Align the ECS clock to the pulses first (when the ECS log has ``engine_speed``).
    time_offset : float
        Added to every receive time (s); the receive times must come out > 0.
    dbc : cantools database, optional
        From :func:`~backlash_common.can_codec.load_dbc`; default the project's DBC.
    force : bool
        Replace an existing file.
    progress : callable, optional
        Called with the data-set time encoded (s), about once per second of it.

    Returns
    -------
    dict
        What was written: ``out``, ``frames`` and ``frames_<FRAME>``, ``duration_s``, ``ecu_offset_us``,
        ``ecu_drift_ppm``, ``ecs_offset_s`` (alignment applied, s; None: none), ``teeth_engine`` and
        ``teeth_wheel`` (:func:`real_teeth` counters, or the edges counted), ``torque_saturated``,
        ``wall_s``.

    Raises
    ------
    ValueError
        Bad extension, existing file without ``force``, a missing or invalid data set
        (:class:`~backlash_estimator.dataset_io.DatasetError`, naming the file, row and column),
        receive times not > 0, a bad ECU timer setting.
    """
    from .dataset_io import Dataset, load_dataset
    wall = time.monotonic()
    path = check_log_path(out, force)
    timer = EcuTimer(int(ecu_offset_us), float(ecu_drift_ppm))
    ds = dataset if isinstance(dataset, Dataset) else load_dataset(dataset)
    v = ds.vehicle
    first = min(float(ds.engine_t[0]), float(ds.wheel_t[0]), float(ds.ecs['t'][0])) + time_offset
    if not first > 0:
        raise ValueError(f'{ds.folder}: the first stamp would be received at {first:g} s; CAN receive times must be '
                         '> 0 (a frame stamped 0 counts as unstamped): give a time offset (--time-offset)')
    ecs_t = np.asarray(ds.ecs['t'], dtype=float)
    ecs_offset = None
    if ecs_sync and ds.has_engine_speed:
        from .ecs_sync import estimate_ecs_offset
        sync = estimate_ecs_offset(ds.engine_t, v.engine_teeth, v.engine_missing_teeth, ecs_t,
                                   np.asarray(ds.ecs['engine_speed'], dtype=float))
        if sync.ok:
            ecs_offset = float(sync.offset)
            ecs_t = ecs_t + ecs_offset
    stats: dict = {'out': str(path), 'dataset': str(ds.folder), 'ecu_offset_us': timer.offset_us,
                   'ecu_drift_ppm': timer.drift_ppm, 'ecs_offset_s': ecs_offset, 'time_offset_s': time_offset,
                   'count_every_edge': bool(count_every_edge)}
    counted = {}
    for sensor, t, teeth, missing in (('engine', ds.engine_t, v.engine_teeth, v.engine_missing_teeth),
                                      ('wheel', ds.wheel_t, v.wheel_teeth, 0)):
        ns = np.round(np.asarray(t, dtype=float) * _NS).astype(np.int64).tolist()
        if count_every_edge:
            counted[sensor], stats[f'teeth_{sensor}'] = ns, {'edges_in': len(ns), 'counted': len(ns)}
        else:
            counted[sensor], stats[f'teeth_{sensor}'] = real_teeth(ns, teeth, missing, sensor,
                                                                   v.pulse_timer_resolution)
    encoder = FrameEncoder(load_dbc() if dbc is None else dbc)
    tmp = path.with_name(f'.{path.stem}.partial-{os.getpid()}{path.suffix}')
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = 0
    try:
        with can.Logger(str(tmp)) as writer:
            for msg in iter_frames(counted['engine'], counted['wheel'], ecs_t, ds.ecs['torque_request'],
                                   ds.ecs['engine_torque'], encoder, timer, time_offset=time_offset,
                                   counters=stats, progress=progress):
                writer.on_message_received(msg)
                frames += 1
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    stats['frames'] = frames
    stats['duration_s'] = max(float(ds.engine_t[-1]), float(ds.wheel_t[-1])) + time_offset - first
    stats['wall_s'] = time.monotonic() - wall
    return stats


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from backlash_common.cli import bounded_float, bounded_int, seed_int
    p = argparse.ArgumentParser(prog='python -m backlash_estimator.can_log',
                                description='Encode a raw pulse data set (SPEC section 3) into a CAN log of the '
                                            'frames of config/can/backlash.dbc (candump .log, Vector .asc or .blf, '
                                            'by the extension of --out).')
    p.add_argument('dataset', type=Path, help='raw pulse data set folder')
    p.add_argument('--out', type=Path, required=True, help='CAN log to write: FILE.log, FILE.asc or FILE.blf')
    p.add_argument('--force', action='store_true', help='replace an existing --out file')
    p.add_argument('--seed', type=seed_int(), default=0, help='seed of the random ECU timer offset (default 0)')
    p.add_argument('--ecu-offset-us', type=bounded_int('--ecu-offset-us', 0, TIMER_MODULUS - 1, 'us'), default=None,
                   help='sensor ECU timer at data-set time 0 (us); default random from --seed')
    p.add_argument('--ecu-drift-ppm', type=bounded_float('--ecu-drift-ppm', -1000, 1000, 'ppm'), default=0.0,
                   help='sensor ECU timer rate error (ppm, default 0)')
    p.add_argument('--time-offset', type=bounded_float('--time-offset', -1e10, 1e10, 's'), default=0.0,
                   help='added to every receive time (s, default 0: the data set\'s times; e.g. a Unix time)')
    p.add_argument('--count-every-edge', action='store_true',
                   help='the sensor ECU counts every data-set edge, spurious ones included and lost ones not '
                        '(default: real teeth, validated by the tooth decoder)')
    p.add_argument('--no-ecs-sync', action='store_true', help='keep the ECS stamps (do not align the ECS clock)')
    p.add_argument('--quiet', action='store_true', help='no progress lines')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m backlash_estimator.can_log`` (see the module docstring); exit code 0, 2 on bad input."""
    import random
    from backlash_common.cli import Progress
    from .dataset_io import load_dataset
    args = _parser().parse_args(argv)
    check_log_path(args.out, args.force)                 # before reading the data set
    offset = args.ecu_offset_us if args.ecu_offset_us is not None \
        else random.Random(args.seed).randrange(TIMER_MODULUS)
    if not args.quiet:
        print(f'can_log: checking {args.dataset} ...', file=sys.stderr, flush=True)
    ds = load_dataset(args.dataset)
    prog = None if args.quiet else Progress(max(float(ds.engine_t[-1]), float(ds.wheel_t[-1])), 'encoding')
    stats = write_log(ds, args.out, ecu_offset_us=offset, ecu_drift_ppm=args.ecu_drift_ppm,
                      count_every_edge=args.count_every_edge, ecs_sync=not args.no_ecs_sync,
                      time_offset=args.time_offset, force=args.force, progress=prog)
    if prog is not None:
        prog(prog.total)
    teeth = ', '.join(f'{s}: {stats[f"teeth_{s}"]["counted"]} of {stats[f"teeth_{s}"]["edges_in"]} edges counted'
                      + ('' if args.count_every_edge else
                         f' ({stats[f"teeth_{s}"]["spurious_dropped"]} spurious dropped, '
                         f'{stats[f"teeth_{s}"]["lost_added"]} lost added)') for s in ('engine', 'wheel'))
    ecs = 'not aligned' if stats['ecs_offset_s'] is None else f'aligned by {stats["ecs_offset_s"] * 1e3:+.3f} ms'
    print(f'can_log: wrote {args.out}: {stats["frames"]} frames over {stats["duration_s"]:.1f} s '
          f'({stats["frames_ENGINE_PULSES"]} ENGINE_PULSES, {stats["frames_WHEEL_PULSES"]} WHEEL_PULSES, '
          f'{stats["frames_ECS_TORQUE"]} ECS_TORQUE; ECS clock {ecs}); {teeth}; ECU timer offset {offset} us, '
          f'drift {args.ecu_drift_ppm:g} ppm; {stats["wall_s"]:.1f} s wall')
    if stats['torque_saturated']:
        print(f'can_log: {stats["torque_saturated"]} ECS samples saturated to +-3276.7 Nm', file=sys.stderr)
    print(f'can_log: replay with: python -m backlash_estimator.replay {args.out} --vehicle '
          f'{ds.vehicle_path} --out DIR')
    return 0


def cli() -> None:
    """Console script ``can_log``: :func:`main` under :func:`backlash_common.cli.run_main` (exit codes)."""
    from backlash_common.cli import run_main
    raise SystemExit(run_main(main))


if __name__ == '__main__':
    cli()
