"""Lab Streaming Layer inlets and outlets (pylsl; the ``stream`` extra).

Inputs
------
:func:`open_source` resolves a stream by name (and type: ``EMG`` for EMG, ``MoCap`` by default for
joint angles), reads its channel labels and units from the stream description
(``desc/channels/channel/{label,unit,type}``, the XDF/LSL convention), maps the labels to the names
the model uses (OpenSim path-style labels are shortened, then an optional user map renames), and
returns an :class:`LslSource` that yields the wanted channels in the wanted order, in SI units:
angle channels whose unit says degrees are converted to radians at this boundary.

Outputs
-------
:func:`open_sink` creates an outlet (``nmbc_torque_biological``, ``nmbc_command``,
``nmbc_actuator`` by default) whose description carries channel labels, units (``N.m``) and the
producing software, so LabRecorder and other tools show them properly.

Time stamps: inlets of streams from other hosts use LSL's clock synchronisation, so every time
stamp is on this machine's ``local_clock()``, the loop's clock (a stream from this host is on it
already and is left as it is).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from nmbc import __version__
from nmbc.errors import ConfigError, DataError, require
from nmbc.io.sto import canonical_label, is_translational_label

__all__ = [
    "ChannelInfo",
    "LslSink",
    "LslSource",
    "StreamDescription",
    "angle_scale",
    "describe_stream",
    "make_stream_info",
    "open_sink",
    "open_source",
    "pylsl",
    "resolve_stream",
]

log = logging.getLogger(__name__)

_CONFIGURED = False

DEGREE_UNITS = {"deg", "degree", "degrees", "°"}
RADIAN_UNITS = {"rad", "radian", "radians"}
LINEAR_UNITS = {"m", "meter", "meters", "metre", "metres"}


def pylsl():
    """Import pylsl (``stream`` extra), keeping liblsl's console log to errors only."""
    global _CONFIGURED
    mod = require("pylsl", "stream", "Lab Streaming Layer streams")
    if not _CONFIGURED:
        _CONFIGURED = True
        # Only effective before liblsl's first use; liblsl logs INFO lines to stderr by default.
        with contextlib.suppress(Exception):
            mod.set_config_content("[log]\nlevel = -2\n")
        logging.getLogger("pylsl").setLevel(logging.WARNING)
    return mod


@dataclass(frozen=True)
class ChannelInfo:
    """One channel of a stream description."""

    label: str
    unit: str = ""
    type: str = ""


@dataclass(frozen=True)
class StreamDescription:
    """What a stream says about itself."""

    name: str
    type: str
    source_id: str
    hostname: str
    nominal_rate: float
    channel_count: int
    channel_format: int
    channels: tuple[ChannelInfo, ...]
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def labels(self) -> tuple[str, ...]:
        """Channel labels (``ch1``, ``ch2``... when the stream gives none)."""
        return tuple(c.label for c in self.channels)


def describe_stream(info) -> StreamDescription:
    """Parse a full ``pylsl.StreamInfo`` (channels from ``desc/channels``, ``desc/nmbc`` extras)."""
    n = info.channel_count()
    chans: list[ChannelInfo] = []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty() and len(chans) < n:
        chans.append(
            ChannelInfo(
                ch.child_value("label").strip(),
                ch.child_value("unit").strip(),
                ch.child_value("type").strip(),
            )
        )
        ch = ch.next_sibling("channel")
    if len(chans) != n or any(not c.label for c in chans):
        if chans:
            log.warning(
                "stream %s describes %d of %d channels; unnamed ones are ch<N>",
                info.name(),
                len(chans),
                n,
            )
        chans = [
            chans[i] if i < len(chans) and chans[i].label else ChannelInfo(f"ch{i + 1}")
            for i in range(n)
        ]
    extra: dict[str, str] = {}
    node = info.desc().child("nmbc").first_child()
    while not node.empty():
        extra[node.name()] = node.child_value()
        node = node.next_sibling()
    return StreamDescription(
        name=info.name(),
        type=info.type(),
        source_id=info.source_id(),
        hostname=info.hostname(),
        nominal_rate=float(info.nominal_srate()),
        channel_count=n,
        channel_format=int(info.channel_format()),
        channels=tuple(chans),
        extra=extra,
    )


