"""``nmbc calibrate``: pre-tuning (optional) and simulated annealing of a subject's muscles."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import time
from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table as RichTable

from nmbc.cli import _trial_options as T  # noqa: N812
from nmbc.cli._common import console, err_console, print_json
from nmbc.errors import ConfigError


def _split(values: list[str]) -> list[str]:
    out: list[str] = []
    for v in values:
        out.extend(p.strip() for p in v.split(",") if p.strip())
    return out


def _check_output(output: Path, subject: Path) -> None:
    """``--output`` must be a file we can write, and not the input subject (or a link to it)."""
    from nmbc._files import check_output_file

    check_output_file(output, "calibrated subject (--output)")
    if output.exists() and subject.exists() and os.path.samefile(output, subject):
        raise ConfigError(
            f"--output {output} is the input subject {subject}: write the calibrated subject "
            "to a new file (the input is what the calibration started from)"
        )


def _save_replacing(save, subject, output: Path, **kw) -> Path:
    """``save(subject, tmp)`` into a new file beside ``output``, renamed over it: a symlink
    planted at ``output`` is replaced, never written through, and a reader never sees half a
    file."""
    folder = output.parent
    folder.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    tmp = folder / f".{output.name}.{os.getpid()}.tmp"
    os.close(os.open(tmp, flags, 0o644))
    try:
        save(subject, tmp, **kw)
        os.replace(tmp, output)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return output


def register(app: typer.Typer) -> None:
    """Add ``calibrate``."""

    @app.command("calibrate")
    def calibrate_cmd(
        subject: Path = typer.Argument(..., help="Subject file (.toml) to calibrate."),
        trials: list[str] = typer.Argument(
            None,
            help="Trials with inverse dynamics: folders or trial TOMLs, each as PATH, "
            "PATH@START:END or PATH@t=START:END (file time); --emg/--angles/--torques/--grf "
            "add one trial made of those files.",
        ),
        output: Path = typer.Option(..., "--output", "-o", help="Calibrated subject to write."),
        emg: Path = T.EMG,
        angles: Path = T.ANGLES,
        torques: Path = T.TORQUES,
        grf: Path = T.GRF,
        seed: int = typer.Option(0, "--seed", help="Random seed (same seed, same result)."),
        dofs: list[str] = typer.Option(
            [], "--dofs", help="DOFs to fit (default: every DOF with inverse dynamics)."
        ),
        muscles: list[str] = typer.Option(
            [], "--muscles", help="Muscles to calibrate (default: all on the DOFs)."
        ),
        parameters: str = typer.Option(
            None,
            "--parameters",
            help="Preset (nmbc, ceinms) or comma-separated kinds (default: the --settings "
            "preset's).",
        ),
        bounds: list[str] = typer.Option(
            [], "--bounds", help="KIND=LOW:HIGH or KIND=N% (relative), repeatable."
        ),
        scope: list[str] = typer.Option(
            [], "--scope", help="KIND=muscle|group|global, repeatable (e.g. strength=muscle)."
        ),
        tendon: str = typer.Option(
            None, "--tendon", help="Calibrate (and write) with this tendon: elastic or stiff."
        ),
        max_evaluations: int = typer.Option(
            None, "--max-evaluations", help="Evaluation cap (default: the settings' budget)."
        ),
        temperature: float = typer.Option(
            None, "--temperature", help="Absolute initial temperature T (CEINMS: 20)."
        ),
        relative_temperature: float = typer.Option(
            None,
            "--relative-temperature",
            help="Initial temperature as a fraction of the starting objective (default 0.02).",
        ),
        reduction: float = typer.Option(0.3, "--rt", help="Temperature reduction RT."),
        ns: int = typer.Option(15, "--ns", help="Sweeps between step adjustments NS."),
        nt: int = typer.Option(5, "--nt", help="Step adjustments per temperature NT."),
        epsilon: float = typer.Option(1e-3, "--epsilon", help="Termination tolerance ε."),
        n_epsilon: int = typer.Option(2, "--n-epsilon", help="Stages compared for ε (N_ε)."),
        normalise: str = typer.Option(
            None, "--normalise", help="Objective normalisation: none or variance."
        ),
        penalty_weight: float = typer.Option(
            None, "--penalty-weight", help="Fibre-length penalty weight (0: off)."
        ),
        no_spike_rule: bool = typer.Option(
            False, "--no-spike-rule", help="Count inverse-dynamics spike frames too."
        ),
        unscaled: Path = typer.Option(
            None, "--unscaled-osim", help="Generic (unscaled) .osim for pre-tuning."
        ),
        scaled: Path = typer.Option(
            None, "--scaled-osim", help="The person's scaled .osim for pre-tuning."
        ),
        preset: str = typer.Option(
            "nmbc", "--settings", help="Calibration settings preset: nmbc or ceinms."
        ),
        emg_floor: float = typer.Option(
            None,
            "--emg-floor",
            help="Rise per second of the EMG floor subtracted from each channel, written to the "
            "calibrated subject (0: none; default: the preset's, nmbc 0.005).",
        ),
        prior_weight: float = typer.Option(
            None, "--prior-weight", help="MAP prior towards the starting values (0: off)."
        ),
        ensemble: int = typer.Option(
            None,
            "--ensemble",
            help="Calibrate N parameter sets (seeds SEED..SEED+N-1, each but the first on a "
            "random half of the gait cycles) on Dask and store all N (a confidence band on "
            "every estimate).",
        ),
        scheduler: str = typer.Option(
            None,
            "--scheduler",
            help="Dask scheduler tcp://HOST:PORT for --ensemble (default: $NMBC_DASK_SCHEDULER, "
            "else a local cluster).",
        ),
        workers: int = typer.Option(
            None, "--workers", help="Local cluster worker processes (default: one per core)."
        ),
        connect_timeout: float = typer.Option(
            10.0, "--connect-timeout", help="Seconds to reach the --scheduler."
        ),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Calibrate a subject's muscle parameters against inverse-dynamics torque.

        Simulated annealing (Corana/Goffe, CEINMS-RT schedule) of the chosen parameters; the
        objective is the mean squared torque error over trials, DOFs and frames, with a
        fibre-length penalty and inverse-dynamics spike frames excluded. Ctrl-C stops early and
        keeps the best parameters found so far.
        """
        from dataclasses import replace

        from nmbc.calibration.calibrator import CalibrationSettings, Calibrator, preset_settings
        from nmbc.calibration.parameters import parse_parameter_list
        from nmbc.calibration.pretune import pretune_subject
        from nmbc.model.subject import load_subject, save_subject

        # The output first: a calibration can take minutes, and must not end in an error
        # about where to write it (or overwrite the subject it started from).
        _check_output(output, subject)
        subj = load_subject(subject)
        trials = T.cli_trials(list(trials or []), T.explicit(emg, angles, torques, grf))
        trial_names = [t if isinstance(t, str) else t.name for t in trials]
        if tendon is not None:
            if tendon not in ("elastic", "stiff"):
                raise ConfigError(f"--tendon must be elastic or stiff, got '{tendon}'")
            from nmbc.model.subject import Subject

            raw = subj.data.model_dump(exclude_none=True)
            raw["model"]["tendon"] = tendon
            subj = Subject.from_dict(raw, subj.path)
        pretune_report = None
        if unscaled is not None and scaled is not None:
            # Pre-tune the muscles calibration will use (those on the fitted DOFs).
            from nmbc.calibration.calibrator import restrict_subject

            on = _split(muscles) or (
                list(restrict_subject(subj, _split(dofs)).muscle_names) if dofs else None
            )
            subj, pretune_report = pretune_subject(subj, unscaled, scaled, muscles=on)
        elif unscaled is not None or scaled is not None:
            msg = (
                "pre-tuning skipped: it needs both --unscaled-osim and --scaled-osim "
                "(only one model given)"
            )
            (err_console if as_json else console).print(f"[yellow]{msg}[/]", soft_wrap=True)
            pretune_report = {"skipped": msg}
        else:
            pretune_report = {"skipped": "no models given (--unscaled-osim, --scaled-osim)"}

        base = preset_settings(preset)
        ann = replace(
            base.annealing,
            temperature=temperature if temperature is not None else base.annealing.temperature,
            temperature_reduction=reduction,
            n_step_cycles=ns,
            n_temperature_steps=nt,
            tolerance=epsilon,
            n_tolerance=n_epsilon,
        )
        if max_evaluations is not None:
            ann = replace(ann, max_evaluations=max_evaluations)
        obj = base.objective
        if normalise is not None:
            obj = replace(obj, normalise=normalise)  # type: ignore[arg-type]
        if penalty_weight is not None:
            obj = replace(obj, penalty_weight=penalty_weight)
        if no_spike_rule:
            obj = replace(obj, spike_rule=None)
        if prior_weight is not None:
            obj = replace(obj, prior_weight=prior_weight)
        if parameters is None and not bounds and not scope:
            specs = base.specs()
        else:
            specs = parse_parameter_list(parameters or preset, bounds, scope)
        settings: CalibrationSettings = replace(
            base,
            parameters=specs,
            dofs=_split(dofs) or None,
            muscles=_split(muscles) or None,
            annealing=ann,
            objective=obj,
            random_state=seed,
        )
        if emg_floor is not None:
            settings = replace(settings, floor_rise=emg_floor)
        if temperature is not None and relative_temperature is not None:
            raise ConfigError("give --temperature or --relative-temperature, not both")
        if temperature is not None:
            settings = replace(settings, relative_temperature=None)
        elif relative_temperature is not None:
            settings = replace(settings, relative_temperature=relative_temperature)

        if ensemble is None and (scheduler is not None or workers is not None):
            raise ConfigError("--scheduler and --workers go with --ensemble N")
        if ensemble is not None:
            _run_ensemble(
                subj, subject, trials, trial_names, settings, ensemble, scheduler, workers,
                connect_timeout, output, seed, pretune_report, quiet, as_json,
            )  # fmt: skip
            return

        stop = {"requested": False}

        def on_sigint(signum, frame):
            # First Ctrl-C: finish the current sweep and keep the best point; second: abort.
            stop["requested"] = True
            signal.signal(signal.SIGINT, signal.default_int_handler)

        progress = None
        task = None
        if not quiet and not as_json:
            progress = Progress(
                TextColumn("[bold]calibrating[/]"),
                BarColumn(),
                TextColumn("{task.completed:>6.0f}/{task.total:.0f} evals"),
                TextColumn("best {task.fields[best]}"),
                TextColumn("T {task.fields[temp]}"),
                TimeElapsedColumn(),
                TextColumn("left ≤ {task.fields[left]}"),
                console=console,
                transient=False,
            )
            task = progress.add_task("cal", total=ann.max_evaluations, best="-", temp="-", left="-")

        def callback(p) -> bool:
            if progress is not None and task is not None:
                rate = p.n_evaluations / max(p.elapsed_s, 1e-9)
                left = (p.max_evaluations - p.n_evaluations) / rate if rate > 0 else math.nan
                progress.update(
                    task,
                    completed=p.n_evaluations,
                    best=f"{p.best_cost:.4g}",
                    temp=f"{p.temperature:.3g}",
                    left=f"{left:.0f} s" if math.isfinite(left) else "-",
                )
            return not stop["requested"]

        cal = Calibrator(settings, callback=callback)
        old = signal.signal(signal.SIGINT, on_sigint)
        t0 = time.perf_counter()
        try:
            if progress is not None:
                with progress:
                    result = cal.fit(subj, trials)
                    if task is not None:
                        progress.update(
                            task,
                            completed=result.n_evaluations,
                            best=f"{result.objective:.4g}",
                            left="0 s",
                        )
            else:
                result = cal.fit(subj, trials)
        finally:
            signal.signal(signal.SIGINT, old)
        written = _save_replacing(
            save_subject,
            result.subject,
            output,
            header=f"nmbc subject calibrated from {subject.name} on {', '.join(trial_names)} "
            f"(seed {seed}, objective {result.objective:.6g})",
        )
        summary = {
            "output": str(written),
            "trials": trial_names,
            "pretune": pretune_report,
            **result.summary(),
            "command_time_s": time.perf_counter() - t0,
        }
        if as_json:
            print_json(summary)
            return
        state = (
            "stopped early (best so far kept)"
            if result.interrupted
            else ("converged" if result.converged else "evaluation cap reached")
        )
        console.print(
            f"{result.n_evaluations} evaluations in {result.wall_time_s:.1f} s, {state}; "
            f"objective {result.objective_initial:.4g} → {result.objective:.4g} "
            f"(penalty {result.penalty:.3g}) → [bold]{escape(str(written))}[/]",
            soft_wrap=True,
        )
        tab = RichTable("trial", "DOF", "R² before", "R² after", "RMSE after (N·m)", box=None)
        for b, a in zip(result.fits_before, result.fits_after, strict=True):
            tab.add_row(a.trial, a.dof, f"{b.r2:.3f}", f"{a.r2:.3f}", f"{a.rmse_nm:.2f}")
        console.print(tab)
        tab = RichTable("parameter", "before", "after", "bounds", box=None)
        for c in result.coordinates:
            flag = " [yellow](at bound)[/]" if c["at_bound"] else ""
            tab.add_row(
                escape(c["label"]),
                f"{c['before']:.4g}",
                f"{c['after']:.4g}{flag}",
                f"[{c['lower']:.4g}, {c['upper']:.4g}]",
            )
        console.print(tab)


