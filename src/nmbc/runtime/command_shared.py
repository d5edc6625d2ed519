"""The named records the compiled command path's two threads share (:mod:`nmbc.runtime._command`).

The kernel (:func:`nmbc.runtime._command.command_loop`) and its Python side
(:mod:`nmbc.runtime.compiled`) read and write these by field name; nothing is an integer offset.
All of it lives in one buffer (:func:`new_shared`), each part a record-array view of it:

* :data:`SETTINGS` (one record): what the kernel is told once (period, limits, outlets, ...);
* :data:`STATE` (one record): flags, counters, the published estimate and angles (seqlock);
* :data:`RING_ROW`: one row per tick, kernel → Python (times, command, actuator torque);
* :data:`JOB` + job data: the model's frames, Python → kernel;
* :data:`RESULT` + result torques: the model's estimates, kernel → Python.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "JOB",
    "RESULT",
    "RING_ROW",
    "SETTINGS",
    "STATE",
    "Io",
    "ModelParts",
    "Shared",
    "fields",
    "new_shared",
]

_F, _I = np.float64, np.int64
#: The most commanded DOFs the shared block holds (the length of its per-DOF fields).
_MAX_DOFS = 8

#: What the kernel is told once, before it starts (one record, read-only to it).
SETTINGS = np.dtype(
    [
        ("period", _F),  # tick period, s
        ("spin", _F),  # busy-wait before each deadline, s
        ("limit", _F),  # |command| bound, N·m
        ("max_step", _F),  # rate limit × period, N·m per tick
        ("ramp_limit", _F),  # longest ramp to zero after a stop request, s
        ("jump", _F),  # largest change between two estimates before the gate refuses one, N·m
        ("model_warm", _F),  # warm the model's code this often while waiting, s (0: never)
        ("model_margin", _F),  # no model work closer than this to a deadline, s
        ("command_outlet", _I),  # liblsl outlet handles (0: none, nothing is published)
        ("actuator_outlet", _I),
        ("has_actuator", np.bool_),  # step the simulated actuator
        ("has_model", np.bool_),  # step the model on the queued frames
        ("n_channels", _I),  # a job's excitations (then its angles) in the job data
    ],
    align=True,
)

#: The live state both sides read and write (one record; see the module docstring).
STATE = np.dtype(
    [
        ("seq", _I),  # seqlock of the estimate and angles (odd while the Python side writes)
        ("have_est", _I),
        ("have_ang", _I),
        ("tripped", _I),  # Python → kernel: latch the command to zero
        ("stop", _I),  # Python → kernel: ramp to zero and return
        ("reset", _I),  # Python → kernel: clear the latched faults (the kernel clears it)
        ("fault", _I),  # kernel → Python: 0 or side * 16 + assistance fault code
        ("running", _I),
        ("done", _I),
        ("ticks", _I),
        ("missed", _I),
        ("skipped", _I),
        ("head", _I),  # rows written into the ring so far
        ("push_errors", _I),  # liblsl push calls that returned an error
        ("ts", _I, (2,)),  # the timespec clock_gettime fills (see new_shared)
        ("job_write", _I),  # model frames the Python side has queued (the job ring's head)
        ("job_done", _I),  # model frames the kernel has computed (results in the result ring)
        ("model_fault", _I),  # 0, or the gate's first refusal (a Gate) since a reset
        ("has_last", _I),  # the gate holds a previous estimate (cleared by a reset)
        ("est_time", _F),  # newest input time stamp of the published estimate, s
        ("start", _F),  # time of the first tick, s (written by the kernel)
        ("end", _F),  # time the kernel returned, s
        ("ramp_down", _F),  # stop request → zero command, s
        ("model_time", _F),  # the model's committed time (its steps' dt summed), s
        ("est", _F, (_MAX_DOFS,)),  # estimated biological torque per commanded DOF, N·m
        ("ang", _F, (_MAX_DOFS,)),  # the commanded joints' newest angles, rad
    ],
    align=True,
)

#: One row of the command ring (kernel → Python), one per tick.
RING_ROW = np.dtype(
    [
        ("time", _F),  # publication time, s
        ("tick", _F),  # the tick's work, s
        ("wake", _F),  # wake-up after the deadline, s
        ("latency_input", _F),  # newest input time of an estimate first used now, else NaN
        ("command", _F, (_MAX_DOFS,)),  # N·m per commanded DOF
        ("actuator", _F, (_MAX_DOFS,)),  # measured actuator torque, N·m (NaN: none)
    ],
    align=True,
)

#: A model frame the Python side queues (its excitations and angles: the job data row).
JOB = np.dtype(
    [
        ("t_sample", _F),  # time stamp of the frame's angles, s
        ("dt", _F),  # the frame's step, s
        ("newest", _F),  # newest input time stamp in the frame, s (for the latency)
    ],
    align=True,
)

#: The kernel's result of a job (the torques: the result torques row).
RESULT = np.dtype(
    [
        ("t_sample", _F),
        ("wall", _F),  # the step's wall time, s
        ("cpu", _F),  # the step's CPU time (this thread's), s
        ("n_failed", _I),  # muscles with a non-zero status
        ("n_out", _I),  # coordinates clamped to the geometry's range
        ("gate", _I),  # a nmbc.runtime._command.Gate
        ("done", _F),  # when the estimate was ready (and, if fit, handed to the command), s
        ("newest", _F),  # the job's newest input time
    ],
    align=True,
)

#: Model frames in flight between the two threads.
_N_JOBS = 16


class Shared(NamedTuple):
    """The memory the two threads share, views of one buffer (:func:`new_shared`)."""

    buffer: np.ndarray  # the allocation (int64)
    settings: np.ndarray  # (1,) SETTINGS
    state: np.ndarray  # (1,) STATE
    ring: np.ndarray  # (rows,) RING_ROW
    jobs: np.ndarray  # (n_jobs,) JOB
    job_data: np.ndarray  # (n_jobs, n_channels + n_coordinates): excitations, angles (rad)
    results: np.ndarray  # (n_jobs,) RESULT
    result_torques: np.ndarray  # (n_jobs, model DOFs), N·m


class ModelParts(NamedTuple):
    """The model's own buffers the kernel steps it on (``ModelStepper.compiled_parts``)."""

    g0: np.ndarray  # the per-pose geometry kernel's five arrays
    g1: np.ndarray
    g2: np.ndarray
    g3: np.ndarray
    g4: np.ndarray
    out_of_range: np.ndarray
    floats: np.ndarray  # the packed model state
    ints: np.ndarray
    torques: np.ndarray  # the view of floats a frame writes its joint torques to, N·m
    dof_idx: np.ndarray  # model DOF of each commanded DOF


