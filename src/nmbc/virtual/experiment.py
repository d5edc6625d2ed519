"""The virtual NMBC experiment: calibration data, the closed loop, and recordings.

What runs here, per virtual person:

1. **MVC**: three maximal contractions per channel through nmbc's EMG stage give the person's
   MVC peaks; they go into the subject file, where the model reads them.
2. **Calibration data**: level walking at 0.5 and 0.7 m/s without assistance; the raw 1 kHz EMG
   is processed causally (exactly as at run time) and sampled at the model rate; the measured
   ankle torque is the person's true torque plus noise and heel-strike artefacts
   (:func:`nmbc.virtual.walking.measured_torque`).
3. **Closed loop** (:class:`ClosedLoop`), for the paper's protocol, once non-assisted (support
   ratio 0: the exoskeleton tracks zero torque) and once assisted. At 100 Hz: the person's drive
   → raw EMG (1 kHz) → causal EMG stage → calibrated model (:class:`~nmbc.model.emgdriven.
   ModelStepper`) → assistance (:class:`~nmbc.control.Assistance`, 1 kHz) → PD + DOB controller
   against the SEA plant (the compiled 1 kHz kernel of :mod:`nmbc.control`) → exoskeleton torque
   → the person.
4. **The person's response** (a simulation hypothesis, not evidence): the gait's total ankle
   torque is preserved. The total is what the same person produces unassisted (a twin of the
   true model fed the full drive); a second twin with no drive gives its passive part. Each leg
   scales the drive of all its ankle muscles by a factor ``s`` in [0, 1] that the person *learns
   over the gait cycle* (1 % phase bins): the torque error they sense (biological − (total −
   exoskeleton torque)) reaches them after the neural ``response_delay`` and corrects ``s`` at
   the phase where it happened (and its neighbours) for the next strides by a damped Newton step
   on biological(s) ≈ passive + s · (total − passive), so the response settles within a few
   strides (``adaptation_rate``). Where the exoskeleton torque exceeds what the person's muscles
   actively give (passive torque cannot be reduced), the target cannot be met; the remaining
   mismatch is reported. A purely reactive response (felt torque, one delay later) would act
   120–200 ms late on a push-off that lasts about 300 ms and barely lower the peak.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from nmbc._toml import dumps_toml
from nmbc.control import (
    Assistance,
    AssistanceParams,
    ControllerDesign,
    SeaParams,
    load_control_config,
)
from nmbc.control import kernels as ckern
from nmbc.control.controller import new_controller_state
from nmbc.control.passivity import design_controller
from nmbc.control.sea import discretize
from nmbc.emg.mvc import MvcNormaliser
from nmbc.emg.processor import EmgProcessor
from nmbc.emg.recording import EmgRecording
from nmbc.emg.settings import EmgSettings
from nmbc.errors import ConfigError
from nmbc.io.sto import Table, write_table
from nmbc.io.trial import Signals, Trial
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.model.subject import Subject
from nmbc.virtual import walking as wk
from nmbc.virtual.person import VirtualPerson
from nmbc.virtual.protocol import Protocol

if TYPE_CHECKING:
    from nmbc.virtual.ensemble import EnsembleHooks
    from nmbc.virtual.online import OnlineHooks

__all__ = [
    "ClosedLoop",
    "LoopResult",
    "calibration_trials",
    "fit_mvc",
    "with_mvc",
    "write_recording",
]

Progress = Callable[[float], None]
SIDES = wk.SIDES
FRAME_DT = 1.0 / wk.MODEL_RATE
TICKS = round(wk.EMG_RATE / wk.MODEL_RATE)  # 1 kHz ticks per model frame
PHASE_BINS = 100  # resolution of the learnt drive scale over the gait cycle (1 % bins)
ADAPTATION_RATE = 0.3  # fraction of the relative torque error corrected per update
_SPREAD = ((-2, 0.25), (-1, 0.5), (0, 1.0), (1, 0.5), (2, 0.25))  # an error also informs neighbours
_MIN_ACTIVE = 2.0  # N·m: where the drive makes less torque than this, the person cannot act


def _noop(_: float) -> None:
    return None


# -- EMG ------------------------------------------------------------------------------------------
def fit_mvc(rng: np.random.Generator, settings: EmgSettings | None = None) -> dict[str, float]:
    """The person's MVC peaks from a simulated MVC session, through nmbc's EMG stage."""
    t, raw = wk.mvc_recording(rng)
    rec = EmgRecording(raw.names, raw.values, wk.EMG_RATE, t, "virtual MVC")
    norm = MvcNormaliser(settings).fit([rec])
    return {name: float(v) for name, v in norm.peaks_.items()}


def with_mvc(subject: Subject, peaks: dict[str, float], name: str | None = None) -> Subject:
    """``subject`` with the person's MVC peaks in its ``[emg]`` section (and a new name)."""
    emg = subject.data.emg.model_copy(update={"mvc": dict(peaks)})
    update: dict = {"emg": emg}
    if name:
        update["name"] = name
    return Subject(subject.data.model_copy(update=update), subject.path)


