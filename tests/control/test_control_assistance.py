"""Assistance: support ratio, sign, limit, rate limit, faults; against the slow twin."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmbc.control.assistance import (
    Assistance,
    AssistanceFault,
    AssistanceParams,
    BilateralAssistance,
)
from nmbc.errors import ConfigError, SafetyTrip
from reference.control_reference import assistance_reference

FAST = AssistanceParams(support_ratio=0.5, limit=40.0, rate_limit=1e9)


def test_same_sign_as_biological_torque_and_limited() -> None:
    a = Assistance(FAST)
    # OpenSim: plantarflexion moment negative -> negative assistance, limited to -40
    assert a.step(-30.0) == pytest.approx(-15.0)
    assert a.step(-120.0) == pytest.approx(-40.0)
    # a dorsiflexion moment is assisted with the same (positive) sign
    assert a.step(20.0) == pytest.approx(10.0)
    assert a.step(500.0) == pytest.approx(40.0)


def test_zero_ratio_is_zero_torque() -> None:
    a = Assistance(AssistanceParams(support_ratio=0.0))
    assert np.all(a.run(np.linspace(-90, 60, 50)) == 0.0)


def test_rate_limit_slews_a_step() -> None:
    p = AssistanceParams(support_ratio=1.0, limit=40.0, rate_limit=1000.0, dt=0.001)
    out = Assistance(p).run(np.full(60, -80.0))
    expected = -np.minimum(40.0, np.arange(1, 61) * 1.0)  # 1 N·m per 1 ms tick
    np.testing.assert_allclose(out, expected, atol=1e-12)


@pytest.mark.parametrize(
    "bad,name",
    [
        (dict(limit=150.0), "limit"),
        (dict(limit=100.5), "limit"),
        (dict(limit=0.0), "limit"),
        (dict(limit=math.nan), "limit"),
        (dict(support_ratio=1.2), "support_ratio"),
        (dict(support_ratio=-0.1), "support_ratio"),
        (dict(rate_limit=0.0), "rate_limit"),
        (dict(max_input_age=-1.0), "max_input_age"),
        (dict(actuator_peak_torque=120.0), "actuator_peak_torque"),
    ],
)
def test_bad_parameters_are_refused(bad: dict, name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        AssistanceParams(**bad)


def test_limit_never_above_actuator_peak() -> None:
    # a configuration asking for 100 N·m is allowed, one asking for more is not
    assert AssistanceParams(limit=100.0).limit == 100.0
    with pytest.raises(ConfigError, match="peak torque"):
        AssistanceParams(limit=100.0001)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_input_latches_zero_until_reset(bad: float) -> None:
    a = Assistance(FAST)
    assert a.step(-60.0) == pytest.approx(-30.0)
    assert a.step(bad) == 0.0
    assert a.fault is AssistanceFault.NONFINITE_INPUT
    assert a.step(-60.0) == 0.0  # latched
    with pytest.raises(SafetyTrip, match="NONFINITE_INPUT"):
        a.require_ok()
    a.reset()
    assert a.fault is AssistanceFault.NONE
    assert a.step(-60.0) == pytest.approx(-30.0)


def test_stale_input_is_a_fault() -> None:
    a = Assistance(AssistanceParams(max_input_age=0.05, rate_limit=1e9))
    assert a.step(-50.0, age=0.01) == pytest.approx(-30.0)
    assert a.step(-50.0, age=0.2) == 0.0
    assert a.fault is AssistanceFault.STALE_INPUT
    assert a.step(-50.0, age=0.0) == 0.0


def test_external_trip_and_support_ratio_change() -> None:
    a = Assistance(AssistanceParams(support_ratio=0.2, rate_limit=1e9))
    assert a.step(-50.0) == pytest.approx(-10.0)
    a.set_support_ratio(0.4)
    assert a.step(-50.0) == pytest.approx(-20.0)
    with pytest.raises(ConfigError, match="support_ratio"):
        a.set_support_ratio(2.0)
    a.trip("test")
    assert a.fault is AssistanceFault.EXTERNAL and a.command == 0.0
    assert a.step(-50.0) == 0.0


def test_run_equals_step_by_step() -> None:
    rng = np.random.default_rng(1)
    tau = rng.normal(-20, 40, 500)
    tau[300] = np.nan
    p = AssistanceParams(support_ratio=0.7, rate_limit=800.0)
    a, b = Assistance(p), Assistance(p)
    batch = a.run(tau)
    one = np.array([b.step(t) for t in tau])
    np.testing.assert_array_equal(batch, one)
    assert a.fault is AssistanceFault.NONFINITE_INPUT and np.all(batch[300:] == 0)


def test_bilateral_sides_are_independent() -> None:
    b = BilateralAssistance(FAST)
    out = b.step([-60.0, math.nan])
    np.testing.assert_allclose(out, [-30.0, 0.0])
    assert b.faults == {
        "ankle_angle_r": AssistanceFault.NONE,
        "ankle_angle_l": AssistanceFault.NONFINITE_INPUT,
    }
    np.testing.assert_allclose(b.step([-60.0, -60.0]), [-30.0, 0.0])
    b.reset()
    np.testing.assert_allclose(b.step([-60.0, -60.0]), [-30.0, -30.0])


def test_from_config(config) -> None:
    p = AssistanceParams.from_config(config)
    assert (p.support_ratio, p.limit, p.dt) == (0.6, 40.0, 0.001)


finite_or_not = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(min_value=-300, max_value=300),
)


@settings(max_examples=150, deadline=None)
@given(
    torques=st.lists(finite_or_not, min_size=1, max_size=200),
    ages=st.lists(st.one_of(st.floats(0, 0.1), st.just(math.nan)), min_size=200, max_size=200),
    ratio=st.floats(0, 1),
    limit=st.floats(0.5, 100),
    rate=st.floats(1, 1e5),
)
def test_never_outside_limit_and_equals_twin(torques, ages, ratio, limit, rate) -> None:
    p = AssistanceParams(support_ratio=ratio, limit=limit, rate_limit=rate, max_input_age=0.05)
    t = np.array(torques)
    a = np.array(ages[: t.size])
    out = Assistance(p).run(t, a)
    assert np.all(np.isfinite(out))
    assert np.all(np.abs(out) <= limit)
    ref = assistance_reference(ratio, limit, rate, 0.05, p.dt, t, a)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
