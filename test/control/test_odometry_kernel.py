"""Tests of the compiled odometry sample (control/odometry_kernel.py): the Python path's state, bit for bit.

Two odometries get the same calls, one through the compiled sample, one through the Python path
(odometry_kernel.compiled set to None around its calls); after every wheel sample every attribute
of the two (the pose, the 10 floats of P, the window, the sub-count estimates, the counters, ...)
must be the same floats, bit for bit. The walks: random speeds and turns on sigmoid slopes,
encoder counts, positions wrapped at 2 pi, jumps and missing positions, standstills (the
zero-velocity update of (O9)), a biased noisy gyro with gaps, stamp jitter, a long gap, repeated
stamps, and parameters, terrain and pose changed on the way.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest

from walkassist_ros.control import odometry_kernel
from walkassist_ros.control.odometry import OdometryParams, WheelGyroOdometry
from walkassist_ros.control.params import RobotParams
from walkassist_ros.control.terrain import FlatGround, SigmoidSlope, Terrain

pytestmark = pytest.mark.skipif(not odometry_kernel.AVAILABLE, reason='numba is not installed: the Python path runs')

ROBOT = RobotParams()
R, B = ROBOT.wheel_radius, ROBOT.half_track
DT = 0.005  # s, 200 Hz
PARAMS = OdometryParams(R, B, resolution=2.0 * math.pi / 4096, standstill_speed=0.005 / R)


@pytest.fixture(autouse=True)
def _compiled() -> None:
    odometry_kernel.prepare()
    assert odometry_kernel.ready()


@contextmanager
def python_path() -> Iterator[None]:
    """The Python path for the calls inside (the compiled sample switched off)."""
    saved = odometry_kernel.compiled
    odometry_kernel.compiled = None
    try:
        yield
    finally:
        odometry_kernel.compiled = saved


def _bits(value: object) -> object:
    """``value`` with every float as its hex (bit for bit: -0.0 and 0.0 differ), containers element by element."""
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else value.hex()
    if isinstance(value, (tuple, list)):
        return type(value).__name__, [_bits(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tobytes()
    return repr(value)


def state(odo: WheelGyroOdometry) -> dict[str, object]:
    """Every attribute of ``odo`` but the compiled sample's constants, the gyro's samples and the terrain's y, z."""
    out = {k: _bits(v) for k, v in vars(odo).items() if not k.startswith('_k_') and k not in ('_gyro', '_terrain_at')}
    gyro = odo._gyro
    out['_gyro'] = (_bits(list(gyro.samples)), _bits(gyro.start), gyro.segment)
    terrain, y, at = odo._terrain_at
    out['_terrain_at'] = (terrain is odo.terrain, _bits(y), _bits(at))
    return out


class Pair:
    """A compiled and a Python odometry fed the same calls; :meth:`update` checks their states after each."""

    def __init__(self, params: OdometryParams, terrain: Terrain, x: float = 0.2, y: float = -1.0,
                 theta: float = 1.4) -> None:
        self.fast = WheelGyroOdometry(params, terrain, x, y, theta)
        with python_path():
            self.slow = WheelGyroOdometry(params, terrain, x, y, theta)
        self.compiled = 0  # samples the compiled sample took
        self.samples = 0

    def gyro(self, t: float, rate: float) -> None:
        self.fast.add_gyro(t, rate)
        with python_path():
            self.slow.add_gyro(t, rate)

    def update(self, t: float, positions: tuple[float, float] | None, speeds: tuple[float, float]) -> None:
        kernel = odometry_kernel.compiled
        assert kernel is not None
        count = [0]

        def counting(*args: object) -> tuple:
            count[0] += 1
            return kernel(*args)

        odometry_kernel.compiled = counting
        try:
            moved = self.fast.update(t, positions, speeds)
        finally:
            odometry_kernel.compiled = kernel
        with python_path():
            assert self.slow.update(t, positions, speeds) == moved
        self.compiled += count[0]
        self.samples += 1
        assert state(self.fast) == state(self.slow), f'sample {self.samples} at t = {t!r}'

    def call(self, name: str, *args: object) -> None:
        getattr(self.fast, name)(*args)
        with python_path():
            getattr(self.slow, name)(*args)
        assert state(self.fast) == state(self.slow)