def _drive_1khz(drive: np.ndarray) -> np.ndarray:
    """Frame drive (n, c) held linearly between frames at 1 kHz: (n * TICKS, c)."""
    n = drive.shape[0]
    t_frames = np.arange(n) * TICKS
    t_fine = np.arange(n * TICKS) - (TICKS - 1)
    return np.column_stack(
        [np.interp(t_fine, t_frames, drive[:, j]) for j in range(drive.shape[1])]
    )


def envelopes_causal(
    drive: np.ndarray, names: tuple[str, ...], rng: np.random.Generator, settings: EmgSettings
) -> np.ndarray:
    """Raw EMG for a frame drive, processed causally; sampled at the frames (n, c)."""
    raw = wk.raw_emg(_drive_1khz(drive), rng)
    stream = EmgProcessor(settings, None).stream(names, wk.EMG_RATE)
    env = stream.process(raw)
    return env[TICKS - 1 :: TICKS]


# -- calibration data -----------------------------------------------------------------------------
def true_torques(person: VirtualPerson, data: wk.WalkingData) -> np.ndarray:
    """The person's true ankle torques (n, 2) for a drive (the true model, offline)."""
    trial = Trial(name="true", time=data.time, emg=data.drive, angles=data.angles, torques=None)
    est = EmgDrivenModel(person.true_subject).estimate(trial)
    return np.column_stack([est.torques[f"ankle_angle_{s}"] for s in SIDES])


def calibration_trials(
    person: VirtualPerson,
    speeds: tuple[float, ...] = (0.5, 0.7),
    duration: float = 30.0,
    settings: EmgSettings | None = None,
) -> list[Trial]:
    """Level non-assisted walking at each speed: envelopes, angles and measured ankle torque."""
    settings = settings or EmgSettings()
    out = []
    for k, speed in enumerate(speeds):
        rng = np.random.default_rng([person.seed, person.index, 100 + k])
        time = np.arange(round(duration * wk.MODEL_RATE)) * FRAME_DT
        data = wk.synthesize_walking(
            person, time, np.full_like(time, speed), np.zeros_like(time), rng.uniform(0, 1)
        )
        env = envelopes_causal(data.drive.values, data.drive.names, rng, settings)
        true = true_torques(person, data)
        measured = {
            f"ankle_angle_{s}": wk.measured_torque(true[:, j], time, data.heel_strikes[s], rng)
            for j, s in enumerate(SIDES)
        }
        out.append(wk.to_trial(f"level_{speed:g}", data, env, measured))
    return out


# -- the closed loop ------------------------------------------------------------------------------
@dataclass
class _Actuator:
    """One ankle's SEA with its controller: persistent state for the compiled 1 kHz kernel."""

    cp: np.ndarray
    pp: np.ndarray
    disc: object
    cs: np.ndarray
    x: np.ndarray
    pending: np.ndarray
    out: np.ndarray = field(default_factory=lambda: np.zeros((8, TICKS)))

    @classmethod
    def make(cls, design, plant: SeaParams) -> _Actuator:
        return cls(
            design.packed(), plant.packed(), discretize(plant), new_controller_state(),
            np.zeros(2), np.zeros(plant.delay_samples),
        )  # fmt: skip

    def run(self, reference: np.ndarray, joint_angle: np.ndarray) -> np.ndarray:
        d = self.disc
        ckern.simulate(
            self.cp, self.cs, self.pp, d.ad, d.bd, d.cbar, d.dbar, self.x, self.pending,
            reference, joint_angle, self.out,
        )  # fmt: skip
        return self.out


