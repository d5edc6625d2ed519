"""Statistics of the paper: assumption checks, then the test they allow; mixed models; Bonferroni.

Within a locomotion condition (and for the complete experiment) the per-cycle values of the
assisted and the non-assisted sessions are two **independent** samples (different cycles, different
sessions). :func:`compare_samples` follows the paper's chain:

1. Shapiro–Wilk on each sample (``scipy.stats.shapiro``); normal if ``p > alpha_assumptions``
   for both.
2. Levene's test for equal variances (``scipy.stats.levene`` with ``center="mean"``, Levene's
   original statistic); equal if ``p > alpha_assumptions``.
3. Both normal and equal variances → Student's two-sided t-test (``ttest_ind``,
   ``equal_var=True``); both normal, unequal variances → Welch's t-test (``equal_var=False``);
   not normal → the Wilcoxon **rank-sum** test in its Mann–Whitney U form
   (``scipy.stats.mannwhitneyu``, two-sided, normal approximation with continuity correction for
   large samples as scipy chooses).

The paper names the Wilcoxon *signed-rank* test for the last case. That test is for paired
samples (the same unit measured twice) and is not defined for two sets of cycles of different
sizes; the rank test for two independent samples is the rank-sum / Mann–Whitney U test, which is
what is used here. With ``paired=True`` (the same units in both samples, same order, e.g.
per-subject means) the chain uses Shapiro–Wilk on the differences, then the paired t-test
(``ttest_rel``) or the Wilcoxon signed-rank test (``scipy.stats.wilcoxon``).

Transitions are compared with a linear mixed model (:func:`mixed_model_test`, statsmodels
``MixedLM``), see its docstring for the exact formula.

Strides are not independent: successive strides of one session are correlated, and all strides
of a subject share that subject. The stride-level tests above (the paper's) answer "did this
subject's strides change", with p values and intervals that are optimistic for the correlation.
With several subjects the between-subject view (:mod:`nmbc.analysis.pipeline`) tests the
per-subject means (paired) and fits a mixed model with the subject as the group.

Every outcome carries an effect size with a confidence interval (:func:`effect_size`): the mean
difference assisted − non-assisted in the quantity's unit (Welch's interval; paired: the
t interval of the mean difference; mixed model: the fixed effect's Wald interval) and a
standardised one (Hedges' g for two samples, d_z for pairs) with its large-sample interval
(Hedges & Olkin 1985: SE(g)² = (n₁ + n₂)/(n₁n₂) + g²/(2(n₁ + n₂)); SE(d_z)² = 1/n + d_z²/(2n)).
A mixed model that did not converge (or whose Hessian is not positive definite) is flagged
(``converged=False``) with no p value.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats as sps

from nmbc.errors import ConfigError, DataError, require

__all__ = [
    "EffectSize",
    "TestOutcome",
    "bonferroni_threshold",
    "compare_samples",
    "effect_size",
    "mixed_model_test",
    "percent_change",
]

log = logging.getLogger(__name__)

STUDENT = "Student t-test"
WELCH = "Welch t-test"
RANK_SUM = "Mann-Whitney U (Wilcoxon rank-sum)"
PAIRED_T = "paired t-test"
SIGNED_RANK = "Wilcoxon signed-rank"
MIXED = "linear mixed model"


@dataclass(frozen=True)
class EffectSize:
    """Assisted − non-assisted, raw and standardised, with confidence intervals.

    Attributes
    ----------
    difference
        Mean assisted − mean non-assisted (paired: mean of the differences; mixed model: the
        fixed effect β1), in the quantity's unit.
    difference_ci
        Its confidence interval at ``level``.
    standardized
        Hedges' g (two samples), d_z (pairs), or ``nan`` (mixed model).
    standardized_ci
        Its large-sample confidence interval.
    standardized_kind
        ``"Hedges g"``, ``"d_z"`` or ``""``.
    level
        Confidence level.
    """

    difference: float
    difference_ci: tuple[float, float]
    standardized: float = float("nan")
    standardized_ci: tuple[float, float] = (float("nan"), float("nan"))
    standardized_kind: str = ""
    level: float = 0.95


_NAN_EFFECT = EffectSize(float("nan"), (float("nan"), float("nan")))


def effect_size(
    assisted: Sequence[float] | np.ndarray,
    non_assisted: Sequence[float] | np.ndarray,
    *,
    paired: bool = False,
    level: float = 0.95,
) -> EffectSize:
    """Effect of assistance with confidence intervals (see the module docstring).

    Two samples: the difference of means with Welch's interval (``scipy.stats.ttest_ind``,
    ``equal_var=False``) and Hedges' g = J (m₁ − m₂)/s_pooled, J = 1 − 3/(4(n₁ + n₂) − 9).
    Pairs: the mean difference with the t interval (``ttest_rel``) and d_z = mean(d)/SD(d).
    ``nan`` where a sample has fewer than 2 values (pairs: 3).
    """
    if not 0 < level < 1:
        raise ConfigError(f"confidence level must be in (0, 1), got {level}")
    a = np.asarray(assisted, dtype=float)
    b = np.asarray(non_assisted, dtype=float)
    z = float(sps.norm.ppf(0.5 + level / 2))
    nan = float("nan")
    if paired:
        ok = np.isfinite(a) & np.isfinite(b)
        d = a[ok] - b[ok]
        n = d.size
        if n < 3:
            return replace(_NAN_EFFECT, level=level)
        with np.errstate(invalid="ignore", divide="ignore"):
            ci = sps.ttest_rel(a[ok], b[ok]).confidence_interval(level)
            sd = float(np.std(d, ddof=1))
            dz = float(np.mean(d)) / sd if sd > 0 else nan
        se = math.sqrt(1.0 / n + dz * dz / (2.0 * n)) if math.isfinite(dz) else nan
        return EffectSize(float(np.mean(d)), (float(ci.low), float(ci.high)), dz,
                          (dz - z * se, dz + z * se), "d_z", level)  # fmt: skip
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    n1, n2 = a.size, b.size
    if n1 < 2 or n2 < 2:
        return replace(_NAN_EFFECT, level=level)
    with np.errstate(invalid="ignore", divide="ignore"):
        ci = sps.ttest_ind(a, b, equal_var=False).confidence_interval(level)
    pooled = math.sqrt(
        ((n1 - 1) * np.var(a, ddof=1) + (n2 - 1) * np.var(b, ddof=1)) / (n1 + n2 - 2)
    )
    diff = float(np.mean(a) - np.mean(b))
    if pooled > 0:
        g = (1.0 - 3.0 / (4.0 * (n1 + n2) - 9.0)) * diff / pooled
        se = math.sqrt((n1 + n2) / (n1 * n2) + g * g / (2.0 * (n1 + n2)))
        gci = (g - z * se, g + z * se)
    else:
        g, gci = nan, (nan, nan)
    return EffectSize(diff, (float(ci.low), float(ci.high)), g, gci, "Hedges g", level)


@dataclass(frozen=True)
class TestOutcome:
    """Result of one assisted vs non-assisted comparison.

    Attributes
    ----------
    test
        Which test gave ``p_value`` (one of the names in this module).
    statistic
        Its statistic (t, U, W or the mixed model's z).
    p_value
        Two-sided p value (``nan`` if the samples were too small to test).
    shapiro_p
        Shapiro–Wilk p of (assisted, non-assisted), or of the differences when paired.
    levene_p
        Levene p (``nan`` when not computed).
    note
        Plain-words remark (why a fallback was used, convergence of the mixed model).
    effect
        Effect size with confidence intervals (:class:`EffectSize`), or ``None``.
    converged
        For a mixed model: whether a fit converged with a usable Hessian (``False``: no p value
        is given, ``p_value`` is ``nan``); ``None`` for the other tests.
    """

    test: str
    statistic: float
    p_value: float
    shapiro_p: tuple[float, ...] = ()
    levene_p: float = float("nan")
    note: str = ""
    effect: EffectSize | None = None
    converged: bool | None = None

    @property
    def p_text(self) -> str:
        """The p value as a report shows it (a failed mixed model says so, no number)."""
        if self.converged is False:
            return "did not converge"
        if not math.isfinite(self.p_value):
            return "–"
        return f"{self.p_value:.2g}" if self.p_value >= 1e-4 else f"{self.p_value:.1e}"


def percent_change(assisted: np.ndarray, non_assisted: np.ndarray) -> float:
    """Change in %: ``100·(mean(assisted) − mean(non_assisted))/|mean(non_assisted)|``.

    Negative is a reduction with assistance.
    """
    a = np.asarray(assisted, dtype=float)
    b = np.asarray(non_assisted, dtype=float)
    if a.size == 0 or b.size == 0:
        return float("nan")
    ref = float(np.mean(b))
    if ref == 0:
        return float("nan")
    return 100.0 * (float(np.mean(a)) - ref) / abs(ref)


def _shapiro(x: np.ndarray) -> float:
    if x.size < 3:
        return float("nan")
    if np.ptp(x) == 0:
        return 0.0  # a constant sample is not normally distributed in any useful sense
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy warns about p accuracy above 5000 samples
        return float(sps.shapiro(x).pvalue)


def compare_samples(
    assisted: Sequence[float] | np.ndarray,
    non_assisted: Sequence[float] | np.ndarray,
    *,
    alpha_assumptions: float = 0.05,
    paired: bool = False,
) -> TestOutcome:
    """Test assisted against non-assisted with the paper's chain (see the module docstring).

    Parameters
    ----------
    assisted, non_assisted
        Per-cycle values (NaN are dropped).
    alpha_assumptions
        Level of the Shapiro–Wilk and Levene tests.
    paired
        The samples are paired (same length, same order): paired t-test or signed-rank.

    Returns
    -------
    TestOutcome
        ``p_value`` is ``nan`` when a sample has fewer than 3 values (too few to test).
    """
    if not 0 < alpha_assumptions < 1:
        raise ConfigError(f"alpha_assumptions must be in (0, 1), got {alpha_assumptions}")
    a = np.asarray(assisted, dtype=float)
    b = np.asarray(non_assisted, dtype=float)
    nan = float("nan")
    if paired:
        if a.shape != b.shape:
            raise DataError(f"paired samples must have the same length (got {a.size} and {b.size})")
        ok = np.isfinite(a) & np.isfinite(b)
        a, b = a[ok], b[ok]
        if a.size < 3:
            return TestOutcome(PAIRED_T, nan, nan, note=f"too few pairs to test ({a.size})")
        d = a - b
        sp = _shapiro(d)
        eff = effect_size(a, b, paired=True)
        if sp > alpha_assumptions:
            r = sps.ttest_rel(a, b)
            return TestOutcome(PAIRED_T, float(r.statistic), float(r.pvalue), (sp,), effect=eff)
        r = sps.wilcoxon(a, b)
        return TestOutcome(SIGNED_RANK, float(r.statistic), float(r.pvalue), (sp,), effect=eff)
    a = a[np.isfinite(a)]
    b = b[np.isfinite(b)]
    if a.size < 3 or b.size < 3:
        return TestOutcome(
            STUDENT, nan, nan, note=f"too few cycles to test ({a.size} assisted, {b.size} not)"
        )
    spa, spb = _shapiro(a), _shapiro(b)
    eff = effect_size(a, b)
    normal = spa > alpha_assumptions and spb > alpha_assumptions
    if not normal:
        r = sps.mannwhitneyu(a, b, alternative="two-sided")
        return TestOutcome(
            RANK_SUM,
            float(r.statistic),
            float(r.pvalue),
            (spa, spb),
            note="not normally distributed (Shapiro-Wilk)",
            effect=eff,
        )
    lp = float(sps.levene(a, b, center="mean").pvalue)
    if lp > alpha_assumptions:
        r = sps.ttest_ind(a, b, equal_var=True)
        return TestOutcome(STUDENT, float(r.statistic), float(r.pvalue), (spa, spb), lp, effect=eff)
    r = sps.ttest_ind(a, b, equal_var=False)
    return TestOutcome(
        WELCH, float(r.statistic), float(r.pvalue), (spa, spb), lp, note="unequal variances",
        effect=eff,
    )  # fmt: skip


def mixed_model_test(
    values: Sequence[float] | np.ndarray,
    assisted: Sequence[bool] | np.ndarray,
    groups: Sequence[str] | np.ndarray,
    *,
    random_slope: bool | None = None,
    group_name: str = "transition",
    level: float = 0.95,
    intercept_fallback: bool = True,
) -> TestOutcome:
    """Assisted vs non-assisted with a linear mixed model (statsmodels), strides grouped.

    The model, fitted by REML with ``statsmodels.formula.api.mixedlm`` (optimisers Powell then
    L-BFGS, ``method=["powell", "lbfgs"]``)::

        value ~ assisted,  groups = group,  re_formula = "~assisted"

    that is ``y_ij = β0 + β1·a_ij + u0_g + u1_g·a_ij + ε_ij`` with ``a`` = 1 for an assisted
    cycle, ``g`` the group the cycle belongs to (the transition; the subject for the
    between-subject view), ``(u0_g, u1_g) ~ N(0, Σ)`` and ``ε ~ N(0, σ²)``. The exoskeleton
    condition thus enters as a random effect (its effect may differ from one group to the
    next) around a fixed mean effect ``β1``, which is tested with its Wald z (two-sided); its
    Wald interval is the outcome's effect. A random slope needs several groups seen in both
    conditions: with fewer than 3 (or if that fit does not converge) the model keeps a random
    intercept per group only (``re_formula="~1"``), and the note says so. A fit whose Hessian
    is not positive definite is rejected the same way (its standard errors, hence its p value,
    are not trustworthy). A fit that ends on the boundary (a random-effect variance of zero) is
    a valid fit and is noted. If no fit converges the outcome is flagged (``converged=False``,
    ``p_value`` nan): a p value from a failed fit is not given, nor one from a test that
    would treat the strides as independent.

    Parameters
    ----------
    values
        One value per cycle (NaN dropped).
    assisted
        Whether each cycle is from the assisted condition.
    groups
        The group (transition label, subject) of each cycle.
    random_slope
        Force (``True``) or forbid (``False``) the random slope; ``None`` decides as above.
    group_name
        What a group is, for the notes.
    level
        Confidence level of the fixed effect's interval.
    intercept_fallback
        Fall back to a random intercept when the random slope fails. ``False`` when the
        effect is known to differ between groups and the question is its mean across them
        (subjects): an intercept-only model then treats every stride of a group as an
        independent witness of one common effect and gives far too small p values.
    """
    require("statsmodels", "stats", "The mixed model of the transitions")
    import pandas as pd
    import statsmodels.formula.api as smf

    y = np.asarray(values, dtype=float)
    a = np.asarray(assisted, dtype=bool)
    g = np.asarray(groups).astype(str)
    if not (y.shape == a.shape == g.shape):
        raise DataError("values, assisted and groups must have one entry per cycle")
    ok = np.isfinite(y)
    y, a, g = y[ok], a[ok], g[ok]
    nan = float("nan")
    n_a, n_n = int(a.sum()), int((~a).sum())
    if n_a < 3 or n_n < 3:
        return TestOutcome(
            MIXED, nan, nan, note=f"too few cycles to test ({n_a} assisted, {n_n} not)"
        )
    df = pd.DataFrame({"value": y, "assisted": a.astype(float), "group": g})
    if df["group"].nunique() < 2:
        out = compare_samples(y[a], y[~a])
        return replace(
            out,
            note=f"one {group_name} only: a mixed model needs several; used the two-sample chain",
        )
    both = int((df.groupby("group")["assisted"].nunique() == 2).sum())
    if random_slope is None:
        random_slope = both >= 3
    notes = []
    if not random_slope:
        notes.append(f"{both} {group_name}(s) in both conditions: random intercept only")
    formulas = ("~assisted", "~1") if intercept_fallback else ("~assisted",)
    for re_formula in formulas if random_slope else ("~1",):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                fit = smf.mixedlm(
                    "value ~ assisted", df, groups=df["group"], re_formula=re_formula
                ).fit(reml=True, method=["powell", "lbfgs"])
            except (np.linalg.LinAlgError, ValueError) as exc:
                notes.append(f"re_formula {re_formula} failed ({exc})")
                continue
        p = float(fit.pvalues["assisted"])
        if not fit.converged or not np.isfinite(p):
            notes.append(f"re_formula {re_formula} did not converge")
            continue
        if any("Hessian" in str(w.message) for w in caught):
            # The standard errors come from that Hessian: with it indefinite they are not
            # trustworthy (seen as p values many orders of magnitude too small).
            notes.append(f"re_formula {re_formula}: Hessian not positive definite")
            continue
        if any("boundary" in str(w.message) for w in caught):
            notes.append("a random-effect variance is at zero (boundary fit)")
        notes.append(f"random effects {re_formula} by {group_name}")
        ci = fit.conf_int(alpha=1.0 - level).loc["assisted"]
        eff = EffectSize(float(fit.fe_params["assisted"]), (float(ci.iloc[0]), float(ci.iloc[1])),
                         level=level)  # fmt: skip
        return TestOutcome(MIXED, float(fit.tvalues["assisted"]), p, note="; ".join(notes),
                           effect=eff, converged=True)  # fmt: skip
    return TestOutcome(
        MIXED,
        nan,
        nan,
        note="; ".join([*notes, "mixed model did not converge: no p value"]),
        converged=False,
    )


def bonferroni_threshold(alpha: float, n_tests: int) -> float:
    """``alpha / n_tests`` (the paper: 0.05 / 7 ≈ 0.007 for 6 conditions and the transitions)."""
    if not 0 < alpha < 1:
        raise ConfigError(f"alpha must be in (0, 1), got {alpha}")
    if n_tests < 1:
        raise ConfigError(f"n_tests must be at least 1, got {n_tests}")
    return alpha / n_tests
