"""Synthetic trials with a known truth for the ensemble tests: the generic two-leg subject
(stiff tendon) driven by the virtual walking templates; its 'inverse dynamics' is the true
subject's torque plus autocorrelated noise (a model error no parameter set removes)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calibration.virtual_walk import strength_subject, walking_trial
from nmbc.calibration import AnnealingSettings, CalibrationSettings, ParameterSpec
from nmbc.io.trial import Signals, Trial
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.model.subject import Subject

TRUTH = {"soleus": 0.6, "med_gas": 1.2, "lat_gas": 0.9, "tib_ant": 0.7}
NOISE_NM = 3.0


def subject(strengths: dict[str, float]) -> Subject:
    return strength_subject(strengths)


def trial(name: str, seconds: float, noise_seed: int, speed: float = 0.5) -> Trial:
    tr = walking_trial(name, speed, seconds)
    t = tr.time
    tau = EmgDrivenModel(subject(TRUTH)).estimate(tr).torques
    rng = np.random.default_rng(noise_seed)
    e = np.zeros(tau.values.shape)
    w = rng.standard_normal(tau.values.shape) * NOISE_NM * np.sqrt(1 - 0.9**2)
    for k in range(1, t.size):  # AR(1), 0.1 s correlation time
        e[k] = 0.9 * e[k - 1] + w[k]
    return replace(tr, torques=Signals(tau.names, tau.values + e, "synthetic"))


def settings(evaluations: int = 400, seed: int = 0) -> CalibrationSettings:
    return CalibrationSettings(
        dofs=["ankle_angle_r"],
        muscles=[f"{m}_r" for m in TRUTH],
        parameters=(ParameterSpec("strength", 0.3, 1.5, scope="muscle"),),
        annealing=AnnealingSettings(max_evaluations=evaluations),
        floor_rise=None,  # the synthetic torque comes from the model without an EMG floor
        random_state=seed,
    )
