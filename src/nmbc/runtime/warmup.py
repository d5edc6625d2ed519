"""The warm-up before each tick: every stage's code run on scratch data, no state changed.

After a sleep of most of a millisecond the shared VM has lost the loop's code and data from its
caches and TLB: the first call of a 0.6 µs function then took 20-30 µs, the second 1.6 µs
(``docs/runtime.md``, *Timing*). So the loop wakes ``LoopConfig.warm_up_s`` before each tick,
calls each stage's ``warm_up()`` (sources, sinks, recorder streams, the assistance and the
simulated actuator have one; the model is warmed by its ``warm``, a frame computed and
forgotten, or else by ``try_step``, a frame computed and not committed), and spins to the
deadline. A model wrapper without either is not warmed: the online calibration's model had
none, and its step took 42-53 µs at p50 in the loop against 20-24 µs for the same stepper
warmed (``benchmarks/RESULTS.md``). A warm-up that raises is dropped and logged once: it must
never stop the loop.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from nmbc.runtime.guard import CommandGuard
from nmbc.runtime.loop_recording import INPUT_STREAMS
from nmbc.runtime.stats import DurationStats

if TYPE_CHECKING:
    from nmbc.runtime.loop import RealtimeLoop

__all__ = ["WarmUp"]

log = logging.getLogger(__name__)


class WarmUp:
    """The calls a warm-up makes, split into the input part and the command part of a tick.

    Parameters
    ----------
    input_objects
        Objects of the input part (sources, EMG stage, biological outlet, safety monitor, the
        recorder's input streams): their ``warm_up()`` if they have one.
    command_objects
        Objects of the command part (assistance, actuator, command outlets, their recorder
        streams).
    model
        The model; warmed with ``warm(excitations, angles, dt)``, or else
        ``try_step(excitations, angles, dt)``, if it has one.
    model_inputs
        The arrays the model is given (its excitations and angles), and its step in s.
    guard
        The loop's guard: a twin of it (and of the statistics) is stepped at zero.
    """

    def __init__(
        self,
        input_objects: Iterable[Any],
        command_objects: Iterable[Any],
        model: Any,
        model_inputs: tuple[np.ndarray, np.ndarray, float],
        guard: CommandGuard,
    ) -> None:
        self.inputs: list[Callable[[], None]] = []
        self.commands: list[Callable[[], None]] = []
        for objs, into in ((input_objects, self.inputs), (command_objects, self.commands)):
            for obj in objs:
                f = getattr(obj, "warm_up", None) if obj is not None else None
                if callable(f):
                    into.append(f)
        self.model: Callable[[], None] | None = None
        # A frame computed and forgotten (warm), or computed and not committed (try_step).
        warm = getattr(model, "warm", None)
        if not callable(warm):
            warm = getattr(model, "try_step", None)
        if callable(warm):
            exc, ang, dt = model_inputs
            dt = 0.01 if dt != dt else dt

            def model_warm_up() -> None:
                warm(exc, ang, dt)

            self.model = model_warm_up
            self.inputs.append(model_warm_up)
        twin = CommandGuard(guard.command.shape[0], guard.limit, guard.rate_limit, 1.0)
        stats = DurationStats()
        zero = np.zeros(guard.command.shape[0])
        self.commands.append(lambda: twin.step(zero))
        self.commands.append(lambda: stats.add(1e-5))

    @classmethod
    def for_loop(cls, loop: RealtimeLoop) -> WarmUp:
        """The warm-up of a loop's stages, outlets and recorded streams."""
        rec = loop.recorded
        return cls(
            (
                loop.emg_source,
                loop.angle_source,
                loop.emg_stage,
                loop.biological_sink,
                loop.safety,
                *(r for k, r in rec.items() if k in INPUT_STREAMS),
            ),
            (
                loop.assistance,
                loop.actuator,
                loop.command_sink,
                loop.actuator_sink,
                *(r for k, r in rec.items() if k not in INPUT_STREAMS),
            ),
            loop.model,
            loop.model_inputs,
            loop.guard,
        )

    def without_model(self) -> None:
        """Stop warming the model (the compiled command thread owns its buffers now)."""
        if self.model is not None:
            self.inputs = [f for f in self.inputs if f is not self.model]

    def run(self, inputs_only: bool = False) -> None:
        """Make the calls (``inputs_only``: only the input part's, for the input thread of
        the compiled command path)."""
        for f in tuple(self.inputs if inputs_only else self.inputs + self.commands):
            try:
                f()
            except Exception:
                log.exception("warm-up call %r failed; dropped", f)
                self.inputs = [g for g in self.inputs if g is not f]
                self.commands = [g for g in self.commands if g is not f]
