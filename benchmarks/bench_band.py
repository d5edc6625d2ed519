"""Coverage and width of the ensemble band on windows the calibration never saw (issue 20).

Target: a 90 % band from an ensemble calibrated on the first 40 s of walk36 and walk45 covers
between 0.80 and 0.97 of the inverse-dynamics frames of the last 20 s of each trial (held out);
also reported for ensembles calibrated on one speed only and tested on the other speed, where
the band should widen (median width printed for every case).

Case: the right ankle of CEINMS-RT's uncalibrated subject of this person with nmbc's curves
(``bench_calibration.starting_subject``), ``nmbc`` preset, seeds 0..N-1, half of the gait cycles
per member, on a 2-worker Dask LocalCluster. Every frame of the test window is counted (no
spike or heel-strike rule: the band must hold where the torque is hard too).

Also (first, needs no shared data): the streaming step of an 8-member ensemble of the 14-MTU
generic subject (``nmbc.model.band_stepper.EnsembleStepper.step``: every member and the band in
one compiled call), p50/p99 per frame; target p99 ≤ 100 µs. Then the same frames member by
member from Python (``step_each``, the path before the compiled call), for comparison.

Run ``python benchmarks/bench_band.py [--members 8] [--budget N] [--tendon T] [--no-cross]
[--stepper-only]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_calibration import LOW, load, starting_subject  # noqa: E402

DOF = "ankle_angle_r"
HELD_OUT = {"walk36": "walk36@40:", "walk45": "walk45@40:"}
CASES = {
    "both speeds @0:40": ("walk36@0:40", "walk45@0:40"),
    "walk36@0:40 only": ("walk36@0:40",),
    "walk45@0:40 only": ("walk45@0:40",),
}


def bench_stepper(n_members: int = 8, frames: int = 3000) -> None:
    """p50/p99 of one ensemble frame (all members and the band), after a warm-up."""
    import numpy as np

    from nmbc.model.band import fit_residual
    from nmbc.model.band_stepper import EnsembleStepper
    from nmbc.model.subject import Subject, ensemble_subject
    from nmbc.virtual.person import generic_subject

    g = generic_subject()
    members = []
    for i in range(n_members):
        raw = g.data.model_dump(exclude_none=True)
        for m in raw["muscles"].values():
            m["strength"] = 0.8 + 0.05 * i
        members.append(Subject.from_dict(raw, g.path))
    rng = np.random.default_rng(0)
    pred = rng.uniform(-80, 10, 2000)
    res = {d: fit_residual(pred, rng.normal(0, 5, 2000)) for d in g.data.dofs}
    ens = ensemble_subject(members, seeds=list(range(n_members)), residual=res)
    n_mtu = len(generic_subject().muscle_names)
    for path in ("step", "step_each"):  # the one compiled call, then member by member (before)
        st = EnsembleStepper(ens, min_dt=0.01)
        step = getattr(st, path)
        n_c, n_ch = len(st.coordinate_names), len(st.channel_names)
        t = np.arange(frames) / 100.0
        ph = 2 * np.pi * t / 1.1
        q = np.radians(5 + 12 * np.sin(ph))[:, None] * np.ones(n_c)
        env = (0.05 + 0.4 * np.clip(np.sin(ph), 0, None) ** 2)[:, None] * np.ones(n_ch)
        for i in range(200):
            step(env[i], q[i], 0.01)
        times = np.empty(frames - 200)
        for k, i in enumerate(range(200, frames)):
            t0 = time.perf_counter()
            step(env[i], q[i], 0.01)
            times[k] = time.perf_counter() - t0
        p50, p99 = np.percentile(times, [50, 99]) * 1e6
        what = "one compiled call" if path == "step" else "member by member from Python"
        print(
            f"streaming ensemble step ({what}, EnsembleStepper.{path}): {n_members} members x "
            f"{n_mtu} MTUs, {len(st.dof_names)} DOFs, {st.steppers[0].model.options.tendon} "
            f"tendon: p50 {p50:.1f} us, p99 {p99:.1f} us per frame (target p99 <= 100 us); "
            f"{load()}"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--budget", type=int, default=None, help="max evaluations per member")
    ap.add_argument("--tendon", choices=("elastic", "stiff"), default="elastic")
    ap.add_argument("--no-cross", action="store_true", help="only the both-speeds ensemble")
    ap.add_argument("--stepper-only", action="store_true", help="only the streaming step")
    args = ap.parse_args()
    bench_stepper(args.members)
    if args.stepper_only:
        return 0
    if not LOW.exists():
        print(f"shared data not found at {LOW}: nothing to benchmark")
        return 0
    import numpy as np

    from nmbc.calibration import CalibrationSettings, Calibrator
    from nmbc.calibration.calibrator import with_budget
    from nmbc.distributed import dask_client
    from nmbc.io.trial import load_trial
    from nmbc.model.band import band_scores, estimate_band

    settings = CalibrationSettings(dofs=[DOF], random_state=0)
    if args.budget is not None:
        settings = with_budget(settings, args.budget)
    tests = {name: load_trial(f"{LOW}/{spec}") for name, spec in HELD_OUT.items()}
    cases = dict(list(CASES.items())[:1]) if args.no_cross else CASES
    print(f"band benchmark: {args.members} members, {args.tendon} tendon, "
          f"{settings.annealing.max_evaluations} evaluations each; held out: "
          f"{', '.join(HELD_OUT.values())}; {load()}")  # fmt: skip
    print(f"  {'calibrated on':20s} {'tested on':12s} {'coverage':>9s} {'width N·m':>10s} "
          f"{'R² mean':>8s} {'frames':>7s}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp, dask_client(workers=2) as (client, info):
        start = starting_subject(Path(tmp), args.tendon)
        for case, specs in cases.items():
            trials = [load_trial(f"{LOW}/{s}") for s in specs]
            t = time.perf_counter()
            ens = Calibrator(settings).fit_ensemble(start, trials, n=args.members, client=client,
                                                    numba_threads=info.numba_threads)  # fmt: skip
            wall = time.perf_counter() - t
            trained = {s.split("@")[0] for s in specs}
            for name, trial in tests.items():
                _, band = estimate_band(ens.subject, trial)
                ref = {DOF: trial.torques[DOF]}
                sc = band_scores(band, ref)[DOF]
                j = band.dofs.index(DOF)
                r, m = np.asarray(ref[DOF]), band.mean[:, j]
                ok = np.isfinite(r)
                r2 = 1.0 - np.sum((r[ok] - m[ok]) ** 2) / np.sum((r[ok] - r[ok].mean()) ** 2)
                seen = "same speed" if name in trained else "OTHER speed"
                print(f"  {case:20s} {name + ' ' + '(' + seen + ')':26s} "
                      f"{sc['coverage']:9.3f} {sc['band_width_nm']:10.2f} {r2:8.3f} "
                      f"{sc['band_frames']:7d}")  # fmt: skip
            print(f"    ({case}: ensemble wall {wall:.0f} s on {info.describe()}; {load()})")
    print("  target: 0.80 ≤ coverage ≤ 0.97 on each held-out window of the both-speeds case")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
