# ruff: noqa: F811  (pytest fixtures imported from calibration_fixtures are test arguments)
"""The Calibrator end to end: known parameters recovered, seeds, interruption, restriction."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from calibration_fixtures import short_trials, stiff_subject  # noqa: F401 (fixtures)

from nmbc.calibration import (
    AnnealingSettings,
    CalibrationSettings,
    Calibrator,
    ParameterSpec,
    restrict_subject,
)
from nmbc.errors import ConfigError, NotCalibratedError
from nmbc.io.trial import Signals
from nmbc.model.emgdriven import EmgDrivenModel


def _synthetic(subject, trials, truth: dict[str, dict[str, float]]):
    """Trials whose 'inverse dynamics' is the model's own torque with ``truth`` parameters."""
    raw = subject.data.model_dump(exclude_none=True)
    for m, vals in truth.items():
        raw["muscles"][m].update(vals)
    from nmbc.model.subject import Subject

    true_subject = Subject.from_dict(raw, subject.path)
    model = EmgDrivenModel(true_subject)
    out = []
    for t in trials:
        tau = model.estimate(t).torques
        out.append(replace(t, torques=Signals(tau.names, tau.values.copy(), "synthetic")))
    return out


def test_recovers_known_strengths_and_shape_factors(stiff_subject, short_trials) -> None:
    """Torque generated with known parameters: annealing finds them again (reference: the truth)."""
    truth = {
        "med_gas_r": {"strength": 0.9, "shape_factor": -1.5},
        "lat_gas_r": {"strength": 0.9, "shape_factor": -0.5},
        "soleus_r": {"strength": 0.9, "shape_factor": -2.0},
        "tib_ant_r": {"strength": 0.6, "shape_factor": -1.0},
    }
    trials = _synthetic(stiff_subject, short_trials, truth)
    specs = (
        ParameterSpec("strength", 0.3, 1.5, scope="group"),
        ParameterSpec("shape_factor", -2.5, -0.1),
    )
    settings = CalibrationSettings(
        parameters=specs,
        annealing=AnnealingSettings(max_evaluations=8000),
        random_state=2,
        floor_rise=None,  # the synthetic torque comes from the model without an EMG floor
    )
    res = Calibrator(settings).fit(stiff_subject, trials)
    assert res.objective < 1e-3 * res.objective_initial
    after = res.params_after
    # The triceps surae share one strength group. Tibialis anterior, weakly excited in these 3 s,
    # trades strength against shape factor (0.48 with E = -1.8 fits as well as 0.6 with -1.0), so
    # only the torque checks it.
    for m in ("med_gas_r", "soleus_r"):
        assert after[m]["strength"] == pytest.approx(truth[m]["strength"], rel=0.03), m
    for m in ("med_gas_r", "soleus_r"):
        assert after[m]["shape_factor"] == pytest.approx(truth[m]["shape_factor"], abs=0.2), m
    assert all(f.r2 > 0.999 for f in res.fits_after)
    # Untouched parameters are unchanged.
    for m in truth:
        assert after[m]["tendon_slack_length"] == res.params_before[m]["tendon_slack_length"]


def test_same_seed_same_result(stiff_subject, short_trials) -> None:
    settings = CalibrationSettings(annealing=AnnealingSettings(max_evaluations=600), random_state=7)
    a = Calibrator(settings).fit(stiff_subject, short_trials)
    b = Calibrator(settings).fit(stiff_subject, short_trials)
    c = Calibrator(replace(settings, random_state=8)).fit(stiff_subject, short_trials)
    xa = [x["after"] for x in a.coordinates]
    assert xa == [x["after"] for x in b.coordinates]
    assert a.objective == b.objective
    assert xa != [x["after"] for x in c.coordinates]
    assert a.subject.data == b.subject.data


def test_callback_stop_keeps_the_best_point(stiff_subject, short_trials) -> None:
    seen = []

    def stop(progress):
        seen.append(progress.n_evaluations)
        return len(seen) < 2

    settings = CalibrationSettings(annealing=AnnealingSettings(max_evaluations=5000))
    res = Calibrator(settings, callback=stop).fit(stiff_subject, short_trials)
    assert res.interrupted and not res.converged
    assert res.n_evaluations < 5000
    assert res.objective <= res.objective_initial
    # The returned subject reproduces the reported objective.
    cal = Calibrator(replace(settings, parameters="strength"))
    _, _, obj = cal.prepare(res.subject, short_trials)
    assert obj.evaluate(obj.start) == pytest.approx(res.objective, rel=1e-9)


def test_result_before_fit_raises() -> None:
    with pytest.raises(NotCalibratedError):
        _ = Calibrator().result_


def test_restrict_subject_and_unknown_names(stiff_subject, short_trials) -> None:
    sub = restrict_subject(stiff_subject, ["ankle_angle_r"])
    assert set(sub.muscle_names) == {"tib_ant_r", "soleus_r", "med_gas_r", "lat_gas_r"}
    assert set(sub.channel_names) == {"tib_ant_r", "soleus_r", "med_gas_r", "lat_gas_r"}
    with pytest.raises(ConfigError, match="hip_flexion_r"):
        restrict_subject(stiff_subject, ["hip_flexion_r"])
    with pytest.raises(ConfigError, match="vas_lat_r"):
        Calibrator(CalibrationSettings(muscles=["vas_lat_r"])).fit(stiff_subject, short_trials)
    with pytest.raises(ConfigError, match="unknown 'stiffness'"):
        Calibrator(CalibrationSettings(parameters="stiffness")).fit(stiff_subject, short_trials)


def test_summary_is_json_ready(stiff_subject, short_trials) -> None:
    import json

    from nmbc.cli._common import dumps

    settings = CalibrationSettings(annealing=AnnealingSettings(max_evaluations=300))
    res = Calibrator(settings).fit(stiff_subject, short_trials)
    data = json.loads(dumps(res.summary()))
    assert data["evaluations"] == res.n_evaluations
    assert set(data["params_before"]) == set(stiff_subject.muscle_names)
    assert np.isfinite(data["objective"])
