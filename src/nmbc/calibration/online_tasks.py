"""Online calibration's work on a Dask worker, and the frame window it is given.

:func:`_fit_candidate` (one candidate: the ordinary calibration on a window's frames) and
:func:`_score_subjects` (held-out R² of candidate and current subject) are submitted by
:class:`~nmbc.calibration.online.OnlineCalibrator` through :func:`nmbc.distributed.submit_task`;
they are module-level so that a worker process imports them by name. :func:`_window` cuts the
frames a task gets out of a buffered trial.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__: list[str] = []


def _fit_candidate(settings: Any, geometry: Any, subject: Any, trial: Any) -> dict[str, Any]:
    """One candidate: the ordinary calibration on the window's frames."""
    from nmbc.calibration.calibrator import Calibrator

    res = Calibrator(settings, geometry=geometry).fit(subject, [trial])
    return {"subject": res.subject, "evaluations": int(res.n_evaluations),
            "objective": float(res.objective)}  # fmt: skip


def _score_subjects(
    geometry: Any, subjects: Sequence[Any], trial: Any, first: int, dofs: Sequence[str],
    objective: Any,
) -> list[dict[str, float]]:  # fmt: skip
    """Held-out R² per DOF of each subject: simulated over ``trial``, scored from frame
    ``first`` on with calibration's exclusion rules."""
    from dataclasses import replace

    from nmbc.calibration.validation import rule_scores
    from nmbc.io.trial import Signals
    from nmbc.model.emgdriven import EmgDrivenModel

    def part(sig: Any) -> Any:
        return None if sig is None else Signals(sig.names, sig.values[first:], sig.source)

    held = replace(trial, time=trial.time[first:], emg=part(trial.emg), angles=part(trial.angles),
                   torques=part(trial.torques), grf=part(trial.grf))  # fmt: skip
    out = []
    for s in subjects:
        est = EmgDrivenModel(s, geometry=geometry).estimate(trial)
        scores = rule_scores(held, {d: est.torques[d][first:] for d in dofs}, objective)
        out.append({d: float(scores[d]["r2"]) for d in dofs})
    return out


def _window(trial: Any, sel: np.ndarray) -> Any:
    from dataclasses import replace

    from nmbc.io.trial import Signals

    def part(sig: Any) -> Any:
        return None if sig is None else Signals(sig.names, sig.values[sel], sig.source)

    return replace(trial, time=trial.time[sel], emg=part(trial.emg), angles=part(trial.angles),
                   torques=part(trial.torques), grf=part(trial.grf))  # fmt: skip
