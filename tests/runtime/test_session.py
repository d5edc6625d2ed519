"""``nmbc.runtime.Session`` on simulated streams and a simulated clock (no LSL, no real time).

The reference is offline: with the model double (first-order activation, linear torque) the
estimate of every joint-angle frame is ``scipy.signal.lfilter`` on the fed arrays, and the
command is the real assistance's ratio of it, within ±limit and the rate limit. Every setting
error names the parameter as the caller calls it.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import lfilter

from nmbc.errors import ConfigError
from nmbc.runtime import CallbackSink, FeedSource, Session, SimulatedClock

from .doubles import ANGLE_NAMES, DOF_NAMES, EMG_NAMES, PassThrough, default_model, synthetic_gait

T0 = 500.0
LIMIT, RATE = 40.0, 1000.0


def _session(duration: float, **kw):
    clock = SimulatedClock(T0)
    t, e, a = synthetic_gait(T0, duration + 0.5)
    emg = FeedSource("sim_emg", EMG_NAMES, 100.0, clock)
    ang = FeedSource("sim_angles", ANGLE_NAMES, 100.0, clock)
    emg.feed(e, t)
    ang.feed(a, t)
    got: dict[str, list] = {"torque_biological": [], "command": []}

    def keep(key):
        return lambda v, ts: got[key].append((ts, np.array(v, dtype=float)))

    session = Session(
        SimpleNamespace(name="simulated"),
        support_ratio=0.5,
        limit_nm=LIMIT,
        rate_limit_nm_s=RATE,
        sources=(emg, ang),
        clock=clock,
        outlets=False,
        sinks={k: CallbackSink(k, DOF_NAMES, keep(k)) for k in got},
        emg_stage=PassThrough(EMG_NAMES),
        model=default_model(),
        assist=DOF_NAMES,
        emg_input="envelope",
        loop_options={"gc_freeze": False, "switch_interval_s": None, "linger_s": 0.0},
        **kw,
    )
    return session, (t, e, a), got


def test_session_on_simulated_streams_equals_the_offline_twin():
    session, (t, e, a), got = _session(3.0)
    report = session.run(duration=3.0)
    assert report.faults == () and report.stopped_by == "duration"
    assert session.loop is not None and session.loop.config.command_path == "python"
    ts = np.array([x[0] for x in got["torque_biological"]])
    est = np.array([x[1] for x in got["torque_biological"]])[:, 0]
    # Offline twin on the same frames (the frame's own time stamp, dt = 10 ms), from the first
    # frame the session estimated (what was fed before it started is dropped as a backlog).
    k = np.searchsorted(t, ts)
    assert ts.size > 250 and np.all(t[k] == ts) and np.all(np.diff(k) == 1) and k[0] <= 1
    model = default_model()
    alpha = 1.0 - math.exp(-0.01 / model.tau)
    act = lfilter([alpha], [1.0, -(1.0 - alpha)], e[k], axis=0)
    ref = (act @ model.weights.T + a[k] @ model.stiffness.T)[:, 0]
    np.testing.assert_allclose(est, ref, rtol=1e-12, atol=1e-12)
    # The command: 0.5 × the estimate once the rate limit lets it follow, never beyond ±limit.
    cmd = np.array([x[1] for x in got["command"]])[:, 0]
    assert np.all(np.abs(cmd) <= LIMIT) and np.all(np.abs(np.diff(cmd)) <= RATE * 1e-3 + 1e-9)
    tc = np.array([x[0] for x in got["command"]])
    mid = (tc > T0 + 1.0) & (tc < T0 + 2.5)
    last = np.searchsorted(ts, tc[mid], side="right") - 1  # the newest estimate by then
    held = est[last]
    expected = np.clip(0.5 * held, -LIMIT, LIMIT)
    close = np.abs(cmd[mid] - expected) < 1e-9
    assert close.mean() > 0.9  # away from the rate limit's catch-up after each frame


def test_session_settings_are_checked_with_the_callers_names():
    session, _, _ = _session(1.0, names={"support_ratio": "--support-ratio"})
    session.support_ratio = 1.5
    with pytest.raises(ConfigError, match=r"--support-ratio must be between 0 and 1, got 1\.5"):
        session.check()
    session.support_ratio, session.command_path = 0.5, "fast"
    with pytest.raises(ConfigError, match="command_path must be auto, compiled or python"):
        session.check()
    session.command_path = "auto"
    with pytest.raises(ConfigError, match="duration must be a positive number"):
        session.run(duration=-1.0)
