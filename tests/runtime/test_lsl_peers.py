"""The runtime against LSL peers in other processes, as a user's drivers and amplifiers are.

Each test starts a publisher or a subscriber with ``lsl_peers.py`` in another process and runs
the loop (or ``nmbc run``) in this one, over loopback LSL.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from nmbc.runtime import LoopConfig, MonotonicClock, RealtimeLoop, SafetyConfig
from nmbc.runtime.lsl import open_sink

from . import lsl_peers
from .doubles import (
    ANGLE_NAMES,
    DOF_NAMES,
    EMG_NAMES,
    PassThrough,
    RatioAssistance,
    ScriptedSource,
    synthetic_gait,
)
from .lsl_probe import unique

pytestmark = [pytest.mark.lsl, pytest.mark.usefixtures("lsl_ok")]


class ConstantModel:
    """A model whose estimate is always ``torque`` N·m (what the command follows is known)."""

    def __init__(self, torque: float = -50.0) -> None:
        self.channel_names = EMG_NAMES
        self.coordinate_names = ANGLE_NAMES
        self.dof_names = DOF_NAMES
        self.torque = torque

    def step(self, excitations, angles, dt):
        return np.full(len(self.dof_names), self.torque)


def _clocked_sources(clock, duration: float, lead: float = 0.2):
    """The synthetic gait as scripted sources on the real clock, starting ``lead`` s from now."""
    t, e, a = synthetic_gait(0.0, duration)
    t0 = clock.now() + lead
    emg = ScriptedSource("emg", EMG_NAMES, 100.0, t + t0, e, clock)
    ang = ScriptedSource("ang", ANGLE_NAMES, 100.0, t + t0, a, clock)
    return emg, ang, t0


@pytest.mark.parametrize("path", ["python", "compiled"])
def test_sigterm_last_command_a_subscriber_receives_is_zero(path):
    """Issue 15 #3: after SIGTERM the command ramps to zero, and a subscriber in another
    process (the exoskeleton's driver) receives that zero as its last value: the outlet keeps
    publishing zeros for ``LoopConfig.linger_s`` before it is closed, instead of being
    destroyed right after the last push with the end of the ramp still unsent."""
    clock = MonotonicClock()
    name = unique("cmd")
    cmd_sink = open_sink(name, DOF_NAMES, nominal_rate=1000.0)
    sub = lsl_peers.start("subscribe", name, "--timeout", "60")
    try:
        if path == "compiled":
            from nmbc.runtime import components

            assistance = components.build_assistance(
                DOF_NAMES, support_ratio=0.6, limit=40.0, rate_limit=1000.0, period=1e-3,
                max_input_age=0.5,
            )  # fmt: skip
        else:
            assistance = RatioAssistance(DOF_NAMES, ratio=0.6)
        emg, ang, _ = _clocked_sources(clock, 10.0)
        loop = RealtimeLoop(
            emg_source=emg,
            angle_source=ang,
            emg_stage=PassThrough(EMG_NAMES),
            model=ConstantModel(-50.0),
            assistance=assistance,
            clock=clock,
            config=LoopConfig(command_path=path, discard_backlog=False),
            # not a timing test: a loaded machine must not trip on stale inputs here
            safety=SafetyConfig(limit_nm=40.0, rate_limit_nm_s=1000.0, watchdog_s=0.5),
            command_sink=cmd_sink,
        )
        threading.Timer(1.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        rep = loop.run(duration=10.0)
        got = lsl_peers.result(sub)
    finally:
        if sub.poll() is None:
            sub.kill()
    assert rep.stopped_by == "SIGTERM" and rep.faults == ()
    values = np.array(got["values"])[:, 0]
    assert got["lost"]  # the subscriber saw the outlet go away at the end
    assert np.min(values) == pytest.approx(-30.0)  # 0.6 × -50 N·m was being commanded
    assert values[-1] == 0.0
    # Zeros for at least the linger time (200 ms at 1 kHz) before the outlet closed.
    nonzero = np.flatnonzero(values != 0.0)
    assert values.shape[0] - (nonzero[-1] + 1) >= 150
