"""EMG recordings: channels sampled at one rate, from ``.sto``/``.mot`` or C3D analog channels."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.errors import DataError
from nmbc.io.plausibility import check_raw_emg
from nmbc.io.sto import Table, read_table

__all__ = ["EmgRecording", "as_recording", "load_emg"]


@dataclass(frozen=True)
class EmgRecording:
    """EMG channels on a uniform time base.

    Attributes
    ----------
    names
        Channel names (C3D labels or ``.sto`` column labels).
    values
        Shape ``(n_samples, n_channels)``: raw EMG (V for C3D voltage channels, else as on disk)
        or envelopes.
    rate
        Sampling rate, Hz.
    time
        Sample times in s, shape ``(n_samples,)``.
    source
        The file, if any.
    units
        Units per channel when known (empty strings otherwise).
    metadata
        Header metadata of the file (``.sto`` key=value lines; C3D factors).
    """

    names: tuple[str, ...]
    values: np.ndarray
    rate: float
    time: np.ndarray
    source: str = ""
    units: tuple[str, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        values = np.asarray(self.values, dtype=float)
        if values.ndim == 1:
            values = values[:, None]
        if values.ndim != 2 or values.shape[1] != len(self.names):
            raise DataError(
                f"EMG values have shape {values.shape}, expected (n_samples, {len(self.names)})",
                self.source or None,
            )
        time = np.asarray(self.time, dtype=float)
        if time.shape != (values.shape[0],):
            raise DataError(
                f"time has {time.shape[0]} samples, values {values.shape[0]}", self.source or None
            )
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise DataError(f"sampling rate must be positive, got {self.rate}", self.source or None)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "names", tuple(self.names))
        if not self.units:
            object.__setattr__(self, "units", ("",) * len(self.names))

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.values.shape[0])

    @property
    def duration(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.time[-1] - self.time[0]) if self.n_samples > 1 else 0.0

    def window(self, start: float | None = None, end: float | None = None) -> EmgRecording:
        """Samples with ``start <= t - t0 < end`` (seconds from the first sample).

        Raises
        ------
        DataError
            If the window holds fewer than two samples.
        """
        rel = self.time - self.time[0]
        mask = np.ones(self.n_samples, dtype=bool)
        if start is not None:
            mask &= rel >= start - 1e-9
        if end is not None:
            mask &= rel < end - 1e-9
        if mask.sum() < 2:
            raise DataError(
                f"time window {start}:{end} s holds {int(mask.sum())} samples (the recording "
                f"lasts {self.duration:.3f} s)",
                self.source or None,
            )
        return EmgRecording(
            self.names,
            self.values[mask],
            self.rate,
            self.time[mask],
            self.source,
            self.units,
            self.metadata,
        )

    def select(self, names: Sequence[str]) -> EmgRecording:
        """The given channels, in this order (raises :class:`DataError` naming a missing one)."""
        idx = []
        for n in names:
            if n not in self.names:
                raise DataError(
                    f"EMG channel is missing (channels: {', '.join(self.names)})",
                    self.source or None,
                    column=n,
                )
            idx.append(self.names.index(n))
        return EmgRecording(
            names=tuple(names),
            values=self.values[:, idx],
            rate=self.rate,
            time=self.time,
            source=self.source,
            units=tuple(self.units[i] for i in idx),
            metadata=self.metadata,
        )


def _clean_rate(rate: float) -> float:
    # 1 / median(dt) of printed time stamps is 2000.0000000002; a rate that close to a whole
    # number of Hz is that number.
    r = round(rate)
    return float(r) if r > 0 and abs(rate - r) <= 1e-6 * rate else float(rate)


def _from_table(t: Table) -> EmgRecording:
    if t.n_rows < 2:
        raise DataError("an EMG recording needs at least two rows", t.path)
    if not t.is_uniform:
        dt = np.diff(t.time)
        raise DataError(
            f"EMG must be sampled uniformly (time steps from {dt.min():.6g} to {dt.max():.6g} s)",
            t.path,
            column="time",
        )
    return EmgRecording(
        names=t.labels,
        values=t.data,
        rate=_clean_rate(t.rate),
        time=t.time,
        source=t.path or "",
        metadata=dict(t.metadata),
    )


def as_recording(
    data: Any,
    rate: float | None = None,
    names: Sequence[str] | None = None,
    time: np.ndarray | None = None,
) -> EmgRecording:
    """Turn an :class:`EmgRecording`, a :class:`~nmbc.io.sto.Table`, a
    :class:`~nmbc.io.trial.Signals` (with ``rate``) or an array (with ``rate``) into a recording.

    Raises
    ------
    ConfigError, DataError
        If the rate is missing or the shapes disagree.
    """
    if isinstance(data, EmgRecording):
        return data
    if isinstance(data, Table):
        return _from_table(data)
    from nmbc.io.trial import Signals

    if isinstance(data, Signals):
        values, names, source = data.values, data.names, data.source
    else:
        values = np.asarray(data, dtype=float)
        if values.ndim == 1:
            values = values[:, None]
        source = ""
        if names is None:
            names = tuple(f"ch{i}" for i in range(values.shape[1]))
    if rate is None:
        raise DataError("the sampling rate (Hz) is needed for an array or Signals", source or None)
    if time is None:
        time = np.arange(values.shape[0]) / rate
    return EmgRecording(tuple(names), values, float(rate), time, source)


def load_emg(path: str | PathLike[str], channels: Sequence[str] | None = None) -> EmgRecording:
    """Read EMG channels from a ``.sto``/``.mot`` table or a ``.c3d`` file.

    ``.sto``/``.mot`` columns are read as they are on disk (no degree conversion, whatever
    ``inDegrees`` says: EMG columns are not angles). C3D analog channels are read through ezc3d
    (see :mod:`nmbc.io.c3d`), in volts for voltage channels.

    Parameters
    ----------
    path
        The file, optionally with a time window ``PATH@START:END`` (seconds from the first
        sample, half-open, either bound may be empty), e.g. ``mvc.c3d@2:8``.
    channels
        Channels to keep, in this order; all by default.

    Raises
    ------
    DataError
        Naming the file and the column: unknown file type, missing channel, non-uniform time.
    """
    from nmbc.io.trial import parse_trial_spec

    spec = parse_trial_spec(path) if not Path(path).exists() else None
    if spec is not None and (spec.start is not None or spec.end is not None):
        return load_emg(spec.path, channels).window(spec.start, spec.end)
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in (".sto", ".mot"):
        rec = _from_table(read_table(p, angular_columns=()))
        check_raw_emg(rec.values, rec.names, rec.units, rec.source, rec.time)
    elif suffix == ".c3d":
        from nmbc.io.c3d import read_c3d_analogs

        a = read_c3d_analogs(p, channels)
        check_raw_emg(a.values, a.labels, a.units, a.path, a.time)
        return EmgRecording(
            names=a.labels,
            values=a.values,
            rate=a.rate,
            time=a.time,
            source=a.path,
            units=a.units,
            metadata={
                "c3d_point_rate_hz": a.point_rate,
                "c3d_gen_scale": a.gen_scale,
                "c3d_scale": list(a.scale),
                "c3d_offset": list(a.offset),
                "c3d_units_on_disk": list(a.units_on_disk),
            },
        )
    else:
        if not p.exists():
            raise DataError("file not found", p)
        raise DataError(f"unknown EMG file type '{suffix}' (expected .sto, .mot or .c3d)", p)
    return rec.select(channels) if channels is not None else rec


#: Raw surface EMG sampled slower than this cannot hold its 20–450 Hz band; such files are
#: taken as envelopes by :func:`detect_input_kind`.
RAW_MIN_RATE_HZ = 500.0
#: Largest negative excursion, relative to a channel's maximum, that an envelope may have.
UNDERSHOOT = 0.05
#: Header key nmbc writes on processed envelopes (``nmbc emg process`` output).
STAGE_KEY = "nmbc_emg_stage"


def detect_input_kind(rec: EmgRecording) -> tuple[str, str]:
    """Decide whether a recording holds raw EMG or processed envelopes, and say why.

    Rules, in order: a header ``nmbc_emg_stage=envelope`` (written by nmbc) means envelopes;
    a rate below :data:`RAW_MIN_RATE_HZ` means envelopes (raw surface
    EMG needs its 20–450 Hz band) when no value is below −:data:`UNDERSHOOT` × the channel's
    maximum (a low-pass undershoots a little); a slow recording with larger negative values is
    refused; anything else is raw EMG.

    Returns
    -------
    tuple of str
        ``("raw" | "envelope", reason)``.

    Raises
    ------
    DataError
        If the recording is slow like envelopes but has negative values like raw EMG.
    """
    stage = str(rec.metadata.get(STAGE_KEY, "")).strip().lower()
    if stage == "envelope":
        return "envelope", f"header says {STAGE_KEY}=envelope"
    if rec.rate < RAW_MIN_RATE_HZ:
        # Envelopes are non-negative up to the undershoot of their low-pass (CEINMS' emgFilt.sto
        # dips to -0.5 % of its maximum); raw EMG swings both ways about its offset.
        top = np.abs(rec.values).max(axis=0)
        neg = rec.values.min(axis=0) < -UNDERSHOOT * top
        if neg.any():
            c = int(np.argmax(neg))
            raise DataError(
                f"sampled at {rec.rate:g} Hz (too slow for raw EMG, below "
                f"{RAW_MIN_RATE_HZ:g} Hz) but swings negative like raw EMG (below -"
                f"{100 * UNDERSHOOT:g} % of its maximum): say which it is with --raw or "
                "--envelopes",
                rec.source or None,
                column=rec.names[c],
            )
        return "envelope", (
            f"sampled at {rec.rate:g} Hz, below {RAW_MIN_RATE_HZ:g} Hz, and non-negative up to "
            f"filter undershoot (> -{100 * UNDERSHOOT:g} % of the maximum)"
        )
    return "raw", f"sampled at {rec.rate:g} Hz (at least {RAW_MIN_RATE_HZ:g} Hz)"
