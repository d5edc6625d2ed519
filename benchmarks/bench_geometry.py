"""Geometry speed: per-pose kernel, whole-trial evaluation, fitting 14 muscles to gait2392.

Targets (issue 3): lengths + moment arms of 14 muscles at one pose ≤ 5 µs (numba kernel, after
warm-up); fitting 14 muscles ≤ 30 s on the 2-core machine. Run:
``python benchmarks/bench_geometry.py`` (``make bench``). The fit is skipped when OpenSim or the
shared gait2392 model is missing.

``--defaults-fit`` adds issue 17's measurement (minutes): the 14 muscles fitted with every
default (all crossed coordinates at the model's ranges, refined to 0.1 mm / 0.5 mm), then
checked against OpenSim on 500 random poses (seed 0): per muscle the length, geometric and
effective moment-arm max and RMS errors and the worst coordinate.
"""

from __future__ import annotations

import os
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

from nmbc._numba import jit
from nmbc.geometry import Geometry, evaluate_pose

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("NMBC_SHARED", ROOT.parent / "shared")).resolve()
GAIT2392 = SHARED / "data" / "ceinmsrt-lowerlimb" / "model" / "gait2392.osim"
MUSCLES_14 = [
    f"{m}_{s}"
    for s in ("r", "l")
    for m in ("soleus", "tib_ant", "med_gas", "lat_gas", "per_long", "per_brev", "per_tert")
]


# Not cached: numba's cache of a caller only checks the caller's own file, so a cached harness
# would keep an old evaluate_pose compiled into it after _kernels.py changes.
@jit(cache=False)
def _loop(qs, muscles, axes, seg_f, seg_i, coefs, lengths, arms):
    # How the model's streaming step uses the kernel: called from compiled code, no dispatch.
    n = 0
    for i in range(qs.shape[0]):
        n += evaluate_pose(qs[i], muscles, axes, seg_f, seg_i, coefs, lengths, arms)
    return n


def percentiles(ns: np.ndarray) -> str:
    us = ns / 1e3
    return f"p50 {np.percentile(us, 50):.2f} µs, p99 {np.percentile(us, 99):.2f} µs"


