"""Import CEINMS and CEINMS-RT subject files (XML) as nmbc subjects.

Two dialects are read:

* CEINMS-RT (``NMSmodel.xsd``): ``muscleDefault`` (``percentageChange``, ``damping``, ``Curve``),
  ``muscles/muscle`` (``C1``, ``C2``, ``shapeFactor``, ``optimalFiberLength``, ``pennationAngle``
  in **degrees**, ``tendonSlackLength``, ``maxIsometricForce``, ``strengthCoefficient``),
  ``DoFs/DoF`` (``name``, ``muscleSequence``) and ``Channels/Channel`` (EMG channel → muscles).
* CEINMS 0.9+ (``subject.xsd``): ``mtuDefault`` (``emDelay``, ``percentageChange``, ``damping``,
  ``curve``), ``mtuSet/mtu`` (``c1``, ``c2``, ``optimalFibreLength``, ``pennationAngle`` with a
  ``unit`` attribute, **rad** by default, optional ``emDelay``), ``dofSet/dof`` (``mtuNameSet``);
  it has no channels, so each muscle gets a channel of its own name (logged).

Element names are matched case-insensitively and with the Fibre/Fiber spellings. Only the
muscles that act on a degree of freedom are imported, in the file's muscle order. Muscles with
equal strength coefficients form one strength group (CEINMS calibrates strength per group).
"""

from __future__ import annotations

import logging
import math
import os
import xml.etree.ElementTree as ET
from os import PathLike
from pathlib import Path
from typing import Any

from nmbc.errors import ConfigError
from nmbc.model.subject import Subject, subject_file
from nmbc.muscle.curves import ACTIVE_FORCE_LENGTH, FORCE_VELOCITY, PASSIVE_FORCE_LENGTH

__all__ = ["import_ceinms_subject", "read_ceinms_max_emg"]

log = logging.getLogger(__name__)


def _norm(tag: str) -> str:
    tag = tag.split("}")[-1]  # drop a namespace
    return tag.lower().replace("fibre", "fiber")


def _child(elem: ET.Element, *names: str) -> ET.Element | None:
    wanted = {_norm(n) for n in names}
    for c in elem:
        if _norm(c.tag) in wanted:
            return c
    return None


def _children(elem: ET.Element, *names: str) -> list[ET.Element]:
    wanted = {_norm(n) for n in names}
    return [c for c in elem if _norm(c.tag) in wanted]


def _text(
    elem: ET.Element, path: Path, where: str, *names: str, required: bool = True
) -> str | None:
    c = _child(elem, *names)
    if c is None or c.text is None or not c.text.strip():
        if required:
            raise ConfigError(f"{path}: {where}: missing <{names[0]}>")
        return None
    return c.text.strip()


def _number(elem, path: Path, where: str, *names: str, required: bool = True) -> float | None:
    text = _text(elem, path, where, *names, required=required)
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{path}: {where}.{names[0]}: '{text}' is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{path}: {where}.{names[0]}: {text} is not finite")
    return value


def _strength_groups(strengths: dict[str, float]) -> dict[str, str]:
    groups: dict[float, list[str]] = {}
    for name, s in strengths.items():
        groups.setdefault(round(s, 12), []).append(name)
    out = {}
    for members in groups.values():
        label = members[0] if len(members) == 1 else f"{members[0]}_group"
        for m in members:
            out[m] = label
    return out


