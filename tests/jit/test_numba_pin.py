"""numba is pinned to the range ``nmbc._cache`` was tested with, and the lock agrees.

``nmbc._cache`` subclasses ``numba.core.caching``; a numba outside the tested range could move
those classes. The references are the files themselves: ``pyproject.toml``'s requirement,
``constraints.txt``'s locked version and the installed numba.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numba
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[2]


def _numba_requirement() -> Requirement:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (req,) = [Requirement(d) for d in deps if Requirement(d).name == "numba"]
    return req


def test_numba_has_an_upper_bound_and_the_lock_and_the_install_are_inside():
    req = _numba_requirement()
    assert any(s.operator in ("<", "<=", "==", "~=") for s in req.specifier), req
    locked = [
        line.split("==")[1].strip()
        for line in (ROOT / "constraints.txt").read_text().splitlines()
        if line.startswith("numba==")
    ]
    assert len(locked) == 1 and Version(locked[0]) in req.specifier, (locked, req)
    assert Version(numba.__version__) in req.specifier, (numba.__version__, req)


def test_the_cache_classes_nmbc_builds_on_exist():
    from numba.core import caching

    from nmbc import _cache

    assert issubclass(_cache.KernelCache, caching.FunctionCache)
    assert [c.__name__ for c in _cache._locator_classes()] == [
        "UserProvidedCacheLocator",
        "InTreeCacheLocator",
        "UserWideCacheLocator",
    ]