class Io(NamedTuple):
    """libc's clocks and liblsl's push, callable from compiled code (see clock_functions)."""

    gettime: Any
    nanosleep: Any
    push: Any


def new_shared(rows: int, n_data: int, n_torques: int, n_jobs: int = _N_JOBS) -> Shared:
    """The shared memory of one run: settings, state, a command ring of ``rows`` ticks, and
    ``n_jobs`` model jobs of ``n_data`` values with results of ``n_torques`` torques.

    One allocation on purpose: the kernel passes a pointer into it to ``clock_gettime`` at
    least once per turn of every loop, so the compiler must assume the buffer can change
    there and reloads the flags the Python side sets (and completes the stores it reads),
    rather than keeping them in registers.
    """
    parts = (
        (SETTINGS, (1,)), (STATE, (1,)), (RING_ROW, (rows,)), (JOB, (n_jobs,)),
        (np.dtype(_F), (n_jobs, max(n_data, 1))), (RESULT, (n_jobs,)),
        (np.dtype(_F), (n_jobs, max(n_torques, 1))),
    )  # fmt: skip
    sizes = [dt.itemsize * math.prod(shape) // 8 for dt, shape in parts]  # all 8-byte fields
    buf = np.zeros(sum(sizes), dtype=np.int64)
    views, o = [], 0
    for (dt, shape), size in zip(parts, sizes, strict=True):
        views.append(buf[o : o + size].view(dt).reshape(shape))
        o += size
    shared = Shared(buf, *views)
    shared.state["est_time"] = -math.inf
    ring = shared.ring
    for name in RING_ROW.names:
        ring[name] = math.nan
    return shared


def fields(records: np.ndarray) -> SimpleNamespace:
    """A view of each field of a record array, by name (``fields(shared.state).done[0]``).

    For the Python side's hot loops: reading a field of a structured scalar (``state[0]
    ["done"]``) costs numpy about 1 µs, an element of a field's view about 0.2 µs.
    """
    return SimpleNamespace(**{name: records[name] for name in records.dtype.names})
