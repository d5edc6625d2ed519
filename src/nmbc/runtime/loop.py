"""The real-time loop: inputs → EMG stage → model → assistance → command, at 1 kHz.

One tick (every ``1 / rate_hz`` s, 1 ms by default):

1. pull every new EMG and joint-angle sample (never blocking), record them, check them
   (:class:`~nmbc.runtime.safety.SafetyMonitor`), run the EMG stage on the EMG samples;
2. run the model: by default once per new joint-angle frame, with the excitation of the same
   time (a frame waits up to ``sync_timeout_s`` for its EMG), which reproduces the offline
   pipeline frame for frame; or at a fixed ``model_rate_hz`` with the latest inputs;
3. the assistance turns the latest biological torque into a target, the
   :class:`~nmbc.runtime.safety.CommandGuard` bounds it (±limit, rate limit, zero while tripped
   or stopping), the command is published and recorded;
4. with a simulated (or real) actuator, one controller tick gives the actuator torque.

Timing: the clock is passed in (tests fake it). Tick ``k`` is due at ``t0 + k / rate``; it misses
its deadline when its work ends after ``t0 + (k + 1) / rate``. When a tick overruns by more than a
period, the slots it swallowed are skipped (not run in a burst) and counted as missed. Latency is
measured from the newest input time stamp used by an estimate to the publication of the first
command computed from it.

:meth:`RealtimeLoop.run` installs SIGINT/SIGTERM handlers (ramp the command to zero at the rate
limit, then close) and SIGUSR1 (request a fault reset), freezes and disables the garbage collector
(a collection of young objects runs only in idle time), and returns a :class:`LoopReport`.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import ValidationError

from nmbc.errors import ConfigError
from nmbc.runtime import _kernels
from nmbc.runtime.clock import MonotonicClock, helper_threads_realtime, set_timer_slack
from nmbc.runtime.protocols import (
    Actuator,
    Assistance,
    Clock,
    EmgStage,
    SampleSink,
    SampleSource,
    TorqueModel,
)
from nmbc.runtime.recording import RecordingWriter, StreamRecorder
from nmbc.runtime.safety import CommandGuard, Fault, FaultCause, SafetyConfig, SafetyMonitor
from nmbc.runtime.stats import DurationStats, DurationSummary

__all__ = ["LoopConfig", "LoopReport", "LoopStatus", "RealtimeLoop"]

log = logging.getLogger(__name__)

_RING = 256  # excitations and angle frames kept for matching by time


@dataclass(frozen=True)
class LoopConfig:
    """Timing settings of the loop.

    Attributes
    ----------
    rate_hz
        Tick rate of the command (1 kHz, the low-level controller's rate).
    model_rate_hz
        Fixed model rate in Hz, or ``None`` to run the model once per new joint-angle frame.
    sync_timeout_s
        How long a joint-angle frame waits for the EMG sample of its time before the model
        runs with the latest EMG available (counted in ``LoopReport.stale_emg_frames``). EMG
        and angles come on separate connections; on a loaded machine one can trail the other
        by several milliseconds. Half the default watchdog.
    startup_timeout_s
        How long to wait for the first sample of every input before the watchdog starts.
    max_model_steps_per_tick
        Frames processed in one tick at most (a backlog is worked off over several ticks).
    gc_freeze
        Freeze and disable the garbage collector during :meth:`RealtimeLoop.run`.
    switch_interval_s
        ``sys.setswitchinterval`` during the run, so the loop thread gets the GIL back quickly
        from the recorder and status threads (``None`` leaves it alone).
    status_interval_s
        How often :attr:`RealtimeLoop.status` is refreshed.
    discard_backlog
        Drop the samples waiting in the sources when :meth:`RealtimeLoop.run` starts (those
        that arrived while the stages were being built): estimates from them would be late and
        the assistance would refuse them as stale. Counted in ``LoopReport.discarded_at_start``.
    warm_up_s
        Wake this long before each tick, run the tick's code on scratch data (no state of the
        run changes, see :meth:`RealtimeLoop.warm_up`) and spin to the deadline (0: sleep to
        the deadline; at most half a period is used). After a sleep the machine's caches and
        TLB no longer hold the loop's code: on the shared VM the first call of a 0.6 µs
        function then took 20-30 µs.
    command_path
        ``"python"``: each tick runs in this thread (:meth:`RealtimeLoop.tick`). ``"compiled"``:
        the command part of every tick (assistance, guard, command outlet, simulated actuator)
        runs in compiled code without the GIL in a thread of its own
        (:mod:`nmbc.runtime._command`), while this thread runs the input part (pulls, checks,
        EMG stage, model, watchdog, recording) every period. Needs the control stage's
        assistance and simulated actuator (``components.build_assistance`` /
        ``build_actuator``), LSL outlets (or none) and the real clock; the arithmetic is the
        same.
    compiled_spin_s
        The compiled command thread wakes this long before each deadline and busy-waits the
        rest (at most half a period). A vCPU that is busy is not taken away by the
        hypervisor as readily as one that sleeps: in four interleaved pairs of runs, 500 µs
        missed 0.16-0.34 % of deadlines where 100 µs missed 0.09-1.14 % (one run of each
        with a noisy machine: 3-4 %). Costs half a core.
    compiled_model
        With ``command_path="compiled"`` and a model that offers its buffers
        (``ModelStepper.compiled_parts``, the EMG-driven model): the command thread also
        steps the model, on the frames this thread has pulled, checked and put through the
        EMG stage, and uses each estimate at its next deadline once a gate with the safety
        monitor's estimate check (finite, no jump) has passed it; this thread then records,
        publishes and checks it. ``False``, a model without them or ``model_rate_hz``: the
        model steps in this thread.
    compiled_model_warm_s
        While the command thread spins before a deadline it runs the model's step on the
        last frame, uncommitted, this often (0: never): a step whose code and data were last
        used a frame (10 ms) before took 3-8 times as long on the shared VM.
    linger_s
        When the run ends, the command outlet keeps publishing (the ramp to zero, then zeros)
        this long before the outlets close, so that subscribers receive the zero (liblsl drops
        what it has not sent when an outlet is destroyed).
    """

    rate_hz: float = 1000.0
    model_rate_hz: float | None = None
    sync_timeout_s: float = 0.025
    startup_timeout_s: float = 5.0
    max_model_steps_per_tick: int = 4
    gc_freeze: bool = True
    switch_interval_s: float | None = 1e-4
    status_interval_s: float = 0.25
    discard_backlog: bool = True
    warm_up_s: float = 300e-6
    command_path: str = "python"
    compiled_spin_s: float = 500e-6
    compiled_model: bool = True
    compiled_model_warm_s: float = 50e-6
    linger_s: float = 0.2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.linger_s) and 0.0 <= self.linger_s <= 5.0):
            raise ConfigError(f"linger_s must be between 0 and 5 s, got {self.linger_s}")
        if not (math.isfinite(self.compiled_model_warm_s) and self.compiled_model_warm_s >= 0):
            raise ConfigError(
                f"compiled_model_warm_s must be a number >= 0, got {self.compiled_model_warm_s}"
            )
        if self.command_path not in ("python", "compiled"):
            raise ConfigError(
                f"command_path must be 'python' or 'compiled', got {self.command_path!r}"
            )
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"rate_hz must be a positive number, got {self.rate_hz}")
        if self.model_rate_hz is not None and not (
            math.isfinite(self.model_rate_hz) and 0 < self.model_rate_hz <= self.rate_hz
        ):
            raise ConfigError(
                f"model_rate_hz must be in (0, rate_hz={self.rate_hz:g}], got {self.model_rate_hz}"
            )
        if self.max_model_steps_per_tick < 1:
            raise ConfigError("max_model_steps_per_tick must be at least 1")
        if not (math.isfinite(self.compiled_spin_s) and self.compiled_spin_s >= 0.0):
            raise ConfigError(f"compiled_spin_s must be >= 0, got {self.compiled_spin_s}")
        if not (math.isfinite(self.warm_up_s) and self.warm_up_s >= 0.0):
            raise ConfigError(f"warm_up_s must be a number >= 0, got {self.warm_up_s}")


@dataclass(frozen=True)
class LoopStatus:
    """A snapshot for a live display (refreshed every ``status_interval_s``)."""

    elapsed_s: float
    ticks: int
    rate_hz: float
    missed: int
    missed_fraction: float
    latency_p50_ms: float
    latency_p99_ms: float
    model_p99_us: float
    model_updates: int
    tripped: bool
    n_faults: int
    last_fault: str
    command: tuple[float, ...]
    biological: tuple[float, ...]
    stopping: bool


@dataclass(frozen=True)
class LoopReport:
    """What a run did and how well it kept time.

    Attributes
    ----------
    duration_s
        From the first tick to the last, s.
    ticks
        Ticks run.
    rate_hz, target_rate_hz
        Achieved (ticks / duration) and requested tick rates.
    missed_deadlines
        Ticks that ended after their deadline, plus slots skipped after an overrun.
    missed_fraction
        ``missed_deadlines / (ticks + skipped_ticks)``.
    skipped_ticks
        Slots skipped after overruns.
    tick, model, latency, wake_late
        Durations (s): work per tick; one model step; newest input time stamp to command;
        wake-up after the scheduled start.
    model_updates, model_rate_hz, model_mode
        Estimates made, their mean rate, and how the model was scheduled.
    samples
        Per input stream: samples received and samples judged missing.
    faults
        Every fault, in order.
    tripped_at_end
        Whether the command was latched to zero at the end.
    stopped_by
        ``"duration"``, ``"SIGINT"``, ``"SIGTERM"``, ``"request"``...
    ramp_down_s
        Time from the stop request to a zero command.
    resets
        Fault resets accepted.
    stale_emg_frames
        Joint-angle frames estimated with an EMG sample older than their own time (the EMG of
        their time had not arrived within ``sync_timeout_s``).
    discarded_at_start
        Samples waiting in the sources when the run started, dropped (``discard_backlog``).
    """

    duration_s: float
    ticks: int
    rate_hz: float
    target_rate_hz: float
    missed_deadlines: int
    missed_fraction: float
    skipped_ticks: int
    tick: DurationSummary
    model: DurationSummary
    latency: DurationSummary
    wake_late: DurationSummary
    model_updates: int
    model_rate_hz: float
    model_mode: str
    samples: dict[str, dict[str, int]]
    faults: tuple[Fault, ...]
    tripped_at_end: bool
    stopped_by: str
    ramp_down_s: float
    resets: int = 0
    stale_emg_frames: int = 0
    discarded_at_start: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (durations in µs for compute, ms for latency)."""
        return {
            "duration_s": self.duration_s,
            "ticks": self.ticks,
            "rate_hz": self.rate_hz,
            "target_rate_hz": self.target_rate_hz,
            "missed_deadlines": self.missed_deadlines,
            "missed_percent": 100.0 * self.missed_fraction,
            "skipped_ticks": self.skipped_ticks,
            "tick_compute": self.tick.to_dict(1e6, "us"),
            "model_compute": self.model.to_dict(1e6, "us"),
            "latency": self.latency.to_dict(1e3, "ms"),
            "wake_late": self.wake_late.to_dict(1e6, "us"),
            "model_updates": self.model_updates,
            "model_rate_hz": self.model_rate_hz,
            "model_mode": self.model_mode,
            "samples": self.samples,
            "faults": [f.to_dict() for f in self.faults],
            "tripped_at_end": self.tripped_at_end,
            "stopped_by": self.stopped_by,
            "ramp_down_s": self.ramp_down_s,
            "resets": self.resets,
            "stale_emg_frames": self.stale_emg_frames,
            "discarded_at_start": self.discarded_at_start,
            **self.extra,
        }


