"""The estimation loop fed in pieces (issue 12, 4b) and the on-disk column store.

The chain must give the same rows, to the bit, whether a drive comes in one
piece or in ragged time-ordered pieces of each stream (as a streaming reader
gives them), with the rows leaving through a sink chunk by chunk.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backlash_estimator.chain import OUTPUT_COLUMNS, EstimatorChain
from backlash_estimator.chain_loop import ROW_WIDTH, rows_to_columns
from backlash_estimator.column_store import ColumnStore, MemoryColumns
from backlash_estimator.dataset_io import load_dataset
from backlash_estimator.quality import STIFFNESS_ERROR, stiffness_shadows

REPO = Path(__file__).resolve().parents[1]
EXTERNAL = REPO.parent / 'shared' / 'data' / 'external_drive_a'


@pytest.fixture(scope='module')
def ds():
    if not EXTERNAL.is_dir():
        pytest.skip(f'no external drive at {EXTERNAL}')
    return load_dataset(EXTERNAL)


def _streamed(ds, piece_s: float, use_prefilter: bool = True, chunk_rows: int = 777):
    """The drive pushed in pieces of ``piece_s`` s of each stream (offset per stream: the pieces never
    line up), run after each piece, rows collected from the sink."""
    chain = EstimatorChain(ds.vehicle, use_prefilter=use_prefilter)
    got = []
    loop = chain.loop(sink=got.append, chunk_rows=chunk_rows)
    e, w = np.asarray(ds.engine_t), np.asarray(ds.wheel_t)
    et, eu = np.asarray(ds.ecs['t']), np.asarray(ds.ecs['torque_request'])
    t_max = max(e[-1], w[-1], et[-1])
    for a in np.arange(0.0, t_max + piece_s, piece_s):
        loop.push_edge_times('engine', e[(e >= a) & (e < a + piece_s)])
        loop.run()
        sw = (w >= a - 0.31 * piece_s) & (w < a + 0.69 * piece_s)
        loop.push_edge_times('wheel', w[sw])
        loop.run()
        se = (et >= a + 0.17 * piece_s) & (et < a + 1.17 * piece_s)
        if a == 0.0:
            se |= et < 0.17 * piece_s
        loop.push_ecs(et[se], eu[se])
        loop.run()
    loop.end()
    rows = np.concatenate(got) if got else np.zeros((0, ROW_WIDTH))
    return chain, loop, rows


@pytest.mark.parametrize('piece_s, use_prefilter', [(0.37, True), (5.0, True), (1.3, False)])
def test_pieces_give_the_rows_of_one_call(ds, piece_s, use_prefilter):
    """Ragged pieces (0.37 s, 5 s, without the prefilter 1.3 s): every column, contact, traverse,
    size input and innovation figure as one call of EstimatorChain.run gives them."""
    et, eu = np.asarray(ds.ecs['t']), np.asarray(ds.ecs['torque_request'])
    whole = EstimatorChain(ds.vehicle, use_prefilter=use_prefilter).run(ds.engine_t, ds.wheel_t, et, eu)
    chain, loop, rows = _streamed(ds, piece_s, use_prefilter)
    res = chain.result(loop, loop.decoder_counters(), columns=rows_to_columns(rows, ds.vehicle.i))
    assert len(rows) == len(whole.columns['t']) > 30_000
    for k in OUTPUT_COLUMNS:
        assert np.array_equal(whole.columns[k], res.columns[k]), k
    assert res.contacts == whole.contacts and res.traverses == whole.traverses > 0
    assert res.counters == whole.counters
    assert np.array_equal(res.size_inputs, whole.size_inputs)
    assert res.innovations == whole.innovations
    # the size-rate table is every size_every-th row
    st = res.size_table
    assert np.array_equal(st[:, 0], whole.columns['t'][::chain.size_every])
    assert np.array_equal(st[:, 1], whole.columns['alpha_hat'][::chain.size_every])
    assert np.array_equal(st[:, 5], whole.columns['size_mode'][::chain.size_every])


def test_the_sink_gets_bounded_chunks(ds):
    """With a sink the loop keeps no more than its chunk of rows between calls."""
    _, loop, rows = _streamed(ds, 2.0, chunk_rows=500)
    assert len(loop.rows()) == 0 and len(rows) > 30_000


def test_shadows_are_the_size_estimator_of_a_chain_with_their_model(ds):
    """The quality's stiffness shadows, stepped beside the chain's size estimator, end where the size
    estimator of a whole chain built on the shifted stiffness ends (the prefilters do not use k): the same
    inputs, in the same order, to the bit."""
    et, eu = np.asarray(ds.ecs['t']), np.asarray(ds.ecs['torque_request'])
    chain = EstimatorChain(ds.vehicle)
    loop = chain.loop(shadows=stiffness_shadows(chain.size))
    loop.push_edge_times('engine', ds.engine_t)
    loop.push_edge_times('wheel', ds.wheel_t)
    loop.push_ecs(et, eu)
    loop.end()
    res = chain.result(loop, loop.decoder_counters())
    assert set(res.shadow_alphas) == {'k_minus_10pct', 'k_plus_10pct'}
    for name, f in (('k_minus_10pct', 1 - STIFFNESS_ERROR), ('k_plus_10pct', 1 + STIFFNESS_ERROR)):
        other = EstimatorChain(ds.vehicle.replace(k=ds.vehicle.k * f)).run(ds.engine_t, ds.wheel_t, et, eu)
        assert res.shadow_alphas[name] == other.columns['alpha_hat'][-1], name
    # (the model matters: the two shifted stiffnesses end apart)
    assert res.shadow_alphas['k_plus_10pct'] != res.shadow_alphas['k_minus_10pct']


def test_too_few_edges_is_refused():
    from backlash_common.vehicle import default_vehicle
    loop = EstimatorChain(default_vehicle()).loop()
    loop.push_edge_times('engine', [0.001, 0.002])
    loop.push_edge_times('wheel', [0.001, 0.002, 0.003])
    loop.push_ecs([0.0], [1.0])
    with pytest.raises(ValueError, match='too few edges'):
        loop.end()


# ------------------------------------------------------------------ the column store
def _table(n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3 + 1.0
    return np.column_stack([t, np.sin(50 * t), np.arange(n, dtype=float)])


def test_store_reads_back_what_was_appended(tmp_path):
    data = _table(10_001)
    store = ColumnStore(('t', 'theta_b_hat', 'k'), folder=tmp_path)
    for a in range(0, len(data), 997):
        store.append(data[a:a + 997])
    assert store.rows == 10_001 and list(store) == ['t', 'theta_b_hat', 'k']
    assert np.array_equal(store['theta_b_hat'], data[:, 1])
    with pytest.raises(KeyError):
        store['nope']
    got = list(store.chunks(rows=4000))
    assert [len(c['t']) for c in got] == [4000, 4000, 2001]
    assert np.array_equal(np.concatenate([c['k'] for c in got]), data[:, 2])
    # a window by time, both ends included
    win = store.window(2.5, 3.0)
    assert win['k'][0] == 1500 and win['k'][-1] == 2000
    assert store.view(max_points=20_000)['k'].tolist() == data[:, 2].tolist()   # short: whole
    folder = store._dir
    store.close()
    assert not folder.exists()


def test_store_view_keeps_the_envelope(tmp_path):
    """Longer than max_points: two rows a bucket, those of theta_b_hat's extremes, t increasing."""
    data = _table(100_000)
    store = ColumnStore(('t', 'theta_b_hat', 'k'), folder=tmp_path)
    store.append(data)
    v = store.view(max_points=2_000)
    assert len(v['t']) <= 2_100 and np.all(np.diff(v['t']) >= 0)
    assert v['theta_b_hat'].max() == data[:, 1].max() and v['theta_b_hat'].min() == data[:, 1].min()
    # the rows are real rows (all columns of the same row)
    k = v['k'].astype(int)
    assert np.array_equal(v['t'], data[k, 0]) and np.array_equal(v['theta_b_hat'], data[k, 1])
    store.close()


