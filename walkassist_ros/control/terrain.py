"""Slope height profiles z(y) [m] over world y [m], with derivatives up to the third.

The walker's slope is a cylindrical surface: the height z [m] depends only on the
world coordinate y [m].  Every profile returns, for a query y, the tuple
(z [m], dz/dy [1], d2z/dy2 [1/m], d3z/dy3 [1/m^2]) either vectorised
(:meth:`Terrain.eval`, numpy float64 arrays of the query's shape) or for one
Python float (:meth:`Terrain.eval_scalar`, ``math`` only, for the simulator's
inner loop).

Profiles:

* :class:`SigmoidSlope`, the paper's Section VII slope z(y) = 0.3 / (1 + e^{-2(y - 3)}) m;
* :class:`CubicSlope`, the MPC's predictive slope model, eqs. (30) and (31);
* :class:`FlatGround`, z = 0 m;
* :class:`TableSlope`, a quintic interpolating spline through surveyed (y, z) points [m].

:func:`terrain_from_config` builds one of them from a configuration mapping.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Mapping
from os import PathLike
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray
from scipy.interpolate import BSpline, PPoly, make_interp_spline
from scipy.special import expit

from walkassist_ros.control.errors import ParameterError

__all__ = [
    'CubicSlope',
    'FlatGround',
    'SigmoidSlope',
    'TableSlope',
    'Terrain',
    'TerrainArrays',
    'TerrainScalars',
    'terrain_from_config',
]

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
TerrainArrays = tuple[FloatArray, FloatArray, FloatArray, FloatArray]
"""(z [m], dz/dy [1], d2z/dy2 [1/m], d3z/dy3 [1/m^2]) as float64 arrays."""
TerrainScalars = tuple[float, float, float, float]
"""(z [m], dz/dy [1], d2z/dy2 [1/m], d3z/dy3 [1/m^2]) as Python floats."""


@runtime_checkable
class Terrain(Protocol):
    """A slope height profile z(y) [m] over world y [m] with three derivatives."""

    def eval(self, y: npt.ArrayLike) -> TerrainArrays:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) at y [m], arrays of y's shape."""
        ...

    def eval_scalar(self, y: float) -> TerrainScalars:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) at one y [m] as floats."""
        ...

    def height(self, y: npt.ArrayLike) -> FloatArray:
        """Return the height z [m] at y [m], an array of y's shape."""
        ...

    def grade(self, y: npt.ArrayLike) -> FloatArray:
        """Return the grade dz/dy [1] at y [m], an array of y's shape."""
        ...


def _finite(name: str, value: object) -> float:
    """Return value [SI unit of the parameter] as a finite float, else raise ParameterError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        msg = f'{name} must be a finite number, got {value!r}'
        raise ParameterError(msg)
    result = float(value)
    if not math.isfinite(result):
        msg = f'{name} must be finite, got {value!r}'
        raise ParameterError(msg)
    return result


def _flat(y: npt.ArrayLike) -> tuple[FloatArray, tuple[int, ...]]:
    """Return y [m] as a 1-D float64 array and y's original shape."""
    y_arr = np.asarray(y, dtype=np.float64)
    return y_arr.reshape(-1), y_arr.shape


