"""``nmbc subject create|import-ceinms|check``, ``nmbc estimate`` and ``nmbc evaluate``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run
from nmbc.cli.app import main
from nmbc.io.sto import read_table

ELEVEN = ("tib_ant_r,soleus_r,med_gas_r,lat_gas_r,rect_fem_r,vas_med_r,vas_int_r,vas_lat_r,"
          "bifemlh_r,semimem_r,bifemsh_r")  # fmt: skip


@pytest.fixture(scope="module")
def imported(lowerlimb_module: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The person's calibrated CEINMS-RT subject with CEINMS-RT's own splines, via the CLI."""
    from shared_data import REFERENCE, need

    ref = need(REFERENCE)
    folder = tmp_path_factory.mktemp("subject")
    geo = folder / "geo.json"
    subj = folder / "cal.toml"
    xml = lowerlimb_module / "model" / "subjectCalibrated_ceinms.xml"
    for args in (
        ["geometry", "import-ceinms", str(ref / "config" / "SplineCoeff"), "--output", str(geo)],
        ["subject", "import-ceinms", str(xml), "--geometry", str(geo), "--output", str(subj)],
    ):  # fmt: skip
        try:
            main(args)
        except SystemExit as exc:
            assert not exc.code, args
    return subj


@pytest.fixture(scope="module")
def lowerlimb_module() -> Path:
    from shared_data import LOWERLIMB, need

    return need(LOWERLIMB)


