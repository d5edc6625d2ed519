"""Compiled evaluation of muscle-tendon lengths and moment arms from packed spline arrays.

Kernel API (callable from other ``@jit`` code, e.g. the model's streaming step)::

    n_out = evaluate_pose(q, muscles, axes, seg_f, seg_i, coefs, lengths_out, moment_arms_out,
                          out_of_range_out=None)

The packed arrays come from :meth:`nmbc.geometry.Geometry.packed` (:class:`PackedGeometry`):

``muscles`` int64 ``(n_muscles, 3)``
    Per muscle: first row of its axes in ``axes``, number of axes ``D``, offset
    of its coefficient block in ``coefs``.
``axes`` int64 ``(n_axes, 5)``
    Per axis: coordinate index into ``q`` (column of ``moment_arms_out``), first row of its
    segments in ``seg_f``/``seg_i``, number of segments, number of coefficients along the axis
    ``K``, stride of the axis in the muscle's C-ordered coefficient block.
``seg_f`` float64 ``(n_segments, 3)``
    Per segment: lower end, upper end (rad or m), interval width ``h``.
``seg_i`` int64 ``(n_segments, 2)``
    Per segment: number of intervals ``n``, index of its first coefficient along the axis.
``coefs`` float64 ``(n_coefficients,)``
    All muscles' coefficient blocks (m), each C-ordered over its axes.

``q`` is one pose (``n_coords``, rad or m) in the geometry's coordinate order. The kernel writes
``lengths_out[m]`` (m) and ``moment_arms_out[m, c] = −∂L/∂q_c`` (m; 0 for coordinates muscle
``m`` does not cross) and returns how many muscles had a crossed coordinate outside its fitted
range. Such a coordinate is clamped to the range: length and moment arms are those of the nearest
pose on the range boundary (not the derivative of the clamped function, which would be zero). A
NaN coordinate gives NaN length and moment arms for the muscles that cross it, and counts as out
of range.
"""

from __future__ import annotations

import numpy as np

from nmbc._numba import jit

__all__ = ["evaluate_pose"]

_SIXTH = 1.0 / 6.0


@jit(inline="always")
def _axis_basis(x, row, axes, seg_f, seg_i):
    """Basis of one axis at ``x``: first active coefficient, flag, 4 values, 4 q-derivatives.

    The flag is set when ``x`` was outside the axis's range (then clamped) or NaN (then the
    values and derivatives are NaN). Inlined, and returning scalars rather than filling arrays:
    a numba call that passes arrays costs more than this arithmetic.
    """
    s0 = axes[row, 1]
    ns = axes[row, 2]
    lo = seg_f[s0, 0]
    hi = seg_f[s0 + ns - 1, 1]
    flagged = False
    if not (x >= lo and x <= hi):
        flagged = True
        if x != x:
            nan = np.nan
            return seg_i[s0, 1], True, nan, nan, nan, nan, nan, nan, nan, nan
        x = lo if x < lo else hi
    s = s0
    while s < s0 + ns - 1 and x >= seg_f[s, 1]:
        s += 1
    n = seg_i[s, 0]
    ih = 1.0 / seg_f[s, 2]
    t = (x - seg_f[s, 0]) * ih
    i = int(np.floor(t))
    if i > n - 1:
        i = n - 1
    elif i < 0:
        i = 0
    u = t - i
    v = 1.0 - u
    u2 = u * u
    u3 = u2 * u
    # Uniform cubic B-spline basis on one interval (local u in [0, 1]) and d/dq = (d/du) / h.
    return (
        seg_i[s, 1] + i,
        flagged,
        v * v * v * _SIXTH,
        (3.0 * u3 - 6.0 * u2 + 4.0) * _SIXTH,
        (-3.0 * u3 + 3.0 * u2 + 3.0 * u + 1.0) * _SIXTH,
        u3 * _SIXTH,
        -0.5 * v * v * ih,
        (1.5 * u2 - 2.0 * u) * ih,
        (-1.5 * u2 + u + 0.5) * ih,
        0.5 * u2 * ih,
    )


