"""Many independent calibrations or estimates on Dask (``dask.distributed``, extra
``distributed``).

Ensembles (:meth:`nmbc.calibration.Calibrator.fit_ensemble`) and batches (:mod:`nmbc.batch`)
submit one task per member or manifest row to a Dask cluster:

* by default a :class:`distributed.LocalCluster` on this machine: worker *processes* with one
  thread each (``--workers K``, default one per core), and one numba thread per task where
  there are fewer cores than workers (``cores // workers`` otherwise), so that K workers use K
  cores without oversubscription;
* ``--scheduler tcp://HOST:PORT`` (or the environment variable :data:`ENV_SCHEDULER`) submits
  to a running cluster instead (a lab's machines, a SLURM allocation through dask-jobqueue;
  docs/distributed.md). Its workers need nmbc and the files the tasks name.

A worker that dies (killed, out of memory) loses only the task it was running: the scheduler
runs that task again on another worker, once (the local cluster's scheduler allows one loss per
task, ``distributed.scheduler.allowed-failures = 1``); :class:`TaskOutcome` says it was
retried. A task that raises an nmbc error is not retried (the same input fails the same way):
its outcome carries the message. No home-made pool: every task goes through the Dask client.

Scheduling
----------
Tasks start in order of :attr:`Task.priority` (then of submission): a caller that knows its
longest task puts it first, so that the workers finish together. :func:`run_tasks` keeps as
many tasks in flight as the workers have threads and submits the next one when one ends, so
the next task goes to the worker that is free (Dask would otherwise place every task on a
worker when it is submitted, from its guess of their durations, and a worker could be left
idle while another has a queue).

Cores left idle at the end
--------------------------
When the workers share one machine's cores (the local cluster; ``shared_cores`` of
:func:`run_tasks`) and fewer tasks remain than workers, the idle workers' cores go to the
tasks still running: the client tells every worker how many numba threads a task may use now
(``cores // tasks left``), and a long task takes them between steps by calling
:func:`nmbc.distributed_threads.adopt_threads` (an ensemble member does, after each
step-length adjustment of its annealing). nmbc's kernels give the same numbers on any number
of threads (their sums run in a fixed order), so this changes run times only.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from nmbc.distributed_threads import (
    adopt_threads,
    allow_threads,
    begin_task,
    end_task,
    forget_threads,
    local_cores,
)
from nmbc.errors import ConfigError, MissingExtraError, NmbcError

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT_S",
    "ENV_SCHEDULER",
    "ClusterInfo",
    "Task",
    "TaskOutcome",
    "adopt_threads",
    "dask_client",
    "local_cores",
    "raise_failed",
    "run_tasks",
    "submit_task",
    "task_outcome",
]

log = logging.getLogger(__name__)

#: Environment variable naming a running scheduler (``tcp://HOST:PORT``).
ENV_SCHEDULER = "NMBC_DASK_SCHEDULER"

#: Seconds to reach a scheduler before giving up with an error.
DEFAULT_CONNECT_TIMEOUT_S = 10.0

#: Losses of a worker a task survives on the local cluster (it then runs elsewhere).
ALLOWED_FAILURES = 1

_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|ucx)://[^\s/:]+:\d{1,5}/?$")


def _require() -> Any:
    try:
        import distributed
    except ImportError as exc:  # pragma: no cover - the extra is installed in CI
        raise MissingExtraError(
            "distributed", "distributed", "running calibrations on Dask"
        ) from exc
    return distributed


@dataclass(frozen=True)
class ClusterInfo:
    """What the tasks run on (for reports).

    Attributes
    ----------
    kind
        ``"local"`` (a LocalCluster started here) or ``"remote"`` (an existing scheduler).
    address
        The scheduler's address.
    n_workers
        Workers when the client connected.
    numba_threads
        Numba threads each task uses.
    shared_cores
        Cores the workers share (a local cluster: this machine's), ``None`` for a remote one
        (:func:`run_tasks` gives idle workers' cores to the tasks still running).
    """

    kind: str
    address: str
    n_workers: int
    numba_threads: int
    shared_cores: int | None = None

    def describe(self) -> str:
        """One line for reports."""
        where = "local cluster" if self.kind == "local" else f"scheduler {self.address}"
        return f"{where}, {self.n_workers} worker(s), {self.numba_threads} numba thread(s) per task"


def check_address(address: str) -> str:
    """A scheduler address ``PROTOCOL://HOST:PORT``, or a :class:`ConfigError` saying so."""
    a = address.strip()
    if not _ADDRESS.match(a):
        raise ConfigError(
            f"--scheduler: '{address}' is not a Dask scheduler address (tcp://HOST:PORT, as "
            f"printed by dask-scheduler; or set {ENV_SCHEDULER})"
        )
    return a


@contextlib.contextmanager
def dask_client(
    scheduler: str | None = None,
    workers: int | None = None,
    connect_timeout: float = DEFAULT_CONNECT_TIMEOUT_S,
    numba_threads: int | None = None,
) -> Iterator[tuple[Any, ClusterInfo]]:
    """A Dask client for the duration of a ``with`` block (the local cluster is closed after).

    Parameters
    ----------
    scheduler
        Address of a running scheduler; ``None``: the environment variable
        :data:`ENV_SCHEDULER`, else a new :class:`distributed.LocalCluster`.
    workers
        Worker processes of the local cluster (default: one per core); not with
        ``scheduler``.
    connect_timeout
        Seconds to reach ``scheduler`` (s).
    numba_threads
        Numba threads per task (default: cores ÷ workers on the local cluster, 1 on a remote
        one).

    Raises
    ------
    ConfigError
        A bad address, ``workers`` < 1 or given with a scheduler, or a scheduler that cannot be
        reached within ``connect_timeout`` (one line naming the address).
    """
    distributed = _require()
    if scheduler is None:
        scheduler = os.environ.get(ENV_SCHEDULER) or None
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if not (connect_timeout > 0):
        raise ConfigError(f"--connect-timeout must be > 0 s, got {connect_timeout}")
    if scheduler is not None:
        if workers is not None:
            raise ConfigError(
                "--workers sets up a local cluster; with --scheduler (or "
                f"{ENV_SCHEDULER}) the cluster's own workers run the tasks"
            )
        address = check_address(scheduler)
        t0 = time.monotonic()
        try:
            client = distributed.Client(address, timeout=connect_timeout, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(
                f"cannot reach the Dask scheduler at {address} within {connect_timeout:g} s "
                f"({time.monotonic() - t0:.1f} s): {first}"
            ) from None
        try:
            n = len(client.scheduler_info(n_workers=-1).get("workers", {}))
            yield client, ClusterInfo("remote", address, n, numba_threads or 1)
        finally:
            client.close()
        return
    import dask

    quiet = contextlib.ExitStack()
    if not logging.getLogger("nmbc").isEnabledFor(logging.INFO):  # not --verbose
        quiet.enter_context(_quiet_dask())
    with quiet:
        yield from _local(distributed, dask, workers, numba_threads)


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Dask's INFO lines (nanny, scheduler start and close) only with ``--verbose``."""
    logger = logging.getLogger("distributed")
    old = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(old)


def _local(distributed: Any, dask: Any, workers: int | None, numba_threads: int | None) -> Any:
    cores = os.cpu_count() or 1
    n_workers = workers or cores
    threads = numba_threads or max(1, cores // n_workers)
    config = {
        "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
        # The workers' statistical profiler samples every thread's stack every 10 ms for a
        # dashboard this cluster does not serve: 1 % of a core per worker, for nothing.
        "distributed.worker.profile.enabled": False,
    }
    with dask.config.set(config):
        cluster = distributed.LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
            # Idle OpenMP threads must not spin on a core another worker needs (the tasks
            # themselves use numba.set_num_threads: NUMBA_NUM_THREADS cannot be changed once
            # numba's pool runs, and numba re-reads the environment when it compiles).
            env={"OMP_WAIT_POLICY": "PASSIVE"},
        )
    try:
        client = distributed.Client(cluster, set_as_default=False)
        try:
            yield client, ClusterInfo("local", cluster.scheduler_address, n_workers, threads,
                                      cores)  # fmt: skip
        finally:
            client.close()
    finally:
        cluster.close()


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(*args, **kwargs)`` on some worker.

    ``fn`` must be importable on the workers (a module-level function of nmbc) and its
    arguments picklable (or :class:`distributed.Future` of data scattered to the workers); the
    return value comes back to the client. Tasks of higher ``priority`` start first.
    """

    label: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    priority: int = 0


@dataclass(frozen=True)
class TaskOutcome:
    """What became of one :class:`Task`.

    Attributes
    ----------
    label
        The task's label.
    ok
        It returned a value.
    value
        The value (``None`` on error).
    error
        One-line message on error (an nmbc error's own message).
    error_type, exit_code
        The error's class name and the CLI exit code it maps to (2 bad input, 3 numerical,
        4 runtime; 1 for an unexpected exception or a task lost twice).
    retried
        A worker died while running it; it ran again elsewhere.
    worker
        Address of the worker that finished it.
    seconds
        Its run time on the worker, s.
    details
        The traceback of an unexpected exception.
    threads
        Numba threads it ran on at its end (more than it started with when it took the cores
        of idle workers, :func:`~nmbc.distributed_threads.adopt_threads`).
    """

    label: str
    ok: bool
    value: Any = None
    error: str | None = None
    error_type: str | None = None
    exit_code: int = 0
    retried: bool = False
    worker: str | None = None
    seconds: float = 0.0
    details: str = ""
    threads: int = 1


def _execute(
    fn: Callable[..., Any], args: tuple, kwargs: dict, numba_threads: int, tag: str | None = None
) -> dict:
    """Run a task on a worker; errors come back as data (an exception object need not
    unpickle on the client, and an nmbc error must not be retried)."""
    t0 = time.perf_counter()
    begin_task(tag, numba_threads)
    worker = None
    with contextlib.suppress(Exception):
        from distributed import get_worker

        worker = get_worker().address
    # nmbc's warnings on a worker come back with the outcome, to be logged once on the client
    # (not once per task on the worker's stderr).
    handler = _Collect()
    nmbc_log = logging.getLogger("nmbc")
    nmbc_log.addHandler(handler)
    old_propagate = nmbc_log.propagate
    nmbc_log.propagate = False
    try:
        value = fn(*args, **kwargs)
    except NmbcError as exc:
        return {"ok": False, "error": str(exc), "type": type(exc).__name__,
                "exit_code": exc.exit_code, "worker": worker,
                "seconds": time.perf_counter() - t0, "warnings": handler.messages}  # fmt: skip
    except Exception as exc:
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "type": type(exc).__name__,
                "exit_code": 1, "worker": worker, "seconds": time.perf_counter() - t0,
                "details": traceback.format_exc(), "warnings": handler.messages}  # fmt: skip
    finally:
        nmbc_log.removeHandler(handler)
        nmbc_log.propagate = old_propagate
        threads = end_task()
    return {"ok": True, "value": value, "worker": worker, "seconds": time.perf_counter() - t0,
            "warnings": handler.messages, "threads": threads}  # fmt: skip


class _Collect(logging.Handler):
    """Keeps the messages of nmbc's warnings (and worse) during a task."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[tuple[str, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(Exception):
            self.messages.append((record.name, record.getMessage()))


def _lost_keys(client: Any, workers: Sequence[str]) -> set[str]:
    """Keys of tasks that were running on a worker that died (scheduler events).

    Read from each worker's own topic (``workers``: every address seen), not from ``"all"``:
    distributed 2026.11 logs a ``replicate`` event holding worker objects there after any
    ``scatter(broadcast=True)`` or ``replicate``, and the scheduler then cannot send that
    topic at all."""
    out: set[str] = set()
    for w in workers:
        with contextlib.suppress(Exception):
            for _, msg in client.get_events(w):
                if (
                    isinstance(msg, dict)
                    and msg.get("action") == "remove-worker"
                    and not msg.get("expected", False)
                ):
                    out.update(str(k) for k in msg.get("processing-tasks", ()))
    return out


def run_tasks(
    client: Any,
    tasks: Sequence[Task],
    numba_threads: int = 1,
    on_done: Callable[[int, TaskOutcome], None] | None = None,
    shared_cores: int | None = None,
    more: Callable[[], Sequence[Task]] | None = None,
) -> list[TaskOutcome]:
    """Submit ``tasks`` to ``client`` and wait for all of them.

    Parameters
    ----------
    client
        A :class:`distributed.Client` (:func:`dask_client`).
    tasks
        The work (higher :attr:`Task.priority` first).
    numba_threads
        Numba threads each task may use on its worker.
    on_done
        Called as each task finishes (in completion order) with its index and outcome: the
        progress bars follow the futures through it.
    shared_cores
        Cores the workers share (they run on this machine:
        :func:`~nmbc.distributed_threads.local_cores`); ``None``: they do not. When fewer
        tasks remain than worker threads, the remaining tasks may use ``shared_cores //
        remaining`` numba threads (module docstring; tasks that call
        :func:`~nmbc.distributed_threads.adopt_threads` take them).
    more
        Called once the first of ``tasks`` are submitted; the tasks it returns join the queue
        (work the client prepares while the first tasks run). Their outcomes follow those of
        ``tasks``.

    Returns
    -------
    list of TaskOutcome
        In the order of ``tasks``. A task lost with two workers comes back as an error
        (``KilledWorker``); the others are unaffected.
    """
    distributed = _require()
    tag = uuid.uuid4().hex[:8]
    tasks = list(tasks)
    futures: dict[int, Any] = {}
    index: dict[str, int] = {}
    queue: list[int] = []  # not yet submitted, in the order they start
    done = distributed.as_completed(loop=client.loop)
    seen_workers: set[str] = set()

    def worker_threads() -> int:
        with contextlib.suppress(Exception):
            threads_of = client.nthreads()
            seen_workers.update(threads_of)
            return int(sum(threads_of.values()))
        return 0

    slots = worker_threads()

    def fill() -> None:
        # As many tasks in flight as the workers have threads (all of them while there are
        # no workers yet): the rest wait here, in order, and go to the first worker free.
        while queue and (slots <= 0 or len(futures) < slots):
            i = queue.pop(0)
            t = tasks[i]
            fut = client.submit(_execute, t.fn, t.args, t.kwargs, numba_threads, tag,
                                key=f"nmbc-{_slug(t.label)}-{tag}-{i}", pure=False,
                                priority=t.priority)  # fmt: skip
            futures[i] = fut
            index[fut.key] = i
            done.add(fut)

    def enqueue(first: int) -> None:
        queue.extend(range(first, len(tasks)))
        queue.sort(key=lambda i: (-tasks[i].priority, i))
        fill()

    enqueue(0)
    if more is not None:
        try:
            extra = list(more())
        except BaseException:
            client.cancel(list(futures.values()))
            raise
        n0 = len(tasks)
        tasks += extra
        enqueue(n0)
    allowed = numba_threads
    results: list[TaskOutcome | None] = [None] * len(tasks)
    seen: set[tuple[str, str]] = set()
    for fut in done:
        i = index[fut.key]
        key = fut.key
        if fut.status == "finished":
            raw = fut.result()
        else:
            exc = fut.exception()
            name = type(exc).__name__
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else name
            if name == "KilledWorker":
                text = f"workers died {ALLOWED_FAILURES + 1} times while running it (last: {text})"
            raw = {"ok": False, "error": text, "type": name, "exit_code": 1, "lost": True}
        fut.release()  # the result lives here now: a worker that dies later loses nothing
        del futures[i]
        slots = worker_threads()
        fill()
        lost = _lost_keys(client, sorted(seen_workers))
        out = TaskOutcome(
            label=tasks[i].label,
            ok=bool(raw["ok"]),
            value=raw.get("value"),
            error=raw.get("error"),
            error_type=raw.get("type"),
            exit_code=int(raw.get("exit_code", 0)),
            retried=key in lost or bool(raw.get("lost")),
            worker=raw.get("worker"),
            seconds=float(raw.get("seconds", 0.0)),
            details=raw.get("details", ""),
            threads=int(raw.get("threads", numba_threads)),
        )
        results[i] = out
        left = sum(r is None for r in results)
        if shared_cores is not None and not queue and 0 < left < slots:
            # Idle workers' cores to the tasks still running (they share the machine).
            k = max(numba_threads, int(shared_cores) // left)
            if k > allowed:
                allowed = k
                with contextlib.suppress(Exception):
                    client.run(allow_threads, tag, k, on_error="ignore")
        for name, text in raw.get("warnings", ()):
            if (name, text) not in seen:  # the same warning from every member: once
                seen.add((name, text))
                logging.getLogger(name).warning("%s", text)
        if out.retried:
            log.warning("task %s was running on a worker that died; it ran again", out.label)
        if on_done is not None:
            on_done(i, out)
    if allowed > numba_threads:
        with contextlib.suppress(Exception):
            client.run(forget_threads, tag, on_error="ignore")
    return [r for r in results if r is not None]


def submit_task(client: Any, task: Task, numba_threads: int = 1) -> Any:
    """Submit one task without waiting (a :class:`distributed.Future`; see :func:`task_outcome`).

    For work that runs beside a caller that must not block (online calibration): the caller
    checks ``future.done()`` and collects the outcome when it is.
    """
    _require()
    key = f"nmbc-{_slug(task.label)}-{uuid.uuid4().hex[:8]}"
    return client.submit(_execute, task.fn, task.args, task.kwargs, numba_threads, key=key,
                         pure=False)  # fmt: skip


def task_outcome(future: Any, label: str) -> TaskOutcome:
    """The :class:`TaskOutcome` of a finished :func:`submit_task` future (its errors as data)."""
    if future.status == "finished":
        raw = future.result()
    else:
        exc = future.exception()
        name = type(exc).__name__
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else name
        raw = {"ok": False, "error": text, "type": name, "exit_code": 1, "lost": True}
    future.release()
    for name, text in raw.get("warnings", ()):
        logging.getLogger(name).warning("%s", text)
    return TaskOutcome(
        label=label,
        ok=bool(raw["ok"]),
        value=raw.get("value"),
        error=raw.get("error"),
        error_type=raw.get("type"),
        exit_code=int(raw.get("exit_code", 0)),
        retried=bool(raw.get("lost")),
        worker=raw.get("worker"),
        seconds=float(raw.get("seconds", 0.0)),
        details=raw.get("details", ""),
    )


def raise_failed(outcomes: Sequence[TaskOutcome], what: str) -> None:
    """Raise the first failed outcome as an nmbc error of its kind (a bug as RuntimeError)."""
    import nmbc.errors as errors

    for o in outcomes:
        if o.ok:
            continue
        cls = getattr(errors, o.error_type or "", None)
        msg = f"{what} {o.label}: {o.error}"
        if o.exit_code == 1 and not o.retried:
            raise RuntimeError(f"{msg}\n{o.details}")
        if isinstance(cls, type) and issubclass(cls, NmbcError) and cls is not errors.DataError:
            err = cls.__new__(cls)
            Exception.__init__(err, msg)
            raise err
        if cls is errors.DataError:
            raise errors.DataError(msg)
        err = NmbcError(msg)
        err.exit_code = 4  # the cluster lost the task: a runtime failure
        raise err


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)[:40] or "task"
