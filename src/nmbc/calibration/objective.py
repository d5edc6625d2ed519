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

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from nmbc.calibration import _kernels as ck
from nmbc.calibration.parameters import CalibrationCoordinate
from nmbc.errors import ConfigError, DataError
from nmbc.model.emgdriven import EmgDrivenModel, PreparedTrial
from nmbc.model.metrics import SpikeRule, detect_spikes, r_squared, rmse
from nmbc.muscle import _kernels as mk
from nmbc.muscle.mtu import MuscleTendonParams

__all__ = [
    "KIND_ROWS",
    "SETTING_ROWS",
    "HeelStrikeRule",
    "ObjectiveSettings",
    "TorqueObjective",
    "TrialFit",
]

log = logging.getLogger(__name__)

#: Row of the packed parameter matrix each calibrated kind writes.
KIND_ROWS = {
    "shape_factor": mk.P_SHAPE,
    "strength": mk.P_STRENGTH,
    "optimal_fiber_length": mk.P_LOPT,
    "tendon_slack_length": mk.P_LTS,
    "c1": mk.P_C1,
    "c2": mk.P_C2,
    "delay": mk.P_DELAY,
    "tendon_strain_at_fmax": mk.P_TSTRAIN,
}

#: Kinds that change a muscle's activation (the others reuse the committed activations).
ACTIVATION_KINDS = ("shape_factor", "c1", "c2", "delay")

#: Model-wide settings calibration can change, and their entry in the kernels' settings array.
SETTING_ROWS = {
    "max_contraction_velocity": mk.S_VMAX,
}


