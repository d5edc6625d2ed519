"""Issue 17's geometry path on a Rajagopal-style model built with OpenSim's API.

The model (``geometry_models.py``) has a walker knee with coupled translations, a patella
coordinate ``knee_angle_r_beta`` held to the knee by a ``CoordinateCouplerConstraint``, clamped
coordinates with the knee's default at its limit, a pelvis, a lumbar joint and an arm, wrapping,
a conditional point, a moving point in mid-path and a path whose two points meet (a kink). The
expected crossings come from anatomy, not from nmbc.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run
from nmbc.errors import DataError

osim = pytest.importorskip("opensim")

from geometry_models import EXPECTED_CROSSINGS, KINK_AT  # noqa: E402

import nmbc.io.osim.pose as osim_pose  # noqa: E402
from nmbc.geometry import Geometry  # noqa: E402
from nmbc.geometry.check import check_geometry  # noqa: E402
from nmbc.geometry.fit import fit  # noqa: E402
from nmbc.io.osim import PoseSetter, crossed_coordinates, describe_model, load_model  # noqa: E402

LENGTH_MM, ARM_MM = 0.1, 0.5  # the tolerances
ANKLE_MIN = -0.872665  # the model's ankle limit (−50°), where OpenSim's assembler moved it


class Recorder:
    """A progress callback that keeps what it is told."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, int, int]] = []

    def __call__(self, stage: str, done: int, total: int) -> None:
        self.calls.append((stage, done, total))

    def stages(self) -> dict[str, list[tuple[int, int]]]:
        out: dict[str, list[tuple[int, int]]] = {}
        for s, d, t in self.calls:
            out.setdefault(s, []).append((d, t))
        return out


def _assert_counts_complete(rec: Recorder) -> None:
    # Each run of a stage (a stage may run again, from 0) counts up to its total.
    for stage, seq in rec.stages().items():
        runs: list[list[tuple[int, int]]] = []
        for d, t in seq:
            if d == 0 or not runs:
                runs.append([])
            runs[-1].append((d, t))
        for r in runs:
            done = [d for d, _ in r]
            assert done == sorted(done), stage
            assert r[-1][0] == r[-1][1], (stage, r[-1])  # finished: done == total


# -- the premise ------------------------------------------------------------------------------


def test_opensim_assembler_moves_clamped_coordinates_at_their_limits(rajagopal_like) -> None:
    # What the issue saw, reproduced with OpenSim alone: values at a clamped limit come back
    # ~1e-5 rad inside, and the knee at its limit moves whatever coordinate is set.
    model = osim.Model(str(rajagopal_like))
    state = model.initSystem()
    cs = model.getCoordinateSet()
    cs.get("ankle_angle_r").setValue(state, ANKLE_MIN, True)
    assert cs.get("ankle_angle_r").getValue(state) - ANKLE_MIN > 1e-6
    cs.get("ankle_angle_r").setValue(state, 0.0, True)
    cs.get("pelvis_tx").setValue(state, 0.3, True)
    assert cs.get("knee_angle_r").getValue(state) > 1e-6  # the default is its limit, 0


# -- item 1: crossed coordinates --------------------------------------------------------------


@pytest.mark.parametrize("unclamp", [False, True])
def test_crossed_coordinates_follow_anatomy(rajagopal_like: Path, unclamp: bool) -> None:
    model, state = load_model(rajagopal_like, unclamp=unclamp)
    assert crossed_coordinates(model, state) == EXPECTED_CROSSINGS


@pytest.mark.slow  # every pose assembled by OpenSim with clamps: ~20 ms each
def test_crossings_robust_when_the_assembler_moves_the_knee(rajagopal_like, monkeypatch) -> None:
    # A model whose constraints only OpenSim's assembler can satisfy: every free coordinate is
    # a candidate and each clamped assembly moves the knee (at its limit) by ~1e-5 rad. The
    # spread tolerance, relative to the muscle's largest spread, is not fooled by that.
    monkeypatch.setattr(osim_pose, "coupler_chain", lambda model, state: None)
    model, state = load_model(rajagopal_like)  # clamped, as the file says
    names = ["gaslat_r", "vasint_r", "soleus_r"]
    assert crossed_coordinates(model, state, names) == {n: EXPECTED_CROSSINGS[n] for n in names}


