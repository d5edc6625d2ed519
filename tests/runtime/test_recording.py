"""Recording: round trip, torn ends, damage, kill -9, export to .sto."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
import zlib
from pathlib import Path

import numpy as np
import pytest

from nmbc.errors import DataError
from nmbc.io.sto import read_table
from nmbc.runtime.recording import (
    MAGIC,
    MAGIC_V1,
    RecordingWriter,
    export_recording,
    read_recording,
    read_stream,
)

ROOT = Path(__file__).resolve().parents[2]


def _write(path: Path, n: int = 500, k: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    ts = 10.0 + np.arange(n) * 0.001
    vals = rng.normal(size=(n, k))
    with RecordingWriter(path, {"subject": "s1", "support_ratio": 0.4}) as w:
        s = w.add_stream("angles", ["a", "b", "c"][:k], kind="input", nominal_rate=1000.0)
        for i in range(n):
            s.append(ts[i], ts[i] + 0.0002, vals[i])
        w.event("fault", 10.2, cause="stream_silent", stream="emg", detail="x")
    return ts, vals


def test_round_trip(tmp_path):
    ts, vals = _write(tmp_path / "r")
    r = read_recording(tmp_path / "r", verify_all=True)
    s = r["angles"]
    assert s.channel_names == ("a", "b", "c")
    assert s.kind == "input" and s.nominal_rate == 1000.0
    np.testing.assert_array_equal(s.timestamp, ts)
    np.testing.assert_array_equal(s.clock, ts + 0.0002)
    np.testing.assert_array_equal(s.values, vals)  # bit-exact float64
    assert s.dropped_records == 0 and s.dropped_bytes == 0
    assert r.session["subject"] == "s1" and "ended" in r.session
    assert r.faults == [
        {"event": "fault", "time": 10.2, "cause": "stream_silent", "stream": "emg", "detail": "x"}
    ]
    with pytest.raises(DataError, match="no stream 'emg'"):
        r["emg"]


@pytest.mark.parametrize("cut", [1, 7, 20, 31])
def test_torn_last_record_dropped(tmp_path, cut):
    _ts, vals = _write(tmp_path / "r", n=100)
    f = tmp_path / "r" / "angles.rec"
    data = f.read_bytes()
    f.write_bytes(data[:-cut])  # a partial write at the end
    s = read_stream(f)
    assert s.n_records == 99
    np.testing.assert_array_equal(s.values, vals[:99])
    assert s.dropped_bytes == s_record_size(s) - cut


def s_record_size(s) -> int:
    return 8 + 8 + 8 + 8 * len(s.channel_names) + 4


def test_garbage_tail_dropped(tmp_path):
    _ts, _vals = _write(tmp_path / "r", n=100)
    f = tmp_path / "r" / "angles.rec"
    size = s_record_size(read_stream(f))
    with f.open("ab") as fh:
        fh.write(b"\x00" * size * 2)  # blocks allocated but never written (power cut)
    s = read_stream(f)
    assert s.n_records == 100 and s.dropped_records == 2


def test_damage_in_the_middle_is_an_error(tmp_path):
    _write(tmp_path / "r", n=200)
    f = tmp_path / "r" / "angles.rec"
    data = bytearray(f.read_bytes())
    size = s_record_size(read_stream(f))
    header = len(data) - 200 * size
    data[header + 10 * size + 30] ^= 0xFF  # a value byte of record 10
    f.write_bytes(bytes(data))
    assert read_stream(f, verify_all=False).n_records == 200  # the tail's checksums only...
    with pytest.raises(DataError, match="record 10 is damaged"):
        read_stream(f)  # ...every checksum by default (issue 15 #6)
    data[header + 20 * size] ^= 0x01  # the sequence number of record 20
    f.write_bytes(bytes(data))
    with pytest.raises(DataError, match="record 20 has sequence number"):
        read_stream(f, verify_all=False)


def test_malformed_files(tmp_path):
    with pytest.raises(DataError, match="recording folder not found"):
        read_recording(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no stream files"):
        read_recording(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.rec").write_bytes(b"hello world, not a recording")
    with pytest.raises(DataError, match="bad magic"):
        read_recording(bad)
    for magic, crc in (
        (MAGIC_V1, b""),
        (MAGIC, zlib.crc32(b"\x03\0\0\0{x}").to_bytes(4, "little")),
    ):
        (bad / "x.rec").write_bytes(magic + (100).to_bytes(4, "little") + crc + b"{")
        with pytest.raises(DataError, match="cut short"):
            read_recording(bad)
        (bad / "x.rec").write_bytes(magic + (3).to_bytes(4, "little") + crc + b"{x}")
        with pytest.raises(DataError, match="unreadable stream header"):
            read_recording(bad)


def test_events_torn_last_line_tolerated(tmp_path):
    _write(tmp_path / "r")
    ev = tmp_path / "r" / "events.jsonl"
    ev.write_bytes(ev.read_bytes() + b'{"event": "fault", "ti')
    assert len(read_recording(tmp_path / "r").events) == 1
    ev.write_bytes(b'{"event": "st\n' + ev.read_bytes())
    with pytest.raises(DataError, match="line 1"):
        read_recording(tmp_path / "r")


def test_refuses_to_overwrite(tmp_path):
    _write(tmp_path / "r")
    with pytest.raises(DataError, match="already holds a recording"):
        RecordingWriter(tmp_path / "r")


def test_writer_validates_streams(tmp_path):
    with RecordingWriter(tmp_path / "r") as w:
        s = w.add_stream("x", ["a"], kind="output")
        with pytest.raises(ValueError, match="added twice"):
            w.add_stream("x", ["a"], kind="output")
        with pytest.raises(ValueError, match="letters"):
            w.add_stream("../evil", ["a"], kind="output")
        with pytest.raises(ValueError, match="kind"):
            w.add_stream("y", ["a"], kind="sideways")
        with pytest.raises(ValueError, match="expected 1 values"):
            s.append(0.0, 0.0, np.zeros(2))


def test_concurrent_appends_keep_order(tmp_path):
    # The loop appends while the writer thread drains: nothing lost, nothing reordered.
    n = 20000
    with RecordingWriter(tmp_path / "r", flush_interval=0.001) as w:
        s = w.add_stream("x", ["v"], kind="output")
        for i in range(n):
            s.append(float(i), 0.0, np.array([float(i)]))
            if i % 1000 == 0:
                time.sleep(0.002)
    r = read_stream(tmp_path / "r" / "x.rec", verify_all=True)
    np.testing.assert_array_equal(r.values[:, 0], np.arange(n, dtype=float))


_CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from nmbc.runtime.recording import RecordingWriter
    w = RecordingWriter(sys.argv[1], {"subject": "kill-test"})
    s = w.add_stream("command", ["ankle_angle_r", "ankle_angle_l"], kind="output",
                     nominal_rate=1000.0)
    print("ready", flush=True)
    i = 0
    next_t = time.monotonic()
    while True:
        now = time.monotonic()
        s.append(now, now, np.array([float(i), -float(i)]))
        i += 1
        next_t += 0.001
        d = next_t - time.monotonic()
        if d > 0:
            time.sleep(d)
    """
)


