"""Zombie Fast DDS shared-memory files are removed, a live process's are not (backlash_common.dds_shm)."""
from __future__ import annotations

import fcntl

from backlash_common.dds_shm import clean_zombies


def test_only_the_files_whose_lock_nobody_holds_are_removed(tmp_path):
    seg, port = 'fastrtps_0123456789abcdef', 'fastrtps_port17421'
    live_seg, live_port = 'fastrtps_fedcba9876543210', 'fastrtps_port17423'
    for name in (seg, seg + '_el', port, port + '_el', f'sem.{port}_mutex',
                 live_seg, live_seg + '_el', live_port, live_port + '_el', f'sem.{live_port}_mutex',
                 'fastrtps_port17425', 'other_file'):
        (tmp_path / name).write_bytes(b'x')
    held = [open(tmp_path / (live_seg + '_el'), 'ab'), open(tmp_path / (live_port + '_el'), 'ab')]
    for f in held:
        fcntl.flock(f, fcntl.LOCK_EX)          # as the live owner holds them
    try:
        assert clean_zombies(tmp_path) == (1, 1)
    finally:
        for f in held:
            f.close()
    left = sorted(p.name for p in tmp_path.iterdir())
    # the dead one's segment, port, mutex and locks are gone; the live ones, a port without a lock
    # file (Fast DDS's own tool leaves those too) and anything else stay
    assert left == sorted([live_seg, live_seg + '_el', live_port, live_port + '_el', f'sem.{live_port}_mutex',
                           'fastrtps_port17425', 'other_file'])
    assert clean_zombies(tmp_path / 'missing') == (0, 0)
