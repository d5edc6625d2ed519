"""Per-cycle metrics of a recording: RMS of every signal, left and right averaged; outliers.

For each leg with a knee angle, gait cycles come from :func:`nmbc.analysis.gait.knee_events`.
Every signal of that leg is resampled to 0–100 % of each cycle (101 points) and its RMS taken over
the 100 points 0, 1, …, 99 % (the 100 % point is the next cycle's 0 %), so the RMS weighs every
phase of the cycle equally.

Left and right are averaged per stride: each right cycle is paired with the left cycle whose
heel strike falls inside it (the contralateral heel strike comes at about 50 % of the cycle); a
stride whose partner is missing is dropped (counted in :attr:`CycleData.unpaired`). The pair spans
from the earlier start to the later end, and that span decides which condition or transition the
stride belongs to. With one leg only, its cycles are used as they are. Signals without a ``_r`` /
``_l`` suffix are used for both legs.

Quantities (keys of :attr:`CycleData.rms`):

``emg:<channel>``
    RMS of the excitation of each EMG channel (``emg:soleus`` from ``soleus_r`` and ``soleus_l``).
``torque_biological``, ``torque_exo``, ``torque_total``
    RMS of the ankle torques in N·m (``total = biological + exoskeleton``).
``angle:<coordinate>``
    RMS of each joint angle in rad (``angle:ankle_angle``).
``force:<muscle>``
    RMS of each muscle-tendon force in N (when ``muscle_forces.sto`` exists).
``peak_exo``
    Peak absolute exoskeleton torque of the cycle in N·m (Table 1's "peak assistance").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from nmbc._records import check_fields, field_error, param
from nmbc.analysis.gait import GaitCycles, cycles_from_events, knee_events, resample_cycles
from nmbc.analysis.recording import ConditionSpan, WalkingRecording
from nmbc.errors import ConfigError, DataError
from nmbc.io.trial import Signals

__all__ = [
    "CycleData",
    "GaitOptions",
    "cycle_data",
    "iqr_inliers",
    "rms",
    "segment_inliers",
]

log = logging.getLogger(__name__)

SIDES = ("r", "l")


@dataclass(frozen=True)
class GaitOptions:
    """Settings of the knee-angle segmentation (see :func:`nmbc.analysis.gait.knee_events`).

    Attributes
    ----------
    flexion
        Sign of knee flexion in the model: ``"negative"`` (gait2392) or ``"positive"``.
    min_prominence_deg, relative_prominence
        Swing flexion peaks: least prominence (deg), and least share of the median one.
    min_stride_s, max_stride_s
        Strides kept (s).
    max_relative_deviation
        Largest deviation of a stride from the median stride, as a fraction of it.
    n_points
        Points of a resampled cycle, 0–100 %.

    Raises
    ------
    ConfigError
        On construction, naming the setting out of its range.
    """

    flexion: str = param("negative", choices=("negative", "positive"))
    min_prominence_deg: float = param(20.0, gt=0.0)
    relative_prominence: float = param(0.5, ge=0.0, lt=1.0)
    min_stride_s: float = param(0.5, gt=0.0)
    max_stride_s: float = param(3.0, gt=0.0)
    max_relative_deviation: float = param(0.4, gt=0.0)
    n_points: int = param(101, ge=2, integer=True)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.max_stride_s <= self.min_stride_s:
            raise field_error(self, "max_stride_s", f"must be > min_stride_s ({self.min_stride_s})")


@dataclass(frozen=True)
class CycleData:
    """Per-stride values of one recording (left and right averaged).

    Attributes
    ----------
    recording
        The recording's name.
    subject, exo_condition
        From ``recording.toml``.
    starts, ends
        Stride span in s from the recording's first frame.
    segment, kind
        Label and kind (``"condition"``/``"transition"``) of the segment holding the whole
        stride, ``""`` when none does.
    rms
        Quantity → per-stride values (see the module docstring), shape ``(n_strides,)``.
    curves
        Quantity → per-stride curves over 0–100 %, shape ``(n_strides, n_points)``; EMG and
        forces as recorded, angles in rad, torques in N·m with OpenSim's sign.
    sides
        Legs used (``("r", "l")`` when averaged).
    n_cycles_side
        Cycles found per leg.
    unpaired
        Cycles dropped for want of a partner on the other leg.
    segments
        The recording's conditions and transitions.
    duration
        Length of the recording in s.
    inliers
        Quantity → ``True`` for the strides kept by the outlier fence, judged within the
        stride's own segment (each condition, each transition, and the strides outside every
        segment as one group); see :func:`segment_inliers`.
    """

    recording: str
    subject: str
    exo_condition: str
    starts: np.ndarray
    ends: np.ndarray
    segment: np.ndarray
    kind: np.ndarray
    rms: dict[str, np.ndarray]
    curves: dict[str, np.ndarray]
    sides: tuple[str, ...]
    n_cycles_side: dict[str, int] = field(default_factory=dict)
    unpaired: int = 0
    segments: tuple[ConditionSpan, ...] = ()
    duration: float = 0.0
    inliers: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_strides(self) -> int:
        """Number of strides."""
        return int(self.starts.shape[0])


def rms(curves: np.ndarray) -> np.ndarray:
    """RMS of resampled cycles over all points but the last (which repeats the next 0 %).

    Parameters
    ----------
    curves
        Shape ``(n_cycles, n_points)``.
    """
    c = np.asarray(curves, dtype=float)
    return np.sqrt(np.mean(c[:, :-1] ** 2, axis=1))


def iqr_inliers(values: np.ndarray, k: float = 3.0) -> np.ndarray:
    """Mask of the values inside ``[Q1 − k·IQR, Q3 + k·IQR]`` (inclusive; NaN are outside).

    Quartiles by linear interpolation between order statistics (``numpy.percentile`` default,
    Hyndman–Fan type 7, as R and most statistics packages).
    """
    if not k > 0:
        raise ConfigError(f"the outlier factor must be positive, got {k}")
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    if ok.sum() < 4:
        return ok
    q1, q3 = np.percentile(v[ok], [25, 75])
    iqr = q3 - q1
    return ok & (v >= q1 - k * iqr) & (v <= q3 + k * iqr)


def _side_columns(sig: Signals, side: str) -> dict[str, np.ndarray]:
    """Base name → column of ``sig`` for one leg (suffix ``_r``/``_l``, or no suffix)."""
    out: dict[str, np.ndarray] = {}
    for i, n in enumerate(sig.names):
        if n.endswith(("_r", "_l")):
            if n.endswith("_" + side):
                out[n[:-2]] = sig.values[:, i]
        else:
            out.setdefault(n, sig.values[:, i])
    return out


def _side_signals(rec: WalkingRecording, side: str) -> dict[str, np.ndarray]:
    sig: dict[str, np.ndarray] = {}
    for base, col in _side_columns(rec.emg, side).items():
        sig[f"emg:{base}"] = col
    bio = _side_columns(rec.torque_biological, side).get("ankle_angle")
    exo = _side_columns(rec.torque_exo, side).get("ankle_angle")
    if bio is not None:
        sig["torque_biological"] = bio
    if exo is not None:
        sig["torque_exo"] = exo
    if bio is not None and exo is not None:
        sig["torque_total"] = bio + exo
    for base, col in _side_columns(rec.angles, side).items():
        if base in ("knee_angle", "ankle_angle", "hip_flexion", "subtalar_angle", "mtp_angle"):
            sig[f"angle:{base}"] = col
    if rec.muscle_forces is not None:
        for base, col in _side_columns(rec.muscle_forces, side).items():
            sig[f"force:{base}"] = col
    return sig


def _pair(r: GaitCycles, left: GaitCycles) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (right, left): the left heel strike falls inside the right cycle."""
    pr, pl = [], []
    used = set()
    for i, (s, e) in enumerate(zip(r.starts, r.ends, strict=True)):
        inside = np.flatnonzero((left.starts >= s) & (left.starts < e))
        inside = [j for j in inside if j not in used]
        if len(inside) == 1:
            pr.append(i)
            pl.append(inside[0])
            used.add(inside[0])
    return np.asarray(pr, dtype=int), np.asarray(pl, dtype=int)


