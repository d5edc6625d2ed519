"""Settings of the real-time loop (:class:`LoopConfig`: rates, timing strategy, command path) and
its further inputs (:class:`AuxInput`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from nmbc.errors import ConfigError
from nmbc.runtime.protocols import SampleSource

__all__ = ["AuxInput", "LoopConfig"]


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
        assistance and simulated actuator (``stages.build_assistance`` /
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
    model_cpu_time
        Also measure each model step's CPU time (``model_compute_cpu`` in the report): the wall
        time also counts time the thread did not run. Reading a thread's CPU clock is a system
        call that took 2 µs to several ms on the shared VM (``CLOCK_THREAD_CPUTIME_ID`` has no
        fast path there); a simulated run turns it off.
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
    model_cpu_time: bool = True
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


class AuxInput:
    """A further input stream the loop pulls every tick and hands on, without feeding the model.

    For what is measured beside EMG and angles (e.g. inverse-dynamics torques for an online
    calibration): pulled in the input part of each tick, recorded as ``aux_<name>`` and given to
    ``on_samples(values, timestamps, now)``. It is not safety-checked and never trips the
    command: a silent auxiliary stream stops only its consumer. ``on_samples`` runs in the
    loop's thread and must return quickly.
    """

    def __init__(
        self,
        source: SampleSource,
        on_samples: Callable[[np.ndarray, np.ndarray, float], None],
        units: str | Sequence[str] = "",
    ) -> None:
        self.source = source
        self.on_samples = on_samples
        self.units = units
