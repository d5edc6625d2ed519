"""Calibration coordinates: a start value outside its range is moved into it and logged."""

from __future__ import annotations

import logging

import pytest

from nmbc.calibration.parameters import ParameterSpec, resolve_parameters
from nmbc.model.subject import Subject


def _subject(strength: float, shape: float) -> Subject:
    m = {"max_isometric_force": 1000.0, "optimal_fiber_length": 0.05,
         "tendon_slack_length": 0.25, "pennation_angle": 0.2}  # fmt: skip
    return Subject.from_dict({
        "schema_version": 1, "name": "clamp", "geometry": "g.json",
        "dofs": {"ankle_angle_r": ["a", "b"]}, "channels": {"c": ["a", "b"]},
        "muscles": {"a": {**m, "strength": strength, "shape_factor": shape},
                    "b": {**m, "strength": 1.0, "shape_factor": -1.0}},
    })  # fmt: skip


def test_a_start_value_clamped_into_the_range_is_logged(caplog: pytest.LogCaptureFixture) -> None:
    specs = [ParameterSpec("strength", 0.5, 1.5), ParameterSpec("shape_factor", -3.0, -0.001)]
    with caplog.at_level(logging.WARNING, logger="nmbc.calibration.parameters"):
        coords = resolve_parameters(_subject(strength=2.5, shape=0.1), specs)
    by = {c.label: c for c in coords}
    assert by["strength[a]"].start == 1.5 and by["shape_factor[a]"].start == -0.001
    assert by["strength[b]"].start == 1.0  # inside: untouched, not logged
    msgs = [r.getMessage() for r in caplog.records]
    assert any("strength[a]" in m and "2.5" in m and "[0.5, 1.5]" in m and "1.5" in m for m in msgs)
    assert any("shape_factor[a]" in m and "0.1" in m for m in msgs)
    assert not any("[b]" in m for m in msgs)
