"""Calibration: pre-tuning of fibre and tendon lengths, then simulated annealing (Methods II-B)."""

from nmbc._lazy import exports

__getattr__, __dir__, __all__ = exports(
    globals(),
    {
        ".annealing": (
            "AnnealingProgress",
            "AnnealingResult",
            "AnnealingSettings",
            "IncrementalObjective",
            "anneal",
        ),
        ".calibrator": (
            "CalibrationResult",
            "CalibrationSettings",
            "Calibrator",
            "restrict_subject",
        ),
        ".objective": (
            "HeelStrikeRule",
            "ObjectiveSettings",
            "TorqueObjective",
            "TrialFit",
        ),
        ".parameters": (
            "PRESETS",
            "CalibrationCoordinate",
            "ParameterSpec",
            "parse_parameter_list",
            "resolve_parameters",
        ),
    },
)
