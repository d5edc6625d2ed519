"""The real-time loop: inputs → EMG stage → model → assistance → command, at 1 kHz.

One tick (every ``1 / rate_hz`` s, 1 ms by default):

1. pull every new EMG and joint-angle sample (never blocking), record them, check them
   (:class:`~nmbc.runtime.safety.SafetyMonitor`), run the EMG stage on the EMG samples;
2. run the model: by default once per new joint-angle frame, with the excitation of the same
   time (:class:`~nmbc.runtime.frames.FrameMatcher`), which reproduces the offline pipeline
   frame for frame; or at a fixed ``model_rate_hz`` with the latest inputs;
3. the assistance turns the latest biological torque into a target, the
   :class:`~nmbc.runtime.guard.CommandGuard` bounds it (±limit, rate limit, zero while tripped
   or stopping), the command is published and recorded;
4. with a simulated (or real) actuator, one controller tick gives the actuator torque.

Timing: the clock is passed in (tests and the virtual experiment simulate it); deadlines and
missed ticks are :class:`~nmbc.runtime.schedule.TickSchedule`'s. Latency is measured from the
newest input time stamp used by an estimate to the publication of the first command computed
from it. With ``LoopConfig.command_path = "compiled"`` the command part (and the model) runs in
compiled code in a thread of its own (:mod:`nmbc.runtime.compiled`).

:meth:`RealtimeLoop.run` installs SIGINT/SIGTERM handlers (ramp the command to zero at the rate
limit, then close) and SIGUSR1 (request a fault reset), freezes and disables the garbage
collector (a collection of young objects runs only in idle time), and returns a
:class:`~nmbc.runtime.report.LoopReport`.
"""

from __future__ import annotations

import gc
import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nmbc.errors import ConfigError
from nmbc.runtime import _kernels, runner
from nmbc.runtime.clock import MonotonicClock
from nmbc.runtime.faults import Fault, FaultCause
from nmbc.runtime.frames import FrameMatcher, ModelFrame
from nmbc.runtime.guard import CommandGuard
from nmbc.runtime.loop_config import AuxInput, LoopConfig
from nmbc.runtime.loop_recording import open_recording
from nmbc.runtime.protocols import (
    Actuator,
    AssistanceStage,
    Clock,
    EmgStage,
    SampleSink,
    SampleSource,
    TorqueModel,
)
from nmbc.runtime.recording import RecordingWriter, StreamRecorder
from nmbc.runtime.report import LoopReport, LoopStatus
from nmbc.runtime.running import running
from nmbc.runtime.safety import SafetyMonitor
from nmbc.runtime.safety_config import SafetyConfig, validated
from nmbc.runtime.schedule import TickSchedule
from nmbc.runtime.stats import DurationStats
from nmbc.runtime.warmup import WarmUp

__all__ = ["AuxInput", "LoopConfig", "LoopReport", "LoopStatus", "RealtimeLoop"]

log = logging.getLogger(__name__)


def _events_of(source: Any) -> list[Any]:
    events = getattr(source, "events", None)
    return events if isinstance(events, list) else []


def _index(wanted: tuple[str, ...], have: tuple[str, ...], what: str, where: str) -> np.ndarray:
    missing = [w for w in wanted if w not in have]
    if missing:
        raise ConfigError(
            f"{what} {', '.join(missing)} needed by the {where} not provided "
            f"(available: {', '.join(have) or 'none'})"
        )
    return np.array([have.index(w) for w in wanted], dtype=np.intp)


