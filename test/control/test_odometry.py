"""Tests of the odometry (control/odometry.py): analytic paths, Jacobians by finite differences, random paths.

The walks are generated here: a true path of piecewise-constant speed v [m/s] and turn rate
omega [rad/s] per sample interval, integrated in fine sub-steps on the terrain, and the
sensors that see it (wheel positions, optionally rounded to encoder counts, wheel speeds,
a yaw-rate gyro).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.odometry import OdometryParams, WheelGyroOdometry, _propagated, counts_resolution, motion
from walkassist_ros.control.params import RobotParams
from walkassist_ros.control.terrain import FlatGround, SigmoidSlope, Terrain

ROBOT = RobotParams()
R, B = ROBOT.wheel_radius, ROBOT.half_track
DT = 0.005  # s, 200 Hz samples
RES = 2.0 * math.pi / 4096  # rad, one count
PARAMS = OdometryParams(R, B, resolution=RES)
EXACT = replace(PARAMS, resolution=0.0)  # positions known exactly: the pose follows them alone


@dataclass
class Walk:
    """A true walk sampled every DT: times [s], poses (x, y, theta) [m, rad], wheel angles and speeds [rad(/s)]."""

    t: np.ndarray
    pose: np.ndarray
    phi: np.ndarray
    w: np.ndarray
    omega: np.ndarray


def true_walk(v: Callable[[float], float], omega: Callable[[float], float], duration: float,
              terrain: Terrain | None = None, *, theta0: float = math.pi / 2, half_track: float = B,
              substeps: int = 20) -> Walk:
    """Integrate the walk in ``substeps`` per sample (midpoint rule); the wheels of a track ``half_track`` [m]."""
    terrain = terrain or FlatGround()
    n = round(duration / DT)
    x, y, th, s = 0.0, 0.0, theta0, 0.0
    ts, poses, phis, ws, oms = [], [], [], [], []
    h = DT / substeps
    for k in range(n + 1):
        t = k * DT
        vk, wk = v(t), omega(t)
        ts.append(t)
        poses.append((x, y, th))
        phis.append(((s + half_track * (th - theta0)) / R, (s - half_track * (th - theta0)) / R))
        ws.append(((vk + half_track * wk) / R, (vk - half_track * wk) / R))
        oms.append(wk)
        for _ in range(substeps):  # the speeds of sample k hold over the interval after it
            th_m = th + 0.5 * wk * h
            c0 = 1.0 / math.sqrt(1.0 + terrain.eval_scalar(y)[1] ** 2)
            y_m = y + 0.5 * vk * h * math.sin(th_m) * c0
            c = 1.0 / math.sqrt(1.0 + terrain.eval_scalar(y_m)[1] ** 2)
            x += vk * h * math.cos(th_m)
            y += vk * h * math.sin(th_m) * c
            th += wk * h
            s += vk * h
    return Walk(np.array(ts), np.array(poses), np.array(phis), np.array(ws), np.array(oms))


def feed(walk: Walk, params: OdometryParams = PARAMS, terrain: Terrain | None = None, *, counts: int = 0,
         positions: bool = True, gyro: np.ndarray | None = None, every: int = 1,
         wrap: bool = False, exact_speeds: bool = False) -> WheelGyroOdometry:
    """Run the odometry over the walk: every ``every``-th sample, positions rounded to ``counts`` per rev (0: exact).

    The wheel speeds are what the positions say over the last DT (count differences, as a drive
    measures them); ``gyro``: yaw-rate samples [rad/s] at every DT, added before each wheel sample.
    """
    terrain = terrain or FlatGround()
    x0, y0, th0 = walk.pose[0]
    odo = WheelGyroOdometry(params, terrain, x0, y0, th0)
    phi = walk.phi if not counts else np.floor(walk.phi / (2 * math.pi) * counts) * (2 * math.pi / counts)
    speed = np.vstack([walk.w[:1], np.diff(phi, axis=0) / DT]) if counts and not exact_speeds else walk.w
    for k in range(len(walk.t)):
        if gyro is not None:
            odo.add_gyro(walk.t[k], float(gyro[k]))
        if k % every:
            continue
        p = phi[k]
        if wrap:
            p = (p + math.pi) % (2 * math.pi) - math.pi
        odo.update(walk.t[k], tuple(p) if positions else None, tuple(speed[k]))
    return odo


def end_error(odo: WheelGyroOdometry, walk: Walk, k: int = -1) -> tuple[float, float]:
    """(position error [m], heading error [rad]) of the odometry against the walk's sample k."""
    x, y, th = walk.pose[k]
    return math.hypot(odo.x - x, odo.y - y), math.remainder(odo.theta - th, 2 * math.pi)


def s_path(t: float) -> float:
    """Turn rate [rad/s] of an S: left, straight, right, straight."""
    return 0.3 if t < 3.0 else 0.0 if t < 6.0 else -0.3 if t < 9.0 else 0.0


