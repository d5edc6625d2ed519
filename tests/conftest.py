"""Shared fixtures: where the shared data lives, and skips with a clear reason when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

from shared_data import GAIT2392, LOWERLIMB, REFERENCE, ROOT, SHARED, need  # noqa: F401


@pytest.fixture
def lowerlimb() -> Path:
    return need(LOWERLIMB)


@pytest.fixture
def walk36() -> Path:
    return need(LOWERLIMB / "walk36")


@pytest.fixture
def walk45() -> Path:
    return need(LOWERLIMB / "walk45")


@pytest.fixture
def reference() -> Path:
    return need(REFERENCE)


@pytest.fixture
def gait2392() -> Path:
    return need(GAIT2392)


# ---- one compiled signature per kernel --------------------------------------------------------
# Every call site passes the same dtypes and layouts, so numba compiles each kernel once (a
# second signature is a second compilation of seconds for a user). At the end of the session
# (of each xdist worker, collected by the controller) any kernel with more than one signature
# is listed and the session fails.
_SIGNATURES: dict[str, list[str]] = {}


def _multi_signatures() -> dict[str, list[str]]:
    import sys

    jit = sys.modules.get("nmbc._numba")
    if jit is None or not jit.numba_loaded():
        return {}
    return {k: sorted(map(str, v)) for k, v in jit.signatures().items() if len(v) > 1}


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:  # xdist controller: a worker's findings
    import json

    for k, v in json.loads(getattr(node, "workeroutput", {}).get("nmbc_signatures", "{}")).items():
        _SIGNATURES[k] = sorted({*_SIGNATURES.get(k, []), *v})


def pytest_sessionfinish(session, exitstatus) -> None:
    import json

    found = _multi_signatures()
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:  # an xdist worker: the controller reports
        workeroutput["nmbc_signatures"] = json.dumps(found)
        return
    for k, v in found.items():
        _SIGNATURES[k] = sorted({*_SIGNATURES.get(k, []), *v})
    if _SIGNATURES and session.exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter) -> None:
    if not _SIGNATURES:
        return
    terminalreporter.section("kernels compiled for more than one signature")
    for name, sigs in sorted(_SIGNATURES.items()):
        terminalreporter.write_line(f"{name}:")
        for s in sigs:
            terminalreporter.write_line(f"    {s}")
