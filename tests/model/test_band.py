"""The confidence band (``nmbc.model.band``) against known distributions.

References: a band built from residuals drawn from a known distribution covers fresh draws of
that distribution at its nominal level (binomial tolerance); heteroscedastic residuals get
per-bin widths that match the true quantiles of each bin (scipy's normal quantiles); the
parameter spread alone is the members' normal interval."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from nmbc.errors import ConfigError
from nmbc.model.band import band_scores, ensemble_band, fit_residual

LEVEL = 0.9


def test_model_error_from_residuals_covers_fresh_draws_at_its_level() -> None:
    rng = np.random.default_rng(1)
    n = 20_000
    pred = rng.uniform(-80, 10, n)
    # Heteroscedastic, skewed error: larger where the torque is large (push-off).
    scale = 1.0 + 0.08 * np.abs(pred)
    res = fit_residual(pred, scale * rng.standard_normal(n) + 0.5)
    assert len(res.quantiles) == 5 and res.source == "out-of-bag"
    # Fresh frames from the same process: one member (no parameter spread).
    pred2 = rng.uniform(-80, 10, n)
    truth = pred2 + 0.5 + (1.0 + 0.08 * np.abs(pred2)) * rng.standard_normal(n)
    band = ensemble_band(pred2[None, :, None], np.arange(n) * 0.01, ["q"], {"q": res}, LEVEL)
    cov = band_scores(band, {"q": truth})["q"]["coverage"]
    assert abs(cov - LEVEL) < 0.02  # binomial SD 0.002; the bins' own spread adds a little
    # Per bin, the band's half-width follows that bin's own scale (not a pooled one).
    lo, hi = band.lower[:, 0] - pred2, band.upper[:, 0] - pred2
    low_bin = pred2 > res.edges[-1]  # torques near 0: scale ≈ 1–1.8
    high_bin = pred2 < res.edges[0]  # push-off: scale ≈ 6–7.4
    assert np.median(hi[high_bin] - lo[high_bin]) > 3 * np.median(hi[low_bin] - lo[low_bin])
    z = norm.ppf(0.95)
    s_low = np.mean(1.0 + 0.08 * np.abs(pred2[low_bin]))
    assert np.median(hi[low_bin] - lo[low_bin]) == pytest.approx(2 * z * s_low, rel=0.15)


def test_parameter_spread_alone_is_the_members_normal_interval() -> None:
    rng = np.random.default_rng(2)
    members = rng.normal(-30.0, 4.0, size=(8, 50, 2))
    band = ensemble_band(members, np.arange(50) * 0.01, ["a", "b"], None, LEVEL)
    mean, sd = members.mean(axis=0), members.std(axis=0, ddof=1)
    z = norm.ppf(0.95)
    np.testing.assert_allclose(band.mean, mean)
    np.testing.assert_allclose(band.upper - band.lower, 2 * z * sd)
    assert band.components == {"a": ["members (8)"], "b": ["members (8)"]}


def test_both_parts_add_in_quadrature() -> None:
    # A residual distribution that is symmetric, ±3 N·m at the 5 %/95 % levels, median 0.
    res = fit_residual(np.zeros(2000), norm.ppf(np.linspace(0.0005, 0.9995, 2000)) * 3 / z90())
    members = np.stack([np.full((4, 1), -10.0 - 4 / z90()), np.full((4, 1), -10.0 + 4 / z90())])
    band = ensemble_band(members, np.arange(4) * 0.01, ["d"], {"d": res}, LEVEL)
    # Two members ±4/z → SD 4·√2/z → parameter half-width 4√2 ≈ 5.657; with 3: √(32 + 9).
    np.testing.assert_allclose(band.upper[:, 0] + 10.0, np.sqrt(32 + 9), rtol=2e-3)
    np.testing.assert_allclose(band.lower[:, 0] + 10.0, -np.sqrt(32 + 9), rtol=2e-3)


def z90() -> float:
    return float(norm.ppf(0.95))


def test_coverage_and_width_count_frames() -> None:
    members = np.zeros((1, 6, 1))
    res = fit_residual(np.zeros(400), np.linspace(-1, 1, 400))
    band = ensemble_band(members, np.arange(6) * 0.01, ["d"], {"d": res}, LEVEL)
    ref = np.array([0.0, 0.5, -0.5, 2.0, np.nan, -3.0])  # 3 inside of 5 finite
    sc = band_scores(band, {"d": ref})["d"]
    assert sc["coverage"] == pytest.approx(3 / 5) and sc["band_frames"] == 5
    assert sc["band_width_nm"] == pytest.approx(1.8, rel=0.01)  # 5 % to 95 % of U(-1, 1)


def test_levels_outside_the_stored_quantiles_are_refused() -> None:
    res = fit_residual(np.zeros(100), np.linspace(-1, 1, 100))
    members = np.zeros((1, 3, 1))
    with pytest.raises(ConfigError, match=r"99.9 % band needs residual quantiles"):
        ensemble_band(members, np.arange(3.0), ["d"], {"d": res}, 0.999)
    with pytest.raises(ConfigError, match=r"--level must be"):
        ensemble_band(members, np.arange(3.0), ["d"], {"d": res}, 1.5)
    with pytest.raises(ConfigError, match="needs training residuals"):
        fit_residual(np.zeros(3), np.full(3, np.nan))
