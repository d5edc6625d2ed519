"""The geometry file: JSON validated by pydantic (format documented in ``docs/geometry.md``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = [
    "FORMAT",
    "SCHEMA_VERSION",
    "AxisFile",
    "CoordinateFile",
    "GeometryFile",
    "ModelFile",
    "MuscleFile",
]

FORMAT = "nmbc-geometry"
SCHEMA_VERSION = 1


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ModelFile(_Strict):
    """The OpenSim model the splines were fitted to."""

    name: str
    file: str = Field(description="file name of the .osim model")
    sha256: str | None = Field(default=None, description="SHA-256 of the .osim file")
    opensim_version: str | None = None


class CoordinateFile(_Strict):
    """One fitted coordinate with its range (rad, or m for translations)."""

    name: str
    motion_type: Literal["rotational", "translational", "coupled"] = "rotational"
    range: tuple[float, float]
    nodes: int = Field(ge=1, description="intervals requested over the whole range")

    @field_validator("range")
    @classmethod
    def _increasing(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not v[0] < v[1]:
            raise ValueError(f"range must be [min, max] with min < max, got {list(v)}")
        return v


class AxisFile(_Strict):
    """One axis of a muscle's spline."""

    coordinate: str
    breaks: list[float] = Field(
        min_length=2, description="range ends and breakpoints, increasing (rad or m)"
    )
    intervals: list[int] = Field(min_length=1, description="uniform intervals per segment")
    break_reasons: list[str] = Field(
        default_factory=list, description="why each interior breakpoint is there"
    )

    @model_validator(mode="after")
    def _consistent(self) -> AxisFile:
        b = self.breaks
        if any(not (b[i] < b[i + 1]) for i in range(len(b) - 1)):
            raise ValueError(f"breaks must increase strictly, got {b}")
        if len(self.intervals) != len(b) - 1:
            raise ValueError(
                f"{len(b) - 1} segments need {len(b) - 1} interval counts, got {self.intervals}"
            )
        if any(n < 1 for n in self.intervals):
            raise ValueError(f"interval counts must be ≥ 1, got {self.intervals}")
        if self.break_reasons and len(self.break_reasons) != len(b) - 2:
            raise ValueError(
                f"{len(b) - 2} interior breakpoints but {len(self.break_reasons)} reasons"
            )
        return self

    @property
    def n_coefficients(self) -> int:
        return sum(n + 3 for n in self.intervals)


class MuscleFile(_Strict):
    """One muscle: its axes and the flattened (C order) coefficient array (m)."""

    name: str
    axes: list[AxisFile] = Field(min_length=1, max_length=8)
    shape: list[int]
    coefficients: list[float]
    fit_max_error_m: float | None = Field(
        default=None, description="largest |spline − OpenSim| over the fitting samples"
    )
    fit_rms_error_m: float | None = None
    validation_max_length_error_m: float | None = Field(
        default=None, description="largest |spline − OpenSim| length error on held-out poses"
    )
    validation_max_moment_arm_error_m: float | None = Field(
        default=None,
        description="largest |spline − (−dL/dq by OpenSim lengths)| on held-out poses",
    )
    validation_worst_coordinate: str | None = None
    tolerance_met: bool | None = Field(
        default=None, description="the held-out errors are within the fit's tolerance"
    )

    @model_validator(mode="after")
    def _consistent(self) -> MuscleFile:
        expect = [a.n_coefficients for a in self.axes]
        if self.shape != expect:
            raise ValueError(f"shape {self.shape} does not match the axes, which need {expect}")
        n = 1
        for k in expect:
            n *= k
        if len(self.coefficients) != n:
            raise ValueError(f"{len(self.coefficients)} coefficients, shape {expect} needs {n}")
        names = [a.coordinate for a in self.axes]
        if len(set(names)) != len(names):
            raise ValueError(f"an axis is repeated: {names}")
        return self


class GeometryFile(_Strict):
    """Top level of a geometry file."""

    format: Literal["nmbc-geometry"] = FORMAT
    schema_version: Literal[1] = SCHEMA_VERSION
    source: str = Field(description="where the splines come from, in words")
    model: ModelFile
    provenance: dict[str, str] = Field(default_factory=dict)
    units: dict[str, str] = Field(
        default_factory=lambda: {
            "length": "m",
            "moment_arm": "m",
            "rotational": "rad",
            "translational": "m",
        }
    )
    coordinates: list[CoordinateFile] = Field(min_length=1)
    held_coordinates: dict[str, float] = Field(
        default_factory=dict, description="other free coordinates, held at these values"
    )
    fit: dict[str, float | int | str] = Field(default_factory=dict)
    muscles: list[MuscleFile] = Field(min_length=1)

    @model_validator(mode="after")
    def _consistent(self) -> GeometryFile:
        coords = {c.name: c for c in self.coordinates}
        if len(coords) != len(self.coordinates):
            raise ValueError("a coordinate is listed twice")
        seen = set()
        for m in self.muscles:
            if m.name in seen:
                raise ValueError(f"muscle '{m.name}' is listed twice")
            seen.add(m.name)
            for a in m.axes:
                c = coords.get(a.coordinate)
                if c is None:
                    raise ValueError(
                        f"muscle '{m.name}' uses coordinate '{a.coordinate}', which is not in "
                        "'coordinates'"
                    )
                if a.breaks[0] != c.range[0] or a.breaks[-1] != c.range[1]:
                    raise ValueError(
                        f"muscle '{m.name}', axis '{a.coordinate}': breaks span "
                        f"[{a.breaks[0]}, {a.breaks[-1]}] but the coordinate's range is "
                        f"{list(c.range)}"
                    )
        overlap = set(self.held_coordinates) & set(coords)
        if overlap:
            raise ValueError(f"coordinates both fitted and held: {sorted(overlap)}")
        return self