def _curves(default: ET.Element | None, path: Path) -> dict[str, Any] | None:
    if default is None:
        return None
    known = {
        "activeforcelength": ("active_force_length", ACTIVE_FORCE_LENGTH),
        "passiveforcelength": ("passive_force_length", PASSIVE_FORCE_LENGTH),
        "forcevelocity": ("force_velocity", FORCE_VELOCITY),
    }
    found: dict[str, Any] = {}
    for curve in _children(default, "Curve"):
        name = (_text(curve, path, "curve", "name") or "").lower()
        if name not in known:
            log.warning(
                "%s: curve '%s' is not used by nmbc (tendon curves are built in)", path, name
            )
            continue
        try:
            xs = [float(v) for v in (_text(curve, path, name, "xPoints") or "").split()]
            ys = [float(v) for v in (_text(curve, path, name, "yPoints") or "").split()]
        except ValueError:
            raise ConfigError(f"{path}: curve {name}: points must be numbers") from None
        key, default_pts = known[name]
        if len(xs) == len(default_pts[0]) and all(
            math.isclose(a, b, rel_tol=0, abs_tol=1e-9)
            for a, b in zip(xs + ys, list(default_pts[0]) + list(default_pts[1]), strict=True)
        ):
            continue  # the paper's points: nothing to store
        found[key] = {"x": xs, "y": ys}
    return found or None


