"""A confidence band on every torque estimate of an ensemble subject.

An ensemble subject (``[ensemble]``, ``nmbc calibrate --ensemble N``) holds N calibrated
parameter sets. Its estimate at frame ``t`` of DOF ``d`` is the members' mean
``τ̄ = 1/N Σ_i τ_i``, and its central ``level`` interval (default 90 %) has two parts:

1. **Parameter spread**: ``h_p = z · s(t)``, ``s`` the members' standard deviation at that frame
   (``ddof = 1``) and ``z = Φ⁻¹((1 + level)/2)``. It is what the calibration cannot pin down
   from the training data, and it grows where the members disagree (conditions the training did
   not constrain). On its own it under-covers: every member shares the model's structural error
   (the same geometry, the same Hill model, the same EMG), which no parameter set removes.
2. **Model error**, calibrated on the training data only: the residual ``τ_ID − τ_i`` of each
   member on the training gait cycles it did *not* see (out of bag, :mod:`nmbc.calibration.
   ensemble`), pooled, in bins of the ensemble-mean torque (equal-count bins on the training
   frames, :data:`N_BINS`). Per bin the residual's quantiles ``r_lo``, ``r_mid`` (median) and
   ``r_hi`` at ``(1 − level)/2``, ½ and ``(1 + level)/2`` give an offset and half-widths
   ``a_lo = r_mid − r_lo``, ``a_hi = r_hi − r_mid`` (asymmetric where the error is). Stored in
   the subject file (``[ensemble.residual.DOF]``), read by every later estimate.

The two are added in quadrature (independent parts)::

    lower = τ̄ + r_mid − sqrt(a_lo² + h_p²),    upper = τ̄ + r_mid + sqrt(a_hi² + h_p²)

so a frame the members agree on carries the model error measured on unseen training cycles,
and a condition where they disagree widens it. ``torques.sto`` holds ``τ̄`` itself (the median
offset only moves the band). Coverage is the fraction of frames with an inverse-dynamics torque
inside ``[lower, upper]`` (:func:`band_scores`).

The binning by the estimate itself (not by gait phase) keeps the band computable from the
estimate alone, frame by frame, on any task (no gait cycles needed) and in the streaming step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.errors import ConfigError
from nmbc.model.subject import EnsembleResidual

__all__ = [
    "DEFAULT_LEVEL",
    "N_BINS",
    "PROBABILITIES",
    "LevelResidual",
    "TorqueBand",
    "band_scores",
    "ensemble_band",
    "fit_residual",
]

#: Default central interval.
DEFAULT_LEVEL = 0.90

#: Equal-count bins of the ensemble-mean torque for the model-error component.
N_BINS = 5

#: Residual quantile levels stored per bin: central intervals of 50, 80, 90, 95 and 98 %.
PROBABILITIES = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.975, 0.99)


def _z(level: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(0.5 * (1.0 + level)))


def check_level(level: float) -> float:
    """A central interval level in (0, 1) (a :class:`ConfigError` otherwise)."""
    if not (isinstance(level, int | float) and math.isfinite(level) and 0 < level < 1):
        raise ConfigError(f"--level must be a central interval in (0, 1), e.g. 0.9; got {level}")
    return float(level)


def fit_residual(
    prediction: np.ndarray,
    residual: np.ndarray,
    n_bins: int = N_BINS,
    probabilities: Sequence[float] = PROBABILITIES,
    source: str = "out-of-bag",
) -> EnsembleResidual:
    """The model-error component of one DOF from training residuals.

    Parameters
    ----------
    prediction
        Ensemble-mean torque at each residual's frame, N·m (the bin variable).
    residual
        ``τ_ID − τ_member`` at those frames, N·m (non-finite entries are ignored).
    n_bins
        Equal-count bins of ``prediction`` (fewer when there are too few frames: at least 50
        frames per bin).
    probabilities
        Quantile levels to store.
    source
        What the residuals are, for the record.
    """
    x = np.asarray(prediction, dtype=float).ravel()
    r = np.asarray(residual, dtype=float).ravel()
    ok = np.isfinite(x) & np.isfinite(r)
    x, r = x[ok], r[ok]
    if r.size < 2:
        raise ConfigError(
            f"the band's model-error component needs training residuals; got {r.size} frame(s)"
        )
    k = int(max(1, min(n_bins, r.size // 50)))
    edges = np.quantile(x, np.linspace(0, 1, k + 1)[1:-1]) if k > 1 else np.empty(0)
    edges = np.unique(edges)
    which = np.searchsorted(edges, x, side="right")
    rows, frames = [], []
    for b in range(edges.size + 1):
        sel = r[which == b]
        if sel.size == 0:  # a tie collapsed a bin: borrow the pooled distribution
            sel = r
        rows.append([float(v) for v in np.quantile(sel, probabilities)])
        frames.append(int((which == b).sum()))
    return EnsembleResidual(
        probabilities=[float(p) for p in probabilities],
        edges=[float(e) for e in edges],
        quantiles=rows,
        frames=frames,
        source=source,
    )


@dataclass(frozen=True)
class LevelResidual:
    """One DOF's model-error component at one level: per bin of the ensemble-mean torque, the
    residual's median ``mid`` and its lower and upper half-widths ``a_lo``, ``a_hi`` (N·m), and
    the inner bin ``edges`` (N·m)."""

    mid: np.ndarray
    a_lo: np.ndarray
    a_hi: np.ndarray
    edges: np.ndarray

    @classmethod
    def at_level(cls, res: EnsembleResidual, level: float) -> LevelResidual:
        """The stored quantiles interpolated to ``level`` (refused if they do not reach it)."""
        p = np.asarray(res.probabilities)
        lo, hi = 0.5 * (1.0 - level), 0.5 * (1.0 + level)
        if lo < p[0] - 1e-12 or hi > p[-1] + 1e-12:
            raise ConfigError(
                f"a {100 * level:g} % band needs residual quantiles at {lo:g} and {hi:g}; the "
                f"subject stores {p[0]:g}..{p[-1]:g} (levels up to {100 * (p[-1] - p[0]):g} %)"
            )
        q = np.asarray(res.quantiles)  # (n_bins, n_p)
        q_lo = np.array([np.interp(lo, p, row) for row in q])
        q_mid = np.array([np.interp(0.5, p, row) for row in q])
        q_hi = np.array([np.interp(hi, p, row) for row in q])
        return cls(q_mid, q_mid - q_lo, q_hi - q_mid, np.asarray(res.edges, dtype=float))

    def offsets(self, mean: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per frame of ``mean``: the median and the lower and upper half-widths (N·m)."""
        b = np.searchsorted(self.edges, mean, side="right")
        return self.mid[b], self.a_lo[b], self.a_hi[b]


