"""What a run holds while it runs: signal handlers, a quiet interpreter, helper threads' priority.

* **Signals** (main thread only): SIGINT and SIGTERM ask the loop to stop (the command ramps to
  zero at the rate limit), SIGUSR1 asks for a fault reset; the previous handlers come back after.
* **A quiet interpreter**: the garbage collector frozen and disabled (young objects are
  collected by the loop in idle time), ``sys.setswitchinterval`` short so the loop thread gets
  the GIL back quickly from the recorder and status threads.
* **Helper threads**: while the loop thread is ``SCHED_FIFO``, the recorder's writer runs one
  priority below it (:func:`~nmbc.runtime.clock.helper_threads_realtime`).
"""

from __future__ import annotations

import contextlib
import gc
import signal
import sys
import threading
from collections.abc import Callable, Iterator

from nmbc.runtime.clock import helper_threads_realtime

__all__ = ["quiet_interpreter", "run_signals", "running"]


@contextlib.contextmanager
def run_signals(stop: Callable[[str], None], reset: Callable[[], None]) -> Iterator[None]:
    """SIGINT/SIGTERM → ``stop(name)``, SIGUSR1 → ``reset()``; nothing outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    names = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}
    old = {}

    def on_stop(signum: int, frame: object) -> None:
        stop(names.get(signum, str(signum)))

    def on_reset(signum: int, frame: object) -> None:
        reset()

    for sig in names:
        old[sig] = signal.signal(sig, on_stop)
    if hasattr(signal, "SIGUSR1"):
        old[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, on_reset)
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def quiet_interpreter(gc_freeze: bool, switch_interval_s: float | None) -> Iterator[None]:
    """Freeze and disable the collector (``gc_freeze``) and set the switch interval."""
    gc_was = gc.isenabled()
    old_switch = sys.getswitchinterval()
    if gc_freeze:
        # No full collection here: after a JIT compile the heap is large and a collection can
        # take seconds while the streams keep coming (the loop collects in its constructor).
        # What is garbage now stays frozen: a one-time cost in memory, not in time.
        gc.freeze()
        gc.disable()
    if switch_interval_s is not None:
        sys.setswitchinterval(switch_interval_s)
    try:
        yield
    finally:
        sys.setswitchinterval(old_switch)
        if gc_freeze:
            gc.unfreeze()
            if gc_was:
                gc.enable()


@contextlib.contextmanager
def running(
    stop: Callable[[str], None],
    reset: Callable[[], None],
    *,
    gc_freeze: bool,
    switch_interval_s: float | None,
    helper_threads: list[int],
) -> Iterator[None]:
    """Everything above at once, for the duration of a run."""
    with (
        run_signals(stop, reset),
        quiet_interpreter(gc_freeze, switch_interval_s),
        helper_threads_realtime(helper_threads),
    ):
        yield