@pytest.mark.slow
@pytest.mark.parametrize("run_s", [1.0])
def test_kill_9_loses_at_most_100_ms(tmp_path, run_s):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    p = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(tmp_path / "rec")],
        stdout=subprocess.PIPE,
        env=env,
    )
    try:
        assert p.stdout.readline().strip() == b"ready"
        time.sleep(run_s)
        killed_at = time.monotonic()  # CLOCK_MONOTONIC is shared by all processes
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL
    r = read_recording(tmp_path / "rec", verify_all=True)
    s = r["command"]
    assert s.n_records > 0.5 * run_s * 1000
    lost = killed_at - s.clock[-1]
    print(f"kill -9 after {run_s} s: {lost * 1e3:.1f} ms lost")
    assert lost <= 0.100, f"{lost * 1e3:.1f} ms lost"
    # What is there is intact: values follow the record numbers.
    np.testing.assert_array_equal(s.values[:, 0], np.arange(s.n_records, dtype=float))
    assert "ended" not in r.session  # it never closed


def test_export_to_sto(tmp_path):
    t0 = 500.0
    with RecordingWriter(
        tmp_path / "r", {"subject": "/data/S1/subj.toml", "support_ratio": 0.3}
    ) as w:
        ang = w.add_stream("angles", ["ankle_angle_r", "knee_angle_r"], kind="input")
        emg = w.add_stream("emg", ["soleus_r"], kind="input")
        exc = w.add_stream("excitations", ["soleus_r"], kind="output")
        bio = w.add_stream("torque_biological", ["ankle_angle_r", "knee_angle_r"], kind="output")
        cmd = w.add_stream("command", ["ankle_angle_r"], kind="output")
        for i in range(50):
            t = t0 + 0.01 * i
            ang.append(t, t, np.array([0.1 * i, -0.2]))
            emg.append(t - 0.005, t, np.array([0.5]))
            exc.append(t - 0.005, t, np.array([0.25]))
            bio.append(t, t + 0.001, np.array([-i, 1.0]))
        for i in range(500):
            cmd.append(t0 + 0.001 * i + 0.0012, 0.0, np.array([-0.1 * i]))
        cmd.append(t0 + 0.0012, 0.0, np.array([9.0]))  # out of order: dropped on export
    cond = tmp_path / "conditions.csv"
    cond.write_text("start_s,end_s,label,kind\n0,0.3,walk,condition\n")
    res = export_recording(tmp_path / "r", tmp_path / "out", conditions=cond)
    assert res.time_origin == pytest.approx(t0 - 0.005)
    assert res.dropped_rows["torque_command"] == 1
    assert res.dropped_rows["torque_exo"] == 1
    a = read_table(tmp_path / "out" / "angles.sto")
    assert a.labels == ("ankle_angle_r", "knee_angle_r")
    assert a.in_degrees_on_disk is False
    np.testing.assert_allclose(a.column("ankle_angle_r"), 0.1 * np.arange(50))
    np.testing.assert_allclose(a.time, 0.005 + 0.01 * np.arange(50), atol=1e-9)
    e = read_table(tmp_path / "out" / "emg.sto")
    np.testing.assert_allclose(e.column("soleus_r"), 0.25)
    b = read_table(tmp_path / "out" / "torque_biological.sto")
    assert b.labels == ("ankle_angle_r", "knee_angle_r")
    # No actuator in this recording: the exoskeleton torque is the command.
    x = read_table(tmp_path / "out" / "torque_exo.sto")
    c = read_table(tmp_path / "out" / "torque_command.sto")
    assert x.n_rows == 500 and x.labels == ("ankle_angle_r",)
    np.testing.assert_array_equal(x.data, c.data)
    meta = tomllib.loads((tmp_path / "out" / "recording.toml").read_text())
    # The analysis' schema (docs/analysis.md): these keys at top level, the rest under [info].
    assert set(meta) <= {
        "schema_version",
        "subject",
        "support_ratio",
        "exo_condition",
        "name",
        "conditions",
        "info",
    }
    assert meta["subject"] == "subj"
    assert meta["support_ratio"] == 0.3
    assert meta["exo_condition"] == "assisted"
    assert meta["name"] == "r"
    assert meta["conditions"] == "conditions.csv"
    assert (tmp_path / "out" / "conditions.csv").read_text() == cond.read_text()
    assert meta["info"]["time_origin_s"] == pytest.approx(t0 - 0.005)
    assert meta["info"]["torque_exo"] == "command"
    assert meta["info"]["completed"] is True


