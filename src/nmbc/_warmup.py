"""Compile (or load from numba's cache) the kernels the commands need, before they need them.

The first command after an install or an update compiles the model's numba kernels (tens of
seconds; afterwards they load from the cache, :mod:`nmbc._cache`). :func:`warmup` (``nmbc
warmup``) does it on purpose, on a short synthetic trial of the shipped generic subject (or
the given one) and through the same code the commands run, so that it compiles exactly the
signatures they use:

* ``"estimate"``: :meth:`EmgDrivenModel.estimate` (``nmbc estimate``, ``evaluate``; the tendon,
  the mode and the stiffness output are run-time options of the same kernels);
* ``"run"``: the model's stepper (and an ensemble's one-call frame), the raw-EMG stage, the
  safety checks, the assistance, the simulated actuator (``control`` extra) and the compiled
  1 kHz command loop with the model in it, built as ``nmbc run`` builds them (a
  :class:`~nmbc.runtime.loop.RealtimeLoop` on idle sources: it compiles its command path when
  it is made);
* ``"calibrate"``: the calibration objective's kernels (a two-evaluation calibration).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nmbc import _numba
from nmbc.errors import ConfigError, MissingExtraError

__all__ = ["PARTS", "WarmupReport", "warmup"]

#: What :func:`warmup` can prepare, in the order it does it.
PARTS = ("estimate", "run", "calibrate")
DEFAULT_PARTS = ("estimate", "run")


@dataclass
class WarmupReport:
    """What a warm-up did.

    Attributes
    ----------
    seconds
        Wall time per part, s.
    compiled
        ``(kernel, seconds)`` for each kernel numba compiled (the outermost of a nested
        compilation; its callees are included). Empty when everything came from the cache.
    skipped
        Parts (or pieces of parts) left out, with the reason (a missing extra).
    """

    seconds: dict[str, float] = field(default_factory=dict)
    compiled: list[tuple[str, float]] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)

    @property
    def total_seconds(self) -> float:
        """Wall time of the whole warm-up, s."""
        return float(sum(self.seconds.values()))


def warmup(
    parts: Sequence[str] = DEFAULT_PARTS,
    subject: Any = None,
    on_part: Callable[[str], None] | None = None,
    jobs: int = 1,
) -> WarmupReport:
    """Compile the kernels of ``parts`` (see :data:`PARTS`) now; returns what it did.

    Parameters
    ----------
    parts
        Any of ``"estimate"``, ``"run"``, ``"calibrate"``.
    subject
        A :class:`~nmbc.model.subject.Subject` or a subject file; the shipped generic subject
        by default (the kernels' signatures do not depend on the subject).
    on_part
        Called with each part's name before it starts (for progress messages).
    jobs
        Parts compiled at once, each in a process of its own (numba compiles one kernel at a
        time per process); 1 (the default) compiles them here, one after the other. The parts
        share callees (the geometry's per-pose kernel, the equilibrium's residual), which
        separate processes each compile: on this 2-core machine 2 processes took longer (66 s)
        than one (52 s). Compile events of the worker processes reach this process's listeners
        (:func:`nmbc._numba.notify`).
    """
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise ConfigError(f"warm-up parts must be among {', '.join(PARTS)}; got {unknown}")
    todo = [p for p in PARTS if p in parts]
    path = getattr(subject, "path", subject)
    if jobs > 1 and len(todo) > 1 and (subject is None or path is not None):
        return _in_processes(todo, None if path is None else str(path), on_part, jobs)
    from nmbc.model.subject import Subject, load_subject

    if subject is None:
        from nmbc.virtual.person import generic_subject_path

        subject = generic_subject_path()
    subj = subject if isinstance(subject, Subject) else load_subject(subject)
    report = WarmupReport()

    def listener(event: str, name: str, depth: int, seconds: float, source: str) -> None:
        if event == "end" and depth == 0 and not source:
            report.compiled.append((name, seconds))

    _numba.add_compile_listener(listener)
    try:
        for part in todo:
            if on_part is not None:
                on_part(part)
            t0 = time.perf_counter()
            {"estimate": _estimate, "run": _run, "calibrate": _calibrate}[part](subj, report)
            report.seconds[part] = time.perf_counter() - t0
    finally:
        _numba.remove_compile_listener(listener)
    return report


def _in_processes(
    parts: list[str], subject: str | None, on_part: Callable[[str], None] | None, jobs: int
) -> WarmupReport:
    """Each part in a worker process (``python -m nmbc._warmup PART [SUBJECT]``), ``jobs`` at a
    time; the workers write their compile events and report as JSON lines on stdout."""
    import json
    import subprocess
    import sys
    import threading
    from concurrent.futures import ThreadPoolExecutor

    report = WarmupReport()
    lock = threading.Lock()

    def one(part: str) -> None:
        if on_part is not None:
            on_part(part)
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "nmbc._warmup", part, *([subject] if subject else [])]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stdout is not None and proc.stderr is not None
        for line in proc.stdout:
            if not line.startswith("{"):
                continue
            msg = json.loads(line)
            if "event" in msg:
                _numba.notify(msg["event"], msg["name"], msg["depth"], msg["seconds"], part)
            elif "report" in msg:
                with lock:
                    report.compiled.extend(tuple(c) for c in msg["report"]["compiled"])
                    report.skipped.update(msg["report"]["skipped"])
        err = proc.stderr.read()
        if proc.wait() != 0:
            raise RuntimeError(f"warm-up of {part} failed in its worker process:\n{err}")
        with lock:
            report.seconds[part] = time.perf_counter() - t0

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        for f in [pool.submit(one, p) for p in parts]:
            f.result()
    report.seconds = {p: report.seconds[p] for p in parts}
    return report


def _worker(argv: list[str]) -> None:
    """``python -m nmbc._warmup PART [SUBJECT]``: one part here, events as JSON lines."""
    import json
    import sys

    def emit(event: str, name: str, depth: int, seconds: float, source: str) -> None:
        if not source:
            msg = {"event": event, "name": name, "depth": depth, "seconds": seconds}
            print(json.dumps(msg), flush=True)

    _numba.add_compile_listener(emit)
    rep = warmup((argv[0],), subject=argv[1] if len(argv) > 1 else None)
    out = {"compiled": rep.compiled, "skipped": rep.skipped, "seconds": rep.seconds}
    print(json.dumps({"report": out}), flush=True)
    sys.stdout.flush()


def _trial(model: Any, n: int = 40, rate: float = 100.0, torques: bool = False) -> Any:
    """A short walking-like trial for ``model``: envelopes in (0.05, 0.6), angles near 0."""
    from nmbc.io.trial import Signals, Trial

    t = np.arange(n) / rate
    channels = model.channel_names
    emg = np.empty((n, len(channels)))
    for c in range(len(channels)):
        emg[:, c] = 0.3 + 0.25 * np.sin(2 * np.pi * (t / 1.1 + c / 7.0))
    emg *= model.subject.mvc()[None, :]
    coords = tuple(model.geometry.coordinate_names)
    q = np.empty((n, len(coords)))
    for c in range(len(coords)):
        q[:, c] = 0.1 * np.sin(2 * np.pi * t / 1.1 + c)
    tq = None
    if torques:  # plantarflexion-like torques (N·m), for the calibration objective
        wave = -20.0 * (1.0 + np.sin(2 * np.pi * t / 1.1))
        tq = Signals(model.dof_names, np.repeat(wave[:, None], len(model.dof_names), 1), "warm-up")
    return Trial(
        "warm-up",
        t,
        Signals(channels, emg, "warm-up"),
        Signals(coords, q, "warm-up"),
        tq,
        None,
    )


def _estimate(subject: Any, report: WarmupReport) -> None:
    from nmbc.model.emgdriven import EmgDrivenModel

    model = EmgDrivenModel(subject)
    model.estimate(_trial(model))


class _IdleSource:
    """A sample source with no samples (what the loop needs to be built, never pulled)."""

    def __init__(self, name: str, channel_names: Sequence[str], rate: float) -> None:
        self.name = name
        self.channel_names = tuple(channel_names)
        self.nominal_rate = rate

    def pull(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((0, len(self.channel_names))), np.zeros(0)

    def close(self) -> None:
        pass


def _run(subject: Any, report: WarmupReport) -> None:
    import platform

    from nmbc.runtime import stages
    from nmbc.runtime.actuator import build_actuator
    from nmbc.runtime.clock import MonotonicClock
    from nmbc.runtime.loop import LoopConfig, RealtimeLoop

    model = stages.build_model(subject)  # the stepper; compiles its frame (try_step)
    if getattr(subject, "n_members", 1) == 1:
        from nmbc.model.subject import ensemble_subject

        # nmbc run with an ensemble subject: every member in one compiled frame (its warm-up).
        stages.build_model(ensemble_subject([subject, subject], seeds=[0, 1]))
    rate = 1000.0
    dofs = tuple(d for d in model.dof_names if d.startswith("ankle_angle")) or model.dof_names[:1]
    assistance = stages.build_assistance(
        dofs, support_ratio=0.0, limit=40.0, rate_limit=1000.0, period=1.0 / rate
    )
    actuator = None
    try:
        actuator = build_actuator(dofs, period=1.0 / rate)
    except (MissingExtraError, ImportError) as exc:  # --simulate-actuator needs the extra
        report.skipped["run: simulated actuator"] = str(exc)
    emg_rate = 1000.0
    for kind in ("raw", "envelope"):
        stage = stages.build_emg_stage(subject, model.channel_names, emg_rate, kind)
        stage.process(np.zeros((4, len(model.channel_names))))
    coords = tuple(dict.fromkeys([*model.coordinate_names, *dofs]))
    compiled = platform.machine().lower() in ("x86_64", "amd64")
    for act in (actuator, None) if actuator is not None else (None,):
        loop = RealtimeLoop(  # builds and compiles what nmbc run builds (no streams opened)
            emg_source=_IdleSource("warm-up EMG", model.channel_names, emg_rate),
            angle_source=_IdleSource("warm-up angles", coords, 100.0),
            emg_stage=stage,
            model=model,
            assistance=assistance,
            clock=MonotonicClock(),
            config=LoopConfig(rate_hz=rate, command_path="compiled" if compiled else "python"),
            actuator=act,
        )
        loop.warm_up()


def _calibrate(subject: Any, report: WarmupReport) -> None:
    from nmbc.calibration.calibrator import Calibrator, preset_settings, with_budget
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.subject import Subject

    trial = _trial(EmgDrivenModel(subject), n=200, torques=True)
    for preset in ("nmbc", "ceinms"):  # recursive and exponential activation
        for tendon in ("stiff", "elastic"):  # their objective kernels differ
            raw = subject.data.model_dump(exclude_none=True)
            raw["model"]["tendon"] = tendon  # as nmbc calibrate --tendon does
            subj = Subject.from_dict(raw, subject.path)
            settings = with_budget(preset_settings(preset), 2)
            Calibrator(settings).fit(subj, [trial])


if __name__ == "__main__":
    import sys

    _worker(sys.argv[1:])
