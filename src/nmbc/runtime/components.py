"""Wiring of the real stages into the loop's protocols (used by ``nmbc run``).

Everything the loop needs from :mod:`nmbc.emg`, :mod:`nmbc.model` and :mod:`nmbc.control` is
built here, behind the protocols of :mod:`nmbc.runtime.protocols`, so that the loop never
depends on another stage's internals and this is the one file to touch when their APIs move.

A stage that is not installed (or lacks what is needed) raises
:class:`ComponentMissingError`: ``nmbc run`` stops with one clear line instead of running with
a stand-in. There is no fake model here; the test doubles live in the tests.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Sequence
from os import PathLike
from typing import Any

import numpy as np

from nmbc.errors import ConfigError, NmbcError

__all__ = [
    "ComponentMissingError",
    "EmgStreamStage",
    "PassThroughStage",
    "SimulatedActuator",
    "build_actuator",
    "build_assistance",
    "build_emg_stage",
    "build_model",
    "load_subject",
    "offline_estimate",
]

log = logging.getLogger(__name__)


class ComponentMissingError(NmbcError, RuntimeError):
    """A stage the runtime needs is not installed or does not offer what is needed."""

    exit_code = 4


def _need(module: str, what: str, issue: int) -> Any:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and (module == exc.name or module.startswith(exc.name + ".")):
            raise ComponentMissingError(
                f"this needs {what} ({module}, issue #{issue}), which is not part of this "
                "installation yet; nmbc will not run with a stand-in"
            ) from None
        raise


def _attr(mod: Any, name: str, what: str) -> Any:
    try:
        return getattr(mod, name)
    except AttributeError:
        raise ComponentMissingError(
            f"{mod.__name__} has no '{name}' ({what}); wire it in nmbc/runtime/components.py"
        ) from None


# ----------------------------------------------------------------------------- EMG stage
class PassThroughStage:
    """EMG stage for streams that already carry normalised envelopes (excitations).

    The EMG file of the CEINMS-RT example trials (``emgFilt.sto``) and most real-time EMG
    systems' "envelope" outputs are already processed: filtering them again would be wrong.
    """

    def __init__(self, channel_names: Sequence[str]) -> None:
        self.channel_names = tuple(channel_names)

    def process(self, samples: np.ndarray) -> np.ndarray:
        """Returns the samples unchanged (as float64)."""
        return np.asarray(samples, dtype=float)


class EmgStreamStage:
    """:class:`nmbc.emg.EmgStream` (causal chain with carried state) as an ``EmgStage``."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.channel_names = tuple(stream.names)

    def process(self, samples: np.ndarray) -> np.ndarray:
        """Causal band-pass, rectification, envelope and MVC normalisation of a chunk."""
        return self.stream.process(samples)


#: Raw surface EMG sampled slower than this cannot hold its band (as nmbc.emg's
#: ``RAW_MIN_RATE_HZ`` for files); 0 Hz (an irregular stream) cannot be filtered at all.
RAW_EMG_MIN_RATE_HZ = 500.0


def build_emg_stage(
    subject: Any, channel_names: Sequence[str], rate: float, input_kind: str
) -> PassThroughStage | EmgStreamStage:
    """The EMG stage for a stream of ``input_kind`` (``"envelope"`` or ``"raw"``) at ``rate`` Hz.

    Raw EMG goes through the causal chain of the subject's ``[emg.processing]`` settings (the
    settings that made its MVC peaks) without normalisation: the model's stepper divides by the
    subject's MVC peaks itself, so normalising here would do it twice. Envelopes pass through.
    """
    if input_kind == "envelope":
        return PassThroughStage(channel_names)
    if input_kind != "raw":
        raise ConfigError(f"EMG input must be 'raw' or 'envelope', got {input_kind!r}")
    if not rate > 0:
        raise ConfigError(
            "raw EMG needs a stream with a nominal sampling rate (at least "
            f"{RAW_EMG_MIN_RATE_HZ:g} Hz); an irregular stream carries envelopes: pass "
            "--emg-input envelope"
        )
    if rate < RAW_EMG_MIN_RATE_HZ:
        raise ConfigError(
            f"raw EMG at {rate:g} Hz cannot hold its 20-450 Hz band (it needs at least "
            f"{RAW_EMG_MIN_RATE_HZ:g} Hz); a stream this slow carries envelopes: pass "
            "--emg-input envelope (or have it declare desc/nmbc/processing = envelope)"
        )
    emg = _need("nmbc.emg", "the EMG input stage", 5)
    processing = _subject_processing(subject)
    settings = _attr(emg, "settings_from_dict", "EMG settings")(
        processing, where="subject emg.processing"
    )
    if getattr(settings, "input", "raw") == "envelope":
        raise ConfigError(
            "the stream carries raw EMG but the subject's emg.processing says input = "
            "'envelope'; pass --emg-input envelope if the stream holds envelopes"
        )
    processor = _attr(emg, "EmgProcessor", "the EMG chain")(settings, None)
    return EmgStreamStage(processor.stream(tuple(channel_names), rate))


