"""The compiled command path's Python side (``LoopConfig.command_path = "compiled"``).

The command part of every tick (assistance, guard, command outlet, simulated actuator) and, with
the EMG-driven model, the model's step run in one numba function without the GIL, in a thread of
its own (:func:`nmbc.runtime._command.command_loop`). This module builds what that function
needs from the loop's stages (:class:`CompiledCommandPath`, at the loop's construction, where it
also compiles it), runs it beside the loop's own thread, which keeps the input part of each tick
(pulls, checks, EMG stage, frames for the model, watchdog, fault latching, resets, recording),
and hands the model's frames over and its results back (:class:`ModelQueue`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import platform
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from nmbc.control.assistance import AssistanceFault
from nmbc.errors import ConfigError
from nmbc.runtime import _command as cmdk
from nmbc.runtime import runner
from nmbc.runtime.clock import MonotonicClock, set_timer_slack
from nmbc.runtime.faults import FaultCause
from nmbc.runtime.report import LoopReport
from nmbc.runtime.schedule import TickSchedule

if TYPE_CHECKING:
    from nmbc.runtime.loop import RealtimeLoop

__all__ = ["CompiledCommandPath", "ModelQueue"]

log = logging.getLogger(__name__)

RING_ROWS = 4096  # command-ring rows (4 s at 1 kHz): the input thread drains it every ms


class ModelQueue:
    """Frames from the loop's thread to the command thread, and their estimates back."""

    def __init__(self, loop: RealtimeLoop, ints: np.ndarray, jobs: np.ndarray, results: np.ndarray):
        self.loop = loop
        self.ints, self.jobs, self.results = ints, jobs, results
        self.read = 0
        self.frames_dropped = 0

    def drained(self) -> bool:
        """Whether every queued frame has been estimated and its result read back."""
        i_ = self.ints
        return int(i_[cmdk.I_JOB_DONE]) == int(i_[cmdk.I_JOB_WRITE]) == self.read

    def put(self, dt: float, t_sample: float, newest_input: float) -> None:
        """Hand the frame in the loop's model inputs to the command thread."""
        loop, i_ = self.loop, self.ints
        w = int(i_[cmdk.I_JOB_WRITE])
        if w - self.read >= cmdk.N_JOBS:
            # N_JOBS frames wait for the command thread or for their results to be read
            # (slots are reused only then): it is stalled, so this frame is lost (counted; the
            # estimate ages, and the assistance's input-age check zeroes the command).
            self.frames_dropped += 1
            return
        row = self.jobs[w % cmdk.N_JOBS]
        row[cmdk.J_T_SAMPLE] = t_sample
        row[cmdk.J_DT] = dt
        row[cmdk.J_NEWEST] = newest_input
        exc, ang = loop._exc_for_model, loop._ang_for_model
        n_ch = exc.shape[0]
        row[cmdk.J_DATA : cmdk.J_DATA + n_ch] = exc
        row[cmdk.J_DATA + n_ch : cmdk.J_DATA + n_ch + ang.shape[0]] = ang
        i_[cmdk.I_JOB_WRITE] = w + 1  # after the row: x86-64 keeps the stores in order

    def collect(self) -> None:
        """The estimates the command thread made since the last call → statistics, the safety
        monitor's check (which records a fault the kernel's gate has already acted on), the
        biological outlet and the recording."""
        loop = self.loop
        done = int(self.ints[cmdk.I_JOB_DONE])
        nd = len(loop.model.dof_names)
        for r in range(self.read, done):
            row = self.results[r % cmdk.N_JOBS]
            loop.model_stats.add(float(row[cmdk.Q_WALL]))
            loop.model_cpu_stats.add(float(row[cmdk.Q_CPU]))
            torques = row[cmdk.Q_TORQUE : cmdk.Q_TORQUE + nd].copy()
            loop.use_estimate(
                torques, float(row[cmdk.Q_T_SAMPLE]), float(row[cmdk.Q_DONE]),
                float(row[cmdk.Q_NEWEST]),
            )  # fmt: skip
        self.read = done


