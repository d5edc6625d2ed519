"""OpenSim models (``.osim``) through OpenSim's own Python package (the ``opensim`` extra).

Only this module (and the geometry fitting that builds on it) imports :mod:`opensim`; the rest of
nmbc runs without it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.errors import DataError, require

log = logging.getLogger(__name__)

__all__ = [
    "CoordinateInfo",
    "ModelInfo",
    "MuscleInfo",
    "PoseSetter",
    "ProgressFn",
    "clamped_in_file",
    "conditional_path_points",
    "crossed_coordinates",
    "describe_model",
    "free_coordinate_names",
    "load_model",
    "moving_point_knots",
    "muscle_parameters",
    "path_switches",
]


def _opensim() -> Any:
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
    osim = _opensim()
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


def _motion_type(coord: Any) -> str:
    mt = coord.getMotionType()
    return {1: "rotational", 2: "translational", 3: "coupled"}.get(int(mt), "unknown")


def _free_coordinates(model: Any, state: Any) -> list[Any]:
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
    return tuple(c.getName() for c in _free_coordinates(model, state))


# -- constraints ------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Coupler:
    """A ``CoordinateCouplerConstraint``: dependent = scale · f(independents)."""

    dependent: Any
    independents: tuple[Any, ...]
    function: Any
    scale: float


def _couplers(model: Any, state: Any) -> list[_Coupler] | None:
    """The enforced constraints as couplers in evaluation order, or None if they are not all
    ``CoordinateCouplerConstraint`` s (or they form a cycle): then only the assembler can
    satisfy them."""
    osim = _opensim()
    cs = model.getCoordinateSet()
    cons = model.getConstraintSet()
    found: dict[str, _Coupler] = {}
    for i in range(cons.getSize()):
        c = cons.get(i)
        if not c.isEnforced(state):
            continue
        cc = osim.CoordinateCouplerConstraint.safeDownCast(c)
        if cc is None:
            return None
        names = cc.getIndependentCoordinateNames()
        dep = cc.getDependentCoordinateName()
        prop = cc.getPropertyByName("scale_factor")
        scale = float(osim.PropertyHelper.getValueDouble(prop)) if prop is not None else 1.0
        found[dep] = _Coupler(
            cs.get(dep), tuple(cs.get(names.get(k)) for k in range(names.getSize())),
            cc.getFunction(), scale,
        )  # fmt: skip
    # Dependents of dependents: evaluate in dependency order.
    order: list[_Coupler] = []
    done: set[str] = set()
    pending = dict(found)
    while pending:
        ready = [
            d for d, c in pending.items()
            if all(x.getName() not in pending or x.getName() == d for x in c.independents)
        ]  # fmt: skip
        if not ready:
            return None
        for d in ready:
            order.append(pending.pop(d))
            done.add(d)
    return order


def _has_enforced_constraints(model: Any, state: Any) -> bool:
    cons = model.getConstraintSet()
    return any(cons.get(i).isEnforced(state) for i in range(cons.getSize()))


class PoseSetter:
    """Put a model in a pose, honouring its constraints, for reading lengths and moment arms.

    Coordinates are set with ``Coordinate.setValue(..., enforceConstraints=False)`` (only those
    that changed since the last pose), then the constraints are satisfied:

    - no enforced constraint: positions are realised;
    - only ``CoordinateCouplerConstraint`` s (Rajagopal's patella, a coupled knee): each
      dependent coordinate is set to the constraint's own function of its independent ones and
      positions are realised; OpenSim's constraint error is checked (falling back to the
      assembler if it is not ~0). This is exactly what the assembler converges to, 20 times
      faster;
    - other constraints: OpenSim assembles the state (``Model::assemble``).

    Afterwards the set coordinates are checked: if OpenSim moved one (conflicting constraints,
    a clamped coordinate), a :class:`DataError` says which. :func:`load_model` with
    ``unclamp=True`` avoids the moves clamped ranges cause at their limits.

    Parameters
    ----------
    model, state
        The model and a state to work in (modified in place).
    names
        Coordinates that :meth:`set` receives values for, in that order.
    held
        Other coordinates and the values to hold them at (set once, here).
    tolerance
        Largest accepted move of a set coordinate (rad or m).
    """

    def __init__(
        self,
        model: Any,
        state: Any,
        names: list[str] | tuple[str, ...],
        held: dict[str, float] | None = None,
        tolerance: float = 1e-7,
    ) -> None:
        self.model = model
        self.state = state
        cs = model.getCoordinateSet()
        for n in list(names) + list(held or {}):
            if not cs.contains(n):
                raise DataError(f"coordinate '{n}' is not in model '{model.getName()}'")
        self.names = tuple(names)
        self.coords = [cs.get(n) for n in names]
        self.tolerance = tolerance
        self._last: list[float | None] = [None] * len(self.coords)
        if not _has_enforced_constraints(model, state):
            self.mode = "plain"
            self._chain: list[_Coupler] = []
        else:
            chain = _couplers(model, state)
            self.mode = "couplers" if chain is not None else "assemble"
            self._chain = chain or []
        self._qerr_tol = 1e-9
        osim = _opensim()
        self._args = [osim.Vector(len(c.independents), 0.0) for c in self._chain]
        self._held = [(cs.get(n), float(v)) for n, v in (held or {}).items()]
        for c, v in self._held:
            c.setValue(state, v, False)
        self._satisfy()

    def _satisfy(self) -> None:
        model, state = self.model, self.state
        if self.mode == "couplers":
            for c, x in zip(self._chain, self._args, strict=True):
                for k, ind in enumerate(c.independents):
                    x.set(k, ind.getValue(state))
                c.dependent.setValue(state, c.scale * c.function.calcValue(x), False)
            model.realizePosition(state)
            err = state.getQErr()
            if err.size() and max(abs(err.get(i)) for i in range(err.size())) > self._qerr_tol:
                # Not what the constraints say (a clamped dependent, a scale we misread):
                # let OpenSim assemble, from now on.
                log.info("coupled coordinates do not satisfy the constraints: assembling poses")
                self.mode = "assemble"
                self._satisfy()
        elif self.mode == "assemble":
            # The assembler may move any coordinate (a clamped one at its limit drifts by
            # ~1e-5 rad per assembly): start every assembly from the held values.
            for c, v in self._held:
                c.setValue(state, v, False)
            model.assemble(state)
            model.realizePosition(state)
        else:
            model.realizePosition(state)

    def set(self, values: Any) -> None:
        """Set the coordinates (rad or m), satisfy the constraints, realise positions."""
        for i, c in enumerate(self.coords):
            v = float(values[i])
            if v != self._last[i] or self.mode == "assemble":
                c.setValue(self.state, v, False)
                self._last[i] = v
        self._satisfy()
        for i, c in enumerate(self.coords):
            got = c.getValue(self.state)
            if abs(got - float(values[i])) > self.tolerance:
                self._last[i] = None
                raise DataError(
                    f"OpenSim moved coordinate '{c.getName()}' from {float(values[i]):.6g} to "
                    f"{got:.6g} when assembling the pose (clamped coordinate or conflicting "
                    "constraints)"
                )


# -- crossed coordinates ----------------------------------------------------------------------


def _base(frame: Any) -> str:
    return str(frame.findBaseFrame().getAbsolutePathString())


def _path_dependencies(model: Any, muscle: Any) -> tuple[set[str], set[str]] | None:
    """Bodies a muscle's path is attached to (points, wrap objects) and the coordinates its
    moving / conditional points depend on; None if the path is not a ``GeometryPath``."""
    osim = _opensim()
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
    chain = _couplers(model, state) if _has_enforced_constraints(model, state) else []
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
    free = _free_coordinates(model, state)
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
    osim = _opensim()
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
    osim = _opensim()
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
            rotational = _motion_type(model.getCoordinateSet().get(cname)) == "rotational"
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
    osim = _opensim()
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
    import hashlib

    from nmbc.errors import ConfigError

    osim = _opensim()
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
                motion_type=_motion_type(c),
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
