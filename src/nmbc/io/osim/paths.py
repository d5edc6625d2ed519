"""What a muscle's path crosses and where it changes: crossed coordinates, the switches of
conditional path points and the knots of moving path points, as OpenSim computes them."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from nmbc.errors import DataError
from nmbc.io.osim import pose as _pose
from nmbc.io.osim.model import (
    ProgressFn,
    _no_progress,
    free_coordinates,
    import_opensim,
    motion_type,
)
from nmbc.io.osim.pose import PoseSetter, has_enforced_constraints

__all__ = ["conditional_path_points", "crossed_coordinates", "moving_point_knots", "path_switches"]


def _base(frame: Any) -> str:
    return str(frame.findBaseFrame().getAbsolutePathString())


def _path_dependencies(model: Any, muscle: Any) -> tuple[set[str], set[str]] | None:
    """Bodies a muscle's path is attached to (points, wrap objects) and the coordinates its
    moving / conditional points depend on; None if the path is not a ``GeometryPath``."""
    osim = import_opensim()
    gp = osim.GeometryPath.safeDownCast(muscle.getPath())
    if gp is None:
        return None
    bodies: set[str] = set()
    coords: set[str] = set()
    pps = gp.getPathPointSet()
    for k in range(pps.getSize()):
        pp = pps.get(k)
        bodies.add(_base(pp.getParentFrame()))
        mp = osim.MovingPathPoint.safeDownCast(pp)
        if mp is not None:
            for has, get in (
                (mp.hasXCoordinate, mp.getXCoordinate),
                (mp.hasYCoordinate, mp.getYCoordinate),
                (mp.hasZCoordinate, mp.getZCoordinate),
            ):
                if has():
                    coords.add(get().getName())
        cp = osim.ConditionalPathPoint.safeDownCast(pp)
        if cp is not None and cp.hasCoordinate():
            coords.add(cp.getCoordinate().getName())
    ws = gp.getWrapSet()
    for k in range(ws.getSize()):
        bodies.add(_base(ws.get(k).getWrapObject().getFrame()))
    return bodies, coords


def _spanned_coordinates(model: Any, state: Any, names: list[str]) -> dict[str, set[str]] | None:
    """Coordinates that can change each muscle's length, from the model's structure.

    A joint can change the length only if it lies on the tree path between two of the bodies
    the muscle's path is attached to; so can the coordinates its moving and conditional points
    depend on, and the independent coordinates that drive any of those through a
    ``CoordinateCouplerConstraint``. None when the model has other enforced constraints (a
    closed loop may couple anything) — then every free coordinate is a candidate.
    """
    # Looked up through its module, so that replacing it (a test forcing the assembler) reaches
    # PoseSetter and this search alike.
    chain = _pose.coupler_chain(model, state) if has_enforced_constraints(model, state) else []
    if chain is None:
        return None
    adjacent: dict[str, list[tuple[str, tuple[str, ...]]]] = {}
    js = model.getJointSet()
    for i in range(js.getSize()):
        j = js.get(i)
        a, b = _base(j.getParentFrame()), _base(j.getChildFrame())
        cn = tuple(j.get_coordinates(k).getName() for k in range(j.numCoordinates()))
        adjacent.setdefault(a, []).append((b, cn))
        adjacent.setdefault(b, []).append((a, cn))
    drivers = {c.dependent.getName(): [x.getName() for x in c.independents] for c in chain}
    mset = model.getMuscles()
    out: dict[str, set[str]] = {}
    for name in names:
        deps = _path_dependencies(model, mset.get(name))
        if deps is None:
            return None
        bodies, coords = deps
        bodies_l = sorted(bodies)
        cand = set(coords)
        if bodies_l:
            # Root the (tree) body graph at one of the path's bodies; the joints on the way
            # from every other path body to it are the spanned ones.
            root = bodies_l[0]
            parent: dict[str, tuple[str, tuple[str, ...]] | None] = {root: None}
            todo = [root]
            while todo:
                u = todo.pop()
                for v, cn in adjacent.get(u, []):
                    if v not in parent:
                        parent[v] = (u, cn)
                        todo.append(v)
            for b in bodies_l[1:]:
                while b in parent and parent[b] is not None:
                    u, cn = parent[b]  # type: ignore[misc]
                    cand.update(cn)
                    b = u
        grow = True
        while grow:
            grow = False
            for dep, ind in drivers.items():
                if dep in cand and not set(ind) <= cand:
                    cand.update(ind)
                    grow = True
        out[name] = cand
    return out


def crossed_coordinates(
    model: Any,
    state: Any,
    muscles: list[str] | None = None,
    n_samples: int = 5,
    tolerance: float = 1e-6,
    relative_tolerance: float = 1e-4,
    progress: ProgressFn | None = None,
) -> dict[str, tuple[str, ...]]:
    """Find the free coordinates each muscle crosses, as OpenSim computes its length.

    A coordinate is crossed when the muscle-tendon length changes as it varies over its range
    with every other free coordinate held at its default, each pose satisfying the constraints
    (coupled coordinates follow). "Changes": the spread of the lengths over ``n_samples``
    values exceeds ``tolerance`` (m) and ``relative_tolerance`` times the largest spread any
    coordinate gives that muscle, so that a coordinate moved by the assembler (a Rajagopal
    knee held at its limit moves ~1e-5 rad at every assembly of a clamped model) is not taken
    for one the muscle crosses. Only coordinates that can change the length at all are tried
    (joints between the bodies of the muscle's path, coordinates of its moving or conditional
    points and those that drive them through coupler constraints): a pelvis or arm coordinate
    is never crossed by a leg muscle. Locked and dependent coordinates are never returned: a
    dependent coordinate's effect appears through the independent one that drives it.

    Returns
    -------
    dict
        Muscle → crossed coordinates in model order.
    """
    names = list(muscles) if muscles is not None else [m.getName() for m in model.getMuscles()]
    mset = model.getMuscles()
    for n in names:
        if not mset.contains(n):
            raise DataError(f"muscle '{n}' is not in model '{model.getName()}'")
    report = progress or _no_progress
    free = free_coordinates(model, state)
    free_names = [c.getName() for c in free]
    spanned = _spanned_coordinates(model, state, names)
    if spanned is None:
        spanned = {n: set(free_names) for n in names}
    handles = {n: mset.get(n) for n in names}
    defaults = [float(c.getDefaultValue()) for c in free]
    setter = PoseSetter(model, state, free_names, tolerance=math.inf)
    setter.set(defaults)
    spread: dict[str, dict[str, float]] = {n: {} for n in names}
    work = [(j, c) for j, c in enumerate(free) if any(c.getName() in spanned[n] for n in names)]
    total = len(work) * n_samples
    report("crossed coordinates", 0, total)
    done = 0
    for j, coord in work:
        cname = coord.getName()
        who = [n for n in names if cname in spanned[n]]
        lo, hi = coord.getRangeMin(), coord.getRangeMax()
        lengths: dict[str, list[float]] = {n: [] for n in who}
        pose = list(defaults)
        for k in range(n_samples):
            pose[j] = lo + (hi - lo) * k / (n_samples - 1)
            setter.set(pose)
            for n in who:
                lengths[n].append(handles[n].getLength(state))
            done += 1
            report("crossed coordinates", done, total)
        for n in who:
            spread[n][cname] = max(lengths[n]) - min(lengths[n])
        setter.set(defaults)
    out: dict[str, tuple[str, ...]] = {}
    for n in names:
        top = max(spread[n].values(), default=0.0)
        limit = max(tolerance, relative_tolerance * top)
        out[n] = tuple(c for c in free_names if spread[n].get(c, 0.0) > limit)
    return out


def conditional_path_points(model: Any, muscle: str) -> list[tuple[str, str, float, float]]:
    """The ``ConditionalPathPoint``s of a muscle's path.

    Returns
    -------
    list of (point name, coordinate name, range min, range max)
        Ranges in the coordinate's unit (rad or m), as written in the model.
    """
    osim = import_opensim()
    mset = model.getMuscles()
    if not mset.contains(muscle):
        raise DataError(f"muscle '{muscle}' is not in model '{model.getName()}'")
    pps = mset.get(muscle).getGeometryPath().getPathPointSet()
    out = []
    for k in range(pps.getSize()):
        cp = osim.ConditionalPathPoint.safeDownCast(pps.get(k))
        if cp is None:
            continue
        out.append(
            (
                cp.getName(),
                cp.getCoordinate().getName(),
                float(cp.get_range(0)),
                float(cp.get_range(1)),
            )
        )
    return out


def path_switches(
    model: Any,
    state: Any,
    muscle: str,
    coordinate: str,
    lo: float,
    hi: float,
    held: dict[str, float] | None = None,
    n_scan: int = 721,
) -> list[tuple[float, str]]:
    """Where a muscle's conditional path points switch on or off along one coordinate.

    The coordinate is scanned over ``[lo, hi]`` (others at ``held`` values or their defaults,
    the state assembled so that coupled coordinates follow) together with the points' nominal
    range ends, and each change of ``ConditionalPathPoint.isActive`` is located by bisection to
    1e-12. OpenSim itself decides activity (it adds a small tolerance to the nominal range), so the
    breakpoints sit exactly where the path changes.

    Returns
    -------
    list of (value, reason)
        Sorted switch locations strictly inside ``(lo, hi)`` and a sentence saying which point.
    """
    osim = import_opensim()
    points = conditional_path_points(model, muscle)
    if not points:
        return []
    pps = model.getMuscles().get(muscle).getGeometryPath().getPathPointSet()
    cps = {}
    for k in range(pps.getSize()):
        cp = osim.ConditionalPathPoint.safeDownCast(pps.get(k))
        if cp is not None:
            cps[cp.getName()] = cp
    setter = PoseSetter(model, state, [coordinate], held)
    scan = set(np.linspace(lo, hi, n_scan).tolist())
    for _, cname, rmin, rmax in points:
        if cname == coordinate:
            for r in (rmin, rmax):
                for eps in (-1e-4, 0.0, 1e-4):
                    if lo < r + eps < hi:
                        scan.add(r + eps)
    xs = sorted(scan)

    def active(x: float) -> tuple[bool, ...]:
        setter.set([x])
        return tuple(bool(cps[name].isActive(state)) for name, *_ in points)

    states = [active(x) for x in xs]
    found: list[tuple[float, str]] = []
    for i in range(len(xs) - 1):
        if states[i] == states[i + 1]:
            continue
        for j, (name, cname, rmin, rmax) in enumerate(points):
            if states[i][j] == states[i + 1][j]:
                continue
            a, b = xs[i], xs[i + 1]
            sa = states[i][j]
            while b - a > 1e-12:
                mid = 0.5 * (a + b)
                if active(mid)[j] == sa:
                    a = mid
                else:
                    b = mid
            rotational = motion_type(model.getCoordinateSet().get(cname)) == "rotational"
            rng = (
                f"[{math.degrees(rmin):.2f}°, {math.degrees(rmax):.2f}°]"
                if rotational
                else f"[{rmin:g} m, {rmax:g} m]"
            )
            what = "on" if not sa else "off"  # as the coordinate increases
            found.append(
                (b, f"ConditionalPathPoint {name} (active for {cname} in {rng}) switches {what}")
            )
    # Restore the default pose for later users of the state.
    setter.set([model.getCoordinateSet().get(coordinate).getDefaultValue()])
    return sorted(found)


_PIECEWISE = ("SimmSpline", "GCVSpline", "PiecewiseLinearFunction", "PiecewiseConstantFunction")


def _function_knots(osim: Any, f: Any) -> list[float]:
    """Knots of a piecewise OpenSim function (unwrapping MultiplierFunction); [] if smooth."""
    m = osim.MultiplierFunction.safeDownCast(f)
    if m is not None:
        scale = float(m.getScale())
        return [x / scale for x in _function_knots(osim, m.getFunction())] if scale else []
    for name in _PIECEWISE:
        g = getattr(osim, name).safeDownCast(f)
        if g is not None:
            return [float(g.getX(k)) for k in range(g.getSize())]
    return []


def moving_point_knots(
    model: Any, muscle: str, coordinate: str, lo: float, hi: float
) -> list[tuple[float, str]]:
    """Knots of the piecewise functions moving a muscle's ``MovingPathPoint`` s along a coordinate.

    A path point's location is a spline (``SimmSpline``, ``GCVSpline``, piecewise linear or
    constant) of a coordinate; at its knots the length's higher derivatives jump, and where knots
    crowd together the moment arm changes abruptly (gait2392's quadriceps: knots at 0, 0.01° and
    0.02° knee angle, the moment arm drops by 0.7 mm within 0.02°).

    Returns
    -------
    list of (value, reason)
        Knots strictly inside ``(lo, hi)``, sorted, duplicates removed.
    """
    osim = import_opensim()
    mset = model.getMuscles()
    if not mset.contains(muscle):
        raise DataError(f"muscle '{muscle}' is not in model '{model.getName()}'")
    pps = mset.get(muscle).getGeometryPath().getPathPointSet()
    found: dict[float, str] = {}
    for k in range(pps.getSize()):
        mp = osim.MovingPathPoint.safeDownCast(pps.get(k))
        if mp is None:
            continue
        for axis, has, get, fn in (
            ("x", mp.hasXCoordinate, mp.getXCoordinate, mp.get_x_location),
            ("y", mp.hasYCoordinate, mp.getYCoordinate, mp.get_y_location),
            ("z", mp.hasZCoordinate, mp.getZCoordinate, mp.get_z_location),
        ):
            if not has() or get().getName() != coordinate:
                continue
            for x in _function_knots(osim, fn()):
                if lo < x < hi and x not in found:
                    found[x] = f"knot of MovingPathPoint {mp.getName()} {axis}({coordinate})"
    return sorted(found.items())
