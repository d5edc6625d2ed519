"""Trial options shared by the commands that take a trial (``estimate``, ``evaluate``,
``calibrate``): the trial as ``PATH`` (folder or trial TOML, optionally ``@START:END`` or
``@t=START:END``) and/or explicit files ``--emg --angles --torques --grf``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from nmbc.errors import ConfigError

TRIAL_HELP = (
    "Trial folder (CEINMS layout) or trial TOML naming its files, as PATH, PATH@START:END "
    "(s from the first frame) or PATH@t=START:END (file time); or give --emg/--angles."
)
EMG = typer.Option(None, "--emg", help="EMG envelopes file (.sto/.mot) of the trial.")
ANGLES = typer.Option(None, "--angles", help="Joint angles file (IK, coordinates .sto/.mot).")
TORQUES = typer.Option(None, "--torques", help="Inverse-dynamics file (.sto) of the trial.")
GRF = typer.Option(None, "--grf", help="Ground reaction forces file (.mot) of the trial.")


def explicit(emg: Path | None, angles: Path | None, torques: Path | None, grf: Path | None):
    """The explicit files given, as ``load_trial`` keywords (empty if none)."""
    return {
        k: v
        for k, v in (("emg", emg), ("angles", angles), ("torques", torques), ("grf", grf))
        if v is not None
    }


def load_cli_trial(spec: str | None, files: dict[str, Any]):
    """One trial from ``spec`` and/or explicit files (which override the folder's)."""
    from nmbc.io.trial import load_trial

    if spec is None and not files:
        raise ConfigError("give a trial (folder or trial TOML) or its files (--emg, --angles)")
    if spec is None and ("emg" not in files or "angles" not in files):
        raise ConfigError("a trial from explicit files needs at least --emg and --angles")
    return load_trial(spec, **files)


def cli_trials(specs: list[str], files: dict[str, Any]) -> list:
    """Trials of ``calibrate``: the specs, and one more trial made of the explicit files."""
    out: list = list(specs)
    if files:
        if "emg" not in files or "angles" not in files:
            raise ConfigError("a trial from explicit files needs at least --emg and --angles")
        out.append(load_cli_trial(None, files))
    if not out:
        raise ConfigError("give at least one trial (folder or trial TOML) or --emg/--angles")
    return out
