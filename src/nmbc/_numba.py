"""The ``jit`` decorator every kernel uses: numba flags in one place, numba imported on first use.

``JIT_FLAGS`` hold the project's flags: the on-disk cache on (:mod:`nmbc._cache`, whose key
covers the source of every kernel module, so it cannot go stale), fastmath off so that kernels
agree with their pure-Python references to rounding and NaN checks inside kernels keep working,
and ``nogil`` so that the compiled command loop runs beside Python threads.

Importing numba takes a third of a second and creating its dispatchers more, so ``jit`` does not
import it: it returns a :class:`LazyKernel` that keeps the Python function. The first call of
any kernel (or any use of a dispatcher attribute such as ``signatures``) imports numba once and
turns every kernel defined so far into its numba dispatcher, replacing the module globals that
name them, so that compiled callers resolve their callees to dispatchers as usual. Kernels
defined after that are dispatchers from the start. Commands that never run a kernel (``nmbc
--help``, ``inspect``, ``subject check``) therefore never import numba.

:func:`add_compile_listener` lets the CLI name what numba compiles while it compiles it
(numba's ``numba:compile`` event, which fires only when a signature is not in the cache).
"""

from __future__ import annotations

import functools
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

JIT_FLAGS: dict[str, Any] = {"cache": True, "fastmath": False, "nogil": True}

__all__ = [
    "JIT_FLAGS",
    "LazyKernel",
    "add_compile_listener",
    "jit",
    "kernels",
    "notify",
    "numba_loaded",
    "remove_compile_listener",
    "signatures",
]

_lock = threading.RLock()
_pending: list[LazyKernel] = []  # made before numba was imported, in definition order
_dispatchers: list[Any] = []  # every kernel's numba dispatcher, in definition order
_ready = False  # numba imported and every pending kernel turned into its dispatcher
_listeners: list[CompileListener] = []

#: ``listener(event, name, depth, seconds, source)``: ``event`` is ``"start"`` or ``"end"``,
#: ``name`` the kernel's ``module.qualname``, ``depth`` how many compilations enclose this one
#: (callees are compiled while their caller is typed), ``seconds`` the compilation's duration
#: (``"end"``), ``source`` ``""`` for this process or the name of a worker process that
#: reported it (:func:`notify`; ``nmbc warmup`` compiles in several processes).
CompileListener = Callable[[str, str, int, float, str], None]


class LazyKernel:
    """A kernel before numba is imported: the Python function and its flags.

    Calling it, or reading any dispatcher attribute, imports numba and turns every pending
    kernel into its dispatcher (:func:`_materialize`); the call then goes to the dispatcher.
    ``py_func`` and the function's name and docstring are available without numba.
    """

    __slots__ = ("__dict__", "_dispatcher", "flags", "py_func")

    def __init__(self, py_func: Callable[..., Any], flags: dict[str, Any]) -> None:
        self.py_func = py_func
        self.flags = flags
        self._dispatcher: Any = None
        functools.update_wrapper(self, py_func)

    @property
    def dispatcher(self) -> Any:
        """The numba dispatcher (imports numba on first use)."""
        if self._dispatcher is None:
            _materialize()
        return self._dispatcher

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.dispatcher(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        # Only reached for names not set on the proxy (signatures, overloads, stats, ...).
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.dispatcher, name)

    def __repr__(self) -> str:
        state = "compiled on demand" if self._dispatcher is None else repr(self._dispatcher)
        return f"<nmbc kernel {self.py_func.__module__}.{self.py_func.__qualname__}: {state}>"


def jit(func: Callable[..., Any] | None = None, **overrides: Any) -> Any:
    """``numba.njit`` with the project's flags (overrides only where a test justifies them).

    Use as ``@jit`` or ``@jit(inline="always")``. Returns a :class:`LazyKernel` until numba has
    been imported for a kernel, a numba dispatcher after.
    """
    flags = {**JIT_FLAGS, **overrides}
    if func is None:
        return lambda f: _make(f, flags)
    return _make(func, flags)


def _make(func: Callable[..., Any], flags: dict[str, Any]) -> Any:
    with _lock:
        if _ready:
            return _dispatcher_for(func, flags)
        kernel = LazyKernel(func, flags)
        _pending.append(kernel)
        return kernel


def _dispatcher_for(func: Callable[..., Any], flags: dict[str, Any]) -> Any:
    from numba import njit

    flags = dict(flags)
    cache = flags.pop("cache", False)
    disp = njit(**flags)(func)
    if cache and hasattr(disp, "_cache"):  # not under NUMBA_DISABLE_JIT (a plain function)
        from nmbc._cache import KernelCache

        # What numba's enable_caching() does, with nmbc's cache (a key over every kernel file).
        disp._cache = KernelCache(disp.py_func)
    if hasattr(disp, "signatures"):
        _dispatchers.append(disp)
    return disp


def _materialize() -> None:
    """Import numba, make every pending kernel's dispatcher and point the globals at them."""
    global _ready
    with _lock:
        if _ready:
            return
        _preload_scipy_blas()
        _install_event_listener()
        for kernel in _pending:
            kernel._dispatcher = _dispatcher_for(kernel.py_func, kernel.flags)
        swap = {id(k): k._dispatcher for k in _pending}
        namespaces = [_namespace(m) for m in list(sys.modules.values())]
        namespaces += [k.py_func.__globals__ for k in _pending]
        seen: set[int] = set()
        for ns in namespaces:
            if not isinstance(ns, dict) or id(ns) in seen:
                continue
            seen.add(id(ns))
            for name, value in list(ns.items()):
                if type(value) is LazyKernel and id(value) in swap:
                    ns[name] = swap[id(value)]
        _pending.clear()
        _ready = True


