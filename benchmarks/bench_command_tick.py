"""The compiled command tick's body without sleeping or LSL: assistance per side + guard
(``nmbc.runtime._command.command_tick``), then the simulated actuator
(``nmbc.runtime._kernels._actuator_step``), 200 000 ticks of walking-like estimates in one
numba loop.

Run: ``python benchmarks/bench_command_tick.py``. Prints ns per tick (min and median of 7
loops) and a checksum (the sum of the measured spring torque over the first loop: the same
number means the same arithmetic). ``bench_runtime.py``'s ``compiled`` row measures the same
work inside the real loop, where the machine's wake-up noise dominates.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from nmbc._numba import jit
from nmbc.runtime import _command as cmdk
from nmbc.runtime import _kernels as rk
from nmbc.runtime import stages
from nmbc.runtime.actuator import build_actuator

DOFS = ("ankle_angle_r", "ankle_angle_l")
N = 200_000


@jit
def _ticks(est, ang, a_p, a_s, cmd, targets, act):
    s = 0.0
    for k in range(est.shape[0]):
        now = 10.0 + k * 1e-3
        cmdk.command_tick(
            now, est[k], now - 0.002, True, False, False, a_p, a_s, 40.0, 1.0, targets, cmd
        )
        rk._actuator_step(act, cmd, ang[k])
        s += act.out[0]
    return s


def main() -> None:
    assist = stages.build_assistance(
        DOFS, support_ratio=0.5, limit=40.0, rate_limit=1000.0, period=1e-3
    )
    a_p, a_s, _ = assist.compiled_parts()
    act = build_actuator(DOFS, period=1e-3).compiled_parts()
    t = np.arange(N) * 1e-3
    w = 2 * np.pi / 1.1
    est = np.stack([-60 * np.sin(w * t) ** 2, -50 * np.sin(w * t + 1) ** 2], 1)
    frames = np.floor(t * 100) / 100  # angles arrive as 100 Hz frames
    ang = np.stack([0.2 * np.sin(w * frames), 0.15 * np.cos(w * frames)], 1)
    cmd, targets = np.zeros(2), np.zeros(2)
    checksum = _ticks(est, ang, a_p, a_s, cmd, targets, act)  # compiles
    times = []
    for _ in range(7):
        t0 = time.perf_counter()
        _ticks(est, ang, a_p, a_s, cmd, targets, act)
        times.append((time.perf_counter() - t0) / N * 1e9)
    times.sort()
    print(
        f"compiled tick body: {times[0]:.0f} ns (min of 7), median {times[3]:.0f} ns per tick; "
        f"checksum {checksum:.12g}; load {os.getloadavg()[0]:.2f}"
    )


if __name__ == "__main__":
    main()
