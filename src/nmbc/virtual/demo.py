"""The virtual NMBC experiment end to end: people, calibration, the two sessions, the report.

:func:`run_demo` is what ``nmbc demo`` runs. Each subject is independent (its own process when
``workers > 1``): MVC → calibration on level walking → non-assisted and assisted sessions of the
protocol through the closed loop → recordings in the analysis format. The analysis
(:mod:`nmbc.analysis`) then reads the recordings back from disk, as it would read a lab's.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.calibration import AnnealingSettings, CalibrationSettings, Calibrator
from nmbc.control import ControllerDesign, load_control_config
from nmbc.control.passivity import design_controller
from nmbc.model.subject import save_subject
from nmbc.virtual import experiment as ex
from nmbc.virtual.ensemble import (
    EnsembleHooks,
    band_figures,
    check_members,
    member_strength_errors,
)
from nmbc.virtual.person import VirtualPerson, generic_subject, make_person
from nmbc.virtual.protocol import Protocol, condition_label, make_protocol

__all__ = ["DemoConfig", "SubjectSummary", "run_demo", "run_subject"]

Report = Callable[[str, str, float], None]  # (subject, stage, fraction of that stage done)


@dataclass(frozen=True)
class DemoConfig:
    """How big the virtual experiment is.

    Attributes
    ----------
    subjects
        Number of virtual subjects (support ratios of the paper, in order).
    condition_duration
        Time per condition, s (the paper: 180).
    transition_range
        Shortest and longest transition, s (the paper: about 10–60).
    calibration_duration
        Seconds of level walking per calibration speed.
    calibration_speeds
        Level-walking speeds used for calibration, m/s (the paper's two speeds).
    max_evaluations
        Annealing budget per subject (objective evaluations).
    workers
        Processes (one subject per process at a time); with ``ensemble``, the Dask local
        cluster's worker processes (the subjects then run in turn, each ensemble's members on
        the cluster).
    seed
        Seed of everything random.
    ensemble
        Members of each person's calibration ensemble (0: one calibration, the plain demo;
        else at least 2: :mod:`nmbc.virtual.ensemble`).
    """

    subjects: int = 6
    condition_duration: float = 40.0
    transition_range: tuple[float, float] = (10.0, 20.0)
    calibration_duration: float = 15.0
    calibration_speeds: tuple[float, ...] = (0.5, 0.7)
    max_evaluations: int = 10000
    workers: int = 2
    seed: int = 0
    ensemble: int = 0

    @classmethod
    def quick(cls) -> DemoConfig:
        """One subject, short conditions: the whole chain in well under a minute."""
        return cls(
            subjects=1,
            condition_duration=15.0,
            transition_range=(5.0, 8.0),
            calibration_duration=10.0,
            max_evaluations=6000,
            workers=1,
        )

    @classmethod
    def full_protocol(cls) -> DemoConfig:
        """The paper's durations: 3 min per condition, transitions of 10–60 s."""
        return cls(condition_duration=180.0, transition_range=(10.0, 60.0))

    def calibration_labels(self) -> tuple[str, ...]:
        """Labels of the protocol conditions calibration walked (level, its speeds)."""
        return tuple(condition_label(speed, 0.0) for speed in self.calibration_speeds)

    def protocol(self, index: int) -> Protocol:
        """The protocol of subject ``index`` (its own random order)."""
        return make_protocol(
            self.condition_duration, self.transition_range, random_state=[self.seed, index, 7]
        )


@dataclass
class SubjectSummary:
    """What one virtual subject's experiment gave (JSON-ready through :meth:`as_dict`)."""

    name: str
    support_ratio: float
    response_delay_s: float
    calibration: dict[str, Any]
    parameter_errors: dict[str, dict[str, float]]
    force_errors: dict[str, dict[str, float]]
    r2: dict[str, dict[str, list[float]]]
    r2_true_parameters: dict[str, dict[str, list[float]]]
    rmse_nm: dict[str, dict[str, list[float]]]
    max_abs_command_nm: float
    command_limit_nm: float
    max_abs_exo_torque_nm: float
    tracking_rmse_nm: float
    finite: bool
    response_mismatch_nm: float
    truth_changes: dict[str, dict[str, float]]
    recordings: dict[str, str]
    wall_time_s: float
    band: dict[str, Any] | None = None

    def as_dict(self) -> dict[str, Any]:
        """Plain dictionary."""
        return asdict(self)


def _r2(y: np.ndarray, e: np.ndarray) -> float:
    ss = float(np.sum((y - y.mean()) ** 2))
    return float("nan") if ss == 0 else 1.0 - float(np.sum((y - e) ** 2)) / ss


