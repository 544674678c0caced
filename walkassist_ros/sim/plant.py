"""The simulated walker: eq. (12) integrated with the torques actually applied.

The plant is a fixed-step fourth-order Runge-Kutta integrator of eq. (12).
The torques come from a callback evaluated at every stage, so that the brake
law (13) acts on the wheel speed of each instant, not on the controller's
prediction. A holding brake locks the wheels while it is engaged and the
walker stands.

State: x, y, z [m], theta [rad], v [m/s], omega [rad/s]; two integrals ride
along: the user's work integral F v dt [J], and the work the gravity
compensation would otherwise ask of the user, integral m g v sin(theta)
sin(alpha) dt [J]. A third, the signed distance integral v dt [m], gives
the wheel angles for encoders (:meth:`Plant.wheel_angles`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

from walkassist_ros.control.params import RobotParams

if TYPE_CHECKING:
    from walkassist_ros.control.terrain import Terrain

__all__ = ['BrakeLaw', 'Plant', 'PlantState', 'StageTorqueFn', 'TorqueFn']

#: A torque callback: (t [s], state) -> (tau_r, tau_l) [N m].
TorqueFn = Callable[[float, 'PlantState'], tuple[float, float]]
#: The same from (t [s], y [m], theta [rad], v [m/s], omega [rad/s], z'(y) [1]) (:meth:`Plant.advance`).
StageTorqueFn = Callable[[float, float, float, float, float, float], tuple[float, float]]


class BrakeLaw(NamedTuple):
    """Law (13) for one period, evaluated by the plant itself at every RK4 stage (:meth:`Plant.advance`).

    tau = -K(t) w (+ ``active`` sin(theta) sin(alpha) per wheel), clipped to +-``torque_limit`` [N m],
    as :func:`~walkassist_ros.control.law.torque_law` computes it, operation for operation:
    ``gains(t)`` gives K_r, K_l [N m s/rad] at t [s]; with ``hold`` each K is at least ``hold_gain``;
    ``active`` [N m] is (1/2) m g r of the law's robot (0 with brakes only); the wheel speeds
    w = (v +- b omega) / r [rad/s] come from the wheels' radius r and half track b [m].
    """

    gains: Callable[[float], tuple[float, float]]
    hold: bool
    hold_gain: float
    torque_limit: float
    active: float
    radius: float
    half_track: float


@dataclass(slots=True)
class PlantState:
    """The walker's state; angles in rad, lengths in m, speeds in m/s and rad/s, energies in J."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    theta: float = 0.0
    v: float = 0.0
    omega: float = 0.0
    user_work: float = 0.0
    gravity_work: float = 0.0
    locked: bool = False
    #: Signed distance travelled along the heading, integral v dt [m].
    distance: float = 0.0

    def copy(self) -> PlantState:
        """An independent copy."""
        return PlantState(self.x, self.y, self.z, self.theta, self.v, self.omega,
                          self.user_work, self.gravity_work, self.locked, self.distance)


