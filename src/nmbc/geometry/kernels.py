"""The geometry's kernel API for other packages' kernels (``@jit`` code calls these directly).

Other packages never import :mod:`nmbc.geometry._kernels`; a kernel that evaluates the geometry
inside its own compiled loop (the model's streaming step) calls
:func:`evaluate_pose` from here, with the arrays of :meth:`nmbc.geometry.Geometry.packed`
(layout in :mod:`nmbc.geometry._kernels`).
"""

from nmbc.geometry._kernels import evaluate_pose

__all__ = ["evaluate_pose"]
