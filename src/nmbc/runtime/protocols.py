"""What the real-time loop needs from the other stages, named as small protocols.

The loop (:mod:`nmbc.runtime.loop`) drives objects it does not own: sample sources and sinks (LSL
inlets and outlets, or replays and doubles in tests), the EMG stage (:mod:`nmbc.emg`), the
EMG-driven model (:mod:`nmbc.model`), the assistance (:mod:`nmbc.control`) and, when the actuator
is simulated, the torque controller with its plant. Each is described here by the few attributes
and methods the loop calls, so any object with them can be plugged in (structural typing; no
inheritance needed). ``docs/runtime.md`` documents the same contracts for wiring.

Conventions shared by every protocol: SI units (rad, N·m, s); arrays are 1-D ``float64`` of the
length given by the matching ``*_names`` tuple, in that order; times are seconds on the monotonic
clock that LSL's ``local_clock()`` uses (``time.monotonic()`` on Linux and macOS).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Actuator",
    "AssistanceStage",
    "Clock",
    "EmgStage",
    "SampleSink",
    "SampleSource",
    "TorqueModel",
]


@runtime_checkable
class Clock(Protocol):
    """A monotonic clock the loop reads and sleeps on (tests pass a fake one)."""

    def now(self) -> float:
        """Current time in s (same base as LSL timestamps)."""
        ...

    def sleep_until(self, deadline: float) -> None:
        """Return at ``deadline`` (s) or as soon after as possible; at once if it has passed."""
        ...


@runtime_checkable
class SampleSource(Protocol):
    """A stream of multichannel samples with time stamps (an LSL inlet, a replay, a double).

    Attributes
    ----------
    name
        Stream name, for messages and the recording.
    channel_names
        Column order of the values returned by :meth:`pull`.
    nominal_rate
        Declared sampling rate in Hz; ``0`` for an irregular stream.
    """

    name: str
    channel_names: tuple[str, ...]
    nominal_rate: float

    def pull(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sample that arrived since the last call, without blocking.

        Returns
        -------
        values
            Shape ``(n, len(channel_names))`` in SI units (angles in rad); may be a view into
            a buffer that the next call overwrites.
        timestamps
            Shape ``(n,)``, s, on the local clock.
        """
        ...

    def close(self) -> None:
        """Release the stream."""
        ...


@runtime_checkable
class SampleSink(Protocol):
    """Where the loop publishes a result (an LSL outlet, a list in tests)."""

    name: str
    channel_names: tuple[str, ...]

    def push(self, values: np.ndarray, timestamp: float) -> None:
        """Publish one sample (``len(channel_names)`` values) with its time stamp in s."""
        ...

    def close(self) -> None:
        """Release the outlet."""
        ...


@runtime_checkable
class EmgStage(Protocol):
    """The causal EMG stage: raw samples (or envelopes) in, excitations out, filter state kept.

    ``nmbc.emg``'s streaming processor, or a pass-through for streams of envelopes.

    Attributes
    ----------
    channel_names
        Input channels in order; the output has the same channels in the same order.
    """

    channel_names: tuple[str, ...]

    def process(self, samples: np.ndarray) -> np.ndarray:
        """Process consecutive samples ``(n, n_channels)``; returns the same shape.

        Feeding a signal in chunks of any size must give the same result as feeding it at once
        (the filter state is carried between calls).
        """
        ...


@runtime_checkable
class TorqueModel(Protocol):
    """The EMG-driven model's streaming stepper (``nmbc.model``).

    Attributes
    ----------
    channel_names
        Excitation channels expected by :meth:`step`, in order.
    coordinate_names
        Joint angles expected by :meth:`step`, in order (OpenSim coordinate names).
    dof_names
        Degrees of freedom of the returned torques, in order (named by coordinate).
    """

    channel_names: tuple[str, ...]
    coordinate_names: tuple[str, ...]
    dof_names: tuple[str, ...]

    def step(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> np.ndarray:
        """Advance by ``dt`` s with these inputs, commit the state, return torques in N·m.

        A frame whose equilibrium fails may return non-finite torques (the loop trips safety) or
        raise an :class:`~nmbc.errors.NmbcError` (the loop records it and trips safety as well).
        """
        ...


@runtime_checkable
class AssistanceStage(Protocol):
    """Biological torque → exoskeleton command (``nmbc.control.BilateralAssistance``).

    Called once per tick; its own tick period (for the rate limit) must be the loop's period.
    It may also expose ``faulted: bool`` (a fault it latched itself, e.g. a stale estimate) and
    ``fault_reason: str``; the loop then trips safety too, so the reset goes through one place.

    Attributes
    ----------
    dof_names
        The assisted degrees of freedom, in order (e.g. ``ankle_angle_r``, ``ankle_angle_l``);
        the loop passes the model's torques for these and publishes one command per name.
    """

    dof_names: tuple[str, ...]

    def step(self, biological: np.ndarray, age: float) -> np.ndarray:
        """Command (N·m) for biological torques (N·m, OpenSim signs) estimated ``age`` s ago.

        ``age`` is the time from the newest input sample behind the estimate to now.
        """
        ...

    def trip(self, cause: str) -> None:
        """Latch the command to zero (a fault happened)."""
        ...

    def reset(self) -> None:
        """Clear the latch after the fault is resolved."""
        ...


@runtime_checkable
class Actuator(Protocol):
    """The low-level torque controller with its actuator, one tick at a time.

    For a simulation, ``nmbc.control``'s PD + DOB controller driving the simulated series elastic
    actuator whose load (the human ankle) moves along the measured joint angles; on hardware, the
    drive interface. Attributes as :class:`AssistanceStage`.
    """

    dof_names: tuple[str, ...]

    def step(self, command: np.ndarray, angles: np.ndarray, dt: float) -> np.ndarray:
        """Apply ``command`` (N·m) for one tick; return the measured output torque in N·m.

        ``angles`` are the joint angles (rad) of :attr:`dof_names`.
        """
        ...


def __getattr__(name: str) -> object:
    # ``Assistance`` was AssistanceStage's name until issue 18 (it collided with
    # ``nmbc.control.Assistance``, one side's assistance).
    if name == "Assistance":
        import warnings

        warnings.warn(
            "nmbc.runtime.protocols.Assistance is now AssistanceStage",
            DeprecationWarning,
            stacklevel=2,
        )
        return AssistanceStage
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
