"""Reading a recording back: every record's checksum and number checked, a torn end bounded.

:func:`read_recording` reads a folder written by :class:`~nmbc.runtime.recording.RecordingWriter`
(streams, events, the session); :func:`read_stream` one ``.rec`` file. A torn end (a partial last
record, trailing records whose checksum fails) is dropped, and said so, only when a crash can
explain it; anything else is a :class:`~nmbc.errors.DataError` naming the file and the record.
"""

from __future__ import annotations

import json
import logging
import math
import os
import struct
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc._files import read_bytes, read_text
from nmbc.errors import DataError
from nmbc.runtime._recformat import CRC, MAGIC, MAGIC_V1, record_dtype

__all__ = ["RecordedStream", "Recording", "read_recording", "read_stream"]

log = logging.getLogger(__name__)

_TAIL_CHECK = 64  # trailing records checked with verify_all=False


@dataclass(frozen=True)
class RecordedStream:
    """One stream read back from a recording.

    Attributes
    ----------
    name, kind, channel_names, units, nominal_rate, meta
        From the file's header.
    seq
        Record numbers, ``(n,)``.
    timestamp
        LSL time stamps, s, ``(n,)``.
    clock
        Local clock at arrival or publication, s, ``(n,)``.
    values
        ``(n, n_channels)``, SI units.
    dropped_records
        Records at the end that were torn or failed their checksum (dropped).
    dropped_bytes
        Bytes at the end that did not form a whole record (dropped).
    path
        The file.
    """

    name: str
    kind: str
    channel_names: tuple[str, ...]
    units: str | tuple[str, ...]
    nominal_rate: float
    meta: dict[str, Any]
    seq: np.ndarray
    timestamp: np.ndarray
    clock: np.ndarray
    values: np.ndarray
    dropped_records: int = 0
    dropped_bytes: int = 0
    path: str = ""

    @property
    def n_records(self) -> int:
        """Number of records kept."""
        return int(self.seq.shape[0])


@dataclass(frozen=True)
class Recording:
    """A recording folder read back: streams, events and the session description."""

    path: str
    session: dict[str, Any]
    streams: dict[str, RecordedStream]
    events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def faults(self) -> list[dict[str, Any]]:
        """The events that are faults."""
        return [e for e in self.events if e.get("event") == "fault"]

    def __getitem__(self, name: str) -> RecordedStream:
        try:
            return self.streams[name]
        except KeyError:
            raise DataError(
                f"recording has no stream '{name}' (streams: {', '.join(self.streams) or 'none'})",
                self.path,
            ) from None


def _torn_bound(header: Mapping[str, Any], rec: np.ndarray, keep: int) -> tuple[int, float, float]:
    """The most trailing records a crash can tear: ``(records, rate Hz, window s)``.

    A record waits in memory at most two flush intervals (the writer is kicked, else wakes
    every interval) before it is written, and at most the fsync interval more before it is on
    the disk (a power cut); twice that many records at the stream's rate, plus a few, allow
    for bursts (a chunk of EMG is appended at once).
    """
    flush = float(header.get("flush_interval_s") or 0.02)
    fsync = header.get("fsync_interval_s", 0.05)
    # Without fsync the OS writes dirty pages back within its own 30 s (Linux's default).
    window = 2.0 * 2.0 * flush + (30.0 if fsync is None else float(fsync))
    rate = float(header.get("nominal_rate") or 0.0)
    if rate <= 0.0 and keep >= 2:
        span = float(rec["clock"][keep - 1] - rec["clock"][0])
        rate = (keep - 1) / span if span > 0 else 0.0
    return math.ceil(2.0 * rate * window) + 16, rate, window


