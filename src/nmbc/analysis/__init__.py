"""Analysis of assisted vs non-assisted walking: gait cycles, statistics, Table 1, figures, report.

See ``docs/analysis.md`` for the recording format and the exact definitions.
"""

from nmbc.analysis.gait import (
    EventAgreement,
    GaitCycles,
    GaitEvents,
    compare_events,
    cycles_from_events,
    grf_heel_strikes,
    knee_events,
    resample_cycles,
    segment_trial,
)
from nmbc.analysis.metrics import (
    CycleData,
    GaitOptions,
    cycle_data,
    iqr_inliers,
    rms,
    segment_inliers,
)
from nmbc.analysis.pipeline import (
    ALL,
    Analysis,
    AnalysisOptions,
    BetweenSubjects,
    Column,
    Comparison,
    analyze,
    between_subjects,
)
from nmbc.analysis.recording import (
    ConditionSpan,
    RecordingMeta,
    WalkingRecording,
    load_conditions,
    load_recording,
    load_recordings,
)
from nmbc.analysis.stats import (
    EffectSize,
    TestOutcome,
    bonferroni_threshold,
    compare_samples,
    effect_size,
    mixed_model_test,
    percent_change,
)

__all__ = [
    "ALL",
    "Analysis",
    "AnalysisOptions",
    "BetweenSubjects",
    "Column",
    "Comparison",
    "ConditionSpan",
    "CycleData",
    "EffectSize",
    "EventAgreement",
    "GaitCycles",
    "GaitEvents",
    "GaitOptions",
    "RecordingMeta",
    "TestOutcome",
    "WalkingRecording",
    "analyze",
    "between_subjects",
    "bonferroni_threshold",
    "compare_events",
    "compare_samples",
    "cycle_data",
    "cycles_from_events",
    "effect_size",
    "grf_heel_strikes",
    "iqr_inliers",
    "knee_events",
    "load_conditions",
    "load_recording",
    "load_recordings",
    "mixed_model_test",
    "percent_change",
    "resample_cycles",
    "rms",
    "segment_inliers",
    "segment_trial",
]


def __getattr__(name: str):
    # The former names (Recording, Segment) still work, with a DeprecationWarning.
    import warnings

    from nmbc.analysis import recording

    new = recording._RENAMED.get(name)
    if new is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"nmbc.analysis.{name} is now {new}", DeprecationWarning, stacklevel=2)
    return getattr(recording, new)
