"""``nmbc run``, ``nmbc replay`` and ``nmbc recording export|info``: the real-time runtime.

The ``recording`` commands are :mod:`nmbc.cli.recording_cmd`; :func:`register` adds them here.
"""

from __future__ import annotations

import logging
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import typer

from nmbc.cli._common import console, err_console, print_json
from nmbc.cli.recording_cmd import export_command, info_command, recording_app
from nmbc.errors import ConfigError

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

log = logging.getLogger(__name__)


def _parse_map(text: str | None, option: str) -> dict[str, str]:
    """``LABEL=NAME,LABEL=NAME`` → dict (errors name the option)."""
    if not text:
        return {}
    out: dict[str, str] = {}
    for item in text.split(","):
        if not item.strip():
            continue
        label, sep, name = item.partition("=")
        if not sep or not label.strip() or not name.strip():
            raise ConfigError(
                f"{option}: expected LABEL=NAME pairs separated by commas, got {item!r}"
            )
        out[label.strip()] = name.strip()
    return out


def _status_line(st: Any, dof_names: tuple[str, ...], support_ratio: float) -> str:
    cmd = "  ".join(
        f"{d.replace('ankle_angle_', 'ankle ')} {c:+6.1f}"
        for d, c in zip(dof_names, st.command, strict=False)
    )
    state = (
        f"[bold red]TRIPPED[/] {st.last_fault[:70]} (r+Enter: reset)"
        if st.tripped
        else "[green]ok[/]"
    )
    if st.stopping:
        state = "[yellow]stopping: ramping to zero[/]"
    return (
        f"{st.elapsed_s:7.1f} s  {st.rate_hz:7.1f} Hz  missed {100 * st.missed_fraction:5.2f} %  "
        f"latency p50 {st.latency_p50_ms:5.2f} p99 {st.latency_p99_ms:5.2f} ms  "
        f"model p99 {st.model_p99_us:5.0f} µs  support {100 * support_ratio:.0f} %  "
        f"command N·m {cmd}  {state}"
    )


def _start_operator_input(loop: Any) -> None:  # a Session or a RealtimeLoop
    """r + Enter requests a fault reset, c + Enter confirms an online calibration, q + Enter
    stops (only when stdin is a terminal)."""
    if not sys.stdin or not sys.stdin.isatty():
        return

    def read() -> None:
        for line in sys.stdin:
            key = line.strip().lower()
            if key in ("r", "reset"):
                loop.request_reset()
            elif key in ("c", "confirm") and getattr(loop, "calibrator", None) is not None:
                loop.calibrator.confirm()  # online calibration: assistance may start
            elif key in ("q", "quit", "stop"):
                loop.request_stop("operator")
                return

    threading.Thread(target=read, name="nmbc-operator", daemon=True).start()


def _print_report(report: Any) -> None:
    r = report
    console.print(
        f"ran {r.duration_s:.1f} s: {r.ticks} ticks at {r.rate_hz:.1f} Hz "
        f"(target {r.target_rate_hz:g}), missed deadlines {r.missed_deadlines} "
        f"({100 * r.missed_fraction:.3f} %), stopped by {r.stopped_by}"
    )
    console.print(
        f"model ({r.model_mode}): {r.model_updates} estimates, {r.model_rate_hz:.1f} Hz, compute "
        f"p50 {r.model.p50 * 1e6:.0f} µs p99 {r.model.p99 * 1e6:.0f} µs; tick p99 "
        f"{r.tick.p99 * 1e6:.0f} µs"
    )
    console.print(
        f"latency sample → command: p50 {r.latency.p50 * 1e3:.2f} ms, p99 "
        f"{r.latency.p99 * 1e3:.2f} ms, max {r.latency.max * 1e3:.2f} ms"
    )
    for f in r.faults:
        console.print(f"[red]fault[/] at {f.time:.3f} s: {f.cause}: {f.detail}", highlight=False)


