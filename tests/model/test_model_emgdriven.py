"""The EMG-driven model: torque assembly, streaming = offline, stiffness, calibration support."""

from __future__ import annotations

import math

import numpy as np
import pytest
from stub_geometry import leg_geometry

from nmbc.errors import ConfigError, DataError
from nmbc.io.trial import Signals, Trial
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.model.subject import Subject
from nmbc.muscle import MuscleTendonOptions


def subject(**model) -> Subject:
    muscles = {
        "soleus_r": {"max_isometric_force": 3549.0, "optimal_fiber_length": 0.05,
                     "tendon_slack_length": 0.25, "pennation_angle": 0.436, "shape_factor": -1.5,
                     "strength": 0.8, "delay": 0.02, "damping": 0.2},
        "med_gas_r": {"max_isometric_force": 1558.0, "optimal_fiber_length": 0.06,
                      "tendon_slack_length": 0.39, "pennation_angle": 0.297, "shape_factor": -0.5},
        "tib_ant_r": {"max_isometric_force": 905.0, "optimal_fiber_length": 0.098,
                      "tendon_slack_length": 0.21, "pennation_angle": 0.087, "shape_factor": -2.0,
                      "delay": 0.035},
    }  # fmt: skip
    return Subject.from_dict(
        {
            "schema_version": 1,
            "name": "stub",
            "geometry": "none.json",
            "model": model,
            "dofs": {
                "ankle_angle_r": ["soleus_r", "med_gas_r", "tib_ant_r"],
                "knee_angle_r": ["med_gas_r"],
            },
            "channels": {"sol": ["soleus_r"], "gas": ["med_gas_r"], "ta": ["tib_ant_r"]},
            "emg": {"mvc": {"sol": 0.5, "gas": 0.4, "ta": 0.3}},
            "muscles": muscles,
        }
    )


def walking(n: int = 300, rate: float = 100.0, seed: int = 3) -> Trial:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    ph = 2 * np.pi * t / 1.1
    env = np.column_stack(
        [
            0.02 + 0.3 * np.clip(np.sin(ph), 0, None) ** 2,
            0.02 + 0.25 * np.clip(np.sin(ph - 0.2), 0, None) ** 2,
            0.02 + 0.15 * np.clip(-np.sin(ph), 0, None) ** 2,
        ]
    ) * (1 + 0.05 * rng.standard_normal((n, 3)))  # fmt: skip
    angles = np.column_stack([np.radians(-30 + 25 * np.cos(ph)), np.radians(5 + 12 * np.sin(ph))])
    return Trial(
        "walk",
        t,
        Signals(("sol", "gas", "ta"), env, "emg.sto"),
        Signals(("knee_angle_r", "ankle_angle_r"), angles, "ik.sto"),
        Signals(("ankle_angle_r",), -60 * np.clip(np.sin(ph), 0, None)[:, None] ** 2, "id.sto"),
    )


@pytest.mark.parametrize("tendon", ["elastic", "stiff"])
def test_torque_is_force_times_moment_arm(tendon: str) -> None:
    geo = leg_geometry()
    model = EmgDrivenModel(subject(tendon=tendon), geometry=geo)
    trial = walking()
    est = model.estimate(trial)
    assert est.n_failed == 0
    out = geo.evaluate(trial.angles.select(geo.coordinate_names))
    r = out.moment_arms  # (n, 3 muscles, coords knee, ankle)
    F = est.forces.values
    np.testing.assert_allclose(est.torques["ankle_angle_r"], (F * r[:, :, 1]).sum(1), rtol=1e-12)
    np.testing.assert_allclose(est.torques["knee_angle_r"], F[:, 1] * r[:, 1, 0], rtol=1e-12)
    assert est.torques["ankle_angle_r"].min() < -20  # plantarflexion moment in stance
    # Excitations are envelope / MVC, mixed: here one channel per muscle.
    np.testing.assert_allclose(est.excitations["soleus_r"], trial.emg["sol"] / 0.5)


