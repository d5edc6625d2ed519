"""Plausible ranges of what nmbc reads, and the checks that refuse the rest.

A file can be well formed and still hold numbers no person produces: a cell of ``1e308``, an
``ik.sto`` in degrees whose header does not say so, a torque in N·mm. nmbc would compute on
with them and print a wrong result with exit 0 (an EMG cell of 1e308 became an activation of
124 and a −230 N·m torque, and calibration fitted the glitch). The checks here refuse such input
with a :class:`~nmbc.errors.DataError` naming the file, the column and the row, and say what is
plausible. The bounds are generous on purpose: they catch garbage and unit mistakes, not
unusual movement; none was chosen by looking at a trial.

Ranges
------
Joint angles
    Rotational coordinates within a full turn (|q| ≤ 2π rad); the lower-limb joint angles
    within the generous physical ranges of :data:`JOINT_RANGES_DEG` (the runtime's safety
    monitor uses the same ranges on live streams). Translations within ±1 km.
Angles in degrees without ``inDegrees``
    Refused, not converted: a table whose header does not say ``inDegrees`` and whose angles
    exceed a full turn is almost surely in degrees, but "almost" is a guess, and a guess that
    is wrong converts radians by π/180 without a sound. The fix is one header line, named in
    the message. (OpenSim's own IK and ID write ``inDegrees``; a table without it came from
    elsewhere, and its author knows its unit.)
Joint torques (inverse dynamics)
    |moment| ≤ 5000 N·m, |force| ≤ 1e5 N (an order of magnitude above any human joint; N·mm
    or a glitch is far above).
EMG
    Raw EMG by its unit: |x| ≤ 10 V (an amplifier's output range), 1e4 mV, 1e7 µV, 1e7 when
    the unit is not known (24-bit ADC counts are below 8.4e6). Envelopes in a trial: |x| ≤ 1e7.
Excitations (envelope ÷ MVC peak)
    Between −1 and 10: filter undershoot below zero is small, and a channel at ten times its
    MVC means the MVC or the data are wrong.
Trial length
    At least :data:`MIN_TRIAL_FRAMES` frames over at least :data:`MIN_TRIAL_DURATION_S`: an
    R² or a variance-normalised objective over fewer frames is noise.

Muscle parameters have their ranges in the subject file's validation
(:class:`nmbc.model.subject.MuscleEntry`); a tendon slack length as long as the muscle-tendon
unit is checked against the geometry by :func:`check_tendon_slack`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from nmbc.errors import DataError

__all__ = [
    "EXCITATION_RANGE",
    "JOINT_RANGES_DEG",
    "MAX_FORCE_N",
    "MAX_MOMENT_NM",
    "MIN_TRIAL_DURATION_S",
    "MIN_TRIAL_FRAMES",
    "check_angle_table",
    "check_excitations",
    "check_raw_emg",
    "check_table_magnitude",
    "check_tendon_slack",
    "check_torque_table",
    "check_trial",
    "check_trial_length",
    "check_trial_tables",
    "joint_range_deg",
]

#: Generous physical bounds per joint angle (side suffix removed), in degrees. They catch
#: garbage (a sensor glitch, degrees read as radians), not unusual movement; both knee sign
#: conventions (gait2392: flexion negative, Rajagopal: positive) fit inside.
JOINT_RANGES_DEG: dict[str, tuple[float, float]] = {
    "ankle_angle": (-60.0, 60.0),
    "subtalar_angle": (-45.0, 45.0),
    "mtp_angle": (-60.0, 90.0),
    "knee_angle": (-140.0, 140.0),
    "hip_flexion": (-60.0, 140.0),
    "hip_adduction": (-50.0, 50.0),
    "hip_rotation": (-60.0, 60.0),
}
#: Any other rotational coordinate: a full turn either way.
FULL_TURN_DEG = 360.0
MAX_TRANSLATION_M = 1000.0
MAX_MOMENT_NM = 5000.0
MAX_FORCE_N = 1e5
EXCITATION_RANGE = (-1.0, 10.0)
#: Largest |raw EMG| by unit (lower case); any other unit, or none, gets the last.
RAW_EMG_MAX = {"v": 10.0, "volt": 10.0, "volts": 10.0, "mv": 1e4, "uv": 1e7, "µv": 1e7}
RAW_EMG_MAX_UNKNOWN = 1e7
MIN_TRIAL_FRAMES = 10
MIN_TRIAL_DURATION_S = 0.1


def joint_range_deg(coordinate: str) -> tuple[float, float]:
    """Plausible range of a rotational coordinate in degrees (side suffix removed)."""
    base = coordinate[:-2] if coordinate.endswith(("_r", "_l")) else coordinate
    return JOINT_RANGES_DEG.get(base, (-FULL_TURN_DEG, FULL_TURN_DEG))


def _first_outside(values: np.ndarray, lo: float, hi: float) -> int | None:
    bad = ~((values >= lo) & (values <= hi))
    return int(np.argmax(bad)) if bad.any() else None


def _row(table, i: int) -> str:
    return f"row {i + 1} (t = {float(table.time[i]):.6g} s)"


def check_table_magnitude(table, limit: float, what: str, unit: str = "") -> None:
    """Every cell of ``table`` (a :class:`~nmbc.io.sto.Table`) within ±``limit``.

    Raises
    ------
    DataError
        Naming the file, the column and the row of the first cell outside.
    """
    data = np.asarray(table.data)
    bad = ~(np.abs(data) <= limit)
    if not bad.any():
        return
    i, c = (int(x) for x in np.argwhere(bad)[0])
    raise DataError(
        f"{_row(table, i)}: {what} {data[i, c]:.6g}{unit} is not plausible "
        f"(|value| ≤ {limit:g}{unit}); a glitch or a unit mistake?",
        table.path,
        column=table.source_labels[c] if table.source_labels else table.labels[c],
    )


def check_angle_table(table, angular: Sequence[str] | None = None) -> None:
    """Joint angles (rad inside; the table as :func:`~nmbc.io.sto.read_table` returns it).

    Parameters
    ----------
    table
        The joint-angle table.
    angular
        Labels of its rotational columns (default: every label that
        :func:`~nmbc.io.sto.is_translational_label` does not call a translation).

    Raises
    ------
    DataError
        For an angle outside its plausible range, or angles beyond a full turn in a table that
        does not say ``inDegrees`` (the message says which header line to add).
    """
    from nmbc.io.sto import is_translational_label

    labels = list(table.labels)
    rot = (
        set(angular)
        if angular is not None
        else {lab for lab in labels if not is_translational_label(lab)}
    )
    data = np.asarray(table.data)
    for c, lab in enumerate(labels):
        col = data[:, c]
        src = table.source_labels[c] if table.source_labels else lab
        if lab not in rot:
            i = _first_outside(col, -MAX_TRANSLATION_M, MAX_TRANSLATION_M)
            if i is not None:
                raise DataError(
                    f"{_row(table, i)}: translation {col[i]:.6g} m is not plausible "
                    f"(|value| ≤ {MAX_TRANSLATION_M:g} m)",
                    table.path,
                    column=src,
                )
            continue
        big = float(np.max(np.abs(col))) if col.size else 0.0
        if table.in_degrees_on_disk is None and big > 2.0 * math.pi:
            i = int(np.argmax(np.abs(col)))
            raise DataError(
                f"{_row(table, i)}: {col[i]:.6g} is more than a full turn in radians, and the "
                "header does not say the unit: these look like degrees. Add the line "
                "'inDegrees=yes' to the header (or 'inDegrees=no' if they are radians)",
                table.path,
                column=src,
            )
        lo, hi = joint_range_deg(lab)
        i = _first_outside(col, math.radians(lo), math.radians(hi))
        if i is not None:
            hint = ""
            if table.in_degrees_on_disk is False and big > 2.0 * math.pi:
                hint = " (the header says inDegrees=no: are these degrees?)"
            elif table.in_degrees_on_disk is None:
                hint = " (the header does not say inDegrees: radians assumed)"
            raise DataError(
                f"{_row(table, i)}: angle {math.degrees(col[i]):.6g}° is outside the plausible "
                f"range of {lab} [{lo:g}°, {hi:g}°]{hint}",
                table.path,
                column=src,
            )


def check_torque_table(table) -> None:
    """Inverse-dynamics generalised forces: moments ≤ 5000 N·m, forces ≤ 1e5 N."""
    data = np.asarray(table.data)
    for c, lab in enumerate(table.labels):
        limit, unit = (MAX_FORCE_N, " N") if lab.endswith("_force") else (MAX_MOMENT_NM, " N·m")
        col = data[:, c]
        i = _first_outside(col, -limit, limit)
        if i is not None:
            raise DataError(
                f"{_row(table, i)}: {col[i]:.6g}{unit} is not a plausible joint load "
                f"(|value| ≤ {limit:g}{unit}); a glitch or a unit mistake (N·mm?)",
                table.path,
                column=table.source_labels[c] if table.source_labels else lab,
            )


def check_raw_emg(values: np.ndarray, names: Sequence[str], units: Sequence[str], source: str,
                  time: np.ndarray | None = None) -> None:  # fmt: skip
    """Raw EMG within its unit's range (see the module docstring).

    Raises
    ------
    DataError
        Naming the file, the channel and the sample.
    """
    v = np.asarray(values)
    for c, name in enumerate(names):
        unit = (units[c] if c < len(units) else "").strip().lower()
        limit = RAW_EMG_MAX.get(unit, RAW_EMG_MAX_UNKNOWN)
        i = _first_outside(v[:, c], -limit, limit)
        if i is not None:
            when = f" (t = {float(time[i]):.6g} s)" if time is not None else ""
            raise DataError(
                f"sample {i + 1}{when}: EMG {v[i, c]:.6g} {unit or '(no unit)'} is not plausible "
                f"(|value| ≤ {limit:g}); a glitch or a unit mistake?",
                source or None,
                column=name,
            )


def check_excitations(
    excitations: np.ndarray, names: Sequence[str], source: str, mvc: np.ndarray | None = None
) -> None:
    """Excitations (envelope ÷ MVC) within :data:`EXCITATION_RANGE`, before any clipping.

    Raises
    ------
    DataError
        Naming the EMG file, the channel, the frame and the MVC peak used.
    """
    lo, hi = EXCITATION_RANGE
    x = np.asarray(excitations)
    for c, name in enumerate(names):
        i = _first_outside(x[:, c], lo, hi)
        if i is not None:
            peak = "" if mvc is None else f" (its MVC peak is {float(mvc[c]):.6g})"
            raise DataError(
                f"frame {i + 1}: excitation {x[i, c]:.6g} is not plausible (between {lo:g} and "
                f"{hi:g} times the MVC){peak}: a glitch in the EMG, or a wrong MVC peak?",
                source or None,
                column=name,
            )


def check_tendon_slack(
    lengths: np.ndarray, tendon_slack: np.ndarray, names: Sequence[str], source: str = ""
) -> None:
    """Each muscle's tendon slack length shorter than its muscle-tendon unit at every pose.

    ``lengths`` are the MTU lengths ``(n_poses, n_muscles)`` (m) from the geometry at the
    trial's angles: a tendon at least as long as the whole unit leaves the fibre no length, and
    the model has no meaning there.

    Raises
    ------
    DataError
        Naming the muscle, the frame and both lengths.
    """
    L = np.asarray(lengths)
    ts = np.asarray(tendon_slack)
    for m, name in enumerate(names):
        bad = np.flatnonzero(~(L[:, m] > ts[m]))
        if bad.size:
            i = int(bad[0])
            raise DataError(
                f"tendon_slack_length of {name} ({ts[m]:.6g} m) is not shorter than its "
                f"muscle-tendon unit ({L[i, m]:.6g} m at frame {i + 1}): the fibre would have "
                "no length; check the subject's tendon slack length (and its units)",
                source or None,
            )


def check_trial_length(n_frames: int, duration: float, name: str, source: str = "") -> None:
    """At least :data:`MIN_TRIAL_FRAMES` frames over :data:`MIN_TRIAL_DURATION_S`.

    Raises
    ------
    DataError
        Naming the trial, with its frames and duration.
    """
    if n_frames < MIN_TRIAL_FRAMES or not duration >= MIN_TRIAL_DURATION_S - 1e-9:
        raise DataError(
            f"trial '{name}' has {n_frames} frames over {duration:.4g} s: too short to estimate "
            f"or compare a torque (at least {MIN_TRIAL_FRAMES} frames and "
            f"{MIN_TRIAL_DURATION_S:g} s)",
            source or None,
        )


def check_trial_tables(tables) -> None:
    """The tables of a trial as read (``{"emg"|"angles"|"torques"|"grf": Table}``)."""
    if "emg" in tables:
        check_table_magnitude(tables["emg"], RAW_EMG_MAX_UNKNOWN, "EMG")
    if "angles" in tables:
        check_angle_table(tables["angles"])
    if "torques" in tables:
        check_torque_table(tables["torques"])
    if "grf" in tables:
        check_table_magnitude(tables["grf"], MAX_FORCE_N, "ground reaction value")


def check_trial(trial) -> None:
    """A :class:`~nmbc.io.trial.Trial` long enough (see :func:`check_trial_length`)."""
    check_trial_length(trial.n_frames, trial.duration, trial.name, trial.sources.get("angles", ""))
