"""Torque controller: tuning formulas, kernel vs slow twin, one tick vs batch, faults."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import freqz

from nmbc.control.controller import TorqueController, closed_loop_tick, design_gains, simulate
from nmbc.control.sea import SeaPlant
from nmbc.errors import ConfigError
from reference.control_reference import ControllerReference, simulate_reference


def gait_like(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A reference with push-off-like ramps and an ankle moving at gait speeds."""
    t = np.arange(n) / 1000.0
    rng = np.random.default_rng(seed)
    ref = -35 * np.clip(np.sin(2 * np.pi * t / 1.1), 0, None) ** 2 + rng.normal(0, 0.5, n)
    ang = 0.15 * np.sin(2 * np.pi * t / 1.1 + 0.5) + 0.05 * np.sin(2 * np.pi * 3.3 * t)
    return ref, ang


@pytest.mark.parametrize("zeta", [0.4, 0.6, 0.9])
@pytest.mark.parametrize("J", [0.05, 0.1, 0.2])
def test_pd_tuning_gives_the_second_order_loop(config, zeta: float, J: float) -> None:
    """Kp = Jωc²/k − 1, Kd = (2ζωcJ − d)/k make the locked-output loop ωc²/(s²+2ζωcs+ωc²)."""
    ct = pytest.importorskip("control")
    cfg = config.with_updates(
        assumptions={"reflected_inertia": J, "spring_damping": 0.0},
        controller={"damping_ratio": zeta},
    )
    d = design_gains(cfg)
    k, dm = cfg.actuator.spring_stiffness, cfg.assumptions.motor_damping
    P = ct.tf([k], [J, dm, k])
    C = ct.tf([d.kd, d.kp], [1])
    loop = ct.feedback((1 + d.kp) * P, C / (1 + d.kp))
    wc = 2 * math.pi * cfg.controller.bandwidth_hz
    target = ct.tf([wc**2], [1, 2 * zeta * wc, wc**2])
    s = 2j * np.pi * np.array([0.5, 5, 20, 30, 60, 200])
    np.testing.assert_allclose(loop(s), target(s), rtol=1e-9)


def test_dob_filters_are_q_and_q_over_pc(config) -> None:
    """Tustin images of Q(s) and Q(s)/Pc(s), checked at the pre-warped frequencies."""
    d = design_gains(config)
    fs = d.sample_rate
    f = np.array([1.0, 10, 50, 80, 200])
    w = 2 * np.pi * f / fs
    _, hq = freqz(d.q_b, d.q_a, worN=w)
    _, hf = freqz(d.f_b, d.f_a, worN=w)
    s = 1j * 2 * fs * np.tan(w / 2)  # the analogue frequency Tustin maps to each w
    wq, zq = 2 * np.pi * d.q_cutoff_hz, d.q_damping_ratio
    wc, z = 2 * np.pi * d.bandwidth_hz, d.damping_ratio
    Q = wq**2 / (s**2 + 2 * zq * wq * s + wq**2)
    Pc = wc**2 / (s**2 + 2 * z * wc * s + wc**2)
    np.testing.assert_allclose(hq, Q, rtol=1e-9)
    np.testing.assert_allclose(hf, Q / Pc, rtol=1e-7)


