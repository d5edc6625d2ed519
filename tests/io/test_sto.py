"""The .sto/.mot reader and writer against independent parses and hand-written files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lab_files import opensim45_coordinates_text
from nmbc.errors import DataError
from nmbc.io.sto import Table, canonical_label, is_speed_label, read_table, write_table


def _raw_numbers(path: Path) -> tuple[list[str], np.ndarray]:
    """Independent parse: numpy.loadtxt after the line 'endheader'."""
    lines = path.read_text().splitlines()
    end = next(i for i, s in enumerate(lines) if s.strip() == "endheader")
    k = end + 1
    while not lines[k].strip():
        k += 1
    labels = lines[k].split()
    return labels, np.loadtxt(path, skiprows=k + 1)


@pytest.mark.parametrize("name", ["ik.sto", "id.sto", "emgFilt.sto", "XLD.mot"])
def test_shared_trials_match_numpy_parse(walk36: Path, name: str) -> None:
    path = walk36 / name
    table = read_table(path)
    labels, raw = _raw_numbers(path)
    assert list(table.labels) == labels[1:]
    assert table.n_rows == raw.shape[0] == 6097
    np.testing.assert_array_equal(table.time, raw[:, 0])
    for c, lab in enumerate(table.labels):
        expected = raw[:, c + 1]
        if table.in_degrees_on_disk and lab in table.angular_columns:
            expected = np.deg2rad(expected)
        np.testing.assert_allclose(table.column(lab), expected, rtol=0, atol=1e-15)


def test_ik_angles_converted_translations_kept(walk36: Path) -> None:
    t = read_table(walk36 / "ik.sto")
    assert t.in_degrees_on_disk is True
    assert t.rate == pytest.approx(100.0)
    assert "ankle_angle_r" in t.angular_columns
    assert "pelvis_tx" not in t.angular_columns
    # knee flexion of gait2392 is negative, down to about -72 degrees in walking
    assert np.rad2deg(t.column("knee_angle_r").min()) == pytest.approx(-72, abs=8)
    # pelvis height in metres, not scaled by pi/180
    assert 0.8 < t.column("pelvis_ty").mean() < 1.1


STYLES = {
    "opensim4": """header
version=3
OpenSimVersion=4.5-2024-01-10-34fd6af
DataType=double
inDegrees=yes
endheader
time\t/jointset/ankle_r/ankle_angle_r/value\t/jointset/ankle_r/ankle_angle_r/speed\tpelvis_tx
0\t10\t1\t0.5
0.01\t20\t2\t0.6
""",
    "version1": """Coordinates
version=1
nRows=2
nColumns=4
inDegrees=yes

Units are S.I. units (second, meters, Newtons, ...)
Angles are in degrees.

endheader
time	ankle_angle_r	ankle_angle_r_speed	pelvis_tx
      0.00000000	     10.00000000	      1.00000000	      0.50000000
      0.01000000	     20.00000000	      2.00000000	      0.60000000
""",
    "ceinms": """Normalized EMG Linear Envelopes
nRows=2
nColumns=4

endheader
time	  ankle_angle_r	 ankle_angle_r_speed	 pelvis_tx	
0	  0.174532925199	  0.017453292520	  0.5	
0.01	  0.349065850399	  0.034906585040	  0.6	
""",
    "spaces": """title
