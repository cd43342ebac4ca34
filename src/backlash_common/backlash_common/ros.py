"""Helpers shared by the project's nodes: parameters, QoS, time, diagnostics.

QoS choices (documented in the README):

- ``SENSOR_QOS`` -- pulses, ECS torque, truth, estimates, control status: RELIABLE,
  KEEP_LAST 10000, VOLATILE. In lockstep the plant runs as fast as the loop
  allows, which can outpace a consumer outside the loop (the estimators, a
  recorder): the deep reliable queue lets it fall up to 10 s of 1 kHz data
  behind without losing a sample, and -- unlike KEEP_ALL, which makes a
  reliable writer block on a slow reader -- a slow reader never stalls the
  publisher and with it the whole graph. A consumer further behind loses the
  oldest samples, which the pulse edge counter and the stamp checks of the
  estimators then report. A late joiner does not get history.
- ``COMMAND_QOS`` -- torque requests, driver demand: RELIABLE, KEEP_LAST 1000
  (10 s at 100 Hz: a recorder that falls behind loses nothing).
- ``CLOCK_QOS`` -- /clock: RELIABLE, KEEP_LAST 1 (rclpy's time source
  subscribes BEST_EFFORT depth 1, which matches).
- ``DIAG_QOS`` -- /diagnostics: RELIABLE, KEEP_LAST 10.
"""
from __future__ import annotations

import math
import sys
from typing import Any, Callable, Optional, Sequence

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['SENSOR_QOS', 'COMMAND_QOS', 'CLOCK_QOS', 'DIAG_QOS', 'ParameterError',
           'declare', 'ns_to_time', 'time_to_ns', 'diag_status', 'diag_array', 'run_node', 'finite',
           'drain', 'make_executor', 'declare_executor', 'spin_nodes', 'close_node', 'EXECUTORS', 'now_ns',
           'stamp_reference_ns', 'GC_WATCH', 'GcWatch', 'lock_memory', 'declare_lock_memory', 'POSITIVE',
           'NON_NEGATIVE']

SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
DIAG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


class ParameterError(ValueError):
    """A node parameter is invalid; the message names the parameter."""


def _short(x: float) -> str:
    return f'{x:g}'.replace('e+0', 'e').replace('e+', 'e').replace('e-0', 'e-')


def _guard(node: Node) -> dict:
    """The node's registry of range-checked parameters, with its on-set callback installed once.

    rclpy checks a descriptor's floating_point_range only for values of type
    double; a float parameter declared with dynamic typing (so that
    ``duration:=10`` works) also takes integers, which would bypass it. The
    callback refuses, for every parameter declared with a range or check,
    any set that leaves the range or fails the check.
    """
    registry = getattr(node, '_backlash_param_guard', None)
    if registry is None:
        registry = {}
        node._backlash_param_guard = registry

        def on_set(params):
            for param in params:
                entry = registry.get(param.name)
                if entry is None:
                    continue
                reason = _refusal(param.name, param.value, *entry)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
            return SetParametersResult(successful=True)
        node.add_on_set_parameters_callback(on_set)
    return registry


def _refusal(name: str, value: Any, lo, hi, check, must: str) -> str:
    """Why ``value`` is refused for parameter ``name`` ('' if it is not)."""
    if lo is not None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f'parameter {name!r}: expected a number, got {value!r}'
        if not (math.isfinite(value) and lo <= value <= hi):
            return f'parameter {name!r}: must lie within [{_short(lo)}, {_short(hi)}], got {value!r}'
    if check is not None:
        try:
            ok = check(value)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            return f'parameter {name!r}: {must or "invalid value"}, got {value!r}'
    return ''


#: ``check, must`` of :func:`declare` for a parameter that must be > 0 (``declare(node, k, 1.0, d, *POSITIVE)``)
POSITIVE = (lambda v: v > 0, 'must be > 0')
#: ``check, must`` of :func:`declare` for a parameter that must be >= 0
NON_NEGATIVE = (lambda v: v >= 0, 'must be >= 0')


