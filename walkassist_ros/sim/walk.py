"""A guided walk of the simulated walker: the closed loop of Section VII.

Every period dt the guidance is stepped with the measured state, force and
slope; the plant then integrates eq. (12) over the period with the brake law
(13) evaluated at each integrator stage from the gain schedule and the wheel
speeds of that instant. The run ends at the planned arrival at the goal, soon
after the progress monitor's ERROR (control/progress.py: a stall under a push,
e.g. brakes only uphill or a load the push cannot move; the run goes on until
the stopped walker has stood held for STALL_HOLD seconds, at most STALL_TAIL
seconds, or ends at once with ``progress.on_error`` 'report'), or at a time limit.
A start that is the goal (:func:`at_goal`) is reached at once (duration 0).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.guidance import Action, Guidance, GuidanceOutput, Measurement
from walkassist_ros.control.law import net_push, torque_law
from walkassist_ros.control.load import AnnouncedMass, LoadEstimator
from walkassist_ros.control.params import Config, Mode, RobotParams
from walkassist_ros.control.path import Pose2D, StaticPath
from walkassist_ros.control.progress import Level, Verdict
from walkassist_ros.control.slope import slope_from_specific_force
from walkassist_ros.control.terrain import Terrain, terrain_from_config
from walkassist_ros.sim.odometry import OdometrySensors, SimOdometry, node_odometry_params
from walkassist_ros.sim.plant import BrakeLaw, Plant, PlantState
from walkassist_ros.sim.sensors import Accelerometer, Encoder, ForceSensor
from walkassist_ros.sim.user import UserForce
from walkassist_ros.stats import summary

__all__ = ['AT_GOAL_HEADING', 'LOG_COLUMNS', 'PAPER', 'POSE_SOURCES', 'SCENARIOS', 'STALL_HOLD', 'STALL_TAIL',
           'Scenario', 'SimOptions', 'SimResult', 'at_goal', 'run_walk']

log = logging.getLogger(__name__)

#: Interval [s] of the load estimator's samples in the simulated walk: the wheel-state rate of the node.
LOAD_SAMPLE_PERIOD = 0.005

LOG_COLUMNS = ('t', 'x', 'y', 'z', 'theta', 'v', 'omega', 'tau_r', 'tau_l', 'K_r', 'K_l', 'F')
#: After the progress monitor's ERROR the run goes on until the walker has stood held this long [s] ...
STALL_HOLD = 1.0
#: ... or for at most this long [s] after the ERROR.
STALL_TAIL = 10.0


@dataclass(frozen=True, slots=True)
class Scenario:
    """A guidance run: start and goal poses [m, m, rad]."""

    name: str
    start: Pose2D
    goal: Pose2D


SCENARIOS = {
    's_shape': Scenario('s_shape', Pose2D(0.0, 0.0, math.pi / 2), Pose2D(6.0, 6.0, math.pi / 2)),
    'turn_around': Scenario('turn_around', Pose2D(3.0, 0.0, math.pi), Pose2D(6.0, 0.0, -math.pi / 2)),
}

#: The paper's Section VII figures, for comparison (None where the paper gives none).
PAPER: dict[str, dict[str, Any]] = {
    's_shape': {'waypoints': 2, 'final_error': (9.22e-6, 8.68e-5, 5.15e-4), 'mean_speed': 0.315,
                'max_turn_rate': 0.139, 'user_energy': 97.59, 'user_energy_brakes_only': 185.4},
    'turn_around': {'waypoints': 4, 'final_error': (1.72e-6, 3.83e-4, 9.6e-5), 'mean_speed': 0.375,
                    'max_turn_rate': 0.223, 'user_energy': None, 'user_energy_brakes_only': None},
}


#: Where the guidance's pose comes from (SimOptions.pose).
POSE_SOURCES = ('ideal', 'odometry')


@dataclass(frozen=True, slots=True)
class SimOptions:
    """Options of a simulated walk.

    force_noise: the force sensor's noise as a fraction of F, drawn each
    reading (the paper's 25 % test); seed; encoder_counts per wheel
    revolution (0: ideal); accel_noise [m/s^2]; step [s] of the integrator;
    log_rate [Hz] of the time series; t_max [s] (None: from the path length).
    pose: what the guidance is given as the walker's pose, 'ideal' (the
    plant's true pose) or 'odometry' (the node's odometry on the plant's
    encoders and a gyro, ``odometry`` its sensors: sim/odometry.py).
    """

    force_noise: float = 0.0
    seed: int = 0
    encoder_counts: int = 0
    accel_noise: float = 0.0
    step: float = 2e-3
    log_rate: float = 200.0
    t_max: float | None = None
    user: UserForce = field(default_factory=UserForce)
    pose: str = 'ideal'
    odometry: OdometrySensors = field(default_factory=OdometrySensors)

    def __post_init__(self) -> None:
        """Validate the pose source."""
        if self.pose not in POSE_SOURCES:
            msg = f'pose must be one of {", ".join(POSE_SOURCES)}, got {self.pose!r}'
            raise ParameterError(msg)


@dataclass
class SimResult:
    """What a simulated walk measured; SI units throughout (m, rad, s, J, ms for step times)."""

    scenario: str
    mode: str
    path: StaticPath
    goal_reached: bool
    stalled: bool
    final_error: dict[str, float]
    duration: float
    path_length: float
    mean_speed: float
    max_turn_rate: float
    user_energy: float
    user_energy_brakes_only: float | None
    gravity_energy: float
    min_gain: float
    torque_sign_ok: bool
    mpc_step_ms: dict[str, float]
    message: str
    log: dict[str, np.ndarray]
    outputs: list[GuidanceOutput] = field(repr=False, default_factory=list)
    step_times_ms: list[float] = field(repr=False, default_factory=list)
    #: What the guidance was given at each step (for benchmarks and tests).
    measurements: list[Measurement] = field(repr=False, default_factory=list)
    #: With pose 'odometry': where the controller believed the walker ended, odometry minus goal [m, m, rad].
    believed_error: dict[str, float] | None = None
    #: With pose 'odometry': the odometry's final 1-sigma (sigma_x, sigma_y [m], sigma_theta [rad]), distance [m].
    odometry: dict[str, float] | None = None
    #: The progress monitor's ERROR verdict (None: none), and the times [s] of its first WARN and ERROR.
    progress: Verdict | None = None
    progress_warned: float | None = None
    progress_error: float | None = None
    #: Per guidance step: t [s], the load estimate [kg], the mass applied [kg] (control/load.py).
    mass_log: list[tuple[float, float, float]] = field(repr=False, default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The JSON-ready figures of the run (no time series)."""
        return {
            'scenario': self.scenario,
            'mode': self.mode,
            'waypoints': [[w.x, w.y, w.theta] for w in self.path.waypoints],
            'goal_reached': self.goal_reached,
            'stalled': self.stalled,
            'final_error': self.final_error,
            'duration': self.duration,
            'path_length': self.path_length,
            'mean_speed': self.mean_speed,
            'max_turn_rate': self.max_turn_rate,
            'user_energy': self.user_energy,
            'user_energy_brakes_only': self.user_energy_brakes_only,
            'm_g_dz': self.gravity_energy,
            'min_gain': self.min_gain,
            'active_torque_sign_ok': self.torque_sign_ok,
            'mpc_steps': len(self.outputs),
            'mpc_step_ms': self.mpc_step_ms,
            'mass_estimate': self.mass_log[-1][1] if self.mass_log else None,
            'mass_applied': self.mass_log[-1][2] if self.mass_log else None,
            'message': self.message,
            'progress': {
                'level': Level(self.progress.level).name if self.progress else 'OK',
                'reason': self.progress.reason if self.progress else 'ok',
                'since': self.progress.since if self.progress else None,
                'warned_at': self.progress_warned, 'error_at': self.progress_error,
            },
            **({'pose': 'odometry', 'believed_error': self.believed_error, 'odometry': self.odometry}
               if self.believed_error is not None else {}),
        }


