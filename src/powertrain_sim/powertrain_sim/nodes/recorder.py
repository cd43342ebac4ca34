"""``recorder`` node: collect the plant truth and the torque signals.

Subscribes ``sim/truth``, ``powertrain/torque_request`` and
``powertrain/engine/torque`` and keeps them in memory, on simulated time
(after :meth:`Recorder.finish`: the stamps minus the plant's stamping
epoch, see backlash_msgs/PlantTruth.epoch_ns); on shutdown (or ``save()``) writes
``truth.csv`` (SPEC section 3 columns plus shaft torque,
road torque and acceleration) and ``torque.csv`` to ``out_dir``. The demo
and the integration tests embed the same class in their own process.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from backlash_msgs.msg import EngineTorque, PlantTruth, TorqueRequest
from rclpy.node import Node

from backlash_common.ros import COMMAND_QOS, SENSOR_QOS, declare, run_node, time_to_ns

TRUTH_KEYS = ('t', 'theta_m', 'omega_m', 'theta_l', 'omega_l', 't_m', 't_l', 't_s', 'theta_b',
              'theta_d', 'accel', 'u_delayed')


class Recorder(Node):
    """Keeps the truth, torque requests and ECS samples of a run."""

    def __init__(self, name: str = 'recorder', out_dir: str = '', **node_kwargs):
        super().__init__(name, **node_kwargs)
        self.out_dir = declare(self, 'out_dir', out_dir, 'folder for truth.csv and torque.csv; '
                               'empty: keep in memory only')
        self.truth = {k: [] for k in TRUTH_KEYS}
        self.alpha = None
        self.epoch_ns = None  # the plant's stamping epoch (from sim/truth)
        self.requests = []  # (t, counter, torque)
        self.ecs = []       # (t, counter, torque_request, engine_torque, engine_speed)
        self.truth_msgs = 0
        self.create_subscription(PlantTruth, 'sim/truth', self._on_truth, SENSOR_QOS)
        self.create_subscription(TorqueRequest, 'powertrain/torque_request', self._on_request, COMMAND_QOS)
        self.create_subscription(EngineTorque, 'powertrain/engine/torque', self._on_ecs, SENSOR_QOS)

    #: lists whose rows start with a stamp (ns) that :meth:`finish` turns into simulated time (s)
    TIMED = ('requests', 'ecs')

    def finish(self) -> None:
        """After the run: the rows' stamps (ns) become simulated time (s), the epoch subtracted.

        (Rows keep the raw stamp until then: in real time a request can arrive
        before the first truth message that tells the epoch.)
        """
        epoch = self.epoch_ns or 0
        for name in self.TIMED:
            rows = getattr(self, name)
            for k, row in enumerate(rows):
                if isinstance(row[0], int):
                    rows[k] = ((row[0] - epoch) * 1e-9,) + tuple(row[1:])

    def _on_truth(self, msg: PlantTruth) -> None:
        self.truth_msgs += 1
        self.epoch_ns = int(msg.epoch_ns)
        for k in TRUTH_KEYS:
            self.truth[k].extend(getattr(msg, k))
        self.alpha = msg.alpha

    def _on_request(self, msg: TorqueRequest) -> None:
        self.requests.append((time_to_ns(msg.header.stamp), msg.counter, msg.torque))

    def _on_ecs(self, msg: EngineTorque) -> None:
        self.ecs.append((time_to_ns(msg.header.stamp), msg.counter, msg.torque_request,
                         msg.engine_torque, msg.engine_speed))

    def truth_arrays(self) -> dict:
        """Truth as arrays (plus 'alpha')."""
        out = {k: np.asarray(v, dtype=float) for k, v in self.truth.items()}
        out['alpha'] = np.full(len(out['t']), np.nan if self.alpha is None else self.alpha)
        return out

    def save(self) -> None:
        """Write the CSV files to out_dir (if set)."""
        self.finish()
        if not self.out_dir:
            return
        out = Path(self.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        tr = self.truth_arrays()
        keys = list(TRUTH_KEYS) + ['alpha']
        np.savetxt(out / 'truth.csv', np.column_stack([tr[k] for k in keys]), delimiter=',',
                   header=','.join(keys), comments='', fmt='%.9g')
        ecs = np.array(self.ecs, dtype=float).reshape(-1, 5)
        np.savetxt(out / 'ecs.csv', ecs, delimiter=',', comments='', fmt='%.9g',
                   header='t,counter,torque_request,engine_torque,engine_speed')

    def close(self) -> None:
        """Called by run_node on shutdown."""
        self.save()


def main(args=None):
    """Console script ``recorder``."""
    raise SystemExit(run_node(Recorder, args))


if __name__ == '__main__':
    main()
