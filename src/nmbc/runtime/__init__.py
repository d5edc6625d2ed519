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

from typing import Any

from nmbc._lazy import exports

_getattr, __dir__, __all__ = exports(
    globals(),
    {
        ".clock": ("MonotonicClock",),
        ".faults": ("Fault", "FaultCause"),
        ".guard": ("CommandGuard",),
        ".loop": ("AuxInput", "RealtimeLoop"),
        ".loop_config": ("LoopConfig",),
        ".protocols": (
            "Actuator",
            "AssistanceStage",
            "Clock",
            "EmgStage",
            "SampleSink",
            "SampleSource",
            "TorqueModel",
        ),
        ".recording": (
            "RecordingWriter",
            "export_recording",
            "read_recording",
        ),
        ".report": ("LoopReport", "LoopStatus"),
        ".safety": ("SafetyMonitor",),
        ".safety_config": ("SafetyConfig", "load_safety_config"),
        ".schedule": ("TickSchedule",),
        ".session": ("Session",),
        ".simulated": ("CallbackSink", "FeedSource", "SimulatedClock"),
    },
)


def __getattr__(name: str) -> Any:
    # ``Assistance`` was AssistanceStage's name until issue 18 (deprecated: it collided with
    # ``nmbc.control.Assistance``, one side's assistance).
    if name == "Assistance":
        from nmbc.runtime import protocols

        return protocols.__getattr__("Assistance")
    return _getattr(name)