def run_command(
    subject: Path = typer.Argument(..., help="Subject file (TOML) of the person."),
    emg_stream: str = typer.Option(
        ..., "--emg-stream", help="Name of the LSL EMG stream (type EMG)."
    ),
    angle_stream: str = typer.Option(
        ..., "--angle-stream", help="Name of the LSL joint-angle stream."
    ),
    angle_type: str = typer.Option("MoCap", "--angle-type", help="LSL type of the angle stream."),
    emg_source_id: str | None = typer.Option(
        None, "--emg-source-id", help="Source id of the EMG stream, when several share its name."
    ),
    angle_source_id: str | None = typer.Option(
        None,
        "--angle-source-id",
        help="Source id of the angle stream, when several share its name.",
    ),
    support_ratio: float = typer.Option(
        0.0,
        "--support-ratio",
        help="Assistance = ratio × biological torque (0..1). 0 (default) commands zero: a dry run.",
    ),
    limit: float | None = typer.Option(
        None,
        "--limit",
        help="|command| bound in N·m (≤ 100; default 40, or the --safety file's limit_nm; with "
        "both, the smaller is used).",
    ),
    rate_limit: float | None = typer.Option(
        None,
        "--rate-limit",
        help="|d command/dt| bound, N·m/s (≤ 10000; default 1000, or the --safety file's "
        "rate_limit_nm_s; with both, the smaller is used).",
    ),
    record: Path | None = typer.Option(
        None, "--record", help="Record everything into this new folder."
    ),
    exo_condition: str | None = typer.Option(
        None,
        "--exo-condition",
        help="assisted or non-assisted, for the recording (default: from the support ratio).",
    ),
    name: str | None = typer.Option(
        None, "--name", help="Name of the recording (e.g. S1 assisted)."
    ),
    duration: float | None = typer.Option(None, "--duration", help="Stop after this many seconds."),
    simulate_actuator: bool = typer.Option(
        False, "--simulate-actuator", help="Run the PD+DOB controller on the simulated SEA."
    ),
    actuator_config: Path | None = typer.Option(
        None, "--actuator-config", help="Control config (TOML)."
    ),
    assist: str | None = typer.Option(
        None, "--assist", help="Assisted DOFs, comma separated (default: the model's ankles)."
    ),
    model_rate: float = typer.Option(
        0.0, "--model-rate", help="Model rate in Hz; 0 (default): once per joint-angle frame."
    ),
    rate: float = typer.Option(1000.0, "--rate", help="Command loop rate in Hz."),
    emg_input: str = typer.Option(
        "auto", "--emg-input", help="auto (from the stream), raw or envelope."
    ),
    emg_map: str | None = typer.Option(
        None, "--emg-map", help="Rename EMG labels: LABEL=CHANNEL,..."
    ),
    angle_map: str | None = typer.Option(
        None, "--angle-map", help="Rename angle labels: LABEL=COORD,..."
    ),
    angle_units: str = typer.Option(
        "auto",
        "--angle-units",
        help="auto (from the stream), deg or rad for channels without a unit.",
    ),
    safety_file: Path | None = typer.Option(None, "--safety", help="Safety settings (TOML)."),
    outlet_prefix: str = typer.Option(
        "nmbc", "--outlet-prefix", help="Prefix of the outlet names."
    ),
    realtime: bool = typer.Option(
        True,
        "--realtime/--no-realtime",
        help="Run the loop at SCHED_FIFO priority if allowed (restored at the end).",
    ),
    cpu: int | None = typer.Option(None, "--cpu", help="Pin the loop to this CPU."),
    command_path: str = typer.Option(
        "auto",
        "--command-path",
        help="compiled: the 1 kHz command in compiled code in its own thread (the inputs and "
        "the model in this one); python: both in one Python thread; auto: compiled when the "
        "stages allow it (docs/runtime.md).",
    ),
    resolve_timeout: float = typer.Option(
        5.0, "--resolve-timeout", help="Seconds to find each stream."
    ),
    torque_stream: str | None = typer.Option(
        None, "--torque-stream", help="LSL stream of inverse-dynamics torques (id.sto labels)."
    ),
    calibrate_online: bool = typer.Option(
        False,
        "--calibrate-online",
        help="Calibrate against --torque-stream while walking, command held at zero, then "
        "assist with the accepted parameters (c + Enter confirms; see --auto-assist).",
    ),
    calibration_window: float = typer.Option(
        60.0, "--calibration-window", help="Seconds of walking each online calibration fits."
    ),
    calibration_budget: int = typer.Option(
        2000, "--calibration-budget", help="Evaluations per online calibration."
    ),
    auto_assist: bool = typer.Option(
        False, "--auto-assist", help="End transparent mode at held-out R² >= 0.85, unasked."
    ),
    band_strictness: float = typer.Option(
        1.0,
        "--band-strictness",
        help="Ensemble subjects: assist ratio × the band's bound nearest zero (1), scaled "
        "by this factor; 0 assists the mean alone.",
    ),
    json_out: bool = typer.Option(
        False, "--json", help="Print the loop report as JSON at the end."
    ),
) -> None:
    """Run the model on live LSL streams and publish torques and the exoskeleton command.

    Resolves the EMG stream (type EMG) and the joint-angle stream, runs the EMG stage, the
    model (once per joint-angle frame by default) and the assistance, and a 1 kHz command
    loop; publishes LSL outlets PREFIX_torque_biological, PREFIX_command and, with
    --simulate-actuator, PREFIX_actuator. Ctrl-C or SIGTERM ramp the command to zero and
    close; r + Enter (or SIGUSR1) resets a latched fault once its cause is gone.
    """
    options = dict(locals())
    # A reset asked for (kill -USR1) before the loop runs has nothing to reset; SIGUSR1's
    # default action would end the program. The loop installs its own handler while it runs.
    previous_usr1 = _ignore_early_resets()
    try:
        _run(**options)
    finally:
        if previous_usr1 is not None:
            signal.signal(signal.SIGUSR1, previous_usr1)


