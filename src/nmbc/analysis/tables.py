"""Table 1 of the paper and the CSV files of the report.

Table 1 has one row block per subject (label ``Subject (support ratio %)``) with one row per EMG
channel (change in %), the biological torque (change in %) and the averaged peak assistance (mean
over the assisted strides of each stride's peak |exoskeleton torque|, in N·m), and one column per
locomotion condition, then "transitions" and "complete experiment". A ``*`` marks
``p < alpha / k`` (Bonferroni, see :mod:`nmbc.analysis.pipeline`).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from nmbc.analysis.pipeline import ALL, Analysis, Comparison
from nmbc.analysis.stats import EffectSize

__all__ = [
    "Table1Cell",
    "Table1Row",
    "quantity_label",
    "table1",
    "write_between_csv",
    "write_comparisons_csv",
    "write_cycles_csv",
    "write_table1_csv",
]

_EMG_NAMES = {
    "med_gas": "Gas. Med.",
    "lat_gas": "Gas. Lat.",
    "soleus": "Soleus",
    "tib_ant": "Tib. Ant.",
    "per_long": "Per. Long.",
    "per_brev": "Per. Brev.",
    "per_tert": "Per. Tert.",
}
_LABELS = {
    "torque_biological": "Biological torque",
    "torque_exo": "Exoskeleton torque",
    "torque_total": "Total torque (biological + exoskeleton)",
    "peak_exo": "Averaged peak assistance",
    "angle:ankle_angle": "Ankle angle",
    "angle:knee_angle": "Knee angle",
}
UNITS = {
    "torque_biological": "N·m",
    "torque_exo": "N·m",
    "torque_total": "N·m",
    "peak_exo": "N·m",
}


def quantity_label(q: str) -> str:
    """Readable name of a quantity key (``emg:soleus`` → ``Soleus``)."""
    if q.startswith("emg:"):
        return _EMG_NAMES.get(q[4:], q[4:])
    if q.startswith("angle:"):
        return _LABELS.get(q, q[6:].replace("_", " "))
    if q.startswith("force:"):
        return _EMG_NAMES.get(q[6:], q[6:]) + " force"
    return _LABELS.get(q, q)


def quantity_unit(q: str) -> str:
    """Unit of a quantity's per-stride value."""
    if q.startswith("emg:"):
        return "excitation (0–1)"
    if q.startswith("angle:"):
        return "rad"
    if q.startswith("force:"):
        return "N"
    return UNITS.get(q, "")


@dataclass(frozen=True)
class Table1Cell:
    """One cell: the value, how it reads, and the comparison behind it."""

    value: float
    text: str
    significant: bool
    comparison: Comparison | None


@dataclass(frozen=True)
class Table1Row:
    """One row of a subject's block."""

    subject: str
    support_ratio: float
    quantity: str
    label: str
    unit: str
    cells: tuple[Table1Cell, ...]


def _fmt(v: float, star: bool) -> str:
    if not math.isfinite(v):
        return "–"
    return f"{v:.1f}{'*' if star else ''}"


def table1(analysis: Analysis, *, include_all: bool = False) -> list[Table1Row]:
    """The rows of Table 1 (per subject; with ``include_all`` also the pooled block)."""
    rows: list[Table1Row] = []
    subjects = list(analysis.subjects)
    if include_all and len(subjects) > 1:
        subjects.append(ALL)
    for s in subjects:
        sr = (
            analysis.support_ratio[s]
            if s != ALL
            else float(np.mean(list(analysis.support_ratio.values())))
        )
        for q in [*analysis.emg_channels, "torque_biological", "peak_exo"]:
            if q not in analysis.quantities:
                continue
            cells = []
            for col in analysis.columns:
                c = analysis.get(s, q, col.label)
                if c is None:
                    cells.append(Table1Cell(float("nan"), "–", False, None))
                elif q == "peak_exo":
                    cells.append(
                        Table1Cell(c.mean_assisted, _fmt(c.mean_assisted, False), False, c)
                    )
                else:
                    cells.append(
                        Table1Cell(
                            c.change_percent,
                            _fmt(c.change_percent, c.significant),
                            c.significant,
                            c,
                        )
                    )
            unit = "N·m" if q == "peak_exo" else "%"
            rows.append(Table1Row(s, sr, q, quantity_label(q), unit, tuple(cells)))
    return rows


def write_table1_csv(analysis: Analysis, path: str | PathLike[str]) -> Path:
    """Table 1 as CSV: ``subject, support_ratio_percent, row, unit`` then one column per column."""
    p = Path(path)
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["subject", "support_ratio_percent", "row", "unit"]
            + [c.label for c in analysis.columns]
        )
        for r in table1(analysis):
            w.writerow(
                [r.subject, f"{100 * r.support_ratio:g}", r.label, r.unit]
                + [c.text for c in r.cells]
            )
    return p


def _num(v: float, digits: int = 6) -> str:
    return "" if v is None or not math.isfinite(v) else f"{v:.{digits}g}"