def _validated(safety: SafetyConfig | None) -> SafetyConfig:
    """The settings validated again: ``model_copy(update=...)`` skips pydantic's checks, and a
    limit or threshold out of its bounds must not reach the guard that way."""
    if safety is None:
        return SafetyConfig()
    try:
        return SafetyConfig.model_validate(safety.model_dump())
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(x) for x in first["loc"])
        raise ConfigError(
            f"safety settings: {loc}: {first['msg']} (got {first.get('input')!r})"
        ) from None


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
        Inputs (LSL inlets, or doubles). ``emg_source.channel_names`` must equal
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
    """

    def __init__(
        self,
        *,
        emg_source: SampleSource,
        angle_source: SampleSource,
        emg_stage: EmgStage,
        model: TorqueModel,
        assistance: Assistance,
        clock: Clock | None = None,
        config: LoopConfig | None = None,
        safety: SafetyConfig | None = None,
        biological_sink: SampleSink | None = None,
        command_sink: SampleSink | None = None,
        actuator: Actuator | None = None,
        actuator_sink: SampleSink | None = None,
        recorder: RecordingWriter | None = None,
    ) -> None:
        self.emg_source = emg_source
        self.angle_source = angle_source
        self.emg_stage = emg_stage
        self.model = model
        self.assistance = assistance
        self.clock: Clock = clock or MonotonicClock()
        self.config = config or LoopConfig()
        self.safety_config = _validated(safety)
        self.biological_sink = biological_sink
        self.command_sink = command_sink
        self.actuator = actuator
        self.actuator_sink = actuator_sink
        self.recorder = recorder

        emg_names = tuple(emg_source.channel_names)
        if tuple(emg_stage.channel_names) != emg_names:
            raise ConfigError(
                "EMG stage channels "
                f"({', '.join(emg_stage.channel_names)}) differ from the EMG stream's "
                f"({', '.join(emg_names)}); open the stream with the stage's channel names"
            )
        self._exc_idx = _index(tuple(model.channel_names), emg_names, "EMG channel(s)", "model")
        self._ang_idx = _index(
            tuple(model.coordinate_names),
            tuple(angle_source.channel_names),
            "joint angle(s)",
            "model",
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
            self._act_ang_idx = _index(
                self.dof_names, tuple(angle_source.channel_names), "joint angle(s)", "actuator"
            )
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
            angle_source.name,
            tuple(angle_source.channel_names),
            angle_source.nominal_rate,
            kind="angles",
        )
        # Connection events of the sources (LslSource.events; doubles have none).
        # (The sources' own lists: a source appends, the loop takes out.)
        self._emg_events: list[Any] = _events_of(emg_source)
        self._angle_events: list[Any] = _events_of(angle_source)
        self._rec: dict[str, StreamRecorder] = {}
        if recorder is not None:
            self._open_recording(recorder)

        n_exc = len(emg_names)
        n_ang = len(angle_source.channel_names)
        self._exc_ts = np.full(_RING, -math.inf)
        self._exc_val = np.zeros((_RING, n_exc))
        self._exc_head = -1  # index of the newest excitation
        self._ang_ts = np.zeros(_RING)
        self._ang_val = np.zeros((_RING, n_ang))
        self._ang_arrival = np.zeros(_RING)
        self._ang_read = 0  # frames [read, write) wait for the model
        self._ang_write = 0
        self._latest_angles = np.full(n_ang, np.nan)
        self._latest_angle_ts = -math.inf
        self._prev_model_ts = math.nan
        emg_rate = emg_source.nominal_rate
        self._sync_tol = min(0.5 / emg_rate, 1e-3) if emg_rate > 0 else 5e-4
        self._emg_period = 1.0 / emg_rate if emg_rate > 0 else 0.0
        self._model_dt_nominal = (
            1.0 / angle_source.nominal_rate if angle_source.nominal_rate > 0 else math.nan
        )
        self._biological = np.zeros(len(self.dof_names))
        self._torques = np.zeros(len(model.dof_names))
        self._have_estimate = False
        self._estimate_input_time = -math.inf
        self._exc_for_model = np.zeros(len(model.channel_names))
        self._ang_for_model = np.zeros(len(model.coordinate_names))

        self.tick_stats = DurationStats()
        self.model_stats = DurationStats()
        self.model_cpu_stats = DurationStats()
        self.latency_stats = DurationStats()
        self.wake_stats = DurationStats()
        self.ticks = 0
        self.missed = 0
        self.skipped = 0
        self.model_updates = 0
        self.stale_emg_frames = 0
        self.resets = 0
        self._assist_tripped = False
        self._stop_requested: str | None = None
        self._reset_requested = False
        self._model_error_logged = False
        # The compiled path's model queue while it runs (None: the model steps here).
        self._model_queue: dict[str, Any] | None = None
        self.model_frames_dropped = 0
        self._stage_errors_logged: set[str] = set()
        self._zero_target = np.zeros(len(self.dof_names))
        self._next_model_time = -math.inf
        self.status: LoopStatus | None = None
        self.last_reset: tuple[float, bool, str] | None = None
        self._model_warmer: Any = None
        self._warmers, self._input_warmers = self._collect_warmers()
        if self.config.command_path == "compiled":
            self._compile_command_path()
        if self.config.gc_freeze:
            gc.collect()  # now, before the run, rather than when run() starts

    # ------------------------------------------------------------------ setup
    def _collect_warmers(self) -> tuple[list[Any], list[Any]]:
        """The calls :meth:`warm_up` makes (each touches a stage's code on scratch data), and
        those of them that belong to the input part of a tick (:meth:`tick_inputs`)."""
        inputs_rec = ("emg", "angles", "excitations", "torque_biological")
        input_objs = (
            self.emg_source,
            self.angle_source,
            self.emg_stage,
            self.biological_sink,
            self.safety,
            *(r for k, r in self._rec.items() if k in inputs_rec),
        )
        command_objs = (
            self.assistance,
            self.actuator,
            self.command_sink,
            self.actuator_sink,
            *(r for k, r in self._rec.items() if k not in inputs_rec),
        )
        inputs: list[Any] = []
        warmers: list[Any] = []
        for objs, also in ((input_objs, inputs), (command_objs, None)):
            for obj in objs:
                f = getattr(obj, "warm_up", None) if obj is not None else None
                if callable(f):
                    warmers.append(f)
                    if also is not None:
                        also.append(f)
        # The model: a frame computed and not committed (``try_step``), on the last inputs.
        try_step = getattr(self.model, "try_step", None)
        if callable(try_step):
            dt = self._model_dt_nominal
            dt = 0.01 if dt != dt else dt
            exc, ang = self._exc_for_model, self._ang_for_model

            def model_warm_up() -> None:
                try_step(exc, ang, dt)

            warmers.append(model_warm_up)
            inputs.append(model_warm_up)
            self._model_warmer = model_warm_up
        # The guard and the statistics: twins of the same classes.
        guard = CommandGuard(len(self.dof_names), self.guard.limit, self.guard.rate_limit, 1.0)
        stats = DurationStats()
        zero = self._zero_target
        warmers.append(lambda: guard.step(zero))
        warmers.append(lambda: stats.add(1e-5))
        return warmers, inputs

    def warm_up(self, inputs_only: bool = False) -> None:
        """Run each stage's code on scratch data, changing no state of the run.

        Called in the idle time before each tick (``LoopConfig.warm_up_s``): after a sleep,
        the first call of a function is 10-40 times slower than the next on the shared VM
        (caches and TLB were taken by other work), and a tick makes tens of such calls. A
        stage takes part by having a ``warm_up()`` method (sources, sinks, recorder streams,
        the assistance and the simulated actuator have one); the model by having
        ``try_step`` (a frame computed, not committed). ``inputs_only``: only the stages of
        :meth:`tick_inputs` (the compiled command path's input thread). A warm-up that raises
        is dropped and logged once: it must never stop the loop.
        """
        for f in tuple(self._input_warmers if inputs_only else self._warmers):
            try:
                f()
            except Exception:
                log.exception("warm-up call %r failed; dropped", f)
                self._warmers = [g for g in self._warmers if g is not f]
                self._input_warmers = [g for g in self._input_warmers if g is not f]

    def _open_recording(self, recorder: RecordingWriter) -> None:
        e, a = self.emg_source, self.angle_source
        meta_e = {"source": e.name, **getattr(e, "recording_meta", {})}
        meta_a = {"source": a.name, **getattr(a, "recording_meta", {})}
        self._rec["emg"] = recorder.add_stream(
            "emg", e.channel_names, kind="input", nominal_rate=e.nominal_rate, meta=meta_e
        )
        self._rec["angles"] = recorder.add_stream(
            "angles",
            a.channel_names,
            kind="input",
            nominal_rate=a.nominal_rate,
            units=["m" if c.endswith(("_tx", "_ty", "_tz")) else "rad" for c in a.channel_names],
            meta=meta_a,
        )
        self._rec["excitations"] = recorder.add_stream(
            "excitations", self.emg_stage.channel_names, kind="output", nominal_rate=e.nominal_rate
        )
        self._rec["torque_biological"] = recorder.add_stream(
            "torque_biological",
            self.model.dof_names,
            kind="output",
            units="N.m",
            meta={"timestamp": "time stamp of the joint-angle frame estimated"},
        )
        self._rec["command"] = recorder.add_stream(
            "command",
            self.dof_names,
            kind="output",
            nominal_rate=self.config.rate_hz,
            units="N.m",
            meta={"timestamp": "publication time"},
        )
        if self.actuator is not None:
            self._rec["actuator"] = recorder.add_stream(
                "actuator",
                self.dof_names,
                kind="output",
                nominal_rate=self.config.rate_hz,
                units="N.m",
            )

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
        # 1. EMG in, EMG stage.
        vals, ts = self.emg_source.pull()
        if self._emg_events:
            self._source_events(self.emg_source.name, self._emg_events, now)
        if ts.shape[0]:
            if "emg" in self._rec:
                self._rec["emg"].append_chunk(ts, now, vals)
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
                if "excitations" in self._rec:
                    self._rec["excitations"].append_chunk(ts, now, exc)
                safety.check_excitations(self.emg_stage.channel_names, exc, ts, now)
                for i in range(ts.shape[0]):
                    h = (self._exc_head + 1) % _RING
                    self._exc_ts[h] = ts[i]
                    self._exc_val[h] = exc[i]
                    self._exc_head = h
        # 2. Angles in.
        vals, ts = self.angle_source.pull()
        if self._angle_events:
            self._source_events(self.angle_source.name, self._angle_events, now)
        if ts.shape[0]:
            if "angles" in self._rec:
                self._rec["angles"].append_chunk(ts, now, vals)
            good = safety.check_samples(self.angle_source.name, vals, ts, now)
            for i in range(ts.shape[0]):
                if not good[i]:
                    continue
                self._latest_angles[:] = vals[i]
                self._latest_angle_ts = float(ts[i])
                if self.config.model_rate_hz is None:
                    if self._ang_write - self._ang_read >= _RING:
                        self._ang_read += 1  # drop the oldest waiting frame
                    w = self._ang_write % _RING
                    self._ang_ts[w] = ts[i]
                    self._ang_val[w] = vals[i]
                    self._ang_arrival[w] = now
                    self._ang_write += 1
        # 3. Model.
        return self._run_model(now)

    def tick_command(self, now: float, newest_input: float | None = None) -> None:
        """Resets, watchdog, assistance, guard, command and actuator: the 1 kHz part.

        ``newest_input``: the newest input time stamp of an estimate made since the last
        command (for the latency), or ``None``.
        """
        safety = self.safety
        # 4. Reset requests, then the command.
        if self._reset_requested:
            self._reset_requested = False
            if self._do_reset(now):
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
        if "command" in self._rec:
            self._rec["command"].append(t_pub, t_pub, cmd)
        if newest_input is not None:
            self.latency_stats.add(t_pub - newest_input)
        # 5. Actuator (once the ankle angles are known: they are its load's position).
        if self.actuator is not None and self._latest_angle_ts > -math.inf:
            q = self._latest_angles[self._act_ang_idx]
            try:
                measured = self.actuator.step(cmd, q, self.period)
            except Exception as err:
                self._stage_failed(now, "actuator", err, None)
                return
            if self.actuator_sink is not None:
                self.actuator_sink.push(measured, t_pub)
            if "actuator" in self._rec:
                self._rec["actuator"].append(t_pub, t_pub, measured)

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

    def _excitation_at(self, t: float) -> tuple[np.ndarray, float] | None:
        h = self._exc_head
        if h < 0:
            return None
        for back in range(_RING):
            j = (h - back) % _RING
            if self._exc_ts[j] == -math.inf:
                break
            if self._exc_ts[j] <= t + self._sync_tol:
                return self._exc_val[j], float(self._exc_ts[j])
        # Every kept excitation is newer than t: use the oldest one kept.
        j = (h + 1) % _RING if self._exc_ts[(h + 1) % _RING] > -math.inf else 0
        return self._exc_val[j], float(self._exc_ts[j])

    def _run_model(self, now: float) -> float | None:
        newest: float | None = None
        if self._exc_head < 0:
            return None
        newest_exc_ts = float(self._exc_ts[self._exc_head])
        if self.config.model_rate_hz is None:
            steps = 0
            while self._ang_read < self._ang_write and steps < self.config.max_model_steps_per_tick:
                r = self._ang_read % _RING
                t_a = float(self._ang_ts[r])
                waited = now - self._ang_arrival[r]
                if newest_exc_ts < t_a - self._sync_tol and waited < self.config.sync_timeout_s:
                    break  # its EMG is not here yet
                found = self._excitation_at(t_a)
                assert found is not None
                exc, t_e = found
                if t_e < t_a - self._sync_tol - self._emg_period:
                    self.stale_emg_frames += 1
                dt = self._model_dt_nominal
                if dt != dt:  # irregular stream: from time stamps
                    prev = self._prev_model_ts
                    self._prev_model_ts = t_a
                    if prev != prev:
                        # Its first frame only starts the model's clock: a step of 0 s is no
                        # step (the model refuses it with NaN, which would latch a fault).
                        self._ang_read += 1
                        continue
                    dt = min(max(t_a - prev, 0.0), 0.1)
                newest = max(t_a, t_e)
                self._estimate(exc, self._ang_val[r], dt, t_a, now, newest)
                self._ang_read += 1
                steps += 1
        else:
            if now >= self._next_model_time and self._latest_angle_ts > -math.inf:
                period = 1.0 / self.config.model_rate_hz
                if self._next_model_time == -math.inf or now - self._next_model_time > period:
                    self._next_model_time = now
                self._next_model_time += period
                newest = max(self._latest_angle_ts, newest_exc_ts)
                self._estimate(
                    self._exc_val[self._exc_head],
                    self._latest_angles,
                    period,
                    self._latest_angle_ts,
                    now,
                    newest,
                )
        return newest

    def _estimate(
        self,
        exc: np.ndarray,
        angles: np.ndarray,
        dt: float,
        t_sample: float,
        now: float,
        newest_input: float,
    ) -> None:
        np.take(exc, self._exc_idx, out=self._exc_for_model)
        np.take(angles, self._ang_idx, out=self._ang_for_model)
        if self._model_queue is not None:
            self._queue_model_frame(dt, t_sample, newest_input)
            return
        t0 = time.perf_counter()
        c0 = time.thread_time()
        try:
            torques = np.asarray(
                self.model.step(self._exc_for_model, self._ang_for_model, dt), dtype=float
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
                sample_time=t_sample,
            )
            return
        self.model_stats.add(time.perf_counter() - t0)
        # CPU time of this thread too: the wall time above also counts time the thread did
        # not run (preempted, or the VM's CPU taken by the hypervisor).
        self.model_cpu_stats.add(time.thread_time() - c0)
        self._use_estimate(torques, t_sample, now, newest_input)

    def _queue_model_frame(self, dt: float, t_sample: float, newest_input: float) -> None:
        """The compiled path: hand the frame (``_exc_for_model``/``_ang_for_model``) to the
        command thread, which steps the model (see :meth:`_collect_model_results`)."""
        from nmbc.runtime import _command as cmdk

        q = self._model_queue
        assert q is not None
        i_ = q["i"]
        w = int(i_[cmdk.I_JOB_WRITE])
        if w - q["read"] >= cmdk.N_JOBS:
            # N_JOBS frames wait for the command thread or for their results to be read
            # (slots are reused only then): it is stalled, so this frame is lost (counted; the
            # estimate ages, and the assistance's input-age check zeroes the command).
            self.model_frames_dropped += 1
            return
        row = q["jobs"][w % cmdk.N_JOBS]
        row[cmdk.J_T_SAMPLE] = t_sample
        row[cmdk.J_DT] = dt
        row[cmdk.J_NEWEST] = newest_input
        n_ch = self._exc_for_model.shape[0]
        row[cmdk.J_DATA : cmdk.J_DATA + n_ch] = self._exc_for_model
        row[cmdk.J_DATA + n_ch : cmdk.J_DATA + n_ch + self._ang_for_model.shape[0]] = (
            self._ang_for_model
        )
        i_[cmdk.I_JOB_WRITE] = w + 1  # after the row: x86-64 keeps the stores in order

    def _collect_model_results(self) -> None:
        """The compiled path: the estimates the command thread made since the last call →
        statistics, the safety monitor's check (which records a fault the kernel's gate has
        already acted on), the biological outlet and the recording."""
        from nmbc.runtime import _command as cmdk

        q = self._model_queue
        assert q is not None
        done = int(q["i"][cmdk.I_JOB_DONE])
        results, nd = q["results"], len(self.model.dof_names)
        for r in range(q["read"], done):
            row = results[r % cmdk.N_JOBS]
            self.model_stats.add(float(row[cmdk.Q_WALL]))
            self.model_cpu_stats.add(float(row[cmdk.Q_CPU]))
            torques = row[cmdk.Q_TORQUE : cmdk.Q_TORQUE + nd].copy()
            self._use_estimate(
                torques,
                float(row[cmdk.Q_T_SAMPLE]),
                float(row[cmdk.Q_DONE]),
                float(row[cmdk.Q_NEWEST]),
            )
        q["read"] = done

    def _use_estimate(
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

    def _do_reset(self, now: float) -> bool:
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
    @contextlib.contextmanager
    def _signals(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        names = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}
        old = {}

        def stop(signum: int, frame: object) -> None:
            self.request_stop(names.get(signum, str(signum)))

        def reset(signum: int, frame: object) -> None:
            self.request_reset()

        for sig in names:
            old[sig] = signal.signal(sig, stop)
        if hasattr(signal, "SIGUSR1"):
            old[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, reset)
        try:
            yield
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)

    @contextlib.contextmanager
    def _running(self) -> Iterator[None]:
        """What both run paths hold while they run: the signal handlers, the quiet runtime
        (GC, switch interval) and real-time priority for the recorder's writer thread."""
        helpers = [] if self.recorder is None else [self.recorder.thread_id]
        with (
            self._signals(),
            self._quiet_runtime(),
            helper_threads_realtime([t for t in helpers if t is not None]),
        ):
            yield

    @contextlib.contextmanager
    def _quiet_runtime(self) -> Iterator[None]:
        gc_was = gc.isenabled()
        old_switch = sys.getswitchinterval()
        if self.config.gc_freeze:
            # No full collection here: after a JIT compile the heap is large and a collection
            # can take seconds while the streams keep coming (it is done in the constructor).
            # What is garbage now stays frozen: a one-time cost in memory, not in time.
            gc.freeze()
            gc.disable()
        if self.config.switch_interval_s is not None:
            sys.setswitchinterval(self.config.switch_interval_s)
        try:
            yield
        finally:
            sys.setswitchinterval(old_switch)
            if self.config.gc_freeze:
                gc.unfreeze()
                if gc_was:
                    gc.enable()

    def _status(self, now: float, start: float) -> LoopStatus:
        elapsed = now - start
        lat = self.latency_stats
        last = self.safety.faults[-1] if self.safety.faults else None
        return LoopStatus(
            elapsed_s=elapsed,
            ticks=self.ticks,
            rate_hz=self.ticks / elapsed if elapsed > 0 else math.nan,
            missed=self.missed,
            missed_fraction=self.missed / max(1, self.ticks + self.skipped),
            latency_p50_ms=lat.percentile(50) * 1e3,
            latency_p99_ms=lat.percentile(99) * 1e3,
            model_p99_us=self.model_stats.percentile(99) * 1e6,
            model_updates=self.model_updates,
            tripped=self.safety.tripped,
            n_faults=len(self.safety.faults),
            last_fault="" if last is None else f"{last.cause}: {last.detail}",
            command=tuple(float(c) for c in self.guard.command),
            biological=tuple(float(b) for b in self._biological),
            stopping=self._stop_requested is not None,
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
        clock = self.clock
        prepare = getattr(clock, "prepare", None)
        if callable(prepare):
            prepare()
        cfg = self.config
        period = self.period
        ramp_limit = self.safety_config.limit_nm / self.safety_config.rate_limit_nm_s + 0.1
        stop_time: float | None = None
        ramp_down = 0.0
        if cfg.command_path == "compiled":
            return self._run_compiled(duration, close=close)
        discarded = self._start_inputs()
        try:
            with self._running():
                start = clock.now()
                if self.recorder is not None:
                    self.recorder.event("start", start, rate_hz=cfg.rate_hz)
                armed = False
                next_status = start
                next_gc = start + 1.0
                t_next = start
                warm = min(cfg.warm_up_s, 0.5 * period)
                recorder = self.recorder
                next_kick = start
                spin_until = getattr(clock, "spin_until", clock.sleep_until)
                while True:
                    if warm > 0.0:
                        # Wake early, warm the tick's code up, then spin (a sleep would let
                        # the caches go cold again).
                        clock.sleep_until(t_next - warm)
                        if t_next - clock.now() > 0.25 * warm:
                            self.warm_up()
                        spin_until(t_next)
                    else:
                        clock.sleep_until(t_next)
                    t_wake = clock.now()
                    self.wake_stats.add(t_wake - t_next)
                    if not armed:
                        armed = self._arm_when_ready(t_wake, start)
                    if duration is not None and t_wake - start >= duration:
                        self.request_stop("duration")
                    if self._stop_requested is not None and stop_time is None:
                        stop_time = t_wake
                        log.info("stopping (%s): ramping the command to zero", self._stop_requested)
                    self.tick(t_wake)
                    t_done = clock.now()
                    self.tick_stats.add(t_done - t_wake)
                    self.ticks += 1
                    if t_done > t_next + period:
                        self.missed += 1
                    t_next += period
                    if t_done > t_next:
                        behind = int((t_done - t_next) / period) + 1
                        t_next += behind * period
                        self.skipped += behind
                        self.missed += behind
                    if recorder is not None and t_done >= next_kick:
                        # The writer gathers records (with the GIL) now, while this thread
                        # sleeps, not in the middle of a tick.
                        recorder.kick()
                        next_kick = t_done + recorder.flush_interval
                    if stop_time is not None and (
                        self.guard.at_zero or t_done - stop_time > ramp_limit
                    ):
                        ramp_down = t_done - stop_time
                        break
                    if t_done >= next_status:
                        self.status = self._status(t_done, start)
                        next_status = t_done + cfg.status_interval_s
                    elif cfg.gc_freeze and t_done >= next_gc and t_next - t_done > 0.5 * period:
                        gc.collect(0)  # young objects only, in idle time
                        next_gc = t_done + 1.0
                end = clock.now()
                self.status = self._status(end, start)
        except BaseException:
            if close:
                self._close()
                if self.recorder is not None:
                    self.recorder.close()
            raise
        if close:
            self._close()
        extra = {"model_compute_cpu": self.model_cpu_stats.summary().to_dict(1e6, "us")}
        return self._finish(start, end, ramp_down, discarded, extra, close=close)

    def _finish(
        self,
        start: float,
        end: float,
        ramp_down: float,
        discarded: int,
        extra: dict[str, Any],
        *,
        close: bool,
    ) -> LoopReport:
        """The run's report, with the stop recorded (and the recording closed with it)."""
        cfg = self.config
        elapsed = max(end - start, 1e-12)
        mode = (
            "each joint-angle frame"
            if cfg.model_rate_hz is None
            else f"fixed {cfg.model_rate_hz:g} Hz"
        )
        report = LoopReport(
            duration_s=elapsed,
            ticks=self.ticks,
            rate_hz=self.ticks / elapsed,
            target_rate_hz=cfg.rate_hz,
            missed_deadlines=self.missed,
            missed_fraction=self.missed / max(1, self.ticks + self.skipped),
            skipped_ticks=self.skipped,
            tick=self.tick_stats.summary(),
            model=self.model_stats.summary(),
            latency=self.latency_stats.summary(),
            wake_late=self.wake_stats.summary(),
            model_updates=self.model_updates,
            model_rate_hz=self.model_updates / elapsed,
            model_mode=mode,
            samples=self.safety.stream_counts(),
            faults=tuple(self.safety.faults),
            tripped_at_end=self.safety.tripped,
            stopped_by=self._stop_requested or "end",
            ramp_down_s=ramp_down,
            resets=self.resets,
            stale_emg_frames=self.stale_emg_frames,
            discarded_at_start=discarded,
            extra=extra,
        )
        if self.recorder is not None:
            self.recorder.event("stop", end, reason=report.stopped_by)
            if close:
                self.recorder.close(summary=report.to_dict())
        return report

    def _arm_when_ready(self, now: float, start: float) -> bool:
        """Start the watchdog once every input has sent a sample (or after
        ``startup_timeout_s``); returns whether it is armed."""
        counts = self.safety.stream_counts()
        if all(c["samples"] > 0 for c in counts.values()) or (
            now - start >= self.config.startup_timeout_s
        ):
            self.safety.arm(now)
            return True
        return False

    # ------------------------------------------------------- compiled command path
    def _compiled_setup(self) -> dict[str, Any]:
        """What :func:`nmbc.runtime._command.command_loop` needs, or a ConfigError naming the
        stage that cannot run compiled."""
        import platform

        from nmbc.runtime import _command as cmdk

        if platform.machine().lower() not in ("x86_64", "amd64"):
            raise ConfigError(
                "command_path='compiled' relies on x86-64's store order (nmbc.runtime._command); "
                f"this machine is {platform.machine()}: use command_path='python'"
            )
        n = len(self.dof_names)
        if n > cmdk.N_MAX_DOFS:
            raise ConfigError(f"command_path='compiled' takes at most {cmdk.N_MAX_DOFS} DOFs")
        if not isinstance(self.clock, MonotonicClock):
            raise ConfigError("command_path='compiled' needs the real clock (MonotonicClock)")
        parts = getattr(self.assistance, "compiled_parts", None)
        if not callable(parts):
            raise ConfigError(
                "command_path='compiled' needs the control stage's assistance "
                f"(components.build_assistance), not {type(self.assistance).__name__}"
            )
        a_p, a_s, a_back = parts()
        act: dict[str, Any] | None = None
        if self.actuator is not None:
            act_parts = getattr(self.actuator, "compiled_parts", None)
            if not callable(act_parts):
                raise ConfigError(
                    "command_path='compiled' needs the simulated actuator of "
                    f"components.build_actuator, not {type(self.actuator).__name__}"
                )
            act = act_parts()
        handles = []
        for what, sink in (("command", self.command_sink), ("actuator", self.actuator_sink)):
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
        if act is None:  # typed placeholders: the kernel never touches them
            z1, z2 = np.zeros((n, 1)), np.zeros((n, 2, 2))
            act = {
                "c_p": z1, "c_s": z1.copy(), "p_pp": z1.copy(), "p_ad": z2, "p_bd": z2.copy(),
                "p_cbar": z2.copy(), "p_dbar": z2.copy(), "p_x": z1.copy(),
                "p_pending": z1.copy(), "p_out": z1.copy(), "p_theta": np.zeros(n), "fs": 1.0,
                "q0": np.zeros(n), "rel": np.zeros(n), "target": np.zeros(n),
                "pos": np.zeros(n), "inc": np.zeros(n), "intervals": np.zeros(cmdk.N_INTERVALS),
                "ai": np.zeros(cmdk.AI_N, dtype=np.int64), "act_out": np.zeros(n),
                "write_back": None,
            }  # fmt: skip
            has_act = False
        else:
            has_act = True
        try:
            push = cmdk.lsl_push_function()
        except ImportError:  # no pylsl: no outlet either, the kernel never pushes
            push = cmdk.null_push_function()
        model = self._compiled_model_parts()
        n_ch, n_c = self._exc_for_model.shape[0], self._ang_for_model.shape[0]
        nd = len(self.model.dof_names)
        job_cols, result_cols = cmdk.J_DATA + n_ch + n_c, cmdk.Q_TORQUE + nd
        rows, cols = 4096, cmdk.R_CMD + 2 * n
        buf, i_, f, ring = cmdk.new_shared(rows, cols, job_cols, result_cols)
        jobs, results = cmdk.model_views(buf, rows, cols, job_cols, result_cols)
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
            has_model = False
        else:
            has_model = True
        f[cmdk.F_JUMP] = self.safety_config.estimate_jump_nm
        f[cmdk.F_MODEL_TIME] = model["time"]
        f[cmdk.F_MODEL_WARM] = self.config.compiled_model_warm_s
        f[cmdk.F_MODEL_MARGIN] = 0.15 * self.period
        f[cmdk.F_PERIOD] = self.period
        f[cmdk.F_SPIN] = min(self.config.compiled_spin_s, 0.5 * self.period)
        f[cmdk.F_LIMIT] = self.guard.limit
        f[cmdk.F_MAX_STEP] = self.guard.max_step
        safety = self.safety_config
        f[cmdk.F_RAMP_LIMIT] = safety.limit_nm / safety.rate_limit_nm_s + 0.1
        cmd = np.array(self.guard.command, dtype=float)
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
            np.asarray(self._dof_idx, dtype=np.int64),
        )  # fmt: skip
        return {
            "args": args, "f": f, "i": i_, "ring": ring, "cmd": cmd, "n": n,
            "write_back": [w for w in (a_back, act["write_back"]) if w is not None],
            "has_act": has_act, "has_model": has_model, "jobs": jobs, "results": results,
            "model_write_back": model["write_back"],
            "outlet_args": len(head),  # where the two outlet handles are in args
        }  # fmt: skip

    def _compiled_model_parts(self) -> dict[str, Any] | None:
        """The model's buffers for the compiled path to step it on, or ``None`` (the model
        then steps in this thread): the stepper must offer them (``compiled_parts``) and the
        model must run on the angle frames (no ``model_rate_hz``)."""
        if not self.config.compiled_model or self.config.model_rate_hz is not None:
            return None
        parts = getattr(self.model, "compiled_parts", None)
        return parts() if callable(parts) else None

    def _compile_command_path(self) -> None:
        """Check the stages and compile the command loop now (a first call inside the run
        would take seconds): one tick on copies of the state, with no outlet, stopped."""
        from nmbc.runtime import _command as cmdk

        setup = self._compiled_setup()
        args = list(setup["args"])
        k = setup["outlet_args"]
        args[k] = args[k + 1] = 0  # no outlet: nothing is published
        setup["i"][cmdk.I_STOP] = 1
        cmdk.command_loop(*args)

    def _publish_estimate(self, f: np.ndarray, i_: np.ndarray) -> None:
        from nmbc.runtime import _command as cmdk

        n = len(self.dof_names)
        i_[cmdk.I_SEQ] += 1  # odd: the kernel waits
        if self._model_queue is None:  # else the kernel makes and publishes the estimates
            f[cmdk.F_EST : cmdk.F_EST + n] = self._biological
            f[cmdk.F_EST_TIME] = self._estimate_input_time
            i_[cmdk.I_HAVE_EST] = 1 if self._have_estimate else 0
        if self.actuator is not None and self._latest_angle_ts > -math.inf:
            f[cmdk.F_ANG : cmdk.F_ANG + n] = self._latest_angles[self._act_ang_idx]
            i_[cmdk.I_HAVE_ANG] = 1
        i_[cmdk.I_SEQ] += 1

    def _drain(self, ring: np.ndarray, i_: np.ndarray, read: int, n: int) -> int:
        """Rows the kernel wrote since ``read`` → statistics and recording; returns the new
        read position."""
        from nmbc.runtime import _command as cmdk

        head = int(i_[cmdk.I_HEAD])
        rows = ring.shape[0]
        if head - read > rows:
            log.error("command ring overrun: %d tick rows lost", head - read - rows)
            read = head - rows
        rec_cmd = self._rec.get("command")
        rec_act = self._rec.get("actuator")
        for k in range(read, head):
            row = ring[k % rows]
            t_pub = float(row[cmdk.R_TIME])
            self.tick_stats.add(float(row[cmdk.R_TICK]))
            self.wake_stats.add(max(float(row[cmdk.R_WAKE]), 0.0))
            t_in = float(row[cmdk.R_LATENCY_INPUT])
            if t_in == t_in:
                self.latency_stats.add(max(t_pub - t_in, 0.0))
            if rec_cmd is not None:
                rec_cmd.append(t_pub, t_pub, row[cmdk.R_CMD : cmdk.R_CMD + n])
            if rec_act is not None and row[cmdk.R_CMD + n] == row[cmdk.R_CMD + n]:
                rec_act.append(t_pub, t_pub, row[cmdk.R_CMD + n : cmdk.R_CMD + 2 * n])
        return head

    def _run_compiled(self, duration: float | None, *, close: bool) -> LoopReport:
        """:meth:`run` with ``command_path='compiled'`` (see :class:`LoopConfig`)."""
        from nmbc.control.assistance import Fault as AssistanceFault
        from nmbc.runtime import _command as cmdk

        setup = self._compiled_setup()
        f, i_, ring, n = setup["f"], setup["i"], setup["ring"], setup["n"]
        clock, cfg = self.clock, self.config
        prepare = getattr(clock, "prepare", None)
        if callable(prepare):
            prepare()
        discarded = self._start_inputs()
        input_warmers = self._input_warmers
        if setup["has_model"]:
            # The model is the command thread's now: nothing here may touch its buffers.
            self._model_queue = {
                "i": i_, "jobs": setup["jobs"], "results": setup["results"], "read": 0,
            }  # fmt: skip
            self._input_warmers = [w for w in input_warmers if w is not self._model_warmer]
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
        try:
            with self._running():
                thread = threading.Thread(target=command_thread, name="nmbc-command", daemon=True)
                thread.start()
                if prio is not None:  # the inputs one priority below the command
                    with contextlib.suppress(PermissionError, OSError):
                        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, prio - 1)))
                while i_[cmdk.I_RUNNING] == 0 and i_[cmdk.I_DONE] == 0:
                    time.sleep(1e-4)
                start = float(f[cmdk.F_START]) if f[cmdk.F_START] > 0 else clock.now()
                if self.recorder is not None:
                    self.recorder.event("start", start, rate_hz=cfg.rate_hz, command="compiled")
                armed = False
                next_status = start
                t_next = clock.now()
                warm = min(cfg.warm_up_s, 0.5 * self.period)
                spin_until = getattr(clock, "spin_until", clock.sleep_until)
                recorder = self.recorder
                next_kick = start
                last_updates = -1
                last_angle_ts = -math.inf
                while i_[cmdk.I_DONE] == 0:
                    now = clock.now()
                    if not armed:
                        armed = self._arm_when_ready(now, start)
                    if duration is not None and now - start >= duration:
                        self.request_stop("duration")
                    if self._stop_requested is not None and not stop_flagged:
                        i_[cmdk.I_STOP] = 1
                        stop_flagged = True
                        log.info("stopping (%s): ramping the command to zero", self._stop_requested)
                    if self._model_queue is not None:
                        self._collect_model_results()
                    self.tick_inputs(now)
                    if self.model_updates != last_updates or self._latest_angle_ts != last_angle_ts:
                        self._publish_estimate(f, i_)
                        last_updates, last_angle_ts = self.model_updates, self._latest_angle_ts
                    if self._reset_requested:
                        self._reset_requested = False
                        if self._do_reset(now):
                            i_[cmdk.I_RESET] = 1  # the kernel clears the assistance's state
                            fault_reported = False
                    if not stop_flagged:
                        self.safety.watchdog(now)
                    # While a reset waits for the kernel, I_FAULT still holds the fault it
                    # clears: read now, it would re-latch the command at the reset's time.
                    # The kernel clears I_FAULT before I_RESET (x86-64 keeps that order).
                    code = int(i_[cmdk.I_FAULT]) if i_[cmdk.I_RESET] == 0 else 0
                    if code and not fault_reported:
                        side, kind = divmod(code, 16)
                        self.safety.trip(
                            now,
                            FaultCause.ASSISTANCE,
                            "assistance",
                            f"{self.dof_names[side]}: {AssistanceFault(kind).name}",
                        )
                        fault_reported = True
                    if self.safety.tripped and i_[cmdk.I_RESET] == 0:
                        i_[cmdk.I_TRIPPED] = 1
                    read = self._drain(ring, i_, read, n)
                    if recorder is not None and now >= next_kick:
                        # As in the Python path: the writer takes the GIL now, between two
                        # input ticks, not in the middle of a model step.
                        recorder.kick()
                        next_kick = now + recorder.flush_interval
                    self.ticks, self.missed = int(i_[cmdk.I_TICKS]), int(i_[cmdk.I_MISSED])
                    self.skipped = int(i_[cmdk.I_SKIPPED])
                    self.guard.command[:] = setup["cmd"]
                    if now >= next_status:
                        self.status = self._status(now, start)
                        next_status = now + cfg.status_interval_s
                    t_next += self.period
                    rest = t_next - clock.now()
                    if rest <= 0.0:  # late: the next input tick at once, then on the grid
                        t_next -= rest
                    elif warm > 0.0 and rest > warm:
                        # As in the Python path: the model's frames are this thread's work.
                        time.sleep(rest - warm)
                        self.warm_up(inputs_only=True)
                        spin_until(t_next)
                    else:
                        time.sleep(rest)
                    if not thread.is_alive() and i_[cmdk.I_DONE] == 0:  # pragma: no cover
                        break
                thread.join(timeout=2.0)
                read = self._drain(ring, i_, read, n)
                if self._model_queue is not None:
                    self._collect_model_results()
                    if setup["model_write_back"] is not None and i_[cmdk.I_DONE] != 0:
                        setup["model_write_back"](float(f[cmdk.F_MODEL_TIME]))
                if prio is not None:
                    with contextlib.suppress(PermissionError, OSError):
                        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
                end = float(f[cmdk.F_END]) if f[cmdk.F_END] > 0 else clock.now()
                self.ticks, self.missed = int(i_[cmdk.I_TICKS]), int(i_[cmdk.I_MISSED])
                self.skipped = int(i_[cmdk.I_SKIPPED])
                self.guard.set_command(setup["cmd"])
                for write_back in setup["write_back"]:
                    write_back()
                self.status = self._status(end, start)
        except BaseException:
            i_[cmdk.I_STOP] = 1
            if close:
                self._close()
                if self.recorder is not None:
                    self.recorder.close()
            raise
        finally:
            self._model_queue = None
            self._input_warmers = input_warmers
        if errors:
            raise errors[0]
        if close:
            self._close()
        extra = {
            "command_path": "compiled",
            "model_thread": "command" if setup["has_model"] else "inputs",
            "model_frames_dropped": self.model_frames_dropped,
            "lsl_push_errors": int(i_[cmdk.I_PUSH_ERRORS]),
            "model_compute_cpu": self.model_cpu_stats.summary().to_dict(1e6, "us"),
        }
        return self._finish(start, end, float(f[cmdk.F_RAMP_DOWN]), discarded, extra, close=close)

    def _start_inputs(self) -> int:
        """Drop the backlog (``discard_backlog``) and restart the watchdog; returns the count."""
        discarded = 0
        if self.config.discard_backlog:
            for src in (self.emg_source, self.angle_source):
                for _ in range(10000):
                    _, ts = src.pull()
                    if ts.shape[0] == 0:
                        break
                    discarded += int(ts.shape[0])
            # Frames already queued by ticks before the run, and an estimate made from them,
            # are as old as the dropped samples: estimated now, they would be refused as stale.
            discarded += self._ang_write - self._ang_read
            self._ang_read = self._ang_write
            if self._have_estimate:
                self._have_estimate = False
                self._biological[:] = 0.0
            if discarded:
                log.info("dropped %d samples that arrived before the loop started", discarded)
        # The gap left by dropped samples is not a loss in the streams; the watchdog counts
        # from now.
        self.safety.restart(self.clock.now(), forget_time_stamps=discarded > 0)
        return discarded

    def _linger(self) -> None:
        """Keep publishing the command, ramping on to zero, then zeros, for ``linger_s`` (and
        until it is zero) before the outlets close.

        liblsl sends samples from a queue of its own: an outlet destroyed right after its last
        push drops what is still queued, and subscribers were left with the ramp's last values
        (−16, −23, −3.9 N·m) instead of zero. liblsl cannot say when its queue is empty; a
        subscriber that is connected receives the zeros within milliseconds, and 200 ms of them
        leave it far more than that. The samples are recorded as they are published.
        """
        sink = self.command_sink
        if sink is None:
            return
        clock = self.clock
        t_next = clock.now()
        end = t_next + self.config.linger_s
        # The guard reaches zero within limit / rate_limit (100 s at worst): wait no longer.
        give_up = end + self.safety_config.limit_nm / self.safety_config.rate_limit_nm_s
        rec = self._rec.get("command")
        while True:
            cmd = self.guard.step(self._zero_target, zero=True)
            t_pub = clock.now()
            try:
                sink.push(cmd, t_pub)
            except Exception:  # a broken outlet must not hide the report
                log.exception("publishing the final zero command failed")
                return
            if rec is not None:
                rec.append(t_pub, t_pub, cmd)
            if (t_pub >= end and self.guard.at_zero) or t_pub >= give_up:
                return
            t_next += self.period
            clock.sleep_until(t_next)

    def _close(self) -> None:
        # Zeros for a while (see _linger), then release everything; errors here must not hide
        # the report.
        self._linger()
        for obj in (
            self.command_sink,
            self.biological_sink,
            self.actuator_sink,
            self.emg_source,
            self.angle_source,
        ):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # pragma: no cover
                    log.exception("closing %s failed", getattr(obj, "name", obj))
