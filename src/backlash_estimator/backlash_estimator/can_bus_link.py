"""The bus life cycle of the ``can_bridge`` node (ROS-free): open, Notifier, failures, back-off, close.

:class:`CanBusLink` owns one python-can bus at a time and the ``can.Notifier`` that reads it; the node
(:mod:`backlash_estimator.nodes.can_bridge`) drives it from its lifecycle transitions and gives it
what is ROS in it as callables: the bus factory (``can.Bus`` or a stub), a one-shot timer
(``schedule(delay_s, fn)`` / ``cancel(handle)``: the retries run on the caller's thread, the node's
executor), ``wake()`` (schedules :meth:`CanBusLink.handle_failure` on that thread) and a logger
(rclpy's: ``info(text)``, ``warn(text, throttle_duration_sec=...)``).

- :meth:`~CanBusLink.configure` takes the ``can.Bus`` keyword arguments, the receiving listener
  (the bridge's :class:`~backlash_estimator.can_bridge_core.CanBridgeCore`), an optional per-frame
  hook and the back-off bounds, and opens the bus; a bus that cannot be opened is reported
  (``state`` ``'down'``, ``last_open_error``) and retried after ``reconnect_min`` s, doubling up to
  ``reconnect_max`` s;
- :meth:`~CanBusLink.activate` drops the frames queued while inactive and starts the Notifier
  (its thread feeds the listener); :meth:`~CanBusLink.deactivate` stops it (joined);
- a failure -- ``bus.recv`` raising (the Notifier reports it), :meth:`~CanBusLink.send` raising, a
  bus-off error frame (socketcan ``CAN_ERR_BUSOFF``) -- is noted on the Notifier's thread
  (:meth:`~CanBusLink.report_failure`: first one wins, ``wake()``) and handled on the caller's thread
  (:meth:`~CanBusLink.handle_failure`): the bus is closed (``bus_failures``, ``last_failure``) and
  reopened with back-off (``reconnects`` counts the successes), the Notifier restarted if active.
  A report of an older bus (``generation``) is ignored;
- :meth:`~CanBusLink.release` stops the Notifier, closes the bus and cancels a pending retry.

Counters (in the ``counters`` dict given, shared with the node's ``/diagnostics``): ``bus_failures``,
``reconnects``, ``open_failures``, ``flushed_frames``, ``send_errors``.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Dict, Optional

import can

__all__ = ['CanBusLink', 'BusListener', 'CAN_ERR_BUSOFF', 'LINK_COUNTERS']

#: error class bit of a bus-off error frame (linux/can/error.h), in the frame's arbitration id
CAN_ERR_BUSOFF = 0x00000040
#: the counters the link keeps
LINK_COUNTERS = ('bus_failures', 'reconnects', 'open_failures', 'flushed_frames', 'send_errors')
_NOTIFIER_TIMEOUT = 0.1         # s per bus.recv of the Notifier (bounds the stop)
_ERROR_PAUSE = 0.05             # s the Notifier thread rests after a receive error (a dead bus fails at once)
_FLUSH_LIMIT = 100_000          # frames dropped at most at activation
_THROTTLE = 5.0                 # s between repeats of a warning


class BusListener(can.Listener):
    """The Notifier's listener for one opened bus: feeds the sink, spots bus-off, reports receive errors.

    Parameters
    ----------
    link : CanBusLink
        Where failures are reported.
    sink : can.Listener
        Receives every frame (the bridge's core).
    generation : int
        The bus's generation (``CanBusLink.generation`` when it was opened).
    on_frame : callable, optional
        ``on_frame(msg)`` after the sink, per frame (the raw frame queue).
    """

    def __init__(self, link: 'CanBusLink', sink: can.Listener, generation: int,
                 on_frame: Optional[Callable[[can.Message], None]] = None):
        self.link = link
        self.sink = sink
        self.generation = generation
        self.on_frame = on_frame
        self._feed = sink.on_message_received

    def on_message_received(self, msg: can.Message) -> None:
        """One received frame (Notifier thread)."""
        if msg.is_error_frame and msg.arbitration_id & CAN_ERR_BUSOFF:
            self.link.report_failure(self.generation, 'bus-off (error frame)')
        self._feed(msg)
        if self.on_frame is not None:
            self.on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        """``bus.recv`` raised (Notifier thread): counted by the sink, reported as a bus failure."""
        self.sink.on_error(exc)
        self.link.report_failure(self.generation, f'receive: {type(exc).__name__}: {exc}')
        time.sleep(_ERROR_PAUSE)

    def stop(self) -> None:
        """Nothing to release (the link owns the bus and the Notifier)."""


class CanBusLink:
    """One bus at a time, its Notifier, its failures and reopening (see the module docstring).

    Parameters
    ----------
    factory : callable
        Builds a bus from ``can.Bus``'s keyword arguments (``can.Bus``, or a stub in tests).
    schedule : callable
        ``schedule(delay_s, fn) -> handle``: call ``fn()`` once after ``delay_s`` s on the thread that
        drives the link (the node: a steady-clock timer of its executor).
    cancel : callable
        ``cancel(handle)``: drop a scheduled call (done or not).
    wake : callable
        ``wake()`` from the Notifier's thread: have :meth:`handle_failure` called on the driving thread soon.
    logger : object
        ``info(text)`` and ``warn(text, throttle_duration_sec=s)`` (an rclpy logger).
    counters : dict, optional
        Where the counters go (:data:`LINK_COUNTERS` are added); default a new dict.
    """

    def __init__(self, factory: Callable[..., can.BusABC], *, schedule: Callable[[float, Callable[[], None]], Any],
                 cancel: Callable[[Any], None], wake: Callable[[], None], logger: Any,
                 counters: Optional[Dict[str, int]] = None):
        self.factory = factory
        self._schedule = schedule
        self._cancel = cancel
        self._wake = wake
        self.logger = logger
        self.counters: Dict[str, int] = counters if counters is not None else {}
        for key in LINK_COUNTERS:
            self.counters.setdefault(key, 0)
        self.bus: Optional[can.BusABC] = None
        self.notifier: Optional[can.Notifier] = None
        self.generation = 0               # +1 per bus opened: failure reports of an old bus are ignored
        self.state = 'closed'             # closed | up | down
        self.last_failure = ''            # why the bus was last closed (the node adds why configure failed)
        self.last_open_error = ''         # why the bus could not be opened the last time it failed to
        self.active = False               # the Notifier should run (between activate and deactivate)
        self.bus_kwargs: Dict[str, Any] = {}
        self.sink: Optional[can.Listener] = None
        self.on_frame: Optional[Callable[[can.Message], None]] = None
        self.reconnect_min = 0.1
        self.reconnect_max = 5.0
        self._failure: Optional[tuple] = None
        self._retry_handle: Any = None
        self._attempt = 0
        self._opened_once = False

    @property
    def name(self) -> str:
        """``interface:channel`` of the bus."""
        return f'{self.bus_kwargs.get("interface")}:{self.bus_kwargs.get("channel")}'

    # ------------------------------------------------------------------ driving thread
    def configure(self, bus_kwargs: Dict[str, Any], sink: can.Listener, *, reconnect_min: float = 0.1,
                  reconnect_max: float = 5.0, on_frame: Optional[Callable[[can.Message], None]] = None) -> bool:
        """Set the bus and its listener, open it (a failure: reported, retried). True if open.

        Parameters
        ----------
        bus_kwargs : dict
            ``factory``'s keyword arguments.
        sink : can.Listener
            Receives every frame while active.
        reconnect_min, reconnect_max : float
            First and longest wait before reopening (s), ``0 < reconnect_min <= reconnect_max``.
        on_frame : callable, optional
            ``on_frame(msg)`` per received frame, after the sink (Notifier thread).
        """
        self.release()
        self.bus_kwargs = dict(bus_kwargs)
        self.sink = sink
        self.on_frame = on_frame
        self.reconnect_min, self.reconnect_max = float(reconnect_min), float(reconnect_max)
        self._attempt = 0
        self._opened_once = False
        return self.open()

    def open(self) -> bool:
        """Open the bus; on failure report it and schedule a retry. True if open."""
        try:
            bus = self.factory(**self.bus_kwargs)
        except Exception as exc:  # noqa: BLE001 - interfaces raise CanError, OSError, ImportError, their own
            self.counters['open_failures'] += 1
            self.state = 'down'
            self.last_open_error = f'open {self.name}: {type(exc).__name__}: {exc}'
            self.logger.warn(f'{self.last_open_error}; retrying', throttle_duration_sec=_THROTTLE)
            self._schedule_retry()
            return False
        self.bus = bus
        self.generation += 1
        self._failure = None
        self.state = 'up'
        if self._opened_once:
            self.counters['reconnects'] += 1
            self.logger.info(f'bus {self.name} reopened (reconnect {self.counters["reconnects"]})')
        self._opened_once = True
        self._attempt = 0
        return True

    def activate(self) -> None:
        """Drop the frames queued while inactive, start the Notifier (now or once the bus is open)."""
        self.active = True
        if self.bus is not None:
            self._flush()
            self._start_notifier()

    def deactivate(self) -> None:
        """Stop the Notifier (joined); the bus stays open."""
        self.active = False
        self._stop_notifier()

    def send(self, frame: can.Message, timeout: float) -> bool:
        """Send a frame; False if the bus is down or the send failed (then handled as a bus failure).

        Parameters
        ----------
        frame : can.Message
            The frame.
        timeout : float
            s the send may wait for room in the transmit queue.
        """
        bus = self.bus
        if bus is None:
            return False
        try:
            bus.send(frame, timeout=timeout)
        except Exception as exc:  # noqa: BLE001 - any failure of send is a failed bus (CanError, OSError, ...)
            self.counters['send_errors'] += 1
            self.fail(self.generation, f'send: {type(exc).__name__}: {exc}')
            return False
        return True

    def handle_failure(self) -> None:
        """Close and reopen a bus whose failure the Notifier reported (no-op without one)."""
        failure = self._failure
        if failure is not None:
            self.fail(*failure)

    def fail(self, generation: int, reason: str) -> None:
        """Close a failed bus and schedule its reopening."""
        if generation != self.generation or self.bus is None:
            return                      # an old bus, already replaced or closed
        self.counters['bus_failures'] += 1
        self.last_failure = reason
        self.logger.warn(f'bus {self.name} failed ({reason}): closed, reopening in {self._delay():g} s',
                         throttle_duration_sec=_THROTTLE)
        self._close_bus()
        self._failure = None
        self.state = 'down'
        self._schedule_retry()

    def release(self) -> None:
        """Stop the Notifier, close the bus, cancel a pending retry (idempotent)."""
        handle, self._retry_handle = self._retry_handle, None
        if handle is not None:
            try:
                self._cancel(handle)
            except Exception:  # noqa: BLE001 - the node may be half destroyed
                pass
        self._close_bus()
        self.state = 'closed'
        self.active = False

    # ------------------------------------------------------------------ any thread
    def report_failure(self, generation: int, reason: str) -> None:
        """The bus failed (Notifier thread): note it, have the driving thread close and reopen it."""
        if self._failure is None:
            self._failure = (generation, reason)
            self._wake()

    # ------------------------------------------------------------------ internals
    def _delay(self) -> float:
        return min(self.reconnect_max, self.reconnect_min * 2.0 ** self._attempt)

    def _schedule_retry(self) -> None:
        if self._retry_handle is not None:
            return
        delay = self._delay()
        self._attempt += 1
        self._retry_handle = self._schedule(delay, self._retry)

    def _retry(self) -> None:
        handle, self._retry_handle = self._retry_handle, None
        if handle is not None:
            self._cancel(handle)
        if self.sink is None or self.bus is not None:
            return
        if self.open() and self.active:
            self._start_notifier()

    def _start_notifier(self) -> None:
        if self.notifier is None and self.bus is not None and self.sink is not None:
            listener = BusListener(self, self.sink, self.generation, self.on_frame)
            self.notifier = can.Notifier(self.bus, [listener], timeout=_NOTIFIER_TIMEOUT)

    def _stop_notifier(self) -> None:
        notifier, self.notifier = self.notifier, None
        if notifier is not None:
            notifier.stop(timeout=2.0 + _NOTIFIER_TIMEOUT + _ERROR_PAUSE)

    def _close_bus(self) -> None:
        self._stop_notifier()
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # noqa: BLE001 - a broken bus may fail to close; it is dropped anyway
                self.logger.warn(f'closing the bus: {type(exc).__name__}: {exc}')
                # marked shut down all the same, or BusABC.__del__ retries (and fails) at garbage collection
                # (python-can-remote's shutdown raises on a connection the server dropped)
                can.BusABC.shutdown(bus)

    def _flush(self) -> None:
        """Drop the frames the bus queued while inactive (they are old)."""
        n = 0
        try:
            while n < _FLUSH_LIMIT and self.bus.recv(timeout=0) is not None:
                n += 1
        except Exception as exc:  # noqa: BLE001 - a failing bus: the failure path takes over
            self.fail(self.generation, f'receive: {type(exc).__name__}: {exc}')
        self.counters['flushed_frames'] += n
