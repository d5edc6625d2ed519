"""Ensemble subjects (schema version 2): several calibrated parameter sets in one file.

References: the members written in are the members read back (every field, every member), a
version-1 file loads unchanged, and bad tables are refused naming the field and the member."""

from __future__ import annotations

import numpy as np
import pytest

from nmbc.errors import ConfigError
from nmbc.model.subject import (
    PARAMETER_FIELDS,
    Subject,
    ensemble_subject,
    load_subject,
    save_subject,
)
from nmbc.virtual.person import generic_subject


def _member(base: Subject, strength: float, vmax: float, delay: float = 0.0) -> Subject:
    raw = base.data.model_dump(exclude_none=True)
    raw["muscles"]["soleus_r"]["strength"] = strength
    raw["muscles"]["tib_ant_r"]["delay"] = delay
    raw["model"]["max_contraction_velocity"] = vmax
    return Subject.from_dict(raw, base.path)


@pytest.fixture(scope="module")
def members() -> list[Subject]:
    g = generic_subject()
    return [_member(g, 1.0, 10.0), _member(g, 1.3, 50.0, 0.02), _member(g, 0.7, 99.0, 0.04)]


def test_members_round_trip_through_the_file(members, tmp_path) -> None:
    ens = ensemble_subject(members, seeds=[4, 5, 6], method="test", info={"trials": ["a"]})
    p = save_subject(ens, tmp_path / "ens.toml")
    text = p.read_text()
    assert text.startswith("schema_version = 2") and "[ensemble.muscles.soleus_r]" in text
    back = load_subject(p)
    assert back.n_members == 3 and back.ensemble.seeds == [4, 5, 6]
    for i, m in enumerate(back.members()):
        assert m.ensemble is None  # a member is an ordinary subject
        want = members[i]
        for f in PARAMETER_FIELDS:
            np.testing.assert_array_equal(getattr(m.params(), f), getattr(want.params(), f))
        assert m.data.model == want.data.model
    # Members as the leading axis of the parameter arrays (the streaming step's layout).
    stack = back.stacked_params()
    assert stack["strength"].shape == (3, len(back.muscle_names))
    j = back.muscle_names.index("soleus_r")
    np.testing.assert_array_equal(stack["strength"][:, j], [1.0, 1.3, 0.7])
    np.testing.assert_array_equal(stack["max_contraction_velocity"], [10.0, 50.0, 99.0])
    # Member 0 is the file's own [muscles]: a reader of one parameter set gets it.
    assert back.data.muscles["soleus_r"].strength == 1.0


def test_a_version_1_file_is_an_ensemble_of_one(members, tmp_path) -> None:
    p = save_subject(members[1], tmp_path / "one.toml")
    assert p.read_text().startswith("schema_version = 1")  # older nmbc still reads it
    s = load_subject(p)
    assert s.ensemble is None and s.n_members == 1 and s.members() == (s,)
    assert s.stacked_params()["strength"].shape == (1, len(s.muscle_names))


def test_a_derived_subject_is_single(members) -> None:
    ens = ensemble_subject(members)
    # Code that rebuilds a subject from its data (new parameters, restricted DOFs) gets one set.
    again = Subject.from_dict(ens.data.model_dump(exclude_none=True), ens.path)
    assert again.ensemble is None
    assert ens.member(0).data == ens.data


def _raw(subjects, change=None):
    ens = ensemble_subject(subjects, seeds=[0, 1, 2])
    raw = ens.data.model_dump(exclude_none=True)
    raw["ensemble"] = ens.ensemble.model_dump()
    for k, v in (change or {}).items():
        raw["ensemble"][k] = v
    return raw


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        ({"seeds": [0, 1]}, r"ensemble.*seeds: expected 3 seeds"),
        ({"muscles": {"soleus_r": {"strength": [1.0, 1.3]}}}, r"soleus_r.strength: expected 3"),
        ({"muscles": {"soleus_r": {"colour": [1, 2, 3]}}}, r"soleus_r.colour: not a muscle"),
        ({"muscles": {"soleus_x": {"strength": [1.0, 1, 1]}}}, r"ensemble.muscles.soleus_x"),
        ({"muscles": {"soleus_r": {"strength": [1.1, 1, 1]}}}, r"strength\[0\] = 1.1 differs"),
        ({"muscles": {"soleus_r": {"strength": [1.0, 1, -2]}}}, r"soleus_r.strength\[2\]"),
        ({"model": {"tendon": [1, 2, 3]}}, r"model.tendon: members may differ only in"),
        ({"members": 0}, r"ensemble.members"),
        (
            {"residual": {"hip_flexion_r": {"probabilities": [0.1, 0.9], "quantiles": [[-1, 1]]}}},
            r"ensemble.residual.hip_flexion_r: not a DOF",
        ),
    ],
)
def test_bad_ensemble_tables_name_the_field(members, change, pattern) -> None:
    with pytest.raises(ConfigError, match=pattern):
        Subject.from_dict(_raw(members, change), "s.toml")


def test_an_ensemble_needs_version_2(members) -> None:
    raw = _raw(members)
    raw["schema_version"] = 1
    with pytest.raises(ConfigError, match=r"s.toml: ensemble: .*needs schema_version = 2"):
        Subject.from_dict(raw, "s.toml")


def test_members_must_differ_only_in_parameters(members) -> None:
    raw = members[1].data.model_dump(exclude_none=True)
    raw["model"]["tendon"] = "stiff"
    other = Subject.from_dict(raw, members[1].path)
    with pytest.raises(ConfigError, match="member 1"):
        ensemble_subject([members[0], other])
    with pytest.raises(ConfigError, match="at least one member"):
        ensemble_subject([])
