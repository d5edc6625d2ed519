"""Shipped geometries by name (``--geometry gait2392_lowerleg``, ``nmbc geometry list``)."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import pytest

from cli_runner import run
from nmbc.errors import DataError
from nmbc.geometry import Geometry
from nmbc.geometry.packaged import describe_packaged, packaged_geometries, resolve_geometry

FOLDER = Path(str(resources.files("nmbc") / "data" / "geometry"))


def test_names_resolve_to_the_shipped_files(tmp_path: Path, monkeypatch) -> None:
    shipped = packaged_geometries()
    assert set(shipped) == {p.stem for p in FOLDER.glob("*.json")} >= {
        "gait2392_lowerleg", "gait2392_ceinms11_r",
    }  # fmt: skip
    assert resolve_geometry("gait2392_lowerleg") == FOLDER / "gait2392_lowerleg.json"
    assert resolve_geometry("gait2392_lowerleg.json") == FOLDER / "gait2392_lowerleg.json"
    # A file of that name where the user is wins over the shipped one.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "gait2392_lowerleg.json").write_text("{}")
    assert resolve_geometry("gait2392_lowerleg.json") == Path("gait2392_lowerleg.json")
    with pytest.raises(DataError, match="gait2392_ceinms11_r, gait2392_lowerleg"):
        resolve_geometry("lowerleg")
    with pytest.raises(DataError, match="not found"):
        resolve_geometry(str(tmp_path / "sub" / "gait2392_lowerleg"))  # a path is not a name


def test_geometry_list(capsys) -> None:
    code, out, err = run(capsys, "geometry", "list", "--json")
    assert code == 0, err
    listed = {g["name"]: g for g in json.loads(out)}
    low = listed["gait2392_lowerleg"]
    geo = Geometry.load(FOLDER / "gait2392_lowerleg.json")  # the file itself, independently
    assert low["muscles"] == list(geo.muscle_names) and len(low["muscles"]) == 14
    assert low["coordinates"]["knee_angle_r"]["range"] == list(geo.ranges["knee_angle_r"])
    assert low["coordinates"]["knee_angle_r"]["range_deg"][0] == pytest.approx(-120.0, abs=0.01)
    assert Path(low["path"]) == FOLDER / "gait2392_lowerleg.json"
    assert {g.name for g in describe_packaged()} == set(listed)
    code, out, _ = run(capsys, "geometry", "list")
    assert code == 0 and "gait2392_lowerleg" in out and "soleus_r" in out


def test_show_and_check_by_name(capsys, gait2392: Path) -> None:
    code, out, err = run(capsys, "geometry", "show", "gait2392_ceinms11_r", "--json")
    assert code == 0, err
    assert len(json.loads(out)["muscles"]) == 11
    pytest.importorskip("opensim")
    code, out, err = run(capsys, "geometry", "check", str(gait2392), "gait2392_lowerleg",
                         "--poses", "5", "--no-effective", "--json")  # fmt: skip
    assert code == 0, err
    assert len(json.loads(out)["per_muscle"]) == 14


def test_subject_create_with_a_shipped_name(capsys, gait2392: Path, tmp_path: Path) -> None:
    pytest.importorskip("opensim")
    out = tmp_path / "s.toml"
    code, stdout, err = run(
        capsys, "subject", "create", "--osim", str(gait2392), "--muscles",
        "soleus_r,tib_ant_r,med_gas_r", "--geometry", "gait2392_lowerleg", "-o", str(out),
        "--json",
    )  # fmt: skip
    assert code == 0, err
    info = json.loads(stdout)
    assert Path(info["geometry"]).resolve() == (FOLDER / "gait2392_lowerleg.json").resolve()
    # The geometry holds ankle and knee (subtalar held): those are the DOFs.
    assert info["dofs"] == {
        "knee_angle_r": ["med_gas_r"],
        "ankle_angle_r": ["soleus_r", "tib_ant_r", "med_gas_r"],
    }
    code, _, err = run(capsys, "subject", "check", str(out))
    assert code == 0, err
