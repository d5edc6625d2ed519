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
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from nmbc._numba import jit
from nmbc.control import kernels as ck


class RowCheck(IntEnum):
    """Row flags (a bitmask) and per-channel status bits of :func:`_check_chunk`."""

    TIMESTAMPS = 1  # not after the previous time stamp
    DROPPED = 2  # samples missing before the row
    NONFINITE = 4
    ANGLE = 8  # an angle outside its range (channel bit too)
    SATURATED = 16  # EMG at full scale for the saturation time (channel bit too)
    FLAT = 32  # EMG flat for the flat-line time (channel bit too)


class StreamKind(IntEnum):
    """Which checks :func:`_check_chunk` runs beyond time stamps and finiteness."""

    OTHER = 0
    EMG = 1  # saturation and flat line
    ANGLES = 2  # ranges


_F, _I = np.float64, np.int64

#: What :func:`_check_chunk` checks on one stream (one record).
CHECK_SETTINGS = np.dtype(
    [
        ("kind", _I),  # a StreamKind
        ("period", _F),  # nominal sample period, s (0: an irregular stream, no gap check)
        ("gap_limit", _F),  # a gap trips when dt / period - 1 (samples missing) exceeds this
        ("full_scale", _F),  # EMG full scale; |x| >= 0.98 full_scale is saturated; <= 0: off
        ("saturation_s", _F),  # s at full scale before a saturation
        ("flat_s", _F),  # s without change before a flat line
        ("flat_tolerance", _F),  # the change counted as none
    ],
    align=True,
)
#: What :func:`_check_chunk` carries between calls on one stream (one record).
CHECK_STATE = np.dtype(
    [
        ("last_time", _F),  # the last finite time stamp (NaN before the first), s
        ("has_prev", _I),  # whether a previous finite row exists
    ],
    align=True,
)
#: One channel of a stream: its range and what the checks carry between calls.
CHANNEL = np.dtype(
    [
        ("low", _F),  # the channel's range (angles), rad
        ("high", _F),
        ("prev", _F),  # the last finite row's value
        ("run_start", _F),  # start of the current flat run, s
        ("sat_start", _F),  # start of the current full-scale run, s (NaN: not at full scale)
    ],
    align=True,
)
#: What :func:`_check_chunk` finds on one row besides its flags.
ROW_CHECK = np.dtype(
    [
        ("missing", _F),  # samples missing before the row
        ("bad", _I),  # the first non-finite channel (-1: none)
    ],
    align=True,
)

# Durations are differences of large time stamps (~1e3–1e6 s): allow for their rounding.
EPS = 1e-7


