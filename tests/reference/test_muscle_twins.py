"""Every muscle kernel against its slow twin in ``muscle_reference`` (scipy, plain Python)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

import reference.muscle_reference as ref
from nmbc.muscle import (
    CurveSet,
    MuscleTendonOptions,
    MuscleTendonParams,
    MuscleTendonUnits,
    activation_trajectory,
)
from nmbc.muscle import _kernels as kern

RNG = np.random.default_rng(20240604)


@pytest.mark.parametrize("kind", ["pchip", "fmm"])
@pytest.mark.parametrize(
    ("name", "points"),
    [("active", ref.ACTIVE), ("passive", ref.PASSIVE), ("velocity", ref.VELOCITY)],
)
def test_curve_kernel_matches_scipy(kind: str, name: str, points) -> None:
    """Kernel evaluation = scipy's PCHIP / an exact dense FMM solve, values and slopes."""
    curves = CurveSet.build(kind)
    bx, cf, sz = curves.packed()
    row = {"active": kern.C_ACTIVE, "passive": kern.C_PASSIVE, "velocity": kern.C_VELOCITY}[name]
    twin = ref.curve(points, kind)
    lo, hi = points[0][0], points[0][-1]
    xs = np.concatenate([RNG.uniform(lo - 1, hi + 1, 400), np.asarray(points[0], float)])
    for x in xs:
        # The FMM twin is solved over the rationals (good to a few ulps); the kernel's own
        # tridiagonal solve differs from it by at most 1.2e-11 (velocity curve), so 1e-10.
        assert kern._pc_value(bx, cf, sz, row, x) == pytest.approx(twin(x), rel=1e-10, abs=1e-13)
        if x not in points[0]:  # slopes at break points are one-sided
            assert kern._pc_slope(bx, cf, sz, row, x) == pytest.approx(
                twin.slope(x), rel=1e-10, abs=1e-13
            )


def test_ceinms_tendon_spline_matches_dense_fmm() -> None:
    bx, cf, sz = CurveSet.build("fmm", "ceinms").packed()
    twin = ref.curve(ref.CEINMS_TENDON, "fmm")
    for e in RNG.uniform(-0.02, 0.1, 300):
        assert kern._tendon_force_n(e, 1, bx, cf, sz) == pytest.approx(twin(e), abs=1e-10)


def test_tendon_kernel_matches_formula() -> None:
    bx, cf, sz = CurveSet.build().packed()
    for e in np.concatenate([RNG.uniform(-0.01, 0.08, 500), [0.0, 0.0127, 1e-9]]):
        assert kern._tendon_force_n(e, 0, bx, cf, sz) == pytest.approx(
            ref.tendon_force(e), rel=1e-12, abs=1e-15
        )


@pytest.mark.parametrize("shape", [-3.0, -2.0, -0.5, -0.01, -1e-7, 0.0, 0.1])
def test_activation_kernel_matches_formula(shape: float) -> None:
    for u in np.linspace(0, 1, 21):
        expected = ref.activation(u, shape)
        assert kern._activation(u, shape) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_activation_trajectory_recursion_and_delay() -> None:
    """Recursion = scipy.signal.lfilter; delay = numpy.interp of the shifted excitation."""
    time = np.arange(400) * 0.01
    e = np.clip(0.3 + 0.25 * np.sin(2 * np.pi * 1.3 * time) + 0.05 * RNG.standard_normal(400), 0, 1)
    shape = np.array([-1.5, -0.2])
    c1 = np.array([-0.5, -0.3])
    c2 = np.array([-0.5, -0.7])
    delay = np.array([0.0, 0.037])
    got = activation_trajectory(time, np.column_stack([e, e]), shape, c1, c2, delay, recursive=True)
    for m in range(2):
        delayed = np.interp(time - delay[m], time, e, left=e[0])
        u = ref.neural(delayed, c1[m], c2[m])
        expected = [ref.activation(x, shape[m]) for x in u]
        np.testing.assert_allclose(got[:, m], expected, rtol=1e-10, atol=1e-12)


