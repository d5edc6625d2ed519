"""Safety settings: the ``[safety]`` file, its bounds, and how a file and options combine.

:class:`SafetyConfig` holds every threshold (each with finite bounds, so that no check can be
switched off from a file); :func:`load_safety_config` reads a file; :func:`effective_safety_config`
takes the most restrictive of a file and the command line's ``--limit`` / ``--rate-limit``;
:func:`validated` checks a configuration again (``model_copy(update=...)`` skips pydantic).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from nmbc._files import read_text
from nmbc.errors import ConfigError
from nmbc.io.plausibility import JOINT_RANGES_DEG

__all__ = [
    "ACTUATOR_LIMIT_NM",
    "DEFAULT_ANGLE_RANGES_DEG",
    "MAX_RATE_LIMIT_NM_S",
    "SafetyConfig",
    "SafetySource",
    "effective_safety_config",
    "load_safety_config",
    "validated",
]

# Generous physical bounds per coordinate (side suffix removed), in degrees: the ranges the
# offline readers call plausible (nmbc.io.plausibility), so a file and a stream are judged alike.
DEFAULT_ANGLE_RANGES_DEG: dict[str, tuple[float, float]] = dict(JOINT_RANGES_DEG)
_FALLBACK_RANGE_DEG = (-180.0, 180.0)


#: The actuator's own torque limit (N·m): no setting may command more.
ACTUATOR_LIMIT_NM = 100.0
#: Largest rate limit a setting may give (N·m/s): 10 N·m per 1 ms tick, the actuator's whole
#: range in 20 ms. A rate limit is a safety setting only if it is finite.
MAX_RATE_LIMIT_NM_S = 10000.0


class SafetyConfig(BaseModel):
    """Safety settings (the ``[safety]`` file given to ``nmbc run --safety``).

    Units are in the field names; angles are in degrees here because people write them so.
    Every setting has finite bounds (NaN and infinity are refused): a file must not be able to
    switch a check off by making its threshold unreachable.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    schema_version: int = Field(1, ge=1, le=1)
    limit_nm: float = Field(40.0, gt=0.0, le=ACTUATOR_LIMIT_NM, description="|command| bound, N·m")
    rate_limit_nm_s: float = Field(
        1000.0, gt=0.0, le=MAX_RATE_LIMIT_NM_S, description="|d command / dt| bound, N·m/s"
    )
    # The assistance refuses estimates older than this too (nmbc run): a stride is about 1 s.
    watchdog_s: float = Field(0.05, gt=0.0, le=1.0, description="an input silent this long trips")
    max_dropped_samples: int = Field(
        0, ge=0, le=1000, description="missing samples tolerated in one gap of a regular stream"
    )
    gap_tolerance: float = Field(
        0.5, gt=0.0, lt=1.0, description="timing jitter allowed, as a fraction of a period"
    )
    angle_ranges_deg: dict[str, tuple[float, float]] = Field(
        default_factory=dict,
        description="allowed range per coordinate (or per coordinate without _r/_l), degrees",
    )
    emg_full_scale: float | None = Field(
        None,
        gt=0.0,
        le=1e9,
        description="amplifier full scale in the raw stream's units (saturation)",
    )
    saturation_s: float = Field(0.02, gt=0.0, le=1.0, description="at full scale this long trips")
    max_excitation: float = Field(
        2.0, gt=0.0, le=10.0, description="excitation above this is saturation"
    )
    flat_s: float = Field(0.25, gt=0.0, le=10.0, description="a channel unchanged this long trips")
    flat_tolerance: float = Field(
        0.0, ge=0.0, le=1e9, description="change at or below this is no change"
    )
    # A stream's rate is measured by arrival over windows of this length: liblsl delivers in
    # bursts, and time stamps cannot tell (a driver stamping chunks with the declared rate
    # makes them agree with it whatever the real rate). 20 % catches a stream declared at half
    # or twice its rate; a few % of burstiness over 2 s under load does not trip it.
    rate_window_s: float = Field(
        2.0, ge=0.5, le=60.0, description="window over which a stream's rate is measured, s"
    )
    rate_tolerance: float = Field(
        0.2, gt=0.0, le=0.5, description="measured vs declared rate, relative difference"
    )
    # The EMG-driven model (CEINMS-RT's calibrated subject, walk36 at 100 Hz) steps by up to
    # 50 N·m between frames at a few instants; inverse dynamics by up to 12 N·m. 75 N·m catches
    # glitches, not walking. The command's rate limit bounds what any step can do anyway.
    estimate_jump_nm: float = Field(
        75.0, gt=0.0, le=1000.0, description="torque step between estimates"
    )

    @field_validator("angle_ranges_deg")
    @classmethod
    def _ordered(cls, v: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
        for name, (lo, hi) in v.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and -360.0 <= lo < hi <= 360.0):
                raise ValueError(
                    f"range of '{name}' must be two finite numbers, -360 <= low < high <= 360"
                )
        return v

    def angle_range(self, coordinate: str) -> tuple[float, float]:
        """Allowed range of a coordinate in rad (exact name, then without side, then default)."""
        base = coordinate[:-2] if coordinate.endswith(("_r", "_l")) else coordinate
        for key in (coordinate, base):
            if key in self.angle_ranges_deg:
                lo, hi = self.angle_ranges_deg[key]
                return math.radians(lo), math.radians(hi)
        lo, hi = DEFAULT_ANGLE_RANGES_DEG.get(base, _FALLBACK_RANGE_DEG)
        return math.radians(lo), math.radians(hi)


