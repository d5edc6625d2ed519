"""Issue 3's targets on gait2392 (committed files vs OpenSim) and CEINMS-RT cross-checks."""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from nmbc.geometry import Geometry
from nmbc.geometry.ceinms import read_ceinms_splines
from nmbc.io.sto import read_table

pytestmark = pytest.mark.validation

DATA = resources.files("nmbc") / "data" / "geometry"
LENGTH_MM, ARM_MM = 0.1, 0.5  # issue 3 (CEINMS's own test: 1 mm and 5 mm)
# Walking ranges of the issue: ankle −30..+30°, knee 0..100° flexion (negative in gait2392).
WALKING = {
    **{f"ankle_angle_{s}": (math.radians(-30), math.radians(30)) for s in "rl"},
    **{f"knee_angle_{s}": (math.radians(-100), 0.0) for s in "rl"},
}


def _geo(name: str) -> Geometry:
    return Geometry.load(str(DATA / name))


@pytest.fixture(scope="module")
def check():
    pytest.importorskip("opensim")
    from nmbc.geometry.check import check_geometry

    return check_geometry


@pytest.mark.parametrize("ranges", ["walking", "fitted"])
def test_lowerleg_targets(gait2392: Path, check, ranges: str) -> None:
    geo = _geo("gait2392_lowerleg.json")
    sub = WALKING if ranges == "walking" else None
    report = check(gait2392, geo, n_poses=500, seed=11, ranges=sub)
    assert len(report.per_muscle) == 14
    assert report.max_length_error_mm <= LENGTH_MM, report.to_json()
    assert report.max_moment_arm_error_mm <= ARM_MM, report.to_json()


def test_ceinms11_targets(gait2392: Path, check) -> None:
    report = check(gait2392, _geo("gait2392_ceinms11_r.json"), n_poses=500, seed=12)
    assert report.max_length_error_mm <= LENGTH_MM, report.to_json()
    assert report.max_moment_arm_error_mm <= ARM_MM, report.to_json()


def test_gastrocnemius_at_its_conditional_switch(gait2392: Path) -> None:
    # The trap: poses within 1e-8..1e-2 rad of the switch at −45° on both sides.
    pytest.importorskip("opensim")
    from nmbc.io.osim import PoseSetter, load_model

    geo = _geo("gait2392_lowerleg.json").subset(["med_gas_r", "lat_gas_r"])
    knee = geo.spline("med_gas_r").axes[0]
    b = knee.interior_breaks[0]
    rng = np.random.default_rng(4)
    n = 80
    q = np.empty((n, 2))
    q[:, 0] = b + rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-8, -2, n)
    q[:, 1] = rng.uniform(-0.5, 0.5, n)
    out = geo.evaluate(q)
    model, state = load_model(gait2392)
    setter = PoseSetter(model, state, list(geo.coordinate_names), geo.held_coordinates)
    coords = [model.getCoordinateSet().get(c) for c in geo.coordinate_names]
    for k, name in enumerate(geo.muscle_names):
        mus = model.getMuscles().get(name)
        for i in range(n):
            setter.set(q[i])
            assert abs(mus.getLength(state) - out.lengths[i, k]) * 1e3 < LENGTH_MM
            for j, c in enumerate(coords):
                ref = mus.computeMomentArm(state, c)
                assert abs(ref - out.moment_arms[i, k, j]) * 1e3 < ARM_MM


def test_the_trap_is_real_without_the_breakpoint(gait2392: Path, check) -> None:
    from nmbc.geometry.fit import fit_geometry

    kw = dict(coordinates=["knee_angle_r", "ankle_angle_r"], ranges=WALKING, nodes=24)
    kw["ranges"] = {k: v for k, v in WALKING.items() if k.endswith("_r")}
    plain = fit_geometry(gait2392, ["med_gas_r"], split_at_switches=False, tolerance=None, **kw)
    split = fit_geometry(gait2392, ["med_gas_r"], **kw)
    bad = check(gait2392, plain, n_poses=500, seed=5)
    good = check(gait2392, split, n_poses=500, seed=5)
    assert bad.max_moment_arm_error_mm > ARM_MM  # rings around the jump
    assert good.max_moment_arm_error_mm < ARM_MM / 5
    assert good.max_length_error_mm < LENGTH_MM / 10


