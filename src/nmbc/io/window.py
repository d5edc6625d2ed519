"""Time windows of a trial: ``PATH@START:END`` specs and the frames a window selects.

``PATH@START:END`` counts seconds from the trial's first frame, ``PATH@t=START:END`` seconds in
the files' own time; windows are half-open ``[START, END)`` so that ``@0:40`` and ``@40:61``
never share a frame, and either bound may be empty. A window that reaches past the data (its
END more than one frame step or :data:`WINDOW_SLACK_S` after the last frame, or, in file time,
its START before the first) is an error naming the trial, its span and its duration, never a
silently shorter window.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from nmbc.errors import DataError

__all__ = [
    "WINDOW_SLACK_S",
    "TrialSpec",
    "parse_bounds",
    "parse_trial_spec",
    "window_mask",
    "window_text",
]

log = logging.getLogger(__name__)

#: A window's END may pass the last frame by one frame step or this much (s), whichever is more:
#: ``walk36@40:61`` for a trial whose last frame is at 60.96 s; anything further is an error.
WINDOW_SLACK_S = 0.1


@dataclass(frozen=True)
class TrialSpec:
    """A trial path with an optional time window.

    Attributes
    ----------
    path
        Trial folder or trial TOML.
    start, end
        Window bounds in s (``None``: open).
    file_time
        Bounds in the files' own time (``PATH@t=START:END``) instead of seconds from the
        trial's first frame.
    """

    path: Path
    start: float | None = None
    end: float | None = None
    file_time: bool = False

    @property
    def windowed(self) -> bool:
        """Whether a bound is given."""
        return self.start is not None or self.end is not None

    def __str__(self) -> str:
        if not self.windowed:
            return str(self.path)
        return f"{self.path}@{window_text(self.start, self.end, self.file_time)}"


def window_text(start: float | None, end: float | None, file_time: bool) -> str:
    """``START:END`` or ``t=START:END`` as typed in a spec (an open bound empty)."""
    s = "" if start is None else f"{start:g}"
    e = "" if end is None else f"{end:g}"
    return f"{'t=' if file_time else ''}{s}:{e}"


_SPEC = re.compile(r"^(?P<path>.+?)@(?P<t>t=)?(?P<start>[^:@=]*):(?P<end>[^:@=]*)$")


def parse_trial_spec(spec: str | PathLike[str]) -> TrialSpec:
    """Parse ``PATH``, ``PATH@START:END`` or ``PATH@t=START:END`` (either bound may be empty).

    ``START:END`` count from the trial's first frame (≥ 0); ``t=START:END`` are times in the
    files' own time base (any finite value).

    Raises
    ------
    DataError
        If a bound is not a number or ``START >= END``.
    """
    text = str(spec)
    m = _SPEC.match(text)
    if not m:
        return TrialSpec(Path(text))
    file_time = m["t"] is not None
    start, end = parse_bounds(m["start"], m["end"], file_time, text)
    return TrialSpec(Path(m["path"]), start, end, file_time)


def parse_bounds(a: str, b: str, file_time: bool, text: str) -> tuple[float | None, float | None]:
    """The bounds ``a``, ``b`` (text; empty: open) of the window ``text``, in s.

    Raises
    ------
    DataError
        A bound that is not a number (or negative, counted from the first frame), or
        ``START >= END``.
    """
    form = "PATH@t=START:END" if file_time else "PATH@START:END"

    def num(s: str, what: str) -> float | None:
        s = s.strip()
        if not s:
            return None
        try:
            v = float(s)
        except ValueError:
            raise DataError(
                f"trial window {what} '{s}' is not a number (use {form}, in seconds)"
            ) from None
        if not np.isfinite(v) or (v < 0 and not file_time):
            need = "a finite number" if file_time else "a finite number ≥ 0"
            raise DataError(f"trial window {what} must be {need}, got {s}")
        return v

    start, end = num(a, "start"), num(b, "end")
    if start is not None and end is not None and start >= end:
        raise DataError(f"trial window '{text}': start {start:g} s must be before end {end:g} s")
    return start, end


def window_mask(
    time: np.ndarray,
    start: float | None,
    end: float | None,
    file_time: bool,
    what: str,
    *,
    strict: bool = True,
) -> np.ndarray:
    """Frames of ``[start, end)`` (from the first frame, or in file time); errors name ``what``.

    ``strict``: a window past the data is an error (else it is cut to the data, logged).
    """
    n = time.shape[0]
    t0 = 0.0 if file_time else float(time[0])
    rel = time - t0
    first, last = float(rel[0]), float(rel[-1])
    step = float(np.median(np.diff(time))) if n > 1 else 0.0
    duration = float(time[-1] - time[0]) if n > 1 else 0.0
    where = "in file time" if file_time else "from the first frame"
    span = (
        f"{what} spans {first:g}–{last:g} s {where} (lasts {duration:.3f} s"
        + ("" if file_time else f", file time {time[0]:g}–{time[-1]:g} s")
        + ")"
    )
    window = window_text(start, end, file_time)
    slack = max(step, WINDOW_SLACK_S)
    past = []
    if end is not None and end > last + slack + 1e-9:
        past.append(
            f"time window {window} ends at {end:g} s, past the data: {span}; "
            "give an END within it or leave it open (START:)"
        )
    if file_time and start is not None and start < first - slack - 1e-9:
        past.append(
            f"time window {window} starts at {start:g} s, before the data: {span}; "
            "give a START within it or leave it open (:END)"
        )
    if past and strict:
        raise DataError(past[0])
    if start is not None and start > last:
        raise DataError(f"time window {window} starts at {start:g} s, after the data: {span}")
    for msg in past:
        log.info("%s (cut to the data)", msg)
    mask = np.ones(n, dtype=bool)
    if start is not None:
        mask &= rel >= start - 1e-9
    if end is not None:
        mask &= rel < end - 1e-9
    if mask.sum() < 2:
        raise DataError(f"time window {window} holds {int(mask.sum())} frames: {span}")
    return mask
