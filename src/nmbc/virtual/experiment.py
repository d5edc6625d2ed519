"""The virtual NMBC experiment: calibration data, the closed loop, and recordings.

What runs here, per virtual person:

1. **MVC**: three maximal contractions per channel through nmbc's EMG stage give the person's
   MVC peaks; they go into the subject file, where the model reads them.
2. **Calibration data**: level walking at 0.5 and 0.7 m/s without assistance; the raw 1 kHz EMG
   is processed causally (exactly as at run time) and sampled at the model rate; the measured
   ankle torque is the person's true torque plus noise and heel-strike artefacts
   (:func:`nmbc.virtual.walking.measured_torque`).
3. **Closed loop** (:class:`~nmbc.virtual.closed_loop.ClosedLoop`, re-exported here), for the
   paper's protocol, once non-assisted (support ratio 0: the exoskeleton tracks zero torque)
   and once assisted: the person's raw EMG and joint angles go through nmbc's real runtime
   (:class:`nmbc.runtime.Session` on a simulated clock: EMG stage, calibrated model, assistance,
   command guard and safety monitor, the simulated actuator every 1 kHz tick), and the person
   responds to the exoskeleton torque they feel (see :mod:`nmbc.virtual.closed_loop`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nmbc._toml import dumps_toml
from nmbc.emg.mvc import MvcNormaliser
from nmbc.emg.processor import EmgProcessor
from nmbc.emg.recording import EmgRecording
from nmbc.emg.settings import EmgSettings
from nmbc.io.sto import Table, write_table
from nmbc.io.trial import Trial
from nmbc.model.emgdriven import EmgDrivenModel
from nmbc.model.subject import Subject
from nmbc.virtual import walking as wk
from nmbc.virtual.closed_loop import ClosedLoop, LoopResult
from nmbc.virtual.person import VirtualPerson
from nmbc.virtual.protocol import Protocol

__all__ = [
    "ClosedLoop",
    "LoopResult",
    "calibration_trials",
    "fit_mvc",
    "with_mvc",
    "write_recording",
]

FRAME_DT = 1.0 / wk.MODEL_RATE
TICKS = round(wk.EMG_RATE / wk.MODEL_RATE)  # 1 kHz ticks per model frame
SIDES = wk.SIDES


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
    write_table(folder / "torque_biological.sto", Table(t, result.torque_estimate, ankle))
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
