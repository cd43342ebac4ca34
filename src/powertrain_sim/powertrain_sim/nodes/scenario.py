"""``scenario`` node: the driver.

Driven by the ECS ticks (``powertrain/engine/torque``): for every ECS sample
at time t_k it publishes, stamped t_k,

- ``output: pedal`` -- ``driver/pedal`` (backlash_msgs/DriverDemand): pedal
  position from the pedal map and the requested acceleration a_ref(t_k);
- ``output: torque`` (open loop) -- ``powertrain/torque_request``
  (backlash_msgs/TorqueRequest): the feed-forward torque request for
  a_ref(t_k), answering the ECS counter (so the plant's lockstep advances).

Being tick-driven it is reproducible in lockstep and follows the plant's
pace in real time. With a plant that stamps on the wall clock the profile's
time is ``counter x ecs_period`` (``time_base: counter``); the messages
carry the tick's stamp either way. ``/diagnostics`` reports ticks and the current request.

Start. A message published before its subscriber is matched is lost (DDS
discovery: on this machine the scenario's pedal reached the arbiter only
1.0-1.5 s of simulated time into a lockstep demo in 4 of 6 runs, so the tip-in at
1 s was seen at 1.2-1.5 s, and once 6 s late). Once its output publisher has a
matched subscriber (``wait_matched``; ``wait_subscribers`` of them, the writer's
own count: :class:`backlash_common.match_gate.MatchGate`, polled every 20 ms) the
node subscribes ``sim/scenario_ready`` (std_msgs/Empty, nothing is ever
published there): the plant's ``wait_topics`` lists it, so the plant starts only
when the driver's output reaches every node that needs it from the first sample
(an open-loop drive: the plant and both estimators, 3).
"""
from __future__ import annotations

import math

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import DriverDemand, EngineTorque, TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.match_gate import MatchGate  # noqa: E402
from backlash_common.pedal import PedalMap  # noqa: E402
from backlash_common.road import RoadParams  # noqa: E402
from ..scenarios import SCENARIOS, OpenLoopTorque, check_drivable, make_profile  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402
from backlash_common.cli import SEED_MAX  # noqa: E402
from backlash_common.ros import (COMMAND_QOS, DIAG_QOS, NON_NEGATIVE, POSITIVE, SENSOR_QOS, ParameterError,  # noqa: E402
                                 declare, diag_array, diag_status, run_node, time_to_ns)


