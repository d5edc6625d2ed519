"""``nmbc recording export|info``: recordings made by ``nmbc run --record``.

The ``recording`` group is registered with ``run`` and ``replay`` by
:func:`nmbc.cli.runtime_cmd.register` (the command list of :mod:`nmbc.cli.app` names that
module for all three).
"""

from __future__ import annotations

from pathlib import Path

import typer

from nmbc.cli._common import console, print_json

__all__ = ["export_command", "info_command", "recording_app"]

recording_app = typer.Typer(
    help="Recordings made by `nmbc run --record`: export to OpenSim tables, summarise.",
    no_args_is_help=True,
)


def export_command(
    directory: Path = typer.Argument(..., help="Recording folder made by `nmbc run --record`."),
    output: Path = typer.Option(..., "--output", "-o", help="Folder for the .sto files."),
    conditions: Path | None = typer.Option(
        None, "--conditions", help="Conditions CSV (start_s,end_s,label,kind) to put beside it."
    ),
    verify: bool = typer.Option(
        True,
        "--verify/--no-verify",
        help="Check every record's checksum (default; --no-verify: the last 64 per stream).",
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Export a recording to OpenSim .sto files and recording.toml, as `nmbc analyze` reads them.

    angles.sto, emg.sto (excitations), torque_biological.sto, torque_exo.sto (the measured
    actuator torque if any, else the command), torque_command.sto, emg_input.sto.
    """
    from nmbc.runtime.recording import export_recording

    res = export_recording(directory, output, verify_all=verify, conditions=conditions)
    if json_out:
        print_json(res.to_dict())
        return
    for name, path in res.files.items():
        rows = res.rows.get(name)
        console.print(f"{path}" + (f"  ({rows} rows)" if rows is not None else ""), highlight=False)
    if res.faults:
        console.print(
            f"[yellow]{res.faults} fault(s) recorded[/] (see recording.toml, events.jsonl)"
        )


def info_command(
    directory: Path = typer.Argument(..., help="Recording folder."),
    json_out: bool = typer.Option(False, "--json", help="Print as JSON."),
) -> None:
    """What a recording holds: streams, samples, rates, faults, whether it ended cleanly."""
    from nmbc.runtime.recording import read_recording

    rec = read_recording(directory)
    streams = {}
    for name, s in rec.streams.items():
        span = float(s.timestamp[-1] - s.timestamp[0]) if s.n_records > 1 else 0.0
        streams[name] = {
            "kind": s.kind,
            "channels": list(s.channel_names),
            "records": s.n_records,
            "duration_s": span,
            "rate_hz": (s.n_records - 1) / span if span > 0 else None,
            "nominal_rate_hz": s.nominal_rate,
            "dropped_records": s.dropped_records,
            "dropped_bytes": s.dropped_bytes,
        }
    info = {
        "path": str(directory),
        "subject": rec.session.get("subject"),
        "support_ratio": rec.session.get("support_ratio"),
        "exo_condition": rec.session.get("exo_condition"),
        "started": rec.session.get("started"),
        "ended": rec.session.get("ended"),
        "completed": "ended" in rec.session,
        "streams": streams,
        "faults": rec.faults,
    }
    if json_out:
        print_json(info)
        return
    console.print(
        f"[bold]{directory}[/]: subject {info['subject']}, support {info['support_ratio']}, "
        f"{'ended cleanly' if info['completed'] else '[yellow]did not end cleanly[/]'}"
    )
    for name, s in streams.items():
        rate_txt = f"{s['rate_hz']:.1f} Hz" if s["rate_hz"] else "-"
        torn = (
            f", torn end dropped ({s['dropped_records']} records)"
            if s["dropped_records"] or s["dropped_bytes"]
            else ""
        )
        console.print(
            f"  {name:18s} {s['kind']:6s} {s['records']:8d} records  {s['duration_s']:8.2f} s  "
            f"{rate_txt}{torn}",
            highlight=False,
        )
    for f in rec.faults:
        console.print(
            f"  [red]fault[/] {f.get('time')}: {f.get('cause')}: {f.get('detail')}", highlight=False
        )
