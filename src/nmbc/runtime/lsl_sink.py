"""An LSL outlet as a sample sink (channel labels, units and the producer in its description)."""

from __future__ import annotations

import ctypes
from collections.abc import Mapping, Sequence

import numpy as np

from nmbc.runtime.lsl_streams import make_stream_info, pylsl

__all__ = ["LslSink", "open_sink"]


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
