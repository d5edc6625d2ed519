"""The compiled 1 kHz command path (``LoopConfig.command_path = "compiled"``).

One numba function, :func:`command_loop`, runs the command part of every tick without the
GIL, in its own thread: it sleeps to each deadline (``clock_nanosleep``), reads the newest
estimate the Python side published, runs the assistance (``nmbc.control``'s kernel), the
command guard (±limit, rate limit, zero while tripped or stopping), publishes the command on
its LSL outlet (liblsl's ``lsl_push_sample_dtp``), steps the simulated actuator
(``nmbc.control``'s ``_closed_loop_tick``) and writes one row per tick into a ring that the
Python side drains into the recording and the statistics. The Python side (inputs, EMG stage,
model, safety checks, watchdog, recording) runs in the loop's own thread; the two share two
small arrays (:data:`F_*` and :data:`I_*` below) and the ring.

Why: the Python command path of :class:`~nmbc.runtime.loop.RealtimeLoop` makes tens of Python
calls per tick, each 10-40 times slower after a sleep on the shared VM than warm, and shares the
GIL with the model's frames; compiled and GIL-free, a tick is a few µs and only the platform's
own wake-up latency is left.

With the EMG-driven model the kernel also steps the model (the fused frame kernel of
``nmbc.model._kernels`` on the stepper's own buffers) on the frames the Python side queues in
a job ring, and passes each estimate through :func:`estimate_gate` before the command uses it;
results go back through a result ring (see :func:`command_loop`). The cached compilation of
the loop contains those kernels; nmbc's cache key covers every kernel file (:mod:`nmbc._cache`).

The arithmetic is the Python path's: :func:`command_tick` = ``Assistance.step`` per side +
``CommandGuard.step``; the simulated actuator's tick is the Python path's own kernel
(``nmbc.runtime._kernels._actuator_tick``); the deadline grid is :func:`schedule_advance`
= ``TickSchedule.done`` (tests check each against the Python path).
Shared-state protocol: the Python side writes the estimate between two increments of
``I_SEQ`` (odd while writing; the kernel re-reads until it sees the
same even value before and after: a seqlock). Every access is a plain aligned 8-byte load or
store, which both x86-64 and ARM64 make whole; x86-64 (total store order) also keeps them in
program order, which the seqlock and the ring's head need. On a weakly ordered CPU (ARM64)
explicit fences would be needed on both sides: not done, so this path is for x86-64 (the
loop refuses other machines). Flags the Python side sets: ``I_TRIPPED`` (latch the command to
zero), ``I_STOP`` (ramp to zero and return), ``I_RESET`` (clear the assistance's latched faults
and ``I_TRIPPED``, after the safety monitor accepted a reset). The kernel reports an assistance
fault in ``I_FAULT`` (side × 16 + code).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math

import numpy as np

from nmbc._numba import jit
from nmbc.control import _kernels as ck
from nmbc.model import _kernels as mk
from nmbc.muscle._kernels import H_F_TQ, H_NDOF
from nmbc.runtime._kernels import _actuator_tick

_model_frame = mk._frame


__all__ = [
    "command_loop",
    "command_tick",
    "estimate_gate",
    "model_views",
    "new_shared",
    "schedule_advance",
]

# ---- shared float64 block -------------------------------------------------------------------
F_EST_TIME = 0  # newest input time stamp of the published estimate, s
F_PERIOD = 1  # tick period, s
F_SPIN = 2  # busy-wait before each deadline, s
F_LIMIT = 3  # |command| bound, N·m
F_MAX_STEP = 4  # rate limit × period, N·m per tick
F_RAMP_LIMIT = 5  # longest ramp to zero after a stop request, s
F_START = 6  # time of the first tick, s (written by the kernel)
F_END = 7  # time the kernel returned, s
F_RAMP_DOWN = 8  # stop request → zero command, s
F_JUMP = 9  # largest change between two estimates before the gate refuses one, N·m
F_MODEL_TIME = 10  # the model's committed time (its steps' dt summed), s
F_MODEL_WARM = 11  # warm the model's code this often while waiting, s (0: never)
F_MODEL_MARGIN = 12  # no model work closer than this to a deadline, s
F_EST = 16  # 16..: estimated biological torque per commanded DOF, N·m
N_MAX_DOFS = 8
F_ANG = F_EST + N_MAX_DOFS  # the commanded joints' newest angles, rad
F_N = F_ANG + N_MAX_DOFS

# ---- shared int64 block ---------------------------------------------------------------------
I_SEQ = 0  # seqlock of the estimate and angles (odd while the Python side writes)
I_HAVE_EST = 1
I_HAVE_ANG = 2
I_TRIPPED = 3
I_STOP = 4
I_RESET = 5
I_FAULT = 6  # 0 or side * 16 + assistance fault code
I_RUNNING = 7
I_DONE = 8
I_TICKS = 9
I_MISSED = 10
I_SKIPPED = 11
I_HEAD = 12  # rows written into the ring so far
I_PUSH_ERRORS = 13  # liblsl push calls that returned an error
I_TS = 14  # 14, 15: the timespec clock_gettime fills (see below)
I_JOB_WRITE = 16  # model frames the Python side has queued (the job ring's head)
I_JOB_DONE = 17  # model frames the kernel has computed (their results are in the result ring)
I_MODEL_FAULT = 18  # 0, or the gate's first refusal (GATE_NONFINITE, GATE_JUMP) since a reset
I_HAS_LAST = 19  # the gate holds a previous estimate (cleared by a reset, as the monitor's)
I_N = 24

# ---- model jobs (Python → kernel) and results (kernel → Python), one row per frame ----------
N_JOBS = 16
J_T_SAMPLE = 0  # time stamp of the frame's angles, s
J_DT = 1  # the frame's step, s
J_NEWEST = 2  # newest input time stamp in the frame, s (for the latency)
J_DATA = 3  # excitations (model order), then angles (rad, model order)
Q_T_SAMPLE = 0
Q_WALL = 1  # the step's wall time, s
Q_CPU = 2  # the step's CPU time (this thread's), s
Q_N_FAILED = 3  # muscles with a non-zero status
Q_N_OUT = 4  # coordinates clamped to the geometry's range
Q_GATE = 5  # GATE_OK, GATE_NONFINITE or GATE_JUMP
Q_DONE = 6  # when the estimate was ready (and, if fit, handed to the command), s
Q_NEWEST = 7  # the job's J_NEWEST
Q_TORQUE = 8  # 8..: every model DOF, N·m
GATE_OK = 0
GATE_NONFINITE = 1
GATE_JUMP = 2

# ---- ring rows --------------------------------------------------------------------------------
R_TIME = 0  # publication time, s
R_TICK = 1  # tick's work, s
R_WAKE = 2  # wake-up after the deadline, s
R_LATENCY_INPUT = 3  # newest input time of an estimate first used now, else NaN
R_CMD = 4  # 4..4+n: command; then n actuator torques


def new_shared(
    rows: int, cols: int, job_cols: int = 1, result_cols: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One shared buffer and its three views: ``(buffer, ints, floats, ring)``; the model's
    job and result rings (:data:`N_JOBS` rows of ``job_cols`` / ``result_cols``) follow the
    command ring (:func:`model_views`).

    One allocation on purpose: the kernel passes a pointer into it to ``clock_gettime`` at
    least once per turn of every loop, so the compiler must assume the buffer can change
    there and reloads the flags the Python side sets (and completes the stores it reads),
    rather than keeping them in registers.
    """
    size = I_N + F_N + rows * cols + N_JOBS * (job_cols + result_cols)
    buf = np.zeros(size, dtype=np.int64)
    ints, floats, ring = _views(buf, rows, cols)
    floats[F_EST_TIME] = -math.inf
    ring[:] = math.nan
    return buf, ints, floats, ring


