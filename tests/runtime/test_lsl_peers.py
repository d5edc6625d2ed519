"""The runtime against LSL peers in other processes, as a user's drivers and amplifiers are.

Each test starts a publisher or a subscriber with ``lsl_peers.py`` in another process and runs
the loop (or ``nmbc run``) in this one, over loopback LSL.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from nmbc.runtime import FaultCause, LoopConfig, MonotonicClock, RealtimeLoop, SafetyConfig
from nmbc.runtime.lsl import open_sink

from . import lsl_peers
from .doubles import (
    ANGLE_NAMES,
    DOF_NAMES,
    EMG_NAMES,
    FirstOrderModel,
    PassThrough,
    RatioAssistance,
    ScriptedSource,
    synthetic_gait,
)
from .lsl_probe import unique

pytestmark = [pytest.mark.lsl, pytest.mark.usefixtures("lsl_ok")]


class ConstantModel:
    """A model whose estimate is always ``torque`` N·m (what the command follows is known)."""

    def __init__(self, torque: float = -50.0) -> None:
        self.channel_names = EMG_NAMES
        self.coordinate_names = ANGLE_NAMES
        self.dof_names = DOF_NAMES
        self.torque = torque

    def step(self, excitations, angles, dt):
        return np.full(len(self.dof_names), self.torque)


class _TimedModel(FirstOrderModel):
    """The first-order double, keeping (local time, excitations) of every step."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, record_calls=False, **kw)
        self.seen: list[tuple[float, np.ndarray]] = []

    def step(self, excitations, angles, dt):
        self.seen.append((time.monotonic(), excitations.copy()))
        return super().step(excitations, angles, dt)


def _clocked_sources(clock, duration: float):
    """The synthetic gait as scripted sources on the real clock; ``start(lead)`` (call it right
    before ``run``: building a compiled loop takes seconds) puts its first frame ``lead`` s
    from then."""
    t, e, a = synthetic_gait(0.0, duration)
    emg = ScriptedSource("emg", EMG_NAMES, 100.0, t.copy(), e, clock)
    ang = ScriptedSource("ang", ANGLE_NAMES, 100.0, t.copy(), a, clock)

    def start(lead: float = 0.2) -> float:
        t0 = clock.now() + lead
        emg.times += t0
        ang.times += t0
        return t0

    return emg, ang, start


