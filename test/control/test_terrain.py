"""Tests of walkassist_ros.control.terrain: slope profiles z(y) [m] and their derivatives."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.terrain import (
    CubicSlope,
    FlatGround,
    SigmoidSlope,
    TableSlope,
    Terrain,
    terrain_from_config,
)

FD_STEP = 1e-4  # central-difference step [m]


def _survey_points() -> FloatArray:
    """Return 15 unevenly spaced (y [m], z [m]) samples of the paper's sigmoid slope."""
    y = np.array([-1.0, 0.0, 0.7, 1.5, 2.0, 2.4, 2.8, 3.0, 3.3, 3.7, 4.1, 4.8, 5.5, 6.3, 7.0])
    return np.column_stack([y, SigmoidSlope().height(y)])


def _terrains() -> dict[str, Terrain]:
    """Return one instance of every profile, keyed by a test id; lengths in m."""
    return {
        'sigmoid-paper': SigmoidSlope(),
        'sigmoid-steep-down': SigmoidSlope(height=-0.5, steepness=5.0, center=-1.0),
        'cubic': CubicSlope(0.1, 0.2, -0.05, 0.01, 1.5),
        'cubic-fit': CubicSlope.fit(0.5, 0.02, 0.05, 4.0, 0.3, -0.1),
        'flat': FlatGround(),
        'table': TableSlope(_survey_points()),
    }


TERRAINS = _terrains()
TERRAIN_IDS = list(TERRAINS)


FloatArray = npt.NDArray[np.float64]


def _central(f: Callable[[FloatArray], FloatArray], y: FloatArray) -> FloatArray:
    """Return the central difference (f(y + h) - f(y - h)) / 2h, h = FD_STEP [m]."""
    return (f(y + FD_STEP) - f(y - FD_STEP)) / (2.0 * FD_STEP)


@pytest.mark.parametrize('name', TERRAIN_IDS)
def test_is_terrain(name: str) -> None:
    """Every profile satisfies the runtime-checkable Terrain protocol."""
    assert isinstance(TERRAINS[name], Terrain)


