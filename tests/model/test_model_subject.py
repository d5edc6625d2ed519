"""Subject files: schema, errors that name the field, TOML round trip, CEINMS import."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nmbc.errors import ConfigError
from nmbc.model.ceinms import import_ceinms_subject, read_ceinms_max_emg
from nmbc.model.subject import Subject, load_subject, save_subject, subject_file


def minimal(**changes) -> dict:
    data = {
        "schema_version": 1,
        "name": "test",
        "geometry": "geo.json",
        "dofs": {"ankle_angle_r": ["soleus_r", "tib_ant_r"]},
        "channels": {"soleus": ["soleus_r"], "tib_ant": ["tib_ant_r"]},
        "muscles": {
            "soleus_r": {
                "max_isometric_force": 3549.0,
                "optimal_fiber_length": 0.05,
                "tendon_slack_length": 0.25,
                "pennation_angle": 0.436,
            },
            "tib_ant_r": {
                "max_isometric_force": 905.0,
                "optimal_fiber_length": 0.098,
                "tendon_slack_length": 0.223,
                "pennation_angle": 0.087,
            },
        },
    }
    data.update(changes)
    return data


def test_minimal_subject_defaults() -> None:
    s = Subject.from_dict(minimal())
    assert s.muscle_names == ("soleus_r", "tib_ant_r")
    p = s.params()
    assert p.damping.tolist() == [0.5, 0.5] and p.strength.tolist() == [1.0, 1.0]
    opts = s.options()
    assert opts.tendon == "elastic" and opts.interpolation == "pchip" and not opts.ceinms
    assert s.strength_groups() == {"soleus_r": ("soleus_r",), "tib_ant_r": ("tib_ant_r",)}


def test_round_trip_through_toml(tmp_path: Path) -> None:
    data = minimal()
    data["emg"] = {"mvc": {"soleus": 0.31, "tib_ant": 0.2}, "above_one": "clip",
                   "processing": {"highpass_hz": 20.0, "order": 2, "note": "é"}}  # fmt: skip
    data["model"] = {"mode": "ceinms-rt", "tendon": "stiff"}
    s = Subject.from_dict(data)
    p = save_subject(s, tmp_path / "s.toml", header="hello")
    back = load_subject(p)
    assert back.data == s.data
    assert "# rad (24.98 deg)" in p.read_text()
    np.testing.assert_allclose(back.mvc(), [0.31, 0.2])


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        ({"schema_version": 3}, r"schema_version.*(got 3)"),
        ({"colour": "red"}, r"colour: Extra inputs are not permitted"),
        ({"dofs": {"ankle_angle_r": ["soleus_r", "gastroc"]}}, r"dofs.ankle_angle_r.*gastroc"),
        ({"channels": {"soleus": ["soleus_r"]}}, r"no channel drives tib_ant_r"),
        ({"emg": {"mvc": {"vastus": 1.0}}}, r"emg.mvc.vastus"),
        ({"emg": {"above_one": "maybe"}}, r"emg.above_one.*'maybe'"),
        ({"model": {"tendon": "rubber"}}, r"model.tendon.*'rubber'"),
    ],
)
def test_errors_name_the_field_and_value(change: dict, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        Subject.from_dict(minimal(**change), "s.toml")


def test_muscle_field_errors() -> None:
    data = minimal()
    data["muscles"]["soleus_r"]["pennation_angle"] = 25.0  # degrees by mistake
    with pytest.raises(ConfigError, match=r"muscles.soleus_r.pennation_angle.*(got 25.0)"):
        Subject.from_dict(data, "s.toml")
    data = minimal()
    data["muscles"]["tib_ant_r"]["shape_factor"] = -4
    with pytest.raises(ConfigError, match=r"muscles.tib_ant_r.shape_factor"):
        Subject.from_dict(data)
    data = minimal()
    del data["muscles"]["tib_ant_r"]["max_isometric_force"]
    with pytest.raises(ConfigError, match=r"muscles.tib_ant_r.max_isometric_force: Field required"):
        Subject.from_dict(data)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_subject(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("schema_version = 1\nname = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_subject(bad)


def test_mixing_is_the_mean_of_channels() -> None:
    data = minimal()
    data["channels"] = {"a": ["soleus_r", "tib_ant_r"], "b": ["tib_ant_r"]}
    W = Subject.from_dict(data).mixing()
    np.testing.assert_allclose(W, [[1.0, 0.0], [0.5, 0.5]])


def test_import_ceinms_rt_subject(lowerlimb: Path, tmp_path: Path) -> None:
    xml = lowerlimb / "model" / "subjectCalibrated_ceinms.xml"
    s = import_ceinms_subject(xml, tmp_path / "geo.json", tmp_path / "sub" / "s.toml")
    assert s.data.geometry == "../geo.json"
    # The returned subject resolves that relative path as the file it is written to would,
    # wherever the caller's working directory is.
    assert s.geometry_path == tmp_path / "geo.json"
    assert len(s.muscle_names) == 11 and s.muscle_names[0] == "semimem_r"
    sol = s.data.muscles["soleus_r"]
    assert sol.pennation_angle == pytest.approx(math.radians(24.9999998282))
    assert sol.strength == pytest.approx(0.50000658823958)
    assert sol.optimal_fiber_length == pytest.approx(0.0511703542155837)
    assert s.data.channels["vas_med_r"] == ["vas_med_r", "vas_int_r"]
    assert s.data.channels["vas_lat_r"] == ["vas_lat_r", "vas_int_r"]
    assert s.data.dofs["hip_flexion_r"] == ["rect_fem_r", "bifemlh_r", "semimem_r"]
    groups = s.strength_groups()
    assert set(groups["med_gas_r_group"]) == {"med_gas_r", "lat_gas_r", "soleus_r"}
    opts = s.options()
    assert opts.ceinms and opts.tendon == "stiff" and opts.optimal_fiber_length_shift == 0.15
    assert s.data.curves is None  # the paper's points: nothing extra stored
    W = s.mixing()
    assert W[s.muscle_names.index("vas_int_r")].tolist().count(0.5) == 2


CEINMS09 = """<?xml version="1.0"?>
<subject>
  <mtuDefault><emDelay>0.015</emDelay><percentageChange>0.15</percentageChange>
    <damping>0.1</damping></mtuDefault>
  <mtuSet>
    <mtu><name>soleus_r</name><c1>-0.4</c1><c2>-0.6</c2><shapeFactor>-1.2</shapeFactor>
      <optimalFibreLength>0.05</optimalFibreLength><pennationAngle>0.436</pennationAngle>
      <tendonSlackLength>0.25</tendonSlackLength><maxIsometricForce>3549</maxIsometricForce>
      <strengthCoefficient>1.1</strengthCoefficient></mtu>
    <mtu><name>tib_ant_r</name><emDelay>0.03</emDelay><c1>-0.5</c1><c2>-0.5</c2>
      <shapeFactor>-0.5</shapeFactor><optimalFibreLength>0.098</optimalFibreLength>
      <pennationAngle unit="deg">5</pennationAngle><tendonSlackLength>0.223</tendonSlackLength>
      <maxIsometricForce>905</maxIsometricForce><strengthCoefficient>1.0</strengthCoefficient>
    </mtu>
  </mtuSet>
  <dofSet><dof><name>ankle_angle_r</name><mtuNameSet>tib_ant_r soleus_r</mtuNameSet></dof></dofSet>
