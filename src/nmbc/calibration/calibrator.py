"""The calibration front end: ``Calibrator(settings).fit(subject, trials) -> CalibrationResult``.

The calibrator runs the same pipeline as execution (the subject's geometry, EMG normalisation and
muscle model); it restricts the model to the muscles that act on the calibrated DOFs (the others
cannot change the objective), anneals the chosen parameters against the trials'
inverse-dynamics torque and writes the result back into the full subject.

Example
-------
>>> from nmbc.calibration import Calibrator, CalibrationSettings
>>> cal = Calibrator(CalibrationSettings(dofs=["ankle_angle_r"], random_state=1))
>>> result = cal.fit(subject, ["walk36@0:40", "walk45@0:40"])  # doctest: +SKIP
>>> result.subject                 # calibrated Subject (save with nmbc.model.save_subject)
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from os import PathLike
from typing import Any

from nmbc.calibration.annealing import AnnealingProgress, AnnealingSettings, anneal
from nmbc.calibration.objective import ObjectiveSettings, TorqueObjective, TrialFit
from nmbc.calibration.parameters import (
    KINDS,
    CalibrationCoordinate,
    ParameterSpec,
    parse_parameter_list,
    resolve_parameters,
)
from nmbc.errors import ConfigError, NotCalibratedError
from nmbc.io.trial import Trial, load_trial
from nmbc.model.emgdriven import EmgDrivenModel, GeometryLike
from nmbc.model.subject import PARAMETER_FIELDS, Subject, load_subject

__all__ = [
    "CalibrationResult",
    "CalibrationSettings",
    "Calibrator",
    "preset_settings",
    "restrict_subject",
]

log = logging.getLogger(__name__)

#: Fields of a muscle that calibration may change (reported before/after): the calibratable
#: kinds that are muscle fields (``max_contraction_velocity`` is a model setting).
_REPORTED = tuple(k for k in KINDS if k in PARAMETER_FIELDS)


@dataclass(frozen=True)
class CalibrationSettings:
    """What to calibrate and how.

    Attributes
    ----------
    parameters
        A preset (``"nmbc"``, default; ``"ceinms"``), a comma-separated list of kinds, or a
        sequence of :class:`~nmbc.calibration.parameters.ParameterSpec` (bounds and scope).
    dofs
        DOFs whose torque is fitted (default: every subject DOF with inverse-dynamics torque in
        some trial).
    muscles
        Muscles whose parameters change (default: every muscle acting on ``dofs``). Muscles on
        the DOFs that are not listed keep their values but still contribute torque.
    annealing
        Annealing schedule (CEINMS-RT defaults, except ``max_evaluations``; see
        :data:`DEFAULT_MAX_EVALUATIONS`).
    objective
        Objective settings (normalisation, fibre-length penalty, spike rule).
    activation
        Override the subject's activation model for calibration and the result (``"recursive"``
        enables C1/C2; ``None`` keeps the subject's). The ``"nmbc"`` preset calibrates C1/C2, so
        it switches to ``"recursive"`` unless this says otherwise.
    floor_rise
        ``[emg] floor_rise`` of the calibrated subject (and of the calibration itself): each EMG
        channel's running floor, rising at most this much per second, is subtracted from its
        excitation (:meth:`nmbc.model.emgdriven.EmgDrivenModel.channel_excitations`). ``None``
        keeps the subject's setting, 0 removes it (no floor). The ``"nmbc"`` default is
        :data:`DEFAULT_FLOOR_RISE`.
    random_state
        Seed of the annealing (same seed, same result).
    relative_temperature
        If set, the initial temperature is this fraction of the objective at the starting point
        (overriding ``annealing.temperature``), so that the schedule does not depend on the
        objective's units and size: CEINMS-RT's absolute T = 20 is 2 % of the starting
        objective on walk36 + walk45 (935 N·m²) but 5 × the objective of a small synthetic
        model. ``None`` keeps the absolute temperature.
    """

    parameters: str | Sequence[ParameterSpec] = "nmbc"
    dofs: Sequence[str] | None = None
    muscles: Sequence[str] | None = None
    annealing: AnnealingSettings = field(
        default_factory=lambda: AnnealingSettings(max_evaluations=DEFAULT_MAX_EVALUATIONS)
    )
    objective: ObjectiveSettings = field(default_factory=ObjectiveSettings)
    activation: str | None = None
    floor_rise: float | None = field(default_factory=lambda: DEFAULT_FLOOR_RISE)
    random_state: int | None = 0
    relative_temperature: float | None = 0.02

    def specs(self) -> tuple[ParameterSpec, ...]:
        """The parameter specs (validated)."""
        if isinstance(self.parameters, str):
            return parse_parameter_list(self.parameters)
        out = tuple(self.parameters)
        for s in out:
            if not isinstance(s, ParameterSpec):
                raise ConfigError(
                    f"CalibrationSettings.parameters: expected ParameterSpec items, got {s!r}"
                )
            s.validate()
        return out


#: Default ``[emg] floor_rise`` of the ``nmbc`` preset (excitation per second): the floor may rise
#: by 0.5 % of MVC per second, small against walking envelopes (peaks 0.1–0.7 here) yet enough to
#: follow an electrode's drift of a few % within ten seconds; it falls at once to any lower
#: sample. It removes the constant offset of walk45's soleus recording (0.061–0.065 in every
#: stride's swing, where walk36 reads 0.003), which made the envelope 2.7× larger for the same
#: torque; 0.002–0.02 per second give the same transfer (docs/calibration.md, "Does it
#: transfer?").
DEFAULT_FLOOR_RISE = 0.005

#: Default evaluation budget. On the 4-muscle ankle model (20 coordinates, walk36@0:40 +
#: walk45@0:40, seed 0) 8 000 evaluations reach an objective of 34.8 N·m² against 34.0 with
#: 10 000, with the same held-out R² (0.944 / 0.943 vs 0.944 / 0.944) in 42 s instead of 59 s
#: on this shared machine; the CEINMS ε criterion itself is not met by then.
DEFAULT_MAX_EVALUATIONS = 8_000


@dataclass(frozen=True)
class CalibrationResult:
    """What :meth:`Calibrator.fit` returns.

    Attributes
    ----------
    subject
        The calibrated subject (every muscle; only calibrated parameters changed).
    objective
        Objective at the best point (error + penalty).
    objective_initial
        Objective at the starting point.
    error, penalty, prior
        The parts of ``objective`` (``prior``: the MAP term, 0 without ``prior_weight``).
    n_evaluations
        Objective evaluations (fast-mode trials included).
    wall_time_s
        Time of the whole fit (preparation included), s.
    anneal_time_s
        Time of the annealing alone, s.
    converged, interrupted
        The tolerance criterion was met; stopped early (Ctrl-C or callback: best so far kept).
    coordinates
        Labels, bounds and values of the annealer's coordinates.
    params_before, params_after
        Muscle → calibrated field → value.
    fits_before, fits_after
        R² / RMSE per trial and DOF on the calibration frames.
    dofs, muscles
        What was fitted and changed.
    exclusions
        Frames left out per trial and DOF (spike rule, non-finite, initial).
    penalties
        Per muscle at the best point: fibre-length range and penalty.
    seed
        The seed used.
    """

    subject: Subject
    objective: float
    objective_initial: float
    error: float
    penalty: float
    n_evaluations: int
    wall_time_s: float
    anneal_time_s: float
    converged: bool
    interrupted: bool
    coordinates: list[dict[str, Any]]
    params_before: dict[str, dict[str, float]]
    params_after: dict[str, dict[str, float]]
    fits_before: list[TrialFit]
    fits_after: list[TrialFit]
    dofs: tuple[str, ...]
    muscles: tuple[str, ...]
    exclusions: list[dict[str, Any]]
    penalties: dict[str, dict[str, float]]
    seed: int | None
    settings: dict[str, Any] = field(default_factory=dict)
    prior: float = 0.0

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary (what ``nmbc calibrate --json`` prints)."""

        def fit(f: TrialFit) -> dict[str, Any]:
            return {
                "trial": f.trial,
                "dof": f.dof,
                "r2": f.r2,
                "rmse_nm": f.rmse_nm,
                "frames": f.n_frames,
                "counted": f.n_counted,
                "spike_frames": f.n_spike_frames,
                "heel_strike_frames": f.n_heel_strike,
            }

        return {
            "subject": self.subject.name,
            "objective": self.objective,
            "objective_initial": self.objective_initial,
            "error": self.error,
            "penalty": self.penalty,
            "prior": self.prior,
            "evaluations": self.n_evaluations,
            "wall_time_s": self.wall_time_s,
            "anneal_time_s": self.anneal_time_s,
            "converged": self.converged,
            "interrupted": self.interrupted,
            "seed": self.seed,
            "dofs": list(self.dofs),
            "muscles": list(self.muscles),
            "coordinates": self.coordinates,
            "params_before": self.params_before,
            "params_after": self.params_after,
            "fits_before": [fit(f) for f in self.fits_before],
            "fits_after": [fit(f) for f in self.fits_after],
            "penalties": self.penalties,
            "exclusions": [
                {k: v for k, v in e.items() if not k.endswith("_times_s")} for e in self.exclusions
            ],
            "settings": self.settings,
        }