def test_ceinms_coefficients_reproduce_ceinmsrt_outputs(reference: Path, walk36: Path) -> None:
    # Our kernel evaluating CEINMS-RT's own spline coefficients gives CEINMS-RT's lmt/ma files.
    geo = read_ceinms_splines(reference / "config" / "SplineCoeff")
    ik = read_table(walk36 / "ik.sto")
    out = geo.evaluate(np.column_stack([ik.column(c) for c in geo.coordinate_names]))
    rec = reference / "walk36_stiff_fullrecord"
    lmt = read_table(rec / "lmt.sto")
    rows = np.searchsorted(ik.time, lmt.time)
    np.testing.assert_allclose(ik.time[rows], lmt.time, atol=1e-9)
    for m in lmt.labels:
        np.testing.assert_allclose(out.length(m)[rows], lmt.column(m), atol=1e-9)
    for c in geo.coordinate_names:
        ma = read_table(rec / f"ma_{c}.sto")
        rows = np.searchsorted(ik.time, ma.time)
        for m in ma.labels:
            np.testing.assert_allclose(out.moment_arm(m, c)[rows], ma.column(m), atol=1e-9)


def test_fitted_geometry_against_ceinmsrt_on_walk36(reference: Path, walk36: Path) -> None:
    # A cross-check, not ground truth: CEINMS-RT's 9-node interpolating splines (full model
    # ranges) differ from ours by CEINMS's own errors. Within CEINMS's test tolerances.
    geo = _geo("gait2392_ceinms11_r.json")
    ik = read_table(walk36 / "ik.sto")
    out = geo.evaluate(np.column_stack([ik.column(c) for c in geo.coordinate_names]))
    assert not out.out_of_range.any()
    rec = reference / "walk36_stiff_fullrecord"
    lmt = read_table(rec / "lmt.sto")
    rows = np.searchsorted(ik.time, lmt.time)
    for m in lmt.labels:
        assert np.abs(out.length(m)[rows] - lmt.column(m)).max() < 1e-3
    for c in geo.coordinate_names:
        ma = read_table(rec / f"ma_{c}.sto")
        rows = np.searchsorted(ik.time, ma.time)
        for m in ma.labels:
            d = np.abs(out.moment_arm(m, c)[rows] - ma.column(m))
            assert d.max() < 5e-3, (m, c, d.max())
            if c == "ankle_angle_r":  # ankle moment arms: no kinks in walking, agree closely
                assert d.max() < 2e-4, (m, d.max())


@pytest.mark.slow
def test_peronei_over_the_model_ranges_meet_the_tolerance(gait2392: Path, check) -> None:
    # Issue 17 item 3: with the defaults (every crossed coordinate, the model's ±90° ankle and
    # subtalar ranges) the peronei were 12.7 mm off about the subtalar angle: the segment from
    # the tibia to the calcaneus shrinks to < 1 mm near subtalar −40° (a near-kink). Refined to
    # the tolerance, on 500 random poses the fit does not see.
    from nmbc.geometry.fit import fit

    res = fit(gait2392, ["per_long_r", "per_brev_r"])
    assert not res.misses, [m.message() for m in res.misses]
    geo = res.geometry
    assert geo.ranges["subtalar_angle_r"] == pytest.approx((-math.pi / 2, math.pi / 2), abs=1e-6)
    report = check(gait2392, geo, n_poses=500, seed=0, effective=False)
    assert report.max_length_error_mm <= LENGTH_MM, report.to_json()
    assert report.max_moment_arm_error_mm <= ARM_MM, report.to_json()
