"""Structural checks of nmbc's source tree (issue 18), runnable by anyone.

``python tools/check_structure.py`` prints every finding and exits 1 if a failing check has one
that is not in its allow-list below (or an allow-list entry that no longer occurs);
``tests/test_structure.py`` runs the same checks in the suite and tests the checker itself on
planted violations. The checks that fail:

``kernels``
    A package's private modules (``nmbc.<pkg>._kernels``, ``nmbc.<pkg>._layout``, any
    ``nmbc.<pkg>._name``) are imported only by modules of that package. Another package reaches
    them through the package's public functions: its Python API, or, for kernels that other
    kernels call, a public module named ``nmbc.<pkg>.kernels`` that re-exports the njit
    functions meant for that (``nmbc.geometry.kernels.evaluate_pose``). The private modules of
    ``nmbc`` itself (``nmbc._numba``, ``nmbc._files``, ...) are shared infrastructure, open to all.
``layout``
    No integer layout constant is shared between files. A layout constant is a module-level
    ``ALL_CAPS`` name bound to an integer that is used as an array index or slice bound (in the
    file that defines it or one that imports it), or any integer constant of a kernel module
    (``_kernels.py``, ``_layout.py``, ``_command.py``). Shared: read in another file, by
    ``from m import NAME`` or ``m.NAME``. Named data (structured dtypes, named tuples,
    structrefs) replace them.
``skips``
    No test turns a broken first-party import into a skip: no ``pytest.importorskip("nmbc...")``
    in ``tests/`` (a third-party optional extra may be skipped for).

Reported, never failing (other branches are still splitting the long modules):

``length``
    Modules of ``src/nmbc`` longer than :data:`MAX_LINES` lines (the target), listed.
``duplicates``
    Duplicated blocks (the ``duplicates`` command: six or more lines alike, not marked
    boilerplate), with ``--duplicates``; the command is not a Python package and may be absent.

The allow-lists are what other branches of issue 18 are still restructuring (runtime/,
virtual/, control/, model/, muscle/, calibration/). Each entry must still be a finding: one
that is fixed fails the check as stale until it is removed, so the lists only shrink; the
integrator empties them as the branches land.
"""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "src"
PACKAGE = SRC / "nmbc"

#: The longest a module may be, in lines.
MAX_LINES = 600
#: Kernel modules: every integer constant in them is a layout constant.
KERNEL_MODULES = ("_kernels", "_layout", "_command")

_CAPS = re.compile(r"^[A-Z][A-Z0-9_]*$")

# -- allow-lists (each entry: what, and whose branch removes it) ---------------------------------

#: (importing module, private module of another package) pairs.
KERNELS_ALLOWED: dict[tuple[str, str], str] = {}

#: (importing module, defining module) pairs that share integer layout constants.
LAYOUT_ALLOWED: dict[tuple[str, str], str] = {}


# -- the source tree ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Module:
    """One module of the source tree."""

    name: str  # dotted, e.g. "nmbc.io.trial"
    path: Path
    tree: ast.Module
    n_lines: int
    rel: str  # path below src/, e.g. "nmbc/io/trial.py"
    nodes: tuple[ast.AST, ...]  # every node of the tree (walked once)

    @property
    def package(self) -> str:
        """The package the module belongs to (``nmbc.io`` for ``nmbc.io.trial`` and for
        ``nmbc.io``'s ``__init__``; ``nmbc`` for top-level modules)."""
        if self.path.name == "__init__.py":
            return self.name
        return self.name.rpartition(".")[0]


def modules(src: Path = SRC) -> list[Module]:
    """Every module below ``src/nmbc``, parsed."""
    out = []
    for path in sorted((src / "nmbc").rglob("*.py")):
        rel = path.relative_to(src).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts.pop()
        text = path.read_text(encoding="utf-8")
        tree = ast.parse(text, str(path))
        n_lines = len(text.splitlines())
        rel = path.relative_to(src).as_posix()
        out.append(Module(".".join(parts), path, tree, n_lines, rel, tuple(ast.walk(tree))))
    return out


def _resolve(mod: Module, node: ast.ImportFrom) -> str:
    """The absolute module of a ``from ... import`` statement."""
    if not node.level:
        return node.module or ""
    base = mod.name.split(".") if mod.path.name == "__init__.py" else mod.name.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(mod: Module, names: set[str]) -> Iterator[tuple[str, str | None, str]]:
    """``(module, name or None, local alias)`` for every import in ``mod``; a ``from pkg import
    sub`` of a submodule (a name in ``names``) counts as importing the module ``pkg.sub``."""
    for node in mod.nodes:
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, a.asname or a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(mod, node)
            for a in node.names:
                full = f"{base}.{a.name}"
                if full in names:
                    yield full, None, a.asname or a.name
                else:
                    yield base, a.name, a.asname or a.name