def quarter_turn(t: float) -> float:
    """Turn rate [rad/s] of a quarter turn left (pi/2 in 5.24 s) in the middle of a walk."""
    return 0.3 if 2.0 <= t < 2.0 + (math.pi / 2) / 0.3 else 0.0


def walking(t: float) -> float:
    """Speed [m/s]: 0.3 m/s."""
    return 0.3


# -- analytic paths ---------------------------------------------------------------------------------

def test_straight_uphill_follows_the_surface() -> None:
    """Straight up the sigmoid slope, equal wheel turns: y advances by the surface length times cos(alpha)."""
    terrain = SigmoidSlope()
    walk = true_walk(walking, lambda t: 0.0, 20.0, terrain)
    odo = feed(walk, terrain=terrain)
    pos, head = end_error(odo, walk)
    assert walk.pose[-1, 1] < 0.3 * 20.0 - 0.01  # the slope shortens the horizontal distance measurably
    assert pos < 1e-6 and abs(head) < 1e-12
    assert odo.z == pytest.approx(terrain.eval_scalar(walk.pose[-1, 1])[0], abs=1e-6)
    assert odo.distance == pytest.approx(6.0, abs=1e-9)


def test_a_full_circle_closes() -> None:
    """Constant wheel speeds that differ: a circle of radius v / omega, back at the start after 2 pi / omega."""
    omega = 2 * math.pi / 20.0  # a circle in 20 s, radius 0.95 m
    walk = true_walk(walking, lambda t: omega, 20.0)
    odo = feed(walk)
    pos, head = end_error(odo, walk)
    assert pos < 1e-6 and abs(head) < 1e-9
    assert math.hypot(odo.x - walk.pose[0, 0], odo.y - walk.pose[0, 1]) < 1e-6  # the circle closed
    assert abs(math.remainder(odo.theta - walk.pose[0, 2], 2 * math.pi)) < 1e-9


def test_turning_in_place_keeps_the_position() -> None:
    """Opposite wheel turns: theta changes by r dphi / b, x and y stay."""
    odo = WheelGyroOdometry(PARAMS, FlatGround(), 1.0, 2.0, 0.0)
    for k in range(101):
        phi = 0.01 * k
        odo.update(k * DT, (phi, -phi), (2.0, -2.0))
    assert (odo.x, odo.y) == (1.0, 2.0)
    assert odo.theta == pytest.approx(R * 1.0 / B, abs=1e-12)


# -- encoder positions, the cause of the CAN path's extra error ------------------------------------

@pytest.mark.parametrize('seed', range(5))
def test_rounded_counts_do_not_add_up_on_random_paths(seed: int) -> None:
    """Random walks, 4096-count wheels read every other count-difference window (CAN frames at 100 Hz).

    From the positions the pose is as good as one count; from the speeds (the old dead
    reckoning) each frame's speed error adds up.
    """
    rng = np.random.default_rng(seed)
    knots = rng.uniform(-0.4, 0.4, 12)
    speeds = rng.uniform(0.15, 0.45, 12)

    def omega(t: float) -> float:
        return float(np.interp(t, np.linspace(0, 30, 12), knots))

    def v(t: float) -> float:
        return float(np.interp(t, np.linspace(0, 30, 12), speeds))

    walk = true_walk(v, omega, 30.0)
    pos_p, head_p = end_error(feed(walk, counts=4096, every=2), walk)
    pos_v, head_v = end_error(feed(walk, counts=4096, every=2, positions=False), walk)
    assert pos_p < 3e-4 and abs(head_p) < 5e-4
    assert abs(head_v) > 4 * abs(head_p) or pos_v > 4 * pos_p  # the speeds' random walk


def test_good_speeds_see_within_a_count() -> None:
    """Rounded counts with exact speeds: the sub-count estimate follows the speeds, far below a count's jitter."""
    walk = true_walk(walking, lambda t: 0.1, 20.0)
    odo = WheelGyroOdometry(PARAMS, FlatGround(), *walk.pose[0])
    counts_only = WheelGyroOdometry(replace(PARAMS, resolution=0.0), FlatGround(), *walk.pose[0])
    phi = np.floor(walk.phi / RES) * RES
    worst, worst_counts = 0.0, 0.0
    for k in range(len(walk.t)):
        odo.update(walk.t[k], tuple(phi[k]), tuple(walk.w[k]))
        counts_only.update(walk.t[k], tuple(phi[k]), tuple(walk.w[k]))
        worst = max(worst, abs(end_error(odo, walk, k)[1]))
        worst_counts = max(worst_counts, abs(end_error(counts_only, walk, k)[1]))
    assert worst_counts > 1e-4  # a count of one wheel is 1.6e-4 rad of heading
    assert worst < 0.1 * worst_counts


