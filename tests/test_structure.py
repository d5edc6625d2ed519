"""The structural checks of tools/check_structure.py: the tree passes them, and they can fail.

The checker is tested on a copy of ``src/nmbc`` in a temporary folder with violations planted
in it: each must be found, and code that keeps the rules must not be.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_checker():
    spec = importlib.util.spec_from_file_location(
        "check_structure", ROOT / "tools" / "check_structure.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["check_structure"] = module
    spec.loader.exec_module(module)
    return module


cs = _load_checker()


def test_the_tree_keeps_the_rules() -> None:
    for outcome in cs.run_checks():
        assert not outcome.new, f"{outcome.check}: new findings {outcome.new}"
        assert not outcome.stale, (
            f"{outcome.check}: fixed, remove from the allow-list {outcome.stale}"
        )


def test_long_modules_are_reported() -> None:
    long = cs.check_length(cs.modules())
    for rel, what in long.items():
        assert int(what.split()[0]) > cs.MAX_LINES
        assert (ROOT / "src" / rel).is_file()
    if long:  # reported, not failing: other branches are still splitting them
        listing = ", ".join(f"{rel} ({what})" for rel, what in sorted(long.items()))
        warnings.warn(f"modules over {cs.MAX_LINES} lines: {listing}", UserWarning, stacklevel=1)


@pytest.fixture(scope="module")
def planted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A copy of src/nmbc and a tests folder, with violations planted (and lawful code beside)."""
    root = tmp_path_factory.mktemp("tree")
    src = root / "src"
    shutil.copytree(
        ROOT / "src" / "nmbc", src / "nmbc", ignore=shutil.ignore_patterns("__pycache__")
    )
    pkg = src / "nmbc"
    # Another package's kernel module, reached directly, and one of its offsets used as an index.
    with (pkg / "analysis" / "metrics.py").open("a", encoding="utf-8") as fh:
        fh.write(
            "\n\nfrom nmbc.muscle._kernels import P_FMAX  # planted\n\n\n"
            "def _planted(params):\n    return params[P_FMAX]\n"
        )
    # An integer offset of a plain module, indexed in another file of the same package.
    (pkg / "io" / "offsets.py").write_text("COL_RIGHT = 2\nLIMIT_NAME = 'x'\n", encoding="utf-8")
    (pkg / "io" / "reader.py").write_text(
        "from nmbc.io import offsets\n\n\ndef right(row):\n    return row[offsets.COL_RIGHT]\n",
        encoding="utf-8",
    )
    # Lawful: the geometry's public kernel API; a package's own private module; a constant that
    # is no index (MAX_COORDINATES is a limit, compared, not an offset).
    (pkg / "emg" / "lawful.py").write_text(
        "from nmbc.emg import _kernels\nfrom nmbc.geometry.kernels import evaluate_pose\n"
        "from nmbc.geometry.geometry import MAX_COORDINATES\n\n\n"
        "def ok(n):\n    return n <= MAX_COORDINATES, evaluate_pose, _kernels\n",
        encoding="utf-8",
    )
    tests = root / "tests"
    tests.mkdir()
    (tests / "test_x.py").write_text(
        'import pytest\n\nlsl = pytest.importorskip("pylsl")\n'
        'model = pytest.importorskip("' + 'nmbc.model.emgdriven")\n',  # split: not a hit here
        encoding="utf-8",
    )
    return src, tests


@pytest.fixture(scope="module")
def planted_modules(planted: tuple[Path, Path]) -> list:
    return cs.modules(planted[0])


def test_the_checker_finds_a_private_kernel_import(planted_modules: list) -> None:
    found = cs.check_kernels(planted_modules)
    assert ("nmbc.analysis.metrics", "nmbc.muscle._kernels") in found
    assert not [k for k in found if k[0] == "nmbc.emg.lawful"]


def test_the_checker_finds_shared_layout_constants(planted_modules: list) -> None:
    found = cs.check_layout(planted_modules)
    assert found[("nmbc.analysis.metrics", "nmbc.muscle._kernels")] == "P_FMAX"
    assert found[("nmbc.io.reader", "nmbc.io.offsets")] == "COL_RIGHT"
    assert not [k for k in found if k[0] == "nmbc.emg.lawful"]


def test_the_checker_finds_a_first_party_importorskip(planted: tuple[Path, Path]) -> None:
    _, tests = planted
    assert cs.check_skips(tests) == {("tests/test_x.py", 4): "nmbc.model.emgdriven"}


def test_the_planted_tree_fails_and_a_stale_allowance_fails(planted: tuple[Path, Path]) -> None:
    src, tests = planted
    outcomes = {o.check: o for o in cs.run_checks(src, tests)}
    assert not outcomes["kernels"].ok
    assert not outcomes["layout"].ok
    assert not outcomes["skips"].ok
    stale = cs.compare("kernels", {}, {("nmbc.a", "nmbc.b._kernels"): "fixed long ago"})
    assert stale.stale == [("nmbc.a", "nmbc.b._kernels")] and not stale.ok
    assert cs.compare("kernels", {("a", "b"): "x"}, {("a", "b"): "allowed"}).ok
