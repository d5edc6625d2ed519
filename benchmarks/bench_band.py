"""Coverage and width of the ensemble band on windows the calibration never saw (issue 20).

Target: a 90 % band from an ensemble calibrated on the first 40 s of walk36 and walk45 covers
between 0.80 and 0.97 of the inverse-dynamics frames of the last 20 s of each trial (held out);
also reported for ensembles calibrated on one speed only and tested on the other speed, where
the band should widen (median width printed for every case).

Case: the right ankle of CEINMS-RT's uncalibrated subject of this person with nmbc's curves
(``bench_calibration.starting_subject``), ``nmbc`` preset, seeds 0..N-1, half of the gait cycles
per member, on a 2-worker Dask LocalCluster. Every frame of the test window is counted (no
spike or heel-strike rule: the band must hold where the torque is hard too).

Run ``python benchmarks/bench_band.py [--members 8] [--budget N] [--tendon T] [--no-cross]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--budget", type=int, default=None, help="max evaluations per member")
    ap.add_argument("--tendon", choices=("elastic", "stiff"), default="elastic")
    ap.add_argument("--no-cross", action="store_true", help="only the both-speeds ensemble")
    args = ap.parse_args()
    if not LOW.exists():
        print(f"shared data not found at {LOW}: nothing to benchmark")
        return 0
    import numpy as np

    from nmbc.calibration import CalibrationSettings, Calibrator
    from nmbc.distributed import dask_client
    from nmbc.io.trial import load_trial
    from nmbc.model.band import band_scores, estimate_band

    settings = CalibrationSettings(dofs=[DOF], random_state=0)
    if args.budget is not None:
        settings = replace(
            settings, annealing=replace(settings.annealing, max_evaluations=args.budget)
        )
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