@pytest.mark.parametrize(
    "updates,needle",
    [
        ({"controller": {"bandwidth_hz": 150.0}}, "controller.bandwidth_hz"),
        ({"controller": {"damping_ratio": 0.01}}, "controller.damping_ratio"),
        ({"controller": {"kd": -0.001}}, "controller.kd"),
        ({"controller": {"kp": -1.0}}, "controller.kp"),
        ({"controller": {"q_cutoff_hz": 300.0}}, "controller.q_cutoff_hz"),
        ({"controller": {"derivative_cutoff_hz": 600.0}}, "controller.derivative_cutoff_hz"),
    ],
)
def test_static_checks_name_the_parameter(config, updates: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        design_gains(config.with_updates(**updates))


def test_negative_kd_message_gives_the_bound(config) -> None:
    with pytest.raises(ConfigError, match=r"negative Kd.*damping_ratio ≥"):
        design_gains(config.with_updates(controller={"damping_ratio": 0.01}))


@pytest.mark.parametrize("bits", [0, 20])
def test_kernel_loop_equals_slow_twin(design, plant, bits: int) -> None:
    """Compiled closed loop vs per-tick Python controller + solve_ivp plant (1.2 s)."""
    p = replace(plant, encoder_bits=bits)
    ref, ang = gait_like(1200)
    fast = simulate(design, p, ref, ang)
    slow = simulate_reference(design, p, ref, ang)
    # ODE tolerance 1e-11 relative; quantisation could flip a tie, it does not here
    np.testing.assert_allclose(fast.spring_torque, slow["spring"], atol=1e-6)
    np.testing.assert_allclose(fast.command, slow["command"], atol=1e-5)
    np.testing.assert_allclose(fast.applied_torque, slow["applied"], atol=1e-5)
    np.testing.assert_allclose(fast.port_torque, slow["port"], atol=1e-6)
    np.testing.assert_allclose(fast.motor_speed, slow["speed"], atol=1e-6)


def test_controller_alone_equals_twin_open_loop(design) -> None:
    rng = np.random.default_rng(3)
    r = rng.normal(-10, 10, 400)
    y = rng.normal(-10, 10, 400)
    y[0] = 5.0
    fast = TorqueController(design).run(r, y)
    twin = ControllerReference(design)
    slow = np.array([twin.step(a, b) for a, b in zip(r, y, strict=True)])
    np.testing.assert_allclose(fast, slow, rtol=1e-11, atol=1e-10)


def test_one_tick_api_equals_batch(design, plant) -> None:
    """The runtime's path (TorqueController.step + SeaPlant) is the batch simulator."""
    ref, ang = gait_like(800, seed=5)
    batch = simulate(design, plant, ref, ang)
    ctl, sea = TorqueController(design), SeaPlant(plant, joint_angle=ang[0])
    spring = []
    nxt = np.append(ang[1:], ang[-1])
    for r, q in zip(ref, nxt, strict=True):
        spring.append(sea.spring_torque)
        u = ctl.step(r, sea.measure())
        sea.advance(u, q)
    np.testing.assert_allclose(spring, batch.spring_torque, rtol=0, atol=1e-12)


def test_closed_loop_tick_equals_step_then_advance(design, plant) -> None:
    """One compiled call per tick (the runtime's simulated actuator) = the batch simulator,
    and = ``step`` + ``advance`` through a fault."""
    ref, ang = gait_like(800, seed=7)
    batch = simulate(design, plant, ref, ang)
    nxt = np.append(ang[1:], ang[-1])
    ctl, sea = TorqueController(design), SeaPlant(plant, joint_angle=ang[0])
    measured = [closed_loop_tick(ctl, sea, r, q) for r, q in zip(ref, nxt, strict=True)]
    # The value returned is the next tick's measurement.
    np.testing.assert_allclose(measured[:-1], batch.measured_torque[1:], rtol=0, atol=1e-12)

    ref[500] = math.nan  # a fault latches the motor command to zero, the same way
    fused_ctl, fused_sea = TorqueController(design), SeaPlant(plant, joint_angle=ang[0])
    ctl, sea = TorqueController(design), SeaPlant(plant, joint_angle=ang[0])
    for r, q in zip(ref, nxt, strict=True):
        fused = closed_loop_tick(fused_ctl, fused_sea, r, q)
        sea.advance(ctl.step(r, sea.measure()), q)
        assert fused == sea.measure()
    assert fused_ctl.fault == ctl.fault != 0
    assert fused_sea.state == sea.state


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_nonfinite_measurement_latches_zero_command(design, bad: float) -> None:
    ctl = TorqueController(design)
    assert ctl.step(-20.0, -19.0) != 0.0
    assert ctl.step(-20.0, bad) == 0.0
    assert ctl.fault != 0
    assert ctl.step(-20.0, -19.0) == 0.0
    ctl.reset()
    assert ctl.fault == 0 and ctl.step(-20.0, -19.0) != 0.0


def test_command_clipped_and_no_windup(design, plant) -> None:
    """A reference beyond the peak torque saturates; afterwards the DOB has not wound up."""
    n = 1500
    ref = np.zeros(n)
    ref[100:800] = -160.0
    out = simulate(design, replace(plant, coulomb_friction=0.0), ref, np.zeros(n))
    assert np.max(np.abs(out.command)) <= 100.0 + 1e-12
    assert out.spring_torque[700] == pytest.approx(-100.0, abs=1.0)
    # 100 ms after the reference returns to zero the torque is back near zero
    assert np.max(np.abs(out.spring_torque[900:])) < 1.0


def test_simulate_rejects_bad_input(design, plant) -> None:
    with pytest.raises(ValueError, match="ticks"):
        simulate(design, plant, np.zeros(10), np.zeros(9))
    with pytest.raises(ValueError, match="finite"):
        simulate(design, plant, np.full(10, np.nan), np.zeros(10))
    with pytest.raises(ConfigError, match="rate"):
        simulate(design, replace(plant, sample_rate=500.0), np.zeros(10), np.zeros(10))
