"""Putting an OpenSim model in a pose while honouring its constraints (:class:`PoseSetter`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from nmbc.errors import DataError
from nmbc.io.osim.model import import_opensim

log = logging.getLogger(__name__)

__all__ = ["Coupler", "PoseSetter", "coupler_chain", "has_enforced_constraints"]


@dataclass(frozen=True)
class Coupler:
    """A ``CoordinateCouplerConstraint``: dependent = scale · f(independents)."""

    dependent: Any
    independents: tuple[Any, ...]
    function: Any
    scale: float


def coupler_chain(model: Any, state: Any) -> list[Coupler] | None:
    """The enforced constraints as couplers in evaluation order, or None if they are not all
    ``CoordinateCouplerConstraint`` s (or they form a cycle): then only the assembler can
    satisfy them."""
    osim = import_opensim()
    cs = model.getCoordinateSet()
    cons = model.getConstraintSet()
    found: dict[str, Coupler] = {}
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
        found[dep] = Coupler(
            cs.get(dep), tuple(cs.get(names.get(k)) for k in range(names.getSize())),
            cc.getFunction(), scale,
        )  # fmt: skip
    # Dependents of dependents: evaluate in dependency order.
    order: list[Coupler] = []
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


def has_enforced_constraints(model: Any, state: Any) -> bool:
    """Whether any of the model's constraints is enforced in ``state``."""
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
        if not has_enforced_constraints(model, state):
            self.mode = "plain"
            self._chain: list[Coupler] = []
        else:
            chain = coupler_chain(model, state)
            self.mode = "couplers" if chain is not None else "assemble"
            self._chain = chain or []
        self._qerr_tol = 1e-9
        osim = import_opensim()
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
