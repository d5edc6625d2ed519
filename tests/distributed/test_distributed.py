"""``nmbc.distributed``: connecting, and what comes back from tasks on a real LocalCluster."""

from __future__ import annotations

import math
import socket
import time

import pytest

from nmbc.distributed import Task, dask_client, raise_failed, run_tasks
from nmbc.errors import ConfigError, NmbcError


def _closed_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_is_one_line_within_the_timeout() -> None:
    pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{_closed_port()}"
    t0 = time.monotonic()
    with pytest.raises(ConfigError) as err, dask_client(address, connect_timeout=1.5):
        pass
    elapsed = time.monotonic() - t0
    msg = str(err.value)
    assert f"cannot reach the Dask scheduler at {address} within 1.5 s" in msg
    assert "\n" not in msg
    assert elapsed < 1.5 + 3.0  # the timeout, plus the client's own set-up on a busy machine


@pytest.mark.parametrize(
    ("kw", "pattern"),
    [
        ({"scheduler": "localhost:8786"}, r"not a Dask scheduler address \(tcp://HOST:PORT"),
        ({"scheduler": "tcp://host"}, r"not a Dask scheduler address"),
        ({"workers": 0}, r"--workers must be >= 1"),
        ({"scheduler": "tcp://127.0.0.1:8786", "workers": 2}, r"--workers sets up a local"),
        ({"scheduler": "tcp://127.0.0.1:8786", "connect_timeout": 0}, r"--connect-timeout"),
    ],
)
def test_bad_cluster_options_are_refused(kw, pattern) -> None:
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError, match=pattern), dask_client(**kw):
        pass


def test_the_environment_names_the_scheduler(monkeypatch) -> None:
    pytest.importorskip("distributed")
    monkeypatch.setenv("NMBC_DASK_SCHEDULER", f"tcp://127.0.0.1:{_closed_port()}")
    with (
        pytest.raises(ConfigError, match="cannot reach the Dask scheduler"),
        dask_client(connect_timeout=1.0),
    ):
        pass


def test_each_task_comes_back_with_its_value_or_its_error(dask_client) -> None:
    from nmbc.io.trial import load_trial

    tasks = [
        Task("root", math.sqrt, (16.0,)),
        Task("missing trial", load_trial, ("/nonexistent/walk99",)),
        Task("bug", math.sqrt, ("sixteen",)),
        Task("root2", math.sqrt, (25.0,)),
    ]
    seen = []
    out = run_tasks(dask_client, tasks, on_done=lambda i, o: seen.append(i))
    assert sorted(seen) == [0, 1, 2, 3]
    assert [o.label for o in out] == ["root", "missing trial", "bug", "root2"]
    assert out[0].ok and out[0].value == 4.0 and out[3].value == 5.0
    assert out[0].worker.startswith("tcp://127.0.0.1:")
    bad = out[1]
    assert not bad.ok and bad.exit_code == 2 and "/nonexistent/walk99" in bad.error
    assert bad.error_type in ("DataError", "ConfigError") and not bad.retried
    bug = out[2]
    assert bug.exit_code == 1 and bug.error.startswith("TypeError") and "Traceback" in bug.details
    with pytest.raises(NmbcError, match=r"ensemble missing trial: .*walk99") as e:
        raise_failed(out[:2], "ensemble")
    assert e.value.exit_code == 2
    with pytest.raises(RuntimeError, match="ensemble bug: TypeError"):
        raise_failed([out[2]], "ensemble")


def test_the_first_task_by_priority_starts_first_and_the_rest_go_to_the_free_worker(
    dask_client,
) -> None:
    # A long task listed last but with the highest priority, and short ones: the long one
    # starts at once, and every short one runs on the other worker (each is submitted when a
    # worker is free, so none waits behind the long one).
    tasks = [Task(f"short {i}", time.sleep, (0.3,)) for i in range(4)]
    tasks.append(Task("long", time.sleep, (2.5,), priority=1))
    started = []
    out = run_tasks(dask_client, tasks, on_done=lambda i, o: started.append(i))
    assert all(o.ok for o in out)
    assert started[-1] == 4  # the long one ends last
    long_worker = out[4].worker
    assert all(o.worker != long_worker for o in out[:4]), [o.worker for o in out]


def test_more_tasks_join_the_queue_after_the_first(dask_client) -> None:
    calls = []

    def more():
        calls.append("more")
        return [Task("third", math.sqrt, (9.0,))]

    out = run_tasks(dask_client, [Task("a", math.sqrt, (1.0,)), Task("b", math.sqrt, (4.0,))],
                    more=more)  # fmt: skip
    assert calls == ["more"]
    assert [o.label for o in out] == ["a", "b", "third"]
    assert [o.value for o in out] == [1.0, 2.0, 3.0]


def test_a_task_takes_the_threads_the_client_allows() -> None:
    # On a worker, a task adopts more numba threads once the client allows them (idle
    # workers' cores); never fewer, and nothing outside a task.
    numba = pytest.importorskip("numba")
    from nmbc import distributed as dd
    from nmbc import distributed_threads as dt

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread here")
    assert dd.adopt_threads() >= 1  # outside a task: unchanged

    def task() -> tuple[int, int, int]:
        before = numba.get_num_threads()
        dt.allow_threads("run-x", 2)
        now = dd.adopt_threads()
        return before, now, numba.get_num_threads()

    try:
        raw = dd._execute(task, (), {}, 1, "run-x")
    finally:
        dt.forget_threads("run-x")
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert raw["ok"] and raw["value"] == (1, 2, 2) and raw["threads"] == 2


def test_the_cluster_shares_this_machines_cores(dask_client) -> None:
    import os

    from nmbc.distributed import local_cores

    assert local_cores(dask_client) == os.cpu_count()


@pytest.mark.slow
def test_a_killed_worker_is_reported_after_a_broadcast_scatter(dask_client) -> None:
    # distributed 2026.11 logs scatter(broadcast=True) as an event the scheduler cannot send
    # on its "all" topic; the task lost with the killed worker must still say it was retried.
    import os
    import signal
    import threading

    shared = dask_client.scatter([list(range(1000))], broadcast=True, hash=False)
    box: dict = {}
    t = threading.Thread(
        target=lambda: box.update(out=run_tasks(dask_client, [Task("nap", time.sleep, (4.0,))])),
        daemon=True,
    )
    t.start()
    killed = None
    deadline = time.monotonic() + 60
    while killed is None and time.monotonic() < deadline and t.is_alive():
        for worker, keys in dask_client.processing().items():
            if any(str(k).startswith("nmbc-nap-") for k in keys):
                time.sleep(0.5)
                pid = dask_client.run(os.getpid, workers=[worker])[worker]
                os.kill(pid, signal.SIGKILL)
                killed = worker
                break
        time.sleep(0.05)
    t.join(timeout=120)
    shared[0].release()
    assert killed is not None, "the task was never seen running"
    (out,) = box["out"]
    assert out.ok and out.retried and out.worker != killed
