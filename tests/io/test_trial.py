"""Trials: folders, explicit files, time windows and resampling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nmbc.errors import DataError
from nmbc.io.sto import Table, read_table, write_table
from nmbc.io.trial import load_trial, parse_trial_spec


def test_load_walk36(walk36: Path) -> None:
    trial = load_trial(walk36)
    assert trial.n_frames == 6097
    assert trial.rate == pytest.approx(100)
    assert "soleus_r" in trial.emg and "ankle_angle_r" in trial.angles
    assert trial.torques is not None and "ankle_angle_r" in trial.torques
    raw = read_table(walk36 / "ik.sto")
    np.testing.assert_allclose(trial.angles["ankle_angle_r"], raw.column("ankle_angle_r"))
    # plantarflexion moment is negative in the ID output
    assert trial.torques["ankle_angle_r"].min() < -60
    assert trial.grf is not None and "ground_force_vy" in trial.grf


def test_window_half_open(walk36: Path) -> None:
    a = load_trial(f"{walk36}@0:40")
    b = load_trial(f"{walk36}@40:61")
    full = load_trial(walk36)
    assert a.n_frames == 4000
    assert a.n_frames + b.n_frames == full.n_frames
    assert b.time[0] == pytest.approx(40.0)
    assert a.name.endswith("@0:40")


@pytest.mark.parametrize(
    "spec,start,end", [("x@1:2", 1, 2), ("x@:2.5", None, 2.5), ("x@3:", 3, None), ("x", None, None)]
)
def test_parse_spec(spec: str, start: float | None, end: float | None) -> None:
    s = parse_trial_spec(spec)
    assert (s.path, s.start, s.end) == (Path("x"), start, end)


@pytest.mark.parametrize("spec", ["x@a:2", "x@3:1", "x@-1:2"])
def test_parse_spec_bad(spec: str) -> None:
    with pytest.raises(DataError, match="window"):
        parse_trial_spec(spec)


def test_window_outside(walk36: Path) -> None:
    with pytest.raises(DataError, match="past the data"):
        load_trial(f"{walk36}@100:200")


def test_resampled_to_angle_time_base(tmp_path: Path) -> None:
    # EMG at 1 kHz, angles at 100 Hz over a shorter span: the trial uses the shared span and
    # the angles' time stamps, with the EMG linearly interpolated (exact for a linear signal).
    t_emg = np.arange(0, 2.0, 0.001)
    t_ang = np.arange(0.5, 3.0, 0.01)
    write_table(tmp_path / "emgFilt.sto", Table(t_emg, (0.1 + 0.2 * t_emg)[:, None], ("ch",)))
    write_table(
        tmp_path / "ik.sto",
        Table(t_ang, 0.2 * t_ang[:, None], ("ankle_angle_r",)),  # within ±60° (plausible)
        in_degrees=True,
        precision=17,
    )
    trial = load_trial(tmp_path)
    assert trial.time[0] == pytest.approx(0.5)
    assert trial.time[-1] <= 2.0
    np.testing.assert_allclose(trial.emg["ch"], 0.1 + 0.2 * trial.time, rtol=1e-9)
    assert trial.torques is None
    uniform = load_trial(tmp_path, rate=250)
    assert uniform.rate == pytest.approx(250)


def test_missing_files(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no EMG file"):
        load_trial(tmp_path)
    with pytest.raises(DataError, match="not found"):
        load_trial(tmp_path / "nope")


def test_no_shared_span(tmp_path: Path) -> None:
    write_table(tmp_path / "emgFilt.sto", Table(np.arange(3.0), np.ones((3, 1)), ("ch",)))
    write_table(tmp_path / "ik.sto", Table(np.arange(5.0, 8.0), np.ones((3, 1)), ("q",)))
    with pytest.raises(DataError, match="share no time span"):
        load_trial(tmp_path)


# -- issue 17 item 8: other layouts, windows in file time, END past the data ---------------------


def _shifted_trial(folder: Path, t0: float = 10.0, seconds: float = 3.0) -> np.ndarray:
    """A trial whose files start at ``t0`` s (as a lab's files cut from a longer recording)."""
    t = t0 + np.arange(round(seconds * 100)) / 100.0
    write_table(folder / "emgFilt.sto", Table(t, (0.2 + 0.1 * np.sin(t))[:, None], ("soleus_r",)))
    write_table(folder / "ik.sto", Table(t, np.sin(t)[:, None] * 0.3, ("ankle_angle_r",)))
    return read_table(folder / "ik.sto").time  # as printed


def test_end_past_the_data_is_an_error_naming_the_trial_and_its_duration(walk36: Path) -> None:
    # Issue 15 item 5: @50:500 on a 61 s trial was silently clipped to 50–61 s.
    with pytest.raises(DataError, match=r"ends at 500 s, past the data.*'walk36'.*60\.960 s"):
        load_trial(f"{walk36}@50:500")
    # The end of a "61 s" trial (last frame 60.96 s) is within the rounding slack.
    assert load_trial(f"{walk36}@60:61").n_frames == 97


def test_window_in_file_time(tmp_path: Path) -> None:
    t = _shifted_trial(tmp_path, t0=10.0)
    a = load_trial(f"{tmp_path}@t=10.45:11.2")
    expect = t[(t >= 10.45 - 1e-9) & (t < 11.2 - 1e-9)]
    np.testing.assert_array_equal(a.time, expect)
    assert a.name.endswith("@t=10.45:11.2")
    # The same frames from the first frame, and through a trial TOML's window.
    np.testing.assert_array_equal(load_trial(f"{tmp_path}@0.45:1.2").time, expect)
    (tmp_path / "t.toml").write_text(
        'emg = "emgFilt.sto"\nangles = "ik.sto"\nwindow = "t=10.45:11.2"\n'
    )
    np.testing.assert_array_equal(load_trial(tmp_path / "t.toml").time, expect)
    # File time before the data, or past it: errors naming the file-time span.
    with pytest.raises(DataError, match=r"starts at 0\.45 s, before the data.*10–12\.99 s in file"):
        load_trial(f"{tmp_path}@t=0.45:1.2")
    with pytest.raises(DataError, match="past the data"):
        load_trial(f"{tmp_path}@t=12:14")
    # Negative file times are times like any other.
    assert parse_trial_spec("x@t=-0.5:1").start == -0.5


def test_explicit_files_of_any_name(tmp_path: Path) -> None:
    _shifted_trial(tmp_path)
    (tmp_path / "emgFilt.sto").rename(tmp_path / "my_envelopes.sto")
    (tmp_path / "ik.sto").rename(tmp_path / "my_angles.mot")
    tr = load_trial(emg=tmp_path / "my_envelopes.sto", angles=tmp_path / "my_angles.mot")
    assert tr.n_frames == 300 and "soleus_r" in tr.emg and "ankle_angle_r" in tr.angles


def test_trial_toml_names_its_files_and_renames_columns(tmp_path: Path) -> None:
    t = _shifted_trial(tmp_path / "data")
    grf = np.column_stack([np.full(t.size, 700.0), np.zeros(t.size)])
    write_table(tmp_path / "data" / "plates.mot", Table(t, grf, ("FP2_vy", "FP1_vy")))
    (tmp_path / "walk.toml").write_text(
        'name = "S01 walk"\nemg = "data/emgFilt.sto"\nangles = "data/ik.sto"\n'
        'grf = "data/plates.mot"\n'
        '[rename]\ngrf = { FP2_vy = "ground_force_r_vy", FP1_vy = "ground_force_l_vy" }\n'
    )
    tr = load_trial(tmp_path / "walk.toml")
    assert tr.name == "S01 walk" and tr.grf is not None
    assert tr.grf.names == ("ground_force_r_vy", "ground_force_l_vy")
    np.testing.assert_array_equal(tr.grf["ground_force_r_vy"], 700.0)
    assert load_trial(f"{tmp_path / 'walk.toml'}@1:2").n_frames == 100


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('angles = "ik.sto"\n', "emg: Field required"),
        ('emg = "e.sto"\nangles = "ik.sto"\ncolour = 1\n', "colour: Extra inputs"),
        ('emg = "e.sto"\nangles = "ik.sto"\nwindow = "3:1"\n', "window.*start 3 s must be before"),
        ('emg = "e.sto"\nangles = "ik.sto"\n[rename]\nforces = {a = "b"}\n', "rename.forces"),
        ("emg = \n", "not a valid trial TOML"),
    ],
)
def test_trial_toml_errors_name_the_file_and_field(tmp_path: Path, text: str, match: str) -> None:
    from nmbc.errors import ConfigError

    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=rf"bad\.toml.*{match}"):
        load_trial(p)


