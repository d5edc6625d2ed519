"""An ensemble subject in a ``Session`` (issue 20, part 4): the band on the biological outlet
and band-aware assistance, on simulated streams and a simulated clock.

References: the offline band of the same frames (``estimate_band``: every member over the
whole trial), and a twin of the rule (``band_scale`` released at most one tick per tick)
applied to the estimate the loop held at each tick."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from model.walking import generic_ensemble, leg_walking
from nmbc.control.band_rule import band_scale
from nmbc.errors import ConfigError
from nmbc.io.trial import Signals, Trial
from nmbc.model.band import estimate_band
from nmbc.runtime import CallbackSink, FeedSource, Session, SimulatedClock, stages

T0 = 200.0
LIMIT, RATE, RATIO, RELEASE = 40.0, 1000.0, 0.5, 0.2


def test_ensemble_session_publishes_the_band_and_assists_what_it_is_sure_of():
    subject = generic_ensemble()
    model = stages.build_model(subject)
    assert isinstance(model, stages.EnsembleTorqueModel) and model.n_members == 3
    dofs = tuple(model.base_dof_names)
    assert model.dof_names == (*dofs, *(f"{d}_band_lower" for d in dofs),
                               *(f"{d}_band_upper" for d in dofs))  # fmt: skip
    clock = SimulatedClock(T0)
    duration = 3.0
    t = T0 + np.arange(int((duration + 0.5) * 100)) / 100.0
    env, q = leg_walking(model.channel_names, model.coordinate_names, t, seed=1)
    emg = FeedSource("sim_emg", model.channel_names, 100.0, clock)
    ang = FeedSource("sim_angles", model.coordinate_names, 100.0, clock)
    emg.feed(env, t)
    ang.feed(q, t)
    got: dict[str, list] = {"torque_biological": [], "command": []}

    def keep(key):
        return lambda v, ts: got[key].append((ts, np.array(v, dtype=float)))

    assist = ("ankle_angle_r",)
    sinks = {
        "torque_biological": CallbackSink("b", model.dof_names, keep("torque_biological")),
        "command": CallbackSink("c", assist, keep("command")),
    }
    session = Session(
        SimpleNamespace(name="ensemble"),
        support_ratio=RATIO,
        limit_nm=LIMIT,
        rate_limit_nm_s=RATE,
        sources=(emg, ang),
        clock=clock,
        outlets=False,
        sinks=sinks,
        emg_stage=stages.PassThroughStage(model.channel_names),
        model=model,
        assist=assist,
        emg_input="envelope",
        band_release_s=RELEASE,
        loop_options={"gc_freeze": False, "switch_interval_s": None, "linger_s": 0.0},
    )
    report = session.run(duration=duration)
    assert report.faults == () and report.stopped_by == "duration"
    assert session.loop is not None and session.loop.config.command_path == "python"
    assert isinstance(session.loop.assistance, stages.BandAwareAssistance)

    # The outlet: mean, lower and upper of every DOF, = the offline band of the same frames.
    ts = np.array([x[0] for x in got["torque_biological"]])
    bio = np.array([x[1] for x in got["torque_biological"]])
    k = np.searchsorted(t, ts)
    assert ts.size > 250 and np.all(t[k] == ts) and np.all(np.diff(k) == 1)
    n = len(dofs)
    # Offline, from the first frame the session estimated (a backlog before it is dropped).
    sel = slice(k[0], k[-1] + 1)
    trial = Trial("sim", t[sel] - T0, Signals(model.channel_names, env[sel], "emg"),
                  Signals(model.coordinate_names, q[sel], "ik"), None, None)  # fmt: skip
    _, band = estimate_band(subject, trial)
    k = k - k[0]
    cols = [band.dofs.index(d) for d in dofs]
    np.testing.assert_allclose(bio[:, :n], band.mean[k][:, cols], rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(bio[:, n : 2 * n], band.lower[k][:, cols], rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(bio[:, 2 * n :], band.upper[k][:, cols], rtol=1e-9, atol=1e-8)

    # The command: within the limits, never above ratio × the held mean, and = ratio · s · mean
    # with s the rule's twin stepped per tick on the band held at that tick.
    tc = np.array([x[0] for x in got["command"]])
    cmd = np.array([x[1] for x in got["command"]])[:, 0]
    assert np.all(np.abs(cmd) <= LIMIT) and np.all(np.abs(np.diff(cmd)) <= RATE * 1e-3 + 1e-9)
    j = dofs.index("ankle_angle_r")
    last = np.searchsorted(ts, tc, side="right") - 1
    ok = last >= 0
    held = np.where(ok, bio[np.maximum(last, 0), j], 0.0)
    assert np.all(np.abs(cmd) <= RATIO * np.abs(held) + RATE * 1e-3 + 1e-9)
    s, twin = None, np.zeros(tc.size)
    for i in np.flatnonzero(ok):
        row = bio[last[i]]
        raw = band_scale(row[[j]], row[[n + j]], row[[2 * n + j]])[0]
        s = raw if s is None else min(raw, s + 1e-3 / RELEASE)
        twin[i] = RATIO * s * row[j]
    mid = (tc > T0 + 1.0) & (tc < T0 + duration - 0.2)
    close = np.abs(cmd[mid] - twin[mid]) < 1e-6
    assert close.mean() > 0.9  # away from the rate limit's catch-up after each frame
    # The band cuts assistance somewhere (the stored model error is not zero) and not everywhere.
    frac = np.abs(cmd[mid]) / np.maximum(RATIO * np.abs(held[mid]), 1e-9)
    assert np.median(frac) < 0.99 and frac.max() > 0.3


def test_band_settings_are_checked_with_the_callers_names():
    s = Session("s.toml", band_strictness=-1.0, names={"band_strictness": "--band-strictness"})
    with pytest.raises(ConfigError, match=r"--band-strictness must be between 0 and 10"):
        s.check()
    s = Session("s.toml", band_release_s=float("nan"))
    with pytest.raises(ConfigError, match=r"band_release_s must be between"):
        s.check()
