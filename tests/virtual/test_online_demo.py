"""``nmbc demo --quick --online-calibration`` end to end (issue 21): the virtual person walks
transparent, is calibrated online from the session's streams, the accepted subject is swapped in,
then assisted.

References, none of them the demo's own summary figures: the person's true parameters (the
virtual person rebuilt here from its seed), the estimate the true parameters give from the same
EMG (the loop's oracle, R²), the 1 kHz command written to the recording (``command.sto``) against
the candidates' decision times, and the limits of the control configuration."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("control")
pytest.importorskip("distributed", reason="the 'distributed' extra")


@pytest.fixture(scope="module")
def online_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("online-demo")
    env = dict(os.environ, NMBC_SHARED=str(out / "no-shared-data"))  # the demo needs none
    proc = subprocess.run(
        [sys.executable, "-m", "nmbc.cli.app", "demo", "--quick", "--online-calibration",
         "--output", str(out)],
        capture_output=True, text=True, env=env, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc, out


@pytest.mark.slow
def test_online_demo_transparent_then_calibrated_then_assisted(online_demo) -> None:
    from nmbc.control import AssistanceParams, load_control_config
    from nmbc.io.sto import read_table
    from nmbc.model.subject import load_subject
    from nmbc.virtual.person import generic_subject, make_person

    proc, out = online_demo
    summary = json.loads((out / "online_summary.json").read_text())
    (s,) = summary["subjects"]
    assert "first candidate accepted at" in proc.stdout
    # A candidate was accepted and swapped in (the swap at the frame after the decision).
    accepted = [c for c in s["candidates"] if c["accepted"]]
    assert accepted and s["swaps_s"]
    first = min(c["decided_at_s"] for c in accepted)
    assert s["first_accepted_s"] == pytest.approx(first)
    assert first <= s["swaps_s"][0] <= first + 0.05
    assert all(v >= 0.85 for v in accepted[0]["r2_candidate"].values())  # auto-assist's bar
    # The command, every 1 kHz tick: exactly 0 until the first candidate was accepted, never
    # past the limit, never faster than the rate limit (swaps included), and assisting after.
    cmd = read_table(out / "recordings" / "subject1-online" / "command.sto")
    t, c = np.asarray(cmd.time), np.asarray(cmd.data)
    params = AssistanceParams.from_config(load_control_config())
    assert np.all(c[t <= first] == 0.0)
    assert np.all(np.abs(c) <= params.limit)
    # (the .sto file keeps 8 decimals: a step of exactly the rate limit reads back ± 1e-8)
    assert np.abs(np.diff(c, axis=0)).max() <= params.rate_limit * params.dt + 1e-7
    assert np.abs(c[t > s["assistance_allowed_s"] + 1.0]).max() > 5.0
    # The online subject against the person's truth: strength errors recomputed from the
    # subject file; its estimate after the swaps within 0.03 of R² of the true parameters'.
    person = make_person(1, generic_subject(), summary["seed"])
    truth = person.true_subject.params()
    online = load_subject(out / "subjects" / "subject1_online.toml").params()
    assert online.names == truth.names
    for i, name in enumerate(truth.names):
        want = 100.0 * (online.strength[i] / truth.strength[i] - 1.0)
        assert s["strength_error_percent"][name] == pytest.approx(want, abs=1e-9)
    assert np.any(online.strength != generic_subject().params().strength)  # it was fitted
    for got, best in zip(s["r2_after"], s["r2_true_parameters_after"], strict=True):
        assert got >= best - 0.03, (s["r2_after"], s["r2_true_parameters_after"])