def restrict_subject(subject: Subject, dofs: Sequence[str]) -> Subject:
    """The subject reduced to ``dofs``, the muscles acting on them and the channels driving
    those muscles (same geometry file, same parameters)."""
    data = subject.data
    for d in dofs:
        if d not in data.dofs:
            raise ConfigError(
                f"DOF '{d}' is not a DOF of subject '{subject.name}' ({', '.join(data.dofs)})"
            )
    keep: list[str] = []
    for d in dofs:
        for m in data.dofs[d]:
            if m not in keep:
                keep.append(m)
    keep = [m for m in data.muscles if m in keep]  # file order
    # Channels that drive a kept muscle, or feed a kept muscle's synergy.
    feeds = {c for m in keep if m in data.excitations for c in data.excitations[m].synergy or {}}
    channels = {}
    for ch, ms in data.channels.items():
        sub = [m for m in ms if m in keep]
        if sub or ch in feeds:
            channels[ch] = sub
    raw = data.model_dump(exclude_none=True)
    raw["dofs"] = {d: list(data.dofs[d]) for d in dofs}
    raw["channels"] = channels
    raw["excitations"] = {m: v for m, v in raw.get("excitations", {}).items() if m in keep}
    raw["muscles"] = {m: raw["muscles"][m] for m in keep}
    raw["emg"]["mvc"] = {c: v for c, v in raw["emg"].get("mvc", {}).items() if c in channels}
    return Subject.from_dict(raw, subject.path)


