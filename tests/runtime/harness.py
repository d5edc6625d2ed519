"""End-to-end harness: a trial replayed over loopback LSL into the loop, recorded, exported.

Used by the end-to-end tests and by ``benchmarks/bench_runtime.py``. ``run_replay`` takes any
model with the ``TorqueModel`` protocol: the tests pass a double whose offline twin is
``scipy.signal.lfilter``; the real model is wired through
``nmbc.runtime.stages`` (see ``test_e2e.py::test_real_model_matches_offline_estimate``).
"""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nmbc.io.sto import read_table
from nmbc.runtime import LoopConfig, MonotonicClock, RealtimeLoop, SafetyConfig
from nmbc.runtime.lsl import open_sink, open_source
from nmbc.runtime.recording import RecordingWriter, export_recording
from nmbc.runtime.replay import TrialReplayer
from nmbc.runtime.stages import PassThroughStage


@dataclass
class ReplayRun:
    report: object
    replay: object
    export_dir: Path
    recording_dir: Path
    online_time: np.ndarray  # s from the trial's first frame
    online: np.ndarray  # (n, n_dofs) torque_biological
    dof_names: tuple[str, ...]


def run_replay(
    trial,
    model,
    assistance,
    tmp_path: Path,
    *,
    duration: float | None = None,
    speed: float = 1.0,
    angle_units: str = "deg",
    loop_config: LoopConfig | None = None,
    clock=None,
    outlets: bool = True,
    safety: SafetyConfig | None = None,
    export: bool = True,
) -> ReplayRun:
    """Replay ``trial`` on two fresh LSL streams and run the loop on them until it ends."""
    tag = uuid.uuid4().hex[:10]
    replay = TrialReplayer(
        trial,
        emg_name=f"e2e-emg-{tag}",
        angle_name=f"e2e-angles-{tag}",
        speed=speed,
        angle_units=angle_units,
    )
    replay.open()
    coords = tuple(dict.fromkeys([*model.coordinate_names, *assistance.dof_names]))
    emg = open_source(
        replay.emg_name,
        stream_type="EMG",
        channel_names=model.channel_names,
        kind="emg",
        timeout=5.0,
    )
    ang = open_source(
        replay.angle_name,
        stream_type="MoCap",
        channel_names=coords,
        kind="angles",
        timeout=5.0,
    )
    rec_dir = tmp_path / "recording"
    recorder = RecordingWriter(rec_dir, {"subject": "e2e", "support_ratio": 0.3})
    sinks = {}
    if outlets:
        sinks = {
            "biological_sink": open_sink(f"e2e-bio-{tag}", model.dof_names, nominal_rate=0.0),
            "command_sink": open_sink(f"e2e-cmd-{tag}", assistance.dof_names, nominal_rate=1000.0),
        }
    loop = RealtimeLoop(
        emg_source=emg,
        angle_source=ang,
        emg_stage=PassThroughStage(model.channel_names),
        model=model,
        assistance=assistance,
        clock=clock or MonotonicClock(),
        config=loop_config or LoopConfig(),
        safety=safety or SafetyConfig(),
        recorder=recorder,
        **sinks,
    )
    lead = 0.3  # inlets are connected before the first frame: none is missed
    span = (trial.duration / speed if duration is None else duration) + lead + 0.2
    thread = replay.start(duration=duration, lead=lead)

    def stop_after_replay() -> None:
        thread.join()
        # Let the last frames through (under the 50 ms watchdog), then stop.
        time.sleep(0.02)
        loop.request_stop("end of replay")

    threading.Thread(target=stop_after_replay, daemon=True).start()
    try:
        report = loop.run(duration=span + 5.0)
    finally:
        replay.close()
    out = tmp_path / "export"
    if not export:  # e.g. a run whose estimates turn NaN on purpose (the .sto reader refuses)
        empty = np.zeros((0, len(model.dof_names)))
        return ReplayRun(report, replay.report, out, rec_dir, np.zeros(0), empty, ())
    export_recording(rec_dir, out)
    tb = read_table(out / "torque_biological.sto")
    # Export time is from the first input sample = the trial's first frame (none missed):
    # rescale by the speed to the trial's own time.
    return ReplayRun(
        report=report,
        replay=replay.report,
        export_dir=out,
        recording_dir=rec_dir,
        online_time=tb.time * speed,
        online=tb.data,
        dof_names=tb.labels,
    )