@pytest.mark.parametrize(
    "options",
    [
        MuscleTendonOptions(tendon="elastic"),
        MuscleTendonOptions(tendon="stiff", activation="recursive"),
        MuscleTendonOptions.ceinms_rt(tendon="elastic"),
        MuscleTendonOptions.ceinms_rt(tendon="stiff", activation="recursive"),
    ],
    ids=["nmbc-elastic", "nmbc-stiff-recursive", "ceinms-elastic", "ceinms-stiff-recursive"],
)
def test_streaming_matches_offline_sample_for_sample(options: MuscleTendonOptions) -> None:
    model = EmgDrivenModel(subject(), geometry=leg_geometry(), options=options)
    trial = walking()
    est = model.estimate(trial)
    stepper = model.stepper(min_dt=0.01)
    q = trial.angles.select(stepper.coordinate_names)
    torques = np.empty_like(est.torques.values)
    forces = np.empty_like(est.forces.values)
    dts = np.diff(trial.time, prepend=trial.time[0] - 0.01)
    for i in range(trial.n_frames):
        torques[i] = stepper.step(trial.emg.values[i], q[i], dts[i])
        forces[i] = stepper.last().forces
    np.testing.assert_allclose(forces, est.forces.values, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(torques, est.torques.values, rtol=1e-10, atol=1e-9)


def test_try_step_leaves_the_committed_state() -> None:
    model = EmgDrivenModel(subject(), geometry=leg_geometry())
    trial = walking(50)
    s = model.stepper()
    q = trial.angles.select(s.coordinate_names)
    for i in range(20):
        s.step(trial.emg.values[i], q[i], 0.01)
    saved = s.state
    tried = s.try_step(trial.emg.values[20] * 3, q[20], 0.01)
    assert s.time == pytest.approx(0.20)
    np.testing.assert_array_equal(s.state.muscles, saved.muscles)
    real = s.step(trial.emg.values[20], q[20], 0.01)
    assert not np.allclose(real, tried.torques)
    s.reset(saved)
    again = s.step(trial.emg.values[20], q[20], 0.01)
    np.testing.assert_array_equal(again, real)
    s.reset(saved)
    s.try_step(trial.emg.values[20], q[20], 0.01)
    s.commit()
    np.testing.assert_array_equal(s.last().torques, real)
    with pytest.raises(ConfigError, match="try_step"):
        s.commit()
    with pytest.raises(DataError, match="3 excitations"):
        s.step(np.zeros(2), q[0], 0.01)


@pytest.mark.parametrize("tendon", ["elastic", "stiff"])
def test_joint_stiffness_against_finite_difference(tendon: str) -> None:
    """K = −∂τ/∂θ at fixed activation: model vs a central difference of static torques."""
    geo = leg_geometry()
    model = EmgDrivenModel(subject(tendon=tendon), geometry=geo)
    names = model.muscle_names

    def static(q, exc):
        out = geo.evaluate(q[None])
        ma = np.stack([out.moment_arms[:, :, 1], out.moment_arms[:, :, 0]], axis=-1)
        slopes = np.stack([geo.c[None, :, 1], geo.c[None, :, 0]], axis=-1)
        return model.estimate_kinematics(
            np.array([0.0]), exc[None], out.lengths, ma, moment_arm_slopes=slopes
        )

    exc = np.array([0.6, 0.4, 0.1])
    for q in ([-0.5, 0.1], [-0.2, -0.15], [-1.0, 0.25]):
        q = np.array(q)
        est = static(q, exc)
        h = 1e-6
        qp, qm = q.copy(), q.copy()
        qp[1] += h
        qm[1] -= h
        tp = static(qp, exc).torques["ankle_angle_r"][0]
        tm = static(qm, exc).torques["ankle_angle_r"][0]
        fd = -(tp - tm) / (2 * h)
        assert est.joint_stiffness["ankle_angle_r"][0] == pytest.approx(fd, rel=1e-4), q
    assert names == ("soleus_r", "med_gas_r", "tib_ant_r")


def test_joint_stiffness_from_geometry_slopes() -> None:
    """estimate(stiffness=True) differentiates the geometry's moment arms numerically."""
    geo = leg_geometry()
    model = EmgDrivenModel(subject(), geometry=geo)
    trial = walking(30)
    est = model.estimate(trial, stiffness=True)
    _, _, _, dr = model.kinematics(trial.angles, slopes=True)
    # r = r0 + c q, so ∂r/∂θ = c; and r = −∂L/∂q by construction.
    np.testing.assert_allclose(dr[:, :, 0], np.broadcast_to(geo.c[:, 1], (30, 3)), atol=1e-8)
    assert est.joint_stiffness is not None and np.all(np.isfinite(est.joint_stiffness.values))


def test_prepared_trial_recomputes_one_muscle() -> None:
    model = EmgDrivenModel(subject(), geometry=leg_geometry())
    trial = walking()
    est = model.estimate(trial)
    prep = model.prepare(trial)
    forces, n_bad = model.forces(prep)
    assert n_bad == 0
    np.testing.assert_allclose(forces.T, est.forces.values, rtol=1e-12)
    np.testing.assert_allclose(model.torques(prep, forces), est.torques.values, rtol=1e-12)
    stronger = model.params.with_values("tib_ant_r", strength=1.5)
    before = forces.copy()
    model.forces(prep, stronger, muscles=[2], out=forces)
    np.testing.assert_array_equal(forces[:2], before[:2])
    np.testing.assert_allclose(forces[2], 1.5 * before[2], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(prep.torques[:, 0], trial.torques["ankle_angle_r"])


def test_emg_normalisation_options() -> None:
    geo = leg_geometry()
    trial = walking()
    env = trial.emg.values.copy()
    env[10, 0] = -0.01
    env[20, 0] = 0.9  # 1.8 × MVC
    tr = Trial(trial.name, trial.time, Signals(trial.emg.names, env, "emg.sto"), trial.angles)
    base = subject()
    exc = EmgDrivenModel(base, geometry=geo).channel_excitations(tr.emg)
    assert exc[10, 0] == 0.0 and exc[20, 0] == pytest.approx(1.8)
    data = base.data.model_dump()
    data["emg"]["above_one"] = "clip"
    data["emg"]["below_zero"] = "keep"
    clip = EmgDrivenModel(Subject.from_dict(data), geometry=geo).channel_excitations(tr.emg)
    assert clip[10, 0] == pytest.approx(-0.02) and clip[20, 0] == 1.0


def test_bad_inputs_are_named() -> None:
    geo = leg_geometry()
    model = EmgDrivenModel(subject(), geometry=geo)
    trial = walking(20)
    no_ta = Trial("t", trial.time, Signals(("sol", "gas"), trial.emg.values[:, :2], "emg.sto"),
                  trial.angles)  # fmt: skip
    with pytest.raises(DataError, match=r"emg.sto.*'ta'"):
        model.estimate(no_ta)
    no_knee = Trial("t", trial.time, trial.emg, Signals(("ankle_angle_r",),
                    trial.angles.values[:, 1:], "ik.sto"))  # fmt: skip
    with pytest.raises(DataError, match=r"ik.sto.*'knee_angle_r'"):
        model.estimate(no_knee)
    geo.muscle_names = ("soleus_r", "med_gas_r", "ext_dig_r")
    with pytest.raises(ConfigError, match="tib_ant_r"):
        EmgDrivenModel(subject(), geometry=geo)


def test_missing_geometry_module_or_file_is_a_config_error(tmp_path) -> None:
    model = EmgDrivenModel(subject())
    with pytest.raises(ConfigError, match="geometry"):
        model.estimate(walking(10))


def test_failed_frames_flagged_or_strict() -> None:
    from nmbc.errors import EquilibriumError

    opts = MuscleTendonOptions(bracket=(0.99, 1.01))
    model = EmgDrivenModel(subject(), geometry=leg_geometry(), options=opts)
    trial = walking(40)
    est = model.estimate(trial)
    assert est.n_failed > 0 and "no_bracket" in str(est.failures())
    with pytest.raises(EquilibriumError, match="failed"):
        model.estimate(trial, strict=True)
    assert math.isfinite(float(est.torques.values.sum()))


def _lowerleg_model(options: MuscleTendonOptions) -> EmgDrivenModel:
    """nmbc's packaged 14-unit gait2392 geometry (both legs), gait2392 parameters."""
    from importlib import resources

    from nmbc.geometry import Geometry

    geo = Geometry.load(
        str(resources.files("nmbc") / "data" / "geometry" / "gait2392_lowerleg.json")
    )
    table = {  # gait2392.osim: F_max N, L_opt m, L_slack m, pennation rad
        "soleus": (3549, 0.05, 0.25, 0.4363), "tib_ant": (905, 0.098, 0.223, 0.0873),
        "med_gas": (1558, 0.06, 0.39, 0.2967), "lat_gas": (683, 0.064, 0.38, 0.1396),
        "per_long": (943, 0.049, 0.345, 0.1745), "per_brev": (435, 0.05, 0.161, 0.0873),
        "per_tert": (180, 0.079, 0.1, 0.2269),
    }  # fmt: skip
    muscles = {}
    for i, n in enumerate(geo.muscle_names):
        f, lo, ls, p = table[n[:-2]]
        muscles[n] = {"max_isometric_force": f, "optimal_fiber_length": lo,
                      "tendon_slack_length": ls, "pennation_angle": p,
                      "shape_factor": -0.3 - 0.15 * i, "delay": 0.01 * (i % 3)}  # fmt: skip
    channels = {f"ch_{n}": [n] for n in geo.muscle_names}
    dofs = {f"ankle_angle_{s}": [n for n in geo.muscle_names if n.endswith(s)] for s in "rl"}
    dofs.update({f"knee_angle_{s}": [f"med_gas_{s}", f"lat_gas_{s}"] for s in "rl"})
    subj = Subject.from_dict(
        {"schema_version": 1, "name": "leg14", "geometry": "none.json", "dofs": dofs,
         "channels": channels, "muscles": muscles}
    )  # fmt: skip
    return EmgDrivenModel(subj, geometry=geo, options=options)


@pytest.mark.parametrize(
    "options",
    [
        MuscleTendonOptions(tendon="elastic"),
        MuscleTendonOptions.ceinms_rt(tendon="elastic", activation="recursive"),
        MuscleTendonOptions(tendon="stiff"),
    ],
    ids=["nmbc-elastic", "ceinms-elastic-recursive", "nmbc-stiff"],
)
def test_fused_streaming_step_with_real_geometry_matches_offline(options) -> None:
    """The streaming step that evaluates nmbc.geometry's splines inside the compiled frame
    gives the offline estimate (geometry evaluated over the whole trial) sample for sample."""
    model = _lowerleg_model(options)
    stepper = model.stepper(min_dt=0.01)
    assert stepper._fused is not None  # the geometry kernel is called from the model's kernel
    n = 250
    t = np.arange(n) / 100.0
    ph = 2 * np.pi * t / 1.1
    q = np.empty((n, len(stepper.coordinate_names)))
    for j, c in enumerate(stepper.coordinate_names):
        shift = 0.0 if c.endswith("_r") else np.pi
        q[:, j] = np.radians((-30 + 25 * np.cos(ph + shift)) if "knee" in c
                             else (5 + 12 * np.sin(ph + shift)))  # fmt: skip
    env = np.array([0.05 + 0.4 * np.clip(np.sin(ph + 0.3 * k), 0, None) ** 2
                    for k in range(len(model.channel_names))]).T  # fmt: skip
    trial = Trial("leg", t, Signals(model.channel_names, env, "emg"),
                  Signals(stepper.coordinate_names, q, "ik"), None, None)  # fmt: skip
    est = model.estimate(trial)
    assert est.n_failed == 0
    torques = np.empty_like(est.torques.values)
    for i in range(n):
        if i % 7 == 3:  # a tried-out frame must not change what follows
            stepper.try_step(env[i] * 2.0, q[i] + 0.05, 0.01)
        torques[i] = stepper.step(env[i], q[i], 0.01)
    np.testing.assert_allclose(torques, est.torques.values, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(stepper.last().forces, est.forces.values[-1], rtol=1e-10)


def test_step_takes_any_float_array_like_without_a_second_compilation() -> None:
    """``step`` passes contiguous float64 arrays to the compiled frame as they are and
    converts anything else (float32, a strided column, big-endian, a list) first: the same
    torques, and the frame kernel keeps its one compiled signature."""
    from nmbc.model import _kernels as mk

    model = _lowerleg_model(MuscleTendonOptions(tendon="elastic"))
    n_ch, n_c = len(model.channel_names), len(model.coordinate_names)
    t = np.arange(40) / 100.0
    env = 0.05 + 0.3 * np.abs(np.sin(t[:, None] * 7 + np.arange(n_ch)))
    q = np.radians(10 * np.sin(t[:, None] * 5 + np.arange(n_c)))
    env32 = env.astype(np.float32)

    def replay(make) -> np.ndarray:
        s = model.stepper(min_dt=0.01)
        return np.array([s.step(*make(i), np.float64(0.01)) for i in range(t.size)])

    expected = replay(lambda i: (env[i], q[i]))
    wide_env = np.repeat(env, 2, axis=1)  # every other column is env: strided rows
    for make in (
        lambda i: (list(env[i]), tuple(q[i])),
        lambda i: (wide_env[i, ::2], q[i].astype(">f8")),
    ):
        np.testing.assert_array_equal(replay(make), expected)
    # float32 envelopes: the torques of their float64 values
    np.testing.assert_array_equal(
        replay(lambda i: (env32[i], q[i])), replay(lambda i: (env32[i].astype(np.float64), q[i]))
    )
    assert len(mk._frame.signatures) == 1
    with pytest.raises(DataError, match="excitations"):
        model.stepper().step(env[0][:-1], q[0], 0.01)


@pytest.mark.parametrize("real_geometry", [False, True], ids=["stub-geometry", "fused"])
def test_streaming_joint_stiffness_matches_offline(real_geometry: bool) -> None:
    """The stepper's per-frame joint stiffness is the offline one (itself tested against a
    finite difference of the torque), sample for sample."""
    if real_geometry:
        model = _lowerleg_model(MuscleTendonOptions(tendon="elastic"))
        coords = model.coordinate_names
        n = 120
        t = np.arange(n) / 100.0
        ph = 2 * np.pi * t / 1.1
        q = np.column_stack([np.radians((-30 + 25 * np.cos(ph + k)) if "knee" in c
                                        else (5 + 12 * np.sin(ph + k)))
                             for k, c in enumerate(coords)])  # fmt: skip
        env = np.array([0.05 + 0.4 * np.clip(np.sin(ph + 0.3 * k), 0, None) ** 2
                        for k in range(len(model.channel_names))]).T  # fmt: skip
        trial = Trial("leg", t, Signals(model.channel_names, env, "emg"),
                      Signals(coords, q, "ik"), None, None)  # fmt: skip
    else:
        model = EmgDrivenModel(subject(), geometry=leg_geometry())
        trial = walking(120)
    est = model.estimate(trial, stiffness=True)
    stepper = model.stepper(min_dt=0.01, stiffness=True)
    q = trial.angles.select(stepper.coordinate_names)
    dts = np.diff(trial.time, prepend=trial.time[0] - 0.01)
    K = np.empty_like(est.joint_stiffness.values)
    for i in range(trial.n_frames):
        stepper.step(trial.emg.values[i], q[i], dts[i])
        K[i] = stepper.last().joint_stiffness
    np.testing.assert_allclose(K, est.joint_stiffness.values, rtol=1e-7, atol=1e-6)
    assert np.abs(K).max() > 10  # the muscles do stiffen the joints
    with pytest.raises(ConfigError, match="stiffness=True"):
        model.stepper().joint_stiffness()
