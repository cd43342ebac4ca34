"""CPU use of a graph's processes, and the machine's own stalls (Linux).

:class:`CpuMeter` samples the CPU time (user + system) of each process of a
:class:`~powertrain_sim.run_graph.GraphRunner` now and then, together with
the simulated time the graph has reached; :meth:`CpuMeter.cores` gives each
process's CPU seconds per wall second between two simulated instants (the
start-up and the shutdown of the graph left out).

:class:`StallProbe` runs ``python -m powertrain_sim.procstat --stall-probe``
beside a graph, at the highest real-time priority where permitted: a loop
that sleeps 1 ms and writes down every wake-up more than 5 ms late. Nothing
in user space delays a SCHED_FIFO 99 process, so what it sees is the
machine's (kernel's, hypervisor's) own stall: the floor under every
latency figure of the run.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

__all__ = ['cpu_seconds', 'CpuMeter', 'StallProbe', 'busy_threads', 'main']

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
        ``t_to``; returns ({name: cores}, the wall seconds between them). A
        process missing from some of those samples (started late, or gone
        before the last: a vehicle side that ended its drive) is measured
        between the first and the last sample that have it; one in fewer than
        two samples is left out.
        """
        inside = [s for s in self.samples if t_from <= s[1] <= t_to]
        if len(inside) < 2:
            raise ValueError(f'CPU meter: fewer than two samples between simulated {t_from} and {t_to} s')
        first: dict = {}
        last: dict = {}
        for w, _, cpu in inside:
            for n, c in cpu.items():
                first.setdefault(n, (w, c))
                last[n] = (w, c)
        cores = {n: (last[n][1] - c0) / (last[n][0] - w0) for n, (w0, c0) in first.items() if last[n][0] > w0}
        return cores, inside[-1][0] - inside[0][0]


class StallProbe:
    """The machine's stalls during a run: a SCHED_FIFO 99 process woken every 1 ms (see the module).

    ``start()``, then ``stop()`` returns ``[(wall ns, late ms), ...]`` of
    every wake-up more than 5 ms late; ``priority`` says whether real-time
    priority was granted.
    """

    def __init__(self, out: Path):
        self.out = Path(out)
        self.proc = None
        self.priority = False

    def start(self) -> 'StallProbe':
        """Start the probe process."""
        cmd = [sys.executable, '-m', 'powertrain_sim.procstat', '--stall-probe', str(self.out)]
        try:
            self.priority = subprocess.run(['chrt', '-f', '99', 'true'], capture_output=True,
                                           timeout=10).returncode == 0
        except (OSError, subprocess.SubprocessError):
            self.priority = False
        self.proc = subprocess.Popen((['chrt', '-f', '99'] if self.priority else []) + cmd,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)
        return self

    def stop(self) -> list:
        """Stop it; the late wake-ups it saw."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        out = []
        if self.out.exists():
            for line in self.out.read_text().split():
                wall, _, ms = line.partition(',')
                out.append((int(wall), float(ms)))
        return out


_POLICY = {0: 'OTHER', 1: 'FIFO', 2: 'RR', 3: 'BATCH', 5: 'IDLE', 6: 'DEADLINE'}


def _thread_samples() -> dict:
    """{(pid, tid): (process name, thread name, state, CPU ticks, policy, rt priority)} of every thread."""
    out = {}
    for pdir in Path('/proc').glob('[0-9]*'):
        try:
            proc = (pdir / 'comm').read_text().strip()
            tasks = list((pdir / 'task').glob('[0-9]*/stat'))
        except OSError:
            continue                      # gone meanwhile
        for task in tasks:
            try:
                comm, _, rest = task.read_text().rpartition(')')
                f = rest.split()
                out[(int(pdir.name), int(task.parent.name))] = (
                    proc, comm.partition('(')[2], f[0], int(f[11]) + int(f[12]), _POLICY.get(int(f[38]), f[38]),
                    int(f[37]))
            except (OSError, IndexError, ValueError):
                continue                  # gone meanwhile, or not a thread's stat line
    return out


def busy_threads(interval: float = 0.5, min_share: float = 0.05) -> str:
    """The machine's busy threads, busiest first: for a graph that hangs, which threads run and which wait.

    Parameters
    ----------
    interval : float
        Time between the two samples of /proc (s).
    min_share : float
        Share of a core (0-1) from which a thread is listed; a real-time thread that is runnable (R)
        is listed whatever its share (under SCHED_FIFO it waits for a spinning peer as long as that spins).

    Returns
    -------
    str
        A header and one line per thread: pid, tid, process and thread name, state (R runnable,
        S sleeping, D in the kernel, T stopped), share of a core, scheduling policy (FIFO / RR:
        real-time) and priority; '' on a system without /proc.
    """
    t0 = time.monotonic()
    a = _thread_samples()
    t1 = time.monotonic()
    time.sleep(interval)
    t2 = time.monotonic()
    b = _thread_samples()
    span = max((t2 + time.monotonic() - t0 - t1) / 2, 1e-3)     # between the scans' midpoints (s)
    rows = []
    for key, (proc, comm, state, ticks, policy, rtprio) in b.items():
        share = (ticks - a[key][3]) / _TICK / span if key in a else 0.0
        if share >= min_share or (policy in ('FIFO', 'RR') and state == 'R'):
            rows.append((share, key, proc, comm, state, policy, rtprio))
    rows.sort(key=lambda r: -r[0])
    lines = [f'{key[0]:>7} {key[1]:>7}  {proc[:16]:<16} {comm[:16]:<16} {state}  {share * 100:5.0f} %  '
             f'{policy} {rtprio}' for share, key, proc, comm, state, policy, rtprio in rows]
    return ('    pid     tid  process          thread           state  core  policy\n' + '\n'.join(lines)) \
        if b else ''


def _probe(path: str) -> int:
    import signal
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    last = time.monotonic_ns()
    with open(path, 'w') as f:
        while not stop:
            time.sleep(0.001)
            now = time.monotonic_ns()
            if now - last > 6_000_000:          # 1 ms sleep + 5 ms late
                f.write(f'{time.time_ns()},{(now - last) * 1e-6 - 1.0:.2f}\n')
                f.flush()
            last = now
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m powertrain_sim.procstat --stall-probe FILE`` (used by :class:`StallProbe`)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2 or args[0] != '--stall-probe':
        print('usage: python -m powertrain_sim.procstat --stall-probe FILE', file=sys.stderr)
        return 2
    return _probe(args[1])


if __name__ == '__main__':
    sys.exit(main())
