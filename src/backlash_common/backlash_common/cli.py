"""Shared command-line helpers: clear errors, range-checked options, progress lines."""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from typing import Callable, Optional, Sequence, Union

__all__ = ['run_main', 'Progress', 'single_threaded_blas', 'bounded_float', 'bounded_int', 'seed_int',
           'check_range', 'SEED_MAX', 'EXIT_OK', 'EXIT_INTERNAL', 'EXIT_BAD_INPUT', 'EXIT_INVALID']

#: exit codes of every command (README "Exit codes")
EXIT_OK = 0          # done; the result is ``ok`` or ``degraded``
EXIT_INTERNAL = 1    # an internal error (a bug): traceback printed
EXIT_BAD_INPUT = 2   # bad input: file, key, row or option named, nothing written
EXIT_INVALID = 3     # done, but the result is ``invalid`` (written, marked as such)


#: largest seed the commands accept (numpy's legacy 32-bit seed range)
SEED_MAX = 2 ** 32 - 1


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f'{x:g}'


def _describe(lo, hi, lo_open: bool, hi_open: bool, unit: str, integer: bool) -> str:
    """'a number within [lo, hi] unit', 'an integer >= lo', ..."""
    what = 'an integer' if integer else 'a number'
    u = f' {unit}' if unit else ''
    if lo is not None and hi is not None:
        return f'{what} within {"(" if lo_open else "["}{_num(lo)}, {_num(hi)}{")" if hi_open else "]"}{u}'
    if lo is not None:
        return f'{what} {">" if lo_open else ">="} {_num(lo)}{u}'
    if hi is not None:
        return f'{what} {"<" if hi_open else "<="} {_num(hi)}{u}'
    return f'a finite number{u}' if not integer else what


def _in_range(value: float, lo, hi, lo_open: bool, hi_open: bool) -> bool:
    if lo is not None and (value <= lo if lo_open else value < lo):
        return False
    if hi is not None and (value >= hi if hi_open else value > hi):
        return False
    return True


def check_range(name: str, value: Union[int, float], lo: Optional[float] = None,
                hi: Optional[float] = None, unit: str = '', lo_open: bool = False,
                hi_open: bool = False) -> Union[int, float]:
    """Return ``value`` if it is finite and within the range, else raise ValueError naming ``name``.

    For values that do not come from argparse (a config file, a computed
    default); in a CLI's ``main`` the ValueError becomes ``error: ...`` and
    exit code 2 through :func:`run_main`.

    Parameters
    ----------
    name : str
        Option or key, for the message (e.g. ``'--seconds'``).
    value : int or float
        The value to check.
    lo, hi : float, optional
        Bounds (same unit as ``value``); None: unbounded on that side.
    unit : str
        Unit, for the message.
    lo_open, hi_open : bool
        Exclude the bound itself (``(0, 3600]``: ``lo_open=True``).

    Raises
    ------
    ValueError
        Not a finite number, or outside the range.
    """
    integer = isinstance(value, int) and not isinstance(value, bool)
    ok = integer or (isinstance(value, float) and math.isfinite(value))
    if not ok or not _in_range(value, lo, hi, lo_open, hi_open):
        raise ValueError(f'{name} must be {_describe(lo, hi, lo_open, hi_open, unit, integer)}, '
                         f'got {value!r}')
    return value


class _Bounded:
    """An argparse ``type``: parse a number and check its range (see :func:`bounded_float`)."""

    def __init__(self, name: str, lo, hi, unit: str, lo_open: bool, hi_open: bool, integer: bool):
        self.name, self.lo, self.hi, self.unit = name, lo, hi, unit
        self.lo_open, self.hi_open, self.integer = lo_open, hi_open, integer
        #: the accepted range as text, for help strings
        self.text = _describe(lo, hi, lo_open, hi_open, unit, integer)
        self.__name__ = 'int' if integer else 'float'

    def __call__(self, text: str) -> Union[int, float]:
        try:
            value = int(text, 10) if self.integer else float(text)
        except (TypeError, ValueError):
            value = None
        if value is None or (not self.integer and not math.isfinite(value)) \
                or not _in_range(value, self.lo, self.hi, self.lo_open, self.hi_open):
            raise argparse.ArgumentTypeError(f'{self.name} must be {self.text}, got {text!r}')
        return value

    def __repr__(self) -> str:
        return f'<{self.name}: {self.text}>'


