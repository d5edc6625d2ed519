"""The EMG chain run two ways: zero-phase offline, and causal with carried state.

Chain (one definition, :class:`~nmbc.emg.settings.EmgSettings`)
----------------------------------------------------------------
1. Offset removal. Offline: the channel's mean (or median) over the trial. Causal: the running
   mean of the samples seen so far during the first ``causal_offset_window_s`` seconds, then
   frozen (or a fixed offset given to :meth:`EmgProcessor.stream`, e.g. from a rest recording).
   The band-pass's high-pass removes any constant left after its transient.
2. Band-pass (Butterworth, default 20–450 Hz, upper cut-off capped below Nyquist).
3. Full-wave rectification.
4. Envelope low-pass (Butterworth, default 6 Hz); negative undershoot set to zero.
5. Normalisation: division by each channel's MVC peak. The gain is fixed for the whole run;
   values above one are kept or clipped (``above_one``) and flagged either way.

Zero-phase runs each filter forward and backward (``scipy.signal.sosfiltfilt``); causal runs
them forward from rest (the numba kernel :func:`nmbc.emg._kernels._chain_block`, which equals
``scipy.signal.sosfilt``). Fed in chunks of any size, including single samples, a stream gives
exactly the one-shot causal result.

Envelopes already processed (``input = "envelope"``) skip steps 1–4 and pass through unchanged.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy import signal

from nmbc.emg import _kernels as K  # noqa: N812
from nmbc.emg.filters import ChainDesign, design_chain
from nmbc.emg.recording import EmgRecording, as_recording, stage_warning
from nmbc.emg.settings import EmgSettings
from nmbc.errors import ConfigError, DataError

__all__ = ["EmgProcessor", "EmgResult", "EmgStream", "spans_from_mask"]

log = logging.getLogger(__name__)

_UNUSED_SOS = np.array([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]])


def spans_from_mask(mask: np.ndarray, time: np.ndarray) -> list[tuple[float, float]]:
    """Time spans ``(start, end)`` in s of the runs of ``True`` in ``mask``.

    ``end`` is the time of the last sample of the run.
    """
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return []
    d = np.diff(np.concatenate([[0], m.view(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return [(float(time[s]), float(time[e])) for s, e in zip(starts, ends, strict=True)]


@dataclass(frozen=True)
class EmgResult:
    """Envelopes (or excitations, when normalised) of a recording.

    Attributes
    ----------
    names
        Channel names.
    values
        Shape ``(n_samples, n_channels)``: normalised excitations (dimensionless) when ``peaks``
        is given, else envelopes in the recording's units.
    time
        Sample times, s.
    rate
        Sampling rate, Hz.
    mode
        ``"zero-phase"`` or ``"causal"`` (``"pass-through"`` for envelopes without filtering).
    settings
        The chain.
    design
        Filters used at this rate (``None`` for envelopes).
    peaks
        MVC peak per channel, or ``None`` (not normalised).
    above_one
        Policy (``"keep"`` or ``"clip"``).
    above
        Boolean mask, same shape as ``values``: normalised value above one (before clipping).
    source
        The recording's file.
    """

    names: tuple[str, ...]
    values: np.ndarray
    time: np.ndarray
    rate: float
    mode: str
    settings: EmgSettings
    design: ChainDesign | None
    peaks: dict[str, float] | None
    above_one: str
    above: np.ndarray
    source: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def normalised(self) -> bool:
        """Whether the values are divided by MVC peaks."""
        return self.peaks is not None

    def above_one_summary(self) -> dict[str, dict[str, Any]]:
        """Per channel: samples above one, their fraction, the largest value written, and the
        time spans."""
        out = {}
        for j, n in enumerate(self.names):
            m = self.above[:, j]
            out[n] = {
                "samples": int(m.sum()),
                "fraction": float(m.mean()) if m.size else 0.0,
                "max": float(self.values[:, j].max()) if m.size else None,
                "spans": spans_from_mask(m, self.time),
            }
        return out

    def record(self) -> dict[str, Any]:
        """Everything needed to reproduce the output (written to the output header)."""
        return {
            "mode": self.mode,
            "input": self.settings.input,
            "settings": self.settings.to_dict(),
            "effective": self.design.effective() if self.design else None,
            "normalised": self.normalised,
            "mvc": self.peaks,
            "above_one": self.above_one,
            "source": self.source,
            "notes": list(self.notes),
        }


def _iparams(design: ChainDesign, normalise: bool, clip: bool, offset_mode: int) -> np.ndarray:
    s = design.settings
    raw = s.input == "raw"
    return K.chain_options(
        band=int(raw and design.band_sos is not None),
        rectify=int(raw and s.rectify),
        low=int(raw and design.lowpass_sos is not None),
        floor=int(raw and s.floor_zero),
        normalise=int(normalise),
        clip=int(clip),
        offset_mode=offset_mode if raw else 0,
        offset_window=design.offset_window_n,
    )


class EmgStream:
    """Causal, stateful EMG chain for real time: feed chunks or single samples.

    Made by :meth:`EmgProcessor.stream`. The gain (MVC peaks) is fixed at construction and
    never changes while streaming.

    Attributes
    ----------
    names
        Channel order of the samples.
    rate
        Sampling rate, Hz.
    design
        Filters.
    peaks
        MVC peak per channel (array in ``names`` order), or ``None``.
    """

    def __init__(
        self,
        names: tuple[str, ...],
        design: ChainDesign,
        peaks: np.ndarray | None,
        above_one: str,
        offset: np.ndarray | None,
    ) -> None:
        self.names = names
        self.rate = design.rate
        self.design = design
        self.peaks = None if peaks is None else peaks.copy()
        self.above_one = above_one
        self._fixed_offset = None if offset is None else np.asarray(offset, float).copy()
        k = len(names)
        self._band_sos = design.band_sos if design.band_sos is not None else _UNUSED_SOS
        self._low_sos = design.lowpass_sos if design.lowpass_sos is not None else _UNUSED_SOS
        self._peaks_arr = np.ones(k) if peaks is None else np.ascontiguousarray(peaks, float)
        if offset is not None:
            mode = 2
        elif design.settings.causal_offset_window_s > 0 and design.offset_window_n > 0:
            mode = 1
        else:
            mode = 0
        self._iparams = _iparams(design, peaks is not None, above_one == "clip", mode)
        self.reset()

    def reset(self) -> None:
        """Return to the state before the first sample (filters at rest, offset not estimated)."""
        k = len(self.names)
        self._offset = np.zeros(k) if self._fixed_offset is None else self._fixed_offset.copy()
        self._offset_sum = np.zeros(k)
        self._counter = np.zeros(2, dtype=np.int64)
        self._zi_band = np.zeros((self._band_sos.shape[0], 2, k))
        self._zi_low = np.zeros((self._low_sos.shape[0], 2, k))
        self._out1 = np.empty(k)
        self._above1 = np.empty(k, dtype=np.uint8)
        self.last_above = np.zeros((0, k), dtype=bool)

    @property
    def n_samples(self) -> int:
        """Samples processed since the start (or the last reset)."""
        return int(self._counter[0])

    @property
    def n_above_one(self) -> int:
        """Values flagged above one so far (all channels)."""
        return int(self._counter[1])

    @property
    def offset(self) -> np.ndarray:
        """Current offset estimate per channel (a copy)."""
        return self._offset.copy()

    def process(self, chunk: np.ndarray) -> np.ndarray:
        """Process a chunk of shape ``(n, n_channels)`` (or one sample ``(n_channels,)``).

        Returns
        -------
        numpy.ndarray
            Envelopes/excitations of the same shape. :attr:`last_above` holds the flags
            (normalised value above one) of the chunk.

        Raises
        ------
        DataError
            If the chunk has the wrong number of channels or non-finite values.
        """
        x = np.asarray(chunk, dtype=float)
        single = x.ndim == 1
        if single:
            x = x[None, :]
        k = len(self.names)
        if x.ndim != 2 or x.shape[1] != k:
            raise DataError(f"chunk has shape {np.shape(chunk)}, expected (n, {k}) or ({k},)")
        if not np.isfinite(x).all():
            raise DataError("chunk holds non-finite EMG values")
        x = np.ascontiguousarray(x)
        out = np.empty_like(x)
        above = np.empty(x.shape, dtype=np.uint8)
        K._chain_block(*self._args(x, out, above))
        self.last_above = above.astype(bool)
        return out[0] if single else out

    def step(self, sample: np.ndarray) -> np.ndarray:
        """Process one sample ``(n_channels,)``; returns a view of an internal buffer.

        Cheaper than :meth:`process` (no shape check, no allocation); copy the result if it is
        kept past the next call.

        Raises
        ------
        DataError
            If the sample holds a non-finite value (the state is left unchanged).
        """
        if K._chain_sample(*self._args(sample, self._out1, self._above1)) < 0:
            raise DataError("non-finite EMG sample (state left unchanged)")
        return self._out1

    def _args(self, x: np.ndarray, out: np.ndarray, above: np.ndarray) -> tuple:
        return (
            x,
            self._band_sos,
            self._low_sos,
            self._peaks_arr,
            self._iparams,
            self._offset,
            self._offset_sum,
            self._counter,
            self._zi_band,
            self._zi_low,
            out,
            above,
        )

    def kernel_arrays(self) -> dict[str, np.ndarray]:
        """The arrays :func:`nmbc.emg._kernels._chain_sample` takes, for a compiled caller.

        The state arrays are the stream's own (not copies): a runtime calling the kernel
        directly advances this stream.
        """
        return {
            "band_sos": self._band_sos,
            "low_sos": self._low_sos,
            "peaks": self._peaks_arr,
            "iparams": self._iparams,
            "offset": self._offset,
            "offset_sum": self._offset_sum,
            "counter": self._counter,
            "zi_band": self._zi_band,
            "zi_low": self._zi_low,
        }


class EmgProcessor:
    """The EMG chain with its MVC normalisation, run offline (zero-phase) or causally.

    Parameters
    ----------
    settings
        The chain (defaults: 20–450 Hz band-pass, 6 Hz envelope).
    mvc
        MVC peak per channel (a mapping, or a fitted :class:`~nmbc.emg.mvc.MvcNormaliser`), or
        ``None`` for envelopes that are not normalised.
    above_one
        ``"keep"`` or ``"clip"`` normalised values above one (flagged either way).

    Examples
    --------
    >>> proc = EmgProcessor(EmgSettings(), {"soleus_r": 2.1e-4})     # doctest: +SKIP
    >>> result = proc.process_offline(recording)                     # doctest: +SKIP
    >>> stream = proc.stream(("soleus_r",), rate=2000.0)             # doctest: +SKIP
    >>> excitation = stream.process(chunk)                           # doctest: +SKIP
    """

    def __init__(
        self,
        settings: EmgSettings | None = None,
        mvc: Mapping[str, float] | Any | None = None,
        *,
        above_one: Literal["keep", "clip"] = "keep",
    ) -> None:
        self.settings = settings
        self.mvc = mvc
        self.above_one = above_one

    # -- helpers -------------------------------------------------------------------------
    def _settings(self) -> EmgSettings:
        s = self.settings if self.settings is not None else EmgSettings()
        if not isinstance(s, EmgSettings):
            raise ConfigError(f"settings must be EmgSettings, got {type(s).__name__}")
        if self.above_one not in ("keep", "clip"):
            raise ConfigError(f"above_one must be 'keep' or 'clip', got {self.above_one!r}")
        return s

    def _peaks(self, names: Sequence[str]) -> np.ndarray | None:
        if self.mvc is None:
            return None
        mvc = getattr(self.mvc, "peaks_", self.mvc)
        if not isinstance(mvc, Mapping):
            raise ConfigError(
                "mvc must map channel names to MVC peaks (or be a fitted MvcNormaliser)"
            )
        missing = [n for n in names if n not in mvc]
        if missing:
            raise ConfigError(
                f"no MVC peak for channel {', '.join(repr(m) for m in missing)} "
                f"(MVC peaks are given for: {', '.join(mvc) or 'none'})"
            )
        peaks = np.array([float(mvc[n]) for n in names])
        bad = ~(np.isfinite(peaks) & (peaks > 0))
        if bad.any():
            n = names[int(np.argmax(bad))]
            raise ConfigError(f"MVC peak of channel '{n}' must be finite and > 0, got {mvc[n]}")
        return peaks

    # -- offline -------------------------------------------------------------------------
    def process(self, data: Any, rate: float | None = None, names: Sequence[str] | None = None):
        """Run the chain in the settings' ``mode`` (zero-phase or causal). See
        :meth:`process_offline`."""
        if self._settings().mode == "causal":
            return self.process_causal(data, rate, names)
        return self.process_offline(data, rate, names)

    def process_offline(
        self, data: Any, rate: float | None = None, names: Sequence[str] | None = None
    ) -> EmgResult:
        """Zero-phase processing of a whole recording (calibration, analysis).

        Parameters
        ----------
        data
            :class:`~nmbc.emg.recording.EmgRecording`, :class:`~nmbc.io.sto.Table`,
            :class:`~nmbc.io.trial.Signals` or an array ``(n_samples, n_channels)``.
        rate
            Sampling rate in Hz (needed for Signals and arrays).
        names
            Channel names for an array.

        Returns
        -------
        EmgResult

        Raises
        ------
        ConfigError
            Bad settings for this rate, or a channel without an MVC peak.
        DataError
            A recording too short for zero-phase filtering, or non-finite values.
        """
        s = self._settings()
        rec = as_recording(data, rate, names)
        peaks = self._peaks(rec.names)
        _check_finite(rec)
        design = design_chain(s, rec.rate)
        warned = _warn_if_processed(rec, s)
        x = rec.values.copy()
        if s.input == "raw":
            if s.offset == "mean":
                x -= x.mean(axis=0)
            elif s.offset == "median":
                x -= np.median(x, axis=0)
            x = _filtfilt(design.band_sos, x, "band_hz", rec)
            if s.rectify:
                np.abs(x, out=x)
            x = _filtfilt(design.lowpass_sos, x, "lowpass_hz", rec)
            if s.floor_zero:
                np.maximum(x, 0.0, out=x)
        mode = "zero-phase" if s.input == "raw" else "pass-through"
        return self._finish(rec, x, peaks, design, mode, warned=warned)

    def process_causal(
        self, data: Any, rate: float | None = None, names: Sequence[str] | None = None
    ) -> EmgResult:
        """Causal processing of a whole recording at once: what a stream would output.

        Parameters are those of :meth:`process_offline`.
        """
        s = self._settings()
        rec = as_recording(data, rate, names)
        self._peaks(rec.names)
        _check_finite(rec)
        warned = _warn_if_processed(rec, s)
        stream = self.stream(rec.names, rec.rate)
        y = stream.process(rec.values)
        design = stream.design
        res = self._finish(
            rec,
            y,
            None,
            design,
            "causal" if s.input == "raw" else "pass-through",
            already=stream,
            warned=warned,
        )
        return res

    def _finish(
        self,
        rec: EmgRecording,
        x: np.ndarray,
        peaks: np.ndarray | None,
        design: ChainDesign,
        mode: str,
        already: EmgStream | None = None,
        warned: str | None = None,
    ) -> EmgResult:
        s = self._settings()
        notes = list(design.notes) + ([warned] if warned else [])
        if already is not None:
            above = already.last_above
            peaks = already.peaks
        elif peaks is not None:
            x = x / peaks
            above = x > 1.0
            if self.above_one == "clip":
                x = np.where(above, 1.0, x)
        else:
            above = np.zeros(x.shape, dtype=bool)
        if peaks is not None and above.any():
            notes.append(
                f"{int(above.sum())} normalised values above one "
                f"({'clipped to 1' if self.above_one == 'clip' else 'kept'})"
            )
            log.warning("%s: %s", rec.source or "EMG", notes[-1])
        return EmgResult(
            names=rec.names,
            values=x,
            time=rec.time,
            rate=rec.rate,
            mode=mode,
            settings=s,
            design=None if s.input == "envelope" else design,
            peaks=None if peaks is None else dict(zip(rec.names, map(float, peaks), strict=True)),
            above_one=self.above_one,
            above=above,
            source=rec.source,
            notes=tuple(notes),
        )

    # -- streaming -----------------------------------------------------------------------
    def stream(
        self, names: Sequence[str], rate: float, *, offset: np.ndarray | None = None
    ) -> EmgStream:
        """A causal, stateful stream for channels ``names`` sampled at ``rate`` Hz.

        Parameters
        ----------
        names
            Channel order of the samples that will be fed.
        rate
            Sampling rate, Hz.
        offset
            Fixed offset per channel (e.g. the mean of a rest recording) instead of the running
            estimate over the first ``causal_offset_window_s``.

        Raises
        ------
        ConfigError
            Bad settings at this rate, or a channel without an MVC peak.
        """
        s = self._settings()
        names = tuple(names)
        peaks = self._peaks(names)
        design = design_chain(s, float(rate))
        if offset is not None:
            offset = np.asarray(offset, dtype=float)
            if offset.shape != (len(names),) or not np.isfinite(offset).all():
                raise ConfigError(
                    f"offset must hold one finite value per channel ({len(names)}), "
                    f"got shape {offset.shape}"
                )
        return EmgStream(names, design, peaks, self.above_one, offset)


def _filtfilt(sos: np.ndarray | None, x: np.ndarray, what: str, rec: EmgRecording) -> np.ndarray:
    if sos is None:
        return x
    # scipy's default pad length for sosfiltfilt; a shorter signal cannot be filtered.
    n_zero = min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    padlen = 3 * (2 * sos.shape[0] + 1 - n_zero)
    if x.shape[0] <= padlen:
        raise DataError(
            f"{x.shape[0]} samples are too few for zero-phase filtering ({what}: needs more "
            f"than {padlen})",
            rec.source or None,
        )
    return signal.sosfiltfilt(sos, x, axis=0)


def _warn_if_processed(rec: EmgRecording, s: EmgSettings) -> str | None:
    # Filtering as raw what looks rectified or enveloped destroys it (2 kHz envelopes taken for
    # raw EMG by their rate): say so loudly, whoever decided that the input is raw.
    if s.input != "raw" or (s.band_hz is None and not s.rectify):
        return None
    msg = stage_warning(rec)
    if msg:
        log.warning("%s: %s", rec.source or "EMG", msg)
    return msg


def _check_finite(rec: EmgRecording) -> None:
    bad = ~np.isfinite(rec.values)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise DataError(
            f"non-finite EMG value at t = {rec.time[r]:.6g} s",
            rec.source or None,
            column=rec.names[c],
        )
