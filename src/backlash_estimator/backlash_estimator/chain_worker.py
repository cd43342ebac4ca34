"""The replay's chain on two cores: the edges-to-prefilter half in a second process.

Nothing downstream of the prefilters feeds back into them
(:mod:`.chain_samples`), so a single drive's replay can run that half
(decoders, tooth-pattern learners, prefilters: about half of the chain's
time) in a process of its own while this one aligns the ECS clock and then
steps the size and state estimators on the readings as they come. The
numbers are those of the one-process loop, to the bit: the same classes
compute them in the same order; only where they run differs.

:class:`RemoteStage` starts ``python -m backlash_estimator.chain_worker``
and gives it, pickled on its stdin, the chain's settings and where the edge
stamps are (a spilled store's file, read-only, or the array); the worker
sends back, pickled on its stdout, the readings in passes of
``_SAMPLE_CHUNK`` instants, then its decoder counters, its CPU time and its
peak memory (the memory benchmark adds it to this process's). A reader
thread here keeps at most :data:`QUEUE_CHUNKS` passes waiting (32 MiB):
the worker runs ahead while this process reads the truth and aligns the ECS
clock, and waits when that is full. An error in the worker comes back as its message and type; a worker
that dies is reported with its exit status.
"""
from __future__ import annotations

import math
import os
import pickle
import queue
import resource
import subprocess
import sys
import threading
from array import array
from collections import deque
from typing import Optional

__all__ = ['RemoteStage', 'usable_cores', 'QUEUE_CHUNKS']

#: passes of readings the reader thread keeps waiting for the estimators (8192 instants x 32 B each: 32 MiB,
#: 1 049 s of drive; the worker makes about 110 s of drive a second here, and this process reads the truth and
#: aligns the ECS clock for 5.6 s of a one-hour drive before its estimators start: 64 would fill, 620 s made)
QUEUE_CHUNKS = 128
#: edge stamps the worker pushes at a time (its decoder's bulk path needs >= 128)
_PIECE = 16384


def usable_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:      # not on Linux
        return os.cpu_count() or 1


