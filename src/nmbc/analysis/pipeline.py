"""The paper's processing chain over a set of recordings: strides, comparisons, Table 1.

``analyze(recordings)`` segments every recording (:func:`nmbc.analysis.metrics.cycle_data`),
groups the recordings by subject, and compares, for every subject, every quantity and every
column (each locomotion condition, all transitions together, the complete experiment), the
assisted strides with the non-assisted strides:

* the samples: strides wholly inside a condition's segments (for a condition), inside any
  transition (for "transitions"), or every stride of the recording (for the complete
  experiment, which also counts the strides that straddle two segments or lie outside them);
* outliers removed per quantity before any pooling, judged within each segment of each
  recording (each condition, each transition, and the strides outside every segment): values
  outside ``[Q1 − 3·IQR, Q3 + 3·IQR]`` of that segment's strides
  (:func:`nmbc.analysis.metrics.segment_inliers`), so that a stride of a demanding condition is
  not called an outlier of the complete experiment;
* change in % from the means of all remaining strides
  (:func:`nmbc.analysis.stats.percent_change`);
* the test: :func:`nmbc.analysis.stats.compare_samples` for conditions and the complete
  experiment, :func:`nmbc.analysis.stats.mixed_model_test` for the transitions;
* significance at the Bonferroni threshold ``alpha / k`` with ``k`` = number of conditions + 1
  for the transitions (the paper: 0.05 / 7 ≈ 0.007); the complete experiment is marked at the same
  threshold (the paper does not mark it).

The block ``ALL`` pools the strides of every subject (each stride weighs the same) for the
summary figures.

Strides are not independent (successive strides of a session are correlated; all strides of a
subject share that subject), so the stride-level tests answer a within-subject question. With
several subjects the analysis also gives the paper's between-subject view
(:class:`BetweenSubjects`, for the EMG and torque quantities): per-subject means of each
condition, the change of the mean over subjects (each subject weighs the same), the paired test
of the per-subject means (:func:`nmbc.analysis.stats.compare_samples` with ``paired=True``)
(which marks significance at the same Bonferroni threshold) and, from 3 subjects, a mixed
model over all strides with the subject as the group
(:func:`nmbc.analysis.stats.mixed_model_test`, ``value ~ assisted``, random intercept and
random slope per subject, no intercept-only fallback). A mixed model that does not converge is
flagged, with no p value.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from nmbc._records import check_fields, field_error, param
from nmbc.analysis.metrics import CycleData, GaitOptions, cycle_data
from nmbc.analysis.recording import WalkingRecording
from nmbc.analysis.stats import (
    MIXED,
    TestOutcome,
    bonferroni_threshold,
    compare_samples,
    mixed_model_test,
    percent_change,
)
from nmbc.errors import DataError, MissingExtraError

__all__ = [
    "ALL",
    "Analysis",
    "AnalysisOptions",
    "BetweenSubjects",
    "Column",
    "Comparison",
    "analyze",
    "between_subjects",
]

log = logging.getLogger(__name__)

ALL = "all subjects"
TRANSITIONS = "transitions"
COMPLETE = "complete experiment"
UNTESTED = frozenset({"torque_exo", "peak_exo"})


@dataclass(frozen=True)
class AnalysisOptions:
    """Settings of the analysis.

    Attributes
    ----------
    gait
        Segmentation settings.
    outlier_k
        Outlier fence factor (values outside ``[Q1 − k·IQR, Q3 + k·IQR]`` are removed).
    alpha
        Family-wise significance level before the Bonferroni correction.
    alpha_assumptions
        Level of the Shapiro–Wilk and Levene tests.

    Raises
    ------
    ConfigError
        On construction, naming the setting out of its range.
    """

    gait: GaitOptions = field(default_factory=GaitOptions)
    outlier_k: float = param(3.0, gt=0.0)
    alpha: float = param(0.05, gt=0.0, lt=1.0)
    alpha_assumptions: float = param(0.05, gt=0.0, lt=1.0)

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.gait, GaitOptions):
            raise field_error(self, "gait", "must be a GaitOptions")


@dataclass(frozen=True)
class Column:
    """A column of Table 1: a condition, the transitions, or the complete experiment."""

    label: str
    kind: str  # "condition" | "transitions" | "complete"


@dataclass(frozen=True)
class Comparison:
    """Assisted vs non-assisted for one subject, quantity and column.

    Attributes
    ----------
    subject, quantity, column
        What is compared (``subject`` may be :data:`ALL`).
    n_assisted, n_non_assisted
        Strides used (after outlier removal).
    outliers_assisted, outliers_non_assisted
        Strides removed as outliers.
    mean_assisted, mean_non_assisted, sd_assisted, sd_non_assisted
        Of the per-stride values, in the quantity's unit.
    change_percent
        ``100·(mean_assisted − mean_non_assisted)/|mean_non_assisted|``.
    outcome
        The test (``None`` when one condition has no strides, and for the exoskeleton torque
        and peak assistance, which are zero by design without assistance).
    threshold
        Bonferroni-corrected significance level.
    significant
        ``p < threshold``.
    """

    subject: str
    quantity: str
    column: str
    n_assisted: int
    n_non_assisted: int
    outliers_assisted: int
    outliers_non_assisted: int
    mean_assisted: float
    mean_non_assisted: float
    sd_assisted: float
    sd_non_assisted: float
    change_percent: float
    outcome: TestOutcome | None
    threshold: float
    significant: bool


#: Quantities given the between-subject view (with the EMG channels: what the report tests).
BETWEEN_QUANTITIES = ("torque_biological", "torque_total")
#: Fewest subjects for the between-subject mixed model.
MIN_MIXED_SUBJECTS = 3


@dataclass(frozen=True)
class BetweenSubjects:
    """Assisted vs non-assisted across subjects, for one quantity and column.

    Attributes
    ----------
    quantity, column
        What is compared.
    subjects
        Subjects with strides of both conditions in the column.
    mean_assisted, mean_non_assisted
        Per-subject means of the strides (outliers removed), in ``subjects`` order.
    n_strides
        Strides used, all subjects.
    change_percent
        ``100·(m_a − m_n)/|m_n|`` with ``m`` the mean over subjects of the per-subject means
        (each subject weighs the same).
    paired
        The paired chain on the per-subject means (its ``effect``: the mean per-subject
        difference with its t interval, and d_z).
    mixed
        Mixed model over the strides with the subject as the group (its ``effect``: β1 with its
        Wald interval; not fitted, ``p_value`` nan, with fewer than
        :data:`MIN_MIXED_SUBJECTS` subjects), or ``None`` without the ``stats`` extra.
    threshold
        Bonferroni-corrected level.
    significant
        The paired test of the per-subject means gives ``p < threshold`` (the inference across
        subjects; the mixed model is reported beside it).
    """

    quantity: str
    column: str
    subjects: tuple[str, ...]
    mean_assisted: tuple[float, ...]
    mean_non_assisted: tuple[float, ...]
    n_strides: int
    change_percent: float
    paired: TestOutcome
    mixed: TestOutcome | None
    threshold: float
    significant: bool

    @property
    def subject_changes(self) -> tuple[float, ...]:
        """Each subject's change in % (its own means)."""
        return tuple(
            percent_change(np.array([a]), np.array([b]))
            for a, b in zip(self.mean_assisted, self.mean_non_assisted, strict=True)
        )


