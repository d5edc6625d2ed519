"""The virtual demo with a calibration ensemble (``nmbc demo --ensemble N``, issue 20).

Per virtual person, instead of one calibration:

1. **An ensemble of N** (:meth:`nmbc.calibration.Calibrator.fit_ensemble`, on Dask: a
   ``LocalCluster`` by default, as ``nmbc calibrate --ensemble N``) on the same level-walking
   trials: member ``i`` anneals with seed ``seed + index + i`` on a random half of the gait
   cycles (member 0 on all of them: the plain demo's calibration), and the members' out-of-bag
   residuals give the band's model-error component (:mod:`nmbc.model.band`).
2. **The closed loop** (:class:`~nmbc.virtual.experiment.ClosedLoop` with
   :class:`EnsembleHooks`), both sessions: NMBC's model is ``nmbc run``'s
   (:func:`nmbc.runtime.stages.build_model`: every member stepped in one compiled call per frame,
   :class:`~nmbc.model.band_stepper.EnsembleStepper`), its estimate is the members' mean, and the
   assistance is ``nmbc run``'s band-aware assistance (:class:`nmbc.runtime.stages.
   BandAwareAssistance` with :class:`nmbc.control.band_rule.BandRule` at ``nmbc run``'s
   defaults: strictness 1, release 0.5 s): the support ratio scaled by
   ``s = clip(1 − κ · h / |τ̄|, 0, 1)``, ``h`` the band's half-width towards zero, so the command
   is never above what the ratio alone gives.
3. **The record**: ``torque_biological.sto`` holds the mean and the band's bounds (columns
   ``ankle_angle_r``, ``ankle_angle_l``, ``…_band_lower``, ``…_band_upper``, as ``nmbc run``'s
   biological-torque outlet), ``band_scale.sto`` the rule's ``s`` per frame, ``command.sto``
   every 1 kHz command.
4. **The figures only a simulation has** (:func:`band_figures`): the band's coverage of the
   person's *true* biological torque (the ground truth a band should cover), its median width,
   and the effective support ratio ``ratio · s`` (mean, minimum and torque-weighted mean).

The rule is evaluated once per 100 Hz model frame and its input held for the frame's ten 1 kHz
ticks. ``nmbc run`` evaluates it at every tick on the band of the last frame; with the band
constant over a frame, ten releases of ``1 ms / release_s`` are one of ``10 ms / release_s``,
so both give the same scale.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.control.band_rule import BandRule
from nmbc.errors import ConfigError
from nmbc.virtual import experiment as ex

__all__ = ["MIN_MEMBERS", "EnsembleHooks", "band_figures", "check_members", "text_lines"]

#: Fewest members a band is made of (one parameter set has no spread; ``nmbc run`` steps an
#: ensemble subject with the band only from two members on).
MIN_MEMBERS = 2


def check_members(n: int, name: str = "--ensemble") -> int:
    """An ensemble size for the demo (:data:`MIN_MEMBERS` or more), or a :class:`ConfigError`."""
    if not isinstance(n, int) or isinstance(n, bool) or n < MIN_MEMBERS:
        raise ConfigError(
            f"{name} must be at least {MIN_MEMBERS} members (a band needs their spread), got {n}"
        )
    return n


class _FrameAssistance:
    """Both ankles' :class:`~nmbc.control.Assistance` as the inner stage of
    :class:`~nmbc.runtime.stages.BandAwareAssistance`, one model frame per call: each side's
    input held for the frame's 1 kHz ticks; returns ``(2, TICKS)`` commands, N·m."""

    def __init__(self, sides: Sequence[Any]) -> None:
        self.sides = list(sides)
        self.dof_names = tuple(a.coordinate for a in self.sides)

    def step(self, biological: np.ndarray, age: float) -> np.ndarray:
        return np.stack([
            a.run(np.full(ex.TICKS, float(b)), np.full(ex.TICKS, float(age)))
            for a, b in zip(self.sides, biological, strict=True)
        ])  # fmt: skip

    def trip(self, cause: str) -> None:
        for a in self.sides:
            a.trip(cause)

    def reset(self) -> None:
        for a in self.sides:
            a.reset()


