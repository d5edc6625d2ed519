"""The causal stream fed in chunks of any size gives exactly the one-shot causal result."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmbc.emg import EmgProcessor, EmgSettings
from nmbc.emg import _kernels as kern
from nmbc.errors import ConfigError, DataError

RATE = 2000.0
NAMES = ("soleus_r", "gasmed_r", "tib_ant_r")
PEAKS = {"soleus_r": 4e-5, "gasmed_r": 6e-5, "tib_ant_r": 1.2e-4}


def _raw(n: int = 1500, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    burst = 0.3 + np.clip(np.sin(2 * np.pi * 2 * t), 0, None)
    return rng.normal(size=(n, 3)) * 1e-4 * burst[:, None] + np.array([0.01, -0.02, 0.0])


RAW = _raw()
PROC = EmgProcessor(EmgSettings(causal_offset_window_s=0.1), PEAKS, above_one="clip")
ONE_SHOT = PROC.process_causal(RAW, RATE, NAMES)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=400), min_size=1, max_size=60))
def test_any_chunking_is_exact(sizes: list[int]) -> None:
    stream = PROC.stream(NAMES, RATE)
    outs, flags, i = [], [], 0
    k = 0
    while i < RAW.shape[0]:
        n = sizes[k % len(sizes)]
        outs.append(stream.process(RAW[i : i + n]))
        flags.append(stream.last_above)
        i += n
        k += 1
    np.testing.assert_array_equal(np.concatenate(outs), ONE_SHOT.values)
    np.testing.assert_array_equal(np.concatenate(flags), ONE_SHOT.above)
    assert stream.n_samples == RAW.shape[0]
    assert stream.n_above_one == int(ONE_SHOT.above.sum())


def test_sample_by_sample_step_and_process_are_exact() -> None:
    s1 = PROC.stream(NAMES, RATE)
    s2 = PROC.stream(NAMES, RATE)
    a = np.array([s1.step(x).copy() for x in RAW])
    b = np.array([s2.process(x) for x in RAW])
    np.testing.assert_array_equal(a, ONE_SHOT.values)
    np.testing.assert_array_equal(b, ONE_SHOT.values)
    assert ONE_SHOT.above.any()  # clipping was exercised
    assert ONE_SHOT.values.max() == 1.0


def test_kernel_arrays_drive_the_same_stream() -> None:
    # What the runtime does: call the compiled kernel itself on the stream's arrays.
    stream = PROC.stream(NAMES, RATE)
    arrs = stream.kernel_arrays()
    out = np.empty(3)
    above = np.empty(3, dtype=np.uint8)
    got = []
    for x in RAW[:700]:
        kern._chain_sample(
            x,
            arrs["band_sos"],
            arrs["low_sos"],
            arrs["peaks"],
            arrs["iparams"],
            arrs["offset"],
            arrs["offset_sum"],
            arrs["counter"],
            arrs["zi_band"],
            arrs["zi_low"],
            out,
            above,
        )
        got.append(out.copy())
    rest = stream.process(RAW[700:])
    np.testing.assert_array_equal(np.vstack([np.array(got), rest]), ONE_SHOT.values)


def test_reset_restarts_from_rest() -> None:
    stream = PROC.stream(NAMES, RATE)
    stream.process(RAW[:333])
    stream.reset()
    np.testing.assert_array_equal(stream.process(RAW), ONE_SHOT.values)


def test_offset_estimate_frozen_after_window() -> None:
    stream = EmgProcessor(EmgSettings(causal_offset_window_s=0.1)).stream(NAMES, RATE)
    stream.process(RAW[:100])
    np.testing.assert_allclose(stream.offset, RAW[:100].mean(axis=0), rtol=1e-12)
    stream.process(RAW[100:])
    np.testing.assert_allclose(stream.offset, RAW[:200].mean(axis=0), rtol=1e-12)


def test_gain_constant_while_signal_exceeds_mvc() -> None:
    # CEINMS-RT raises its maximum when the EMG exceeds it; nmbc keeps the gain fixed.
    s = EmgSettings()
    rng = np.random.default_rng(5)
    x = rng.normal(size=(8000, 1)) * 1e-4
    x[4000:] *= 5  # far above the MVC level
    env = EmgProcessor(s).process_causal(x, RATE, ("m",)).values
    peak = float(env[:4000].max())
    stream = EmgProcessor(s, {"m": peak}).stream(("m",), RATE)
    y = np.concatenate([stream.process(c) for c in np.array_split(x, 37)])
    np.testing.assert_array_equal(y, env / peak)
    assert y.max() > 3
    assert stream.n_above_one == int((env / peak > 1).sum()) > 0
    assert stream.peaks[0] == peak


def test_stream_errors() -> None:
    with pytest.raises(ConfigError, match="tib_ant_r"):
        EmgProcessor(EmgSettings(), {"soleus_r": 1.0}).stream(("soleus_r", "tib_ant_r"), RATE)
    stream = PROC.stream(NAMES, RATE)
    with pytest.raises(DataError, match="expected"):
        stream.process(np.zeros((4, 2)))
    with pytest.raises(DataError, match="non-finite"):
        stream.process(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="offset"):
        PROC.stream(NAMES, RATE, offset=np.zeros(2))


def test_non_finite_sample_leaves_state_unchanged() -> None:
    a, b = PROC.stream(NAMES, RATE), PROC.stream(NAMES, RATE)
    a.process(RAW[:50])
    b.process(RAW[:50])
    with pytest.raises(DataError, match="non-finite"):
        a.step(np.array([0.0, np.inf, 0.0]))
    assert a.n_samples == 50
    np.testing.assert_array_equal(a.process(RAW[50:]), b.process(RAW[50:]))
    # The kernel's status: -(i + 1) for the first bad sample of a block, state kept up to it.
    arrs = PROC.stream(NAMES, RATE).kernel_arrays()
    x = RAW[:10].copy()
    x[6, 2] = np.nan
    out = np.empty_like(x)
    above = np.empty(x.shape, dtype=np.uint8)
    status = kern._chain_block(
        x,
        arrs["band_sos"],
        arrs["low_sos"],
        arrs["peaks"],
        arrs["iparams"],
        arrs["offset"],
        arrs["offset_sum"],
        arrs["counter"],
        arrs["zi_band"],
        arrs["zi_low"],
        out,
        above,
    )
    assert status == -7 and arrs["counter"][0] == 6
    np.testing.assert_array_equal(out[:6], ONE_SHOT.values[:6])


def test_envelope_stream_passes_through() -> None:
    env = np.abs(RAW) * 10
    stream = EmgProcessor(EmgSettings(input="envelope")).stream(NAMES, 100.0)
    np.testing.assert_array_equal(stream.process(env), env)
    stream = EmgProcessor(EmgSettings(input="envelope"), PEAKS).stream(NAMES, 100.0)
    np.testing.assert_array_equal(stream.process(env), env / np.array(list(PEAKS.values())))


def test_chain_options_by_name() -> None:
    # Callers name the switches; a misspelt one is refused, naming it and the valid names.
    with pytest.raises(KeyError, match=r"'clipping'.*clip"):
        kern.chain_options(clipping=1)
    # Normalise and clip only (an envelope passing through): peaks divide, values cap at one.
    ip = kern.chain_options(normalise=1, clip=1)
    x = np.array([2.0, 0.5, 1.0])
    peaks = np.array([1.0, 1.0, 0.5])
    out, above = np.empty(3), np.empty(3, dtype=np.uint8)
    sos = np.zeros((1, 6))
    n = kern._chain_sample(
        x, sos, sos, peaks, ip, np.zeros(3), np.zeros(3), np.zeros(2, dtype=np.int64),
        np.zeros((1, 2, 3)), np.zeros((1, 2, 3)), out, above,
    )  # fmt: skip
    np.testing.assert_array_equal(out, [1.0, 0.5, 1.0])
    np.testing.assert_array_equal(above, [1, 0, 1])
    assert n == 2