def _stats_ms(samples_ns: list[int]) -> dict[str, float]:
    s = summary(samples_ns, 1e-6)
    return {'mean': s['mean'], 'p50': s['p50'], 'p99': s['p99']}


def run_walk(scenario: Scenario | str, config: Config | None = None, options: SimOptions | None = None,
             *, terrain: Terrain | None = None, plant_robot: RobotParams | None = None,
             plant_terrain: Terrain | None = None) -> SimResult:
    """Simulate a guided walk of ``scenario`` with ``config`` (default: the paper's parameters).

    ``config`` (and ``terrain``, default from ``config.terrain``) is the controller's model.
    The simulated walker (the plant) is a different robot where ``plant_robot`` is given (a
    load the model does not know, worn wheels: mass [kg], wheel radius and half track [m], ...)
    and walks on ``plant_terrain`` where given; by default plant and model are the same.

    The controller estimates the walker's effective mass online (``config.load``,
    :mod:`walkassist_ros.control.load`) from samples at the integrator's rate: the user's
    push, the applied torques and an accelerometer's forward specific force (a sensor of its
    own, with ``accel_noise``); the guidance step takes the mass announced a step before, and
    law (13) uses it at the integrator's rate.
    """
    sc = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    walk = _Walk(sc, config or Config(), options or SimOptions(), terrain, plant_robot, plant_terrain)
    walk.run()
    return walk.result()


