"""A small OpenSim model built with OpenSim's API for the geometry tests (opensim extra).

``test_leg``: ground → thigh (``hip_flex``) → shank (``knee_ang``) → foot (``ankle_ang``) → toes
(``toe_ang``), plus a patella body whose ``patella_ang`` is coupled to the knee by a
CoordinateCouplerConstraint (patella = 0.1·knee² + 0.6·knee). Muscles:

- ``quad``  thigh → patella → shank: crosses the knee only through the coupled patella;
- ``biart`` ground → shank: crosses hip and knee;
- ``gastro`` thigh → ConditionalPathPoint (active for knee in [−0.9, 0.15]) → foot: knee and
  ankle, its length jumps where the point switches;
- ``mover`` thigh → MovingPathPoint on the shank (its insertion, x a SimmSpline of the knee with
  knots 0.002 rad apart, like gait2392's patellar tendon). OpenSim's ``computeMomentArm`` equals
  −dL/dq for a moving insertion; for a moving point in the middle of a path it does not (it
  misses part of the point's motion), so the test model avoids that;
- ``long``  ground → thigh → shank → foot → toes: four coordinates.
"""

from __future__ import annotations

from pathlib import Path

import pytest


def _build(osim, path: Path) -> Path:
    m = osim.Model()
    m.setName("nmbc_test_leg")
    g = m.getGround()

    def body(name, mass=1.0):
        b = osim.Body(name, mass, osim.Vec3(0), osim.Inertia(0.01, 0.01, 0.01))
        m.addBody(b)
        return b

    thigh, shank, patella, foot, toes = (
        body("thigh"),
        body("shank"),
        body("patella", 0.1),
        body("foot"),
        body("toes", 0.2),
    )

    def pin(name, parent, ploc, child, cloc, cname, lo, hi, default=0.0):
        j = osim.PinJoint(
            name, parent, osim.Vec3(*ploc), osim.Vec3(0), child, osim.Vec3(*cloc), osim.Vec3(0)
        )
        c = j.updCoordinate()
        c.setName(cname)
        c.setRangeMin(lo)
        c.setRangeMax(hi)
        c.setDefaultValue(default)
        m.addJoint(j)
        return j

    pin("hip", g, (0, 1.0, 0), thigh, (0, 0.2, 0), "hip_flex", -0.6, 1.6)
    pin("knee", thigh, (0, -0.2, 0), shank, (0, 0.2, 0), "knee_ang", -2.0, 0.15)
    pin("patellofemoral", thigh, (0.05, -0.18, 0), patella, (0, 0.02, 0), "patella_ang", -3.0, 3.0)
    pin("ankle", shank, (0, -0.2, 0), foot, (-0.05, 0.02, 0), "ankle_ang", -0.7, 0.6)
    pin("mtp", foot, (0.15, -0.02, 0), toes, (0, 0, 0), "toe_ang", -0.5, 0.8)
    # Patella-like coordinate follows the knee: patella_ang = 0.6·knee_ang + 0.1·knee_ang².
    cc = osim.CoordinateCouplerConstraint()
    cc.setName("patella_coupler")
    names = osim.ArrayStr()
    names.append("knee_ang")
    cc.setIndependentCoordinateNames(names)
    cc.setDependentCoordinateName("patella_ang")
    coef = osim.Vector(3, 0.0)
    coef.set(0, 0.1)
    coef.set(1, 0.6)
    coef.set(2, 0.0)
    cc.setFunction(osim.PolynomialFunction(coef))
    m.addConstraint(cc)

    def muscle(name, points):
        mu = osim.Thelen2003Muscle(name, 1000.0, 0.1, 0.2, 0.0)
        for i, (frame, loc) in enumerate(points):
            mu.addNewPathPoint(f"{name}-P{i + 1}", frame, osim.Vec3(*loc))
        m.addForce(mu)
        return mu

    # quad: thigh → patella → shank; crosses the knee only through the patella coupling.
    muscle("quad", [(thigh, (0.04, 0.1, 0)), (patella, (0.02, 0.0, 0)), (shank, (0.04, 0.12, 0))])
    # biart: ground (pelvis) → shank: crosses hip and knee.
    muscle("biart", [(g, (-0.05, 1.05, 0)), (shank, (-0.03, 0.1, 0))])
    # gastro: thigh → (conditional on knee) → foot: crosses knee and ankle, length jumps.
    gas = muscle("gastro", [(thigh, (-0.03, -0.15, 0)), (foot, (-0.07, 0.0, 0))])
    cp = osim.ConditionalPathPoint()
    cp.setName("gastro-cond")
    cp.setParentFrame(thigh)
    cp.set_location(osim.Vec3(-0.045, -0.21, 0))
    cp.setCoordinate(m.getCoordinateSet().get("knee_ang"))
    cp.setRangeMin(-0.9)
    cp.setRangeMax(0.15)
    gas.updGeometryPath().updPathPointSet().insert(1, cp)
    cp.thisown = False  # the path point set owns it now
    # mover: a MovingPathPoint on the shank whose x follows the knee through a spline with knots.
    mov = muscle("mover", [(thigh, (0.03, 0.0, 0))])
    mp = osim.MovingPathPoint()
    mp.setName("mover-moving")
    mp.setParentFrame(shank)
    xs = [-2.0, -1.2, -0.5, 0.0, 0.002, 0.15]
    ys = [0.050, 0.052, 0.054, 0.055, 0.05497, 0.0549]
    sx = osim.SimmSpline()
    for x, y in zip(xs, ys, strict=True):
        sx.addPoint(x, y)
    mp.set_x_location(sx)
    mp.set_y_location(osim.Constant(0.15))
    mp.set_z_location(osim.Constant(0.0))
    kc = m.getCoordinateSet().get("knee_ang")
    mp.setXCoordinate(kc)
    mp.setYCoordinate(kc)
    mp.setZCoordinate(kc)
    mov.updGeometryPath().updPathPointSet().adoptAndAppend(mp)
    mp.thisown = False
    # long: ground → toes, crossing hip, knee, ankle and mtp (a 4-coordinate spline).
    muscle(
        "long",
        [
            (g, (0.06, 1.1, 0)),
            (thigh, (0.06, -0.1, 0)),
            (shank, (0.06, -0.15, 0)),
            (foot, (0.12, 0.03, 0)),
            (toes, (0.04, 0.0, 0)),
        ],
    )
    m.finalizeConnections()
    m.initSystem()
    m.printToXML(str(path))
    return path


@pytest.fixture(scope="session")
def test_leg(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of the test model (.osim), built once per session."""
    osim = pytest.importorskip("opensim")
    osim.Logger.setLevelString("error")
    return _build(osim, tmp_path_factory.mktemp("model") / "test_leg.osim")


@pytest.fixture(scope="session")
def rajagopal_like(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A Rajagopal-style leg (walker knee, coupled patella, clamped coordinates at their
    limits; see geometry_models.py), built once per session with OpenSim's API."""
    osim = pytest.importorskip("opensim")
    osim.Logger.setLevelString("error")
    from geometry_models import build_rajagopal_like

    return build_rajagopal_like(osim, tmp_path_factory.mktemp("rajagopal") / "rajagopal_like.osim")
