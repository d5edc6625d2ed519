"""The deadline grid: :class:`~nmbc.runtime.TickSchedule` (the Python path) and its mirror in the
compiled command path (``nmbc.runtime._command.schedule_advance``).

A hand-worked case fixes what the grid means; then both are driven with the same simulated
clock (tick ends drawn at random, with overruns of several periods) and must give the same
deadlines and the same counts, tick for tick.
"""

from __future__ import annotations

import numpy as np
import pytest

from nmbc.runtime import TickSchedule
from nmbc.runtime import _command as cmdk


def test_hand_worked_grid():
    # Period 0.25 s from 0 (binary fractions: the arithmetic is exact).
    s = TickSchedule(0.25, 0.0)
    assert s.done(0.125) == 0  # tick 0 due at 0, ends within its slot [0, 0.25)
    assert (s.deadline, s.missed, s.skipped) == (0.25, 0, 0)
    assert s.done(0.5) == 0  # tick 1 ends exactly at the next due time: not missed
    assert (s.deadline, s.missed, s.skipped) == (0.5, 0, 0)
    # Tick 2 (due 0.5) ends at 1.125: late, and slots 0.75 and 1.0 have begun: skipped.
    assert s.done(1.125) == 2
    assert (s.deadline, s.missed, s.skipped) == (1.25, 3, 2)
    assert s.done(1.3) == 0  # tick due 1.25, on time
    assert (s.ticks, s.slots, s.missed_fraction) == (4, 6, 0.5)


def test_compiled_grid_equals_the_python_one():
    rng = np.random.default_rng(18)
    period = 1e-3
    start = 1234.5678
    sched = TickSchedule(period, start)
    deadline, missed, skipped = start, 0, 0
    late = 0
    for _ in range(20000):
        # Mostly within the slot, sometimes late, now and then an overrun of several periods.
        work = rng.choice([0.3, 0.9, 1.5, 4.7], p=[0.8, 0.1, 0.07, 0.03]) * period
        t_done = sched.deadline + work * rng.uniform(0.5, 1.5)
        behind = sched.done(t_done)
        deadline, m, k = cmdk.schedule_advance(deadline, period, t_done)
        missed += m
        skipped += k
        assert k == behind
        assert deadline == sched.deadline
        assert (missed, skipped) == (sched.missed, sched.skipped)
        late += m > 0
    assert sched.skipped > 100 and late > 1000  # both kinds of miss were exercised
    assert sched.ticks == 20000


def test_period_must_be_positive():
    with pytest.raises(ValueError, match="period"):
        TickSchedule(0.0, 0.0)
