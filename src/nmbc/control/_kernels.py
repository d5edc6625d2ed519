"""Numba kernels of the control stage: assistance, torque controller, SEA plant, 1 kHz simulation.

Kernels take only arrays and scalars. Parameters and states are flat float64 arrays whose layout
is given by the index constants below; the typed wrappers in :mod:`nmbc.control.assistance`,
:mod:`nmbc.control.controller` and :mod:`nmbc.control.sea` build and name them. The per-tick
kernels (:func:`_assistance_step`, :func:`_controller_step`, :func:`_plant_tick`) are called
both one tick at a time by the runtime and inside the compiled batch loops, so the simulated and
the real loop run the same code. Slow obvious twins live in ``tests/reference/control.py``.
"""

from __future__ import annotations

import math

import numpy as np

from nmbc._numba import jit

# ---- assistance: parameters ------------------------------------------------------------------
A_RATIO = 0  # support ratio 0..1
A_LIMIT = 1  # N·m
A_RATE = 2  # N·m/s
A_MAX_AGE = 3  # s
A_DT = 4  # s, tick of the assistance stage
A_N_PARAMS = 5
# ---- assistance: state -----------------------------------------------------------------------
AS_CMD = 0  # last command, N·m
AS_FAULT = 1  # 0 = none, else a FAULT_* code (latched)
AS_INIT = 2  # 0 until the first valid sample
AS_N_STATE = 3

FAULT_NONE = 0
FAULT_NONFINITE_INPUT = 1
FAULT_STALE_INPUT = 2
FAULT_EXTERNAL = 3
FAULT_NONFINITE_MEASUREMENT = 4
FAULT_NONFINITE_COMMAND = 5

# ---- controller: parameters ------------------------------------------------------------------
C_KFF = 0  # 1 + Kp, gain of the reference (feedforward + proportional)
C_KP = 1
C_KD = 2  # s
C_FS = 3  # Hz, for the backward-difference derivative
C_DA = 4  # pole of the derivative low-pass (0 = none)
C_F = 5  # 5..9: Q·Pn⁻¹ biquad b0 b1 b2 a1 a2 (direct form II transposed)
C_Q = 10  # 10..14: Q biquad b0 b1 b2 a1 a2
C_ALPHA = 15
C_TAU_LIMIT = 16  # N·m, clip of the motor torque command
C_DOB_DELAY = 17  # ticks on the Q path (≥ 1)
C_N_PARAMS = 18
# ---- controller: state -----------------------------------------------------------------------
CS_INIT = 0
CS_FAULT = 1
CS_Y_PREV = 2
CS_DERIV = 3
CS_F = 4  # 4, 5
CS_Q = 6  # 6, 7
CS_DHAT = 8  # last disturbance estimate, N·m
CS_U = 9  # last inner-loop reference, N·m
CS_HIST = 10  # 10..17: u[n-1], u[n-2], ... (anti-windup corrected)
MAX_DOB_DELAY = 8
CS_N_STATE = CS_HIST + MAX_DOB_DELAY

# ---- plant: parameters -----------------------------------------------------------------------
P_K = 0  # N·m/rad
P_COULOMB = 1  # N·m
P_COULOMB_W = 2  # rad/s
P_PEAK = 3  # N·m
P_W_MAX = 4  # rad/s
P_BAND = 5  # rad/s
P_QUANT = 6  # rad, deflection encoder step (0 = none)
P_FS = 7  # Hz
P_N_PARAMS = 8


# ---- assistance ------------------------------------------------------------------------------
@jit
def _assistance_step(params, state, torque, age):
    """One tick of the assistance stage; returns the support command in N·m.

    ``torque`` is the estimated biological torque (OpenSim sign), ``age`` how old it is in s.
    A non-finite torque or age, or an age above the maximum, latches a fault: the command is
    0 from then on, until the state is reset. Otherwise the command is ratio × torque, limited
    to ±limit and slewed at most rate × dt per tick from the previous command.
    """
    if state[AS_FAULT] != FAULT_NONE:
        state[AS_CMD] = 0.0
        return 0.0
    if not (math.isfinite(torque) and math.isfinite(age)) or age < 0.0:
        state[AS_FAULT] = FAULT_NONFINITE_INPUT
        state[AS_CMD] = 0.0
        return 0.0
    if age > params[A_MAX_AGE]:
        state[AS_FAULT] = FAULT_STALE_INPUT
        state[AS_CMD] = 0.0
        return 0.0
    lim = params[A_LIMIT]
    target = params[A_RATIO] * torque
    if target > lim:
        target = lim
    elif target < -lim:
        target = -lim
    step = params[A_RATE] * params[A_DT]
    prev = state[AS_CMD]
    if target > prev + step:
        target = prev + step
    elif target < prev - step:
        target = prev - step
    # the slewed value lies between two values within ±lim, so it is within ±lim too
    state[AS_CMD] = target
    state[AS_INIT] = 1.0
    return target


