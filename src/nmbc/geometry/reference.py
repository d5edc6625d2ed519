"""OpenSim's lengths and moment arms at given poses: the reference a geometry is judged by.

Needs the ``opensim`` extra (the caller passes OpenSim objects). Two moment arms:

- **geometric** ``−∂L/∂q``: central differences of OpenSim's lengths (``Muscle.getLength``),
  each pose satisfying the constraints (a coupled patella follows the knee). This is what the
  spline represents (and what CEINMS uses). Where a breakpoint of the muscle's spline (a
  ``ConditionalPathPoint`` switch: the length jumps) or the end of the range lies within the
  step, the difference is taken on the pose's own side (first order);
- **effective**: ``Muscle.computeMomentArm``, the generalised force of a unit tension. It equals
  the geometric one in simple models; with kinematic constraints (a Rajagopal walker knee)
  or moving points OpenSim's solver can differ from −dL/dq, so comparing the spline with both
  tells whose error a difference is.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["GEOMETRIC_STEP", "Reference", "opensim_reference"]

#: Step of the central differences (rad; for a translational coordinate this times its range
#: width, capped at 1e-4 m). Truncation error ~ step²·L'''/6 (< 1e-9 m); rounding and OpenSim's
#: wrapping tolerances divided by the step stay below ~1e-5 mm.
GEOMETRIC_STEP = 1e-4


@dataclass(frozen=True)
class Reference:
    """OpenSim's values at ``n`` poses for ``m`` muscles and ``d`` coordinates.

    Attributes
    ----------
    lengths
        ``(n, m)`` muscle-tendon lengths, m.
    geometric
        ``(n, m, d)`` geometric moment arms −dL/dq, m (NaN where no difference could be taken).
    effective
        ``(n, m, d)`` ``computeMomentArm``, m (NaN for pairs not asked for), or None if not
        requested.
    """

    lengths: np.ndarray
    geometric: np.ndarray
    effective: np.ndarray | None


def opensim_reference(
    setter: Any,
    handles: Sequence[Any],
    poses: np.ndarray,
    ranges: Sequence[tuple[float, float]],
    steps: Sequence[float],
    breaks: Mapping[tuple[int, int], Sequence[float]] | None = None,
    *,
    effective: bool = False,
    effective_pairs: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Reference:
    """Lengths and moment arms from OpenSim at ``poses``.

    Parameters
    ----------
    setter
        A :class:`nmbc.io.osim.PoseSetter` over the ``d`` coordinates of ``poses``' columns.
    handles
        The ``m`` muscles (OpenSim objects).
    poses
        ``(n, d)`` values (rad or m).
    ranges
        Per coordinate the interval the poses may use; a difference step never leaves it.
    steps
        Per coordinate the difference step (rad or m).
    breaks
        ``(muscle index, coordinate index) → breakpoints`` where the muscle's length may jump:
        differences are never taken across them.
    effective
        Also call ``computeMomentArm`` (slower: one solve per muscle and coordinate).
    effective_pairs
        ``(m, d)`` bool: only for these muscle–coordinate pairs (the others are NaN).
    progress
        ``progress(done, total)`` in poses.
    """
    breaks = breaks or {}
    state = setter.state
    coords = setter.coords
    n, d = poses.shape
    m = len(handles)
    lengths = np.empty((n, m))
    geometric = np.full((n, m, d), np.nan)
    eff = np.full((n, m, d), np.nan) if effective else None
    pairs = (
        [(k, j) for k in range(m) for j in range(d)]
        if effective_pairs is None
        else [(int(k), int(j)) for k, j in np.argwhere(effective_pairs)]
    )
    brk = {k: np.asarray(v, dtype=float) for k, v in breaks.items() if len(v)}
    for i in range(n):
        p = np.array(poses[i], dtype=float)
        setter.set(p)
        lengths[i] = [h.getLength(state) for h in handles]
        if eff is not None:
            for k, j in pairs:
                eff[i, k, j] = handles[k].computeMomentArm(state, coords[j])
        for j in range(d):
            lo, hi = ranges[j]
            hstep = steps[j]
            up = dn = None
            x = p[j]
            if x + hstep <= hi:
                q = p.copy()
                q[j] = x + hstep
                setter.set(q)
                up = np.array([h.getLength(state) for h in handles])
            if x - hstep >= lo:
                q = p.copy()
                q[j] = x - hstep
                setter.set(q)
                dn = np.array([h.getLength(state) for h in handles])
            for k in range(m):
                b = brk.get((k, j))
                fwd = up is not None and not (b is not None and np.any((b > x) & (b <= x + hstep)))
                bwd = dn is not None and not (b is not None and np.any((b > x - hstep) & (b <= x)))
                if fwd and bwd:
                    geometric[i, k, j] = -(up[k] - dn[k]) / (2 * hstep)  # type: ignore[index]
                elif fwd:
                    geometric[i, k, j] = -(up[k] - lengths[i, k]) / hstep  # type: ignore[index]
                elif bwd:
                    geometric[i, k, j] = -(lengths[i, k] - dn[k]) / hstep  # type: ignore[index]
        if progress is not None:
            progress(i + 1, n)
    return Reference(lengths, geometric, eff)


def difference_steps(ranges: Sequence[tuple[float, float]], kinds: Sequence[str]) -> list[float]:
    """The difference step per coordinate (rotational: :data:`GEOMETRIC_STEP` rad)."""
    return [
        GEOMETRIC_STEP if k != "translational" else min(1e-4, GEOMETRIC_STEP * (hi - lo))
        for (lo, hi), k in zip(ranges, kinds, strict=True)
    ]
