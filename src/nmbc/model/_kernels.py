"""The model's fused streaming kernels: geometry and muscles of one frame in one compiled call.

``_frame`` calls the geometry's per-pose kernel (``nmbc.geometry.kernels.evaluate_pose``, the
contract of ``docs/architecture.md``) and then :func:`nmbc.muscle._kernels._model_step_packed`.
``_ensemble_frame`` does the same for every member of an ensemble (the geometry evaluated once,
members' packed buffers back to back in two arrays) and the band of :mod:`nmbc.model.band`.

Its cached compilation contains the geometry and muscle kernels; nmbc's cache key covers every
kernel file (:mod:`nmbc._cache`), so an edit of either recompiles it.
"""

from __future__ import annotations

import math

import numpy as np

from nmbc._numba import jit
from nmbc.geometry.kernels import evaluate_pose
from nmbc.muscle._kernels import H_F_L, H_F_R, H_F_TQ, H_NC, H_NDOF, H_NGEO, _model_step_packed

__all__ = ["BAND_DOF", "MEMBER_SLICE", "RESIDUAL_BIN", "_ensemble_frame", "_frame"]

#: One row per ensemble member: where its packed buffers lie in the ensemble's float and int
#: arrays (``[start, stop)``) and its committed time (s, advanced by ``_ensemble_frame``).
MEMBER_SLICE = np.dtype(
    [("f_start", np.int64), ("f_stop", np.int64), ("i_start", np.int64), ("i_stop", np.int64),
     ("time", np.float64)]
)  # fmt: skip
#: One bin of a DOF's out-of-bag model error at the band's level (``LevelResidual``): the bin's
#: upper edge (N·m of the ensemble-mean torque; +inf for the last bin and the padding), the
#: residual's median and its lower and upper half-widths, N·m.
RESIDUAL_BIN = np.dtype(
    [("upper_edge", np.float64), ("mid", np.float64), ("a_lo", np.float64), ("a_hi", np.float64)]
)
#: One row per DOF: the number of residual bins it uses (0: none stored, the band is the
#: members' spread alone), then the frame's mean and band bounds, N·m (written by the kernel).
BAND_DOF = np.dtype(
    [("n_bins", np.int64), ("mean", np.float64), ("lower", np.float64), ("upper", np.float64)]
)


@jit(error_model="numpy")
def _frame(q, exc, dt, t_now, g_muscles, g_axes, g_seg_f, g_seg_i, g_coefs, oor, fb, ib,
           do_commit):  # fmt: skip
    """Geometry at pose ``q`` then the muscles and torques; returns (n_failed, n_out).

    ``oor`` (bool, per geometry muscle) receives the out-of-range flags; passing it also
    gives ``evaluate_pose`` the signature the offline geometry compiles, so one compiled
    (cached) version serves both.
    """
    ngeo = ib[H_NGEO]
    nc = ib[H_NC]
    o = ib[H_F_L]
    lengths = fb[o : o + ngeo]
    o = ib[H_F_R]
    ma = fb[o : o + ngeo * nc].reshape((ngeo, nc))
    n_out = evaluate_pose(q, g_muscles, g_axes, g_seg_f, g_seg_i, g_coefs, lengths, ma, oor)
    n_bad = _model_step_packed(exc, dt, t_now, fb, ib, do_commit)
    return n_bad, n_out


@jit(error_model="numpy")
def _ensemble_frame(q, exc, dt, g_muscles, g_axes, g_seg_f, g_seg_i, g_coefs, oor, fb, ib,
                    members, z, residual, band, torques):  # fmt: skip
    """Every member one committed frame at pose ``q``, then the band; returns (n_failed, n_out).

    ``members`` (:data:`MEMBER_SLICE`) locates each member's packed buffers in ``fb``/``ib``
    (the layout of :func:`nmbc.muscle._kernels._model_step_packed`, offsets relative to the
    slice) and holds its time. The members share the geometry (same geometry rows), so the
    pose is evaluated once, into the first member's lengths and moment arms, and copied to the
    others'. ``torques`` ``(n_members, n_dofs)`` receives each member's torque (N·m).

    The band (as :meth:`nmbc.model.band_stepper.EnsembleStepper.step_each` and the offline
    :func:`nmbc.model.band.estimate_band`): per DOF, ``h = z · s`` with ``s`` the members'
    standard deviation (ddof 1; 0 for one member), and, where ``band[j].n_bins > 0``, the
    out-of-bag error of the bin of the mean (``residual[j]``, :data:`RESIDUAL_BIN`) added in
    quadrature: ``mean + mid ∓ sqrt(a² + h²)``. A non-finite member makes the mean and the band
    non-finite (never a narrower band).
    """
    n = members.shape[0]
    first = members[0]
    f0 = fb[first.f_start : first.f_stop]
    i0 = ib[first.i_start : first.i_stop]
    ngeo = i0[H_NGEO]
    nc = i0[H_NC]
    ndof = i0[H_NDOF]
    o_l = i0[H_F_L]
    o_r = i0[H_F_R]
    n_out = evaluate_pose(q, g_muscles, g_axes, g_seg_f, g_seg_i, g_coefs, f0[o_l : o_l + ngeo],
                          f0[o_r : o_r + ngeo * nc].reshape((ngeo, nc)), oor)  # fmt: skip
    n_bad = 0
    # A computed bool, not the literal True: a literal would compile _model_step a second time.
    commit = n > 0
    for k in range(n):
        m = members[k]
        f = fb[m.f_start : m.f_stop]
        i = ib[m.i_start : m.i_stop]
        if k > 0:
            o = i[H_F_L]
            for g in range(ngeo):
                f[o + g] = f0[o_l + g]
            o = i[H_F_R]
            for g in range(ngeo * nc):
                f[o + g] = f0[o_r + g]
        t_now = m.time + dt
        n_bad += _model_step_packed(exc, dt, t_now, f, i, commit)
        m.time = t_now
        o = i[H_F_TQ]
        for j in range(ndof):
            torques[k, j] = f[o + j]
    for j in range(ndof):
        acc = 0.0
        for k in range(n):
            acc += torques[k, j]
        mean = acc / n
        h = 0.0
        if n > 1:
            ss = 0.0
            for k in range(n):
                d = torques[k, j] - mean
                ss += d * d
            h = z * math.sqrt(ss / (n - 1))
        lower = mean - h
        upper = mean + h
        nb = band[j].n_bins
        if nb > 0 and math.isfinite(mean):
            b = 0  # the bin of the mean: numpy's searchsorted(edges, mean, side="right")
            while b < nb - 1 and residual[j, b].upper_edge <= mean:
                b += 1
            r = residual[j, b]
            lower = mean + r.mid - math.sqrt(r.a_lo * r.a_lo + h * h)
            upper = mean + r.mid + math.sqrt(r.a_hi * r.a_hi + h * h)
        band[j].mean = mean
        band[j].lower = lower
        band[j].upper = upper
    return n_bad, n_out