class RealtimeLoop:
    """The 1 kHz loop over sources, EMG stage, model, assistance and sinks.

    Parameters
    ----------
    emg_source, angle_source
        Inputs (LSL inlets, or simulated sources). ``emg_source.channel_names`` must equal
        ``emg_stage.channel_names``; the angle source must carry the model's coordinates (and
        the assisted ones, for the actuator).
    emg_stage
        Causal EMG processing (or pass-through for envelopes).
    model
        The streaming torque model.
    assistance
        Support ratio, limit and rate limit of the assistance, latched to zero on faults.
    clock
        Defaults to :class:`~nmbc.runtime.clock.MonotonicClock`.
    config
        Timing settings.
    safety
        Fault thresholds (also the guard's ±limit and rate limit).
    biological_sink, command_sink, actuator_sink
        Outlets (optional).
    actuator
        Controller + actuator stepped each tick (optional).
    recorder
        Records every input sample and every output (optional).
    aux_inputs
        Further streams to pull and hand on (see :class:`AuxInput`).
    """

    def __init__(
        self,
        *,
        emg_source: SampleSource,
        angle_source: SampleSource,
        emg_stage: EmgStage,
        model: TorqueModel,
        assistance: AssistanceStage,
        clock: Clock | None = None,
        config: LoopConfig | None = None,
        safety: SafetyConfig | None = None,
        biological_sink: SampleSink | None = None,
        command_sink: SampleSink | None = None,
        actuator: Actuator | None = None,
        actuator_sink: SampleSink | None = None,
        recorder: RecordingWriter | None = None,
        aux_inputs: Sequence[AuxInput] = (),
    ) -> None:
        self.emg_source = emg_source
        self.angle_source = angle_source
        self.emg_stage = emg_stage
        self.model = model
        self.assistance = assistance
        self.clock: Clock = clock or MonotonicClock()
        self.config = config or LoopConfig()
        self.safety_config = validated(safety)
        self.biological_sink = biological_sink
        self.command_sink = command_sink
        self.actuator = actuator
        self.actuator_sink = actuator_sink
        self.recorder = recorder
        self.aux_inputs = tuple(aux_inputs)
        self._note_sample_time = getattr(model, "note_sample_time", None)

        emg_names = tuple(emg_source.channel_names)
        if tuple(emg_stage.channel_names) != emg_names:
            raise ConfigError(
                "EMG stage channels "
                f"({', '.join(emg_stage.channel_names)}) differ from the EMG stream's "
                f"({', '.join(emg_names)}); open the stream with the stage's channel names"
            )
        angle_names = tuple(angle_source.channel_names)
        self._exc_idx = _index(tuple(model.channel_names), emg_names, "EMG channel(s)", "model")
        self._ang_idx = _index(
            tuple(model.coordinate_names), angle_names, "joint angle(s)", "model"
        )
        self._dof_idx = _index(
            tuple(assistance.dof_names), tuple(model.dof_names), "torque(s)", "assistance"
        )
        self.dof_names = tuple(assistance.dof_names)
        if actuator is not None:
            if tuple(actuator.dof_names) != self.dof_names:
                raise ConfigError(
                    f"actuator degrees of freedom ({', '.join(actuator.dof_names)}) differ from "
                    f"the assistance's ({', '.join(self.dof_names)})"
                )
            self._act_ang_idx = _index(self.dof_names, angle_names, "joint angle(s)", "actuator")
        self.period = 1.0 / self.config.rate_hz
        self.guard = CommandGuard(
            len(self.dof_names),
            self.safety_config.limit_nm,
            self.safety_config.rate_limit_nm_s,
            self.period,
        )
        # Compile the safety kernels now: a first call inside the loop would stall it.
        _kernels.warm_up()
        self.safety = SafetyMonitor(self.safety_config, on_fault=self._on_fault)
        self.safety.add_stream(emg_source.name, emg_names, emg_source.nominal_rate, kind="emg")
        self.safety.add_stream(
            angle_source.name, angle_names, angle_source.nominal_rate, kind="angles"
        )
        # Connection events of the sources (LslSource.events; other sources have none).
        # (The sources' own lists: a source appends, the loop takes out.)
        self._emg_events: list[Any] = _events_of(emg_source)
        self._angle_events: list[Any] = _events_of(angle_source)
        self._rec: dict[str, StreamRecorder] = {}
        if recorder is not None:
            self._rec = open_recording(recorder, self)

        self.frames = FrameMatcher(
            len(emg_names),
            len(angle_names),
            emg_source.nominal_rate,
            angle_source.nominal_rate,
            sync_timeout_s=self.config.sync_timeout_s,
            max_frames_per_tick=self.config.max_model_steps_per_tick,
            model_rate_hz=self.config.model_rate_hz,
        )
        self._biological = np.zeros(len(self.dof_names))
        self._have_estimate = False
        self._estimate_input_time = -math.inf
        self._exc_for_model = np.zeros(len(model.channel_names))
        self._ang_for_model = np.zeros(len(model.coordinate_names))

        self.tick_stats = DurationStats()
        self.model_stats = DurationStats()
        self.model_cpu_stats = DurationStats()
        self.latency_stats = DurationStats()
        self.wake_stats = DurationStats()
        self.schedule = TickSchedule(self.period, 0.0)  # replaced when a run starts
        self.model_updates = 0
        self.resets = 0
        self._assist_tripped = False
        self._stop_requested: str | None = None
        self._reset_requested = False
        self._model_updates_requested: list[Callable[[Any], None]] = []
        self._model_error_logged = False
        # The compiled path's model queue while it runs (None: the model steps here).
        self.model_queue: Any = None
        self._stage_errors_logged: set[str] = set()
        self._zero_target = np.zeros(len(self.dof_names))
        self.status: LoopStatus | None = None
        self.last_reset: tuple[float, bool, str] | None = None
        self.warm = WarmUp.for_loop(self)
        self.compiled: Any = None
        if self.config.command_path == "compiled":
            from nmbc.runtime.compiled import CompiledCommandPath

            self.compiled = CompiledCommandPath(self)  # checks the stages, compiles now
        if self.config.gc_freeze:
            gc.collect()  # now, before the run, rather than when run() starts

    # ---------------------------------------------------------------- counts
    @property
    def ticks(self) -> int:
        """Ticks run so far."""
        return self.schedule.ticks

    @property
    def missed(self) -> int:
        """Missed deadlines so far (late ticks and skipped slots)."""
        return self.schedule.missed

    @property
    def skipped(self) -> int:
        """Slots skipped after overruns so far."""
        return self.schedule.skipped

    @property
    def stale_emg_frames(self) -> int:
        """Frames estimated with an EMG sample older than their own time."""
        return self.frames.stale_frames

    @property
    def stop_reason(self) -> str | None:
        """Why a stop was requested (``None``: not requested)."""
        return self._stop_requested

    @property
    def biological(self) -> np.ndarray:
        """The biological torque the command uses, per assisted DOF, N·m (the live array)."""
        return self._biological

    @property
    def recorded(self) -> dict[str, StreamRecorder]:
        """The recording's streams, by name (empty without a recorder)."""
        return self._rec

    @property
    def zero_target(self) -> np.ndarray:
        """A zero command (what the guard ramps to when stopping)."""
        return self._zero_target

    @property
    def model_inputs(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The arrays the model is stepped on (excitations, angles) and its nominal step, s."""
        return self._exc_for_model, self._ang_for_model, self.frames.nominal_dt

    def forget_estimate(self) -> None:
        """Drop the estimate kept for the command (made from samples dropped at the start)."""
        if self._have_estimate:
            self._have_estimate = False
            self._biological[:] = 0.0

    # ------------------------------------------------------------------ setup
    def warm_up(self, inputs_only: bool = False) -> None:
        """Run each stage's code on scratch data, changing no state of the run (see
        :mod:`nmbc.runtime.warmup`); ``inputs_only``: the input part's stages only."""
        self.warm.run(inputs_only)

    def _on_fault(self, fault: Fault) -> None:
        if self.recorder is not None:
            fields = fault.to_dict()
            self.recorder.event("fault", fields.pop("time"), **fields)

    # --------------------------------------------------------------- requests
    def request_stop(self, reason: str = "request") -> None:
        """Ramp the command to zero and end the run (safe from signal handlers and threads)."""
        if self._stop_requested is None:
            self._stop_requested = reason

    def request_reset(self) -> None:
        """Ask for a fault reset at the next tick (refused while a fault is present)."""
        self._reset_requested = True

    def request_model_update(self, update: Callable[[Any], None]) -> None:
        """Call ``update(model)`` at the next frame boundary, in the loop's thread.

        Every frame before it is estimated with the model as it was, every frame after with the
        model as ``update`` leaves it (e.g. new parameters, hot-swapped). On the compiled path
        the frames wait until the command thread has estimated every queued one; ``update``
        must change only the model's parameters, not its state (the command thread may run an
        uncommitted warm-up step meanwhile). The command still passes the guard's rate limit
        and the estimate-jump check: a swap cannot make it jump.
        """
        self._model_updates_requested.append(update)

    # ------------------------------------------------------------------- tick
    def tick(self, now: float) -> None:
        """One tick of work at time ``now`` (public so tests can drive it without run()).

        The input part (:meth:`tick_inputs`: pulls, checks, EMG stage, model) then the command
        part (:meth:`tick_command`: watchdog, assistance, guard, outlets, actuator).
        """
        self.tick_command(now, self.tick_inputs(now))

    def tick_inputs(self, now: float) -> float | None:
        """Pull, check and record the inputs, run the EMG stage and the model.

        Returns the newest input time stamp used by an estimate made now (``None``: none).
        """
        safety = self.safety
        rec = self._rec
        # 1. EMG in, EMG stage.
        vals, ts = self.emg_source.pull()
        if self._emg_events:
            self._source_events(self.emg_source.name, self._emg_events, now)
        if ts.shape[0]:
            if "emg" in rec:
                rec["emg"].append_chunk(ts, now, vals)
            good = safety.check_samples(self.emg_source.name, vals, ts, now)
            if not good.all():
                vals, ts = vals[good], ts[good]
            exc = None
            if ts.shape[0]:
                try:
                    exc = np.asarray(self.emg_stage.process(vals), dtype=float)
                except Exception as err:  # the command must go to zero, whatever happened
                    self._stage_failed(now, "EMG stage", err, float(ts[-1]))
            if exc is not None:
                if "excitations" in rec:
                    rec["excitations"].append_chunk(ts, now, exc)
                safety.check_excitations(self.emg_stage.channel_names, exc, ts, now)
                self.frames.add_excitations(ts, exc)
        # 2. Angles in.
        vals, ts = self.angle_source.pull()
        if self._angle_events:
            self._source_events(self.angle_source.name, self._angle_events, now)
        if ts.shape[0]:
            if "angles" in rec:
                rec["angles"].append_chunk(ts, now, vals)
            good = safety.check_samples(self.angle_source.name, vals, ts, now)
            for i in range(ts.shape[0]):
                if good[i]:
                    self.frames.add_angles(float(ts[i]), vals[i], now)
        # 3. Further inputs, handed on.
        for aux in self.aux_inputs:
            vals, ts = aux.source.pull()
            if ts.shape[0]:
                key = f"aux_{aux.source.name}"
                if key in rec:
                    rec[key].append_chunk(ts, now, vals)
                aux.on_samples(vals, ts, now)
        # 4. Model.
        return self._run_model(now)

    def _run_model(self, now: float) -> float | None:
        if self._model_updates_requested and not self._apply_model_updates():
            return None  # the frames wait for the update (see request_model_update)
        if self.config.model_rate_hz is not None:
            frame = self.frames.fixed_rate_frame(now)
            if frame is None:
                return None
            self._estimate(frame, now)
            return frame.newest_input
        newest: float | None = None
        for frame in self.frames.ready_frames(now):
            self._estimate(frame, now)
            newest = frame.newest_input
        return newest

    def _apply_model_updates(self) -> bool:
        """Apply the requested model updates if no frame is being estimated elsewhere; returns
        whether they were applied."""
        if self.model_queue is not None and not self.model_queue.drained():
            return False
        while self._model_updates_requested:
            update = self._model_updates_requested.pop(0)
            update(self.model)
        return True

    def tick_command(self, now: float, newest_input: float | None = None) -> None:
        """Resets, watchdog, assistance, guard, command and actuator: the 1 kHz part.

        ``newest_input``: the newest input time stamp of an estimate made since the last
        command (for the latency), or ``None``.
        """
        safety = self.safety
        # 5. Reset requests, then the command.
        if self._reset_requested:
            self._reset_requested = False
            if self.do_reset(now):
                self.assistance.reset()
                self._assist_tripped = False
        if self._stop_requested is None:
            # While stopping the command goes to zero anyway, and sources that end (the end of
            # a replay, an amplifier switched off first) are expected to fall silent.
            safety.watchdog(now)
        tripped = safety.tripped
        if tripped and not self._assist_tripped:
            cause = safety.faults[-1].cause if safety.faults else "fault"
            self.assistance.trip(str(cause))
            self._assist_tripped = True
        # ``now`` was read at the tick's start, before the pulls: a sample stamped during the
        # tick would give a negative age (microseconds), which the assistance takes for a
        # corrupt input. An input cannot be from the future: clamp at zero.
        age = max(now - self._estimate_input_time, 0.0) if self._have_estimate else 0.0
        try:
            target = self.assistance.step(self._biological, age)
        except Exception as err:
            self._stage_failed(now, "assistance", err, None)
            target = self._zero_target
            tripped = True
        if not tripped and getattr(self.assistance, "faulted", False):
            reason = getattr(self.assistance, "fault_reason", "") or "assistance latched a fault"
            safety.trip(now, FaultCause.ASSISTANCE, "assistance", str(reason))
            tripped = True
        for x in target:
            if not math.isfinite(x):
                safety.trip(now, FaultCause.COMMAND_NONFINITE, "assistance", f"command {target!r}")
                tripped = True
                break
        cmd = self.guard.step(target, zero=tripped or self._stop_requested is not None)
        t_pub = self.clock.now()
        if self.command_sink is not None:
            self.command_sink.push(cmd, t_pub)
        rec = self._rec
        if "command" in rec:
            rec["command"].append(t_pub, t_pub, cmd)
        if newest_input is not None:
            self.latency_stats.add(t_pub - newest_input)
        # 6. Actuator (once the ankle angles are known: they are its load's position).
        if self.actuator is not None and self.frames.latest_angle_ts > -math.inf:
            q = self.frames.latest_angles[self._act_ang_idx]
            try:
                measured = self.actuator.step(cmd, q, self.period)
            except Exception as err:
                self._stage_failed(now, "actuator", err, None)
                return
            if self.actuator_sink is not None:
                self.actuator_sink.push(measured, t_pub)
            if "actuator" in rec:
                rec["actuator"].append(t_pub, t_pub, measured)

    def _source_events(self, name: str, events: list[Any], now: float) -> None:
        """A source's connection events (``LslSource.events``) → faults: a reconnection lost
        samples and may be another device; one refused leaves the stream silent."""
        while events:
            ev = events.pop(0)
            cause = (
                FaultCause.STREAM_RECONNECTED
                if ev.kind == "reconnected"
                else FaultCause.STREAM_CHANGED
            )
            self.safety.trip(now, cause, name, ev.detail)

    def _stage_failed(self, now: float, stage: str, err: Exception, sample_time: float | None):
        if stage not in self._stage_errors_logged:
            log.exception("%s failed", stage)
            self._stage_errors_logged.add(stage)
        self.safety.trip(
            now,
            FaultCause.STAGE_ERROR,
            stage,
            f"{stage}: {type(err).__name__}: {err}",
            sample_time=sample_time,
        )

    def _estimate(self, frame: ModelFrame, now: float) -> None:
        np.take(frame.excitations, self._exc_idx, out=self._exc_for_model)
        np.take(frame.angles, self._ang_idx, out=self._ang_for_model)
        if self.model_queue is not None:
            self.model_queue.put(frame.dt, frame.t_sample, frame.newest_input)
            return
        cpu = self.config.model_cpu_time
        if self._note_sample_time is not None:  # a model that pairs frames with other streams
            self._note_sample_time(frame.t_sample)
        t0 = time.perf_counter()
        c0 = time.thread_time() if cpu else 0.0
        try:
            torques = np.asarray(
                self.model.step(self._exc_for_model, self._ang_for_model, frame.dt), dtype=float
            )
        except Exception as exc_:  # the command must go to zero, whatever the model did
            self.model_stats.add(time.perf_counter() - t0)
            if not self._model_error_logged:
                log.exception("model step failed")
                self._model_error_logged = True
            self.safety.trip(
                now,
                FaultCause.MODEL_ERROR,
                "model",
                f"{type(exc_).__name__}: {exc_}",
                sample_time=frame.t_sample,
            )
            return
        self.model_stats.add(time.perf_counter() - t0)
        if cpu:
            # CPU time of this thread too: the wall time above also counts time the thread
            # did not run (preempted, or the VM's CPU taken by the hypervisor).
            self.model_cpu_stats.add(time.thread_time() - c0)
        self.use_estimate(torques, frame.t_sample, now, frame.newest_input)

    def use_estimate(
        self, torques: np.ndarray, t_sample: float, now: float, newest_input: float
    ) -> None:
        """Check, publish and record one estimate; keep it for the command if it is fit."""
        self.model_updates += 1
        ok = self.safety.check_estimate(self.model.dof_names, torques, t_sample, now)
        if self.biological_sink is not None:
            self.biological_sink.push(torques, t_sample)
        if "torque_biological" in self._rec:
            self._rec["torque_biological"].append(t_sample, now, torques)
        if ok:
            np.take(torques, self._dof_idx, out=self._biological)
            self._have_estimate = True
            self._estimate_input_time = newest_input

    def do_reset(self, now: float) -> bool:
        """Ask the safety monitor for a reset; record and log it; returns whether it was done
        (the caller then resets the assistance: its objects or the compiled loop's state)."""
        ok, reason = self.safety.reset(now)
        self.last_reset = (now, ok, reason)
        if ok:
            self.resets += 1
        if self.recorder is not None:
            self.recorder.event("reset", now, done=ok, reason=reason)
        log.info("fault reset %s: %s", "done" if ok else "refused", reason)
        return ok

    # -------------------------------------------------------------------- run
    def running(self) -> Any:
        """What both run paths hold while they run (:func:`nmbc.runtime.running.running`)."""
        helpers = [] if self.recorder is None else [self.recorder.thread_id]
        return running(
            self.request_stop,
            self.request_reset,
            gc_freeze=self.config.gc_freeze,
            switch_interval_s=self.config.switch_interval_s,
            helper_threads=[t for t in helpers if t is not None],
        )

    def run(self, duration: float | None = None, *, close: bool = True) -> LoopReport:
        """Run until ``duration`` s have passed or a stop is requested; ramp down; report.

        Parameters
        ----------
        duration
            Seconds to run (``None``: until SIGINT/SIGTERM or :meth:`request_stop`).
        close
            Close sources, sinks and the recorder at the end.
        """
        if self.compiled is not None:
            return self.compiled.run(duration, close=close)
        return runner.run_python(self, duration, close)

    def close(self) -> None:
        """Publish zeros for ``linger_s``, then release every source and sink
        (:func:`nmbc.runtime.runner.close`)."""
        runner.close(self)
