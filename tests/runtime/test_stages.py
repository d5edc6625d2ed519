"""The real stages behind the loop's protocols (nmbc.runtime.stages, nmbc.runtime.actuator)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy import signal

from nmbc.errors import ConfigError
from nmbc.runtime import stages
from nmbc.runtime.actuator import build_actuator
from nmbc.runtime.protocols import Actuator, AssistanceStage, EmgStage


def test_envelopes_pass_through():
    stage = stages.build_emg_stage(None, ("soleus_r",), 100.0, "envelope")
    assert isinstance(stage, EmgStage)
    x = np.array([[0.1], [0.2]])
    np.testing.assert_array_equal(stage.process(x), x)
    with pytest.raises(ConfigError, match="raw' or 'envelope"):
        stages.build_emg_stage(None, ("soleus_r",), 100.0, "filtered")


def test_raw_emg_stage_matches_scipy_and_does_not_normalise():
    processing = {
        "band_hz": [20.0, 450.0],
        "band_order": 2,
        "lowpass_hz": 6.0,
        "lowpass_order": 2,
        "causal_offset_window_s": 0.0,
        "floor_zero": False,
    }
    # The subject's MVC peaks must not be applied here: the model divides by them.
    subject = SimpleNamespace(
        data=SimpleNamespace(emg=SimpleNamespace(processing=processing, mvc={"a": 1e-3}))
    )
    rate = 2000.0
    stage = stages.build_emg_stage(subject, ("a", "b"), rate, "raw")
    rng = np.random.default_rng(3)
    x = rng.normal(0, 1e-4, (4000, 2)) * (1 + np.sin(np.arange(4000) / 300.0))[:, None]
    out = np.concatenate([stage.process(x[i : i + 7]) for i in range(0, 4000, 7)])
    band = signal.butter(2, [20.0, 450.0], btype="bandpass", fs=rate, output="sos")
    low = signal.butter(2, 6.0, btype="lowpass", fs=rate, output="sos")
    ref = signal.sosfilt(low, np.abs(signal.sosfilt(band, x, axis=0)), axis=0)
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-15)


def test_raw_emg_needs_a_rate_and_raw_settings():
    with pytest.raises(ConfigError, match="nominal sampling rate"):
        stages.build_emg_stage(None, ("a",), 0.0, "raw")
    subject = SimpleNamespace(
        data=SimpleNamespace(emg=SimpleNamespace(processing={"input": "envelope"}))
    )
    with pytest.raises(ConfigError, match="--emg-input envelope"):
        stages.build_emg_stage(subject, ("a",), 1000.0, "raw")


def test_raw_emg_below_500_hz_is_refused():
    """Issue 15 #9: a 100 Hz stream of envelopes was band-passed as raw EMG."""
    for rate in (100.0, 499.0):
        with pytest.raises(ConfigError, match=r"needs at least 500 Hz.*--emg-input envelope"):
            stages.build_emg_stage(None, ("a",), rate, "raw")
    stage = stages.build_emg_stage(None, ("a",), 100.0, "envelope")
    np.testing.assert_array_equal(stage.process(np.array([[0.25]])), [[0.25]])


def test_assistance_adapter():
    a = stages.build_assistance(
        ("ankle_angle_r", "ankle_angle_l"),
        support_ratio=0.5,
        limit=40.0,
        rate_limit=1e6,
        period=0.001,
    )
    assert isinstance(a, AssistanceStage)
    out = a.step(np.array([-100.0, -20.0]), 0.005)
    np.testing.assert_allclose(out, [-40.0, -10.0])  # ratio, then the ±40 N·m limit
    assert not a.faulted
    a.trip("test")
    np.testing.assert_array_equal(a.step(np.array([-100.0, -20.0]), 0.0), [0.0, 0.0])
    assert a.faulted
    a.reset()
    a.step(np.array([-10.0, -10.0]), 0.2)  # an estimate 200 ms old: stale
    assert a.faulted and "STALE" in a.fault_reason


def test_simulated_actuator_tracks_a_command():
    pytest.importorskip("control", reason="the controller design needs python-control")
    act = build_actuator(("ankle_angle_r",), period=0.001)
    assert isinstance(act, Actuator)
    q = np.array([0.1])
    out = [act.step(np.array([-20.0]), q, 0.001)[0] for _ in range(400)]
    # A 30 Hz bandwidth loop settles within a few tens of ms; the spring torque follows.
    assert abs(out[-1] + 20.0) < 1.0
    assert abs(out[0]) < 5.0  # it starts from rest at the first angle, not with a jump
    with pytest.raises(ConfigError, match="sample_rate"):
        build_actuator(("ankle_angle_r",), period=0.002)


