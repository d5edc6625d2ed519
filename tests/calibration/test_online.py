"""Online calibration (issue 21): nmbc.calibration.online.OnlineCalibrator.

References: the gait cycles of the trial read from its files (not from the calibrator's ring);
R² recomputed from the files; an offline ``Calibrator.fit`` on the same frames with the same
budget (the slow target test)."""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np
import pytest
from calibration_fixtures import GEOMETRY, ankle_subject
from online_stream import names, stream, to_trial_time

from nmbc.calibration import online
from nmbc.calibration.online import OnlineCalibrator, OnlineSettings
from nmbc.errors import ConfigError, DataError, NotCalibratedError
from shared_data import LOWERLIMB, need

DOF = "ankle_angle_r"


def _trial(spec: str):
    from nmbc.io.trial import load_trial

    return load_trial(f"{need(LOWERLIMB) / spec}")


@pytest.fixture(scope="module")
def start_subject(tmp_path_factory):
    return ankle_subject(tmp_path_factory.mktemp("online"), "elastic")


@pytest.fixture(scope="module")
def ceinms_subject(tmp_path_factory):
    """CEINMS-RT's own calibrated subject of this person, right ankle (a good model)."""
    from nmbc.calibration import restrict_subject
    from nmbc.model.ceinms import import_ceinms_subject

    s = import_ceinms_subject(
        need(LOWERLIMB) / "model" / "subjectCalibrated_ceinms.xml", GEOMETRY,
        tmp_path_factory.mktemp("ceinms") / "ceinms.toml", tendon="elastic", mode="nmbc",
    )  # fmt: skip
    return restrict_subject(s, [DOF])


def test_settings_and_names_are_checked(start_subject) -> None:
    with pytest.raises(ConfigError, match="calibration_window"):
        OnlineSettings(calibration_window=0).validate()
    with pytest.raises(ConfigError, match="calibration_budget"):
        OnlineSettings(calibration_budget=0).validate()
    tr = _trial("walk36@0:1")
    n = names(tr)
    with pytest.raises(NotCalibratedError):
        OnlineCalibrator(start_subject, **n).push(0.0, tr.emg.values[0], tr.angles.values[0])
    from nmbc.calibration import CalibrationSettings

    cal = OnlineSettings(calibration=CalibrationSettings(dofs=[DOF]))
    bad = dict(n, torque_names=("knee_angle_r_moment", "hip_flexion_r_moment"))
    with pytest.raises(ConfigError, match="fitted DOF 'ankle_angle_r'"):
        OnlineCalibrator(start_subject, settings=cal, client=object(), **bad).start()
    no_emg = dict(n, emg_names=tuple(c for c in n["emg_names"] if c != "soleus_r"))
    with pytest.raises(ConfigError, match="channel 'soleus_r'"):
        OnlineCalibrator(start_subject, settings=cal, client=object(), **no_emg).start()


def test_frames_torque_silence_and_cycles(start_subject) -> None:
    """Cycles counted from the ring equal the cycles of the file; a torque frame without the
    fitted DOF is an error naming it; a silent torque stream pauses, and torque resumes it."""
    from nmbc.analysis.gait import cycles_from_events, knee_events

    tr = _trial("walk36@0:14")
    s = OnlineSettings(min_cycles=10_000, calibration_window=12.0, torque_timeout=0.5)
    cal = OnlineCalibrator(start_subject, settings=s, client=object(), **names(tr)).start()
    with pytest.raises(DataError, match="fitted DOF 'ankle_angle_r'"):
        cal.push(0.0, tr.emg.values[0], tr.angles.values[0], {"knee_angle_r_moment": 3.0})
    with pytest.raises(DataError, match="expected 9 EMG"):
        cal.push(0.0, tr.emg.values[0][:3], tr.angles.values[0], None)
    # Transparent mode runs the starting subject with calibration's model settings.
    assert cal.start_subject_.data.model.activation == "recursive"
    assert cal.start_subject_.data.emg.floor_rise == pytest.approx(0.005)
    assert cal.status().state == "collecting" or not math.isfinite(cal.status().stream_time)
    stream(cal, [tr], wait=False, torque=lambda t: not (9.0 <= t < 11.5))
    st = cal.status()
    assert not st.paused and st.state == "collecting", st  # torque came back at 11.5 s
    t = tr.time - tr.time[0]
    keep = t >= t[-1] - 12.0
    ref = cycles_from_events(knee_events(t[keep], tr.angles["knee_angle_r"][keep], side="r"))
    assert st.cycles == int(np.count_nonzero(ref.starts + t[keep][0] >= t[-1] - 12.0)) > 5
    assert st.frames == tr.n_frames
    # Now the torque stream goes silent for good.
    for k in range(1, 101):
        cal.push(t[-1] + 0.01 * k, tr.emg.values[-1], tr.angles.values[-1], None)
    cal.poll()
    st = cal.status()
    assert st.paused and st.state == "paused" and "torque stream silent for 1.0 s" in st.reason
    assert DOF in st.reason
    cal.close()
    assert cal.status().state == "stopped"


