# ruff: noqa: F811  (pytest fixtures imported from calibration_fixtures are test arguments)
"""The calibration objective against its slow twin (the model's offline path, numpy sums)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from calibration_fixtures import elastic_subject, short_trials, stiff_subject  # noqa: F401 (fixtures)

from nmbc.calibration import ObjectiveSettings, TorqueObjective, parse_parameter_list
from nmbc.calibration.parameters import resolve_parameters
from nmbc.errors import ConfigError, DataError
from nmbc.model.emgdriven import EmgDrivenModel
from reference.calibration_reference import objective_reference


def _objective(subject, trials, settings=None, params="nmbc"):
    model = EmgDrivenModel(subject)
    prepared = [model.prepare(t) for t in trials]
    coords = resolve_parameters(subject, parse_parameter_list(params))
    return TorqueObjective(model, prepared, coords, settings=settings), model, prepared


def _subject_at(obj, subject, x):
    """The subject with the point's muscle parameters and model-wide settings."""
    from nmbc.model.subject import Subject

    sub = subject.with_params(obj.params_at(x))
    raw = sub.data.model_dump(exclude_none=True)
    raw["model"].update(obj.model_settings_at(x))
    return Subject.from_dict(raw, sub.path)


def _random_point(obj, seed):
    rng = np.random.default_rng(seed)
    return obj.lower + (obj.upper - obj.lower) * rng.random(obj.lower.size)


SETTINGS = [
    ObjectiveSettings(),
    ObjectiveSettings(normalise="variance"),
    # A narrow band makes the penalty bite on most frames.
    ObjectiveSettings(fiber_length_range=(0.95, 1.05), penalty_exponent=1.0),
    ObjectiveSettings(fiber_length_range=(0.9, 1.1), penalty_form="excess", exclude_initial_s=0.5),
    ObjectiveSettings(spike_rule=None, penalty_weight=0.0),
]


@pytest.mark.parametrize("tendon", ["stiff", "elastic"])
@pytest.mark.parametrize("k", range(len(SETTINGS)))
def test_cost_matches_twin(tendon, k, stiff_subject, elastic_subject, short_trials) -> None:
    """Kernel cost == the offline model's torques and fibre lengths summed in numpy."""
    subject = stiff_subject if tendon == "stiff" else elastic_subject
    settings = SETTINGS[k]
    obj, _model, prepared = _objective(subject, short_trials, settings)
    for seed in (1, 2):
        x = _random_point(obj, seed)
        cost = obj.evaluate(x)
        twin = EmgDrivenModel(_subject_at(obj, subject, x))
        ref, err, pen = objective_reference(twin, prepared, obj.dofs, settings)
        np.testing.assert_allclose(cost, ref, rtol=1e-9)
        if settings.penalty_weight > 0 and k == 2:
            assert pen > 0.01 * err  # the penalty is exercised


@pytest.mark.parametrize("tendon", ["stiff", "elastic"])
def test_fast_mode_equals_full_evaluation(tendon, stiff_subject, elastic_subject,
                                          short_trials) -> None:  # fmt: skip
    """trial()/accept() (one coordinate's muscles recomputed) == evaluate() from scratch."""
    subject = stiff_subject if tendon == "stiff" else elastic_subject
    obj, _, _ = _objective(subject, short_trials)
    rng = np.random.default_rng(3)
    x = _random_point(obj, 4)
    np.testing.assert_allclose(obj.reset(x), obj.evaluate(x), rtol=1e-12)
    for _ in range(40):
        i = int(rng.integers(x.size))
        v = obj.lower[i] + (obj.upper[i] - obj.lower[i]) * rng.random()
        xp = x.copy()
        xp[i] = v
        np.testing.assert_allclose(obj.trial(i, v), obj.evaluate(xp), rtol=1e-10)
        if rng.random() < 0.5:
            obj.accept()
            x = xp
    np.testing.assert_allclose(obj.reset(x), obj.evaluate(x), rtol=1e-12)


def test_stiff_chunks_do_not_change_the_cost(stiff_subject, short_trials) -> None:
    """Parallel chunks of a stiff-tendon trial reproduce the sequential simulation."""
    costs = []
    for chunk in (2, 7, 64, 100_000):
        obj, _, _ = _objective(stiff_subject, short_trials, ObjectiveSettings(chunk_frames=chunk))
        costs.append(obj.evaluate(_random_point(obj, 5)))
    np.testing.assert_allclose(costs, costs[0], rtol=1e-13)


