"""The compiled input checks agree exactly with their slow twin (tests/reference)."""

from __future__ import annotations

import numpy as np
import pytest

from nmbc.runtime import _kernels as K  # noqa: N812
from reference.runtime_reference import StreamChecker, excitation_status


def _signal(kind: str, seed: int, n: int = 600, k: int = 4):
    rng = np.random.default_rng(seed)
    period = 0.001 if kind == "emg" else 0.01
    t = 5000.0 + np.arange(n) * period
    if kind == "angles":
        x = 0.5 * np.sin(np.arange(n)[:, None] * 0.05 + np.arange(k))
    else:
        x = rng.normal(0, 0.2, (n, k))
    # Anomalies: gaps, a repeated time stamp, NaN/inf, out-of-range, rails, flat lines.
    keep = np.ones(n, dtype=bool)
    keep[rng.choice(n, 8, replace=False)] = False
    t[rng.integers(10, n - 10)] = t[rng.integers(10, n - 10)]
    x[rng.integers(0, n), rng.integers(0, k)] = np.nan
    x[rng.integers(0, n), rng.integers(0, k)] = np.inf
    a = int(rng.integers(0, n - 100))
    x[a : a + 60, 0] = 3.0  # at full scale (and out of range for angles)
    b = int(rng.integers(0, n - 300))
    x[b : b + 280, 1] = 0.125  # flat
    return t[keep], x[keep], period


@pytest.mark.parametrize("kind", ["emg", "angles", "other"])
@pytest.mark.parametrize("seed", range(6))
def test_check_chunk_matches_reference(kind, seed):
    t, x, period = _signal(kind, seed)
    n, k = x.shape
    low, high = np.full(k, -1.0), np.full(k, 1.0)
    fs, sat_s, flat_s, tol, gap = 3.0, 0.02, 0.25, 0.0, 0.5
    ref = StreamChecker(kind, period, gap, low, high, fs, sat_s, flat_s, tol)
    kk = {"emg": K.StreamKind.EMG, "angles": K.StreamKind.ANGLES, "other": K.StreamKind.OTHER}
    settings = np.zeros(1, K.CHECK_SETTINGS)
    settings[0] = (kk[kind], period, gap, fs, sat_s, flat_s, tol)
    state = np.zeros(1, K.CHECK_STATE)
    state["last_time"] = np.nan
    channels = np.zeros(k, K.CHANNEL)
    channels["low"], channels["high"], channels["sat_start"] = low, high, np.nan
    rng = np.random.default_rng(100 + seed)
    i = 0
    n_checked = 0
    seen = 0
    while i < n:
        m = int(rng.integers(1, 9))  # chunks of any size
        xs, ts = x[i : i + m], t[i : i + m]
        flags = np.zeros(len(ts), dtype=np.int64)
        rows = np.zeros(len(ts), K.ROW_CHECK)
        status = np.zeros((len(ts), k), dtype=np.int64)
        K._check_chunk(np.ascontiguousarray(xs), ts, settings, state, channels, flags, rows, status)
        for j in range(len(ts)):
            f, missing, bad, st = ref.sample(float(ts[j]), [float(v) for v in xs[j]])
            assert flags[j] == f, (i + j, flags[j], f)
            assert rows["missing"][j] == missing
            assert rows["bad"][j] == bad
            assert list(status[j]) == st
            seen |= f
            n_checked += 1
        i += m
    assert n_checked == n
    # The anomalies were all seen at least once.
    check = K.RowCheck
    expected = check.TIMESTAMPS | check.DROPPED | check.NONFINITE
    expected |= {"emg": check.SATURATED | check.FLAT, "angles": check.ANGLE, "other": 0}[kind]
    assert seen & expected == expected


@pytest.mark.parametrize("seed", range(4))
def test_check_excitations_matches_reference(seed):
    rng = np.random.default_rng(seed)
    n, k = 400, 3
    t = 10.0 + np.arange(n) * 0.002
    x = rng.uniform(0, 1.2, (n, k))
    x[100:140, 1] = 2.5
    x[300:305, 2] = 2.5
    ref = excitation_status(x.tolist(), t.tolist(), 2.0, 0.02)
    start = np.full(k, np.nan)
    got = []
    for i in range(0, n, 7):
        xs = np.ascontiguousarray(x[i : i + 7])
        st = np.zeros(xs.shape, dtype=np.int64)
        K._check_excitations(xs, t[i : i + 7], 2.0, 0.02, start, st)
        got.extend(st.tolist())
    assert got == ref
    assert any(v for row in ref for v in row)  # the long run saturates, the short one not
    assert not any(row[2] for row in ref)


@pytest.mark.parametrize("size", [1, 4, 9, 52, 100])
def test_crc32_rows_is_zlib_crc32(size):
    """The recording reader's checksum kernel against zlib, on random and edge rows."""
    import zlib

    rng = np.random.default_rng(size)
    rows = rng.integers(0, 256, (300, size), dtype=np.uint8)
    rows[0] = 0
    rows[1] = 255
    rows.setflags(write=False)  # as the reader passes them (np.frombuffer of the file's bytes)
    for n_bytes in sorted({0, 1, max(size - 5, 0), size - 1 if size > 1 else 0, size}):
        out = np.zeros(rows.shape[0], dtype=np.uint32)
        K._crc32_rows(rows, n_bytes, K.CRC_TABLES, out)
        want = [zlib.crc32(r[:n_bytes].tobytes()) for r in rows]
        np.testing.assert_array_equal(out, want)
