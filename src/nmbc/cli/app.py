"""The ``nmbc`` application: command registration and the one error wrapper.

Errors a user can cause (an :class:`~nmbc.errors.NmbcError`) are printed as one line on stderr
and end the program with the error's exit code: 2 for bad input (files, configuration,
arguments), 3 for numerical failure, 4 for runtime or safety failure. ``--debug`` shows the full
traceback instead. Anything else is a bug and propagates.

Commands are registered lazily: :data:`COMMANDS` names each command, the ``nmbc.cli`` module
whose ``register(app)`` adds it, and the one line ``nmbc --help`` shows. A command's module (and
whatever it imports: scipy, numba, the model) is imported only when that command runs or shows
its own help, so ``nmbc --help`` and the light commands start in a fraction of a second.
To add a command: write ``nmbc/cli/<group>_cmd.py`` with ``register(app)`` and add one line here.
"""

from __future__ import annotations

import importlib
import logging
import sys
from difflib import get_close_matches
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup

from nmbc import __version__
from nmbc.cli._coercion import install as _fast_option_values
from nmbc.cli._common import err_console
from nmbc.errors import NmbcError

_fast_option_values()  # option values without importing pydantic (see nmbc.cli._coercion)

#: name → (module in ``nmbc.cli`` that registers it, its line in ``nmbc --help``), in the order
#: of the help. ``tests/cli/test_app.py`` checks each line against the command's own help.
COMMANDS: dict[str, tuple[str, str]] = {
    "inspect": (
        "inspect_cmd",
        "Show what a file holds: columns, rows, rate and units; or coordinates and muscles.",
    ),
    "estimate": (
        "model_cmd",
        "Joint torques and muscle outputs over a trial, written as OpenSim .sto files.",
    ),
    "evaluate": (
        "model_cmd",
        "R² and RMSE of the estimated torques against the trial's inverse dynamics.",
    ),
    "calibrate": (
        "calibrate_cmd",
        "Calibrate a subject's muscle parameters against inverse-dynamics torque.",
    ),
    "validate": (
        "validate_cmd",
        "Calibrate on some trials and score the torque on trials the calibration never saw.",
    ),
    "batch": (
        "batch_cmd",
        "Run every row of a manifest (a cohort), one Dask task per row.",
    ),
    "run": (
        "runtime_cmd",
        "Run the model on live LSL streams and publish torques and the exoskeleton command.",
    ),
    "replay": (
        "runtime_cmd",
        "Stream a recorded trial as LSL streams in real time (a test bench for `nmbc run`).",
    ),
    "analyze": (
        "analysis_cmd",
        "Gait cycles, assisted vs non-assisted statistics, Table 1 and figures as a report.",
    ),
    "gait": (
        "analysis_cmd",
        "Gait cycles from the knee angle, checked against heel strikes from the GRF.",
    ),
    "demo": (
        "demo_cmd",
        "Calibrate virtual subjects, run non-assisted and assisted walking, write the report.",
    ),
    "warmup": (
        "warmup_cmd",
        "Compile the model's kernels now (once after an install or update; cached afterwards).",
    ),
    "geometry": (
        "geometry_cmd",
        "Muscle-tendon lengths and moment arms: fit B-splines to an OpenSim model, check them "
        "against OpenSim, show a geometry file.",
    ),
    "subject": ("subject_cmd", "Create, import and check subject files."),
    "emg": ("emg_cmd", "EMG input stage: envelopes, MVC normalisation, channel quality."),
    "control": ("control_cmd", "Low-level torque control of the series elastic ankle actuator."),
    "recording": (
        "runtime_cmd",
        "Recordings made by `nmbc run --record`: export to OpenSim tables, summarise.",
    ),
}


class LazyGroup(TyperGroup):
    """The root group: lists :data:`COMMANDS` without importing them; imports a command's
    module when the command is resolved (run, or asked for its own ``--help``)."""

    def list_commands(self, ctx: Any) -> list[str]:
        return [*COMMANDS, *(n for n in self.commands if n not in COMMANDS)]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        cmd = self.commands.get(cmd_name)
        if cmd is None and cmd_name in COMMANDS:
            # For the command list of --help only: resolve_command loads the real one.
            return TyperCommand(cmd_name, help=COMMANDS[cmd_name][1])
        return cmd

    def load(self, cmd_name: str) -> Any:
        """The real command ``cmd_name`` (imports and registers its module)."""
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            module = importlib.import_module(f"nmbc.cli.{COMMANDS[cmd_name][0]}")
            holder = typer.Typer()
            module.register(holder)
            for name, cmd in typer.main.get_group(holder).commands.items():
                self.commands.setdefault(name, cmd)
        return self.commands.get(cmd_name)

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        if args:
            self.load(args[0])
        try:
            return self._click_resolve_command(ctx, args)
        except Exception as exc:  # click's UsageError ("No such command"): suggest close names
            message = getattr(exc, "message", None)
            matches = get_close_matches(args[0], self.list_commands(ctx)) if args else []
            if isinstance(message, str) and matches:
                names = ", ".join(map(repr, matches))
                exc.message = f"{message.rstrip('.')}. Did you mean {names}?"
            raise


app = typer.Typer(
    name="nmbc",
    help="Neuromechanical model-based control: EMG and joint angles to joint torques and "
    "exoskeleton commands.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
    cls=LazyGroup,
)


def _version(value: bool) -> None:
    if value:
        print(f"nmbc {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log progress details."),
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    from nmbc.cli._compiling import show_compilation

    show_compilation()


def _file_error(exc: OSError | UnicodeDecodeError) -> str:
    """One line for an OS or decoding error: the file(s), then what went wrong."""
    if isinstance(exc, UnicodeDecodeError):
        return f"a file is not UTF-8 text (byte {exc.start}: {exc.reason}); --debug shows which"
    names = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
    what = exc.strerror or type(exc).__name__
    return f"{' -> '.join(names)}: {what}" if names else f"{what} ({exc})"


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``nmbc`` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    try:
        app(args=args, prog_name="nmbc")
    except NmbcError as exc:
        if debug:
            raise
        err_console.print(f"nmbc: error: {exc}", highlight=False, markup=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except (OSError, UnicodeDecodeError) as exc:
        # A file the user named could not be read or written (permission denied, a folder
        # where a file is expected, a disk full, bytes that are not UTF-8): bad input, one line.
        if debug:
            raise
        err_console.print(
            f"nmbc: error: {_file_error(exc)}", highlight=False, markup=False, soft_wrap=True
        )
        sys.exit(2)
    except KeyboardInterrupt:
        err_console.print("nmbc: interrupted", highlight=False)
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
