"""Numba kernels of the muscle-tendon unit (kernel API: arrays and scalars only).

Data: one muscle per column of the per-muscle blocks, whose rows are defined (by name) in
:mod:`nmbc.muscle._layout` and read here through private row numbers taken from there:

* parameters ``P[n_parameters, n_muscles]`` (:data:`~nmbc.muscle._layout.PARAMETERS`, SI
  units, pennation in rad);
* integer options ``opts`` (:data:`~nmbc.muscle._layout.OPTIONS`) and float settings ``sets``
  (:data:`~nmbc.muscle._layout.SETTINGS`);
* curves as three arrays ``bx[4, m]`` (break points), ``cf[4, m-1, 4]`` (ascending-power cubic
  coefficients), ``sz[4]`` (number of points; 0 for the analytic tendon); rows ``C_*``.

Every function that can fail returns a status made of :class:`~nmbc.muscle._layout.Status`
bits; nothing is printed or kept silently. Forces are in N, lengths in m, velocities in m/s,
angles in rad.

The slow, obvious twins of these kernels live in ``tests/reference/muscle_reference.py``.

Compilation choices (measured in ``benchmarks/bench_model.py``): small leaf functions are inlined at
numba's IR level (``inline="always"``), which removes call overhead that otherwise doubles the cost
of a fibre-tendon equilibrium; the residual itself is not (inlining it at every call site made cold
compilation take minutes). Nor is the per-unit ``_mtu_output`` (inlined, it made the streaming
step's first compilation take ~25 s, for no measurable speed), nor ``_elastic_length`` (an inlined
copy in the streaming step saved ~0.3 µs per 11-unit frame and ~3 s of its first compilation's
CPU on 22 Dec; Newton's solve made the trade a bad one), nor Newton's loop. Callers pass
non-literal arguments (``np.int64(-1)``, a computed ``False``) where a literal would make numba
compile a second, literal-typed version.
``error_model="numpy"`` makes a division by zero give inf/NaN instead of raising inside a hot loop;
non-finite results are caught and flagged.

The kernels that allocate nothing are compiled without numba's reference counting (``_nrt=False``):
with it, every array argument of an IR-inlined helper is a new reference, counted up and down
with an atomic instruction each time the helper runs (numba's pruning pass does not remove them
in functions of this size), which took a quarter of the streaming step's compiled time (perf).
Such a kernel must not allocate or return an array (numba refuses ``np.empty`` there); callers
with reference counting pass their arrays to it as usual. Callees compiled while such a kernel is
typed inherit the setting, so every kernel they call sets it explicitly too.
"""

from __future__ import annotations

import math

import numpy as np

from nmbc._numba import jit
from nmbc.muscle._layout import (
    OPTIONS,
    OUTPUTS,
    PARAMETERS,
    RING,
    SETTINGS,
    STATE,
    TRACE,
    Status,
    row,
    size,
)

# Rows of the per-muscle blocks, from their one definition (nmbc.muscle._layout; private to
# this file: other modules use the names).
P_FMAX = row(PARAMETERS, "max_isometric_force")
P_LOPT = row(PARAMETERS, "optimal_fiber_length")
P_LTS = row(PARAMETERS, "tendon_slack_length")
P_PENN = row(PARAMETERS, "pennation_angle")
P_DAMP = row(PARAMETERS, "damping")
P_SHAPE = row(PARAMETERS, "shape_factor")
P_STRENGTH = row(PARAMETERS, "strength")
P_C1 = row(PARAMETERS, "c1")
P_C2 = row(PARAMETERS, "c2")
P_DELAY = row(PARAMETERS, "delay")
P_TSTRAIN = row(PARAMETERS, "tendon_strain_at_fmax")
N_PARAMS = size(PARAMETERS)

O_TENDON = row(OPTIONS, "tendon")
O_TENDON_CURVE = row(OPTIONS, "tendon_curve")
O_CEINMS = row(OPTIONS, "ceinms")
O_ACTIVATION = row(OPTIONS, "activation")
O_STIFFNESS = row(OPTIONS, "stiffness")
N_OPTIONS = size(OPTIONS)

S_SHIFT = row(SETTINGS, "fiber_length_shift")
S_VMAX = row(SETTINGS, "max_contraction_velocity")
S_XTOL = row(SETTINGS, "tolerance")
S_LO = row(SETTINGS, "bracket_low")
S_HI = row(SETTINGS, "bracket_high")
N_SETTINGS = size(SETTINGS)

# Curve rows.
C_ACTIVE = 0
C_PASSIVE = 1
C_VELOCITY = 2
C_TENDON = 3

# Status bits.
ST_OK = int(Status.OK)
ST_NO_BRACKET = int(Status.NO_BRACKET)
ST_NO_CONVERGENCE = int(Status.NO_CONVERGENCE)
ST_INVALID = int(Status.INVALID)
ST_SHORT = int(Status.SHORT)

TRACE_SIZE = TRACE.shape[0]  # fibre lengths CEINMS-RT differentiates
BRENT_MAXITER = 100

TOE_STRAIN = 0.0127
TOE_SCALE = 0.06142
TOE_RATE = 124.929
JOIN_FORCE = TOE_SCALE * math.expm1(TOE_RATE * TOE_STRAIN)
LINEAR_SLOPE = TOE_SCALE * TOE_RATE * math.exp(TOE_RATE * TOE_STRAIN)
#: Strain at which the analytic tendon curve carries F_max (3.30 %), the reference of P_TSTRAIN:
#: a unit with P_TSTRAIN = ε0 reads the tendon curve at ε · TENDON_STRAIN_AT_FMAX / ε0, i.e. its
#: tendon is ε0 / 3.30 % times as compliant (the curve's shape kept, its strain axis stretched).
TENDON_STRAIN_AT_FMAX = TOE_STRAIN + (1.0 - JOIN_FORCE) / LINEAR_SLOPE
EPS = np.finfo(np.float64).eps


@jit(inline="always", error_model="numpy")
def _pc_locate(bx, row, n, x):
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if x >= bx[row, mid]:
            lo = mid
        else:
            hi = mid
    return lo


@jit(inline="always", error_model="numpy")
def _pc_value(bx, cf, sz, row, x):
    """Piecewise cubic value, constant outside the break points."""
    n = sz[row]
    if x <= bx[row, 0]:
        return cf[row, 0, 0]
    if x >= bx[row, n - 1]:
        k = n - 2
        d = bx[row, n - 1] - bx[row, k]
    else:
        k = _pc_locate(bx, row, n, x)
        d = x - bx[row, k]
    return cf[row, k, 0] + d * (cf[row, k, 1] + d * (cf[row, k, 2] + d * cf[row, k, 3]))


@jit(inline="always", error_model="numpy")
def _pc_slope(bx, cf, sz, row, x):
    """Piecewise cubic slope, zero outside the break points."""
    n = sz[row]
    if x < bx[row, 0] or x > bx[row, n - 1]:
        return 0.0
    k = _pc_locate(bx, row, n, x)
    if k > n - 2:
        k = n - 2
    d = x - bx[row, k]
    return cf[row, k, 1] + d * (2.0 * cf[row, k, 2] + 3.0 * d * cf[row, k, 3])


@jit(inline="always", error_model="numpy")
def _pc_value_k(bx, cf, sz, row, x, k):
    """:func:`_pc_value` with an interval hint ``k`` (−1: none); returns (value, interval)."""
    n = sz[row]
    if x <= bx[row, 0]:
        return cf[row, 0, 0], k
    if x >= bx[row, n - 1]:
        j = n - 2
        d = bx[row, n - 1] - bx[row, j]
        return cf[row, j, 0] + d * (cf[row, j, 1] + d * (cf[row, j, 2] + d * cf[row, j, 3])), k
    if k < 0 or x < bx[row, k] or x >= bx[row, k + 1]:
        k = _pc_locate(bx, row, n, x)
    d = x - bx[row, k]
    return cf[row, k, 0] + d * (cf[row, k, 1] + d * (cf[row, k, 2] + d * cf[row, k, 3])), k


