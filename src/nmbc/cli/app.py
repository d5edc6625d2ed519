"""The ``nmbc`` application: command registration and the one error wrapper.

Errors a user can cause (an :class:`~nmbc.errors.NmbcError`) are printed as one line on stderr
and end the program with the error's exit code: 2 for bad input (files, configuration,
arguments), 3 for numerical failure, 4 for runtime or safety failure. ``--debug`` shows the full
traceback instead. Anything else is a bug and propagates.
"""

from __future__ import annotations

import logging
import sys

import typer

from nmbc import __version__
from nmbc.cli import (
    analysis_cmd,
    calibrate_cmd,
    control_cmd,
    demo_cmd,
    emg_cmd,
    geometry_cmd,
    inspect_cmd,
    model_cmd,
    runtime_cmd,
    subject_cmd,
    validate_cmd,
)
from nmbc.cli._common import err_console
from nmbc.errors import NmbcError

app = typer.Typer(
    name="nmbc",
    help="Neuromechanical model-based control: EMG and joint angles to joint torques and "
    "exoskeleton commands.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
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


# Each command module registers its commands (in the order of ``nmbc --help``).
for _module in (
    inspect_cmd,
    geometry_cmd,
    subject_cmd,
    model_cmd,
    emg_cmd,
    calibrate_cmd,
    validate_cmd,
    control_cmd,
    runtime_cmd,
    analysis_cmd,
    demo_cmd,
):
    _module.register(app)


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
