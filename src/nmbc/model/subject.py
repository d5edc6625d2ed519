"""Subject files: one person's model in one human-readable TOML file.

The format is documented with an annotated example in ``docs/model.md``. A subject file holds
the per-muscle parameters (SI units, pennation in rad), the EMG channel → muscle mapping, the
degrees of freedom with the muscles acting on each, the geometry file (relative to the subject
file), the model options and the EMG normalisation. It is validated on load; an error names the
file, the field path and the offending value.
"""

from __future__ import annotations

import itertools
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from nmbc._toml import dumps_toml
from nmbc.errors import ConfigError
from nmbc.muscle._kernels import TENDON_STRAIN_AT_FMAX
from nmbc.muscle.curves import ACTIVE_FORCE_LENGTH, FORCE_VELOCITY, PASSIVE_FORCE_LENGTH, CurveSet
from nmbc.muscle.mtu import MuscleTendonOptions, MuscleTendonParams

__all__ = [
    "SCHEMA_VERSION",
    "CurvePoints",
    "EmgSettings",
    "EnsembleResidual",
    "EnsembleTable",
    "ExcitationSource",
    "ModelSettings",
    "MuscleEntry",
    "Subject",
    "SubjectFile",
    "check_geometry",
    "ensemble_subject",
    "load_subject",
    "save_subject",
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


@dataclass(frozen=True)
class Subject:
    """A validated subject with the derived arrays the model needs.

    Attributes
    ----------
    data
        The file's content.
    path
        Where it was read from (``None`` if built in memory); relative paths resolve from its
        folder.
    """

    data: SubjectFile
    path: Path | None = None
    ensemble: EnsembleTable | None = None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], path: str | PathLike[str] | None = None) -> Subject:
        """Validate a mapping (as read from TOML).

        An ``[ensemble]`` table (schema version 2) is validated against the rest of the file
        and kept as :attr:`ensemble`; it is not part of :attr:`data`, so a subject derived from
        ``data`` (new parameters, a restricted model) is an ordinary, single subject.
        """
        source = str(path) if path is not None else "subject"
        raw = dict(data)
        ens_raw = raw.pop("ensemble", None)
        try:
            parsed = SubjectFile.model_validate(raw)
        except ValidationError as exc:
            raise ConfigError(_format_errors(exc, source)) from None
        ensemble = None
        if ens_raw is not None:
            if parsed.schema_version < 2:
                raise ConfigError(
                    f"{source}: ensemble: an [ensemble] table needs schema_version = 2 (got "
                    f"{parsed.schema_version})"
                )
            try:
                ensemble = EnsembleTable.model_validate(ens_raw)
            except ValidationError as exc:
                raise ConfigError(
                    _format_errors(exc, source).replace(f"{source}: ", f"{source}: ensemble.", 1)
                ) from None
            _check_ensemble(parsed, ensemble, source)
        return cls(parsed, Path(path) if path is not None else None, ensemble)

    # -- ensembles (several calibrated parameter sets) -----------------------------------------

    @property
    def n_members(self) -> int:
        """Parameter sets in the subject (1 without an ``[ensemble]``)."""
        return 1 if self.ensemble is None else self.ensemble.members

    def member(self, index: int) -> Subject:
        """Member ``index`` as an ordinary subject (member 0: the file's own values)."""
        n = self.n_members
        if not 0 <= index < n:
            raise ConfigError(f"subject '{self.name}' has {n} member(s); no member {index}")
        if self.ensemble is None:
            return self
        return Subject(_member_data(self.data, self.ensemble, index), self.path)

    def members(self) -> tuple[Subject, ...]:
        """Every member as an ordinary subject (a subject without an ensemble is one)."""
        return tuple(self.member(i) for i in range(self.n_members))

    def stacked_params(self) -> dict[str, np.ndarray]:
        """Every member's parameters with the members as the leading axis.

        Returns
        -------
        dict
            Each of :data:`PARAMETER_FIELDS` → ``(n_members, n_muscles)`` (SI units, muscle
            order), and each of :data:`ENSEMBLE_MODEL_FIELDS` → ``(n_members,)``.
        """
        base = self.params()
        out: dict[str, np.ndarray] = {}
        n = self.n_members
        for f in PARAMETER_FIELDS:
            out[f] = np.tile(np.asarray(getattr(base, f), dtype=float), (n, 1))
        for f in ENSEMBLE_MODEL_FIELDS:
            out[f] = np.full(n, float(getattr(self.data.model, f)))
        if self.ensemble is not None:
            index = {m: i for i, m in enumerate(self.muscle_names)}
            for m, fields in self.ensemble.muscles.items():
                for f, vals in fields.items():
                    out[f][:, index[m]] = vals
            for f, vals in self.ensemble.model.items():
                out[f][:] = vals
        return out

    def with_ensemble(self, ensemble: EnsembleTable | None) -> Subject:
        """A copy with another ensemble table (validated; ``None``: a single subject)."""
        raw = self.data.model_dump(exclude_none=True)
        if ensemble is not None:
            raw["schema_version"] = SCHEMA_VERSION
            raw["ensemble"] = ensemble.model_dump()
        return Subject.from_dict(raw, self.path)

    @property
    def name(self) -> str:
        """Subject name."""
        return self.data.name

    @property
    def muscle_names(self) -> tuple[str, ...]:
        """Muscles in file order."""
        return tuple(self.data.muscles)

    @property
    def dof_names(self) -> tuple[str, ...]:
        """Degrees of freedom (coordinate names) in file order."""
        return tuple(self.data.dofs)

    @property
    def channel_names(self) -> tuple[str, ...]:
        """EMG channels in file order."""
        return tuple(self.data.channels)

    @property
    def geometry_path(self) -> Path:
        """The geometry file, resolved against the subject file's folder."""
        p = Path(self.data.geometry)
        if not p.is_absolute() and self.path is not None:
            p = self.path.parent / p
        return Path(os.path.normpath(p))

    def params(self) -> MuscleTendonParams:
        """Per-muscle parameters in muscle order."""
        ms = list(self.data.muscles.values())
        required = [n for n in PARAMETER_FIELDS if n not in _OPTIONAL]
        cols = {name: [getattr(m, name) for m in ms] for name in required}
        for name, default in _OPTIONAL.items():
            cols[name] = [default if getattr(m, name) is None else getattr(m, name) for m in ms]
        return MuscleTendonParams.from_columns(self.muscle_names, **cols)

    def strength_groups(self) -> dict[str, tuple[str, ...]]:
        """Group name → muscles (a muscle without a group is its own group)."""
        groups: dict[str, list[str]] = {}
        for name, m in self.data.muscles.items():
            groups.setdefault(m.strength_group or name, []).append(name)
        return {k: tuple(v) for k, v in groups.items()}

    def options(self) -> MuscleTendonOptions:
        """Model options from ``[model]``."""
        return self.data.model.options()

    def curves(self, options: MuscleTendonOptions | None = None) -> CurveSet:
        """Curves from the options, with the file's own points where it gives them."""
        opts = options or self.options()
        ov = self.data.curves or CurveOverrides()

        def pts(override: CurvePoints | None, default):
            return default if override is None else (override.x, override.y)

        return CurveSet.build(
            opts.interpolation,
            opts.tendon_curve,
            pts(ov.active_force_length, ACTIVE_FORCE_LENGTH),
            pts(ov.passive_force_length, PASSIVE_FORCE_LENGTH),
            pts(ov.force_velocity, FORCE_VELOCITY),
        )

    def mixing(self) -> np.ndarray:
        """Channel → muscle weights ``(n_muscles, n_channels)``.

        A muscle driven by channels gets their mean; a muscle with a ``synergy`` its weights;
        a muscle with a ``constant`` a zero row (see :meth:`constant_excitations`).
        """
        W = np.zeros((len(self.muscle_names), len(self.channel_names)))
        index = {m: i for i, m in enumerate(self.muscle_names)}
        col = {c: k for k, c in enumerate(self.channel_names)}
        for c, members in enumerate(self.data.channels.values()):
            for m in members:
                W[index[m], c] = 1.0
        sums = W.sum(axis=1, keepdims=True)
        W = np.divide(W, sums, out=np.zeros_like(W), where=sums > 0)
        for m, src in self.data.excitations.items():
            for c, w in (src.synergy or {}).items():
                W[index[m], col[c]] = w
        return W

    def constant_excitations(self) -> np.ndarray:
        """Fixed excitation per muscle ``(n_muscles,)`` (0 for muscles driven by EMG)."""
        u = np.zeros(len(self.muscle_names))
        index = {m: i for i, m in enumerate(self.muscle_names)}
        for m, src in self.data.excitations.items():
            if src.constant is not None:
                u[index[m]] = src.constant
        return u

    def excitation_sources(self) -> dict[str, str]:
        """Per muscle, where its excitation comes from, in words (for summaries)."""
        out: dict[str, list[str]] = {m: [] for m in self.muscle_names}
        for ch, members in self.data.channels.items():
            for m in members:
                out[m].append(ch)
        text = {}
        for m, chans in out.items():
            src = self.data.excitations.get(m)
            if src is None:
                text[m] = (
                    f"channel {chans[0]}" if len(chans) == 1 else "mean of " + ", ".join(chans)
                )
            elif src.constant is not None:
                text[m] = f"constant {src.constant:g}"
            else:
                syn = src.synergy or {}
                text[m] = "synergy " + " + ".join(f"{w:g}·{c}" for c, w in syn.items())
        return text

    def mvc(self) -> np.ndarray:
        """Peak envelope per channel (1 where the file gives none)."""
        return np.array([self.data.emg.mvc.get(c, 1.0) for c in self.channel_names])

    def dof_mask(self) -> np.ndarray:
        """Which muscles count on which DOF, ``(n_muscles, n_dofs)`` bool."""
        mask = np.zeros((len(self.muscle_names), len(self.dof_names)), dtype=bool)
        index = {m: i for i, m in enumerate(self.muscle_names)}
        for j, members in enumerate(self.data.dofs.values()):
            for m in members:
                mask[index[m], j] = True
        return mask

    def with_params(self, params: MuscleTendonParams) -> Subject:
        """A copy with new muscle parameters (e.g. after calibration)."""
        muscles = {}
        for i, (name, m) in enumerate(self.data.muscles.items()):
            if params.names[i] != name:
                raise ConfigError(f"parameter order differs from the subject at '{name}'")
            update = {f: float(getattr(params, f)[i]) for f in PARAMETER_FIELDS}
            for f, default in _OPTIONAL.items():
                if update[f] == default and getattr(m, f) is None:
                    update[f] = None  # the generic value stays implicit (files unchanged)
            muscles[name] = m.model_copy(update=update)
        return Subject.from_dict(
            {
                **self.data.model_dump(exclude_none=True),
                "muscles": {k: v.model_dump(exclude_none=True) for k, v in muscles.items()},
            },
            self.path,
        )


