"""Issue 17 item 11: figures that show their data, effect sizes with intervals, a flagged
non-converged mixed model, and the between-subject view (per-subject means, paired test, mixed
model with the subject as the group), each against an independent computation (scipy,
statsmodels fitted here, numpy on the strides)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from analysis_synth_protocol import REDUCTION
from scipy import stats as sps

from nmbc.analysis.stats import MIXED, compare_samples, effect_size, mixed_model_test
from nmbc.analysis.synthetic import SyntheticSegment, write_synthetic_recording

# -- figures -----------------------------------------------------------------------------------


def test_fig4_shared_axis_shows_the_non_assisted_panel(synth_analysis) -> None:
    pytest.importorskip("matplotlib")
    from nmbc.analysis.figures import fig4_rms_through_experiment

    fig = fig4_rms_through_experiment(synth_analysis, "S1")
    for ax in fig.axes:
        top = ax.get_ylim()[1]
        ys = np.concatenate([np.asarray(line.get_ydata(), float) for line in ax.get_lines()])
        # Non-assisted strides have the larger torque (the synthetic 20 % reduction): the old
        # axis, frozen at the assisted panel's range, cut them off.
        assert np.nanmax(ys) <= top, (ax.get_title(loc="left"), np.nanmax(ys), top)
    titles = [ax.get_title(loc="left") for ax in fig.axes if ax.get_title(loc="left")]
    assert titles == ["assisted", "non-assisted"]


def test_fig8_bars_start_at_zero(synth_analysis) -> None:
    pytest.importorskip("matplotlib")
    from nmbc.analysis.figures import fig8_emg_bars

    fig = fig8_emg_bars(synth_analysis)
    bars = [ax for ax in fig.axes if ax.patches]
    assert bars and all(ax.get_ylim()[0] == 0.0 for ax in bars)
    for ax in bars:
        assert all(p.get_y() == 0.0 for p in ax.patches)  # every bar drawn from 0 %


def test_fig2_draws_pchip_and_its_caption_says_so(synth_analysis, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from scipy.interpolate import PchipInterpolator

    from nmbc.analysis.figures import fig2_hill_curves
    from nmbc.analysis.report import write_report
    from nmbc.muscle.curves import ACTIVE_FORCE_LENGTH

    fig = fig2_hill_curves()
    line = fig.axes[0].get_lines()[0]  # the active force-length curve
    x = np.asarray(line.get_xdata(), float)
    ref = PchipInterpolator(*map(np.asarray, ACTIVE_FORCE_LENGTH))(x)
    np.testing.assert_allclose(line.get_ydata(), ref, atol=1e-12)
    html = write_report(synth_analysis, tmp_path).html.read_text(encoding="utf-8")
    assert "natural cubic spline" not in html and "(PCHIP)" in html


# -- effect sizes --------------------------------------------------------------------------------


def test_effect_size_two_samples_against_the_formulas() -> None:
    rng = np.random.default_rng(4)
    a, b = rng.normal(10, 2, 25), rng.normal(12, 3, 40)
    e = effect_size(a, b)
    # Welch's interval by hand (Welch-Satterthwaite degrees of freedom).
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    h = sps.t.ppf(0.975, df) * math.sqrt(va + vb)
    d = a.mean() - b.mean()
    assert e.difference == pytest.approx(d, rel=1e-12)
    assert e.difference_ci == pytest.approx((d - h, d + h), rel=1e-10)
    # Hedges' g by hand.
    sp = math.sqrt(((a.size - 1) * a.var(ddof=1) + (b.size - 1) * b.var(ddof=1)) / 63)
    g = (1 - 3 / (4 * 65 - 9)) * d / sp
    se = math.sqrt(65 / (25 * 40) + g * g / 130)
    assert e.standardized == pytest.approx(g, rel=1e-12) and e.standardized_kind == "Hedges g"
    assert e.standardized_ci == pytest.approx((g - 1.959964 * se, g + 1.959964 * se), rel=1e-6)
    # Paired: d_z and the t interval of the mean difference.
    x, y = rng.normal(5, 1, 12), rng.normal(5, 1, 12) + 0.8
    p = effect_size(x, y, paired=True)
    dd = x - y
    h = sps.t.ppf(0.975, 11) * dd.std(ddof=1) / math.sqrt(12)
    assert p.difference_ci == pytest.approx((dd.mean() - h, dd.mean() + h), rel=1e-10)
    assert (
        p.standardized == pytest.approx(dd.mean() / dd.std(ddof=1)) and p.standardized_kind == "d_z"
    )
    assert compare_samples(a, b).effect == e


def test_hedges_g_interval_covers_the_true_effect_95_percent_of_the_time() -> None:
    # Coverage of the large-sample interval, simulated: true δ = 0.5, n = 30 and 40.
    rng = np.random.default_rng(11)
    hits = 0
    n_sim = 1500
    for _ in range(n_sim):
        e = effect_size(rng.normal(0.5, 1, 30), rng.normal(0.0, 1, 40))
        hits += e.standardized_ci[0] <= 0.5 <= e.standardized_ci[1]
    assert 0.93 <= hits / n_sim <= 0.97


# -- mixed model that does not converge ---------------------------------------------------------


def test_a_mixed_model_that_does_not_converge_is_flagged_without_p(monkeypatch) -> None:
    pytest.importorskip("statsmodels")
    from statsmodels.regression.mixed_linear_model import MixedLM

    rng = np.random.default_rng(5)
    g = np.repeat([f"T{k}" for k in range(5)], 30)
    a = np.tile(np.repeat([True, False], 15), 5)
    y = 40 - 6 * a + rng.normal(0, 2, a.size)
    ok = mixed_model_test(y, a, g)
    assert ok.converged is True and ok.effect is not None
    assert ok.effect.difference_ci[0] < -6 < ok.effect.difference_ci[1]  # β1 and its interval
    fit = MixedLM.fit

    def no_convergence(self, *args, **kwargs):
        res = fit(self, *args, **kwargs)
        res.converged = False  # what statsmodels reports after a failed optimisation
        return res

    monkeypatch.setattr(MixedLM, "fit", no_convergence)
    out = mixed_model_test(y, a, g)
    assert out.test == MIXED and out.converged is False and math.isnan(out.p_value)
    assert out.p_text == "did not converge" and "no p value" in out.note


# -- between subjects ----------------------------------------------------------------------------

PROTOCOL3 = (
    SyntheticSegment("level", "condition", 40.0, 1.2, 1.0),
    SyntheticSegment("to uphill", "transition", 14.0, 1.1, 1.2),
    SyntheticSegment("uphill", "condition", 40.0, 1.1, 1.2),
)


@pytest.fixture(scope="module")
def three_subjects(tmp_path_factory):
    pytest.importorskip("statsmodels")
    from nmbc.analysis import analyze, load_recording

    root = tmp_path_factory.mktemp("three")
    recs = []
    for i, (subject, cut) in enumerate((("A", 0.30), ("B", 0.15), ("C", 0.05))):
        for j, exo in enumerate(("assisted", "non-assisted")):
            p = write_synthetic_recording(
                root / f"{subject}-{exo}", subject=subject, exo_condition=exo,
                support_ratio=0.5 if exo == "assisted" else 0.0, segments=PROTOCOL3,
                reduction={**REDUCTION, "torque_biological": cut}, seed=300 + 10 * i + j,
            )  # fmt: skip
            recs.append(load_recording(p))
    return analyze(recs)


def _subject_means(an, subject: str, quantity: str, column: str) -> tuple[float, float, np.ndarray]:
    out = []
    for exo in ("assisted", "non-assisted"):
        vals = []
        for cd in an.cycles:
            if cd.subject == subject and cd.exo_condition == exo:
                m = (cd.kind == "condition") & (cd.segment == column) & cd.inliers[quantity]
                vals.append(cd.rms[quantity][m])
        out.append(np.concatenate(vals))
    return float(out[0].mean()), float(out[1].mean()), np.concatenate(out)


def test_between_subjects_view_against_independent_computations(three_subjects) -> None:
    import pandas as pd
    import statsmodels.formula.api as smf

    an = three_subjects
    b = an.between[("torque_biological", "level")]
    assert b.subjects == ("A", "B", "C")
    ma, mn, ys, ass, grp = [], [], [], [], []
    for s in b.subjects:
        a_mean, n_mean, _ = _subject_means(an, s, "torque_biological", "level")
        ma.append(a_mean)
        mn.append(n_mean)
        for exo, flag in (("assisted", 1.0), ("non-assisted", 0.0)):
            for cd in an.cycles:
                if cd.subject == s and cd.exo_condition == exo:
                    m = (cd.kind == "condition") & (cd.segment == "level")
                    m &= cd.inliers["torque_biological"]
                    ys += list(cd.rms["torque_biological"][m])
                    ass += [flag] * int(m.sum())
                    grp += [s] * int(m.sum())
    np.testing.assert_allclose(b.mean_assisted, ma, rtol=1e-12)
    np.testing.assert_allclose(b.mean_non_assisted, mn, rtol=1e-12)
    assert b.change_percent == pytest.approx(100 * (np.mean(ma) - np.mean(mn)) / np.mean(mn))
    # Each subject's own change follows its built-in reduction (30, 15, 5 %), within noise.
    for got, want in zip(b.subject_changes, (-30, -15, -5), strict=True):
        assert got == pytest.approx(want, abs=4)
    # The paired test of the three subject means.
    ref = sps.ttest_rel(ma, mn)
    assert b.paired.test == "paired t-test" and b.paired.p_value == pytest.approx(ref.pvalue)
    assert b.significant == (ref.pvalue < b.threshold)
    # The mixed model, fitted here with statsmodels: subject as the group, random slope.
    import warnings

    df = pd.DataFrame({"value": ys, "assisted": ass, "group": grp})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = smf.mixedlm("value ~ assisted", df, groups=df["group"], re_formula="~assisted").fit(
            reml=True, method=["powell", "lbfgs"]
        )
    trouble = not fit.converged or any("Hessian" in str(w.message) for w in caught)
    assert b.mixed.converged is (not trouble)
    if trouble:  # flagged, no p value, never an intercept-only fallback
        assert math.isnan(b.mixed.p_value) and b.mixed.p_text == "did not converge"
        assert "~1" not in b.mixed.note
    else:
        assert "random effects ~assisted by subject" in b.mixed.note
        assert b.mixed.p_value == pytest.approx(fit.pvalues["assisted"], rel=1e-6)
        assert b.mixed.effect.difference == pytest.approx(fit.fe_params["assisted"], rel=1e-6)


def test_between_subjects_in_the_report_and_two_subjects_fit_no_mixed_model(
    synth_analysis, three_subjects, tmp_path: Path
) -> None:
    pytest.importorskip("matplotlib")
    from nmbc.analysis.report import write_report

    files = write_report(three_subjects, tmp_path / "r3")
    html = files.html.read_text(encoding="utf-8")
    assert "<h2 id='between'>Between subjects</h2>" in html and "d_z [95 % CI]" in html
    assert "Strides are not independent" in html and "Hedges g [95 % CI]" in html
    csv = (files.folder / "between_subjects.csv").read_text(encoding="utf-8").splitlines()
    assert csv[0].startswith("quantity,unit,column,n_subjects") and len(csv) > 1
    # Two subjects: per-subject means and changes, but no mixed model (2 groups cannot carry a
    # between-subject variance) and no paired test (too few pairs).
    two = synth_analysis.between[("torque_biological", "complete experiment")]
    assert len(two.subjects) == 2 and math.isnan(two.mixed.p_value)
    assert "needs at least 3" in two.mixed.note and not two.significant
    assert "too few pairs" in two.paired.note
