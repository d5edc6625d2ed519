"""Where a tick's time goes: each stage of the 1 kHz loop timed with ``perf_counter_ns``.

Run: ``python benchmarks/bench_runtime_stages.py [--seconds 8] [--strategy fifo,fifo+act]``.

The loop runs as in ``bench_runtime.py`` (walk36 replayed by another process over loopback
LSL, the real model, recording on, ``SCHED_FIFO``), with every stage call wrapped by a timer:
the LSL pulls, the safety checks, the EMG stage, the model, the assistance, the guard, the
outlets, the recorder, the simulated actuator and the warm-up before each tick. It prints, per
stage, calls per tick, p50/p99/max of one call and µs per tick on average, and for the ticks
longer than 400 µs the share of their time each stage took. The wrappers add about 0.3 µs per
call. ``--no-warm-up`` runs with ``LoopConfig(warm_up_s=0)`` for comparison.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_runtime as bench
from nmbc.runtime import LoopConfig, MonotonicClock, RealtimeLoop, SafetyConfig
from nmbc.runtime.clock import set_realtime_priority
from nmbc.runtime.lsl import open_sink, open_source
from nmbc.runtime.recording import RecordingWriter
from nmbc.runtime.stages import PassThroughStage


class Timers:
    """Per-stage call durations (ns), and per tick."""

    def __init__(self) -> None:
        self.calls: dict[str, list[int]] = {}
        self.per_tick: dict[str, dict[int, int]] = {}
        self.tick = 0
        self.ticks: list[tuple[int, int]] = []  # (tick index, duration ns)

    def wrap(self, obj, name: str, key: str) -> None:
        f = getattr(obj, name)
        calls = self.calls.setdefault(key, [])
        per_tick = self.per_tick.setdefault(key, {})
        clock = time.perf_counter_ns

        def timed(*args, **kwargs):
            t0 = clock()
            out = f(*args, **kwargs)
            d = clock() - t0
            calls.append(d)
            per_tick[self.tick] = per_tick.get(self.tick, 0) + d
            return out

        setattr(obj, name, timed)

    def wrap_tick(self, loop: RealtimeLoop) -> None:
        f = loop.tick
        clock = time.perf_counter_ns

        def tick(now: float) -> None:
            self.tick += 1
            t0 = clock()
            f(now)
            self.ticks.append((self.tick, clock() - t0))

        loop.tick = tick

    def clear(self) -> None:
        for v in self.calls.values():
            v.clear()
        for v in self.per_tick.values():
            v.clear()
        self.ticks.clear()


def one_run(strategy: str, seconds: float, warm_up: bool) -> None:
    model, _, _ = bench.load_model()
    tag = uuid.uuid4().hex[:8]
    dofs = tuple(d for d in model.dof_names if d.startswith("ankle_angle"))
    extra = {}
    assistance = bench.Ratio(dofs, 0.3)
    if strategy == "fifo+act":
        from nmbc.runtime import stages
        from nmbc.runtime.actuator import build_actuator

        assistance = stages.build_assistance(
            dofs, support_ratio=0.3, limit=40.0, rate_limit=1000.0, period=1e-3
        )
        extra = {"actuator": build_actuator(dofs, period=1e-3)}
    proc, emg_name, ang_name = bench.start_replay(f"{bench.WALK36}@0:{seconds + 4:g}", tag)
    timers = Timers()
    try:
        with tempfile.TemporaryDirectory() as d:
            emg = open_source(
                emg_name, stream_type="EMG", channel_names=model.channel_names, kind="emg"
            )
            ang = open_source(
                ang_name, stream_type="MoCap", channel_names=model.coordinate_names, kind="angles"
            )
            if extra:
                extra["actuator_sink"] = open_sink(f"bench-act-{tag}", dofs, nominal_rate=1e3)
            loop = RealtimeLoop(
                emg_source=emg,
                angle_source=ang,
                emg_stage=PassThroughStage(model.channel_names),
                model=model,
                assistance=assistance,
                clock=MonotonicClock(spin_s=100e-6, timer_slack_ns=1000),
                config=LoopConfig(warm_up_s=300e-6 if warm_up else 0.0),
                safety=SafetyConfig(),
                biological_sink=open_sink(f"bench-bio-{tag}", model.dof_names),
                command_sink=open_sink(f"bench-cmd-{tag}", dofs, nominal_rate=1000.0),
                recorder=RecordingWriter(Path(d) / "rec", {"subject": "bench"}),
                **extra,
            )
            w = timers.wrap
            w(loop.emg_source, "pull", "EMG pull")
            w(loop.angle_source, "pull", "angle pull")
            w(loop.safety, "check_samples", "check samples")
            w(loop.safety, "check_excitations", "check excitations")
            w(loop.safety, "watchdog", "watchdog")
            w(loop.safety, "check_estimate", "check estimate")
            w(loop.emg_stage, "process", "EMG stage")
            w(loop.assistance, "step", "assistance")
            w(loop.guard, "step", "guard")
            w(loop.command_sink, "push", "command outlet")
            w(loop.biological_sink, "push", "torque outlet")
            if loop.actuator is not None:
                w(loop.actuator, "step", "actuator (sim.)")
                w(loop.actuator_sink, "push", "actuator outlet")
            for r in loop._rec.values():
                w(r, "append", "recorder append")
                w(r, "append_chunk", "recorder chunk")
            w(loop, "_run_model", "model (+ matching)")
            w(loop, "warm_up", "WARM-UP (before)")
            timers.wrap_tick(loop)
            if not bench.wait_for_samples((emg, ang), timeout=15.0):
                print("no sample from the replay")
                return
            timers.clear()
            if not set_realtime_priority(10):
                print("SCHED_FIFO refused: run as root or with CAP_SYS_NICE")
                return
            rep = loop.run(duration=seconds).to_dict()
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=10)
    print(
        f"\n== {strategy}, warm-up {'on' if warm_up else 'off'}: missed "
        f"{rep['missed_percent']:.2f} % ({rep['missed_deadlines']}, of which "
        f"{rep['skipped_ticks']} skipped slots), tick p50 {rep['tick_compute']['p50_us']:.0f} "
        f"p99 {rep['tick_compute']['p99_us']:.0f} µs, model p50 "
        f"{rep['model_compute']['p50_us']:.0f} p99 {rep['model_compute']['p99_us']:.0f} µs, "
        f"faults {[f['cause'] for f in rep['faults']]}, load {os.getloadavg()[0]:.2f}"
    )
    n = rep["ticks"]
    print(f"   {'stage':20s} {'calls/tick':>10s} {'p50 µs':>8s} {'p99 µs':>8s} {'max µs':>8s}"
          f" {'µs/tick':>8s}")  # fmt: skip
    for key, calls in timers.calls.items():
        if calls:
            a = np.array(calls) / 1e3
            p50, p99 = np.percentile(a, [50, 99])
            print(f"   {key:20s} {a.size / n:10.2f} {p50:8.1f} {p99:8.1f} {a.max():8.0f}"
                  f" {a.sum() / n:8.2f}")  # fmt: skip
    slow = [(i, d) for i, d in timers.ticks if d > 400_000]
    total = sum(d for _, d in slow)
    if slow:
        share = {
            k: sum(pt.get(i, 0) for i, _ in slow)
            for k, pt in timers.per_tick.items()
            if not k.startswith("WARM")
        }
        top = sorted(share.items(), key=lambda kv: -kv[1])[:8]
        rest = 100 * (total - sum(share.values())) / total
        print(
            f"   ticks > 400 µs: {len(slow)} of {len(timers.ticks)}; their time: "
            + ", ".join(f"{k} {100 * v / total:.0f} %" for k, v in top)
            + f", the loop's own code {rest:.0f} %"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--strategy", default="fifo,fifo+act")
    ap.add_argument("--no-warm-up", action="store_true")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} at start (a shared machine)")
    for s in args.strategy.split(","):
        one_run(s, args.seconds, warm_up=not args.no_warm_up)


if __name__ == "__main__":
    main()
