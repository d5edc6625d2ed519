"""The muscle's kernel API for other packages (``@jit`` code and the model's Python call these).

Other packages never import :mod:`nmbc.muscle._kernels`. The arrays are the packed ones of
:meth:`nmbc.muscle.mtu.MuscleTendonParams.packed`, :meth:`nmbc.muscle.mtu.MuscleTendonOptions.
packed` and :meth:`nmbc.muscle.curves.CurveSet.packed`, read by name through
:mod:`nmbc.muscle.mtu` (``parameter_row``, ``option``, ``setting``, ``output_row``):

* ``unit_activation(time, u, P, m, mode, out)``: muscle ``m``'s activation over a trial, and
  ``activation_mode(opts)``, its ``mode``; ``activation_trajectory(time, u, shape, c1, c2,
  delay, mode, out)`` with the parameters given; ``activations(time, u, P, mode, out)``: every
  muscle's;
* ``muscle_trajectory(...)``: one unit's forces and fibre states over a trial;
  ``estimate_muscles(...)``: every unit's; ``optimal_fiber_length(prm)``: the optimal fibre
  length (m) of one unit's parameter column;
* ``emg_floor(time, x, rise, out)``: the running EMG floor of one channel;
* ``model_step(...)`` and ``commit(...)``: a streaming frame of the whole model on its blocks
  (:mod:`nmbc.model._layout`) and the commit of a tentative one.
"""

from nmbc.muscle._kernels import _activation_mode as activation_mode
from nmbc.muscle._kernels import _activation_trajectory as activation_trajectory
from nmbc.muscle._kernels import _activations as activations
from nmbc.muscle._kernels import _commit as commit
from nmbc.muscle._kernels import _emg_floor as emg_floor
from nmbc.muscle._kernels import _estimate_muscles as estimate_muscles
from nmbc.muscle._kernels import _model_step as model_step
from nmbc.muscle._kernels import _muscle_trajectory as muscle_trajectory
from nmbc.muscle._kernels import _optimal_fiber_length as optimal_fiber_length
from nmbc.muscle._kernels import _unit_activation as unit_activation

__all__ = [
    "activation_mode",
    "activation_trajectory",
    "activations",
    "commit",
    "emg_floor",
    "estimate_muscles",
    "model_step",
    "muscle_trajectory",
    "optimal_fiber_length",
    "unit_activation",
]