@dataclass(frozen=True)
class HeelStrikeRule:
    """Frames where the inverse-dynamics ankle moment exceeds what the ground reaction allows.

    The ankle moment during stance is the ground reaction's moment about the ankle (plus the
    foot's small inertial and gravitational terms), so it is bounded by the vertical force times
    the centre of pressure's distance from the ankle, which lies within the foot: at most
    ``heel_lever_m`` behind the ankle (dorsiflexion moment, positive in OpenSim's convention)
    and ``toe_lever_m`` in front of it (plantarflexion, negative). A frame is excluded when::

        τ_ID > F_v · heel_lever_m + margin_nm     or     τ_ID < −(F_v · toe_lever_m + margin_nm)

    (``F_v`` = vertical force of that foot, clipped at 0), widened by ``dilate_s`` on each side.
    In walk36/walk45 this catches the dorsiflexion bumps of +20 to +60 N·m lasting 0.1–0.25 s
    while the foot's force plate still reads 50–300 N at heel strike (a 40 N·m moment from 100 N
    needs a lever of 0.4 m), which a local spike rule cannot tell from real torque. In swing
    (``F_v = 0``) it allows ``±margin_nm`` (the foot's own dynamics).

    Attributes
    ----------
    heel_lever_m, toe_lever_m
        Largest centre-of-pressure distance behind / in front of the ankle, m.
    margin_nm
        Allowance for the foot's inertia and noise, N·m.
    dilate_s
        Widening of each excluded run, s.
    grf_columns
        ``(DOF, vertical force column)`` pairs: which foot's force bounds which DOF. A DOF may
        be listed with several candidate columns; the first the trial has is used. By default
        the CEINMS-RT example names (``ground_force_vy`` right, ``l_ground_force_vy`` left) and
        OpenSim's ``ExternalLoads`` convention (``ground_force_r_vy``, ``ground_force_l_vy``);
        other names are mapped in the trial (a trial TOML's ``[rename] grf = {...}``).
    """

    heel_lever_m: float = 0.10
    toe_lever_m: float = 0.25
    margin_nm: float = 5.0
    dilate_s: float = 0.02
    grf_columns: tuple[tuple[str, str], ...] = (
        ("ankle_angle_r", "ground_force_vy"),
        ("ankle_angle_r", "ground_force_r_vy"),
        ("ankle_angle_r", "r_ground_force_vy"),
        ("ankle_angle_l", "l_ground_force_vy"),
        ("ankle_angle_l", "ground_force_l_vy"),
    )

    def column(self, dof: str) -> str | None:
        """The first candidate vertical force column for ``dof`` (``None``: the rule does not
        apply)."""
        cols = self.columns(dof)
        return cols[0] if cols else None

    def columns(self, dof: str) -> tuple[str, ...]:
        """Every candidate vertical force column for ``dof``, in order of preference."""
        return tuple(c for d, c in self.grf_columns if d == dof)

    def _lookup(self, trial: Any, dof: str) -> str | None:
        # The first candidate the trial has; a DOF the rule covers without one is said.
        cands = self.columns(dof)
        if not cands:
            return None
        grf = getattr(trial, "grf", None)
        name = getattr(trial, "name", "trial")
        if grf is None:
            log.warning(
                "heel-strike rule not applied to %s of trial '%s': the trial has no ground "
                "reaction forces (a GRF file: grf = ... in a trial TOML, --grf, or XLD.mot in "
                "the folder)",
                dof, name,
            )  # fmt: skip
            return None
        for c in cands:
            if c in grf:
                return c
        log.warning(
            "heel-strike rule not applied to %s of trial '%s': no vertical force column in %s "
            "(looked for %s; it has %s); map yours with [rename] grf = { YOURS = \"%s\" } in a "
            "trial TOML",
            dof, name, grf.source or "its GRF", ", ".join(cands),
            ", ".join(grf.names[:12]) + (", ..." if len(grf.names) > 12 else ""), cands[0],
        )  # fmt: skip
        return None

    def mask(self, torque: np.ndarray, vertical_force: np.ndarray, rate: float) -> np.ndarray:
        """Excluded frames for one DOF (bool, same length as ``torque``)."""
        tau = np.asarray(torque, dtype=float)
        f = np.maximum(np.nan_to_num(np.asarray(vertical_force, dtype=float)), 0.0)
        bad = (tau > f * self.heel_lever_m + self.margin_nm) | (
            tau < -(f * self.toe_lever_m + self.margin_nm)
        )
        n = round(self.dilate_s * rate)
        if n > 0 and bad.any():
            from scipy.ndimage import binary_dilation

            bad = binary_dilation(bad, iterations=n)
        return bad

    def trial_mask(self, trial: Any, dofs: Sequence[str]) -> np.ndarray | None:
        """``(n_frames, len(dofs))`` excluded frames of a :class:`~nmbc.io.trial.Trial`, or
        ``None`` when it has no ground reaction forces or no DOF has a column here."""
        if trial.torques is None:
            return None
        out = np.zeros((trial.n_frames, len(dofs)), dtype=bool)
        used = False
        for j, d in enumerate(dofs):
            if d not in trial.torques:
                continue
            col = self._lookup(trial, d)
            if col is None:
                continue
            out[:, j] = self.mask(trial.torques[d], trial.grf[col], trial.rate)
            used = True
        return out if used else None

    def describe(self) -> str:
        """One sentence for reports."""
        return (
            f"tau_ID > F_v x {self.heel_lever_m:g} m + {self.margin_nm:g} N.m or tau_ID < "
            f"-(F_v x {self.toe_lever_m:g} m + {self.margin_nm:g} N.m), widened by "
            f"{self.dilate_s * 1000:.0f} ms"
        )


