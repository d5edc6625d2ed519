"""Force curves: the paper's points reproduced, smoothness, shape, the tendon join."""

from __future__ import annotations

import numpy as np
import pytest

from nmbc.errors import ConfigError
from nmbc.muscle import (
    ACTIVE_FORCE_LENGTH,
    CEINMS_TENDON_POINTS,
    FORCE_VELOCITY,
    PASSIVE_FORCE_LENGTH,
    CurveSet,
    fmm_spline,
    pchip_spline,
    tendon_force,
    tendon_stiffness,
)

POINTS = {
    "active": ACTIVE_FORCE_LENGTH,
    "passive": PASSIVE_FORCE_LENGTH,
    "velocity": FORCE_VELOCITY,
}


@pytest.mark.parametrize("kind", ["pchip", "fmm"])
@pytest.mark.parametrize("name", list(POINTS))
def test_curves_pass_through_the_papers_points(kind: str, name: str) -> None:
    curve = getattr(CurveSet.build(kind), name)
    x, y = (np.asarray(p, float) for p in POINTS[name])
    np.testing.assert_allclose(curve(x), y, atol=1e-12)
    np.testing.assert_allclose(curve.y, y, atol=1e-12)


@pytest.mark.parametrize("kind", ["pchip", "fmm"])
@pytest.mark.parametrize("name", list(POINTS))
def test_curves_are_c1_at_every_break(kind: str, name: str) -> None:
    """Value and slope continuous at the points (C¹), so Brent and the stiffness see no jumps."""
    curve = getattr(CurveSet.build(kind), name)
    x = curve.x[1:-1]
    h = 1e-9
    np.testing.assert_allclose(curve(x - h), curve(x + h), atol=1e-7)
    np.testing.assert_allclose(curve.derivative(x - h), curve.derivative(x + h), atol=1e-5)


def test_fmm_is_c2() -> None:
    curve = CurveSet.build("fmm").passive
    c = curve.coefficients
    h = np.diff(curve.x)
    second_left = 2 * c[:-1, 2] + 6 * c[:-1, 3] * h[:-1]
    np.testing.assert_allclose(second_left, 2 * c[1:, 2], rtol=1e-8, atol=1e-6)


def test_pchip_has_no_overshoot_where_fmm_does() -> None:
    """nmbc's default never leaves the data range; the CEINMS spline does (docs/model.md)."""
    lx = np.linspace(0.0, 2.2, 200_001)
    vx = np.linspace(-1.0, 1.0, 200_001)
    p = CurveSet.build("pchip")
    assert p.active(lx).min() >= 0 and p.active(lx).max() <= max(ACTIVE_FORCE_LENGTH[1])
    assert p.passive(lx).min() >= 0 and p.passive.derivative(lx).min() >= 0
    assert p.velocity(vx).max() <= 1.75 and p.velocity.derivative(vx).min() >= 0
    f = CurveSet.build("fmm")
    assert f.passive(lx).min() < 0  # a small negative passive force...
    assert f.passive.derivative(np.linspace(0.99, 1.05, 6001)).min() < 0  # ...and stiffness
    assert f.velocity(vx).max() > 1.78


def test_tendon_toe_is_the_appendix_exponential() -> None:
    e = np.linspace(1e-6, 0.0127, 200)
    # expm1, not exp − 1: at ε = 1e-6 the subtraction alone loses 4 digits (≈1e-12 relative, the
    # size of the tolerance), which would test the reference's rounding, not the curve.
    np.testing.assert_allclose(tendon_force(e), 0.06142 * np.expm1(124.929 * e), rtol=1e-12)
    assert tendon_force(0.0) == 0.0 and tendon_force(-0.01) == 0.0


def test_tendon_is_c1_at_the_join_and_near_the_published_line() -> None:
    j = 0.0127
    h = 1e-10
    # Across ±h a C1 curve rises by 2h·k (k the slope at the join, from the toe's formula); the
    # rest is h²·curvature ≈ 5e-17, so a jump of even 1e-12 at the join would show.
    k = 0.06142 * 124.929 * np.exp(124.929 * j)
    assert tendon_force(j + h) - tendon_force(j - h) == pytest.approx(2 * h * k, abs=1e-13)
    assert tendon_stiffness(j + h) == pytest.approx(tendon_stiffness(j - h), rel=1e-7)
    e = np.linspace(j, 0.10, 500)
    assert np.abs(tendon_force(e) - (37.5 * e - 0.2375)).max() < 6e-5
    # The slope is the derivative of the force (checked numerically).
    es = np.linspace(0.001, 0.05, 50)
    num = (tendon_force(es + 1e-8) - tendon_force(es - 1e-8)) / 2e-8
    np.testing.assert_allclose(tendon_stiffness(es), num, rtol=1e-5)


