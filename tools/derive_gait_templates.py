"""Derive the virtual person's gait-cycle templates from the shared CEINMS-RT walking trials.

Source: CEINMS-RT/LowerLimbModel (commit 4056e1c, Apache-2.0), subject 06 of
https://doi.org/10.5281/zenodo.6457662, treadmill walking at 3.6 and 4.5 km/h (walk36, walk45).

For each trial: right-leg heel strikes from the vertical ground reaction force (rising through
50 N); strides whose duration is more than 15 % from the median are dropped; each stride's
signals are resampled to 0–100 % of the cycle (200 points) and averaged; the average is stored as
its first 12 Fourier harmonics. Right-leg EMG envelopes only exist in the data: the left leg is
the right leg shifted by half a cycle (a symmetry assumption stated in the demo's report).

Run from the repository root with the shared data beside it:

    python tools/derive_gait_templates.py ../shared/data/ceinmsrt-lowerlimb

It writes src/nmbc/data/virtual/gait_templates.json (derived numbers, not the data itself).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from nmbc.io.trial import load_trial

N_PHASE = 200
N_HARMONICS = 12
SIGNALS = {
    "ankle_angle": ("angles", "ankle_angle_r"),
    "knee_angle": ("angles", "knee_angle_r"),
    "ankle_moment": ("torques", "ankle_angle_r"),
    "soleus": ("emg", "soleus_r"),
    "med_gas": ("emg", "med_gas_r"),
    "lat_gas": ("emg", "lat_gas_r"),
    "tib_ant": ("emg", "tib_ant_r"),
}


def cycle_average(folder: Path) -> dict:
    trial = load_trial(folder)
    fy = trial.grf["ground_force_vy"]
    hs = np.flatnonzero((fy[1:] > 50.0) & (fy[:-1] <= 50.0)) + 1
    t_hs = trial.time[hs]
    durations = np.diff(t_hs)
    med = np.median(durations)
    keep = np.abs(durations - med) <= 0.15 * med
    phase = np.arange(N_PHASE) / N_PHASE
    out: dict[str, object] = {
        "trial": folder.name,
        "n_strides": int(keep.sum()),
        "stride_time_s": float(durations[keep].mean()),
        "stride_time_sd_s": float(durations[keep].std()),
    }
    signals: dict[str, dict] = {}
    for key, (group, name) in SIGNALS.items():
        values = getattr(trial, group)[name]
        cycles = []
        for k in np.flatnonzero(keep):
            t = t_hs[k] + phase * durations[k]
            cycles.append(np.interp(t, trial.time, values))
        mean = np.mean(cycles, axis=0)
        spec = np.fft.rfft(mean) / N_PHASE
        coeffs = spec[: N_HARMONICS + 1]
        recon = np.fft.irfft(
            np.concatenate([coeffs, np.zeros(N_PHASE // 2 + 1 - len(coeffs))]) * N_PHASE, n=N_PHASE
        )
        signals[key] = {
            "unit": "rad" if "angle" in key else "N·m" if "moment" in key else "envelope",
            "source_column": name,
            "cos": [float(2 * c.real) if i else float(c.real) for i, c in enumerate(coeffs)],
            "sin": [float(-2 * c.imag) if i else 0.0 for i, c in enumerate(coeffs)],
            "fit_rmse": float(np.sqrt(np.mean((recon - mean) ** 2))),
            "cycle_sd_mean": float(np.mean(np.std(cycles, axis=0))),
        }
    out["signals"] = signals
    return out


def main(root: str) -> None:
    base = Path(root)
    speeds = {"walk36": 3.6 / 3.6, "walk45": 4.5 / 3.6}
    result = {
        "format": "nmbc-gait-templates",
        "version": 1,
        "source": "CEINMS-RT/LowerLimbModel commit 4056e1c6 (Apache-2.0), subject 06 of "
        "doi:10.5281/zenodo.6457662; derived by tools/derive_gait_templates.py",
        "phase": "0 at right heel strike (vertical GRF rising through 50 N)",
        "series": "x(p) = sum_k cos[k] cos(2 pi k p) + sin[k] sin(2 pi k p), p in [0, 1)",
        "speeds": {},
    }
    for trial, speed in speeds.items():
        avg = cycle_average(base / trial)
        result["speeds"][f"{speed:.2f}"] = avg
    out = Path(__file__).resolve().parents[1] / "src/nmbc/data/virtual/gait_templates.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/ceinmsrt-lowerlimb")
