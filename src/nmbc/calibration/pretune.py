"""Pre-tuning of optimal fibre length and tendon slack length (Winby et al. 2008; Appendix E).

For each muscle, the generic (unscaled) model gives, at each pose ``i`` of a grid of 11 equally
spaced angles over the full range of every coordinate the muscle crosses (all combinations), the
normalised fibre length ``l̃(i)``, pennation ``α(i)`` and tendon strain ``ε(i)`` at maximal
activation (static equilibrium, fibre velocity 0). The person's scaled model gives the
muscle-tendon lengths ``L_MT(i)`` at the same poses. Pre-tuning finds::

    min over (L_opt, L_slack) of  Σ_i ( L_MT(i) − L_slack (1 + ε(i)) − L_opt l̃(i) cos α(i) )²

over the poses where the generic equilibrium exists (``l̃`` in ``(sin α_opt, 2.5]``; extreme
poses where the generic fibre would have to stretch further are left out and counted), by an
interior-point method (scipy's ``trust-constr`` with bounds ``L > 0``). The tendon strain
follows the appendix (Zajac 1989; Manal & Buchanan 2004)::

    ε = (F̃ cos α + 0.2375) / 37.5                 for ε > 0.0127
    ε = ln(F̃ cos α / 0.06142 + 1) / 124.929       otherwise

(the appendix prints the toe-region force as ``0.06142 e^{124.929 ε} − 1``; the inverse it gives,
and continuity at ε = 0.0127, need ``0.06142 (e^{124.929 ε} − 1)``, used here).

Because ``cos α = sqrt(1 − (sin α_opt / l̃)²)`` depends on ``l̃`` only, the predicted length is
linear in the two unknowns: with the scaled model equal to the unscaled one, pre-tuning returns
the generic values; with every segment scaled by ``s``, ``s`` times them. Both are tested.

OpenSim (the ``opensim`` extra) reads the models; :func:`pretune_subject` applies the result to
a subject. With one model only, the CLI skips pre-tuning and says so.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from typing import Any

import numpy as np
from scipy.optimize import Bounds, brentq, minimize

from nmbc.errors import ConfigError, DataError
from nmbc.muscle.curves import CurveSet

__all__ = [
    "MusclePretune",
    "equilibrium_at_max_activation",
    "fit_lengths",
    "pretune",
    "pretune_subject",
    "winby_tendon_force",
    "winby_tendon_strain",
]

log = logging.getLogger(__name__)

STRAIN_KNEE = 0.0127  # toe region ends here (Winby 2008)


def winby_tendon_strain(force: np.ndarray | float) -> np.ndarray:
    """Tendon strain at normalised tendon force ``force`` (≥ 0), the appendix's Eq. 9."""
    f = np.maximum(np.asarray(force, dtype=float), 0.0)
    lin = (f + 0.2375) / 37.5
    toe = np.log(f / 0.06142 + 1.0) / 124.929
    return np.where(lin > STRAIN_KNEE, lin, toe)


def winby_tendon_force(strain: np.ndarray | float) -> np.ndarray:
    """Normalised tendon force at ``strain`` (the inverse of :func:`winby_tendon_strain`)."""
    e = np.asarray(strain, dtype=float)
    lin = 37.5 * e - 0.2375
    toe = 0.06142 * (np.exp(124.929 * np.clip(e, 0.0, STRAIN_KNEE)) - 1.0)
    return np.where(e > STRAIN_KNEE, lin, np.where(e > 0, toe, 0.0))


def _cos_pennation(lnorm: np.ndarray | float, pennation: float) -> np.ndarray:
    s = math.sin(pennation) / np.asarray(lnorm, dtype=float)
    return np.sqrt(np.clip(1.0 - s * s, 0.0, 1.0))


