"""Real-time figures of a closed-loop graph run, from the nodes' timing logs (ROS-free).

The ``plant``, ``state_estimator`` and ``arbiter`` nodes write
``<node>_timing.npz`` when their ``timing_log`` parameter names a folder
(:class:`backlash_common.timing.TimingLog`; wall times on the system
clock, which every process of the machine shares). From them:

- ``plant_lag_max_ms`` -- how far the plant's simulated time fell behind
  the wall clock: publish time of each ECS sample minus its stamp (the
  stamps are ``epoch + t`` on the system clock; the epoch is the start
  rounded down to the ms, so the figure may read up to 1 ms high);
- ``request_latency_p50_ms`` / ``_p99_ms`` / ``_max_ms`` -- ECS sample k
  published by the plant -> the request with counter k received by the
  plant (the bus's receiving end);
- ``pulse_to_state_latency_p50_ms`` / ``_p99_ms`` -- a pulse batch
  published (either sensor) -> the first state estimate published whose
  last sample lies at or after the last 1 ms grid instant of the batch;
- ``late_requests`` -- ECS samples whose request had not come before the
  next sample went out.

and from the observed ``control/status`` the fallback periods once the
configured law has taken over (:func:`fallback_after_takeover`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from backlash_common.timing import load_timing

__all__ = ['timing_figures', 'fallback_after_takeover', 'percentiles_ms']


def percentiles_ms(values_ns: np.ndarray, prefix: str) -> dict:
    """p50, p99 and max (ms) of latencies given in ns."""
    v = np.asarray(values_ns, dtype=float) * 1e-6
    if not len(v):
        return {f'{prefix}_p50_ms': None, f'{prefix}_p99_ms': None, f'{prefix}_max_ms': None}
    return {f'{prefix}_p50_ms': float(np.percentile(v, 50)), f'{prefix}_p99_ms': float(np.percentile(v, 99)),
            f'{prefix}_max_ms': float(v.max())}


def _window(rows: np.ndarray, col: int, lo: int, hi: int) -> np.ndarray:
    """Rows whose column ``col`` (a stamp, ns) lies in [lo, hi]."""
    if not len(rows):
        return rows
    return rows[(rows[:, col] >= lo) & (rows[:, col] <= hi)]


def timing_figures(folder: Path, t_from: float = 0.0, t_to: float = np.inf, grid_ns: int = 1_000_000) -> dict:
    """The latency and lag figures of a run (see the module docstring).

    ``t_from``, ``t_to``: simulated seconds of the window measured (the
    start-up and the end left out).
    """
    folder = Path(folder)
    plant = load_timing(folder / 'plant_timing.npz')
    ecs = plant.get('ecs', np.zeros((0, 3), dtype=np.int64))       # counter, stamp, publish wall
    req = plant.get('request', np.zeros((0, 2), dtype=np.int64))   # counter, receive wall
    if not len(ecs):
        raise ValueError(f'{folder}: no ECS samples in the plant timing log')
    epoch = int(ecs[0, 1])     # sample 0 is stamped epoch + 0
    lo = epoch + int(t_from * 1e9)
    hi = epoch + int(min(t_to, 1e6) * 1e9)
    ecs_w = _window(ecs, 1, lo, hi)
    out = {'window_s': [t_from, float((ecs_w[-1, 1] - epoch) * 1e-9) if len(ecs_w) else None],
           'ecs_samples': int(len(ecs_w))}
    if not len(ecs_w):
        raise ValueError(f'{folder}: no ECS sample between simulated {t_from} and {t_to} s (the plant '
                         f'ran to {(ecs[-1, 1] - epoch) * 1e-9:.2f} s)')
    lag = ecs_w[:, 2] - ecs_w[:, 1]
    out['plant_lag_max_ms'] = float(lag.max() * 1e-6)
    out['plant_lag_p99_ms'] = float(np.percentile(lag, 99) * 1e-6)
    # request latency: join on the counter
    recv = dict(zip(req[:, 0].tolist(), req[:, 1].tolist())) if len(req) else {}
    lat = [recv[c] - w for c, w in zip(ecs_w[:, 0].tolist(), ecs_w[:, 2].tolist()) if c in recv]
    out['requests_answered'] = len(lat)
    out['requests_missing'] = int(len(ecs_w) - len(lat))
    out.update(percentiles_ms(np.asarray(lat), 'request_latency'))
    nxt = dict(zip(ecs[:-1, 0].tolist(), ecs[1:, 2].tolist()))   # counter -> next sample's publish
    out['late_requests'] = int(sum(1 for c, w in zip(ecs_w[:, 0].tolist(), ecs_w[:, 2].tolist())
                                   if c in nxt and (c not in recv or recv[c] > nxt[c])))
    # pulse batch -> state estimate
    state_file = folder / 'state_estimator_timing.npz'
    if state_file.exists():
        st = load_timing(state_file).get('state', np.zeros((0, 3), dtype=np.int64))  # first, last, wall
        lats = []
        if len(st):
            order = np.argsort(st[:, 1], kind='stable')
            last, wall = st[order, 1], st[order, 2]
            # the first publication covering an instant: running minimum of wall over last >= instant
            first_wall = np.minimum.accumulate(wall[::-1])[::-1]
            for sensor in ('engine', 'wheel'):
                b = _window(plant.get(sensor, np.zeros((0, 2), dtype=np.int64)), 0, lo, hi)
                if not len(b):
                    continue
                need = (b[:, 0] // grid_ns) * grid_ns
                k = np.searchsorted(last, need, side='left')
                ok = k < len(last)
                lats.append(first_wall[k[ok]] - b[ok, 1])
        lats = np.concatenate(lats) if lats else np.zeros(0)
        out.update(percentiles_ms(lats, 'pulse_to_state_latency'))
    return out


def fallback_after_takeover(status: Sequence[tuple], law: str) -> tuple[int, Optional[float], list]:
    """Control periods on the fallback after ``law`` first ran, the takeover time and the reasons.

    ``status``: rows ``(t, controller, mode, a_ref, u, fallback, decision)``
    in time order. Returns (periods, takeover t or None, the fallback
    decisions after it).
    """
    takeover = next((s[0] for s in status if s[1] == law and not s[5]), None)
    if takeover is None:
        return 0, None, []
    after = [s for s in status if s[0] >= takeover]
    reasons = [(s[0], s[6]) for s in after if s[6] and '-> industrial' in s[6]]
    return sum(1 for s in after if s[5]), takeover, reasons
