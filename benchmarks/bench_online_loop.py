"""The 1 kHz loop with and without an online calibration running (issue 21), in one run.

Target: during background calibration the loop keeps < 1 % missed deadlines and the model
step's p99 ≤ 100 µs.

A separate process replays walk36 over loopback LSL (``nmbc replay --loop``: EMG, angles and the
inverse-dynamics torques, as in a lab); this process runs ``nmbc run``'s ``Session`` on those
streams, three times, each with a fresh replay:

1. ``no calibration``: the same subject and loop, on the Python command path (the path an online
   calibration runs on), nothing else in the process;
2. ``calibrating (process)``: ``--calibrate-online --auto-assist`` as ``nmbc run`` does it now:
   the calibrator (bookkeeping and Dask client) in a child process, the loop only pushing rows
   into a shared-memory ring;
3. ``calibrating (in process)``: the same with the calibrator in the loop's own process (its
   bookkeeping thread and Dask client there, as before the fix), for comparison
   (``--skip-inprocess`` leaves it out).

The loop runs at SCHED_FIFO priority where allowed, as ``nmbc run`` does by default; the
platform floor (bench_runtime's SCHED_FIFO thread that only keeps a 1 kHz grid, 2 s) is
measured before each run. Printed per run: missed deadlines %, the model step's wall time
p50/p99 and its CPU time p50/p99 (the thread's own CPU clock: what the step costs, without the
time the thread was not running), the loop process's CPU seconds, the candidates (fit windows,
held-out R², accepted), swaps and the fraction of the run with a fit or a validation in flight,
and the load average (the machine is shared: wall figures move with what else runs).

Run ``python benchmarks/bench_online_loop.py [--seconds S] [--window S] [--budget N]
[--tendon elastic|stiff] [--skip-inprocess]`` (the starting subject: CEINMS-RT's uncalibrated
walk36 subject, as bench_online_calibration's).
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from bench_calibration import LOW, load, starting_subject  # noqa: E402

TRIAL = "walk36"


def start_replay(tag: str) -> tuple[subprocess.Popen, dict[str, str]]:
    streams = {k: f"bench-online-{k}-{tag}" for k in ("emg", "angles", "torque")}
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    p = subprocess.Popen(
        [sys.executable, "-m", "nmbc.cli.app", "replay", str(LOW / TRIAL), "--loop",
         "--emg-name", streams["emg"], "--angle-name", streams["angles"],
         "--torque-name", streams["torque"], "--json"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    return p, streams


def one_run(subject, mode: str, args, tmp: Path) -> dict:
    from bench_runtime import platform_floor
    from nmbc.runtime.session import Session

    floor = platform_floor(2.0)
    proc, streams = start_replay(uuid.uuid4().hex[:8])
    try:
        online = None
        if mode != "none":
            online = {
                "torque_stream": streams["torque"],
                "calibration_window": args.window,
                "calibration_budget": args.budget,
                "auto_assist": True,
            }
        session = Session(
            subject, emg_stream=streams["emg"], angle_stream=streams["angles"],
            support_ratio=0.3, command_path="python", resolve_timeout=30.0, realtime=True,
            outlet_prefix=f"bench-online-{mode}", online=online,
        )  # fmt: skip
        if mode == "inprocess":
            _in_process(session)
        session.check()
        with session:
            ru0 = resource.getrusage(resource.RUSAGE_SELF)
            t0 = time.perf_counter()
            report = session.run(args.seconds)
            wall = time.perf_counter() - t0
            ru1 = resource.getrusage(resource.RUSAGE_SELF)
            st = session.calibrator.status() if session.calibrator is not None else None
        out = report.to_dict()
        out["cpu_s"] = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        out["wall_s"] = wall
        out["load"] = load()
        out["floor"] = floor
        if st is not None:
            oc = report.extra["online_calibration"]
            end = st.stream_time
            cands = oc["candidates"]
            busy = sum(
                (c["decided_at_s"] if math.isfinite(c["decided_at_s"]) else end)
                - c["submitted_at_s"] for c in cands
            )  # fmt: skip
            first = min((c["submitted_at_s"] for c in cands), default=end)
            out["busy_fraction"] = busy / args.seconds
            out["first_submit_after_s"] = args.seconds - (end - first)
            out["online"] = oc
            out["dropped"] = int(getattr(st, "dropped", 0))
        return out
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _in_process(session) -> None:
    """Make the session build the old in-process calibrator (for comparison)."""
    from nmbc.calibration.calibrator import CalibrationSettings
    from nmbc.calibration.online import OnlineCalibrator, OnlineSettings
    from nmbc.runtime import online as online_mod
    from nmbc.runtime.stages import build_model, load_subject

    subj = load_subject(session.subject)
    base = build_model(subj)
    real = online_mod.build_online_calibration

    def build(subject, torque_source, **kw):
        settings = OnlineSettings(
            calibration=CalibrationSettings(dofs=["ankle_angle_r"]),
            calibration_window=kw["calibration_window"],
            calibration_budget=kw["calibration_budget"],
            auto_assist=kw["auto_assist"],
        )
        kw["calibrator"] = OnlineCalibrator(
            subject, base.channel_names, tuple(base.coordinate_names),
            tuple(torque_source.channel_names), settings,
        )  # fmt: skip
        return real(subject, torque_source, **kw)

    online_mod.build_online_calibration = build  # restored by main after the run


def _us(d: dict, key: str, q: str) -> float:
    return float(d.get(key, {}).get(q, math.nan))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="loop run time per mode, s")
    ap.add_argument("--window", type=float, default=20.0, help="--calibration-window, s")
    ap.add_argument("--budget", type=int, default=300, help="--calibration-budget")
    ap.add_argument("--tendon", choices=("elastic", "stiff"), default="elastic")
    ap.add_argument("--skip-inprocess", action="store_true")
    args = ap.parse_args()
    if not LOW.exists():
        print(f"shared data not found at {LOW}: nothing to benchmark")
        return 0
    try:
        import pylsl  # noqa: F401

        import distributed  # noqa: F401
    except ImportError as exc:
        print(f"needs the 'lsl' and 'distributed' extras ({exc}): nothing to benchmark")
        return 0
    from nmbc.runtime import online as online_mod

    modes = ["none", "process"] + ([] if args.skip_inprocess else ["inprocess"])
    labels = {"none": "no calibration", "process": "calibrating (process)",
              "inprocess": "calibrating (in process)"}  # fmt: skip
    print(f"{load()} before; {args.seconds:g} s per mode, walk36 over LSL, window "
          f"{args.window:g} s, budget {args.budget}, {args.tendon} tendons")  # fmt: skip
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        from nmbc.model.subject import save_subject

        subject = Path(tmp) / "start.toml"
        save_subject(starting_subject(Path(tmp), args.tendon), subject)
        for mode in modes:
            real = online_mod.build_online_calibration
            try:
                rows[mode] = one_run(subject, mode, args, Path(tmp))
            finally:
                online_mod.build_online_calibration = real
            r = rows[mode]
            print(f"  {labels[mode]} done: {r['load']}")
    print(f"{'mode':26s} {'missed %':>9s} {'model p50':>10s} {'model p99':>10s} "
          f"{'cpu p50':>8s} {'cpu p99':>8s} {'proc CPU s':>10s} {'busy':>5s}")  # fmt: skip
    for mode in modes:
        r = rows[mode]
        busy = f"{100 * r['busy_fraction']:.0f}%" if "busy_fraction" in r else "-"
        print(
            f"{labels[mode]:26s} {r['missed_percent']:9.3f} "
            f"{_us(r, 'model_compute', 'p50_us'):10.1f} {_us(r, 'model_compute', 'p99_us'):10.1f} "
            f"{_us(r, 'model_compute_cpu', 'p50_us'):8.1f} "
            f"{_us(r, 'model_compute_cpu', 'p99_us'):8.1f} {r['cpu_s']:10.1f} {busy:>5s}"
        )
    floors = ", ".join(
        f"{labels[m]} {rows[m]['floor']['missed_percent']:.2f} % (steal "
        f"{rows[m]['floor']['steal_ms']:.0f} ms)"
        if rows[m]["floor"]
        else f"{labels[m]} -"
        for m in modes
    )
    print(f"platform floor (a SCHED_FIFO thread keeping a 1 kHz grid, 2 s before each run), "
          f"missed %: {floors}")  # fmt: skip
    for mode in modes:
        r = rows[mode]
        if "online" not in r:
            continue
        oc = r["online"]
        print(f"{labels[mode]}: {oc['status']}; swaps {len(oc['swaps'])}; rows dropped "
              f"{r['dropped']}; first fit submitted {r['first_submit_after_s']:.1f} s into the "
              f"run")  # fmt: skip
        for c in oc["candidates"]:
            w = c["fit_window_s"]
            print(f"    candidate {c['index']}: fit {w[1] - w[0]:.1f} s of walking in "
                  f"{c['fit_seconds']:.1f} s, held-out R² {c['r2_candidate']} vs "
                  f"{c['r2_current']} → {c['accepted']}")  # fmt: skip
    ok = rows["process"]
    met = ok["missed_percent"] < 1.0 and _us(ok, "model_compute", "p99_us") <= 100.0
    print(f"target (calibrating in a process: missed < 1 %, model p99 ≤ 100 µs) "
          f"{'met' if met else 'NOT met'}; {load()} after")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