class _LastForce:
    """The user's force F(t) [N], kept for the last t [s]: the RK4 stages 2 and 3 and the sensors ask again."""

    __slots__ = ('force', 't', 'value')

    def __init__(self, force: UserForce) -> None:
        """Wrap ``force``."""
        self.force = force
        self.t = math.nan
        self.value = 0.0

    def __call__(self, t: float) -> float:
        """F(t) [N] at t [s]."""
        if t == self.t and t != 0.0:  # (0.0 and -0.0 are equal: asked anew)
            return self.value
        self.value = value = self.force(t)
        self.t = t
        return value


class _Walk:
    """One closed loop of :func:`run_walk`: the plant, its sensors, the load estimate, the guidance and the log."""

    def __init__(self, sc: Scenario, config: Config, opts: SimOptions, terrain: Terrain | None,
                 plant_robot: RobotParams | None, plant_terrain: Terrain | None) -> None:
        """Plan the route and set up the plant [SI units] and the sensors at the scenario's start."""
        self.sc, self.config, self.opts = sc, config, opts
        robot, params = config.robot, config.guidance
        self.robot, self.params, self.mode = robot, params, config.mode
        self.terrain = terrain = terrain or terrain_from_config(config.terrain, config.base_dir)
        self.plant_terrain = plant_terrain
        self.true_robot = plant_robot or robot
        self.wheels = (self.true_robot.wheel_radius, self.true_robot.half_track)  # the plant's wheels [m]
        self.true_terrain = plant_terrain or terrain
        self.guidance = Guidance(config, terrain)
        self.path = self.guidance.plan_route(sc.start, sc.goal)
        self.z0 = self.true_terrain.eval_scalar(sc.start.y)[0]
        self.user = _LastForce(opts.user)
        self.plant = Plant(self.true_robot, self.true_terrain, self.user,
                           PlantState(sc.start.x, sc.start.y, self.z0, sc.start.theta), step=opts.step)
        self.force_sensor = ForceSensor(opts.force_noise, opts.seed)
        self.accel = Accelerometer(opts.accel_noise, robot.gravity, opts.seed + 1)
        self.enc_r, self.enc_l = Encoder(opts.encoder_counts), Encoder(opts.encoder_counts)
        self.t_max = (opts.t_max if opts.t_max is not None
                      else 20.0 + 4.0 * self.path.length / params.v_tol * 0.1 + 60.0)
        self.log_dt = 1.0 / opts.log_rate
        self.rows: list[tuple[float, ...]] = []
        self.step_ns: list[int] = []
        self.outputs: list[GuidanceOutput] = []
        self.measurements: list[Measurement] = []
        self.out: GuidanceOutput | None = None  # the output whose schedule the law applies
        self.gains_at: tuple[float, tuple[float, float]] = (math.nan, (0.0, 0.0))  # its gains at a t [s]
        self.held_since: float | None = None
        self.verdict: Verdict | None = None
        self.warned: float | None = None
        self.arrival: float | None = None
        self.next_log = 0.0
        self.next_encoder = 0.0
        self.wheel_meas = (0.0, 0.0)
        self.last_cmd = (0.0, 0.0, 0.0, 0.0)
        self.v_dot_est = 0.0
        self.odo = None
        if opts.pose == 'odometry':
            self.odo = SimOdometry(self.plant, node_odometry_params(config, opts.odometry), terrain, opts.odometry,
                                   sc.start.x, sc.start.y, sc.start.theta)
        self.estimator = LoadEstimator(config.load, robot) if config.load.enabled else None
        self.announced = AnnouncedMass(robot.mass, 0.5 * params.period)
        self.load_accel = Accelerometer(opts.accel_noise, robot.gravity, opts.seed + 5)
        self.load_force = ForceSensor(opts.force_noise, opts.seed + 6)
        self.mass_log: list[tuple[float, float, float]] = []
        self.applied = robot  # the model with the mass applied this period
        self.next_estimate = 0.0
        self.t = 0.0
        #: Law (13) of this period when the plant evaluates it itself (None: not with the odometry's heading).
        self.law: BrakeLaw | None = None

    def torques(self, t: float, s: PlantState) -> tuple[float, float]:
        """Law (13) at (t, s) [s, SI state] with the schedule's gains and the wheels' true speeds [N m]."""
        return self.torques_at(t, s.y, s.theta, s.v, s.omega, self.plant.terrain_at(s.y)[1])

    def torques_at(self, t: float, y: float, theta: float, v: float, omega: float, z1: float) -> tuple[float, float]:
        """:meth:`torques` at t [s] of a state y [m], theta [rad], v [m/s], omega [rad/s], z'(y) [1] (Plant.advance)."""
        out = self.out
        assert out is not None
        if t == self.gains_at[0]:  # the RK4 stages 2 and 3, and the load sample, ask twice
            k_r, k_l = self.gains_at[1]
        else:
            k_r, k_l = out.schedule.gains(t)
            self.gains_at = (t, (k_r, k_l))
        alpha = math.atan(z1)  # plant.slope(y)
        r, b = self.wheels
        w_r, w_l = (v + b * omega) / r, (v - b * omega) / r  # the wheels' true speeds: the drives measure them
        heading = theta if self.odo is None else self.odo.odometry.theta  # the node's law: the odometry's heading
        p = self.params
        cmd = torque_law(k_r, k_l, w_r, w_l, heading, alpha, self.applied, self.mode, hold=out.schedule.hold,
                         hold_gain=p.hold_gain, torque_limit=p.torque_limit)
        self.last_cmd = (cmd.tau_r, cmd.tau_l, k_r, k_l)
        return cmd.tau_r, cmd.tau_l

    def estimate(self, t: float, s: PlantState) -> None:
        """The load estimator's sample at (t, s): the torques applied, the accelerometer, the measured push."""
        estimator = self.estimator
        assert estimator is not None
        if s.locked:
            estimator.add(t, 0.0, 0.0, 0.0, 0.0, 0.0, held=True)
            return
        if self.law is not None:  # the plant's own law, as its RK4 stages apply it
            tau_r, tau_l, v_dot = self.plant.law_sample(t, s, self.law)
            tau = (tau_r, tau_l)
        else:
            logged = self.last_cmd
            tau = self.torques(t, s)
            self.last_cmd = logged  # the log keeps the torques the integrator applied
            v_dot = self.plant.accelerations(t, s, *tau)[0]
        f_x = self.load_accel.read(self.plant.slope(s.y), s.theta, v_dot, s.v, s.omega)[0]
        estimator.add(t, self.load_force.read(self.user(t)), f_x, tau[0], tau[1], s.v)

    def record(self, t: float, s: PlantState) -> None:
        """After each integrator step: the load sample, the holding brake, the log, the encoders, the odometry."""
        opts, plant = self.opts, self.plant
        if self.law is not None:
            self.last_cmd = plant.last_law  # the torques the plant applied in its last stage (BrakeLaw)
        if self.estimator is not None and self.out is not None and t + 1e-12 >= self.next_estimate:
            self.estimate(t, s)  # at the node's wheel-state rate (200 Hz), as mpc_controller samples it
            self.next_estimate = t + LOAD_SAMPLE_PERIOD
        # the holding brake at the integrator's rate, as the node's law does at the wheel-state rate
        if not s.locked:
            v, standstill = s.v, self.params.standstill_speed
            # needs_hold(v, net_push(...)): the push matters only at a standstill, and is computed only there
            if v <= -standstill or (abs(v) < standstill and self._push(t, s) <= self.params.force_tol):
                plant.lock()
        if t + 1e-12 >= self.next_log:
            self.rows.append((t, s.x, s.y, s.z, s.theta, s.v, s.omega, *self.last_cmd, self.user(t)))
            self.next_log += self.log_dt
        if opts.encoder_counts and t + 1e-12 >= self.next_encoder:
            # the drives estimate wheel speed from their counts at 100 Hz
            phi_r, phi_l = plant.wheel_angles()
            true_r, true_l = plant.wheel_speeds()
            self.wheel_meas = (self.enc_r.read(phi_r, true_r, t)[1], self.enc_l.read(phi_l, true_l, t)[1])
            self.next_encoder += 0.01
        if self.odo is not None:
            self.odo.sample(t)

    def _push(self, t: float, s: PlantState) -> float:
        """The net push [N] of law (13)'s model at (t [s], s): :func:`net_push` of the user's force."""
        return net_push(self.user(t), s.theta, self.plant.slope(s.y), self.applied, self.mode)

    def measure(self, t: float) -> Measurement:
        """What the guidance is given at t [s]: the pose, the speeds, the slope, the push and the mass."""
        s, plant, robot, opts = self.plant.state, self.plant, self.robot, self.opts
        r, b = robot.wheel_radius, robot.half_track
        # sensors: ideal pose, encoder speeds, accelerometer slope, noisy force
        w_r, w_l = self.wheel_meas if opts.encoder_counts else plant.wheel_speeds()
        v_meas, w_meas = r * (w_r + w_l) / 2.0, r * (w_r - w_l) / (2.0 * b)
        alpha_true = plant.slope(s.y)
        f = self.accel.read(alpha_true, s.theta, self.v_dot_est, s.v, s.omega)
        estimator = self.estimator
        mass = self.announced.step(t, estimator.used()) if estimator is not None else robot.mass
        self.applied = self.guidance.robot_with(mass)
        self.mass_log.append((t, estimator.mass if estimator is not None else robot.mass, mass))
        if self.odo is None:
            alpha_meas = slope_from_specific_force(*f, s.theta, self.v_dot_est, s.v, s.omega)
            return Measurement(t, s.x, s.y, s.theta, v_meas, w_meas, self.force_sensor.read(self.user(t)), alpha_meas,
                               self.terrain.eval_scalar(s.y)[0] if self.plant_terrain is not None else s.z, mass)
        self.odo.read(t)  # the node's measurement: the odometry's pose and twist
        o = self.odo.odometry
        alpha_meas = slope_from_specific_force(*f, o.theta, self.v_dot_est, o.v, o.omega)
        return Measurement(t, o.x, o.y, o.theta, o.v, o.omega, self.force_sensor.read(self.user(t)), alpha_meas, o.z,
                           mass)

    def run(self) -> None:
        """Guidance steps and plant periods until the arrival, a stop or the time limit."""
        if at_goal(self.sc.start, self.sc.goal, self.params.waypoint_tolerance):
            self.arrival = 0.0  # the start is the goal: reached at once
            self.t_max = 0.0
            self.record(0.0, self.plant.state)
        while self.t < self.t_max and self.period():
            pass

    def period(self) -> bool:
        """One guidance step at self.t [s] and the plant over its period; False when the run ends."""
        t, plant, params = self.t, self.plant, self.params
        s = plant.state
        m = self.measure(t)
        self.measurements.append(m)
        t0 = time.perf_counter_ns()
        out = self.guidance.step(m)
        self.step_ns.append(time.perf_counter_ns() - t0)
        self.outputs.append(out)
        self.out = out
        self.gains_at = (math.nan, (0.0, 0.0))
        if out.schedule.hold and abs(s.v) < params.standstill_speed:
            plant.lock()
        elif s.locked and not out.schedule.hold:
            plant.unlock()
        if not self._goes_on(t, out):
            return False
        span = params.period
        if out.arrival_time is not None and out.arrival_time - t <= params.period * 1.3 + 1e-9:
            span = out.arrival_time - t
            self.arrival = out.arrival_time
        v_before = s.v
        if self.rows == []:
            self.record(t, s)
        law = None
        if self.odo is None:  # the law's heading is the plant's: the plant evaluates it (bit for bit torques_at)
            a = self.applied
            active = 0.5 * a.mass * a.gravity * a.wheel_radius if self.mode is Mode.ACTIVE else 0.0
            law = BrakeLaw(out.schedule.gains, out.schedule.hold, params.hold_gain, params.torque_limit, active,
                           *self.wheels)
        self.law = law
        plant.advance(span, self.torques, self.record, at=self.torques_at, law=law)
        self.law = None
        self.v_dot_est = (plant.state.v - v_before) / span if span > 0 else 0.0
        self.t = plant.t
        return not (self.arrival is not None and self.t >= self.arrival - 1e-9)

    def _goes_on(self, t: float, out: GuidanceOutput) -> bool:
        """The progress monitor's verdict and the goal after the step at t [s]: False when the run ends."""
        level = out.progress.level if out.progress is not None else Level.OK
        if level >= Level.WARN and self.warned is None:
            self.warned = t
        if level is Level.ERROR and self.verdict is None:
            self.verdict = out.progress
            if self.config.progress.on_error != 'stop':
                return False
        verdict = self.verdict
        if verdict is not None:
            # stopped: the walker brakes to a standstill and holds; end once it has stood held a while
            self.held_since = (self.held_since if self.held_since is not None else t) if self.plant.state.locked \
                else None
            if (self.held_since is not None and t - self.held_since >= STALL_HOLD) or t - verdict.t >= STALL_TAIL:
                return False
        return out.action is not Action.GOAL

    def result(self) -> SimResult:
        """The figures of the run [SI units] and its time series."""
        t, s, goal, sc = self.t, self.plant.state, self.sc.goal, self.sc
        true_robot, mode, verdict, warned = self.true_robot, self.mode, self.verdict, self.warned
        goal_reached = self.arrival is not None and t >= self.arrival - 1e-9
        err = {'x': s.x - goal.x, 'y': s.y - goal.y, 'theta': _wrap(s.theta - goal.theta)}
        believed = None
        if self.odo is not None:
            self.odo.read(t)
            bx, by, bth = self.odo.pose()
            believed = {'x': bx - goal.x, 'y': by - goal.y, 'theta': _wrap(bth - goal.theta)}
        cols = np.asarray(self.rows, dtype=float).reshape(-1, len(LOG_COLUMNS))
        series = {name: cols[:, k] for k, name in enumerate(LOG_COLUMNS)}
        path_length = float(_trapz(np.abs(series['v']), series['t']))
        duration = float(t)
        z_end = self.true_terrain.eval_scalar(s.y)[0]
        gravity_energy = true_robot.mass * true_robot.gravity * (z_end - self.z0)
        stalled = verdict is not None and not goal_reached
        message = ''
        if stalled and verdict is not None:
            message = (f'{verdict.message} (no progress since t = {verdict.since:.2f} s; progress monitor: WARN at '
                       f't = {warned:.2f} s, ERROR at t = {verdict.t:.2f} s)')
        if not goal_reached and not message:
            message = f'time limit {self.t_max:.0f} s reached'
        if goal_reached:
            message = 'goal reached'
        ks = np.concatenate([series['K_r'], series['K_l']]) if len(series['t']) else np.zeros(1)
        return SimResult(
            scenario=sc.name, mode=mode.value, path=self.path, goal_reached=goal_reached, stalled=stalled,
            final_error=err, duration=duration, path_length=path_length,
            mean_speed=path_length / duration if duration > 0 else 0.0,
            max_turn_rate=float(np.max(np.abs(series['omega']))) if len(series['t']) else 0.0,
            user_energy=s.user_work,
            user_energy_brakes_only=(s.user_work + s.gravity_work) if mode is Mode.ACTIVE else s.user_work,
            gravity_energy=gravity_energy, min_gain=float(ks.min()),
            torque_sign_ok=_torque_signs_ok(series, true_robot, mode),
            mpc_step_ms=_stats_ms(self.step_ns), message=message, log=series, outputs=self.outputs,
            step_times_ms=[n / 1e6 for n in self.step_ns], measurements=self.measurements, mass_log=self.mass_log,
            believed_error=believed, odometry=self.odo.summary() if self.odo is not None else None,
            progress=verdict, progress_warned=warned, progress_error=verdict.t if verdict is not None else None,
        )


