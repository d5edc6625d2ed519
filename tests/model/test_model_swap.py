"""Hot swap of a streaming stepper's parameters (issue 21): ModelStepper.swap_subject.

The reference for the state-carry rule is a stepper built from scratch for the new subject (its
parameters enter through the constructor, not through the swap), reset to the old stepper's
excitation history and EMG floor with zero muscle state; and, for the fading memory, a stepper
of the new subject fed the whole history."""

from __future__ import annotations

import numpy as np
import pytest
from stub_geometry import leg_geometry
from test_model_emgdriven import _lowerleg_model, subject, walking

from nmbc.errors import ConfigError
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.model.stepper import ModelState, ModelStepper
from nmbc.model.subject import Subject
from nmbc.muscle import MuscleTendonOptions

OPTIONS = [
    MuscleTendonOptions(tendon="elastic", activation="recursive"),
    MuscleTendonOptions(tendon="stiff"),
    MuscleTendonOptions.ceinms_rt(tendon="elastic", activation="recursive"),
]
IDS = ["nmbc-elastic-recursive", "nmbc-stiff", "ceinms-elastic-recursive"]


def recalibrated(s: Subject, factor: float = 1.0) -> Subject:
    """``s`` with other strengths, optimal fibre and tendon slack lengths, shapes and C1/C2."""
    raw = s.data.model_dump(exclude_none=True)
    for k, m in enumerate(raw["muscles"].values()):
        m["strength"] = 1.3 * factor
        m["optimal_fiber_length"] *= 1.1
        m["tendon_slack_length"] *= 0.97
        m["shape_factor"] = -0.8 - 0.2 * (k % 5)
        m["c1"], m["c2"] = -0.3, -0.6
    return Subject.from_dict(raw, s.path)


def _run(stepper, emg, q, dts, start, stop) -> np.ndarray:
    return np.array([stepper.step(emg[i], q[i], dts[i]) for i in range(start, stop)])


def _carried(old_state: ModelState, like: ModelState) -> ModelState:
    """The documented rule applied by hand: history, floor and time kept, muscles restarted."""
    ring = old_state.ring.copy()
    ring[0] = 0  # R_TIME_COUNT: the fibre-length trace restarts
    return ModelState(
        old_state.time, np.zeros_like(like.muscles), ring, old_state.history_u,
        old_state.history_t, np.zeros_like(like.trace_t), np.zeros_like(like.trace_l),
        old_state.emg_floor,
    )  # fmt: skip


@pytest.mark.parametrize("options", OPTIONS, ids=IDS)
def test_swap_follows_the_state_carry_rule_and_converges(options) -> None:
    geo = leg_geometry()
    a = EmgDrivenModel(subject(), geometry=geo, options=options)
    b = EmgDrivenModel(recalibrated(subject()), geometry=geo, options=options)
    trial = walking(n=400)
    st = a.stepper(min_dt=0.01)
    q = trial.angles.select(st.coordinate_names)
    emg = trial.emg.values
    dts = np.diff(trial.time, prepend=trial.time[0] - 0.01)
    k = 160  # mid-stride
    _run(st, emg, q, dts, 0, k)
    before = st.state
    buffers = (st._F, st._I)
    st.swap_subject(b)
    assert st._F is buffers[0] and st._I is buffers[1]  # in place: compiled_parts stay valid
    after = _run(st, emg, q, dts, k, trial.n_frames)
    assert np.all(np.isfinite(after))

    ref = b.stepper(min_dt=0.01)
    ref.reset(_carried(before, ref.state))
    np.testing.assert_allclose(after, _run(ref, emg, q, dts, k, trial.n_frames), rtol=1e-12,
                               atol=1e-12)  # fmt: skip

    full = b.stepper(min_dt=0.01)
    whole = _run(full, emg, q, dts, 0, trial.n_frames)[k:]
    scale = np.abs(whole).max()
    # The recursion and fibre-velocity memories fade (exponentially; the CEINMS trace is the
    # slowest): 0.5 s after the swap the swapped stepper is the new subject's, as if it had run
    # from the start.
    np.testing.assert_allclose(after[50:], whole[50:], atol=1e-6 * scale)
    # And the parameters did change the output (the swap is not a no-op).
    old = a.stepper(min_dt=0.01)
    assert np.abs(_run(old, emg, q, dts, 0, trial.n_frames)[k + 50 :] - whole[50:]).max() > (
        0.05 * scale
    )


def test_swap_on_the_fused_path_with_real_geometry() -> None:
    """The compiled frame kernel (geometry inside) steps the swapped parameters."""
    opts = MuscleTendonOptions(tendon="elastic")
    a = _lowerleg_model(opts)
    sub = recalibrated(a.subject)
    b = EmgDrivenModel(sub, geometry=a.geometry, options=opts)
    st = a.stepper(min_dt=0.01)
    assert st._fused is not None
    n = 200
    t = np.arange(n) / 100.0
    ph = 2 * np.pi * t / 1.1
    q = np.empty((n, len(st.coordinate_names)))
    for j, c in enumerate(st.coordinate_names):
        q[:, j] = np.radians((-30 + 25 * np.cos(ph)) if "knee" in c else (5 + 12 * np.sin(ph)))
    env = np.array([0.05 + 0.4 * np.clip(np.sin(ph + 0.3 * k), 0, None) ** 2
                    for k in range(len(a.channel_names))]).T  # fmt: skip
    dts = np.full(n, 0.01)
    _run(st, env, q, dts, 0, 90)
    st.swap_subject(b)
    after = _run(st, env, q, dts, 90, n)
    whole = _run(b.stepper(min_dt=0.01), env, q, dts, 0, n)[90:]
    assert np.all(np.isfinite(after))
    np.testing.assert_allclose(after[30:], whole[30:], atol=1e-6 * np.abs(whole).max())


