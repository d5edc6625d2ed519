"""``nmbc demo``: the virtual NMBC experiment end to end (see ``docs/demo.md``)."""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import typer

from nmbc.cli._common import console, err_console, print_json
from nmbc.errors import NmbcError


def register(app: typer.Typer) -> None:
    """Add ``demo`` to the application."""

    @app.command("demo")
    def demo(
        output: Path = typer.Option(Path("nmbc-demo"), "--output", "-o", help="Output folder."),
        quick: bool = typer.Option(
            False, "--quick", help="One subject, short conditions (about a minute)."
        ),
        subjects: int | None = typer.Option(
            None, "--subjects", min=1, max=6, help="Number of virtual subjects (default 6)."
        ),
        full_protocol: bool = typer.Option(
            False,
            "--full-protocol",
            help="The paper's 3 min per condition (about 5 minutes for six subjects).",
        ),
        workers: int | None = typer.Option(
            None,
            "--workers",
            min=1,
            help="Processes (with --ensemble: the Dask local cluster's workers, default one "
            "per core).",
        ),
        seed: int = typer.Option(0, "--seed", help="Seed of everything random."),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
        online_calibration: bool = typer.Option(
            False,
            "--online-calibration",
            help="Instead: each person walks transparent, is calibrated online from the "
            "session's streams, the accepted subject is swapped in, then assisted.",
        ),
        ensemble: int | None = typer.Option(
            None,
            "--ensemble",
            help="Calibrate each person as an ensemble of N (N >= 2, on Dask) and assist "
            "through the band, as nmbc run does; the summary gives the band's coverage of the "
            "true torque, its width and the effective support ratio.",
        ),
    ) -> None:
        """Calibrate virtual subjects, run non-assisted and assisted walking, write the report.

        Everything is simulated (virtual people, a stated hypothesis for their response to
        assistance); NMBC itself (EMG stage, model, calibration, assistance, controller,
        actuator, analysis) is the real code. The report says what the numbers do and do not
        show.
        """
        from rich.progress import (
            BarColumn,
            Progress,
            TaskProgressColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        from nmbc.analysis import AnalysisOptions, analyze, load_recording
        from nmbc.analysis.report import write_report
        from nmbc.virtual.demo import DemoConfig, run_demo, save_summary
        from nmbc.virtual.report import preamble_html, text_summary

        if quick and full_protocol:
            err_console.print("error: --quick and --full-protocol exclude each other")
            raise typer.Exit(2)
        if online_calibration and full_protocol:
            err_console.print(
                "error: --online-calibration and --full-protocol exclude each other (the online "
                "session walks level, not the protocol)"
            )
            raise typer.Exit(2)
        if ensemble is not None and online_calibration:
            err_console.print(
                "error: --ensemble and --online-calibration exclude each other (the online "
                "session calibrates one parameter set at a time)"
            )
            raise typer.Exit(2)
        if ensemble is not None:
            from nmbc.virtual.ensemble import check_members

            try:
                check_members(ensemble)
            except NmbcError as exc:
                err_console.print(f"error: {exc}")
                raise typer.Exit(2) from exc
        if quick:
            config = DemoConfig.quick()
        elif full_protocol:
            config = DemoConfig.full_protocol()
        else:
            config = DemoConfig()
        if subjects is not None:
            config = replace(config, subjects=subjects)
        if workers is not None:
            config = replace(config, workers=workers)
        elif ensemble is not None:  # the Dask local cluster: one worker per core, as elsewhere
            config = replace(config, workers=os.cpu_count() or 1)
        config = replace(config, seed=seed, ensemble=ensemble or 0)

        if online_calibration:
            _online_demo(output, quick, config, json_out)
            return
        start = time.perf_counter()
        weights = {"calibration": 0.4, "non-assisted": 0.3, "assisted": 0.3}
        done: dict[str, dict[str, float]] = {}
        out = console if not json_out else err_console
        where = (
            f"an ensemble of {config.ensemble} per subject on {config.workers} Dask worker(s)"
            if config.ensemble
            else f"{config.workers} process(es)"
        )
        out.print(
            f"[bold]nmbc demo[/]: {config.subjects} virtual subject(s), "
            f"{config.condition_duration:g} s per condition, {where}; "
            "everything here is simulated (see the report)."
        )
        try:
            with Progress(
                TextColumn("{task.description:<28}"),
                BarColumn(),
                TaskProgressColumn(),
                TextColumn("{task.fields[stage]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=out,
                transient=False,
            ) as progress:
                tasks = {
                    f"subject{i}": progress.add_task(f"subject{i}", total=1.0, stage="waiting")
                    for i in range(1, config.subjects + 1)
                }

                def report(subject: str, stage: str, fraction: float) -> None:
                    stages = done.setdefault(subject, {})
                    stages[stage] = max(stages.get(stage, 0.0), fraction)
                    total = sum(weights[k] * v for k, v in stages.items() if k in weights)
                    progress.update(tasks[subject], completed=min(total, 1.0), stage=stage)

                summaries = run_demo(config, output, report)
                summary_path = save_summary(summaries, config, output / "summary.json")
                analysis_task = progress.add_task("analysis and report", total=1.0, stage="")
                recordings = [load_recording(p) for s in summaries for p in s.recordings.values()]
                result = analyze(recordings, AnalysisOptions())
                files = write_report(
                    result,
                    output / "report",
                    title="nmbc demo: a virtual NMBC experiment (simulated)",
                    preamble_html=preamble_html(summaries, config),
                )
                progress.update(analysis_task, completed=1.0)
        except NmbcError as exc:
            err_console.print(f"error: {exc}")
            raise typer.Exit(getattr(exc, "exit_code", 2)) from exc
        elapsed = time.perf_counter() - start
        if json_out:
            import json

            print_json(json.loads(summary_path.read_text()))
            return
        for line in text_summary(summaries, config):
            console.print(line)
        console.print(f"report: [bold]{files.html}[/] ({elapsed:.0f} s)")
        console.print(f"summary: {summary_path}; recordings: {output / 'recordings'}")


def _online_demo(output: Path, quick: bool, config, json_out: bool) -> None:
    """``nmbc demo --online-calibration`` (:mod:`nmbc.virtual.online`)."""
    import json

    from nmbc import distributed as dd
    from nmbc.control import load_control_config
    from nmbc.control.passivity import design_controller
    from nmbc.virtual.online import OnlineDemoConfig, run_online_subject, text_lines

    oc = OnlineDemoConfig.quick() if quick else OnlineDemoConfig()
    out = console if not json_out else err_console
    out.print(
        f"[bold]nmbc demo --online-calibration[/]: {config.subjects} virtual subject(s), "
        f"{oc.duration:g} s of walking each (transparent until a calibrated subject is "
        "accepted, then assisted); everything here is simulated."
    )
    start = time.perf_counter()
    output.mkdir(parents=True, exist_ok=True)
    design, _ = design_controller(load_control_config())
    summaries = []
    try:
        with dd.dask_client(None, 1, numba_threads=1) as (client, _info):
            for i in range(1, config.subjects + 1):
                s = run_online_subject(i, oc, output, config.seed, design, client=client)
                summaries.append(s)
                if not json_out:
                    for line in text_lines([s]):
                        console.print(line, highlight=False)
    except NmbcError as exc:
        err_console.print(f"error: {exc}")
        raise typer.Exit(getattr(exc, "exit_code", 2)) from exc
    from dataclasses import asdict

    data = {"config": asdict(oc), "seed": config.seed,
            "subjects": [s.as_dict() for s in summaries]}  # fmt: skip
    path = output / "online_summary.json"
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
    if json_out:
        print_json(json.loads(path.read_text()))
        return
    console.print(f"summary: {path}; recordings: {output / 'recordings'} "
                  f"({time.perf_counter() - start:.0f} s)")  # fmt: skip
