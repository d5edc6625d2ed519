"""Start-up of the ``nmbc`` commands, and the first run after an install (issue 19).

Targets: ``nmbc --help``, ``nmbc inspect FILE.sto``, ``nmbc subject check S.toml`` ≤ 0.5 s;
a command that runs the model ≤ 1.5 s before its first frame with a warm numba cache
(``estimate`` on an 11-frame trial: the whole command; ``run``: from the process start to its
first published torque); compiling everything ``estimate`` and ``run`` need with an empty
cache (``nmbc warmup``) ≤ 20 s.

Each command runs in a fresh process ``--repeat`` times, interleaved between this checkout
("after") and, with ``--before SRC``, another source tree ("before", e.g. ``/work/main/src``),
each with its own warmed numba cache; the figures are the minimum and the median wall time,
and the minimum CPU time (user + system) of the process. Then the largest imports of each
command of this checkout (``python -X importtime``, one run each; ``--no-importtime`` skips
them) and which heavy packages it imported. ``--cold`` times the first run with an
empty ``NUMBA_CACHE_DIR``: ``nmbc warmup`` for this checkout, and ``estimate`` + ``run`` of
both trees, and reports what dominated the compilation.

Usage::

    python benchmarks/bench_startup.py [--before /work/main/src] [--repeat 7] [--no-importtime]
    python benchmarks/bench_startup.py --cold [--before /work/main/src]

It needs the shared data (walk36, CEINMS-RT's subject and splines) beside the clone or in
``NMBC_SHARED``; ``run`` also needs pylsl (the ``stream`` extra).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AFTER = ROOT / "src"
SHARED = Path(os.environ.get("NMBC_SHARED", ROOT.parent / "shared")).resolve()
LOWERLIMB = SHARED / "data" / "ceinmsrt-lowerlimb"
SPLINES = SHARED / "data" / "ceinmsrt-reference" / "config" / "SplineCoeff"
TARGETS = {"--help": 0.5, "inspect": 0.5, "subject check": 0.5, "estimate": 1.5, "run": 1.5}


def _env(src: Path, cache: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHON"))}
    env.update(PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache), **extra)
    return env


def _nmbc(src: Path, cache: Path, *args: str, check: bool = True, **kw):
    cmd = [sys.executable, "-c", "from nmbc.cli.app import main; main()", *args]
    res = subprocess.run(cmd, env=_env(src, cache), capture_output=True, text=True, **kw)
    if check and res.returncode != 0:
        raise RuntimeError(f"nmbc {' '.join(args)} failed:\n{res.stderr}")
    return res


def _timed(src: Path, cache: Path, args: list[str]) -> tuple[float, float]:
    """(wall s, CPU s) of one ``nmbc ARGS`` process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    _nmbc(src, cache, *args)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _fixtures(tmp: Path) -> dict[str, Path]:
    """CEINMS-RT's calibrated subject with its splines, as nmbc files (README's commands)."""
    geo, subj = tmp / "geo.json", tmp / "subject.toml"
    cache = tmp / "cache-fixtures"
    _nmbc(AFTER, cache, "geometry", "import-ceinms", str(SPLINES), "--output", str(geo))
    xml = LOWERLIMB / "model" / "subjectCalibrated_ceinms.xml"
    _nmbc(AFTER, cache, "subject", "import-ceinms", str(xml), "--geometry", str(geo),
          "--output", str(subj))  # fmt: skip
    return {"subject": subj, "ik": LOWERLIMB / "walk36" / "ik.sto", "out": tmp / "out"}


def _commands(fx: dict[str, Path]) -> dict[str, list[str]]:
    trial = f"{LOWERLIMB / 'walk36'}@19:19.11"  # 11 frames (0.1 s: the shortest estimate takes)
    return {
        "--help": ["--help"],
        "inspect": ["inspect", str(fx["ik"])],
        "subject check": ["subject", "check", str(fx["subject"])],
        "estimate": ["estimate", str(fx["subject"]), trial, "--output", str(fx["out"])],
    }


