"""An ensemble member simulates only its kept cycles (issue 20): each run of kept gait cycles
plus a lead-in (``nmbc.calibration.ensemble.lead_in_frames``), the frames between skipped.

Reference: the same member's objective with the whole recording simulated (the torque of the
other cycles masked, as before), at the starting point and at random points of the ``nmbc``
preset's box (activation dynamics, delay, strengths, lengths, v_max all moved). Stated
tolerance: a stiff tendon is exact (the lead-in covers the fibre velocity's one-frame memory;
only the order of the penalty's partial sums differs): relative 1e-12; an elastic tendon with
``ELASTIC_LEAD_S`` = 1 s: relative 1e-9 of the objective (measured: 3e-12 on walk36, 4e-12 on
the virtual walk: the fibre memory fades much faster than the bound the lead-in is chosen
from). Cases: walk36 (real recording, the person's uncalibrated ankle subject) and the virtual
walk of the generic subject.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from calibration_fixtures import ankle_subject

from calibration.virtual_walk import strength_subject, walking_trial
from nmbc.calibration import CalibrationSettings, Calibrator
from nmbc.calibration.ensemble import _half, _masked, cycle_blocks, kept_segments, lead_in_frames
from nmbc.errors import ConfigError
from nmbc.model.subject import Subject
from shared_data import LOWERLIMB, need

TOLERANCE = {"stiff": 1e-12, "elastic": 1e-9}


def virtual_subject(strengths: dict[str, float]) -> Subject:
    return strength_subject(strengths)


def virtual_trial(name: str, seconds: float, noise_seed: int):
    """Virtual walking; its 'inverse dynamics' the torque of other strengths plus noise."""
    from nmbc.io.trial import Signals
    from nmbc.model.emgdriven import EmgDrivenModel

    tr = walking_trial(name, 0.5, seconds)
    truth = {"soleus": 0.6, "med_gas": 1.2, "lat_gas": 0.9, "tib_ant": 0.7}
    tau = EmgDrivenModel(strength_subject(truth)).estimate(tr).torques
    noise = np.random.default_rng(noise_seed).normal(0.0, 3.0, tau.values.shape)
    return replace(tr, torques=Signals(tau.names, tau.values + noise, "virtual"))


def _member_keep(trial, seed: int) -> np.ndarray:
    """Member ``seed``'s kept frames, drawn as fit_ensemble draws them."""
    blocks, _ = cycle_blocks(trial, "ankle_angle_r")
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
    return np.isin(blocks, _half(int(blocks.max()) + 1, rng))


def _objectives(subject, trial, keep, settings, n_points: int = 4):
    """(whole-recording objective, cycle-only objective) at the start and random points, and
    the fraction of frames the cycle-only one simulates."""
    cal = Calibrator(settings)
    masked = _masked(trial, keep)
    lead = lead_in_frames(cal.model_subject(subject).options(), 100.0)
    _, _, full = cal.prepare(subject, [masked])
    _, _, part = cal.prepare(subject, [masked], [kept_segments(keep, lead)])
    rng = np.random.default_rng(11)
    points = [full.start] + [rng.uniform(full.lower, full.upper) for _ in range(n_points - 1)]
    a = np.array([full.evaluate(x) for x in points])
    b = np.array([part.evaluate(x) for x in points])
    return a, b, part.simulated_frames / full.simulated_frames


def _with_tendon(s: Subject, tendon: str) -> Subject:
    raw = s.data.model_dump(exclude_none=True)
    raw["model"]["tendon"] = tendon
    return Subject.from_dict(raw, s.path)


@pytest.mark.parametrize("tendon", ["stiff", "elastic"])
def test_cycle_only_objective_is_the_whole_recording_objective_on_walk36(tendon, tmp_path):
    from nmbc.io.trial import load_trial

    trial = load_trial(f"{need(LOWERLIMB) / 'walk36'}@0:15")
    subject = ankle_subject(tmp_path, tendon)
    keep = _member_keep(trial, 1)
    settings = CalibrationSettings(dofs=["ankle_angle_r"])  # the nmbc preset
    full, part, fraction = _objectives(subject, trial, keep, settings)
    assert np.all(np.isfinite(full)) and np.ptp(full) > 0.1 * full.min()  # points differ
    np.testing.assert_allclose(part, full, rtol=TOLERANCE[tendon], atol=0)
    assert fraction < (0.62 if tendon == "stiff" else 0.9)  # it does skip frames


@pytest.mark.parametrize("tendon", ["stiff", "elastic"])
def test_cycle_only_objective_is_the_whole_recording_objective_on_a_virtual_walk(tendon):
    trial = virtual_trial("v", 8.0, 1)
    subject = _with_tendon(virtual_subject({}), tendon)
    keep = _member_keep(trial, 2)
    settings = CalibrationSettings(dofs=["ankle_angle_r"], floor_rise=None)
    full, part, fraction = _objectives(subject, trial, keep, settings)
    np.testing.assert_allclose(part, full, rtol=TOLERANCE[tendon], atol=0)
    assert fraction < (0.7 if tendon == "stiff" else 0.95)


def test_segments_are_runs_of_kept_frames_with_their_lead_in() -> None:
    keep = np.zeros(30, dtype=bool)
    keep[[2, 3, 4, 10, 11, 14, 15, 29]] = True
    # Leads of 3 frames: [0, 5) (clipped at the start), [7, 12) and [11, 16) merge, [26, 30).
    np.testing.assert_array_equal(kept_segments(keep, 3), [[0, 5], [7, 16], [26, 30]])
    assert kept_segments(np.zeros(4, dtype=bool), 2).shape == (0, 2)


def test_lead_in_follows_the_state_memory() -> None:
    from nmbc.muscle._kernels import TRACE_SIZE
    from nmbc.muscle.mtu import MuscleTendonOptions

    assert lead_in_frames(MuscleTendonOptions(tendon="stiff"), 100.0) == 1
    assert lead_in_frames(MuscleTendonOptions(tendon="stiff", ceinms=True), 100.0) == TRACE_SIZE
    assert lead_in_frames(MuscleTendonOptions(tendon="elastic"), 100.0) == 101
    assert lead_in_frames(MuscleTendonOptions(tendon="elastic"), 1000.0) == 1001


def test_a_counted_frame_outside_the_segments_is_refused() -> None:
    trial = virtual_trial("v", 4.0, 1)
    keep = _member_keep(trial, 1)
    seg = kept_segments(keep, 1)
    bad = replace(trial)  # every frame counts: the segments leave some out
    settings = CalibrationSettings(dofs=["ankle_angle_r"], floor_rise=None)
    with pytest.raises(ConfigError, match=r"segments of trial 'v': frame \d+ counts"):
        Calibrator(settings).prepare(virtual_subject({}), [bad], [seg])
    with pytest.raises(ConfigError, match="sorted, disjoint"):
        Calibrator(settings).prepare(virtual_subject({}), [trial], [np.array([[5, 3]])])