class Plant:
    """Eq. (12) on a terrain z(y), with the user's force F(t) [N] given by ``force``."""

    def __init__(self, robot: RobotParams, terrain: Terrain, force: Callable[[float], float],
                 state: PlantState | None = None, *, step: float = 2e-3) -> None:
        """Start at ``state`` (default: rest at the origin); ``step`` [s] is the integrator's step."""
        self.robot = robot
        self.terrain = terrain
        self.force = force
        self.state = state if state is not None else PlantState()
        self.h = step
        self.t = 0.0
        self._theta0 = self.state.theta
        r = robot
        self._k_v = 1.0 / (r.mass * r.wheel_radius)
        self._k_w = r.half_track / (r.inertia_33 * r.wheel_radius)
        self._c_11 = (r.inertia_11 - r.inertia_22) / r.inertia_33
        self._c_13 = r.inertia_13 / r.inertia_33
        # the terrain at the last y asked for, and its slope angle: a step asks for it at the same
        # y (the same float object) in the derivatives, the torque callback and the sensors
        self._at: tuple[Terrain | None, float | None, tuple[float, float, float, float]] = (None, None, (0.0,) * 4)
        self._alpha_at: tuple[Terrain | None, float | None, float] = (None, None, 0.0)
        #: With a BrakeLaw: the last stage's tau_r, tau_l [N m] and K_r, K_l [N m s/rad] (before the hold's floor).
        self.last_law: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._law_at = (math.nan, 0.0, 0.0, 0.0)  # F [N], K_r, K_l [N m s/rad] at a t [s]

    def terrain_at(self, y: float) -> tuple[float, float, float, float]:
        """terrain.eval_scalar(y): z [m] and its derivatives in y, kept for the last y [m] (the same float)."""
        return self._terrain_at(y)

    def _terrain_at(self, y: float) -> tuple[float, float, float, float]:
        """terrain.eval_scalar(y): z [m], z' [1], z'' [1/m], z''' [1/m^2], kept for the last y [m]."""
        terrain, last, value = self._at
        if y is last and terrain is self.terrain:
            return value
        value = self.terrain.eval_scalar(y)
        self._at = (self.terrain, y, value)
        return value

    def slope(self, y: float) -> float:
        """Slope angle alpha = atan z'(y) [rad] at world y [m]."""
        terrain, last, alpha = self._alpha_at
        if y is last and terrain is self.terrain:
            return alpha
        alpha = math.atan(self._terrain_at(y)[1])
        self._alpha_at = (self.terrain, y, alpha)
        return alpha

    def accelerations(self, t: float, s: PlantState, tau_r: float, tau_l: float) -> tuple[float, float]:
        """v_dot [m/s^2] and omega_dot [rad/s^2] of eq. (12) for given torques [N m]."""
        d = self._deriv(t, s, lambda _t, _s: (tau_r, tau_l))
        return d[4], d[5]

    def _deriv(self, t: float, s: PlantState, torques: TorqueFn) -> tuple[float, ...]:
        _, z1, z2, _ = self._terrain_at(s.y)
        sec = math.sqrt(1.0 + z1 * z1)
        cos_a, sin_a = 1.0 / sec, z1 / sec
        st, ct = math.sin(s.theta), math.cos(s.theta)
        v, w = s.v, s.omega
        y_dot = v * st * cos_a
        f = self.force(t)
        g = self.robot.gravity
        z_dot = v * st * sin_a
        if s.locked:
            return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        tau_r, tau_l = torques(t, s)
        alpha_d = z2 / (1.0 + z1 * z1) * y_dot
        v_dot = (tau_r + tau_l) * self._k_v + f / self.robot.mass - g * st * sin_a
        w_dot = (tau_r - tau_l) * self._k_w - alpha_d * alpha_d * ct * st * self._c_11 - alpha_d * st * w * self._c_13
        return (v * ct, y_dot, z_dot, w, v_dot, w_dot, f * v, self.robot.mass * g * z_dot, v)

    def advance(self, duration: float, torques: TorqueFn,
                on_step: Callable[[float, PlantState], None] | None = None, *,
                at: StageTorqueFn | None = None, law: BrakeLaw | None = None,
                drive: tuple[float, float] | None = None) -> None:
        """Integrate eq. (12) over ``duration`` [s] (RK4; the last step is shortened to land on time).

        ``at``: the torques of ``torques`` as a function of (t [s], y [m], theta [rad], v [m/s],
        omega [rad/s], z'(y) [1] of this plant's terrain), which must give what ``torques`` gives
        for a state with these values; with it an unlocked step builds no state for its stages.
        ``law``: law (13) itself, which must give what ``torques`` gives; the plant then evaluates it
        inline at each stage (:meth:`_rk4_inline`), the fastest of the three. ``drive``: the torques
        tau_r, tau_l [N m] that ``torques`` gives at every stage of this advance (no brake law):
        an unlocked step then evaluates eq. (12) inline (:meth:`_rk4_inline`).
        """
        end = self.t + duration
        self._law_at = (math.nan, 0.0, 0.0, 0.0)
        while self.t < end - 1e-12:
            h = min(self.h, end - self.t)
            if drive is not None and not self.state.locked:
                self._rk4_inline(h, None, drive)
            elif law is not None and not self.state.locked:
                self._rk4_inline(h, law)
            elif at is not None and not self.state.locked:
                self._rk4_at(h, at)
            else:
                self._rk4(h, torques)
            if on_step is not None:
                on_step(self.t, self.state)

    def _rk4(self, h: float, torques: TorqueFn) -> None:
        s, t = self.state, self.t
        k1 = self._deriv(t, s, torques)
        k2 = self._deriv(t + 0.5 * h, _add(s, k1, 0.5 * h), torques)
        k3 = self._deriv(t + 0.5 * h, _add(s, k2, 0.5 * h), torques)
        k4 = self._deriv(t + h, _add(s, k3, h), torques)
        d = [(a + 2.0 * b + 2.0 * c + e) * (h / 6.0) for a, b, c, e in zip(k1, k2, k3, k4)]
        self.state = PlantState(s.x + d[0], s.y + d[1], s.z + d[2], s.theta + d[3], s.v + d[4],
                                s.omega + d[5], s.user_work + d[6], s.gravity_work + d[7], s.locked,
                                s.distance + d[8])
        self.t = t + h

    def _rk4_at(self, h: float, at: StageTorqueFn) -> None:
        """:meth:`_rk4` of an unlocked state with the torques ``at``: the same numbers, operation for operation."""
        s, t = self.state, self.t
        y, th, v, w = s.y, s.theta, s.v, s.omega
        half = 0.5 * h
        stage, terrain = self._stage, self.terrain.eval_scalar
        k1 = stage(t, y, th, v, w, at, self._terrain_at(y))  # the sensors asked for this y after the last step
        y2 = y + half * k1[1]
        k2 = stage(t + 0.5 * h, y2, th + half * k1[3], v + half * k1[4], w + half * k1[5], at, terrain(y2))
        y3 = y + half * k2[1]
        k3 = stage(t + 0.5 * h, y3, th + half * k2[3], v + half * k2[4], w + half * k2[5], at, terrain(y3))
        y4 = y + h * k3[1]
        k4 = stage(t + h, y4, th + h * k3[3], v + h * k3[4], w + h * k3[5], at, terrain(y4))
        d = [(a + 2.0 * b + 2.0 * c + e) * (h / 6.0) for a, b, c, e in zip(k1, k2, k3, k4)]
        self.state = PlantState(s.x + d[0], y + d[1], s.z + d[2], th + d[3], v + d[4], w + d[5],
                                s.user_work + d[6], s.gravity_work + d[7], False, s.distance + d[8])
        self.t = t + h

    def _rk4_inline(self, h: float, law: BrakeLaw | None, drive: tuple[float, float] = (0.0, 0.0)) -> None:
        """:meth:`_rk4_at` with eq. (12) inline: the same numbers, operation for operation.

        The torques are law (13) itself (``law``, a :class:`BrakeLaw`), or with ``law`` None the
        constant ``drive`` (tau_r, tau_l) [N m]. The stages 2 and 3 share their time, and stage 4's
        is the next step's stage 1: F(t) (and K(t)) are computed once per time.
        """
        s, t0 = self.state, self.t
        y0, th0, v0, w0 = s.y, s.theta, s.v, s.omega
        half = 0.5 * h
        tau_r, tau_l = drive
        if law is not None:
            gains, hold, hold_gain, limit, active, r, b = law
        terrain, mass, g = self.terrain.eval_scalar, self.robot.mass, self.robot.gravity
        k_v, k_w, c_11, c_13 = self._k_v, self._k_w, self._c_11, self._c_13
        sin, cos, sqrt = math.sin, math.cos, math.sqrt
        t_at, f, k_r, k_l = self._law_at
        if t_at != t0:
            f = self.force(t0)
            if law is not None:
                k_r, k_l = gains(t0)
        t = t0
        ks = []
        y, th, v, w = y0, th0, v0, w0
        z = self._terrain_at(y0)  # the sensors asked for this y after the last step
        for stage in (0, 1, 2, 3):
            _, z1, z2, _ = z
            sec = sqrt(1.0 + z1 * z1)
            cos_a, sin_a = 1.0 / sec, z1 / sec
            st, ct = sin(th), cos(th)
            y_dot = v * st * cos_a
            z_dot = v * st * sin_a
            if law is not None:
                if hold:
                    kh_r, kh_l = max(k_r, hold_gain), max(k_l, hold_gain)
                else:
                    kh_r, kh_l = k_r, k_l
                grav = active * st * sin_a if active else 0.0  # sin(alpha) = z' / sqrt(1 + z'^2), alpha = atan z'
                bw = b * w
                tau_r = -kh_r * ((v + bw) / r) + grav
                tau_l = -kh_l * ((v - bw) / r) + grav
                tau_r = limit if tau_r > limit else -limit if tau_r < -limit else tau_r
                tau_l = limit if tau_l > limit else -limit if tau_l < -limit else tau_l
            alpha_d = z2 / (1.0 + z1 * z1) * y_dot
            v_dot = (tau_r + tau_l) * k_v + f / mass - g * st * sin_a
            w_dot = (tau_r - tau_l) * k_w - alpha_d * alpha_d * ct * st * c_11 - alpha_d * st * w * c_13
            k = (v * ct, y_dot, z_dot, w, v_dot, w_dot, f * v, mass * g * z_dot, v)
            ks.append(k)
            if stage == 3:
                break
            c = h if stage == 2 else half
            y = y0 + c * k[1]
            th, v, w = th0 + c * k[3], v0 + c * k[4], w0 + c * k[5]
            z = terrain(y)
            if stage != 1:
                t = t0 + h if stage == 2 else t0 + 0.5 * h
                f = self.force(t)
                if law is not None:
                    k_r, k_l = gains(t)
        self._law_at = (t, f, k_r, k_l)
        if law is not None:
            self.last_law = (tau_r, tau_l, k_r, k_l)
        self.state = _combine(s, y0, th0, v0, w0, ks, h / 6.0)
        self.t = t0 + h

    def law_sample(self, t: float, s: PlantState, law: BrakeLaw) -> tuple[float, float, float]:
        """The torques tau_r, tau_l [N m] of ``law`` at (t [s], s) and the v_dot [m/s^2] of eq. (12) they give.

        The numbers of the RK4 stage of :meth:`_rk4_inline` at that time and state (F and K at t
        from its last stage where t is that stage's time).
        """
        _, z1, _, _ = self._terrain_at(s.y)
        sec = math.sqrt(1.0 + z1 * z1)
        sin_a = z1 / sec
        st = math.sin(s.theta)
        t_at, f, k_r, k_l = self._law_at
        if t_at != t:
            f, (k_r, k_l) = self.force(t), law.gains(t)
        gains, hold, hold_gain, limit, active, r, b = law
        if hold:
            k_r, k_l = max(k_r, hold_gain), max(k_l, hold_gain)
        grav = active * st * sin_a if active else 0.0
        bw = b * s.omega
        tau_r = -k_r * ((s.v + bw) / r) + grav
        tau_l = -k_l * ((s.v - bw) / r) + grav
        tau_r = limit if tau_r > limit else -limit if tau_r < -limit else tau_r
        tau_l = limit if tau_l > limit else -limit if tau_l < -limit else tau_l
        v_dot = (tau_r + tau_l) * self._k_v + f / self.robot.mass - self.robot.gravity * st * sin_a
        return tau_r, tau_l, v_dot

    def _stage(self, t: float, y: float, theta: float, v: float, w: float, at: StageTorqueFn,
               z: tuple[float, float, float, float]) -> tuple[float, ...]:
        """:meth:`_deriv` of an unlocked state (y, theta, v, omega) with the torques ``at``; z: the terrain at y."""
        _, z1, z2, _ = z
        sec = math.sqrt(1.0 + z1 * z1)
        cos_a, sin_a = 1.0 / sec, z1 / sec
        st, ct = math.sin(theta), math.cos(theta)
        y_dot = v * st * cos_a
        f = self.force(t)
        robot = self.robot
        g = robot.gravity
        z_dot = v * st * sin_a
        tau_r, tau_l = at(t, y, theta, v, w, z1)
        alpha_d = z2 / (1.0 + z1 * z1) * y_dot
        v_dot = (tau_r + tau_l) * self._k_v + f / robot.mass - g * st * sin_a
        w_dot = (tau_r - tau_l) * self._k_w - alpha_d * alpha_d * ct * st * self._c_11 - alpha_d * st * w * self._c_13
        return (v * ct, y_dot, z_dot, w, v_dot, w_dot, f * v, robot.mass * g * z_dot, v)

    def lock(self) -> None:
        """Engage the holding brake on a standing walker: the wheels stop."""
        s = self.state
        s.v = 0.0
        s.omega = 0.0
        s.locked = True

    def unlock(self) -> None:
        """Release the holding brake."""
        self.state.locked = False

    def wheel_speeds(self, state: PlantState | None = None) -> tuple[float, float]:
        """Wheel speeds (w_r, w_l) = ((v + b omega) / r, (v - b omega) / r) [rad/s] of ``state`` (default: now)."""
        s = self.state if state is None else state
        r, b = self.robot.wheel_radius, self.robot.half_track
        return (s.v + b * s.omega) / r, (s.v - b * s.omega) / r

    def wheel_angles(self) -> tuple[float, float]:
        """Wheel angles (phi_r, phi_l) [rad] turned since the start, the integrals of :meth:`wheel_speeds`.

        phi = (distance +- b (theta - theta_0)) / r, exact for the integrated distance and heading.
        """
        s = self.state
        r, b = self.robot.wheel_radius, self.robot.half_track
        turn = b * (s.theta - self._theta0)
        return (s.distance + turn) / r, (s.distance - turn) / r


def _combine(s: PlantState, y0: float, th0: float, v0: float, w0: float, ks: list[tuple[float, ...]],
             h6: float) -> PlantState:
    """The RK4 step's new state from ``s`` (y, theta, v, omega as given) and the stages ``ks``, h6 = h / 6 [s]."""
    k1, k2, k3, k4 = ks
    return PlantState(
        s.x + (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]) * h6,
        y0 + (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]) * h6,
        s.z + (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]) * h6,
        th0 + (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]) * h6,
        v0 + (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]) * h6,
        w0 + (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]) * h6,
        s.user_work + (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]) * h6,
        s.gravity_work + (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]) * h6,
        False,
        s.distance + (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]) * h6)


def _add(s: PlantState, k: tuple[float, ...], h: float) -> PlantState:
    return PlantState(s.x + h * k[0], s.y + h * k[1], s.z + h * k[2], s.theta + h * k[3], s.v + h * k[4],
                      s.omega + h * k[5], s.user_work, s.gravity_work, s.locked)
