"""Normalised muscle force curves and the tendon force–strain relation.

The three fibre curves are given as points (the paper's last appendix, identical to the
``muscleDefault`` curves of the CEINMS subject files, after Zajac 1989):

* active force–length ``f_l(l̃)``, ``l̃ = l / L_opt``;
* passive force–length ``f_p(l̃)``;
* force–velocity ``f_v(ṽ)``, ``ṽ = v / (10 · L_opt)`` (shortening negative).

Two interpolants pass through those points:

``"pchip"`` (nmbc's default)
    Piecewise cubic Hermite with Fritsch–Carlson/Butland slopes (``scipy.interpolate.
    PchipInterpolator``). It is C¹ (continuous value and slope, so Brent's method and the joint
    stiffness see a continuous function and derivative) and *shape preserving*: between points where
    the data are monotone it is monotone, and it never leaves the range of neighbouring points.
    With these points that matters: the C² spline below rings around the clustered points (0.401,
    0.402, 0.4035 and 1.62, 1.621 in ``f_l``; 0.998, 0.999, 1 in ``f_p``), giving a *negative*
    passive force just below optimal length and active-force bumps outside the plateau (see
    ``docs/model.md``).

``"fmm"`` (CEINMS-compatible)
    The C² cubic spline of Forsythe, Malcolm and Moler (1977), whose end conditions match the third
    derivative at each end to that of the cubic through the four end points. This is the spline
    CEINMS and CEINMS-RT build for every curve (``lib/Curve/Curve.cpp``); use it to reproduce them.

Both are evaluated as plain piecewise cubics, held constant outside the points (as CEINMS does).

The tendon relation (Appendix C, after Zajac 1989 and Winby et al. 2008), strain ``ε = (l_t −
L_slack)/L_slack``::

    F̄_t = 0.06142 · (exp(124.929 ε) − 1)     for 0 < ε ≤ 0.0127 (toe region)
    F̄_t = k_lin · (ε − 0.0127) + F̄_t(0.0127)  for ε > 0.0127 (linear region)
    F̄_t = 0                                   for ε ≤ 0 (slack)

The published linear part ``37.5 ε − 0.2375`` is the rounded tangent of the exponential at the
join (it lies 4.6e-6 below the exponential there, so the two published pieces do not meet). nmbc
uses the exact tangent, ``k_lin = 0.06142 · 124.929 · e^{124.929 · 0.0127} = 37.4994``, which makes
the relation continuous with a continuous slope at 1.27 % and stays within 6e-5 F_max of the
published line up to 10 % strain. CEINMS-RT instead interpolates 17 points of the relation with
the FMM spline (``TendonSplinePoints`` in ``ElasticTendon_BiSec.cpp``); its single cubic from
1.23 % to 920 % strain bows away from the line (+0.056 F_max at 5 % strain) and rings slightly
below zero when slack; ``tendon="ceinms"`` reproduces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from nmbc.errors import ConfigError

__all__ = [
    "ACTIVE_FORCE_LENGTH",
    "CEINMS_TENDON_POINTS",
    "FORCE_VELOCITY",
    "PASSIVE_FORCE_LENGTH",
    "TENDON_TOE_STRAIN",
    "CurveSet",
    "PiecewiseCubic",
    "fmm_spline",
    "pchip_spline",
    "tendon_force",
    "tendon_stiffness",
]

Interpolation = Literal["pchip", "fmm"]
TendonKind = Literal["analytic", "ceinms"]

#: Active force–length points (x: l/L_opt, y: F/F_max); paper, last appendix.
ACTIVE_FORCE_LENGTH = (
    (-5, 0, 0.401, 0.402, 0.4035, 0.52725, 0.62875, 0.71875, 0.86125, 1.045, 1.2175, 1.43875,
     1.61875, 1.62, 1.621, 2.2, 5),
    (0, 0, 0, 0, 0, 0.226667, 0.636667, 0.856667, 0.95, 0.993333, 0.77, 0.246667, 0, 0, 0, 0, 0),
)  # fmt: skip
#: Passive force–length points (x: l/L_opt, y: F/F_max).
PASSIVE_FORCE_LENGTH = (
    (-5, 0.998, 0.999, 1, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.601, 1.602, 5),
    (0, 0, 0, 0, 0.035, 0.12, 0.26, 0.55, 1.17, 2, 2, 2, 2),
)
#: Force–velocity points (x: v/(10 L_opt), shortening negative; y: F/F_iso).
FORCE_VELOCITY = (
    (-10, -1, -0.6, -0.3, -0.1, 0, 0.1, 0.3, 0.6, 0.8, 10),
    (0, 0, 0.08, 0.2, 0.55, 1, 1.4, 1.6, 1.7, 1.75, 1.75),
)
#: CEINMS-RT's tendon force–strain points (x: strain, y: F/F_max), interpolated with FMM.
CEINMS_TENDON_POINTS = (
    (-10, -0.002, -0.001, 0, 0.00131, 0.00281, 0.00431, 0.00581, 0.00731, 0.00881, 0.0103,
     0.0118, 0.0123, 9.2, 9.201, 9.202, 20),
    (0, 0, 0, 0, 0.0108, 0.0257, 0.0435, 0.0652, 0.0915, 0.123, 0.161, 0.208, 0.227, 345, 345,
     345, 345),
)  # fmt: skip

#: Strain where the tendon's toe region ends (1.27 %).
TENDON_TOE_STRAIN = 0.0127
TENDON_TOE_SCALE = 0.06142
TENDON_TOE_RATE = 124.929
#: Force and slope of the exponential at the join; the linear part is its tangent.
TENDON_JOIN_FORCE = TENDON_TOE_SCALE * math.expm1(TENDON_TOE_RATE * TENDON_TOE_STRAIN)
TENDON_LINEAR_SLOPE = (
    TENDON_TOE_SCALE * TENDON_TOE_RATE * math.exp(TENDON_TOE_RATE * TENDON_TOE_STRAIN)
)


@dataclass(frozen=True)
class PiecewiseCubic:
    """A piecewise cubic through points, held constant outside them.

    Attributes
    ----------
    x
        Break points, strictly increasing, shape ``(n,)``.
    coefficients
        Shape ``(n - 1, 4)``: on ``[x[k], x[k+1]]`` the value is
        ``c0 + c1·d + c2·d² + c3·d³`` with ``d = x - x[k]``.
    kind
        ``"pchip"`` or ``"fmm"`` (how the coefficients were made).
    """

    x: np.ndarray
    coefficients: np.ndarray
    kind: str = "pchip"

    @property
    def y(self) -> np.ndarray:
        """Values at the break points."""
        last = self.coefficients[-1]
        h = self.x[-1] - self.x[-2]
        end = last[0] + h * (last[1] + h * (last[2] + h * last[3]))
        return np.append(self.coefficients[:, 0], end)

    def _locate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.clip(np.searchsorted(self.x, x, side="right") - 1, 0, self.x.size - 2)
        return k, x - self.x[k]

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        """Value at ``x`` (constant beyond the first and last points)."""
        xa = np.asarray(x, dtype=float)
        xc = np.clip(xa, self.x[0], self.x[-1])
        k, d = self._locate(xc)
        c = self.coefficients[k]
        return c[..., 0] + d * (c[..., 1] + d * (c[..., 2] + d * c[..., 3]))

    def derivative(self, x: np.ndarray | float) -> np.ndarray:
        """Slope at ``x`` (zero beyond the first and last points)."""
        xa = np.asarray(x, dtype=float)
        inside = (xa >= self.x[0]) & (xa <= self.x[-1])
        k, d = self._locate(np.clip(xa, self.x[0], self.x[-1]))
        c = self.coefficients[k]
        return np.where(inside, c[..., 1] + d * (2 * c[..., 2] + 3 * d * c[..., 3]), 0.0)


def _check_points(x: np.ndarray, y: np.ndarray, what: str) -> None:
    if x.ndim != 1 or x.shape != y.shape:
        raise ConfigError(f"{what}: x and y must be 1-D and of equal length")
    if x.size < 4:
        raise ConfigError(f"{what}: a curve needs at least 4 points, got {x.size}")
    if not np.all(np.isfinite(x)) or not np.all(np.isfinite(y)):
        raise ConfigError(f"{what}: points must be finite numbers")
    if np.any(np.diff(x) <= 0):
        raise ConfigError(f"{what}: x points must be strictly increasing")


def pchip_spline(x, y, what: str = "curve") -> PiecewiseCubic:
    """Shape-preserving C¹ cubic through the points: ``scipy.interpolate.PchipInterpolator``'s.

    The slopes and coefficients are computed here with the same operations in the same order as
    scipy's ``PchipInterpolator`` and ``CubicHermiteSpline`` (so the numbers are scipy's to the
    bit, ``tests/muscle/test_muscle_curves.py``): importing ``scipy.interpolate`` takes 0.7 s,
    more than everything else a model command does before its first frame.
    """
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    _check_points(xa, ya, what)
    hk = xa[1:] - xa[:-1]
    mk = (ya[1:] - ya[:-1]) / hk
    # Interior slopes: 0 at a local extremum or a flat side, else the weighted harmonic mean.
    smk = np.sign(mk)
    condition = (smk[1:] != smk[:-1]) | (mk[1:] == 0) | (mk[:-1] == 0)
    w1 = 2 * hk[1:] + hk[:-1]
    w2 = hk[1:] + 2 * hk[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        whmean = (w1 / mk[:-1] + w2 / mk[1:]) / (w1 + w2)
    dk = np.zeros_like(ya)
    dk[1:-1][~condition] = 1.0 / whmean[~condition]
    dk[0] = _pchip_end_slope(hk[0], hk[1], mk[0], mk[1])
    dk[-1] = _pchip_end_slope(hk[-1], hk[-2], mk[-1], mk[-2])
    # The cubic Hermite pieces (ascending powers of x - x_k).
    dx = np.diff(xa)
    slope = np.diff(ya) / dx
    t = (dk[:-1] + dk[1:] - 2 * slope) / dx
    c = np.empty((xa.size - 1, 4))
    c[:, 0] = ya[:-1]
    c[:, 1] = dk[:-1]
    c[:, 2] = (slope - dk[:-1]) / dx - t
    c[:, 3] = t / dx
    return PiecewiseCubic(xa, c, "pchip")


def _pchip_end_slope(h0: float, h1: float, m0: float, m1: float) -> float:
    """PCHIP's one-sided three-point end slope, shape-preserving (scipy's ``_edge_case``)."""
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    if np.sign(d) != np.sign(m0):
        return 0.0
    if (np.sign(m0) != np.sign(m1)) and (abs(d) > 3.0 * abs(m0)):
        return 3.0 * m0
    return d


def fmm_spline(x, y, what: str = "curve") -> PiecewiseCubic:
    """C² cubic spline with Forsythe–Malcolm–Moler end conditions (as CEINMS builds its curves).

    The end conditions make the spline's third derivative at ``x[0]`` (``x[-1]``) equal to that of
    the cubic interpolating the first (last) four points.
    """
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    _check_points(xa, ya, what)
    n = xa.size
    h = np.diff(xa)
    dd1 = np.diff(ya) / h  # first divided differences
    # Unknowns sigma_k = s''(x_k)/6 (the FMM formulation); interior rows are the C² conditions
    # h_{k-1} σ_{k-1} + 2(h_{k-1}+h_k) σ_k + h_k σ_{k+1} = dd1_k − dd1_{k-1}.
    a = np.zeros((n, n))
    rhs = np.zeros(n)
    for k in range(1, n - 1):
        a[k, k - 1] = h[k - 1]
        a[k, k] = 2.0 * (h[k - 1] + h[k])
        a[k, k + 1] = h[k]
        rhs[k] = dd1[k] - dd1[k - 1]
    # Third derivative 6(σ1 − σ0)/h0 equals 6·f[x0..x3]; likewise at the right end.
    dd2 = np.diff(dd1) / (xa[2:] - xa[:-2])
    dd3 = np.diff(dd2) / (xa[3:] - xa[:-3])
    a[0, 0], a[0, 1] = -h[0], h[0]
    rhs[0] = h[0] ** 2 * dd3[0]
    a[-1, -2], a[-1, -1] = h[-1], -h[-1]
    rhs[-1] = -(h[-1] ** 2) * dd3[-1]
    sigma = _solve_tridiagonal(np.diag(a, -1), np.diag(a), np.diag(a, 1), rhs, what)
    c = np.empty((n - 1, 4))
    c[:, 0] = ya[:-1]
    c[:, 1] = dd1 - h * (sigma[1:] + 2.0 * sigma[:-1])
    c[:, 2] = 3.0 * sigma[:-1]
    c[:, 3] = (sigma[1:] - sigma[:-1]) / h
    return PiecewiseCubic(xa, c, "fmm")


def _solve_tridiagonal(
    dl: np.ndarray, d: np.ndarray, du: np.ndarray, b: np.ndarray, what: str
) -> np.ndarray:
    """``x`` with ``A x = b``, ``A`` tridiagonal (sub-, main and super-diagonal ``dl, d, du``).

    LAPACK's ``dgtsv`` (Gaussian elimination with partial pivoting), step for step, which is what
    ``scipy.linalg.solve_banded((1, 1), ...)`` calls: the same numbers, without importing
    ``scipy.linalg`` (0.4 s) for a system of a dozen unknowns.
    """
    dl, d, du, x = (list(map(float, v)) for v in (dl, d, du, b))
    du.append(0.0)
    n = len(d)
    for i in range(n - 1):
        if abs(d[i]) >= abs(dl[i]):  # no row interchange
            if d[i] == 0.0:
                raise ConfigError(f"{what}: the spline's equations are singular")
            fact = dl[i] / d[i]
            d[i + 1] = d[i + 1] - fact * du[i]
            x[i + 1] = x[i + 1] - fact * x[i]
            dl[i] = 0.0
        else:  # interchange rows i and i + 1
            fact = d[i] / dl[i]
            d[i] = dl[i]
            temp = d[i + 1]
            d[i + 1] = du[i] - fact * temp
            if i < n - 2:
                dl[i] = du[i + 1]
                du[i + 1] = -fact * dl[i]
            du[i] = temp
            temp = x[i]
            x[i] = x[i + 1]
            x[i + 1] = temp - fact * x[i + 1]
    if d[n - 1] == 0.0:
        raise ConfigError(f"{what}: the spline's equations are singular")
    x[n - 1] = x[n - 1] / d[n - 1]
    if n > 1:
        x[n - 2] = (x[n - 2] - du[n - 2] * x[n - 1]) / d[n - 2]
    for i in range(n - 3, -1, -1):
        x[i] = (x[i] - du[i] * x[i + 1] - dl[i] * x[i + 2]) / d[i]
    return np.array(x)


def _spline(kind: str, points, what: str) -> PiecewiseCubic:
    if kind == "pchip":
        return pchip_spline(points[0], points[1], what)
    if kind == "fmm":
        return fmm_spline(points[0], points[1], what)
    raise ConfigError(f"unknown curve interpolation '{kind}' (pchip or fmm)")


def tendon_force(strain: np.ndarray | float) -> np.ndarray:
    """Normalised tendon force of the appendix's relation (see the module docstring)."""
    e = np.asarray(strain, dtype=float)
    toe = TENDON_TOE_SCALE * np.expm1(TENDON_TOE_RATE * np.clip(e, 0.0, TENDON_TOE_STRAIN))
    lin = TENDON_JOIN_FORCE + TENDON_LINEAR_SLOPE * (e - TENDON_TOE_STRAIN)
    return np.where(e <= 0.0, 0.0, np.where(e <= TENDON_TOE_STRAIN, toe, lin))


