"""Fault injection through the whole loop (fake clock, scripted inputs).

For every fault: the command stays within ±limit and the rate limit at every tick, the fault is
recorded with its time and cause, the command is latched to zero until an explicit reset, and
a reset is refused while the fault is still present.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from nmbc.runtime import FaultCause, LoopConfig, RealtimeLoop, SafetyConfig
from nmbc.runtime.recording import RecordingWriter, read_recording

from .doubles import (
    ANGLE_NAMES,
    DOF_NAMES,
    EMG_NAMES,
    FailingModel,
    FakeClock,
    JumpModel,
    ListSink,
    PassThrough,
    RatioAssistance,
    ScriptedSource,
    default_model,
    synthetic_gait,
)

T0 = 1000.0
PERIOD = 1e-3
LIMIT = 40.0
RATE = 1000.0  # N·m/s
RAMP = LIMIT / RATE  # longest time from any command to zero


def build(
    emg=None, ang=None, model=None, safety=None, recorder=None, duration=3.0, emg_rate=100.0,
    config=None,
):  # fmt: skip
    clock = FakeClock(T0)
    t, e, a = synthetic_gait(T0, duration)
    et, ev = emg if emg is not None else (t, e)
    at, av = ang if ang is not None else (t, a)
    emg_src = ScriptedSource("emg_in", EMG_NAMES, emg_rate, et, ev, clock, delay=0.0005)
    ang_src = ScriptedSource("angles_in", ANGLE_NAMES, 100.0, at, av, clock, delay=0.0005)
    cmd = ListSink("cmd", DOF_NAMES)
    bio = ListSink("bio", DOF_NAMES)
    assistance = RatioAssistance(DOF_NAMES, ratio=0.6)
    loop = RealtimeLoop(
        emg_source=emg_src,
        angle_source=ang_src,
        emg_stage=PassThrough(EMG_NAMES),
        model=model or default_model(),
        assistance=assistance,
        clock=clock,
        config=config or LoopConfig(rate_hz=1000.0),
        safety=safety or SafetyConfig(limit_nm=LIMIT, rate_limit_nm_s=RATE),
        biological_sink=bio,
        command_sink=cmd,
        recorder=recorder,
    )
    return loop, clock, cmd, bio, assistance


def drive(loop, clock, duration, events=None):
    """Tick at 1 kHz on the fake clock; ``events`` maps a time (s from T0) to a callable."""
    events = dict(events or {})
    loop.safety.arm(T0)
    n = round(duration / PERIOD)
    for k in range(n):
        now = T0 + k * PERIOD
        clock.t = now
        for te in [te for te in events if te <= k * PERIOD + 1e-12]:
            events.pop(te)()
        loop.tick(now)


def assert_bounded(cmd: ListSink) -> tuple[np.ndarray, np.ndarray]:
    t, v = cmd.array()
    assert np.all(np.abs(v) <= LIMIT + 1e-9), "command beyond ±limit"
    steps = np.abs(np.diff(v, axis=0))
    assert np.all(steps <= RATE * PERIOD + 1e-9), f"rate limit broken: max step {steps.max()}"
    return t, v


def assert_latched(cmd: ListSink, fault_time: float, until: float = math.inf) -> None:
    t, v = cmd.array()
    after = (t >= fault_time + RAMP + 2 * PERIOD) & (t < until)
    assert after.any()
    assert np.all(v[after] == 0.0), "command not latched to zero after the fault"


def test_no_fault_run_commands_assistance_within_bounds():
    loop, clock, cmd, bio, _ = build()
    drive(loop, clock, 3.0)
    assert loop.safety.faults == []
    _t, v = assert_bounded(cmd)
    # The pattern asks for more than the limit (0.6 × ~90 N·m): the limit is reached.
    assert np.isclose(np.abs(v).max(), LIMIT)
    # One estimate per angle frame, with the EMG of the same frame.
    assert loop.model_updates == 300 - 1 or loop.model_updates == 300
    bt, _bv = bio.array()
    assert np.all(np.diff(bt) > 0)


@pytest.mark.parametrize("stream", ["emg", "angles"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_sample_latches_until_reset(stream, bad):
    t, e, a = synthetic_gait(T0, 3.0)
    i = 80  # t = 0.8 s
    if stream == "emg":
        e = e.copy()
        e[i, 1] = bad
    else:
        a = a.copy()
        a[i, 0] = bad
    loop, clock, cmd, _, assistance = build(emg=(t, e), ang=(t, a))
    drive(loop, clock, 2.0, {1.5: loop.request_reset})
    faults = loop.safety.faults
    assert [f.cause for f in faults] == [FaultCause.NONFINITE]
    f = faults[0]
    assert f.stream == ("emg_in" if stream == "emg" else "angles_in")
    assert f.sample_time == pytest.approx(t[i])
    assert t[i] <= f.time <= t[i] + 2 * PERIOD
    assert assistance.tripped == [str(FaultCause.NONFINITE)]
    assert_bounded(cmd)
    assert_latched(cmd, f.time, until=T0 + 1.5)
    # The sample after was finite: the reset is accepted and the command comes back.
    assert loop.last_reset is not None and loop.last_reset[1]
    tt, v = cmd.array()
    assert np.abs(v[tt > T0 + 1.6]).max() > 1.0


def test_nonfinite_never_reaches_the_model():
    t, e, a = synthetic_gait(T0, 2.0)
    e = e.copy()
    e[50:53, 0] = np.nan
    model = default_model()
    loop, clock, *_ = build(emg=(t, e), ang=(t, a), model=model)
    drive(loop, clock, 1.5)
    assert all(np.isfinite(c[1]).all() for c in model.calls)
    assert np.isfinite(model.a).all()


def test_silent_stream_trips_watchdog_and_reset_refused_while_silent():
    t, e, a = synthetic_gait(T0, 3.0)
    stop = 100  # EMG stops after 1.0 s
    loop, clock, cmd, _, _ = build(emg=(t[:stop], e[:stop]), ang=(t, a))
    drive(loop, clock, 2.0, {1.5: loop.request_reset})
    f = loop.safety.faults[0]
    assert f.cause == FaultCause.SILENT and f.stream == "emg_in"
    last_arrival = t[stop - 1] + 0.0005
    # Detected within one tick after the 50 ms watchdog.
    assert last_arrival + 0.05 < f.time <= last_arrival + 0.05 + 2 * PERIOD
    assert loop.last_reset is not None and not loop.last_reset[1]
    assert "stream_silent" in loop.last_reset[2]
    assert_bounded(cmd)
    assert_latched(cmd, f.time)


def test_silent_stream_resumes_then_reset_accepted():
    t, e, a = synthetic_gait(T0, 3.0)
    keep = (t < T0 + 1.0) | (t >= T0 + 1.2)  # 200 ms without EMG
    loop, clock, cmd, _, _ = build(emg=(t[keep], e[keep]), ang=(t, a))
    drive(loop, clock, 2.5, {1.8: loop.request_reset})
    causes = [f.cause for f in loop.safety.faults]
    assert causes[0] == FaultCause.SILENT
    # The first sample after the silence also shows the gap in its time stamps.
    assert FaultCause.DROPPED in causes
    assert loop.last_reset[1]
    assert_bounded(cmd)
    assert_latched(cmd, loop.safety.faults[0].time, until=T0 + 1.8)


def test_dropped_samples_detected_from_time_stamps():
    t, _e, a = synthetic_gait(T0, 3.0)
    keep = np.ones(t.shape[0], dtype=bool)
    keep[60:63] = False  # three samples lost at 0.6 s (30 ms gap: under the watchdog)
    loop, clock, cmd, _, _ = build(ang=(t[keep], a[keep]))
    drive(loop, clock, 1.5)
    assert [f.cause for f in loop.safety.faults] == [FaultCause.DROPPED]
    f = loop.safety.faults[0]
    assert f.stream == "angles_in"
    assert f.sample_time == pytest.approx(t[63])
    assert "3 missing" in f.detail
    assert loop.safety.stream_counts()["angles_in"]["dropped"] == 3
    assert_bounded(cmd)
    assert_latched(cmd, f.time)


def test_one_dropped_sample_tolerated_when_configured():
    t, _e, a = synthetic_gait(T0, 2.0)
    keep = np.ones(t.shape[0], dtype=bool)
    keep[60] = False
    cfg = SafetyConfig(limit_nm=LIMIT, rate_limit_nm_s=RATE, max_dropped_samples=1)
    loop, clock, *_ = build(ang=(t[keep], a[keep]), safety=cfg)
    drive(loop, clock, 1.5)
    assert loop.safety.faults == []
    assert loop.safety.stream_counts()["angles_in"]["dropped"] == 0


def test_time_stamps_going_back_trip():
    t, e, _a = synthetic_gait(T0, 2.0)
    t2 = t.copy()
    t2[70] = t2[68]  # a repeated / backwards time stamp
    loop, clock, cmd, _, _ = build(emg=(t2, e))
    drive(loop, clock, 1.5)
    assert loop.safety.faults[0].cause == FaultCause.TIMESTAMPS
    assert_bounded(cmd)


def test_out_of_range_angle_latches_and_reset_waits_for_range():
    t, _e, a = synthetic_gait(T0, 3.0)
    a = a.copy()
    a[70:90, 0] = math.radians(100.0)  # ankle at 100° for 0.2 s
    loop, clock, cmd, _, _ = build(ang=(t, a))
    drive(loop, clock, 2.0, {0.8: loop.request_reset, 1.5: loop.request_reset})
    f = loop.safety.faults[0]
    assert f.cause == FaultCause.ANGLE_RANGE and f.channel == "ankle_angle_r"
    assert f.sample_time == pytest.approx(t[70])
    assert "100.0°" in f.detail
    assert_bounded(cmd)
    assert_latched(cmd, f.time, until=T0 + 1.5)
    assert loop.resets == 1  # refused at 0.8 s (still out of range), accepted at 1.5 s


def test_saturated_raw_emg():
    t, e, _a = synthetic_gait(T0, 3.0, rate=100.0)
    e = e.copy()
    e[50:60, 0] = 1.0  # at the amplifier's full scale for 100 ms
    cfg = SafetyConfig(limit_nm=LIMIT, rate_limit_nm_s=RATE, emg_full_scale=1.0)
    loop, clock, cmd, _, _ = build(emg=(t, e), safety=cfg)
    drive(loop, clock, 1.5)
    f = loop.safety.faults[0]
    assert f.cause == FaultCause.EMG_SATURATED and f.channel == "soleus_r"
    # Trips once the channel has stayed at full scale for saturation_s (20 ms).
    assert f.sample_time == pytest.approx(t[52])
    assert_bounded(cmd)
    assert_latched(cmd, f.time)


def test_saturated_excitation():
    t, e, _a = synthetic_gait(T0, 3.0)
    e = e.copy()
    e[50:60, 1] = 3.0  # three times the MVC
    # The torque jumps too; raise that threshold to see the saturation on its own.
    cfg = SafetyConfig(limit_nm=LIMIT, rate_limit_nm_s=RATE, estimate_jump_nm=1e3)
    loop, clock, cmd, _, _ = build(emg=(t, e), safety=cfg)
    drive(loop, clock, 1.5)
    f = loop.safety.faults[0]
    assert f.cause == FaultCause.EMG_SATURATED and f.stream == "excitations"
    assert f.channel == "tib_ant_r"
    assert_bounded(cmd)
    assert_latched(cmd, f.time)


def test_disconnected_emg_flat_line():
    t, e, _a = synthetic_gait(T0, 3.0)
    e = e.copy()
    e[40:, 0] = 0.0  # electrode off at 0.4 s: exactly zero from then on
    loop, clock, cmd, _, _ = build(emg=(t, e))
    drive(loop, clock, 2.0, {1.5: loop.request_reset})
    f = loop.safety.faults[0]
    assert f.cause == FaultCause.EMG_DISCONNECTED and f.channel == "soleus_r"
    # Flat for 0.25 s (flat_s) counted from the first of the equal samples.
    assert f.sample_time == pytest.approx(t[40] + 0.25)
    assert not loop.last_reset[1]  # still flat: refused
    assert_bounded(cmd)
    assert_latched(cmd, f.time)


def test_jump_in_estimate():
    loop, clock, cmd, _, _ = build()
    jm = JumpModel(loop.model, clock, T0 + 0.9, T0 + 0.93, 100.0)
    loop.model = jm
    drive(loop, clock, 2.0, {1.5: loop.request_reset})
    f = loop.safety.faults[0]
    assert f.cause == FaultCause.ESTIMATE_JUMP and f.channel == "ankle_angle_r"
    assert T0 + 0.9 <= f.time < T0 + 0.91
    assert "jumped by" in f.detail
    assert_bounded(cmd)
    assert_latched(cmd, f.time, until=T0 + 1.5)
    assert loop.last_reset[1]


def test_model_exception_trips_and_loop_continues():
    loop, clock, cmd, _, _ = build()
    loop.model = FailingModel(loop.model, clock, T0 + 0.5, T0 + 0.6, 0.0)
    drive(loop, clock, 1.5)
    f = loop.safety.faults[0]
    assert f.cause == FaultCause.MODEL_ERROR
    assert "equilibrium not found" in f.detail
    assert_bounded(cmd)
    assert_latched(cmd, f.time)


def test_guard_bounds_a_wild_assistance():
    class Wild(RatioAssistance):
        def step(self, biological, age):
            return np.array([1e6 * (-1) ** int(self.calls())])

        def calls(self):
            self.n = getattr(self, "n", 0) + 1
            return self.n

    loop, clock, cmd, _, _ = build()
    loop.assistance = Wild(DOF_NAMES)
    drive(loop, clock, 1.0)
    _t, v = assert_bounded(cmd)
    assert np.abs(v).max() <= LIMIT


def test_nonfinite_command_from_assistance_trips():
    class Broken(RatioAssistance):
        def step(self, biological, age):
            return np.array([math.nan]) if self.n() > 300 else 0.6 * biological

        def n(self):
            self.k = getattr(self, "k", 0) + 1
            return self.k

    loop, clock, cmd, _, _ = build()
    loop.assistance = Broken(DOF_NAMES)
    drive(loop, clock, 1.0)
    assert loop.safety.faults[0].cause == FaultCause.COMMAND_NONFINITE
    assert_bounded(cmd)
    assert_latched(cmd, loop.safety.faults[0].time)


def test_faults_recorded_with_time_and_cause(tmp_path):
    t, _e, a = synthetic_gait(T0, 3.0)
    a = a.copy()
    a[50, 1] = math.nan
    rec = RecordingWriter(tmp_path / "rec", {"subject": "double"})
    loop, clock, _cmd, _, _ = build(ang=(t, a), recorder=rec)
    drive(loop, clock, 1.0)
    rec.close()
    r = read_recording(tmp_path / "rec")
    faults = r.faults
    assert len(faults) == 1
    assert faults[0]["cause"] == "nonfinite_sample"
    assert faults[0]["stream"] == "angles_in"
    assert faults[0]["time"] == pytest.approx(loop.safety.faults[0].time)
    assert faults[0]["sample_time"] == pytest.approx(t[50])
    # Every input sample was recorded, including the bad one.
    assert r["angles"].n_records == 100
    assert np.isnan(r["angles"].values[50, 1])


def test_run_with_fake_clock_reports_and_ramps_down():
    loop, _clock, cmd, _bio, _ = build()
    report = loop.run(duration=2.0)
    assert report.stopped_by == "duration"
    assert report.ticks >= 2000
    assert report.missed_deadlines == 0
    assert report.faults == ()
    assert report.model_updates >= 190
    # Stopping ramps to zero within the rate limit, and the last command is zero.
    _t, v = assert_bounded(cmd)
    assert v[-1, 0] == 0.0
    assert report.ramp_down_s <= RAMP + PERIOD
    # Latency: sample time stamp → command. Samples arrive 0.5 ms after their time stamp, between
    # two ticks, and are used at the next tick: 1 ms on the 1 kHz grid.
    assert report.latency.p50 == pytest.approx(0.001, rel=0.02)
    assert report.latency.max == pytest.approx(0.001, rel=0.02)
    assert loop.emg_source.closed and loop.angle_source.closed and cmd.closed


def test_overrun_counted_as_missed_deadlines():
    loop, clock, cmd, _, _ = build()
    # Each model step costs 1.5 ms of (fake) time: every tick with a model step overruns.
    loop.model.clock = clock
    loop.model.cost = 0.0015
    report = loop.run(duration=1.0)
    assert report.missed_deadlines >= report.model_updates
    assert report.skipped_ticks >= 1
    assert 0 < report.missed_fraction < 1
    assert_bounded(cmd)


def test_fixed_model_rate():
    loop, _clock, _cmd, _bio, _ = build(config=LoopConfig(rate_hz=1000.0, model_rate_hz=200.0))
    report = loop.run(duration=1.0)
    assert report.model_rate_hz == pytest.approx(200.0, rel=0.03)
    assert report.model_mode == "fixed 200 Hz"


@pytest.mark.parametrize("stage", ["emg", "assistance"])
def test_stage_exception_trips_and_loop_continues(stage):
    loop, clock, cmd, _, _ = build()
    if stage == "emg":

        class Broken(PassThrough):
            def process(self, samples):
                if clock.now() >= T0 + 0.6:
                    raise ValueError("filter state corrupted")
                return super().process(samples)

        loop.emg_stage = Broken(EMG_NAMES)
    else:

        class Broken(RatioAssistance):
            def step(self, biological, age):
                if clock.now() >= T0 + 0.6:
                    raise RuntimeError("drive not answering")
                return super().step(biological, age)

        loop.assistance = Broken(DOF_NAMES)
    drive(loop, clock, 1.2)
    f = loop.safety.faults[0]
    assert f.cause == FaultCause.STAGE_ERROR
    assert ("filter state" if stage == "emg" else "drive not answering") in f.detail
    assert T0 + 0.6 <= f.time < T0 + 0.62
    assert_bounded(cmd)
    assert_latched(cmd, f.time)