def test_trial_toml_missing_file_and_rename_of_absent_column(tmp_path: Path) -> None:
    _shifted_trial(tmp_path)
    (tmp_path / "a.toml").write_text('emg = "emgFilt.sto"\nangles = "nope.sto"\n')
    with pytest.raises(DataError, match=r"angles file named by the trial file not found.*nope"):
        load_trial(tmp_path / "a.toml")
    (tmp_path / "b.toml").write_text(
        'emg = "emgFilt.sto"\nangles = "ik.sto"\n[rename]\nemg = { EMG1 = "soleus_r" }\n'
    )
    with pytest.raises(DataError, match=r"rename\.emg: no column 'EMG1'"):
        load_trial(tmp_path / "b.toml")


def test_2khz_envelopes_and_1khz_plates_are_read_at_the_angle_frames(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # Envelopes at 2 kHz and forces at 1 kHz are smooth; read at the 100 Hz angle frames they
    # are the analytic signals at those times (linear interpolation of a smooth signal).
    te = np.arange(0, 4.0, 1 / 2000)
    tg = np.arange(0, 4.0, 1 / 1000)
    ta = np.arange(0.5, 3.5, 1 / 100)

    def env(t):
        return 0.3 + 0.25 * np.sin(2 * np.pi * 1.0 * t)

    def force(t):
        return 400 + 300 * np.sin(2 * np.pi * 0.9 * t)

    write_table(tmp_path / "env.sto", Table(te, env(te)[:, None], ("soleus_r",)))
    write_table(tmp_path / "grf.mot", Table(tg, force(tg)[:, None], ("ground_force_r_vy",)))
    write_table(tmp_path / "q.sto", Table(ta, 0.1 * np.sin(ta)[:, None], ("ankle_angle_r",)))
    with caplog.at_level("WARNING"):
        tr = load_trial(
            emg=tmp_path / "env.sto", angles=tmp_path / "q.sto", grf=tmp_path / "grf.mot"
        )
    assert not [r for r in caplog.records if "alias" in r.getMessage()]
    np.testing.assert_array_equal(tr.time, read_table(tmp_path / "q.sto").time)
    np.testing.assert_allclose(tr.emg["soleus_r"], env(tr.time), atol=2e-6)
    np.testing.assert_allclose(tr.grf["ground_force_r_vy"], force(tr.time), atol=5e-3)
    # A force plate ringing at 230 Hz would alias at 100 Hz frames: said, not hidden.
    write_table(
        tmp_path / "grf2.mot",
        Table(tg, (force(tg) + 50 * np.sin(2 * np.pi * 230 * tg))[:, None], ("ground_force_r_vy",)),
    )
    with caplog.at_level("WARNING", logger="nmbc.io.trial"):
        load_trial(emg=tmp_path / "env.sto", angles=tmp_path / "q.sto", grf=tmp_path / "grf2.mot")
    assert any("aliases" in r.getMessage() and "grf2.mot" in r.getMessage() for r in caplog.records)


def test_raw_emg_in_a_trial_is_refused_with_the_command_to_make_envelopes(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    te = np.arange(0, 3.0, 1 / 2000)
    write_table(tmp_path / "raw.sto", Table(te, 1e-4 * rng.normal(size=(te.size, 1)), ("sol",)))
    write_table(
        tmp_path / "q.sto", Table(te[::20], np.zeros((te[::20].size, 1)), ("ankle_angle_r",))
    )
    with pytest.raises(DataError, match=r"looks like raw EMG.*nmbc emg process .*raw\.sto"):
        load_trial(emg=tmp_path / "raw.sto", angles=tmp_path / "q.sto")


def test_opensim45_coordinates_table_makes_a_trial(tmp_path: Path, walk36: Path) -> None:
    # Path-style labels map to coordinate names, speeds are left out, the stale nColumns is a
    # warning; the angles are walk36's (read independently from ik.sto).
    from lab_files import write_lab_trial

    paths = write_lab_trial(tmp_path, walk36, seconds=3.0)
    tr = load_trial(paths["trial"])
    assert "ankle_angle_r" in tr.angles and "knee_angle_r_beta" in tr.angles
    assert not any(n.endswith("_speed") for n in tr.angles.names)
    ik = read_table(walk36 / "ik.sto")
    np.testing.assert_allclose(
        tr.angles["ankle_angle_r"], ik.column("ankle_angle_r")[: tr.n_frames], atol=1e-9
    )
    assert tr.rate == pytest.approx(100.0) and tr.torques is not None
    assert "ankle_angle_r" in tr.torques and "ground_force_r_vy" in tr.grf
