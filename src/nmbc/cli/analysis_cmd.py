"""``nmbc analyze RECORDING... --output DIR`` and ``nmbc gait TRIAL...``."""

from __future__ import annotations

import math
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path

import typer
from rich.table import Table as RichTable

from nmbc.cli._common import console, print_json
from nmbc.errors import ConfigError

_FLEXION = ("negative", "positive")


def _check_flexion(flexion: str) -> str:
    if flexion not in _FLEXION:
        raise ConfigError(f"--knee-flexion must be 'negative' or 'positive', got '{flexion}'")
    return flexion


def _fmt(v: float, spec: str = ".1f") -> str:
    return "–" if v is None or not math.isfinite(v) else format(v, spec)


def register(app: typer.Typer) -> None:
    """Add ``analyze`` and ``gait`` to the application."""

    @app.command("analyze")
    def analyze_cmd(
        recordings: list[Path] = typer.Argument(
            ..., help="Recording folders (angles.sto, emg.sto, torque_*.sto, recording.toml)."
        ),
        output: Path = typer.Option(..., "--output", "-o", help="Report folder (created)."),
        conditions: Path | None = typer.Option(
            None,
            "--conditions",
            help="Conditions CSV (start_s,end_s,label,kind) for every recording; by default "
            "each recording's own conditions.csv.",
        ),
        fig3_condition: str | None = typer.Option(
            None, "--fig3-condition", help="Column shown in Fig. 3 (default: first condition)."
        ),
        knee_flexion: str = typer.Option(
            "negative", help="Sign of knee flexion: negative (gait2392) or positive (Rajagopal)."
        ),
        alpha: float = typer.Option(0.05, help="Family-wise level before Bonferroni."),
        outlier_k: float = typer.Option(3.0, help="Outlier fence: Q1 − k·IQR, Q3 + k·IQR."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Gait cycles, assisted vs non-assisted statistics, Table 1 and figures as a report."""
        from nmbc.analysis import AnalysisOptions, GaitOptions, analyze, load_recording
        from nmbc.analysis.report import write_report

        if not 0 < alpha < 1:
            raise ConfigError(f"--alpha must be in (0, 1), got {alpha}")
        if not outlier_k > 0:
            raise ConfigError(f"--outlier-k must be > 0, got {outlier_k}")
        opts = AnalysisOptions(
            gait=GaitOptions(flexion=_check_flexion(knee_flexion)),
            outlier_k=outlier_k,
            alpha=alpha,
        )
        recs = [load_recording(r, conditions=conditions) for r in recordings]
        with console.status("analysing…") if not as_json else nullcontext():
            result = analyze(recs, opts)
            files = write_report(result, output, fig3_column=fig3_condition)
        if as_json:
            print_json(
                {
                    "report": str(files.html),
                    "figures": [str(p) for p in files.figures],
                    "csv": [str(p) for p in files.csv],
                    "subjects": result.subjects,
                    "columns": [c.label for c in result.columns],
                    "threshold": result.threshold,
                    "strides": {cd.recording: cd.n_strides for cd in result.cycles},
                    "comparisons": [
                        {
                            "subject": c.subject,
                            "quantity": c.quantity,
                            "column": c.column,
                            "change_percent": c.change_percent,
                            "test": c.outcome.test if c.outcome else None,
                            "p_value": c.outcome.p_value if c.outcome else None,
                            "converged": c.outcome.converged if c.outcome else None,
                            "effect": asdict(c.outcome.effect)
                            if c.outcome and c.outcome.effect
                            else None,
                            "significant": c.significant,
                        }
                        for c in result.comparisons.values()
                    ],
                    "between_subjects": [
                        {
                            "quantity": b.quantity,
                            "column": b.column,
                            "subjects": list(b.subjects),
                            "subject_changes_percent": list(b.subject_changes),
                            "change_percent": b.change_percent,
                            "paired": {
                                "test": b.paired.test,
                                "p_value": b.paired.p_value,
                                "effect": asdict(b.paired.effect) if b.paired.effect else None,
                                "note": b.paired.note,
                            },
                            "mixed": None
                            if b.mixed is None
                            else {
                                "converged": b.mixed.converged,
                                "p_value": b.mixed.p_value,
                                "effect": asdict(b.mixed.effect) if b.mixed.effect else None,
                                "note": b.mixed.note,
                            },
                            "significant": b.significant,
                        }
                        for b in result.between.values()
                    ],
                }
            )
            return
        s = "all subjects" if len(result.subjects) > 1 else result.subjects[0]
        tab = RichTable("column", "biological torque", "total torque", "peak assistance", box=None)
        for col in result.columns:
            b = result.get(s, "torque_biological", col.label)
            t = result.get(s, "torque_total", col.label)
            p = result.get(s, "peak_exo", col.label)
            tab.add_row(
                col.label,
                (_fmt(b.change_percent, "+.1f") + " %" + ("*" if b.significant else ""))
                if b
                else "–",
                (_fmt(t.change_percent, "+.1f") + " %") if t else "–",
                (_fmt(p.mean_assisted) + " N·m") if p else "–",
            )
        console.print(
            f"{len(recs)} recordings, {len(result.subjects)} subject(s), "
            f"{sum(cd.n_strides for cd in result.cycles)} strides; * p < {result.threshold:.3g}"
        )
        console.print(tab)
        console.print(f"report: {files.html}")
        console.print(f"figures and CSV tables in {files.folder}")

    @app.command("gait")
    def gait_cmd(
        trials: list[Path] = typer.Argument(..., help="Trial folders (ik.sto, optional XLD.mot)."),
        knee_flexion: str = typer.Option(
            "negative", help="Sign of knee flexion: negative (gait2392) or positive (Rajagopal)."
        ),
        grf_threshold: float = typer.Option(20.0, help="GRF contact threshold (N)."),
        grf_hysteresis: float = typer.Option(30.0, help="GRF hysteresis above the threshold (N)."),
        tolerance: float = typer.Option(0.15, help="Max knee–GRF event distance to match (s)."),
        plot: Path | None = typer.Option(
            None, "--plot", help="Write gait_<trial>.png (traces, events, errors) in this folder."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Gait cycles from the knee angle, checked against heel strikes from the GRF."""
        from nmbc.analysis.gait import segment_trial

        out = {}
        for trial in trials:
            sides = segment_trial(
                trial,
                flexion=_check_flexion(knee_flexion),  # type: ignore[arg-type]
                grf_threshold=grf_threshold,
                grf_hysteresis=grf_hysteresis,
                tolerance_s=tolerance,
            )
            out[str(trial)] = {
                sg.side: {
                    "knee_cycles": sg.knee_cycles.n_cycles,
                    "knee_events": sg.knee_events.n_events,
                    "heel_strikes_s": [round(float(t), 4) for t in sg.knee_events.times],
                    "grf": sg.agreement.summary() if sg.agreement else None,
                    "grf_rejected": [
                        {"time_s": round(t, 3), "reason": r}
                        for t, r in (sg.grf_events.rejected if sg.grf_events else ())
                    ],
                }
                for sg in sides
            }
            if plot is not None:
                from nmbc.analysis.figures import fig_gait_check, save

                plot.mkdir(parents=True, exist_ok=True)
                png = save(fig_gait_check(trial, sides), plot / f"gait_{trial.name}.png")
                out[str(trial)]["plot"] = str(png)
        if as_json:
            print_json(out)
            return
        for trial, sides in out.items():
            tab = RichTable(
                "side",
                "knee cycles",
                "GRF cycles",
                "common",
                "events matched",
                "mean err (ms)",
                "SD (ms)",
                "p95 |err| (ms)",
                "max |err| (ms)",
                box=None,
            )
            for side, d in sides.items():
                if side == "plot":
                    continue
                g = d["grf"]
                if g is None:
                    tab.add_row(side, str(d["knee_cycles"]), "no GRF", "", "", "", "", "", "")
                    continue
                tab.add_row(
                    side,
                    str(d["knee_cycles"]),
                    str(g["reference_cycles"]),
                    str(g["common_cycles"]),
                    f"{g['matched_events']}/{g['reference_events']}",
                    _fmt(g["mean_error_ms"]),
                    _fmt(g["sd_error_ms"]),
                    _fmt(g["p95_abs_error_ms"]),
                    _fmt(g["max_abs_error_ms"]),
                )
            console.print(f"[bold]{trial}[/]  (error = knee event − GRF heel strike)")
            console.print(tab)
            if "plot" in sides:
                console.print(f"plot: {sides['plot']}")
