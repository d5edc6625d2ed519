"""Say what numba compiles while it compiles (the first run after an install or an update).

numba compiles a kernel the first time it is called with a signature that is not in the cache
(:mod:`nmbc._cache`); the model's kernels take seconds each. Without a word the first command
after an install looks hung, so every CLI command shows, on stderr, which kernel is compiling:
a live line on a terminal (the outermost kernel and the callee being compiled, with the time so
far), replaced by one line per kernel when it is done; when stderr is not a terminal, one line as
each kernel starts. Loading from the cache is silent.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from nmbc import _numba
from nmbc.cli._common import err_console

__all__ = ["CompileReport", "show_compilation"]


def _short(name: str) -> str:
    # nmbc.muscle._kernels._model_step → muscle._model_step
    parts = name.split(".")
    if len(parts) >= 4 and parts[0] == "nmbc":
        return f"{parts[1]}.{parts[-1]}"
    return name


class CompileReport:
    """A compile listener that shows progress on a rich console (stderr by default).

    ``compiled`` lists ``(kernel, seconds, callees compiled with it)`` per outermost kernel.
    """

    def __init__(self, console: Any = None) -> None:
        self.console = console if console is not None else err_console
        self.compiled: list[tuple[str, float, int]] = []
        self._lock = threading.Lock()
        self._outer: str | None = None
        self._t0 = 0.0
        self._callees = 0
        self._status: Any = None

    def __call__(self, event: str, name: str, depth: int, seconds: float) -> None:
        if not name.startswith("nmbc.") and depth > 0:
            return  # numba's own helpers (np.empty, ...) compiled inside a kernel
        try:
            with self._lock:
                if event == "start":
                    self._start(name, depth)
                elif depth == 0:
                    self._end(name, seconds)
        except Exception:  # showing progress must never break a compilation
            self._status = None

    def _start(self, name: str, depth: int) -> None:
        if depth == 0:
            self._outer, self._t0, self._callees = name, time.perf_counter(), 0
            if self.console.is_terminal:
                try:
                    self._status = self.console.status(self._text(name), spinner="dots")
                    self._status.start()
                except Exception:  # another live display is on screen (a progress bar)
                    self._status = None
                    self._line(f"compiling {name}")
            else:
                self._line(f"compiling {name} (once after an install or update; cached afterwards)")
            return
        self._callees += 1
        if self._status is not None:
            self._status.update(self._text(name))

    def _text(self, current: str) -> str:
        outer = self._outer or current
        inner = "" if current == outer else f" → {_short(current)}"
        return (
            f"nmbc: compiling {outer}{inner} "
            f"({time.perf_counter() - self._t0:.0f} s; once after an install or update, "
            "cached afterwards)"
        )

    def _end(self, name: str, seconds: float) -> None:
        self.compiled.append((name, seconds, self._callees))
        if self._status is not None:
            self._status.stop()
            self._status = None
            extra = f" with {self._callees} callees" if self._callees else ""
            self._line(f"compiled {name}{extra} in {seconds:.1f} s (cached for later runs)")
        self._outer = None

    def _line(self, text: str) -> None:
        self.console.print(f"nmbc: {text}", highlight=False, markup=False, soft_wrap=True)


_installed: CompileReport | None = None


def show_compilation() -> CompileReport:
    """Install the CLI's compile report once per process (idempotent); returns it."""
    global _installed
    if _installed is None:
        _installed = CompileReport()
        _numba.add_compile_listener(_installed)
    return _installed
