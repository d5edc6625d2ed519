"""The virtual demo's online calibration (``nmbc demo --online-calibration``, issue 21).

Per virtual person, one continuous closed-loop session (:class:`~nmbc.virtual.experiment.
ClosedLoop` with :class:`OnlineHooks`): level walking, first at
``0.5`` then at ``0.7`` m/s (the calibration speeds of the offline demo), with

1. **transparent mode**: NMBC runs the generic subject with the person's MVC peaks (what the
   offline demo starts its calibration from), the assistance input is held at zero, so the
   command is exactly 0 N·m;
2. **online calibration** from the session's own streams: the causally processed EMG, the joint
   angles and the person's measured ankle torques (true biological torque + the calibration
   trials' measurement noise and heel-strike artefacts; live, inverse dynamics minus the
   exoskeleton's torque) go frame by frame to an :class:`~nmbc.calibration.online.
   OnlineCalibrator` (the calibration of ``nmbc calibrate``, both ankles, CEINMS parameters, on
   a Dask worker), which validates each candidate on later gait cycles;
3. **swaps**: an accepted candidate enters the running model at a frame boundary
   (:class:`~nmbc.runtime.online.OnlineModel`, the code ``nmbc run --calibrate-online`` runs);
4. **assistance** with the person's support ratio once the accepted candidate's held-out R²
   reaches the auto-assist threshold; the assistance's rate limit ramps the command up.

Time here is the session's simulated time: the loop waits for a calibration in flight at its
next poll (a calibration takes no stream time; live, the person keeps walking meanwhile), so
"time to the first accepted candidate" is walking time, not wall time, and the run is
reproducible from the seed.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.virtual import experiment as ex
from nmbc.virtual import walking as wk
from nmbc.virtual.person import generic_subject, make_person
from nmbc.virtual.protocol import Protocol, Segment, condition_label

__all__ = ["OnlineDemoConfig", "OnlineHooks", "OnlineSummary", "run_online_subject"]

SPEEDS = (0.5, 0.7)


@dataclass(frozen=True)
class OnlineDemoConfig:
    """How the online session runs.

    Attributes
    ----------
    duration
        Walking time, s (half at each speed, a 5 s transition between).
    calibration_window, calibration_budget, min_cycles
        As ``nmbc run --calibration-window/--calibration-budget`` and the calibrator's
        ``min_cycles``.
    recalibrate_after
        Stream time between fit windows, s.
    auto_assist_threshold
        Held-out R² that ends transparent mode.
    settle_s
        Seconds after the last swap (or after assistance was allowed, whichever is later)
        before the tracking figures are taken.
    """

    duration: float = 120.0
    calibration_window: float = 30.0
    calibration_budget: int = 2000
    min_cycles: int = 8
    recalibrate_after: float = 20.0
    auto_assist_threshold: float = 0.85
    settle_s: float = 2.0

    @classmethod
    def quick(cls) -> OnlineDemoConfig:
        """A short session (tests, ``--quick``)."""
        return cls(duration=60.0, calibration_window=15.0, calibration_budget=800,
                   recalibrate_after=15.0)  # fmt: skip


@dataclass
class OnlineSummary:
    """What one online session gave (JSON-ready through :meth:`as_dict`)."""

    name: str
    support_ratio: float
    duration_s: float
    first_accepted_s: float
    first_heldout_r2: dict[str, float]
    assistance_allowed_s: float
    candidates: list[dict[str, Any]]
    swaps_s: list[float]
    command_zero_before_assistance: bool
    max_abs_command_before_assistance_nm: float
    max_abs_dcommand_per_tick_nm: float
    rate_limit_per_tick_nm: float
    command_limit_nm: float
    max_abs_command_nm: float
    strength_error_percent: dict[str, float]
    strength_error_percent_start: dict[str, float]
    r2_after: list[float]
    r2_true_parameters_after: list[float]
    rmse_after_nm: list[float]
    tracking_rmse_after_nm: float
    recording: str
    wall_time_s: float

    def as_dict(self) -> dict[str, Any]:
        """Plain dictionary."""
        return asdict(self)


class OnlineHooks:
    """What :meth:`~nmbc.virtual.experiment.ClosedLoop.run` needs for an online calibration
    (``nmbc demo --online-calibration``).

    Parameters
    ----------
    model
        The :class:`~nmbc.runtime.online.OnlineModel` (stepper of the calibrator's transparent
        subject, the calibrator).
    calibrator
        Its started :class:`~nmbc.calibration.online.OnlineCalibrator`, polled every
        ``poll_every_s`` of stream time; the loop waits for the work in flight then (simulated
        time: a calibration takes no stream time here).
    torque_rng
        The measurement noise and heel-strike artefacts of the torque stream
        (:func:`nmbc.virtual.walking.measured_torque`), drawn apart from the loop's generator.

    Attributes
    ----------
    ticks
        Every 1 kHz command, N·m, ``(n_frames * TICKS, 2)`` (r, l).
    allowed_at
        Frame index from which assistance was allowed (``None``: never).
    """

    def __init__(
        self, model, calibrator, torque_rng: np.random.Generator, poll_every_s: float = 0.5
    ) -> None:
        self.model = model
        self.calibrator = calibrator
        self.torque_rng = torque_rng
        self.poll_every_s = float(poll_every_s)
        self.allowed_at: int | None = None
        self.ticks = np.zeros((0, 2))
        self._next_poll = self.poll_every_s

    def begin(self, n: int, data: wk.WalkingData, time: np.ndarray) -> None:
        """Before the first frame: the torque stream's measurement error for the session."""
        self.ticks = np.zeros((n * ex.TICKS, 2))
        self._time = time
        # measured = true + noise + heel-strike artefacts: the error part, drawn once
        self._error = np.column_stack([
            wk.measured_torque(np.zeros(n), time, data.heel_strikes[s], self.torque_rng)
            for s in ex.SIDES
        ])  # fmt: skip

    def step(self, k: int, exc: np.ndarray, q: np.ndarray, true_torque: np.ndarray) -> np.ndarray:
        """Frame ``k``: its measured torque sample, the model's step, the calibrator's poll."""
        t = float(self._time[k])
        # the torque stream (channels ankle_angle_r_moment, ankle_angle_l_moment)
        self.model.on_torque_samples((true_torque + self._error[k])[None], np.array([t]), t)
        self.model.note_sample_time(t)
        torques = self.model.step(exc, q, ex.FRAME_DT)
        if self.allowed_at is None and self.model.may_assist:
            self.allowed_at = k  # this frame's assistance input is already the estimate
        if t >= self._next_poll:
            self._next_poll += self.poll_every_s
            cal = self.calibrator
            cal.poll()
            if cal.busy():
                cal.wait()
        return torques