class ScenarioNode(Node):
    """Driver profile node (see the module docstring)."""

    def __init__(self, **node_kwargs):
        super().__init__('scenario', **node_kwargs)
        d = lambda *a, **k: declare(self, *a, **k)  # noqa: E731
        name = d('scenario', 'tip_in', f'driving scenario, one of {", ".join(SCENARIOS)}',
                 lambda v: v in SCENARIOS, f'must be one of {SCENARIOS}', read_only=True)
        seconds = d('seconds', 0.0, 'length of the scenario (s); 0: its default', *NON_NEGATIVE,
                    lo=0.0, hi=1e6, read_only=True)
        seed = d('seed', 0, 'seed of the estimation drive', lo=0, hi=SEED_MAX, read_only=True)
        t0 = d('t0', 1.0, 'instant of the tip-in/tip-out step (s)', *POSITIVE,
               lo=0.0, hi=1e6, read_only=True)
        self.output = d('output', 'torque', "'torque' (open-loop torque requests) or 'pedal' "
                        '(driver/pedal for the arbiter)', lambda v: v in ('torque', 'pedal'),
                        "must be 'torque' or 'pedal'", read_only=True)
        vehicle_file = d('vehicle_file', '', "vehicle file of the driver's feed-forward model; "
                         'empty: reference car', read_only=True)
        self.time_base = d('time_base', 'stamp', "time of a tick for the profile: 'stamp' (its stamp is "
                           "simulated time) or 'counter' (counter x ecs_period: a plant stamping on the "
                           'wall clock)', lambda v: v in ('stamp', 'counter'), "must be 'stamp' or 'counter'",
                           read_only=True)
        self.ecs_period = d('ecs_period', 0.01, 'ECS period (s), for time_base counter', *POSITIVE,
                            lo=0.0, hi=1.0, read_only=True)
        rate = d('torque_rate_limit', 0.0, 'open loop: largest change of the request (Nm/s); '
                 '0: steps as in thesis Fig. 3.1', *NON_NEGATIVE, lo=0.0, hi=1e7,
                 read_only=True)
        a_rel = d('pedal_a_released', PedalMap().a_released,
                  'pedal map: acceleration request at released pedal (m/s^2)', lo=-10.0, hi=10.0,
                  read_only=True)
        a_full = d('pedal_a_full', PedalMap().a_full, 'pedal map: acceleration request at full pedal (m/s^2)',
                   lo=-10.0, hi=10.0, read_only=True)
        self.pedal_map = PedalMap(a_rel, a_full)
        wait_matched = d('wait_matched', True, 'subscribe sim/scenario_ready (the plant waits for it) only once '
                         'the output topic has a matched subscriber', read_only=True)
        wait_n = d('wait_subscribers', 1, 'with wait_matched: the matched subscriptions the output needs '
                   '(the writer\'s count; an open-loop drive: plant and both estimators, 3)', lo=1, hi=100,
                   read_only=True)
        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        self.profile = make_profile(name, seconds or None, seed=seed, t0=t0)
        try:
            check_drivable(self.profile, vehicle)
        except ValueError as exc:
            raise ParameterError(f'parameters scenario, seconds, t0: {exc}') from None
        self.driver = OpenLoopTorque(vehicle, RoadParams(), self.profile,
                                     rate_limit=rate if rate > 0 else math.inf)
        self.sub = self.create_subscription(EngineTorque, 'powertrain/engine/torque', self._on_tick,
                                            SENSOR_QOS)
        self.pub_u = self.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
        self.pub_pedal = self.create_publisher(DriverDemand, 'driver/pedal', COMMAND_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.ticks = 0
        self.last = (0.0, 0.0, 0.0)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.diag_timer = self.create_timer(1.0, self._publish_diag, clock=steady)
        self._out = self.pub_pedal if self.output == 'pedal' else self.pub_u
        self.gate = MatchGate(self, [(self._out, wait_n if wait_matched else 0)], 'sim/scenario_ready')
        self.get_logger().info(f'scenario {name}: {len(self.profile.manoeuvres)} manoeuvres in '
                               f'{self.profile.duration:.1f} s, output={self.output}')

    def _on_tick(self, msg: EngineTorque) -> None:
        t = (msg.counter * self.ecs_period if self.time_base == 'counter'
             else time_to_ns(msg.header.stamp) * 1e-9)
        a_ref = self.profile.a_ref(t)
        self.ticks += 1
        if self.output == 'pedal':
            out = DriverDemand(pedal=self.pedal_map.pedal(a_ref), acceleration_request=a_ref,
                               seq=self.ticks & 0xFFFFFFFF)
            out.header.stamp = msg.header.stamp
            self.pub_pedal.publish(out)
            self.last = (t, a_ref, out.pedal)
        else:
            u = self.driver(t)
            out = TorqueRequest(torque=float(u), counter=msg.counter)
            out.header.stamp = msg.header.stamp
            self.pub_u.publish(out)
            self.last = (t, a_ref, u)

    def _publish_diag(self) -> None:
        t, a_ref, value = self.last
        values = {'ticks': self.ticks, 'sim_time': t, 'a_ref': a_ref,
                  ('pedal' if self.output == 'pedal' else 'torque_request'): value}
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values)]))


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = ScenarioNode


def main(args=None):
    """Console script ``scenario``."""
    raise SystemExit(run_node(ScenarioNode, args))


if __name__ == '__main__':
    main()
