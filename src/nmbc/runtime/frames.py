"""Frame matching: which excitation goes with which joint-angle frame.

EMG and joint angles come on separate connections and at different rates; the model runs once
per joint-angle frame with the excitation of the same time, as the offline pipeline does.
:class:`FrameMatcher` keeps the recent excitations (a ring, matched by time stamp) and the angle
frames that wait for the model (a queue), and hands out the frames that are ready:

* a frame whose excitation of its time has arrived (EMG time stamp ≤ frame time + a tolerance of
  half an EMG period, at most 1 ms) goes at once;
* a frame whose EMG has not arrived waits up to ``sync_timeout_s``; after that it goes with the
  newest excitation and counts in :attr:`FrameMatcher.stale_frames`;
* on an irregular angle stream (nominal rate 0) the model's step is the time-stamp difference,
  and the first frame only starts the model's clock (a step of 0 s is no step).

With a fixed ``model_rate_hz`` there is no queue: :meth:`FrameMatcher.fixed_rate_frame` gives
the newest inputs once per model period instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FrameMatcher", "ModelFrame"]

RING = 256  # excitations and angle frames kept for matching by time


@dataclass
class ModelFrame:
    """One frame ready for the model (the arrays are the matcher's own: copy to keep them).

    Attributes
    ----------
    excitations
        Excitations, in the EMG stream's channel order.
    angles
        The angle stream's values (rad), in its channel order.
    dt
        The model's step, s.
    t_sample
        Time stamp of the joint-angle frame (the time the estimate is for), s.
    newest_input
        Newest input time stamp behind the estimate (the EMG's or the frame's), s.
    """

    excitations: np.ndarray
    angles: np.ndarray
    dt: float
    t_sample: float
    newest_input: float


class FrameMatcher:
    """Pairs joint-angle frames with the excitation of their time (see the module docstring).

    Parameters
    ----------
    n_excitations, n_angles
        Channels of the EMG stage's output and of the angle stream.
    emg_rate, angle_rate
        Nominal rates of the two streams, Hz (0: irregular).
    sync_timeout_s
        How long a frame waits for its EMG, s.
    max_frames_per_tick
        Frames handed out per :meth:`ready_frames` call at most (a backlog is worked off over
        several ticks).
    model_rate_hz
        A fixed model rate (Hz) instead of one estimate per frame, or ``None``.
    """

    def __init__(
        self,
        n_excitations: int,
        n_angles: int,
        emg_rate: float,
        angle_rate: float,
        *,
        sync_timeout_s: float,
        max_frames_per_tick: int,
        model_rate_hz: float | None = None,
    ) -> None:
        self.sync_timeout_s = float(sync_timeout_s)
        self.max_frames_per_tick = int(max_frames_per_tick)
        self.model_rate_hz = model_rate_hz
        self._exc_ts = np.full(RING, -math.inf)
        self._exc_val = np.zeros((RING, n_excitations))
        self._exc_head = -1  # index of the newest excitation
        self._ang_ts = np.zeros(RING)
        self._ang_val = np.zeros((RING, n_angles))
        self._ang_arrival = np.zeros(RING)
        self._read = 0  # frames [read, write) wait for the model
        self._write = 0
        self.latest_angles = np.full(n_angles, np.nan)
        self.latest_angle_ts = -math.inf
        self._prev_frame_ts = math.nan
        self._sync_tol = min(0.5 / emg_rate, 1e-3) if emg_rate > 0 else 5e-4
        self._emg_period = 1.0 / emg_rate if emg_rate > 0 else 0.0
        self._dt_nominal = 1.0 / angle_rate if angle_rate > 0 else math.nan
        self._next_fixed = -math.inf
        self.stale_frames = 0

    @property
    def nominal_dt(self) -> float:
        """The angle stream's period, s (NaN for an irregular stream)."""
        return self._dt_nominal

    @property
    def have_excitation(self) -> bool:
        """Whether an excitation has arrived."""
        return self._exc_head >= 0

    @property
    def waiting(self) -> int:
        """Frames queued for the model."""
        return self._write - self._read

    # ------------------------------------------------------------------ input
    def add_excitations(self, timestamps: np.ndarray, values: np.ndarray) -> None:
        """Keep the EMG stage's output ``(n, n_excitations)`` with its time stamps."""
        n = timestamps.shape[0]
        if n == 0:
            return
        if n > RING:  # only the newest RING fit
            timestamps, values, n = timestamps[-RING:], values[-RING:], RING
        slots = (self._exc_head + 1 + np.arange(n)) % RING
        self._exc_ts[slots] = timestamps
        self._exc_val[slots] = values
        self._exc_head = int(slots[-1])

    def add_angles(self, timestamp: float, values: np.ndarray, now: float) -> None:
        """A joint-angle frame (rad) that arrived at ``now``; queued unless the rate is fixed."""
        self.latest_angles[:] = values
        self.latest_angle_ts = float(timestamp)
        if self.model_rate_hz is not None:
            return
        if self._write - self._read >= RING:
            self._read += 1  # drop the oldest waiting frame
        w = self._write % RING
        self._ang_ts[w] = timestamp
        self._ang_val[w] = values
        self._ang_arrival[w] = now
        self._write += 1

    def drop_waiting(self) -> int:
        """Forget the queued frames (a backlog from before the run); returns how many."""
        n = self._write - self._read
        self._read = self._write
        return n

    # ----------------------------------------------------------------- output
    def _excitation_at(self, t: float) -> tuple[np.ndarray, float]:
        h = self._exc_head
        for back in range(RING):
            j = (h - back) % RING
            if self._exc_ts[j] == -math.inf:
                break
            if self._exc_ts[j] <= t + self._sync_tol:
                return self._exc_val[j], float(self._exc_ts[j])
        # Every kept excitation is newer than t: use the oldest one kept.
        j = (h + 1) % RING if self._exc_ts[(h + 1) % RING] > -math.inf else 0
        return self._exc_val[j], float(self._exc_ts[j])

    def ready_frames(self, now: float) -> list[ModelFrame]:
        """The queued frames that can go to the model now, oldest first (at most
        ``max_frames_per_tick``); each leaves the queue."""
        out: list[ModelFrame] = []
        if self._exc_head < 0:
            return out
        newest_exc_ts = float(self._exc_ts[self._exc_head])
        while self._read < self._write and len(out) < self.max_frames_per_tick:
            r = self._read % RING
            t_a = float(self._ang_ts[r])
            waited = now - self._ang_arrival[r]
            if newest_exc_ts < t_a - self._sync_tol and waited < self.sync_timeout_s:
                break  # its EMG is not here yet
            exc, t_e = self._excitation_at(t_a)
            if t_e < t_a - self._sync_tol - self._emg_period:
                self.stale_frames += 1
            dt = self._dt_nominal
            if dt != dt:  # irregular stream: from time stamps
                prev = self._prev_frame_ts
                self._prev_frame_ts = t_a
                if prev != prev:
                    # Its first frame only starts the model's clock: a step of 0 s is no step
                    # (the model refuses it with NaN, which would latch a fault).
                    self._read += 1
                    continue
                dt = min(max(t_a - prev, 0.0), 0.1)
            out.append(ModelFrame(exc, self._ang_val[r], dt, t_a, max(t_a, t_e)))
            self._read += 1
        return out

    def fixed_rate_frame(self, now: float) -> ModelFrame | None:
        """With ``model_rate_hz``: the newest inputs once per model period, else ``None``."""
        rate = self.model_rate_hz
        if rate is None or self._exc_head < 0 or now < self._next_fixed:
            return None
        if self.latest_angle_ts == -math.inf:
            return None
        period = 1.0 / rate
        if self._next_fixed == -math.inf or now - self._next_fixed > period:
            self._next_fixed = now
        self._next_fixed += period
        h = self._exc_head
        newest = max(self.latest_angle_ts, float(self._exc_ts[h]))
        return ModelFrame(
            self._exc_val[h], self.latest_angles, period, self.latest_angle_ts, newest
        )
