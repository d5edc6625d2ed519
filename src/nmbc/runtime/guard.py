"""The last guard on the exoskeleton command: ±limit, rate limit, zero while tripped.

Whatever computed it, the command passes :class:`CommandGuard` last: it is always within
``±limit`` and changes by at most ``rate_limit × period`` per tick. While tripped (or stopping)
its target is zero, so the command ramps to zero at the rate limit (``limit / rate_limit`` at
most: 40 ms with the defaults) and stays exactly zero. The compiled command path applies the
same arithmetic (``nmbc.runtime._command.command_tick``; tests compare them tick for tick).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["CommandGuard"]


class CommandGuard:
    """``±limit`` and rate limit on the command; ramps to zero while tripped.

    Parameters
    ----------
    n
        Number of commanded degrees of freedom.
    limit
        |command| bound in N·m.
    rate_limit
        |change| bound in N·m/s.
    period
        Tick period in s: the command changes by at most ``rate_limit × period`` per tick.
    """

    def __init__(self, n: int, limit: float, rate_limit: float, period: float) -> None:
        if not (limit > 0 and rate_limit > 0 and period > 0):
            raise ValueError("limit, rate_limit and period must be positive")
        self.limit = float(limit)
        self.rate_limit = float(rate_limit)
        self.period = float(period)
        self.max_step = self.rate_limit * self.period
        self.command = np.zeros(n)
        self._cmd = [0.0] * n  # plain floats: for one or two sides, faster than numpy calls

    def step(self, target: np.ndarray, zero: bool = False) -> np.ndarray:
        """Move the command toward ``target`` (zero if ``zero`` or not finite); returns it."""
        lim, dmax, cmd = self.limit, self.max_step, self._cmd
        for i in range(len(cmd)):
            x = 0.0 if zero else float(target[i])
            if x != x or x == math.inf or x == -math.inf:
                x = 0.0
            elif x > lim:
                x = lim
            elif x < -lim:
                x = -lim
            c = cmd[i]
            d = x - c
            if d > dmax:
                c += dmax
            elif d < -dmax:
                c -= dmax
            else:
                c = x  # exact: reaches the target (and zero) without rounding residue
            cmd[i] = c
        self.command[:] = cmd
        return self.command

    def set_command(self, command: np.ndarray) -> None:
        """Take over a command computed elsewhere (the compiled command path's), N·m."""
        self._cmd = [float(c) for c in command]
        self.command[:] = self._cmd

    @property
    def at_zero(self) -> bool:
        """Whether every command is exactly zero."""
        return not any(self._cmd)
