"""What the EMG-driven model returns over a trial and what it prepares for it.

:class:`Estimate` (:meth:`nmbc.model.emgdriven.EmgDrivenModel.estimate`'s outputs, and their
OpenSim ``.sto`` files) and :class:`PreparedTrial` (a trial's excitations and kinematics,
computed once: :meth:`~nmbc.model.emgdriven.EmgDrivenModel.prepare`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from nmbc.io.sto import Table, write_table
from nmbc.io.trial import Signals
from nmbc.muscle.mtu import describe_status

__all__ = ["Estimate", "PreparedTrial"]


@dataclass(frozen=True)
class Estimate:
    """Model outputs over a trial.

    Attributes
    ----------
    time
        Frame times, s.
    torques
        Joint torques per DOF, N·m.
    forces, activations, excitations, fiber_lengths, fiber_velocities, tendon_strains,
    pennation, mtu_stiffness
        Per muscle: N, –, –, m, m/s, –, rad, N/m (``mtu_stiffness`` is ``None`` unless asked
        for).
    joint_stiffness
        ``K = −∂τ/∂θ`` per DOF, N·m/rad (``None`` unless asked for).
    status
        ``(n_frames, n_muscles)`` status bits (0 = fine; see
        :func:`nmbc.muscle.describe_status`).
    out_of_range
        ``(n_frames, n_muscles)``: the geometry clamped the pose to its fitted range.
    subject, trial
        Names, for the record.
    """

    time: np.ndarray
    torques: Signals
    forces: Signals
    activations: Signals
    excitations: Signals
    fiber_lengths: Signals
    fiber_velocities: Signals
    tendon_strains: Signals
    pennation: Signals
    mtu_stiffness: Signals | None
    joint_stiffness: Signals | None
    status: np.ndarray
    out_of_range: np.ndarray | None = None
    subject: str = ""
    trial: str = ""
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> np.ndarray:
        """Per frame: some muscle's equilibrium failed or its input was invalid."""
        return np.any(self.status != 0, axis=1)

    @property
    def n_failed(self) -> int:
        """Number of frames with a failed muscle."""
        return int(self.failed.sum())

    def failures(self) -> dict[str, dict[str, int]]:
        """Muscle → status name → number of frames."""
        out: dict[str, dict[str, int]] = {}
        for m, name in enumerate(self.forces.names):
            col = self.status[:, m]
            for val in np.unique(col[col != 0]):
                out.setdefault(name, {})[describe_status(int(val))] = int((col == val).sum())
        return out

    def write(self, folder: str | PathLike[str]) -> list[Path]:
        """Write the outputs as OpenSim ``.sto`` files (and ``estimate.json``) into ``folder``."""
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        files = {
            "torques.sto": self.torques,
            "muscle_forces.sto": self.forces,
            "activations.sto": self.activations,
            "excitations.sto": self.excitations,
            "fiber_lengths.sto": self.fiber_lengths,
            "fiber_velocities.sto": self.fiber_velocities,
            "tendon_strains.sto": self.tendon_strains,
            "pennation_angles.sto": self.pennation,
        }
        if self.mtu_stiffness is not None:
            files["mtu_stiffness.sto"] = self.mtu_stiffness
        if self.joint_stiffness is not None:
            files["joint_stiffness.sto"] = self.joint_stiffness
        written = []
        meta = {"subject": self.subject, "trial": self.trial}
        for fname, sig in files.items():
            table = Table(self.time, sig.values, sig.names, title=Path(fname).stem)
            written.append(write_table(out / fname, table, metadata=meta))
        status = Table(self.time, self.status.astype(float), self.forces.names, title="status")
        written.append(write_table(out / "status.sto", status, metadata=meta))
        summary = {
            "subject": self.subject,
            "trial": self.trial,
            "frames": int(self.time.size),
            "failed_frames": self.n_failed,
            "failures": self.failures(),
            "out_of_range_frames": None
            if self.out_of_range is None
            else int(np.any(self.out_of_range, axis=1).sum()),
            "options": self.options,
            "files": [p.name for p in written],
        }
        summary_path = out / "estimate.json"
        summary_path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        written.append(summary_path)
        return written


@dataclass(frozen=True)
class PreparedTrial:
    """A trial reduced to what the muscles need, for repeated evaluation (calibration).

    Arrays are muscle-major and contiguous so one muscle's trajectory can be recomputed alone.

    Attributes
    ----------
    name
        Trial name.
    time
        ``(n_frames,)`` s.
    excitations
        ``(n_muscles, n_frames)``, normalised and mixed (before delay and recursion).
    lengths
        ``(n_muscles, n_frames)`` m.
    moment_arms
        ``(n_muscles, n_frames, n_dofs)`` m, zero where a muscle does not count on a DOF.
    moment_arm_slopes
        Same shape, ∂r/∂θ of each DOF's own angle (m/rad), or ``None``.
    torques
        Inverse-dynamics torques ``(n_frames, n_dofs)`` N·m, ``None`` if the trial has none
        (NaN for a DOF the trial lacks).
    out_of_range
        ``(n_frames, n_muscles)`` or ``None``.
    dof_names
        DOF order of the last axis.
    """

    name: str
    time: np.ndarray
    excitations: np.ndarray
    lengths: np.ndarray
    moment_arms: np.ndarray
    moment_arm_slopes: np.ndarray | None
    torques: np.ndarray | None
    out_of_range: np.ndarray | None
    dof_names: tuple[str, ...]
