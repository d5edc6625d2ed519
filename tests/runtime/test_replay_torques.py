"""``nmbc replay`` streams the trial's inverse dynamics (id.sto) as a third LSL outlet (issue 21).

Reference: id.sto read here with numpy (labels from its header line), received by a pylsl inlet
in this process."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from .lsl_probe import unique

pytestmark = [pytest.mark.lsl, pytest.mark.usefixtures("lsl_ok")]


def _id_sto(path):
    lines = path.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.strip() == "endheader")
    labels = lines[k + 1].split()
    data = np.loadtxt(lines[k + 2 :])
    return labels[1:], data[:, 0], data[:, 1:]


def test_replay_streams_id_sto_with_its_labels(walk36):
    from nmbc.io.trial import load_trial
    from nmbc.runtime.lsl import pylsl
    from nmbc.runtime.replay import TrialReplayer

    lsl = pylsl()
    tag = unique("tq")
    trial = load_trial(f"{walk36}@0:0.5")
    rep = TrialReplayer(trial, emg_name=f"{tag}-e", angle_name=f"{tag}-a", torque_name=tag,
                        speed=2.0)  # fmt: skip
    rep.open()
    try:
        found = lsl.resolve_byprop("name", tag, 1, 3.0)
        assert found, "torque stream not visible"
        info = found[0]
        assert info.type() == "Torque" and info.nominal_srate() == pytest.approx(200.0)
        inlet = lsl.StreamInlet(info)
        full = inlet.info(timeout=3.0)
        ch = full.desc().child("channels").child("channel")
        labels, units = [], []
        while not ch.empty():
            labels.append(ch.child_value("label"))
            units.append(ch.child_value("unit"))
            ch = ch.next_sibling()
        want_labels, t_ref, values = _id_sto(walk36 / "id.sto")
        assert labels == want_labels
        assert (
            "ankle_angle_r_moment" in labels
            and units[labels.index("ankle_angle_r_moment")] == "N.m"
        )
        assert units[labels.index("pelvis_tx_force")] == "N"
        inlet.open_stream(timeout=3.0)
        rep.start(lead=0.3)
        got, stamps = [], []
        end = time.monotonic() + 5.0
        while sum(len(s) for s in stamps) < trial.n_frames and time.monotonic() < end:
            v, ts = inlet.pull_chunk(timeout=0.2)
            if ts:
                got.append(np.asarray(v))
                stamps.append(np.asarray(ts))
        got_v = np.concatenate(got)
        n = trial.n_frames
        assert got_v.shape == (n, len(want_labels))
        np.testing.assert_allclose(got_v, values[:n], rtol=0, atol=1e-12)
        ts = np.concatenate(stamps)
        np.testing.assert_allclose(np.diff(ts), np.diff(t_ref[:n]) / 2.0, atol=1e-6)
    finally:
        rep.close()


def test_replay_cli_names_the_torque_stream(walk36):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    tag = unique("cli")
    env = {"PYTHONPATH": str(root / "src"), "PATH": "/usr/bin:/bin"}
    res = subprocess.run(
        [sys.executable, "-m", "nmbc.cli.app", "replay", f"{walk36}@0:0.5", "--speed", "4",
         "--emg-name", f"{tag}-e", "--angle-name", f"{tag}-a", "--torque-name", tag, "--json"],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["torque_stream"] == tag and out["frames"] == 50