@jit
def _assistance_run(params, state, torques, ages, out):
    """:func:`_assistance_step` over arrays (``out[i]`` for ``torques[i]``, ``ages[i]``)."""
    for i in range(torques.shape[0]):
        out[i] = _assistance_step(params, state, torques[i], ages[i])


@jit
def _assistance_sides(params, states, torques, age, out):
    """:func:`_assistance_step` for every side at once: rows of ``params`` and ``states``,
    ``out[i]`` for ``torques[i]``, all estimated ``age`` s ago. Returns the number of sides
    with a latched fault after the step (the runtime's per-tick call for both ankles)."""
    n_faulted = 0
    for i in range(torques.shape[0]):
        out[i] = _assistance_step(params[i], states[i], torques[i], age)
        if states[i, AS_FAULT] != FAULT_NONE:
            n_faulted += 1
    return n_faulted


# ---- controller ------------------------------------------------------------------------------
@jit
def _biquad(params, p0, state, s0, x):
    # direct form II transposed: y = b0 x + z1; z1 = b1 x - a1 y + z2; z2 = b2 x - a2 y
    y = params[p0] * x + state[s0]
    state[s0] = params[p0 + 1] * x - params[p0 + 3] * y + state[s0 + 1]
    state[s0 + 1] = params[p0 + 2] * x - params[p0 + 4] * y
    return y


@jit
def _biquad_rest(params, p0, state, s0, x):
    # the state a biquad holds after a constant input x for ever (DC gain × x at its output)
    num = params[p0] + params[p0 + 1] + params[p0 + 2]
    den = 1.0 + params[p0 + 3] + params[p0 + 4]
    y = x * num / den
    state[s0] = y - params[p0] * x
    state[s0 + 1] = params[p0 + 2] * x - params[p0 + 4] * y


@jit
def _controller_step(params, state, reference, measured):
    """One tick of the torque controller; returns the motor torque command in N·m.

    Inner loop ``τ_m = (1 + Kp) u − Kp τ_s − Kd dτ_s/dt`` on the measured spring torque τ_s;
    outer DOB ``d̂ = F τ_s − Q u[n − m]`` with ``F = Q·Pn⁻¹``, and ``u = r − α d̂``. The Q path
    sees the inner reference that the (possibly clipped) command really realised, so a
    saturated actuator does not wind the observer up. A non-finite reference or measurement, or
    a non-finite result, latches a fault and the command is 0 until the state is reset.
    """
    if state[CS_FAULT] != 0.0:
        return 0.0
    if not (math.isfinite(reference) and math.isfinite(measured)):
        state[CS_FAULT] = FAULT_NONFINITE_MEASUREMENT
        return 0.0
    nd = int(params[C_DOB_DELAY])
    if state[CS_INIT] == 0.0:
        # start at rest: the inner reference equals the measured torque, so d̂ starts at 0
        # (np.int64 offsets: literal ones would compile one copy of the biquad per offset)
        _biquad_rest(params, np.int64(C_F), state, np.int64(CS_F), measured)
        _biquad_rest(params, np.int64(C_Q), state, np.int64(CS_Q), measured)
        for i in range(nd):
            state[CS_HIST + i] = measured
        state[CS_Y_PREV] = measured
        state[CS_DERIV] = 0.0
        state[CS_INIT] = 1.0
    raw = (measured - state[CS_Y_PREV]) * params[C_FS]
    a = params[C_DA]
    deriv = a * state[CS_DERIV] + (1.0 - a) * raw
    f = _biquad(params, np.int64(C_F), state, np.int64(CS_F), measured)
    q = _biquad(params, np.int64(C_Q), state, np.int64(CS_Q), state[CS_HIST + nd - 1])
    dhat = f - q
    u = reference - params[C_ALPHA] * dhat
    kff = params[C_KFF]
    fb = params[C_KP] * measured + params[C_KD] * deriv
    tau = kff * u - fb
    lim = params[C_TAU_LIMIT]
    if tau > lim:
        tau = lim
    elif tau < -lim:
        tau = -lim
    if not math.isfinite(tau):
        state[CS_FAULT] = FAULT_NONFINITE_COMMAND
        return 0.0
    for i in range(nd - 1, 0, -1):
        state[CS_HIST + i] = state[CS_HIST + i - 1]
    state[CS_HIST] = (tau + fb) / kff
    state[CS_Y_PREV] = measured
    state[CS_DERIV] = deriv
    state[CS_DHAT] = dhat
    state[CS_U] = u
    return tau


@jit
def _controller_run(params, state, references, measured, out):
    """:func:`_controller_step` over arrays (open loop: the measurements are given)."""
    for i in range(references.shape[0]):
        out[i] = _controller_step(params, state, references[i], measured[i])