@dataclass(frozen=True)
class ObjectiveSettings:
    """How the objective weighs errors, penalises fibre lengths and excludes frames.

    Attributes
    ----------
    normalise
        ``"none"`` (Appendix F, N·m²) or ``"variance"`` (CEINMS: ÷ var(τ_ID) per trial and DOF).
    penalty_weight, penalty_exponent, penalty_form
        Fibre-length penalty (see the module docstring); weight 0 disables it.
    fiber_length_range
        Normalised fibre lengths without penalty, ``(low, high)`` × L_opt.
    spike_rule
        Rule excluding inverse-dynamics spikes, or ``None`` to keep every frame.
    heel_strike_rule
        Ground-reaction rule excluding heel-strike artefacts (:class:`HeelStrikeRule`), or
        ``None``; applied where the trials have ground reaction forces.
    exclude_initial_s
        Seconds at the start of each trial left out of the sums.
    prior_weight
        Weight of the prior towards the starting values (module docstring), objective units;
        0 disables it.
    chunk_frames
        Frames per parallel job with a stiff tendon (any value gives the same result).
    """

    normalise: Literal["none", "variance"] = "none"
    penalty_weight: float = 100.0
    penalty_exponent: float = 2.0
    penalty_form: Literal["deviation", "excess"] = "deviation"
    fiber_length_range: tuple[float, float] = (0.5, 1.5)
    spike_rule: SpikeRule | None = field(default_factory=SpikeRule)
    heel_strike_rule: HeelStrikeRule | None = field(default_factory=HeelStrikeRule)
    exclude_initial_s: float = 0.0
    chunk_frames: int = 1000
    prior_weight: float = 0.0

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad setting."""
        if self.normalise not in ("none", "variance"):
            raise ConfigError(
                f"objective setting 'normalise' must be none or variance, got {self.normalise!r}"
            )
        if self.penalty_form not in ("deviation", "excess"):
            raise ConfigError(
                "objective setting 'penalty_form' must be deviation or excess, got "
                f"{self.penalty_form!r}"
            )
        if not (math.isfinite(self.penalty_weight) and self.penalty_weight >= 0):
            raise ConfigError(
                f"objective setting 'penalty_weight' must be >= 0, got {self.penalty_weight}"
            )
        if not (math.isfinite(self.penalty_exponent) and self.penalty_exponent > 0):
            raise ConfigError(
                f"objective setting 'penalty_exponent' must be > 0, got {self.penalty_exponent}"
            )
        lo, hi = self.fiber_length_range
        if not (0 <= lo < 1 < hi):
            raise ConfigError(
                "objective setting 'fiber_length_range' must satisfy 0 <= low < 1 < high, got "
                f"{self.fiber_length_range}"
            )
        if not (math.isfinite(self.exclude_initial_s) and self.exclude_initial_s >= 0):
            raise ConfigError(
                f"objective setting 'exclude_initial_s' must be >= 0, got {self.exclude_initial_s}"
            )
        if not (math.isfinite(self.prior_weight) and self.prior_weight >= 0):
            raise ConfigError(
                f"objective setting 'prior_weight' must be >= 0, got {self.prior_weight}"
            )
        if self.chunk_frames < 2:
            raise ConfigError(
                f"objective setting 'chunk_frames' must be >= 2, got {self.chunk_frames}"
            )


@dataclass(frozen=True)
class TrialFit:
    """Agreement on one trial and DOF at a parameter point (counted frames only).

    Attributes
    ----------
    trial, dof
        Names.
    r2, rmse_nm
        Coefficient of determination and RMS error (N·m) over the counted frames.
    n_frames, n_counted
        Frames in the trial and frames that count.
    n_spike_frames, n_nonfinite, n_initial, n_heel_strike
        Frames excluded by the spike rule, for a non-finite ID torque, at the start, and by the
        heel-strike (ground reaction) rule.
    """

    trial: str
    dof: str
    r2: float
    rmse_nm: float
    n_frames: int
    n_counted: int
    n_spike_frames: int
    n_nonfinite: int
    n_initial: int
    n_heel_strike: int = 0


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
            if c.kind not in KIND_ROWS and c.kind not in SETTING_ROWS:
                raise ConfigError(f"unknown calibration parameter '{c.kind}'")
            if c.kind in SETTING_ROWS and len(c.muscles) != n_m:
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
        stiff = opts[mk.O_TENDON] == 0 and opts[mk.O_CEINMS] == 0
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
        n_d = len(dof_idx)
        self._offsets = offsets
        self._time = np.ascontiguousarray(np.concatenate([p.time for p in trials]))
        self._segments = self._global_segments(offsets)
        # CEINMS-RT's fibre-velocity weights depend on the frame times only: computed once here
        # instead of per muscle, frame and evaluation (restarting where the fibre state does).
        bounds = np.unique(np.concatenate([offsets, self._segments.ravel()]))
        self._wtab = (
            mk.trace_table(self._time, bounds)
            if self._opts[mk.O_CEINMS] == 1
            else mk.no_trace_table()
        )
        self._exc = np.ascontiguousarray(np.concatenate([p.excitations for p in trials], axis=1))
        self._lmt = np.ascontiguousarray(np.concatenate([p.lengths for p in trials], axis=1))
        self._ma = np.ascontiguousarray(
            np.concatenate([p.moment_arms[:, :, dof_idx] for p in trials], axis=1)
        )
        tau = np.zeros((n, n_d))
        w = np.zeros((n, n_d))
        pen_w = np.zeros(n)
        counted = np.zeros((n, n_d), dtype=bool)
        self._exclusions: list[dict[str, Any]] = []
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
                extra = self._extra[t]
                grf = (
                    np.asarray(extra[:, col], dtype=bool) & finite & ~spikes
                    if extra is not None
                    else np.zeros(ref.size, dtype=bool)
                )
                keep = finite & ~spikes & ~initial & ~grf
                self._exclusions.append(
                    {
                        "trial": p.name,
                        "dof": self.dofs[j],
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
            ck.PEN_EXCESS if s.penalty_form == "excess" else ck.PEN_DEVIATION,
        )

    def _global_segments(self, offsets: np.ndarray) -> np.ndarray:
        """``(S, 2)`` int64 ``[start, stop)`` ranges over the concatenated frames (checked)."""
        rows = []
        for t, (p, seg) in enumerate(zip(self.trials, self._pieces, strict=True)):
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
        """Packed parameter matrix ``(N_PARAMS, n_muscles)`` at point ``x``."""
        x = np.asarray(x, dtype=float)
        if x.shape != (len(self.coordinates),):
            raise ConfigError(
                f"expected {len(self.coordinates)} parameter values, got shape {x.shape}"
            )
        P = self._P0.copy()
        for c, v in zip(self.coordinates, x, strict=True):
            if c.kind in KIND_ROWS:
                P[KIND_ROWS[c.kind], list(c.muscles)] = v
        return P

    def settings_at(self, x: np.ndarray) -> np.ndarray:
        """The kernels' model settings array at point ``x``."""
        S = self._S0.copy()
        for c, v in zip(self.coordinates, np.asarray(x, dtype=float), strict=True):
            if c.kind in SETTING_ROWS:
                S[SETTING_ROWS[c.kind]] = v
        return S

    def model_settings_at(self, x: np.ndarray) -> dict[str, float]:
        """Calibrated model-wide settings at ``x`` (``[model]`` fields of the subject)."""
        return {
            c.kind: float(v)
            for c, v in zip(self.coordinates, np.asarray(x, dtype=float), strict=True)
            if c.kind in SETTING_ROWS
        }

    def params_at(self, x: np.ndarray) -> MuscleTendonParams:
        """Muscle parameters at point ``x`` (the subject's values elsewhere)."""
        P = self.packed_at(x)
        base = self.model.params
        cols = {
            name: P[row]
            for name, row in (
                ("max_isometric_force", mk.P_FMAX),
                ("optimal_fiber_length", mk.P_LOPT),
                ("tendon_slack_length", mk.P_LTS),
                ("pennation_angle", mk.P_PENN),
                ("damping", mk.P_DAMP),
                ("shape_factor", mk.P_SHAPE),
                ("strength", mk.P_STRENGTH),
                ("c1", mk.P_C1),
                ("c2", mk.P_C2),
                ("delay", mk.P_DELAY),
                ("tendon_strain_at_fmax", mk.P_TSTRAIN),
            )
        }
        return MuscleTendonParams.from_columns(base.names, **cols)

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
        if kind in SETTING_ROWS:
            S = S.copy()
            S[SETTING_ROWS[kind]] = value
        else:
            P = P.copy()
            P[KIND_ROWS[kind], muscles] = value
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