def _subject_processing(subject: Any) -> dict[str, Any]:
    data = getattr(subject, "data", subject)
    section = getattr(data, "emg", None)
    processing = getattr(section, "processing", None)
    if processing is None:
        return {}
    if hasattr(processing, "model_dump"):
        return dict(processing.model_dump())
    return dict(processing)


# ----------------------------------------------------------------------------- the model
def load_subject(path: str | PathLike[str]) -> Any:
    """Read a subject file with :mod:`nmbc.model` (issue #4)."""
    mod = _need("nmbc.model.subject", "the EMG-driven model", 4)
    return _attr(mod, "load_subject", "reading subject files")(path)


def build_model(subject: Any) -> Any:
    """The model's streaming stepper, as a :class:`~nmbc.runtime.protocols.TorqueModel`.

    ``EmgDrivenModel(subject).stepper()``: ``channel_names``, ``coordinate_names``,
    ``dof_names`` and ``step(excitations, angles, dt) -> torques`` (docs/runtime.md).
    """
    mod = _need("nmbc.model.emgdriven", "the EMG-driven model", 4)
    model = _attr(mod, "EmgDrivenModel", "the EMG-driven model")(subject)
    kinematics = getattr(model, "kinematics", None)
    if callable(kinematics):
        # The offline estimate checks each muscle's tendon slack length against its
        # muscle-tendon unit at the trial's poses; live there is no trial: the neutral pose.
        from nmbc.io.trial import Signals

        names = tuple(model.coordinate_names)
        kinematics(Signals(names, np.zeros((1, len(names))), "the neutral pose"))
    stepper = model.stepper()
    for name in ("channel_names", "coordinate_names", "dof_names", "step"):
        if not hasattr(stepper, name):
            raise ComponentMissingError(
                f"the model's stepper has no '{name}'; adapt it in nmbc/runtime/components.py"
            )
    # Compile its kernels now, without committing a frame: a JIT compile at the first frame
    # inside the loop would stall it past the watchdog.
    try_step = getattr(stepper, "try_step", None)
    if callable(try_step):
        try_step(
            np.zeros(len(stepper.channel_names)), np.zeros(len(stepper.coordinate_names)), 0.01
        )
    return stepper


def offline_estimate(subject: Any, trial: Any) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """Offline torques of a trial (``nmbc estimate``): time, DOF names, ``(n, n_dofs)`` N·m."""
    mod = _need("nmbc.model.emgdriven", "the EMG-driven model", 4)
    est = _attr(mod, "EmgDrivenModel", "the EMG-driven model")(subject).estimate(trial)
    return np.asarray(est.time), tuple(est.torques.names), np.asarray(est.torques.values)