@pytest.fixture(scope="module")
def inproc_client():
    """A real Dask cluster in this process (one worker thread): the monkeypatched fit below
    runs there."""
    distributed = pytest.importorskip("distributed", reason="the 'distributed' extra")
    cluster = distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0",
        silence_logs=logging.ERROR,
    )  # fmt: skip
    with cluster, distributed.Client(cluster, set_as_default=False) as client:
        yield client


def _halved(subject):
    """``subject`` with every strength halved: half the torque."""
    from nmbc.model.subject import Subject

    raw = subject.data.model_dump(exclude_none=True)
    for m in raw["muscles"].values():
        m["strength"] = 0.5 * m.get("strength", 1.0)
    return Subject.from_dict(raw, subject.path)


@pytest.mark.parametrize("case", ["bad candidate", "good candidate"])
def test_validation_rejects_a_worse_candidate(
    case, start_subject, ceinms_subject, inproc_client, monkeypatch
) -> None:
    """A candidate that halves the torque is scored below the current subject on the held-out
    cycles and never handed to the loop; a better one is accepted once."""
    if case == "bad candidate":
        current, candidate = ceinms_subject, _halved(ceinms_subject)
    else:
        current, candidate = start_subject, ceinms_subject

    def fake_fit(settings, geometry, subject, trial):
        return {"subject": candidate, "evaluations": 0, "objective": math.nan}

    monkeypatch.setattr(online, "_fit_candidate", fake_fit)
    tr = _trial("walk36@0:14")
    s = OnlineSettings(min_cycles=4, holdout_cycles=3, calibration_window=10.0,
                       recalibrate_after=1e3)  # fmt: skip
    cal = OnlineCalibrator(current, settings=s, client=inproc_client, **names(tr)).start()
    stream(cal, [tr])
    rec = cal.history_[0]
    assert len(cal.history_) == 1 and rec.holdout_window is not None, rec
    # The held-out cycles start after the fit window.
    assert rec.holdout_window[0] >= rec.fit_window[1]
    # R² recomputed from the files over the same frames.
    from nmbc.calibration.validation import rule_scores
    from nmbc.model.emgdriven import EmgDrivenModel

    h0, h1 = rec.holdout_window
    lead = _trial(f"walk36@{h0 - online.VALIDATION_LEAD_S - 1e-6:.6f}:{h1 + 1e-6:.6f}")
    first = int(np.searchsorted(lead.time - lead.time[0], online.VALIDATION_LEAD_S - 1e-9))
    running = cal.start_subject_  # the current subject, with calibration's model settings
    for subj, got in ((candidate, rec.r2_candidate), (running, rec.r2_current)):
        est = EmgDrivenModel(subj).estimate(lead).torques[DOF][first:]
        held = _trial(f"walk36@{h0 - 1e-6:.6f}:{h1 + 1e-6:.6f}")
        want = rule_scores(held, {DOF: est})[DOF]["r2"]
        assert got[DOF] == pytest.approx(want, abs=1e-9)
    st = cal.status()
    if case == "bad candidate":
        assert rec.accepted is False and rec.r2_candidate[DOF] < rec.r2_current[DOF] - 0.05
        assert cal.take_accepted() is None and cal.subject_ is running
        assert (st.accepted, st.rejected) == (0, 1) and not st.may_assist
    else:
        assert rec.accepted is True and rec.r2_candidate[DOF] > rec.r2_current[DOF]
        # (The value came back from the worker: an equal subject, not the same object.)
        assert cal.take_accepted().data == candidate.data and cal.take_accepted() is None
        assert cal.subject_.data == candidate.data and (st.accepted, st.rejected) == (1, 0)
        assert not st.may_assist  # no operator confirmation, no auto-assist
        cal.confirm()
        assert cal.status().may_assist
    assert st.last_heldout_r2 == rec.r2_candidate
    cal.close()


