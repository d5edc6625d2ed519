"""Real-time runtime benchmark: deadlines at 1 kHz, compute, latency, online vs offline, kill -9.

Run: ``python benchmarks/bench_runtime.py [--quick] [--seconds S] [--repeats N]``.

A separate process replays walk36 over loopback LSL (``nmbc replay``, as in a lab: the streams
come from another program); this process runs the 1 kHz loop on those streams with recording on,
for several sleep/GC/priority strategies, and prints missed deadlines, tick and model compute
(p50/p99) and latency from the sample's time stamp to the command (p50/p99), each run with the
platform floor measured in the 2 s before it (a SCHED_FIFO thread that does nothing but keep a
1 kHz grid: the deadlines this machine lets nobody meet at that moment). Then it replays
20 s of walk36 into the loop and compares the online torque with the offline computation after
time alignment, and measures what ``kill -9`` loses from a recording.

The model is the EMG-driven model with CEINMS-RT's calibrated subject for walk36 (built from the
shared files into a temporary folder; ``NMBC_BENCH_SUBJECT`` names another subject file); without
``nmbc.model`` or the shared files, a stand-in with the model protocol (first-order activation +
linear torque, tests/runtime/doubles.py), said so in the output. The ``fifo+act`` row is what
``nmbc run --simulate-actuator`` runs: real assistance (``nmbc.control``) and the simulated
actuator each tick; the ``compiled`` row is the same with ``LoopConfig(command_path="compiled")``
(the command part of each tick and the model's step compiled, in their own thread: what
``nmbc run`` uses by default; the online-vs-offline replay runs it too).
The machine is shared: figures vary with what else runs; each is a median
over repeats.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "tests"))

from nmbc.io.trial import load_trial  # noqa: E402
from nmbc.runtime import LoopConfig, MonotonicClock, RealtimeLoop, SafetyConfig  # noqa: E402
from nmbc.runtime.clock import set_realtime_priority  # noqa: E402
from nmbc.runtime.lsl import open_sink, open_source  # noqa: E402
from nmbc.runtime.recording import RecordingWriter, read_recording  # noqa: E402
from nmbc.runtime.stages import PassThroughStage  # noqa: E402
from nmbc.runtime.stats import DurationStats  # noqa: E402

WALK36 = (
    Path(os.environ.get("NMBC_SHARED", ROOT.parent / "shared"))
    / "data"
    / "ceinmsrt-lowerlimb"
    / "walk36"
)


_SUBJECT_DIR = tempfile.TemporaryDirectory(prefix="nmbc-bench-subject-")


def subject_path() -> str | None:
    """``NMBC_BENCH_SUBJECT``, else the walk36 subject built from the shared CEINMS-RT files."""
    given = os.environ.get("NMBC_BENCH_SUBJECT")
    if given:
        return given
    from runtime.walk36_subject import build_walk36_subject, missing_sources

    if missing_sources():
        return None
    target = Path(_SUBJECT_DIR.name) / "subject.toml"
    if not target.exists():
        build_walk36_subject(target.parent)
    return str(target)


def load_model():
    """(model, description, offline function or None)."""
    subject = subject_path()
    if subject:
        from nmbc.runtime import stages

        try:
            subj = stages.load_subject(subject)
            model = stages.build_model(subj)

            def offline(trial):
                return stages.offline_estimate(subj, trial)

            name = os.environ.get("NMBC_BENCH_SUBJECT") or "CEINMS-RT calibrated walk36 subject"
            return model, f"EMG-driven model ({name})", offline
        except ImportError as exc:  # an optional extra the model needs
            print(f"(real model unavailable: {exc})")
    from runtime.doubles import FirstOrderModel

    model = FirstOrderModel(
        ("soleus_r", "med_gas_r", "lat_gas_r", "tib_ant_r"),
        ("ankle_angle_r", "knee_angle_r"),
        ("ankle_angle_r", "knee_angle_r"),
        weights=np.array([[-300.0, -60.0, -60.0, 50.0], [0.0, 20.0, 20.0, 0.0]]),
        stiffness=np.array([[-10.0, 0.0], [0.0, -2.0]]),
        tau=0.04,
        record_calls=False,
    )
    return model, "STAND-IN model (first-order activation + linear torque, numpy)", None


def start_replay(
    trial_spec: str, tag: str, speed: float = 1.0
) -> tuple[subprocess.Popen, str, str]:
    emg, ang = f"bench-emg-{tag}", f"bench-ang-{tag}"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "nmbc.cli.app",
            "replay",
            trial_spec,
            "--speed",
            str(speed),
            "--emg-name",
            emg,
            "--angle-name",
            ang,
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    return p, emg, ang


class Ratio:
    def __init__(self, dofs, ratio):
        self.dof_names = tuple(dofs)
        self.ratio = ratio

    def step(self, biological, age):
        return self.ratio * biological

    def trip(self, cause):
        pass

    def reset(self):
        pass


def one_run(model, seconds: float, strategy: str, tmp: Path) -> dict:
    tag = uuid.uuid4().hex[:8]
    realtime = strategy.startswith("fifo") or strategy == "compiled"  # SCHED_FIFO for the run
    dofs = tuple(d for d in model.dof_names if d.startswith("ankle_angle"))
    extra = {}
    assistance = Ratio(dofs, 0.3)
    if strategy in ("fifo+act", "compiled"):
        # Built before the streams are opened, as nmbc run does (the controller design takes
        # seconds; samples would pile up meanwhile).
        from nmbc.runtime import stages
        from nmbc.runtime.actuator import build_actuator

        assistance = stages.build_assistance(
            dofs, support_ratio=0.3, limit=40.0, rate_limit=1000.0, period=1e-3
        )
        extra = {"actuator": build_actuator(dofs, period=1e-3)}
    proc, emg_name, ang_name = start_replay(f"{WALK36}@0:{seconds + 4:g}", tag)
    try:
        emg = open_source(
            emg_name, stream_type="EMG", channel_names=model.channel_names, kind="emg", timeout=15.0
        )
        ang = open_source(
            ang_name,
            stream_type="MoCap",
            channel_names=model.coordinate_names,
            kind="angles",
            timeout=15.0,
        )
        spin = 0.0 if strategy in ("sleep", "sleep-gc") else 100e-6
        cfg = LoopConfig(
            gc_freeze=strategy != "sleep",
            switch_interval_s=None if strategy == "sleep" else 1e-4,
            command_path="compiled" if strategy == "compiled" else "python",
        )
        if extra:
            extra["actuator_sink"] = open_sink(f"bench-act-{tag}", dofs, nominal_rate=1000.0)
        loop = RealtimeLoop(
            emg_source=emg,
            angle_source=ang,
            emg_stage=PassThroughStage(model.channel_names),
            model=model,
            assistance=assistance,
            clock=MonotonicClock(spin_s=spin, timer_slack_ns=1000),
            config=cfg,
            safety=SafetyConfig(),
            biological_sink=open_sink(f"bench-bio-{tag}", model.dof_names),
            command_sink=open_sink(f"bench-cmd-{tag}", dofs, nominal_rate=1000.0),
            recorder=None
            if os.environ.get("BENCH_NO_RECORD")
            else RecordingWriter(tmp / f"rec-{tag}", {"subject": "bench"}),
            **extra,
        )
        # Wait for the first samples so the run measures streaming, not start-up.
        wait_for_samples((emg, ang), timeout=15.0)
        if realtime:
            # Priority for the loop thread only; the recorder thread keeps normal priority.
            done = set_realtime_priority(10)
            if not done:
                return {"skipped": "SCHED_FIFO refused"}
        rep = loop.run(duration=seconds)
        if realtime:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        result = rep.to_dict()
        result["_model_stats"] = loop.model_stats  # pooled over the runs below
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out = b""
    try:  # how late the replay (the source) pushed: its lateness is not the loop's
        result["replay_late_max_ms"] = json.loads(out)["late_max_ms"]
    except (ValueError, KeyError):
        result["replay_late_max_ms"] = math.nan
    return result


def wait_for_samples(sources, timeout: float) -> bool:
    """Pull (and drop) until every source has delivered a sample; returns whether they did.

    Not ``loop.tick()``: ticks before the run would queue the frames that piled up while the
    loop was built and estimate from them, and an estimate older than the assistance's input-age
    limit (50 ms) latches STALE_INPUT before the run starts. ``RealtimeLoop.run`` drops what
    arrives meanwhile (``discard_backlog``).
    """
    waiting = set(range(len(sources)))
    t_end = time.monotonic() + timeout
    while waiting and time.monotonic() < t_end:
        for i in list(waiting):
            _, ts = sources[i].pull()
            if ts.shape[0]:
                waiting.discard(i)
        time.sleep(0.001)
    return not waiting


def fmt(x: float, nd: int = 1) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


STRATEGIES = [
    ("sleep", "time.sleep only, GC on"),
    ("sleep-gc", "time.sleep, GC frozen"),
    ("spin", "sleep + 100 µs spin, GC frozen"),
    ("fifo", "spin + GC frozen + SCHED_FIFO"),
    ("fifo+act", "as fifo + assistance + sim. SEA"),
    ("compiled", "fifo+act, compiled command path"),
]


def bench_timing(seconds: float, repeats: int) -> None:
    _, desc, _ = load_model()
    print(f"\n== 1 kHz loop over loopback LSL (walk36 replayed by another process), {desc}")
    print(
        f"   {seconds:g} s per run, {repeats} run(s) per strategy, strategies interleaved; "
        "median over runs\n"
    )
    head = (
        f"{'strategy':34s} {'missed %':>9s} {'tick p50':>9s} {'tick p99':>9s} "
        f"{'wake p99':>9s} {'model p50':>10s} {'model p99':>10s} {'lat p50':>8s} "
        f"{'lat p99':>8s}"
    )
    print(head)
    print(
        f"{'':34s} {'':>9s} {'µs':>9s} {'µs':>9s} {'µs':>9s} {'µs':>10s} {'µs':>10s} "
        f"{'ms':>8s} {'ms':>8s}"
    )
    rows: dict[str, list[dict]] = {k: [] for k, _ in STRATEGIES}
    skipped: set[str] = set()
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeats):
            for key, _label in STRATEGIES:
                if key in skipped:
                    continue
                # A fresh model per run: one run's end state must not meet the next run's first
                # frame (that input jump trips estimate_jump, as it should).
                model, _, _ = load_model()
                # The machine's own misses just before each run: the loop cannot do better.
                floor = platform_floor(2.0)
                r = one_run(model, seconds, key, Path(d))
                if "skipped" in r:
                    skipped.add(key)
                else:
                    r["floor"] = floor
                    rows[key].append(r)
    for key, label in STRATEGIES:
        runs = rows[key]
        if not runs:
            print(f"{label:34s} (skipped: SCHED_FIFO not permitted)")
            continue

        def med(path, runs=runs):
            vals = []
            for r in runs:
                v = r
                for p in path:
                    v = v[p]
                vals.append(v)
            # nan: a run without a value (no model step, e.g. its streams never came)
            return float(np.nanmedian(vals)) if np.any(np.isfinite(vals)) else math.nan

        print(
            f"{label:34s} {med(['missed_percent']):9.3f} "
            f"{med(['tick_compute', 'p50_us']):9.1f} {med(['tick_compute', 'p99_us']):9.1f} "
            f"{med(['wake_late', 'p99_us']):9.1f} "
            f"{med(['model_compute', 'p50_us']):10.1f} {med(['model_compute', 'p99_us']):10.1f} "
            f"{med(['latency', 'p50_ms']):8.2f} {med(['latency', 'p99_ms']):8.2f}"
        )
        missed = ", ".join(f"{r['missed_percent']:.2f}" for r in runs)
        late = ", ".join(f"{r['replay_late_max_ms']:.1f}" for r in runs)
        print(f"{'':34s} (missed % per run: {missed}; replay's latest push, ms: {late})")
        cpu = ", ".join(
            f"{r['model_compute_cpu']['p99_us']:.0f}" for r in runs if "model_compute_cpu" in r
        )
        if cpu:
            wall = ", ".join(f"{r['model_compute']['p99_us']:.0f}" for r in runs)
            print(
                f"{'':34s} (model step p99 per run, µs: wall {wall}; CPU time of the thread {cpu})"
            )
        pooled = DurationStats()
        for r in runs:
            pooled.merge(r["_model_stats"])
        if pooled.count:
            print(
                f"{'':34s} (model step over all {pooled.count} steps of these runs, µs: "
                f"p50 {pooled.percentile(50) * 1e6:.1f}, p99 {pooled.percentile(99) * 1e6:.1f}, "
                f"max {pooled.max * 1e6:.0f}; target p99 ≤ 100)"
            )
        floors = [r["floor"] for r in runs if r.get("floor")]
        if floors:
            fl = ", ".join(f"{f['missed_percent']:.2f}" for f in floors)
            st = ", ".join(f"{f['steal_ms']:.0f}" for f in floors)
            print(
                f"{'':34s} (platform floor in the 2 s before each run, missed %: {fl}; "
                f"hypervisor steal, ms: {st})"
            )
        faults = sum(len(r["faults"]) for r in runs)
        if faults:
            causes = sorted({f["cause"] for r in runs for f in r["faults"]})
            print(f"{'':34s} ({faults} fault(s) in these runs: {', '.join(causes)})")


def _steal_jiffies() -> int:
    with open("/proc/stat") as f:
        return int(f.readline().split()[8])  # jiffies (10 ms) the hypervisor took


def platform_floor(seconds: float) -> dict | None:
    """A SCHED_FIFO thread that only sleeps and spins to a 1 kHz grid: its late wake-ups.

    Returns ``missed_percent`` (wake-ups more than a period late: deadlines no loop could
    meet), ``max_ms`` and ``steal_ms`` (time the hypervisor took), or ``None`` when
    SCHED_FIFO is refused. Counted like the loop: after a stall the grid is caught up, so a
    5 ms stall is about 5 late slots.
    """
    if not set_realtime_priority(10):
        return None
    try:
        s0 = _steal_jiffies()
        late = []
        t_next = time.monotonic()
        t_end = t_next + seconds
        while t_next < t_end:
            t_next += 0.001
            rest = t_next - time.monotonic() - 100e-6
            if rest > 0:
                time.sleep(rest)
            while time.monotonic() < t_next:
                pass
            late.append(time.monotonic() - t_next)
        stolen = _steal_jiffies() - s0
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    lat = np.array(late)
    return {
        "missed_percent": 100.0 * float((lat > 1e-3).mean()),
        "late_half_ms": int((lat > 5e-4).sum()),
        "n": int(lat.size),
        "max_ms": float(lat.max() * 1e3),
        "steal_ms": 10.0 * stolen,
    }


def bench_platform_floor(seconds: float = 5.0) -> None:
    """What the machine allows: a SCHED_FIFO thread that only sleeps and spins to a 1 kHz grid."""
    f = platform_floor(seconds)
    if f is None:
        print("\n== platform floor: skipped (SCHED_FIFO refused)")
        return
    print(f"\n== platform floor: {seconds:g} s of a SCHED_FIFO thread sleeping + spinning at 1 kHz")
    print(
        f"   late > 0.5 ms: {f['late_half_ms']}, > 1 ms (a missed deadline): "
        f"{f['missed_percent']:.2f} % of {f['n']}; max {f['max_ms']:.2f} ms; "
        f"hypervisor steal {f['steal_ms']:.0f} ms"
    )


def bench_model_step() -> None:
    """The model's step alone, frame by frame over walk36 (no loop, no LSL)."""
    model, desc, offline = load_model()
    if offline is None:
        return
    trial = load_trial(WALK36).window(0, 20.0)
    exc = trial.emg.select(model.channel_names)
    ang = trial.angles.select(model.coordinate_names)
    dt = 1.0 / trial.rate
    took = np.empty(trial.n_frames)
    for i in range(trial.n_frames):
        t0 = time.perf_counter()
        model.step(exc[i], ang[i], dt)
        took[i] = time.perf_counter() - t0
    p50, p99 = np.percentile(took, [50, 99]) * 1e6
    print(f"\n== model step alone ({desc}), walk36 0–20 s, {trial.n_frames} frames back to back")
    print(
        f"   p50 {p50:.1f} µs, p99 {p99:.1f} µs, max {took.max() * 1e6:.1f} µs; target p99 ≤ 100 µs"
    )


