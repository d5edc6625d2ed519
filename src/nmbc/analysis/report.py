"""`report.html`: Table 1, the figures (PNG beside it), the CSV tables, notes in plain words."""

from __future__ import annotations

import datetime as _dt
import html
import logging
import math
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

from nmbc import __version__
from nmbc.analysis import figures as fg
from nmbc.analysis.pipeline import ALL, Analysis
from nmbc.analysis.stats import EffectSize
from nmbc.analysis.tables import (
    quantity_label,
    quantity_unit,
    table1,
    write_between_csv,
    write_comparisons_csv,
    write_cycles_csv,
    write_table1_csv,
)

__all__ = ["ReportFiles", "write_report"]

log = logging.getLogger(__name__)


@dataclass
class ReportFiles:
    """What :func:`write_report` wrote."""

    folder: Path
    html: Path
    figures: list[Path] = field(default_factory=list)
    csv: list[Path] = field(default_factory=list)


_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;max-width:1200px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em}h2{margin-top:2em;border-bottom:1px solid #ddd;padding-bottom:.2em}
table{border-collapse:collapse;font-size:.88em;margin:.6em 0}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f4f4f4}td.l,th.l{text-align:left}
td.down{background:#dbe7f6}td.up{background:#f7dcdc}
.note{color:#555;font-size:.9em}figure{margin:1.2em 0}
figure img{max-width:100%;border:1px solid #eee}figcaption{color:#444;font-size:.9em}
code{background:#f4f4f4;padding:0 .2em}
"""


def _e(x: object) -> str:
    return html.escape(str(x), quote=True)


def _table1_html(analysis: Analysis) -> str:
    rows = table1(analysis, include_all=True)
    out = ["<table>", "<tr><th class='l'>Subject (support ratio)</th><th class='l'>Row</th>"]
    out += [f"<th>{_e(c.label)}</th>" for c in analysis.columns]
    out.append("</tr>")
    blocks: dict[str, list] = {}
    for r in rows:
        blocks.setdefault(r.subject, []).append(r)
    for subject, rs in blocks.items():
        for k, r in enumerate(rs):
            out.append("<tr>")
            if k == 0:
                who = "All subjects (pooled)" if subject == ALL else f"Subject {subject}"
                sr = (
                    f"mean {100 * r.support_ratio:.0f} %"
                    if subject == ALL
                    else (f"{100 * r.support_ratio:.0f} %")
                )
                out.append(f"<th class='l' rowspan='{len(rs)}'>{_e(who)} ({_e(sr)})</th>")
            out.append(f"<td class='l'>{_e(r.label)} ({_e(r.unit)})</td>")
            for cell in r.cells:
                cls = ""
                # Colour by the sign as shown (a change that rounds to 0.0 has none).
                if r.quantity != "peak_exo" and math.isfinite(cell.value):
                    shown = round(cell.value, 1)
                    cls = "down" if shown < 0 else "up" if shown > 0 else ""
                tip = ""
                c = cell.comparison
                if c is not None and c.outcome is not None:
                    tip = (
                        f"{c.outcome.test}; p = {c.outcome.p_text}; "
                        f"n = {c.n_assisted} assisted / {c.n_non_assisted} non-assisted strides"
                    )
                out.append(f"<td class='{cls}' title='{_e(tip)}'>{_e(cell.text)}</td>")
            out.append("</tr>")
    out.append("</table>")
    return "\n".join(out)


def _tests_html(analysis: Analysis) -> str:
    out = [
        "<table><tr><th class='l'>Subject</th><th class='l'>Quantity</th><th class='l'>Column</th>"
        "<th>n assisted</th><th>n non-assisted</th><th>outliers removed</th><th>mean assisted</th>"
        "<th>mean non-assisted</th><th>change %</th><th>difference [95 % CI]</th>"
        "<th>Hedges g [95 % CI]</th><th class='l'>test</th><th>p</th>"
        "<th>significant</th><th class='l'>note</th></tr>"
    ]
    for c in analysis.comparisons.values():
        if c.quantity not in ("torque_biological", "torque_total") and not c.quantity.startswith(
            "emg:"
        ):
            continue
        o = c.outcome
        out.append(
            f"<tr><td class='l'>{_e(c.subject)}</td><td class='l'>{_e(quantity_label(c.quantity))}"
            f"</td><td class='l'>{_e(c.column)}</td><td>{c.n_assisted}</td>"
            f"<td>{c.n_non_assisted}</td><td>{c.outliers_assisted + c.outliers_non_assisted}</td>"
            f"<td>{c.mean_assisted:.4g}</td><td>{c.mean_non_assisted:.4g}</td>"
            f"<td>{c.change_percent:+.1f}</td><td>{_diff(o.effect if o else None)}</td>"
            f"<td>{_std(o.effect if o else None)}</td><td class='l'>{_e(o.test if o else '–')}</td>"
            f"<td>{_e(o.p_text) if o else '–'}</td><td>{'yes' if c.significant else 'no'}</td>"
            f"<td class='l'>{_e(o.note if o else 'no strides in one condition')}</td></tr>"
        )
    out.append("</table>")
    return "\n".join(out)


def _ci(v: float, lo: float, hi: float) -> str:
    if not math.isfinite(v):
        return "–"
    return f"{v:.3g} [{lo:.3g}, {hi:.3g}]"


def _diff(e: EffectSize | None) -> str:
    return "–" if e is None else _e(_ci(e.difference, *e.difference_ci))


def _std(e: EffectSize | None) -> str:
    return "–" if e is None else _e(_ci(e.standardized, *e.standardized_ci))


def _between_html(analysis: Analysis) -> str:
    out = [
        "<table><tr><th class='l'>Quantity</th><th class='l'>Column</th><th>subjects</th>"
        "<th class='l'>change per subject %</th><th>change of subject means %</th>"
        "<th>mean difference of subjects [95 % CI]</th><th>d_z [95 % CI]</th>"
        "<th class='l'>paired test</th><th>p</th>"
        "<th>mixed model β (assisted) [95 % CI]</th><th>mixed model p</th>"
        "<th>significant (paired)</th>"
        "<th class='l'>note</th></tr>"
    ]
    for b in analysis.between.values():
        pt, mx = b.paired, b.mixed
        changes = ", ".join(
            f"{s} {c:+.1f}" for s, c in zip(b.subjects, b.subject_changes, strict=True)
        )
        note = "; ".join(x for x in (pt.note, mx.note if mx else "needs the stats extra") if x)
        out.append(
            f"<tr><td class='l'>{_e(quantity_label(b.quantity))}</td>"
            f"<td class='l'>{_e(b.column)}</td><td>{len(b.subjects)}</td>"
            f"<td class='l'>{_e(changes)}</td><td>{b.change_percent:+.1f}</td>"
            f"<td>{_diff(pt.effect)}</td><td>{_std(pt.effect)}</td>"
            f"<td class='l'>{_e(pt.test)}</td><td>{_e(pt.p_text)}</td>"
            f"<td>{_diff(mx.effect if mx else None)}</td>"
            f"<td>{_e(mx.p_text) if mx else '–'}</td><td>{'yes' if b.significant else 'no'}</td>"
            f"<td class='l'>{_e(note)}</td></tr>"
        )
    out.append("</table>")
    return "\n".join(out)


def _strides_html(analysis: Analysis) -> str:
    labels = [c.label for c in analysis.columns if c.kind == "condition"]
    out = [
        "<table><tr><th class='l'>Recording</th><th class='l'>Subject</th>"
        "<th class='l'>Exoskeleton</th><th>cycles right</th><th>cycles left</th>"
        "<th>strides (L+R paired)</th><th>unpaired</th>"
        + "".join(f"<th>{_e(lab)}</th>" for lab in labels)
        + "<th>in transitions</th><th>in no segment</th></tr>"
    ]
    for cd in analysis.cycles:
        per = [int(((cd.segment == lab) & (cd.kind == "condition")).sum()) for lab in labels]
        out.append(
            f"<tr><td class='l'>{_e(cd.recording)}</td><td class='l'>{_e(cd.subject)}</td>"
            f"<td class='l'>{_e(cd.exo_condition)}</td><td>{cd.n_cycles_side.get('r', 0)}</td>"
            f"<td>{cd.n_cycles_side.get('l', 0)}</td><td>{cd.n_strides}</td>"
            f"<td>{cd.unpaired}</td>"
            + "".join(f"<td>{n}</td>" for n in per)
            + f"<td>{int((cd.kind == 'transition').sum())}</td>"
            f"<td>{int((cd.segment == '').sum())}</td></tr>"
        )
    out.append("</table>")
    return "\n".join(out)


def write_report(
    analysis: Analysis,
    folder: str | PathLike[str],
    *,
    title: str = "NMBC analysis: assisted vs non-assisted walking",
    preamble_html: str = "",
    fig3_column: str | None = None,
) -> ReportFiles:
    """Write ``report.html``, the figures as PNG and the CSV tables into ``folder``.

    Parameters
    ----------
    analysis
        From :func:`nmbc.analysis.analyze`.
    folder
        Output folder (created).
    title
        Page title.
    preamble_html
        HTML inserted after the summary (e.g. what is simulated), trusted as given.
    fig3_column
        Column shown in Fig. 3 (first condition by default).
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    files = ReportFiles(out, out / "report.html")
    files.csv = [
        write_table1_csv(analysis, out / "table1.csv"),
        write_comparisons_csv(analysis, out / "comparisons.csv"),
        write_cycles_csv(analysis, out / "strides.csv"),
    ]
    if analysis.between:
        files.csv.append(write_between_csv(analysis, out / "between_subjects.csv"))
    figs: list[tuple[str, Path, str]] = []

    def add(key: str, fig: object, caption: str) -> None:
        p = fg.save(fig, out / f"{key}.png")
        files.figures.append(p)
        figs.append((key, p, caption))

    add(
        "fig2_hill_curves",
        fg.fig2_hill_curves(),
        "Normalised active and passive force–length (A) and force–velocity (B) relationships "
        "(points: the paper's appendix; line: the shape-preserving piecewise cubic Hermite "
        "interpolant (PCHIP) through them, the curve the model evaluates), tendon "
        "force–strain (C) and the Hill-type muscle–tendon unit (D).",
    )
    add(
        "fig3_gait_cycle",
        fg.fig3_gait_cycle(analysis, fig3_column),
        "Mean ± SD over all strides of all subjects: EMG (A), joint angles (B), muscle forces "
        "(C, when recorded) and ankle torques (last row, plantarflexion drawn positive), over the "
        "gait cycle from heel strike (0 %) to the next heel strike of the same foot (100 %).",
    )
    for s in analysis.subjects:
        add(
            f"fig4_subject_{_safe(s)}",
            fg.fig4_rms_through_experiment(analysis, s),
            f"Subject {s}: biological ankle torque RMS of every stride (grey dots) through the "
            "experiment; dashed lines are least-squares linear trends within each condition (red) "
            "and each transition (green); shaded spans are the conditions; × marks strides "
            "removed as outliers.",
        )
    add(
        "fig5_torque_bars",
        fg.fig5_torque_bars(analysis),
        "Mean per-stride RMS of the biological torque (dark) with the exoskeleton torque RMS "
        "stacked on top (light), assisted (blue) and non-assisted (purple).",
    )
    add(
        "fig6_torque_distributions",
        fg.fig6_torque_distributions(analysis),
        "Histograms of the per-stride biological torque RMS, outliers removed.",
    )
    add(
        "fig8_emg_bars",
        fg.fig8_emg_bars(analysis),
        "Per-stride EMG RMS of the assisted condition as a percentage of the non-assisted one "
        "(purple = 100 %), per muscle and column; the number is the change in %.",
    )

    n_rec = len(analysis.cycles)
    n_strides = sum(cd.n_strides for cd in analysis.cycles)
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    body = [
        f"<h1>{_e(title)}</h1>",
        f"<p class='note'>nmbc {_e(__version__)} · {_e(now)} · {n_rec} recordings · "
        f"{len(analysis.subjects)} subject(s) · {n_strides} strides</p>",
        "<h2>Summary</h2>",
        _summary_html(analysis),
        preamble_html,
        "<h2>Table 1 — change with assistance per subject</h2>",
        "<p>Each cell is the change of the assisted condition relative to the non-assisted one, "
        "<b>100 × (mean assisted − mean non-assisted) / mean non-assisted</b>, from the mean of "
        "the per-stride RMS over all strides of the column (blue: reduction, red: increase). "
        "The peak-assistance row is the mean over the assisted strides of each stride's peak "
        f"exoskeleton torque, in N·m. <b>*</b> marks p &lt; {analysis.threshold:.4g} "
        f"(Bonferroni: {analysis.options.alpha:g} / {analysis.family_size} tests, the conditions "
        "and the transitions). Hover over a cell for the test used and its p value. The pooled "
        "block treats every stride of every subject as one sample; strides are not independent "
        "(with several subjects, the section Between subjects gives the view across them).</p>",
        _table1_html(analysis),
        "<p class='note'>CSV: <a href='table1.csv'>table1.csv</a> (this table), "
        "<a href='comparisons.csv'>comparisons.csv</a> (every comparison with means, SDs, test, "
        "statistic, p value, Shapiro–Wilk and Levene p values), "
        "<a href='strides.csv'>strides.csv</a> (every stride's values before outlier removal).</p>",
        "<h2>Figures</h2>",
    ]
    for key, p, caption in figs:
        body.append(
            f"<figure id='{_e(key)}'><img src='{_e(p.name)}' alt='{_e(key)}'>"
            f"<figcaption>{_e(caption)}</figcaption></figure>"
        )
    body += [
        *_between_section(analysis),
        "<h2>Strides found</h2>",
        "<p>Gait cycles come from the knee angle of each leg (heel strike = the knee's "
        "terminal-swing extension after the swing flexion peak); right and left cycles are paired "
        "per stride and averaged. A stride counts for a condition or transition only if it lies "
        "wholly inside it; the complete experiment uses every stride.</p>",
        _strides_html(analysis),
        "<h2>Tests used</h2>",
        "<p>Per comparison: Shapiro–Wilk on each sample, then Levene's test; both normal and "
        "equal variances: Student's t-test; normal with unequal variances: Welch's t-test; "
        "otherwise the Wilcoxon rank-sum (Mann–Whitney U) test, because assisted and "
        "non-assisted strides are independent samples (the paper names the signed-rank test, "
        "which is for paired samples). Transitions: linear mixed model "
        "<code>value ~ assisted</code> with a random intercept (and, with at least 3 transitions "
        "seen in both conditions, a random slope of the exoskeleton condition) per transition; "
        "p is the Wald test of the fixed effect of assistance. All tests two-sided. A mixed "
        "model that did not converge (or whose Hessian is not positive definite) is reported "
        "as such, with no p value.</p>"
        "<p><b>Strides are not independent.</b> Successive strides of a session are correlated "
        "and all strides of a subject share that subject, so these stride-level p values and "
        "intervals answer whether <i>this subject's</i> strides changed, and are optimistic "
        "for the correlation; with several subjects the between-subject view above is the "
        "inference across people. Effect sizes: the difference of the means "
        "(assisted − non-assisted, the quantity's unit) with Welch's 95 % interval "
        "(transitions: the mixed model's fixed effect and its Wald interval), and Hedges' g with "
        "its large-sample interval (Hedges &amp; Olkin 1985).</p>",
        _tests_html(analysis),
        "<h2>Definitions</h2>",
        _definitions_html(analysis),
    ]
    doc = (
        "<!DOCTYPE html>\n<html lang='en'>\n<head>\n<meta charset='utf-8'>\n"
        f"<title>{_e(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )
    files.html.write_text(doc, encoding="utf-8")
    return files


def _between_section(analysis: Analysis) -> list[str]:
    if not analysis.between:
        return []
    return [
        "<h2 id='between'>Between subjects</h2>",
        "<p>The paper's view across subjects: each subject's mean per-stride value in each "
        "condition (outliers removed), the change of the mean over subjects (each subject "
        "weighs the same, unlike the pooled strides of Table 1), the paired test of the "
        "per-subject means (Shapiro–Wilk on the differences, then the paired t-test or the "
        "Wilcoxon signed-rank test; needs 3 subjects) with the mean difference, its t interval "
        "and d_z, and a linear mixed model over all strides with the subject as the group "
        "(<code>value ~ assisted</code>, REML; a random intercept and a random slope of "
        "assistance per subject, since subjects respond differently; needs 3 subjects), whose "
        "fixed effect β, its Wald interval and p are given. Significance (paired test of the "
        f"subject means) at {analysis.threshold:.4g}. A mixed model that did not converge (or "
        "whose Hessian is not positive definite, common with few subjects) is reported as "
        "such, with no p value. CSV: <a href='between_subjects.csv'>between_subjects.csv</a>."
        "</p>",
        _between_html(analysis),
    ]


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in s)


def _summary_html(analysis: Analysis) -> str:
    s = ALL if len(analysis.subjects) > 1 else analysis.subjects[0]
    items = []
    for q, what in (
        ("torque_biological", "biological ankle torque"),
        ("torque_total", "total ankle torque (biological + exoskeleton)"),
    ):
        c = analysis.get(s, q, "complete experiment")
        if c is not None and math.isfinite(c.change_percent):
            items.append(
                f"<li>Over the complete experiment the {what} changed by "
                f"<b>{c.change_percent:+.1f} %</b> with assistance "
                f"({c.n_assisted} assisted vs {c.n_non_assisted} non-assisted strides).</li>"
            )
    emg = [analysis.get(s, q, "complete experiment") for q in analysis.emg_channels]
    emg = [c for c in emg if c is not None and math.isfinite(c.change_percent)]
    if emg:
        parts = ", ".join(f"{quantity_label(c.quantity)} {c.change_percent:+.1f} %" for c in emg)
        items.append(f"<li>EMG over the complete experiment: {_e(parts)}.</li>")
    c = analysis.get(s, "peak_exo", "complete experiment")
    if c is not None:
        items.append(
            f"<li>Averaged peak assistance: {c.mean_assisted:.1f} N·m "
            f"(non-assisted residual {c.mean_non_assisted:.1f} N·m).</li>"
        )
    who = "all subjects pooled" if s == ALL else f"subject {s}"
    return f"<p>For {who}:</p><ul>{''.join(items)}</ul>"


def _definitions_html(analysis: Analysis) -> str:
    o = analysis.options
    units = ", ".join(
        f"{quantity_label(q)}: {quantity_unit(q)}" for q in analysis.quantities if quantity_unit(q)
    )
    return (
        "<ul>"
        "<li><b>Stride</b>: from one heel strike to the next of the same foot, resampled to "
        f"{o.gait.n_points} points (0–100 %). Strides shorter than {o.gait.min_stride_s:g} s, "
        f"longer than {o.gait.max_stride_s:g} s or more than "
        f"{100 * o.gait.max_relative_deviation:.0f} % away from the median are dropped.</li>"
        "<li><b>RMS</b>: square root of the mean square over the points 0–99 % of the "
        "resampled stride (each phase weighs the same), per leg, then the mean of left and "
        "right.</li>"
        f"<li><b>Outliers</b>: per quantity, strides outside [Q1 − {o.outlier_k:g}·IQR, "
        f"Q3 + {o.outlier_k:g}·IQR] of the strides of the same condition or transition of the "
        "same recording (the strides outside every segment form one more group) are removed "
        "before anything is pooled (quartiles by linear interpolation).</li>"
        "<li><b>Change (%)</b>: 100 × (mean assisted − mean non-assisted) / mean non-assisted, "
        "over the strides left.</li>"
        f"<li><b>Assumption tests</b> at level {o.alpha_assumptions:g}; significance at "
        f"{o.alpha:g} / {analysis.family_size} = {analysis.threshold:.4g}.</li>"
        f"<li><b>Units</b> of the per-stride values: {_e(units)}.</li>"
        "</ul>"
    )
