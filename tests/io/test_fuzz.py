"""Fuzzing the readers: any text either reads or raises the named DataError, and any trial,
muscle or excitation either holds plausible numbers or is refused naming where."""

from __future__ import annotations

import contextlib
import math
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st

from nmbc.errors import DataError
from nmbc.io.sto import read_table

_cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(["", "x", "nan", "1e400", "--1", "0x1", "1_0", "1,5", "\t", "  "]),
    st.text(alphabet=" \t0123456789.eE+-naifx/", max_size=8),
)
_header = st.lists(
    st.one_of(
        st.sampled_from(
            [
                "version=1",
                "version=3",
                "inDegrees=yes",
                "inDegrees=no",
                "inDegrees=maybe",
                "nRows=3",
                "nColumns=3",
                "nColumns=x",
                "title",
                "",
                "DataType=double",
                "endheader",
                "ENDHEADER ",
            ]
        ),
        st.text(max_size=20),
    ),
    max_size=6,
)


@st.composite
def sto_text(draw) -> str:
    head = draw(_header)
    if draw(st.booleans()):
        head.append("endheader")
    n_cols = draw(st.integers(0, 4))
    labels = ["time"] + [
        draw(st.sampled_from(["a", "b", "/j/x/q/value", "q", "time", "c d"])) for _ in range(n_cols)
    ]
    rows = []
    for _ in range(draw(st.integers(0, 5))):
        width = draw(st.integers(max(0, n_cols - 1), n_cols + 2))
        rows.append(
            draw(st.sampled_from(["\t", " ", "  \t "])).join(draw(_cells) for _ in range(width))
        )
    sep = draw(st.sampled_from(["\t", " "]))
    return "\n".join([*head, sep.join(labels), *rows]) + draw(st.sampled_from(["", "\n", "\r\n"]))


@settings(max_examples=400, deadline=None)
@given(sto_text())
def test_reader_raises_only_data_error(text: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "f.sto"
        p.write_text(text)
        try:
            t = read_table(p)
        except DataError as exc:
            assert str(p) in str(exc)
            return
        assert t.n_rows >= 1
        assert t.data.shape == (t.n_rows, len(t.labels))


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=200))
def test_reader_on_bytes(blob: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "f.mot"
        p.write_bytes(blob)
        with contextlib.suppress(DataError):
            read_table(p)


# ------------------------------------------------------------- plausibility (issue 15 #5)
# The bounds as docs say them (nmbc.io.plausibility), written out here on purpose.
ANKLE_DEG, KNEE_DEG = 60.0, 140.0
MAX_MOMENT, MAX_FORCE, MAX_EMG, MAX_TRANSLATION = 5000.0, 1e5, 1e7, 1000.0

_values = st.one_of(
    st.floats(-2.0, 2.0, allow_nan=False),
    st.floats(-200.0, 200.0, allow_nan=False),
    st.sampled_from([1e308, -1e308, 1e6, -1e6, 5000.5, 1e-300, 0.0, 59.9, 140.5, 2 * math.pi]),
)


@st.composite
def trial_files(draw):
    """A small trial of plausible numbers, with up to two cells replaced by anything."""
    n = draw(st.integers(1, 25))
    cols = {
        "emg": ["ch_a", "ch_b"],
        "ik": ["ankle_angle_r", "knee_angle_r", "pelvis_tx"],
        "id": ["ankle_angle_r_moment", "pelvis_ty_force"],
    }
    degrees = draw(st.sampled_from(["inDegrees=yes", "inDegrees=no", None]))
    scale = 1.0 if degrees == "inDegrees=yes" else math.pi / 180.0
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    data = {
        "emg": rng.uniform(0.0, 1.0, (n, 2)),
        "ik": np.column_stack(
            [rng.uniform(-50, 50, n) * scale, rng.uniform(-130, 0, n) * scale, rng.uniform(0, 5, n)]
        ),
        "id": np.column_stack([rng.uniform(-200, 50, n), rng.uniform(0, 1500, n)]),
    }
    for _ in range(draw(st.integers(0, 2))):
        k = draw(st.sampled_from(sorted(cols)))
        data[k][draw(st.integers(0, n - 1)), draw(st.integers(0, len(cols[k]) - 1))] = draw(_values)
    return n, cols, {k: v.tolist() for k, v in data.items()}, degrees


def _write_sto(path: Path, labels, rows, header) -> None:
    lines = [*header, "endheader", "\t".join(["time", *labels])]
    lines += ["\t".join([repr(0.01 * i), *map(repr, row)]) for i, row in enumerate(rows)]
    path.write_text("\n".join(lines) + "\n")


@settings(max_examples=150, deadline=None)
@given(trial_files())
def test_a_trial_is_refused_or_holds_plausible_numbers(files) -> None:
    """Any trial either loads with every number in its plausible range, or is refused with a
    DataError naming the file (and the column and row, or the trial's length)."""
    from nmbc.io.trial import load_trial

    _, cols, data, degrees = files
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        _write_sto(folder / "emgFilt.sto", cols["emg"], data["emg"], ["emg"])
        _write_sto(folder / "ik.sto", cols["ik"], data["ik"], [h for h in [degrees] if h])
        _write_sto(folder / "id.sto", cols["id"], data["id"], ["id"])
        try:
            trial = load_trial(folder)
        except DataError as exc:
            msg = str(exc)
            assert str(folder) in msg
            if "plausible" in msg or "degrees" in msg:  # a range rule: where exactly
                assert "column '" in msg and "row " in msg, msg
            event("refused")
            return
    assert trial.n_frames >= 10 and trial.duration >= 0.1 - 1e-9
    assert np.all(np.abs(trial.emg.values) <= MAX_EMG)
    ang = np.degrees(trial.angles.values)
    assert np.all(np.abs(ang[:, 0]) <= ANKLE_DEG + 1e-9)
    assert np.all(np.abs(ang[:, 1]) <= KNEE_DEG + 1e-9)
    assert np.all(np.abs(trial.angles.values[:, 2]) <= MAX_TRANSLATION)
    assert np.all(np.abs(trial.torques["ankle_angle_r"]) <= MAX_MOMENT)
    assert np.all(np.abs(trial.torques["pelvis_ty"]) <= MAX_FORCE)
    if degrees is None:  # without inDegrees, angles beyond a full turn are refused
        raw = np.array(data["ik"])[:, :2]
        assert np.all(np.abs(raw) <= 2 * math.pi)
    event("loaded")


_param = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(1e-4, 1e5),
    st.sampled_from([1e308, 1e-300, 0.0, -1.0, 1.0, 0.6, 0.0049, 1.5707961522619713]),
)


