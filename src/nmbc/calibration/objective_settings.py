"""The calibration objective's settings and rules, and its per-trial fit record.

:class:`ObjectiveSettings` (how :class:`~nmbc.calibration.objective.TorqueObjective` weighs
errors, penalises fibre lengths and excludes frames), :class:`HeelStrikeRule` (heel-strike
artefacts of the inverse-dynamics ankle moment, from the ground reaction force) and
:class:`TrialFit` (agreement on one trial and DOF). The objective itself is
:mod:`nmbc.calibration.objective`; these are importable from there too.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from nmbc.errors import ConfigError
from nmbc.model.metrics import SpikeRule

__all__ = ["HeelStrikeRule", "ObjectiveSettings", "TrialFit"]

#: The rules' warnings keep the logger name they had in nmbc.calibration.objective.
log = logging.getLogger("nmbc.calibration.objective")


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
