"""``nmbc geometry fit | check | import-ceinms | show`` and the CLI's error contract."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cli_runner import run
from nmbc.geometry import Geometry


@pytest.fixture(scope="module")
def fitted_file(test_leg: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from nmbc.geometry.fit import fit_geometry

    path = tmp_path_factory.mktemp("cli") / "leg.json"
    fit_geometry(test_leg, ["gastro", "quad"], nodes=6, samples_per_interval=2).save(path)
    return path


def test_fit_writes_file_with_degrees_ranges(capsys, test_leg: Path, tmp_path: Path) -> None:
    out = tmp_path / "g.json"
    code, stdout, err = run(
        capsys, "geometry", "fit", str(test_leg), "--muscles", "biart,gastro",
        "--coordinates", "knee_ang,ankle_ang", "--range", "knee_ang=-100:0",
        "--nodes", "knee_ang=6,*=4", "--samples-per-interval", "2",
        "--source", "test model", "-o", str(out), "--json",
    )  # fmt: skip
    assert code == 0, err
    info = json.loads(stdout)
    assert info["output"] == str(out)
    geo = Geometry.load(out)
    assert geo.source == "test model"
    assert geo.ranges["knee_ang"] == pytest.approx((-1.7453292519943295, 0.0))
    assert geo.ranges["ankle_ang"] == pytest.approx((-0.7, 0.6))  # the model's range
    assert [c.nodes for c in geo.coordinates] == [6, 4]
    assert geo.crossed("biart") == ("knee_ang",)
    assert "nmbc geometry fit" in geo.provenance["command"]
    assert len(geo.model.sha256 or "") == 64


def test_check_json_keys_and_threshold(capsys, test_leg: Path, fitted_file: Path) -> None:
    args = ["geometry", "check", str(test_leg), str(fitted_file), "--poses", "30", "--json"]
    code, stdout, err = run(capsys, *args)
    assert code == 0, err
    report = json.loads(stdout)
    assert set(report) == {
        "poses", "n_poses", "seed", "max_length_error_mm", "max_moment_arm_error_mm",
        "max_effective_moment_arm_error_mm", "per_muscle",
    }  # fmt: skip
    assert set(report["per_muscle"]) == {"gastro", "quad"}
    per = report["per_muscle"]["gastro"]["per_coordinate"]["knee_ang"]
    assert set(per) == {
        "max_geometric_error_mm", "rms_geometric_error_mm", "max_effective_error_mm",
        "rms_effective_error_mm", "max_effective_minus_geometric_mm",
    }  # fmt: skip
    assert report["per_muscle"]["gastro"]["max_length_error_mm"] <= report["max_length_error_mm"]
    code, _, err = run(capsys, *args, "--max-moment-arm-error-mm", "1e-9")
    assert code == 3 and "moment-arm error" in err and err.count("\n") == 1
    code, stdout, _ = run(capsys, "geometry", "check", str(test_leg), str(fitted_file),
                          "--poses", "10", "--range", "knee_ang=-60:-30")  # fmt: skip
    assert code == 0 and "10 random poses" in stdout


def test_show_and_import_ceinms(capsys, fitted_file: Path, reference: Path, tmp_path: Path) -> None:
    code, stdout, _ = run(capsys, "geometry", "show", str(fitted_file), "--json")
    info = json.loads(stdout)
    assert code == 0 and {m["name"] for m in info["muscles"]} == {"gastro", "quad"}
    assert "knee_ang" in info["muscles"][0]["breakpoints"]
    code, stdout, _ = run(capsys, "geometry", "show", str(fitted_file))
    assert code == 0 and "gastro" in stdout
    out = tmp_path / "ceinms.json"
    code, _, err = run(
        capsys, "geometry", "import-ceinms", str(reference / "config" / "SplineCoeff"), "-o",
        str(out),
    )  # fmt: skip
    assert code == 0, err
    assert len(Geometry.load(out).muscle_names) == 11


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--range", "knee_ang=-100"], "NAME=MIN:MAX"),
        (["--range", "knee_ang=a:b"], "numbers"),
        (["--range", "knee_ang=0:-10"], "MIN < MAX"),
        (["--nodes", "many"], "--nodes"),
        (["--nodes", "knee_ang=0"], "≥ 1"),
        (["--muscles", "nope"], "muscle 'nope'"),
        (["--coordinates", "patella_ang"], "dependent"),
    ],
)
def test_fit_bad_input_exits_2_with_one_line(capsys, test_leg: Path, tmp_path: Path, args,
                                             needle) -> None:  # fmt: skip
    base = ["geometry", "fit", str(test_leg), "--muscles", "gastro", "-o", str(tmp_path / "x")]
    if args[0] == "--muscles":
        base[4] = args[1]
        args = []
    code, _, err = run(capsys, *base, *args)
    assert code == 2, err
    assert needle in err and err.startswith("nmbc: error:") and err.count("\n") == 1


def test_bad_files_exit_2(capsys, test_leg: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "nmbc-geometry"}')
    code, _, err = run(capsys, "geometry", "check", str(test_leg), str(bad))
    assert code == 2 and str(bad) in err and "invalid geometry file" in err
    code, _, err = run(capsys, "geometry", "show", str(tmp_path / "none.json"))
    assert code == 2 and "not found" in err
    code, _, err = run(capsys, "geometry", "import-ceinms", str(tmp_path), "-o", str(bad))
    assert code == 2 and "Coefficients" in err


def test_console_script_error_contract(tmp_path: Path) -> None:
    # The real process: one line on stderr and exit code 2.
    res = subprocess.run(
        [sys.executable, "-m", "nmbc.cli.app", "geometry", "show", str(tmp_path / "none.json")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "geometry file not found" in res.stderr


def test_cli_defaults_are_the_librarys() -> None:
    # geometry_cmd repeats them so that --help does not import numba.
    from nmbc.cli import geometry_cmd
    from nmbc.geometry import fit

    for name in ("DEFAULT_NODES", "DEFAULT_SAMPLES_PER_INTERVAL", "DEFAULT_VALIDATION_POSES",
                 "DEFAULT_MAX_REFINEMENTS", "DEFAULT_MAX_POSES"):  # fmt: skip
        assert getattr(geometry_cmd, name) == getattr(fit, name), name
    assert geometry_cmd._parse_tolerance("0.1,0.5") == pytest.approx(fit.DEFAULT_TOLERANCE)


def test_progress_bars_draw_counts_on_a_terminal(test_leg: Path) -> None:
    import io

    from rich.console import Console

    from nmbc.cli._progress import progress_bars
    from nmbc.geometry.fit import fit

    buf = io.StringIO()
    con = Console(file=buf, force_terminal=True, width=120)
    with progress_bars(True, con) as progress:
        res = fit(test_leg, ["biart"], nodes=4, validation_poses=20, progress=progress)
    text = buf.getvalue()
    n = res.geometry.fit_info["opensim_poses"]
    assert "sampling biart over hip_flex, knee_ang" in text and "ETA" in text
    assert "crossed coordinates" in text and "checking biart" in text
    assert "/" in text and n > 0
    quiet = io.StringIO()
    with progress_bars(True, Console(file=quiet)) as progress:  # not a terminal: nothing drawn
        progress("stage", 1, 2)
    assert quiet.getvalue() == ""


@pytest.mark.parametrize("text", ["0.1", "off", "0.1,0.5", "a,b", "0,1", "1,2,3"])
def test_parse_tolerance(text: str) -> None:
    from nmbc.cli.geometry_cmd import _parse_tolerance
    from nmbc.errors import ConfigError

    if text in ("a,b", "0,1", "1,2,3"):
        with pytest.raises(ConfigError, match="--tolerance"):
            _parse_tolerance(text)
    else:
        got = _parse_tolerance(text)
        want = {"0.1": (1e-4, 1e-4), "off": None, "0.1,0.5": (1e-4, 5e-4)}[text]
        assert got == (pytest.approx(want) if want else None)
