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

from typing import Any

from nmbc._lazy import exports

_getattr, __dir__, __all__ = exports(
    globals(),
    {
        ".assistance": (
            "Assistance",
            "AssistanceFault",
            "AssistanceParams",
            "AssistanceState",
            "BilateralAssistance",
        ),
        ".band_rule": ("BandRule", "band_scale"),
        ".config": (
            "ControlConfig",
            "default_config_path",
            "load_control_config",
        ),
        ".controller": (
            "ControllerDesign",
            "SimulationResult",
            "TorqueController",
            "closed_loop_tick",
            "design_gains",
            "simulate",
        ),
        ".passivity": (
            "PassivityReport",
            "check_passivity",
            "design_controller",
        ),
        ".sea": (
            "SeaParams",
            "SeaPlant",
            "SeaState",
            "discretize",
        ),
    },
)


def __getattr__(name: str) -> Any:
    # Deprecated names (renamed by issue 18: they collided with nmbc.runtime's).
    if name == "Fault":
        from nmbc.control import assistance

        return assistance.__getattr__("Fault")
    return _getattr(name)
