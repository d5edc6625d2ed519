"""JSON for results: NaN and inf become ``null``, numpy values plain numbers, paths strings.

Shared by the CLI's ``--json`` output and the library's own JSON files (``nmbc.batch``), so that
the library does not depend on the CLI.
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any

__all__ = ["dumps"]


def _default(obj: Any) -> Any:
    np = sys.modules.get("numpy")  # numpy values exist only if numpy is loaded: never import it
    if np is not None and isinstance(obj, np.ndarray):
        return obj.tolist()
    if np is not None and isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, "__fspath__"):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _clean(obj: Any) -> Any:
    # JSON has no NaN: report it as null rather than emitting invalid JSON.
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    np = sys.modules.get("numpy")  # no numpy loaded: no numpy values to convert
    if np is None:
        return obj
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj


def dumps(payload: Any) -> str:
    """Serialise a result as indented JSON (NaN/inf become ``null``)."""
    return json.dumps(_clean(payload), indent=2, default=_default, allow_nan=False)
