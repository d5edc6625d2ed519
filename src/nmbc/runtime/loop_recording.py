"""The recording of a :class:`~nmbc.runtime.loop.RealtimeLoop`: which streams it records, with
their channels, units, rates and provenance (``docs/runtime.md``, "Recording")."""

from __future__ import annotations

from typing import TYPE_CHECKING

from nmbc.runtime.recording import RecordingWriter, StreamRecorder

if TYPE_CHECKING:
    from nmbc.runtime.loop import RealtimeLoop

__all__ = ["INPUT_STREAMS", "open_recording"]

#: Streams recorded by the input part of a tick (the rest belong to the command part).
INPUT_STREAMS = ("emg", "angles", "excitations", "torque_biological")


def open_recording(recorder: RecordingWriter, loop: RealtimeLoop) -> dict[str, StreamRecorder]:
    """Add the loop's streams to ``recorder``: inputs (EMG, angles, auxiliary streams) as they
    arrive, outputs (excitations, biological torque, command, actuator torque) as made."""
    streams: dict[str, StreamRecorder] = {}
    e, a = loop.emg_source, loop.angle_source
    meta_e = {"source": e.name, **getattr(e, "recording_meta", {})}
    meta_a = {"source": a.name, **getattr(a, "recording_meta", {})}
    add = recorder.add_stream
    streams["emg"] = add(
        "emg", e.channel_names, kind="input", nominal_rate=e.nominal_rate, meta=meta_e
    )
    streams["angles"] = add(
        "angles",
        a.channel_names,
        kind="input",
        nominal_rate=a.nominal_rate,
        units=["m" if c.endswith(("_tx", "_ty", "_tz")) else "rad" for c in a.channel_names],
        meta=meta_a,
    )
    streams["excitations"] = add(
        "excitations", loop.emg_stage.channel_names, kind="output", nominal_rate=e.nominal_rate
    )
    streams["torque_biological"] = add(
        "torque_biological",
        loop.model.dof_names,
        kind="output",
        units="N.m",
        meta={"timestamp": "time stamp of the joint-angle frame estimated"},
    )
    streams["command"] = add(
        "command",
        loop.dof_names,
        kind="output",
        nominal_rate=loop.config.rate_hz,
        units="N.m",
        meta={"timestamp": "publication time"},
    )
    if loop.actuator is not None:
        streams["actuator"] = add(
            "actuator", loop.dof_names, kind="output", nominal_rate=loop.config.rate_hz,
            units="N.m",
        )  # fmt: skip
    for aux in loop.aux_inputs:
        s = aux.source
        streams[f"aux_{s.name}"] = add(
            f"aux_{s.name}", s.channel_names, kind="input", nominal_rate=s.nominal_rate,
            units=aux.units, meta={"source": s.name, **getattr(s, "recording_meta", {})},
        )  # fmt: skip
    return streams