@dataclass(frozen=True)
class TorqueBand:
    """An ensemble's torque estimate with its central interval.

    Attributes
    ----------
    time
        Frame times, s.
    dofs
        DOF names (columns).
    mean, lower, upper
        ``(n_frames, n_dofs)``, N·m.
    members
        ``(n_members, n_frames, n_dofs)``: every member's torque, N·m.
    level
        The central interval (0.9: 90 %).
    components
        Per DOF, what the band is made of (``"members"``, ``"model error (out-of-bag)"``).
    """

    time: np.ndarray
    dofs: tuple[str, ...]
    mean: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    members: np.ndarray
    level: float
    components: dict[str, list[str]]

    @property
    def n_members(self) -> int:
        """Parameter sets behind the band."""
        return int(self.members.shape[0])

    @property
    def width(self) -> np.ndarray:
        """``upper − lower`` per frame and DOF, N·m."""
        return self.upper - self.lower

    def write(self, folder: str | Path, subject: str = "", trial: str = "") -> list[Path]:
        """``torques.sto`` (the mean), ``torques_lower.sto`` and ``torques_upper.sto``."""
        from nmbc.io.sto import Table, write_table

        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        files = []
        for name, values, what in (
            ("torques.sto", self.mean, "mean"),
            ("torques_lower.sto", self.lower, "lower"),
            ("torques_upper.sto", self.upper, "upper"),
        ):
            meta = {"subject": subject, "trial": trial, "ensemble": f"{what} of "
                    f"{self.n_members} members", "band_level": f"{self.level:g}"}  # fmt: skip
            table = Table(self.time, values, self.dofs, title=Path(name).stem)
            files.append(write_table(out / name, table, metadata=meta))
        return files