def test_spike_frames_do_not_count(stiff_subject, short_trials) -> None:
    model = EmgDrivenModel(stiff_subject)
    prepared = [model.prepare(t) for t in short_trials]
    coords = resolve_parameters(stiff_subject, parse_parameter_list("strength"))

    def with_spike(height):
        tq = prepared[0].torques.copy()
        tq[150:152, 0] += height
        return [replace(prepared[0], torques=tq), prepared[1]]

    costs = []
    for h in (150.0, 400.0):
        obj = TorqueObjective(model, with_spike(h), coords)
        costs.append(obj.evaluate(obj.start))
        ex = obj.exclusions()[0]
        assert ex["spike_frames"] >= 2
        assert any(abs(t - prepared[0].time[150]) < 1e-6 for t in ex["spike_times_s"])
    assert costs[0] == pytest.approx(costs[1], rel=1e-12)
    obj = TorqueObjective(model, with_spike(400.0), coords, settings=ObjectiveSettings(
        spike_rule=None))  # fmt: skip
    # Two frames 400 N·m off, over 300 frames and 2 trials: ≥ 2·(400 − 100)² / 600.
    assert obj.evaluate(obj.start) > costs[0] + 2 * 300**2 / 600


def test_bad_inputs(stiff_subject, short_trials) -> None:
    model = EmgDrivenModel(stiff_subject)
    prepared = [model.prepare(t) for t in short_trials]
    coords = resolve_parameters(stiff_subject, parse_parameter_list("strength"))
    with pytest.raises(DataError, match="inverse-dynamics"):
        TorqueObjective(model, [replace(prepared[0], torques=None)], coords)
    with pytest.raises(ConfigError, match="knee_angle_r"):
        TorqueObjective(model, prepared, coords, dofs=["knee_angle_r"])
    obj = TorqueObjective(model, prepared, coords)
    with pytest.raises(ConfigError, match="reset"):
        obj.trial(0, 1.0)
    with pytest.raises(ConfigError, match="normalise"):
        ObjectiveSettings(normalise="max").validate()  # type: ignore[arg-type]


def test_heel_strike_rule_bounds_the_moment_by_the_ground_reaction() -> None:
    """Analytic cases of the rule: F_v · lever + margin, both directions, and the widening."""
    from nmbc.calibration import HeelStrikeRule

    rule = HeelStrikeRule(heel_lever_m=0.1, toe_lever_m=0.25, margin_nm=5.0, dilate_s=0.0)
    f = np.array([0.0, 0.0, 100.0, 100.0, 500.0, 500.0, 500.0])
    tau = np.array([4.0, 6.0, 14.0, 16.0, -129.0, -131.0, 54.0])
    assert rule.mask(tau, f, 100.0).tolist() == [False, True, False, True, False, True, False]
    wide = HeelStrikeRule(dilate_s=0.02).mask(np.r_[np.zeros(5), 50.0, np.zeros(5)],
                                              np.zeros(11), 100.0)  # fmt: skip
    assert np.flatnonzero(wide).tolist() == [3, 4, 5, 6, 7]


def test_heel_strike_frames_leave_the_sums(stiff_subject, short_trials) -> None:
    """Recorded walk36/walk45 windows: masks from the trials' GRF, cost equals the twin's."""
    from nmbc.calibration import HeelStrikeRule

    model = EmgDrivenModel(stiff_subject)
    prepared = [model.prepare(t) for t in short_trials]
    rule = HeelStrikeRule(margin_nm=1.0)  # a tight margin so that these 3 s windows have some
    masks = [rule.trial_mask(t, model.dof_names) for t in short_trials]
    assert sum(int(m.sum()) for m in masks) > 0
    coords = resolve_parameters(stiff_subject, parse_parameter_list("strength"))
    obj = TorqueObjective(model, prepared, coords, exclude=masks)
    ref, _, _ = objective_reference(model, prepared, obj.dofs, obj.settings, exclude=masks)
    assert obj.evaluate(obj.start) == pytest.approx(ref, rel=1e-9)
    assert sum(e["heel_strike_frames"] for e in obj.exclusions()) > 0


def test_heel_strike_rule_finds_opensim_grf_names_and_says_when_it_finds_none(caplog) -> None:
    """Issue 17 item 8: GRF in OpenSim's naming (ground_force_r_vy) is recognised; a trial
    whose GRF has no vertical force column the rule knows, or that has no GRF, is said."""
    import logging

    from nmbc.calibration import HeelStrikeRule
    from nmbc.io.trial import Signals, Trial

    n = 50
    t = np.arange(n) / 100.0
    rng = np.random.default_rng(2)
    tau = rng.normal(0, 40, size=(n, 2))
    fv = np.abs(rng.normal(300, 300, size=(n, 2)))

    def trial(grf_names, name="lab"):
        grf = None if grf_names is None else Signals(grf_names, fv, "plates.mot")
        return Trial(
            name, t, Signals(("e",), np.zeros((n, 1))), Signals(("q",), np.zeros((n, 1))),
            torques=Signals(("ankle_angle_r", "ankle_angle_l"), tau), grf=grf,
        )  # fmt: skip

    rule = HeelStrikeRule()
    dofs = ("ankle_angle_r", "ankle_angle_l")
    expect = np.column_stack([rule.mask(tau[:, 0], fv[:, 0], 100.0),
                              rule.mask(tau[:, 1], fv[:, 1], 100.0)])  # fmt: skip
    assert expect.any()
    for names in (
        ("ground_force_vy", "l_ground_force_vy"),
        ("ground_force_r_vy", "ground_force_l_vy"),
    ):
        np.testing.assert_array_equal(rule.trial_mask(trial(names), dofs), expect)
    with caplog.at_level(logging.WARNING, logger="nmbc.calibration.objective"):
        assert rule.trial_mask(trial(("FP1_vy", "FP2_vy")), dofs) is None
    msgs = [r.getMessage() for r in caplog.records]
    assert any("ankle_angle_r of trial 'lab'" in m and "ground_force_r_vy" in m and "FP1_vy" in m
               and "plates.mot" in m and "[rename]" in m for m in msgs)  # fmt: skip
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="nmbc.calibration.objective"):
        assert rule.trial_mask(trial(None, "nogrf"), dofs) is None
    assert any("trial 'nogrf'" in r.getMessage() and "no ground reaction forces" in r.getMessage()
               for r in caplog.records)  # fmt: skip


