"""OpenSim table files (``.sto``, ``.mot``): read and write every header style seen in practice.

Header styles
-------------
All styles put header lines before a line ``endheader``; ``key=value`` lines are metadata, a first
line without ``=`` is the title, anything else is kept as a comment. Then comes one line of column
labels, the first being ``time``, then rows of numbers separated by tabs or runs of spaces.

* OpenSim 4.x (``version=3``, ``OpenSimVersion=...``, ``DataType=...``), the default when writing.
* OpenSim 3.x / IK and ID output (``version=1``, ``nRows``, ``nColumns``, ``inDegrees``).
* The short CEINMS style (title, ``nRows``, ``nColumns``, ``endheader``), as in ``emgFilt.sto``.

Labels and units
----------------
Path-style labels written by OpenSim 4.x (states and coordinates tables, Moco) are mapped to
short names (:func:`canonical_label`): ``/jointset/ankle_r/ankle_angle_r/value`` becomes the
coordinate's name ``ankle_angle_r``, its ``/speed`` becomes ``ankle_angle_r_speed`` (a speed,
never taken for the coordinate); the original labels stay in :attr:`Table.source_labels`.

Header counts
-------------
OpenSim reads the columns from the label line and the rows from the data; the ``nRows`` and
``nColumns`` header lines are not used to parse (tools that drop columns often leave them
stale). nmbc does the same: a count that contradicts the file is a warning (logged and kept in
:attr:`Table.notes`), not an error.

Inside nmbc angles are radians. With ``inDegrees=yes`` on disk, :func:`read_table` converts the
angular columns to radians at the boundary and records ``in_degrees_on_disk=True``. Which columns
are angular is decided by :func:`is_translational_label` unless the caller passes
``angular_columns`` explicitly (for instance from an OpenSim model's coordinate types): labels
ending in ``_tx``, ``_ty``, ``_tz``, and force, point, torque and translation columns, are not
angles. Of path-style labels only a coordinate's ``/value`` and ``/speed`` under ``/jointset/``
can be angular (rad, rad/s); ``/forceset/...`` and other component outputs (activations, fibre
lengths, forces) never are.
"""

from __future__ import annotations

import io
import logging
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from os import PathLike
from pathlib import Path

import numpy as np

from nmbc._files import read_bytes, write_text
from nmbc.errors import DataError

__all__ = [
    "Table",
    "canonical_label",
    "is_speed_label",
    "is_translational_label",
    "read_table",
    "write_table",
]

log = logging.getLogger(__name__)

#: Largest table read (bytes): an hour of 16 channels of raw EMG at 2 kHz is about 1.5 GB.
MAX_TABLE_BYTES = 2 * 1024**3

_TRUE = {"yes", "true", "1", "y"}
_FALSE = {"no", "false", "0", "n"}
# Labels that are never angles, whatever inDegrees says. Kept narrow on purpose: a false
# "translational" keeps degrees inside nmbc, a false "angular" scales a length by pi/180; both are
# avoided by passing angular_columns from the model when it is known.
_TRANSLATIONAL = re.compile(
    r"(_t[xyz]$)|(^t[xyz]$)|force|torque|_p[xyz]$|_v[xyz]$|translation|_tx_|_ty_|_tz_"
)


def is_translational_label(label: str) -> bool:
    """Whether a column label names a non-angular quantity (translation, force, torque, point).

    Parameters
    ----------
    label
        Canonical column label such as ``pelvis_tx`` or ``ankle_angle_r``.
    """
    return bool(_TRANSLATIONAL.search(label.lower()))


def is_speed_label(label: str) -> bool:
    """Whether a label as written in the file is a coordinate's speed
    (``/jointset/<joint>/<coordinate>/speed``)."""
    parts = [p for p in label.strip().split("/") if p]
    return label.strip().startswith("/") and len(parts) >= 2 and parts[-1] == "speed"


def _may_be_angle(source_label: str) -> bool:
    # A path-style label names a component output: only a coordinate's value or speed
    # (under /jointset/) can hold an angle; an activation or a fibre length never does.
    label = source_label.strip()
    if not label.startswith("/"):
        return True
    parts = [p for p in label.split("/") if p]
    return len(parts) >= 3 and parts[0] == "jointset" and parts[-1] in ("value", "speed")


def canonical_label(label: str) -> str:
    """Map an OpenSim path-style label to a short name.

    ``/jointset/ankle_r/ankle_angle_r/value`` → ``ankle_angle_r``;
    ``/jointset/ankle_r/ankle_angle_r/speed`` → ``ankle_angle_r_speed``;
    ``/forceset/soleus_r/activation`` → ``soleus_r_activation``.
    Labels that are not path-style are returned stripped and unchanged.
    """
    label = label.strip()
    if not label.startswith("/"):
        return label
    parts = [p for p in label.split("/") if p]
    if not parts:
        return label
    if len(parts) == 1:
        return parts[0]
    if parts[-1] == "value":
        return parts[-2]
    return f"{parts[-2]}_{parts[-1]}"


