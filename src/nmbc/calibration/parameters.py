"""What calibration changes: parameter kinds, their scope (muscle, strength group, all muscles) and
bounds, resolved against a subject into the annealer's coordinates.

A :class:`ParameterSpec` names one kind of muscle parameter (a field of the subject's
``[muscles.NAME]`` tables), how widely it is shared and its bounds. Bounds are absolute, or
relative to each muscle's starting value (``relative=True``: ``L_opt × [0.975, 1.025]``).
:func:`resolve_parameters` turns a list of specs into :class:`CalibrationCoordinate` s: one per
muscle, per strength group or one for all, each with the muscles it changes, so that the
objective recomputes only those (CEINMS's "fast" mode).

Presets
-------
``"ceinms"``
    CEINMS-RT's four per muscle (Methods II-B): shape factor E in [−3, −0.001] per muscle,
    strength in [0.5, 1.5] per strength group, L_opt within ±2.5 % and L_slack within ±5 % of
    their starting (pre-tuned) values.
``"nmbc"`` (default)
    The same four, strength per muscle in [0.1, 2.5] (see :data:`STRENGTH_BOUNDS`), plus the
    activation dynamics (C1, C2 in [−0.95, −0.05], one pair for all muscles, with the
    ``"recursive"`` activation), one electromechanical delay in [0, 0.12] s for all muscles and
    the model's maximum contraction velocity in [5, 100] L_opt/s (see :data:`VMAX_BOUNDS`).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from nmbc.errors import ConfigError
from nmbc.model.subject import Subject
from nmbc.muscle.mtu import TENDON_STRAIN_AT_FMAX

__all__ = [
    "DEFAULT_SPECS",
    "KINDS",
    "PRESETS",
    "STRENGTH_BOUNDS",
    "CalibrationCoordinate",
    "ParameterSpec",
    "parse_parameter_list",
    "resolve_parameters",
]

log = logging.getLogger(__name__)

#: Parameter kinds calibration can change (fields of the subject's muscle tables).
KINDS = (
    "shape_factor",
    "strength",
    "optimal_fiber_length",
    "tendon_slack_length",
    "c1",
    "c2",
    "delay",
    "max_contraction_velocity",
    "tendon_strain_at_fmax",
)

#: Kinds that are model-wide settings (the subject's ``[model]`` table), always ``"global"``.
MODEL_KINDS = ("max_contraction_velocity",)

Scope = Literal["muscle", "group", "global"]

#: Default strength bounds of the ``"nmbc"`` preset and why. The generic gait2392 forces are a
#: 75 kg adult's; this data set's vertical ground reaction forces (peaks ≈ 620–660 N) suggest a
#: person of 55–60 kg, for whom mass scaling gives ≈ 0.75–0.8 (× (m/M)^{2/3}: ≈ 0.85). CEINMS-RT's
#: own calibration of this person put three of its four ankle muscles at its lower bound 0.5.
#: Strength is per muscle, not per CEINMS strength group: the soleus envelope is 2.7× larger at
#: 4.5 km/h than at 3.6 km/h for the same mean ankle moment, and a triceps group shared with the
#: gastrocnemii cannot express that (the soleus settles near 0.15 on walk36 + walk45, hence the
#: lower bound 0.1). Strength also absorbs the EMG normalisation: walking envelopes reach only
#: 0.12–0.7 of the MVC peaks, so the upper bound is 2.5 rather than 1.5.
STRENGTH_BOUNDS = (0.1, 2.5)

#: Bounds of the maximum contraction velocity (L_opt/s) in the ``"nmbc"`` preset. The generic
#: value is 10. With gait2392's generic paths the triceps surae fibres shorten at 2–4 L_opt/s in
#: push-off (ultrasound shows them nearly isometric there, the tendon taking the length change),
#: so the force-velocity relation removes much of the push-off force; on walk36/walk45 this, not
#: strength or activation, limited R² to ≈ 0.8. Calibrating v_max lets the data decide how much
#: of that loss is real; 100 is the subject file's upper limit.
VMAX_BOUNDS = (5.0, 100.0)


@dataclass(frozen=True)
class ParameterSpec:
    """One calibrated kind of parameter.

    Attributes
    ----------
    kind
        One of :data:`KINDS`.
    lower, upper
        Bounds; absolute, or factors of each muscle's starting value when ``relative``.
    scope
        ``"muscle"`` (one coordinate per muscle), ``"group"`` (per strength group, for strength:
        the subject's ``strength_group``) or ``"global"`` (one for all calibrated muscles).
    relative
        Bounds are factors of the starting value.
    """

    kind: str
    lower: float
    upper: float
    scope: Scope = "muscle"
    relative: bool = False

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the parameter for a bad kind, scope or bounds."""
        if self.kind not in KINDS:
            raise ConfigError(
                f"unknown calibration parameter '{self.kind}' (choose from {', '.join(KINDS)})"
            )
        if self.scope not in ("muscle", "group", "global"):
            raise ConfigError(
                f"parameter '{self.kind}': scope must be muscle, group or global, "
                f"got '{self.scope}'"
            )
        if not (np.isfinite(self.lower) and np.isfinite(self.upper) and self.lower < self.upper):
            raise ConfigError(
                f"parameter '{self.kind}': bounds must be finite with lower < upper, got "
                f"[{self.lower}, {self.upper}]"
            )
        if self.kind in MODEL_KINDS and self.scope != "global":
            raise ConfigError(f"parameter '{self.kind}': scope must be global, got '{self.scope}'")
        if self.kind in ("optimal_fiber_length", "tendon_slack_length") and self.scope != "muscle":
            raise ConfigError(f"parameter '{self.kind}': scope must be muscle, got '{self.scope}'")
        if self.relative and self.lower <= 0:
            raise ConfigError(
                f"parameter '{self.kind}': relative bounds must be positive factors, got "
                f"[{self.lower}, {self.upper}]"
            )
        absolute = {
            "shape_factor": (-3.0, 1.0),
            "c1": (-1.0, 1.0),
            "c2": (-1.0, 1.0),
            "delay": (0.0, 0.5),
            "max_contraction_velocity": (1.0, 100.0),
            "tendon_strain_at_fmax": (0.005, 0.3),
        }
        if not self.relative and self.kind in absolute:
            lo, hi = absolute[self.kind]
            open_ = self.kind in ("c1", "c2") or (self.kind == "delay" and self.upper >= hi)
            if (
                self.lower < lo
                or self.upper > hi
                or (open_ and (self.lower <= lo or self.upper >= hi))
            ):
                raise ConfigError(
                    f"parameter '{self.kind}': bounds [{self.lower}, {self.upper}] leave the "
                    f"model's range ({lo}, {hi})"
                )
        if (
            not self.relative
            and self.kind
            in ("strength", "optimal_fiber_length", "tendon_slack_length", "tendon_strain_at_fmax")
            and self.lower <= 0
        ):
            raise ConfigError(
                f"parameter '{self.kind}': the lower bound must be > 0, got {self.lower}"
            )  # fmt: skip


PRESETS: dict[str, tuple[ParameterSpec, ...]] = {
    "ceinms": (
        ParameterSpec("shape_factor", -3.0, -0.001),
        ParameterSpec("strength", 0.5, 1.5, scope="group"),
        ParameterSpec("optimal_fiber_length", 0.975, 1.025, relative=True),
        ParameterSpec("tendon_slack_length", 0.95, 1.05, relative=True),
    ),
    "nmbc": (
        ParameterSpec("shape_factor", -3.0, -0.001),
        ParameterSpec("strength", *STRENGTH_BOUNDS, scope="muscle"),
        ParameterSpec("optimal_fiber_length", 0.975, 1.025, relative=True),
        ParameterSpec("tendon_slack_length", 0.95, 1.05, relative=True),
        ParameterSpec("c1", -0.95, -0.05, scope="global"),
        ParameterSpec("c2", -0.95, -0.05, scope="global"),
        ParameterSpec("delay", 0.0, 0.12, scope="global"),
        ParameterSpec("max_contraction_velocity", *VMAX_BOUNDS, scope="global"),
    ),
}

#: Default bounds of the tendon's strain at F_max (compliance), per muscle, when named without
#: bounds: from gait2392's 3.3 % (a stiffer tendon, 2 %) to 10 % (in vivo Achilles tendon strains
#: at maximal voluntary force are reported at 5–8 %). Not in a preset: on walk36/walk45 it
#: lowered the stance fibre speeds by ≈ 30 % but neither brought v_max off its bound nor helped
#: transfer (docs/calibration.md).
TENDON_STRAIN_BOUNDS = (0.02, 0.10)

#: Default specs per kind (used when a kind is named without bounds).
DEFAULT_SPECS: dict[str, ParameterSpec] = {
    **{s.kind: s for s in PRESETS["nmbc"]},
    "tendon_strain_at_fmax": ParameterSpec("tendon_strain_at_fmax", *TENDON_STRAIN_BOUNDS),
}


def parse_parameter_list(
    text: str | Sequence[str],
    bounds: Iterable[str] = (),
    scopes: Iterable[str] = (),
) -> tuple[ParameterSpec, ...]:
    """Specs from a CLI-style list: a preset name or kinds, with ``KIND=LO:HI`` bounds and
    ``KIND=SCOPE`` scopes.

    Parameters
    ----------
    text
        ``"nmbc"``, ``"ceinms"`` or comma-separated kinds (``"shape_factor,strength,delay"``);
        kinds may be mixed with a preset (``"ceinms,delay"``).
    bounds
        ``"strength=0.3:2.5"``; a trailing ``%`` makes a relative band around the starting value
        (``"tendon_slack_length=5%"`` is ``[0.95, 1.05]``).
    scopes
        ``"strength=muscle"``.
    """
    items = [text] if isinstance(text, str) else list(text)
    names: list[str] = []
    for item in items:
        names.extend(p.strip() for p in item.split(",") if p.strip())
    if not names:
        raise ConfigError("--parameters: give a preset (nmbc, ceinms) or parameter names")
    specs: dict[str, ParameterSpec] = {}
    for name in names:
        if name in PRESETS:
            for s in PRESETS[name]:
                specs.setdefault(s.kind, s)
        elif name in DEFAULT_SPECS:
            specs.setdefault(name, DEFAULT_SPECS[name])
        else:
            raise ConfigError(
                f"--parameters: unknown '{name}' (presets: {', '.join(PRESETS)}; parameters: "
                f"{', '.join(KINDS)})"
            )
    for b in bounds:
        kind, sep, rng = b.partition("=")
        kind = kind.strip()
        if not sep or kind not in specs:
            raise ConfigError(
                f"--bounds '{b}': use KIND=LOW:HIGH for a calibrated parameter ({', '.join(specs)})"
            )
        rng = rng.strip()
        try:
            if rng.endswith("%"):
                frac = float(rng[:-1]) / 100.0
                lo, hi, rel = 1.0 - frac, 1.0 + frac, True
            else:
                lo_s, sep2, hi_s = rng.partition(":")
                if not sep2:
                    raise ValueError
                lo, hi, rel = float(lo_s), float(hi_s), False
        except ValueError:
            raise ConfigError(f"--bounds '{b}': LOW:HIGH must be numbers (or N% )") from None
        old = specs[kind]
        specs[kind] = ParameterSpec(kind, lo, hi, scope=old.scope, relative=rel)
    for s_ in scopes:
        kind, sep, scope = s_.partition("=")
        kind = kind.strip()
        if not sep or kind not in specs:
            raise ConfigError(f"--scope '{s_}': use KIND=muscle|group|global for a calibrated "
                              f"parameter ({', '.join(specs)})")  # fmt: skip
        old = specs[kind]
        specs[kind] = ParameterSpec(kind, old.lower, old.upper, scope=scope.strip(),  # type: ignore[arg-type]
                                    relative=old.relative)  # fmt: skip
    out = tuple(specs.values())
    for s in out:
        s.validate()
    return out


@dataclass(frozen=True)
class CalibrationCoordinate:
    """One coordinate of the annealing search.

    Attributes
    ----------
    label
        ``"kind[muscle]"``, ``"kind[group]"`` or ``"kind"`` (global).
    kind
        Parameter kind.
    muscles
        Indices (subject order) of the muscles it sets.
    start, lower, upper
        Starting value and absolute bounds.
    """

    label: str
    kind: str
    muscles: tuple[int, ...]
    start: float
    lower: float
    upper: float


def _value(entry: object, kind: str) -> float:
    """A muscle's current value of ``kind`` (an optional field left out: the model's default)."""
    v = getattr(entry, kind)
    if v is None and kind == "tendon_strain_at_fmax":
        return TENDON_STRAIN_AT_FMAX
    return float(v)


def resolve_parameters(
    subject: Subject,
    specs: Sequence[ParameterSpec],
    muscles: Sequence[str] | None = None,
) -> list[CalibrationCoordinate]:
    """The annealer's coordinates for ``specs`` on ``subject``'s muscles ``muscles``.

    A coordinate shared by several muscles (group or global) starts at the mean of their values;
    a starting value outside the bounds is moved to the nearest bound, with a logged warning
    naming the coordinate, the value and the range.

    Raises
    ------
    ConfigError
        For an unknown muscle, a kind listed twice, or an empty set.
    """
    names = subject.muscle_names
    chosen = list(names) if muscles is None else list(muscles)
    for m in chosen:
        if m not in names:
            raise ConfigError(f"muscle '{m}' is not in subject '{subject.name}'")
    if not chosen:
        raise ConfigError("no muscle to calibrate")
    kinds = [s.kind for s in specs]
    if len(set(kinds)) != len(kinds):
        raise ConfigError(f"a calibration parameter is listed twice: {', '.join(kinds)}")
    if not specs:
        raise ConfigError("no calibration parameter given")
    index = {m: i for i, m in enumerate(names)}
    entries = subject.data.muscles
    groups: dict[str, list[str]] = {}
    for m in chosen:
        g = entries[m].strength_group or m
        groups.setdefault(g, []).append(m)
    coords: list[CalibrationCoordinate] = []
    for spec in specs:
        spec.validate()
        if spec.scope == "muscle":
            sets = [(f"{spec.kind}[{m}]", [m]) for m in chosen]
        elif spec.scope == "group":
            sets = [(f"{spec.kind}[{g}]", ms) for g, ms in groups.items()]
        else:
            sets = [(spec.kind, chosen)]
        for label, ms in sets:
            if spec.kind in MODEL_KINDS:
                ms = list(names)  # a model setting applies to every muscle
                values = np.array([getattr(subject.data.model, spec.kind)], dtype=float)
            else:
                values = np.array([_value(entries[m], spec.kind) for m in ms], dtype=float)
            start = float(values.mean())
            if spec.relative:
                lo, hi = start * spec.lower, start * spec.upper
            else:
                lo, hi = spec.lower, spec.upper
            clamped = float(min(max(start, lo), hi))
            if clamped != start:
                log.warning(
                    "calibration: %s of subject '%s' starts at %.6g, outside its range "
                    "[%.6g, %.6g]: the search starts at %.6g",
                    label, subject.name, start, lo, hi, clamped,
                )  # fmt: skip
            coords.append(
                CalibrationCoordinate(
                    label=label,
                    kind=spec.kind,
                    muscles=tuple(index[m] for m in ms),
                    start=clamped,
                    lower=float(lo),
                    upper=float(hi),
                )
            )
    return coords