@dataclass
class LoopResult:
    """What one session of the closed loop produced (frames at the model rate).

    Attributes
    ----------
    time
        Frame times, s.
    angles
        Joint angles (rad) by coordinate.
    drive
        The person's actual neural drive by channel (after the response to assistance).
    excitations
        Normalised EMG envelopes the model saw, by channel.
    torque_true
        The person's true biological ankle torques, N·m, ``(n, 2)`` (r, l).
    torque_unassisted
        The gait's total: the same person's true torque with the full drive (``s = 1``), N·m.
    torque_estimate
        NMBC's estimated biological ankle torques, N·m.
    torque_oracle
        The same estimate with the person's true parameters (same EMG, same MVC peaks): what
        a perfect calibration would give, so the difference to ``torque_estimate`` is the
        calibration's and the rest is the EMG's, N·m.
    command
        Assistance command at the end of each frame, N·m.
    torque_exo
        Measured exoskeleton (spring) torque at the end of each frame, N·m.
    max_abs_command
        Largest |command| over every 1 kHz tick, N·m.
    drive_scale
        The response factor ``s`` per frame and leg.
    response_mismatch
        |true − (total − exo)| torque per frame and leg, N·m (how far the response is from
        the hypothesis' target at that frame).
    forces
        Estimated muscle-tendon forces by muscle, N.
    forces_true
        The person's true muscle-tendon forces by muscle, N.
    band_lower, band_upper
        With an ensemble subject (:class:`~nmbc.virtual.ensemble.EnsembleHooks`): the band of
        ``torque_estimate`` (then the members' mean) per frame, N·m; else ``None``.
    band_scale
        With an ensemble subject: the band rule's scale ``s`` of the support ratio per frame
        (the effective ratio is ``support_ratio · s``); else ``None``.
    """

    time: np.ndarray
    angles: Signals
    drive: Signals
    excitations: Signals
    torque_true: np.ndarray
    torque_unassisted: np.ndarray
    torque_estimate: np.ndarray
    torque_oracle: np.ndarray
    command: np.ndarray
    torque_exo: np.ndarray
    max_abs_command: float
    drive_scale: np.ndarray
    response_mismatch: np.ndarray
    forces: Signals
    forces_true: Signals
    band_lower: np.ndarray | None = None
    band_upper: np.ndarray | None = None
    band_scale: np.ndarray | None = None


