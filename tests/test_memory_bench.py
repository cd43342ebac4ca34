"""The long-drive benchmark's measurement (backlash_estimator.memory_bench): a child's own peak memory."""
from __future__ import annotations

import sys

import pytest

from backlash_estimator.memory_bench import measure


def test_measure_gives_the_childs_own_peak_memory_and_names_a_failure():
    # 150 MB touched by the child (bytearray zero-fills): its peak, not this process's nor an earlier child's
    # (ru_maxrss would count the address space the child was forked from: 372 MB under a full pytest run)
    hog = bytearray(200_000_000)                       # this process big, as pytest is after a while
    big = measure(['-c', 'b = bytearray(150_000_000)'])
    small = measure(['-c', 'pass'])
    mod = measure(['-m', 'json.tool', '--help'])
    del hog
    assert 150 <= big['peak_mb'] < 150 + 60 and small['peak_mb'] < 60 and mod['peak_mb'] < 60
    assert big['wall_s'] > 0
    with pytest.raises(RuntimeError, match=r'exited 4:\n.*nope'):
        measure(['-c', 'import sys; print("nope"); sys.exit(4)'])
    with pytest.raises(RuntimeError, match='no peak memory'):
        measure(['-c', 'import os; os._exit(0)'])
    with pytest.raises(ValueError, match='MODULE'):
        measure([sys.executable, '-c', 'pass'])
