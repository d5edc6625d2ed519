"""The streaming model step's data: one definition of its buffers, read by name.

Every input, state and output block of a streaming frame (:func:`nmbc.model._kernels.
_model_step_packed`) lives in one float64 and one int64 array, so a frame is dispatched with a
handful of arguments (numba's dispatch costs about 0.1 µs per argument), the ensemble puts its
members' buffers back to back in two arrays (:mod:`nmbc.model.band_stepper`) and the runtime's
compiled path steps the stepper's own memory. What lies where is defined here only:

* :data:`SIZES`, one record of the dimensions (muscles, mixing inputs, DOFs, ...), stored at
  the start of the int array;
* :class:`ModelBuffers`, the blocks as named arrays, each a view of one of the two arrays,
  whose offsets follow the sizes in the int array's header;
* :func:`allocate` builds the two arrays from a :data:`SIZES` record, :func:`unpack` gives
  the named views, in compiled code (the kernels unpack by name) and in Python (its
  ``py_func``: the same source, so the two cannot disagree).

Offsets in the header are relative to the arrays' start, so slices of larger arrays work
(``ModelStepper.move_buffers``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from nmbc._numba import jit

__all__ = ["SIZES", "ModelBuffers", "allocate", "block_shapes", "unpack", "views"]

#: The dimensions of one model's buffers (each int64).
SIZES = np.dtype(
    [
        ("muscles", np.int64),
        ("inputs", np.int64),  # mixing inputs: EMG channels, then an always-on input if any
        ("dofs", np.int64),
        ("history", np.int64),  # excitation history samples (electromechanical delays)
        ("breaks", np.int64),  # curve break points per curve row
        ("geometry_muscles", np.int64),
        ("coordinates", np.int64),
        ("params", np.int64),  # parameters per muscle (nmbc.muscle.mtu.PARAMETER_NAMES)
        ("settings", np.int64),
        ("options", np.int64),
        ("state_rows", np.int64),  # rows of the committed muscle state
        ("out_rows", np.int64),  # rows of the per-muscle output block
        ("ring", np.int64),  # ring-buffer counters
        ("trace", np.int64),  # fibre-length trace points (CEINMS-RT's velocity)
    ]
)


class ModelBuffers(NamedTuple):
    """The blocks of one model's packed buffers (views; shapes in terms of :data:`SIZES`)."""

    sizes: np.ndarray  # (n_sizes,) int64: the SIZES record's values, in its order
    # float64 blocks, in memory order
    inv_mvc: np.ndarray  # (inputs,) 1 / MVC of each channel (1 for always-on inputs)
    weights: np.ndarray  # (muscles, inputs) input → muscle mixing
    params: np.ndarray  # (params, muscles) muscle-tendon parameters
    settings: np.ndarray  # (settings,) solver settings
    curve_x: np.ndarray  # (4, breaks) curve break points
    curve_coeffs: np.ndarray  # (4, breaks - 1, 4) curve polynomial coefficients
    state: np.ndarray  # (state_rows, muscles) committed muscle state
    new_state: np.ndarray  # (state_rows, muscles) tentative state of the last frame
    hist_u: np.ndarray  # (muscles, history) excitation history
    hist_t: np.ndarray  # (history,) its times, s
    trace_t: np.ndarray  # (trace,) fibre-length trace times, s
    trace_l: np.ndarray  # (muscles, trace) fibre-length trace, m
    scratch: np.ndarray  # (6, trace) the trace slope's scratch
    out: np.ndarray  # (out_rows, muscles) per-muscle outputs of the last frame
    torques: np.ndarray  # (dofs,) joint torques of the last frame, N·m
    lengths: np.ndarray  # (geometry_muscles,) MTU lengths at the frame's pose, m
    moment_arms: np.ndarray  # (geometry_muscles, coordinates) moment arms, m
    floor: np.ndarray  # (6, inputs) EMG floor state (see nmbc.muscle.kernels.model_step)
    # int64 blocks
    options: np.ndarray  # (options,) model options
    curve_sizes: np.ndarray  # (4,) break points used per curve row
    geometry_index: np.ndarray  # (muscles,) geometry row of each muscle
    dof_coord: np.ndarray  # (dofs,) coordinate column of each DOF
    dof_mask: np.ndarray  # (muscles, dofs) which muscles count on each DOF
    ring: np.ndarray  # (ring,) ring-buffer counters
    clip: np.ndarray  # (1,) the excitation clipping bits


_N_SIZES = len(SIZES.names)
_FIELDS = ModelBuffers._fields[1:]
_N_FLOAT = _FIELDS.index("options")
_HEADER = _N_SIZES + len(_FIELDS)
# Header positions (private to this file: the kernels read the buffers through unpack).
_M, _NIN, _NDOF, _K, _NB, _NGEO, _NC, _NP, _NS, _NO, _NST, _NOUT, _NR, _NTR = range(_N_SIZES)


