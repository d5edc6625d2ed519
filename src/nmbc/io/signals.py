"""A trial in memory: named signals on one time base (:class:`Signals`, :class:`Trial`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from nmbc.errors import DataError
from nmbc.io.window import window_mask, window_text

__all__ = ["Signals", "Trial"]


@dataclass(frozen=True)
class Signals:
    """Named signals sampled on a trial's time base.

    Attributes
    ----------
    names
        One name per column (EMG channel, coordinate or degree of freedom).
    values
        Shape ``(n_frames, len(names))``, SI units (rad, N·m, N).
    source
        The file they came from.
    """

    names: tuple[str, ...]
    values: np.ndarray
    source: str = ""

    def index(self, name: str) -> int:
        """Column of ``name``; raises :class:`DataError` naming the source file if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise DataError(
                f"required column is missing (available: {', '.join(self.names)})",
                self.source or None,
                column=name,
            ) from None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[:, self.index(name)]

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def select(self, names: Sequence[str]) -> np.ndarray:
        """Columns in the given order, shape ``(n_frames, len(names))``."""
        return self.values[:, [self.index(n) for n in names]]

    def _take(self, mask: np.ndarray) -> Signals:
        return replace(self, values=self.values[mask])


@dataclass(frozen=True)
class Trial:
    """EMG, joint angles and optional joint torques and ground reaction forces, aligned in time.

    Attributes
    ----------
    name
        Short name (folder name by default).
    time
        Frame times in s, shape ``(n_frames,)``.
    emg
        EMG envelopes or excitations per channel (dimensionless).
    angles
        Joint angles in rad (translations in m), named by OpenSim coordinate.
    torques
        Inverse-dynamics generalised forces in N·m (or N), named by coordinate
        (``ankle_angle_r_moment`` on disk becomes ``ankle_angle_r``), or ``None``.
    grf
        Ground reaction forces in N (``ground_force_vy``...), or ``None``.
    sources
        Which file each part came from.
    """

    name: str
    time: np.ndarray
    emg: Signals
    angles: Signals
    torques: Signals | None = None
    grf: Signals | None = None
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return int(self.time.shape[0])

    @property
    def rate(self) -> float:
        """Frame rate in Hz (median step)."""
        return float(1.0 / np.median(np.diff(self.time))) if self.n_frames > 1 else float("nan")

    @property
    def duration(self) -> float:
        """First to last frame, in s."""
        return float(self.time[-1] - self.time[0]) if self.n_frames > 1 else 0.0

    def window(
        self,
        start: float | None = None,
        end: float | None = None,
        *,
        file_time: bool = False,
        strict: bool = False,
    ) -> Trial:
        """Frames with ``start <= t - t0 < end``: ``t0`` the first frame, or 0 with
        ``file_time`` (bounds in the files' own time).

        ``strict`` (what a window given as ``PATH@START:END`` gets from :func:`load_trial`):
        a window reaching past the data is an error. Without it an END past the data means
        "to the end" (``trial.window(0.5, math.inf)``), logged at INFO level.

        Raises
        ------
        DataError
            If the window holds fewer than two frames, or, with ``strict``, reaches past the
            data (END more than one frame step or :data:`WINDOW_SLACK_S` after the last
            frame; START after it or, in file time, before the first frame). The message
            names the trial, its span and its duration.
        """
        mask = window_mask(self.time, start, end, file_time, f"trial '{self.name}'", strict=strict)
        return replace(
            self,
            name=f"{self.name}@{window_text(start, end, file_time)}",
            time=self.time[mask],
            emg=self.emg._take(mask),
            angles=self.angles._take(mask),
            torques=None if self.torques is None else self.torques._take(mask),
            grf=None if self.grf is None else self.grf._take(mask),
        )