@jit
def _views(buf, rows, cols):
    ints = buf[:I_N]
    floats = buf[I_N : I_N + F_N].view(np.float64)
    ring = buf[I_N + F_N : I_N + F_N + rows * cols].view(np.float64).reshape(rows, cols)
    return ints, floats, ring


@jit
def model_views(buf, rows, cols, job_cols, result_cols):
    """The job and result rings of a buffer from :func:`new_shared` (float64 views)."""
    o = I_N + F_N + rows * cols
    jobs = buf[o : o + N_JOBS * job_cols].view(np.float64).reshape(N_JOBS, job_cols)
    o += N_JOBS * job_cols
    results = buf[o : o + N_JOBS * result_cols].view(np.float64).reshape(N_JOBS, result_cols)
    return jobs, results


# ---- clocks (libc through ctypes, callable from compiled code) -------------------------------
_libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
# Pointers are passed as integers (``arr.ctypes.data``): the same register on x86-64 and ARM64.
_clock_gettime = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int, ctypes.c_size_t)(
    ctypes.cast(_libc.clock_gettime, ctypes.c_void_p).value
)
_clock_nanosleep = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_size_t, ctypes.c_size_t
)(ctypes.cast(_libc.clock_nanosleep, ctypes.c_void_p).value)
_CLOCK_MONOTONIC = 1  # Linux; time.monotonic and LSL's local_clock use the same clock
_CLOCK_THREAD_CPUTIME_ID = 3  # Linux
_TIMER_ABSTIME = 1


