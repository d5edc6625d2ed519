"""Muscle-tendon lengths and moment arms from fitted B-splines (no OpenSim needed)."""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from pydantic import ValidationError

from nmbc.errors import DataError
from nmbc.geometry import _kernels
from nmbc.geometry.file import (
    AxisFile,
    CoordinateFile,
    GeometryFile,
    ModelFile,
    MuscleFile,
)
from nmbc.geometry.spline import MuscleSpline, SplineAxis

__all__ = [
    "MAX_COORDINATES",
    "CoordinateRange",
    "Geometry",
    "GeometryOutput",
    "MuscleValidation",
    "PackedGeometry",
]

log = logging.getLogger(__name__)

#: The most coordinates one muscle's spline may cross: an evaluation sums 4^D coefficients.
MAX_COORDINATES = 8


class PackedGeometry(NamedTuple):
    """Plain arrays for :func:`nmbc.geometry._kernels.evaluate_pose` (layout in that module)."""

    muscles: np.ndarray
    axes: np.ndarray
    seg_f: np.ndarray
    seg_i: np.ndarray
    coefs: np.ndarray


@dataclass(frozen=True)
class CoordinateRange:
    """A fitted coordinate: name, motion type, range (rad or m) and requested node count."""

    name: str
    lo: float
    hi: float
    motion_type: str = "rotational"
    nodes: int = 1


@dataclass(frozen=True)
class GeometryOutput:
    """Lengths and moment arms for a block of frames.

    Attributes
    ----------
    lengths
        ``(n_frames, n_muscles)`` muscle-tendon lengths, m.
    moment_arms
        ``(n_frames, n_muscles, n_coords)`` moment arms ``r = −∂L/∂q``, m (m/m = 1 for a
        translational coordinate); 0 where a muscle does not cross the coordinate.
    out_of_range
        ``(n_frames, n_muscles)``: a crossed coordinate was outside the fitted range and was
        clamped to it for this muscle.
    muscle_names, coordinate_names
        Axis labels.
    """

    lengths: np.ndarray
    moment_arms: np.ndarray
    out_of_range: np.ndarray
    muscle_names: tuple[str, ...]
    coordinate_names: tuple[str, ...]

    def moment_arm(self, muscle: str, coordinate: str) -> np.ndarray:
        """``(n_frames,)`` moment arm of one muscle about one coordinate, m."""
        return self.moment_arms[
            :, self.muscle_names.index(muscle), self.coordinate_names.index(coordinate)
        ]

    def length(self, muscle: str) -> np.ndarray:
        """``(n_frames,)`` length of one muscle, m."""
        return self.lengths[:, self.muscle_names.index(muscle)]


@dataclass(frozen=True)
class MuscleValidation:
    """A fitted muscle's errors against OpenSim on held-out poses (m).

    ``max_moment_arm_error`` is against the geometric moment arm −dL/dq (central differences of
    OpenSim's lengths), the quantity the spline represents; ``worst_coordinate`` is where it
    is largest; ``tolerance_met`` says whether the fit reached its tolerance (None: fitted
    without one).
    """

    max_length_error: float
    max_moment_arm_error: float
    worst_coordinate: str
    tolerance_met: bool | None


def _pydantic_message(exc: ValidationError) -> str:
    parts = []
    for e in exc.errors()[:5]:
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        parts.append(f"{loc}: {e['msg']}")
    more = "" if exc.error_count() <= 5 else f" (and {exc.error_count() - 5} more)"
    return "; ".join(parts) + more


