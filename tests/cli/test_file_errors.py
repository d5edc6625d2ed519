"""Files that cannot be read or written give one line and exit 2 (issue 15 #7, #10).

Permission denied, a folder where a file is expected, bytes that are not UTF-8, an output path
that is a file, a path that never ends (a device or pipe), outputs that would overwrite the
input or write through a planted symlink: each is named on one line of stderr, never a
traceback, and checked before the work is done.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run
from nmbc.runtime.recording import RecordingWriter

ROOT = Path(__file__).resolve().parents[2]
NMBC = [sys.executable, "-m", "nmbc.cli.app"]


def _nmbc(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"}
    return subprocess.run([*NMBC, *args], capture_output=True, text=True, timeout=timeout, env=env)


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _recording(path: Path) -> Path:
    with RecordingWriter(path, {"subject": "s", "support_ratio": 0.4}) as w:
        a = w.add_stream("angles", ["ankle_angle_r"], kind="input", nominal_rate=100.0)
        for i in range(20):
            a.append(1.0 + 0.01 * i, 0.0, np.array([0.01 * i]))
    return path


@pytest.mark.parametrize("kind", ["device", "fifo"])
def test_inspect_of_an_endless_file_returns(tmp_path, kind):
    """``nmbc inspect`` of a path that never ends (a link to /dev/zero, a pipe nobody writes)
    never returned; only regular files are read, and only up to a bound."""
    p = tmp_path / "endless.sto"
    if kind == "device":
        p.symlink_to("/dev/zero")
    else:
        os.mkfifo(p)
    res = _nmbc("inspect", str(p), timeout=30)
    assert res.returncode == 2, res.stderr
    line = _one_line(res.stderr)
    assert str(p) in line and "not a regular file" in line


def test_output_on_a_read_only_file_system_is_one_line(tmp_path):
    """An OS error (here: creating a folder under /sys, refused even to root) gave a
    traceback and exit 1."""
    rec = _recording(tmp_path / "rec")
    res = _nmbc("recording", "export", str(rec), "--output", "/sys/nmbc-test-output")
    assert res.returncode == 2, res.stderr
    line = _one_line(res.stderr)
    assert "/sys/nmbc-test-output" in line


def test_permission_denied_is_one_line(tmp_path, capsys, monkeypatch):
    """Permission denied while reading (simulated: the tests run as root, who may read
    anything) gives the file and the reason, exit 2."""
    import pathlib

    p = tmp_path / "t.sto"
    p.write_text("endheader\ntime\ta\n0\t1\n1\t2\n")
    real_open = pathlib.Path.open

    def denied(self, *a, **kw):
        if str(self) == str(p):
            raise PermissionError(13, "Permission denied", str(self))
        return real_open(self, *a, **kw)

    monkeypatch.setattr(pathlib.Path, "open", denied)
    code, _, err = run(capsys, "inspect", str(p))
    assert code == 2, err
    line = _one_line(err)
    assert str(p) in line and "permission denied" in line.lower()


def test_a_folder_where_the_safety_file_is_expected(tmp_path, capsys):
    subj = tmp_path / "s.toml"
    subj.write_text("")
    (tmp_path / "safety.toml").mkdir()
    code, _, err = run(
        capsys, "run", str(subj), "--emg-stream", "x", "--angle-stream", "y",
        "--safety", str(tmp_path / "safety.toml"),
    )  # fmt: skip
    assert code == 2, err
    assert "is a directory" in _one_line(err)


def test_a_safety_file_that_is_not_utf8(tmp_path, capsys):
    subj = tmp_path / "s.toml"
    subj.write_text("")
    bad = tmp_path / "safety.toml"
    bad.write_bytes(b"limit_nm = 10 # \xe9t\xe9\n")  # Latin-1
    code, _, err = run(
        capsys, "run", str(subj), "--emg-stream", "x", "--angle-stream", "y",
        "--safety", str(bad),
    )  # fmt: skip
    assert code == 2, err
    line = _one_line(err)
    assert str(bad) in line and "not a UTF-8 text file" in line


def test_a_session_file_that_is_not_utf8(tmp_path, capsys):
    rec = _recording(tmp_path / "rec")
    (rec / "session.json").write_bytes(b'{"subject": "J\xfcrgen", "support_ratio": 0.4}')
    for args in (["recording", "info", str(rec)], ["recording", "export", str(rec), "-o", "x"]):
        code, _, err = run(capsys, *args)
        assert code == 2, err
        assert "session.json: not a UTF-8 text file" in _one_line(err)


def test_output_paths_that_are_files_are_refused_before_the_work(tmp_path, capsys):
    rec = _recording(tmp_path / "rec")
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    code, _, err = run(capsys, "recording", "export", str(rec), "--output", str(a_file))
    assert code == 2, err
    assert "is a file, not a folder" in _one_line(err)
    subj = tmp_path / "s.toml"
    subj.write_text("")
    # --record FILE is refused before the model is built (here: before the subject is read)
    code, _, err = run(
        capsys, "run", str(subj), "--emg-stream", "x", "--angle-stream", "y",
        "--record", str(a_file),
    )  # fmt: skip
    assert code == 2, err
    assert "a recording is a folder" in _one_line(err)
    # --record DIR with an events.jsonl in it: no appending to it
    old = tmp_path / "old"
    old.mkdir()
    (old / "events.jsonl").write_text('{"event": "start"}\n')
    code, _, err = run(
        capsys, "run", str(subj), "--emg-stream", "x", "--angle-stream", "y",
        "--record", str(old),
    )  # fmt: skip
    assert code == 2, err
    assert "already holds a recording" in _one_line(err)


# ----------------------------------------------------------------------------- calibrate -o
GEOMETRY = ROOT / "src" / "nmbc" / "data" / "geometry" / "gait2392_ceinms11_r.json"


@pytest.fixture
def subject_and_trial(lowerlimb, tmp_path):
    from nmbc.model.ceinms import import_ceinms_subject
    from nmbc.model.subject import save_subject

    out = tmp_path / "subject.toml"
    s = import_ceinms_subject(
        lowerlimb / "model" / "subjectUncalibrated_ceinms.xml", GEOMETRY, out, mode="nmbc"
    )
    save_subject(s, out)
    return out, f"{lowerlimb / 'walk36'}@10:12"


@pytest.fixture
def no_fit(monkeypatch):
    """Calibration that must not start: the output checks come first."""
    from nmbc.calibration import calibrator

    def fit(self, *a, **kw):
        raise AssertionError("the calibration started before the output was checked")

    monkeypatch.setattr(calibrator.Calibrator, "fit", fit)


@pytest.mark.usefixtures("no_fit")
def test_calibrate_refuses_to_overwrite_its_input(subject_and_trial, tmp_path, capsys):
    """Issue 15 #10: ``calibrate S -o S`` overwrote the subject it calibrated (also through a
    symlink to it)."""
    subject, trial = subject_and_trial
    before = subject.read_bytes()
    link = tmp_path / "link.toml"
    link.symlink_to(subject)
    for out in (subject, link, tmp_path / "." / "subject.toml"):
        code, _, err = run(capsys, "calibrate", str(subject), trial, "-o", str(out))
        assert code == 2, err
        assert "is the input subject" in _one_line(err)
    assert subject.read_bytes() == before


@pytest.mark.usefixtures("no_fit")
def test_calibrate_checks_its_output_before_calibrating(subject_and_trial, tmp_path, capsys):
    """Issue 15 #7: ``calibrate -o DIR`` failed after calibrating, losing the result."""
    subject, trial = subject_and_trial
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    for out, why in (
        (tmp_path, "is a folder, not a file"),
        (a_file / "cal.toml", "is a file, not a folder"),
    ):
        code, _, err = run(capsys, "calibrate", str(subject), trial, "-o", str(out))
        assert code == 2, err
        assert why in _one_line(err)


def test_calibrate_replaces_a_planted_symlink(subject_and_trial, tmp_path, capsys):
    """Issue 15 #10: the output followed a symlink planted at its name and overwrote the file
    it points to; the link is replaced by the calibrated subject."""
    from nmbc.model.subject import load_subject

    subject, trial = subject_and_trial
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    out = tmp_path / "out" / "cal.toml"
    out.parent.mkdir()
    out.symlink_to(victim)
    code, _, err = run(
        capsys, "calibrate", str(subject), trial, "-o", str(out), "--dofs", "ankle_angle_r",
        "--max-evaluations", "20", "--quiet", "--json",
    )  # fmt: skip
    assert code == 0, err
    assert victim.read_text() == "precious\n"
    assert not out.is_symlink()
    assert load_subject(out).muscle_names == load_subject(subject).muscle_names


def test_inspect_of_a_one_row_table(tmp_path, capsys):
    """A table of one row has no rate; ``inspect`` printed a TypeError traceback."""
    p = tmp_path / "one.sto"
    p.write_text("endheader\ntime\ta\n0\t1\n")
    code, out, err = run(capsys, "inspect", str(p))
    assert code == 0, err
    assert "1 rows" in out and "no rate" in out