@jit(inline="always", error_model="numpy")
def _pc_value_slope_k(bx, cf, sz, row, x, k):
    """Value and slope of the piecewise cubic at ``x`` with an interval hint ``k`` (−1: none):
    (value, slope, interval); constant (slope 0) outside the break points, as
    :func:`_pc_value` and :func:`_pc_slope`."""
    n = sz[row]
    if x <= bx[row, 0]:
        return cf[row, 0, 0], 0.0, k
    if x >= bx[row, n - 1]:
        j = n - 2
        d = bx[row, n - 1] - bx[row, j]
        return cf[row, j, 0] + d * (cf[row, j, 1] + d * (cf[row, j, 2] + d * cf[row, j, 3])), 0.0, k
    if k < 0 or x < bx[row, k] or x >= bx[row, k + 1]:
        k = _pc_locate(bx, row, n, x)
    d = x - bx[row, k]
    c1 = cf[row, k, 1]
    c2 = cf[row, k, 2]
    c3 = cf[row, k, 3]
    return cf[row, k, 0] + d * (c1 + d * (c2 + d * c3)), c1 + d * (2.0 * c2 + 3.0 * d * c3), k


@jit(inline="always", error_model="numpy")
def _tendon_force_slope_k(eps, tmode, bx, cf, sz, k):
    """Normalised tendon force and its slope d/dε at strain ``eps``: (force, slope, interval
    hint of the spline row, unchanged for the analytic curve)."""
    if tmode == 1:
        return _pc_value_slope_k(bx, cf, sz, C_TENDON, eps, k)
    if eps <= 0.0:
        return 0.0, 0.0, k
    if eps <= TOE_STRAIN:
        e = math.expm1(TOE_RATE * eps)
        return TOE_SCALE * e, TOE_SCALE * TOE_RATE * (e + 1.0), k
    return JOIN_FORCE + LINEAR_SLOPE * (eps - TOE_STRAIN), LINEAR_SLOPE, k


@jit(inline="always", error_model="numpy")
def _tendon_force_n(eps, tmode, bx, cf, sz):
    """Normalised tendon force at strain ``eps``."""
    if tmode == 1:
        return _pc_value(bx, cf, sz, C_TENDON, eps)
    if eps <= 0.0:
        return 0.0
    if eps <= TOE_STRAIN:
        return TOE_SCALE * math.expm1(TOE_RATE * eps)
    return JOIN_FORCE + LINEAR_SLOPE * (eps - TOE_STRAIN)


@jit(inline="always", error_model="numpy")
def _tendon_slope_n(eps, tmode, bx, cf, sz):
    """d(normalised tendon force)/d(strain)."""
    if tmode == 1:
        return _pc_slope(bx, cf, sz, C_TENDON, eps)
    if eps <= 0.0:
        return 0.0
    if eps <= TOE_STRAIN:
        return TOE_SCALE * TOE_RATE * math.exp(TOE_RATE * eps)
    return LINEAR_SLOPE


@jit(inline="always", error_model="numpy")
def _strain_scale(strain_at_fmax):
    """Factor on the tendon strain read by the curve, ``ε_ref / ε0`` (1 for the generic tendon;
    exactly 1.0 when ``ε0`` is :data:`TENDON_STRAIN_AT_FMAX`; 1 for a non-positive ``ε0``)."""
    if strain_at_fmax > 0.0:
        return TENDON_STRAIN_AT_FMAX / strain_at_fmax
    return 1.0


@jit(inline="always", error_model="numpy")
def _activation(u, shape):
    """Exponential activation (e^{E u} − 1)/(e^{E} − 1); the limit E → 0 is u."""
    if abs(shape) < 1e-10:
        # First-order expansion around E = 0; exact to ~1e-20 here.
        return u * (1.0 + 0.5 * shape * (u - 1.0))
    return math.expm1(shape * u) / math.expm1(shape)


@jit(inline="always", error_model="numpy")
def _sin_pennation(h, length):
    """sin α at constant thickness ``h = L_opt sin α_opt``, clipped to [0, 1]."""
    if length <= 0.0:
        return 1.0
    s = h / length
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return s


@jit(inline="always", error_model="numpy")
def _norm_velocity(v, lopt, vmax):
    """ṽ = v / (vmax L_opt), clamped to [−1, 1]."""
    x = v / lopt
    if x > vmax:
        x = vmax
    elif x < -vmax:
        x = -vmax
    return x / vmax


@jit(inline="always", error_model="numpy")
def _fibre_force_n(length, v, a, lopt, lopt_a, damping, vmax, bx, cf, sz):
    """Normalised fibre force f_l(l/L_opt(a)) f_v(ṽ) a + f_p(l/L_opt) + damping ṽ."""
    vt = _norm_velocity(v, lopt, vmax)
    fv = _pc_value(bx, cf, sz, C_VELOCITY, vt)
    fa = _pc_value(bx, cf, sz, C_ACTIVE, length / lopt_a)
    fp = _pc_value(bx, cf, sz, C_PASSIVE, length / lopt)
    return fa * fv * a + fp + damping * vt


@jit(error_model="numpy", _nrt=False)
def _residual_k(length, lmt, a, l_prev, inv_dt, inv_lopt, inv_lopt_a, lts, inv_lts, h, damping,
                inv_vl, tmode, bx, cf, sz, ka, kp, kv):  # fmt: skip
    """Tendon force minus fibre force along the tendon, both normalised by F_max·strength.

    Reciprocals are precomputed: ``inv_dt`` (0 for a static frame), ``inv_vl = 1/(vmax L_opt)``.
    The fibre velocity is ``(length − l_prev)·inv_dt``. ``ka, kp, kv`` are interval hints for
    the active, passive and force-velocity curves; returns (residual, ka, kp, kv).
    """
    s = h / length
    if s > 1.0:
        s = 1.0
    c = math.sqrt(1.0 - s * s)
    eps = (lmt - length * c - lts) * inv_lts
    vt = (length - l_prev) * inv_dt * inv_vl
    if vt > 1.0:
        vt = 1.0
    elif vt < -1.0:
        vt = -1.0
    fv, kv = _pc_value_k(bx, cf, sz, C_VELOCITY, vt, kv)
    fa, ka = _pc_value_k(bx, cf, sz, C_ACTIVE, length * inv_lopt_a, ka)
    fp, kp = _pc_value_k(bx, cf, sz, C_PASSIVE, length * inv_lopt, kp)
    ft = _tendon_force_n(eps, tmode, bx, cf, sz)
    return ft - (fa * fv * a + fp + damping * vt) * c, ka, kp, kv


@jit(inline="always", error_model="numpy")
def _residual(length, lmt, a, l_prev, dt, lopt, lopt_a, lts, h, damping, vmax, tmode, bx, cf, sz):
    """Tendon force minus fibre force along the tendon, both normalised by F_max·strength.

    The fibre velocity is ``(length − l_prev)/dt``; ``dt <= 0`` means static (velocity 0).
    """
    r, _, _, _ = _residual_k(
        length, lmt, a, l_prev, 1.0 / dt if dt > 0.0 else 0.0, 1.0 / lopt, 1.0 / lopt_a, lts,
        1.0 / lts, h, damping, 1.0 / (vmax * lopt), tmode, bx, cf, sz, np.int64(-1),
        np.int64(-1), np.int64(-1),  # not literal -1: one compiled _residual_k
    )  # fmt: skip
    return r


