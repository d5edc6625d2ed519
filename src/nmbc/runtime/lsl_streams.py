"""What a Lab Streaming Layer stream says about itself, and finding one by name.

:func:`pylsl` imports pylsl (the ``stream`` extra) once, quietly; :func:`describe_stream` reads a
stream's description (channel labels, units, types, ``desc/nmbc`` extras); :func:`resolve_stream`
finds exactly one stream by name, type and source id (several of one name are refused, with
their ids); :func:`angle_scale` converts an angle channel's unit to SI; :func:`make_stream_info`
describes an outlet the same way.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from nmbc import __version__
from nmbc.errors import ConfigError, require
from nmbc.io.sto import is_translational_label

__all__ = [
    "SAME_NAME_WAIT_S",
    "ChannelInfo",
    "StreamDescription",
    "angle_scale",
    "describe_stream",
    "make_stream_info",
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


class BackgroundResolve:
    """:func:`resolve_stream` in a daemon thread, started now; :meth:`result` waits for it and
    returns the stream's info or raises its error. ``nmbc run`` resolves its streams so while
    the model loads (each resolve waits :data:`SAME_NAME_WAIT_S` for a second outlet of the
    name); a daemon thread, so that a run failing before it needs the streams does not wait
    for the resolve's timeout at exit."""

    def __init__(self, name: str, stream_type: str | None = None, **kw: Any) -> None:
        self._out: list[Any] = []
        self._error: list[BaseException] = []

        def work() -> None:
            try:
                self._out.append(resolve_stream(name, stream_type, **kw))
            except BaseException as exc:  # handed to result()
                self._error.append(exc)

        self._thread = threading.Thread(target=work, name=f"resolve {name}", daemon=True)
        self._thread.start()

    def result(self) -> Any:
        """The ``StreamInfo`` (waits for the resolve; raises its error)."""
        self._thread.join()
        if self._error:
            raise self._error[0]
        return self._out[0]
