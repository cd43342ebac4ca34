"""Estimation benchmark (``results/bench/estimation.json``), run by ``make bench``.

Reference car, estimation drive (60 s) with per-tooth position errors
(engine 0.5 mrad, wheel 1.5 mrad) and the 2 us timer, initial alpha guess
half the true value; the variants of issue 3: true alpha 0.5x and 2x, the
estimators' model with k +10 % and with tau_eng and L_e +50 %, and the run
without prefilter. Speed: prefilter edges per second and the full chain's
speed against real time on the 60 s drive.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np

from backlash_common.bench import Figure, machine_info
from powertrain_sim.generate import main as generate
from backlash_common.vehicle import default_vehicle

from .chain import EstimatorChain
from .dataset_io import load_dataset
from .params import load_estimator_config
from .prefilter import make_prefilter
from .pulses import PulseDecoder
from .replay import default_params_path, replay
from .size_estimator import SizeParams
from .state_estimator import StateParams


def _drive(folder: Path, alpha: float, seed: int = 1, seconds: float = 60.0) -> Path:
    args = [str(folder), '--seconds', str(seconds), '--seed', str(seed), '--tooth-error', '0.0015',
            '--engine-tooth-error', '0.0005', '--alpha', str(alpha), '--guess-alpha', str(alpha / 2),
            '--quiet']
    if generate(args) != 0:
        raise RuntimeError(f'generating {folder} failed')
    return folder


def _metrics(res: dict) -> dict:
    s = res['summary']
    keys = ('alpha_hat', 'alpha_true', 'alpha_error', 'traverses_to_converge', 'alpha_error_per_traverse',
            'theta_b_rms_error', 'theta_b_rms_error_converged', 'contact_time_error_median',
            'contact_time_error_max', 'contact_time_error_median_converged',
            'contact_time_error_max_converged', 'traverses_detected')
    return {k: s.get(k) for k in keys}


def _after6(m: dict):
    per = [e for e in (m.get('alpha_error_per_traverse') or [])[5:] if e is not None]
    return max(per) if per else None


def _pair_ms(m: dict) -> Optional[str]:
    med, mx = m.get('contact_time_error_median_converged'), m.get('contact_time_error_max_converged')
    if med is None or mx is None:
        return None
    return f'{1e3 * med:.2f} / {1e3 * mx:.2f} ms'


#: The independent simulator's drive (not made by this project), when present
#: beside the checkout (``make bench`` runs in the repository root);
#: ``BACKLASH_EXTERNAL_DRIVE`` names another folder.
EXTERNAL_DRIVE = Path('..') / 'shared' / 'data' / 'external_drive_a'


def bench_estimation() -> dict:
    """Run the estimation benchmark; returns the JSON-ready result."""
    ref = default_vehicle()
    out: dict = {'benchmark': 'estimation', 'machine': machine_info(), 'runs': {}}
    figs = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        runs = {}
        for name, scale in (('reference', 1.0), ('alpha_0.5x', 0.5), ('alpha_2x', 2.0)):
            ds = load_dataset(_drive(tmp / name, ref.alpha * scale))
            runs[name] = _metrics(replay(ds))
        ext = Path(os.environ.get('BACKLASH_EXTERNAL_DRIVE', EXTERNAL_DRIVE))
        if (ext / 'engine_pulses.csv').is_file():
            runs['external_drive'] = _metrics(replay(load_dataset(ext)))
        ds = load_dataset(tmp / 'reference')
        runs['no_prefilter'] = _metrics(replay(ds, use_prefilter=False))
        for name, change in (('model_k_plus_10pct', {'k': ref.k * 1.1}),
                             ('model_tau_Le_plus_50pct', {'tau_eng': ref.tau_eng * 1.5, 'L_e': ref.L_e * 1.5})):
            ds_v = load_dataset(tmp / 'reference', vehicle_file=None)
            ds_v.vehicle = ds_v.vehicle.replace(**change)
            runs[name] = _metrics(replay(ds_v))
        # speed: prefilter edges/s and the chain on the 60 s drive
        v = ds.vehicle
        dec = PulseDecoder(v.engine_teeth, v.engine_missing_teeth, 'engine', v.pulse_timer_resolution)
        edges = dec.push(np.round(ds.engine_t * 1e9).astype(np.int64).tolist()) + dec.flush()
        best = math.inf     # best of 3 passes: the other core's load only ever slows it down
        for _ in range(3):
            pf = make_prefilter(v.engine_teeth, v.engine_missing_teeth, v.pulse_timer_resolution, 0.0005)
            t0 = time.perf_counter()
            for j, (s, a) in enumerate(edges):
                pf.edge(s * 1e-9, a, edges[j + 1][1] if j + 1 < len(edges) else None)
            best = min(best, time.perf_counter() - t0)
        edges_per_s = len(edges) / best
        sec = load_estimator_config(default_params_path())
        best = None
        for _ in range(3):
            chain = EstimatorChain(v, SizeParams.from_mapping(sec.get('size')),
                                   StateParams.from_mapping(sec.get('state')), sec.get('prefilter'))
            t0 = time.perf_counter()
            chain.run(ds.engine_t, ds.wheel_t, ds.ecs['t'], ds.ecs['torque_request'])
            w = time.perf_counter() - t0
            best = w if best is None else min(best, w)
        duration = float(ds.engine_t[-1] - ds.engine_t[0])
        chain_speed = duration / best
    out['runs'] = runs
    r = runs['reference']
    a6 = _after6(r)
    figs += [
        Figure('alpha_error at the end (reference)', r['alpha_error'], '<= 0.03',
               r['alpha_error'] is not None and r['alpha_error'] <= 0.03),
        Figure('traverses_to_converge (5 % band)', r['traverses_to_converge'], '<= 6',
               r['traverses_to_converge'] is not None and r['traverses_to_converge'] <= 6),
        Figure('max alpha_error after traverse 6', a6, '<= 0.03', a6 is not None and a6 <= 0.03),
        Figure('theta_b_rms_error / alpha (whole drive)', r['theta_b_rms_error'], None, None),
        Figure('theta_b_rms_error / alpha (after convergence)', r['theta_b_rms_error_converged'], '<= 0.05',
               r['theta_b_rms_error_converged'] is not None and r['theta_b_rms_error_converged'] <= 0.05),
        Figure('contact_time_error median (after convergence)', r['contact_time_error_median_converged'],
               '<= 0.0005 s', (r['contact_time_error_median_converged'] or 1) <= 0.0005, 's'),
        Figure('contact_time_error max (after convergence)', r['contact_time_error_max_converged'],
               '<= 0.002 s', (r['contact_time_error_max_converged'] or 1) <= 0.002, 's'),
    ]
    # "same accuracy" at 0.5x and 2x alpha: the reference's targets, met again
    for name in ('alpha_0.5x', 'alpha_2x'):
        m = runs[name]
        figs += [
            Figure(f'alpha_error at the end ({name})', m['alpha_error'], '<= 0.03',
                   m['alpha_error'] is not None and m['alpha_error'] <= 0.03),
            Figure(f'theta_b_rms_error / alpha after convergence ({name})',
                   m['theta_b_rms_error_converged'], '<= 0.05',
                   (m['theta_b_rms_error_converged'] or 1) <= 0.05),
            Figure(f'contact_time_error median / max after convergence ({name})',
                   _pair_ms(m), '<= 0.5 / 2 ms',
                   (m['contact_time_error_median_converged'] or 1) <= 0.0005
                   and (m['contact_time_error_max_converged'] or 1) <= 0.002),
        ]
    if 'external_drive' in runs:
        m = runs['external_drive']
        figs += [
            Figure('external drive: alpha_error at the end', m['alpha_error'], '<= 0.03',
                   m['alpha_error'] is not None and m['alpha_error'] <= 0.03),
            Figure('external drive: theta_b_rms_error / alpha after convergence',
                   m['theta_b_rms_error_converged'], '<= 0.05',
                   (m['theta_b_rms_error_converged'] or 1) <= 0.05),
            Figure('external drive: contact_time_error median / max after convergence', _pair_ms(m),
                   'report (thesis ~ 1 ms)', None),
        ]
    shift_k = runs['model_k_plus_10pct']['alpha_hat'] / r['alpha_hat'] - 1
    shift_tau = runs['model_tau_Le_plus_50pct']['alpha_hat'] / r['alpha_hat'] - 1
    figs += [
        Figure('alpha_hat shift with model k +10 % (thesis ~ +10 %)', shift_k, 'report', None),
        Figure('alpha_hat shift with tau_eng, L_e +50 %', shift_tau, '|x| <= 0.02', abs(shift_tau) <= 0.02),
        Figure('theta_b_rms_error without prefilter', runs['no_prefilter']['theta_b_rms_error'],
               '> with prefilter', runs['no_prefilter']['theta_b_rms_error'] > r['theta_b_rms_error']),
        Figure('prefilter speed', edges_per_s, '>= 100000', edges_per_s >= 1e5, 'edges/s'),
        Figure('full chain speed on the 60 s drive', chain_speed, '>= 50', chain_speed >= 50, 'x real time'),
    ]
    out['figures'] = figs
    out['alpha_shift_k_plus_10pct'] = shift_k
    out['alpha_shift_tau_Le_plus_50pct'] = shift_tau
    out['prefilter_edges_per_s'] = edges_per_s
    out['chain_speed_vs_realtime'] = chain_speed
    return out
