"""The warm-up before each tick (``LoopConfig.warm_up_s``) must change nothing of the run.

The loop wakes early and calls each stage's ``warm_up()`` (and the model's ``try_step``) on
scratch data, so that the tick itself finds its code in the caches. The reference for every
check here is the same run, or the same component, without any warm-up.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from nmbc.errors import ConfigError
from nmbc.runtime import FaultCause, LoopConfig, SafetyConfig, SafetyMonitor

from .doubles import synthetic_gait
from .test_faults import LIMIT, RATE, T0, assert_bounded, build

BOTH = ("ankle_angle_r", "ankle_angle_l")


class TryStepModel:
    """Wraps the model double: counts ``try_step`` calls, which compute on a copy."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.channel_names = inner.channel_names
        self.coordinate_names = inner.coordinate_names
        self.dof_names = inner.dof_names
        self.tries = 0

    @property
    def calls(self):
        return self.inner.calls

    def step(self, excitations, angles, dt):
        return self.inner.step(excitations, angles, dt)

    def try_step(self, excitations, angles, dt):
        self.tries += 1
        assert excitations.shape == (len(self.channel_names),)
        assert angles.shape == (len(self.coordinate_names),)
        assert dt == pytest.approx(0.01)


class Spy:
    def __init__(self, fail: bool = False) -> None:
        self.calls = 0
        self.fail = fail

    def warm_up(self) -> None:
        self.calls += 1
        if self.fail:
            raise RuntimeError("warm-up broke")


def _run(warm_up_s: float, nan_at: int | None = 120, extra=None):
    from .doubles import default_model

    t, _e, a = synthetic_gait(T0, 2.0)
    a = a.copy()
    if nan_at is not None:
        a[nan_at, 0] = np.nan  # a fault, so that the safety path is exercised too
    model = TryStepModel(default_model())
    loop, _clock, cmd, bio, _assistance = build(ang=(t, a), model=model)
    loop.config = LoopConfig(warm_up_s=warm_up_s)
    loop.warm.commands.extend(extra or [])
    report = loop.run(duration=1.5)
    return report, cmd, bio, model, loop


def test_warm_up_changes_no_output_and_runs_before_each_tick():
    ref, cmd_ref, bio_ref, model_ref, _ = _run(0.0)
    spy = Spy()
    rep, cmd, bio, model, _loop = _run(300e-6, extra=[spy.warm_up])
    # Same commands, estimates, faults and model inputs as without warm-up.
    np.testing.assert_array_equal(cmd.array()[1], cmd_ref.array()[1])
    np.testing.assert_array_equal(cmd.array()[0], cmd_ref.array()[0])
    np.testing.assert_array_equal(bio.array()[1], bio_ref.array()[1])
    assert [f.cause for f in rep.faults] == [f.cause for f in ref.faults] == [FaultCause.NONFINITE]
    assert len(model.calls) == len(model_ref.calls) > 100
    for (dt, u, q), (dt_r, u_r, q_r) in zip(model.calls, model_ref.calls, strict=True):
        assert dt == dt_r
        np.testing.assert_array_equal(u, u_r)
        np.testing.assert_array_equal(q, q_r)
    assert_bounded(cmd)
    # Called once before each tick (the last tick ends the run), the model tried each time.
    assert rep.ticks - 2 <= spy.calls <= rep.ticks
    assert model.tries == spy.calls
    assert model_ref.tries == 0


def test_failing_warm_up_is_dropped_and_logged(caplog):
    bad = Spy(fail=True)
    with caplog.at_level(logging.ERROR, logger="nmbc.runtime.warmup"):
        rep, cmd, _bio, _model, _loop = _run(300e-6, nan_at=None, extra=[bad.warm_up])
    assert bad.calls == 1
    assert rep.faults == () and not rep.tripped_at_end
    assert rep.ticks >= 1400
    assert "warm-up call" in caplog.text and "dropped" in caplog.text
    assert_bounded(cmd)


def test_warm_up_s_must_be_a_non_negative_number():
    with pytest.raises(ConfigError, match="warm_up_s"):
        LoopConfig(warm_up_s=-1e-4)
    with pytest.raises(ConfigError, match="warm_up_s"):
        LoopConfig(warm_up_s=float("nan"))


def test_safety_warm_up_changes_no_check():
    """The same samples, with and without warm-ups between chunks: the same faults, masks
    and counts (NaN, out of range, a gap, a flat channel)."""
    rng = np.random.default_rng(3)
    n, k = 600, 3
    t = 10.0 + np.arange(n) * 0.01
    t = np.delete(t, [300, 301, 302])  # a gap of three samples
    x = rng.normal(0.0, 0.1, (t.size, k))
    x[50, 1] = np.nan
    x[100:, 2] = 0.25  # flat from here: disconnected after flat_s
    ang = np.deg2rad(rng.uniform(-20, 20, (t.size, 1)))
    ang[200, 0] = np.deg2rad(80.0)  # out of range
    results = []
    for warm in (False, True):
        mon = SafetyMonitor(SafetyConfig(limit_nm=LIMIT, rate_limit_nm_s=RATE))
        mon.add_stream("emg", ("a", "b", "c"), 100.0, kind="emg")
        mon.add_stream("ang", ("ankle_angle_r",), 100.0, kind="angles")
        masks = []
        for i in range(0, t.size, 7):
            if warm:
                mon.warm_up()
            sl = slice(i, i + 7)
            masks.append(mon.check_samples("emg", x[sl], t[sl], float(t[sl][-1])))
            masks.append(mon.check_samples("ang", ang[sl], t[sl], float(t[sl][-1])))
            mon.check_excitations(("a", "b", "c"), np.abs(x[sl]), t[sl], float(t[sl][-1]))
        results.append(
            (
                [(f.cause, f.stream, f.channel, f.sample_time) for f in mon.faults],
                np.concatenate(masks),
                mon.stream_counts(),
            )
        )
    (f0, m0, c0), (f1, m1, c1) = results
    causes = {c for c, *_ in f0}
    assert {FaultCause.NONFINITE, FaultCause.DROPPED, FaultCause.ANGLE_RANGE} <= causes
    assert FaultCause.EMG_DISCONNECTED in causes
    assert f1 == f0
    np.testing.assert_array_equal(m1, m0)
    assert c1 == c0


def test_real_assistance_warm_up_changes_nothing():
    from nmbc.runtime import stages

    def make():
        return stages.build_assistance(
            BOTH, support_ratio=0.5, limit=LIMIT, rate_limit=RATE, period=1e-3
        )

    a, b = make(), make()
    t = np.arange(800) * 1e-3
    bio = np.stack([-100 * np.sin(2 * np.pi * t) ** 2, -60 * np.sin(2 * np.pi * t + 1) ** 2], 1)
    out_a, out_b = [], []
    for i in range(t.size):
        if i == 500:
            a.trip("test")
            b.trip("test")
        b.warm_up()
        out_a.append(a.step(bio[i], 0.004))
        out_b.append(b.step(bio[i], 0.004))
    np.testing.assert_array_equal(np.array(out_b), np.array(out_a))
    assert np.abs(np.array(out_a)).max() == pytest.approx(LIMIT)
    assert a.faulted and b.faulted and a.fault_reason == b.fault_reason
