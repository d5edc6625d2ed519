"""EMG input stage: raw EMG → band-pass → rectification → envelope → MVC normalisation.

One chain (:class:`EmgSettings`), run zero-phase offline (:meth:`EmgProcessor.process_offline`)
or causally with carried state (:meth:`EmgProcessor.stream`), MVC peaks fitted by
:class:`MvcNormaliser`, and a channel quality report (:func:`quality_report`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Names load on first use (PEP 562): the filters and the compiled chain pull in scipy.signal
# and numba (seconds on a cold start), which reading a trial's envelopes does not need.
_WHERE = {
    "ChainDesign": "filters",
    "design_chain": "filters",
    "frequency_response": "filters",
    "MvcNormaliser": "mvc",
    "MvcPeak": "mvc",
    "moving_average_peak": "mvc",
    "EmgProcessor": "processor",
    "EmgResult": "processor",
    "EmgStream": "processor",
    "spans_from_mask": "processor",
    "ChannelQuality": "quality",
    "QualityReport": "quality",
    "QualitySettings": "quality",
    "quality_report": "quality",
    "EmgRecording": "recording",
    "as_recording": "recording",
    "load_emg": "recording",
    "EmgSection": "settings",
    "EmgSettings": "settings",
    "load_emg_section": "settings",
    "section_from_dict": "settings",
    "settings_from_dict": "settings",
}

if TYPE_CHECKING:
    from nmbc.emg.filters import ChainDesign, design_chain, frequency_response
    from nmbc.emg.mvc import MvcNormaliser, MvcPeak, moving_average_peak
    from nmbc.emg.processor import EmgProcessor, EmgResult, EmgStream, spans_from_mask
    from nmbc.emg.quality import ChannelQuality, QualityReport, QualitySettings, quality_report
    from nmbc.emg.recording import EmgRecording, as_recording, load_emg
    from nmbc.emg.settings import (
        EmgSection,
        EmgSettings,
        load_emg_section,
        section_from_dict,
        settings_from_dict,
    )

__all__ = [
    "ChainDesign",
    "ChannelQuality",
    "EmgProcessor",
    "EmgRecording",
    "EmgResult",
    "EmgSection",
    "EmgSettings",
    "EmgStream",
    "MvcNormaliser",
    "MvcPeak",
    "QualityReport",
    "QualitySettings",
    "as_recording",
    "design_chain",
    "frequency_response",
    "load_emg",
    "load_emg_section",
    "moving_average_peak",
    "quality_report",
    "section_from_dict",
    "settings_from_dict",
    "spans_from_mask",
]


def __getattr__(name: str) -> Any:
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'nmbc.emg' has no attribute '{name}'")
    value = getattr(importlib.import_module(f"nmbc.emg.{mod}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
