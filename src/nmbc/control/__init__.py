"""Assistance and low-level torque control of the series elastic ankle actuator.

* :mod:`~nmbc.control.assistance`: support ratio × biological torque, ±limit, rate limit,
  latched faults (OpenSim signs: plantarflexion negative, the command has the same sign).
* :mod:`~nmbc.control.sea`: the SEA plant (paper's values + stated assumptions), exact per tick.
* :mod:`~nmbc.control.controller`: inner PD with feedforward + DOB, one tick at a time
  (:class:`TorqueController`) or compiled against the plant (:func:`simulate`).
* :mod:`~nmbc.control.passivity`: sampled-loop frequency responses (python-control, the
  ``control`` extra), passivity, the α search, :func:`design_controller`.
* :mod:`~nmbc.control.profile`, :mod:`~nmbc.control.check`: walking profiles and
  ``nmbc control check``.

See ``docs/control.md``.
"""

from nmbc.control.assistance import (
    Assistance,
    AssistanceFault,
    AssistanceParams,
    AssistanceState,
    BilateralAssistance,
)
from nmbc.control.config import ControlConfig, default_config_path, load_control_config
from nmbc.control.controller import (
    ControllerDesign,
    SimulationResult,
    TorqueController,
    closed_loop_tick,
    design_gains,
    simulate,
)
from nmbc.control.passivity import PassivityReport, check_passivity, design_controller
from nmbc.control.sea import SeaParams, SeaPlant, SeaState, discretize


def __getattr__(name: str) -> object:
    # Deprecated names (renamed by issue 18: they collided with nmbc.runtime's).
    if name == "Fault":
        from nmbc.control import assistance

        return assistance.__getattr__("Fault")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Assistance",
    "AssistanceFault",
    "AssistanceParams",
    "AssistanceState",
    "BilateralAssistance",
    "ControlConfig",
    "ControllerDesign",
    "PassivityReport",
    "SeaParams",
    "SeaPlant",
    "SeaState",
    "SimulationResult",
    "TorqueController",
    "check_passivity",
    "closed_loop_tick",
    "default_config_path",
    "design_controller",
    "design_gains",
    "discretize",
    "load_control_config",
    "simulate",
]
