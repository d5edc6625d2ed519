"""``[emg] floor_rise``: a running floor subtracted from each channel, offline and streaming."""

from __future__ import annotations

import numpy as np
import pytest
from stub_geometry import leg_geometry
from test_model_emgdriven import subject, walking

from nmbc.errors import ConfigError
from nmbc.io.trial import Signals, Trial
from nmbc.model.emgdriven import EmgDrivenModel, emg_floor
from nmbc.model.subject import Subject


def with_floor(rise: float = 0.005, **muscle_changes) -> Subject:
    data = subject().data.model_dump(exclude_none=True)
    data["emg"]["floor_rise"] = rise
    for name, changes in muscle_changes.items():
        data["muscles"][name].update(changes)
    return Subject.from_dict(data)


def floor_twin(time: np.ndarray, x: np.ndarray, rise: float) -> np.ndarray:
    """The definition, one sample at a time in plain Python: the floor b, ramped in over 0.5 s."""
    out = []
    b = None
    for i, v in enumerate(x):
        b = v if b is None else min(v, b + rise * (time[i] - time[i - 1]))
        out.append(min(1.0, (time[i] - time[0]) / 0.5) * b)
    return np.array(out)


def test_floor_against_its_definition_with_irregular_steps() -> None:
    rng = np.random.default_rng(0)
    time = np.cumsum(rng.uniform(0.002, 0.02, 500))
    x = rng.uniform(0, 0.3, (500, 3))
    got = emg_floor(time, x, 0.05)
    for c in range(3):
        np.testing.assert_allclose(got[:, c], floor_twin(time, x[:, c], 0.05), rtol=0, atol=1e-14)


def test_a_constant_offset_is_removed_from_the_first_quiet_phase_on() -> None:
    """A channel that is silent in part of each cycle, recorded with a DC offset of 0.06 (as the
    soleus of walk45): once the floor has settled (0.5 s) and seen a silent frame, the excitation is
    the clean signal minus at most rise × (time since the last silent frame); before, the
    offset is removed in part only, never more than in full."""
    trial = walking(n=600)
    clean = trial.emg.values.copy()
    clean[:, 0] = np.clip(np.sin(2 * np.pi * trial.time / 1.1), 0, None) ** 2 * 0.3  # exact zeros
    offset = clean.copy()
    offset[:, 0] += 0.06
    rise = 0.005
    model = EmgDrivenModel(with_floor(rise), geometry=leg_geometry())
    tr = Trial(trial.name, trial.time, Signals(trial.emg.names, offset, "emg.sto"), trial.angles)
    exc = model.channel_excitations(tr.emg, tr.time)[:, 0] * 0.5  # mvc of 'sol' is 0.5
    quiet = clean[:, 0] == 0.0
    first = max(int(np.argmax(trial.time >= 0.5)), int(np.argmax(quiet)))
    last_quiet = np.maximum.accumulate(np.where(quiet, trial.time, -np.inf))
    since = trial.time - last_quiet
    err = clean[:, 0] - exc
    assert np.all(err[first:] >= -1e-12)
    assert np.all(err[:first] >= -0.06 - 1e-12)  # part of the offset still in
    assert err[0] == pytest.approx(-0.06, abs=1e-12)  # nothing subtracted at the first frame
    assert np.all(err[:first] <= rise * 0.5 * np.maximum(since[:first], trial.time[:first]) + 1e-12)
    assert np.all(err[first:] <= rise * 0.5 * since[first:] + 1e-12)  # in envelope units
    np.testing.assert_allclose(exc[first:][quiet[first:]], 0.0, atol=1e-12)
    # Without the floor the offset stays in: 0.06 / 0.5 = 0.12 of excitation in every silent frame.
    plain = EmgDrivenModel(subject(), geometry=leg_geometry()).channel_excitations(tr.emg)
    np.testing.assert_allclose(plain[quiet, 0], 0.12, atol=1e-12)