def test_memory_columns_have_the_same_interface():
    data = _table(5_000)
    mem = MemoryColumns({'t': data[:, 0], 'theta_b_hat': data[:, 1], 'k': data[:, 2]})
    assert mem.rows == 5_000 and np.array_equal(mem['k'], data[:, 2])
    assert mem.window(1.5, 2.0)['k'][[0, -1]].tolist() == [500.0, 1000.0]
    assert sum(len(c['t']) for c in mem.chunks(rows=1234)) == 5_000


def test_envelope_keeps_the_extremes_and_the_ends():
    from backlash_estimator.column_store import envelope
    t = np.arange(100_001) * 1e-3
    y = np.sin(7 * t)
    tt, yy = envelope(t, y, 2_000)
    assert len(tt) <= 2_003 and np.all(np.diff(tt) >= 0)
    assert yy.max() == y.max() and yy.min() == y.min() and tt[0] == t[0] and tt[-1] == t[-1]
    assert np.array_equal(yy, np.sin(7 * tt))                     # real samples
    short = envelope(t[:1500], y[:1500], 2_000)
    assert short[0] is not None and len(short[0]) == 1500


def test_the_gear_ratio_check_reads_the_store_in_pieces(tmp_path):
    """The same median ratio from the store (65 536 rows at a time) as from the arrays."""
    from backlash_estimator.quality import check_gear_ratio, load_thresholds
    from backlash_common.vehicle import default_vehicle
    v = default_vehicle()
    rng = np.random.default_rng(1)
    om_l = np.concatenate([np.zeros(1000), rng.uniform(2.0, 30.0, 150_000)])
    om_m = om_l * v.i * (1 + rng.normal(0, 0.01, len(om_l)))
    th = load_thresholds()
    store = ColumnStore(('t', 'omega_m_hat', 'omega_l_hat'), folder=tmp_path)
    store.append(np.column_stack([np.arange(len(om_l)) * 1e-3, om_m, om_l]))
    a = check_gear_ratio({'omega_m_hat': om_m, 'omega_l_hat': om_l}, v, th)
    b = check_gear_ratio(store, v, th)
    assert a.value == b.value and a.level == b.level == 'ok'
    store.close()