def test_export_exo_torque_is_the_actuator_when_there_is_one(tmp_path):
    with RecordingWriter(tmp_path / "r", {"subject": "S2", "support_ratio": 0.0}) as w:
        ang = w.add_stream("angles", ["ankle_angle_r"], kind="input")
        cmd = w.add_stream("command", ["ankle_angle_r"], kind="output")
        act = w.add_stream("actuator", ["ankle_angle_r"], kind="output")
        for i in range(10):
            ang.append(1.0 + 0.01 * i, 0.0, np.array([0.0]))
            cmd.append(1.0 + 0.01 * i, 0.0, np.array([-1.0]))
            act.append(1.0 + 0.01 * i, 0.0, np.array([-0.9]))
    export_recording(tmp_path / "r", tmp_path / "out")
    np.testing.assert_allclose(read_table(tmp_path / "out" / "torque_exo.sto").data, -0.9)
    np.testing.assert_allclose(read_table(tmp_path / "out" / "torque_command.sto").data, -1.0)
    meta = tomllib.loads((tmp_path / "out" / "recording.toml").read_text())
    assert meta["exo_condition"] == "non-assisted" and meta["subject"] == "S2"
    assert meta["info"]["torque_exo"] == "actuator (measured)"


def test_export_refuses_a_session_without_support_ratio(tmp_path):
    with RecordingWriter(tmp_path / "r", {"subject": "S"}) as w:
        w.add_stream("angles", ["a"], kind="input").append(0.0, 0.0, np.zeros(1))
    with pytest.raises(DataError, match="support_ratio"):
        export_recording(tmp_path / "r", tmp_path / "out")
    with RecordingWriter(tmp_path / "q", {"subject": "S", "support_ratio": 0.2}) as w:
        w.add_stream("angles", ["a"], kind="input").append(0.0, 0.0, np.zeros(1))
    with pytest.raises(DataError, match="conditions file not found"):
        export_recording(tmp_path / "q", tmp_path / "out", conditions=tmp_path / "none.csv")


