"""Numba kernels of the calibration objective (kernel API: arrays and scalars only).

Trials are concatenated along the frame axis; ``offsets[t]:offsets[t + 1]`` are trial ``t``'s
frames. Per-muscle arrays are muscle-major ``(n_muscles, n_frames)`` so that one muscle's
trajectory is contiguous.

The muscle itself is simulated by the model's own kernels
(:func:`nmbc.muscle._kernels._activation_trajectory` and ``_muscle_trajectory``), so calibration
sees exactly the forces that :meth:`nmbc.model.EmgDrivenModel.estimate` computes at run time.

Parallelism (``prange``, both cores): with an elastic tendon one job per (muscle, trial) runs
the activation and then the muscle-tendon unit (each frame's equilibrium starts from the
previous one) — one parallel region per evaluation, because on a shared machine every barrier
waits for the slowest, possibly preempted, thread. With a stiff tendon activations run one job
per (muscle, trial), then the muscle-tendon units one job per chunk of frames,
where a frame depends only on the previous frame's fibre length (for the velocity), so a chunk
that starts one frame early reproduces the sequential result exactly. Sums are taken over
fixed blocks in a fixed order, so the cost does not depend on the number of threads; the
torque sums are serial (microseconds).

The slow, obvious twins of these kernels are in ``tests/reference/calibration_reference.py``.
"""

from __future__ import annotations

import os

# OpenMP threads that spin while waiting (libgomp's default) make every parallel region wait
# for a preempted thread on a shared machine: measured here under load (4 jobs on 2 cores), one
# elastic muscle over 8000 frames took 15 ms with spinning threads, 2.4 ms with passive ones
# and 2.8 ms on one thread. Passive waiting is the default from here on unless the user set it;
# it must be set before numba starts its OpenMP pool (the first parallel kernel call).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
from numba import prange, types
from numba.extending import intrinsic

from nmbc._numba import jit
from nmbc.muscle import kernels as mk

#: Frames per block of the cost sums (fixed, so the sums do not depend on the thread count).
SUM_BLOCK = 512

#: The fibre-length penalty's forms, by name; a kernel's ``form`` argument is the position here.
#: "deviation": weight * |l/L_opt - 1| ** exponent when l/L_opt is outside [low, high];
#: "excess": weight * (distance of l/L_opt outside [low, high]) ** exponent.
PENALTY_FORMS = ("deviation", "excess")
_EXCESS = PENALTY_FORMS.index("excess")


@jit(inline="always")
def _length_penalty(lnorm, low, high, weight, exponent, form):
    """Penalty of one normalised fibre length (0 inside ``[low, high]`` or for NaN)."""
    if not (lnorm < low or lnorm > high):
        return 0.0  # inside, or NaN
    d = (low - lnorm if lnorm < low else lnorm - high) if form == _EXCESS else abs(lnorm - 1.0)
    if exponent == 2.0:
        return weight * d * d
    if exponent == 1.0:
        return weight * d
    return weight * d**exponent


@jit
def _chunk_table(muscles, segments, chunk):
    """Jobs of the muscle-tendon pass: ``(k, start, end)`` rows, ``k`` indexing ``muscles``.

    ``segments`` ``(n, 2)`` are the ``[start, stop)`` frame ranges simulated (the trials, or
    the pieces of them a caller asked for). ``chunk <= 0`` gives one job per (muscle,
    segment); otherwise each segment is cut into pieces of at most ``chunk`` frames.
    """
    n_s = segments.shape[0]
    count = 0
    for _k in range(muscles.shape[0]):
        for t in range(n_s):
            n = segments[t, 1] - segments[t, 0]
            if chunk <= 0 or n <= chunk:
                count += 1
            else:
                count += (n + chunk - 1) // chunk
    table = np.empty((count, 3), dtype=np.int64)
    j = 0
    for k in range(muscles.shape[0]):
        for t in range(n_s):
            s = segments[t, 0]
            e = segments[t, 1]
            step = e - s if (chunk <= 0 or e - s <= chunk) else chunk
            if step <= 0:
                step = 1
            a = s
            while a < e:
                b = a + step
                if b > e:
                    b = e
                table[j, 0] = k
                table[j, 1] = a
                table[j, 2] = b
                j += 1
                a = b
    return table[:j]