def _member_data(data: SubjectFile, ens: EnsembleTable, index: int) -> SubjectFile:
    """Member ``index``'s file content (validated: its values are in range)."""
    raw = data.model_dump(exclude_none=True)
    for m, fields in ens.muscles.items():
        for f, vals in fields.items():
            raw["muscles"][m][f] = vals[index]
    for f, vals in ens.model.items():
        raw["model"][f] = vals[index]
    return SubjectFile.model_validate(raw)


def _check_ensemble(data: SubjectFile, ens: EnsembleTable, source: str) -> None:
    """The ensemble names the file's muscles and DOFs, member 0 is the file's own values, and
    every member's values are in range (errors name ``ensemble.<path>[member]``)."""
    for m, fields in ens.muscles.items():
        if m not in data.muscles:
            raise ConfigError(f"{source}: ensemble.muscles.{m}: not a muscle in [muscles]")
        for f, vals in fields.items():
            own = getattr(data.muscles[m], f)
            own = _OPTIONAL[f] if own is None and f in _OPTIONAL else own
            if not math.isclose(vals[0], own, rel_tol=1e-12, abs_tol=1e-15):
                raise ConfigError(
                    f"{source}: ensemble.muscles.{m}.{f}[0] = {vals[0]!r} differs from "
                    f"muscles.{m}.{f} = {own!r} (member 0 is the file's own values)"
                )
    for f, vals in ens.model.items():
        own = getattr(data.model, f)
        if not math.isclose(vals[0], own, rel_tol=1e-12, abs_tol=1e-15):
            raise ConfigError(
                f"{source}: ensemble.model.{f}[0] = {vals[0]!r} differs from model.{f} = "
                f"{own!r} (member 0 is the file's own values)"
            )
    for d in ens.residual:
        if d not in data.dofs:
            raise ConfigError(f"{source}: ensemble.residual.{d}: not a DOF in [dofs]")
    for i in range(1, ens.members):
        try:
            _member_data(data, ens, i)
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = ".".join(str(p) for p in err["loc"])
            section, _, rest = loc.partition(".")
            raise ConfigError(
                f"{source}: ensemble.{section}.{rest}[{i}]: {err['msg']} (got {err['input']!r})"
            ) from None


