"""``nmbc estimate`` and ``nmbc evaluate``: run a subject's model on a trial."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.table import Table as RichTable

from nmbc.cli import _trial_options as T  # noqa: N812
from nmbc.cli._common import console, print_json
from nmbc.errors import ConfigError, DataError


def _model(subject_path: Path, tendon: str | None, mode: str | None):
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.subject import load_subject

    subject = load_subject(subject_path)
    settings = subject.data.model
    changes = _option_changes(tendon, mode)
    options = settings.model_copy(update=changes).options() if changes else None
    return EmgDrivenModel(subject, options=options)


def _option_changes(tendon: str | None, mode: str | None) -> dict:
    """``[model]`` fields that ``--tendon`` and ``--mode`` override."""
    changes: dict = {}
    if tendon is not None:
        if tendon not in ("elastic", "stiff"):
            raise ConfigError(f"--tendon must be elastic or stiff, got '{tendon}'")
        changes["tendon"] = tendon
    if mode is not None:
        if mode not in ("nmbc", "ceinms-rt"):
            raise ConfigError(f"--mode must be nmbc or ceinms-rt, got '{mode}'")
        changes["mode"] = mode
        # A preset switch resets what the preset decides.
        changes.update(interpolation=None, tendon_curve=None, tolerance=None)
        if mode == "nmbc":
            changes["optimal_fiber_length_shift"] = None
    return changes


def _band(subject_path: Path, tr, tendon, mode, strict: bool, level: float):
    """Every member's estimate and the band, for an ensemble subject; ``None`` otherwise."""
    from nmbc.model.band import check_level, estimate_band
    from nmbc.model.subject import load_subject

    check_level(level)
    subject = load_subject(subject_path)
    if subject.ensemble is None:
        return None
    return estimate_band(subject, tr, level, _option_changes(tendon, mode), strict)


def _band_record(band) -> dict:
    """What the JSON outputs say about a band."""
    return {
        "members": band.n_members,
        "level": band.level,
        "components": band.components,
        "torques": "ensemble mean (torques.sto); torques_lower.sto, torques_upper.sto: the "
        f"central {100 * band.level:g} % band; muscle outputs: member 0",
    }


def evaluate_payload(
    subject: Path,
    tr,
    spec: str | None = None,
    *,
    tendon: str | None = None,
    mode: str | None = None,
    strict: bool = False,
    dofs: list[str] = (),  # type: ignore[assignment]
    spike_k: float = 4.0,
    no_spike_rule: bool = False,
    no_heel_strike_rule: bool = False,
    plot: Path | None = None,
    level: float = 0.9,
):
    """What ``nmbc evaluate --json`` prints (also ``nmbc batch``'s evaluate rows): the payload,
    the band (``None`` for a single subject) and member 0's estimate."""
    from dataclasses import replace

    from nmbc.calibration.objective import ObjectiveSettings
    from nmbc.calibration.validation import rule_scores
    from nmbc.model.metrics import SpikeRule, compare_torques

    model = _model(subject, tendon, mode)
    if tr.torques is None:
        raise DataError("the trial has no inverse-dynamics torques (id.sto)", spec)
    if spike_k <= 0:
        raise ConfigError(f"--spike-k must be > 0, got {spike_k}")
    wanted = [d for v in dofs for d in v.split(",") if d.strip()]
    for d in wanted:
        if d not in model.dof_names:
            raise ConfigError(
                f"--dofs: '{d}' is not a DOF of the subject ({', '.join(model.dof_names)})"
            )
        if d not in tr.torques:
            raise DataError(
                f"trial '{tr.name}' has no inverse-dynamics torque for DOF '{d}'",
                tr.sources.get("torques"),
                column=f"{d}_moment",
            )
    band = _band(subject, tr, tendon, mode, strict, level)
    if band is not None:
        est, band = band
        tau = {d: band.mean[:, j] for j, d in enumerate(band.dofs)}
    else:
        est = model.estimate(tr, strict=strict)
        tau = {d: est.torques[d] for d in est.torques.names}
    names = wanted or [d for d in model.dof_names if d in tr.torques]
    ref = {d: tr.torques[d] for d in names}
    if not ref:
        raise DataError(
            f"the trial's torques have none of the model's DOFs ({', '.join(model.dof_names)})",
            tr.sources.get("torques"),
        )
    spike = SpikeRule(k=spike_k)
    result = compare_torques(est.time, {d: tau[d] for d in ref}, ref, spike)
    if band is not None:
        from nmbc.model.band import band_scores

        for d, sc in band_scores(band, ref).items():
            result["dofs"][d].update(sc)
    objective = replace(
        ObjectiveSettings(),
        spike_rule=None if no_spike_rule else spike,
        heel_strike_rule=None if no_heel_strike_rule else ObjectiveSettings().heel_strike_rule,
    )
    rules = rule_scores(tr, {d: tau[d] for d in ref}, objective)
    for d, r in result["dofs"].items():
        if no_spike_rule:
            r.pop("spikes_excluded", None)
        r["calibration_rules"] = rules.get(d)
    figures = []
    if plot is not None:
        from nmbc.calibration.plots import torque_figures

        curves = {"estimated": {d: tau[d] for d in ref}}
        if band is not None:
            curves = {"ensemble mean": curves["estimated"]}
            for what, arr in (("band lower", band.lower), ("band upper", band.upper)):
                curves[what] = {d: arr[:, band.dofs.index(d)] for d in ref}
        figures = torque_figures(
            plot, est.trial, est.time, ref, curves, tr.angles, over_time=True,
        )  # fmt: skip
    payload = {
        "subject": est.subject,
        "trial": est.trial,
        "frames": int(est.time.size),
        "model": est.options,
        "failed_frames": est.n_failed,
        "dofs": result["dofs"],
        "dofs_without_inverse_dynamics": [d for d in model.dof_names if d not in tr.torques],
        "spike_rule": None if no_spike_rule else result["spike_rule"],
        "calibration_rules": {
            "spike_rule": None if objective.spike_rule is None else spike.describe(),
            "heel_strike_rule": None
            if objective.heel_strike_rule is None
            else objective.heel_strike_rule.describe(),
        },
        "figures": [str(f) for f in figures],
    }
    if band is not None:
        payload["band"] = _band_record(band)
    return payload, band, est


