"""A recorded rosbag2 bag as the estimator chain's input (``replay BAG``).

The bag's sensor and ECS topics (:data:`~backlash_common.bag_topics.ESTIMATOR_INPUTS`) become a
:class:`~.drive_input.DriveInput`, the same object a raw pulse data set folder gives (the edges and
the truth spilled to column stores on disk as they are read: a long bag is held in blocks), so the
offline replay runs the very same path (prefilters, size and state estimators, quality verdict, plots):

- ``powertrain/engine/pulses``, ``powertrain/wheel/pulses`` (PulseEvents batches): the edges'
  stamps (``edge_stamps_ns``), in message order, form ``engine_t`` / ``wheel_t``; the tooth counts
  of the messages must match the vehicle file's (else the error names both). Batches with tooth
  indexes (``edge_teeth``: a CAN bridge's counted pulses, one stamped edge per frame, the others only
  counted) give :attr:`BagDrive.counted` instead: per stamped edge its angle by eq. 8,
  theta = 2 pi n / N, from the bridge's tooth index n, and the next real tooth's angle as the
  prefilter's bound (the missing teeth skipped), as the CAN-log replay does with the frames; the
  chain then runs on those edges (:meth:`~.chain.EstimatorChain.run_angles`). An edge not after the
  previous one (stamp or index) is dropped and counted, as the node drops it; a bag mixing batches
  with and without tooth indexes is an error naming the message;
- ``powertrain/engine/torque`` (EngineTorque): the ECS log (header stamp, torque_request,
  engine_torque, engine_speed);
- ``sim/truth`` (PlantTruth, a simulation's), when recorded: ``truth`` for the estimation metrics;
- ``estimation/backlash/size`` (BacklashSize), when recorded: the live estimates, returned apart
  (:attr:`BagDrive.live_size`) so a replay can be compared with what the graph estimated.

Times are seconds from the first edge's stamp floored to a whole second (``time_origin_ns``), as
the nodes' cores count them. Every value is checked (stamps increasing, finite numbers, counts):
a bag with a missing or empty input topic, a corrupt message, or stamps going backwards stops with
a :class:`~.dataset_io.DatasetError` naming the bag, topic and message.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from backlash_common.bag import BagError, open_bag
from backlash_common.bag_topics import ESTIMATOR_INPUTS
from backlash_common.vehicle import Vehicle, load_vehicle, reference_vehicle_path

from .dataset_io import DatasetError
from .drive_input import DriveInput, Edges

__all__ = ['BagDrive', 'read_bag', 'bag_summary']

_TRUTH = ('theta_m', 'omega_m', 'theta_l', 'omega_l', 'theta_b', 'theta_d', 'alpha')


@dataclasses.dataclass
class BagDrive:
    """A bag read for the estimator chain.

    Attributes
    ----------
    dataset : DriveInput
        Edges, ECS log, vehicle and (if recorded) truth, times in s from ``time_origin_ns``; the edges
        and the truth in column stores on disk (:meth:`close` deletes them).
    time_origin_ns : int
        The stamp (ns) that is t = 0.
    topics : dict
        ``topic -> (msgtype, messages)`` of the whole bag.
    recovered : str
        Empty for a cleanly closed bag; else how it was read.
    live_size : dict of ndarray or None
        ``t, alpha_hat, alpha_hat_filtered, traverses`` of the recorded ``estimation/backlash/size``.
    counted : dict or None
        A CAN bridge's bag (counted pulses): per sensor (``'engine'``, ``'wheel'``) a
        :class:`~.can_replay.SensorEdges` of the stamped edges (``t`` s from the origin, as
        ``dataset.engine_t``; ``angle``, ``next_angle`` rad); None when every edge is stamped.
    dropped : dict of int
        Counted bag: per sensor the edges dropped for a stamp or tooth index not after the previous one;
        any bag: ``'ecs'``, the ECS samples dropped for a stamp not after the previous one (absent: none).
    """

    dataset: DriveInput
    time_origin_ns: int
    topics: Dict[str, tuple]
    recovered: str
    live_size: Optional[Dict[str, np.ndarray]]
    counted: Optional[dict] = None
    dropped: Dict[str, int] = dataclasses.field(default_factory=dict)

    def close(self) -> None:
        """Delete the spilled edges and truth (idempotent)."""
        self.dataset.close()

    def chain_counters(self) -> dict:
        """Counters of a counted bag for the quality gates (``engine_counted``: the tooth indexes came
        from the sender's decoder, which synchronised on the gap; no edge lost or spurious here)."""
        if self.counted is None:
            return {}
        out = {}
        for sensor, e in self.counted.items():
            out.update({f'{sensor}_accepted': int(e.count), f'{sensor}_counted': 1, f'{sensor}_lost': 0,
                        f'{sensor}_spurious': 0, f'{sensor}_duplicates': 0,
                        f'{sensor}_backwards': int(self.dropped.get(sensor, 0))})
        return out


def _stamp(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class _Spill:
    """Edge rows into a column store a batch at a time (t s from the origin; with tooth indexes also the
    angle and the next real tooth's angle, as :func:`counted_edges`)."""

    def __init__(self, vehicle: Vehicle, sensor: str):
        self.teeth = vehicle.engine_teeth if sensor == 'engine' else vehicle.wheel_teeth
        self.missing = vehicle.engine_missing_teeth if sensor == 'engine' else 0
        self.parts, self.teeth_parts, self.n = [], [], 0
        self.store = None
        self.counted = None

    def add(self, stamps: np.ndarray, teeth: Optional[np.ndarray]) -> None:
        self.parts.append(stamps)
        if teeth is not None:
            self.teeth_parts.append(teeth)
        self.n += len(stamps)

    def flush(self, origin: Optional[int], force: bool = False) -> None:
        if origin is None or not self.parts or (self.n < 65536 and not force):
            return
        from .column_store import ColumnStore
        t = (np.concatenate(self.parts) - origin) * 1e-9
        if self.counted:
            e = counted_edges(t, np.concatenate(self.teeth_parts), self.teeth, self.missing)
            rows = np.column_stack([e.t, e.angle, e.next_angle])
        else:
            rows = t[:, None]
        if self.store is None:
            self.store = ColumnStore(('t', 'angle', 'next_angle') if self.counted else ('t',))
        self.store.append(rows)
        self.parts, self.teeth_parts, self.n = [], [], 0


def _edges(reader, topic: str, vehicle: Vehicle, sensor: str, dropped: Optional[dict] = None,
           origin: Optional[int] = None) -> tuple:
    """The edges of a pulse topic in a column store, the bag's time origin (ns) and whether the sender
    gave tooth indexes (counted pulses; else every edge stamped).

    ``origin``: t = 0 (ns); None: the first edge's second (the engine topic sets it). Counted pulses: an
    edge not after the previous one in stamp or tooth index (the bridge's clock mapping corrected
    backwards, a repeated frame) is dropped, as the node drops it, and counted in ``dropped[sensor]``;
    every edge stamped: an error naming the message.
    """
    want = (vehicle.engine_teeth, vehicle.engine_missing_teeth) if sensor == 'engine' else \
        (vehicle.wheel_teeth, 0)
    spill = _Spill(vehicle, sensor)
    last = last_tooth = None
    counted = None
    n_dropped = 0
    try:
        for k, m in enumerate(reader.messages([topic])):
            msg = m.msg
            if (int(msg.teeth), int(msg.missing_teeth)) != want and sensor == 'engine' or \
                    sensor == 'wheel' and int(msg.teeth) != want[0]:
                raise DatasetError(f'{reader.path}: {topic} message {k}: a {msg.teeth}-tooth wheel with '
                                   f'{msg.missing_teeth} missing teeth, the vehicle file says {want[0]} and {want[1]}')
            s = np.asarray(msg.edge_stamps_ns, dtype=np.int64)
            if len(s) == 0:
                continue
            has_teeth = len(msg.edge_teeth) > 0
            if counted is None:
                counted = spill.counted = has_teeth
            elif has_teeth != counted:
                raise DatasetError(f'{reader.path}: {topic} message {k} (seq {msg.seq}) '
                                   + ('gives' if has_teeth else 'lacks') + ' tooth indexes (edge_teeth), the '
                                   'messages before it ' + ('did not' if has_teeth else 'did')
                                   + ': two senders on one topic?')
            if has_teeth:
                n = np.asarray(msg.edge_teeth, dtype=np.int64)
                if len(n) != len(s):
                    raise DatasetError(f'{reader.path}: {topic} message {k} (seq {msg.seq}): {len(n)} tooth '
                                       f'indexes for {len(s)} edges')
                keep = []
                for j in range(len(s)):
                    if (last is None or s[j] > last) and (last_tooth is None or n[j] > last_tooth):
                        keep.append(j)
                        last, last_tooth = int(s[j]), int(n[j])
                n_dropped += len(s) - len(keep)
                if not keep:
                    continue
                s, n = s[keep], n[keep]
            else:
                if np.any(np.diff(s) <= 0) or (last is not None and s[0] <= last):
                    raise DatasetError(f'{reader.path}: {topic} message {k} (seq {msg.seq}): edge stamps not '
                                       'strictly increasing')
                last = int(s[-1])
                n = None
            if origin is None:
                origin = int(s[0]) // 1_000_000_000 * 1_000_000_000
            spill.add(s, n)
            spill.flush(origin)
        if spill.store is None and not spill.parts:
            raise DatasetError(f'{reader.path}: {topic} holds no tooth edge')
        spill.flush(origin, force=True)
    except BaseException:
        if spill.store is not None:
            spill.store.close()
        raise
    if dropped is not None:
        dropped[sensor] = n_dropped
    return spill.store, origin, bool(counted)


def counted_edges(t: np.ndarray, teeth: np.ndarray, n_teeth: int, missing: int):
    """Stamped edges with tooth indexes as :class:`~.can_replay.SensorEdges` (eq. 8).

    ``angle = 2 pi n / N``; ``next_angle``: the next real tooth after n, the ``missing`` teeth after
    tooth ``N - missing - 1`` skipped (tooth 0 follows the gap), as the nodes' channel bounds it.
    """
    from .can_replay import SensorEdges
    pitch = 2.0 * math.pi / n_teeth
    n = np.asarray(teeth, dtype=np.int64)
    nxt = n + 1
    in_gap = (nxt % n_teeth) >= n_teeth - missing
    nxt = np.where(in_gap, nxt + (n_teeth - nxt % n_teeth), nxt)
    return SensorEdges(np.asarray(t, dtype=float), n * pitch, nxt * pitch)


def _ecs(reader, origin: int, dropped: dict) -> Dict[str, np.ndarray]:
    """The ECS samples; one stamped at or before the previous kept one is dropped, as the estimator
    node's stamp gate drops it, and counted in ``dropped['ecs']``; a torque not finite: an error."""
    rows = []
    last = None
    for k, m in enumerate(reader.messages(['powertrain/engine/torque'])):
        msg = m.msg
        vals = (float(msg.torque_request), float(msg.engine_torque), float(msg.engine_speed))
        if not all(math.isfinite(v) for v in vals[:2]):
            raise DatasetError(f'{reader.path}: powertrain/engine/torque message {k} (counter {msg.counter}): '
                               f'torque not finite ({vals[0]}, {vals[1]})')
        stamp = _stamp(msg)
        if last is not None and stamp <= last:
            dropped['ecs'] = dropped.get('ecs', 0) + 1
            continue
        last = stamp
        rows.append(((stamp - origin) * 1e-9,) + vals)
    a = np.array(rows, dtype=float).reshape(-1, 4)
    return {'t': a[:, 0], 'torque_request': a[:, 1], 'engine_torque': a[:, 2], 'engine_speed': a[:, 3]}


def _truth(reader, origin: int):
    """The plant's truth batches (PlantTruth: columns of simulated time since ``epoch_ns``) in a column
    store, in time order (batches out of order, rare: sorted in memory, stably)."""
    if reader.topics.get('sim/truth', ('', 0))[1] == 0:
        return None
    from .column_store import ColumnStore
    names = ('t',) + _TRUTH
    store = ColumnStore(names)
    try:
        last, ordered = -math.inf, True
        for m in reader.messages(['sim/truth']):
            msg = m.msg
            t = (int(msg.epoch_ns) - origin) * 1e-9 + np.asarray(msg.t, dtype=float)
            if not len(t):
                continue
            cols = [t] + [np.asarray(getattr(msg, k), dtype=float) for k in _TRUTH[:-1]] + \
                [np.full(len(t), float(msg.alpha))]
            store.append(np.column_stack(cols))
            ordered = ordered and bool(t[0] >= last) and bool(np.all(np.diff(t) >= 0))
            last = float(t[-1])
        if not ordered:
            cols = {k: store[k] for k in names}
            order = np.argsort(cols['t'], kind='stable')
            store.close()
            store = ColumnStore(names)
            store.append(np.column_stack([cols[k][order] for k in names]))
    except BaseException:
        store.close()
        raise
    return store


def _live_size(reader, origin: int) -> Optional[Dict[str, np.ndarray]]:
    if reader.topics.get('estimation/backlash/size', ('', 0))[1] == 0:
        return None
    rows = [((_stamp(m.msg) - origin) * 1e-9, m.msg.alpha_hat, m.msg.alpha_hat_filtered, m.msg.traverses)
            for m in reader.messages(['estimation/backlash/size'])]
    a = np.array(rows, dtype=float)
    return {'t': a[:, 0], 'alpha_hat': a[:, 1], 'alpha_hat_filtered': a[:, 2], 'traverses': a[:, 3]}


def read_bag(path: Path, vehicle_file: Optional[Path] = None) -> BagDrive:
    """Read a bag for the estimator chain (see the module docstring).

    Parameters
    ----------
    path : Path
        The bag folder (or its one .mcap / .db3 file).
    vehicle_file : Path, optional
        The estimators' vehicle model; default ``BAG/vehicle.yaml`` when the bag folder has one, else
        the reference car (as the nodes' default ``vehicle_file``).

    Raises
    ------
    DatasetError
        A missing or empty input topic, a corrupt message, inconsistent stamps or tooth counts.
    """
    path = Path(path)
    try:
        reader = open_bag(path)
        reader.require(ESTIMATOR_INPUTS, 'the estimator chain')
    except BagError as exc:
        raise DatasetError(str(exc)) from None
    folder = path if path.is_dir() else path.parent
    if vehicle_file is None:
        vehicle_file = folder / 'vehicle.yaml' if (folder / 'vehicle.yaml').is_file() else reference_vehicle_path()
    vehicle = load_vehicle(vehicle_file, purpose='offline')
    stores = []
    try:
        dropped: dict = {}
        eng, origin, eng_counted = _edges(reader, 'powertrain/engine/pulses', vehicle, 'engine', dropped)
        stores.append(eng)
        whl, _, whl_counted = _edges(reader, 'powertrain/wheel/pulses', vehicle, 'wheel', dropped, origin)
        stores.append(whl)
        if eng_counted != whl_counted:
            raise DatasetError(f'{reader.path}: only the ' + ('engine' if eng_counted else 'wheel')
                               + ' pulses give tooth indexes (edge_teeth): two kinds of sender in one bag')
        ecs = _ecs(reader, origin, dropped)
        truth = _truth(reader, origin)
        if truth is not None:
            stores.append(truth)
        live = _live_size(reader, origin)
    except BagError as exc:
        for st in stores:
            st.close()
        raise DatasetError(str(exc)) from None
    except BaseException:
        for st in stores:
            st.close()
        raise
    speed = ecs['engine_speed']
    ds = DriveInput(folder, folder.name, vehicle, Path(vehicle_file), Edges(store=eng), Edges(store=whl), ecs,
                    bool(np.any(np.isfinite(speed)) and np.any(speed != 0)), truth, {}, stores)
    counted = None
    if eng_counted:
        from .can_replay import SensorEdges
        counted = {'engine': SensorEdges(store=eng), 'wheel': SensorEdges(store=whl)}
    return BagDrive(ds, origin, dict(reader.topics), reader.recovered, live, counted, dropped)


def bag_summary(bag: BagDrive, columns: Dict[str, np.ndarray]) -> dict:
    """What summary.json says of a bag input: topics and counts, recovery, and the live comparison.

    Parameters
    ----------
    bag : BagDrive
        The bag read by :func:`read_bag`.
    columns : dict of ndarray
        The offline chain's columns (``t`` in s, ``alpha_hat`` in rad).

    Returns
    -------
    dict
        ``topics`` (message count per topic), ``recovered`` (empty for a cleanly closed bag),
        ``time_origin_ns``, ``ecs_dropped_backwards`` (ECS samples stamped at or before the previous one,
        dropped); with the live ``estimation/backlash/size`` recorded, ``live``: its last
        ``alpha_hat`` (rad), the offline one, and the largest difference (rad) over the live estimates
        inside the offline time span (the offline alpha_hat interpolated at their stamps).
    """
    out = {'topics': {t: int(n) for t, (_, n) in sorted(bag.topics.items())}, 'recovered': bag.recovered,
           'time_origin_ns': int(bag.time_origin_ns), 'ecs_dropped_backwards': int(bag.dropped.get('ecs', 0))}
    live, t = bag.live_size, np.asarray(columns.get('t', ()), dtype=float)
    if live is not None and len(live['t']) and len(t):
        inside = (live['t'] >= t[0]) & (live['t'] <= t[-1])
        diff = np.abs(live['alpha_hat'][inside] - np.interp(live['t'][inside], t, columns['alpha_hat']))
        out['live'] = {'alpha_hat_final': float(live['alpha_hat'][-1]),
                       'offline_alpha_hat_final': float(columns['alpha_hat'][-1]),
                       'alpha_hat_max_abs_diff_rad': float(diff.max()) if len(diff) else None,
                       'compared_estimates': int(inside.sum())}
    return out