def test_describe_model_and_inspect_json(capsys, rajagopal_like: Path) -> None:
    rec = Recorder()
    info = describe_model(rajagopal_like, progress=rec)
    assert {m.name: m.coordinates for m in info.muscles} == EXPECTED_CROSSINGS
    assert "crossed coordinates" in rec.stages()
    _assert_counts_complete(rec)
    code, out, err = run(capsys, "inspect", str(rajagopal_like), "--json")
    assert code == 0, err
    muscles = {m["name"]: tuple(m["coordinates"]) for m in json.loads(out)["muscles"]}
    assert muscles == EXPECTED_CROSSINGS
    coords = {c["name"]: c for c in json.loads(out)["coordinates"]}
    assert coords["knee_angle_r_beta"]["dependent"] is True


def test_coupler_poses_equal_opensims_assembler(rajagopal_like: Path) -> None:
    # The fast path (dependent = the coupler's function) against Model::assemble.
    model, state = load_model(rajagopal_like, unclamp=True)
    setter = PoseSetter(model, state, ["knee_angle_r", "ankle_angle_r"])
    assert setter.mode == "couplers"
    ref_model, ref_state = load_model(rajagopal_like, unclamp=True)
    cs, rcs = model.getCoordinateSet(), ref_model.getCoordinateSet()
    rng = np.random.default_rng(3)
    for knee, ankle in zip(rng.uniform(0, 2.0944, 20), rng.uniform(-0.8, 0.6, 20), strict=True):
        setter.set([knee, ankle])
        rcs.get("ankle_angle_r").setValue(ref_state, ankle, False)
        rcs.get("knee_angle_r").setValue(ref_state, knee, True)  # assembles
        ref_model.realizePosition(ref_state)
        # Within the assembler's own accuracy (1e-9 on the constraint).
        assert cs.get("knee_angle_r_beta").getValue(state) == pytest.approx(
            rcs.get("knee_angle_r_beta").getValue(ref_state), abs=1e-8
        )
        for m in ("vasint_r", "gaslat_r"):
            got = model.getMuscles().get(m).getLength(state)
            assert got == pytest.approx(
                ref_model.getMuscles().get(m).getLength(ref_state), abs=1e-9
            )


# -- items 1-3: fit with default ranges -------------------------------------------------------


@pytest.fixture(scope="module")
def fitted(rajagopal_like: Path):
    rec = Recorder()
    res = fit(rajagopal_like, ["vasint_r", "soleus_r", "mid_r"], validation_poses=200, progress=rec)
    return res, rec


def test_fit_default_ranges_right_axes_and_exact_limits(fitted) -> None:
    res, _ = fitted
    geo = res.geometry
    for m in ("vasint_r", "soleus_r", "mid_r"):
        assert geo.crossed(m) == EXPECTED_CROSSINGS[m]
    # The model's ranges, limits included (no abort, nothing nudged: poses are exact there).
    assert geo.ranges["knee_angle_r"] == (0.0, 2.0944)
    assert geo.ranges["ankle_angle_r"] == (ANKLE_MIN, 0.698132)
    assert res.notes == () and not res.misses
    assert "pelvis_tx" in geo.held_coordinates and "knee_angle_r_beta" not in geo.held_coordinates


def test_fit_meets_the_tolerance_on_other_poses(rajagopal_like: Path, fitted) -> None:
    res, _ = fitted
    assert all(v.tolerance_met for v in res.geometry.validation.values())
    report = check_geometry(rajagopal_like, res.geometry, n_poses=300, seed=5, effective=False)
    assert report.max_length_error_mm <= LENGTH_MM, report.to_json()
    assert report.max_moment_arm_error_mm <= ARM_MM, report.to_json()  # geometric


