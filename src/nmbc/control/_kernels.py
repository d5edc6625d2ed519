"""Numba kernels of the control stage: assistance, torque controller, SEA plant, 1 kHz simulation.

Parameters and states are numpy record arrays (the structured dtypes below), read and written
by field name in the kernels (``params.ratio``, ``state.fault``); the typed wrappers in
:mod:`nmbc.control.assistance`, :mod:`nmbc.control.controller` and :mod:`nmbc.control.sea`
fill them. A kernel that works on one side takes its records (``params[i]``, a view of row
``i``); the entry points Python calls take ``(1,)`` or ``(n,)`` arrays, so the record is
always a view of the caller's memory and each kernel keeps one compiled signature. The per-tick
kernels (:func:`_assistance_step`, :func:`_controller_step`, :func:`_plant_tick`) are called
both one tick at a time by the runtime and inside the compiled batch loops, so the simulated and
the real loop run the same code. Slow obvious twins live in ``tests/reference/control.py``.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from nmbc._numba import jit

_F, _I = np.float64, np.int64

#: Assistance parameters of one side.
ASSISTANCE = np.dtype(
    [
        ("ratio", _F),  # support ratio 0..1
        ("limit", _F),  # N·m
        ("rate", _F),  # N·m/s
        ("max_age", _F),  # s
        ("dt", _F),  # s, tick of the assistance stage
    ],
    align=True,
)
#: Assistance state of one side.
ASSISTANCE_STATE = np.dtype(
    [
        ("cmd", _F),  # last command, N·m
        ("fault", _I),  # an AssistanceFault (latched)
        ("init", _F),  # 0 until the first valid sample
    ],
    align=True,
)


class AssistanceFault(IntEnum):
    """Why the assistance latched its command to zero (the kernels' fault codes; the torque
    controller uses ``NONFINITE_MEASUREMENT`` and ``NONFINITE_COMMAND``).

    Not to be confused with :class:`nmbc.runtime.Fault`, the runtime's record of a fault.
    """

    NONE = 0
    NONFINITE_INPUT = 1
    STALE_INPUT = 2
    EXTERNAL = 3
    NONFINITE_MEASUREMENT = 4
    NONFINITE_COMMAND = 5


#: The longest DOB delay on the Q path, ticks (the length of the state's history).
_MAX_DOB_DELAY = 8

#: Torque controller parameters.
CONTROLLER = np.dtype(
    [
        ("kff", _F),  # 1 + Kp, gain of the reference (feedforward + proportional)
        ("kp", _F),
        ("kd", _F),  # s
        ("fs", _F),  # Hz, for the backward-difference derivative
        ("da", _F),  # pole of the derivative low-pass (0 = none)
        ("f", _F, (5,)),  # Q·Pn⁻¹ biquad b0 b1 b2 a1 a2 (direct form II transposed)
        ("q", _F, (5,)),  # Q biquad b0 b1 b2 a1 a2
        ("alpha", _F),
        ("tau_limit", _F),  # N·m, clip of the motor torque command
        ("dob_delay", _I),  # ticks on the Q path (1 .. the history's length)
    ],
    align=True,
)
#: Torque controller state.
CONTROLLER_STATE = np.dtype(
    [
        ("init", _F),
        ("fault", _I),  # an AssistanceFault code, latched
        ("y_prev", _F),
        ("deriv", _F),
        ("f", _F, (2,)),  # the biquads' two delay registers
        ("q", _F, (2,)),
        ("dhat", _F),  # last disturbance estimate, N·m
        ("u", _F),  # last inner-loop reference, N·m
        ("hist", _F, (_MAX_DOB_DELAY,)),  # u[n-1], u[n-2], ... (anti-windup corrected)
    ],
    align=True,
)

#: SEA plant parameters.
PLANT = np.dtype(
    [
        ("k", _F),  # N·m/rad
        ("coulomb", _F),  # N·m
        ("coulomb_w", _F),  # rad/s
        ("peak", _F),  # N·m
        ("w_max", _F),  # rad/s
        ("band", _F),  # rad/s
        ("quant", _F),  # rad, deflection encoder step (0 = none)
        ("fs", _F),  # Hz
    ],
    align=True,
)


# ---- assistance ------------------------------------------------------------------------------
@jit
def _assistance_step(params, state, torque, age):
    """One tick of the assistance stage; returns the support command in N·m.

    ``torque`` is the estimated biological torque (OpenSim sign), ``age`` how old it is in s.
    A non-finite torque or age, or an age above the maximum, latches a fault: the command is
    0 from then on, until the state is reset. Otherwise the command is ratio × torque, limited
    to ±limit and slewed at most rate × dt per tick from the previous command.
    """
    if state.fault != AssistanceFault.NONE:
        state.cmd = 0.0
        return 0.0
    if not (math.isfinite(torque) and math.isfinite(age)) or age < 0.0:
        state.fault = AssistanceFault.NONFINITE_INPUT
        state.cmd = 0.0
        return 0.0
    if age > params.max_age:
        state.fault = AssistanceFault.STALE_INPUT
        state.cmd = 0.0
        return 0.0
    lim = params.limit
    target = params.ratio * torque
    if target > lim:
        target = lim
    elif target < -lim:
        target = -lim
    step = params.rate * params.dt
    prev = state.cmd
    if target > prev + step:
        target = prev + step
    elif target < prev - step:
        target = prev - step
    # the slewed value lies between two values within ±lim, so it is within ±lim too
    state.cmd = target
    state.init = 1.0
    return target


@jit
def _assistance_one(params, state, torque, age):
    """:func:`_assistance_step` on row 0 of ``(1,)`` record arrays (the call from Python)."""
    return _assistance_step(params[0], state[0], torque, age)


@jit
def _assistance_run(params, state, torques, ages, out):
    """:func:`_assistance_step` over arrays (``out[i]`` for ``torques[i]``, ``ages[i]``) on row
    0 of ``(1,)`` record arrays."""
    p, s = params[0], state[0]
    for i in range(torques.shape[0]):
        out[i] = _assistance_step(p, s, torques[i], ages[i])


@jit
def _assistance_trip(state):
    """Latch an external fault (unless one is latched) and zero the command."""
    if state.fault == AssistanceFault.NONE:
        state.fault = AssistanceFault.EXTERNAL
    state.cmd = 0.0


@jit
def _assistance_reset(state):
    """Clear the latched fault and the command (the state at construction)."""
    state.cmd = 0.0
    state.fault = AssistanceFault.NONE
    state.init = 0.0


@jit
def _assistance_sides(params, states, torques, age, out):
    """:func:`_assistance_step` for every side at once: rows of ``params`` and ``states``,
    ``out[i]`` for ``torques[i]``, all estimated ``age`` s ago. Returns the number of sides
    with a latched fault after the step (the runtime's per-tick call for both ankles)."""
    n_faulted = 0
    for i in range(torques.shape[0]):
        out[i] = _assistance_step(params[i], states[i], torques[i], age)
        if states[i].fault != AssistanceFault.NONE:
            n_faulted += 1
    return n_faulted


# ---- controller ------------------------------------------------------------------------------
@jit
def _biquad(c, z, x):
    """Direct form II transposed: ``c`` = b0 b1 b2 a1 a2, ``z`` the two delay registers."""
    # y = b0 x + z1; z1 = b1 x - a1 y + z2; z2 = b2 x - a2 y
    y = c[0] * x + z[0]
    z[0] = c[1] * x - c[3] * y + z[1]
    z[1] = c[2] * x - c[4] * y
    return y


@jit
def _biquad_rest(c, z, x):
    # the state a biquad holds after a constant input x for ever (DC gain × x at its output)
    num = c[0] + c[1] + c[2]
    den = 1.0 + c[3] + c[4]
    y = x * num / den
    z[0] = y - c[0] * x
    z[1] = c[2] * x - c[4] * y


@jit
def _controller_step(params, state, reference, measured):
    """One tick of the torque controller; returns the motor torque command in N·m.

    Inner loop ``τ_m = (1 + Kp) u − Kp τ_s − Kd dτ_s/dt`` on the measured spring torque τ_s;
    outer DOB ``d̂ = F τ_s − Q u[n − m]`` with ``F = Q·Pn⁻¹``, and ``u = r − α d̂``. The Q path
    sees the inner reference that the (possibly clipped) command really realised, so a
    saturated actuator does not wind the observer up. A non-finite reference or measurement, or
    a non-finite result, latches a fault and the command is 0 until the state is reset.
    """
    if state.fault != 0:
        return 0.0
    if not (math.isfinite(reference) and math.isfinite(measured)):
        state.fault = AssistanceFault.NONFINITE_MEASUREMENT
        return 0.0
    nd = params.dob_delay
    hist = state.hist
    if state.init == 0.0:
        # start at rest: the inner reference equals the measured torque, so d̂ starts at 0
        _biquad_rest(params.f, state.f, measured)
        _biquad_rest(params.q, state.q, measured)
        for i in range(nd):
            hist[i] = measured
        state.y_prev = measured
        state.deriv = 0.0
        state.init = 1.0
    raw = (measured - state.y_prev) * params.fs
    a = params.da
    deriv = a * state.deriv + (1.0 - a) * raw
    f = _biquad(params.f, state.f, measured)
    q = _biquad(params.q, state.q, hist[nd - 1])
    dhat = f - q
    u = reference - params.alpha * dhat
    kff = params.kff
    fb = params.kp * measured + params.kd * deriv
    tau = kff * u - fb
    lim = params.tau_limit
    if tau > lim:
        tau = lim
    elif tau < -lim:
        tau = -lim
    if not math.isfinite(tau):
        state.fault = AssistanceFault.NONFINITE_COMMAND
        return 0.0
    for i in range(nd - 1, 0, -1):
        hist[i] = hist[i - 1]
    hist[0] = (tau + fb) / kff
    state.y_prev = measured
    state.deriv = deriv
    state.dhat = dhat
    state.u = u
    return tau


@jit
def _controller_one(params, state, reference, measured):
    """:func:`_controller_step` on row 0 of ``(1,)`` record arrays (the call from Python)."""
    return _controller_step(params[0], state[0], reference, measured)


@jit
def _controller_run(params, state, references, measured, out):
    """:func:`_controller_step` over arrays (open loop: the measurements are given), on row 0
    of ``(1,)`` record arrays."""
    p, s = params[0], state[0]
    for i in range(references.shape[0]):
        out[i] = _controller_step(p, s, references[i], measured[i])


# ---- plant -----------------------------------------------------------------------------------
@jit
def _measure(pp, x):
    """Spring torque as the device measures it: k × (deflection on the encoder grid)."""
    q = pp.quant
    if q > 0.0:
        return pp.k * q * math.floor(x[0] / q + 0.5)
    return pp.k * x[0]


@jit
def _available_torque(pp, command, speed):
    """Motor torque the drive delivers for ``command`` at motor speed ``speed`` (output side)."""
    peak = pp.peak
    tau = command
    if tau > peak:
        tau = peak
    elif tau < -peak:
        tau = -peak
    if tau * speed > 0.0:
        # driving in the direction of motion: voltage limit near the maximum speed
        frac = (pp.w_max - abs(speed)) / pp.band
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
    friction = pp.coulomb * math.tanh(speed / pp.coulomb_w)
    u0 = tau - friction
    u1 = joint_speed
    out3[0] = tau
    out3[1] = cbar[0, 0] * x[0] + cbar[0, 1] * x[1] + dbar[0, 0] * u0 + dbar[0, 1] * u1
    out3[2] = cbar[1, 0] * x[0] + cbar[1, 1] * x[1] + dbar[1, 0] * u0 + dbar[1, 1] * u1
    x0 = ad[0, 0] * x[0] + ad[0, 1] * x[1] + bd[0, 0] * u0 + bd[0, 1] * u1
    x1 = ad[1, 0] * x[0] + ad[1, 1] * x[1] + bd[1, 0] * u0 + bd[1, 1] * u1
    x[0] = x0
    x[1] = x1


@jit
def _plant_measure(pp, x):
    """:func:`_measure` on row 0 of a ``(1,)`` record array (the call from Python)."""
    return _measure(pp[0], x)


@jit
def _plant_advance(pp, ad, bd, cbar, dbar, x, command, joint_speed, out3):
    """:func:`_plant_tick` on row 0 of a ``(1,)`` record array (the call from Python)."""
    _plant_tick(pp[0], ad, bd, cbar, dbar, x, command, joint_speed, out3)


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
def _closed_loop_one(cp, cs, pp, ad, bd, cbar, dbar, x, pending, reference, joint_speed, out3):
    """:func:`_closed_loop_tick` on row 0 of ``(1,)`` record arrays (the call from Python)."""
    return _closed_loop_tick(
        cp[0], cs[0], pp[0], ad, bd, cbar, dbar, x, pending, reference, joint_speed, out3
    )


@jit
def _simulate(c_params, c_state, p_params, ad, bd, cbar, dbar, x, pending, reference,
              joint_angle, out):  # fmt: skip
    """Run controller and plant together for ``reference.shape[0]`` ticks (on row 0 of the
    ``(1,)`` record arrays ``c_params``, ``c_state``, ``p_params``).

    ``joint_angle`` has one more sample than ``reference`` (rad at each tick, the joint moving
    linearly in between). ``pending`` holds the commands not yet applied (length = delay).
    ``out`` rows: 0 spring torque at the tick (true), 1 measured, 2 command, 3 applied torque,
    4 motor speed, 5 tick-average spring torque, 6 tick-average port torque, 7 d̂.
    """
    n = reference.shape[0]
    cp, cs, pp = c_params[0], c_state[0], p_params[0]
    fs = pp.fs
    tmp = np.empty(3)
    for i in range(n):
        out[0, i] = pp.k * x[0]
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
        out[7, i] = cs.dhat
