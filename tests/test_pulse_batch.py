"""The decoder's bulk path (backlash_estimator.pulse_batch) against its per-edge rules.

Runs of clean engine edges are decided with array operations; every output, counter and
state must equal what the per-edge loop gives, whatever the edges carry: tooth errors,
lost and spurious edges, duplicates, stamps out of order, standstills and restarts,
floats, bools and numpy ints among the ints, the synchronisation lost and found.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import backlash_estimator.pulse_batch as pulse_batch
from backlash_estimator.pulses import PulseDecoder
from powertrain_sim.plant import Segment
from powertrain_sim.sensors import ToothWheel, ToothWheelConfig

T0_NS = 5_000_321


def wheel_stamps(seed: int, seconds: float = 3.0, teeth: int = 60, missing: int = 2) -> list:
    """Edge stamps (ns) of a 60-2 wheel whose speed swings between about 60 and 500 rad/s,
    with tooth position errors and jitter (powertrain_sim's sensor model)."""
    wheel = ToothWheel('engine', teeth, missing, 1e-6, 0,
                       ToothWheelConfig(position_error_std=4e-3, jitter_std=3e-6, seed=seed))
    rng = np.random.default_rng(seed)
    f, amp, w_mean = rng.uniform(0.3, 2.0), rng.uniform(20.0, 200.0), rng.uniform(250.0, 300.0)
    n = int(seconds * 1000)
    th, out = 0.05, []
    for k in range(n):
        ta, tb = k * 1e-3, (k + 1) * 1e-3
        wa = w_mean + amp * math.sin(2 * math.pi * f * ta)
        wb = w_mean + amp * math.sin(2 * math.pi * f * tb)
        thb = th + 0.5 * (wa + wb) * 1e-3
        wheel.on_segment(Segment(T0_NS + round(ta * 1e9), tb - ta, [th, wa], [thb, wb]))
        th = thb
        out.extend(int(s) for s in wheel.drain())
    return out


def with_faults(stamps: list, seed: int, rate: float) -> list:
    """Lost, spurious, duplicate, swapped and odd-typed stamps at ``rate`` each, and a standstill."""
    rng = np.random.default_rng(seed)
    st = list(stamps)
    n = len(st)
    for _ in range(int(rate * n)):
        kind = rng.integers(0, 7)
        j = int(rng.integers(2, len(st) - 2))
        if kind == 0:
            del st[j]                                              # lost
        elif kind == 1:
            st.insert(j, (st[j - 1] + st[j]) // 2 + int(rng.integers(-20_000, 20_000)))   # spurious
        elif kind == 2:
            st.insert(j, st[j])                                    # duplicate
        elif kind == 3:
            st[j], st[j + 1] = st[j + 1], st[j]                    # out of order
        elif kind == 4:
            st[j] = float(st[j])                                   # a float stamp (integral)
        elif kind == 5:
            st[j] = np.int64(st[j])                                # a numpy int
        else:
            st.insert(j, True if rng.random() < 0.5 else float('nan'))   # invalid
    cut = int(rng.integers(n // 3, 2 * n // 3))                    # a 0.8 s standstill
    return st[:cut] + [s + 800_000_000 if type(s) is not bool and s == s else s for s in st[cut:]]


def decode_all(stamps: list, batch: int, bulk: bool, monkeypatch) -> tuple:
    monkeypatch.setattr(pulse_batch, 'BULK_MIN', 128 if bulk else 10 ** 12)
    dec = PulseDecoder(60, 2, emit_virtual=True)
    out = []
    for k in range(0, len(stamps), batch):
        out += dec.push_all(stamps[k:k + batch], now_ns=None)
    out += dec.flush()
    state = (dec._n, dec._t, dec._pos, dec._cand, dec._elsewhere, dec._last_in, dec._pending,
             list(dec._hist))
    return out, dict(dec.counters), state


@pytest.mark.parametrize('seed,rate,batch', [(1, 0.0, 65536), (2, 0.0, 300), (3, 0.002, 65536),
                                             (4, 0.01, 1000), (5, 0.05, 65536), (6, 0.002, 129)])
def test_bulk_path_equals_the_per_edge_rules(seed, rate, batch, monkeypatch):
    stamps = wheel_stamps(seed)
    if rate:
        stamps = with_faults(stamps, seed, rate)
    used = []
    real = pulse_batch.clean_run

    def spy(*a):
        m = real(*a)
        used.append(m)
        return m
    monkeypatch.setattr(pulse_batch, 'clean_run', spy)
    want = decode_all(stamps, batch, False, monkeypatch)
    assert not used                          # the reference went edge by edge
    got = decode_all(stamps, batch, True, monkeypatch)
    assert got[1] == want[1]                 # counters
    assert got[2] == want[2]                 # the decoder's state at the end
    assert got[0] == want[0]                 # every output: stamp, angle and virtual flag
    c = want[1]
    if rate:
        assert c['lost'] and c['spurious'] and c['duplicates'] and c['invalid'] and c['restarts']
    # the bulk path did the work (a test of nothing otherwise), most of it on clean edges; not
    # where faults come every few edges, nor where the decoder holds back every few edges (seed
    # 3's wheel: its speed dips to ~60 rad/s at 2500 rad/s^2, hundreds of held, lost and
    # spurious edges)
    if not rate and c['deferred'] < 0.01 * c['accepted']:
        assert sum(used) > 0.8 * c['accepted']
    else:
        assert sum(used) > 0


def test_short_batches_go_edge_by_edge(monkeypatch):
    """A node's 10 ms message (tens of edges) never pays for array calls."""
    calls = []
    monkeypatch.setattr(pulse_batch, 'clean_run', lambda *a: calls.append(a) or 0)
    dec = PulseDecoder(60, 2)
    stamps = wheel_stamps(7, seconds=0.3)
    for k in range(0, len(stamps), pulse_batch.BULK_MIN - 1):
        dec.push(stamps[k:k + pulse_batch.BULK_MIN - 1])
    assert not calls and dec.counters['accepted'] > 0
