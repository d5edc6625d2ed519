"""The demo's own part of the report: what is simulated, and the numbers only a simulation has.

The analysis report (:mod:`nmbc.analysis.report`) shows what a lab would see: Table 1 and the
figures from the recordings. Here the demo adds, in plain words, what was simulated and what
the numbers do and do not show, and the numbers that need the hidden truth: how close the
calibrated model came to the true one, on conditions calibration never saw.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence

import numpy as np

from nmbc.virtual.demo import DemoConfig, SubjectSummary
from nmbc.virtual.ensemble import text_lines as ensemble_lines

__all__ = ["preamble_html", "text_summary"]


def _f(x: float, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _unseen_r2(
    summaries: Sequence[SubjectSummary], config: DemoConfig, session: str, key: str = "r2"
) -> list[float]:
    """R² values (all subjects, legs) of the conditions calibration never saw."""
    seen = config.calibration_labels()
    out = []
    for s in summaries:
        for label, vals in getattr(s, key)[session].items():
            if label not in seen:
                out.extend(vals)
    return out


def text_summary(summaries: Sequence[SubjectSummary], config: DemoConfig) -> list[str]:
    """A few lines for the terminal."""
    lines = []
    for session in ("non-assisted", "assisted"):
        u = _unseen_r2(summaries, config, session)
        o = _unseen_r2(summaries, config, session, "r2_true_parameters")
        if u:
            lines.append(
                f"ankle R² of the estimate vs the true torque, unseen slopes, {session}: "
                f"min {min(u):.3f}, median {float(np.median(u)):.3f} (true parameters: min "
                f"{min(o):.3f}, median {float(np.median(o)):.3f})"
            )
    worst = max(s.max_abs_command_nm for s in summaries)
    lim = summaries[0].command_limit_nm
    lines.append(f"largest |command| {worst:.2f} N·m (limit {lim:g} N·m)")
    return lines + ensemble_lines(summaries)


def preamble_html(summaries: Sequence[SubjectSummary], config: DemoConfig) -> str:
    """HTML inserted after the analysis summary."""
    e = html.escape
    paper = config.condition_duration == 180.0
    protocol = (
        "the paper's protocol (3 min per condition)"
        if paper
        else f"the paper's protocol shortened to {config.condition_duration:g} s per condition "
        f"(transitions {config.transition_range[0]:g}–{config.transition_range[1]:g} s; "
        "<code>nmbc demo --full-protocol</code> runs 3 min)"
    )
    parts = [
        "<h2>This is a simulation</h2>",
        "<p><b>Everything in this report was simulated by nmbc.</b> No person walked. "
        f"{len(summaries)} virtual subject(s) walked {protocol}, once non-assisted (the "
        "exoskeleton tracking zero torque) and once assisted with the paper's support ratio.</p>",
        "<ul>",
        "<li><b>The people</b>: each has a hidden “true” musculoskeletal model: the generic "
        "gait2392 lower-leg model (Delp 1990; 14 muscle-tendon units) with its own strength, "
        "optimal fibre lengths, tendon slack lengths and activation shape factors drawn at "
        "random.</li>",
        "<li><b>Their walking</b>: joint angles and EMG patterns come from gait-cycle templates "
        "derived from two real treadmill trials (1.0 and 1.25 m/s) and scaled to 0.5/0.7 m/s "
        "and −5/0/+12 % slope with published relations (stated in "
        "<code>nmbc.virtual.templates</code>). The raw EMG is synthetic noise shaped by the "
        "drive; the “inverse dynamics” used for calibration is the true model's torque plus "
        "noise and heel-strike artefacts.</li>",
        "<li><b>NMBC itself is real</b>: the same EMG processing, model, calibration (level "
        "walking only, as in the paper), assistance, disturbance-observer controller and "
        "series-elastic actuator model that nmbc uses with real data, at 100 Hz (model) and "
        "1 kHz (assistance, controller, actuator).</li>",
        "<li><b>The response to assistance is a hypothesis, not evidence</b>: we assume the "
        "person keeps the gait's total ankle torque (what they produce unassisted) and lowers "
        "the drive to all ankle muscles of each leg so that their biological torque equals "
        "the total minus the exoskeleton torque. They learn this over the gait cycle: the "
        "torque error they sense reaches them after a neural delay (120–200 ms) and corrects "
        "their drive at that phase for the next strides (settling within a few strides). "
        "Passive muscle torque cannot be lowered, so where the exoskeleton gives more than the "
        "active part the target is missed (reported below). Kinematics do not change.</li>",
        "</ul>",
        "<p><b>What the numbers show</b>: that the chain runs end to end and stays stable and "
        "within its limits; how well calibration on level walking recovers a model that "
        "predicts unseen slopes <i>when the model's structure is right</i> (the truth is the "
        "same kind of model); how a support ratio translates into torque and EMG changes "
        "<i>under the hypothesis above</i>. <b>What they do not show</b>: how real people "
        "respond to assistance (the reductions in Table 1 follow from the hypothesis: with "
        "support ratio r the biological torque falls by about r/(1+r)); how well the model "
        "fits real muscles (model-structure error is absent here); anything about metabolic "
        "cost, kinematic adaptation or learning. The statistics of Table 1 are computed as in "
        "the paper, but on simulated strides.</p>",
    ]

    # calibration and accuracy
    parts.append("<h2>Calibration against the hidden truth</h2>")
    parts.append(
        "<p>Calibrated on level walking at 0.5 and 0.7 m/s "
        f"({config.calibration_duration:g} s each; annealing budget "
        f"{config.max_evaluations} evaluations; four parameters per muscle as in the paper). "
        "R² and RMSE compare nmbc's online estimate with the person's true ankle torque in each "
        "condition of the non-assisted and assisted sessions (right / left leg); "
        "<b>unseen</b> marks the slopes calibration never saw. Below each R², the R² of the "
        "same estimate made with the person's <i>true</i> parameters from the same EMG: what "
        "a perfect recovery of the parameters would give. It is limited by the noise of the "
        "EMG envelopes (surface EMG is a random signal; its 6 Hz envelope varies by several % "
        "even at a constant drive) and by the envelope's lag, which calibrated parameters can "
        "partly absorb, so a calibrated model can score slightly above it.</p>"
    )
    labels = list(summaries[0].r2["non-assisted"]) if summaries else []
    labels.sort()
    seen = config.calibration_labels()
    head = "".join(f"<th>{e(lab)}{' (unseen)' if lab not in seen else ''}</th>" for lab in labels)
    rows = []
    for s in summaries:
        for session in ("non-assisted", "assisted"):
            cells = "".join(
                f"<td>{_f(s.r2[session][lab][0], 3)} / {_f(s.r2[session][lab][1], 3)}<br>"
                f"<small>true parameters: {_f(s.r2_true_parameters[session][lab][0], 3)} / "
                f"{_f(s.r2_true_parameters[session][lab][1], 3)}<br>"
                f"RMSE {_f(s.rmse_nm[session][lab][0], 1)} / "
                f"{_f(s.rmse_nm[session][lab][1], 1)} N·m</small></td>"
                for lab in labels
            )
            rows.append(f"<tr><td>{e(s.name)}</td><td>{session}</td>{cells}</tr>")
    parts.append(f"<table><tr><th>subject</th><th>session</th>{head}</tr>{''.join(rows)}</table>")
    for session in ("non-assisted", "assisted"):
        u = _unseen_r2(summaries, config, session)
        o = _unseen_r2(summaries, config, session, "r2_true_parameters")
        if u:
            gap = [b - a for a, b in zip(u, o, strict=True)]
            parts.append(
                f"<p>Unseen slopes, {session}: R² min {min(u):.3f}, median "
                f"{float(np.median(u)):.3f} over {len(u)} (subject, condition, leg); with the "
                f"true parameters min {min(o):.3f}, median {float(np.median(o)):.3f}; "
                f"true-parameter R² minus calibrated R²: median {float(np.median(gap)):.3f}, "
                f"largest {max(gap):.3f}.</p>"
            )

    rows = []
    for s in summaries:
        pe = s.parameter_errors
        mean = {
            k: float(np.mean([abs(v[k]) for v in pe.values()]))
            for k in (
                "strength_error_percent",
                "optimal_fiber_length_error_percent",
                "tendon_slack_length_error_percent",
                "shape_factor_error",
            )
        }
        c = s.calibration
        rows.append(
            f"<tr><td>{e(s.name)}</td><td>{_f(c['objective_initial'], 1)} → "
            f"{_f(c['objective'], 1)}</td><td>{c['n_evaluations']}</td>"
            f"<td>{_f(c['wall_time_s'], 1)}</td>"
            f"<td>{_f(mean['strength_error_percent'], 1)}</td>"
            f"<td>{_f(mean['optimal_fiber_length_error_percent'], 2)}</td>"
            f"<td>{_f(mean['tendon_slack_length_error_percent'], 2)}</td>"
            f"<td>{_f(mean['shape_factor_error'], 2)}</td></tr>"
        )
    parts.append(
        "<p>Parameter errors, calibrated vs true, mean of |error| over the 14 muscles "
        "(per-muscle values in <code>summary.json</code>). Several muscles share one EMG "
        "channel and only the ankle torque is fitted, so individual parameters are not all "
        "identifiable: the torque can be right with a different split between muscles.</p>"
        "<table><tr><th>subject</th><th>objective (N·m²) before → after</th>"
        "<th>evaluations</th><th>time (s)</th><th>strength %</th><th>L<sub>opt</sub> %</th>"
        "<th>L<sub>slack</sub> %</th><th>shape factor E</th></tr>" + "".join(rows) + "</table>"
    )

    if summaries and summaries[0].force_errors:
        muscles = [m for m in summaries[0].force_errors if m.endswith("_r")]
        rows = []
        for s in summaries:
            cells = "".join(
                f"<td>{_f(s.force_errors[m]['rmse_n'], 0)} N<br><small>peak "
                f"{_f(s.force_errors[m]['peak_error_percent'], 0)} % of "
                f"{_f(s.force_errors[m]['true_peak_n'], 0)} N</small></td>"
                for m in muscles
            )
            rows.append(f"<tr><td>{e(s.name)}</td>{cells}</tr>")
        parts.append(
            "<p>What the parameter errors mean for each muscle (right leg, non-assisted "
            "session): RMS error of the estimated muscle-tendon force against the true force, "
            "and the error of its peak.</p><table><tr><th>subject</th>"
            + "".join(f"<th>{e(m)}</th>" for m in muscles)
            + "</tr>"
            + "".join(rows)
            + "</table>"
        )

    # loop
    rows = []
    for s in summaries:
        rows.append(
            f"<tr><td>{e(s.name)}</td><td>{100 * s.support_ratio:.0f} %</td>"
            f"<td>{1000 * s.response_delay_s:.0f}</td>"
            f"<td>{_f(s.max_abs_command_nm)} / {s.command_limit_nm:g}</td>"
            f"<td>{_f(s.max_abs_exo_torque_nm)}</td><td>{_f(s.tracking_rmse_nm)}</td>"
            f"<td>{'yes' if s.finite else 'NO'}</td><td>{_f(s.response_mismatch_nm)}</td></tr>"
        )
    parts.append(
        "<h2>Closed loop</h2><p>Largest |command| over every 1 kHz tick against the hard "
        "limit; largest measured actuator torque; RMS of measured torque − command (the "
        "low-level tracking); all signals finite; mean |true − target| biological torque of "
        "the simulated response (how closely the hypothesis was met each frame; it cannot be "
        "met where the felt exoskeleton torque exceeds the person's total).</p>"
        "<table><tr><th>subject</th><th>support ratio</th><th>response delay (ms)</th>"
        "<th>max |command| / limit (N·m)</th><th>max |exo torque| (N·m)</th>"
        "<th>tracking RMSE (N·m)</th><th>finite</th><th>response mismatch (N·m)</th></tr>"
        + "".join(rows)
        + "</table>"
    )

    rows = []
    for s in summaries:
        cells = "".join(
            f"<td>{_f(s.truth_changes[lab]['peak_true_torque_change_percent'], 1)} / "
            f"{_f(s.truth_changes[lab]['soleus_drive_change_percent'], 1)}</td>"
            for lab in labels
        )
        rows.append(f"<tr><td>{e(s.name)}</td>{cells}</tr>")
    parts.append(
        "<p>The simulated truth per condition, assisted vs non-assisted (right leg): change of "
        "the peak true biological plantarflexion torque / of the mean soleus drive, in %. "
        "Table 1 below shows what NMBC estimated and measured from the same sessions.</p>"
        "<table><tr><th>subject</th>"
        + "".join(f"<th>{e(lab)}</th>" for lab in labels)
        + "</tr>"
        + "".join(rows)
        + "</table>"
    )
    if any(s.band for s in summaries):
        parts.append(_band_html(summaries, config, labels))
    return "\n".join(parts)


def _band_html(summaries: Sequence[SubjectSummary], config: DemoConfig, labels: list[str]) -> str:
    """The ensemble's band against the truth (``nmbc demo --ensemble N``)."""
    e = html.escape
    seen = config.calibration_labels()

    def pair(v: list[float], digits: int = 2) -> str:
        return f"{_f(v[0], digits)} / {_f(v[1], digits)}"

    first = next(s.band for s in summaries if s.band)
    rows = []
    for s in summaries:
        b = s.band
        if not b:
            continue
        for session in ("non-assisted", "assisted"):
            f = b[session]
            cells = "".join(
                f"<td>{pair(f['coverage_by_condition'][lab])}<br><small>"
                f"{pair(f['band_width_nm_by_condition'][lab], 1)} N·m</small></td>"
                for lab in labels
            )
            ratio = (
                f"<td>mean {pair(f['effective_ratio_mean'])}, min "
                f"{pair(f['effective_ratio_min'])}, weighted "
                f"{pair(f['effective_ratio_torque_weighted'])} (of {f['support_ratio']:g})</td>"
                if session == "assisted"
                else "<td>–</td>"
            )
            rows.append(
                f"<tr><td>{e(s.name)}</td><td>{session}</td><td>{pair(f['coverage'])}<br>"
                f"<small>{pair(f['band_width_nm'], 1)} N·m</small></td>{cells}{ratio}</tr>"
            )
    head = "".join(f"<th>{e(lab)}{' (unseen)' if lab not in seen else ''}</th>" for lab in labels)
    return (
        f"<h2>The confidence band (ensemble of {first['members']})</h2><p>Each person was "
        f"calibrated as an ensemble of {first['members']} parameter sets (seeds and halves of "
        "the gait cycles; <code>nmbc calibrate --ensemble</code>), and NMBC stepped every "
        f"member at each frame, as <code>nmbc run</code> does: the estimate is their mean, with "
        f"a {100 * first['level']:g} % band (members' spread and out-of-bag model error). The "
        "assistance is nmbc run's band-aware rule: the support ratio scaled by s = clip(1 − κ·h/"
        f"|τ̄|, 0, 1), h the band's half-width towards zero (κ = {first['strictness']:g}, "
        f"release {first['release_s']:g} s). <b>Coverage</b>: fraction of frames with the "
        "person's <i>true</i> biological torque inside the band (right / left), over the whole "
        "session and per condition (from 2 s after it starts), with the median band width "
        "below. <b>Effective ratio</b>: ratio · s per frame, mean / minimum / weighted by the "
        "estimated torque (the share of the configured assistance the command got where the "
        "torque is), right / left each.</p><table><tr><th>subject</th><th>session</th>"
        f"<th>whole session</th>{head}<th>effective ratio</th></tr>" + "".join(rows) + "</table>"
    )
