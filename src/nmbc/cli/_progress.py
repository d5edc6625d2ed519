"""Progress bars for long CLI steps: one rich bar per stage, with counts, elapsed time and ETA.

Library functions take a ``progress(stage, done, total)`` callback (OpenSim poses, scans, ...);
:func:`progress_bars` turns it into bars on stderr. Nothing is drawn when stderr is not a
terminal (pipes, tests, CI logs), so stdout stays clean for ``--json`` and an error stays the one
line the CLI contract promises.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from nmbc.cli._common import err_console

__all__ = ["ProgressFn", "progress_bars"]

ProgressFn = Callable[[str, int, int], None]


def _noop(stage: str, done: int, total: int) -> None:
    pass


@contextmanager
def progress_bars(enabled: bool = True, console: Console | None = None) -> Iterator[ProgressFn]:
    """A ``progress(stage, done, total)`` callback drawing one bar per stage.

    Parameters
    ----------
    enabled
        False (``--quiet``, ``--json``) gives a callback that draws nothing.
    console
        Where to draw (default: stderr); drawn only if it is a terminal.
    """
    con = console if console is not None else err_console
    if not enabled or not con.is_terminal:
        yield _noop
        return
    bars = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=con,
        transient=False,
    )
    tasks: dict[str, TaskID] = {}

    def update(stage: str, done: int, total: int) -> None:
        task = tasks.get(stage)
        if task is None:
            task = tasks[stage] = bars.add_task(stage, total=max(total, 1))
        bars.update(task, completed=done if total else 1, total=max(total, 1))

    with bars:
        yield update
