"""The figures' look: the paper's colours, matplotlib settings (Agg backend), saving as PNG.

Colours follow the paper: assisted blue, non-assisted purple (lighter shades for the exoskeleton
torque stacked on the biological torque); trend lines red for conditions, green for transitions.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any

from nmbc.analysis.pipeline import ALL, Analysis
from nmbc.errors import require

__all__ = [
    "ASSISTED",
    "ASSISTED_LIGHT",
    "COLOURS",
    "CONDITION_TREND",
    "NON_ASSISTED",
    "NON_ASSISTED_LIGHT",
    "TRANSITION_TREND",
    "block_of",
    "panel_letter",
    "pyplot",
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


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend with the report's settings (``report`` extra)."""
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


def block_of(analysis: Analysis) -> str:
    """The statistics block a figure shows: all subjects pooled, or the only subject."""
    return ALL if len(analysis.subjects) > 1 else analysis.subjects[0]


def panel_letter(ax: Any, letter: str) -> None:
    """The panel letter (A, B, …) at the top left of ``ax``."""
    ax.text(-0.12, 1.06, letter, transform=ax.transAxes, fontsize=13, fontweight="bold")
