"""The outgoing ``TORQUE_REQUEST`` frame of the CAN bridge: saturated to the vehicle's limits, counted.

:class:`RequestEncoder` is the request side of :class:`~.can_bridge_core.CanBridgeCore` (any thread may
call it: the encoder's alive counter is behind a lock). It never builds or touches a bus: it returns
the frame, the node sends it.
"""
from __future__ import annotations

import math
import threading
from typing import Dict, Optional

import can

from backlash_common.can_codec import FrameEncoder
from backlash_common.vehicle import Vehicle

__all__ = ['RequestEncoder', 'REQUEST_STEP']

#: resolution of TORQUE_REQUEST.TorqueRequest (Nm)
REQUEST_STEP = 0.1


class RequestEncoder:
    """``TORQUE_REQUEST`` frames from torque requests.

    Parameters
    ----------
    db : cantools.database.can.Database
        From :func:`~backlash_common.can_codec.load_dbc`.
    vehicle : Vehicle
        The request limits ``u_min``, ``T_m_max`` (Nm).
    counters : dict of str to int
        Where ``requests_encoded``, ``requests_saturated`` and ``requests_refused`` are counted (the
        bridge core's counters, reported on ``/diagnostics``); missing keys are added at 0.
    """

    def __init__(self, db, vehicle: Vehicle, counters: Dict[str, int]):
        self.vehicle = vehicle
        self.counters = counters
        for k in ('requests_encoded', 'requests_saturated', 'requests_refused'):
            counters.setdefault(k, 0)
        self._encoder = FrameEncoder(db)
        self._encode_lock = threading.Lock()

    def encode(self, u: float, mode: int, counter: Optional[int] = None) -> Optional[can.Message]:
        """A ``TORQUE_REQUEST`` frame for the torque request ``u``, saturated to the vehicle's limits.

        Parameters
        ----------
        u : float
            Requested engine torque (Nm). Not finite: refused. Outside ``[u_min, T_m_max]``:
            saturated (``requests_saturated``), then put on the 0.1 Nm grid inside the limits.
        mode : int
            ``ControllerMode`` (0-15).
        counter : int, optional
            AliveCounter to send (0-15) instead of the next one (fault injection).

        Returns
        -------
        can.Message or None
            The frame (``timestamp`` 0: the bus stamps it); None when refused (non-finite ``u``,
            mode or counter out of range; ``requests_refused``).
        """
        try:
            u = float(u)
        except (TypeError, ValueError):
            u = math.nan
        ok_mode = isinstance(mode, int) and not isinstance(mode, bool) and 0 <= mode <= 15
        ok_counter = counter is None or (isinstance(counter, int) and 0 <= counter <= 15)
        if not (math.isfinite(u) and ok_mode and ok_counter):
            self.counters['requests_refused'] += 1
            return None
        lo, hi = float(self.vehicle.u_min), float(self.vehicle.T_m_max)
        if not lo <= u <= hi:
            self.counters['requests_saturated'] += 1
            u = min(max(u, lo), hi)
        raw = round(u / REQUEST_STEP)              # the encoder's rounding, kept inside the limits
        raw = min(max(raw, math.ceil(lo / REQUEST_STEP - 1e-9)), math.floor(hi / REQUEST_STEP + 1e-9))
        with self._encode_lock:
            try:
                msg = self._encoder.encode('TORQUE_REQUEST', {'TorqueRequest': raw * REQUEST_STEP,
                                                              'ControllerMode': mode}, alive_counter=counter)
            except ValueError:
                self.counters['requests_refused'] += 1
                return None
            self.counters['requests_encoded'] += 1
        return msg