def _protocol(duration: float) -> Protocol:
    half = 0.5 * duration
    a, b = SPEEDS
    return Protocol((
        Segment(0.0, half - 2.5, "condition", condition_label(a, 0.0), a, a, 0.0, 0.0),
        Segment(half - 2.5, half + 2.5, "transition", "transition", a, b, 0.0, 0.0),
        Segment(half + 2.5, duration, "condition", condition_label(b, 0.0), b, b, 0.0, 0.0),
    ))  # fmt: skip


def _strength_errors(true_subject: Any, subject: Any) -> dict[str, float]:
    t, c = true_subject.params(), subject.params()
    return {n: 100.0 * (float(c.strength[i]) / float(t.strength[i]) - 1.0)
            for i, n in enumerate(t.names)}  # fmt: skip


def _r2(y: np.ndarray, e: np.ndarray) -> float:
    ss = float(np.sum((y - y.mean()) ** 2))
    return math.nan if ss == 0 else 1.0 - float(np.sum((y - e) ** 2)) / ss


def run_online_subject(
    index: int,
    config: OnlineDemoConfig,
    output: Path,
    seed: int = 0,
    design: Any = None,
    client: Any = None,
    workers: int = 1,
) -> OnlineSummary:
    """Virtual subject ``index``: transparent walking, online calibration, swaps, assistance
    (module docstring); writes its recording and the final subject into ``output``.

    ``client`` is a Dask client for the calibrations (``None``: a local cluster of
    ``workers`` processes for this session).
    """
    from nmbc.calibration import CalibrationSettings
    from nmbc.calibration.online import OnlineCalibrator, OnlineSettings
    from nmbc.io.sto import Table, write_table
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.stepper import ModelStepper
    from nmbc.model.subject import save_subject
    from nmbc.runtime import SafetyConfig
    from nmbc.runtime.online import OnlineModel

    start = _time.perf_counter()
    generic = generic_subject()
    person = make_person(index, generic, seed)
    name = person.name
    rng = np.random.default_rng([seed, index, 1])
    peaks = ex.fit_mvc(rng)
    start_subject = ex.with_mvc(generic, peaks, name)
    dofs = ("ankle_angle_r", "ankle_angle_l")
    settings = OnlineSettings(
        calibration=CalibrationSettings(
            dofs=list(dofs), parameters="ceinms", random_state=seed + index
        ),
        calibration_window=config.calibration_window,
        calibration_budget=config.calibration_budget,
        min_cycles=config.min_cycles,
        recalibrate_after=config.recalibrate_after,
        auto_assist=True,
        auto_assist_threshold=config.auto_assist_threshold,
        workers=workers,
    )
    probe = EmgDrivenModel(start_subject)
    cal = OnlineCalibrator(
        start_subject, probe.channel_names, tuple(probe.coordinate_names),
        tuple(f"{d}_moment" for d in dofs), settings, client=client,
    )  # fmt: skip
    protocol = _protocol(config.duration)
    with cal.start():
        transparent = EmgDrivenModel(cal.start_subject_, geometry=probe.geometry)
        min_dt = ex.FRAME_DT
        stepper = ModelStepper(transparent, min_dt=min_dt, history_size=cal.history_size(min_dt))
        cal.prepare = lambda s: stepper.prepare_swap(EmgDrivenModel(s, geometry=probe.geometry))
        loop = ex.ClosedLoop(person, cal.start_subject_, person.support_ratio, design=design)
        # While assisting, a swap waits for estimates below half the loop's jump limit (swing).
        jump = SafetyConfig().estimate_jump_nm
        model = OnlineModel(stepper, cal, jump_limit_nm=jump, frame_rate=1.0 / ex.FRAME_DT)
        hooks = OnlineHooks(model, cal, np.random.default_rng([seed, index, 50]))
        res = loop.run(protocol, np.random.default_rng([seed, index, 40]), online=hooks)
        cal.poll()
        history = [r.summary() for r in cal.history_]
        accepted = [r for r in cal.history_ if r.accepted]
        final = cal.subject_
    subject_dir = output / "subjects"
    subject_dir.mkdir(parents=True, exist_ok=True)
    save_subject(final, subject_dir / f"{name}_online.toml")
    folder = ex.write_recording(
        output / "recordings" / f"{name}-online", res, subject=name,
        support_ratio=person.support_ratio, assisted=True, protocol=protocol,
        info={"online_calibration": True},
    )  # fmt: skip
    ticks = hooks.ticks
    # every 1 kHz command tick (the frame's ticks end at the frame's time)
    t_ticks = (np.arange(ticks.shape[0]) - (ex.TICKS - 1)) * (ex.FRAME_DT / ex.TICKS)
    write_table(folder / "command.sto", Table(t_ticks, ticks, ("ankle_angle_r", "ankle_angle_l")))
    k0 = hooks.allowed_at if hooks.allowed_at is not None else res.time.size
    before = ticks[: k0 * ex.TICKS]
    swaps = [float(s["sample_time"]) for s in model.swaps]
    # tracking after the last swap and the start of assistance have settled
    t_from = max([res.time[min(k0, res.time.size - 1)], *swaps]) + config.settle_s
    m = res.time >= t_from
    y, e = res.torque_true[m], res.torque_estimate[m]
    err = (res.torque_exo - res.command)[m]
    params = loop._params
    return OnlineSummary(
        name=name,
        support_ratio=person.support_ratio,
        duration_s=float(protocol.duration),
        first_accepted_s=float(accepted[0].decided_at) if accepted else math.nan,
        first_heldout_r2=dict(accepted[0].r2_candidate) if accepted else {},
        assistance_allowed_s=float(res.time[k0]) if k0 < res.time.size else math.nan,
        candidates=history,
        swaps_s=swaps,
        command_zero_before_assistance=bool(np.all(before == 0.0)),
        max_abs_command_before_assistance_nm=float(np.max(np.abs(before), initial=0.0)),
        max_abs_dcommand_per_tick_nm=float(np.max(np.abs(np.diff(ticks, axis=0)), initial=0.0)),
        rate_limit_per_tick_nm=float(params.rate_limit * params.dt),
        command_limit_nm=float(loop.limit),
        max_abs_command_nm=float(res.max_abs_command),
        strength_error_percent=_strength_errors(person.true_subject, final),
        strength_error_percent_start=_strength_errors(person.true_subject, start_subject),
        r2_after=[_r2(y[:, j], e[:, j]) if m.any() else math.nan for j in range(2)],
        r2_true_parameters_after=[
            _r2(y[:, j], res.torque_oracle[m, j]) if m.any() else math.nan for j in range(2)
        ],
        rmse_after_nm=[
            float(np.sqrt(np.mean((y[:, j] - e[:, j]) ** 2))) if m.any() else math.nan
            for j in range(2)
        ],
        tracking_rmse_after_nm=float(np.sqrt(np.mean(err**2))) if m.any() else math.nan,
        recording=str(folder),
        wall_time_s=_time.perf_counter() - start,
    )


