"""The muscle kernels' per-muscle data, defined once and read by name.

The kernels of :mod:`nmbc.muscle._kernels` keep one muscle per column of small float and int
matrices (parameters, solver settings, options, state, outputs); this module says which row is
what. Each block is a numpy structured dtype whose field order is the row order:

* :data:`PARAMETERS`: ``P[n_parameters, n_muscles]``, SI units, pennation in rad;
* :data:`OPTIONS`: ``opts[n_options]`` (int64), the model's switches;
* :data:`SETTINGS`: ``sets[n_settings]``, the solver's settings;
* :data:`STATE`: ``S[n_state, n_muscles]``, the committed per-muscle state of a stream;
* :data:`RING`: ``ring[n_ring]`` (int64), the counters of a stream's ring buffers;
* :data:`OUTPUTS`: ``out[n_outputs, n_muscles]``, a streaming frame's per-muscle outputs;
* :data:`TRACE`: one muscle's trace of past fibre lengths (CEINMS-RT's velocity).

The kernels turn the names into row numbers once, at import (private to their file); every
other module uses the names: :func:`row`, :func:`size`, and the packing helpers of
:mod:`nmbc.muscle.mtu` (``pack_*``, ``set_parameter``, ...). :class:`Status` holds the bits a
kernel's status is made of.
"""

from __future__ import annotations

import enum

import numpy as np

__all__ = [
    "OPTIONS",
    "OUTPUTS",
    "PARAMETERS",
    "RING",
    "SETTINGS",
    "STATE",
    "TRACE",
    "Status",
    "row",
    "size",
]


def _floats(*names: str) -> np.dtype:
    return np.dtype([(n, np.float64) for n in names])


def _ints(*names: str) -> np.dtype:
    return np.dtype([(n, np.int64) for n in names])


#: Per-muscle parameters (rows of ``P``); the names are :class:`~nmbc.muscle.mtu.
#: MuscleTendonParams`' fields.
PARAMETERS = _floats(
    "max_isometric_force",  # N
    "optimal_fiber_length",  # m
    "tendon_slack_length",  # m
    "pennation_angle",  # at the optimal fibre length, rad
    "damping",  # normalised damping coefficient
    "shape_factor",  # activation shape factor A (−3 < A < 0)
    "strength",  # scales F_max
    "c1",  # neural recursion coefficient C1
    "c2",  # neural recursion coefficient C2
    "delay",  # electromechanical delay, s
    # tendon strain at F_max (compliance): the curve is read at ε · ε_ref / this
    "tendon_strain_at_fmax",
)

#: The model's switches (int64).
OPTIONS = _ints(
    "tendon",  # 0 stiff, 1 elastic (equilibrium by Brent)
    "tendon_curve",  # 0 analytic (appendix), 1 the tendon row of the curves
    "ceinms",  # 0 nmbc, 1 CEINMS-RT's fibre velocity, thickness and force recomputation
    "activation",  # 0 exponential only, 1 CEINMS's second-order neural recursion first
    "stiffness",  # 1: compute the MTU stiffness (else NaN)
)

#: The solver's settings.
SETTINGS = _floats(
    # L_opt(a) = L_opt (shift (1 - a) + 1)  (CEINMS percentageChange)
    "fiber_length_shift",
    "max_contraction_velocity",  # L_opt/s (normalises and clamps the velocity)
    "tolerance",  # Brent's absolute tolerance on the fibre length, m
    "bracket_low",  # bracket low end, × L_opt
    "bracket_high",  # bracket high end, × L_opt
)

#: The committed per-muscle state of a stream (rows of ``S``).
STATE = _floats(
    "fiber_length",  # committed fibre length, m
    "has_frame",  # 1 once a frame has been committed
    "excitation_1",  # neural excitation one frame back (recursion)
    "excitation_2",  # neural excitation two frames back
    "fiber_velocity",  # committed fibre velocity, m/s
)

#: Counters of a stream's ring buffers (int64).
RING = _ints(
    "trace_count",  # fibre-length trace points held (CEINMS-RT's velocity)
    "delay_count",  # excitation history samples held
    "delay_head",  # index of the newest excitation sample
)

#: A streaming frame's per-muscle outputs (rows of ``out``).
OUTPUTS = _floats(
    "force",  # N
    "activation",
    "excitation",
    "fiber_length",  # m
    "fiber_velocity",  # m/s
    "tendon_strain",
    "pennation_angle",  # rad
    "stiffness",  # N/m
    "status",  # the Status bits, as a float
)


#: One muscle's trace of its last fibre lengths, m: CEINMS-RT differentiates a spline through
#: the last 15 (its CircularVector's DEFAULT_MAX_SIZE).
TRACE = np.dtype((np.float64, (15,)))


class Status(enum.IntFlag):
    """Bits of a muscle kernel's status (0: fine)."""

    OK = 0
    NO_BRACKET = 1  # the force residual has the same sign at both bracket ends
    NO_CONVERGENCE = 2  # Brent's iteration limit reached
    INVALID = 4  # non-finite input (length, activation, time step)
    SHORT = 8  # MTU shorter than tendon slack length: fibre cannot fit, force 0


def row(block: np.dtype, name: str) -> int:
    """The row (or element) of field ``name`` in ``block`` (one of this module's dtypes).

    Raises
    ------
    KeyError
        ``name`` is not a field of ``block`` (the message lists the fields).
    """
    names = block.names or ()
    if name not in names:
        raise KeyError(f"{name!r} is not one of {', '.join(names)}")
    return names.index(name)


def size(block: np.dtype) -> int:
    """Rows (elements) of ``block``."""
    return len(block.names or ())