@pytest.mark.slow
def test_online_matches_offline_calibration_on_the_same_frames(start_subject) -> None:
    """Target (issue 21): walk36 then walk45 streamed (60 s), calibrated online on a real Dask
    LocalCluster; on the last 20 s of each trial (never streamed) the online subject's R² is
    within 0.03 of (or above) an offline calibration on the same frames with the same budget."""
    pytest.importorskip("distributed", reason="the 'distributed' extra")
    from nmbc.calibration import CalibrationSettings, Calibrator
    from nmbc.calibration.calibrator import with_budget

    budget = 1500
    base = CalibrationSettings(dofs=[DOF])
    trials = [_trial("walk36@0:30"), _trial("walk45@0:30")]
    s = OnlineSettings(calibration=base, calibration_budget=budget, workers=1)
    with OnlineCalibrator(start_subject, settings=s, **names(trials[0])).start() as cal:
        stream(cal, trials)
        accepted = [r for r in cal.history_ if r.accepted]
        assert accepted, [r.summary() for r in cal.history_]
        last = accepted[-1]
        online_subject = cal.subject_
        transparent = cal.start_subject_
    assert online_subject is last.subject
    _check_swap_on_real_frames(transparent, online_subject, cal.history_size(0.01))
    # The same frames, as trial windows, offline.
    specs = _windows(last.fit_window, trials)
    offline = Calibrator(with_budget(base, budget)).fit(start_subject, specs).subject
    for spec in ("walk36@40.96:", "walk45@39.03:"):
        test = _trial(spec)
        r2 = {}
        for label, subj in (("online", online_subject), ("offline", offline)):
            from nmbc.calibration.validation import rule_scores
            from nmbc.model.emgdriven import EmgDrivenModel

            est = EmgDrivenModel(subj).estimate(test).torques[DOF]
            r2[label] = rule_scores(test, {DOF: est})[DOF]["r2"]
        print(spec, r2, [r.summary() for r in cal.history_])
        assert r2["online"] >= r2["offline"] - 0.03, (spec, r2)


def test_a_calibrated_subject_swaps_into_the_transparent_stepper(start_subject) -> None:
    """What calibration returns (a small budget here) swaps into a stepper of the subject
    transparent mode runs (``start_subject_``: same options)."""
    from nmbc.calibration import CalibrationSettings, Calibrator
    from nmbc.calibration.calibrator import with_budget

    cal = Calibrator(with_budget(CalibrationSettings(dofs=[DOF]), 60))
    transparent = cal.model_subject(start_subject)
    calibrated = cal.fit(transparent, [_trial("walk36@0:3")]).subject
    assert calibrated.data.muscles != transparent.data.muscles
    from nmbc.calibration.online import OnlineCalibrator, OnlineSettings

    oc = OnlineCalibrator(start_subject, settings=OnlineSettings(calibration=cal.settings),
                          client=object(), **names(_trial("walk36@0:1"))).start()  # fmt: skip
    assert oc.max_delay_ == pytest.approx(0.12)  # the nmbc preset's bound on the delay
    _check_swap_on_real_frames(transparent, calibrated, oc.history_size(0.01))


