"""The model's kernel API for other packages' kernels (``@jit`` code calls these directly).

Other packages never import :mod:`nmbc.model._kernels`; the runtime's compiled command loop
calls ``frame`` (one committed or tentative frame of the whole model: geometry at the pose,
then the muscles) on the buffers of
:meth:`nmbc.model.stepper.ModelStepper.compiled_parts` (layout in :mod:`nmbc.model._layout`).
"""

from nmbc.model._kernels import _frame as frame

__all__ = ["frame"]
