"""Say what numba compiles while it compiles (the first run after an install or an update).

numba compiles a kernel the first time it is called with a signature that is not in the cache
(:mod:`nmbc._cache`); the model's kernels take seconds each. Without a word the first command
after an install looks hung, so every CLI command shows which kernel is compiling: on a
terminal a live line (the outermost kernel and the callee being compiled, with the time so far),
then one line per kernel when it is done. When the output is not a terminal (pipes, tests, CI)
nothing is printed, so that stdout stays clean for ``--json`` and an error stays one line on
stderr; each kernel is logged instead (``nmbc -v`` shows it). Loading from the cache is silent.
``nmbc warmup`` compiles in several processes at once: their kernels share the line.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

from nmbc import _numba
from nmbc.cli._common import console, err_console

__all__ = ["CompileReport", "show_compilation"]

_NOTE = "once after an install or update; cached afterwards"

log = logging.getLogger("nmbc.compile")


def _short(name: str) -> str:
    # nmbc.muscle._kernels._model_step → muscle._model_step
    parts = name.split(".")
    if len(parts) >= 4 and parts[0] == "nmbc":
        return f"{parts[1]}.{parts[-1]}"
    return name


@dataclass
class _Active:
    outer: str
    t0: float
    current: str
    callees: int = 0


class CompileReport:
    """A compile listener that shows progress on a rich console (stderr by default).

    ``compiled`` lists ``(kernel, seconds, callees compiled with it)`` per outermost kernel.
    """

    def __init__(self, console: Any = None) -> None:
        self.console = console if console is not None else err_console
        self.compiled: list[tuple[str, float, int]] = []
        self._lock = threading.Lock()
        self._active: dict[str, _Active] = {}  # by source (process)
        self._status: Any = None

    def __call__(self, event: str, name: str, depth: int, seconds: float, source: str = "") -> None:
        if not name.startswith("nmbc.") and depth > 0:
            return  # numba's own helpers (np.empty, ...) compiled inside a kernel
        try:
            with self._lock:
                if event == "start":
                    self._start(name, depth, source)
                elif depth == 0:
                    self._end(name, seconds, source)
        except Exception:  # showing progress must never break a compilation
            self._status = None

    def _start(self, name: str, depth: int, source: str) -> None:
        if depth == 0:
            self._active[source] = _Active(name, time.perf_counter(), name)
            if not self.console.is_terminal:
                log.info("compiling %s (%s)", name, _NOTE)
                return
            if self._status is None:
                try:
                    self._status = self.console.status(self._text(), spinner="dots")
                    self._status.start()
                except Exception:  # another live display is on screen (a progress bar)
                    self._status = None
                    self._line(f"compiling {name} ({_NOTE})")
                    return
        elif source in self._active:
            self._active[source].callees += 1
            self._active[source].current = name
        if self._status is not None:
            self._status.update(self._text())

    def _text(self) -> str:
        now = time.perf_counter()
        items = []
        for a in self._active.values():
            inner = "" if a.current == a.outer else f" → {_short(a.current)}"
            items.append(f"{a.outer}{inner} ({now - a.t0:.0f} s)")
        return f"nmbc: compiling {' | '.join(items)}; {_NOTE}"

    def _end(self, name: str, seconds: float, source: str) -> None:
        active = self._active.pop(source, None)
        callees = active.callees if active is not None else 0
        self.compiled.append((name, seconds, callees))
        if not self.console.is_terminal:
            log.info("compiled %s in %.1f s", name, seconds)
            return
        if self._status is None:
            self._line(f"compiled {name} in {seconds:.1f} s (cached for later runs)")
            return
        if not self._active:
            self._status.stop()
            self._status = None
        else:
            self._status.update(self._text())
        extra = f" with {callees} callees" if callees else ""
        self._line(f"compiled {name}{extra} in {seconds:.1f} s (cached for later runs)")

    def _line(self, text: str) -> None:
        self.console.print(f"nmbc: {text}", highlight=False, markup=False, soft_wrap=True)


_installed: CompileReport | None = None


def show_compilation() -> CompileReport:
    """Install the CLI's compile report once per process (idempotent); returns it.

    On a terminal it uses the commands' own console (stdout), so that rich's one live display
    at a time holds: during a progress bar (``nmbc calibrate``) the report prints lines above
    it instead of a second live line. Otherwise it only logs (INFO, ``nmbc -v``).
    """
    global _installed
    if _installed is None:
        _installed = CompileReport(console if console.is_terminal else err_console)
        _numba.add_compile_listener(_installed)
    return _installed