def resolve_stream(
    name: str, stream_type: str | None = None, *, source_id: str | None = None, timeout: float = 5.0
):
    """Find one LSL stream by name (and type, and source id); returns its ``StreamInfo``.

    Raises
    ------
    ConfigError
        If none or several match within ``timeout`` s; the message lists what is visible.
    """
    lsl = pylsl()
    found = lsl.resolve_byprop("name", name, 1, timeout)
    if stream_type:
        found = [s for s in found if s.type() == stream_type]
    if source_id:
        found = [s for s in found if s.source_id() == source_id]
    # Several outlets with one name is common in labs (two amplifiers); picking one silently could
    # feed the wrong person's EMG.
    unique = {(s.source_id(), s.hostname(), s.uid()): s for s in found}
    found = list(unique.values())
    what = f"LSL stream named '{name}'" + (f" of type '{stream_type}'" if stream_type else "")
    if not found:
        visible = lsl.resolve_streams(wait_time=min(1.0, timeout))
        seen = ", ".join(f"{s.name()} ({s.type()})" for s in visible[:12]) or "none"
        raise ConfigError(f"no {what} found within {timeout:g} s (visible streams: {seen})")
    if len(found) > 1:
        ids = ", ".join(f"{s.source_id()}@{s.hostname()}" for s in found)
        raise ConfigError(f"{len(found)} {what}s found ({ids}); give the source id to pick one")
    return found[0]


def angle_scale(unit: str, label: str, default_unit: str | None) -> float:
    """Factor from a channel's unit to SI (1 for rad and m, π/180 for degrees).

    Raises
    ------
    ConfigError
        For an unknown unit, or an angle channel with no unit and no ``default_unit``.
    """
    u = unit.strip().lower()
    if not u:
        if is_translational_label(label):
            return 1.0
        if default_unit is None:
            raise ConfigError(
                f"angle channel '{label}' declares no unit: pass the unit of the angle stream "
                "(--angle-units deg or rad)"
            )
        u = default_unit.lower()
    if u in DEGREE_UNITS:
        return math.pi / 180.0
    if u in RADIAN_UNITS or u in LINEAR_UNITS:
        return 1.0
    raise ConfigError(
        f"channel '{label}' has unit '{unit or default_unit}' (expected deg, rad or m)"
    )


_NP_DTYPES = {1: np.float32, 2: np.float64, 4: np.int32, 5: np.int16, 6: np.int8, 7: np.int64}


