"""Replay a recorded trial as LSL streams in real time: the test bench of ``nmbc run``.

:class:`TrialReplayer` publishes a trial's EMG (type ``EMG``) and joint angles (type ``MoCap``)
on two outlets, and its inverse-dynamics torques (``id.sto``, type ``Torque``; labels as in the
file, e.g. ``ankle_angle_r_moment``, N·m, and ``pelvis_tx_force``, N) on a third when the trial
has them, with the channel labels, units and rate in the stream description, and pushes
frame ``i`` at ``start + (t_i − t_0) / speed`` with exactly that time stamp, so the time stamps are
the trial's own times shifted (and scaled by ``1 / speed``) even when the machine is busy. The
EMG outlet says in ``desc/nmbc/processing`` whether it carries envelopes (``emgFilt.sto``) or raw
EMG, so ``nmbc run`` can skip the filters for envelopes.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nmbc.errors import ConfigError
from nmbc.io.sto import is_translational_label
from nmbc.io.trial import Trial

__all__ = ["ReplayReport", "TrialReplayer"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayReport:
    """What a replay sent.

    Attributes
    ----------
    frames
        Frames pushed on each outlet.
    duration_s
        Wall time from the first to the last push, s.
    late_max_s
        Largest delay of a push after its scheduled time, s.
    start_time
        LSL time stamp given to the trial's first frame, s.
    """

    frames: int
    duration_s: float
    late_max_s: float
    start_time: float

    def to_dict(self) -> dict[str, float | int]:
        """JSON-ready form."""
        return {
            "frames": self.frames,
            "duration_s": self.duration_s,
            "late_max_ms": self.late_max_s * 1e3,
            "start_time": self.start_time,
        }


class TrialReplayer:
    """Stream a trial's EMG and joint angles on two LSL outlets.

    Parameters
    ----------
    trial
        Loaded with :func:`nmbc.io.trial.load_trial` (angles in rad).
    emg_name, angle_name
        Stream names; ``<trial>_emg`` and ``<trial>_angles`` by default.
    torque_name
        Name of the inverse-dynamics stream (``<trial>_torques`` by default); published only
        when the trial has torques and ``torques`` is true.
    torques
        Publish the inverse-dynamics torques (online calibration's third stream).
    speed
        Playback speed (2.0 plays twice as fast; time stamps follow the playback).
    angle_units
        ``"rad"`` or ``"deg"``: what the angle stream carries (declared per channel).
    coordinates
        Angle channels to publish (default: all of the trial's).
    emg_processing
        ``"envelope"`` or ``"raw"``, declared on the EMG stream; by default ``"envelope"`` when
        the EMG file is an ``emgFilt`` file, else ``"raw"``.
    loop
        Start again at the end (time stamps keep increasing).
    source_id
        Prefix of the outlets' source ids (unique per replay by default).
    """

    def __init__(
        self,
        trial: Trial,
        *,
        emg_name: str | None = None,
        angle_name: str | None = None,
        speed: float = 1.0,
        angle_units: str = "rad",
        coordinates: Sequence[str] | None = None,
        emg_processing: str | None = None,
        loop: bool = False,
        source_id: str | None = None,
        torque_name: str | None = None,
        torques: bool = True,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ConfigError(f"speed must be a positive number, got {speed}")
        if angle_units not in ("rad", "deg"):
            raise ConfigError(f"angle_units must be 'rad' or 'deg', got {angle_units!r}")
        if emg_processing not in (None, "envelope", "raw"):
            raise ConfigError(f"emg_processing must be 'envelope' or 'raw', got {emg_processing!r}")
        self.trial = trial
        self.speed = float(speed)
        self.angle_units = angle_units
        self.loop = loop
        self.emg_name = emg_name or f"{trial.name}_emg"
        self.angle_name = angle_name or f"{trial.name}_angles"
        self.coordinates = tuple(coordinates) if coordinates else trial.angles.names
        self._angles = trial.angles.select(self.coordinates)
        self._emg = trial.emg.values
        self.torque_name = torque_name or f"{trial.name}_torques"
        tq = trial.torques if torques else None
        #: Labels of the torque stream (``None``: no torque outlet).
        self.torque_labels: tuple[str, ...] | None = None
        self._torques = None
        if tq is not None:
            self.torque_labels = tuple(
                f"{n}_force" if is_translational_label(n) else f"{n}_moment" for n in tq.names
            )
            self._torques = np.ascontiguousarray(tq.values, dtype=np.float64)
        self._torque_outlet = None
        if emg_processing is None:
            src = Path(trial.sources.get("emg", trial.emg.source or "")).name.lower()
            emg_processing = "envelope" if src.startswith("emgfilt") else "raw"
        self.emg_processing = emg_processing
        self._rel = (trial.time - trial.time[0]) / self.speed
        self.rate = trial.rate * self.speed
        self._source_id = source_id or f"nmbc-replay-{trial.name}-{id(self):x}"
        self._outlets: tuple | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.report: ReplayReport | None = None

    @property
    def duration(self) -> float:
        """Length of one pass in wall time, s."""
        return float(self._rel[-1])

    def open(self) -> None:
        """Create the outlets (the streams become visible)."""
        from nmbc.runtime.lsl import make_stream_info, pylsl

        lsl = pylsl()
        emg_unit = "normalized" if self.emg_processing == "envelope" else "V"
        emg_info = make_stream_info(
            self.emg_name,
            "EMG",
            self.trial.emg.names,
            nominal_rate=self.rate,
            unit=emg_unit,
            channel_type="EMG",
            source_id=self._source_id + "-emg",
            extra={
                "processing": self.emg_processing,
                "trial": self.trial.name,
                "speed": f"{self.speed:g}",
            },
        )
        angle_unit = "degrees" if self.angle_units == "deg" else "rad"
        units = ["m" if is_translational_label(c) else angle_unit for c in self.coordinates]
        ang_info = make_stream_info(
            self.angle_name,
            "MoCap",
            self.coordinates,
            nominal_rate=self.rate,
            unit=units,
            channel_type="JointAngle",
            source_id=self._source_id + "-angles",
            extra={"trial": self.trial.name, "speed": f"{self.speed:g}"},
        )
        self._outlets = (lsl.StreamOutlet(emg_info, 0, 10), lsl.StreamOutlet(ang_info, 0, 10))
        if self.torque_labels is not None:
            tq_units = ["N" if lab.endswith("_force") else "N.m" for lab in self.torque_labels]
            tq_info = make_stream_info(
                self.torque_name,
                "Torque",
                self.torque_labels,
                nominal_rate=self.rate,
                unit=tq_units,
                channel_type="InverseDynamics",
                source_id=self._source_id + "-torques",
                extra={"trial": self.trial.name, "speed": f"{self.speed:g}"},
            )
            self._torque_outlet = lsl.StreamOutlet(tq_info, 0, 10)
        self._angle_factor = np.array(
            [180.0 / math.pi if (self.angle_units == "deg" and u != "m") else 1.0 for u in units]
        )

    def run(self, duration: float | None = None, lead: float = 0.05) -> ReplayReport:
        """Push frames in real time until the end (or ``duration`` s, or :meth:`stop`).

        Parameters
        ----------
        duration
            Stop after this much wall time, s (with ``loop`` the replay is endless otherwise).
        lead
            Delay before the first frame, s (lets inlets connect).
        """
        from nmbc.runtime.lsl import pylsl

        lsl = pylsl()
        if self._outlets is None:
            self.open()
        assert self._outlets is not None
        emg_out, ang_out = self._outlets
        start = lsl.local_clock() + lead
        t_start = start
        period = 1.0 / self.rate
        one_pass = self.duration + period
        n = self._rel.shape[0]
        frames = 0
        late_max = 0.0
        offset = 0.0
        end = math.inf if duration is None else start + duration
        ang = np.empty(len(self.coordinates))
        i = 0
        while not self._stop.is_set():
            if i == n:
                if not self.loop:
                    break
                i = 0
                offset += one_pass
            ts = start + offset + self._rel[i]
            if ts >= end:
                break
            wait = ts - lsl.local_clock()
            if wait > 0 and self._stop.wait(wait):  # returns early on stop()
                break
            late_max = max(late_max, lsl.local_clock() - ts)
            emg_out.push_sample(self._emg[i], ts)
            np.multiply(self._angles[i], self._angle_factor, out=ang)
            ang_out.push_sample(ang, ts)
            if self._torque_outlet is not None:
                self._torque_outlet.push_sample(self._torques[i], ts)
            frames += 1
            i += 1
        self.report = ReplayReport(frames, lsl.local_clock() - t_start, late_max, start)
        return self.report

    def start(self, duration: float | None = None, lead: float = 0.05) -> threading.Thread:
        """:meth:`open`, then :meth:`run` in a background thread (tests, benchmarks)."""
        if self._outlets is None:
            self.open()
        self._thread = threading.Thread(
            target=self.run, args=(duration, lead), name="nmbc-replay", daemon=True
        )
        self._thread.start()
        return self._thread

    def stop(self) -> None:
        """Stop a running replay."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def close(self) -> None:
        """Stop and withdraw the outlets."""
        self.stop()
        self._outlets = None
        self._torque_outlet = None

    def __enter__(self) -> TrialReplayer:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
