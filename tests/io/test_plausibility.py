"""Issue 15 #5: numbers no person produces are refused, naming the file, the column and the row.

Each case was found by a black-box run of the CLI that ended with exit 0 and a wrong number.
The trials here are written by the tests (small synthetic tables, or copies of the shared
walk36 files with one cell changed), the model uses the shipped gait2392 lower-leg geometry.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from nmbc.errors import ConfigError, DataError
from nmbc.io.sto import Table, read_table, write_table
from nmbc.io.trial import load_trial

GEOMETRY = Path(str(resources.files("nmbc") / "data" / "geometry" / "gait2392_lowerleg.json"))
COORDS = ("knee_angle_r", "ankle_angle_r", "knee_angle_l", "ankle_angle_l")
GAIT2392 = {  # F_max N, L_opt m, L_slack m, pennation rad (gait2392.osim)
    "soleus_r": (3549.0, 0.05, 0.25, 0.4363),
    "tib_ant_r": (905.0, 0.098, 0.223, 0.0873),
}


def _trial_folder(folder: Path, n: int = 200, emg=None, angles=None, torques=None) -> Path:
    """A small walking-like trial at 100 Hz: EMG envelopes, angles in degrees, ankle moments."""
    folder.mkdir(parents=True, exist_ok=True)
    t = np.arange(n) / 100.0
    ph = 2 * np.pi * t / 1.1
    e = np.column_stack([0.05 + 0.5 * np.sin(ph) ** 2, 0.05 + 0.3 * np.cos(ph) ** 2])
    q = np.column_stack([-30 - 25 * np.cos(ph), 10 * np.sin(ph), -30 - 25 * np.sin(ph), 0 * t])
    tau = np.column_stack([-60 * np.sin(ph) ** 2, -50 * np.cos(ph) ** 2])
    e = e if emg is None else emg(e)
    q = q if angles is None else angles(q)
    tau = tau if torques is None else torques(tau)
    write_table(folder / "emgFilt.sto", Table(t, e, ("ch_sol", "ch_ta")), style="ceinms")
    ik = Table(t, np.radians(q), COORDS)
    write_table(folder / "ik.sto", ik, style="version1", in_degrees=True)
    write_table(
        folder / "id.sto",
        Table(t, tau, ("ankle_angle_r_moment", "ankle_angle_l_moment")),
        style="version1",
    )
    return folder


def _subject(**changes):
    from nmbc.model.subject import Subject

    muscles = {
        name: {
            "max_isometric_force": f,
            "optimal_fiber_length": lo,
            "tendon_slack_length": ls,
            "pennation_angle": p,
        }
        for name, (f, lo, ls, p) in GAIT2392.items()
    }
    for key, value in changes.items():
        muscle, field = key.split("__")
        muscles[muscle][field] = value
    return Subject.from_dict(
        {
            "schema_version": 1,
            "name": "two",
            "geometry": str(GEOMETRY),
            "dofs": {"ankle_angle_r": ["soleus_r", "tib_ant_r"]},
            "channels": {"ch_sol": ["soleus_r"], "ch_ta": ["tib_ant_r"]},
            "muscles": muscles,
            "emg": {"mvc": {"ch_sol": 1.0, "ch_ta": 1.0}},
        }
    )


def _estimate(subject, trial):
    from nmbc.model.emgdriven import EmgDrivenModel

    return EmgDrivenModel(subject).estimate(trial)


def test_the_synthetic_trial_and_subject_are_plausible(tmp_path):
    """The baseline the cases below change one thing of: it loads and estimates."""
    trial = load_trial(_trial_folder(tmp_path / "t"))
    est = _estimate(_subject(), trial)
    assert np.all(np.isfinite(est.torques.values))
    assert np.max(np.abs(est.torques.values)) < 500.0


def test_an_emg_cell_of_1e308_is_refused(tmp_path):
    """It became an activation of 124 and a -230 N·m torque, and calibration fitted it."""

    def glitch(e):
        e = e.copy()
        e[57, 0] = 1e308
        return e

    folder = _trial_folder(tmp_path / "t", emg=glitch)
    with pytest.raises(DataError) as err:
        load_trial(folder)
    msg = str(err.value)
    assert "emgFilt.sto" in msg and "column 'ch_sol'" in msg and "row 58" in msg


def test_an_excitation_far_above_the_mvc_is_refused(tmp_path):
    """An MVC peak of 1e-300 (valid: positive) makes every excitation absurd."""
    from nmbc.model.subject import Subject

    trial = load_trial(_trial_folder(tmp_path / "t"))
    raw = _subject().data.model_dump(exclude_none=True)
    raw["emg"]["mvc"]["ch_ta"] = 1e-300
    with pytest.raises(
        DataError, match=r"column 'ch_ta': frame 1: excitation .* MVC peak is 1e-300"
    ):
        _estimate(Subject.from_dict(raw), trial)


def test_a_large_negative_emg_is_refused_not_clipped_to_zero(tmp_path):
    def glitch(e):
        e = e.copy()
        e[10, 1] = -5.0  # clipped to 0 by below_zero = "clip", silently
        return e

    trial = load_trial(_trial_folder(tmp_path / "t", emg=glitch))
    with pytest.raises(DataError, match=r"column 'ch_ta': frame 11: excitation -5"):
        _estimate(_subject(), trial)


def test_one_raw_emg_sample_of_1e308_is_refused(tmp_path):
    """One raw sample of 1e308 filled half the envelope with 1e306."""
    from nmbc.emg.recording import load_emg

    t = np.arange(4000) / 2000.0
    x = 1e-4 * np.sin(2 * np.pi * 80 * t)[:, None]
    x[1234, 0] = 1e308
    write_table(tmp_path / "raw.sto", Table(t, x, ("soleus_r",)), precision=17)
    with pytest.raises(DataError, match=r"raw.sto, column 'soleus_r': sample 1235"):
        load_emg(tmp_path / "raw.sto")


def test_an_inverse_dynamics_value_of_1e308_is_refused(tmp_path):
    """It gave "r2": null with numpy overflow warnings on stderr."""

    def glitch(tau):
        tau = tau.copy()
        tau[120, 0] = 1e308
        return tau

    folder = _trial_folder(tmp_path / "t", torques=glitch)
    with pytest.raises(DataError, match=r"id.sto, column 'ankle_angle_r_moment': row 121"):
        load_trial(folder)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("max_isometric_force", 1e308),
        ("optimal_fiber_length", 1e-300),
        ("pennation_angle", math.radians(89.99999)),
        ("tendon_slack_length", 10.0),
    ],
)
def test_physically_absurd_muscle_parameters_are_refused(field, value):
    with pytest.raises(ConfigError, match=rf"muscles\.soleus_r\.{field}"):
        _subject(**{f"soleus_r__{field}": value})


def test_a_tendon_longer_than_its_muscle_tendon_unit_is_refused(tmp_path):
    """Within the field's bound (≤ 1 m) but longer than soleus_r's MTU (~0.3 m) in every pose."""
    trial = load_trial(_trial_folder(tmp_path / "t"))
    with pytest.raises(
        DataError, match=r"tendon_slack_length of soleus_r \(0.8 m\) is not shorter"
    ):
        _estimate(_subject(soleus_r__tendon_slack_length=0.8), trial)


def test_angles_in_degrees_without_indegrees_are_refused_naming_the_fix(tmp_path):
    """They were read as radians (R² −3.7, only a 'clamped' warning). A guess could be wrong
    either way, so the table is refused with the header line that settles it."""
    folder = _trial_folder(tmp_path / "t")
    ik = folder / "ik.sto"
    text = ik.read_text().replace("inDegrees=yes\n", "")
    assert "inDegrees" not in text
    ik.write_text(text)
    with pytest.raises(DataError) as err:
        load_trial(folder)
    msg = str(err.value)
    assert "ik.sto" in msg and "column 'knee_angle_r'" in msg and "row" in msg
    assert "inDegrees=yes" in msg
    # said so, it loads (and in radians)
    ik.write_text(text.replace("endheader", "inDegrees=yes\nendheader"))
    trial = load_trial(folder)
    assert np.max(np.abs(trial.angles.values)) < math.radians(90)


def test_angles_in_degrees_marked_as_radians_are_refused(tmp_path):
    folder = _trial_folder(tmp_path / "t")
    ik = folder / "ik.sto"
    ik.write_text(ik.read_text().replace("inDegrees=yes", "inDegrees=no"))
    with pytest.raises(DataError, match=r"column 'knee_angle_r'.*inDegrees=no: are these degrees"):
        load_trial(folder)


def test_a_two_frame_trial_is_refused(tmp_path):
    """It evaluated and calibrated (an R² over two frames)."""
    folder = _trial_folder(tmp_path / "t", n=2)
    with pytest.raises(DataError, match=r"trial 't' has 2 frames"):
        load_trial(folder)
    with pytest.raises(DataError, match=r"has 5 frames over 0.04 s"):
        load_trial(f"{_trial_folder(tmp_path / 'u')}@0:0.05")


def test_shared_walking_trials_are_plausible(walk36, walk45):
    """The rules refuse none of the real recordings (CEINMS-RT's example trials)."""
    for folder in (walk36, walk45):
        trial = load_trial(folder)
        assert trial.n_frames > 5000
        # the rules' own bounds, independently
        assert np.max(np.abs(read_table(folder / "id.sto").data)) < 5000.0


def test_cli_estimate_of_a_glitched_walk36_exits_2(walk36, tmp_path, capsys):
    """The user's view: ``nmbc evaluate`` of walk36 with one id.sto cell of 1e308 said
    r2 = null with exit 0; now one line naming the file, column and row, exit 2."""
    from cli_runner import run

    folder = tmp_path / "walk36"
    folder.mkdir()
    for name in ("emgFilt.sto", "ik.sto", "XLD.mot"):
        (folder / name).write_bytes((walk36 / name).read_bytes())
    lines = (walk36 / "id.sto").read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader") + 2
    cells = lines[start + 500].split("\t")
    cells[5] = "1e308"
    lines[start + 500] = "\t".join(cells)
    (folder / "id.sto").write_text("\n".join(lines) + "\n")
    subject = tmp_path / "s.toml"
    from nmbc.model.subject import save_subject

    save_subject(_subject(), subject)
    code, _, err = run(capsys, "evaluate", str(subject), str(folder), "--json")
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1
    assert "id.sto" in err and "row 501" in err
