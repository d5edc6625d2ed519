"""``nmbc batch``: one calibration, estimate, evaluation or validation per manifest row, on Dask."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from nmbc.cli._common import console, err_console, print_json


def register(app: typer.Typer) -> None:
    """Add ``batch``."""

    @app.command("batch")
    def batch_cmd(
        manifest: Path = typer.Argument(
            ...,
            help="CSV with columns subject,trial,task (task: calibrate, estimate, "
            "evaluate, validate); optional dofs, seed, max_evaluations.",
        ),
        output: Path = typer.Option(..., "--output", "-o", help="Folder for the results."),
        scheduler: str = typer.Option(
            None,
            "--scheduler",
            help="Dask scheduler tcp://HOST:PORT (default: $NMBC_DASK_SCHEDULER, else a local "
            "cluster).",
        ),
        workers: int = typer.Option(
            None, "--workers", help="Local cluster worker processes (default: one per core)."
        ),
        connect_timeout: float = typer.Option(
            10.0, "--connect-timeout", help="Seconds to reach the --scheduler."
        ),
        dofs: str = typer.Option(None, "--dofs", help="DOFs of rows that give none (a,b)."),
        seed: int = typer.Option(None, "--seed", help="Seed of rows that give none."),
        max_evaluations: int = typer.Option(
            None, "--max-evaluations", help="Calibration budget of rows that give none."
        ),
        level: float = typer.Option(0.9, "--level", help="Band of ensemble subjects (0.9)."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
        as_json: bool = typer.Option(False, "--json", help="Print the rows as JSON."),
    ) -> None:
        """Run every row of a manifest (a cohort), one Dask task per row.

        Each row writes into OUTPUT/<id>/ and ends with result.json; OUTPUT/summary.csv lists
        every row. Rows already done (result.json ok) are skipped when run again. A row naming
        a missing file is reported and the others run; the exit code is then 2.
        """
        from nmbc.batch import run_batch

        defaults = {}
        if dofs:
            defaults["dofs"] = [d.strip() for d in dofs.split(",") if d.strip()]
        if seed is not None:
            defaults["seed"] = seed
        if max_evaluations is not None:
            defaults["max_evaluations"] = max_evaluations
        progress = None
        task = None
        if not quiet and not as_json:
            progress = Progress(
                TextColumn("[bold]batch[/]"), BarColumn(),
                TextColumn("{task.completed:>4.0f}/{task.total:.0f} rows"),
                TextColumn("{task.fields[note]}"), TimeElapsedColumn(),
                console=console, transient=False,
            )  # fmt: skip
            task = progress.add_task("rows", total=0, note="")
        counts = {"ok": 0, "error": 0, "skipped": 0, "retried": 0}

        def on_row(r) -> None:
            counts[r.status] += 1
            counts["retried"] += int(r.retried and r.status != "skipped")
            if r.status == "error":
                err_console.print(f"nmbc: {escape(r.error)}", soft_wrap=True, highlight=False)
            if progress is not None and task is not None and r.status != "skipped":
                note = f"{counts['ok']} ok, {counts['error']} failed"
                if counts["retried"]:
                    note += f", {counts['retried']} retried (a worker died)"
                progress.update(task, advance=1, note=note)

        def on_submitted(n: int) -> None:
            if progress is not None and task is not None:
                progress.update(task, total=n)

        kw = dict(
            scheduler=scheduler,
            workers=workers,
            connect_timeout=connect_timeout,
            level=level,
            defaults=defaults,
            on_row=on_row,
            on_submitted=on_submitted,
        )
        if progress is not None:
            with progress:
                report = run_batch(manifest, output, **kw)
        else:
            report = run_batch(manifest, output, **kw)
        if as_json:
            print_json({"summary": str(report.summary), "cluster": report.cluster,
                        "counts": report.counts(), "exit_code": report.exit_code,
                        "rows": [r.csv_row() for r in report.rows]})  # fmt: skip
        else:
            c = report.counts()
            console.print(
                f"{len(report.rows)} rows: {c.get('ok', 0)} ok, {c.get('skipped', 0)} skipped "
                f"(done before), {c.get('error', 0)} failed; {report.wall_time_s:.1f} s on "
                f"{escape(report.cluster)} → [bold]{escape(str(report.summary))}[/]",
                soft_wrap=True,
            )
            retried = [r.row.number for r in report.rows if r.retried and r.status != "skipped"]
            if retried:
                console.print(
                    f"[yellow]row(s) {', '.join(map(str, retried))} ran again: their worker "
                    "died while running them[/]"
                )
        if report.exit_code:
            raise typer.Exit(report.exit_code)
