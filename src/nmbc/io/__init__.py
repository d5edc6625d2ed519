"""Files and trials: OpenSim tables, OpenSim models (optional extra), trials on one time base."""

from nmbc._lazy import exports

__getattr__, __dir__, __all__ = exports(
    globals(),
    {
        ".sto": (
            "Table",
            "canonical_label",
            "is_translational_label",
            "read_table",
            "write_table",
        ),
        ".trial": (
            "Signals",
            "Trial",
            "TrialSpec",
            "load_trial",
            "parse_trial_spec",
            "TrialFile",
            "read_trial_file",
        ),
    },
)
