"""Cores of idle workers for the tasks still running (:func:`nmbc.distributed.run_tasks`).

When the workers share one machine's cores and fewer tasks remain than workers, the client
allows the running tasks ``cores // tasks left`` numba threads (:func:`allow_threads` on every
worker, through ``client.run``); a long task takes them between its steps with
:func:`adopt_threads`. numba's thread count is per thread, so each task sets its own; nmbc's
kernels give the same numbers on any number of threads (fixed-order sums), so this changes run
times only.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
from typing import Any
from urllib.parse import urlsplit

__all__ = ["adopt_threads", "allow_threads", "begin_task", "end_task", "forget_threads",
           "local_cores", "set_numba_threads"]  # fmt: skip

#: On a worker: numba threads a task of each run (by its tag) may use now (set by the client
#: through :func:`allow_threads` when workers fall idle; read by :func:`adopt_threads`).
_ALLOWED: dict[str, int] = {}

#: The run tag and thread count of the task running in this (worker) thread.
_CURRENT = threading.local()


def set_numba_threads(k: int) -> int:
    """Numba threads of this thread: ``k``, within numba's pool; returns what was set."""
    with contextlib.suppress(Exception):  # numba missing, or its pool smaller than asked
        import numba

        k = max(1, min(int(k), numba.config.NUMBA_NUM_THREADS))
        numba.set_num_threads(k)
        return k
    return 1


def allow_threads(tag: str, k: int) -> None:
    """On a worker (``client.run``): tasks of run ``tag`` may use ``k`` numba threads now."""
    _ALLOWED[tag] = int(k)


def adopt_threads() -> int:
    """In a task of :func:`nmbc.distributed.run_tasks`: take the numba threads allowed now.

    Call it between steps of a long task (not inside a kernel). It raises this thread's numba
    threads when workers on the same machine have fallen idle (module docstring), never lowers
    them; outside a task it does nothing. Returns the threads
    in use.
    """
    tag = getattr(_CURRENT, "tag", None)
    now = int(getattr(_CURRENT, "threads", 1))
    if tag is None:
        return now
    allowed = _ALLOWED.get(tag, now)
    if allowed > now:
        now = set_numba_threads(allowed)
        _CURRENT.threads = now
    return now


def begin_task(tag: str | None, numba_threads: int) -> None:
    """In a worker's task thread, as a task of run ``tag`` starts with ``numba_threads``."""
    _CURRENT.tag = tag
    _CURRENT.threads = set_numba_threads(numba_threads)


def end_task() -> int:
    """As the task ends: the numba threads it ended on."""
    threads = int(getattr(_CURRENT, "threads", 1))
    _CURRENT.tag = None
    return threads


def forget_threads(tag: str) -> None:
    """On a worker (``client.run``): drop what :func:`allow_threads` set for run ``tag``."""
    _ALLOWED.pop(tag, None)


def local_cores(client: Any) -> int | None:
    """Cores of this machine if every worker of ``client`` runs on it (loopback or this
    host's addresses), else ``None`` (they may be elsewhere: their cores are not shared)."""
    here = {"127.0.0.1", "localhost", "::1"}
    with contextlib.suppress(Exception):
        here.add(socket.gethostbyname(socket.gethostname()))
    try:
        addresses = list(client.nthreads())
    except Exception:
        return None
    hosts = {urlsplit(a).hostname or "" for a in addresses}
    if not hosts or not hosts <= here:
        return None
    return os.cpu_count() or 1