def _run_ensemble(
    subj, subject: Path, trials, trial_names, settings, n: int, scheduler, workers,
    connect_timeout: float, output: Path, seed: int, pretune_report, quiet: bool, as_json: bool,
) -> None:  # fmt: skip
    """``--ensemble N``: N calibrations on Dask, one subject file holding all of them."""
    from nmbc.calibration.calibrator import Calibrator
    from nmbc.calibration.ensemble import member_seeds
    from nmbc.model.subject import save_subject

    member_seeds(n, seed)  # bad N or seed: the one-line error before a cluster starts
    t0 = time.perf_counter()
    progress = None
    task = None
    if not quiet and not as_json:
        progress = Progress(
            TextColumn("[bold]ensemble[/]"),
            BarColumn(),
            TextColumn("{task.completed:>3.0f}/{task.total:.0f} members"),
            TextColumn("{task.fields[note]}"),
            TimeElapsedColumn(),
            console=console,
            transient=False,
        )
        task = progress.add_task("ens", total=n, note="")
    retried: list[int] = []

    def on_member(i: int, outcome) -> None:
        if outcome.retried:
            retried.append(i)
        if progress is not None and task is not None:
            note = f"member {i} done in {outcome.seconds:.0f} s" if outcome.ok else (
                f"[red]member {i} failed[/]")  # fmt: skip
            if retried:
                note += f" [yellow](retried: {', '.join(map(str, retried))})[/]"
            progress.update(task, advance=1, note=note)

    cal = Calibrator(settings)
    kw = {"scheduler": scheduler, "workers": workers, "connect_timeout": connect_timeout}
    if progress is not None:
        with progress:
            res = cal.fit_ensemble(subj, trials, n, on_member=on_member, **kw)
    else:
        res = cal.fit_ensemble(subj, trials, n, on_member=on_member, **kw)
    objectives = ", ".join(f"{m.objective:.4g}" for m in res.members)
    written = _save_replacing(
        save_subject,
        res.subject,
        output,
        header=f"nmbc subject calibrated from {subject.name} on {', '.join(trial_names)}: "
        f"ensemble of {n} (seeds {seed}..{seed + n - 1}; objectives {objectives})",
    )
    summary = {
        "output": str(written),
        "trials": trial_names,
        "pretune": pretune_report,
        "ensemble": res.summary(),
        "command_time_s": time.perf_counter() - t0,
    }
    if as_json:
        print_json(summary)
        return
    console.print(
        f"ensemble of {n} in {res.wall_time_s:.1f} s on {escape(res.cluster)} → "
        f"[bold]{escape(str(written))}[/]",
        soft_wrap=True,
    )
    if res.retried:
        console.print(
            f"[yellow]member(s) {', '.join(map(str, res.retried))} ran again: their worker "
            "died while running them[/]"
        )
    tab = RichTable("member", "seed", "objective", "trials (R² after)", box=None)
    for i, m in enumerate(res.members):
        fits = ", ".join(f"{f.trial} {f.r2:.3f}" for f in m.fits_after)
        tab.add_row(str(i), str(res.seeds[i]), f"{m.objective:.4g}", fits)
    console.print(tab)
    tab = RichTable("parameter", "member 0", "min", "max", "bounds", box=None)
    for row in res.summary()["parameters"]:
        flag = " [yellow](a member at a bound)[/]" if any(row["at_bound"]) else ""
        tab.add_row(
            escape(row["label"]), f"{row['values'][0]:.4g}", f"{row['min']:.4g}",
            f"{row['max']:.4g}{flag}", f"[{row['lower']:.4g}, {row['upper']:.4g}]",
        )  # fmt: skip
    console.print(tab)