def _random_muscle():
    return {
        "fmax": RNG.uniform(300, 3000),
        "lopt": RNG.uniform(0.03, 0.15),
        "lts": RNG.uniform(0.05, 0.4),
        "penn": RNG.uniform(0, 0.45),
        "damping": RNG.uniform(0, 0.5),
        "strength": RNG.uniform(0.5, 1.5),
    }


@pytest.mark.parametrize("kind", ["pchip", "fmm"])
def test_equilibrium_matches_brentq(kind: str) -> None:
    """Brent in the kernel finds scipy's brentq root of the same residual, to 1e-9 m."""
    curves = CurveSet.build(kind)
    bx, cf, sz = curves.packed()
    n_checked = 0
    for _ in range(200):
        p = _random_muscle()
        twin = ref.Muscle(**p, kind=kind)
        a = RNG.uniform(0, 1)
        lmt = p["lts"] * (1 + RNG.uniform(0.0, 0.05)) + p["lopt"] * RNG.uniform(0.5, 1.4)
        l_prev = p["lopt"] * RNG.uniform(0.6, 1.3)
        dt = RNG.choice([0.001, 0.01])
        expected = twin.equilibrium(lmt, a, l_prev, dt)
        h = p["lopt"] * math.sin(p["penn"])
        root, status, _ = kern._brent_equilibrium(
            0.2 * p["lopt"], 2 * p["lopt"], np.nan, np.nan, 1e-10, 100, lmt, a, l_prev, dt,
            p["lopt"], p["lopt"], p["lts"], h, p["damping"], 10.0, 0, bx, cf, sz,
        )  # fmt: skip
        if expected is None:
            assert status == kern.ST_NO_BRACKET
            continue
        assert status == kern.ST_OK
        assert root == pytest.approx(expected, abs=1e-9)
        n_checked += 1
    assert n_checked > 150


@pytest.mark.parametrize("kind", ["pchip", "fmm"])
@pytest.mark.parametrize("elastic", [True, False])
def test_trajectory_matches_reference_loop(kind: str, elastic: bool) -> None:
    """A 2 s walking-like trial, frame by frame, against the plain loop with brentq."""
    time = np.arange(200) * 0.01
    p = {"fmax": 1500.0, "lopt": 0.06, "lts": 0.25, "penn": 0.3, "damping": 0.3, "strength": 0.8}
    lmt = 0.31 + 0.012 * np.sin(2 * np.pi * time)
    act = 0.05 + 0.6 * np.clip(np.sin(2 * np.pi * time - 0.5), 0, None) ** 2
    twin = ref.Muscle(**p, kind=kind).trajectory(time, lmt, act, elastic=elastic)
    params = MuscleTendonParams.from_columns(
        ["m"],
        max_isometric_force=[p["fmax"]],
        optimal_fiber_length=[p["lopt"]],
        tendon_slack_length=[p["lts"]],
        pennation_angle=[p["penn"]],
        damping=[p["damping"]],
        strength=[p["strength"]],
    )
    opts = MuscleTendonOptions(
        tendon="elastic" if elastic else "stiff", interpolation=kind, tolerance=1e-11
    )
    got = MuscleTendonUnits(params, opts).simulate(time, lmt[:, None], act[:, None], strict=True)
    np.testing.assert_allclose(got.fiber_length[:, 0], twin["length"], atol=1e-9)
    np.testing.assert_allclose(got.force[:, 0], twin["force"], atol=1e-5, rtol=1e-7)
    np.testing.assert_allclose(got.fiber_velocity[:, 0], twin["velocity"], atol=2e-7)
    np.testing.assert_allclose(got.tendon_strain[:, 0], twin["strain"], atol=1e-9)
    np.testing.assert_allclose(got.pennation[:, 0], twin["pennation"], atol=1e-9)