# ---- plant -----------------------------------------------------------------------------------
@jit
def _measure(pp, x):
    """Spring torque as the device measures it: k × (deflection on the encoder grid)."""
    q = pp[P_QUANT]
    if q > 0.0:
        return pp[P_K] * q * math.floor(x[0] / q + 0.5)
    return pp[P_K] * x[0]


@jit
def _available_torque(pp, command, speed):
    """Motor torque the drive delivers for ``command`` at motor speed ``speed`` (output side)."""
    peak = pp[P_PEAK]
    tau = command
    if tau > peak:
        tau = peak
    elif tau < -peak:
        tau = -peak
    if tau * speed > 0.0:
        # driving in the direction of motion: voltage limit near the maximum speed
        frac = (pp[P_W_MAX] - abs(speed)) / pp[P_BAND]
        if frac < 0.0:
            frac = 0.0
        elif frac > 1.0:
            frac = 1.0
        avail = peak * frac
        if tau > avail:
            tau = avail
        elif tau < -avail:
            tau = -avail
    return tau


@jit
def _plant_tick(pp, ad, bd, cbar, dbar, x, command, joint_speed, out3):
    """Advance the SEA one tick with ``command`` held and the joint at ``joint_speed``.

    State ``x = [deflection rad, motor speed rad/s]`` (motor side, reflected to the output) is
    updated in place with the exact zero-order-hold solution. ``out3`` receives the applied
    motor torque, the tick-average spring torque and the tick-average port torque (N·m).
    """
    speed = x[1]
    tau = _available_torque(pp, command, speed)
    friction = pp[P_COULOMB] * math.tanh(speed / pp[P_COULOMB_W])
    u0 = tau - friction
    u1 = joint_speed
    out3[0] = tau
    out3[1] = cbar[0, 0] * x[0] + cbar[0, 1] * x[1] + dbar[0, 0] * u0 + dbar[0, 1] * u1
    out3[2] = cbar[1, 0] * x[0] + cbar[1, 1] * x[1] + dbar[1, 0] * u0 + dbar[1, 1] * u1
    x0 = ad[0, 0] * x[0] + ad[0, 1] * x[1] + bd[0, 0] * u0 + bd[0, 1] * u1
    x1 = ad[1, 0] * x[0] + ad[1, 1] * x[1] + bd[1, 0] * u0 + bd[1, 1] * u1
    x[0] = x0
    x[1] = x1


# ---- closed loop -----------------------------------------------------------------------------
@jit
def _queue_command(pending, u):
    """Queue command ``u`` behind the ``pending`` ones (the drive's delay, in ticks) and return
    the command due now (``u`` itself without a delay)."""
    nd = pending.shape[0]
    if nd == 0:
        return u
    applied = pending[0]
    for j in range(nd - 1):
        pending[j] = pending[j + 1]
    pending[nd - 1] = u
    return applied


@jit
def _closed_loop_tick(cp, cs, pp, ad, bd, cbar, dbar, x, pending, reference, joint_speed, out3):
    """One tick of the device: measure, control, queue the command, advance the plant.

    The sequence of ``TorqueController.step(reference, SeaPlant.measure())`` then
    ``SeaPlant.advance`` (the same kernels, in one call). Returns the spring torque measured
    after the tick (N·m); ``out3`` as in :func:`_plant_tick`.
    """
    u = _controller_step(cp, cs, reference, _measure(pp, x))
    _plant_tick(pp, ad, bd, cbar, dbar, x, _queue_command(pending, u), joint_speed, out3)
    return _measure(pp, x)


@jit
def _simulate(cp, cs, pp, ad, bd, cbar, dbar, x, pending, reference, joint_angle, out):
    """Run controller and plant together for ``reference.shape[0]`` ticks.

    ``joint_angle`` has one more sample than ``reference`` (rad at each tick, the joint moving
    linearly in between). ``pending`` holds the commands not yet applied (length = delay).
    ``out`` rows: 0 spring torque at the tick (true), 1 measured, 2 command, 3 applied torque,
    4 motor speed, 5 tick-average spring torque, 6 tick-average port torque, 7 d̂.
    """
    n = reference.shape[0]
    fs = pp[P_FS]
    tmp = np.empty(3)
    for i in range(n):
        out[0, i] = pp[P_K] * x[0]
        y = _measure(pp, x)
        out[1, i] = y
        u = _controller_step(cp, cs, reference[i], y)
        out[2, i] = u
        applied = _queue_command(pending, u)
        v = (joint_angle[i + 1] - joint_angle[i]) * fs
        out[4, i] = x[1]
        _plant_tick(pp, ad, bd, cbar, dbar, x, applied, v, tmp)
        out[3, i] = tmp[0]
        out[5, i] = tmp[1]
        out[6, i] = tmp[2]
        out[7, i] = cs[CS_DHAT]
