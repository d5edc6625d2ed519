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
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc import __version__
from nmbc.errors import ConfigError, DataError
from nmbc.geometry.file import ModelFile
from nmbc.geometry.geometry import CoordinateRange, Geometry, MuscleValidation
from nmbc.geometry.spline import MuscleSpline, SplineAxis, fit_tensor_spline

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
#: Samples are taken this far inside a breakpoint, so each segment sees only its own branch.
_BREAK_NUDGE = 1e-9
#: The finest interval a refinement may make, as a fraction of the coordinate's range.
_MIN_INTERVAL = 2e-4
#: Refinement aims at this fraction of the tolerance on the held-out poses, so that other poses
#: (a check's) meet the tolerance too; a muscle counts as meeting it at 100 % on all of them.
_MARGIN = 0.8

Progress = Callable[[str, int, int], None]


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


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


@dataclass
class _Axis:
    """One axis of a muscle's spline while it is being refined."""

    coordinate: str
    breaks: list[float]
    intervals: list[int]
    reasons: list[str]

    def frozen(self) -> SplineAxis:
        return SplineAxis(
            self.coordinate, tuple(self.breaks), tuple(self.intervals), tuple(self.reasons)
        )

    def width(self, s: int) -> float:
        return (self.breaks[s + 1] - self.breaks[s]) / self.intervals[s]

    def segment_of(self, x: float) -> int:
        return int(np.searchsorted(np.asarray(self.breaks[1:-1]), x, side="right"))

    def samples(self, per_interval: int) -> np.ndarray:
        """Samples that determine this axis's coefficients: ``per_interval`` per interval of
        every segment (at least 6 a segment), nudged inside interior breaks."""
        parts = []
        last = len(self.intervals) - 1
        for s in range(len(self.intervals)):
            a, b = self.breaks[s], self.breaks[s + 1]
            x = np.linspace(a, b, max(per_interval * self.intervals[s] + 1, 6))
            if s > 0:
                x[0] = a + _BREAK_NUDGE
            if s < last:
                x[-1] = b - _BREAK_NUDGE
            parts.append(x)
        return np.concatenate(parts)

    def refined(self, s: int, lo: float, hi: float, why: str) -> _Axis:
        """This axis with segment ``s`` refined: halved intervals over ``[lo, hi]`` (a new
        segment on the segment's knot grid if that is a small part of it), else everywhere."""
        a, b, n = self.breaks[s], self.breaks[s + 1], self.intervals[s]
        h = (b - a) / n
        k1 = max(0, math.floor((lo - a) / h) - 1)
        k2 = min(n, math.ceil((hi - a) / h) + 1)
        breaks, intervals, reasons = list(self.breaks), list(self.intervals), list(self.reasons)
        if k2 - k1 > n / 2 or n < 4:
            intervals[s] = 2 * n
            return _Axis(self.coordinate, breaks, intervals, reasons)
        if k1 < 2:
            k1 = 0
        if n - k2 < 2:
            k2 = n
        new_b, new_n, new_r = [], [], []
        if k1 > 0:
            new_b.append(a + k1 * h)
            new_n.append(k1)
            new_r.append(why)
        new_n.append(2 * (k2 - k1))
        if k2 < n:
            new_b.append(a + k2 * h)
            new_n.append(n - k2)
            new_r.append(why)
        breaks[s + 1 : s + 1] = new_b
        intervals[s : s + 1] = new_n
        reasons[s:s] = new_r
        return _Axis(self.coordinate, breaks, intervals, reasons)