def test_wrapped_positions_give_the_same_pose() -> None:
    """A source that wraps its wheel angles into [-pi, pi) gives the pose of the unwrapped positions."""
    walk = true_walk(walking, s_path, 12.0)
    a, b = feed(walk, counts=4096), feed(walk, counts=4096, wrap=True)
    assert (a.x, a.y, a.theta) == pytest.approx((b.x, b.y, b.theta), abs=1e-9)
    assert a.jumps == b.jumps == 0


def test_a_position_jump_is_bridged_by_the_speeds() -> None:
    """An encoder re-based by 3 rad: that interval comes from the speeds, the pose stays right, the jump counted."""
    walk = true_walk(walking, s_path, 12.0)
    walk.phi[500:, 0] += 3.0
    odo = feed(walk, EXACT)
    pos, head = end_error(odo, walk)
    assert odo.jumps == 1 and odo.speed_intervals == 1
    assert pos < 1e-4 and abs(head) < 1e-4


def test_late_stamps_do_not_make_positions_jumps() -> None:
    """Frames that waited in a queue and came in a burst (receive stamps 0.5 ms apart): the positions still count.

    Found on wall-clock runs through the CAN nodes (a loaded machine): refused as jumps, the
    positions were replaced by the speeds over the stamps' interval, and each such sample lost
    most of a frame's motion for good (odometry errors of 5-130 mm).
    """
    walk = true_walk(walking, s_path, 12.0)
    stamps = walk.t.copy()
    for k in range(100, len(stamps) - 20, 100):  # every 0.5 s, five 10 ms frames delivered at once
        stamps[k:k + 10:2] = walk.t[k + 8] + 0.0005 * np.arange(5)
    late = WheelGyroOdometry(EXACT, FlatGround(), *walk.pose[0])
    strict = WheelGyroOdometry(replace(EXACT, stamp_slack=0.0), FlatGround(), *walk.pose[0])
    for k in range(0, len(walk.t), 2):
        for odo in (late, strict):
            odo.update(stamps[k], tuple(walk.phi[k]), tuple(walk.w[k]))
    pos, head = end_error(late, walk)
    pos_strict, _ = end_error(strict, walk)
    assert late.jumps == 0 and pos < 1e-5 and abs(head) < 1e-9
    assert strict.jumps > 0 and pos_strict > 0.01


def test_missing_or_non_finite_positions_use_the_speeds() -> None:
    """No positions (or NaN ones): the speeds' trapezoid, exact for speeds that hold."""
    walk = true_walk(walking, lambda t: 0.2, 5.0)
    odo = feed(walk, positions=False)
    pos, head = end_error(odo, walk)
    assert pos < 1e-6 and abs(head) < 1e-9 and odo.speed_intervals == len(walk.t) - 1
    odo = WheelGyroOdometry(PARAMS, FlatGround())
    odo.update(0.0, (0.0, 0.0), (1.0, 1.0))
    odo.update(DT, (math.nan, 0.0), (1.0, 1.0))
    assert odo.speed_intervals == 1 and odo.x == pytest.approx(R * DT, rel=1e-12)


def test_positions_after_a_long_gap() -> None:
    """After a gap beyond max_gap the positions count if a wheel could turn that far, else the gap is skipped."""
    odo = WheelGyroOdometry(PARAMS, FlatGround(), 0.0, 0.0, 0.0)
    odo.update(0.0, (0.0, 0.0), (0.0, 0.0))
    assert odo.update(2.0, (10.0, 10.0), (0.0, 0.0))  # 5 rad/s over 2 s, the speeds at both ends 0
    assert odo.x == pytest.approx(10.0 * R)
    assert not odo.update(4.0, (500.0, 10.0), (0.0, 0.0))  # 245 rad/s: not a wheel
    assert odo.jumps == 1 and odo.x == pytest.approx(10.0 * R)


# -- the gyro ---------------------------------------------------------------------------------------

def test_a_wrong_track_is_corrected_by_the_gyro_and_reported() -> None:
    """Half track 3 % off (the wheels over-read every turn): with the gyro the heading error is a quarter or less."""
    walk = true_walk(walking, quarter_turn, 12.0, half_track=1.03 * B)
    wheels = feed(walk, counts=4096)
    fused = feed(walk, counts=4096, gyro=walk.omega)
    _, head_w = end_error(wheels, walk)
    pos_g, head_g = end_error(fused, walk)
    assert abs(head_w) == pytest.approx(0.03 * math.pi / 2, rel=0.05)
    assert abs(head_g) <= 0.25 * abs(head_w)
    assert abs(head_g) < 2e-3 and pos_g < 0.01
    # the disagreement: during the turn the wheels read 3 % more than the gyro
    mid = WheelGyroOdometry(PARAMS, FlatGround(), *walk.pose[0])
    k_turn = round(6.0 / DT)
    for k in range(k_turn + 1):
        mid.add_gyro(walk.t[k], float(walk.omega[k]))
        mid.update(walk.t[k], tuple(walk.phi[k]), tuple(walk.w[k]))
    d = mid.disagreement()
    assert d.gyro and d.ratio == pytest.approx(1.03, abs=0.005)
    assert d.rate == pytest.approx(0.03 * 0.3, rel=0.1)
    assert wheels.disagreement().gyro is False