def import_ceinms_subject(
    xml_path: str | PathLike[str],
    geometry: str | PathLike[str],
    output: str | PathLike[str] | None = None,
    *,
    name: str | None = None,
    tendon: str = "stiff",
    mode: str = "ceinms-rt",
    max_emg: dict[str, float] | None = None,
) -> Subject:
    """Read a CEINMS(-RT) subject XML into an nmbc :class:`Subject`.

    Parameters
    ----------
    xml_path
        The CEINMS subject file.
    geometry
        The nmbc geometry file for these muscles; stored relative to ``output``'s folder.
    output
        Where the subject will be written (only used to make ``geometry`` relative).
    name
        Subject name; the XML file's stem by default.
    tendon, mode
        ``[model]`` settings. The defaults (stiff tendon, CEINMS-RT mode) reproduce CEINMS-RT's
        default execution; use ``mode="nmbc"`` for nmbc's own curves and velocity.
    max_emg
        Peak envelope per channel (CEINMS-RT's ``maxEMG``); 1.0 for every channel if omitted.

    Raises
    ------
    ConfigError
        For a missing file, malformed XML or missing/invalid fields (named with their path).
    """
    path = Path(xml_path)
    if not path.is_file():
        raise ConfigError(f"{path}: CEINMS subject file not found")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ConfigError(f"{path}: not valid XML: {exc}") from None
    if _norm(root.tag) != "subject":
        raise ConfigError(f"{path}: root element is <{root.tag}>, expected <subject>")

    default = _child(root, "muscleDefault", "mtuDefault")
    damping = 0.5
    shift = 0.15
    default_delay = 0.0
    if default is not None:
        damping = _number(default, path, "muscleDefault", "damping", required=False) or damping
        pc = _number(default, path, "muscleDefault", "percentageChange", required=False)
        shift = shift if pc is None else pc
        dd = _number(default, path, "muscleDefault", "emDelay", required=False)
        default_delay = 0.0 if dd is None else dd

    muscle_set = _child(root, "muscles", "mtuSet")
    if muscle_set is None:
        raise ConfigError(f"{path}: no <muscles> (or <mtuSet>) element")
    rt_dialect = _norm(muscle_set.tag) == "muscles"
    all_muscles: dict[str, ET.Element] = {}
    for i, m in enumerate(_children(muscle_set, "muscle", "mtu")):
        mname = _text(m, path, f"muscles[{i}]", "name")
        assert mname is not None
        all_muscles[mname] = m

    dof_set = _child(root, "DoFs", "dofSet")
    if dof_set is None:
        raise ConfigError(f"{path}: no <DoFs> (or <dofSet>) element")
    dofs: dict[str, list[str]] = {}
    for i, d in enumerate(_children(dof_set, "DoF", "dof")):
        dname = _text(d, path, f"DoFs[{i}]", "name")
        seq = _text(d, path, f"DoFs.{dname}", "muscleSequence", "mtuNameSet") or ""
        members = seq.split()
        for m in members:
            if m not in all_muscles:
                raise ConfigError(f"{path}: DoF '{dname}' lists muscle '{m}', not in <muscles>")
        dofs[str(dname)] = members
    used = {m for members in dofs.values() for m in members}
    order = [m for m in all_muscles if m in used]

    muscles: dict[str, dict[str, Any]] = {}
    strengths: dict[str, float] = {}
    for mname in order:
        m = all_muscles[mname]
        where = f"muscles.{mname}"
        penn_elem = _child(m, "pennationAngle")
        penn = _number(m, path, where, "pennationAngle")
        unit = (penn_elem.get("unit") if penn_elem is not None else None) or (
            "deg" if rt_dialect else "rad"
        )
        if unit not in ("deg", "rad"):
            raise ConfigError(f"{path}: {where}.pennationAngle: unit '{unit}' (deg or rad)")
        assert penn is not None
        penn_rad = math.radians(penn) if unit == "deg" else penn
        delay = _number(m, path, where, "emDelay", required=False)
        strength = _number(m, path, where, "strengthCoefficient")
        assert strength is not None
        strengths[mname] = strength
        muscles[mname] = {
            "max_isometric_force": _number(m, path, where, "maxIsometricForce"),
            "optimal_fiber_length": _number(m, path, where, "optimalFiberLength"),
            "tendon_slack_length": _number(m, path, where, "tendonSlackLength"),
            "pennation_angle": penn_rad,
            "damping": damping,
            "shape_factor": _number(m, path, where, "shapeFactor"),
            "strength": strength,
            "c1": _number(m, path, where, "C1"),
            "c2": _number(m, path, where, "C2"),
            "delay": default_delay if delay is None else delay,
        }
    groups = _strength_groups(strengths)
    for mname in muscles:
        muscles[mname]["strength_group"] = groups[mname]

    channel_set = _child(root, "Channels", "channels")
    channels: dict[str, list[str]] = {}
    if channel_set is not None:
        for i, c in enumerate(_children(channel_set, "Channel", "channel")):
            cname = _text(c, path, f"Channels[{i}]", "name")
            seq = _text(c, path, f"Channels.{cname}", "muscleSequence", "mtuNameSet") or ""
            members = [m for m in seq.split() if m in muscles]
            unknown = [m for m in seq.split() if m not in all_muscles]
            if unknown:
                raise ConfigError(
                    f"{path}: channel '{cname}' drives '{unknown[0]}', not in <muscles>"
                )
            if members:
                channels[str(cname)] = members
    else:
        log.warning("%s: no <Channels>: each muscle gets an EMG channel of its own name", path)
        channels = {m: [m] for m in muscles}

    out_dir = Path(output).parent if output is not None else Path.cwd()
    geo = Path(geometry)
    try:
        geo_text = os.path.relpath(geo.resolve(), out_dir.resolve())
    except ValueError:  # different drives on Windows
        geo_text = str(geo.resolve())
    mvc = {c: float((max_emg or {}).get(c, 1.0)) for c in channels}
    subject = subject_file(
        name=name or path.stem,
        geometry=geo_text.replace(os.sep, "/"),
        muscles=muscles,
        dofs=dofs,
        channels=channels,
        model={"mode": mode, "tendon": tendon, "optimal_fiber_length_shift": shift},
        emg={"mvc": mvc, "above_one": "keep", "below_zero": "keep"},
        description=f"Imported from CEINMS subject {path.name}",
        curves=_curves(default, path),
    )
    # The geometry path is relative to output's folder: the subject is that file's, so that it
    # resolves there before it is saved too (not against the caller's working directory).
    return subject if output is None else Subject(subject.data, Path(output))


def read_ceinms_max_emg(xml_path: str | PathLike[str], channels: list[str]) -> dict[str, float]:
    """CEINMS-RT's per-channel ``maxEMG`` (``executionEMG.xml``), in channel order."""
    path = Path(xml_path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(f"{path}: cannot read the EMG execution file: {exc}") from None
    text = _text(root, path, "executionEMG", "maxEMG")
    try:
        values = [float(v) for v in (text or "").split()]
    except ValueError:
        raise ConfigError(f"{path}: maxEMG must be numbers") from None
    if len(values) < len(channels):
        raise ConfigError(f"{path}: maxEMG has {len(values)} values for {len(channels)} channels")
    return dict(zip(channels, values[: len(channels)], strict=True))