@dataclass(frozen=True)
class Geometry:
    """Tensor-product cubic B-splines of muscle-tendon length, one per muscle.

    Build one with :func:`nmbc.geometry.fit_geometry` (needs OpenSim) or :meth:`load` a file.

    Attributes
    ----------
    splines
        One :class:`~nmbc.geometry.spline.MuscleSpline` per muscle.
    coordinates
        The fitted coordinates, in the order of ``q``'s columns.
    model
        The model the splines were fitted to (name, file, hash).
    source
        Where the splines come from, in words (kept in the file).
    held_coordinates
        The other free coordinates of the model and the values they were held at (rad or m).
    provenance, fit_info
        How the file was made (tool, versions, command) and fit settings and residuals.
    fit_errors
        Per muscle (max, rms) residual over the fitting samples, m.
    validation
        Per muscle errors on held-out poses (:class:`MuscleValidation`), when fitted by nmbc.
    """

    splines: tuple[MuscleSpline, ...]
    coordinates: tuple[CoordinateRange, ...]
    model: ModelFile
    source: str = ""
    held_coordinates: dict[str, float] = field(default_factory=dict)
    provenance: dict[str, str] = field(default_factory=dict)
    fit_info: dict[str, Any] = field(default_factory=dict)
    fit_errors: dict[str, tuple[float, float]] = field(default_factory=dict)
    validation: dict[str, MuscleValidation] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = self.coordinate_names
        ranges = {c.name: (c.lo, c.hi) for c in self.coordinates}
        for s in self.splines:
            for a in s.axes:
                if a.coordinate not in ranges:
                    raise DataError(
                        f"muscle '{s.name}' uses coordinate '{a.coordinate}', not one of "
                        f"{', '.join(names)}"
                    )
                if (a.lo, a.hi) != ranges[a.coordinate]:
                    raise DataError(
                        f"muscle '{s.name}', axis '{a.coordinate}' spans [{a.lo}, {a.hi}], the "
                        f"coordinate's range is {list(ranges[a.coordinate])}"
                    )
        object.__setattr__(self, "_packed", self._pack())

    # -- names ------------------------------------------------------------------------------
    @property
    def muscle_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.splines)

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """The union of the muscles' coordinates, in a fixed order (the columns of ``q``)."""
        return tuple(c.name for c in self.coordinates)

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        """Fitted range of each coordinate (rad or m)."""
        return {c.name: (c.lo, c.hi) for c in self.coordinates}

    def crossed(self, muscle: str) -> tuple[str, ...]:
        """Coordinates a muscle's spline depends on."""
        return self.spline(muscle).coordinates

    def spline(self, muscle: str) -> MuscleSpline:
        for s in self.splines:
            if s.name == muscle:
                return s
        raise DataError(
            f"muscle '{muscle}' is not in this geometry ({', '.join(self.muscle_names)})"
        )

    def subset(self, muscles: Sequence[str]) -> Geometry:
        """A geometry with only the given muscles (coordinates reduced to those they cross)."""
        splines = tuple(self.spline(m) for m in muscles)
        used = {a.coordinate for s in splines for a in s.axes}
        coords = tuple(c for c in self.coordinates if c.name in used)
        held = dict(self.held_coordinates)
        return Geometry(
            splines,
            coords,
            self.model,
            self.source,
            held,
            dict(self.provenance),
            dict(self.fit_info),
            {m: self.fit_errors[m] for m in muscles if m in self.fit_errors},
            {m: self.validation[m] for m in muscles if m in self.validation},
        )

    # -- kernels ----------------------------------------------------------------------------
    def _pack(self) -> PackedGeometry:
        cindex = {n: i for i, n in enumerate(self.coordinate_names)}
        muscles, axes, seg_f, seg_i, coefs = [], [], [], [], []
        c_off = 0
        for s in self.splines:
            if len(s.axes) > MAX_COORDINATES:
                raise DataError(f"muscle '{s.name}': at most {MAX_COORDINATES} coordinates")
            muscles.append((len(axes), len(s.axes), c_off))
            shape = s.coefficients.shape
            strides = [int(np.prod(shape[d + 1 :])) for d in range(len(shape))]
            for d, a in enumerate(s.axes):
                offs = a.segment_offsets()
                axes.append(
                    (cindex[a.coordinate], len(seg_f), a.n_segments, a.n_coefficients, strides[d])
                )
                for p in range(a.n_segments):
                    seg_f.append((a.breaks[p], a.breaks[p + 1], a.segment_width(p)))
                    seg_i.append((a.intervals[p], offs[p]))
            flat = np.ascontiguousarray(s.coefficients, dtype=np.float64).ravel()
            coefs.append(flat)
            c_off += flat.size
        return PackedGeometry(
            np.asarray(muscles, dtype=np.int64).reshape(-1, 3),
            np.asarray(axes, dtype=np.int64).reshape(-1, 5),
            np.asarray(seg_f, dtype=np.float64).reshape(-1, 3),
            np.asarray(seg_i, dtype=np.int64).reshape(-1, 2),
            np.concatenate(coefs).astype(np.float64),
        )

    def packed(self) -> PackedGeometry:
        """Arrays for :func:`~nmbc.geometry._kernels.evaluate_pose` (read-only copies).

        ``evaluate_pose(q, *geo.packed(), lengths_out, moment_arms_out)`` with ``q`` of shape
        ``(n_coords,)``, ``lengths_out`` ``(n_muscles,)`` and ``moment_arms_out``
        ``(n_muscles, n_coords)``, all float64.
        """
        p: PackedGeometry = self._packed  # type: ignore[attr-defined]
        out = PackedGeometry(*(a.copy() for a in p))
        for a in out:
            a.setflags(write=False)
        return out

    # -- evaluation -------------------------------------------------------------------------
    def evaluate(self, q: np.ndarray) -> GeometryOutput:
        """Lengths and moment arms for many poses.

        Parameters
        ----------
        q
            ``(n_frames, n_coords)`` (or ``(n_coords,)`` for one pose) in
            :attr:`coordinate_names` order; rad (m for translations).

        Returns
        -------
        GeometryOutput
            Coordinates outside the fitted range are clamped to it and flagged in
            ``out_of_range`` (a warning is logged with the count).

        Raises
        ------
        DataError
            Wrong shape, or a NaN/inf value (naming the coordinate and frame).
        """
        arr = np.asarray(q, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None, :]
        n_c = len(self.coordinates)
        if arr.ndim != 2 or arr.shape[1] != n_c:
            raise DataError(
                f"q must have shape (n_frames, {n_c}) for coordinates "
                f"{', '.join(self.coordinate_names)}; got {np.shape(q)}"
            )
        bad = ~np.isfinite(arr)
        if bad.any():
            f, c = np.argwhere(bad)[0]
            raise DataError(
                f"non-finite joint angle {arr[f, c]} at frame {f} "
                f"({int(bad.sum())} non-finite values in all)",
                column=self.coordinate_names[c],
            )
        arr = np.ascontiguousarray(arr)
        n = arr.shape[0]
        m = len(self.splines)
        lengths = np.empty((n, m))
        arms = np.empty((n, m, n_c))
        oor = np.empty((n, m), dtype=np.bool_)
        p: PackedGeometry = self._packed  # type: ignore[attr-defined]
        n_out = _kernels._evaluate_frames(arr, *p, lengths, arms, oor)
        if n_out:
            frames = int(oor.any(axis=1).sum())
            log.warning(
                "%d of %d frames have a coordinate outside the fitted range: clamped to it",
                frames,
                n,
            )
        return GeometryOutput(lengths, arms, oor, self.muscle_names, self.coordinate_names)

    def evaluate_signals(self, angles: Any) -> GeometryOutput:
        """Evaluate from a trial's angle :class:`~nmbc.io.trial.Signals` (columns by name).

        Raises
        ------
        DataError
            If a coordinate of the geometry is missing from the signals (naming it and the file).
        """
        names = getattr(angles, "names", None)
        if names is None:
            raise DataError("evaluate_signals needs angle Signals (names and values)")
        missing = [c for c in self.coordinate_names if c not in names]
        if missing:
            raise DataError(
                f"the geometry needs coordinate(s) {', '.join(missing)} but the angles hold "
                f"{', '.join(names)}",
                getattr(angles, "source", None) or None,
                column=missing[0],
            )
        return self.evaluate(angles.select(self.coordinate_names))

    def evaluate_trial(self, trial: Any) -> GeometryOutput:
        """Evaluate on a :class:`~nmbc.io.trial.Trial`'s joint angles."""
        return self.evaluate_signals(trial.angles)

    # -- files ------------------------------------------------------------------------------
    def to_file(self) -> GeometryFile:
        """The validated file model."""
        muscles = []
        for s in self.splines:
            err = self.fit_errors.get(s.name)
            val = self.validation.get(s.name)
            muscles.append(
                MuscleFile(
                    name=s.name,
                    axes=[
                        AxisFile(
                            coordinate=a.coordinate,
                            breaks=[float(b) for b in a.breaks],
                            intervals=[int(n) for n in a.intervals],
                            break_reasons=list(a.reasons),
                        )
                        for a in s.axes
                    ],
                    shape=list(s.coefficients.shape),
                    coefficients=[float(v) for v in s.coefficients.ravel()],
                    fit_max_error_m=None if err is None else float(err[0]),
                    fit_rms_error_m=None if err is None else float(err[1]),
                    validation_max_length_error_m=None if val is None else val.max_length_error,
                    validation_max_moment_arm_error_m=None
                    if val is None
                    else val.max_moment_arm_error,
                    validation_worst_coordinate=None if val is None else val.worst_coordinate,
                    tolerance_met=None if val is None else val.tolerance_met,
                )
            )
        return GeometryFile(
            source=self.source,
            model=self.model,
            provenance=dict(self.provenance),
            coordinates=[
                CoordinateFile(
                    name=c.name, motion_type=c.motion_type, range=(c.lo, c.hi), nodes=c.nodes
                )
                for c in self.coordinates
            ],
            held_coordinates=dict(self.held_coordinates),
            fit=dict(self.fit_info),
            muscles=muscles,
        )

    def save(self, path: str | PathLike[str]) -> Path:
        """Write the geometry file (JSON, format in ``docs/geometry.md``)."""
        p = Path(path)
        data = self.to_file().model_dump(mode="json")
        text = _dump_compact(data)
        try:
            p.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise DataError(f"cannot write geometry file: {exc.strerror}", p) from None
        return p

    @classmethod
    def from_file(cls, doc: GeometryFile) -> Geometry:
        """Build from a validated file model."""
        splines = []
        errors = {}
        validation = {}
        for m in doc.muscles:
            axes = tuple(
                SplineAxis(
                    a.coordinate, tuple(a.breaks), tuple(a.intervals), tuple(a.break_reasons)
                )
                for a in m.axes
            )
            coef = np.asarray(m.coefficients, dtype=np.float64).reshape(m.shape)
            if not np.all(np.isfinite(coef)):
                raise DataError(f"muscle '{m.name}': non-finite spline coefficients")
            splines.append(MuscleSpline(m.name, axes, coef))
            if m.fit_max_error_m is not None:
                errors[m.name] = (m.fit_max_error_m, m.fit_rms_error_m or float("nan"))
            if m.validation_max_length_error_m is not None:
                validation[m.name] = MuscleValidation(
                    m.validation_max_length_error_m,
                    m.validation_max_moment_arm_error_m
                    if m.validation_max_moment_arm_error_m is not None
                    else float("nan"),
                    m.validation_worst_coordinate or "",
                    m.tolerance_met,
                )
        coords = tuple(
            CoordinateRange(c.name, c.range[0], c.range[1], c.motion_type, c.nodes)
            for c in doc.coordinates
        )
        return cls(
            tuple(splines),
            coords,
            doc.model,
            doc.source,
            dict(doc.held_coordinates),
            dict(doc.provenance),
            dict(doc.fit),
            errors,
            validation,
        )

    @classmethod
    def load(cls, path: str | PathLike[str]) -> Geometry:
        """Read and validate a geometry file.

        Raises
        ------
        DataError
            Missing file, invalid JSON, or a field that fails validation (its path is named).
        """
        p = Path(path)
        if not p.is_file():
            raise DataError("geometry file not found", p)
        try:
            raw = json.loads(p.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DataError(f"not a JSON geometry file: {exc}", p) from None
        try:
            doc = GeometryFile.model_validate(raw)
        except ValidationError as exc:
            raise DataError(f"invalid geometry file: {_pydantic_message(exc)}", p) from None
        try:
            return cls.from_file(doc)
        except DataError as exc:
            raise DataError(str(exc), p) from None


def _dump_compact(data: dict) -> str:
    # Indented for people, but each coefficient list on one line so files stay small and diffs
    # readable (repr of a float round-trips exactly).
    coef_lists = []

    def strip(obj: Any) -> Any:
        if isinstance(obj, dict):
            out = {}
            for k, v in obj.items():
                if k == "coefficients" and isinstance(v, list):
                    coef_lists.append(v)
                    out[k] = f"@@COEF{len(coef_lists) - 1}@@"
                else:
                    out[k] = strip(v)
            return out
        if isinstance(obj, list):
            return [strip(v) for v in obj]
        return obj

    text = json.dumps(strip(data), indent=1, allow_nan=False)
    for i, v in enumerate(coef_lists):
        text = text.replace(f'"@@COEF{i}@@"', json.dumps(v, allow_nan=False))
    return text + "\n"