# ------------------------------------------------------------------ assistance, actuator
class _AssistanceAdapter:
    """``nmbc.control.BilateralAssistance`` as an :class:`~nmbc.runtime.protocols.Assistance`.

    Each tick steps the sides (``BilateralAssistance.sides``, one ``Assistance`` each)
    directly into an array: the bilateral wrapper's array conversions, broadcast and
    list cost more than the sides' compiled steps.
    """

    def __init__(self, bilateral: Any, spare: Any = None) -> None:
        self._a = bilateral
        self.dof_names = tuple(bilateral.coordinates)
        self._sides = [bilateral.sides[c] for c in self.dof_names]
        # A twin that only warm_up() steps (zero in, zero out).
        self._spare_sides = [spare.sides[c] for c in self.dof_names] if spare is not None else []
        self._out = np.zeros(len(self.dof_names))
        self._spare_out = np.zeros(len(self.dof_names))

    def warm_up(self) -> None:
        """Step the twin with zero torque (touches :meth:`step`'s code; the real one's state
        is untouched; see ``RealtimeLoop.warm_up``)."""
        for i, side in enumerate(self._spare_sides):
            self._spare_out[i] = side.step(0.0, 0.0)
        any(side.fault for side in self._spare_sides)

    def compiled_parts(self) -> tuple[np.ndarray, np.ndarray, Any]:
        """The sides' packed parameters and states as rows (copies), for the compiled command
        path (``LoopConfig.command_path``), and a function that copies the states back."""
        params = np.vstack([side._p for side in self._sides])
        states = np.vstack([side._s for side in self._sides])

        def write_back() -> None:
            for side, row in zip(self._sides, states, strict=True):
                side._s[:] = row

        return params, states, write_back

    def step(self, biological: np.ndarray, age: float) -> np.ndarray:
        out = self._out
        for i, side in enumerate(self._sides):
            out[i] = side.step(biological[i], age)
        return out.copy()  # a caller may keep it

    def trip(self, cause: str) -> None:
        self._a.trip(cause)

    def reset(self) -> None:
        self._a.reset()

    @property
    def faulted(self) -> bool:
        return any(side.fault for side in self._sides)

    @property
    def fault_reason(self) -> str:
        return ", ".join(
            f"{c}: {getattr(f, 'name', f)}" for c, f in self._a.faults.items() if int(f) != 0
        )


def build_assistance(
    dof_names: Sequence[str],
    *,
    support_ratio: float,
    limit: float,
    rate_limit: float,
    period: float,
    max_input_age: float = 0.05,
) -> _AssistanceAdapter:
    """Support ratio, ±limit and rate limit per side from :mod:`nmbc.control` (issue #7)."""
    control = _need("nmbc.control", "assistance and actuator control", 7)
    params_cls = _attr(control, "AssistanceParams", "assistance parameters")
    bilateral_cls = _attr(control, "BilateralAssistance", "assistance of both sides")
    params = params_cls(
        support_ratio=support_ratio,
        limit=limit,
        rate_limit=rate_limit,
        max_input_age=max_input_age,
        dt=period,
    )
    # Compile its kernel now on a throwaway instance (a JIT compile at the first tick would
    # stall the loop); compiled functions are shared, the state of the real one is untouched.
    spare = bilateral_cls(params, tuple(dof_names))
    spare.step(np.zeros(len(dof_names)), 0.0)
    return _AssistanceAdapter(bilateral_cls(params, tuple(dof_names)), spare=spare)


