"""Cross-condition validation: calibrate on some trials, score the torque on others.

``Validator(settings).run(subject, train, test)`` calibrates ``subject`` on the ``train`` trials
(:class:`~nmbc.calibration.Calibrator`) and scores the calibrated model on every ``test`` trial and
fitted DOF over **all** its frames: R², RMSE, the timing of the torque peak, next to the
uncalibrated subject and an optional reference subject (e.g. CEINMS-RT's calibrated subject
imported with ``nmbc subject import-ceinms``). ``leave_one_out(subject, trials)`` runs every split
(train on all but one trial, test on it). This is what ``nmbc validate`` prints.

Example
-------
>>> from nmbc.calibration.validation import Validator
>>> v = Validator(CalibrationSettings(dofs=["ankle_angle_r"]))            # doctest: +SKIP
>>> split = v.run("s.toml", ["walk36"], ["walk45"])                       # doctest: +SKIP
>>> split.rows()[0]["r2"]                                                 # doctest: +SKIP
>>> report = v.leave_one_out("s.toml", ["walk36", "walk45"], output="out") # doctest: +SKIP

Peak timing
-----------
``peak_lag_ms`` is the median over the test trial's gait cycles (knee-angle heel strikes of the
DOF's leg, :func:`nmbc.calibration.plots.gait_cycles`) of ``t(estimated peak) − t(ID peak)``, the
peak being the inverse-dynamics extremum of largest magnitude in the cycle and the estimate's
extremum of the same sign in the same cycle (positive: the estimate peaks late). Without gait
cycles it is the lag of the cross-correlation maximum within ±0.5 s (``peak_lag_method``).

Bad input (:class:`~nmbc.errors.DataError`, exit code 2 in the CLI): a test trial that shares
frames with a train trial (same EMG file, overlapping time span), named both; a trial without
inverse dynamics for a fitted DOF, naming the trial and the DOF.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.calibration.annealing import AnnealingProgress
from nmbc.calibration.calibrator import CalibrationResult, CalibrationSettings, Calibrator
from nmbc.calibration.objective import ObjectiveSettings
from nmbc.calibration.plots import gait_cycles, torque_figures
from nmbc.errors import ConfigError, DataError
from nmbc.io.trial import Trial, load_trial
from nmbc.model.emgdriven import EmgDrivenModel, GeometryLike
from nmbc.model.metrics import detect_spikes, r_squared, rmse
from nmbc.model.subject import Subject, load_subject, save_subject

__all__ = [
    "SplitResult",
    "TrialScore",
    "ValidationReport",
    "Validator",
    "check_disjoint",
    "fitted_dofs",
    "peak_lag",
    "rule_scores",
]

TrialLike = Trial | str | PathLike[str]


@dataclass(frozen=True)
class TrialScore:
    """Agreement of one test trial and DOF over all its frames.

    Attributes
    ----------
    trial, dof
        Names.
    r2, rmse_nm
        Calibrated subject: R² and RMS error (N·m).
    peak_lag_ms
        Timing of the torque peak, estimate minus inverse dynamics (ms; module docstring).
    r2_uncalibrated, rmse_uncalibrated_nm
        The subject before calibration.
    r2_reference, rmse_reference_nm
        The reference subject (``None`` without one, or if it lacks the DOF).
    n_frames, n_cycles
        Frames scored; gait cycles found for the peak timing (0: cross-correlation).
    peak_lag_method
        ``"gait-cycle peaks"`` or ``"cross-correlation"``.
    peak_nm, peak_id_nm
        Mean over cycles of the estimated and inverse-dynamics peaks (N·m; NaN without cycles).
    """

    trial: str
    dof: str
    r2: float
    rmse_nm: float
    peak_lag_ms: float
    r2_uncalibrated: float
    rmse_uncalibrated_nm: float
    r2_reference: float | None
    rmse_reference_nm: float | None
    n_frames: int
    n_cycles: int
    peak_lag_method: str
    peak_nm: float
    peak_id_nm: float

    def as_dict(self) -> dict[str, Any]:
        """The JSON row: the contract keys first (``trial``, ``dof``, ``r2``, ``rmse_nm``,
        ``peak_lag_ms``, ``r2_uncalibrated``, ``r2_reference``), then the rest."""
        return {
            "trial": self.trial,
            "dof": self.dof,
            "r2": self.r2,
            "rmse_nm": self.rmse_nm,
            "peak_lag_ms": self.peak_lag_ms,
            "r2_uncalibrated": self.r2_uncalibrated,
            "r2_reference": self.r2_reference,
            "rmse_uncalibrated_nm": self.rmse_uncalibrated_nm,
            "rmse_reference_nm": self.rmse_reference_nm,
            "n_frames": self.n_frames,
            "n_cycles": self.n_cycles,
            "peak_lag_method": self.peak_lag_method,
            "peak_nm": self.peak_nm,
            "peak_id_nm": self.peak_id_nm,
        }


@dataclass(frozen=True)
class SplitResult:
    """One train/test split: the calibration and the scores of its test trials.

    Attributes
    ----------
    train, test
        Trial names.
    calibration
        The :class:`~nmbc.calibration.CalibrationResult` on the train trials.
    scores
        Per test trial and fitted DOF.
    fiber_velocities
        Per test trial and muscle: median and 95th percentile of |fibre velocity| during the
        stance of the muscle's leg (vertical ground reaction > 50 N; all frames without GRF), in
        L_opt/s, with the calibrated subject.
    figures, files
        PNGs and other files written (with ``output``).
    wall_time_s
        Calibration and scoring, s.
    """

    train: tuple[str, ...]
    test: tuple[str, ...]
    calibration: CalibrationResult
    scores: tuple[TrialScore, ...]
    fiber_velocities: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    figures: tuple[Path, ...] = ()
    files: tuple[Path, ...] = ()
    wall_time_s: float = math.nan

    def rows(self) -> list[dict[str, Any]]:
        """JSON rows of :attr:`scores` (with the train trials)."""
        return [{**s.as_dict(), "train": list(self.train)} for s in self.scores]

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary: the rows, the calibrated parameters and what is at a bound."""
        cal = self.calibration
        return {
            "train": list(self.train),
            "test": list(self.test),
            "rows": self.rows(),
            "fiber_velocities_stance_lopt_per_s": self.fiber_velocities,
            "calibration": {
                "objective": cal.objective,
                "objective_initial": cal.objective_initial,
                "evaluations": cal.n_evaluations,
                "wall_time_s": cal.wall_time_s,
                "converged": cal.converged,
                "at_bound": [c["label"] for c in cal.coordinates if c["at_bound"]],
                "coordinates": cal.coordinates,
                "fits_after": [
                    {"trial": f.trial, "dof": f.dof, "r2": f.r2, "rmse_nm": f.rmse_nm}
                    for f in cal.fits_after
                ],
            },
            "figures": [str(p) for p in self.figures],
            "files": [str(p) for p in self.files],
            "wall_time_s": self.wall_time_s,
        }


