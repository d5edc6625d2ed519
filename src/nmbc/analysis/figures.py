"""The report's figures (matplotlib, Agg backend): Figs. 2, 3, 4, 5, 6 and 8 of the paper.

Colours follow the paper: assisted blue, non-assisted purple (lighter shades for the exoskeleton
torque stacked on the biological torque); trend lines red for conditions, green for transitions.
Every function returns a :class:`matplotlib.figure.Figure`; :func:`save` writes it as PNG.
"""

from __future__ import annotations

import math
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.analysis.pipeline import ALL, COMPLETE, Analysis, Column
from nmbc.analysis.tables import quantity_label
from nmbc.errors import DataError, require

__all__ = [
    "ASSISTED",
    "NON_ASSISTED",
    "fig2_hill_curves",
    "fig3_gait_cycle",
    "fig4_rms_through_experiment",
    "fig5_torque_bars",
    "fig6_torque_distributions",
    "fig8_emg_bars",
    "fig_gait_check",
    "save",
]

ASSISTED = "#2166ac"
ASSISTED_LIGHT = "#92c5de"
NON_ASSISTED = "#762a83"
NON_ASSISTED_LIGHT = "#c2a5cf"
CONDITION_TREND = "#d62728"
TRANSITION_TREND = "#2ca02c"
COLOURS = {"assisted": ASSISTED, "non-assisted": NON_ASSISTED}

_RC = {
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "legend.fontsize": 9,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "figure.dpi": 110,
    "savefig.dpi": 110,
}


def _plt() -> Any:
    mpl = require("matplotlib", "report", "Drawing the report's figures")
    mpl.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update(_RC)
    return plt


def save(fig: Any, path: str | PathLike[str]) -> Path:
    """Write a figure as PNG and close it."""
    p = Path(path)
    fig.savefig(p, format="png", bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return p


def _block(analysis: Analysis) -> str:
    return ALL if len(analysis.subjects) > 1 else analysis.subjects[0]


def _panel_letter(ax: Any, letter: str) -> None:
    ax.text(-0.12, 1.06, letter, transform=ax.transAxes, fontsize=13, fontweight="bold")


# ---------------------------------------------------------------------------------------- Fig. 2


def fig2_hill_curves() -> Any:
    """Normalised force–length, force–velocity and tendon force–strain curves, and the model.

    The curves are the muscle stage's own (:mod:`nmbc.muscle.curves`: the paper's points and
    the spline the model evaluates), so the figure shows exactly what nmbc computes.
    """
    plt = _plt()
    from nmbc.muscle import curves as mc

    model = mc.CurveSet.build()
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6), gridspec_kw={"width_ratios": [1, 1, 1, 0.9]})
    ax = axes[0]
    for points, curve, label, colour in (
        (mc.ACTIVE_FORCE_LENGTH, model.active, "active", ASSISTED),
        (mc.PASSIVE_FORCE_LENGTH, model.passive, "passive", NON_ASSISTED),
    ):
        x, y = np.asarray(points[0], float), np.asarray(points[1], float)
        xs = np.linspace(0.4, 1.65, 400)
        ax.plot(xs, curve(xs), color=colour, label=label)
        m = (x >= 0.4) & (x <= 1.65)
        ax.plot(x[m], y[m], "o", color=colour, ms=3.5, alpha=0.8)
    ax.set(
        xlabel="normalised fibre length $L^M/L^M_{opt}$ (–)",
        ylabel="normalised force (–)",
        title="force–length",
        ylim=(-0.05, 2.1),
    )
    ax.legend(frameon=False, loc="upper left")
    _panel_letter(ax, "A")
    ax = axes[1]
    x = np.asarray(mc.FORCE_VELOCITY[0], float)
    y = np.asarray(mc.FORCE_VELOCITY[1], float)
    xs = np.linspace(-1.0, 1.0, 400)
    ax.plot(xs, model.velocity(xs), color=ASSISTED)
    m = (x >= -1) & (x <= 1)
    ax.plot(x[m], y[m], "o", color=ASSISTED, ms=3.5, alpha=0.8)
    ax.axvline(0, color="0.7", lw=0.8)
    ax.set(
        xlabel="normalised fibre velocity $V^M/(10\\,L^M_{opt}\\,s^{-1})$ (–)",
        ylabel="normalised force (–)",
        title="force–velocity (shortening < 0)",
    )
    _panel_letter(ax, "B")
    ax = axes[2]
    e = np.linspace(0.0, 0.04, 400)
    ax.plot(100 * e, model.tendon_force(e), color=NON_ASSISTED)
    ax.axvline(100 * mc.TENDON_TOE_STRAIN, color="0.7", lw=0.8, ls="--")
    ax.text(100 * mc.TENDON_TOE_STRAIN + 0.1, 1.0, "end of toe region", fontsize=8, color="0.4")
    ax.set(xlabel="tendon strain $S^T$ (%)", ylabel="normalised tendon force (–)", title="tendon")
    _panel_letter(ax, "C")
    _hill_schematic(axes[3])
    _panel_letter(axes[3], "D")
    fig.suptitle("Fig. 2 — Hill-type muscle–tendon model: normalised relationships", y=1.03)
    fig.tight_layout()
    return fig


