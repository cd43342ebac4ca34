"""Long-drive benchmark (``results/bench/memory.json``, issue 12 section 4b), run by ``make bench``.

For drives of 60 s, 600 s and 3600 s of the estimation drive: ``python -m powertrain_sim.generate``
makes the data set and ``python -m backlash_estimator.replay`` runs the estimator chain on it (its
default outputs, plots included), each a process of its own, measured from outside: the peak
resident memory (``ru_maxrss`` of that child, from ``os.wait4``) and the wall time (drive seconds
per wall second, the process's start-up included). Targets: peak memory <= 400 MB at every length
(independent of the length: a fleet's batch worker of one-hour drives on a laptop), replay >= 50x
real time at 60 s and at 3600 s.

About 15 minutes on the project's 2-core VM (the 3600 s drive dominates); ``lengths`` shortens it.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

from backlash_common.bench import Figure, machine_info

__all__ = ['bench_memory', 'measure']

#: drive lengths (s) of the benchmark
LENGTHS = (60.0, 600.0, 3600.0)
#: the targets of issue 12, 4b
PEAK_MB, REPLAY_SPEED = 400.0, 50.0


def measure(cmd: Sequence[str]) -> dict:
    """Run ``cmd`` (the repository's environment); its peak resident memory (MB) and wall time (s).

    Raises
    ------
    RuntimeError
        The command failed (its exit code and the end of its output).
    """
    t = time.monotonic()
    proc = subprocess.Popen(list(cmd), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.monotonic() - t
    if proc.returncode not in (0, 3):          # replay: 3 = the verdict is not 'ok', still a result
        raise RuntimeError(f'{" ".join(cmd)} exited {proc.returncode}:\n{out[-2000:]}')
    return {'peak_mb': usage.ru_maxrss / 1024.0, 'wall_s': wall, 'cpu_s': usage.ru_utime + usage.ru_stime}


def bench_memory(lengths: Sequence[float] = LENGTHS) -> dict:
    """Peak memory and speed of ``generate`` and ``replay`` on drives of ``lengths`` seconds."""
    runs = []
    figures = []
    with tempfile.TemporaryDirectory(prefix='memory_bench_') as tmp:
        for seconds in lengths:
            drive, out = Path(tmp) / f'drive_{seconds:g}', Path(tmp) / f'replay_{seconds:g}'
            print(f'bench memory: generate and replay a {seconds:g} s drive ...', flush=True)
            gen = measure([sys.executable, '-m', 'powertrain_sim.generate', str(drive), '--seconds', repr(seconds),
                           '--seed', '1', '--tooth-error', '0.0015', '--quiet'])
            rep = measure([sys.executable, '-m', 'backlash_estimator.replay', str(drive), '--out', str(out),
                           '--quiet'])
            row = {'seconds': seconds, 'generate': gen, 'replay': rep,
                   'generate_speed': seconds / gen['wall_s'], 'replay_speed': seconds / rep['wall_s'],
                   'files_mb': sum(f.stat().st_size for f in drive.iterdir()) / 1e6}
            runs.append(row)
            figures += [
                Figure(f'generate {seconds:g} s: peak memory', gen['peak_mb'], f'<= {PEAK_MB:g}',
                       gen['peak_mb'] <= PEAK_MB, 'MB'),
                Figure(f'replay {seconds:g} s: peak memory', rep['peak_mb'], f'<= {PEAK_MB:g}',
                       rep['peak_mb'] <= PEAK_MB, 'MB'),
                Figure(f'generate {seconds:g} s: speed', row['generate_speed'], None, None, 'x real time'),
            ]
            speed_target = seconds in (60.0, 3600.0)
            figures.append(Figure(f'replay {seconds:g} s: speed (start-up included)', row['replay_speed'],
                                  f'>= {REPLAY_SPEED:g}' if speed_target else None,
                                  row['replay_speed'] >= REPLAY_SPEED if speed_target else None, 'x real time'))
            for d in (drive, out):
                shutil.rmtree(d, ignore_errors=True)
    return {'benchmark': 'memory', 'runs': runs, 'figures': figures, 'machine': machine_info()}
