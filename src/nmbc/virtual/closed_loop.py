"""The closed loop of the virtual experiment: a virtual person wearing the exoskeleton, run by nmbc.

NMBC's side is the real runtime (:class:`nmbc.runtime.Session`, hence
:class:`~nmbc.runtime.RealtimeLoop` with its safety monitor, command guard and schedule) on a
simulated clock: the person's raw EMG (1 kHz, sent in 10 ms blocks) and joint angles (100 Hz)
reach it as simulated streams, it runs the causal EMG stage, the calibrated model once per frame,
the assistance and the guard at 1 kHz, and the simulated actuator (PD + DOB controller and SEA)
every tick. The person's side (the world) runs once per frame, from the clock's moves:

1. the person's response (a simulation hypothesis, not evidence): the gait's total ankle torque
   is preserved. The total is what the same person produces unassisted (a twin of the true
   model fed the full drive); a second twin with no drive gives its passive part. Each leg
   scales the drive of all its ankle muscles by a factor ``s`` in [0, 1] that the person
   *learns over the gait cycle* (1 % phase bins): the torque error they sense (biological −
   (total − exoskeleton torque)) reaches them after the neural ``response_delay`` and corrects
   ``s`` at the phase where it happened (and its neighbours) for the next strides by a damped
   Newton step on biological(s) ≈ passive + s · (total − passive), so the response settles
   within a few strides (``adaptation_rate``). Where the exoskeleton torque exceeds what the
   person's muscles actively give (passive torque cannot be reduced), the target cannot be
   met; the remaining mismatch is reported. A purely reactive response (felt torque, one delay
   later) would act 120–200 ms late on a push-off that lasts about 300 ms and barely lower the
   peak.
2. the person's true torques (the true model), their raw EMG over the frame and the frame's
   angles, fed to the streams;
3. after the frame's ten ticks: the exoskeleton torque the person felt (the spring torque
   averaged over those ticks), the command, for the response of later frames.

A reference outside NMBC: the same estimate with the person's true parameters (same EMG, same
MVC peaks), stepped on the excitations NMBC's model saw.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nmbc.control import ControllerDesign, SeaParams, load_control_config
from nmbc.control.passivity import design_controller
from nmbc.emg.processor import EmgProcessor
from nmbc.emg.settings import EmgSettings
from nmbc.errors import ConfigError
from nmbc.io.trial import Signals
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.model.subject import Subject
from nmbc.runtime.actuator import SimulatedActuator
from nmbc.runtime.report import LoopReport
from nmbc.runtime.session import Session
from nmbc.runtime.simulated import CallbackSink, FeedSource, SimulatedClock
from nmbc.runtime.stages import EmgStreamStage
from nmbc.virtual import walking as wk
from nmbc.virtual.person import VirtualPerson
from nmbc.virtual.protocol import Protocol

__all__ = ["ClosedLoop", "LoopResult"]

Progress = Callable[[float], None]
SIDES = wk.SIDES
DOFS = tuple(f"ankle_angle_{s}" for s in SIDES)
FRAME_DT = 1.0 / wk.MODEL_RATE
TICK = 1.0 / wk.EMG_RATE  # the command loop's period: 1 kHz, the EMG's rate
TICKS = round(wk.EMG_RATE / wk.MODEL_RATE)  # 1 kHz ticks per model frame
PHASE_BINS = 100  # resolution of the learnt drive scale over the gait cycle (1 % bins)
ADAPTATION_RATE = 0.3  # fraction of the relative torque error corrected per update
_SPREAD = ((-2, 0.25), (-1, 0.5), (0, 1.0), (1, 0.5), (2, 0.25))  # an error also informs neighbours
_MIN_ACTIVE = 2.0  # N·m: where the drive makes less torque than this, the person cannot act
T0 = 100.0  # the simulated clock's time of the first frame, s


def _noop(_: float) -> None:
    return None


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
        The runtime's command at the last tick of each frame, N·m.
    torque_exo
        Measured exoskeleton (spring) torque at the last tick of each frame (as the device
        samples it, before that tick's command acts), N·m.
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
    report
        The runtime's report of the session (ticks, faults, ...).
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
    report: LoopReport | None = None


class _Tap:
    """NMBC's model as the runtime steps it, keeping what each frame gave (and stepping the
    true-parameter reference on the same excitations)."""

    def __init__(self, model: Any, oracle: Any, n: int) -> None:
        self.model, self.oracle = model, oracle
        self.channel_names = model.channel_names
        self.coordinate_names = model.coordinate_names
        self.dof_names = model.dof_names
        n_ch = len(model.channel_names)
        self.excitations = np.zeros((n, n_ch))
        self.torques = np.full((n, len(model.dof_names)), np.nan)
        self.oracle_torques = np.full((n, len(oracle.dof_names)), np.nan)
        self.forces = np.full((n, len(model.model.muscle_names)), np.nan)
        self.k = 0

    def step(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> np.ndarray:
        k = self.k
        out = self.model.step(excitations, angles, dt)
        if k < self.torques.shape[0]:
            self.excitations[k] = excitations
            self.torques[k] = out
            self.forces[k] = self.model.last().forces
            self.oracle_torques[k] = self.oracle.step(excitations, angles, dt)
        self.k = k + 1
        return out


class ClosedLoop:
    """A virtual person wearing the exoskeleton, controlled by NMBC (see the module docstring).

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
        self.calibrated = calibrated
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
        self._assistance_cfg = cfg.assistance
        self.limit = float(cfg.assistance.limit)
        self._plant = SeaParams.from_config(cfg)
        self._design = design if design is not None else design_controller(cfg)[0]
        self.channels = self._true.channel_names
        if self._nmbc.channel_names != self.channels:
            raise ValueError("calibrated subject and true subject have different channels")
        self.coords = self._true.coordinate_names
        self._side_channels = [
            np.array([i for i, c in enumerate(self.channels) if c.endswith(f"_{s}")]) for s in SIDES
        ]
        self._dof = [self._true.dof_names.index(d) for d in DOFS]
        self._est_dof = [self._nmbc.dof_names.index(d) for d in DOFS]

    def run(
        self, protocol: Protocol, rng: np.random.Generator, progress: Progress = _noop
    ) -> LoopResult:
        """Walk the protocol once through the runtime; returns the session's frames.

        ``progress(fraction)`` is called every 1000 frames with the fraction of the session done.
        """
        world = _World(self, protocol, rng, progress)
        for stepper in (self._true, self._free, self._passive, self._nmbc, self._oracle):
            stepper.reset()
        tap = _Tap(self._nmbc, self._oracle, world.n)
        actuator = SimulatedActuator(DOFS, self._design, self._plant)
        clock = SimulatedClock(T0, on_advance=world.advance)
        emg = FeedSource("virtual_emg", self.channels, wk.EMG_RATE, clock)
        angles = FeedSource("virtual_angles", self.coords, wk.MODEL_RATE, clock)
        world.connect(emg, angles, actuator)
        a = self._assistance_cfg
        session = Session(
            self.calibrated,
            support_ratio=self.support_ratio,
            assist=DOFS,
            limit_nm=a.limit,
            rate_limit_nm_s=a.rate_limit,
            rate_hz=1.0 / TICK,
            emg_input="raw",
            sources=(emg, angles),
            clock=clock,
            outlets=False,
            sinks={
                "command": CallbackSink("command", DOFS, world.on_command),
                "actuator": CallbackSink("actuator", DOFS, world.on_actuator),
            },
            emg_stage=EmgStreamStage(
                EmgProcessor(self.emg_settings, None).stream(self.channels, wk.EMG_RATE)
            ),
            model=tap,
            actuator=actuator,
            loop_options={
                # Simulated time: nothing to warm, no garbage collector to keep quiet, no
                # backlog to drop, no CPU time worth measuring.
                "warm_up_s": 0.0,
                "gc_freeze": False,
                "switch_interval_s": None,
                "discard_backlog": False,
                "model_cpu_time": False,
                "linger_s": 0.0,
            },
        )
        report = session.run(duration=world.n * FRAME_DT - 0.5 * TICK)
        world.finish_frame()
        return world.result(tap, report)

    def _nmbc_mvc(self) -> np.ndarray:
        return self._nmbc.model.subject.mvc()

    def _scaled(self, drive: np.ndarray, s: np.ndarray) -> np.ndarray:
        out = drive.copy()
        for j in range(2):
            out[self._side_channels[j]] *= s[j]
        return out


