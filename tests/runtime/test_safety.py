"""Command guard and safety settings, independent of the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmbc.errors import ConfigError
from nmbc.runtime.safety import (
    CommandGuard,
    FaultCause,
    SafetyConfig,
    SafetyMonitor,
    load_safety_config,
)

finite = st.floats(-1e4, 1e4, allow_nan=False)
target = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(-math.inf))


@settings(max_examples=200, deadline=None)
@given(
    targets=st.lists(st.tuples(target, target), min_size=1, max_size=300),
    limit=st.floats(1.0, 100.0),
    rate=st.floats(10.0, 1e4),
    trip_at=st.integers(0, 300),
)
def test_guard_bounds_every_tick(targets, limit, rate, trip_at):
    period = 1e-3
    g = CommandGuard(2, limit, rate, period)
    prev = np.zeros(2)
    for k, tgt in enumerate(targets):
        cmd = g.step(np.array(tgt), zero=k >= trip_at).copy()
        assert np.all(np.isfinite(cmd))
        assert np.all(np.abs(cmd) <= limit)
        assert np.all(np.abs(cmd - prev) <= rate * period * (1 + 1e-12))
        prev = cmd
    # Once tripped, zero is reached within limit / rate and held exactly.
    if trip_at + math.ceil(limit / (rate * period)) + 1 < len(targets):
        assert g.at_zero


def test_guard_tracks_target_inside_bounds():
    g = CommandGuard(1, 40.0, 1000.0, 1e-3)
    for _ in range(10):
        out = g.step(np.array([-5.0]))
    assert out[0] == -5.0  # 5 N·m needs 5 ticks at 1 N·m per tick
    assert g.step(np.array([100.0]))[0] == -4.0


def test_guard_rejects_bad_settings():
    with pytest.raises(ValueError):
        CommandGuard(1, 0.0, 1.0, 1e-3)


def test_default_angle_ranges():
    cfg = SafetyConfig()
    lo, hi = cfg.angle_range("ankle_angle_l")
    assert (math.degrees(lo), math.degrees(hi)) == pytest.approx((-60, 60))
    lo, hi = SafetyConfig(angle_ranges_deg={"ankle_angle": (-30, 20)}).angle_range("ankle_angle_r")
    assert math.degrees(hi) == pytest.approx(20)
    lo, hi = SafetyConfig(angle_ranges_deg={"ankle_angle_r": (-10, 10)}).angle_range(
        "ankle_angle_r"
    )
    assert math.degrees(lo) == pytest.approx(-10)
    assert cfg.angle_range("lumbar_extension") == pytest.approx((-math.pi, math.pi))


def test_load_safety_config(tmp_path):
    p = tmp_path / "safety.toml"
    p.write_text(
        "[safety]\nlimit_nm = 30\nwatchdog_s = 0.1\n[safety.angle_ranges_deg]\n"
        "ankle_angle = [-35, 25]\n"
    )
    cfg = load_safety_config(p)
    assert cfg.limit_nm == 30 and cfg.watchdog_s == 0.1
    assert cfg.angle_ranges_deg["ankle_angle"] == (-35, 25)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("limit_nm = 150\n", r"limit_nm: .*100.*got 150"),
        ("limit = 30\n", r"limit: Extra inputs"),
        ("watchdog_s = -1\n", r"watchdog_s"),
        ("[angle_ranges_deg]\nankle_angle = [10, -10]\n", r"angle_ranges_deg"),
        ("limit_nm = \n", r"not valid TOML"),
        ("schema_version = 2\n", r"schema_version"),
    ],
)
def test_bad_safety_config_names_field(tmp_path, text, match):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as e:
        load_safety_config(p)
    assert str(p) in str(e.value)


def test_missing_safety_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_safety_config(tmp_path / "none.toml")


def test_monitor_records_each_fault_once_until_reset():
    m = SafetyMonitor(SafetyConfig())
    m.add_stream("a", ["ankle_angle_r"], 100.0, kind="angles")
    bad = np.array([[np.nan]])
    for k in range(5):
        m.check_samples("a", bad, np.array([10.0 + 0.01 * k]), 10.0 + 0.01 * k)
    assert len(m.faults) == 1 and m.counts["nonfinite_sample"] == 5
    ok, why = m.reset(10.045)
    assert not ok and "nonfinite_sample" in why
    m.check_samples("a", np.array([[0.1]]), np.array([10.05]), 10.05)
    assert m.reset(10.06)[0]
    assert not m.tripped
    m.check_samples("a", bad, np.array([10.06]), 10.06)
    assert len(m.faults) == 2  # a new fault after the reset is recorded again


def test_monitor_kind_checked():
    with pytest.raises(ValueError):
        SafetyMonitor().add_stream("x", ["a"], 1.0, kind="force")


def test_operator_trip():
    m = SafetyMonitor()
    m.trip(1.0, FaultCause.OPERATOR, "operator", "stop button")
    assert m.tripped and m.reset(1.1)[0]


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("rate_limit_nm_s = inf\n", "rate_limit_nm_s"),
        ("rate_limit_nm_s = 1e9\n", "rate_limit_nm_s"),
        ("estimate_jump_nm = inf\n", "estimate_jump_nm"),
        ("watchdog_s = 1e9\n", "watchdog_s"),
        ("limit_nm = nan\n", "limit_nm"),
        ("emg_full_scale = inf\n", "emg_full_scale"),
        ("saturation_s = inf\n", "saturation_s"),
        ("flat_s = 1e12\n", "flat_s"),
        ("max_excitation = inf\n", "max_excitation"),
        ("max_dropped_samples = 1000000000\n", "max_dropped_samples"),
        ("flat_tolerance = inf\n", "flat_tolerance"),
        ("[angle_ranges_deg]\nankle_angle = [-1e9, 1e9]\n", "angle_ranges_deg"),
    ],
)
def test_no_safety_check_can_be_switched_off_from_a_file(tmp_path, text, field):
    """Every setting has finite bounds: an infinite rate limit or watchdog is refused."""
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=field) as e:
        load_safety_config(p)
    assert str(p) in str(e.value)


def test_effective_limits_are_the_most_restrictive_of_file_and_options(tmp_path):
    from nmbc.runtime.safety import effective_safety_config

    p = tmp_path / "s.toml"
    p.write_text("[safety]\nlimit_nm = 10\n")
    file_cfg = load_safety_config(p)
    # The CLI's defaults (no option given) must not overwrite the file's value.
    cfg, src = effective_safety_config(file_cfg, file=str(p))
    assert cfg.limit_nm == 10.0 and src["limit_nm"].source == "file"
    assert cfg.rate_limit_nm_s == 1000.0 and src["rate_limit_nm_s"].source == "default"
    # A looser option does not loosen the file, and the report says why.
    cfg, src = effective_safety_config(file_cfg, file=str(p), limit_nm=40.0, rate_limit_nm_s=500)
    assert cfg.limit_nm == 10.0 and "--limit 40 is less restrictive" in src["limit_nm"].overruled
    assert cfg.rate_limit_nm_s == 500.0 and src["rate_limit_nm_s"].source == "--rate-limit"
    # A tighter option tightens it.
    cfg, src = effective_safety_config(file_cfg, file=str(p), limit_nm=5.0)
    assert cfg.limit_nm == 5.0 and src["limit_nm"].source == "--limit"
    # Without a file the option replaces the default, and the result is validated.
    cfg, _ = effective_safety_config(SafetyConfig(), limit_nm=60.0)
    assert cfg.limit_nm == 60.0
    for kw, name in (
        ({"rate_limit_nm_s": math.inf}, "--rate-limit"),
        ({"limit_nm": 150}, "--limit"),
    ):
        with pytest.raises(ConfigError, match=name):
            effective_safety_config(SafetyConfig(), **kw)


def test_loop_validates_settings_that_skipped_validation():
    """``model_copy(update=...)`` skips pydantic; the loop validates what it is given."""
    from nmbc.runtime import LoopConfig, RealtimeLoop

    from .doubles import (
        ANGLE_NAMES,
        DOF_NAMES,
        EMG_NAMES,
        FakeClock,
        PassThrough,
        RatioAssistance,
        ScriptedSource,
        default_model,
        synthetic_gait,
    )

    clock = FakeClock()
    t, e, a = synthetic_gait(clock.t, 0.1)
    bad = SafetyConfig().model_copy(update={"rate_limit_nm_s": math.inf, "limit_nm": 400.0})
    with pytest.raises(ConfigError, match="safety settings: limit_nm"):
        RealtimeLoop(
            emg_source=ScriptedSource("e", EMG_NAMES, 100.0, t, e, clock),
            angle_source=ScriptedSource("a", ANGLE_NAMES, 100.0, t, a, clock),
            emg_stage=PassThrough(EMG_NAMES),
            model=default_model(),
            assistance=RatioAssistance(DOF_NAMES),
            clock=clock,
            config=LoopConfig(),
            safety=bad,
        )
