"""The real-time runtime: a 1 kHz loop over LSL streams, crash-safe recording, fail-safe behaviour.

:class:`Session` is what ``nmbc run`` runs: a subject, the names of its streams, a support ratio,
safety settings and a recording folder in, a report out (``docs/runtime.md``). Modules:
:mod:`~nmbc.runtime.session` (the session), :mod:`~nmbc.runtime.loop` (the loop),
:mod:`~nmbc.runtime.schedule` (its deadline grid), :mod:`~nmbc.runtime.frames` (frame matching),
:mod:`~nmbc.runtime.compiled` (the compiled command path), :mod:`~nmbc.runtime.protocols` (what
the loop needs from the other stages), :mod:`~nmbc.runtime.stages` and
:mod:`~nmbc.runtime.actuator` (the real stages behind them), :mod:`~nmbc.runtime.safety` (fault
detection), :mod:`~nmbc.runtime.guard` (the command's last guard),
:mod:`~nmbc.runtime.recording` (append-only recording, reader, export to ``.sto``),
:mod:`~nmbc.runtime.lsl` (pylsl inlets and outlets; ``stream`` extra),
:mod:`~nmbc.runtime.simulated` (a simulated clock and streams), :mod:`~nmbc.runtime.replay` (a
trial as LSL streams), :mod:`~nmbc.runtime.align` (online vs offline comparison). pylsl is
imported only when a stream is opened.
"""

from nmbc.runtime.clock import MonotonicClock
from nmbc.runtime.faults import Fault, FaultCause
from nmbc.runtime.guard import CommandGuard
from nmbc.runtime.loop import AuxInput, RealtimeLoop
from nmbc.runtime.loop_config import LoopConfig
from nmbc.runtime.protocols import (
    Actuator,
    AssistanceStage,
    Clock,
    EmgStage,
    SampleSink,
    SampleSource,
    TorqueModel,
)
from nmbc.runtime.recording import (
    RecordingWriter,
    export_recording,
    read_recording,
)
from nmbc.runtime.report import LoopReport, LoopStatus
from nmbc.runtime.safety import SafetyMonitor
from nmbc.runtime.safety_config import SafetyConfig, load_safety_config
from nmbc.runtime.schedule import TickSchedule
from nmbc.runtime.session import Session
from nmbc.runtime.simulated import CallbackSink, FeedSource, SimulatedClock

__all__ = [
    "Actuator",
    "AssistanceStage",
    "AuxInput",
    "CallbackSink",
    "Clock",
    "CommandGuard",
    "EmgStage",
    "Fault",
    "FaultCause",
    "FeedSource",
    "LoopConfig",
    "LoopReport",
    "LoopStatus",
    "MonotonicClock",
    "RealtimeLoop",
    "RecordingWriter",
    "SafetyConfig",
    "SafetyMonitor",
    "SampleSink",
    "SampleSource",
    "Session",
    "SimulatedClock",
    "TickSchedule",
    "TorqueModel",
    "export_recording",
    "load_safety_config",
    "read_recording",
]


def __getattr__(name: str) -> object:
    # ``Assistance`` was AssistanceStage's name until issue 18 (deprecated).
    if name == "Assistance":
        from nmbc.runtime import protocols

        return protocols.__getattr__("Assistance")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