class _World:
    """The person's side of one session, one frame at a time (see the module docstring)."""

    def __init__(
        self, loop: ClosedLoop, protocol: Protocol, rng: np.random.Generator, progress: Progress
    ) -> None:
        person = loop.person
        self.loop, self.rng, self.progress = loop, rng, progress
        self.n = n = math.floor(protocol.duration * wk.MODEL_RATE)
        self.time = np.arange(n) * FRAME_DT
        speed, slope = protocol.speed_and_slope(self.time)
        self.data = wk.synthesize_walking(person, self.time, speed, slope, rng.uniform(0, 1))
        self.q_all = np.ascontiguousarray(self.data.angles.select(loop.coords))
        self.template_drive = np.ascontiguousarray(self.data.drive.select(loop.channels))
        n_ch = len(loop.channels)
        self.delay_frames = max(1, round(person.response_delay * wk.MODEL_RATE))
        # what the person senses reaches them response_delay later: a ring of frames
        self.sensed_error = np.zeros((self.delay_frames, 2))
        self.sensed_active = np.zeros((self.delay_frames, 2))  # active part of the total
        self.sensed_bin = np.zeros((self.delay_frames, 2), dtype=np.int64)
        self.drive_scale = np.ones((2, PHASE_BINS))  # the learnt drive scale over the cycle
        leg_phase = np.column_stack([self.data.phase, self.data.phase + 0.5])  # left: half later
        self.bins = (np.mod(leg_phase, 1.0) * PHASE_BINS).astype(np.int64) % PHASE_BINS
        self.out_drive = np.empty((n, n_ch))
        self.tq_true = np.empty((n, 2))
        self.tq_free = np.empty((n, 2))
        self.tq_passive = np.empty((n, 2))
        self.cmd_out = np.zeros((n, 2))
        self.exo_out = np.zeros((n, 2))
        self.scale = np.ones((n, 2))
        self.mismatch = np.zeros((n, 2))
        self.forces_true = np.empty((n, len(loop._true.model.muscle_names)))
        self.max_cmd = 0.0
        self.no_drive = np.zeros(n_ch)
        self.ramp = (np.arange(1, TICKS + 1) / TICKS)[:, None]
        self.prev_drive = self.template_drive[0].copy()
        self.block = 1000
        self.carrier = np.empty((0, n_ch))
        self.sensor = np.empty((0, n_ch))
        self.s = np.ones(2)
        self.k = -1  # the frame produced last
        self.finished = -1  # the frame whose ticks were summed up last
        self.felt = np.zeros(2)  # spring torque summed over the current frame's ticks
        self.n_felt = 0
        self.last_cmd = np.zeros(2)
        self.last_exo = np.zeros(2)
        self.exo_after = np.zeros(2)
        self.tick_offsets = (np.arange(TICKS) - (TICKS - 1)) * TICK  # EMG stamps in a frame

    def connect(self, emg: FeedSource, angles: FeedSource, actuator: SimulatedActuator) -> None:
        """The streams the world feeds and the actuator whose torque the person feels."""
        self.emg, self.angles, self.actuator = emg, angles, actuator

    # ---------------------------------------------------------- the runtime's ticks
    def on_command(self, command: np.ndarray, _t: float) -> None:
        """The command the runtime published this tick, N·m."""
        self.last_cmd[:] = command
        m = max(abs(float(command[0])), abs(float(command[1])))
        if m > self.max_cmd:
            self.max_cmd = m

    def on_actuator(self, measured: np.ndarray, _t: float) -> None:
        """The actuator's measured torque after this tick; the person feels the tick's spring
        torque (its average over the tick)."""
        # A frame reports the torque measured at its last tick, as the device samples it
        # before that tick's command acts: what the tick before measured after itself.
        self.last_exo[:] = self.exo_after
        self.exo_after[:] = measured
        self.felt += self.actuator.tick_spring_torque
        self.n_felt += 1

    def advance(self, t: float) -> None:
        """The clock moved to ``t``: close the frame whose ticks are over, make the next one."""
        nxt = self.k + 1
        if t < T0 + nxt * FRAME_DT - 0.5 * TICK:
            return
        self.finish_frame()
        if nxt < self.n:
            self.make_frame(nxt)

    # ------------------------------------------------------------------ frames
    def finish_frame(self) -> None:
        """What the person sensed over the ticks of the frame made last."""
        k = self.k
        if k < 0 or k == self.finished or self.n_felt == 0:
            return
        self.finished = k
        self.cmd_out[k] = self.last_cmd
        self.exo_out[k] = self.last_exo
        felt = self.felt / self.n_felt
        self.felt[:] = 0.0
        self.n_felt = 0
        slot = k % self.delay_frames
        for j in range(2):
            # what the person will sense: biological torque vs total − exo torque, signed so
            # that > 0 means "more than needed" whatever the torque's direction
            err = self.tq_true[k, j] - (self.tq_free[k, j] - felt[j])
            self.sensed_error[slot, j] = err
            self.sensed_active[slot, j] = self.tq_free[k, j] - self.tq_passive[k, j]
            self.sensed_bin[slot, j] = self.bins[k, j]
            self.mismatch[k, j] = abs(err)

    def make_frame(self, k: int) -> None:
        """Frame ``k``: the person's response, true torques, raw EMG and angles, fed."""
        loop, n_ch = self.loop, len(self.loop.channels)
        if k % self.block == 0:
            self.carrier = wk.carrier(self.block * TICKS, n_ch, self.rng)
            self.sensor = wk.SENSOR_NOISE * self.rng.standard_normal((self.block * TICKS, n_ch))
            self.progress(k / self.n)
        q = self.q_all[k]
        d = self.template_drive[k]
        # learning: the torque error sensed response_delay ago corrects the drive scale at the
        # gait phase where it happened (and its neighbours), for the next strides
        slot = k % self.delay_frames
        s = self.s
        for j in range(2):
            active = self.sensed_active[slot, j]
            if abs(active) > _MIN_ACTIVE:
                b = self.sensed_bin[slot, j]
                # a damped Newton step on bio(s) ≈ passive + s · active
                step = -loop.adaptation_rate * self.sensed_error[slot, j] / active
                for off, wt in _SPREAD:
                    bb = (b + off) % PHASE_BINS
                    self.drive_scale[j, bb] = min(
                        1.0, max(0.0, self.drive_scale[j, bb] + wt * step)
                    )
            s[j] = self.drive_scale[j, self.bins[k, j]]
        actual = loop._scaled(d, s)
        tf = loop._free.step(d, q, FRAME_DT)  # the same person, unassisted: the gait's total
        tz = loop._passive.step(self.no_drive, q, FRAME_DT)  # and with no drive: the passive part
        tq = loop._true.step(actual, q, FRAME_DT)
        self.forces_true[k] = loop._true.last().forces
        for j in range(2):
            self.tq_true[k, j] = tq[loop._dof[j]]
            self.tq_free[k, j] = tf[loop._dof[j]]
            self.tq_passive[k, j] = tz[loop._dof[j]]
        self.scale[k] = s
        self.out_drive[k] = actual
        # sensors: raw EMG over the frame (1 kHz), sent as one block with the frame's angles
        r0 = (k % self.block) * TICKS
        d_fine = self.prev_drive + (actual - self.prev_drive) * self.ramp
        raw = d_fine * self.carrier[r0 : r0 + TICKS] + self.sensor[r0 : r0 + TICKS]
        self.prev_drive = actual
        t_k = T0 + k * FRAME_DT
        ready = np.full(TICKS, t_k - 0.5 * TICK)  # a frame is available at its first tick
        self.emg.feed(raw, t_k + self.tick_offsets, ready)
        self.angles.feed(q[None, :], np.array([t_k]), ready[:1])
        self.k = k

    def result(self, tap: _Tap, report: LoopReport) -> LoopResult:
        """The session's frames."""
        loop = self.loop
        est = tap.torques[:, loop._est_dof]
        oracle = tap.oracle_torques[:, [loop._oracle.dof_names.index(d) for d in DOFS]]
        return LoopResult(
            time=self.time,
            angles=self.data.angles,
            drive=Signals(loop.channels, self.out_drive, "virtual drive"),
            excitations=Signals(loop.channels, tap.excitations / loop._nmbc_mvc(), "virtual EMG"),
            torque_true=self.tq_true,
            torque_unassisted=self.tq_free,
            torque_estimate=est,
            torque_oracle=oracle,
            command=self.cmd_out,
            torque_exo=self.exo_out,
            max_abs_command=self.max_cmd,
            drive_scale=self.scale,
            response_mismatch=self.mismatch,
            forces=Signals(loop._nmbc.model.muscle_names, tap.forces, "nmbc"),
            forces_true=Signals(loop._true.model.muscle_names, self.forces_true, "virtual truth"),
            report=report,
        )