@jit
def _check_chunk(values, timestamps, settings, state, channels, flags, rows, status):
    """Check ``values`` ``(n, k)`` stamped ``timestamps`` ``(n,)``; returns the flagged rows.

    Parameters
    ----------
    settings
        ``(1,)`` :data:`CHECK_SETTINGS`: the stream's kind and thresholds.
    state
        ``(1,)`` :data:`CHECK_STATE`, carried between calls.
    channels
        ``(k,)`` :data:`CHANNEL`: per channel, the range (angles) and the carried values.
    flags, rows, status
        Outputs per row: ``flags`` ``(n,)`` the :class:`RowCheck` bits (a plain int64 array:
        the Python side tests it with one vectorised ``&``), ``rows`` ``(n,)``
        :data:`ROW_CHECK` (samples missing before the row, first non-finite channel);
        ``status[i, c]`` the channel bits (``RowCheck.ANGLE``, ``SATURATED``, ``FLAT``).
    """
    cfg = settings[0]
    st = state[0]
    kind = cfg.kind
    period = cfg.period
    gap_limit = cfg.gap_limit
    full_scale = cfg.full_scale
    saturation_s = cfg.saturation_s
    flat_s = cfg.flat_s
    flat_tolerance = cfg.flat_tolerance
    n, k = values.shape
    n_flagged = 0
    for i in range(n):
        f = 0
        t = timestamps[i]
        row = rows[i]
        row.missing = 0.0
        row.bad = -1
        for c in range(k):
            status[i, c] = 0
        last = st.last_time
        if last == last:
            dt = t - last
            if not dt > 0.0:
                f |= RowCheck.TIMESTAMPS
            elif period > 0.0:
                missing = dt / period - 1.0
                if missing > gap_limit:
                    f |= RowCheck.DROPPED
                    m = float(round(missing))
                    row.missing = m if m >= 1.0 else 1.0
        if math.isfinite(t):
            st.last_time = t
        bad = -1
        for c in range(k):
            if not math.isfinite(values[i, c]):
                bad = c
                break
        if bad >= 0:
            f |= RowCheck.NONFINITE
            row.bad = bad
            flags[i] = f
            n_flagged += 1
            continue
        if kind == StreamKind.ANGLES:
            for c in range(k):
                v = values[i, c]
                if v < channels[c].low or v > channels[c].high:
                    status[i, c] = RowCheck.ANGLE
                    f |= RowCheck.ANGLE
        elif kind == StreamKind.EMG:
            first = st.has_prev == 0
            for c in range(k):
                ch = channels[c]
                v = values[i, c]
                if first:
                    ch.run_start = t
                    ch.sat_start = np.nan
                sat = False
                if full_scale > 0.0:
                    if abs(v) >= 0.98 * full_scale:
                        if ch.sat_start != ch.sat_start:
                            ch.sat_start = t
                        sat = t - ch.sat_start >= saturation_s - EPS
                    else:
                        ch.sat_start = np.nan
                if not first and abs(v - ch.prev) > flat_tolerance:
                    ch.run_start = t
                flat = (t - ch.run_start >= flat_s - EPS) and not sat
                if sat:
                    status[i, c] |= RowCheck.SATURATED
                    f |= RowCheck.SATURATED
                if flat:
                    status[i, c] |= RowCheck.FLAT
                    f |= RowCheck.FLAT
        for c in range(k):
            channels[c].prev = values[i, c]
        st.has_prev = 1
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
                    status[i, c] = RowCheck.SATURATED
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
    settings = np.zeros(1, CHECK_SETTINGS)
    settings[0] = (StreamKind.EMG, 0.001, 0.5, 1.0, 0.02, 0.25, 0.0)
    state = np.zeros(1, CHECK_STATE)
    state["last_time"] = np.nan
    channels = np.zeros(1, CHANNEL)
    channels[0] = (-1.0, 1.0, 0.0, 0.0, np.nan)
    flags, rows = np.zeros(1, dtype=np.int64), np.zeros(1, ROW_CHECK)
    _check_chunk(x, t, settings, state, channels, flags, rows, np.zeros((1, 1), dtype=np.int64))
    _check_excitations(x, t, 2.0, 0.02, np.full(1, np.nan), np.zeros((1, 1), dtype=np.int64))


# ---- the simulated actuator (nmbc.runtime.actuator) ------------------------------------------
#: The load (the ankle) of one side between frames, rad relative to the first frame.
LOAD = np.dtype(
    [
        ("q0", _F),  # the first frame's angle (absolute)
        ("rel", _F),  # the newest frame's angle
        ("target", _F),  # the frame being moved to
        ("pos", _F),  # where the load is this tick
        ("inc", _F),  # its change per tick
        ("theta", _F),  # where it was at the last tick (the plant's joint speed)
    ],
    align=True,
)
#: Where the load's interpolation between frames stands (one record).
LOAD_TRACKER = np.dtype(
    [
        ("has_q0", _I),  # whether the first frame was seen
        ("remaining", _I),  # ticks left to the target
        ("since_frame", _I),  # ticks since the newest frame
        ("n_intervals", _I),  # frame intervals seen
    ],
    align=True,
)


