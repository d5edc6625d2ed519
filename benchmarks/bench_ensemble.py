"""Calibration ensembles on Dask (issue 20): wall time of an ensemble of 8 against one
calibration, in one run, and the same 8 on one worker.

Target: an ensemble of 8 on a 2-worker LocalCluster in ≤ 4.5 × the wall time of one
calibration (``nmbc calibrate`` as it runs by default, two numba threads), and the same seeds on
a 1-worker cluster give identical parameters.

Case: the right ankle (tibialis anterior, soleus, gastrocnemii) of CEINMS-RT's uncalibrated
subject of this person with nmbc's curves, ``nmbc`` preset, walk36@0:40 + walk45@0:40, seed 0
(members 0..7). The JIT is warmed up in this process and on every worker first (reported apart).
Also printed: one calibration with one numba thread (what each member gets), CPU times, and the
load average before and after (the machine is shared).

Run ``python benchmarks/bench_ensemble.py [--budget N] [--tendon T] [--members 8]
[--no-one-worker]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_calibration import LOW, load, starting_subject  # noqa: E402

TRAIN = ("walk36@0:40", "walk45@0:40")


def _cpu() -> float:
    """CPU seconds of this process and its finished children."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def _warm(budget: int) -> str:
    """Compile (or load) the calibration and model kernels in the calling process."""
    import tempfile

    from nmbc.calibration import CalibrationSettings, Calibrator
    from nmbc.calibration.calibrator import with_budget
    from nmbc.io.trial import load_trial
    from nmbc.model.emgdriven import EmgDrivenModel

    with tempfile.TemporaryDirectory() as tmp:
        s = starting_subject(Path(tmp), "elastic")
        trials = [load_trial(f"{LOW}/walk36@0:3")]
        for tendon in ("elastic", "stiff"):
            raw = s.data.model_dump(exclude_none=True)
            raw["model"]["tendon"] = tendon
            from nmbc.model.subject import Subject

            sub = Subject.from_dict(raw, s.path)
            st = with_budget(CalibrationSettings(dofs=["ankle_angle_r"]), budget)
            res = Calibrator(st).fit(sub, trials)
            # The estimate's kernels too (a member estimates its full trials at its end).
            EmgDrivenModel(res.subject).estimate(trials[0])
    return f"warm (pid {os.getpid()})"