def _is_private_module(name: str) -> bool:
    parts = name.split(".")
    # nmbc.<pkg>._x: a subpackage's private module; nmbc._x (shared infrastructure) is open.
    return len(parts) >= 3 and parts[0] == "nmbc" and parts[-1].startswith("_")


def _owner(private: str) -> str:
    return private.rpartition(".")[0]


# -- checks -------------------------------------------------------------------------------------


def check_length(mods: list[Module]) -> dict[str, str]:
    """Modules longer than :data:`MAX_LINES`: ``{path: "N lines"}``."""
    return {m.rel: f"{m.n_lines} lines" for m in mods if m.n_lines > MAX_LINES}


def check_kernels(mods: list[Module]) -> dict[tuple[str, str], str]:
    """Imports of another package's private module: ``{(importer, private module): how}``."""
    names = {m.name for m in mods}
    out: dict[tuple[str, str], str] = {}
    for m in mods:
        for target, name, _ in _imports(m, names):
            full = f"{target}.{name}" if name and f"{target}.{name}" in names else target
            if not _is_private_module(full):
                continue
            owner = _owner(full)
            if m.name == owner or m.name.startswith(owner + "."):
                continue
            out[(m.name, full)] = f"{m.rel} imports {full}" + (f" ({name})" if name else "")
    return out


def _int_constants(mod: Module) -> dict[str, int]:
    """Module-level ``ALL_CAPS = <integer expression>`` of ``mod``."""
    found: dict[str, int] = {}
    for node in mod.tree.body:
        targets: list[ast.expr] = []
        value: ast.expr | None = None
        if isinstance(node, ast.Assign):
            targets, value = node.targets, node.value
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            targets, value = [node.target], node.value
        for t in targets:
            if not (isinstance(t, ast.Name) and _CAPS.match(t.id)):
                continue
            v = _int_value(value, found)
            if v is not None:
                found[t.id] = v
    return found


#: Calls whose result is an integer: a row or size taken from a named layout (``row(PARAMETERS,
#: "strength")``, ``size(STATE)``, ``names.index("x")``), ``int(...)``, ``len(...)``.
_INT_CALLS = frozenset({"row", "size", "index", "int", "len"})
#: The value recorded for an integer constant whose value is computed at import time.
_COMPUTED = -1


def _int_value(node: ast.expr | None, known: dict[str, int]) -> int | None:
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return node.value
    if isinstance(node, ast.Call):
        f = node.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
        return _COMPUTED if name in _INT_CALLS else None
    if (
        isinstance(node, ast.Subscript)
        and isinstance(node.value, ast.Attribute)
        and node.value.attr == "shape"
    ):
        return _COMPUTED  # a dimension of an array or a subarray dtype
    if isinstance(node, ast.Name):
        return known.get(node.id)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add | ast.Sub | ast.Mult):
        a, b = _int_value(node.left, known), _int_value(node.right, known)
        if a is None or b is None:
            return None
        return {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b}[type(node.op)]
    return None


def _index_names(mod: Module) -> set[str]:
    """Names (``X`` or ``m.X``) that occur inside a subscript's index or slice."""
    out: set[str] = set()
    for node in mod.nodes:
        if isinstance(node, ast.Subscript):
            for sub in ast.walk(node.slice):
                if isinstance(sub, ast.Name):
                    out.add(sub.id)
                elif isinstance(sub, ast.Attribute):
                    out.add(sub.attr)
    return out


def check_layout(mods: list[Module]) -> dict[tuple[str, str], str]:
    """Integer layout constants read in another file: ``{(importer, definer): names}``."""
    names = {m.name for m in mods}
    by_name = {m.name: m for m in mods}
    consts = {m.name: _int_constants(m) for m in mods}
    indexed = {m.name: _index_names(m) for m in mods}
    out: dict[tuple[str, str], list[str]] = {}
    for m in mods:
        aliases: dict[str, str] = {}
        used: list[tuple[str, str]] = []
        for target, name, alias in _imports(m, names):
            if name is None and target in consts:
                aliases[alias] = target
            elif name is not None and name in consts.get(target, {}):
                used.append((target, name))
        for node in m.nodes:
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and node.attr in consts[aliases[node.value.id]]
            ):
                used.append((aliases[node.value.id], node.attr))
        for definer, const in used:
            if definer == m.name:
                continue
            kernel = by_name[definer].path.stem in KERNEL_MODULES
            if kernel or const in indexed[definer] or const in indexed[m.name]:
                out.setdefault((m.name, definer), [])
                if const not in out[(m.name, definer)]:
                    out[(m.name, definer)].append(const)
    return {k: ", ".join(sorted(v)) for k, v in out.items()}


