"""pytest plugin: how close each test's numeric comparisons come to their tolerance.

Run ``PYTHONPATH=. pytest -p tools.tolerance_margins`` from the repository root; at the end it
writes, per test, the largest ratio |actual − expected| / tolerance seen in a ``pytest.approx``
or ``numpy.testing.assert_allclose`` (to ``NMBC_MARGIN_OUT``). A ratio above 0.1 means the
tolerance is within 10× of the observed difference: the comparison is fragile if the reference's
own error is that large (issue 22's failure had a ratio of ~1). Written for audits, not for CI.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict

import numpy as np
import numpy.testing

try:  # pytest ≥ 9 keeps approx in its own module
    from _pytest import approx as python_api
except ImportError:  # pragma: no cover - older pytest
    from _pytest import python_api

_worst: dict[str, float] = defaultdict(float)
_current = ["<collection>"]
_orig_allclose = numpy.testing.assert_allclose
_orig_eq = python_api.ApproxScalar.__eq__


def _record(ratio: float) -> None:
    if math.isfinite(ratio):
        key = _current[0]
        _worst[key] = max(_worst[key], ratio)


def _allclose(actual, desired, rtol=1e-7, atol=0, equal_nan=True, err_msg="", verbose=True, **kw):
    try:
        a = np.asarray(actual, dtype=float)
        d = np.asarray(desired, dtype=float)
        tol = atol + rtol * np.abs(d)
        diff, tol = np.broadcast_arrays(np.abs(a - d), tol)
        ok = np.isfinite(diff) & (tol > 0)
        if ok.any():
            _record(float(np.max(diff[ok] / tol[ok])))
    except (TypeError, ValueError, IndexError):
        pass
    return _orig_allclose(actual, desired, rtol=rtol, atol=atol, equal_nan=equal_nan,
                          err_msg=err_msg, verbose=verbose, **kw)  # fmt: skip


def _approx_eq(self, actual) -> bool:
    try:
        tol = self.tolerance
        if tol > 0 and isinstance(actual, (int, float, np.floating)):
            _record(abs(float(actual) - float(self.expected)) / tol)
    except (TypeError, ValueError, AttributeError):
        pass
    return _orig_eq(self, actual)


numpy.testing.assert_allclose = _allclose
python_api.ApproxScalar.__eq__ = _approx_eq


def pytest_runtest_setup(item) -> None:
    _current[0] = item.nodeid


def pytest_sessionfinish(session) -> None:
    threshold = float(os.environ.get("NMBC_MARGIN_THRESHOLD", "0.1"))
    rows = sorted(((r, k) for k, r in _worst.items() if r >= threshold), reverse=True)
    path = os.environ.get("NMBC_MARGIN_OUT", "tolerance_margins.txt")
    with open(path, "a", encoding="utf-8") as out:
        for ratio, key in rows:
            out.write(f"{ratio:10.3g}  {key}\n")