@dataclass(frozen=True)
class ValidationReport:
    """Several splits (``leave_one_out``)."""

    splits: tuple[SplitResult, ...]

    def rows(self) -> list[dict[str, Any]]:
        """Every split's rows, in order."""
        return [r for s in self.splits for r in s.rows()]

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the rows and each split's summary."""
        return {"rows": self.rows(), "splits": [s.summary() for s in self.splits]}


# -- checks -----------------------------------------------------------------------------------


def _load(trials: Sequence[TrialLike], what: str) -> list[tuple[str, Trial]]:
    if isinstance(trials, (str, PathLike, Trial)):
        trials = [trials]
    out = []
    for t in trials:
        tr = t if isinstance(t, Trial) else load_trial(t)
        out.append((str(t) if not isinstance(t, Trial) else t.name, tr))
    if not out:
        raise ConfigError(f"validation needs at least one {what} trial")
    return out


def _identity(trial: Trial) -> str:
    src = trial.sources.get("emg") or trial.sources.get("angles")
    return str(Path(src).resolve()) if src else trial.name


def check_disjoint(train: Sequence[tuple[str, Trial]], test: Sequence[tuple[str, Trial]]) -> None:
    """Raise :class:`DataError` naming both if a test trial shares frames with a train trial
    (same EMG file and overlapping time spans)."""
    for tl, tt in test:
        for rl, rt in train:
            if _identity(tt) != _identity(rt):
                continue
            a0, a1 = float(tt.time[0]), float(tt.time[-1])
            b0, b1 = float(rt.time[0]), float(rt.time[-1])
            if a0 <= b1 and b0 <= a1:
                raise DataError(
                    f"test trial '{tl}' overlaps train trial '{rl}': same recording "
                    f"({_identity(tt)}), {a0:g}–{a1:g} s and {b0:g}–{b1:g} s share frames; "
                    "test on frames the calibration never saw (e.g. PATH@0:40 vs PATH@40:)"
                )


