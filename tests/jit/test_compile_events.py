"""The first run says what it compiles (``nmbc._numba`` listeners, ``nmbc.cli._compiling``).

The reference for "numba compiled" is numba's own counters (``dispatcher.stats``: a cache miss
is a compilation, a hit a load from the cache): the listener must see a compilation exactly when
numba compiled, and nothing when it loaded the kernel from the cache. The CLI's report is
checked on synthetic events against the lines it must print.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

from rich.console import Console

from nmbc.cli._compiling import CompileReport

SRC = Path(__file__).resolve().parents[2] / "src"

KERNELS = """
from nmbc._numba import jit


@jit
def inner(x):
    return 2.0 * x


@jit
def outer(x):
    return inner(x) + 1.0
"""

PROBE = """
import json
from nmbc import _numba
import probe_kernels as k
seen = []
_numba.add_compile_listener(lambda e, n, d, s, src: seen.append([e, n, d]))
value = k.outer(3.0)
st = k.outer.stats
print(json.dumps({"value": value, "seen": seen, "misses": sum(st.cache_misses.values()),
                  "hits": sum(st.cache_hits.values())}))
"""


def _probe(tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHON"))}
    env["PYTHONPATH"] = f"{SRC}{os.pathsep}{tmp_path}"
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    res = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=300
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_listeners_see_compilations_and_not_cache_loads(tmp_path):
    (tmp_path / "probe_kernels.py").write_text(KERNELS)
    first = _probe(tmp_path)
    assert first["value"] == 7.0 and first["misses"] == 1
    events = [e for e in first["seen"] if e[1].startswith("probe_kernels.")]
    assert events == [
        ["start", "probe_kernels.outer", 0],
        ["start", "probe_kernels.inner", 1],  # the callee, compiled while outer is typed
        ["end", "probe_kernels.inner", 1],
        ["end", "probe_kernels.outer", 0],
    ]
    again = _probe(tmp_path)
    assert again["hits"] == 1 and again["misses"] == 0
    assert again["seen"] == []  # loaded from the cache: nothing to say


def _report(terminal: bool) -> tuple[CompileReport, io.StringIO]:
    buf = io.StringIO()
    return CompileReport(Console(file=buf, force_terminal=terminal, width=200)), buf


def _compile(report, outer, inner, source=""):
    report("start", outer, 0, 0.0, source)
    report("start", inner, 1, 0.0, source)
    report("start", "numba.np.arrayobj.ol_np_empty.<locals>.impl", 2, 0.0, source)  # numba's
    report("end", "numba.np.arrayobj.ol_np_empty.<locals>.impl", 2, 0.1, source)
    report("end", inner, 1, 1.0, source)
    report("end", outer, 0, 2.5, source)


def test_report_off_a_terminal_prints_nothing_and_logs_each_kernel(caplog):
    """Pipes and tests keep stdout clean and an error one line: the kernels go to the log."""
    report, buf = _report(terminal=False)
    with caplog.at_level("INFO", logger="nmbc.compile"):
        _compile(report, "nmbc.model._kernels._frame", "nmbc.muscle._kernels._model_step")
    assert buf.getvalue() == ""
    assert [r.getMessage() for r in caplog.records] == [
        "compiling nmbc.model._kernels._frame (once after an install or update; cached afterwards)",
        "compiled nmbc.model._kernels._frame in 2.5 s",
    ]
    assert report.compiled == [("nmbc.model._kernels._frame", 2.5, 1)]


def test_report_on_a_terminal_ends_with_the_kernel_and_its_time():
    report, buf = _report(terminal=True)
    _compile(report, "nmbc.model._kernels._frame", "nmbc.muscle._kernels._model_step")
    out = buf.getvalue()
    assert "compiled nmbc.model._kernels._frame with 1 callees in 2.5 s" in out


def test_report_of_two_worker_processes_keeps_them_apart():
    report, _ = _report(terminal=False)
    report("start", "nmbc.a._kernels.f", 0, 0.0, "estimate")
    report("start", "nmbc.b._kernels.g", 0, 0.0, "run")
    report("start", "nmbc.b._kernels.h", 1, 0.0, "run")
    report("end", "nmbc.a._kernels.f", 0, 1.0, "estimate")
    report("end", "nmbc.b._kernels.h", 1, 0.5, "run")
    report("end", "nmbc.b._kernels.g", 0, 2.0, "run")
    assert report.compiled == [("nmbc.a._kernels.f", 1.0, 0), ("nmbc.b._kernels.g", 2.0, 1)]