class SigmoidSlope:
    """Sigmoid slope z(y) = height / (1 + exp(-steepness (y - center))) [m] (paper, Section VII).

    height [m] is the total rise, steepness [1/m] the logistic rate k, center [m]
    the y of the inflection point.  With s the logistic sigmoid of
    u = k (y - center): z' = h k s(1-s), z'' = h k^2 s(1-s)(1-2s),
    z''' = h k^3 s(1-s)(1-6s+6s^2).  No overflow at any y: :meth:`eval` uses
    scipy.special.expit for s and 1 - s = expit(-u) (accurate in both tails),
    :meth:`eval_scalar` uses e = exp(-|u|) <= 1 with s(1-s) = e / (1+e)^2 and
    1-2s = -tanh(u/2).  The property ``height_m`` is h (``height`` is the method).
    """

    __slots__ = ('_c', '_h', '_hk', '_hk2', '_hk3', '_k', '_k2')

    def __init__(self, height: float = 0.3, steepness: float = 2.0, center: float = 3.0) -> None:
        """Validate height [m], steepness [1/m] (> 0) and center [m]; all finite."""
        self._h = _finite('height', height)
        self._k = _finite('steepness', steepness)
        if self._k <= 0.0:
            msg = f'steepness must be > 0 1/m, got {steepness!r}'
            raise ParameterError(msg)
        self._c = _finite('center', center)
        self._k2 = self._k * self._k
        self._hk = self._h * self._k
        self._hk2 = self._hk * self._k
        self._hk3 = self._hk2 * self._k

    @property
    def height_m(self) -> float:
        """Total rise h [m]."""
        return self._h

    @property
    def steepness(self) -> float:
        """Logistic rate k [1/m]."""
        return self._k

    @property
    def center(self) -> float:
        """The y of the inflection point [m]."""
        return self._c

    @property
    def max_grade(self) -> float:
        """Largest |dz/dy| [1], reached at y = center: |h| k / 4."""
        return abs(self._hk) / 4.0

    def eval(self, y: npt.ArrayLike) -> TerrainArrays:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) at y [m], arrays of y's shape."""
        flat, shape = _flat(y)
        # Arrays on the left of each operator: numpy's own dispatch is the fast path.
        u = (flat - self._c) * self._k
        s: FloatArray = expit(u)
        s_minus: FloatArray = expit(-u)  # 1 - s, accurate in the upper tail too
        q = s * s_minus
        dz = q * self._hk
        return (
            (s * self._h).reshape(shape),
            dz.reshape(shape),
            ((dz * self._k) * (s_minus - s)).reshape(shape),
            ((dz * self._k2) * (q * -6.0 + 1.0)).reshape(shape),
        )

    def scalar_constants(self) -> tuple[float, float, float, float, float, float]:
        """The floats :meth:`eval_scalar` computes with: h [m], k [1/m], center [m], h k [1], h k^2 [1/m], h k^3."""
        return self._h, self._k, self._c, self._hk, self._hk2, self._hk3

    def eval_scalar(self, y: float) -> TerrainScalars:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) at one y [m] as floats."""
        u = self._k * (y - self._c)
        e = math.exp(-abs(u))
        p = 1.0 / (1.0 + e)
        q = e * p * p
        s = p if u >= 0.0 else e * p
        return (
            self._h * s,
            self._hk * q,
            self._hk2 * q * -math.tanh(0.5 * u),
            self._hk3 * q * (1.0 - 6.0 * q),
        )

    def height(self, y: npt.ArrayLike) -> FloatArray:
        """Return the height z [m] at y [m], an array of y's shape."""
        flat, shape = _flat(y)
        s: FloatArray = expit((flat - self._c) * self._k)
        return (s * self._h).reshape(shape)

    def grade(self, y: npt.ArrayLike) -> FloatArray:
        """Return the grade dz/dy [1] at y [m], an array of y's shape."""
        return self.eval(y)[1]

    def describe(self) -> str:
        """Return a one-line summary (m, 1/m, degrees) for logs and the CLI."""
        grade = math.degrees(math.atan(self.max_grade))
        return (
            f'sigmoid slope: rise {self._h:g} m, steepness {self._k:g} 1/m, '
            f'centre y = {self._c:g} m, max grade {grade:.1f} deg'
        )

    def __repr__(self) -> str:
        """Return the constructor call (height [m], steepness [1/m], center [m])."""
        return f'SigmoidSlope(height={self._h!r}, steepness={self._k!r}, center={self._c!r})'