def fitted_dofs(
    subject: Subject, settings: CalibrationSettings, train: Sequence[tuple[str, Trial]]
) -> list[str]:
    """The DOFs calibration fits: ``settings.dofs``, else every subject DOF with
    inverse-dynamics torque in some train trial (as :class:`Calibrator` decides)."""
    if settings.dofs is not None:
        return list(settings.dofs)
    return [
        d
        for d in subject.dof_names
        if any(t.torques is not None and d in t.torques for _, t in train)
    ]


def _check_torques(trials: Sequence[tuple[str, Trial]], dofs: Sequence[str], what: str) -> None:
    for label, tr in trials:
        for d in dofs:
            ok = tr.torques is not None and d in tr.torques and np.isfinite(tr.torques[d]).any()
            if not ok:
                raise DataError(
                    f"{what} trial '{label}' has no inverse-dynamics torque for the fitted DOF "
                    f"'{d}'",
                    tr.sources.get("torques"),
                    column=f"{d}_moment",
                )


# -- scores -----------------------------------------------------------------------------------


def peak_lag(
    time: np.ndarray,
    estimate: np.ndarray,
    reference: np.ndarray,
    cycles: tuple[np.ndarray, np.ndarray] | None,
    max_lag_s: float = 0.5,
) -> tuple[float, str, float, float]:
    """Peak timing (ms), the method, and the mean estimated and reference peaks (N·m).

    See the module docstring. Returns NaN lag if neither method applies.
    """
    t = np.asarray(time, dtype=float)
    e = np.asarray(estimate, dtype=float)
    r = np.asarray(reference, dtype=float)
    if cycles is not None:
        lags, pe, pr = [], [], []
        for a, b in zip(*cycles, strict=True):
            sel = np.flatnonzero((t >= a) & (t < b) & np.isfinite(e) & np.isfinite(r))
            if sel.size < 3:
                continue
            i_r = sel[np.argmax(np.abs(r[sel]))]
            sign = 1.0 if r[i_r] >= 0 else -1.0
            i_e = sel[np.argmax(sign * e[sel])]
            lags.append(t[i_e] - t[i_r])
            pe.append(e[i_e])
            pr.append(r[i_r])
        if lags:
            return (1000.0 * float(np.median(lags)), "gait-cycle peaks", float(np.mean(pe)),
                    float(np.mean(pr)))  # fmt: skip
    ok = np.isfinite(e) & np.isfinite(r)
    if ok.sum() < 4:
        return math.nan, "none", math.nan, math.nan
    from scipy.signal import correlate, correlation_lags

    x = e[ok] - e[ok].mean()
    y = r[ok] - r[ok].mean()
    c = correlate(x, y, mode="full")
    lag = correlation_lags(x.size, y.size, mode="full")
    dt = float(np.median(np.diff(t)))
    keep = np.abs(lag * dt) <= max_lag_s
    k = lag[keep][np.argmax(c[keep])]
    return 1000.0 * float(k * dt), "cross-correlation", math.nan, math.nan