def test_streaming_floor_matches_offline_sample_for_sample() -> None:
    """With the floor and a compliant tendon, the stepper (tried-out frames interleaved, state
    saved and restored) gives the offline estimate and its excitations."""
    sub = with_floor(0.01, soleus_r={"tendon_strain_at_fmax": 0.06})
    model = EmgDrivenModel(sub, geometry=leg_geometry())
    trial = walking(n=400)
    env = trial.emg.values + np.array([0.03, 0.0, 0.01])
    trial = Trial(trial.name, trial.time, Signals(trial.emg.names, env, "emg.sto"), trial.angles)
    est = model.estimate(trial)
    s = model.stepper(min_dt=0.01)
    q = trial.angles.select(s.coordinate_names)
    torques = np.empty_like(est.torques.values)
    exc = np.empty_like(est.excitations.values)
    saved = None
    for i in range(trial.n_frames):
        if i % 9 == 4:
            s.try_step(env[i] * 0.1, q[i], 0.01)  # a low trial frame must not lower the floor
        if i == 150:
            saved = s.state
        torques[i] = s.step(env[i], q[i], 0.01)
        exc[i] = s.last().excitations
    np.testing.assert_allclose(exc, est.excitations.values, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(torques, est.torques.values, rtol=1e-10, atol=1e-9)
    assert saved is not None and np.all(np.isfinite(saved.emg_floor))
    s.reset(saved)
    again = [s.step(env[i], q[i], 0.01) for i in range(150, 160)]
    np.testing.assert_allclose(np.array(again), est.torques.values[150:160], rtol=1e-10, atol=1e-9)
    s.reset()
    assert np.all(np.isnan(s.state.emg_floor[0])) and np.all(s.state.emg_floor[1] == 0.0)


def test_calibration_sees_the_floored_excitations() -> None:
    model = EmgDrivenModel(with_floor(), geometry=leg_geometry())
    trial = walking()
    prep = model.prepare(trial)
    np.testing.assert_array_equal(prep.excitations.T, model.estimate(trial).excitations.values)


def test_floor_needs_the_frame_times_and_a_valid_rise() -> None:
    model = EmgDrivenModel(with_floor(), geometry=leg_geometry())
    with pytest.raises(ConfigError, match="floor_rise"):
        model.channel_excitations(walking().emg)
    with pytest.raises(ConfigError, match="floor_rise"):
        with_floor(-1.0)


def test_old_files_load_and_save_unchanged(tmp_path) -> None:
    """Neither new field appears in a subject that does not set it, after a round trip and after
    writing calibrated parameters back."""
    from nmbc.model.subject import load_subject, save_subject

    s = subject()
    text = save_subject(s, tmp_path / "s.toml").read_text()
    assert "floor_rise" not in text and "tendon_strain_at_fmax" not in text
    back = load_subject(tmp_path / "s.toml")
    again = back.with_params(back.params())
    assert "tendon_strain_at_fmax" not in save_subject(again, tmp_path / "t.toml").read_text()


def test_fused_step_with_real_geometry_and_the_walk45_offset(tmp_path) -> None:
    """The compiled frame (geometry inside the model's kernel, what the runtime calls) with the
    floor and a compliant soleus reproduces the offline estimate on 3 s of walk45, whose soleus
    recording sits on a 0.06 offset: after the ramp-in its swing excitation is back near 0."""
    from nmbc.io.trial import load_trial
    from nmbc.model.ceinms import import_ceinms_subject
    from shared_data import LOWERLIMB, ROOT, need

    low = need(LOWERLIMB)
    geometry = ROOT / "src" / "nmbc" / "data" / "geometry" / "gait2392_ceinms11_r.json"
    s = import_ceinms_subject(low / "model" / "subjectUncalibrated_ceinms.xml", geometry,
                              tmp_path / "s.toml", tendon="elastic", mode="nmbc")  # fmt: skip
    raw = s.data.model_dump(exclude_none=True)
    raw["emg"]["floor_rise"] = 0.005
    for m in raw["muscles"].values():
        m["shape_factor"] = -1.0
    raw["muscles"]["soleus_r"]["tendon_strain_at_fmax"] = 0.06
    model = EmgDrivenModel(Subject.from_dict(raw, tmp_path / "s.toml"))
    trial = load_trial(f"{low / 'walk45'}@10:13")
    est = model.estimate(trial)
    stepper = model.stepper(min_dt=0.01)
    assert stepper._fused is not None
    q = trial.angles.select(stepper.coordinate_names)
    env = trial.emg.select(stepper.channel_names)
    dts = np.diff(trial.time, prepend=trial.time[0] - 0.01)
    torques = np.array([stepper.step(env[i], q[i], dts[i]) for i in range(trial.n_frames)])
    np.testing.assert_allclose(torques, est.torques.values, rtol=1e-9, atol=1e-8)
    sol = est.excitations["soleus_r"]
    raw_sol = trial.emg["soleus_r"]
    late = trial.time - trial.time[0] >= 1.0
    assert raw_sol[late].min() > 0.055  # the recording never goes below its offset
    assert sol[late].min() < 0.005  # the model's excitation does
