"""Compare a geometry with OpenSim at random poses or a trial's poses (``opensim`` extra).

The random poses are drawn uniformly inside the fitted ranges (or a sub-range), independently
per coordinate, from a seeded generator, so they are not the fitting grid. A trial's poses are
its frames (``ik.sto``), the geometry's coordinates taken from it. Other coordinates are held
where the fit held them. OpenSim's values (:mod:`nmbc.geometry.reference`) are
``Muscle.getLength``, the **geometric** moment arm −dL/dq (central differences of OpenSim's
lengths on assembled poses: what the spline represents) and the **effective** moment arm
``Muscle.computeMomentArm``; the geometric one for every muscle and every coordinate of the
geometry (a muscle's moment arm about a coordinate it does not cross must be 0, which the
spline returns), the effective one where the muscle's spline has an axis. Both
errors are reported, with OpenSim's own effective − geometric difference, so that a large
effective error the geometric one does not show is recognised as OpenSim's (constraints, moving
points: opensim-core #3805, #344), not the spline's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.errors import ConfigError, DataError
from nmbc.geometry.geometry import Geometry

__all__ = ["CheckReport", "CoordinateCheck", "MuscleCheck", "check_geometry", "random_poses"]

Progress = Callable[[str, int, int], None]


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


def _stats(e: np.ndarray) -> tuple[float, float]:
    e = e[np.isfinite(e)]
    if e.size == 0:
        return math.nan, math.nan
    return float(e.max()), float(np.sqrt(np.mean(e**2)))


@dataclass(frozen=True)
class CoordinateCheck:
    """Moment-arm errors of one muscle about one coordinate (mm)."""

    max_geometric_error_mm: float
    rms_geometric_error_mm: float
    max_effective_error_mm: float
    rms_effective_error_mm: float
    max_effective_minus_geometric_mm: float

    def to_dict(self) -> dict[str, float]:
        return {
            "max_geometric_error_mm": self.max_geometric_error_mm,
            "rms_geometric_error_mm": self.rms_geometric_error_mm,
            "max_effective_error_mm": self.max_effective_error_mm,
            "rms_effective_error_mm": self.rms_effective_error_mm,
            "max_effective_minus_geometric_mm": self.max_effective_minus_geometric_mm,
        }


@dataclass(frozen=True)
class MuscleCheck:
    """Errors of one muscle against OpenSim (mm).

    ``max/rms_moment_arm_error_mm`` are against the geometric moment arm (the spline's own
    error; the max over every coordinate, the RMS over the poses and the coordinates the
    muscle's spline depends on); ``max/rms_effective_moment_arm_error_mm`` against
    ``computeMomentArm`` (the coordinates the spline depends on).
    """

    max_length_error_mm: float
    rms_length_error_mm: float
    max_moment_arm_error_mm: float
    rms_moment_arm_error_mm: float
    worst_moment_arm_coordinate: str
    worst_pose: dict[str, float]
    max_effective_moment_arm_error_mm: float
    rms_effective_moment_arm_error_mm: float
    per_coordinate: dict[str, CoordinateCheck] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "max_length_error_mm": self.max_length_error_mm,
            "rms_length_error_mm": self.rms_length_error_mm,
            "max_moment_arm_error_mm": self.max_moment_arm_error_mm,
            "rms_moment_arm_error_mm": self.rms_moment_arm_error_mm,
            "worst_moment_arm_coordinate": self.worst_moment_arm_coordinate,
            "worst_pose_deg": self.worst_pose,
            "max_effective_moment_arm_error_mm": self.max_effective_moment_arm_error_mm,
            "rms_effective_moment_arm_error_mm": self.rms_effective_moment_arm_error_mm,
            "per_coordinate": {c: v.to_dict() for c, v in self.per_coordinate.items()},
        }


@dataclass(frozen=True)
class CheckReport:
    """Result of :func:`check_geometry`.

    Attributes
    ----------
    max_length_error_mm, max_moment_arm_error_mm, max_effective_moment_arm_error_mm
        Largest absolute errors over all muscles, poses (and coordinates), mm; the moment arm
        against the geometric −dL/dq, the effective one against ``computeMomentArm``.
    per_muscle
        Per-muscle details.
    n_poses, seed, ranges
        The poses used: count, generator seed, ranges (rad or m) they were drawn from.
    trial
        The same on a trial's frames (``--trial``), or None: a :class:`CheckReport` with
        ``source`` the file and ``out_of_range_frames`` the frames outside the fitted ranges
        (left out: there the spline clamps).
    """

    max_length_error_mm: float
    max_moment_arm_error_mm: float
    per_muscle: dict[str, MuscleCheck]
    n_poses: int
    seed: int
    ranges: dict[str, tuple[float, float]]
    max_effective_moment_arm_error_mm: float = math.nan
    trial: CheckReport | None = None
    source: str = "random poses"
    out_of_range_frames: int = 0

    def to_json(self) -> dict[str, Any]:
        """The report as JSON (keys documented in ``docs/geometry.md``)."""
        out: dict[str, Any] = {
            "poses": self.source,
            "n_poses": self.n_poses,
            "max_length_error_mm": self.max_length_error_mm,
            "max_moment_arm_error_mm": self.max_moment_arm_error_mm,
            "max_effective_moment_arm_error_mm": self.max_effective_moment_arm_error_mm,
            "per_muscle": {m: c.to_dict() for m, c in self.per_muscle.items()},
        }
        if self.source == "random poses":
            out["seed"] = self.seed
        else:
            out["out_of_range_frames"] = self.out_of_range_frames
        if self.trial is not None:
            out["trial"] = self.trial.to_json()
        return out


def random_poses(ranges: Mapping[str, tuple[float, float]], n_poses: int, seed: int) -> np.ndarray:
    """``(n_poses, len(ranges))`` uniform random poses inside ``ranges``."""
    rng = np.random.default_rng(seed)
    lo = np.array([r[0] for r in ranges.values()])
    hi = np.array([r[1] for r in ranges.values()])
    return lo + (hi - lo) * rng.random((n_poses, len(ranges)))


def trial_poses(geometry: Geometry, path: str | PathLike[str], step: int = 1) -> np.ndarray:
    """The geometry's coordinates from a coordinates table (``.sto``/``.mot``), every
    ``step``-th frame, in rad (m).

    Raises
    ------
    DataError
        A coordinate of the geometry is not a column of the file (naming both).
    """
    from nmbc.io.sto import read_table

    if step < 1:
        raise ConfigError(f"--trial-step must be ≥ 1, got {step}")
    t = read_table(path)
    missing = [c for c in geometry.coordinate_names if c not in t.labels]
    if missing:
        raise DataError(
            f"the geometry's coordinate(s) {', '.join(missing)} are not columns of the trial",
            path,
            column=missing[0],
        )
    q = np.column_stack([t.column(c) for c in geometry.coordinate_names])[::step]
    bad = ~np.isfinite(q)
    if bad.any():
        f, c = np.argwhere(bad)[0]
        raise DataError(
            f"non-finite value at row {f * step}", path, column=geometry.coordinate_names[c]
        )
    return q


def check_geometry(
    model_path: str | PathLike[str],
    geometry: Geometry,
    *,
    n_poses: int = 500,
    seed: int = 0,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    trial: str | PathLike[str] | None = None,
    trial_step: int = 1,
    effective: bool = True,
    unclamp: bool = True,
    progress: Progress | None = None,
) -> CheckReport:
    """Errors of the geometry's lengths and moment arms against OpenSim.

    Parameters
    ----------
    model_path
        The ``.osim`` model the geometry was fitted to.
    geometry
        The geometry to check.
    n_poses
        Number of random poses (≥ 1; use ≥ 500 for a verdict).
    seed
        Seed of the pose generator.
    ranges
        Draw poses from these sub-ranges (rad or m) instead of the full fitted ranges; each must
        lie inside the fitted range.
    trial
        Also check at the frames of this coordinates table (``ik.sto``); frames outside the
        fitted ranges are counted and left out.
    trial_step
        Use every ``trial_step``-th frame of the trial.
    effective
        Also compare with ``computeMomentArm`` (one OpenSim solve per muscle, coordinate and
        pose).
    unclamp
        Evaluate OpenSim with the coordinates unclamped (exact poses at the range limits; see
        :func:`nmbc.io.osim.load_model`).
    progress
        ``progress(stage, done, total)`` for progress bars.

    Raises
    ------
    DataError
        The model lacks a muscle or coordinate of the geometry; a trial lacks a coordinate.
    ConfigError
        A range outside the fitted range, or ``n_poses < 1``.
    """
    from nmbc.geometry.reference import difference_steps, opensim_reference
    from nmbc.io.osim import PoseSetter, load_model

    report = progress or _no_progress
    if n_poses < 1:
        raise ConfigError(f"--poses must be ≥ 1, got {n_poses}")
    fitted = geometry.ranges
    use = dict(fitted)
    for c, (lo, hi) in (ranges or {}).items():
        if c not in fitted:
            raise ConfigError(f"--range: '{c}' is not a coordinate of the geometry")
        flo, fhi = fitted[c]
        if lo < flo - 1e-12 or hi > fhi + 1e-12 or not lo < hi:
            raise ConfigError(
                f"--range for '{c}' [{lo:.6g}, {hi:.6g}] must lie inside the fitted range "
                f"[{flo:.6g}, {fhi:.6g}]"
            )
        use[c] = (lo, hi)
    q_trial = trial_poses(geometry, trial, trial_step) if trial is not None else None
    path = Path(model_path)
    report("loading the model", 0, 1)
    model, state = load_model(path, unclamp=unclamp)
    report("loading the model", 1, 1)
    mset = model.getMuscles()
    cs = model.getCoordinateSet()
    for m in geometry.muscle_names:
        if not mset.contains(m):
            raise DataError(f"muscle '{m}' of the geometry is not in the model", path)
    for c in (*geometry.coordinate_names, *geometry.held_coordinates):
        if not cs.contains(c):
            raise DataError(f"coordinate '{c}' of the geometry is not in the model", path)

    names = geometry.coordinate_names
    setter = PoseSetter(model, state, list(names), geometry.held_coordinates)
    handles = [mset.get(m) for m in geometry.muscle_names]
    kinds = [c.motion_type for c in geometry.coordinates]
    franges = [fitted[c] for c in names]
    steps = difference_steps(franges, kinds)
    cindex = {c: j for j, c in enumerate(names)}
    breaks = {
        (k, cindex[a.coordinate]): list(a.interior_breaks)
        for k, s in enumerate(geometry.splines)
        for a in s.axes
    }
    # computeMomentArm only where the spline has an axis (elsewhere the geometric difference
    # already shows a moment arm the spline lacks): a solve per pair is the check's main cost.
    crossed = np.zeros((len(handles), len(names)), dtype=bool)
    for k, j in breaks:
        crossed[k, j] = True

    def one(q: np.ndarray, stage: str, source: str, out_of_range: int) -> CheckReport:
        report(stage, 0, len(q))
        ref = opensim_reference(
            setter, handles, q, franges, steps, breaks, effective=effective,
            effective_pairs=crossed, progress=lambda i, t: report(stage, i, t),
        )  # fmt: skip
        if not np.all(np.isfinite(ref.lengths)) or (
            ref.effective is not None and not np.all(np.isfinite(ref.effective[:, crossed]))
        ):
            raise DataError("OpenSim returned non-finite lengths or moment arms", path)
        return _report(geometry, q, ref, use, n_poses=len(q), seed=seed, source=source,
                       out_of_range=out_of_range)  # fmt: skip

    q = random_poses(use, n_poses, seed)
    result = one(q, "checking at random poses", "random poses", 0)
    if q_trial is not None:
        lo = np.array([fitted[c][0] for c in names])
        hi = np.array([fitted[c][1] for c in names])
        inside = np.all((q_trial >= lo) & (q_trial <= hi), axis=1)
        if not inside.any():
            raise DataError("no frame of the trial lies inside the geometry's fitted ranges", trial)
        tr = one(q_trial[inside], "checking at the trial's poses", str(trial),
                 int((~inside).sum()))  # fmt: skip
        result = replace(result, trial=tr)
    return result


def _report(
    geometry: Geometry,
    q: np.ndarray,
    ref: Any,
    ranges: Mapping[str, tuple[float, float]],
    *,
    n_poses: int,
    seed: int,
    source: str,
    out_of_range: int,
) -> CheckReport:
    out = geometry.evaluate(q)
    names = geometry.coordinate_names
    dl = np.abs(out.lengths - ref.lengths) * 1e3
    dr = np.abs(out.moment_arms - ref.geometric) * 1e3
    de = np.abs(out.moment_arms - ref.effective) * 1e3 if ref.effective is not None else None
    diff = np.abs(ref.effective - ref.geometric) * 1e3 if ref.effective is not None else None
    rotational = {c.name: c.motion_type == "rotational" for c in geometry.coordinates}

    def pose_deg(i: int) -> dict[str, float]:
        return {
            c: round(math.degrees(q[i, j]) if rotational[c] else q[i, j], 4)
            for j, c in enumerate(names)
        }

    per: dict[str, MuscleCheck] = {}
    for k, m in enumerate(geometry.muscle_names):
        flat = np.where(np.isfinite(dr[:, k, :]), dr[:, k, :], -1.0)
        i_w, j_w = np.unravel_index(int(np.argmax(flat)), flat.shape)
        coords = {}
        for j, c in enumerate(names):
            g_max, g_rms = _stats(dr[:, k, j])
            e_max, e_rms = _stats(de[:, k, j]) if de is not None else (math.nan, math.nan)
            d_max = _stats(diff[:, k, j])[0] if diff is not None else math.nan
            coords[c] = CoordinateCheck(g_max, g_rms, e_max, e_rms, d_max)
        lmax, lrms = _stats(dl[:, k])
        # Max over every coordinate (OpenSim may see a moment arm the spline lacks); RMS over
        # the coordinates the muscle's spline depends on (zeros elsewhere would dilute it).
        own = [names.index(c) for c in geometry.splines[k].coordinates]
        gmax = _stats(dr[:, k, :].ravel())[0]
        grms = _stats(dr[:, k, own].ravel())[1]
        emax, erms = _stats(de[:, k, own].ravel()) if de is not None else (math.nan, math.nan)
        per[m] = MuscleCheck(
            max_length_error_mm=lmax,
            rms_length_error_mm=lrms,
            max_moment_arm_error_mm=gmax,
            rms_moment_arm_error_mm=grms,
            worst_moment_arm_coordinate=names[j_w],
            worst_pose=pose_deg(int(i_w)),
            max_effective_moment_arm_error_mm=emax,
            rms_effective_moment_arm_error_mm=erms,
            per_coordinate=coords,
        )
    return CheckReport(
        max_length_error_mm=_stats(dl.ravel())[0],
        max_moment_arm_error_mm=_stats(dr.ravel())[0],
        per_muscle=per,
        n_poses=n_poses,
        seed=seed,
        ranges=dict(ranges),
        max_effective_moment_arm_error_mm=_stats(de.ravel())[0] if de is not None else math.nan,
        source=source,
        out_of_range_frames=out_of_range,
    )
