"""Fig. 2: the Hill-type muscle–tendon model's normalised curves and a schematic."""

from __future__ import annotations

from typing import Any

import numpy as np

from nmbc.analysis.figures.style import (
    ASSISTED,
    ASSISTED_LIGHT,
    NON_ASSISTED,
    panel_letter,
    pyplot,
)

__all__ = ["fig2_hill_curves"]


def fig2_hill_curves() -> Any:
    """Normalised force–length, force–velocity and tendon force–strain curves, and the model.

    The curves are the muscle stage's own (:mod:`nmbc.muscle.curves`: the paper's points and
    the spline the model evaluates), so the figure shows exactly what nmbc computes.
    """
    plt = pyplot()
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
    panel_letter(ax, "A")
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
    panel_letter(ax, "B")
    ax = axes[2]
    e = np.linspace(0.0, 0.04, 400)
    ax.plot(100 * e, model.tendon_force(e), color=NON_ASSISTED)
    ax.axvline(100 * mc.TENDON_TOE_STRAIN, color="0.7", lw=0.8, ls="--")
    ax.text(100 * mc.TENDON_TOE_STRAIN + 0.1, 1.0, "end of toe region", fontsize=8, color="0.4")
    ax.set(xlabel="tendon strain $S^T$ (%)", ylabel="normalised tendon force (–)", title="tendon")
    panel_letter(ax, "C")
    _hill_schematic(axes[3])
    panel_letter(axes[3], "D")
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
