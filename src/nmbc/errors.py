"""Exceptions and warnings of nmbc.

Every error a user can cause with a file, a setting or an argument is an :class:`NmbcError` whose
message names the file, the line or column, or the parameter. The CLI prints that one line and
exits with :attr:`NmbcError.exit_code` (2 for bad input, 3 for numerical failure, 4 for runtime or
safety failure).
"""

from __future__ import annotations

from os import PathLike

__all__ = [
    "ConfigError",
    "DataError",
    "EquilibriumError",
    "MissingExtraError",
    "NmbcError",
    "NotCalibratedError",
    "SafetyTrip",
]


class NmbcError(Exception):
    """Base class of all nmbc errors."""

    exit_code: int = 2


class DataError(NmbcError, ValueError):
    """A data file is malformed or lacks what is needed.

    Parameters
    ----------
    message
        What is wrong, in plain words.
    path
        The file, if any; prefixed to the message.
    line
        1-based line number in the file, if known.
    column
        Column label, if known.
    """

    def __init__(
        self,
        message: str,
        path: str | PathLike[str] | None = None,
        line: int | None = None,
        column: str | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.column = column
        where = []
        if self.path is not None:
            where.append(self.path)
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column '{column}'")
        prefix = ": ".join([", ".join(where)]) + ": " if where else ""
        super().__init__(prefix + message)


class ConfigError(NmbcError, ValueError):
    """A configuration or subject file, or a parameter, has a bad value."""


class MissingExtraError(NmbcError, ImportError):
    """An optional dependency is needed; the message says which extra to install."""

    def __init__(self, package: str, extra: str, purpose: str) -> None:
        super().__init__(
            f"{purpose} needs the '{package}' package: install it with pip install 'nmbc[{extra}]'"
        )
        self.package = package
        self.extra = extra


class EquilibriumError(NmbcError, ArithmeticError):
    """The fibre-tendon force equilibrium has no root where one is required."""

    exit_code = 3


class NotCalibratedError(NmbcError, ValueError, AttributeError):
    """A calibrator or estimator is used before ``fit``."""


class SafetyTrip(NmbcError, RuntimeError):
    """A safety check latched the exoskeleton command to zero."""

    exit_code = 4


def require(module: str, extra: str, purpose: str):
    """Import an optional dependency or raise :class:`MissingExtraError`.

    Parameters
    ----------
    module
        Importable module name, e.g. ``"opensim"``.
    extra
        The nmbc extra that provides it, e.g. ``"opensim"``.
    purpose
        What needs it, for the message ("Reading .osim models").
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(module, extra, purpose) from exc
