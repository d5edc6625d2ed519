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

from nmbc.runtime.lsl_sink import LslSink, open_sink
from nmbc.runtime.lsl_source import LslSource, SourceEvent, open_source
from nmbc.runtime.lsl_streams import (
    SAME_NAME_WAIT_S,
    BackgroundResolve,
    ChannelInfo,
    StreamDescription,
    angle_scale,
    describe_stream,
    make_stream_info,
    pylsl,
    resolve_stream,
)

__all__ = [
    "SAME_NAME_WAIT_S",
    "BackgroundResolve",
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
