"""The calibration objective (Appendix F) over prepared trials, with CEINMS's "fast" mode.

Objective
---------
For trials ``t = 1..T`` and calibrated DOFs ``d`` (those with inverse-dynamics torque in the
trial), over the frames ``R_td`` that count::

    J = 1/T Σ_t [ 1/D_t Σ_d 1/|R_td| Σ_{r ∈ R_td} (τ_model − τ_ID)² / s_td
                  + 1/|R_t| Σ_{r ∈ R_t} Σ_m P(l_m(r) / L_opt,m) ]

``s_td = 1`` gives the appendix's mean squared torque error (N·m²); ``normalise="variance"``
divides by the variance of ``τ_ID`` over the counted frames, as CEINMS does (dimensionless, so
trials and DOFs of different size weigh the same). ``R_t`` are the frames that count for some
DOF of trial ``t``.

Penalty ``P`` (fibre lengths): zero inside ``fiber_length_range`` (default ``[0.5, 1.5] ×
L_opt``); outside, ``penalty_weight · |l̃ − 1|^penalty_exponent`` (``penalty_form="deviation"``,
CEINMS: weight 100; CEINMS-RT's code uses exponent 1, the field notes exponent 2, the default
here) or ``penalty_weight · (distance outside the range)^exponent`` (``"excess"``, continuous at
the range's ends). ``penalty_weight = 0`` switches it off. The penalty has the objective's
units (N·m² per muscle-frame with ``normalise="none"``).

Prior (MAP calibration)
-----------------------
With ``prior_weight = w > 0`` the objective gains ``w · 1/K Σ_k ((x_k − x0_k)/(u_k − l_k))²``
over the ``K`` coordinates: a Gaussian prior centred on the starting (generic or previously
calibrated) values ``x0`` with a width proportional to each coordinate's range, in the
objective's units. ``w = 0`` (the default) is the plain least-squares fit.

Frames that do not count
------------------------
* inverse-dynamics spikes found by :func:`nmbc.model.metrics.detect_spikes` (the documented
  heel-strike rule of ``nmbc evaluate``) in each trial and DOF, unless ``spike_rule=None``;
* heel-strike artefacts found by :class:`HeelStrikeRule` (needs the trial's ground reaction
  forces; applied by the :class:`~nmbc.calibration.Calibrator`, passed here as ``exclude``):
  an ankle moment the ground reaction cannot produce;
* non-finite inverse-dynamics values;
* the first ``exclude_initial_s`` seconds of each trial (the activation recursion, the delay and
  the fibre state start from rest there).

The model is still simulated over every frame (its states need them); excluded frames only drop
out of the sums. :meth:`TorqueObjective.exclusions` reports them.

Simulating pieces of the trials
-------------------------------
``segments`` (per trial, ``[start, stop)`` frame ranges) restricts the muscle-tendon units to
those frames: an ensemble member that fits half of the gait cycles simulates each run of kept
cycles plus a short lead-in (:func:`nmbc.calibration.ensemble.lead_in_frames`) instead of the
whole trial. Activations are still computed over whole trials (they are cheap, and exact
then), and every frame that counts must lie in a segment; the fibre state restarts at each
segment's first frame. Weights, exclusions and fits are those of the whole trials.

Fast mode
---------
:class:`TorqueObjective` is an :class:`~nmbc.calibration.annealing.IncrementalObjective`: a
trial point changes one coordinate, and only the muscles that coordinate sets (one muscle; all
members of a strength group; all muscles for a global parameter) are simulated again, in
compiled kernels on both cores (:mod:`nmbc.calibration._kernels`). The torque of the other
muscles is reused from the committed point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from nmbc.calibration import _kernels as ck
from nmbc.calibration.objective_frames import frame_weights, global_segments
from nmbc.calibration.objective_settings import HeelStrikeRule, ObjectiveSettings, TrialFit
from nmbc.calibration.parameters import KINDS, MODEL_KINDS, CalibrationCoordinate
from nmbc.errors import ConfigError, DataError
from nmbc.model.emgdriven import EmgDrivenModel, PreparedTrial
from nmbc.model.metrics import r_squared, rmse
from nmbc.muscle.mtu import (
    MuscleTendonParams,
    option,
    parameter_row,
    setting,
    velocity_weights,
)  # fmt: skip

__all__ = [
    "PARAMETER_KINDS",
    "SETTING_KINDS",
    "HeelStrikeRule",
    "ObjectiveSettings",
    "TorqueObjective",
    "TrialFit",
]

#: The muscle parameters calibration can change (names of the packed parameter matrix,
#: :func:`nmbc.muscle.mtu.parameter_row`): the calibrated kinds that are not model-wide.
PARAMETER_KINDS = tuple(k for k in KINDS if k not in MODEL_KINDS)

#: Kinds that change a muscle's activation (the others reuse the committed activations).
ACTIVATION_KINDS = ("shape_factor", "c1", "c2", "delay")

#: Model-wide settings calibration can change (names of the kernels' settings array,
#: :func:`nmbc.muscle.mtu.setting`).
SETTING_KINDS = MODEL_KINDS


class TorqueObjective:
    """The objective of :mod:`nmbc.calibration.objective` as an incremental objective.

    Parameters
    ----------
    model
        The EMG-driven model (its subject's parameters are the values of every parameter that is
        not a coordinate).
    trials
        Prepared trials (:meth:`EmgDrivenModel.prepare`), with inverse-dynamics torques.
    coordinates
        What the annealer changes (:func:`nmbc.calibration.parameters.resolve_parameters`).
    dofs
        DOFs to fit (default: every model DOF with inverse-dynamics torque in some trial).
    settings
        Objective settings.
    exclude
        Per trial, ``None`` or a bool ``(n_frames, n_model_dofs)`` of further frames to leave out
        (the calibrator passes :class:`HeelStrikeRule` masks here).
    segments
        Per trial, ``None`` (every frame) or an int ``(k, 2)`` array of ``[start, stop)`` frame
        ranges, sorted and disjoint, to simulate the muscle-tendon units on (module docstring:
        "Simulating pieces of the trials"); frames outside them must not count.
    """

    def __init__(
        self,
        model: EmgDrivenModel,
        trials: Sequence[PreparedTrial],
        coordinates: Sequence[CalibrationCoordinate],
        dofs: Sequence[str] | None = None,
        settings: ObjectiveSettings | None = None,
        exclude: Sequence[np.ndarray | None] | None = None,
        segments: Sequence[np.ndarray | None] | None = None,
    ) -> None:
        self.model = model
        self.settings = settings or ObjectiveSettings()
        self.settings.validate()
        self.coordinates = tuple(coordinates)
        if not trials:
            raise ConfigError("calibration needs at least one trial")
        if not self.coordinates:
            raise ConfigError("calibration needs at least one parameter")
        self.trials = tuple(trials)
        if exclude is not None and len(exclude) != len(self.trials):
            raise ConfigError(f"exclude: expected {len(self.trials)} masks, got {len(exclude)}")
        self._extra = list(exclude) if exclude is not None else [None] * len(self.trials)
        if segments is not None and len(segments) != len(self.trials):
            raise ConfigError(f"segments: expected {len(self.trials)} entries, got {len(segments)}")
        self._pieces = list(segments) if segments is not None else [None] * len(self.trials)
        for p, mask in zip(self.trials, self._extra, strict=True):
            if mask is not None and np.shape(mask) != (p.time.size, len(model.dof_names)):
                raise ConfigError(
                    f"exclude mask of trial '{p.name}' must have shape "
                    f"({p.time.size}, {len(model.dof_names)}), got {np.shape(mask)}"
                )
        model_dofs = model.dof_names
        if dofs is None:
            dofs = [
                d
                for j, d in enumerate(model_dofs)
                if any(p.torques is not None and np.isfinite(p.torques[:, j]).any() for p in trials)
            ]
            if not dofs:
                raise DataError(
                    "no trial has inverse-dynamics torque for the model's DOFs "
                    f"({', '.join(model_dofs)})"
                )
        for d in dofs:
            if d not in model_dofs:
                raise ConfigError(
                    f"DOF '{d}' is not a DOF of the subject ({', '.join(model_dofs)})"
                )
        self.dofs = tuple(dofs)
        dof_idx = [model_dofs.index(d) for d in self.dofs]
        n_m = len(model.muscle_names)
        for c in self.coordinates:
            if c.kind not in PARAMETER_KINDS and c.kind not in SETTING_KINDS:
                raise ConfigError(f"unknown calibration parameter '{c.kind}'")
            if c.kind in SETTING_KINDS and len(c.muscles) != n_m:
                raise ConfigError(
                    f"coordinate '{c.label}': a model setting must apply to every muscle"
                )
            if any(m < 0 or m >= n_m for m in c.muscles):
                raise ConfigError(f"coordinate '{c.label}' names a muscle outside the model")
        P, opts, sets, (bx, cf, sz) = model._packed()
        self._P0 = np.ascontiguousarray(P)
        self._opts = opts
        self._S0 = np.ascontiguousarray(sets)
        self._S = self._S0.copy()
        self._curves = (bx, cf, sz)
        stiff = option(opts, "tendon") == 0 and option(opts, "ceinms") == 0
        self._chunk = int(self.settings.chunk_frames) if stiff else 0
        self._build(dof_idx)
        n = self._time.size
        self._F = np.zeros((n_m, n))
        self._L = np.zeros((n_m, n))
        self._act = np.zeros((n_m, n))
        self._torque = np.zeros((n, len(self.dofs)))
        self._pen = np.zeros(n_m)
        self._fail = np.zeros(n_m, dtype=np.int64)
        self._sF = np.zeros((n_m, n))
        self._sL = np.zeros((n_m, n))
        self._sact = np.zeros((n_m, n))
        self._spen = np.zeros(n_m)
        self._sfail = np.zeros(n_m, dtype=np.int64)
        self._P = self._P0.copy()
        self._muscle_sets = [np.array(c.muscles, dtype=np.int64) for c in self.coordinates]
        self._all = np.arange(n_m, dtype=np.int64)
        self._pending: tuple[int, float, np.ndarray, np.ndarray] | None = None
        self._committed = False
        self.n_evaluations = 0
        self.error = math.nan
        self.penalty = math.nan
        self.prior = 0.0
        span = np.array([c.upper - c.lower for c in self.coordinates])
        self._prior_center = np.array([c.start for c in self.coordinates])
        self._prior_scale = float(self.settings.prior_weight) / len(self.coordinates) / span**2
        self._prior_terms = np.zeros(len(self.coordinates))

    # -- set-up ------------------------------------------------------------------------------

    def _build(self, dof_idx: list[int]) -> None:
        s = self.settings
        trials = self.trials
        for p in trials:
            if p.torques is None:
                raise DataError(f"trial '{p.name}' has no inverse-dynamics torques (id.sto)")
            if p.time.size < 2:
                raise DataError(f"trial '{p.name}' has fewer than 2 frames")
        sizes = [p.time.size for p in trials]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        n = int(offsets[-1])
        self._offsets = offsets
        self._time = np.ascontiguousarray(np.concatenate([p.time for p in trials]))
        self._segments = global_segments(self.trials, self._pieces, offsets)
        # CEINMS-RT's fibre-velocity weights depend on the frame times only: computed once here
        # instead of per muscle, frame and evaluation (restarting where the fibre state does).
        bounds = np.unique(np.concatenate([offsets, self._segments.ravel()]))
        self._wtab = velocity_weights(self._time, self._opts, bounds)
        self._exc = np.ascontiguousarray(np.concatenate([p.excitations for p in trials], axis=1))
        self._lmt = np.ascontiguousarray(np.concatenate([p.lengths for p in trials], axis=1))
        self._ma = np.ascontiguousarray(
            np.concatenate([p.moment_arms[:, :, dof_idx] for p in trials], axis=1)
        )
        tau, w, pen_w, counted, self._exclusions = frame_weights(
            trials, offsets, dof_idx, self.dofs, s, self._extra
        )
        simulated = np.zeros(n, dtype=bool)
        for a, b in self._segments:
            simulated[a:b] = True
        outside = ~simulated & ((w > 0).any(axis=1) | (pen_w > 0))
        if outside.any():
            g = int(np.argmax(outside))
            t = int(np.searchsorted(offsets, g, side="right")) - 1
            raise ConfigError(
                f"segments of trial '{trials[t].name}': frame {g - offsets[t]} counts in the "
                "objective but lies outside every simulated segment"
            )
        self._tau = np.ascontiguousarray(tau)
        self._w = np.ascontiguousarray(w)
        self._pen_w = pen_w
        self._counted = counted
        self._pen_args = (
            float(s.fiber_length_range[0]),
            float(s.fiber_length_range[1]),
            float(s.penalty_weight),
            float(s.penalty_exponent),
            ck.PENALTY_FORMS.index(s.penalty_form),
        )

    @property
    def simulated_frames(self) -> int:
        """Frames whose muscle-tendon units an evaluation simulates (all, without segments)."""
        return int(sum(b - a for a, b in self._segments))

    # -- parameters --------------------------------------------------------------------------

    @property
    def start(self) -> np.ndarray:
        """Starting point (the coordinates' start values)."""
        return np.array([c.start for c in self.coordinates])

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds."""
        return np.array([c.lower for c in self.coordinates])

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds."""
        return np.array([c.upper for c in self.coordinates])

    def packed_at(self, x: np.ndarray) -> np.ndarray:
        """Packed parameter matrix (:meth:`~nmbc.muscle.mtu.MuscleTendonParams.packed`) at point
        ``x``."""
        x = np.asarray(x, dtype=float)
        if x.shape != (len(self.coordinates),):
            raise ConfigError(
                f"expected {len(self.coordinates)} parameter values, got shape {x.shape}"
            )
        P = self._P0.copy()
        for c, v in zip(self.coordinates, x, strict=True):
            if c.kind in PARAMETER_KINDS:
                parameter_row(P, c.kind)[list(c.muscles)] = v
        return P

    def settings_at(self, x: np.ndarray) -> np.ndarray:
        """The kernels' model settings array at point ``x``."""
        S = self._S0.copy()
        for c, v in zip(self.coordinates, np.asarray(x, dtype=float), strict=True):
            if c.kind in SETTING_KINDS:
                setting(S, c.kind, v)
        return S

    def model_settings_at(self, x: np.ndarray) -> dict[str, float]:
        """Calibrated model-wide settings at ``x`` (``[model]`` fields of the subject)."""
        return {
            c.kind: float(v)
            for c, v in zip(self.coordinates, np.asarray(x, dtype=float), strict=True)
            if c.kind in SETTING_KINDS
        }

    def params_at(self, x: np.ndarray) -> MuscleTendonParams:
        """Muscle parameters at point ``x`` (the subject's values elsewhere)."""
        return MuscleTendonParams.from_packed(self.model.params.names, self.packed_at(x))

    # -- kernels -----------------------------------------------------------------------------

    def _simulate(
        self, muscles: np.ndarray, P: np.ndarray, S: np.ndarray, act, force, lnorm, pen, fail,
        keep_act: int = 0,
    ) -> None:  # fmt: skip
        bx, cf, sz = self._curves
        ck._compute_muscles(
            muscles, self._time, self._exc, self._lmt, self._offsets, self._segments, P,
            self._opts, S,
            bx, cf, sz, self._wtab, self._chunk, self._pen_w, *self._pen_args, act, force,
            lnorm, pen, fail, keep_act,
        )  # fmt: skip

    def _penalty_with(self, muscles: np.ndarray, new: np.ndarray) -> float:
        pen = self._pen.copy()
        pen[muscles] = new[: muscles.size]
        return float(ck._sum_ordered(pen))

    # -- IncrementalObjective ----------------------------------------------------------------

    def reset(self, x: np.ndarray) -> float:
        """Simulate every muscle at ``x``, commit it and return its cost."""
        P = self.packed_at(x)
        S = self.settings_at(x)
        self._simulate(self._all, P, S, self._act, self._F, self._L, self._pen, self._fail)
        ck._torques(self._F, self._ma, self._segments, self._torque)
        self._P = P
        self._S = S
        self._pending = None
        self._committed = True
        self.n_evaluations += 1
        none = np.zeros(0, dtype=np.int64)
        err = ck._torque_error(none, self._sF[:0], self._F, self._torque, self._ma, self._tau,
                               self._w, self._segments)  # fmt: skip
        self.error = float(err)
        self.penalty = float(ck._sum_ordered(self._pen))
        self._prior_terms = self._prior_at(np.asarray(x, dtype=float))
        self.prior = float(self._prior_terms.sum())
        return self.error + self.penalty + self.prior

    def trial(self, index: int, value: float) -> float:
        """Cost of the committed point with coordinate ``index`` set to ``value``."""
        if not self._committed:
            raise ConfigError("TorqueObjective.trial() needs reset(x) first")
        muscles = self._muscle_sets[index]
        k = muscles.size
        kind = self.coordinates[index].kind
        P = self._P
        S = self._S
        if kind in SETTING_KINDS:
            S = S.copy()
            setting(S, kind, value)
        else:
            P = P.copy()
            parameter_row(P, kind)[muscles] = value
        keep_act = 0
        if kind not in ACTIVATION_KINDS:
            # Strength, lengths and v_max do not change activations: reuse the committed ones.
            self._sact[:k] = self._act[muscles]
            keep_act = 1
        self._simulate(muscles, P, S, self._sact[:k], self._sF[:k], self._sL[:k],
                       self._spen[:k], self._sfail[:k], keep_act)  # fmt: skip
        err = ck._torque_error(muscles, self._sF[:k], self._F, self._torque, self._ma, self._tau,
                               self._w, self._segments)  # fmt: skip
        self._pending = (index, float(value), P, S)
        self.n_evaluations += 1
        prior = self.prior
        if self.settings.prior_weight > 0:
            new = self._prior_scale[index] * (value - self._prior_center[index]) ** 2
            prior = float(self._prior_terms.sum() - self._prior_terms[index] + new)
        return float(err) + self._penalty_with(muscles, self._spen) + prior

    def accept(self) -> None:
        """Commit the last trial point."""
        if self._pending is None:
            raise ConfigError("TorqueObjective.accept() needs a trial() first")
        index, _, P, S = self._pending
        muscles = self._muscle_sets[index]
        k = muscles.size
        ck._commit(muscles, self._sF[:k], self._sL[:k], self._F, self._L)
        self._act[muscles] = self._sact[:k]
        self._pen[muscles] = self._spen[:k]
        if self.settings.prior_weight > 0:
            value = self._pending[1]
            self._prior_terms[index] = (
                self._prior_scale[index] * (value - self._prior_center[index]) ** 2
            )
            self.prior = float(self._prior_terms.sum())
        self._fail[muscles] = self._sfail[:k]
        ck._torques(self._F, self._ma, self._segments, self._torque)
        self._P = P
        self._S = S
        self._pending = None

    # -- evaluation --------------------------------------------------------------------------

    def evaluate(self, x: np.ndarray) -> float:
        """Cost at ``x`` from scratch (every muscle), without touching the committed point."""
        P = self.packed_at(x)
        S = self.settings_at(x)
        n_m, n = self._F.shape
        act, F, L = np.zeros((n_m, n)), np.zeros((n_m, n)), np.zeros((n_m, n))
        pen, fail = np.zeros(n_m), np.zeros(n_m, dtype=np.int64)
        self._simulate(self._all, P, S, act, F, L, pen, fail)
        torque = np.zeros_like(self._torque)
        ck._torques(F, self._ma, self._segments, torque)
        none = np.zeros(0, dtype=np.int64)
        err = ck._torque_error(none, F[:0], F, torque, self._ma, self._tau, self._w,
                               self._segments)  # fmt: skip
        return float(err) + float(ck._sum_ordered(pen)) + float(self._prior_at(x).sum())

    def _prior_at(self, x: np.ndarray) -> np.ndarray:
        """Per-coordinate prior terms at ``x`` (zeros without a prior)."""
        if self.settings.prior_weight == 0:
            return np.zeros(len(self.coordinates))
        return self._prior_scale * (np.asarray(x, dtype=float) - self._prior_center) ** 2

    def __call__(self, x: np.ndarray) -> float:
        return self.evaluate(x)

    def committed(self) -> dict[str, np.ndarray]:
        """Committed arrays (copies): ``force``, ``fiber_length_norm``, ``activation``
        ``(n_muscles, n_frames)``, ``torque`` ``(n_frames, n_dofs)``, concatenated over trials."""
        if not self._committed:
            raise ConfigError("no committed point: call reset(x) first")
        return {
            "force": self._F.copy(),
            "fiber_length_norm": self._L.copy(),
            "activation": self._act.copy(),
            "torque": self._torque.copy(),
        }

    def fits(self) -> list[TrialFit]:
        """R² and RMSE per trial and DOF at the committed point, over the counted frames."""
        if not self._committed:
            raise ConfigError("no committed point: call reset(x) first")
        out = []
        ex = {(e["trial"], e["dof"]): e for e in self._exclusions}
        for t, p in enumerate(self.trials):
            a, b = self._offsets[t], self._offsets[t + 1]
            for j, dof in enumerate(self.dofs):
                keep = self._counted[a:b, j]
                e = ex[(p.name, dof)]
                est = self._torque[a:b, j][keep]
                ref = self._tau[a:b, j][keep]
                out.append(
                    TrialFit(
                        trial=p.name,
                        dof=dof,
                        r2=r_squared(est, ref) if keep.sum() > 1 else math.nan,
                        rmse_nm=rmse(est, ref) if keep.sum() else math.nan,
                        n_frames=int(b - a),
                        n_counted=int(keep.sum()),
                        n_spike_frames=e["spike_frames"],
                        n_heel_strike=e["heel_strike_frames"],
                        n_nonfinite=e["nonfinite_frames"],
                        n_initial=e["initial_frames"],
                    )
                )
        return out

    def exclusions(self) -> list[dict[str, Any]]:
        """Per trial and DOF: frames, counted frames, and why the others were excluded."""
        return [dict(e) for e in self._exclusions]

    def penalty_report(self) -> dict[str, dict[str, float]]:
        """Per muscle at the committed point: fibre length range (× L_opt), share of counted
        frames outside the penalty range, weighted penalty, frames with a failed equilibrium."""
        if not self._committed:
            raise ConfigError("no committed point: call reset(x) first")
        lo, hi = self.settings.fiber_length_range
        mask = self._pen_w > 0 if self.settings.penalty_weight > 0 else self._counted.any(axis=1)
        out = {}
        for m, name in enumerate(self.model.muscle_names):
            x = self._L[m][mask]
            x = x[np.isfinite(x)]
            outside = (x < lo) | (x > hi)
            out[name] = {
                "fiber_length_min": float(x.min()) if x.size else math.nan,
                "fiber_length_max": float(x.max()) if x.size else math.nan,
                "fraction_outside": float(outside.mean()) if x.size else 0.0,
                "penalty": float(self._pen[m]),
                "failed_frames": int(self._fail[m]),
            }
        return out