def _check_swap_on_real_frames(transparent, calibrated, history: int) -> None:
    """The accepted subject swaps into a stepper of the transparent-mode subject mid-walk:
    finite throughout; exactly the state-carry rule (a calibrated-subject stepper reset to the
    old history and floor with zero muscle state); and converging to the calibrated subject's
    stepper fed everything (how fast depends on the calibrated recursion: 1e-3 of the peak
    torque 1 s later is asserted, the figures are in docs/online-calibration.md)."""
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.stepper import ModelState, ModelStepper

    tr = _trial("walk36@40:46")
    a, b = EmgDrivenModel(transparent), EmgDrivenModel(calibrated)
    st = ModelStepper(a, min_dt=0.01, history_size=history)
    ref = ModelStepper(b, min_dt=0.01, history_size=history)
    rule = ModelStepper(b, min_dt=0.01, history_size=history)
    q = tr.angles.select(st.coordinate_names)
    emg = tr.emg.select(st.channel_names)
    out, want, carried = [], [], []
    for i in range(tr.n_frames):
        if i == 250:
            old = st.state
            ring = old.ring.copy()
            ring[0] = 0
            rule.reset(ModelState(old.time, np.zeros_like(old.muscles), ring, old.history_u,
                                  old.history_t, np.zeros_like(old.trace_t),
                                  np.zeros_like(old.trace_l), old.emg_floor))  # fmt: skip
            st.swap_subject(b)
        out.append(st.step(emg[i], q[i], 0.01))
        want.append(ref.step(emg[i], q[i], 0.01))
        if i >= 250:
            carried.append(rule.step(emg[i], q[i], 0.01))
    out, want = np.array(out), np.array(want)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[250:], np.array(carried), rtol=1e-12, atol=1e-12)
    peak = np.abs(want).max()
    gap = np.abs(out - want).max(axis=1)
    print(
        f"swap on walk36: |Δτ| vs history-fed stepper at the swap {gap[250] / peak:.2e}, "
        f"0.5 s {gap[300:].max() / peak:.2e}, 1 s {gap[350:].max() / peak:.2e} of the peak"
    )
    assert gap[350:].max() < 1e-3 * peak


def _windows(window: tuple[float, float], trials) -> list[str]:
    """Stream-time window → ``walkNN@START:END`` specs of the trials it covers."""
    k0, a = to_trial_time(window[0], trials)
    k1, b = to_trial_time(window[1], trials)
    names_ = ["walk36", "walk45"]
    out = []
    for k in range(k0, k1 + 1):
        lo = a if k == k0 else 0.0
        hi = b if k == k1 else float(trials[k].time[-1] - trials[k].time[0])
        out.append(f"{LOWERLIMB / names_[k]}@{lo:.4f}:{hi + 1e-4:.4f}")
    return out


def test_replace_keeps_records_frozen() -> None:
    rec = online.CandidateRecord(0, (0.0, 1.0))
    assert replace(rec, accepted=True).accepted and rec.accepted is None


def test_background_thread_with_a_pusher_thread(start_subject, ceinms_subject, inproc_client,
                                                monkeypatch) -> None:  # fmt: skip
    """The calibrator's own thread does the bookkeeping while another thread pushes frames
    (paced at 2 ms of wall time per 10 ms frame): the candidate is fitted, validated on later
    cycles and accepted without the pusher doing anything but push."""
    import threading
    import time

    monkeypatch.setattr(online, "_fit_candidate", lambda *a: {
        "subject": ceinms_subject, "evaluations": 0, "objective": math.nan})  # fmt: skip
    tr = _trial("walk36@0:14")
    s = OnlineSettings(min_cycles=4, calibration_window=10.0, recalibrate_after=1e3,
                       poll_interval=0.02)  # fmt: skip
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.stepper import ModelStepper

    # (The running model has the candidate's options, as the transparent subject has.)
    running = ModelStepper(EmgDrivenModel(_halved(ceinms_subject)), min_dt=0.01,
                           history_size=20)  # fmt: skip
    plans = []

    def prepare(subject):  # in the bookkeeping thread: the allocation and packing
        plans.append(running.prepare_swap(EmgDrivenModel(subject)))
        return plans[-1]

    cal = OnlineCalibrator(start_subject, settings=s, client=inproc_client, prepare=prepare,
                           **names(tr))  # fmt: skip
    cal.start(background=True)

    def pusher() -> None:
        for i in range(tr.n_frames):
            cal.push(float(tr.time[i]), tr.emg.values[i], tr.angles.values[i],
                     tr.torques.values[i], tr.grf.values[i])  # fmt: skip
            time.sleep(0.002)

    th = threading.Thread(target=pusher)
    th.start()
    th.join()
    end = time.monotonic() + 60.0
    while cal.status().accepted == 0 and time.monotonic() < end:
        time.sleep(0.05)
    st = cal.status()
    cal.close()
    assert st.accepted == 1, [r.summary() for r in cal.history_]
    plan = cal.take_accepted()
    assert plan is plans[0] and plan.model.subject.data == ceinms_subject.data