def test_subject_check_json(capsys, imported: Path) -> None:
    code, out, err = run(capsys, "subject", "check", str(imported), "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["valid"] and len(info["muscles"]) == 11
    assert info["channels"]["vas_med_r"] == ["vas_med_r", "vas_int_r"]
    assert info["model"]["mode"] == "ceinms-rt" and info["model"]["tendon"] == "stiff"


def _ceinms_rt_fit(walk36: Path, tendon_file: str) -> tuple[float, float]:
    """R² and RMSE of CEINMS-RT's own ankle torque against walk36's ID, on the frames it kept.

    Computed from CEINMS-RT's output file at full precision rather than taken from its README's
    rounded figures (R² 0.50, 0.28: rounded by ±0.005, as large as the tolerance).
    """
    from shared_data import REFERENCE, need

    ours = read_table(walk36 / "id.sto")
    theirs = read_table(need(REFERENCE / f"ceinms_walk36_{tendon_file}_Torque.sto"))
    _, i, j = np.intersect1d(
        np.round(ours.time, 6), np.round(theirs.time, 6), return_indices=True
    )  # CEINMS-RT drops a few frames between its threads: align on time
    y = ours.data[i, ours.labels.index("ankle_angle_r_moment")]
    y_hat = theirs.data[j, theirs.labels.index("ankle_angle_r")]
    r2 = 1.0 - np.sum((y - y_hat) ** 2) / np.sum((y - y.mean()) ** 2)
    return float(r2), float(np.sqrt(np.mean((y - y_hat) ** 2)))


def test_evaluate_reproduces_ceinms_rt_figures(capsys, imported: Path, walk36: Path) -> None:
    """CEINMS-RT on walk36: stiff ankle R² 0.500, RMSE 20.78 N·m; elasticBiSec 0.275, 25.03."""
    for tendon, tendon_file in (("stiff", "stiff"), ("elastic", "elasticBiSec")):
        r2, rmse = _ceinms_rt_fit(walk36, tendon_file)
        code, out, err = run(capsys, "evaluate", str(imported), str(walk36), "--tendon", tendon,
                             "--json")  # fmt: skip
        assert code == 0, err
        ankle = json.loads(out)["dofs"]["ankle_angle_r"]
        assert ankle["n_frames"] == 6097
        # nmbc reproduces CEINMS-RT's torque frame by frame (tests/model); what is left is the
        # frame CEINMS-RT dropped and its solver tolerances: 1.4e-4 in R², 0.004 N·m measured.
        assert ankle["r2"] == pytest.approx(r2, abs=0.002)
        assert ankle["rmse_nm"] == pytest.approx(rmse, abs=0.05)


def test_estimate_writes_sto_and_evaluate_agrees(capsys, imported, walk36, tmp_path) -> None:
    out_dir = tmp_path / "est"
    spec = f"{walk36}@19:24"
    code, out, err = run(capsys, "estimate", str(imported), spec, "--output", str(out_dir),
                         "--tendon", "elastic", "--stiffness", "--json")  # fmt: skip
    assert code == 0, err
    summary = json.loads(out)
    assert summary["failed_frames"] == 0 and summary["frames"] == 500
    for name in ("torques.sto", "muscle_forces.sto", "fiber_lengths.sto", "tendon_strains.sto",
                 "joint_stiffness.sto", "status.sto"):  # fmt: skip
        assert (out_dir / name).is_file(), name
    tq = read_table(out_dir / "torques.sto")
    forces = read_table(out_dir / "muscle_forces.sto")
    assert set(tq.labels) == {"ankle_angle_r", "knee_angle_r", "hip_flexion_r"}
    assert forces.data.min() >= 0 and forces.data.max() > 500
    # R² and RMSE recomputed here from the written torques and the trial's id.sto.
    code, out, err = run(capsys, "evaluate", str(imported), spec, "--tendon", "elastic", "--json")
    assert code == 0, err
    got = json.loads(out)["dofs"]["ankle_angle_r"]
    ident = read_table(walk36 / "id.sto")
    rows = np.searchsorted(ident.time, tq.time - 1e-9)
    ref = ident.column("ankle_angle_r_moment")[rows]
    est = tq.column("ankle_angle_r")
    r2 = 1 - np.sum((est - ref) ** 2) / np.sum((ref - ref.mean()) ** 2)
    assert got["n_frames"] == 500
    assert got["r2"] == pytest.approx(r2, abs=1e-6)
    assert got["rmse_nm"] == pytest.approx(np.sqrt(np.mean((est - ref) ** 2)), rel=1e-6)


def test_subject_create_from_osim(capsys, gait2392: Path, tmp_path: Path) -> None:
    pytest.importorskip("opensim")
    from importlib import resources

    geo = resources.files("nmbc") / "data" / "geometry" / "gait2392_ceinms11_r.json"
    out = tmp_path / "s.toml"
    code, stdout, err = run(
        capsys, "subject", "create", "--osim", str(gait2392), "--muscles", ELEVEN,
        "--geometry", str(geo), "--channel", "vas=vas_med_r,vas_int_r,vas_lat_r",
        "--channel", "rest=tib_ant_r,soleus_r,med_gas_r,lat_gas_r,rect_fem_r,bifemlh_r,"
        "semimem_r,bifemsh_r", "--output", str(out), "--json",
    )  # fmt: skip
    assert code == 0, err
    info = json.loads(stdout)
    assert info["dofs"]["ankle_angle_r"] == ["tib_ant_r", "soleus_r", "med_gas_r", "lat_gas_r"]
    code, stdout, err = run(capsys, "subject", "check", str(out), "--json")
    assert code == 0, err
    text = out.read_text()
    assert "max_isometric_force = 3549.0" in text  # soleus_r in gait2392.osim


def test_bad_subject_names_the_field(capsys, tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text('schema_version = 1\nname = "x"\ngeometry = "g.json"\n[dofs]\nankle_angle_r = '
                 '["soleus_r"]\n[channels]\nsol = ["soleus_r"]\n[muscles.soleus_r]\n'
                 "max_isometric_force = -5\noptimal_fiber_length = 0.05\n"
                 "tendon_slack_length = 0.25\npennation_angle = 0.4\n")  # fmt: skip
    code, _out, err = run(capsys, "subject", "check", str(p))
    assert code == 2
    assert "muscles.soleus_r.max_isometric_force" in err and "Traceback" not in err


def test_failed_equilibria_are_reported_and_strict_fails(capsys, imported, walk36, tmp_path):
    """A soleus tendon far shorter than its unit (slack length 0.05 m of a ~0.3 m unit) is
    stretched beyond anything the fibre can balance in [0.2, 2] L_opt: no equilibrium exists.
    The frames are counted and flagged (stiff-tendon fallback); --strict makes it exit 3."""
    text = imported.read_text()
    start = text.index("[muscles.soleus_r]")
    line = text.index("tendon_slack_length", start)
    end = text.index("\n", line)
    bad = tmp_path / imported.name
    bad.write_text(text[:line] + "tendon_slack_length = 0.05" + text[end:])
    (tmp_path / "geo.json").symlink_to(imported.parent / "geo.json")
    spec = f"{walk36}@19:20"
    args = ["estimate", str(bad), spec, "--tendon", "elastic", "--mode", "nmbc"]
    code, out, err = run(capsys, *args, "--output", str(tmp_path / "o"), "--json")
    assert code == 0, err
    summary = json.loads(out)
    assert summary["failed_frames"] == 100
    assert summary["failures"] == {"soleus_r": {"no_bracket": 100}}
    status = read_table(tmp_path / "o" / "status.sto")
    assert np.all(status.column("soleus_r") == 1) and np.all(status.column("tib_ant_r") == 0)
    code, out, err = run(capsys, *args, "--output", str(tmp_path / "o2"), "--strict")
    assert code == 3
    assert "soleus_r" in err and "Traceback" not in err


def test_import_ceinms_takes_a_shipped_geometry_name(capsys, lowerlimb_module, tmp_path) -> None:
    """``--geometry gait2392_ceinms11_r`` resolves to the shipped file, as ``subject create``."""
    from nmbc.geometry.packaged import packaged_geometries

    xml = lowerlimb_module / "model" / "subjectCalibrated_ceinms.xml"
    out = tmp_path / "cal.toml"
    code, _, err = run(capsys, "subject", "import-ceinms", str(xml), "--geometry",
                       "gait2392_ceinms11_r", "--output", str(out), "--json")  # fmt: skip
    assert code == 0, err
    code, text, err = run(capsys, "subject", "check", str(out), "--json")
    assert code == 0, err
    shipped = packaged_geometries()["gait2392_ceinms11_r"]
    assert Path(json.loads(text)["geometry"]).resolve() == shipped.resolve()
    code, _, err = run(capsys, "subject", "import-ceinms", str(xml), "--geometry", "no_such_geo",
                       "--output", str(tmp_path / "x.toml"))  # fmt: skip
    assert code == 2 and "gait2392_lowerleg" in err
