"""Crash-safe recording of every input sample and every output, and export to OpenSim tables.

Layout of a recording folder
----------------------------
``session.json``
    Who and what: subject, support ratio, condition, settings, start time; rewritten at the end
    with the loop's report (absent from the end state if the process was killed).
``<stream>.rec``
    One append-only binary file per stream (inputs ``emg``, ``angles``; outputs
    ``excitations``, ``torque_biological``, ``command``, ``actuator``).
``events.jsonl``
    One JSON object per line: faults (time, cause, stream, detail), resets, start and stop.

Binary stream file
------------------
An 8-byte magic ``NMBCREC2``, a little-endian ``uint32`` header length, a ``uint32`` CRC-32 of
the length and the header, then that many bytes of UTF-8 JSON (``stream``, ``kind``,
``channels``, ``units``, ``nominal_rate``, ``record_size``, ``fields``, ``flush_interval_s``,
``fsync_interval_s``), padded with spaces. (Files of format 1, magic ``NMBCREC1``, have no
header checksum; they are read with a warning.) Then fixed-size little-endian records::

    uint64 seq        0, 1, 2, ... (a hole or a repeat means damage)
    float64 timestamp LSL time stamp of the sample, s (outputs: the time they refer to)
    float64 clock     local clock when it was received or published, s
    float64 x[k]      the k channel values, SI units
    uint32 crc32      zlib.crc32 of the bytes above

Durability
----------
The loop thread packs records into memory; a writer thread ``write()``-s them every
``flush_interval`` (20 ms) and ``fsync()``-s every ``fsync_interval`` (50 ms). Killing the
process (``kill -9``) loses only what was not yet written (≤ ``flush_interval`` plus the writer's
wake-up delay; the page cache survives the process); a power cut loses at most
``fsync_interval`` more. :func:`read_recording` checks every record's checksum and number; it
drops a torn last record (a partial write) and trailing records whose checksum fails, as long as
they are no more than a crash can leave (a few flush intervals' worth) and the recording did not
end cleanly, and reports how much it dropped; anything else is damage (a ``DataError`` naming the
file and the record). ``session.json`` lists the streams as they are added: a recording without
one of them is refused.

Files are created with ``O_EXCL | O_NOFOLLOW`` (a folder that holds any file of a recording is
refused, and a symlink planted there is never followed); ``session.json`` is replaced atomically.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import struct
import threading
import zlib
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc import __version__
from nmbc._files import check_output_dir, read_bytes, read_text, write_bytes, write_text
from nmbc._toml import dumps_toml
from nmbc.errors import DataError, NmbcError

__all__ = [
    "MAGIC",
    "MAGIC_V1",
    "RecordedStream",
    "Recording",
    "RecordingWriter",
    "StreamRecorder",
    "export_recording",
    "read_recording",
]

log = logging.getLogger(__name__)

MAGIC = b"NMBCREC2"
MAGIC_V1 = b"NMBCREC1"  # format 1: no header checksum (read, with a warning)
_HEAD = struct.Struct("<Qdd")
_CRC = struct.Struct("<I")
_TAIL_CHECK = 64  # trailing records checked with verify_all=False
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
#: Files of a recording: a folder holding any of them is not written into.
_RECORDING_FILES = ("session.json", "events.jsonl")


def _record_dtype(k: int) -> np.dtype:
    return np.dtype(
        [
            ("seq", "<u8"),
            ("timestamp", "<f8"),
            ("clock", "<f8"),
            ("values", "<f8", (k,)),
            ("crc", "<u4"),
        ]
    )


class StreamRecorder:
    """Appends records of one stream (obtained from :meth:`RecordingWriter.add_stream`)."""

    def __init__(self, writer: RecordingWriter, name: str, n_channels: int) -> None:
        self._writer = writer
        self.name = name
        self.n_channels = n_channels
        self.record_size = _HEAD.size + 8 * n_channels + _CRC.size
        self._seq = 0
        self._pending: deque[bytes] = deque()
        self._warm_values = np.zeros(n_channels, dtype="<f8")

    @property
    def n_records(self) -> int:
        """Records appended so far."""
        return self._seq

    def append(self, timestamp: float, clock: float, values: np.ndarray) -> None:
        """Append one sample (``n_channels`` values); cheap, never blocks on the disk."""
        v = np.asarray(values, dtype="<f8")
        if v.shape != (self.n_channels,):
            raise ValueError(
                f"stream {self.name}: expected {self.n_channels} values, got shape {v.shape}"
            )
        body = _HEAD.pack(self._seq, timestamp, clock) + v.tobytes()
        rec = body + _CRC.pack(zlib.crc32(body))
        self._seq += 1
        # deque.append and popleft are thread-safe: the writer thread drains from the left.
        self._pending.append(rec)

    def warm_up(self) -> None:
        """Pack a record and drop it (touches :meth:`append`'s code; see
        ``RealtimeLoop.warm_up``)."""
        body = _HEAD.pack(self._seq, 0.0, 0.0) + self._warm_values.tobytes()
        zlib.crc32(body)

    def append_chunk(self, timestamps: np.ndarray, clock: float, values: np.ndarray) -> None:
        """Append ``n`` samples: ``values`` of shape ``(n, n_channels)``."""
        for i in range(values.shape[0]):
            self.append(float(timestamps[i]), clock, values[i])

    def _take(self) -> bytes:
        return _drain(self._pending)


class RecordingWriter:
    """Writes a recording folder; use as a context manager or call :meth:`close`.

    Parameters
    ----------
    path
        Folder to create (must not hold a recording already).
    session
        JSON-ready description of the run (subject, support ratio, condition, settings).
    flush_interval
        Seconds between writes of pending records to the file.
    fsync_interval
        Seconds between ``fsync`` calls (``None``: never, leave it to the OS).
    """

    def __init__(
        self,
        path: str | PathLike[str],
        session: Mapping[str, Any] | None = None,
        *,
        flush_interval: float = 0.02,
        fsync_interval: float | None = 0.05,
    ) -> None:
        self.path = Path(path)
        if not (flush_interval > 0):
            raise ValueError("flush_interval must be positive")
        self.check_new(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.flush_interval = flush_interval
        self.fsync_interval = fsync_interval
        self.session: dict[str, Any] = {
            "format": "nmbc-recording",
            "version": 1,
            "nmbc_version": __version__,
            "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
            **dict(session or {}),
            "streams": [],
        }
        self._streams: dict[str, StreamRecorder] = {}
        self._fds: dict[str, int] = {}
        self._events: deque[bytes] = deque()
        # O_EXCL: never append to (or through a symlink to) a file that is already there.
        try:
            self._events_fd = os.open(
                self.path / "events.jsonl",
                os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | _NOFOLLOW,
                0o644,
            )
        except FileExistsError:
            raise DataError(
                "folder already holds a recording (events.jsonl); choose a new one", self.path
            ) from None
        self._write_session()
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._kick = threading.Event()
        self._last_kick = -math.inf
        self._last_fsync = 0.0
        self._closed = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="nmbc-recorder", daemon=True)
        self._thread.start()

    @staticmethod
    def check_new(path: str | PathLike[str]) -> Path:
        """Whether ``path`` can take a new recording (``nmbc run`` asks before it starts).

        Raises
        ------
        DataError
            If it is a file, a dangling link, a folder holding any file of a recording, or
            cannot be created.
        """
        p = Path(path)
        if p.is_symlink() and not p.exists():
            raise DataError("is a symbolic link to nothing; choose a new folder", p)
        if p.exists() and not p.is_dir():
            raise DataError("is a file; a recording is a folder: choose a new one", p)
        if p.is_dir() and (
            any(p.glob("*.rec")) or any(os.path.lexists(p / f) for f in _RECORDING_FILES)
        ):
            raise DataError("folder already holds a recording; choose a new one", p)
        try:
            check_output_dir(p, "recording folder")
        except NmbcError as exc:
            raise DataError(str(exc)) from None
        return p

    @property
    def thread_id(self) -> int | None:
        """The writer thread's native (kernel) id, to change its scheduling."""
        return self._thread.native_id

    # --------------------------------------------------------------- setup
    def _write_session(self) -> None:
        # A new temporary file, renamed over session.json: never written through a symlink.
        write_text(
            self.path / "session.json", json.dumps(self.session, indent=2, default=str) + "\n"
        )

    def add_stream(
        self,
        name: str,
        channel_names: Sequence[str],
        *,
        kind: str,
        nominal_rate: float = 0.0,
        units: str | Sequence[str] = "",
        meta: Mapping[str, Any] | None = None,
    ) -> StreamRecorder:
        """Create ``<name>.rec`` and return its recorder.

        Parameters
        ----------
        name
            File stem: letters, digits, ``_`` and ``-``.
        channel_names
            Column labels.
        kind
            ``"input"`` or ``"output"``.
        nominal_rate
            Hz (0 if irregular).
        units
            One unit for all channels or one per channel (SI, e.g. ``"rad"``, ``"N.m"``).
        meta
            Anything else worth keeping (source stream name, source id, ...).
        """
        if not name or not all(ch.isalnum() or ch in "_-" for ch in name):
            raise ValueError(f"stream name {name!r} must be letters, digits, _ or -")
        if name in self._streams:
            raise ValueError(f"stream {name!r} added twice")
        if kind not in ("input", "output"):
            raise ValueError(f"kind must be 'input' or 'output', got {kind!r}")
        channels = [str(c) for c in channel_names]
        rec = StreamRecorder(self, name, len(channels))
        header = {
            "format": "nmbc-stream",
            "version": 1,
            "stream": name,
            "kind": kind,
            "channels": channels,
            "units": units if isinstance(units, str) else list(units),
            "nominal_rate": float(nominal_rate),
            "record_size": rec.record_size,
            "fields": [
                "seq:u8",
                "timestamp:f8",
                "clock:f8",
                f"values:f8[{len(channels)}]",
                "crc32:u4",
            ],
            "meta": dict(meta or {}),
            # How long records can wait in memory (the reader bounds a torn end by them).
            "flush_interval_s": self.flush_interval,
            "fsync_interval_s": self.fsync_interval,
        }
        body = json.dumps(header, default=str).encode("utf-8")
        pad = (-(len(MAGIC) + 8 + len(body))) % 8
        body += b" " * pad
        length = struct.pack("<I", len(body))
        try:
            fd = os.open(
                self.path / f"{name}.rec",
                os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | _NOFOLLOW,
                0o644,
            )
        except FileExistsError:
            raise DataError(f"{name}.rec exists already; choose a new folder", self.path) from None
        _write_all(fd, MAGIC + length + _CRC.pack(zlib.crc32(length + body)) + body)
        os.fsync(fd)
        with self._lock:
            self._streams[name] = rec
            self._fds[name] = fd
        # The session lists its streams from the start: a reader refuses a recording that
        # lacks one (a lost command.rec must not export as a recording without commands).
        self.session["streams"] = [*self.session["streams"], name]
        self._write_session()
        return rec

    def event(self, kind: str, time: float, **fields: Any) -> None:
        """Append an event (``kind``: fault, reset, start, stop, signal, ...) with its time."""
        line = json.dumps({"event": kind, "time": time, **fields}, default=str) + "\n"
        self._events.append(line.encode("utf-8"))

    # ---------------------------------------------------------------- writer
    def kick(self) -> None:
        """Ask the writer to write now (the loop calls it, every ``flush_interval``, right
        after a tick).

        The writer needs the GIL to gather the records; woken at a moment the loop has just
        finished a tick, it takes the GIL while the loop sleeps instead of in the middle of
        a tick. Without kicks (or when they stop) it writes every ``flush_interval`` as
        before; while they come, it waits for one at most twice that long, so ``kill -9``
        still loses at most about two intervals (40 ms by default).
        """
        self._last_kick = _monotonic()
        self._kick.set()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                paced = _monotonic() - self._last_kick < 2.0 * self.flush_interval
                self._kick.wait(2.0 * self.flush_interval if paced else self.flush_interval)
                self._kick.clear()
                if self._stop.is_set():
                    break
                self._flush()
        except BaseException as exc:  # pragma: no cover - disk full, etc.
            self._error = exc
            log.error("recording stopped: %s", exc)

    def _flush(self, force_sync: bool = False) -> None:
        # One writer at a time, so that records reach each file in order.
        with self._write_lock:
            with self._lock:
                items = [(self._fds[n], r._take()) for n, r in self._streams.items()]
            events = _drain(self._events)
            for fd, data in items:
                if data:
                    _write_all(fd, data)
            if events:
                _write_all(self._events_fd, events)
            if self.fsync_interval is not None or force_sync:
                now = _monotonic()
                if force_sync or now - self._last_fsync >= self.fsync_interval:
                    for fd, _ in items:
                        os.fsync(fd)
                    os.fsync(self._events_fd)
                    self._last_fsync = now

    def flush(self) -> None:
        """Write and fsync everything pending now (from any thread)."""
        self._flush(force_sync=True)

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Write what is pending, close the files, add ``summary`` to ``session.json``."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._kick.set()
        self._thread.join(timeout=5.0)
        self._flush(force_sync=True)
        for fd in self._fds.values():
            os.close(fd)
        os.close(self._events_fd)
        self.session["ended"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")
        self.session["records"] = {n: r.n_records for n, r in self._streams.items()}
        if summary:
            self.session["summary"] = dict(summary)
        self._write_session()
        if self._error is not None:
            raise DataError(f"recording failed while running: {self._error}", self.path)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _drain(queue: deque[bytes]) -> bytes:
    n = len(queue)
    return b"".join([queue.popleft() for _ in range(n)])


def _monotonic() -> float:
    import time

    return time.monotonic()


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


# ---------------------------------------------------------------------- reading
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
        (crc,) = _CRC.unpack_from(raw, len(MAGIC) + 4)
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
    dtype = _record_dtype(k)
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
    K._crc32_rows(rows[first:], size - _CRC.size, K.CRC_TABLES, crc)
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


# ---------------------------------------------------------------------- export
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
    the command. ``emg_input.sto`` holds the EMG stream as received. Time is seconds from the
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
    write_text(out / "recording.toml", dumps_toml(summary))
    files["recording"] = str(out / "recording.toml")
    return ExportResult(str(out), files, rows, t0, dropped, len(rec.faults))
