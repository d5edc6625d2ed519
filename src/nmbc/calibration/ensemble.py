"""Calibration ensembles: N calibrations that differ in seed and in a resample of gait cycles.

``Calibrator(settings).fit_ensemble(subject, trials, n=N, client=...)`` (``nmbc calibrate
--ensemble N``) runs N calibrations on Dask (:mod:`nmbc.distributed`) and returns one subject
holding all N parameter sets (``[ensemble]``, :class:`nmbc.model.subject.EnsembleTable`).

Members
-------
* **Member 0** is the ordinary calibration: seed ``s`` (the settings' ``random_state``), every
  frame. So an ensemble of one is exactly ``Calibrator.fit``, and the file's ``[muscles]`` (what
  a consumer of a single parameter set uses) is that calibration.
* **Member i ≥ 1**: seed ``s + i``, and a resample of the training data by whole gait cycles:
  each trial is cut into blocks at the heel strikes of the fitted DOF's leg
  (:func:`nmbc.analysis.gait.knee_events`, :func:`~nmbc.analysis.gait.cycles_from_events`; the
  frames before the first heel strike join the first cycle, a rejected stride joins the one
  before), and a random half of each trial's blocks is kept (drawn without replacement from a
  stream of its own, ``SeedSequence(s + i, spawn_key=(1,))``). The inverse-dynamics torque of
  the other blocks is set to NaN, so they drop out of the objective.

Simulating only the kept cycles
-------------------------------
A member simulates the muscle-tendon units of its kept cycles only: each run of consecutive
kept blocks plus a lead-in of :func:`lead_in_frames` before it (``segments`` of
:class:`~nmbc.calibration.objective.TorqueObjective`). Everything with a long memory is still
computed over the whole recording: the excitations (the EMG floor runs over every frame, in
:meth:`~nmbc.model.emgdriven.EmgDrivenModel.prepare`) and the activations (the neural
recursion and the electromechanical delay see every frame; they are cheap). Only the fibre
state restarts at a segment's first frame, and the lead-in covers its memory: exact with a
stiff tendon (the cost equals the whole-recording cost to rounding), within the tolerance
:data:`ELASTIC_LEAD_S` is chosen for with an elastic one. Weights, exclusions (spikes, the
heel-strike rule, the first ``exclude_initial_s``) are those of the whole trial.

Why half of the cycles rather than a with-replacement bootstrap: a cycle drawn twice needs a
frame weight of 2 in the objective, which its public API does not take, while half-sampling
without replacement gives each block a 0/1 weight whose variance matches the bootstrap's to
first order (the half-sample, "delete-half jackknife", bootstrap; Efron & Tibshirani 1993,
§11; Buja & Stuetzle 2006 for bagging). It also leaves each member an exact half of the cycles
out of bag: those give the band's model-error component (:mod:`nmbc.model.band`), an error on
cycles the member did not see, measured on training data only. A trial without a knee angle
for that leg is cut into blocks of :data:`FALLBACK_BLOCK_S` seconds (logged).

Seeds
-----
Seeds are integers in ``[0, 2**32 − 1]`` (:data:`MAX_SEED`); an ensemble of N from seed ``s``
needs ``s + N − 1 ≤ MAX_SEED``. The same seeds give the same parameters on any number of
workers and threads (the annealing's sums are taken in a fixed order).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from nmbc.errors import ConfigError

__all__ = [
    "ELASTIC_LEAD_S",
    "FALLBACK_BLOCK_S",
    "MAX_SEED",
    "EnsembleResult",
    "cycle_blocks",
    "fit_ensemble",
    "kept_segments",
    "lead_in_frames",
    "member_seeds",
]

log = logging.getLogger(__name__)

#: Largest seed (numpy's legacy seeds and most tools take 32-bit unsigned integers).
MAX_SEED = 2**32 - 1

#: Block length for trials without gait cycles, s.
FALLBACK_BLOCK_S = 1.0

#: Lead-in before each run of kept cycles with an elastic tendon, s. Each frame's fibre-tendon
#: equilibrium depends on the previous fibre length through the fibre velocity (damping and
#: force–velocity), a memory that decays geometrically. Linearised, an error of the fibre length
#: decays with the time constant τ = c / (k_t + k_f), c = ∂F/∂v the force's slope in the fibre
#: velocity and k_t, k_f the tendon's and fibre's stiffness: at full activation c ≈ 5 F_max per
#: v_max·L_opt (the force–velocity curve's slope at rest), and a loaded tendon's k_t ≈ 37 F_max
#: per unit strain over L_slack, so τ ≈ 5 L_slack / (37 v_max L_opt) ≤ 0.2 s for L_slack/L_opt ≤
#: 7 and v_max ≥ 5 L_opt/s (the ``nmbc`` preset's bound). One second is 5 τ (the error below
#: 1 % of what it was at the lead-in's start, which is itself the gap between a static and a
#: moving equilibrium). Its effect on the objective is tested on walk36 and on a virtual walk.
ELASTIC_LEAD_S = 1.0

METHOD = (
    "member 0: every frame; members 1..N-1: seed + i and a random half of each trial's gait "
    "cycles (the other cycles out of bag)"
)


def member_seeds(n: int, seed: int | None) -> list[int]:
    """Seeds of an ensemble of ``n`` from ``seed`` (``seed + i``), checked."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise ConfigError(f"--ensemble must be a whole number of members, got {n!r}")
    from nmbc.model.subject import MAX_MEMBERS

    if n < 1:
        raise ConfigError(f"--ensemble must be >= 1 member, got {n}")
    if n > MAX_MEMBERS:
        raise ConfigError(f"--ensemble: at most {MAX_MEMBERS} members, got {n}")
    if seed is None:
        raise ConfigError("an ensemble needs a seed (random_state / --seed): members use seed + i")
    if seed < 0 or seed > MAX_SEED:
        raise ConfigError(f"--seed must be in [0, {MAX_SEED}], got {seed}")
    if seed + n - 1 > MAX_SEED:
        raise ConfigError(
            f"--ensemble {n} from --seed {seed} needs seeds {seed}..{seed + n - 1}, past the "
            f"largest seed {MAX_SEED}: at most {MAX_SEED - seed + 1} members from this seed"
        )
    return [int(seed) + i for i in range(int(n))]


