"""Each kernel is compiled for one signature by the commands' workload (``nmbc warmup``).

A second signature of a kernel (an int where a float was passed before, an F-ordered or sliced
array, a literal argument in compiled code) is a second compilation of seconds, paid by users at
their first run. ``nmbc._warmup`` drives the same code as ``nmbc estimate``, ``run`` and
``calibrate``; in a fresh process (no other test's calls) with an EMPTY numba cache, every kernel
it touches must end with exactly one signature. The empty cache matters: a caller loaded from
the cache does not type its callees, so a callee's second signature would go unseen. This is
the one test that compiles everything (minutes): the feature's end-to-end check.
(``tests/conftest.py`` lists, after each test session, the kernels the tests compiled more than
once: tests also use the kernels' public API in other ways on purpose.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"

PROBE = r"""
import json
from nmbc import _numba
from nmbc._warmup import PARTS, warmup
report = warmup(PARTS)
sigs = {k: [str(s) for s in v] for k, v in _numba.signatures().items()}
print(json.dumps({"signatures": sigs, "skipped": report.skipped}))
"""


@pytest.mark.slow
def test_every_kernel_the_commands_use_has_one_signature(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(SRC), NUMBA_CACHE_DIR=str(tmp_path / "empty-cache"))
    res = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=1800
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    sigs = out["signatures"]
    # The workload reaches the kernels of every stage the commands use.
    for name in (
        "nmbc.geometry._kernels._evaluate_frames",
        "nmbc.muscle._kernels._estimate_muscles",
        "nmbc.model._kernels._frame",
        "nmbc.model._kernels._ensemble_frame",
        "nmbc.emg._kernels._chain_block",
        "nmbc.control._kernels._closed_loop_tick",
        "nmbc.runtime._kernels._check_chunk",
        "nmbc.runtime._command.command_loop",
    ):
        assert name in sigs, f"{name} not compiled by the warm-up ({out['skipped']})"
    assert any(k.startswith("nmbc.calibration._kernels.") for k in sigs)
    multi = {k: v for k, v in sigs.items() if len(v) != 1}
    assert not multi, json.dumps(multi, indent=1)