def test_ceinms_trace_slope_matches_dense_fmm() -> None:
    """CEINMS-RT's fibre velocity: slope at the newest point of an FMM spline (2..15 points)."""
    scratch = np.empty((5, kern.TRACE_SIZE))
    for n in range(1, kern.TRACE_SIZE + 1):
        t = np.cumsum(RNG.uniform(0.008, 0.012, n))
        y = 0.05 + 0.01 * np.sin(7 * t) + 1e-4 * RNG.standard_normal(n)
        got = kern._trace_slope(t, y, n, scratch)
        assert got == pytest.approx(ref.last_slope_fmm(t, y), rel=1e-8, abs=1e-10)


def test_ceinms_trace_weights_give_the_dense_fmm_slope() -> None:
    """The streaming step's shared weights (one set per frame for every muscle): the same end
    slope as the dense FMM spline, zero on constants, exact on cubics (FMM reproduces them)."""
    scratch = np.empty((4, kern.TRACE_SIZE))
    w = np.empty(kern.TRACE_SIZE)
    for n in range(2, kern.TRACE_SIZE + 1):
        t = np.cumsum(RNG.uniform(0.008, 0.012, n))
        y = 0.05 + 0.01 * np.sin(7 * t) + 1e-4 * RNG.standard_normal(n)
        kern._trace_weights(t, n, scratch, w)
        assert float(w[:n] @ y) == pytest.approx(ref.last_slope_fmm(t, y), rel=1e-8, abs=1e-10)
        assert abs(w[:n].sum()) < 1e-9
        cubic = 0.2 - 0.5 * t + 3.0 * t**2 - 4.0 * t**3
        exact = -0.5 + 6.0 * t[-1] - 12.0 * t[-1] ** 2
        if n >= 4:  # FMM's end conditions fit a cubic through four points
            assert float(w[:n] @ cubic) == pytest.approx(exact, rel=1e-7, abs=1e-9)


_TWIN_CURVES: dict[tuple[str, str], ref.Muscle] = {}


def _twin(p: dict, kind: str, tendon: str = "analytic") -> ref.Muscle:
    """``ref.Muscle(**p, kind=kind, tendon=tendon)`` with its curves built once per kind (the
    dense FMM solve is exact rational arithmetic: a tenth of a second each)."""
    base = _TWIN_CURVES.get((kind, tendon))
    if base is None:
        base = _TWIN_CURVES[(kind, tendon)] = ref.Muscle(**p, kind=kind, tendon=tendon)
    twin = copy.copy(base)
    twin.fmax = p["fmax"] * p.get("strength", 1.0)
    twin.lopt, twin.lts, twin.penn, twin.damping = p["lopt"], p["lts"], p["penn"], p["damping"]
    return twin


def _residual_args(p, a, lmt, l_prev, dt, bx, cf, sz, tmode=0):
    """The reciprocal arguments of ``_residual_k``/``_residual_d`` for the twin's parameters."""
    lopt, lts = p["lopt"], p["lts"]
    h = lopt * math.sin(p["penn"])
    return (lmt, a, l_prev, 1.0 / dt, 1.0 / lopt, 1.0 / lopt, lts, 1.0 / lts, h, p["damping"],
            1.0 / (10.0 * lopt), tmode, bx, cf, sz)  # fmt: skip


