"""Hill-type muscle-tendon units (Appendices B and C): records and the offline simulator.

A unit is a contractile fibre (active force–length–velocity, passive force–length, linear damper)
at a pennation angle that keeps the muscle's thickness constant, in series with a tendon::

    F = F_max · strength · (f_l(l/L_opt(a)) f_v(ṽ) a + f_p(l/L_opt) + damping ṽ) · cos α
    α = asin(L_opt sin α_opt / l),      ṽ = v / (10 L_opt) clamped to [−1, 1]
    L_opt(a) = L_opt (shift · (1 − a) + 1)   (CEINMS's percentageChange; shift 0 disables it)

Tendon models
-------------
``"stiff"``
    The tendon stays at slack length: ``l = sqrt((L_mt − L_slack)² + (L_opt sin α_opt)²)``. If
    ``L_mt ≤ L_slack`` the fibre cannot fit: force 0, flagged ``ST_SHORT``.
``"elastic"``
    Each frame the fibre length solves ``F_t(ε(l)) = F_fibre(l, v) cos α`` by Brent's method on
    ``[0.2, 2] × L_opt`` (the bracket CEINMS uses), with ``v = (l − l_prev)/Δt`` from the previous
    committed fibre length (static, ``v = 0``, on the first frame). The unit's force is the tendon
    force at that root. Where the residual has the same sign at both ends of the bracket (no root)
    or Brent does not converge, the unit falls back to the stiff-tendon fibre length and the
    fibre-side force, and the frame is flagged (``ST_NO_BRACKET``/``ST_NO_CONVERGENCE``): this is
    CEINMS-RT's fallback, but never silent.

Fibre velocity in the stiff mode is the same backward difference. ``ceinms=True`` reproduces
CEINMS-RT instead: velocity from the FMM spline through the last 15 fibre lengths, the stiff fibre
length computed with the thickness at ``L_opt(a)``, and the force recomputed from the fibre side
after the equilibrium (clamped at 0).

The unit's force is never negative (a muscle pulls): a negative fibre-side force is clamped at 0
as in CEINMS-RT.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Literal

import numpy as np

from nmbc.errors import ConfigError, EquilibriumError
from nmbc.muscle import _kernels as kern
from nmbc.muscle import _layout as layout
from nmbc.muscle.curves import CurveSet

__all__ = [
    "OUTPUT_NAMES",
    "PARAMETER_NAMES",
    "STATUS_BITS",
    "TENDON_STRAIN_AT_FMAX",
    "MuscleTendonOptions",
    "MuscleTendonParams",
    "MuscleTendonTrajectory",
    "MuscleTendonUnits",
    "activation_parameters",
    "describe_status",
    "option",
    "output_row",
    "parameter_row",
    "ring_counter",
    "setting",
    "stream_sizes",
    "velocity_weights",
]

#: Status bits of a unit's frame, by name.
STATUS_BITS = {
    "no_bracket": int(layout.Status.NO_BRACKET),
    "no_convergence": int(layout.Status.NO_CONVERGENCE),
    "invalid_input": int(layout.Status.INVALID),
    "shorter_than_slack": int(layout.Status.SHORT),
}

#: Tendon strain at F_max of the published tendon curve (3.30 %).
TENDON_STRAIN_AT_FMAX: float = kern.TENDON_STRAIN_AT_FMAX

#: The packed per-muscle parameters' names, in their row order (:meth:`MuscleTendonParams.
#: packed`); the names are :class:`MuscleTendonParams`' fields.
PARAMETER_NAMES: tuple[str, ...] = tuple(layout.PARAMETERS.names)
#: A streaming frame's per-muscle outputs, in their row order.
OUTPUT_NAMES: tuple[str, ...] = tuple(layout.OUTPUTS.names)


def describe_status(status: int) -> str:
    """Names of the bits set in a status value (``"ok"`` for 0)."""
    names = [n for n, b in STATUS_BITS.items() if int(status) & b]
    return "+".join(names) if names else "ok"


def parameter_row(P: np.ndarray, name: str) -> np.ndarray:
    """The row of parameter ``name`` (one of :data:`PARAMETER_NAMES`) of a packed parameter
    matrix ``P`` (:meth:`MuscleTendonParams.packed`): a view, one entry per unit."""
    return P[_row(layout.PARAMETERS, name, "muscle parameter")]


def output_row(out: np.ndarray, name: str) -> np.ndarray:
    """The row of output ``name`` (one of :data:`OUTPUT_NAMES`) of a streaming frame's
    per-muscle output block: a view, one entry per unit."""
    return out[_row(layout.OUTPUTS, name, "muscle output")]


def setting(sets: np.ndarray, name: str, value: float | None = None) -> float:
    """The solver setting ``name`` of a packed settings array (:meth:`MuscleTendonOptions.
    packed`), set to ``value`` first if given (e.g. ``"max_contraction_velocity"``)."""
    return float(_access(layout.SETTINGS, sets, name, value, "model setting"))


def option(opts: np.ndarray, name: str, value: int | None = None) -> int:
    """The model switch ``name`` of a packed options array (:meth:`MuscleTendonOptions.
    packed`), set to ``value`` first if given: ``"tendon"`` (1 elastic), ``"tendon_curve"``
    (1 the curve set's spline), ``"ceinms"``, ``"activation"`` (1 recursive), ``"stiffness"``."""
    return int(_access(layout.OPTIONS, opts, name, value, "model option"))


def ring_counter(ring: np.ndarray, name: str, value: int | None = None) -> int:
    """The counter ``name`` of a stream's ring buffers (``"trace_count"``: fibre-length trace
    points held; ``"delay_count"``, ``"delay_head"``: the excitation history's), set to
    ``value`` first if given."""
    return int(_access(layout.RING, ring, name, value, "ring counter"))


def activation_parameters(P: np.ndarray, m: int) -> tuple[float, float, float, float]:
    """Unit ``m``'s ``(shape_factor, c1, c2, delay)`` in a packed parameter matrix ``P``: the
    parameters of the activation kernel, in its order."""
    return tuple(  # type: ignore[return-value]
        float(parameter_row(P, name)[m]) for name in ("shape_factor", "c1", "c2", "delay")
    )


def stream_sizes() -> dict[str, int]:
    """The sizes of a streaming model's per-muscle blocks, by the names of
    :data:`nmbc.model._layout.SIZES`: parameter, setting and option entries, rows of the
    committed state and of the outputs, ring counters, fibre-length trace points."""
    return {
        "params": layout.size(layout.PARAMETERS),
        "settings": layout.size(layout.SETTINGS),
        "options": layout.size(layout.OPTIONS),
        "state_rows": layout.size(layout.STATE),
        "out_rows": layout.size(layout.OUTPUTS),
        "ring": layout.size(layout.RING),
        "trace": int(layout.TRACE.shape[0]),
    }


def velocity_weights(
    time: np.ndarray, opts: np.ndarray, offsets: np.ndarray | None = None
) -> np.ndarray:
    """The fibre-velocity weights the trajectory kernels take for the frame times ``time``
    (s; trials ``offsets[t]:offsets[t + 1]``, default one): CEINMS-RT's spline weights
    ``(n_frames, trace points)`` when the options ``opts`` reproduce CEINMS-RT, else an empty
    table (nmbc's velocity needs none)."""
    if option(opts, "ceinms") == 1:
        return kern.trace_table(time, offsets)
    return kern.no_trace_table()


def _access(block: np.dtype, arr: np.ndarray, name: str, value: float | None, what: str):
    i = _row(block, name, what)
    if value is not None:
        arr[i] = value
    return arr[i]


def _row(block: np.dtype, name: str, what: str) -> int:
    try:
        return layout.row(block, name)
    except KeyError:
        raise ConfigError(f"unknown {what} '{name}' (have {', '.join(block.names)})") from None


@dataclass(frozen=True)
class MuscleTendonParams:
    """Parameters of ``n`` muscle-tendon units, one array entry per unit (SI units).

    Attributes
    ----------
    names
        Unit names (OpenSim muscle names).
    max_isometric_force
        N.
    optimal_fiber_length, tendon_slack_length
        m.
    pennation_angle
        At optimal fibre length, rad.
    damping
        Normalised damping coefficient (force per F_max per unit ṽ).
    shape_factor
        Activation shape factor E.
    strength
        Dimensionless factor on F_max (calibrated per strength group).
    c1, c2
        Neural recursion coefficients (used only with ``activation="recursive"``).
    delay
        Electromechanical delay, s.
    tendon_strain_at_fmax
        Tendon strain at which the tendon carries F_max·strength (its compliance); the tendon
        curve is read at ``ε · TENDON_STRAIN_AT_FMAX / tendon_strain_at_fmax``. The default,
        :data:`nmbc.muscle._kernels.TENDON_STRAIN_AT_FMAX` (3.30 %), is the curve as published.
    """

    names: tuple[str, ...]
    max_isometric_force: np.ndarray
    optimal_fiber_length: np.ndarray
    tendon_slack_length: np.ndarray
    pennation_angle: np.ndarray
    damping: np.ndarray
    shape_factor: np.ndarray
    strength: np.ndarray
    c1: np.ndarray
    c2: np.ndarray
    delay: np.ndarray
    tendon_strain_at_fmax: np.ndarray = field(
        default_factory=lambda: np.empty(0)
    )  # filled by __post_init__ when omitted

    def __post_init__(self) -> None:
        if np.size(self.tendon_strain_at_fmax) == 0 and len(self.names):
            object.__setattr__(
                self, "tendon_strain_at_fmax", np.full(len(self.names), TENDON_STRAIN_AT_FMAX)
            )

    @classmethod
    def from_columns(cls, names: Sequence[str], **columns) -> MuscleTendonParams:
        """Build from per-unit sequences; missing optional columns take defaults.

        Defaults: damping 0, shape_factor −0.001 (almost linear), strength 1, c1 = c2 = −0.5,
        delay 0, tendon_strain_at_fmax the generic tendon's (3.30 %).
        """
        n = len(names)
        defaults = {
            "damping": 0.0,
            "shape_factor": -1e-3,
            "strength": 1.0,
            "c1": -0.5,
            "c2": -0.5,
            "delay": 0.0,
            "tendon_strain_at_fmax": TENDON_STRAIN_AT_FMAX,
        }
        values = {}
        for name in PARAMETER_NAMES:
            if name in columns:
                arr = np.array(columns.pop(name), dtype=float).reshape(-1)
            elif name in defaults:
                arr = np.full(n, defaults[name])
            else:
                raise ConfigError(f"muscle parameter '{name}' is required")
            if arr.shape != (n,):
                raise ConfigError(f"muscle parameter '{name}' has {arr.size} values for {n} units")
            values[name] = arr
        if columns:
            raise ConfigError(f"unknown muscle parameter(s): {', '.join(sorted(columns))}")
        return cls(tuple(names), **values)

    @property
    def n_units(self) -> int:
        """Number of units."""
        return len(self.names)

    def packed(self) -> np.ndarray:
        """Parameter matrix ``(n_parameters, n_units)`` for the kernels, one row per name of
        :data:`PARAMETER_NAMES` (:func:`parameter_row`)."""
        P = np.empty((layout.size(layout.PARAMETERS), self.n_units))
        for row, name in enumerate(layout.PARAMETERS.names):
            P[row] = getattr(self, name)
        return P

    @classmethod
    def from_packed(cls, names: Sequence[str], P: np.ndarray) -> MuscleTendonParams:
        """The parameters of a packed matrix ``P`` (:meth:`packed`) of the units ``names``."""
        return cls.from_columns(
            names, **{name: np.array(P[row]) for row, name in enumerate(layout.PARAMETERS.names)}
        )

    def index(self, name: str) -> int:
        """Position of a unit by name."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ConfigError(f"no muscle named '{name}' (have {', '.join(self.names)})") from None

    def with_values(self, name: str, **values: float) -> MuscleTendonParams:
        """A copy with some parameters of one unit changed (e.g. for calibration)."""
        i = self.index(name)
        changes = {}
        for key, val in values.items():
            if key not in PARAMETER_NAMES:
                raise ConfigError(f"unknown muscle parameter '{key}'")
            arr = np.array(getattr(self, key), dtype=float)
            arr[i] = val
            changes[key] = arr
        return replace(self, **changes)

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the unit and parameter for impossible values."""
        for name in PARAMETER_NAMES:
            arr = np.asarray(getattr(self, name), dtype=float)
            bad = ~np.isfinite(arr)
            if bad.any():
                raise ConfigError(
                    f"muscle '{self.names[int(np.argmax(bad))]}': {name} is not finite"
                )
        positive = (
            "max_isometric_force",
            "optimal_fiber_length",
            "tendon_slack_length",
            "tendon_strain_at_fmax",
        )
        for name in positive:
            arr = getattr(self, name)
            if np.any(arr <= 0):
                i = int(np.argmax(arr <= 0))
                raise ConfigError(f"muscle '{self.names[i]}': {name} must be > 0, got {arr[i]}")
        checks = {
            "pennation_angle": (0.0, math.pi / 2, "in [0, π/2) rad"),
            "strength": (0.0, math.inf, "> 0"),
            "damping": (0.0, math.inf, ">= 0"),
            "delay": (0.0, 1.0, "in [0, 1) s"),
        }
        for name, (lo, hi, what) in checks.items():
            arr = getattr(self, name)
            bad = (arr < lo) | (arr >= hi) if name != "strength" else (arr <= lo)
            if np.any(bad):
                i = int(np.argmax(bad))
                raise ConfigError(f"muscle '{self.names[i]}': {name} must be {what}, got {arr[i]}")
        for name in ("c1", "c2"):
            arr = getattr(self, name)
            if np.any(np.abs(arr) >= 1):
                i = int(np.argmax(np.abs(arr) >= 1))
                raise ConfigError(
                    f"muscle '{self.names[i]}': {name} must be in (-1, 1), got {arr[i]}"
                )


@dataclass(frozen=True)
class MuscleTendonOptions:
    """Model switches (CEINMS's "properties"), shared by all units.

    Attributes
    ----------
    tendon
        ``"elastic"`` (equilibrium by Brent's method) or ``"stiff"``.
    activation
        ``"exponential"`` (Appendix A only) or ``"recursive"`` (CEINMS neural recursion first).
    interpolation
        Fibre curves: ``"pchip"`` (shape preserving, nmbc's default) or ``"fmm"`` (CEINMS).
    tendon_curve
        ``"analytic"`` (the appendix's relation) or ``"ceinms"`` (CEINMS-RT's spline).
    ceinms
        Reproduce CEINMS-RT's fibre velocity (spline of the last 15 lengths), stiff-tendon
        thickness at L_opt(a) and fibre-side force after the equilibrium.
    optimal_fiber_length_shift
        CEINMS's percentageChange: L_opt(a) = L_opt (shift (1 − a) + 1). 0 disables it.
    max_contraction_velocity
        L_opt per second; normalises and clamps the fibre velocity (10 in the paper).
    tolerance
        Brent's absolute tolerance on the fibre length, m (1e-8 m: the force error is below
        0.01 N for the stiffest gait2392 tendon).
    bracket
        Fibre-length bracket of the equilibrium, × L_opt.
    """

    tendon: Literal["elastic", "stiff"] = "elastic"
    activation: Literal["exponential", "recursive"] = "exponential"
    interpolation: Literal["pchip", "fmm"] = "pchip"
    tendon_curve: Literal["analytic", "ceinms"] = "analytic"
    ceinms: bool = False
    optimal_fiber_length_shift: float = 0.0
    max_contraction_velocity: float = 10.0
    tolerance: float = 1e-8
    bracket: tuple[float, float] = field(default=(0.2, 2.0))

    @classmethod
    def ceinms_rt(cls, **overrides) -> MuscleTendonOptions:
        """CEINMS-RT's behaviour (FMM curves, its tendon spline and velocity, shift 0.15)."""
        base = {
            "interpolation": "fmm",
            "tendon_curve": "ceinms",
            "ceinms": True,
            "optimal_fiber_length_shift": 0.15,
            "tolerance": 1e-7,
        }
        base.update(overrides)
        return cls(**base)

    @property
    def velocity_frames(self) -> int:
        """Past frames of fibre length the fibre velocity is computed from: 1 (the difference
        with the previous frame), or CEINMS-RT's spline trace of ``TRACE_SIZE`` points."""
        return int(layout.TRACE.shape[0]) if self.ceinms else 1

    def validate(self) -> None:
        """Raise :class:`ConfigError` for unknown choices or impossible values."""
        choices = {
            "tendon": ("elastic", "stiff"),
            "activation": ("exponential", "recursive"),
            "interpolation": ("pchip", "fmm"),
            "tendon_curve": ("analytic", "ceinms"),
        }
        for f in fields(self):
            val = getattr(self, f.name)
            if f.name in choices and val not in choices[f.name]:
                raise ConfigError(
                    f"model option '{f.name}' must be one of {', '.join(choices[f.name])}, "
                    f"got {val!r}"
                )
        if not 0.0 <= self.optimal_fiber_length_shift < 1.0:
            raise ConfigError(
                "optimal_fiber_length_shift must be in [0, 1), "
                f"got {self.optimal_fiber_length_shift}"
            )
        if not self.max_contraction_velocity > 0:
            raise ConfigError("max_contraction_velocity must be > 0")
        if not 0 < self.tolerance < 1e-3:
            raise ConfigError(f"tolerance must be in (0, 1e-3) m, got {self.tolerance}")
        lo, hi = self.bracket
        if not 0 < lo < 1 < hi:
            raise ConfigError(
                f"bracket must satisfy 0 < low < 1 < high (× L_opt), got {self.bracket}"
            )

    def packed(self, stiffness: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(opts, sets)`` for the kernels: the switches (int64) and the solver's settings
        (float64), named by :func:`option` and :func:`setting`.

        ``stiffness``: compute the MTU stiffness (a few more curve evaluations per frame).
        """
        flags = np.zeros((), dtype=layout.OPTIONS)
        flags["tendon"] = 1 if self.tendon == "elastic" else 0
        flags["tendon_curve"] = 1 if self.tendon_curve == "ceinms" else 0
        flags["ceinms"] = 1 if self.ceinms else 0
        flags["activation"] = 1 if self.activation == "recursive" else 0
        flags["stiffness"] = 1 if stiffness else 0
        values = np.zeros((), dtype=layout.SETTINGS)
        values["fiber_length_shift"] = self.optimal_fiber_length_shift
        values["max_contraction_velocity"] = self.max_contraction_velocity
        values["tolerance"] = self.tolerance
        values["bracket_low"], values["bracket_high"] = self.bracket
        # The kernels take plain arrays, one element per field in field order.
        opts = np.array(flags.tolist(), dtype=np.int64)
        sets = np.array(values.tolist(), dtype=np.float64)
        return opts, sets

    def curves(self) -> CurveSet:
        """The curves these options select (the paper's points)."""
        return CurveSet.build(self.interpolation, self.tendon_curve)


@dataclass(frozen=True)
class MuscleTendonTrajectory:
    """Per-unit outputs over a trial, each ``(n_frames, n_units)``.

    Attributes
    ----------
    force
        Muscle-tendon force, N.
    fiber_length
        m.
    fiber_velocity
        m/s (lengthening positive).
    tendon_strain
        Dimensionless (0 with a stiff tendon).
    pennation
        rad.
    stiffness
        Quasi-static MTU stiffness along its line of action, N/m.
    status
        Status bits (:data:`STATUS_BITS`) per frame and unit (0 = fine); see
        :func:`describe_status`.
    """

    force: np.ndarray
    fiber_length: np.ndarray
    fiber_velocity: np.ndarray
    tendon_strain: np.ndarray
    pennation: np.ndarray
    stiffness: np.ndarray
    status: np.ndarray

    @property
    def n_failed(self) -> int:
        """Number of unit-frames with a non-zero status."""
        return int(np.count_nonzero(self.status))


class MuscleTendonUnits:
    """A set of muscle-tendon units simulated over a trial (compiled kernels).

    Parameters
    ----------
    params
        Unit parameters.
    options
        Model switches.
    curves
        Curves to use; by default those ``options`` select.
    """

    def __init__(
        self,
        params: MuscleTendonParams,
        options: MuscleTendonOptions | None = None,
        curves: CurveSet | None = None,
    ) -> None:
        self.params = params
        self.options = options if options is not None else MuscleTendonOptions()
        self.curves = curves

    def _packed(self):
        self.params.validate()
        self.options.validate()
        curves = self.curves if self.curves is not None else self.options.curves()
        if self.options.tendon_curve == "ceinms" and curves.tendon is None:
            raise ConfigError("tendon_curve 'ceinms' needs a tendon spline in the curve set")
        opts, sets = self.options.packed()
        if curves.tendon is not None:
            option(opts, "tendon_curve", 1)
        return self.params.packed(), opts, sets, curves.packed()

    def activations(self, time: np.ndarray, excitations: np.ndarray) -> np.ndarray:
        """Activations ``(n_frames, n_units)`` from excitations of the same shape."""
        time, exc = _check_series(time, excitations, self.params.n_units, "excitations")
        P, opts, _, _ = self._packed()
        u = np.ascontiguousarray(exc.T)
        out = np.empty_like(u)
        kern._activations(time, u, P, option(opts, "activation"), out)
        return out.T

    def simulate(
        self,
        time: np.ndarray,
        lengths: np.ndarray,
        activations: np.ndarray,
        *,
        strict: bool = False,
    ) -> MuscleTendonTrajectory:
        """Forces and fibre states over a trial.

        Parameters
        ----------
        time
            Frame times, s, strictly increasing.
        lengths
            Muscle-tendon lengths, m, ``(n_frames, n_units)``.
        activations
            ``(n_frames, n_units)``, in [0, 1] (values above 1 are used as given).
        strict
            Raise :class:`EquilibriumError` if any frame fell back to the stiff tendon.
        """
        time, lmt = _check_series(time, lengths, self.params.n_units, "lengths")
        _, act = _check_series(time, activations, self.params.n_units, "activations")
        P, opts, sets, (bx, cf, sz) = self._packed()
        L = np.ascontiguousarray(lmt.T)
        A = np.ascontiguousarray(act.T)
        outs = [np.empty_like(L) for _ in range(6)]
        status = np.zeros(L.shape, dtype=np.int64)
        kern._estimate_muscles(time, L, A, P, opts, sets, bx, cf, sz, *outs, status)
        traj = MuscleTendonTrajectory(*(o.T for o in outs), status.T)
        if strict and traj.n_failed:
            m, f = np.unravel_index(int(np.argmax(status != 0)), status.shape)
            raise EquilibriumError(
                f"{traj.n_failed} unit-frame(s) failed; first: muscle '{self.params.names[m]}' "
                f"at t = {time[f]:.4f} s ({describe_status(status[m, f])})"
            )
        return traj


def _check_series(time, values, n_units: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.ascontiguousarray(np.asarray(time, dtype=float).reshape(-1))  # one kernel layout
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or v.shape != (t.size, n_units):
        raise ConfigError(f"{what} must have shape ({t.size}, {n_units}), got {v.shape}")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise ConfigError("time must be strictly increasing")
    return t, v