class EnsembleHooks:
    """What :meth:`~nmbc.virtual.experiment.ClosedLoop.run` needs for an ensemble subject.

    Parameters
    ----------
    subject
        The calibrated ensemble subject (with the person's MVC peaks), at least
        :data:`MIN_MEMBERS` members.
    strictness, release_s
        The band rule's ``κ`` and release time, s (:class:`~nmbc.control.band_rule.BandRule`;
        the defaults are ``nmbc run``'s).

    Attributes
    ----------
    model
        ``nmbc run``'s :class:`~nmbc.runtime.stages.EnsembleTorqueModel` (set by :meth:`begin`).
    assistance
        The :class:`~nmbc.runtime.stages.BandAwareAssistance` around both sides' assistance.
    lower, upper
        The band of the ankle DOFs (r, l) per frame, N·m, ``(n_frames, 2)``.
    scale
        The rule's scale ``s`` per frame and side, ``(n_frames, 2)``.
    ticks
        Every 1 kHz command, N·m, ``(n_frames * TICKS, 2)``.
    """

    def __init__(self, subject: Any, strictness: float = 1.0, release_s: float = 0.5) -> None:
        check_members(subject.n_members, f"subject '{subject.name}': an ensemble")
        self.subject = subject
        self.rule = BandRule(strictness=strictness, release_s=release_s)
        self.model: Any = None
        self.assistance: Any = None
        self.lower = self.upper = self.scale = np.zeros((0, 2))
        self.ticks = np.zeros((0, 2))

    @property
    def n_members(self) -> int:
        """Parameter sets stepped per frame."""
        return int(self.subject.n_members)

    @property
    def compiled(self) -> bool:
        """Whether every member is stepped in the one compiled call per frame
        (:attr:`~nmbc.model.band_stepper.EnsembleStepper.compiled`; else member by member)."""
        return bool(self.model is not None and self.model.stepper.compiled)

    @property
    def level(self) -> float:
        """The band's central interval (``nmbc run``'s)."""
        return float(self.model.level) if self.model is not None else math.nan

    def begin(self, n: int, sides: Sequence[Any], dof_names: Sequence[str]) -> None:
        """Before the first frame: a fresh model (every member at rest), the band-aware
        assistance around ``sides`` (the session's two :class:`~nmbc.control.Assistance`),
        and the session's arrays. ``dof_names`` is the order the loop indexes torques in."""
        from nmbc.runtime import stages

        model = stages.build_model(self.subject)
        if not isinstance(model, stages.EnsembleTorqueModel):  # pragma: no cover - checked above
            raise ConfigError(f"subject '{self.subject.name}' is not an ensemble")
        if tuple(model.base_dof_names) != tuple(dof_names):
            raise ConfigError(
                f"the ensemble's DOFs ({', '.join(model.base_dof_names)}) are not the loop's "
                f"({', '.join(dof_names)})"
            )
        self.model = model
        self.rule.reset()
        inner = _FrameAssistance(sides)
        self.assistance = stages.BandAwareAssistance(inner, model, self.rule, ex.FRAME_DT)
        self._cols = np.array([model.base_dof_names.index(d) for d in inner.dof_names])
        self.lower = np.full((n, 2), np.nan)
        self.upper = np.full((n, 2), np.nan)
        self.scale = np.zeros((n, 2))
        self.ticks = np.zeros((n * ex.TICKS, 2))

    def step(self, k: int, exc: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Frame ``k``: every member one step; returns the members' mean torque per DOF, N·m."""
        self.model.step(exc, q, ex.FRAME_DT)
        mean, lower, upper = self.model.latest_band
        self.lower[k] = lower[self._cols]
        self.upper[k] = upper[self._cols]
        return mean

    def forces(self) -> np.ndarray:
        """The members' mean muscle-tendon force of the last frame, N (muscle order)."""
        return np.mean([s.last().forces for s in self.model.stepper.steppers], axis=0)

    def assist(self, k: int, biological: np.ndarray) -> np.ndarray:
        """Frame ``k``'s commands ``(2, TICKS)`` for the mean ankle torques (r, l), N·m."""
        refs = self.assistance.step(biological, 0.0)
        self.scale[k] = self.assistance.last_scale
        return refs

    def write(self, folder: Path) -> Path:
        """``command.sto``: every 1 kHz command (the frame's ticks end at the frame's time)."""
        from nmbc.io.sto import Table, write_table

        n = self.ticks.shape[0]
        t = (np.arange(n) - (ex.TICKS - 1)) * (ex.FRAME_DT / ex.TICKS)
        return write_table(folder / "command.sto", Table(t, self.ticks, self.assistance.dof_names))


def _coverage(true: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[float, float, int]:
    """Fraction of frames with ``lower ≤ true ≤ upper`` (finite frames), median width, frames."""
    ok = np.isfinite(true) & np.isfinite(lower) & np.isfinite(upper)
    if not ok.any():
        return math.nan, math.nan, 0
    inside = (true[ok] >= lower[ok]) & (true[ok] <= upper[ok])
    return float(inside.mean()), float(np.median((upper - lower)[ok])), int(ok.sum())


def band_figures(
    result: ex.LoopResult, support_ratio: float, masks: Mapping[str, np.ndarray]
) -> dict[str, Any]:
    """One session's band against the person's truth, per leg ``[r, l]``.

    Parameters
    ----------
    result
        The session (run with :class:`EnsembleHooks`).
    support_ratio
        The session's configured ratio (0 non-assisted).
    masks
        Condition label → frames (as the R² of the summary: from 2 s after the condition
        starts).

    Returns
    -------
    dict
        ``coverage`` (fraction of every frame of the session with the true biological torque
        inside the band), ``band_width_nm`` (median width over those frames), ``frames``; the
        same per condition (``coverage_by_condition``, ``band_width_nm_by_condition``); the
        effective support ratio ``ratio · s``: ``effective_ratio_mean`` and
        ``effective_ratio_min`` over every frame, ``effective_ratio_torque_weighted``
        (``Σ ratio·s·|τ̄| / Σ |τ̄|``: the share of the configured assistance the command got,
        where the torque is).
    """
    if result.band_lower is None or result.band_upper is None or result.band_scale is None:
        raise ConfigError("band_figures needs a session run with an ensemble")
    true, lo, hi = result.torque_true, result.band_lower, result.band_upper
    cov, width, frames = zip(*(_coverage(true[:, j], lo[:, j], hi[:, j]) for j in range(2)),
                             strict=True)  # fmt: skip
    by_cov: dict[str, list[float]] = {}
    by_width: dict[str, list[float]] = {}
    for label, m in masks.items():
        per = [_coverage(true[m, j], lo[m, j], hi[m, j]) for j in range(2)]
        by_cov[label] = [p[0] for p in per]
        by_width[label] = [p[1] for p in per]
    eff = float(support_ratio) * result.band_scale
    w = np.abs(np.where(np.isfinite(result.torque_estimate), result.torque_estimate, 0.0))
    weighted = [
        float(np.sum(eff[:, j] * w[:, j]) / np.sum(w[:, j])) if np.sum(w[:, j]) > 0 else math.nan
        for j in range(2)
    ]
    return {
        "coverage": list(cov),
        "band_width_nm": list(width),
        "frames": int(min(frames)),
        "coverage_by_condition": by_cov,
        "band_width_nm_by_condition": by_width,
        "support_ratio": float(support_ratio),
        "effective_ratio_mean": [float(np.mean(eff[:, j])) for j in range(2)],
        "effective_ratio_min": [float(np.min(eff[:, j])) for j in range(2)],
        "effective_ratio_torque_weighted": weighted,
    }


def member_strength_errors(true_subject: Any, ensemble: Any) -> dict[str, list[float]]:
    """Per muscle: every member's strength error against the person's truth, %."""
    t = np.asarray(true_subject.params().strength, dtype=float)
    rows = [np.asarray(m.params().strength, dtype=float) for m in ensemble.members()]
    names = true_subject.params().names
    return {n: [float(100.0 * (r[i] / t[i] - 1.0)) for r in rows] for i, n in enumerate(names)}


def _pair(values: Sequence[float], digits: int = 2) -> str:
    return " / ".join("–" if not math.isfinite(v) else f"{v:.{digits}f}" for v in values)


def text_lines(summaries: Sequence[Any]) -> list[str]:
    """The console lines of ``nmbc demo --ensemble N`` (subjects with a band only)."""
    out = []
    for s in summaries:
        b = s.band
        if not b:
            continue
        a = b["assisted"]
        out.append(
            f"{s.name}: ensemble of {b['members']}, {100 * b['level']:g} % band, assisted "
            f"session: coverage of the true torque {_pair(a['coverage'])} (r / l), median "
            f"width {_pair(a['band_width_nm'], 1)} N·m; effective support ratio mean "
            f"{_pair(a['effective_ratio_mean'])}, min {_pair(a['effective_ratio_min'])}, "
            f"torque-weighted {_pair(a['effective_ratio_torque_weighted'])} (configured "
            f"{a['support_ratio']:g})"
        )
    return out
