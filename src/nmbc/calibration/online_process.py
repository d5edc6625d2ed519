"""Online calibration in a process of its own, so that a real-time loop keeps its GIL.

:class:`OnlineCalibratorProcess` has the interface of
:class:`~nmbc.calibration.online.OnlineCalibrator` that a loop uses (``start``, ``push``,
``take_accepted``, ``status``, ``confirm``, ``close``, ``start_subject_``, ``subject_``,
``history_``, ``history_size``, ``prepare``) but runs the calibrator — its bookkeeping (gait
cycles, window assembly, validation decisions) and its Dask client — in a ``spawn`` child
process. Measured in the loop's process, the bookkeeping thread and the Dask client's event loop
took the loop's GIL often enough to put the model step's p99 at ~400 µs (issue 21); here the
loop's process only

- **pushes rows** into a shared-memory ring (:class:`multiprocessing.shared_memory.
  SharedMemory`; one writer, the loop; one reader, the child): a row copy and a counter store,
  no lock, no pickling, no thread. A full ring never blocks: the row is dropped and **counted**
  (:attr:`OnlineStatus.dropped`, in the status line);
- **receives** status records, candidate records and accepted subjects over a pipe, in a
  receiver thread that sleeps in ``recv`` (a few messages a second at most, on change). An
  accepted subject crosses as its file content (a mapping) and is rebuilt by the subject loader
  (:meth:`nmbc.model.subject.Subject.from_dict`: validated again here), then handed to
  ``prepare`` in that thread, as the in-process calibrator does in its bookkeeping thread.

The ring's order: the writer stores a row before it publishes the write counter, the reader
loads that counter before it copies the rows out, and it copies them out before it publishes
its read counter, which the writer loads before it overwrites a row. The counters are
published and loaded next to a full memory fence (``_ring_publish`` / ``_ring_read`` of
:mod:`nmbc.calibration._kernels`), so the order holds on weakly ordered processors (ARM) as
well as on x86, where plain stores would keep it anyway.

Errors of :meth:`~OnlineCalibrator.start` in the child (bad settings, a fitted DOF without a
torque column, a missing channel; all named) are raised again by :meth:`start` with their type
and message. The child ends when :meth:`close` asks, or when the parent process is gone.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing as mp
import threading
import time as _time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from nmbc.calibration import _kernels
from nmbc.calibration.online import (
    CandidateRecord,
    OnlineSettings,
    OnlineStatus,
    _dof_name,
    torque_row,
)
from nmbc.errors import ConfigError, DataError, NmbcError, NotCalibratedError

__all__ = ["OnlineCalibratorProcess"]

log = logging.getLogger(__name__)

#: Seconds :meth:`OnlineCalibratorProcess.start` waits for the child (spawn, imports, the Dask
#: cluster's start on a loaded machine).
START_TIMEOUT_S = 300.0

#: Seconds between status records the child sends when nothing else changed.
STATUS_EVERY_S = 1.0


def _subject_payload(subject: Any) -> tuple[dict[str, Any], str | None]:
    """A subject as what crosses the pipe: its file content and its path."""
    raw = subject.data.model_dump(exclude_none=True)
    return raw, None if subject.path is None else str(subject.path)


def _subject_from(payload: tuple[dict[str, Any], str | None]) -> Any:
    """The subject loader's validation of what came over the pipe."""
    from nmbc.model.subject import Subject

    raw, path = payload
    return Subject.from_dict(raw, path)


class _Ring:
    """The shared-memory row ring: ``counters[0]`` rows written, ``counters[1]`` rows read."""

    def __init__(self, shm: Any, rows: int, width: int) -> None:
        self.shm = shm
        self.rows, self.width = rows, width
        self.counters = np.ndarray((2,), dtype=np.int64, buffer=shm.buf, offset=0)
        self.data = np.ndarray((rows, width), dtype=np.float64, buffer=shm.buf, offset=16)

    def publish(self, which: int, value: int) -> None:
        """Store counter ``which`` after every store before it (the rows written or read)."""
        _kernels._ring_publish(self.counters, which, value)

    def load(self, which: int) -> int:
        """Load counter ``which`` before every access after it."""
        return int(_kernels._ring_read(self.counters, which))

    @staticmethod
    def nbytes(rows: int, width: int) -> int:
        return 16 + 8 * rows * width

    def release(self) -> None:
        # The numpy views must go before the mapping can close.
        del self.counters, self.data
        self.shm.close()


