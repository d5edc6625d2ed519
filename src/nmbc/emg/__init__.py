"""EMG input stage: raw EMG → band-pass → rectification → envelope → MVC normalisation.

One chain (:class:`EmgSettings`), run zero-phase offline (:meth:`EmgProcessor.process_offline`)
or causally with carried state (:meth:`EmgProcessor.stream`), MVC peaks fitted by
:class:`MvcNormaliser`, and a channel quality report (:func:`quality_report`).
"""

from nmbc._lazy import exports

__getattr__, __dir__, __all__ = exports(
    globals(),
    {
        ".filters": (
            "ChainDesign",
            "design_chain",
            "frequency_response",
        ),
        ".mvc": (
            "MvcNormaliser",
            "MvcPeak",
            "moving_average_peak",
        ),
        ".processor": (
            "EmgProcessor",
            "EmgResult",
            "EmgStream",
            "spans_from_mask",
        ),
        ".quality": (
            "ChannelQuality",
            "QualityReport",
            "QualitySettings",
            "quality_report",
        ),
        ".recording": (
            "EmgRecording",
            "as_recording",
            "load_emg",
        ),
        ".settings": (
            "EmgSection",
            "EmgSettings",
            "load_emg_section",
            "section_from_dict",
            "settings_from_dict",
        ),
    },
)