def ensemble_subject(
    members: Sequence[Subject],
    seeds: Sequence[int] = (),
    method: str = "",
    residual: Mapping[str, EnsembleResidual | Mapping[str, Any]] | None = None,
    info: Mapping[str, Any] | None = None,
) -> Subject:
    """One subject holding several parameter sets of the same model.

    Parameters
    ----------
    members
        Subjects that differ only in muscle parameters and :data:`ENSEMBLE_MODEL_FIELDS`;
        the first is member 0 (the file's ``[muscles]``).
    seeds, method, residual, info
        Stored in the ``[ensemble]`` table (:class:`EnsembleTable`).

    Raises
    ------
    ConfigError
        No members, or members that differ in anything else (named).
    """
    if not members:
        raise ConfigError("an ensemble needs at least one member")
    base = members[0].data
    strip = {"muscles": {m: set(PARAMETER_FIELDS) for m in base.muscles},
             "model": set(ENSEMBLE_MODEL_FIELDS), "schema_version": True}  # fmt: skip
    shared = base.model_dump(exclude=strip)
    for i, mem in enumerate(members[1:], start=1):
        if mem.data.model_dump(exclude=strip) != shared:
            raise ConfigError(
                f"ensemble member {i} ('{mem.name}') differs from member 0 in more than its "
                "muscle parameters and calibrated model settings"
            )
    muscles: dict[str, dict[str, list[float]]] = {}
    stacks = [m.stacked_params() for m in members]
    names = members[0].muscle_names
    for f in PARAMETER_FIELDS:
        col = np.stack([s[f][0] for s in stacks])  # (n_members, n_muscles)
        for j, m in enumerate(names):
            if np.any(col[:, j] != col[0, j]):
                muscles.setdefault(m, {})[f] = [float(v) for v in col[:, j]]
    model = {}
    for f in ENSEMBLE_MODEL_FIELDS:
        col = np.array([s[f][0] for s in stacks])
        if np.any(col != col[0]):
            model[f] = [float(v) for v in col]
    table = EnsembleTable(
        members=len(members),
        seeds=[int(s) for s in seeds],
        method=method,
        muscles=muscles,
        model=model,
        residual={
            d: r if isinstance(r, EnsembleResidual) else EnsembleResidual.model_validate(r)
            for d, r in (residual or {}).items()
        },
        info=dict(info or {}),
    )
    return members[0].with_ensemble(table)