@jit(inline="always", error_model="numpy")
def _brent_core(lo, hi, f_lo, f_hi, xtol, maxiter, lmt, a, l_prev, inv_dt, inv_lopt, inv_lopt_a,
                lts, inv_lts, h, damping, inv_vl, tmode, bx, cf, sz, ka, kp, kv):  # fmt: skip
    """Brent's method (Brent 1973) on :func:`_residual_k` over ``[lo, hi]``.

    ``f_lo``/``f_hi`` are the residuals at the ends if already known, else NaN; reciprocals and
    interval hints as in :func:`_residual_k`.

    Returns
    -------
    (root, status, evaluations)
        ``status`` is ``ST_OK``, ``ST_NO_BRACKET`` (root = nan) or ``ST_NO_CONVERGENCE`` (root =
        last iterate). Converged means the bracket is narrower than ``2 (2 ε |x| + xtol / 2)``.
    """
    xa = lo
    xb = hi
    nev = 0
    fa = f_lo
    fb = f_hi
    if math.isnan(fa):
        fa, ka, kp, kv = _residual_k(
            xa, lmt, a, l_prev, inv_dt, inv_lopt, inv_lopt_a, lts, inv_lts, h, damping, inv_vl,
            tmode, bx, cf, sz, ka, kp, kv,
        )  # fmt: skip
        nev += 1
    if math.isnan(fb):
        fb, ka, kp, kv = _residual_k(
            xb, lmt, a, l_prev, inv_dt, inv_lopt, inv_lopt_a, lts, inv_lts, h, damping, inv_vl,
            tmode, bx, cf, sz, ka, kp, kv,
        )  # fmt: skip
        nev += 1
    if fa == 0.0:
        return xa, ST_OK, nev
    if fb == 0.0:
        return xb, ST_OK, nev
    if (fa > 0.0) == (fb > 0.0) or not (math.isfinite(fa) and math.isfinite(fb)):
        return math.nan, ST_NO_BRACKET, nev
    xc = xb
    fc = fb
    d = xb - xa
    e = d
    for _ in range(maxiter):
        if (fb > 0.0) == (fc > 0.0):
            # Keep the root between xb and xc.
            xc = xa
            fc = fa
            d = xb - xa
            e = d
        if abs(fc) < abs(fb):
            xa = xb
            xb = xc
            xc = xa
            fa = fb
            fb = fc
            fc = fa
        tol1 = 2.0 * EPS * abs(xb) + 0.5 * xtol
        xm = 0.5 * (xc - xb)
        if abs(xm) <= tol1 or fb == 0.0:
            return xb, ST_OK, nev
        if abs(e) >= tol1 and abs(fa) > abs(fb):
            s = fb / fa
            if xa == xc:
                p = 2.0 * xm * s  # secant
                q = 1.0 - s
            else:
                q = fa / fc  # inverse quadratic interpolation
                r = fb / fc
                p = s * (2.0 * xm * q * (q - r) - (xb - xa) * (r - 1.0))
                q = (q - 1.0) * (r - 1.0) * (s - 1.0)
            if p > 0.0:
                q = -q
            p = abs(p)
            min1 = 3.0 * xm * q - abs(tol1 * q)
            min2 = abs(e * q)
            if 2.0 * p < (min1 if min1 < min2 else min2):
                e = d
                d = p / q
            else:
                d = xm  # interpolation rejected: bisect
                e = d
        else:
            d = xm
            e = d
        xa = xb
        fa = fb
        if abs(d) > tol1:
            xb += d
        else:
            xb += tol1 if xm > 0.0 else -tol1
        fb, ka, kp, kv = _residual_k(
            xb, lmt, a, l_prev, inv_dt, inv_lopt, inv_lopt_a, lts, inv_lts, h, damping, inv_vl,
            tmode, bx, cf, sz, ka, kp, kv,
        )  # fmt: skip
        nev += 1
    return xb, ST_NO_CONVERGENCE, nev


@jit(inline="always", error_model="numpy")
def _brent_equilibrium(lo, hi, f_lo, f_hi, xtol, maxiter, lmt, a, l_prev, dt, lopt, lopt_a, lts,
                       h, damping, vmax, tmode, bx, cf, sz):  # fmt: skip
    """Brent's method on :func:`_residual` over ``[lo, hi]`` (see :func:`_brent_core`).

    Returns
    -------
    (root, status, evaluations)
    """
    return _brent_core(
        lo, hi, f_lo, f_hi, xtol, maxiter, lmt, a, l_prev, 1.0 / dt if dt > 0.0 else 0.0,
        1.0 / lopt, 1.0 / lopt_a, lts, 1.0 / lts, h, damping, 1.0 / (vmax * lopt), tmode, bx, cf,
        sz, np.int64(-1), np.int64(-1), np.int64(-1),  # not literal: one compiled _residual_k
    )  # fmt: skip


@jit(inline="always", error_model="numpy")
def _residual_d(length, lmt, a, l_prev, inv_dt, inv_lopt, inv_lopt_a, lts, inv_lts, h, damping,
                inv_vl, tmode, bx, cf, sz, ka, kp, kv, kt):  # fmt: skip
    """:func:`_residual_k` and its derivative d/d(length) (1/m): (residual, slope, ka, kp, kv,
    kt), ``kt`` the tendon spline's interval hint. The slope is NaN where the fibre is no longer
    than its thickness (cos α = 0: no Newton step there).

    With ``l_t = lmt − l cos α`` and ``l cos α = sqrt(l² − h²)``: ``dε/dl = −inv_lts / cos α``;
    ``d cos α / dl = sin²α / (l cos α)``; the velocity term's slope is ``inv_dt · inv_vl``
    (0 where the velocity is clamped).
    """
    inv_l = 1.0 / length
    s = h * inv_l
    if s >= 1.0:
        return math.nan, math.nan, ka, kp, kv, kt
    c = math.sqrt(1.0 - s * s)
    inv_c = 1.0 / c
    eps = (lmt - length * c - lts) * inv_lts
    dv = inv_dt * inv_vl
    vt = (length - l_prev) * dv
    if vt > 1.0:
        vt = 1.0
        dv = 0.0
    elif vt < -1.0:
        vt = -1.0
        dv = 0.0
    fv, dfv, kv = _pc_value_slope_k(bx, cf, sz, C_VELOCITY, vt, kv)
    fa, dfa, ka = _pc_value_slope_k(bx, cf, sz, C_ACTIVE, length * inv_lopt_a, ka)
    fp, dfp, kp = _pc_value_slope_k(bx, cf, sz, C_PASSIVE, length * inv_lopt, kp)
    ft, dft, kt = _tendon_force_slope_k(eps, tmode, bx, cf, sz, kt)
    fm = fa * fv * a + fp + damping * vt
    dfm = (dfa * inv_lopt_a * fv + fa * dfv * dv) * a + dfp * inv_lopt + damping * dv
    r = ft - fm * c
    dr = -dft * inv_lts * inv_c - dfm * c - fm * s * s * inv_c * inv_l
    return r, dr, ka, kp, kv, kt


#: Newton steps tried from the predicted fibre length before the bracketing search and Brent.
NEWTON_MAXITER = 8


# Out of line (one compilation shared by the offline and the streaming solve; the inlined
# version made the streaming step's first compilation ~6 s longer, for no measurable speed).
@jit(error_model="numpy", _nrt=False)
def _newton_equilibrium(x, lo, hi, xtol, lmt, a, l_prev, inv_dt, inv_lopt, inv_lopt_a, lts,
                        inv_lts, h, damping, inv_vl, tmode, bx, cf, sz):  # fmt: skip
    """Newton's method on the equilibrium residual from ``x``, confined to ``(lo, hi)``.

    The residual falls as the fibre lengthens where the solve is well posed; every iterate
    must see a negative slope and stay strictly inside ``(lo, hi)`` (the bracket the
    warm-started Brent search would start from), else it gives up (``ok`` False) and the
    caller runs that search. A point with a known residual sign narrows ``(lo, hi)``; a step
    leaving the narrowed interval bisects it. Converged when a step is no larger than Brent's
    test, ``2 ε |x| + xtol / 2`` (:func:`_brent_core`); the root returned is that step's end.
    The slope is continuous but for the velocity clamp and the slack tendon, so the error of
    the returned root is far below ``xtol`` except within ``xtol`` of those kinks, where it is
    at most a few ``xtol`` (the slope ratio across them).

    Returns
    -------
    (root, ok, evaluations)
    """
    ka = np.int64(-1)
    kp = ka
    kv = ka
    kt = ka
    lo_known = False  # lo (hi) is an iterate with a positive (negative) residual
    hi_known = False
    for it in range(NEWTON_MAXITER):
        f, df, ka, kp, kv, kt = _residual_d(x, lmt, a, l_prev, inv_dt, inv_lopt, inv_lopt_a,
                                            lts, inv_lts, h, damping, inv_vl, tmode, bx, cf, sz,
                                            ka, kp, kv, kt)  # fmt: skip
        if f == 0.0:
            return x, True, it + 1
        if not (df < 0.0 and math.isfinite(f)):
            return x, False, it + 1
        if f > 0.0:
            lo = x  # the root lies above x
            lo_known = True
        else:
            hi = x
            hi_known = True
        d = -f / df
        xn = x + d
        if abs(d) <= 2.0 * EPS * abs(x) + 0.5 * xtol:
            return (xn if lo < xn < hi else x), True, it + 1
        if xn <= lo:
            if not lo_known:
                return x, False, it + 1  # toward a root below the interval
            xn = 0.5 * (lo + hi)
        elif xn >= hi:
            if not hi_known:
                return x, False, it + 1
            xn = 0.5 * (lo + hi)
        x = xn
    return x, False, NEWTON_MAXITER


