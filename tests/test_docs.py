"""The Python examples of docs/*.md run.

Every ```` ```python ```` block of a page runs, in the page's order and in one namespace (a
later block may use what an earlier one made), in a fresh folder that holds the shared data the
examples name: ``walk36/``, ``walk45/`` (trial folders) and ``model/`` of the CEINMS-RT
lower-limb example, ``ceinms-config/`` (CEINMS-RT's own configuration). They are symbolic links:
nothing is copied. A block whose info string carries ``lsl`` or ``hardware`` (```` ```python
lsl ````) needs live streams or the exoskeleton and is only checked to compile.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from shared_data import LOWERLIMB, REFERENCE, need

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").glob("*.md"))
#: Info-string words of a block that needs live streams or hardware: compiled, not run.
NOT_RUN = {"lsl", "hardware"}
#: Optional extras a page's examples need (the page is skipped, with a reason, without them).
EXTRAS = {"analysis": ("matplotlib", "statsmodels")}

_FENCE = re.compile(r"^```(?P<info>[^\n`]*)\n(?P<code>.*?)^```\s*$", re.S | re.M)


def python_blocks(text: str) -> list[tuple[int, set[str], str]]:
    """``(line, info words, code)`` of every ```` ```python ```` block of a Markdown text."""
    out = []
    for m in _FENCE.finditer(text):
        words = m["info"].split()
        if words[:1] != ["python"]:
            continue
        line = text.count("\n", 0, m.start()) + 2
        out.append((line, set(words[1:]), m["code"]))
    return out


def run_page(page: Path, folder: Path) -> int:
    """Run the blocks of ``page`` with ``folder`` as the working directory; returns how many ran.

    A failing block raises ``AssertionError`` naming the page and the block's first line.
    """
    ran = 0
    namespace: dict = {"__name__": f"docs.{page.stem}"}
    for line, words, code in python_blocks(page.read_text(encoding="utf-8")):
        where = f"{page.name}:{line}"
        compiled = compile(code, where, "exec")
        if words & NOT_RUN:
            continue
        try:
            exec(compiled, namespace)
        except Exception as exc:
            raise AssertionError(f"{where}: {type(exc).__name__}: {exc}") from exc
        ran += 1
    return ran


@pytest.fixture
def data_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    links = {
        "walk36": LOWERLIMB / "walk36",
        "walk45": LOWERLIMB / "walk45",
        "model": LOWERLIMB / "model",
        "ceinms-config": REFERENCE / "config",
    }
    for name, target in links.items():
        (tmp_path / name).symlink_to(need(target), target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    return tmp_path


def test_every_page_is_checked() -> None:
    assert (ROOT / "docs" / "index.md") in PAGES
    assert len(PAGES) >= 9


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=[p.stem for p in PAGES])
def test_the_examples_of_a_page_run(page: Path, data_folder: Path) -> None:
    for module in EXTRAS.get(page.stem, ()):
        pytest.importorskip(module)
    blocks = python_blocks(page.read_text(encoding="utf-8"))
    assert run_page(page, data_folder) == sum(not (words & NOT_RUN) for _, words, _ in blocks)


def test_the_checker_fails_on_a_broken_example(tmp_path: Path) -> None:
    page = tmp_path / "broken.md"
    page.write_text(
        "Text.\n\n```python\nx = 1\n```\n\n```python lsl\nimport not_run_here\n```\n\n"
        "```python\nassert x == 2, 'x is 1'\n```\n",
        encoding="utf-8",
    )
    assert [(line, words) for line, words, _ in python_blocks(page.read_text())] == [
        (4, set()),
        (8, {"lsl"}),
        (12, set()),
    ]
    with pytest.raises(AssertionError, match=r"broken\.md:12: AssertionError: x is 1"):
        run_page(page, tmp_path)
    page.write_text("```python lsl\ndef broken(:\n```\n", encoding="utf-8")
    with pytest.raises(SyntaxError):
        run_page(page, tmp_path)
    page.write_text("```python\nimport json\n```\n```bash\nexit 1\n```\n", encoding="utf-8")
    assert run_page(page, tmp_path) == 1
