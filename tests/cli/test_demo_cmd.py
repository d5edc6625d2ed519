"""``nmbc demo --quick`` end to end: a report, Table 1, and the claims of the summary.

The demo runs without the shared data (it ships what it needs). The claims checked here are
the issue's: calibration on level walking predicts the unseen slopes (median R² ≥ 0.95 against
the hidden true torque, non-assisted, and within 0.02 of what the true parameters give from the
same EMG), the command never exceeds its limit, every signal is finite.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("control")
pytest.importorskip("matplotlib")
pytest.importorskip("statsmodels")


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory) -> tuple[subprocess.CompletedProcess[str], Path]:
    out = tmp_path_factory.mktemp("demo")
    env = dict(os.environ, NMBC_SHARED=str(out / "no-shared-data"))  # the demo needs none
    proc = subprocess.run(
        [sys.executable, "-m", "nmbc.cli.app", "demo", "--quick", "--output", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    return proc, out


def test_quick_demo_writes_the_report(quick_demo):
    proc, out = quick_demo
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = out / "report" / "report.html"
    assert report.exists()
    assert str(report) in proc.stdout.replace("\n", "")
    html = report.read_text()
    assert "This is a simulation" in html and "hypothesis, not evidence" in html
    for fig in ("fig3_gait_cycle.png", "fig5_torque_bars.png", "fig8_emg_bars.png"):
        assert (out / "report" / fig).stat().st_size > 1000
    with open(out / "report" / "table1.csv") as f:
        rows = list(csv.DictReader(f))
    names = {r["row"] for r in rows}
    assert {"Soleus", "Biological torque"} <= names
    assert len([k for k in rows[0] if k.endswith("%")]) == 6  # six conditions


def test_quick_demo_claims(quick_demo):
    proc, out = quick_demo
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    (subject,) = summary["subjects"]
    level = {"0.5 m/s 0 %", "0.7 m/s 0 %"}
    r2, best = subject["r2"]["non-assisted"], subject["r2_true_parameters"]["non-assisted"]
    unseen = [label for label in r2 if label not in level]
    assert len(unseen) == 4  # the four sloped conditions
    values = [v for label in unseen for v in r2[label]]
    assert float(np.median(values)) >= 0.95
    # against the reference of a perfect parameter recovery (the true parameters, same EMG):
    # calibration on level walking costs at most 0.02 of R² on any unseen slope and leg
    for label in unseen:
        for got, ceiling in zip(r2[label], best[label], strict=True):
            assert got >= ceiling - 0.02, (label, got, ceiling)
    assert subject["max_abs_command_nm"] <= subject["command_limit_nm"]
    assert subject["finite"]
    # assistance lowered the true biological torque and the drive in every condition
    for change in subject["truth_changes"].values():
        assert change["peak_true_torque_change_percent"] < -5
        assert change["soleus_drive_change_percent"] < -5
    # the calibrated subject is a valid subject file that loads on its own
    from nmbc.model.subject import load_subject

    cal = load_subject(out / "subjects" / "subject1_calibrated.toml")
    assert cal.geometry_path.exists()


def test_quick_and_full_protocol_exclude_each_other(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "nmbc.cli.app", "demo", "--quick", "--full-protocol",
         "--output", str(tmp_path)],
        capture_output=True,
        text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "--quick and --full-protocol" in proc.stderr
    assert not (tmp_path / "summary.json").exists()


def test_online_calibration_and_full_protocol_exclude_each_other(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "nmbc.cli.app", "demo", "--online-calibration", "--full-protocol",
         "--output", str(tmp_path)],
        capture_output=True,
        text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "--online-calibration and --full-protocol" in proc.stderr
    assert not (tmp_path / "online_summary.json").exists()