def test_export_readable_by_the_analysis(tmp_path):
    from nmbc.analysis import recording as analysis

    rng = np.random.default_rng(0)
    with RecordingWriter(tmp_path / "r", {"subject": "S1", "support_ratio": 0.4}) as w:
        names = ["ankle_angle_r", "knee_angle_r", "ankle_angle_l", "knee_angle_l"]
        ang = w.add_stream("angles", names, kind="input")
        exc = w.add_stream(
            "excitations", ["soleus_r", "tib_ant_r", "soleus_l", "tib_ant_l"], kind="output"
        )
        bio = w.add_stream("torque_biological", ["ankle_angle_r", "ankle_angle_l"], kind="output")
        cmd = w.add_stream("command", ["ankle_angle_r", "ankle_angle_l"], kind="output")
        for i in range(1000):
            t = 10.0 + 0.01 * i
            ph = 2 * np.pi * t / 1.1
            ang.append(t, t, np.array([0.2 * np.sin(ph), -0.6 + 0.5 * np.cos(ph)] * 2))
            exc.append(t, t, rng.uniform(0, 0.5, 4))
            bio.append(t, t, np.array([-50.0 * max(np.sin(ph), 0)] * 2))
            cmd.append(t, t, np.array([-20.0 * max(np.sin(ph), 0)] * 2))
    export_recording(tmp_path / "r", tmp_path / "out")
    rec = analysis.load_recording(tmp_path / "out")
    assert rec.subject == "S1" and rec.exo_condition == "assisted"


def test_export_needs_known_streams(tmp_path):
    with RecordingWriter(tmp_path / "r") as w:
        w.add_stream("other", ["x"], kind="input").append(0.0, 0.0, np.zeros(1))
    with pytest.raises(DataError, match="none of the streams"):
        export_recording(tmp_path / "r", tmp_path / "out")


def test_session_json_is_valid_while_running(tmp_path):
    w = RecordingWriter(tmp_path / "r", {"subject": "s"})
    try:
        assert json.loads((tmp_path / "r" / "session.json").read_text())["subject"] == "s"
    finally:
        w.close({"ticks": 3})
    assert json.loads((tmp_path / "r" / "session.json").read_text())["summary"] == {"ticks": 3}


