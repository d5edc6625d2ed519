"""Which frames of the calibration objective count, and how much.

:func:`frame_weights` applies the exclusion rules of :mod:`nmbc.calibration.objective`
(inverse-dynamics spikes, heel-strike artefacts, non-finite torque, the first
``exclude_initial_s`` seconds) to the concatenated trials and gives each counted frame its
weight in the objective's sums; :func:`global_segments` checks the simulated ``[start, stop)``
frame ranges and places them on the concatenated frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from nmbc.calibration.objective_settings import ObjectiveSettings
from nmbc.errors import ConfigError, DataError
from nmbc.model.emgdriven import PreparedTrial
from nmbc.model.metrics import detect_spikes

__all__ = ["frame_weights", "global_segments"]


def frame_weights(
    trials: Sequence[PreparedTrial],
    offsets: np.ndarray,
    dof_idx: Sequence[int],
    dofs: Sequence[str],
    settings: ObjectiveSettings,
    extra_masks: Sequence[np.ndarray | None],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """Reference torques, weights and exclusions over the concatenated frames of ``trials``.

    Parameters
    ----------
    trials
        The prepared trials, concatenated in this order.
    offsets
        ``(T + 1,)`` first frame of each trial in the concatenation (and the total).
    dof_idx, dofs
        The calibrated DOFs: their columns in the model's DOFs, and their names.
    settings
        The objective's settings (spike rule, initial seconds, normalisation, penalty weight).
    extra_masks
        Per trial, ``(frames, model DOFs)`` bool of frames the heel-strike rule excludes, or
        ``None``.

    Returns
    -------
    tau, w, pen_w, counted, exclusions
        ``(n, D)`` inverse-dynamics torque, N·m (0 where not counted); ``(n, D)`` weight of each
        frame's squared error; ``(n,)`` weight of each frame's fibre-length penalty; ``(n, D)``
        bool frames that count; one report per trial and DOF
        (:meth:`~nmbc.calibration.objective.TorqueObjective.exclusions`).

    Raises
    ------
    DataError
        No frame of any trial counts.
    """
    s = settings
    n = int(offsets[-1])
    n_d = len(dof_idx)
    tau = np.zeros((n, n_d))
    w = np.zeros((n, n_d))
    pen_w = np.zeros(n)
    counted = np.zeros((n, n_d), dtype=bool)
    exclusions: list[dict[str, Any]] = []
    per_trial: list[tuple[int, list[int]]] = []
    for t, p in enumerate(trials):
        a, b = offsets[t], offsets[t + 1]
        rate = 1.0 / float(np.median(np.diff(p.time)))
        initial = p.time < p.time[0] + s.exclude_initial_s
        dofs_here = []
        for j, col in enumerate(dof_idx):
            ref = p.torques[:, col]
            finite = np.isfinite(ref)
            spikes = (
                detect_spikes(ref, rate, s.spike_rule) & finite
                if s.spike_rule is not None and finite.sum() >= 5
                else np.zeros(ref.size, dtype=bool)
            )
            extra = extra_masks[t]
            grf = (
                np.asarray(extra[:, col], dtype=bool) & finite & ~spikes
                if extra is not None
                else np.zeros(ref.size, dtype=bool)
            )
            keep = finite & ~spikes & ~initial & ~grf
            exclusions.append(
                {
                    "trial": p.name,
                    "dof": dofs[j],
                    "frames": int(ref.size),
                    "counted": int(keep.sum()),
                    "spike_frames": int(spikes.sum()),
                    "nonfinite_frames": int((~finite).sum()),
                    "heel_strike_frames": int(grf.sum()),
                    "initial_frames": int((initial & finite & ~spikes & ~grf).sum()),
                    "spike_times_s": [round(float(x), 3) for x in p.time[spikes][:200]],
                    "heel_strike_times_s": [
                        round(float(x), 3) for x in p.time[grf & ~np.roll(grf, 1)][:200]
                    ],
                }
            )
            if keep.sum() < 2:
                continue
            dofs_here.append(j)
            counted[a:b, j] = keep
            tau[a:b, j] = np.where(keep, ref, 0.0)
        per_trial.append((t, dofs_here))
    active = [(t, ds) for t, ds in per_trial if ds]
    if not active:
        raise DataError("no frame of any trial counts (all excluded or non-finite torques)")
    n_trials = len(active)
    for t, ds in active:
        a, b = offsets[t], offsets[t + 1]
        for j in ds:
            keep = counted[a:b, j]
            scale = 1.0
            if s.normalise == "variance":
                scale = float(np.var(tau[a:b, j][keep], ddof=1)) or 1.0
            w[a:b, j] = np.where(keep, 1.0 / (n_trials * len(ds) * keep.sum() * scale), 0.0)
        any_dof = counted[a:b].any(axis=1)
        pen_w[a:b] = np.where(any_dof, 1.0 / (n_trials * any_dof.sum()), 0.0)
    if s.penalty_weight == 0:
        pen_w[:] = 0.0
    return tau, w, pen_w, counted, exclusions


def global_segments(
    trials: Sequence[PreparedTrial],
    pieces: Sequence[np.ndarray | None],
    offsets: np.ndarray,
) -> np.ndarray:
    """``(S, 2)`` int64 ``[start, stop)`` ranges over the concatenated frames (checked)."""
    rows = []
    for t, (p, seg) in enumerate(zip(trials, pieces, strict=True)):
        n = p.time.size
        if seg is None:
            rows.append((0 + offsets[t], n + offsets[t]))
            continue
        seg = np.asarray(seg)
        if seg.ndim != 2 or seg.shape[1] != 2 or seg.shape[0] == 0:
            raise ConfigError(
                f"segments of trial '{p.name}' must be a (k, 2) array of [start, stop) "
                f"frames, got shape {seg.shape}"
            )
        prev = 0
        for a, b in seg.tolist():
            if not (a >= prev and b > a and b <= n) or a != int(a) or b != int(b):
                raise ConfigError(
                    f"segments of trial '{p.name}': [{a}, {b}) is not a sorted, disjoint, "
                    f"non-empty frame range inside its {n} frames"
                )
            rows.append((int(a) + offsets[t], int(b) + offsets[t]))
            prev = b
    return np.ascontiguousarray(np.array(rows, dtype=np.int64).reshape(-1, 2))