def _zigzag(
    ax: Any, x0: float, x1: float, y: float, n: int = 6, h: float = 0.08, **kw: Any
) -> None:
    xs = np.linspace(x0, x1, 2 * n + 1)
    ys = np.full(xs.shape, y)
    ys[1:-1:2] += h
    ys[2:-1:2] -= h
    ax.plot(xs, ys, **kw)


def _hill_schematic(ax: Any) -> None:
    kw = {"color": "0.15", "lw": 1.4}
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 4)
    ax.axis("off")
    ax.set_title("Hill-type muscle–tendon unit")
    # Fibre block: CE, PE and damper in parallel, between x = 1 and x = 5.5.
    ax.plot([1, 1], [0.8, 3.2], **kw)
    ax.plot([5.5, 5.5], [0.8, 3.2], **kw)
    ax.plot([0.2, 1], [2, 2], **kw)
    # CE
    ax.plot([1, 2.2], [3.0, 3.0], **kw)
    ax.plot([4.3, 5.5], [3.0, 3.0], **kw)
    ax.add_patch(_rect((2.2, 2.7), 2.1, 0.6, ASSISTED_LIGHT))
    ax.text(3.25, 3.0, "CE", ha="center", va="center", fontsize=9)
    # PE
    ax.plot([1, 1.8], [2.0, 2.0], **kw)
    _zigzag(ax, 1.8, 4.7, 2.0, **kw)
    ax.plot([4.7, 5.5], [2.0, 2.0], **kw)
    ax.text(3.25, 2.3, "PE", ha="center", fontsize=9)
    # Damper
    ax.plot([1, 3.0], [1.0, 1.0], **kw)
    ax.plot([3.0, 3.0], [0.8, 1.2], **kw)
    ax.plot([2.8, 3.6, 3.6, 2.8], [1.3, 1.3, 0.7, 0.7], **kw)
    ax.plot([3.6, 5.5], [1.0, 1.0], **kw)
    ax.text(3.25, 0.35, "damper $D^M$", ha="center", fontsize=9)
    # Tendon
    ax.plot([5.5, 6.2], [2, 2], **kw)
    _zigzag(ax, 6.2, 9.0, 2.0, **kw)
    ax.plot([9.0, 9.8], [2, 2], **kw)
    ax.text(7.6, 2.35, "tendon", ha="center", fontsize=9)
    ax.text(3.25, 3.55, "muscle fibres (pennation α)", ha="center", fontsize=8, color="0.35")


def _rect(xy: tuple[float, float], w: float, h: float, colour: str) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle(xy, w, h, facecolor=colour, edgecolor="0.15", lw=1.4)


# ---------------------------------------------------------------------------------------- Fig. 3


def _curves(analysis: Analysis, key: str, column: Column, exo: str) -> np.ndarray:
    parts = []
    for cd in analysis.cycles:
        if cd.exo_condition != exo or key not in cd.curves:
            continue
        if column.kind == "complete":
            m = np.ones(cd.n_strides, bool)
        elif column.kind == "transitions":
            m = cd.kind == "transition"
        else:
            m = (cd.kind == "condition") & (cd.segment == column.label)
        parts.append(cd.curves[key][m])
    if not parts:
        return np.empty((0, 0))
    return np.concatenate(parts)


def _band(
    ax: Any, c: np.ndarray, colour: str, label: str, scale: float = 1.0, ls: str = "-"
) -> None:
    if c.size == 0:
        return
    pct = np.linspace(0, 100, c.shape[1])
    m, s = scale * c.mean(axis=0), abs(scale) * c.std(axis=0)
    ax.plot(pct, m, color=colour, lw=1.6, ls=ls, label=f"{label} (n={c.shape[0]})")
    ax.fill_between(pct, m - s, m + s, color=colour, alpha=0.15, lw=0)


