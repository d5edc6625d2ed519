"""Recordings (the reader side of the runtime → analysis contract) and conditions files.

A recording folder holds (format in ``docs/analysis.md``):

``angles.sto``
    Joint angles by OpenSim coordinate (``knee_angle_r``, ``knee_angle_l``, ``ankle_angle_r``,
    ...); radians (``inDegrees=no``) or degrees declared with ``inDegrees=yes``.
``emg.sto``
    Excitations (normalised EMG envelopes) by channel (``soleus_r``, ``med_gas_r``, ...).
``torque_biological.sto``, ``torque_exo.sto``
    Estimated biological and measured exoskeleton ankle torques in N·m, columns named by
    coordinate (``ankle_angle_r``, ``ankle_angle_l``); ``_moment`` suffixes are accepted.
``recording.toml``
    ``subject``, ``support_ratio`` (0–1), ``exo_condition`` (``"assisted"`` or
    ``"non-assisted"``), optionally ``name``, ``conditions`` (a CSV file next to it) and a free
    ``[info]`` table for anything the writer wants to keep.
``muscle_forces.sto`` (optional)
    Muscle-tendon forces in N by muscle (``soleus_r``...), for the gait-cycle figure.
``conditions.csv`` (optional)
    How the experiment splits in time (see :func:`load_conditions`).

All tables are cut to the time span they share and interpolated onto the time stamps of
``angles.sto``.
"""

from __future__ import annotations

import csv
import itertools
import logging
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from nmbc.errors import DataError
from nmbc.io.sto import Table, read_table
from nmbc.io.trial import Signals

__all__ = [
    "RECORDING_FILES",
    "ConditionSpan",
    "RecordingMeta",
    "WalkingRecording",
    "load_conditions",
    "load_recording",
    "load_recordings",
]

#: Former names (one meaning per name: ``nmbc.runtime`` has a ``Recording`` of its own, the
#: virtual protocol a ``Segment``); using them warns.
_RENAMED = {"Recording": "WalkingRecording", "Segment": "ConditionSpan"}


def __getattr__(name: str) -> Any:
    if name in _RENAMED:
        import warnings

        new = _RENAMED[name]
        warnings.warn(f"nmbc.analysis.{name} is now {new}", DeprecationWarning, stacklevel=2)
        return globals()[new]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


log = logging.getLogger(__name__)

RECORDING_FILES = {
    "angles": "angles.sto",
    "emg": "emg.sto",
    "torque_biological": "torque_biological.sto",
    "torque_exo": "torque_exo.sto",
}
OPTIONAL_FILES = {"muscle_forces": "muscle_forces.sto"}
META_FILE = "recording.toml"
CONDITIONS_FILE = "conditions.csv"

ExoCondition = Literal["assisted", "non-assisted"]


class RecordingMeta(BaseModel):
    """``recording.toml``: who walked, with which support ratio, in which exoskeleton condition."""

    model_config = ConfigDict(extra="forbid")

    schema_version: Literal[1] = 1
    subject: str = Field(min_length=1)
    support_ratio: float = Field(ge=0.0, le=1.0)
    exo_condition: ExoCondition
    name: str | None = None
    conditions: str | None = None
    info: dict[str, Any] = Field(default_factory=dict)


@dataclass(frozen=True)
class ConditionSpan:
    """A span of an experiment: a locomotion condition or a transition between two.

    Attributes
    ----------
    start, end
        Seconds from the recording's first frame, half-open ``[start, end)``.
    label
        The condition's name (``"0.5 m/s, -5 %"``) or the transition's.
    kind
        ``"condition"`` or ``"transition"``.
    """

    start: float
    end: float
    label: str
    kind: Literal["condition", "transition"]


