"""Fault detection on every input sample and every estimate (:class:`SafetyMonitor`).

The monitor checks non-finite values, a stream that goes silent (watchdog, default 50 ms),
dropped samples (gaps in the time stamps), time stamps that do not increase, joint angles out of
range, saturated or disconnected (flat-line) EMG, a stream's rate against the one it declares,
a jump in the estimated torque and a model that fails. The first fault latches the monitor; it
stays tripped until :meth:`SafetyMonitor.reset`, which is refused while a fault condition is
still present. Every fault is recorded as a :class:`~nmbc.runtime.faults.Fault` with the time it
was detected, its cause, the stream and channel, and the offending sample's time stamp.

The settings are :class:`~nmbc.runtime.safety_config.SafetyConfig`; the command's last guard
is :class:`~nmbc.runtime.guard.CommandGuard`. Both are re-exported here, where they were.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nmbc.runtime import _kernels as K  # noqa: N812
from nmbc.runtime._kernels import RowCheck, StreamKind
from nmbc.runtime.faults import CONDITIONS, Fault, FaultCause
from nmbc.runtime.guard import CommandGuard
from nmbc.runtime.safety_config import (
    ACTUATOR_LIMIT_NM,
    DEFAULT_ANGLE_RANGES_DEG,
    MAX_RATE_LIMIT_NM_S,
    SafetyConfig,
    SafetySource,
    effective_safety_config,
    load_safety_config,
)

__all__ = [
    "ACTUATOR_LIMIT_NM",
    "DEFAULT_ANGLE_RANGES_DEG",
    "MAX_RATE_LIMIT_NM_S",
    "CommandGuard",
    "Fault",
    "FaultCause",
    "SafetyConfig",
    "SafetyMonitor",
    "SafetySource",
    "effective_safety_config",
    "load_safety_config",
]

log = logging.getLogger(__name__)

# An int, not the enum member: ``array & IntEnum`` costs numpy several µs (a 1 kHz path).
_NONFINITE = int(RowCheck.NONFINITE)


@dataclass
class _StreamState:
    name: str
    kind: str  # "emg", "angles" or "other"
    channel_names: tuple[str, ...]
    period: float  # 0 for irregular streams
    last_receive: float = math.nan  # local clock when the last sample arrived
    n_samples: int = 0
    n_dropped: int = 0
    # Kernel records and work buffers (see nmbc.runtime._kernels._check_chunk).
    settings: np.ndarray = field(default_factory=lambda: np.zeros(1, K.CHECK_SETTINGS))
    state: np.ndarray = field(default_factory=lambda: _check_state())
    channels: np.ndarray = field(default_factory=lambda: np.zeros(0, K.CHANNEL))
    flags: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, K.ROW_CHECK))
    status: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int64))
    n_active: int = 0  # channel conditions present now (angle range, saturation, flat)
    rate_start: float = math.nan  # arrival time the current rate window started
    rate_count: int = 0  # samples that arrived in it (after the one that started it)

    @property
    def last_time(self) -> float:
        return float(self.state["last_time"][0])

    def buffers(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.flags.shape[0] < n:
            size = max(n, 64)
            self.flags = np.zeros(size, dtype=np.int64)
            self.rows = np.zeros(size, dtype=K.ROW_CHECK)
            self.status = np.zeros((size, len(self.channel_names)), dtype=np.int64)
        return self.flags[:n], self.rows[:n], self.status[:n]


def _check_state() -> np.ndarray:
    """A stream's check state before its first sample (no time stamp yet)."""
    state = np.zeros(1, K.CHECK_STATE)
    state["last_time"] = np.nan
    return state


