"""Loading trials: EMG, joint angles and (optionally) joint torques on one time base.

A trial comes from a folder in the layout of the CEINMS-RT example data (``emgFilt.sto``,
``ik.sto``, ``id.sto``, optionally ``XLD.mot`` ground reaction forces), from explicit paths
(``load_trial(emg=..., angles=...)``, ``--emg/--angles/--torques/--grf`` on the command line), or
from a small trial TOML that names its files (:func:`read_trial_file`, format in
``docs/model.md``).

Time base
---------
The signals are cut to the time span they share and sampled at the frames of the joint angles
(or of a uniform grid at ``rate``) by linear interpolation. Streams recorded faster (2 kHz EMG
envelopes, 1 kHz force plates) are thus read at the angle frames; that is exact for what they
hold at those rates (envelopes, forces: nothing above a few Hz) and is checked: a stream with
more than :data:`ALIAS_SHARE` of its power above the frames' Nyquist frequency is logged as
aliasing. EMG at a raw-EMG rate (≥ 500 Hz) must be envelopes (judged from the samples by
:func:`nmbc.emg.recording.detect_input_kind`): raw EMG in a trial is refused with the command
that makes envelopes.

Windows
-------
``PATH@START:END`` (seconds from the trial's first frame) or ``PATH@t=START:END`` (seconds in the
files' own time), half-open; a window past the data is an error (:mod:`nmbc.io.window`).

The types live in :mod:`nmbc.io.signals` (:class:`Signals`, :class:`Trial`) and
:mod:`nmbc.io.window` (:class:`TrialSpec`, :func:`parse_trial_spec`); this module, which reads
files into them, re-exports them.
"""

from __future__ import annotations

import logging
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import replace
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from nmbc.errors import ConfigError, DataError
from nmbc.io.plausibility import check_trial, check_trial_tables
from nmbc.io.signals import Signals, Trial
from nmbc.io.sto import Table, is_speed_label, read_table
from nmbc.io.window import WINDOW_SLACK_S, TrialSpec, parse_bounds, parse_trial_spec

__all__ = [
    "ANGLE_FILES",
    "EMG_FILES",
    "GRF_FILES",
    "TORQUE_FILES",
    "WINDOW_SLACK_S",
    "Signals",
    "Trial",
    "TrialFile",
    "TrialSpec",
    "load_trial",
    "parse_trial_spec",
    "read_trial_file",
]

log = logging.getLogger(__name__)

#: Share of a stream's power above the frames' Nyquist frequency that is logged as aliasing
#: when the stream is read at the angle frames.
ALIAS_SHARE = 0.01

EMG_FILES = ("emgFilt.sto", "emg.sto", "emg.mot")
ANGLE_FILES = ("ik.sto", "ik.mot", "IK.mot")
TORQUE_FILES = ("id.sto", "id.mot", "ID.sto")
GRF_FILES = ("XLD.mot", "grf.mot", "GRF.mot")


def _find(folder: Path, candidates: Sequence[str], what: str, required: bool) -> Path | None:
    for name in candidates:
        p = folder / name
        if p.is_file():
            return p
    if required:
        raise DataError(
            f"no {what} file in the trial folder (looked for {', '.join(candidates)})", folder
        )
    return None


def _dof_name(label: str) -> str:
    for suffix in ("_moment", "_force"):
        if label.endswith(suffix):
            return label[: -len(suffix)]
    return label


def _resample(table: Table, time: np.ndarray) -> np.ndarray:
    if table.n_rows == time.shape[0] and np.allclose(table.time, time, atol=1e-9, rtol=0):
        return table.data.copy()
    out = np.empty((time.shape[0], table.n_columns))
    for c in range(table.n_columns):
        out[:, c] = np.interp(time, table.time, table.data[:, c])
    return out