def _trial(spec: str | None, files: dict | None = None):
    from nmbc.cli._trial_options import load_cli_trial

    return load_cli_trial(spec, files or {})


_TENDON = typer.Option(None, "--tendon", help="Override the subject's tendon: elastic or stiff.")
_MODE = typer.Option(None, "--mode", help="Override the subject's mode: nmbc or ceinms-rt.")
_STRICT = typer.Option(
    False, "--strict", help="Fail (exit 3) if any fibre-tendon equilibrium falls back."
)
_LEVEL = typer.Option(
    0.9, "--level", help="Central interval of an ensemble subject's band (0.9: 90 %)."
)


def register(app: typer.Typer) -> None:
    """Add ``estimate`` and ``evaluate``."""

    @app.command("estimate")
    def estimate_cmd(
        subject: Path = typer.Argument(..., help="Subject file (.toml)."),
        trial: str = typer.Argument(None, help=T.TRIAL_HELP),
        output: Path = typer.Option(..., "--output", "-o", help="Folder for the .sto outputs."),
        emg: Path = T.EMG,
        angles: Path = T.ANGLES,
        torques: Path = T.TORQUES,
        grf: Path = T.GRF,
        stiffness: bool = typer.Option(False, "--stiffness", help="Also write joint stiffness."),
        tendon: str = _TENDON,
        mode: str = _MODE,
        strict: bool = _STRICT,
        level: float = _LEVEL,
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Joint torques and muscle outputs over a trial, written as OpenSim .sto files.

        With an ensemble subject (nmbc calibrate --ensemble), torques.sto is the members' mean
        and torques_lower.sto / torques_upper.sto the central --level band.
        """
        import json

        model = _model(subject, tendon, mode)
        tr = _trial(trial, T.explicit(emg, angles, torques, grf))
        t0 = time.perf_counter()
        band = _band(subject, tr, tendon, mode, strict, level)
        if band is not None:
            est, band = band
            if stiffness:
                est = model.estimate(tr, stiffness=True, strict=strict)
        else:
            est = model.estimate(tr, stiffness=stiffness, strict=strict)
        elapsed = time.perf_counter() - t0
        files = est.write(output)
        if band is not None:
            written = band.write(output, est.subject, est.trial)
            files += [p for p in written if p not in files]
            record = output / "estimate.json"
            data = json.loads(record.read_text(encoding="utf-8"))
            data["band"] = _band_record(band)
            data["files"] = [p.name for p in files]
            record.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        summary = {
            "subject": est.subject,
            "trial": est.trial,
            "frames": int(est.time.size),
            "output": str(output),
            "files": [p.name for p in files],
            "failed_frames": est.n_failed,
            "failures": est.failures(),
            "seconds": round(elapsed, 4),
        }
        if band is not None:
            summary["band"] = _band_record(band)
        if as_json:
            print_json(summary)
            return
        console.print(
            f"{est.trial}: {est.time.size} frames in {elapsed:.3f} s → [bold]{output}[/] "
            f"({len(files)} files)"
        )
        if est.n_failed:
            console.print(
                f"[yellow]{est.n_failed} frames with a failed or invalid muscle "
                f"(stiff-tendon fallback, flagged in status.sto)[/]"
            )

    @app.command("evaluate")
    def evaluate_cmd(
        subject: Path = typer.Argument(..., help="Subject file (.toml)."),
        trial: str = typer.Argument(None, help=T.TRIAL_HELP + " It needs inverse dynamics."),
        emg: Path = T.EMG,
        angles: Path = T.ANGLES,
        torques: Path = T.TORQUES,
        grf: Path = T.GRF,
        tendon: str = _TENDON,
        mode: str = _MODE,
        strict: bool = _STRICT,
        dofs: list[str] = typer.Option(
            [], "--dofs", help="DOFs to score (default: every DOF with inverse dynamics)."
        ),
        spike_k: float = typer.Option(
            4.0, "--spike-k", help="Spike threshold in robust frame-to-frame changes."
        ),
        no_spike_rule: bool = typer.Option(
            False, "--no-spike-rule", help="No spike exclusion in the rule-based figures."
        ),
        no_heel_strike_rule: bool = typer.Option(
            False, "--no-heel-strike-rule", help="No heel-strike (GRF) exclusion either."
        ),
        plot: Path = typer.Option(
            None, "--plot", help="Folder for figures over time and over the gait cycle (report)."
        ),
        level: float = _LEVEL,
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """R² and RMSE of the estimated torques against the trial's inverse dynamics.

        On all frames, and with calibration's exclusion rules (inverse-dynamics spikes and
        heel-strike artefacts the ground reaction cannot produce; `nmbc calibrate`), each reported
        as what it is.
        """
        tr = _trial(trial, T.explicit(emg, angles, torques, grf))
        payload, band, est = evaluate_payload(
            subject, tr, trial, tendon=tendon, mode=mode, strict=strict, dofs=dofs,
            spike_k=spike_k, no_spike_rule=no_spike_rule,
            no_heel_strike_rule=no_heel_strike_rule, plot=plot, level=level,
        )  # fmt: skip
        result = {"dofs": payload["dofs"]}
        figures = payload["figures"]
        if as_json:
            print_json(payload)
            return
        console.print(
            f"{est.subject} on {est.trial}: {est.time.size} frames, "
            f"{est.options['tendon']} tendon"
            + (f", ensemble of {band.n_members} (mean)" if band is not None else "")
            + (f", [yellow]{est.n_failed} failed frames[/]" if est.n_failed else "")
        )
        cols = ["DOF", "R² (all)", "RMSE (all)", "frames", "R² (rules)", "RMSE (rules)",
                "spike frames", "heel-strike frames"]  # fmt: skip
        if band is not None:
            cols += [f"coverage ({100 * band.level:g} %)", "band width (N·m)"]
        tab = RichTable(*cols, box=None)
        for dof, r in result["dofs"].items():
            c = r["calibration_rules"] or {}
            cells = [f"{r['r2']:.3f}", f"{r['rmse_nm']:.2f}", str(r["n_frames"])]
            nan = float("nan")
            cells += [f"{c.get('r2', nan):.3f}", f"{c.get('rmse_nm', nan):.2f}"]
            cells += [str(c.get("spike_frames", 0)), str(c.get("heel_strike_frames", 0))]
            if band is not None:
                cells += [f"{r.get('coverage', nan):.3f}", f"{r.get('band_width_nm', nan):.1f}"]
            tab.add_row(dof, *cells)
        console.print(tab)
        desc = payload["calibration_rules"]
        console.print(f"rules: spikes: {desc['spike_rule'] or 'off'}; heel strike: "
                      f"{desc['heel_strike_rule'] or 'off'}", soft_wrap=True)  # fmt: skip
        if figures:
            console.print(f"figures: {plot}")