def declare(node: Node, name: str, default: Any, description: str,
            check: Optional[Callable[[Any], bool]] = None, must: str = '', *,
            lo: Optional[float] = None, hi: Optional[float] = None, read_only: bool = False) -> Any:
    """Declare a typed parameter with a description (and range) and return its value.

    Parameters
    ----------
    node : Node
        The node.
    name : str
        Parameter name.
    default : bool, int, float, str or list of str
        Typed default; the parameter's type follows it (an int default for
        a float parameter is refused: write 1.0). It must lie in the range.
    description : str
        Meaning and unit, shown by ``ros2 param describe``.
    check : callable, optional
        Predicate on the value; on False a :class:`ParameterError` names the
        parameter and ``must``.
    lo, hi : float, optional
        Closed range of a numeric parameter (both or neither). It goes into
        the descriptor (``floating_point_range`` or ``integer_range``: shown
        by ``ros2 param describe``, enforced by rclpy on every set), and is
        checked here at start as well (an override outside it is a
        :class:`ParameterError`). ``check`` may narrow it further (an open
        bound: ``v > 0``).
    read_only : bool
        Refuse changes after start (``ros2 param set`` fails): for what
        the node builds its model, streams or timers from, which a change
        at run time would not reach or would make inconsistent.
    """
    if isinstance(default, list):
        ptype = ParameterType.PARAMETER_STRING_ARRAY
    else:
        ptype = _TYPES[type(default)]
    if (lo is None) != (hi is None):
        raise ValueError(f'declare {name!r}: give both lo and hi, or neither')
    if lo is not None and (isinstance(default, bool) or not isinstance(default, (int, float))):
        raise ValueError(f'declare {name!r}: a range needs a numeric parameter')
    # a float parameter also takes a whole number (duration:=10); other
    # types are checked below, naming the parameter
    desc = ParameterDescriptor(name=name, type=ptype, description=description,
                               dynamic_typing=isinstance(default, float), read_only=read_only)
    if lo is not None:
        if isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                            step=0.0)]
        else:
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        desc.additional_constraints = f'within [{_short(lo)}, {_short(hi)}]' + (f'; {must}' if must else '')
    elif must:
        desc.additional_constraints = must
    try:
        value = node.declare_parameter(name, default, desc).value
    except Exception as exc:  # noqa: BLE001 - rclpy raises several types for bad overrides
        raise ParameterError(f'parameter {name!r}: {exc}') from exc
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'parameter {name!r}: expected a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value) and check is None:
            raise ParameterError(f'parameter {name!r}: must be finite, got {value!r}')
    reason = _refusal(name, value, lo, hi, check, must)
    if reason:
        raise ParameterError(reason)
    if lo is not None or check is not None:
        _guard(node)[name] = (lo, hi, check, must)
    return value


def finite(x: float) -> bool:
    """True for a finite float."""
    return isinstance(x, (int, float)) and math.isfinite(x)


def ns_to_time(t_ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds."""
    t_ns = int(t_ns)
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def time_to_ns(stamp: Time) -> int:
    """Integer nanoseconds from builtin_interfaces/Time."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def now_ns(node: Node) -> int:
    """The node clock (ns): simulated time with ``use_sim_time``, else the system clock."""
    return node.get_clock().now().nanoseconds


def stamp_reference_ns(node: Node) -> Optional[int]:
    """The clock input stamps are checked against (ns): the node's own, or None under sim time.

    On the system clock (the car, the real-time graph) a stamp ahead of it
    by more than a tolerance is wrong. Under ``use_sim_time`` (lockstep
    simulation) the node's clock is the last ``/clock`` message it has
    handled, which lags its inputs by however far the node is behind (0.5 s
    of simulated time is 0.12 wall s at 4x): there only the order of the
    stamps is checked (:class:`backlash_common.inputs.StampGate` with None).
    """
    clock = node.get_clock()
    if getattr(clock, 'ros_time_is_active', False):
        return None
    return clock.now().nanoseconds


def diag_status(name: str, values: dict, level: int = 0, message: str = 'ok',
                hardware_id: str = '') -> DiagnosticStatus:
    """A DiagnosticStatus with key/value pairs (values formatted as text)."""
    status = DiagnosticStatus(level=bytes([level]), name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=str(k), value=(f'{v:.6g}' if isinstance(v, float) else str(v)))
                     for k, v in values.items()]
    return status