def cycle_blocks(trial: Any, dof: str) -> tuple[np.ndarray, str]:
    """Block index of every frame of ``trial``: gait cycles of ``dof``'s leg.

    Returns
    -------
    (blocks, method)
        ``blocks`` ``(n_frames,)`` int, 0..B−1, contiguous and increasing; ``method`` says
        how they were found (``"gait cycles"`` or ``"1 s blocks"``).
    """
    from nmbc.calibration.plots import gait_cycles

    t = np.asarray(trial.time, dtype=float)
    cycles = gait_cycles(t, trial.angles, dof)
    if cycles is not None and cycles[0].size >= 2:
        starts = np.asarray(cycles[0])
        # Frames before the second start belong to block 0; a gap (rejected stride) joins the
        # block before it.
        blocks = np.searchsorted(starts[1:], t, side="right")
        return blocks.astype(np.int64), f"{starts.size} gait cycles"
    log.info(
        "trial '%s' has no gait cycles for %s (no knee angle of that leg, or under two "
        "strides): resampled in %g s blocks",
        getattr(trial, "name", "trial"), dof, FALLBACK_BLOCK_S,
    )  # fmt: skip
    blocks = np.floor((t - t[0]) / FALLBACK_BLOCK_S).astype(np.int64)
    return blocks, f"{int(blocks.max()) + 1} blocks of {FALLBACK_BLOCK_S:g} s"


def _half(n_blocks: int, rng: np.random.Generator) -> np.ndarray:
    """A random half of ``n_blocks`` (rounded up; all of one block)."""
    k = max(1, math.ceil(n_blocks / 2))
    return np.sort(rng.permutation(n_blocks)[:k])