def _parameter_errors(person: VirtualPerson, calibrated) -> dict[str, dict[str, float]]:
    """Per muscle: calibrated vs true (relative errors in %, shape factor as a difference)."""
    t, c = person.true_subject.params(), calibrated.params()
    out = {}
    for i, name in enumerate(t.names):
        out[name] = {
            "strength_error_percent": 100 * (c.strength[i] / t.strength[i] - 1),
            "optimal_fiber_length_error_percent": 100
            * (c.optimal_fiber_length[i] / t.optimal_fiber_length[i] - 1),
            "tendon_slack_length_error_percent": 100
            * (c.tendon_slack_length[i] / t.tendon_slack_length[i] - 1),
            "shape_factor_error": float(c.shape_factor[i] - t.shape_factor[i]),
            "shape_factor_true": float(t.shape_factor[i]),
        }
    return out


def _force_errors(result: ex.LoopResult) -> dict[str, dict[str, float]]:
    """Per muscle: RMS error of the estimated force and the true peak force (non-assisted)."""
    out = {}
    for name in result.forces_true.names:
        y, e = result.forces_true[name], result.forces[name]
        out[name] = {
            "rmse_n": float(np.sqrt(np.mean((y - e) ** 2))),
            "true_peak_n": float(np.max(y)),
            "peak_error_percent": 100 * (float(np.max(e)) / max(float(np.max(y)), 1e-9) - 1),
        }
    return out


def _per_condition(
    result: ex.LoopResult, protocol: Protocol, settle: float = 2.0
) -> tuple[
    dict[str, list[float]], dict[str, list[float]], dict[str, list[float]], dict[str, np.ndarray]
]:
    """R², RMSE (estimate vs truth), R² with the true parameters, per condition and leg."""
    r2, rmse, oracle, masks = {}, {}, {}, {}
    for seg in protocol.segments:
        if seg.kind != "condition":
            continue
        m = (result.time >= seg.start_s + settle) & (result.time < seg.end_s)
        masks[seg.label] = m
        y, e = result.torque_true[m], result.torque_estimate[m]
        r2[seg.label] = [_r2(y[:, j], e[:, j]) for j in range(2)]
        o = result.torque_oracle[m]
        oracle[seg.label] = [_r2(y[:, j], o[:, j]) for j in range(2)]
        rmse[seg.label] = [float(np.sqrt(np.mean((y[:, j] - e[:, j]) ** 2))) for j in range(2)]
    return r2, rmse, oracle, masks


