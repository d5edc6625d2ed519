"""The online calibrator in a process of its own (issue 21):
nmbc.calibration.online_process.OnlineCalibratorProcess.

References: the trial's files (gait cycles from its knee angle, R² recomputed from them), the
rows pushed (counted, their time stamps), the subject loader (what crosses back is validated
again), and the in-process calibrator's own named errors."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
from calibration_fixtures import ankle_subject
from online_stream import names, stream

from nmbc.calibration import CalibrationSettings
from nmbc.calibration.online import OnlineSettings
from nmbc.calibration.online_process import OnlineCalibratorProcess
from nmbc.errors import ConfigError, DataError, NotCalibratedError
from shared_data import LOWERLIMB, need

DOF = "ankle_angle_r"


def _trial(spec: str):
    from nmbc.io.trial import load_trial

    return load_trial(f"{need(LOWERLIMB) / spec}")


@pytest.fixture(scope="module")
def start_subject(tmp_path_factory):
    return ankle_subject(tmp_path_factory.mktemp("online-proc"), "elastic")


def test_start_errors_cross_from_the_child_with_their_names(start_subject) -> None:
    tr = _trial("walk36@0:1")
    cal = OnlineSettings(calibration=CalibrationSettings(dofs=[DOF]))
    bad = dict(names(tr), torque_names=("knee_angle_r_moment", "hip_flexion_r_moment"))
    with pytest.raises(ConfigError, match="fitted DOF 'ankle_angle_r'"):
        OnlineCalibratorProcess(start_subject, settings=cal, client=object(), **bad).start()
    with pytest.raises(NotCalibratedError):
        OnlineCalibratorProcess(start_subject, **names(tr)).push(0.0, tr.emg.values[0],
                                                                 tr.angles.values[0])  # fmt: skip


def test_rows_cross_in_order_cycles_pause_and_a_full_channel_is_counted(start_subject) -> None:
    """Every row pushed reaches the child's calibrator (frame count, latest time stamp, the
    gait cycles of the file's knee angle); a torque stream gone silent pauses it, said in the
    status line; rows pushed into a full ring are dropped, counted exactly, and reported."""
    from nmbc.analysis.gait import cycles_from_events, knee_events

    tr = _trial("walk36@0:14")
    s = OnlineSettings(min_cycles=10_000, calibration_window=12.0, torque_timeout=0.5,
                       poll_interval=3.0)  # fmt: skip
    cal = OnlineCalibratorProcess(start_subject, settings=s, client=object(),
                                  channel_seconds=1.0, **names(tr))  # fmt: skip
    cal.start()
    try:
        assert cal.dofs_ == (DOF,) and cal.max_delay_ > 0
        # The transparent subject came back through the subject loader, with calibration's
        # model settings (as the in-process calibrator's start_subject_).
        assert cal.start_subject_.data.model.activation == "recursive"
        assert cal.start_subject_ is not start_subject
        with pytest.raises(DataError, match="fitted DOF 'ankle_angle_r'"):
            cal.push(0.0, tr.emg.values[0], tr.angles.values[0], {"knee_angle_r_moment": 3.0})
        with pytest.raises(DataError, match="expected 9 EMG"):
            cal.push(0.0, tr.emg.values[0][:3], tr.angles.values[0], None)
        t = tr.time - tr.time[0]
        for i in range(tr.n_frames):  # the ring holds 100 rows: hand over every 50
            cal.push(float(t[i]), tr.emg.values[i], tr.angles.values[i], tr.torques.values[i])
            if i % 50 == 49:
                cal.poll()
        cal.poll()
        st = cal.status()
        assert st.dropped == 0 and st.frames == tr.n_frames and st.stream_time == t[-1]
        keep = t >= t[-1] - 12.0
        ref = cycles_from_events(knee_events(t[keep], tr.angles["knee_angle_r"][keep], side="r"))
        assert st.cycles == int(np.count_nonzero(ref.starts + t[keep][0] >= t[-1] - 12.0)) > 5
        assert not st.paused
        # 250 rows without torque at once: the child empties the ring every 3 s, so 150 of them
        # find it full.
        for k in range(1, 251):
            cal.push(t[-1] + 0.01 * k, tr.emg.values[-1], tr.angles.values[-1], None)
        st = cal.status()
        assert st.dropped == 150 and "150 frames dropped (channel full)" in st.line()
        cal.poll()
        st = cal.status()
        assert st.frames == tr.n_frames + 100 and st.stream_time == pytest.approx(t[-1] + 1.0)
        assert st.paused and st.state == "paused" and "torque stream silent for 1.0 s" in st.reason
        assert DOF in st.line()
    finally:
        cal.close()
    assert cal.status().state == "stopped"
    with pytest.raises(NotCalibratedError):
        cal.push(99.0, tr.emg.values[0], tr.angles.values[0], None)


def test_a_child_that_dies_is_reported_and_pushing_goes_on(start_subject) -> None:
    tr = _trial("walk36@0:1")
    cal = OnlineCalibratorProcess(start_subject, settings=OnlineSettings(min_cycles=10_000),
                                  client=object(), **names(tr)).start()  # fmt: skip
    try:
        cal._proc.kill()
        cal._receiver.join(timeout=10.0)
        st = cal.status()
        assert st.state == "failed" and "process ended (exit code -9)" in st.reason
        for i in range(tr.n_frames):  # the loop's side never waits, never raises
            cal.push(float(tr.time[i]), tr.emg.values[i], tr.angles.values[i], None)
        assert cal.take_accepted() is None
    finally:
        cal.close()
    assert cal.status().state == "stopped"


@pytest.mark.slow
def test_a_candidate_fitted_in_the_child_is_validated_and_crosses_back(start_subject) -> None:
    """A real (small-budget) calibration in the child's Dask worker; the candidate is scored on
    held-out cycles after its fit window (R² recomputed here from the files with the subject
    that came back), accepted over the transparent subject, rebuilt by the subject loader and
    prepared in this process (in the receiver thread, not the caller's)."""
    from nmbc.calibration import online
    from nmbc.calibration.validation import rule_scores
    from nmbc.model.emgdriven import EmgDrivenModel

    pytest.importorskip("distributed", reason="the 'distributed' extra")
    tr = _trial("walk36@0:16")
    s = OnlineSettings(calibration=CalibrationSettings(dofs=[DOF]), min_cycles=6,
                       holdout_cycles=3, calibration_window=10.0, recalibrate_after=1e3,
                       calibration_budget=40, workers=1)  # fmt: skip
    prepared = []

    def prepare(subject):
        prepared.append((subject, threading.current_thread().name, os.getpid()))
        return ("plan", subject)

    with OnlineCalibratorProcess(start_subject, settings=s, prepare=prepare,
                                 **names(tr)) as cal:  # fmt: skip
        stream(cal, [tr])
        st = cal.status()
        history = list(cal.history_)
        handed = cal.take_accepted()
        running = cal.start_subject_
        current = cal.subject_
        assert not st.may_assist  # accepted, but no operator confirmation, no auto-assist
        cal.confirm()  # the operator's "c": crosses to the child, back in its status
        cal.poll()
        assert cal.status().may_assist
    assert len(history) == 1, [r.summary() for r in history]
    rec = history[0]
    assert rec.accepted is True and st.accepted == 1 and rec.n_evaluations >= 40
    assert rec.holdout_window[0] >= rec.fit_window[1]
    assert len(prepared) == 1
    subject, thread, pid = prepared[0]
    assert thread == "nmbc-online-recv" and pid == os.getpid()
    assert handed == ("plan", subject) and current is subject
    assert subject.data.muscles != running.data.muscles  # fitted, not the transparent one
    h0, h1 = rec.holdout_window
    lead = _trial(f"walk36@{h0 - online.VALIDATION_LEAD_S - 1e-6:.6f}:{h1 + 1e-6:.6f}")
    first = int(np.searchsorted(lead.time - lead.time[0], online.VALIDATION_LEAD_S - 1e-9))
    held = _trial(f"walk36@{h0 - 1e-6:.6f}:{h1 + 1e-6:.6f}")
    for subj, got in ((subject, rec.r2_candidate), (running, rec.r2_current)):
        est = EmgDrivenModel(subj).estimate(lead).torques[DOF][first:]
        assert got[DOF] == pytest.approx(rule_scores(held, {DOF: est})[DOF]["r2"], abs=1e-9)
    assert st.last_heldout_r2 == rec.r2_candidate


def test_the_ring_counters_are_published_and_read_behind_a_memory_fence() -> None:
    """The ring's order must hold on weakly ordered processors (ARM), where plain numpy stores
    may become visible out of order: the compiled counter accesses carry a hardware fence
    (LLVM's ``fence seq_cst``, lowered to ``mfence``/``dmb ish``) on the right side of the
    access: before the store that publishes, after the load that acquires."""
    from nmbc.calibration import _kernels as ck

    counters = np.zeros(2, dtype=np.int64)
    ck._ring_publish(counters, 1, 7)
    assert counters.tolist() == [0, 7] and ck._ring_read(counters, 1) == 7
    import numba

    def ir_of(kernel, *args) -> str:
        fresh = numba.njit(kernel.py_func)  # uncached: numba inspects only code it compiled
        fresh(*args)
        ir = fresh.inspect_llvm(fresh.signatures[0])
        return ir[ir.index("define") :]

    body = ir_of(ck._ring_publish, counters, 0, 3)
    assert body.index("fence seq_cst") < body.index("store i64"), "fence, then the store"
    body = ir_of(ck._ring_read, counters, 0)
    assert "fence seq_cst" in body
    loads = [i for i in range(len(body)) if body.startswith("load i64", i)]
    assert loads and min(loads) < body.index("fence seq_cst"), "the load, then the fence"
