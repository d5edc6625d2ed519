"""``nmbc validate`` and ``nmbc evaluate --plot`` through the CLI on short windows of the shared
recordings: the JSON contract, the figures, and bad input refused with exit code 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run
from shared_data import LOWERLIMB, ROOT, need

GEOMETRY = ROOT / "src" / "nmbc" / "data" / "geometry" / "gait2392_ceinms11_r.json"
CONTRACT = {"trial", "dof", "r2", "rmse_nm", "peak_lag_ms", "r2_uncalibrated", "r2_reference"}


@pytest.fixture(scope="module")
def subject_file(tmp_path_factory) -> Path:
    """CEINMS-RT's uncalibrated subject of this person, stiff tendon, shape factors −1."""
    from nmbc.model.ceinms import import_ceinms_subject
    from nmbc.model.subject import Subject, save_subject

    low = need(LOWERLIMB)
    folder = tmp_path_factory.mktemp("val")
    out = folder / "subject.toml"
    s = import_ceinms_subject(
        low / "model" / "subjectUncalibrated_ceinms.xml", GEOMETRY, out, mode="nmbc", tendon="stiff"
    )
    raw = s.data.model_dump(exclude_none=True)
    for m in raw["muscles"].values():
        m["shape_factor"] = -1.0
    save_subject(Subject.from_dict(raw, out), out)
    return out


@pytest.mark.slow
def test_validate_json_rows_figures_and_scores(capsys, subject_file, tmp_path) -> None:
    """Calibrated on 5 s of walk36, tested on 5 s of walk45; the figures exist and the reported
    R² is recomputed here from the calibrated subject it wrote (independent of the validator)."""
    low = need(LOWERLIMB)
    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "validate", str(subject_file), "--train", f"{low / 'walk36'}@10:15",
        "--test", f"{low / 'walk45'}@10:15", "--dofs", "ankle_angle_r", "--max-evaluations",
        "300", "--output", str(out), "--json",
    )  # fmt: skip
    assert code == 0, err
    data = json.loads(stdout)
    (row,) = data["rows"]
    assert set(row) >= CONTRACT
    assert row["dof"] == "ankle_angle_r" and row["trial"] == "walk45@10:15"
    assert row["r2_reference"] is None  # no --reference given
    assert (out / "calibrated.toml").is_file() and (out / "validate.json").is_file()
    assert (out / "walk45_10_15_ankle_angle_r_cycle.png").is_file()
    from nmbc.io.trial import load_trial
    from nmbc.model.emgdriven import EmgDrivenModel

    tr = load_trial(f"{low / 'walk45'}@10:15")
    est = EmgDrivenModel(out / "calibrated.toml").estimate(tr).torques["ankle_angle_r"]
    ref = tr.torques["ankle_angle_r"]
    r2 = 1 - np.sum((est - ref) ** 2) / np.sum((ref - ref.mean()) ** 2)
    assert row["r2"] == pytest.approx(r2, abs=1e-9)
    assert row["rmse_nm"] == pytest.approx(float(np.sqrt(np.mean((est - ref) ** 2))), rel=1e-9)


def test_validate_refuses_a_test_window_inside_the_training_window(capsys, subject_file) -> None:
    low = need(LOWERLIMB)
    a, b = f"{low / 'walk36'}@0:20", f"{low / 'walk36'}@10:30"
    code, _out, err = run(capsys, "validate", str(subject_file), "--train", a, "--test", b)
    assert code == 2
    assert a in err and b in err and "overlaps" in err and "Traceback" not in err


