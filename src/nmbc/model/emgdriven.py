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

import logging
from collections.abc import Sequence
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from nmbc.errors import ConfigError, DataError, EquilibriumError
from nmbc.io.plausibility import check_excitations, check_tendon_slack
from nmbc.io.trial import Signals, Trial
from nmbc.model.outputs import Estimate, PreparedTrial
from nmbc.model.subject import Subject, load_subject
from nmbc.muscle import kernels as kern
from nmbc.muscle import mtu
from nmbc.muscle.curves import CurveSet
from nmbc.muscle.mtu import MuscleTendonOptions, MuscleTendonParams, describe_status

if TYPE_CHECKING:
    from nmbc.model.stepper import ModelStepper

__all__ = [
    "EmgDrivenModel",
    "Estimate",
    "GeometryLike",
    "PreparedTrial",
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
        """A streaming stepper (see :class:`~nmbc.model.stepper.ModelStepper`)."""
        from nmbc.model.stepper import ModelStepper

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