class LslSource:
    """An LSL inlet as a :class:`~nmbc.runtime.protocols.SampleSource`.

    Use :func:`open_source` to make one from a stream name.

    Parameters
    ----------
    info
        Resolved ``pylsl.StreamInfo``.
    channel_names
        Names wanted, in order (default: every channel, by its mapped label).
    mapping
        Stream label → name, applied after OpenSim path labels are shortened.
    kind
        ``"angles"`` converts units to SI (see :func:`angle_scale`); ``"emg"`` and ``"other"``
        pass values as they are.
    angle_units
        Unit of angle channels that declare none (``"deg"``/``"rad"``), or ``None`` to refuse
        them.
    max_chunk
        Largest number of samples returned by one :meth:`pull` (a backlog is returned over
        several calls; a larger buffer makes every call slower).
    buffer_s
        How much data the inlet keeps if the loop stalls, s.
    timeout
        For opening the stream, s.
    """

    def __init__(
        self,
        info,
        channel_names: Sequence[str] | None = None,
        *,
        mapping: Mapping[str, str] | None = None,
        kind: str = "other",
        angle_units: str | None = None,
        max_chunk: int = 64,
        buffer_s: int = 10,
        timeout: float = 5.0,
    ) -> None:
        lsl = pylsl()
        self._lsl = lsl
        # A stream from this machine is stamped with this machine's clock already; LSL's clock
        # synchronisation would only add its estimation noise (tens of µs on loopback).
        self.same_host = info.hostname() == socket.gethostname()
        flags = 0 if self.same_host else lsl.proc_clocksync
        self.inlet = lsl.StreamInlet(
            info, max_buflen=buffer_s, processing_flags=flags, recover=True
        )
        try:
            full = self.inlet.info(timeout=timeout)
        except lsl.util.TimeoutError:
            raise DataError(
                f"LSL stream '{info.name()}' did not answer within {timeout:g} s"
            ) from None
        self.description = describe_stream(full)
        d = self.description
        self.name = d.name
        self.kind = kind
        self.nominal_rate = d.nominal_rate
        dtype = _NP_DTYPES.get(d.channel_format)
        if dtype is None:
            raise ConfigError(
                f"LSL stream '{d.name}' carries strings or an unknown format "
                f"({d.channel_format}); nmbc needs numbers"
            )
        mapping = dict(mapping or {})
        names = []
        for c in d.channels:
            short = canonical_label(c.label)
            names.append(mapping.get(c.label, mapping.get(short, short)))
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(
                f"LSL stream '{d.name}': channels map to the same name: {', '.join(sorted(dup))}"
            )
        self.stream_channel_names = tuple(names)
        wanted = tuple(channel_names) if channel_names is not None else tuple(names)
        missing = [w for w in wanted if w not in names]
        if missing:
            raise ConfigError(
                f"LSL stream '{d.name}' lacks channel(s) {', '.join(missing)} "
                f"(it has: {', '.join(names)}); map its labels with --emg-map/--angle-map"
            )
        self.channel_names = wanted
        self._index = np.array([names.index(w) for w in wanted], dtype=np.intp)
        if kind == "angles":
            self._scale = np.array(
                [
                    angle_scale(d.channels[i].unit, names[i], angle_units)
                    for i in self._index.tolist()
                ]
            )
        else:
            self._scale = np.ones(len(wanted))
        self.max_chunk = int(max_chunk)
        self._buf = np.zeros((self.max_chunk, d.channel_count), dtype=dtype)
        self._out = np.zeros((self.max_chunk, len(wanted)))
        self._empty_ts = np.zeros(0)
        self._warm_row = np.zeros((1, len(wanted)))
        self.inlet.open_stream(timeout=timeout)

    @property
    def units_converted(self) -> dict[str, float]:
        """Channels multiplied by a factor other than 1 on the way in."""
        return {
            n: float(s) for n, s in zip(self.channel_names, self._scale, strict=True) if s != 1.0
        }

    def pull(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sample available now, wanted channels in SI units (a reused buffer)."""
        # Most ticks find nothing (a 100 Hz stream at 1 kHz): this check is 30× cheaper.
        if not self.inlet.samples_available():
            return self._out[:0], self._empty_ts
        try:
            _, ts = self.inlet.pull_chunk(
                timeout=0.0, max_samples=self.max_chunk, dest_obj=self._buf
            )
        except self._lsl.util.LostError:
            return self._out[:0], self._empty_ts
        n = len(ts)
        if n == 0:
            return self._out[:0], self._empty_ts
        out = self._out[:n]
        np.take(self._buf[:n], self._index, axis=1, out=out)
        out *= self._scale
        return out, np.asarray(ts, dtype=float)

    def warm_up(self) -> None:
        """Touch :meth:`pull`'s code without taking a sample (see ``RealtimeLoop.warm_up``)."""
        self.inlet.samples_available()
        np.take(self._buf[:1], self._index, axis=1, out=self._warm_row)
        self._warm_row *= self._scale

    def close(self) -> None:
        """Close the inlet."""
        with contextlib.suppress(Exception):
            self.inlet.close_stream()


def open_source(
    name: str,
    *,
    stream_type: str | None,
    channel_names: Sequence[str] | None = None,
    mapping: Mapping[str, str] | None = None,
    kind: str = "other",
    angle_units: str | None = None,
    source_id: str | None = None,
    timeout: float = 5.0,
) -> LslSource:
    """Resolve a stream by name and type and open it as an :class:`LslSource`."""
    info = resolve_stream(name, stream_type, source_id=source_id, timeout=timeout)
    return LslSource(
        info,
        channel_names,
        mapping=mapping,
        kind=kind,
        angle_units=angle_units,
        timeout=timeout,
    )


def make_stream_info(
    name: str,
    stream_type: str,
    channel_names: Sequence[str],
    *,
    nominal_rate: float,
    unit: str | Sequence[str],
    channel_type: str = "",
    source_id: str | None = None,
    extra: Mapping[str, str] | None = None,
):
    """A ``pylsl.StreamInfo`` (double precision) with channel labels, units and types."""
    lsl = pylsl()
    info = lsl.StreamInfo(
        name,
        stream_type,
        len(channel_names),
        float(nominal_rate),
        lsl.cf_double64,
        source_id or f"nmbc-{name}",
    )
    units = [unit] * len(channel_names) if isinstance(unit, str) else list(unit)
    chans = info.desc().append_child("channels")
    for lab, u in zip(channel_names, units, strict=True):
        c = chans.append_child("channel")
        c.append_child_value("label", lab)
        c.append_child_value("unit", u)
        if channel_type:
            c.append_child_value("type", channel_type)
    acq = info.desc().append_child("acquisition")
    acq.append_child_value("manufacturer", "nmbc")
    acq.append_child_value("version", __version__)
    if extra:
        node = info.desc().append_child("nmbc")
        for k, v in extra.items():
            node.append_child_value(k, str(v))
    return info


class LslSink:
    """An LSL outlet as a :class:`~nmbc.runtime.protocols.SampleSink`."""

    def __init__(
        self,
        name: str,
        stream_type: str,
        channel_names: Sequence[str],
        *,
        nominal_rate: float = 0.0,
        unit: str = "N.m",
        channel_type: str = "torque",
        source_id: str | None = None,
        extra: Mapping[str, str] | None = None,
    ) -> None:
        lsl = pylsl()
        self.name = name
        self.channel_names = tuple(channel_names)
        self.info = make_stream_info(
            name,
            stream_type,
            self.channel_names,
            nominal_rate=nominal_rate,
            unit=unit,
            channel_type=channel_type,
            source_id=source_id,
            extra=extra,
        )
        self.outlet = lsl.StreamOutlet(self.info, 0, 10)
        self._x = np.zeros(len(self.channel_names))
        # pylsl's push_sample builds a ctypes array from the values at every call; at 1 kHz the
        # loop fills one preallocated buffer instead and calls the same liblsl function.
        self._fast = None
        out = self.outlet
        if all(hasattr(out, a) for a in ("do_push_sample", "sample_type", "obj")):
            buf = out.sample_type()
            self._fast = (out.do_push_sample, out.obj, buf, np.ctypeslib.as_array(buf))

    def warm_up(self) -> None:
        """Touch :meth:`push`'s Python side without publishing (see ``RealtimeLoop.warm_up``)."""
        if self._fast is not None:
            _, _, _, view = self._fast
            view[:] = self._x  # the scratch buffer every push refills
            ctypes.c_double(0.0)
            ctypes.c_int(1)

    def push(self, values: np.ndarray, timestamp: float) -> None:
        """Publish one sample with its time stamp (s, local clock)."""
        if self._fast is not None:
            push, obj, buf, view = self._fast
            view[:] = values
            err = push(obj, buf, ctypes.c_double(timestamp), ctypes.c_int(1))
            if err:  # a liblsl error code: let pylsl say what it is
                self._x[:] = values
                self.outlet.push_sample(self._x, timestamp)
            return
        self._x[:] = values
        self.outlet.push_sample(self._x, timestamp)

    @property
    def lsl_handle(self) -> int:
        """liblsl's outlet handle (for the compiled command path's own pushes; 0 if closed)."""
        obj = getattr(self.outlet, "obj", None)
        return int(getattr(obj, "value", 0) or 0)

    def close(self) -> None:
        """Withdraw the outlet."""
        self._fast = None
        self.outlet = None


def open_sink(
    name: str,
    channel_names: Sequence[str],
    *,
    nominal_rate: float = 0.0,
    stream_type: str = "Torque",
    unit: str = "N.m",
    extra: Mapping[str, str] | None = None,
) -> LslSink:
    """Create an outlet for torques (N·m) named ``name``."""
    return LslSink(
        name, stream_type, channel_names, nominal_rate=nominal_rate, unit=unit, extra=extra
    )
