"""Fibre-tendon equilibrium and calibration speed (issue 19) on walk36, CEINMS-RT's own case.

Model: CEINMS-RT's calibrated subject of this person (11 MTUs, right leg) with CEINMS-RT's
splines (``ceinmsrt-reference/config/SplineCoeff``), walk36 (6097 frames), as in
``tests/model/test_model_ceinms_reference.py``. Printed:

* residual evaluations per elastic-tendon solve (mean, p50, p95, max), counted by running the
  kernels' own Python bodies with a counting residual; and the floor: the time of one residual
  evaluation at the solved roots (compiled, in a loop);
* offline time per frame (``EmgDrivenModel.estimate``: geometry + muscles; and the muscles only,
  ``estimate_kinematics``), stiff / elastic;
* the streaming step (``ModelStepper.step``, geometry + muscles) p50 / p99, stiff / elastic;
* calibration evaluations per second (``TorqueObjective.trial``, one coordinate changed per
  evaluation as the annealing does) on walk36@19:24 (CEINMS-RT's ``Calibration.xml`` window),
  ankle only, with the ``ceinms`` preset's parameters.

Each figure is printed for CEINMS-RT's options (``MuscleTendonOptions.ceinms_rt``: its fixed
bracket, tolerance and velocity, which the reproduction tests hold to 1e-8 N·m) and for nmbc's
own options on the same subject (``mode="nmbc"``: warm-started equilibrium).

``--before SRC`` runs the same measurements on another source tree (e.g. ``git worktree`` or
``git archive`` of main) in a subprocess, alternating with this tree ``--rounds`` times, and
prints both side by side (the machine is shared: interleaving keeps the load comparable).

``--tolerance`` prints, for nmbc's options, the torque error of each Brent tolerance against a
1e-13 m solve and the evaluations per solve it costs.

Run ``python benchmarks/bench_equilibrium.py [--before SRC] [--rounds N] [--quick]
[--tolerance]``.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("NMBC_SHARED", ROOT.parent / "shared")).resolve()
LOW = SHARED / "data" / "ceinmsrt-lowerlimb"
REF = SHARED / "data" / "ceinmsrt-reference"
CAL_WINDOW = "walk36@19:24"


def _load() -> float:
    return os.getloadavg()[0]


def _subject(mode: str, tendon: str, folder: Path):
    from nmbc.model.ceinms import import_ceinms_subject

    return import_ceinms_subject(
        LOW / "model" / "subjectCalibrated_ceinms.xml", LOW / "model" / "none.json",
        folder / f"s_{mode}_{tendon}.toml", tendon=tendon, mode=mode,
    )  # fmt: skip


def _model(mode: str, tendon: str, folder: Path):
    from nmbc.geometry.ceinms import read_ceinms_splines
    from nmbc.model.emgdriven import EmgDrivenModel

    geo = read_ceinms_splines(REF / "config" / "SplineCoeff")
    return EmgDrivenModel(_subject(mode, tendon, folder), geometry=geo), geo


def count_evaluations(model, trial) -> dict:
    """Residual evaluations per elastic solve, from the kernels' Python bodies.

    ``_muscle_trajectory``, ``_mtu_length``, ``_elastic_length`` and ``_brent_core`` run as
    Python (their ``py_func``) with the module's ``_residual_k`` replaced by a counting wrapper
    around the compiled residual, so the count is that of the compiled code (same branches).
    """
    from nmbc.muscle import _kernels as mk

    exc = model.muscle_excitations(trial.emg, trial.time)
    lengths, _, _, _ = model.kinematics(trial.angles)
    t = np.ascontiguousarray(trial.time, dtype=np.float64)
    P, opts, sets, (bx, cf, sz) = model._packed(stiffness=False)
    U = np.ascontiguousarray(exc.T)
    A = np.empty_like(U)
    mk._activations(t, U, P, np.int64(opts[mk.O_ACTIVATION]), A)
    L = np.ascontiguousarray(lengths.T)
    counts: list[int] = []
    n_calls = [0]
    res = mk._residual_k
    res_d = getattr(mk, "_residual_d", None)  # Newton's residual and slope (this branch on)
    newton_py = getattr(getattr(mk, "_newton_equilibrium", None), "py_func", None)
    newton = {"tried": 0, "fell_back": 0}

    def counting(*args):
        n_calls[0] += 1
        return res(*args)

    def counting_d(*args):
        n_calls[0] += 1
        return res_d(*args)

    def newton_counted(*args):
        out = newton_py(*args)
        newton["tried"] += 1
        newton["fell_back"] += not out[1]
        return out

    elastic_py = getattr(mk._elastic_length, "py_func", mk._elastic_length)

    def elastic(*args):
        before = n_calls[0]
        out = elastic_py(*args)
        counts.append(n_calls[0] - before)
        return out

    names = ("_residual_k", "_elastic_length", "_brent_core", "_mtu_length")
    if newton_py is not None:
        names += ("_residual_d", "_newton_equilibrium")
    saved = {k: mk.__dict__[k] for k in names}
    mk.__dict__.update(
        _residual_k=counting, _elastic_length=elastic,
        _brent_core=getattr(saved["_brent_core"], "py_func", saved["_brent_core"]),
        _mtu_length=getattr(saved["_mtu_length"], "py_func", saved["_mtu_length"]),
    )  # fmt: skip
    if newton_py is not None:
        mk.__dict__.update(_residual_d=counting_d, _newton_equilibrium=newton_counted)
    roots = np.empty_like(L)
    try:
        traj = mk._muscle_trajectory.py_func
        # Since issue 19 the trajectory takes CEINMS-RT's velocity weights (table, first row).
        table = "wtab" in inspect.signature(traj).parameters
        extra = (mk.trace_table(t), np.int64(0)) if table else ()
        for m in range(L.shape[0]):
            outs = [np.empty(t.size) for _ in range(6)]
            st = np.zeros(t.size, dtype=np.int64)
            traj(t, L[m], A[m], np.ascontiguousarray(P[:, m]), opts, sets, bx, cf, sz, *extra,
                 *outs, st)  # fmt: skip
            roots[m] = outs[1]
    finally:
        mk.__dict__.update(saved)
    c = np.array(counts)
    return {
        "solves": int(c.size), "mean": float(c.mean()), "p50": float(np.percentile(c, 50)),
        "p95": float(np.percentile(c, 95)), "max": int(c.max()), "newton": newton, "L": L,
        "A": A,
        "roots": roots, "t": t, "P": P, "opts": opts, "sets": sets, "curves": (bx, cf, sz),
    }  # fmt: skip


def residual_floor(c: dict, repeats: int = 5) -> float:
    """Time of one compiled residual evaluation (ns) at the solved roots, velocity included."""
    from nmbc._numba import jit
    from nmbc.muscle import _kernels as mk

    def make(n_hints: int):
        @jit(error_model="numpy")
        def _loop(L, A, roots, t, P, sets, tmode, bx, cf, sz):
            acc = 0.0
            ka = np.int64(-1)
            kp = ka
            kv = ka
            kt = ka
            for m in range(L.shape[0]):
                lopt = P[mk.P_LOPT, m]
                lts = P[mk.P_LTS, m]
                h = lopt * np.sin(P[mk.P_PENN, m])
                inv_lts = mk._strain_scale(P[mk.P_TSTRAIN, m]) / lts
                inv_vl = 1.0 / (sets[mk.S_VMAX] * lopt)
                for i in range(1, L.shape[1]):
                    a = A[m, i]
                    inv_lopt_a = 1.0 / (lopt * (sets[mk.S_SHIFT] * (1.0 - a) + 1.0))
                    inv_dt = 1.0 / (t[i] - t[i - 1])
                    if n_hints == 4:  # the tendon spline's hint (issue 19)
                        r, ka, kp, kv, kt = mk._residual_k(
                            roots[m, i], L[m, i], a, roots[m, i - 1], inv_dt, 1.0 / lopt,
                            inv_lopt_a, lts, inv_lts, h, P[mk.P_DAMP, m], inv_vl, tmode, bx, cf,
                            sz, ka, kp, kv, kt,
                        )  # fmt: skip
                    else:
                        r, ka, kp, kv = mk._residual_k(
                            roots[m, i], L[m, i], a, roots[m, i - 1], inv_dt, 1.0 / lopt,
                            inv_lopt_a, lts, inv_lts, h, P[mk.P_DAMP, m], inv_vl, tmode, bx, cf,
                            sz, ka, kp, kv,
                        )  # fmt: skip
                    acc += r
            return acc

        return _loop

    n_args = len(inspect.signature(mk._residual_k.py_func).parameters)
    _loop = make(n_args - 16)
    bx, cf, sz = c["curves"]
    args = (c["L"], c["A"], c["roots"], c["t"], c["P"], c["sets"],
            np.int64(c["opts"][mk.O_TENDON_CURVE]), bx, cf, sz)  # fmt: skip
    _loop(*args)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        _loop(*args)
        best = min(best, time.perf_counter_ns() - t0)
    n = c["L"].shape[0] * (c["L"].shape[1] - 1)
    return best / n


def offline(model, trial, repeats: int = 7) -> dict:
    """Per-frame µs of ``estimate`` (geometry + muscles) and of the muscles only (min, median
    wall; min thread CPU time of the muscles, the figure least disturbed by other jobs)."""
    est = model.estimate(trial)
    exc = model.muscle_excitations(trial.emg, trial.time)
    lengths, ma, _, _ = model.kinematics(trial.angles)
    model.estimate_kinematics(trial.time, exc, lengths, ma)
    whole, muscles, cpu = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.estimate(trial)
        t1 = time.perf_counter()
        c1 = time.thread_time()
        model.estimate_kinematics(trial.time, exc, lengths, ma)
        c2 = time.thread_time()
        t2 = time.perf_counter()
        whole.append(t1 - t0)
        muscles.append(t2 - t1)
        cpu.append(c2 - c1)
    n = trial.n_frames
    return {"whole_min": min(whole) / n * 1e6, "whole_med": float(np.median(whole)) / n * 1e6,
            "mus_min": min(muscles) / n * 1e6, "mus_med": float(np.median(muscles)) / n * 1e6,
            "mus_cpu": min(cpu) / n * 1e6, "failed": int(est.n_failed)}  # fmt: skip


def streaming(model, trial, repeats: int = 3) -> dict:
    """``ModelStepper.step`` µs per frame: p50, p99 (median over runs), p99 of the per-frame
    minimum over runs (the step's own time); ``bench_model.bench_streaming`` on the trial."""
    from bench_model import bench_streaming

    env = np.ascontiguousarray(trial.emg.select(model.channel_names), dtype=np.float64)
    q = np.ascontiguousarray(trial.angles.select(model.coordinate_names), dtype=np.float64)
    r = bench_streaming(model, env, q, n_warm=500, repeats=repeats)
    return {k: r[k] for k in ("p50", "p99", "p99_own")}


def calibration_rate(mode: str, tendon: str, folder: Path, seconds: float = 3.0) -> dict:
    """Evaluations per second of the incremental objective (one coordinate per evaluation)."""
    from dataclasses import replace

    from nmbc.calibration import Calibrator
    from nmbc.calibration.calibrator import preset_settings
    from nmbc.geometry.ceinms import read_ceinms_splines
    from nmbc.model.subject import load_subject, save_subject

    geo = read_ceinms_splines(REF / "config" / "SplineCoeff")
    sub = _subject(mode, tendon, folder)
    sub = load_subject(save_subject(sub, folder / f"c_{mode}_{tendon}.toml"))
    settings = replace(preset_settings("ceinms"), dofs=["ankle_angle_r"])
    _, _, obj = Calibrator(settings, geometry=geo).prepare(sub, [f"{LOW}/{CAL_WINDOW}"])
    x0 = obj.start.copy()
    lo, hi = obj.lower, obj.upper
    rng = np.random.default_rng(0)
    obj.reset(x0)
    n_c = x0.size
    for i in range(2 * n_c):  # warm-up (compilation)
        obj.trial(i % n_c, lo[i % n_c] + rng.random() * (hi[i % n_c] - lo[i % n_c]))
        obj.accept()
    count = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    while time.perf_counter() - t0 < seconds:
        for i in range(n_c):
            obj.trial(i, lo[i] + rng.random() * (hi[i] - lo[i]))
            if count % 7 == 0:
                obj.accept()
            count += 1
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {"rate": count / dt, "cpu_rate": count / cpu, "n_params": n_c,
            "frames": int(obj._time.size)}  # fmt: skip


def tolerance_table() -> None:
    """Torque error of Brent's length tolerance (nmbc options, walk36) against a 1e-13 m solve,
    and residual evaluations per solve (first 15 s), per tolerance."""
    import tempfile
    from dataclasses import replace

    from nmbc.io.trial import load_trial
    from nmbc.model.emgdriven import EmgDrivenModel

    trial = load_trial(LOW / "walk36")
    with tempfile.TemporaryDirectory() as tmp:
        m, geo = _model("nmbc", "elastic", Path(tmp))
        exc = m.muscle_excitations(trial.emg, trial.time)
        lengths, ma, _, _ = m.kinematics(trial.angles)
        ref = None
        for tol in (1e-13, 1e-12, 1e-11, 1e-10, 1e-9, 1e-8, 1e-7):
            mm = EmgDrivenModel(m.subject, geometry=geo, options=replace(m.options, tolerance=tol))
            tq = mm.estimate_kinematics(trial.time, exc, lengths, ma).torques.values
            ref = tq if ref is None else ref
            err = np.abs(tq - ref).max(axis=0)
            c = count_evaluations(mm, trial.window(0, 15))
            print(f"tolerance {tol:.0e} m: max |Δτ| {', '.join(f'{e:.1e}' for e in err)} N·m "
                  f"({', '.join(m.dof_names)}); evaluations per solve mean {c['mean']:.2f}, "
                  f"p95 {c['p95']:.0f}")  # fmt: skip


def measure(quick: bool) -> dict:
    """Every figure, for this interpreter's nmbc."""
    import tempfile

    from nmbc.io.trial import load_trial

    out: dict = {"src": str(Path(__import__("nmbc").__file__).parents[1])}
    trial = load_trial(LOW / "walk36")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for mode in ("ceinms-rt", "nmbc"):
            m_el, _ = _model(mode, "elastic", folder)
            c = count_evaluations(m_el, trial if not quick else trial.window(0, 10))
            out[f"{mode}/evals"] = {k: c[k] for k in ("solves", "mean", "p50", "p95", "max")}
            out[f"{mode}/evals"]["newton"] = c.get("newton")
            out[f"{mode}/floor_ns"] = residual_floor(c)
            for tendon in ("stiff", "elastic"):
                m, _ = _model(mode, tendon, folder)
                key = f"{mode}/{tendon}"
                out[key + "/offline"] = offline(m, trial, repeats=3 if quick else 7)
                out[key + "/stream"] = streaming(m, trial, repeats=2 if quick else 3)
                out[key + "/cal"] = calibration_rate(mode, tendon, folder, 1.5 if quick else 4.0)
                out[key + "/load"] = _load()
    return out


ROWS = [
    ("residual evaluations per elastic solve (mean / p50 / p95 / max)", "evals"),
    ("one residual evaluation (floor), ns", "floor_ns"),
    ("offline per frame, estimate (geometry + muscles), stiff, µs min / med", "stiff/offline/w"),
    ("offline per frame, estimate, elastic, µs min / med", "elastic/offline/w"),
    ("offline per frame, muscles only, stiff, µs min / med / min CPU", "stiff/offline/m"),
    ("offline per frame, muscles only, elastic, µs min / med / min CPU", "elastic/offline/m"),
    ("streaming step, stiff, µs p50 / p99 / own p99", "stiff/stream"),
    ("streaming step, elastic, µs p50 / p99 / own p99", "elastic/stream"),
    ("calibration evaluations/s, stiff, wall / per CPU-s (params, frames)", "stiff/cal"),
    ("calibration evaluations/s, elastic, wall / per CPU-s (params, frames)", "elastic/cal"),
]


def _cell(r: dict, mode: str, key: str) -> str:
    if key == "evals":
        e = r[f"{mode}/evals"]
        nt = e.get("newton") or {}
        extra = f" (Newton {nt['tried']}, fell back {nt['fell_back']})" if nt.get("tried") else ""
        return f"{e['mean']:.2f} / {e['p50']:.0f} / {e['p95']:.0f} / {e['max']}{extra}"
    if key == "floor_ns":
        return f"{r[f'{mode}/floor_ns']:.1f}"
    tendon, kind = key.split("/")[:2]
    v = r[f"{mode}/{tendon}/{kind}"]
    if kind == "offline":
        if key.endswith("/w"):
            return f"{v['whole_min']:.2f} / {v['whole_med']:.2f}"
        return f"{v['mus_min']:.2f} / {v['mus_med']:.2f} / {v['mus_cpu']:.2f}"
    if kind == "stream":
        return f"{v['p50']:.1f} / {v['p99']:.1f} / {v['p99_own']:.1f}"
    return f"{v['rate']:.0f} / {v['cpu_rate']:.0f} ({v['n_params']}, {v['frames']})"


def _report(runs: list[tuple[str, dict]]) -> None:
    labels = [lab for lab, _ in runs]
    for mode in ("ceinms-rt", "nmbc"):
        print(f"\n## options: {mode} " + ("(CEINMS-RT's)" if mode == "ceinms-rt" else "(nmbc's)"))
        print("| what | " + " | ".join(labels) + " |")
        print("|---|" + "---|" * len(labels))
        for text, key in ROWS:
            print(f"| {text} | " + " | ".join(_cell(r, mode, key) for _, r in runs) + " |")


def _child(src: str, quick: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=src)
    cmd = [sys.executable, __file__, "--json"] + (["--quick"] if quick else [])
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", help="another source tree (its src/) to compare with")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", action="store_true", help="one JSON line (used by --before)")
    ap.add_argument("--tolerance", action="store_true", help="only the tolerance table")
    args = ap.parse_args()
    if not LOW.exists() or not REF.exists():
        print(f"shared data not found at {LOW} / {REF}: nothing to benchmark")
        return 0
    if args.tolerance:
        tolerance_table()
        return 0
    if args.json:
        print(json.dumps(measure(args.quick)))
        return 0
    print(f"load average before: {os.getloadavg()} (2-core machine, shared)")
    here = str(ROOT / "src")
    runs: list[tuple[str, dict]] = []
    for k in range(args.rounds):
        if args.before:
            runs.append((f"before #{k + 1}", _child(args.before, args.quick)))
        runs.append((f"after #{k + 1}" if args.before else f"run #{k + 1}",
                     _child(here, args.quick)))  # fmt: skip
    for lab, r in runs:
        loads = [v for k, v in r.items() if k.endswith("/load")]
        print(f"{lab}: {r['src']}, load {min(loads):.1f}–{max(loads):.1f}")
    _report(runs)
    print(f"\nload average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
