"""Reading a recording back: every checksum verified (the default) vs the last 64 only.

Run: ``PYTHONPATH=src python benchmarks/bench_recording.py [--minutes M]``. Writes a recording of
M minutes (default 10) as ``nmbc run`` makes it: the command and the actuator at 1 kHz (2 DOFs),
raw EMG at 2 kHz (8 channels), the angles and the estimates at 100 Hz; then reads it with
``read_recording`` three times each way and prints the median. The first read compiles (or
loads from numba's cache) the CRC-32 kernel and is not counted.

Target (issue 15): checking every record costs next to nothing next to reading the files.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from nmbc.runtime.recording import RecordingWriter, read_recording


def _write(folder: Path, minutes: float) -> int:
    rng = np.random.default_rng(0)
    streams = {  # name: (channels, rate Hz)
        "command": (2, 1000.0),
        "actuator": (2, 1000.0),
        "emg": (8, 2000.0),
        "angles": (20, 100.0),
        "torque_biological": (3, 100.0),
    }
    n_total = 0
    with RecordingWriter(folder, {"support_ratio": 0.3}, fsync_interval=None) as w:
        for name, (k, rate) in streams.items():
            s = w.add_stream(name, [f"c{i}" for i in range(k)], kind="output", nominal_rate=rate)
            n = int(minutes * 60 * rate)
            values = rng.normal(size=(n, k))
            t = np.arange(n) / rate
            for i in range(0, n, 10000):  # chunks, as the loop appends them
                s.append_chunk(t[i : i + 10000], 0.0, values[i : i + 10000])
                w.flush()
            n_total += n
    return n_total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "rec"
        n = _write(folder, args.minutes)
        size = sum(f.stat().st_size for f in folder.glob("*.rec"))
        read_recording(folder)  # compile / load the kernel
        for verify in (True, False):
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                read_recording(folder, verify_all=verify)
                times.append(time.perf_counter() - t0)
            what = "every checksum" if verify else "last 64 checksums"
            print(
                f"read {n} records ({size / 1e6:.0f} MB, {args.minutes:g} min), {what}: "
                f"median {np.median(times):.3f} s ({np.median(times) / n * 1e9:.0f} ns/record)"
            )


if __name__ == "__main__":
    main()
