"""Fitting and checking against OpenSim on a small model built with OpenSim's API (conftest)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nmbc.errors import ConfigError, DataError

osim = pytest.importorskip("opensim")

from nmbc.geometry.check import check_geometry  # noqa: E402
from nmbc.geometry.fit import fit_geometry  # noqa: E402
from nmbc.io.osim import load_model  # noqa: E402

LENGTH_MM, ARM_MM = 0.1, 0.5  # the targets


@pytest.fixture(scope="module")
def fitted(test_leg: Path):
    # Small grids: the coupler constraint makes OpenSim assemble every pose (a few ms each).
    return fit_geometry(
        test_leg, ["quad", "biart", "gastro", "mover"], nodes=8, samples_per_interval=2
    )


def test_crossed_coordinates_come_from_the_model(fitted) -> None:
    assert fitted.crossed("quad") == ("knee_ang",)  # through the coupled patella only
    assert fitted.crossed("biart") == ("hip_flex", "knee_ang")
    assert fitted.crossed("gastro") == ("knee_ang", "ankle_ang")
    assert fitted.crossed("mover") == ("knee_ang",)
    assert "patella_ang" not in fitted.coordinate_names  # dependent: follows the knee
    assert fitted.held_coordinates == {"toe_ang": 0.0}
    lo, hi = fitted.ranges["knee_ang"]
    assert (lo, hi) == (-2.0, 0.15)  # the model's range by default


def test_breakpoints_at_conditional_switch_and_moving_point_knots(fitted) -> None:
    knee = fitted.spline("gastro").axes[0]
    assert len(knee.interior_breaks) == 1
    # OpenSim activates the point for knee ≥ range_min − 1e-5: the break is where it switches.
    assert knee.interior_breaks[0] == pytest.approx(-0.9, abs=2e-5)
    assert "ConditionalPathPoint gastro-cond" in knee.reasons[0]
    mover = fitted.spline("mover").axes[0]
    assert mover.interior_breaks == pytest.approx((-1.2, -0.5, 0.0, 0.002))
    assert all("MovingPathPoint mover-moving" in r for r in mover.reasons)
    assert fitted.spline("quad").axes[0].interior_breaks == ()


def test_check_against_opensim_meets_targets(test_leg: Path, fitted) -> None:
    report = check_geometry(test_leg, fitted, n_poses=500, seed=1)
    assert report.n_poses == 500
    assert report.max_length_error_mm <= LENGTH_MM, report.to_json()
    assert report.max_moment_arm_error_mm <= ARM_MM, report.to_json()  # geometric
    assert report.max_effective_moment_arm_error_mm <= ARM_MM, report.to_json()
    assert set(report.per_muscle) == {"quad", "biart", "gastro", "mover"}


def test_coupled_patella_is_honoured(test_leg: Path, fitted) -> None:
    # With the patella held at 0 instead of following the knee, the quadriceps would be
    # centimetres off: the spline must follow the assembled (coupled) model.
    model, state = load_model(test_leg)
    cs = model.getCoordinateSet()
    knee, patella = cs.get("knee_ang"), cs.get("patella_ang")
    quad = model.getMuscles().get("quad")
    knee.setValue(state, -1.2, True)
    model.realizePosition(state)
    coupled = quad.getLength(state)
    assert patella.getValue(state) == pytest.approx(0.1 * 1.44 - 0.72, abs=1e-8)
    patella.setValue(state, 0.0, False)
    model.realizePosition(state)
    uncoupled = quad.getLength(state)
    assert abs(coupled - uncoupled) > 5e-3
    q = np.zeros((1, len(fitted.coordinate_names)))
    q[0, fitted.coordinate_names.index("knee_ang")] = -1.2
    assert fitted.evaluate(q).length("quad")[0] == pytest.approx(coupled, abs=1e-7)


def test_without_the_breakpoint_the_jump_spoils_the_fit(test_leg: Path, fitted) -> None:
    # The trap of issue 3, on the test model: one smooth spline across the jump rings (a fixed
    # grid: refining could only crowd intervals around the jump).
    plain = fit_geometry(
        test_leg, ["gastro"], nodes=8, samples_per_interval=2, split_at_switches=False,
        tolerance=None,
    )  # fmt: skip
    bad = check_geometry(test_leg, plain, n_poses=200, seed=2)
    good = check_geometry(test_leg, fitted.subset(["gastro"]), n_poses=200, seed=2)
    assert bad.max_length_error_mm > 10 * LENGTH_MM
    assert bad.max_moment_arm_error_mm > 2 * ARM_MM
    assert good.max_length_error_mm < LENGTH_MM and good.max_moment_arm_error_mm < ARM_MM


def test_four_coordinates(test_leg: Path) -> None:
    # Sub-ranges keep the 4-D grid small (7⁴ poses, each assembled because of the coupler).
    ranges = {"hip_flex": (0.0, 0.6), "knee_ang": (-1.0, -0.4), "ankle_ang": (-0.3, 0.3),
              "toe_ang": (0.0, 0.5)}  # fmt: skip
    geo = fit_geometry(test_leg, ["long"], ranges=ranges, nodes=3, samples_per_interval=2)
    assert geo.crossed("long") == ("hip_flex", "knee_ang", "ankle_ang", "toe_ang")
    assert geo.spline("long").coefficients.shape == (6, 6, 6, 6)
    report = check_geometry(test_leg, geo, n_poses=200, seed=3)
    assert report.max_length_error_mm <= LENGTH_MM, report.to_json()
    assert report.max_moment_arm_error_mm <= ARM_MM, report.to_json()


def test_coordinate_subset_and_user_range(test_leg: Path) -> None:
    geo = fit_geometry(
        test_leg,
        ["biart", "gastro"],
        coordinates=["knee_ang"],
        ranges={"knee_ang": (math.radians(-100), 0.0)},
        ranges_in_degrees=False,
        nodes=12,
    )
    assert geo.crossed("biart") == ("knee_ang",) and geo.crossed("gastro") == ("knee_ang",)
    assert geo.ranges["knee_ang"] == pytest.approx((math.radians(-100), 0.0))
    assert geo.held_coordinates["hip_flex"] == 0.0 and geo.held_coordinates["ankle_ang"] == 0.0
    report = check_geometry(test_leg, geo, n_poses=200, seed=4)  # others held as in the fit
    assert report.max_moment_arm_error_mm <= ARM_MM
    deg = fit_geometry(
        test_leg, ["biart"], coordinates=["knee_ang"], ranges={"knee_ang": (-100.0, 0.0)},
        ranges_in_degrees=True, nodes=4,
    )  # fmt: skip
    assert deg.ranges["knee_ang"] == pytest.approx((math.radians(-100), 0.0))


def test_check_sub_range(test_leg: Path, fitted) -> None:
    report = check_geometry(test_leg, fitted, n_poses=20, ranges={"knee_ang": (-1.0, -0.5)})
    assert report.ranges["knee_ang"] == (-1.0, -0.5)
    with pytest.raises(ConfigError, match="inside the fitted range"):
        check_geometry(test_leg, fitted, n_poses=20, ranges={"knee_ang": (-3.0, 0.0)})
    with pytest.raises(ConfigError, match="not a coordinate of the geometry"):
        check_geometry(test_leg, fitted, n_poses=20, ranges={"toe_ang": (0.0, 0.1)})


@pytest.mark.parametrize(
    "kwargs,error,needle",
    [
        ({"muscles": ["nope"]}, DataError, "muscle 'nope' is not in model"),
        ({"muscles": ["quad"], "coordinates": ["nope"]}, DataError, "coordinate 'nope'"),
        ({"muscles": ["quad"], "coordinates": ["patella_ang"]}, DataError, "dependent"),
        ({"muscles": ["quad"], "coordinates": ["hip_flex"]}, DataError, "crosses no free"),
        ({"muscles": ["quad"], "ranges": {"hip_flex": (0, 1)}}, ConfigError, "no fitted muscle"),
        ({"muscles": ["quad"], "ranges": {"knee_ang": (1, 0)}}, ConfigError, "min < max"),
        ({"muscles": ["quad"], "nodes": 0}, ConfigError, "nodes"),
        ({"muscles": ["quad"], "nodes": {"toe_ang": 3}}, ConfigError, "not fitted"),
        ({"muscles": []}, ConfigError, "no muscles"),
    ],
)
def test_fit_errors(test_leg: Path, kwargs: dict, error: type, needle: str) -> None:
    muscles = kwargs.pop("muscles")
    with pytest.raises(error, match=needle):
        fit_geometry(test_leg, muscles, **kwargs)


def test_missing_model_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="model file not found"):
        fit_geometry(tmp_path / "none.osim", ["quad"])
