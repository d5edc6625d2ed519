"""Tendon compliance (``tendon_strain_at_fmax``): analytic equilibria and the default unchanged."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from nmbc.muscle import (
    CurveSet,
    MuscleTendonOptions,
    MuscleTendonParams,
    MuscleTendonUnits,
    tendon_force,
)
from nmbc.muscle import _kernels as kern

SOLEUS = {
    "max_isometric_force": [3549.0],
    "optimal_fiber_length": [0.05],
    "tendon_slack_length": [0.25],
    "pennation_angle": [math.radians(25)],
    "damping": [0.1],
    "strength": [0.8],
}


def units(**params) -> MuscleTendonUnits:
    p = MuscleTendonParams.from_columns(["soleus_r"], **{**SOLEUS, **params})
    return MuscleTendonUnits(p, MuscleTendonOptions(tendon="elastic", tolerance=1e-12))


def one_frame(u: MuscleTendonUnits, lmt: float, a: float):
    return u.simulate(np.array([0.0]), np.array([[lmt]]), np.array([[a]]))


def test_reference_strain_is_where_the_published_curve_reaches_fmax() -> None:
    eps = brentq(lambda e: tendon_force(e) - 1.0, 0.013, 0.1, xtol=1e-15)
    assert pytest.approx(eps, abs=1e-12) == kern.TENDON_STRAIN_AT_FMAX
    assert pytest.approx(0.0330, abs=1e-4) == kern.TENDON_STRAIN_AT_FMAX


@pytest.mark.parametrize("strain_at_fmax", [0.02, 0.05, 0.08])
@pytest.mark.parametrize(("l_star", "a"), [(0.05, 1.0), (0.045, 0.4), (0.058, 0.7)])
def test_compliant_isometric_equilibrium_from_a_known_fibre_length(
    strain_at_fmax: float, l_star: float, a: float
) -> None:
    """Pick the fibre length and its force; the strain that balances it on a tendon that reaches
    F_max at ``strain_at_fmax`` solves F̄_t(ε · 3.30 % / strain_at_fmax) = fibre force (scipy);
    the model must return that fibre length and that strain from the MTU length it implies."""
    lopt, lts = 0.05, 0.25
    h = lopt * math.sin(math.radians(25))
    curves = CurveSet.build()
    cos_a = math.sqrt(1 - (h / l_star) ** 2)
    f_fibre = (curves.active(l_star / lopt) * a + curves.passive(l_star / lopt)) * cos_a
    k = kern.TENDON_STRAIN_AT_FMAX / strain_at_fmax
    eps = brentq(lambda e: tendon_force(e * k) - f_fibre, 1e-12, 0.5, xtol=1e-15)
    lmt = lts * (1 + eps) + l_star * cos_a
    out = one_frame(units(tendon_strain_at_fmax=[strain_at_fmax]), lmt, a)
    assert out.status[0, 0] == 0
    assert out.fiber_length[0, 0] == pytest.approx(l_star, abs=1e-10)
    assert out.force[0, 0] == pytest.approx(3549.0 * 0.8 * f_fibre, rel=1e-9)
    assert out.tendon_strain[0, 0] == pytest.approx(eps, abs=1e-8)


def test_strain_at_fmax_is_the_strain_at_fmax() -> None:
    """Isometric, full activation at the fibre length where the fibre force (along the tendon)
    is exactly F_max·strength·cos α·f_l: at the published ε0 the tendon strain is
    F̄_t⁻¹(that force); doubling ε0 doubles the strain for the same force."""
    l_star, a = 0.05, 1.0
    h = 0.05 * math.sin(math.radians(25))
    cos_a = math.sqrt(1 - (h / l_star) ** 2)
    f = CurveSet.build().active(1.0) * cos_a
    strains = []
    for e0 in (kern.TENDON_STRAIN_AT_FMAX, 2 * kern.TENDON_STRAIN_AT_FMAX):
        k = kern.TENDON_STRAIN_AT_FMAX / e0
        eps = brentq(lambda e, k=k: tendon_force(e * k) - f, 1e-12, 0.5, xtol=1e-15)
        out = one_frame(units(tendon_strain_at_fmax=[e0]), 0.25 * (1 + eps) + l_star * cos_a, a)
        strains.append(out.tendon_strain[0, 0])
    assert strains[1] == pytest.approx(2 * strains[0], rel=1e-7)


def test_default_is_bit_identical_to_the_published_tendon() -> None:
    time = np.arange(200) * 0.01
    lmt = (0.30 + 0.01 * np.sin(2 * np.pi * time))[:, None]
    act = (0.4 + 0.3 * np.sin(2 * np.pi * time + 1))[:, None]
    default = units().simulate(time, lmt, act)
    explicit = units(tendon_strain_at_fmax=[kern.TENDON_STRAIN_AT_FMAX]).simulate(time, lmt, act)
    np.testing.assert_array_equal(default.force, explicit.force)
    compliant = units(tendon_strain_at_fmax=[0.06]).simulate(time, lmt, act)
    assert np.abs(compliant.force - default.force).max() > 50  # it does change the unit


def test_compliant_mtu_stiffness_is_the_derivative_of_static_force() -> None:
    p = MuscleTendonParams.from_columns(["soleus_r"], **SOLEUS, tendon_strain_at_fmax=[0.06])
    u = MuscleTendonUnits(p, MuscleTendonOptions(tendon="elastic", tolerance=1e-12))
    for lmt, a in [(0.300, 0.6), (0.296, 0.2), (0.305, 1.0)]:
        out = one_frame(u, lmt, a)
        d = 1e-7
        fp = one_frame(u, lmt + d, a).force[0, 0]
        fm = one_frame(u, lmt - d, a).force[0, 0]
        assert out.stiffness[0, 0] == pytest.approx((fp - fm) / (2 * d), rel=2e-5)


def test_non_positive_strain_is_refused() -> None:
    from nmbc.errors import ConfigError

    with pytest.raises(ConfigError, match=r"soleus_r.*tendon_strain_at_fmax"):
        units(tendon_strain_at_fmax=[0.0]).params.validate()
