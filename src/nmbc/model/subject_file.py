"""The subject file's schema: the validated TOML content of one person's model.

:class:`SubjectFile` (with its sections :class:`MuscleEntry`, :class:`ModelSettings`,
:class:`EmgSettings`, :class:`ExcitationSource`, :class:`CurveOverrides`) and the ``[ensemble]``
table (:class:`EnsembleTable`, :class:`EnsembleResidual`) as pydantic models, the format's
constants, and the one-line error message a validation failure becomes. The :class:`Subject`
built from it, and reading and writing files, are in :mod:`nmbc.model.subject`.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from nmbc.muscle.mtu import TENDON_STRAIN_AT_FMAX, MuscleTendonOptions

__all__ = [
    "ENSEMBLE_MODEL_FIELDS",
    "MAX_MEMBERS",
    "PARAMETER_FIELDS",
    "SCHEMA_VERSION",
    "CurveOverrides",
    "CurvePoints",
    "EmgSettings",
    "EnsembleResidual",
    "EnsembleTable",
    "ExcitationSource",
    "ModelSettings",
    "MuscleEntry",
    "SubjectFile",
]

#: The per-muscle fields of a subject file that are model parameters (MuscleTendonParams columns).
PARAMETER_FIELDS = (
    "max_isometric_force",
    "optimal_fiber_length",
    "tendon_slack_length",
    "pennation_angle",
    "damping",
    "shape_factor",
    "strength",
    "c1",
    "c2",
    "delay",
    "tendon_strain_at_fmax",
)

#: The newest subject file format: 2 adds the ``[ensemble]`` table (several calibrated parameter
#: sets, ``nmbc calibrate --ensemble``). A file without one is still written as version 1, so
#: that an older nmbc reads it; every version this module knows loads.
SCHEMA_VERSION = 2

#: The format of a subject file without an ensemble.
_PLAIN_VERSION = 1

#: ``[model]`` settings an ensemble's members may differ in (calibrated model-wide settings).
ENSEMBLE_MODEL_FIELDS = ("max_contraction_velocity",)

#: Largest ensemble a subject file may hold (each member is one calibration).
MAX_MEMBERS = 1024

#: Parameter fields a file may leave out (``None``), with the value the model then uses.
_OPTIONAL = {"tendon_strain_at_fmax": TENDON_STRAIN_AT_FMAX}

_STRICT = ConfigDict(extra="forbid", validate_assignment=True)

Finite = Annotated[float, Field(allow_inf_nan=False)]


class MuscleEntry(BaseModel):
    """One muscle-tendon unit's parameters (SI units)."""

    model_config = _STRICT

    # Plausible ranges (issue 15): generous for any human muscle, scaled models included, but
    # they refuse garbage a model would compute on (1e308 N, a fibre of 1e-300 m, 89.99999°).
    max_isometric_force: Finite = Field(ge=1.0, le=5e4, description="N")
    optimal_fiber_length: Finite = Field(ge=0.005, le=0.6, description="m")
    tendon_slack_length: Finite = Field(gt=0, le=1.0, description="m")
    pennation_angle: Finite = Field(
        ge=0, le=math.radians(60.0), description="rad, at optimal length"
    )
    damping: Finite = Field(default=0.5, ge=0, le=10, description="normalised damping")
    shape_factor: Finite = Field(
        default=-0.001,
        ge=-3,
        le=1,
        description="activation shape factor E (calibration searches [-3, 0))",
    )
    strength: Finite = Field(default=1.0, gt=0, le=10, description="factor on F_max")
    strength_group: str | None = Field(
        default=None, description="muscles sharing a calibrated strength; default: the muscle"
    )
    c1: Finite = Field(default=-0.5, gt=-1, lt=1, description="neural recursion C1")
    c2: Finite = Field(default=-0.5, gt=-1, lt=1, description="neural recursion C2")
    delay: Finite = Field(default=0.0, ge=0, lt=0.5, description="electromechanical delay, s")
    tendon_strain_at_fmax: Finite | None = Field(
        default=None,
        gt=0.005,
        lt=0.3,
        description="tendon strain at F_max (compliance); default: the generic curve's 3.30 %",
    )


