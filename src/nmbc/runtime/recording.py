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
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc import __version__
from nmbc._files import check_output_dir, write_text
from nmbc.errors import DataError, NmbcError
from nmbc.runtime._recformat import CRC, HEAD, MAGIC, MAGIC_V1, NOFOLLOW, RECORDING_FILES
from nmbc.runtime.recording_export import ExportResult, export_recording
from nmbc.runtime.recording_read import RecordedStream, Recording, read_recording, read_stream

__all__ = [
    "MAGIC",
    "MAGIC_V1",
    "ExportResult",
    "RecordedStream",
    "Recording",
    "RecordingWriter",
    "StreamRecorder",
    "export_recording",
    "read_recording",
    "read_stream",
]

log = logging.getLogger(__name__)


class StreamRecorder:
    """Appends records of one stream (obtained from :meth:`RecordingWriter.add_stream`)."""

    def __init__(self, writer: RecordingWriter, name: str, n_channels: int) -> None:
        self._writer = writer
        self.name = name
        self.n_channels = n_channels
        self.record_size = HEAD.size + 8 * n_channels + CRC.size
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
        body = HEAD.pack(self._seq, timestamp, clock) + v.tobytes()
        rec = body + CRC.pack(zlib.crc32(body))
        self._seq += 1
        # deque.append and popleft are thread-safe: the writer thread drains from the left.
        self._pending.append(rec)

    def warm_up(self) -> None:
        """Pack a record and drop it (touches :meth:`append`'s code; see
        ``RealtimeLoop.warm_up``)."""
        body = HEAD.pack(self._seq, 0.0, 0.0) + self._warm_values.tobytes()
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
                os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | NOFOLLOW,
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
            any(p.glob("*.rec")) or any(os.path.lexists(p / f) for f in RECORDING_FILES)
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
                os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | NOFOLLOW,
                0o644,
            )
        except FileExistsError:
            raise DataError(f"{name}.rec exists already; choose a new folder", self.path) from None
        _write_all(fd, MAGIC + length + CRC.pack(zlib.crc32(length + body)) + body)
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
