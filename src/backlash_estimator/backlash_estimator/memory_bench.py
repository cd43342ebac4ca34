"""Long-drive benchmark (``results/bench/memory.json``, issue 12 section 4b), run by ``make bench``.

For drives of 60 s, 600 s and 3600 s of the estimation drive: ``python -m powertrain_sim.generate``
makes the data set and ``python -m backlash_estimator.replay`` runs the estimator chain on it (its
default outputs, plots included), each a process of its own: the peak resident memory of its own
address space (VmHWM, read by the child at its exit: :data:`_WRAPPER`) and the wall time (drive
seconds per wall second, the process's start-up included). The replay runs twice: as the command
line runs a single drive (on this 2-core machine its prefilter half in a worker process,
:mod:`.chain_worker`: its peak memory, which the worker reports, is added to the replay's: the sum
of two peaks, an upper bound of the pair's) and with ``--one-process`` (as a batch's drives run: the
memory a fleet worker needs). Targets: peak memory <= 400 MB at every length, both ways
(independent of the length: a fleet's batch worker of one-hour drives on a laptop), the replay's
chain (its summary's ``speed_vs_realtime``: drive seconds per wall second of the estimation, without
the start-up and the plots) >= 50x real time at 60 s and at 3600 s; the one-process chain, the
worker's CPU time and the whole command's speed beside it.

About 17 minutes on the project's 2-core VM (the 3600 s drive dominates); ``lengths`` shortens it.
"""
from __future__ import annotations

import json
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


#: run in the child: the measured program (``-m MODULE ARGS`` or ``-c CODE``), then, at its exit, the
#: peak resident memory of its own address space (VmHWM) into the file named by BACKLASH_PEAK_FILE.
#: (ru_maxrss of a child counts the address space it was forked from: a 150 MB child of a 370 MB pytest
#: process measured 372 MB.)
_WRAPPER = """
import atexit, os, runpy, sys
_out = os.environ.pop('BACKLASH_PEAK_FILE')
def _peak():
    with open('/proc/self/status') as f:
        kb = next(int(line.split()[1]) for line in f if line.startswith('VmHWM:'))
    with open(_out, 'w') as f:
        f.write(str(kb))
atexit.register(_peak)
if sys.argv[1] == '-m':
    sys.argv = sys.argv[2:]
    runpy.run_module(sys.argv[0], run_name='__main__', alter_sys=True)
else:
    code, sys.argv = sys.argv[2], ['-c'] + sys.argv[3:]
    exec(compile(code, '<string>', 'exec'), {'__name__': '__main__'})
"""


def measure(args: Sequence[str]) -> dict:
    """Run ``python ARGS`` (``['-m', MODULE, ...]`` or ``['-c', CODE]``); its peak resident memory (MB:
    the VmHWM of its own address space at its exit) and its wall time (s).

    Raises
    ------
    RuntimeError
        The program failed (its exit code and the end of its output), or it left without the peak
        (``os._exit``, a signal).
    """
    args = list(args)
    if not args or args[0] not in ('-m', '-c'):
        raise ValueError(f"measure: give ['-m', MODULE, ...] or ['-c', CODE], got {args[:2]}")
    with tempfile.TemporaryDirectory(prefix='peak_') as tmp:
        peak_file = Path(tmp) / 'peak_kb'
        env = dict(os.environ, BACKLASH_PEAK_FILE=str(peak_file))
        t = time.monotonic()
        proc = subprocess.run([sys.executable, '-c', _WRAPPER, *args], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, env=env)
        wall = time.monotonic() - t
        if proc.returncode not in (0, 3):      # replay: 3 = the verdict is not 'ok', still a result
            raise RuntimeError(f'python {" ".join(args[:2])} ... exited {proc.returncode}:\n{proc.stdout[-2000:]}')
        try:
            peak_kb = int(peak_file.read_text())
        except (OSError, ValueError):
            raise RuntimeError(f'python {" ".join(args[:2])} ... left no peak memory (exited without atexit)') \
                from None
    return {'peak_mb': peak_kb / 1024.0, 'wall_s': wall}