def lsl_push_function():
    """liblsl's ``lsl_push_sample_dtp`` as a ctypes function compiled code can call."""
    from pylsl.lib import lib

    return ctypes.CFUNCTYPE(
        ctypes.c_int32, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_double, ctypes.c_int32
    )(ctypes.cast(lib.lsl_push_sample_dtp, ctypes.c_void_p).value)


def null_push_function():
    """A stand-in with ``lsl_push_sample_dtp``'s signature when pylsl is not installed (the
    kernel calls it only for an outlet handle other than 0, and there is no outlet then)."""
    proto = ctypes.CFUNCTYPE(
        ctypes.c_int32, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_double, ctypes.c_int32
    )
    return proto(ctypes.cast(_libc.abs, ctypes.c_void_p).value)  # never called


def clock_functions():
    """libc's ``clock_gettime`` and ``clock_nanosleep``, passed to :func:`command_loop` as
    arguments (as globals they would keep numba from caching the compiled loop)."""
    return _clock_gettime, _clock_nanosleep


@jit
def _now(gettime, ts):
    gettime(_CLOCK_MONOTONIC, ts.ctypes.data)
    return ts[0] + ts[1] * 1e-9


@jit
def _cpu_now(gettime, ts):
    gettime(_CLOCK_THREAD_CPUTIME_ID, ts.ctypes.data)
    return ts[0] + ts[1] * 1e-9


@jit
def _sleep_until(nanosleep, ts, t):
    sec = math.floor(t)
    ts[0] = np.int64(sec)
    ts[1] = np.int64((t - sec) * 1e9)
    nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ts.ctypes.data, 0)


# ---- the deadline grid -------------------------------------------------------------------------
@jit
def schedule_advance(deadline, period, t_done):
    """:meth:`nmbc.runtime.schedule.TickSchedule.done` for the compiled loop: the tick due at
    ``deadline`` ended at ``t_done``. Returns ``(next deadline, missed, skipped)``: the tick
    missed if it ended after its slot; slots it swallowed are skipped and missed too (tests
    drive both with one simulated clock)."""
    missed = 0
    if t_done > deadline + period:
        missed = 1
    deadline += period
    skipped = 0
    if t_done > deadline:
        skipped = int((t_done - deadline) / period) + 1
        deadline += skipped * period
    return deadline, missed + skipped, skipped


# ---- one tick ---------------------------------------------------------------------------------
@jit
def command_tick(
    now, est, est_time, have_est, tripped, stopping, a_p, a_s, limit, max_step, targets, cmd
):
    """Assistance per side, then the guard; ``cmd`` (N·m) is updated in place.

    The Python path's ``tick_command``: ``a_p``/``a_s`` are the sides' assistance parameters
    and states (rows; while ``tripped`` each side is tripped as ``Assistance.trip`` does);
    a side whose assistance latches a fault zeroes the target of every side at once, as the
    loop's safety trip does; the guard is ``CommandGuard.step`` (±limit, ``max_step`` per
    tick, to zero while tripped, stopping or faulted). ``targets`` is scratch. Returns the
    first side whose assistance latched a fault this tick or before (-1: none), unless
    ``tripped``.
    """
    n = cmd.shape[0]
    age = 0.0
    if have_est:
        age = now - est_time
        if age < 0.0:
            age = 0.0
    if tripped:
        for i in range(n):
            if a_s[i, ck.AS_FAULT] == ck.FAULT_NONE:
                a_s[i, ck.AS_FAULT] = ck.FAULT_EXTERNAL
            a_s[i, ck.AS_CMD] = 0.0
    faulted = -1
    for i in range(n):
        torque = est[i] if have_est else 0.0
        targets[i] = ck._assistance_step(a_p[i], a_s[i], torque, age)
        if not tripped and faulted < 0 and a_s[i, ck.AS_FAULT] != ck.FAULT_NONE:
            faulted = i
    zero = tripped or stopping or faulted >= 0
    for i in range(n):
        x = 0.0 if zero else targets[i]
        if not math.isfinite(x):
            x = 0.0
        elif x > limit:
            x = limit
        elif x < -limit:
            x = -limit
        c = cmd[i]
        d = x - c
        if d > max_step:
            c += max_step
        elif d < -max_step:
            c -= max_step
        else:
            c = x  # exact: reaches the target (and zero) without rounding residue
        cmd[i] = c
    return faulted