def equilibrium_at_max_activation(
    lmt: np.ndarray,
    optimal_fiber_length: float,
    tendon_slack_length: float,
    pennation: float,
    curves: CurveSet | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Static fibre-tendon equilibrium at full activation and zero fibre velocity.

    Solves ``L_MT = L_s (1 + ε(F̃ cos α)) + L_opt l̃ cos α`` with ``F̃ = f_a(l̃) + f_p(l̃)`` for
    ``l̃`` (Brent, in ``(sin α_opt, 2.5]``) at every length.

    Returns
    -------
    (lnorm, cos_alpha, strain, status)
        ``status`` is 0 when solved, 1 when the length is too short (fibre at the lower end of the
        bracket), 2 when too long (at 2.5 L_opt).
    """
    curves = curves or CurveSet.build()
    lmt = np.asarray(lmt, dtype=float)
    lo_l = math.sin(pennation) + 1e-6 if pennation > 0 else 1e-3
    lo_l = max(lo_l, 0.05)
    hi_l = 2.5

    def residual(x: float, L: float) -> float:
        ca = float(_cos_pennation(x, pennation))
        f = float(curves.active(x)) + float(curves.passive(x))
        eps = float(winby_tendon_strain(f * ca))
        return L - tendon_slack_length * (1.0 + eps) - optimal_fiber_length * x * ca

    out = np.empty(lmt.size)
    status = np.zeros(lmt.size, dtype=np.int64)
    for k, L in enumerate(lmt.ravel()):
        r_lo, r_hi = residual(lo_l, L), residual(hi_l, L)
        if r_lo <= 0:
            out[k], status[k] = lo_l, 1
        elif r_hi >= 0:
            out[k], status[k] = hi_l, 2
        else:
            out[k] = brentq(residual, lo_l, hi_l, args=(L,), xtol=1e-12, rtol=1e-12)
    ca = _cos_pennation(out, pennation)
    f = np.asarray(curves.active(out)) + np.asarray(curves.passive(out))
    eps = winby_tendon_strain(f * ca)
    return out.reshape(lmt.shape), ca.reshape(lmt.shape), eps.reshape(lmt.shape), status


def fit_lengths(
    lmt: np.ndarray,
    lnorm: np.ndarray,
    cos_alpha: np.ndarray,
    strain: np.ndarray,
    start: tuple[float, float],
) -> tuple[float, float, float]:
    """``(L_opt, L_slack, rms residual)`` minimising the pre-tuning objective (trust-constr).

    The problem is solved in millimetres (well scaled) with bounds ``L_opt, L_slack ≥ 1 mm``.
    """
    y = np.asarray(lmt, float).ravel() * 1e3
    a = (np.asarray(lnorm, float) * np.asarray(cos_alpha, float)).ravel()
    b = 1.0 + np.asarray(strain, float).ravel()
    A = np.column_stack([a, b])
    H = 2.0 * A.T @ A
    g0 = -2.0 * A.T @ y

    def f(x):
        r = A @ x - y
        return float(r @ r)

    def grad(x):
        return H @ x + g0

    def hess(_x):
        return H

    x0 = np.array(start, dtype=float) * 1e3
    res = minimize(
        f,
        x0,
        jac=grad,
        hess=hess,
        method="trust-constr",
        bounds=Bounds([1.0, 1.0], [np.inf, np.inf]),
        options={"xtol": 1e-12, "gtol": 1e-12, "maxiter": 2000},
    )
    lopt, lts = (float(v) * 1e-3 for v in res.x)
    rms = math.sqrt(f(res.x) / y.size) * 1e-3
    return lopt, lts, rms


@dataclass(frozen=True)
class MusclePretune:
    """Pre-tuning of one muscle.

    Attributes
    ----------
    name
        Muscle.
    coordinates
        Coordinates it crosses (the grid's axes).
    n_poses
        Grid size (11 ** number of coordinates).
    generic_optimal_fiber_length, generic_tendon_slack_length
        The unscaled model's values, m.
    optimal_fiber_length, tendon_slack_length
        Pre-tuned values, m.
    rms_residual_m
        RMS of ``L_MT − L_MT,pred`` at the solution, m.
    clamped_poses
        Poses where the generic equilibrium hit the bracket (fibre too short or too long).
    """

    name: str
    coordinates: tuple[str, ...]
    n_poses: int
    generic_optimal_fiber_length: float
    generic_tendon_slack_length: float
    optimal_fiber_length: float
    tendon_slack_length: float
    rms_residual_m: float
    clamped_poses: int


def _grid(model: Any, coords: Sequence[str], n_points: int) -> np.ndarray:
    cs = model.getCoordinateSet()
    axes = []
    for c in coords:
        co = cs.get(c)
        axes.append(np.linspace(co.getRangeMin(), co.getRangeMax(), n_points))
    return np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, len(coords))


def _lengths(model: Any, state: Any, muscle: str, coords: Sequence[str], poses: np.ndarray):
    from nmbc.io.osim import PoseSetter

    handle = model.getMuscles().get(muscle)
    setter = PoseSetter(model, state, list(coords))
    out = np.empty(poses.shape[0])
    for i, q in enumerate(poses):
        setter.set(q)
        out[i] = handle.getLength(state)
    return out


def pretune(
    unscaled: str | PathLike[str],
    scaled: str | PathLike[str],
    muscles: Sequence[str],
    n_points: int = 11,
    curves: CurveSet | None = None,
) -> list[MusclePretune]:
    """Pre-tune ``muscles`` of the ``scaled`` model against the ``unscaled`` (generic) one.

    Raises
    ------
    DataError
        If a muscle or one of the coordinates it crosses is missing from either model.
    """
    from nmbc.io.osim import crossed_coordinates, load_model

    if n_points < 2:
        raise ConfigError(f"pre-tuning needs at least 2 angles per coordinate, got {n_points}")
    # Unclamped copies: the grid reaches every coordinate's limits, where OpenSim's assembler
    # would move a clamped value inward (docs/geometry.md).
    gen, gen_state = load_model(unscaled, unclamp=True)
    per, _per_state = load_model(scaled, unclamp=True)
    for m in muscles:
        for mdl, path in ((gen, unscaled), (per, scaled)):
            if not mdl.getMuscles().contains(m):
                raise DataError(f"muscle '{m}' is not in the model", path)
    crossings = crossed_coordinates(gen, gen_state, list(muscles))
    out = []
    for m in muscles:
        coords = crossings[m]
        if not coords:
            raise DataError(f"muscle '{m}' crosses no free coordinate", unscaled)
        for c in coords:
            if not per.getCoordinateSet().contains(c):
                raise DataError(f"coordinate '{c}' (crossed by '{m}') is missing", scaled)
        poses = _grid(gen, coords, n_points)
        l_gen = _lengths(gen, gen.initSystem(), m, coords, poses)
        l_per = _lengths(per, per.initSystem(), m, coords, poses)
        h = gen.getMuscles().get(m)
        lopt0 = float(h.getOptimalFiberLength())
        lts0 = float(h.getTendonSlackLength())
        penn = float(h.getPennationAngleAtOptimalFiberLength())
        lnorm, ca, eps, status = equilibrium_at_max_activation(l_gen, lopt0, lts0, penn, curves)
        ok = status == 0
        n_clamped = int(np.count_nonzero(~ok))
        if ok.sum() < 2:
            raise DataError(
                f"pre-tuning '{m}': the generic model has no equilibrium at maximal activation "
                f"at {n_clamped} of {poses.shape[0]} poses",
                unscaled,
            )
        ratio = float(np.mean(l_per) / np.mean(l_gen))
        lopt, lts, rms = fit_lengths(
            l_per[ok], lnorm[ok], ca[ok], eps[ok], (lopt0 * ratio, lts0 * ratio)
        )
        if n_clamped:
            log.info(
                "pre-tuning %s: %d of %d poses left out (no generic equilibrium in (sin α, 2.5] "
                "L_opt at full activation)",
                m,
                n_clamped,
                poses.shape[0],
            )
        out.append(
            MusclePretune(m, tuple(coords), int(poses.shape[0]), lopt0, lts0, lopt, lts, rms,
                          n_clamped)
        )  # fmt: skip
    return out


def pretune_subject(
    subject: Any,
    unscaled: str | PathLike[str],
    scaled: str | PathLike[str],
    muscles: Sequence[str] | None = None,
    n_points: int = 11,
) -> tuple[Any, dict[str, Any]]:
    """A copy of ``subject`` with pre-tuned ``optimal_fiber_length`` and
    ``tendon_slack_length``, and a JSON-ready report."""
    from nmbc.model.subject import Subject

    names = list(muscles) if muscles is not None else list(subject.muscle_names)
    results = pretune(unscaled, scaled, names, n_points, subject.curves())
    raw = subject.data.model_dump(exclude_none=True)
    report: dict[str, Any] = {"unscaled": str(unscaled), "scaled": str(scaled), "muscles": {}}
    for r in results:
        entry = raw["muscles"][r.name]
        report["muscles"][r.name] = {
            "coordinates": list(r.coordinates),
            "poses": r.n_poses,
            "optimal_fiber_length": [entry["optimal_fiber_length"], r.optimal_fiber_length],
            "tendon_slack_length": [entry["tendon_slack_length"], r.tendon_slack_length],
            "rms_residual_mm": r.rms_residual_m * 1e3,
            "clamped_poses": r.clamped_poses,
        }
        entry["optimal_fiber_length"] = r.optimal_fiber_length
        entry["tendon_slack_length"] = r.tendon_slack_length
    return Subject.from_dict(raw, subject.path), report