def _profile(ens, wall: float) -> None:
    """Where the members' time went, per member and per worker."""
    print("  member  worker  task s  set-up s  fit s (CPU)  anneal s  estimates s  threads")
    busy: dict[str, float] = {}
    for i, t in enumerate(ens.member_timing):
        o_sec = ens.member_seconds[i]
        w = ens.extra.get("workers", [None] * ens.n_members)[i] or "?"
        busy[w] = busy.get(w, 0.0) + o_sec
        print(f"  {i:6d}  {w[-5:]:>6}  {o_sec:6.2f}  {t['setup_s']:8.3f}  {t['fit_s']:5.2f} "
              f"({t['fit_cpu_s']:4.2f})  {t['anneal_s']:8.2f}  {t['estimate_s']:11.3f}  "
              f"{t['threads']:7d}")  # fmt: skip
    for w, b in busy.items():
        print(f"  worker …{w[-5:]}: busy {b:.2f} s of {wall:.2f} s wall (idle {wall - b:.2f} s)")
    x = ens.extra
    print(f"  client: {x['client_before_s']:.2f} s before the tasks (resampling), "
          f"{x['tasks_s']:.2f} s tasks, {x['client_after_s']:.2f} s after (band residuals, "
          f"subject)")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=None, help="max evaluations per calibration")
    ap.add_argument("--tendon", choices=("elastic", "stiff"), default="elastic")
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--no-one-worker", action="store_true", help="skip the 1-worker rerun")
    args = ap.parse_args()
    if not LOW.exists():
        print(f"shared data not found at {LOW}: nothing to benchmark")
        return 0
    import numba

    from nmbc.calibration import CalibrationSettings, Calibrator
    from nmbc.calibration.calibrator import with_budget
    from nmbc.distributed import dask_client
    from nmbc.io.trial import load_trial

    settings = CalibrationSettings(dofs=["ankle_angle_r"], random_state=0)
    if args.budget is not None:
        settings = with_budget(settings, args.budget)
    trials = [load_trial(f"{LOW}/{t}") for t in TRAIN]
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        start = starting_subject(Path(tmp), args.tendon)
        print(f"ensemble benchmark: {args.members} members, {args.tendon} tendon, "
              f"{settings.annealing.max_evaluations} evaluations each, {' + '.join(TRAIN)}; "
              f"{os.cpu_count()} cores; {load()}")  # fmt: skip
        t = time.perf_counter()
        _warm(30)
        print(f"  JIT warm-up here: {time.perf_counter() - t:.1f} s")
        from nmbc.calibration.ensemble import cycle_blocks

        t = time.perf_counter()
        cycle_blocks(trials[0], "ankle_angle_r")
        print(f"  first gait segmentation here (imports scipy.signal; like the JIT, once per "
              f"process; `nmbc calibrate --ensemble` does it while its cluster starts): "
              f"{time.perf_counter() - t:.2f} s")  # fmt: skip

        cores = os.cpu_count() or 1
        numba.set_num_threads(cores)
        t, c = time.perf_counter(), _cpu()
        one = Calibrator(settings).fit(start, trials)
        t_one, c_one = time.perf_counter() - t, _cpu() - c
        print(f"  one calibration, {cores} numba threads: {t_one:.1f} s wall, {c_one:.1f} s CPU "
              f"(objective {one.objective:.4g}); {load()}")  # fmt: skip

        with dask_client(workers=2) as (client, info):
            t = time.perf_counter()
            client.run(_warm, 30)
            print(
                f"  {info.describe()}: JIT warm-up on the workers {time.perf_counter() - t:.1f} s"
            )
            w0 = sum(client.run(_cpu).values())
            t = time.perf_counter()
            ens = Calibrator(settings).fit_ensemble(start, trials, n=args.members, client=client,
                                                    numba_threads=info.numba_threads)  # fmt: skip
            t_ens = time.perf_counter() - t
            c_ens = sum(client.run(_cpu).values()) - w0
        _profile(ens, t_ens)
        lo, hi = min(ens.member_seconds), max(ens.member_seconds)
        print(f"  ensemble of {args.members} on 2 workers: {t_ens:.1f} s wall, {c_ens:.1f} s "
              f"CPU on the workers; members {lo:.1f}–{hi:.1f} s each; retried: "
              f"{list(ens.retried) or 'none'}; {load()}")  # fmt: skip
        print(f"  → ensemble / one calibration: {t_ens / t_one:.2f}× wall (target ≤ 4.5), "
              f"{c_ens / c_one:.2f}× CPU")  # fmt: skip
        numba.set_num_threads(1)
        t, c = time.perf_counter(), _cpu()
        Calibrator(settings).fit(start, trials)
        t_one1, c_one1 = time.perf_counter() - t, _cpu() - c
        numba.set_num_threads(cores)
        print(
            f"  one calibration, 1 numba thread (as each member): {t_one1:.1f} s wall, "
            f"{c_one1:.1f} s CPU → ensemble / that: {t_ens / t_one1:.2f}× wall; {load()}"
        )
        if ens.members[0].params_after != one.params_after:
            print("  !! member 0 differs from the single calibration with the same seed")
        else:
            print("  member 0 = the single calibration (seed 0): identical parameters")
        if not args.no_one_worker:
            with dask_client(workers=1) as (client, info):
                client.run(_warm, 30)
                t = time.perf_counter()
                ens1 = Calibrator(settings).fit_ensemble(start, trials, n=args.members,
                                                         client=client)  # fmt: skip
                t1 = time.perf_counter() - t
            same = all(a.params_after == b.params_after
                       for a, b in zip(ens.members, ens1.members, strict=True))  # fmt: skip
            print(
                f"  same {args.members} on 1 worker: {t1:.1f} s wall; parameters "
                f"{'identical' if same else 'DIFFERENT'} to the 2-worker run; {load()}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
