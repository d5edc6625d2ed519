"""Analysis of assisted vs non-assisted walking: gait cycles, statistics, Table 1, figures, report.

See ``docs/analysis.md`` for the recording format and the exact definitions.
"""

from nmbc._lazy import exports

__getattr__, __dir__, __all__ = exports(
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
            "Recording",
            "RecordingMeta",
            "Segment",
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
