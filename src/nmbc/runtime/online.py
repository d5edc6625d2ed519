"""Online calibration in the running loop (``nmbc run --calibrate-online``, issue 21).

:class:`nmbc.calibration.online.OnlineCalibrator` does the work (gait cycles, the calibration on
Dask, validation on held-out cycles) away from the loop, in a process of its own
(:class:`nmbc.calibration.online_process.OnlineCalibratorProcess`), so that neither its
bookkeeping nor its Dask client takes the loop's GIL. This module is what the loop runs:

- :class:`OnlineModel`, the :class:`~nmbc.runtime.protocols.TorqueModel`: the transparent-mode
  stepper of the calibrator's starting subject. Before each frame it takes an accepted candidate
  and swaps it in at that frame boundary (:meth:`~nmbc.model.stepper.ModelStepper.
  swap_subject`: a copy into its buffers). The swap changes the estimate by design, and the
  muscle states restart there (the stepper's state-carry rule), so the estimate settles over
  about half a second (< 1 % of the peak after 0.5 s on walk36): for ``settle_s`` after a swap
  the safety monitor forgets the previous estimate at every frame (no jump comparison; the
  finiteness check stays), and while assisting a swap waits until every estimate is below half
  the jump limit (swing), where the rate limit bounds what the command can do. It keeps each
  frame and hands it to the calibrator, paired with the inverse-dynamics torque sample of the
  same time stamp, when that sample comes (in the torque input's callback, so that the pairing
  and the push are not part of the model's step); a frame waits up to ``pair_timeout`` s for its
  torque, then goes without.
- :class:`TransparentAssistance`: the assistance stage with its input held at zero until the
  calibrator allows assistance (a candidate accepted, and the operator's ``c`` + Enter, or the
  held-out R² over the threshold with ``--auto-assist``); then the inner stage's rate limit
  ramps the command up from zero. Its hard limit, rate limit and faults are the inner stage's.

The model runs in the loop's input thread (no compiled model path), so the swap never races a
compiled step.
"""

from __future__ import annotations

import collections
import logging
import math
from typing import Any

import numpy as np

from nmbc.runtime.stages import WrappedAssistance

__all__ = ["OnlineModel", "TransparentAssistance"]

log = logging.getLogger(__name__)