@pytest.mark.parametrize('name', TERRAIN_IDS)
def test_derivatives_match_finite_differences(name: str) -> None:
    """The derivatives z' [1], z'' [1/m], z''' [1/m^2] match central differences of z, z', z''."""
    terrain = TERRAINS[name]
    y = np.linspace(-0.8, 6.8, 97)  # inside the table's surveyed range, across its knots
    z, dz, d2z, d3z = terrain.eval(y)
    np.testing.assert_allclose(dz, _central(lambda v: terrain.eval(v)[0], y), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(d2z, _central(lambda v: terrain.eval(v)[1], y), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(d3z, _central(lambda v: terrain.eval(v)[2], y), rtol=1e-5, atol=1e-6)
    assert np.all(np.isfinite(z))


@pytest.mark.parametrize('name', TERRAIN_IDS)
def test_eval_scalar_equals_eval(name: str) -> None:
    """eval_scalar returns Python floats equal to eval at the same y [m], in and out of range."""
    terrain = TERRAINS[name]
    ys = [-30.0, -1.5, -1.0, -0.3, 0.0, 1.0, 2.5, 3.0, 3.3, 4.4, 6.9, 7.0, 7.5, 40.0]
    arrays = terrain.eval(np.array(ys))
    for i, y in enumerate(ys):
        scalars = terrain.eval_scalar(y)
        assert len(scalars) == 4
        for nu, value in enumerate(scalars):
            assert isinstance(value, float)
            assert value == pytest.approx(float(arrays[nu][i]), rel=1e-12, abs=1e-13)


@pytest.mark.parametrize('name', TERRAIN_IDS)
def test_eval_keeps_shape_and_dtype(name: str) -> None:
    """``eval`` returns four float64 ndarrays of y's shape (0-d, 1-d list, 2-d) and height is z [m]."""
    terrain = TERRAINS[name]
    for y in (2.5, [0.0, 1.0, 3.0], np.arange(6).reshape(2, 3), np.array(1, dtype=np.int64)):
        expected_shape = np.shape(y)
        out = terrain.eval(y)
        assert len(out) == 4
        for arr in out:
            assert isinstance(arr, np.ndarray)
            assert arr.dtype == np.float64
            assert arr.shape == expected_shape
        height = terrain.height(y)
        assert isinstance(height, np.ndarray)
        assert height.shape == expected_shape
        np.testing.assert_allclose(height, out[0], rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize('name', TERRAIN_IDS)
def test_repr_and_describe(name: str) -> None:
    """``repr`` names the class and describe is a non-empty one-liner mentioning metres."""
    terrain = TERRAINS[name]
    assert repr(terrain).startswith(type(terrain).__name__ + '(')
    text = terrain.describe()  # type: ignore[attr-defined]
    assert text
    assert '\n' not in text
    assert ' m' in text


def test_repr_round_trips() -> None:
    """``repr`` of the analytic profiles rebuilds an equal profile (same z [m] everywhere)."""
    y = np.linspace(-2.0, 8.0, 11)
    namespace = {'SigmoidSlope': SigmoidSlope, 'CubicSlope': CubicSlope, 'FlatGround': FlatGround}
    for name in ('sigmoid-paper', 'sigmoid-steep-down', 'cubic', 'cubic-fit', 'flat'):
        terrain = TERRAINS[name]
        rebuilt = eval(repr(terrain), namespace)
        for a, b in zip(terrain.eval(y), rebuilt.eval(y), strict=True):
            np.testing.assert_array_equal(a, b)


# --- SigmoidSlope -----------------------------------------------------------------


def test_sigmoid_paper_values() -> None:
    """Default slope is 0.3 / (1 + e^{-2(y-3)}) m: half height, max grade 0.15, z'' = 0 at y = 3 m."""
    terrain = SigmoidSlope()
    z, dz, d2z, d3z = terrain.eval_scalar(3.0)
    assert z == pytest.approx(0.15)
    assert dz == pytest.approx(0.3 * 2.0 / 4.0)
    assert d2z == pytest.approx(0.0, abs=1e-15)
    assert d3z == pytest.approx(-0.3 * 2.0**3 / 8.0)
    assert terrain.max_grade == pytest.approx(0.15)
    y = np.linspace(-2.0, 8.0, 41)
    np.testing.assert_allclose(terrain.height(y), 0.3 / (1.0 + np.exp(-2.0 * (y - 3.0))), rtol=1e-14)


def test_sigmoid_closed_form_derivatives() -> None:
    """Derivatives equal h k s(1-s), h k^2 s(1-s)(1-2s), h k^3 s(1-s)(1-6s+6s^2) (units 1, 1/m, 1/m^2)."""
    h, k, c = 0.4, 1.7, 2.2
    terrain = SigmoidSlope(height=h, steepness=k, center=c)
    y = np.linspace(-3.0, 7.0, 51)
    s = 1.0 / (1.0 + np.exp(-k * (y - c)))
    z, dz, d2z, d3z = terrain.eval(y)
    np.testing.assert_allclose(z, h * s, rtol=1e-13)
    np.testing.assert_allclose(dz, h * k * s * (1 - s), rtol=1e-12)
    np.testing.assert_allclose(d2z, h * k**2 * s * (1 - s) * (1 - 2 * s), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(d3z, h * k**3 * s * (1 - s) * (1 - 6 * s + 6 * s**2), rtol=1e-9, atol=1e-15)


def test_sigmoid_extreme_y_is_finite_without_warnings() -> None:
    """At y = +-1e4 m (and +-inf) eval and eval_scalar are finite, warning-free, at the limits 0 and h."""
    terrain = SigmoidSlope(height=0.3, steepness=50.0)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        z, dz, d2z, d3z = terrain.eval(np.array([-1e4, 1e4, -np.inf, np.inf]))
        low = terrain.eval_scalar(-1e4)
        high = terrain.eval_scalar(1e4)
    for arr in (z, dz, d2z, d3z):
        assert np.all(np.isfinite(arr))
    np.testing.assert_array_equal(z, [0.0, 0.3, 0.0, 0.3])
    np.testing.assert_array_equal(np.abs(dz), 0.0)
    assert low == (0.0, 0.0, 0.0, 0.0)
    assert high[0] == 0.3
    assert all(math.isfinite(v) and abs(v) == 0.0 for v in high[1:])


def test_sigmoid_tails_are_accurate() -> None:
    """Far from the centre z' [1] keeps its relative accuracy ~ h k e^{-|u|} on both sides."""
    terrain = SigmoidSlope(height=1.0, steepness=1.0, center=0.0)
    for y in (-40.0, 40.0):
        expected = math.exp(-40.0)
        assert terrain.eval_scalar(y)[1] == pytest.approx(expected, rel=1e-12)
        assert float(terrain.eval(y)[1]) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'steepness': 0.0}, 'steepness'),
        ({'steepness': -1.0}, 'steepness'),
        ({'steepness': math.inf}, 'steepness'),
        ({'height': math.nan}, 'height'),
        ({'center': -math.inf}, 'center'),
        ({'height': '0.3'}, 'height'),
        ({'center': True}, 'center'),
    ],
)
def test_sigmoid_rejects_bad_parameters(kwargs: dict[str, object], match: str) -> None:
    """Non-finite or non-numeric height [m]/center [m] and steepness <= 0 1/m raise ParameterError."""
    with pytest.raises(ParameterError, match=match):
        SigmoidSlope(**kwargs)  # type: ignore[arg-type]


