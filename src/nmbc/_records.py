"""Parameter records: frozen dataclasses validated on construction, errors naming the field.

The one idiom for settings and parameters made in Python (``docs/architecture.md``, "Parameter
records"): a ``@dataclass(frozen=True)`` whose fields declare their rules with :func:`param`,
and whose ``__post_init__`` calls :func:`check_fields` (then checks rules across fields by
hand, raising :func:`field_error`)::

    @dataclass(frozen=True)
    class GaitOptions:
        min_stride_s: float = param(0.5, gt=0.0)
        max_stride_s: float = param(3.0, gt=0.0)
        flexion: str = param("negative", choices=("negative", "positive"))

        def __post_init__(self) -> None:
            check_fields(self)
            if self.max_stride_s <= self.min_stride_s:
                raise field_error(self, "max_stride_s", "must be > min_stride_s")

A record that exists is valid, and ``dataclasses.replace`` validates again. Files (TOML, JSON)
are read into pydantic models instead (``extra="forbid"``, ``schema_version``, errors naming the
field path), which then make records.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nmbc.errors import ConfigError

__all__ = ["Rule", "check_fields", "field_error", "param"]


@dataclass(frozen=True)
class Rule:
    """What a field's value must be (``None`` where a bound does not apply).

    Attributes
    ----------
    gt, ge, lt, le
        Bounds of a number (or of every element of an array).
    choices
        The allowed values (strings, usually).
    integer
        An ``int`` (not a bool).
    finite
        A number must be finite (NaN and infinity refused); on by default for numbers.
    optional
        ``None`` is allowed.
    """

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[Any, ...] | None = None
    integer: bool = False
    finite: bool = True
    optional: bool = False

    @property
    def numeric(self) -> bool:
        """Whether the value must be a number (or an array of numbers)."""
        return self.integer or any(b is not None for b in (self.gt, self.ge, self.lt, self.le))

    def text(self) -> str:
        """The rule in words: ``"a number > 0 and ≤ 1"``."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        parts = [
            f"{op} {b:g}"
            for op, b in ((">", self.gt), ("≥", self.ge), ("<", self.lt), ("≤", self.le))
            if b is not None
        ]
        what = "an integer" if self.integer else ("a finite number" if self.finite else "a number")
        return what + (" " + " and ".join(parts) if parts else "")

    def broken_by(self, value: Any) -> str | None:
        """Why ``value`` breaks the rule (a short phrase), or ``None`` if it does not."""
        if value is None:
            return None if self.optional else "is required"
        if self.choices is not None:
            return None if value in self.choices else "is not allowed"
        if not self.numeric:
            return None
        if isinstance(value, bool | np.bool_) or not isinstance(
            value, int | float | np.integer | np.floating | np.ndarray | tuple | list
        ):
            return "is not a number"
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError):
            return "is not a number"
        if arr.dtype.kind not in "iuf":
            return "is not a number"
        if self.integer and arr.dtype.kind not in "iu":
            return "is not an integer"
        if self.finite and not np.all(np.isfinite(arr)):
            return "is not finite"
        with np.errstate(invalid="ignore"):
            ok = np.ones(arr.shape, dtype=bool)
            if self.gt is not None:
                ok &= arr > self.gt
            if self.ge is not None:
                ok &= arr >= self.ge
            if self.lt is not None:
                ok &= arr < self.lt
            if self.le is not None:
                ok &= arr <= self.le
        return None if bool(np.all(ok)) else "is out of range"


def param(
    default: Any = dataclasses.MISSING,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: Sequence[Any] | None = None,
    integer: bool = False,
    finite: bool = True,
    optional: bool | None = None,
    default_factory: Any = dataclasses.MISSING,
    **field_kwargs: Any,
) -> Any:
    """A dataclass field with a :class:`Rule` (checked by :func:`check_fields`).

    ``optional`` defaults to whether the default is ``None``. Other keywords go to
    :func:`dataclasses.field`.
    """
    rule = Rule(
        gt, ge, lt, le,
        tuple(choices) if choices is not None else None,
        integer, finite,
        default is None if optional is None else optional,
    )  # fmt: skip
    metadata = {**field_kwargs.pop("metadata", {}), "rule": rule}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata, **field_kwargs)
    return dataclasses.field(default=default, metadata=metadata, **field_kwargs)


def _label(record: Any) -> str:
    return getattr(type(record), "_label", f"{type(record).__name__} parameter")


def field_error(record: Any, name: str, rule: str, value: Any = dataclasses.MISSING) -> ConfigError:
    """A :class:`ConfigError` naming the record's field: ``"X parameter 'f' must be …, got …"``.

    ``rule`` is said after the field's name (``"must be > min_stride_s"``); ``value`` defaults to
    the field's. A record class may set ``_label`` (``"assistance parameter"``) to name itself.
    """
    v = getattr(record, name) if value is dataclasses.MISSING else value
    return ConfigError(f"{_label(record)} '{name}' {rule}, got {v!r}")


def check_fields(record: Any, element_names: Sequence[str] | None = None) -> None:
    """Check every field declared with :func:`param`, in field order.

    Parameters
    ----------
    record
        The dataclass instance (from its ``__post_init__``).
    element_names
        For fields holding one value per element (arrays), the elements' names, so that an
        error says which element (``"at 'soleus_r'"``) instead of its index.

    Raises
    ------
    ConfigError
        The first field that breaks its rule, naming it, the rule and the value.
    """
    for f in dataclasses.fields(record):
        rule = f.metadata.get("rule")
        if rule is None:
            continue
        value = getattr(record, f.name)
        why = rule.broken_by(value)
        if why is None:
            continue
        shown: Any = value
        arr = np.asarray(value) if isinstance(value, np.ndarray | tuple | list) else None
        if arr is not None and arr.dtype.kind in "iuf" and arr.size > 1:
            flat = arr.reshape(-1)
            bad = [i for i, x in enumerate(flat) if rule.broken_by(x.item()) is not None]
            i = bad[0] if bad else 0
            at = element_names[i] if element_names is not None and i < len(element_names) else i
            raise ConfigError(
                f"{_label(record)} '{f.name}' must be {rule.text()}, got {flat[i].item()!r} "
                f"at {at!r}"
            )
        raise field_error(record, f.name, f"must be {rule.text()}", shown)