def test_validate_names_trial_and_dof_without_inverse_dynamics(
    capsys, subject_file, tmp_path
) -> None:
    """A copy of walk45 whose id.sto lacks the ankle moment."""
    from nmbc.io.sto import read_table, write_table

    low = need(LOWERLIMB)
    folder = tmp_path / "walk45_noankle"
    folder.mkdir()
    for name in ("emgFilt.sto", "ik.sto", "XLD.mot"):
        shutil.copy(low / "walk45" / name, folder / name)
    ident = read_table(low / "walk45" / "id.sto")
    keep = [i for i, c in enumerate(ident.labels) if not c.startswith("ankle_angle")]
    write_table(folder / "id.sto", type(ident)(ident.time, ident.data[:, keep],
                                               tuple(ident.labels[i] for i in keep)))  # fmt: skip
    code, _out, err = run(
        capsys, "validate", str(subject_file), "--train", f"{low / 'walk36'}@0:5",
        "--test", f"{folder}@0:5", "--dofs", "ankle_angle_r",
    )  # fmt: skip
    assert code == 2
    assert "walk45_noankle" in err and "ankle_angle_r" in err and "Traceback" not in err


def test_validate_needs_train_and_test(capsys, subject_file) -> None:
    low = need(LOWERLIMB)
    code, _out, err = run(capsys, "validate", str(subject_file), "--train", str(low / "walk36"))
    assert code == 2 and "--test" in err
    code, _out, err = run(capsys, "validate", str(subject_file), "--train", str(low / "walk36"),
                          "--leave-one-out")  # fmt: skip
    assert code == 2 and "at least two trials" in err


def test_evaluate_plot_rules_and_dofs(capsys, subject_file, tmp_path) -> None:
    """Figures over time and over the gait cycle per DOF; the rule-based figures exclude what
    calibration excludes (walk36@30:45 holds the 33.4–33.7 s heel-strike artefact)."""
    low = need(LOWERLIMB)
    spec = f"{low / 'walk36'}@30:45"
    code, stdout, err = run(capsys, "evaluate", str(subject_file), spec, "--dofs",
                            "ankle_angle_r", "--plot", str(tmp_path), "--json")  # fmt: skip
    assert code == 0, err
    data = json.loads(stdout)
    assert list(data["dofs"]) == ["ankle_angle_r"]
    ankle = data["dofs"]["ankle_angle_r"]
    rules = ankle["calibration_rules"]
    assert rules["heel_strike_frames"] > 0 and ankle["n_frames"] == 1500
    assert rules["counted_frames"] == 1500 - rules["heel_strike_frames"] - rules["spike_frames"]
    for kind in ("time", "cycle"):
        assert (tmp_path / f"walk36_30_45_ankle_angle_r_{kind}.png").is_file()
    code, stdout, err = run(capsys, "evaluate", str(subject_file), spec, "--dofs",
                            "ankle_angle_r", "--no-heel-strike-rule", "--json")  # fmt: skip
    assert code == 0, err
    assert json.loads(stdout)["dofs"]["ankle_angle_r"]["calibration_rules"][
        "heel_strike_frames"] == 0  # fmt: skip
    code, _out, err = run(capsys, "evaluate", str(subject_file), spec, "--dofs", "elbow_r")
    assert code == 2 and "elbow_r" in err


def test_calibrate_writes_the_emg_floor_unless_told_not_to(capsys, subject_file, tmp_path) -> None:
    from nmbc.model.subject import load_subject

    low = need(LOWERLIMB)
    spec = f"{low / 'walk45'}@10:12"
    for extra, expected in (([], 0.005), (["--emg-floor", "0"], None),
                            (["--emg-floor", "0.01"], 0.01)):  # fmt: skip
        out = tmp_path / f"cal{len(extra)}{expected}.toml"
        code, _out, err = run(capsys, "calibrate", str(subject_file), spec, "--output", str(out),
                              "--dofs", "ankle_angle_r", "--max-evaluations", "40", "--quiet",
                              *extra)  # fmt: skip
        assert code == 0, err
        assert load_subject(out).data.emg.floor_rise == expected
    code, _out, err = run(capsys, "calibrate", str(subject_file), spec, "--output",
                          str(tmp_path / "x.toml"), "--emg-floor", "-1", "--quiet")  # fmt: skip
    assert code == 2 and "floor_rise" in err
