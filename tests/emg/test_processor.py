"""Offline (zero-phase) chain: against a scipy composition and analytic envelopes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from nmbc.emg import EmgProcessor, EmgRecording, EmgSettings, design_chain
from nmbc.errors import ConfigError, DataError
from nmbc.io.sto import Table
from nmbc.io.trial import Signals
from reference.emg_reference import zero_phase_chain

RATE = 2000.0


@pytest.mark.parametrize("offset", ["mean", "median"])
def test_offline_equals_scipy_composition(offset: str) -> None:
    rng = np.random.default_rng(11)
    x = rng.normal(size=(6000, 2)) * 1e-4 + np.array([0.05, -0.01])
    s = EmgSettings(offset=offset)
    d = design_chain(s, RATE)
    res = EmgProcessor(s).process_offline(x, RATE, ("a", "b"))
    ref = zero_phase_chain(x, d.band_sos, d.lowpass_sos, offset=offset)
    np.testing.assert_allclose(res.values, ref, rtol=0, atol=1e-15)
    assert res.mode == "zero-phase" and not res.normalised


def _steady_envelope(amplitude, f_carrier, band_gain, lowpass_sos, zero_phase) -> np.ndarray:
    """The chain's exact periodic steady state for a sine, over one second (whole periods).

    In steady state the band-pass turns A sin(ωt) into A|H| sin(ωt + arg H) (zero-phase: A|H|²
    sin ωt); rectification gives a periodic signal whose every harmonic the low-pass scales by
    its frequency response (zero-phase: |L|²). Computed with scipy's ``sosfreqz`` and an FFT,
    independently of the time-domain filters under test.
    """
    n = int(RATE)
    t = np.arange(n) / RATE
    if zero_phase:
        band = amplitude * abs(band_gain) ** 2 * np.sin(2 * np.pi * f_carrier * t)
    else:
        band = amplitude * abs(band_gain) * np.sin(2 * np.pi * f_carrier * t + np.angle(band_gain))
    spectrum = np.fft.rfft(np.abs(band))
    _, low = signal.sosfreqz(lowpass_sos, worN=np.fft.rfftfreq(n, 1 / RATE), fs=RATE)
    return np.fft.irfft(spectrum * (np.abs(low) ** 2 if zero_phase else low), n=n)


@pytest.mark.parametrize("f_carrier", [28.0, 150.0])
def test_envelope_of_constant_amplitude_sine(f_carrier: float) -> None:
    # |A sin| has mean 2A/pi; the envelope's mean is A·mean|sin|·|H|² zero-phase (A·|H| causal)
    # and its ripple is what the low-pass leaves of the harmonics at 2 f_carrier, 4 f_carrier...
    # Far from the ends (transients of e^{-1.5 s / 37 ms}) the output is the steady state.
    A = 3e-4
    t = np.arange(int(4 * RATE)) / RATE
    x = (A * np.sin(2 * np.pi * f_carrier * t))[:, None] + 0.02
    proc = EmgProcessor(EmgSettings())
    d = design_chain(EmgSettings(), RATE)
    _, gain = signal.sosfreqz(d.band_sos, worN=[f_carrier], fs=RATE)
    mid = slice(int(1.5 * RATE), int(2.5 * RATE))  # whole seconds: aligned with the reference
    mean_abs = np.mean(np.abs(np.sin(2 * np.pi * f_carrier * t[: int(RATE)])))  # whole periods
    assert mean_abs == pytest.approx(2 / np.pi, rel=5e-3)
    off = proc.process_offline(x, RATE).values[mid, 0]
    steady = _steady_envelope(A, f_carrier, gain[0], d.lowpass_sos, zero_phase=True)
    assert steady.mean() == pytest.approx(A * mean_abs * abs(gain[0]) ** 2, rel=1e-12)
    np.testing.assert_allclose(off, steady, rtol=1e-9)
    cau = proc.process_causal(x, RATE).values[mid, 0]
    steady = _steady_envelope(A, f_carrier, gain[0], d.lowpass_sos, zero_phase=False)
    np.testing.assert_allclose(cau, steady, rtol=1e-9)


def test_zero_phase_has_no_lag_causal_lags() -> None:
    t = np.arange(int(6 * RATE)) / RATE
    rng = np.random.default_rng(2)
    amp = np.where((t > 2) & (t < 4), 1.0, 0.1)
    x = (rng.normal(size=t.size) * amp)[:, None]
    proc = EmgProcessor(EmgSettings())
    off = proc.process_offline(x, RATE).values[:, 0]
    cau = proc.process_causal(x, RATE).values[:, 0]

    def half_rise(y: np.ndarray) -> float:
        lo, hi = np.median(y[: int(1.5 * RATE)]), np.median(y[int(2.7 * RATE) : int(3.3 * RATE)])
        return t[np.argmax(y > 0.5 * (lo + hi))]

    assert abs(half_rise(off) - 2.0) < 0.02
    assert half_rise(cau) - 2.0 > 0.02


def test_inputs_table_signals_recording_and_array_agree() -> None:
    rng = np.random.default_rng(4)
    x = rng.normal(size=(3000, 2))
    t = np.arange(3000) / RATE
    proc = EmgProcessor(EmgSettings())
    a = proc.process_offline(x, RATE, ("p", "q")).values
    b = proc.process_offline(Table(t, x, ("p", "q"))).values
    c = proc.process_offline(Signals(("p", "q"), x), RATE).values
    d = proc.process_offline(EmgRecording(("p", "q"), x, RATE, t)).values
    for other in (b, c, d):
        np.testing.assert_array_equal(a, other)


def test_mode_dispatch() -> None:
    x = np.random.default_rng(0).normal(size=(3000, 1))
    causal = EmgProcessor(EmgSettings(mode="causal")).process(x, RATE)
    assert causal.mode == "causal"
    np.testing.assert_array_equal(
        causal.values, EmgProcessor(EmgSettings()).process_causal(x, RATE).values
    )
    assert EmgProcessor(EmgSettings()).process(x, RATE).mode == "zero-phase"


def test_floor_zero_and_no_rectify() -> None:
    x = np.random.default_rng(1).normal(size=(4000, 1))
    x[2000:] = 0.0  # the envelope's fall after a burst undershoots zero
    y = EmgProcessor(EmgSettings(floor_zero=False)).process_offline(x, RATE).values
    assert y.min() < 0  # filtfilt undershoot exists...
    z = EmgProcessor(EmgSettings()).process_offline(x, RATE).values
    assert z.min() == 0.0  # ...and is floored by default
    np.testing.assert_array_equal(z, np.maximum(y, 0))
    nr = EmgProcessor(EmgSettings(rectify=False, floor_zero=False, lowpass_hz=None))
    d = design_chain(EmgSettings(), RATE)
    np.testing.assert_allclose(
        nr.process_offline(x, RATE).values,
        signal.sosfiltfilt(d.band_sos, x - x.mean(0), axis=0),
        atol=1e-15,
    )


def test_errors() -> None:
    proc = EmgProcessor(EmgSettings())
    with pytest.raises(DataError, match="too few"):
        proc.process_offline(np.zeros((10, 1)), RATE)
    x = np.zeros((3000, 2))
    x[100, 1] = np.nan
    with pytest.raises(DataError, match="'b'"):
        proc.process_offline(x, RATE, ("a", "b"))
    with pytest.raises(DataError, match="rate"):
        proc.process_offline(np.zeros((3000, 1)))
    with pytest.raises(ConfigError, match="'b'"):
        EmgProcessor(EmgSettings(), {"a": 1.0}).process_offline(np.ones((3000, 2)), RATE, "ab")
    with pytest.raises(ConfigError, match="above_one"):
        EmgProcessor(EmgSettings(), above_one="raise").process_offline(x[:, :1], RATE)  # type: ignore[arg-type]