class ModelSettings(BaseModel):
    """Model options. ``mode`` picks a preset; the other fields override it."""

    model_config = _STRICT

    mode: Literal["nmbc", "ceinms-rt"] = "nmbc"
    tendon: Literal["elastic", "stiff"] = "elastic"
    activation: Literal["exponential", "recursive"] = "exponential"
    interpolation: Literal["pchip", "fmm"] | None = None
    tendon_curve: Literal["analytic", "ceinms"] | None = None
    optimal_fiber_length_shift: Finite | None = Field(default=None, ge=0, lt=1)
    max_contraction_velocity: Finite = Field(default=10.0, gt=0, le=100)
    tolerance: Finite | None = Field(default=None, gt=0, lt=1e-3)

    def options(self) -> MuscleTendonOptions:
        """The :class:`MuscleTendonOptions` these settings give."""
        base = (
            MuscleTendonOptions.ceinms_rt() if self.mode == "ceinms-rt" else MuscleTendonOptions()
        )
        changes: dict[str, Any] = {
            "tendon": self.tendon,
            "activation": self.activation,
            "max_contraction_velocity": self.max_contraction_velocity,
        }
        for name in ("interpolation", "tendon_curve", "optimal_fiber_length_shift", "tolerance"):
            val = getattr(self, name)
            if val is not None:
                changes[name] = val
        from dataclasses import replace

        return replace(base, **changes)


class EmgSettings(BaseModel):
    """EMG normalisation; ``processing`` records how the peaks were made (checked by nmbc.emg)."""

    model_config = _STRICT

    mvc: dict[str, Annotated[Finite, Field(gt=0)]] = Field(
        default_factory=dict, description="peak envelope per channel (1.0: already normalised)"
    )
    above_one: Literal["keep", "clip"] = "keep"
    below_zero: Literal["clip", "keep"] = Field(
        default="clip", description="negative envelope samples (filter undershoot)"
    )
    processing: dict[str, Any] = Field(default_factory=dict)
    floor_rise: Finite | None = Field(
        default=None,
        gt=0,
        le=1,
        description="subtract each channel's running floor, rising at most this much "
        "(excitation, i.e. fraction of mvc) per second; default: no floor subtraction",
    )


class ExcitationSource(BaseModel):
    """Where a muscle without EMG of its own gets its excitation (``[excitations]`` table).

    Exactly one of:

    ``constant``
        A fixed excitation in [0, 1] (``0``: the muscle is passive, its force only the
        passive and damping parts).
    ``synergy``
        A weighted sum of recorded channels' excitations (each channel's envelope ÷ its MVC
        peak, clipped as the channel is), ``u = Σ_c w_c · e_c``, weights in (0, 10]; the sum
        is not clipped (weights summing to more than 1 can exceed 1).
    """

    model_config = _STRICT

    constant: Finite | None = Field(default=None, ge=0, le=1, description="excitation, 0-1")
    synergy: dict[str, Annotated[Finite, Field(gt=0, le=10)]] | None = Field(
        default=None, description="channel -> weight"
    )

    @model_validator(mode="after")
    def _one(self) -> ExcitationSource:
        if (self.constant is None) == (self.synergy is None):
            raise ValueError("give exactly one of 'constant' or 'synergy'")
        if self.synergy is not None and not self.synergy:
            raise ValueError("synergy: name at least one channel with its weight")
        return self


class CurvePoints(BaseModel):
    """Points of one normalised force curve."""

    model_config = _STRICT

    x: list[Finite] = Field(min_length=4)
    y: list[Finite] = Field(min_length=4)

    @model_validator(mode="after")
    def _check(self) -> CurvePoints:
        if len(self.x) != len(self.y):
            raise ValueError(f"x has {len(self.x)} points and y {len(self.y)}")
        if any(b <= a for a, b in zip(self.x, self.x[1:], strict=False)):
            raise ValueError("x must be strictly increasing")
        return self