def read_stream(
    path: str | PathLike[str], *, verify_all: bool = True, allow_torn: bool = True
) -> RecordedStream:
    """Read one ``.rec`` file; drops a torn tail, raises on damage.

    Parameters
    ----------
    path
        The file.
    verify_all
        Check every record's checksum (the default; a compiled loop makes it cheap). ``False``
        checks only the last 64 (and every record number).
    allow_torn
        Accept a torn end (trailing records that fail their checksum, or a partial record),
        bounded by what a crash can leave (see :func:`_torn_bound`). ``False`` for a recording
        that ended cleanly: it was flushed and synced, so any such end is damage.

    Raises
    ------
    DataError
        Naming the file (and the record): bad magic, unreadable or damaged header, damage
        before the end, a damaged end longer than a crash can tear.
    """
    from nmbc.runtime import _kernels as K  # noqa: N812

    p = Path(path)
    raw = read_bytes(p, what="stream recording")
    magic = raw[: len(MAGIC)]
    if len(raw) < len(MAGIC) + 4 or magic not in (MAGIC, MAGIC_V1):
        raise DataError("not an nmbc stream recording (bad magic number)", p)
    (hlen,) = struct.unpack_from("<I", raw, len(MAGIC))
    head = len(MAGIC) + (8 if magic == MAGIC else 4)
    start = head + hlen
    if start > len(raw):
        raise DataError(f"header of {hlen} bytes is cut short (file has {len(raw)})", p)
    if magic == MAGIC:
        (crc,) = CRC.unpack_from(raw, len(MAGIC) + 4)
        if zlib.crc32(raw[len(MAGIC) : len(MAGIC) + 4] + raw[head:start]) != crc:
            raise DataError(
                "header is damaged (checksum mismatch): its channel labels, units and rates "
                "cannot be trusted",
                p,
            )
    else:
        log.warning("%s: format 1 recording, its header has no checksum", p)
    try:
        header = json.loads(raw[head:start].decode("utf-8"))
        channels = tuple(str(c) for c in header["channels"])
        size = int(header["record_size"])
        name = str(header["stream"])
        kind = str(header["kind"])
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise DataError(f"unreadable stream header ({exc})", p) from None
    k = len(channels)
    dtype = record_dtype(k)
    if size != dtype.itemsize:
        raise DataError(
            f"record_size {size} does not match {k} channels ({dtype.itemsize} bytes)", p
        )
    body = raw[start:]
    n = len(body) // size
    dropped_bytes = len(body) - n * size
    rec = np.frombuffer(body, dtype=dtype, count=n)
    rows = np.frombuffer(body, dtype=np.uint8, count=n * size).reshape(n, size)
    first = 0 if verify_all else max(0, n - _TAIL_CHECK)
    crc = np.zeros(n - first, dtype=np.uint32)
    K._crc32_rows(rows[first:], size - CRC.size, K.CRC_TABLES, crc)
    bad = np.flatnonzero(crc != rec["crc"][first:]) + first
    # Trailing records with a bad checksum are the torn end of a crash: drop them, if a
    # crash can explain them.
    keep = n
    j = bad.size - 1
    while j >= 0 and bad[j] == keep - 1:
        keep -= 1
        j -= 1
    dropped_records = n - keep
    if dropped_records or dropped_bytes:
        if not allow_torn:
            raise DataError(
                f"the last {dropped_records} records fail their checksum"
                + (f" and {dropped_bytes} bytes do not form a record" if dropped_bytes else "")
                + ", but the recording ended cleanly (it was flushed and synced): the file is "
                "damaged",
                p,
            )
        limit, rate, window = _torn_bound(header, rec, keep)
        if dropped_records > limit:
            raise DataError(
                f"the last {dropped_records} records fail their checksum: more than a crash "
                f"can tear (at most {limit} at {rate:.0f} Hz, {window * 1e3:.0f} ms of "
                "writing): the file is damaged",
                p,
            )
    if j >= 0:
        raise DataError(f"record {int(bad[0])} is damaged (checksum mismatch) before the end", p)
    rec = rec[:keep]
    seq = rec["seq"]
    if keep:
        wrong = np.flatnonzero(seq != np.arange(keep, dtype=np.uint64))
        if wrong.size:
            i = int(wrong[0])
            raise DataError(
                f"record {i} has sequence number {int(seq[i])} (expected {i}): damaged file", p
            )
    if dropped_records or dropped_bytes:
        log.warning(
            "%s: dropped a torn end (%d records, %d bytes)", p, dropped_records, dropped_bytes
        )
    units = header.get("units", "")
    return RecordedStream(
        name=name,
        kind=kind,
        channel_names=channels,
        units=units if isinstance(units, str) else tuple(units),
        nominal_rate=float(header.get("nominal_rate", 0.0)),
        meta=dict(header.get("meta", {})),
        seq=np.array(seq),
        timestamp=np.array(rec["timestamp"]),
        clock=np.array(rec["clock"]),
        values=np.array(rec["values"]).reshape(keep, k),
        dropped_records=dropped_records,
        dropped_bytes=dropped_bytes,
        path=str(p),
    )


def read_recording(path: str | PathLike[str], *, verify_all: bool = True) -> Recording:
    """Read a recording folder (streams, events, session), tolerating a torn end.

    Every record's checksum is checked (``verify_all=False``: the last 64 of each stream);
    a torn end is accepted only if the recording did not end cleanly (see :func:`read_stream`).

    Raises
    ------
    DataError
        If the folder does not exist or holds no stream files, a stream the session lists is
        missing, or a file is damaged.
    """
    p = Path(path)
    if not p.exists():
        raise DataError("recording folder not found", p)
    if not p.is_dir():
        raise DataError("is a file, expected a recording folder", p)
    files = sorted(p.glob("*.rec"))
    if not files:
        raise DataError("no stream files (*.rec): not an nmbc recording", p)
    session: dict[str, Any] = {}
    sp = p / "session.json"
    if os.path.lexists(sp):
        try:
            session = json.loads(read_text(sp, what="session file", max_bytes=64 * 1024**2))
        except json.JSONDecodeError as exc:
            raise DataError(f"unreadable session file ({exc})", sp) from None
        if not isinstance(session, dict):
            raise DataError("session file does not hold a JSON object", sp)
    declared = session.get("streams") or list(session.get("records") or {})
    missing = [str(n) for n in declared if not (p / f"{n}.rec").is_file()]
    if missing:
        raise DataError(
            "the session lists stream(s) whose file is missing: "
            + ", ".join(f"{n}.rec" for n in missing)
            + " (a recording without them would export without their tables)",
            p,
        )
    ended = "ended" in session
    streams = {}
    for f in files:
        s = read_stream(f, verify_all=verify_all, allow_torn=not ended)
        streams[s.name] = s
    events: list[dict[str, Any]] = []
    ep = p / "events.jsonl"
    if os.path.lexists(ep):
        lines = read_bytes(ep, what="event file").split(b"\n")
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                if i == len(lines) - 1:  # torn last line
                    log.warning("%s: dropped a torn last line", ep)
                    continue
                raise DataError("unreadable event", ep, line=i + 1) from None
    return Recording(str(p), session, streams, events)
