"""The EMG-driven model: EMG envelopes and joint angles in, joint torques out.

Pipeline (Methods II-A): envelopes → excitations (÷ MVC peak per channel, channel → muscle mean;
muscles without EMG: a constant or a synergy of channels, ``[excitations]`` of the subject)
→ activations (Appendix A, optional delay and neural recursion) → geometry (muscle-tendon
lengths and moment arms from the joint angles) → Hill-type muscle-tendon units (Appendices B–C)
→ joint torques ``τ_j = Σ_i F_i r_ij`` over the muscles listed for DOF ``j``.

Joint stiffness
---------------
``K_j = −∂τ_j/∂θ_j`` at fixed activation (N·m/rad, positive when the muscles resist a
displacement), with moment arms ``r = −∂L/∂θ``::

    K_j = Σ_i ( k_i r_ij² − F_i ∂r_ij/∂θ_j )

``k_i`` is each unit's quasi-static stiffness along its line of action (fibre and tendon in
series, fibre velocity held); ``∂r/∂θ`` comes from the geometry by a central difference
(±1e-4 rad). Only the diagonal (a DOF's own angle) is computed.

Geometry
--------
The model needs an object with ``muscle_names``, ``coordinate_names`` and ``evaluate(q)``
returning ``lengths (n, m)``, ``moment_arms (n, m, n_coords)`` and ``out_of_range (n, m)``, as
:class:`nmbc.geometry.Geometry` provides (``docs/architecture.md``). The streaming stepper also
uses its ``packed()`` arrays with ``nmbc.geometry.kernels.evaluate_pose`` when they exist.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from nmbc.errors import ConfigError, DataError, EquilibriumError
from nmbc.io.plausibility import check_excitations, check_tendon_slack
from nmbc.io.sto import Table, write_table
from nmbc.io.trial import Signals, Trial
from nmbc.model import _layout as layout
from nmbc.model.subject import Subject, load_subject
from nmbc.muscle import kernels as kern
from nmbc.muscle import mtu
from nmbc.muscle.curves import CurveSet
from nmbc.muscle.mtu import MuscleTendonOptions, MuscleTendonParams, describe_status

__all__ = [
    "EmgDrivenModel",
    "Estimate",
    "GeometryLike",
    "ModelState",
    "ModelStepper",
    "PreparedTrial",
    "StepOutput",
    "estimate",
]

log = logging.getLogger(__name__)

STIFFNESS_STEP = 1e-4  # rad, central difference of moment arms for ∂r/∂θ


class GeometryLike(Protocol):
    """What the model needs from a geometry (``nmbc.geometry.Geometry`` provides it)."""

    muscle_names: tuple[str, ...]
    coordinate_names: tuple[str, ...]

    def evaluate(self, q: np.ndarray) -> Any:  # .lengths, .moment_arms, .out_of_range
        """Lengths and moment arms at poses ``q`` (n_frames, n_coords)."""
        ...


def _load_geometry(path: Path) -> GeometryLike:
    try:
        from nmbc.geometry import Geometry  # type: ignore[attr-defined]
    except ImportError as exc:
        raise ConfigError(
            "this nmbc has no geometry module (nmbc.geometry) to load "
            f"{path}; pass a geometry object to EmgDrivenModel"
        ) from exc
    if not path.is_file():
        raise ConfigError(f"{path}: geometry file not found (the subject's 'geometry' field)")
    return Geometry.load(path)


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


class EmgDrivenModel:
    """A person's EMG-driven musculoskeletal model (subject + geometry + options).

    Parameters
    ----------
    subject
        The subject (or a path to its file).
    geometry
        A geometry object; loaded from the subject's ``geometry`` file when omitted.
    options
        Model options; from the subject's ``[model]`` table when omitted.
    curves
        Force curves; from the options (and the subject's ``[curves]``) when omitted.
    """

    def __init__(
        self,
        subject: Subject | str | PathLike[str],
        geometry: GeometryLike | None = None,
        options: MuscleTendonOptions | None = None,
        curves: CurveSet | None = None,
    ) -> None:
        self.subject = subject if isinstance(subject, Subject) else load_subject(subject)
        self.options = options if options is not None else self.subject.options()
        self.options.validate()
        self.curves = curves if curves is not None else self.subject.curves(self.options)
        self.params = self.subject.params()
        self.params.validate()
        self._geometry = geometry
        self._bind_geometry_names()

    # -- structure ---------------------------------------------------------------------------

    @property
    def geometry(self) -> GeometryLike:
        """The geometry (loaded on first use)."""
        if self._geometry is None:
            self._geometry = _load_geometry(self.subject.geometry_path)
            self._bind_geometry_names()
        return self._geometry

    def _bind_geometry_names(self) -> None:
        geo = self._geometry
        if geo is None:
            return
        gm = tuple(geo.muscle_names)
        gc = tuple(geo.coordinate_names)
        missing = [m for m in self.muscle_names if m not in gm]
        if missing:
            raise ConfigError(
                f"the geometry has no spline for muscle(s) {', '.join(missing)} "
                f"(it has {', '.join(gm)})"
            )
        missing = [d for d in self.dof_names if d not in gc]
        if missing:
            raise ConfigError(
                f"DOF(s) {', '.join(missing)} are not coordinates of the geometry ({', '.join(gc)})"
            )
        self._gidx = np.array([gm.index(m) for m in self.muscle_names], dtype=np.int64)
        self._dof_coord = np.array([gc.index(d) for d in self.dof_names], dtype=np.int64)

    @property
    def muscle_names(self) -> tuple[str, ...]:
        """Muscles, in subject order."""
        return self.subject.muscle_names

    @property
    def dof_names(self) -> tuple[str, ...]:
        """Degrees of freedom (coordinates), in subject order."""
        return self.subject.dof_names

    @property
    def channel_names(self) -> tuple[str, ...]:
        """EMG channels, in subject order."""
        return self.subject.channel_names

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """Joint angles the geometry needs, in its order."""
        return tuple(self.geometry.coordinate_names)

    def _packed(self, stiffness: bool = False):
        opts, sets = self.options.packed(stiffness)
        if self.curves.tendon is not None:
            mtu.option(opts, "tendon_curve", 1)
        elif self.options.tendon_curve == "ceinms":
            raise ConfigError("tendon_curve 'ceinms' needs a tendon spline in the curve set")
        return self.params.packed(), opts, sets, self.curves.packed()

    # -- inputs ------------------------------------------------------------------------------

    def channel_excitations(self, emg: Signals, time: np.ndarray | None = None) -> np.ndarray:
        """Channel excitations ``(n_frames, n_channels)``: envelope ÷ MVC peak.

        Negative samples are set to 0 (``[emg] below_zero = "clip"``, the default) or kept;
        with ``[emg] floor_rise`` set, each channel's running floor is subtracted
        (:func:`nmbc.muscle.kernels.emg_floor`: it follows every drop at once and rises at most
        ``floor_rise`` per second, so a constant offset of the recording is removed from the
        first quiet phase on; its subtraction ramps in over the first
        ``FLOOR_SETTLE_S`` = 0.5 s, before which the floor cannot be known); then samples above 1
        are kept or clipped (``above_one``). The streaming stepper applies the same steps in
        the same order.

        Parameters
        ----------
        emg
            The envelopes (every subject channel).
        time
            Frame times, s (needed only with ``floor_rise``).

        Raises
        ------
        DataError
            If a channel is missing from the trial (named with its file).
        ConfigError
            With ``floor_rise`` set and no ``time``.
        """
        env = emg.select(self.channel_names)
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # checked below
            x = env / self.subject.mvc()[None, :]
        bad = ~np.isfinite(x)
        if bad.any():
            c = int(np.argmax(bad.any(axis=0)))
            raise DataError(
                f"{int(bad[:, c].sum())} non-finite EMG samples",
                emg.source,
                column=self.channel_names[c],
            )
        # Before any clipping: a glitch of 1e308 clipped to 1 (or -1e308 to 0) is still a glitch.
        check_excitations(x, self.channel_names, emg.source, self.subject.mvc())
        settings = self.subject.data.emg
        if settings.below_zero == "clip":
            x = np.maximum(x, 0.0)
        rise = settings.floor_rise
        if rise is not None:
            if time is None or np.shape(time) != (x.shape[0],):
                raise ConfigError(
                    "[emg] floor_rise needs the frame times of the envelopes (time=...)"
                )
            x = x - emg_floor(time, x, float(rise))
        above = x > 1.0
        if above.any():
            counts = {self.channel_names[c]: int(n) for c, n in enumerate(above.sum(0)) if n}
            how = "clipped to 1" if self.subject.data.emg.above_one == "clip" else "kept"
            log.info("excitations above 1 (%s): %s", how, counts)
            if self.subject.data.emg.above_one == "clip":
                x = np.minimum(x, 1.0)
        return x

    def muscle_excitations(self, emg: Signals, time: np.ndarray | None = None) -> np.ndarray:
        """Muscle excitations ``(n_frames, n_muscles)``: the mean of each muscle's channels,
        or its ``[excitations]`` source (a synergy's weighted sum of channel excitations, or a
        constant). ``time`` (s) is needed with ``[emg] floor_rise``."""
        # einsum, not ``@``: a (frames × channels) by (channels × muscles) product is far too
        # small for threaded BLAS, whose threads cost 17–30 ms per walk36 trial (3–5 µs per
        # frame) on a loaded 2-core machine against ≈ 1 ms here (issue 19).
        x = np.einsum("nc,mc->nm", self.channel_excitations(emg, time), self.subject.mixing())
        const = self.subject.constant_excitations()
        return x + const[None, :] if const.any() else x

    def mixing_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """The streaming step's mixing ``(n_muscles, n_inputs)`` and input scales
        ``(n_inputs,)``: the channels (scale ``1 / MVC peak``), then, if a muscle has a
        non-zero constant excitation, one always-on input whose column holds the constants
        (the compiled step feeds it 1)."""
        W = self.subject.mixing()
        inv = 1.0 / self.subject.mvc()
        const = self.subject.constant_excitations()
        if const.any():
            W = np.column_stack([W, const])
            inv = np.append(inv, 1.0)
        return np.ascontiguousarray(W), inv

    def _poses(self, angles: Signals) -> np.ndarray:
        return np.ascontiguousarray(angles.select(self.coordinate_names), dtype=float)

    def kinematics(
        self, angles: Signals, slopes: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Lengths ``(n, m)``, DOF moment arms ``(n, m, n_dofs)``, out-of-range ``(n, m)`` and,
        if ``slopes``, ∂r/∂θ ``(n, m, n_dofs)`` from the geometry at the trial's angles."""
        q = self._poses(angles)
        if not np.all(np.isfinite(q)):
            raise DataError("joint angles contain non-finite values", angles.source)
        geo = self.geometry
        out = geo.evaluate(q)
        lengths = np.asarray(out.lengths)[:, self._gidx]
        check_tendon_slack(
            lengths,
            self.params.tendon_slack_length,
            self.muscle_names,
            str(self.subject.path or ""),
        )
        ma_all = np.asarray(out.moment_arms)[:, self._gidx, :]
        ma = ma_all[:, :, self._dof_coord] * self.subject.dof_mask()[None, :, :]
        oor = np.asarray(out.out_of_range)[:, self._gidx]
        dr = None
        if slopes:
            dr = np.zeros_like(ma)
            for j, c in enumerate(self._dof_coord):
                qp = q.copy()
                qm = q.copy()
                qp[:, c] += STIFFNESS_STEP
                qm[:, c] -= STIFFNESS_STEP
                rp = np.asarray(geo.evaluate(qp).moment_arms)[:, self._gidx, c]
                rm = np.asarray(geo.evaluate(qm).moment_arms)[:, self._gidx, c]
                dr[:, :, j] = (rp - rm) / (2 * STIFFNESS_STEP)
            dr *= self.subject.dof_mask()[None, :, :]
        return lengths, ma, oor, dr

    # -- offline -----------------------------------------------------------------------------

    def estimate(self, trial: Trial, *, stiffness: bool = False, strict: bool = False) -> Estimate:
        """Joint torques and muscle states over a trial.

        Parameters
        ----------
        trial
            EMG envelopes (the subject's channels) and joint angles (the geometry's coordinates).
        stiffness
            Also compute the joint stiffness (three more geometry evaluations per DOF).
        strict
            Raise :class:`EquilibriumError` if any frame fell back to the stiff tendon (by
            default such frames are flagged in ``Estimate.status`` and logged).
        """
        exc = self.muscle_excitations(trial.emg, trial.time)
        lengths, ma, oor, dr = self.kinematics(trial.angles, slopes=stiffness)
        return self.estimate_kinematics(
            trial.time,
            exc,
            lengths,
            ma,
            moment_arm_slopes=dr,
            out_of_range=oor,
            strict=strict,
            trial_name=trial.name,
            stiffness=stiffness,
        )

    def estimate_kinematics(
        self,
        time: np.ndarray,
        excitations: np.ndarray,
        lengths: np.ndarray,
        moment_arms: np.ndarray,
        *,
        moment_arm_slopes: np.ndarray | None = None,
        out_of_range: np.ndarray | None = None,
        strict: bool = False,
        trial_name: str = "",
        stiffness: bool | None = None,
    ) -> Estimate:
        """The model from muscle excitations and precomputed lengths and moment arms.

        Parameters
        ----------
        time
            ``(n,)`` s, strictly increasing.
        excitations
            Muscle excitations ``(n, n_muscles)``.
        lengths
            Muscle-tendon lengths ``(n, n_muscles)`` m.
        moment_arms
            ``(n, n_muscles, n_dofs)`` m, for the subject's DOFs; entries of muscles not listed on
            a DOF are ignored.
        moment_arm_slopes
            ∂r/∂θ, same shape, for the joint stiffness (omit to skip it).
        stiffness
            Compute the MTU (and, with slopes, joint) stiffness; by default when slopes are given.
        """
        # C-contiguous float64: another layout (a column of a table) would compile the kernels
        # a second time.
        t = np.ascontiguousarray(time, dtype=np.float64)
        n, m, d = t.size, len(self.muscle_names), len(self.dof_names)
        exc = _shaped(excitations, (n, m), "excitations")
        lmt = _shaped(lengths, (n, m), "lengths")
        ma = _shaped(moment_arms, (n, m, d), "moment_arms") * self.subject.dof_mask()[None]
        if n > 1 and not np.all(np.diff(t) > 0):
            raise DataError("frame times must be strictly increasing")
        want_k = (moment_arm_slopes is not None) if stiffness is None else stiffness
        P, opts, sets, (bx, cf, sz) = self._packed(stiffness=want_k)
        U = np.ascontiguousarray(exc.T)
        A = np.empty_like(U)
        kern.activations(t, U, P, mtu.option(opts, "activation"), A)
        L = np.ascontiguousarray(lmt.T)
        outs = [np.empty_like(L) for _ in range(6)]
        status = np.zeros(L.shape, dtype=np.int64)
        kern.estimate_muscles(t, L, A, P, opts, sets, bx, cf, sz, *outs, status)
        force, length, velocity, strain, penn, kmtu = (o.T for o in outs)
        status = status.T
        torque = np.einsum("nm,nmd->nd", force, ma)
        jstiff = None
        if want_k and moment_arm_slopes is not None:
            dr = _shaped(moment_arm_slopes, (n, m, d), "moment_arm_slopes")
            dr = dr * self.subject.dof_mask()[None]
            jstiff = np.einsum("nm,nmd->nd", kmtu, ma**2) - np.einsum("nm,nmd->nd", force, dr)
        n_failed = int(np.any(status != 0, axis=1).sum())
        if n_failed:
            msg = (
                f"{n_failed} of {n} frames had a failed or invalid muscle "
                f"({_failure_summary(status, self.muscle_names)})"
            )
            if strict:
                raise EquilibriumError(msg)
            log.warning("%s; flagged in Estimate.status", msg)

        def sig(values, names, what):
            return Signals(tuple(names), np.ascontiguousarray(values), what)

        mn, dn = self.muscle_names, self.dof_names
        return Estimate(
            time=t,
            torques=sig(torque, dn, "torques"),
            forces=sig(force, mn, "muscle forces"),
            activations=sig(A.T, mn, "activations"),
            excitations=sig(exc, mn, "excitations"),
            fiber_lengths=sig(length, mn, "fibre lengths"),
            fiber_velocities=sig(velocity, mn, "fibre velocities"),
            tendon_strains=sig(strain, mn, "tendon strains"),
            pennation=sig(penn, mn, "pennation angles"),
            mtu_stiffness=sig(kmtu, mn, "MTU stiffness") if want_k else None,
            joint_stiffness=None if jstiff is None else sig(jstiff, dn, "joint stiffness"),
            status=status,
            out_of_range=out_of_range,
            subject=self.subject.name,
            trial=trial_name,
            options=_options_record(self.options),
        )

    # -- calibration support -----------------------------------------------------------------

    def prepare(self, trial: Trial, stiffness: bool = False) -> PreparedTrial:
        """Excitations, lengths and moment arms of a trial, computed once (see :meth:`forces`)."""
        exc = self.muscle_excitations(trial.emg, trial.time)
        lengths, ma, oor, dr = self.kinematics(trial.angles, slopes=stiffness)
        tq = None
        if trial.torques is not None:
            tq = np.full((trial.n_frames, len(self.dof_names)), np.nan)
            for j, dof in enumerate(self.dof_names):
                if dof in trial.torques:
                    tq[:, j] = trial.torques[dof]
        return PreparedTrial(
            name=trial.name,
            time=np.ascontiguousarray(trial.time, dtype=float),
            excitations=np.ascontiguousarray(exc.T),
            lengths=np.ascontiguousarray(lengths.T),
            moment_arms=np.ascontiguousarray(np.transpose(ma, (1, 0, 2))),
            moment_arm_slopes=None
            if dr is None
            else np.ascontiguousarray(np.transpose(dr, (1, 0, 2))),
            torques=tq,
            out_of_range=oor,
            dof_names=self.dof_names,
        )

    def forces(
        self,
        prepared: PreparedTrial,
        params: MuscleTendonParams | None = None,
        muscles: Sequence[int] | None = None,
        out: np.ndarray | None = None,
    ) -> tuple[np.ndarray, int]:
        """Muscle forces ``(n_muscles, n_frames)`` of a prepared trial, recomputing only
        ``muscles`` (indices) into ``out`` when given — what calibration's "fast mode" needs.

        Returns
        -------
        (forces, n_failed)
            ``n_failed`` counts the unit-frames of the recomputed muscles with a non-zero status.
        """
        p = self.params if params is None else params
        P = p.packed()
        _, opts, sets, (bx, cf, sz) = self._packed()
        m_all = prepared.lengths.shape[0]
        if out is None:
            out = np.empty_like(prepared.lengths)
        idx = range(m_all) if muscles is None else muscles
        t = prepared.time
        n = t.size
        act = np.empty(n)
        scratch = [np.empty(n) for _ in range(5)]
        status = np.zeros(n, dtype=np.int64)
        n_bad = 0
        mode = mtu.option(opts, "activation")
        # CEINMS-RT's velocity weights depend on the times only: once for all muscles.
        wtab = mtu.velocity_weights(t, opts)
        for i in idx:
            kern.activation_trajectory(
                t, prepared.excitations[i], *mtu.activation_parameters(P, i), mode, act
            )
            n_bad += kern.muscle_trajectory(
                t, prepared.lengths[i], act, np.ascontiguousarray(P[:, i]), opts, sets, bx, cf, sz,
                wtab, np.int64(0), out[i], *scratch, status,
            )  # fmt: skip
        return out, n_bad

    @staticmethod
    def torques(prepared: PreparedTrial, forces: np.ndarray) -> np.ndarray:
        """Joint torques ``(n_frames, n_dofs)`` from muscle forces ``(n_muscles, n_frames)``."""
        return np.einsum("mn,mnd->nd", forces, prepared.moment_arms)

    # -- streaming ---------------------------------------------------------------------------

    def stepper(self, min_dt: float = 5e-4, stiffness: bool = False) -> ModelStepper:
        """A streaming stepper (see :class:`ModelStepper`)."""
        return ModelStepper(self, min_dt=min_dt, stiffness=stiffness)


def emg_floor(time: np.ndarray, excitations: np.ndarray, rise: float) -> np.ndarray:
    """What the running floor subtracts from each column of ``excitations`` ``(n_frames,
    n_channels)`` over ``time`` (s): ``w_n b_n`` with ``b_0 = x_0``, ``b_n = min(x_n, b_{n−1} +
    rise · Δt)`` (``rise`` in excitation per s) and ``w_n = min(1, (t_n − t_0) / 0.5 s)``
    (:func:`nmbc.muscle.kernels.emg_floor`)."""
    x = np.ascontiguousarray(np.asarray(excitations, dtype=float).T)
    t = np.ascontiguousarray(time, dtype=float)
    out = np.empty_like(x)
    for c in range(x.shape[0]):
        kern.emg_floor(t, x[c], rise, out[c])
    return out.T


def _shaped(values, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != shape:
        raise DataError(f"{what} must have shape {shape}, got {arr.shape}")
    return arr


def _failure_summary(status: np.ndarray, names: Sequence[str]) -> str:
    parts = []
    for m, name in enumerate(names):
        bad = status[:, m] != 0
        if bad.any():
            first = int(np.argmax(bad))
            parts.append(
                f"{name}: {int(bad.sum())}, first {describe_status(int(status[first, m]))}"
            )
    return "; ".join(parts[:4]) + ("; ..." if len(parts) > 4 else "")


def _options_record(options: MuscleTendonOptions) -> dict[str, Any]:
    from dataclasses import asdict

    rec = asdict(options)
    rec["bracket"] = list(options.bracket)
    return rec


def estimate(
    subject: Subject | str | PathLike[str],
    trial: Trial,
    geometry: GeometryLike | None = None,
    **kwargs: Any,
) -> Estimate:
    """Shortcut: ``EmgDrivenModel(subject, geometry).estimate(trial, **kwargs)``."""
    return EmgDrivenModel(subject, geometry).estimate(trial, **kwargs)


# ----------------------------------------------------------------------------------------------
# Streaming


@dataclass(frozen=True)
class ModelState:
    """A snapshot of a stepper's committed state (restore it with :meth:`ModelStepper.reset`)."""

    time: float
    muscles: np.ndarray
    ring: np.ndarray
    history_u: np.ndarray
    history_t: np.ndarray
    trace_t: np.ndarray
    trace_l: np.ndarray
    #: ``[emg] floor_rise``: per channel the floor (NaN: not started) and the seconds since start.
    emg_floor: np.ndarray | None = None


@dataclass(frozen=True)
class StepOutput:
    """One frame's outputs (copies).

    Attributes
    ----------
    torques
        ``(n_dofs,)`` N·m.
    forces, activations, excitations, fiber_lengths, fiber_velocities, tendon_strains,
    pennation, mtu_stiffness
        ``(n_muscles,)``.
    status
        ``(n_muscles,)`` status bits.
    n_failed
        Muscles with a non-zero status.
    n_out_of_range
        Muscles whose pose the geometry clamped.
    joint_stiffness
        ``K = −∂τ/∂θ`` per DOF, N·m/rad, from a stepper made with ``stiffness=True``
        (else ``None``).
    """

    torques: np.ndarray
    forces: np.ndarray
    activations: np.ndarray
    excitations: np.ndarray
    fiber_lengths: np.ndarray
    fiber_velocities: np.ndarray
    tendon_strains: np.ndarray
    pennation: np.ndarray
    mtu_stiffness: np.ndarray
    status: np.ndarray
    n_failed: int
    n_out_of_range: int
    joint_stiffness: np.ndarray | None = None


class _PoseGeometry:
    """Per-pose geometry evaluation into preallocated buffers (compiled when available)."""

    def __init__(self, geometry: GeometryLike, n_coords: int) -> None:
        self.geometry = geometry
        self.kernel = None
        self.packed: tuple = ()
        packed = getattr(geometry, "packed", None)
        if callable(packed):
            from nmbc.geometry.kernels import evaluate_pose

            self.kernel = evaluate_pose
            p = packed()
            p = tuple(p) if isinstance(p, tuple | list) else (p,)
            # Writable contiguous copies: the same array types as the geometry's own
            # evaluation, so the compiled (and cached) evaluate_pose is shared.
            self.packed = tuple(np.array(a, order="C") for a in p)
        self.q2 = np.zeros((1, n_coords))
        self.oor = np.zeros(len(geometry.muscle_names), dtype=np.bool_)

    def __call__(self, q: np.ndarray, lengths: np.ndarray, moment_arms: np.ndarray) -> int:
        if self.kernel is not None:
            # With the flags buffer: the signature the offline geometry compiles (one version).
            return int(self.kernel(q, *self.packed, lengths, moment_arms, self.oor))
        self.q2[0] = q
        out = self.geometry.evaluate(self.q2)
        lengths[:] = np.asarray(out.lengths)[0]
        moment_arms[:] = np.asarray(out.moment_arms)[0]
        return int(np.count_nonzero(np.asarray(out.out_of_range)[0]))


class ModelStepper:
    """The model one frame at a time, for the real-time loop.

    ``step(excitations, angles, dt)`` evaluates the geometry at the pose, then activations,
    fibre-tendon equilibria and torques in one compiled call, and commits the new state.
    ``try_step`` computes the same without committing (``commit()`` makes it stick), so inputs
    can be tried out without disturbing the committed state. Replaying a trial through
    ``step`` gives the offline :meth:`EmgDrivenModel.estimate` sample for sample.

    Parameters
    ----------
    model
        The model.
    min_dt
        Smallest frame step expected, s; sizes the excitation history that the
        electromechanical delays read from.
    history_size
        Excitation history samples to hold at least (default: what ``min_dt`` and the longest
        delay need); room for a longer delay that :meth:`swap_subject` may bring.
    stiffness
        Also compute each unit's stiffness (``StepOutput.mtu_stiffness``; NaN otherwise) and
        the joint stiffness (``StepOutput.joint_stiffness``, :meth:`joint_stiffness`; the
        moment-arm slopes take two more geometry evaluations per DOF, in Python).
    """

    def __init__(
        self,
        model: EmgDrivenModel,
        min_dt: float = 5e-4,
        stiffness: bool = False,
        *,
        history_size: int | None = None,
    ) -> None:
        self.model = model
        self._min_dt = float(min_dt)
        geo = model.geometry
        packed = model._packed(stiffness=stiffness)
        self._P, self._opts, self._sets, (self._bx, self._cf, self._sz) = packed
        n_m = len(model.muscle_names)
        n_geo = len(geo.muscle_names)
        n_c = len(geo.coordinate_names)
        n_ch = len(model.channel_names)
        W_in, inv_in = model.mixing_inputs()
        n_in = W_in.shape[1]  # channels (+ an always-on input for constant excitations)
        n_dof = len(model.dof_names)
        self._n_channels = n_ch
        self._n_coords = n_c
        max_delay = float(mtu.parameter_row(self._P, "delay").max())
        size = max(4, math.ceil(max_delay / min_dt) + 3, int(history_size or 0))
        nb = self._bx.shape[1]
        emg = model.subject.data.emg
        clip = (1 if emg.below_zero == "clip" else 0) | (2 if emg.above_one == "clip" else 0)
        if emg.floor_rise is not None:
            clip |= 4
        # Every block lives in one float and one int buffer (nmbc.model._layout); the
        # attributes below are views on them.
        sizes = np.zeros((), dtype=layout.SIZES)[()]
        for name, value in (
            ("muscles", n_m), ("inputs", n_in), ("dofs", n_dof), ("history", size),
            ("breaks", nb), ("geometry_muscles", n_geo), ("coordinates", n_c),
            ("params", self._P.shape[0]), ("settings", self._sets.shape[0]),
            ("options", self._opts.shape[0]), *(
                (k, v) for k, v in mtu.stream_sizes().items()
                if k in ("state_rows", "out_rows", "ring", "trace")
            ),
        ):  # fmt: skip
            sizes[name] = value
        self._bind(*layout.allocate(sizes))
        buf = self._buf
        for name, value in (
            ("inv_mvc", inv_in), ("weights", W_in), ("params", self._P),
            ("settings", self._sets), ("curve_x", self._bx), ("curve_coeffs", self._cf),
            ("options", self._opts), ("curve_sizes", self._sz),
            ("geometry_index", model._gidx), ("dof_coord", model._dof_coord),
            ("dof_mask", model.subject.dof_mask()), ("clip", clip),
        ):  # fmt: skip
            block = getattr(buf, name)
            if np.ndim(value) and np.shape(value) != block.shape:
                raise ConfigError(  # a packing bug, never the user's input
                    f"model buffer {name}: shape {np.shape(value)}, layout {block.shape}"
                )
            block[...] = value
        self._floor_on = emg.floor_rise is not None
        self._floor[0] = np.nan  # no committed frame yet: the first one starts the floor
        self._floor[2] = 0.0 if emg.floor_rise is None else float(emg.floor_rise)
        self._pose = _PoseGeometry(geo, n_c)
        self._oor = np.zeros(n_geo, dtype=np.bool_)
        self._fused = None
        if self._pose.kernel is not None and len(self._pose.packed) == 5:
            from nmbc.model import _kernels as mk

            if mk.evaluate_pose is self._pose.kernel:
                self._fused = mk._frame
        self._stiffness = stiffness
        self._q_last = np.zeros(n_c)
        self._Lk = np.zeros(n_geo)
        self._Rp = np.zeros((n_geo, n_c))
        self._Rm = np.zeros((n_geo, n_c))
        self._time = 0.0
        self._pending: float | None = None
        self.n_out_of_range = 0

    def _bind(self, F: np.ndarray, I: np.ndarray) -> None:  # noqa: E741
        """Make ``F``/``I`` this stepper's packed buffers and every block attribute a view on
        them (:func:`nmbc.model._layout.views`)."""
        self._F, self._I = F, I
        self._buf = buf = layout.views(F, I)
        self._floor = buf.floor
        self._S = buf.state
        self._S_new = buf.new_state
        self._ring = buf.ring
        self._hist_u = buf.hist_u
        self._hist_t = buf.hist_t
        self._tr_t = buf.trace_t
        self._tr_l = buf.trace_l
        self._out = buf.out
        self._torque = buf.torques
        self._L = buf.lengths
        self._R = buf.moment_arms

    @property
    def buffer_sizes(self) -> tuple[int, int]:
        """Lengths of the packed float and int buffers (see :meth:`move_buffers`)."""
        return self._F.shape[0], self._I.shape[0]

    def move_buffers(self, floats: np.ndarray, ints: np.ndarray) -> None:
        """Keep the packed state in ``floats``/``ints`` from now on (its contents copied there).

        For steppers stepped together by one compiled call (:class:`~nmbc.model.band_stepper.
        EnsembleStepper` puts every member's buffers back to back in two arrays and passes
        slices of them here). Both must be contiguous 1-D views of :attr:`buffer_sizes`
        (float64 and int64); every method keeps working on them. The block offsets in the
        header are relative to the buffers' start, so they do not change.
        """
        n_f, n_i = self.buffer_sizes
        ok = (
            floats.shape == (n_f,) and ints.shape == (n_i,)
            and floats.dtype == np.float64 and ints.dtype == np.int64
            and floats.flags.c_contiguous and ints.flags.c_contiguous
        )  # fmt: skip
        if not ok:
            raise ConfigError(
                f"move_buffers needs contiguous float64 ({n_f},) and int64 ({n_i},) arrays, got "
                f"{floats.dtype} {floats.shape} and {ints.dtype} {ints.shape}"
            )
        floats[:] = self._F
        ints[:] = self._I
        self._bind(floats, ints)

    @property
    def time(self) -> float:
        """Committed time, s (the sum of committed steps)."""
        return self._time

    @property
    def channel_names(self) -> tuple[str, ...]:
        """Order of ``excitations``."""
        return self.model.channel_names

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """Order of ``angles``."""
        return tuple(self.model.geometry.coordinate_names)

    @property
    def dof_names(self) -> tuple[str, ...]:
        """Order of the returned torques."""
        return self.model.dof_names

    def _run(self, excitations, angles, dt: float, commit: bool) -> int:
        # Contiguous float64 and a float dt: any other layout or type would make numba compile
        # the frame kernel again (seconds) the first time it is seen.
        exc = np.ascontiguousarray(excitations, dtype=np.float64)
        q = np.ascontiguousarray(angles, dtype=np.float64)
        dt = float(dt)
        if exc.shape != (self._n_channels,) or q.shape != (self._n_coords,):
            raise DataError(
                f"step needs {self._n_channels} excitations and {self._n_coords} angles, got "
                f"{exc.shape} and {q.shape}"
            )
        t_now = self._time + dt
        if self._stiffness:
            self._q_last[:] = q
        if self._fused is not None:
            n_bad, n_out = self._fused(q, exc, dt, t_now, *self._pose.packed, self._oor, self._F,
                                       self._I, commit)  # fmt: skip
            self.n_out_of_range = n_out
        else:
            self.n_out_of_range = self._pose(q, self._L, self._R)
            from nmbc.model import _kernels as mk

            n_bad = mk._model_step_packed(exc, dt, t_now, self._F, self._I, commit)
        if commit:
            self._time = t_now
            self._pending = None
        else:
            self._pending = t_now
        return int(n_bad)

    def compiled_parts(self) -> dict[str, Any] | None:
        """The buffers compiled code steps this model on, or ``None`` if it cannot.

        For the runtime's compiled path (``nmbc.runtime._command``), which calls the fused
        frame kernel (``nmbc.model._kernels._frame``) on them itself: ``geometry`` (the
        per-pose kernel's five arrays), ``out_of_range``, ``floats`` and ``ints`` (the packed
        model state, :mod:`nmbc.model._layout`), ``torques`` (the view of ``floats`` the frame
        writes its joint torques to, N·m), ``time`` (s, committed so far) and
        ``write_back(time)`` to hand the committed time back afterwards. ``None`` without the
        fused kernel or with the stiffness output (it needs the previous pose, kept in Python).
        """
        if self._fused is None or self._stiffness:
            return None

        def write_back(time: float) -> None:
            self._time = float(time)
            self._pending = None

        return {
            "geometry": tuple(self._pose.packed),
            "out_of_range": self._oor,
            "floats": self._F,
            "ints": self._I,
            "torques": self._buf.torques,
            "time": self._time,
            "write_back": write_back,
        }

    def step(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> np.ndarray:
        """Advance one frame and commit; returns the joint torques ``(n_dofs,)`` N·m (a copy).

        ``excitations`` are channel envelopes (normalised by the subject's MVC peaks here),
        ``angles`` the geometry's coordinates in rad, ``dt`` the time since the last frame in s.
        A failed muscle is flagged in :meth:`last`; its force is the stiff-tendon fallback (or
        NaN for invalid input, which makes the torque NaN).
        """
        self._run(excitations, angles, dt, True)
        return self._torque.copy()

    def try_step(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> StepOutput:
        """Compute a frame without committing it (see :meth:`commit`)."""
        n_bad = self._run(excitations, angles, dt, False)
        return self.last(n_bad)

    def commit(self) -> None:
        """Commit the frame computed by the last :meth:`try_step`."""
        if self._pending is None:
            raise ConfigError("commit() needs a try_step() first")
        kern.commit(
            self._S, self._S_new, self._ring, self._hist_u, self._hist_t, self._tr_t, self._tr_l,
            self._pending, self._out, mtu.option(self._opts, "ceinms") == 1,
        )  # fmt: skip
        if self._floor_on:
            self._floor[0] = self._floor[1]
            self._floor[4] = self._floor[5]
        self._time = self._pending
        self._pending = None

    def last(self, n_failed: int | None = None) -> StepOutput:
        """Outputs of the last computed frame (copies)."""
        o = self._out
        status = mtu.output_row(o, "status").astype(np.int64)
        return StepOutput(
            torques=self._torque.copy(),
            forces=mtu.output_row(o, "force").copy(),
            activations=mtu.output_row(o, "activation").copy(),
            excitations=mtu.output_row(o, "excitation").copy(),
            fiber_lengths=mtu.output_row(o, "fiber_length").copy(),
            fiber_velocities=mtu.output_row(o, "fiber_velocity").copy(),
            tendon_strains=mtu.output_row(o, "tendon_strain").copy(),
            pennation=mtu.output_row(o, "pennation_angle").copy(),
            mtu_stiffness=mtu.output_row(o, "stiffness").copy(),
            status=status,
            n_failed=int(np.count_nonzero(status)) if n_failed is None else n_failed,
            n_out_of_range=self.n_out_of_range,
            joint_stiffness=self.joint_stiffness() if self._stiffness else None,
        )

    def joint_stiffness(self) -> np.ndarray:
        """``K_j = Σ_i (k_i r_ij² − F_i ∂r_ij/∂θ_j)`` of the last computed frame, N·m/rad.

        As :meth:`EmgDrivenModel.estimate` with ``stiffness=True``: ∂r/∂θ by a central
        difference (±``STIFFNESS_STEP``) of the geometry's moment arms at the frame's pose.
        """
        if not self._stiffness:
            raise ConfigError("joint_stiffness() needs a stepper made with stiffness=True")
        model = self.model
        gidx = model._gidx
        mask = model.subject.dof_mask()
        o = self._out
        force = mtu.output_row(o, "force")
        k = mtu.output_row(o, "stiffness")
        out = np.empty(len(model.dof_names))
        for j, c in enumerate(model._dof_coord):
            q = self._q_last.copy()
            q[c] += STIFFNESS_STEP
            self._pose(q, self._Lk, self._Rp)
            q[c] -= 2 * STIFFNESS_STEP
            self._pose(q, self._Lk, self._Rm)
            dr = (self._Rp[gidx, c] - self._Rm[gidx, c]) / (2 * STIFFNESS_STEP)
            r = self._R[gidx, c]
            m = mask[:, j]
            out[j] = np.sum((k * r * r - force * dr)[m])
        return out

    #: Blocks of the packed buffers that hold parameters (copied by :meth:`swap_subject`).
    _PARAM_F = ("inv_mvc", "weights", "params", "settings", "curve_x", "curve_coeffs")
    _PARAM_I = ("options", "curve_sizes", "clip")
    #: Blocks that must agree between the two models (same muscles, DOFs and geometry rows).
    _SAME_I = ("geometry_index", "dof_coord", "dof_mask")

    def prepare_swap(self, model: EmgDrivenModel) -> ModelStepper:
        """Check ``model`` against this stepper and pack its parameters, for
        :meth:`swap_subject` (the part that allocates and packs: milliseconds, so a real-time
        loop calls this outside its tick and only the copy in its tick).

        Returns a stepper of ``model`` shaped like this one (its buffers hold the new
        parameters). Raises as :meth:`swap_subject`.
        """
        new = ModelStepper(model, min_dt=self._min_dt, stiffness=self._stiffness,
                           history_size=self._hist_t.shape[0])  # fmt: skip
        self._check_swap(new)
        return new

    def swap_subject(self, model: EmgDrivenModel | ModelStepper) -> None:
        """Run on ``model``'s parameters from the next frame on (a hot swap, at a frame boundary).

        ``model`` is the new :class:`EmgDrivenModel`, or what :meth:`prepare_swap` returned for
        it (then the swap is only a copy of the parameter blocks: microseconds).

        ``model`` must have the same muscles, EMG channels, DOFs and geometry coordinates (a
        recalibration of the same subject) and the same model options (tendon, activation
        mode, CEINMS switches). Its parameters are written into this stepper's own buffers,
        in place, so the compiled runtime path (:meth:`compiled_parts`) keeps stepping the
        same arrays.

        State-carry rule
        ----------------
        * kept: the committed time, the excitation history the electromechanical delays read
          (muscle excitations do not depend on the calibrated parameters) and the EMG floor;
        * restarted, as at a stepper's first frame: the muscle states (neural recursion seeded
          with the current excitation, i.e. at steady state; the fibre length solved at the
          new parameters' equilibrium without a previous length, so no velocity spike from a
          fibre length that belonged to the old optimal and tendon slack lengths) and the
          CEINMS fibre-length trace.

        So the frame after the swap equals a new stepper of ``model`` that holds the old
        stepper's excitation history and floor (``reset`` with them and zero muscle state),
        and the output converges to that of a stepper of ``model`` fed the whole history as
        the recursion and fibre-velocity memories fade (exponentially; the rate depends on
        the new parameters: below 1e-6 of the peak torque 0.5 s after the swap on the tests'
        synthetic walking, 1e-4 to 1e-8 of the peak 1 s after on walk36 with calibrated
        subjects). The first frames after the swap are a transient: on walk36 mid-stance they
        differ from that history-fed stepper by 30-40 % of the peak torque at the swap, ~7 %
        10 frames later, <1 % after 0.5 s (3.6 % at the swap on the synthetic walking),
        besides what the parameters themselves change. A runtime must re-base its
        estimate-jump check at a swap, prefer a low-torque phase (swing) for it, and rely on
        the command's rate limit (docs/online-calibration.md). Rescaling the fibre state by
        the ratio of optimal fibre lengths instead of restarting it was tried: a larger
        transient (59 % at the swap on walk36).

        Raises
        ------
        ConfigError
            A frame was tried and not committed (not at a frame boundary), or the models
            differ in structure or options (named), or ``model``'s delays need more excitation
            history than this stepper holds (build it with a larger ``history_size``).
        """
        if self._pending is not None:
            raise ConfigError(
                "swap_subject() between try_step() and commit(): not at a frame boundary"
            )
        if isinstance(model, ModelStepper):
            new = model
            self._check_swap(new)  # cheap: names and small integer blocks
        else:
            new = self.prepare_swap(model)
        if new is not self:
            self._apply_swap(new)

    def _check_swap(self, new: ModelStepper) -> None:
        model = new.model
        for what, a, b in (
            ("muscles", self.model.muscle_names, model.muscle_names),
            ("EMG channels", self.model.channel_names, model.channel_names),
            ("DOFs", self.model.dof_names, model.dof_names),
            ("coordinates", self.coordinate_names, new.coordinate_names),
        ):
            if tuple(a) != tuple(b):
                raise ConfigError(
                    f"swap_subject: the new subject's {what} ({', '.join(b)}) differ from the "
                    f"running model's ({', '.join(a)})"
                )
        if new._hist_t.shape != self._hist_t.shape:
            raise ConfigError(
                f"swap_subject: the new subject's delays need {new._hist_t.shape[0]} excitation "
                f"history samples, the running stepper holds {self._hist_t.shape[0]} (build it "
                "with a larger history_size)"
            )
        names = ("tendon", "tendon_curve", "ceinms", "activation", "stiffness")
        for k, name in enumerate(names):
            if int(new._opts[k]) != int(self._opts[k]):
                raise ConfigError(
                    f"swap_subject: model option '{name}' differs ({int(self._opts[k])} running, "
                    f"{int(new._opts[k])} new): swaps keep the model's options"
                )
        for key in self._PARAM_F + self._PARAM_I + self._SAME_I:
            if getattr(self._buf, key).shape != getattr(new._buf, key).shape:
                raise ConfigError(f"swap_subject: packed block {key} has another shape")
        for key in self._SAME_I:
            if not np.array_equal(getattr(self._buf, key), getattr(new._buf, key)):
                raise ConfigError("swap_subject: the DOF-muscle map or geometry rows differ")

    def _apply_swap(self, new: ModelStepper) -> None:
        model = new.model
        for key in self._PARAM_F + self._PARAM_I:
            getattr(self._buf, key)[...] = getattr(new._buf, key)
        self._floor[2] = new._floor[2]
        self._floor_on = new._floor_on
        self._P, self._opts, self._sets = new._P, new._opts, new._sets
        self._bx, self._cf, self._sz = new._bx, new._cf, new._sz
        # The state-carry rule: muscle states and the trace restart; history and floor stay.
        self._S[...] = 0.0
        self._S_new[...] = 0.0
        self._tr_t[...] = 0.0
        self._tr_l[...] = 0.0
        mtu.ring_counter(self._ring, "trace_count", 0)
        self.model = model

    @property
    def state(self) -> ModelState:
        """The committed state (a copy)."""
        return ModelState(
            self._time, self._S.copy(), self._ring.copy(), self._hist_u.copy(),
            self._hist_t.copy(), self._tr_t.copy(), self._tr_l.copy(),
            self._floor[[0, 4]].copy(),
        )  # fmt: skip

    def reset(self, state: ModelState | None = None) -> None:
        """Back to rest (no history), or to a saved :attr:`state`."""
        if state is None:
            for a in (self._S, self._ring, self._hist_u, self._hist_t, self._tr_t, self._tr_l):
                a[...] = 0
            self._floor[0] = np.nan
            self._floor[4] = 0.0
            self._time = 0.0
        else:
            self._S[...] = state.muscles
            self._ring[...] = state.ring
            self._hist_u[...] = state.history_u
            self._hist_t[...] = state.history_t
            self._tr_t[...] = state.trace_t
            self._tr_l[...] = state.trace_l
            if state.emg_floor is None:
                self._floor[0], self._floor[4] = np.nan, 0.0
            else:
                self._floor[[0, 4]] = state.emg_floor
            self._time = state.time
        self._pending = None
