"""The muscle's kernel API for other packages' kernels (``@jit`` code calls these directly).

Other packages never import :mod:`nmbc.muscle._kernels`; a kernel that simulates muscles
inside its own compiled loop (calibration's objective) calls these, with the packed arrays of
:meth:`nmbc.muscle.mtu.MuscleTendonParams.packed`, :meth:`nmbc.muscle.mtu.MuscleTendonOptions.
packed` and :meth:`nmbc.muscle.curves.CurveSet.packed`:

* ``unit_activation(time, u, P, m, mode, out)``: muscle ``m``'s activation over a trial;
* ``activation_mode(opts)``: the ``mode`` argument of the above;
* ``muscle_trajectory(...)``: one unit's forces and fibre states over a trial;
* ``optimal_fiber_length(prm)``: the optimal fibre length (m) of one unit's parameter column.
"""

from nmbc.muscle._kernels import _activation_mode as activation_mode
from nmbc.muscle._kernels import _muscle_trajectory as muscle_trajectory
from nmbc.muscle._kernels import _optimal_fiber_length as optimal_fiber_length
from nmbc.muscle._kernels import _unit_activation as unit_activation

__all__ = ["activation_mode", "muscle_trajectory", "optimal_fiber_length", "unit_activation"]