def tendon_stiffness(strain: np.ndarray | float) -> np.ndarray:
    """dF̄_t/dε of :func:`tendon_force`."""
    e = np.asarray(strain, dtype=float)
    toe = (
        TENDON_TOE_SCALE
        * TENDON_TOE_RATE
        * np.exp(TENDON_TOE_RATE * np.clip(e, 0.0, TENDON_TOE_STRAIN))
    )
    return np.where(e <= 0.0, 0.0, np.where(e <= TENDON_TOE_STRAIN, toe, TENDON_LINEAR_SLOPE))


@dataclass(frozen=True)
class CurveSet:
    """The four curves a muscle-tendon unit uses, ready for the kernels.

    Attributes
    ----------
    active, passive, velocity
        Fibre curves.
    tendon
        ``None`` for the analytic tendon relation, else the CEINMS spline.
    """

    active: PiecewiseCubic
    passive: PiecewiseCubic
    velocity: PiecewiseCubic
    tendon: PiecewiseCubic | None = None

    @classmethod
    def build(
        cls,
        interpolation: Interpolation = "pchip",
        tendon: TendonKind = "analytic",
        active=ACTIVE_FORCE_LENGTH,
        passive=PASSIVE_FORCE_LENGTH,
        velocity=FORCE_VELOCITY,
    ) -> CurveSet:
        """Curves through the given points (the paper's by default)."""
        if tendon not in ("analytic", "ceinms"):
            raise ConfigError(f"unknown tendon curve '{tendon}' (analytic or ceinms)")
        return cls(
            _spline(interpolation, active, "active force-length curve"),
            _spline(interpolation, passive, "passive force-length curve"),
            _spline(interpolation, velocity, "force-velocity curve"),
            fmm_spline(*CEINMS_TENDON_POINTS, "CEINMS tendon curve")
            if tendon == "ceinms"
            else None,
        )

    def tendon_force(self, strain: np.ndarray | float) -> np.ndarray:
        """Normalised tendon force at ``strain``."""
        if self.tendon is None:
            return tendon_force(strain)
        return self.tendon(strain)

    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(breaks[4, m], coefficients[4, m-1, 4], sizes[4])`` for the kernels.

        Rows: active, passive, velocity, tendon (the tendon row is empty, size 0, for the analytic
        relation). Unused trailing entries are zero.
        """
        curves = [self.active, self.passive, self.velocity, self.tendon]
        m = max(c.x.size for c in curves if c is not None)
        breaks = np.zeros((4, m))
        coefs = np.zeros((4, m - 1, 4))
        sizes = np.zeros(4, dtype=np.int64)
        for r, c in enumerate(curves):
            if c is None:
                continue
            breaks[r, : c.x.size] = c.x
            coefs[r, : c.x.size - 1] = c.coefficients
            sizes[r] = c.x.size
        return breaks, coefs, sizes