@jit
def estimate_gate(torques, last, has_last, jump):
    """``SafetyMonitor.check_estimate``'s decision on one estimate (N·m per model DOF).

    Returns ``(gate, has_last)``: :data:`GATE_NONFINITE` (and no previous estimate kept) if a
    torque is NaN or infinite; :data:`GATE_JUMP` if, against the previous one, the largest
    change exceeds ``jump`` N·m; else :data:`GATE_OK`. ``last`` becomes this estimate unless
    it was not finite. The kernel uses an estimate only if the gate passes it; the Python
    side runs the monitor's own check on the same numbers, which records the fault (tests
    check both agree).
    """
    nd = torques.shape[0]
    for d in range(nd):
        if not math.isfinite(torques[d]):
            return GATE_NONFINITE, False
    gate = GATE_OK
    if has_last:
        big = -1.0
        for d in range(nd):
            x = abs(torques[d] - last[d])
            if x > big:
                big = x
        if big > jump:
            gate = GATE_JUMP
    for d in range(nd):
        last[d] = torques[d]
    return gate, True


# _GLUE_INLINE: numba links a callee's whole compiled module into each caller and optimises and
# compiles it again there, so the model's frame kernel (most of the code) was compiled once more
# for each of _model_job, _model_turn and command_loop (about 4 s of LLVM each on this machine).
# Inlined into command_loop (numba IR level), these two glue functions add no such level.
@jit(inline="always")  # see _GLUE_INLINE
def _model_job(i_, f, jobs, results, n_ch, n_c, job_e, job_q, job_dt, g0, g1, g2, g3, g4, oor,
               fb, ib, dof_idx, last, gettime, ts):  # fmt: skip
    """Step the model on the oldest queued frame, gate the estimate and publish it to the
    command (and the result to the Python side). Returns whether there was a frame."""
    r = i_[I_JOB_DONE]
    if i_[I_JOB_WRITE] <= r:
        return False
    row = jobs[r % N_JOBS]
    for c in range(n_ch):
        job_e[c] = row[J_DATA + c]
    for c in range(n_c):
        job_q[c] = row[J_DATA + n_ch + c]
    dt = row[J_DT]
    job_dt[0] = dt
    t_model = f[F_MODEL_TIME] + dt
    c0 = _cpu_now(gettime, ts)
    t0 = _now(gettime, ts)
    # np.bool_, not a literal True: one compiled frame kernel for every caller (a literal
    # argument makes numba compile a literal-typed copy, seconds each).
    n_bad, n_out = _model_frame(
        job_q, job_e, dt, t_model, g0, g1, g2, g3, g4, oor, fb, ib, np.bool_(True)
    )
    t1 = _now(gettime, ts)
    c1 = _cpu_now(gettime, ts)
    f[F_MODEL_TIME] = t_model
    o = ib[H_F_TQ]
    nd = ib[H_NDOF]
    torques = fb[o : o + nd]
    gate, has_last = estimate_gate(torques, last, i_[I_HAS_LAST] != 0, f[F_JUMP])
    i_[I_HAS_LAST] = 1 if has_last else 0
    out = results[r % N_JOBS]
    out[Q_T_SAMPLE] = row[J_T_SAMPLE]
    out[Q_WALL] = t1 - t0
    out[Q_CPU] = c1 - c0
    out[Q_N_FAILED] = n_bad
    out[Q_N_OUT] = n_out
    out[Q_GATE] = gate
    out[Q_DONE] = t1
    out[Q_NEWEST] = row[J_NEWEST]
    for d in range(nd):
        out[Q_TORQUE + d] = torques[d]
    if gate == GATE_OK:
        for k in range(dof_idx.shape[0]):
            f[F_EST + k] = torques[dof_idx[k]]
        f[F_EST_TIME] = row[J_NEWEST]
        i_[I_HAVE_EST] = 1
    else:  # to zero at once; the Python side records the fault when it reads the result
        i_[I_TRIPPED] = 1
        if i_[I_MODEL_FAULT] == 0:
            i_[I_MODEL_FAULT] = gate
    _now(gettime, ts)  # a compiler barrier: the result is stored before the count moves
    i_[I_JOB_DONE] = r + 1
    return True


