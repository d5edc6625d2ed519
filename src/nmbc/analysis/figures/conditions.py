"""Figures through the experiment and between conditions: Figs. 4, 5, 6 and 8."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from nmbc.analysis.figures.style import (
    ASSISTED,
    ASSISTED_LIGHT,
    COLOURS,
    CONDITION_TREND,
    NON_ASSISTED,
    NON_ASSISTED_LIGHT,
    TRANSITION_TREND,
    block_of,
    pyplot,
)
from nmbc.analysis.pipeline import ALL, COMPLETE, Analysis
from nmbc.analysis.tables import quantity_label
from nmbc.errors import DataError

__all__ = [
    "fig4_rms_through_experiment",
    "fig5_torque_bars",
    "fig6_torque_distributions",
    "fig8_emg_bars",
]


def fig4_rms_through_experiment(
    analysis: Analysis, subject: str, quantity: str = "torque_biological"
) -> Any:
    """Per-stride RMS through the experiment with a linear trend per condition and transition."""
    plt = pyplot()
    cds = [cd for cd in analysis.cycles if cd.subject == subject and quantity in cd.rms]
    if not cds:
        raise DataError(f"no strides of subject '{subject}' with {quantity}")
    exos = [e for e in ("assisted", "non-assisted") if any(cd.exo_condition == e for cd in cds)]
    fig, axes = plt.subplots(
        len(exos), 1, figsize=(13, 3.1 * len(exos)), sharey=True, squeeze=False
    )
    unit = "N·m" if quantity.startswith("torque") else ""
    top = 0.0  # the highest stride of every panel: the shared y-axis must show them all
    for ax, exo in zip(axes[:, 0], exos, strict=True):
        labels_seen: set[str] = set()
        for cd in (c for c in cds if c.exo_condition == exo):
            for sgm in cd.segments:
                if sgm.kind == "condition":
                    ax.axvspan(
                        sgm.start / 60, min(sgm.end, cd.duration) / 60, color="0.93", zorder=-1
                    )
                    ax.text(
                        0.5 * (sgm.start + min(sgm.end, cd.duration)) / 60,
                        1.0,
                        sgm.label,
                        transform=ax.get_xaxis_transform(),
                        ha="center",
                        va="bottom",
                        fontsize=8,
                        color="0.3",
                    )
            mid = 0.5 * (cd.starts + cd.ends) / 60.0
            v = cd.rms[quantity]
            if np.isfinite(v).any():
                top = max(top, float(np.nanmax(v)))
            keep = cd.inliers[quantity]  # as the analysis removes them, within each segment
            ax.plot(mid[keep], v[keep], "o", color="0.55", ms=2.5, alpha=0.7, label="stride")
            if (~keep).any():
                ax.plot(mid[~keep], v[~keep], "x", color="0.3", ms=4, label="outlier (removed)")
            for seg in sorted(set(cd.segment) - {""}):
                m = (cd.segment == seg) & keep
                if m.sum() < 2:
                    continue
                kind = cd.kind[m][0]
                colour = CONDITION_TREND if kind == "condition" else TRANSITION_TREND
                k, b = np.polyfit(mid[m], v[m], 1)
                xs = np.array([mid[m].min(), mid[m].max()])
                lab = "trend in condition" if kind == "condition" else "trend in transition"
                ax.plot(
                    xs,
                    k * xs + b,
                    ls="--",
                    color=colour,
                    lw=2,
                    label=lab if lab not in labels_seen else None,
                )
                labels_seen.add(lab)
        ax.set_ylabel(f"{quantity_label(quantity)} RMS ({unit})" if unit else "RMS")
        ax.set_title(f"{exo}", loc="left", color=COLOURS[exo], fontweight="bold", pad=14)
        handles, labels = ax.get_legend_handles_labels()
        uniq = dict(zip(labels, handles, strict=True))
        ax.legend(
            uniq.values(),
            uniq.keys(),
            frameon=False,
            fontsize=8,
            loc="lower right",
            bbox_to_anchor=(1.0, 1.04),
            ncol=4,
        )
    # Set once all panels are drawn: setting it per panel froze the shared axis at the first
    # (assisted) panel's range and clipped the non-assisted strides above it.
    axes[0, 0].set_ylim(0, 1.06 * top if top > 0 else 1.0)
    axes[-1, 0].set_xlabel("time in the experiment (min)")
    fig.suptitle(
        f"Fig. 4 — subject {subject}: {quantity_label(quantity).lower()} RMS of every stride "
        "through the experiment",
        y=1.0,
    )
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------- Fig. 5


def fig5_torque_bars(analysis: Analysis) -> Any:
    """Mean biological torque RMS with the exoskeleton torque stacked on top, per column."""
    plt = pyplot()
    s = block_of(analysis)
    cols = analysis.columns
    fig, ax = plt.subplots(figsize=(max(7, 1.6 * len(cols) + 2), 4.6))
    x = np.arange(len(cols))
    w = 0.36
    top = 0.0
    for i, col in enumerate(cols):
        bio = analysis.get(s, "torque_biological", col.label)
        exo = analysis.get(s, "torque_exo", col.label)
        tot = analysis.get(s, "torque_total", col.label)
        if bio is None:
            continue
        for dx, which, dark, light in (
            (-w / 2 - 0.01, "assisted", ASSISTED, ASSISTED_LIGHT),
            (w / 2 + 0.01, "non_assisted", NON_ASSISTED, NON_ASSISTED_LIGHT),
        ):
            b = getattr(bio, f"mean_{which}")
            e = getattr(exo, f"mean_{which}") if exo else 0.0
            ax.bar(x[i] + dx, b, w, color=dark)
            ax.bar(x[i] + dx, e, w, bottom=b, color=light)
            top = max(top, b + e)
        y = max(
            bio.mean_assisted + (exo.mean_assisted if exo else 0),
            bio.mean_non_assisted + (exo.mean_non_assisted if exo else 0),
        )
        if tot is not None:
            ax.text(x[i], y * 1.03, f"{tot.change_percent:+.1f} %", ha="center", fontsize=8.5)
        star = "*" if bio.significant else ""
        ax.text(
            x[i],
            y * 1.11,
            f"{bio.change_percent:+.1f} %{star}",
            ha="center",
            fontsize=9,
            fontweight="bold",
        )
    from matplotlib.patches import Patch

    ax.legend(
        handles=[
            Patch(color=ASSISTED, label="biological, assisted"),
            Patch(color=ASSISTED_LIGHT, label="exoskeleton, assisted"),
            Patch(color=NON_ASSISTED, label="biological, non-assisted"),
            Patch(color=NON_ASSISTED_LIGHT, label="exoskeleton, non-assisted"),
        ],
        frameon=False,
        fontsize=8,
        ncol=2,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.16),
    )
    ax.set_xticks(x, [c.label for c in cols], rotation=20, ha="right")
    ax.set_ylim(0, top * 1.25)
    ax.set_ylabel("ankle torque RMS per stride (N·m)")
    who = "all subjects (pooled strides)" if s == ALL else f"subject {s}"
    ax.set_title(
        f"Fig. 5 — ankle torque, {who}\nbold: change in biological torque (* p < "
        f"{analysis.threshold:.3g}); plain: change in total torque",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------- Fig. 6


def fig6_torque_distributions(analysis: Analysis) -> Any:
    """Histograms of the per-stride biological torque RMS, assisted vs non-assisted."""
    plt = pyplot()
    s = block_of(analysis)
    cols = [c for c in analysis.columns if c.label != COMPLETE] or analysis.columns
    n = len(cols)
    ncols = min(4, n)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.4 * ncols, 2.8 * nrows), squeeze=False)

    for k, col in enumerate(cols):
        ax = axes[k // ncols, k % ncols]
        data = {}
        for exo in ("non-assisted", "assisted"):
            vals = []
            for cd in analysis.cycles:
                if cd.exo_condition != exo or "torque_biological" not in cd.rms:
                    continue
                if s != ALL and cd.subject != s:
                    continue
                if col.kind == "complete":
                    m = np.ones(cd.n_strides, bool)
                elif col.kind == "transitions":
                    m = cd.kind == "transition"
                else:
                    m = (cd.kind == "condition") & (cd.segment == col.label)
                vals.append(cd.rms["torque_biological"][m & cd.inliers["torque_biological"]])
            data[exo] = np.concatenate(vals) if vals else np.empty(0)
        allv = np.concatenate(list(data.values()))
        if allv.size:
            bins = np.linspace(allv.min(), allv.max(), 25)
            for exo, v in data.items():
                ax.hist(v, bins=bins, color=COLOURS[exo], alpha=0.45, label=exo)
                ax.hist(v, bins=bins, color=COLOURS[exo], histtype="step", lw=1.2)
        c = analysis.get(s, "torque_biological", col.label)
        star = " *" if c is not None and c.significant else ""
        ax.set_title(f"{col.label}{star}", fontsize=10)
        ax.set_xlabel("biological torque RMS (N·m)")
        ax.set_ylabel("strides")
        if k == 0:
            ax.legend(frameon=False, fontsize=8)
    for k in range(n, nrows * ncols):
        axes[k // ncols, k % ncols].axis("off")
    who = "all subjects" if s == ALL else f"subject {s}"
    fig.suptitle(
        f"Fig. 6 — distribution of the biological ankle torque per stride, {who} "
        f"(* p < {analysis.threshold:.3g})",
        y=1.01,
    )
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------- Fig. 8


def fig8_emg_bars(analysis: Analysis) -> Any:
    """EMG RMS of the assisted condition in % of the non-assisted, per muscle and column."""
    plt = pyplot()
    s = block_of(analysis)
    emg = analysis.emg_channels
    cols = analysis.columns
    fig, axes = plt.subplots(
        1, max(1, len(emg)), figsize=(max(3.6 * len(emg), 5), 4.2), sharey=True, squeeze=False
    )
    x = np.arange(len(cols))
    w = 0.38
    for ax, q in zip(axes[0], emg, strict=False):
        for i, col in enumerate(cols):
            c = analysis.get(s, q, col.label)
            if c is None or not math.isfinite(c.change_percent):
                continue
            ax.bar(x[i] - w / 2, 100 + c.change_percent, w, color=ASSISTED)
            ax.bar(x[i] + w / 2, 100.0, w, color=NON_ASSISTED)
            ax.text(
                x[i] - w / 2,
                100 + c.change_percent + 2,
                f"{c.change_percent:+.1f}{'*' if c.significant else ''}",
                ha="center",
                fontsize=7.5,
                rotation=90,
            )
        ax.axhline(100, color="0.4", lw=0.7, ls=":")
        ax.set_xticks(x, [c.label for c in cols], rotation=35, ha="right", fontsize=8)
        ax.set_title(quantity_label(q))
    axes[0, 0].set_ylabel("EMG RMS (% of non-assisted)")
    from matplotlib.patches import Patch

    fig.legend(
        handles=[
            Patch(color=ASSISTED, label="assisted"),
            Patch(color=NON_ASSISTED, label="non-assisted (= 100 %)"),
        ],
        frameon=False,
        fontsize=9,
        loc="upper right",
        ncol=2,
        bbox_to_anchor=(1.0, 1.0),
    )
    hi = max(
        [100.0]
        + [
            100 + c.change_percent
            for c in analysis.comparisons.values()
            if c.subject == s and c.quantity in emg and math.isfinite(c.change_percent)
        ]
    )
    # The bars start at 0 %: an axis cut at 20 % would make a 10 % change look like a halving.
    axes[0, 0].set_ylim(0.0, hi + 20)
    who = "all subjects (pooled strides)" if s == ALL else f"subject {s}"
    fig.suptitle(
        f"Fig. 8 — EMG change with assistance, {who}: numbers are % change "
        f"(* p < {analysis.threshold:.3g})",
        y=1.02,
    )
    fig.tight_layout()
    return fig