def test_a_gyro_sample_after_its_wheel_sample_changes_nothing_in_the_end() -> None:
    """The yaw rate of t_k arriving after the wheel state of t_k: the gyro's integral telescopes."""
    walk = true_walk(walking, s_path, 12.0, half_track=1.03 * B)
    in_order = feed(walk, gyro=walk.omega)
    late = WheelGyroOdometry(PARAMS, FlatGround(), *walk.pose[0])
    late.add_gyro(walk.t[0], float(walk.omega[0]))
    for k in range(len(walk.t)):
        late.update(walk.t[k], tuple(walk.phi[k]), tuple(walk.w[k]))
        if k + 1 < len(walk.t):
            late.add_gyro(walk.t[k + 1], float(walk.omega[k + 1]))
    assert late.theta == pytest.approx(in_order.theta, abs=1e-5)
    assert math.hypot(late.x - in_order.x, late.y - in_order.y) < 1e-4


def test_a_stale_gyro_leaves_the_wheels_alone() -> None:
    """Gyro samples that stop: from max_age on, K = 1 and the disagreement says no gyro."""
    walk = true_walk(walking, s_path, 4.0)
    gyro = walk.omega.copy()
    odo = WheelGyroOdometry(EXACT, FlatGround(), *walk.pose[0])
    for k in range(len(walk.t)):
        if walk.t[k] < 2.0:
            odo.add_gyro(walk.t[k], float(gyro[k]))
        odo.update(walk.t[k], tuple(walk.phi[k]), tuple(walk.w[k]))
        if walk.t[k] < 2.0 - 1e-9 and k > 0:
            assert odo.gain < 0.1
    assert odo.gain == 1.0 and not odo.disagreement().gyro
    pos, head = end_error(odo, walk)
    assert pos < 1e-5 and abs(head) < 1e-5


def test_a_standstill_calibrates_the_gyro_bias() -> None:
    """Standing 10 s with a gyro biased by 0.01 rad/s: the bias is learnt, the heading stays; walking on, it holds."""
    rng = np.random.default_rng(7)
    noise = 0.005  # rad/s per sample: 3.5e-4 rad/s/sqrt(Hz) at 200 Hz
    params = replace(PARAMS, gyro_noise=noise * math.sqrt(DT), gyro_bias_stddev=0.02)
    walk = true_walk(lambda t: 0.0 if t < 10.0 else 0.3, lambda t: 0.0, 20.0)
    gyro = walk.omega + 0.01 + rng.normal(0.0, noise, len(walk.t))
    odo = WheelGyroOdometry(params, FlatGround(), *walk.pose[0])
    never = WheelGyroOdometry(params, FlatGround(), *walk.pose[0])  # the same gyro, no standstill seen
    k10 = round(10.0 / DT)
    for k in range(len(walk.t)):
        odo.add_gyro(walk.t[k], float(gyro[k]))
        odo.update(walk.t[k], tuple(walk.phi[k]), tuple(walk.w[k]))
        if k == k10 - 1:  # the last standing sample (the speeds of k10 already walk)
            d = odo.disagreement()
            assert d.bias == pytest.approx(0.01, abs=3 * d.bias_stddev) and d.bias_stddev < 5e-4
            # the heading moved only before the stillness counted as a standstill (standstill_time)
            assert odo.theta == pytest.approx(walk.pose[k, 2], abs=0.01 * params.standstill_time)
            assert odo.zupt_refused == 0
        if k >= k10:
            never.add_gyro(walk.t[k], float(gyro[k]))
            never.update(walk.t[k], tuple(walk.phi[k]), tuple(walk.w[k]))
    _, head = end_error(odo, walk)
    _, head_never = end_error(never, walk)
    assert abs(head) < 5e-3 and abs(head_never) > 0.05  # 0.01 rad/s over 10 s uncorrected
    # and the covariance knew: each error within 3 sigma of its own estimate
    assert abs(head) < 3 * math.sqrt(odo.P[2, 2]) and abs(head_never) < 3 * math.sqrt(never.P[2, 2])


def test_a_moment_of_stillness_is_no_standstill() -> None:
    """Wheels that read still for less than standstill_time (a crawl below a count per sample) teach no bias."""
    params = replace(PARAMS, gyro_bias_stddev=0.02)
    odo = WheelGyroOdometry(params, FlatGround())
    for k in range(200):  # walking, then 0.2 s of counts that stand while the gyro reads a slow turn
        t = k * DT
        phi = 0.01 * min(k, 160)
        w = 2.0 if k < 160 else 0.0
        odo.add_gyro(t, 0.0 if k < 160 else 0.02)
        odo.update(t, (phi, phi), (w, w))
    assert odo.bias == 0.0
    for k in range(200, 300):  # standing on: now it is a standstill, and the gyro's 0.02 rad/s is its bias
        odo.add_gyro(k * DT, 0.02)
        odo.update(k * DT, (1.6, 1.6), (0.0, 0.0))
    assert odo.bias > 0.005