@jit(inline="always")  # see _GLUE_INLINE
def _model_turn(i_, f, jobs, results, n_ch, n_c, job_e, job_q, job_dt, g0, g1, g2, g3, g4, oor,
                fb, ib, dof_idx, last, gettime, ts, now, last_warm, warm_every):  # fmt: skip
    """One piece of model work: the oldest queued frame, or a warm-up (the step on the last
    frame, not committed) when ``warm_every`` has passed since the last step. A queued frame
    whose step's code last ran more than ``4 warm_every`` ago (after a sleep) is preceded by a
    warm-up: on the shared VM a cold step took twice as long at p50 and longer in the tail.
    Returns the new ``last_warm``."""
    warm = job_dt[0] > 0.0 and warm_every > 0.0 and now - last_warm >= warm_every
    pending = i_[I_JOB_WRITE] > i_[I_JOB_DONE]
    if pending and not (warm and now - last_warm >= 4.0 * warm_every):
        _model_job(i_, f, jobs, results, n_ch, n_c, job_e, job_q, job_dt, g0, g1, g2, g3, g4,
                   oor, fb, ib, dof_idx, last, gettime, ts)  # fmt: skip
        return _now(gettime, ts)
    if warm:
        dt = job_dt[0]
        _model_frame(job_q, job_e, dt, f[F_MODEL_TIME] + dt, g0, g1, g2, g3, g4, oor, fb, ib,
                     np.bool_(False))  # fmt: skip
        return _now(gettime, ts)
    return last_warm


@jit
def _read_shared(gettime, f, i_, n, est, angles):
    """A consistent copy of the estimate and the angles (seqlock); returns the flags."""
    ts = i_[I_TS : I_TS + 2]
    while True:
        _now(gettime, ts)  # also a compiler barrier: the loads below are made again each turn
        s1 = i_[I_SEQ]
        if s1 % 2 == 1:
            continue  # the Python side is writing
        est_time = f[F_EST_TIME]
        have_est = i_[I_HAVE_EST]
        have_ang = i_[I_HAVE_ANG]
        for k in range(n):
            est[k] = f[F_EST + k]
            angles[k] = f[F_ANG + k]
        if i_[I_SEQ] == s1:
            return est_time, have_est != 0, have_ang != 0