@dataclass
class Analysis:
    """Everything the report shows.

    Attributes
    ----------
    options
        The settings used.
    cycles
        Per-recording stride data, in the order given.
    subjects
        Subject identifiers in order of first appearance.
    support_ratio
        Subject → support ratio of the assisted session (0–1).
    columns
        Table 1 columns: conditions in order of first appearance, then transitions and the
        complete experiment.
    quantities
        Quantities compared, in display order.
    comparisons
        Keyed by ``(subject, quantity, column label)``.
    family_size, threshold
        Bonferroni family size and corrected level.
    between
        With several subjects, the between-subject view keyed by ``(quantity, column label)``
        (empty for one subject).
    """

    options: AnalysisOptions
    cycles: list[CycleData]
    subjects: list[str]
    support_ratio: dict[str, float]
    columns: list[Column]
    quantities: list[str]
    comparisons: dict[tuple[str, str, str], Comparison]
    family_size: int
    threshold: float
    between: dict[tuple[str, str], BetweenSubjects] = field(default_factory=dict)

    def get(self, subject: str, quantity: str, column: str) -> Comparison | None:
        """The comparison, or ``None`` if it was not made."""
        return self.comparisons.get((subject, quantity, column))

    @property
    def emg_channels(self) -> list[str]:
        """EMG quantities (``emg:soleus``...) in display order."""
        return [q for q in self.quantities if q.startswith("emg:")]


_EMG_ORDER = ("med_gas", "lat_gas", "soleus", "tib_ant")


def _quantity_order(keys: set[str]) -> list[str]:
    emg = sorted(
        (k for k in keys if k.startswith("emg:")),
        key=lambda k: (_EMG_ORDER.index(k[4:]) if k[4:] in _EMG_ORDER else 99, k),
    )
    fixed = [
        k
        for k in (
            "torque_biological",
            "torque_exo",
            "torque_total",
            "peak_exo",
            "angle:ankle_angle",
            "angle:knee_angle",
        )
        if k in keys
    ]
    return emg + fixed


