"""The confidence band frame by frame: every member of an ensemble subject stepped together.

:class:`EnsembleStepper` is the streaming counterpart of :func:`nmbc.model.band.estimate_band`:
one :class:`~nmbc.model.emgdriven.ModelStepper` per member (each member's own compiled step on
its own packed state, the geometry loaded once and shared), and per frame the members' mean and
the band of :mod:`nmbc.model.band` (parameter spread and the stored out-of-bag model error, in
quadrature). The per-bin residual quantiles are interpolated to the band's level once, here, so
a frame costs the members' steps plus a few operations per DOF.

Fed the same frames it gives what the offline band gives (``tests/model/test_band_stepper.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from nmbc.errors import ConfigError
from nmbc.model.band import DEFAULT_LEVEL, LevelResidual, _z, check_level

__all__ = ["BandFrame", "EnsembleStepper"]


@dataclass(frozen=True)
class BandFrame:
    """One frame of an ensemble's estimate, N·m per DOF (copies).

    Attributes
    ----------
    mean
        The members' mean torque (what ``torques.sto`` holds offline).
    lower, upper
        The band's bounds.
    members
        ``(n_members, n_dofs)``: each member's torque.
    """

    mean: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    members: np.ndarray

    @property
    def width(self) -> np.ndarray:
        """``upper − lower``, N·m."""
        return self.upper - self.lower


class EnsembleStepper:
    """Every member of an ensemble subject one frame at a time, with the band.

    Parameters
    ----------
    subject
        A :class:`~nmbc.model.subject.Subject`; one without ``[ensemble]`` is an ensemble of one
        (its band is its stored model error, if any, else zero width).
    level
        Central interval of the band, in (0, 1).
    min_dt
        As :class:`~nmbc.model.emgdriven.ModelStepper`.
    """

    def __init__(self, subject: Any, level: float = DEFAULT_LEVEL, min_dt: float = 5e-4) -> None:
        from nmbc.model.emgdriven import EmgDrivenModel, ModelStepper

        self.level = check_level(level)
        self._z = _z(self.level)
        geometry = None
        self.steppers: list[ModelStepper] = []
        for member in subject.members():
            model = EmgDrivenModel(member, geometry=geometry)
            geometry = model.geometry  # loaded once, shared by every member
            self.steppers.append(ModelStepper(model, min_dt=min_dt))
        first = self.steppers[0]
        for s in self.steppers[1:]:
            if (s.channel_names, s.coordinate_names, s.dof_names) != (
                first.channel_names, first.coordinate_names, first.dof_names,
            ):  # fmt: skip
                raise ConfigError(
                    f"subject '{subject.name}': its members differ in channels, coordinates or "
                    "DOFs; an ensemble shares them"
                )
        ens = subject.ensemble
        residual = ens.residual if ens is not None else {}
        self._residual = [
            LevelResidual.at_level(residual[d], self.level) if d in (residual or {}) else None
            for d in first.dof_names
        ]
        self._members = np.zeros((len(self.steppers), len(first.dof_names)))

    @property
    def n_members(self) -> int:
        """Parameter sets stepped per frame."""
        return len(self.steppers)

    @property
    def channel_names(self) -> tuple[str, ...]:
        """Order of ``excitations``."""
        return self.steppers[0].channel_names

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """Order of ``angles``."""
        return self.steppers[0].coordinate_names

    @property
    def dof_names(self) -> tuple[str, ...]:
        """Order of the returned torques."""
        return self.steppers[0].dof_names

    @property
    def time(self) -> float:
        """Committed time, s."""
        return self.steppers[0].time

    def step(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> BandFrame:
        """Advance every member one frame (committed) and return the mean and the band.

        Arguments as :meth:`nmbc.model.emgdriven.ModelStepper.step`. A member whose torque is
        not finite makes the mean and the band not finite (the runtime's safety monitor treats
        a non-finite estimate as a fault): no member is silently dropped.
        """
        T = self._members
        for i, s in enumerate(self.steppers):
            T[i] = s.step(excitations, angles, dt)
        n = T.shape[0]
        mean = T.mean(axis=0)
        h = self._z * T.std(axis=0, ddof=1) if n > 1 else np.zeros_like(mean)
        lower, upper = mean - h, mean + h
        for j, res in enumerate(self._residual):
            if res is None or not math.isfinite(mean[j]):
                continue
            b = int(np.searchsorted(res.edges, mean[j], side="right"))
            lower[j] = mean[j] + res.mid[b] - math.sqrt(res.a_lo[b] ** 2 + h[j] ** 2)
            upper[j] = mean[j] + res.mid[b] + math.sqrt(res.a_hi[b] ** 2 + h[j] ** 2)
        return BandFrame(mean=mean, lower=lower, upper=upper, members=T.copy())