@jit
def command_loop(
    buf, rows, cols, a_p, a_s, cmd,
    has_act, c_p, c_s, p_pp, p_ad, p_bd, p_cbar, p_dbar, p_x, p_pending, p_out, p_theta, fs,
    q0, rel, target, pos, inc, intervals, ai, act_out,
    push, cmd_handle, act_handle, gettime, nanosleep,
    has_model, n_ch, n_c, job_cols, result_cols, g0, g1, g2, g3, g4, oor, fb, ib, dof_idx,
):  # fmt: skip
    """The 1 kHz command loop; returns when a stop was requested and the command is zero
    (or after ``F_RAMP_LIMIT``). Runs without the GIL (see the module's docstring).

    With ``has_model`` it also steps the model (``nmbc.model``'s fused frame kernel on the
    stepper's own buffers ``g0``..``g4``, ``oor``, ``fb``, ``ib``) on the frames the Python
    side queues, while it waits for a deadline (not closer to it than ``F_MODEL_MARGIN``) or
    right after a tick, and between frames runs the same step uncommitted on the last frame
    every ``F_MODEL_WARM`` while it spins: on the shared VM a step whose code and data were
    last touched 10 ms before takes several times as long as a warm one.
    """
    i_, f, ring = _views(buf, rows, cols)
    jobs, results = model_views(buf, rows, cols, job_cols, result_cols)
    ts = i_[I_TS : I_TS + 2]
    job_e = np.zeros(max(n_ch, 1))
    job_q = np.zeros(max(n_c, 1))
    job_dt = np.zeros(1)  # 0 until a frame was stepped: nothing to warm up on before
    last = np.zeros(max(ib[H_NDOF], 1)) if has_model else np.zeros(1)
    warm_every = f[F_MODEL_WARM]
    margin = f[F_MODEL_MARGIN]
    last_warm = -math.inf
    n = cmd.shape[0]
    period = f[F_PERIOD]
    spin = f[F_SPIN]
    limit = f[F_LIMIT]
    max_step = f[F_MAX_STEP]
    ramp_limit = f[F_RAMP_LIMIT]
    est = np.zeros(n)
    angles = np.zeros(n)
    targets = np.zeros(n)
    sl = np.zeros(2, dtype=np.int64)
    last_latency_input = -math.inf
    start = _now(gettime, ts)
    f[F_START] = start
    i_[I_RUNNING] = 1
    t_next = start
    stop_time = math.nan
    while True:
        wake = t_next - spin
        if wake - _now(gettime, ts) > 0.0:
            _sleep_until(nanosleep, sl, wake)
        while True:
            now = _now(gettime, ts)
            if now >= t_next:
                break
            if has_model and t_next - now > margin:
                last_warm = _model_turn(
                    i_, f, jobs, results, n_ch, n_c, job_e, job_q, job_dt, g0, g1, g2, g3, g4,
                    oor, fb, ib, dof_idx, last, gettime, ts, now, last_warm, warm_every,
                )  # fmt: skip
        t_wake = _now(gettime, ts)
        if i_[I_RESET] != 0:
            for k in range(n):
                for m in range(a_s.shape[1]):
                    a_s[k, m] = 0.0
            i_[I_FAULT] = 0
            i_[I_TRIPPED] = 0
            i_[I_MODEL_FAULT] = 0
            i_[I_HAS_LAST] = 0  # as the safety monitor's reset forgets its last estimate
            i_[I_RESET] = 0
        stopping = i_[I_STOP] != 0
        if stopping and stop_time != stop_time:
            stop_time = t_wake
        tripped = i_[I_TRIPPED] != 0
        est_time, have_est, have_ang = _read_shared(gettime, f, i_, n, est, angles)
        faulted = command_tick(
            t_wake, est, est_time, have_est, tripped, stopping, a_p, a_s, limit, max_step,
            targets, cmd,
        )  # fmt: skip
        if faulted >= 0 and i_[I_FAULT] == 0:
            i_[I_FAULT] = faulted * 16 + np.int64(a_s[faulted, ck.AS_FAULT])
        t_pub = _now(gettime, ts)
        if cmd_handle != 0 and push(cmd_handle, cmd.ctypes.data, t_pub, 1) != 0:
            i_[I_PUSH_ERRORS] += 1
        if has_act and have_ang:
            _actuator_tick(
                c_p, c_s, p_pp, p_ad, p_bd, p_cbar, p_dbar, p_x, p_pending, p_out, p_theta, fs,
                q0, rel, target, pos, inc, intervals, ai, cmd, angles, act_out,
            )  # fmt: skip
            if act_handle != 0 and push(act_handle, act_out.ctypes.data, t_pub, 1) != 0:
                i_[I_PUSH_ERRORS] += 1
        t_done = _now(gettime, ts)
        row = ring[i_[I_HEAD] % rows]
        row[R_TIME] = t_pub
        row[R_TICK] = t_done - t_wake
        row[R_WAKE] = t_wake - t_next
        if have_est and est_time != last_latency_input:
            row[R_LATENCY_INPUT] = est_time
            last_latency_input = est_time
        else:
            row[R_LATENCY_INPUT] = math.nan
        for k in range(n):
            row[R_CMD + k] = cmd[k]
            row[R_CMD + n + k] = act_out[k] if has_act and have_ang else math.nan
        _now(gettime, ts)  # a compiler barrier: the row is stored before the head moves
        i_[I_HEAD] += 1  # the reader takes the rows below the head
        i_[I_TICKS] += 1
        t_next, missed, skipped = schedule_advance(t_next, period, t_done)
        i_[I_MISSED] += missed
        i_[I_SKIPPED] += skipped
        if has_model:  # the frames that came while the kernel was too close to the deadline
            while i_[I_JOB_WRITE] > i_[I_JOB_DONE]:
                now = _now(gettime, ts)
                if t_next - now <= margin:
                    break
                last_warm = _model_turn(
                    i_, f, jobs, results, n_ch, n_c, job_e, job_q, job_dt, g0, g1, g2, g3, g4,
                    oor, fb, ib, dof_idx, last, gettime, ts, now, last_warm, warm_every,
                )  # fmt: skip
        if stopping:
            at_zero = True
            for k in range(n):
                if cmd[k] != 0.0:
                    at_zero = False
            if at_zero or t_done - stop_time > ramp_limit:
                f[F_RAMP_DOWN] = t_done - stop_time
                break
    f[F_END] = _now(gettime, ts)
    i_[I_DONE] = 1
    return 0
