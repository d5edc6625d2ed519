"""Assistance that respects the confidence band: the support ratio scaled down where unsure.

An ensemble subject's estimate comes with a band (:mod:`nmbc.model.band`). The rule assists
only the part of the torque the band is sure of: per DOF, with ``τ̄`` the ensemble mean and
``h`` the band's half-width on the side towards zero (``τ̄ − lower`` for a positive ``τ̄``,
``upper − τ̄`` for a negative one),

    s_raw = clip(1 − κ · h / |τ̄|, 0, 1),        command = ratio · s · τ̄

so with ``κ = 1`` the command is ``ratio`` times the band's bound nearest to zero: a band that
straddles zero gives no assistance, a narrow band the full ratio. ``s`` never exceeds 1, so the
command never exceeds what the configured ratio alone gives; it is 0 for a non-finite frame
(the runtime's safety monitor, unchanged, decides about faults: this rule never raises one).
``s`` falls at once and comes back at most ``dt / release_s`` per step, so a single narrow frame
does not restore full assistance; the command's rate limit and hard limit downstream still hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nmbc.errors import ConfigError

__all__ = ["BandRule", "band_scale"]


def band_scale(
    mean: np.ndarray, lower: np.ndarray, upper: np.ndarray, strictness: float = 1.0
) -> np.ndarray:
    """``s_raw`` of the module docstring per DOF (1: sure, 0: no assistance).

    Parameters
    ----------
    mean, lower, upper
        ``(n_dofs,)`` N·m: the estimate and its band.
    strictness
        ``κ ≥ 0``; 0 ignores the band.
    """
    mean = np.asarray(mean, dtype=float)
    towards_zero = np.where(mean >= 0.0, mean - np.asarray(lower), np.asarray(upper) - mean)
    half = np.maximum(towards_zero, 0.0)
    mag = np.abs(mean)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = 1.0 - strictness * half / mag
    s = np.where(mag > 0.0, s, np.where(half * strictness > 0.0, 0.0, 1.0))
    finite = np.isfinite(mean) & np.isfinite(lower) & np.isfinite(upper) & np.isfinite(s)
    s = np.where(finite, s, 0.0)
    return np.clip(s, 0.0, 1.0)


@dataclass
class BandRule:
    """The band-aware scale of the support ratio, with its release state.

    Parameters
    ----------
    strictness
        ``κ`` (module docstring), ≥ 0 and finite.
    release_s
        Time for ``s`` to climb from 0 to 1 at the fastest, s (> 0, finite).
    """

    strictness: float = 1.0
    release_s: float = 0.5
    _scale: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.strictness) and self.strictness >= 0.0):
            raise ConfigError(
                f"band rule: strictness must be finite and ≥ 0, got {self.strictness}"
            )
        if not (math.isfinite(self.release_s) and self.release_s > 0.0):
            raise ConfigError(f"band rule: release_s must be finite and > 0, got {self.release_s}")

    def reset(self) -> None:
        """Forget the release state (the next frame's scale is its raw value)."""
        self._scale = None

    def scale(
        self, mean: np.ndarray, lower: np.ndarray, upper: np.ndarray, dt: float
    ) -> np.ndarray:
        """This frame's scale per DOF in [0, 1] (``dt`` s since the last frame)."""
        raw = band_scale(mean, lower, upper, self.strictness)
        if self._scale is None or self._scale.shape != raw.shape:
            self._scale = raw
        else:
            step = max(float(dt), 0.0) / self.release_s if math.isfinite(dt) else 0.0
            self._scale = np.minimum(raw, self._scale + step)
        return self._scale.copy()

    def torque(
        self, ratio: float, mean: np.ndarray, lower: np.ndarray, upper: np.ndarray, dt: float
    ) -> np.ndarray:
        """``ratio · s · τ̄`` per DOF, N·m (0 where the estimate is not finite)."""
        s = self.scale(mean, lower, upper, dt)
        out = ratio * s * np.asarray(mean, dtype=float)
        return np.where(np.isfinite(out), out, 0.0)