def _preload_scipy_blas() -> None:
    """Import ``scipy.linalg.cython_blas`` and ``cython_lapack`` without ``scipy.linalg``.

    numba checks for BLAS when it loads its CPU target (``numba.np.arraymath`` imports
    ``scipy.linalg.cython_blas`` at its import, and later takes BLAS/LAPACK function pointers
    from these two modules' ``__pyx_capi__``). Importing them the ordinary way runs
    ``scipy.linalg/__init__``, which imports all of scipy.linalg and scipy's array-API layer:
    0.2–0.5 s of every model command's start-up on this machine, for modules no kernel uses.
    The two extension modules need nothing from their package's ``__init__``, so they are
    imported here under a bare stand-in package, removed right after. The stand-in is marked as
    being initialised and its module lock is held meanwhile, so another thread importing
    ``scipy.linalg`` waits and then gets the ordinary, whole package, as does any later import
    (``tests/jit/test_lazy_kernels.py``). Without scipy, or if anything differs, nothing is
    done and numba imports what it imports.
    """
    if "scipy.linalg" in sys.modules:
        return
    import importlib.machinery
    import importlib.util
    import types

    try:
        from importlib._bootstrap import _ModuleLockManager  # type: ignore[attr-defined]

        import scipy
    except ImportError:
        return
    with _ModuleLockManager("scipy.linalg"):
        if "scipy.linalg" in sys.modules:
            return
        spec = importlib.util.find_spec("scipy.linalg")
        if spec is None or not spec.submodule_search_locations:
            return
        stand_in = types.ModuleType("scipy.linalg")
        stand_in.__path__ = list(spec.submodule_search_locations)
        stand_in.__spec__ = importlib.machinery.ModuleSpec("scipy.linalg", None, is_package=True)
        stand_in.__spec__._initializing = True  # others wait for the module lock, held here
        sys.modules["scipy.linalg"] = stand_in
        try:
            importlib.import_module("scipy.linalg.cython_blas")
            importlib.import_module("scipy.linalg.cython_lapack")
        except Exception:  # numba imports them itself, the ordinary way
            for name in ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack"):
                sys.modules.pop(name, None)
        finally:
            if sys.modules.get("scipy.linalg") is stand_in:
                del sys.modules["scipy.linalg"]
            if vars(scipy).get("linalg") is stand_in:  # (not getattr: scipy imports lazily)
                del scipy.linalg


def _namespace(module: Any) -> dict[str, Any] | None:
    try:  # sys.modules may hold odd objects (lazy proxies of other packages)
        ns = object.__getattribute__(module, "__dict__")
    except Exception:
        return None
    return ns if isinstance(ns, dict) else None


def numba_loaded() -> bool:
    """Whether the kernels have been handed to numba yet (numba imported for a kernel)."""
    return _ready


def kernels() -> Iterator[Any]:
    """Every kernel's numba dispatcher made so far (imports numba)."""
    _materialize()
    return iter(list(_dispatchers))


def signatures() -> dict[str, list[Any]]:
    """``module.qualname`` → the signatures compiled (or loaded) so far, per kernel.

    One signature per kernel is the rule (every call site passes the same dtypes and layouts):
    a second one costs a second compilation of seconds. ``tests/test_numba.py`` checks it.
    """
    out: dict[str, list[Any]] = {}
    for disp in kernels():
        if disp.signatures:
            out.setdefault(_name(disp), []).extend(disp.signatures)
    return out


# ---- compile events ---------------------------------------------------------------------------
def add_compile_listener(listener: CompileListener) -> None:
    """Call ``listener`` when numba starts and ends compiling a kernel (cache misses only)."""
    with _lock:
        _listeners.append(listener)


def remove_compile_listener(listener: CompileListener) -> None:
    """Stop calling ``listener`` (no error if it was not added)."""
    with _lock:
        if listener in _listeners:
            _listeners.remove(listener)


def notify(event: str, name: str, depth: int, seconds: float, source: str = "") -> None:
    """Pass a compile event to every listener (numba's events, or a worker process's)."""
    for f in list(_listeners):
        f(event, name, depth, seconds, source)


_event_installed = False


def _install_event_listener() -> None:
    global _event_installed
    if _event_installed:
        return
    from numba.core import event

    stack: list[tuple[str, float]] = []

    class _Forward(event.Listener):
        def on_start(self, ev: Any) -> None:
            name = _name(ev.data.get("dispatcher"))
            stack.append((name, time.perf_counter()))
            notify("start", name, len(stack) - 1, 0.0)

        def on_end(self, ev: Any) -> None:
            if not stack:
                return
            name, t0 = stack.pop()
            notify("end", name, len(stack), time.perf_counter() - t0)

    event.register("numba:compile", _Forward())
    _event_installed = True


def _name(dispatcher: Any) -> str:
    func = getattr(dispatcher, "py_func", None)
    if func is None:
        return repr(dispatcher)
    return f"{func.__module__}.{func.__qualname__}"