def rule_scores(
    trial: Trial, estimated: dict[str, np.ndarray], objective: ObjectiveSettings | None = None
) -> dict[str, dict[str, Any]]:
    """R² and RMSE per DOF with calibration's exclusion rules applied (spike rule and
    heel-strike rule of ``objective``; non-finite frames), and the counts of what they left out.

    Returns
    -------
    dict
        DOF → ``{"r2", "rmse_nm", "counted_frames", "spike_frames", "heel_strike_frames"}``.
    """
    s = objective or ObjectiveSettings()
    out: dict[str, dict[str, Any]] = {}
    if trial.torques is None:
        return out
    dofs = [d for d in estimated if d in trial.torques]
    hs = s.heel_strike_rule.trial_mask(trial, dofs) if s.heel_strike_rule is not None else None
    for j, d in enumerate(dofs):
        ref = np.asarray(trial.torques[d], dtype=float)
        est = np.asarray(estimated[d], dtype=float)
        finite = np.isfinite(ref) & np.isfinite(est)
        spikes = (
            detect_spikes(ref, trial.rate, s.spike_rule) & finite
            if s.spike_rule is not None and finite.sum() >= 5
            else np.zeros(ref.size, dtype=bool)
        )
        heel = hs[:, j] & finite & ~spikes if hs is not None else np.zeros(ref.size, dtype=bool)
        keep = finite & ~spikes & ~heel
        out[d] = {
            "r2": r_squared(est[keep], ref[keep]) if keep.sum() > 1 else math.nan,
            "rmse_nm": rmse(est[keep], ref[keep]) if keep.any() else math.nan,
            "counted_frames": int(keep.sum()),
            "spike_frames": int(spikes.sum()),
            "heel_strike_frames": int(heel.sum()),
        }
    return out


def _stance_velocities(
    trial: Trial, est: Any, subject: Subject, muscles: Sequence[str]
) -> dict[str, dict[str, float]]:
    lopt = dict(zip(subject.muscle_names, subject.params().optimal_fiber_length, strict=True))
    out = {}
    for m in muscles:
        if m not in est.fiber_velocities.names:
            continue
        col = "l_ground_force_vy" if m.endswith("_l") else "ground_force_vy"
        if trial.grf is not None and col in trial.grf:
            stance = np.asarray(trial.grf[col]) > 50.0
        else:
            stance = np.ones(trial.n_frames, dtype=bool)
        v = np.abs(np.asarray(est.fiber_velocities[m])[stance]) / lopt[m]
        v = v[np.isfinite(v)]
        if v.size:
            out[m] = {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}
    return out


