"""The compiled 1 kHz command path (``LoopConfig.command_path = "compiled"``).

One numba function, :func:`command_loop`, runs the command part of every tick without the
GIL, in its own thread: it sleeps to each deadline (``clock_nanosleep``), reads the newest
estimate the Python side published, runs the assistance (``nmbc.control``'s kernel), the
command guard (±limit, rate limit, zero while tripped or stopping), publishes the command on
its LSL outlet (liblsl's ``lsl_push_sample_dtp``), steps the simulated actuator
(``nmbc.control``'s ``_closed_loop_tick``) and writes one row per tick into a ring that the
Python side drains into the recording and the statistics. The Python side (inputs, EMG stage,
model, safety checks, watchdog, recording) runs in the loop's own thread; the two share named
records (:mod:`nmbc.runtime.command_shared`: views of one buffer holding the run's settings,
the live state, the command ring and the model's job and result rings), read and written by
field name on both sides.

Why: the Python command path of :class:`~nmbc.runtime.loop.RealtimeLoop` makes tens of Python
calls per tick, each 10-40 times slower after a sleep on the shared VM than warm, and shares the
GIL with the model's frames; compiled and GIL-free, a tick is a few µs and only the platform's
own wake-up latency is left.

With the EMG-driven model the kernel also steps the model (the fused frame kernel of
``nmbc.model.kernels.frame`` on the stepper's own buffers) on the frames the Python side queues in
a job ring, and passes each estimate through :func:`estimate_gate` before the command uses it;
results go back through a result ring (see :func:`command_loop`). The cached compilation of
the loop contains those kernels; nmbc's cache key covers every kernel file (:mod:`nmbc._cache`).

The arithmetic is the Python path's: :func:`command_tick` = ``Assistance.step`` per side +
``CommandGuard.step``; the simulated actuator's tick is the Python path's own kernel
(``nmbc.runtime._kernels._actuator_tick``); the deadline grid is :func:`schedule_advance`
= ``TickSchedule.done`` (tests check each against the Python path).
Shared-state protocol: the Python side writes the estimate between two increments of
``state.seq`` (odd while writing; the kernel re-reads until it sees the
same even value before and after: a seqlock). Every access is a plain aligned 8-byte load or
store, which both x86-64 and ARM64 make whole; x86-64 (total store order) also keeps them in
program order, which the seqlock and the ring's head need. On a weakly ordered CPU (ARM64)
explicit fences would be needed on both sides: not done, so this path is for x86-64 (the
loop refuses other machines). Flags the Python side sets: ``tripped`` (latch the command to
zero), ``stop`` (ramp to zero and return), ``reset`` (clear the assistance's latched faults
and ``tripped``, after the safety monitor accepted a reset). The kernel reports an assistance
fault in ``fault`` (side × 16 + code).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
from enum import IntEnum

import numpy as np

from nmbc._numba import jit
from nmbc.control import kernels as ck
from nmbc.model import kernels as mk
from nmbc.runtime._kernels import _actuator_step

_model_frame = mk.frame


__all__ = [
    "Gate",
    "command_loop",
    "command_tick",
    "estimate_gate",
    "schedule_advance",
]


class Gate(IntEnum):
    """:func:`estimate_gate`'s verdict on an estimate."""

    OK = 0
    NONFINITE = 1
    JUMP = 2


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
    and states (``(n,)`` record arrays of ``nmbc.control``'s kernels; while ``tripped`` each
    side is tripped as ``Assistance.trip`` does); a side whose assistance latches a fault
    zeroes the target of every side at once, as the loop's safety trip does; the guard is
    ``CommandGuard.step`` (±limit, ``max_step`` per tick, to zero while tripped, stopping or
    faulted). ``targets`` is scratch. Returns the first side whose assistance latched a fault
    this tick or before (-1: none), unless ``tripped``.
    """
    n = cmd.shape[0]
    age = 0.0
    if have_est:
        age = now - est_time
        if age < 0.0:
            age = 0.0
    if tripped:
        for i in range(n):
            ck.assistance_trip(a_s[i])
    faulted = -1
    for i in range(n):
        torque = est[i] if have_est else 0.0
        targets[i] = ck.assistance_step(a_p[i], a_s[i], torque, age)
        if not tripped and faulted < 0 and a_s[i].fault != ck.AssistanceFault.NONE:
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

    Returns ``(gate, has_last)``: ``Gate.NONFINITE`` (and no previous estimate kept) if a
    torque is NaN or infinite; ``Gate.JUMP`` if, against the previous one, the largest
    change exceeds ``jump`` N·m; else ``Gate.OK``. ``last`` becomes this estimate unless
    it was not finite. The kernel uses an estimate only if the gate passes it; the Python
    side runs the monitor's own check on the same numbers, which records the fault (tests
    check both agree).
    """
    nd = torques.shape[0]
    for d in range(nd):
        if not math.isfinite(torques[d]):
            return Gate.NONFINITE, False
    gate = Gate.OK
    if has_last:
        big = -1.0
        for d in range(nd):
            x = abs(torques[d] - last[d])
            if x > big:
                big = x
        if big > jump:
            gate = Gate.JUMP
    for d in range(nd):
        last[d] = torques[d]
    return gate, True


