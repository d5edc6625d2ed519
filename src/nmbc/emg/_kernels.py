"""Numba kernels of the causal EMG chain (kernel API for the 1 kHz runtime loop).

All kernels take plain arrays and scalars and update their state arrays in place, so that the
runtime can call them from its own compiled step. Filter states use scipy's layout for
``sosfilt``'s ``zi`` for samples along axis 0: shape ``(n_sections, 2, n_channels)``, direct form II
transposed, so a state
can be seeded from ``scipy.signal.sosfilt_zi`` and the output agrees with ``scipy.signal.sosfilt``
(checked in ``tests/emg/test_kernels.py`` against ``tests/reference/emg_reference.py``).

Chain parameters (``iparams``, int64)
-------------------------------------
Made by :func:`chain_options` from named values: ``band`` use band-pass, ``rectify``, ``low`` use
low-pass, ``floor`` floor negative values at zero, ``normalise`` divide by ``peaks``, ``clip``
clip normalised values above one (each 0 or 1), ``offset_mode`` (0 none, 1 running mean over the
first ``offset_window`` samples then frozen, 2 fixed ``offset``), ``offset_window`` in samples.
The positions are private to this file (:data:`CHAIN_OPTIONS` names them in order): callers pass
names, never offsets. (A numpy record would carry the names into the kernel, but numba types a
structured array at every call from Python, doubling the cost of a one-sample step.)

State
-----
``offset`` (n_channels,) current offset estimate; ``offset_sum`` (n_channels,) running sum;
``counter`` (2,) int64: samples seen, and samples flagged above one (all channels);
``zi_band``, ``zi_low`` filter states.
"""

from __future__ import annotations

import numpy as np

from nmbc._numba import jit

__all__ = [
    "CHAIN_OPTIONS",
    "_chain_block",
    "_chain_sample",
    "_sosfilt_block",
    "_sosfilt_sample",
    "chain_options",
]

#: The names of the chain parameters, in their order in ``iparams``.
CHAIN_OPTIONS = (
    "band",
    "rectify",
    "low",
    "floor",
    "normalise",
    "clip",
    "offset_mode",
    "offset_window",
)
_BAND, _RECTIFY, _LOW, _FLOOR, _NORMALISE, _CLIP, _OFFSET_MODE, _OFFSET_WINDOW = range(8)


def chain_options(**values: int) -> np.ndarray:
    """The ``iparams`` array of the chain kernels from named values (those not given: 0).

    Raises
    ------
    KeyError
        Naming a parameter that is not in :data:`CHAIN_OPTIONS`.
    """
    out = np.zeros(len(CHAIN_OPTIONS), dtype=np.int64)
    for name, value in values.items():
        if name not in CHAIN_OPTIONS:
            raise KeyError(f"no chain option {name!r} (options: {', '.join(CHAIN_OPTIONS)})")
        out[CHAIN_OPTIONS.index(name)] = value
    return out


@jit
def _sos_channel(sos: np.ndarray, zi: np.ndarray, c: int, x: float) -> float:
    # Direct form II transposed, section by section, in scipy's order of operations.
    y = x
    for s in range(sos.shape[0]):
        out = sos[s, 0] * y + zi[s, 0, c]
        zi[s, 0, c] = sos[s, 1] * y - sos[s, 4] * out + zi[s, 1, c]
        zi[s, 1, c] = sos[s, 2] * y - sos[s, 5] * out
        y = out
    return y