def bounded_float(name: str, lo: Optional[float] = None, hi: Optional[float] = None, unit: str = '',
                  lo_open: bool = False, hi_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type`` for a finite float within a physical range.

    A value that is not a number, not finite (``nan``, ``inf``, ``1e400``)
    or outside the range is refused by argparse (``error: argument NAME:
    NAME must be a number within [lo, hi] unit, got '...'``, exit code 2)
    before the command does anything.

    Parameters
    ----------
    name : str
        The option (``'--alpha-scale'``), for the message.
    lo, hi : float, optional
        Bounds, in the option's unit; None: unbounded on that side.
    unit : str
        Unit for the message (``'s'``, ``'rad'``, ``'Hz'``).
    lo_open, hi_open : bool
        Exclude the bound (``bounded_float('--seconds', 0, 3600, 's', lo_open=True)``: ``(0, 3600] s``).

    Returns
    -------
    callable
        ``parse(text) -> float``; its ``text`` attribute describes the range
        (e.g. ``'a number within [0.1, 10]'``) for help strings.

    Examples
    --------
    >>> p.add_argument('--alpha-scale', type=bounded_float('--alpha-scale', 0.1, 10), default=1.0)
    """
    return _Bounded(name, lo, hi, unit, lo_open, hi_open, integer=False)


def bounded_int(name: str, lo: Optional[int] = None, hi: Optional[int] = None,
                unit: str = '') -> Callable[[str], int]:
    """An argparse ``type`` for a decimal integer within ``[lo, hi]`` (see :func:`bounded_float`)."""
    return _Bounded(name, lo, hi, unit, False, False, integer=True)


def seed_int(name: str = '--seed') -> Callable[[str], int]:
    """An argparse ``type`` for a seed: an integer within [0, :data:`SEED_MAX`]."""
    return bounded_int(name, 0, SEED_MAX)


def single_threaded_blas() -> None:
    """Keep BLAS to one thread in this process.

    The matrices here are tiny (<= 8x8); a threaded BLAS only adds spinning
    threads that fight the other processes of the graph for the cores
    (measured: scipy's expm went from 15 us to 8 ms while another process
    loaded the second core). Must run before numpy is imported to take effect.
    """
    for var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ.setdefault(var, '1')


def return_freed_memory(threshold: int = 256 * 1024) -> bool:
    """Let freed large blocks go back to the system (glibc): a fixed mmap threshold.

    glibc raises its mmap threshold each time a large block is freed (up to
    32 MB), after which such blocks come from the heap and stay in the
    process when freed: a long replay's passing arrays (a block of a file, a
    piece of the drive) then add up in its resident memory (measured: 168 ->
    442 MB over a 600 s drive whose live data stayed under 2 MB). A fixed
    threshold keeps blocks of ``threshold`` bytes and more in mappings of
    their own, unmapped when freed. Returns whether it took effect (False
    off glibc).
    """
    import ctypes
    import ctypes.util
    name = ctypes.util.find_library('c')
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        m_mmap_threshold = -3
        return bool(libc.mallopt(m_mmap_threshold, int(threshold)))
    except (OSError, AttributeError):
        return False


def run_main(main: Callable[[Optional[Sequence[str]]], int], argv: Optional[Sequence[str]] = None) -> int:
    """Run a CLI main; turn expected errors into one line and exit code 2.

    ValueError (including VehicleError), FileNotFoundError and
    NotADirectoryError are user errors: their message names the file, key
    or option, and no traceback is printed. SIGTERM is turned into
    SystemExit(143) so that result folders being written are removed
    (:class:`backlash_common.outdir.ResultDir`); Ctrl-C exits 130 the same way.
    """
    def _term(signum, frame):
        raise SystemExit(128 + signum)

    try:
        previous = signal.signal(signal.SIGTERM, _term)
    except ValueError:  # not the main thread
        previous = None
    try:
        return int(main(argv) or 0)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except SystemExit as exc:
        if exc.code == 128 + signal.SIGTERM:
            print('terminated', file=sys.stderr)
        raise
    except (ValueError, FileNotFoundError, NotADirectoryError, PermissionError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class Progress:
    """Progress report of a long run on stderr.

    On a terminal, one line rewritten in place (``\\r``) at most every
    0.5 s wall. Redirected (a log file, a pipe), whole lines only: a line
    when ``log_every`` wall seconds have passed since the last one or the
    run has advanced by ``log_fraction`` of ``total`` since the last one
    (so at most about ``1 / log_fraction + wall / log_every`` lines), and
    the final line (``done >= total``) once.

    Parameters
    ----------
    total : float
        Amount of work at the end (in ``unit``).
    label : str
        Start of each line (``'simulating'``).
    unit : str
        Unit of ``total`` and ``done`` (``'s'``: simulated seconds).
    stream : file-like, optional
        Where to write (default ``sys.stderr``); a terminal if its
        ``isatty()`` says so.
    log_every : float
        Redirected output: wall seconds between lines (s).
    log_fraction : float
        Redirected output: fraction of ``total`` between lines (-).
    clock : callable
        Wall clock (s), for tests.
    """

    def __init__(self, total: float, label: str, unit: str = 's', stream=None,
                 log_every: float = 10.0, log_fraction: float = 0.1,
                 clock: Callable[[], float] = time.monotonic):
        self.total = total
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.log_every = log_every
        self.log_fraction = log_fraction
        self.clock = clock
        self.start = clock()
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self._last = 0.0 if self.tty else self.start
        self._last_done = 0.0
        self._finished = False

    def _due(self, now: float, done: float) -> bool:
        if done >= self.total:
            return not self._finished
        if self.tty:
            return now - self._last >= 0.5
        return (now - self._last >= self.log_every
                or done - self._last_done >= self.log_fraction * self.total)

    def __call__(self, done: float) -> None:
        """Report ``done`` (in ``unit``) if a line is due."""
        now = self.clock()
        if not self._due(now, done):
            return
        self._last, self._last_done = now, done
        self._finished = done >= self.total
        pct = 100.0 * done / self.total if self.total else 100.0
        elapsed = max(now - self.start, 1e-9)
        prefix, end = ('\r', '\n' if self._finished else '') if self.tty else ('', '\n')
        self.stream.write(f'{prefix}{self.label}: {self.text(done, pct, elapsed)}{end}')
        self.stream.flush()

    def text(self, done: float, pct: float, elapsed: float) -> str:
        """The line after the label: ``done`` of the total, percent ``pct``, ``elapsed`` wall seconds."""
        return (f'{done:.1f}/{self.total:.1f} {self.unit} ({pct:3.0f} %, {done / elapsed:.1f} {self.unit}/s '
                'wall)')
