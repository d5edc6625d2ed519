"""Parameter records are validated on construction; errors name the record's field and value."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from nmbc._records import check_fields, field_error, param
from nmbc.analysis import AnalysisOptions, GaitOptions
from nmbc.emg.quality import QualitySettings
from nmbc.errors import ConfigError


@dataclass(frozen=True)
class _Example:
    rate: float = param(100.0, gt=0.0)
    share: float = param(0.5, ge=0.0, le=1.0)
    count: int = param(3, ge=1, integer=True)
    mode: str = param("a", choices=("a", "b"))
    rail: float | None = param(None, gt=0.0)
    lengths: tuple[float, ...] = param((0.1, 0.2), gt=0.0)

    def __post_init__(self) -> None:
        check_fields(self, element_names=("soleus_r", "gasmed_r"))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rate": 0.0}, "_Example parameter 'rate' must be a finite number > 0, got 0.0"),
        ({"rate": math.nan}, "'rate' must be a finite number > 0, got nan"),
        ({"rate": math.inf}, "'rate' must be a finite number > 0, got inf"),
        ({"rate": "100"}, "'rate' must be a finite number > 0, got '100'"),
        ({"rate": True}, "'rate' must be a finite number > 0, got True"),
        ({"share": 1.5}, "'share' must be a finite number ≥ 0 and ≤ 1, got 1.5"),
        ({"count": 2.0}, "'count' must be an integer ≥ 1, got 2.0"),
        ({"count": 0}, "'count' must be an integer ≥ 1, got 0"),
        ({"mode": "c"}, "'mode' must be one of 'a', 'b', got 'c'"),
        ({"rail": -1.0}, "'rail' must be a finite number > 0, got -1.0"),
        ({"lengths": np.array([0.1, -0.2])}, "'lengths' must be a finite number > 0, got -0.2 at "
         "'gasmed_r'"),
    ],
)  # fmt: skip
def test_each_rule_refuses_naming_field_rule_and_value(kwargs, message) -> None:
    with pytest.raises(ConfigError) as err:
        _Example(**kwargs)
    assert message in str(err.value)


def test_values_inside_the_rules_are_kept_and_replace_validates_again() -> None:
    r = _Example(rate=1e-9, share=1.0, count=np.int64(7), mode="b", rail=2.0)
    assert (r.rate, r.share, r.count, r.mode, r.rail) == (1e-9, 1.0, 7, "b", 2.0)
    with pytest.raises(ConfigError, match="'share'"):
        dataclasses.replace(r, share=-0.1)


def test_a_record_may_name_itself_and_check_fields_against_each_other() -> None:
    @dataclass(frozen=True)
    class Span:
        _label: ClassVar[str] = "span setting"
        lo: float = param(0.0, ge=0.0)
        hi: float = param(1.0, ge=0.0)

        def __post_init__(self) -> None:
            check_fields(self)
            if self.hi <= self.lo:
                raise field_error(self, "hi", f"must be > lo ({self.lo})")

    with pytest.raises(ConfigError, match=r"^span setting 'hi' must be > lo \(2.0\), got 1.0$"):
        Span(lo=2.0)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: QualitySettings(window_s=-0.05), "window_s"),
        (lambda: QualitySettings(mains_prominence=1.0), "mains_prominence"),
        (lambda: GaitOptions(flexion="up"), "flexion"),
        (lambda: GaitOptions(min_stride_s=2.0, max_stride_s=1.0), "max_stride_s"),
        (lambda: GaitOptions(n_points=1), "n_points"),
        (lambda: AnalysisOptions(outlier_k=-3.0), "outlier_k"),
        (lambda: AnalysisOptions(alpha=0.0), "alpha"),
        (lambda: AnalysisOptions(alpha_assumptions=math.nan), "alpha_assumptions"),
    ],
)
def test_the_records_of_emg_and_analysis_refuse_bad_settings_by_name(make, field) -> None:
    # Before issue 18 these were accepted (a reversed stride window, alpha 0: nothing is ever
    # significant) or refused only when used.
    with pytest.raises(ConfigError, match=f"'{field}'"):
        make()
