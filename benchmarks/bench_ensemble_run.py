"""``nmbc run`` with an ensemble subject over LSL: missed deadlines and the model's cost (issue 20).

Target: with an 8-member ensemble, the loop keeps missed deadlines < 1 % (and the ensemble's
frame, every member and the band in one compiled call, stays well inside the 10 ms frame).

A separate process replays walk36 over loopback LSL (``nmbc replay --loop``); this process runs
``nmbc run``'s ``Session`` on those streams twice in one run, each with a fresh replay: once with
CEINMS-RT's calibrated walk36 subject (one parameter set), once with an 8-member ensemble of it.
The members differ only in strength (×0.8 … ×1.15) and carry a synthetic model-error table: the
loop's cost does not depend on the values, only on the work per frame (8 members' frames and the
band), so no calibration is needed to measure it. An ensemble subject runs on the Python command
path with band-aware assistance (``runtime.stages.EnsembleTorqueModel`` +
``BandAwareAssistance``), so the single subject is run on the same path for a like-for-like
comparison.

Printed per run: missed deadlines %, the model stage's wall p50/p99 and CPU p50/p99 (the
thread's own CPU clock), the loop process's CPU seconds, and the platform floor (a SCHED_FIFO
thread that only keeps a 1 kHz grid for 2 s before each run: deadlines no loop could meet on
this machine at that moment), with the load average (the machine is shared).

Run ``python benchmarks/bench_ensemble_run.py [--seconds S] [--members N]``.
"""

from __future__ import annotations

import argparse
import math
import resource
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_calibration import LOW, ceinms_subject, load  # noqa: E402


def ensemble_of(subject, n_members: int):
    """``n_members`` strength-scaled copies of ``subject`` with a synthetic model-error table."""
    import numpy as np

    from nmbc.model.band import fit_residual
    from nmbc.model.subject import Subject, ensemble_subject

    members = []
    for i in range(n_members):
        raw = subject.data.model_dump(exclude_none=True)
        for m in raw["muscles"].values():
            m["strength"] = m.get("strength", 1.0) * (0.8 + 0.05 * i)
        members.append(Subject.from_dict(raw, subject.path))
    rng = np.random.default_rng(0)
    pred = rng.uniform(-80, 10, 2000)
    res = {d: fit_residual(pred, rng.normal(0, 5, 2000)) for d in subject.data.dofs}
    return ensemble_subject(members, seeds=list(range(n_members)), residual=res)


def one_run(subject_file: Path, seconds: float) -> dict:
    from bench_online_loop import start_replay
    from bench_runtime import platform_floor
    from nmbc.runtime.session import Session

    floor = platform_floor(2.0)
    tag = uuid.uuid4().hex[:8]
    proc, streams = start_replay(tag)  # bench_online_loop's replay (its torque outlet unused)
    try:
        session = Session(
            subject_file, emg_stream=streams["emg"], angle_stream=streams["angles"],
            support_ratio=0.3, command_path="python", resolve_timeout=30.0, realtime=True,
            outlet_prefix=f"bench-ensemble-{tag}",
        )  # fmt: skip
        session.check()
        with session:
            ru0 = resource.getrusage(resource.RUSAGE_SELF)
            t0 = time.perf_counter()
            report = session.run(seconds)
            wall = time.perf_counter() - t0
            ru1 = resource.getrusage(resource.RUSAGE_SELF)
        out = report.to_dict()
        out["cpu_s"] = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        out["wall_s"] = wall
        out["load"] = load()
        out["floor"] = floor
        return out
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="loop run time per subject, s")
    ap.add_argument("--members", type=int, default=8)
    args = ap.parse_args()
    if not LOW.exists():
        print(f"shared data not found at {LOW}: nothing to benchmark")
        return 0
    try:
        import pylsl  # noqa: F401
    except ImportError as exc:
        print(f"needs the 'stream' extra ({exc}): nothing to benchmark")
        return 0
    from bench_online_loop import _us
    from nmbc.model.subject import save_subject

    print(f"{load()} before; {args.seconds:g} s per subject, walk36 over LSL, Python path")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        single = ceinms_subject(Path(tmp))
        single_file = Path(tmp) / "single.toml"
        save_subject(single, single_file)
        ens_file = Path(tmp) / "ensemble.toml"
        save_subject(ensemble_of(single, args.members), ens_file)
        n_mtu = len(single.muscle_names)
        labels = {"single": "1 parameter set", "ensemble": f"ensemble of {args.members}"}
        for key, path in (("single", single_file), ("ensemble", ens_file)):
            rows[key] = one_run(Path(path), args.seconds)
            print(f"  {labels[key]} done: {rows[key]['load']}")
    print(f"CEINMS-RT's calibrated walk36 subject, {n_mtu} MTUs")
    print(f"{'subject':18s} {'missed %':>9s} {'model p50':>10s} {'model p99':>10s} "
          f"{'cpu p50':>8s} {'cpu p99':>8s} {'proc CPU s':>10s} {'floor %':>8s}")  # fmt: skip
    for key, r in rows.items():
        fl = r["floor"]["missed_percent"] if r["floor"] else math.nan
        print(
            f"{labels[key]:18s} {r['missed_percent']:9.3f} "
            f"{_us(r, 'model_compute', 'p50_us'):10.1f} {_us(r, 'model_compute', 'p99_us'):10.1f} "
            f"{_us(r, 'model_compute_cpu', 'p50_us'):8.1f} "
            f"{_us(r, 'model_compute_cpu', 'p99_us'):8.1f} {r['cpu_s']:10.1f} {fl:8.2f}"
        )
    ok = rows["ensemble"]["missed_percent"] < 1.0
    print(f"target (ensemble of {args.members}: missed < 1 %) {'met' if ok else 'NOT met'}; "
          f"{load()} after")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