class CurveOverrides(BaseModel):
    """Fibre curves other than the paper's (rarely needed; CEINMS files may carry their own)."""

    model_config = _STRICT

    active_force_length: CurvePoints | None = None
    passive_force_length: CurvePoints | None = None
    force_velocity: CurvePoints | None = None


class EnsembleResidual(BaseModel):
    """One DOF's model-error component of the confidence band (``[ensemble.residual.DOF]``).

    The empirical distribution of the torque residual ``τ_ID − τ_member`` on training frames a
    member did not see (out-of-bag gait cycles), in bins of the ensemble-mean torque
    (:mod:`nmbc.model.band`).

    Attributes
    ----------
    probabilities
        Levels of the stored quantiles, strictly increasing in (0, 1).
    edges
        Inner bin edges of the ensemble-mean torque, N·m, increasing (``len + 1`` bins).
    quantiles
        Per bin, the residual's quantiles at ``probabilities``, N·m (non-decreasing).
    frames
        Training frames per bin.
    source
        What the residuals are (``"out-of-bag"`` or ``"in-sample"``).
    """

    model_config = _STRICT

    probabilities: list[Annotated[Finite, Field(gt=0, lt=1)]] = Field(min_length=2)
    edges: list[Finite] = Field(default_factory=list)
    quantiles: list[list[Finite]] = Field(min_length=1)
    frames: list[Annotated[int, Field(ge=0)]] = Field(default_factory=list)
    source: str = "out-of-bag"

    @model_validator(mode="after")
    def _check(self) -> EnsembleResidual:
        p = self.probabilities
        if any(b <= a for a, b in itertools.pairwise(p)):
            raise ValueError("probabilities must be strictly increasing")
        if any(b < a for a, b in zip(self.edges, self.edges[1:], strict=False)):
            raise ValueError("edges must be increasing")
        if len(self.quantiles) != len(self.edges) + 1:
            raise ValueError(
                f"quantiles: expected one row per bin ({len(self.edges) + 1}), got "
                f"{len(self.quantiles)}"
            )
        for k, row in enumerate(self.quantiles):
            if len(row) != len(p):
                raise ValueError(f"quantiles[{k}]: expected {len(p)} values, got {len(row)}")
            if any(b < a for a, b in itertools.pairwise(row)):
                raise ValueError(f"quantiles[{k}] must be non-decreasing")
        if self.frames and len(self.frames) != len(self.quantiles):
            raise ValueError(f"frames: expected {len(self.quantiles)} counts")
        return self


class EnsembleTable(BaseModel):
    """Several calibrated parameter sets of one subject (``[ensemble]``, schema version 2).

    Member 0 is the file's own ``[muscles]`` and ``[model]`` values; the arrays hold one value
    per member (member 0 first) for every field in which some member differs. Everything else
    (the model options, EMG, channels, geometry) is shared.

    Attributes
    ----------
    members
        Number of parameter sets.
    seeds
        Annealing seed of each member.
    method
        How the members differ (free text, e.g. the resampling).
    muscles
        Muscle → field → one value per member.
    model
        ``[model]`` setting (:data:`ENSEMBLE_MODEL_FIELDS`) → one value per member.
    residual
        DOF → the band's model-error component (:class:`EnsembleResidual`).
    info
        Free, not interpreted (trials, resampled cycles, settings).
    """

    model_config = _STRICT

    members: int = Field(ge=1, le=MAX_MEMBERS)
    seeds: list[int] = Field(default_factory=list)
    method: str = ""
    muscles: dict[str, dict[str, list[Finite]]] = Field(default_factory=dict)
    model: dict[str, list[Finite]] = Field(default_factory=dict)
    residual: dict[str, EnsembleResidual] = Field(default_factory=dict)
    info: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _lengths(self) -> EnsembleTable:
        n = self.members
        if self.seeds and len(self.seeds) != n:
            raise ValueError(f"seeds: expected {n} seeds (one per member), got {len(self.seeds)}")
        for m, fields in self.muscles.items():
            for f, vals in fields.items():
                if f not in PARAMETER_FIELDS:
                    raise ValueError(
                        f"muscles.{m}.{f}: not a muscle parameter ({', '.join(PARAMETER_FIELDS)})"
                    )
                if len(vals) != n:
                    raise ValueError(f"muscles.{m}.{f}: expected {n} values, got {len(vals)}")
        for f, vals in self.model.items():
            if f not in ENSEMBLE_MODEL_FIELDS:
                raise ValueError(
                    f"model.{f}: members may differ only in {', '.join(ENSEMBLE_MODEL_FIELDS)}"
                )
            if len(vals) != n:
                raise ValueError(f"model.{f}: expected {n} values, got {len(vals)}")
        return self


