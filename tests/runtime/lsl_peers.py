"""LSL peers in another process, as a user's driver or amplifier would be.

Run as a script (``python tests/runtime/lsl_peers.py COMMAND ...``) with nmbc on the path; the
tests start it with :func:`start` and talk to it through its stdout (one JSON line per message).

``subscribe NAME``
    Opens an inlet on the stream NAME (without liblsl's recovery, so that the outlet going away
    ends it), prints ``{"ready": true}``, then pulls every sample until the outlet is gone (or
    ``--timeout`` s) and prints ``{"n": ..., "values": [[...], ...], "lost": bool}``.
``publish NAME``
    An outlet (``--source-id``, ``--type``, ``--labels a,b,...``, ``--rate`` declared,
    ``--push-rate`` actually pushed, ``--units``, ``--processing``, ``--format``) pushing one
    sample per period for ``--duration`` s; ``--values a=1,b=2`` gives each label's level
    (default: its position + 1), so that a reader can tell a channel by its data. Prints
    ``{"ready": true}`` once the outlet exists and ``{"sent": n}`` at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _say(**msg) -> None:
    print(json.dumps(msg), flush=True)


def subscribe(args) -> None:
    from nmbc.runtime.lsl import pylsl

    lsl = pylsl()
    found = lsl.resolve_byprop("name", args.name, 1, args.timeout)
    if not found:
        _say(error=f"no stream {args.name}")
        return
    inlet = lsl.StreamInlet(found[0], max_buflen=60, recover=False)
    inlet.open_stream(timeout=args.timeout)
    _say(ready=True)
    values: list[list[float]] = []
    lost = False
    end = time.monotonic() + args.timeout
    while time.monotonic() < end:
        try:
            chunk, _ = inlet.pull_chunk(timeout=0.05)
        except lsl.util.LostError:
            lost = True
            break
        values.extend(list(map(float, row)) for row in chunk)
    _say(n=len(values), values=values, lost=lost)


def publish(args) -> None:
    from nmbc.runtime.lsl import make_stream_info, pylsl

    lsl = pylsl()
    labels = args.labels.split(",")
    units = args.units.split(",") if "," in args.units else args.units
    extra = {"processing": args.processing} if args.processing else None
    info = make_stream_info(
        args.name,
        args.type,
        labels,
        nominal_rate=args.rate,
        unit=units,
        source_id=args.source_id,
        extra=extra,
    )
    if args.format != "double64":
        # make_stream_info makes double streams; the same description in another format
        fmt = getattr(lsl, f"cf_{args.format}")
        typed = lsl.StreamInfo(
            args.name, args.type, len(labels), args.rate, fmt, args.source_id or ""
        )
        typed.desc().append_child("channels")
        node = typed.desc().child("channels")
        for lab in labels:
            ch = node.append_child("channel")
            ch.append_child_value("label", lab)
            ch.append_child_value("unit", units if isinstance(units, str) else "")
        info = typed
    out = lsl.StreamOutlet(info)
    _say(ready=True, uid=info.uid())
    level = dict(item.split("=") for item in args.values.split(",")) if args.values else {}
    # Channel values follow their labels (their place in --labels is irrelevant), so a reader
    # can tell a channel by its data; a small ripple keeps the flat-line detector quiet.
    levels = [float(level.get(lab, i + 1.0)) for i, lab in enumerate(labels)]
    push_rate = args.push_rate or args.rate
    period = 1.0 / push_rate
    t0 = lsl.local_clock()
    n = 0
    # Every sample due by now, as one chunk with its own time stamps: a peer that the machine's
    # load holds back catches up instead of falling behind its rate.
    while n * period <= args.duration:
        due = min(int((lsl.local_clock() - t0) / period) + 1, int(args.duration / period) + 1)
        rows, stamps = [], []
        while n < due:
            # not periodic: equal values on both sides of a gap would look like a flat line
            ripple = 3e-3 * math.sin(0.7 * n + 0.1 * math.sqrt(n))
            row = [v + ripple for v in levels]
            if args.format.startswith("int"):
                row = [round(v) + (n % 3) - 1 for v in levels]
            rows.append(row)
            stamps.append(t0 + n * period)
            n += 1
        if rows:
            out.push_chunk(rows, stamps)
        time.sleep(min(period, 0.002))
    _say(sent=n)
    if args.linger:
        time.sleep(args.linger)
    del out


def start(*argv: str) -> subprocess.Popen:
    """Start a peer; returns once it printed ``ready`` (or raises with its stderr)."""
    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"}
    proc = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    line = proc.stdout.readline() if proc.stdout else ""
    if '"ready"' not in line:
        proc.kill()
        out, err = proc.communicate(timeout=10)
        raise RuntimeError(f"LSL peer {argv} did not start: {line}{out}{err}")
    return proc


def result(proc: subprocess.Popen, timeout: float = 30.0) -> dict:
    """The last JSON line the peer printed (after it ended)."""
    out, err = proc.communicate(timeout=timeout)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    if not lines:
        raise RuntimeError(f"LSL peer printed nothing; stderr: {err}")
    return json.loads(lines[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("subscribe")
    s.add_argument("name")
    s.add_argument("--timeout", type=float, default=30.0)
    p = sub.add_parser("publish")
    p.add_argument("name")
    p.add_argument("--source-id", default=None)
    p.add_argument("--type", default="EMG")
    p.add_argument("--labels", default="ch_1,ch_2")
    p.add_argument("--units", default="V")
    p.add_argument("--values", default="", help="LABEL=LEVEL,...")
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--push-rate", type=float, default=0.0)
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--processing", default="")
    p.add_argument("--linger", type=float, default=0.0)
    p.add_argument("--format", default="double64", help="double64, float32, int32, int16")
    args = ap.parse_args()
    {"subscribe": subscribe, "publish": publish}[args.cmd](args)


if __name__ == "__main__":
    main()