@jit(error_model="numpy", _nrt=False)
def _trace_slope(tt, ll, n, scratch):
    """Slope at the newest of ``n`` points of the FMM spline through ``(tt, ll)`` (oldest first).

    This is how CEINMS-RT differentiates the fibre length (a spline through the last 15 fibre
    lengths, ``MTU::updateFibreVelocity``): the weights of :func:`_trace_weights` applied to
    the lengths. ``scratch`` has shape ``(5, >= n)``.
    """
    w = scratch[4]
    _trace_weights(tt, n, scratch[:4], w)
    v = 0.0
    for k in range(n - 1):
        v += w[k] * (ll[k] - ll[n - 1])  # Σ w = 0: relative to the newest, for round-off
    return v


@jit(error_model="numpy", _nrt=False)
def _trace_weights(tt, n, scratch, w):
    """Weights ``w[:n]`` with ``Σ w[k] l[k]`` the end slope of the FMM spline through
    ``(tt, l)`` (:func:`_trace_slope`) for any lengths ``l``.

    The slope is linear in the lengths and its weights depend on the times only (the adjoint
    of the spline's tridiagonal solve); every muscle of a frame shares the times, so the
    streaming step computes the weights once per frame and each muscle's slope is then a dot
    product. ``Σ w = 0`` and ``Σ w tt = 1``: pass lengths relative to any
    of them (the step uses the newest) to keep round-off small. ``scratch``: ``(4, >= n)``.
    """
    for k in range(n):
        w[k] = 0.0
    if n <= 1:
        return
    if n == 2:
        w[1] = 1.0 / (tt[1] - tt[0])
        w[0] = -w[1]
        return
    h = scratch[0]
    diag = scratch[1]
    y = scratch[2]
    g = scratch[3]
    for k in range(n - 1):
        h[k] = tt[k + 1] - tt[k]
    for k in range(1, n - 1):
        diag[k] = 2.0 * (h[k - 1] + h[k])
    diag[0] = -h[0]
    diag[n - 1] = -h[n - 2]
    # slope = dd[n-2] + c·σ with c = h[n-2] (e[n-2] + 2 e[n-1]) and A σ = rhs, A symmetric:
    # c·σ = y·rhs with A y = c.
    for k in range(n):
        y[k] = 0.0
    y[n - 2] = h[n - 2]
    y[n - 1] = 2.0 * h[n - 2]
    for k in range(1, n):
        t = h[k - 1] / diag[k - 1]
        diag[k] -= t * h[k - 1]
        y[k] -= t * y[k - 1]
    y[n - 1] /= diag[n - 1]
    for k in range(n - 2, -1, -1):
        y[k] = (y[k] - h[k] * y[k + 1]) / diag[k]
    # rhs[0] and rhs[n-1] (FMM ends, n > 3) are linear in the interior rhs[1..n-2]: fold them in.
    for k in range(n):
        g[k] = 0.0
    for k in range(1, n - 1):
        g[k] = y[k]
    if n > 3:
        c0 = h[0] * h[0] / (tt[3] - tt[0])
        g[2] += y[0] * c0 / (tt[3] - tt[1])
        g[1] -= y[0] * c0 / (tt[2] - tt[0])
        c1 = -h[n - 2] * h[n - 2] / (tt[n - 1] - tt[n - 4])
        g[n - 2] += y[n - 1] * c1 / (tt[n - 1] - tt[n - 3])
        g[n - 3] -= y[n - 1] * c1 / (tt[n - 2] - tt[n - 4])
    # Σ g[k] (dd[k] - dd[k-1]) + dd[n-2] = Σ_j dd[j] (g[j] - g[j+1]) + dd[n-2], g[0] = g[n-1] = 0;
    # then dd[j] = (l[j+1] - l[j]) / h[j].
    for j in range(n - 1):
        coef = g[j] - g[j + 1]
        if j == n - 2:
            coef += 1.0
        coef /= h[j]
        w[j + 1] += coef
        w[j] -= coef


@jit(inline="always", error_model="numpy")
def _stiff_length(lmt, a, lts, h, ceinms, shift):
    """Fibre length with a stiff tendon, thickness ``h = L_opt sin α_opt``: (length, status)."""
    x = lmt - lts
    if ceinms:
        # CEINMS-RT's stiff tendon takes the thickness at L_opt(a) (StiffTendon.cpp).
        hs = (shift * (1.0 - a) + 1.0) * h
        return math.sqrt(hs * hs + x * x), ST_OK
    if x <= 0.0:
        return h, ST_SHORT
    return math.sqrt(h * h + x * x), ST_OK


