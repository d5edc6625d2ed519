"""The compiled path's model step (``nmbc.runtime._command._model_job``) and its estimate gate.

With ``command_path="compiled"`` the command thread steps the EMG-driven model on the frames
the input thread queues and uses an estimate only if :func:`~nmbc.runtime._command.estimate_gate`
passes it. The references: the model's own Python stepper (``ModelStepper.step``, the path the
model's validation against CEINMS-RT uses) on the same frames, and the safety monitor's
``check_estimate`` for the gate. The shipped generic subject: no shared data needed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from nmbc.runtime import _command as cmdk
from nmbc.runtime import command_shared as shm
from nmbc.runtime import stages
from nmbc.runtime.safety import SafetyConfig, SafetyMonitor
from nmbc.virtual.person import generic_subject

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def subject():
    return generic_subject()


def _frames(model, n: int):
    """Walking-like excitations (0.02-0.7) and angles (rad) inside the geometry's range."""
    t = np.arange(n) * 0.01
    exc = np.empty((n, len(model.channel_names)))
    for c in range(exc.shape[1]):
        exc[:, c] = 0.35 + 0.33 * np.sin(2 * np.pi * (t / 1.1 + c / 7.0))
    ang = np.empty((n, len(model.coordinate_names)))
    for c, name in enumerate(model.coordinate_names):
        if name.startswith("knee"):
            ang[:, c] = -0.6 + 0.5 * np.sin(2 * np.pi * t / 1.1 + c)
        else:
            ang[:, c] = 0.15 * np.sin(2 * np.pi * t / 1.1 + c)
    return exc, ang


class _Kernel:
    """The shared buffers of one compiled run, and ``_model_job`` on them."""

    def __init__(self, model, commanded: tuple[str, ...], jump: float = 1e9) -> None:
        parts = model.compiled_parts()
        assert parts is not None
        self.parts = parts
        self.n_ch, self.n_c = len(model.channel_names), len(model.coordinate_names)
        self.nd = len(model.dof_names)
        self.shared = shm.new_shared(2, self.n_ch + self.n_c, self.nd)
        self.shared.settings["jump"] = jump
        self.shared.settings["n_channels"] = self.n_ch
        self.shared.settings["has_model"] = True
        self.st = self.shared.state[0]  # a view: reads and writes the shared memory
        self.st["model_time"] = parts["time"]
        self.dof_idx = np.array([model.dof_names.index(d) for d in commanded], dtype=np.int64)
        self.model = shm.ModelParts(
            *parts["geometry"], parts["out_of_range"], parts["floats"], parts["ints"],
            parts["torques"], self.dof_idx,
        )  # fmt: skip
        self.scratch = (np.zeros(self.n_ch), np.zeros(self.n_c), np.zeros(1))
        self.last = np.zeros(self.nd)
        self.gettime = cmdk.clock_functions()[0]

    def queue(self, exc, ang, dt: float, t_sample: float, newest: float) -> None:
        w = int(self.st["job_write"])
        slot = w % self.shared.jobs.shape[0]
        job = self.shared.jobs[slot]
        job["t_sample"], job["dt"], job["newest"] = t_sample, dt, newest
        self.shared.job_data[slot, : self.n_ch] = exc
        self.shared.job_data[slot, self.n_ch : self.n_ch + self.n_c] = ang
        self.st["job_write"] = w + 1

    def run_job(self) -> bool:
        return bool(cmdk._model_job(self.shared, self.model, self.scratch, self.last, self.gettime))

    def result(self, k: int) -> tuple[np.void, np.ndarray]:
        """The k-th job's result record and its torques (N·m, every model DOF)."""
        slot = k % self.shared.results.shape[0]
        return self.shared.results[slot], self.shared.result_torques[slot]

    def estimate(self) -> np.ndarray:
        return self.st["est"][: self.dof_idx.shape[0]].copy()


