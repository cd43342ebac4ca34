"""The replay's chain on two cores (:mod:`backlash_estimator.chain_worker`).

The decoders, tooth-pattern learners and prefilters run in a worker process and the estimators here;
the estimates must be those of the one-process loop to the bit, and a worker that fails or dies must
be reported, never waited for.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from backlash_estimator import replay as replay_mod
from backlash_estimator.chain import OUTPUT_COLUMNS
from backlash_estimator.chain_worker import RemoteStage
from backlash_estimator.dataset_io import load_dataset
from backlash_estimator.drive_input import Edges, spill_dataset
from backlash_estimator.replay import _Setup
from powertrain_sim import generate


@pytest.fixture(scope='module')
def drive(tmp_path_factory):
    """12 s estimation drive with wheel tooth errors."""
    out = tmp_path_factory.mktemp('worker') / 'drive12'
    assert generate.main([str(out), '--seconds', '12', '--seed', '5', '--tooth-error', '0.0015', '--quiet']) == 0
    return out


@pytest.fixture(scope='module')
def setup(drive):
    return _Setup(load_dataset(drive).vehicle, None, True, None, None)


def _replay(drive, two: bool, use_prefilter: bool = True) -> dict:
    spilled = spill_dataset(drive)
    try:
        res = replay_mod.replay(spilled, use_prefilter=use_prefilter, two_processes=two)
        cols = {k: np.array(res['columns'][k]) for k in OUTPUT_COLUMNS}
        res['columns'].close()
        return {'cols': cols, 'summary': res['summary'], 'contacts': res['contacts'],
                'size_table': res['size_table']}
    finally:
        spilled.close()


@pytest.mark.parametrize('use_prefilter', [True, False])
def test_two_processes_give_the_one_process_estimates_to_the_bit(drive, use_prefilter):
    one, two = _replay(drive, False, use_prefilter), _replay(drive, True, use_prefilter)
    assert len(one['cols']['t']) > 10_000
    for k in OUTPUT_COLUMNS:
        assert np.array_equal(one['cols'][k], two['cols'][k]), k
    assert one['contacts'] == two['contacts'] and np.array_equal(one['size_table'], two['size_table'])
    s1, s2 = dict(one['summary']), dict(two['summary'])
    stats = s2.pop('chain_worker')
    assert 'chain_worker' not in s1
    assert json.dumps(s1, sort_keys=True, default=float) == json.dumps(s2, sort_keys=True, default=float)
    assert s1['decoder_counters']['engine_accepted'] > 10_000
    # the worker says what it cost (a decoded 12 s drive takes CPU time and some memory)
    assert stats['cpu_s'] > 0.05 and 20 < stats['peak_mb'] < 400


def test_the_command_line_uses_two_processes_unless_told(drive, tmp_path):
    """On this 2-core machine the CLI's default runs the worker; ``--one-process`` does not; the
    estimates.csv are the same bytes."""
    a, b = tmp_path / 'two', tmp_path / 'one'
    assert replay_mod.main([str(drive), '--out', str(a), '--quiet', '--no-plots']) == 0
    assert replay_mod.main([str(drive), '--out', str(b), '--quiet', '--no-plots', '--one-process']) == 0
    sa, sb = (json.loads((d / 'summary.json').read_text()) for d in (a, b))
    if replay_mod.usable_cores() >= 2:
        assert 'chain_worker' in sa
    assert 'chain_worker' not in sb
    assert (a / 'estimates.csv').read_bytes() == (b / 'estimates.csv').read_bytes()


def test_a_worker_error_comes_back_with_its_message(setup):
    vehicle, size_p, state_p, _, use = setup.chain_args()
    edges = Edges(np.arange(1, 2000) * 1e-3)
    bad = (vehicle, size_p, state_p, {'engine': {'q_jerk_typo': 1.0}}, use)
    with RemoteStage(bad, edges, edges) as stage, pytest.raises(ValueError, match="unknown parameter 'q_jerk_typo'"):
        stage.end()
    missing = Edges.__new__(Edges)
    missing.spec = lambda: ('store', '/nonexistent/columns.f64', ('t',), 10)
    with RemoteStage(setup.chain_args(), missing, edges) as stage, \
            pytest.raises(RuntimeError, match='chain worker failed: FileNotFoundError'):
        stage.end()


def test_a_dead_worker_is_reported_not_waited_for(setup):
    edges = Edges(np.arange(1, 2000) * 1e-3)
    with RemoteStage(setup.chain_args(), edges, edges) as stage:
        stage._proc.kill()      # before it could have read its request (its imports take 0.1 s and more)
        with pytest.raises(RuntimeError, match=r'exited with status -9 before its end'):
            stage.end()