@dataclass(frozen=True)
class ToleranceMiss:
    """A muscle whose spline could not reach the tolerance, and why.

    Attributes
    ----------
    muscle, coordinate
        The muscle and the coordinate whose moment arm (or length, if ``quantity`` is
        ``"length"``) misses the tolerance most.
    quantity
        ``"moment arm"`` or ``"length"``.
    error, tolerance
        Largest held-out error and the tolerance, m.
    region
        Per coordinate the (min, max) of the held-out poses that miss (rad or m).
    reason
        Why, from OpenSim's path at the worst pose, in words.
    """

    muscle: str
    coordinate: str
    quantity: str
    error: float
    tolerance: float
    region: dict[str, tuple[float, float]]
    reason: str
    rotational: dict[str, bool] = field(default_factory=dict)

    def region_text(self) -> str:
        parts = []
        for c, (lo, hi) in self.region.items():
            if self.rotational.get(c, True):
                parts.append(f"{c} {math.degrees(lo):.1f}…{math.degrees(hi):.1f}°")
            else:
                parts.append(f"{c} {lo:.4g}…{hi:.4g} m")
        return ", ".join(parts)

    def message(self) -> str:
        return (
            f"{self.muscle}: {self.quantity} about {self.coordinate} misses "
            f"{self.tolerance * 1e3:g} mm by up to {self.error * 1e3:.3g} mm near "
            f"{self.region_text()}: {self.reason}"
        )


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
        _motion_type,
        _opensim,
        clamped_in_file,
        crossed_coordinates,
        free_coordinate_names,
        load_model,
        moving_point_knots,
        path_switches,
    )

    report = progress or _no_progress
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
    osim = _opensim()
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
            if _motion_type(cs.get(c)) == "rotational"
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
        if len(cr) > 8:
            raise DataError(f"muscle '{m}' crosses {len(cr)} coordinates; at most 8 are supported")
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
    kinds = {c: _motion_type(cs.get(c)) for c in used}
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
        g = _GroupFit(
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


class _GroupFit:
    """Fit, validate and refine the splines of muscles that cross the same coordinates."""

    def __init__(
        self,
        model: Any,
        state: Any,
        coords: tuple[str, ...],
        members: list[str],
        ranges: Mapping[str, tuple[float, float]],
        widths: Mapping[str, float],
        kinds: Mapping[str, str],
        breaks: Mapping[tuple[str, str], list[tuple[float, str]]],
        defaults: Mapping[str, float],
        per_interval: int,
        tolerance: tuple[float, float] | None,
        n_validation: int,
        max_refinements: int,
        max_poses: int,
        seed: int,
        report: Progress,
    ) -> None:
        from nmbc.io.osim import PoseSetter

        self.model, self.state = model, state
        self.coords = coords
        self.members = members
        self.ranges = [ranges[c] for c in coords]
        self.kinds = [kinds[c] for c in coords]
        self.tolerance = tolerance
        self.per_interval = per_interval
        self.max_refinements = max_refinements
        self.max_poses = max_poses
        self.report = report
        shown = ", ".join(members[:3]) + (f" +{len(members) - 3}" if len(members) > 3 else "")
        self.label = f"{shown} over {', '.join(coords)}"
        held = {k: v for k, v in defaults.items() if k not in coords}
        self.setter = PoseSetter(model, state, list(coords), held)
        self.handles = [model.getMuscles().get(m) for m in members]
        self.axes: dict[str, list[_Axis]] = {}
        self.physical: dict[tuple[int, int], list[float]] = {}
        for k, m in enumerate(members):
            ax = []
            for j, c in enumerate(coords):
                lo, hi = ranges[c]
                bl = breaks[(m, c)]
                b = [lo, *[v for v, _ in bl], hi]
                n = [max(1, round((b[i + 1] - b[i]) / widths[c])) for i in range(len(b) - 1)]
                ax.append(_Axis(c, b, n, [r for _, r in bl]))
                self.physical[(k, j)] = [v for v, _ in bl]
            self.axes[m] = ax
        self.rng = np.random.default_rng([seed, zlib.crc32("|".join(coords).encode())])
        lo = np.array([r[0] for r in self.ranges])
        hi = np.array([r[1] for r in self.ranges])
        self.val_q = lo + (hi - lo) * self.rng.random((n_validation, len(coords)))
        self.cache: dict[tuple[float, ...], np.ndarray] = {}
        self.splines: dict[str, MuscleSpline] = {}
        self.sample_errors: dict[str, tuple[float, float]] = {}
        self.validation: dict[str, MuscleValidation] = {}
        self.misses: list[ToleranceMiss] = []
        self.n_poses = 0
        self.rounds = 0

    # -- OpenSim ----------------------------------------------------------------------------
    def _reference(self, q: np.ndarray, what: str) -> Any:
        from nmbc.geometry.reference import opensim_reference

        stage = f"{what} {self.label}"
        self.report(stage, 0, len(q))
        ref = opensim_reference(
            self.setter, self.handles, q, self.ranges, self.steps, self.physical,
            progress=lambda i, t: self.report(stage, i, t),
        )  # fmt: skip
        self.n_poses += len(q) * (1 + 2 * len(self.coords))
        return ref

    def _add_validation(self, q: np.ndarray, what: str) -> None:
        ref = self._reference(q, what)
        self.val_q = np.concatenate([self.val_q, q])
        self.val_len = np.concatenate([self.val_len, ref.lengths])
        self.val_arm = np.concatenate([self.val_arm, ref.geometric])

    def _samples(self) -> list[np.ndarray]:
        out = []
        for j in range(len(self.coords)):
            s = np.unique(np.concatenate([self.axes[m][j].samples(self.per_interval)
                                          for m in self.members]))  # fmt: skip
            out.append(s)
        return out

    def _grid(self, samples: list[np.ndarray]) -> np.ndarray:
        shape = tuple(len(s) for s in samples)
        values = np.empty((len(self.members), *shape))
        todo = [
            idx
            for idx in np.ndindex(*shape)
            if tuple(samples[d][idx[d]] for d in range(len(shape))) not in self.cache
        ]
        stage = f"sampling {self.label}"
        self.report(stage, 0, len(todo))
        pose = np.empty(len(shape))
        state = self.state
        for i, idx in enumerate(todo):
            for d in range(len(shape)):
                pose[d] = samples[d][idx[d]]
            self.setter.set(pose)
            self.cache[tuple(pose)] = np.array([h.getLength(state) for h in self.handles])
            if i % 64 == 63:
                self.report(stage, i + 1, len(todo))
        self.report(stage, len(todo), len(todo))
        self.n_poses += len(todo)
        for idx in np.ndindex(*shape):
            values[(slice(None), *idx)] = self.cache[
                tuple(samples[d][idx[d]] for d in range(len(shape)))
            ]
        if not np.all(np.isfinite(values)):
            raise DataError(f"OpenSim returned non-finite lengths for {', '.join(self.members)}")
        return values

    # -- the loop ---------------------------------------------------------------------------
    def _fit_all(self) -> None:
        samples = self._samples()
        values = self._grid(samples)
        for k, m in enumerate(self.members):
            axes = [a.frozen() for a in self.axes[m]]
            coef = fit_tensor_spline(axes, samples, values[k])
            sp = MuscleSpline(m, tuple(axes), coef)
            resid = sp.grid_values(samples) - values[k]
            self.sample_errors[m] = (
                float(np.max(np.abs(resid))),
                float(np.sqrt(np.mean(resid**2))),
            )
            self.splines[m] = sp

    def _errors(self) -> tuple[np.ndarray, np.ndarray]:
        """|spline − OpenSim| of lengths ``(n, m)`` and moment arms ``(n, m, d)`` on the
        held-out poses (evaluated by the same compiled kernel users evaluate with)."""
        geo = Geometry(
            tuple(self.splines[m] for m in self.members),
            tuple(CoordinateRange(c, *self.ranges[j], self.kinds[j]) for j, c in
                  enumerate(self.coords)),
            ModelFile(name="fit", file="fit"),
        )  # fmt: skip
        out = geo.evaluate(self.val_q)
        e_len = np.abs(out.lengths - self.val_len)
        e_arm = np.abs(out.moment_arms - self.val_arm)
        return e_len, np.where(np.isnan(e_arm), 0.0, e_arm)

    def _grid_size(self) -> int:
        return int(np.prod([len(s) for s in self._samples()]))

    def _ratio(self, k: int, e_len: np.ndarray, e_arm: np.ndarray) -> float:
        tol = self.tolerance
        assert tol is not None
        return max(e_len[:, k].max() / tol[0], e_arm[:, k, :].max() / tol[1])

    def run(self) -> None:
        from nmbc.geometry.reference import difference_steps

        self.steps = difference_steps(self.ranges, self.kinds)
        n = len(self.val_q)
        ref = self._reference(self.val_q, "checking")
        self.val_len, self.val_arm = ref.lengths, ref.geometric
        tol = self.tolerance
        stopped: dict[str, str] = {}
        confirmed = False
        lo = np.array([r[0] for r in self.ranges])
        hi = np.array([r[1] for r in self.ranges])
        while True:
            self._fit_all()
            e_len, e_arm = self._errors()
            if tol is None:
                break
            # Aim a margin below the tolerance: other poses than these have larger errors.
            failing = [
                k for k, m in enumerate(self.members)
                if m not in stopped and self._ratio(k, e_len, e_arm) > _MARGIN
            ]  # fmt: skip
            if not failing:
                if confirmed:
                    break
                # Fresh held-out poses: met on these too, or refine on both sets.
                confirmed = True
                self._add_validation(lo + (hi - lo) * self.rng.random((n, len(lo))), "confirming")
                e_len, e_arm = self._errors()
                if all(self._ratio(k, e_len, e_arm) <= 1.0 for k in range(len(self.members))):
                    break
                continue
            if self.rounds >= self.max_refinements:
                for k in failing:
                    stopped.setdefault(self.members[k], f"after {self.rounds} refinements")
                break
            changed = False
            extra = []
            for k in failing:
                why, box = self._refine(k, e_len, e_arm)
                if why:
                    stopped[self.members[k]] = why
                else:
                    changed = True
                    # More held-out poses where this muscle misses: a narrow feature is then
                    # seen by enough of them.
                    extra.append(box[0] + (box[1] - box[0]) * self.rng.random((n // 5, len(lo))))
            if not changed:
                break
            self._add_validation(np.concatenate(extra), "checking more poses for")
            self.rounds += 1
        e_len, e_arm = self._errors()
        self._finish(e_len, e_arm, stopped)

    def _refine(
        self, k: int, e_len: np.ndarray, e_arm: np.ndarray
    ) -> tuple[str, tuple[np.ndarray, np.ndarray]]:
        """Refine member ``k`` where it misses: along every axis whose moment arm misses, or
        the one with the largest relative moment-arm error if only the length misses. Returns
        '' and the box of the missing poses, or why it cannot refine."""
        tol = self.tolerance
        assert tol is not None
        m = self.members[k]
        target = (_MARGIN * tol[0], _MARGIN * tol[1])
        r_axis = e_arm[:, k, :].max(axis=0) / target[1]
        # Every axis whose moment arm misses: a kink along a curve across two coordinates
        # (two path points passing each other) needs resolution along both.
        axes_to = [int(j) for j in np.nonzero(r_axis > 1.0)[0]]
        if axes_to:
            misses = {j: e_arm[:, k, j] > target[1] for j in axes_to}
            errs = {j: e_arm[:, k, j] for j in axes_to}
            what = "moment arm"
        else:
            j = int(np.argmax(r_axis))
            axes_to = [j]
            misses = {j: e_len[:, k] > target[0]}
            errs = {j: e_len[:, k]}
            what = "length"
        old = [a for a in self.axes[m]]
        any_miss = np.zeros(len(self.val_q), dtype=bool)
        for j in axes_to:
            miss, err = misses[j], errs[j]
            any_miss |= miss
            axis = self.axes[m][j]
            worst = int(np.argmax(np.where(miss, err, -1.0)))
            x = self.val_q[worst, j]
            s = axis.segment_of(x)
            a, b = axis.breaks[s], axis.breaks[s + 1]
            in_seg = miss & (self.val_q[:, j] >= a) & (self.val_q[:, j] < b)
            xs = self.val_q[in_seg, j]
            width = self.ranges[j][1] - self.ranges[j][0]
            if axis.width(s) / 2 < _MIN_INTERVAL * width:
                self.axes[m] = old
                return (
                    f"the spline intervals along {axis.coordinate} reached "
                    f"{_MIN_INTERVAL:g} of the range",
                    (np.array([]), np.array([])),
                )
            unit = math.degrees if self.kinds[j] == "rotational" else (lambda v: v)
            why = (
                f"refined: {what} error {err[worst] * 1e3:.3g} mm near "
                f"{axis.coordinate} = {unit(x):.4g}"
            )
            self.axes[m][j] = axis.refined(s, float(xs.min()), float(xs.max()), why)
            log.info("%s: %s", m, why)
        if self._grid_size() > self.max_poses:
            self.axes[m] = old
            return (
                f"refining further would exceed {self.max_poses} OpenSim poses",
                (np.array([]), np.array([])),
            )
        q = self.val_q[any_miss]
        lo, hi = q.min(axis=0), q.max(axis=0)
        pad = 0.25 * (hi - lo) + np.array([self.axes[m][j].width(0) for j in range(len(lo))])
        rlo = np.array([r[0] for r in self.ranges])
        rhi = np.array([r[1] for r in self.ranges])
        return "", (np.maximum(lo - pad, rlo), np.minimum(hi + pad, rhi))

    def _finish(self, e_len: np.ndarray, e_arm: np.ndarray, stopped: Mapping[str, str]) -> None:
        tol = self.tolerance
        for k, m in enumerate(self.members):
            per_axis = e_arm[:, k, :].max(axis=0)
            j = int(np.argmax(per_axis))
            met = (
                None
                if tol is None
                else bool(e_len[:, k].max() <= tol[0] and e_arm[:, k, :].max() <= tol[1])
            )
            self.validation[m] = MuscleValidation(
                float(e_len[:, k].max()), float(per_axis[j]), self.coords[j], met
            )
            if met or tol is None:
                continue
            r_axis = e_arm[:, k, :].max(axis=0) / tol[1]
            jj = int(np.argmax(r_axis))
            arm = bool(r_axis[jj] > 1.0)
            err = e_arm[:, k, jj] if arm else e_len[:, k]
            miss = err > (tol[1] if arm else tol[0])
            worst = int(np.argmax(err))
            region = {
                c: (float(self.val_q[miss, d].min()), float(self.val_q[miss, d].max()))
                for d, c in enumerate(self.coords)
            }
            reason = self._diagnose(k, self.val_q[worst], jj)
            reason += f" (stopped: {stopped.get(m, 'no further refinement')})"
            self.misses.append(
                ToleranceMiss(
                    m, self.coords[jj], "moment arm" if arm else "length", float(err[worst]),
                    tol[1] if arm else tol[0], region, reason,
                    {c: self.kinds[d] == "rotational" for d, c in enumerate(self.coords)},
                )
            )  # fmt: skip

    def _diagnose(self, k: int, pose: np.ndarray, j: int) -> str:
        """Why OpenSim's length is hard to fit near ``pose`` along axis ``j``, in words."""
        from nmbc.io.osim import _opensim

        osim = _opensim()
        state = self.state
        handle = self.handles[k]
        gp = osim.GeometryPath.safeDownCast(handle.getPath())
        rotational = self.kinds[j] == "rotational"
        delta = math.radians(1.0) if rotational else 0.01 * (self.ranges[j][1] - self.ranges[j][0])
        lo, hi = self.ranges[j]
        xs = np.clip(pose[j] + np.linspace(-delta, delta, 21), lo, hi)
        arms, names = [], []
        h = self.steps[j]
        for x in xs:
            q = pose.copy()
            q[j] = min(max(x, lo + h), hi - h)
            lens = []
            for dx in (-h, h):
                qq = q.copy()
                qq[j] += dx
                self.setter.set(qq)
                lens.append(handle.getLength(state))
            arms.append(-(lens[1] - lens[0]) / (2 * h))
            self.setter.set(q)
            if gp is not None:
                cp = gp.getCurrentPath(state)
                names.append(tuple(cp.get(i).getName() for i in range(cp.getSize())))
        span = (max(arms) - min(arms)) * 1e3
        unit = f"±{math.degrees(delta):.0f}°" if rotational else f"±{delta:.3g} m"
        parts = []
        if gp is not None:
            self.setter.set(pose)
            cp = gp.getCurrentPath(state)
            pts = []
            for i in range(cp.getSize()):
                v = cp.get(i).getLocationInGround(state)
                pts.append((cp.get(i).getName(), np.array([v.get(0), v.get(1), v.get(2)])))
            if len(pts) > 1:
                seg = [(float(np.linalg.norm(pts[i + 1][1] - pts[i][1])), pts[i][0],
                        pts[i + 1][0]) for i in range(len(pts) - 1)]  # fmt: skip
                d, a, b = min(seg)
                if d < 5e-3:
                    parts.append(
                        f"path points {a} and {b} come within {d * 1e3:.2g} mm of each other "
                        "there, so the length has a (near) kink"
                    )
            changed = sorted(set().union(*map(set, names)) - set.intersection(*map(set, names)))
            if changed:
                parts.append(
                    f"the path changes there ({', '.join(changed)} come and go: wrapping or a "
                    "conditional point on another coordinate)"
                )
        parts.append(
            f"OpenSim's moment arm about {self.coords[j]} changes by {span:.3g} mm within {unit}"
        )
        return "; ".join(parts)