@pytest.mark.parametrize("path", ["python", "compiled"])
def test_sigterm_last_command_a_subscriber_receives_is_zero(path):
    """Issue 15 #3: after SIGTERM the command ramps to zero, and a subscriber in another
    process (the exoskeleton's driver) receives that zero as its last value: the outlet keeps
    publishing zeros for ``LoopConfig.linger_s`` before it is closed, instead of being
    destroyed right after the last push with the end of the ramp still unsent."""
    clock = MonotonicClock()
    name = unique("cmd")
    cmd_sink = open_sink(name, DOF_NAMES, nominal_rate=1000.0)
    sub = lsl_peers.start("subscribe", name, "--timeout", "60")
    try:
        if path == "compiled":
            from nmbc.runtime import stages

            assistance = stages.build_assistance(
                DOF_NAMES, support_ratio=0.6, limit=40.0, rate_limit=1000.0, period=1e-3,
                max_input_age=0.5,
            )  # fmt: skip
        else:
            assistance = RatioAssistance(DOF_NAMES, ratio=0.6)
        emg, ang, start = _clocked_sources(clock, 10.0)
        loop = RealtimeLoop(
            emg_source=emg,
            angle_source=ang,
            emg_stage=PassThrough(EMG_NAMES),
            model=ConstantModel(-50.0),
            assistance=assistance,
            clock=clock,
            config=LoopConfig(command_path=path, discard_backlog=False),
            # not a timing test: a loaded machine must not trip on stale inputs here
            safety=SafetyConfig(limit_nm=40.0, rate_limit_nm_s=1000.0, watchdog_s=0.5),
            command_sink=cmd_sink,
        )
        start(0.2)
        threading.Timer(1.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        rep = loop.run(duration=10.0)
        got = lsl_peers.result(sub)
    finally:
        if sub.poll() is None:
            sub.kill()
    assert rep.stopped_by == "SIGTERM" and rep.faults == ()
    values = np.array(got["values"])[:, 0]
    assert got["lost"]  # the subscriber saw the outlet go away at the end
    assert np.min(values) == pytest.approx(-30.0)  # 0.6 × -50 N·m was being commanded
    assert values[-1] == 0.0
    # Zeros for at least the linger time (200 ms at 1 kHz) before the outlet closed.
    nonzero = np.flatnonzero(values != 0.0)
    assert values.shape[0] - (nonzero[-1] + 1) >= 150


def test_reconnection_with_reversed_labels_is_remapped_and_reported():
    """Issue 15 #2: an EMG publisher restarts with the same name and source id but its
    channels in the other order. Every excitation the model receives afterwards must still
    belong to its muscle (liblsl's own recovery kept the old column order and fed soleus_r's
    EMG to tib_ant_r), and the reconnection latches a fault the operator must reset."""
    from nmbc.runtime.lsl import open_source

    name, sid, ang_name = unique("emg"), unique("amp"), unique("ang")
    level = "soleus_r=0.3,tib_ant_r=0.1"
    common = ["--source-id", sid, "--values", level, "--rate", "100"]
    angles = lsl_peers.start(
        "publish", ang_name, "--type", "MoCap", "--labels", "ankle_angle_r,knee_angle_r",
        "--units", "rad", "--values", "ankle_angle_r=0.1,knee_angle_r=-0.5", "--rate", "100",
        "--duration", "60",
    )  # fmt: skip
    pub = lsl_peers.start(
        "publish", name, "--labels", "soleus_r,tib_ant_r", "--duration", "4", *common
    )  # fmt: skip
    restarted: list = []

    def restart() -> None:
        lsl_peers.result(pub)  # the first publisher ended and its outlet is gone
        restarted.append(time.monotonic())
        restarted.append(
            lsl_peers.start(
                "publish", name, "--labels", "tib_ant_r,soleus_r", "--duration", "40", *common
            )
        )
        # Until 2 s after the reconnection (a loaded machine takes its time to start a
        # process and to find the stream again), at most 40 s.
        end = time.monotonic() + 40.0
        while time.monotonic() < end:
            if any(f.cause == FaultCause.STREAM_RECONNECTED for f in list(loop.safety.faults)):
                time.sleep(2.0)
                break
            time.sleep(0.1)
        loop.request_stop("test")

    try:
        emg = open_source(name, stream_type="EMG", channel_names=EMG_NAMES, kind="emg")
        ang = open_source(ang_name, stream_type="MoCap", channel_names=ANGLE_NAMES, kind="angles")
        model = _TimedModel(
            EMG_NAMES, ANGLE_NAMES, DOF_NAMES, np.array([[-100.0, 20.0]]), np.zeros((1, 2))
        )
        loop = RealtimeLoop(
            emg_source=emg,
            angle_source=ang,
            emg_stage=PassThrough(EMG_NAMES),
            model=model,
            assistance=RatioAssistance(DOF_NAMES, 0.3),
            clock=MonotonicClock(),
            config=LoopConfig(),
            safety=SafetyConfig(),
        )
        threading.Thread(target=restart, daemon=True).start()
        rep = loop.run(duration=60.0)
    finally:
        for p in (pub, angles, *restarted[1:]):
            if p.poll() is None:
                p.kill()
    assert restarted, "the second publisher did not start"
    when = np.array([w for w, _ in model.seen])
    exc = np.array([e for _, e in model.seen])
    # Every frame estimated with an excitation of its own muscle, before and after.
    np.testing.assert_allclose(exc[:, 0], 0.3, atol=0.005)
    np.testing.assert_allclose(exc[:, 1], 0.1, atol=0.005)
    # The faults a restart gives: the silence, the gap in the time stamps, the reconnection.
    allowed = {FaultCause.SILENT, FaultCause.DROPPED, FaultCause.STREAM_RECONNECTED}
    assert {f.cause for f in rep.faults} <= allowed, rep.faults
    causes = [f.cause for f in rep.faults]
    assert FaultCause.STREAM_RECONNECTED in causes, causes
    f = next(f for f in rep.faults if f.cause == FaultCause.STREAM_RECONNECTED)
    assert f.stream == name and "channels now (tib_ant_r, soleus_r)" in f.detail
    assert f.time > restarted[0]
    n_first = int(np.sum(when < restarted[0]))
    n_second = int(np.sum(when > f.time))
    assert n_first > 100 and n_second > 100  # frames of both publishers estimated


def _pull_for(src, seconds: float) -> tuple[np.ndarray, list]:
    rows, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        v, _ = src.pull()
        rows.extend(v.copy())
        time.sleep(0.002)
    return np.array(rows).reshape(-1, len(src.channel_names)), list(getattr(src, "events", []))


def test_a_stream_that_comes_back_without_a_wanted_channel_is_refused():
    """Issue 15 #2: an outlet that comes back with the same name and source id but without
    a channel the run needs gives no data (the source stays silent, the loop's watchdog keeps
    the command at zero) and a ``refused`` event; the right device coming back is taken again."""
    from nmbc.runtime.lsl import open_source

    name, sid = unique("emg"), unique("amp")
    common = ["--source-id", sid, "--rate", "100"]
    good = ["--labels", "soleus_r,tib_ant_r", "--values", "soleus_r=0.3,tib_ant_r=0.1"]
    procs = [lsl_peers.start("publish", name, *good, "--duration", "1.0", *common)]
    try:
        src = open_source(name, stream_type="EMG", channel_names=EMG_NAMES, kind="emg")
        rows, _ = _pull_for(src, 0.5)
        assert rows.shape[0] > 20
        lsl_peers.result(procs[0])
        procs.append(
            lsl_peers.start(
                "publish", name, "--labels", "soleus_r,med_gas_r", "--duration", "2.5", *common
            )
        )
        rows, events = _pull_for(src, 2.0)
        # nothing from the stranger, except what the first outlet still had buffered
        assert rows.shape[0] < 5
        assert [e.kind for e in events] == ["refused"], events
        assert "lacks channel(s) tib_ant_r" in events[0].detail
        lsl_peers.result(procs[1])
        procs.append(lsl_peers.start("publish", name, *good, "--duration", "4.0", *common))
        rows, events = _pull_for(src, 3.0)
        assert [e.kind for e in events] == ["refused", "reconnected"], events
        assert rows.shape[0] > 50
        np.testing.assert_allclose(rows[:, 0], 0.3, atol=0.005)
        np.testing.assert_allclose(rows[:, 1], 0.1, atol=0.005)
        src.close()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()


@pytest.mark.parametrize("fmt", ["int32", "int16", "float32"])
def test_integer_and_single_precision_streams_are_read(fmt):
    """Issue 15 #7: an int32 EMG stream gave a TypeError at the loop's start (liblsl writes
    the stream's own type, the loop takes float64)."""
    from nmbc.runtime.lsl import open_source

    name = unique("emg")
    pub = lsl_peers.start(
        "publish", name, "--labels", "soleus_r,tib_ant_r", "--format", fmt,
        "--values", "soleus_r=300,tib_ant_r=-100", "--duration", "1.5",
    )  # fmt: skip
    try:
        src = open_source(name, stream_type="EMG", channel_names=EMG_NAMES, kind="emg")
        src.warm_up()
        rows, _ = _pull_for(src, 0.5)
        src.warm_up()
        src.close()
    finally:
        pub.kill()
    assert rows.shape[0] > 20 and rows.dtype == np.float64
    # integer formats carry a ripple of ±1, float32 one of ±0.003
    np.testing.assert_allclose(rows[:, 0], 300.0, atol=1.0)
    np.testing.assert_allclose(rows[:, 1], -100.0, atol=1.0)
    assert np.unique(rows[:, 0]).size > 1  # the data, not a constant


def test_a_stream_faster_than_it_declares_trips_rate_mismatch():
    """Issue 15 #9: an EMG stream that declares 1000 Hz but delivers 2000 samples a second
    (the raw-EMG filters would be designed for the wrong rate; its time stamps, 0.5 ms apart,
    show no gap) trips ``rate_mismatch`` naming both rates; the angle stream, right, does not."""
    from nmbc.runtime.lsl import open_source

    emg_name, ang_name = unique("emg"), unique("ang")
    ang_pub = lsl_peers.start(
        "publish", ang_name, "--type", "MoCap", "--labels", "ankle_angle_r,knee_angle_r",
        "--units", "rad", "--values", "ankle_angle_r=0.1,knee_angle_r=-0.5", "--rate", "100",
        "--duration", "10",
    )  # fmt: skip
    emg_pub = lsl_peers.start(
        "publish", emg_name, "--labels", "soleus_r,tib_ant_r", "--rate", "1000",
        "--push-rate", "2000", "--values", "soleus_r=0.3,tib_ant_r=0.1", "--duration", "10",
    )  # fmt: skip
    try:
        loop = RealtimeLoop(
            emg_source=open_source(emg_name, stream_type="EMG", channel_names=EMG_NAMES),
            angle_source=open_source(
                ang_name, stream_type="MoCap", channel_names=ANGLE_NAMES, kind="angles"
            ),
            emg_stage=PassThrough(EMG_NAMES),
            model=FirstOrderModel(
                EMG_NAMES, ANGLE_NAMES, DOF_NAMES, np.array([[-100.0, 20.0]]), np.zeros((1, 2))
            ),
            assistance=RatioAssistance(DOF_NAMES, 0.3),
            clock=MonotonicClock(),
            config=LoopConfig(),
            safety=SafetyConfig(watchdog_s=0.5),
        )
        rep = loop.run(duration=4.0)
    finally:
        for p in (emg_pub, ang_pub):
            p.kill()
    mismatch = [f for f in rep.faults if str(f.cause) == "rate_mismatch"]
    assert [f.stream for f in mismatch] == [emg_name], rep.faults
    assert "declares 1000 Hz" in mismatch[0].detail
    measured = float(mismatch[0].detail.split("delivers ")[1].split(" ")[0])
    assert 1500 < measured < 2500  # 2000 pushed (in catch-up chunks on a loaded machine)
    assert not any(
        str(f.cause) in ("dropped_samples", "timestamps_not_increasing") for f in rep.faults
    )
