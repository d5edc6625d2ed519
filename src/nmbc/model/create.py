"""Create a subject from an OpenSim model (``nmbc subject create``; needs the opensim extra).

Everything that can be checked without OpenSim is checked first (muscles, tendon model, channel
mapping, the geometry file and the degrees of freedom it allows), so an argument error is
reported at once instead of after loading the model. The model is then read for its muscle
parameters only (no multibody system is built).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping, Sequence
from os import PathLike
from pathlib import Path

from nmbc.errors import ConfigError, DataError
from nmbc.model.subject import Subject, subject_file

__all__ = ["create_subject"]

log = logging.getLogger(__name__)


def create_subject(
    osim: str | PathLike[str],
    muscles: Sequence[str],
    geometry: str | PathLike[str],
    output: str | PathLike[str] | None = None,
    *,
    dofs: Sequence[str] | None = None,
    channels: Mapping[str, Sequence[str]] | None = None,
    name: str | None = None,
    tendon: str = "elastic",
    damping: float = 0.5,
    progress: Callable[[str, int, int], None] | None = None,
) -> Subject:
    """A subject with the model's published muscle parameters.

    Parameters
    ----------
    osim
        OpenSim model (scaled to the person, ideally).
    muscles
        Muscles to include (OpenSim names); each must be in the geometry.
    geometry
        The nmbc geometry file for these muscles, or the name of a shipped one
        (``nmbc geometry list``); stored relative to ``output``'s folder.
    output
        Where the subject will be written (only to make ``geometry`` relative).
    dofs
        Degrees of freedom; by default every coordinate of the geometry one of the muscles
        crosses (in the geometry's order). Each DOF lists the chosen muscles whose spline
        depends on it: the DOFs are the geometry's, so every one has moment arms.
    channels
        EMG channel → muscles; by default one channel per muscle, named after it.
    name
        Subject name; the model's name by default.
    tendon
        ``"elastic"`` or ``"stiff"`` for ``[model]``.
    damping
        Fibre damping for every muscle.
    progress
        ``progress(stage, done, total)`` for a progress bar (reading the model).

    Raises
    ------
    ConfigError
        A bad argument (before OpenSim is loaded) or a muscle missing from the model.
    DataError
        A missing or invalid model or geometry file.

    Notes
    -----
    F_max, L_opt, L_slack and the pennation angle come from the model; the shape factor starts
    at −0.001 (almost linear), strength at 1, C1 = C2 = −0.5 and no delay: calibrate them.
    """
    from nmbc.geometry import Geometry
    from nmbc.geometry.packaged import resolve_geometry

    muscles = list(muscles)
    if not muscles:
        raise ConfigError("--muscles: give at least one muscle")
    dup = sorted({m for m in muscles if muscles.count(m) > 1})
    if dup:
        raise ConfigError(f"--muscles: {', '.join(dup)} listed twice")
    if tendon not in ("elastic", "stiff"):
        raise ConfigError(f"--tendon must be elastic or stiff, got '{tendon}'")
    chans = (
        {m: [m] for m in muscles} if channels is None else {k: list(v) for k, v in channels.items()}
    )
    for ch, ms in chans.items():
        unknown = [m for m in ms if m not in muscles]
        if unknown:
            raise ConfigError(
                f"--channel {ch}: {', '.join(unknown)} not among --muscles ({', '.join(muscles)})"
            )
    osim_path = Path(osim)
    if not osim_path.is_file():
        raise DataError("model file not found", osim_path)
    if osim_path.suffix.lower() != ".osim":
        raise DataError("--osim expects an OpenSim model (.osim)", osim_path)
    geo_path = resolve_geometry(geometry)
    geo = Geometry.load(geo_path)
    missing = [m for m in muscles if m not in geo.muscle_names]
    if missing:
        raise ConfigError(
            f"--geometry {geo_path}: no spline for {', '.join(missing)} (it has "
            f"{', '.join(geo.muscle_names)})"
        )
    crossed = {m: geo.crossed(m) for m in muscles}
    if dofs is None:
        dofs = [c for c in geo.coordinate_names if any(c in crossed[m] for m in muscles)]
    dof_map: dict[str, list[str]] = {}
    for d in dofs:
        if d not in geo.coordinate_names:
            raise ConfigError(
                f"--dofs: '{d}' is not a coordinate of the geometry {geo_path.name} "
                f"({', '.join(geo.coordinate_names)})"
            )
        members = [m for m in muscles if d in crossed[m]]
        if not members:
            raise ConfigError(f"--dofs: no chosen muscle crosses '{d}' in the geometry")
        dof_map[d] = members

    from nmbc.io.osim import muscle_parameters

    report = progress or (lambda stage, done, total: None)
    report("reading the model", 0, 1)
    model_name, sha, params = muscle_parameters(osim_path, muscles)
    report("reading the model", 1, 1)
    if geo.model.sha256 and sha != geo.model.sha256:
        log.warning(
            "the geometry %s was fitted to %s (%s), not to %s: its lengths and moment arms "
            "may not be this model's",
            geo_path.name,
            geo.model.file,
            geo.model.name,
            osim_path.name,
        )
    entries = {m: {**params[m], "damping": damping} for m in muscles}
    out_dir = Path(output).parent if output is not None else Path.cwd()
    try:
        geo_text = os.path.relpath(geo_path.resolve(), out_dir.resolve())
    except ValueError:
        geo_text = str(geo_path.resolve())
    return subject_file(
        name=name or model_name,
        geometry=geo_text.replace(os.sep, "/"),
        muscles=entries,
        dofs=dof_map,
        channels=chans,
        model={"mode": "nmbc", "tendon": tendon},
        emg={"mvc": {c: 1.0 for c in chans}},
        description=f"Created from OpenSim model {osim_path.name} (uncalibrated)",
    )
