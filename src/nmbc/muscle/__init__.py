"""Muscle-tendon dynamics: force curves, activation and Hill-type muscle-tendon units.

The hot loops are the compiled kernels of :mod:`nmbc.muscle._kernels`; the objects here validate
inputs and hold parameters (see ``docs/model.md``).
"""

from nmbc._lazy import exports

__getattr__, __dir__, __all__ = exports(
    globals(),
    {
        ".activation": (
            "activation_trajectory",
            "exponential_activation",
            "neural_recursion",
        ),
        ".curves": (
            "ACTIVE_FORCE_LENGTH",
            "CEINMS_TENDON_POINTS",
            "FORCE_VELOCITY",
            "PASSIVE_FORCE_LENGTH",
            "CurveSet",
            "PiecewiseCubic",
            "fmm_spline",
            "pchip_spline",
            "tendon_force",
            "tendon_stiffness",
        ),
        ".mtu": (
            "STATUS_BITS",
            "MuscleTendonOptions",
            "MuscleTendonParams",
            "MuscleTendonTrajectory",
            "MuscleTendonUnits",
            "describe_status",
        ),
    },
)
