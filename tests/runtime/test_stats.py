"""Streaming percentiles against numpy on the same numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nmbc.runtime.stats import DurationStats


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_percentiles_match_numpy_within_bin_width(seed):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.lognormal(np.log(50e-6), 0.5, 20000), rng.uniform(1e-3, 5e-3, 300)])
    s = DurationStats()
    for v in x:
        s.add(float(v))
    for q in (50, 90, 99, 99.9):
        assert s.percentile(q) == pytest.approx(np.percentile(x, q), rel=0.011)
    summ = s.summary()
    assert summ.count == x.size
    assert summ.mean == pytest.approx(x.mean(), rel=1e-12)
    assert summ.max == x.max()


def test_edges():
    s = DurationStats()
    assert math.isnan(s.percentile(50)) and s.summary().count == 0
    for v in (-1.0, 0.0, 1e-9, 1e3, math.nan):
        s.add(v)
    assert s.count == 4
    assert s.percentile(0) == 0.0
    assert s.percentile(100) == 1e3
    assert s.summary().to_dict(1e6, "us")["max_us"] == 1e9


def test_merge_pools_runs_as_one_set():
    """Pooled runs: the same counts, mean, extremes and percentiles as one set fed every value
    (and numpy's percentile of the concatenation, within the bin width)."""
    rng = np.random.default_rng(3)
    runs = [rng.lognormal(math.log(20e-6), 0.6, n) for n in (800, 650, 900)]
    pooled, whole = DurationStats(), DurationStats()
    for values in runs:
        one = DurationStats()
        for v in values:
            one.add(float(v))
            whole.add(float(v))
        pooled.merge(one)
    every = np.concatenate(runs)
    assert pooled.count == whole.count == every.size
    a, b = pooled.summary(), whole.summary()
    assert (a.count, a.p50, a.p99, a.max) == (b.count, b.p50, b.p99, b.max)
    assert a.mean == pytest.approx(b.mean, rel=1e-12)  # sums in another order
    assert pooled.min == every.min() and pooled.max == every.max()
    assert pooled.percentile(99.0) == pytest.approx(np.percentile(every, 99.0), rel=0.011)
    with pytest.raises(ValueError, match="same low"):
        pooled.merge(DurationStats(relative_width=0.02))
