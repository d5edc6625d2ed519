"""Lazy package namespaces: a package's public names, imported from their module on first use.

``import nmbc`` or ``import nmbc.muscle`` then costs what the package's ``__init__`` itself needs
(nothing heavy), and a command imports scipy, numba, pydantic models or matplotlib only when it
touches a name that needs them. The same idea as scientific Python's ``lazy_loader`` (SPEC 1),
without the dependency: each ``__init__.py`` lists ``name → module`` once and gets its
``__getattr__``, ``__dir__`` and ``__all__`` from :func:`exports`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["exports"]


def exports(
    namespace: dict[str, Any], table: Mapping[str, tuple[str, ...]]
) -> tuple[Callable[[str], Any], Callable[[], list[str]], list[str]]:
    """``__getattr__``, ``__dir__`` and ``__all__`` for a package.

    Parameters
    ----------
    namespace
        The package's ``globals()``; a name is stored there once imported, so the next access
        is a plain attribute lookup.
    table
        ``{"module": ("Name", ...)}``: modules relative to the package (``".trial"``) or absolute.
    """
    package = namespace["__name__"]
    where = {name: module for module, names in table.items() for name in names}

    def getattr_(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module, package), name)
        namespace[name] = value
        return value

    def dir_() -> list[str]:
        return sorted(set(namespace) | set(where))

    return getattr_, dir_, sorted(where)
