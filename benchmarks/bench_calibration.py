"""Calibration: wall time and held-out accuracy on the shared walk36/walk45 recordings.

Targets (issue 6): the right-leg ankle model (tibialis anterior, soleus, gastrocnemii; generic
gait2392 geometry, elastic tendon) calibrated on ``walk36@0:40`` and ``walk45@0:40`` together
in ≤ 60 s on this 2-core machine; on ``walk36@40:61`` and ``walk45@40:60`` (frames it never
saw) ankle R² ≥ 0.85 and RMSE ≤ 12 N·m each, better than CEINMS-RT's own calibrated subject of
this person on the same frames. Also printed: calibrated on walk36 only, tested on walk45.

The starting subject is CEINMS-RT's *uncalibrated* subject of this person
(``subjectUncalibrated_ceinms.xml``) imported with nmbc's curves and an elastic tendon; MVC
peaks 1.0 (the shipped envelopes are already normalised); shape factors start at -1 (the file's
+0.1 is outside calibration's range). The JIT is warmed up on a short window first (compile
time is reported apart). The machine is shared by other jobs: the load average is printed with
each figure.

Run ``python benchmarks/bench_calibration.py [--budget N] [--seed S] [--quick]
[--tendon elastic|stiff]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
SHARED = Path(os.environ.get("NMBC_SHARED", ROOT.parent / "shared")).resolve()
LOW = SHARED / "data" / "ceinmsrt-lowerlimb"
GEOMETRY = ROOT / "src" / "nmbc" / "data" / "geometry" / "gait2392_ceinms11_r.json"
TEST = ("walk36@40:61", "walk45@40:60")


def load() -> str:
    return "load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())


def starting_subject(folder: Path, tendon: str = "elastic"):
    from nmbc.model.ceinms import import_ceinms_subject
    from nmbc.model.subject import Subject

    out = folder / "uncalibrated.toml"
    s = import_ceinms_subject(
        LOW / "model" / "subjectUncalibrated_ceinms.xml", GEOMETRY, out, tendon=tendon,
        mode="nmbc",
    )  # fmt: skip
    raw = s.data.model_dump(exclude_none=True)
    for m in raw["muscles"].values():
        m["shape_factor"] = -1.0
    return Subject.from_dict(raw, out)


def ceinms_subject(folder: Path):
    from nmbc.model.ceinms import import_ceinms_subject

    return import_ceinms_subject(
        LOW / "model" / "subjectCalibrated_ceinms.xml", GEOMETRY, folder / "ceinms.toml"
    )


def evaluate(subject, specs) -> list[tuple[str, float, float, float, float]]:
    """(trial, R² all frames, RMSE all, R² rules applied, RMSE rules applied) per trial."""
    from nmbc.calibration import HeelStrikeRule
    from nmbc.io.trial import load_trial
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.metrics import detect_spikes, r_squared, rmse

    model = EmgDrivenModel(subject)
    rule = HeelStrikeRule()
    rows = []
    for spec in specs:
        tr = load_trial(f"{LOW}/{spec}")
        est = model.estimate(tr).torques["ankle_angle_r"]
        ref = tr.torques["ankle_angle_r"]
        drop = rule.trial_mask(tr, ["ankle_angle_r"])[:, 0] | detect_spikes(ref, tr.rate)
        keep = ~drop
        rows.append(
            (spec, r_squared(est, ref), rmse(est, ref), r_squared(est[keep], ref[keep]),
             rmse(est[keep], ref[keep]))
        )  # fmt: skip
    return rows


def show(label: str, rows) -> None:
    for spec, r2, e, r2k, ek in rows:
        print(f"  {label:<28} {spec:<14} R² {r2:6.3f}  RMSE {e:5.1f} N·m   "
              f"(heel-strike/spike frames out: R² {r2k:6.3f}  RMSE {ek:5.1f})")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=None, help="max evaluations")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="skip the walk36-only calibration")
    ap.add_argument("--tendon", choices=("elastic", "stiff"), default="elastic")
    args = ap.parse_args()
    if not LOW.exists():
        print(f"shared data not found at {LOW}: nothing to benchmark")
        return 0

    from nmbc.calibration import CalibrationSettings, Calibrator
    from nmbc.calibration.calibrator import with_budget

    settings = CalibrationSettings(dofs=["ankle_angle_r"], random_state=args.seed)
    if args.budget is not None:
        settings = with_budget(settings, args.budget)
    with tempfile.TemporaryDirectory() as tmp:
        start = starting_subject(Path(tmp), args.tendon)
        t0 = time.perf_counter()
        warm = with_budget(settings, 50)
        Calibrator(warm).fit(start, [f"{LOW / 'walk36'}@0:1"])
        print(f"JIT warm-up (compile or load from cache): {time.perf_counter() - t0:.1f} s; "
              f"{load()}")  # fmt: skip

        train = [f"{LOW / 'walk36'}@0:40", f"{LOW / 'walk45'}@0:40"]
        res = Calibrator(settings).fit(start, train)
        print(
            f"calibrate walk36@0:40 + walk45@0:40 (right ankle, 4 MTUs, {args.tendon} tendon, "
            f"{len(res.coordinates)} parameters): {res.wall_time_s:.1f} s wall "
            f"(annealing {res.anneal_time_s:.1f} s), {res.n_evaluations} evaluations "
            f"({res.n_evaluations / res.anneal_time_s:.0f}/s), "
            f"{'converged' if res.converged else 'evaluation cap'}; target ≤ 60 s; {load()}"
        )
        at_bound = [c["label"] for c in res.coordinates if c["at_bound"]]
        print(f"  objective {res.objective_initial:.1f} → {res.objective:.2f} N·m²; at a bound: "
              f"{', '.join(at_bound) or 'none'}")  # fmt: skip
        show("nmbc (walk36+walk45)", evaluate(res.subject, TEST))
        show("CEINMS-RT calibrated subject", evaluate(ceinms_subject(Path(tmp)), TEST))
        show("uncalibrated start", evaluate(start, TEST))
        if not args.quick:
            one = Calibrator(settings).fit(start, [f"{LOW / 'walk36'}@0:40"])
            print(f"calibrate walk36@0:40 only: {one.wall_time_s:.1f} s; {load()}")
            show("nmbc (walk36 only)", evaluate(one.subject, ("walk45", "walk36@40:61")))
            show("CEINMS-RT calibrated subject", evaluate(ceinms_subject(Path(tmp)), ("walk45",)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
