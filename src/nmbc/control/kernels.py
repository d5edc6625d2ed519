"""The control package's kernel API for other packages (``@jit`` code calls these directly).

Other packages never import :mod:`nmbc.control._kernels`; the runtime's compiled command loop
and its actuator tick call these, on the records of :mod:`nmbc.control._kernels` built by
:mod:`nmbc.control.assistance` and :mod:`nmbc.control.controller`:

* ``assistance_step(params, state, torque, age)``, ``assistance_trip(state)``,
  ``assistance_reset(state)``: one side's assistance per tick (``AssistanceFault`` codes);
* ``assistance_sides(params, state, biological, age, out)``: every side at once (Python path);
* ``closed_loop_tick(...)``: the series elastic actuator's controller and plant, one tick;
* ``CONTROLLER``, ``CONTROLLER_STATE``, ``PLANT``: the records that tick takes;
* ``simulate(...)``: a whole closed-loop run of the actuator over a command sequence (the
  virtual demo).
"""

from nmbc.control._kernels import CONTROLLER, CONTROLLER_STATE, PLANT, AssistanceFault
from nmbc.control._kernels import _assistance_reset as assistance_reset
from nmbc.control._kernels import _assistance_sides as assistance_sides
from nmbc.control._kernels import _assistance_step as assistance_step
from nmbc.control._kernels import _assistance_trip as assistance_trip
from nmbc.control._kernels import _closed_loop_tick as closed_loop_tick
from nmbc.control._kernels import _simulate as simulate

__all__ = [
    "CONTROLLER",
    "CONTROLLER_STATE",
    "PLANT",
    "AssistanceFault",
    "assistance_reset",
    "assistance_sides",
    "assistance_step",
    "assistance_trip",
    "closed_loop_tick",
    "simulate",
]
