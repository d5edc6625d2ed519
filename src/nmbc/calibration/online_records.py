"""Online calibration's records: its settings, each candidate's record, the status, torque rows.

:class:`OnlineSettings` (what :class:`~nmbc.calibration.online.OnlineCalibrator` does and when),
:class:`CandidateRecord` (one calibration on live frames and its held-out validation),
:class:`OnlineStatus` (what the loop and the operator see) and :func:`torque_row` (a torque
frame given by DOF or id.sto label as a row). Plain frozen dataclasses: they cross to the
online calibrator's child process (:mod:`nmbc.calibration.online_process`) by pickling.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nmbc.errors import ConfigError, DataError

__all__ = [
    "BUFFER_MARGIN_S",
    "VALIDATION_LEAD_S",
    "CandidateRecord",
    "OnlineSettings",
    "OnlineStatus",
    "torque_row",
]

#: Seconds simulated before the first held-out cycle when a candidate is validated (the
#: activation, fibre and EMG-floor states settle; these frames are not scored).
VALIDATION_LEAD_S = 2.0

#: Extra seconds the ring holds beyond the calibration window (held-out cycles, lead).
BUFFER_MARGIN_S = 60.0


@dataclass(frozen=True)
class OnlineSettings:
    """How an :class:`OnlineCalibrator` calibrates (no learned state here).

    Attributes
    ----------
    calibration
        The calibration settings (:class:`~nmbc.calibration.calibrator.CalibrationSettings`;
        default: what ``nmbc calibrate`` uses). Its evaluation cap is replaced by
        ``calibration_budget``.
    calibration_window
        Most recent stream time a fit uses, s.
    calibration_budget
        Objective evaluations per candidate.
    min_cycles
        Complete gait cycles the window must hold before a fit.
    holdout_cycles
        Cycles after a fit window that validate its candidate.
    recalibrate_after
        Stream time between the end of one fit window and the next fit, s.
    torque_timeout
        Stream time without a finite torque of every fitted DOF after which the calibration
        pauses, s.
    sample_rate
        Frames are kept at most at this rate, Hz (the loop may push every tick).
    auto_assist
        End transparent mode without the operator once the threshold is reached.
    auto_assist_threshold
        Held-out R² (every fitted DOF) of the accepted candidate that allows ``auto_assist``.
    warm_start
        Start each calibration from the current subject (else from the starting subject).
    workers
        Worker processes of the local Dask cluster (``None``: one per core); not used with a
        given client or scheduler.
    scheduler
        A running Dask scheduler's address instead of a local cluster.
    poll_interval
        Seconds between bookkeeping passes of the background thread.
    """

    calibration: Any = None
    calibration_window: float = 60.0
    calibration_budget: int = 2000
    min_cycles: int = 8
    holdout_cycles: int = 3
    recalibrate_after: float = 15.0
    torque_timeout: float = 0.5
    sample_rate: float = 100.0
    auto_assist: bool = False
    auto_assist_threshold: float = 0.85
    warm_start: bool = True
    workers: int | None = None
    scheduler: str | None = None
    poll_interval: float = 0.25

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad setting."""

        def positive(name: str, value: float) -> None:
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"online calibration setting '{name}' must be > 0, got {value!r}")

        for name in ("calibration_window", "recalibrate_after", "torque_timeout", "sample_rate",
                     "poll_interval"):  # fmt: skip
            positive(name, getattr(self, name))
        for name in ("calibration_budget", "min_cycles", "holdout_cycles"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ConfigError(
                    f"online calibration setting '{name}' must be a whole number >= 1, got {v!r}"
                )
        t = self.auto_assist_threshold
        if not (math.isfinite(t) and 0 < t <= 1):
            raise ConfigError(
                f"online calibration setting 'auto_assist_threshold' must be in (0, 1], got {t!r}"
            )

    def calibration_settings(self) -> Any:
        """The calibration settings with the budget applied."""
        from nmbc.calibration.calibrator import CalibrationSettings, with_budget

        return with_budget(self.calibration or CalibrationSettings(), int(self.calibration_budget))


@dataclass(frozen=True)
class CandidateRecord:
    """One candidate parameter set and what became of it.

    Attributes
    ----------
    index
        0, 1, ... in submission order.
    fit_window
        ``(start, end)`` stream time of the frames it was fitted on, s.
    holdout_window
        ``(start, end)`` stream time of the cycles that validated it, s (``None``: not yet).
    r2_candidate, r2_current
        Held-out R² per DOF of the candidate and of the subject it would replace.
    accepted
        It replaced the current subject (``None``: not validated yet, or failed).
    subject
        The candidate subject.
    n_evaluations, fit_seconds
        Objective evaluations; wall time of the fit on its worker, s.
    submitted_at, decided_at
        Stream time of submission and of the decision, s.
    error
        The failure message of the fit or the validation.
    """

    index: int
    fit_window: tuple[float, float]
    holdout_window: tuple[float, float] | None = None
    r2_candidate: dict[str, float] = field(default_factory=dict)
    r2_current: dict[str, float] = field(default_factory=dict)
    accepted: bool | None = None
    subject: Any = None
    n_evaluations: int = 0
    fit_seconds: float = 0.0
    submitted_at: float = math.nan
    decided_at: float = math.nan
    error: str = ""

    def summary(self) -> dict[str, Any]:
        """JSON-ready (no subject)."""
        return {
            "index": self.index,
            "fit_window_s": list(self.fit_window),
            "holdout_window_s": None if self.holdout_window is None else list(self.holdout_window),
            "r2_candidate": dict(self.r2_candidate),
            "r2_current": dict(self.r2_current),
            "accepted": self.accepted,
            "evaluations": self.n_evaluations,
            "fit_seconds": self.fit_seconds,
            "submitted_at_s": self.submitted_at,
            "decided_at_s": self.decided_at,
            "error": self.error,
        }


@dataclass(frozen=True)
class OnlineStatus:
    """What :meth:`OnlineCalibrator.status` returns (one status line's worth).

    Attributes
    ----------
    state
        ``"collecting"`` (too few cycles yet, or waiting for ``recalibrate_after``),
        ``"calibrating"`` (a fit runs on a worker), ``"validating"`` (waiting for held-out
        cycles or scoring them), ``"paused"``, ``"failed"`` or ``"stopped"``.
    reason
        Why (for ``paused`` and ``failed``: what to fix), else a short description.
    frames, cycles
        Frames held; complete gait cycles in the calibration window.
    stream_time
        Time stamp of the latest frame, s.
    calibrating, paused
        A fit or validation is in flight; no new fit starts (``reason`` says why).
    last_heldout_r2
        The last validated candidate's held-out R² per DOF (empty before).
    accepted, rejected
        Candidates accepted and rejected so far.
    may_assist
        Transparent mode may end (module docstring).
    dropped
        Frames the loop could not hand over because the channel to a calibration process was
        full (:class:`~nmbc.calibration.online_process.OnlineCalibratorProcess`; 0 in process).
    """

    state: str
    reason: str
    frames: int
    cycles: int
    stream_time: float
    calibrating: bool
    paused: bool
    last_heldout_r2: dict[str, float]
    accepted: int
    rejected: int
    may_assist: bool
    dropped: int = 0

    def line(self) -> str:
        """One status line."""
        r2 = ", ".join(f"{d} {v:.3f}" for d, v in self.last_heldout_r2.items()) or "-"
        return (
            f"online calibration: {self.state} ({self.reason}); {self.cycles} cycles; held-out "
            f"R² {r2}; accepted {self.accepted}, rejected {self.rejected}"
            + ("; assistance may start" if self.may_assist else "")
            + (f"; {self.dropped} frames dropped (channel full)" if self.dropped else "")
        )


def torque_row(
    t: float, torques: Mapping[str, float], dofs: Sequence[str], columns: Sequence[str]
) -> np.ndarray:
    """A torque frame given as a mapping (by DOF or id.sto label) as the row of ``columns``
    (N·m; NaN where not given).

    Raises
    ------
    DataError
        No torque for one of the fitted ``dofs`` (named).
    """
    row = np.full(len(columns), np.nan)
    given = {_dof_name(k): v for k, v in torques.items()}
    for d in dofs:
        if d not in given:
            raise DataError(
                f"torque frame at t={t:.3f} s has no torque for fitted DOF '{d}'", column=d
            )
    for j, d in enumerate(columns):
        if d in given:
            row[j] = float(given[d])
    return row


def _dof_name(label: str) -> str:
    """``ankle_angle_r_moment`` (id.sto) → ``ankle_angle_r``."""
    for suffix in ("_moment", "_force"):
        if label.endswith(suffix):
            return label[: -len(suffix)]
    return label


def _replace(rec: CandidateRecord, **kw: Any) -> CandidateRecord:
    from dataclasses import replace

    return replace(rec, **kw)