def test_ceinms_tendon_spline_through_its_points() -> None:
    c = CurveSet.build("fmm", "ceinms")
    x, y = (np.asarray(p, float) for p in CEINMS_TENDON_POINTS)
    np.testing.assert_allclose(c.tendon_force(x), y, atol=1e-9)
    # CEINMS-RT's toe points are close to, not on, the appendix's exponential: within 0.003 F_max
    # (its 0.0123 point is 0.227, the exponential gives 0.2241).
    e = np.linspace(0, 0.0123, 100)
    assert 2e-3 < np.abs(c.tendon_force(e) - tendon_force(e)).max() < 3e-3


@pytest.mark.parametrize("maker", [pchip_spline, fmm_spline])
def test_bad_points_are_rejected(maker) -> None:
    with pytest.raises(ConfigError, match="strictly increasing"):
        maker([0, 1, 1, 2], [0, 1, 2, 3])
    with pytest.raises(ConfigError, match="at least 4"):
        maker([0, 1, 2], [0, 1, 2])
    with pytest.raises(ConfigError, match="finite"):
        maker([0, 1, 2, np.nan], [0, 1, 2, 3])


def test_unknown_interpolation() -> None:
    with pytest.raises(ConfigError, match="pchip or fmm"):
        CurveSet.build("cubic")  # type: ignore[arg-type]


def _random_points(rng: np.random.Generator, n: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    x = np.cumsum(rng.uniform(1e-3, 1.0, n)) - 0.3
    if kind == "monotone":
        return x, np.cumsum(rng.uniform(0.0, 1.0, n))
    if kind == "flat":  # repeated values: zero slopes, sign changes
        return x, rng.integers(0, 3, n).astype(float)
    return x, rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3)


POINT_SETS = [*POINTS.values(), CEINMS_TENDON_POINTS]


@pytest.mark.parametrize("points", POINT_SETS, ids=[*POINTS, "ceinms_tendon"])
def test_pchip_coefficients_are_scipys_to_the_bit(points) -> None:
    """nmbc computes PCHIP itself (scipy.interpolate's import costs 0.7 s at start-up): the
    reference is scipy's PchipInterpolator, on the shipped curves and on random data."""
    from scipy.interpolate import PchipInterpolator

    rng = np.random.default_rng(19)
    sets = [points] + [_random_points(rng, int(rng.integers(4, 40)), k)
                       for k in ("monotone", "flat", "any") for _ in range(30)]  # fmt: skip
    for x, y in sets:
        want = PchipInterpolator(np.asarray(x, float), np.asarray(y, float)).c[::-1].T
        got = pchip_spline(x, y).coefficients
        assert np.array_equal(got, want), (x, y)


@pytest.mark.parametrize("points", POINT_SETS, ids=[*POINTS, "ceinms_tendon"])
def test_fmm_solve_is_scipys_solve_banded_to_the_bit(points) -> None:
    """The FMM spline's tridiagonal solve (LAPACK's gtsv, step for step) against
    ``scipy.linalg.solve_banded``, on the shipped curves' systems and on random ones that need
    row interchanges (sub-diagonal larger than the diagonal)."""
    from scipy.linalg import solve_banded

    from nmbc.muscle.curves import _solve_tridiagonal

    rng = np.random.default_rng(18)
    x = np.asarray(points[0], float)
    h = np.diff(x)
    n = x.size
    d = np.r_[-h[0], 2.0 * (h[:-1] + h[1:]), -h[-1]]
    systems = [(np.r_[h[:-1], h[-1]], d, np.r_[h[0], h[1:]], rng.normal(size=n))]
    for _ in range(200):
        m = int(rng.integers(2, 30))
        dl, dd, du, b = (rng.normal(size=k) for k in (m - 1, m, m - 1, m))
        systems.append((dl, dd * 10.0 ** rng.uniform(-2, 1), du, b))
    swaps = 0
    for dl, dd, du, b in systems:
        ab = np.zeros((3, dd.size))
        ab[0, 1:], ab[1], ab[2, :-1] = du, dd, dl
        want = solve_banded((1, 1), ab, b)
        got = _solve_tridiagonal(dl, dd, du, b, "test")
        assert np.array_equal(got, want)
        swaps += bool(np.any(np.abs(dl) > np.abs(dd[:-1])))
    assert swaps > 50  # the pivoting branch is exercised


def test_fmm_spline_is_unchanged_with_scipys_solve(monkeypatch) -> None:
    """The whole FMM spline equals the one built with scipy's banded solver."""
    from scipy.linalg import solve_banded

    from nmbc.muscle import curves

    def scipy_solve(dl, d, du, b, what):
        ab = np.zeros((3, d.size))
        ab[0, 1:], ab[1], ab[2, :-1] = du, d, dl
        return solve_banded((1, 1), ab, b)

    ours = [fmm_spline(*p).coefficients for p in POINT_SETS]
    monkeypatch.setattr(curves, "_solve_tridiagonal", scipy_solve)
    for got, p in zip(ours, POINT_SETS, strict=True):
        assert np.array_equal(got, fmm_spline(*p).coefficients)