def test_twist_from_the_drives_and_the_gyro() -> None:
    """The speed from the wheels; omega leans on a good gyro when it is there, and its variance shrinks."""
    odo = WheelGyroOdometry(replace(PARAMS, gyro_noise=1e-5, gyro_bias_stddev=1e-4), FlatGround())
    odo.update(0.0, (0.0, 0.0), (5.0, 5.0))
    assert odo.v == pytest.approx(5.0 * R) and odo.omega == 0.0
    var_wheels = odo.twist_variances(0.005)[1]
    odo.add_gyro(DT, 0.2)
    odo.update(DT, (0.025, 0.025), (5.0, 5.0))
    assert odo.omega == pytest.approx(0.2, rel=0.02)
    var_v, var_w = odo.twist_variances(0.005)
    assert var_v == pytest.approx(0.005 ** 2) and var_w < 0.1 * var_wheels
    default = WheelGyroOdometry(PARAMS, FlatGround())  # a noisier gyro (5e-4 rad/s/sqrt(Hz)): in between
    default.update(0.0, (0.0, 0.0), (5.0, 5.0))
    default.add_gyro(DT, 0.2)
    default.update(DT, (0.025, 0.025), (5.0, 5.0))
    assert 0.0 < default.omega < 0.2 and var_w < default.twist_variances(0.005)[1] < var_wheels


# -- the covariance ----------------------------------------------------------------------------------

@pytest.mark.parametrize('terrain', [FlatGround(), SigmoidSlope(steepness=3.0)], ids=['flat', 'slope'])
def test_jacobians_match_finite_differences(terrain: Terrain) -> None:
    """F and G of motion() against central differences, over random states and increments."""
    rng = np.random.default_rng(3)
    for _ in range(25):
        state = np.array([rng.uniform(-1, 1), rng.uniform(2.0, 4.0), rng.uniform(-3, 3), rng.uniform(-0.01, 0.01)])
        ds, dth_w, g_inc = rng.uniform(-0.05, 0.05), rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02)
        dt, gain = 0.01, rng.uniform(0.0, 1.0)
        _, f, gm = motion(state, ds, dth_w, g_inc, dt, gain, terrain)
        eps = 1e-6
        num_f = np.zeros((4, 4))
        for j in range(4):
            d = np.zeros(4)
            d[j] = eps
            hi, lo = motion(state + d, ds, dth_w, g_inc, dt, gain, terrain)[0], motion(
                state - d, ds, dth_w, g_inc, dt, gain, terrain)[0]
            num_f[:, j] = (np.array(hi) - np.array(lo)) / (2 * eps)
        assert f == pytest.approx(num_f, abs=1e-7)
        # G: a noise n_s on ds, and n_th on the fused increment (both sensors' increments by the same amount)
        hi = motion(state, ds + eps, dth_w, g_inc, dt, gain, terrain)[0]
        lo = motion(state, ds - eps, dth_w, g_inc, dt, gain, terrain)[0]
        assert gm[:, 0] == pytest.approx((np.array(hi) - np.array(lo)) / (2 * eps), abs=1e-7)
        hi = motion(state, ds, dth_w + eps, g_inc + eps, dt, gain, terrain)[0]
        lo = motion(state, ds, dth_w - eps, g_inc - eps, dt, gain, terrain)[0]
        assert gm[:, 1] == pytest.approx((np.array(hi) - np.array(lo)) / (2 * eps), abs=1e-7)


def _noisy_walk(rng: np.random.Generator, params: OdometryParams, *, gyro: bool,
                duration: float = 5.0) -> tuple[WheelGyroOdometry, np.ndarray]:
    """A walk whose wheels and gyro err exactly as the odometry's noise model says; (odometry, error x, y, theta)."""
    n = round(duration / DT)
    x, y, th = 0.0, 0.0, 0.3
    phi = np.zeros(2)
    odo = WheelGyroOdometry(params, FlatGround(), x, y, th)
    bias = rng.normal(0.0, params.gyro_bias_stddev)
    v, om = 0.3, 0.25
    odo.add_gyro(0.0, om + bias + rng.normal(0.0, params.gyro_noise / math.sqrt(DT)))
    odo.update(0.0, tuple(phi), ((v + B * om) / R, (v - B * om) / R))
    for k in range(1, n + 1):
        ds_true, dth_true = v * DT, om * DT
        th_m = th + 0.5 * dth_true
        x += ds_true * math.cos(th_m)
        y += ds_true * math.sin(th_m)
        th += dth_true
        ds = ds_true + rng.normal(0.0, params.position_noise * math.sqrt(abs(ds_true)))
        dthw = dth_true + rng.normal(0.0, math.hypot(params.heading_noise * math.sqrt(abs(ds_true)),
                                                     params.track_stddev * dth_true))
        phi += np.array([ds + B * dthw, ds - B * dthw]) / R
        if gyro:
            odo.add_gyro(k * DT, om + bias + rng.normal(0.0, params.gyro_noise / math.sqrt(DT)))
        odo.update(k * DT, tuple(phi), ((v + B * om) / R, (v - B * om) / R))
    return odo, np.array([odo.x - x, odo.y - y, math.remainder(odo.theta - th, 2 * math.pi)])


