"""A Rajagopal-style leg built with OpenSim's API for the geometry tests (opensim extra).

What makes Rajagopal et al. (2016) models hard for a geometry fit, in a small model:

- ``walker_knee_r`` is a ``CustomJoint`` whose translations are ``SimmSpline`` s of
  ``knee_angle_r`` (a coupled knee), range [0°, 120°] with the default 0 **at its lower limit**;
- ``patellofemoral_r`` moves the patella with a dependent ``knee_angle_r_beta``, held equal to
  ``knee_angle_r`` by a ``CoordinateCouplerConstraint``, so every pose must be assembled;
- every coordinate is clamped: OpenSim's assembler then treats the ranges as barriers and moves a
  value at a limit ~1e-5 rad inward (``ankle_angle_r`` −0.872665 → −0.872655), and each assembly
  moves ``knee_angle_r`` (at its limit) by ~1e-5 rad whatever coordinate was set;
- a pelvis with six coordinates, a lumbar joint and an arm, which no leg muscle crosses;
- ``gaslat_r`` wraps over a cylinder on the femoral condyles and has a ``ConditionalPathPoint``
  (active for knee flexion above 45°); ``recfem_r`` and ``vasint_r`` insert on the patella;
- ``mid_r`` runs through a ``MovingPathPoint`` in the middle of its path, where OpenSim's
  ``computeMomentArm`` misses part of the point's motion (about 2 mm off −dL/dq);
- ``kink_r``: a femur point and a tibia point that pass through each other (1 µm apart) at
  57.3° knee flexion: its length has a kink there, which no spline can follow.

Coordinates crossed, by anatomy (what the tests expect): ``recfem_r`` and ``bflh_r`` the three
hip rotations and the knee; ``vasint_r`` the knee (through the coupled patella only);
``gaslat_r`` knee, ankle, subtalar; ``soleus_r``, ``perlong_r``, ``tibant_r`` ankle and subtalar.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: The crossed coordinates by anatomy (see the module docstring).
HIP = ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r")
EXPECTED_CROSSINGS = {
    "recfem_r": (*HIP, "knee_angle_r"),
    "vasint_r": ("knee_angle_r",),
    "bflh_r": (*HIP, "knee_angle_r"),
    "gaslat_r": ("knee_angle_r", "ankle_angle_r", "subtalar_angle_r"),
    "soleus_r": ("ankle_angle_r", "subtalar_angle_r"),
    "perlong_r": ("ankle_angle_r", "subtalar_angle_r"),
    "tibant_r": ("ankle_angle_r", "subtalar_angle_r"),
    "mid_r": ("knee_angle_r",),
    "kink_r": ("knee_angle_r",),
}
#: Where kink_r's two points meet (rad of knee flexion).
KINK_AT = 1.0

KNEE_X = (0.0, 0.174533, 0.349066, 0.698132, 1.0472, 1.39626, 1.74533, 2.0944)


def build_rajagopal_like(osim: Any, path: Path) -> Path:
    """Build the model and write it to ``path`` (an ``.osim`` file)."""
    m = osim.Model()
    m.setName("rajagopal_like")
    g = m.getGround()

    def body(name: str, mass: float = 1.0) -> Any:
        b = osim.Body(name, mass, osim.Vec3(0), osim.Inertia(0.01, 0.01, 0.01))
        m.addBody(b)
        return b

    pelvis, femur, patella, tibia, talus, calcn, toes, torso, humerus = (
        body(n)
        for n in (
            "pelvis", "femur_r", "patella_r", "tibia_r", "talus_r", "calcn_r", "toes_r",
            "torso", "humerus_r",
        )
    )  # fmt: skip

    def spline(ys: tuple[float, ...]) -> Any:
        s = osim.SimmSpline()
        for x, y in zip(KNEE_X, ys, strict=True):
            s.addPoint(x, y)
        return s

    x_, y_, z_ = (1, 0, 0), (0, 1, 0), (0, 0, 1)

    def custom(name, parent, ploc, child, axes) -> Any:
        # axes: six (coordinate or None, axis, function or None): rotations 1-3, translations 1-3.
        st = osim.SpatialTransform()
        for i, (cname, axis, fn) in enumerate(axes):
            ta = st.updTransformAxis(i)
            ta.setAxis(osim.Vec3(*axis))
            if cname is None:
                ta.set_function(osim.Constant(0.0))
            else:
                names = osim.ArrayStr()
                names.append(cname)
                ta.setCoordinateNames(names)
                ta.set_function(fn if fn is not None else osim.LinearFunction(1.0, 0.0))
        j = osim.CustomJoint(
            name, parent, osim.Vec3(*ploc), osim.Vec3(0), child, osim.Vec3(0), osim.Vec3(0), st
        )
        m.addJoint(j)
        return j

    rot3 = lambda a, b, c: [(a, z_, None), (b, x_, None), (c, y_, None)]  # noqa: E731
    none3 = [(None, x_, None), (None, y_, None), (None, z_, None)]
    translations = [("pelvis_tx", x_, None), ("pelvis_ty", y_, None), ("pelvis_tz", z_, None)]
    custom("ground_pelvis", g, (0, 0, 0), pelvis,
           [*rot3("pelvis_tilt", "pelvis_list", "pelvis_rotation"), *translations])  # fmt: skip
    custom("hip_r", pelvis, (-0.056, -0.078, 0.077), femur, rot3(*HIP) + none3)
    # The walker knee: flexion about −z, the tibia translating with the knee angle.
    custom("walker_knee_r", femur, (-0.004, -0.404, 0.0), tibia, [
        ("knee_angle_r", (0, 0, -1), None),
        ("knee_angle_r", x_, spline((0, 0.02, 0.04, 0.06, 0.07, 0.075, 0.078, 0.08))),
        (None, y_, None),
        ("knee_angle_r", x_, spline((0, -0.002, -0.004, -0.007, -0.009, -0.01, -0.01, -0.009))),
        ("knee_angle_r", y_, spline((0, 0.0005, 0.001, 0.003, 0.005, 0.006, 0.007, 0.0075))),
        (None, z_, None),
    ])  # fmt: skip
    custom("patellofemoral_r", femur, (0.02, -0.38, 0.0), patella, [
        ("knee_angle_r_beta", z_, spline((0.17, 0.1, 0, -0.2, -0.4, -0.6, -0.8, -1.0))),
        (None, x_, None),
        (None, y_, None),
        ("knee_angle_r_beta", x_, spline((0.055, 0.05, 0.04, 0.02, 0.0, -0.015, -0.025, -0.03))),
        ("knee_angle_r_beta", y_, spline((0, -0.01, -0.02, -0.035, -0.045, -0.05, -0.055, -0.06))),
        (None, z_, None),
    ])  # fmt: skip

    def pin(name, parent, ploc, child, cname, orient=(0.0, 0.0, 0.0)) -> Any:
        j = osim.PinJoint(
            name, parent, osim.Vec3(*ploc), osim.Vec3(*orient), child, osim.Vec3(0),
            osim.Vec3(*orient),
        )  # fmt: skip
        j.updCoordinate().setName(cname)
        m.addJoint(j)
        return j

    pin("ankle_r", tibia, (-0.01, -0.40, 0), talus, "ankle_angle_r")
    pin("subtalar_r", talus, (-0.049, -0.042, 0.008), calcn, "subtalar_angle_r",
        (-1.76818999, 0.906223, 1.8196))  # fmt: skip
    pin("mtp_r", calcn, (0.179, -0.002, 0.001), toes, "mtp_angle_r")
    custom("back", pelvis, (-0.1, 0.08, 0), torso,
           rot3("lumbar_extension", "lumbar_bending", "lumbar_rotation") + none3)  # fmt: skip
    pin("acromial_r", torso, (0.003, 0.37, 0.17), humerus, "arm_flex_r")

    cs = m.getCoordinateSet()

    def limits(name: str, lo: float, hi: float, default: float = 0.0) -> None:
        c = cs.get(name)
        c.setRangeMin(lo)
        c.setRangeMax(hi)
        c.setDefaultValue(default)
        c.setDefaultClamped(True)

    for n in ("pelvis_tilt", "pelvis_list", "pelvis_rotation"):
        limits(n, -1.5708, 1.5708)
    for n in ("pelvis_tx", "pelvis_ty", "pelvis_tz"):
        limits(n, -5.0, 5.0)
    limits("pelvis_ty", -5.0, 5.0, 0.95)
    limits("hip_flexion_r", -0.5236, 2.0944)
    limits("hip_adduction_r", -0.8727, 0.5236)
    limits("hip_rotation_r", -0.6981, 0.6981)
    limits("knee_angle_r", 0.0, 2.0944)  # default 0: at its lower limit, as in Rajagopal's model
    limits("knee_angle_r_beta", 0.0, 2.0944)
    limits("ankle_angle_r", -0.872665, 0.698132)
    limits("subtalar_angle_r", -0.349066, 0.349066)
    limits("mtp_angle_r", -0.523599, 0.523599)
    for n in ("lumbar_extension", "lumbar_bending", "lumbar_rotation"):
        limits(n, -1.5708, 1.5708)
    limits("arm_flex_r", -1.5708, 1.5708)

    cc = osim.CoordinateCouplerConstraint()
    cc.setName("patellofemoral_knee_angle_r_con")
    names = osim.ArrayStr()
    names.append("knee_angle_r")
    cc.setIndependentCoordinateNames(names)
    cc.setDependentCoordinateName("knee_angle_r_beta")
    cc.setFunction(osim.LinearFunction(1.0, 0.0))
    m.addConstraint(cc)

    condyles = osim.WrapCylinder()
    condyles.setName("Gastroc_at_Condyles_r")
    condyles.set_radius(0.025)
    condyles.set_length(0.1)
    condyles.set_translation(osim.Vec3(-0.005, -0.41, 0.0))
    condyles.set_quadrant("-x")
    femur.addWrapObject(condyles)

    def muscle(name: str, points) -> Any:
        mu = osim.Millard2012EquilibriumMuscle(name, 1000.0, 0.1, 0.2, 0.0)
        for i, (frame, loc) in enumerate(points):
            mu.addNewPathPoint(f"{name}-P{i + 1}", frame, osim.Vec3(*loc))
        m.addForce(mu)
        return mu

    muscle("recfem_r", [(pelvis, (-0.024, -0.03, 0.097)), (femur, (0.034, -0.40, 0.005)),
                        (patella, (0.012, 0.04, 0.0))])  # fmt: skip
    muscle("vasint_r", [(femur, (0.029, -0.19, 0.031)), (femur, (0.034, -0.40, 0.005)),
                        (patella, (0.006, 0.04, 0.0))])  # fmt: skip
    muscle("bflh_r", [(pelvis, (-0.12, -0.10, 0.07)), (tibia, (-0.03, -0.03, 0.03))])
    gas = muscle("gaslat_r", [(femur, (-0.003, -0.38, 0.027)), (calcn, (0.0, 0.03, -0.005))])
    cp = osim.ConditionalPathPoint()
    cp.setName("gaslat_r-P2")
    cp.setParentFrame(femur)
    cp.set_location(osim.Vec3(-0.025, -0.40, 0.025))
    cp.setCoordinate(cs.get("knee_angle_r"))
    cp.setRangeMin(0.7854)
    cp.setRangeMax(2.0944)
    gas.updGeometryPath().updPathPointSet().insert(1, cp)
    cp.thisown = False  # the path point set owns it now
    gas.updGeometryPath().addPathWrap(condyles)
    muscle("soleus_r", [(tibia, (-0.0024, -0.153, 0.007)), (calcn, (0.0, 0.03, -0.005))])
    muscle("perlong_r", [(tibia, (0.0005, -0.05, 0.036)), (tibia, (-0.0207, -0.39, 0.0286)),
                         (calcn, (0.0438, 0.023, 0.0221)),
                         (calcn, (0.1203, 0.0085, -0.0184))])  # fmt: skip
    muscle("tibant_r", [(tibia, (0.0179, -0.16, 0.0115)), (tibia, (0.0329, -0.39, -0.0177)),
                        (calcn, (0.1166, 0.0178, -0.0305))])  # fmt: skip
    mid = muscle("mid_r", [(femur, (0.03, -0.15, 0.0))])
    mp = osim.MovingPathPoint()
    mp.setName("mid_r-moving")
    mp.setParentFrame(femur)
    sx = osim.SimmSpline()
    for x, y in zip((0, 0.5, 1.0, 1.5, 2.0944), (0.045, 0.05, 0.06, 0.065, 0.07), strict=True):
        sx.addPoint(x, y)
    mp.set_x_location(sx)
    mp.set_y_location(osim.Constant(-0.39))
    mp.set_z_location(osim.Constant(0.0))
    knee = cs.get("knee_angle_r")
    mp.setXCoordinate(knee)
    mp.setYCoordinate(knee)
    mp.setZCoordinate(knee)
    mid.updGeometryPath().updPathPointSet().adoptAndAppend(mp)
    mp.thisown = False
    mid.addNewPathPoint("mid_r-P3", tibia, osim.Vec3(0.04, -0.05, 0.0))
    m.finalizeConnections()
    state = m.initSystem()
    # kink_r: the tibia point is where the femur point is at KINK_AT (1 µm aside).
    on_femur = osim.Vec3(0.026, -0.404, 0.0)
    knee.setValue(state, KINK_AT, True)
    m.realizePosition(state)
    at = femur.findStationLocationInAnotherFrame(state, on_femur, tibia)
    muscle("kink_r", [(femur, (0.026, -0.404, 0.0)),
                      (tibia, (at.get(0), at.get(1), at.get(2) + 1e-6))])  # fmt: skip
    m.finalizeConnections()
    m.initSystem()
    m.printToXML(str(path))
    return path
