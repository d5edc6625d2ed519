"""The muscle kernels' per-muscle blocks, read and written by name (nmbc.muscle._layout).

The names are the only way other modules reach a row; these tests check that the names land
on the rows the kernels read, against independent references (the analytic activation, the
parameters a user gave), and that a wrong name is an error naming the choices.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from nmbc.errors import ConfigError
from nmbc.muscle import mtu
from nmbc.muscle.activation import activation_trajectory, exponential_activation
from nmbc.muscle.mtu import MuscleTendonOptions, MuscleTendonParams


def _params(n: int = 3) -> MuscleTendonParams:
    rng = np.random.default_rng(3)
    cols = {name: rng.uniform(0.1, 0.9, n) for name in mtu.PARAMETER_NAMES}
    cols["max_isometric_force"] = rng.uniform(500.0, 3000.0, n)
    cols["shape_factor"] = -rng.uniform(0.5, 2.5, n)
    cols["c1"], cols["c2"] = -rng.uniform(0.1, 0.6, n), -rng.uniform(0.1, 0.6, n)
    cols["delay"] = rng.uniform(0.0, 0.05, n)
    return MuscleTendonParams.from_columns([f"m{i}" for i in range(n)], **cols)


def test_each_parameter_name_reaches_its_own_row_and_back():
    p = _params()
    P = p.packed()
    assert P.shape == (len(mtu.PARAMETER_NAMES), p.n_units)
    for name in mtu.PARAMETER_NAMES:
        np.testing.assert_array_equal(mtu.parameter_row(P, name), getattr(p, name))
    back = MuscleTendonParams.from_packed(p.names, P)
    for name in mtu.PARAMETER_NAMES:
        np.testing.assert_array_equal(getattr(back, name), getattr(p, name))
    # A view: writing by name changes the matrix the kernels get.
    mtu.parameter_row(P, "strength")[1] = 1.25
    assert MuscleTendonParams.from_packed(p.names, P).strength[1] == 1.25


def test_the_activation_kernel_reads_shape_factor_and_delay_by_name():
    """The compiled activation against the analytic exponential of the delayed excitation:
    a swapped row (shape factor vs. C1, delay vs. anything) would fail."""
    p = _params(2)
    t = np.arange(200) * 0.01
    e = 0.5 + 0.4 * np.sin(2 * math.pi * t)[:, None] * np.ones(2)
    got = activation_trajectory(t, e, p.shape_factor, p.c1, p.c2, p.delay, recursive=False)
    for m in range(2):
        delayed = np.interp(t - p.delay[m], t, e[:, m])  # holds the first sample before t0
        expect = np.expm1(p.shape_factor[m] * delayed) / np.expm1(p.shape_factor[m])
        np.testing.assert_allclose(got[:, m], expect, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        exponential_activation(e, p.shape_factor),
        np.expm1(p.shape_factor * e) / np.expm1(p.shape_factor),
        rtol=0,
        atol=1e-15,
    )
    assert mtu.activation_parameters(p.packed(), 1) == (
        p.shape_factor[1], p.c1[1], p.c2[1], p.delay[1],
    )  # fmt: skip


def test_options_and_settings_by_name():
    o = MuscleTendonOptions(
        tendon="elastic", activation="recursive", max_contraction_velocity=7.5, tolerance=1e-9,
        bracket=(0.2, 1.9), optimal_fiber_length_shift=0.1,
    )  # fmt: skip
    opts, sets = o.packed(stiffness=False)
    assert mtu.option(opts, "tendon") == 1 and mtu.option(opts, "activation") == 1
    assert mtu.option(opts, "ceinms") == 0 and mtu.option(opts, "stiffness") == 0
    assert mtu.setting(sets, "max_contraction_velocity") == 7.5
    assert mtu.setting(sets, "tolerance") == 1e-9
    assert (mtu.setting(sets, "bracket_low"), mtu.setting(sets, "bracket_high")) == (0.2, 1.9)
    assert mtu.setting(sets, "fiber_length_shift") == 0.1
    assert mtu.setting(sets, "max_contraction_velocity", 9.0) == 9.0
    assert mtu.setting(sets, "max_contraction_velocity") == 9.0
    assert opts.dtype == np.int64 and sets.dtype == np.float64


def test_stream_sizes_match_the_stepper_buffers():
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.virtual.person import generic_subject

    stepper = EmgDrivenModel(generic_subject()).stepper()
    sizes = mtu.stream_sizes()
    n = len(stepper.model.params.names)
    assert stepper._S.shape == (sizes["state_rows"], n)
    assert stepper._out.shape == (sizes["out_rows"], n)
    assert stepper._ring.shape == (sizes["ring"],)
    assert stepper._tr_l.shape == (n, sizes["trace"])
    assert sizes["trace"] == 15  # CEINMS-RT differentiates its last 15 fibre lengths


@pytest.mark.parametrize(
    ("call", "what"),
    [
        (lambda: mtu.parameter_row(np.zeros((11, 1)), "lopt"), "muscle parameter 'lopt'"),
        (lambda: mtu.setting(np.zeros(5), "vmax"), "model setting 'vmax'"),
        (lambda: mtu.option(np.zeros(5, dtype=np.int64), "elastic"), "model option 'elastic'"),
        (lambda: mtu.output_row(np.zeros((9, 1)), "torque"), "muscle output 'torque'"),
    ],
)
def test_a_wrong_name_is_an_error_that_lists_the_names(call, what):
    with pytest.raises(ConfigError, match=what) as err:
        call()
    assert "have " in str(err.value)