class SimulatedActuator:
    """Per side: the PD + DOB torque controller driving the simulated series elastic actuator.

    Each tick, as on the device: the spring torque is measured (quantised deflection), the
    controller computes the motor torque for the command, and the plant advances one tick while
    the ankle (the load) moves. Returns the measured spring torque.

    The ankle angles arrive as frames (100 Hz for walk36) but the plant runs at 1 kHz. Held
    between frames, the ankle would stand still for nine ticks and jump in the tenth, at ten
    times its real speed, and the spring would take impulses no ankle produces. So the load
    moves linearly to each new frame's angle over the frame interval (the median of the last
    eight, in ticks, robust to frames arriving in bursts and to an ankle standing still), one
    frame late, as an interpolation must be: the simulated person's motion is not a control
    input, so the delay costs nothing.

    The plants are built here, not at the first tick: building one discretises the plant
    (``scipy.linalg.expm``, about 16 ms), which inside the loop would stall it past the
    assistance's input-age limit. The plant depends on the joint's motion only (its speed), so
    it is driven with the angle relative to the first one seen: the ankle does not appear to
    jump from zero at the first tick.
    """

    def __init__(
        self,
        dof_names: Sequence[str],
        controllers: list[Any],
        make_plant: Any,
        closed_loop_tick: Any,
    ) -> None:
        self.dof_names = tuple(dof_names)
        self._controllers = controllers
        self._make_plant = make_plant
        self._tick = closed_loop_tick  # nmbc.control.closed_loop_tick: one compiled call
        self._plants = [make_plant(0.0) for _ in self.dof_names]
        n = len(self.dof_names)
        # Plain floats, not arrays: for one or two sides each numpy call costs more than the
        # arithmetic (the same float64 operations either way).
        self._q0: list[float] | None = None
        self._rel = [0.0] * n  # this tick's angles relative to the first, rad
        self._target = [0.0] * n  # newest frame, relative to the first, rad
        self._pos = [0.0] * n  # where the simulated ankle is, relative, rad
        self._inc = [0.0] * n  # rad per tick towards the target
        self._remaining = 0  # ticks left to reach the target
        self._since_frame = 0  # ticks since the newest frame
        self._intervals = np.zeros(8)  # ticks between recent frames (0: not seen yet)
        self._n_intervals = 0
        self._out = np.zeros(n)
        self._spare: SimulatedActuator | None = None  # a twin that only warm_up() steps
        self._zeros = np.zeros(n)

    def warm_up(self) -> None:
        """Step the twin at rest (touches :meth:`step`'s code; this one's state is untouched;
        see ``RealtimeLoop.warm_up``)."""
        if self._spare is not None:
            self._spare.step(self._zeros, self._zeros, 0.0)

    def _load_position(self, angles: np.ndarray) -> list[float]:
        n = len(self._pos)
        if self._q0 is None:
            self._q0 = [float(angles[i]) for i in range(n)]
        rel, target, pos, inc = self._rel, self._target, self._pos, self._inc
        new_frame = False
        for i in range(n):
            r = float(angles[i]) - self._q0[i]
            rel[i] = r
            if r != target[i]:
                new_frame = True
        if new_frame:
            if self._since_frame > 0:
                self._intervals[self._n_intervals % 8] = self._since_frame
                self._n_intervals += 1
            seen = self._intervals[: min(self._n_intervals, 8)]
            ticks = round(float(np.median(seen))) if seen.size else 1
            self._remaining = max(ticks, 1)
            for i in range(n):
                target[i] = rel[i]
                inc[i] = (target[i] - pos[i]) / self._remaining
            self._since_frame = 0
        self._since_frame += 1
        if self._remaining > 1:
            for i in range(n):
                pos[i] += inc[i]
            self._remaining -= 1
        else:
            pos[:] = target
            self._remaining = 0
        return pos

    def compiled_parts(self) -> dict[str, Any]:
        """Controllers', plants' and interpolation state as stacked arrays (copies) for the
        compiled command path (``LoopConfig.command_path``), with ``write_back`` to copy the
        state back into this object after the run."""
        ctl, plants = self._controllers, self._plants
        n = len(self.dof_names)
        rates = {float(p.params.sample_rate) for p in plants}
        if len(rates) != 1:
            raise ConfigError(f"the simulated actuators run at different rates: {sorted(rates)}")
        parts: dict[str, Any] = {
            "c_p": np.vstack([c._p for c in ctl]),
            "c_s": np.vstack([c._s for c in ctl]),
            "p_pp": np.vstack([p._pp for p in plants]),
            "p_ad": np.stack([p._disc.ad for p in plants]).astype(float),
            "p_bd": np.stack([p._disc.bd for p in plants]).astype(float),
            "p_cbar": np.stack([p._disc.cbar for p in plants]).astype(float),
            "p_dbar": np.stack([p._disc.dbar for p in plants]).astype(float),
            "p_x": np.vstack([p._x for p in plants]),
            "p_pending": np.vstack([p._pending for p in plants]).reshape(n, -1).copy(),
            "p_out": np.vstack([p._out for p in plants]),
            "p_theta": np.array([p._theta for p in plants], dtype=float),
            "fs": rates.pop(),
            "q0": np.array(self._q0 if self._q0 is not None else [0.0] * n, dtype=float),
            "rel": np.array(self._rel, dtype=float),
            "target": np.array(self._target, dtype=float),
            "pos": np.array(self._pos, dtype=float),
            "inc": np.array(self._inc, dtype=float),
            "intervals": self._intervals.astype(float).copy(),
            "ai": np.array(
                [self._q0 is not None, self._remaining, self._since_frame, self._n_intervals],
                dtype=np.int64,
            ),
            "act_out": self._out.astype(float).copy(),
        }

        def write_back() -> None:
            for k, (c, p) in enumerate(zip(ctl, plants, strict=True)):
                c._s[:] = parts["c_s"][k]
                p._x[:] = parts["p_x"][k]
                p._pending[:] = parts["p_pending"][k]
                p._out[:] = parts["p_out"][k]
                p._theta = float(parts["p_theta"][k])
            ai = parts["ai"]
            if ai[0]:
                self._q0 = [float(v) for v in parts["q0"]]
            self._rel = [float(v) for v in parts["rel"]]
            self._target = [float(v) for v in parts["target"]]
            self._pos = [float(v) for v in parts["pos"]]
            self._inc = [float(v) for v in parts["inc"]]
            self._intervals[:] = parts["intervals"]
            self._remaining, self._since_frame, self._n_intervals = (int(v) for v in ai[1:])
            self._out[:] = parts["act_out"]

        parts["write_back"] = write_back
        return parts

    def step(self, command: np.ndarray, angles: np.ndarray, dt: float) -> np.ndarray:
        """One tick: command (N·m) and the newest ankle angles (rad) in, measured spring
        torque (N·m) out."""
        pos = self._load_position(angles)
        tick = self._tick
        for i, (ctl, plant) in enumerate(zip(self._controllers, self._plants, strict=True)):
            self._out[i] = tick(ctl, plant, float(command[i]), pos[i])
        return self._out


