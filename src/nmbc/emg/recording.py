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

__all__ = [
    "ChannelEvidence",
    "EmgRecording",
    "as_recording",
    "channel_evidence",
    "detect_input_kind",
    "load_emg",
    "stage_warning",
]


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

    def window(
        self, start: float | None = None, end: float | None = None, *, file_time: bool = False
    ) -> EmgRecording:
        """Samples with ``start <= t - t0 < end`` (``t0`` the first sample, or 0 with
        ``file_time``).

        Raises
        ------
        DataError
            If the window reaches past the recording (as :meth:`nmbc.io.trial.Trial.window`:
            never a silently shorter window) or holds fewer than two samples.
        """
        from nmbc.io.window import window_mask

        try:
            mask = window_mask(self.time, start, end, file_time, "the recording")
        except DataError as exc:
            raise DataError(str(exc), self.source or None) from None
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
        sample, half-open, either bound may be empty), e.g. ``mvc.c3d@2:8``, or
        ``PATH@t=START:END`` (the file's own time). A window past the data is an error.
    channels
        Channels to keep, in this order; all by default.

    Raises
    ------
    DataError
        Naming the file and the column: unknown file type, missing channel, non-uniform time.
    """
    from nmbc.io.trial import parse_trial_spec

    spec = parse_trial_spec(path) if not Path(path).exists() else None
    if spec is not None and spec.windowed:
        return load_emg(spec.path, channels).window(spec.start, spec.end, file_time=spec.file_time)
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
#: Frequency below which an envelope holds its power (its low-pass is 3–10 Hz) and above
#: which raw surface EMG holds its own (the 20–450 Hz band).
SPLIT_HZ = 20.0
#: Share of a channel's power (mean removed) below :data:`SPLIT_HZ` from which it is smooth
#: like an envelope. A 6 Hz envelope of walking holds > 99 % there; raw surface EMG < 10 %
#: (with motion artefacts rarely 30 %); rectified EMG about 50 % (its amplitude modulation is
#: slow, the rectified carrier broadband).
SMOOTH_SHARE = 0.8
#: Mean / SD from which a one-sided broadband channel is raw EMG riding on a DC offset rather
#: than rectified EMG (a rectified zero-mean signal has mean / SD ≈ 1.3, a gait-modulated one
#: less; raw EMG with no sample below zero needs an offset of about 4 SD).
OFFSET_MEAN_SD = 3.0


@dataclass(frozen=True)
class ChannelEvidence:
    """What a channel's samples say about its processing stage.

    Attributes
    ----------
    name
        Channel.
    negative_fraction
        Share of samples below zero.
    lowest
        Smallest value over the largest absolute value (``-1`` .. ``1``; an envelope is ≥
        −:data:`UNDERSHOOT`, raw EMG about its zero near −1).
    mean_over_sd
        Mean over standard deviation (``nan`` for a constant channel).
    low_share
        Share of the power (mean removed) below :data:`SPLIT_HZ` (Welch spectrum; ``nan`` when
        the rate cannot tell, at or below 2 × :data:`SPLIT_HZ`, or for a constant channel).
    verdict
        ``"raw"``, ``"envelope"``, ``"rectified"`` (one-sided but broadband: rectified, not yet
        smoothed), ``"unclear"`` (smooth but swinging negative) or ``"flat"`` (no evidence).
    """

    name: str
    negative_fraction: float
    lowest: float
    mean_over_sd: float
    low_share: float
    verdict: str

    def describe(self) -> str:
        """What was seen, in words."""
        parts = [
            f"{100 * self.negative_fraction:.1f} % of samples negative",
            f"lowest {100 * self.lowest:+.1f} % of the peak",
        ]
        if math.isfinite(self.mean_over_sd):
            parts.append(f"mean/SD {self.mean_over_sd:.2f}")
        if math.isfinite(self.low_share):
            parts.append(f"{100 * self.low_share:.1f} % of the power below {SPLIT_HZ:g} Hz")
        return ", ".join(parts)


def channel_evidence(rec: EmgRecording) -> list[ChannelEvidence]:
    """Per channel: sign, mean vs SD and spectrum, and the stage they point to.

    The rules (constants of this module): a channel whose lowest value is below
    −:data:`UNDERSHOOT` × its peak swings negative like raw EMG; a channel with at least
    :data:`SMOOTH_SHARE` of its power below :data:`SPLIT_HZ` is smooth like an envelope.
    Swinging negative and not smooth: raw. Non-negative and smooth: envelope. Non-negative
    and not smooth: rectified, unless mean/SD ≥ :data:`OFFSET_MEAN_SD` (raw EMG on a DC
    offset). Smooth but negative: unclear. The spectrum needs a rate above
    2 × :data:`SPLIT_HZ`; below it only the sign speaks.
    """
    from scipy import signal as sps

    x = rec.values
    out = []
    n = x.shape[0]
    spectral = rec.rate > 2 * SPLIT_HZ and n >= 16
    if spectral:
        nper = int(min(n, max(16, round(rec.rate))))  # 1 s segments: 1 Hz resolution
        f, pxx = sps.welch(x, fs=rec.rate, nperseg=nper, axis=0, detrend="constant")
    for c, name in enumerate(rec.names):
        v = x[:, c]
        top = float(np.max(np.abs(v))) if n else 0.0
        sd = float(np.std(v))
        if top == 0.0 or sd <= 1e-12 * top:
            out.append(ChannelEvidence(name, 0.0, 0.0, math.nan, math.nan, "flat"))
            continue
        neg = float(np.mean(v < 0))
        lowest = float(np.min(v)) / top
        mean_sd = float(np.mean(v)) / sd
        share = math.nan
        if spectral:
            total = float(pxx[:, c].sum())
            share = float(pxx[f < SPLIT_HZ, c].sum()) / total if total > 0 else math.nan
        two_sided = lowest < -UNDERSHOOT
        if not math.isfinite(share):
            verdict = "raw" if two_sided else "envelope"
        elif two_sided:
            verdict = "unclear" if share >= SMOOTH_SHARE else "raw"
        elif share >= SMOOTH_SHARE:
            verdict = "envelope"
        elif mean_sd >= OFFSET_MEAN_SD:
            verdict = "raw"
        else:
            verdict = "rectified"
        out.append(ChannelEvidence(name, neg, lowest, mean_sd, share, verdict))
    return out


def _summary(evidence: Sequence[ChannelEvidence], verdict: str) -> str:
    ev = [e for e in evidence if e.verdict == verdict]
    if not ev:
        return ""

    def span(values: list[float], scale: float = 100.0, unit: str = " %") -> str:
        lo, hi = min(values), max(values)
        if abs(hi - lo) * scale < 0.05:
            return f"{scale * lo:.1f}{unit}"
        return f"{scale * lo:.1f}–{scale * hi:.1f}{unit}"

    parts = [
        f"{span([e.negative_fraction for e in ev])} of samples negative",
        f"lowest {span([e.lowest for e in ev])} of the peak",
    ]
    ms = [e.mean_over_sd for e in ev if math.isfinite(e.mean_over_sd)]
    if ms:
        parts.append(f"mean/SD {span(ms, 1.0, '')}")
    sh = [e.low_share for e in ev if math.isfinite(e.low_share)]
    if sh:
        parts.append(f"{span(sh)} of the power below {SPLIT_HZ:g} Hz")
    return ", ".join(parts)


def detect_input_kind(rec: EmgRecording) -> tuple[str, str]:
    """Decide whether a recording holds raw EMG or processed envelopes, and say why.

    Rules, in order:

    1. a header ``nmbc_emg_stage=envelope`` (written by nmbc) means envelopes;
    2. otherwise the samples decide (:func:`channel_evidence`): every channel with evidence
       must point the same way. Envelopes (non-negative, smooth) pass through; raw EMG
       (swinging both ways, broadband) is filtered;
    3. a rate below :data:`RAW_MIN_RATE_HZ` cannot hold raw surface EMG: such a file is taken as
       envelopes when it is non-negative up to filter undershoot, and refused otherwise.

    A recording whose channels look rectified but not smoothed, disagree, or are unclear is
    refused: band-passing a rectified or enveloped signal (as a rule on the rate alone did for
    2 kHz envelopes) turns it into noise. ``--raw`` / ``--envelopes`` (``EmgSettings.input``)
    decide instead.

    Returns
    -------
    tuple of str
        ``("raw" | "envelope", reason)``; the reason says what was seen.

    Raises
    ------
    DataError
        Naming the file and the channels, with what was seen in them.
    """
    stage = str(rec.metadata.get(STAGE_KEY, "")).strip().lower()
    if stage == "envelope":
        return "envelope", f"header says {STAGE_KEY}=envelope"
    src = rec.source or None
    slow = rec.rate < RAW_MIN_RATE_HZ
    if slow:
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
                src,
                column=rec.names[c],
            )
        return "envelope", (
            f"sampled at {rec.rate:g} Hz, below {RAW_MIN_RATE_HZ:g} Hz, and non-negative up to "
            f"filter undershoot (> -{100 * UNDERSHOOT:g} % of the maximum)"
        )
    evidence = channel_evidence(rec)
    by: dict[str, list[str]] = {}
    for e in evidence:
        by.setdefault(e.verdict, []).append(e.name)
    by.pop("flat", None)
    say = "say which it is with --raw or --envelopes"
    if not by:
        return "raw", f"sampled at {rec.rate:g} Hz; every channel is flat (no other evidence)"
    if set(by) == {"raw"}:
        return "raw", (
            f"sampled at {rec.rate:g} Hz and broadband like raw EMG ({_summary(evidence, 'raw')})"
        )
    if set(by) == {"envelope"}:
        return "envelope", (
            f"sampled at {rec.rate:g} Hz but non-negative and smooth like processed envelopes "
            f"({_summary(evidence, 'envelope')}); passed through, not band-passed"
        )
    if set(by) == {"rectified"}:
        names = by["rectified"]
        raise DataError(
            f"looks rectified but not smoothed ({_summary(evidence, 'rectified')}) in "
            f"{', '.join(names)}: band-passing a rectified signal would turn it into noise; "
            f"{say} (--raw band-passes and rectifies it again, --envelopes passes it through)",
            src,
        )
    detail = "; ".join(
        f"{e.name}: {e.verdict} ({e.describe()})" for e in evidence if e.verdict != "flat"
    )
    raise DataError(
        f"the channels do not look like one processing stage ({detail}); {say}",
        src,
    )


def stage_warning(rec: EmgRecording) -> str | None:
    """A warning when a recording that will be filtered as raw EMG looks processed.

    ``None`` when every channel with evidence looks raw (or flat); else a sentence naming the
    channels and what was seen (for ``--raw`` given on envelopes, or a processor told
    ``input = "raw"``).
    """
    looks = [e for e in channel_evidence(rec) if e.verdict in ("envelope", "rectified")]
    if not looks:
        return None
    kinds = sorted({e.verdict for e in looks})
    return (
        f"filtering as raw EMG, but {', '.join(e.name for e in looks)} "
        f"look{'s' if len(looks) == 1 else ''} {' or '.join(kinds)} "
        f"({'; '.join(e.describe() for e in looks[:3])}{'; ...' if len(looks) > 3 else ''}): "
        "band-pass and rectification turn a processed signal into noise"
    )