def main() -> int:
    path = resources.files("nmbc") / "data" / "geometry" / "gait2392_lowerleg.json"
    geo = Geometry.load(str(path))
    p = geo.packed()
    n_m, n_c = len(geo.muscle_names), len(geo.coordinate_names)
    rng = np.random.default_rng(0)
    lo = np.array([c.lo for c in geo.coordinates])
    hi = np.array([c.hi for c in geo.coordinates])
    qs = lo + (hi - lo) * rng.random((20000, n_c))
    lengths = np.empty(n_m)
    arms = np.empty((n_m, n_c))
    print(f"geometry: {n_m} muscles, {n_c} coordinates ({path.name})")

    # 1. one call per pose from Python (includes numba's dispatch of 8 array arguments).
    for q in qs[:200]:
        evaluate_pose(q, *p, lengths, arms)
    times = np.empty(len(qs), dtype=np.int64)
    clock = time.perf_counter_ns
    for i, q in enumerate(qs):
        t0 = clock()
        evaluate_pose(q, *p, lengths, arms)
        times[i] = clock() - t0
    print(f"evaluate_pose called from Python, per pose ({len(qs)} poses): {percentiles(times)}")

    # 2. called from compiled code: per pose = time of a batch of 100 poses / 100.
    _loop(qs[:100], *p, lengths, arms)
    batch = 100
    per = []
    for rep in range(400):
        block = qs[(rep * batch) % len(qs) :][:batch]
        t0 = clock()
        _loop(block, *p, lengths, arms)
        per.append((clock() - t0) / len(block))
    per_ns = np.asarray(per)
    print(
        f"evaluate_pose called from @jit code, per pose (400 batches of 100): {percentiles(per_ns)}"
    )
    target_ok = np.percentile(per_ns, 50) / 1e3 <= 5.0 and np.percentile(times, 50) / 1e3 <= 5.0
    print(f"target ≤ 5 µs per pose for {n_m} muscles: {'met' if target_ok else 'MISSED'}")

    # 3. whole trial, vectorised path.
    trial = qs[:6000]
    geo.evaluate(trial)
    reps = []
    for _ in range(20):
        t0 = clock()
        geo.evaluate(trial)
        reps.append(clock() - t0)
    med = np.median(reps) / 1e6
    print(
        f"Geometry.evaluate on {len(trial)} frames: median {med:.2f} ms "
        f"({med * 1e3 / len(trial):.2f} µs per frame, 20 repeats)"
    )

    # 4. fitting 14 muscles with OpenSim.
    try:
        import opensim  # noqa: F401
    except ImportError:
        print("fit: skipped (opensim not installed)")
        return 0
    if not GAIT2392.exists():
        print(f"fit: skipped ({GAIT2392} not found)")
        return 0
    from nmbc.geometry.fit import fit_geometry

    deg = np.radians
    ranges = {}
    for s in ("r", "l"):
        ranges[f"ankle_angle_{s}"] = (deg(-40.0), deg(30.0))
        ranges[f"knee_angle_{s}"] = (deg(-120.0), deg(10.0))
    fits = []
    for _ in range(3):
        t0 = time.perf_counter()
        fit_geometry(GAIT2392, MUSCLES_14, coordinates=list(ranges), ranges=ranges, nodes=24)
        fits.append(time.perf_counter() - t0)
    print(
        f"fit 14 muscles (gait2392, ankle and knee, 24 nodes): median {np.median(fits):.2f} s, "
        f"max {max(fits):.2f} s of 3 (target ≤ 30 s: "
        f"{'met' if max(fits) <= 30 else 'MISSED'})"
    )
    if "--defaults-fit" in sys.argv:
        defaults_fit()
    return 0


def defaults_fit() -> None:
    """Issue 17: the 14 muscles with every default, checked on 500 random poses."""
    from nmbc.geometry.check import check_geometry
    from nmbc.geometry.fit import fit

    t0 = time.perf_counter()
    res = fit(GAIT2392, MUSCLES_14)
    t_fit = time.perf_counter() - t0
    geo = res.geometry
    print(
        f"fit 14 muscles with the defaults (model ranges, all crossed coordinates, tolerance "
        f"0.1/0.5 mm): {t_fit:.0f} s, {geo.fit_info['opensim_poses']} OpenSim poses, "
        f"{geo.fit_info['refinement_rounds']} refinement rounds, misses: "
        f"{[m.message() for m in res.misses] or 'none'}"
    )
    t0 = time.perf_counter()
    rep = check_geometry(GAIT2392, geo, n_poses=500, seed=0)
    print(f"check on 500 random poses (seed 0), {time.perf_counter() - t0:.0f} s; mm:")
    print("muscle       length max/rms   geometric max/rms   effective max/rms   worst")
    for m, c in rep.per_muscle.items():
        print(
            f"{m:12s} {c.max_length_error_mm:7.4f}/{c.rms_length_error_mm:.4f}"
            f"   {c.max_moment_arm_error_mm:7.3f}/{c.rms_moment_arm_error_mm:.3f}"
            f"     {c.max_effective_moment_arm_error_mm:7.3f}/"
            f"{c.rms_effective_moment_arm_error_mm:.3f}     {c.worst_moment_arm_coordinate}"
        )
    met = rep.max_length_error_mm <= 0.1 and rep.max_moment_arm_error_mm <= 0.5
    print(
        f"all: length {rep.max_length_error_mm:.4f} mm, geometric {rep.max_moment_arm_error_mm:.3f}"
        f" mm, effective {rep.max_effective_moment_arm_error_mm:.3f} mm (target 0.1 / 0.5 mm: "
        f"{'met' if met else 'MISSED'})"
    )


if __name__ == "__main__":
    sys.exit(main())