def text_lines(summaries: list[OnlineSummary]) -> list[str]:
    """The console summary of ``nmbc demo --online-calibration``."""
    out = []
    for s in summaries:
        r2 = ", ".join(f"{k} {v:.3f}" for k, v in s.first_heldout_r2.items()) or "-"

        def mean_abs(d: dict[str, float]) -> float:
            return float(np.mean(np.abs(list(d.values()))))

        err = (f"mean |strength error| {mean_abs(s.strength_error_percent):.0f} % (start "
               f"{mean_abs(s.strength_error_percent_start):.0f} %)")  # fmt: skip
        out += [
            f"{s.name} (support ratio {s.support_ratio:g}): first candidate accepted at "
            f"{s.first_accepted_s:.1f} s of walking, held-out R² {r2}; assistance from "
            f"{s.assistance_allowed_s:.1f} s; swaps at "
            f"{', '.join(f'{t:.1f}' for t in s.swaps_s) or '-'} s",
            f"  command before assistance: max |command| {s.max_abs_command_before_assistance_nm:g}"
            f" N·m ({'exactly 0' if s.command_zero_before_assistance else 'NOT 0'}); "
            f"|Δcommand| per 1 ms tick ≤ {s.max_abs_dcommand_per_tick_nm:.3f} N·m (rate limit "
            f"{s.rate_limit_per_tick_nm:g}); max |command| {s.max_abs_command_nm:.1f} N·m "
            f"(limit {s.command_limit_nm:g})",
            f"  after: estimate R² {', '.join(f'{v:.3f}' for v in s.r2_after)} (r, l; with "
            f"the true parameters {', '.join(f'{v:.3f}' for v in s.r2_true_parameters_after)}), "
            "RMSE "
            f"{', '.join(f'{v:.1f}' for v in s.rmse_after_nm)} N·m; tracking RMSE "
            f"{s.tracking_rmse_after_nm:.2f} N·m; strength errors vs the person's truth: {err}",
        ]
    return out