def test_fit_progress_counts(fitted) -> None:
    _, rec = fitted
    stages = rec.stages()
    assert "crossed coordinates" in stages and "breakpoints" in stages
    assert any(s.startswith("sampling ") for s in stages)
    assert any(s.startswith("checking ") for s in stages)
    _assert_counts_complete(rec)


@pytest.mark.slow  # every pose assembled by OpenSim with clamps: ~20 ms each
def test_nudge_inward_when_opensim_moves_a_range_end(rajagopal_like, monkeypatch) -> None:
    # With clamps and OpenSim's assembler (how poses were set before, and still for models
    # with constraints other than couplers) the ankle's lower limit cannot be reached: the
    # fit nudges it inward and says so instead of aborting.
    monkeypatch.setattr(osim_pose, "coupler_chain", lambda model, state: None)
    res = fit(
        rajagopal_like, ["soleus_r"], unclamp=False, tolerance=None, nodes=2,
        samples_per_interval=2, validation_poses=10,
    )  # fmt: skip
    lo, hi = res.geometry.ranges["ankle_angle_r"]
    assert ANKLE_MIN < lo < ANKLE_MIN + 0.01 * (hi - ANKLE_MIN)
    (note,) = [n for n in res.notes if n.startswith("ankle_angle_r:")]
    assert "nudged inward" in note and "OpenSim moved coordinate 'ankle_angle_r'" in note
    assert all("nudged inward" in n for n in res.notes)  # subtalar's limits too
    assert "nudged" in str(res.geometry.fit_info["notes"])


# -- item 3: to a tolerance, or a named miss -------------------------------------------------


def test_refinement_from_coarse_nodes_reaches_the_tolerance(rajagopal_like: Path) -> None:
    coarse = fit(rajagopal_like, ["vasint_r"], nodes=2, tolerance=None, validation_poses=50)
    refined = fit(rajagopal_like, ["vasint_r"], nodes=2, validation_poses=100)
    assert sum(coarse.geometry.spline("vasint_r").axes[0].intervals) == 2
    assert sum(refined.geometry.spline("vasint_r").axes[0].intervals) > 4
    for res, ok in ((coarse, False), (refined, True)):
        report = check_geometry(rajagopal_like, res.geometry, n_poses=200, seed=9, effective=False)
        met = report.max_length_error_mm <= LENGTH_MM and report.max_moment_arm_error_mm <= ARM_MM
        assert met is ok, report.to_json()
    assert refined.geometry.validation["vasint_r"].tolerance_met
    assert coarse.geometry.validation["vasint_r"].tolerance_met is None  # none was asked for


def test_a_kink_is_named_with_its_region_and_reason(rajagopal_like: Path) -> None:
    res = fit(rajagopal_like, ["kink_r"], validation_poses=100)
    (miss,) = res.misses
    assert (miss.muscle, miss.coordinate, miss.quantity) == ("kink_r", "knee_angle_r", "moment arm")
    lo, hi = miss.region["knee_angle_r"]
    assert lo - 0.01 < KINK_AT < hi + 0.01 and hi - lo < 0.05
    assert "kink_r-P1 and kink_r-P2 come within" in miss.reason
    assert not res.geometry.validation["kink_r"].tolerance_met


def test_cli_fit_miss_exits_3_and_writes_the_file(capsys, rajagopal_like, tmp_path) -> None:
    out = tmp_path / "kink.json"
    code, _, err = run(capsys, "geometry", "fit", str(rajagopal_like), "--muscles", "kink_r",
                       "--validation-poses", "200", "-o", str(out))  # fmt: skip
    assert code == 3 and err.count("\n") == 1
    assert "kink_r" in err and "knee_angle_r" in err and "come within" in err
    geo = Geometry.load(out)
    assert geo.fit_info["tolerance_met"] == "no: kink_r"
    assert geo.validation["kink_r"].tolerance_met is False


# -- item 4: geometric and effective moment arms, and a trial's poses -------------------------


