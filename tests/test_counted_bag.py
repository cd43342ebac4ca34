"""A CAN bridge's bag (counted pulses: one stamped edge per frame with the sender's tooth index) replays
offline on the stamped edges (issue 12, section 2; before, ``replay BAG`` refused it)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from backlash_common.bag import BagWriter, project_typestore
from backlash_estimator.bag_replay import counted_edges, read_bag
from backlash_estimator.dataset_io import DatasetError

TS = project_typestore()
T = TS.types
PITCH = 2 * math.pi / 60


def test_counted_edges_take_the_angle_from_the_tooth_index_and_skip_the_gap_in_the_bound():
    e = counted_edges(np.array([0.1, 0.2, 0.3, 0.4]), np.array([0, 1, 57, 60]), 60, 2)
    assert np.allclose(e.angle, np.array([0, 1, 57, 60]) * PITCH)
    # tooth 57 is the last before the gap (teeth 58, 59 missing): its next real tooth is 60, the next
    # revolution's tooth 0
    assert np.allclose(e.next_angle, np.array([1, 2, 60, 61]) * PITCH)
    w = counted_edges(np.array([0.1, 0.2]), np.array([46, 47]), 48, 0)
    assert np.allclose(w.next_angle, np.array([47, 48]) * 2 * math.pi / 48)


def _write(path, engine, wheel, ecs_t, ecs_u, counted: bool = True, mixed: bool = False, ecs_log_t=None):
    """A bag of 10 ms pulse batches ((t_ns, tooth) per edge) and ECS samples (stamped ``ecs_t``, s; recorded
    at ``ecs_log_t``, default the same)."""
    w = BagWriter(path, 'mcap', TS)
    hdr = lambda ns: T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](  # noqa: E731
        sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000), frame_id='')
    end = int(max(engine[-1][0], wheel[-1][0])) + 10_000_000
    for topic, edges, teeth, missing in (('powertrain/engine/pulses', engine, 60, 2),
                                         ('powertrain/wheel/pulses', wheel, 48, 0)):
        seq = filled = 0
        for b0 in range(0, end, 10_000_000):
            part = [(t, n) for t, n in edges if b0 <= t < b0 + 10_000_000]
            filled += bool(part)
            with_teeth = counted and not (mixed and filled == 3 and part)
            msg = T['backlash_msgs/msg/PulseEvents'](
                header=hdr(b0 + 10_000_000), seq=seq, edge_count=0,
                edge_stamps_ns=np.array([t for t, _ in part], dtype=np.int64),
                edge_teeth=np.array([n for _, n in part] if with_teeth else [], dtype=np.int64),
                teeth=teeth, missing_teeth=missing, timer_resolution=1e-6)
            w.write_msg(topic, b0 + 10_000_000, msg, 'backlash_msgs/msg/PulseEvents')
            seq += 1
    for k, (t, u, t_log) in enumerate(zip(ecs_t, ecs_u, ecs_t if ecs_log_t is None else ecs_log_t)):
        ns = int(round(t * 1e9))
        w.write_msg('powertrain/engine/torque', int(round(t_log * 1e9)), T['backlash_msgs/msg/EngineTorque'](
            header=hdr(ns), counter=k, torque_request=float(u), engine_torque=float(u), engine_speed=math.nan),
            'backlash_msgs/msg/EngineTorque')
    w.close()


@pytest.fixture(scope='module')
def drive(tmp_path_factory):
    """A 12 s estimation drive (simulated), its edges decoded: every edge with its tooth index."""
    from backlash_estimator.pulses import PulseDecoder
    from powertrain_sim import generate
    out = tmp_path_factory.mktemp('counted') / 'drive'
    assert generate.main([str(out), '--seconds', '12', '--seed', '4', '--guess-alpha', '0.0145', '--quiet']) == 0
    from backlash_estimator.dataset_io import load_dataset
    ds = load_dataset(out)
    decoded = {}
    for name, t, teeth, missing in (('engine', ds.engine_t, 60, 2), ('wheel', ds.wheel_t, 48, 0)):
        dec = PulseDecoder(teeth, missing, name, 1e-6)
        ns = np.round(np.asarray(t) * 1e9).astype(np.int64) + 2_000_000_000   # stamps > 0
        edges = dec.push(ns.tolist()) + dec.flush()
        decoded[name] = [(int(s), int(round(a / (2 * math.pi / teeth)))) for s, a, *_ in edges]
    return ds, decoded


def test_a_counted_bag_replays_as_the_same_edges_stamped_one_by_one(drive, tmp_path):
    """Every edge stamped with its tooth index (what a bridge gives at low speed): the chain on the counted
    edges gives what it gives on the same edge stamps decoded from their timing, to rounding."""
    from backlash_estimator.replay import replay
    ds, dec = drive
    ecs_t = np.asarray(ds.ecs['t']) + 2.0
    u = np.asarray(ds.ecs['torque_request'])
    _write(tmp_path / 'counted', dec['engine'], dec['wheel'], ecs_t, u)
    _write(tmp_path / 'plain', dec['engine'], dec['wheel'], ecs_t, u, counted=False)
    c, p = read_bag(tmp_path / 'counted'), read_bag(tmp_path / 'plain')
    assert c.counted is not None and p.counted is None
    assert len(c.counted['engine'].t) == len(dec['engine']) and np.all(np.diff(c.counted['engine'].angle) > 0)
    rc = replay(c.dataset, counted=c.counted, counters=c.chain_counters(), initial_alpha=0.0145)
    rp = replay(p.dataset, ecs_sync=False, initial_alpha=0.0145)
    a_c, a_p = rc['summary']['alpha_filter_output_rad'], rp['summary']['alpha_filter_output_rad']
    assert rc['summary']['traverses_detected'] == rp['summary']['traverses_detected'] > 0
    assert a_c == pytest.approx(a_p, rel=1e-6)
    assert a_c == pytest.approx(0.029, rel=0.1)
    gap = next(ch for ch in rc['summary']['quality_checks'] if ch['gate'] == 'gap_pattern')
    assert gap['level'] == 'ok' and "sender's decoder" in gap['text']
    # a frame's worth of edges per stamp (what a bridge gives at speed): the angles still follow the count
    sparse = {k: v[::4] for k, v in dec.items()}
    _write(tmp_path / 'sparse', sparse['engine'], sparse['wheel'], ecs_t, u)
    s = read_bag(tmp_path / 'sparse')
    rs = replay(s.dataset, counted=s.counted, counters=s.chain_counters(), initial_alpha=0.0145)
    assert rs['summary']['alpha_filter_output_rad'] == pytest.approx(0.029, rel=0.2)


def test_a_bag_mixing_counted_and_stamped_batches_is_refused_naming_the_message(drive, tmp_path):
    ds, dec = drive
    _write(tmp_path / 'mixed', dec['engine'], dec['wheel'], np.asarray(ds.ecs['t']) + 2.0,
           np.asarray(ds.ecs['torque_request']), mixed=True)
    with pytest.raises(DatasetError, match=r'powertrain/engine/pulses message \d+ \(seq \d+\) lacks tooth indexes'):
        read_bag(tmp_path / 'mixed')


def test_a_counted_edge_not_after_the_previous_is_dropped_and_counted(drive, tmp_path):
    """A bridge whose clock mapping corrected backwards repeats or back-dates an edge: dropped as the node
    drops it, counted for the quality gate (``engine_backwards``)."""
    ds, dec = drive
    eng = list(dec['engine'])
    k = len(eng) // 2
    eng.insert(k + 1, (eng[k][0] - 1000, eng[k][1] + 1))        # back-dated by 1 us, next tooth index
    _write(tmp_path / 'back', eng, dec['wheel'], np.asarray(ds.ecs['t']) + 2.0, np.asarray(ds.ecs['torque_request']))
    b = read_bag(tmp_path / 'back')
    assert b.dropped == {'engine': 1, 'wheel': 0}
    assert len(b.counted['engine'].t) == len(dec['engine'])
    c = b.chain_counters()
    assert c['engine_backwards'] == 1 and c['engine_accepted'] == len(dec['engine']) and c['wheel_backwards'] == 0


def test_ecs_samples_stamped_back_in_time_are_dropped_and_counted_not_fatal(drive, tmp_path):
    """A live bridge that stamped ECS frames on arrival while seconds behind, then on the interface again
    (seen on a slow VM, 2026-12-24: two jumps back by 2 s in 1 201 samples) left a bag the replay refused
    whole. The estimator node's stamp gate drops such samples; the replay does the same and counts them."""
    from backlash_estimator.bag_replay import bag_summary
    ds, dec = drive
    t = np.asarray(ds.ecs['t']) + 2.0
    k = len(t) // 2
    back = np.concatenate([t[:k], t[k:k + 3] + 2.0, t[k + 3:]])       # three samples 2 s late, then back
    _write(tmp_path / 'ecsback', dec['engine'], dec['wheel'], back, np.asarray(ds.ecs['torque_request']),
           ecs_log_t=t + 0.001)                                         # recorded in order, as received
    b = read_bag(tmp_path / 'ecsback')
    late = int(np.sum(t[k + 3:] <= t[k + 2] + 2.0))                   # every sample until the stamps pass them
    assert b.dropped['ecs'] == late > 100
    assert len(b.dataset.ecs['t']) == len(t) - late and np.all(np.diff(b.dataset.ecs['t']) > 0)
    assert bag_summary(b, {'t': np.zeros(0)})['ecs_dropped_backwards'] == late