@jit(parallel=True)
def _compute_muscles(muscles, time, exc, lmt, offsets, segments, P, opts, sets, bx, cf, sz, wtab,
                     chunk, pen_w, pen_low, pen_high, pen_weight, pen_exp, pen_form,
                     act, force, lnorm, pen_out, fail_out, keep_act=0):  # fmt: skip
    """Forces of the muscles ``muscles`` over all trials with parameters ``P``.

    Parameters
    ----------
    muscles
        ``(K,)`` muscle indices (columns of ``P``, rows of ``exc``/``lmt``).
    time, exc, lmt, offsets
        Concatenated trials: ``(N,)`` s, ``(M, N)`` excitations, ``(M, N)`` m.
    segments
        ``(S, 2)`` ``[start, stop)`` frame ranges whose muscle-tendon units are simulated, each
        inside one trial, in order: the trials themselves, or pieces of them (the fibre state
        restarts at each piece's first frame; frames outside every piece are not computed and
        keep what ``force``/``lnorm`` held). Activations are always computed over whole trials.
    P, opts, sets, bx, cf, sz
        The muscle model's packed parameters, options and curves (``nmbc.muscle._kernels``).
    wtab
        CEINMS-RT's velocity weights of every frame (``nmbc.muscle._kernels.trace_table`` of
        ``time`` and ``offsets``: they depend on the times only, so they are computed once per
        objective), or an empty ``(0, TRACE_SIZE)`` table (nmbc's velocity needs none).
    chunk
        Frames per job for a stiff tendon (see the module docstring); 0 for one job per trial.
    pen_w
        ``(N,)`` weight of each frame in the fibre-length penalty (0: not counted).
    pen_low, pen_high, pen_weight, pen_exp, pen_form
        Penalty band (× L_opt), weight, exponent and form (its position in :data:`PENALTY_FORMS`).
    act, force, lnorm
        ``(K, N)`` outputs: activation, force (N) and fibre length / L_opt.
    keep_act
        1 when ``act`` already holds these muscles' activations (the parameter changed does not
        act on them: strength, lengths, v_max), which are then not recomputed.
    pen_out, fail_out
        ``(K,)`` outputs: weighted penalty sum and number of frames with a non-zero status.
    """
    n_k = muscles.shape[0]
    n_t = offsets.shape[0] - 1
    mode = mk.activation_mode(opts)
    if chunk <= 0:
        # One job per (muscle, trial) doing activation and muscle-tendon unit: a single
        # parallel region per call, so that a thread preempted by another process delays one
        # barrier only (the machine is shared).
        _whole_trials(muscles, time, exc, lmt, offsets, segments, P, opts, sets, bx, cf, sz,
                      wtab, mode, pen_w, pen_low, pen_high, pen_weight, pen_exp, pen_form, act,
                      force, lnorm, pen_out, fail_out, keep_act)  # fmt: skip
        return
    # Activations: one job per (muscle, trial).
    for job in prange(n_k * n_t):
        k = job // n_t
        t = job % n_t
        m = muscles[k]
        s = offsets[t]
        e = offsets[t + 1]
        if e > s and keep_act == 0:
            mk.unit_activation(time[s:e], exc[m, s:e], P, m, mode, act[k, s:e])
    table = _chunk_table(muscles, segments, chunk)
    n_jobs = table.shape[0]
    job_pen = np.zeros(n_jobs)
    job_fail = np.zeros(n_jobs, dtype=np.int64)
    n_s = segments.shape[0]
    for j in prange(n_jobs):
        k = table[j, 0]
        a = table[j, 1]
        b = table[j, 2]
        m = muscles[k]
        # A chunk that does not start a segment begins one frame early, for the velocity.
        first = a
        for t in range(n_s):
            if segments[t, 0] == a:
                first = -1
        lead = 0 if first == -1 else 1
        s = a - lead
        n = b - s
        f_ = np.empty(n)
        l_ = np.empty(n)
        v_ = np.empty(n)
        e_ = np.empty(n)
        p_ = np.empty(n)
        k_ = np.empty(n)
        st = np.zeros(n, dtype=np.int64)
        prm = P[:, m].copy()
        # Chunks serve the stiff tendon in nmbc mode only (no trace): no table.
        mk.muscle_trajectory(time[s:b], lmt[m, s:b], act[k, s:b], prm, opts, sets, bx, cf, sz,
                              wtab, np.int64(-1), f_, l_, v_, e_, p_, k_, st)  # fmt: skip
        lopt = mk.optimal_fiber_length(prm)
        pen = 0.0
        nf = 0
        for i in range(lead, n):
            g = s + i
            force[k, g] = f_[i]
            x = l_[i] / lopt
            lnorm[k, g] = x
            if pen_w[g] != 0.0:
                pen += pen_w[g] * _length_penalty(x, pen_low, pen_high, pen_weight, pen_exp,
                                                  pen_form)  # fmt: skip
            if st[i] != 0:
                nf += 1
        job_pen[j] = pen
        job_fail[j] = nf
    for k in range(n_k):
        pen_out[k] = 0.0
        fail_out[k] = 0
    for j in range(n_jobs):
        k = table[j, 0]
        pen_out[k] += job_pen[j]
        fail_out[k] += job_fail[j]


