"""An LSL inlet as a sample source, with its own recovery: channels mapped again by label.

:func:`open_source` resolves a stream and returns an :class:`LslSource` that yields the wanted
channels in the wanted order, in SI units (``docs/runtime.md``, *LSL sources*).
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nmbc.errors import ConfigError, DataError
from nmbc.io.sto import canonical_label
from nmbc.runtime.lsl_streams import (
    StreamDescription,
    angle_scale,
    describe_stream,
    pylsl,
    resolve_stream,
)

__all__ = ["LslSource", "SourceEvent", "open_source"]

log = logging.getLogger(__name__)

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
    info: Any = None,
) -> LslSource:
    """Resolve a stream by name and type and open it as an :class:`LslSource`.

    ``info``: the stream's ``StreamInfo`` if it is already resolved with these arguments, or a
    function that returns it (:meth:`BackgroundResolve.result`, waited for here).
    """
    if callable(info):
        info = info()
    if info is None:
        info = resolve_stream(
            name,
            stream_type,
            source_id=source_id,
            timeout=timeout,
            source_id_option=source_id_option,
        )
    return LslSource(
        info,
        channel_names,
        mapping=mapping,
        kind=kind,
        angle_units=angle_units,
        timeout=timeout,
    )