def _column(analysis: Analysis, label: str | None) -> Column:
    if label is None:
        for c in analysis.columns:
            if c.kind == "condition":
                return c
        return analysis.columns[-1]
    for c in analysis.columns:
        if c.label == label:
            return c
    raise DataError(
        f"no column '{label}' for Fig. 3 (columns: {', '.join(c.label for c in analysis.columns)})"
    )


def fig3_gait_cycle(analysis: Analysis, column: str | None = None) -> Any:
    """Gait-cycle averages (mean ± SD over strides, all subjects): EMG, angles, forces, torques.

    Parameters
    ----------
    column
        A condition label, ``"transitions"`` or ``"complete experiment"``; the first condition
        by default (the paper shows 0.5 m/s, −5 %).
    """
    plt = _plt()
    col = _column(analysis, column)
    emg = analysis.emg_channels
    forces = sorted(
        {k for cd in analysis.cycles for k in cd.curves if k.startswith("force:")},
        key=lambda k: emg.index("emg:" + k[6:]) if "emg:" + k[6:] in emg else 99,
    )
    n = max(len(emg), len(forces), 2)
    rows = 4 if forces else 3
    fig = plt.figure(figsize=(3.3 * n, 2.9 * rows))
    gs = fig.add_gridspec(rows, n, hspace=0.6, wspace=0.35, top=1 - 0.22 / rows, bottom=0.06)
    tints = ["#fdecea", "#eaf6ea", "#e8f0fb", "#f2eaf7"]
    row = 0

    def pair(ax: Any, key: str, scale: float = 1.0) -> None:
        for exo in ("non-assisted", "assisted"):
            _band(ax, _curves(analysis, key, col, exo), COLOURS[exo], exo, scale)

    for i, q in enumerate(emg):
        ax = fig.add_subplot(gs[row, i])
        pair(ax, q)
        ax.set(title=quantity_label(q), xlabel="gait cycle (%)", ylabel="excitation (–)")
        ax.set_facecolor(tints[0])
        if i == 0:
            _panel_letter(ax, "A")
    row += 1
    ax = fig.add_subplot(gs[row, : max(1, n // 2)])
    pair(ax, "angle:ankle_angle", 180 / math.pi)
    ax.axhline(0, color="0.6", lw=0.7)
    ax.set(title="Ankle angle", xlabel="gait cycle (%)", ylabel="dorsiflexion + (deg)")
    ax.set_facecolor(tints[1])
    ax.legend(frameon=False, fontsize=8)
    _panel_letter(ax, "B")
    if n // 2 < n:
        ax = fig.add_subplot(gs[row, n // 2 :])
        pair(ax, "angle:knee_angle", -180 / math.pi)
        ax.set(title="Knee angle", xlabel="gait cycle (%)", ylabel="flexion + (deg)")
        ax.set_facecolor(tints[1])
    row += 1
    if forces:
        for i, q in enumerate(forces):
            ax = fig.add_subplot(gs[row, i])
            pair(ax, q)
            ax.set(title=quantity_label(q), xlabel="gait cycle (%)", ylabel="force (N)")
            ax.set_facecolor(tints[2])
            if i == 0:
                _panel_letter(ax, "C")
        row += 1
    ax = fig.add_subplot(gs[row, :])
    # Plantarflexion moments are negative in OpenSim: plot them positive for reading.
    _band(
        ax,
        _curves(analysis, "torque_biological", col, "non-assisted"),
        NON_ASSISTED,
        "biological, non-assisted",
        -1.0,
    )
    _band(
        ax,
        _curves(analysis, "torque_biological", col, "assisted"),
        ASSISTED,
        "biological, assisted",
        -1.0,
    )
    _band(
        ax,
        _curves(analysis, "torque_exo", col, "assisted"),
        ASSISTED,
        "exoskeleton, assisted",
        -1.0,
        ls="--",
    )
    ax.axhline(0, color="0.6", lw=0.7)
    ax.set(xlabel="gait cycle (%)", ylabel="plantarflexion torque (N·m)", title="Ankle torque")
    ax.set_facecolor(tints[3])
    ax.legend(frameon=False, fontsize=8, ncol=3)
    _panel_letter(ax, "D" if forces else "C")
    fig.suptitle(
        f"Fig. 3 — gait-cycle averages, {col.label} (mean ± SD over strides, all subjects; "
        "0 % = heel strike)",
        y=1.0 - 0.02 / rows,
    )
    return fig


# ---------------------------------------------------------------------------------------- Fig. 4


def fig4_rms_through_experiment(
    analysis: Analysis, subject: str, quantity: str = "torque_biological"
) -> Any:
    """Per-stride RMS through the experiment with a linear trend per condition and transition."""
    plt = _plt()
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
    plt = _plt()
    s = _block(analysis)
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
    plt = _plt()
    s = _block(analysis)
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
    plt = _plt()
    s = _block(analysis)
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


# ------------------------------------------------------------------- segmentation check figure


def fig_gait_check(
    folder: str | PathLike[str], sides: list, *, window: tuple[float, float] = (0.0, 10.0)
) -> Any:
    """Knee angle with knee events, vertical GRF with GRF heel strikes, and the timing errors.

    Parameters
    ----------
    folder
        The trial folder that :func:`nmbc.analysis.gait.segment_trial` segmented.
    sides
        Its result (one :class:`~nmbc.analysis.gait.SideGait` per leg).
    window
        Time span shown in the traces, in s from the first frame.
    """
    plt = _plt()
    from nmbc.analysis.gait import GRF_COLUMNS
    from nmbc.io.sto import read_table
    from nmbc.io.trial import ANGLE_FILES, GRF_FILES

    f = Path(folder)
    ik = read_table(next(f / n for n in ANGLE_FILES if (f / n).is_file()))
    grf_path = next((f / n for n in GRF_FILES if (f / n).is_file()), None)
    grf = read_table(grf_path) if grf_path else None
    t0 = ik.time[0]
    fig, axes = plt.subplots(
        len(sides),
        2,
        figsize=(14, 3.2 * len(sides)),
        squeeze=False,
        gridspec_kw={"width_ratios": [3, 1]},
    )
    for row, sg in enumerate(sides):
        ax = axes[row, 0]
        t = ik.time - t0
        m = (t >= window[0]) & (t < window[1])
        ax.plot(
            t[m],
            -np.rad2deg(ik.column(f"knee_angle_{sg.side}")[m]),
            color=ASSISTED,
            label="knee flexion",
        )
        ev = sg.knee_events.times
        ev = ev[(ev >= window[0]) & (ev < window[1])]
        for k, e in enumerate(ev):
            ax.axvline(e, color=ASSISTED, lw=1.0, ls="--", label="knee event" if k == 0 else None)
        ax.set_ylabel("knee flexion (deg)")
        ax.set_title(f"{f.name}, {'right' if sg.side == 'r' else 'left'} leg", loc="left")
        if grf is not None and sg.grf_events is not None:
            col = next(c for c in GRF_COLUMNS[sg.side] if grf.has(c))
            ax2 = ax.twinx()
            tg = grf.time - t0
            mg = (tg >= window[0]) & (tg < window[1])
            ax2.plot(
                tg[mg],
                grf.column(col)[mg],
                color=NON_ASSISTED,
                lw=1.0,
                alpha=0.8,
                label="vertical GRF",
            )
            gev = sg.grf_events.times
            gev = gev[(gev >= window[0]) & (gev < window[1])]
            ax2.plot(
                gev, np.zeros_like(gev), "^", color=NON_ASSISTED, ms=8, label="GRF heel strike"
            )
            rej = np.array([r for r, _ in sg.grf_events.rejected])
            rej = rej[(rej >= window[0]) & (rej < window[1])] if rej.size else rej
            if rej.size:
                ax2.plot(
                    rej, np.zeros_like(rej), "x", color="k", ms=8, label="GRF heel strike rejected"
                )
            ax2.set_ylabel("vertical GRF (N)")
            ax2.spines["right"].set_visible(True)
            h1, l1 = ax.get_legend_handles_labels()
            h2, l2 = ax2.get_legend_handles_labels()
            ax.legend(
                h1 + h2,
                l1 + l2,
                frameon=False,
                fontsize=8,
                ncol=5,
                loc="lower right",
                bbox_to_anchor=(1.0, 1.0),
            )
        axes[-1, 0].set_xlabel("time (s)")
        ax = axes[row, 1]
        if sg.agreement is not None and sg.agreement.errors_s.size:
            e = 1000 * sg.agreement.errors_s
            ax.hist(
                e,
                bins=np.arange(np.floor(e.min()) - 2.5, np.ceil(e.max()) + 5, 5),
                color=ASSISTED,
                alpha=0.7,
            )
            s = sg.agreement.summary()
            ax.set_title(
                f"{s['matched_events']}/{s['reference_events']} GRF events matched\n"
                f"{s['mean_error_ms']:+.1f} ± {s['sd_error_ms']:.1f} ms, "
                f"max |error| {s['max_abs_error_ms']:.0f} ms",
                fontsize=9,
            )
            ax.set_xlabel("knee event − GRF heel strike (ms)")
            ax.set_ylabel("events")
        else:
            ax.axis("off")
            ax.text(0.5, 0.5, "no force plate", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    return fig