def diag_array(stamp: Time, statuses: Sequence[DiagnosticStatus]) -> DiagnosticArray:
    """A DiagnosticArray."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


#: executors a node can spin on (parameter ``executor`` of every node)
EXECUTORS = ('events', 'single_threaded')


def make_executor(kind: str = 'events', context=None):
    """An executor: ``'events'`` (rclpy.experimental.EventsExecutor) or ``'single_threaded'``.

    Measured on the project machine: a subscriber of a 1 kHz topic costs
    75 us per message on the events executor and 282 us on the
    single-threaded one; message handling dominates the nodes' CPU, so the
    events executor is the default of every node.
    """
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == 'single_threaded':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    raise ParameterError(f"parameter 'executor': must be one of {', '.join(EXECUTORS)}, got {kind!r}")


def declare_executor(node: Node) -> str:
    """Declare the node's ``executor`` parameter; its value."""
    return declare(node, 'executor', 'events',
                   "executor the node spins on: 'events' (rclpy.experimental.EventsExecutor, about 4x "
                   "cheaper per message) or 'single_threaded'", lambda v: v in EXECUTORS,
                   f'one of {", ".join(EXECUTORS)}')


def declare_lock_memory(node: Node) -> bool:
    """Declare the node's ``lock_memory`` parameter; its value."""
    return declare(node, 'lock_memory', False,
                   'lock the process in RAM (mlockall) before spinning, as a real-time process is: no '
                   'page of its code or data can be paged out and faulted back in mid-period')


