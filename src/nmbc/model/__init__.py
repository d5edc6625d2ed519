"""The EMG-driven model: subject files, excitations + joint angles → joint torques.

:func:`load_subject` reads and validates a subject file (:class:`Subject`);
:class:`EmgDrivenModel` runs it offline (:meth:`~EmgDrivenModel.estimate`, or :func:`estimate`)
and streaming (:meth:`~EmgDrivenModel.stepper`, a :class:`ModelStepper`). See ``docs/model.md``.
Names are imported on first use.
"""

from nmbc._lazy import exports

__getattr__, __dir__, __all__ = exports(
    globals(),
    {
        ".band": ("TorqueBand", "ensemble_band", "estimate_band"),
        ".band_stepper": ("BandFrame", "EnsembleStepper"),
        ".ceinms": ("import_ceinms_subject", "read_ceinms_max_emg"),
        ".create": ("create_subject",),
        ".emgdriven": ("EmgDrivenModel", "Estimate", "estimate"),
        ".stepper": ("ModelState", "ModelStepper", "StepOutput"),
        ".metrics": ("SpikeRule", "compare_torques", "detect_spikes", "r_squared", "rmse"),
        ".subject": ("Subject", "load_subject", "save_subject"),
    },
)
