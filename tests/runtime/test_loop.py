"""Loop behaviour: EMG/angle synchronisation, signals, assistance faults, configuration errors."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from nmbc.errors import ConfigError
from nmbc.runtime import FaultCause, LoopConfig, RealtimeLoop

from .doubles import (
    ANGLE_NAMES,
    DOF_NAMES,
    EMG_NAMES,
    FakeClock,
    ListSink,
    PassThrough,
    RatioAssistance,
    ScriptedSource,
    SpringActuator,
    default_model,
    synthetic_gait,
)
from .test_faults import LIMIT, RATE, T0, assert_bounded, build, drive


@pytest.mark.parametrize("emg_delay", [0.0005, 0.012, 0.020])
def test_each_frame_gets_the_emg_of_its_time(emg_delay):
    clock = FakeClock(T0)
    t, e, a = synthetic_gait(T0, 2.0)
    model = default_model()
    loop = RealtimeLoop(
        emg_source=ScriptedSource("emg", EMG_NAMES, 100.0, t, e, clock, delay=emg_delay),
        angle_source=ScriptedSource("ang", ANGLE_NAMES, 100.0, t, a, clock, delay=0.0005),
        emg_stage=PassThrough(EMG_NAMES),
        model=model,
        assistance=RatioAssistance(DOF_NAMES),
        clock=clock,
    )
    drive(loop, clock, 1.5)
    n = len(model.calls)
    assert n >= 140
    got = np.array([c[1] for c in model.calls])
    np.testing.assert_array_equal(got, e[:n])  # frame i estimated with EMG sample i
    np.testing.assert_array_equal(np.array([c[2] for c in model.calls]), a[:n])
    assert all(c[0] == pytest.approx(0.01) for c in model.calls)
    assert loop.stale_emg_frames == 0


def test_emg_later_than_sync_timeout_uses_latest_and_counts():
    clock = FakeClock(T0)
    t, e, a = synthetic_gait(T0, 2.0)
    model = default_model()
    loop = RealtimeLoop(
        emg_source=ScriptedSource("emg", EMG_NAMES, 100.0, t, e, clock, delay=0.0405),
        angle_source=ScriptedSource("ang", ANGLE_NAMES, 100.0, t, a, clock, delay=0.0005),
        emg_stage=PassThrough(EMG_NAMES),
        model=model,
        assistance=RatioAssistance(DOF_NAMES),
        clock=clock,
        config=LoopConfig(sync_timeout_s=0.025),
    )
    drive(loop, clock, 1.5)
    assert loop.stale_emg_frames > 100
    # Estimated after 25 ms with the newest EMG then available: 2 frames older.
    i = 60
    np.testing.assert_array_equal(model.calls[i][1], e[i - 2])


def test_sigint_ramps_to_zero_and_restores_handlers():
    loop, clock, cmd, _, _ = build()
    orig = signal.getsignal(signal.SIGINT)

    class Interrupting(RatioAssistance):
        def step(self, biological, age):
            if clock.now() >= T0 + 1.0 and not getattr(self, "sent", False):
                self.sent = True
                os.kill(os.getpid(), signal.SIGINT)
            return super().step(biological, age)

    loop.assistance = Interrupting(DOF_NAMES, 0.6)
    report = loop.run(duration=5.0)
    assert report.stopped_by == "SIGINT"
    assert report.duration_s < 1.2
    _, v = assert_bounded(cmd)
    assert v[-1, 0] == 0.0
    assert np.abs(v[:-50]).max() > 1.0  # it was assisting before
    assert report.ramp_down_s <= LIMIT / RATE + 0.002
    assert signal.getsignal(signal.SIGINT) is orig


def test_sigusr1_requests_reset():
    t, _e, a = synthetic_gait(T0, 3.0)
    a = a.copy()
    a[50, 0] = np.nan
    loop, clock, _cmd, _, _assistance = build(ang=(t, a))

    class Resetting(RatioAssistance):
        def step(self, biological, age):
            if clock.now() >= T0 + 1.5 and not getattr(self, "sent", False):
                self.sent = True
                os.kill(os.getpid(), signal.SIGUSR1)
            return super().step(biological, age)

    loop.assistance = Resetting(DOF_NAMES, 0.6)
    report = loop.run(duration=2.5)
    assert [f.cause for f in report.faults] == [FaultCause.NONFINITE]
    assert report.resets == 1 and not report.tripped_at_end


def test_assistance_own_fault_trips_safety():
    class Latching(RatioAssistance):
        faulted = False
        fault_reason = ""

        def step(self, biological, age):
            if age > 0.03:  # a stale estimate, as nmbc.control's assistance detects
                self.faulted = True
                self.fault_reason = "ankle_angle_r: STALE_INPUT"
            return np.zeros(1) if self.faulted else 0.6 * biological

        def reset(self):
            super().reset()
            self.faulted = False

    t, _e, a = synthetic_gait(T0, 3.0)
    keep = (t < T0 + 0.8) | (t > T0 + 0.84)  # 40 ms without angles: under the watchdog
    loop, clock, cmd, _, _ = build(ang=(t[keep], a[keep]))
    loop.assistance = Latching(DOF_NAMES)
    drive(loop, clock, 1.5)
    causes = [f.cause for f in loop.safety.faults]
    assert FaultCause.ASSISTANCE in causes
    f = loop.safety.faults[causes.index(FaultCause.ASSISTANCE)]
    assert "STALE_INPUT" in f.detail
    assert_bounded(cmd)


def test_ages_passed_to_assistance():
    loop, clock, _cmd, _, assistance = build()
    drive(loop, clock, 1.0)
    ages = np.array(assistance.ages)
    # Before the first estimate 0; then the time since the newest input behind the estimate:
    # 100 Hz frames, so between ~1 ms and ~11 ms.
    later = ages[200:]
    assert later.min() >= 0.0009 and later.max() <= 0.0111


def test_sample_stamped_during_the_tick_is_not_a_negative_age():
    """A sample stamped after the tick read its clock (it was pushed during the pulls) is not
    from the future: the assistance (the real one, which latches on a negative age) gets 0."""
    from nmbc.runtime import stages

    clock = FakeClock(T0)
    t, e, a = synthetic_gait(T0, 1.0)
    # Stamped 0.3 ms after a tick starts, pulled by that tick (as if pushed during its pulls).
    t = t + 0.0003
    emg = ScriptedSource("emg_in", EMG_NAMES, 100.0, t, e, clock, delay=-0.0005)
    ang = ScriptedSource("angles_in", ANGLE_NAMES, 100.0, t, a, clock, delay=-0.0005)
    assistance = stages.build_assistance(
        DOF_NAMES, support_ratio=0.3, limit=LIMIT, rate_limit=RATE, period=1e-3
    )
    loop = RealtimeLoop(
        emg_source=emg,
        angle_source=ang,
        emg_stage=PassThrough(EMG_NAMES),
        model=default_model(),
        assistance=assistance,
        clock=clock,
        config=LoopConfig(rate_hz=1000.0),
        command_sink=ListSink("cmd", DOF_NAMES),
    )
    drive(loop, clock, 1.0)
    assert list(loop.safety.faults) == [], loop.safety.faults
    assert not assistance.faulted


def test_actuator_stepped_each_tick():
    loop, clock, cmd, _, _ = build()
    act = SpringActuator(DOF_NAMES)
    sink = ListSink("act", DOF_NAMES)
    loop2 = RealtimeLoop(
        emg_source=loop.emg_source,
        angle_source=loop.angle_source,
        emg_stage=loop.emg_stage,
        model=loop.model,
        assistance=loop.assistance,
        clock=clock,
        actuator=act,
        actuator_sink=sink,
        command_sink=cmd,
    )
    drive(loop2, clock, 1.0)
    ts, meas = sink.array()
    tc, c = cmd.array()
    # Stepped every tick from the first joint-angle sample on (its load's position).
    assert len(tc) == 1000
    assert ts[0] >= T0 + 0.0005 and len(ts) == int(np.sum(tc >= ts[0]))
    np.testing.assert_array_equal(ts, tc[tc >= ts[0]])
    # The stand-in plant lags the command by its 5 ms time constant.
    assert np.abs(meas[-1] - c[-1]).max() < 2.0


def test_configuration_errors_name_what_is_missing():
    clock = FakeClock()
    t, e, a = synthetic_gait(T0, 1.0)
    emg = ScriptedSource("emg", EMG_NAMES, 100.0, t, e, clock)
    ang = ScriptedSource("ang", ANGLE_NAMES[:1], 100.0, t, a[:, :1], clock)
    with pytest.raises(ConfigError, match="knee_angle_r needed by the model"):
        RealtimeLoop(
            emg_source=emg,
            angle_source=ang,
            emg_stage=PassThrough(EMG_NAMES),
            model=default_model(),
            assistance=RatioAssistance(DOF_NAMES),
            clock=clock,
        )
    with pytest.raises(ConfigError, match="EMG stage channels"):
        RealtimeLoop(
            emg_source=emg,
            angle_source=ang,
            emg_stage=PassThrough(("tib_ant_r",)),
            model=default_model(),
            assistance=RatioAssistance(DOF_NAMES),
            clock=clock,
        )
    with pytest.raises(ConfigError, match="model_rate_hz"):
        LoopConfig(model_rate_hz=5000.0)
    with pytest.raises(ConfigError, match="rate_hz"):
        LoopConfig(rate_hz=0.0)


def test_backlog_at_start_discarded():
    loop, clock, _cmd, _, _ = build()
    clock.t = T0 + 0.5  # the stages took 0.5 s to build: 50 frames of each stream wait
    report = loop.run(duration=1.0)
    assert report.discarded_at_start == 100
    assert report.faults == ()
    # The first estimate is of a fresh frame, not of one 0.5 s old.
    assert report.latency.max <= 0.0011


def test_backlog_dropped_after_ticks_is_not_a_gap():
    loop, clock, _cmd, _, _ = build()
    loop.safety.arm(T0)
    for k in range(30):  # ticks before run(): frames 0..2 are consumed
        clock.t = T0 + k * 1e-3
        loop.tick(clock.t)
    clock.t = T0 + 0.2  # then 170 ms of frames wait and are dropped
    report = loop.run(duration=0.5)
    assert report.discarded_at_start > 0
    assert report.faults == ()


def test_frames_queued_by_ticks_before_run_are_dropped_with_their_estimate():
    # Ticks before run() (a caller waiting for the streams) queue frames and make estimates;
    # when run() starts 0.2 s later, both are as old as the dropped samples. Estimated then,
    # the first command would come from a 0.2 s old input (the assistance refuses > 50 ms).
    clock = FakeClock(T0)
    t, e, a = synthetic_gait(T0, 2.0)
    assistance = RatioAssistance(DOF_NAMES)
    loop = RealtimeLoop(
        emg_source=ScriptedSource("emg", EMG_NAMES, 100.0, t, e, clock, delay=0.020),
        angle_source=ScriptedSource("ang", ANGLE_NAMES, 100.0, t, a, clock, delay=0.0005),
        emg_stage=PassThrough(EMG_NAMES),
        model=default_model(),
        assistance=assistance,
        clock=clock,
    )
    loop.safety.arm(T0)
    for k in range(60):
        clock.t = T0 + k * 1e-3
        loop.tick(clock.t)
    assert loop.model_updates > 0  # an estimate exists before the run
    assert loop.frames.waiting > 0  # and frames wait for their EMG
    n_before = len(assistance.ages)
    clock.t = T0 + 0.26
    report = loop.run(duration=0.5)
    assert report.faults == ()
    ages = np.array(assistance.ages[n_before:])
    assert ages.max() < 0.035  # EMG 20 ms late + one frame period + a tick
    assert report.discarded_at_start >= 20


def test_an_irregular_angle_stream_steps_the_model_by_its_time_stamps():
    """No nominal rate: each step is the time since the previous frame; the first frame only
    starts the clock (a 0 s step makes the EMG-driven model return NaN, which latched
    ESTIMATE_NONFINITE at the start of every such run)."""
    clock = FakeClock(T0)
    t, e, a = synthetic_gait(T0, 1.0)
    rng = np.random.default_rng(5)
    t_ang = t + rng.uniform(-0.002, 0.002, t.shape)  # jittered, still increasing
    model = default_model()
    loop = RealtimeLoop(
        emg_source=ScriptedSource("emg", EMG_NAMES, 100.0, t, e, clock, delay=0.0005),
        angle_source=ScriptedSource("ang", ANGLE_NAMES, 0.0, t_ang, a, clock, delay=0.0005),
        emg_stage=PassThrough(EMG_NAMES),
        model=model,
        assistance=RatioAssistance(DOF_NAMES),
        clock=clock,
    )
    drive(loop, clock, 0.8)
    n = len(model.calls)
    assert n >= 70 and loop.safety.faults == []
    np.testing.assert_allclose([c[0] for c in model.calls], np.diff(t_ang)[:n], rtol=1e-9)
    np.testing.assert_array_equal(np.array([c[2] for c in model.calls]), a[1 : n + 1])


def test_the_emg_driven_model_refuses_a_zero_step():
    """Why the first frame of an irregular stream is not stepped."""
    from nmbc.runtime import stages
    from nmbc.virtual.person import generic_subject

    model = stages.build_model(generic_subject())
    exc = np.full(len(model.channel_names), 0.2)
    q = np.zeros(len(model.coordinate_names))
    assert np.all(np.isnan(model.step(exc, q, 0.0)))
    assert np.all(np.isfinite(model.step(exc, q, 0.01)))