def random_walk(pair: Pair, rng: np.random.Generator, n: int, *, t0: float = 0.0, counts: int = 4096,
                wrap: bool = False) -> float:
    """Feed ``n`` wheel samples of a random walk: standstills, gyro gaps and glitches, jumps; the last t [s]."""
    phi = rng.uniform(-50.0, 50.0, 2)
    v = om = 0.0
    bias = rng.normal(0.0, 2e-3)
    t = t0
    still = 0
    for k in range(n):
        if still:
            still -= 1
            v = om = 0.0
        elif rng.random() < 0.004:
            still = int(rng.integers(20, 200))  # a standstill: 0.1 to 1 s
        elif rng.random() < 0.05:
            v, om = rng.uniform(-0.3, 1.2), rng.uniform(-1.5, 1.5)
        w_true = np.array([(v + B * om) / R, (v - B * om) / R])
        step = DT * (1.0 + rng.uniform(-0.2, 0.2))
        t += step
        phi += w_true * step
        if rng.random() < 0.01:
            phi += rng.uniform(-3.0, 3.0, 2)  # an encoder that jumped (O2)
        q = np.round(phi * counts / (2.0 * math.pi)) * (2.0 * math.pi / counts) if counts else phi.copy()
        if wrap:
            q = np.mod(q, 2.0 * math.pi)
        speeds = w_true + rng.normal(0.0, 0.02, 2) * (not still)
        gyro_gap = k % 700 > 640  # 0.3 s without the gyro: stale, then a new segment (O4)
        glitch = 0.5 if still and rng.random() < 0.02 else 0.0  # refused by the gate of (O9)
        if not gyro_gap:
            pair.gyro(t - rng.uniform(0.0, 0.004), om + bias + rng.normal(0.0, 3e-3) + glitch)
        stamp = t + rng.uniform(-0.001, 0.001)
        positions = None if rng.random() < 0.01 else (float(q[0]), float(q[1]))
        pair.update(stamp, positions, (float(speeds[0]), float(speeds[1])))
        if rng.random() < 0.003:
            pair.update(stamp, positions, (float(speeds[0]), float(speeds[1])))  # repeated: nothing changes
    return t


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_random_walks_give_the_python_numbers_bit_for_bit(seed: int) -> None:
    """Random walks on a sigmoid slope: after every sample the compiled and the Python odometry agree bit for bit."""
    rng = np.random.default_rng(seed)
    pair = Pair(PARAMS, SigmoidSlope(0.3, 2.0, 3.0))
    random_walk(pair, rng, 6000, wrap=seed == 2)
    assert pair.compiled > 0.9 * pair.samples  # the common sample is the compiled one
    assert pair.fast.zupt_refused > 0 and pair.fast.jumps > 0
    assert pair.fast.bias != 0.0  # zero-velocity updates ran (O9)


def test_changes_on_the_way_give_the_python_numbers() -> None:
    """Parameters, terrain (flat ground: the Python path), a pose reset, a long gap: still the same floats."""
    rng = np.random.default_rng(7)
    pair = Pair(replace(PARAMS, accel_filter=0.0), SigmoidSlope(-0.5, 5.0, 0.0))
    t = random_walk(pair, rng, 800, counts=0)
    pair.call('configure', replace(PARAMS, track_stddev=0.05, disagreement_window=0.3), SigmoidSlope(0.2, 1.0, 1.0))
    t = random_walk(pair, rng, 800, t0=t)
    pair.call('configure', PARAMS, FlatGround())
    compiled = pair.compiled
    t = random_walk(pair, rng, 300, t0=t)
    assert pair.compiled == compiled  # not a SigmoidSlope: the Python path
    pair.call('configure', PARAMS, SigmoidSlope(0.3, 2.0, 3.0))
    pair.call('reset_pose', 1.0, 2.0, -3.0)
    t = random_walk(pair, rng, 500, t0=t + 2.0)  # a gap > max_gap first
    pair.call('configure', replace(PARAMS, use_gyro=False))
    t = random_walk(pair, rng, 300, t0=t)
    pair.call('configure', replace(PARAMS, wheel_radius_stddev=1e-3))
    compiled = pair.compiled
    random_walk(pair, rng, 200, t0=t)
    assert pair.compiled == compiled  # the 6x6 P of (O12): the Python path


def test_where_the_python_path_raises_the_compiled_one_does_too() -> None:
    """Non-finite speeds make round() raise in the Python path (O1): the kernel hands the sample back to it."""
    pair = Pair(PARAMS, SigmoidSlope())
    pair.update(0.0, (0.0, 0.0), (0.0, 0.0))
    pair.update(0.005, (0.01, 0.01), (2.0, 2.0))
    for bad in (math.nan, math.inf):
        with pytest.raises((ValueError, OverflowError)) as fast:
            pair.fast.update(0.01, (0.02, 0.02), (bad, 2.0))
        with python_path(), pytest.raises((ValueError, OverflowError)) as slow:
            pair.slow.update(0.01, (0.02, 0.02), (bad, 2.0))
        assert type(fast.value) is type(slow.value) and str(fast.value) == str(slow.value)
        assert state(pair.fast) == state(pair.slow)
    for odo, path in ((pair.fast, odometry_kernel.compiled), (pair.slow, None)):
        saved, odometry_kernel.compiled = odometry_kernel.compiled, path
        try:  # (O5): a jump bridged by a speed of 1e200 rad/s: (kappa dth_w) ** 2 overflows
            with pytest.raises(OverflowError, match='Numerical result out of range'):
                odo.update(0.015, (0.03, 0.03), (1e200, 2.0))
        finally:
            odometry_kernel.compiled = saved
    assert state(pair.fast) == state(pair.slow)


def test_the_remainder_is_pythons() -> None:
    """The kernel's remainder(x, 2 pi) is math.remainder's, ties (an odd multiple of pi) included."""
    rng = np.random.default_rng(3)
    xs = [*rng.uniform(-20.0, 20.0, 2000), *rng.normal(0.0, 1e6, 200), 0.0, -0.0, math.pi, -math.pi, 2 * math.pi]
    ties = [k * math.pi for k in range(-41, 42, 2) if math.fmod(abs(k * math.pi), 2 * math.pi) == math.pi]
    assert ties  # some odd multiples of pi are exact ties
    for x in [*xs, *ties]:
        assert odometry_kernel._remainder(float(x)).hex() == math.remainder(float(x), 2 * math.pi).hex()


def test_prepare_reports_its_time_and_is_done_once() -> None:
    """prepare() compiles (or loads) once: a second call returns the first call's seconds."""
    first = odometry_kernel.prepare()
    assert first is not None and first > 0.0
    assert odometry_kernel.prepare() == first
