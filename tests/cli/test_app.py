"""The CLI's lazy command table and what a command imports.

``nmbc/cli/app.py`` lists every command with the module that registers it and its line in
``nmbc --help``; a module is imported only when its command runs. The references: the commands'
own help (each module registered for real), and ``sys.modules`` of a fresh interpreter after a
command (what it imported).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import typer

from cli_runner import run
from nmbc.cli import app as cli

SRC = Path(__file__).resolve().parents[2] / "src"
HEAVY = ("numba", "scipy", "matplotlib", "statsmodels", "pylsl", "opensim")


def _real_commands() -> dict[str, str]:
    """Every command each module registers, with its short help (first line of its help)."""
    out: dict[str, str] = {}
    for module in dict.fromkeys(m for m, _ in cli.COMMANDS.values()):
        holder = typer.Typer()
        __import__(f"nmbc.cli.{module}", fromlist=["register"]).register(holder)
        group = typer.main.get_group(holder)
        for name, cmd in group.commands.items():
            out[name] = (cmd.help or "").strip().split("\n\n")[0].replace("\n", " ")
    return out


def test_the_table_lists_every_command_with_its_own_help_line():
    real = _real_commands()
    assert set(real) == set(cli.COMMANDS)
    for name, (_, line) in cli.COMMANDS.items():
        assert line == real[name], name


def test_help_lists_the_commands_in_table_order(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0
    panel = out[out.index("Commands") :]
    # A command's row starts with its name in the first column ("│ name   help...").
    listed = [m.group(1) for m in re.finditer(r"^\W+ ([a-z][a-z-]*) {2,}\S", panel, re.M)]
    assert listed == list(cli.COMMANDS), out


def test_a_group_shows_its_own_commands(capsys):
    code, out, _ = run(capsys, "subject", "--help")
    assert code == 0
    for sub in ("create", "import-ceinms", "check"):
        assert sub in out


def test_an_unknown_command_suggests_the_closest(capsys):
    code, _, err = run(capsys, "estimat")
    assert code == 2
    assert "No such command" in err and "'estimate'" in err


def _imported_after(*args: str) -> set[str]:
    """Top-level packages imported by ``nmbc ARGS`` in a fresh interpreter."""
    code = (
        "import sys\n"
        "from nmbc.cli.app import main\n"
        "try:\n    main(sys.argv[1:])\n"
        "except SystemExit as e:\n    assert not e.code, e.code\n"
        "import json; print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(SRC))
    res = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=120
    )
    assert res.returncode == 0, res.stderr
    return set(json.loads(res.stdout.strip().splitlines()[-1]))


def test_help_imports_neither_numpy_nor_the_commands():
    mods = _imported_after("--help")
    assert not mods & {"numpy", "pydantic", *HEAVY}


def test_inspect_and_subject_check_import_no_heavy_package(walk36, tmp_path):
    # inspect reads a table: not even pydantic (typer's option values go without it)
    assert not _imported_after("inspect", str(walk36 / "ik.sto")) & {"pydantic", *HEAVY}
    from nmbc.virtual.person import generic_subject_path

    assert not _imported_after("subject", "check", str(generic_subject_path())) & set(HEAVY)


def test_import_nmbc_is_light_and_its_names_resolve():
    code = (
        "import sys, json, nmbc\n"
        "light = sorted({m.split('.')[0] for m in sys.modules})\n"
        "missing = [n for n in nmbc.__all__ if getattr(nmbc, n, None) is None]\n"
        "print(json.dumps({'light': light, 'missing': missing, 'all': nmbc.__all__}))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(SRC))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert not set(out["light"]) & {"numpy", "pydantic", *HEAVY}
    assert out["missing"] == []
    for name in ("load_trial", "load_subject", "EmgDrivenModel", "Calibrator", "EmgProcessor"):
        assert name in out["all"]
    assert {"analyze", "clear_numba_cache", "warmup", "NmbcError"} <= set(out["all"])


def test_every_package_namespace_resolves_and_is_lazy():
    """Each package's ``__all__`` names resolve; importing a package imports none of them."""
    code = (
        "import importlib, json, sys\n"
        "pkgs = ['io', 'emg', 'geometry', 'muscle', 'model', 'calibration', 'control',\n"
        "        'runtime', 'analysis']\n"
        "for p in pkgs:\n    importlib.import_module('nmbc.' + p)\n"
        "light = sorted({m.split('.')[0] for m in sys.modules})\n"
        "bad = {}\n"
        "for p in pkgs:\n"
        "    m = importlib.import_module('nmbc.' + p)\n"
        "    for n in m.__all__:\n"
        "        try:\n            getattr(m, n)\n"
        "        except Exception as e:\n            bad[p + '.' + n] = repr(e)\n"
        "        if n not in dir(m):\n            bad[p + '.' + n] = 'not in dir()'\n"
        "print(json.dumps({'light': light, 'bad': bad}))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(SRC))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert not set(out["light"]) & {"numpy", "scipy", "numba", "pydantic"}
    # Optional extras may be missing (opensim for geometry.fit_geometry): then only those names.
    assert all("opensim" in v or "control" in v for v in out["bad"].values()), out["bad"]