def test_model_job_equals_the_python_stepper_frame_for_frame(subject) -> None:
    """Torques, the published estimate, the model's time and the bookkeeping of each job."""
    python = stages.build_model(subject)
    compiled = stages.build_model(subject)
    commanded = ("ankle_angle_l", "ankle_angle_r")  # not the model's order on purpose
    k = _Kernel(compiled, commanded)
    exc, ang = _frames(python, 60)
    assert not k.run_job()  # nothing queued
    for j in range(60):
        dt = 0.01 if j % 5 else 0.0125  # irregular frames too
        want = python.step(exc[j], ang[j], dt)
        k.queue(exc[j], ang[j], dt, t_sample=100.0 + j * 0.01, newest=100.001 + j * 0.01)
        assert k.run_job()
        res, res_torques = k.result(j)
        np.testing.assert_allclose(res_torques, want, rtol=1e-12, atol=1e-12)
        assert res["gate"] == cmdk.Gate.OK
        assert res["t_sample"] == 100.0 + j * 0.01
        assert res["newest"] == 100.001 + j * 0.01
        assert res["wall"] > 0.0 and res["done"] > 0.0
        np.testing.assert_allclose(
            k.estimate(), [want[python.dof_names.index(d)] for d in commanded], rtol=1e-12
        )
        assert k.st["est_time"] == 100.001 + j * 0.01
        assert k.st["have_est"] == 1 and k.st["job_done"] == j + 1
    assert k.st["model_time"] == pytest.approx(python.time, abs=1e-12)
    assert k.st["tripped"] == 0 and k.st["model_fault"] == 0
    # the torques are a model's, not zeros
    assert np.max(np.abs(k.shared.result_torques)) > 5.0
    # Handing the time back makes the Python stepper continue where the kernel stopped.
    k.parts["write_back"](float(k.st["model_time"]))
    assert compiled.time == pytest.approx(python.time, abs=1e-12)
    np.testing.assert_allclose(
        compiled.step(exc[0], ang[0], 0.01), python.step(exc[0], ang[0], 0.01), rtol=1e-12
    )


def test_a_non_finite_estimate_is_not_used_and_zeroes_the_command(subject) -> None:
    model = stages.build_model(subject)
    k = _Kernel(model, ("ankle_angle_r",))
    exc, ang = _frames(model, 3)
    k.queue(exc[0], ang[0], 0.01, 1.0, 1.0)
    assert k.run_job()
    good = k.estimate()
    bad = ang[1].copy()
    bad[0] = math.nan  # an invalid pose: the muscles crossing it give NaN forces
    k.queue(exc[1], bad, 0.01, 1.01, 1.01)
    assert k.run_job()
    res, res_torques = k.result(1)
    assert res["gate"] == cmdk.Gate.NONFINITE
    assert not np.all(np.isfinite(res_torques))
    np.testing.assert_array_equal(k.estimate(), good)  # the last fit estimate stays
    assert k.st["est_time"] == 1.0
    assert k.st["tripped"] == 1 and k.st["model_fault"] == cmdk.Gate.NONFINITE
    assert k.st["has_last"] == 0  # as the monitor forgets its last estimate


def test_a_jump_between_estimates_is_refused(subject) -> None:
    model = stages.build_model(subject)
    k = _Kernel(model, ("ankle_angle_r",), jump=1e-6)  # any change is a jump
    exc, ang = _frames(model, 3)
    k.queue(exc[0], ang[0], 0.01, 1.0, 1.0)
    assert k.run_job() and k.result(0)[0]["gate"] == cmdk.Gate.OK  # nothing to compare to
    first = k.estimate()
    k.queue(exc[1] * 2.0, ang[1], 0.01, 1.01, 1.01)
    assert k.run_job() and k.result(1)[0]["gate"] == cmdk.Gate.JUMP
    np.testing.assert_array_equal(k.estimate(), first)
    assert k.st["tripped"] == 1 and k.st["model_fault"] == cmdk.Gate.JUMP


def test_estimate_gate_decides_as_the_safety_monitor() -> None:
    """Random sequences of estimates with NaN, inf, jumps and resets: the kernel's gate passes
    exactly the estimates ``SafetyMonitor.check_estimate`` calls fit."""
    names = ("ankle_angle_r", "knee_angle_r", "ankle_angle_l")
    for trial in range(20):
        jump = float(RNG.uniform(5.0, 40.0))
        monitor = SafetyMonitor(SafetyConfig(estimate_jump_nm=jump))
        last = np.zeros(3)
        has_last = False
        x = RNG.normal(0.0, 20.0, 3)
        n_refused = 0
        for j in range(300):
            x = x + RNG.normal(0.0, jump / 2.5, 3)
            t = x.copy()
            u = RNG.uniform()
            if u < 0.03:
                t[RNG.integers(3)] = math.nan
            elif u < 0.05:
                t[RNG.integers(3)] = RNG.choice([math.inf, -math.inf])
            elif u < 0.08:
                t[RNG.integers(3)] += RNG.choice([-1.0, 1.0]) * (jump + RNG.uniform(0.0, 1e-9))
            gate, has_last = cmdk.estimate_gate(t, last, has_last, jump)
            ok = monitor.check_estimate(names, t, 0.01 * j, 0.01 * j)
            assert (gate == cmdk.Gate.OK) == ok, (trial, j, t, gate)
            n_refused += gate != cmdk.Gate.OK
            if RNG.uniform() < 0.05 and monitor.reset(0.01 * j)[0]:
                has_last = False  # what the kernel does on a reset
        assert n_refused > 0


