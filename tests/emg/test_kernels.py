"""Numba kernels of the causal chain against their slow twins (tests/reference/emg_reference.py)
and scipy.signal.sosfilt."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from nmbc.emg import EmgProcessor, EmgSettings, design_chain
from nmbc.emg import _kernels as kern
from reference.emg_reference import causal_chain, sosfilt_loop

# Agreement with scipy: same direct form II transposed in the same order of operations, so
# differences are at most rounding; 1e-12 relative to the signal's scale is generous.
RTOL = 1e-12


@pytest.fixture(scope="module")
def raw() -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.normal(size=(3000, 4)) * np.array([1e-4, 2e-4, 5e-5, 1e-3]) + 0.01


@pytest.mark.parametrize(
    "sos",
    [
        signal.butter(2, [20, 450], btype="band", fs=2000, output="sos"),
        signal.butter(4, 6, fs=2000, output="sos"),
        signal.butter(1, 100, btype="high", fs=1000, output="sos"),
        signal.cheby1(3, 1.0, [30, 300], btype="band", fs=1000, output="sos"),
    ],
)
def test_sosfilt_sample_equals_scipy(sos: np.ndarray, raw: np.ndarray) -> None:
    zi = np.zeros((sos.shape[0], 2, raw.shape[1]))
    y = np.empty_like(raw)
    for i in range(raw.shape[0]):
        kern._sosfilt_sample(sos, zi, raw[i], y[i])
    ref, zf = signal.sosfilt(sos, raw, axis=0, zi=np.zeros((sos.shape[0], 2, raw.shape[1])))
    scale = np.abs(ref).max()
    np.testing.assert_allclose(y, ref, rtol=0, atol=RTOL * scale)
    np.testing.assert_allclose(zi, zf, rtol=0, atol=RTOL * scale)


def test_sosfilt_block_with_scipy_zi(raw: np.ndarray) -> None:
    # A state seeded from scipy's sosfilt_zi (steady state for a step) is used as scipy uses it.
    sos = signal.butter(2, [20, 450], btype="band", fs=2000, output="sos")
    zi0 = signal.sosfilt_zi(sos)[:, :, None] * raw[0][None, None, :]
    ref, _ = signal.sosfilt(sos, raw, axis=0, zi=zi0.copy())
    zi = zi0.copy()
    y = np.empty_like(raw)
    kern._sosfilt_block(sos, zi, raw[:1000], y[:1000])
    kern._sosfilt_block(sos, zi, raw[1000:], y[1000:])
    np.testing.assert_allclose(y, ref, rtol=0, atol=RTOL * np.abs(ref).max())


def test_sosfilt_against_difference_equations(raw: np.ndarray) -> None:
    sos = signal.butter(2, [20, 450], btype="band", fs=2000, output="sos")
    x = np.ascontiguousarray(raw[:400, :2])  # the layout nmbc passes (one compiled signature)
    zi = np.zeros((sos.shape[0], 2, 2))
    y = np.empty_like(x)
    kern._sosfilt_block(sos, zi, x, y)
    np.testing.assert_allclose(y, sosfilt_loop(sos, x), rtol=0, atol=1e-13)


@pytest.mark.parametrize("clip", [False, True])
@pytest.mark.parametrize("window_s", [0.0, 0.1, 10.0])
def test_chain_kernel_equals_reference(raw: np.ndarray, clip: bool, window_s: float) -> None:
    settings = EmgSettings(causal_offset_window_s=window_s)
    rate = 2000.0
    d = design_chain(settings, rate)
    names = tuple(f"c{i}" for i in range(raw.shape[1]))
    peaks = np.array([3e-5, 5e-5, 1e-5, 2e-4])
    proc = EmgProcessor(
        settings, dict(zip(names, peaks, strict=True)), above_one="clip" if clip else "keep"
    )
    out = proc.process_causal(raw, rate, names)
    ref, above = causal_chain(
        raw, d.band_sos, d.lowpass_sos, offset_window=d.offset_window_n, peaks=peaks, clip=clip
    )
    np.testing.assert_allclose(out.values, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    # Flags can only differ where the value is within rounding of 1.
    differ = out.above != above
    assert np.all(np.abs(ref[differ] - 1.0) < 1e-9)
    assert above.any()  # the case exercises the flags


def test_chain_kernel_fixed_offset_and_switches(raw: np.ndarray) -> None:
    settings = EmgSettings(band_hz=None, rectify=True, lowpass_hz=10.0, floor_zero=False)
    d = design_chain(settings, 1000.0)
    names = ("a", "b", "c", "d")
    off = raw[:200].mean(axis=0)
    stream = EmgProcessor(settings).stream(names, 1000.0, offset=off)
    y = stream.process(raw)
    ref, _ = causal_chain(
        raw, None, d.lowpass_sos, offset_window=0, floor_zero=False, fixed_offset=off
    )
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_array_equal(stream.offset, off)
