"""What a run reports: a live :class:`LoopStatus` and the final :class:`LoopReport`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from nmbc.runtime.faults import Fault
from nmbc.runtime.stats import DurationSummary

__all__ = ["LoopReport", "LoopStatus"]


@dataclass(frozen=True)
class LoopStatus:
    """A snapshot for a live display (refreshed every ``status_interval_s``)."""

    elapsed_s: float
    ticks: int
    rate_hz: float
    missed: int
    missed_fraction: float
    latency_p50_ms: float
    latency_p99_ms: float
    model_p99_us: float
    model_updates: int
    tripped: bool
    n_faults: int
    last_fault: str
    command: tuple[float, ...]
    biological: tuple[float, ...]
    stopping: bool


@dataclass(frozen=True)
class LoopReport:
    """What a run did and how well it kept time.

    Attributes
    ----------
    duration_s
        From the first tick to the last, s.
    ticks
        Ticks run.
    rate_hz, target_rate_hz
        Achieved (ticks / duration) and requested tick rates.
    missed_deadlines
        Ticks that ended after their deadline, plus slots skipped after an overrun.
    missed_fraction
        ``missed_deadlines / (ticks + skipped_ticks)``.
    skipped_ticks
        Slots skipped after overruns.
    tick, model, latency, wake_late
        Durations (s): work per tick; one model step; newest input time stamp to command;
        wake-up after the scheduled start.
    model_updates, model_rate_hz, model_mode
        Estimates made, their mean rate, and how the model was scheduled.
    samples
        Per input stream: samples received and samples judged missing.
    faults
        Every fault, in order.
    tripped_at_end
        Whether the command was latched to zero at the end.
    stopped_by
        ``"duration"``, ``"SIGINT"``, ``"SIGTERM"``, ``"request"``...
    ramp_down_s
        Time from the stop request to a zero command.
    resets
        Fault resets accepted.
    stale_emg_frames
        Joint-angle frames estimated with an EMG sample older than their own time (the EMG of
        their time had not arrived within ``sync_timeout_s``).
    discarded_at_start
        Samples waiting in the sources when the run started, dropped (``discard_backlog``).
    """

    duration_s: float
    ticks: int
    rate_hz: float
    target_rate_hz: float
    missed_deadlines: int
    missed_fraction: float
    skipped_ticks: int
    tick: DurationSummary
    model: DurationSummary
    latency: DurationSummary
    wake_late: DurationSummary
    model_updates: int
    model_rate_hz: float
    model_mode: str
    samples: dict[str, dict[str, int]]
    faults: tuple[Fault, ...]
    tripped_at_end: bool
    stopped_by: str
    ramp_down_s: float
    resets: int = 0
    stale_emg_frames: int = 0
    discarded_at_start: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (durations in µs for compute, ms for latency)."""
        return {
            "duration_s": self.duration_s,
            "ticks": self.ticks,
            "rate_hz": self.rate_hz,
            "target_rate_hz": self.target_rate_hz,
            "missed_deadlines": self.missed_deadlines,
            "missed_percent": 100.0 * self.missed_fraction,
            "skipped_ticks": self.skipped_ticks,
            "tick_compute": self.tick.to_dict(1e6, "us"),
            "model_compute": self.model.to_dict(1e6, "us"),
            "latency": self.latency.to_dict(1e3, "ms"),
            "wake_late": self.wake_late.to_dict(1e6, "us"),
            "model_updates": self.model_updates,
            "model_rate_hz": self.model_rate_hz,
            "model_mode": self.model_mode,
            "samples": self.samples,
            "faults": [f.to_dict() for f in self.faults],
            "tripped_at_end": self.tripped_at_end,
            "stopped_by": self.stopped_by,
            "ramp_down_s": self.ramp_down_s,
            "resets": self.resets,
            "stale_emg_frames": self.stale_emg_frames,
            "discarded_at_start": self.discarded_at_start,
            **self.extra,
        }
