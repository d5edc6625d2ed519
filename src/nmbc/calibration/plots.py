"""Figures of estimated against inverse-dynamics torque (``nmbc validate`` and ``nmbc evaluate``).

One function, :func:`torque_figures`, draws for each DOF of one trial

* ``over the gait cycle``: the mean ± SD over the trial's gait cycles (heel strike to heel strike of
  the DOF's leg, found by :func:`nmbc.analysis.gait.knee_events` on the knee angle, each cycle
  resampled to 0–100 %) of the inverse-dynamics torque and of every estimate given;
* ``over time`` (optional): the signals themselves.

matplotlib is the ``report`` extra; the gait segmentation needs only numpy and scipy
(:func:`gait_cycles` is used by the validation's peak timing as well).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.errors import DataError, require

__all__ = ["cycle_curves", "gait_cycles", "torque_figures"]

log = logging.getLogger(__name__)

#: Colours: inverse dynamics, then the estimates in order.
_ID_COLOUR = "#222222"
_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")


def _side(dof: str) -> str:
    return "l" if dof.endswith("_l") else "r"


def gait_cycles(time: np.ndarray, angles: Any, dof: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Gait cycles ``(starts, ends)`` in s of the leg of ``dof``, from its knee angle.

    Parameters
    ----------
    time
        Frame times, s.
    angles
        The trial's joint angles (:class:`nmbc.io.trial.Signals`, rad).
    dof
        A DOF name; its suffix (``_r``/``_l``) picks the leg (right otherwise).

    Returns
    -------
    tuple or None
        ``None`` when the trial has no knee angle for that leg or fewer than one full cycle.
    """
    from nmbc.analysis.gait import cycles_from_events, knee_events

    side = _side(dof)
    col = f"knee_angle_{side}"
    if col not in angles:
        return None
    t = np.asarray(time, dtype=float)
    try:
        cycles = cycles_from_events(knee_events(t - t[0], angles[col], side=side))
    except DataError as exc:
        log.info("no gait cycles for %s: %s", dof, exc)
        return None
    if cycles.n_cycles == 0:
        return None
    return cycles.starts + t[0], cycles.ends + t[0]


def cycle_curves(
    time: np.ndarray, values: np.ndarray, cycles: tuple[np.ndarray, np.ndarray], n_points: int = 101
) -> np.ndarray:
    """``values`` resampled to ``(n_cycles, n_points)`` over the gait cycles (0–100 %)."""
    from nmbc.analysis.gait import resample_cycles

    return resample_cycles(time, values, cycles[0], cycles[1], n_points)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "trial"


def torque_figures(
    folder: str | PathLike[str],
    trial: str,
    time: np.ndarray,
    measured: Mapping[str, np.ndarray],
    estimates: Mapping[str, Mapping[str, np.ndarray]],
    angles: Any,
    *,
    over_time: bool = False,
    dofs: Sequence[str] | None = None,
    n_points: int = 101,
    title: str | None = None,
) -> list[Path]:
    """Write PNG figures of measured vs estimated torque for one trial; returns their paths.

    Parameters
    ----------
    folder
        Output folder (created).
    trial
        Trial name (titles and file names: ``<trial>_<dof>_cycle.png``, ``..._time.png``).
    time
        Frame times, s.
    measured
        DOF → inverse-dynamics torque, N·m.
    estimates
        Label → (DOF → estimated torque, N·m); the first is drawn with its SD band, the others
        as dashed means.
    angles
        The trial's joint angles (for the gait cycles).
    over_time
        Also draw the torques over time.
    dofs
        DOFs to draw (default: every DOF of ``measured``).
    n_points
        Points per resampled cycle.
    title
        Title prefix (default: ``trial``).

    Raises
    ------
    MissingExtraError
        Without matplotlib (``pip install 'nmbc[report]'``).
    """
    mpl = require("matplotlib", "report", "Drawing torque figures")
    mpl.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(time, dtype=float)
    written: list[Path] = []
    for dof in dofs if dofs is not None else list(measured):
        if dof not in measured:
            continue
        ref = np.asarray(measured[dof], dtype=float)
        cycles = gait_cycles(t, angles, dof)
        if cycles is not None:
            fig, ax = plt.subplots(figsize=(6.4, 4.0))
            pct = np.linspace(0.0, 100.0, n_points)
            c_ref = cycle_curves(t, ref, cycles, n_points)
            m, s = np.nanmean(c_ref, 0), np.nanstd(c_ref, 0)
            ax.plot(pct, m, color=_ID_COLOUR, lw=2, label="inverse dynamics")
            ax.fill_between(pct, m - s, m + s, color=_ID_COLOUR, alpha=0.15, lw=0)
            for k, (label, est) in enumerate(estimates.items()):
                if dof not in est:
                    continue
                c = cycle_curves(t, np.asarray(est[dof], dtype=float), cycles, n_points)
                colour = _COLOURS[k % len(_COLOURS)]
                m, s = np.nanmean(c, 0), np.nanstd(c, 0)
                ax.plot(pct, m, color=colour, lw=2 if k == 0 else 1.2,
                        ls="-" if k == 0 else "--", label=label)  # fmt: skip
                if k == 0:
                    ax.fill_between(pct, m - s, m + s, color=colour, alpha=0.2, lw=0)
            ax.set_xlabel("gait cycle (%), heel strike to heel strike")
            ax.set_ylabel(f"{dof} torque (N·m)")
            ax.set_title(f"{title or trial}: mean ± SD over {cycles[0].size} cycles", fontsize=10)
            ax.axhline(0.0, color="#999999", lw=0.6)
            ax.legend(frameon=False, fontsize=8)
            p = out / f"{_safe(trial)}_{_safe(dof)}_cycle.png"
            fig.savefig(p, format="png", bbox_inches="tight", dpi=110)
            plt.close(fig)
            written.append(p)
        if over_time or cycles is None:
            fig, ax = plt.subplots(figsize=(9.0, 3.6))
            ax.plot(t, ref, color=_ID_COLOUR, lw=1.2, label="inverse dynamics")
            for k, (label, est) in enumerate(estimates.items()):
                if dof in est:
                    ax.plot(t, np.asarray(est[dof], dtype=float), lw=1.0,
                            color=_COLOURS[k % len(_COLOURS)], label=label)  # fmt: skip
            ax.set_xlabel("time (s)")
            ax.set_ylabel(f"{dof} torque (N·m)")
            ax.set_title(title or trial, fontsize=10)
            ax.legend(frameon=False, fontsize=8, ncols=2)
            p = out / f"{_safe(trial)}_{_safe(dof)}_time.png"
            fig.savefig(p, format="png", bbox_inches="tight", dpi=110)
            plt.close(fig)
            written.append(p)
    return written
