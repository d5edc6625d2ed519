"""Stream recorded trials frame by frame through an OnlineCalibrator in simulated time (the
frames' own time stamps; a calibration in flight takes no stream time: the stream waits for
it). Shared by tests/calibration/test_online.py and benchmarks/bench_online_calibration.py."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


def concatenated(trials: Sequence[Any]) -> tuple[list[tuple[Any, float]], float]:
    """Each trial with the stream-time offset of its first frame (one frame step between
    trials), and the stream's end time, s."""
    out, offset = [], 0.0
    for tr in trials:
        t0 = float(tr.time[0])
        out.append((tr, offset - t0))
        offset += float(tr.time[-1] - t0) + 1.0 / tr.rate
    return out, offset


def stream(
    cal: Any,
    trials: Sequence[Any],
    *,
    poll_every_s: float = 0.5,
    wait: bool = True,
    torque: Callable[[float], bool] | None = None,
) -> None:
    """Push every frame of ``trials`` (in order, times shifted to follow on) into ``cal``;
    ``cal.poll()`` every ``poll_every_s`` s of stream time, and with ``wait`` block on the
    work in flight then (simulated time). ``torque(t)`` false: that frame comes without
    torque (a silent torque stream)."""
    parts, _ = concatenated(trials)
    next_poll = poll_every_s
    for tr, offset in parts:
        emg, ang = tr.emg.values, tr.angles.values
        tq = tr.torques.values
        grf = None if tr.grf is None else tr.grf.values
        for i in range(tr.n_frames):
            t = float(tr.time[i] + offset)
            give = torque is None or torque(t)
            cal.push(t, emg[i], ang[i], tq[i] if give else None,
                     None if grf is None else grf[i])  # fmt: skip
            if t >= next_poll:
                next_poll += poll_every_s
                cal.poll()
                if wait and cal.busy():
                    cal.wait()
    cal.poll()
    if wait:
        cal.wait()


def names(trial: Any) -> dict[str, Any]:
    """The stream column names of ``trial`` (torques as id.sto labels)."""
    return {
        "emg_names": trial.emg.names,
        "angle_names": trial.angles.names,
        "torque_names": tuple(f"{d}_moment" for d in trial.torques.names),
        "grf_names": None if trial.grf is None else trial.grf.names,
    }


def to_trial_time(t: float, trials: Sequence[Any]) -> tuple[int, float]:
    """Which trial stream time ``t`` falls in, and the time from that trial's first frame."""
    parts, _ = concatenated(trials)
    for k in range(len(parts) - 1, -1, -1):
        tr, offset = parts[k]
        if t >= tr.time[0] + offset - 1e-9:
            return k, float(t - offset - tr.time[0])
    return 0, float(np.nan)