@jit(parallel=True)
def _whole_trials(muscles, time, exc, lmt, offsets, segments, P, opts, sets, bx, cf, sz, wtab,
                  mode, pen_w, pen_low, pen_high, pen_weight, pen_exp, pen_form, act, force,
                  lnorm, pen_out, fail_out, keep_act):  # fmt: skip
    """:func:`_compute_muscles` with one job per (muscle, segment) (elastic tendon).

    When the segments are the trials, a job computes its trial's activation first (one
    parallel region); otherwise the activations of whole trials come first, in a region of
    their own.
    """
    n_k = muscles.shape[0]
    n_t = offsets.shape[0] - 1
    n_s = segments.shape[0]
    whole = n_s == n_t
    for t in range(n_t if whole else 0):
        if segments[t, 0] != offsets[t] or segments[t, 1] != offsets[t + 1]:
            whole = False
    if not whole and keep_act == 0:
        for j in prange(n_k * n_t):
            k = j // n_t
            t = j % n_t
            m = muscles[k]
            s = offsets[t]
            e = offsets[t + 1]
            if e > s:
                mk.unit_activation(time[s:e], exc[m, s:e], P, m, mode, act[k, s:e])
    n_jobs = n_k * n_s
    job_pen = np.zeros(n_jobs)
    job_fail = np.zeros(n_jobs, dtype=np.int64)
    for j in prange(n_jobs):
        k = j // n_s
        t = j % n_s
        m = muscles[k]
        s = segments[t, 0]
        e = segments[t, 1]
        if e <= s:
            continue
        if whole and keep_act == 0:
            mk.unit_activation(time[s:e], exc[m, s:e], P, m, mode, act[k, s:e])
        n = e - s
        l_ = np.empty(n)
        v_ = np.empty(n)
        e_ = np.empty(n)
        p_ = np.empty(n)
        k_ = np.empty(n)
        st = np.zeros(n, dtype=np.int64)
        prm = P[:, m].copy()
        mk.muscle_trajectory(time[s:e], lmt[m, s:e], act[k, s:e], prm, opts, sets, bx, cf, sz,
                              wtab, s, force[k, s:e], l_, v_, e_, p_, k_, st)  # fmt: skip
        lopt = mk.optimal_fiber_length(prm)
        pen = 0.0
        nf = 0
        for i in range(n):
            g = s + i
            x = l_[i] / lopt
            lnorm[k, g] = x
            if pen_w[g] != 0.0:
                pen += pen_w[g] * _length_penalty(x, pen_low, pen_high, pen_weight, pen_exp,
                                                  pen_form)  # fmt: skip
            if st[i] != 0:
                nf += 1
        job_pen[j] = pen
        job_fail[j] = nf
    for k in range(n_k):
        pen_out[k] = 0.0
        fail_out[k] = 0
    for j in range(n_jobs):
        k = j // n_s
        pen_out[k] += job_pen[j]
        fail_out[k] += job_fail[j]