def lock_memory(logger=None) -> bool:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)`` for this process; False (with a warning) if refused.

    A real-time process must not take page faults in its periods: a page of
    code dropped by the kernel's reclaim (file-backed pages go without swap,
    e.g. under DAMON's pageout, active on this project's machines) is read
    back from disk when next used -- tens of ms.
    """
    import ctypes
    import ctypes.util
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
        ok = libc.mlockall(1 | 2) == 0          # MCL_CURRENT | MCL_FUTURE
    except (OSError, AttributeError):
        ok = False
    if not ok and logger is not None:
        logger.warning('lock_memory: mlockall was refused (needs CAP_IPC_LOCK or a memlock limit): the '
                       'process may be paged out')
    return ok


class GcWatch:
    """Pauses of Python's garbage collector in this process (ms), for ``/diagnostics``.

    A full (generation 2) collection walks every object the process holds:
    measured here 20-90 ms in a node right after start-up (numpy, rclpy,
    scipy and the message modules loaded), which made a state estimate two
    periods late and the arbiter fall back. :func:`spin_nodes` therefore
    freezes what start-up created (``gc.freeze``: later collections skip
    it) before spinning; this watch shows what remains.
    """

    def __init__(self):
        import time
        self._clock = time.perf_counter   # bound now: the callback also runs at interpreter exit
        self.max_ms = 0.0
        self.over_5ms = 0
        self.collections = 0
        self._t0 = 0.0
        self.installed = False

    def install(self) -> None:
        """Start watching (once per process)."""
        if not self.installed:
            import gc
            gc.callbacks.append(self._callback)
            self.installed = True

    def _callback(self, phase: str, info: dict) -> None:
        if phase == 'start':
            self._t0 = self._clock()
            return
        ms = (self._clock() - self._t0) * 1e3
        self.collections += 1
        self.max_ms = max(self.max_ms, ms)
        if ms > 5.0:
            self.over_5ms += 1

    def values(self) -> dict:
        """``gc_pause_max_ms``, ``gc_pauses_over_5ms``, ``gc_collections``."""
        return {'gc_pause_max_ms': self.max_ms, 'gc_pauses_over_5ms': self.over_5ms,
                'gc_collections': self.collections}


#: the process's garbage-collector watch (installed by :func:`spin_nodes`)
GC_WATCH = GcWatch()


def warm_up_numerics() -> None:
    """Run the linear algebra once before the first period needs it.

    The first LAPACK call of a process makes OpenBLAS allocate its 32 MiB
    work buffer (measured: a new 32 MiB mapping in the wheel prefilter at
    its tooth-pattern learner's first fit -- 8192 page faults, 90 ms of
    system time inside one 10 ms pulse batch when the process is locked in
    RAM -- and in the plant at its first matrix exponential, 112 ms). A
    solve, a product and an inverse at start-up, with numpy's OpenBLAS and,
    where scipy is loaded, with scipy's, take that cost before spinning.
    """
    import numpy as np
    a = np.eye(8) + 0.01 * np.arange(64.0).reshape(8, 8) / 64
    b = np.ones((8, 2))
    np.linalg.solve(a, b)
    np.linalg.inv(a)
    _ = a @ a @ b
    if 'scipy' in sys.modules:
        # scipy carries an OpenBLAS of its own (the plant's matrix exponentials)
        import scipy.linalg
        scipy.linalg.expm(a)
        scipy.linalg.solve(a, b)
        scipy.linalg.blas.dgemm(1.0, a, b)


def spin_nodes(nodes: Sequence[Node], kind: str, done=None, lock: bool = False,
               after: Optional[Callable] = None) -> int:
    """Spin ``nodes`` on one executor of ``kind`` until shutdown (or ``done`` completes).

    ``after(executor)`` runs once the spin ended, on the same executor (a recorder's drain: the
    events executor only hears of messages through its own callbacks, a new one would not see those
    already queued).

    Before spinning, the linear algebra is warmed up
    (:func:`warm_up_numerics`), everything start-up created is collected
    once and frozen out of later garbage collections (see :class:`GcWatch`),
    and with ``lock`` the process is locked in RAM (:func:`lock_memory`).
    Returns ``done``'s result as an exit code (0 without one).
    """
    import gc
    executor = make_executor(kind)
    try:
        for node in nodes:
            executor.add_node(node)
        warm_up_numerics()
        gc.collect()
        gc.freeze()
        GC_WATCH.install()
        if lock and nodes:
            lock_memory(nodes[0].get_logger())
        # spin_once in a loop: in the pinned rclpy 7.1.6 the events executor's
        # spin() does not return on SIGINT and its spin_until_future_complete()
        # never returns (both measured); rclpy.ok() turns False on SIGINT
        while rclpy.ok() and (done is None or not done.done()):
            executor.spin_once(timeout_sec=0.1)
        if after is not None and rclpy.ok():
            after(executor)
        return int(done.result() or 0) if done is not None and done.done() else 0
    finally:
        try:
            executor.shutdown()
        except Exception:  # noqa: BLE001 - the context may be gone already
            pass


def close_node(node: Node) -> None:
    """``node.close()`` (if it has one: save logs) and ``destroy_node()``, quietly after shutdown."""
    close = getattr(node, 'close', None)
    if close is not None:
        close()
    try:
        node.destroy_node()
    except Exception:  # noqa: BLE001 - handles already gone with the context
        if rclpy.ok():
            raise


#: the exit code a forced exit reports (run_node keeps it current)
WATCHDOG_EXIT_CODE = [0]


def start_shutdown_watchdog(grace: float = 3.0) -> None:
    """Force the exit if the process has not ended ``grace`` s after the context stopped.

    In the pinned rclpy 7.1.6 a node has, rarely, not returned from its
    executor after SIGINT (seen twice in the graph test runs so far: a prefilter
    spinning a core, a scenario node ignoring SIGINT and SIGTERM until the
    runner's SIGKILL 7 s later). The work is done once the context is shut
    down, so a daemon thread waits for that, gives the normal teardown
    ``grace`` seconds, then prints every thread's stack (where it hung, for
    the bug report) and ends the process with the exit code the node had
    reached (:data:`WATCHDOG_EXIT_CODE`, 0 unless it failed). The thread
    sleeps on an event set by the context's on-shutdown callback, and checks
    ``rclpy.ok()`` once a second besides (1.1 us a call, measured): a SIGINT
    makes ``rclpy.ok()`` false without running the on-shutdown callbacks.
    """
    import faulthandler
    import os
    import threading

    stopped = threading.Event()
    rclpy.get_default_context().on_shutdown(stopped.set)

    def watch() -> None:
        while not stopped.wait(1.0) and rclpy.ok():
            pass
        stopped.clear()
        stopped.wait(grace)  # never set again: a plain sleep of grace seconds
        sys.stderr.write(f'shutdown watchdog: the process did not end {grace:g} s after the ROS '
                         'context stopped; forcing the exit. Threads:\n')
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(WATCHDOG_EXIT_CODE[0])

    threading.Thread(target=watch, name='shutdown-watchdog', daemon=True).start()


def _dump_stacks_on_sigusr1() -> None:
    """SIGUSR1 prints every thread's stack to stderr (the node's log) and the node runs on.

    ``run_graph`` sends it to a node that ignored SIGINT and SIGTERM, before its SIGKILL: the watchdog
    above cannot help when the context never stopped, and the stack says where the node hung.
    """
    import faulthandler
    import signal
    try:
        faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)
    except (AttributeError, ValueError, RuntimeError, OSError):   # no SIGUSR1 (Windows), no real stderr
        pass


def run_node(factory: Callable[[], Node], args=None, ordered_stop: bool = False) -> int:
    """Spin a node the ros2/demos way; returns the process exit code.

    The node spins on the executor its ``executor`` parameter names
    (default the events executor). It may expose a ``done`` future (the
    plant at the end of its duration); spinning stops when it completes. A
    :class:`ParameterError` (or ValueError/FileNotFoundError from loading a
    vehicle file) is logged as one line naming the parameter or file and
    gives exit code 2.

    ``ordered_stop`` (a recorder, a node with threads of its own): SIGINT / SIGTERM do not shut the ROS
    context down at once (rclpy's handler would, under whatever the node's threads are doing). The first
    signal ends the spin; a node with a ``drain`` method then takes what is queued,
    ``node.drain(stopping, executor)``, on the same executor (``stopping()`` turns True on a second
    signal: stop draining; a recorder: else the messages still queued for it would be lost, measured: a
    slow HIL run's bag held 447 of 1 200 pulse batches); then the node closes (``close()``: a bridge
    stops its receive thread, which publishes) and only then the context shuts down.
    """
    if ordered_stop:
        from rclpy.signals import SignalHandlerOptions
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    else:
        rclpy.init(args=args)
    start_shutdown_watchdog()
    _dump_stacks_on_sigusr1()
    node = None
    code = 0
    try:
        node = factory()
        kind = declare_executor(node)
        done = getattr(node, 'done', None)
        after = None
        if ordered_stop:
            import signal
            from rclpy.task import Future
            done = done or Future()
            signals = []

            def on_signal(signum, _frame) -> None:   # the first ends the spin, a second the drain
                signals.append(signum)
                if not done.done():
                    done.set_result(0)
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, on_signal)
            if hasattr(node, 'drain'):
                after = lambda executor: node.drain(lambda: len(signals) > 1, executor)  # noqa: E731
        code = spin_nodes([node], kind, done, declare_lock_memory(node), after)
        WATCHDOG_EXIT_CODE[0] = code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterError, ValueError, FileNotFoundError) as exc:
        if node is not None and not rclpy.ok():
            pass  # raised by a callback racing the shutdown: a clean stop
        else:
            print(f'error: {exc}', file=sys.stderr, flush=True)
            code = 2
            WATCHDOG_EXIT_CODE[0] = code
    except Exception:  # noqa: BLE001
        # A SIGINT shuts the context down under a running callback; its
        # publish then raises (RCLError, invalid handle). That is a clean
        # stop; anything else while the context is alive is a real failure.
        if rclpy.ok():
            WATCHDOG_EXIT_CODE[0] = 1
            raise
    finally:
        if node is not None:
            close_node(node)
        rclpy.try_shutdown()
    return code


def drain(node: Node, count: Callable[[], int], quiet: float = 0.5, limit: float = 30.0,
          executor=None, stop: Optional[Callable[[], bool]] = None,
          take: Optional[Callable[[], int]] = None,
          publishers: Optional[Callable[[], int]] = None, linger: float = 5.0) -> str:
    """Spin ``node`` until ``count()`` (messages handled) is unchanged for ``quiet`` s.

    For recorders after the graph stopped: the messages still queued for
    them are processed, however far behind they are, up to ``limit`` s.
    ``executor``: the executor the node is on (default: rclpy's global one).
    ``stop()`` True ends it at once (a second signal); ``take()`` is tried
    before each spin (a node reading its queues itself; the spin runs when it
    took nothing). ``publishers()``: how many publishers are still matched;
    while one is, the quiet time is ``linger`` s (at least ``quiet``): a
    reliable writer resends what its reader's full queue dropped only after
    its next heartbeat (Fast DDS's default period: 3 s) and the reader's
    request, so a live writer can still deliver after a silence (seen in CI:
    the last 125 of an 8 000-message burst lost to a 0.5 s quiet, the last
    567 to a 2 s quiet). Once quiet, the queues are read once more. Returns
    why it ended: ``'quiet'``, ``'limit'`` or ``'stop'``.
    """
    import time
    end = time.monotonic() + limit
    last = time.monotonic()
    seen = count()

    while True:
        silent = time.monotonic() - last
        # the graph query (publishers) only once quiet is over
        if silent >= quiet and (silent >= linger or publishers is None or publishers() == 0):
            if take is None or not take():
                return 'quiet'
        if stop is not None and stop():
            return 'stop'
        if time.monotonic() >= end:
            return 'limit'
        if take is None or not take():
            if executor is None:
                rclpy.spin_once(node, timeout_sec=0.05)
            else:
                executor.spin_once(timeout_sec=0.05)
        now = count()
        if now != seen:
            seen = now
            last = time.monotonic()
