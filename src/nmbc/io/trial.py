"""Trials: EMG, joint angles and (optionally) joint torques on one time base.

A trial comes from a folder in the layout of the CEINMS-RT example data (``emgFilt.sto``,
``ik.sto``, ``id.sto``, optionally ``XLD.mot`` ground reaction forces) or from explicit paths.
The signals are cut to the time span they share and, where their time stamps differ, linearly
interpolated onto the time base of the joint angles (or onto a uniform grid at ``rate``).

A trial can be given on the command line as ``PATH`` or ``PATH@START:END`` (seconds from the
trial's first frame, half-open ``[START, END)`` so that ``@0:40`` and ``@40:61`` never share a
frame); see :func:`parse_trial_spec`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from os import PathLike
from pathlib import Path

import numpy as np

from nmbc.errors import DataError
from nmbc.io.plausibility import check_trial, check_trial_tables
from nmbc.io.sto import Table, read_table

__all__ = [
    "Signals",
    "Trial",
    "TrialSpec",
    "load_trial",
    "parse_trial_spec",
]

EMG_FILES = ("emgFilt.sto", "emg.sto", "emg.mot")
ANGLE_FILES = ("ik.sto", "ik.mot", "IK.mot")
TORQUE_FILES = ("id.sto", "id.mot", "ID.sto")
GRF_FILES = ("XLD.mot", "grf.mot", "GRF.mot")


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
class TrialSpec:
    """A trial path with an optional time window (seconds from the trial's first frame)."""

    path: Path
    start: float | None = None
    end: float | None = None

    def __str__(self) -> str:
        if self.start is None and self.end is None:
            return str(self.path)
        s = "" if self.start is None else f"{self.start:g}"
        e = "" if self.end is None else f"{self.end:g}"
        return f"{self.path}@{s}:{e}"


_SPEC = re.compile(r"^(?P<path>.+?)@(?P<start>[^:@]*):(?P<end>[^:@]*)$")


def parse_trial_spec(spec: str | PathLike[str]) -> TrialSpec:
    """Parse ``PATH`` or ``PATH@START:END`` (either bound may be empty).

    Raises
    ------
    DataError
        If a bound is not a number or ``START >= END``.
    """
    text = str(spec)
    m = _SPEC.match(text)
    if not m:
        return TrialSpec(Path(text))

    def num(s: str, what: str) -> float | None:
        s = s.strip()
        if not s:
            return None
        try:
            v = float(s)
        except ValueError:
            raise DataError(
                f"trial window {what} '{s}' is not a number (use PATH@START:END, in seconds)"
            ) from None
        if not np.isfinite(v) or v < 0:
            raise DataError(f"trial window {what} must be a finite number ≥ 0, got {s}")
        return v

    start, end = num(m["start"], "start"), num(m["end"], "end")
    if start is not None and end is not None and start >= end:
        raise DataError(f"trial window '{text}': start {start:g} s must be before end {end:g} s")
    return TrialSpec(Path(m["path"]), start, end)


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

    def window(self, start: float | None = None, end: float | None = None) -> Trial:
        """Frames with ``start <= t - t0 < end`` (seconds from the first frame ``t0``).

        Raises
        ------
        DataError
            If the window holds fewer than two frames.
        """
        rel = self.time - self.time[0]
        mask = np.ones(self.n_frames, dtype=bool)
        if start is not None:
            mask &= rel >= start - 1e-9
        if end is not None:
            mask &= rel < end - 1e-9
        if mask.sum() < 2:
            raise DataError(
                f"time window {start}:{end} s holds {int(mask.sum())} frames of trial "
                f"'{self.name}' (which lasts {self.duration:.3f} s)"
            )
        s = "" if start is None else f"{start:g}"
        e = "" if end is None else f"{end:g}"
        return replace(
            self,
            name=f"{self.name}@{s}:{e}",
            time=self.time[mask],
            emg=self.emg._take(mask),
            angles=self.angles._take(mask),
            torques=None if self.torques is None else self.torques._take(mask),
            grf=None if self.grf is None else self.grf._take(mask),
        )


def _find(folder: Path, candidates: Sequence[str], what: str, required: bool) -> Path | None:
    for name in candidates:
        p = folder / name
        if p.is_file():
            return p
    if required:
        raise DataError(
            f"no {what} file in the trial folder (looked for {', '.join(candidates)})", folder
        )
    return None


def _dof_name(label: str) -> str:
    for suffix in ("_moment", "_force"):
        if label.endswith(suffix):
            return label[: -len(suffix)]
    return label


def _resample(table: Table, time: np.ndarray) -> np.ndarray:
    if table.n_rows == time.shape[0] and np.allclose(table.time, time, atol=1e-9, rtol=0):
        return table.data.copy()
    out = np.empty((time.shape[0], table.n_columns))
    for c in range(table.n_columns):
        out[:, c] = np.interp(time, table.time, table.data[:, c])
    return out


def load_trial(
    source: str | PathLike[str] | TrialSpec | None = None,
    *,
    emg: str | PathLike[str] | None = None,
    angles: str | PathLike[str] | None = None,
    torques: str | PathLike[str] | None = None,
    grf: str | PathLike[str] | None = None,
    rate: float | None = None,
    name: str | None = None,
) -> Trial:
    """Load a trial from a folder (or ``FOLDER@START:END``) or from explicit files.

    Parameters
    ----------
    source
        Trial folder, or a :class:`TrialSpec`/``"PATH@START:END"`` string; files given explicitly
        override the folder's.
    emg, angles, torques, grf
        Explicit files. ``emg`` and ``angles`` are required (from the folder or here).
    rate
        Resample everything onto a uniform grid at this rate in Hz; by default the time stamps
        of the joint angles are used.
    name
        Trial name; the folder's name by default.

    Returns
    -------
    Trial
        Cut to the time span all its files share (and to the window, if one was given).
    """
    spec: TrialSpec | None = None
    folder: Path | None = None
    if source is not None:
        spec = source if isinstance(source, TrialSpec) else parse_trial_spec(source)
        folder = spec.path
        if not folder.exists():
            raise DataError("trial folder not found", folder)
        if not folder.is_dir():
            raise DataError(
                "a trial is a folder (emgFilt.sto, ik.sto, id.sto) or explicit files", folder
            )
    paths: dict[str, Path | None] = {
        "emg": Path(emg) if emg else (folder and _find(folder, EMG_FILES, "EMG", True)),
        "angles": Path(angles)
        if angles
        else (folder and _find(folder, ANGLE_FILES, "joint angle", True)),
        "torques": Path(torques)
        if torques
        else (folder and _find(folder, TORQUE_FILES, "torque", False)),
        "grf": Path(grf) if grf else (folder and _find(folder, GRF_FILES, "GRF", False)),
    }
    if paths["emg"] is None or paths["angles"] is None:
        raise DataError("a trial needs an EMG file and a joint-angle file")
    tables = {k: read_table(p) for k, p in paths.items() if p is not None}
    check_trial_tables(tables)  # plausible numbers, named by file, column and row

    start = max(t.time[0] for t in tables.values())
    end = min(t.time[-1] for t in tables.values())
    if end <= start:
        raise DataError(
            "the trial's files share no time span: "
            + "; ".join(f"{t.path}: {t.time[0]:g}–{t.time[-1]:g} s" for t in tables.values())
        )
    if rate is not None:
        if not (np.isfinite(rate) and rate > 0):
            raise DataError(f"rate must be a positive number of Hz, got {rate}")
        n = int(np.floor((end - start) * rate + 1e-9)) + 1
        time = start + np.arange(n) / rate
    else:
        t_ang = tables["angles"].time
        time = t_ang[(t_ang >= start - 1e-12) & (t_ang <= end + 1e-12)]
    if time.shape[0] < 2:
        raise DataError("the trial's files share fewer than two frames")

    def signals(key: str, rename=None) -> Signals | None:
        t = tables.get(key)
        if t is None:
            return None
        names = tuple(rename(n) for n in t.labels) if rename else t.labels
        return Signals(names, _resample(t, time), str(t.path))

    trial = Trial(
        name=name or (folder.name if folder else Path(paths["angles"]).parent.name),
        time=time,
        emg=signals("emg"),  # type: ignore[arg-type]
        angles=signals("angles"),  # type: ignore[arg-type]
        torques=signals("torques", _dof_name),
        grf=signals("grf"),
        sources={k: str(p) for k, p in paths.items() if p is not None},
    )
    if spec is not None and (spec.start is not None or spec.end is not None):
        trial = trial.window(spec.start, spec.end)
    check_trial(trial)
    return trial
