"""Ensemble subjects: several calibrated parameter sets of one model in one subject file.

The ``[ensemble]`` table holds, per member, the fields in which members differ
(:class:`~nmbc.model.subject_file.EnsembleTable`); member 0 is the file's own values. This
module builds a member's file content, checks a table against the rest of the file, and
assembles an ensemble subject from calibrated members (:func:`ensemble_subject`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError

from nmbc.errors import ConfigError
from nmbc.model.subject_file import (
    _OPTIONAL,
    ENSEMBLE_MODEL_FIELDS,
    PARAMETER_FIELDS,
    EnsembleResidual,
    EnsembleTable,
    SubjectFile,
)

if TYPE_CHECKING:
    from nmbc.model.subject import Subject

__all__ = ["ensemble_subject"]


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