class RemoteStage:
    """The :class:`~.chain_samples.SampleStage` of a chain with these settings, run by a worker process
    on ``engine`` and ``wheel`` (:class:`~.drive_input.Edges`); the ``stage`` of a
    :class:`~.chain_loop.ChainLoop` in this one.

    Parameters
    ----------
    chain_args : tuple
        :class:`~.chain.EstimatorChain`'s arguments (vehicle, size and state parameters, prefilter
        sections, use_prefilter): the worker builds the same chain.
    engine, wheel : Edges
        The raw edge stamps (s).
    t_end : float, optional
        Last instant (s), as :class:`~.chain_samples.SampleStage`'s.
    """

    def __init__(self, chain_args: tuple, engine, wheel, t_end: Optional[float] = None):
        request = {'chain': chain_args, 'engine': engine.spec(), 'wheel': wheel.spec(), 't_end': t_end}
        self._proc = subprocess.Popen([sys.executable, '-m', 'backlash_estimator.chain_worker'],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_CHUNKS)
        self._chunks: deque = deque()      # (k0, array) received, not yet taken
        self._k_next = None                # the instant after the last one received
        self._first = ((), ())
        self._final = None                 # the worker's last message
        self._stop = False
        try:
            pickle.dump(request, self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._proc.stdin.close()
        except BrokenPipeError:
            pass                           # it died at once: the reader reports its exit status
        self._reader = threading.Thread(target=self._read, name='chain_worker_reader', daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ the worker's messages
    def _read(self) -> None:
        src = self._proc.stdout
        try:
            while not self._stop:
                try:
                    msg = pickle.load(src)
                except EOFError:
                    msg = ('died',)
                self._queue.put(msg)
                if msg[0] in ('end', 'error', 'died'):
                    return
        except Exception as exc:           # an unreadable message
            self._queue.put(('error', 'RuntimeError', f'unreadable message from the chain worker: {exc!r}'))

    def _handle(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == 'samples':
            _, k0, self._first, data = msg
            buf = array('d')
            buf.frombytes(data)
            self._chunks.append((k0, buf))
            self._k_next = k0 + len(buf) // 4
        elif kind == 'end':
            self._final = msg[1]
            self._first = self._final['first_times']
        elif kind == 'error':
            _, name, text = msg
            exc = {'ValueError': ValueError, 'MemoryError': MemoryError}.get(name, RuntimeError)
            raise exc(text if exc is not RuntimeError else f'the chain worker failed: {name}: {text}')
        else:
            code = self._proc.wait()
            raise RuntimeError(f'the chain worker exited with status {code} before its end')

    def wait(self) -> None:
        """Take the worker's next message (waiting for it), and any more already here."""
        if self._final is not None:
            return
        self._handle(self._queue.get())
        while self._final is None:
            try:
                self._handle(self._queue.get_nowait())
            except queue.Empty:
                return

    def pump(self, loop) -> None:
        """Run ``loop`` as the readings come, then end it (``loop.end()``)."""
        while self._final is None:
            self.wait()
            loop.run()
        loop.end()

    # ------------------------------------------------------------------ the stage's interface
    @property
    def ended(self) -> bool:
        return self._final is not None

    def first_times(self) -> tuple:
        return self._first

    def last_ready(self) -> int:
        if self._final is not None:
            return self._final['last_k']
        return -1 if self._k_next is None else self._k_next - 1

    def take(self, k0: int, k1: int, out: array) -> None:
        chunks = self._chunks
        while chunks and k0 <= k1:
            c0, buf = chunks[0]
            n = len(buf) // 4
            if c0 + n <= k0:                # before this loop's start (the worker starts earlier)
                chunks.popleft()
                continue
            a, b = k0 - c0, min(k1 - c0 + 1, n)
            if a < 0:
                break                       # (a gap: reported below)
            out.extend(buf[4 * a:4 * b])
            k0 = c0 + b
            if b == n:
                chunks.popleft()
        if k0 <= k1:
            raise RuntimeError(f'chain worker: instants {k0}..{k1} asked for before they came')

    def end(self) -> None:
        while self._final is None:
            self.wait()

    def decoder_counters(self) -> dict:
        return dict(self._final['counters'])

    @property
    def stats(self) -> dict:
        """The worker's CPU time (s) and peak resident memory (MB), after its end."""
        return {k: self._final[k] for k in ('cpu_s', 'peak_mb')}

    def close(self) -> None:
        """Stop the worker (if still running) and its reader."""
        self._stop = True
        if self._proc.poll() is None and self._final is None:
            self._proc.kill()
        while True:                         # unblock the reader if it waits on a full queue
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        self._proc.wait()
        self._reader.join(timeout=5)
        self._proc.stdout.close()

    def __enter__(self) -> 'RemoteStage':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------- the worker
def _peak_mb() -> float:
    with open('/proc/self/status') as f:
        return next(int(line.split()[1]) for line in f if line.startswith('VmHWM:')) / 1024.0


def _work(request: dict, send) -> None:
    from .chain import make_sensors
    from .chain_loop import _SAMPLE_CHUNK
    from .chain_samples import SampleStage, interleave
    from .drive_input import Edges

    vehicle, _, state_p, prefilter, use_prefilter = request['chain']
    dt = state_p.dt
    stage = SampleStage(make_sensors(vehicle, prefilter), dt, use_prefilter, request['t_end'])
    engine, wheel = Edges.from_spec(request['engine']), Edges.from_spec(request['wheel'])
    nxt = [None]                            # the next instant to send

    def emit() -> None:
        if nxt[0] is None:
            e_first, w_first = stage.first_times()
            if len(e_first) < 3 or len(w_first) < 3:
                return
            nxt[0] = int(math.ceil(max(e_first[2], w_first[2]) / dt))   # (the loop starts there or later)
        k1 = stage.last_ready()
        first = stage.first_times()
        for k0 in range(nxt[0], k1 + 1, _SAMPLE_CHUNK):
            buf = array('d')
            stage.take(k0, min(k0 + _SAMPLE_CHUNK - 1, k1), buf)
            send(('samples', k0, first, buf.tobytes()))
        nxt[0] = max(nxt[0], k1 + 1)

    def pieces(edges):              # the first readings go out after a piece, not after a 262 144-edge block
        for b in edges.blocks():
            for a in range(0, len(b), _PIECE):
                yield (b[a:a + _PIECE],)
    interleave({'engine': pieces(engine), 'wheel': pieces(wheel)},
               lambda sensor, block: stage.push_edge_times(sensor, block[0]), emit)
    stage.end()
    emit()
    ru = resource.getrusage(resource.RUSAGE_SELF)
    send(('end', {'last_k': stage.last_ready(), 'counters': stage.decoder_counters(),
                  'first_times': stage.first_times(), 'cpu_s': ru.ru_utime + ru.ru_stime,
                  'peak_mb': _peak_mb()}))


def main() -> int:
    """The worker: a request pickled on stdin, the messages pickled on stdout."""
    out = os.fdopen(os.dup(sys.stdout.fileno()), 'wb')
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # nothing else may write into the message stream:
    sys.stdout = sys.stderr                             # prints and C-level writes go to stderr

    def send(msg) -> None:
        pickle.dump(msg, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()
    try:
        request = pickle.load(sys.stdin.buffer)
        _work(request, send)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:                 # the replay stopped
        return 1
    except BaseException as exc:
        try:
            send(('error', type(exc).__name__, str(exc)))
        except BrokenPipeError:
            pass
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
