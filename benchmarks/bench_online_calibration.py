"""Online calibration (issue 21): walk36 then walk45 streamed through an OnlineCalibrator in
simulated time, against an offline calibration on the same frames with the same budget.

Target: after 60 s of streamed walking (walk36@0:30, then walk45@0:30), the online subject's
R² on the last 20 s of each trial (never streamed; calibration's spike and heel-strike rules)
is within 0.03 of the offline ``Calibrator.fit`` on the frames of the accepted candidate's fit
window with the same evaluation budget.

The calibrations run on a real Dask LocalCluster (``--workers``, default 1); the stream waits for
each one (a calibration takes no stream time here; live, the person keeps walking meanwhile).
Also printed: the cost of ``push`` per frame and of a bookkeeping ``poll`` in the caller's
process, every candidate's fit window, fit time and held-out R², and the load average (the
machine is shared).

Run ``python benchmarks/bench_online_calibration.py [--budget N] [--workers K] [--tendon T]``.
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
sys.path.insert(0, str(ROOT / "tests" / "calibration"))

from online_stream import names, stream, to_trial_time  # noqa: E402

from bench_calibration import LOW, load, starting_subject  # noqa: E402

DOF = "ankle_angle_r"
STREAMED = ("walk36@0:30", "walk45@0:30")
TEST = ("walk36@40.96:", "walk45@39.03:")  # the last 20 s of each trial


class _Timed:
    """Wraps an OnlineCalibrator and times its push and poll calls."""

    def __init__(self, cal) -> None:
        self.cal = cal
        self.push_s: list[float] = []
        self.poll_s: list[float] = []

    def push(self, *a, **k) -> None:
        t0 = time.perf_counter()
        self.cal.push(*a, **k)
        self.push_s.append(time.perf_counter() - t0)

    def poll(self) -> None:
        t0 = time.perf_counter()
        self.cal.poll()
        self.poll_s.append(time.perf_counter() - t0)

    def busy(self) -> bool:
        return self.cal.busy()

    def wait(self) -> None:
        self.cal.wait()


def _windows(window, trials) -> list[str]:
    k0, a = to_trial_time(window[0], trials)
    k1, b = to_trial_time(window[1], trials)
    out = []
    for k in range(k0, k1 + 1):
        lo = a if k == k0 else 0.0
        hi = b if k == k1 else float(trials[k].time[-1] - trials[k].time[0])
        out.append(f"{LOW / STREAMED[k].split('@')[0]}@{lo:.4f}:{hi + 1e-4:.4f}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=1500, help="evaluations per calibration")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--tendon", choices=("elastic", "stiff"), default="elastic")
    args = ap.parse_args()
    if not LOW.exists():
        print(f"shared data not found at {LOW}: nothing to benchmark")
        return 0
    import numpy as np

    from nmbc.calibration import CalibrationSettings, Calibrator
    from nmbc.calibration.calibrator import with_budget
    from nmbc.calibration.online import OnlineCalibrator, OnlineSettings
    from nmbc.calibration.validation import rule_scores
    from nmbc.io.trial import load_trial
    from nmbc.model.emgdriven import EmgDrivenModel

    base = CalibrationSettings(dofs=[DOF])
    trials = [load_trial(f"{LOW}/{s}") for s in STREAMED]
    print(f"{load()} before")
    with tempfile.TemporaryDirectory() as tmp:
        start = starting_subject(Path(tmp), args.tendon)
        s = OnlineSettings(calibration=base, calibration_budget=args.budget, workers=args.workers)
        t0 = time.perf_counter()
        with OnlineCalibrator(start, settings=s, **names(trials[0])).start() as cal:
            timed = _Timed(cal)
            stream(timed, trials)
            history = list(cal.history_)
            online = cal.subject_
        wall = time.perf_counter() - t0
        push = np.array(timed.push_s) * 1e6
        poll = np.array(timed.poll_s) * 1e3
        print(f"online: {len(history)} candidates, budget {args.budget}, {args.workers} "
              f"worker(s), {wall:.1f} s wall for 60 s of stream; {load()}")  # fmt: skip
        print(f"  push: median {np.median(push):.1f} µs, p99 {np.percentile(push, 99):.1f} µs, "
              f"max {push.max():.0f} µs per frame ({push.size} frames); poll: median "
              f"{np.median(poll):.2f} ms, max {poll.max():.1f} ms ({poll.size} polls)")  # fmt: skip
        for r in history:
            print(f"  candidate {r.index}: fit window {r.fit_window[0]:.1f}–{r.fit_window[1]:.1f} s"
                  f", fit {r.fit_seconds:.1f} s on its worker, held-out "
                  f"{r.holdout_window and f'{r.holdout_window[0]:.1f}–{r.holdout_window[1]:.1f} s'}"
                  f": R² {r.r2_candidate.get(DOF, float('nan')):.3f} vs current "
                  f"{r.r2_current.get(DOF, float('nan')):.3f} → "
                  f"{'accepted' if r.accepted else 'rejected'}")  # fmt: skip
        accepted = [r for r in history if r.accepted]
        if not accepted:
            print("no candidate accepted")
            return 1
        last = accepted[-1]
        specs = _windows(last.fit_window, trials)
        res = Calibrator(with_budget(base, args.budget)).fit(start, specs)
        print(f"offline: Calibrator.fit on {', '.join(Path(x).name for x in specs)} "
              f"({res.n_evaluations} evaluations, {res.wall_time_s:.1f} s); {load()}")  # fmt: skip
        worst = 0.0
        for spec in TEST:
            test = load_trial(f"{LOW}/{spec}")
            r2 = {}
            for label, subj in (("online", online), ("offline", res.subject)):
                est = EmgDrivenModel(subj).estimate(test).torques[DOF]
                r2[label] = rule_scores(test, {DOF: est})[DOF]["r2"]
            d = r2["online"] - r2["offline"]
            worst = min(worst, d)
            print(f"  {spec:<16} R² online {r2['online']:.3f}, offline {r2['offline']:.3f} "
                  f"(online − offline {d:+.3f}; target ≥ −0.03)")  # fmt: skip
        print(f"target {'met' if worst >= -0.03 else 'NOT met'}; {load()} after")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