class CubicSlope:
    """Cubic slope model of eq. (30): z = d0 + d1 t + d2 t^2 + d3 t^3 [m], t = y - y_ref [m].

    Units: d0 [m], d1 [1], d2 [1/m], d3 [1/m^2], y_ref [m].  The MPC fits it
    with :meth:`fit` (eq. (31)) between the walker's position and the target.
    """

    __slots__ = ('_d0', '_d1', '_d2', '_d3', '_y_ref')

    def __init__(self, d0: float, d1: float, d2: float, d3: float, y_ref: float) -> None:
        """Validate the eq. (30) coefficients d0 [m], d1 [1], d2 [1/m], d3 [1/m^2] and y_ref [m]."""
        self._d0 = _finite('d0', d0)
        self._d1 = _finite('d1', d1)
        self._d2 = _finite('d2', d2)
        self._d3 = _finite('d3', d3)
        self._y_ref = _finite('y_ref', y_ref)

    @classmethod
    def fit(
        cls,
        y1: float,
        z1: float,
        alpha1: float,
        y2: float,
        z2: float,
        alpha2: float,
        *,
        min_span: float = 1e-3,
    ) -> CubicSlope:
        """Fit eq. (30) by eq. (31): z(y1) = z1, z'(y1) = tan(alpha1), z(y2) = z2, z'(y2) = tan(alpha2).

        y1, y2 [m] are the current and target y, z1, z2 [m] their heights
        (the paper's d0 = z_1 is z_c1), alpha1, alpha2 [rad] the slope angles,
        |alpha| < pi/2.  y_ref = y1.  Eq. (31) divides by (y2 - y1)^2 and
        (y2 - y1)^3, so when |y2 - y1| < min_span [m] (a waypoint at the same y,
        i.e. motion along a contour line of the y-only slope) the coefficients
        would blow up: the fit then falls back to the tangent line through
        (y1, z1) with slope tan(alpha1) (d2 = d3 = 0), the best model of the
        terrain the walker is standing on, and z2, alpha2 are ignored.
        """
        if (type(y1) is float and type(z1) is float and type(alpha1) is float  # noqa: E721 - exact types
                and type(y2) is float and type(z2) is float and type(alpha2) is float
                and math.isfinite(y1 + z1 + alpha1 + y2 + z2 + alpha2) and min_span == 1e-3
                and abs(alpha1) < 0.5 * math.pi and abs(alpha2) < 0.5 * math.pi):
            fitted = cls._fit_floats(y1, z1, alpha1, y2, z2, alpha2)  # the guidance step's case, checked at once
            if fitted is not None:
                return fitted
        y1f = _finite('y1', y1)
        z1f = _finite('z1', z1)
        a1 = _finite('alpha1', alpha1)
        y2f = _finite('y2', y2)
        z2f = _finite('z2', z2)
        a2 = _finite('alpha2', alpha2)
        span_min = _finite('min_span', min_span)
        if span_min <= 0.0:
            msg = f'min_span must be > 0 m, got {min_span!r}'
            raise ParameterError(msg)
        for name, angle in (('alpha1', a1), ('alpha2', a2)):
            if abs(angle) >= 0.5 * math.pi:
                msg = f'{name} must satisfy |{name}| < pi/2 rad, got {angle!r}'
                raise ParameterError(msg)
        t1 = math.tan(a1)
        span = y2f - y1f
        if abs(span) < span_min:
            logger.debug(
                'cubic slope fit: |y2 - y1| = %g m < min_span = %g m, using the tangent line',
                abs(span),
                span_min,
            )
            return cls(z1f, t1, 0.0, 0.0, y1f)
        t2 = math.tan(a2)
        dz = z2f - z1f
        d2 = 3.0 * dz / span**2 - (2.0 * t1 + t2) / span
        d3 = -2.0 * dz / span**3 + (t1 + t2) / span**2
        return cls(z1f, t1, d2, d3, y1f)

    @classmethod
    def _fit_floats(cls, y1: float, z1: float, alpha1: float, y2: float, z2: float, alpha2: float,
                    ) -> CubicSlope | None:
        """:meth:`fit` of finite floats [m, m, rad], |alpha| < pi/2, min_span 1e-3 m: its numbers (None: not finite).

        Where the fit is the tangent line (|y2 - y1| < 1e-3 m) or the coefficients are not finite, None:
        :meth:`fit` then takes its general path (its log message, its errors).
        """
        span = y2 - y1
        if abs(span) < 1e-3:
            return None
        t1 = math.tan(alpha1)
        t2 = math.tan(alpha2)
        dz = z2 - z1
        d2 = 3.0 * dz / span**2 - (2.0 * t1 + t2) / span
        d3 = -2.0 * dz / span**3 + (t1 + t2) / span**2
        if not math.isfinite(t1 + d2 + d3):
            return None
        out = cls.__new__(cls)
        out._d0, out._d1, out._d2, out._d3, out._y_ref = z1, t1, d2, d3, y1
        return out

    @property
    def coefficients(self) -> tuple[float, float, float, float]:
        """The coefficients of eq. (30): d0 [m], d1 [1], d2 [1/m], d3 [1/m^2]."""
        return (self._d0, self._d1, self._d2, self._d3)

    @property
    def y_ref(self) -> float:
        """Expansion point y_ref [m] of eq. (30)."""
        return self._y_ref

    def eval(self, y: npt.ArrayLike) -> TerrainArrays:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) at y [m], arrays of y's shape."""
        # Horner's scheme on the array as given: a handful of ufunc calls (this runs in the 0.2 ms step).
        t = np.asarray(y, dtype=np.float64) - self._y_ref
        d1, d2, d3 = self._d1, self._d2, self._d3
        out = (
            (((t * d3) + d2) * t + d1) * t + self._d0,
            ((t * (3.0 * d3)) + 2.0 * d2) * t + d1,
            t * (6.0 * d3) + 2.0 * d2,
            t * 0.0 + 6.0 * d3,
        )
        if t.ndim == 0:
            return tuple(np.asarray(v) for v in out)  # type: ignore[return-value]
        return out

    def derivatives(self, y: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (z' [1], z'' [1/m], z''' [1/m^2]) at y [m], :meth:`eval`'s numbers without z (eqs. 17-20)."""
        t = np.asarray(y, dtype=np.float64) - self._y_ref
        d2, d3 = self._d2, self._d3
        return ((t * (3.0 * d3)) + 2.0 * d2) * t + self._d1, t * (6.0 * d3) + 2.0 * d2, t * 0.0 + 6.0 * d3

    def eval_scalar(self, y: float) -> TerrainScalars:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) at one y [m] as floats."""
        t = y - self._y_ref
        d1, d2, d3 = self._d1, self._d2, self._d3
        return (
            self._d0 + t * (d1 + t * (d2 + t * d3)),
            d1 + t * (2.0 * d2 + t * (3.0 * d3)),
            2.0 * d2 + (6.0 * d3) * t,
            6.0 * d3,
        )

    def height(self, y: npt.ArrayLike) -> FloatArray:
        """Return the height z [m] at y [m], an array of y's shape."""
        t = np.asarray(y, dtype=np.float64) - self._y_ref
        return np.asarray((((t * self._d3) + self._d2) * t + self._d1) * t + self._d0)

    def grade(self, y: npt.ArrayLike) -> FloatArray:
        """Return the grade dz/dy [1] at y [m] of eq. (30), an array of y's shape."""
        t = np.asarray(y, dtype=np.float64) - self._y_ref
        return np.asarray((t * (3.0 * self._d3) + 2.0 * self._d2) * t + self._d1)

    def describe(self) -> str:
        """Return a one-line summary (coefficients in m, 1, 1/m, 1/m^2) for logs and the CLI."""
        return (
            f'cubic slope (eq. 30) about y_ref = {self._y_ref:g} m: z = {self._d0:g} m '
            f'+ {self._d1:g} t + {self._d2:g} 1/m t^2 + {self._d3:g} 1/m^2 t^3'
        )

    def __repr__(self) -> str:
        """Return the constructor call (d0 [m], d1 [1], d2 [1/m], d3 [1/m^2], y_ref [m])."""
        return (
            f'CubicSlope(d0={self._d0!r}, d1={self._d1!r}, d2={self._d2!r}, '
            f'd3={self._d3!r}, y_ref={self._y_ref!r})'
        )