def block_shapes(sizes: np.void) -> dict[str, tuple[int, ...]]:
    """Shape of each block of :class:`ModelBuffers` (not ``sizes``) for a :data:`SIZES` record."""
    s = {name: int(sizes[name]) for name in SIZES.names}
    m, nin, tr = s["muscles"], s["inputs"], s["trace"]
    return {
        "inv_mvc": (nin,), "weights": (m, nin), "params": (s["params"], m),
        "settings": (s["settings"],), "curve_x": (4, s["breaks"]),
        "curve_coeffs": (4, s["breaks"] - 1, 4), "state": (s["state_rows"], m),
        "new_state": (s["state_rows"], m), "hist_u": (m, s["history"]),
        "hist_t": (s["history"],), "trace_t": (tr,), "trace_l": (m, tr), "scratch": (6, tr),
        "out": (s["out_rows"], m), "torques": (s["dofs"],), "lengths": (s["geometry_muscles"],),
        "moment_arms": (s["geometry_muscles"], s["coordinates"]), "floor": (6, nin),
        "options": (s["options"],), "curve_sizes": (4,), "geometry_index": (m,),
        "dof_coord": (s["dofs"],), "dof_mask": (m, s["dofs"]), "ring": (s["ring"],),
        "clip": (1,),
    }  # fmt: skip


def allocate(sizes: np.void) -> tuple[np.ndarray, np.ndarray]:
    """The zeroed float64 and int64 buffers of a model of ``sizes`` (:data:`SIZES`), the int
    one's header filled (the sizes, then each block's offset)."""
    if sizes.dtype != SIZES:
        raise TypeError(f"allocate needs a SIZES record, got {sizes.dtype}")
    shapes = block_shapes(sizes)
    header = np.zeros(_HEADER, dtype=np.int64)
    header[:_N_SIZES] = [int(sizes[name]) for name in SIZES.names]
    off = [0, _HEADER]  # float, int
    for k, name in enumerate(_FIELDS):
        which = 0 if k < _N_FLOAT else 1
        header[_N_SIZES + k] = off[which]
        off[which] += int(np.prod(shapes[name]))
    floats = np.zeros(off[0])
    ints = np.zeros(off[1], dtype=np.int64)
    ints[:_HEADER] = header
    return floats, ints


@jit(inline="always", error_model="numpy")
def unpack(fb, ib):
    """The named blocks of the packed buffers ``fb`` (float64) and ``ib`` (int64)."""
    m = ib[_M]
    nin = ib[_NIN]
    ndof = ib[_NDOF]
    k = ib[_K]
    nb = ib[_NB]
    ngeo = ib[_NGEO]
    nc = ib[_NC]
    ntr = ib[_NTR]
    nst = ib[_NST]
    o = ib[_N_SIZES:_HEADER]  # offsets, in the order of ModelBuffers' fields after sizes
    return ModelBuffers(
        ib[:_N_SIZES],
        fb[o[0] : o[0] + nin],
        fb[o[1] : o[1] + m * nin].reshape((m, nin)),
        fb[o[2] : o[2] + ib[_NP] * m].reshape((ib[_NP], m)),
        fb[o[3] : o[3] + ib[_NS]],
        fb[o[4] : o[4] + 4 * nb].reshape((4, nb)),
        fb[o[5] : o[5] + 4 * (nb - 1) * 4].reshape((4, nb - 1, 4)),
        fb[o[6] : o[6] + nst * m].reshape((nst, m)),
        fb[o[7] : o[7] + nst * m].reshape((nst, m)),
        fb[o[8] : o[8] + m * k].reshape((m, k)),
        fb[o[9] : o[9] + k],
        fb[o[10] : o[10] + ntr],
        fb[o[11] : o[11] + m * ntr].reshape((m, ntr)),
        fb[o[12] : o[12] + 6 * ntr].reshape((6, ntr)),
        fb[o[13] : o[13] + ib[_NOUT] * m].reshape((ib[_NOUT], m)),
        fb[o[14] : o[14] + ndof],
        fb[o[15] : o[15] + ngeo],
        fb[o[16] : o[16] + ngeo * nc].reshape((ngeo, nc)),
        fb[o[17] : o[17] + 6 * nin].reshape((6, nin)),
        ib[o[18] : o[18] + ib[_NO]],
        ib[o[19] : o[19] + 4],
        ib[o[20] : o[20] + m],
        ib[o[21] : o[21] + ndof],
        ib[o[22] : o[22] + m * ndof].reshape((m, ndof)),
        ib[o[23] : o[23] + ib[_NR]],
        ib[o[24] : o[24] + 1],
    )


def views(floats: np.ndarray, ints: np.ndarray) -> ModelBuffers:
    """:func:`unpack` in Python (its own source, without compiling): numpy views of the
    buffers, for the Python side of a stepper."""
    return unpack.py_func(floats, ints)
