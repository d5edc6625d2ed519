"""Files and trials: OpenSim tables, OpenSim models (optional extra), trials on one time base."""

from nmbc.io.sto import Table, canonical_label, is_translational_label, read_table, write_table
from nmbc.io.trial import (
    Signals,
    Trial,
    TrialFile,
    TrialSpec,
    load_trial,
    parse_trial_spec,
    read_trial_file,
)

__all__ = [
    "Signals",
    "Table",
    "Trial",
    "TrialFile",
    "TrialSpec",
    "canonical_label",
    "is_translational_label",
    "load_trial",
    "parse_trial_spec",
    "read_table",
    "read_trial_file",
    "write_table",
]
