"""Analysis of assisted vs non-assisted walking: gait cycles, statistics, Table 1, figures, report.

See ``docs/analysis.md`` for the recording format and the exact definitions.
"""

from typing import Any

from nmbc._lazy import exports

_lazy_getattr, __dir__, __all__ = exports(
    globals(),
    {
        ".gait": (
            "EventAgreement",
            "GaitCycles",
            "GaitEvents",
            "compare_events",
            "cycles_from_events",
            "grf_heel_strikes",
            "knee_events",
            "resample_cycles",
            "segment_trial",
        ),
        ".metrics": (
            "CycleData",
            "GaitOptions",
            "cycle_data",
            "iqr_inliers",
            "rms",
            "segment_inliers",
        ),
        ".pipeline": (
            "ALL",
            "Analysis",
            "AnalysisOptions",
            "Column",
            "Comparison",
            "analyze",
            "BetweenSubjects",
            "between_subjects",
        ),
        ".recording": (
            "ConditionSpan",
            "RecordingMeta",
            "WalkingRecording",
            "load_conditions",
            "load_recording",
            "load_recordings",
        ),
        ".stats": (
            "TestOutcome",
            "bonferroni_threshold",
            "compare_samples",
            "mixed_model_test",
            "percent_change",
            "EffectSize",
            "effect_size",
        ),
    },
)

#: Former names (one meaning per name: ``nmbc.runtime`` has a ``Recording`` of its own, the
#: virtual protocol a ``Segment``); they still work, with a DeprecationWarning.
_RENAMED = {"Recording": "WalkingRecording", "Segment": "ConditionSpan"}


def __getattr__(name: str) -> Any:
    new = _RENAMED.get(name)
    if new is None:
        return _lazy_getattr(name)
    import warnings

    warnings.warn(f"nmbc.analysis.{name} is now {new}", DeprecationWarning, stacklevel=2)
    return _lazy_getattr(new)