def _check_aliasing(table: Table, key: str, frame_rate: float) -> None:
    # Reading a faster stream at the frames keeps what lies below their Nyquist frequency;
    # envelopes and forces hold nothing above a few Hz. Say so if this one does.
    rate = table.rate
    if not (math.isfinite(rate) and rate > 2.0 * frame_rate) or table.n_rows < 64:
        return
    if not table.is_uniform:
        return
    from scipy import signal as sps

    nper = int(min(table.n_rows, max(64, round(rate))))
    f, pxx = sps.welch(table.data, fs=rate, nperseg=nper, axis=0, detrend="constant")
    total = pxx.sum(axis=0)
    high = pxx[f > frame_rate / 2.0].sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(total > 0, high / total, 0.0)
    bad = [(lab, float(v)) for lab, v in zip(table.labels, share, strict=True) if v > ALIAS_SHARE]
    if bad:
        worst = ", ".join(f"{lab} {100 * v:.1f} %" for lab, v in bad[:4])
        log.warning(
            "%s: the %s (%.6g Hz) is read at %.6g Hz frames, but part of its power lies above "
            "their Nyquist frequency %.6g Hz and aliases (%s%s); low-pass it first",
            table.path, key, rate, frame_rate, frame_rate / 2.0, worst,
            ", ..." if len(bad) > 4 else "",
        )  # fmt: skip


def _check_envelopes(table: Table) -> None:
    # The model reads envelopes; raw EMG at 2 kHz read at the angle frames is noise.
    from nmbc.emg.recording import RAW_MIN_RATE_HZ, as_recording, detect_input_kind

    if not (math.isfinite(table.rate) and table.rate >= RAW_MIN_RATE_HZ) or not table.is_uniform:
        return
    rec = as_recording(table)
    try:
        kind, reason = detect_input_kind(rec)
    except DataError as exc:
        raise DataError(
            f"the trial's EMG must be envelopes: {exc}; make envelopes with "
            f"`nmbc emg process {table.path} -o envelopes.sto` (add --envelopes if they are "
            "envelopes already: the output says so in its header)"
        ) from None
    if kind == "raw":
        raise DataError(
            f"the trial's EMG looks like raw EMG ({reason}); the model reads envelopes: make "
            f"them with `nmbc emg process {table.path} -o envelopes.sto`",
            table.path,
        )
    log.info("%s: EMG envelopes (%s)", table.path, reason)


class TrialFile(BaseModel):
    """A trial TOML: which files make the trial (paths relative to the TOML's folder).

    ``emg`` and ``angles`` are required; ``window`` is ``"START:END"`` (from the first frame)
    or ``"t=START:END"`` (file time); ``rename`` maps column names per file (``emg``,
    ``angles``, ``torques``, ``grf``) from the file's to nmbc's (OpenSim's) names.
    """

    model_config = ConfigDict(extra="forbid")

    schema_version: int = Field(default=1, ge=1, le=1)
    name: str | None = Field(default=None, min_length=1)
    emg: str = Field(min_length=1)
    angles: str = Field(min_length=1)
    torques: str | None = Field(default=None, min_length=1)
    grf: str | None = Field(default=None, min_length=1)
    window: str | None = None
    rate: float | None = Field(default=None, gt=0, allow_inf_nan=False)
    rename: dict[str, dict[str, str]] = Field(default_factory=dict)
    info: dict[str, Any] = Field(default_factory=dict)


_STREAMS = ("emg", "angles", "torques", "grf")