def test_check_separates_opensims_effective_from_geometric(rajagopal_like, fitted) -> None:
    # mid_r runs through a moving point in mid-path: computeMomentArm is ~2 mm off −dL/dq
    # (OpenSim's, not the spline's error), which the check shows as such.
    res, _ = fitted
    rec = Recorder()
    report = check_geometry(rajagopal_like, res.geometry, n_poses=100, seed=2, progress=rec)
    knee = report.per_muscle["mid_r"].per_coordinate["knee_angle_r"]
    assert knee.max_geometric_error_mm < ARM_MM
    assert knee.max_effective_error_mm > 1.0
    assert knee.max_effective_minus_geometric_mm > 1.0
    sol = report.per_muscle["soleus_r"].per_coordinate["ankle_angle_r"]
    assert sol.max_effective_minus_geometric_mm < 1e-3  # a plain path: they agree
    js = report.to_json()
    assert js["max_effective_moment_arm_error_mm"] > 1.0 > js["max_moment_arm_error_mm"]
    assert set(js["per_muscle"]["mid_r"]["per_coordinate"]) == set(res.geometry.coordinate_names)
    _assert_counts_complete(rec)


def _write_ik(path: Path, names: list[str], rows_deg: np.ndarray) -> Path:
    lines = ["ik", "version=1", f"nRows={len(rows_deg)}", f"nColumns={len(names) + 1}",
             "inDegrees=yes", "endheader", "\t".join(["time", *names])]  # fmt: skip
    for i, r in enumerate(rows_deg):
        lines.append("\t".join([f"{0.01 * i:.3f}", *(f"{v:.8f}" for v in r)]))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_check_on_a_trials_poses(capsys, rajagopal_like, fitted, tmp_path) -> None:
    res, _ = fitted
    geo = res.geometry
    names = [*geo.coordinate_names, "pelvis_tx"]
    rng = np.random.default_rng(4)
    rows = np.column_stack([
        rng.uniform(0, 110, 12), rng.uniform(-40, 30, 12), rng.uniform(-15, 15, 12),
        np.zeros(12),
    ])  # fmt: skip
    rows[3, 1] = -70.0  # ankle outside the fitted range: left out and counted
    ik = _write_ik(tmp_path / "ik.sto", names, rows)
    path = tmp_path / "g.json"
    geo.save(path)
    code, out, err = run(capsys, "geometry", "check", str(rajagopal_like), str(path), "--poses",
                         "20", "--trial", str(ik), "--json")  # fmt: skip
    assert code == 0, err
    trial = json.loads(out)["trial"]
    assert trial["n_poses"] == 11 and trial["out_of_range_frames"] == 1
    assert trial["poses"] == str(ik)
    assert trial["max_moment_arm_error_mm"] < ARM_MM < trial["max_effective_moment_arm_error_mm"]
    code, _, err = run(capsys, "geometry", "check", str(rajagopal_like), str(path), "--trial",
                       str(tmp_path / "none.sto"))  # fmt: skip
    assert code == 2 and "trial file not found" in err


def test_trial_missing_a_coordinate_is_named(rajagopal_like, fitted, tmp_path) -> None:
    res, _ = fitted
    ik = _write_ik(tmp_path / "ik.sto", ["knee_angle_r"], np.zeros((3, 1)))
    with pytest.raises(DataError, match="ankle_angle_r"):
        check_geometry(rajagopal_like, res.geometry, n_poses=5, trial=ik)


# -- subject create: the geometry's DOFs; arguments checked before OpenSim --------------------


