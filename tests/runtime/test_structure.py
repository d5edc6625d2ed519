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


#: The most positional parameters a kernel of runtime/ or control/ takes: it is handed a few
#: records (structured arrays, named tuples of arrays), not one scalar or array per field.
MAX_KERNEL_PARAMS = 16


def _kernel_params() -> dict[str, int]:
    """Every ``@jit`` function of runtime/ and control/ → its number of parameters."""
    out = {}
    for p in _modules():
        if p.parent.name == "virtual":
            continue
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef) and any(
                "jit" in ast.unparse(d) for d in node.decorator_list
            ):
                out[f"{p.parent.name}/{p.name}::{node.name}"] = len(node.args.args)
    return out


def test_kernels_take_a_few_records():
    """Issue 18: ``command_loop`` took 46 positional arguments assembled by hand (the outlet
    handles found by ``len(head)``), the safety check 18, the actuator tick 22; now the
    compiled loop takes five (shared record views, assistance, actuator, model, io) and no
    kernel more than :data:`MAX_KERNEL_PARAMS`."""
    params = _kernel_params()
    assert params["runtime/_command.py::command_loop"] == 5
    assert params["runtime/_kernels.py::_check_chunk"] <= 8
    many = {k: n for k, n in params.items() if n > MAX_KERNEL_PARAMS}
    assert not many, many


def test_the_compiled_paths_records_are_views_of_one_buffer():
    """The kernel's barrier argument (a pointer into the buffer passed to clock_gettime) holds
    for every part only if all of them are one allocation: each named view shares its memory,
    and a field written through a view is in the buffer."""
    import numpy as np

    from nmbc.runtime import command_shared as shm

    shared = shm.new_shared(rows=8, n_data=5, n_torques=3)
    for name in ("settings", "state", "ring", "jobs", "job_data", "results", "result_torques"):
        view = getattr(shared, name)
        assert np.shares_memory(view, shared.buffer), name
    st = shared.state[0]
    st["seq"] = 7
    st["est"][1] = 2.5
    assert shared.state["seq"][0] == 7 and shared.state["est"][0, 1] == 2.5
    assert shared.state["est_time"][0] == -np.inf  # no estimate yet
    assert np.all(np.isnan(shared.ring["command"]))