@dataclass(frozen=True)
class Table:
    """A time series table read from or written to an OpenSim ``.sto``/``.mot`` file.

    Attributes
    ----------
    time
        Time stamps in s, shape ``(n_rows,)``, strictly increasing.
    data
        Values in SI units (angles in rad), shape ``(n_rows, n_columns)``; ``time`` excluded.
    labels
        Canonical column labels (see :func:`canonical_label`), ``time`` excluded.
    title
        First header line when it is not ``key=value`` (may be empty).
    metadata
        ``key=value`` header lines, keys as written.
    comments
        Other header lines.
    in_degrees_on_disk
        Whether the file declared ``inDegrees=yes`` (``None`` if it did not say).
    angular_columns
        Labels that were treated as angles (converted from degrees on reading).
    source_labels
        Column labels exactly as in the file.
    path
        File the table came from, if any.
    notes
        What the reader noticed and accepted (a stale ``nColumns`` or ``nRows``), also logged.
    """

    time: np.ndarray
    data: np.ndarray
    labels: tuple[str, ...]
    title: str = ""
    metadata: dict[str, str] = field(default_factory=dict)
    comments: tuple[str, ...] = ()
    in_degrees_on_disk: bool | None = None
    angular_columns: tuple[str, ...] = ()
    source_labels: tuple[str, ...] = ()
    path: str | None = None
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        time = np.asarray(self.time, dtype=float)
        data = np.asarray(self.data, dtype=float)
        if data.ndim == 1:
            data = data[:, None]
        if data.shape != (time.shape[0], len(self.labels)):
            raise DataError(
                f"table data has shape {data.shape}, "
                f"expected ({time.shape[0]}, {len(self.labels)})",
                self.path,
            )
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "labels", tuple(self.labels))
        if not self.source_labels:
            object.__setattr__(self, "source_labels", tuple(self.labels))

    @property
    def n_rows(self) -> int:
        """Number of rows (time frames)."""
        return int(self.time.shape[0])

    @property
    def n_columns(self) -> int:
        """Number of data columns, ``time`` excluded."""
        return len(self.labels)

    @property
    def duration(self) -> float:
        """Time from the first to the last row, in s."""
        return float(self.time[-1] - self.time[0]) if self.n_rows > 1 else 0.0

    @property
    def rate(self) -> float:
        """Sampling rate in Hz from the median time step (``nan`` with fewer than two rows)."""
        if self.n_rows < 2:
            return math.nan
        return float(1.0 / np.median(np.diff(self.time)))

    @property
    def is_uniform(self) -> bool:
        """Whether time steps are equal to within 1 % of the median step."""
        if self.n_rows < 3:
            return True
        dt = np.diff(self.time)
        return bool(np.all(np.abs(dt - np.median(dt)) <= 0.01 * np.median(dt)))

    def index(self, label: str) -> int:
        """Position of a column; raises :class:`DataError` naming the file and column if absent."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise DataError(
                f"required column is missing (columns: {', '.join(self.labels[:12])}"
                f"{', ...' if len(self.labels) > 12 else ''})",
                self.path,
                column=label,
            ) from None

    def column(self, label: str) -> np.ndarray:
        """Values of one column (a view), in SI units."""
        return self.data[:, self.index(label)]

    def select(self, labels: Sequence[str]) -> Table:
        """A table with only the given columns, in the given order."""
        idx = [self.index(lab) for lab in labels]
        return replace(
            self,
            data=self.data[:, idx],
            labels=tuple(labels),
            source_labels=tuple(self.source_labels[i] for i in idx),
            angular_columns=tuple(c for c in self.angular_columns if c in labels),
        )

    def has(self, label: str) -> bool:
        """Whether a column exists."""
        return label in self.labels


def _parse_bool(value: str, key: str, path: str, line: int) -> bool:
    v = value.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise DataError(f"unknown value '{value.strip()}' for {key} (expected yes or no)", path, line)


def read_table(
    path: str | PathLike[str],
    *,
    angular_columns: Iterable[str] | None = None,
    allow_nonfinite: bool = False,
) -> Table:
    """Read an OpenSim ``.sto``/``.mot`` file.

    Parameters
    ----------
    path
        The file.
    angular_columns
        Labels (canonical) of the columns that hold angles, converted from degrees when the file
        says ``inDegrees=yes``. ``None`` decides by :func:`is_translational_label`.
    allow_nonfinite
        Accept ``nan``/``inf`` cells instead of raising.

    Returns
    -------
    Table
        Values in SI units (angles in rad).

    Raises
    ------
    DataError
        Naming the file and the line or column: missing ``endheader``, no or duplicated labels,
        ragged rows, non-numeric cells, NaN or inf, duplicated or decreasing time, unknown
        ``inDegrees`` value, a non-integer ``nColumns``/``nRows``. A count that contradicts
        the file is a warning (:attr:`Table.notes`), as OpenSim reads such files.
    """
    p = Path(path)
    spath = str(p)
    # Bounded, regular files only: a path to a pipe or a device (/dev/zero) never ends.
    raw = read_bytes(p, what=".sto or .mot file", max_bytes=MAX_TABLE_BYTES)
    try:
        text = raw.decode("utf-8-sig", errors="strict")
    except UnicodeDecodeError as exc:
        raise DataError(f"not a text file ({exc.reason})", spath) from None
    lines = text.splitlines()

    end = None
    for i, raw in enumerate(lines):
        if raw.strip().lower() == "endheader":
            end = i
            break
    if end is None:
        raise DataError(
            "no 'endheader' line: not an OpenSim .sto/.mot file (the header must end with a "
            "line 'endheader')",
            spath,
        )

    title = ""
    metadata: dict[str, str] = {}
    comments: list[str] = []
    in_degrees: bool | None = None
    n_columns_declared: int | None = None
    n_rows_declared: int | None = None
    for i in range(end):
        raw = lines[i].strip()
        if not raw:
            continue
        if "=" in raw:
            key, _, value = raw.partition("=")
            key = key.strip()
            metadata[key] = value.strip()
            lkey = key.lower()
            if lkey == "indegrees":
                in_degrees = _parse_bool(value, key, spath, i + 1)
            elif lkey in ("ncolumns", "nrows"):
                try:
                    n = int(value.strip())
                except ValueError:
                    raise DataError(
                        f"{key} must be an integer, got '{value.strip()}'", spath, i + 1
                    ) from None
                if lkey == "ncolumns":
                    n_columns_declared = n
                else:
                    n_rows_declared = n
        elif i == 0:
            title = raw
        else:
            comments.append(raw)

    # Column labels: first non-blank line after endheader.
    j = end + 1
    while j < len(lines) and not lines[j].strip():
        j += 1
    if j >= len(lines):
        raise DataError("no column labels after 'endheader'", spath, end + 1)
    label_line = lines[j].rstrip("\r\n")
    raw_labels = (
        [s.strip() for s in label_line.strip().split("\t")]
        if "\t" in label_line
        else label_line.split()
    )
    raw_labels = [s for s in raw_labels if s]
    if not raw_labels or raw_labels[0].lower() != "time":
        first = raw_labels[0] if raw_labels else ""
        raise DataError(f"first column must be 'time', found '{first}'", spath, j + 1)
    source_labels = raw_labels[1:]
    labels = [canonical_label(s) for s in source_labels]
    seen: dict[str, int] = {}
    for k, lab in enumerate(labels):
        if lab in seen:
            raise DataError("duplicated column label", spath, j + 1, column=source_labels[k])
        seen[lab] = k
    n_cols = len(raw_labels)
    notes: list[str] = []
    # CEINMS writes nColumns without time on some files and with it on others. OpenSim parses
    # by the label line and ignores the count (tools that drop columns leave it stale), so a
    # count that fits neither is noted, not refused: every row is still checked against the
    # labels below.
    if n_columns_declared is not None and n_columns_declared not in (n_cols, n_cols - 1):
        notes.append(
            f"header says nColumns={n_columns_declared} but the label line has {n_cols} columns "
            f"(time included); read by the label line, as OpenSim does"
        )

    rows: list[list[str]] = []
    row_lines: list[int] = []
    for k in range(j + 1, len(lines)):
        s = lines[k].strip()
        if not s:
            continue
        parts = s.split()
        if len(parts) != n_cols:
            raise DataError(
                f"ragged row: {len(parts)} values, expected {n_cols} (one per column label)",
                spath,
                k + 1,
            )
        rows.append(parts)
        row_lines.append(k + 1)
    if not rows:
        raise DataError("no data rows", spath, j + 1)
    try:
        values = np.array(rows, dtype=float)
    except ValueError:
        # Slow path only on failure: find the first cell that is not a number.
        parsed = []
        for parts, ln in zip(rows, row_lines, strict=True):
            row = []
            for c, cell in enumerate(parts):
                try:
                    row.append(float(cell))
                except ValueError:
                    raise DataError(
                        f"not a number: '{cell[:40]}'", spath, ln, column=raw_labels[c]
                    ) from None
            parsed.append(row)
        values = np.array(parsed, dtype=float)
    if not allow_nonfinite:
        bad = ~np.isfinite(values)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise DataError(
                f"non-finite value '{rows[r][c]}'", spath, row_lines[r], column=raw_labels[c]
            )
    time = values[:, 0]
    dt = np.diff(time)
    if dt.size and not np.all(dt > 0):
        r = int(np.argmax(~(dt > 0))) + 1
        kind = "duplicated" if dt[r - 1] == 0 else "decreasing"
        raise DataError(
            f"{kind} time {time[r]:.6g} s after {time[r - 1]:.6g} s (time must increase strictly)",
            spath,
            row_lines[r],
            column="time",
        )
    if n_rows_declared is not None and n_rows_declared != len(rows):
        notes.append(f"header says nRows={n_rows_declared}, the file has {len(rows)} rows")
    for note in notes:
        log.warning("%s: %s", spath, note)

    data = values[:, 1:]
    if angular_columns is None:
        angular = tuple(
            lab
            for lab, src in zip(labels, source_labels, strict=True)
            if _may_be_angle(src) and not is_translational_label(lab)
        )
    else:
        wanted = set(angular_columns)
        angular = tuple(lab for lab in labels if lab in wanted)
    if in_degrees:
        idx = [labels.index(a) for a in angular]
        data = data.copy()
        data[:, idx] = np.deg2rad(data[:, idx])
    return Table(
        time=time,
        data=data,
        labels=tuple(labels),
        title=title,
        metadata=metadata,
        comments=tuple(comments),
        in_degrees_on_disk=in_degrees,
        angular_columns=angular if in_degrees else (),
        source_labels=tuple(source_labels),
        path=spath,
        notes=tuple(notes),
    )


def write_table(
    path: str | PathLike[str],
    table: Table,
    *,
    style: str = "opensim4",
    in_degrees: bool = False,
    angular_columns: Iterable[str] | None = None,
    metadata: dict[str, str] | None = None,
    precision: int = 10,
) -> Path:
    """Write a table as an OpenSim ``.sto``/``.mot`` file.

    Parameters
    ----------
    path
        Output file; parent folders are created.
    table
        Values in SI units (angles in rad).
    style
        ``"opensim4"`` (``version=3`` with ``OpenSimVersion``, read by OpenSim 4.x),
        ``"version1"`` (OpenSim 3 / IK output style) or ``"ceinms"`` (title, nRows, nColumns).
    in_degrees
        Write angular columns in degrees and declare ``inDegrees=yes``.
    angular_columns
        Columns that hold angles (for ``in_degrees``); defaults to the table's
        ``angular_columns`` or, if empty, to :func:`is_translational_label`.
    metadata
        Extra ``key=value`` header lines (e.g. processing settings). Keys must not contain ``=``
        or newlines.
    precision
        Significant digits.

    Returns
    -------
    Path
        The file written.
    """
    if style not in ("opensim4", "version1", "ceinms"):
        raise DataError(f"unknown style '{style}' (opensim4, version1 or ceinms)", path)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    data = np.array(table.data, dtype=float)
    labels = list(table.labels)
    for lab in labels:
        if not lab or any(ch.isspace() for ch in lab):
            raise DataError("column labels must be non-empty and without whitespace", p, column=lab)
    if in_degrees:
        if angular_columns is None:
            angular_columns = table.angular_columns or [
                lab for lab in labels if not is_translational_label(lab)
            ]
        idx = [labels.index(a) for a in angular_columns if a in labels]
        data[:, idx] = np.rad2deg(data[:, idx])
    title = table.title or p.stem
    n_rows, n_cols = data.shape[0], len(labels) + 1
    header: list[str] = []
    if style == "opensim4":
        header += [title, "version=3", "OpenSimVersion=4.6", "DataType=double"]
        header += [f"nRows={n_rows}", f"nColumns={n_cols}"]
        header.append(f"inDegrees={'yes' if in_degrees else 'no'}")
    elif style == "version1":
        header += [title, "version=1", f"nRows={n_rows}", f"nColumns={n_cols}"]
        header.append(f"inDegrees={'yes' if in_degrees else 'no'}")
    else:
        header += [title, f"nRows={n_rows}", f"nColumns={n_cols}"]
        if in_degrees:  # the short style has no units line; never leave degrees undeclared
            header.append("inDegrees=yes")
    for key, value in (metadata or {}).items():
        if "=" in key or "\n" in key or "\n" in str(value):
            raise DataError(f"metadata key '{key}' must not contain '=' or newlines", p)
        header.append(f"{key}={value}")
    header.append("endheader")
    fmt = f"%.{precision}g"
    out = np.column_stack([table.time, data])
    fh = io.StringIO()
    fh.write("\n".join(header) + "\n")
    fh.write("\t".join(["time", *labels]) + "\n")
    np.savetxt(fh, out, fmt=fmt, delimiter="\t")
    # A new file renamed over the target: a symlink planted at its name is replaced, never
    # written through.
    write_text(p, fh.getvalue())
    return p