def load_conditions(path: str | PathLike[str]) -> tuple[ConditionSpan, ...]:
    """Read a conditions file: CSV with header ``start_s,end_s,label,kind``.

    ``start_s`` and ``end_s`` are seconds from the recording's first frame (half-open);
    ``kind`` is ``condition`` or ``transition``. Segments must not overlap. Blank lines and lines
    starting with ``#`` are ignored.

    Raises
    ------
    DataError
        Naming the file and line: missing columns, non-numbers, ``end_s <= start_s``, unknown
        kind, empty label, overlapping segments.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise DataError("conditions file not found", p) from None
    except (IsADirectoryError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read the conditions file ({exc})", p) from None
    rows = [
        (i + 1, line)
        for i, line in enumerate(text.splitlines())
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise DataError("empty conditions file (expected a header start_s,end_s,label,kind)", p)
    header_line, header = rows[0]
    names = [h.strip() for h in next(csv.reader([header]))]
    required = ["start_s", "end_s", "label", "kind"]
    missing = [c for c in required if c not in names]
    if missing:
        raise DataError(
            f"missing column(s) {', '.join(missing)} in the header (expected "
            f"start_s,end_s,label,kind; found {','.join(names)})",
            p,
            header_line,
        )
    col = {c: names.index(c) for c in required}
    segments: list[ConditionSpan] = []
    for line_no, line in rows[1:]:
        cells = [c.strip() for c in next(csv.reader([line]))]
        if len(cells) != len(names):
            raise DataError(f"expected {len(names)} fields, found {len(cells)}", p, line_no)
        try:
            start = float(cells[col["start_s"]])
            end = float(cells[col["end_s"]])
        except ValueError:
            raise DataError("start_s and end_s must be numbers of seconds", p, line_no) from None
        if not (math.isfinite(start) and math.isfinite(end) and start >= 0):
            raise DataError("start_s and end_s must be finite and start_s ≥ 0", p, line_no)
        if end <= start:
            raise DataError(f"end_s {end:g} must be after start_s {start:g}", p, line_no)
        kind = cells[col["kind"]].lower()
        if kind not in ("condition", "transition"):
            raise DataError(
                f"kind must be 'condition' or 'transition', got '{cells[col['kind']]}'",
                p,
                line_no,
                column="kind",
            )
        label = cells[col["label"]]
        if not label:
            raise DataError("empty label", p, line_no, column="label")
        segments.append(ConditionSpan(start, end, label, kind))  # type: ignore[arg-type]
    order = sorted(segments, key=lambda s: s.start)
    for a, b in itertools.pairwise(order):
        if b.start < a.end - 1e-9:
            raise DataError(
                f"segments '{a.label}' ({a.start:g}–{a.end:g} s) and '{b.label}' "
                f"({b.start:g}–{b.end:g} s) overlap",
                p,
            )
    labels_by_kind: dict[str, str] = {}
    for s in segments:
        if labels_by_kind.setdefault(s.label, s.kind) != s.kind:
            raise DataError(f"label '{s.label}' is used both as a condition and a transition", p)
    return tuple(order)


@dataclass(frozen=True)
class WalkingRecording:
    """One walking session of one subject in one exoskeleton condition.

    Attributes
    ----------
    path
        The recording folder.
    meta
        Contents of ``recording.toml``.
    time
        Frame times in s (those of ``angles.sto``, cut to the span all files share).
    angles
        Joint angles in rad by coordinate.
    emg
        Excitations by channel (dimensionless).
    torque_biological, torque_exo
        Ankle torques in N·m by coordinate (``ankle_angle_r``, ``ankle_angle_l``).
    muscle_forces
        Muscle-tendon forces in N by muscle, or ``None``.
    segments
        Conditions and transitions, or ``()`` when no conditions file applies.
    """

    path: Path
    meta: RecordingMeta
    time: np.ndarray
    angles: Signals
    emg: Signals
    torque_biological: Signals
    torque_exo: Signals
    muscle_forces: Signals | None = None
    segments: tuple[ConditionSpan, ...] = ()

    @property
    def name(self) -> str:
        """``meta.name`` or the folder's name."""
        return self.meta.name or self.path.name

    @property
    def subject(self) -> str:
        """The subject's identifier."""
        return self.meta.subject

    @property
    def exo_condition(self) -> str:
        """``"assisted"`` or ``"non-assisted"``."""
        return self.meta.exo_condition

    @property
    def duration(self) -> float:
        """First to last frame, in s."""
        return float(self.time[-1] - self.time[0])


def _load_meta(folder: Path) -> RecordingMeta:
    p = folder / META_FILE
    if not p.is_file():
        raise DataError(
            f"not a recording folder: {META_FILE} is missing (a recording holds "
            f"{', '.join(RECORDING_FILES.values())} and {META_FILE}; a trial folder with ik.sto "
            f"and XLD.mot is segmented with `nmbc gait`)",
            folder,
        )
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise DataError(f"not valid TOML ({exc})", p) from None
    try:
        return RecordingMeta.model_validate(raw)
    except ValidationError as exc:
        msgs = []
        for e in exc.errors():
            loc = ".".join(str(x) for x in e["loc"])
            got = e.get("input")
            msgs.append(
                f"{loc}: {e['msg']} (got {got!r})" if got is not None else f"{loc}: {e['msg']}"
            )
        raise DataError("; ".join(msgs), p) from None