def test_subject_create_takes_the_geometrys_dofs(capsys, rajagopal_like, fitted, tmp_path) -> None:
    res, _ = fitted
    geo = tmp_path / "g.json"
    res.geometry.save(geo)
    out = tmp_path / "s.toml"
    code, stdout, err = run(capsys, "subject", "create", "--osim", str(rajagopal_like),
                            "--muscles", "vasint_r,soleus_r,mid_r", "--geometry", str(geo),
                            "--output", str(out), "--json")  # fmt: skip
    assert code == 0, err
    dofs = json.loads(stdout)["dofs"]
    assert dofs == {
        "knee_angle_r": ["vasint_r", "mid_r"],
        "ankle_angle_r": ["soleus_r"],
        "subtalar_angle_r": ["soleus_r"],
    }
    code, _, err = run(capsys, "subject", "create", "--osim", str(rajagopal_like), "--muscles",
                       "vasint_r", "--geometry", str(geo), "--dofs", "pelvis_tx", "-o",
                       str(out))  # fmt: skip
    assert code == 2 and "pelvis_tx" in err and "not a coordinate of the geometry" in err


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--tendon", "rubber"], "--tendon"),
        (["--muscles", "gaslat_r"], "no spline for gaslat_r"),
        (["--channel", "x=tibant_r"], "not among --muscles"),
        (["--geometry", "no_such_geometry"], "gait2392_lowerleg"),
    ],
)
def test_subject_create_argument_errors_before_opensim(rajagopal_like, fitted, tmp_path, args,
                                                      needle) -> None:  # fmt: skip
    # In a fresh process: the error comes before OpenSim is even imported.
    res, _ = fitted
    geo = tmp_path / "g.json"
    res.geometry.save(geo)
    base = {"--osim": str(rajagopal_like), "--muscles": "soleus_r", "--geometry": str(geo),
            "--output": str(tmp_path / "s.toml")}  # fmt: skip
    extra = []
    for i in range(0, len(args), 2):
        if args[i] in base:
            base[args[i]] = args[i + 1]
        else:
            extra += args[i : i + 2]
    argv = ["subject", "create", *[x for kv in base.items() for x in kv], *extra]
    code = (
        "import sys\nfrom nmbc.cli.app import main\ntry:\n    main(sys.argv[1:])\n"
        "except SystemExit as e:\n    print('exit', e.code, 'opensim' in sys.modules)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.stdout.strip() == "exit 2 False", proc.stdout + proc.stderr
    assert needle in proc.stderr and proc.stderr.count("\n") == 1


# -- the whole path through the CLI, default options (the one slow end-to-end check) ---------


@pytest.mark.slow
def test_cli_whole_path_on_a_rajagopal_like_model(capsys, rajagopal_like, tmp_path) -> None:
    geo = tmp_path / "leg.json"
    muscles = "gaslat_r,vasint_r,soleus_r,tibant_r"
    code, out, err = run(capsys, "geometry", "fit", str(rajagopal_like), "--muscles", muscles,
                         "-o", str(geo), "--json")  # fmt: skip
    assert code == 0, err
    info = json.loads(out)
    assert {m["name"]: tuple(m["coordinates"]) for m in info["muscles"]} == {
        m: EXPECTED_CROSSINGS[m] for m in muscles.split(",")
    }
    gas = next(m for m in info["muscles"] if m["name"] == "gaslat_r")
    knee_breaks = gas["breakpoints"]["knee_angle_r"]
    assert any(abs(b - 0.7854) < 1e-3 for b in knee_breaks)  # the conditional point switches
    code, out, err = run(capsys, "geometry", "check", str(rajagopal_like), str(geo), "--json")
    assert code == 0, err
    report = json.loads(out)
    assert report["max_length_error_mm"] <= LENGTH_MM
    assert report["max_moment_arm_error_mm"] <= ARM_MM
    subj = tmp_path / "s.toml"
    code, out, err = run(capsys, "subject", "create", "--osim", str(rajagopal_like), "--muscles",
                         muscles, "--geometry", str(geo), "-o", str(subj), "--json")  # fmt: skip
    assert code == 0, err
    assert set(json.loads(out)["dofs"]) == {"knee_angle_r", "ankle_angle_r", "subtalar_angle_r"}
    code, _, err = run(capsys, "subject", "check", str(subj))
    assert code == 0, err
    assert math.isfinite(report["max_effective_moment_arm_error_mm"])
