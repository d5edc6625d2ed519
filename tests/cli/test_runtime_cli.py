"""``nmbc run``, ``nmbc replay``, ``nmbc recording``: errors, exit codes, and a full run."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import numpy as np
import pytest

from nmbc.cli.app import main
from nmbc.runtime.recording import RecordingWriter

ROOT = Path(__file__).resolve().parents[2]
NMBC = [sys.executable, "-m", "nmbc.cli.app"]
sys.path.insert(0, str(ROOT / "tests"))

from runtime.conftest import walk36_subject  # noqa: E402, F401
from runtime.lsl_probe import lsl_ok  # noqa: E402, F401


def run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"}
    return subprocess.run([*NMBC, *args], capture_output=True, text=True, timeout=120, env=env)


def test_run_with_a_bad_subject_file_names_the_fields(tmp_path):
    subj = tmp_path / "subject.toml"
    subj.write_text("schema_version = 1\n")
    res = run("run", str(subj), "--emg-stream", "x", "--angle-stream", "y")
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1
    assert str(subj) in lines[0] and "geometry: Field required" in lines[0]


def _main(capsys, *args: str) -> tuple[int, str]:
    """Run the CLI in this process (faster than a subprocess); returns (exit code, stderr)."""
    with pytest.raises(SystemExit) as ex:
        main(list(args))
    return int(ex.value.code or 0), capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--support-ratio", "1.5"], "--support-ratio must be between 0 and 1"),
        (["--limit", "150"], "--limit must be between"),
        (["--rate-limit", "-1"], "--rate-limit"),
        (["--emg-input", "both"], "--emg-input"),
        (["--angle-units", "grad"], "--angle-units"),
        (["--model-rate", "5000"], "--model-rate"),
        (["--emg-map", "EMG1"], "--emg-map: expected LABEL=NAME"),
        (["--command-path", "numba"], "--command-path must be auto, compiled or python"),
        (["--calibrate-online"], "--calibrate-online needs --torque-stream"),
        (["--band-strictness", "-1"], "--band-strictness must be between 0 and 10"),
    ],
)
def test_run_bad_options(tmp_path, capsys, args, match):
    subj = tmp_path / "subject.toml"
    subj.write_text("")
    # Options are checked before the model is needed, so these fail with exit 2 even now.
    code, err = _main(capsys, "run", str(subj), "--emg-stream", "x", "--angle-stream", "y", *args)
    assert code == 2, err
    assert match in err
    assert len(err.strip().splitlines()) == 1


def test_run_missing_subject(tmp_path, capsys):
    code, err = _main(
        capsys, "run", str(tmp_path / "none.toml"), "--emg-stream", "x", "--angle-stream", "y"
    )
    assert code == 2 and "subject file not found" in err


def _recording(path: Path) -> Path:
    with RecordingWriter(path, {"subject": "s", "support_ratio": 0.4}) as w:
        a = w.add_stream("angles", ["ankle_angle_r"], kind="input", nominal_rate=100.0)
        c = w.add_stream("command", ["ankle_angle_r"], kind="output", nominal_rate=1000.0)
        for i in range(20):
            a.append(1.0 + 0.01 * i, 0.0, np.array([0.01 * i]))
            c.append(1.0 + 0.01 * i, 0.0, np.array([-1.0 * i]))
    return path


def test_recording_export_and_info(tmp_path):
    rec = _recording(tmp_path / "rec")
    res = run("recording", "export", str(rec), "--output", str(tmp_path / "out"), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["rows"] == {"angles": 20, "torque_command": 20, "torque_exo": 20}
    assert (tmp_path / "out" / "torque_exo.sto").is_file()
    assert (tmp_path / "out" / "recording.toml").is_file()
    res = run("recording", "info", str(rec), "--json")
    info = json.loads(res.stdout)
    assert info["completed"] is True
    assert info["streams"]["angles"]["records"] == 20
    assert info["streams"]["angles"]["rate_hz"] == pytest.approx(100.0)
    res = run("recording", "info", str(rec))
    assert res.returncode == 0 and "ended cleanly" in res.stdout


def test_recording_malformed(tmp_path, capsys):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.rec").write_bytes(b"nope")
    code, err = _main(
        capsys, "recording", "export", str(tmp_path / "junk"), "--output", str(tmp_path / "o")
    )
    assert code == 2 and "bad magic" in err
    code, err = _main(capsys, "recording", "info", str(tmp_path / "missing"))
    assert code == 2 and "not found" in err


def test_replay_bad_input(tmp_path, capsys):
    code, err = _main(capsys, "replay", str(tmp_path / "no-trial"))
    assert code == 2 and "trial folder not found" in err
    code, err = _main(capsys, "replay", str(tmp_path), "--speed", "0")
    assert code == 2 and "--speed" in err


@pytest.mark.lsl
@pytest.mark.usefixtures("lsl_ok")
def test_replay_command_streams_frames(walk36):
    name = f"cli-{uuid.uuid4().hex[:8]}"
    res = run(
        "replay",
        f"{walk36}@0:1",
        "--speed",
        "4",
        "--emg-name",
        name + "-emg",
        "--angle-name",
        name + "-ang",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["frames"] == 100
    # 100 frames at 100 Hz × 4: the last one 99 / 400 s after the first.
    assert out["duration_s"] == pytest.approx(99 / 400, abs=0.05)


@pytest.mark.lsl
@pytest.mark.usefixtures("lsl_ok")
def test_replay_stopped_by_sigterm_reports_what_it_sent(walk36):
    import signal
    import time

    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"}
    tag = uuid.uuid4().hex[:8]
    args = ["replay", f"{walk36}@0:20", "--emg-name", f"e{tag}", "--angle-name", f"a{tag}"]
    p = subprocess.Popen(
        [*NMBC, *args, "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
    )
    # Wait for the replay's outlet rather than a fixed time: on a loaded machine start-up can
    # take longer than any fixed sleep, and a SIGTERM before the handler is installed kills it.
    # The handler is installed right after the outlets open; the pause lets frames flow.
    import pylsl

    found = pylsl.resolve_byprop("name", f"e{tag}", 1, 120.0)
    assert found, "the replay's EMG outlet never appeared"
    time.sleep(1.5)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=20)
    assert p.returncode == 0, err
    sent = json.loads(out)
    assert 0 < sent["frames"] < 2000  # stopped early, and said what it had sent


@pytest.mark.lsl
@pytest.mark.usefixtures("lsl_ok")
def test_full_run_with_doubles(walk36, tmp_path, monkeypatch, capsys):
    """The whole `nmbc run` path, with test doubles in place of the model and assistance."""
    from nmbc.io.trial import load_trial
    from nmbc.runtime import stages
    from nmbc.runtime.replay import TrialReplayer
    from runtime.doubles import FirstOrderModel, RatioAssistance

    model = FirstOrderModel(
        ("soleus_r", "tib_ant_r"),
        ("ankle_angle_r",),
        ("ankle_angle_r",),
        weights=np.array([[-200.0, 50.0]]),
        stiffness=np.array([[0.0]]),
    )
    monkeypatch.setattr(stages, "load_subject", lambda path: {"path": path})
    monkeypatch.setattr(stages, "build_model", lambda subject: model)
    monkeypatch.setattr(
        stages,
        "build_assistance",
        lambda dofs, support_ratio, **kw: RatioAssistance(dofs, support_ratio),
    )
    tag = uuid.uuid4().hex[:8]
    # Looping, so data flow for all of the run however late it starts and connects.
    trial = load_trial(f"{walk36}@0:6")
    rep = TrialReplayer(trial, emg_name=f"run-emg-{tag}", angle_name=f"run-ang-{tag}", loop=True)
    rep.open()
    subj = tmp_path / "s.toml"
    subj.write_text("")
    started = threading.Timer(0.2, lambda: rep.start(lead=0.0))
    started.start()
    try:
        with pytest.raises(SystemExit) as ex:
            main(
                [
                    "run",
                    str(subj),
                    "--emg-stream",
                    rep.emg_name,
                    "--angle-stream",
                    rep.angle_name,
                    "--support-ratio",
                    "0.3",
                    "--duration",
                    "2.0",
                    "--record",
                    str(tmp_path / "rec"),
                    "--outlet-prefix",
                    f"test{tag}",
                    "--json",
                ]
            )
        assert ex.value.code in (0, None)
    finally:
        started.cancel()
        rep.close()
    report = json.loads(capsys.readouterr().out)
    assert report["stopped_by"] == "duration"
    # At 100 Hz a 2 s run sees up to 200 frames; a loaded machine (CI) connects late and can
    # trip on silence, so only half a second of updates is required: the path works.
    assert report["model_updates"] >= 50
    assert 0.0 <= report["missed_percent"] <= 100.0  # timing is the benchmark's business
    assert all(f["cause"] == "stream_silent" for f in report["faults"]) or not report["faults"]
    res = run("recording", "export", str(tmp_path / "rec"), "--output", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr
    for f in ("angles.sto", "emg.sto", "torque_biological.sto", "torque_exo.sto"):
        assert (tmp_path / "out" / f).is_file()


def _start_real_run(walk36, subject, rec, frames_wanted):
    """``nmbc replay`` and ``nmbc run`` (real model, assistance, simulated SEA, recording) as
    two processes; returns them once ``frames_wanted`` estimates are recorded."""
    import time

    from nmbc.runtime.recording import read_recording

    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"}
    tag = uuid.uuid4().hex[:8]
    replay = subprocess.Popen(
        # --loop: still streaming however long the run takes to compile and start
        [
            *NMBC,
            "replay",
            f"{walk36}@0:60",
            "--loop",
            "--emg-name",
            f"e{tag}",
            "--angle-name",
            f"a{tag}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    args = ["run", str(subject), "--emg-stream", f"e{tag}", "--angle-stream", f"a{tag}"]
    args += ["--support-ratio", "0.3", "--simulate-actuator", "--record", str(rec)]
    args += ["--outlet-prefix", f"t{tag}", "--json", "--duration", "60"]
    proc = subprocess.Popen(
        [*NMBC, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    # generous: on a loaded machine the run's first compile can take tens of seconds, and the
    # replay (60 s of walk36) must still be streaming when the run starts estimating
    deadline = time.monotonic() + 120
    frames = 0
    while frames < frames_wanted and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
        try:
            frames = len(read_recording(rec)["torque_biological"].timestamp)
        except Exception:  # not created yet
            frames = 0
    return replay, proc, frames


def _stop(*procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.lsl
@pytest.mark.slow
@pytest.mark.usefixtures("lsl_ok")
def test_run_real_model_with_simulated_actuator_then_sigterm(walk36, walk36_subject, tmp_path):  # noqa: F811
    """``nmbc replay`` and ``nmbc run`` as two processes, the real model, the real assistance
    and the simulated SEA; SIGTERM ramps the command to zero and ends cleanly (exit 0), and
    the export holds command ≈ support ratio × biological torque, and the actuator's torque."""
    import signal

    from nmbc.io.sto import read_table

    rec = tmp_path / "rec"
    replay, proc, frames = _start_real_run(walk36, walk36_subject, rec, 300)
    try:
        assert frames >= 300, "nmbc run did not estimate 3 s of frames"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        _stop(proc, replay)
    assert proc.returncode == 0, err
    report = json.loads(out)
    assert report["command_path"] == "compiled"  # what --command-path auto picks here
    assert report["model_thread"] == "command"  # the EMG-driven model steps there too
    assert report["model_frames_dropped"] == 0
    assert report["stopped_by"] == "SIGTERM"
    assert report["faults"] == [], report["faults"]
    assert report["ramp_down_s"] <= 40.0 / 1000.0 + 0.005  # limit / rate limit, plus a tick
    res = run("recording", "export", str(rec), "--output", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr
    cmd = read_table(tmp_path / "out" / "torque_command.sto")
    exo = read_table(tmp_path / "out" / "torque_exo.sto")
    bio = read_table(tmp_path / "out" / "torque_biological.sto")
    assert bio.n_rows >= 300  # the estimates export too
    c = cmd.select(["ankle_angle_r"]).data[:, 0]
    assert np.all(np.abs(c) <= 40.0) and c[-1] == 0.0
    assert np.max(np.abs(np.diff(c))) <= 1.0 + 1e-6  # 1000 N·m/s at 1 kHz (10 digits)
    # Until SIGTERM: the command follows 0.3 × the newest estimate made before it (zero-order
    # hold), both on the local clock of the recording: the export's time stamps are the
    # frames' own, which would charge the model's latency to the command.
    from nmbc.runtime.recording import read_recording

    r = read_recording(rec)
    est = r["torque_biological"]
    b = est.values[:, est.channel_names.index("ankle_angle_r")]
    b_clock = est.clock
    c_clock = r["command"].clock
    assert c_clock.shape[0] == cmd.n_rows  # the export holds every command record, in order
    idx = np.searchsorted(b_clock, c_clock, side="left") - 1  # made strictly before
    live = (idx >= 0) & (c_clock < b_clock[-1] - 0.05)
    target = np.clip(0.3 * b[idx[live]], -40.0, 40.0)
    assert np.min(target) < -10.0  # plantarflexion assistance was asked for
    # the assistance's spec, written out independently: the same target through a 1000 N·m/s
    # slew limit from rest (a jump at start-up takes several ticks to reach)
    slewed = np.empty_like(target)
    prev = 0.0
    for i, t in enumerate(target):
        prev += float(np.clip(t - prev, -1.0, 1.0))
        slewed[i] = prev
    assert np.sqrt(np.mean((c[live] - slewed) ** 2)) < 1.0
    # The actuator is stepped from the first joint-angle frame on: match ticks by time.
    k = np.searchsorted(cmd.time, exo.time - 1e-7)
    assert np.all(np.abs(cmd.time[np.minimum(k, cmd.n_rows - 1)] - exo.time) < 1e-6)
    e = exo.select(["ankle_angle_r"]).data[:, 0]
    both = live[k]
    # The simulated SEA's measured torque tracks the command (a 30 Hz-class torque loop).
    # 1.3-1.4 N·m RMS on a quiet machine (either command path); 2.3 seen with a second test
    # worker busy, when the ankle frames reach the simulated load in bursts (its motion, not
    # the controller, is what the load disturbs): bounded at 3.
    assert np.sqrt(np.mean((e[both] - c[k][both]) ** 2)) < 3.0


@pytest.mark.lsl
@pytest.mark.slow
@pytest.mark.usefixtures("lsl_ok")
def test_kill_9_of_nmbc_run_loses_at_most_100_ms(walk36, walk36_subject, tmp_path):  # noqa: F811
    """``kill -9`` of a running ``nmbc run`` (not a test writer): the recording reads back
    intact up to at most 100 ms before the kill, in every stream written at 1 kHz, and
    exports."""
    import os
    import signal
    import time

    from nmbc.runtime.recording import read_recording

    rec = tmp_path / "rec"
    replay, proc, frames = _start_real_run(walk36, walk36_subject, rec, 200)
    try:
        assert frames >= 200, "nmbc run did not estimate 2 s of frames"
        time.sleep(0.5)
        killed_at = time.monotonic()  # CLOCK_MONOTONIC: the clock of the recorded 'clock'
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        _stop(proc, replay)
    assert proc.returncode == -signal.SIGKILL
    r = read_recording(rec, verify_all=True)
    assert "ended" not in r.session
    for name in ("command", "actuator"):
        lost = killed_at - r[name].clock[-1]
        assert 0.0 <= lost <= 0.100, f"{name}: {lost * 1e3:.1f} ms lost"
    for name in ("angles", "emg", "torque_biological"):  # 100 Hz: one period more at most
        assert killed_at - r[name].clock[-1] <= 0.110
    res = run("recording", "export", str(rec), "--output", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "out" / "torque_biological.sto").is_file()


def _replay_process(walk36, window: str = "0:8", tag: str | None = None):
    """``nmbc replay`` of walk36 in another process (a user's bench); returns it and its
    stream names."""
    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"}
    tag = tag or uuid.uuid4().hex[:8]
    emg, ang = f"e{tag}", f"a{tag}"
    proc = subprocess.Popen(
        [*NMBC, "replay", f"{walk36}@{window}", "--emg-name", emg, "--angle-name", ang],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    return proc, emg, ang


def _run_with_doubles(monkeypatch, capsys, tmp_path, emg, ang, *args: str):
    """``nmbc run`` in this process with the test doubles as model and assistance (the
    assistance has no limit of its own: the guard is what bounds the command); returns the
    exit code, the JSON report (or None) and stderr."""
    from nmbc.runtime import stages
    from runtime.doubles import FirstOrderModel, RatioAssistance

    model = FirstOrderModel(
        ("soleus_r", "tib_ant_r"),
        ("ankle_angle_r",),
        ("ankle_angle_r",),
        weights=np.array([[-400.0, 50.0]]),
        stiffness=np.array([[0.0]]),
    )
    seen: dict[str, object] = {}

    def assistance(dofs, support_ratio, **kw):
        seen.update(kw)
        return RatioAssistance(dofs, support_ratio)

    monkeypatch.setattr(stages, "load_subject", lambda path: {"path": path})
    monkeypatch.setattr(stages, "build_model", lambda subject: model)
    monkeypatch.setattr(stages, "build_assistance", assistance)
    subj = tmp_path / "s.toml"
    subj.write_text("")
    with pytest.raises(SystemExit) as ex:
        main(
            [
                "run", str(subj), "--emg-stream", emg, "--angle-stream", ang,
                "--outlet-prefix", f"t{uuid.uuid4().hex[:8]}", "--json",
                "--resolve-timeout", "20", *args,
            ]
        )  # fmt: skip
    out = capsys.readouterr()
    report = json.loads(out.out) if out.out.strip() else None
    return int(ex.value.code or 0), report, out.err, seen


@pytest.mark.lsl
@pytest.mark.usefixtures("lsl_ok")
def test_safety_file_limit_is_not_overwritten_by_the_cli_defaults(
    walk36, tmp_path, monkeypatch, capsys
):
    """Issue 15 #1: a safety file's ``limit_nm = 10`` and ``rate_limit_nm_s = 200`` bound the
    command (the CLI's defaults 40 and 1000 used to overwrite them), and the report says where
    each limit came from. Inputs from ``nmbc replay`` in another process."""
    from nmbc.runtime.recording import read_recording

    safety = tmp_path / "safety.toml"
    safety.write_text("[safety]\nlimit_nm = 10.0\nrate_limit_nm_s = 200.0\nwatchdog_s = 0.5\n")
    replay, emg, ang = _replay_process(walk36)
    try:
        code, report, err, seen = _run_with_doubles(
            monkeypatch, capsys, tmp_path, emg, ang,
            "--safety", str(safety), "--support-ratio", "1.0", "--limit", "40",
            "--duration", "3", "--record", str(tmp_path / "rec"),
        )  # fmt: skip
    finally:
        replay.kill()
        replay.wait()
    assert code == 0, err
    rec = read_recording(tmp_path / "rec")
    c = rec["command"].values[:, 0]
    bio = rec["torque_biological"].values[:, 0]
    assert np.min(bio) < -20.0  # the support asked for would exceed the limit
    assert np.max(np.abs(c)) <= 10.0
    assert np.max(np.abs(c)) == pytest.approx(10.0)  # and the limit was reached
    assert np.max(np.abs(np.diff(c))) <= 0.2 + 1e-12  # 200 N·m/s at 1 kHz
    assert report["safety"]["limit_nm"]["value"] == 10.0
    assert report["safety"]["limit_nm"]["from"] == "file"
    assert "--limit 40 is less restrictive" in report["safety"]["limit_nm"]["note"]
    assert report["safety"]["rate_limit_nm_s"] == {"value": 200.0, "from": "file"}
    assert seen["limit"] == 10.0 and seen["rate_limit"] == 200.0  # the assistance's too


@pytest.mark.lsl
@pytest.mark.usefixtures("lsl_ok")
def test_envelopes_without_a_processing_tag_are_not_filtered_as_raw(tmp_path, monkeypatch, capsys):
    """Issue 15 #9: a 100 Hz EMG stream that does not say what it carries was taken for raw
    EMG and band-passed at 100 Hz; raw EMG below 500 Hz is refused, naming the option that
    says it carries envelopes. The publisher is another process."""
    from runtime import lsl_peers

    emg, ang = f"e{uuid.uuid4().hex[:8]}", f"a{uuid.uuid4().hex[:8]}"
    pubs = [
        lsl_peers.start("publish", emg, "--labels", "soleus_r,tib_ant_r", "--duration", "30"),
        lsl_peers.start(
            "publish", ang, "--type", "MoCap", "--labels", "ankle_angle_r", "--units", "rad",
            "--duration", "30",
        ),
    ]  # fmt: skip
    try:
        code, _, err, _ = _run_with_doubles(
            monkeypatch, capsys, tmp_path, emg, ang, "--duration", "1"
        )
        assert code == 2, err
        assert len(err.strip().splitlines()) == 1
        assert "500 Hz" in err and "--emg-input envelope" in err and emg in err
        # said so, it runs
        code, _, err, _ = _run_with_doubles(
            monkeypatch, capsys, tmp_path, emg, ang, "--duration", "1", "--emg-input", "envelope"
        )
        assert code == 0, err
    finally:
        for p in pubs:
            p.kill()


@pytest.mark.lsl
@pytest.mark.usefixtures("lsl_ok")
def test_two_streams_with_one_name_are_told_apart_by_source_id(tmp_path, monkeypatch, capsys):
    """Issue 15 #9: two amplifiers publishing under one name: the error says which option
    picks one, and ``--emg-source-id`` does (the recorded EMG is that amplifier's)."""
    from nmbc.runtime.recording import read_recording
    from runtime import lsl_peers

    emg, ang = f"e{uuid.uuid4().hex[:8]}", f"a{uuid.uuid4().hex[:8]}"
    sid_a, sid_b = f"A{uuid.uuid4().hex[:6]}", f"B{uuid.uuid4().hex[:6]}"
    env = ["--labels", "soleus_r,tib_ant_r", "--processing", "envelope", "--duration", "30"]
    pubs = [
        lsl_peers.start("publish", emg, "--source-id", sid_a, "--values", "soleus_r=0.1", *env),
        lsl_peers.start("publish", emg, "--source-id", sid_b, "--values", "soleus_r=0.4", *env),
        lsl_peers.start(
            "publish", ang, "--type", "MoCap", "--labels", "ankle_angle_r", "--units", "rad",
            "--duration", "30",
        ),
    ]  # fmt: skip
    try:
        code, _, err, _ = _run_with_doubles(
            monkeypatch, capsys, tmp_path, emg, ang, "--duration", "1"
        )
        assert code == 2, err
        assert "2 LSL stream" in err and "--emg-source-id" in err
        assert sid_a in err and sid_b in err
        code, _, err, _ = _run_with_doubles(
            monkeypatch, capsys, tmp_path, emg, ang, "--duration", "1.5",
            "--emg-source-id", sid_b, "--record", str(tmp_path / "rec"),
        )  # fmt: skip
        assert code == 0, err
    finally:
        for p in pubs:
            p.kill()
    soleus = read_recording(tmp_path / "rec")["emg"].values[:, 0]
    assert soleus.size > 50
    np.testing.assert_allclose(soleus, 0.4, atol=0.005)  # amplifier B's


def test_sigusr1_before_the_loop_starts_does_not_kill_nmbc_run(tmp_path):
    """Issue 15 #9: ``kill -USR1`` (a fault reset) sent while ``nmbc run`` is still setting up
    (here: looking for a stream that is not there) killed it; it is ignored with a note, and
    the run ends with its own error (exit 2)."""
    import signal
    import time

    script = tmp_path / "drive.py"
    script.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(ROOT / 'tests')!r})\n"
        "import numpy as np\n"
        "from nmbc.runtime import stages\n"
        "from runtime.doubles import FirstOrderModel, RatioAssistance\n"
        "m = FirstOrderModel(('soleus_r',), ('ankle_angle_r',), ('ankle_angle_r',),\n"
        "                    np.array([[-1.0]]), np.array([[0.0]]))\n"
        "stages.load_subject = lambda path: {}\n"
        "stages.build_model = lambda subject: m\n"
        "stages.build_assistance = lambda dofs, support_ratio, **kw: RatioAssistance(dofs)\n"
        "import nmbc.runtime.lsl as lsl\n"
        "_open = lsl.open_source\n"
        "def open_source(*a, **kw):\n"
        "    print('opening a stream', file=sys.stderr, flush=True)\n"
        "    return _open(*a, **kw)\n"
        "lsl.open_source = open_source\n"
        "from nmbc.cli.app import main\n"
        "main(sys.argv[1:])\n"
    )
    subj = tmp_path / "s.toml"
    subj.write_text("")
    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"}
    args = ["run", str(subj), "--emg-stream", f"none-{uuid.uuid4().hex[:8]}"]
    args += ["--angle-stream", "none", "--resolve-timeout", "4"]
    p = subprocess.Popen(
        [sys.executable, str(script), *args], stderr=subprocess.PIPE, text=True, env=env
    )
    lines = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = p.stderr.readline()
        lines.append(line)
        if "opening a stream" in line or not line:
            break
    time.sleep(0.2)
    p.send_signal(signal.SIGUSR1)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2, "".join(lines) + err
    assert "no LSL stream named" in err