class CompiledCommandPath:
    """The compiled command loop of one :class:`~nmbc.runtime.loop.RealtimeLoop`.

    Construction checks that every stage can run compiled (a :class:`~nmbc.errors.ConfigError`
    names the one that cannot) and compiles the loop (one tick on copies of the state, with no
    outlet, stopped): a first call inside the run would take seconds.
    """

    def __init__(self, loop: RealtimeLoop) -> None:
        self.loop = loop
        setup = self._setup()
        args = list(setup["args"])
        k = setup["outlet_args"]
        args[k] = args[k + 1] = 0  # no outlet: nothing is published
        setup["i"][cmdk.I_STOP] = 1
        cmdk.command_loop(*args)

    # ------------------------------------------------------------------ setup
    def _setup(self) -> dict[str, Any]:
        """What :func:`nmbc.runtime._command.command_loop` needs, or a ConfigError naming the
        stage that cannot run compiled."""
        loop = self.loop
        if platform.machine().lower() not in ("x86_64", "amd64"):
            raise ConfigError(
                "command_path='compiled' relies on x86-64's store order (nmbc.runtime._command); "
                f"this machine is {platform.machine()}: use command_path='python'"
            )
        n = len(loop.dof_names)
        if n > cmdk.N_MAX_DOFS:
            raise ConfigError(f"command_path='compiled' takes at most {cmdk.N_MAX_DOFS} DOFs")
        if not isinstance(loop.clock, MonotonicClock):
            raise ConfigError("command_path='compiled' needs the real clock (MonotonicClock)")
        parts = getattr(loop.assistance, "compiled_parts", None)
        if not callable(parts):
            raise ConfigError(
                "command_path='compiled' needs the control stage's assistance "
                f"(runtime.stages.build_assistance), not {type(loop.assistance).__name__}"
            )
        a_p, a_s, a_back = parts()
        act: dict[str, Any] | None = None
        if loop.actuator is not None:
            act_parts = getattr(loop.actuator, "compiled_parts", None)
            if not callable(act_parts):
                raise ConfigError(
                    "command_path='compiled' needs the simulated actuator of "
                    f"runtime.actuator.build_actuator, not {type(loop.actuator).__name__}"
                )
            act = act_parts()
        handles = []
        for what, sink in (("command", loop.command_sink), ("actuator", loop.actuator_sink)):
            if sink is None:
                handles.append(0)
                continue
            handle = getattr(sink, "lsl_handle", None)
            if not isinstance(handle, int) or handle == 0:
                raise ConfigError(
                    f"command_path='compiled' publishes the {what} itself and needs an LSL "
                    f"outlet (runtime.lsl.open_sink), not {type(sink).__name__}"
                )
            handles.append(handle)
        has_act = act is not None
        if act is None:  # typed placeholders: the kernel never touches them
            z1, z2 = np.zeros((n, 1)), np.zeros((n, 2, 2))
            act = {
                "c_p": z1, "c_s": z1.copy(), "p_pp": z1.copy(), "p_ad": z2, "p_bd": z2.copy(),
                "p_cbar": z2.copy(), "p_dbar": z2.copy(), "p_x": z1.copy(),
                "p_pending": z1.copy(), "p_out": z1.copy(), "p_theta": np.zeros(n), "fs": 1.0,
                "q0": np.zeros(n), "rel": np.zeros(n), "target": np.zeros(n),
                "pos": np.zeros(n), "inc": np.zeros(n), "intervals": np.zeros(8),
                "ai": np.zeros(4, dtype=np.int64), "act_out": np.zeros(n),
                "write_back": None,
            }  # fmt: skip
        try:
            push = cmdk.lsl_push_function()
        except ImportError:  # no pylsl: no outlet either, the kernel never pushes
            push = cmdk.null_push_function()
        model = self._model_parts()
        n_ch, n_c = loop._exc_for_model.shape[0], loop._ang_for_model.shape[0]
        nd = len(loop.model.dof_names)
        job_cols, result_cols = cmdk.J_DATA + n_ch + n_c, cmdk.Q_TORQUE + nd
        rows, cols = RING_ROWS, cmdk.R_CMD + 2 * n
        buf, i_, f, ring = cmdk.new_shared(rows, cols, job_cols, result_cols)
        jobs, results = cmdk.model_views(buf, rows, cols, job_cols, result_cols)
        has_model = model is not None
        if model is None:  # typed placeholders: the kernel never steps them
            geometry = (
                np.zeros((1, 1), dtype=np.int64), np.zeros((1, 1), dtype=np.int64),
                np.zeros((1, 1)), np.zeros((1, 1), dtype=np.int64), np.zeros(1),
            )  # fmt: skip
            model = {
                "geometry": geometry, "out_of_range": np.zeros(1, dtype=np.bool_),
                "floats": np.zeros(1), "ints": np.zeros(cmdk.H_NDOF + 1, dtype=np.int64),
                "time": 0.0, "write_back": None,
            }  # fmt: skip
        cfg, safety = loop.config, loop.safety_config
        f[cmdk.F_JUMP] = safety.estimate_jump_nm
        f[cmdk.F_MODEL_TIME] = model["time"]
        f[cmdk.F_MODEL_WARM] = cfg.compiled_model_warm_s
        f[cmdk.F_MODEL_MARGIN] = 0.15 * loop.period
        f[cmdk.F_PERIOD] = loop.period
        f[cmdk.F_SPIN] = min(cfg.compiled_spin_s, 0.5 * loop.period)
        f[cmdk.F_LIMIT] = loop.guard.limit
        f[cmdk.F_MAX_STEP] = loop.guard.max_step
        f[cmdk.F_RAMP_LIMIT] = safety.limit_nm / safety.rate_limit_nm_s + 0.1
        cmd = np.array(loop.guard.command, dtype=float)
        head = (
            buf, rows, cols, a_p, a_s, cmd, has_act,
            act["c_p"], act["c_s"], act["p_pp"], act["p_ad"], act["p_bd"], act["p_cbar"],
            act["p_dbar"], act["p_x"], act["p_pending"], act["p_out"], act["p_theta"],
            float(act["fs"]), act["q0"], act["rel"], act["target"], act["pos"], act["inc"],
            act["intervals"], act["ai"], act["act_out"], push,
        )  # fmt: skip
        args = (
            *head, handles[0], handles[1],
            *cmdk.clock_functions(), has_model, n_ch, n_c, job_cols, result_cols,
            *model["geometry"], model["out_of_range"], model["floats"], model["ints"],
            np.asarray(loop._dof_idx, dtype=np.int64),
        )  # fmt: skip
        return {
            "args": args, "f": f, "i": i_, "ring": ring, "cmd": cmd, "n": n,
            "write_back": [w for w in (a_back, act["write_back"]) if w is not None],
            "has_act": has_act, "has_model": has_model, "jobs": jobs, "results": results,
            "model_write_back": model["write_back"],
            "outlet_args": len(head),  # where the two outlet handles are in args
        }  # fmt: skip

    def _model_parts(self) -> dict[str, Any] | None:
        """The model's buffers for the compiled path to step it on, or ``None`` (the model
        then steps in the loop's thread): the stepper must offer them (``compiled_parts``) and
        the model must run on the angle frames (no ``model_rate_hz``)."""
        cfg = self.loop.config
        if not cfg.compiled_model or cfg.model_rate_hz is not None:
            return None
        parts = getattr(self.loop.model, "compiled_parts", None)
        return parts() if callable(parts) else None

    # -------------------------------------------------------------- the run
    def _publish_estimate(self, f: np.ndarray, i_: np.ndarray) -> None:
        loop = self.loop
        n = len(loop.dof_names)
        i_[cmdk.I_SEQ] += 1  # odd: the kernel waits
        if loop.model_queue is None:  # else the kernel makes and publishes the estimates
            f[cmdk.F_EST : cmdk.F_EST + n] = loop._biological
            f[cmdk.F_EST_TIME] = loop._estimate_input_time
            i_[cmdk.I_HAVE_EST] = 1 if loop._have_estimate else 0
        frames = loop.frames
        if loop.actuator is not None and frames.latest_angle_ts > -math.inf:
            f[cmdk.F_ANG : cmdk.F_ANG + n] = frames.latest_angles[loop._act_ang_idx]
            i_[cmdk.I_HAVE_ANG] = 1
        i_[cmdk.I_SEQ] += 1

    def _drain(self, ring: np.ndarray, i_: np.ndarray, read: int, n: int) -> int:
        """Rows the kernel wrote since ``read`` → statistics and recording; returns the new
        read position."""
        loop = self.loop
        head = int(i_[cmdk.I_HEAD])
        rows = ring.shape[0]
        if head - read > rows:
            log.error("command ring overrun: %d tick rows lost", head - read - rows)
            read = head - rows
        rec_cmd = loop.recorded.get("command")
        rec_act = loop.recorded.get("actuator")
        for k in range(read, head):
            row = ring[k % rows]
            t_pub = float(row[cmdk.R_TIME])
            loop.tick_stats.add(float(row[cmdk.R_TICK]))
            loop.wake_stats.add(max(float(row[cmdk.R_WAKE]), 0.0))
            t_in = float(row[cmdk.R_LATENCY_INPUT])
            if t_in == t_in:
                loop.latency_stats.add(max(t_pub - t_in, 0.0))
            if rec_cmd is not None:
                rec_cmd.append(t_pub, t_pub, row[cmdk.R_CMD : cmdk.R_CMD + n])
            if rec_act is not None and row[cmdk.R_CMD + n] == row[cmdk.R_CMD + n]:
                rec_act.append(t_pub, t_pub, row[cmdk.R_CMD + n : cmdk.R_CMD + 2 * n])
        return head

    def _counts(self, sched: TickSchedule, i_: np.ndarray) -> None:
        sched.ticks, sched.missed = int(i_[cmdk.I_TICKS]), int(i_[cmdk.I_MISSED])
        sched.skipped = int(i_[cmdk.I_SKIPPED])

    def run(self, duration: float | None, *, close: bool) -> LoopReport:
        """:meth:`RealtimeLoop.run` on this path (see :class:`~nmbc.runtime.LoopConfig`)."""
        loop = self.loop
        setup = self._setup()
        f, i_, ring, n = setup["f"], setup["i"], setup["ring"], setup["n"]
        clock, cfg = loop.clock, loop.config
        prepare = getattr(clock, "prepare", None)
        if callable(prepare):
            prepare()
        discarded = runner.start_inputs(loop)
        warm_inputs = list(loop.warm.inputs)
        queue = None
        if setup["has_model"]:
            # The model is the command thread's now: nothing here may touch its buffers.
            queue = loop.model_queue = ModelQueue(loop, i_, setup["jobs"], setup["results"])
            loop.warm.without_model()
        prio = None
        if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == os.SCHED_FIFO:
            prio = os.sched_getparam(0).sched_priority
        errors: list[BaseException] = []

        def command_thread() -> None:
            try:
                if prio is not None:
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
                set_timer_slack(1000)
                cmdk.command_loop(*setup["args"])
            except BaseException as err:  # pragma: no cover - reported below
                errors.append(err)
                i_[cmdk.I_DONE] = 1

        fault_reported = False
        stop_flagged = False
        read = 0
        end = start = clock.now()
        sched = loop.schedule = TickSchedule(loop.period, start)
        try:
            with loop.running():
                thread = threading.Thread(target=command_thread, name="nmbc-command", daemon=True)
                thread.start()
                if prio is not None:  # the inputs one priority below the command
                    with contextlib.suppress(PermissionError, OSError):
                        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, prio - 1)))
                while i_[cmdk.I_RUNNING] == 0 and i_[cmdk.I_DONE] == 0:
                    time.sleep(1e-4)
                start = float(f[cmdk.F_START]) if f[cmdk.F_START] > 0 else clock.now()
                if loop.recorder is not None:
                    loop.recorder.event("start", start, rate_hz=cfg.rate_hz, command="compiled")
                armed = False
                next_status = start
                # The input part's own grid (its ticks are counted by the command thread's).
                inputs = TickSchedule(loop.period, clock.now())
                warm = min(cfg.warm_up_s, 0.5 * loop.period)
                spin_until = getattr(clock, "spin_until", clock.sleep_until)
                recorder = loop.recorder
                next_kick = start
                last_updates = -1
                last_angle_ts = -math.inf
                while i_[cmdk.I_DONE] == 0:
                    now = clock.now()
                    if not armed:
                        armed = runner.arm_when_ready(loop, now, start)
                    if duration is not None and now - start >= duration:
                        loop.request_stop("duration")
                    if loop._stop_requested is not None and not stop_flagged:
                        i_[cmdk.I_STOP] = 1
                        stop_flagged = True
                        log.info("stopping (%s): ramping the command to zero", loop._stop_requested)
                    if queue is not None:
                        queue.collect()
                    loop.tick_inputs(now)
                    angle_ts = loop.frames.latest_angle_ts
                    if loop.model_updates != last_updates or angle_ts != last_angle_ts:
                        self._publish_estimate(f, i_)
                        last_updates, last_angle_ts = loop.model_updates, angle_ts
                    if loop._reset_requested:
                        loop._reset_requested = False
                        if loop.do_reset(now):
                            i_[cmdk.I_RESET] = 1  # the kernel clears the assistance's state
                            fault_reported = False
                    if not stop_flagged:
                        loop.safety.watchdog(now)
                    # While a reset waits for the kernel, I_FAULT still holds the fault it
                    # clears: read now, it would re-latch the command at the reset's time.
                    # The kernel clears I_FAULT before I_RESET (x86-64 keeps that order).
                    code = int(i_[cmdk.I_FAULT]) if i_[cmdk.I_RESET] == 0 else 0
                    if code and not fault_reported:
                        side, kind = divmod(code, 16)
                        loop.safety.trip(
                            now,
                            FaultCause.ASSISTANCE,
                            "assistance",
                            f"{loop.dof_names[side]}: {AssistanceFault(kind).name}",
                        )
                        fault_reported = True
                    if loop.safety.tripped and i_[cmdk.I_RESET] == 0:
                        i_[cmdk.I_TRIPPED] = 1
                    read = self._drain(ring, i_, read, n)
                    if recorder is not None and now >= next_kick:
                        # As in the Python path: the writer takes the GIL now, between two
                        # input ticks, not in the middle of a model step.
                        recorder.kick()
                        next_kick = now + recorder.flush_interval
                    self._counts(sched, i_)
                    loop.guard.command[:] = setup["cmd"]
                    if now >= next_status:
                        loop.status = runner.status_now(loop, now, start)
                        next_status = now + cfg.status_interval_s
                    if inputs.done(clock.now()):
                        # Late: the next input tick at once, then on a grid from now.
                        inputs = TickSchedule(loop.period, clock.now())
                    rest = inputs.deadline - clock.now()
                    if warm > 0.0 and rest > warm:
                        # As in the Python path: the model's frames are this thread's work.
                        time.sleep(rest - warm)
                        loop.warm.run(inputs_only=True)
                        spin_until(inputs.deadline)
                    elif rest > 0.0:
                        time.sleep(rest)
                    if not thread.is_alive() and i_[cmdk.I_DONE] == 0:  # pragma: no cover
                        break
                thread.join(timeout=2.0)
                read = self._drain(ring, i_, read, n)
                if queue is not None:
                    queue.collect()
                    if setup["model_write_back"] is not None and i_[cmdk.I_DONE] != 0:
                        setup["model_write_back"](float(f[cmdk.F_MODEL_TIME]))
                if prio is not None:
                    with contextlib.suppress(PermissionError, OSError):
                        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
                end = float(f[cmdk.F_END]) if f[cmdk.F_END] > 0 else clock.now()
                self._counts(sched, i_)
                loop.guard.set_command(setup["cmd"])
                for write_back in setup["write_back"]:
                    write_back()
                loop.status = runner.status_now(loop, end, start)
        except BaseException:
            i_[cmdk.I_STOP] = 1
            if close:
                loop.close()
                if loop.recorder is not None:
                    loop.recorder.close()
            raise
        finally:
            loop.model_queue = None
            loop.warm.inputs = warm_inputs
        if errors:
            raise errors[0]
        if close:
            loop.close()
        extra = {
            "command_path": "compiled",
            "model_thread": "command" if setup["has_model"] else "inputs",
            "model_frames_dropped": 0 if queue is None else queue.frames_dropped,
            "lsl_push_errors": int(i_[cmdk.I_PUSH_ERRORS]),
            "model_compute_cpu": loop.model_cpu_stats.summary().to_dict(1e6, "us"),
        }
        ramp_down = float(f[cmdk.F_RAMP_DOWN])
        return runner.finish(loop, start, end, ramp_down, discarded, extra, close_at_end=close)
