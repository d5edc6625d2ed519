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
    with pytest.raises(DataError, match="frames"):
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
