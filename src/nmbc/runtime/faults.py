"""Faults: why the command was latched to zero, and the record of one.

:class:`FaultCause` names every cause (``docs/runtime.md``, *Safety*); :class:`Fault` is what the
safety monitor records when it trips (time, cause, stream, channel, the sample's time stamp).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

__all__ = ["CONDITIONS", "Fault", "FaultCause"]


class FaultCause(StrEnum):
    """Why the command was latched to zero."""

    NONFINITE = "nonfinite_sample"
    SILENT = "stream_silent"
    DROPPED = "dropped_samples"
    TIMESTAMPS = "timestamps_not_increasing"
    ANGLE_RANGE = "angle_out_of_range"
    EMG_SATURATED = "emg_saturated"
    EMG_DISCONNECTED = "emg_disconnected"
    ESTIMATE_JUMP = "estimate_jump"
    ESTIMATE_NONFINITE = "estimate_nonfinite"
    MODEL_ERROR = "model_error"
    COMMAND_NONFINITE = "command_nonfinite"
    ASSISTANCE = "assistance_fault"
    STAGE_ERROR = "stage_error"
    OPERATOR = "operator"
    STREAM_RECONNECTED = "stream_reconnected"
    STREAM_CHANGED = "stream_changed"
    RATE_MISMATCH = "rate_mismatch"


# Faults that describe a condition which can persist; a reset is refused while one is present.
# The others are events (a gap, a jump): over as soon as they happen.
CONDITIONS = {
    FaultCause.NONFINITE,
    FaultCause.SILENT,
    FaultCause.ANGLE_RANGE,
    FaultCause.EMG_SATURATED,
    FaultCause.EMG_DISCONNECTED,
    FaultCause.ESTIMATE_NONFINITE,
    FaultCause.RATE_MISMATCH,
}


@dataclass(frozen=True)
class Fault:
    """One recorded fault.

    Attributes
    ----------
    time
        Local clock time (s) when it was detected.
    cause
        What happened.
    stream
        The stream or stage: an input stream's name, ``"excitations"``, ``"model"``,
        ``"assistance"`` or ``"operator"``.
    detail
        A sentence for people, with the numbers.
    channel
        Channel, coordinate or degree of freedom, if one is to blame.
    sample_time
        Time stamp (s) of the offending sample, if any.
    """

    time: float
    cause: FaultCause
    stream: str
    detail: str
    channel: str | None = None
    sample_time: float | None = None

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            "time": self.time,
            "cause": str(self.cause),
            "stream": self.stream,
            "channel": self.channel,
            "sample_time": self.sample_time,
            "detail": self.detail,
        }
