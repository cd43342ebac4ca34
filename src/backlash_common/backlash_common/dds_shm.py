"""Zombie Fast DDS shared-memory files: what a SIGKILLed ROS process leaves in ``/dev/shm``.

Fast DDS (the rmw of this project) talks to the processes of one machine through shared memory:
a segment per participant (``fastrtps_<16 hex>``) and a port per listener (``fastrtps_port<N>``
with its ``sem.fastrtps_port<N>_mutex``), each with a lock file (``_el`` / ``_sl``) that the owning
process holds locked (``flock``) while it lives. A process killed with SIGKILL (the runner's last
resort, the restart tests) cannot remove them. Fast DDS's own ``fastdds shm clean`` removes the
files whose lock nobody holds; this module does the same in Python (that tool is not in the PyPI
wheels): only files whose lock file can be taken exclusively are removed, so a live process's
files stay.

Seen on the 2-core VM of 2026-12-23 after a day of test runs: 57 segments and 118 ports in
``/dev/shm`` with no ROS process running, and in full test runs a process whose node discovered
none of the nodes of its graph (twice) -- stale shared-memory ports are the suspect, not proven.
"""
from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path
from typing import Tuple

__all__ = ['clean_zombies', 'SHM_DIR']

SHM_DIR = Path('/dev/shm')
_SEGMENT_LOCK = re.compile(r'^fastrtps_[0-9a-z]{16}(_el|_sl)$')
_PORT_LOCK = re.compile(r'^fastrtps_port\d{1,5}(_el|_sl)$')


def _locked(path: Path) -> bool:
    """Whether a live process holds ``path`` locked (an exclusive non-blocking flock fails)."""
    try:
        with open(path, 'ab') as f:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(f, fcntl.LOCK_UN)
        return False
    except OSError:
        return True


def _remove(path: Path) -> bool:
    try:
        path.unlink()
        return True
    except OSError:
        return False


def clean_zombies(shm_dir: Path = SHM_DIR) -> Tuple[int, int]:
    """Remove the Fast DDS segments and ports no live process holds; (segments, ports) removed.

    Never raises (a missing directory, a file gone meanwhile: skipped).
    """
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return 0, 0
    segments = ports = 0
    for name in names:
        lock = shm_dir / name
        if _SEGMENT_LOCK.match(name):
            if not lock.exists() or _locked(lock):
                continue
            _remove(shm_dir / name[:-3])
            segments += _remove(lock)
        elif _PORT_LOCK.match(name):
            if not lock.exists() or _locked(lock):
                continue
            port = name[:-3]
            _remove(shm_dir / port)
            _remove(shm_dir / f'sem.{port}_mutex')
            ports += _remove(lock)
    return segments, ports
