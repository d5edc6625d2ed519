"""OpenSim models (``.osim``) through OpenSim's own Python package (the ``opensim`` extra).

Only this package (and the geometry fitting that builds on it) imports :mod:`opensim`; the rest of
nmbc runs without it. Three modules, one job each:

- :mod:`~nmbc.io.osim.model`: loading a model and reading what it declares (coordinates,
  muscles and their parameters, ``nmbc inspect``);
- :mod:`~nmbc.io.osim.pose`: putting the model in a pose with its constraints satisfied
  (:class:`PoseSetter`);
- :mod:`~nmbc.io.osim.paths`: what a muscle's path crosses and where it changes (crossed
  coordinates, conditional path point switches, moving path point knots).

Every public name is importable from ``nmbc.io.osim``.
"""

from nmbc.io.osim.model import (
    CoordinateInfo,
    ModelInfo,
    MuscleInfo,
    ProgressFn,
    clamped_in_file,
    degrees,
    describe_model,
    free_coordinate_names,
    free_coordinates,
    import_opensim,
    load_model,
    motion_type,
    muscle_parameters,
)
from nmbc.io.osim.paths import (
    conditional_path_points,
    crossed_coordinates,
    moving_point_knots,
    path_switches,
)
from nmbc.io.osim.pose import PoseSetter

__all__ = [
    "CoordinateInfo",
    "ModelInfo",
    "MuscleInfo",
    "PoseSetter",
    "ProgressFn",
    "clamped_in_file",
    "conditional_path_points",
    "crossed_coordinates",
    "degrees",
    "describe_model",
    "free_coordinate_names",
    "free_coordinates",
    "import_opensim",
    "load_model",
    "motion_type",
    "moving_point_knots",
    "muscle_parameters",
    "path_switches",
]
