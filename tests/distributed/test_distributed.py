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
