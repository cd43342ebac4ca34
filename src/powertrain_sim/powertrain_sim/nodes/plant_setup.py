"""The ``plant`` node's simulation parameters: the vehicle, its plant, sensors, ECS and pulse streams.

:func:`declare_simulation` declares them on the node (typed defaults, descriptions, ranges: see
:func:`backlash_common.ros.declare`) and builds the ROS-free :class:`~powertrain_sim.simulate.Simulator` and the
two :class:`~powertrain_sim.streams.PulseBatcher` s from them; :mod:`.plant` keeps the node's own
parameters (mode, pacing, start and exit, diagnostics) and its messages.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

from backlash_common.cli import SEED_MAX
from backlash_common.road import RoadParams
from backlash_common.ros import NON_NEGATIVE, POSITIVE
from backlash_common.vehicle import Vehicle, load_vehicle, reference_vehicle_path

from ..plant import NS, PlantConfig
from ..sensors import EcsConfig, ToothWheelConfig
from ..simulate import Simulator
from ..streams import PulseBatcher, StreamConfig, stream_lead_ns

__all__ = ['SimSetup', 'declare_simulation']



class SimSetup(NamedTuple):
    """What the node runs: the vehicle, the simulator, the engine and wheel batchers, the periods."""

    vehicle: Vehicle
    sim: Simulator
    batchers: tuple
    #: ECS sample and control period (s)
    period: float
    #: the same in ns
    period_ns: int
    #: pulse batch period (s)
    batch: float


def declare_simulation(d: Callable) -> SimSetup:
    """Declare the simulation's parameters with ``d`` (``declare`` bound to the node) and build it.

    Raises
    ------
    ValueError
        Periods that do not divide (the control period a multiple of the batch, the batch of the step),
        or a parameter outside its range (named by ``declare``).
    """
    vehicle_file = d('vehicle_file', '', 'vehicle parameter file (SPEC section 2); empty: reference car',
                     read_only=True)
    step = d('step', 0.001, 'integration and truth sampling step (s)', *POSITIVE, lo=1e-6, hi=0.1, read_only=True)
    period = d('control_period', 0.01, 'ECS sample and control period (s), a multiple of step', *POSITIVE,
               lo=1e-4, hi=1.0, read_only=True)
    batch = d('pulse_batch_period', 0.01, 'pulse batch period (s), a multiple of step dividing control_period',
              *POSITIVE, lo=1e-4, hi=1.0, read_only=True)
    offset = d('wheel_stamp_offset', 0.0, "wheel sensor's batch stamps relative to the engine "
               "sensor's (s): two ECUs' timers", lambda v: abs(v) < batch,
               'smaller than pulse_batch_period', lo=-1.0, hi=1.0, read_only=True)
    jitter = d('pulse_stamp_jitter', 0.0, 'half-width of the uniform jitter of each pulse batch '
               'stamp (s)', lambda v: 0 <= v < 0.5 * batch, 'in [0, pulse_batch_period / 2)',
               lo=0.0, hi=0.5, read_only=True)
    drop = d('pulse_drop_rate', 0.0, 'probability that a pulse batch message is lost (-)',
             lambda v: 0 <= v < 1, 'in [0, 1)', lo=0.0, hi=1.0, read_only=True)
    model = d('backlash_model', 'physical', "'physical' (eqs. 2.3-2.4), 'deadzone' (2.1) or "
              "'deadzone_damped' (2.2)", read_only=True)
    true_alpha = d('true_alpha', -1.0, 'true half backlash gap (rad, load side); < 0: the vehicle file\'s '
                   '(a vehicle file allows [0, 0.5] rad)', lo=-1.0, hi=0.5, read_only=True)
    v0 = d('initial_speed', 5.0, 'initial vehicle speed (m/s)', lo=0.0, hi=100.0, read_only=True)
    a0 = d('initial_accel', -0.5, 'initial steady acceleration (m/s^2)', lo=-15.0, hi=15.0, read_only=True)
    e_err = d('engine_tooth_error', 0.0, 'std of the per-tooth position error, engine wheel (rad)',
              *NON_NEGATIVE, lo=0.0, hi=0.1, read_only=True)
    w_err = d('wheel_tooth_error', 0.0, 'std of the per-tooth position error, ABS wheel (rad)',
              *NON_NEGATIVE, lo=0.0, hi=0.1, read_only=True)
    jitter_e = d('edge_jitter', 0.0, 'std of the edge time jitter (s)', *NON_NEGATIVE, lo=0.0, hi=0.01,
                 read_only=True)
    seed = d('seed', 0, 'seed of the sensor errors, ECS noise, road random walk and batch stamps',
             lo=0, hi=SEED_MAX, read_only=True)
    gain = d('ecs_torque_gain', 1.0, 'gain error of the ECS calculated torque (-)', lo=0.0, hi=10.0,
             read_only=True)
    ecs_offset = d('ecs_torque_offset', 0.0, 'offset of the ECS calculated torque (Nm)', lo=-1000.0, hi=1000.0,
                   read_only=True)
    noise = d('ecs_torque_noise', 0.0, 'noise std of the ECS calculated torque (Nm)', *NON_NEGATIVE, lo=0.0,
              hi=1000.0, read_only=True)
    road = RoadParams(
        mass=d('road_mass', 0.0, 'vehicle mass for the road load (kg); 0: J_l / r_wheel^2', *NON_NEGATIVE,
               lo=0.0, hi=1e5, read_only=True),
        c_rr=d('road_c_rr', 0.010, 'rolling resistance coefficient (-)', *NON_NEGATIVE, lo=0.0, hi=1.0,
               read_only=True),
        cd_a=d('road_cd_a', 0.65, 'drag coefficient times frontal area (m^2)', *NON_NEGATIVE, lo=0.0, hi=20.0,
               read_only=True),
        grade=d('road_grade', 0.0, 'road grade (rad, uphill positive)', lo=-0.5, hi=0.5, read_only=True),
        random_walk_intensity=d('road_random_walk', 0.0,
                                'intensity of the random-walk road torque (Nm^2/s)', *NON_NEGATIVE,
                                lo=0.0, hi=1e9, read_only=True))
    vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
    if true_alpha >= 0:
        vehicle = vehicle.replace(alpha=true_alpha)
    step_ns, period_ns, batch_ns = (int(round(x * NS)) for x in (step, period, batch))
    if period_ns % step_ns or batch_ns % step_ns or period_ns % batch_ns:
        raise ValueError("parameters 'control_period', 'pulse_batch_period' and 'step': the period "
                         'must be a multiple of the batch, and the batch of the step')
    sim = Simulator(
        vehicle, PlantConfig(step=step, backlash_model=model, road=road),
        engine_sensor=ToothWheelConfig(e_err, jitter_e, seed * 7 + 1),
        wheel_sensor=ToothWheelConfig(w_err, jitter_e, seed * 7 + 2),
        ecs=EcsConfig(period=period, torque_gain=gain, torque_offset=ecs_offset,
                      torque_noise_std=noise, seed=seed * 7 + 3),
        v0=v0, a0=a0, seed=seed * 7 + 4, record=False)
    streams = (StreamConfig(batch, 0.0, jitter, drop, seed * 7 + 5),
               StreamConfig(batch, offset, jitter, drop, seed * 7 + 6))
    lead = stream_lead_ns(streams)
    batchers = (PulseBatcher(streams[0], lead), PulseBatcher(streams[1], lead))
    return SimSetup(vehicle, sim, batchers, period, period_ns, batch)
