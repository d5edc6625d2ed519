"""Online calibration in a running ``Session`` (issue 21): transparent mode, the hot swap at a
frame boundary, torque pairing — on simulated streams and a simulated clock.

The calibrator is a stand-in with the interface of ``nmbc.calibration.online.OnlineCalibrator``
(the calibration itself is tested in tests/calibration/test_online.py): it records what the loop
pushes and hands out one candidate (the same subject twice as strong) at a set stream time.
References: the fed arrays (every pushed frame carries the torque sample of its own time stamp),
the stepper's own swap rule (a fresh stepper of the candidate), and the limits themselves."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from model.walking import leg_walking
from nmbc.errors import ConfigError
from nmbc.model.subject import Subject
from nmbc.runtime import CallbackSink, FeedSource, SafetyConfig, Session, SimulatedClock, stages
from nmbc.runtime.online import OnlineModel, TransparentAssistance
from nmbc.virtual.person import generic_subject

T0 = 300.0
LIMIT, RATE, RATIO, JUMP = 40.0, 1000.0, 0.5, 15.0
# The swap near a torque peak (phase 0.25 of the 1.1 s cycle), assistance allowed later.
SWAP_AT, ASSIST_AT = T0 + 1.375, T0 + 2.0
SETTLE = 0.5


def _stronger(base: Subject, factor: float) -> Subject:
    raw = base.data.model_dump(exclude_none=True)
    for m in raw["muscles"].values():
        m["strength"] = m.get("strength", 1.0) * factor
    return Subject.from_dict(raw, base.path)


class StandInCalibrator:
    """What the loop uses of OnlineCalibrator: records pushes, one candidate at SWAP_AT."""

    def __init__(self, subject: Subject, candidate: Subject) -> None:
        self.subject_ = subject
        self.candidate = candidate
        self.pushed: list[tuple[float, np.ndarray | None]] = []
        self.prepare = None
        self.given = False
        self.history_: list = []
        self.closed = False

    def start(self, background: bool = False) -> StandInCalibrator:
        self.start_subject_ = self.subject_
        return self

    def history_size(self, min_dt: float) -> int:
        return max(4, math.ceil(0.1 / min_dt) + 3)

    def push(self, t, emg, angles, torques=None, grf=None) -> None:
        self.pushed.append((t, None if torques is None else np.array(torques)))

    def take_accepted(self):
        last = self.pushed[-1][0] if self.pushed else -math.inf
        if not self.given and last >= SWAP_AT:
            self.given = True
            self.subject_ = self.candidate
            return self.prepare(self.candidate)
        return None

    def status(self):
        last = self.pushed[-1][0] if self.pushed else -math.inf
        may = self.given and last >= ASSIST_AT
        return SimpleNamespace(may_assist=may, accepted=int(self.given), rejected=0,
                               line=lambda: f"online: accepted {int(self.given)}")  # fmt: skip

    def confirm(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True


def test_transparent_then_swapped_then_assisted_within_the_limits(tmp_path):
    subject = generic_subject()
    cal = StandInCalibrator(subject, _stronger(subject, 2.0))
    probe = stages.build_model(subject)
    clock = SimulatedClock(T0)
    duration = 3.0
    t = T0 + np.arange(int((duration + 0.5) * 100)) / 100.0
    env, q = leg_walking(probe.channel_names, probe.coordinate_names, t, seed=2)
    ph = 2 * np.pi * (t - T0) / 1.1  # an ankle-moment-like torque stream
    tq = np.column_stack([-60 * np.clip(np.sin(ph), 0, None)
                          + np.random.default_rng(2).normal(0, 0.1, t.size)])  # fmt: skip
    emg = FeedSource("sim_emg", probe.channel_names, 100.0, clock)
    ang = FeedSource("sim_angles", probe.coordinate_names, 100.0, clock)
    torque = FeedSource("sim_torques", ("ankle_angle_r_moment",), 100.0, clock)
    for src, vals in ((emg, env), (ang, q), (torque, tq)):
        src.feed(vals, t)
    got: dict[str, list] = {"torque_biological": [], "command": []}

    def keep(key):
        return lambda v, ts: got[key].append((ts, np.array(v, dtype=float)))

    assist = ("ankle_angle_r",)
    sinks = {
        "torque_biological": CallbackSink("b", probe.dof_names, keep("torque_biological")),
        "command": CallbackSink("c", assist, keep("command")),
    }
    session = Session(
        subject,
        support_ratio=RATIO,
        limit_nm=LIMIT,
        rate_limit_nm_s=RATE,
        safety=SafetyConfig(estimate_jump_nm=JUMP),
        sources=(emg, ang),
        clock=clock,
        outlets=False,
        sinks=sinks,
        emg_stage=stages.PassThroughStage(probe.channel_names),
        assist=assist,
        emg_input="envelope",
        record=tmp_path / "rec",
        loop_options={"gc_freeze": False, "switch_interval_s": None, "linger_s": 0.0},
        online={
            "torque_source": torque,
            "calibrator": cal,
            "calibration_window": 60.0,
            "calibration_budget": 10,
            "auto_assist": True,
        },
    )
    report = session.run(duration=duration)
    loop = session.loop
    assert loop is not None and isinstance(loop.model, OnlineModel)
    assert isinstance(loop.assistance, TransparentAssistance)
    assert loop.config.command_path == "python"
    # No fault, though the swap moved the estimate by more than the jump limit in one frame.
    assert report.faults == (), [f.detail for f in report.faults]
    swaps = report.extra["online_calibration"]["swaps"]
    assert len(swaps) == 1 and swaps[0]["sample_time"] >= SWAP_AT
    ts = np.array([x[0] for x in got["torque_biological"]])
    est = np.array([x[1] for x in got["torque_biological"]])
    k = int(np.searchsorted(ts, swaps[0]["sample_time"]))
    jumps = np.abs(np.diff(est, axis=0)).max(axis=1)  # jumps[i]: frame i+1 against frame i
    assert jumps[k - 1] > JUMP  # the frame of the swap, compared with the one before it
    settling = (ts[1:] >= ts[k]) & (ts[1:] < ts[k] + SETTLE)
    assert np.all(jumps[~settling] < JUMP)  # outside the settling the gate held every frame
    # Every frame went to the calibrator once, in order, with the torque of its own time stamp.
    pushed_t = np.array([p[0] for p in cal.pushed])
    assert np.all(np.diff(pushed_t) > 0) and pushed_t.size >= ts.size - 2
    idx = np.searchsorted(t, pushed_t)
    assert np.all(t[idx] == pushed_t)
    paired = [p[1] for p in cal.pushed]
    assert sum(p is None for p in paired) <= 2  # at most the last frames, whose torque is late
    for i, p in zip(idx, paired, strict=True):
        if p is not None:
            np.testing.assert_array_equal(p, tq[i])
    # The command: exactly zero until assistance is allowed, then within limit and rate limit.
    tc = np.array([x[0] for x in got["command"]])
    cmd = np.array([x[1] for x in got["command"]])[:, 0]
    assert np.all(cmd[tc < ASSIST_AT] == 0.0)
    assert np.abs(cmd[tc > ASSIST_AT + 0.2]).max() > 1.0  # and then it assists
    assert np.all(np.abs(cmd) <= LIMIT) and np.all(np.abs(np.diff(cmd)) <= RATE * 1e-3 + 1e-9)
    # The report and the recording folder keep the calibration's outcome.
    assert cal.closed and (tmp_path / "rec" / "online_calibration.json").is_file()
    assert (tmp_path / "rec" / "calibrated_online.toml").is_file()
    from nmbc.model.subject import load_subject
    from nmbc.runtime.recording_export import export_recording

    res = export_recording(tmp_path / "rec", tmp_path / "out")
    final = load_subject(res.files["calibrated_online"])
    assert final.data.muscles["soleus_r"].strength == pytest.approx(
        2.0 * (subject.data.muscles["soleus_r"].strength or 1.0)
    )


def test_calibrate_online_needs_a_torque_stream():
    names = {"calibrate_online": "--calibrate-online", "torque_stream": "--torque-stream"}
    s = Session("s.toml", online={"calibration_budget": 10}, names=names)
    with pytest.raises(ConfigError, match="--calibrate-online needs --torque-stream"):
        s.check()


def test_the_loop_warms_the_online_model_before_each_deadline() -> None:
    """The online calibration's model wrapper is warmed like a plain stepper (the loop's
    warm-up finds its ``warm``): without it its step ran cold, at twice the plain model's time.
    The warm frame leaves nothing for the calibrator and the stepper at a frame boundary."""
    from nmbc.runtime.online import OnlineModel
    from nmbc.runtime.warmup import WarmUp
    from nmbc.virtual.person import generic_subject

    class Calibrator:
        pushed = 0

        def push(self, *args):
            Calibrator.pushed += 1

        def take_accepted(self):
            return None

        def status(self):
            return type("S", (), {"may_assist": False})()

    from nmbc.model.emgdriven import EmgDrivenModel

    stepper = EmgDrivenModel(generic_subject()).stepper()
    model = OnlineModel(stepper, Calibrator(), 40.0)
    exc = np.full(len(stepper.channel_names), 0.2)
    ang = np.zeros(len(stepper.coordinate_names))
    guard = type("G", (), {"command": np.zeros(2), "limit": 40.0, "rate_limit": 1e3})()
    warm = WarmUp((), (), model, (exc, ang, 0.01), guard)
    assert warm.model is not None
    before = stepper.state
    warm.model()
    after = stepper.state
    assert Calibrator.pushed == 0 and stepper._pending is None
    for f in ("muscles", "history_u", "history_t", "emg_floor"):
        np.testing.assert_array_equal(getattr(after, f), getattr(before, f))
    assert after.time == before.time
