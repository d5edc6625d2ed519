"""``nmbc demo --ensemble N`` (issue 20, part 4): each virtual person calibrated as an ensemble
on a real Dask LocalCluster, every member stepped in the closed loop, band-aware assistance.

References, none of them the demo's own figures: the offline band of the recorded session
(``estimate_band``: every member of the saved ensemble subject over the recorded EMG and angles),
the band rule of ``docs/ensembles.md`` written out here from the recorded band, a fresh
assistance stage of the control configuration fed the recorded estimate (with and without the
band's scale), and the person's true torque written to the recording."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nmbc.errors import ConfigError

pytest.importorskip("control")
pytest.importorskip("distributed", reason="the 'distributed' extra")

MEMBERS = 3
SIDES = ("r", "l")
ANKLE = tuple(f"ankle_angle_{s}" for s in SIDES)
TICKS = 10  # 1 kHz ticks per 100 Hz model frame
KAPPA, RELEASE = 1.0, 0.5  # nmbc run's band rule defaults (Session, --band-strictness)


@pytest.fixture(scope="module")
def ensemble_demo(tmp_path_factory):
    from nmbc.virtual.demo import DemoConfig, run_demo, save_summary

    out = tmp_path_factory.mktemp("ensemble-demo")
    config = DemoConfig(
        subjects=1,
        condition_duration=5.0,
        transition_range=(2.0, 3.0),
        calibration_duration=8.0,
        max_evaluations=300,
        workers=2,
        ensemble=MEMBERS,
    )
    summaries = run_demo(config, out)  # a LocalCluster of 2 worker processes
    save_summary(summaries, config, out / "summary.json")
    return config, summaries, out


def _read(path):
    from nmbc.io.sto import read_table

    t = read_table(path)
    return np.asarray(t.time), dict(zip(t.labels, np.asarray(t.data).T, strict=True))


def _session(out, session: str):
    folder = out / "recordings" / f"subject1-{session}"
    t, bio = _read(folder / "torque_biological.sto")
    mean = np.column_stack([bio[d] for d in ANKLE])
    lower = np.column_stack([bio[f"{d}_band_lower"] for d in ANKLE])
    upper = np.column_stack([bio[f"{d}_band_upper"] for d in ANKLE])
    _, true = _read(folder / "torque_true.sto")
    _, scale = _read(folder / "band_scale.sto")
    tc, cmd = _read(folder / "command.sto")
    return {
        "folder": folder,
        "time": t,
        "mean": mean,
        "lower": lower,
        "upper": upper,
        "true": np.column_stack([true[d] for d in ANKLE]),
        "scale": np.column_stack([scale[d] for d in ANKLE]),
        "command": np.column_stack([cmd[d] for d in ANKLE]),
        "command_time": tc,
    }


def _rule_twin(mean, lower, upper, dt=0.01):
    """docs/ensembles.md: s = clip(1 − κ h/|τ̄|, 0, 1), h the half-width towards zero, falling
    at once and rising at most dt / release per frame."""
    raw = np.empty_like(mean)
    for k in range(mean.shape[0]):
        for j in range(mean.shape[1]):
            m = mean[k, j]
            h = max(m - lower[k, j], 0.0) if m >= 0 else max(upper[k, j] - m, 0.0)
            if m == 0.0:
                raw[k, j] = 0.0 if h > 0 else 1.0
            else:
                raw[k, j] = min(1.0, max(0.0, 1.0 - KAPPA * h / abs(m)))
    s = raw.copy()
    for k in range(1, s.shape[0]):
        s[k] = np.minimum(raw[k], s[k - 1] + dt / RELEASE)
    return raw, s


@pytest.mark.slow
def test_the_recording_holds_the_offline_band_of_the_saved_ensemble(ensemble_demo) -> None:
    from nmbc.io.trial import Signals, Trial
    from nmbc.model.band import estimate_band
    from nmbc.model.subject import load_subject

    _config, summaries, out = ensemble_demo
    subject = load_subject(out / "subjects" / "subject1_calibrated.toml")
    assert subject.n_members == MEMBERS
    assert summaries[0].band["members"] == MEMBERS
    assert summaries[0].band["compiled"] is True  # every member in one compiled call per frame
    assert summaries[0].calibration["ensemble"]["members"] == MEMBERS
    for session in ("non-assisted", "assisted"):
        rec = _session(out, session)
        lo, mean, hi = rec["lower"], rec["mean"], rec["upper"]
        assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
        assert np.all(lo <= mean) and np.all(mean <= hi)
        assert np.median(hi - lo) > 0.0
        # Offline, every member over the session's own EMG (the model normalises by the MVC
        # peaks: emg.sto holds normalised excitations) and angles.
        _, emg = _read(rec["folder"] / "emg.sto")
        _, ang = _read(rec["folder"] / "angles.sto")
        mvc = subject.mvc()
        channels = subject.channel_names
        env = np.column_stack([emg[c] for c in channels]) * mvc
        names = tuple(ang)
        angles = Signals(names, np.column_stack([ang[c] for c in names]), "ik")
        trial = Trial("session", rec["time"], Signals(channels, env, "emg"), angles, None, None)
        _, band = estimate_band(subject, trial)
        cols = [band.dofs.index(d) for d in ANKLE]
        np.testing.assert_allclose(mean, band.mean[:, cols], rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(lo, band.lower[:, cols], rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(hi, band.upper[:, cols], rtol=1e-6, atol=1e-5)


@pytest.mark.slow
def test_assistance_is_the_band_rule_within_the_limit_and_the_ratio(ensemble_demo) -> None:
    from dataclasses import replace

    from nmbc.control import Assistance, AssistanceParams, load_control_config

    _config, summaries, out = ensemble_demo
    s = summaries[0]
    ratio = s.support_ratio
    params = replace(AssistanceParams.from_config(load_control_config()), support_ratio=ratio)
    rec = _session(out, "assisted")
    mean, cmd = rec["mean"], rec["command"]
    assert cmd.shape == (mean.shape[0] * TICKS, 2)
    assert np.all(np.abs(cmd) <= params.limit)
    raw, twin = _rule_twin(mean, rec["lower"], rec["upper"])
    # The recorded scale is the documented rule on the recorded band.
    np.testing.assert_allclose(rec["scale"], twin, atol=1e-6)
    assert np.all(rec["scale"] <= raw + 1e-6) and np.all(rec["scale"] >= 0.0)
    # It drops where the band widens relative to the estimate: zero where the band reaches
    # past zero, lower at the wider relative half-widths of stance.
    h = np.where(mean >= 0, mean - rec["lower"], rec["upper"] - mean)
    rel = np.maximum(h, 0) / np.maximum(np.abs(mean), 1e-9)
    assert np.all(rec["scale"][rel >= 1.0] <= 1e-6)
    stance = np.abs(mean) > 20.0
    for j in range(2):
        r, sc = rel[stance[:, j], j], rec["scale"][stance[:, j], j]
        narrow, wide = r <= np.quantile(r, 0.25), r >= np.quantile(r, 0.75)
        assert sc[narrow].mean() > sc[wide].mean() + 0.1
    # The command: a fresh assistance stage fed ratio · s · τ̄ (held over each frame's ticks)
    # gives the recorded ticks; fed the band-less parts of τ̄ it bounds them from both sides
    # (the stage is monotone in its input), so the band never adds assistance.
    for j in range(2):
        got = cmd[:, j]
        want = Assistance(params).run(np.repeat(twin[:, j] * mean[:, j], TICKS))
        np.testing.assert_allclose(got, want, atol=1e-6)
        hi = Assistance(params).run(np.repeat(np.maximum(mean[:, j], 0.0), TICKS))
        lo = Assistance(params).run(np.repeat(np.minimum(mean[:, j], 0.0), TICKS))
        assert np.all(got <= hi + 1e-6) and np.all(got >= lo - 1e-6)
        full = Assistance(params).run(np.repeat(mean[:, j], TICKS))  # the ratio alone
        assert np.abs(got).mean() < 0.9 * np.abs(full).mean()  # and here it takes some away
    # The summary's effective ratio is ratio · s of the recording.
    b = s.band["assisted"]
    for j in range(2):
        assert b["effective_ratio_mean"][j] == pytest.approx(ratio * twin[:, j].mean(), abs=1e-6)
        assert b["effective_ratio_min"][j] == pytest.approx(ratio * twin[:, j].min(), abs=1e-6)
        assert b["effective_ratio_mean"][j] < ratio
        w = np.abs(mean[:, j])
        assert b["effective_ratio_torque_weighted"][j] == pytest.approx(
            ratio * np.sum(twin[:, j] * w) / np.sum(w), abs=1e-6
        )
    assert s.band["non-assisted"]["effective_ratio_mean"] == [0.0, 0.0]
    assert s.max_abs_command_nm <= s.command_limit_nm


@pytest.mark.slow
def test_the_summary_coverage_is_the_band_against_the_true_torque(ensemble_demo) -> None:
    _config, _summaries, out = ensemble_demo
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["ensemble"] == MEMBERS
    (s,) = summary["subjects"]
    for session in ("non-assisted", "assisted"):
        rec = _session(out, session)
        b = s["band"][session]
        for j in range(2):
            lo, hi, true = rec["lower"][:, j], rec["upper"][:, j], rec["true"][:, j]
            inside = (true >= lo) & (true <= hi)
            assert b["coverage"][j] == pytest.approx(inside.mean(), abs=1e-12)
            assert b["band_width_nm"][j] == pytest.approx(np.median(hi - lo), rel=1e-6)
            assert b["frames"] == true.size
        assert set(b["coverage_by_condition"]) == set(s["r2"][session])
    # A band of 3 members with a tiny budget is wide, but it is a band of the truth.
    assert all(0.5 < c <= 1.0 for c in s["band"]["assisted"]["coverage"])


@pytest.mark.slow
def test_the_report_and_the_analysis_take_the_ensemble_recordings(ensemble_demo) -> None:
    from nmbc.analysis import load_recording
    from nmbc.virtual.report import preamble_html, text_summary

    config, summaries, out = ensemble_demo
    rec = load_recording(out / "recordings" / "subject1-assisted")
    assert rec.exo_condition == "assisted"
    assert "ankle_angle_r" in rec.torque_biological.names
    lines = text_summary(summaries, config)
    cov = summaries[0].band["assisted"]["coverage"]
    assert any(f"coverage of the true torque {cov[0]:.2f} / {cov[1]:.2f}" in ln for ln in lines)
    html = preamble_html(summaries, config)
    assert f"ensemble of {MEMBERS}" in html and "Effective ratio" in html


def test_cli_refuses_an_ensemble_of_one_and_with_online_calibration(capsys, tmp_path) -> None:
    from cli_runner import run

    code, _out, err = run(capsys, "demo", "--ensemble", "1", "--output", str(tmp_path / "a"))
    assert code == 2 and "--ensemble must be at least 2 members" in err
    code, _out, err = run(capsys, "demo", "--ensemble", "3", "--online-calibration",
                          "--output", str(tmp_path / "b"))  # fmt: skip
    assert code == 2 and "exclude each other" in err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_hooks_need_an_ensemble_and_exclude_the_online_calibration() -> None:
    from nmbc.virtual import experiment as ex
    from nmbc.virtual.ensemble import EnsembleHooks
    from nmbc.virtual.person import generic_subject, make_person
    from nmbc.virtual.protocol import Protocol, Segment

    person = make_person(1, generic_subject(), seed=0)
    with pytest.raises(ConfigError, match="at least 2 members"):
        EnsembleHooks(person.true_subject)
    loop = ex.ClosedLoop(person, person.true_subject, 0.3)
    level = Protocol((Segment(0.0, 1.0, "condition", "level", 0.7, 0.7, 0.0, 0.0),))
    with pytest.raises(ConfigError, match="exclude each other"):
        loop.run(level, np.random.default_rng(0), online=object(), ensemble=object())
    assert math.isfinite(loop.limit)