class ClosedLoop:
    """A virtual person wearing the exoskeleton, controlled by NMBC.

    Parameters
    ----------
    person
        The virtual person (their true model stays inside this object).
    calibrated
        The subject NMBC uses (calibrated, with the person's MVC peaks).
    support_ratio
        Assistance ratio (0 = non-assisted: the exoskeleton tracks zero torque).
    emg_settings
        The EMG chain (the one calibration used).
    design
        The low-level controller (default: :func:`~nmbc.control.passivity.design_controller`
        of the default control configuration, α from its passivity search).
    adaptation_rate
        Fraction of the sensed relative torque error that one update corrects in the learnt
        drive scale (each 1 % phase bin is updated about 1.3 times per stride at 100 Hz, and
        its neighbours with it, so 0.3 settles in a few strides).
    """

    def __init__(
        self,
        person: VirtualPerson,
        calibrated: Subject,
        support_ratio: float,
        emg_settings: EmgSettings | None = None,
        design: ControllerDesign | None = None,
        adaptation_rate: float = ADAPTATION_RATE,
    ) -> None:
        if not 0.0 < adaptation_rate <= 1.0:
            raise ConfigError(f"adaptation_rate must be in (0, 1], got {adaptation_rate}")
        self.adaptation_rate = float(adaptation_rate)
        self.person = person
        self.support_ratio = float(support_ratio)
        self.emg_settings = emg_settings or EmgSettings()
        true_model = EmgDrivenModel(person.true_subject)  # one model, three independent states
        self._true = true_model.stepper()
        self._free = true_model.stepper()
        self._passive = true_model.stepper()
        oracle = Subject(
            person.true_subject.data.model_copy(update={"emg": calibrated.data.emg}),
            person.true_subject.path,
        )
        self._oracle = EmgDrivenModel(oracle).stepper()
        self._nmbc = EmgDrivenModel(calibrated).stepper()
        cfg = load_control_config()
        self._params = replace(AssistanceParams.from_config(cfg), support_ratio=self.support_ratio)
        self.limit = float(self._params.limit)
        self._plant = SeaParams.from_config(cfg)
        self._design = design if design is not None else design_controller(cfg)[0]
        self.channels = self._true.channel_names
        if self._nmbc.channel_names != self.channels:
            raise ValueError("calibrated subject and true subject have different channels")
        self.coords = self._true.coordinate_names
        self._side_channels = [
            np.array([i for i, c in enumerate(self.channels) if c.endswith(f"_{s}")]) for s in SIDES
        ]
        self._ankle = [self.coords.index(f"ankle_angle_{s}") for s in SIDES]
        self._dof = np.array([self._true.dof_names.index(f"ankle_angle_{s}") for s in SIDES])

    def run(
        self,
        protocol: Protocol,
        rng: np.random.Generator,
        progress: Progress = _noop,
        online: OnlineHooks | None = None,
        ensemble: EnsembleHooks | None = None,
    ) -> LoopResult:
        """Walk the protocol once; returns the session's frames.

        ``progress(fraction)`` is called every 1000 frames with the fraction of the session done.
        With ``online`` (:class:`~nmbc.virtual.online.OnlineHooks`, the demo's
        ``--online-calibration``) NMBC's model is ``online.model`` (an :class:`~nmbc.runtime.
        online.OnlineModel`: transparent mode, swaps of accepted candidates) fed the person's
        measured torque, the assistance input is held at zero until
        ``online.model.may_assist``, and every 1 kHz command tick is kept (``online.ticks``).
        With ``ensemble`` (:class:`~nmbc.virtual.ensemble.EnsembleHooks`, the demo's
        ``--ensemble N``) NMBC's model steps every member of the calibrated ensemble in one
        compiled call per frame, the estimate is their mean, and the assistance is ``nmbc
        run``'s band-aware assistance (the band and every command tick are kept). Without
        either the loop is exactly the offline demo's.
        """
        if online is not None and ensemble is not None:
            raise ConfigError("an online calibration and an ensemble exclude each other")
        person = self.person
        n = math.floor(protocol.duration * wk.MODEL_RATE)
        time = np.arange(n) * FRAME_DT
        speed, slope = protocol.speed_and_slope(time)
        data = wk.synthesize_walking(person, time, speed, slope, rng.uniform(0, 1))
        q_all = np.ascontiguousarray(data.angles.select(self.coords))
        template_drive = np.ascontiguousarray(data.drive.select(self.channels))
        n_ch = len(self.channels)

        assist = [Assistance(self._params, f"ankle_angle_{s}") for s in SIDES]
        actuators = [_Actuator.make(self._design, self._plant) for _ in SIDES]
        stream = EmgProcessor(self.emg_settings, None).stream(self.channels, wk.EMG_RATE)
        true, free, passive = self._true, self._free, self._passive
        est, oracle = self._nmbc, self._oracle
        for stepper in (true, free, passive, est, oracle):
            stepper.reset()
        if online is not None:
            est = online.model.stepper  # forces from the running (swapped) model
            online.begin(n, data, time)
        if ensemble is not None:
            ensemble.begin(n, assist, self._nmbc.dof_names)
        keep = online if online is not None else ensemble  # keeps every command tick

        delay_frames = max(1, round(person.response_delay * wk.MODEL_RATE))
        # what the person senses reaches them response_delay later: a ring of frames
        sensed_error = np.zeros((delay_frames, 2))
        sensed_active = np.zeros((delay_frames, 2))  # active (drive-made) part of the total
        sensed_bin = np.zeros((delay_frames, 2), dtype=np.int64)
        drive_scale = np.ones((2, PHASE_BINS))  # the learnt drive scale over the gait cycle
        leg_phase = np.column_stack([data.phase, data.phase + 0.5])  # left: half a cycle later
        bins = (np.mod(leg_phase, 1.0) * PHASE_BINS).astype(np.int64) % PHASE_BINS
        out_drive = np.empty((n, n_ch))
        out_exc = np.empty((n, n_ch))
        tq_true = np.empty((n, 2))
        tq_free = np.empty((n, 2))
        tq_est = np.empty((n, 2))
        tq_oracle = np.empty((n, 2))
        cmd_out = np.zeros((n, 2))
        exo_out = np.zeros((n, 2))
        scale = np.ones((n, 2))
        mismatch = np.zeros((n, 2))
        forces = np.empty((n, len(self._nmbc.model.muscle_names)))
        forces_true = np.empty((n, len(self._true.model.muscle_names)))
        max_cmd = 0.0

        no_drive = np.zeros(n_ch)
        ramp = (np.arange(1, TICKS + 1) / TICKS)[:, None]
        prev_drive = template_drive[0].copy()
        prev_q = q_all[0].copy()
        block = 1000
        carrier = np.empty((0, n_ch))
        sensor = np.empty((0, n_ch))
        exc = np.empty(n_ch)
        s = np.ones(2)
        for k in range(n):
            if k % block == 0:
                carrier = wk.carrier(block * TICKS, n_ch, rng)
                sensor = wk.SENSOR_NOISE * rng.standard_normal((block * TICKS, n_ch))
                progress(k / n)
            q = q_all[k]
            d = template_drive[k]
            # learning: the torque error sensed response_delay ago corrects the drive scale at
            # the gait phase where it happened (and its neighbours), for the next strides
            slot = k % delay_frames
            for j in range(2):
                active = sensed_active[slot, j]
                if abs(active) > _MIN_ACTIVE:
                    b = sensed_bin[slot, j]
                    # a damped Newton step on bio(s) ≈ passive + s · active
                    step = -self.adaptation_rate * sensed_error[slot, j] / active
                    for off, wt in _SPREAD:
                        bb = (b + off) % PHASE_BINS
                        drive_scale[j, bb] = min(1.0, max(0.0, drive_scale[j, bb] + wt * step))
                s[j] = drive_scale[j, bins[k, j]]
            actual = self._scaled(d, s)
            tf = free.step(d, q, FRAME_DT)  # the same person, unassisted: the gait's total
            tz = passive.step(no_drive, q, FRAME_DT)  # and with no drive: the passive part
            tq = true.step(actual, q, FRAME_DT)
            forces_true[k] = true.last().forces
            for j in range(2):
                tq_true[k, j] = tq[self._dof[j]]
                tq_free[k, j] = tf[self._dof[j]]
            scale[k] = s
            out_drive[k] = actual

            # sensors: raw EMG over the frame (1 kHz), processed causally
            r0 = (k % block) * TICKS
            d_fine = prev_drive + (actual - prev_drive) * ramp
            raw = d_fine * carrier[r0 : r0 + TICKS] + sensor[r0 : r0 + TICKS]
            env = stream.process(raw)
            exc[:] = env[-1]
            out_exc[k] = exc
            prev_drive = actual

            # NMBC: the calibrated model, then assistance and the actuator at 1 kHz
            if ensemble is not None:
                te = ensemble.step(k, exc, q)
                forces[k] = ensemble.forces()
            elif online is not None:
                te = online.step(k, exc, q, tq_true[k])
                forces[k] = est.last().forces
            else:
                te = est.step(exc, q, FRAME_DT)
                forces[k] = est.last().forces
            to = oracle.step(exc, q, FRAME_DT)
            if ensemble is not None:  # both sides' ticks, through the band-aware assistance
                refs = ensemble.assist(k, te[self._dof])
            for j in range(2):
                tau = te[self._dof[j]]
                tq_est[k, j] = tau
                tq_oracle[k, j] = to[self._dof[j]]
                if online is not None and not online.model.may_assist:
                    tau = 0.0  # transparent mode: the assistance input is held at zero
                ref = refs[j] if ensemble is not None else assist[j].run(np.full(TICKS, tau))
                if keep is not None:
                    keep.ticks[k * TICKS : (k + 1) * TICKS, j] = ref
                m = float(np.max(np.abs(ref)))
                max_cmd = m if m > max_cmd else max_cmd
                qa = np.linspace(prev_q[self._ankle[j]], q[self._ankle[j]], TICKS + 1)
                o = actuators[j].run(np.ascontiguousarray(ref), qa)
                cmd_out[k, j] = ref[-1]
                exo_out[k, j] = o[1, -1]
                # what the person will sense: biological torque vs total − exo torque, signed
                # so that > 0 means "more than needed" whatever the torque's direction
                felt = o[5].mean()
                err = tq_true[k, j] - (tq_free[k, j] - felt)
                sensed_error[slot, j] = err
                sensed_active[slot, j] = tq_free[k, j] - tz[self._dof[j]]
                sensed_bin[slot, j] = bins[k, j]
                mismatch[k, j] = abs(err)
            prev_q = q

        return LoopResult(
            time=time,
            angles=data.angles,
            drive=Signals(self.channels, out_drive, "virtual drive"),
            excitations=Signals(self.channels, out_exc / self._nmbc_mvc(), "virtual EMG"),
            torque_true=tq_true,
            torque_unassisted=tq_free,
            torque_estimate=tq_est,
            torque_oracle=tq_oracle,
            command=cmd_out,
            torque_exo=exo_out,
            max_abs_command=max_cmd,
            drive_scale=scale,
            response_mismatch=mismatch,
            forces=Signals(self._nmbc.model.muscle_names, forces, "nmbc"),
            forces_true=Signals(self._true.model.muscle_names, forces_true, "virtual truth"),
            band_lower=None if ensemble is None else ensemble.lower,
            band_upper=None if ensemble is None else ensemble.upper,
            band_scale=None if ensemble is None else ensemble.scale,
        )

    def _nmbc_mvc(self) -> np.ndarray:
        # (the MVC peaks are the person's: the same in every online candidate)
        return self._nmbc.model.subject.mvc()

    def _scaled(self, drive: np.ndarray, s: np.ndarray) -> np.ndarray:
        out = drive.copy()
        for j in range(2):
            out[self._side_channels[j]] *= s[j]
        return out