def _ignore_early_resets() -> Any:
    if not hasattr(signal, "SIGUSR1") or threading.current_thread() is not threading.main_thread():
        return None

    def early(signum: int, frame: object) -> None:
        log.warning("fault reset asked for (SIGUSR1) before the loop runs: nothing to reset")

    return signal.signal(signal.SIGUSR1, early)


#: How ``nmbc run`` names the session's parameters (error messages name the option).
OPTION_NAMES = {
    "support_ratio": "--support-ratio",
    "limit_nm": "--limit",
    "rate_limit_nm_s": "--rate-limit",
    "rate_hz": "--rate",
    "model_rate_hz": "--model-rate",
    "emg_input": "--emg-input",
    "angle_units": "--angle-units",
    "command_path": "--command-path",
    "exo_condition": "--exo-condition",
    "assist": "--assist",
    "emg_source_id": "--emg-source-id",
    "angle_source_id": "--angle-source-id",
    "duration": "--duration",
    "band_strictness": "--band-strictness",
    "calibrate_online": "--calibrate-online",
    "torque_stream": "--torque-stream",
}


def _run(
    *,
    subject: Path,
    emg_stream: str,
    angle_stream: str,
    angle_type: str,
    emg_source_id: str | None,
    angle_source_id: str | None,
    support_ratio: float,
    limit: float | None,
    rate_limit: float | None,
    record: Path | None,
    exo_condition: str | None,
    name: str | None,
    duration: float | None,
    simulate_actuator: bool,
    actuator_config: Path | None,
    assist: str | None,
    model_rate: float,
    rate: float,
    emg_input: str,
    emg_map: str | None,
    angle_map: str | None,
    angle_units: str,
    safety_file: Path | None,
    outlet_prefix: str,
    realtime: bool,
    cpu: int | None,
    command_path: str,
    resolve_timeout: float,
    torque_stream: str | None,
    calibrate_online: bool,
    calibration_window: float,
    calibration_budget: int,
    auto_assist: bool,
    band_strictness: float,
    json_out: bool,
) -> None:
    """The body of ``nmbc run`` (see :func:`run_command`): a :class:`nmbc.runtime.Session`."""
    from nmbc.runtime.session import Session

    session = Session(
        subject,
        emg_stream=emg_stream,
        angle_stream=angle_stream,
        angle_type=angle_type or None,
        emg_source_id=emg_source_id,
        angle_source_id=angle_source_id,
        support_ratio=support_ratio,
        limit_nm=limit,
        rate_limit_nm_s=rate_limit,
        record=record,
        exo_condition=exo_condition,
        name=name,
        simulate_actuator=simulate_actuator,
        actuator_config=actuator_config,
        assist=tuple(d.strip() for d in assist.split(",") if d.strip()) if assist else None,
        model_rate_hz=model_rate or None,
        rate_hz=rate,
        emg_input=emg_input,
        emg_map=_parse_map(emg_map, "--emg-map"),
        angle_map=_parse_map(angle_map, "--angle-map"),
        angle_units=angle_units,
        safety=safety_file,
        outlet_prefix=outlet_prefix,
        realtime=realtime,
        cpu=cpu,
        command_path=command_path,
        resolve_timeout=resolve_timeout,
        band_strictness=band_strictness,
        online=None
        if not calibrate_online
        else {
            "torque_stream": torque_stream,
            "calibration_window": calibration_window,
            "calibration_budget": calibration_budget,
            "auto_assist": auto_assist,
        },
        names=OPTION_NAMES,
    )
    session.check()  # every option, before the model is built and compiled
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration must be a positive number of seconds, got {duration:g}")
    with session:  # builds the stages, opens the streams, outlets and recording
        _start_operator_input(session)
        report = _run_with_status(session, duration, support_ratio, live=not json_out)
    safety_report = report.extra["safety"]
    if json_out:
        print_json(report.to_dict())
        return
    _print_report(report)
    console.print(
        "limits: "
        + ", ".join(
            f"{key} {v['value']:g} ({v['from']}{'; ' + v['note'] if 'note' in v else ''})"
            for key, v in safety_report.items()
        ),
        highlight=False,
    )
    if report.missed_fraction > 0.01 and "FIFO" not in report.extra["priority"]:
        console.print(
            "[yellow]more than 1 % of deadlines missed[/] at normal priority: on a busy "
            "machine SCHED_FIFO keeps them (allow it, e.g. CAP_SYS_NICE; docs/runtime.md)"
        )
    if record is not None:
        console.print(f"recorded in {record} (export: nmbc recording export {record} --output OUT)")


