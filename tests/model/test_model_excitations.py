"""Muscles without EMG of their own (issue 17 item 9): a constant (or zero) excitation, or a
synergy (weighted sum) of recorded channels, stated in the subject file's ``[excitations]``,
validated on load, honoured offline and by the streaming step; checked against a hand
computation of envelope ÷ MVC, the weighted sum and the activation formula."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from stub_geometry import leg_geometry

from nmbc.errors import ConfigError
from nmbc.io.trial import Signals, Trial
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.model.subject import Subject, load_subject, save_subject

MVC = {"sol": 0.5, "ta": 0.3, "gas": 0.4}
SHAPE = {"soleus_r": -1.5, "med_gas_r": -0.5, "tib_ant_r": -2.0}


def data(excitations: dict, channels: dict | None = None, tendon: str = "elastic") -> dict:
    m = {
        "soleus_r": {"max_isometric_force": 3549.0, "optimal_fiber_length": 0.05,
                     "tendon_slack_length": 0.25, "pennation_angle": 0.436},
        "med_gas_r": {"max_isometric_force": 1558.0, "optimal_fiber_length": 0.06,
                      "tendon_slack_length": 0.39, "pennation_angle": 0.297},
        "tib_ant_r": {"max_isometric_force": 905.0, "optimal_fiber_length": 0.098,
                      "tendon_slack_length": 0.21, "pennation_angle": 0.087},
    }  # fmt: skip
    for k, v in SHAPE.items():
        m[k]["shape_factor"] = v
    return {
        "schema_version": 1,
        "name": "exc",
        "geometry": "none.json",
        "model": {"tendon": tendon},
        "dofs": {"ankle_angle_r": list(m), "knee_angle_r": ["med_gas_r"]},
        "channels": channels if channels is not None else {"sol": ["soleus_r"], "ta": []},
        "excitations": excitations,
        "emg": {"mvc": {c: MVC[c] for c in (channels or {"sol": 0, "ta": 0}) if c in MVC}},
        "muscles": m,
    }


SOURCES = {"med_gas_r": {"synergy": {"sol": 0.6, "ta": 0.3}}, "tib_ant_r": {"constant": 0.05}}


def walking(names=("sol", "ta"), n: int = 200) -> Trial:
    t = np.arange(n) / 100.0
    ph = 2 * np.pi * t / 1.1
    env = np.column_stack([0.02 + 0.3 * np.clip(np.sin(ph), 0, None) ** 2,
                           0.01 + 0.2 * np.clip(-np.sin(ph), 0, None) ** 2])  # fmt: skip
    env[5, 1] = -0.004  # filter undershoot: clipped to 0 as the subject says (below_zero)
    q = np.column_stack([np.radians(-30 + 25 * np.cos(ph)), np.radians(5 + 12 * np.sin(ph))])
    return Trial("walk", t, Signals(names, env[:, : len(names)], "emg.sto"),
                 Signals(("knee_angle_r", "ankle_angle_r"), q, "ik.sto"))  # fmt: skip


def _activation(u: np.ndarray, a: float) -> np.ndarray:
    return (np.exp(a * u) - 1.0) / (math.exp(a) - 1.0)


def test_excitations_and_activations_match_a_hand_computation() -> None:
    model = EmgDrivenModel(Subject.from_dict(data(SOURCES)), geometry=leg_geometry())
    trial = walking()
    est = model.estimate(trial)
    e_sol = np.maximum(trial.emg["sol"] / 0.5, 0.0)
    e_ta = np.maximum(trial.emg["ta"] / 0.3, 0.0)
    hand = {"soleus_r": e_sol, "med_gas_r": 0.6 * e_sol + 0.3 * e_ta,
            "tib_ant_r": np.full(trial.n_frames, 0.05)}  # fmt: skip
    for m, u in hand.items():
        np.testing.assert_allclose(est.excitations[m], u, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(est.activations[m], _activation(u, SHAPE[m]), rtol=1e-10)
    assert est.n_failed == 0


def test_a_zero_excitation_leaves_only_the_passive_force() -> None:
    zero = EmgDrivenModel(Subject.from_dict(data({**SOURCES, "tib_ant_r": {"constant": 0.0}})),
                          geometry=leg_geometry())  # fmt: skip
    est = zero.estimate(walking())
    np.testing.assert_array_equal(est.excitations["tib_ant_r"], 0.0)
    np.testing.assert_array_equal(est.activations["tib_ant_r"], 0.0)
    # Raising the constant raises that muscle's force and nothing else's.
    five = EmgDrivenModel(Subject.from_dict(data(SOURCES)), geometry=leg_geometry())
    est5 = five.estimate(walking())
    assert np.all(est5.forces["tib_ant_r"] > est.forces["tib_ant_r"])
    np.testing.assert_array_equal(est5.forces["soleus_r"], est.forces["soleus_r"])


@pytest.mark.parametrize("floor_rise", [None, 0.05])
@pytest.mark.parametrize("tendon", ["elastic", "stiff"])
def test_streaming_step_honours_the_sources_sample_for_sample(tendon: str, floor_rise) -> None:
    """Also with the run-time EMG floor (issue 16), whose state is per input column."""
    d = data(SOURCES, tendon=tendon)
    if floor_rise is not None:
        d["emg"]["floor_rise"] = floor_rise
    model = EmgDrivenModel(Subject.from_dict(d), geometry=leg_geometry())
    trial = walking()
    est = model.estimate(trial)
    stepper = model.stepper(min_dt=0.01)
    assert stepper.channel_names == ("sol", "ta")  # the always-on input is not a channel
    q = trial.angles.select(stepper.coordinate_names)
    dts = np.diff(trial.time, prepend=trial.time[0] - 0.01)
    exc = np.empty_like(est.excitations.values)
    tq = np.empty_like(est.torques.values)
    for i in range(trial.n_frames):
        tq[i] = stepper.step(trial.emg.values[i], q[i], dts[i])
        exc[i] = stepper.last().excitations
    np.testing.assert_allclose(exc, est.excitations.values, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(tq, est.torques.values, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize(
    ("sources", "channels", "match"),
    [
        ({"med_gas_r": {"synergy": {"gas": 1.0}}, "tib_ant_r": {"constant": 0}},
         {"sol": ["soleus_r"]},
         r"excitations\.med_gas_r\.synergy: 'gas' is not a channel"),
        ({**SOURCES, "soleus_r": {"constant": 0.1}}, None,
         r"excitations\.soleus_r: the muscle is also driven by channel 'sol'"),
        ({**SOURCES, "tib_ant_r": {"constant": 1.5}}, None,
         r"excitations\.tib_ant_r\.constant.*less than or equal to 1"),
        ({**SOURCES, "tib_ant_r": {"constant": 0.1, "synergy": {"sol": 1}}}, None,
         r"excitations\.tib_ant_r: give exactly one"),
        ({**SOURCES, "tib_ant_r": {}}, None, r"excitations\.tib_ant_r: give exactly one"),
        ({**SOURCES, "med_gas_r": {"synergy": {"sol": -0.5}}}, None,
         r"excitations\.med_gas_r\.synergy\.sol.*greater than 0"),
        ({**SOURCES, "vas_lat_r": {"constant": 0.1}}, None,
         r"excitations\.vas_lat_r: not a muscle"),
        ({"med_gas_r": {"synergy": {"sol": 1.0}}}, {"sol": ["soleus_r"]},
         r"no channel drives tib_ant_r"),
        (SOURCES, {"sol": ["soleus_r"], "ta": [], "emgx": []},
         r"channels\.emgx: drives no muscle"),
    ],
)  # fmt: skip
def test_sources_are_validated_on_load(sources, channels, match) -> None:
    d = data(sources, channels)
    d["emg"] = {}
    with pytest.raises(ConfigError, match=match):
        Subject.from_dict(d, "s.toml")


def test_sources_round_trip_through_the_file_and_restriction(tmp_path: Path) -> None:
    from nmbc.calibration import restrict_subject

    s = Subject.from_dict(data(SOURCES), tmp_path / "s.toml")
    p = save_subject(s, tmp_path / "s.toml")
    text = p.read_text()
    assert "[excitations]" in text and "synergy = {sol = 0.6, ta = 0.3}" in text
    back = load_subject(p)
    assert back.data == s.data
    np.testing.assert_allclose(back.mixing(), [[1, 0], [0.6, 0.3], [0, 0]])
    np.testing.assert_allclose(back.constant_excitations(), [0, 0, 0.05])
    assert back.excitation_sources()["med_gas_r"] == "synergy 0.6·sol + 0.3·ta"
    # Calibrating the knee alone keeps med_gas_r's synergy and the channels feeding it.
    knee = restrict_subject(back, ["knee_angle_r"])
    assert knee.muscle_names == ("med_gas_r",)
    assert set(knee.channel_names) == {"sol", "ta"}
    assert knee.data.excitations["med_gas_r"].synergy == {"sol": 0.6, "ta": 0.3}