# -- recordings -----------------------------------------------------------------------------------
def write_recording(
    folder: Path,
    result: LoopResult,
    *,
    subject: str,
    support_ratio: float,
    assisted: bool,
    protocol: Protocol,
    info: dict | None = None,
) -> Path:
    """Write a session in the analysis recording format (``docs/analysis.md``)."""
    folder.mkdir(parents=True, exist_ok=True)
    t = result.time
    ankle = tuple(f"ankle_angle_{s}" for s in SIDES)
    write_table(folder / "angles.sto", Table(t, result.angles.values, result.angles.names))
    write_table(folder / "emg.sto", Table(t, result.excitations.values, result.excitations.names))
    bio, names = result.torque_estimate, ankle
    if result.band_lower is not None and result.band_upper is not None:
        # as nmbc run's biological-torque outlet: the mean, then the band's bounds
        bio = np.column_stack([bio, result.band_lower, result.band_upper])
        names = (*ankle, *(f"{d}_band_lower" for d in ankle), *(f"{d}_band_upper" for d in ankle))
    write_table(folder / "torque_biological.sto", Table(t, bio, names))
    if result.band_scale is not None:
        write_table(folder / "band_scale.sto", Table(t, result.band_scale, ankle))
    write_table(folder / "torque_exo.sto", Table(t, result.torque_exo, ankle))
    write_table(folder / "torque_true.sto", Table(t, result.torque_true, ankle))
    write_table(folder / "muscle_forces.sto", Table(t, result.forces.values, result.forces.names))
    (folder / "conditions.csv").write_text(protocol.conditions_csv())
    meta = {
        "schema_version": 1,
        "subject": subject,
        "support_ratio": support_ratio if assisted else 0.0,
        "exo_condition": "assisted" if assisted else "non-assisted",
        "conditions": "conditions.csv",
        "info": {"source": "nmbc demo: simulated (virtual person, see the report)", **(info or {})},
    }
    (folder / "recording.toml").write_text(dumps_toml(meta))
    return folder
