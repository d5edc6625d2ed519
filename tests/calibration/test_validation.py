"""Cross-condition validation (``nmbc.calibration.validation``): splits, checks, peak timing.

The end-to-end case is the two-leg virtual subject of ``test_two_legs``: 'inverse dynamics' is
the model's own torque with known strengths at one speed; calibrated at another speed, the test
speed's torque must be recovered (reference: the true subject, which scores R² = 1 exactly)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_two_legs import _trial

from calibration.virtual_walk import strength_subject
from nmbc.calibration import AnnealingSettings, CalibrationSettings, ParameterSpec
from nmbc.calibration.validation import Validator, check_disjoint, peak_lag
from nmbc.errors import DataError
from nmbc.io.trial import Signals, Trial, load_trial
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.virtual.templates import gait_phase, gait_template

TRUTH = {"soleus": 0.6, "med_gas": 1.2, "lat_gas": 0.9, "tib_ant": 0.7}
CONTRACT = {"trial", "dof", "r2", "rmse_nm", "peak_lag_ms", "r2_uncalibrated", "r2_reference"}


def _with_torque(trial: Trial, model: EmgDrivenModel) -> Trial:
    tau = model.estimate(trial).torques
    return replace(trial, torques=Signals(tau.names, tau.values.copy(), "synthetic"))


@pytest.fixture(scope="module")
def virtual():
    true = strength_subject(TRUTH)
    model = EmgDrivenModel(true)
    slow = _with_torque(_trial(0.5), model)
    fast = _with_torque(replace(_trial(0.7), name="virtual_0.7"), model)
    return true, slow, fast


def _settings(**kw) -> CalibrationSettings:
    return CalibrationSettings(
        dofs=["ankle_angle_r"],
        muscles=[f"{m}_r" for m in TRUTH],
        parameters=(ParameterSpec("strength", 0.3, 1.5, scope="muscle"),),
        annealing=AnnealingSettings(max_evaluations=2500),
        floor_rise=None,  # the synthetic torque comes from the model without an EMG floor
        **kw,
    )


def test_calibrated_on_one_speed_recovers_the_other(virtual, tmp_path) -> None:
    true, slow, fast = virtual
    split = Validator(_settings(), reference=true).run(
        strength_subject({}), [slow], [fast], tmp_path
    )
    (row,) = split.rows()
    assert set(row) >= CONTRACT
    assert row["trial"] == "virtual_0.7" and row["dof"] == "ankle_angle_r"
    assert row["train"] == ["virtual_0.5"]
    assert row["r2_reference"] == pytest.approx(1.0, abs=1e-12)  # the truth itself
    assert row["r2"] > 0.999 and row["rmse_nm"] < 0.3
    assert row["r2_uncalibrated"] < row["r2"]
    assert row["peak_lag_method"] == "gait-cycle peaks" and row["n_cycles"] >= 3
    assert abs(row["peak_lag_ms"]) <= 10.0
    after = split.calibration.params_after
    for m, s in TRUTH.items():
        assert after[f"{m}_r"]["strength"] == pytest.approx(s, rel=0.05), m
    names = {p.name for p in split.files}
    assert names == {"calibrated.toml", "validate.json"}
    assert [p.suffix for p in split.figures] == [".png"]
    assert {"soleus_r", "med_gas_r"} <= set(split.fiber_velocities["virtual_0.7"])


def test_leave_one_out_runs_every_split(virtual) -> None:
    _, slow, fast = virtual
    report = Validator(replace(_settings(), annealing=AnnealingSettings(max_evaluations=300))
                       ).leave_one_out(strength_subject({}), [slow, fast])  # fmt: skip
    assert [(s.train, s.test) for s in report.splits] == [
        (("virtual_0.7",), ("virtual_0.5",)),
        (("virtual_0.5",), ("virtual_0.7",)),
    ]
    assert [r["trial"] for r in report.rows()] == ["virtual_0.5", "virtual_0.7"]


def test_trial_without_inverse_dynamics_names_trial_and_dof(virtual) -> None:
    _, slow, fast = virtual
    bare = replace(fast, torques=Signals(("knee_angle_r",), np.zeros((fast.n_frames, 1)), "id"))
    with pytest.raises(DataError, match=r"test trial 'virtual_0.7'.*'ankle_angle_r'"):
        Validator(_settings()).run(strength_subject({}), [slow], [bare])
    with pytest.raises(DataError, match=r"train trial 'virtual_0.7'.*'ankle_angle_r'"):
        Validator(_settings()).run(strength_subject({}), [bare], [slow])


def test_overlapping_windows_of_one_recording_are_refused(walk36) -> None:
    spec_a, spec_b, spec_c = f"{walk36}@0:40", f"{walk36}@30:50", f"{walk36}@40:61"
    with pytest.raises(DataError) as err:
        Validator(_settings()).run(strength_subject({}), [spec_a], [spec_b])
    assert spec_a in str(err.value) and spec_b in str(err.value)
    # Half-open windows that meet at 40 s share no frame.
    check_disjoint([(spec_a, load_trial(spec_a))], [(spec_c, load_trial(spec_c))])


def test_peak_lag_of_a_shifted_torque() -> None:
    """An estimate that is the measured torque 30 ms later peaks 30 ms late in every cycle
    (gait cycles from a knee angle) and by cross-correlation (no knee angle)."""
    t = np.arange(0.0, 8.0, 0.01)
    tpl = gait_template(1.0, 0.0)
    phase = gait_phase(t, np.full(t.size, 1.0), 0.0)
    knee = tpl.knee_angle(phase)
    ref = -60.0 * np.exp(-((((phase % 1.0) - 0.5) / 0.06) ** 2))
    est = np.interp(t - 0.03, t, ref)
    from nmbc.calibration.plots import gait_cycles

    cycles = gait_cycles(t, Signals(("knee_angle_r",), knee[:, None], "ik"), "ankle_angle_r")
    assert cycles is not None and cycles[0].size >= 5
    lag, method, pk, pk_id = peak_lag(t, est, ref, cycles)
    assert method == "gait-cycle peaks" and lag == pytest.approx(30.0, abs=1e-6)
    assert pk == pytest.approx(pk_id, rel=0.01)
    lag, method, *_ = peak_lag(t, est, ref, None)
    assert method == "cross-correlation" and lag == pytest.approx(30.0, abs=1e-6)