@jit(error_model="numpy", _nrt=False)
def _elastic_length(lmt, a, dt, l_prev, v_prev, has_prev, lopt, lts, h, damping, ceinms, tmode,
                    sets, bx, cf, sz, tk=1.0):  # fmt: skip
    """Fibre length from the fibre-tendon force equilibrium: (length, status).

    The fibre velocity in the equilibrium is ``(l − l_prev)/dt`` (static, 0, on the first frame
    in nmbc mode). nmbc looks first in a narrow bracket around ``l_prev + v_prev dt`` and widens
    it toward the root (the residual falls as the fibre lengthens); CEINMS-RT mode uses CEINMS's
    fixed bracket. Either way Brent's method finds the root; if there is none in the full
    bracket the stiff-tendon length is returned with ``ST_NO_BRACKET``. ``tk`` scales the strain
    the tendon curve reads (:func:`_strain_scale`; 1: the generic tendon).
    """
    lopt_a = lopt * (sets[S_SHIFT] * (1.0 - a) + 1.0)
    x = lmt - lts
    vmax = sets[S_VMAX]
    if has_prev:
        lp = l_prev
        step = dt
    elif ceinms:
        lp = lopt  # CEINMS-RT starts its previous length at L_opt
        step = dt
    else:
        lp = 0.0
        step = 0.0  # first frame: static equilibrium (velocity 0)
    lo = sets[S_LO] * lopt
    hi = sets[S_HI] * lopt
    f_lo = math.nan
    f_hi = math.nan
    inv_dt = 1.0 / step if step > 0.0 else 0.0
    inv_lopt = 1.0 / lopt
    inv_lopt_a = 1.0 / lopt_a
    inv_lts = tk / lts  # the residual's strain is (l_t − L_slack)·inv_lts: the curve reads tk·ε
    inv_vl = 1.0 / (vmax * lopt)
    # Non-literal int64 (np.int64): a literal -1 makes numba compile _residual_k twice.
    ka = np.int64(-1)
    kp = ka
    kv = ka
    if not ceinms:
        if x <= 0.0:
            return h, ST_SHORT
        if has_prev:
            half = 0.002 * lopt + 0.25 * abs(v_prev) * dt
            a_ = l_prev + v_prev * dt - half
            b_ = a_ + 2.0 * half
            if a_ <= lo:
                a_ = lo + 0.5 * half
            if b_ >= hi:
                b_ = hi - 0.5 * half
            if lo < a_ < b_ < hi:
                # Newton from the prediction first (3 evaluations where Brent takes 5–6); the
                # bracketing search below only if it meets a rising residual or fails.
                root, ok, _ = _newton_equilibrium(
                    0.5 * (a_ + b_), lo, hi, sets[S_XTOL], lmt, a, lp, inv_dt, inv_lopt,
                    inv_lopt_a, lts, inv_lts, h, damping, inv_vl, tmode, bx, cf, sz,
                )  # fmt: skip
                if ok:
                    return root, ST_OK
                fa_, ka, kp, kv = _residual_k(
                    a_,
                    lmt,
                    a,
                    lp,
                    inv_dt,
                    inv_lopt,
                    inv_lopt_a,
                    lts,
                    inv_lts,
                    h,
                    damping,
                    inv_vl,
                    tmode,
                    bx,
                    cf,
                    sz,
                    ka,
                    kp,
                    kv,
                )
                fb_, ka, kp, kv = _residual_k(
                    b_,
                    lmt,
                    a,
                    lp,
                    inv_dt,
                    inv_lopt,
                    inv_lopt_a,
                    lts,
                    inv_lts,
                    h,
                    damping,
                    inv_vl,
                    tmode,
                    bx,
                    cf,
                    sz,
                    ka,
                    kp,
                    kv,
                )
                grow = 4.0 * half
                while fa_ < 0.0 and fb_ < 0.0:  # root below a_: move down
                    c_ = a_ - grow
                    if c_ <= lo:
                        break
                    b_ = a_
                    fb_ = fa_
                    a_ = c_
                    fa_, ka, kp, kv = _residual_k(
                        a_,
                        lmt,
                        a,
                        lp,
                        inv_dt,
                        inv_lopt,
                        inv_lopt_a,
                        lts,
                        inv_lts,
                        h,
                        damping,
                        inv_vl,
                        tmode,
                        bx,
                        cf,
                        sz,
                        ka,
                        kp,
                        kv,
                    )
                    grow *= 4.0
                while fa_ > 0.0 and fb_ > 0.0:  # root above b_: move up
                    c_ = b_ + grow
                    if c_ >= hi:
                        break
                    a_ = b_
                    fa_ = fb_
                    b_ = c_
                    fb_, ka, kp, kv = _residual_k(
                        b_,
                        lmt,
                        a,
                        lp,
                        inv_dt,
                        inv_lopt,
                        inv_lopt_a,
                        lts,
                        inv_lts,
                        h,
                        damping,
                        inv_vl,
                        tmode,
                        bx,
                        cf,
                        sz,
                        ka,
                        kp,
                        kv,
                    )
                    grow *= 4.0
                if (fa_ > 0.0) != (fb_ > 0.0) or fa_ == 0.0 or fb_ == 0.0:
                    lo = a_
                    f_lo = fa_
                    hi = b_
                    f_hi = fb_
                elif fa_ < 0.0:
                    hi = a_
                    f_hi = fa_
                else:
                    lo = b_
                    f_lo = fb_
        else:
            # At the stiff-tendon length l_s the tendon is exactly slack, so the residual's sign
            # there says on which side the root lies: a stretched tendon (shorter fibre) if the
            # fibre pulls at l_s, a slack tendon and a fibre at zero force otherwise.
            l_s = math.sqrt(h * h + x * x)
            r_s, ka, kp, kv = _residual_k(
                l_s,
                lmt,
                a,
                lp,
                inv_dt,
                inv_lopt,
                inv_lopt_a,
                lts,
                inv_lts,
                h,
                damping,
                inv_vl,
                tmode,
                bx,
                cf,
                sz,
                ka,
                kp,
                kv,
            )
            if r_s == 0.0:
                return l_s, ST_OK
            if lo < l_s < hi:
                if r_s < 0.0:
                    hi = l_s
                    f_hi = r_s
                else:
                    lo = l_s
                    f_lo = r_s
    root, st, _ = _brent_core(lo, hi, f_lo, f_hi, sets[S_XTOL], BRENT_MAXITER, lmt, a, lp, inv_dt,
                              inv_lopt, inv_lopt_a, lts, inv_lts, h, damping, inv_vl, tmode, bx,
                              cf, sz, ka, kp, kv)  # fmt: skip
    if st == ST_OK:
        return root, ST_OK
    # No root (or no convergence): fall back to the stiff tendon, as CEINMS does, and flag it.
    return math.sqrt(h * h + x * x), st


@jit(inline="always", error_model="numpy")
def _mtu_length(lmt, a, dt, l_prev, v_prev, has_prev, fmax_s, lopt, lts, h, damping, opts, sets,
                bx, cf, sz, tk=1.0):  # fmt: skip
    """Fibre length of one unit at one frame (stiff geometry or elastic equilibrium).

    Returns
    -------
    (length, status)
    """
    ceinms = opts[O_CEINMS] == 1
    if opts[O_TENDON] == 0:
        return _stiff_length(lmt, a, lts, h, ceinms, sets[S_SHIFT])
    return _elastic_length(lmt, a, dt, l_prev, v_prev, has_prev, lopt, lts, h, damping, ceinms,
                           opts[O_TENDON_CURVE], sets, bx, cf, sz, tk)  # fmt: skip


@jit(error_model="numpy", _nrt=False)
def _mtu_output(lmt, a, length, v, status, fmax_s, lopt, lts, h, damping, opts, sets, bx, cf,
                sz, tk=1.0):  # fmt: skip
    """Force, tendon strain, pennation and MTU stiffness given fibre length and velocity.

    The stiffness is computed only with ``opts[O_STIFFNESS] == 1`` (else NaN). The returned
    strain is the tendon's physical strain; the curve reads ``tk`` times it.

    Returns
    -------
    (force N, tendon strain, pennation rad, k_mtu N/m)
    """
    vmax = sets[S_VMAX]
    lopt_a = lopt * (sets[S_SHIFT] * (1.0 - a) + 1.0)
    s = _sin_pennation(h, length)
    c = math.sqrt(1.0 - s * s)
    alpha = math.asin(s)
    tmode = opts[O_TENDON_CURVE]
    elastic = opts[O_TENDON] == 1
    want_k = opts[O_STIFFNESS] == 1
    eps = (lmt - length * c - lts) / lts if elastic else 0.0
    vt = _norm_velocity(v, lopt, vmax)
    ff = math.nan
    fv = math.nan
    if status & ST_SHORT:
        force = 0.0
    elif elastic and status == ST_OK and opts[O_CEINMS] == 0:
        # At equilibrium the tendon force is the unit's force (never negative).
        force = fmax_s * _tendon_force_n(tk * eps, tmode, bx, cf, sz)
    else:
        fv = _pc_value(bx, cf, sz, C_VELOCITY, vt)
        ff = (
            _pc_value(bx, cf, sz, C_ACTIVE, length / lopt_a) * fv * a
            + _pc_value(bx, cf, sz, C_PASSIVE, length / lopt)
            + damping * vt
        )
        force = fmax_s * ff * c
        if force < 0.0:
            force = 0.0  # a muscle pulls; CEINMS-RT clamps the same way
    if not want_k:
        return force, eps, alpha, math.nan
    # Quasi-static stiffness of the unit along its line of action, velocity and activation held:
    # fibre k_f = F_max s [f'(l) cos²α + F̄ sin²α / l], tendon k_t = F_max s F̄_t'(ε)/L_slack,
    # in series for the elastic tendon.
    if force <= 0.0:
        return force, eps, alpha, 0.0
    if math.isnan(ff):
        fv = _pc_value(bx, cf, sz, C_VELOCITY, vt)
        ff = (
            _pc_value(bx, cf, sz, C_ACTIVE, length / lopt_a) * fv * a
            + _pc_value(bx, cf, sz, C_PASSIVE, length / lopt)
            + damping * vt
        )
    dff = (
        a * fv * _pc_slope(bx, cf, sz, C_ACTIVE, length / lopt_a) / lopt_a
        + _pc_slope(bx, cf, sz, C_PASSIVE, length / lopt) / lopt
    )
    kf = fmax_s * (dff * c * c + ff * s * s / length)
    if elastic and status == ST_OK:
        kt = fmax_s * _tendon_slope_n(tk * eps, tmode, bx, cf, sz) * tk / lts
        k = kf * kt / (kf + kt) if (kf + kt) != 0.0 else 0.0
    else:
        k = kf
    return force, eps, alpha, k


