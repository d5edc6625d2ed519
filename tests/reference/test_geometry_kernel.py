"""The numba geometry kernel against its slow twin (scipy NdBSpline per pose, geometry_naive)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmbc._numba import jit
from nmbc.geometry import Geometry, evaluate_pose
from nmbc.geometry.file import ModelFile
from nmbc.geometry.geometry import CoordinateRange
from nmbc.geometry.spline import MuscleSpline, SplineAxis
from reference.geometry_naive import naive_evaluate

# Agreement to rounding: lengths are O(0.1 m), coefficients O(1); both sides sum ≤ 4^D terms.
ATOL = 1e-12


def random_geometry(rng: np.random.Generator, dims: list[int], n_coords: int = 5) -> Geometry:
    """Muscles with the given axis counts over random coordinates, breaks, intervals, values."""
    names = [f"q{i}" for i in range(n_coords)]
    ranges = {}
    for n in names:
        lo = rng.uniform(-2, 0)
        ranges[n] = (lo, lo + rng.uniform(0.3, 2.5))
    splines = []
    for k, d in enumerate(dims):
        chosen = sorted(rng.choice(n_coords, size=d, replace=False))
        axes = []
        for c in chosen:
            lo, hi = ranges[names[c]]
            n_breaks = int(rng.integers(0, 3))
            inner = np.sort(rng.uniform(lo + 0.05, hi - 0.05, n_breaks))
            breaks = (lo, *inner.tolist(), hi)
            intervals = tuple(int(v) for v in rng.integers(1, 6, len(breaks) - 1))
            axes.append(SplineAxis(names[c], breaks, intervals))
        shape = tuple(a.n_coefficients for a in axes)
        coef = 0.3 + 0.05 * rng.standard_normal(shape)
        splines.append(MuscleSpline(f"m{k}", tuple(axes), coef))
    used = sorted({a.coordinate for s in splines for a in s.axes}, key=names.index)
    coords = tuple(CoordinateRange(n, *ranges[n]) for n in used)
    return Geometry(tuple(splines), coords, ModelFile(name="random", file="none"))


def poses(rng: np.random.Generator, geo: Geometry, n: int) -> np.ndarray:
    """Random poses: mostly inside, some outside the range, some exactly on breaks and ends."""
    lo = np.array([c.lo for c in geo.coordinates])
    hi = np.array([c.hi for c in geo.coordinates])
    q = lo + (hi - lo) * rng.uniform(-0.15, 1.15, (n, len(lo)))
    specials = {i: set() for i in range(len(lo))}
    for s in geo.splines:
        for a in s.axes:
            specials[geo.coordinate_names.index(a.coordinate)].update(a.breaks)
    for i, vals in specials.items():
        vals = sorted(vals)
        rows = rng.choice(n, size=min(n, 3 * len(vals)), replace=False)
        q[rows, i] = rng.choice(vals, size=rows.size)
    return q


@pytest.mark.parametrize("dims", [[1], [2], [3], [1, 2, 1], [2, 3, 4], [4, 1], [5]])
def test_batch_matches_naive(dims: list[int]) -> None:
    rng = np.random.default_rng(sum(dims) * 7 + len(dims))
    geo = random_geometry(rng, dims)
    q = poses(rng, geo, 60)
    out = geo.evaluate(q)
    lengths, arms, oor = naive_evaluate(geo, q)
    np.testing.assert_allclose(out.lengths, lengths, rtol=0, atol=ATOL)
    np.testing.assert_allclose(out.moment_arms, arms, rtol=0, atol=ATOL * 100)
    np.testing.assert_array_equal(out.out_of_range, oor)
    assert oor.any() and not oor.all()


def test_pose_kernel_matches_naive_and_counts() -> None:
    rng = np.random.default_rng(3)
    geo = random_geometry(rng, [1, 2, 3, 2])
    p = geo.packed()
    q = poses(rng, geo, 40)
    lengths, arms, oor = naive_evaluate(geo, q)
    m, c = len(geo.splines), len(geo.coordinates)
    for f in range(len(q)):
        lo = np.full(m, -1.0)
        ma = np.full((m, c), -1.0)
        flags = np.zeros(m, dtype=np.bool_)
        n_out = evaluate_pose(q[f], *p, lo, ma, flags)
        assert n_out == oor[f].sum()
        np.testing.assert_array_equal(flags, oor[f])
        np.testing.assert_allclose(lo, lengths[f], atol=ATOL)
        np.testing.assert_allclose(ma, arms[f], atol=ATOL * 100)
        assert evaluate_pose(q[f], *p, lo, ma) == n_out  # without the optional flags


@jit(cache=False)
def _user_kernel(qs, muscles, axes, seg_f, seg_i, coefs, lengths, arms):
    # Another stage's compiled code calling the kernel, as the model's streaming step does.
    total = 0.0
    for i in range(qs.shape[0]):
        evaluate_pose(qs[i], muscles, axes, seg_f, seg_i, coefs, lengths[i], arms[i])
        total += lengths[i, 0]
    return total


def test_callable_from_user_jit_code() -> None:
    rng = np.random.default_rng(5)
    geo = random_geometry(rng, [2, 1])
    q = poses(rng, geo, 25)
    lengths = np.empty((len(q), 2))
    arms = np.empty((len(q), 2, len(geo.coordinates)))
    total = _user_kernel(q, *geo.packed(), lengths, arms)
    ref_l, ref_a, _ = naive_evaluate(geo, q)
    np.testing.assert_allclose(lengths, ref_l, atol=ATOL)
    np.testing.assert_allclose(arms, ref_a, atol=ATOL * 100)
    assert total == pytest.approx(ref_l[:, 0].sum(), abs=1e-10)


def test_nan_pose_gives_nan_and_flag() -> None:
    rng = np.random.default_rng(9)
    geo = random_geometry(rng, [2, 1, 3])
    p = geo.packed()
    q = poses(rng, geo, 1)[0]
    q[0] = np.nan
    m, c = len(geo.splines), len(geo.coordinates)
    lengths, arms, flags = np.empty(m), np.empty((m, c)), np.zeros(m, dtype=np.bool_)
    n_out = evaluate_pose(q, *p, lengths, arms, flags)
    ref_l, ref_a, ref_o = naive_evaluate(geo, q[None, :])
    np.testing.assert_array_equal(np.isnan(lengths), np.isnan(ref_l[0]))
    np.testing.assert_array_equal(np.isnan(arms), np.isnan(ref_a[0]))
    np.testing.assert_array_equal(flags, ref_o[0])
    assert n_out == ref_o[0].sum()
    crossing = [k for k, s in enumerate(geo.splines) if geo.coordinate_names[0] in s.coordinates]
    assert crossing and all(np.isnan(lengths[k]) and flags[k] for k in crossing)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    dims=st.lists(st.integers(1, 4), min_size=1, max_size=3),
)
def test_random_geometries_property(seed: int, dims: list[int]) -> None:
    rng = np.random.default_rng(seed)
    geo = random_geometry(rng, dims)
    q = poses(rng, geo, 8)
    out = geo.evaluate(q)
    lengths, arms, oor = naive_evaluate(geo, q)
    np.testing.assert_allclose(out.lengths, lengths, atol=ATOL)
    np.testing.assert_allclose(out.moment_arms, arms, atol=ATOL * 100)
    np.testing.assert_array_equal(out.out_of_range, oor)


def _one_interval_geometry(rng: np.random.Generator, n_axes: int) -> Geometry:
    names = [f"q{i}" for i in range(n_axes)]
    axes = tuple(SplineAxis(n, (-0.5, 0.5), (1,)) for n in names)
    coef = 0.3 + 0.05 * rng.standard_normal((4,) * n_axes)
    coords = tuple(CoordinateRange(n, -0.5, 0.5) for n in names)
    return Geometry((MuscleSpline("m", axes, coef),), coords, ModelFile(name="wide", file="none"))


def test_most_coordinates_a_muscle_may_cross_match_naive() -> None:
    # The kernel's scratch is sized by the muscle's own axis count: the largest allowed agrees.
    from nmbc.geometry.geometry import MAX_COORDINATES

    rng = np.random.default_rng(8)
    geo = _one_interval_geometry(rng, MAX_COORDINATES)
    q = rng.uniform(-0.6, 0.6, (4, MAX_COORDINATES))
    out = geo.evaluate(q)
    lengths, arms, oor = naive_evaluate(geo, q)
    np.testing.assert_allclose(out.lengths, lengths, rtol=0, atol=ATOL)
    np.testing.assert_allclose(out.moment_arms, arms, rtol=0, atol=ATOL * 100)
    np.testing.assert_array_equal(out.out_of_range, oor)


def test_a_muscle_over_too_many_coordinates_is_refused_by_name() -> None:
    from nmbc.errors import DataError
    from nmbc.geometry.geometry import MAX_COORDINATES

    with pytest.raises(DataError, match=f"muscle 'm': at most {MAX_COORDINATES} coordinates"):
        geo = _one_interval_geometry(np.random.default_rng(9), MAX_COORDINATES + 1)
        geo.evaluate(np.zeros((1, MAX_COORDINATES + 1)))