def test_prior_adds_the_gaussian_term_and_fast_mode_tracks_it(stiff_subject, short_trials):
    """prior_weight w: cost = the plain cost (its twin) + w/K Σ((x − x0)/(u − l))², also through
    trial()/accept(); a tendon compliance coordinate takes part like any other."""
    w = 40.0
    params = "shape_factor,strength,tendon_strain_at_fmax"
    plain, _, _ = _objective(stiff_subject, short_trials, params=params)
    obj, _, _ = _objective(stiff_subject, short_trials, ObjectiveSettings(prior_weight=w), params)
    x0, span = obj.start, obj.upper - obj.lower
    rng = np.random.default_rng(8)
    x = _random_point(obj, 6)
    expected = plain.evaluate(x) + w / x.size * float(np.sum(((x - x0) / span) ** 2))
    np.testing.assert_allclose(obj.evaluate(x), expected, rtol=1e-12)
    np.testing.assert_allclose(obj.reset(x), expected, rtol=1e-12)
    assert obj.prior == pytest.approx(w / x.size * float(np.sum(((x - x0) / span) ** 2)))
    for _ in range(20):
        i = int(rng.integers(x.size))
        v = obj.lower[i] + span[i] * rng.random()
        xp = x.copy()
        xp[i] = v
        np.testing.assert_allclose(obj.trial(i, v), obj.evaluate(xp), rtol=1e-10)
        if rng.random() < 0.5:
            obj.accept()
            x = xp
    assert plain.evaluate(obj.start) == obj.evaluate(obj.start)  # zero at the centre
    with pytest.raises(ConfigError, match="prior_weight"):
        ObjectiveSettings(prior_weight=-1.0).validate()


@pytest.fixture(scope="module", params=["stiff", "elastic"])
def ceinms_subject(request, tmp_path_factory):
    """The ankle subject in CEINMS-RT mode (its curves, tendon spline and velocity)."""
    from calibration_fixtures import GEOMETRY

    from nmbc.calibration import restrict_subject
    from nmbc.model.ceinms import import_ceinms_subject
    from nmbc.model.subject import load_subject, save_subject
    from shared_data import LOWERLIMB, need

    out = tmp_path_factory.mktemp("ceinms") / "subject.toml"
    s = import_ceinms_subject(
        need(LOWERLIMB) / "model" / "subjectCalibrated_ceinms.xml", GEOMETRY, out,
        tendon=request.param, mode="ceinms-rt",
    )  # fmt: skip
    save_subject(s, out)
    return restrict_subject(load_subject(out), ["ankle_angle_r"])


def test_ceinms_velocity_table_leaves_the_cost_unchanged(ceinms_subject, short_trials,
                                                         monkeypatch) -> None:  # fmt: skip
    """CEINMS-RT mode: the objective with the velocity weights computed once per objective
    (issue 19) == the same objective with the weights computed per muscle and frame (the
    implementation before), bit for bit, in full and one-coordinate evaluations, over two
    concatenated trials; and == the offline model's twin sums."""
    from nmbc.muscle import _kernels as mk

    obj, _, prepared = _objective(ceinms_subject, short_trials, params="ceinms")
    assert obj._wtab.shape == (obj._time.size, mk.TRACE_SIZE)
    monkeypatch.setattr(mk, "trace_table", lambda *a, **k: mk.no_trace_table())
    before, _, _ = _objective(ceinms_subject, short_trials, params="ceinms")
    assert before._wtab.shape[0] == 0
    rng = np.random.default_rng(7)
    x = _random_point(obj, 8)
    assert obj.reset(x) == before.reset(x)
    for _ in range(12):
        i = int(rng.integers(x.size))
        v = obj.lower[i] + (obj.upper[i] - obj.lower[i]) * rng.random()
        assert obj.trial(i, v) == before.trial(i, v)
        obj.accept()
        before.accept()
        x[i] = v
    assert obj.evaluate(x) == before.evaluate(x)
    twin = EmgDrivenModel(_subject_at(obj, ceinms_subject, x))
    ref, _, _ = objective_reference(twin, prepared, obj.dofs, obj.settings)
    np.testing.assert_allclose(obj.evaluate(x), ref, rtol=1e-9)
