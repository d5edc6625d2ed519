"""The model one frame at a time, for the real-time loop (:class:`ModelStepper`).

The same physics as :meth:`nmbc.model.emgdriven.EmgDrivenModel.estimate`, a frame per call:
the geometry at the frame's pose and the muscles in one compiled call
(:mod:`nmbc.model._kernels`) on the model's packed buffers (:mod:`nmbc.model._layout`), a
tentative or committed state (:meth:`ModelStepper.try_step` / :meth:`ModelStepper.commit`),
snapshots (:class:`ModelState`) and parameter swaps at a frame boundary
(:meth:`ModelStepper.prepare_swap`, :meth:`ModelStepper.swap_subject`). Joint stiffness as in
:mod:`nmbc.model.emgdriven`'s docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from nmbc.errors import ConfigError, DataError
from nmbc.model import _layout as layout
from nmbc.model.emgdriven import STIFFNESS_STEP
from nmbc.muscle import kernels as kern
from nmbc.muscle import mtu

if TYPE_CHECKING:
    from nmbc.model.emgdriven import EmgDrivenModel, GeometryLike

__all__ = ["ModelState", "ModelStepper", "StepOutput"]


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


_F64 = np.dtype(np.float64)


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
        self._frame_tail = (*self._pose.packed, self._oor, self._F, self._I)
        from nmbc.model import _kernels as mk

        # The frame kernels; a LazyKernel (numba not imported yet) is replaced by its
        # dispatcher at the first frame (_resolve_kernels): a call through the proxy costs
        # ~0.3 µs of Python per frame.
        self._packed_step = mk._model_step_packed
        self._fused = None
        pose = self._pose
        if pose.kernel is not None and len(pose.packed) == 5 and mk.evaluate_pose is pose.kernel:
            self._fused = mk._frame
        self._resolved = False
        self._exc_shape = (n_ch,)
        self._q_shape = (n_c,)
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
        if hasattr(self, "_pose"):  # the fused frame's arguments after t_now, before commit
            self._frame_tail = (*self._pose.packed, self._oor, F, I)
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

    def _resolve_kernels(self) -> None:
        """Call the frame kernels' numba dispatchers directly from now on (not the lazy
        proxies of :mod:`nmbc._numba`, whose call imports numba: done here, once)."""
        self._packed_step = getattr(self._packed_step, "dispatcher", self._packed_step)
        if self._fused is not None:
            self._fused = getattr(self._fused, "dispatcher", self._fused)
        self._resolved = True

    def _run(self, excitations, angles, dt: float, commit: bool) -> int:
        # The real-time loop's path: every Python operation here costs ~0.05-0.1 µs a frame.
        # Contiguous float64 and a float dt: any other layout or type would make numba compile
        # the frame kernel again (seconds) the first time it is seen; arrays that already are
        # (the usual case) pass without a conversion call.
        exc = excitations
        if type(exc) is not np.ndarray or exc.dtype is not _F64 or not exc.flags.c_contiguous:
            exc = np.ascontiguousarray(exc, dtype=np.float64)
        q = angles
        if type(q) is not np.ndarray or q.dtype is not _F64 or not q.flags.c_contiguous:
            q = np.ascontiguousarray(q, dtype=np.float64)
        if exc.shape != self._exc_shape or q.shape != self._q_shape:
            raise DataError(
                f"step needs {self._n_channels} excitations and {self._n_coords} angles, got "
                f"{exc.shape} and {q.shape}"
            )
        dt = float(dt)
        t_now = self._time + dt
        if not self._resolved:
            self._resolve_kernels()
        if self._stiffness:
            self._q_last[:] = q
        fused = self._fused
        if fused is not None:
            n_bad, self.n_out_of_range = fused(q, exc, dt, t_now, *self._frame_tail, commit)
        else:
            self.n_out_of_range = self._pose(q, self._L, self._R)
            n_bad = self._packed_step(exc, dt, t_now, self._F, self._I, commit)
        if commit:
            self._time = t_now
            self._pending = None
        else:
            self._pending = t_now
        return n_bad  # a Python int (numba boxes its int64 result)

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

    def warm(self, excitations: np.ndarray, angles: np.ndarray, dt: float) -> None:
        """Compute a frame and forget it, so that the next frame finds the code and the data
        in the caches (the real-time loop's warm-up before a deadline,
        :mod:`nmbc.runtime.warmup`): the committed state, the next :meth:`step` and a swap
        are as if it had not run. Does nothing while a :meth:`try_step` waits for its
        :meth:`commit` (its tentative frame is kept)."""
        if self._pending is not None:
            return
        self._run(excitations, angles, dt, False)
        self._pending = None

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