@pytest.mark.parametrize('gyro', [False, True], ids=['wheels', 'wheels+gyro'])
def test_the_covariance_is_honest_on_random_walks(gyro: bool) -> None:
    """Monte Carlo: the mean normalised error e^T P^-1 e of (x, y, theta) is 3 (chi-square, 3 dof)."""
    rng = np.random.default_rng(11)
    params = replace(PARAMS, resolution=0.0, position_noise=0.02, heading_noise=0.03, track_stddev=0.05,
                     gyro_noise=2e-3, gyro_bias_stddev=2e-3, gyro_bias_walk=0.0)
    nees = []
    for _ in range(120):
        odo, err = _noisy_walk(rng, params, gyro=gyro)
        nees.append(float(err @ np.linalg.solve(odo.pose_covariance(), err)))
    mean = float(np.mean(nees))
    print(f'mean NEES ({"gyro" if gyro else "wheels"}): {mean:.3f} over {len(nees)} walks')
    assert 3.0 - 0.7 < mean < 3.0 + 0.7  # 3 sigma of the mean of 120 chi-square(3) draws is 0.67


def test_the_covariance_grows_with_distance_and_with_disagreement() -> None:
    """Heading and position variances grow as the walker walks, faster while wheels and gyro disagree."""
    walk = true_walk(walking, s_path, 12.0)
    agree = feed(walk, gyro=walk.omega)
    off = feed(true_walk(walking, s_path, 12.0, half_track=1.1 * B), gyro=walk.omega)  # 10 %: 0.03 rad/s
    short = feed(true_walk(walking, s_path, 6.0), gyro=walk.omega[: round(6.0 / DT) + 1])
    assert short.P[0, 0] + short.P[1, 1] < agree.P[0, 0] + agree.P[1, 1]
    assert short.P[2, 2] < agree.P[2, 2] < off.P[2, 2]


# -- bad input ---------------------------------------------------------------------------------------

def test_bad_parameters_and_poses_are_refused() -> None:
    """Non-positive geometry, negative noise, bad counts, a non-finite pose: ParameterError naming it."""
    with pytest.raises(ParameterError, match='wheel_radius'):
        OdometryParams(-1.0, B)
    with pytest.raises(ParameterError, match='gyro_noise'):
        OdometryParams(R, B, gyro_noise=math.nan)
    with pytest.raises(ParameterError, match='counts per revolution'):
        counts_resolution(-4096)
    assert counts_resolution(0) == 0.0 and counts_resolution(4096) == pytest.approx(RES)
    with pytest.raises(ParameterError, match='finite'):
        WheelGyroOdometry(PARAMS, FlatGround(), math.inf, 0.0, 0.0)
    odo = WheelGyroOdometry(PARAMS, FlatGround())
    with pytest.raises(ParameterError, match='finite'):
        odo.reset_pose(0.0, math.nan, 0.0)


def test_reset_pose_keeps_the_wheels_and_the_bias() -> None:
    """reset_pose: the new pose exactly, distance and pose covariance zero, the next increment from the same counts."""
    walk = true_walk(walking, s_path, 4.0)
    odo = feed(walk, gyro=walk.omega)
    bias_var = odo.P[3, 3]
    odo.reset_pose(5.0, 5.0, 0.0)
    assert (odo.x, odo.y, odo.theta, odo.distance) == (5.0, 5.0, 0.0, 0.0)
    assert not odo.pose_covariance().any() and odo.P[3, 3] == bias_var
    odo.update(walk.t[-1] + DT, tuple(walk.phi[-1] + 0.01), tuple(walk.w[-1]))
    assert odo.x == pytest.approx(5.0 + 0.01 * R, abs=1e-4)


# -- O12: the uncertainty of r and b ------------------------------------------------------------------------

def _straight(odo: WheelGyroOdometry, speed: float, duration: float, *, gyro: bool = False) -> None:
    w = speed / R
    for k in range(round(duration / DT) + 1):
        t = k * DT
        if gyro:
            odo.add_gyro(t, 0.0)
        odo.update(t, (w * t, w * t), (w, w))


