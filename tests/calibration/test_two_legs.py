"""The demo's case: a virtual subject with both legs (14 MTUs, two ankle DOFs) on synthetic
level walking, trials built in memory. The 'inverse dynamics' is the model's own torque with
known strengths; calibration must find them (reference: the truth), on both DOFs at once."""

from __future__ import annotations

import pytest

from calibration.virtual_walk import strength_subject, walking_trial
from nmbc.calibration import AnnealingSettings, CalibrationSettings, Calibrator, ParameterSpec
from nmbc.io.trial import Signals, Trial
from nmbc.model.emgdriven import EmgDrivenModel


def _trial(speed: float, seconds: float = 6.0) -> Trial:
    return walking_trial(f"virtual_{speed}", speed, seconds)


def test_both_legs_recover_known_strengths() -> None:
    truth = {"soleus": 0.6, "tib_ant": 1.1, "med_gas": 0.9, "lat_gas": 0.7}
    true_model = EmgDrivenModel(strength_subject(truth))
    trials = []
    for speed in (0.5, 0.7):
        tr = _trial(speed)
        tau = true_model.estimate(tr).torques
        trials.append(Trial(tr.name, tr.time, tr.emg, tr.angles, Signals(tau.names, tau.values,
                                                                         "synthetic")))  # fmt: skip
    start = strength_subject({})
    settings = CalibrationSettings(
        dofs=["ankle_angle_r", "ankle_angle_l"],
        muscles=[f"{m}_{s}" for s in ("r", "l") for m in truth],
        parameters=(ParameterSpec("strength", 0.3, 1.5, scope="muscle"),),
        annealing=AnnealingSettings(max_evaluations=3000),
        random_state=0,
        floor_rise=None,  # the synthetic torque comes from the model without an EMG floor
    )
    res = Calibrator(settings).fit(start, trials)
    assert res.dofs == ("ankle_angle_r", "ankle_angle_l")
    assert res.objective < 1e-3 * res.objective_initial
    assert all(f.r2 > 0.999 for f in res.fits_after)
    for side in ("r", "l"):
        for m in ("soleus", "med_gas"):  # the large contributors are well identified
            got = res.params_after[f"{m}_{side}"]["strength"]
            assert got == pytest.approx(truth[m], rel=0.05), (m, side)
        # The peronei were not calibrated and keep their start value.
        assert res.subject.data.muscles[f"per_long_{side}"].strength == 0.8
