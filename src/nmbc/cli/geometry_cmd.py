"""``nmbc geometry fit | check | import-ceinms | show``: B-spline muscle-tendon geometry."""

from __future__ import annotations

import math
import shlex
from pathlib import Path

import typer
from rich.table import Table as RichTable

from nmbc.cli._common import console, print_json
from nmbc.errors import ConfigError, DataError, NmbcError

# Defaults shown in --help; the values live in nmbc.geometry.fit, which imports numba and so is
# imported only when a command runs.
DEFAULT_NODES = 8
DEFAULT_SAMPLES_PER_INTERVAL = 3
DEFAULT_VALIDATION_POSES = 500
DEFAULT_MAX_REFINEMENTS = 16
DEFAULT_MAX_POSES = 400_000

RANGE_HELP = (
    "Fitted range of one coordinate as NAME=MIN:MAX, in DEGREES for rotational coordinates "
    "(metres for translational ones), e.g. knee_angle_r=-100:0. Repeat for several. Default: "
    "the model's range."
)


class ThresholdExceeded(NmbcError, ArithmeticError):
    """The check found errors above the limits given on the command line."""

    exit_code = 3


class ToleranceNotMet(NmbcError, ArithmeticError):
    """A fitted spline could not reach the tolerance (the file was written anyway)."""

    exit_code = 3


