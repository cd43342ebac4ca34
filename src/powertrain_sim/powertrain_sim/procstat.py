"""CPU use of a graph's processes, read from the operating system (Linux ``/proc``).

:class:`CpuMeter` samples the CPU time (user + system) of each process of a
:class:`~powertrain_sim.run_graph.GraphRunner` now and then, together with
the simulated time the graph has reached; :meth:`CpuMeter.cores` gives each
process's CPU seconds per wall second between two simulated instants (the
start-up and the shutdown of the graph left out).
"""
from __future__ import annotations

import os
import time
from typing import Optional

__all__ = ['cpu_seconds', 'CpuMeter']

_TICK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100


def cpu_seconds(pid: int) -> Optional[float]:
    """User + system CPU time of a process (s), None if it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / _TICK


class CpuMeter:
    """Samples of the CPU time of named processes against wall and simulated time."""

    def __init__(self):
        self.samples: list = []   # (wall s, simulated s, {name: cpu s})

    def sample(self, pids: dict, sim_t: float) -> None:
        """One sample of every process in ``pids`` ({name: pid}) at simulated time ``sim_t``."""
        cpu = {}
        for name, pid in pids.items():
            c = cpu_seconds(pid)
            if c is not None:
                cpu[name] = c
        self.samples.append((time.monotonic(), float(sim_t), cpu))

    def cores(self, t_from: float, t_to: float) -> tuple[dict, float]:
        """CPU seconds per wall second of each process between simulated t_from and t_to.

        Uses the first sample at or after ``t_from`` and the last at or before
        ``t_to``; returns ({name: cores}, the wall seconds between them).
        """
        inside = [s for s in self.samples if t_from <= s[1] <= t_to]
        if len(inside) < 2:
            raise ValueError(f'CPU meter: fewer than two samples between simulated {t_from} and {t_to} s')
        (w0, _, c0), (w1, _, c1) = inside[0], inside[-1]
        wall = w1 - w0
        return {n: (c1[n] - c0[n]) / wall for n in c0 if n in c1}, wall
