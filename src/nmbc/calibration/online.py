"""Online calibration: calibrate from live frames while the person walks in transparent mode.

``OnlineCalibrator(subject, emg_names, angle_names, torque_names, settings)`` is fed
time-aligned frames (EMG envelopes, joint angles in rad, inverse-dynamics torques in N·m) by
:meth:`~OnlineCalibrator.push` from any thread, cheaply (a row written into a preallocated
ring under a lock held for that row only). Its bookkeeping, :meth:`~OnlineCalibrator.poll`
(from its own thread with ``start(background=True)``, or called by the owner), never runs a
calibration itself: it

1. segments the buffered frames into gait cycles (heel strikes from the knee angle of the
   fitted DOF's leg, :func:`nmbc.calibration.plots.gait_cycles`, as the ensembles and the
   figures do);
2. once the last ``calibration_window`` s hold ``min_cycles`` complete cycles (and
   ``recalibrate_after`` s of new frames since the last fit), submits **the existing
   calibration** (:class:`~nmbc.calibration.calibrator.Calibrator` with the settings an offline
   ``nmbc calibrate`` uses: the same objective, spike and heel-strike rules; the evaluation
   budget ``calibration_budget``) on those frames to a Dask worker process
   (:func:`nmbc.distributed.submit_task`; a LocalCluster by default, as ``calibrate
   --ensemble``);
3. **validates** each candidate on the ``holdout_cycles`` most recent complete cycles that
   start after its fit window (it waits for them), against the current subject on the same
   frames, again on a worker: R² per DOF with calibration's exclusion rules
   (:func:`nmbc.calibration.validation.rule_scores`), both models simulated from
   ``VALIDATION_LEAD_S`` before the first held-out cycle. The candidate is **accepted only if
   its mean held-out R² beats the current subject's** there (and every DOF's R² is finite);
4. hands an accepted subject to the owner (:meth:`~OnlineCalibrator.take_accepted`, a cheap
   non-blocking call the loop makes at a frame boundary; it then calls
   :meth:`nmbc.model.stepper.ModelStepper.swap_subject`).

Each calibration starts from the current subject (``warm_start``, default) or from the
starting one. Every candidate is recorded (:attr:`OnlineCalibrator.history_`).

Transparent mode may end (:attr:`OnlineStatus.may_assist`) once a candidate has been accepted
and either the operator confirmed (:meth:`~OnlineCalibrator.confirm`) or, with
``auto_assist``, the accepted candidate's held-out R² reaches ``auto_assist_threshold`` on
every fitted DOF.

Bad input: torque names without a fitted DOF (a :class:`ConfigError` naming it at
:meth:`~OnlineCalibrator.start`), a frame given as a mapping without a fitted DOF's torque
(a :class:`DataError` naming it), a torque stream that goes silent for ``torque_timeout`` s of
stream time (the calibration pauses and :meth:`~OnlineCalibrator.status` says why; it resumes
when torque comes back). Stream time is the frames' own time stamps, so a replay at any speed,
or a test's simulated clock, behaves as the live stream.

Its records (settings, candidates, status) are :mod:`nmbc.calibration.online_records`; the
work it submits to a worker is :mod:`nmbc.calibration.online_tasks`. Their public names are
importable from here too.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time as _time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from nmbc.calibration.online_records import (
    BUFFER_MARGIN_S,
    VALIDATION_LEAD_S,
    CandidateRecord,
    OnlineSettings,
    OnlineStatus,
    _dof_name,
    _replace,
    torque_row,
)
from nmbc.calibration.online_tasks import _fit_candidate, _score_subjects, _window
from nmbc.errors import ConfigError, DataError, NotCalibratedError

__all__ = [
    "VALIDATION_LEAD_S",
    "CandidateRecord",
    "OnlineCalibrator",
    "OnlineSettings",
    "OnlineStatus",
    "torque_row",
]

log = logging.getLogger(__name__)


class OnlineCalibrator:
    """Calibrate a subject from live frames in the background (module docstring).

    Parameters
    ----------
    subject
        The starting subject (path or :class:`~nmbc.model.subject.Subject`): what the loop
        runs in transparent mode.
    emg_names, angle_names
        Column order of :meth:`push`'s ``emg`` (channel names) and ``angles`` (coordinates).
    torque_names
        Column order of ``torques`` (DOF names, or id.sto labels such as
        ``ankle_angle_r_moment``).
    settings
        :class:`OnlineSettings` (defaults if omitted).
    grf_names
        Column order of ``grf`` (``ground_force_vy``...): with ground reaction forces the
        heel-strike rule applies as offline.
    client
        A :class:`distributed.Client` to submit to (``None``: :func:`nmbc.distributed.
        dask_client` with the settings' ``scheduler``/``workers``, opened by :meth:`start`).
    geometry
        A geometry object instead of the subject's geometry file (tests).
    prepare
        Called in the bookkeeping thread with each accepted subject; what it returns is what
        :meth:`take_accepted` hands out (``None``: the subject itself). A loop passes
        ``lambda s: stepper.prepare_swap(EmgDrivenModel(s, geometry=...))`` so that its tick
        only copies the parameters (:meth:`~nmbc.model.stepper.ModelStepper.swap_subject`).

    Attributes
    ----------
    subject_
        The current subject: until a candidate is accepted the starting subject with the model
        settings calibration applies (activation mode, EMG floor;
        :meth:`~nmbc.calibration.calibrator.Calibrator.model_subject`), which is what the loop
        must run in transparent mode for candidates to swap in
        (:meth:`~nmbc.model.stepper.ModelStepper.swap_subject` keeps the model's options).
    start_subject_
        The starting subject with calibration's model settings (what transparent mode runs).
    history_
        Every :class:`CandidateRecord`, in submission order.
    max_delay_
        Longest electromechanical delay a candidate may have, s (the calibration's bound):
        what the running stepper's excitation history must hold (:meth:`history_size`).
    dofs_
        The fitted DOFs.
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

    # -- set-up ------------------------------------------------------------------------------

    def start(self, background: bool = False) -> OnlineCalibrator:
        """Check the names, allocate the buffer, open the Dask client; with ``background`` run
        :meth:`poll` every ``poll_interval`` s in a thread of its own. Returns ``self``.

        Raises
        ------
        ConfigError
            A bad setting, a fitted DOF without a torque column (named), a channel or
            coordinate the model needs that the streams do not carry (named).
        """
        from nmbc.model.emgdriven import EmgDrivenModel
        from nmbc.model.subject import Subject, load_subject

        s = self.settings or OnlineSettings()
        s.validate()
        self._s = s
        self._cal = s.calibration_settings()
        self._cal.annealing.validate()
        full = self.subject if isinstance(self.subject, Subject) else load_subject(self.subject)
        self._emg_names = tuple(self.emg_names)
        self._angle_names = tuple(self.angle_names)
        self._torque_dofs = tuple(_dof_name(n) for n in self.torque_names)
        self._grf_names = tuple(self.grf_names) if self.grf_names is not None else None
        if self._cal.dofs is not None:
            dofs = list(self._cal.dofs)
        else:
            dofs = [d for d in full.dof_names if d in self._torque_dofs]
            if not dofs:
                raise ConfigError(
                    f"the torque stream ({', '.join(self.torque_names)}) has none of the "
                    f"subject's DOFs ({', '.join(full.dof_names)}): nothing to calibrate"
                )
        for d in dofs:
            if d not in self._torque_dofs:
                raise ConfigError(
                    f"the torque stream has no torque for fitted DOF '{d}' (expected a channel "
                    f"'{d}_moment'; it carries {', '.join(self.torque_names)})"
                )
        self.dofs_ = tuple(dofs)
        self._dof_cols = np.array([self._torque_dofs.index(d) for d in dofs], dtype=np.int64)
        model = EmgDrivenModel(full, geometry=self.geometry)
        for ch in model.channel_names:
            if ch not in self._emg_names:
                raise ConfigError(f"the EMG stream has no channel '{ch}' the subject needs")
        for c in model.geometry.coordinate_names:
            if c not in self._angle_names:
                raise ConfigError(f"the angle stream has no coordinate '{c}' the geometry needs")
        if not any(c.startswith("knee_angle_") for c in self._angle_names):
            log.warning("no knee angle in the angle stream: no gait cycles, no calibration")
        from nmbc.calibration.calibrator import Calibrator

        # What the loop must run in transparent mode: the model settings calibration applies
        # (activation mode, EMG floor), so that a candidate swaps into it with the same options.
        full = Calibrator(self._cal, geometry=self.geometry).model_subject(full)
        self.start_subject_ = full
        self.subject_ = full
        delays = [float(v) for v in full.params().delay] or [0.0]
        self.max_delay_ = max(delays)
        for sp in self._cal.specs():
            if sp.kind == "delay":
                up = sp.upper * max(delays) if sp.relative else sp.upper
                self.max_delay_ = max(self.max_delay_, float(up))
        self.history_: list[CandidateRecord] = []
        n_e, n_a, n_t = len(self._emg_names), len(self._angle_names), len(self._torque_dofs)
        n_g = 0 if self._grf_names is None else len(self._grf_names)
        cap = math.ceil((s.calibration_window + BUFFER_MARGIN_S) * s.sample_rate) + 16
        self._cap = cap
        self._t = np.full(cap, np.nan)
        self._emg = np.zeros((cap, n_e))
        self._ang = np.zeros((cap, n_a))
        self._tq = np.full((cap, n_t), np.nan)
        self._grf = np.zeros((cap, n_g)) if n_g else None
        self._count = 0
        self._last_t = -math.inf
        self._last_torque_t = -math.inf
        self._lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._poll_lock = threading.Lock()
        self._fit: tuple[Any, CandidateRecord] | None = None
        self._waiting: CandidateRecord | None = None
        self._scoring: tuple[Any, CandidateRecord] | None = None
        self._last_fit_end = -math.inf
        self._accepted_pending: Any = None
        self._confirmed = False
        self._failed = ""
        self._paused = ""
        self._cycles = 0
        self._stopped = False
        self._exit = contextlib.ExitStack()
        if self.client is not None:
            self._client, self._threads = self.client, 1
        else:
            from nmbc import distributed as dd

            c, info = self._exit.enter_context(
                dd.dask_client(s.scheduler, s.workers, numba_threads=1)
            )
            self._client, self._threads = c, info.numba_threads
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        if background:
            self._thread = threading.Thread(target=self._run, name="nmbc-online-cal", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the background thread, cancel work in flight and close the client it opened."""
        if getattr(self, "_exit", None) is None:
            return
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for item in (self._fit, self._scoring):
            if item is not None:
                with contextlib.suppress(Exception):
                    item[0].cancel()
        self._fit = self._scoring = None
        self._stopped = True
        self._exit.close()

    def __enter__(self) -> OnlineCalibrator:
        if getattr(self, "_exit", None) is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop_event.wait(self._s.poll_interval):
            try:
                self.poll()
            except Exception as exc:  # the loop must not die of the calibrator
                log.exception("online calibration bookkeeping failed")
                self._failed = f"bookkeeping failed: {exc}"

    # -- the caller's side (cheap) -----------------------------------------------------------

    def push(
        self,
        time: float,
        emg: np.ndarray,
        angles: np.ndarray,
        torques: np.ndarray | Mapping[str, float] | None = None,
        grf: np.ndarray | None = None,
    ) -> None:
        """Add one frame (stream time ``time`` s; ``emg`` as ``emg_names``; ``angles`` in rad as
        ``angle_names``; ``torques`` N·m as ``torque_names`` or a mapping by DOF or id.sto
        label, ``None`` when no torque sample came with this frame; ``grf`` N as
        ``grf_names``). Frames closer than ``1 / sample_rate`` to the last kept one are
        skipped. Never waits for the calibration.

        Raises
        ------
        DataError
            A mapping without a fitted DOF's torque (named), or wrong lengths.
        NotCalibratedError
            Before :meth:`start`.
        """
        if getattr(self, "_lock", None) is None:
            raise NotCalibratedError("OnlineCalibrator.start() has not been run")
        t = float(time)
        if not (t - self._last_t >= 0.999 / self._s.sample_rate):
            return
        if isinstance(torques, Mapping):
            torques = torque_row(t, torques, self.dofs_, self._torque_dofs)
        with self._lock:
            i = self._count % self._cap
            try:
                self._emg[i] = emg
                self._ang[i] = angles
                self._tq[i] = np.nan if torques is None else torques
                if self._grf is not None:
                    self._grf[i] = np.nan if grf is None else grf
            except (ValueError, TypeError):
                raise DataError(
                    f"frame at t={t:.3f} s: expected {len(self._emg_names)} EMG, "
                    f"{len(self._angle_names)} angle and {len(self._torque_dofs)} torque values "
                    f"(got {np.shape(emg)}, {np.shape(angles)}, {np.shape(torques)})"
                ) from None
            self._t[i] = t
            if torques is not None and np.all(np.isfinite(self._tq[i, self._dof_cols])):
                self._last_torque_t = t
            self._count += 1
            self._last_t = t

    def history_size(self, min_dt: float) -> int:
        """Excitation history samples a stepper with frame step ``min_dt`` s needs so that any
        candidate can be swapped into it (``ModelStepper(..., history_size=...)``)."""
        return max(4, math.ceil(self.max_delay_ / float(min_dt)) + 3)

    def take_accepted(self) -> Any:
        """The subject accepted since the last call (or what ``prepare`` made of it), or
        ``None`` (cheap; for the loop at a frame boundary, which then swaps it into its
        stepper)."""
        with self._state_lock:
            s, self._accepted_pending = self._accepted_pending, None
        return s

    def confirm(self) -> None:
        """The operator allows assistance once a candidate has been accepted."""
        self._confirmed = True

    # -- bookkeeping (not the caller's thread) ------------------------------------------------

    def _snapshot(self, since: float) -> Any:
        """The frames from stream time ``since`` on as a :class:`~nmbc.io.trial.Trial`."""
        from nmbc.io.trial import Signals, Trial

        for _ in range(5):
            with self._lock:
                n = self._count
            lo = max(0, n - self._cap + 8)  # rows a concurrent push cannot reach soon
            idx = np.arange(lo, n) % self._cap
            t = self._t[idx]
            keep = t >= since
            idx, t = idx[keep], t[keep]
            parts = (self._emg[idx], self._ang[idx], self._tq[idx],
                     None if self._grf is None else self._grf[idx])  # fmt: skip
            with self._lock:
                overrun = self._count - lo > self._cap - 8
            if not overrun:
                break
        else:  # pragma: no cover - only with a pusher far faster than sample_rate
            raise DataError("online calibration: frames arrive faster than they can be copied")
        emg, ang, tq, grf = parts
        return Trial(
            "online", t.copy(), Signals(self._emg_names, emg, "emg stream"),
            Signals(self._angle_names, ang, "angle stream"),
            Signals(self._torque_dofs, tq, "torque stream"),
            None if grf is None else Signals(self._grf_names, grf, "grf stream"),
            {"emg": "emg stream", "angles": "angle stream", "torques": "torque stream"},
        )  # fmt: skip

    def _cycles_in(self, trial: Any) -> tuple[np.ndarray, np.ndarray]:
        from nmbc.calibration.plots import gait_cycles

        if trial.n_frames < 10:
            return np.empty(0), np.empty(0)
        c = gait_cycles(trial.time, trial.angles, self.dofs_[0])
        return (np.empty(0), np.empty(0)) if c is None else c

    def poll(self) -> None:
        """One bookkeeping pass: collect finished work, validate, start the next fit (a pass
        already running in another thread makes this one return at once)."""
        if not self._poll_lock.acquire(blocking=False):
            return
        try:
            self._poll()
        finally:
            self._poll_lock.release()

    def _poll(self) -> None:
        from nmbc import distributed as dd

        if self._stopped:
            return
        now = self._last_t
        if not math.isfinite(now):
            return
        silent = now - self._last_torque_t
        if silent > self._s.torque_timeout:
            since = "never" if not math.isfinite(self._last_torque_t) else (
                f"none since t={self._last_torque_t:.2f} s")  # fmt: skip
            self._paused = (
                f"torque stream silent for {silent:.1f} s ({since}; fitted DOFs "
                f"{', '.join(self.dofs_)})" if math.isfinite(silent) else
                f"no torque of {', '.join(self.dofs_)} received yet"
            )  # fmt: skip
        else:
            self._paused = ""
        # 1. A finished fit becomes a candidate waiting for held-out cycles.
        if self._fit is not None and self._fit[0].done():
            fut, rec = self._fit
            self._fit = None
            out = dd.task_outcome(fut, f"candidate {rec.index}")
            if out.ok:
                v = out.value
                rec = _replace(
                    rec, subject=v["subject"], n_evaluations=v["evaluations"],
                    fit_seconds=out.seconds,
                )  # fmt: skip
                self._waiting = rec
            else:
                rec = _replace(rec, error=out.error or "failed", decided_at=now)
                self._failed = f"calibration failed: {out.error}"
            self._record(rec)
        # 2. A finished validation decides.
        if self._scoring is not None and self._scoring[0].done():
            fut, rec = self._scoring
            self._scoring = None
            out = dd.task_outcome(fut, f"validation {rec.index}")
            if out.ok:
                cand, cur = out.value
                ok = all(math.isfinite(v) for v in cand.values()) and (
                    float(np.mean(list(cand.values()))) > float(np.nanmean(list(cur.values())))
                    or not any(math.isfinite(v) for v in cur.values())
                )
                rec = _replace(rec, r2_candidate=cand, r2_current=cur, accepted=ok,
                               decided_at=now)  # fmt: skip
                handed = rec.subject
                if ok and self.prepare is not None:
                    try:
                        handed = self.prepare(rec.subject)
                    except Exception as exc:  # the loop cannot take it: not accepted
                        ok = False
                        rec = _replace(rec, error=f"preparing the swap failed: {exc}")
                        self._failed = f"preparing the swap failed: {exc}"
                rec = _replace(rec, accepted=ok)
                if ok:
                    with self._state_lock:
                        self.subject_ = rec.subject
                        self._accepted_pending = handed
                log.info("online calibration: candidate %d %s (held-out R² %s vs %s)",
                         rec.index, "accepted" if ok else "rejected", cand, cur)  # fmt: skip
            else:
                rec = _replace(rec, error=out.error or "failed", decided_at=now)
                self._failed = f"validation failed: {out.error}"
            self._record(rec)
        if self._failed:
            return
        lead = VALIDATION_LEAD_S
        # 3. A waiting candidate is scored once its held-out cycles are complete (only the
        # frames since its fit window are copied and segmented: polls stay cheap).
        if self._waiting is not None and self._scoring is None:
            if self._paused:  # held-out cycles without torque would score NaN
                return
            rec = self._waiting
            trial = self._snapshot(rec.fit_window[1] - lead)
            starts, ends = self._cycles_in(trial)
            after = starts >= rec.fit_window[1]
            k = self._s.holdout_cycles
            if int(after.sum()) >= k:
                h0, h1 = float(starts[after][-k]), float(ends[after][-1])
                sel = (trial.time >= h0 - lead) & (trial.time <= h1)
                part = _window(trial, sel)
                first = int(np.searchsorted(part.time, h0))
                rec = _replace(rec, holdout_window=(h0, h1))
                task = dd.Task(f"validate-{rec.index}", _score_subjects,
                               (self.geometry, [rec.subject, self.subject_], part, first,
                                self.dofs_, self._cal.objective))  # fmt: skip
                self._scoring = (dd.submit_task(self._client, task, self._threads), rec)
                self._waiting = None
                self._record(rec)
            return
        # 4. Start the next fit.
        if self._fit is not None or self._scoring is not None or self._paused:
            return
        if now - self._last_fit_end < self._s.recalibrate_after:
            return
        w0 = now - self._s.calibration_window
        trial = self._snapshot(w0 - 1.0)
        starts, ends = self._cycles_in(trial)
        self._cycles = int(np.count_nonzero(starts >= w0))
        if self._cycles < self._s.min_cycles:
            return
        sel = trial.time >= w0
        part = _window(trial, sel)
        rec = CandidateRecord(len(self.history_), (float(part.time[0]), float(part.time[-1])),
                              submitted_at=now)  # fmt: skip
        start = self.subject_ if self._s.warm_start else self.start_subject_
        task = dd.Task(f"online-fit-{rec.index}", _fit_candidate,
                       (self._cal, self.geometry, start, part))  # fmt: skip
        self._fit = (dd.submit_task(self._client, task, self._threads), rec)
        self._last_fit_end = rec.fit_window[1]
        self.history_.append(rec)

    def _record(self, rec: CandidateRecord) -> None:
        self.history_[rec.index] = rec

    def busy(self) -> bool:
        """A fit or a validation is in flight on a worker."""
        return self._fit is not None or self._scoring is not None

    def wait(self, timeout: float = 600.0) -> None:
        """Block until the work in flight is done and collected (tests, simulated time)."""
        t0 = _time.monotonic()
        while self.busy():
            item = self._fit or self._scoring
            with contextlib.suppress(Exception):
                from distributed import wait

                wait(item[0], timeout=max(0.1, timeout - (_time.monotonic() - t0)))
            self.poll()
            if _time.monotonic() - t0 > timeout:
                raise TimeoutError(f"online calibration still busy after {timeout:g} s")

    def status(self) -> OnlineStatus:
        """The status record (cheap)."""
        if getattr(self, "_lock", None) is None:
            raise NotCalibratedError("OnlineCalibrator.start() has not been run")
        fit, waiting, scoring = self._fit, self._waiting, self._scoring  # one consistent look
        decided = [r for r in list(self.history_) if r.accepted is not None]
        accepted = [r for r in decided if r.accepted]
        last = decided[-1].r2_candidate if decided else {}
        if self._stopped:
            state, reason = "stopped", "closed"
        elif self._failed:
            state, reason = "failed", self._failed
        elif fit is not None:
            state, reason = "calibrating", f"candidate {fit[1].index} on a worker"
        elif waiting is not None or scoring is not None:
            rec = waiting if waiting is not None else scoring[1]  # type: ignore[index]
            state, reason = "validating", f"candidate {rec.index} on held-out cycles"
        elif self._paused:
            state, reason = "paused", self._paused
        else:
            state = "collecting"
            reason = (
                f"{self._cycles}/{self._s.min_cycles} cycles in the window"
                if self._cycles < self._s.min_cycles else "waiting for new frames"
            )  # fmt: skip
        may = bool(accepted) and (
            self._confirmed
            or (
                self._s.auto_assist
                and all(
                    v >= self._s.auto_assist_threshold for v in accepted[-1].r2_candidate.values()
                )
            )
        )
        return OnlineStatus(
            state=state, reason=reason, frames=min(self._count, self._cap), cycles=self._cycles,
            stream_time=self._last_t, calibrating=self.busy(), paused=bool(self._paused),
            last_heldout_r2=dict(last), accepted=len(accepted),
            rejected=len(decided) - len(accepted), may_assist=may,
        )  # fmt: skip
