"""Slow, obvious twins of the muscle kernels (pure Python, numpy and scipy).

Nothing here imports ``nmbc.muscle._kernels``: each function restates the equations of
``docs/model.md`` directly, so agreement with the kernels is a real check.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from scipy.interpolate import PchipInterpolator, PPoly
from scipy.optimize import brentq
from scipy.signal import lfilter

# The paper's points (last appendix), restated here rather than imported.
ACTIVE = (
    [-5, 0, 0.401, 0.402, 0.4035, 0.52725, 0.62875, 0.71875, 0.86125, 1.045, 1.2175, 1.43875,
     1.61875, 1.62, 1.621, 2.2, 5],
    [0, 0, 0, 0, 0, 0.226667, 0.636667, 0.856667, 0.95, 0.993333, 0.77, 0.246667, 0, 0, 0, 0, 0],
)  # fmt: skip
PASSIVE = (
    [-5, 0.998, 0.999, 1, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.601, 1.602, 5],
    [0, 0, 0, 0, 0.035, 0.12, 0.26, 0.55, 1.17, 2, 2, 2, 2],
)
VELOCITY = (
    [-10, -1, -0.6, -0.3, -0.1, 0, 0.1, 0.3, 0.6, 0.8, 10],
    [0, 0, 0.08, 0.2, 0.55, 1, 1.4, 1.6, 1.7, 1.75, 1.75],
)
CEINMS_TENDON = (
    [-10, -0.002, -0.001, 0, 0.00131, 0.00281, 0.00431, 0.00581, 0.00731, 0.00881, 0.0103,
     0.0118, 0.0123, 9.2, 9.201, 9.202, 20],
    [0, 0, 0, 0, 0.0108, 0.0257, 0.0435, 0.0652, 0.0915, 0.123, 0.161, 0.208, 0.227, 345, 345,
     345, 345],
)  # fmt: skip


def _exact(v) -> Fraction:
    """The exact rational value of the float the kernel sees (no decimal rounding assumed)."""
    return Fraction(float(v))


def _solve_exact(a: list[dict[int, Fraction]], b: list[Fraction]) -> list[Fraction]:
    """Gaussian elimination over the rationals on a sparse system (rows as {column: value})."""
    n = len(b)
    rows = [dict(r) for r in a]
    rhs = list(b)
    for k in range(n):
        pivot = next(i for i in range(k, n) if rows[i].get(k, 0) != 0)
        rows[k], rows[pivot] = rows[pivot], rows[k]
        rhs[k], rhs[pivot] = rhs[pivot], rhs[k]
        pk = rows[k][k]
        for i in range(k + 1, n):
            f = rows[i].get(k)
            if not f:
                continue
            factor = f / pk
            for j, v in rows[k].items():
                rows[i][j] = rows[i].get(j, 0) - factor * v
            rhs[i] -= factor * rhs[k]
    x = [Fraction(0)] * n
    for k in range(n - 1, -1, -1):
        s = rhs[k] - sum(v * x[j] for j, v in rows[k].items() if j > k)
        x[k] = s / rows[k][k]
    return x


def fmm_dense(x, y) -> PPoly:
    """FMM cubic spline by solving all 4(n−1) coefficient conditions at once, exactly.

    Conditions: interpolation at both ends of every piece, continuity of s' and s'' at interior
    points, and s'''(x0) = 6 f[x0..x3], s'''(x_{n-1}) = 6 f[x_{n-4}..x_{n-1}]. The system is
    badly conditioned in floating point (pieces from 1e-3 to 5 wide: a float solve's slopes are
    good to only ~1e-9, the size of the kernel tests' tolerance), so it is solved over the
    rationals (``fractions``) from the exact values of the float points; only the final
    coefficients are rounded to float, which leaves the reference good to a few ulps.
    """
    xs = [_exact(v) for v in x]
    ys = [_exact(v) for v in y]
    n = len(xs)
    m = n - 1
    rows: list[dict[int, Fraction]] = []
    rhs: list[Fraction] = []

    def col(k, p):  # coefficient of d^p on piece k
        return 4 * k + p

    for k in range(m):
        h = xs[k + 1] - xs[k]
        rows.append({col(k, 0): Fraction(1)})
        rhs.append(ys[k])
        rows.append({col(k, p): h**p for p in range(4)})
        rhs.append(ys[k + 1])
    for k in range(m - 1):
        h = xs[k + 1] - xs[k]
        # s'_k(h) = s'_{k+1}(0)
        rows.append({col(k, 1): Fraction(1), col(k, 2): 2 * h, col(k, 3): 3 * h * h,
                     col(k + 1, 1): Fraction(-1)})  # fmt: skip
        rhs.append(Fraction(0))
        # s''_k(h) = s''_{k+1}(0)
        rows.append({col(k, 2): Fraction(2), col(k, 3): 6 * h, col(k + 1, 2): Fraction(-2)})
        rhs.append(Fraction(0))

    def dd3(px, py):
        # Third divided difference by the recursive table.
        table = list(py)
        for order in range(1, 4):
            table = [(table[i + 1] - table[i]) / (px[i + order] - px[i]) for i in range(4 - order)]
        return table[0]

    rows.append({col(0, 3): Fraction(6)})
    rhs.append(6 * dd3(xs[:4], ys[:4]))
    rows.append({col(m - 1, 3): Fraction(6)})
    rhs.append(6 * dd3(xs[-4:], ys[-4:]))
    c = np.array([float(v) for v in _solve_exact(rows, rhs)]).reshape(m, 4)
    return PPoly(c[:, ::-1].T.copy(), np.asarray(x, float), extrapolate=False)


def curve(points, kind: str):
    """A callable with constant extrapolation: PCHIP (scipy) or dense FMM."""
    x, y = (np.asarray(p, float) for p in points)
    f = PchipInterpolator(x, y, extrapolate=False) if kind == "pchip" else fmm_dense(x, y)
    df = f.derivative()

    def value(v):
        return float(f(min(max(v, x[0]), x[-1])))

    def slope(v):
        return 0.0 if (v < x[0] or v > x[-1]) else float(df(v))

    value.slope = slope
    return value


def tendon_force(eps: float) -> float:
    """Appendix C: exponential toe below 1.27 % strain, then its tangent line."""
    if eps <= 0:
        return 0.0
    if eps <= 0.0127:
        return 0.06142 * (math.exp(124.929 * eps) - 1.0)
    f0 = 0.06142 * (math.exp(124.929 * 0.0127) - 1.0)
    k = 0.06142 * 124.929 * math.exp(124.929 * 0.0127)
    return f0 + k * (eps - 0.0127)


def activation(u: float, e: float) -> float:
    """(e^{E u} − 1)/(e^{E} − 1), with its limit u at E = 0 (expm1 keeps small E exact)."""
    if e == 0:
        return u
    return math.expm1(e * u) / math.expm1(e)


def neural(e: np.ndarray, c1: float, c2: float) -> np.ndarray:
    """u_n = α e_n − β1 u_{n−1} − β2 u_{n−2} via scipy.signal.lfilter, started at rest at e_0."""
    b1, b2 = c1 + c2, c1 * c2
    alpha = 1 + b1 + b2
    # Initial conditions for a steady input e_0 (lfilter's transposed direct form II state).
    zi = np.array([e[0] * (1 - alpha), -b2 * e[0]])
    out, _ = lfilter([alpha], [1.0, b1, b2], e, zi=zi)
    return out


class Muscle:
    """One Hill-type unit, written out plainly (SI units, pennation in rad)."""

    def __init__(self, fmax, lopt, lts, penn, damping=0.0, strength=1.0, kind="pchip",
                 tendon="analytic", shift=0.0, vmax=10.0):  # fmt: skip
        self.fmax = fmax * strength
        self.lopt = lopt
        self.lts = lts
        self.penn = penn
        self.damping = damping
        self.shift = shift
        self.vmax = vmax
        self.fl = curve(ACTIVE, kind)
        self.fp = curve(PASSIVE, kind)
        self.fv = curve(VELOCITY, kind)
        if tendon == "analytic":
            self.ft = tendon_force
        elif tendon == "ceinms":
            self.ft = curve(CEINMS_TENDON, "fmm")
        else:
            self.ft = tendon  # any callable strain -> normalised force

    def thickness(self):
        return self.lopt * math.sin(self.penn)

    def cos_alpha(self, length):
        s = min(max(self.thickness() / length, 0.0), 1.0)
        return math.sqrt(1 - s * s)

    def lopt_a(self, a):
        return self.lopt * (self.shift * (1 - a) + 1)

    def vnorm(self, v):
        x = max(min(v / self.lopt, self.vmax), -self.vmax)
        return x / self.vmax

    def fibre_force(self, length, v, a):
        """Normalised fibre force (before the cos α projection)."""
        vt = self.vnorm(v)
        return (
            self.fl(length / self.lopt_a(a)) * self.fv(vt) * a
            + self.fp(length / self.lopt)
            + self.damping * vt
        )

    def stiff_length(self, lmt):
        return math.hypot(lmt - self.lts, self.thickness())

    def residual(self, length, lmt, a, l_prev=None, dt=None):
        v = 0.0 if l_prev is None else (length - l_prev) / dt
        c = self.cos_alpha(length)
        eps = (lmt - length * c - self.lts) / self.lts
        return self.ft(eps) - self.fibre_force(length, v, a) * c

    def equilibrium(self, lmt, a, l_prev=None, dt=None, xtol=1e-12):
        """Fibre length by scipy's brentq on the bracket [0.2, 2] L_opt (None if no root)."""
        lo, hi = 0.2 * self.lopt, 2.0 * self.lopt
        f_lo = self.residual(lo, lmt, a, l_prev, dt)
        f_hi = self.residual(hi, lmt, a, l_prev, dt)
        if f_lo * f_hi > 0:
            return None
        return brentq(self.residual, lo, hi, args=(lmt, a, l_prev, dt), xtol=xtol, rtol=1e-15)

    def tendon_force_n(self, length, lmt):
        c = self.cos_alpha(length)
        return self.ft((lmt - length * c - self.lts) / self.lts)

    def force_elastic(self, lmt, a, l_prev=None, dt=None):
        length = self.equilibrium(lmt, a, l_prev, dt)
        return length, self.fmax * self.tendon_force_n(length, lmt)

    def force_stiff(self, lmt, a, v=0.0):
        length = self.stiff_length(lmt)
        return length, max(0.0, self.fmax * self.fibre_force(length, v, a) * self.cos_alpha(length))

    def trajectory(self, time, lmt, act, elastic=True):
        """Frame-by-frame loop: elastic (brentq) or stiff, velocity by backward difference."""
        n = len(time)
        out = {k: np.zeros(n) for k in ("force", "length", "velocity", "strain", "pennation")}
        l_prev = None
        for i in range(n):
            dt = time[i] - time[i - 1] if i else None
            if elastic:
                length = self.equilibrium(lmt[i], act[i], l_prev, dt)
                if length is None:
                    raise ArithmeticError(f"no root at frame {i}")
                force = self.fmax * self.tendon_force_n(length, lmt[i])
                c = self.cos_alpha(length)
                strain = (lmt[i] - length * c - self.lts) / self.lts
            else:
                length = self.stiff_length(lmt[i])
                v = 0.0 if l_prev is None else (length - l_prev) / dt
                c = self.cos_alpha(length)
                force = max(0.0, self.fmax * self.fibre_force(length, v, act[i]) * c)
                strain = 0.0
            v = 0.0 if l_prev is None else (length - l_prev) / dt
            out["force"][i] = force
            out["length"][i] = length
            out["velocity"][i] = v
            out["strain"][i] = strain
            out["pennation"][i] = math.asin(min(self.thickness() / length, 1.0))
            l_prev = length
        return out


def last_slope_fmm(t, y) -> float:
    """Slope at the last point of the FMM spline through (t, y); parabola for 3 points."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    if t.size == 1:
        return 0.0
    if t.size == 2:
        return (y[1] - y[0]) / (t[1] - t[0])
    if t.size == 3:
        return float(np.polyval(np.polyder(np.polyfit(t, y, 2)), t[-1]))
    return float(fmm_dense(t, y).derivative()(t[-1]))
