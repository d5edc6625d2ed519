"""Loading OpenSim models and reading what they declare (coordinates, muscles, parameters).

The only place in nmbc that imports :mod:`opensim` (:func:`import_opensim`).
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

from nmbc.errors import ConfigError, DataError, require

log = logging.getLogger(__name__)

__all__ = [
    "CoordinateInfo",
    "ModelInfo",
    "MuscleInfo",
    "ProgressFn",
    "clamped_in_file",
    "degrees",
    "describe_model",
    "free_coordinate_names",
    "free_coordinates",
    "import_opensim",
    "load_model",
    "motion_type",
    "muscle_parameters",
]


def import_opensim() -> Any:
    """The :mod:`opensim` package (``opensim`` extra), its logging quietened.

    Raises
    ------
    MissingExtraError
        When opensim is not installed, naming the extra to install.
    """
    osim = require("opensim", "opensim", "Reading OpenSim .osim models")
    # OpenSim logs missing mesh files at warning level: geometry is irrelevant here.
    osim.Logger.setLevelString("error")
    return osim


#: ``(stage, done, total)``: progress of a long step, for a progress bar.
ProgressFn = Callable[[str, int, int], None]


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


def load_model(path: str | PathLike[str], *, unclamp: bool = False) -> tuple[Any, Any]:
    """Load an ``.osim`` model and initialise its system.

    Parameters
    ----------
    path
        The ``.osim`` file.
    unclamp
        Turn every coordinate's ``clamped`` flag off in this in-memory copy (the file is not
        touched) before the system is built. For reading the geometry at poses inside the
        ranges this is what you want: OpenSim's assembler treats clamped ranges as barriers, so
        with them a value at a range limit is moved ~1e-5 rad inward (``ankle_angle_r``
        −0.872665 → −0.872655 in a Rajagopal model), a coordinate held at its limit (a
        Rajagopal knee at 0) drifts by ~1e-5 rad at every assembly whatever coordinate was set,
        and each assembly is ~10 times slower.

    Returns
    -------
    (model, state)
        The ``opensim.Model`` and its default ``opensim.State``. :func:`clamped_in_file` tells
        which coordinates the file clamps.
    """
    osim = import_opensim()
    p = Path(path)
    if not p.is_file():
        raise DataError("model file not found", p)
    try:
        model = osim.Model(str(p))
        cs = model.getCoordinateSet()
        model.nmbc_clamped = {
            cs.get(i).getName(): bool(cs.get(i).getDefaultClamped()) for i in range(cs.getSize())
        }
        if unclamp:
            for i in range(cs.getSize()):
                cs.get(i).setDefaultClamped(False)
        state = model.initSystem()
    except Exception as exc:  # OpenSim raises its own RuntimeError subclasses
        raise DataError(f"OpenSim could not load the model: {exc}", p) from None
    return model, state


def clamped_in_file(model: Any, coordinate: str) -> bool:
    """Whether the model file clamps a coordinate (also after ``load_model(unclamp=True)``)."""
    flags = getattr(model, "nmbc_clamped", None)
    if flags is None:
        return bool(model.getCoordinateSet().get(coordinate).getDefaultClamped())
    return bool(flags.get(coordinate, False))


@dataclass(frozen=True)
class CoordinateInfo:
    """One generalised coordinate of a model (ranges in rad, or m for translations)."""

    name: str
    joint: str
    motion_type: str  # "rotational", "translational" or "coupled"
    range_min: float
    range_max: float
    default_value: float
    locked: bool
    dependent: bool


@dataclass(frozen=True)
class MuscleInfo:
    """One muscle with its published parameters and the coordinates it crosses."""

    name: str
    kind: str
    max_isometric_force: float
    optimal_fiber_length: float
    tendon_slack_length: float
    pennation_angle_at_optimal: float
    coordinates: tuple[str, ...]


@dataclass(frozen=True)
class ModelInfo:
    """What ``nmbc inspect MODEL.osim`` reports."""

    name: str
    path: str
    coordinates: tuple[CoordinateInfo, ...]
    muscles: tuple[MuscleInfo, ...]


def motion_type(coord: Any) -> str:
    """``"rotational"``, ``"translational"``, ``"coupled"`` (or ``"unknown"``) of a coordinate."""
    mt = coord.getMotionType()
    return {1: "rotational", 2: "translational", 3: "coupled"}.get(int(mt), "unknown")


def free_coordinates(model: Any, state: Any) -> list[Any]:
    """Coordinate handles that are neither locked nor dependent, in model order."""
    out = []
    cs = model.getCoordinateSet()
    for i in range(cs.getSize()):
        c = cs.get(i)
        if c.getLocked(state) or c.isDependent(state):
            continue
        out.append(c)
    return out


def free_coordinate_names(model: Any, state: Any) -> tuple[str, ...]:
    """Coordinates that are neither locked nor dependent (set by constraints), in model order."""
    return tuple(c.getName() for c in free_coordinates(model, state))


def muscle_parameters(
    path: str | PathLike[str], muscles: list[str]
) -> tuple[str, str, dict[str, dict[str, float]]]:
    """Published parameters of some muscles, read without building the multibody system.

    Returns
    -------
    (model name, SHA-256 of the file, {muscle: {max_isometric_force (N),
    optimal_fiber_length (m), tendon_slack_length (m), pennation_angle (rad)}})

    Raises
    ------
    ConfigError
        A muscle that is not in the model (all of them named).
    """
    osim = import_opensim()
    p = Path(path)
    if not p.is_file():
        raise DataError("model file not found", p)
    try:
        model = osim.Model(str(p))
    except Exception as exc:
        raise DataError(f"OpenSim could not load the model: {exc}", p) from None
    fs = model.getForceSet()
    handles = {}
    for m in muscles:
        h = osim.Muscle.safeDownCast(fs.get(m)) if fs.contains(m) else None
        if h is not None:
            handles[m] = h
    unknown = [m for m in muscles if m not in handles]
    if unknown:
        raise ConfigError(f"--muscles: {', '.join(unknown)} not in model '{model.getName()}'")
    out = {
        m: {
            "max_isometric_force": float(h.getMaxIsometricForce()),
            "optimal_fiber_length": float(h.getOptimalFiberLength()),
            "tendon_slack_length": float(h.getTendonSlackLength()),
            "pennation_angle": float(h.getPennationAngleAtOptimalFiberLength()),
        }
        for m, h in handles.items()
    }
    sha = hashlib.sha256(p.read_bytes()).hexdigest()
    return str(model.getName()), sha, out


def describe_model(path: str | PathLike[str], progress: ProgressFn | None = None) -> ModelInfo:
    """Coordinates with their ranges and muscles with the coordinates they cross.

    ``progress(stage, done, total)`` is called while the crossings are found (OpenSim poses).
    """
    from nmbc.io.osim.paths import crossed_coordinates

    report = progress or _no_progress
    report("loading the model", 0, 1)
    model, state = load_model(path, unclamp=True)
    report("loading the model", 1, 1)
    coords = []
    cs = model.getCoordinateSet()
    for i in range(cs.getSize()):
        c = cs.get(i)
        coords.append(
            CoordinateInfo(
                name=c.getName(),
                joint=c.getJoint().getName(),
                motion_type=motion_type(c),
                range_min=float(c.getRangeMin()),
                range_max=float(c.getRangeMax()),
                default_value=float(c.getDefaultValue()),
                locked=bool(c.getLocked(state)),
                dependent=bool(c.isDependent(state)),
            )
        )
    crossings = crossed_coordinates(model, state, progress=progress)
    muscles = []
    for m in model.getMuscles():
        muscles.append(
            MuscleInfo(
                name=m.getName(),
                kind=m.getConcreteClassName(),
                max_isometric_force=float(m.getMaxIsometricForce()),
                optimal_fiber_length=float(m.getOptimalFiberLength()),
                tendon_slack_length=float(m.getTendonSlackLength()),
                pennation_angle_at_optimal=float(m.getPennationAngleAtOptimalFiberLength()),
                coordinates=crossings[m.getName()],
            )
        )
    return ModelInfo(model.getName(), str(path), tuple(coords), tuple(muscles))


def degrees(x: float) -> float:
    """Radians to degrees, for display only."""
    return math.degrees(x)
