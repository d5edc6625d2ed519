"""The model's fused streaming kernel: geometry and muscles of one frame in one compiled call.

``_frame`` calls the geometry's per-pose kernel (``nmbc.geometry.kernels.evaluate_pose``, the
contract of ``docs/architecture.md``) and then :func:`nmbc.muscle._kernels._model_step_packed`.

Its cached compilation contains the geometry and muscle kernels; nmbc's cache key covers every
kernel file (:mod:`nmbc._cache`), so an edit of either recompiles it.
"""

from __future__ import annotations

from nmbc._numba import jit
from nmbc.geometry.kernels import evaluate_pose
from nmbc.muscle._kernels import H_F_L, H_F_R, H_NC, H_NGEO, _model_step_packed

__all__ = ["_frame"]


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
