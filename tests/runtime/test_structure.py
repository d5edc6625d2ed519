"""Structural checks of the runtime half of issue 18 (runtime, control, virtual, the run command).

Modules of one job each (at most 600 lines), no sibling package imported by a string, the
``nmbc run`` command a thin layer over :class:`nmbc.runtime.Session`, and one deadline grid.
(The virtual experiment's closed loop does not run through the runtime yet: see issue 18's
closing note.)
"""

from __future__ import annotations

import ast
from pathlib import Path

import nmbc

SRC = Path(nmbc.__file__).parent
PACKAGES = ("runtime", "control", "virtual")
MAX_LINES = 600


def _modules():
    for pkg in PACKAGES:
        yield from sorted((SRC / pkg).glob("*.py"))


def test_modules_are_at_most_600_lines():
    long = {
        str(p.relative_to(SRC)): n
        for p in _modules()
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES
    }
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_no_string_imports_of_first_party_packages():
    """``importlib.import_module("nmbc…")`` hid a broken import behind a "not installed"
    message (the old ``runtime/components.py``); the stages are imported plainly."""
    found = []
    for p in _modules():
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Call)
                and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and str(node.args[0].value).startswith("nmbc")
            ):
                found.append(f"{p.relative_to(SRC)}:{node.lineno}")
    assert not found
    assert not (SRC / "runtime" / "components.py").exists()


def test_one_tick_schedule():
    """The deadline arithmetic (``+= period``, missed/skipped counts) lives in
    ``schedule.py`` and, compiled, in ``_command.schedule_advance`` only (tested equal in
    ``test_schedule.py``); the run loops use them."""
    for p in _modules():
        text = p.read_text(encoding="utf-8")
        if p.name in ("schedule.py", "_command.py"):
            continue
        assert "skipped += " not in text and ".skipped += " not in text, p.name
    runner = (SRC / "runtime" / "runner.py").read_text(encoding="utf-8")
    compiled = (SRC / "runtime" / "compiled.py").read_text(encoding="utf-8")
    assert "TickSchedule(" in runner and "TickSchedule(" in compiled
    command = (SRC / "runtime" / "_command.py").read_text(encoding="utf-8")
    assert "schedule_advance(t_next, period, t_done)" in command


def test_run_command_is_a_thin_layer_over_session():
    text = (SRC / "cli" / "runtime_cmd.py").read_text(encoding="utf-8")
    assert "Session(" in text
    for assembly in ("RealtimeLoop(", "open_source(", "open_sink(", "RecordingWriter("):
        assert assembly not in text, assembly