class SubjectFile(BaseModel):
    """The validated content of a subject file."""

    model_config = _STRICT

    schema_version: Literal[1, 2]
    name: str = Field(min_length=1)
    description: str = ""
    geometry: str = Field(min_length=1, description="geometry file, relative to this file")
    model: ModelSettings = Field(default_factory=ModelSettings)
    dofs: dict[str, list[str]] = Field(min_length=1)
    channels: dict[str, list[str]] = Field(min_length=1)
    excitations: dict[str, ExcitationSource] = Field(
        default_factory=dict, description="muscles without EMG: constant or synergy"
    )
    emg: EmgSettings = Field(default_factory=EmgSettings)
    muscles: dict[str, MuscleEntry] = Field(min_length=1)
    curves: CurveOverrides | None = None

    @model_validator(mode="after")
    def _cross_check(self) -> SubjectFile:
        names = set(self.muscles)
        for dof, members in self.dofs.items():
            if not members:
                raise ValueError(f"dofs.{dof}: lists no muscles")
            for m in members:
                if m not in names:
                    raise ValueError(f"dofs.{dof}: muscle '{m}' is not in [muscles]")
            if len(set(members)) != len(members):
                raise ValueError(f"dofs.{dof}: a muscle is listed twice")
        in_synergy = {c for src in self.excitations.values() for c in (src.synergy or {})}
        driven: dict[str, str] = {}
        for ch, members in self.channels.items():
            if not members and ch not in in_synergy:
                raise ValueError(f"channels.{ch}: drives no muscle")
            for m in members:
                if m not in names:
                    raise ValueError(f"channels.{ch}: muscle '{m}' is not in [muscles]")
                driven.setdefault(m, ch)
        for m, src in self.excitations.items():
            if m not in names:
                raise ValueError(f"excitations.{m}: not a muscle in [muscles]")
            if m in driven:
                raise ValueError(
                    f"excitations.{m}: the muscle is also driven by channel '{driven[m]}'; give "
                    "it either a channel or an excitation source"
                )
            for c in src.synergy or {}:
                if c not in self.channels:
                    raise ValueError(
                        f"excitations.{m}.synergy: '{c}' is not a channel in [channels] "
                        "(a channel used only in synergies is listed with no muscles: "
                        f"{c} = [])"
                    )
        missing = [m for m in self.muscles if m not in driven and m not in self.excitations]
        if missing:
            raise ValueError(
                "every muscle needs a channel or an excitation source (a muscle without EMG "
                "of its own: a constant or a synergy of channels under [excitations]): no "
                f"channel drives {', '.join(missing)}"
            )
        for ch in self.emg.mvc:
            if ch not in self.channels:
                raise ValueError(f"emg.mvc.{ch}: not a channel in [channels]")
        return self


def _format_errors(exc: ValidationError, source: str) -> str:
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(p) for p in err["loc"])
        msg = err["msg"]
        if err.get("type") == "value_error" and msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        where = f"{loc}: " if loc else ""
        value = ""
        if err.get("type") not in ("missing", "value_error") and "input" in err:
            inp = err["input"]
            if not isinstance(inp, dict | list):
                value = f" (got {inp!r})"
        parts.append(f"{where}{msg}{value}")
    more = len(exc.errors()) - 5
    tail = f"; and {more} more" if more > 0 else ""
    return f"{source}: " + "; ".join(parts) + tail