def read_trial_file(path: str | PathLike[str]) -> TrialFile:
    """Read and validate a trial TOML.

    Raises
    ------
    ConfigError
        Naming the file and the field: not TOML, unknown keys, a missing ``emg``/``angles``,
        a bad window or a ``rename`` table for an unknown stream.
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: trial file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not a valid trial TOML ({exc})") from None
    try:
        tf = TrialFile.model_validate(doc)
    except ValidationError as exc:
        parts = []
        for err in exc.errors()[:4]:
            loc = ".".join(str(x) for x in err["loc"])
            parts.append(f"{loc}: {err['msg']}" if loc else err["msg"])
        raise ConfigError(f"{p}: " + "; ".join(parts)) from None
    for key in tf.rename:
        if key not in _STREAMS:
            raise ConfigError(
                f"{p}: rename.{key}: not a stream of the trial ({', '.join(_STREAMS)})"
            )
    if tf.window is not None:
        text = tf.window.strip()
        file_time = text.startswith("t=")
        a, sep, b = text[2:].partition(":") if file_time else text.partition(":")
        if not sep:
            raise ConfigError(f'{p}: window: use "START:END" or "t=START:END", got {tf.window!r}')
        try:
            parse_bounds(a, b, file_time, tf.window)
        except DataError as exc:
            raise ConfigError(f"{p}: window: {exc}") from None
    return tf


def _spec_of_file(tf: TrialFile, source: Path) -> TrialSpec:
    if tf.window is None:
        return TrialSpec(source)
    text = tf.window.strip()
    file_time = text.startswith("t=")
    a, _, b = text[2:].partition(":") if file_time else text.partition(":")
    start, end = parse_bounds(a, b, file_time, text)
    return TrialSpec(source, start, end, file_time)


def load_trial(
    source: str | PathLike[str] | TrialSpec | None = None,
    *,
    emg: str | PathLike[str] | None = None,
    angles: str | PathLike[str] | None = None,
    torques: str | PathLike[str] | None = None,
    grf: str | PathLike[str] | None = None,
    rate: float | None = None,
    name: str | None = None,
    rename: Mapping[str, Mapping[str, str]] | None = None,
) -> Trial:
    """Load a trial from a folder or a trial TOML (optionally ``@START:END`` or
    ``@t=START:END``), or from explicit files.

    Parameters
    ----------
    source
        Trial folder or trial TOML, or a :class:`TrialSpec`/``"PATH@START:END"`` string; files
        given explicitly override the folder's (or the TOML's).
    emg, angles, torques, grf
        Explicit files. ``emg`` and ``angles`` are required (from the folder, the TOML or here).
    rate
        Resample everything onto a uniform grid at this rate in Hz; by default the frames of
        the joint angles are used.
    name
        Trial name; the folder's (or TOML's) name by default.
    rename
        Per stream (``emg``, ``angles``, ``torques``, ``grf``), file column → nmbc name, e.g.
        ``{"grf": {"FP2_vy": "ground_force_r_vy"}}``; merged over a TOML's ``[rename]``.

    Returns
    -------
    Trial
        Cut to the time span all its files share (and to the window, if one was given).
        Path-style ``/speed`` columns of the angles file are left out (they are speeds, not
        coordinates).

    Raises
    ------
    DataError
        Missing files or columns, raw EMG, no shared time span, a window past the data.
    ConfigError
        A malformed trial TOML.
    """
    spec: TrialSpec | None = None
    folder: Path | None = None
    tf: TrialFile | None = None
    if source is not None:
        spec = source if isinstance(source, TrialSpec) else parse_trial_spec(source)
        if not spec.path.exists():
            raise DataError("trial folder not found (nor a trial TOML of that name)", spec.path)
        if spec.path.is_file() and spec.path.suffix.lower() == ".toml":
            tf = read_trial_file(spec.path)
            if tf.window is not None:
                if spec.windowed:
                    raise DataError(
                        f"the trial file has a window ({tf.window}) and the command gives "
                        "another: give one",
                        spec.path,
                    )
                spec = _spec_of_file(tf, spec.path)
        elif spec.path.is_dir():
            folder = spec.path
        else:
            raise DataError(
                "a trial is a folder (emgFilt.sto, ik.sto, id.sto), a trial TOML naming its "
                "files, or explicit files (--emg, --angles, --torques, --grf)",
                spec.path,
            )

    def given(path: str | PathLike[str] | None, key: str) -> Path | None:
        if path:
            return Path(path)
        if tf is not None and spec is not None:
            rel = getattr(tf, key)
            if rel is None:
                return None
            p = Path(rel)
            p = p if p.is_absolute() else spec.path.parent / p
            if not p.is_file():
                raise DataError(f"{key} file named by the trial file not found: {p}", spec.path)
            return p
        return None

    paths: dict[str, Path | None] = {
        "emg": given(emg, "emg") or (folder and _find(folder, EMG_FILES, "EMG", True)),
        "angles": given(angles, "angles")
        or (folder and _find(folder, ANGLE_FILES, "joint angle", True)),
        "torques": given(torques, "torques")
        or (folder and _find(folder, TORQUE_FILES, "torque", False)),
        "grf": given(grf, "grf") or (folder and _find(folder, GRF_FILES, "GRF", False)),
    }
    if paths["emg"] is None or paths["angles"] is None:
        raise DataError("a trial needs an EMG file and a joint-angle file")
    renames: dict[str, dict[str, str]] = {k: dict(v) for k, v in (tf.rename if tf else {}).items()}
    for k, v in (rename or {}).items():
        if k not in _STREAMS:
            raise ConfigError(f"rename: '{k}' is not a stream of a trial ({', '.join(_STREAMS)})")
        renames.setdefault(k, {}).update(v)
    tables: dict[str, Table] = {}
    for k, p in paths.items():
        if p is None:
            continue
        # EMG columns are never angles, whatever inDegrees says (nmbc.emg.load_emg agrees).
        t = read_table(p, angular_columns=() if k == "emg" else None)
        if k == "angles":
            speeds = [lab for lab, src in zip(t.labels, t.source_labels, strict=True)
                      if is_speed_label(src)]  # fmt: skip
            if speeds:
                log.info("%s: %d coordinate speed columns left out", p, len(speeds))
                t = t.select([lab for lab in t.labels if lab not in speeds])
        tables[k] = _renamed(t, renames.get(k, {}), k)
    _check_envelopes(tables["emg"])
    check_trial_tables(tables)  # plausible numbers, named by file, column and row

    start = max(t.time[0] for t in tables.values())
    end = min(t.time[-1] for t in tables.values())
    if end <= start:
        raise DataError(
            "the trial's files share no time span: "
            + "; ".join(f"{t.path}: {t.time[0]:g}–{t.time[-1]:g} s" for t in tables.values())
        )
    if rate is None and tf is not None:
        rate = tf.rate
    if rate is not None:
        if not (np.isfinite(rate) and rate > 0):
            raise DataError(f"rate must be a positive number of Hz, got {rate}")
        n = int(np.floor((end - start) * rate + 1e-9)) + 1
        time = start + np.arange(n) / rate
    else:
        t_ang = tables["angles"].time
        time = t_ang[(t_ang >= start - 1e-12) & (t_ang <= end + 1e-12)]
    if time.shape[0] < 2:
        raise DataError("the trial's files share fewer than two frames")
    frame_rate = float(1.0 / np.median(np.diff(time)))
    for k, t in tables.items():
        _check_aliasing(t, {"emg": "EMG", "angles": "joint angles", "torques": "torques",
                            "grf": "ground reaction force"}[k], frame_rate)  # fmt: skip

    def signals(key: str, rename_fn=None) -> Signals | None:
        t = tables.get(key)
        if t is None:
            return None
        names = tuple(rename_fn(n) for n in t.labels) if rename_fn else t.labels
        return Signals(names, _resample(t, time), str(t.path))

    default_name = (
        (tf.name if tf is not None and tf.name else None)
        or (spec.path.stem if tf is not None and spec is not None else None)
        or (folder.name if folder else Path(paths["angles"]).parent.name)
    )
    trial = Trial(
        name=name or default_name,
        time=time,
        emg=signals("emg"),  # type: ignore[arg-type]
        angles=signals("angles"),  # type: ignore[arg-type]
        torques=signals("torques", _dof_name),
        grf=signals("grf"),
        sources={k: str(p) for k, p in paths.items() if p is not None},
    )
    if spec is not None and spec.windowed:
        trial = trial.window(spec.start, spec.end, file_time=spec.file_time, strict=True)
    check_trial(trial)
    return trial


def _renamed(table: Table, mapping: Mapping[str, str], key: str) -> Table:
    if not mapping:
        return table
    labels = list(table.labels)
    for old, new in mapping.items():
        if old not in labels:
            raise DataError(
                f"rename.{key}: no column '{old}' to rename to '{new}' "
                f"(columns: {', '.join(labels[:12])}{', ...' if len(labels) > 12 else ''})",
                table.path,
            )
        labels[labels.index(old)] = new
    if len(set(labels)) != len(labels):
        raise DataError(f"rename.{key}: the new names collide ({', '.join(labels)})", table.path)
    return replace(table, labels=tuple(labels))
