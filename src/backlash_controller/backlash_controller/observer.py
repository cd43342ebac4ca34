"""An external observer of a running closed loop (the benchmarks, ``demo --realtime``).

:class:`Observer` is one light node: it subscribes
``powertrain/engine/torque``, ``powertrain/torque_request``,
``control/status`` and ``/diagnostics``, keeps the control status rows,
counts messages lost on the three topics (the ECS counter, the request
counter, the status stamps on the 10 ms grid) and keeps the last
``/diagnostics`` values of every node, whose loss counters (``*_lost``)
tell what each node lost on its own inputs.
"""
from __future__ import annotations

from typing import Optional

from backlash_msgs.msg import ControllerStatus, EngineTorque, TorqueRequest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from backlash_common.inputs import SeqCounter
from backlash_common.ros import DIAG_QOS, SENSOR_QOS, time_to_ns

__all__ = ['Observer', 'TOPICS', 'node_losses']

#: what the observer subscribes (the plant's start waits for them: ``wait_topics``)
TOPICS = ('powertrain/engine/torque', 'powertrain/torque_request', 'control/status')


class Observer(Node):
    """See the module docstring. ``period``: the ECS period (s)."""

    def __init__(self, name: str = 'graph_observer', period: float = 0.01):
        super().__init__(name)
        self.period_ns = int(round(period * 1e9))
        self.ecs_seq = SeqCounter('ecs')
        self.req_seq = SeqCounter('requests')
        self.status_lost = 0
        self.status = []           # (stamp ns, controller, mode, a_ref, u, fallback, decision)
        self.diag: dict = {}       # node name -> {key: value} of its last /diagnostics
        self.diag_level: dict = {}
        self.diag_message: dict = {}
        self.ecs_msgs = 0
        self.sim_t = 0.0
        self.epoch_ns: Optional[int] = None
        self.create_subscription(EngineTorque, 'powertrain/engine/torque', self._on_ecs, SENSOR_QOS)
        self.create_subscription(TorqueRequest, 'powertrain/torque_request', self._on_request, SENSOR_QOS)
        self.create_subscription(ControllerStatus, 'control/status', self._on_status, SENSOR_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DIAG_QOS)

    def _on_ecs(self, msg: EngineTorque) -> None:
        self.ecs_msgs += 1
        self.ecs_seq.push(msg.counter)
        stamp = time_to_ns(msg.header.stamp)
        if self.epoch_ns is None:
            self.epoch_ns = stamp - msg.counter * self.period_ns   # sample k is stamped epoch + k T
        self.sim_t = (stamp - self.epoch_ns) * 1e-9

    def _on_request(self, msg: TorqueRequest) -> None:
        self.req_seq.push(msg.counter)

    def _on_status(self, m: ControllerStatus) -> None:
        stamp = time_to_ns(m.header.stamp)
        if self.status:
            gap = stamp - self.status[-1][0]
            if gap > 1.5 * self.period_ns:
                self.status_lost += int(round(gap / self.period_ns)) - 1
        self.status.append((stamp, m.controller, m.mode, m.a_ref, m.torque_request, m.fallback, m.decision))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            name = st.name.split('/')[-1]
            self.diag[name] = {kv.key: kv.value for kv in st.values}
            self.diag_level[name] = int.from_bytes(st.level, 'little') if isinstance(st.level, bytes) \
                else int(st.level)
            self.diag_message[name] = st.message

    def count(self) -> int:
        """Messages held (for the final drain)."""
        return len(self.status) + self.ecs_msgs

    def status_rows(self) -> list:
        """The status rows on simulated time (s), the plant's epoch subtracted."""
        epoch = self.epoch_ns or 0
        return [((s[0] - epoch) * 1e-9,) + s[1:] for s in self.status]

    def losses(self) -> dict:
        """Messages lost on the observed topics and, per node, on its own inputs."""
        out = {'powertrain/engine/torque': self.ecs_seq.lost, 'powertrain/torque_request': self.req_seq.lost,
               'control/status': self.status_lost}
        out.update(node_losses(self.diag))
        return out


def node_losses(diag: dict) -> dict:
    """``{"node: counter": n}`` for every message-loss counter (``*_msgs_lost``, ``batches_lost``)."""
    out = {}
    for node, values in sorted(diag.items()):
        for key, value in values.items():
            if key.endswith(('_msgs_lost', 'batches_lost')):   # messages, not tooth edges
                try:
                    out[f'{node}: {key}'] = int(float(value))
                except ValueError:
                    pass
    return out