def _trials(trials: Sequence[Trial | str | PathLike[str]]) -> list[Trial]:
    out = []
    for t in trials:
        out.append(t if isinstance(t, Trial) else load_trial(t))
    if not out:
        raise ConfigError("calibration needs at least one trial")
    return out


def _params_table(subject: Subject, muscles: Sequence[str]) -> dict[str, dict[str, float]]:
    p = subject.params()
    return {m: {k: float(getattr(p, k)[p.index(m)]) for k in _REPORTED} for m in muscles}


class Calibrator:
    """Calibrate a subject's muscle parameters against inverse-dynamics torque.

    Parameters
    ----------
    settings
        What to calibrate and how (:class:`CalibrationSettings`; defaults if omitted).
    geometry
        A geometry object to use instead of the subject's geometry file (tests, synthetic
        subjects).
    callback
        Called after each step-length adjustment with an
        :class:`~nmbc.calibration.annealing.AnnealingProgress`; returning ``False`` stops the
        search (the best point so far is kept).

    Attributes
    ----------
    result_
        The last :class:`CalibrationResult` (after :meth:`fit`).
    subject_
        The calibrated subject (after :meth:`fit`).
    """

    def __init__(
        self,
        settings: CalibrationSettings | None = None,
        geometry: GeometryLike | None = None,
        callback: Callable[[AnnealingProgress], bool | None] | None = None,
    ) -> None:
        self.settings = settings
        self.geometry = geometry
        self.callback = callback

    @property
    def result_(self) -> CalibrationResult:
        res = getattr(self, "_result", None)
        if res is None:
            raise NotCalibratedError("Calibrator.fit() has not been run")
        return res

    @property
    def subject_(self) -> Subject:
        return self.result_.subject

    def model_subject(self, subject: Subject | str | PathLike[str]) -> Subject:
        """``subject`` with the model settings calibration applies (activation mode, EMG floor):
        the subject the calibration simulates, and what a model must run for calibrated
        parameters to be swapped into it (online calibration)."""
        s = self.settings or CalibrationSettings()
        full = subject if isinstance(subject, Subject) else load_subject(subject)
        specs = s.specs()
        activation = s.activation
        if activation is None and any(sp.kind in ("c1", "c2") for sp in specs):
            activation = "recursive"
        if activation is not None:
            if activation not in ("exponential", "recursive"):
                raise ConfigError(
                    f"calibration setting 'activation' must be exponential or recursive, got "
                    f"'{activation}'"
                )
            raw = full.data.model_dump(exclude_none=True)
            raw["model"]["activation"] = activation
            full = Subject.from_dict(raw, full.path)
        if s.floor_rise is not None:
            if not (math.isfinite(s.floor_rise) and s.floor_rise >= 0):
                raise ConfigError(
                    f"calibration setting 'floor_rise' must be >= 0 (0: no EMG floor), got "
                    f"{s.floor_rise}"
                )
            raw = full.data.model_dump(exclude_none=True)
            if s.floor_rise > 0:
                raw["emg"]["floor_rise"] = float(s.floor_rise)
            else:
                raw["emg"].pop("floor_rise", None)
            full = Subject.from_dict(raw, full.path)
        return full

    def prepare(
        self,
        subject: Subject | str | PathLike[str],
        trials: Sequence[Trial | str | PathLike[str]],
        segments: Sequence[Any] | None = None,
    ) -> tuple[Subject, EmgDrivenModel, TorqueObjective]:
        """The restricted model and the objective ``fit`` would anneal (for inspection).

        ``segments``: per trial, the frame ranges to simulate (``None``: all); see
        :class:`~nmbc.calibration.objective.TorqueObjective`."""
        s = self.settings or CalibrationSettings()
        full = subject if isinstance(subject, Subject) else load_subject(subject)
        specs = s.specs()
        full = self.model_subject(full)
        loaded = _trials(trials)
        dofs = list(s.dofs) if s.dofs is not None else None
        if dofs is None:
            dofs = [
                d
                for d in full.dof_names
                if any(t.torques is not None and d in t.torques for t in loaded)
            ]
            if not dofs:
                raise ConfigError(
                    "no trial has inverse-dynamics torque for the subject's DOFs "
                    f"({', '.join(full.dof_names)})"
                )
        sub = restrict_subject(full, dofs)
        model = EmgDrivenModel(sub, geometry=self.geometry)
        muscles = list(s.muscles) if s.muscles is not None else list(sub.muscle_names)
        for m in muscles:
            if m not in sub.muscle_names:
                raise ConfigError(
                    f"muscle '{m}' does not act on the calibrated DOFs ({', '.join(dofs)})"
                )
        coords = resolve_parameters(sub, specs, muscles)
        prepared = [model.prepare(t) for t in loaded]
        rule = s.objective.heel_strike_rule
        exclude = (
            [rule.trial_mask(t, model.dof_names) for t in loaded] if rule is not None else None
        )
        obj = TorqueObjective(
            model, prepared, coords, dofs=dofs, settings=s.objective, exclude=exclude,
            segments=segments,
        )  # fmt: skip
        return full, model, obj

    def fit(
        self,
        subject: Subject | str | PathLike[str],
        trials: Sequence[Trial | str | PathLike[str]],
        segments: Sequence[Any] | None = None,
    ) -> CalibrationResult:
        """Calibrate ``subject`` on ``trials`` (``Trial`` objects, folders or
        ``PATH@START:END``); returns the result and keeps it as :attr:`result_`.

        ``segments`` (per trial, ``None`` or ``[start, stop)`` frame ranges) simulates only
        those frames (an ensemble member's kept cycles and their lead-ins; every frame that
        counts must lie in one)."""
        t0 = time.perf_counter()
        s = self.settings or CalibrationSettings()
        s.annealing.validate()
        full, model, obj = self.prepare(subject, trials, segments)
        coords: list[CalibrationCoordinate] = list(obj.coordinates)
        x0 = obj.start
        f0 = obj.reset(x0)
        fits0 = obj.fits()
        ann = s.annealing
        if s.relative_temperature is not None:
            if not (math.isfinite(s.relative_temperature) and s.relative_temperature > 0):
                raise ConfigError(
                    "calibration setting 'relative_temperature' must be > 0, got "
                    f"{s.relative_temperature}"
                )
            if f0 > 0 and math.isfinite(f0):
                ann = replace(ann, temperature=s.relative_temperature * f0)
        res = anneal(obj, x0, obj.lower, obj.upper, ann, s.random_state, self.callback)
        obj.reset(res.x)
        f1 = obj.evaluate(res.x)
        if not math.isclose(f1, res.cost, rel_tol=1e-9, abs_tol=1e-12):
            # The incremental sums and a full evaluation must agree; if not, trust the latter.
            log.warning("fast-mode cost %.9g differs from a full evaluation %.9g", res.cost, f1)
        params = obj.params_at(res.x)
        calibrated_sub = model.subject.with_params(params)
        model_settings = obj.model_settings_at(res.x)
        if model_settings:
            raw = calibrated_sub.data.model_dump(exclude_none=True)
            raw["model"].update(model_settings)
            calibrated_sub = Subject.from_dict(raw, calibrated_sub.path)
        calibrated = _merge(full, calibrated_sub)
        muscles = tuple(
            model.muscle_names[i] for i in sorted({m for c in coords for m in c.muscles})
        )
        result = CalibrationResult(
            subject=calibrated,
            objective=float(f1),
            objective_initial=float(f0),
            error=obj.error,
            penalty=obj.penalty,
            prior=obj.prior,
            n_evaluations=int(obj.n_evaluations),
            wall_time_s=time.perf_counter() - t0,
            anneal_time_s=res.wall_time_s,
            converged=res.converged,
            interrupted=res.interrupted,
            coordinates=[
                {
                    "label": c.label,
                    "lower": c.lower,
                    "upper": c.upper,
                    "before": c.start,
                    "after": float(v),
                    "at_bound": bool(min(v - c.lower, c.upper - v) <= 1e-3 * (c.upper - c.lower)),
                }
                for c, v in zip(coords, res.x, strict=True)
            ],
            params_before=_params_table(full, muscles),
            params_after=_params_table(calibrated, muscles),
            fits_before=fits0,
            fits_after=obj.fits(),
            dofs=obj.dofs,
            muscles=muscles,
            exclusions=obj.exclusions(),
            penalties=obj.penalty_report(),
            seed=s.random_state,
            settings=_settings_record(s),
        )
        self._result = result
        return result

    def fit_ensemble(
        self,
        subject: Subject | str | PathLike[str],
        trials: Sequence[Trial | str | PathLike[str]],
        n: int,
        client: Any = None,
        **kwargs: Any,
    ) -> Any:
        """Calibrate an ensemble of ``n`` parameter sets on Dask (seeds ``random_state + i``,
        half of the gait cycles each; :mod:`nmbc.calibration.ensemble`).

        ``client`` is a :class:`distributed.Client` (``None``: a local cluster, or
        ``scheduler=``/``workers=``/``connect_timeout=`` in ``kwargs``). Returns an
        :class:`~nmbc.calibration.ensemble.EnsembleResult` (``.subject`` holds every member) and
        keeps it as :attr:`ensemble_`.
        """
        from nmbc.calibration.ensemble import fit_ensemble

        res = fit_ensemble(self, subject, trials, n, client, **kwargs)
        self._ensemble = res
        return res

    @property
    def ensemble_(self) -> Any:
        """The last :meth:`fit_ensemble` result."""
        res = getattr(self, "_ensemble", None)
        if res is None:
            raise NotCalibratedError("Calibrator.fit_ensemble() has not been run")
        return res