@jit(error_model="numpy")
def _exc_delayed(time, u, i, delay, j0):
    """Excitation at ``time[i] − delay`` by linear interpolation; ``j0`` is a search hint."""
    t = time[i] - delay
    if t <= time[0]:
        return u[0], 0
    j = j0
    while j + 1 <= i and time[j + 1] <= t:
        j += 1
    if j >= i:
        return u[i], j
    w = (t - time[j]) / (time[j + 1] - time[j])
    return u[j] + w * (u[j + 1] - u[j]), j


@jit(error_model="numpy")
def _activation_trajectory(time, u, shape, c1, c2, delay, mode, out):
    """Activation of one muscle over a trial.

    ``mode`` 0: exponential of the (delayed) excitation; 1: first the CEINMS second-order
    recursion u_n = α e(t_n − d) − β1 u_{n−1} − β2 u_{n−2} (β1 = C1 + C2, β2 = C1 C2,
    α = 1 + β1 + β2, started at rest with u = e(t_0)), then the exponential.
    """
    n = time.shape[0]
    b1 = c1 + c2
    b2 = c1 * c2
    alpha = 1.0 + b1 + b2
    j = np.int64(0)  # not a literal: one compiled _exc_delayed
    u1 = 0.0
    u2 = 0.0
    for i in range(n):
        if delay > 0.0:
            e, j = _exc_delayed(time, u, i, delay, j)
        else:
            e = u[i]
        if mode == 1:
            if i == 0:
                u1 = e
                u2 = e
            un = alpha * e - b1 * u1 - b2 * u2
            u2 = u1
            u1 = un
            e = un
        out[i] = _activation(e, shape)


@jit(error_model="numpy")
def _trace_table(time, offsets, out):
    """CEINMS-RT's fibre-velocity weights of every frame, computed once for all muscles.

    Row ``i`` of ``out`` ``(n_frames, TRACE_SIZE)`` holds the weights :func:`_trace_slope` uses
    at frame ``i`` of the trial ``offsets[t]:offsets[t + 1]`` that contains it (the spline
    through the times of the trial's last ``min(i − start + 1, TRACE_SIZE)`` frames). They
    depend on the times only, so the muscles of a trial (and every calibration evaluation) can
    share them; they are computed by :func:`_trace_weights` on the same times as
    :func:`_muscle_trajectory` would, so a trajectory using them gives the same numbers.
    """
    scratch = np.empty((6, TRACE_SIZE))
    tt = scratch[4]
    w = scratch[5]
    for t in range(offsets.shape[0] - 1):
        s = offsets[t]
        for i in range(s, offsets[t + 1]):
            count = i - s + 1
            if count > TRACE_SIZE:
                count = TRACE_SIZE
            for k in range(count):
                tt[k] = time[i - count + 1 + k]
            _trace_weights(tt, count, scratch[:4], w)
            for k in range(TRACE_SIZE):
                out[i, k] = w[k] if k < count else 0.0


@jit(error_model="numpy", _nrt=False)
def _table_slope(wtab, row, ll, n):
    """:func:`_trace_slope` with the weights of row ``row`` of a :func:`_trace_table` (the
    same sum, in the same order)."""
    v = 0.0
    for k in range(n - 1):
        v += wtab[row, k] * (ll[k] - ll[n - 1])
    return v


def trace_table(time: np.ndarray, offsets: np.ndarray | None = None) -> np.ndarray:
    """:func:`_trace_table` of ``time`` (s; trials ``offsets[t]:offsets[t + 1]``, default one
    trial): ``(n_frames, TRACE_SIZE)`` float64, C order, for :func:`_muscle_trajectory`."""
    t = np.ascontiguousarray(time, dtype=np.float64)
    if offsets is None:
        offsets = np.array([0, t.size], dtype=np.int64)
    out = np.empty((t.size, TRACE_SIZE))
    _trace_table(t, np.ascontiguousarray(offsets, dtype=np.int64), out)
    return out


def no_trace_table() -> np.ndarray:
    """An empty table: :func:`_muscle_trajectory` computes the weights itself (or needs none)."""
    return np.empty((0, TRACE_SIZE))


@jit(error_model="numpy")
def _muscle_trajectory(
    time,
    lmt,
    act,
    prm,
    opts,
    sets,
    bx,
    cf,
    sz,
    wtab,
    w0,
    out_force,
    out_length,
    out_velocity,
    out_strain,
    out_pennation,
    out_stiffness,
    out_status,
):
    """One muscle over a trial: fibre length, velocity, force... for every frame.

    Muscles are independent here (calibration recomputes one muscle at a time). Returns the
    number of frames with a non-zero status.

    ``wtab``: CEINMS-RT's velocity weights (:func:`_trace_table`) of ``time``'s frames, rows
    from ``w0`` on; used (CEINMS mode) while every frame so far entered the trace, else (fewer
    rows than frames, an invalid frame) the weights are computed frame by frame.
    """
    n = time.shape[0]
    fmax_s = prm[P_FMAX] * prm[P_STRENGTH]
    lopt = prm[P_LOPT]
    lts = prm[P_LTS]
    h = prm[P_LOPT] * math.sin(prm[P_PENN])
    damping = prm[P_DAMP]
    tk = _strain_scale(prm[P_TSTRAIN])
    ceinms = opts[O_CEINMS] == 1
    tt = np.empty(TRACE_SIZE)
    ll = np.empty(TRACE_SIZE)
    scratch = np.empty((5, TRACE_SIZE))
    l_prev = 0.0
    v_prev = 0.0
    has_prev = n < 0  # False, typed bool rather than literal: one compiled _elastic_length
    n_bad = 0
    count = 0
    use_tab = ceinms and w0 >= 0 and wtab.shape[0] >= w0 + n and wtab.shape[1] == TRACE_SIZE
    for i in range(n):
        dt = time[i] - time[i - 1] if i > 0 else 0.0
        a = act[i]
        x = lmt[i]
        if not (math.isfinite(x) and math.isfinite(a)) or (i > 0 and not dt > 0.0):
            out_force[i] = math.nan
            out_length[i] = math.nan
            out_velocity[i] = math.nan
            out_strain[i] = math.nan
            out_pennation[i] = math.nan
            out_stiffness[i] = math.nan
            out_status[i] = ST_INVALID
            n_bad += 1
            use_tab = False  # the frame does not enter the trace: the table no longer fits it
            continue
        if i == 0 and ceinms:
            dt = time[0] if time[0] > 0.0 else 0.01  # CEINMS-RT measures the first step from 0
        length, st = _mtu_length(
            x, a, dt, l_prev, v_prev, has_prev, fmax_s, lopt, lts, h, damping, opts, sets, bx,
            cf, sz, tk,
        )  # fmt: skip
        if ceinms:
            # Spline through the last TRACE_SIZE (time, length) points, newest last.
            if count == TRACE_SIZE:
                for k in range(TRACE_SIZE - 1):
                    tt[k] = tt[k + 1]
                    ll[k] = ll[k + 1]
                count -= 1
            tt[count] = time[i]
            ll[count] = length
            count += 1
            if use_tab:
                v = _table_slope(wtab, w0 + i, ll, count)
            else:
                v = _trace_slope(tt, ll, count, scratch)
        else:
            v = (length - l_prev) / dt if has_prev else 0.0
        force, eps, alpha, k = _mtu_output(
            x, a, length, v, st, fmax_s, lopt, lts, h, damping, opts, sets, bx, cf, sz, tk
        )
        out_force[i] = force
        out_length[i] = length
        out_velocity[i] = v
        out_strain[i] = eps
        out_pennation[i] = alpha
        out_stiffness[i] = k
        out_status[i] = st
        if st != ST_OK:
            n_bad += 1
        l_prev = length
        v_prev = v
        has_prev = True
    return n_bad


