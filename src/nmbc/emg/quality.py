"""Channel quality of raw EMG: flat or disconnected channels, saturation, mains interference.

Each check reports the time spans where it fires (seconds on the recording's time base).

Flat / disconnected
    Non-overlapping windows of ``window_s``. A window is flat when its standard deviation is at
    most ``max(flat_abs, flat_rel × reference)``, where ``reference`` is the 90th percentile of
    the channel's window standard deviations (so an active channel's quiet phases are not flat),
    or when it is exactly constant. A channel flat for more than ``disconnected_fraction`` of
    the recording is reported disconnected. Span edges are accurate to one window.
Saturation / clipping
    With a known ``rail`` (± value in the data's units): samples at or beyond it. Otherwise the
    channel's own extremes: continuous signals reach their maximum once, so at least
    ``clip_min_count`` samples within ``clip_tol`` (relative to the range) of the maximum (or
    minimum) mean the amplifier or converter saturated there. Flagged samples closer than
    ``merge_gap_s`` are merged into spans.
Mains interference
    In windows of ``mains_window_s`` (whole cycles of 50 and 60 Hz), the line's amplitude is the
    discrete Fourier coefficient at exactly 50 or 60 Hz; it is interference when its power is
    ``mains_prominence`` times the mean power at the neighbouring frequencies (±3…7 Hz) and at
    least ``mains_min_fraction`` of the window's variance. The amplitude over the whole
    recording is reported with the spans.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from nmbc._records import check_fields, param
from nmbc.emg.recording import EmgRecording, as_recording

__all__ = ["ChannelQuality", "QualityReport", "QualitySettings", "quality_report"]


@dataclass(frozen=True)
class QualitySettings:
    """Thresholds of the quality checks (see the module docstring); units as the data.

    Raises
    ------
    ConfigError
        On construction, naming the first threshold out of its range.
    """

    _label: ClassVar[str] = "quality setting"

    window_s: float = param(0.05, gt=0.0)
    flat_rel: float = param(0.02, ge=0.0, lt=1.0)
    flat_abs: float = param(0.0, ge=0.0)
    disconnected_fraction: float = param(0.9, gt=0.0, le=1.0)
    rail: float | None = param(None, gt=0.0)
    clip_min_count: int = param(4, ge=1, integer=True)
    clip_tol: float = param(1e-6, ge=0.0, lt=0.5)
    merge_gap_s: float = param(0.05, ge=0.0)
    mains_hz: tuple[float, ...] = param((50.0, 60.0), gt=0.0)
    mains_window_s: float = param(1.0, gt=0.0)
    mains_prominence: float = param(20.0, gt=1.0)
    mains_min_fraction: float = param(0.01, ge=0.0, lt=1.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class ChannelQuality:
    """Quality of one channel.

    Attributes
    ----------
    name
        Channel.
    issues
        ``"disconnected"``, ``"flat"``, ``"clipping"``, ``"mains"`` (empty when fine).
    rms
        RMS about the mean over the recording.
    flat_fraction, flat_spans
        Share of the recording that is flat, and where (s).
    clip_samples, clip_fraction, clip_spans
        Saturated samples, their share, and where.
    rail_low, rail_high
        The levels taken as rails (given, or the channel's extremes).
    mains_hz
        Frequency of the strongest line found (``None`` if none), Hz.
    mains_amplitude
        Its amplitude (peak, data units) over the recording.
    mains_fraction
        Its power as a share of the channel's variance.
    mains_spans
        Windows where it was detected.
    """

    name: str
    issues: tuple[str, ...]
    rms: float
    flat_fraction: float
    flat_spans: tuple[tuple[float, float], ...]
    clip_samples: int
    clip_fraction: float
    clip_spans: tuple[tuple[float, float], ...]
    rail_low: float
    rail_high: float
    mains_hz: float | None
    mains_amplitude: float
    mains_fraction: float
    mains_spans: tuple[tuple[float, float], ...]

    @property
    def ok(self) -> bool:
        """No issue found."""
        return not self.issues


@dataclass(frozen=True)
class QualityReport:
    """Quality of every channel of a recording."""

    source: str
    rate: float
    duration: float
    channels: tuple[ChannelQuality, ...]
    settings: QualitySettings
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __getitem__(self, name: str) -> ChannelQuality:
        for c in self.channels:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (``nmbc emg quality --json``)."""
        return {
            "path": self.source,
            "rate_hz": self.rate,
            "duration_s": self.duration,
            "ok": all(c.ok for c in self.channels),
            "notes": list(self.notes),
            "settings": asdict(self.settings),
            "channels": [
                {
                    "name": c.name,
                    "ok": c.ok,
                    "issues": list(c.issues),
                    "rms": c.rms,
                    "flat": {"fraction": c.flat_fraction, "spans": [list(s) for s in c.flat_spans]},
                    "clipping": {
                        "samples": c.clip_samples,
                        "fraction": c.clip_fraction,
                        "rail_low": c.rail_low,
                        "rail_high": c.rail_high,
                        "spans": [list(s) for s in c.clip_spans],
                    },
                    "mains": {
                        "frequency_hz": c.mains_hz,
                        "amplitude": c.mains_amplitude,
                        "fraction": c.mains_fraction,
                        "spans": [list(s) for s in c.mains_spans],
                    },
                }
                for c in self.channels
            ],
        }


def _merge(
    starts: np.ndarray, ends: np.ndarray, time: np.ndarray, gap: int
) -> tuple[tuple[float, float], ...]:
    # starts/ends are sample indices (inclusive) of sorted runs; join runs closer than gap.
    out: list[list[int]] = []
    for s, e in zip(starts, ends, strict=True):
        if out and s - out[-1][1] <= gap:
            out[-1][1] = int(e)
        else:
            out.append([int(s), int(e)])
    return tuple((float(time[s]), float(time[e])) for s, e in out)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1


def _flat(x: np.ndarray, w: int, qs: QualitySettings) -> np.ndarray:
    n = x.shape[0]
    n_full = n // w
    segs = [x[: n_full * w].reshape(n_full, w)] if n_full else []
    std = np.concatenate(
        [s.std(axis=1) for s in segs] + ([np.array([x[n_full * w :].std()])] if n % w else [])
    )
    ptp = np.concatenate(
        [np.ptp(s, axis=1) for s in segs] + ([np.array([np.ptp(x[n_full * w :])])] if n % w else [])
    )
    ref = float(np.percentile(std, 90))
    flat_win = (std <= max(qs.flat_abs, qs.flat_rel * ref)) | (ptp == 0)
    return np.repeat(flat_win, w)[:n]


def _clipping(x: np.ndarray, qs: QualitySettings) -> tuple[np.ndarray, float, float]:
    lo, hi = float(x.min()), float(x.max())
    if qs.rail is not None:
        return (x >= qs.rail) | (x <= -qs.rail), -qs.rail, qs.rail
    tol = qs.clip_tol * (hi - lo)
    if hi == lo:
        return np.zeros(x.shape, bool), lo, hi
    at_hi = x >= hi - tol
    at_lo = x <= lo + tol
    mask = np.zeros(x.shape, bool)
    if at_hi.sum() >= qs.clip_min_count:
        mask |= at_hi
    if at_lo.sum() >= qs.clip_min_count:
        mask |= at_lo
    return mask, lo, hi


_NEIGHBOURS = (-7.0, -6.0, -5.0, -4.0, -3.0, 3.0, 4.0, 5.0, 6.0, 7.0)


def _line_powers(segs: np.ndarray, rate: float, freqs: np.ndarray) -> np.ndarray:
    # |DFT coefficient|² at exactly each frequency, per window (rows of segs), scaled so that a
    # sine of amplitude A gives A²: shape (n_windows, n_freqs).
    phase = 2 * np.pi * np.outer(np.arange(segs.shape[1]) / rate, freqs)
    re, im = segs @ np.cos(phase), segs @ np.sin(phase)  # real products use BLAS
    return (re * re + im * im) * (2.0 / segs.shape[1]) ** 2


def _mains(
    x: np.ndarray, time: np.ndarray, rate: float, qs: QualitySettings
) -> tuple[float | None, float, float, tuple[tuple[float, float], ...], list[str]]:
    notes = []
    freqs = [f for f in qs.mains_hz if f + max(_NEIGHBOURS) < 0.95 * 0.5 * rate]
    skipped = [f for f in qs.mains_hz if f not in freqs]
    if skipped:
        notes.append(
            f"mains check at {', '.join(f'{f:g}' for f in skipped)} Hz skipped: "
            f"{rate:g} Hz sampling is too slow"
        )
    w = round(qs.mains_window_s * rate)
    n = x.shape[0]
    if not freqs or w < 2 or n < w:
        return None, 0.0, 0.0, (), notes
    n_win = n // w
    segs = x[: n_win * w].reshape(n_win, w)
    segs = segs - segs.mean(axis=1, keepdims=True)
    seg_var = np.maximum(segs.var(axis=1), 1e-300)
    var = max(float(x.var()), 1e-300)
    best: tuple[float, float, float, tuple] | None = None
    for f in freqs:
        p = _line_powers(segs, rate, np.array([f, *(f + d for d in _NEIGHBOURS)]))
        p_line, p_nb = p[:, 0], p[:, 1:].mean(axis=1)
        flagged = (p_line > qs.mains_prominence * np.maximum(p_nb, 1e-300)) & (
            0.5 * p_line / seg_var >= qs.mains_min_fraction
        )
        if not flagged.any():
            continue
        # Amplitude over the windows where the line is present (whole cycles: no leakage).
        idx = np.flatnonzero(flagged)
        amp = math.sqrt(float(_line_powers(segs[idx].reshape(1, -1), rate, np.array([f]))[0, 0]))
        starts, ends = _runs(flagged)
        spans = tuple(
            (float(time[s * w]), float(time[min((e + 1) * w, n) - 1]))
            for s, e in zip(starts, ends, strict=True)
        )
        if best is None or amp > best[1]:
            best = (f, amp, 0.5 * amp * amp / var, spans)
    if best is None:
        return None, 0.0, 0.0, (), notes
    return best[0], best[1], best[2], best[3], notes


def quality_report(
    data: Any,
    rate: float | None = None,
    names: Any = None,
    settings: QualitySettings | None = None,
) -> QualityReport:
    """Check every channel of a raw EMG recording.

    Parameters
    ----------
    data
        :class:`~nmbc.emg.recording.EmgRecording`, table, Signals or array.
    rate
        Sampling rate for arrays and Signals, Hz.
    names
        Channel names for an array.
    settings
        Thresholds.

    Returns
    -------
    QualityReport
    """
    qs = settings or QualitySettings()
    rec: EmgRecording = as_recording(data, rate, names)
    w = max(2, round(qs.window_s * rec.rate))
    gap = round(qs.merge_gap_s * rec.rate)
    notes: list[str] = []
    out = []
    for j, name in enumerate(rec.names):
        x = rec.values[:, j]
        issues = []
        flat = _flat(x, w, qs)
        fs, fe = _runs(flat)
        flat_spans = _merge(fs, fe, rec.time, 0)
        flat_frac = float(flat.mean())
        if flat_frac >= qs.disconnected_fraction:
            issues.append("disconnected")
        elif flat.any():
            issues.append("flat")
        clip, lo, hi = _clipping(x, qs)
        cs, ce = _runs(clip)
        clip_spans = _merge(cs, ce, rec.time, gap)
        if clip.any():
            issues.append("clipping")
        f0, amp, frac, mspans, mnotes = _mains(x, rec.time, rec.rate, qs)
        for m in mnotes:
            if m not in notes:
                notes.append(m)
        if f0 is not None:
            issues.append("mains")
        out.append(
            ChannelQuality(
                name=name,
                issues=tuple(issues),
                rms=float(x.std()),
                flat_fraction=flat_frac,
                flat_spans=flat_spans,
                clip_samples=int(clip.sum()),
                clip_fraction=float(clip.mean()),
                clip_spans=clip_spans,
                rail_low=lo,
                rail_high=hi,
                mains_hz=f0,
                mains_amplitude=amp,
                mains_fraction=frac,
                mains_spans=mspans,
            )
        )
    return QualityReport(rec.source, rec.rate, rec.duration, tuple(out), qs, tuple(notes))
