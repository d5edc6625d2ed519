"""Assistance: from the estimated biological ankle torque to the exoskeleton's torque command.

Per side, every tick (Methods II-E)::

    command = clip(support_ratio × τ_bio, −limit, +limit), slewed by at most rate_limit × dt

Sign convention (OpenSim, gait2392): a positive ankle moment acts towards dorsiflexion, so the
biological plantarflexion moment is **negative**; the command has the **same sign** as the
biological torque (it assists, it does not oppose), and the actuator's spring torque is
measured with the same sign (positive = dorsiflexing the foot).

Safety: any fault, a NaN or infinite torque estimate, an estimate older than ``max_input_age``,
or an external trip (:meth:`Assistance.trip`), sets the command to 0 N·m at once (not through
the rate limit): the torque controller then renders minimal impedance. The fault is latched
until :meth:`Assistance.reset`. Whatever the input, the command never leaves ±limit, and the
limit itself can never exceed the actuator's peak torque (100 N·m).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from nmbc.control import _kernels as kern
from nmbc.control._kernels import AssistanceFault
from nmbc.control.config import ACTUATOR_PEAK_TORQUE, ControlConfig
from nmbc.errors import ConfigError, SafetyTrip

__all__ = [
    "ACTUATOR_PEAK_TORQUE",
    "Assistance",
    "AssistanceFault",
    "AssistanceParams",
    "AssistanceState",
    "BilateralAssistance",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AssistanceParams:
    """Support ratio and limits of one side.

    Attributes
    ----------
    support_ratio
        0..1; 0 means minimal impedance (zero torque), 1 full biological torque.
    limit
        N·m, the command stays within ±limit; at most ``actuator_peak_torque``.
    rate_limit
        N·m/s, the largest change of the command per second.
    max_input_age
        s, a torque estimate older than this is a fault.
    dt
        s, the tick of the assistance stage (1 ms at 1 kHz).
    actuator_peak_torque
        N·m, the actuator's peak torque (100 N·m for the Symbitron SEA); a limit above it is
        refused.

    Raises
    ------
    ConfigError
        On construction, naming the parameter, for any value outside its range: a safety
        record that cannot hold an unsafe value.
    """

    support_ratio: float = 0.6
    limit: float = 40.0
    rate_limit: float = 1000.0
    max_input_age: float = 0.05
    dt: float = 0.001
    actuator_peak_torque: float = ACTUATOR_PEAK_TORQUE

    def __post_init__(self) -> None:
        def bad(name: str, rule: str) -> ConfigError:
            return ConfigError(f"assistance parameter '{name}' {rule}, got {getattr(self, name)!r}")

        for name in ("support_ratio", "limit", "rate_limit", "max_input_age", "dt"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not np.isfinite(v):
                raise bad(name, "must be a finite number")
        if not 0.0 <= self.support_ratio <= 1.0:
            raise bad("support_ratio", "must be between 0 and 1")
        if not 0.0 < self.actuator_peak_torque <= ACTUATOR_PEAK_TORQUE:
            raise bad("actuator_peak_torque", f"must be in (0, {ACTUATOR_PEAK_TORQUE:g}] N·m")
        if not 0.0 < self.limit <= self.actuator_peak_torque:
            raise bad(
                "limit",
                f"must be in (0, {self.actuator_peak_torque:g}] N·m (the actuator's peak torque)",
            )
        if self.rate_limit <= 0:
            raise bad("rate_limit", "must be > 0 N·m/s")
        if self.max_input_age <= 0:
            raise bad("max_input_age", "must be > 0 s")
        if self.dt <= 0:
            raise bad("dt", "must be > 0 s")

    @classmethod
    def from_config(cls, config: ControlConfig) -> AssistanceParams:
        """Parameters from a :class:`ControlConfig` (``[assistance]`` and the actuator)."""
        a = config.assistance
        return cls(
            support_ratio=a.support_ratio,
            limit=a.limit,
            rate_limit=a.rate_limit,
            max_input_age=a.max_input_age,
            dt=1.0 / config.actuator.sample_rate,
            actuator_peak_torque=min(config.actuator.peak_torque, ACTUATOR_PEAK_TORQUE),
        )

    def packed(self) -> np.ndarray:
        """The kernel's parameters, a ``(1,)`` record array of ``_kernels.ASSISTANCE``."""
        p = np.zeros(1, dtype=kern.ASSISTANCE)
        p["ratio"] = self.support_ratio
        p["limit"] = self.limit
        p["rate"] = self.rate_limit
        p["max_age"] = self.max_input_age
        p["dt"] = self.dt
        return p


@dataclass(frozen=True)
class AssistanceState:
    """Committed state of one side: the last command (N·m) and the latched fault."""

    command: float = 0.0
    fault: AssistanceFault = AssistanceFault.NONE