def _torque_name(label: str) -> str:
    return label[: -len("_moment")] if label.endswith("_moment") else label


def load_recording(
    folder: str | PathLike[str],
    *,
    conditions: str | PathLike[str] | None = None,
) -> WalkingRecording:
    """Load a recording folder.

    Parameters
    ----------
    folder
        The recording folder.
    conditions
        A conditions file that overrides the recording's own (``conditions`` in
        ``recording.toml``, else ``conditions.csv`` in the folder, else none).

    Raises
    ------
    DataError
        Naming the file (and column) that is missing or malformed.
    """
    f = Path(folder)
    if not f.exists():
        raise DataError("recording folder not found", f)
    if not f.is_dir():
        raise DataError("a recording is a folder (see docs/analysis.md)", f)
    meta = _load_meta(f)
    tables: dict[str, Table] = {}
    for key, fname in RECORDING_FILES.items():
        p = f / fname
        if not p.is_file():
            raise DataError(f"required file {fname} is missing from the recording", p)
        tables[key] = read_table(p)
    for key, fname in OPTIONAL_FILES.items():
        if (f / fname).is_file():
            tables[key] = read_table(f / fname)
    for key in ("torque_biological", "torque_exo"):
        t = tables[key]
        names = {_torque_name(x) for x in t.labels}
        if not names & {"ankle_angle_r", "ankle_angle_l"}:
            raise DataError(
                "needs a column ankle_angle_r or ankle_angle_l (ankle torque in N·m)",
                t.path,
                column="ankle_angle_r",
            )
    ang = tables["angles"]
    if not (ang.has("knee_angle_r") or ang.has("knee_angle_l")):
        raise DataError(
            "needs knee_angle_r and/or knee_angle_l for the gait segmentation",
            ang.path,
            column="knee_angle_r",
        )
    start = max(t.time[0] for t in tables.values())
    end = min(t.time[-1] for t in tables.values())
    if end <= start:
        raise DataError(
            "the recording's files share no time span: "
            + "; ".join(f"{t.path}: {t.time[0]:g}–{t.time[-1]:g} s" for t in tables.values())
        )
    time = ang.time[(ang.time >= start - 1e-12) & (ang.time <= end + 1e-12)]
    if time.shape[0] < 3:
        raise DataError("the recording's files share fewer than three frames", f)

    def signals(key: str, rename=None) -> Signals | None:
        t = tables.get(key)
        if t is None:
            return None
        vals = np.column_stack([np.interp(time, t.time, t.data[:, c]) for c in range(t.n_columns)])
        names = tuple(rename(n) for n in t.labels) if rename else t.labels
        return Signals(names, vals, str(t.path))

    cpath: Path | None
    if conditions is not None:
        cpath = Path(conditions)
    elif meta.conditions:
        cpath = f / meta.conditions
    elif (f / CONDITIONS_FILE).is_file():
        cpath = f / CONDITIONS_FILE
    else:
        cpath = None
    segments = load_conditions(cpath) if cpath is not None else ()
    duration = float(time[-1] - time[0])
    for s in segments:
        if s.start >= duration:
            log.warning(
                "%s: segment '%s' starts at %.1f s, after the recording ends (%.1f s)",
                cpath,
                s.label,
                s.start,
                duration,
            )
    return WalkingRecording(
        path=f,
        meta=meta,
        time=time,
        angles=signals("angles"),  # type: ignore[arg-type]
        emg=signals("emg"),  # type: ignore[arg-type]
        torque_biological=signals("torque_biological", _torque_name),  # type: ignore[arg-type]
        torque_exo=signals("torque_exo", _torque_name),  # type: ignore[arg-type]
        muscle_forces=signals("muscle_forces"),
        segments=segments,
    )


def load_recordings(
    folders: Sequence[str | PathLike[str]], *, conditions: str | PathLike[str] | None = None
) -> list[WalkingRecording]:
    """Load several recordings (see :func:`load_recording`)."""
    return [load_recording(f, conditions=conditions) for f in folders]