def bench_online_vs_offline(seconds: float) -> None:
    from nmbc.runtime.align import align_and_compare
    from runtime.harness import run_replay
    from runtime.test_e2e import _offline_double

    model, desc, offline = load_model()  # a fresh model: its state starts at rest, as offline
    print(f"\n== online vs offline: walk36 0–{seconds:g} s over loopback LSL, {desc}")
    trial = load_trial(WALK36).window(0, seconds)
    dofs = tuple(d for d in model.dof_names if d.startswith("ankle_angle"))
    with tempfile.TemporaryDirectory() as d:
        if offline is None:  # the stand-in: the Python path
            run = run_replay(trial, model, Ratio(dofs, 0.3), Path(d))
        else:  # what nmbc run does: the compiled path, the model in the command thread
            from nmbc.runtime import stages

            assistance = stages.build_assistance(
                dofs, support_ratio=0.3, limit=40.0, rate_limit=1000.0, period=1e-3
            )
            run = run_replay(
                trial, model, assistance, Path(d), loop_config=LoopConfig(command_path="compiled")
            )
    if offline is None:
        t_off = trial.time - trial.time[0]
        y_off = _offline_double(trial, model)
        cols = list(range(len(model.dof_names)))
        ref = "scipy.signal.lfilter on the trial (the stand-in's offline twin)"
    else:
        t, names, y = offline(trial)
        t_off, y_off = t - t[0], y
        cols = [names.index(n) for n in run.dof_names]
        ref = "nmbc estimate on the same frames"
        y_off = y_off[:, cols]
    cmp = align_and_compare(run.online_time, run.online, t_off, y_off, max_lag_s=0.1)
    r = run.report
    print(f"   reference: {ref}")
    print(
        f"   frames estimated {r.model_updates} of {trial.n_frames}; lag {cmp.lag_s * 1e3:.1f} ms;"
        f" RMS difference {cmp.rms:.3g} N·m (max {cmp.max_abs:.3g}); target ≤ 1 N·m"
    )
    print(
        f"   missed {r.to_dict()['missed_percent']:.3f} %, latency p50 {r.latency.p50 * 1e3:.2f}"
        f" ms p99 {r.latency.p99 * 1e3:.2f} ms, model p99 {r.model.p99 * 1e6:.0f} µs, faults "
        f"{len(r.faults)} (command path {r.extra.get('command_path', 'python')}, model in the "
        f"{r.extra.get('model_thread', 'inputs')} thread)"
    )