def test_simulated_actuator_equals_control_simulate_with_a_moving_ankle():
    """Tick by tick, the runtime's controller + plant pair is ``nmbc.control.simulate`` (one
    compiled closed-loop kernel) with the ankle moving linearly between 100 Hz frames, one
    frame late: frame ``n`` arrives at tick ``10 n`` and is reached at tick ``10 n + 9``. The
    ankle starts away from zero, without a jump."""
    pytest.importorskip("control", reason="the controller design needs python-control")
    from nmbc.control import SeaParams, design_controller, load_control_config, simulate

    cfg = load_control_config(None)
    design, _ = design_controller(cfg)
    n = 600
    t = np.arange(n) * 1e-3
    r = -20.0 * np.sin(2 * np.pi * 1.5 * t) ** 2
    frames = 0.2 + 0.3 * np.sin(2 * np.pi * np.arange(n // 10) * 0.01)  # 1 Hz, 100 Hz frames
    held = np.repeat(frames, 10)  # what the loop passes: the newest frame
    # The load's path: frame m reached at tick 10 m + 9, linear in between (frame 0 until 9).
    path = np.interp(np.arange(n), 10 * np.arange(frames.size) + 9, frames)
    q = np.concatenate([[frames[0]], path[:-1]])  # simulate moves q[k] → q[k+1] in tick k
    ref = simulate(design, SeaParams.from_config(cfg), r, q).measured_torque
    act = build_actuator(("ankle_angle_r",), period=1e-3)
    ours = [act.step(r[k : k + 1], held[k : k + 1], 1e-3)[0] for k in range(n - 1)]
    np.testing.assert_allclose(ours, ref[1:], atol=1e-9)
    assert np.max(np.abs(ref)) > 15.0
    # The loop's warm-up before each tick steps a twin only: the same torques.
    warmed = build_actuator(("ankle_angle_r",), period=1e-3)
    with_warm_up = []
    for k in range(n - 1):
        warmed.warm_up()
        with_warm_up.append(warmed.step(r[k : k + 1], held[k : k + 1], 1e-3)[0])
    np.testing.assert_allclose(with_warm_up, ref[1:], atol=1e-9)


def test_real_model_stepper_warm_up_leaves_state_and_matches_estimate(walk36, walk36_subject):
    """``build_model`` compiles with a try_step that commits nothing: stepping walk36 frame by
    frame afterwards gives the offline estimate of a fresh model (the model's own claim, here
    through the runtime's wiring), and the stepper has the protocol's attributes."""
    from nmbc.io.trial import load_trial
    from nmbc.runtime.protocols import TorqueModel

    subject = stages.load_subject(walk36_subject)
    model = stages.build_model(subject)
    assert isinstance(model, TorqueModel)
    assert model.time == 0.0
    trial = load_trial(walk36).window(0, 2.0)
    exc = trial.emg.select(model.channel_names)
    ang = trial.angles.select(model.coordinate_names)
    dt = 1.0 / trial.rate
    online = np.array([model.step(exc[i], ang[i], dt) for i in range(trial.n_frames)])
    t, names, offline = stages.offline_estimate(subject, trial)
    np.testing.assert_array_equal(t, trial.time)
    cols = [names.index(d) for d in model.dof_names]
    np.testing.assert_allclose(online, offline[:, cols], atol=1e-9)
    assert np.ptp(online[:, model.dof_names.index("ankle_angle_r")]) > 20.0
    # The loop's warm-up: try_step on the previous frame's inputs before every tick (nine
    # per frame at 1 kHz) commits nothing: the same estimate.
    warmed = stages.build_model(subject)
    with_warm_up = []
    for i in range(trial.n_frames):
        for _ in range(9):
            warmed.try_step(exc[max(i - 1, 0)], ang[max(i - 1, 0)], dt)
        with_warm_up.append(warmed.step(exc[i], ang[i], dt))
    np.testing.assert_allclose(np.array(with_warm_up), offline[:, cols], atol=1e-9)


def test_real_model_nonfinite_input_gives_nonfinite_torque(walk36_subject):
    """The loop trips ``estimate_nonfinite`` on a NaN torque: the model must not hide a NaN
    input behind a finite number (the loop's own checks stop NaN samples first anyway)."""
    model = stages.build_model(stages.load_subject(walk36_subject))
    exc = np.full(len(model.channel_names), 0.1)
    ang = np.zeros(len(model.coordinate_names))
    exc[0] = np.nan
    out = model.try_step(exc, ang, 0.01)
    assert not np.all(np.isfinite(out.torques))


def test_build_model_refuses_a_tendon_longer_than_its_unit():
    """Issue 15 #5 for the live model: there is no trial, the neutral pose is checked."""
    from importlib import resources

    from nmbc.errors import DataError
    from nmbc.model.subject import Subject

    def subject(soleus_slack: float) -> Subject:
        geometry = resources.files("nmbc") / "data" / "geometry" / "gait2392_lowerleg.json"
        return Subject.from_dict(
            {
                "schema_version": 1, "name": "one", "geometry": str(geometry),
                "dofs": {"ankle_angle_r": ["soleus_r"]}, "channels": {"sol": ["soleus_r"]},
                "muscles": {"soleus_r": {
                    "max_isometric_force": 3549.0, "optimal_fiber_length": 0.05,
                    "tendon_slack_length": soleus_slack, "pennation_angle": 0.4363,
                }},
            }
        )  # fmt: skip

    with pytest.raises(DataError, match=r"tendon_slack_length of soleus_r \(0.8 m\)"):
        stages.build_model(subject(0.8))  # the unit is about 0.3 m long
    assert stages.build_model(subject(0.25)).dof_names == ("ankle_angle_r",)
