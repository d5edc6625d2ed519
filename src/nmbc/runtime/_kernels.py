"""Kernels of the runtime's Python side: the safety monitor's per-sample checks, the simulated
actuator's tick, and the recordings' checksums (kernel API of ``nmbc.runtime``).

:func:`_check_chunk` runs, for every row of a chunk of an input stream, the checks that
:class:`nmbc.runtime.safety.SafetyMonitor` needs on every sample: increasing time stamps, gaps
on a regular stream, non-finite values, angle ranges, EMG at full scale and EMG flat lines. It
writes per-row flags and per-channel status; the Python side only turns flagged rows into
faults, which is rare. Its slow twin is ``tests/reference/runtime_reference.py``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from nmbc._numba import jit
from nmbc.control import _kernels as ck

# Row flags (bitmask) and per-channel status bits.
F_TIMESTAMPS = 1
F_DROPPED = 2
F_NONFINITE = 4
F_ANGLE = 8
F_SATURATED = 16
F_FLAT = 32

KIND_OTHER = 0
KIND_EMG = 1
KIND_ANGLES = 2

# state[]: last time stamp (nan before the first), whether a previous finite row exists.
S_LAST_TIME = 0
S_HAS_PREV = 1
S_N = 2

# Durations are differences of large time stamps (~1e3–1e6 s): allow for their rounding.
EPS = 1e-7


@jit
def _check_chunk(
    values: np.ndarray,
    timestamps: np.ndarray,
    kind: int,
    period: float,
    gap_limit: float,
    low: np.ndarray,
    high: np.ndarray,
    full_scale: float,
    saturation_s: float,
    flat_s: float,
    flat_tolerance: float,
    state: np.ndarray,
    prev: np.ndarray,
    run_start: np.ndarray,
    sat_start: np.ndarray,
    flags: np.ndarray,
    aux: np.ndarray,
    status: np.ndarray,
) -> int:
    """Check ``values`` ``(n, k)`` stamped ``timestamps`` ``(n,)``; returns the flagged rows.

    Parameters
    ----------
    kind
        ``KIND_OTHER``, ``KIND_EMG`` (saturation and flat line) or ``KIND_ANGLES`` (ranges).
    period
        Nominal sample period in s, 0 for an irregular stream (no gap check).
    gap_limit
        A gap trips when ``dt / period - 1`` (samples missing) exceeds this.
    low, high
        Per channel range (angles).
    full_scale
        EMG full scale; ``|x| >= 0.98 full_scale`` counts as saturated; ``<= 0`` disables.
    saturation_s, flat_s, flat_tolerance
        Saturation and flat-line durations (s) and the change counted as none.
    state, prev, run_start, sat_start
        Carried between calls (see ``S_*``; ``prev``: last finite row; ``run_start``: start of
        the current flat run per channel; ``sat_start``: start of the current full-scale run,
        nan when not at full scale).
    flags, aux, status
        Outputs per row: flag bits; ``aux[i, 0]`` samples missing before row ``i``,
        ``aux[i, 1]`` first non-finite channel; ``status[i, c]`` the channel bits
        (``F_ANGLE``, ``F_SATURATED``, ``F_FLAT``).
    """
    n, k = values.shape
    n_flagged = 0
    for i in range(n):
        f = 0
        t = timestamps[i]
        aux[i, 0] = 0.0
        aux[i, 1] = -1.0
        for c in range(k):
            status[i, c] = 0
        last = state[S_LAST_TIME]
        if last == last:
            dt = t - last
            if not dt > 0.0:
                f |= F_TIMESTAMPS
            elif period > 0.0:
                missing = dt / period - 1.0
                if missing > gap_limit:
                    f |= F_DROPPED
                    m = float(round(missing))
                    aux[i, 0] = m if m >= 1.0 else 1.0
        if math.isfinite(t):
            state[S_LAST_TIME] = t
        bad = -1
        for c in range(k):
            if not math.isfinite(values[i, c]):
                bad = c
                break
        if bad >= 0:
            f |= F_NONFINITE
            aux[i, 1] = bad
            flags[i] = f
            n_flagged += 1
            continue
        if kind == KIND_ANGLES:
            for c in range(k):
                v = values[i, c]
                if v < low[c] or v > high[c]:
                    status[i, c] = F_ANGLE
                    f |= F_ANGLE
        elif kind == KIND_EMG:
            first = state[S_HAS_PREV] == 0.0
            for c in range(k):
                v = values[i, c]
                if first:
                    run_start[c] = t
                    sat_start[c] = np.nan
                sat = False
                if full_scale > 0.0:
                    if abs(v) >= 0.98 * full_scale:
                        if sat_start[c] != sat_start[c]:
                            sat_start[c] = t
                        sat = t - sat_start[c] >= saturation_s - EPS
                    else:
                        sat_start[c] = np.nan
                if not first and abs(v - prev[c]) > flat_tolerance:
                    run_start[c] = t
                flat = (t - run_start[c] >= flat_s - EPS) and not sat
                if sat:
                    status[i, c] |= F_SATURATED
                    f |= F_SATURATED
                if flat:
                    status[i, c] |= F_FLAT
                    f |= F_FLAT
        for c in range(k):
            prev[c] = values[i, c]
        state[S_HAS_PREV] = 1.0
        flags[i] = f
        if f:
            n_flagged += 1
    return n_flagged


@jit
def _check_excitations(
    values: np.ndarray,
    timestamps: np.ndarray,
    max_excitation: float,
    saturation_s: float,
    sat_start: np.ndarray,
    status: np.ndarray,
) -> int:
    """Excitations above ``max_excitation`` for ``saturation_s``; returns rows with any."""
    n, k = values.shape
    n_flagged = 0
    for i in range(n):
        t = timestamps[i]
        any_sat = False
        for c in range(k):
            status[i, c] = 0
            if values[i, c] > max_excitation:
                if sat_start[c] != sat_start[c]:
                    sat_start[c] = t
                if t - sat_start[c] >= saturation_s - EPS:
                    status[i, c] = F_SATURATED
                    any_sat = True
            else:
                sat_start[c] = np.nan
        if any_sat:
            n_flagged += 1
    return n_flagged


def warm_up() -> None:
    """Compile (or load from the cache) both kernels now, not at the first sample of a run."""
    x = np.zeros((1, 1))
    t = np.zeros(1)
    one = np.zeros(1)
    _check_chunk(
        x,
        t,
        KIND_EMG,
        0.001,
        0.5,
        one - 1.0,
        one + 1.0,
        1.0,
        0.02,
        0.25,
        0.0,
        np.array([np.nan, 0.0]),
        np.zeros(1),
        np.zeros(1),
        np.full(1, np.nan),
        np.zeros(1, dtype=np.int64),
        np.zeros((1, 2)),
        np.zeros((1, 1), dtype=np.int64),
    )
    _check_excitations(x, t, 2.0, 0.02, np.full(1, np.nan), np.zeros((1, 1), dtype=np.int64))


# ---- the simulated actuator (nmbc.runtime.actuator) ------------------------------------------
# ai[]: whether the first frame was seen, ticks left to the target, ticks since the newest
# frame, frame intervals seen.
AI_HAS_Q0 = 0
AI_REMAINING = 1
AI_SINCE_FRAME = 2
AI_N_INTERVALS = 3


@jit
def _load_position(angles, q0, rel, target, pos, inc, intervals, ai):
    """The load angle (rad, relative to the first frame) this tick, moving linearly to each new
    frame over the median frame interval (``intervals``, ticks). Updates ``pos``."""
    n = angles.shape[0]
    if ai[AI_HAS_Q0] == 0:
        for i in range(n):
            q0[i] = angles[i]
        ai[AI_HAS_Q0] = 1
    new_frame = False
    for i in range(n):
        r = angles[i] - q0[i]
        rel[i] = r
        if r != target[i]:
            new_frame = True
    if new_frame:
        if ai[AI_SINCE_FRAME] > 0:
            intervals[ai[AI_N_INTERVALS] % intervals.shape[0]] = ai[AI_SINCE_FRAME]
            ai[AI_N_INTERVALS] += 1
        m = min(ai[AI_N_INTERVALS], intervals.shape[0])
        ticks = 1
        if m > 0:
            ticks = int(np.rint(np.median(intervals[:m])))
        ai[AI_REMAINING] = max(ticks, 1)
        for i in range(n):
            target[i] = rel[i]
            inc[i] = (target[i] - pos[i]) / ai[AI_REMAINING]
        ai[AI_SINCE_FRAME] = 0
    ai[AI_SINCE_FRAME] += 1
    if ai[AI_REMAINING] > 1:
        for i in range(n):
            pos[i] += inc[i]
        ai[AI_REMAINING] -= 1
    else:
        for i in range(n):
            pos[i] = target[i]
        ai[AI_REMAINING] = 0


@jit
def _actuator_tick(c_p, c_s, p_pp, p_ad, p_bd, p_cbar, p_dbar, p_x, p_pending, p_out, p_theta,
                   fs, q0, rel, target, pos, inc, intervals, ai, command, angles, out):  # fmt: skip
    """One tick of every side's controller and simulated SEA (rows of the ``c_*``/``p_*``
    arrays, ``nmbc.control._kernels``' layouts), the load moving to ``angles`` (rad) as
    :func:`_load_position` says; ``out`` receives the measured spring torques (N·m)."""
    _load_position(angles, q0, rel, target, pos, inc, intervals, ai)
    for k in range(command.shape[0]):
        v = (pos[k] - p_theta[k]) * fs
        out[k] = ck._closed_loop_tick(
            c_p[k], c_s[k], p_pp[k], p_ad[k], p_bd[k], p_cbar[k], p_dbar[k], p_x[k],
            p_pending[k], command[k], v, p_out[k],
        )  # fmt: skip
        p_theta[k] = pos[k]


class Actuator(NamedTuple):
    """The simulated actuator's state the compiled command path steps (the arguments of
    :func:`_actuator_tick` but the command and the angles; ``SimulatedActuator.
    compiled_parts``)."""

    c_p: np.ndarray
    c_s: np.ndarray
    p_pp: np.ndarray
    p_ad: np.ndarray
    p_bd: np.ndarray
    p_cbar: np.ndarray
    p_dbar: np.ndarray
    p_x: np.ndarray
    p_pending: np.ndarray
    p_out: np.ndarray
    p_theta: np.ndarray
    fs: float
    q0: np.ndarray
    rel: np.ndarray
    target: np.ndarray
    pos: np.ndarray
    inc: np.ndarray
    intervals: np.ndarray
    ai: np.ndarray
    out: np.ndarray  # the measured spring torques, N·m


def idle_actuator(n: int) -> Actuator:
    """A typed placeholder :class:`Actuator` of ``n`` sides for a run without one (the
    compiled command path never steps it)."""
    z1, z2 = np.zeros((n, 1)), np.zeros((n, 2, 2))
    return Actuator(
        np.zeros(n, ck.CONTROLLER), np.zeros(n, ck.CONTROLLER_STATE), np.zeros(n, ck.PLANT),
        z2, z2.copy(), z2.copy(), z2.copy(), np.zeros((n, 2)), z1.copy(), np.zeros((n, 3)),
        np.zeros(n), 1.0, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
        np.zeros(8), np.zeros(4, dtype=np.int64), np.zeros(n),
    )  # fmt: skip


@jit(inline="always")
def _actuator_step(a, command, angles):
    """:func:`_actuator_tick` on an :class:`Actuator`."""
    _actuator_tick(
        a.c_p, a.c_s, a.p_pp, a.p_ad, a.p_bd, a.p_cbar, a.p_dbar, a.p_x, a.p_pending, a.p_out,
        a.p_theta, a.fs, a.q0, a.rel, a.target, a.pos, a.inc, a.intervals, a.ai, command,
        angles, a.out,
    )  # fmt: skip


def _crc_tables() -> np.ndarray:
    """zlib's CRC-32 tables for slicing by 8 (reflected polynomial 0xEDB88320), ``(8, 256)``.

    Row 0 is the byte-wise table; row k advances a byte's contribution by k more bytes.
    """
    t = np.zeros((8, 256), dtype=np.uint32)
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
        t[0, i] = c
    for i in range(256):
        for k in range(1, 8):
            t[k, i] = (t[k - 1, i] >> 8) ^ t[0, t[k - 1, i] & 0xFF]
    return t


CRC_TABLES = _crc_tables()


@jit
def _crc32_rows(rows, n_bytes, tables, out):
    """``zlib.crc32`` of the first ``n_bytes`` of each row of a ``(n, size)`` uint8 array.

    The recording reader checks every record's checksum with it: one Python call of
    ``zlib.crc32`` per record took 1-2 µs (18 s for an hour of 1 kHz and 2 kHz streams), a
    byte-wise table loop here 0.45 µs, this slicing-by-8 loop 80 ns for a 92-byte record (on
    the loaded 2-core VM). Its reference is ``zlib.crc32`` itself
    (tests/runtime/test_kernels.py).
    """
    m8 = np.uint32(0xFF)
    for i in range(rows.shape[0]):
        r = rows[i]
        c = np.uint32(0xFFFFFFFF)
        j = 0
        while j + 8 <= n_bytes:
            a = c ^ (
                np.uint32(r[j])
                | (np.uint32(r[j + 1]) << np.uint32(8))
                | (np.uint32(r[j + 2]) << np.uint32(16))
                | (np.uint32(r[j + 3]) << np.uint32(24))
            )
            c = (
                tables[7, a & m8]
                ^ tables[6, (a >> np.uint32(8)) & m8]
                ^ tables[5, (a >> np.uint32(16)) & m8]
                ^ tables[4, a >> np.uint32(24)]
                ^ tables[3, r[j + 4]]
                ^ tables[2, r[j + 5]]
                ^ tables[1, r[j + 6]]
                ^ tables[0, r[j + 7]]
            )
            j += 8
        while j < n_bytes:
            c = tables[0, (c ^ r[j]) & m8] ^ (c >> np.uint32(8))
            j += 1
        out[i] = c ^ np.uint32(0xFFFFFFFF)
