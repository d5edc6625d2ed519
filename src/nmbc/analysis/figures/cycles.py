"""Figures over the gait cycle: Fig. 3 (averages over strides) and the segmentation check."""

from __future__ import annotations

import math
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.analysis.figures.style import (
    ASSISTED,
    COLOURS,
    NON_ASSISTED,
    panel_letter,
    pyplot,
)
from nmbc.analysis.pipeline import Analysis, Column
from nmbc.analysis.tables import quantity_label
from nmbc.errors import DataError

__all__ = ["fig3_gait_cycle", "fig_gait_check"]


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
    plt = pyplot()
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
            panel_letter(ax, "A")
    row += 1
    ax = fig.add_subplot(gs[row, : max(1, n // 2)])
    pair(ax, "angle:ankle_angle", 180 / math.pi)
    ax.axhline(0, color="0.6", lw=0.7)
    ax.set(title="Ankle angle", xlabel="gait cycle (%)", ylabel="dorsiflexion + (deg)")
    ax.set_facecolor(tints[1])
    ax.legend(frameon=False, fontsize=8)
    panel_letter(ax, "B")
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
                panel_letter(ax, "C")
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
    panel_letter(ax, "D" if forces else "C")
    fig.suptitle(
        f"Fig. 3 — gait-cycle averages, {col.label} (mean ± SD over strides, all subjects; "
        "0 % = heel strike)",
        y=1.0 - 0.02 / rows,
    )
    return fig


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
    plt = pyplot()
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
