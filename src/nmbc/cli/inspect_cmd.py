"""``nmbc inspect FILE``: what is in a table, model or C3D file."""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.table import Table as RichTable

from nmbc.cli._common import console, print_json
from nmbc.errors import DataError
from nmbc.io.sto import is_translational_label, read_table


def inspect_table(path: Path) -> dict:
    """Summary of a ``.sto``/``.mot`` file (see ``nmbc inspect``)."""
    t = read_table(path)
    version = t.metadata.get("version")
    style = (
        "opensim4"
        if version == "3"
        else "version1"
        if version == "1"
        else "ceinms"
        if "nRows" in t.metadata
        else "other"
    )
    units = {}
    for lab in t.labels:
        if lab in t.angular_columns:
            units[lab] = "rad (deg on disk)"
        elif t.in_degrees_on_disk is False and not is_translational_label(lab):
            units[lab] = "rad or unitless"
        else:
            units[lab] = "as on disk (SI)"
    return {
        "path": str(path),
        "kind": "table",
        "title": t.title,
        "header_style": style,
        "columns": list(t.labels),
        "n_columns": t.n_columns,
        "rows": t.n_rows,
        "rate_hz": round(t.rate, 6) if math.isfinite(t.rate) else None,
        "uniform": t.is_uniform,
        "start_s": float(t.time[0]),
        "end_s": float(t.time[-1]),
        "duration_s": t.duration,
        "in_degrees": t.in_degrees_on_disk,
        "angular_columns": list(t.angular_columns),
        "units": units,
        "metadata": t.metadata,
    }


def inspect_model(path: Path, progress=None) -> dict:
    """Summary of an ``.osim`` model (needs the opensim extra); ``progress(stage, done,
    total)`` follows the OpenSim poses that find the crossed coordinates."""
    from nmbc.io.osim import describe_model

    info = describe_model(path, progress=progress)
    return {
        "path": str(path),
        "kind": "model",
        "name": info.name,
        "coordinates": [
            {
                "name": c.name,
                "joint": c.joint,
                "motion_type": c.motion_type,
                "range": [c.range_min, c.range_max],
                "range_deg": [math.degrees(c.range_min), math.degrees(c.range_max)]
                if c.motion_type == "rotational"
                else None,
                "default": c.default_value,
                "locked": c.locked,
                "dependent": c.dependent,
            }
            for c in info.coordinates
        ],
        "muscles": [
            {
                "name": m.name,
                "type": m.kind,
                "max_isometric_force_n": m.max_isometric_force,
                "optimal_fiber_length_m": m.optimal_fiber_length,
                "tendon_slack_length_m": m.tendon_slack_length,
                "pennation_angle_rad": m.pennation_angle_at_optimal,
                "coordinates": list(m.coordinates),
            }
            for m in info.muscles
        ],
    }


def inspect_file(path: Path, progress=None) -> dict:
    """Dispatch on the file type (``progress`` is used for models)."""
    suffix = path.suffix.lower()
    if not path.exists():
        raise DataError("file not found", path)
    if suffix in (".sto", ".mot"):
        return inspect_table(path)
    if suffix == ".osim":
        return inspect_model(path, progress)
    if suffix == ".c3d":
        from nmbc.io.c3d import describe_c3d  # provided by the EMG input stage

        return describe_c3d(path)
    raise DataError(f"unknown file type '{suffix}' (expected .sto, .mot, .osim or .c3d)", path)


def _print_human(info: dict) -> None:
    if info["kind"] == "table":
        console.print(f"[bold]{info['path']}[/]  ({info['header_style']} header)")
        deg = {True: "degrees", False: "radians", None: "not stated"}[info["in_degrees"]]
        rate = "no rate (one row)" if info["rate_hz"] is None else f"{info['rate_hz']:g} Hz"
        console.print(
            f"{info['rows']} rows × {info['n_columns']} columns, {rate}, "
            f"{info['start_s']:g}–{info['end_s']:g} s ({info['duration_s']:.3f} s), "
            f"angles on disk: {deg}"
            + ("" if info["uniform"] else ", [yellow]non-uniform time steps[/]")
        )
        tab = RichTable("column", "units inside nmbc", box=None)
        for c in info["columns"]:
            tab.add_row(c, info["units"][c])
        console.print(tab)
    elif info["kind"] == "model":
        console.print(f"[bold]{info['name']}[/]  {info['path']}")
        tab = RichTable("coordinate", "joint", "type", "range", box=None)
        for c in info["coordinates"]:
            r = c["range_deg"] or c["range"]
            unit = "°" if c["range_deg"] else " m"
            flags = " locked" if c["locked"] else ""
            flags += " dependent" if c["dependent"] else ""
            tab.add_row(
                c["name"], c["joint"], c["motion_type"] + flags, f"{r[0]:.1f} … {r[1]:.1f}{unit}"
            )
        console.print(tab)
        tab = RichTable("muscle", "F_max (N)", "L_opt (m)", "L_slack (m)", "crosses", box=None)
        for m in info["muscles"]:
            tab.add_row(
                m["name"],
                f"{m['max_isometric_force_n']:.0f}",
                f"{m['optimal_fiber_length_m']:.4f}",
                f"{m['tendon_slack_length_m']:.4f}",
                ", ".join(m["coordinates"]),
            )
        console.print(tab)
    else:
        console.print_json(data=info)


def register(app: typer.Typer) -> None:
    """Add ``inspect`` to the application."""

    @app.command("inspect")
    def inspect(
        file: Path = typer.Argument(..., help=".sto/.mot table, .osim model or .c3d file."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """Show what a file holds: columns, rows, rate and units; or coordinates and muscles."""
        if file.suffix.lower() == ".osim" and file.exists():
            from nmbc.cli._progress import progress_bars

            with progress_bars(not as_json) as progress:
                info = inspect_file(file, progress)
        else:
            info = inspect_file(file)
        if as_json:
            print_json(info)
        else:
            _print_human(info)