# --- CubicSlope -------------------------------------------------------------------


@pytest.mark.parametrize(
    ('y1', 'z1', 'a1', 'y2', 'z2', 'a2'),
    [
        (0.0, 0.0, 0.0, 3.0, 0.3, 0.0),
        (1.2, 0.05, 0.1, 2.0, 0.2, 0.25),
        (4.0, 0.3, -0.05, 1.0, 0.01, 0.2),  # walking downhill: y2 < y1
        (-2.0, 1.0, -1.2, 5.0, -0.5, 1.3),
    ],
)
def test_cubic_fit_meets_boundary_conditions(y1: float, z1: float, a1: float, y2: float, z2: float, a2: float) -> None:
    """Eq. (31) gives z(y1) = z1, z'(y1) = tan(a1), z(y2) = z2, z'(y2) = tan(a2) (m, rad)."""
    cubic = CubicSlope.fit(y1, z1, a1, y2, z2, a2)
    start = cubic.eval_scalar(y1)
    end = cubic.eval_scalar(y2)
    assert start[0] == pytest.approx(z1, abs=1e-12)
    assert start[1] == pytest.approx(math.tan(a1), abs=1e-12)
    assert end[0] == pytest.approx(z2, abs=1e-12)
    assert end[1] == pytest.approx(math.tan(a2), abs=1e-12)
    assert cubic.y_ref == y1
    d0, d1, d2, d3 = cubic.coefficients
    span = y2 - y1
    assert d0 == z1
    assert d1 == pytest.approx(math.tan(a1))
    assert d2 == pytest.approx(3 * (z2 - z1) / span**2 - (2 * math.tan(a1) + math.tan(a2)) / span)
    assert d3 == pytest.approx(-2 * (z2 - z1) / span**3 + (math.tan(a1) + math.tan(a2)) / span**2)


