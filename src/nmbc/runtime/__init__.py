"""The real-time runtime: a 1 kHz loop over LSL streams, crash-safe recording, fail-safe behaviour.

Modules: :mod:`~nmbc.runtime.protocols` (what the loop needs from the other stages),
:mod:`~nmbc.runtime.loop` (the loop and its report), :mod:`~nmbc.runtime.safety` (fault detection
and the command guard), :mod:`~nmbc.runtime.recording` (append-only recording, reader, export to
``.sto``), :mod:`~nmbc.runtime.lsl` (pylsl inlets and outlets; ``stream`` extra),
:mod:`~nmbc.runtime.replay` (a trial as LSL streams), :mod:`~nmbc.runtime.align` (online vs
offline comparison). pylsl is imported only when a stream is opened.
"""

from nmbc._lazy import exports

__getattr__, __dir__, __all__ = exports(
    globals(),
    {
        ".clock": ("MonotonicClock",),
        ".loop": (
            "LoopConfig",
            "LoopReport",
            "LoopStatus",
            "RealtimeLoop",
        ),
        ".protocols": (
            "Actuator",
            "Assistance",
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
        ".safety": (
            "CommandGuard",
            "Fault",
            "FaultCause",
            "SafetyConfig",
            "SafetyMonitor",
            "load_safety_config",
        ),
    },
)