class FlatGround:
    """Level ground: z = 0 m and all derivatives zero for every y [m]."""

    __slots__ = ()

    def eval(self, y: npt.ArrayLike) -> TerrainArrays:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]), all zero, arrays of y's shape."""
        shape = np.shape(y)
        return (np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape))

    def eval_scalar(self, y: float) -> TerrainScalars:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) = 0 at one y [m]."""
        return (0.0, 0.0, 0.0, 0.0)

    def height(self, y: npt.ArrayLike) -> FloatArray:
        """Return the height z = 0 m at y [m], an array of y's shape."""
        return np.zeros(np.shape(y))

    def grade(self, y: npt.ArrayLike) -> FloatArray:
        """Return the grade dz/dy [1] = 0 at y [m], an array of y's shape."""
        return np.zeros(np.shape(y))

    def describe(self) -> str:
        """Return a one-line summary for logs and the CLI (z = 0 m)."""
        return 'flat ground: z = 0 m'

    def __repr__(self) -> str:
        """Return the constructor call."""
        return 'FlatGround()'


_SPLINE_DEGREE = 5
_MIN_TABLE_POINTS = _SPLINE_DEGREE + 1


class TableSlope:
    """Slope through surveyed (y [m], z [m]) points: a quintic interpolating spline.

    The degree-5 spline (scipy.interpolate.make_interp_spline, k=5, not-a-knot
    ends) is C^4, so z, z', z'' and z''' are continuous inside [y_min, y_max];
    at least 6 points are needed, in any order, with distinct y.  Outside
    [y_min, y_max] the profile is extended linearly with the end slope
    (z'' = z''' = 0 there), so z and z' stay continuous at the ends while z''
    and z''' drop to zero: a bounded, predictable extrapolation rather than a
    quintic that diverges.  The spline and its derivative splines are built once;
    evaluation uses their piecewise-polynomial coefficients (few numpy ops for
    :meth:`eval`, a bisection and Horner sums for :meth:`eval_scalar`).
    """

    __slots__ = (
        '_breaks',
        '_breaks_list',
        '_coef_rows',
        '_points',
        '_powers',
        '_source',
        '_splines',
        '_table',
        '_y_max',
        '_y_min',
    )

    def __init__(self, points: npt.ArrayLike, *, source: str | None = None) -> None:
        """Build the spline from an (n, 2) array-like of (y [m], z [m]), n >= 6; source names the origin."""
        try:
            pts = np.array(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            msg = f'points must be an (n, 2) array of numbers (y, z) in m: {exc}'
            raise ParameterError(msg) from exc
        if pts.ndim != 2 or pts.shape[1] != 2:
            msg = f'points must have shape (n, 2) of (y, z) in m, got shape {pts.shape}'
            raise ParameterError(msg)
        if pts.shape[0] < _MIN_TABLE_POINTS:
            msg = (
                f'points needs at least {_MIN_TABLE_POINTS} (y, z) rows for a degree-'
                f'{_SPLINE_DEGREE} spline, got {pts.shape[0]}'
            )
            raise ParameterError(msg)
        bad = ~np.isfinite(pts).all(axis=1)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            msg = f'points must be finite, row {row} is {pts[row].tolist()!r}'
            raise ParameterError(msg)
        pts = pts[np.argsort(pts[:, 0], kind='stable')]
        dup = np.flatnonzero(np.diff(pts[:, 0]) <= 0.0)
        if dup.size:
            msg = f'points must have distinct y, y = {pts[dup[0], 0]!r} m appears more than once'
            raise ParameterError(msg)
        pts.setflags(write=False)
        self._points = pts
        self._source = source
        y_pts = pts[:, 0]
        spline = make_interp_spline(y_pts, pts[:, 1], k=_SPLINE_DEGREE)
        self._splines: tuple[BSpline, BSpline, BSpline, BSpline] = (
            spline,
            spline.derivative(1),
            spline.derivative(2),
            spline.derivative(3),
        )
        self._y_min = float(y_pts[0])
        self._y_max = float(y_pts[-1])

        # Piecewise-polynomial form on the non-empty knot intervals, ascending powers:
        # on piece i, z(y) = sum_j a[i, j] (y - breaks[i])^j.
        pp = PPoly.from_spline(spline)
        keep = np.flatnonzero(np.diff(pp.x) > 0.0)
        breaks = np.ascontiguousarray(pp.x[keep])
        asc = np.ascontiguousarray(pp.c[::-1, keep].T)  # (pieces, 6)
        n_pieces = asc.shape[0]
        n_coef = _SPLINE_DEGREE + 1
        # table[i, nu, j]: coefficient of (y - breaks[i])^j in the nu-th derivative.
        table = np.zeros((n_pieces, 4, n_coef))
        for nu in range(4):
            j = np.arange(n_coef - nu)
            factor = np.ones(n_coef - nu)
            for m in range(nu):
                factor *= j + nu - m
            table[:, nu, : n_coef - nu] = asc[:, nu:] * factor
        self._breaks = breaks
        self._breaks_list = [float(b) for b in breaks]
        self._table = table
        self._powers = np.arange(n_coef, dtype=np.float64)
        self._coef_rows = [tuple(float(c) for c in row.reshape(-1)) for row in table]

    @classmethod
    def from_csv(cls, path: str | PathLike[str]) -> TableSlope:
        """Read two comma-separated columns y [m], z [m], with an optional header row.

        Blank lines and '#' comments are skipped.  A missing or unreadable file,
        non-numeric data, a row without exactly two columns, or points the
        spline rejects raise ParameterError naming the file.
        """
        file = Path(path)
        try:
            text = file.read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError) as exc:
            msg = f'terrain table file {str(file)!r} cannot be read: {exc}'
            raise ParameterError(msg) from exc
        lines = [ln for ln in text.splitlines() if ln.split('#', 1)[0].strip()]
        if lines and not _is_numeric_row(lines[0]):
            lines = lines[1:]  # header row
        if not lines:
            msg = f'terrain table file {str(file)!r} holds no (y, z) rows'
            raise ParameterError(msg)
        try:
            data = np.loadtxt(lines, delimiter=',', comments='#', ndmin=2, dtype=np.float64)
        except ValueError as exc:
            msg = f'terrain table file {str(file)!r} is malformed (expected two columns y,z in m): {exc}'
            raise ParameterError(msg) from exc
        if data.shape[1] != 2:
            msg = (
                f'terrain table file {str(file)!r} must have exactly two columns y,z in m, '
                f'got {data.shape[1]}'
            )
            raise ParameterError(msg)
        try:
            return cls(data, source=str(file))
        except ParameterError as exc:
            msg = f'terrain table file {str(file)!r}: {exc}'
            raise ParameterError(msg) from exc

    @property
    def points(self) -> FloatArray:
        """The surveyed points, an (n, 2) array of y [m], z [m] sorted by y (read-only)."""
        return self._points

    @property
    def y_range(self) -> tuple[float, float]:
        """(y_min, y_max) [m] of the surveyed points; linear extension outside."""
        return (self._y_min, self._y_max)

    @property
    def splines(self) -> tuple[BSpline, BSpline, BSpline, BSpline]:
        """The spline of z [m] and its first three derivative splines, valid in y_range."""
        return self._splines

    @property
    def source(self) -> str | None:
        """Where the points came from (a file path), if known."""
        return self._source

    def eval(self, y: npt.ArrayLike) -> TerrainArrays:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) at y [m], arrays of y's shape."""
        flat, shape = _flat(y)
        yc = np.minimum(np.maximum(flat, self._y_min), self._y_max)
        # breaks holds the left ends only, so for y_min <= yc <= y_max (and NaN) idx is in range.
        idx = np.searchsorted(self._breaks, yc, side='right') - 1
        dt = yc - self._breaks[idx]
        vals = (self._table.take(idx, axis=0) @ (dt[:, None] ** self._powers)[:, :, None])[:, :, 0]
        slope = vals[:, 1]
        curv = vals[:, 2:] * ((flat >= self._y_min) & (flat <= self._y_max))[:, None]
        return (
            (vals[:, 0] + slope * (flat - yc)).reshape(shape),
            slope.reshape(shape),
            curv[:, 0].reshape(shape),
            curv[:, 1].reshape(shape),
        )

    def eval_scalar(self, y: float) -> TerrainScalars:
        """Return (z [m], z' [1], z'' [1/m], z''' [1/m^2]) at one y [m] as floats."""
        outside = True
        if y < self._y_min:
            yc = self._y_min
        elif y > self._y_max:
            yc = self._y_max
        else:
            yc = y
            outside = False
        i = bisect.bisect_right(self._breaks_list, yc) - 1  # in range, as in eval
        t = yc - self._breaks_list[i]
        a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, _, c0, c1, c2, c3, _, _, e0, e1, e2, _, _, _ = (
            self._coef_rows[i]
        )
        z = a0 + t * (a1 + t * (a2 + t * (a3 + t * (a4 + t * a5))))
        dz = b0 + t * (b1 + t * (b2 + t * (b3 + t * b4)))
        if outside:
            return (z + dz * (y - yc), dz, 0.0, 0.0)
        return (z, dz, c0 + t * (c1 + t * (c2 + t * c3)), e0 + t * (e1 + t * e2))

    def height(self, y: npt.ArrayLike) -> FloatArray:
        """Return the height z [m] at y [m], an array of y's shape."""
        return self.eval(y)[0]

    def grade(self, y: npt.ArrayLike) -> FloatArray:
        """Return the grade dz/dy [1] at y [m], an array of y's shape."""
        return self.eval(y)[1]

    def describe(self) -> str:
        """Return a one-line summary (points, y and z ranges in m, source) for logs and the CLI."""
        z = self._points[:, 1]
        text = (
            f'table slope: {self._points.shape[0]} points, y in [{self._y_min:g}, {self._y_max:g}] m, '
            f'z in [{float(z.min()):g}, {float(z.max()):g}] m, quintic spline, linear outside'
        )
        if self._source is not None:
            text += f' (from {self._source})'
        return text

    def __repr__(self) -> str:
        """Return a summary: number of points, y range [m] and source."""
        src = f', source={self._source!r}' if self._source is not None else ''
        return (
            f'TableSlope(<{self._points.shape[0]} points, y in '
            f'[{self._y_min!r}, {self._y_max!r}] m>{src})'
        )


