"""Issue 17, done-when of the data-files half: a trial built from a Rajagopal-style lab's files
works with no hand edits. The test writes the lab's files itself (tests/lab_files.py: an
OpenSim 4.5 ``version=3`` coordinates table with path-style labels and a stale nColumns, 2 kHz
EMG envelopes, GRF named ``ground_force_r_vy``, lab file names tied by a trial TOML) from walk36,
and runs ``estimate``, ``calibrate`` (tiny budget) and ``evaluate`` on it.

The reference is the same walk36 window in the CEINMS layout: the model must give the same
torques from both (the envelopes differ only by the 2 kHz round trip and their peak-1 scaling,
undone here through the subject's MVC peaks), so a mis-read label, unit, rate or column shows.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run
from lab_files import write_lab_trial
from nmbc.io.sto import read_table

pytestmark = pytest.mark.slow

GENERIC = Path(__file__).resolve().parents[2] / "src/nmbc/data/subjects/generic_lowerleg.toml"


@pytest.fixture(scope="module")
def lab(tmp_path_factory, walk36_module) -> dict[str, Path]:
    from nmbc.calibration import restrict_subject
    from nmbc.model.subject import Subject, load_subject, save_subject

    folder = tmp_path_factory.mktemp("lab")
    paths = write_lab_trial(folder / "S01", walk36_module, seconds=12.0)
    # The packaged gait2392 lower-leg subject, right ankle only (walk36 has right EMG only),
    # with MVC peaks that undo the lab's peak-1 scaling of the envelopes.
    emg = read_table(walk36_module / "emgFilt.sto")
    keep = emg.time <= emg.time[0] + 12.0 + 1e-9
    sub = restrict_subject(load_subject(GENERIC), ["ankle_angle_r"])
    raw = sub.data.model_dump(exclude_none=True)
    peaks_lab = {c: 1.0 / float(emg.column(c)[keep].max()) for c in raw["channels"]}
    raw["emg"]["mvc"] = peaks_lab
    save_subject(Subject.from_dict(raw, sub.path), folder / "lab_subject.toml")
    raw["emg"]["mvc"] = {c: 1.0 for c in raw["channels"]}
    save_subject(Subject.from_dict(raw, sub.path), folder / "ceinms_subject.toml")
    paths["subject"] = folder / "lab_subject.toml"
    paths["ceinms_subject"] = folder / "ceinms_subject.toml"
    paths["folder"] = folder
    return paths


@pytest.fixture(scope="module")
def walk36_module() -> Path:
    from shared_data import LOWERLIMB, need

    return need(LOWERLIMB / "walk36")


def test_estimate_on_the_lab_files_matches_the_ceinms_layout(capsys, lab, walk36_module) -> None:
    out_lab = lab["folder"] / "est_lab"
    code, _, err = run(
        capsys, "estimate", str(lab["subject"]), str(lab["trial"]), "-o", str(out_lab)
    )
    assert code == 0, err
    out_ref = lab["folder"] / "est_ref"
    code, _, err = run(
        capsys,
        "estimate",
        str(lab["ceinms_subject"]),
        f"{walk36_module}@0:12.005",
        "-o",
        str(out_ref),
    )
    assert code == 0, err
    a = read_table(out_lab / "torques.sto")
    b = read_table(out_ref / "torques.sto")
    np.testing.assert_allclose(a.time, b.time, atol=1e-9)
    tau_a, tau_b = a.column("ankle_angle_r"), b.column("ankle_angle_r")
    # Same model, same angles; the envelopes went through a 2 kHz PCHIP round trip.
    assert np.max(np.abs(tau_a - tau_b)) < 0.02 * np.ptp(tau_b)
    # The same through explicit files of the lab's own names.
    out_x = lab["folder"] / "est_x"
    code, _, err = run(
        capsys, "estimate", str(lab["subject"]), "--emg", str(lab["emg"]), "--angles",
        str(lab["coordinates"]), "--torques", str(lab["id"]), "--grf", str(lab["grf"]),
        "-o", str(out_x),
    )  # fmt: skip
    assert code == 0, err
    np.testing.assert_array_equal(read_table(out_x / "torques.sto").data, a.data)


def test_calibrate_and_evaluate_on_the_lab_files(capsys, lab) -> None:
    cal = lab["folder"] / "cal.toml"
    code, out, err = run(
        capsys, "calibrate", str(lab["subject"]), f"{lab['trial']}@t=0:8", "-o", str(cal),
        "--max-evaluations", "60", "--parameters", "strength", "--json",
    )  # fmt: skip
    assert code == 0, err
    summary = json.loads(out)
    # The heel-strike rule found the lab's ground_force_r_vy (walk36 has such frames).
    heel = sum(e.get("heel_strike_frames", 0) for e in summary["exclusions"])
    assert heel > 0, summary["exclusions"]
    code, out, err = run(capsys, "evaluate", str(cal), f"{lab['trial']}@t=8:", "--json")
    assert code == 0, err
    r = json.loads(out)["dofs"]["ankle_angle_r"]
    assert r["n_frames"] == 401 and np.isfinite(r["r2"]) and r["rmse_nm"] > 0


def test_a_window_past_the_lab_trial_is_an_error(capsys, lab) -> None:
    code, _, err = run(capsys, "evaluate", str(lab["subject"]), f"{lab['trial']}@5:50")
    assert code == 2 and "past the data" in err and "S01_walk" in err and "12.000 s" in err


def test_a_trial_at_another_frame_rate_gives_the_same_torques(capsys, lab) -> None:
    # The trial TOML's rate puts every stream on a uniform 200 Hz grid (angles interpolated
    # too); the model then steps at 5 ms. Same torques at the common instants, up to the
    # interpolation of the angles and the tendon's velocity over a shorter step.
    toml = lab["folder"] / "S01" / "S01_walk_200hz.toml"
    toml.write_text(lab["trial"].read_text(encoding="utf-8").replace(
        'name = "S01_walk"', 'name = "S01_walk_200hz"\nrate = 200'), encoding="utf-8")  # fmt: skip
    out = lab["folder"] / "est_200"
    code, _, err = run(capsys, "estimate", str(lab["subject"]), str(toml), "-o", str(out))
    assert code == 0, err
    fast = read_table(out / "torques.sto")
    assert fast.rate == pytest.approx(200.0)
    ref = lab["folder"] / "est_lab" / "torques.sto"
    if not ref.exists():
        code, _, err = run(capsys, "estimate", str(lab["subject"]), str(lab["trial"]), "-o",
                           str(ref.parent))  # fmt: skip
        assert code == 0, err
    slow = read_table(ref)
    tau = np.interp(slow.time, fast.time, fast.column("ankle_angle_r"))
    err_max = np.max(np.abs(tau - slow.column("ankle_angle_r")))
    assert err_max < 0.03 * np.ptp(slow.column("ankle_angle_r"))