def segment_inliers(
    values: np.ndarray, segment: np.ndarray, kind: np.ndarray, k: float = 3.0
) -> np.ndarray:
    """Outlier fence (:func:`iqr_inliers`) applied within each segment of one recording.

    An outlier is judged against the strides of the same condition or transition (a stride of
    a fast, steep condition is not an outlier of a slow, level one); the strides outside every
    segment form one more group.
    """
    keep = np.zeros(values.shape, dtype=bool)
    for key in set(zip(segment, kind, strict=True)):
        m = (segment == key[0]) & (kind == key[1])
        keep[m] = iqr_inliers(values[m], k)
    return keep


def cycle_data(
    rec: WalkingRecording, options: GaitOptions | None = None, outlier_k: float = 3.0
) -> CycleData:
    """Segment a recording into strides and compute every per-stride quantity.

    ``outlier_k`` sets the outlier fence of :attr:`CycleData.inliers`.

    Raises
    ------
    DataError
        If no leg yields at least one gait cycle.
    """
    opt = options or GaitOptions()
    t0 = float(rec.time[0])
    time = rec.time - t0
    cycles: dict[str, GaitCycles] = {}
    for side in SIDES:
        name = f"knee_angle_{side}"
        if name not in rec.angles:
            continue
        ev = knee_events(
            time,
            rec.angles[name],
            side=side,
            flexion=opt.flexion,  # type: ignore[arg-type]
            min_prominence_deg=opt.min_prominence_deg,
            relative_prominence=opt.relative_prominence,
            min_stride_s=opt.min_stride_s,
        )
        cyc = cycles_from_events(
            ev,
            min_stride_s=opt.min_stride_s,
            max_stride_s=opt.max_stride_s,
            max_relative_deviation=opt.max_relative_deviation,
        )
        if cyc.rejected:
            log.info("%s (%s): %d strides rejected", rec.name, side, len(cyc.rejected))
        if cyc.n_cycles:
            cycles[side] = cyc
    if not cycles:
        raise DataError("no gait cycle found in the knee angle(s)", rec.angles.source)
    side_curves: dict[str, dict[str, np.ndarray]] = {}
    for side, cyc in cycles.items():
        sig = _side_signals(rec, side)
        if not sig:
            continue
        names = sorted(sig)
        block = resample_cycles(
            time, np.column_stack([sig[n] for n in names]), cyc.starts, cyc.ends, opt.n_points
        )
        side_curves[side] = {n: block[:, :, k] for k, n in enumerate(names)}
    sides = tuple(s for s in SIDES if s in side_curves)
    if not sides:
        raise DataError("no signal of a leg with gait cycles", rec.path)
    unpaired = 0
    if len(sides) == 2:
        ir, il = _pair(cycles["r"], cycles["l"])
        unpaired = cycles["r"].n_cycles - ir.size + cycles["l"].n_cycles - il.size
        starts = np.minimum(cycles["r"].starts[ir], cycles["l"].starts[il])
        ends = np.maximum(cycles["r"].ends[ir], cycles["l"].ends[il])
        keys = sorted(set(side_curves["r"]) | set(side_curves["l"]))
        curves = {}
        for k in keys:
            parts = []
            if k in side_curves["r"]:
                parts.append(side_curves["r"][k][ir])
            if k in side_curves["l"]:
                parts.append(side_curves["l"][k][il])
            curves[k] = np.mean(parts, axis=0)
        rms_vals = {}
        for k in keys:
            parts = []
            if k in side_curves["r"]:
                parts.append(rms(side_curves["r"][k][ir]))
            if k in side_curves["l"]:
                parts.append(rms(side_curves["l"][k][il]))
            rms_vals[k] = np.mean(parts, axis=0)
    else:
        s = sides[0]
        starts, ends = cycles[s].starts, cycles[s].ends
        curves = dict(side_curves[s])
        rms_vals = {k: rms(v) for k, v in curves.items()}
    if "torque_exo" in curves:
        parts = []
        for s in sides:
            if "torque_exo" in side_curves[s]:
                c = side_curves[s]["torque_exo"]
                if len(sides) == 2:
                    c = c[ir] if s == "r" else c[il]
                parts.append(np.max(np.abs(c), axis=1))
        rms_vals["peak_exo"] = np.mean(parts, axis=0)
    seg = np.full(starts.shape[0], "", dtype=object)
    kind = np.full(starts.shape[0], "", dtype=object)
    for sgm in rec.segments:
        inside = (starts >= sgm.start - 1e-9) & (ends <= sgm.end + 1e-9)
        seg[inside] = sgm.label
        kind[inside] = sgm.kind
    return CycleData(
        recording=rec.name,
        subject=rec.subject,
        exo_condition=rec.exo_condition,
        starts=starts,
        ends=ends,
        segment=seg,
        kind=kind,
        rms=rms_vals,
        curves=curves,
        sides=sides,
        n_cycles_side={s: cycles[s].n_cycles for s in cycles},
        unpaired=unpaired,
        segments=rec.segments,
        duration=rec.duration,
        inliers={q: segment_inliers(v, seg, kind, outlier_k) for q, v in rms_vals.items()},
    )