inDegrees=no
endheader
time ankle_angle_r   ankle_angle_r_speed pelvis_tx
0   0.174532925199 0.017453292520    0.5
0.01 0.349065850399   0.034906585040 0.6
""",
}


@pytest.mark.parametrize("style", list(STYLES))
def test_header_styles(tmp_path: Path, style: str) -> None:
    p = tmp_path / "x.sto"
    p.write_text(STYLES[style])
    t = read_table(p)
    assert t.labels == ("ankle_angle_r", "ankle_angle_r_speed", "pelvis_tx")
    np.testing.assert_allclose(t.column("ankle_angle_r"), np.deg2rad([10, 20]), rtol=1e-11)
    np.testing.assert_allclose(t.column("ankle_angle_r_speed"), np.deg2rad([1, 2]), rtol=1e-10)
    np.testing.assert_allclose(t.column("pelvis_tx"), [0.5, 0.6])
    assert t.rate == pytest.approx(100.0)


def test_path_labels() -> None:
    assert canonical_label("/jointset/ankle_r/ankle_angle_r/value") == "ankle_angle_r"
    assert canonical_label("/jointset/knee_r/knee_angle_r/speed") == "knee_angle_r_speed"
    assert canonical_label("/forceset/soleus_r/activation") == "soleus_r_activation"
    assert canonical_label("  soleus_r ") == "soleus_r"


@pytest.mark.parametrize("style", ["opensim4", "version1", "ceinms"])
@pytest.mark.parametrize("degrees", [False, True])
def test_write_read_roundtrip(tmp_path: Path, style: str, degrees: bool) -> None:
    rng = np.random.default_rng(1)
    t = np.arange(50) / 100.0
    data = rng.normal(size=(50, 3))
    table = Table(t, data, ("ankle_angle_r", "knee_angle_r", "pelvis_ty"))
    p = write_table(tmp_path / f"{style}.sto", table, style=style, in_degrees=degrees, precision=17)
    back = read_table(p)
    np.testing.assert_allclose(back.data, data, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(back.time, t)
    if style != "ceinms":
        assert back.in_degrees_on_disk is degrees


def _bad(tmp_path: Path, text: str) -> DataError:
    p = tmp_path / "bad.sto"
    p.write_text(text)
    with pytest.raises(DataError) as info:
        read_table(p)
    assert str(p) in str(info.value)
    return info.value


GOOD_HEAD = "t\nversion=1\ninDegrees=no\nendheader\ntime\ta\tb\n"


def test_missing_endheader(tmp_path: Path) -> None:
    err = _bad(tmp_path, "t\nversion=1\ntime\ta\n0\t1\n")
    assert "endheader" in str(err)


def test_ragged_row(tmp_path: Path) -> None:
    err = _bad(tmp_path, GOOD_HEAD + "0\t1\t2\n0.01\t1\n")
    assert err.line == 7 and "ragged" in str(err)


def test_non_numeric(tmp_path: Path) -> None:
    err = _bad(tmp_path, GOOD_HEAD + "0\t1\t2\n0.01\t1\tabc\n")
    assert err.line == 7 and err.column == "b"


@pytest.mark.parametrize("cell", ["nan", "inf", "-inf", "NaN"])
def test_non_finite(tmp_path: Path, cell: str) -> None:
    err = _bad(tmp_path, GOOD_HEAD + f"0\t1\t2\n0.01\t{cell}\t2\n")
    assert err.line == 7 and err.column == "a"


def test_non_finite_allowed(tmp_path: Path) -> None:
    p = tmp_path / "ok.sto"
    p.write_text(GOOD_HEAD + "0\t1\t2\n0.01\tnan\t2\n")
    assert np.isnan(read_table(p, allow_nonfinite=True).column("a")[1])


@pytest.mark.parametrize(
    "times,kind", [(("0", "0"), "duplicated"), (("0.02", "0.01"), "decreasing")]
)
def test_bad_time(tmp_path: Path, times: tuple[str, str], kind: str) -> None:
    err = _bad(tmp_path, GOOD_HEAD + f"{times[0]}\t1\t2\n{times[1]}\t1\t2\n")
    assert kind in str(err) and err.line == 7 and err.column == "time"


def test_unknown_units(tmp_path: Path) -> None:
    err = _bad(tmp_path, "t\ninDegrees=maybe\nendheader\ntime\ta\n0\t1\n")
    assert "inDegrees" in str(err) and err.line == 2


def test_first_column_not_time(tmp_path: Path) -> None:
    err = _bad(tmp_path, "t\nendheader\nframe\ta\n0\t1\n")
    assert "time" in str(err)


def test_duplicated_labels(tmp_path: Path) -> None:
    err = _bad(tmp_path, "t\nendheader\ntime\ta\t/x/a/value\n0\t1\t2\n")
    assert "duplicated" in str(err)


def test_no_rows_and_ncolumns(tmp_path: Path) -> None:
    assert "no data rows" in str(_bad(tmp_path, "t\nendheader\ntime\ta\n"))
    assert "nColumns" in str(_bad(tmp_path, "t\nnColumns=x\nendheader\ntime\ta\n0\t1\n"))


def test_stale_ncolumns_is_read_by_the_labels_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # 32 labels + time under nColumns=40: OpenSim reads such a file by its label line.
    text, coords, _ = opensim45_coordinates_text(16)
    p = tmp_path / "coordinates.sto"
    p.write_text(text)
    with caplog.at_level("WARNING", logger="nmbc.io.sto"):
        t = read_table(p)
    assert t.n_columns == 32
    assert any("nColumns=40" in n and "33 columns" in n for n in t.notes)
    assert any("nColumns=40" in r.getMessage() and str(p) in r.getMessage() for r in caplog.records)
    _, raw = _raw_numbers(p)
    np.testing.assert_array_equal(t.data, raw[:, 1:])
    assert t.labels[::2] == tuple(coords)  # /value: the coordinate's own name
    assert t.labels[1::2] == tuple(f"{c}_speed" for c in coords)  # /speed: never the coordinate


def test_only_jointset_values_and_speeds_are_angles(tmp_path: Path) -> None:
    p = tmp_path / "states.sto"
    p.write_text(
        "states\nversion=3\ninDegrees=yes\nendheader\n"
        "time\t/jointset/ankle_r/ankle_angle_r/value\t/jointset/ankle_r/ankle_angle_r/speed"
        "\t/forceset/soleus_r/activation\t/forceset/soleus_r/fiber_length\n"
        "0\t10\t100\t0.5\t0.05\n0.01\t20\t200\t0.6\t0.06\n"
    )
    t = read_table(p)
    np.testing.assert_allclose(t.column("ankle_angle_r"), np.deg2rad([10, 20]), rtol=1e-12)
    np.testing.assert_allclose(t.column("ankle_angle_r_speed"), np.deg2rad([100, 200]))
    np.testing.assert_array_equal(t.column("soleus_r_activation"), [0.5, 0.6])
    np.testing.assert_array_equal(t.column("soleus_r_fiber_length"), [0.05, 0.06])
    assert t.angular_columns == ("ankle_angle_r", "ankle_angle_r_speed")
    assert [is_speed_label(s) for s in t.source_labels] == [False, True, False, False]


def test_missing_column_names_file(walk36: Path) -> None:
    t = read_table(walk36 / "ik.sto")
    with pytest.raises(DataError, match=r"ik\.sto.*column 'ankle_angle_x'"):
        t.column("ankle_angle_x")


def test_not_found_and_binary(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="not found"):
        read_table(tmp_path / "none.sto")
    p = tmp_path / "bin.sto"
    p.write_bytes(b"\xff\xfe\x00\x81endheader")
    with pytest.raises(DataError, match="not a text file"):
        read_table(p)