def write_comparisons_csv(analysis: Analysis, path: str | PathLike[str]) -> Path:
    """Every comparison in long form, with the test used and its p value."""
    p = Path(path)
    fields = [
        "subject",
        "quantity",
        "unit",
        "column",
        "n_assisted",
        "n_non_assisted",
        "outliers_assisted",
        "outliers_non_assisted",
        "mean_assisted",
        "mean_non_assisted",
        "sd_assisted",
        "sd_non_assisted",
        "change_percent",
        "test",
        "statistic",
        "p_value",
        "p_threshold",
        "significant",
        "shapiro_p_assisted",
        "shapiro_p_non_assisted",
        "levene_p",
        *_EFFECT_FIELDS,
        "mixed_model_converged",
        "note",
    ]
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(fields)
        for c in analysis.comparisons.values():
            o = c.outcome
            sh = o.shapiro_p if o else ()
            eff = _effect_cells(o.effect if o else None)
            conv = "" if o is None or o.converged is None else int(o.converged)
            w.writerow(
                [
                    c.subject,
                    c.quantity,
                    quantity_unit(c.quantity),
                    c.column,
                    c.n_assisted,
                    c.n_non_assisted,
                    c.outliers_assisted,
                    c.outliers_non_assisted,
                    _num(c.mean_assisted),
                    _num(c.mean_non_assisted),
                    _num(c.sd_assisted),
                    _num(c.sd_non_assisted),
                    _num(c.change_percent, 4),
                    o.test if o else "",
                    _num(o.statistic) if o else "",
                    _num(o.p_value, 4) if o else "",
                    _num(c.threshold, 4),
                    int(c.significant),
                    _num(sh[0], 4) if len(sh) > 0 else "",
                    _num(sh[1], 4) if len(sh) > 1 else "",
                    _num(o.levene_p, 4) if o else "",
                    *eff,
                    conv,
                    o.note
                    if o
                    else (
                        "not tested (zero by design without assistance)"
                        if c.quantity in ("torque_exo", "peak_exo")
                        else "no strides in one of the conditions"
                    ),
                ]
            )
    return p


_EFFECT_FIELDS = (
    "difference",
    "difference_ci_low",
    "difference_ci_high",
    "standardized",
    "standardized_kind",
    "standardized_ci_low",
    "standardized_ci_high",
)


def _effect_cells(e: EffectSize | None) -> list[str]:
    if e is None:
        return [""] * len(_EFFECT_FIELDS)
    return [
        _num(e.difference),
        _num(e.difference_ci[0]),
        _num(e.difference_ci[1]),
        _num(e.standardized, 4),
        e.standardized_kind,
        _num(e.standardized_ci[0], 4),
        _num(e.standardized_ci[1], 4),
    ]


def write_between_csv(analysis: Analysis, path: str | PathLike[str]) -> Path:
    """The between-subject view (several subjects): per-subject means, the paired test of
    them and the mixed model with the subject as the group, one row per quantity and column."""
    p = Path(path)
    fields = [
        "quantity", "unit", "column", "n_subjects", "subjects", "n_strides",
        "mean_assisted_per_subject", "mean_non_assisted_per_subject", "change_percent_per_subject",
        "change_percent", "paired_test", "paired_statistic", "paired_p",
        *(f"paired_{f}" for f in _EFFECT_FIELDS),
        "mixed_converged", "mixed_statistic", "mixed_p",
        *(f"mixed_{f}" for f in _EFFECT_FIELDS[:3]),
        "p_threshold", "significant", "note",
    ]  # fmt: skip
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(fields)
        for b in analysis.between.values():
            pt, mx = b.paired, b.mixed
            conv = "" if mx is None or mx.converged is None else int(mx.converged)
            notes = "; ".join(x for x in (pt.note, mx.note if mx else "no stats extra") if x)
            w.writerow(
                [
                    b.quantity, quantity_unit(b.quantity), b.column, len(b.subjects),
                    " ".join(b.subjects), b.n_strides,
                    " ".join(_num(v) for v in b.mean_assisted),
                    " ".join(_num(v) for v in b.mean_non_assisted),
                    " ".join(_num(v, 4) for v in b.subject_changes),
                    _num(b.change_percent, 4), pt.test, _num(pt.statistic), _num(pt.p_value, 4),
                    *_effect_cells(pt.effect),
                    conv, _num(mx.statistic) if mx else "",
                    _num(mx.p_value, 4) if mx and mx.converged else "",
                    *_effect_cells(mx.effect if mx else None)[:3],
                    _num(b.threshold, 4), int(b.significant), notes,
                ]
            )  # fmt: skip
    return p


def write_cycles_csv(analysis: Analysis, path: str | PathLike[str]) -> Path:
    """Every stride of every recording with all its per-stride values (before outlier removal)."""
    p = Path(path)
    keys = sorted({k for cd in analysis.cycles for k in cd.rms})
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "recording",
                "subject",
                "exo_condition",
                "stride",
                "start_s",
                "end_s",
                "segment",
                "kind",
                *keys,
            ]
        )
        for cd in analysis.cycles:
            for i in range(cd.n_strides):
                w.writerow(
                    [
                        cd.recording,
                        cd.subject,
                        cd.exo_condition,
                        i,
                        f"{cd.starts[i]:.4f}",
                        f"{cd.ends[i]:.4f}",
                        cd.segment[i],
                        cd.kind[i],
                    ]
                    + [_num(cd.rms[k][i]) if k in cd.rms else "" for k in keys]
                )
    return p
