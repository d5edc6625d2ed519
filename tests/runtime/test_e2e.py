"""End to end: walk36 replayed over loopback LSL → loop → recording → export, vs offline.

With the model double, the offline twin is ``scipy.signal.lfilter`` on the trial's own arrays:
the online torque must equal it frame for frame (same frames, same dt). With the real model
(wired in ``nmbc.runtime.stages``) the target is 1 N·m RMS after alignment against
``nmbc estimate`` on the same frames, over 20 s of walk36 replayed in real time, with a subject
built from the shared CEINMS-RT files (``NMBC_E2E_SUBJECT`` to use another subject file).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from scipy.signal import lfilter

from nmbc.io.trial import load_trial
from nmbc.runtime.align import align_and_compare

from .doubles import FirstOrderModel, RatioAssistance
from .harness import run_replay

pytestmark = [pytest.mark.lsl, pytest.mark.usefixtures("lsl_ok")]

SECONDS = float(os.environ.get("NMBC_E2E_SECONDS", "4"))

CHANNELS = ("soleus_r", "med_gas_r", "lat_gas_r", "tib_ant_r")
COORDS = ("ankle_angle_r", "knee_angle_r")


def _double():
    return FirstOrderModel(
        CHANNELS,
        COORDS,
        ("ankle_angle_r", "knee_angle_r"),
        weights=np.array([[-300.0, -60.0, -60.0, 50.0], [0.0, 20.0, 20.0, 0.0]]),
        stiffness=np.array([[-10.0, 0.0], [0.0, -2.0]]),
        tau=0.04,
    )


def _offline_double(trial, model) -> np.ndarray:
    dt = 1.0 / trial.rate
    alpha = 1.0 - math.exp(-dt / model.tau)
    u = trial.emg.select(CHANNELS)
    a = lfilter([alpha], [1.0, -(1.0 - alpha)], u, axis=0)
    return a @ model.weights.T + trial.angles.select(COORDS) @ model.stiffness.T


@pytest.mark.slow
def test_walk36_over_lsl_matches_offline_double(walk36, tmp_path):
    trial = load_trial(walk36).window(0, SECONDS)
    model = _double()
    from nmbc.runtime import SafetyConfig

    # a computation test: a watchdog loose enough for a loaded CI machine (see below)
    run = run_replay(
        trial,
        model,
        RatioAssistance(("ankle_angle_r",), 0.3),
        tmp_path,
        safety=SafetyConfig(watchdog_s=0.5),
    )
    rep = run.report
    assert rep.faults == (), [f.detail for f in rep.faults]
    # Every frame of the trial was received and estimated once.
    assert run.replay.frames == trial.n_frames
    assert rep.model_updates == trial.n_frames
    assert all(c["dropped"] == 0 for c in rep.samples.values())
    offline = _offline_double(trial, model)
    t_off = trial.time - trial.time[0]
    np.testing.assert_allclose(run.online_time, t_off, atol=1e-6)
    cmp = align_and_compare(run.online_time, run.online, t_off, offline, max_lag_s=0.05)
    assert rep.stale_emg_frames == 0
    assert cmp.lag_s == pytest.approx(0.0, abs=1e-9)
    # Same frames, same dt, same arithmetic: equal to the 10 significant digits of the export.
    assert cmp.rms < 1e-7 and cmp.max_abs < 1e-7
    # Latency from the sample's time stamp to the command is measured by the benchmark
    # (benchmarks/bench_runtime.py); here only that it is a sane, finite figure on any machine.
    assert 0.0 <= rep.latency.p50 < 0.1


@pytest.mark.slow
def test_real_model_matches_offline_estimate(walk36, walk36_subject, tmp_path, capsys):
    """The issue's target: online = offline ``nmbc estimate`` within 1 N·m RMS over 20 s.

    The subject is CEINMS-RT's calibrated one with its own geometry (built from the shared files
    at test time). The offline reference is the ``nmbc estimate`` command on the same window
    (zero-phase nothing: the envelopes are replayed as they are, frame by frame, in real time).
    """
    from nmbc.cli.app import main
    from nmbc.io.sto import read_table
    from nmbc.runtime import stages

    subject_path = os.environ.get("NMBC_E2E_SUBJECT") or str(walk36_subject)
    seconds = float(os.environ.get("NMBC_E2E_REAL_SECONDS", "20"))
    subject = stages.load_subject(subject_path)
    model = stages.build_model(subject)
    trial = load_trial(walk36).window(0, seconds)
    dofs = tuple(d for d in model.dof_names if d.startswith("ankle_angle"))
    # This test is about the computation (online = offline). The replay runs as a thread of
    # this process at normal priority; on a 2-core CI machine running two test workers a
    # 50 ms scheduling stall of that thread happens now and then and would trip the watchdog
    # (seen in a fresh-clone CI run). The watchdog itself is tested by fault injection.
    from nmbc.runtime import SafetyConfig

    run = run_replay(
        trial, model, RatioAssistance(dofs, 0.0), tmp_path, safety=SafetyConfig(watchdog_s=0.5)
    )
    rep = run.report

    offline_dir = tmp_path / "offline"
    with pytest.raises(SystemExit) as ex:
        main(["estimate", subject_path, f"{walk36}@0:{seconds:g}", "--output", str(offline_dir)])
    assert ex.value.code in (0, None), capsys.readouterr().err
    off = read_table(offline_dir / "torques.sto")
    assert off.n_rows == trial.n_frames
    t_off = off.time - off.time[0]
    cmp = align_and_compare(
        run.online_time, run.online, t_off, off.select(run.dof_names).data, max_lag_s=0.1
    )
    with capsys.disabled():
        print(
            f"\nwalk36 {seconds:g} s online vs offline: {cmp.to_dict()}; latency p50/p99 "
            f"{rep.latency.p50 * 1e3:.2f}/{rep.latency.p99 * 1e3:.2f} ms; missed "
            f"{100 * rep.missed_fraction:.3f} %; model p99 {rep.model.p99 * 1e6:.0f} us"
        )
    assert run.replay.frames == trial.n_frames
    assert rep.model_updates == trial.n_frames  # every frame estimated once
    assert rep.faults == (), [f.detail for f in rep.faults]
    assert rep.stale_emg_frames == 0
    assert cmp.n >= trial.n_frames - 1
    assert cmp.rms <= 1.0
    # The torques are a walking ankle's (plantarflexion peaks of tens of N·m), not all zero.
    assert np.min(run.online[:, run.dof_names.index("ankle_angle_r")]) < -20.0
