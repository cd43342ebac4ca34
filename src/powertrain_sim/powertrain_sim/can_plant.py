"""``can_plant``: the simulated vehicle side on a CAN bus (issue 11, section 3), ROS-free.

The plant core (:class:`~powertrain_sim.simulate.Simulator`: plant, tooth
wheels, ECS) talks the frames of ``config/can/backlash.dbc``:

- every plant step (1 ms): ``ENGINE_PULSES`` and ``WHEEL_PULSES`` --
  the cumulative edge count (mod 65536, from ``count_offset``) and the
  time of the latest edge on the sensor ECU's free-running 32-bit
  microsecond timer (:class:`EcuTimer`: an offset and a drift in ppm
  against the plant's time, wrapping at 2^32 us). Before a sensor's first
  edge the frame carries the timer value at t = 0;
- every ECS period (10 ms): ``ECS_TORQUE`` (the request in force from that
  instant and the ECS's delivered engine torque) and, with a driver
  profile, ``DRIVER_PEDAL`` (the profile's acceleration request through
  the pedal map);
- ``TORQUE_REQUEST`` frames are checked by
  :class:`~backlash_common.can_codec.FrameDecoder` (a bad CRC or counter
  is counted and ignored), saturated to ``[u_min, T_m_max]`` and the latest
  valid one is applied at the next ECS period, as the ECS would: a request
  answering ECS sample k is in force from sample k+1 on (its
  ``TorqueRequest`` echoes it). No valid request for ``request_timeout``
  (50 ms, five ECS periods): the ECS falls back to the driver's own demand
  (the feed-forward torque of the profile's acceleration request, as an ECS
  without an external controller gives), every period until a request comes
  (``fallback_periods``); without a profile, or with ``request_timeout`` 0, it
  holds the last request. Before: a controller that stalled for seconds
  (a machine too slow for the HIL loop) froze the car on one torque, and
  the drive had no tip-in left to estimate from.

Request reception: the plant is a simulator that owns its loop, so it
drains the bus with ``bus.recv(timeout=0)`` once per plant step (at most
:data:`MAX_DRAIN` frames), right before the step's frames go out: no
receive thread, and in fast mode the run is deterministic (a caller that
steps the plant and answers in between gets every reply applied at the
next period). The bridge side must not poll; this is the vehicle side.

Pacing (``realtime=True``): the frames of the step ending at simulated
time t go out at wall time ``start + t / factor`` (an absolute deadline
on the monotonic clock, so sleep overshoots do not accumulate); the step
is simulated before its deadline, and a late step is sent at once
(catching up). The lag -- how far simulated time is behind the wall
clock when a step's frames are sent (ms of simulated time) -- is kept
(:attr:`CanPlant.lag`). ``realtime=False`` runs as fast as possible.

The pulse frames' send tick follows the plant step (simulated time), not
the ECU timer: only the stamps carry the ECU's offset and drift.

Command line::

    python -m powertrain_sim.can_plant --interface virtual --channel hil --seconds 30 --out results/can_plant

builds the bus with ``can.Bus(interface=..., channel=...)`` (python-can
4.x), runs the core in real time and writes ``truth.csv``, ``ecs.csv`` and
``can_plant.json`` (counters, lag, CPU) into ``--out``, whole or not at
all (Ctrl-C / SIGTERM: the bus is shut down, nothing is written).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from array import array
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

import can  # noqa: E402

from backlash_common.can_codec import FrameDecoder, FrameEncoder, load_dbc  # noqa: E402
from backlash_common.can_frames import TIMER_MODULUS, EcuTimer, PulseFrames, clamp_torque  # noqa: E402
from backlash_common.dataset_format import ECS_COLUMNS, TRUTH_COLUMNS  # noqa: E402
from backlash_common.pedal import PedalMap  # noqa: E402
from backlash_common.timing import Stats  # noqa: E402
from backlash_common.vehicle import Vehicle  # noqa: E402

from .plant import NS, PlantConfig  # noqa: E402
from .scenarios import DriverProfile, check_drivable  # noqa: E402
from .sensors import EcsConfig, ToothWheelConfig  # noqa: E402
from .scenarios import OpenLoopTorque  # noqa: E402
from .simulate import Simulator  # noqa: E402

__all__ = ['CanPlant', 'drive_plant', 'EcuTimer', 'MAX_DRAIN', 'TIMER_MODULUS', 'TRUTH_CSV_COLUMNS', 'main', 'cli']

#: truth.csv: the data-set truth columns (SPEC section 3) and the vehicle's acceleration (m/s^2, for the
#: control metrics of SPEC section 5)
TRUTH_CSV_COLUMNS = TRUTH_COLUMNS + ('accel',)
#: most received frames handled per plant step (a flooded bus cannot stall the simulation)
MAX_DRAIN = 1000


class CanPlant:
    """The plant core as the vehicle side on a CAN bus (see the module docstring).

    Parameters
    ----------
    bus : can.BusABC
        The bus (owned by the caller: never built nor shut down here).
    vehicle : Vehicle
        The true vehicle.
    plant_config : PlantConfig, optional
        Plant settings; its step (1 ms) is the pulse frame period.
    engine_timer, wheel_timer : EcuTimer, optional
        The sensor ECU timers; ``wheel_timer`` None: the wheel sensor shares the engine's ECU.
    count_offset : int or (int, int), optional
        Initial EdgeCount of (engine, wheel) (edges), e.g. near 65535 to test the wrap.
    profile : DriverProfile, optional
        Driver profile: DRIVER_PEDAL frames every ECS period; None: none sent.
    pedal_map : PedalMap, optional
        Acceleration request -> pedal position.
    ecs : EcsConfig, optional
        ECS settings; its period (10 ms) is the ECS_TORQUE period.
    engine_sensor, wheel_sensor : ToothWheelConfig, optional
        Tooth-wheel imperfections.
    v0, a0 : float, optional
        Initial steady state: speed (m/s), acceleration (m/s^2).
    seed : int, optional
        Seed of the road-load random walk.
    dbc : cantools database, optional
        From :func:`~backlash_common.can_codec.load_dbc`; default the project's DBC.
    record_truth : bool, optional
        Keep the truth at every step (72 kB per simulated second) for :meth:`save`.
    keep_edges : bool, optional
        Keep every edge stamp (ns) in ``edges`` (tests).
    request_timeout : float, optional
        Simulated seconds without a valid request after which the ECS applies the driver's demand
        (module docstring); 0: hold the last request.

    Attributes
    ----------
    counters : dict of str to int
        ``sent_<FRAME>``, ``send_errors``, ``frames_received``, ``frames_rejected``
        (failed a decoder check; by reason in ``decoder.counters``), ``frames_ignored``
        (valid, not TORQUE_REQUEST), ``requests_received``, ``requests_saturated``,
        ``requests_applied``, ``fallback_periods`` (the driver's demand applied), ``steps``,
        ``ecs_periods``.
    lag : Stats
        Real-time lag per step (ms of simulated time), :meth:`run` with ``realtime``.
    ecs_log : list of tuple
        (t s, counter, torque_request Nm, engine_torque Nm, engine_speed rad/s) per ECS sample.
    """

    def __init__(self, bus: can.BusABC, vehicle: Vehicle, plant_config: PlantConfig = PlantConfig(), *,
                 engine_timer: EcuTimer = EcuTimer(), wheel_timer: Optional[EcuTimer] = None,
                 count_offset=0, profile: Optional[DriverProfile] = None, pedal_map: PedalMap = PedalMap(),
                 ecs: EcsConfig = EcsConfig(), engine_sensor: ToothWheelConfig = ToothWheelConfig(),
                 wheel_sensor: ToothWheelConfig = ToothWheelConfig(), v0: float = 5.0, a0: float = -0.5,
                 seed: int = 0, dbc=None, record_truth: bool = True, keep_edges: bool = False,
                 request_timeout: float = 0.05):
        if not isinstance(bus, can.BusABC):
            raise TypeError(f'bus must be a can.BusABC, got {type(bus).__name__}')
        if not (math.isfinite(request_timeout) and request_timeout >= 0):
            raise ValueError(f'request_timeout must be a number >= 0 s, got {request_timeout!r}')
        self.bus = bus
        self.vehicle = vehicle
        self.v0, self.a0 = v0, a0           # the initial steady state (m/s, m/s^2)
        self.sim = Simulator(vehicle, plant_config, engine_sensor, wheel_sensor, ecs, v0=v0, a0=a0, seed=seed,
                             record=False)
        self.step_ns = self.sim.plant.step_ns
        self.period_ns = self.sim.steps_per_period * self.step_ns
        db = load_dbc() if dbc is None else dbc
        self.encoder = FrameEncoder(db)
        self.decoder = FrameDecoder(db)
        c_engine, c_wheel = (count_offset, count_offset) if isinstance(count_offset, int) else count_offset
        self.pulses = (PulseFrames('ENGINE_PULSES', engine_timer, c_engine, keep_edges),
                       PulseFrames('WHEEL_PULSES', wheel_timer or engine_timer, c_wheel, keep_edges))
        self.profile = profile
        self.pedal_map = pedal_map
        self.record_truth = record_truth
        self._truth = array('d')
        self.ecs_log: list = []
        self.counters: Dict[str, int] = {f'sent_{n}': 0 for n in ('ENGINE_PULSES', 'WHEEL_PULSES', 'ECS_TORQUE',
                                                                   'DRIVER_PEDAL')}
        self.counters.update({k: 0 for k in ('send_errors', 'frames_received', 'frames_rejected', 'frames_ignored',
                                             'requests_received', 'requests_saturated', 'requests_applied',
                                             'fallback_periods', 'steps', 'ecs_periods')})
        self.lag = Stats()
        self.pending: Optional[float] = None   # latest valid request (Nm), applied at the next ECS period
        #: the driver's own demand (Nm) when the requests time out; None: hold the last request
        self.driver = OpenLoopTorque(vehicle, plant_config.road, profile) \
            if profile is not None and request_timeout > 0 else None
        self.request_timeout_ns = round(request_timeout * NS)
        self._last_request_ns = 0              # simulated time of the last applied request (ns)
        self.started = False
        self.cpu_s = 0.0
        self.wall_s = 0.0
        #: system time (ns) at simulated time 0 in real time (the bridge's clock: truth vs topics)
        self.epoch_ns: Optional[int] = None

    # ------------------------------------------------------------------ state
    @property
    def t_ns(self) -> int:
        """Simulated time (ns)."""
        return self.sim.plant.t_ns

    @property
    def edges(self) -> Dict[str, Optional[list]]:
        """Edge stamps (ns of plant time) per pulse frame name (``keep_edges``), else None values."""
        return {p.name: p.edges for p in self.pulses}

    # ------------------------------------------------------------------ bus
    def _send(self, name: str, signals: dict) -> None:
        msg = self.encoder.encode(name, signals, timestamp=self.t_ns / NS)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.counters['send_errors'] += 1
            return
        self.counters[f'sent_{name}'] += 1

    def drain(self) -> int:
        """Handle the frames received so far (at most :data:`MAX_DRAIN`); returns how many."""
        c = self.counters
        n = 0
        while n < MAX_DRAIN:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            n += 1
            c['frames_received'] += 1
            frame = self.decoder.decode(msg)
            if frame is None:
                c['frames_rejected'] += 1
            elif frame.name != 'TORQUE_REQUEST':
                c['frames_ignored'] += 1
            else:
                u = float(frame.signals['TorqueRequest'])
                lo, hi = self.vehicle.u_min, self.vehicle.T_m_max
                if not lo <= u <= hi:
                    c['requests_saturated'] += 1
                    u = min(max(u, lo), hi)
                c['requests_received'] += 1
                self.pending = u
        return n

    def _ecs_period(self) -> None:
        """At an ECS period boundary: apply the latest valid request, send ECS_TORQUE (and DRIVER_PEDAL)."""
        if self.pending is not None:
            self.sim.plant.request_torque(self.pending)
            self.pending = None
            self.counters['requests_applied'] += 1
            self._last_request_ns = self.t_ns
        elif self.driver is not None and self.t_ns - self._last_request_ns >= self.request_timeout_ns:
            v = self.vehicle
            self.sim.plant.request_torque(min(max(self.driver.target(self.t_ns / NS), v.u_min), v.T_m_max))
            self.counters['fallback_periods'] += 1
        s = self.sim.sample_ecs()
        self.ecs_log.append((s.t, s.counter, s.torque_request, s.engine_torque, s.engine_speed))
        self._send('ECS_TORQUE', {'TorqueRequest': clamp_torque(s.torque_request),
                                  'EngineTorque': clamp_torque(s.engine_torque)})
        if self.profile is not None:
            pedal = 100.0 * self.pedal_map.pedal(self.profile.a_ref(s.t))
            self._send('DRIVER_PEDAL', {'PedalPosition': round(pedal, 1)})
        self.counters['ecs_periods'] += 1

    # ------------------------------------------------------------------ loop
    def start(self) -> None:
        """Send the ECS sample at t = 0 (once; :meth:`step` and :meth:`run` call it)."""
        if not self.started:
            self.started = True
            self.drain()
            self._ecs_period()

    def simulate_step(self) -> None:
        """Advance the plant one step (no frame sent): the first half of :meth:`step`."""
        self.start()
        truth, e_stamps, w_stamps = self.sim.step()
        self.pulses[0].add(e_stamps)
        self.pulses[1].add(w_stamps)
        if self.record_truth:
            self._truth.extend((truth.t, truth.theta_m, truth.omega_m, truth.theta_l, truth.omega_l, truth.t_m,
                                truth.theta_b, truth.theta_d, self.vehicle.alpha, truth.accel))
        self.counters['steps'] += 1

    def send_step(self) -> None:
        """Drain the bus, send the pulse frames of the step just simulated and, on an ECS boundary, the ECS frames."""
        self.drain()
        for p in self.pulses:
            self._send(p.name, p.signals())
        if self.t_ns % self.period_ns == 0:
            self._ecs_period()

    def step(self) -> None:
        """One plant step as fast as possible: :meth:`simulate_step` then :meth:`send_step`."""
        self.simulate_step()
        self.send_step()

    def run(self, seconds: float, realtime: bool = True, factor: float = 1.0,
            stop: Optional[threading.Event] = None) -> dict:
        """Run for ``seconds`` of simulated time (or until ``stop`` is set).

        Parameters
        ----------
        seconds : float
            Simulated time to add (s), > 0.
        realtime : bool
            Pace against the wall clock (see the module docstring); False: as fast as possible.
        factor : float
            Simulated seconds per wall second in real time, within (0, 1000].
        stop : threading.Event, optional
            Checked every step; set: return at the end of the current step.

        Returns
        -------
        dict
            :meth:`stats`.
        """
        if not (math.isfinite(seconds) and seconds > 0):
            raise ValueError(f'seconds must be > 0, got {seconds!r}')
        if not (math.isfinite(factor) and 0 < factor <= 1000):
            raise ValueError(f'factor must be within (0, 1000], got {factor!r}')
        n = int(math.ceil(seconds * NS / self.step_ns - 1e-9))
        cpu0, wall0 = time.process_time(), time.monotonic()
        self.start()
        mono0, t0 = time.monotonic_ns(), self.t_ns
        if self.epoch_ns is None and realtime:
            # the system time (ns) at simulated time 0: the frames of t go out at epoch + t / factor
            self.epoch_ns = time.time_ns() - int(t0 / factor)
        try:
            for _ in range(n):
                if stop is not None and stop.is_set():
                    break
                self.simulate_step()
                if realtime:
                    deadline = mono0 + (self.t_ns - t0) / factor
                    now = time.monotonic_ns()
                    if now < deadline:
                        time.sleep((deadline - now) * 1e-9)
                        now = time.monotonic_ns()
                    self.lag.add(((now - mono0) * factor - (self.t_ns - t0)) * 1e-6)
                self.send_step()
        finally:
            self.cpu_s += time.process_time() - cpu0
            self.wall_s += time.monotonic() - wall0
        return self.stats()

    def stats(self) -> dict:
        """Counters, decoder rejects by reason, simulated time, CPU and wall time, lag (ms) of the runs so far."""
        sim_s = self.t_ns / NS
        out = dict(self.counters)
        out.update({f'rejected_{k}': v for k, v in self.decoder.counters.items() if v})
        out.update({'sim_time_s': sim_s, 'cpu_s': self.cpu_s, 'wall_s': self.wall_s,
                    'cpu_s_per_sim_s': self.cpu_s / sim_s if sim_s > 0 else math.nan,
                    'cpu_cores': self.cpu_s / self.wall_s if self.wall_s > 0 else math.nan})
        if self.lag.count:
            out.update(self.lag.summary('lag_ms'))
        if self.epoch_ns is not None:
            out['epoch_ns'] = self.epoch_ns
        return out

    # ------------------------------------------------------------------ output
    def truth(self) -> Tuple[Tuple[str, ...], list]:
        """(:data:`TRUTH_CSV_COLUMNS`, rows): the truth recorded at every step (SI units)."""
        k = len(TRUTH_CSV_COLUMNS)
        data = self._truth
        return TRUTH_CSV_COLUMNS, [data[i:i + k] for i in range(0, len(data), k)]

    def save(self, folder) -> Path:
        """Write ``truth.csv`` (data-set columns, ``accel``) and ``ecs.csv`` into ``folder``, each whole or not at all.

        Parameters
        ----------
        folder : path-like
            The folder (created). For a whole result folder use
            :class:`backlash_common.outdir.ResultDir` around it, as :func:`main` does.

        Returns
        -------
        Path
            The folder.
        """
        from backlash_common.outdir import atomic_write
        folder = Path(folder)
        header, rows = self.truth()
        fmt = ','.join(['%.6f'] + ['%.9g'] * (len(header) - 1))
        atomic_write(folder / 'truth.csv', '\n'.join([','.join(header)] + [fmt % tuple(r) for r in rows]) + '\n')
        efmt = '%.9f,%.6f,%.6f,%.6f'
        atomic_write(folder / 'ecs.csv', '\n'.join([','.join(ECS_COLUMNS)] + [
            efmt % (t, u, tq, sp) for t, _, u, tq, sp in self.ecs_log]) + '\n')
        return folder


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from backlash_common.cli import bounded_float, bounded_int, seed_int
    from .scenarios import SCENARIOS
    p = argparse.ArgumentParser(prog='python -m powertrain_sim.can_plant',
                                description='The simulated vehicle on a CAN bus (sensor ECU, ECS, pedal frames of '
                                            'config/can/backlash.dbc), in real time.')
    p.add_argument('--interface', required=True, choices=('virtual', 'socketcan', 'remote'),
                   help='python-can interface')
    p.add_argument('--channel', required=True, help="bus channel ('vcan0', a virtual channel name, "
                   "'ws://127.0.0.1:54701/' for remote)")
    p.add_argument('--bitrate', type=bounded_int('--bitrate', 10_000, 1_000_000, 'bit/s'), default=None,
                   help='bit rate (bit/s); default: the interface\'s')
    p.add_argument('--seconds', type=bounded_float('--seconds', 0, 86400, 's', lo_open=True), default=30.0,
                   help='simulated seconds to run (default 30)')
    p.add_argument('--factor', type=bounded_float('--factor', 0, 1000, lo_open=True), default=1.0,
                   help='simulated seconds per wall second (default 1: real time)')
    p.add_argument('--fast', action='store_true', help='as fast as possible instead of real time')
    p.add_argument('--scenario', choices=SCENARIOS, default=None, help='send DRIVER_PEDAL frames of this profile')
    p.add_argument('--seed', type=seed_int(), default=0, help='seed of the road load and the random ECU offset')
    p.add_argument('--ecu-offset-us', type=bounded_int('--ecu-offset-us', 0, TIMER_MODULUS - 1, 'us'), default=None,
                   help='sensor ECU timer at t = 0 (us); default random from --seed')
    p.add_argument('--ecu-drift-ppm', type=bounded_float('--ecu-drift-ppm', -1000, 1000, 'ppm'), default=0.0,
                   help='sensor ECU timer rate error (ppm)')
    p.add_argument('--vehicle', default=None, help='vehicle file (default: the reference car)')
    p.add_argument('--alpha', type=bounded_float('--alpha', 0, 0.5, 'rad'), default=None,
                   help="true half backlash gap (rad, load side); default the vehicle file's")
    p.add_argument('--engine-tooth-error', type=bounded_float('--engine-tooth-error', 0, 0.1, 'rad'), default=0.0,
                   help='std of the per-tooth flank error of the engine wheel (rad), as the plant node\'s '
                   'engine_tooth_error')
    p.add_argument('--wheel-tooth-error', type=bounded_float('--wheel-tooth-error', 0, 0.1, 'rad'), default=0.0,
                   help='the same for the ABS wheel (rad)')
    p.add_argument('--request-timeout', type=bounded_float('--request-timeout', 0, 10, 's'), default=0.05,
                   help="no valid TORQUE_REQUEST for this long (simulated s): the ECS applies the driver's own "
                   'demand of --scenario until one comes (default 0.05; 0: hold the last request)')
    p.add_argument('--out', default=None, help='result folder for truth.csv, ecs.csv and can_plant.json')
    p.add_argument('--force', action='store_true', help='replace a non-empty --out that no backlash command wrote')
    return p


def drive_plant(bus: can.BusABC, seconds: float, *, scenario: Optional[str] = None, seed: int = 0,
                vehicle: Optional[Vehicle] = None, alpha: Optional[float] = None, engine_tooth_error: float = 0.0,
                wheel_tooth_error: float = 0.0, ecu_offset_us: Optional[int] = None, ecu_drift_ppm: float = 0.0,
                record_truth: bool = True, request_timeout: float = 0.05) -> Tuple['CanPlant', int]:
    """The CAN plant of a drive as the topic plant node would simulate it: (plant, ECU timer offset us).

    Parameters
    ----------
    bus : can.BusABC
        The bus (the caller's).
    seconds : float
        Length of the drive profile (s).
    scenario : str, optional
        Driver profile (DRIVER_PEDAL frames); None: no pedal frames.
    seed : int
        Seed of the drive; the sensor and road seeds are those of ``nodes/plant.py``
        (``7 seed + 1``, ``+ 2``, ``+ 4``): the same drive as the topic graph's.
    vehicle : Vehicle, optional
        Default the reference car; ``alpha`` (rad) replaces its half gap.
    engine_tooth_error, wheel_tooth_error : float
        Std of the per-tooth flank errors (rad).
    ecu_offset_us, ecu_drift_ppm : optional
        The sensor ECU timer (us at t = 0, default random from ``seed``; ppm).
    record_truth : bool
        Keep the truth for :meth:`CanPlant.save`.
    request_timeout : float
        :class:`CanPlant`'s (s).
    """
    import random
    from backlash_common.vehicle import load_vehicle, reference_vehicle_path
    from .scenarios import make_profile
    vehicle = vehicle if vehicle is not None else load_vehicle(reference_vehicle_path())
    if alpha is not None:
        vehicle = vehicle.replace(alpha=alpha)
    offset = ecu_offset_us if ecu_offset_us is not None else random.Random(seed).randrange(TIMER_MODULUS)
    profile = make_profile(scenario, seconds, seed=seed) if scenario else None
    if profile is not None:
        check_drivable(profile, vehicle)
    plant = CanPlant(bus, vehicle, engine_timer=EcuTimer(offset, ecu_drift_ppm), profile=profile,
                     engine_sensor=ToothWheelConfig(engine_tooth_error, 0.0, seed * 7 + 1),
                     wheel_sensor=ToothWheelConfig(wheel_tooth_error, 0.0, seed * 7 + 2),
                     seed=seed * 7 + 4, record_truth=record_truth, request_timeout=request_timeout)
    return plant, offset


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m powertrain_sim.can_plant`` (see the module docstring); exit code 0, 2 on bad input."""
    from backlash_common.outdir import ResultDir, check_target
    from backlash_common.vehicle import load_vehicle, reference_vehicle_path
    args = _parser().parse_args(argv)
    if args.out is not None:
        check_target(args.out, force=args.force)
    vehicle = load_vehicle(args.vehicle or reference_vehicle_path())
    kwargs = {'bitrate': args.bitrate} if args.bitrate is not None else {}
    if args.interface == 'virtual':
        kwargs['receive_own_messages'] = False
    try:
        bus = can.Bus(interface=args.interface, channel=args.channel, **kwargs)
    except (can.CanError, OSError, ImportError) as exc:
        raise ValueError(f'--interface {args.interface} --channel {args.channel}: cannot open the bus: {exc}') \
            from None
    try:
        plant, offset = drive_plant(bus, args.seconds, scenario=args.scenario, seed=args.seed, vehicle=vehicle,
                                    alpha=args.alpha, engine_tooth_error=args.engine_tooth_error,
                                    wheel_tooth_error=args.wheel_tooth_error, ecu_offset_us=args.ecu_offset_us,
                                    ecu_drift_ppm=args.ecu_drift_ppm, record_truth=args.out is not None,
                                    request_timeout=args.request_timeout)
        if args.scenario is None:
            # no driver: nothing but a controller's TORQUE_REQUEST changes the torque, so the drive is the
            # initial steady state's acceleration held (engine braking: the car stops, then rolls backwards)
            held = DriverProfile('without a driver (the initial request held)', (0.0,), (plant.a0,), plant.v0,
                                 args.seconds)
            try:
                check_drivable(held, vehicle)
            except ValueError as exc:
                print(f'can_plant: warning: no --scenario, so no driver and no DRIVER_PEDAL frames: until a '
                      f'TORQUE_REQUEST comes the ECS holds the initial request, {plant.sim.plant.u_request:.1f} Nm '
                      f'of engine braking: {exc}; give --scenario estimation_drive for a drive',
                      file=sys.stderr, flush=True)
        print(f'can_plant: running {args.seconds:g} s on {args.interface}:{args.channel} '
              f'({"as fast as possible" if args.fast else f"real time x{args.factor:g}"}), ECU timer offset '
              f'{offset} us, drift {args.ecu_drift_ppm:g} ppm', file=sys.stderr, flush=True)
        stats = plant.run(args.seconds, realtime=not args.fast, factor=args.factor)
    finally:
        bus.shutdown()
    stats.update({'interface': args.interface, 'channel': args.channel, 'ecu_offset_us': offset,
                  'ecu_drift_ppm': args.ecu_drift_ppm, 'realtime': not args.fast, 'factor': args.factor})
    summary = ', '.join(f'{k} {stats[k]:.3g}' if isinstance(stats[k], float) else f'{k} {stats[k]}'
                        for k in ('sim_time_s', 'sent_ENGINE_PULSES', 'sent_ECS_TORQUE', 'requests_received',
                                  'requests_applied',
                                  'frames_rejected', 'cpu_cores', 'lag_ms_max') if k in stats)
    print(f'can_plant: {summary}')
    if args.out is not None:
        with ResultDir(args.out, command='can_plant', force=args.force) as tmp:
            plant.save(tmp)
            (tmp / 'can_plant.json').write_text(json.dumps(stats, indent=2) + '\n')
        print(f'can_plant: wrote {args.out}')
    return 0


def cli() -> None:
    """Console script ``can_plant``: :func:`main` under :func:`backlash_common.cli.run_main` (exit codes)."""
    from backlash_common.cli import run_main
    raise SystemExit(run_main(main))


if __name__ == '__main__':
    cli()
