"""Cohorts: ``nmbc batch MANIFEST.csv --output DIR`` runs one task per manifest row on Dask.

Manifest
--------
A CSV file with a header row and the columns ``subject,trial,task`` (others optional):

``subject``
    A subject file (relative paths: from the manifest's folder).
``trial``
    A trial spec (``PATH``, ``PATH@START:END``, ``PATH@t=START:END``). ``calibrate`` takes
    several, separated by ``;``. ``validate`` takes ``TRAIN;TRAIN -> TEST;TEST`` (calibrate on
    the first, score on the second), or trials separated by ``;`` for a leave-one-out.
``task``
    ``calibrate``, ``estimate``, ``evaluate`` or ``validate``.
``dofs``, ``seed``, ``max_evaluations`` (optional)
    Per-row calibration settings (``dofs`` separated by ``;`` or spaces); empty cells take the
    command's options.

Every row writes into ``DIR/<id>/`` (``id``: the task, the subject's and the first trial's
names and a short hash of the row's text, so it does not change when rows are added or moved)
and finishes with ``result.json``; ``DIR/summary.csv`` lists every row with its status. A row
whose ``result.json`` says ``ok`` is skipped when the batch runs again. A row that names a
missing file, or whose task fails, is reported in its own line and the other rows run; the
command then exits with code 2 (bad input) or the failure's own code.

Each row runs in one Dask task (:mod:`nmbc.distributed`): a worker that dies loses only that
row, which runs again once elsewhere (``retried`` in the summary).
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nmbc.errors import ConfigError

__all__ = [
    "TASKS",
    "BatchReport",
    "BatchRow",
    "RowResult",
    "read_manifest",
    "run_batch",
]

log = logging.getLogger(__name__)

#: What a row may ask for.
TASKS = ("calibrate", "estimate", "evaluate", "validate")

#: Columns of ``summary.csv``.
SUMMARY_COLUMNS = ("row", "id", "task", "subject", "trial", "status", "retried", "seconds",
                   "worker", "output", "result", "error")  # fmt: skip

_REQUIRED = ("subject", "trial", "task")
_OPTIONAL = ("dofs", "seed", "max_evaluations")
_RESULT = "result.json"


@dataclass(frozen=True)
class BatchRow:
    """One manifest row.

    Attributes
    ----------
    number
        1-based data row (line ``number + 1`` of the file).
    subject, trial, task
        As written (``trial`` may hold several specs).
    options
        The optional columns that were filled.
    id
        Output folder name under ``DIR``.
    """

    number: int
    subject: str
    trial: str
    task: str
    options: dict[str, str]
    id: str


@dataclass(frozen=True)
class RowResult:
    """What became of one row (one line of ``summary.csv``)."""

    row: BatchRow
    status: str  # "ok", "skipped" (done before), "error"
    output: Path
    seconds: float = 0.0
    retried: bool = False
    worker: str | None = None
    result: str = ""
    error: str = ""
    exit_code: int = 0

    def csv_row(self) -> dict[str, Any]:
        r = self.row
        return {"row": r.number, "id": r.id, "task": r.task, "subject": r.subject,
                "trial": r.trial, "status": self.status, "retried": "yes" if self.retried else "",
                "seconds": f"{self.seconds:.2f}", "worker": self.worker or "",
                "output": str(self.output), "result": self.result,
                "error": self.error}  # fmt: skip


@dataclass(frozen=True)
class BatchReport:
    """Every row's :class:`RowResult`, the summary file and where it ran."""

    rows: tuple[RowResult, ...]
    summary: Path
    cluster: str
    wall_time_s: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        """0 if every row is ok or skipped; else the worst failure's code (2: bad input)."""
        codes = [r.exit_code or 1 for r in self.rows if r.status == "error"]
        if not codes:
            return 0
        return 2 if all(c == 2 for c in codes) else max(c for c in codes if c != 2)

    def counts(self) -> dict[str, int]:
        """Rows per status."""
        out: dict[str, int] = {}
        for r in self.rows:
            out[r.status] = out.get(r.status, 0) + 1
        return out


