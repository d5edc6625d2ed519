"""Raw EMG or processed envelopes: decided by the samples (sign, mean vs SD, spectrum), not the
rate alone, and said in words. Issue 17 item 5: 2 kHz envelopes were band-passed and rectified.

The signals are made here with scipy alone (band-limited noise under a gait-like amplitude, its
rectified version, and its envelope by scipy's own filters), independent of nmbc's chain.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from cli_runner import run
from nmbc.emg import EmgProcessor, EmgRecording, EmgSettings, load_emg
from nmbc.emg.recording import channel_evidence, detect_input_kind
from nmbc.errors import DataError
from nmbc.io.sto import Table, read_table, write_table

RATE = 2000.0
NAMES = ("soleus_r", "tib_ant_r", "med_gas_r")


def _signals(seed: int = 3, seconds: float = 8.0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE)
    t = np.arange(n) / RATE
    band = signal.butter(4, [20, 450], "bandpass", fs=RATE, output="sos")
    noise = signal.sosfiltfilt(band, rng.normal(size=(n, len(NAMES))), axis=0)
    phase = np.array([0.0, 0.5, 0.1])  # each muscle bursts at its own phase of a 1 Hz stride
    amp = 0.1 + np.clip(np.sin(2 * np.pi * (t[:, None] - phase[None, :])), 0.0, None) ** 2
    raw = 2e-4 * noise * amp  # volts, zero mean
    rect = np.abs(raw)
    low = signal.butter(2, 6, "lowpass", fs=RATE, output="sos")
    env = np.maximum(signal.sosfiltfilt(low, rect, axis=0), 0.0)
    env /= env.max(axis=0)  # normalised envelopes, peak 1, as a lab exports them
    return {"t": t, "raw": raw, "rect": rect, "env": env}


def _rec(t: np.ndarray, x: np.ndarray, source: str = "x.sto") -> EmgRecording:
    return EmgRecording(NAMES, x, RATE, t, source=source)


def test_2khz_envelopes_are_envelopes_and_the_reason_says_what_was_seen() -> None:
    s = _signals()
    kind, reason = detect_input_kind(_rec(s["t"], s["env"]))
    assert kind == "envelope"
    assert "2000 Hz" in reason and "negative" in reason and "below 20 Hz" in reason
    assert "mean/SD" in reason
    for e in channel_evidence(_rec(s["t"], s["env"])):
        assert e.verdict == "envelope" and e.negative_fraction == 0.0 and e.low_share > 0.99


def test_raw_emg_is_raw_with_or_without_a_dc_offset() -> None:
    s = _signals()
    kind, reason = detect_input_kind(_rec(s["t"], s["raw"]))
    assert kind == "raw" and "broadband" in reason
    # An amplifier offset far above the signal leaves no sample below zero: still raw.
    kind, _ = detect_input_kind(_rec(s["t"], s["raw"] + 0.01))
    assert kind == "raw"


def test_rectified_emg_is_refused_naming_what_was_seen() -> None:
    s = _signals()
    with pytest.raises(DataError, match=r"x\.sto.*rectified but not smoothed.*--raw or --envelop"):
        detect_input_kind(_rec(s["t"], s["rect"]))


def test_channels_at_different_stages_are_refused_naming_each() -> None:
    s = _signals()
    mixed = np.column_stack([s["raw"][:, 0], s["env"][:, 1], s["raw"][:, 2]])
    with pytest.raises(DataError, match=r"soleus_r: raw.*tib_ant_r: envelope"):
        detect_input_kind(_rec(s["t"], mixed))


def test_processor_told_raw_warns_loudly_on_envelopes(caplog: pytest.LogCaptureFixture) -> None:
    s = _signals()
    rec = _rec(s["t"], s["env"], "env.sto")
    with caplog.at_level(logging.WARNING, logger="nmbc.emg.processor"):
        res = EmgProcessor(EmgSettings(input="raw")).process(rec)
    msg = " ".join(r.getMessage() for r in caplog.records)
    assert "env.sto" in msg and "look envelope" in msg and "noise" in msg
    assert any("look envelope" in n for n in res.notes)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="nmbc.emg.processor"):
        EmgProcessor(EmgSettings(input="raw")).process(_rec(s["t"], s["raw"]))
    assert not caplog.records  # raw EMG filtered as raw: nothing to say


def test_cli_passes_2khz_envelopes_through_unchanged(capsys, tmp_path: Path) -> None:
    s = _signals()
    src = write_table(tmp_path / "env2k.sto", Table(s["t"], s["env"], NAMES))
    out = tmp_path / "out.sto"
    code, _, err = run(capsys, "emg", "process", str(src), "-o", str(out))
    assert code == 0, err
    assert "processed envelopes, passed through" in err and "below 20 Hz" in err
    np.testing.assert_array_equal(read_table(out).data, read_table(src).data)
    # Told --raw, it filters (the user said so) but says loudly what it saw.
    code, _, err = run(capsys, "emg", "process", str(src), "--raw", "-o", str(out))
    assert code == 0 and "look envelope" in err


def test_cli_refuses_rectified_input(capsys, tmp_path: Path) -> None:
    s = _signals()
    src = write_table(tmp_path / "rect.sto", Table(s["t"], s["rect"], NAMES))
    code, _, err = run(capsys, "emg", "process", str(src), "-o", str(tmp_path / "o.sto"))
    assert code == 2 and "rectified" in err and "rect.sto" in err
    assert len(err.strip().splitlines()) == 1


def test_detection_reads_the_file_it_is_given(tmp_path: Path) -> None:
    # The same through load_emg (the rate from the printed time column).
    s = _signals(seconds=3.0)
    p = write_table(tmp_path / "e.sto", Table(s["t"], s["env"], NAMES))
    assert detect_input_kind(load_emg(p))[0] == "envelope"