def ensemble_band(
    member_torques: np.ndarray,
    time: np.ndarray,
    dofs: Sequence[str],
    residual: Mapping[str, EnsembleResidual] | None = None,
    level: float = DEFAULT_LEVEL,
) -> TorqueBand:
    """The band of one trial from every member's torque (module docstring).

    Parameters
    ----------
    member_torques
        ``(n_members, n_frames, n_dofs)``, N·m.
    time
        ``(n_frames,)``, s.
    dofs
        DOF names of the last axis.
    residual
        DOF → model-error component (the subject's ``[ensemble.residual]``); a DOF without
        one gets the parameter spread alone.
    level
        Central interval in (0, 1).
    """
    level = check_level(level)
    T = np.asarray(member_torques, dtype=float)
    if T.ndim != 3 or T.shape[2] != len(dofs) or T.shape[1] != np.size(time):
        raise ConfigError(
            f"member torques must be (members, {np.size(time)} frames, {len(dofs)} DOFs), got "
            f"{T.shape}"
        )
    n = T.shape[0]
    mean = T.mean(axis=0)
    spread = T.std(axis=0, ddof=1) if n > 1 else np.zeros_like(mean)
    h = _z(level) * spread
    lower = mean - h
    upper = mean + h
    components: dict[str, list[str]] = {}
    for j, d in enumerate(dofs):
        comp = [f"members ({n})"] if n > 1 else []
        res = (residual or {}).get(d)
        if res is not None:
            mid, a_lo, a_hi = LevelResidual.at_level(res, level).offsets(mean[:, j])
            lower[:, j] = mean[:, j] + mid - np.sqrt(a_lo**2 + h[:, j] ** 2)
            upper[:, j] = mean[:, j] + mid + np.sqrt(a_hi**2 + h[:, j] ** 2)
            comp.append(f"model error ({res.source})")
        components[d] = comp
    return TorqueBand(
        time=np.asarray(time, dtype=float),
        dofs=tuple(dofs),
        mean=mean,
        lower=lower,
        upper=upper,
        members=T,
        level=level,
        components=components,
    )


def band_scores(band: TorqueBand, reference: Mapping[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Per DOF with a reference torque: ``coverage`` (fraction of frames with a finite
    reference inside the band), ``band_width_nm`` (median width over those frames) and the
    frames counted."""
    out: dict[str, dict[str, Any]] = {}
    for j, d in enumerate(band.dofs):
        if d not in reference:
            continue
        ref = np.asarray(reference[d], dtype=float)
        ok = np.isfinite(ref) & np.isfinite(band.lower[:, j]) & np.isfinite(band.upper[:, j])
        inside = (ref[ok] >= band.lower[ok, j]) & (ref[ok] <= band.upper[ok, j])
        out[d] = {
            "coverage": float(inside.mean()) if ok.any() else math.nan,
            "band_width_nm": float(np.median(band.width[ok, j])) if ok.any() else math.nan,
            "band_frames": int(ok.sum()),
            "band_level": band.level,
        }
    return out


def estimate_band(
    subject: Any,
    trial: Any,
    level: float = DEFAULT_LEVEL,
    options_update: Mapping[str, Any] | None = None,
    strict: bool = False,
) -> tuple[Any, TorqueBand]:
    """Every member's estimate of ``trial`` and the band.

    Parameters
    ----------
    subject
        An ensemble :class:`~nmbc.model.subject.Subject` (a single subject is an ensemble of
        one).
    trial
        A :class:`~nmbc.io.trial.Trial`.
    level
        Central interval.
    options_update
        ``[model]`` fields to override in every member (``tendon``, ``mode``...); each member
        keeps its own calibrated settings otherwise.
    strict
        Raise on a failed equilibrium (as ``EmgDrivenModel.estimate``).

    Returns
    -------
    (Estimate, TorqueBand)
        Member 0's full estimate (muscle outputs) and the band.
    """
    from nmbc.model.emgdriven import EmgDrivenModel

    geometry = None
    estimates = []
    for member in subject.members():
        opts = None
        if options_update:
            opts = member.data.model.model_copy(update=dict(options_update)).options()
        model = EmgDrivenModel(member, geometry=geometry, options=opts)
        est = model.estimate(trial, strict=strict)
        geometry = model.geometry  # loaded once, shared by every member
        estimates.append(est)
    dofs = estimates[0].torques.names
    T = np.stack([e.torques.values for e in estimates])
    ens = subject.ensemble
    band = ensemble_band(T, estimates[0].time, dofs, ens.residual if ens else None, level)
    return estimates[0], band
