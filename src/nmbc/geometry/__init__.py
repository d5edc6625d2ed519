"""Musculoskeletal geometry: B-spline muscle-tendon lengths and moment arms.

:class:`Geometry` evaluates lengths and moment arms (``r = −∂L/∂q``) from a geometry file with
no OpenSim installed, vectorised over a whole trial or per pose through the numba kernel
:func:`~nmbc.geometry._kernels.evaluate_pose`. :func:`fit_geometry` and :func:`check_geometry`
(``opensim`` extra) make a file from an ``.osim`` model and compare it with OpenSim.
Names are imported on first use (OpenSim only by the fit and the check).
"""

from nmbc._lazy import exports

__getattr__, __dir__, __all__ = exports(
    globals(),
    {
        "._kernels": ("evaluate_pose",),
        ".check": ("CheckReport", "check_geometry"),
        ".fit": ("fit_geometry",),
        ".geometry": ("CoordinateRange", "Geometry", "GeometryOutput", "PackedGeometry"),
        ".spline": ("MuscleSpline", "SplineAxis"),
    },
)
