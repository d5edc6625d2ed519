"""Series elastic actuator (SEA) plant of one ankle module, with the human ankle as its load.

Model (all quantities at the output, i.e. motor side reflected through the 1:100 harmonic
drive; angles in rad, torques in N·m)::

    δ  = θ_m − θ_j                                spring deflection
    J ω̇_m = τ_m − τ_c(ω_m) − d ω_m − k δ − b_s (ω_m − ω_j)
    τ_s = k δ                                     spring torque, measured from δ (as on the device)
    τ_port = k δ + b_s (ω_m − ω_j)                torque the actuator applies to the ankle

with J the reflected inertia, d the motor-side viscous friction, b_s a damping parallel to the
spring, τ_c a smoothed Coulomb friction, and the joint angle θ_j imposed by the person (the
recorded ankle angle: the ankle is a motion source, the exoskeleton does not change it). Signs
follow OpenSim: positive τ_s dorsiflexes the foot; plantarflexion assistance is negative.

Between ticks the motor torque is held (zero-order hold) and the joint moves at constant speed,
so one tick is solved exactly with matrix exponentials (:func:`discretize`); the drive's
torque limit (peak torque, falling to zero near the maximum output speed) and the Coulomb
friction are evaluated at the start of each tick. With the output locked (ω_j = 0, b_s = 0)
the plant is P(s) = k / (J s² + d s + k).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nmbc.control import _kernels as kern
from nmbc.control.config import ControlConfig

__all__ = ["Discretization", "SeaParams", "SeaPlant", "SeaState", "discretize"]


@dataclass(frozen=True)
class SeaParams:
    """Physical parameters of the SEA (see ``data/control/sea.toml`` for their sources).

    Attributes
    ----------
    stiffness
        k, N·m/rad.
    inertia
        J, kg·m², motor + gear reflected to the output.
    motor_damping
        d, N·m·s/rad.
    spring_damping
        b_s, N·m·s/rad, in parallel with the spring.
    coulomb_friction
        N·m, and its smoothing width ``coulomb_smoothing`` in rad/s.
    peak_torque
        N·m, the drive's torque limit.
    max_output_speed
        rad/s, and ``speed_limit_band`` (rad/s) over which the available torque in the
        direction of motion falls to zero below it.
    gear_ratio
        Motor turns per output turn (used to report motor-side figures).
    sample_rate
        Hz.
    delay_samples
        Ticks between sampling the spring and applying the command computed from it.
    encoder_bits
        Resolution of the deflection encoder (0 = the measurement is exact).
    """

    stiffness: float = 1534.0
    inertia: float = 0.1
    motor_damping: float = 1.0
    spring_damping: float = 0.5
    coulomb_friction: float = 0.5
    coulomb_smoothing: float = 0.02
    peak_torque: float = 100.0
    max_output_speed: float = 5.0
    speed_limit_band: float = 0.5
    gear_ratio: float = 100.0
    sample_rate: float = 1000.0
    delay_samples: int = 1
    encoder_bits: int = 20

    @classmethod
    def from_config(cls, config: ControlConfig) -> SeaParams:
        """Parameters from ``[actuator]`` and ``[assumptions]``."""
        a, s = config.actuator, config.assumptions
        return cls(
            stiffness=a.spring_stiffness,
            inertia=s.reflected_inertia,
            motor_damping=s.motor_damping,
            spring_damping=s.spring_damping,
            coulomb_friction=s.coulomb_friction,
            coulomb_smoothing=s.coulomb_smoothing,
            peak_torque=a.peak_torque,
            max_output_speed=a.max_output_speed,
            speed_limit_band=s.speed_limit_band,
            gear_ratio=a.gear_ratio,
            sample_rate=a.sample_rate,
            delay_samples=s.delay_samples,
            encoder_bits=a.deflection_encoder_bits,
        )

    @property
    def dt(self) -> float:
        """Tick, s."""
        return 1.0 / self.sample_rate

    @property
    def deflection_step(self) -> float:
        """Deflection encoder step in rad (0 when not quantised)."""
        return 0.0 if self.encoder_bits == 0 else 2.0 * math.pi / 2.0**self.encoder_bits

    @property
    def locked_resonance_hz(self) -> float:
        """Natural frequency of the plant with the output locked, √(k/J)/2π."""
        return math.sqrt(self.stiffness / self.inertia) / (2.0 * math.pi)

    def continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Continuous model ``(A, B, C, D)``: state [δ, ω_m], inputs [τ_m, ω_j],
        outputs [τ_s, τ_port]."""
        k, J = self.stiffness, self.inertia
        d, b = self.motor_damping, self.spring_damping
        A = np.array([[0.0, 1.0], [-k / J, -(d + b) / J]])
        B = np.array([[0.0, -1.0], [1.0 / J, b / J]])
        C = np.array([[k, 0.0], [k, b]])
        D = np.array([[0.0, 0.0], [0.0, -b]])
        return A, B, C, D

    def packed(self) -> np.ndarray:
        """The kernel's parameters, a ``(1,)`` record array of ``_kernels.PLANT``."""
        p = np.zeros(1, dtype=kern.PLANT)
        p["k"] = self.stiffness
        p["coulomb"] = self.coulomb_friction
        p["coulomb_w"] = self.coulomb_smoothing
        p["peak"] = self.peak_torque
        p["w_max"] = self.max_output_speed
        p["band"] = self.speed_limit_band
        p["quant"] = self.deflection_step
        p["fs"] = self.sample_rate
        return p


