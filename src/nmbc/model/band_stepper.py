"""The confidence band frame by frame: every member of an ensemble subject stepped together.

:class:`EnsembleStepper` is the streaming counterpart of :func:`nmbc.model.band.estimate_band`:
one :class:`~nmbc.model.stepper.ModelStepper` per member (the geometry loaded once and
shared), and per frame the members' mean and the band of :mod:`nmbc.model.band` (parameter
spread and the stored out-of-bag model error, in quadrature). The per-bin residual quantiles
are interpolated to the band's level once, here.

A frame is ONE compiled call (:func:`nmbc.model._kernels._ensemble_frame`): the members' packed
buffers lie back to back in one float and one int array (each member's stepper keeps working
on its slice, :meth:`~nmbc.model.stepper.ModelStepper.move_buffers`; members differ in
history length when their delays differ), located by a :data:`~nmbc.model._kernels.
MEMBER_SLICE` table; the pose is evaluated once for every member; the mean and the band are
computed in the same call. :meth:`EnsembleStepper.step_each` is the same frame member by member
from Python (the reference the tests compare with, and the path for a geometry without the
compiled per-pose kernel).

Fed the same frames it gives what the offline band gives (``tests/model/test_band_stepper.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from nmbc.errors import ConfigError, DataError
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
        As :class:`~nmbc.model.stepper.ModelStepper`.
    """

    def __init__(self, subject: Any, level: float = DEFAULT_LEVEL, min_dt: float = 5e-4) -> None:
        from nmbc.model import _kernels as mk
        from nmbc.model.emgdriven import EmgDrivenModel
        from nmbc.model.stepper import ModelStepper

        self.level = check_level(level)
        self._z = _z(self.level)
        geometry = None
        self._steppers: list[ModelStepper] = []
        for member in subject.members():
            model = EmgDrivenModel(member, geometry=geometry)
            geometry = model.geometry  # loaded once, shared by every member
            self._steppers.append(ModelStepper(model, min_dt=min_dt))
        first = self._steppers[0]
        for s in self._steppers[1:]:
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
        self._members = np.zeros((len(self._steppers), len(first.dof_names)))
        self._n_channels = len(first.channel_names)
        self._n_coords = len(first.coordinate_names)
        self._pack(mk)

    def _pack(self, mk: Any) -> None:
        """Move every member's packed buffers into two shared arrays; set up the compiled frame
        (or leave ``_kernel`` None when it cannot run: see :meth:`step_each`)."""
        steppers = self._steppers
        n, n_dof = len(steppers), len(self.dof_names)
        sizes = [s.buffer_sizes for s in steppers]
        table = np.zeros(n, dtype=mk.MEMBER_SLICE)
        f_stop = np.cumsum([f for f, _ in sizes])
        i_stop = np.cumsum([i for _, i in sizes])
        table["f_stop"], table["i_stop"] = f_stop, i_stop
        table["f_start"] = f_stop - [f for f, _ in sizes]
        table["i_start"] = i_stop - [i for _, i in sizes]
        self._fb = np.zeros(int(f_stop[-1]))
        self._ib = np.zeros(int(i_stop[-1]), dtype=np.int64)
        for s, row in zip(steppers, table, strict=True):
            s.move_buffers(self._fb[row["f_start"] : row["f_stop"]],
                           self._ib[row["i_start"] : row["i_stop"]])  # fmt: skip
        self._table = table
        n_rows = max([1] + [r.mid.size for r in self._residual if r is not None])
        residual = np.zeros((n_dof, n_rows), dtype=mk.RESIDUAL_BIN)
        residual["upper_edge"] = np.inf
        band = np.zeros(n_dof, dtype=mk.BAND_DOF)
        for j, res in enumerate(self._residual):
            if res is None:
                continue
            nb = res.mid.size
            band[j]["n_bins"] = nb
            residual[j, : nb - 1]["upper_edge"] = res.edges
            residual[j, :nb]["mid"] = res.mid
            residual[j, :nb]["a_lo"] = res.a_lo
            residual[j, :nb]["a_hi"] = res.a_hi
        self._residual_bins = residual
        self._band = band
        self._kernel = None
        # One pose evaluation serves every member only if they share the geometry (the
        # lengths and moment-arm blocks then have the same rows; the fused frame kernel exists).
        first = steppers[0]
        shared = all(
            s._fused is not None and s._pose.geometry is first._pose.geometry for s in steppers
        )
        if shared:
            self._kernel = mk._ensemble_frame
            self._geometry = tuple(first._pose.packed)
            self._oor = np.zeros_like(first._oor)

    @property
    def steppers(self) -> list[Any]:
        """Every member's :class:`~nmbc.model.stepper.ModelStepper` (their packed state lives
        in this stepper's shared arrays; their committed times are brought up to date here,
        not at every compiled frame)."""
        if self._kernel is not None:
            for s, t in zip(self._steppers, self._table["time"].tolist(), strict=True):
                s._time = t
        return self._steppers

    @property
    def n_members(self) -> int:
        """Parameter sets stepped per frame."""
        return len(self._steppers)

    @property
    def channel_names(self) -> tuple[str, ...]:
        """Order of ``excitations``."""
        return self._steppers[0].channel_names

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """Order of ``angles``."""
        return self._steppers[0].coordinate_names

    @property
    def dof_names(self) -> tuple[str, ...]:
        """Order of the returned torques."""
        return self._steppers[0].dof_names

    @property
    def time(self) -> float:
        """Committed time, s."""
        return self.steppers[0].time

    @property
    def compiled(self) -> bool:
        """Whether :meth:`step` is the one compiled call (else it is :meth:`step_each`)."""
        return self._kernel is not None

    def step(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> BandFrame:
        """Advance every member one frame (committed) and return the mean and the band.

        Arguments as :meth:`nmbc.model.stepper.ModelStepper.step`. A member whose torque is
        not finite makes the mean and the band not finite (the runtime's safety monitor treats
        a non-finite estimate as a fault): no member is silently dropped.
        """
        if self._kernel is None:
            return self.step_each(excitations, angles, dt)
        exc, q = self._inputs(excitations, angles)
        self._run(self._fb, self._ib, self._table, exc, q, float(dt))
        b = self._band
        return BandFrame(mean=b["mean"].copy(), lower=b["lower"].copy(),
                         upper=b["upper"].copy(), members=self._members.copy())  # fmt: skip

    def _inputs(self, excitations: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, ...]:
        # Contiguous float64: another layout would compile the kernel again (seconds).
        exc = np.ascontiguousarray(excitations, dtype=np.float64)
        q = np.ascontiguousarray(angles, dtype=np.float64)
        n_ch, n_c = self._n_channels, self._n_coords
        if exc.shape != (n_ch,) or q.shape != (n_c,):
            raise DataError(
                f"step needs {n_ch} excitations and {n_c} angles, got {exc.shape} and {q.shape}"
            )
        return exc, q

    def _run(self, fb: np.ndarray, ib: np.ndarray, table: np.ndarray, exc: np.ndarray,
             q: np.ndarray, dt: float) -> None:  # fmt: skip
        g = self._geometry
        self._kernel(q, exc, dt, g[0], g[1], g[2], g[3], g[4], self._oor, fb, ib, table,
                     self._z, self._residual_bins, self._band, self._members)  # fmt: skip

    def warm_up(self) -> None:
        """Compile (or load) the frame kernel by stepping scratch copies of the members' state
        (the real state is untouched)."""
        if self._kernel is None:
            for s in self._steppers:
                s.try_step(np.zeros(len(s.channel_names)), np.zeros(len(s.coordinate_names)), 0.01)
            return
        band, members = self._band.copy(), self._members.copy()
        exc, q = self._inputs(np.zeros(len(self.channel_names)),
                              np.zeros(len(self.coordinate_names)))  # fmt: skip
        self._run(self._fb.copy(), self._ib.copy(), self._table.copy(), exc, q, 0.01)
        self._band[...], self._members[...] = band, members

    def step_each(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> BandFrame:
        """:meth:`step` member by member from Python (each member's own compiled frame), the
        band in numpy: the reference for the compiled frame, and its fallback."""
        T = self._members
        for i, s in enumerate(self.steppers):  # (their times synced from the compiled frames)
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
        if self._kernel is not None:
            for s, row in zip(self._steppers, self._table, strict=True):
                row["time"] = s.time  # the compiled frame continues from here
        return BandFrame(mean=mean, lower=lower, upper=upper, members=T.copy())
