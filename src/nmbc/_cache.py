"""numba's on-disk cache for nmbc's kernels, keyed so that it cannot go stale.

numba keys a cached function by the source file that defines it (a hash of that one file) and
the function's own bytecode. A compiled caller contains its callees' machine code, so after an
edit of a callee in another file (``muscle/_kernels.py`` called from ``model/_kernels.py`` or
``runtime/_command.py``) numba would load the caller's old code, with the old callee in it.
:class:`KernelCache` adds to numba's stamp a hash of the source of EVERY nmbc kernel module
(:data:`KERNEL_FILES`, as PyTensor keys its cache by the sources of all its C code) and of the
versions numba's own key leaves out (llvmlite, numpy): any edit of any kernel, an update of
nmbc or a checkout of another branch recompiles every kernel once, instead of running old
physics. Only the stamp changes; where the cache lives is numba's choice (``NUMBA_CACHE_DIR``
if set, else ``__pycache__`` beside the source, else the user's cache folder).

:func:`clear_numba_cache` (``nmbc.clear_numba_cache()``) deletes nmbc's cached kernels.

This relies on numba's caching classes (``numba.core.caching``), so ``pyproject.toml`` pins
numba to the range it is tested with; ``tests/test_cache.py`` checks the whole behaviour on a
copy of the package.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
from pathlib import Path
from typing import Any

from numba.core import caching
from numba.core import config as numba_config

__all__ = [
    "KERNEL_FILES",
    "KernelCache",
    "cache_dirs",
    "cache_location",
    "clear_numba_cache",
    "package_stamp",
]

PACKAGE_DIR = Path(__file__).resolve().parent


def _kernel_files() -> tuple[Path, ...]:
    """Every file whose source compiled code depends on: each ``_kernels.py`` and ``_layout.py``,
    the command loop,
    and the files that decide how kernels are compiled and cached."""
    files = set(PACKAGE_DIR.glob("**/_kernels.py")) | set(PACKAGE_DIR.glob("**/_layout.py"))
    files |= {PACKAGE_DIR / "runtime" / "_command.py", PACKAGE_DIR / "_numba.py", Path(__file__)}
    return tuple(sorted(p.resolve() for p in files if p.is_file()))


#: The files hashed into every kernel's cache stamp (found once, at import).
KERNEL_FILES: tuple[Path, ...] = _kernel_files()


@functools.cache
def package_stamp() -> str:
    """SHA-256 over the kernel files (path inside the package and bytes) and the versions of
    numba, llvmlite and numpy."""
    h = hashlib.sha256()
    for name in ("numba", "llvmlite", "numpy"):
        try:
            version = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:  # pragma: no cover - always installed
            version = "?"
        h.update(f"{name}={version}\n".encode())
    for path in KERNEL_FILES:
        h.update(path.relative_to(PACKAGE_DIR).as_posix().encode() + b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _check_covered(source: str) -> None:
    path = Path(source).resolve()
    if PACKAGE_DIR in path.parents and path not in KERNEL_FILES:
        # A kernel in a file the stamp does not cover could go stale again: refuse it.
        raise RuntimeError(
            f"{path}: nmbc kernels live in '_kernels.py' or '_layout.py' files (or "
            "runtime/_command.py); "
            "a kernel elsewhere would escape nmbc._cache's stamp (add the file to _kernel_files)"
        )


class _StampedLocator:
    """numba's locator for the function, with the package stamp added to its source stamp."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def get_source_stamp(self) -> Any:
        return (self._inner.get_source_stamp(), package_stamp())


class _KernelCacheImpl(caching.CompileResultCacheImpl):
    def __init__(self, py_func: Any) -> None:
        super().__init__(py_func)
        _check_covered(self._locator._py_file)
        self._locator = _StampedLocator(self._locator)


class KernelCache(caching.FunctionCache):
    """numba's ``FunctionCache`` (same files, same places) with the package-wide stamp."""

    _impl_class = _KernelCacheImpl


def _locator_classes() -> list[type]:
    # The locators numba tries for a plain source file, in its order (NUMBA_CACHE_DIR first).
    names = ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")
    return [getattr(caching, n) for n in names if hasattr(caching, n)]


def _probe() -> None:  # a function for the locators' constructors (they read its line number)
    pass


def _dirs(source: Path) -> list[Path]:
    """Every folder numba may use for the kernels of ``source``, in numba's order."""
    out = []
    for cls in _locator_classes():
        if cls.__name__.startswith("UserProvided") and not numba_config.CACHE_DIR:
            continue
        out.append(Path(cls(_probe, str(source)).get_cache_path()))
    return out


def cache_dirs() -> list[Path]:
    """Where numba caches nmbc's kernels now: ``NUMBA_CACHE_DIR``'s folders if it is set, else
    ``__pycache__`` beside each kernel file if writable, else the user's cache folder."""
    out: list[Path] = []
    for source in KERNEL_FILES:
        for path in _dirs(source):
            probe = path if path.exists() else path.parent
            if os.access(probe, os.W_OK):  # numba takes the first folder it can write
                if path not in out:
                    out.append(path)
                break
    return out


def cache_location() -> str:
    """One line for people: where the compiled kernels are kept."""
    if numba_config.CACHE_DIR:
        return f"NUMBA_CACHE_DIR ({numba_config.CACHE_DIR})"
    dirs = cache_dirs()
    if dirs and all(d.name == "__pycache__" and PACKAGE_DIR in d.parents for d in dirs):
        return f"__pycache__ folders beside nmbc's sources ({PACKAGE_DIR})"
    return ", ".join(map(str, dirs))


def clear_numba_cache() -> list[Path]:
    """Delete every cached compilation of nmbc's kernels; returns the files deleted.

    Never needed for correctness (the cache key covers every kernel source); useful to free
    disk space or to measure a first run. Looks wherever numba may have put them:
    ``NUMBA_CACHE_DIR`` when set, ``__pycache__`` beside each kernel file, the user's cache.
    """
    stems = {p.stem for p in KERNEL_FILES}
    removed: list[Path] = []
    folders = {d for source in KERNEL_FILES for d in _dirs(source) if d.is_dir()}
    for folder in sorted(folders):
        for entry in folder.iterdir():
            stem, _, rest = entry.name.partition(".")
            if stem in stems and entry.suffix in (".nbi", ".nbc") and rest:
                try:
                    entry.unlink()
                except FileNotFoundError:  # another process removed it first
                    continue
                removed.append(entry)
    return removed