def _run_with_status(session: Any, duration: float | None, ratio: float, live: bool):
    if not live:
        return session.run(duration)
    from rich.live import Live

    loop, dofs = session.loop, session.dofs
    done = threading.Event()
    with Live("starting…", console=err_console, refresh_per_second=4, transient=False) as view:

        def refresh() -> None:
            while not done.wait(0.5):
                st = loop.status
                if st is not None:
                    line = _status_line(st, dofs, ratio)
                    if session.calibrator is not None:  # the calibration pauses, says why
                        line += "\n" + session.calibrator.status().line()
                    view.update(line)

        t = threading.Thread(target=refresh, name="nmbc-status", daemon=True)
        t.start()
        try:
            return session.run(duration)
        finally:
            done.set()
            t.join(timeout=1.0)
            if loop.status is not None:
                view.update(_status_line(loop.status, dofs, ratio))


def replay_command(
    trial: str = typer.Argument(
        ..., help="Trial folder (emgFilt.sto + ik.sto), or PATH@START:END."
    ),
    speed: float = typer.Option(1.0, "--speed", help="Playback speed (2 = twice as fast)."),
    emg_name: str | None = typer.Option(
        None, "--emg-name", help="EMG stream name (default TRIAL_emg)."
    ),
    angle_name: str | None = typer.Option(
        None, "--angle-name", help="Angle stream name (default TRIAL_angles)."
    ),
    angle_units: str = typer.Option(
        "deg", "--angle-units", help="Units the angle stream carries: deg or rad."
    ),
    torque_name: str | None = typer.Option(
        None, "--torque-name", help="Inverse-dynamics stream name (default TRIAL_torques)."
    ),
    loop: bool = typer.Option(False, "--loop", help="Start again at the end."),
    duration: float | None = typer.Option(None, "--duration", help="Stop after this many seconds."),
    json_out: bool = typer.Option(False, "--json", help="Print what was sent as JSON at the end."),
    realtime: bool = typer.Option(
        True,
        "--realtime/--no-realtime",
        help="Push at SCHED_FIFO priority 5 if allowed (below nmbc run's loop), like hardware.",
    ),
) -> None:
    """Stream a recorded trial as LSL streams in real time (a test bench for `nmbc run`).

    EMG (type EMG) and joint angles (type MoCap) are pushed frame by frame at the trial's rate
    times --speed, each with the trial's own time as its time stamp (shifted to now), with
    channel labels, units and the EMG processing (envelope/raw) in the stream description.
    A trial with inverse dynamics (id.sto) also streams its torques (type Torque, labels as in
    id.sto, e.g. ankle_angle_r_moment), for online calibration.
    """
    from nmbc.io.trial import load_trial
    from nmbc.runtime.replay import TrialReplayer

    if not (math.isfinite(speed) and speed > 0):
        raise ConfigError(f"--speed must be a positive number, got {speed:g}")
    if angle_units not in ("deg", "rad"):
        raise ConfigError(f"--angle-units must be deg or rad, got {angle_units!r}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration must be a positive number of seconds, got {duration:g}")
    tr = load_trial(trial)
    rep = TrialReplayer(
        tr,
        emg_name=emg_name,
        angle_name=angle_name,
        speed=speed,
        angle_units=angle_units,
        loop=loop,
        torque_name=torque_name,
    )
    rep.open()
    if not json_out:
        console.print(
            f"streaming {tr.name} ({tr.duration:.1f} s at {tr.rate:g} Hz, speed {speed:g}"
            f"{', looping' if loop else ''}): EMG '{rep.emg_name}' "
            f"({len(tr.emg.names)} channels, {rep.emg_processing}), angles '{rep.angle_name}' "
            f"({len(rep.coordinates)} coordinates, {angle_units})"
            + (
                f", torques '{rep.torque_name}' ({len(rep.torque_labels)} channels)"
                if rep.torque_labels is not None
                else ""
            )
            + ". Ctrl-C stops.",
            highlight=False,
        )
    from nmbc.runtime.clock import realtime_priority

    # An EMG amplifier keeps its own time; a replay at normal priority on a busy machine pushes
    # frames tens of ms late, and `nmbc run` rightly trips on inputs that old. The pushing
    # thread is created inside the block and keeps the policy; priority 5 stays below the loop.
    # Ctrl-C and SIGTERM set a flag rather than raise: a KeyboardInterrupt inside
    # Thread.join can leave the thread looking finished before it has written its report.
    stop = threading.Event()
    handlers = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in _STOP_SIGNALS}
    try:
        with realtime_priority(realtime, priority=5):
            thread = rep.start(duration=duration, lead=0.5)
        while thread.is_alive() and not stop.is_set():
            thread.join(timeout=0.1)
    finally:
        rep.close()
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    report = rep.report
    if report is None:
        return
    if json_out:
        print_json(
            {
                "trial": tr.name,
                "emg_stream": rep.emg_name,
                "angle_stream": rep.angle_name,
                "torque_stream": rep.torque_name if rep.torque_labels is not None else None,
                **report.to_dict(),
            }
        )
    else:
        console.print(
            f"sent {report.frames} frames in {report.duration_s:.1f} s "
            f"(latest push {report.late_max_s * 1e3:.1f} ms after its time)"
        )


def _help(func: Any) -> str:
    # Typer keeps single newlines of a docstring; join each paragraph into one line.
    paragraphs = (func.__doc__ or "").strip().split("\n\n")
    return "\n\n".join(" ".join(line.strip() for line in p.splitlines()) for p in paragraphs)


def register(app: typer.Typer) -> None:
    """Add ``run``, ``replay`` and ``recording`` to the application."""
    app.command("run", help=_help(run_command))(run_command)
    app.command("replay", help=_help(replay_command))(replay_command)
    recording_app.command("export", help=_help(export_command))(export_command)
    recording_app.command("info", help=_help(info_command))(info_command)
    app.add_typer(recording_app, name="recording")