def _parse_tolerance(text: str) -> tuple[float, float] | None:
    """``LENGTH_MM,MOMENT_ARM_MM`` (or one number for both) → metres; 'off' → None."""
    t = text.strip().lower()
    if t in ("off", "none"):
        return None
    parts = [p.strip() for p in t.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(
            f"--tolerance '{text}': expected LENGTH_MM,MOMENT_ARM_MM (e.g. 0.1,0.5) or 'off'"
        ) from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or not all(math.isfinite(v) and v > 0 for v in vals):
        raise ConfigError(f"--tolerance '{text}': need two positive numbers in mm")
    return vals[0] * 1e-3, vals[1] * 1e-3


def _print_check(report, crossed: dict[str, tuple[str, ...]]) -> None:
    where = (
        f"{report.n_poses} random poses (seed {report.seed})"
        if report.source == "random poses"
        else f"{report.n_poses} frames of {report.source}"
        + (
            f" ({report.out_of_range_frames} outside the fitted ranges left out)"
            if report.out_of_range_frames
            else ""
        )
    )
    console.print(
        f"{where}: max length error {report.max_length_error_mm:.4f} mm, max moment-arm "
        f"error {report.max_moment_arm_error_mm:.4f} mm (geometric −dL/dq), "
        f"{report.max_effective_moment_arm_error_mm:.4f} mm (effective, computeMomentArm)",
        highlight=False,
    )
    tab = RichTable(
        "muscle", "len max", "len rms", "about", "geo max", "geo rms", "eff max", "eff rms",
        "eff−geo", box=None,
    )  # fmt: skip
    for m, c in report.per_muscle.items():
        first = True
        for coord, v in c.per_coordinate.items():
            if coord not in crossed.get(m, ()) and not v.max_geometric_error_mm > 1e-6:
                continue  # not crossed and 0 as it must be
            tab.add_row(
                m if first else "",
                f"{c.max_length_error_mm:.4f}" if first else "",
                f"{c.rms_length_error_mm:.4f}" if first else "",
                coord,
                f"{v.max_geometric_error_mm:.4f}",
                f"{v.rms_geometric_error_mm:.4f}",
                f"{v.max_effective_error_mm:.4f}",
                f"{v.rms_effective_error_mm:.4f}",
                f"{v.max_effective_minus_geometric_mm:.4f}",
            )
            first = False
    console.print(tab)
    console.print(
        "(errors in mm against OpenSim: geo = geometric moment arm −dL/dq, eff = effective, "
        "computeMomentArm; eff−geo = OpenSim's own difference between the two. Rows: the "
        "coordinates each muscle crosses. A large eff error with a small geo one and a large "
        "eff−geo is OpenSim's computeMomentArm differing from −dL/dq, not the spline's error)"
    )


def _split(text: str | None) -> list[str] | None:
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ConfigError(f"expected a comma-separated list of names, got '{text}'")
    return items


def _parse_nodes(text: str) -> int | dict[str, int]:
    text = text.strip()
    if "=" not in text:
        try:
            n = int(text)
        except ValueError:
            raise ConfigError(f"--nodes '{text}': expected an integer or NAME=N,...") from None
        if n < 1:
            raise ConfigError(f"--nodes must be ≥ 1, got {n}")
        return n
    out: dict[str, int] = {}
    for part in text.split(","):
        name, _, val = part.partition("=")
        try:
            n = int(val)
        except ValueError:
            raise ConfigError(f"--nodes '{part}': expected NAME=N with an integer N") from None
        if n < 1:
            raise ConfigError(f"--nodes '{part}': N must be ≥ 1")
        out[name.strip()] = n
    return out


def _ranges(items: list[str] | None) -> dict[str, tuple[float, float]]:
    from nmbc.geometry.fit import parse_range

    out: dict[str, tuple[float, float]] = {}
    for text in items or []:
        name, lo, hi = parse_range(text)
        if name in out:
            raise ConfigError(f"--range given twice for '{name}'")
        out[name] = (lo, hi)
    return out


def _summary(geo) -> dict:
    return {
        "model": geo.model.name,
        "source": geo.source,
        "coordinates": [
            {
                "name": c.name,
                "range": [c.lo, c.hi],
                "range_deg": [math.degrees(c.lo), math.degrees(c.hi)]
                if c.motion_type == "rotational"
                else None,
                "nodes": c.nodes,
            }
            for c in geo.coordinates
        ],
        "muscles": [
            {
                "name": s.name,
                "coordinates": list(s.coordinates),
                "breakpoints": {
                    a.coordinate: list(a.interior_breaks) for a in s.axes if a.interior_breaks
                },
                "intervals": {a.coordinate: list(a.intervals) for a in s.axes},
                "coefficients": int(s.coefficients.size),
                "fit_max_error_mm": None
                if s.name not in geo.fit_errors
                else geo.fit_errors[s.name][0] * 1e3,
                "validation": None
                if s.name not in geo.validation
                else {
                    "max_length_error_mm": geo.validation[s.name].max_length_error * 1e3,
                    "max_moment_arm_error_mm": geo.validation[s.name].max_moment_arm_error * 1e3,
                    "worst_coordinate": geo.validation[s.name].worst_coordinate,
                    "tolerance_met": geo.validation[s.name].tolerance_met,
                },
            }
            for s in geo.splines
        ],
        "held_coordinates": geo.held_coordinates,
    }


def _print_summary(info: dict) -> None:
    console.print(f"[bold]{info['model']}[/]: {info['source']}")
    tab = RichTable("coordinate", "range", "nodes", box=None)
    for c in info["coordinates"]:
        r = c["range_deg"] or c["range"]
        unit = "°" if c["range_deg"] else " m"
        tab.add_row(c["name"], f"{r[0]:.1f} … {r[1]:.1f}{unit}", str(c["nodes"]))
    console.print(tab)
    tab = RichTable(
        "muscle", "coordinates (intervals)", "breakpoints (°)", "fit max (mm)",
        "held-out length / moment arm max (mm)", box=None,
    )  # fmt: skip
    for m in info["muscles"]:
        bp = "; ".join(
            f"{c}: " + ", ".join(f"{math.degrees(v):.2f}" for v in vals)
            for c, vals in m["breakpoints"].items()
            if len(vals) <= 6
        )
        crowded = [c for c, vals in m["breakpoints"].items() if len(vals) > 6]
        if crowded:
            bp += ("; " if bp else "") + ", ".join(
                f"{c}: {len(m['breakpoints'][c])} breaks" for c in crowded
            )
        err = "" if m["fit_max_error_mm"] is None else f"{m['fit_max_error_mm']:.2g}"
        v = m.get("validation")
        val = ""
        if v is not None:
            val = f"{v['max_length_error_mm']:.3g} / {v['max_moment_arm_error_mm']:.3g}"
            val += "" if v["tolerance_met"] else " [red](misses the tolerance)[/]"
        cols = ", ".join(f"{c} ({sum(n)})" for c, n in m["intervals"].items())
        tab.add_row(m["name"], cols, bp, err, val)
    console.print(tab)


def register(app: typer.Typer) -> None:
    """Add the ``geometry`` group to the application."""
    geo_app = typer.Typer(
        help="Muscle-tendon lengths and moment arms: fit B-splines to an OpenSim model, check "
        "them against OpenSim, show a geometry file.",
        no_args_is_help=True,
    )
    app.add_typer(geo_app, name="geometry")

    @geo_app.command(
        "fit",
        help="Fit one tensor-product cubic B-spline per muscle to OpenSim's muscle-tendon "
        "lengths, to a tolerance checked on held-out poses. Exits with code 3 if a muscle "
        "cannot meet it (the file is written anyway, with the errors reached; the message "
        "names the muscle, coordinate, pose region and why).",
    )
    def fit(
        model: Path = typer.Argument(..., help="OpenSim .osim model."),
        muscles: str = typer.Option(..., "--muscles", help="Comma-separated muscle names."),
        output: Path = typer.Option(..., "--output", "-o", help="Geometry file to write (.json)."),
        coordinates: str | None = typer.Option(
            None,
            "--coordinates",
            help="Comma-separated coordinates to fit over (others held at their default "
            "values). Default: every free coordinate each muscle crosses.",
        ),
        nodes: str = typer.Option(
            str(DEFAULT_NODES),
            "--nodes",
            help="Starting spline intervals over each coordinate's range (CEINMS 'nodes': N "
            "intervals, N + 3 coefficients per axis), or per coordinate as NAME=N,... ('*=N' "
            "for the rest); refined where --tolerance needs it.",
        ),
        range_: list[str] | None = typer.Option(None, "--range", help=RANGE_HELP),
        samples: int = typer.Option(
            DEFAULT_SAMPLES_PER_INTERVAL,
            "--samples-per-interval",
            help="OpenSim samples per spline interval and axis.",
        ),
        tolerance: str = typer.Option(
            "0.1,0.5",
            "--tolerance",
            help="LENGTH_MM,MOMENT_ARM_MM the spline must meet on held-out random poses (the "
            "moment arm against −dL/dq of OpenSim's lengths), refining nodes and adding breaks "
            "until it does; 'off': keep the --nodes grid as it is.",
        ),
        validation_poses: int = typer.Option(
            DEFAULT_VALIDATION_POSES,
            "--validation-poses",
            help="Held-out random poses per group of muscles sharing coordinates.",
        ),
        max_refinements: int = typer.Option(
            DEFAULT_MAX_REFINEMENTS, "--max-refinements", help="Refinement rounds at most."
        ),
        max_poses: int = typer.Option(
            DEFAULT_MAX_POSES,
            "--max-poses",
            help="Largest grid of OpenSim poses for one group of muscles.",
        ),
        seed: int = typer.Option(0, "--seed", help="Seed of the held-out poses."),
        source: str | None = typer.Option(
            None, "--source", help="Where the model comes from, stored in the file."
        ),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Fit splines to a tolerance (help text in the decorator)."""
        from nmbc.cli._progress import progress_bars
        from nmbc.geometry.fit import fit as fit_splines

        names = _split(muscles) or []
        tol = _parse_tolerance(tolerance)
        parsed_nodes = _parse_nodes(nodes)
        parsed_ranges = _ranges(range_)
        # The command as parsed (not sys.argv, which differs when called through main(argv)).
        cmd = ["nmbc", "geometry", "fit", str(model), "--muscles", ",".join(names)]
        if coordinates:
            cmd += ["--coordinates", coordinates]
        cmd += ["--nodes", nodes]
        for r in range_ or []:
            cmd += ["--range", r]
        cmd += ["--samples-per-interval", str(samples), "--tolerance", tolerance]
        if source:
            cmd += ["--source", source]
        cmd += ["--output", str(output)]
        with progress_bars(not (quiet or as_json)) as progress:
            res = fit_splines(
                model,
                names,
                coordinates=_split(coordinates),
                ranges=parsed_ranges,
                nodes=parsed_nodes,
                samples_per_interval=samples,
                tolerance=tol,
                validation_poses=validation_poses,
                max_refinements=max_refinements,
                max_poses=max_poses,
                seed=seed,
                source=source,
                command=shlex.join(cmd),
                ranges_in_degrees=True,
                progress=progress,
            )
        geo = res.geometry
        geo.save(output)
        info = _summary(geo) | {
            "output": str(output),
            "fit": geo.fit_info,
            "notes": list(res.notes),
            "tolerance_misses": [
                {
                    "muscle": x.muscle,
                    "coordinate": x.coordinate,
                    "quantity": x.quantity,
                    "error_mm": x.error * 1e3,
                    "tolerance_mm": x.tolerance * 1e3,
                    "region": x.region_text(),
                    "reason": x.reason,
                }
                for x in res.misses
            ],
        }
        if as_json:
            print_json(info)
        else:
            _print_summary(info)
            for note in res.notes:
                console.print(f"[yellow]note[/]: {note}", highlight=False)
            console.print(
                f"wrote {output}: {len(geo.splines)} muscles, "
                f"{geo.fit_info['opensim_poses']} OpenSim poses, {geo.fit_info['seconds']} s"
            )
        if res.misses:
            raise ToleranceNotMet(
                f"{len(res.misses)} muscle(s) miss the tolerance ({tolerance} mm): "
                + " | ".join(x.message() for x in res.misses)
                + f". {output} was written with the errors reached; restrict --range there "
                "or relax --tolerance"
            )

    @geo_app.command(
        "check",
        help="Compare lengths and moment arms with OpenSim at random poses inside the fitted "
        "ranges (and at a trial's poses): per muscle and coordinate, the error against the "
        "geometric moment arm −dL/dq (the spline's own) and against computeMomentArm (the "
        "effective one).",
    )
    def check(
        model: Path = typer.Argument(..., help="OpenSim .osim model the geometry was fitted to."),
        geometry: str = typer.Argument(
            ..., help="Geometry file (.json) or the name of a shipped one (nmbc geometry list)."
        ),
        poses: int = typer.Option(500, "--poses", help="Number of random poses."),
        seed: int = typer.Option(0, "--seed", help="Seed of the random poses."),
        range_: list[str] | None = typer.Option(
            None,
            "--range",
            help="Draw poses from a sub-range NAME=MIN:MAX (DEGREES for rotational "
            "coordinates), inside the fitted range. Repeat for several.",
        ),
        trial: Path | None = typer.Option(
            None,
            "--trial",
            help="Also check at the frames of this coordinates table (ik.sto); frames outside "
            "the fitted ranges are counted and left out.",
        ),
        trial_step: int = typer.Option(1, "--trial-step", help="Use every K-th frame of --trial."),
        effective: bool = typer.Option(
            True,
            "--effective/--no-effective",
            help="Also compare with OpenSim's computeMomentArm (the effective moment arm).",
        ),
        max_length_mm: float | None = typer.Option(
            None, "--max-length-error-mm", help="Exit with code 3 if the length error is larger."
        ),
        max_arm_mm: float | None = typer.Option(
            None,
            "--max-moment-arm-error-mm",
            help="Exit with code 3 if the (geometric) moment-arm error is larger.",
        ),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Check a geometry against OpenSim (help text in the decorator)."""
        from nmbc.cli._progress import progress_bars
        from nmbc.geometry import Geometry
        from nmbc.geometry.check import check_geometry
        from nmbc.geometry.packaged import resolve_geometry

        geo_path = resolve_geometry(geometry)
        geo = Geometry.load(geo_path)
        kinds = {c.name: c.motion_type for c in geo.coordinates}
        sub = {}
        for name, (lo, hi) in _ranges(range_).items():
            if name not in kinds:
                raise ConfigError(f"--range: '{name}' is not a coordinate of {geometry}")
            sub[name] = (
                (math.radians(lo), math.radians(hi)) if kinds[name] == "rotational" else (lo, hi)
            )
        if trial is not None and not trial.is_file():
            raise DataError("trial file not found", trial)
        with progress_bars(not (quiet or as_json)) as progress:
            report = check_geometry(
                model, geo, n_poses=poses, seed=seed, ranges=sub, trial=trial,
                trial_step=trial_step, effective=effective, progress=progress,
            )  # fmt: skip
        if as_json:
            print_json(report.to_json())
        else:
            crossed = {s.name: s.coordinates for s in geo.splines}
            _print_check(report, crossed)
            if report.trial is not None:
                console.print()
                _print_check(report.trial, crossed)
        over = []
        if max_length_mm is not None and report.max_length_error_mm > max_length_mm:
            over.append(f"length error {report.max_length_error_mm:.4g} mm > {max_length_mm} mm")
        if max_arm_mm is not None and report.max_moment_arm_error_mm > max_arm_mm:
            over.append(
                f"moment-arm error {report.max_moment_arm_error_mm:.4g} mm > {max_arm_mm} mm"
            )
        if over:
            raise ThresholdExceeded("; ".join(over))

    @geo_app.command("list")
    def list_(as_json: bool = typer.Option(False, "--json", help="Print JSON.")) -> None:
        """The geometries shipped with nmbc: give their name to --geometry or geometry check."""
        from nmbc.geometry.packaged import describe_packaged

        shipped = describe_packaged()
        if as_json:
            print_json(
                [
                    {
                        "name": g.name,
                        "path": str(g.path),
                        "source": g.source,
                        "muscles": list(g.muscles),
                        "coordinates": {
                            c: {
                                "range": list(r),
                                "range_deg": [math.degrees(r[0]), math.degrees(r[1])]
                                if g.motion_types[c] == "rotational"
                                else None,
                            }
                            for c, r in g.ranges.items()
                        },
                    }
                    for g in shipped
                ]
            )
            return
        tab = RichTable("name", "muscles", "coordinates (fitted range)", box=None)
        for g in shipped:
            coords = ", ".join(
                f"{c} {math.degrees(r[0]):.0f}…{math.degrees(r[1]):.0f}°"
                if g.motion_types[c] == "rotational"
                else f"{c} {r[0]:.3g}…{r[1]:.3g} m"
                for c, r in g.ranges.items()
            )
            tab.add_row(g.name, f"{len(g.muscles)}: {', '.join(g.muscles)}", coords)
        console.print(tab)
        for g in shipped:
            console.print(f"{g.name}: {g.source} ({g.path})", highlight=False)

    @geo_app.command("import-ceinms")
    def import_ceinms(
        source: Path = typer.Argument(
            ..., help="Folder with CEINMS *_Coefficients_*.bin files, or one such file."
        ),
        output: Path = typer.Option(..., "--output", "-o", help="Geometry file to write (.json)."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
    ) -> None:
        """Convert CEINMS / CEINMS-RT spline coefficients into an nmbc geometry file."""
        from nmbc.geometry.ceinms import read_ceinms_splines

        geo = read_ceinms_splines(source)
        geo.save(output)
        info = _summary(geo) | {"output": str(output)}
        if as_json:
            print_json(info)
        else:
            _print_summary(info)
            console.print(f"wrote {output}: {len(geo.splines)} muscles")

    @geo_app.command("show")
    def show(
        geometry: str = typer.Argument(
            ..., help="Geometry file (.json) or the name of a shipped one (nmbc geometry list)."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """What a geometry file holds: model, coordinates and ranges, muscles and breakpoints."""
        from nmbc.geometry import Geometry
        from nmbc.geometry.packaged import resolve_geometry

        info = _summary(Geometry.load(resolve_geometry(geometry)))
        if as_json:
            print_json(info)
        else:
            _print_summary(info)
