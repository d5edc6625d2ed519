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
                        (mk, "_model_step_packed"), (kern, "_elastic_length_inline")]),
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
