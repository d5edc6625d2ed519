"""``nmbc subject check`` opens the geometry (issue 17 item 10, issue 15 item 8): a missing
geometry file, garbage JSON, or DOFs or muscles the geometry lacks are errors naming them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from cli_runner import run
from nmbc.errors import ConfigError
from nmbc.model.subject import check_geometry, load_subject

PACKAGED = Path(__file__).resolve().parents[2] / "src" / "nmbc" / "data"
GEOMETRY = PACKAGED / "geometry" / "gait2392_lowerleg.json"


def _subject(tmp_path: Path, geometry: str, dofs: str = "ankle_angle_r", muscle: str = "soleus_r"):
    text = f"""schema_version = 1
name = "chk"
geometry = "{geometry}"
[dofs]
{dofs} = ["{muscle}"]
[channels]
soleus = ["{muscle}"]
[muscles.{muscle}]
max_isometric_force = 3549.0
optimal_fiber_length = 0.05
tendon_slack_length = 0.25
pennation_angle = 0.4
"""
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_valid_subject_and_geometry(capsys, tmp_path: Path) -> None:
    shutil.copy(GEOMETRY, tmp_path / "geo.json")  # a geometry beside the subject, as users keep it
    p = _subject(tmp_path, "geo.json")
    info = check_geometry(load_subject(p))
    assert "soleus_r" in info["muscles"] and "ankle_angle_r" in info["coordinates"]
    code, out, err = run(capsys, "subject", "check", str(p), "--json")
    assert code == 0, err
    assert json.loads(out)["geometry_file"]["path"] == str(tmp_path / "geo.json")


@pytest.mark.parametrize(
    ("kind", "match"),
    [
        ("missing", r"s\.toml: geometry: file not found: .*nothere\.json"),
        ("garbage", r"s\.toml: geometry: .*garbage\.json: not a JSON geometry file"),
        ("schema", r"s\.toml: geometry: .*schema\.json: invalid geometry file"),
        ("dof", r"s\.toml: geometry .*geo\.json: DOFs hip_flexion_r are not coordinates of it"),
        ("muscle", r"s\.toml: geometry .*geo\.json: muscles glmax1_r have no path in it"),
    ],
)
def test_check_names_what_is_wrong_with_the_geometry(
    capsys, tmp_path: Path, kind: str, match: str
) -> None:
    shutil.copy(GEOMETRY, tmp_path / "geo.json")
    (tmp_path / "garbage.json").write_text("{not json")
    (tmp_path / "schema.json").write_text('{"muscles": []}')
    p = {
        "missing": lambda: _subject(tmp_path, "nothere.json"),
        "garbage": lambda: _subject(tmp_path, "garbage.json"),
        "schema": lambda: _subject(tmp_path, "schema.json"),
        "dof": lambda: _subject(tmp_path, "geo.json", dofs="hip_flexion_r"),
        "muscle": lambda: _subject(tmp_path, "geo.json", muscle="glmax1_r"),
    }[kind]()
    with pytest.raises(ConfigError, match=match):
        check_geometry(load_subject(p))
    code, out, err = run(capsys, "subject", "check", str(p))
    assert code == 2 and len(err.strip().splitlines()) == 1 and "valid" not in out
