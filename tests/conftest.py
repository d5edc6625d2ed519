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
# The commands' workload compiles each kernel for one signature (tests/jit/test_signatures.py
# asserts it). Tests also call kernels through their public API in other ways on purpose
# (read-only arrays from Geometry.packed(), an optional argument omitted), so the whole session
# only reports, at its end, the kernels compiled for more than one signature (per xdist worker,
# collected by the controller): a new entry there is worth a look, not a failure.
_SIGNATURES: dict[str, list[str]] = {}


def _multi_signatures() -> dict[str, list[str]]:
    import sys

    jit = sys.modules.get("nmbc._numba")
    if jit is None or not jit.numba_loaded():
        return {}
    return {k: sorted(map(str, v)) for k, v in jit.signatures().items() if len(v) > 1}


def _merge(found: dict[str, list[str]]) -> None:
    for k, v in found.items():
        _SIGNATURES[k] = sorted({*_SIGNATURES.get(k, []), *v})


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:  # xdist controller: a worker's findings
    import json

    _merge(json.loads(getattr(node, "workeroutput", {}).get("nmbc_signatures", "{}")))


def pytest_sessionfinish(session, exitstatus) -> None:
    import json

    found = _multi_signatures()
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:  # an xdist worker: the controller reports
        workeroutput["nmbc_signatures"] = json.dumps(found)
        return
    _merge(found)


def pytest_terminal_summary(terminalreporter) -> None:
    if not _SIGNATURES:
        return
    terminalreporter.section("kernels compiled for more than one signature in this session")
    for name, sigs in sorted(_SIGNATURES.items()):
        terminalreporter.write_line(f"{name}:")
        for s in sigs:
            terminalreporter.write_line(f"    {s}")