@settings(max_examples=300, deadline=None)
@given(f=_param, lopt=_param, lts=_param, penn=_param)
def test_muscle_parameters_are_refused_or_plausible(f, lopt, lts, penn) -> None:
    """Any muscle either validates with plausible parameters or is refused naming the field."""
    from nmbc.errors import ConfigError
    from nmbc.model.subject import Subject

    params = {
        "max_isometric_force": f,
        "optimal_fiber_length": lopt,
        "tendon_slack_length": lts,
        "pennation_angle": penn,
    }
    try:
        s = Subject.from_dict(
            {
                "schema_version": 1, "name": "x", "geometry": "g.json",
                "dofs": {"q": ["m"]}, "channels": {"c": ["m"]}, "muscles": {"m": params},
            }
        )  # fmt: skip
    except ConfigError as exc:
        assert any(f"muscles.m.{k}" in str(exc) for k in params), str(exc)
        return
    m = s.data.muscles["m"]
    assert 1.0 <= m.max_isometric_force <= 5e4
    assert 0.005 <= m.optimal_fiber_length <= 0.6
    assert 0.0 < m.tendon_slack_length <= 1.0
    assert 0.0 <= m.pennation_angle <= math.radians(60.0)


@settings(max_examples=200, deadline=None)
@given(
    emg=st.lists(st.tuples(_values, _values), min_size=1, max_size=20),
    mvc=st.tuples(st.floats(1e-300, 10.0), st.floats(1e-300, 10.0)),
)
def test_excitations_are_refused_or_within_range(emg, mvc) -> None:
    """Envelope ÷ MVC is refused outside [-1, 10] (naming the channel), else used clipped."""
    from importlib import resources

    from nmbc.io.trial import Signals
    from nmbc.model.emgdriven import EmgDrivenModel
    from nmbc.model.subject import Subject

    geometry = resources.files("nmbc") / "data" / "geometry" / "gait2392_lowerleg.json"
    muscle = {"max_isometric_force": 3549.0, "optimal_fiber_length": 0.05,
              "tendon_slack_length": 0.25, "pennation_angle": 0.4363}  # fmt: skip
    subj = Subject.from_dict(
        {
            "schema_version": 1, "name": "x", "geometry": str(geometry),
            "dofs": {"ankle_angle_r": ["soleus_r", "tib_ant_r"]},
            "channels": {"a": ["soleus_r"], "b": ["tib_ant_r"]},
            "muscles": {"soleus_r": muscle, "tib_ant_r": muscle},
            "emg": {"mvc": {"a": mvc[0], "b": mvc[1]}},
        }
    )  # fmt: skip
    values = np.array(emg, dtype=float)
    with np.errstate(over="ignore"):
        ratio = values / np.array(mvc)
    try:
        x = EmgDrivenModel(subj).channel_excitations(Signals(("a", "b"), values, "emg.sto"))
    except DataError as exc:
        assert "emg.sto" in str(exc) and ("column 'a'" in str(exc) or "column 'b'" in str(exc))
        assert not np.all((ratio >= -1.0) & (ratio <= 10.0))
        return
    assert np.all((ratio >= -1.0) & (ratio <= 10.0))
    assert np.all(np.isfinite(x)) and np.all((x >= 0.0) & (x <= 10.0))
