"""The report: valid HTML whose every image is a non-empty PNG; the CLI around it."""

from __future__ import annotations

import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest
from analysis_synth_protocol import PROTOCOL, SUBJECTS

PNG = b"\x89PNG\r\n\x1a\n"
NMBC = [sys.executable, "-m", "nmbc.cli.app"]
VOID = {"img", "br", "meta", "hr", "input", "link", "col", "wbr", "source", "area", "base"}


class Checker(HTMLParser):
    """Collects images and links, and checks that every opened element is closed in order."""

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.images: list[str] = []
        self.links: list[str] = []
        self.errors: list[str] = []
        self.table_rows: list[list[str]] = []
        self.in_cell = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src") or "")
        if tag == "a":
            self.links.append(a.get("href") or "")
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag: str) -> None:
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1] if self.stack else 'nothing'}")
        else:
            self.stack.pop()


@pytest.fixture(scope="module")
def report(synth_analysis, tmp_path_factory: pytest.TempPathFactory):
    pytest.importorskip("matplotlib")
    from nmbc.analysis.report import write_report

    return write_report(synth_analysis, tmp_path_factory.mktemp("report"))


def test_report_html_is_valid_and_images_are_pngs(report) -> None:
    text = report.html.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    c = Checker()
    c.feed(text)
    c.close()
    assert not c.errors and not c.stack
    assert len(c.images) == 5 + len(SUBJECTS)  # Figs 2, 3, 5, 6, 8 + one Fig. 4 per subject
    for src in c.images:
        p = report.folder / src
        assert p.is_file(), src
        data = p.read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, src
    for href in c.links:
        assert (report.folder / href).is_file(), href
    assert {p.name for p in report.csv} == {
        "table1.csv", "comparisons.csv", "strides.csv", "between_subjects.csv"
    }  # fmt: skip


def test_report_table1_has_subject_blocks_and_columns(report) -> None:
    text = report.html.read_text(encoding="utf-8")
    for s in SUBJECTS:
        assert f"Subject {s} (" in text
    for seg in PROTOCOL:
        if seg.kind == "condition":
            assert f"<th>{seg.label}</th>" in text
    assert "<th>transitions</th>" in text and "<th>complete experiment</th>" in text
    assert "Mann-Whitney U" in text or "Student t-test" in text  # tests are named


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*NMBC, *args], capture_output=True, text=True, timeout=300)


def test_cli_analyze(synth_dirs: list[Path], tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "rep"
    res = run("analyze", *map(str, synth_dirs[:2]), "--output", str(out))
    assert res.returncode == 0, res.stderr
    assert f"report: {out / 'report.html'}" in res.stdout.replace("\n", "")
    assert (out / "report.html").is_file() and (out / "table1.csv").is_file()


def test_cli_analyze_bad_input_one_line_exit_2(synth_dirs: list[Path], tmp_path: Path) -> None:
    res = run("analyze", str(tmp_path), "--output", str(tmp_path / "o"))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "recording.toml" in lines[0] and "Traceback" not in res.stderr
    bad = tmp_path / "c.csv"
    bad.write_text("start_s,end_s,label,kind\n0,5,a,rest\n")
    res = run("analyze", str(synth_dirs[0]), "--conditions", str(bad), "--output", str(tmp_path))
    assert res.returncode == 2 and "line 2" in res.stderr and str(bad) in res.stderr
    res = run("analyze", str(synth_dirs[0]), "--output", str(tmp_path / "o"))
    assert res.returncode == 2 and "no non-assisted recording" in res.stderr


def test_cli_gait_json(walk36: Path, tmp_path: Path) -> None:
    import json

    pytest.importorskip("matplotlib")
    res = run("gait", str(walk36), "--json", "--plot", str(tmp_path))
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)[str(walk36)]
    png = (tmp_path / "gait_walk36.png").read_bytes()
    assert png[:8] == PNG and len(png) > 10_000
    assert info["plot"] == str(tmp_path / "gait_walk36.png")
    assert info["l"]["grf"]["common_cycles"] == info["l"]["grf"]["reference_cycles"] == 52
    assert info["r"]["grf"]["matched_events"] == info["r"]["grf"]["reference_events"]


def test_core_imports_without_extras(tmp_path: Path) -> None:
    """nmbc.analysis and the CLI import without statsmodels and matplotlib; use names the extra."""
    code = (
        "import sys\n"
        "sys.modules['statsmodels'] = None\n"
        "sys.modules['matplotlib'] = None\n"
        "import nmbc.analysis, nmbc.cli.app\n"
        "from nmbc.analysis import mixed_model_test\n"
        "from nmbc.analysis.figures import fig2_hill_curves\n"
        "from nmbc.errors import MissingExtraError\n"
        "for f, extra in ((lambda: mixed_model_test([1.0] * 8, [1, 0] * 4, 'ab' * 4), 'stats'),\n"
        "                 (fig2_hill_curves, 'report')):\n"
        "    try:\n"
        "        f()\n"
        "    except MissingExtraError as e:\n"
        "        assert f'nmbc[{extra}]' in str(e), e\n"
        "    else:\n"
        "        raise AssertionError('no MissingExtraError')\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr
