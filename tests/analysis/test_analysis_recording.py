"""Recording and conditions readers: contents, and errors that name the file and the field."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from nmbc.analysis.recording import load_conditions, load_recording
from nmbc.errors import DataError
from nmbc.io.sto import Table, read_table, write_table


@pytest.fixture
def rec_copy(synth_dirs: list[Path], tmp_path: Path) -> Path:
    dst = tmp_path / "rec"
    shutil.copytree(synth_dirs[0], dst)
    return dst


def test_load_recording_contents(synth_dirs: list[Path]) -> None:
    rec = load_recording(synth_dirs[0])
    assert rec.subject == "S1" and rec.exo_condition == "assisted"
    assert rec.meta.support_ratio == pytest.approx(0.6)
    assert rec.meta.info == {"synthetic": True, "seed": 100}
    assert {"knee_angle_r", "knee_angle_l", "ankle_angle_r"} <= set(rec.angles.names)
    assert set(rec.torque_biological.names) == {"ankle_angle_r", "ankle_angle_l"}
    assert rec.muscle_forces is not None and "soleus_r" in rec.muscle_forces.names
    assert [s.kind for s in rec.segments] == [
        "condition",
        "transition",
        "condition",
        "transition",
        "condition",
    ]
    ang = read_table(synth_dirs[0] / "angles.sto")
    np.testing.assert_array_equal(rec.angles["knee_angle_r"], ang.column("knee_angle_r"))


def test_degrees_on_disk_and_moment_suffix(rec_copy: Path) -> None:
    ang = read_table(rec_copy / "angles.sto")
    write_table(rec_copy / "angles.sto", ang, in_degrees=True)
    bio = read_table(rec_copy / "torque_biological.sto")
    write_table(
        rec_copy / "torque_biological.sto",
        Table(bio.time, bio.data, tuple(f"{n}_moment" for n in bio.labels)),
    )
    rec = load_recording(rec_copy)
    np.testing.assert_allclose(rec.angles["knee_angle_r"], ang.column("knee_angle_r"), atol=1e-7)
    assert "ankle_angle_r" in rec.torque_biological.names


@pytest.mark.parametrize("missing", ["angles.sto", "emg.sto", "torque_exo.sto"])
def test_missing_file_is_named(rec_copy: Path, missing: str) -> None:
    (rec_copy / missing).unlink()
    with pytest.raises(DataError, match=missing):
        load_recording(rec_copy)


def test_missing_meta_points_to_gait(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"recording\.toml is missing.*nmbc gait"):
        load_recording(tmp_path)
    with pytest.raises(DataError, match="not found"):
        load_recording(tmp_path / "nope")


def test_missing_columns_are_named(rec_copy: Path) -> None:
    exo = read_table(rec_copy / "torque_exo.sto")
    write_table(rec_copy / "torque_exo.sto", Table(exo.time, exo.data, ("hip_r", "hip_l")))
    with pytest.raises(DataError, match=r"torque_exo\.sto.*ankle_angle_r"):
        load_recording(rec_copy)


def test_missing_knee_is_named(rec_copy: Path) -> None:
    ang = read_table(rec_copy / "angles.sto")
    write_table(rec_copy / "angles.sto", ang.select(["ankle_angle_r", "ankle_angle_l"]))
    with pytest.raises(DataError, match=r"angles\.sto.*knee_angle_r"):
        load_recording(rec_copy)


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ('subject = "S1"\nsupport_ratio = 1.5\nexo_condition = "assisted"\n', "support_ratio"),
        ('subject = "S1"\nsupport_ratio = 0.5\nexo_condition = "on"\n', "exo_condition"),
        ('subject = "S1"\nsupport_ratio = 0.5\n', "exo_condition"),
        (
            'subject = "S1"\nsupport_ratio = 0.5\nexo_condition = "assisted"\nspeed = 2\n',
            "speed",
        ),
        ("subject = \n", "TOML"),
    ],
)
def test_bad_meta(rec_copy: Path, toml: str, needle: str) -> None:
    (rec_copy / "recording.toml").write_text(toml)
    with pytest.raises(DataError, match=needle) as exc:
        load_recording(rec_copy)
    assert "recording.toml" in str(exc.value)


def test_conditions_file(tmp_path: Path) -> None:
    p = tmp_path / "c.csv"
    p.write_text(
        '# protocol\nstart_s,end_s,label,kind\n0,60,"0.5 m/s, 0 %",condition\n'
        "60,80,up,transition\n\n80,140,0.7 m/s,condition\n"
    )
    segs = load_conditions(p)
    assert [(s.start, s.end, s.label, s.kind) for s in segs] == [
        (0, 60, "0.5 m/s, 0 %", "condition"),
        (60, 80, "up", "transition"),
        (80, 140, "0.7 m/s", "condition"),
    ]


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("start,end_s,label,kind\n", "start_s"),
        ("start_s,end_s,label,kind\n0,x,a,condition\n", "line 2"),
        ("start_s,end_s,label,kind\n10,5,a,condition\n", "after start_s"),
        ("start_s,end_s,label,kind\n0,5,a,rest\n", "kind"),
        ("start_s,end_s,label,kind\n0,5,a,condition\n4,9,b,condition\n", "overlap"),
        ("start_s,end_s,label,kind\n0,5,a,condition\n5,9,a,transition\n", "both"),
        ("start_s,end_s,label,kind\n0,5,a\n", "fields"),
        ("", "empty"),
    ],
)
def test_bad_conditions(tmp_path: Path, body: str, needle: str) -> None:
    p = tmp_path / "c.csv"
    p.write_text(body)
    with pytest.raises(DataError, match=needle) as exc:
        load_conditions(p)
    assert str(p) in str(exc.value)


def test_conditions_override(rec_copy: Path, tmp_path: Path) -> None:
    p = tmp_path / "one.csv"
    p.write_text("start_s,end_s,label,kind\n0,50,all,condition\n")
    rec = load_recording(rec_copy, conditions=p)
    assert [s.label for s in rec.segments] == ["all"]


def test_one_meaning_per_name_with_the_former_names_deprecated(synth_dirs: list[Path]) -> None:
    # nmbc.runtime has its own Recording and the virtual protocol its own Segment: the
    # analysis's are WalkingRecording and ConditionSpan; the old names still work, warning.
    import nmbc.analysis as analysis
    from nmbc.analysis.recording import ConditionSpan, WalkingRecording

    rec = load_recording(synth_dirs[0])
    assert type(rec) is WalkingRecording
    assert all(type(s) is ConditionSpan for s in rec.segments)
    with pytest.warns(DeprecationWarning, match="Recording is now WalkingRecording"):
        assert analysis.Recording is WalkingRecording
    with pytest.warns(DeprecationWarning, match="Segment is now ConditionSpan"):
        from nmbc.analysis.recording import Segment
    assert Segment is ConditionSpan
    with pytest.raises(AttributeError, match=r"'nmbc\.analysis' has no attribute 'Nope'"):
        _ = analysis.Nope
