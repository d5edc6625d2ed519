"""Refine one group's length splines against OpenSim until they meet a tolerance.

The muscles that cross the same coordinates share one tensor grid of OpenSim poses
(:class:`GroupFit`). Each muscle's spline is fitted on the grid, checked on held-out random
poses (lengths, and geometric moment arms −dL/dq by central differences of OpenSim's lengths)
and, where it misses, refined along the axis that misses (:meth:`RefinedAxis.refined`), until
it meets the tolerance or stops improving; a muscle that stops is reported with the reason
(:class:`ToleranceMiss`). :func:`nmbc.geometry.fit.fit` prepares the groups (coordinates,
ranges, breakpoints) and assembles the file.
"""

from __future__ import annotations

import logging
import math
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nmbc.errors import DataError
from nmbc.geometry.file import ModelFile
from nmbc.geometry.geometry import CoordinateRange, Geometry, MuscleValidation
from nmbc.geometry.spline import MuscleSpline, SplineAxis, fit_tensor_spline

__all__ = ["GroupFit", "Progress", "RefinedAxis", "ToleranceMiss", "no_progress"]

log = logging.getLogger(__name__)

#: Samples are taken this far inside a breakpoint, so each segment sees only its own branch.
_BREAK_NUDGE = 1e-9
#: The finest interval a refinement may make, as a fraction of the coordinate's range.
_MIN_INTERVAL = 2e-4
#: Refinement aims at this fraction of the tolerance on the held-out poses, so that other poses
#: (a check's) meet the tolerance too; a muscle counts as meeting it at 100 % on all of them.
_MARGIN = 0.8

#: ``progress(stage, done, total)``, for progress bars.
Progress = Callable[[str, int, int], None]


def no_progress(stage: str, done: int, total: int) -> None:
    """A :data:`Progress` that reports nothing."""


@dataclass
class RefinedAxis:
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

    def refined(self, s: int, lo: float, hi: float, why: str) -> RefinedAxis:
        """This axis with segment ``s`` refined: halved intervals over ``[lo, hi]`` (a new
        segment on the segment's knot grid if that is a small part of it), else everywhere."""
        a, b, n = self.breaks[s], self.breaks[s + 1], self.intervals[s]
        h = (b - a) / n
        k1 = max(0, math.floor((lo - a) / h) - 1)
        k2 = min(n, math.ceil((hi - a) / h) + 1)
        breaks, intervals, reasons = list(self.breaks), list(self.intervals), list(self.reasons)
        if k2 - k1 > n / 2 or n < 4:
            intervals[s] = 2 * n
            return RefinedAxis(self.coordinate, breaks, intervals, reasons)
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
        return RefinedAxis(self.coordinate, breaks, intervals, reasons)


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


class GroupFit:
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
        self.axes: dict[str, list[RefinedAxis]] = {}
        self.physical: dict[tuple[int, int], list[float]] = {}
        for k, m in enumerate(members):
            ax = []
            for j, c in enumerate(coords):
                lo, hi = ranges[c]
                bl = breaks[(m, c)]
                b = [lo, *[v for v, _ in bl], hi]
                n = [max(1, round((b[i + 1] - b[i]) / widths[c])) for i in range(len(b) - 1)]
                ax.append(RefinedAxis(c, b, n, [r for _, r in bl]))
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
        from nmbc.io.osim import import_opensim

        osim = import_opensim()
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