def test_cubic_eval_is_eq30() -> None:
    """``eval`` matches z = d0 + d1 t + d2 t^2 + d3 t^3 [m], t = y - y_ref [m], and its derivatives."""
    d0, d1, d2, d3, y_ref = 0.1, 0.2, -0.05, 0.01, 1.5
    cubic = CubicSlope(d0, d1, d2, d3, y_ref)
    y = np.linspace(-3.0, 5.0, 17)
    t = y - y_ref
    z, dz, d2z, d3z = cubic.eval(y)
    np.testing.assert_allclose(z, d0 + d1 * t + d2 * t**2 + d3 * t**3, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(dz, d1 + 2 * d2 * t + 3 * d3 * t**2, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(d2z, 2 * d2 + 6 * d3 * t, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(d3z, np.full_like(y, 6 * d3), rtol=1e-14)


@pytest.mark.parametrize('y2', [2.0, 2.0 + 5e-4, 2.0 - 9e-4])
def test_cubic_fit_degenerate_span_falls_back_to_tangent_line(y2: float) -> None:
    """|y2 - y1| < min_span (1e-3 m) gives the line through (y1, z1) with slope tan(alpha1)."""
    cubic = CubicSlope.fit(2.0, 0.1, 0.2, y2, 0.25, -0.3)
    d0, d1, d2, d3 = cubic.coefficients
    assert (d0, d2, d3) == (0.1, 0.0, 0.0)
    assert d1 == pytest.approx(math.tan(0.2))
    z, dz, d2z, d3z = cubic.eval_scalar(5.0)
    assert z == pytest.approx(0.1 + 3.0 * math.tan(0.2))
    assert dz == pytest.approx(math.tan(0.2))
    assert (d2z, d3z) == (0.0, 0.0)


def test_cubic_fit_min_span_is_configurable() -> None:
    """A span of 0.05 m is fitted by default but falls back when min_span = 0.1 m."""
    fitted = CubicSlope.fit(0.0, 0.0, 0.0, 0.05, 0.001, 0.0)
    assert fitted.coefficients[2] != 0.0
    line = CubicSlope.fit(0.0, 0.0, 0.0, 0.05, 0.001, 0.0, min_span=0.1)
    assert line.coefficients == (0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ('args', 'match'),
    [
        ((math.nan, 0.0, 0.0, 1.0, 0.0, 0.0), 'y1'),
        ((0.0, math.inf, 0.0, 1.0, 0.0, 0.0), 'z1'),
        ((0.0, 0.0, 0.0, -math.inf, 0.0, 0.0), 'y2'),
        ((0.0, 0.0, 0.0, 1.0, math.nan, 0.0), 'z2'),
        ((0.0, 0.0, math.pi / 2, 1.0, 0.0, 0.0), 'alpha1'),
        ((0.0, 0.0, 0.0, 1.0, 0.0, -2.0), 'alpha2'),
        ((0.0, 0.0, 0.0, 1.0, 0.0, math.nan), 'alpha2'),
    ],
)
def test_cubic_fit_rejects_bad_input(args: tuple[float, ...], match: str) -> None:
    """Non-finite positions [m] or |alpha| >= pi/2 rad raise ParameterError naming the argument."""
    with pytest.raises(ParameterError, match=match):
        CubicSlope.fit(*args)


def test_cubic_rejects_bad_min_span_and_coefficients() -> None:
    """min_span <= 0 m and non-finite eq. (30) coefficients raise ParameterError."""
    with pytest.raises(ParameterError, match='min_span'):
        CubicSlope.fit(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, min_span=0.0)
    with pytest.raises(ParameterError, match='d3'):
        CubicSlope(0.0, 0.0, 0.0, math.nan, 0.0)
    with pytest.raises(ParameterError, match='y_ref'):
        CubicSlope(0.0, 0.0, 0.0, 0.0, math.inf)


# --- FlatGround -------------------------------------------------------------------


def test_flat_ground_is_zero() -> None:
    """``FlatGround`` returns z = 0 m and zero derivatives everywhere, as independent arrays."""
    flat = FlatGround()
    out = flat.eval(np.linspace(-1e6, 1e6, 5))
    for arr in out:
        np.testing.assert_array_equal(arr, 0.0)
    out[0][0] = 1.0
    assert out[1][0] == 0.0
    assert flat.eval_scalar(12.0) == (0.0, 0.0, 0.0, 0.0)
    assert repr(flat) == 'FlatGround()'


# --- TableSlope -------------------------------------------------------------------


def test_table_reproduces_points_in_any_order() -> None:
    """The spline passes through every surveyed (y, z) [m], given shuffled; points come back sorted."""
    pts = _survey_points()
    shuffled = pts[np.random.default_rng(1).permutation(len(pts))]
    table = TableSlope(shuffled)
    np.testing.assert_allclose(table.height(shuffled[:, 0]), shuffled[:, 1], rtol=1e-12, atol=1e-14)
    for y, z in shuffled:
        assert table.eval_scalar(float(y))[0] == pytest.approx(float(z), abs=1e-13)
    np.testing.assert_array_equal(table.points, pts)
    assert table.y_range == (-1.0, 7.0)


def test_table_matches_its_splines() -> None:
    """``eval`` equals the precomputed spline and derivative splines inside [y_min, y_max] (m)."""
    table = TableSlope(_survey_points())
    y = np.linspace(-1.0, 7.0, 161)
    for nu, (arr, spline) in enumerate(zip(table.eval(y), table.splines, strict=True)):
        np.testing.assert_allclose(arr, spline(y), rtol=1e-9, atol=1e-11, err_msg=f'derivative {nu}')


def test_table_derivatives_continuous_at_knots() -> None:
    """The height z [m] and z' [1], z'' [1/m], z''' [1/m^2] agree just left and right of every point and knot."""
    table = TableSlope(_survey_points())
    knots = np.unique(np.concatenate([table.splines[0].t, table.points[:, 0]]))
    knots = knots[(knots > -1.0) & (knots < 7.0)]
    delta = 1e-7
    left = table.eval(knots - delta)
    right = table.eval(knots + delta)
    at = table.eval(knots)
    for nu in range(4):
        np.testing.assert_allclose(left[nu], right[nu], rtol=0.0, atol=1e-5, err_msg=f'derivative {nu}')
        np.testing.assert_allclose(at[nu], right[nu], rtol=0.0, atol=1e-5, err_msg=f'derivative {nu}')


def test_table_extends_linearly_outside_range() -> None:
    """Outside [y_min, y_max] z [m] follows the end tangent, z' is the end slope, z'' = z''' = 0."""
    table = TableSlope(_survey_points())
    y_min, y_max = table.y_range
    z_lo, dz_lo, _, _ = table.eval_scalar(y_min)
    z_hi, dz_hi, _, _ = table.eval_scalar(y_max)
    below = np.array([y_min - 10.0, y_min - 0.5, y_min - 1e-9])
    above = np.array([y_max + 1e-9, y_max + 0.5, y_max + 10.0])
    z, dz, d2z, d3z = table.eval(below)
    np.testing.assert_allclose(z, z_lo + dz_lo * (below - y_min), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(dz, dz_lo, rtol=1e-12)
    np.testing.assert_array_equal(d2z, 0.0)
    np.testing.assert_array_equal(d3z, 0.0)
    z, dz, d2z, d3z = table.eval(above)
    np.testing.assert_allclose(z, z_hi + dz_hi * (above - y_max), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(dz, dz_hi, rtol=1e-12)
    np.testing.assert_array_equal(d2z, 0.0)
    np.testing.assert_array_equal(d3z, 0.0)
    assert table.eval_scalar(y_max + 2.0) == pytest.approx((z_hi + 2.0 * dz_hi, dz_hi, 0.0, 0.0))


def test_table_nan_propagates() -> None:
    """A NaN query y gives NaN z [m] and z' [1] rather than a silent number."""
    table = TableSlope(_survey_points())
    z, dz, _, _ = table.eval(np.array([np.nan, 1.0]))
    assert math.isnan(z[0])
    assert math.isnan(dz[0])
    assert math.isfinite(z[1])
    assert math.isnan(table.eval_scalar(math.nan)[0])


@pytest.mark.parametrize(
    ('points', 'match'),
    [
        ([[0.0, 0.0], [1.0, 0.1], [2.0, 0.2], [3.0, 0.3], [4.0, 0.4]], 'at least 6'),
        ([[0.0, 0.0], [1.0, 0.1], [2.0, 0.2], [2.0, 0.25], [4.0, 0.4], [5.0, 0.5]], 'distinct y'),
        ([[0.0, 0.0], [1.0, 0.1], [2.0, math.nan], [3.0, 0.3], [4.0, 0.4], [5.0, 0.5]], 'finite'),
        ([[0.0, 0.0], [math.inf, 0.1], [2.0, 0.2], [3.0, 0.3], [4.0, 0.4], [5.0, 0.5]], 'finite'),
        ([0.0, 1.0, 2.0, 3.0, 4.0, 5.0], 'shape'),
        ([[0.0, 0.0, 1.0]] * 6, 'shape'),
        ([[0.0, 0.0], [1.0]], 'points'),
        ([['a', 'b']] * 6, 'points'),
    ],
)
def test_table_rejects_bad_points(points: object, match: str) -> None:
    """Too few, duplicate-y, non-finite or mis-shaped (y, z) [m] points raise ParameterError."""
    with pytest.raises(ParameterError, match=match):
        TableSlope(points)  # type: ignore[arg-type]


def _write_csv(path: Path, text: str) -> Path:
    """Write text to path and return it (a CSV of y, z in m)."""
    path.write_text(text, encoding='utf-8')
    return path


def _csv_rows() -> str:
    """Return the survey points as comma-separated 'y,z' lines in m."""
    return ''.join(f'{y!r},{z!r}\n' for y, z in _survey_points().tolist())


def test_from_csv_without_header(tmp_path: Path) -> None:
    """A header-less two-column CSV of y, z [m] gives the same table as the points."""
    table = TableSlope.from_csv(_write_csv(tmp_path / 'slope.csv', _csv_rows()))
    np.testing.assert_array_equal(table.points, _survey_points())
    assert table.source is not None
    assert table.source.endswith('slope.csv')
    assert 'slope.csv' in table.describe()


def test_from_csv_with_header_comments_and_blanks(tmp_path: Path) -> None:
    """A header row, '#' comments and blank lines are skipped; str paths work too."""
    text = '# surveyed 2024\ny_m, z_m\n\n' + _csv_rows().replace('\n', '  # ok\n', 1) + '\n'
    path = _write_csv(tmp_path / 'slope_header.csv', text)
    table = TableSlope.from_csv(str(path))
    np.testing.assert_array_equal(table.points, _survey_points())


@pytest.mark.parametrize(
    'text',
    [
        'y,z\n0,0\n1,0.1\n2,oops\n3,0.3\n4,0.4\n5,0.5\n',
        '0,0,9\n1,0.1,9\n2,0.2,9\n3,0.3,9\n4,0.4,9\n5,0.5,9\n',
        '0\n1\n2\n3\n4\n5\n',
        'y,z\n0,0\n1,0.1\n2,0.2\n',
        'y,z\n',
        '',
        '0,0\n1,0.1\n1,0.2\n3,0.3\n4,0.4\n5,0.5\n',
    ],
    ids=['non-numeric', 'three-columns', 'one-column', 'too-few', 'header-only', 'empty', 'duplicate-y'],
)
def test_from_csv_rejects_malformed_files(tmp_path: Path, text: str) -> None:
    """Malformed CSV content raises ParameterError naming the file."""
    path = _write_csv(tmp_path / 'bad_slope.csv', text)
    with pytest.raises(ParameterError, match=r'bad_slope\.csv'):
        TableSlope.from_csv(path)


def test_from_csv_missing_file(tmp_path: Path) -> None:
    """A missing file raises ParameterError naming it."""
    with pytest.raises(ParameterError, match=r'nowhere\.csv'):
        TableSlope.from_csv(tmp_path / 'nowhere.csv')


# --- terrain_from_config ----------------------------------------------------------


def test_config_sigmoid() -> None:
    """``kind: sigmoid`` passes height [m], steepness [1/m], center [m]; missing keys take defaults."""
    terrain = terrain_from_config({'kind': 'sigmoid', 'height': 0.5, 'steepness': 3, 'center': 1.0})
    assert isinstance(terrain, SigmoidSlope)
    assert (terrain.height_m, terrain.steepness, terrain.center) == (0.5, 3.0, 1.0)
    default = terrain_from_config({'kind': 'sigmoid'})
    assert repr(default) == repr(SigmoidSlope())


def test_config_flat() -> None:
    """``kind: flat`` gives FlatGround (z = 0 m)."""
    assert isinstance(terrain_from_config({'kind': 'flat'}), FlatGround)


def test_config_table_points() -> None:
    """``kind: table`` with 'points' [[y, z], ...] in m builds a TableSlope through them."""
    pts = _survey_points().tolist()
    terrain = terrain_from_config({'kind': 'table', 'points': pts})
    assert isinstance(terrain, TableSlope)
    np.testing.assert_array_equal(terrain.points, np.array(pts))


def test_config_table_file_relative_and_absolute(tmp_path: Path) -> None:
    """``kind: table`` with 'file' resolves relative paths against base_dir; absolute paths as given."""
    sub = tmp_path / 'terrain'
    sub.mkdir()
    path = _write_csv(sub / 'hill.csv', 'y,z\n' + _csv_rows())
    relative = terrain_from_config({'kind': 'table', 'file': 'terrain/hill.csv'}, base_dir=tmp_path)
    absolute = terrain_from_config({'kind': 'table', 'file': str(path)})
    for terrain in (relative, absolute):
        assert isinstance(terrain, TableSlope)
        np.testing.assert_array_equal(terrain.points, _survey_points())
    with pytest.raises(ParameterError, match=r'hill\.csv'):
        terrain_from_config({'kind': 'table', 'file': 'terrain/hill.csv'}, base_dir=tmp_path / 'elsewhere')


@pytest.mark.parametrize(
    ('cfg', 'match'),
    [
        ({}, 'kind'),
        ({'kind': 'hill'}, 'hill'),
        ({'kind': 3}, 'kind'),
        ({'kind': 'sigmoid', 'hieght': 0.3}, 'hieght'),
        ({'kind': 'flat', 'height': 0.0}, 'height'),
        ({'kind': 'table', 'points': [], 'extra': 1, 'more': 2}, r"\['extra', 'more'\]"),
        ({'kind': 'sigmoid', 'steepness': 0.0}, 'steepness'),
        ({'kind': 'sigmoid', 'steepness': -2.0}, 'steepness'),
        ({'kind': 'sigmoid', 'height': math.nan}, 'height'),
        ({'kind': 'sigmoid', 'center': math.inf}, 'center'),
        ({'kind': 'sigmoid', 'height': '0.3'}, 'height'),
        ({'kind': 'table'}, 'exactly one'),
        ({'kind': 'table', 'points': [[0, 0]] * 6, 'file': 'a.csv'}, 'exactly one'),
        ({'kind': 'table', 'points': 'a.csv'}, 'points'),
        ({'kind': 'table', 'points': [[0.0, 0.0], [1.0, 0.1]]}, 'at least 6'),
        ({'kind': 'table', 'file': 12}, 'file'),
    ],
)
def test_config_errors(cfg: dict[str, object], match: str) -> None:
    """Unknown kinds or keys and bad values raise ParameterError naming them."""
    with pytest.raises(ParameterError, match=match):
        terrain_from_config(cfg)


def test_parameter_error_is_value_error() -> None:
    """``ParameterError`` from this module can be caught as ValueError."""
    with pytest.raises(ValueError, match='steepness'):
        SigmoidSlope(steepness=-1.0)


@pytest.mark.parametrize('terrain', [SigmoidSlope(), CubicSlope.fit(0.0, 0.0, 0.05, 4.0, 0.3, 0.1), FlatGround(),
                                     TableSlope([(y, 0.3 / (1 + math.exp(-2 * (y - 3)))) for y in range(8)])])
def test_grade_is_the_first_derivative(terrain: Terrain) -> None:
    """grade(y) equals eval(y)[1]."""
    y = np.linspace(-1.0, 8.0, 37).reshape(37)
    np.testing.assert_allclose(terrain.grade(y), terrain.eval(y)[1], atol=1e-15)


def test_cubic_derivatives_are_the_numbers_of_eval() -> None:
    """CubicSlope.derivatives gives eval's z', z'', z''' bit for bit (the guidance step uses it, eqs. 17-20)."""
    slope = CubicSlope.fit(0.5, 0.01, 0.05, 4.0, 0.29, 0.02)
    y = np.linspace(-1.0, 6.0, 29).reshape(1, 29)
    for want, got in zip(slope.eval(y)[1:], slope.derivatives(y)):
        assert want.shape == got.shape and want.tobytes() == got.tobytes()


def test_cubic_fit_of_floats_is_the_general_fit() -> None:
    """The fit's path for plain floats gives the coefficients of its general path (numpy floats), and its errors."""
    cases = ((0.0, 0.0, 0.02, 3.0, 0.15, 0.3), (1.7, -0.2, -0.1, -2.5, 0.4, 0.05), (2.0, 0.1, 0.2, 2.0005, 0.1, 0.2))
    for args in cases:
        fast = CubicSlope.fit(*args)
        general = CubicSlope.fit(*(np.float64(a) for a in args))
        assert fast.coefficients == general.coefficients and fast.y_ref == general.y_ref
    with pytest.raises(ParameterError, match='d2'):
        CubicSlope.fit(0.0, 0.0, 0.0, 1e-3, 1e306, 0.0)