class OnlineModel:
    """The running model of an online calibration (module docstring).

    Parameters
    ----------
    stepper
        A :class:`~nmbc.model.stepper.ModelStepper` of the calibrator's ``start_subject_``,
        built with the calibrator's ``history_size``.
    calibrator
        The started :class:`~nmbc.calibration.online.OnlineCalibrator` (or an object with its
        ``push``, ``take_accepted`` and ``status``).
    jump_limit_nm
        The safety monitor's estimate-jump limit: while assisting, a swap waits for every
        estimate to be below half of it.
    pair_timeout
        Seconds a frame waits for its torque sample before it is handed on without one.
    frame_rate
        The joint-angle frame rate, Hz: a torque sample pairs with a frame within half a frame.
    settle_s
        Stream time after a swap without the estimate-jump comparison, s.
    """

    def __init__(
        self,
        stepper: Any,
        calibrator: Any,
        jump_limit_nm: float,
        pair_timeout: float = 0.2,
        frame_rate: float = 100.0,
        settle_s: float = 0.5,
    ) -> None:
        self.stepper = stepper
        self.calibrator = calibrator
        self.channel_names = tuple(stepper.channel_names)
        self.coordinate_names = tuple(stepper.coordinate_names)
        self.dof_names = tuple(stepper.dof_names)
        self.jump_limit_nm = float(jump_limit_nm)
        self.pair_timeout = float(pair_timeout)
        self._half_frame = 0.5 / float(frame_rate) if frame_rate > 0 else 0.005
        self.settle_s = float(settle_s)
        self._settle_until = -math.inf
        self._frame_count = 0
        self.may_assist = False
        self.swaps: list[dict[str, Any]] = []
        self.on_swap: Any = None  # set by the session: the safety monitor forgets its estimate
        self._plan: Any = None
        self._sample_time = math.nan
        self._last = np.zeros(len(self.dof_names))
        self._frames: collections.deque[tuple[float, np.ndarray, np.ndarray]] = collections.deque()
        self._torques: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=512)
        self._newest_torque = -math.inf

    def note_sample_time(self, t: float) -> None:
        """The time stamp of the frame the next :meth:`step` computes (set by the loop)."""
        self._sample_time = float(t)

    def on_torque_samples(self, values: np.ndarray, timestamps: np.ndarray, now: float) -> None:
        """The torque stream's new samples (an :class:`~nmbc.runtime.loop_config.AuxInput`)."""
        vals = np.array(values, dtype=float)  # a copy: the source may reuse its buffer
        ts = np.asarray(timestamps, dtype=float)
        if vals.shape[0] != ts.shape[0]:
            raise ValueError(f"{vals.shape[0]} torque samples with {ts.shape[0]} time stamps")
        if ts.size:
            self._torques.extend(zip(ts.tolist(), vals, strict=True))
            self._newest_torque = max(self._newest_torque, float(ts.max()))
        self._hand_on()

    def _torque_at(self, t: float) -> np.ndarray | None:
        # Newest first, and only back to half a frame before t: frames go on in time order,
        # close to the newest torque, so a frame looks at a few samples, not the whole buffer.
        best, gap = None, math.inf
        for ts, v in reversed(self._torques):
            if ts < t - self._half_frame:
                break
            d = abs(ts - t)
            if d <= gap:  # on a tie the older sample, as a forward scan would pick
                best, gap = v, d
        return best if gap <= self._half_frame else None

    def _hand_on(self) -> None:
        """Frames whose torque has come (or will not come) go to the calibrator, in order."""
        while self._frames:
            t, exc, ang = self._frames[0]
            newest = self._frames[-1][0]
            if self._newest_torque < t - 1e-9 and newest - t < self.pair_timeout:
                return
            self._frames.popleft()
            self.calibrator.push(t, exc, ang, self._torque_at(t))

    def warm(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> None:
        """The stepper's :meth:`~nmbc.model.stepper.ModelStepper.warm` (the loop's warm-up
        before a deadline: a frame computed and forgotten; nothing kept for the calibrator)."""
        self.stepper.warm(excitations, angles, dt)

    def step(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> np.ndarray:
        """Swap in an accepted candidate (at this frame boundary), step, keep the frame for the
        calibrator (handed on when its torque sample comes, or here once it is late)."""
        plan = self.calibrator.take_accepted()
        if plan is not None:
            self._plan = plan  # a newer candidate replaces one still waiting
        if self._plan is not None and (
            not self.may_assist or np.all(np.abs(self._last) < 0.5 * self.jump_limit_nm)
        ):
            self.stepper.swap_subject(self._plan)
            self._plan = None
            self._settle_until = self.stepper.time + self.settle_s
            self.swaps.append({"time": self.stepper.time, "sample_time": self._sample_time})
            log.info("online calibration: new parameters in at t = %.3f s", self._sample_time)
        if self.on_swap is not None and self.stepper.time < self._settle_until:
            self.on_swap()  # the estimate is settling after a swap: no jump comparison
        torques = self.stepper.step(excitations, angles, dt)
        self._last = torques  # (NaN fails the swap's "below half the jump limit" test)
        t = self._sample_time if math.isfinite(self._sample_time) else self.stepper.time
        frames = self._frames
        frames.append((t, np.array(excitations, dtype=float), np.array(angles, dtype=float)))
        # The frames go on when their torque comes (on_torque_samples, the torque input's
        # callback: not in the model's step); here only when it is late (a silent stream).
        if t - frames[0][0] >= self.pair_timeout:
            self._hand_on()
        # Once allowed, assistance stays allowed; until then ask every tenth frame (status()
        # takes the calibrator's lock and builds a record: too dear for every frame).
        self._frame_count += 1
        if not self.may_assist and self._frame_count % 10 == 1:
            self.may_assist = bool(self.calibrator.status().may_assist)
        return torques


class TransparentAssistance(WrappedAssistance):
    """The assistance stage held at zero until :attr:`OnlineModel.may_assist` (module
    docstring); everything else is the inner stage's."""

    def __init__(self, inner: Any, model: OnlineModel, calibrator: Any) -> None:
        super().__init__(inner)
        self.model = model
        self.calibrator = calibrator

    def step(self, biological: np.ndarray, age: float) -> np.ndarray:
        """Commands (N·m): the inner stage's on zero torque while transparent."""
        if not self.model.may_assist:
            biological = np.zeros_like(np.asarray(biological, dtype=float))
        return self.inner.step(biological, age)

    def confirm(self) -> None:
        """The operator allows assistance (takes effect once a candidate is accepted)."""
        self.calibrator.confirm()


def build_online_calibration(
    subject: Any,
    torque_source: Any,
    *,
    assist: tuple[str, ...] | None,
    calibration_window: float,
    calibration_budget: int,
    auto_assist: bool,
    jump_limit_nm: float,
    calibrator: Any = None,
    min_dt: float = 5e-4,
) -> tuple[OnlineModel, Any, Any]:
    """The running model, the started calibrator and the torque input of an online calibration.

    The calibrated DOFs are ``assist`` (default: the model's ankles); the calibration settings are
    those of ``nmbc calibrate`` (``nmbc`` preset) with ``calibration_budget`` evaluations.
    The calibrator is an :class:`~nmbc.calibration.online_process.OnlineCalibratorProcess`
    (the :class:`~nmbc.calibration.online.OnlineCalibrator` in a child process: the loop's
    process only copies rows into a shared-memory ring and takes accepted subjects);
    ``calibrator`` replaces it (tests); it is started here either way. Returns
    ``(model, calibrator, aux_input)``.
    """
    from nmbc.calibration.calibrator import CalibrationSettings
    from nmbc.calibration.online import OnlineSettings
    from nmbc.calibration.online_process import OnlineCalibratorProcess
    from nmbc.errors import ConfigError
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.stepper import ModelStepper
    from nmbc.runtime.loop_config import AuxInput

    base = EmgDrivenModel(subject)
    dofs = assist or tuple(d for d in base.dof_names if d.startswith("ankle_angle"))
    if not dofs:
        raise ConfigError(
            "--calibrate-online: no ankle among the model's DOFs; name them (--assist)"
        )
    if calibrator is None:
        settings = OnlineSettings(
            calibration=CalibrationSettings(dofs=list(dofs)),
            calibration_window=calibration_window,
            calibration_budget=calibration_budget,
            auto_assist=auto_assist,
        )
        # In a process of its own: the bookkeeping and the Dask client off the loop's GIL.
        calibrator = OnlineCalibratorProcess(
            subject, base.channel_names, tuple(base.coordinate_names),
            tuple(torque_source.channel_names), settings,
        )  # fmt: skip
    calibrator.start(background=True)
    start = EmgDrivenModel(calibrator.start_subject_, geometry=base.geometry)
    stepper = ModelStepper(start, min_dt=min_dt, history_size=calibrator.history_size(min_dt))
    stepper.try_step(np.zeros(len(stepper.channel_names)), np.zeros(len(stepper.coordinate_names)),
                     0.01)  # fmt: skip
    calibrator.prepare = lambda s: stepper.prepare_swap(EmgDrivenModel(s, geometry=base.geometry))
    rate = float(getattr(torque_source, "nominal_rate", 0.0)) or 100.0
    model = OnlineModel(stepper, calibrator, jump_limit_nm, frame_rate=rate)
    aux = AuxInput(torque_source, model.on_torque_samples, units="N·m")
    return model, calibrator, aux


def finish(calibrator: Any, model: Any, record: Any = None) -> dict[str, Any]:
    """Stop the calibrator; the report's ``online_calibration`` (status, candidates, swaps);
    with a recording folder also ``online_calibration.json`` and, if a candidate was accepted,
    ``calibrated_online.toml`` there (what ``nmbc recording export`` copies out)."""
    import json
    from pathlib import Path

    status = calibrator.status()
    calibrator.close()
    history = [c.summary() for c in getattr(calibrator, "history_", [])]
    out: dict[str, Any] = {
        "status": status.line(),
        "accepted": int(status.accepted),
        "rejected": int(status.rejected),
        "may_assist": bool(status.may_assist),
        "swaps": list(getattr(model, "swaps", [])),
        "candidates": history,
    }
    if record is not None:
        folder = Path(record)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "online_calibration.json").write_text(json.dumps(out, indent=2, default=str))
        if status.accepted:
            from nmbc.model.subject import save_subject

            save_subject(calibrator.subject_, folder / "calibrated_online.toml")
            out["subject"] = str(folder / "calibrated_online.toml")
    return out
