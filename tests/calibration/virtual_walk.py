"""The virtual walking case shared by the two-leg calibration test and the ensemble tests: the
generic two-leg subject (stiff tendon, shape factor −1) with given strengths, and trials built
in memory from the virtual gait templates (EMG of both legs' four ankle muscles, both ankles and
knees)."""

from __future__ import annotations

import numpy as np

from nmbc.io.trial import Signals, Trial
from nmbc.model.subject import Subject
from nmbc.virtual.person import generic_subject
from nmbc.virtual.templates import gait_phase, gait_template


def strength_subject(strengths: dict[str, float]) -> Subject:
    """The generic lower-leg subject shipped with nmbc (gait2392, 14 MTUs, both ankles), stiff
    tendon, shape factor −1, the given strengths by muscle (0.8 for the others)."""
    generic = generic_subject()
    muscles = {
        name: m.model_copy(update={"strength": strengths.get(name[:-2], 0.8), "shape_factor": -1.0})
        for name, m in generic.data.muscles.items()
    }
    model = generic.data.model.model_copy(update={"tendon": "stiff"})
    return Subject(
        generic.data.model_copy(update={"muscles": muscles, "model": model}), generic.path
    )


def walking_trial(name: str, speed: float, seconds: float) -> Trial:
    """``seconds`` of virtual walking at ``speed`` m/s, 100 Hz, without torques."""
    t = np.arange(0.0, seconds, 0.01)
    tpl = gait_template(speed, 0.0)
    emg, names, ang = [], [], {}
    for side, shift in (("r", 0.0), ("l", 0.5)):
        phase = gait_phase(t, np.full(t.size, speed), shift)
        for m in ("soleus", "med_gas", "lat_gas", "tib_ant"):
            names.append(f"{m}_{side}")
            emg.append(tpl.emg(m, phase))
        ang[f"ankle_angle_{side}"] = tpl.ankle_angle(phase)
        ang[f"knee_angle_{side}"] = tpl.knee_angle(phase)
    return Trial(
        name=name,
        time=t,
        emg=Signals(tuple(names), np.column_stack(emg), "virtual"),
        angles=Signals(tuple(ang), np.column_stack(list(ang.values())), "virtual"),
    )