@pytest.mark.parametrize(("kind", "tendon"), [("pchip", "analytic"), ("fmm", "ceinms")])
def test_residual_slope_is_the_derivative_of_the_twin_residual(kind: str, tendon: str) -> None:
    """``_residual_d``: the value is the twin's residual, the slope its central difference
    (away from the velocity clamp, curve break points and the slack tendon, where the
    residual has kinks or jumps in curvature)."""
    curves = CurveSet.build(kind, tendon="ceinms" if tendon == "ceinms" else "analytic")
    bx, cf, sz = curves.packed()
    tmode = 1 if tendon == "ceinms" else 0
    k = np.int64(-1)
    n_checked = 0
    for _ in range(300):
        p = _random_muscle()
        twin = _twin(p, kind, tendon)
        a = RNG.uniform(0, 1)
        lmt = p["lts"] * (1 + RNG.uniform(0.0, 0.05)) + p["lopt"] * RNG.uniform(0.5, 1.4)
        length = p["lopt"] * RNG.uniform(0.5, 1.5)
        dt = float(RNG.choice([0.001, 0.01]))
        l_prev = length - p["lopt"] * RNG.uniform(-0.05, 0.05) * dt * 100
        args = _residual_args(p, a, lmt, l_prev, dt, bx, cf, sz, tmode)
        r, dr, *_ = kern._residual_d(length, *args, k, k, k, k)
        assert r == pytest.approx(twin.residual(length, lmt, a, l_prev, dt), abs=1e-12)
        step = 1e-7 * p["lopt"]
        lo, hi = length - step, length + step
        # Skip where a kink lies within the difference's reach.
        c = twin.cos_alpha(length)
        strains = [(lmt - x * twin.cos_alpha(x) - p["lts"]) / p["lts"] for x in (lo, hi)]
        knots = [*ref.ACTIVE[0], *ref.PASSIVE[0], *ref.VELOCITY[0]]
        near = any(
            min(u, w) <= kx <= max(u, w)
            for kx in knots
            for u, w in (
                (lo / p["lopt"], hi / p["lopt"]),
                ((lo - l_prev) / dt / p["lopt"] / 10, (hi - l_prev) / dt / p["lopt"] / 10),
            )
        )
        vt = (length - l_prev) / dt / p["lopt"] / 10
        kink_t = [0.0, 0.0127] + (list(ref.CEINMS_TENDON[0]) if tendon == "ceinms" else [])
        near |= any(min(strains) <= e <= max(strains) for e in kink_t) or abs(vt) >= 1 or c == 0
        if near:
            continue
        fd = (twin.residual(hi, lmt, a, l_prev, dt) - twin.residual(lo, lmt, a, l_prev, dt)) / (
            2 * step
        )
        assert dr == pytest.approx(fd, rel=1e-5, abs=1e-3)
        n_checked += 1
    assert n_checked > 200


@pytest.mark.parametrize("kind", ["pchip", "fmm"])
def test_newton_equilibrium_matches_brentq(kind: str) -> None:
    """Newton from a start near the root (as the warm-started frame has it: within a few
    tenths of a percent of L_opt) finds scipy's brentq root of the twin's residual to far
    below its tolerance, or says it did not (then the bracketing search runs)."""
    curves = CurveSet.build(kind)
    bx, cf, sz = curves.packed()
    n_checked = n_declined = 0
    for _ in range(300):
        p = _random_muscle()
        twin = _twin(p, kind)
        a = RNG.uniform(0, 1)
        lmt = p["lts"] * (1 + RNG.uniform(0.0, 0.05)) + p["lopt"] * RNG.uniform(0.5, 1.4)
        l_prev = p["lopt"] * RNG.uniform(0.6, 1.3)
        dt = 0.01
        expected = twin.equilibrium(lmt, a, l_prev, dt, xtol=1e-14)
        if expected is None:
            continue
        start = expected + p["lopt"] * RNG.uniform(-0.005, 0.005)
        root, ok, nev = kern._newton_equilibrium(
            start, 0.2 * p["lopt"], 2 * p["lopt"], 1e-8,
            *_residual_args(p, a, lmt, l_prev, dt, bx, cf, sz),
        )  # fmt: skip
        if not ok:
            n_declined += 1
            continue
        assert root == pytest.approx(expected, abs=1e-9)  # a tenth of the tolerance asked
        assert 1 <= nev <= kern.NEWTON_MAXITER
        n_checked += 1
    assert n_checked > 200 and n_declined < 0.05 * n_checked


