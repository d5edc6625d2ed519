"""``nmbc batch`` on a real LocalCluster: every row written, a missing file reported in its
own row, a worker killed mid-row (the row runs again elsewhere and says so), reruns skip.

References: the rows' scores equal the same evaluation run here in-process; the calibrated
subject of a row loads; the kill is a real SIGKILL of the worker process running the row."""

from __future__ import annotations

import csv
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from cli_runner import run
from shared_data import LOWERLIMB, ROOT, need

GEOMETRY = ROOT / "src" / "nmbc" / "data" / "geometry" / "gait2392_ceinms11_r.json"


@pytest.fixture(scope="module")
def cohort(tmp_path_factory) -> Path:
    """A manifest over the shared recordings: an ankle subject (stiff tendon), short windows."""
    from nmbc.calibration import restrict_subject
    from nmbc.model.ceinms import import_ceinms_subject
    from nmbc.model.subject import Subject, save_subject

    low = need(LOWERLIMB)
    folder = tmp_path_factory.mktemp("cohort")
    s = import_ceinms_subject(low / "model" / "subjectUncalibrated_ceinms.xml", GEOMETRY,
                              folder / "p01.toml", mode="nmbc", tendon="stiff")  # fmt: skip
    raw = s.data.model_dump(exclude_none=True)
    for m in raw["muscles"].values():
        m["shape_factor"] = -1.0
    s = restrict_subject(Subject.from_dict(raw, folder / "p01.toml"), ["ankle_angle_r"])
    save_subject(s, folder / "p01.toml")
    (folder / "data").symlink_to(low)  # trials named relative to the manifest
    rows = [
        ("p01.toml", "data/walk36@10:16", "evaluate", "", ""),
        ("p01.toml", "data/walk36@10:20", "calibrate", "ankle_angle_r", "4000"),  # the long row
        ("p01.toml", "data/walk36@10:13", "estimate", "", ""),
        ("p02.toml", "data/walk36", "evaluate", "", ""),  # no such subject file
        ("p01.toml", "data/walk36@10:13 -> data/walk36@13:16", "validate", "ankle_angle_r", "150"),
        ("p01.toml", "data/walk45@10:14;data/walk36@20:23", "calibrate", "ankle_angle_r", "300"),
    ]
    with (folder / "cohort.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["subject", "trial", "task", "dofs", "max_evaluations"])
        w.writerows(rows)
    return folder / "cohort.csv"


def _summary(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_a_batch_survives_a_killed_worker_and_reruns_skip(dask_client, cohort, tmp_path,
                                                          capsys) -> None:  # fmt: skip
    from nmbc.batch import run_batch

    out = tmp_path / "out"
    box: dict = {}
    t = threading.Thread(
        target=lambda: box.update(report=run_batch(cohort, out, client=dask_client)),
        daemon=True,
    )
    t.start()
    killed = None
    deadline = time.monotonic() + 240
    while killed is None and time.monotonic() < deadline and t.is_alive():
        for worker, keys in dask_client.processing().items():
            if any(str(k).startswith("nmbc-row_2-") for k in keys):
                time.sleep(1.0)  # well inside the row (it runs for several seconds)
                pid = dask_client.run(os.getpid, workers=[worker])[worker]
                os.kill(pid, signal.SIGKILL)
                killed = worker
                break
        time.sleep(0.1)
    t.join(timeout=600)
    assert killed is not None, "the long row was never seen running"
    report = box["report"]
    rows = _summary(report.summary)
    assert [int(r["row"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    status = {int(r["row"]): r for r in rows}
    assert [status[k]["status"] for k in (1, 2, 3, 5, 6)] == ["ok"] * 5
    assert status[2]["retried"] == "yes" and status[1]["retried"] == ""
    assert status[4]["status"] == "error"
    assert "row 4 (line 5): column 'subject': file not found" in status[4]["error"]
    assert report.exit_code == 2
    # Each row's outputs: compare with the same work done here.
    from nmbc.io.trial import load_trial
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.metrics import r_squared
    from nmbc.model.subject import load_subject

    base = cohort.parent
    ev = json.loads((Path(status[1]["output"]) / "evaluate.json").read_text())
    tr = load_trial(f"{base / 'data/walk36'}@10:16")
    est = EmgDrivenModel(load_subject(base / "p01.toml")).estimate(tr)
    want = r_squared(est.torques["ankle_angle_r"], tr.torques["ankle_angle_r"])
    assert ev["dofs"]["ankle_angle_r"]["r2"] == pytest.approx(want, abs=1e-12)
    cal = load_subject(Path(status[2]["output"]) / "calibrated.toml")
    assert cal.data.emg.floor_rise == 0.005  # the nmbc preset ran
    assert (Path(status[3]["output"]) / "torques.sto").is_file()
    assert (Path(status[5]["output"]) / "validate.json").is_file()
    done = json.loads((Path(status[2]["output"]) / "result.json").read_text())
    assert done["status"] == "ok" and done["retried"] is True
    # Again: the rows done are skipped (no cluster is even started), the bad row again.
    code, stdout, stderr = run(capsys, "batch", str(cohort), "--output", str(out), "--quiet")
    assert code == 2
    assert "row 4 (line 5): column 'subject': file not found" in stderr
    assert "5 skipped" in stdout and "nothing to run" in stdout
    again = _summary(out / "summary.csv")
    assert [r["status"] for r in again] == ["skipped"] * 3 + ["error"] + ["skipped"] * 2


def test_a_manifest_without_the_columns_is_refused(tmp_path, capsys) -> None:
    p = tmp_path / "m.csv"
    p.write_text("subject,trials\nx.toml,walk36\n")
    code, _, err = run(capsys, "batch", str(p), "--output", str(tmp_path / "o"))
    assert code == 2
    assert "line 1: the manifest needs the columns subject,trial,task; missing trial, task" in err


def test_rows_with_bad_tasks_or_trials_are_reported_per_row(tmp_path, capsys) -> None:
    (tmp_path / "s.toml").write_text("")
    p = tmp_path / "m.csv"
    p.write_text("subject,trial,task\ns.toml,nowhere,evaluate\ns.toml,nowhere,dance\n")
    code, _, err = run(capsys, "batch", str(p), "--output", str(tmp_path / "o"), "--quiet")
    assert code == 2
    assert "row 1 (line 2): column 'trial': not found:" in err
    assert "row 2 (line 3): column 'task': 'dance' is not one of calibrate" in err
    rows = _summary(tmp_path / "o" / "summary.csv")
    assert [r["status"] for r in rows] == ["error", "error"]
