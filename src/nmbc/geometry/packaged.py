"""The geometry files shipped with nmbc (``src/nmbc/data/geometry/``), by name.

``resolve_geometry("gait2392_lowerleg")`` gives the shipped file; a path that exists is returned
as it is, so every ``--geometry`` option accepts either.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from os import PathLike
from pathlib import Path

from nmbc.errors import DataError

__all__ = ["PackagedGeometry", "packaged_geometries", "resolve_geometry"]


@dataclass(frozen=True)
class PackagedGeometry:
    """A shipped geometry: its name, file, source, muscles and fitted coordinate ranges (rad
    or m)."""

    name: str
    path: Path
    source: str
    muscles: tuple[str, ...]
    ranges: dict[str, tuple[float, float]]
    motion_types: dict[str, str]


def _folder() -> Path:
    return Path(str(resources.files("nmbc").joinpath("data", "geometry")))


def packaged_geometries() -> dict[str, Path]:
    """Name (file stem) → path of every shipped geometry file, sorted by name."""
    folder = _folder()
    if not folder.is_dir():
        return {}
    return {p.stem: p for p in sorted(folder.glob("*.json"))}


def describe_packaged() -> list[PackagedGeometry]:
    """What each shipped geometry holds (read from the files' headers, without numba)."""
    out = []
    for name, p in packaged_geometries().items():
        raw = json.loads(p.read_text(encoding="utf-8"))
        out.append(
            PackagedGeometry(
                name=name,
                path=p,
                source=str(raw.get("source", "")),
                muscles=tuple(m["name"] for m in raw.get("muscles", [])),
                ranges={c["name"]: tuple(c["range"]) for c in raw.get("coordinates", [])},
                motion_types={
                    c["name"]: c.get("motion_type", "rotational")
                    for c in raw.get("coordinates", [])
                },
            )
        )
    return out


def resolve_geometry(text: str | PathLike[str]) -> Path:
    """A geometry file from a path or the name of a shipped geometry.

    An existing file wins; otherwise ``NAME`` or ``NAME.json`` of a shipped geometry.

    Raises
    ------
    DataError
        Neither a file nor a shipped geometry (the message lists the shipped names).
    """
    p = Path(text)
    if p.is_file():
        return p
    shipped = packaged_geometries()
    key = p.name[:-5] if p.name.endswith(".json") else p.name
    if str(p.parent) in ("", ".") and key in shipped:
        return shipped[key]
    names = ", ".join(shipped) or "none"
    raise DataError(
        f"geometry file not found (nor a shipped geometry: {names}; see nmbc geometry list)", p
    )
