"""Timing statistics in constant memory: percentiles from a log-spaced histogram.

A run may last hours at 1 kHz; keeping every tick's timing would grow without bound and cost an
allocation now and then inside the loop. :class:`DurationStats` counts durations into
logarithmic bins (1 % wide by default) between 100 ns and 100 s, so a percentile is known to
within the bin width, and keeps the exact count, mean, minimum and maximum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DurationStats", "DurationSummary"]


@dataclass(frozen=True)
class DurationSummary:
    """Summary of a set of durations, in s.

    Attributes
    ----------
    count
        Number of values.
    mean, p50, p99, max
        In s; ``nan`` when ``count`` is 0. Percentiles are bin centres (relative error below
        half the bin width).
    """

    count: int
    mean: float
    p50: float
    p99: float
    max: float

    def to_dict(self, scale: float = 1.0, unit: str = "s") -> dict[str, float | int]:
        """As a dict with values multiplied by ``scale`` and keys suffixed by ``unit``."""
        return {
            "count": self.count,
            f"mean_{unit}": self.mean * scale,
            f"p50_{unit}": self.p50 * scale,
            f"p99_{unit}": self.p99 * scale,
            f"max_{unit}": self.max * scale,
        }


class DurationStats:
    """Streaming percentiles of non-negative durations (s).

    Parameters
    ----------
    low, high
        Range of the bins in s; values outside go to the first or last bin (and still count in
        ``mean``, ``min`` and ``max`` exactly).
    relative_width
        Ratio between neighbouring bin edges minus one.
    """

    def __init__(
        self, low: float = 1e-7, high: float = 100.0, relative_width: float = 0.01
    ) -> None:
        self.low = low
        self.high = high
        self.relative_width = relative_width
        self._log_low = math.log(low)
        self._inv_log_step = 1.0 / math.log1p(relative_width)
        n = math.ceil((math.log(high) - self._log_low) * self._inv_log_step) + 1
        self._counts = np.zeros(n, dtype=np.int64)
        self._centres = np.exp(self._log_low + (np.arange(n) + 0.5) / self._inv_log_step)
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    def add(self, value: float) -> None:
        """Count one duration (s); negative values count as zero, ``nan`` is ignored."""
        if value != value:  # nan
            return
        if value < 0.0:
            value = 0.0
        self.count += 1
        self.total += value
        if value < self.min:
            self.min = value
        if value > self.max:
            self.max = value
        if value <= self.low:
            i = 0
        else:
            i = int((math.log(value) - self._log_low) * self._inv_log_step)
            if i >= self._counts.shape[0]:
                i = self._counts.shape[0] - 1
        self._counts[i] += 1

    def merge(self, other: DurationStats) -> None:
        """Add the durations ``other`` counted (same bins: ``low``, ``high``,
        ``relative_width``), e.g. to pool several runs before taking percentiles."""
        if (other.low, other.high, other.relative_width) != (
            self.low,
            self.high,
            self.relative_width,
        ):
            raise ValueError("DurationStats.merge needs the same low, high and relative_width")
        self._counts += other._counts
        self.count += other.count
        self.total += other.total
        self.min = min(self.min, other.min)
        self.max = max(self.max, other.max)

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0–100) in s, ``nan`` if empty."""
        if self.count == 0:
            return math.nan
        if q <= 0.0:
            return self.min
        if q >= 100.0:
            return self.max
        rank = q / 100.0 * self.count
        cum = np.cumsum(self._counts)
        i = int(np.searchsorted(cum, max(rank, 1e-12), side="left"))
        i = min(i, self._counts.shape[0] - 1)
        # The extreme bins hold clamped values: report the exact bound instead of a bin centre.
        return float(min(max(self._centres[i], self.min), self.max))

    def summary(self) -> DurationSummary:
        """Count, mean, p50, p99 and max."""
        if self.count == 0:
            return DurationSummary(0, math.nan, math.nan, math.nan, math.nan)
        return DurationSummary(
            self.count,
            self.total / self.count,
            self.percentile(50.0),
            self.percentile(99.0),
            self.max,
        )