def test_kick_writes_now_and_without_kicks_the_interval_holds(tmp_path):
    """``kick()`` (the loop, after a tick) makes the writer write at once; when kicks stop,
    it falls back to its own interval (at most twice it): records never wait long."""
    w = RecordingWriter(tmp_path / "rec", flush_interval=0.2, fsync_interval=None)
    s = w.add_stream("command", ["ankle_angle_r"], kind="output")
    path = tmp_path / "rec" / "command.rec"
    size0 = path.stat().st_size
    time.sleep(0.25)  # let the first interval pass, so the next write is a fresh wait
    s.append(1.0, 1.0, np.array([1.0]))
    t0 = time.monotonic()
    w.kick()
    while path.stat().st_size == size0 and time.monotonic() - t0 < 1.0:
        time.sleep(0.001)
    assert path.stat().st_size == size0 + s.record_size
    assert time.monotonic() - t0 < 0.1  # not the 0.2 s interval
    # No more kicks: written within two intervals anyway.
    s.append(2.0, 2.0, np.array([2.0]))
    t1 = time.monotonic()
    while path.stat().st_size == size0 + s.record_size and time.monotonic() - t1 < 2.0:
        time.sleep(0.005)
    assert path.stat().st_size == size0 + 2 * s.record_size
    assert time.monotonic() - t1 <= 0.45
    w.close()
    rec = read_recording(tmp_path / "rec")
    np.testing.assert_array_equal(rec["command"].values[:, 0], [1.0, 2.0])


# ------------------------------------------------------------------------------ issue 15 #6, #10
def _record_offset(f: Path, i: int) -> int:
    """Byte offset of record ``i`` in a stream file (records follow the header)."""
    s = read_stream(f, verify_all=False)
    size = s_record_size(s)
    return f.stat().st_size - (s.n_records - i) * size


def test_a_flipped_byte_anywhere_is_found_by_default(tmp_path):
    """Issue 15 #6: a flipped byte at record 3000 of 5000 exported silently (only the last 64
    checksums were checked by default); every checksum is now."""
    _write(tmp_path / "r", n=5000)
    f = tmp_path / "r" / "angles.rec"
    off = _record_offset(f, 3000)
    data = bytearray(f.read_bytes())
    data[off + 30] ^= 0x10  # a value byte of record 3000
    f.write_bytes(bytes(data))
    with pytest.raises(DataError, match="record 3000 is damaged"):
        read_recording(tmp_path / "r")
    with pytest.raises(DataError, match="record 3000"):
        export_recording(tmp_path / "r", tmp_path / "out")
    assert not (tmp_path / "out" / "angles.sto").exists()


def test_a_relabelled_header_is_found(tmp_path):
    """Issue 15 #6: a channel relabelled in the header (right ankle → left) exported the right
    ankle as the left; the header carries a checksum now."""
    with RecordingWriter(tmp_path / "r", {"support_ratio": 0.0}) as w:
        s = w.add_stream("angles", ["ankle_angle_r", "knee_angle_r"], kind="input")
        for i in range(10):
            s.append(1.0 + 0.01 * i, 0.0, np.array([0.1, -0.5]))
    f = tmp_path / "r" / "angles.rec"
    data = f.read_bytes()
    assert data.count(b"ankle_angle_r") == 1
    f.write_bytes(data.replace(b"ankle_angle_r", b"ankle_angle_l"))
    with pytest.raises(DataError, match=r"angles.rec: .*header is damaged"):
        read_recording(tmp_path / "r")


def test_the_torn_end_is_bounded_by_the_flush_intervals(tmp_path):
    """Issue 15 #6: 5005 damaged records at the end were dropped as a torn end. A crash can
    tear only what the writer had not flushed: a few flush intervals' worth."""
    _write(tmp_path / "r", n=8000)
    f = tmp_path / "r" / "angles.rec"
    (tmp_path / "r" / "session.json").write_text('{"support_ratio": 0.4}')  # a run killed
    data = bytearray(f.read_bytes())
    off = _record_offset(f, 8000 - 5005)
    data[off:] = bytes(len(data) - off)  # zeros: 5005 records whose checksum fails
    f.write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"last 5005 records fail their checksum.*at most"):
        read_recording(tmp_path / "r")
    # What a crash leaves (blocks never written and a partial record) is still dropped.
    _write(tmp_path / "clean", n=8000)
    size = s_record_size(read_stream(tmp_path / "clean" / "angles.rec"))
    clean = (tmp_path / "clean" / "angles.rec").read_bytes()
    f.write_bytes(clean + bytes(49 * size) + bytes(size - 7))
    s = read_recording(tmp_path / "r")["angles"]
    assert s.n_records == 8000 and s.dropped_records == 49 and s.dropped_bytes == size - 7