def bench_memory(lengths: Sequence[float] = LENGTHS) -> dict:
    """Peak memory and speed of ``generate`` and ``replay`` on drives of ``lengths`` seconds."""
    runs = []
    figures = []
    with tempfile.TemporaryDirectory(prefix='memory_bench_') as tmp:
        for seconds in lengths:
            drive, out = Path(tmp) / f'drive_{seconds:g}', Path(tmp) / f'replay_{seconds:g}'
            print(f'bench memory: generate and replay a {seconds:g} s drive ...', flush=True)
            gen = measure(['-m', 'powertrain_sim.generate', str(drive), '--seconds', repr(seconds), '--seed', '1',
                           '--tooth-error', '0.0015', '--quiet'])
            rep = measure(['-m', 'backlash_estimator.replay', str(drive), '--out', str(out), '--quiet'])
            summary = json.loads((out / 'summary.json').read_text())
            worker = summary.get('chain_worker') or {}
            rep['worker_peak_mb'] = worker.get('peak_mb', 0.0)
            rep['worker_cpu_s'] = worker.get('cpu_s')
            rep['peak_total_mb'] = rep['peak_mb'] + rep['worker_peak_mb']
            one = measure(['-m', 'backlash_estimator.replay', str(drive), '--out', str(out), '--quiet', '--force',
                           '--one-process'])
            one_summary = json.loads((out / 'summary.json').read_text())
            row = {'seconds': seconds, 'generate': gen, 'replay': rep, 'replay_one_process': one,
                   'generate_speed': seconds / gen['wall_s'], 'replay_speed': seconds / rep['wall_s'],
                   'chain_speed': summary.get('speed_vs_realtime'), 'chain_wall_s': summary.get('wall_time_s'),
                   'chain_speed_one_process': one_summary.get('speed_vs_realtime'),
                   'files_mb': sum(f.stat().st_size for f in drive.iterdir()) / 1e6}
            runs.append(row)
            two = 'two processes' if worker else 'one process'
            figures += [
                Figure(f'generate {seconds:g} s: peak memory', gen['peak_mb'], f'<= {PEAK_MB:g}',
                       gen['peak_mb'] <= PEAK_MB, 'MB'),
                Figure(f'replay {seconds:g} s: peak memory ({two}: the peaks summed)', rep['peak_total_mb'],
                       f'<= {PEAK_MB:g}', rep['peak_total_mb'] <= PEAK_MB, 'MB'),
                Figure(f'replay {seconds:g} s --one-process (a batch\'s drive): peak memory', one['peak_mb'],
                       f'<= {PEAK_MB:g}', one['peak_mb'] <= PEAK_MB, 'MB'),
                Figure(f'generate {seconds:g} s: speed', row['generate_speed'], None, None, 'x real time'),
            ]
            speed_target = seconds in (60.0, 3600.0)
            chain = row['chain_speed']
            figures.append(Figure(f'replay {seconds:g} s: chain speed ({two}; summary speed_vs_realtime)', chain,
                                  f'>= {REPLAY_SPEED:g}' if speed_target else None,
                                  (chain is not None and chain >= REPLAY_SPEED) if speed_target else None,
                                  'x real time'))
            if worker:
                figures.append(Figure(f'replay {seconds:g} s: the worker\'s CPU time', rep['worker_cpu_s'],
                                      None, None, 's'))
            figures.append(Figure(f'replay {seconds:g} s --one-process: chain speed', row['chain_speed_one_process'],
                                  None, None, 'x real time'))
            figures.append(Figure(f'replay {seconds:g} s: whole command (start-up, plots)', row['replay_speed'],
                                  None, None, 'x real time'))
            for d in (drive, out):
                shutil.rmtree(d, ignore_errors=True)
    return {'benchmark': 'memory', 'runs': runs, 'figures': figures, 'machine': machine_info()}