def _slug(text: str, n: int = 24) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_.")[:n] or "x"


def _specs(text: str) -> list[str]:
    return [p.strip() for p in text.split(";") if p.strip()]


def _row_id(subject: str, trial: str, task: str, options: dict[str, str]) -> str:
    first = (_specs(trial.split("->")[0]) or [trial])[0]
    name = Path(first.split("@")[0]).name or first
    window = first.split("@", 1)[1] if "@" in first else ""
    digest = hashlib.sha1(
        json.dumps([subject, trial, task, sorted(options.items())]).encode()
    ).hexdigest()[:6]
    parts = [task, Path(subject).stem, name + (f"@{window}" if window else "")]
    return "-".join(_slug(p) for p in parts) + f"-{digest}"


def read_manifest(path: str | Path) -> list[BatchRow]:
    """Read and check a manifest's structure (not the files it names: those are per row).

    Raises
    ------
    ConfigError
        The file is missing, empty, or lacks a required column (named).
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: manifest not found")
    with p.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in _REQUIRED if c not in header]
        if missing:
            raise ConfigError(
                f"{p}: line 1: the manifest needs the columns {','.join(_REQUIRED)}; missing "
                f"{', '.join(missing)} (it has {', '.join(header) or 'no header'})"
            )
        rows = []
        seen: dict[str, int] = {}
        for k, raw in enumerate(reader, start=1):
            row = {(key or "").strip(): (val or "").strip() for key, val in raw.items()}
            if not any(row.values()):
                continue  # an empty line
            opts = {c: row[c] for c in _OPTIONAL if row.get(c)}
            rid = _row_id(row["subject"], row["trial"], row["task"], opts)
            if rid in seen:
                rid = f"{rid}-{k}"  # the same row twice: both run, in their own folders
            seen[rid] = k
            rows.append(BatchRow(k, row["subject"], row["trial"], row["task"].lower(), opts, rid))
    if not rows:
        raise ConfigError(f"{p}: the manifest has no rows")
    return rows


def _resolve(base: Path, spec: str) -> str:
    """A path or trial spec relative to the manifest's folder."""
    path, sep, window = spec.partition("@")
    q = Path(path)
    if not q.is_absolute():
        q = base / q
    return f"{q}{sep}{window}"


def _check_row(row: BatchRow, base: Path) -> tuple[dict[str, Any] | None, str]:
    """The row's arguments, or ``(None, message)`` naming what is wrong (line and column)."""
    where = f"row {row.number} (line {row.number + 1})"
    if row.task not in TASKS:
        return None, f"{where}: column 'task': '{row.task}' is not one of {', '.join(TASKS)}"
    subject = _resolve(base, row.subject)
    if not row.subject:
        return None, f"{where}: column 'subject' is empty"
    if not Path(subject).is_file():
        return None, f"{where}: column 'subject': file not found: {subject}"
    if row.task == "validate" and "->" in row.trial:
        train_text, _, test_text = row.trial.partition("->")
        groups = [_specs(train_text), _specs(test_text)]
    else:
        groups = [_specs(row.trial)]
    if not groups[0] or any(not g for g in groups):
        return None, f"{where}: column 'trial' is empty"
    for g in groups:
        for spec in g:
            path = _resolve(base, spec).partition("@")[0]
            if not Path(path).exists():
                return None, f"{where}: column 'trial': not found: {path}"
    resolved = [[_resolve(base, s) for s in g] for g in groups]
    if row.task in ("estimate", "evaluate") and len(resolved[0]) != 1:
        return None, f"{where}: column 'trial': {row.task} takes one trial, got {len(resolved[0])}"
    if row.task == "validate" and len(groups) == 1 and len(resolved[0]) < 2:
        return None, (
            f"{where}: column 'trial': validate needs 'TRAIN -> TEST' or at least two trials "
            "separated by ';' (leave-one-out)"
        )
    opts: dict[str, Any] = {}
    try:
        if "seed" in row.options:
            opts["seed"] = int(row.options["seed"])
        if "max_evaluations" in row.options:
            opts["max_evaluations"] = int(row.options["max_evaluations"])
    except ValueError:
        return None, f"{where}: columns 'seed'/'max_evaluations' must be whole numbers"
    if "dofs" in row.options:
        opts["dofs"] = [d for d in re.split(r"[;\s,]+", row.options["dofs"]) if d]
    return {"subject": subject, "trials": resolved, "options": opts}, ""


