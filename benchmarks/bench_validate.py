"""Cross-condition validation (issue 16): wall time of ``nmbc validate`` and what transfers.

Target: ``nmbc validate`` of one split of two 40 s trials in ≤ 90 s on this 2-core machine,
right ankle (tibialis anterior, soleus, gastrocnemii), elastic tendon, default budget. Timed
both ways of reading it: (a) calibrated on ``walk36@0:40``, tested on ``walk45@0:40``; (b)
calibrated on ``walk36@0:40`` and ``walk45@0:40``, tested on ``walk36@40:61`` and
``walk45@40:60`` (twice the calibration work).
Also printed, with the ``nmbc`` preset (EMG floor subtracted) and with the settings before
issue 16 (no floor): the leave-one-out of the whole trials walk36 and walk45 (calibrated on one
speed, tested on the other; targets R² ≥ 0.75 and RMSE ≤ 14 N·m) and the held-out 20 s of the
split above (target R² ≥ 0.93), with the stance fibre speeds and the parameters at a bound.

The starting subject is CEINMS-RT's uncalibrated subject of this person with nmbc's curves
(``bench_calibration.starting_subject``); CEINMS-RT's calibrated subject is the reference. The
JIT is warmed up first (reported apart). The machine is shared: the load average is printed.

Run ``python benchmarks/bench_validate.py [--quick] [--budget N] [--seed S] [--tendon T]``.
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

from bench_calibration import LOW, ceinms_subject, load, starting_subject  # noqa: E402

SPLIT_TRAIN = ("walk36@0:40", "walk45@0:40")
SPLIT_TEST = ("walk36@40:61", "walk45@40:60")


def show(label: str, split) -> None:
    """One line per test trial: R², RMSE, peak lag, uncalibrated and reference R²."""
    cal = split.calibration
    bound = [c["label"] for c in cal.coordinates if c["at_bound"]]
    vmax = [c["after"] for c in cal.coordinates if c["label"] == "max_contraction_velocity"]
    print(f"  {label}: trained on {' + '.join(split.train)} in {cal.wall_time_s:.1f} s "
          f"({cal.n_evaluations} evaluations); v_max {vmax[0] if vmax else float('nan'):.1f} "
          f"L_opt/s; at a bound: {', '.join(bound) or 'none'}")  # fmt: skip
    for r in split.rows():
        ref = r["r2_reference"]
        print(f"    {r['trial']:<14} R² {r['r2']:6.3f}  RMSE {r['rmse_nm']:5.1f} N·m  peak lag "
              f"{r['peak_lag_ms']:5.0f} ms  peak {r['peak_nm']:6.1f} (ID {r['peak_id_nm']:6.1f})"
              f"  uncalibrated R² {r['r2_uncalibrated']:6.3f}  reference R² "
              f"{float('nan') if ref is None else ref:6.3f}")  # fmt: skip
    for trial, per in split.fiber_velocities.items():
        text = ", ".join(f"{m} {v['median']:.2f}/{v['p95']:.2f}" for m, v in per.items())
        print(f"    stance fibre speed on {trial} (median/p95 L_opt/s): {text}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the timed split")
    ap.add_argument("--budget", type=int, default=None, help="max evaluations")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tendon", choices=("elastic", "stiff"), default="elastic")
    args = ap.parse_args()
    if not LOW.exists():
        print(f"shared data not found at {LOW}: nothing to benchmark")
        return 0
    from nmbc.calibration import CalibrationSettings
    from nmbc.calibration.calibrator import with_budget
    from nmbc.calibration.validation import Validator

    settings = CalibrationSettings(dofs=["ankle_angle_r"], random_state=args.seed)
    if args.budget is not None:
        settings = with_budget(settings, args.budget)
    old = replace(settings, floor_rise=None)  # the calibration before issue 16
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        start = starting_subject(folder, args.tendon)
        from nmbc.model.subject import load_subject, save_subject

        # The imported subject's geometry path is relative to its file: load it from there.
        ref = load_subject(save_subject(ceinms_subject(folder), folder / "ceinms.toml"))
        t0 = time.perf_counter()
        warm = with_budget(settings, 50)
        Validator(warm, reference=ref).run(start, [f"{LOW / 'walk36'}@0:1"],
                                           [f"{LOW / 'walk45'}@0:1"])  # fmt: skip
        print(f"JIT warm-up (compile or load from cache): {time.perf_counter() - t0:.1f} s; "
              f"{load()}")  # fmt: skip

        t0, c0 = time.perf_counter(), time.process_time()
        one = Validator(settings, reference=ref).run(
            start, [f"{LOW}/walk36@0:40"], [f"{LOW}/walk45@0:40"]
        )
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"(a) nmbc validate, walk36@0:40 → walk45@0:40 ({args.tendon} tendon): {wall:.1f} s "
              f"wall, {cpu:.1f} s CPU (calibration {one.calibration.wall_time_s:.1f} s wall); "
              f"target ≤ 90 s; {load()}")  # fmt: skip
        show("nmbc preset", one)
        train = [f"{LOW}/{s}" for s in SPLIT_TRAIN]
        test = [f"{LOW}/{s}" for s in SPLIT_TEST]
        t0, c0 = time.perf_counter(), time.process_time()
        split = Validator(settings, reference=ref).run(start, train, test)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        # CPU time (both threads) is the load-independent figure: on an idle 2-core machine the
        # wall time is about half of it.
        print(f"(b) nmbc validate, {' + '.join(SPLIT_TRAIN)} → {', '.join(SPLIT_TEST)} ("
              f"{args.tendon} tendon): {wall:.1f} s wall, {cpu:.1f} s CPU (calibration "
              f"{split.calibration.wall_time_s:.1f} s wall); target ≤ 90 s; {load()}")  # fmt: skip
        show("nmbc preset", split)
        if args.quick:
            return 0
        t0 = time.perf_counter()
        before = Validator(old, reference=ref).run(start, train, test)
        print(f"same split, calibration before issue 16 (no EMG floor): "
              f"{time.perf_counter() - t0:.1f} s; {load()}")  # fmt: skip
        show("before issue 16", before)
        whole = [f"{LOW / 'walk36'}", f"{LOW / 'walk45'}"]
        for label, s in (("nmbc preset", settings), ("before issue 16", old)):
            t0 = time.perf_counter()
            report = Validator(s, reference=ref).leave_one_out(start, whole)
            print(f"leave-one-out walk36 / walk45, {label}: {time.perf_counter() - t0:.1f} s; "
                  f"{load()}")  # fmt: skip
            for sp in report.splits:
                show(label, sp)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
