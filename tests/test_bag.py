"""rosbag2 bags (issue 12, sections 1, 2, 6): writer, reader, recovery of a killed recording, bad bags."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from backlash_common.bag import BagError, BagWriter, is_bag, open_bag, project_typestore

TS = project_typestore()
PULSES = 'backlash_msgs/msg/PulseEvents'
Header = TS.types['std_msgs/msg/Header']
Time = TS.types['builtin_interfaces/msg/Time']


def pulse_msg(k: int, n: int = 5):
    return TS.types[PULSES](header=Header(stamp=Time(sec=k // 100, nanosec=(k % 100) * 10_000_000), frame_id='engine'),
                            seq=k, edge_count=k * n, edge_stamps_ns=np.arange(n, dtype=np.int64) + 1000 * k,
                            edge_teeth=np.arange(n, dtype=np.int64), teeth=60, missing_teeth=2,
                            timer_resolution=1e-6)


def write(path, storage, count, flush_at=(), close=True, topic='powertrain/engine/pulses'):
    w = BagWriter(path, storage, TS)
    for k in range(count):
        w.write_msg(topic, k * 10_000_000, pulse_msg(k), PULSES)
        if k in flush_at:
            w.flush()
    if close:
        w.close()
    else:   # as SIGKILL leaves it: what the process wrote reached the kernel, the rest is lost
        st = w._writer.storage
        if hasattr(st, 'bio'):
            st.bio.flush()
    return w


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_round_trips_every_message_with_its_definition(tmp_path, storage):
    bag = tmp_path / 'bag'
    write(bag, storage, 250)
    assert (bag / 'metadata.yaml').is_file() and is_bag(bag)
    r = open_bag(bag)
    assert r.recovered == '' and r.topics == {'powertrain/engine/pulses': (PULSES, 250)}
    msgs = list(r.messages())
    assert [m.t_ns for m in msgs] == [k * 10_000_000 for k in range(250)]
    m = msgs[123].msg
    assert m.seq == 123 and m.edge_count == 615 and list(m.edge_stamps_ns) == [123000 + i for i in range(5)]
    assert m.header.stamp.sec == 1 and m.header.stamp.nanosec == 230_000_000 and m.teeth == 60


def test_the_mcap_file_embeds_ros2msg_schemas_for_foxglove_and_ros2_bag(tmp_path):
    from mcap.reader import make_reader
    write(tmp_path / 'bag', 'mcap', 10)
    with open(next((tmp_path / 'bag').glob('*.mcap')), 'rb') as f:
        summary = make_reader(f).get_summary()
    schema = next(iter(summary.schemas.values()))
    assert schema.name == PULSES and schema.encoding == 'ros2msg'
    assert b'int64[] edge_stamps_ns' in schema.data and b'MSG: std_msgs/Header' in schema.data
    assert next(iter(summary.channels.values())).message_encoding == 'cdr'


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_killed_recording_is_read_up_to_its_last_flush(tmp_path, storage):
    bag = tmp_path / 'bag'
    write(bag, storage, 3000, flush_at=(1499,), close=False)
    assert not (bag / 'metadata.yaml').exists()
    r = open_bag(bag)
    assert r.topics['powertrain/engine/pulses'][1] == 1500          # what was flushed, no more, no less
    assert 'recorder did not close it' in r.recovered
    seqs = [m.msg.seq for m in r.messages()]
    assert seqs == list(range(1500))


def test_a_truncated_mcap_file_is_read_up_to_its_last_complete_chunk(tmp_path):
    bag = tmp_path / 'bag'
    write(bag, 'mcap', 3000, flush_at=(999, 1999))
    f = next(bag.glob('*.mcap'))
    data = f.read_bytes()
    cut = tmp_path / 'cut'
    cut.mkdir()
    # cut in the middle of the third chunk: the first two (2000 messages) survive
    from mcap.reader import make_reader
    with open(f, 'rb') as fh:
        chunks = sorted(c.chunk_start_offset for c in make_reader(fh).get_summary().chunk_indexes)
    (cut / f.name).write_bytes(data[:chunks[2] + 100])
    r = open_bag(cut)
    assert r.topics['powertrain/engine/pulses'][1] == 2000 and 'truncated' in r.recovered
    assert [m.msg.seq for m in r.messages()][-1] == 1999


def test_bad_bags_are_refused_with_the_file_named(tmp_path):
    with pytest.raises(BagError, match='no such bag'):
        open_bag(tmp_path / 'nothing')
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(BagError, match='not a rosbag2 bag'):
        open_bag(empty)
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'x.mcap').write_bytes(b'this is not an mcap file at all')
    with pytest.raises(BagError, match='x.mcap'):
        open_bag(junk)
    db = tmp_path / 'db'
    db.mkdir()
    (db / 'x.db3').write_bytes(b'not sqlite either' * 10)
    with pytest.raises(BagError, match='x.db3'):
        open_bag(db)
    # a bag is never overwritten
    write(tmp_path / 'bag', 'mcap', 3)
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'bag')


def test_a_bag_lacking_a_topic_says_which_and_what_it_has(tmp_path):
    write(tmp_path / 'bag', 'mcap', 5)
    r = open_bag(tmp_path / 'bag')
    with pytest.raises(BagError, match=r'needs the topic\(s\) powertrain/wheel/pulses, powertrain/engine/torque.*'
                                       r'powertrain/engine/pulses \(5\)'):
        r.require(['powertrain/engine/pulses', 'powertrain/wheel/pulses', 'powertrain/engine/torque'], 'replay')


def test_a_corrupt_message_is_named_by_topic_and_time(tmp_path):
    bag = tmp_path / 'bag'
    w = BagWriter(bag, 'mcap', TS)
    w.add_topic('powertrain/engine/pulses', PULSES)
    w.write('powertrain/engine/pulses', 42, b'\x00\x01\x00\x00garbage')
    w.close()
    with pytest.raises(BagError, match='powertrain/engine/pulses at t = 42 ns cannot be decoded'):
        list(open_bag(bag).messages())


def test_flush_uses_the_rosbags_storage_objects_it_relies_on(tmp_path):
    """BagWriter.flush reaches into rosbags 0.11's storage writers: fail here, not silently, if they change."""
    w = write(tmp_path / 'm', 'mcap', 3, close=False)
    assert hasattr(w._writer.storage, 'close_chunk') and hasattr(w._writer.storage.chunk, 'bio')
    w.close()
    w = write(tmp_path / 's', 'sqlite3', 3, close=False)
    assert hasattr(w._writer.storage, 'conn')
    w.close()
    shutil.rmtree(tmp_path / 'm')
