"""The real stages behind the loop's protocols: EMG stage, model, assistance.

What the loop needs from :mod:`nmbc.emg`, :mod:`nmbc.model` and :mod:`nmbc.control` is built
here, behind the protocols of :mod:`nmbc.runtime.protocols`, so that the loop depends on no
other stage's internals. The simulated actuator is in :mod:`nmbc.runtime.actuator`. Each
builder compiles its stage's kernels before it returns: a JIT compile at the first tick would
stall the loop past the watchdog.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from os import PathLike
from typing import Any

import numpy as np

from nmbc.control import kernels as ck
from nmbc.control.assistance import AssistanceFault, AssistanceParams, BilateralAssistance
from nmbc.errors import ConfigError

__all__ = [
    "RAW_EMG_MIN_RATE_HZ",
    "BandAwareAssistance",
    "ControlAssistance",
    "EmgStreamStage",
    "EnsembleTorqueModel",
    "PassThroughStage",
    "WrappedAssistance",
    "build_assistance",
    "build_emg_stage",
    "build_model",
    "load_subject",
    "offline_estimate",
]

log = logging.getLogger(__name__)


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
    from nmbc.emg.processor import EmgProcessor
    from nmbc.emg.settings import settings_from_dict

    settings = settings_from_dict(_subject_processing(subject), where="subject emg.processing")
    if getattr(settings, "input", "raw") == "envelope":
        raise ConfigError(
            "the stream carries raw EMG but the subject's emg.processing says input = "
            "'envelope'; pass --emg-input envelope if the stream holds envelopes"
        )
    return EmgStreamStage(EmgProcessor(settings, None).stream(tuple(channel_names), rate))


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
    """Read and validate a subject file (``nmbc.model.subject.load_subject``)."""
    from nmbc.model.subject import load_subject as load

    return load(path)


class EnsembleTorqueModel:
    """An ensemble subject's members stepped together, as a :class:`~nmbc.runtime.protocols.
    TorqueModel` whose torques are the members' mean per DOF followed by the band's bounds.

    :attr:`dof_names` is ``(*dofs, *dofs + "_band_lower", *dofs + "_band_upper")``, so the
    biological-torque outlet publishes the band and the recording keeps it; the assistance
    reads the mean columns by their plain names. :attr:`latest_band` holds the last frame's
    ``(mean, lower, upper)`` per plain DOF (one tuple, replaced whole at each frame, so a reader
    in another thread never sees a torn frame).
    """

    def __init__(self, stepper: Any) -> None:
        self.stepper = stepper
        self.channel_names = tuple(stepper.channel_names)
        self.coordinate_names = tuple(stepper.coordinate_names)
        self.base_dof_names = tuple(stepper.dof_names)
        self.dof_names = (
            *self.base_dof_names,
            *(f"{d}_band_lower" for d in self.base_dof_names),
            *(f"{d}_band_upper" for d in self.base_dof_names),
        )
        self.n_members = stepper.n_members
        self.level = stepper.level
        nan = np.full(len(self.base_dof_names), np.nan)
        self.latest_band: tuple[np.ndarray, np.ndarray, np.ndarray] = (nan, nan, nan)

    def step(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> np.ndarray:
        """Every member one frame; returns ``[mean, lower, upper]`` concatenated, N·m."""
        frame = self.stepper.step(excitations, angles, dt)
        self.latest_band = (frame.mean, frame.lower, frame.upper)
        return np.concatenate([frame.mean, frame.lower, frame.upper])


class WrappedAssistance:
    """An assistance stage that changes only the torque its inner stage is given; warm-up,
    faults and resets are the inner stage's (subclasses define :meth:`step`)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.dof_names = tuple(inner.dof_names)

    def warm_up(self) -> None:
        """The inner stage's warm-up."""
        warm = getattr(self.inner, "warm_up", None)
        if warm is not None:
            warm()

    def trip(self, cause: str) -> None:
        """Latch an external fault on the inner stage."""
        self.inner.trip(cause)

    def reset(self) -> None:
        """Clear the inner stage's faults."""
        self.inner.reset()

    @property
    def faulted(self) -> bool:
        """The inner stage's own fault (a wrapper never faults by itself)."""
        return bool(getattr(self.inner, "faulted", False))

    @property
    def fault_reason(self) -> str:
        """The inner stage's fault, for people."""
        return str(getattr(self.inner, "fault_reason", ""))


class BandAwareAssistance(WrappedAssistance):
    """An assistance stage whose input is scaled by the band rule (:mod:`nmbc.control.
    band_rule`): ``inner.step(s · τ̄)``, so the command is ``ratio · s · τ̄`` with the inner
    stage's hard limit, rate limit and faults unchanged, and never above what the ratio alone
    gives (``0 ≤ s ≤ 1``). ``s`` is taken from the model's :attr:`EnsembleTorqueModel.
    latest_band` at every tick and released at most ``tick / release_s`` per tick.
    """

    def __init__(self, inner: Any, model: EnsembleTorqueModel, rule: Any, period: float) -> None:
        super().__init__(inner)
        self.model = model
        self.rule = rule
        self.period = float(period)
        missing = [d for d in self.dof_names if d not in model.base_dof_names]
        if missing:
            raise ConfigError(f"band-aware assistance: {', '.join(missing)} not in the model")
        self._cols = np.array([model.base_dof_names.index(d) for d in self.dof_names])
        self.last_scale = np.zeros(len(self.dof_names))

    def step(self, biological: np.ndarray, age: float) -> np.ndarray:
        """Commands (N·m) for the mean torques of :attr:`dof_names`, ``age`` s old."""
        mean, lower, upper = self.model.latest_band
        c = self._cols
        s = self.rule.scale(mean[c], lower[c], upper[c], self.period)
        self.last_scale = s
        scaled = np.where(np.isfinite(biological), s * biological, biological)
        return self.inner.step(scaled, age)

    def reset(self) -> None:
        """Clear the inner stage's faults and the rule's release state."""
        super().reset()
        self.rule.reset()


def build_model(subject: Any) -> Any:
    """The model's streaming stepper, as a :class:`~nmbc.runtime.protocols.TorqueModel`.

    ``EmgDrivenModel(subject).stepper()``, its tendons checked at the neutral pose and its
    kernels compiled (a frame computed and not committed). An ensemble subject (more than one
    member) gives an :class:`EnsembleTorqueModel` (every member, the mean and the band).
    """
    from nmbc.io.trial import Signals
    from nmbc.model.emgdriven import EmgDrivenModel

    model = EmgDrivenModel(subject)
    # The offline estimate checks each muscle's tendon slack length against its muscle-tendon
    # unit at the trial's poses; live there is no trial: the neutral pose.
    names = tuple(model.coordinate_names)
    model.kinematics(Signals(names, np.zeros((1, len(names))), "the neutral pose"))
    if getattr(subject, "n_members", 1) > 1:
        from nmbc.model.band_stepper import EnsembleStepper

        for member in subject.members()[1:]:
            EmgDrivenModel(member, geometry=model.geometry).kinematics(
                Signals(names, np.zeros((1, len(names))), "the neutral pose")
            )
        ens = EnsembleStepper(subject)
        ens.warm_up()  # compiles (or loads) the one-call ensemble frame; the state untouched
        return EnsembleTorqueModel(ens)
    stepper = model.stepper()
    stepper.try_step(
        np.zeros(len(stepper.channel_names)), np.zeros(len(stepper.coordinate_names)), 0.01
    )
    return stepper


def offline_estimate(subject: Any, trial: Any) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """Offline torques of a trial (``nmbc estimate``): time, DOF names, ``(n, n_dofs)`` N·m."""
    from nmbc.model.emgdriven import EmgDrivenModel

    est = EmgDrivenModel(subject).estimate(trial)
    return np.asarray(est.time), tuple(est.torques.names), np.asarray(est.torques.values)


# ---------------------------------------------------------------------------- assistance
class ControlAssistance:
    """:class:`nmbc.control.BilateralAssistance` as an :class:`~nmbc.runtime.protocols.
    AssistanceStage`, every side stepped in one compiled call.

    The sides' parameters and states are rows of two arrays held here; each side's
    :class:`~nmbc.control.AssistanceSide` works on its own row (a view), so both always agree
    and the compiled command path steps the same memory (:meth:`compiled_parts`).
    """

    def __init__(self, bilateral: BilateralAssistance) -> None:
        self._a = bilateral
        self.dof_names = tuple(bilateral.coordinates)
        self._sides = [bilateral.sides[c] for c in self.dof_names]
        # (n,) record arrays; each side keeps a (1,) view of its row
        self._p = np.ascontiguousarray(np.concatenate([s._p for s in self._sides]))
        self._s = np.ascontiguousarray(np.concatenate([s._s for s in self._sides]))
        for i, side in enumerate(self._sides):
            side._p, side._s = self._p[i : i + 1], self._s[i : i + 1]
        self._out = np.zeros(len(self.dof_names))
        self._n_faulted = 0
        # Scratch copies that only warm_up() steps (zero in, zero out).
        self._warm_p, self._warm_s = self._p.copy(), np.zeros_like(self._s)
        self._warm_in = np.zeros(len(self.dof_names))
        self._warm_out = np.zeros(len(self.dof_names))
        self.warm_up()  # compiles the kernel now

    def warm_up(self) -> None:
        """Step scratch copies with zero torque (touches :meth:`step`'s code; the real state
        is untouched; see ``RealtimeLoop.warm_up``)."""
        self._warm_s[:] = np.zeros_like(self._warm_s)
        ck.assistance_sides(self._warm_p, self._warm_s, self._warm_in, 0.0, self._warm_out)

    def compiled_parts(self) -> tuple[np.ndarray, np.ndarray, None]:
        """The sides' parameter and state rows (the live arrays, no copies) for the compiled
        command path, and no write-back (the kernel steps this memory)."""
        return self._p, self._s, None

    def step(self, biological: np.ndarray, age: float) -> np.ndarray:
        """Commands (N·m) for the biological torques of :attr:`dof_names`, ``age`` s old."""
        n = ck.assistance_sides(self._p, self._s, biological, float(age), self._out)
        if n != self._n_faulted:
            if n > self._n_faulted:
                log.warning("assistance fault, command latched to 0: %s", self.fault_reason)
            self._n_faulted = n
        return self._out.copy()  # a caller may keep it

    def trip(self, cause: str) -> None:
        """Latch an external fault on every side."""
        self._a.trip(cause)
        self._n_faulted = int(np.count_nonzero(self._s["fault"] != AssistanceFault.NONE))

    def reset(self) -> None:
        """Clear the faults of every side."""
        self._a.reset()
        self._n_faulted = 0

    @property
    def faulted(self) -> bool:
        """Whether a side latched a fault of its own (a stale or non-finite input)."""
        return self._n_faulted > 0

    @property
    def fault_reason(self) -> str:
        """The sides' latched faults, for people."""
        return ", ".join(
            f"{c}: {AssistanceFault(int(self._s['fault'][i])).name}"
            for i, c in enumerate(self.dof_names)
            if self._s["fault"][i] != AssistanceFault.NONE
        )


def build_assistance(
    dof_names: Sequence[str],
    *,
    support_ratio: float,
    limit: float,
    rate_limit: float,
    period: float,
    max_input_age: float = 0.05,
) -> ControlAssistance:
    """Support ratio, ±limit and rate limit per side (:mod:`nmbc.control`), compiled."""
    params = AssistanceParams(
        support_ratio=support_ratio,
        limit=limit,
        rate_limit=rate_limit,
        max_input_age=max_input_age,
        dt=period,
    )
    return ControlAssistance(BilateralAssistance(params, tuple(dof_names)))