def _child_main(
    conn_in: Any,
    conn_out: Any,
    shm_name: str,
    rows: int,
    width: int,
    ctor: dict[str, Any],
    log_level: int,
) -> None:
    """The child: an :class:`OnlineCalibrator` fed from the ring, its news sent back."""
    from multiprocessing import parent_process, shared_memory

    from nmbc.calibration.online import OnlineCalibrator

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("nmbc").setLevel(log_level)
    shm = shared_memory.SharedMemory(name=shm_name)
    ring = _Ring(shm, rows, width)
    cal = OnlineCalibrator(**ctor)
    try:
        cal.start(background=False)
    except Exception as exc:
        conn_out.send(("error", type(exc).__name__, str(exc)))
        ring.release()
        return
    n_e, n_a, n_t = len(cal._emg_names), len(cal._angle_names), len(cal._torque_dofs)
    n_g = 0 if cal._grf_names is None else len(cal._grf_names)
    conn_out.send(("started", {
        "start_subject": _subject_payload(cal.start_subject_),
        "max_delay": cal.max_delay_,
        "dofs": cal.dofs_,
    }))  # fmt: skip
    parent = parent_process()
    s = cal._s
    sent_status: tuple[Any, ...] = ()
    sent_at = -math.inf
    sent_history: list[dict[str, Any]] = []
    failed = ""

    def drain() -> None:
        nonlocal failed
        w = ring.load(0)
        r = int(ring.counters[1])  # its own counter
        if w <= r:
            return
        idx = np.arange(r, w) % rows
        block = ring.data[idx].copy()  # copied out before the writer may reuse the rows
        ring.publish(1, w)
        for row in block:
            e = row[1 : 1 + n_e]
            a = row[1 + n_e : 1 + n_e + n_a]
            q = row[1 + n_e + n_a : 1 + n_e + n_a + n_t]
            g = row[1 + n_e + n_a + n_t : 1 + n_e + n_a + n_t + n_g] if n_g else None
            try:
                cal.push(float(row[0]), e, a, q, g)
            except NmbcError as exc:  # the parent checked the shapes; keep the reason
                failed = f"frame rejected by the calibrator: {exc}"

    def report(force: bool = False) -> None:
        nonlocal sent_status, sent_at, sent_history
        acc = cal.take_accepted()
        if acc is not None:
            conn_out.send(("accepted", _subject_payload(acc)))
        hist = [r.summary() for r in cal.history_]
        if hist != sent_history:
            recs = [replace(r, subject=None) for r in cal.history_]
            conn_out.send(("history", recs))
            sent_history = hist
        st = cal.status()
        if failed and st.state not in ("failed", "stopped"):
            st = replace(st, state="failed", reason=failed)
        key = (st.state, st.reason, st.cycles, st.calibrating, st.paused,
               tuple(st.last_heldout_r2.items()), st.accepted, st.rejected,
               st.may_assist)  # fmt: skip
        now = _time.monotonic()
        if force or key != sent_status or now - sent_at >= STATUS_EVERY_S:
            conn_out.send(("status", st))
            sent_status, sent_at = key, now

    try:
        while True:
            msg = None
            if conn_in.poll(s.poll_interval):
                try:
                    msg = conn_in.recv()
                except EOFError:
                    break
            drain()
            kind = msg[0] if msg else ""
            if kind == "close":
                break
            if kind == "confirm":
                cal.confirm()
            try:
                if kind == "wait":
                    cal.poll()
                    cal.wait(timeout=float(msg[2]))
                else:
                    cal.poll()
            except Exception as exc:  # as the in-process background thread: never dies
                log.exception("online calibration bookkeeping failed")
                failed = f"bookkeeping failed: {exc}"
            report(force=bool(kind))
            if kind in ("sync", "wait"):
                conn_out.send(("done", msg[1]))
            if parent is not None and not parent.is_alive():
                break
    finally:
        cal.close()
        with contextlib.suppress(Exception):
            report(force=True)
        ring.release()