def check_geometry(subject: Subject) -> dict[str, Any]:
    """Open the subject's geometry file and check it holds every muscle and DOF.

    Returns
    -------
    dict
        ``path``, ``muscles`` and ``coordinates`` of the geometry file.

    Raises
    ------
    ConfigError
        Naming the subject file and the geometry file: the file is missing, not a geometry
        file (garbage JSON, wrong schema), or lacks muscles or DOFs of the subject (named).
    """
    src = str(subject.path) if subject.path is not None else f"subject '{subject.name}'"
    path = subject.geometry_path
    if not path.is_file():
        raise ConfigError(f"{src}: geometry: file not found: {path}")
    try:
        from nmbc.geometry import Geometry  # type: ignore[attr-defined]
    except ImportError as exc:  # pragma: no cover - the geometry stage is part of nmbc
        raise ConfigError(f"{src}: geometry: nmbc.geometry is not available") from exc
    from nmbc.errors import DataError

    try:
        geo = Geometry.load(path)
    except DataError as exc:
        raise ConfigError(f"{src}: geometry: {exc}") from None
    gm, gc = tuple(geo.muscle_names), tuple(geo.coordinate_names)
    problems = []
    missing = [m for m in subject.muscle_names if m not in gm]
    if missing:
        problems.append(f"muscles {', '.join(missing)} have no path in it")
    missing = [d for d in subject.dof_names if d not in gc]
    if missing:
        problems.append(f"DOFs {', '.join(missing)} are not coordinates of it")
    if problems:
        raise ConfigError(
            f"{src}: geometry {path}: {'; '.join(problems)} (it has muscles {', '.join(gm)}; "
            f"coordinates {', '.join(gc)})"
        )
    return {"path": str(path), "muscles": list(gm), "coordinates": list(gc)}


