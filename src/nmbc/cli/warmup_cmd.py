"""``nmbc warmup``: compile the numba kernels the commands need, now and visibly."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from nmbc.cli._common import console, print_json


def register(app: typer.Typer) -> None:
    """Add ``warmup``."""

    @app.command("warmup")
    def warmup_cmd(
        subject: Path | None = typer.Argument(
            None, help="Subject file (default: the shipped generic subject)."
        ),
        calibrate: bool = typer.Option(
            False, "--calibrate", help="Also compile the calibration's kernels."
        ),
        clear: bool = typer.Option(
            False,
            "--clear",
            help="Delete nmbc's numba cache first, so that everything compiles (a first run).",
        ),
        jobs: int = typer.Option(
            1,
            "--jobs",
            "-j",
            help="Parts compiled at once, one process each (0: one per CPU); they share "
            "callees, which each process compiles again, so 1 was fastest on 2 cores.",
        ),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Compile the model's kernels now (once after an install or update; cached afterwards).

        The first command after an install or an update compiles the numba kernels it needs
        (estimate, run and calibrate: tens of seconds in all); later runs load them from
        numba's cache (NUMBA_CACHE_DIR if set, else __pycache__ beside nmbc's sources). This
        compiles what estimate, evaluate and run need (with --calibrate, calibrate too) on a
        short synthetic trial, naming each kernel as it compiles (--jobs: parts in processes of
        their own, side by side).
        """
        import os

        from nmbc._cache import cache_dirs, cache_location, clear_numba_cache
        from nmbc._warmup import DEFAULT_PARTS, warmup
        from nmbc.errors import ConfigError

        t_start = time.perf_counter()
        cleared = len(clear_numba_cache()) if clear else 0
        parts = (*DEFAULT_PARTS, "calibrate") if calibrate else DEFAULT_PARTS

        def on_part(part: str) -> None:
            if not as_json:
                console.print(f"warming up {part}…", highlight=False)

        if jobs < 0:
            raise ConfigError(f"--jobs must be 0 (one per CPU) or more, got {jobs}")
        if subject is not None and not subject.is_file():
            raise ConfigError(f"{subject}: subject file not found")
        n_jobs = jobs or min(len(parts), os.cpu_count() or 1)
        report = warmup(parts, subject=subject, on_part=on_part, jobs=n_jobs)
        dirs = [str(d) for d in cache_dirs()]
        if as_json:
            print_json(
                {
                    "seconds": {k: round(v, 3) for k, v in report.seconds.items()},
                    "wall_seconds": round(time.perf_counter() - t_start, 3),
                    "jobs": n_jobs,
                    "compiled": [{"kernel": k, "seconds": round(s, 3)} for k, s in report.compiled],
                    "skipped": report.skipped,
                    "cleared_files": cleared,
                    "cache_dirs": dirs,
                }
            )
            return
        if clear:
            console.print(f"cleared {cleared} cached files", highlight=False)
        for part, seconds in report.seconds.items():
            console.print(f"{part}: {seconds:.1f} s", highlight=False)
        wall = time.perf_counter() - t_start
        for what, why in report.skipped.items():
            console.print(f"[yellow]skipped {what}[/]: {why}", soft_wrap=True)
        for kernel, seconds in sorted(report.compiled, key=lambda c: -c[1]):
            console.print(f"  {seconds:6.1f} s  {kernel}", highlight=False)
        n = len(report.compiled)
        if n:
            console.print(
                f"compiled {n} kernels in {wall:.1f} s; cached in {cache_location()}",
                highlight=False,
                soft_wrap=True,
            )
        else:
            console.print(f"everything was cached already ({wall:.1f} s)", highlight=False)