def build_actuator(
    dof_names: Sequence[str], *, period: float, config: str | PathLike[str] | None = None
) -> SimulatedActuator:
    """PD + DOB controller driving the simulated series elastic actuator, per side (issue #7).

    The controller design (gains, DOB α for passivity) comes from ``nmbc.control``'s
    ``design_controller`` on the shipped ``sea.toml`` overridden by ``config``; its sample
    rate must be the loop's.
    """
    control = _need("nmbc.control", "the simulated actuator", 7)
    cfg = _attr(control, "load_control_config", "the control configuration")(config)
    rate = float(cfg.actuator.sample_rate)
    if abs(rate * period - 1.0) > 1e-9:
        raise ConfigError(
            f"the actuator's sample_rate ({rate:g} Hz) differs from the loop's rate "
            f"({1.0 / period:g} Hz): set one to the other"
        )
    design, report = _attr(control, "design_controller", "the controller design")(cfg)
    log.info("actuator controller: alpha %.3f, passive %s", design.alpha, report.passive)
    controller_cls = _attr(control, "TorqueController", "the torque controller")
    plant_cls = _attr(control, "SeaPlant", "the SEA plant")
    params = _attr(control, "SeaParams", "the SEA parameters").from_config(cfg)
    tick = _attr(control, "closed_loop_tick", "one tick of controller and actuator")
    controllers = [controller_cls(design) for _ in dof_names]
    actuator = SimulatedActuator(
        dof_names, controllers, lambda q: plant_cls(params, joint_angle=q), tick
    )
    # Compile controller and plant kernels now, on a throwaway pair.
    spare = SimulatedActuator(
        dof_names, [controller_cls(design) for _ in dof_names], actuator._make_plant, tick
    )
    spare.step(np.zeros(len(dof_names)), np.zeros(len(dof_names)), period)
    actuator._spare = spare
    return actuator