@jit(error_model="numpy")
def _estimate_muscles(
    time,
    lmt,
    act,
    P,
    opts,
    sets,
    bx,
    cf,
    sz,
    out_force,
    out_length,
    out_velocity,
    out_strain,
    out_pennation,
    out_stiffness,
    out_status,
):
    """All muscles over a trial, arrays ``(n_muscles, n_frames)``; returns the bad-frame count."""
    n_bad = 0
    # CEINMS-RT's velocity weights depend on the times only: once for every muscle.
    rows = time.shape[0] if opts[O_CEINMS] == 1 else 0
    wtab = np.empty((rows, TRACE_SIZE))
    if rows > 0:
        bounds = np.zeros(2, dtype=np.int64)
        bounds[1] = rows
        _trace_table(time, bounds, wtab)
    for m in range(lmt.shape[0]):
        n_bad += _muscle_trajectory(
            time,
            lmt[m],
            act[m],
            np.ascontiguousarray(P[:, m]),  # C order, as calibration passes it: one signature
            opts,
            sets,
            bx,
            cf,
            sz,
            wtab,
            np.int64(0),
            out_force[m],
            out_length[m],
            out_velocity[m],
            out_strain[m],
            out_pennation[m],
            out_stiffness[m],
            out_status[m],
        )
    return n_bad


#: Seconds over which the EMG floor's subtraction ramps in from 0 to 1 after the first frame. The
#: floor starts at the first sample: a recording (or a window of one) that starts at a muscle's
#: burst would read the muscle as silent until the floor has dropped, which the bursts of
#: walk36/walk45 do within 0.2–0.4 s. Measured on both-speed calibrations (stiff tendon): 0.5 s
#: scored the held-out windows and the other speed as well as or better than 1 s and 2 s.
FLOOR_SETTLE_S = 0.5


@jit(inline="always", error_model="numpy")
def _floor_weight(elapsed):
    """Share of the floor subtracted ``elapsed`` seconds after the first frame (0 → 1)."""
    w = elapsed / FLOOR_SETTLE_S
    return 1.0 if w >= 1.0 else w


@jit(error_model="numpy")
def _emg_floor(time, x, rise, out):
    """What the floor subtracts from one channel's excitation, frame by frame.

    The running floor is ``b_0 = x_0``, ``b_n = min(x_n, b_{n−1} + rise · Δt_n)`` (it follows
    every drop at once and rises at most ``rise`` per second); the subtracted amount is
    ``w_n b_n`` with ``w_n = min(1, (Σ Δt) / FLOOR_SETTLE_S)``. The streaming step computes the
    same recursion frame by frame.
    """
    b = math.nan
    elapsed = 0.0
    for i in range(time.shape[0]):
        v = x[i]
        if math.isnan(b):
            b = v
        else:
            dt = time[i] - time[i - 1]
            elapsed += dt
            up = b + rise * dt
            b = v if v < up else up
        out[i] = _floor_weight(elapsed) * b


# For other packages' kernels (re-exported by nmbc.muscle.kernels): a unit's parameters read
# by name here, so that no row number leaves this file.
@jit(inline="always", error_model="numpy")
def _unit_activation(time, u, P, m, mode, out):
    """:func:`_activation_trajectory` of muscle ``m`` with its parameters from ``P``."""
    _activation_trajectory(
        time, u, P[P_SHAPE, m], P[P_C1, m], P[P_C2, m], P[P_DELAY, m], mode, out
    )  # fmt: skip


@jit(inline="always")
def _activation_mode(opts):
    """The activation option of ``opts`` (0 exponential, 1 recursive first)."""
    return opts[O_ACTIVATION]


@jit(inline="always")
def _optimal_fiber_length(prm):
    """The optimal fibre length (m) of one unit's parameter column ``prm``."""
    return prm[P_LOPT]


@jit(error_model="numpy")
def _activations(time, u, P, mode, out):
    """Activation of every muscle; ``u`` and ``out`` are ``(n_muscles, n_frames)``."""
    for m in range(u.shape[0]):
        _unit_activation(time, u[m], P, m, mode, out[m])


# ----------------------------------------------------------------------------------------------
# Streaming: one frame of the whole model in one call, with a committed and a tentative state.

# The per-muscle state S[N_STATE, n_muscles] and the ring counters ring[N_RING] of a stream.
SS_LENGTH = row(STATE, "fiber_length")
SS_HAS = row(STATE, "has_frame")
SS_U1 = row(STATE, "excitation_1")
SS_U2 = row(STATE, "excitation_2")
SS_VELOCITY = row(STATE, "fiber_velocity")
N_STATE = size(STATE)

R_TIME_COUNT = row(RING, "trace_count")
R_DELAY_COUNT = row(RING, "delay_count")
R_DELAY_HEAD = row(RING, "delay_head")
N_RING = size(RING)


@jit(inline="always", error_model="numpy")
def _delayed_from_ring(hist_u, hist_t, ring, m, t_now, e_now, delay):
    """Excitation of muscle ``m`` at ``t_now − delay`` from its history plus the new sample."""
    if delay <= 0.0:
        return e_now
    target = t_now - delay
    size = hist_t.shape[0]
    count = ring[R_DELAY_COUNT]
    head = ring[R_DELAY_HEAD]
    # Walk back from the newest stored sample (the new one is at t_now, not stored yet).
    t_hi = t_now
    u_hi = e_now
    for k in range(count):
        idx = (head - k) % size
        t_lo = hist_t[idx]
        u_lo = hist_u[m, idx]
        if t_lo <= target:
            if t_hi == t_lo:
                return u_lo
            w = (target - t_lo) / (t_hi - t_lo)
            return u_lo + w * (u_hi - u_lo)
        t_hi = t_lo
        u_hi = u_lo
    return u_hi  # before the first sample: hold it


# Rows of the per-muscle output block out[N_OUT, n_muscles] of a streaming step.
X_FORCE = row(OUTPUTS, "force")
X_ACTIVATION = row(OUTPUTS, "activation")
X_EXCITATION = row(OUTPUTS, "excitation")
X_LENGTH = row(OUTPUTS, "fiber_length")
X_VELOCITY = row(OUTPUTS, "fiber_velocity")
X_STRAIN = row(OUTPUTS, "tendon_strain")
X_PENNATION = row(OUTPUTS, "pennation_angle")
X_STIFFNESS = row(OUTPUTS, "stiffness")
X_STATUS = row(OUTPUTS, "status")
N_OUT = size(OUTPUTS)


