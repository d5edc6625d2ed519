"""Piecewise-uniform cubic B-splines and their tensor products (numpy/scipy side).

One axis of a muscle's spline covers one coordinate's fitted range ``[lo, hi]``. The range may be
split at *breakpoints* into segments; each segment carries its own uniform cubic B-spline with
``n`` intervals of width ``h = (segment length) / n`` and ``n + 3`` coefficients (CEINMS's
convention: ``n`` "nodes" are ``n`` intervals, ``n + 1`` grid points, ``n + 3`` coefficients). The
knots of a segment are ``lo_s + h·k`` for ``k = -3 … n + 3``, so every basis function that is
non-zero inside the segment is a full uniform cubic B-spline.

Segments are independent: across a breakpoint the spline may jump, as a muscle-tendon length
does where an OpenSim ``ConditionalPathPoint`` switches on or off (gait2392's gastrocnemii jump by
≈ 0.36 mm at −45° of knee angle). A point exactly on a breakpoint belongs to the segment above it.

The compiled per-pose evaluation lives in :mod:`nmbc.geometry._kernels`; this module builds
design matrices (with :class:`scipy.interpolate.BSpline`) and solves the least-squares fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MuscleSpline", "SplineAxis", "fit_tensor_spline"]

DEGREE = 3


@dataclass(frozen=True)
class SplineAxis:
    """One coordinate axis of a muscle's spline.

    Attributes
    ----------
    coordinate
        OpenSim coordinate name.
    breaks
        ``lo = b_0 < b_1 < … < b_P = hi`` in the coordinate's unit (rad, or m for translations);
        ``b_0`` and ``b_P`` are the fitted range, the others breakpoints.
    intervals
        Number of uniform intervals of each of the ``P`` segments (≥ 1 each).
    reasons
        Why each interior breakpoint is there (for people; not used in evaluation).
    """

    coordinate: str
    breaks: tuple[float, ...]
    intervals: tuple[int, ...]
    reasons: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        b = np.asarray(self.breaks, dtype=float)
        if b.ndim != 1 or b.size < 2 or not np.all(np.isfinite(b)) or np.any(np.diff(b) <= 0):
            raise ValueError(
                f"axis '{self.coordinate}': breaks must be ≥ 2 finite increasing values, "
                f"got {list(self.breaks)}"
            )
        if len(self.intervals) != b.size - 1 or any(int(n) < 1 for n in self.intervals):
            raise ValueError(
                f"axis '{self.coordinate}': need one interval count ≥ 1 per segment "
                f"({b.size - 1}), got {list(self.intervals)}"
            )

    @property
    def lo(self) -> float:
        """Lower end of the fitted range."""
        return float(self.breaks[0])

    @property
    def hi(self) -> float:
        """Upper end of the fitted range."""
        return float(self.breaks[-1])

    @property
    def n_segments(self) -> int:
        return len(self.intervals)

    @property
    def interior_breaks(self) -> tuple[float, ...]:
        return tuple(self.breaks[1:-1])

    @property
    def n_coefficients(self) -> int:
        """Coefficients along this axis: ``Σ (n_s + 3)`` over segments."""
        return int(sum(int(n) + DEGREE for n in self.intervals))

    def segment_offsets(self) -> np.ndarray:
        """Index of each segment's first coefficient along the axis."""
        sizes = np.asarray(self.intervals, dtype=np.int64) + DEGREE
        return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)

    def segment_width(self, s: int) -> float:
        """Interval width ``h`` of segment ``s``."""
        return (self.breaks[s + 1] - self.breaks[s]) / self.intervals[s]

    def segment_knots(self, s: int) -> np.ndarray:
        """Uniform knot vector of segment ``s`` (``n_s + 7`` knots)."""
        n = int(self.intervals[s])
        h = self.segment_width(s)
        k = np.arange(-DEGREE, n + DEGREE + 1, dtype=float)
        t = self.breaks[s] + h * k
        # The end knots must equal the breaks exactly, or scipy's interval search at the ends
        # differs from the kernel's by rounding.
        t[DEGREE] = self.breaks[s]
        t[n + DEGREE] = self.breaks[s + 1]
        return t

    def segment_of(self, x: np.ndarray) -> np.ndarray:
        """Segment index of each value (a value on a breakpoint belongs to the segment above)."""
        return np.searchsorted(np.asarray(self.interior_breaks), x, side="right")

    def design_matrix(self, x: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Dense ``(len(x), n_coefficients)`` matrix of basis values (or derivatives) at ``x``.

        ``x`` must lie in ``[lo, hi]``.
        """
        from scipy.interpolate import BSpline  # here: only fitting needs scipy

        x = np.asarray(x, dtype=float)
        if np.any(x < self.lo) or np.any(x > self.hi):
            raise ValueError(f"axis '{self.coordinate}': values outside [{self.lo}, {self.hi}]")
        out = np.zeros((x.size, self.n_coefficients))
        seg = self.segment_of(x)
        offsets = self.segment_offsets()
        for s in range(self.n_segments):
            rows = np.nonzero(seg == s)[0]
            if rows.size == 0:
                continue
            t = self.segment_knots(s)
            n_coef = int(self.intervals[s]) + DEGREE
            if derivative == 0:
                block = BSpline.design_matrix(x[rows], t, DEGREE).toarray()
            else:
                # scipy has no derivative design matrix: differentiate the unit-coefficient splines.
                block = np.empty((rows.size, n_coef))
                for j in range(n_coef):
                    c = np.zeros(n_coef)
                    c[j] = 1.0
                    block[:, j] = BSpline(t, c, DEGREE, extrapolate=False).derivative(derivative)(
                        x[rows]
                    )
            out[np.ix_(rows, offsets[s] + np.arange(n_coef))] = block
        return out


@dataclass(frozen=True)
class MuscleSpline:
    """A muscle's tensor-product spline of its muscle-tendon length (m).

    Attributes
    ----------
    name
        Muscle name.
    axes
        One :class:`SplineAxis` per crossed coordinate, in the order of the coefficient array.
    coefficients
        Shape ``tuple(axis.n_coefficients for axis in axes)``, in m; C order flattens it.
    """

    name: str
    axes: tuple[SplineAxis, ...]
    coefficients: np.ndarray

    def __post_init__(self) -> None:
        shape = tuple(a.n_coefficients for a in self.axes)
        if not self.axes:
            raise ValueError(f"muscle '{self.name}': a spline needs at least one axis")
        if tuple(self.coefficients.shape) != shape:
            raise ValueError(
                f"muscle '{self.name}': coefficient array has shape {self.coefficients.shape}, "
                f"the axes need {shape}"
            )

    @property
    def coordinates(self) -> tuple[str, ...]:
        return tuple(a.coordinate for a in self.axes)

    def grid_values(self, samples: Sequence[np.ndarray]) -> np.ndarray:
        """Lengths on the tensor grid ``samples[0] × samples[1] × …`` (for fit residuals)."""
        out = self.coefficients
        for d, (axis, x) in enumerate(zip(self.axes, samples, strict=True)):
            out = np.moveaxis(np.tensordot(axis.design_matrix(x), out, axes=(1, d)), 0, d)
        return out


def fit_tensor_spline(
    axes: Sequence[SplineAxis], samples: Sequence[np.ndarray], values: np.ndarray
) -> np.ndarray:
    """Least-squares tensor-product coefficients for values on a tensor grid.

    Minimises ``‖(B_1 ⊗ … ⊗ B_D) c − y‖²``. Its solution is ``(B_1⁺ ⊗ … ⊗ B_D⁺) y`` because the
    pseudo-inverse of a Kronecker product is the Kronecker product of the pseudo-inverses, so
    each axis is solved in turn (``lstsq`` on that axis's design matrix).

    Parameters
    ----------
    axes
        The spline's axes.
    samples
        Sample coordinates along each axis (each within the axis's range).
    values
        Shape ``tuple(len(s) for s in samples)``.

    Returns
    -------
    numpy.ndarray
        Coefficients, shape ``tuple(a.n_coefficients for a in axes)``.
    """
    c = np.asarray(values, dtype=float)
    if c.shape != tuple(len(s) for s in samples):
        raise ValueError(f"values have shape {c.shape}, samples need {[len(s) for s in samples]}")
    for d, (axis, x) in enumerate(zip(axes, samples, strict=True)):
        b = axis.design_matrix(np.asarray(x, dtype=float))
        if np.linalg.matrix_rank(b) < b.shape[1]:
            raise ValueError(
                f"axis '{axis.coordinate}': {len(x)} samples do not determine "
                f"{b.shape[1]} coefficients (too few samples in a segment)"
            )
        moved = np.moveaxis(c, d, 0)
        flat = moved.reshape(moved.shape[0], -1)
        sol, *_ = np.linalg.lstsq(b, flat, rcond=None)
        c = np.moveaxis(sol.reshape((b.shape[1], *moved.shape[1:])), 0, d)
    return np.ascontiguousarray(c)