@dataclass(frozen=True)
class Discretization:
    """Exact one-tick solution of the linear plant for held inputs.

    ``x[n+1] = ad x[n] + bd u[n]``; the tick averages of [τ_s, τ_port] over [t_n, t_n+1) are
    ``cbar x[n] + dbar u[n]`` (u = [τ_m − τ_c, ω_j]). Pairing the held joint speed with the
    tick-average port torque gives exactly the energy that crosses the port in the tick.
    """

    ad: np.ndarray
    bd: np.ndarray
    cbar: np.ndarray
    dbar: np.ndarray
    dt: float


def discretize(params: SeaParams) -> Discretization:
    """Zero-order-hold discretization of :meth:`SeaParams.continuous` with tick averages."""
    A, B, C, D = params.continuous()
    T = params.dt
    n = A.shape[0]
    M = np.zeros((3 * n, 3 * n))
    M[:n, :n] = A * T
    M[:n, n : 2 * n] = np.eye(n) * T
    M[n : 2 * n, 2 * n :] = np.eye(n) * T
    from scipy.linalg import expm  # here: scipy.linalg takes 0.4 s to import

    E = expm(M)
    ad = np.ascontiguousarray(E[:n, :n])  # C order, as the kernels' other callers pass it
    g1 = E[:n, n : 2 * n]  # ∫0^T e^{As} ds
    g2 = E[:n, 2 * n :]  # ∫0^T ∫0^s e^{Ar} dr ds
    bd = g1 @ B
    cbar = C @ g1 / T
    dbar = C @ g2 @ B / T + D
    return Discretization(ad=ad, bd=bd, cbar=cbar, dbar=dbar, dt=T)


@dataclass(frozen=True)
class SeaState:
    """Plant state: spring deflection (rad), motor speed (rad/s, output side), and the
    commands (N·m) computed but not yet applied, oldest first."""

    deflection: float = 0.0
    motor_speed: float = 0.0
    pending: tuple[float, ...] = field(default_factory=tuple)


class SeaPlant:
    """The simulated actuator, one tick at a time (the runtime's stand-in for the hardware).

    Each tick: :meth:`measure` gives the spring torque as the device would (from the
    quantised deflection), the controller computes a command, and :meth:`advance` applies the
    command that is due (after ``delay_samples`` ticks) while the joint moves to its next angle.

    Parameters
    ----------
    params
        Physical parameters.
    joint_angle
        Initial joint angle, rad.
    """

    def __init__(self, params: SeaParams, joint_angle: float = 0.0) -> None:
        self.params = params
        self._disc = discretize(params)
        self._pp = params.packed()
        self._x = np.zeros(2)
        self._pending = np.zeros(params.delay_samples)
        self._out = np.zeros(3)
        self._theta = float(joint_angle)

    def measure(self) -> float:
        """Spring torque the device measures now (N·m, quantised deflection × k)."""
        return float(kern._plant_measure(self._pp, self._x))

    @property
    def spring_torque(self) -> float:
        """The true spring torque k δ now, N·m."""
        return float(self.params.stiffness * self._x[0])

    def advance(self, command: float, joint_angle: float) -> float:
        """Queue ``command`` (N·m), apply the one due, move the joint to ``joint_angle`` (rad)
        over one tick. Returns the motor torque applied during the tick."""
        nd = self._pending.shape[0]
        if nd:
            applied = self._pending[0]
            self._pending[:-1] = self._pending[1:]
            self._pending[-1] = command
        else:
            applied = command
        v = (float(joint_angle) - self._theta) * self.params.sample_rate
        d = self._disc
        kern._plant_advance(
            self._pp, d.ad, d.bd, d.cbar, d.dbar, self._x, float(applied), v, self._out
        )
        self._theta = float(joint_angle)
        return float(self._out[0])

    @property
    def state(self) -> SeaState:
        """A snapshot of the plant state."""
        return SeaState(float(self._x[0]), float(self._x[1]), tuple(self._pending.tolist()))

    @property
    def last_port_torque(self) -> float:
        """Average torque on the ankle over the last tick, N·m."""
        return float(self._out[2])
