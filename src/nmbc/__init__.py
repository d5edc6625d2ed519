"""nmbc: neuromechanical model-based control.

EMG and joint angles in, biological joint torques out (through a person-specific, calibrated
Hill-type musculoskeletal model), then commands for a bilateral ankle exoskeleton.

The package follows the pipeline: :mod:`nmbc.io` (files and trials), :mod:`nmbc.emg` (input stage),
:mod:`nmbc.geometry` (B-spline muscle-tendon lengths and moment arms), :mod:`nmbc.muscle`
(activation and Hill-type muscle-tendon dynamics), :mod:`nmbc.model` (joint torque),
:mod:`nmbc.calibration`, :mod:`nmbc.control` (assistance and series elastic actuator),
:mod:`nmbc.runtime` (real-time loop), :mod:`nmbc.analysis`, with a thin CLI in :mod:`nmbc.cli`.
"""

from nmbc.errors import (
    ConfigError,
    DataError,
    EquilibriumError,
    MissingExtraError,
    NmbcError,
    NotCalibratedError,
    SafetyTrip,
)

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "DataError",
    "EquilibriumError",
    "MissingExtraError",
    "NmbcError",
    "NotCalibratedError",
    "SafetyTrip",
    "__version__",
]