def _merge(full: Subject, part: Subject) -> Subject:
    """``full`` with the muscle tables (and model options) of ``part``."""
    raw = full.data.model_dump(exclude_none=True)
    for name, entry in part.data.muscles.items():
        raw["muscles"][name] = entry.model_dump(exclude_none=True)
    raw["model"] = part.data.model.model_dump(exclude_none=True)
    return Subject.from_dict(raw, full.path)


def _settings_record(s: CalibrationSettings) -> dict[str, Any]:
    from dataclasses import asdict

    specs = [asdict(x) for x in s.specs()]
    obj = asdict(s.objective)
    return {
        "parameters": specs,
        "dofs": None if s.dofs is None else list(s.dofs),
        "muscles": None if s.muscles is None else list(s.muscles),
        "annealing": asdict(s.annealing),
        "objective": obj,
        "activation": s.activation,
        "floor_rise": s.floor_rise,
        "random_state": s.random_state,
        "relative_temperature": s.relative_temperature,
    }


def with_budget(settings: CalibrationSettings, max_evaluations: int) -> CalibrationSettings:
    """A copy of ``settings`` with another evaluation cap."""
    return replace(settings, annealing=replace(settings.annealing, max_evaluations=max_evaluations))


def preset_settings(name: str = "nmbc") -> CalibrationSettings:
    """Settings presets: ``"nmbc"`` (the defaults of :class:`CalibrationSettings`: the ``nmbc``
    parameters and the EMG floor, :data:`DEFAULT_FLOOR_RISE`) or ``"ceinms"`` (CEINMS-RT's four
    parameters and bounds, exponential activation, variance normalisation, the subject's EMG
    settings, no evaluation cap beyond CEINMS's 100000)."""
    if name == "nmbc":
        return CalibrationSettings()
    if name == "ceinms":
        return CalibrationSettings(
            parameters="ceinms",
            annealing=AnnealingSettings(),
            objective=ObjectiveSettings(normalise="variance"),
            relative_temperature=None,
            floor_rise=None,
        )
    raise ConfigError(f"unknown calibration settings preset '{name}' (nmbc or ceinms)")
