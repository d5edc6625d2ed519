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
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from nmbc.control.assistance import AssistanceFault
from nmbc.errors import ConfigError
from nmbc.runtime import _command as cmdk
from nmbc.runtime import _kernels as rk
from nmbc.runtime import command_shared as shm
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

    def __init__(self, loop: RealtimeLoop, shared: shm.Shared):
        self.loop = loop
        self.state = shm.fields(shared.state)
        self.jobs, self.job_data = shm.fields(shared.jobs), shared.job_data
        self.results, self.result_torques = shm.fields(shared.results), shared.result_torques
        self.n_jobs = shared.jobs.shape[0]
        self.read = 0
        self.frames_dropped = 0

    def drained(self) -> bool:
        """Whether every queued frame has been estimated and its result read back."""
        st = self.state
        return int(st.job_done[0]) == int(st.job_write[0]) == self.read

    def put(self, dt: float, t_sample: float, newest_input: float) -> None:
        """Hand the frame in the loop's model inputs to the command thread."""
        loop, st = self.loop, self.state
        w = int(st.job_write[0])
        if w - self.read >= self.n_jobs:
            # n_jobs frames wait for the command thread or for their results to be read
            # (slots are reused only then): it is stalled, so this frame is lost (counted; the
            # estimate ages, and the assistance's input-age check zeroes the command).
            self.frames_dropped += 1
            return
        slot = w % self.n_jobs
        jobs = self.jobs
        jobs.t_sample[slot], jobs.dt[slot], jobs.newest[slot] = t_sample, dt, newest_input
        exc, ang = loop._exc_for_model, loop._ang_for_model
        n_ch = exc.shape[0]
        data = self.job_data[slot]
        data[:n_ch] = exc
        data[n_ch : n_ch + ang.shape[0]] = ang
        st.job_write[0] = w + 1  # after the row: x86-64 keeps the stores in order

    def collect(self) -> None:
        """The estimates the command thread made since the last call → statistics, the safety
        monitor's check (which records a fault the kernel's gate has already acted on), the
        biological outlet and the recording."""
        loop = self.loop
        done = int(self.state.job_done[0])
        nd = len(loop.model.dof_names)
        res = self.results
        for r in range(self.read, done):
            j = r % self.n_jobs
            loop.model_stats.add(float(res.wall[j]))
            loop.model_cpu_stats.add(float(res.cpu[j]))
            torques = self.result_torques[j, :nd].copy()
            loop.use_estimate(
                torques, float(res.t_sample[j]), float(res.done[j]), float(res.newest[j])
            )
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
        settings = setup["shared"].settings
        settings["command_outlet"] = settings["actuator_outlet"] = 0  # nothing is published
        setup["shared"].state["stop"] = 1
        cmdk.command_loop(*setup["args"])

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
        max_dofs = shm.STATE["est"].shape[0]
        if n > max_dofs:
            raise ConfigError(f"command_path='compiled' takes at most {max_dofs} DOFs")
        if not isinstance(loop.clock, MonotonicClock):
            raise ConfigError("command_path='compiled' needs the real clock (MonotonicClock)")
        parts = getattr(loop.assistance, "compiled_parts", None)
        if not callable(parts):
            raise ConfigError(
                "command_path='compiled' needs the control stage's assistance "
                f"(runtime.stages.build_assistance), not {type(loop.assistance).__name__}"
            )
        a_p, a_s, a_back = parts()
        act = None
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
        if act is None:  # a typed placeholder: the kernel never touches it
            act = rk.idle_actuator(n)
        try:
            push = cmdk.lsl_push_function()
        except ImportError:  # no pylsl: no outlet either, the kernel never pushes
            push = cmdk.null_push_function()
        model = self._model_parts()
        n_ch, n_c = loop._exc_for_model.shape[0], loop._ang_for_model.shape[0]
        nd = len(loop.model.dof_names)
        shared = shm.new_shared(RING_ROWS, n_ch + n_c, nd)
        has_model = model is not None
        if model is None:  # typed placeholders: the kernel never steps them
            i1 = np.zeros((1, 1), dtype=np.int64)
            parts_ = shm.ModelParts(
                i1, i1.copy(), np.zeros((1, 1)), i1.copy(), np.zeros(1),
                np.zeros(1, dtype=np.bool_), np.zeros(1),
                np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros(0, dtype=np.int64),
            )  # fmt: skip
            model = {"time": 0.0, "write_back": None}
        else:
            parts_ = shm.ModelParts(
                *model["geometry"], model["out_of_range"], model["floats"], model["ints"],
                model["torques"], np.asarray(loop._dof_idx, dtype=np.int64),
            )  # fmt: skip
        cfg, safety = loop.config, loop.safety_config
        settings = shared.settings
        settings["jump"] = safety.estimate_jump_nm
        settings["model_warm"] = cfg.compiled_model_warm_s
        settings["model_margin"] = 0.15 * loop.period
        settings["period"] = loop.period
        settings["spin"] = min(cfg.compiled_spin_s, 0.5 * loop.period)
        settings["limit"] = loop.guard.limit
        settings["max_step"] = loop.guard.max_step
        settings["ramp_limit"] = safety.limit_nm / safety.rate_limit_nm_s + 0.1
        settings["command_outlet"], settings["actuator_outlet"] = handles
        settings["has_actuator"], settings["has_model"] = has_act, has_model
        settings["n_channels"] = n_ch
        shared.state["model_time"] = model["time"]
        cmd = np.array(loop.guard.command, dtype=float)
        gettime, nanosleep = cmdk.clock_functions()
        args = (shared, (a_p, a_s, cmd), act, parts_, shm.Io(gettime, nanosleep, push))
        return {
            "args": args, "shared": shared, "cmd": cmd, "n": n,
            "write_back": [w for w in (a_back,) if w is not None],
            "has_act": has_act, "has_model": has_model,
            "model_write_back": model["write_back"],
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
    def _publish_estimate(self, st: SimpleNamespace) -> None:
        loop = self.loop
        n = len(loop.dof_names)
        st.seq[0] += 1  # odd: the kernel waits
        if loop.model_queue is None:  # else the kernel makes and publishes the estimates
            st.est[0, :n] = loop._biological
            st.est_time[0] = loop._estimate_input_time
            st.have_est[0] = 1 if loop._have_estimate else 0
        frames = loop.frames
        if loop.actuator is not None and frames.latest_angle_ts > -math.inf:
            st.ang[0, :n] = frames.latest_angles[loop._act_ang_idx]
            st.have_ang[0] = 1
        st.seq[0] += 1

    def _drain(self, ring: SimpleNamespace, st: SimpleNamespace, read: int, n: int) -> int:
        """Rows the kernel wrote since ``read`` → statistics and recording; returns the new
        read position."""
        loop = self.loop
        head = int(st.head[0])
        rows = ring.time.shape[0]
        if head - read > rows:
            log.error("command ring overrun: %d tick rows lost", head - read - rows)
            read = head - rows
        rec_cmd = loop.recorded.get("command")
        rec_act = loop.recorded.get("actuator")
        for k in range(read, head):
            j = k % rows
            t_pub = float(ring.time[j])
            loop.tick_stats.add(float(ring.tick[j]))
            loop.wake_stats.add(max(float(ring.wake[j]), 0.0))
            t_in = float(ring.latency_input[j])
            if t_in == t_in:
                loop.latency_stats.add(max(t_pub - t_in, 0.0))
            if rec_cmd is not None:
                rec_cmd.append(t_pub, t_pub, ring.command[j, :n])
            if rec_act is not None and ring.actuator[j, 0] == ring.actuator[j, 0]:
                rec_act.append(t_pub, t_pub, ring.actuator[j, :n])
        return head

    def _counts(self, sched: TickSchedule, st: SimpleNamespace) -> None:
        sched.ticks, sched.missed = int(st.ticks[0]), int(st.missed[0])
        sched.skipped = int(st.skipped[0])

    def run(self, duration: float | None, *, close: bool) -> LoopReport:
        """:meth:`RealtimeLoop.run` on this path (see :class:`~nmbc.runtime.LoopConfig`)."""
        loop = self.loop
        setup = self._setup()
        shared, n = setup["shared"], setup["n"]
        # Views of the fields: each read reads the shared memory (the kernel's writes), each
        # write goes to it.
        st, ring = shm.fields(shared.state), shm.fields(shared.ring)
        clock, cfg = loop.clock, loop.config
        prepare = getattr(clock, "prepare", None)
        if callable(prepare):
            prepare()
        discarded = runner.start_inputs(loop)
        warm_inputs = list(loop.warm.inputs)
        queue = None
        if setup["has_model"]:
            # The model is the command thread's now: nothing here may touch its buffers.
            queue = loop.model_queue = ModelQueue(loop, shared)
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
                st.done[0] = 1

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
                while st.running[0] == 0 and st.done[0] == 0:
                    time.sleep(1e-4)
                start = float(st.start[0]) if st.start[0] > 0 else clock.now()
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
                while st.done[0] == 0:
                    now = clock.now()
                    if not armed:
                        armed = runner.arm_when_ready(loop, now, start)
                    if duration is not None and now - start >= duration:
                        loop.request_stop("duration")
                    if loop._stop_requested is not None and not stop_flagged:
                        st.stop[0] = 1
                        stop_flagged = True
                        log.info("stopping (%s): ramping the command to zero", loop._stop_requested)
                    if queue is not None:
                        queue.collect()
                    loop.tick_inputs(now)
                    angle_ts = loop.frames.latest_angle_ts
                    if loop.model_updates != last_updates or angle_ts != last_angle_ts:
                        self._publish_estimate(st)
                        last_updates, last_angle_ts = loop.model_updates, angle_ts
                    if loop._reset_requested:
                        loop._reset_requested = False
                        if loop.do_reset(now):
                            st.reset[0] = 1  # the kernel clears the assistance's state
                            fault_reported = False
                    if not stop_flagged:
                        loop.safety.watchdog(now)
                    # While a reset waits for the kernel, the fault field still holds the fault it
                    # clears: read now, it would re-latch the command at the reset's time.
                    # The kernel clears the fault before the reset flag (x86-64 keeps that order).
                    code = int(st.fault[0]) if st.reset[0] == 0 else 0
                    if code and not fault_reported:
                        side, kind = divmod(code, 16)
                        loop.safety.trip(
                            now,
                            FaultCause.ASSISTANCE,
                            "assistance",
                            f"{loop.dof_names[side]}: {AssistanceFault(kind).name}",
                        )
                        fault_reported = True
                    if loop.safety.tripped and st.reset[0] == 0:
                        st.tripped[0] = 1
                    read = self._drain(ring, st, read, n)
                    if recorder is not None and now >= next_kick:
                        # As in the Python path: the writer takes the GIL now, between two
                        # input ticks, not in the middle of a model step.
                        recorder.kick()
                        next_kick = now + recorder.flush_interval
                    self._counts(sched, st)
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
                    if not thread.is_alive() and st.done[0] == 0:  # pragma: no cover
                        break
                thread.join(timeout=2.0)
                read = self._drain(ring, st, read, n)
                if queue is not None:
                    queue.collect()
                    if setup["model_write_back"] is not None and st.done[0] != 0:
                        setup["model_write_back"](float(st.model_time[0]))
                if prio is not None:
                    with contextlib.suppress(PermissionError, OSError):
                        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
                end = float(st.end[0]) if st.end[0] > 0 else clock.now()
                self._counts(sched, st)
                loop.guard.set_command(setup["cmd"])
                for write_back in setup["write_back"]:
                    write_back()
                loop.status = runner.status_now(loop, end, start)
        except BaseException:
            st.stop[0] = 1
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
            "lsl_push_errors": int(st.push_errors[0]),
            "model_compute_cpu": loop.model_cpu_stats.summary().to_dict(1e6, "us"),
        }
        ramp_down = float(st.ramp_down[0])
        return runner.finish(loop, start, end, ramp_down, discarded, extra, close_at_end=close)
