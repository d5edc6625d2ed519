"""The model's fused streaming kernels: geometry and muscles of one frame in one compiled call.

:func:`_model_step_packed` is a frame of the whole model on its packed buffers, read by name
(:func:`nmbc.model._layout.unpack`). ``_frame`` calls the geometry's per-pose kernel
(``nmbc.geometry.kernels.evaluate_pose``, the contract of ``docs/architecture.md``) and then
:func:`_model_step_packed`.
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
from nmbc.model._layout import unpack
from nmbc.muscle.kernels import model_step as _model_step

__all__ = [
    "BAND_DOF", "MEMBER_SLICE", "RESIDUAL_BIN", "_ensemble_frame", "_frame", "_model_step_packed",
]  # fmt: skip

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


# Inlined (numba IR) into their callers (_frame, _ensemble_frame): a call level less means one
# compilation less of _model_step's code inside theirs (numba optimises and compiles a callee's
# linked module again in each caller).
@jit(inline="always", error_model="numpy")
def _step(exc, dt, t_now, b, do_commit):
    """:func:`nmbc.muscle.kernels.model_step` on the named blocks ``b``
    (:class:`nmbc.model._layout.ModelBuffers`); returns the number of muscles with a non-zero
    status."""
    return _model_step(exc, b.inv_mvc, b.clip[0], b.weights, b.lengths, b.moment_arms,
                       b.geometry_index, b.dof_coord, b.dof_mask, dt, t_now, b.params,
                       b.options, b.settings, b.curve_x, b.curve_coeffs, b.curve_sizes, b.state,
                       b.ring, b.hist_u, b.hist_t, b.trace_t, b.trace_l, b.scratch, b.new_state,
                       b.torques, b.out, do_commit, b.floor)  # fmt: skip


@jit(inline="always", error_model="numpy")
def _model_step_packed(exc, dt, t_now, fb, ib, do_commit):
    """:func:`_step` on the packed buffers ``fb``/``ib`` (:mod:`nmbc.model._layout`): the
    stepper's call without the fused geometry."""
    return _step(exc, dt, t_now, unpack(fb, ib), do_commit)


@jit(error_model="numpy")
def _frame(q, exc, dt, t_now, g_muscles, g_axes, g_seg_f, g_seg_i, g_coefs, oor, fb, ib,
           do_commit):  # fmt: skip
    """Geometry at pose ``q`` then the muscles and torques; returns (n_failed, n_out).

    ``oor`` (bool, per geometry muscle) receives the out-of-range flags; passing it also
    gives ``evaluate_pose`` the signature the offline geometry compiles, so one compiled
    (cached) version serves both.
    """
    b = unpack(fb, ib)
    n_out = evaluate_pose(q, g_muscles, g_axes, g_seg_f, g_seg_i, g_coefs, b.lengths,
                          b.moment_arms, oor)  # fmt: skip
    n_bad = _step(exc, dt, t_now, b, do_commit)
    return n_bad, n_out


@jit(error_model="numpy")
def _ensemble_frame(q, exc, dt, g_muscles, g_axes, g_seg_f, g_seg_i, g_coefs, oor, fb, ib,
                    members, z, residual, band, torques):  # fmt: skip
    """Every member one committed frame at pose ``q``, then the band; returns (n_failed, n_out).

    ``members`` (:data:`MEMBER_SLICE`) locates each member's packed buffers in ``fb``/``ib``
    (the layout of :mod:`nmbc.model._layout`, offsets relative to the slice) and holds its
    time. The members share the geometry (same geometry rows), so the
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
    b0 = unpack(fb[first.f_start : first.f_stop], ib[first.i_start : first.i_stop])
    ndof = b0.torques.shape[0]
    ngeo, nc = b0.moment_arms.shape
    n_out = evaluate_pose(q, g_muscles, g_axes, g_seg_f, g_seg_i, g_coefs, b0.lengths,
                          b0.moment_arms, oor)  # fmt: skip
    n_bad = 0
    # A computed bool, not the literal True: a literal would compile _model_step a second time.
    commit = n > 0
    for k in range(n):
        m = members[k]
        b = unpack(fb[m.f_start : m.f_stop], ib[m.i_start : m.i_stop])
        if k > 0:
            for g in range(ngeo):
                b.lengths[g] = b0.lengths[g]
                for c in range(nc):
                    b.moment_arms[g, c] = b0.moment_arms[g, c]
        t_now = m.time + dt
        n_bad += _step(exc, dt, t_now, b, commit)
        m.time = t_now
        for j in range(ndof):
            torques[k, j] = b.torques[j]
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
