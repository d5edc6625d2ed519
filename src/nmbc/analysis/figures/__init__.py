"""The report's figures (matplotlib, Agg backend): Figs. 2, 3, 4, 5, 6 and 8 of the paper.

Every function returns a :class:`matplotlib.figure.Figure`; :func:`save` writes it as PNG.
The modules: :mod:`~nmbc.analysis.figures.style` (colours, settings, saving),
:mod:`~nmbc.analysis.figures.hill` (Fig. 2), :mod:`~nmbc.analysis.figures.cycles` (Fig. 3 and
the gait segmentation check), :mod:`~nmbc.analysis.figures.conditions` (Figs. 4, 5, 6, 8).
Every public name is importable from ``nmbc.analysis.figures``.
"""

from nmbc.analysis.figures.conditions import (
    fig4_rms_through_experiment,
    fig5_torque_bars,
    fig6_torque_distributions,
    fig8_emg_bars,
)
from nmbc.analysis.figures.cycles import fig3_gait_cycle, fig_gait_check
from nmbc.analysis.figures.hill import fig2_hill_curves
from nmbc.analysis.figures.style import ASSISTED, COLOURS, NON_ASSISTED, save

__all__ = [
    "ASSISTED",
    "COLOURS",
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
