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
import threading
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
    "SourceEvent",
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


#: After the first stream of a name answers, how long to wait for others of the same name
#: (s): a resolve returns as soon as one answers, and two amplifiers under one name were then
#: told apart by which answered first. Outlets on a network answer within tens of ms.
SAME_NAME_WAIT_S = 0.3


def resolve_stream(
    name: str,
    stream_type: str | None = None,
    *,
    source_id: str | None = None,
    timeout: float = 5.0,
    source_id_option: str | None = None,
):
    """Find one LSL stream by name (and type, and source id); returns its ``StreamInfo``.

    Parameters
    ----------
    source_id_option
        The command-line option that gives the source id (for the message when several
        streams match).

    Raises
    ------
    ConfigError
        If none or several match within ``timeout`` s; the message lists what is visible.
    """
    lsl = pylsl()
    found = lsl.resolve_byprop("name", name, 1, timeout)
    if found:
        found += lsl.resolve_byprop("name", name, len(found) + 1, SAME_NAME_WAIT_S)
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
        ids = ", ".join(f"{s.source_id() or '(no source id)'}@{s.hostname()}" for s in found)
        how = f" with {source_id_option} ID" if source_id_option else ""
        raise ConfigError(
            f"{len(found)} {what}s found (source id@host: {ids}); give the source id{how} "
            "to pick one"
        )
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


@dataclass(frozen=True)
class SourceEvent:
    """Something that happened to a source's connection, for the loop to act on.

    Attributes
    ----------
    kind
        ``"reconnected"``: the stream came back (a new outlet with the same name and source
        id) and its channels were mapped again from its description; ``"refused"``: it came
        back with channels, units or a rate the run cannot use, and no data are taken from it.
    detail
        A sentence for people: what changed.
    """

    kind: str
    detail: str


@dataclass
class _Connection:
    """One inlet and how its columns map to the wanted channels."""

    inlet: object
    description: StreamDescription
    stream_channel_names: tuple[str, ...]
    index: np.ndarray  # stream column of each wanted channel
    scale: np.ndarray  # to SI units
    buf: np.ndarray  # (max_chunk, channel_count) in the stream's own type
    typed: np.ndarray | None  # (max_chunk, n_wanted) in the stream's type, if not float64