# ---- nmbc run: time from the process start to its first published torque ----------------------
def _replay(tag: str, cache: Path):
    args = [str(LOWERLIMB / "walk36"), "--loop", "--no-realtime", "--emg-name", f"{tag}_emg",
            "--angle-name", f"{tag}_ang"]  # fmt: skip
    return subprocess.Popen(
        [sys.executable, "-c", "from nmbc.cli.app import main; main()", "replay", *args],
        env=_env(AFTER, cache),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _run_args(subject: Path, tag: str, rec: Path) -> list[str]:
    return [
        "run", str(subject), "--emg-stream", f"{tag}_emg", "--angle-stream", f"{tag}_ang",
        "--duration", "1.5", "--json", "--no-realtime", "--record", str(rec),
        "--outlet-prefix", f"{tag}_{uuid.uuid4().hex[:6]}",
    ]  # fmt: skip


def _first_frame(src: Path, cache: Path, subject: Path, tag: str, tmp: Path) -> tuple[float, float]:
    """(s from spawn to the first recorded model torque, CPU s of the whole run process)."""
    rec = tmp / f"rec-{uuid.uuid4().hex[:8]}"
    args = _run_args(subject, tag, rec)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    code = (
        "import time, sys; t = time.monotonic()\n"
        "from nmbc.cli.app import main\n"
        "print(f'SPAWN {t!r}', file=sys.stderr, flush=True)\n"
        "main()\n"
    )
    spawn = time.monotonic()
    res = subprocess.run([sys.executable, "-c", code, *args], env=_env(src, cache),
                         capture_output=True, text=True, timeout=1800)  # fmt: skip
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise RuntimeError(f"nmbc run failed:\n{res.stderr}")
    sys.path.insert(0, str(AFTER))
    from nmbc.runtime.recording import read_recording

    data = read_recording(rec)
    torque = data.streams["torque_biological"]
    first = float(torque.clock[0])  # the loop's monotonic clock when the torque was recorded
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return first - spawn, cpu


def _summary(rows: list[tuple[float, float]]) -> str:
    walls = [w for w, _ in rows]
    cpus = [c for _, c in rows]
    return (
        f"min {min(walls):5.2f} s  median {statistics.median(walls):5.2f} s  cpu {min(cpus):5.2f} s"
    )


def bench_warm(before: Path | None, repeat: int, importtime: bool, with_run: bool) -> None:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        fx = _fixtures(tmp)
        trees = {"after": AFTER, **({"before": before} if before else {})}
        caches = {k: tmp / f"cache-{k}" for k in trees}
        cmds = _commands(fx)
        for k, src in trees.items():  # warm each tree's cache (and its .pyc files)
            for args in cmds.values():
                _nmbc(src, caches[k], *args)
        results: dict[tuple[str, str], list[tuple[float, float]]] = {}
        imports: dict[str, tuple[float, list[tuple[float, str]], list[str]]] = {}
        for _ in range(repeat):
            for name, args in cmds.items():
                for k, src in trees.items():
                    results.setdefault((name, k), []).append(_timed(src, caches[k], args))
        replay = None
        if with_run:
            try:
                import pylsl  # noqa: F401
            except ImportError:
                print("run: skipped (pylsl not installed)")
                with_run = False
        if with_run:
            tag = f"bench{uuid.uuid4().hex[:6]}"
            replay = _replay(tag, tmp / "cache-replay")
            try:
                time.sleep(3.0)
                for k, src in trees.items():  # warm-up run (compiles or loads the cache)
                    _first_frame(src, caches[k], fx["subject"], tag, tmp)
                for _ in range(max(2, repeat // 2)):
                    for k, src in trees.items():
                        row = _first_frame(src, caches[k], fx["subject"], tag, tmp)
                        results.setdefault(("run", k), []).append(row)
                if importtime:  # while the replay streams (run needs it)
                    rec = tmp / f"rec-{uuid.uuid4().hex[:8]}"
                    with_it = {**cmds, "run": _run_args(fx["subject"], tag, rec)}
                    imports = {n: _importtime(a, caches["after"]) for n, a in with_it.items()}
            finally:
                replay.terminate()
                replay.wait(10)
        print(f"warm numba cache, {repeat} runs each; load average "
              f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")  # fmt: skip
        names = [*cmds, *(["run"] if with_run else [])]
        for name in names:
            target = TARGETS.get(name.split(" (")[0])
            for k in trees:
                rows = results.get((name, k))
                if not rows:
                    continue
                mark = ""
                if k == "after" and target is not None:
                    ok = min(w for w, _ in rows) <= target
                    mark = f"  [target <= {target} s: {'met' if ok else 'MISSED'}]"
                label = "run (to first frame)" if name == "run" else name
                print(f"{label:22s} {k:6s} {_summary(rows)}{mark}")
        if importtime:
            if not with_run:
                imports = {n: _importtime(a, caches["after"]) for n, a in cmds.items()}
            for name, (total, top, heavy) in imports.items():
                print(f"\n-X importtime, nmbc {name} (after): {total:.2f} s of imports; heavy "
                      f"packages: {', '.join(heavy) or 'none'}; largest:")  # fmt: skip
                for t, mod in top:
                    print(f"  {t:6.3f} s  {mod}")


HEAVY = ("numpy", "pydantic", "scipy", "numba", "pylsl", "matplotlib", "opensim")


def _importtime(args: list[str], cache: Path) -> tuple[float, list[tuple[float, str]], list[str]]:
    """(s of imports, the 8 largest top-level imports (s, module), heavy packages imported)."""
    cmd = [sys.executable, "-X", "importtime", "-c", "from nmbc.cli.app import main; main()",
           *args]  # fmt: skip
    res = subprocess.run(cmd, env=_env(AFTER, cache), capture_output=True, text=True)
    top = []  # (cumulative s, module) of the imports made directly (not nested in another)
    heavy: set[str] = set()
    for line in res.stderr.splitlines():
        parts = line.split("|")
        if not line.startswith("import time:") or len(parts) != 3 or "cumulative" in line:
            continue
        if parts[2].strip().split(".")[0] in HEAVY:
            heavy.add(parts[2].strip().split(".")[0])
        if parts[2].startswith("  "):
            continue  # nested: counted in its importer's cumulative time
        top.append((int(parts[1]) / 1e6, parts[2].strip()))
    total = sum(t for t, _ in top)
    return total, sorted(top, reverse=True)[:8], sorted(heavy, key=HEAVY.index)


# ---- the first run: an empty numba cache ---------------------------------------------------
def bench_cold(before: Path | None, with_run: bool) -> None:
    import json

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        fx = _fixtures(tmp)
        print(f"empty numba cache; load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
        code = (
            "import json, sys, time\n"
            "from nmbc._warmup import warmup\n"
            "t0 = time.perf_counter(); c0 = time.process_time()\n"
            "r = warmup(('estimate', 'run'), jobs=int(sys.argv[1]))\n"
            "print(json.dumps({'wall': time.perf_counter() - t0, 'cpu': time.process_time() - c0,"
            " 'parts': r.seconds, 'compiled': r.compiled}))\n"
        )
        for jobs in (1, 2):
            cache = tmp / f"cold-warmup-{jobs}"
            before_ru = resource.getrusage(resource.RUSAGE_CHILDREN)
            res = subprocess.run([sys.executable, "-c", code, str(jobs)], env=_env(AFTER, cache),
                                 capture_output=True, text=True, check=True)  # fmt: skip
            after_ru = resource.getrusage(resource.RUSAGE_CHILDREN)
            out = json.loads(res.stdout.strip().splitlines()[-1])
            cpu = after_ru.ru_utime - before_ru.ru_utime + after_ru.ru_stime - before_ru.ru_stime
            ok = out["wall"] <= 20.0
            print(f"warmup estimate + run, after, {jobs} process(es): {out['wall']:.1f} s wall, "
                  f"{cpu:.1f} s CPU  [target <= 20 s: {'met' if ok else 'MISSED'}]")  # fmt: skip
            if jobs == 1:
                for k, sec in sorted(out["compiled"], key=lambda x: -x[1]):
                    print(f"  {sec:6.1f} s  {k}")
        trees = {"after": AFTER, **({"before": before} if before else {})}
        for k, src in trees.items():
            w, cpu = _timed(src, tmp / f"cold-est-{k}", _commands(fx)["estimate"])
            print(f"nmbc estimate (11 frames), first run, {k}: {w:.1f} s wall, {cpu:.1f} s CPU")
        if with_run:
            tag = f"bench{uuid.uuid4().hex[:6]}"
            replay = _replay(tag, tmp / "cache-replay")
            try:
                time.sleep(3.0)
                for k, src in trees.items():
                    w, cpu = _first_frame(src, tmp / f"cold-run-{k}", fx["subject"], tag, tmp)
                    print(f"nmbc run, first run, to its first frame, {k}: {w:.1f} s, "
                          f"{cpu:.1f} s CPU")  # fmt: skip
            finally:
                replay.terminate()
                replay.wait(10)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--before", type=Path, help="source tree to compare with (e.g. main's src)")
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument("--no-importtime", action="store_true", help="skip the -X importtime runs")
    p.add_argument("--cold", action="store_true", help="first run: empty numba cache")
    p.add_argument("--no-run", action="store_true", help="skip nmbc run (needs pylsl)")
    opts = p.parse_args()
    if not LOWERLIMB.is_dir():
        print(f"shared data not found at {SHARED} (set NMBC_SHARED)")
        return 0
    if opts.cold:
        bench_cold(opts.before, not opts.no_run)
    else:
        bench_warm(opts.before, opts.repeat, not opts.no_importtime, not opts.no_run)
    return 0


if __name__ == "__main__":
    sys.exit(main())
