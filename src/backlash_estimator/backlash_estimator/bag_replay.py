"""A recorded rosbag2 bag as the estimator chain's input (``replay BAG``).

The bag's sensor and ECS topics (:data:`~backlash_common.bag_topics.ESTIMATOR_INPUTS`) become a
:class:`~.dataset_io.Dataset`, the same object a raw pulse data set folder gives, so the offline
replay runs the very same path (prefilters, size and state estimators, quality verdict, plots):

- ``powertrain/engine/pulses``, ``powertrain/wheel/pulses`` (PulseEvents batches): the edges'
  stamps (``edge_stamps_ns``), in message order, form ``engine_t`` / ``wheel_t``; the tooth counts
  of the messages must match the vehicle file's (else the error names both). Batches with tooth
  indexes (``edge_teeth``: a CAN bridge's counted pulses, one stamped edge per frame) are refused
  with a pointer to the run's bus log, which the CAN-log replay decodes as the bridge does;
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

from .dataset_io import Dataset, DatasetError

__all__ = ['BagDrive', 'read_bag', 'bag_summary']

_TRUTH = ('theta_m', 'omega_m', 'theta_l', 'omega_l', 'theta_b', 'theta_d', 'alpha')


@dataclasses.dataclass
class BagDrive:
    """A bag read for the estimator chain.

    Attributes
    ----------
    dataset : Dataset
        Edges, ECS log, vehicle and (if recorded) truth, times in s from ``time_origin_ns``.
    time_origin_ns : int
        The stamp (ns) that is t = 0.
    topics : dict
        ``topic -> (msgtype, messages)`` of the whole bag.
    recovered : str
        Empty for a cleanly closed bag; else how it was read.
    live_size : dict of ndarray or None
        ``t, alpha_hat, alpha_hat_filtered, traverses`` of the recorded ``estimation/backlash/size``.
    """

    dataset: Dataset
    time_origin_ns: int
    topics: Dict[str, tuple]
    recovered: str
    live_size: Optional[Dict[str, np.ndarray]]


def _stamp(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _edges(reader, topic: str, vehicle: Vehicle, sensor: str) -> np.ndarray:
    want = (vehicle.engine_teeth, vehicle.engine_missing_teeth) if sensor == 'engine' else \
        (vehicle.wheel_teeth, 0)
    parts = []
    last = None
    for k, m in enumerate(reader.messages([topic])):
        msg = m.msg
        if (int(msg.teeth), int(msg.missing_teeth)) != want and sensor == 'engine' or \
                sensor == 'wheel' and int(msg.teeth) != want[0]:
            raise DatasetError(f'{reader.path}: {topic} message {k}: a {msg.teeth}-tooth wheel with '
                               f'{msg.missing_teeth} missing teeth, the vehicle file says {want[0]} and {want[1]}')
        if len(msg.edge_teeth):
            raise DatasetError(f'{reader.path}: {topic} message {k} (seq {msg.seq}) gives the sender\'s tooth index '
                               'per edge: counted pulses of a CAN bridge, one stamped edge per frame, not every '
                               'edge, which the offline chain needs. Replay the bus log of that run instead '
                               '(python -m backlash_estimator.replay bus.blf --vehicle FILE: the bridge\'s own '
                               'decoder reads its frames)')
        s = np.asarray(msg.edge_stamps_ns, dtype=np.int64)
        if len(s) == 0:
            continue
        if np.any(np.diff(s) <= 0) or (last is not None and s[0] <= last):
            raise DatasetError(f'{reader.path}: {topic} message {k} (seq {msg.seq}): edge stamps not strictly '
                               'increasing')
        last = int(s[-1])
        parts.append(s)
    if not parts:
        raise DatasetError(f'{reader.path}: {topic} holds no tooth edge')
    return np.concatenate(parts)


def _ecs(reader, origin: int) -> Dict[str, np.ndarray]:
    rows = []
    for k, m in enumerate(reader.messages(['powertrain/engine/torque'])):
        msg = m.msg
        vals = (float(msg.torque_request), float(msg.engine_torque), float(msg.engine_speed))
        if not all(math.isfinite(v) for v in vals[:2]):
            raise DatasetError(f'{reader.path}: powertrain/engine/torque message {k} (counter {msg.counter}): '
                               f'torque not finite ({vals[0]}, {vals[1]})')
        rows.append(((_stamp(msg) - origin) * 1e-9,) + vals)
    a = np.array(rows, dtype=float).reshape(-1, 4)
    if len(a) > 1 and np.any(np.diff(a[:, 0]) <= 0):
        k = int(np.argmax(np.diff(a[:, 0]) <= 0)) + 1
        raise DatasetError(f'{reader.path}: powertrain/engine/torque message {k}: stamp not after the previous one')
    return {'t': a[:, 0], 'torque_request': a[:, 1], 'engine_torque': a[:, 2], 'engine_speed': a[:, 3]}


def _truth(reader, origin: int) -> Optional[Dict[str, np.ndarray]]:
    """The plant's truth batches (PlantTruth: columns of simulated time since ``epoch_ns``)."""
    if reader.topics.get('sim/truth', ('', 0))[1] == 0:
        return None
    cols = {k: [] for k in ('t',) + _TRUTH}
    for m in reader.messages(['sim/truth']):
        msg = m.msg
        t = np.asarray(msg.t, dtype=float)
        cols['t'].append((int(msg.epoch_ns) - origin) * 1e-9 + t)
        for k in _TRUTH[:-1]:
            cols[k].append(np.asarray(getattr(msg, k), dtype=float))
        cols['alpha'].append(np.full(len(t), float(msg.alpha)))
    out = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    order = np.argsort(out['t'], kind='stable')
    return {k: v[order] for k, v in out.items()}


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
    try:
        eng = _edges(reader, 'powertrain/engine/pulses', vehicle, 'engine')
        whl = _edges(reader, 'powertrain/wheel/pulses', vehicle, 'wheel')
        origin = int(eng[0]) // 1_000_000_000 * 1_000_000_000
        ecs = _ecs(reader, origin)
        truth = _truth(reader, origin)
        live = _live_size(reader, origin)
    except BagError as exc:
        raise DatasetError(str(exc)) from None
    ds = Dataset(folder=folder, name=folder.name, engine_t=(eng - origin) * 1e-9, wheel_t=(whl - origin) * 1e-9,
                 ecs=ecs, vehicle=vehicle, truth=truth, has_engine_speed=bool(np.any(np.isfinite(ecs['engine_speed']))
                                                                             and np.any(ecs['engine_speed'] != 0)),
                 vehicle_path=Path(vehicle_file))
    return BagDrive(ds, origin, dict(reader.topics), reader.recovered, live)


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
        ``time_origin_ns``; with the live ``estimation/backlash/size`` recorded, ``live``: its last
        ``alpha_hat`` (rad), the offline one, and the largest difference (rad) over the live estimates
        inside the offline time span (the offline alpha_hat interpolated at their stamps).
    """
    out = {'topics': {t: int(n) for t, (_, n) in sorted(bag.topics.items())}, 'recovered': bag.recovered,
           'time_origin_ns': int(bag.time_origin_ns)}
    live, t = bag.live_size, np.asarray(columns.get('t', ()), dtype=float)
    if live is not None and len(live['t']) and len(t):
        inside = (live['t'] >= t[0]) & (live['t'] <= t[-1])
        diff = np.abs(live['alpha_hat'][inside] - np.interp(live['t'][inside], t, columns['alpha_hat']))
        out['live'] = {'alpha_hat_final': float(live['alpha_hat'][-1]),
                       'offline_alpha_hat_final': float(columns['alpha_hat'][-1]),
                       'alpha_hat_max_abs_diff_rad': float(diff.max()) if len(diff) else None,
                       'compared_estimates': int(inside.sum())}
    return out