@jit
def _load_position(angles, load, intervals, tracker):
    """The load angle (rad, relative to the first frame) this tick, moving linearly to each new
    frame over the median frame interval (``intervals``, ticks). Updates ``load`` (``(n,)``
    :data:`LOAD`, its ``pos``: the angle) and ``tracker`` (``(1,)`` :data:`LOAD_TRACKER`)."""
    n = angles.shape[0]
    tr = tracker[0]
    if tr.has_q0 == 0:
        for i in range(n):
            load[i].q0 = angles[i]
        tr.has_q0 = 1
    new_frame = False
    for i in range(n):
        r = angles[i] - load[i].q0
        load[i].rel = r
        if r != load[i].target:
            new_frame = True
    if new_frame:
        if tr.since_frame > 0:
            intervals[tr.n_intervals % intervals.shape[0]] = tr.since_frame
            tr.n_intervals += 1
        m = min(tr.n_intervals, intervals.shape[0])
        ticks = 1
        if m > 0:
            ticks = int(np.rint(np.median(intervals[:m])))
        tr.remaining = max(ticks, 1)
        for i in range(n):
            ld = load[i]
            ld.target = ld.rel
            ld.inc = (ld.target - ld.pos) / tr.remaining
        tr.since_frame = 0
    tr.since_frame += 1
    if tr.remaining > 1:
        for i in range(n):
            load[i].pos += load[i].inc
        tr.remaining -= 1
    else:
        for i in range(n):
            load[i].pos = load[i].target
        tr.remaining = 0


@jit
def _actuator_tick(c_p, c_s, p_pp, p_ad, p_bd, p_cbar, p_dbar, p_x, p_pending, p_out, load,
                   intervals, tracker, command, angles, out):  # fmt: skip
    """One tick of every side's controller and simulated SEA (rows: ``c_p``, ``c_s``, ``p_pp``
    are record arrays of ``nmbc.control``'s kernels, the ``p_*`` arrays the plants'
    discretisations and states), the load moving to ``angles`` (rad) as
    :func:`_load_position` says; ``out`` receives the measured spring torques (N·m)."""
    _load_position(angles, load, intervals, tracker)
    for k in range(command.shape[0]):
        ld = load[k]
        v = (ld.pos - ld.theta) * p_pp[k].fs
        out[k] = ck.closed_loop_tick(
            c_p[k], c_s[k], p_pp[k], p_ad[k], p_bd[k], p_cbar[k], p_dbar[k], p_x[k],
            p_pending[k], command[k], v, p_out[k],
        )  # fmt: skip
        ld.theta = ld.pos


class Actuator(NamedTuple):
    """The simulated actuator's state the compiled command path steps (the arguments of
    :func:`_actuator_tick` but the command and the angles; ``SimulatedActuator.
    compiled_parts``)."""

    c_p: np.ndarray  # (n,) CONTROLLER
    c_s: np.ndarray  # (n,) CONTROLLER_STATE
    p_pp: np.ndarray  # (n,) PLANT
    p_ad: np.ndarray  # (n, 2, 2): the plants' zero-order-hold discretisations
    p_bd: np.ndarray
    p_cbar: np.ndarray
    p_dbar: np.ndarray
    p_x: np.ndarray  # (n, 2): deflection rad, motor speed rad/s
    p_pending: np.ndarray  # (n, delay): commands not yet applied, N·m
    p_out: np.ndarray  # (n, 3): applied, tick-average spring and port torques, N·m
    load: np.ndarray  # (n,) LOAD
    intervals: np.ndarray  # ticks between recent frames
    tracker: np.ndarray  # (1,) LOAD_TRACKER
    out: np.ndarray  # the measured spring torques, N·m


def idle_actuator(n: int) -> Actuator:
    """A typed placeholder :class:`Actuator` of ``n`` sides for a run without one (the
    compiled command path never steps it)."""
    z2 = np.zeros((n, 2, 2))
    return Actuator(
        np.zeros(n, ck.CONTROLLER), np.zeros(n, ck.CONTROLLER_STATE), np.zeros(n, ck.PLANT),
        z2, z2.copy(), z2.copy(), z2.copy(), np.zeros((n, 2)), np.zeros((n, 1)),
        np.zeros((n, 3)), np.zeros(n, LOAD), np.zeros(8), np.zeros(1, LOAD_TRACKER),
        np.zeros(n),
    )  # fmt: skip


@jit(inline="always")
def _actuator_step(a, command, angles):
    """:func:`_actuator_tick` on an :class:`Actuator`."""
    _actuator_tick(
        a.c_p, a.c_s, a.p_pp, a.p_ad, a.p_bd, a.p_cbar, a.p_dbar, a.p_x, a.p_pending, a.p_out,
        a.load, a.intervals, a.tracker, command, angles, a.out,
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