_CHILD = """
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[2])
from nmbc.runtime.recording import RecordingWriter
w = RecordingWriter(sys.argv[1])
s = w.add_stream("command", ["ankle_angle_r", "ankle_angle_l"], kind="output")
print("ready", flush=True)
i = 0
nxt = time.monotonic()
while True:
    now = time.monotonic()
    s.append(now, now, np.array([float(i), 0.0]))
    i += 1
    nxt += 0.001
    d = nxt - time.monotonic()
    if d > 0:
        time.sleep(d)
"""


def bench_kill9(repeats: int) -> None:
    print(f"\n== kill -9 during a 1 kHz recording ({repeats} runs)")
    lost = []
    for k in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            p = subprocess.Popen(
                [sys.executable, "-c", _CHILD, f"{d}/rec", str(ROOT / "src")],
                stdout=subprocess.PIPE,
            )
            p.stdout.readline()
            time.sleep(0.5 + 0.37 * k)
            t_kill = time.monotonic()
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
            s = read_recording(f"{d}/rec")["command"]
            lost.append((t_kill - s.clock[-1]) * 1e3)
    print(f"   lost (ms): median {np.median(lost):.1f}, max {np.max(lost):.1f}; target ≤ 100 ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (5 s, 1 repeat)")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--e2e-seconds", type=float, default=20.0)
    ap.add_argument(
        "--only", default="", help="comma-separated strategies (sleep,sleep-gc,spin,fifo,fifo+act)"
    )
    ap.add_argument("--timing-only", action="store_true", help="skip the e2e and kill -9 parts")
    args = ap.parse_args()
    if args.quick:
        args.seconds, args.repeats, args.e2e_seconds = 5.0, 1, 5.0
    if not WALK36.exists():
        print(f"shared data not found at {WALK36}: nothing to benchmark")
        return
    print(
        f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start "
        "(shared: figures vary with other work)"
    )
    if args.only:
        keep = set(args.only.split(","))
        STRATEGIES[:] = [st for st in STRATEGIES if st[0] in keep]
    bench_platform_floor()
    bench_model_step()
    bench_timing(args.seconds, args.repeats)
    if not args.timing_only:
        bench_online_vs_offline(args.e2e_seconds)
        bench_kill9(3)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