def _count_evaluations(time, lmt, act, p, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Residual evaluations of each elastic solve of a trajectory (nmbc mode, tolerance 1e-8),
    and its fibre lengths: the kernels' Python bodies with every residual call counted."""
    import nmbc.muscle._kernels as mk

    units = MuscleTendonUnits(
        MuscleTendonParams.from_columns(
            ["m"], max_isometric_force=[p["fmax"]], optimal_fiber_length=[p["lopt"]],
            tendon_slack_length=[p["lts"]], pennation_angle=[p["penn"]], damping=[p["damping"]],
        ),
        MuscleTendonOptions(tendon="elastic", interpolation=kind, tolerance=1e-8),
    )  # fmt: skip
    P, opts, sets, (bx, cf, sz) = units._packed()
    calls = [0]
    counts: list[int] = []
    saved = dict(mk.__dict__)

    def counted(fn):
        def wrapper(*args):
            calls[0] += 1
            return fn(*args)

        return wrapper

    elastic_py = mk._elastic_length.py_func

    def elastic(*args):
        before = calls[0]
        out = elastic_py(*args)
        counts.append(calls[0] - before)
        return out

    swap = {"_residual_k": counted(mk._residual_k), "_elastic_length": elastic}
    for name in ("_brent_core", "_mtu_length", "_newton_equilibrium"):
        if name in saved:  # _newton_equilibrium: since issue 19 (third round)
            swap[name] = saved[name].py_func
    if "_residual_d" in saved:
        swap["_residual_d"] = counted(mk._residual_d)
    outs = [np.empty(time.size) for _ in range(6)]
    status = np.zeros(time.size, dtype=np.int64)
    try:
        mk.__dict__.update(swap)
        mk._muscle_trajectory.py_func(
            time, lmt, act, np.ascontiguousarray(P[:, 0]), opts, sets, bx, cf, sz,
            mk.no_trace_table(), np.int64(0), *outs, status,
        )  # fmt: skip
    finally:
        mk.__dict__.update({k: saved[k] for k in swap})
    assert not status.any()
    return np.array(counts), outs[1]


@pytest.mark.parametrize("kind", ["pchip", "fmm"])
def test_warm_started_solve_takes_few_residual_evaluations(kind: str) -> None:
    """A walking-like trial at 100 Hz: after the first (static) frame each solve starts from the
    previous frame's length and velocity; Newton from there takes at most 3.5 residual
    evaluations per frame on average (Brent from the warm-start bracket took 5.7 on walk36),
    and the fibre lengths are the twin's (brentq at 1e-14 m frame by frame, from the kernel's
    previous length) to 1e-9 m, a tenth of the 1e-8 m tolerance asked."""
    time = np.arange(300) * 0.01
    p = {"fmax": 1500.0, "lopt": 0.06, "lts": 0.25, "penn": 0.3, "damping": 0.3}
    lmt = 0.31 + 0.012 * np.sin(2 * np.pi * time)
    act = 0.05 + 0.6 * np.clip(np.sin(2 * np.pi * time - 0.5), 0, None) ** 2
    counts, lengths = _count_evaluations(time, lmt, act, p, kind)
    assert counts.size == time.size
    assert counts[1:].mean() <= 3.5, np.bincount(counts)
    twin = ref.Muscle(**p, kind=kind)
    # The first frame is Brent's (static, from the stiff-tendon length): within the tolerance.
    assert lengths[0] == pytest.approx(twin.equilibrium(lmt[0], act[0], xtol=1e-14), abs=1e-8)
    for i in range(1, time.size):  # the twin solved from the kernel's own previous length
        expected = twin.equilibrium(lmt[i], act[i], lengths[i - 1], 0.01, xtol=1e-14)
        assert lengths[i] == pytest.approx(expected, abs=1e-9), i