</subject>
"""


def test_import_ceinms_09_dialect(tmp_path: Path) -> None:
    xml = tmp_path / "old.xml"
    xml.write_text(CEINMS09)
    s = import_ceinms_subject(xml, tmp_path / "g.json", tmp_path / "s.toml", mode="nmbc")
    sol, tib = s.data.muscles["soleus_r"], s.data.muscles["tib_ant_r"]
    assert sol.pennation_angle == pytest.approx(0.436)  # rad by default in this dialect
    assert tib.pennation_angle == pytest.approx(math.radians(5))
    assert sol.delay == 0.015 and tib.delay == 0.03
    assert sol.c1 == -0.4 and sol.damping == 0.1
    assert s.data.channels == {"soleus_r": ["soleus_r"], "tib_ant_r": ["tib_ant_r"]}


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("<subject><mtuSet>", "not valid XML"),
        ("<model/>", "root element"),
        ("<subject><dofSet/></subject>", "no <muscles>"),
        (CEINMS09.replace("<maxIsometricForce>905</maxIsometricForce>", ""),
         r"muscles.tib_ant_r: missing <maxIsometricForce>"),
        (CEINMS09.replace(">3549<", ">lots<"), r"muscles.soleus_r.maxIsometricForce: 'lots'"),
        (CEINMS09.replace("tib_ant_r soleus_r", "tib_ant_r gastroc"), "gastroc"),
    ],
)  # fmt: skip
def test_import_malformed_xml(tmp_path: Path, text: str, pattern: str) -> None:
    xml = tmp_path / "bad.xml"
    xml.write_text(text)
    with pytest.raises(ConfigError, match=pattern):
        import_ceinms_subject(xml, tmp_path / "g.json")


def test_read_max_emg(reference: Path) -> None:
    peaks = read_ceinms_max_emg(reference / "config" / "executionEMG.xml", ["a", "b"])
    assert peaks == {"a": 1.0, "b": 1.0}


def test_subject_file_builder_validates() -> None:
    with pytest.raises(ConfigError, match="optimal_fiber_length"):
        subject_file(
            "x",
            "g.json",
            {"m": {"max_isometric_force": 1, "optimal_fiber_length": -1, "tendon_slack_length": 0.2,
                   "pennation_angle": 0}},
            {"q": ["m"]},
            {"m": ["m"]},
        )  # fmt: skip


def test_saving_elsewhere_keeps_the_geometry_file(tmp_path: Path) -> None:
    # a subject read from a file has its geometry relative to that file; saved in another
    # folder, the written path must still name the same geometry file
    (tmp_path / "shared").mkdir()
    geometry = tmp_path / "shared" / "geo.json"
    geometry.write_text("{}")
    data = minimal()
    data["geometry"] = "../shared/geo.json"
    first = save_subject(Subject.from_dict(data), tmp_path / "subjects" / "a.toml")
    loaded = load_subject(first)
    assert loaded.geometry_path == geometry
    moved = save_subject(loaded, tmp_path / "elsewhere" / "deeper" / "b.toml")
    again = load_subject(moved)
    assert again.geometry_path == geometry
    assert again.data.geometry == "../../shared/geo.json"
