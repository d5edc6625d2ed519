"""The demo's case: a virtual subject with both legs (14 MTUs, two ankle DOFs) on synthetic
level walking, trials built in memory. The 'inverse dynamics' is the model's own torque with
known strengths; calibration must find them (reference: the truth), on both DOFs at once."""

from __future__ import annotations

import numpy as np
import pytest

from nmbc.calibration import AnnealingSettings, CalibrationSettings, Calibrator, ParameterSpec
from nmbc.io.trial import Signals, Trial
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.model.subject import Subject
from nmbc.virtual.person import generic_subject
from nmbc.virtual.templates import gait_phase, gait_template


def _subject(strengths: dict[str, float]) -> Subject:
    """The generic lower-leg subject shipped with nmbc (gait2392, 14 MTUs, both ankles), stiff
    tendon, shape factor −1, the given strengths by muscle (0.8 for the others)."""
    generic = generic_subject()
    muscles = {
        name: m.model_copy(update={"strength": strengths.get(name[:-2], 0.8), "shape_factor": -1.0})
        for name, m in generic.data.muscles.items()
    }
    model = generic.data.model.model_copy(update={"tendon": "stiff"})
    return Subject(
        generic.data.model_copy(update={"muscles": muscles, "model": model}), generic.path
    )


def _trial(speed: float, seconds: float = 6.0) -> Trial:
    t = np.arange(0.0, seconds, 0.01)
    tpl = gait_template(speed, 0.0)
    emg, names, ang = [], [], {}
    for side, shift in (("r", 0.0), ("l", 0.5)):
        phase = gait_phase(t, np.full(t.size, speed), shift)
        for m in ("soleus", "med_gas", "lat_gas", "tib_ant"):
            names.append(f"{m}_{side}")
            emg.append(tpl.emg(m, phase))
        ang[f"ankle_angle_{side}"] = tpl.ankle_angle(phase)
        ang[f"knee_angle_{side}"] = tpl.knee_angle(phase)
    return Trial(
        name=f"virtual_{speed}",
        time=t,
        emg=Signals(tuple(names), np.column_stack(emg), "virtual"),
        angles=Signals(tuple(ang), np.column_stack(list(ang.values())), "virtual"),
    )


def test_both_legs_recover_known_strengths() -> None:
    truth = {"soleus": 0.6, "tib_ant": 1.1, "med_gas": 0.9, "lat_gas": 0.7}
    true_model = EmgDrivenModel(_subject(truth))
    trials = []
    for speed in (0.5, 0.7):
        tr = _trial(speed)
        tau = true_model.estimate(tr).torques
        trials.append(Trial(tr.name, tr.time, tr.emg, tr.angles, Signals(tau.names, tau.values,
                                                                         "synthetic")))  # fmt: skip
    start = _subject({})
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
