"""The compiled command path (``LoopConfig.command_path="compiled"``).

Its per-tick arithmetic against the Python path's objects (the control stage's assistance,
``CommandGuard``, ``SimulatedActuator``), tick for tick; its configuration errors; and runs on
the real clock over loopback LSL: every frame estimated, the command bounded, rate-limited and
equal to the slew-limited support ratio × the estimate, a non-finite estimate latching the
command to zero, and a stop ramping it down. ``tests/cli/test_runtime_cli.py`` runs it through
``nmbc run`` (the default there) with the real model and the simulated actuator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from nmbc.errors import ConfigError
from nmbc.io.trial import load_trial
from nmbc.runtime import FaultCause, LoopConfig, RealtimeLoop, stages
from nmbc.runtime import _command as cmdk
from nmbc.runtime import _kernels as rk
from nmbc.runtime.actuator import build_actuator
from nmbc.runtime.recording import RecordingWriter, read_recording
from nmbc.runtime.safety import CommandGuard

from .doubles import (
    ANGLE_NAMES,
    DOF_NAMES,
    EMG_NAMES,
    FakeClock,
    FirstOrderModel,
    ListSink,
    PassThrough,
    RatioAssistance,
    ScriptedSource,
    default_model,
    synthetic_gait,
)
from .harness import run_replay

DOFS = ("ankle_angle_r", "ankle_angle_l")


def _assistance(ratio: float = 0.5):
    return stages.build_assistance(
        DOFS, support_ratio=ratio, limit=40.0, rate_limit=1000.0, period=1e-3
    )


def test_command_tick_equals_the_python_path():
    """Assistance per side + guard, compiled, = the adapter + CommandGuard, tick for tick,
    through an external trip, a reset, a stop and a non-finite estimate on one side."""
    rng = np.random.default_rng(11)
    n_ticks = 1500
    torques = np.cumsum(rng.normal(0, 3.0, (n_ticks, 2)), axis=0) - 60.0
    ages = rng.uniform(0.0, 0.03, n_ticks)
    torques[1200, 0] = math.nan  # one side's input: both sides go to zero at once
    tripped = np.zeros(n_ticks, dtype=bool)
    tripped[300:450] = True
    reset_at = 450
    stopping = np.zeros(n_ticks, dtype=bool)
    stopping[900:1000] = True

    py, guard = _assistance(), CommandGuard(2, 40.0, 1000.0, 1e-3)
    a_p, a_s, _ = _assistance().compiled_parts()
    cmd, targets = np.zeros(2), np.zeros(2)
    assist_tripped = False
    latched_py = latched_c = False
    for k in range(n_ticks):
        if k == reset_at:
            py.reset()
            assist_tripped = False
            a_s[:] = np.zeros_like(a_s)
        # the Python path (RealtimeLoop.tick_command)
        trip = bool(tripped[k]) or latched_py
        if trip and not assist_tripped:
            py.trip("test")
            assist_tripped = True
        target = py.step(torques[k], float(ages[k]))
        faulted = not trip and py.faulted
        want = guard.step(target, zero=trip or faulted or bool(stopping[k]))
        latched_py = latched_py or faulted
        # the compiled tick, fed the same flags
        side = cmdk.command_tick(
            10.0 + ages[k], torques[k], 10.0, True, bool(tripped[k]) or latched_c,
            bool(stopping[k]), a_p, a_s, 40.0, 1.0, targets, cmd,
        )  # fmt: skip
        latched_c = latched_c or side >= 0
        np.testing.assert_array_equal(cmd, want, err_msg=f"tick {k}")
    assert latched_py and latched_c  # the NaN latched both
    assert np.all(cmd == 0.0)


class _LoadPositionReference:
    """The ankle interpolation of ``SimulatedActuator`` written out in plain Python (the
    implementation the compiled kernel replaced): the load moves linearly to each new frame's
    angle over the median of the last eight frame intervals (ticks), relative to the first."""

    def __init__(self, n: int) -> None:
        self.q0: list[float] | None = None
        self.target = [0.0] * n
        self.pos = [0.0] * n
        self.inc = [0.0] * n
        self.remaining = 0
        self.since_frame = 0
        self.intervals: list[float] = []

    def step(self, angles: np.ndarray) -> list[float]:
        n = len(self.pos)
        if self.q0 is None:
            self.q0 = [float(a) for a in angles]
        rel = [float(angles[i]) - self.q0[i] for i in range(n)]
        if rel != self.target:
            if self.since_frame > 0:
                self.intervals = [*self.intervals, float(self.since_frame)][-8:]
            ticks = round(float(np.median(self.intervals))) if self.intervals else 1
            self.remaining = max(ticks, 1)
            self.target = rel
            self.inc = [(self.target[i] - self.pos[i]) / self.remaining for i in range(n)]
            self.since_frame = 0
        self.since_frame += 1
        if self.remaining > 1:
            self.pos = [self.pos[i] + self.inc[i] for i in range(n)]
            self.remaining -= 1
        else:
            self.pos = list(self.target)
            self.remaining = 0
        return self.pos


def test_load_position_equals_the_reference_interpolation():
    """The compiled ankle interpolation (which ``SimulatedActuator.step`` and the compiled
    command path both call) = the plain-Python interpolation (frames every 8-12 ticks, in
    bursts, and an ankle standing still)."""
    act = build_actuator(DOFS, period=1e-3)
    parts = act.compiled_parts()
    ref = _LoadPositionReference(len(DOFS))
    rng = np.random.default_rng(5)
    angles = np.array([0.1, -0.2])
    pos = parts.load["pos"]  # a view of the field
    for k in range(3000):
        if k % int(rng.integers(8, 13)) == 0 and not 1500 <= k < 1700:
            angles = angles + rng.normal(0.0, 0.01, 2)
        want = ref.step(angles.copy())
        rk._load_position(angles.copy(), parts.load, parts.intervals, parts.tracker)
        np.testing.assert_allclose(pos, want, rtol=0, atol=1e-15, err_msg=f"tick {k}")


def _loop(**kw):
    clock = FakeClock(1000.0)
    t, e, a = synthetic_gait(1000.0, 1.0)
    args = dict(
        emg_source=ScriptedSource("emg", EMG_NAMES, 100.0, t, e, clock),
        angle_source=ScriptedSource("ang", ANGLE_NAMES, 100.0, t, a, clock),
        emg_stage=PassThrough(EMG_NAMES),
        model=default_model(),
        assistance=RatioAssistance(DOF_NAMES),
        clock=clock,
        config=LoopConfig(command_path="compiled"),
    )
    args.update(kw)
    return RealtimeLoop(**args)


def test_compiled_path_names_what_it_cannot_run():
    from nmbc.runtime import MonotonicClock

    with pytest.raises(ConfigError, match="real clock"):
        _loop()
    with pytest.raises(ConfigError, match="RatioAssistance"):
        _loop(clock=MonotonicClock())
    dofs = tuple(DOF_NAMES)
    assistance = stages.build_assistance(
        dofs, support_ratio=0.3, limit=40.0, rate_limit=1000.0, period=1e-3
    )
    with pytest.raises(ConfigError, match=r"LSL outlet.*ListSink"):
        _loop(clock=MonotonicClock(), assistance=assistance, command_sink=ListSink("cmd", dofs))
    with pytest.raises(ConfigError, match="command_path"):
        LoopConfig(command_path="numba")
    for bad in (-1e-6, math.nan, math.inf):
        with pytest.raises(ConfigError, match="compiled_model_warm_s"):
            LoopConfig(command_path="compiled", compiled_model_warm_s=bad)


CHANNELS = ("soleus_r", "med_gas_r", "lat_gas_r", "tib_ant_r")
COORDS = ("ankle_angle_r", "knee_angle_r")


class _NanAfter(FirstOrderModel):
    """The double, whose estimate turns NaN from frame ``k`` on."""

    def __init__(self, k: int) -> None:
        super().__init__(
            CHANNELS,
            COORDS,
            ("ankle_angle_r", "knee_angle_r"),
            weights=np.array([[-300.0, -60.0, -60.0, 50.0], [0.0, 20.0, 20.0, 0.0]]),
            stiffness=np.array([[-10.0, 0.0], [0.0, -2.0]]),
            record_calls=False,
        )
        self.k, self.n = k, 0

    def step(self, excitations, angles, dt):
        self.n += 1
        out = super().step(excitations, angles, dt)
        return out * math.nan if self.n > self.k else out


def _slewed(target: np.ndarray, step: float) -> np.ndarray:
    out, prev = np.empty_like(target), 0.0
    for i, x in enumerate(target):
        prev += float(np.clip(x - prev, -step, step))
        out[i] = prev
    return out


@pytest.mark.lsl
@pytest.mark.usefixtures("lsl_ok")
def test_compiled_run_over_lsl_follows_the_estimate_and_latches_a_nan(walk36, tmp_path):
    from nmbc.runtime import SafetyConfig

    trial = load_trial(walk36).window(0, 3.0)
    assistance = stages.build_assistance(
        ("ankle_angle_r",), support_ratio=0.3, limit=40.0, rate_limit=1000.0, period=1e-3
    )
    run = run_replay(
        trial,
        _NanAfter(200),  # 2 s of frames, then NaN
        assistance,
        tmp_path,
        loop_config=LoopConfig(command_path="compiled"),
        safety=SafetyConfig(watchdog_s=0.5),  # a computation test (see test_e2e.py)
        export=False,
    )
    rep = run.report
    assert rep.extra["command_path"] == "compiled"
    assert rep.model_updates == trial.n_frames  # every frame estimated once
    assert [f.cause for f in rep.faults] == [FaultCause.ESTIMATE_NONFINITE]
    assert rep.tripped_at_end
    # About 3000 ticks at 1 kHz; the loop's timing is the benchmark's business, and a loaded
    # machine misses some, so only that the 1 kHz loop ran and a tick fits in its period.
    assert rep.ticks > 1000 and rep.tick.p50 < 1e-3
    rec = read_recording(run.recording_dir)
    cmd = rec["command"]
    c = cmd.values[:, 0]
    assert np.all(np.abs(c) <= 40.0)
    assert np.max(np.abs(np.diff(c))) <= 1.0 + 1e-12  # 1000 N·m/s at 1 kHz
    assert np.all(np.diff(cmd.clock) > 0)  # one row per tick, in order
    # Before the NaN: 0.3 × the newest estimate (zero-order hold), slew-limited.
    bio = rec["torque_biological"]
    t_nan = rep.faults[0].time
    finite = np.isfinite(bio.values[:, 0])
    idx = np.searchsorted(bio.clock[finite], cmd.clock, side="right") - 1
    live = (idx >= 0) & (cmd.clock < t_nan)
    target = np.clip(0.3 * bio.values[finite, 0][idx[live]], -40.0, 40.0)
    assert np.min(target) < -10.0
    # Compare from the first estimate on, after the slew from rest has caught up (0.2 s).
    first = np.argmax(live)
    ok = cmd.clock[live] > cmd.clock[first] + 0.2
    err = c[live][ok] - _slewed(target, 1.0)[ok]
    assert np.sqrt(np.mean(err**2)) < 1.0
    # After the fault: ramped to zero within limit / rate + a few ms, and zero from then on.
    after = cmd.clock > t_nan + 40.0 / 1000.0 + 0.01
    assert after.sum() > 100 and np.all(c[after] == 0.0)


def test_compiled_reset_after_an_assistance_fault_holds(tmp_path):
    """Issue 15 #4: on the compiled path, the first reset after a fault the assistance
    latched (its input went stale) must hold: the fault code the kernel reported was read
    again in the same turn as the reset and re-latched the command at the reset's time.

    Real clock, scripted inputs on it: the joint angles stop for 300 ms (longer than the
    assistance's 150 ms input age, shorter than the safety watchdog), then come back; a reset
    is asked for 0.4 s later. (Generous ages: on a loaded machine an estimate can be 30 ms
    late, and a second STALE_INPUT after the reset would then be real.)"""
    import threading
    import time

    from nmbc.runtime import MonotonicClock, SafetyConfig

    clock = MonotonicClock()
    t, e, a = synthetic_gait(0.0, 2.5)
    keep = ~((t >= 0.6) & (t < 0.9))  # the angle stream's pause
    emg = ScriptedSource("emg", EMG_NAMES, 100.0, t.copy(), e, clock)
    ang = ScriptedSource("ang", ANGLE_NAMES, 100.0, t[keep].copy(), a[keep], clock)
    assistance = stages.build_assistance(
        DOF_NAMES, support_ratio=0.5, limit=40.0, rate_limit=1000.0, period=1e-3,
        max_input_age=0.15,
    )  # fmt: skip
    loop = RealtimeLoop(
        emg_source=emg,
        angle_source=ang,
        emg_stage=PassThrough(EMG_NAMES),
        model=default_model(),
        assistance=assistance,
        clock=clock,
        config=LoopConfig(command_path="compiled", discard_backlog=False),
        safety=SafetyConfig(watchdog_s=0.6, max_dropped_samples=40),
        recorder=RecordingWriter(tmp_path / "rec", {"support_ratio": 0.5}),
    )
    t0 = clock.now() + 0.1
    emg.times += t0
    ang.times += t0
    threading.Timer(max(t0 + 1.3 - clock.now(), 0.0), loop.request_reset).start()
    rep = loop.run(duration=t0 + 2.0 - time.monotonic())
    causes = [(f.cause, f.detail) for f in rep.faults]
    assert causes == [(FaultCause.ASSISTANCE, "ankle_angle_r: STALE_INPUT")], causes
    assert rep.faults[0].time == pytest.approx(t0 + 0.6 + 0.15, abs=0.05)
    assert rep.resets == 1
    assert not rep.tripped_at_end  # the reset held
    cmd = read_recording(tmp_path / "rec")["command"]
    after = (cmd.clock > t0 + 1.4) & (cmd.clock < t0 + 1.9)
    # assisting again (ticks are missed on a loaded machine: not counted here)
    assert after.sum() > 50 and np.all(cmd.values[after, 0] != 0.0)