@jit
def _sosfilt_sample(sos: np.ndarray, zi: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
    """Filter one sample of every channel through second-order sections.

    Parameters
    ----------
    sos
        Sections, shape ``(n_sections, 6)``, ``a0 == 1``.
    zi
        State, shape ``(n_sections, 2, n_channels)``, updated in place.
    x
        Input sample, shape ``(n_channels,)``.
    y
        Output, shape ``(n_channels,)``, written.
    """
    for c in range(x.shape[0]):
        y[c] = _sos_channel(sos, zi, c, x[c])


@jit
def _sosfilt_block(sos: np.ndarray, zi: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
    """Filter a block ``x`` of shape ``(n_samples, n_channels)`` into ``y``, carrying ``zi``."""
    for i in range(x.shape[0]):
        for c in range(x.shape[1]):
            y[i, c] = _sos_channel(sos, zi, c, x[i, c])


@jit
def _chain_sample(
    x: np.ndarray,
    band_sos: np.ndarray,
    low_sos: np.ndarray,
    peaks: np.ndarray,
    iparams: np.ndarray,
    offset: np.ndarray,
    offset_sum: np.ndarray,
    counter: np.ndarray,
    zi_band: np.ndarray,
    zi_low: np.ndarray,
    out: np.ndarray,
    above: np.ndarray,
) -> int:
    """Run one sample of every channel through the causal chain.

    Parameters
    ----------
    x
        Raw sample, shape ``(n_channels,)`` (or an envelope sample when the filters are off).
    band_sos, low_sos
        Band-pass and low-pass sections (ignored when switched off in ``iparams``; pass a
        ``(1, 6)`` array then).
    peaks
        MVC peaks, shape ``(n_channels,)`` (used when normalising).
    iparams
        Switches, from :func:`chain_options` (see the module docstring).
    offset, offset_sum, counter, zi_band, zi_low
        State, updated in place.
    out
        Envelope / excitation, shape ``(n_channels,)``, written.
    above
        Shape ``(n_channels,)`` uint8, written: 1 where the normalised value exceeded one
        (before clipping).

    Returns
    -------
    int
        Number of channels above one in this sample, or ``-1`` if the sample holds a non-finite
        value: then nothing is written and the state is left as it was (a NaN would otherwise
        stay in the filter state for good); the caller decides (raise offline, count and trip
        safety in the runtime).
    """
    for c in range(x.shape[0]):
        if not np.isfinite(x[c]):
            return -1
    n_seen = counter[0]
    mode = iparams[_OFFSET_MODE]
    estimating = mode == 1 and n_seen < iparams[_OFFSET_WINDOW]
    n_above = 0
    for c in range(x.shape[0]):
        v = x[c]
        if estimating:
            offset_sum[c] += v
            offset[c] = offset_sum[c] / (n_seen + 1)
        if mode != 0:
            v = v - offset[c]
        if iparams[_BAND] != 0:
            v = _sos_channel(band_sos, zi_band, c, v)
        if iparams[_RECTIFY] != 0:
            v = abs(v)
        if iparams[_LOW] != 0:
            v = _sos_channel(low_sos, zi_low, c, v)
        if iparams[_FLOOR] != 0 and v < 0.0:
            v = 0.0
        flag = 0
        if iparams[_NORMALISE] != 0:
            v = v / peaks[c]
            if v > 1.0:
                flag = 1
                n_above += 1
                if iparams[_CLIP] != 0:
                    v = 1.0
        out[c] = v
        above[c] = flag
    counter[0] = n_seen + 1
    counter[1] += n_above
    return n_above


@jit
def _chain_block(
    x: np.ndarray,
    band_sos: np.ndarray,
    low_sos: np.ndarray,
    peaks: np.ndarray,
    iparams: np.ndarray,
    offset: np.ndarray,
    offset_sum: np.ndarray,
    counter: np.ndarray,
    zi_band: np.ndarray,
    zi_low: np.ndarray,
    out: np.ndarray,
    above: np.ndarray,
) -> int:
    """:func:`_chain_sample` over a block ``x`` of shape ``(n_samples, n_channels)``.

    ``out`` (float64) and ``above`` (uint8) have the shape of ``x``. Returns the number of
    values above one in the block, or ``-(i + 1)`` if sample ``i`` is not finite (processing
    stops there; samples before it are processed and committed).
    """
    total = 0
    for i in range(x.shape[0]):
        r = _chain_sample(
            x[i],
            band_sos,
            low_sos,
            peaks,
            iparams,
            offset,
            offset_sum,
            counter,
            zi_band,
            zi_low,
            out[i],
            above[i],
        )
        if r < 0:
            return -(i + 1)
        total += r
    return total