# ---- the loop: the real model in the command thread, over LSL --------------------------------


def _compiled_run(walk36, walk36_subject, tmp_path, seconds: float, safety: SafetyConfig):
    from nmbc.io.trial import load_trial
    from nmbc.runtime import LoopConfig

    from .harness import run_replay

    subject = stages.load_subject(str(walk36_subject))
    model = stages.build_model(subject)
    trial = load_trial(walk36).window(0, seconds)
    assistance = stages.build_assistance(
        ("ankle_angle_r",), support_ratio=0.3, limit=40.0, rate_limit=1000.0, period=1e-3
    )
    run = run_replay(
        trial, model, assistance, tmp_path, loop_config=LoopConfig(command_path="compiled"),
        safety=safety,
    )  # fmt: skip
    return subject, model, trial, run


@pytest.mark.lsl
@pytest.mark.slow
@pytest.mark.usefixtures("lsl_ok")
def test_real_model_in_the_command_thread_equals_offline(walk36, walk36_subject, tmp_path):
    """walk36 replayed in real time: every frame stepped once in the command thread, the
    online torque = offline ``nmbc estimate``'s on the same frames, the command follows it."""
    from nmbc.runtime.align import align_and_compare
    from nmbc.runtime.recording import read_recording

    # a computation test: a watchdog loose enough for a loaded CI machine (see test_e2e.py)
    subject, model, trial, run = _compiled_run(
        walk36, walk36_subject, tmp_path, 6.0, SafetyConfig(watchdog_s=0.5)
    )
    rep = run.report
    assert rep.extra["command_path"] == "compiled" and rep.extra["model_thread"] == "command"
    assert rep.faults == (), [f.detail for f in rep.faults]
    assert rep.model_updates == trial.n_frames and rep.extra["model_frames_dropped"] == 0
    assert rep.model.count == trial.n_frames  # compute timed in the kernel, per frame
    t_off, dofs, off = stages.offline_estimate(subject, trial)
    cmp = align_and_compare(
        run.online_time,
        run.online,
        t_off - t_off[0],
        off[:, [dofs.index(d) for d in run.dof_names]],
        max_lag_s=0.05,
    )
    assert cmp.lag_s == pytest.approx(0.0, abs=1e-9)
    assert cmp.rms < 1e-6  # the same frames through the same kernel (10 digits exported)
    assert model.time == pytest.approx(trial.n_frames / trial.rate, rel=0.02)  # handed back
    # The command: 0.3 × the newest estimate made before it, slew-limited from rest.
    rec = read_recording(run.recording_dir)
    bio, cmd = rec["torque_biological"], rec["command"]
    b = bio.values[:, bio.channel_names.index("ankle_angle_r")]
    idx = np.searchsorted(bio.clock, cmd.clock, side="left") - 1
    live = (idx >= 0) & (cmd.clock < bio.clock[-1] - 0.05)
    target = np.clip(0.3 * b[idx[live]], -40.0, 40.0)
    assert np.min(target) < -10.0
    c = cmd.values[live, 0]
    slewed, prev = np.empty_like(target), 0.0
    for i, x in enumerate(target):
        prev += float(np.clip(x - prev, -1.0, 1.0))
        slewed[i] = prev
    assert np.sqrt(np.mean((c - slewed) ** 2)) < 1.0


@pytest.mark.lsl
@pytest.mark.usefixtures("lsl_ok")
def test_real_model_jump_latches_the_command_to_zero(walk36, walk36_subject, tmp_path):
    """An estimate the gate refuses (here: a jump limit of 0.5 N·m, which walking exceeds)
    zeroes the command and is recorded by the safety monitor with its cause."""
    from nmbc.runtime import FaultCause
    from nmbc.runtime.recording import read_recording

    _, _, _, run = _compiled_run(
        walk36, walk36_subject, tmp_path, 3.0, SafetyConfig(watchdog_s=0.5, estimate_jump_nm=0.5)
    )
    rep = run.report
    assert rep.extra["model_thread"] == "command"
    causes = [f.cause for f in rep.faults]
    assert causes and causes[0] == FaultCause.ESTIMATE_JUMP, causes
    assert "jumped by" in rep.faults[0].detail and rep.tripped_at_end
    cmd = read_recording(run.recording_dir)["command"]
    after = cmd.clock > rep.faults[0].time + 40.0 / 1000.0 + 0.01
    assert after.sum() > 100 and np.all(cmd.values[after, 0] == 0.0)