@jit(error_model="numpy", _nrt=False)
def _model_step(exc, inv_mvc, clip, W, lengths, ma, gidx, dof_coord, dof_mask, dt, t_now, P,
                opts, sets, bx, cf, sz, S, ring, hist_u, hist_t, tr_t, tr_l, scratch, S_new,
                out_torque, out, do_commit, floor):  # fmt: skip
    """One frame of the EMG-driven model: excitations → activations → forces → joint torques.

    The committed state (``S``, ``ring``, histories, trace) is only read; the new state goes to
    ``S_new`` and is committed at the end if ``do_commit`` (else later with :func:`_commit`).
    Returns the number of muscles with a non-zero status.

    Parameters
    ----------
    exc
        Channel envelopes ``(n_channels,)``, scaled by ``inv_mvc``. ``clip`` bit 1: negatives
        set to 0; bit 4: minus the channel's running floor (:func:`_emg_floor`); bit 2: values
        above 1 set to 1 (in that order).
    floor
        ``(6, n_channels)``: committed floor (NaN before the first committed frame), tentative
        floor, rise per second, the channel excitations of this frame (scratch), committed and
        tentative time since the first frame (s).
    W
        Input → muscle mixing ``(n_muscles, n_inputs)``: the channels' mean (rows sum to 1),
        a synergy's weights, or nothing. Columns beyond ``n_channels`` are always-on inputs of
        value 1 (not scaled or clipped): their weight is a muscle's constant excitation.
    lengths, ma
        Geometry output for this pose: MTU lengths ``(n_geo,)`` m and moment arms
        ``(n_geo, n_coords)`` m; muscle ``m`` is geometry row ``gidx[m]``.
    dof_coord, dof_mask
        Coordinate column of each DOF ``(n_dofs,)``; which muscles count on it
        ``(n_muscles, n_dofs)``.
    out
        ``(N_OUT, n_muscles)``: rows ``X_*``.
    """
    n_m = W.shape[0]
    n_ch = exc.shape[0]
    n_in = W.shape[1]
    mode = opts[O_ACTIVATION]
    ceinms = opts[O_CEINMS] == 1
    n_bad = 0
    n_tr = ring[R_TIME_COUNT]
    # Pass 0: channel excitations (the floor is updated once per channel and frame).
    for c in range(n_ch):
        x = exc[c] * inv_mvc[c]
        if x < 0.0 and (clip & 1):
            x = 0.0
        if clip & 4:
            b = floor[0, c]
            if math.isnan(b):
                b = x
                elapsed = 0.0
            else:
                up = b + floor[2, c] * dt
                b = x if x < up else up
                elapsed = floor[4, c] + dt
            floor[1, c] = b
            floor[5, c] = elapsed
            x = x - _floor_weight(elapsed) * b
        if x > 1.0 and (clip & 2):
            x = 1.0
        floor[3, c] = x
    # Pass 1: excitations and activations.
    for m in range(n_m):
        e = 0.0
        for c in range(n_in):
            if W[m, c] != 0.0:
                # Columns past the channels are always-on inputs: W[m, c] is the muscle's
                # constant excitation.
                e += W[m, c] * (floor[3, c] if c < n_ch else 1.0)
        out[X_EXCITATION, m] = e
        if P[P_DELAY, m] > 0.0:
            e = _delayed_from_ring(hist_u, hist_t, ring, m, t_now, e, P[P_DELAY, m])
        if mode == 1:
            has_prev = S[SS_HAS, m] > 0.5
            c1 = P[P_C1, m]
            c2 = P[P_C2, m]
            b1 = c1 + c2
            b2 = c1 * c2
            u1 = S[SS_U1, m] if has_prev else e
            u2 = S[SS_U2, m] if has_prev else e
            un = (1.0 + b1 + b2) * e - b1 * u1 - b2 * u2
            S_new[SS_U2, m] = u1
            S_new[SS_U1, m] = un
            e = un
        else:
            S_new[SS_U1, m] = S[SS_U1, m]
            S_new[SS_U2, m] = S[SS_U2, m]
        out[X_ACTIVATION, m] = _activation(e, P[P_SHAPE, m])
    # Pass 2: muscle-tendon units. CEINMS-RT's fibre velocity is the end slope of a spline
    # through the trace (the stored points, oldest first, then the new one: at most
    # TRACE_SIZE); the times are every muscle's, so the slope's weights are computed once.
    keep = n_tr if n_tr < TRACE_SIZE else TRACE_SIZE - 1
    off = n_tr - keep
    weights = scratch[5]
    if ceinms:
        for k in range(keep):
            scratch[4, k] = tr_t[off + k]
        scratch[4, keep] = t_now
        _trace_weights(scratch[4], keep + 1, scratch[:4], weights)
    for m in range(n_m):
        a = out[X_ACTIVATION, m]
        x = lengths[gidx[m]]
        has_prev = S[SS_HAS, m] > 0.5
        l_prev = S[SS_LENGTH, m]
        v_prev = S[SS_VELOCITY, m]
        fmax_s = P[P_FMAX, m] * P[P_STRENGTH, m]
        lopt = P[P_LOPT, m]
        lts = P[P_LTS, m]
        h = lopt * math.sin(P[P_PENN, m])
        damping = P[P_DAMP, m]
        tk = _strain_scale(P[P_TSTRAIN, m])
        if not (math.isfinite(x) and math.isfinite(a) and dt > 0.0):
            for r in range(N_OUT):
                if r != X_ACTIVATION and r != X_EXCITATION:
                    out[r, m] = math.nan
            out[X_STATUS, m] = ST_INVALID
            S_new[SS_LENGTH, m] = l_prev
            S_new[SS_HAS, m] = S[SS_HAS, m]
            S_new[SS_VELOCITY, m] = v_prev
            n_bad += 1
            continue
        if opts[O_TENDON] == 0:
            length, st = _stiff_length(x, a, lts, h, ceinms, sets[S_SHIFT])
        else:
            length, st = _elastic_length(x, a, dt, l_prev, v_prev, has_prev, lopt, lts, h,
                                         damping, ceinms, opts[O_TENDON_CURVE], sets, bx, cf,
                                         sz, tk)  # fmt: skip
        if ceinms:
            # Slope of the spline through the stored points and the new one (weights above).
            v = 0.0
            for k in range(keep):
                v += weights[k] * (tr_l[m, off + k] - length)
        else:
            v = (length - l_prev) / dt if has_prev else 0.0
        force, eps, alpha, k = _mtu_output(x, a, length, v, st, fmax_s, lopt, lts, h, damping,
                                           opts, sets, bx, cf, sz, tk)  # fmt: skip
        out[X_FORCE, m] = force
        out[X_LENGTH, m] = length
        out[X_VELOCITY, m] = v
        out[X_STRAIN, m] = eps
        out[X_PENNATION, m] = alpha
        out[X_STIFFNESS, m] = k
        out[X_STATUS, m] = st
        if st != ST_OK:
            n_bad += 1
        S_new[SS_LENGTH, m] = length
        S_new[SS_HAS, m] = 1.0
        S_new[SS_VELOCITY, m] = v
    # Pass 3: joint torques (NaN if a contributing muscle's input was invalid).
    for j in range(out_torque.shape[0]):
        tq = 0.0
        c = dof_coord[j]
        for m in range(n_m):
            if dof_mask[m, j]:
                tq += out[X_FORCE, m] * ma[gidx[m], c]
        out_torque[j] = tq
    if do_commit:
        _commit(S, S_new, ring, hist_u, hist_t, tr_t, tr_l, t_now, out, ceinms)
        if clip & 4:
            for c in range(n_ch):
                floor[0, c] = floor[1, c]
                floor[4, c] = floor[5, c]
    return n_bad


@jit(error_model="numpy", _nrt=False)
def _commit(S, S_new, ring, hist_u, hist_t, tr_t, tr_l, t_now, out, trace):
    """Make the tentative state of the last :func:`_model_step` the committed one.

    ``trace``: also append the fibre lengths to the trace (CEINMS-RT's velocity).
    """
    n_m = S.shape[1]
    for r in range(S.shape[0]):
        for m in range(n_m):
            S[r, m] = S_new[r, m]
    # Excitation history (for delays).
    size = hist_t.shape[0]
    head = (ring[R_DELAY_HEAD] + 1) % size
    hist_t[head] = t_now
    for m in range(n_m):
        hist_u[m, head] = out[X_EXCITATION, m]
    ring[R_DELAY_HEAD] = head
    if ring[R_DELAY_COUNT] < size:
        ring[R_DELAY_COUNT] += 1
    if not trace:
        return
    # Fibre-length trace (CEINMS velocity), oldest first.
    n_tr = ring[R_TIME_COUNT]
    if n_tr == tr_t.shape[0]:
        for k in range(n_tr - 1):
            tr_t[k] = tr_t[k + 1]
            for m in range(n_m):
                tr_l[m, k] = tr_l[m, k + 1]
        n_tr -= 1
    tr_t[n_tr] = t_now
    for m in range(n_m):
        tr_l[m, n_tr] = S[SS_LENGTH, m]
    ring[R_TIME_COUNT] = n_tr + 1
