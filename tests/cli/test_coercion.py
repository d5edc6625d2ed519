"""Option values without pydantic (``nmbc.cli._coercion``) against typer's own conversion.

The reference is typer's pydantic adapter itself: every value below goes through one command's
parameters once with nmbc's converters installed and once with typer's original
``build_runtime_param``, and the two must give the same value (and type) or the same error.
The annotations are every kind nmbc's commands declare (``test_the_commands_use_only_...``).
"""

from __future__ import annotations

from pathlib import Path

import typer
import typer.core

from nmbc.cli import _coercion
from nmbc.cli.app import COMMANDS

_coercion.install()
FAST = typer.core.build_runtime_param
ORIGINAL = _coercion._typer_build  # typer's own (pydantic) build_runtime_param


def _command(tmp: Path):
    app = typer.Typer()

    @app.command()
    def cmd(
        path: Path = typer.Argument(..., exists=True, dir_okay=False),
        out: Path = typer.Option(Path("out"), "--out"),
        folder: Path = typer.Option(None, "--folder", exists=True, file_okay=False),
        rate: float = typer.Option(100.0, "--rate"),
        count: int = typer.Option(3, "--count"),
        ranged: int = typer.Option(1, "--ranged", min=1, max=10),
        name: str = typer.Option("x", "--name"),
        flag: bool = typer.Option(False, "--flag/--no-flag"),
        names: list[str] = typer.Option([], "--names"),
        paths: list[Path] = typer.Option([], "--paths", exists=True),
        span: tuple[float, float] = typer.Option((0.0, 1.0), "--span"),
    ) -> None:
        pass

    return typer.main.get_command(app)


NUMBERS = ["5", "-5", "+5", "007", "1_000", " 5", "5.0", "1e3", "1E-3", ".5", "5.", "-.5",
           "0", "-0", "inf", "-inf", "nan", "1e400", "0x10", "abc", "", "１２", 3, 2.5,
           True]  # fmt: skip


def _values(tmp: Path) -> dict[str, list]:
    f = tmp / "a.txt"
    f.write_text("x")
    return {
        "path": [str(f), str(tmp / "missing.txt"), str(tmp), f"{tmp}//a.txt", "", f],
        "out": [str(tmp / "o"), "o", "a//b/", "-", "", Path("p")],
        "folder": [str(tmp), str(f), str(tmp / "nope")],
        "rate": NUMBERS,
        "count": NUMBERS,
        "ranged": ["1", "10", "0", "11", "-1", "5", 5, 0],
        "name": ["abc", "", " a ", "5"],
        "flag": [True, False],
        "names": [("a", "b"), ()],
        "paths": [(str(f), str(f)), (str(f), str(tmp / "missing")), ()],
        "span": [("0.1", "0.9"), ("1", "x"), ("1",), (0.0, 1.0)],
    }


def _outcome(param, ctx, value):
    param._runtime_param = None
    try:
        out = param.process_value(ctx, value)
        return "ok", type(out), repr(out)  # repr: NaN equals NaN
    except Exception as exc:  # the error users see: its type and message
        return "error", type(exc), exc.format_message() if hasattr(exc, "format_message") else exc


def test_the_converters_give_typers_values_and_errors(tmp_path, monkeypatch):
    assert ORIGINAL is not None and ORIGINAL is not FAST
    cmd = _command(tmp_path)
    ctx = typer.core._click.Context(cmd)
    params = {p.name: p for p in cmd.params}
    checked = 0
    for name, values in _values(tmp_path).items():
        for value in values:
            monkeypatch.setattr(typer.core, "build_runtime_param", ORIGINAL)
            want = _outcome(params[name], ctx, value)
            monkeypatch.setattr(typer.core, "build_runtime_param", FAST)
            got = _outcome(params[name], ctx, value)
            assert got == want, (name, value)
            checked += want[0] == "ok"
    assert checked > 40  # most values convert (the fast path is exercised, not only errors)


def test_plain_values_do_not_build_typers_adapter(tmp_path):
    """The values a user types most (numbers, words, existing paths) need no pydantic."""
    cmd = _command(tmp_path)
    ctx = typer.core._click.Context(cmd)
    params = {p.name: p for p in cmd.params}
    (tmp_path / "a.txt").write_text("x")
    for name, value in [("path", str(tmp_path / "a.txt")), ("rate", "0.25"), ("count", "-4"),
                        ("ranged", "7"), ("name", "walk"), ("span", ("1", "2e-1"))]:  # fmt: skip
        params[name]._runtime_param = None
        params[name].process_value(ctx, value)
        runtime = params[name]._runtime_param
        assert type(runtime).__name__ == "FastRuntimeParam" and not runtime._adapter, name


def test_the_commands_use_only_annotations_the_converters_know():
    """Every option of every command gets a converter (a new kind of option would silently
    bring pydantic back into every start-up; this test names it)."""
    group = typer.main.get_group(__import__("nmbc.cli.app", fromlist=["app"]).app)
    for name in COMMANDS:
        group.load(name)

    def walk(cmd):
        for p in getattr(cmd, "params", []):
            d = getattr(p, "type_descriptor", None)
            if d is not None and d.file_annotation is None:
                conv = _coercion._converter(d.validation_annotation, d.parameter_info)
                assert conv is not None, (cmd.name, p.name, d.validation_annotation)
        for sub in getattr(cmd, "commands", {}).values():
            walk(sub)

    walk(group)
