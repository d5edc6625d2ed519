"""OpenSim's reference moment arms (``nmbc.geometry.reference``) against a hand derivation.

``biart`` of the test leg runs straight from a ground point to a shank point over two pin joints
about z, so its length and −dL/dq follow from planar kinematics written out here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

osim = pytest.importorskip("opensim")

from nmbc.geometry.reference import GEOMETRIC_STEP, opensim_reference  # noqa: E402
from nmbc.io.osim import PoseSetter, load_model  # noqa: E402

G = np.array([-0.05, 1.05])  # biart's ground point
V = np.array([-0.03, 0.1 - 0.2])  # its shank point relative to the knee's shank frame
HIP_RANGE, KNEE_RANGE = (-0.6, 1.6), (-2.0, 0.15)


def _rot(t: float) -> np.ndarray:
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def _drot(t: float) -> np.ndarray:
    return np.array([[-np.sin(t), -np.cos(t)], [np.cos(t), -np.sin(t)]])


def biart(h: float, k: float) -> tuple[float, float, float]:
    """Length and −dL/dhip, −dL/dknee of the test leg's ``biart`` (m)."""
    inner = np.array([0.0, -0.4]) + _rot(k) @ V
    p = np.array([0.0, 1.0]) + _rot(h) @ inner
    d = p - G
    length = float(np.hypot(*d))
    dp_dh = _drot(h) @ inner
    dp_dk = _rot(h) @ (_drot(k) @ V)
    return length, -float(d @ dp_dh) / length, -float(d @ dp_dk) / length


def test_geometric_moment_arms_match_the_derivation(test_leg: Path) -> None:
    model, state = load_model(test_leg, unclamp=True)
    setter = PoseSetter(model, state, ["hip_flex", "knee_ang"], {"ankle_ang": 0.0, "toe_ang": 0.0})
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(*HIP_RANGE, 30), rng.uniform(*KNEE_RANGE, 30)])
    # Poses at the range ends (one-sided differences) and next to a declared break.
    poses = np.vstack([poses, [HIP_RANGE[1], -1.0], [0.3, KNEE_RANGE[0] + 1e-5], [0.2, -0.9]])
    breaks = {(0, 1): [-0.9 - GEOMETRIC_STEP / 2]}  # just below the last pose's knee
    ref = opensim_reference(
        setter, [model.getMuscles().get("biart")], poses, [HIP_RANGE, KNEE_RANGE],
        [GEOMETRIC_STEP, GEOMETRIC_STEP], breaks, effective=True,
    )  # fmt: skip
    want = np.array([biart(h, k) for h, k in poses])
    np.testing.assert_allclose(ref.lengths[:, 0], want[:, 0], atol=1e-12)
    central = slice(0, 30)
    np.testing.assert_allclose(ref.geometric[central, 0, :], want[central, 1:], atol=1e-9)
    # One-sided (first order) at the ends and beside the break: h/2·L'' ≈ 1e-5 m at most.
    np.testing.assert_allclose(ref.geometric[30:, 0, :], want[30:, 1:], atol=2e-5)
    # computeMomentArm of a plain path agrees with −dL/dq here.
    np.testing.assert_allclose(ref.effective[:, 0, :], want[:, 1:], atol=1e-6)


def test_no_difference_across_a_jump(test_leg: Path) -> None:
    # gastro's length jumps where its conditional point switches on (knee ≈ −0.9): a central
    # difference straddling it is metres per radian; declared as a break, the step stays on the
    # pose's own side.
    from nmbc.io.osim import path_switches

    model, state = load_model(test_leg, unclamp=True)
    held = {"hip_flex": 0.0, "toe_ang": 0.0}
    ((switch, _),) = path_switches(model, state, "gastro", "knee_ang", -2.0, 0.15,
                                   {**held, "ankle_ang": 0.0})  # fmt: skip
    setter = PoseSetter(model, state, ["knee_ang", "ankle_ang"], held)
    poses = np.array([[switch + 3e-5, 0.1], [switch - 3e-5, 0.1], [switch + 3e-3, 0.1],
                      [switch - 3e-3, 0.1]])  # fmt: skip
    args = (setter, [model.getMuscles().get("gastro")], poses, [KNEE_RANGE, (-0.7, 0.6)],
            [GEOMETRIC_STEP, GEOMETRIC_STEP])  # fmt: skip
    naive = opensim_reference(*args).geometric[:, 0, 0]
    sided = opensim_reference(*args, {(0, 0): [switch]}).geometric[:, 0, 0]
    assert abs(naive[0]) > 0.5 and abs(naive[1]) > 0.5  # the jump over 2e-4 rad
    assert sided[0] == pytest.approx(sided[2], abs=2e-4)  # same branch, 3e-3 rad apart
    assert sided[1] == pytest.approx(sided[3], abs=2e-4)