def load_subject(path: str | PathLike[str]) -> Subject:
    """Read and validate a subject file (TOML).

    Raises
    ------
    ConfigError
        If the file is missing, not TOML, or any field is invalid (the message names the field
        path and the value).
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: subject file not found")
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file") from None
    return Subject.from_dict(data, p)


_UNITS = {
    "max_isometric_force": "N",
    "optimal_fiber_length": "m",
    "tendon_slack_length": "m",
    "pennation_angle": "rad",
    "delay": "s",
}


def save_subject(
    subject: Subject | SubjectFile,
    path: str | PathLike[str],
    header: str = "",
) -> Path:
    """Write a subject file (TOML) with unit comments; the result loads back identically."""
    data = subject.data if isinstance(subject, Subject) else subject
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    raw = data.model_dump(exclude_none=True)
    if (
        isinstance(subject, Subject)
        and subject.path is not None
        and not Path(data.geometry).is_absolute()
    ):
        # the geometry path is relative to the file the subject came from: saved elsewhere,
        # it must still point at the same geometry file
        raw["geometry"] = Path(
            os.path.relpath(subject.geometry_path.resolve(), p.parent.resolve())
        ).as_posix()
    comments: dict[str, str] = {
        "schema_version": "nmbc subject file format",
        "geometry": "relative to this file",
        "dofs.__table__": "Degrees of freedom (coordinates) and the muscles acting on each",
        "channels.__table__": "EMG channel -> muscles it drives (several channels: their mean)",
        "emg.__table__": "EMG normalisation: excitation = envelope / mvc[channel]",
    }
    for name, entry in raw["muscles"].items():
        for key, unit in _UNITS.items():
            note = unit
            if key == "pennation_angle":
                note = f"rad ({math.degrees(entry[key]):.2f} deg)"
            comments[f"muscles.{name}.{key}"] = note
    raw["emg"]["mvc"] = {**raw["emg"].get("mvc", {}), "__inline__": True}
    ordered: dict[str, Any] = {
        k: raw[k] for k in ("schema_version", "name", "description", "geometry") if k in raw
    }
    for k in ("model", "dofs", "channels", "excitations", "emg"):
        if k == "excitations" and not raw.get(k):
            continue
        ordered[k] = raw[k]
    if "excitations" in ordered:
        comments["excitations.__table__"] = (
            "Muscles without EMG of their own: constant excitation (0-1) or synergy "
            "(weighted sum of channel excitations)"
        )
        ordered["excitations"] = {
            m: {**{k: v for k, v in src.items() if v is not None}, "__inline__": True}
            for m, src in raw["excitations"].items()
        }
    if "curves" in raw:
        ordered["curves"] = {
            k: {**v, "__inline__": True} for k, v in raw["curves"].items() if v is not None
        }
    ordered["muscles"] = raw["muscles"]
    ens = subject.ensemble if isinstance(subject, Subject) else None
    ordered["schema_version"] = SCHEMA_VERSION if ens is not None else data.schema_version
    if ens is not None:
        e = ens.model_dump()
        comments["ensemble.__table__"] = (
            f"{ens.members} calibrated parameter sets (nmbc calibrate --ensemble); member 0 is "
            "[muscles] above.\nArrays: one value per member, for the fields in which members "
            "differ."
        )
        table: dict[str, Any] = {
            "members": e["members"], "seeds": e["seeds"], "method": e["method"] or None,
        }  # fmt: skip
        if e["model"]:
            table["model"] = e["model"]
        if e["muscles"]:
            table["muscles"] = e["muscles"]
        if e["residual"]:
            comments["ensemble.__table__"] += (
                "\n[ensemble.residual.DOF]: the band's model-error component (N.m), quantiles of "
                "the torque residual per bin of the ensemble-mean torque (docs/model.md)."
            )
            table["residual"] = e["residual"]
        if e["info"]:
            table["info"] = e["info"]
        ordered["ensemble"] = table
    text = dumps_toml(ordered, comments, header)
    p.write_text(text, encoding="utf-8")
    return p


def subject_file(
    name: str,
    geometry: str,
    muscles: Mapping[str, Mapping[str, Any]],
    dofs: Mapping[str, Sequence[str]],
    channels: Mapping[str, Sequence[str]],
    model: Mapping[str, Any] | None = None,
    emg: Mapping[str, Any] | None = None,
    description: str = "",
    curves: Mapping[str, Any] | None = None,
) -> Subject:
    """Build and validate a subject in memory (used by ``subject create`` and the importer)."""
    data: dict[str, Any] = {
        "schema_version": _PLAIN_VERSION,
        "name": name,
        "description": description,
        "geometry": geometry,
        "model": dict(model or {}),
        "dofs": {k: list(v) for k, v in dofs.items()},
        "channels": {k: list(v) for k, v in channels.items()},
        "emg": dict(emg or {}),
        "muscles": {k: dict(v) for k, v in muscles.items()},
    }
    if curves:
        data["curves"] = dict(curves)
    return Subject.from_dict(data)