def _stance_peak(torque: np.ndarray) -> float:
    """Mean over the frames of the largest 5 % plantarflexion torque (a robust peak), N·m."""
    x = np.sort(-torque)
    k = max(1, len(x) // 20)
    return float(-np.mean(x[-k:]))


def run_subject(
    index: int,
    config: DemoConfig,
    output: Path,
    design: ControllerDesign | None = None,
    report: Report | None = None,
    client: Any = None,
) -> SubjectSummary:
    """Calibrate virtual subject ``index`` and run both sessions; writes into ``output``.

    With ``config.ensemble`` the calibration is an ensemble on the Dask ``client`` (``None``:
    a local cluster of ``config.workers`` processes for this subject) and the sessions assist
    through the band (:mod:`nmbc.virtual.ensemble`).
    """
    start = time.perf_counter()
    report = report or (lambda *_: None)
    generic = generic_subject()
    person = make_person(index, generic, config.seed)
    name = person.name
    rng = np.random.default_rng([config.seed, index, 1])

    # calibration on level walking only, as in the paper
    report(name, "calibration", 0.0)
    peaks = ex.fit_mvc(rng)
    trials = ex.calibration_trials(person, config.calibration_speeds, config.calibration_duration)
    start_subject = ex.with_mvc(generic, peaks, name)
    settings = CalibrationSettings(
        dofs=["ankle_angle_r", "ankle_angle_l"],
        parameters="ceinms",
        annealing=AnnealingSettings(max_evaluations=config.max_evaluations),
        random_state=config.seed + index,
    )

    def on_progress(p) -> bool:
        report(name, "calibration", min(1.0, p.n_evaluations / max(1, p.max_evaluations)))
        return True

    ensemble_info: dict[str, Any] = {}
    if config.ensemble:
        fitted = _fit_ensemble(settings, start_subject, trials, config, client,
                               lambda f: report(name, "calibration", f))  # fmt: skip
        cal, calibrated = fitted.members[0], fitted.subject
        ensemble_info = {k: v for k, v in fitted.summary().items() if k in _ENSEMBLE_KEYS}
    else:
        cal = Calibrator(settings, callback=on_progress).fit(start_subject, trials)
        calibrated = cal.subject
    subject_dir = output / "subjects"
    subject_dir.mkdir(parents=True, exist_ok=True)
    save_subject(calibrated, subject_dir / f"{name}_calibrated.toml")
    report(name, "calibration", 1.0)

    protocol = config.protocol(index)
    r2: dict[str, dict[str, list[float]]] = {}
    r2_oracle: dict[str, dict[str, list[float]]] = {}
    rmse: dict[str, dict[str, list[float]]] = {}
    recordings: dict[str, str] = {}
    peak_torque: dict[str, dict[str, float]] = {}  # session → condition → true peak, N·m
    soleus_drive: dict[str, dict[str, float]] = {}  # session → condition → mean drive
    max_cmd = max_exo = 0.0
    track_sq, track_n = 0.0, 0
    finite = True
    force_errors: dict[str, dict[str, float]] = {}
    mismatch = []
    limit = math.nan
    band: dict[str, Any] | None = None
    for assisted in (False, True):
        session = "assisted" if assisted else "non-assisted"
        ratio = person.support_ratio if assisted else 0.0
        loop = ex.ClosedLoop(person, calibrated, ratio, design=design)
        limit = loop.limit
        hooks = EnsembleHooks(calibrated) if config.ensemble else None
        res = loop.run(
            protocol,
            np.random.default_rng([config.seed, index, 2 + int(assisted)]),
            lambda f, s=session: report(name, s, f),
            ensemble=hooks,
        )
        folder = ex.write_recording(
            output / "recordings" / f"{name}-{session}",
            res,
            subject=name,
            support_ratio=person.support_ratio,
            assisted=assisted,
            protocol=protocol,
            info=None if hooks is None else {"ensemble_members": hooks.n_members},
        )
        recordings[session] = str(folder)
        r2[session], rmse[session], r2_oracle[session], masks = _per_condition(res, protocol)
        if hooks is not None:
            hooks.write(folder)
            band = band or {
                "members": hooks.n_members, "level": hooks.level,
                "compiled": hooks.compiled,
                "strictness": hooks.rule.strictness, "release_s": hooks.rule.release_s,
                "member_strength_error_percent": member_strength_errors(
                    person.true_subject, calibrated),
            }  # fmt: skip
            band[session] = band_figures(res, ratio, masks)
        peak_torque[session] = {
            label: _stance_peak(res.torque_true[m, 0]) for label, m in masks.items()
        }
        soleus_drive[session] = {
            label: float(np.mean(res.drive["soleus_r"][m])) for label, m in masks.items()
        }
        if not assisted:
            force_errors = _force_errors(res)
        max_cmd = max(max_cmd, res.max_abs_command)
        max_exo = max(max_exo, float(np.max(np.abs(res.torque_exo))))
        err = res.torque_exo - res.command
        track_sq += float(np.sum(err**2))
        track_n += err.size
        finite &= bool(
            np.all(np.isfinite(res.torque_estimate)) and np.all(np.isfinite(res.torque_exo))
        )
        if assisted:
            mismatch.append(float(np.mean(res.response_mismatch)))
        report(name, session, 1.0)

    def change(values: dict[str, dict[str, float]], label: str) -> float:
        before, after = values["non-assisted"][label], values["assisted"][label]
        return 100 * (after / before - 1) if before else math.nan

    changes = {
        label: {
            "peak_true_torque_change_percent": change(peak_torque, label),
            "soleus_drive_change_percent": change(soleus_drive, label),
        }
        for label in peak_torque["assisted"]
    }
    return SubjectSummary(
        name=name,
        support_ratio=person.support_ratio,
        response_delay_s=person.response_delay,
        calibration={
            "objective_initial": cal.objective_initial,
            "objective": cal.objective,
            "n_evaluations": cal.n_evaluations,
            "wall_time_s": cal.wall_time_s,
            "fits_after": [
                {"trial": f.trial, "dof": f.dof, "r2": f.r2, "rmse_nm": f.rmse_nm}
                for f in cal.fits_after
            ],
            **({"ensemble": ensemble_info} if ensemble_info else {}),
        },
        parameter_errors=_parameter_errors(person, calibrated),
        force_errors=force_errors,
        r2=r2,
        r2_true_parameters=r2_oracle,
        rmse_nm=rmse,
        max_abs_command_nm=max_cmd,
        command_limit_nm=limit,
        max_abs_exo_torque_nm=max_exo,
        tracking_rmse_nm=math.sqrt(track_sq / max(1, track_n)),
        finite=finite,
        response_mismatch_nm=float(np.mean(mismatch)) if mismatch else 0.0,
        truth_changes=changes,
        recordings=recordings,
        wall_time_s=time.perf_counter() - start,
        band=band,
    )


#: What ``summary.json`` keeps of an ensemble's calibration (``EnsembleResult.summary()``).
_ENSEMBLE_KEYS = ("members", "seeds", "wall_time_s", "member_seconds", "cluster",
                  "retried_members", "retried_note", "objectives", "residual_source")  # fmt: skip


def _fit_ensemble(
    settings: CalibrationSettings,
    start_subject: Any,
    trials: list[Any],
    config: DemoConfig,
    client: Any,
    progress: Callable[[float], None],
) -> Any:
    """The person's calibration ensemble (``Calibrator.fit_ensemble``) on ``client``, or on
    a local cluster of ``config.workers`` processes opened for it."""
    check_members(config.ensemble)
    done = [0]

    def on_member(_index: int, _outcome: Any) -> None:
        done[0] += 1
        progress(done[0] / config.ensemble)

    cal = Calibrator(settings)
    if client is not None:
        return cal.fit_ensemble(start_subject, trials, n=config.ensemble, client=client,
                                on_member=on_member)  # fmt: skip
    with _client(config) as (c, _info):
        return cal.fit_ensemble(start_subject, trials, n=config.ensemble, client=c,
                                on_member=on_member)  # fmt: skip


def _client(config: DemoConfig) -> Any:
    """A Dask client for the ensembles: ``NMBC_DASK_SCHEDULER`` if set, else a local cluster of
    ``config.workers`` processes (one numba thread per task)."""
    from nmbc import distributed as dd

    workers = None if os.environ.get(dd.ENV_SCHEDULER) else config.workers
    return dd.dask_client(None, workers, numba_threads=1)


class _QueueReport:
    """Progress from a worker process, through a manager queue (picklable)."""

    def __init__(self, queue) -> None:
        self.queue = queue

    def __call__(self, subject: str, stage: str, fraction: float) -> None:
        self.queue.put((subject, stage, fraction))


def _init_worker() -> None:
    # one process per core already: a second compiled thread per process would make the
    # calibration's parallel regions wait for preempted threads (measured 3-4x slower)
    import numba

    numba.set_num_threads(1)


def _worker(args) -> dict[str, Any]:
    index, config, output, design, queue = args
    return run_subject(index, config, output, design, _QueueReport(queue)).as_dict()


def run_demo(
    config: DemoConfig,
    output: Path,
    report: Report | None = None,
    poll: Callable[[], None] | None = None,
    client: Any = None,
) -> list[SubjectSummary]:
    """Every subject of ``config`` (in ``config.workers`` processes); summaries in order.

    With ``config.ensemble`` the subjects run in turn in this process and their ensembles'
    members on Dask: ``client``, or one local cluster of ``config.workers`` processes for the
    run (``NMBC_DASK_SCHEDULER``, if set, names a running cluster instead).

    ``report(subject, stage, fraction)`` is called from this process as work advances;
    ``poll()`` (if given) is called about ten times a second while workers run.
    """
    output.mkdir(parents=True, exist_ok=True)
    report = report or (lambda *_: None)
    design, _ = design_controller(load_control_config())
    indices = list(range(1, config.subjects + 1))
    if config.ensemble:
        check_members(config.ensemble)
        # the subjects in turn here, each ensemble's members on the one cluster
        if client is not None:
            return [run_subject(i, config, output, design, report, client) for i in indices]
        with _client(config) as (c, _info):
            return [run_subject(i, config, output, design, report, c) for i in indices]
    if config.workers <= 1 or len(indices) == 1:
        return [run_subject(i, config, output, design, report) for i in indices]

    import multiprocessing as mp
    import queue as queue_mod

    ctx = mp.get_context("spawn")  # numba and threads do not survive fork well
    with ctx.Manager() as manager:
        q = manager.Queue()
        with ProcessPoolExecutor(
            max_workers=config.workers, mp_context=ctx, initializer=_init_worker
        ) as pool:
            futures = [pool.submit(_worker, (i, config, output, design, q)) for i in indices]
            while not all(f.done() for f in futures):
                try:
                    while True:
                        report(*q.get(timeout=0.1))
                except queue_mod.Empty:
                    pass
                if poll:
                    poll()
            while not q.empty():
                report(*q.get())
            dicts = [f.result() for f in futures]
    return [SubjectSummary(**d) for d in dicts]


def save_summary(summaries: list[SubjectSummary], config: DemoConfig, path: Path) -> Path:
    """``summary.json``: the configuration and every subject's numbers."""
    data = {"config": asdict(config), "subjects": [s.as_dict() for s in summaries]}
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
    return path
