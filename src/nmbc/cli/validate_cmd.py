"""``nmbc validate``: calibrate on some trials, score the torque on trials it never saw."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table as RichTable

from nmbc.cli._common import console, err_console, print_json
from nmbc.errors import ConfigError


def _split(values: list[str]) -> list[str]:
    out: list[str] = []
    for v in values:
        out.extend(p.strip() for p in v.split(",") if p.strip())
    return out


def _fmt(x: float | None, spec: str) -> str:
    if x is None or x != x:  # None or NaN
        return "-"
    return format(x, spec)


def register(app: typer.Typer) -> None:
    """Add ``validate``."""

    @app.command("validate")
    def validate_cmd(
        subject: Path = typer.Argument(..., help="Subject file (.toml) to calibrate."),
        train: list[str] = typer.Option(
            [], "--train", help="Calibration trial, PATH or PATH@START:END (repeatable)."
        ),
        test: list[str] = typer.Option(
            [], "--test", help="Test trial, PATH or PATH@START:END (repeatable)."
        ),
        leave_one_out: bool = typer.Option(
            False,
            "--leave-one-out",
            help="Run every split of the given trials (--train and --test together): train on "
            "all but one, test on it.",
        ),
        reference: Path = typer.Option(
            None, "--reference", help="Reference subject scored beside (e.g. CEINMS-RT's)."
        ),
        output: Path = typer.Option(
            None, "--output", "-o", help="Folder for figures, calibrated subjects, validate.json."
        ),
        dofs: list[str] = typer.Option(
            [], "--dofs", help="DOFs to fit and score (default: every DOF with inverse dynamics)."
        ),
        seed: int = typer.Option(0, "--seed", help="Random seed of the calibration."),
        max_evaluations: int = typer.Option(
            None, "--max-evaluations", help="Evaluation cap (default: the settings' budget)."
        ),
        parameters: str = typer.Option(
            None, "--parameters", help="Preset (nmbc, ceinms) or comma-separated kinds."
        ),
        tendon: str = typer.Option(
            None, "--tendon", help="Calibrate and score with this tendon: elastic or stiff."
        ),
        preset: str = typer.Option(
            "nmbc", "--settings", help="Calibration settings preset: nmbc or ceinms."
        ),
        emg_floor: float = typer.Option(
            None,
            "--emg-floor",
            help="Rise per second of the EMG floor subtracted from each channel (0: none; "
            "default: the preset's, nmbc 0.005).",
        ),
        as_json: bool = typer.Option(False, "--json", help="Print the rows as JSON."),
    ) -> None:
        """Calibrate on some trials and score the torque on trials the calibration never saw.

        Cross-condition validation: calibrate on --train, report on --test per trial and DOF R²,
        RMSE and the timing of the torque peak (all frames), beside the uncalibrated subject
        and --reference. Exit code 2 if a test trial shares frames with a train trial or a trial
        lacks inverse dynamics for a fitted DOF."""
        from dataclasses import replace

        from nmbc.calibration.calibrator import preset_settings
        from nmbc.calibration.parameters import parse_parameter_list
        from nmbc.calibration.validation import Validator
        from nmbc.model.subject import Subject, load_subject

        subj = load_subject(subject)
        if tendon is not None:
            if tendon not in ("elastic", "stiff"):
                raise ConfigError(f"--tendon must be elastic or stiff, got '{tendon}'")
            raw = subj.data.model_dump(exclude_none=True)
            raw["model"]["tendon"] = tendon
            subj = Subject.from_dict(raw, subj.path)
        settings = preset_settings(preset)
        if parameters is not None:
            settings = replace(settings, parameters=parse_parameter_list(parameters))
        settings = replace(settings, dofs=_split(dofs) or None, random_state=seed)
        if emg_floor is not None:
            settings = replace(settings, floor_rise=emg_floor)
        if max_evaluations is not None:
            settings = replace(
                settings, annealing=replace(settings.annealing, max_evaluations=max_evaluations)
            )
        trains, tests = _split(train), _split(test)
        v = Validator(settings, reference=reference)
        if leave_one_out:
            report = v.leave_one_out(subj, trains + tests, output)
            splits = list(report.splits)
        else:
            if not trains or not tests:
                raise ConfigError("give --train and --test trials (or --leave-one-out)")
            splits = [v.run(subj, trains, tests, output)]
        rows = [r for s in splits for r in s.rows()]
        if as_json:
            print_json(
                {
                    "subject": subj.name,
                    "rows": rows,
                    "splits": [s.summary() for s in splits],
                }
            )
            return
        tab = RichTable(
            "train", "test", "DOF", "R²", "RMSE (N·m)", "peak lag (ms)", "R² uncalibrated",
            "R² reference", box=None,
        )  # fmt: skip
        for r in rows:
            tab.add_row(
                escape(", ".join(r["train"])), escape(r["trial"]), r["dof"], _fmt(r["r2"], ".3f"),
                _fmt(r["rmse_nm"], ".1f"), _fmt(r["peak_lag_ms"], ".0f"),
                _fmt(r["r2_uncalibrated"], ".3f"), _fmt(r["r2_reference"], ".3f"),
            )  # fmt: skip
        console.print(tab)
        for s in splits:
            cal = s.calibration
            bound = [c["label"] for c in cal.coordinates if c["at_bound"]]
            console.print(
                f"trained on {escape(', '.join(s.train))}: {cal.n_evaluations} evaluations in "
                f"{cal.wall_time_s:.1f} s; at a bound: {escape(', '.join(bound)) or 'none'}",
                soft_wrap=True,
            )
            for trial, per in s.fiber_velocities.items():
                text = ", ".join(f"{m} {v['median']:.2f}/{v['p95']:.2f}" for m, v in per.items())
                console.print(
                    f"  stance fibre speed on {escape(trial)} (median/p95, L_opt/s): "
                    f"{escape(text)}",
                    soft_wrap=True,
                )
            if s.figures:
                err_console.print(f"figures: {escape(str(Path(s.figures[0]).parent))}")
