"""Export of a recording to the OpenSim tables and `recording.toml` that `nmbc analyze` reads."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc import __version__
from nmbc._files import check_output_dir, read_bytes, write_bytes, write_text
from nmbc._toml import dumps_toml
from nmbc.errors import DataError
from nmbc.runtime.recording_read import read_recording

__all__ = ["EXPORT_FILES", "ExportResult", "export_recording"]

log = logging.getLogger(__name__)

# Stream → file written by export (the analysis reads these names; docs/architecture.md and
# docs/analysis.md). ``torque_exo.sto`` is the measured actuator torque when there is one, else
# the command (see export_recording).
EXPORT_FILES: dict[str, str] = {
    "angles": "angles.sto",
    "excitations": "emg.sto",
    "emg": "emg_input.sto",
    "torque_biological": "torque_biological.sto",
    "command": "torque_command.sto",
    "actuator": "torque_exo.sto",
}
EXO_CONDITIONS = ("assisted", "non-assisted")


def _increasing(t: np.ndarray) -> np.ndarray:
    """Mask keeping the first of each run of non-increasing time stamps."""
    keep = np.ones(t.shape[0], dtype=bool)
    last = -math.inf
    for i, v in enumerate(t):
        if v > last:
            last = v
        else:
            keep[i] = False
    return keep


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_recording` wrote."""

    output: str
    files: dict[str, str]
    rows: dict[str, int]
    time_origin: float
    dropped_rows: dict[str, int]
    faults: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "output": self.output,
            "files": self.files,
            "rows": self.rows,
            "time_origin_s": self.time_origin,
            "dropped_rows": self.dropped_rows,
            "faults": self.faults,
        }


def export_recording(
    path: str | PathLike[str],
    output: str | PathLike[str],
    *,
    verify_all: bool = True,
    conditions: str | PathLike[str] | None = None,
) -> ExportResult:
    """Write a recording as OpenSim ``.sto`` files plus ``recording.toml`` for the analysis.

    Files: ``angles.sto`` (rad, ``inDegrees=no``), ``emg.sto`` (excitations by channel),
    ``torque_biological.sto``, ``torque_command.sto`` (the command) and ``torque_exo.sto``: the
    measured actuator torque when the recording has one (simulated or hardware actuator), else
    the command. ``emg_input.sto`` holds the EMG stream as received; after an online
    calibration also ``calibrated_online.toml`` (the final subject) and
    ``online_calibration.json`` (candidates, swaps). Time is seconds from the
    first input sample. ``recording.toml`` follows the analysis' schema (``subject``,
    ``support_ratio``, ``exo_condition``, ``name``, ``conditions``; everything else under
    ``[info]``, including ``time_origin_s``, the LSL time stamp of time zero). Rows whose time
    stamp does not increase are dropped (counted in the result).

    Parameters
    ----------
    path
        The recording folder.
    output
        Folder for the tables.
    verify_all
        Check every record's checksum (the default; ``False``: the last 64 per stream).
    conditions
        A conditions CSV (``start_s,end_s,label,kind``, seconds from the first frame) copied
        next to the tables and named in ``recording.toml``.

    Raises
    ------
    DataError
        If the recording is unreadable, has none of the streams above, or its session lacks
        the support ratio; if the conditions file is missing.
    """
    from nmbc.io.sto import Table, write_table

    out = check_output_dir(output)
    rec = read_recording(path, verify_all=verify_all)
    present = [s for s in EXPORT_FILES if s in rec.streams and rec.streams[s].n_records > 0]
    if not present:
        raise DataError(
            "recording has none of the streams "
            + ", ".join(EXPORT_FILES)
            + f" with data (streams: {', '.join(rec.streams)})",
            rec.path,
        )
    ses = rec.session
    ratio = ses.get("support_ratio")
    if not isinstance(ratio, int | float) or not 0.0 <= float(ratio) <= 1.0:
        raise DataError(
            f"session.json: support_ratio must be a number in 0..1, got {ratio!r}", rec.path
        )
    exo = ses.get("exo_condition") or ("assisted" if ratio > 0 else "non-assisted")
    if exo not in EXO_CONDITIONS:
        raise DataError(
            f"session.json: exo_condition must be assisted or non-assisted, got {exo!r}",
            rec.path,
        )
    if conditions is not None and not Path(conditions).is_file():
        raise DataError("conditions file not found", conditions)
    inputs = [rec.streams[s] for s in present if rec.streams[s].kind == "input"] or [
        rec.streams[s] for s in present
    ]
    t0 = float(min(s.timestamp[0] for s in inputs))
    targets = [(s, EXPORT_FILES[s]) for s in present]
    if "actuator" not in present and "command" in present:
        targets.append(("command", "torque_exo.sto"))
    files: dict[str, str] = {}
    rows: dict[str, int] = {}
    dropped: dict[str, int] = {}
    for name, filename in targets:
        key = Path(filename).stem
        s = rec.streams[name]
        keep = _increasing(s.timestamp)
        dropped[key] = int((~keep).sum())
        if dropped[key]:
            log.warning("%s: %d rows with non-increasing time dropped", filename, dropped[key])
        table = Table(
            s.timestamp[keep] - t0,
            s.values[keep],
            s.channel_names,
            title=f"nmbc recording: {name}",
        )
        meta = {"nmbc_stream": name, "time_origin_lsl": f"{t0:.9f}"}
        files[key] = str(
            write_table(out / filename, table, style="opensim4", in_degrees=False, metadata=meta)
        )
        rows[key] = int(keep.sum())
    subject = ses.get("subject_name") or Path(str(ses.get("subject") or "")).stem
    summary: dict[str, Any] = {
        "schema_version": 1,
        "subject": subject or Path(rec.path).name,
        "support_ratio": float(ratio),
        "exo_condition": exo,
        "name": ses.get("name") or Path(rec.path).name,
    }
    if conditions is not None:
        write_bytes(out / "conditions.csv", read_bytes(conditions, what="conditions file"))
        summary["conditions"] = "conditions.csv"
        files["conditions"] = str(out / "conditions.csv")
    summary["info"] = {
        "started": ses.get("started", ""),
        "ended": ses.get("ended", ""),
        "completed": "ended" in ses,
        "time_origin_s": t0,
        "source": str(Path(rec.path).resolve()),
        "subject_file": str(ses.get("subject", "")),
        "nmbc_version": __version__,
        "n_faults": len(rec.faults),
        "torque_exo": "actuator (measured)" if "actuator" in present else "command",
    }
    # An online calibration's outcome (nmbc run --calibrate-online): the final subject file.
    for extra in ("calibrated_online.toml", "online_calibration.json"):
        src = Path(rec.path) / extra
        if src.is_file():
            write_bytes(out / extra, read_bytes(src, what="online calibration file"))
            files[extra.split(".")[0]] = str(out / extra)
    write_text(out / "recording.toml", dumps_toml(summary))
    files["recording"] = str(out / "recording.toml")
    return ExportResult(str(out), files, rows, t0, dropped, len(rec.faults))