def _validation_message(exc: ValidationError, prefix: str = "") -> str:
    first = exc.errors()[0]
    loc = prefix + ".".join(str(x) for x in first["loc"])
    return f"{loc}: {first['msg']} (got {first.get('input')!r})"


@dataclass(frozen=True)
class SafetySource:
    """Where an effective safety setting came from (``nmbc run`` reports it)."""

    value: float
    source: str  # "default", "file" or the option's name
    overruled: str = ""  # what was less restrictive and not used, for people


def effective_safety_config(
    base: SafetyConfig,
    *,
    file: str | None = None,
    limit_nm: float | None = None,
    rate_limit_nm_s: float | None = None,
    option_names: tuple[str, str] = ("--limit", "--rate-limit"),
) -> tuple[SafetyConfig, dict[str, SafetySource]]:
    """The safety settings a run uses: the most restrictive of the file's and the options'.

    A safety file is what a lab writes once for a device and a person; an option given on
    the command line may tighten it, never loosen it (a typo such as ``--limit 400`` must not
    undo the file's ``limit_nm = 10``). The result is validated again as a whole.

    Parameters
    ----------
    base
        The file's settings (or the defaults when there is no file).
    file
        The file's name (``None``: no file, ``base`` holds the defaults).
    limit_nm, rate_limit_nm_s
        ``--limit`` and ``--rate-limit`` (``None``: not given).
    option_names
        What the two are called (in messages and as their source): ``nmbc run``'s options by
        default.

    Returns
    -------
    tuple
        The validated settings, and for ``limit_nm`` and ``rate_limit_nm_s`` where their value
        came from.

    Raises
    ------
    ConfigError
        Naming the option and the bound it breaks.
    """
    given_in_file = set() if file is None else set(base.model_fields_set)
    out: dict[str, Any] = base.model_dump()
    sources: dict[str, SafetySource] = {}
    for key, option, value in (
        ("limit_nm", option_names[0], limit_nm),
        ("rate_limit_nm_s", option_names[1], rate_limit_nm_s),
    ):
        current = float(getattr(base, key))
        origin = "file" if key in given_in_file else "default"
        if value is None:
            sources[key] = SafetySource(current, origin)
            continue
        try:
            SafetyConfig.model_validate({key: value})
        except ValidationError as exc:
            raise ConfigError(f"{option}: {_validation_message(exc)}") from None
        if origin == "file" and current <= value:
            overruled = f"{option} {value:g} is less restrictive than {file}'s {current:g}"
            sources[key] = SafetySource(current, "file", overruled)
        else:
            out[key] = float(value)
            overruled = f"{file}'s {current:g} is less restrictive" if origin == "file" else ""
            sources[key] = SafetySource(float(value), option, overruled)
    try:
        return SafetyConfig.model_validate(out), sources
    except ValidationError as exc:  # pragma: no cover - each part was validated above
        raise ConfigError(f"safety settings: {_validation_message(exc)}") from None


def load_safety_config(path: str | PathLike[str]) -> SafetyConfig:
    """Read a safety TOML file (keys at top level or under ``[safety]``).

    Raises
    ------
    ConfigError
        Naming the file, the field path and the bad value.
    """
    p = Path(path)
    text = read_text(p, what="safety file", error=ConfigError, max_bytes=1024**2)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    if "safety" in data and isinstance(data["safety"], dict):
        data = data["safety"]
        prefix = "safety."
    else:
        prefix = ""
    try:
        return SafetyConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{p}: {_validation_message(exc, prefix)}") from None


def validated(safety: SafetyConfig | None) -> SafetyConfig:
    """The settings validated again (the defaults for ``None``).

    ``model_copy(update=...)`` skips pydantic's checks, and a limit or threshold out of its
    bounds must not reach the guard that way.

    Raises
    ------
    ConfigError
        Naming the field, the rule and the value.
    """
    if safety is None:
        return SafetyConfig()
    try:
        return SafetyConfig.model_validate(safety.model_dump())
    except ValidationError as exc:
        raise ConfigError(f"safety settings: {_validation_message(exc)}") from None
