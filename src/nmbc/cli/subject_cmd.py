"""``nmbc subject create|import-ceinms|check``: make and check subject files."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table as RichTable

from nmbc.cli._common import console, print_json
from nmbc.errors import ConfigError


def _split(values: list[str]) -> list[str]:
    out: list[str] = []
    for v in values:
        out.extend(p.strip() for p in v.split(",") if p.strip())
    return out


def _channels(specs: list[str]) -> dict[str, list[str]] | None:
    if not specs:
        return None
    out: dict[str, list[str]] = {}
    for spec in specs:
        name, sep, muscles = spec.partition("=")
        if not sep or not name.strip() or not muscles.strip():
            raise ConfigError(f"--channel '{spec}': use NAME=muscle1,muscle2")
        out[name.strip()] = _split([muscles])
    return out


def _summary(subject) -> dict:
    return {
        "name": subject.name,
        "path": None if subject.path is None else str(subject.path),
        "geometry": str(subject.geometry_path),
        "muscles": list(subject.muscle_names),
        "dofs": {k: list(v) for k, v in subject.data.dofs.items()},
        "channels": {k: list(v) for k, v in subject.data.channels.items()},
        "excitation_sources": subject.excitation_sources(),
        "strength_groups": {k: list(v) for k, v in subject.strength_groups().items()},
        "model": subject.data.model.model_dump(exclude_none=True),
    }


def _print_summary(subject, written: Path | None = None) -> None:
    if written is not None:
        console.print(f"wrote [bold]{written}[/]")
    console.print(
        f"subject [bold]{subject.name}[/]: {len(subject.muscle_names)} muscles, "
        f"{len(subject.dof_names)} DOFs, {len(subject.channel_names)} EMG channels; "
        f"model {subject.data.model.mode}, {subject.data.model.tendon} tendon"
    )
    tab = RichTable("muscle", "F_max (N)", "L_opt (m)", "L_slack (m)", "penn (°)", "E", "strength",
                    box=None)  # fmt: skip
    import math

    for name, m in subject.data.muscles.items():
        tab.add_row(
            name,
            f"{m.max_isometric_force:.0f}",
            f"{m.optimal_fiber_length:.4f}",
            f"{m.tendon_slack_length:.4f}",
            f"{math.degrees(m.pennation_angle):.1f}",
            f"{m.shape_factor:.3f}",
            f"{m.strength:.3f}",
        )
    console.print(tab)


def register(app: typer.Typer) -> None:
    """Add the ``subject`` command group."""
    group = typer.Typer(help="Create, import and check subject files.", no_args_is_help=True)
    app.add_typer(group, name="subject")

    @group.command(
        "create",
        help="Create a subject from an OpenSim model's muscle parameters (opensim extra), its "
        "DOFs from the geometry. Arguments, geometry and DOFs are checked before OpenSim loads.",
    )
    def create(
        osim: Path = typer.Option(
            ..., "--osim", help="OpenSim model (.osim) to take parameters from."
        ),
        muscles: list[str] = typer.Option(
            ..., "--muscles", help="Muscles to include (comma separated or repeated)."
        ),
        geometry: str = typer.Option(
            ...,
            "--geometry",
            help="nmbc geometry file for them, or the name of a shipped one "
            "(nmbc geometry list), e.g. gait2392_lowerleg.",
        ),
        output: Path = typer.Option(..., "--output", "-o", help="Subject file to write (.toml)."),
        dofs: list[str] = typer.Option(
            [],
            "--dofs",
            help="Degrees of freedom (default: every coordinate of the geometry the muscles "
            "cross).",
        ),
        channel: list[str] = typer.Option(
            [],
            "--channel",
            help="EMG channel mapping NAME=muscle1,muscle2 (repeat; default: one "
            "channel per muscle, named after it).",
        ),
        name: str = typer.Option(None, "--name", help="Subject name (default: the model's)."),
        tendon: str = typer.Option("elastic", "--tendon", help="elastic or stiff."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Create a subject file (help text in the decorator)."""
        from nmbc.cli._progress import progress_bars
        from nmbc.model.create import create_subject
        from nmbc.model.subject import load_subject, save_subject

        with progress_bars(not as_json) as progress:
            subject = create_subject(
                osim, _split(muscles), geometry, output, dofs=_split(dofs) or None,
                channels=_channels(channel), name=name, tendon=tendon, progress=progress,
            )  # fmt: skip
        written = save_subject(subject, output, header=f"nmbc subject created from {osim.name}")
        subject = load_subject(written)
        if as_json:
            print_json({"written": str(written), **_summary(subject)})
        else:
            _print_summary(subject, written)

    @group.command("import-ceinms")
    def import_ceinms(
        xml: Path = typer.Argument(..., help="CEINMS or CEINMS-RT subject file (.xml)."),
        geometry: str = typer.Option(
            ...,
            "--geometry",
            help="nmbc geometry file for its muscles, or the name of a shipped one "
            "(nmbc geometry list).",
        ),
        output: Path = typer.Option(..., "--output", "-o", help="Subject file to write (.toml)."),
        tendon: str = typer.Option(
            "stiff", "--tendon", help="elastic or stiff (CEINMS-RT's default: stiff)."
        ),
        mode: str = typer.Option(
            "ceinms-rt", "--mode", help="ceinms-rt (reproduce CEINMS-RT) or nmbc (nmbc's curves)."
        ),
        emg_config: Path = typer.Option(
            None, "--emg-config", help="CEINMS-RT executionEMG.xml to take maxEMG (MVC peaks) from."
        ),
        name: str = typer.Option(None, "--name", help="Subject name (default: the file's stem)."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Import a CEINMS subject (pennation in degrees → rad, channels, DoFs, strength groups)."""
        from nmbc.geometry.packaged import resolve_geometry
        from nmbc.model.ceinms import import_ceinms_subject, read_ceinms_max_emg
        from nmbc.model.subject import load_subject, save_subject

        geometry = resolve_geometry(geometry)
        if tendon not in ("elastic", "stiff"):
            raise ConfigError(f"--tendon must be elastic or stiff, got '{tendon}'")
        if mode not in ("ceinms-rt", "nmbc"):
            raise ConfigError(f"--mode must be ceinms-rt or nmbc, got '{mode}'")
        subject = import_ceinms_subject(xml, geometry, output, name=name, tendon=tendon, mode=mode)
        if emg_config is not None:
            peaks = read_ceinms_max_emg(emg_config, list(subject.channel_names))
            subject = import_ceinms_subject(
                xml, geometry, output, name=name, tendon=tendon, mode=mode, max_emg=peaks
            )
        written = save_subject(subject, output, header=f"nmbc subject imported from {xml.name}")
        subject = load_subject(written)
        if as_json:
            print_json({"written": str(written), **_summary(subject)})
        else:
            _print_summary(subject, written)

    @group.command("check")
    def check(
        subject_file: Path = typer.Argument(..., help="Subject file (.toml)."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Validate a subject file and its geometry file, and summarise them."""
        from nmbc.model.subject import check_geometry, load_subject

        subject = load_subject(subject_file)
        geo = check_geometry(subject)
        if as_json:
            print_json({"valid": True, **_summary(subject), "geometry_file": geo})
        else:
            _print_summary(subject)
            own = {
                m: t
                for m, t in subject.excitation_sources().items()
                if not t.startswith(("channel", "mean"))
            }
            if own:
                console.print(
                    "without EMG of their own: " + "; ".join(f"{m}: {t}" for m, t in own.items()),
                    highlight=False,
                    soft_wrap=True,
                )
            console.print(
                f"geometry {geo['path']}: {len(geo['muscles'])} muscles, coordinates "
                f"{', '.join(geo['coordinates'])}; every muscle and DOF of the subject is in it",
                highlight=False,
                soft_wrap=True,
            )