#: Largest heading difference [rad] at which a start counts as the goal (with the position within
#: guidance.waypoint_tolerance): the walker cannot turn on the spot, so only a start that is the goal is.
AT_GOAL_HEADING = 1e-3


def at_goal(start: Pose2D, goal: Pose2D, tolerance: float) -> bool:
    """Whether ``start`` is ``goal``: within ``tolerance`` [m] and AT_GOAL_HEADING [rad]."""
    return (math.hypot(goal.x - start.x, goal.y - start.y) <= tolerance
            and abs(_wrap(goal.theta - start.theta)) <= AT_GOAL_HEADING)


def _torque_signs_ok(series: dict[str, np.ndarray], robot: Any, mode: Mode) -> bool:
    """The active torque (tau + K w) is positive uphill and negative downhill."""
    if mode is not Mode.ACTIVE or not len(series['t']):
        return True
    r, b = robot.wheel_radius, robot.half_track
    w_r = (series['v'] + b * series['omega']) / r
    active = series['tau_r'] + series['K_r'] * w_r
    z = series['z']
    dz = np.gradient(z, series['t']) if len(z) > 2 else np.zeros_like(z)
    moving = np.abs(dz) > 1e-4
    return bool(np.all(np.sign(active[moving]) == np.sign(dz[moving])))


def _trapz(y: np.ndarray, x: np.ndarray) -> float:
    if len(x) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
