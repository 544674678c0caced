"""The simulated walker of the mock hardware: plant (eq. 12), user, sensors, drives and faults, one tick at a time."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config, RobotParams
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.safety import SafetyGovernor
from walkassist_ros.control.terrain import Terrain
from walkassist_ros.sim.devices import STREAMS, WHEELS, ForceSample, ImuSample, Sample, WheelSample
from walkassist_ros.sim.faults import StreamFaults, StuckEncoder
from walkassist_ros.sim.plant import Plant, PlantState
from walkassist_ros.sim.sensors import Accelerometer, Encoder, ForceSensor, Gyro
from walkassist_ros.sim.user import UserForce

#: Columns of :attr:`SimulatedWalker.history` (sim time s, pose m/rad, speeds, torques N m, force N).
HISTORY_COLUMNS = ('t', 'x', 'y', 'z', 'theta', 'v', 'omega', 'tau_r', 'tau_l', 'F')

__all__ = ['HISTORY_COLUMNS', 'SimulatedWalker']


def _nan_sample(sample: Sample) -> Sample:
    """The sample with every value NaN (stamp kept)."""
    nan = math.nan
    if isinstance(sample, ForceSample):
        return dataclasses.replace(sample, force=nan)
    if isinstance(sample, ImuSample):
        gyro = None if sample.gyro is None else (nan, nan, nan)
        return dataclasses.replace(sample, accel=(nan, nan, nan), gyro=gyro)
    return dataclasses.replace(sample, position=(nan, nan), velocity=(nan, nan), effort=(nan, nan))


class SimulatedWalker:
    """Plant, user, sensor models, drive model and faults of the mock; plain Python, one tick at a time.

    ``samples()`` gives what the devices emit at the current time, ``command()``
    sets the drives' torques, ``advance()`` integrates one tick. Times: walk time
    ``t`` [s] from 0 (of the user force model and the fault windows); sim time
    ``stamp`` = ``start_time + t`` [s] (the plant's ``plant.t`` and the stamps).
    """

    def __init__(self, config: Config, terrain: Terrain, start: Pose2D, user: UserForce, *,
                 rate: float = 200.0, step: float = 1e-3, start_time: float = 1.0,
                 encoder_counts: int = 0, force_noise: float = 0.0, accel_noise: float = 0.0, seed: int = 0,
                 command_timeout: float = 0.1, brake_gain: float = 50.0,
                 faults: Mapping[str, StreamFaults[Sample]] | None = None,
                 stuck: tuple[StuckEncoder, StuckEncoder] | None = None, history: bool = False,
                 governor: SafetyGovernor | None = None, gyro_noise: float = 0.0, gyro_bias: float = 0.0,
                 half_track_scale: float = 1.0, plant_robot: RobotParams | None = None) -> None:
        """Build the walker at rest at ``start`` (z from the terrain); see the module docstring for the rest.

        ``terrain`` is the one the simulated walker walks on. ``plant_robot``: the simulated
        walker's robot (mass, inertias, wheel radius, half track) where it is not the controller's
        model ``config.robot`` (default: the model); ``half_track_scale`` (deprecated, use
        ``plant_robot``): its half track times this.

        ``governor``: the safety governor every command passes before the drives apply it
        (re-governed at every tick with the freshest measured samples); None: the commands are
        only clipped to the torque limit (the driver node in front of the drives governs).
        """
        robot = config.robot
        self.config = config
        self.user = user
        z0 = terrain.eval_scalar(start.y)[0]
        if not (math.isfinite(half_track_scale) and half_track_scale > 0.0):
            msg = f'half_track_scale must be a finite number > 0, got {half_track_scale!r}'
            raise ParameterError(msg)
        true = plant_robot or robot
        true_robot = dataclasses.replace(true, half_track=true.half_track * half_track_scale) \
            if half_track_scale != 1.0 else true
        self.plant = Plant(true_robot, terrain, self._force, PlantState(start.x, start.y, z0, start.theta), step=step)
        self.dt = 1.0 / rate
        self.start_time = start_time
        self.plant.t = start_time  # the plant runs on sim time; the user's F(t) on walk time
        self.ticks = 0
        self._t = 0.0
        self.governor = governor
        self.encoders = (Encoder(encoder_counts), Encoder(encoder_counts))
        self.force_sensor = ForceSensor(force_noise, seed)
        self.accelerometer = Accelerometer(accel_noise, robot.gravity, seed + 1)
        self.gyro = Gyro(gyro_noise, gyro_bias, seed + 3)
        self.command_timeout = command_timeout
        self.brake_gain = brake_gain
        self.torque_limit = config.guidance.torque_limit
        self.standstill_speed = config.guidance.standstill_speed
        self.faults: dict[str, StreamFaults[Sample]] = dict(faults or {})
        for topic in STREAMS:
            self.faults.setdefault(topic, StreamFaults())
        self.stuck = stuck or (StuckEncoder(), StuckEncoder())
        self._cmd = (0.0, 0.0)
        self._cmd_hold = False
        #: The torques [N m] the drives apply over the current tick (the governed command).
        self._drive = (0.0, 0.0)
        self._cmd_time: float | None = None
        self._braking = True
        self._brakes = (True, True)
        #: Per-wheel brakes set by set_drive() (bus mode), None: the walker's own watchdog decides.
        self._external: tuple[bool, bool] | None = None
        self._v_ref = 0.0
        self.history: list[tuple[float, ...]] | None = [] if history else None
        self._record()

    # -- time -----------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Walk time [s]: ticks / rate (exact multiples, no drift) with :meth:`advance`."""
        return self._t

    @property
    def stamp(self) -> float:
        """Stamp [s] of the current samples: start_time + walk time."""
        return self.start_time + self.t

    def _force(self, t: float) -> float:
        """The user's force [N] at sim time t [s] (the model runs on walk time)."""
        return self.user(t - self.start_time)

    # -- drives ---------------------------------------------------------------------------------
    def rebase(self, stamp: float) -> None:
        """Let the current samples' sim time be ``stamp`` [s] (walk time, state and command stay).

        For the wall clock: the start of ticking, or a jump of the node clock that is not
        integrated (see the module docstring).
        """
        if not math.isfinite(stamp):
            msg = f'stamp must be finite, got {stamp!r}'
            raise ValueError(msg)
        shift = stamp - self.stamp
        self.start_time += shift
        self.plant.t += shift

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        """Hold torques [N m] from now on; ``hold`` asks for the holding brake.

        With a governor the drives apply what it allows at each tick (the torque limit
        included); without, the torques are clipped to the torque limit.
        """
        if self.governor is None:
            self._cmd = (_clip(tau_r, self.torque_limit), _clip(tau_l, self.torque_limit))
        else:
            self._cmd = (float(tau_r), float(tau_l))
        self._cmd_hold = bool(hold)
        self._cmd_time = self.t

    def watchdog_tripped(self) -> bool:
        """No valid command for more than ``command_timeout`` s of walk time (or none yet)."""
        return self._cmd_time is None or self.t - self._cmd_time > self.command_timeout + 1e-9

    def set_drive(self, tau_r: float, tau_l: float, brake_r: bool, brake_l: bool) -> None:
        """Drive model from outside (the bus emulator's drives), for the ticks from now on.

        Torques [N m] (clipped to the torque limit); a wheel whose ``brake`` is set gets the
        holding brake (the friction brake while it moves, the lock at standstill) instead of
        its torque. The walker's own command watchdog is then not used: the emulator's
        drives have their own.
        """
        self._cmd = (_clip(tau_r, self.torque_limit), _clip(tau_l, self.torque_limit))
        self._drive = self._cmd
        self._external = (bool(brake_r), bool(brake_l))

    def _torques(self, t: float, s: PlantState) -> tuple[float, float]:
        """The drives' torques [N m] at (t [s], state ``s``): :meth:`_stage_torques` of its speeds."""
        return self._stage_torques(t, s.y, s.theta, s.v, s.omega, 0.0)

    def _stage_torques(self, t: float, y: float, theta: float, v: float, w: float, z1: float) -> tuple[float, float]:
        """:meth:`_torques` of a state with speeds v [m/s], w [rad/s] (the plant's stage torques, ``at``)."""
        b_r, b_l = self._brakes
        if not (b_r or b_l):
            return self._drive
        robot = self.plant.robot
        r, b = robot.wheel_radius, robot.half_track
        w_r, w_l = (v + b * w) / r, (v - b * w) / r  # Plant.wheel_speeds, operation for operation
        g, lim = self.brake_gain, self.torque_limit
        return (_clip(-g * w_r, lim) if b_r else self._drive[0]), (_clip(-g * w_l, lim) if b_l else self._drive[1])

    def applied_torques(self) -> tuple[float, float]:
        """Torques [N m] the drives apply now."""
        return self._torques(self.plant.t, self.plant.state)

    def advance(self) -> None:
        """Integrate one tick (1/rate s) with the drives' torques.

        The holding brake (asked for, or the watchdog's) engages first if the walker
        stands (|v| < standstill_speed), and during the tick at the integrator step
        where v changes sign (a brake never drives the walker backwards); it is
        released when no longer asked for. With a governor, the held command passes it
        again at the start of the tick, with the freshest measured samples.
        """
        self._sub_tick((self.ticks + 1) * self.dt)
        self.ticks += 1
        self._t = self.ticks * self.dt  # exact multiples: no drift
        self._record()

    def advance_to(self, stamp: float) -> None:
        """Integrate to sim time ``stamp`` [s] (later than :attr:`stamp`) as one tick, for the wall clock.

        The real elapsed time is integrated in steps of at most 1/rate s, the drive model
        (watchdog, brakes, governor) evaluated at the start of each, and in RK4 steps of
        ``step`` within; the samples are then those of ``stamp``.
        """
        end = stamp - self.start_time
        if not (math.isfinite(end) and end > self._t):
            msg = f'advance_to needs a finite stamp after {self.stamp!r} s, got {stamp!r}'
            raise ValueError(msg)
        while self._t < end - 1e-12:
            walk_end = min(end, self._t + self.dt)
            self._sub_tick(walk_end)
            self._t = walk_end
        self._t = end
        self.ticks += 1
        self._record()

    def _sub_tick(self, walk_end: float) -> None:
        """The drive model at the current time, then the plant integrated to walk time ``walk_end`` [s]."""
        if self._external is None:
            self._braking = self.watchdog_tripped()
            hold = self._braking or self._cmd_hold
            if not self._braking:
                hold = self._govern() or self._braking
            self._brakes = (self._braking, self._braking)
        else:
            self._brakes = self._external
            self._braking = all(self._external)
            hold = any(self._external)
        plant = self.plant
        s = plant.state
        if hold and not s.locked and abs(s.v) < self.standstill_speed:
            plant.lock()
        elif s.locked and not hold:
            plant.unlock()
        self._v_ref = plant.state.v
        on_step = self._lock_on_reversal if hold and not plant.state.locked else None
        # without a brake the drives' torques stay for the whole tick (the plant evaluates eq. (12) inline)
        drive = None if self._brakes[0] or self._brakes[1] else self._drive
        plant.advance(self.start_time + walk_end - plant.t, self._torques, on_step, at=self._stage_torques,
                      drive=drive)

    def _govern(self) -> bool:
        """Set the torques of this tick from the held command; whether the holding brake is asked for.

        With a governor: what it allows now. A speed it does not know (no fresh measured
        sample) gives its safe state, zero torque and the holding brake, which the drives
        apply as the watchdog's brake (friction brake while moving, lock at standstill).
        """
        if self.governor is None:
            self._drive = self._cmd
            return self._cmd_hold
        g = self.governor.govern(self.stamp, self._cmd[0], self._cmd[1], self._cmd_hold)
        self._drive = (g.tau_r, g.tau_l)
        if 'unknown_speed' in g.clipped or 'non_finite' in g.clipped:
            self._braking = True
        return g.hold

    def _lock_on_reversal(self, t: float, s: PlantState) -> None:
        if not s.locked and s.v * self._v_ref <= 0.0:
            self.plant.lock()

    def _record(self) -> None:
        if self.history is not None:
            s = self.plant.state
            tau = self.applied_torques()
            self.history.append((self.plant.t, s.x, s.y, s.z, s.theta, s.v, s.omega, tau[0], tau[1],
                                 self.user(self.t)))

    # -- sensors --------------------------------------------------------------------------------
    def samples(self) -> list[tuple[str, Sample]]:
        """(topic, sample) emitted at the current time, through the faults, in the order of STREAMS."""
        plant, s, t, stamp = self.plant, self.plant.state, self.t, self.stamp
        tau = self.applied_torques()
        force = ForceSample(stamp, self.force_sensor.read(self.user(t)))
        alpha = plant.slope(s.y)
        v_dot = 0.0 if s.locked else plant.accelerations(plant.t, s, *tau)[0]
        accel = self.accelerometer.read(alpha, s.theta, v_dot, s.v, s.omega)
        imu = ImuSample(stamp, accel, self.gyro.read(s.omega))
        angles, speeds = plant.wheel_angles(), plant.wheel_speeds()
        readings = [enc.read(a, w, t) for enc, a, w in zip(self.encoders, angles, speeds)]
        readings = [stuck.apply(t, p, w) for stuck, (p, w) in zip(self.stuck, readings)]
        wheel = WheelSample(stamp, (readings[0][0], readings[1][0]), (readings[0][1], readings[1][1]), tau)
        out: list[tuple[str, Sample]] = []
        produced: tuple[Sample, ...] = (force, imu, wheel)
        for topic, item in zip(STREAMS, produced):
            out += [(topic, x) for x in self.faults[topic].emit(t, item, _nan_sample)]
        if self.governor is not None:
            self._measure(out)
        return out

    def _measure(self, emitted: list[tuple[str, Sample]]) -> None:
        """Feed the governor what the devices emit (after the faults): encoder speeds, forward specific force."""
        gov = self.governor
        assert gov is not None
        for _, sample in emitted:
            stamp = self.stamp if sample.stamp is None else sample.stamp
            if isinstance(sample, WheelSample):
                gov.update_speeds(stamp, sample.velocity[0], sample.velocity[1])
            elif isinstance(sample, ImuSample):
                gov.update_slope(stamp, sample.accel[0])

    def active_faults(self) -> list[str]:
        """Faults acting now, as 'kind(topic)'."""
        names = [f'{kind}({topic})' for topic in STREAMS for kind in self.faults[topic].active(self.t)]
        names += [f'stuck_encoder({w})' for w, f in zip(WHEELS, self.stuck) if f.window.active(self.t)]
        return names


def _clip(value: float, limit: float) -> float:
    """``value`` limited to [-limit, limit]."""
    return max(-limit, min(limit, value))