@jit
def _eval_generic(k, q, muscles, axes, seg_f, seg_i, coefs, lengths_out, ma_out):
    """A muscle with three or more axes: walk its 4^D active coefficients with an odometer."""
    a0 = muscles[k, 0]
    nd = muscles[k, 1]
    c0 = muscles[k, 2]
    w = np.empty((nd, 4))
    dw = np.empty((nd, 4))
    first = np.empty(nd, dtype=np.int64)
    digit = np.empty(nd, dtype=np.int64)
    grad = np.zeros(nd)
    flagged = False
    for d in range(nd):
        row = a0 + d
        b, f, w0, w1, w2, w3, d0, d1, d2, d3 = _axis_basis(q[axes[row, 0]], row, axes, seg_f, seg_i)
        first[d] = b
        flagged = flagged or f
        w[d, 0] = w0
        w[d, 1] = w1
        w[d, 2] = w2
        w[d, 3] = w3
        dw[d, 0] = d0
        dw[d, 1] = d1
        dw[d, 2] = d2
        dw[d, 3] = d3
    length = 0.0
    total = 1 << (2 * nd)
    for t_idx in range(total):
        r = t_idx
        off = c0
        for d in range(nd):
            j = r & 3
            r >>= 2
            digit[d] = j
            off += (first[d] + j) * axes[a0 + d, 4]
        c = coefs[off]
        p = c
        for d in range(nd):
            p *= w[d, digit[d]]
        length += p
        for e in range(nd):
            pe = c * dw[e, digit[e]]
            for d in range(nd):
                if d != e:
                    pe *= w[d, digit[d]]
            grad[e] += pe
    lengths_out[k] = length
    for d in range(nd):
        ma_out[k, axes[a0 + d, 0]] = -grad[d]
    return flagged


@jit
def evaluate_pose(
    q, muscles, axes, seg_f, seg_i, coefs, lengths_out, moment_arms_out, out_of_range_out=None
):
    """Lengths and moment arms of every muscle at one pose; returns the out-of-range count.

    ``out_of_range_out`` (optional, bool ``(n_muscles,)``) receives each muscle's flag.
    """
    n_out = 0
    n_c = moment_arms_out.shape[1]
    for k in range(muscles.shape[0]):
        for c in range(n_c):
            moment_arms_out[k, c] = 0.0
        a0 = muscles[k, 0]
        nd = muscles[k, 1]
        c0 = muscles[k, 2]
        if nd == 1:
            ca = axes[a0, 0]
            b0, flag, w0, w1, w2, w3, d0, d1, d2, d3 = _axis_basis(q[ca], a0, axes, seg_f, seg_i)
            off = c0 + b0
            c_0 = coefs[off]
            c_1 = coefs[off + 1]
            c_2 = coefs[off + 2]
            c_3 = coefs[off + 3]
            lengths_out[k] = c_0 * w0 + c_1 * w1 + c_2 * w2 + c_3 * w3
            moment_arms_out[k, ca] = -(c_0 * d0 + c_1 * d1 + c_2 * d2 + c_3 * d3)
        elif nd == 2:
            ca = axes[a0, 0]
            cb = axes[a0 + 1, 0]
            b0, f0, u0, u1, u2, u3, du0, du1, du2, du3 = _axis_basis(q[ca], a0, axes, seg_f, seg_i)
            b1, f1, v0, v1, v2, v3, dv0, dv1, dv2, dv3 = _axis_basis(
                q[cb], a0 + 1, axes, seg_f, seg_i
            )
            flag = f0 or f1
            st0 = axes[a0, 4]
            length = 0.0
            g0 = 0.0
            g1 = 0.0
            for j0 in range(4):
                off = c0 + (b0 + j0) * st0 + b1
                c_0 = coefs[off]
                c_1 = coefs[off + 1]
                c_2 = coefs[off + 2]
                c_3 = coefs[off + 3]
                s = c_0 * v0 + c_1 * v1 + c_2 * v2 + c_3 * v3
                ds = c_0 * dv0 + c_1 * dv1 + c_2 * dv2 + c_3 * dv3
                if j0 == 0:
                    wu, dwu = u0, du0
                elif j0 == 1:
                    wu, dwu = u1, du1
                elif j0 == 2:
                    wu, dwu = u2, du2
                else:
                    wu, dwu = u3, du3
                length += wu * s
                g0 += dwu * s
                g1 += wu * ds
            lengths_out[k] = length
            moment_arms_out[k, ca] = -g0
            moment_arms_out[k, cb] = -g1
        else:
            flag = _eval_generic(
                k, q, muscles, axes, seg_f, seg_i, coefs, lengths_out, moment_arms_out
            )
        if out_of_range_out is not None:
            out_of_range_out[k] = flag
        if flag:
            n_out += 1
    return n_out


@jit
def _evaluate_frames(q, muscles, axes, seg_f, seg_i, coefs, lengths, moment_arms, out_of_range):
    """Whole-trial path: ``q (n, c)`` → ``lengths (n, m)``, ``moment_arms (n, m, c)``, flags."""
    total = 0
    for f in range(q.shape[0]):
        total += evaluate_pose(
            q[f], muscles, axes, seg_f, seg_i, coefs, lengths[f], moment_arms[f], out_of_range[f]
        )
    return total
