"""A simulated clock and simulated streams, to run the real loop without hardware or real time.

Tests (and a :class:`~nmbc.runtime.Session` given ``sources=`` and ``clock=``) run
:class:`~nmbc.runtime.loop.RealtimeLoop` unchanged on these: :class:`SimulatedClock` jumps to
each deadline instead of sleeping (and tells a callback, so a simulated world can produce the
samples of that time), a :class:`FeedSource` delivers the samples fed to it once the clock
reaches the time they become available, and a :class:`CallbackSink` hands every published
sample to a function.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["CallbackSink", "FeedSource", "SimulatedClock"]


class SimulatedClock:
    """Time that moves only when the loop sleeps (or :meth:`advance` is called).

    Parameters
    ----------
    start
        The time the clock starts at, s.
    on_advance
        Called with the new time after every move (a world that produces the samples due by
        then: the loop's sources then find them at their first pull).
    """

    def __init__(
        self, start: float = 0.0, on_advance: Callable[[float], None] | None = None
    ) -> None:
        self.t = float(start)
        self.on_advance = on_advance

    def now(self) -> float:
        """The simulated time, s."""
        return self.t

    def sleep_until(self, deadline: float) -> None:
        """Jump to ``deadline`` (at once if it has passed)."""
        if deadline > self.t:
            self.t = float(deadline)
        if self.on_advance is not None:
            self.on_advance(self.t)

    spin_until = sleep_until

    def advance(self, dt: float) -> None:
        """Move the clock on by ``dt`` s (work that takes time, in a test)."""
        self.sleep_until(self.t + dt)


class FeedSource:
    """A :class:`~nmbc.runtime.protocols.SampleSource` of samples fed to it.

    :meth:`feed` hands it samples with their time stamps and, optionally, the times they
    become available (later than their stamps: a device that sends blocks); :meth:`pull`
    returns, in order, those available by the clock's time.
    """

    def __init__(
        self,
        name: str,
        channel_names: Sequence[str],
        nominal_rate: float,
        clock: SimulatedClock,
    ) -> None:
        self.name = name
        self.channel_names = tuple(channel_names)
        self.nominal_rate = float(nominal_rate)
        self.clock = clock
        self._chunks: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque()
        self._empty = (np.zeros((0, len(self.channel_names))), np.zeros(0))
        self.closed = False

    def feed(
        self, values: np.ndarray, timestamps: np.ndarray, available: np.ndarray | None = None
    ) -> None:
        """Queue samples ``(n, n_channels)`` stamped ``timestamps`` (s), in time order."""
        v = np.asarray(values, dtype=float).reshape(-1, len(self.channel_names))
        t = np.asarray(timestamps, dtype=float).reshape(-1)
        a = t if available is None else np.asarray(available, dtype=float).reshape(-1)
        if v.shape[0] != t.shape[0] or a.shape[0] != t.shape[0]:
            raise ValueError(f"{self.name}: {v.shape[0]} rows, {t.shape[0]} time stamps")
        self._chunks.append((v, t, a))

    def pull(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sample available by now that was not pulled yet."""
        chunks = self._chunks
        now = self.clock.now()
        if not chunks or chunks[0][2][0] > now:
            return self._empty
        values, stamps = [], []
        while self._chunks:
            v, t, a = self._chunks[0]
            k = int(np.searchsorted(a, now, side="right"))
            if k == 0:
                break
            values.append(v[:k])
            stamps.append(t[:k])
            if k == t.shape[0]:
                self._chunks.popleft()
            else:
                self._chunks[0] = (v[k:], t[k:], a[k:])
                break
        if not stamps:
            return self._empty
        if len(stamps) == 1:
            return values[0], stamps[0]
        return np.concatenate(values), np.concatenate(stamps)

    def close(self) -> None:
        """Nothing to release."""
        self.closed = True


class CallbackSink:
    """A :class:`~nmbc.runtime.protocols.SampleSink` that calls ``on_push(values, timestamp)``."""

    def __init__(
        self,
        name: str,
        channel_names: Sequence[str],
        on_push: Callable[[np.ndarray, float], None],
    ) -> None:
        self.name = name
        self.channel_names = tuple(channel_names)
        self.on_push = on_push
        self.closed = False

    def push(self, values: np.ndarray, timestamp: float) -> None:
        """Hand one sample on (``values`` may be the loop's own buffer: copy to keep it)."""
        self.on_push(values, timestamp)

    def close(self) -> None:
        """Nothing to release."""
        self.closed = True
