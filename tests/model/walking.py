"""Synthetic walking for the shipped generic subject, and a small ensemble of it (shared by
tests/model/test_band_stepper.py and the runtime's band and online-calibration session tests)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nmbc.model.band import fit_residual
from nmbc.model.subject import Subject, ensemble_subject
from nmbc.virtual.person import generic_subject


def leg_walking(
    channels: Sequence[str], coords: Sequence[str], t: np.ndarray, seed: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Envelopes ``(n, channels)`` and angles ``(n, coords)`` in rad of a 1.1 s gait cycle at
    the times ``t`` (s, cycle phase from ``t[0]``); the left side half a cycle behind. With a
    ``seed``, envelopes get a little noise (real envelopes never repeat a value exactly)."""
    ph = 2 * np.pi * (t - t[0]) / 1.1
    q = np.empty((t.size, len(coords)))
    for j, c in enumerate(coords):
        shift = 0.0 if c.endswith("_r") else np.pi
        q[:, j] = np.radians((-30 + 25 * np.cos(ph + shift)) if "knee" in c
                             else (5 + 12 * np.sin(ph + shift)))  # fmt: skip
    env = np.array([0.05 + 0.5 * np.clip(np.sin(ph + 0.4 * k), 0, None) ** 2
                    for k in range(len(channels))]).T  # fmt: skip
    if seed is not None:
        env += np.random.default_rng(seed).uniform(0.0, 1e-4, env.shape)
    return env, q


def _member(base: Subject, strength: float, delay: float) -> Subject:
    raw = base.data.model_dump(exclude_none=True)
    for name in ("soleus_r", "med_gas_r", "soleus_l"):
        raw["muscles"][name]["strength"] = strength
    raw["muscles"]["tib_ant_r"]["delay"] = delay
    return Subject.from_dict(raw, base.path)


def generic_ensemble() -> Subject:
    """Three members of the shipped generic subject (strengths, a delay) with a stored model
    error on the right ankle."""
    g = generic_subject()
    members = [_member(g, 1.0, 0.0), _member(g, 1.25, 0.02), _member(g, 0.8, 0.01)]
    rng = np.random.default_rng(3)
    pred = rng.uniform(-80.0, 10.0, 2000)
    res = {"ankle_angle_r": fit_residual(pred, rng.normal(2.0 + 0.05 * pred, 4.0))}
    return ensemble_subject(members, seeds=[0, 1, 2], method="test", residual=res)
