"""CEINMS-RT's fibre velocity from a table of weights computed once per trial (issue 19).

The weights of the spline through the last 15 fibre lengths depend on the frame times only,
so ``_trace_table`` computes them once for every muscle (and every calibration evaluation)
instead of once per muscle and frame. These tests hold the table path to the per-frame one
(``_trace_slope``, the implementation before the table: bit for bit) and to the dense FMM
spline of the slow twins.
"""

from __future__ import annotations

import numpy as np
import pytest

from nmbc.muscle import _kernels as kern
from nmbc.muscle.mtu import MuscleTendonOptions
from reference import muscle_reference as ref

RNG = np.random.default_rng(19)


def _times(n: int) -> np.ndarray:
    return 0.3 + np.cumsum(RNG.uniform(0.008, 0.012, n))


def test_table_rows_are_the_per_frame_weights_of_each_trial() -> None:
    """Row i applied to any lengths == ``_trace_slope`` on that trial's last ≤ 15 times (bit
    for bit), == the dense FMM spline's end slope; each trial of ``offsets`` starts afresh."""
    time = np.concatenate([_times(23), _times(9)])  # two trials, the second restarts in time
    offsets = np.array([0, 23, 32], dtype=np.int64)
    tab = kern.trace_table(time, offsets)
    assert tab.shape == (32, kern.TRACE_SIZE) and tab.flags.c_contiguous
    scratch = np.empty((5, kern.TRACE_SIZE))
    for t in range(2):
        s, e = offsets[t], offsets[t + 1]
        for i in range(s, e):
            n = min(i - s + 1, kern.TRACE_SIZE)
            tt = np.ascontiguousarray(time[i - n + 1 : i + 1])
            ll = 0.05 + 0.01 * np.sin(7 * tt) + 1e-4 * RNG.standard_normal(n)
            v = 0.0
            for k in range(n - 1):
                v += tab[i, k] * (ll[k] - ll[n - 1])
            assert v == kern._trace_slope(tt, ll, np.int64(n), scratch)
            assert np.all(tab[i, n:] == 0.0)
            if n >= 2:
                assert v == pytest.approx(ref.last_slope_fmm(tt, ll), rel=1e-8, abs=1e-10)


def _trajectory(time, lmt, act, tendon: str, table: bool):
    opts_obj = MuscleTendonOptions.ceinms_rt(tendon=tendon)
    opts, sets = opts_obj.packed(stiffness=False)
    bx, cf, sz = opts_obj.curves().packed()
    prm = np.zeros(kern.N_PARAMS)
    prm[kern.P_FMAX], prm[kern.P_LOPT], prm[kern.P_LTS] = 3500.0, 0.05, 0.25
    prm[kern.P_PENN], prm[kern.P_DAMP], prm[kern.P_STRENGTH] = 0.4, 0.1, 1.0
    n = time.size
    outs = [np.empty(n) for _ in range(6)]
    st = np.zeros(n, dtype=np.int64)
    wtab = kern.trace_table(time) if table else kern.no_trace_table()
    kern._muscle_trajectory(time, lmt, act, prm, opts, sets, bx, cf, sz, wtab, np.int64(0),
                            *outs, st)  # fmt: skip
    return outs, st


@pytest.mark.parametrize("tendon", ["stiff", "elastic"])
def test_ceinms_trajectory_with_the_table_equals_the_per_frame_path(tendon: str) -> None:
    """Forces, lengths and velocities identical with and without the table, including after an
    invalid frame (which leaves the trace: the trajectory then computes the weights itself)."""
    n = 300
    time = _times(n)
    lmt = 0.30 + 0.012 * np.sin(2 * np.pi * time / 1.1)
    act = np.clip(0.3 + 0.25 * np.sin(2 * np.pi * time / 1.1 + 1.0), 0.01, 1.0)
    act[150] = np.nan  # an invalid frame
    with_tab, st1 = _trajectory(time, lmt, act, tendon, table=True)
    without, st2 = _trajectory(time, lmt, act, tendon, table=False)
    np.testing.assert_array_equal(st1, st2)
    assert st1[150] == kern.ST_INVALID and np.count_nonzero(st1) == 1
    for a, b in zip(with_tab, without, strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.all(np.abs(with_tab[2][1:150]) > 0)  # the velocity is exercised