def test_a_recording_that_ended_cleanly_has_no_torn_end(tmp_path):
    """A recording closed cleanly was flushed and synced: damage at its end is damage."""
    _write(tmp_path / "r", n=100)
    f = tmp_path / "r" / "angles.rec"
    f.write_bytes(f.read_bytes()[:-5])
    assert "ended" in json.loads((tmp_path / "r" / "session.json").read_text())
    with pytest.raises(DataError, match="ended cleanly"):
        read_recording(tmp_path / "r")


def test_a_stream_the_session_declares_must_be_there(tmp_path):
    """Issue 15 #6: with command.rec missing, the export wrote no torque_command.sto and said
    nothing; the session lists its streams, and a missing one is an error."""
    with RecordingWriter(tmp_path / "r", {"support_ratio": 0.3}) as w:
        a = w.add_stream("angles", ["ankle_angle_r"], kind="input", nominal_rate=100.0)
        c = w.add_stream("command", ["ankle_angle_r"], kind="output", nominal_rate=1000.0)
        for i in range(20):
            a.append(1.0 + 0.01 * i, 0.0, np.array([0.01 * i]))
            c.append(1.0 + 0.01 * i, 0.0, np.array([-1.0 * i]))
    (tmp_path / "r" / "command.rec").unlink()
    with pytest.raises(DataError, match=r"missing: command\.rec"):
        export_recording(tmp_path / "r", tmp_path / "out")
    # even when it goes before the end was written (a run killed while running)
    ses = json.loads((tmp_path / "r" / "session.json").read_text())
    assert ses["streams"] == ["angles", "command"]
    del ses["ended"], ses["records"]
    (tmp_path / "r" / "session.json").write_text(json.dumps(ses))
    with pytest.raises(DataError, match=r"missing: command\.rec"):
        read_recording(tmp_path / "r")


def test_a_session_file_that_is_not_utf8_is_a_data_error(tmp_path):
    _write(tmp_path / "r", n=10)
    (tmp_path / "r" / "session.json").write_bytes(b'{"subject": "\xff\xfe"}')
    with pytest.raises(DataError, match=r"session.json: not a UTF-8 text file"):
        read_recording(tmp_path / "r")


def test_events_are_never_appended_to_an_existing_file(tmp_path):
    """Issue 15 #10: ``--record DIR`` appended to an events.jsonl already in DIR, and opened
    it without O_EXCL/O_NOFOLLOW (a planted symlink was followed)."""
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "events.jsonl").write_text('{"event": "start", "time": 1.0}\n')
    with pytest.raises(DataError, match="already holds a recording"):
        RecordingWriter(tmp_path / "r")
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "events.jsonl").symlink_to(victim)
    with pytest.raises(DataError, match="already holds a recording"):
        RecordingWriter(tmp_path / "s")
    assert victim.read_text() == "keep me\n"
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "session.json.tmp").symlink_to(victim)  # the old temporary name
    with RecordingWriter(tmp_path / "t", {"support_ratio": 0.0}) as w:
        w.event("start", 1.0)
    assert victim.read_text() == "keep me\n"


def test_export_does_not_write_through_planted_symlinks(tmp_path):
    """Issue 15 #10: outputs followed symlinks planted at their names and overwrote the files
    they point to. The link is replaced by the output; its target is left alone."""
    rec = tmp_path / "r"
    with RecordingWriter(rec, {"support_ratio": 0.3}) as w:
        a = w.add_stream("angles", ["ankle_angle_r"], kind="input", nominal_rate=100.0)
        for i in range(20):
            a.append(1.0 + 0.01 * i, 0.0, np.array([0.01 * i]))
    out = tmp_path / "out"
    out.mkdir()
    victims = {}
    for name in ("angles.sto", "recording.toml"):
        v = tmp_path / f"victim-{name}"
        v.write_text("precious\n")
        (out / name).symlink_to(v)
        victims[name] = v
    export_recording(rec, out)
    for name, v in victims.items():
        assert v.read_text() == "precious\n"
        assert not (out / name).is_symlink()
    assert read_table(out / "angles.sto").n_rows == 20
