"""Option values converted without pydantic where the result is certain (start-up, issue 19).

typer (0.2x) converts every command-line value through a pydantic ``TypeAdapter`` it builds on
first use. Importing pydantic and building the adapters costs 0.15–0.3 s per command: more than
importing numpy, and half of ``nmbc inspect``. :func:`install` replaces typer's
``build_runtime_param`` for the plain annotations nmbc's commands use (``str``, ``int``,
``float``, ``bool``, ``Path`` and lists or tuples of them) by converters that produce the value
typer's adapter would produce:

- a value of the annotated type (a default) is returned as is (``float`` from ``int`` as
  ``float(value)``, as pydantic's lax mode does);
- a string is converted only when it has the plain form (``-12``, ``0.5``, ``1e-3``) on which
  ``int()``/``float()`` and pydantic agree; a path goes through typer's own path checks
  (``exists``, ``dir_okay``, ...) with ``Path(value)``, which is what pydantic's validation is;
- anything else (``inf``, ``1_000``, `` 5``, an out-of-range number, a path that fails a check,
  an annotation not listed here) goes to typer's own pydantic adapter, built only then, so the
  accepted values and every error message stay typer's.

``tests/cli/test_coercion.py`` compares the two on each annotation the commands use.
Older typer versions (without ``typer._coercion``) convert through click and need none of this.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin

__all__ = ["install"]

_MISS = object()  # the fast converter is not sure: let typer's adapter decide
_INT = re.compile(r"-?[0-9]+", re.ASCII)
_FLOAT = re.compile(r"-?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)

Convert = Callable[[Any, Any, Any], Any]  # (value, param, ctx) -> value or _MISS


def _number(kind: type, info: Any) -> Convert:
    pattern = _INT if kind is int else _FLOAT
    low, high = info.min, info.max

    def convert(value: Any, param: Any, ctx: Any) -> Any:
        if type(value) is kind:
            out = value
        elif kind is float and type(value) is int:
            out = float(value)
        elif type(value) is str and pattern.fullmatch(value):
            out = kind(value)
        else:
            return _MISS
        if (low is not None or high is not None) and out != out:
            return _MISS  # NaN against a bound: typer's rule
        if (low is not None and out < low) or (high is not None and out > high):
            return _MISS  # out of range: typer's message (or its clamping)
        return out

    return convert


def _path(info: Any) -> Convert:
    from typer._click.exceptions import BadParameter
    from typer._param_types import coerce_cli_path

    def convert(value: Any, param: Any, ctx: Any) -> Any:
        if type(value) is str and value:
            value = Path(value)
        elif not isinstance(value, Path):
            return _MISS
        try:
            return coerce_cli_path(value, info, path_type=Path, param=param, ctx=ctx)
        except BadParameter:
            return _MISS  # the message names the value as typed: typer's own path

    return convert


def _leaf(annotation: Any, info: Any) -> Convert | None:
    if info.parser is not None:
        return None
    if annotation is str:
        return lambda value, param, ctx: value if type(value) is str else _MISS
    if annotation is bool:
        return lambda value, param, ctx: value if type(value) is bool else _MISS
    if annotation in (int, float):
        if info.clamp and (info.min is not None or info.max is not None):
            return None
        return _number(annotation, info)
    if annotation is Path and info.path_type is None:
        return _path(info)
    return None


def _converter(annotation: Any, info: Any) -> Convert | None:
    """A converter for ``annotation`` (as typer validates it), or ``None``: typer's adapter."""
    origin = get_origin(annotation)
    if origin is list:
        (item,) = get_args(annotation)
        one = _leaf(item, info)
        if one is None:
            return None

        def convert_list(value: Any, param: Any, ctx: Any) -> Any:
            if not isinstance(value, (list, tuple)):
                return _MISS
            out = [one(v, param, ctx) for v in value]
            return _MISS if any(v is _MISS for v in out) else out

        return convert_list
    if origin is tuple:
        items = [_leaf(t, info) for t in get_args(annotation)]
        if not items or any(f is None for f in items):
            return None

        def convert_tuple(value: Any, param: Any, ctx: Any) -> Any:
            if not isinstance(value, (list, tuple)) or len(value) != len(items):
                return _MISS
            out = tuple(f(v, param, ctx) for f, v in zip(items, value, strict=True))
            return _MISS if any(v is _MISS for v in out) else out

        return convert_tuple
    if origin is not None:
        return None
    return _leaf(annotation, info)


_installed = False
_typer_build: Callable[[Any], Any] | None = None  # typer's own build_runtime_param (tests)


def install() -> None:
    """Make typer convert the plain annotations without pydantic (idempotent; a no-op on typer
    versions that do not convert through pydantic)."""
    global _installed, _typer_build
    if _installed:
        return
    try:
        import typer.core as core
        from typer._coercion import RuntimeParam
    except ImportError:  # typer converts through click: nothing to replace
        _installed = True
        return
    original = getattr(core, "build_runtime_param", None)
    if original is None:
        _installed = True
        return

    @dataclass(frozen=True)
    class FastRuntimeParam(RuntimeParam):
        """Typer's runtime parameter with a converter in front of its (lazy) adapter."""

        convert: Convert = field(default=lambda value, param, ctx: _MISS)
        descriptor: Any = None
        _adapter: list[Any] = field(default_factory=list)

        def _coerce_value(self, value: Any, param: Any, ctx: Any) -> Any:
            out = self.convert(value, param, ctx)
            if out is not _MISS:
                return out
            if not self._adapter:
                self._adapter.append(original(self.descriptor))
            return self._adapter[0]._coerce_value(value, param=param, ctx=ctx)

    def build_runtime_param(descriptor: Any) -> Any:
        convert = None
        if descriptor.file_annotation is None:
            convert = _converter(descriptor.validation_annotation, descriptor.parameter_info)
        if convert is None:
            return original(descriptor)
        return FastRuntimeParam(
            parameter_info=descriptor.parameter_info,
            annotation=descriptor.annotation,
            convert=convert,
            descriptor=descriptor,
        )

    core.build_runtime_param = build_runtime_param
    _typer_build = original
    _installed = True
