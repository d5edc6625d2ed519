"""numba's cache of nmbc's kernels cannot go stale (``nmbc._cache``).

The reference is what the code on disk computes: a copy of the package in a temporary folder
runs a compiled caller, ``runtime/_command.py``'s ``command_tick`` (the 1 kHz command: ratio ×
the estimate, limited), in a fresh process so that numba writes its cache; then a callee in
ANOTHER file, ``control/_kernels.py``'s ``_assistance_step``, is edited (it doubles its input
torque) and a new process must compute the doubled command without any manual delete. With
numba's own cache (a stamp of the caller's file only) the second process loads the caller's
old machine code, with the old callee inside, and prints the old command.

numba's own counters (``dispatcher.stats``: cache hits and misses) show that an unchanged
package reuses the cache: no recompilation, and the index files stay where ``NUMBA_CACHE_DIR``
says.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"

# One tick of one side: support ratio 0.5, limit 40 N·m, no rate limit that binds, estimate
# 10 N·m two ms old. The command is 0.5 × 10 = 5 N·m (10 N·m once the callee doubles it).
PROBE = r"""
import json, numpy as np
from nmbc.runtime import _command as cmdk
from nmbc.control import _kernels as ck
a_p = np.zeros(1, dtype=ck.ASSISTANCE)
a_p["ratio"], a_p["limit"], a_p["rate"], a_p["max_age"], a_p["dt"] = 0.5, 40.0, 1e6, 1.0, 1e-3
a_s = np.zeros(1, dtype=ck.ASSISTANCE_STATE)
cmd = np.zeros(1)
est = np.array([10.0])
cmdk.command_tick(1.002, est, 1.0, True, False, False, a_p, a_s, 40.0, 1e6, np.zeros(1), cmd)
st = cmdk.command_tick.stats
print(json.dumps({"command": float(cmd[0]), "hits": sum(st.cache_hits.values()),
                  "misses": sum(st.cache_misses.values()), "cache_path": st.cache_path}))
"""


def _copy_package(tmp: Path) -> Path:
    dst = tmp / "src"
    shutil.copytree(
        SRC / "nmbc", dst / "nmbc", ignore=shutil.ignore_patterns("__pycache__", "data")
    )
    return dst


def _probe(src: Path, cache: Path | None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHON"))}
    env["PYTHONPATH"] = str(src)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    res = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=300
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def _double_the_torque(kernels: Path) -> None:
    """Insert ``torque = 2.0 * torque`` as the first statement of ``_assistance_step``."""
    text = kernels.read_text()
    tree = ast.parse(text)
    func = next(
        n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "_assistance_step"
    )
    first = func.body[1] if isinstance(func.body[0], ast.Expr) else func.body[0]  # after doc
    lines = text.splitlines(keepends=True)
    indent = " " * first.col_offset
    lines.insert(first.lineno - 1, f"{indent}torque = 2.0 * torque  # edited by the test\n")
    kernels.write_text("".join(lines))


@pytest.mark.slow
def test_editing_a_callee_in_another_file_recompiles_the_caller(tmp_path):
    src = _copy_package(tmp_path)
    cache = tmp_path / "numba-cache"
    first = _probe(src, cache)
    assert first["command"] == 5.0
    assert first["misses"] == 1 and first["hits"] == 0  # compiled, and written to the cache
    again = _probe(src, cache)
    assert again == {**first, "hits": 1, "misses": 0}  # unchanged package: loaded, not compiled

    _double_the_torque(src / "nmbc" / "control" / "_kernels.py")
    edited = _probe(src, cache)
    assert edited["command"] == 10.0  # the new callee, inside the (unchanged) caller
    assert edited["misses"] == 1
    assert _probe(src, cache)["hits"] == 1  # and that is cached in turn

    # NUMBA_CACHE_DIR is where the index files went, not the copy's __pycache__.
    assert Path(first["cache_path"]).is_relative_to(cache)
    assert list(cache.rglob("_command.command_tick-*.nbi"))
    assert not list((src / "nmbc").rglob("*.nbi"))


@pytest.mark.slow
def test_clear_numba_cache_deletes_the_kernels_and_they_compile_again(tmp_path):
    src = _copy_package(tmp_path)
    _probe(src, None)  # the in-tree cache: __pycache__ beside the sources
    assert list((src / "nmbc" / "runtime" / "__pycache__").glob("_command.*.nbi"))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHON"))}
    env["PYTHONPATH"] = str(src)
    res = subprocess.run(
        [sys.executable, "-c", "import nmbc; print(len(nmbc.clear_numba_cache()))"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert int(res.stdout) >= 4  # index + data of command_tick and _assistance_step at least
    assert not list((src / "nmbc").rglob("*.nb[ic]"))
    assert _probe(src, None)["misses"] == 1


def test_a_kernel_outside_the_stamped_files_is_refused(tmp_path):
    """A kernel in a file the stamp does not cover could go stale: it is an error."""
    src = _copy_package(tmp_path)
    (src / "nmbc" / "stray.py").write_text(
        "from nmbc._numba import jit\n\n\n@jit\ndef f(x):\n    return x + 1.0\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHON"))}
    env["PYTHONPATH"] = str(src)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "c")
    res = subprocess.run(
        [sys.executable, "-c", "from nmbc.stray import f; f(1.0)"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert res.returncode != 0
    assert "stray.py" in res.stderr and "_kernels.py" in res.stderr
