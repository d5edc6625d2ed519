"""Fit muscle-tendon length splines to an OpenSim model, to a tolerance (``opensim`` extra).

For each muscle the coordinates it crosses are found from the model itself
(:func:`nmbc.io.osim.crossed_coordinates`), optionally restricted to a subset; every other free
coordinate is held at its default value. The muscles that cross the same coordinates are sampled
together: the model is put in each pose of a tensor grid (constraints satisfied, so coupled
coordinates follow exactly as OpenSim computes them), positions are realised and all the group's
lengths are read. Each muscle gets a least-squares tensor-product cubic B-spline on that grid
(oversampled: several samples per spline interval).

Where one of the muscle's ``ConditionalPathPoint`` s switches on or off inside the range (located
by bisection on OpenSim's own ``isActive``), the axis is split into independent segments, because
the length jumps there (gait2392's gastrocnemii: ≈ 0.36 mm at −45° knee angle) and a smooth spline
across the jump rings over the whole neighbourhood. The axis is also split at the knots of the
piecewise functions that move the muscle's ``MovingPathPoint`` s along it.

**To a tolerance** (like OpenSim's ``PolynomialPathFitter``): each spline is checked against
OpenSim on held-out random poses (lengths, and geometric moment arms −dL/dq by central
differences of OpenSim's lengths). Where it misses the tolerance, the axis with the largest
relative moment-arm error is refined where the misses are: the intervals of that segment are
halved, or, if the misses crowd into a small part of it, that part becomes a segment of its own
with half the interval width (breaks on the existing knot grid, so the refined spline space
contains the old one). This repeats until every muscle meets the tolerance, or a muscle stops
improving (a kink: two path points passing through each other, wrapping switching on), reaches
the resolution or pose budget; then that muscle, the coordinate, the pose region and the reason
are reported (:class:`ToleranceMiss`).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc import __version__
from nmbc.errors import ConfigError, DataError
from nmbc.geometry.file import ModelFile
from nmbc.geometry.geometry import MAX_COORDINATES, CoordinateRange, Geometry, MuscleValidation
from nmbc.geometry.refine import GroupFit, Progress, ToleranceMiss, no_progress
from nmbc.geometry.spline import MuscleSpline

__all__ = [
    "DEFAULT_MAX_POSES",
    "DEFAULT_MAX_REFINEMENTS",
    "DEFAULT_NODES",
    "DEFAULT_SAMPLES_PER_INTERVAL",
    "DEFAULT_TOLERANCE",
    "DEFAULT_VALIDATION_POSES",
    "FitResult",
    "ToleranceMiss",
    "fit",
    "fit_geometry",
    "parse_range",
]

log = logging.getLogger(__name__)

#: Starting spline intervals per coordinate over its range (CEINMS "nodes"; CEINMS's examples
#: use 9); refined where the tolerance needs it.
DEFAULT_NODES = 8
#: Samples of OpenSim per spline interval along each axis (least-squares oversampling).
DEFAULT_SAMPLES_PER_INTERVAL = 3
#: (length, moment arm) tolerance in m, on held-out poses (moment arm: geometric −dL/dq).
DEFAULT_TOLERANCE = (1e-4, 5e-4)
#: Held-out random poses per group of muscles sharing coordinates.
DEFAULT_VALIDATION_POSES = 500
#: Refinement rounds at most.
DEFAULT_MAX_REFINEMENTS = 16
#: Largest tensor grid (OpenSim poses) of one group.
DEFAULT_MAX_POSES = 400_000


def parse_range(text: str) -> tuple[str, float, float]:
    """Parse ``NAME=MIN:MAX`` (numbers as typed; the caller converts units).

    Raises
    ------
    ConfigError
        Naming the malformed text.
    """
    name, sep, rest = text.partition("=")
    lo_s, sep2, hi_s = rest.partition(":")
    if not sep or not sep2 or not name.strip():
        raise ConfigError(f"--range '{text}': expected NAME=MIN:MAX, e.g. knee_angle_r=-100:0")
    try:
        lo, hi = float(lo_s), float(hi_s)
    except ValueError:
        raise ConfigError(f"--range '{text}': MIN and MAX must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ConfigError(f"--range '{text}': need finite MIN < MAX")
    return name.strip(), lo, hi


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _merge_breaks(values: list[float], lo: float, hi: float, min_gap: float) -> list[float]:
    out: list[float] = []
    for v in sorted(values):
        if v - lo < min_gap or hi - v < min_gap:
            continue
        if out and v - out[-1] < min_gap:
            continue
        out.append(v)
    return out


@dataclass(frozen=True)
class FitResult:
    """A fitted geometry and the muscles that missed the tolerance (empty if none)."""

    geometry: Geometry
    misses: tuple[ToleranceMiss, ...]
    notes: tuple[str, ...] = ()


def fit_geometry(
    model_path: str | PathLike[str], muscles: Sequence[str], **kwargs: Any
) -> Geometry:
    """:func:`fit` returning only the geometry (misses are logged as warnings)."""
    res = fit(model_path, muscles, **kwargs)
    for m in res.misses:
        log.warning("%s", m.message())
    return res.geometry


def fit(
    model_path: str | PathLike[str],
    muscles: Sequence[str],
    *,
    coordinates: Sequence[str] | None = None,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    nodes: int | Mapping[str, int] = DEFAULT_NODES,
    samples_per_interval: int = DEFAULT_SAMPLES_PER_INTERVAL,
    tolerance: tuple[float, float] | None = DEFAULT_TOLERANCE,
    validation_poses: int = DEFAULT_VALIDATION_POSES,
    max_refinements: int = DEFAULT_MAX_REFINEMENTS,
    max_poses: int = DEFAULT_MAX_POSES,
    seed: int = 0,
    source: str | None = None,
    command: str | None = None,
    ranges_in_degrees: bool = False,
    split_at_switches: bool = True,
    split_at_knots: bool = True,
    unclamp: bool = True,
    progress: Progress | None = None,
) -> FitResult:
    """Fit one tensor-product cubic B-spline of muscle-tendon length per muscle, to a tolerance.

    Parameters
    ----------
    model_path
        The ``.osim`` model.
    muscles
        Muscle names (as in the model).
    coordinates
        Restrict every muscle to these coordinates (others held at their default values).
        ``None``: all free coordinates each muscle crosses.
    ranges
        Fitted range per coordinate (rad, or m for translations); default the model's range.
    ranges_in_degrees
        ``ranges`` of rotational coordinates are in degrees (the CLI's unit).
    nodes
        Starting spline intervals over each coordinate's range (one number, or per coordinate;
        key ``"*"`` of a mapping is the default for the others); a segment between breakpoints
        gets a proportional share (at least 1). ``n`` intervals give ``n + 3`` coefficients per
        segment and axis.
    samples_per_interval
        OpenSim samples per spline interval along each axis (≥ 2).
    tolerance
        ``(length, moment arm)`` in m that the held-out errors must meet (the moment arm against
        the geometric −dL/dq of OpenSim's lengths; m/m for a translational coordinate); None:
        no refinement, the spline of ``nodes`` intervals as it is (still validated).
    validation_poses
        Held-out random poses per group of muscles that share coordinates (≥ 10).
    max_refinements
        Refinement rounds at most.
    max_poses
        Largest tensor grid of OpenSim poses for one group; a refinement beyond it stops.
    seed
        Seed of the held-out poses.
    split_at_switches
        Break where a ``ConditionalPathPoint`` switches (see :func:`nmbc.io.osim.path_switches`);
        turning it off is for demonstrating what it prevents.
    split_at_knots
        Also break at the knots of the piecewise functions that move the muscle's
        ``MovingPathPoint`` s along the coordinate (see :func:`nmbc.io.osim.moving_point_knots`).
    unclamp
        Sample an in-memory copy of the model with its coordinates unclamped (see
        :func:`nmbc.io.osim.load_model`): exact poses at the range limits. With False, a range
        end OpenSim's assembler will not reach is nudged inward (and said so in ``notes``).
    source
        Where the splines come from, in words (stored in the file).
    command
        The command line that made the file (stored as provenance).
    progress
        ``progress(stage, done, total)`` for progress bars.

    Returns
    -------
    FitResult
        The geometry (per-muscle sample residuals in :attr:`Geometry.fit_errors`, held-out
        errors in :attr:`Geometry.validation`), the muscles that missed the tolerance, notes.

    Raises
    ------
    DataError
        Unknown muscle or coordinate, a muscle that crosses none of the requested coordinates,
        or a pose OpenSim cannot assemble.
    ConfigError
        Bad ``nodes``, ``ranges``, ``samples_per_interval`` or ``tolerance``.
    """
    from nmbc.io.osim import (
        clamped_in_file,
        crossed_coordinates,
        free_coordinate_names,
        import_opensim,
        load_model,
        motion_type,
        moving_point_knots,
        path_switches,
    )

    report = progress or no_progress
    t_start = time.perf_counter()
    muscles = list(dict.fromkeys(muscles))
    if not muscles:
        raise ConfigError("no muscles given")
    if samples_per_interval < 2:
        raise ConfigError(f"samples_per_interval must be ≥ 2, got {samples_per_interval}")
    if tolerance is not None and not (
        len(tolerance) == 2 and all(math.isfinite(t) and t > 0 for t in tolerance)
    ):
        raise ConfigError(f"tolerance must be two positive numbers (m), got {tolerance!r}")
    if validation_poses < 10:
        raise ConfigError(f"validation_poses must be ≥ 10, got {validation_poses}")
    osim = import_opensim()
    path = Path(model_path)
    report("loading the model", 0, 1)
    model, state = load_model(path, unclamp=unclamp)
    report("loading the model", 1, 1)
    mset = model.getMuscles()
    for m in muscles:
        if not mset.contains(m):
            raise DataError(f"muscle '{m}' is not in model '{model.getName()}'", path)
    cs = model.getCoordinateSet()
    free = free_coordinate_names(model, state)
    if coordinates is not None:
        for c in coordinates:
            if not cs.contains(c):
                raise DataError(f"coordinate '{c}' is not in model '{model.getName()}'", path)
            if c not in free:
                raise DataError(
                    f"coordinate '{c}' is locked or dependent in the model: fit the "
                    "independent coordinate that drives it",
                    path,
                )
    for c in ranges or {}:
        if not cs.contains(c):
            raise DataError(f"--range: coordinate '{c}' is not in model '{model.getName()}'", path)
    if ranges and ranges_in_degrees:
        ranges = {
            c: (math.radians(lo), math.radians(hi))
            if motion_type(cs.get(c)) == "rotational"
            else (lo, hi)
            for c, (lo, hi) in ranges.items()
        }

    crossing = crossed_coordinates(model, state, muscles, progress=progress)
    wanted = set(coordinates) if coordinates is not None else None
    per_muscle: dict[str, tuple[str, ...]] = {}
    for m in muscles:
        cr = tuple(c for c in free if c in crossing[m] and (wanted is None or c in wanted))
        if not cr:
            among = "" if wanted is None else f" among {', '.join(sorted(wanted))}"
            raise DataError(
                f"muscle '{m}' crosses no free coordinate{among} (it crosses "
                f"{', '.join(crossing[m]) or 'nothing'})",
                path,
            )
        if len(cr) > MAX_COORDINATES:
            raise DataError(
                f"muscle '{m}' crosses {len(cr)} coordinates; at most {MAX_COORDINATES} are "
                "supported"
            )
        per_muscle[m] = cr
    used = [c for c in free if any(c in v for v in per_muscle.values())]
    unused_ranges = set(ranges or {}) - set(used)
    if unused_ranges:
        raise ConfigError(
            f"--range given for {', '.join(sorted(unused_ranges))}, which no fitted muscle crosses"
        )

    # Ranges and interval widths.
    coord_ranges: dict[str, tuple[float, float]] = {}
    coord_nodes: dict[str, int] = {}
    kinds = {c: motion_type(cs.get(c)) for c in used}
    for c in used:
        h = cs.get(c)
        lo, hi = (ranges or {}).get(c, (h.getRangeMin(), h.getRangeMax()))
        if not lo < hi:
            raise ConfigError(f"range of '{c}' must have min < max, got [{lo}, {hi}]")
        if clamped_in_file(model, c) and (
            lo < h.getRangeMin() - 1e-12 or hi > h.getRangeMax() + 1e-12
        ):
            raise ConfigError(
                f"range of '{c}' [{lo:.6g}, {hi:.6g}] exceeds the model's range "
                f"[{h.getRangeMin():.6g}, {h.getRangeMax():.6g}] and the coordinate is clamped"
            )
        coord_ranges[c] = (float(lo), float(hi))
        n = nodes.get(c, nodes.get("*", DEFAULT_NODES)) if isinstance(nodes, Mapping) else nodes
        if not isinstance(n, int | np.integer) or n < 1:
            raise ConfigError(f"nodes for '{c}' must be an integer ≥ 1, got {n!r}")
        coord_nodes[c] = int(n)
    if isinstance(nodes, Mapping):
        extra = set(nodes) - set(used) - {"*"}
        if extra:
            raise ConfigError(f"nodes given for {', '.join(sorted(extra))}, not fitted")
    defaults = {c: float(cs.get(c).getDefaultValue()) for c in free}

    # Range ends OpenSim will not put the model at (a clamped limit under the assembler).
    notes: list[str] = []
    for c in used:
        coord_ranges[c], note = _reachable(model, state, c, coord_ranges[c], defaults, kinds[c])
        if note:
            notes.append(note)
            log.warning("%s", note)
    widths = {c: (coord_ranges[c][1] - coord_ranges[c][0]) / coord_nodes[c] for c in used}

    # Breakpoints from conditional path points and moving-point knots.
    breaks: dict[tuple[str, str], list[tuple[float, str]]] = {}
    n_scans = sum(len(per_muscle[m]) for m in muscles)
    report("breakpoints", 0, n_scans)
    k_scan = 0
    for m in muscles:
        for c in per_muscle[m]:
            lo, hi = coord_ranges[c]
            held = {k: v for k, v in defaults.items() if k != c}
            sw = path_switches(model, state, m, c, lo, hi, held) if split_at_switches else []
            if split_at_knots:
                sw = sw + moving_point_knots(model, m, c, lo, hi)
            keep = _merge_breaks([v for v, _ in sw], lo, hi, 1e-6 * (hi - lo))
            seen: set[float] = set()
            breaks[(m, c)] = []
            for v, r in sorted(sw):
                if v in keep and v not in seen:
                    seen.add(v)
                    breaks[(m, c)].append((v, r))
            for v, r in breaks[(m, c)]:
                log.info("%s, %s: breakpoint at %.6g (%s)", m, c, v, r)
            k_scan += 1
            report("breakpoints", k_scan, n_scans)

    # Fit each group of muscles that crosses the same coordinates on one grid.
    groups: dict[tuple[str, ...], list[str]] = {}
    for m in muscles:
        groups.setdefault(per_muscle[m], []).append(m)
    splines: dict[str, MuscleSpline] = {}
    errors: dict[str, tuple[float, float]] = {}
    validation: dict[str, MuscleValidation] = {}
    misses: list[ToleranceMiss] = []
    n_poses = 0
    rounds = 0
    for coords, members in groups.items():
        g = GroupFit(
            model, state, coords, members, coord_ranges, widths, kinds, breaks, defaults,
            samples_per_interval, tolerance, validation_poses, max_refinements, max_poses,
            seed, report,
        )  # fmt: skip
        g.run()
        splines.update(g.splines)
        errors.update(g.sample_errors)
        validation.update(g.validation)
        misses.extend(g.misses)
        n_poses += g.n_poses
        rounds = max(rounds, g.rounds)

    coord_objs = tuple(CoordinateRange(c, *coord_ranges[c], kinds[c], coord_nodes[c]) for c in used)
    held_all = {k: v for k, v in defaults.items() if k not in coord_ranges}
    version = getattr(osim, "__version__", None) or str(osim.GetVersion())
    model_ref = ModelFile(
        name=model.getName(), file=path.name, sha256=_sha256(path), opensim_version=version
    )
    elapsed = time.perf_counter() - t_start
    provenance = {
        "tool": "nmbc geometry fit",
        "nmbc_version": __version__,
        "opensim_version": version,
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    if command:
        provenance["command"] = command
    fit_info: dict[str, float | int | str] = {
        "method": "least squares on a tensor grid of OpenSim lengths, refined to a tolerance "
        "on held-out poses",
        "samples_per_interval": samples_per_interval,
        "opensim_poses": n_poses,
        "seconds": round(elapsed, 2),
        "max_sample_error_m": max(e[0] for e in errors.values()),
        "validation_poses": validation_poses,
        "refinement_rounds": rounds,
    }
    if tolerance is not None:
        fit_info["tolerance_length_m"] = tolerance[0]
        fit_info["tolerance_moment_arm_m"] = tolerance[1]
        fit_info["tolerance_met"] = (
            "yes" if not misses else "no: " + ", ".join(x.muscle for x in misses)
        )
    if notes:
        fit_info["notes"] = "; ".join(notes)
    geo = Geometry(
        splines=tuple(splines[m] for m in muscles),
        coordinates=coord_objs,
        model=model_ref,
        source=source or f"fitted by nmbc geometry fit from {path.name}",
        held_coordinates=held_all,
        provenance=provenance,
        fit_info=fit_info,
        fit_errors=errors,
        validation=validation,
    )
    return FitResult(geo, tuple(misses), tuple(notes))


def _reachable(
    model: Any,
    state: Any,
    c: str,
    rng: tuple[float, float],
    defaults: Mapping[str, float],
    kind: str,
) -> tuple[tuple[float, float], str]:
    """The range with each end OpenSim will not put the model at nudged inward, and a note.

    Under OpenSim's assembler a clamped range is a barrier: a value at its limit comes back
    ~1e-5 rad inside, and one 1e-3 rad inside ~1e-7 rad further in. The end is moved inward by
    1e-6, 1e-5, … of the range width until OpenSim keeps the value.
    """
    from nmbc.io.osim import PoseSetter

    held = {k: v for k, v in defaults.items() if k != c}
    setter = PoseSetter(model, state, [c], held)
    lo, hi = rng
    ends = [lo, hi]
    said = []
    for e, sign in ((0, 1.0), (1, -1.0)):
        try:
            setter.set([ends[e]])
            continue
        except DataError as exc:
            first = str(exc)
        for k in range(6, 1, -1):
            v = ends[e] + sign * (hi - lo) * 10.0**-k
            try:
                setter.set([v])
            except DataError:
                continue
            unit = (lambda x: f"{math.degrees(x):.4f}°") if kind == "rotational" else (
                lambda x: f"{x:.6g} m"
            )  # fmt: skip
            said.append(f"{c}: range end {unit(ends[e])} nudged inward to {unit(v)} ({first})")
            ends[e] = v
            break
        else:
            raise DataError(f"{first}; no value within 1% of the range end assembles either")
    setter.set([defaults.get(c, 0.5 * (ends[0] + ends[1]))])
    return (ends[0], ends[1]), "; ".join(said)
