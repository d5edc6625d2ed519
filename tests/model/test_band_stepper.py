"""The band frame by frame (issue 20, part 4).

References: the offline band of the same frames (``nmbc.model.band.estimate_band``, which
estimates every member over the whole trial and bins with numpy), and the rule's closed form on
hand-made bands."""

from __future__ import annotations

import numpy as np
import pytest

from model.walking import _member, generic_ensemble, leg_walking
from nmbc.control.band_rule import BandRule, band_scale
from nmbc.errors import ConfigError
from nmbc.io.trial import Signals, Trial
from nmbc.model.band import estimate_band, fit_residual
from nmbc.model.band_stepper import EnsembleStepper
from nmbc.model.subject import Subject, ensemble_subject
from nmbc.virtual.person import generic_subject


@pytest.fixture(scope="module")
def ensemble() -> Subject:
    return generic_ensemble()


def _walking(subject: Subject, n: int = 300) -> Trial:
    from nmbc.model.emgdriven import EmgDrivenModel

    model = EmgDrivenModel(subject)
    coords, ch = tuple(model.geometry.coordinate_names), model.channel_names
    t = np.arange(n) / 100.0
    env, q = leg_walking(ch, coords, t)
    return Trial("walk", t, Signals(ch, env, "emg"), Signals(coords, q, "ik"), None, None)


def test_streaming_band_is_the_offline_band_frame_for_frame(ensemble) -> None:
    trial = _walking(ensemble)
    _, offline = estimate_band(ensemble, trial)
    stepper = EnsembleStepper(ensemble, min_dt=0.01)
    assert stepper.n_members == 3
    q = trial.angles.select(stepper.coordinate_names)
    env = trial.emg.select(stepper.channel_names)
    frames = [stepper.step(env[i], q[i], 0.01) for i in range(trial.n_frames)]
    cols = [offline.dofs.index(d) for d in stepper.dof_names]
    for what in ("mean", "lower", "upper"):
        online = np.array([getattr(f, what) for f in frames])
        np.testing.assert_allclose(online, getattr(offline, what)[:, cols], rtol=1e-9,
                                   atol=1e-8, err_msg=what)  # fmt: skip
    members = np.array([f.members for f in frames])  # (frames, members, dofs)
    np.testing.assert_allclose(members.transpose(1, 0, 2), offline.members[:, :, cols],
                               rtol=1e-9, atol=1e-8)  # fmt: skip
    # The residual widens the band beyond the members' own spread where it is stored.
    j = stepper.dof_names.index("ankle_angle_r")
    spread = 1.6448536269514722 * members[:, :, j].std(axis=1, ddof=1)
    width = np.array([f.width[j] for f in frames])
    assert np.all(width > 2 * spread)


def test_a_nan_member_makes_the_frame_nan_not_a_narrower_band(ensemble) -> None:
    stepper = EnsembleStepper(ensemble, min_dt=0.01)
    n_c, n_ch = len(stepper.coordinate_names), len(stepper.channel_names)
    f = stepper.step(np.full(n_ch, np.nan), np.zeros(n_c), 0.01)
    assert not np.any(np.isfinite(f.mean))


def test_compiled_frame_is_eight_separate_steppers_frame_for_frame_also_after_a_nan() -> None:
    """One compiled call for 8 members (delays 0-70 ms: histories of different lengths, so
    the members' buffers differ in size) = 8 separate ModelSteppers stepped one by one, and the
    band = the Python/numpy band of those torques, through a frame of NaN excitations and the
    frames after it."""
    from nmbc.model.emgdriven import EmgDrivenModel

    g = generic_subject()
    members = [_member(g, 0.8 + 0.06 * i, 0.01 * i) for i in range(8)]
    rng = np.random.default_rng(5)
    pred = rng.uniform(-80.0, 10.0, 2000)
    res = {"ankle_angle_r": fit_residual(pred, rng.normal(2.0 + 0.05 * pred, 4.0))}
    ens = ensemble_subject(members, seeds=list(range(8)), method="test", residual=res)
    stepper = EnsembleStepper(ens, min_dt=0.01)
    assert stepper.compiled and stepper.n_members == 8
    assert len({s.buffer_sizes for s in stepper.steppers}) > 1  # the offsets are exercised
    geometry = stepper.steppers[0].model.geometry
    alone = [EmgDrivenModel(m, geometry=geometry).stepper(min_dt=0.01) for m in members]
    twin = EnsembleStepper(ens, min_dt=0.01)  # its Python path, for the band
    trial = _walking(members[0], n=160)
    q = trial.angles.select(stepper.coordinate_names)
    env = trial.emg.select(stepper.channel_names)
    env[60] = np.nan  # a non-finite frame: every member NaN, then the state must recover
    for i in range(trial.n_frames):
        f = stepper.step(env[i], q[i], 0.01)
        each = np.array([s.step(env[i], q[i], 0.01) for s in alone])
        ref = twin.step_each(env[i], q[i], 0.01)
        if i == 60:
            assert not np.any(np.isfinite(f.mean)) and not np.any(np.isfinite(f.lower))
            continue
        np.testing.assert_allclose(f.members, each, rtol=1e-12, atol=0, err_msg=f"frame {i}")
        for what in ("mean", "lower", "upper"):
            np.testing.assert_allclose(getattr(f, what), getattr(ref, what), rtol=1e-12,
                                       atol=1e-12, err_msg=f"{what}, frame {i}")  # fmt: skip
    assert np.all(np.isfinite(f.mean))
    assert stepper.time == pytest.approx(alone[0].time)
    assert all(s.time == pytest.approx(1.6) for s in stepper.steppers)


