"""The simulated actuator: per side, the PD + DOB torque controller driving the simulated SEA.

Each tick, as on the device: the spring torque is measured (quantised deflection), the
controller computes the motor torque for the command, and the plant advances one tick while the
ankle (the load) moves. :meth:`SimulatedActuator.step` returns the measured spring torque.

The ankle angles arrive as frames (100 Hz for walk36) but the plant runs at 1 kHz. Held between
frames, the ankle would stand still for nine ticks and jump in the tenth, at ten times its real
speed, and the spring would take impulses no ankle produces. So the load moves linearly to each
new frame's angle over the frame interval (the median of the last eight, in ticks, robust to
frames arriving in bursts and to an ankle standing still), one frame late, as an interpolation
must be: the simulated person's motion is not a control input, so the delay costs nothing.

The plants are built with the actuator, not at the first tick: building one discretises the
plant (``scipy.linalg.expm``, about 16 ms), which inside the loop would stall it past the
assistance's input-age limit. The plant depends on the joint's motion only (its speed), so it is
driven with the angle relative to the first one seen: the ankle does not appear to jump from
zero at the first tick.

Every side's controller and plant state are rows of arrays held here (each side's
:class:`~nmbc.control.TorqueController` and :class:`~nmbc.control.SeaPlant` work on views of
them); one compiled call (:func:`nmbc.runtime._kernels._actuator_tick`) steps every side, the
same call the compiled command path makes.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from os import PathLike

import numpy as np

from nmbc.control.config import load_control_config
from nmbc.control.controller import ControllerDesign, TorqueController
from nmbc.control.passivity import design_controller
from nmbc.control.sea import SeaParams, SeaPlant
from nmbc.errors import ConfigError
from nmbc.runtime import _kernels as rk

__all__ = ["SimulatedActuator", "build_actuator"]

log = logging.getLogger(__name__)

N_INTERVALS = 8  # frame intervals kept for the median (ticks)


class SimulatedActuator:
    """Controllers and simulated SEAs of the assisted sides (see the module docstring).

    Parameters
    ----------
    dof_names
        The assisted coordinates, in the order of the commands and angles given to
        :meth:`step`.
    design
        The torque controller's design (one controller per side).
    plant
        The SEA's parameters (one plant per side); its sample rate is the tick rate.
    """

    def __init__(
        self, dof_names: Sequence[str], design: ControllerDesign, plant: SeaParams
    ) -> None:
        self.dof_names = tuple(dof_names)
        n = len(self.dof_names)
        controllers = [TorqueController(design) for _ in range(n)]
        plants = [SeaPlant(plant, joint_angle=0.0) for _ in range(n)]
        self.sample_rate = float(plant.sample_rate)
        # The state the kernel steps, one row per side (the objects above work on views).
        # Parameters and states of the controllers and plants: (n,) record arrays.
        self._c_p = np.ascontiguousarray(np.concatenate([c._p for c in controllers]))
        self._c_s = np.ascontiguousarray(np.concatenate([c._s for c in controllers]))
        self._p_pp = np.ascontiguousarray(np.concatenate([p._pp for p in plants]))
        self._p_ad = np.ascontiguousarray(np.stack([p._disc.ad for p in plants]), dtype=float)
        self._p_bd = np.ascontiguousarray(np.stack([p._disc.bd for p in plants]), dtype=float)
        self._p_cbar = np.ascontiguousarray(np.stack([p._disc.cbar for p in plants]), dtype=float)
        self._p_dbar = np.ascontiguousarray(np.stack([p._disc.dbar for p in plants]), dtype=float)
        self._p_x = np.ascontiguousarray(np.vstack([p._x for p in plants]))
        self._p_pending = np.ascontiguousarray(
            np.vstack([p._pending for p in plants]).reshape(n, -1)
        )
        self._p_out = np.ascontiguousarray(np.vstack([p._out for p in plants]))
        for k, (c, p) in enumerate(zip(controllers, plants, strict=True)):
            c._s = self._c_s[k : k + 1]
            p._x, p._pending, p._out = self._p_x[k], self._p_pending[k], self._p_out[k]
        # The load between frames (rad, relative to the first frame), one record per side,
        # and where the interpolation stands.
        self._load = np.zeros(n, dtype=rk.LOAD)
        self._intervals = np.zeros(N_INTERVALS)  # ticks between recent frames
        self._tracker = np.zeros(1, dtype=rk.LOAD_TRACKER)
        self._out = np.zeros(n)
        self._state = self._arrays()  # the kernel's state arguments
        self._warm = tuple(x.copy() for x in self._state)  # scratch twins for warm_up()
        self._zeros = np.zeros(n)
        self.warm_up()  # compiles the kernel now

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (
            self._c_p, self._c_s, self._p_pp, self._p_ad, self._p_bd, self._p_cbar,
            self._p_dbar, self._p_x, self._p_pending, self._p_out, self._load, self._intervals,
            self._tracker,
        )  # fmt: skip

    def step(self, command: np.ndarray, angles: np.ndarray, dt: float) -> np.ndarray:
        """One tick: command (N·m) and the newest ankle angles (rad) in, measured spring
        torque (N·m) out (``dt`` is the plant's own period). Both are float64 arrays of one
        value per side (the loop's own buffers: no conversion here, it would cost more than
        the tick)."""
        rk._actuator_tick(*self._state, command, angles, self._out)
        return self._out

    def warm_up(self) -> None:
        """Step scratch twins at rest (touches :meth:`step`'s code; this one's state is
        untouched; see ``RealtimeLoop.warm_up``)."""
        rk._actuator_tick(*self._warm, self._zeros, self._zeros, self._zeros.copy())

    @property
    def tick_spring_torque(self) -> np.ndarray:
        """Per side, the spring torque averaged over the last tick, N·m (a copy)."""
        return self._p_out[:, 1].copy()

    @property
    def load_position(self) -> np.ndarray:
        """Per side, where the simulated ankle is, relative to the first frame, rad (a copy)."""
        return self._load["pos"].copy()

    def compiled_parts(self) -> rk.Actuator:
        """The live state arrays for the compiled command path (it steps this memory: no
        write-back needed)."""
        return rk.Actuator(*self._arrays(), self._out)


def build_actuator(
    dof_names: Sequence[str],
    *,
    period: float,
    config: str | PathLike[str] | None = None,
    design: ControllerDesign | None = None,
) -> SimulatedActuator:
    """PD + DOB controller driving the simulated series elastic actuator, per side.

    The controller design (gains, DOB α for passivity) comes from ``nmbc.control``'s
    ``design_controller`` on the shipped ``sea.toml`` overridden by ``config`` (or is
    ``design``, already made from the same configuration); its sample rate must be the loop's.
    """
    cfg = load_control_config(config)
    rate = float(cfg.actuator.sample_rate)
    if abs(rate * period - 1.0) > 1e-9:
        raise ConfigError(
            f"the actuator's sample_rate ({rate:g} Hz) differs from the loop's rate "
            f"({1.0 / period:g} Hz): set one to the other"
        )
    if design is None:
        design, report = design_controller(cfg)
        log.info("actuator controller: alpha %.3f, passive %s", design.alpha, report.passive)
    return SimulatedActuator(dof_names, design, SeaParams.from_config(cfg))
