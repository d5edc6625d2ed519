"""Round trips with OpenSim's own reader and writer (opensim.TimeSeriesTable, STOFileAdapter)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nmbc.io.sto import Table, read_table, write_table

osim = pytest.importorskip("opensim", reason="needs the opensim extra")


def _osim_arrays(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    t = osim.TimeSeriesTable(str(path))
    labels = list(t.getColumnLabels())
    time = np.array(t.getIndependentColumn())
    data = t.getMatrix().to_numpy()
    return labels, time, data


@pytest.mark.parametrize("trial", ["walk36", "walk45"])
@pytest.mark.parametrize("name", ["ik.sto", "id.sto", "emgFilt.sto", "XLD.mot"])
def test_opensim_reads_what_we_read(lowerlimb: Path, trial: str, name: str) -> None:
    path = lowerlimb / trial / name
    ours = read_table(path)
    labels, time, data = _osim_arrays(path)
    assert labels == list(ours.source_labels)
    np.testing.assert_array_equal(time, ours.time)
    expected = data.copy()
    if ours.in_degrees_on_disk:
        for lab in ours.angular_columns:
            k = labels.index(lab)
            expected[:, k] = np.deg2rad(expected[:, k])
    np.testing.assert_allclose(ours.data, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("style", ["opensim4", "version1", "ceinms"])
def test_opensim_reads_what_we_write(walk36: Path, tmp_path: Path, style: str) -> None:
    ours = read_table(walk36 / "ik.sto")
    out = write_table(tmp_path / "ik.sto", ours, style=style, in_degrees=True, precision=16)
    labels, time, data = _osim_arrays(out)
    assert labels == list(ours.labels)
    np.testing.assert_allclose(time, ours.time, rtol=0, atol=1e-12)
    k = labels.index("ankle_angle_r")
    np.testing.assert_allclose(np.deg2rad(data[:, k]), ours.column("ankle_angle_r"), atol=1e-12)
    k = labels.index("pelvis_ty")
    np.testing.assert_allclose(data[:, k], ours.column("pelvis_ty"), atol=1e-12)


def test_we_read_what_opensim_writes(tmp_path: Path) -> None:
    table = osim.TimeSeriesTable()
    table.setColumnLabels(
        ["/jointset/ankle_r/ankle_angle_r/value", "/forceset/soleus_r/activation"]
    )
    rng = np.random.default_rng(3)
    values = rng.normal(size=(20, 2))
    for i in range(20):
        row = osim.RowVector(2)
        row[0], row[1] = values[i]
        table.appendRow(i * 0.005, row)
    table.addTableMetaDataString("inDegrees", "no")
    path = tmp_path / "moco.sto"
    osim.STOFileAdapter.write(table, str(path))
    ours = read_table(path)
    assert ours.labels == ("ankle_angle_r", "soleus_r_activation")
    np.testing.assert_allclose(ours.data, values, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(ours.time, np.arange(20) * 0.005, atol=1e-12)
    assert ours.metadata.get("version") == "3"


def test_opensim_reads_our_metadata(tmp_path: Path) -> None:
    t = Table(np.arange(3) / 10, np.ones((3, 1)), ("a",))
    out = write_table(tmp_path / "m.sto", t, metadata={"nmbc_lowpass_hz": "6"})
    table = osim.TimeSeriesTable(str(out))
    assert table.getTableMetaDataAsString("nmbc_lowpass_hz") == "6"


def test_a_stale_ncolumns_reads_as_opensim_reads_it(tmp_path: Path) -> None:
    # OpenSim 4.5-style version=3 coordinates: 32 path-style labels under nColumns=40.
    from lab_files import opensim45_coordinates_text

    text, _, _ = opensim45_coordinates_text(16)
    path = tmp_path / "coordinates.sto"
    path.write_text(text)
    labels, time, data = _osim_arrays(path)  # OpenSim reads it
    ours = read_table(path)
    assert labels == list(ours.source_labels) and len(labels) == 32
    np.testing.assert_array_equal(time, ours.time)
    np.testing.assert_allclose(ours.data, data, rtol=0, atol=1e-12)