def test_swap_refuses_what_it_cannot_carry() -> None:
    geo = leg_geometry()
    opts = MuscleTendonOptions(tendon="elastic")
    a = EmgDrivenModel(subject(), geometry=geo, options=opts)
    st = a.stepper(min_dt=0.01)
    trial = walking(n=20)
    q = trial.angles.select(st.coordinate_names)
    st.step(trial.emg.values[0], q[0], 0.01)
    st.try_step(trial.emg.values[1], q[1], 0.01)
    b = EmgDrivenModel(recalibrated(subject()), geometry=geo, options=opts)
    with pytest.raises(ConfigError, match="frame boundary"):
        st.swap_subject(b)
    st.commit()
    other = EmgDrivenModel(recalibrated(subject()), geometry=geo,
                           options=MuscleTendonOptions(tendon="stiff"))  # fmt: skip
    with pytest.raises(ConfigError, match="option 'tendon'"):
        st.swap_subject(other)
    raw = subject().data.model_dump(exclude_none=True)
    raw["muscles"]["soleus_r"]["delay"] = 0.2  # needs more history than min_dt=0.01 gave
    slow = EmgDrivenModel(Subject.from_dict(raw), geometry=geo, options=opts)
    with pytest.raises(ConfigError, match="history_size"):
        st.swap_subject(slow)
    roomy = ModelStepper(
        EmgDrivenModel(subject(), geometry=geo, options=opts), min_dt=0.01, history_size=40
    )
    roomy.swap_subject(slow)  # room for the longer delay
    assert np.all(np.isfinite(roomy.step(trial.emg.values[2], q[2], 0.01)))


def test_prepared_swap_is_the_same_swap() -> None:
    """prepare_swap (allocation, packing) outside the tick, then the in-tick copy: the same
    frames as swap_subject(model); a plan for a stepper of another structure is refused."""
    geo = leg_geometry()
    opts = MuscleTendonOptions(tendon="elastic", activation="recursive")
    a = EmgDrivenModel(subject(), geometry=geo, options=opts)
    b = EmgDrivenModel(recalibrated(subject()), geometry=geo, options=opts)
    trial = walking(n=200)
    one, two = a.stepper(min_dt=0.01), a.stepper(min_dt=0.01)
    q = trial.angles.select(one.coordinate_names)
    emg = trial.emg.values
    dts = np.full(trial.n_frames, 0.01)
    _run(one, emg, q, dts, 0, 100)
    _run(two, emg, q, dts, 0, 100)
    plan = two.prepare_swap(b)
    one.swap_subject(b)
    two.swap_subject(plan)
    np.testing.assert_array_equal(
        _run(one, emg, q, dts, 100, 200), _run(two, emg, q, dts, 100, 200)
    )
    raw = subject().data.model_dump(exclude_none=True)
    raw["dofs"]["knee_angle_r"] = ["med_gas_r", "soleus_r"]
    other = EmgDrivenModel(Subject.from_dict(raw), geometry=geo, options=opts).stepper(min_dt=0.01)
    with pytest.raises(ConfigError, match="DOF-muscle map"):
        one.swap_subject(other)


@pytest.mark.parametrize("options", OPTIONS, ids=IDS)
def test_a_warm_frame_changes_nothing_and_leaves_a_frame_boundary(options) -> None:
    """``warm`` (the loop's warm-up before each deadline) computes a frame and forgets it: a
    stepper warmed before every frame (on other inputs) gives the unwarmed stepper's torques bit
    for bit, a swap right after a warm frame is allowed, and a pending ``try_step`` survives."""
    geo = leg_geometry()
    a = EmgDrivenModel(subject(), geometry=geo, options=options)
    trial = walking(n=200)
    plain, warmed = a.stepper(min_dt=0.01), a.stepper(min_dt=0.01)
    q = trial.angles.select(plain.coordinate_names)
    emg = trial.emg.values
    dts = np.diff(trial.time, prepend=trial.time[0] - 0.01)
    ref = _run(plain, emg, q, dts, 0, trial.n_frames)
    got = []
    for i in range(trial.n_frames):
        warmed.warm(emg[(i + 37) % trial.n_frames], q[(i + 11) % trial.n_frames], 0.01)
        got.append(warmed.step(emg[i], q[i], dts[i]))
    np.testing.assert_array_equal(np.array(got), ref)
    new = EmgDrivenModel(recalibrated(subject()), geometry=geo, options=options)
    warmed.warm(emg[0], q[0], 0.01)
    warmed.swap_subject(new)  # at a frame boundary: no ConfigError
    plain.swap_subject(new)
    warmed.try_step(emg[5], q[5], 0.01)
    warmed.warm(emg[9], q[9], 0.01)  # must not replace the frame waiting for its commit
    warmed.commit()
    plain.try_step(emg[5], q[5], 0.01)
    plain.commit()
    np.testing.assert_array_equal(warmed.step(emg[6], q[6], 0.01), plain.step(emg[6], q[6], 0.01))