def _mask(cd: CycleData, col: Column) -> np.ndarray:
    if col.kind == "complete":
        return np.ones(cd.n_strides, dtype=bool)
    if col.kind == "transitions":
        return cd.kind == "transition"
    return (cd.kind == "condition") & (cd.segment == col.label)


def _sample(
    cds: Sequence[CycleData], quantity: str, col: Column
) -> tuple[np.ndarray, np.ndarray, int]:
    """Kept values, their groups (subject/segment) and the number of outliers removed."""
    vals, groups, removed = [], [], 0
    for cd in cds:
        if quantity not in cd.rms:
            continue
        m = _mask(cd, col)
        keep = m & cd.inliers[quantity]
        removed += int(m.sum() - keep.sum())
        vals.append(cd.rms[quantity][keep])
        groups.append(np.array([f"{cd.subject}/{s}" for s in cd.segment[keep]], dtype=object))
    if not vals:
        return np.empty(0), np.empty(0, dtype=object), 0
    return np.concatenate(vals), np.concatenate(groups), removed


def _compare(
    subject: str,
    quantity: str,
    col: Column,
    assisted: Sequence[CycleData],
    non_assisted: Sequence[CycleData],
    opt: AnalysisOptions,
    threshold: float,
    pooled: bool,
) -> Comparison | None:
    a_in, ga, ra = _sample(assisted, quantity, col)
    b_in, gb, rb = _sample(non_assisted, quantity, col)
    if a_in.size + ra == 0 and b_in.size + rb == 0:
        return None
    outcome: TestOutcome | None = None
    # The exoskeleton torque is zero by design without assistance: its change needs no test.
    if a_in.size and b_in.size and quantity not in UNTESTED:
        if col.kind == "transitions":
            groups = np.concatenate([ga, gb])
            if not pooled:  # one subject: the transition label alone
                groups = np.array([g.split("/", 1)[1] for g in groups], dtype=object)
            outcome = mixed_model_test(
                np.concatenate([a_in, b_in]),
                np.concatenate([np.ones(a_in.size, bool), np.zeros(b_in.size, bool)]),
                groups,
            )
        else:
            outcome = compare_samples(a_in, b_in, alpha_assumptions=opt.alpha_assumptions)
    p = outcome.p_value if outcome else float("nan")
    nan = float("nan")
    return Comparison(
        subject=subject,
        quantity=quantity,
        column=col.label,
        n_assisted=int(a_in.size),
        n_non_assisted=int(b_in.size),
        outliers_assisted=ra,
        outliers_non_assisted=rb,
        mean_assisted=float(a_in.mean()) if a_in.size else nan,
        mean_non_assisted=float(b_in.mean()) if b_in.size else nan,
        sd_assisted=float(a_in.std(ddof=1)) if a_in.size > 1 else nan,
        sd_non_assisted=float(b_in.std(ddof=1)) if b_in.size > 1 else nan,
        change_percent=percent_change(a_in, b_in),
        outcome=outcome,
        threshold=threshold,
        significant=bool(np.isfinite(p) and p < threshold),
    )


def between_subjects(
    cds: Sequence[CycleData], quantity: str, col: Column, threshold: float
) -> BetweenSubjects | None:
    """The between-subject view of one quantity and column (see the module docstring), or
    ``None`` when fewer than two subjects have strides of both conditions in it."""
    subjects: list[str] = []
    for cd in cds:
        if cd.subject not in subjects:
            subjects.append(cd.subject)
    used, ma, mn = [], [], []
    vals, flags, groups = [], [], []
    for s in subjects:
        a, _, _ = _sample([c for c in cds if c.subject == s and c.exo_condition == "assisted"],
                          quantity, col)  # fmt: skip
        b, _, _ = _sample(
            [c for c in cds if c.subject == s and c.exo_condition == "non-assisted"], quantity, col
        )
        if a.size == 0 or b.size == 0:
            continue
        used.append(s)
        ma.append(float(a.mean()))
        mn.append(float(b.mean()))
        vals += [a, b]
        flags += [np.ones(a.size, bool), np.zeros(b.size, bool)]
        groups += [np.full(a.size + b.size, s, dtype=object)]
    if len(used) < 2:
        return None
    paired = compare_samples(np.array(ma), np.array(mn), paired=True)
    mixed: TestOutcome | None
    if len(used) < MIN_MIXED_SUBJECTS:
        # Two groups cannot estimate a between-subject variance: such fits end on the boundary
        # (the strides pooled as if independent) or with an indefinite Hessian.
        mixed = TestOutcome(
            MIXED, math.nan, math.nan,
            note=f"{len(used)} subjects: a mixed model with the subject as the group needs at "
            f"least {MIN_MIXED_SUBJECTS}",
        )  # fmt: skip
    else:
        try:
            # The random slope is the point: subjects respond differently, and the question
            # is the mean response across them. No intercept-only fallback (see stats).
            mixed = mixed_model_test(
                np.concatenate(vals), np.concatenate(flags), np.concatenate(groups),
                random_slope=True, group_name="subject", intercept_fallback=False,
            )  # fmt: skip
        except MissingExtraError:
            mixed = None
    p = paired.p_value
    return BetweenSubjects(
        quantity=quantity,
        column=col.label,
        subjects=tuple(used),
        mean_assisted=tuple(ma),
        mean_non_assisted=tuple(mn),
        n_strides=int(sum(v.size for v in vals)),
        change_percent=percent_change(np.array(ma), np.array(mn)),
        paired=paired,
        mixed=mixed,
        threshold=threshold,
        significant=bool(np.isfinite(p) and p < threshold),
    )