class LslSource:
    """An LSL inlet as a :class:`~nmbc.runtime.protocols.SampleSource`.

    Use :func:`open_source` to make one from a stream name.

    When the stream's outlet goes away (its program ended or crashed), the source looks for it
    again in a thread of its own (same name, type and source id; the same host when the
    stream has no source id), as liblsl's own recovery would, but reads the new outlet's
    description and maps its channels again by their labels: a driver restarted with its
    channels in another order still gives each channel its own data. The loop is told through
    :attr:`events` (it latches a fault: samples were lost, and the operator should look).
    An outlet that comes back with a wanted channel missing, another nominal rate, other units
    on an EMG channel or another ``desc/nmbc/processing`` is refused: the source stays silent.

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
    reconnect
        Look for the stream again when its outlet goes away (see above).
    """

    #: Empty pulls in a row after which :meth:`pull` asks liblsl whether the outlet is still
    #: there (``samples_available`` cannot tell; a pull of nothing can): 20 ms at 1 kHz.
    PROBE_EVERY = 20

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
        reconnect: bool = True,
    ) -> None:
        lsl = pylsl()
        self._lsl = lsl
        # A stream from this machine is stamped with this machine's clock already; LSL's clock
        # synchronisation would only add its estimation noise (tens of µs on loopback).
        self.same_host = info.hostname() == socket.gethostname()
        self.kind = kind
        self._mapping = dict(mapping or {})
        self._angle_units = angle_units
        self.max_chunk = int(max_chunk)
        self._buffer_s = buffer_s
        self._timeout = timeout
        self._wanted = None if channel_names is None else tuple(channel_names)
        conn = self._connect(info)
        d = conn.description
        self.description = d
        self.name = d.name
        self.nominal_rate = d.nominal_rate
        self.stream_channel_names = conn.stream_channel_names
        self.channel_names = self._wanted if self._wanted is not None else conn.stream_channel_names
        self._conn = conn
        self._out = np.zeros((self.max_chunk, len(self.channel_names)))
        self._empty_ts = np.zeros(0)
        self._warm_row = np.zeros((1, len(self.channel_names)))
        #: What happened to the connection (appended here; the loop takes them out).
        self.events: list[SourceEvent] = []
        self._reconnect = reconnect
        self._empty_pulls = 0
        self._lost = False
        self._pending: _Connection | None = None
        self._retired: list[object] = []
        self._refused_uids: set[str] = set()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ connection
    def _connect(self, info, timeout: float | None = None) -> _Connection:
        """Open an inlet on ``info`` and map its channels (raises ConfigError/DataError)."""
        lsl = self._lsl
        timeout = self._timeout if timeout is None else timeout
        flags = 0 if info.hostname() == socket.gethostname() else lsl.proc_clocksync
        # No liblsl recovery: it would reconnect to a restarted outlet and keep the old column
        # order (see the class docstring); the source reconnects itself.
        inlet = lsl.StreamInlet(
            info, max_buflen=self._buffer_s, processing_flags=flags, recover=False
        )
        try:
            try:
                full = inlet.info(timeout=timeout)
            except (lsl.util.TimeoutError, lsl.util.LostError):
                raise DataError(
                    f"LSL stream '{info.name()}' did not answer within {timeout:g} s"
                ) from None
            d = describe_stream(full)
            dtype = _NP_DTYPES.get(d.channel_format)
            if dtype is None:
                raise ConfigError(
                    f"LSL stream '{d.name}' carries strings or an unknown format "
                    f"({d.channel_format}); nmbc needs numbers"
                )
            names = []
            for c in d.channels:
                short = canonical_label(c.label)
                names.append(self._mapping.get(c.label, self._mapping.get(short, short)))
            dup = {n for n in names if names.count(n) > 1}
            if dup:
                raise ConfigError(
                    f"LSL stream '{d.name}': channels map to the same name: "
                    f"{', '.join(sorted(dup))}"
                )
            wanted = self._wanted if self._wanted is not None else tuple(names)
            missing = [w for w in wanted if w not in names]
            if missing:
                raise ConfigError(
                    f"LSL stream '{d.name}' lacks channel(s) {', '.join(missing)} "
                    f"(it has: {', '.join(names)}); map its labels with --emg-map/--angle-map"
                )
            index = np.array([names.index(w) for w in wanted], dtype=np.intp)
            if self.kind == "angles":
                scale = np.array(
                    [
                        angle_scale(d.channels[i].unit, names[i], self._angle_units)
                        for i in index.tolist()
                    ]
                )
            else:
                scale = np.ones(len(wanted))
            buf = np.zeros((self.max_chunk, d.channel_count), dtype=dtype)
            # liblsl writes the stream's own type; the loop takes float64.
            typed = None if dtype is np.float64 else np.zeros((self.max_chunk, len(wanted)), dtype)
            inlet.open_stream(timeout=timeout)
        except BaseException:
            with contextlib.suppress(Exception):
                inlet.close_stream()
            raise
        return _Connection(inlet, d, tuple(names), index, scale, buf, typed)

    @property
    def inlet(self):
        """The current ``pylsl.StreamInlet``."""
        return self._conn.inlet

    @property
    def units_converted(self) -> dict[str, float]:
        """Channels multiplied by a factor other than 1 on the way in."""
        return {
            n: float(s)
            for n, s in zip(self.channel_names, self._conn.scale, strict=True)
            if s != 1.0
        }

    def _changes(self, new: _Connection) -> tuple[list[str], list[str]]:
        """What differs in a reconnected stream: (what makes it unusable, what was re-mapped)."""
        old, d = self._conn.description, new.description
        refuse: list[str] = []
        if d.nominal_rate != old.nominal_rate:
            refuse.append(f"nominal rate {d.nominal_rate:g} Hz instead of {old.nominal_rate:g}")
        if d.extra.get("processing") != old.extra.get("processing"):
            refuse.append(
                f"processing '{d.extra.get('processing', '')}' instead of "
                f"'{old.extra.get('processing', '')}'"
            )
        if self.kind != "angles":  # EMG passes as it is: a change of unit would rescale it
            for j, name in enumerate(self.channel_names):
                u_old = old.channels[int(self._conn.index[j])].unit
                u_new = d.channels[int(new.index[j])].unit
                if u_old != u_new:
                    refuse.append(f"{name} in '{u_new}' instead of '{u_old}'")
        remapped: list[str] = []
        if new.stream_channel_names != self.stream_channel_names:
            remapped.append(
                f"channels now ({', '.join(new.stream_channel_names)}), were "
                f"({', '.join(self.stream_channel_names)})"
            )
        if not np.array_equal(new.scale, self._conn.scale):
            remapped.append("angle units changed (converted)")
        return refuse, remapped

    def _find_again(self) -> None:
        """The reconnection thread: look for the stream until it is back (or closed).

        A continuous resolver (liblsl's, in the background): one-shot resolves started while
        no matching outlet existed blocked for seconds past their timeout here.
        """
        lsl = self._lsl
        d = self._conn.description
        if d.source_id:
            resolver = lsl.ContinuousResolver(prop="source_id", value=d.source_id, forget_after=2.0)
        else:
            resolver = lsl.ContinuousResolver(prop="name", value=d.name, forget_after=2.0)
        try:
            while not self._closed.wait(0.1):
                found = [
                    s
                    for s in resolver.results()
                    if s.name() == d.name
                    and s.type() == d.type
                    and (d.source_id or s.hostname() == d.hostname)
                    and s.uid() not in self._refused_uids
                ]
                if len(found) != 1:  # not back yet (or ambiguous: wait rather than guess)
                    continue
                if self._try(found[0]):
                    return
        finally:
            del resolver

    def _try(self, info) -> bool:
        """Connect to a stream found again; returns whether it was taken (see the class)."""
        d = self._conn.description
        try:
            conn = self._connect(info, timeout=1.0)
        except DataError:  # did not answer (an outlet that is gone but still listed): later
            return False
        except ConfigError as exc:
            conn, refuse, remapped = None, [str(exc)], []
        else:
            refuse, remapped = self._changes(conn)
        if refuse:
            self._refused_uids.add(info.uid())
            if conn is not None:
                with contextlib.suppress(Exception):
                    conn.inlet.close_stream()
            detail = (
                f"LSL stream '{d.name}' came back unusable: {'; '.join(refuse)}; "
                "no data are taken from it"
            )
            log.error("%s", detail)
            self.events.append(SourceEvent("refused", detail))
            return False
        self._pending_detail = f"LSL stream '{d.name}' reconnected (new outlet {info.uid()}); " + (
            "; ".join(remapped) + ": mapped again by label" if remapped else "same layout"
        )
        self._pending = conn  # the loop's thread takes it over at its next pull
        return True

    def _on_lost(self) -> None:
        if self._lost:
            return
        self._lost = True
        log.warning("LSL stream %s: its outlet is gone", self.name)
        if self._reconnect and not self._closed.is_set():
            self._thread = threading.Thread(
                target=self._find_again, name=f"nmbc-reconnect-{self.name}", daemon=True
            )
            self._thread.start()

    def _take_over(self) -> None:
        conn = self._pending
        assert conn is not None
        self._pending = None
        # The lost inlet is destroyed later (close()): liblsl may take a while to do it.
        self._retired.append(self._conn.inlet)
        self._conn = conn
        self.description = conn.description
        self.stream_channel_names = conn.stream_channel_names
        self._lost = False
        self._empty_pulls = 0
        log.warning("%s", self._pending_detail)
        self.events.append(SourceEvent("reconnected", self._pending_detail))

    # ------------------------------------------------------------------------ data
    def pull(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sample available now, wanted channels in SI units (a reused buffer)."""
        if self._pending is not None:
            self._take_over()
            return self._out[:0], self._empty_ts  # the loop sees the event before the data
        conn = self._conn
        # Most ticks find nothing (a 100 Hz stream at 1 kHz): this check is 30× cheaper.
        if not conn.inlet.samples_available():
            self._empty_pulls += 1
            if self._empty_pulls < self.PROBE_EVERY or self._lost:
                return self._out[:0], self._empty_ts
            self._empty_pulls = 0  # is the outlet still there? (a pull of nothing tells)
        try:
            _, ts = conn.inlet.pull_chunk(
                timeout=0.0, max_samples=self.max_chunk, dest_obj=conn.buf
            )
        except self._lsl.util.LostError:
            self._on_lost()
            return self._out[:0], self._empty_ts
        n = len(ts)
        if n == 0:
            return self._out[:0], self._empty_ts
        self._empty_pulls = 0
        out = self._out[:n]
        if conn.typed is None:
            np.take(conn.buf[:n], conn.index, axis=1, out=out)
        else:
            typed = conn.typed[:n]
            np.take(conn.buf[:n], conn.index, axis=1, out=typed)
            out[:] = typed
        out *= conn.scale
        return out, np.asarray(ts, dtype=float)

    def warm_up(self) -> None:
        """Touch :meth:`pull`'s code without taking a sample (see ``RealtimeLoop.warm_up``)."""
        conn = self._conn
        conn.inlet.samples_available()
        if conn.typed is None:
            np.take(conn.buf[:1], conn.index, axis=1, out=self._warm_row)
        else:
            np.take(conn.buf[:1], conn.index, axis=1, out=conn.typed[:1])
            self._warm_row[:] = conn.typed[:1]
        self._warm_row *= conn.scale

    def close(self) -> None:
        """Close the inlet (and stop looking for a lost stream)."""
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for inlet in (self._conn.inlet, *self._retired):
            with contextlib.suppress(Exception):
                inlet.close_stream()
        pending = self._pending
        if pending is not None:
            with contextlib.suppress(Exception):
                pending.inlet.close_stream()
        self._retired.clear()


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
    source_id_option: str | None = None,
) -> LslSource:
    """Resolve a stream by name and type and open it as an :class:`LslSource`."""
    info = resolve_stream(
        name, stream_type, source_id=source_id, timeout=timeout, source_id_option=source_id_option
    )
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