class OnlineCalibratorProcess:
    """An :class:`~nmbc.calibration.online.OnlineCalibrator` in a child process (module
    docstring).

    Parameters
    ----------
    subject, emg_names, angle_names, torque_names, settings, grf_names, geometry
        As :class:`~nmbc.calibration.online.OnlineCalibrator` (they are sent to the child:
        picklable).
    prepare
        Called in this process, in the receiver thread, with each accepted subject (rebuilt by
        the subject loader); what it returns is what :meth:`take_accepted` hands out.
    client
        Passed to the child's calibrator (``None``: it opens its own Dask client there). A
        :class:`distributed.Client` cannot cross processes: name a running scheduler with the
        settings' ``scheduler`` instead; tests pass a picklable stand-in.
    channel_seconds
        Stream time the ring holds at the settings' ``sample_rate`` before rows are dropped, s
        (the child empties it every ``poll_interval``).

    Attributes
    ----------
    start_subject_, subject_, history_, max_delay_, dofs_
        As the in-process calibrator's (``history_`` without the subjects; ``subject_`` is the
        last accepted subject as this process rebuilt it).
    dropped_
        Rows not pushed because the ring was full.
    """

    def __init__(
        self,
        subject: Any,
        emg_names: Sequence[str],
        angle_names: Sequence[str],
        torque_names: Sequence[str],
        settings: OnlineSettings | None = None,
        *,
        grf_names: Sequence[str] | None = None,
        client: Any = None,
        geometry: Any = None,
        prepare: Any = None,
        channel_seconds: float = 60.0,
    ) -> None:
        self.subject = subject
        self.emg_names = emg_names
        self.angle_names = angle_names
        self.torque_names = torque_names
        self.settings = settings
        self.grf_names = grf_names
        self.client = client
        self.geometry = geometry
        self.prepare = prepare
        self.channel_seconds = channel_seconds

    # -- set-up ------------------------------------------------------------------------------

    def start(self, background: bool = True) -> OnlineCalibratorProcess:
        """Start the child and wait until its calibrator has started (``background`` is
        accepted for the in-process calibrator's signature: the child always runs on its own).

        Raises
        ------
        ConfigError, DataError, ...
            What the child's :meth:`OnlineCalibrator.start` raised, with its message.
        """
        from multiprocessing import shared_memory

        import nmbc.errors as errors

        s = self.settings or OnlineSettings()
        s.validate()
        if not (math.isfinite(self.channel_seconds) and self.channel_seconds > 0):
            raise ConfigError(f"channel_seconds must be > 0, got {self.channel_seconds!r}")
        self._s = s
        self._emg_names = tuple(self.emg_names)
        self._angle_names = tuple(self.angle_names)
        self._torque_dofs = tuple(_dof_name(n) for n in self.torque_names)
        self._grf_names = tuple(self.grf_names) if self.grf_names is not None else None
        n_e, n_a, n_t = len(self._emg_names), len(self._angle_names), len(self._torque_dofs)
        n_g = 0 if self._grf_names is None else len(self._grf_names)
        self._slices = (slice(1, 1 + n_e), slice(1 + n_e, 1 + n_e + n_a),
                        slice(1 + n_e + n_a, 1 + n_e + n_a + n_t),
                        slice(1 + n_e + n_a + n_t, 1 + n_e + n_a + n_t + n_g))  # fmt: skip
        width = 1 + n_e + n_a + n_t + n_g
        rows = max(16, math.ceil(self.channel_seconds * s.sample_rate))
        shm = shared_memory.SharedMemory(create=True, size=_Ring.nbytes(rows, width))
        self._shm = shm
        self._ring = _Ring(shm, rows, width)
        self._ring.counters[:] = 0
        self._written = 0
        self._read = 0  # the reader's count as last read (it only grows)
        self.dropped_ = 0
        self._last_t = -math.inf
        ctx = mp.get_context("spawn")
        to_child_r, to_child_w = ctx.Pipe(duplex=False)
        from_child_r, from_child_w = ctx.Pipe(duplex=False)
        ctor = {
            "subject": self.subject, "emg_names": self._emg_names,
            "angle_names": self._angle_names, "torque_names": tuple(self.torque_names),
            "settings": s, "grf_names": self._grf_names, "client": self.client,
            "geometry": self.geometry,
        }  # fmt: skip
        level = logging.getLogger("nmbc").getEffectiveLevel()
        # Not a daemon: the child's Dask LocalCluster starts worker processes of its own.
        self._proc = ctx.Process(
            target=_child_main,
            args=(to_child_r, from_child_w, shm.name, rows, width, ctor, level),
            name="nmbc-online-calibration",
        )
        self._proc.start()
        to_child_r.close()
        from_child_w.close()
        self._send_conn, self._recv_conn = to_child_w, from_child_r
        self._send_lock = threading.Lock()
        try:
            if not from_child_r.poll(START_TIMEOUT_S):
                raise ConfigError(
                    f"the online-calibration process did not start within {START_TIMEOUT_S:g} s"
                )
            try:
                msg = from_child_r.recv()
            except EOFError:
                raise ConfigError(
                    "the online-calibration process ended while starting (exit code "
                    f"{self._proc.exitcode})"
                ) from None
        except BaseException:
            self._abort()
            raise
        if msg[0] == "error":
            self._abort()
            cls = getattr(errors, msg[1], None)
            if not (isinstance(cls, type) and issubclass(cls, NmbcError)):
                cls = ConfigError
            raise cls(msg[2])
        info = msg[1]
        self.start_subject_ = _subject_from(info["start_subject"])
        self.subject_ = self.start_subject_
        self.max_delay_ = float(info["max_delay"])
        self.dofs_ = tuple(info["dofs"])
        self._dof_cols = np.array([self._torque_dofs.index(d) for d in self.dofs_])
        self.history_: list[CandidateRecord] = []
        self._status = OnlineStatus(
            state="collecting", reason="started", frames=0, cycles=0, stream_time=math.nan,
            calibrating=False, paused=False, last_heldout_r2={}, accepted=0, rejected=0,
            may_assist=False,
        )  # fmt: skip
        self._accepted_pending: Any = None
        self._pending_lock = threading.Lock()
        self._replies: dict[int, threading.Event] = {}
        self._token = 0
        self._closed = False
        self._receiver = threading.Thread(target=self._receive, name="nmbc-online-recv",
                                          daemon=True)  # fmt: skip
        self._receiver.start()
        return self

    def _abort(self) -> None:
        with contextlib.suppress(Exception):
            self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        self._ring.release()
        with contextlib.suppress(Exception):
            self._shm.unlink()

    def _receive(self) -> None:
        """The receiver thread: status, history and accepted subjects from the child."""
        while True:
            try:
                msg = self._recv_conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "status":
                self._status = msg[1]
            elif kind == "history":
                self.history_ = list(msg[1])
            elif kind == "accepted":
                self._take(msg[1])
            elif kind == "done":
                ev = self._replies.pop(msg[1], None)
                if ev is not None:
                    ev.set()
        if not self._closed:  # the child ended by itself (killed, crashed): say so, loop on
            self._proc.join(timeout=2.0)
            why = f"the online-calibration process ended (exit code {self._proc.exitcode})"
            log.error("online calibration: %s", why)
            self._status = replace(self._status, state="failed", reason=why, calibrating=False)
        for ev in list(self._replies.values()):  # the child is gone: nobody will answer
            ev.set()

    def _take(self, payload: Any) -> None:
        try:
            subject = _subject_from(payload)
            handed = subject if self.prepare is None else self.prepare(subject)
        except Exception as exc:  # not usable here: never handed to the loop
            log.error("online calibration: the accepted subject cannot be used: %s", exc)
            why = f"the accepted subject cannot be used: {exc}"
            self._status = replace(self._status, state="failed", reason=why)
            return
        with self._pending_lock:
            self.subject_ = subject
            self._accepted_pending = handed

    def _send(self, *msg: Any) -> None:
        with self._send_lock, contextlib.suppress(OSError, BrokenPipeError):
            self._send_conn.send(msg)

    def _roundtrip(self, kind: str, timeout: float, *extra: Any) -> None:
        with self._send_lock:
            self._token += 1
            token = self._token
        ev = threading.Event()
        self._replies[token] = ev
        self._send(kind, token, *extra)
        if not ev.wait(timeout):
            self._replies.pop(token, None)
            raise TimeoutError(f"online calibration: no answer from its process in {timeout:g} s")

    def close(self) -> None:
        """Ask the child to stop (it cancels work in flight and closes its Dask client), wait
        for it, free the ring."""
        if getattr(self, "_proc", None) is None or self._closed:
            return
        self._closed = True
        self._send("close")
        self._proc.join(timeout=60.0)
        if self._proc.is_alive():
            log.warning("online calibration process did not stop: terminated")
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        self._receiver.join(timeout=5.0)
        with contextlib.suppress(Exception):
            self._send_conn.close()
        self._status = replace(self._status, state="stopped", reason="closed")
        self._ring.release()
        with contextlib.suppress(Exception):
            self._shm.unlink()

    def __enter__(self) -> OnlineCalibratorProcess:
        if getattr(self, "_proc", None) is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the loop's side (cheap) -------------------------------------------------------------

    def push(
        self,
        time: float,
        emg: np.ndarray,
        angles: np.ndarray,
        torques: np.ndarray | Mapping[str, float] | None = None,
        grf: np.ndarray | None = None,
    ) -> None:
        """As :meth:`OnlineCalibrator.push`: one row into the ring (never waits; a full ring
        drops the row and counts it in :attr:`dropped_`).

        Raises
        ------
        DataError
            A mapping without a fitted DOF's torque (named), or wrong lengths.
        NotCalibratedError
            Before :meth:`start`.
        """
        if getattr(self, "_ring", None) is None or self._closed:
            raise NotCalibratedError("OnlineCalibratorProcess.start() has not been run")
        t = float(time)
        if not (t - self._last_t >= 0.999 / self._s.sample_rate):
            return
        if (
            torques is not None
            and not isinstance(torques, np.ndarray)
            and isinstance(torques, Mapping)
        ):
            torques = torque_row(t, torques, self.dofs_, self._torque_dofs)
        ring = self._ring
        w = self._written
        if w - self._read >= ring.rows:  # full as last seen: look again at the reader's count
            self._read = ring.load(1)
            if w - self._read >= ring.rows:
                self.dropped_ += 1
                self._last_t = t
                return
        row = ring.data[w % ring.rows]
        se, sa, st, sg = self._slices
        try:
            row[se] = emg
            row[sa] = angles
            row[st] = np.nan if torques is None else torques
            if sg.stop > sg.start:
                row[sg] = np.nan if grf is None else grf
        except (ValueError, TypeError):
            raise DataError(
                f"frame at t={t:.3f} s: expected {se.stop - se.start} EMG, "
                f"{sa.stop - sa.start} angle and {st.stop - st.start} torque values "
                f"(got {np.shape(emg)}, {np.shape(angles)}, {np.shape(torques)})"
            ) from None
        row[0] = t
        self._written = w + 1
        ring.publish(0, w + 1)  # after the row: the child reads up to this count
        self._last_t = t

    def history_size(self, min_dt: float) -> int:
        """As :meth:`OnlineCalibrator.history_size`."""
        return max(4, math.ceil(self.max_delay_ / float(min_dt)) + 3)

    def take_accepted(self) -> Any:
        """As :meth:`OnlineCalibrator.take_accepted` (cheap)."""
        if self._accepted_pending is None:  # the usual case, without the lock
            return None
        with self._pending_lock:
            s, self._accepted_pending = self._accepted_pending, None
        return s

    def confirm(self) -> None:
        """The operator allows assistance (the child's status says so at its next pass)."""
        self._send("confirm")

    def status(self) -> OnlineStatus:
        """The child's latest status record (at most ``poll_interval`` + 1 s old) with this
        process's count of dropped rows (cheap)."""
        if getattr(self, "_ring", None) is None:
            raise NotCalibratedError("OnlineCalibratorProcess.start() has not been run")
        st = self._status
        return replace(st, dropped=self.dropped_) if self.dropped_ else st

    # -- simulated time (tests, benchmarks) ----------------------------------------------------

    def poll(self, timeout: float = 60.0) -> None:
        """The child takes the rows pushed so far and makes a bookkeeping pass; returns when
        this process has its news."""
        self._roundtrip("sync", timeout)

    def busy(self) -> bool:
        """A fit or a validation is in flight (after a :meth:`poll`)."""
        self.poll()
        return bool(self._status.calibrating)

    def wait(self, timeout: float = 600.0) -> None:
        """Block until the child's work in flight is done and collected."""
        self._roundtrip("wait", timeout + 30.0, timeout)
