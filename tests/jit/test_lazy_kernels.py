"""Kernels are handed to numba at the first kernel call, not at import (``nmbc._numba``).

The references are ``sys.modules`` (numba imported or not) and object identity: after the first
call every module global that named a kernel, in its own module and in the modules that
imported it (``from ... import _model_step``), is the one numba dispatcher, so that
compiled callers resolve their callees as numba expects.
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
import json, sys
from nmbc.runtime import _command as cmdk
from nmbc.model import _kernels as mk
from nmbc.muscle import _kernels as kern
from nmbc import _numba
assert "nmbc.emg._kernels" not in sys.modules
before = {"numba": "numba" in sys.modules, "loaded": _numba.numba_loaded(),
          "type": type(mk._model_step_packed).__name__,
          "doc": bool(kern._model_step.__doc__), "name": kern._model_step.__name__}
kern._activation(0.5, -1.0)  # the first call of any kernel
from numba.core.registry import CPUDispatcher
after = {
    "numba": "numba" in sys.modules, "loaded": _numba.numba_loaded(),
    "same_step": mk._model_step is kern._model_step,
    "same_frame": cmdk._model_frame is mk._frame,
    "dispatchers": all(isinstance(getattr(m, n), CPUDispatcher) for m, n in
                       [(mk, "_frame"), (kern, "_model_step"), (cmdk, "command_loop"),
                        (mk, "_model_step_packed"), (kern, "_elastic_length")]),
}
import nmbc.emg._kernels as ek  # first imported now: a dispatcher from the start
after["late"] = isinstance(ek._chain_block, CPUDispatcher)
print(json.dumps({"before": before, "after": after}))
"""


def test_numba_is_imported_at_the_first_call_and_every_global_is_swapped(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(SRC), NUMBA_CACHE_DIR=str(tmp_path))
    res = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=300
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    b, a = out["before"], out["after"]
    assert b == {"numba": False, "loaded": False, "type": "LazyKernel", "doc": True,
                 "name": "_model_step"}  # fmt: skip
    assert a == {"numba": True, "loaded": True, "same_step": True, "same_frame": True,
                 "dispatchers": True, "late": True}  # fmt: skip


BLAS_PROBE = r"""
import json, sys
import numpy as np
from nmbc.muscle import _kernels as kern
kern._activation(0.5, -1.0)  # the first kernel call: numba loads its CPU target
out = {"linalg_at_first_call": "scipy.linalg" in sys.modules,
       "blas": "scipy.linalg.cython_blas" in sys.modules}
from numba import njit

@njit(cache=False)
def solve_dot(a, b):  # numba's BLAS and LAPACK paths (function pointers of cython_blas/lapack)
    return np.linalg.solve(a, b), np.dot(b, b)

a = np.array([[4.0, 1.0], [2.0, 3.0]]); b = np.array([1.0, 2.0])
x, d = solve_dot(a, b)
import scipy.linalg  # the ordinary, whole package afterwards
out["numba"] = [x.tolist(), d]
out["scipy"] = [scipy.linalg.solve(a, b).tolist(), float(scipy.linalg.blas.ddot(b, b))]
out["has_solve"] = hasattr(scipy.linalg, "solve_banded")
print(json.dumps(out))
"""


def test_the_first_kernel_call_loads_numbas_blas_without_scipy_linalg(tmp_path):
    """numba's CPU target needs scipy's cython_blas/cython_lapack, not ``scipy.linalg``'s
    ``__init__`` (0.2–0.5 s); BLAS and LAPACK calls in kernels still work (reference: scipy's own
    solve and ddot), and a later ``import scipy.linalg`` is the whole package."""
    env = dict(os.environ, PYTHONPATH=str(SRC), NUMBA_CACHE_DIR=str(tmp_path))
    res = subprocess.run(
        [sys.executable, "-c", BLAS_PROBE], capture_output=True, text=True, env=env, timeout=300
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["linalg_at_first_call"] is False and out["blas"] is True
    assert out["numba"][0] == pytest.approx(out["scipy"][0], rel=1e-14)
    assert out["numba"][1] == out["scipy"][1] == 5.0
    assert out["has_solve"] is True