@pytest.mark.parametrize('gyro', [False, True])
def test_radius_uncertainty_grows_with_the_distance(gyro: bool) -> None:
    """(O12): along a straight run of s metres the 1-sigma is sqrt(sigma_p^2 s + (sigma_r s / r)^2)."""
    sigma_r = 0.002
    params = replace(EXACT, wheel_radius_stddev=sigma_r, use_gyro=gyro)
    odo = WheelGyroOdometry(params, FlatGround(), 0.0, 0.0, 0.0)
    _straight(odo, 0.3, 10.0, gyro=gyro)
    s = odo.distance
    assert s == pytest.approx(3.0)
    predicted = math.sqrt(params.position_noise ** 2 * s + (sigma_r * s / R) ** 2)
    assert math.sqrt(odo.P[0, 0]) == pytest.approx(predicted, rel=1e-9)
    plain = WheelGyroOdometry(replace(params, wheel_radius_stddev=0.0), FlatGround(), 0.0, 0.0, 0.0)
    _straight(plain, 0.3, 10.0, gyro=gyro)
    assert plain.P.shape == (4, 4) and odo.P.shape == (6, 6)
    assert math.sqrt(plain.P[0, 0]) == pytest.approx(params.position_noise * math.sqrt(s), rel=1e-9)


def test_track_uncertainty_grows_with_the_turn() -> None:
    """(O12): wheels alone, a turn on the spot of dtheta has heading 1-sigma |dtheta| sigma_b / b."""
    sigma_b = 0.01
    params = replace(EXACT, half_track_stddev=sigma_b, use_gyro=False, heading_noise=0.0, track_stddev=0.0)
    odo = WheelGyroOdometry(params, FlatGround(), 0.0, 0.0, 0.0)
    rate = 0.5  # rad/s
    w = rate * B / R
    for k in range(round(2.0 * math.pi / rate / DT) + 1):
        t = k * DT
        odo.update(t, (w * t, -w * t), (w, -w))
    turned = rate * round(2.0 * math.pi / rate / DT) * DT
    assert math.sqrt(odo.P[2, 2]) == pytest.approx(turned * sigma_b / B, rel=1e-9)


def test_parameter_uncertainty_survives_a_pose_reset_and_follows_configure() -> None:
    """reset_pose keeps the variances of r and b; configure with new ones restarts their block."""
    params = replace(EXACT, wheel_radius_stddev=0.001, half_track_stddev=0.002)
    odo = WheelGyroOdometry(params, FlatGround(), 0.0, 0.0, 0.0)
    _straight(odo, 0.3, 2.0)
    odo.reset_pose(0.0, 0.0, 0.0)
    assert not odo.pose_covariance().any()
    assert odo.P[4, 4] == pytest.approx(1e-6) and odo.P[5, 5] == pytest.approx(4e-6)
    odo.configure(replace(params, wheel_radius_stddev=0.0, half_track_stddev=0.0))
    assert odo.P.shape == (4, 4)
    odo.configure(replace(params, wheel_radius_stddev=0.003))
    assert odo.P.shape == (6, 6) and odo.P[4, 4] == pytest.approx(9e-6)


def test_a_wrong_radius_lies_within_three_sigma_of_its_uncertainty() -> None:
    """A radius 5 % off, told as sigma_r = 2 % of r: the true error is within 3 sigma; told nothing: far beyond."""
    true_r = 1.05 * R
    for sigma_r, inside in ((0.02 * R, True), (0.0, False)):
        odo = WheelGyroOdometry(replace(EXACT, wheel_radius_stddev=sigma_r), FlatGround(), 0.0, 0.0, 0.0)
        w = 0.3 / true_r
        for k in range(round(30.0 / DT) + 1):
            t = k * DT
            odo.update(t, (w * t, w * t), (w, w))
        error = 0.3 * 30.0 - odo.x  # the wheels under-read a larger wheel's distance
        assert error > 0.4
        assert (error <= 3.0 * math.sqrt(odo.P[0, 0])) is inside


def test_new_parameters_reach_the_per_sample_constants() -> None:
    """Parameters set by configure (or assigned) give the same walk, bit for bit, as an odometry built with them."""
    walk = true_walk(walking, s_path, 4.0, SigmoidSlope())
    gyro = walk.omega + 2e-4
    changed = replace(PARAMS, heading_noise=0.05, position_noise=0.03, gyro_noise=2e-3, gyro_bias_walk=1e-4,
                      turn_rate_stddev=0.05, resolution=4 * RES)
    built = feed(walk, changed, SigmoidSlope(), counts=1024, gyro=gyro)
    for how in ('configure', 'assign'):
        x0, y0, th0 = walk.pose[0]
        odo = WheelGyroOdometry(PARAMS, SigmoidSlope(), x0, y0, th0)
        if how == 'configure':
            odo.configure(changed)
        else:
            odo.params = changed
        phi = np.floor(walk.phi / (2 * math.pi) * 1024) * (2 * math.pi / 1024)
        speed = np.vstack([walk.w[:1], np.diff(phi, axis=0) / DT])
        for k in range(len(walk.t)):
            odo.add_gyro(walk.t[k], float(gyro[k]))
            odo.update(walk.t[k], tuple(phi[k]), tuple(speed[k]))
        assert (odo.x, odo.y, odo.theta, odo.omega) == (built.x, built.y, built.theta, built.omega), how
        assert np.array_equal(odo.P, built.P), how


