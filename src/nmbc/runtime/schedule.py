"""The loop's deadline grid: when each tick is due, and which ticks missed their deadline.

Tick ``k`` is due at ``start + k × period`` and misses its deadline when its work ends after
``start + (k + 1) × period`` (the next tick's due time). When a tick overruns by more than a
period, the slots it swallowed are skipped, not run in a burst, and each counts as missed: a
1 kHz command that caught up in a burst would publish several samples within microseconds and
none for the slots it lost.

:class:`TickSchedule` is the one definition, used by the Python path of
:class:`~nmbc.runtime.loop.RealtimeLoop`. The compiled command path
(:mod:`nmbc.runtime._command`) runs the same arithmetic in :func:`~nmbc.runtime._command.
schedule_advance`; ``tests/runtime/test_schedule.py`` drives both with the same simulated
clock and requires the same deadlines and the same counts.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TickSchedule"]


@dataclass
class TickSchedule:
    """Deadlines on a fixed grid, with missed and skipped ticks counted.

    Parameters
    ----------
    period
        Tick period, s.
    start
        Due time of the first tick, s (the loop's clock).

    Attributes
    ----------
    deadline
        Due time of the next tick, s.
    ticks
        Ticks done (:meth:`done` calls).
    missed
        Ticks whose work ended after their slot, plus the slots skipped.
    skipped
        Slots skipped after overruns (never run).
    """

    period: float
    start: float
    deadline: float = float("nan")
    ticks: int = 0
    missed: int = 0
    skipped: int = 0

    def __post_init__(self) -> None:
        if not self.period > 0.0:
            raise ValueError(f"period must be positive, got {self.period}")
        if self.deadline != self.deadline:
            self.deadline = float(self.start)

    def done(self, t_done: float) -> int:
        """Account the tick due at :attr:`deadline`, whose work ended at ``t_done`` (s).

        Moves :attr:`deadline` to the next slot that has not begun yet. Returns the number of
        slots skipped (0 unless the tick overran by more than a period).
        """
        period = self.period
        self.ticks += 1
        if t_done > self.deadline + period:
            self.missed += 1
        self.deadline += period
        behind = 0
        if t_done > self.deadline:
            behind = int((t_done - self.deadline) / period) + 1
            self.deadline += behind * period
            self.skipped += behind
            self.missed += behind
        return behind

    @property
    def slots(self) -> int:
        """Slots that have passed: ticks run plus slots skipped."""
        return self.ticks + self.skipped

    @property
    def missed_fraction(self) -> float:
        """``missed / slots`` (0 before the first tick)."""
        return self.missed / max(1, self.slots)
