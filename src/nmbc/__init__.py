"""nmbc: neuromechanical model-based control.

EMG and joint angles in, biological joint torques out (through a person-specific, calibrated
Hill-type musculoskeletal model), then commands for a bilateral ankle exoskeleton.

The package follows the pipeline: :mod:`nmbc.io` (files and trials), :mod:`nmbc.emg` (input stage),
:mod:`nmbc.geometry` (B-spline muscle-tendon lengths and moment arms), :mod:`nmbc.muscle`
(activation and Hill-type muscle-tendon dynamics), :mod:`nmbc.model` (joint torque),
:mod:`nmbc.calibration`, :mod:`nmbc.control` (assistance and series elastic actuator),
:mod:`nmbc.runtime` (real-time loop), :mod:`nmbc.analysis`, with a thin CLI in :mod:`nmbc.cli`.

The names most scripts need are here, imported on first use so that ``import nmbc`` stays fast::

    import nmbc

    trial = nmbc.load_trial("walk36@19:24")  # EMG envelopes + angles (+ torques)
    subject = nmbc.load_subject("subject.toml")
    estimate = nmbc.EmgDrivenModel(subject).estimate(trial)  # joint torques, muscle states
    result = nmbc.Calibrator(nmbc.CalibrationSettings(dofs=["ankle_angle_r"])).fit(subject, [trial])
"""

from nmbc._lazy import exports

__version__ = "0.1.0"

__getattr__, __dir__, _names = exports(
    globals(),
    {
        "nmbc.errors": (
            "ConfigError",
            "DataError",
            "EquilibriumError",
            "MissingExtraError",
            "NmbcError",
            "NotCalibratedError",
            "SafetyTrip",
        ),
        "nmbc.io.trial": ("Signals", "Trial", "load_trial"),
        "nmbc.io.sto": ("read_table", "write_table"),
        "nmbc.model.subject": ("Subject", "load_subject", "save_subject"),
        "nmbc.model.emgdriven": ("EmgDrivenModel", "Estimate"),
        "nmbc.geometry.geometry": ("Geometry",),
        "nmbc.emg.recording": ("load_emg",),
        "nmbc.emg.processor": ("EmgProcessor",),
        "nmbc.emg.settings": ("EmgSettings",),
        "nmbc.calibration.calibrator": ("CalibrationSettings", "Calibrator"),
        "nmbc.analysis.pipeline": ("analyze",),
        "nmbc.analysis.recording": ("load_recording",),
        "nmbc._cache": ("clear_numba_cache",),
        "nmbc._warmup": ("warmup",),
    },
)
__all__ = [*_names, "__version__"]