@jit
def _torques(force, ma, segments, out):
    """``out[n, d] = Σ_m force[m, n] ma[m, n, d]`` (all muscles) on the frames of
    ``segments`` (``(S, 2)`` ``[start, stop)``; the others are not simulated and keep 0)."""
    n_m = force.shape[0]
    n_d = ma.shape[2]
    for s in range(segments.shape[0]):
        for i in range(segments[s, 0], segments[s, 1]):
            for d in range(n_d):
                acc = 0.0
                for m in range(n_m):
                    acc += force[m, i] * ma[m, i, d]
                out[i, d] = acc


@jit
def _torque_error(muscles, new_force, force, torque, ma, tau_id, w, segments):
    """Weighted squared torque error with muscles ``muscles`` replaced by ``new_force``.

    ``torque`` is the committed torque ``(N, D)``; the candidate torque is
    ``torque + Σ_k (new_force[k] − force[muscles[k]]) ma[muscles[k]]``. Returns
    ``Σ_{n,d} w[n, d] (τ − τ_ID)²`` summed in fixed blocks of :data:`SUM_BLOCK` frames, over the
    frames of ``segments`` (every frame with a weight lies in one; the sums do not depend on
    how the frames are cut into segments).
    """
    n = torque.shape[0]
    n_d = torque.shape[1]
    n_k = muscles.shape[0]
    n_b = (n + SUM_BLOCK - 1) // SUM_BLOCK
    part = np.zeros(n_b)
    for s in range(segments.shape[0]):
        for i in range(segments[s, 0], segments[s, 1]):
            b = i // SUM_BLOCK  # each term added in frame order, as over every frame
            for d in range(n_d):
                wt = w[i, d]
                if wt == 0.0:
                    continue
                tau = torque[i, d]
                for k in range(n_k):
                    m = muscles[k]
                    tau += (new_force[k, i] - force[m, i]) * ma[m, i, d]
                r = tau - tau_id[i, d]
                part[b] += wt * r * r
    total = 0.0
    for b in range(n_b):
        total += part[b]
    return total


@jit
def _commit(muscles, new_force, new_lnorm, force, lnorm):
    """Copy the candidate rows of the muscles ``muscles`` into the committed arrays."""
    for k in range(muscles.shape[0]):
        m = muscles[k]
        force[m, :] = new_force[k, :]
        lnorm[m, :] = new_lnorm[k, :]


@jit
def _sum_ordered(x):
    """Sum in index order (reproducible)."""
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i]
    return s


# -- the online calibration's shared-memory ring (nmbc.calibration.online_process) -------------
# One writer process and one reader process share a row ring and two counters. A counter store
# must not become visible before the stores (rows written, or rows read) that precede it, and a
# counter load must precede the loads and stores after it: on x86 plain stores and loads keep
# that order, on ARM (the boards exoskeleton controllers run on) they need fences. numpy has
# none, so the counters are published and read here, next to a full hardware fence.


@intrinsic
def _fence(typingctx):
    """A sequentially consistent memory fence (LLVM ``fence seq_cst``)."""

    def codegen(context, builder, signature, args):
        builder.fence("seq_cst")
        return context.get_dummy_value()

    return types.none(), codegen


@jit
def _ring_publish(counters, index, value):
    """``counters[index] = value`` after every memory access before it (release)."""
    _fence()
    counters[index] = value


@jit
def _ring_read(counters, index):
    """``counters[index]``, before every memory access after it (acquire)."""
    value = counters[index]
    _fence()
    return value