# _GLUE_INLINE: numba links a callee's whole compiled module into each caller and optimises and
# compiles it again there, so the model's frame kernel (most of the code) was compiled once more
# for each of _model_job, _model_turn and command_loop (about 4 s of LLVM each on this machine).
# Inlined into command_loop (numba IR level), these two glue functions add no such level.
@jit(inline="always")  # see _GLUE_INLINE
def _model_job(sh, model, scratch, last, gettime):
    """Step the model on the oldest queued frame, gate the estimate and publish it to the
    command (and the result to the Python side). Returns whether there was a frame.

    ``sh``: the ``command_shared.Shared`` views; ``model``: ``command_shared.ModelParts``;
    ``scratch``: the frame's excitations, angles and step (``(n_channels,)``,
    ``(n_coordinates,)``, ``(1,)``); ``last``: the gate's previous estimate (model DOFs)."""
    st = sh.state[0]
    r = st.job_done
    if st.job_write <= r:
        return False
    job_e, job_q, job_dt = scratch
    n_ch = sh.settings[0].n_channels
    slot = r % sh.jobs.shape[0]
    job = sh.jobs[slot]
    data = sh.job_data[slot]
    for c in range(n_ch):
        job_e[c] = data[c]
    for c in range(data.shape[0] - n_ch):
        job_q[c] = data[n_ch + c]
    dt = job.dt
    job_dt[0] = dt
    t_model = st.model_time + dt
    ts = st.ts
    c0 = _cpu_now(gettime, ts)
    t0 = _now(gettime, ts)
    fb, ib = model.floats, model.ints
    # np.bool_, not a literal True: one compiled frame kernel for every caller (a literal
    # argument makes numba compile a literal-typed copy, seconds each).
    n_bad, n_out = _model_frame(
        job_q, job_e, dt, t_model, model.g0, model.g1, model.g2, model.g3, model.g4,
        model.out_of_range, fb, ib, np.bool_(True),
    )  # fmt: skip
    t1 = _now(gettime, ts)
    c1 = _cpu_now(gettime, ts)
    st.model_time = t_model
    torques = model.torques
    nd = torques.shape[0]
    gate, has_last = estimate_gate(torques, last, st.has_last != 0, sh.settings[0].jump)
    st.has_last = 1 if has_last else 0
    out = sh.results[slot]
    out.t_sample = job.t_sample
    out.wall = t1 - t0
    out.cpu = c1 - c0
    out.n_failed = n_bad
    out.n_out = n_out
    out.gate = gate
    out.done = t1
    out.newest = job.newest
    out_torques = sh.result_torques[slot]
    for d in range(nd):
        out_torques[d] = torques[d]
    if gate == Gate.OK:
        dof_idx = model.dof_idx
        for k in range(dof_idx.shape[0]):
            st.est[k] = torques[dof_idx[k]]
        st.est_time = job.newest
        st.have_est = 1
    else:  # to zero at once; the Python side records the fault when it reads the result
        st.tripped = 1
        if st.model_fault == 0:
            st.model_fault = gate
    _now(gettime, ts)  # a compiler barrier: the result is stored before the count moves
    st.job_done = r + 1
    return True


@jit(inline="always")  # see _GLUE_INLINE
def _model_turn(sh, model, scratch, last, gettime, now, last_warm):
    """One piece of model work: the oldest queued frame, or a warm-up (the step on the last
    frame, not committed) when ``model_warm`` has passed since the last step. A queued frame
    whose step's code last ran more than ``4 model_warm`` ago (after a sleep) is preceded by a
    warm-up: on the shared VM a cold step took twice as long at p50 and longer in the tail.
    Returns the new ``last_warm``."""
    st = sh.state[0]
    warm_every = sh.settings[0].model_warm
    job_e, job_q, job_dt = scratch
    warm = job_dt[0] > 0.0 and warm_every > 0.0 and now - last_warm >= warm_every
    pending = st.job_write > st.job_done
    if pending and not (warm and now - last_warm >= 4.0 * warm_every):
        _model_job(sh, model, scratch, last, gettime)
        return _now(gettime, st.ts)
    if warm:
        dt = job_dt[0]
        _model_frame(
            job_q, job_e, dt, st.model_time + dt, model.g0, model.g1, model.g2, model.g3,
            model.g4, model.out_of_range, model.floats, model.ints, np.bool_(False),
        )  # fmt: skip
        return _now(gettime, st.ts)
    return last_warm


@jit
def _read_shared(gettime, st, n, est, angles):
    """A consistent copy of the estimate and the angles (seqlock); returns the flags."""
    ts = st.ts
    while True:
        _now(gettime, ts)  # also a compiler barrier: the loads below are made again each turn
        s1 = st.seq
        if s1 % 2 == 1:
            continue  # the Python side is writing
        est_time = st.est_time
        have_est = st.have_est
        have_ang = st.have_ang
        for k in range(n):
            est[k] = st.est[k]
            angles[k] = st.ang[k]
        if st.seq == s1:
            return est_time, have_est != 0, have_ang != 0


