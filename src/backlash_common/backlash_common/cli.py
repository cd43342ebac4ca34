"""Shared command-line helpers: clear errors, progress lines."""
from __future__ import annotations

import os
import sys
import time
from typing import Callable, Optional, Sequence

__all__ = ['run_main', 'Progress', 'single_threaded_blas']


def single_threaded_blas() -> None:
    """Keep BLAS to one thread in this process.

    The matrices here are tiny (<= 8x8); a threaded BLAS only adds spinning
    threads that fight the other processes of the graph for the cores
    (measured: scipy's expm went from 15 us to 8 ms while another process
    loaded the second core). Must run before numpy is imported to take effect.
    """
    for var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ.setdefault(var, '1')


def run_main(main: Callable[[Optional[Sequence[str]]], int], argv: Optional[Sequence[str]] = None) -> int:
    """Run a CLI main; turn expected errors into one line and exit code 2.

    ValueError (including VehicleError), FileNotFoundError and
    NotADirectoryError are user errors: their message names the file, key
    or option, and no traceback is printed.
    """
    try:
        return int(main(argv) or 0)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, NotADirectoryError, PermissionError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2


class Progress:
    """One-line progress report on stderr for long runs."""

    def __init__(self, total: float, label: str, unit: str = 's', stream=None):
        self.total = total
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.start = time.monotonic()
        self._last = 0.0

    def __call__(self, done: float) -> None:
        now = time.monotonic()
        if now - self._last < 0.5 and done < self.total:
            return
        self._last = now
        pct = 100.0 * done / self.total if self.total else 100.0
        rate = done / max(now - self.start, 1e-9)
        end = '\n' if done >= self.total else ''
        tty = getattr(self.stream, 'isatty', lambda: False)()
        prefix = '\r' if tty else ''
        if not tty:
            end = '\n'
        self.stream.write(f'{prefix}{self.label}: {done:.1f}/{self.total:.1f} {self.unit} '
                          f'({pct:3.0f} %, {rate:.1f} {self.unit}/s wall){end}')
        self.stream.flush()
