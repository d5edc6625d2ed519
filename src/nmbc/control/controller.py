"""Torque controller of the SEA: inner PD on spring torque with feedforward, outer DOB.

Inner loop (Rampeltshammer et al. 2020), with u the inner reference and τ_s the spring torque::

    τ_m = u + Kp (u − τ_s) − Kd dτ_s/dt,     Kp = J ωc²/k − 1,   Kd = (2 ζ ωc J − d)/k

With the output locked this gives Pc(s) = ωc² / (s² + 2ζωc s + ωc²): bandwidth and damping are
set independently. Outer disturbance observer (DOB), nominal model Pn = z⁻ᵐ·Pc (the inner closed
loop with the m-sample delay of the observer) and a second-order Q filter (relative degree 2)::

    d̂ = Q·Pn⁻¹ τ_s − Q z⁻ᵐ u,     u = r − α d̂

With a perfect model the interaction impedance becomes Z = Z_pd (1 − α Q); α = 1 is not
passive, so α is the largest value that keeps the sampled closed loop passive
(:mod:`nmbc.control.passivity`). Everything runs at 1 kHz: the derivative is a backward
difference, Q and Q·Pc⁻¹ are discretised with Tustin's rule.

:class:`TorqueController` runs one tick at a time (the runtime, against hardware or
:class:`~nmbc.control.sea.SeaPlant`); :func:`simulate` runs the same kernel in a compiled loop
against the plant.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.lib.recfunctions import structured_to_unstructured

from nmbc.control import _kernels as kern
from nmbc.control.config import ControlConfig
from nmbc.control.sea import SeaParams, SeaPlant, discretize
from nmbc.errors import ConfigError

__all__ = [
    "ControllerDesign",
    "ControllerState",
    "SimulationResult",
    "TorqueController",
    "design_gains",
    "simulate",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControllerDesign:
    """All numbers the controller kernel needs, with where they came from.

    Attributes
    ----------
    kp, kd
        Inner PD gains (Kp dimensionless, Kd in s).
    bandwidth_hz, damping_ratio
        ωc/2π and ζ of the nominal inner closed loop Pc.
    nominal_inertia, nominal_damping, stiffness
        J (kg·m²), d (N·m·s/rad) and k (N·m/rad) the controller assumes.
    q_cutoff_hz, q_damping_ratio
        The DOB's Q filter.
    f_b, f_a, q_b, q_a
        Discrete biquads (b0 b1 b2 / 1 a1 a2) of Q·Pc⁻¹ and Q.
    alpha
        DOB scaling (0 = PD only).
    dob_delay_samples
        m, ticks on the Q path.
    derivative_pole
        Pole of the first-order low-pass on the derivative (0 = none).
    sample_rate
        Hz.
    torque_limit
        N·m, clip of the motor torque command (the actuator's peak torque).
    alpha_max
        Largest passive α found by the search (``nan`` when α was given and only checked).
    """

    kp: float
    kd: float
    bandwidth_hz: float
    damping_ratio: float
    nominal_inertia: float
    nominal_damping: float
    stiffness: float
    q_cutoff_hz: float
    q_damping_ratio: float
    f_b: tuple[float, float, float]
    f_a: tuple[float, float, float]
    q_b: tuple[float, float, float]
    q_a: tuple[float, float, float]
    alpha: float
    dob_delay_samples: int
    derivative_pole: float
    sample_rate: float
    torque_limit: float
    alpha_max: float = math.nan

    @property
    def dt(self) -> float:
        """Tick, s."""
        return 1.0 / self.sample_rate

    def with_alpha(self, alpha: float) -> ControllerDesign:
        """The same design with another DOB scaling (not checked: see ``passivity``)."""
        return replace(self, alpha=float(alpha))

    def packed(self) -> np.ndarray:
        """The kernel's parameters, a ``(1,)`` record array of ``_kernels.CONTROLLER``."""
        p = np.zeros(1, dtype=kern.CONTROLLER)
        p["kff"] = 1.0 + self.kp
        p["kp"] = self.kp
        p["kd"] = self.kd
        p["fs"] = self.sample_rate
        p["da"] = self.derivative_pole
        p["f"][0, :3] = self.f_b
        p["f"][0, 3:] = self.f_a[1:]
        p["q"][0, :3] = self.q_b
        p["q"][0, 3:] = self.q_a[1:]
        p["alpha"] = self.alpha
        p["tau_limit"] = self.torque_limit
        p["dob_delay"] = self.dob_delay_samples
        return p


def _biquad(b: np.ndarray, a: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    b = np.atleast_1d(np.asarray(b, dtype=float))
    a = np.atleast_1d(np.asarray(a, dtype=float))
    b = np.concatenate([np.zeros(3 - b.size), b]) if b.size < 3 else b
    a = np.concatenate([np.zeros(3 - a.size), a]) if a.size < 3 else a
    b, a = b / a[0], a / a[0]
    return tuple(float(v) for v in b), tuple(float(v) for v in a)


def design_gains(config: ControlConfig, alpha: float = 0.0) -> ControllerDesign:
    """Gains and filters from the configuration, with the static checks (no passivity yet).

    Use :func:`nmbc.control.passivity.design_controller` for a checked design with α.

    Raises
    ------
    ConfigError
        Naming the parameter: a bandwidth the sample rate cannot carry, Kp ≤ −1, Kd < 0, a Q or
        derivative cut-off at or beyond what Tustin's rule maps sensibly.
    """
    c, a = config.controller, config.actuator
    plant = SeaParams.from_config(config)
    fs = a.sample_rate
    k = a.spring_stiffness
    J = plant.inertia if c.nominal_inertia is None else c.nominal_inertia
    d = plant.motor_damping if c.nominal_damping is None else c.nominal_damping
    if c.bandwidth_hz > fs / 10.0:
        raise ConfigError(
            f"controller.bandwidth_hz = {c.bandwidth_hz:g} Hz is beyond what a "
            f"{fs:g} Hz loop can carry (at most sample_rate/10 = {fs / 10:g} Hz)"
        )
    wc = 2.0 * math.pi * c.bandwidth_hz
    zeta = c.damping_ratio
    kp = J * wc**2 / k - 1.0 if c.kp is None else float(c.kp)
    kd = (2.0 * zeta * wc * J - d) / k if c.kd is None else float(c.kd)
    if not kp > -1.0:
        raise ConfigError(f"controller.kp = {kp:g}: the inner loop needs Kp > -1")
    if kd < 0.0:
        if c.kd is not None:
            raise ConfigError(f"controller.kd = {kd:g} s is negative: the PD loop needs Kd ≥ 0")
        zmin = d / (2.0 * wc * J)
        raise ConfigError(
            f"controller.damping_ratio = {zeta:g} gives a negative Kd = (2ζωcJ − d)/k = "
            f"{kd:.3g} s (the motor friction d = {d:g} N·m·s/rad already exceeds the damping "
            f"asked for): use damping_ratio ≥ {zmin:.3g}"
        )
    if c.q_cutoff_hz >= fs / 4.0:
        raise ConfigError(
            f"controller.q_cutoff_hz = {c.q_cutoff_hz:g} Hz must be below sample_rate/4 = "
            f"{fs / 4:g} Hz"
        )
    if c.derivative_cutoff_hz >= fs / 2.0:
        raise ConfigError(
            f"controller.derivative_cutoff_hz = {c.derivative_cutoff_hz:g} Hz must be below "
            f"the Nyquist frequency {fs / 2:g} Hz (0 disables the filter)"
        )
    # nominal inner closed loop Pc = k(1+Kp) / (J s² + (d + k Kd) s + k(1+Kp)) (= ωc²/(...))
    pc_den = np.array([J, d + k * kd, k * (1.0 + kp)])
    pc_num = k * (1.0 + kp)
    wq = 2.0 * math.pi * c.q_cutoff_hz
    q_num = np.array([0.0, 0.0, wq**2])
    q_den = np.array([1.0, 2.0 * c.q_damping_ratio * wq, wq**2])
    from scipy.signal import bilinear  # here: scipy.signal takes ~1 s to import

    qb, qa = _biquad(*bilinear(q_num, q_den, fs=fs))
    fb, fa = _biquad(*bilinear(pc_den * wq**2 / pc_num, q_den, fs=fs))
    fd = c.derivative_cutoff_hz
    pole = 0.0 if fd == 0 else math.exp(-2.0 * math.pi * fd / fs)
    return ControllerDesign(
        kp=kp,
        kd=kd,
        bandwidth_hz=c.bandwidth_hz,
        damping_ratio=zeta,
        nominal_inertia=J,
        nominal_damping=d,
        stiffness=k,
        q_cutoff_hz=c.q_cutoff_hz,
        q_damping_ratio=c.q_damping_ratio,
        f_b=fb,  # type: ignore[arg-type]
        f_a=fa,  # type: ignore[arg-type]
        q_b=qb,  # type: ignore[arg-type]
        q_a=qa,  # type: ignore[arg-type]
        alpha=float(alpha),
        dob_delay_samples=c.dob_delay_samples,
        derivative_pole=pole,
        sample_rate=fs,
        torque_limit=a.peak_torque,
    )


def new_controller_state() -> np.ndarray:
    """A torque controller's state at rest, no fault: a ``(1,)`` record array of
    ``_kernels.CONTROLLER_STATE`` (what :class:`TorqueController` and :func:`simulate` step)."""
    return np.zeros(1, dtype=kern.CONTROLLER_STATE)


@dataclass(frozen=True)
class ControllerState:
    """A snapshot of the controller's committed state (for logging and tests)."""

    fault: int
    disturbance_estimate: float
    inner_reference: float
    raw: tuple[float, ...] = field(repr=False, default=())


class TorqueController:
    """The torque controller, one tick at a time (same kernel as :func:`simulate`).

    Parameters
    ----------
    design
        A checked design (:func:`nmbc.control.passivity.design_controller`).

    Examples
    --------
    >>> ctl = TorqueController(design)                                    # doctest: +SKIP
    >>> tau_m = ctl.step(reference=-20.0, measured_spring_torque=-18.7)  # doctest: +SKIP
    """

    def __init__(self, design: ControllerDesign) -> None:
        self.design = design
        self._p = design.packed()
        self._s = new_controller_state()
        self._fault_logged = False

    def step(self, reference: float, measured_spring_torque: float) -> float:
        """Motor torque command (N·m) for a torque reference and the measured spring torque.

        A NaN or infinite input latches a fault: the command is 0 (motor torque off) until
        :meth:`reset`.
        """
        r, y = float(reference), float(measured_spring_torque)
        tau = kern._controller_one(self._p, self._s, r, y)
        # A fault makes the command 0: only then is the state's fault field worth reading
        # (a field of a record array costs numpy a few hundred ns, as much as the kernel).
        if tau == 0.0:
            fault = self.fault
            if fault != 0 and not self._fault_logged:
                log.warning("torque controller fault %d: motor command latched to 0", fault)
            self._fault_logged = fault != 0
        return float(tau)

    def run(self, references: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Commands for given sequences of references and measurements (open loop)."""
        r = np.ascontiguousarray(references, dtype=float).ravel()
        y = np.ascontiguousarray(measured, dtype=float).ravel()
        if r.shape != y.shape:
            raise ValueError(f"references has {r.shape[0]} values, measured {y.shape[0]}")
        out = np.empty_like(r)
        kern._controller_run(self._p, self._s, r, y, out)
        return out

    def reset(self) -> None:
        """Clear the state and any latched fault; the next tick starts at rest."""
        self._s[:] = new_controller_state()
        self._fault_logged = False

    @property
    def fault(self) -> int:
        """0 when running, else the fault code (see ``AssistanceFault``)."""
        return int(self._s["fault"][0])

    @property
    def state(self) -> ControllerState:
        """A snapshot of the state."""
        return ControllerState(
            fault=self.fault,
            disturbance_estimate=float(self._s["dhat"][0]),
            inner_reference=float(self._s["u"][0]),
            raw=tuple(structured_to_unstructured(self._s, dtype=float)[0].tolist()),
        )


def closed_loop_tick(
    controller: TorqueController, plant: SeaPlant, reference: float, joint_angle: float
) -> float:
    """One 1 kHz tick of the device with a simulated actuator, in one compiled call.

    Measures the spring torque, computes the motor command for ``reference`` (N·m), queues it
    and advances ``plant`` one tick while the joint moves to ``joint_angle`` (rad): the same
    arithmetic as ``controller.step(reference, plant.measure())`` followed by
    ``plant.advance(motor, joint_angle)``, without their per-call overhead (the runtime does
    this every tick). Returns the spring torque measured after the tick (N·m).
    """
    before = controller._s["fault"][0]
    d = plant._disc
    v = (float(joint_angle) - plant._theta) * plant.params.sample_rate
    measured = kern._closed_loop_one(
        controller._p, controller._s, plant._pp, d.ad, d.bd, d.cbar, d.dbar,
        plant._x, plant._pending, float(reference), v, plant._out,
    )  # fmt: skip
    plant._theta = float(joint_angle)
    if before == 0 and controller._s["fault"][0] != 0:
        log.warning("torque controller fault %d: motor command latched to 0", controller.fault)
    return float(measured)


@dataclass(frozen=True)
class SimulationResult:
    """Closed-loop simulation at the controller's rate; arrays have one value per tick.

    Attributes
    ----------
    time
        s from the start.
    reference
        Torque reference r, N·m.
    spring_torque
        True k δ at each tick, N·m (what the exoskeleton applies, as the paper measures it).
    measured_torque
        k × quantised deflection, what the controller saw.
    command
        Motor torque command computed at each tick, N·m.
    due_command
        The command due in each tick (computed ``delay_samples`` ticks earlier), N·m.
    applied_torque
        Motor torque the drive delivered (after delay and torque/speed limits), N·m.
    motor_speed
        rad/s at the output side (× gear ratio for the motor itself).
    port_torque
        Tick-average torque on the ankle (spring + parallel damping), N·m.
    disturbance_estimate
        DOB estimate d̂, N·m.
    joint_angle
        The imposed ankle angle at each tick, rad.
    """

    time: np.ndarray
    reference: np.ndarray
    spring_torque: np.ndarray
    measured_torque: np.ndarray
    command: np.ndarray
    due_command: np.ndarray
    applied_torque: np.ndarray
    motor_speed: np.ndarray
    port_torque: np.ndarray
    disturbance_estimate: np.ndarray
    joint_angle: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """Tracking error τ_s − r, N·m."""
        return self.spring_torque - self.reference

    @property
    def rmse(self) -> float:
        """Root-mean-square tracking error, N·m."""
        return float(np.sqrt(np.mean(self.error**2)))

    @property
    def max_abs_error(self) -> float:
        """Largest |τ_s − r|, N·m."""
        return float(np.max(np.abs(self.error)))

    @property
    def limited_ticks(self) -> int:
        """Ticks where the drive could not deliver the command (torque or speed limit)."""
        return int(np.count_nonzero(np.abs(self.applied_torque - self.due_command) > 1e-9))


def simulate(
    design: ControllerDesign,
    plant: SeaParams,
    reference: np.ndarray,
    joint_angle: np.ndarray,
) -> SimulationResult:
    """Run the controller against the SEA plant, compiled, one kernel call.

    Parameters
    ----------
    design
        Controller design (its sample rate must equal the plant's).
    plant
        Plant parameters.
    reference
        Torque reference per tick, N·m (e.g. the output of :class:`Assistance`).
    joint_angle
        Ankle angle per tick, rad, same length as ``reference`` (the joint moves linearly
        between ticks; it stays still after the last one).

    Returns
    -------
    SimulationResult
        Starting at rest (zero deflection, motor at rest).
    """
    r = np.ascontiguousarray(reference, dtype=float).ravel()
    q = np.ascontiguousarray(joint_angle, dtype=float).ravel()
    if r.shape != q.shape:
        raise ValueError(f"reference has {r.shape[0]} ticks, joint_angle {q.shape[0]}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(q))):
        raise ValueError("reference and joint_angle must be finite")
    if abs(design.sample_rate - plant.sample_rate) > 1e-9 * plant.sample_rate:
        raise ConfigError(
            f"controller rate {design.sample_rate:g} Hz differs from the plant's "
            f"{plant.sample_rate:g} Hz"
        )
    disc = discretize(plant)
    q_ext = np.concatenate([q, q[-1:]])
    out = np.empty((8, r.shape[0]))
    x = np.zeros(2)
    pending = np.zeros(plant.delay_samples)
    kern._simulate(
        design.packed(),
        new_controller_state(),
        plant.packed(),
        disc.ad,
        disc.bd,
        disc.cbar,
        disc.dbar,
        x,
        pending,
        r,
        q_ext,
        out,
    )
    n = r.shape[0]
    # the command applied at tick i was computed at tick i - delay (zeros before)
    due = np.concatenate([np.zeros(plant.delay_samples), out[2]])[:n]
    return SimulationResult(
        time=np.arange(n) / plant.sample_rate,
        reference=r,
        spring_torque=out[0],
        measured_torque=out[1],
        command=out[2],
        due_command=due,
        applied_torque=out[3],
        motor_speed=out[4],
        port_torque=out[6],
        disturbance_estimate=out[7],
        joint_angle=q,
    )