_ROW = re.compile(r"^D\d+ (\S+?):\d+-\d+ ~ (\S+?):\d+-\d+(.*)$")


def duplicates_available() -> bool:
    """Whether the ``duplicates`` command is installed."""
    return shutil.which("duplicates") is not None


def check_duplicates(src: Path = SRC) -> dict[tuple[str, str], str]:
    """Duplicated blocks not marked boilerplate: ``{(file, file): first row}``."""
    exe = shutil.which("duplicates")
    if exe is None:
        raise RuntimeError("the duplicates command is not installed")
    res = subprocess.run(
        [exe, "--repo", str(src), "--most", "200", "--seconds", "120"],
        capture_output=True,
        text=True,
        check=False,
    )
    out: dict[tuple[str, str], str] = {}
    for line in res.stdout.splitlines():
        if line.startswith("incomplete:"):
            raise RuntimeError(f"duplicates did not finish: {line}")
        m = _ROW.match(line)
        if not m or "boilerplate" in m[3]:
            continue
        a, b = sorted((m[1], m[2]))
        out.setdefault((a, b), line)
    return out


_IMPORTORSKIP = re.compile(r"""importorskip\(\s*(?:modname\s*=\s*)?["'](nmbc(?:\.[\w.]*)?)["']""")


def check_skips(tests: Path = ROOT / "tests") -> dict[tuple[str, int], str]:
    """``pytest.importorskip`` of a first-party module: ``{(test file, line): module}``."""
    out: dict[tuple[str, int], str] = {}
    for path in sorted(tests.rglob("*.py")):
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for m in _IMPORTORSKIP.finditer(line):
                out[(path.relative_to(tests.parent).as_posix(), n)] = m[1]
    return out


# -- report ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """One check's findings against its allow-list."""

    check: str
    new: dict
    allowed: dict
    stale: list

    @property
    def ok(self) -> bool:
        return not self.new and not self.stale


def compare(check: str, found: dict, allowed: dict) -> Outcome:
    """Findings not allowed, findings allowed, and allow-list entries that no longer occur."""
    return Outcome(
        check,
        {k: v for k, v in found.items() if k not in allowed},
        {k: v for k, v in found.items() if k in allowed},
        [k for k in allowed if k not in found],
    )


def run_checks(src: Path = SRC, tests: Path = ROOT / "tests") -> list[Outcome]:
    """The failing checks (kernels, layout, skips) against their allow-lists."""
    mods = modules(src)
    return [
        compare("kernels", check_kernels(mods), KERNELS_ALLOWED),
        compare("layout", check_layout(mods), LAYOUT_ALLOWED),
        compare("skips", check_skips(tests), {}),
    ]


def main(argv: list[str] | None = None) -> int:
    """Print the findings; 1 if a failing check has a new one or a stale allow-list entry."""
    args = sys.argv[1:] if argv is None else argv
    status = 0
    for o in run_checks():
        print(f"{o.check}: {'ok' if o.ok else 'FAILS'}")
        for k, v in o.new.items():
            print(f"  new     {k}: {v}")
        for k in o.stale:
            print(f"  stale   {k}: fixed, remove it from the allow-list")
        for k, v in o.allowed.items():
            print(f"  allowed {k}: {v}")
        status |= not o.ok
    long = check_length(modules())
    print(f"length (reported, not failing): {len(long)} modules over {MAX_LINES} lines")
    for rel, what in sorted(long.items(), key=lambda kv: -int(kv[1].split()[0])):
        print(f"  {rel}: {what}")
    if "--duplicates" in args:
        if not duplicates_available():
            print("duplicates: skipped (the duplicates command is not installed)")
        else:
            dups = check_duplicates()
            print(f"duplicates (reported, not failing): {len(dups)} pairs of files")
            for pair, row in dups.items():
                print(f"  {pair}: {row}")
    return int(status)


if __name__ == "__main__":
    sys.exit(main())