def _is_numeric_row(line: str) -> bool:
    """Return whether every comma-separated field of a CSV line parses as a number (y, z in m)."""
    fields = line.split('#', 1)[0].split(',')
    try:
        for field in fields:
            float(field)
    except ValueError:
        return False
    return True


_CONFIG_KEYS: dict[str, frozenset[str]] = {
    'sigmoid': frozenset({'kind', 'height', 'steepness', 'center'}),
    'flat': frozenset({'kind'}),
    'table': frozenset({'kind', 'points', 'file'}),
}


def terrain_from_config(cfg: Mapping[str, object], base_dir: Path | None = None) -> Terrain:
    """Build a terrain from a config mapping; lengths in m, steepness in 1/m.

    cfg['kind'] is 'sigmoid' (optional height [m], steepness [1/m] > 0,
    center [m]; defaults 0.3, 2.0, 3.0), 'flat', or 'table' with exactly one of
    'points' ([[y, z], ...] in m) or 'file' (a CSV path of y,z in m, relative
    paths resolved against base_dir, else the working directory).  An unknown
    kind, unknown keys or bad values raise ParameterError.
    """
    if not isinstance(cfg, Mapping):
        msg = f'terrain config must be a mapping, got {type(cfg).__name__}'
        raise ParameterError(msg)
    if 'kind' not in cfg:
        msg = f"terrain config needs 'kind', one of {sorted(_CONFIG_KEYS)}, got keys {sorted(map(str, cfg))}"
        raise ParameterError(msg)
    kind = cfg['kind']
    if not isinstance(kind, str) or kind not in _CONFIG_KEYS:
        msg = f'terrain kind must be one of {sorted(_CONFIG_KEYS)}, got {kind!r}'
        raise ParameterError(msg)
    unknown = sorted(str(key) for key in cfg if key not in _CONFIG_KEYS[kind])
    if unknown:
        allowed = sorted(_CONFIG_KEYS[kind] - {'kind'})
        msg = f'unknown key(s) {unknown} for terrain kind {kind!r} (allowed: {allowed})'
        raise ParameterError(msg)
    if kind == 'flat':
        return FlatGround()
    if kind == 'sigmoid':
        return SigmoidSlope(
            height=_finite('terrain height', cfg.get('height', 0.3)),
            steepness=_finite('terrain steepness', cfg.get('steepness', 2.0)),
            center=_finite('terrain center', cfg.get('center', 3.0)),
        )
    has_points = 'points' in cfg
    has_file = 'file' in cfg
    if has_points == has_file:
        msg = "terrain kind 'table' needs exactly one of 'points' or 'file'"
        raise ParameterError(msg)
    if has_points:
        points = cfg['points']
        if isinstance(points, (str, bytes)) or not isinstance(points, (list, tuple, np.ndarray)):
            msg = f"terrain 'points' must be a list of [y, z] pairs in m, got {points!r}"
            raise ParameterError(msg)
        return TableSlope(points)
    file = cfg['file']
    if not isinstance(file, (str, PathLike)):
        msg = f"terrain 'file' must be a path string, got {file!r}"
        raise ParameterError(msg)
    path = Path(file)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    return TableSlope.from_csv(path)