class SafetyMonitor:
    """Checks inputs and estimates; latches on the first fault until :meth:`reset`.

    Parameters
    ----------
    config
        Thresholds.
    on_fault
        Called with each new :class:`Fault` (the loop uses it to trip the assistance and to
        record the fault).
    """

    def __init__(
        self, config: SafetyConfig | None = None, on_fault: Callable[[Fault], None] | None = None
    ) -> None:
        self.config = config or SafetyConfig()
        self.on_fault = on_fault
        self.faults: list[Fault] = []
        self.counts: dict[str, int] = {}
        self._streams: dict[str, _StreamState] = {}
        self._active: dict[tuple[FaultCause, str, str | None], Fault] = {}
        self._seen: set[tuple[FaultCause, str, str | None]] = set()
        self._tripped = False
        self._last_estimate: list[float] | None = None
        self._exc_sat_start: np.ndarray | None = None
        self._exc_status = np.zeros((0, 0), dtype=np.int64)
        self._exc_names: tuple[str, ...] = ()
        self._warm_args: list[tuple[Any, ...]] = []
        self._warm_exc_args: list[tuple[Any, ...]] = []

    # ------------------------------------------------------------------ state
    @property
    def tripped(self) -> bool:
        """Whether the command is latched to zero."""
        return self._tripped

    def active_conditions(self) -> list[Fault]:
        """Fault conditions still present (a reset is refused while there are any)."""
        return list(self._active.values())

    def add_stream(
        self, name: str, channel_names: Sequence[str], nominal_rate: float, kind: str = "other"
    ) -> None:
        """Declare an input stream to check (``kind``: ``"emg"``, ``"angles"`` or ``"other"``)."""
        if kind not in ("emg", "angles", "other"):
            raise ValueError(f"kind must be emg, angles or other, got {kind!r}")
        names = tuple(channel_names)
        k = len(names)
        st = _StreamState(
            name=name,
            kind=kind,
            channel_names=names,
            period=1.0 / nominal_rate if nominal_rate and nominal_rate > 0 else 0.0,
            channels=np.zeros(k, K.CHANNEL),
        )
        cfg = self.config
        kernel_kind = {"emg": StreamKind.EMG, "angles": StreamKind.ANGLES}.get(
            kind, StreamKind.OTHER
        )
        settings = st.settings[0]  # a view of the record
        settings["kind"] = kernel_kind
        settings["period"] = st.period
        settings["gap_limit"] = cfg.max_dropped_samples + cfg.gap_tolerance
        settings["full_scale"] = cfg.emg_full_scale or 0.0
        settings["saturation_s"] = cfg.saturation_s
        settings["flat_s"] = cfg.flat_s
        settings["flat_tolerance"] = cfg.flat_tolerance
        ch = st.channels
        ch["low"], ch["high"], ch["sat_start"] = -np.inf, np.inf, np.nan
        if kind == "angles":
            ranges = [self.config.angle_range(c) for c in names]
            ch["low"] = [r[0] for r in ranges]
            ch["high"] = [r[1] for r in ranges]
        st.buffers(64)
        self._streams[name] = st
        # Scratch arguments for warm_up(): the same kernels on copies, results discarded.
        self._warm_args.append(
            (
                np.zeros((1, k)),
                np.zeros(1),
                st.settings.copy(),
                st.state.copy(),
                st.channels.copy(),
                np.zeros(1, dtype=np.int64),
                np.zeros(1, K.ROW_CHECK),
                np.zeros((1, k), dtype=np.int64),
            )
        )
        if kind == "emg":
            self._warm_exc_args.append(
                (
                    np.zeros((1, k)),
                    np.zeros(1),
                    cfg.max_excitation,
                    cfg.saturation_s,
                    np.full(k, np.nan),
                    np.zeros((1, k), dtype=np.int64),
                )
            )

    def warm_up(self) -> None:
        """Run the check kernels on scratch copies (touches their code; no state changes).

        See ``RealtimeLoop.warm_up``.
        """
        for args in self._warm_args:
            K._check_chunk(*args)
        for args in self._warm_exc_args:
            K._check_excitations(*args)

    def stream_counts(self) -> dict[str, dict[str, int]]:
        """Samples received and samples judged missing, per stream."""
        return {
            n: {"samples": s.n_samples, "dropped": s.n_dropped} for n, s in self._streams.items()
        }

    # ----------------------------------------------------------------- faults
    def trip(
        self,
        now: float,
        cause: FaultCause,
        stream: str,
        detail: str,
        channel: str | None = None,
        sample_time: float | None = None,
    ) -> None:
        """Latch and record a fault (recorded once per cause/stream/channel until reset)."""
        key = (cause, stream, channel)
        self.counts[str(cause)] = self.counts.get(str(cause), 0) + 1
        fault = Fault(now, cause, stream, detail, channel, sample_time)
        if cause in CONDITIONS:
            self._active.setdefault(key, fault)
        self._tripped = True
        if key in self._seen:
            return
        self._seen.add(key)
        self.faults.append(fault)
        log.warning("safety trip at %.6f s: %s (%s)", now, cause, detail)
        if self.on_fault is not None:
            self.on_fault(fault)

    def _clear(self, cause: FaultCause, stream: str, channel: str | None = None) -> None:
        self._active.pop((cause, stream, channel), None)

    def reset(self, now: float) -> tuple[bool, str]:
        """Clear the latch if no fault condition is present; returns (done, reason)."""
        self.watchdog(now)
        if self._active:
            reasons = "; ".join(f"{f.cause} on {f.stream}" for f in self._active.values())
            return False, f"fault still present: {reasons}"
        self._tripped = False
        self._seen.clear()
        self._last_estimate = None
        log.info("safety reset at %.6f s", now)
        return True, "reset"

    # ----------------------------------------------------------------- checks
    def check_samples(
        self, name: str, values: np.ndarray, timestamps: np.ndarray, now: float
    ) -> np.ndarray:
        """Check a chunk of an input stream; returns a mask of rows fit to use (all finite).

        Parameters
        ----------
        name
            A stream declared with :meth:`add_stream`.
        values
            ``(n, n_channels)`` in SI units.
        timestamps
            ``(n,)`` s.
        now
            Local clock time of arrival.
        """
        st = self._streams[name]
        n = values.shape[0]
        if n == 0:
            return np.ones(0, dtype=bool)
        if st.period > 0.0:
            self._check_rate(st, n, now)
        st.last_receive = now
        st.n_samples += n
        if self._active:
            self._clear(FaultCause.SILENT, name)
        flags, rows, status = st.buffers(n)
        n_flagged = K._check_chunk(
            np.ascontiguousarray(values, dtype=np.float64),
            np.ascontiguousarray(timestamps, dtype=np.float64),
            st.settings,
            st.state,
            st.channels,
            flags,
            rows,
            status,
        )
        if n_flagged or st.n_active or self._active:
            self._report(st, values, timestamps, flags, rows, status, now)
        return (flags & _NONFINITE) == 0

    def _check_rate(self, st: _StreamState, n: int, now: float) -> None:
        """Samples by arrival over ``rate_window_s`` against the declared rate.

        A window that holds a silence longer than the watchdog starts again (the silence is
        a fault of its own); the chunk that starts a window is not counted in it.
        """
        cfg = self.config
        start = st.rate_start
        if start != start or now - st.last_receive > cfg.watchdog_s:
            st.rate_start, st.rate_count = now, 0
            return
        st.rate_count += n
        span = now - start
        if span < cfg.rate_window_s:
            return
        declared = 1.0 / st.period
        measured = st.rate_count / span
        st.rate_start, st.rate_count = now, 0
        if abs(measured / declared - 1.0) > cfg.rate_tolerance:
            if (FaultCause.RATE_MISMATCH, st.name, None) not in self._active:
                self.trip(
                    now,
                    FaultCause.RATE_MISMATCH,
                    st.name,
                    f"the stream declares {declared:g} Hz but delivers {measured:.0f} samples "
                    f"per second (over {span:.1f} s): filters and checks designed for the "
                    "declared rate are wrong; fix the stream's nominal rate",
                )
        elif self._active:
            self._clear(FaultCause.RATE_MISMATCH, st.name)

    def _report(
        self,
        st: _StreamState,
        values: np.ndarray,
        timestamps: np.ndarray,
        flags: np.ndarray,
        rows: np.ndarray,
        status: np.ndarray,
        now: float,
    ) -> None:
        """Turn flagged rows into faults, in order, and clear conditions that ended."""
        cfg = self.config
        name = st.name
        prev_t = math.nan
        for i in range(flags.shape[0]):
            f = int(flags[i])
            t = float(timestamps[i])
            if f & RowCheck.TIMESTAMPS:
                self.trip(
                    now,
                    FaultCause.TIMESTAMPS,
                    name,
                    f"time stamp {t:.6f} s does not follow the previous one"
                    + (f" ({prev_t:.6f} s)" if prev_t == prev_t else ""),
                    sample_time=t,
                )
            if f & RowCheck.DROPPED:
                n_missing = int(rows["missing"][i])
                st.n_dropped += n_missing
                self.trip(
                    now,
                    FaultCause.DROPPED,
                    name,
                    f"gap before the sample at {t:.6f} s: about {n_missing} missing at "
                    f"{1 / st.period:g} Hz",
                    sample_time=t,
                )
            prev_t = t
            if f & RowCheck.NONFINITE:
                c = int(rows["bad"][i])
                self.trip(
                    now,
                    FaultCause.NONFINITE,
                    name,
                    f"non-finite value {float(values[i, c])!r} in channel {st.channel_names[c]}",
                    sample_time=t,
                )
                continue
            self._clear(FaultCause.NONFINITE, name)
            if f & (RowCheck.ANGLE | RowCheck.SATURATED | RowCheck.FLAT):
                for c in np.flatnonzero(status[i]):
                    ch = st.channel_names[c]
                    v = float(values[i, c])
                    bits = int(status[i, c])
                    if (
                        bits & RowCheck.ANGLE
                        and (FaultCause.ANGLE_RANGE, name, ch) not in self._active
                    ):
                        self.trip(
                            now,
                            FaultCause.ANGLE_RANGE,
                            name,
                            f"{ch} = {math.degrees(v):.1f}° outside "
                            f"[{math.degrees(st.channels['low'][c]):.0f}°, "
                            f"{math.degrees(st.channels['high'][c]):.0f}°]",
                            channel=ch,
                            sample_time=t,
                        )
                    if (
                        bits & RowCheck.SATURATED
                        and (FaultCause.EMG_SATURATED, name, ch) not in self._active
                    ):
                        self.trip(
                            now,
                            FaultCause.EMG_SATURATED,
                            name,
                            f"{ch} at full scale ({v:.6g}) for {cfg.saturation_s * 1e3:.0f} ms",
                            channel=ch,
                            sample_time=t,
                        )
                    if (
                        bits & RowCheck.FLAT
                        and (FaultCause.EMG_DISCONNECTED, name, ch) not in self._active
                    ):
                        self.trip(
                            now,
                            FaultCause.EMG_DISCONNECTED,
                            name,
                            f"{ch} flat at {v:.6g} for "
                            f"{(t - st.channels['run_start'][c]) * 1e3:.0f} ms "
                            "(electrode off or cable disconnected?)",
                            channel=ch,
                            sample_time=t,
                        )
        # Channel conditions after the chunk: the last finite row tells which are present.
        finite = np.flatnonzero((flags & _NONFINITE) == 0)
        if finite.size == 0:
            return
        last = status[finite[-1]]
        st.n_active = int(np.count_nonzero(last))
        if self._active:
            for c, ch in enumerate(st.channel_names):
                bits = int(last[c])
                if not bits & RowCheck.ANGLE:
                    self._clear(FaultCause.ANGLE_RANGE, name, ch)
                if not bits & RowCheck.SATURATED:
                    self._clear(FaultCause.EMG_SATURATED, name, ch)
                if not bits & RowCheck.FLAT:
                    self._clear(FaultCause.EMG_DISCONNECTED, name, ch)

    def check_excitations(
        self, names: Sequence[str], values: np.ndarray, timestamps: np.ndarray, now: float
    ) -> None:
        """Excitations (EMG stage output) above ``max_excitation`` for ``saturation_s`` trip."""
        cfg = self.config
        n = values.shape[0]
        if n == 0:
            return
        k = values.shape[1]
        if self._exc_sat_start is None or self._exc_sat_start.shape[0] != k:
            self._exc_names = tuple(names)
            self._exc_sat_start = np.full(k, np.nan)
        if self._exc_status.shape[0] < n or self._exc_status.shape[1] != k:
            self._exc_status = np.zeros((max(n, 64), k), dtype=np.int64)
        status = self._exc_status[:n]
        n_flagged = K._check_excitations(
            np.ascontiguousarray(values, dtype=np.float64),
            np.ascontiguousarray(timestamps, dtype=np.float64),
            cfg.max_excitation,
            cfg.saturation_s,
            self._exc_sat_start,
            status,
        )
        if n_flagged:
            for i in range(n):
                for c in np.flatnonzero(status[i]):
                    ch = self._exc_names[c]
                    if (FaultCause.EMG_SATURATED, "excitations", ch) not in self._active:
                        self.trip(
                            now,
                            FaultCause.EMG_SATURATED,
                            "excitations",
                            f"excitation of {ch} = {float(values[i, c]):.3g} above "
                            f"{cfg.max_excitation:g} for {cfg.saturation_s * 1e3:.0f} ms",
                            channel=ch,
                            sample_time=float(timestamps[i]),
                        )
        if self._active:
            last = status[n - 1]
            for c in np.flatnonzero(last == 0):
                self._clear(FaultCause.EMG_SATURATED, "excitations", self._exc_names[c])

    def forget_estimate(self) -> None:
        """Start the estimate-jump check afresh (after a deliberate change of the model's
        parameters, e.g. an online-calibration swap: the next estimate is not compared)."""
        self._last_estimate = None

    def check_estimate(
        self, dof_names: Sequence[str], torques: np.ndarray, sample_time: float, now: float
    ) -> bool:
        """Check one estimate (N·m per DOF); returns whether it is fit to use."""
        # Plain floats: for a few DOFs, numpy's calls cost more than the checks.
        vals = [float(x) for x in torques]
        for c, x in enumerate(vals):
            if x != x or x == math.inf or x == -math.inf:
                self.trip(
                    now,
                    FaultCause.ESTIMATE_NONFINITE,
                    "model",
                    f"estimated torque of {dof_names[c]} is {torques[c]!r}",
                    channel=None,
                    sample_time=sample_time,
                )
                self._last_estimate = None
                return False
        if self._active:
            self._clear(FaultCause.ESTIMATE_NONFINITE, "model")
        ok = True
        last = self._last_estimate
        if last is not None:
            c, big = 0, -1.0
            for i, x in enumerate(vals):
                d = abs(x - last[i])
                if d > big:  # the first largest, as numpy's argmax
                    c, big = i, d
            if big > self.config.estimate_jump_nm:
                self.trip(
                    now,
                    FaultCause.ESTIMATE_JUMP,
                    "model",
                    f"{dof_names[c]} jumped by {big:.1f} N·m between estimates "
                    f"({last[c]:.1f} → {vals[c]:.1f}; "
                    f"limit {self.config.estimate_jump_nm:g})",
                    channel=dof_names[c],
                    sample_time=sample_time,
                )
                ok = False
        self._last_estimate = vals
        return ok

    def watchdog(self, now: float) -> None:
        """Trip for every stream silent longer than ``watchdog_s`` (by local arrival time)."""
        limit = self.config.watchdog_s
        for st in self._streams.values():
            last = st.last_receive
            if (
                last == last
                and now - last > limit
                and (FaultCause.SILENT, st.name, None) not in self._active
            ):
                self.trip(
                    now,
                    FaultCause.SILENT,
                    st.name,
                    f"no sample for {(now - last) * 1e3:.0f} ms (watchdog {limit * 1e3:.0f} ms)",
                    sample_time=st.last_time,
                )

    def restart(self, now: float, forget_time_stamps: bool) -> None:
        """Restart the watchdog from ``now``; optionally forget the streams' last time stamps.

        Used when a run starts: samples may have been dropped on purpose (the gap they leave
        is not a loss), and the watchdog counts from the start of the run.
        """
        for st in self._streams.values():
            if forget_time_stamps:
                st.state["last_time"] = np.nan
            if st.last_receive == st.last_receive:
                st.last_receive = now
            st.rate_start, st.rate_count = math.nan, 0  # dropped samples are not a rate

    def arm(self, now: float) -> None:
        """Start the watchdog for streams that have not sent anything yet (from ``now``)."""
        for st in self._streams.values():
            if st.last_receive != st.last_receive:
                st.last_receive = now
