"""Subject files: one person's model in one human-readable TOML file.

The format is documented with an annotated example in ``docs/model.md``. A subject file holds
the per-muscle parameters (SI units, pennation in rad), the EMG channel → muscle mapping, the
degrees of freedom with the muscles acting on each, the geometry file (relative to the subject
file), the model options and the EMG normalisation. It is validated on load; an error names the
file, the field path and the offending value.

The schema (pydantic models, format constants) is :mod:`nmbc.model.subject_file`; ensemble
member assembly is :mod:`nmbc.model.subject_ensemble`. Their public names are importable from
here too.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from nmbc._toml import dumps_toml
from nmbc.errors import ConfigError
from nmbc.model.subject_ensemble import _check_ensemble, _member_data, ensemble_subject
from nmbc.model.subject_file import (
    _OPTIONAL,
    _PLAIN_VERSION,
    ENSEMBLE_MODEL_FIELDS,
    MAX_MEMBERS,  # noqa: F401 - importable from here, as before the split
    PARAMETER_FIELDS,
    SCHEMA_VERSION,
    CurveOverrides,
    CurvePoints,
    EmgSettings,
    EnsembleResidual,
    EnsembleTable,
    ExcitationSource,
    ModelSettings,
    MuscleEntry,
    SubjectFile,
    _format_errors,
)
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