def analyze(
    recordings: Sequence[WalkingRecording], options: AnalysisOptions | None = None
) -> Analysis:
    """Run the chain on recordings of one or more subjects (see the module docstring).

    Raises
    ------
    DataError
        If a subject lacks an assisted or a non-assisted recording.
    """
    opt = options or AnalysisOptions()
    if not recordings:
        raise DataError("no recording to analyse")
    cds = [cycle_data(r, opt.gait, opt.outlier_k) for r in recordings]
    subjects: list[str] = []
    for r in recordings:
        if r.subject not in subjects:
            subjects.append(r.subject)
    support: dict[str, float] = {}
    for s in subjects:
        conds = {r.exo_condition for r in recordings if r.subject == s}
        missing = {"assisted", "non-assisted"} - conds
        if missing:
            names = ", ".join(str(r.path) for r in recordings if r.subject == s)
            raise DataError(
                f"subject '{s}' has no {' or '.join(sorted(missing))} recording "
                f"(given: {names}); the analysis compares the two exoskeleton conditions"
            )
        ratios = {
            r.meta.support_ratio
            for r in recordings
            if r.subject == s and r.exo_condition == "assisted"
        }
        if len(ratios) > 1:
            log.warning(
                "subject %s: assisted recordings with different support ratios %s",
                s,
                sorted(ratios),
            )
        support[s] = float(np.mean(sorted(ratios)))
    labels: list[str] = []
    has_transitions = False
    for r in recordings:
        for seg in r.segments:
            if seg.kind == "condition" and seg.label not in labels:
                labels.append(seg.label)
            has_transitions |= seg.kind == "transition"
    columns = [Column(lab, "condition") for lab in labels]
    if has_transitions:
        columns.append(Column(TRANSITIONS, "transitions"))
    columns.append(Column(COMPLETE, "complete"))
    family = max(1, len(labels) + (1 if has_transitions else 0))
    threshold = bonferroni_threshold(opt.alpha, family)
    keys: set[str] = set()
    for cd in cds:
        keys |= {k for k in cd.rms if not k.startswith("force:")}
    quantities = _quantity_order(keys)
    comparisons: dict[tuple[str, str, str], Comparison] = {}
    blocks = [(s, [cd for cd in cds if cd.subject == s], False) for s in subjects]
    if len(subjects) > 1:
        blocks.append((ALL, cds, True))
    for subject, group, pooled in blocks:
        a = [cd for cd in group if cd.exo_condition == "assisted"]
        b = [cd for cd in group if cd.exo_condition == "non-assisted"]
        for q in quantities:
            for col in columns:
                c = _compare(subject, q, col, a, b, opt, threshold, pooled)
                if c is not None:
                    comparisons[(subject, q, col.label)] = c
    between: dict[tuple[str, str], BetweenSubjects] = {}
    if len(subjects) > 1:
        for q in quantities:
            if not (q in BETWEEN_QUANTITIES or q.startswith("emg:")):
                continue
            for col in columns:
                bs = between_subjects(cds, q, col, threshold)
                if bs is not None:
                    between[(q, col.label)] = bs
    return Analysis(
        options=opt,
        cycles=cds,
        subjects=subjects,
        support_ratio=support,
        columns=columns,
        quantities=quantities,
        comparisons=comparisons,
        family_size=family,
        threshold=threshold,
        between=between,
    )