def test_member_steppers_keep_working_on_their_slice_of_the_shared_buffers(ensemble) -> None:
    """try_step/commit of one member after compiled frames: the same as a lone stepper fed the
    same frames (the member's views are views into the ensemble's arrays)."""
    from nmbc.model.emgdriven import EmgDrivenModel

    stepper = EnsembleStepper(ensemble, min_dt=0.01)
    member = ensemble.members()[1]
    alone = EmgDrivenModel(member, geometry=stepper.steppers[0].model.geometry).stepper(0.01)
    trial = _walking(ensemble, n=40)
    q = trial.angles.select(stepper.coordinate_names)
    env = trial.emg.select(stepper.channel_names)
    for i in range(30):
        stepper.step(env[i], q[i], 0.01)
        alone.step(env[i], q[i], 0.01)
    s = stepper.steppers[1]
    assert np.shares_memory(s._S, stepper._fb)
    for i in range(30, 40):
        a, b = s.try_step(env[i], q[i], 0.01), alone.try_step(env[i], q[i], 0.01)
        np.testing.assert_array_equal(a.torques, b.torques)
        s.commit()
        alone.commit()
    assert s.time == pytest.approx(alone.time)


def test_scale_is_the_bound_nearest_zero_over_the_estimate() -> None:
    mean = np.array([-60.0, 20.0, -5.0, 0.0, 0.0, np.nan])
    lower = np.array([-75.0, 15.0, -12.0, 0.0, -1.0, -1.0])
    upper = np.array([-45.0, 30.0, 3.0, 0.0, 1.0, 1.0])
    s = band_scale(mean, lower, upper)
    # -60 with the bound nearest zero at -45: 45/60; 20 with 15: 15/20; a band across zero: 0;
    # an exact zero estimate with no width: 1; zero with width: 0; NaN: 0.
    np.testing.assert_allclose(s, [0.75, 0.75, 0.0, 1.0, 0.0, 0.0])
    # κ = 0 ignores the band; κ = 2 doubles the cut.
    np.testing.assert_allclose(band_scale(mean[:2], lower[:2], upper[:2], 0.0), [1.0, 1.0])
    np.testing.assert_allclose(band_scale(mean[:2], lower[:2], upper[:2], 2.0), [0.5, 0.5])


def test_rule_never_exceeds_the_ratio_falls_at_once_and_climbs_at_its_release_rate() -> None:
    rule = BandRule(strictness=1.0, release_s=0.5)
    ratio, dt = 0.3, 0.01
    rng = np.random.default_rng(0)
    mean = rng.uniform(-90, 20, 500)
    half = rng.uniform(0, 40, 500)
    s_prev = None
    for m, h in zip(mean, half, strict=True):
        tau = rule.torque(ratio, np.array([m]), np.array([m - h]), np.array([m + h]), dt)
        assert abs(tau[0]) <= ratio * abs(m) + 1e-12  # never above the configured ratio
        s = rule._scale[0]
        raw = band_scale(np.array([m]), np.array([m - h]), np.array([m + h]))[0]
        if s_prev is not None:
            assert s == pytest.approx(min(raw, s_prev + dt / 0.5), abs=1e-15)
        s_prev = s
    # From no assistance to a sure band: back to 1 in release_s, not in one frame.
    rule.reset()
    rule.scale(np.array([-50.0]), np.array([-60.0]), np.array([10.0]), dt)  # across zero: 0
    steps = 0
    while rule.scale(np.array([-50.0]), np.array([-50.0]), np.array([-50.0]), dt)[0] < 1.0:
        steps += 1
    assert steps == pytest.approx(0.5 / dt, abs=1)
    out = rule.torque(ratio, np.array([np.nan]), np.array([np.nan]), np.array([np.nan]), dt)
    assert out[0] == 0.0


@pytest.mark.parametrize("kw", [{"strictness": -1.0}, {"strictness": np.inf}, {"release_s": 0.0}])
def test_bad_rule_settings_are_refused_by_name(kw) -> None:
    with pytest.raises(ConfigError, match=next(iter(kw))):
        BandRule(**kw)