# -- what a row does (on a worker) --------------------------------------------------------------


def _settings(options: dict[str, Any]):
    from dataclasses import replace

    from nmbc.calibration.calibrator import CalibrationSettings

    s = CalibrationSettings()
    if options.get("dofs"):
        s = replace(s, dofs=list(options["dofs"]))
    if options.get("seed") is not None:
        s = replace(s, random_state=int(options["seed"]))
    if options.get("max_evaluations") is not None:
        s = replace(s, annealing=replace(s.annealing, max_evaluations=options["max_evaluations"]))
    return s


def _write_json(path: Path, payload: Any) -> Path:
    from nmbc._json import dumps

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(dumps(payload) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def _run_row(task: str, subject: str, trials: list[list[str]], options: dict[str, Any],
             out: str, level: float) -> dict[str, Any]:  # fmt: skip
    """One row, on a worker: its files in ``out`` and a short summary (``result.json``)."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if task == "calibrate":
        from nmbc.calibration.calibrator import Calibrator
        from nmbc.model.subject import save_subject

        res = Calibrator(_settings(options)).fit(subject, trials[0])
        save_subject(res.subject, folder / "calibrated.toml",
                     header=f"nmbc batch: calibrated from {Path(subject).name}")  # fmt: skip
        _write_json(folder / "calibrate.json", res.summary())
        text = f"objective {res.objective:.4g}; " + ", ".join(
            f"{f.trial} {f.dof} R² {f.r2:.3f}" for f in res.fits_after
        )
    elif task == "estimate":
        from nmbc.io.trial import load_trial
        from nmbc.model.band import estimate_band
        from nmbc.model.subject import load_subject

        subj = load_subject(subject)
        tr = load_trial(trials[0][0])
        est, band = estimate_band(subj, tr, level)
        est.write(folder)
        text = f"{est.time.size} frames"
        if subj.ensemble is not None:
            band.write(folder, est.subject, est.trial)
            text += f", band of {band.n_members} members"
    elif task == "evaluate":
        from nmbc.cli.model_cmd import evaluate_payload
        from nmbc.io.trial import load_trial

        tr = load_trial(trials[0][0])
        payload, _, _ = evaluate_payload(Path(subject), tr, trials[0][0], level=level,
                                         dofs=options.get("dofs") or [])  # fmt: skip
        _write_json(folder / "evaluate.json", payload)
        parts = []
        for d, r in payload["dofs"].items():
            cov = f" coverage {r['coverage']:.3f}" if "coverage" in r else ""
            parts.append(f"{d} R² {r['r2']:.3f} RMSE {r['rmse_nm']:.2f}{cov}")
        text = "; ".join(parts)
    else:  # validate
        from nmbc.calibration.validation import Validator

        v = Validator(_settings(options))
        if len(trials) == 2:
            report = v.run(subject, trials[0], trials[1], folder)
            rows = report.rows()
        else:
            report = v.leave_one_out(subject, trials[0], folder)
            rows = report.rows()
        _write_json(folder / "validate.json", report.summary())
        text = "; ".join(f"{r['trial']} {r['dof']} R² {r['r2']:.3f}" for r in rows)
    return {"status": "ok", "task": task, "seconds": time.perf_counter() - t0, "result": text}


def _done(folder: Path) -> dict[str, Any] | None:
    p = folder / _RESULT
    if not p.is_file():
        return None
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("status") == "ok" else None


def run_batch(
    manifest: str | Path,
    output: str | Path,
    client: Any = None,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    connect_timeout: float | None = None,
    level: float = 0.9,
    defaults: dict[str, Any] | None = None,
    on_row: Callable[[RowResult], None] | None = None,
    on_submitted: Callable[[int], None] | None = None,
) -> BatchReport:
    """Run a manifest (module docstring); returns the report and writes ``summary.csv``.

    Parameters
    ----------
    manifest, output
        The CSV file and the output folder.
    client
        A :class:`distributed.Client`; ``None``: :func:`nmbc.distributed.dask_client` with
        ``scheduler``, ``workers``, ``connect_timeout``.
    level
        Band of estimate/evaluate rows with an ensemble subject.
    defaults
        ``dofs``, ``seed``, ``max_evaluations`` for rows that leave them empty.
    on_row
        Called with each row's result as it finishes (and for skipped or refused rows).
    on_submitted
        Called with the number of tasks once they are submitted (progress totals).
    """
    from nmbc import distributed as dd
    from nmbc.model.band import check_level

    t0 = time.perf_counter()
    check_level(level)
    rows = read_manifest(manifest)
    base = Path(manifest).resolve().parent
    out = Path(output)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--output {out}: not a folder")
    out.mkdir(parents=True, exist_ok=True)
    results: dict[int, RowResult] = {}
    tasks: list[dd.Task] = []
    submitted: list[BatchRow] = []

    def note(r: RowResult) -> None:
        results[r.row.number] = r
        if on_row is not None:
            on_row(r)

    for row in rows:
        folder = out / row.id
        done = _done(folder)
        if done is not None:
            note(RowResult(row, "skipped", folder, result=str(done.get("result", "")),
                           retried=bool(done.get("retried"))))  # fmt: skip
            continue
        args, problem = _check_row(row, base)
        if args is None:
            note(RowResult(row, "error", folder, error=problem, exit_code=2))
            continue
        options = {**(defaults or {}), **args["options"]}
        tasks.append(dd.Task(f"row {row.number}", _run_row,
                             (row.task, args["subject"], args["trials"], options, str(folder),
                              level)))  # fmt: skip
        submitted.append(row)
    cluster = "nothing to run"

    def finished(i: int, o: Any) -> None:
        row = submitted[i]
        folder = out / row.id
        if o.ok:
            rec = {**o.value, "retried": o.retried, "worker": o.worker, "row": row.number,
                   "subject": row.subject, "trial": row.trial}  # fmt: skip
            _write_json(folder / _RESULT, rec)
            r = RowResult(row, "ok", folder, o.seconds, o.retried, o.worker,
                          result=str(o.value.get("result", "")))  # fmt: skip
        else:
            msg = f"row {row.number} (line {row.number + 1}): {o.error}"
            if o.details:
                folder.mkdir(parents=True, exist_ok=True)
                (folder / "error.txt").write_text(o.details, encoding="utf-8")
            r = RowResult(row, "error", folder, o.seconds, o.retried, o.worker, error=msg,
                          exit_code=o.exit_code or 1)  # fmt: skip
        note(r)

    if tasks:
        if on_submitted is not None:
            on_submitted(len(tasks))
        if client is not None:
            dd.run_tasks(client, tasks, numba_threads=1, on_done=finished)
            cluster = f"client of {getattr(client.scheduler, 'address', 'a scheduler')}"
        else:
            kw = {} if connect_timeout is None else {"connect_timeout": connect_timeout}
            with dd.dask_client(scheduler, workers, **kw) as (c, info):
                dd.run_tasks(c, tasks, numba_threads=info.numba_threads, on_done=finished)
                cluster = info.describe()
    ordered = tuple(results[r.number] for r in rows)
    summary = _write_summary(out / "summary.csv", ordered)
    return BatchReport(ordered, summary, cluster, time.perf_counter() - t0)


def _write_summary(path: Path, rows: Sequence[RowResult]) -> Path:
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow(r.csv_row())
    tmp.replace(path)
    return path