def lead_in_frames(options: Any, rate_hz: float) -> int:
    """Frames simulated before a run of kept cycles so that the fibre state there is the
    whole recording's (module docstring).

    Activations run over whole trials (exact), so only the muscle-tendon state needs a
    lead-in: 1 frame with a stiff tendon and nmbc's fibre velocity (the difference with the
    previous frame, exact); CEINMS-RT's velocity (a spline through the last
    ``options.velocity_frames`` fibre lengths) needs that many frames (exact with a stiff
    tendon); an elastic tendon adds :data:`ELASTIC_LEAD_S` seconds.

    Parameters
    ----------
    options
        The model's :class:`~nmbc.muscle.mtu.MuscleTendonOptions`.
    rate_hz
        Frame rate of the trial, Hz.
    """
    frames = options.velocity_frames
    if options.tendon == "elastic":
        frames += math.ceil(ELASTIC_LEAD_S * float(rate_hz))
    return int(frames)


def kept_segments(keep: np.ndarray, lead: int) -> np.ndarray:
    """``[start, stop)`` frame ranges that simulate the frames of ``keep``: each run of kept
    frames with ``lead`` frames before it (from the trial's start at most), runs whose
    lead-ins would overlap merged. ``(k, 2)`` int64."""
    keep = np.asarray(keep, dtype=bool)
    edges = np.diff(np.concatenate([[0], keep.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    rows: list[list[int]] = []
    for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
        a = max(0, a - lead)
        if rows and a <= rows[-1][1]:
            rows[-1][1] = b
        else:
            rows.append([a, b])
    return np.array(rows, dtype=np.int64).reshape(-1, 2)


def _masked(trial: Any, keep: np.ndarray) -> Any:
    """``trial`` with the inverse-dynamics torque set to NaN where ``keep`` is false."""
    from nmbc.io.trial import Signals

    tq = trial.torques
    values = np.array(tq.values, dtype=float, copy=True)
    values[~keep] = np.nan
    return replace(trial, torques=Signals(tq.names, values, tq.source))


def _adopt_threads(_progress: Any) -> None:
    """Annealing callback of a member: take the cores of workers that fell idle
    (:func:`nmbc.distributed_threads.adopt_threads`; the numbers do not depend on the threads)."""
    from nmbc.distributed import adopt_threads

    adopt_threads()


def _fit_member(
    settings: Any,
    geometry: Any,
    subject: Any,
    trials: list[Any],
    keeps: list[np.ndarray | None],
    dofs: Sequence[str],
) -> dict[str, Any]:
    """One member, on a worker: calibrate, then estimate every full training trial.

    Returns the result, the member's torques on the full trials and where its time went
    (``timing``: wall and CPU seconds of the set-up, the fit, of which the annealing, and the
    estimates; the numba threads it ended on)."""
    from nmbc.calibration.calibrator import Calibrator
    from nmbc.distributed import adopt_threads
    from nmbc.model.emgdriven import EmgDrivenModel

    w0, c0 = time.perf_counter(), time.thread_time()
    fitted = [t if k is None else _masked(t, k) for t, k in zip(trials, keeps, strict=True)]
    calibrator = Calibrator(settings, geometry=geometry, callback=_adopt_threads)
    segments = None
    if any(k is not None for k in keeps):
        options = calibrator.model_subject(subject).options()
        segments = [
            None if k is None
            else kept_segments(k, lead_in_frames(options, 1.0 / float(np.median(np.diff(t.time)))))
            for t, k in zip(trials, keeps, strict=True)
        ]  # fmt: skip
    w1, c1 = time.perf_counter(), time.thread_time()
    result = calibrator.fit(subject, fitted, segments)
    w2, c2 = time.perf_counter(), time.thread_time()
    model = EmgDrivenModel(result.subject, geometry=geometry)
    torques = []
    for t in trials:
        est = model.estimate(t)
        torques.append(np.column_stack([est.torques[d] for d in dofs]))
    w3, c3 = time.perf_counter(), time.thread_time()
    timing = {
        "setup_s": w1 - w0, "setup_cpu_s": c1 - c0,
        "fit_s": w2 - w1, "fit_cpu_s": c2 - c1, "anneal_s": result.anneal_time_s,
        "estimate_s": w3 - w2, "estimate_cpu_s": c3 - c2,
        "evaluations": result.n_evaluations, "threads": adopt_threads(),
    }  # fmt: skip
    return {"result": result, "torques": torques, "timing": timing}


@dataclass(frozen=True)
class EnsembleResult:
    """What :func:`fit_ensemble` returns.

    Attributes
    ----------
    subject
        The ensemble subject (member 0's values in ``[muscles]``; all in ``[ensemble]``).
    members
        Each member's :class:`~nmbc.calibration.calibrator.CalibrationResult`.
    seeds
        Each member's annealing seed.
    kept_blocks
        Per member and trial: the blocks it was fitted on (``None``: every frame).
    blocks
        Per trial: how its blocks were found and how many.
    dofs
        The fitted DOFs.
    retried
        Members whose worker died while running them (they ran again elsewhere).
    wall_time_s
        Whole ensemble, s.
    cluster
        Where it ran (:meth:`nmbc.distributed.ClusterInfo.describe`).
    member_seconds
        Each member's run time on its worker, s.
    member_timing
        Each member's time split on its worker (``_fit_member``: set-up, fit, annealing,
        estimates, wall and CPU s; the numba threads it ended on).
    coverage_training
        Per DOF: the band's coverage of the training residuals it was built from (check).
    """

    subject: Any
    members: tuple[Any, ...]
    seeds: tuple[int, ...]
    kept_blocks: tuple[tuple[list[int] | None, ...], ...]
    blocks: tuple[dict[str, Any], ...]
    dofs: tuple[str, ...]
    retried: tuple[int, ...]
    wall_time_s: float
    cluster: str
    member_seconds: tuple[float, ...] = ()
    residual_source: str = ""
    member_timing: tuple[dict[str, Any], ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_members(self) -> int:
        """Members."""
        return len(self.members)

    def summary(self) -> dict[str, Any]:
        """JSON-ready (what ``nmbc calibrate --ensemble N --json`` prints)."""
        return {
            "members": self.n_members,
            "seeds": list(self.seeds),
            "method": METHOD,
            "blocks": list(self.blocks),
            "retried_members": list(self.retried),
            "retried_note": (
                f"member(s) {', '.join(map(str, self.retried))} ran again after their worker died"
                if self.retried
                else ""
            ),
            "wall_time_s": self.wall_time_s,
            "member_seconds": list(self.member_seconds),
            "member_timing": [dict(t) for t in self.member_timing],
            "cluster": self.cluster,
            "residual_source": self.residual_source,
            "objectives": [m.objective for m in self.members],
            "member_fits": [
                [
                    {
                        "trial": f.trial,
                        "dof": f.dof,
                        "r2": f.r2,
                        "rmse_nm": f.rmse_nm,
                        "counted": f.n_counted,
                    }
                    for f in m.fits_after
                ]
                for m in self.members
            ],
            "parameters": _spread(self.members),
            "member0": self.members[0].summary(),
        }


def _spread(members: Sequence[Any]) -> list[dict[str, Any]]:
    """Per calibrated coordinate: every member's value, and their spread."""
    rows = []
    for k, c in enumerate(members[0].coordinates):
        vals = [m.coordinates[k]["after"] for m in members]
        rows.append({
            "label": c["label"], "lower": c["lower"], "upper": c["upper"], "values": vals,
            "min": min(vals), "max": max(vals),
            "at_bound": [bool(m.coordinates[k]["at_bound"]) for m in members],
        })  # fmt: skip
    return rows


def fit_ensemble(
    calibrator: Any,
    subject: Any,
    trials: Sequence[Any],
    n: int,
    client: Any = None,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    connect_timeout: float | None = None,
    numba_threads: int | None = None,
    on_member: Callable[[int, Any], None] | None = None,
) -> EnsembleResult:
    """Run the ensemble of ``calibrator``'s settings (module docstring).

    Parameters
    ----------
    calibrator
        A :class:`~nmbc.calibration.calibrator.Calibrator` (its settings, geometry; its callback
        is not used: members run on workers).
    subject
        The starting subject (path or :class:`~nmbc.model.subject.Subject`; an ensemble subject
        starts from its member 0).
    trials
        Training trials (``Trial`` objects, folders, ``PATH@START:END``); each needs inverse
        dynamics.
    n
        Members (>= 1).
    client
        A :class:`distributed.Client`; ``None``: :func:`nmbc.distributed.dask_client` with
        ``scheduler``, ``workers`` and ``connect_timeout``.
    numba_threads
        Numba threads per member (default: cores ÷ workers on a local cluster, else 1).
    on_member
        Called as each member finishes with its index and
        :class:`~nmbc.distributed.TaskOutcome` (progress).

    Raises
    ------
    ConfigError
        ``n`` < 1 or too many for the seed, a trial without inverse dynamics, an unreachable
        scheduler; a member's own error (named) if it failed.
    """
    from nmbc import distributed as dd
    from nmbc.calibration.calibrator import CalibrationSettings, _trials
    from nmbc.model.band import fit_residual
    from nmbc.model.subject import Subject, ensemble_subject, load_subject

    t0 = time.perf_counter()
    s = calibrator.settings or CalibrationSettings()
    seeds = member_seeds(n, s.random_state)
    s.annealing.validate()
    full = subject if isinstance(subject, Subject) else load_subject(subject)
    if full.ensemble is not None:
        full = full.member(0)
    loaded = _trials(trials)
    for t in loaded:
        if t.torques is None:
            raise ConfigError(f"trial '{t.name}' has no inverse-dynamics torques to calibrate on")
    # The fitted DOFs, as the calibrator will pick them: the blocks follow the first one's leg.
    dofs = list(s.dofs) if s.dofs is not None else [
        d for d in full.dof_names if any(t.torques is not None and d in t.torques for t in loaded)
    ]  # fmt: skip
    if not dofs:
        raise ConfigError(
            "no trial has inverse-dynamics torque for the subject's DOFs "
            f"({', '.join(full.dof_names)})"
        )
    for d in dofs:
        for t in loaded:
            if d not in t.torques:
                raise ConfigError(f"trial '{t.name}' has no inverse-dynamics torque for DOF '{d}'")
    drawn: dict[str, Any] = {}

    def resample() -> None:
        # The members' halves of the gait cycles. The first gait segmentation in a process
        # imports scipy.signal (0.5–1.5 s here): it runs in a thread while the cluster starts
        # and member 0 (which needs none) is submitted.
        blocks, block_info = [], []
        for t in loaded:
            b, how = cycle_blocks(t, dofs[0])
            blocks.append(b)
            block_info.append({"trial": t.name, "blocks": int(b.max()) + 1, "method": how})
        keeps: list[list[np.ndarray | None]] = [[None] * len(loaded)]
        kept_blocks: list[tuple[list[int] | None, ...]] = [tuple([None] * len(loaded))]
        for seed in seeds[1:]:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
            ks, kb = [], []
            for b in blocks:
                chosen = _half(int(b.max()) + 1, rng)
                ks.append(np.isin(b, chosen))
                kb.append([int(c) for c in chosen])
            keeps.append(ks)
            kept_blocks.append(tuple(kb))
        drawn.update(block_info=block_info, keeps=keeps, kept_blocks=kept_blocks)

    def run(c: Any, threads: int, cores: int | None) -> list[Any]:
        # What every member reads (the trials, the subject, the geometry) goes to every
        # worker once, instead of inside every task (broadcast: on one worker only, the
        # scheduler would keep the tasks where the data are). Member 0 (every frame: the
        # longest) starts first, before the others are drawn.
        shared = c.scatter([loaded, full, calibrator.geometry], broadcast=True, hash=False)

        def task(i: int, keep: list[np.ndarray | None]) -> Any:
            st = replace(s, random_state=seeds[i])
            args = (st, shared[2], shared[1], shared[0], keep, dofs)
            return dd.Task(f"member {i}", _fit_member, args, priority=1 if i == 0 else 0)

        def others() -> list[Any]:
            drawing.join()
            if "error" in drawn:
                raise drawn["error"]
            return [task(i, drawn["keeps"][i]) for i in range(1, n)]

        try:
            return dd.run_tasks(c, [task(0, [None] * len(loaded))], numba_threads=threads,
                                on_done=on_member, shared_cores=cores, more=others)  # fmt: skip
        finally:
            for f in shared:
                f.release()

    def draw() -> None:
        try:
            resample()
        except BaseException as exc:  # raised where the members are submitted
            drawn["error"] = exc

    # Drawn beside the cluster's start (a new local cluster) or member 0's submission.
    drawing = threading.Thread(target=draw, name="nmbc-ensemble-resample", daemon=True)
    drawing.start()
    t_tasks = time.perf_counter()
    if client is not None:
        threads = numba_threads or 1
        outcomes = run(client, threads, dd.local_cores(client))
        where = f"{_describe_client(client)}, {threads} numba thread(s) per task"
    else:
        kw = {} if connect_timeout is None else {"connect_timeout": connect_timeout}
        with dd.dask_client(scheduler, workers, numba_threads=numba_threads, **kw) as (c, info):
            outcomes = run(c, info.numba_threads, info.shared_cores)
            where = info.describe()
    t_done = time.perf_counter()
    dd.raise_failed(outcomes, "ensemble")
    keeps, kept_blocks, block_info = drawn["keeps"], drawn["kept_blocks"], drawn["block_info"]
    results = [o.value["result"] for o in outcomes]
    member_torques = [o.value["torques"] for o in outcomes]  # [member][trial] (n, d)
    # The band's model-error component: out-of-bag residuals of members 1..N-1 (in-sample
    # residuals of member 0 for an ensemble of one), binned by the ensemble-mean torque.
    residual = {}
    source = "out-of-bag" if n > 1 else "in-sample"
    for j, d in enumerate(dofs):
        xs, rs = [], []
        for k, t in enumerate(loaded):
            ref = np.asarray(t.torques[d], dtype=float)
            mean = np.mean([mt[k][:, j] for mt in member_torques], axis=0)
            for i in range(n):
                if n > 1 and i == 0:
                    continue
                sel = np.ones(ref.size, dtype=bool) if n == 1 else ~keeps[i][k]
                xs.append(mean[sel])
                rs.append(ref[sel] - member_torques[i][k][sel, j])
        residual[d] = fit_residual(np.concatenate(xs), np.concatenate(rs), source=source)
    info = {
        "trials": [t.name for t in loaded],
        "dofs": dofs,
        "blocks": block_info,
        "kept_blocks": [[kb for kb in m] for m in kept_blocks[1:]] if n > 1 else [],
        "objectives": [float(r.objective) for r in results],
    }
    ens = ensemble_subject(
        [r.subject for r in results], seeds=seeds, method=METHOD, residual=residual,
        info=_toml_safe(info),
    )  # fmt: skip
    return EnsembleResult(
        subject=ens,
        members=tuple(results),
        seeds=tuple(seeds),
        kept_blocks=tuple(kept_blocks),
        blocks=tuple(block_info),
        dofs=tuple(dofs),
        retried=tuple(i for i, o in enumerate(outcomes) if o.retried),
        wall_time_s=time.perf_counter() - t0,
        cluster=where,
        member_seconds=tuple(o.seconds for o in outcomes),
        residual_source=source,
        member_timing=tuple(o.value.get("timing", {}) for o in outcomes),
        extra={
            "workers": [o.worker for o in outcomes],
            # Client side: resampling before the tasks, the band's residuals and the subject
            # after; the tasks (a cluster's start included when this made it), s.
            "client_before_s": t_tasks - t0,
            "tasks_s": t_done - t_tasks,
            "client_after_s": time.perf_counter() - t_done,
        },
    )


def _describe_client(client: Any) -> str:
    try:
        n = len(client.nthreads())
    except Exception:  # pragma: no cover - a client without workers info
        n = 0
    return f"client of {getattr(client.scheduler, 'address', 'a scheduler')}, {n} worker(s)"


def _toml_safe(obj: Any) -> Any:
    """Drop ``None`` (TOML has no null) and turn tuples into lists, recursively."""
    if isinstance(obj, dict):
        return {str(k): _toml_safe(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list | tuple):
        return [_toml_safe(v) for v in obj if v is not None]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
