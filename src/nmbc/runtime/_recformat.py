"""The binary format of a recording's stream files (shared by the writer and the reader).

An 8-byte magic :data:`MAGIC`, a little-endian ``uint32`` header length, a ``uint32`` CRC-32 of
the length and the header, the JSON header padded with spaces, then fixed-size records
(:func:`record_dtype`): ``uint64 seq, float64 timestamp, float64 clock, float64 x[k], uint32
crc32`` (``docs/runtime.md``, *Recording format*).
"""

from __future__ import annotations

import os
import struct

import numpy as np

__all__ = ["CRC", "HEAD", "MAGIC", "MAGIC_V1", "NOFOLLOW", "RECORDING_FILES", "record_dtype"]

MAGIC = b"NMBCREC2"
MAGIC_V1 = b"NMBCREC1"  # format 1: no header checksum (read, with a warning)
HEAD = struct.Struct("<Qdd")  # seq, timestamp, clock
CRC = struct.Struct("<I")
NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
#: Files of a recording besides its ``*.rec``: a folder holding any of them is not written into.
RECORDING_FILES = ("session.json", "events.jsonl")


def record_dtype(k: int) -> np.dtype:
    """The numpy dtype of one record of a stream with ``k`` channels."""
    return np.dtype(
        [
            ("seq", "<u8"),
            ("timestamp", "<f8"),
            ("clock", "<f8"),
            ("values", "<f8", (k,)),
            ("crc", "<u4"),
        ]
    )