@jit
def command_loop(sh, assistance, actuator, model, io):
    """The 1 kHz command loop; returns when a stop was requested and the command is zero
    (or after the settings' ``ramp_limit``). Runs without the GIL (see the module's docstring).

    ``sh``: the ``command_shared.Shared`` views (settings, state, rings); ``assistance``: the sides'
    assistance parameters and states and the command (``(params, states, command)``);
    ``actuator``: the simulated actuator's state (``nmbc.runtime._kernels.Actuator``, stepped
    if the settings' ``has_actuator``); ``model``: ``command_shared.ModelParts``; ``io``:
    ``command_shared.Io``.

    With ``has_model`` it also steps the model (``nmbc.model``'s fused frame kernel on the
    stepper's own buffers) on the frames the Python side queues, while it waits for a deadline
    (not closer to it than ``model_margin``) or right after a tick, and between frames runs
    the same step uncommitted on the last frame every ``model_warm`` while it spins: on the
    shared VM a step whose code and data were last touched 10 ms before takes several times as
    long as a warm one.
    """
    cfg = sh.settings[0]
    st = sh.state[0]
    ring = sh.ring
    a_p, a_s, cmd = assistance
    gettime, nanosleep, push = io
    ts = st.ts
    has_model = cfg.has_model
    has_act = cfg.has_actuator
    n_c = sh.job_data.shape[1] - cfg.n_channels
    # a frame's excitations, angles and step (0 until a frame was stepped: nothing to warm
    # up on before)
    scratch = (np.zeros(max(cfg.n_channels, 1)), np.zeros(max(n_c, 1)), np.zeros(1))
    last = np.zeros(max(model.torques.shape[0], 1)) if has_model else np.zeros(1)
    margin = cfg.model_margin
    last_warm = -math.inf
    n = cmd.shape[0]
    period = cfg.period
    spin = cfg.spin
    limit = cfg.limit
    max_step = cfg.max_step
    ramp_limit = cfg.ramp_limit
    cmd_handle = cfg.command_outlet
    act_handle = cfg.actuator_outlet
    act_out = actuator.out
    est = np.zeros(n)
    angles = np.zeros(n)
    targets = np.zeros(n)
    sl = np.zeros(2, dtype=np.int64)
    last_latency_input = -math.inf
    start = _now(gettime, ts)
    st.start = start
    st.running = 1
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
                last_warm = _model_turn(sh, model, scratch, last, gettime, now, last_warm)
        t_wake = _now(gettime, ts)
        if st.reset != 0:
            for k in range(n):
                ck.assistance_reset(a_s[k])
            st.fault = 0
            st.tripped = 0
            st.model_fault = 0
            st.has_last = 0  # as the safety monitor's reset forgets its last estimate
            st.reset = 0
        stopping = st.stop != 0
        if stopping and stop_time != stop_time:
            stop_time = t_wake
        tripped = st.tripped != 0
        est_time, have_est, have_ang = _read_shared(gettime, st, n, est, angles)
        faulted = command_tick(
            t_wake, est, est_time, have_est, tripped, stopping, a_p, a_s, limit, max_step,
            targets, cmd,
        )  # fmt: skip
        if faulted >= 0 and st.fault == 0:
            st.fault = faulted * 16 + a_s[faulted].fault
        t_pub = _now(gettime, ts)
        if cmd_handle != 0 and push(cmd_handle, cmd.ctypes.data, t_pub, 1) != 0:
            st.push_errors += 1
        if has_act and have_ang:
            _actuator_step(actuator, cmd, angles)
            if act_handle != 0 and push(act_handle, act_out.ctypes.data, t_pub, 1) != 0:
                st.push_errors += 1
        t_done = _now(gettime, ts)
        row = ring[st.head % ring.shape[0]]
        row.time = t_pub
        row.tick = t_done - t_wake
        row.wake = t_wake - t_next
        if have_est and est_time != last_latency_input:
            row.latency_input = est_time
            last_latency_input = est_time
        else:
            row.latency_input = math.nan
        for k in range(n):
            row.command[k] = cmd[k]
            row.actuator[k] = act_out[k] if has_act and have_ang else math.nan
        _now(gettime, ts)  # a compiler barrier: the row is stored before the head moves
        st.head += 1  # the reader takes the rows below the head
        st.ticks += 1
        t_next, missed, skipped = schedule_advance(t_next, period, t_done)
        st.missed += missed
        st.skipped += skipped
        if has_model:  # the frames that came while the kernel was too close to the deadline
            while st.job_write > st.job_done:
                now = _now(gettime, ts)
                if t_next - now <= margin:
                    break
                last_warm = _model_turn(sh, model, scratch, last, gettime, now, last_warm)
        if stopping:
            at_zero = True
            for k in range(n):
                if cmd[k] != 0.0:
                    at_zero = False
            if at_zero or t_done - stop_time > ramp_limit:
                st.ramp_down = t_done - stop_time
                break
    st.end = _now(gettime, ts)
    st.done = 1
    return 0