def _plain_product(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    """The matrix product a b in floats, each sum from k = 0 up (no fused multiply-add)."""
    out = []
    for row in a:
        line = []
        for j in range(len(b[0])):
            acc = 0.0
            for k, a_k in enumerate(row):
                acc = acc + a_k * b[k][j]
            line.append(acc)
        out.append(line)
    return out


@pytest.mark.parametrize('seed', range(3))
def test_the_covariance_in_floats_is_the_matrix_product(seed: int) -> None:
    """(O8) on P's upper triangle: F P F^T + G N G^T of a plain product bit for bit, numpy's to its rounding."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        f02, f12, f23, g00, g10 = rng.normal(0.0, 1.0, 5)
        f11 = 1.0 + rng.normal(0.0, 0.01)
        v_s, v_th, walk = rng.uniform(0.0, 1e-4, 3)
        root = rng.normal(0.0, 1.0, (4, 4))
        p = root @ root.T  # symmetric, positive definite
        f = np.array(((1.0, 0.0, f02, 0.5 * f23 * f02), (0.0, f11, f12, 0.5 * f23 * f12),
                      (0.0, 0.0, 1.0, f23), (0.0, 0.0, 0.0, 1.0)))
        gm = np.array(((g00, 0.5 * f02), (g10, 0.5 * f12), (0.0, 1.0), (0.0, 0.0)))
        upper = (p[0, 0], p[0, 1], p[0, 2], p[0, 3], p[1, 1], p[1, 2], p[1, 3], p[2, 2], p[2, 3], p[3, 3])
        got = _propagated(tuple(map(float, upper)), f02, f12, f23, f11, g00, g10, v_s, v_th, walk)
        fl, pl, gl = f.tolist(), p.tolist(), (gm * np.array((v_s, v_th))).tolist()
        m = _plain_product(_plain_product(fl, pl), f.T.tolist())
        q = _plain_product(gl, gm.T.tolist())
        plain = [m[i][j] + q[i][j] for i in range(4) for j in range(i, 4)]
        plain[-1] += walk
        assert list(got) == plain
        expected = f @ p @ f.T + (gm * np.array((v_s, v_th))) @ gm.T
        expected[3, 3] += walk
        scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))[np.triu_indices(4)]
        assert np.all(np.abs(np.array(got) - expected[np.triu_indices(4)]) <= 1e-14 * scale)


def test_the_float_and_the_array_covariance_agree() -> None:
    """The 4x4 P in floats and the 6x6 array path with P_ee = 0 (sigma_b^2 underflows): the same to rounding."""
    rng = np.random.default_rng(3)
    noise = 0.005
    params = replace(PARAMS, gyro_noise=noise * math.sqrt(DT), gyro_bias_stddev=0.02)
    walk = true_walk(lambda t: 0.0 if t < 3.0 else 0.3, lambda t: 0.0 if t < 3.0 else s_path(t - 3.0), 15.0,
                     SigmoidSlope())
    gyro = walk.omega + 0.01 + rng.normal(0.0, noise, len(walk.t))
    floats = feed(walk, params, SigmoidSlope(), counts=4096, gyro=gyro)
    arrays = feed(walk, replace(params, half_track_stddev=1e-300), SigmoidSlope(), counts=4096, gyro=gyro)
    assert floats.P.shape == (4, 4) and arrays.P.shape == (6, 6) and not arrays.P[4:].any()
    p, q = floats.P, arrays.P[:4, :4]
    assert np.array_equal(p, p.T)  # symmetric by construction
    assert np.all(np.abs(p - q) <= 1e-12 * np.sqrt(np.outer(np.diag(q), np.diag(q))))
    assert floats.P[3, 3] < 1e-6  # the standstill taught the bias (O9)
    assert (floats.x, floats.y, floats.theta) == pytest.approx((arrays.x, arrays.y, arrays.theta), abs=1e-12)
    assert np.array_equal(floats.pose_covariance(), floats.P[:3, :3])
    for odo in (floats, arrays):  # the upper triangle as floats: the same numbers, bit for bit
        c = odo.pose_covariance()
        upper = odo.pose_covariance_upper()
        assert np.array([c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2]]).tobytes() == np.array(upper).tobytes()
        assert all(type(v) is float for v in upper)


def test_the_covariance_is_read_only() -> None:
    """P is a new array at each read, read-only: writing to it raises, and the estimator's P stays."""
    for params in (PARAMS, replace(PARAMS, wheel_radius_stddev=1e-3)):
        odo = WheelGyroOdometry(params, FlatGround())
        p = odo.P
        with pytest.raises(ValueError, match='read-only'):
            p[0, 0] = 1.0
        assert odo.P is not p and odo.P[0, 0] == 0.0 and odo.P[3, 3] == params.gyro_bias_stddev ** 2