class Assistance:
    """The assistance stage of one side (one ankle).

    Parameters
    ----------
    params
        Ratio and limits.
    coordinate
        The OpenSim coordinate this side assists (``ankle_angle_r`` or ``ankle_angle_l``).

    Examples
    --------
    >>> a = Assistance(AssistanceParams(support_ratio=0.5, rate_limit=1e6))
    >>> a.step(-80.0)       # plantarflexion: negative, halved, limited to -40
    -40.0
    >>> a.step(float("nan"))  # a fault: zero at once, latched
    0.0
    >>> a.fault.name
    'NONFINITE_INPUT'
    """

    def __init__(self, params: AssistanceParams, coordinate: str = "ankle_angle_r") -> None:
        self.params = params
        self.coordinate = coordinate
        self._p = params.packed()
        self._s = np.zeros(1, dtype=kern.ASSISTANCE_STATE)
        self._fault_logged = False

    # -- one tick ------------------------------------------------------------------------------
    def step(self, torque: float, age: float = 0.0) -> float:
        """Command (N·m) for an estimated biological torque (N·m, OpenSim sign) ``age`` s old."""
        cmd = kern._assistance_one(self._p, self._s, float(torque), float(age))
        # A fault makes the command 0: only then is the state's fault field worth reading
        # (a field of a record array costs numpy a few hundred ns, as much as the kernel).
        if cmd == 0.0:
            fault = self.fault
            if fault != AssistanceFault.NONE and not self._fault_logged:
                log.warning(
                    "%s: assistance fault %s, command latched to 0", self.coordinate, fault.name
                )
            self._fault_logged = fault != AssistanceFault.NONE
        return float(cmd)

    def run(self, torques: np.ndarray, ages: np.ndarray | None = None) -> np.ndarray:
        """Commands for a sequence of estimates (one per tick), continuing from the state."""
        t = np.ascontiguousarray(torques, dtype=float).ravel()
        a = np.zeros_like(t) if ages is None else np.ascontiguousarray(ages, dtype=float).ravel()
        if a.shape != t.shape:
            raise ValueError(f"ages has {a.shape[0]} values, torques {t.shape[0]}")
        out = np.empty_like(t)
        kern._assistance_run(self._p, self._s, t, a, out)
        return out

    # -- faults and state ----------------------------------------------------------------------
    def trip(self, reason: str = "") -> None:
        """Latch an external fault (e.g. the runtime's safety): the command is 0 from now."""
        if self._s["fault"][0] == AssistanceFault.NONE:
            log.warning("%s: assistance tripped %s", self.coordinate, reason)
            self._s["fault"] = AssistanceFault.EXTERNAL
        self._s["cmd"] = 0.0
        self._fault_logged = True  # logged here, not again as a fault of the step

    def reset(self) -> None:
        """Clear a latched fault; the command restarts from 0 through the rate limit."""
        self._s[:] = np.zeros(1, dtype=self._s.dtype)
        self._fault_logged = False

    def set_support_ratio(self, ratio: float) -> None:
        """Change the support ratio (0..1); the command follows through the rate limit."""
        p = AssistanceParams(**{**self.params.__dict__, "support_ratio": float(ratio)})
        self.params = p
        self._p["ratio"] = p.support_ratio

    def require_ok(self) -> None:
        """Raise :class:`SafetyTrip` if a fault is latched."""
        if self.fault != AssistanceFault.NONE:
            raise SafetyTrip(f"{self.coordinate}: assistance fault {self.fault.name}")

    @property
    def fault(self) -> AssistanceFault:
        """The latched fault (``AssistanceFault.NONE`` when running)."""
        return AssistanceFault(int(self._s["fault"][0]))

    @property
    def command(self) -> float:
        """The last command, N·m."""
        return float(self._s["cmd"][0])

    @property
    def state(self) -> AssistanceState:
        """A snapshot of the committed state."""
        return AssistanceState(command=self.command, fault=self.fault)


class BilateralAssistance:
    """Both ankles: two independent :class:`Assistance` stages with their own faults.

    Parameters
    ----------
    params
        The same ratio and limits for both sides, or a mapping coordinate → params.
    coordinates
        Order of the sides in arrays passed to :meth:`step`.
    """

    def __init__(
        self,
        params: AssistanceParams | dict[str, AssistanceParams],
        coordinates: tuple[str, ...] = ("ankle_angle_r", "ankle_angle_l"),
    ) -> None:
        self.coordinates = tuple(coordinates)
        if isinstance(params, AssistanceParams):
            params = {c: params for c in self.coordinates}
        missing = [c for c in self.coordinates if c not in params]
        if missing:
            raise ConfigError(f"assistance parameters missing for {', '.join(missing)}")
        self.sides = {c: Assistance(params[c], c) for c in self.coordinates}

    def step(self, torques: np.ndarray, ages: np.ndarray | float = 0.0) -> np.ndarray:
        """Commands (N·m) for the torques of each side, in ``coordinates`` order."""
        t = np.asarray(torques, dtype=float).ravel()
        if t.shape[0] != len(self.coordinates):
            raise ValueError(f"expected {len(self.coordinates)} torques, got {t.shape[0]}")
        a = np.broadcast_to(np.asarray(ages, dtype=float), t.shape)
        return np.array([self.sides[c].step(t[i], a[i]) for i, c in enumerate(self.coordinates)])

    def trip(self, reason: str = "") -> None:
        """Latch an external fault on both sides."""
        for side in self.sides.values():
            side.trip(reason)

    def reset(self) -> None:
        """Clear the faults of both sides."""
        for side in self.sides.values():
            side.reset()

    @property
    def faults(self) -> dict[str, AssistanceFault]:
        """Latched fault per side."""
        return {c: s.fault for c, s in self.sides.items()}


def __getattr__(name: str) -> object:
    # ``Fault`` was this enum's name until issue 18 (it collided with ``nmbc.runtime.Fault``).
    if name == "Fault":
        import warnings

        warnings.warn("nmbc.control.Fault is now AssistanceFault", DeprecationWarning, stacklevel=2)
        return AssistanceFault
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
