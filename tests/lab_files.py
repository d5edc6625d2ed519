"""Files of a "Rajagopal-style lab", written by the tests themselves (never copied from elsewhere).

Such a lab's trial differs from the CEINMS-RT example layout in every file:

* coordinates: an OpenSim 4.5 ``version=3`` table with path-style labels
  (``/jointset/ankle_r/ankle_angle_r/value`` and ``.../speed``), a stale ``nColumns`` header (a
  script dropped columns and kept the header), Rajagopal's extra coordinates
  (``knee_angle_r_beta``), angles in degrees;
* EMG: linear envelopes (non-negative, peak 1) at the EMG system's 2 kHz;
* ground reaction forces in OpenSim's ``ExternalLoads`` naming (``ground_force_r_vy``,
  ``ground_force_l_vy``, ...), at the force plates' 1 kHz;
* inverse dynamics at 100 Hz with ``_moment`` labels;
* file names of the lab's own choosing, tied together by a trial TOML.

The values come from the shared walk36 trial (read with nmbc's reader), re-expressed in this
layout: envelopes resampled to 2 kHz by a monotone (PCHIP) interpolation and scaled to peak 1,
the GRF interpolated to 1 kHz.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Coordinates of a Rajagopal-style model (lower body), with the joint each belongs to.
RAJAGOPAL_COORDINATES = (
    ("ground_pelvis", "pelvis_tilt"), ("ground_pelvis", "pelvis_list"),
    ("ground_pelvis", "pelvis_rotation"), ("ground_pelvis", "pelvis_tx"),
    ("ground_pelvis", "pelvis_ty"), ("ground_pelvis", "pelvis_tz"),
    ("hip_r", "hip_flexion_r"), ("hip_r", "hip_adduction_r"), ("hip_r", "hip_rotation_r"),
    ("walker_knee_r", "knee_angle_r"), ("patellofemoral_r", "knee_angle_r_beta"),
    ("ankle_r", "ankle_angle_r"), ("subtalar_r", "subtalar_angle_r"), ("mtp_r", "mtp_angle_r"),
    ("hip_l", "hip_flexion_l"), ("hip_l", "hip_adduction_l"), ("hip_l", "hip_rotation_l"),
    ("walker_knee_l", "knee_angle_l"), ("patellofemoral_l", "knee_angle_l_beta"),
    ("ankle_l", "ankle_angle_l"), ("subtalar_l", "subtalar_angle_l"), ("mtp_l", "mtp_angle_l"),
)  # fmt: skip

_TRANSLATIONS = {"pelvis_tx", "pelvis_ty", "pelvis_tz"}


def _write(path: Path, head: list[str], labels: list[str], time: np.ndarray, data: np.ndarray):
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join([*head, "endheader"]) + "\n")
        fh.write("\t".join(["time", *labels]) + "\n")
        np.savetxt(fh, np.column_stack([time, data]), fmt="%.12g", delimiter="\t")
    return path


def write_opensim45_coordinates(
    path: Path,
    time: np.ndarray,
    values: dict[str, np.ndarray],
    *,
    in_degrees: bool = True,
    speeds: bool = True,
    n_columns_header: int | None = 40,
) -> Path:
    """An OpenSim 4.5 coordinates table: ``version=3``, path-style labels.

    ``values`` holds each coordinate in rad (m for translations), in the order of
    :data:`RAJAGOPAL_COORDINATES` (coordinates absent from it get joint ``<name>_joint``);
    ``n_columns_header`` is written as ``nColumns`` whatever the real count (``None``: the true
    count).
    """
    joints = dict((c, j) for j, c in RAJAGOPAL_COORDINATES)
    labels, cols = [], []
    dt = np.gradient(time)
    for name, v in values.items():
        v = np.asarray(v, dtype=float)
        scale = 1.0 if (name in _TRANSLATIONS or not in_degrees) else 180.0 / np.pi
        joint = joints.get(name, f"{name}_joint")
        labels.append(f"/jointset/{joint}/{name}/value")
        cols.append(v * scale)
        if speeds:
            labels.append(f"/jointset/{joint}/{name}/speed")
            cols.append(np.gradient(v) / dt * scale)
    n_cols = len(labels) + 1 if n_columns_header is None else n_columns_header
    head = ["coordinates", "version=3", "OpenSimVersion=4.5-2024-01-10-34fd6af",
            "DataType=double", f"inDegrees={'yes' if in_degrees else 'no'}",
            f"nRows={len(time)}", f"nColumns={n_cols}"]  # fmt: skip
    return _write(path, head, labels, time, np.column_stack(cols))


def opensim45_coordinates_text(n_coords: int = 16) -> tuple[str, list[str], np.ndarray]:
    """A small random version=3 coordinates table (radians), its coordinates and values:
    ``2 * n_coords`` path-style labels (value, speed) under ``nColumns=40``."""
    rng = np.random.default_rng(45)
    coords = [f"q{k}_r" for k in range(n_coords)]
    labels = []
    for k, c in enumerate(coords):
        labels += [f"/jointset/joint{k}/{c}/value", f"/jointset/joint{k}/{c}/speed"]
    values = rng.normal(size=(5, len(labels)))
    head = ["coordinates", "version=3", "OpenSimVersion=4.5-2024-01-10-34fd6af", "DataType=double",
            "inDegrees=no", "nRows=5", "nColumns=40", "endheader"]  # fmt: skip
    rows = ["\t".join(f"{x:.12g}" for x in [0.01 * i, *values[i]]) for i in range(5)]
    return "\n".join([*head, "\t".join(["time", *labels]), *rows]) + "\n", coords, values


def write_lab_trial(
    folder: Path,
    walk36: Path,
    *,
    seconds: float | None = 12.0,
    emg_rate: float = 2000.0,
    grf_rate: float = 1000.0,
    toml: bool = True,
) -> dict[str, Path]:
    """Write a Rajagopal-style lab's trial of walk36 into ``folder`` (see the module docstring).

    Returns the paths: ``coordinates``, ``emg``, ``grf``, ``id`` and (``toml``) ``trial``, a
    trial TOML naming them. ``seconds`` keeps the first seconds of walk36 (``None``: all).
    """
    from scipy.interpolate import PchipInterpolator

    from nmbc.io.sto import read_table

    folder.mkdir(parents=True, exist_ok=True)
    ik = read_table(walk36 / "ik.sto")  # radians inside
    emg = read_table(walk36 / "emgFilt.sto")
    idt = read_table(walk36 / "id.sto")
    xld = read_table(walk36 / "XLD.mot")
    end = ik.time[-1] if seconds is None else ik.time[0] + seconds
    keep = ik.time <= end + 1e-9
    t = ik.time[keep]
    values = {}
    for _, name in RAJAGOPAL_COORDINATES:
        if name == "knee_angle_r_beta" or name == "knee_angle_l_beta":
            values[name] = ik.column(name[: -len("_beta")])[keep]  # the patella follows the knee
        elif ik.has(name):
            values[name] = ik.column(name)[keep]
    paths = {"coordinates": write_opensim45_coordinates(folder / "S01_walk_coordinates.sto", t,
                                                        values)}  # fmt: skip
    # 2 kHz envelopes: monotone interpolation (no overshoot below zero), peak 1 per channel.
    te = np.arange(emg.time[0], min(end, emg.time[-1]) + 1e-9, 1.0 / emg_rate)
    env = np.maximum(PchipInterpolator(emg.time, emg.data, axis=0)(te), 0.0)
    env /= env.max(axis=0)
    head = ["EMG envelopes", "version=3", "OpenSimVersion=4.5", "DataType=double",
            "inDegrees=no", f"nRows={te.size}", f"nColumns={emg.n_columns + 1}"]  # fmt: skip
    paths["emg"] = _write(folder / "S01_walk_emg_envelopes.sto", head, list(emg.labels), te, env)
    # Force plates in OpenSim's ExternalLoads naming, at 1 kHz.
    tg = np.arange(xld.time[0], min(end, xld.time[-1]) + 1e-9, 1.0 / grf_rate)
    cols, labels = [], []
    for side, prefix in (("r", ""), ("l", "l_")):
        for q in ("vx", "vy", "vz", "px", "py", "pz"):
            labels.append(f"ground_force_{side}_{q}")
            cols.append(np.interp(tg, xld.time, xld.column(f"{prefix}ground_force_{q}")))
        for q in ("x", "y", "z"):
            labels.append(f"ground_torque_{side}_{q}")
            cols.append(np.interp(tg, xld.time, xld.column(f"{prefix}ground_torque_{q}")))
    head = ["grf", "version=1", f"nRows={tg.size}", f"nColumns={len(labels) + 1}", "inDegrees=no"]
    paths["grf"] = _write(folder / "S01_walk_grf.mot", head, labels, tg, np.column_stack(cols))
    ki = idt.time <= end + 1e-9
    head = ["Inverse Dynamics Generalized Forces", "version=3", "OpenSimVersion=4.5",
            "DataType=double", "inDegrees=no", f"nRows={int(ki.sum())}",
            f"nColumns={idt.n_columns + 1}"]  # fmt: skip
    paths["id"] = _write(
        folder / "S01_walk_id.sto",
        head,
        [
            f"{lab}_moment" if not lab.endswith(("_moment", "_force")) else lab
            for lab in idt.source_labels
        ],
        idt.time[ki],
        idt.data[ki],
    )
    if toml:
        paths["trial"] = folder / "S01_walk.toml"
        paths["trial"].write_text(
            'name = "S01_walk"\n'
            f'emg = "{paths["emg"].name}"\n'
            f'angles = "{paths["coordinates"].name}"\n'
            f'torques = "{paths["id"].name}"\n'
            f'grf = "{paths["grf"].name}"\n'
            "[info]\n"
            'lab = "a Rajagopal-style lab (files written by tests/lab_files.py)"\n',
            encoding="utf-8",
        )
    return paths