class Validator:
    """Calibrate on train trials, score on test trials (see the module docstring).

    Parameters
    ----------
    settings
        Calibration settings (default: :class:`CalibrationSettings`, the ``nmbc`` preset).
    reference
        A reference subject (or its file) scored on the test trials beside the calibrated one.
    geometry
        A geometry object to use instead of the subjects' geometry files (tests).
    callback
        Passed to the :class:`Calibrator` (progress; return ``False`` to stop early).
    """

    def __init__(
        self,
        settings: CalibrationSettings | None = None,
        reference: Subject | str | PathLike[str] | None = None,
        geometry: GeometryLike | None = None,
        callback: Callable[[AnnealingProgress], bool | None] | None = None,
    ) -> None:
        self.settings = settings
        self.reference = reference
        self.geometry = geometry
        self.callback = callback

    def run(
        self,
        subject: Subject | str | PathLike[str],
        train: Sequence[TrialLike],
        test: Sequence[TrialLike],
        output: str | PathLike[str] | None = None,
    ) -> SplitResult:
        """Calibrate on ``train``, score on ``test``; with ``output``, write the figures (one per
        test trial and DOF, gait-cycle mean ± SD; matplotlib), the calibrated subject and
        ``validate.json`` there."""
        t0 = time.perf_counter()
        s = self.settings or CalibrationSettings()
        sub = subject if isinstance(subject, Subject) else load_subject(subject)
        tr = _load(train, "train")
        te = _load(test, "test")
        check_disjoint(tr, te)
        dofs = fitted_dofs(sub, s, tr)
        if not dofs:
            raise DataError(
                "no train trial has inverse-dynamics torque for the subject's DOFs "
                f"({', '.join(sub.dof_names)})"
            )
        _check_torques(tr, dofs, "train")
        _check_torques(te, dofs, "test")
        from dataclasses import replace

        cal = Calibrator(replace(s, dofs=dofs), geometry=self.geometry, callback=self.callback)
        result = cal.fit(sub, [t for _, t in tr])
        ref = self.reference
        if ref is not None and not isinstance(ref, Subject):
            ref = load_subject(ref)
        models = {
            "calibrated": EmgDrivenModel(result.subject, geometry=self.geometry),
            "uncalibrated": EmgDrivenModel(sub, geometry=self.geometry),
        }
        if ref is not None:
            models["reference"] = EmgDrivenModel(ref, geometry=self.geometry)
        scores: list[TrialScore] = []
        figures: list[Path] = []
        velocities: dict[str, dict[str, dict[str, float]]] = {}
        for _, trial in te:
            est = {k: m.estimate(trial) for k, m in models.items()}
            torques = {k: {d: e.torques[d] for d in dofs if d in e.torques.names}
                       for k, e in est.items()}  # fmt: skip
            velocities[trial.name] = _stance_velocities(
                trial, est["calibrated"], result.subject, result.muscles
            )
            for d in dofs:
                r = np.asarray(trial.torques[d], dtype=float)  # type: ignore[index]
                ok = np.isfinite(r)
                e = torques["calibrated"][d]
                u = torques["uncalibrated"][d]
                cycles = gait_cycles(trial.time, trial.angles, d)
                lag, method, pk, pk_id = peak_lag(trial.time, e, r, cycles)
                rr = torques.get("reference", {}).get(d)
                scores.append(
                    TrialScore(
                        trial=trial.name,
                        dof=d,
                        r2=r_squared(e[ok], r[ok]),
                        rmse_nm=rmse(e[ok], r[ok]),
                        peak_lag_ms=lag,
                        r2_uncalibrated=r_squared(u[ok], r[ok]),
                        rmse_uncalibrated_nm=rmse(u[ok], r[ok]),
                        r2_reference=None if rr is None else r_squared(rr[ok], r[ok]),
                        rmse_reference_nm=None if rr is None else rmse(rr[ok], r[ok]),
                        n_frames=int(ok.sum()),
                        n_cycles=0 if cycles is None else int(cycles[0].size),
                        peak_lag_method=method,
                        peak_nm=pk,
                        peak_id_nm=pk_id,
                    )
                )
            if output is not None:
                figures += torque_figures(
                    output,
                    trial.name,
                    trial.time,
                    {d: trial.torques[d] for d in dofs},  # type: ignore[index]
                    torques,
                    trial.angles,
                    dofs=dofs,
                    title=f"{trial.name}, calibrated on {', '.join(t.name for _, t in tr)}",
                )
        split = SplitResult(
            train=tuple(t.name for _, t in tr),
            test=tuple(t.name for _, t in te),
            calibration=result,
            scores=tuple(scores),
            fiber_velocities=velocities,
            figures=tuple(figures),
            wall_time_s=time.perf_counter() - t0,
        )
        if output is not None:
            split = _write(split, Path(output))
        return split

    def leave_one_out(
        self,
        subject: Subject | str | PathLike[str],
        trials: Sequence[TrialLike],
        output: str | PathLike[str] | None = None,
    ) -> ValidationReport:
        """Every split of ``trials``: train on all but one, test on it (at least two trials;
        with ``output``, each split writes into ``output/test-<trial>``)."""
        items = list(trials)
        if len(items) < 2:
            raise ConfigError("--leave-one-out needs at least two trials")
        loaded = _load(items, "validation")
        splits = []
        for i, (_, held) in enumerate(loaded):
            rest = [t for j, (_, t) in enumerate(loaded) if j != i]
            out = None if output is None else Path(output) / f"test-{_slug(held.name)}"
            splits.append(self.run(subject, rest, [held], out))
        return ValidationReport(tuple(splits))


def _slug(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "trial"


def _write(split: SplitResult, folder: Path) -> SplitResult:
    import json
    from dataclasses import replace

    folder.mkdir(parents=True, exist_ok=True)
    sub = save_subject(
        split.calibration.subject,
        folder / "calibrated.toml",
        header=f"nmbc validate: calibrated on {', '.join(split.train)}",
    )
    js = folder / "validate.json"
    done = replace(split, files=(sub, js))
    js.write_text(json.dumps(_jsonable(done.summary()), indent=2) + "\n", encoding="utf-8")
    return done


def _jsonable(x: Any) -> Any:
    """Plain JSON values: NaN and inf become ``None``, numpy scalars Python numbers."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
