"""Calibration ensembles on a real LocalCluster (``Calibrator.fit_ensemble``).

References: member 0 is ``Calibrator.fit`` with the same seed; every other member is the same
calibration run here, in this process, on the trials with the out-of-bag cycles' torque removed
(same seeds, same parameters whatever runs them); the blocks are the synthetic gait's cycles
(their phase wraps, known by construction); the band covers held-out frames of the same
synthetic process at about its level."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from virtual_data import settings, subject, trial

from nmbc.calibration import Calibrator
from nmbc.calibration.ensemble import MAX_SEED, _masked, cycle_blocks, member_seeds
from nmbc.errors import ConfigError
from nmbc.model.band import band_scores, estimate_band
from nmbc.model.subject import load_subject, save_subject
from nmbc.virtual.templates import gait_phase

N = 3


@pytest.mark.parametrize(
    ("n", "seed", "pattern"),
    [
        (0, 0, r"--ensemble must be >= 1"),
        (-2, 0, r"--ensemble must be >= 1"),
        (3, MAX_SEED - 1, r"needs seeds 4294967294..4294967296, past the largest seed"),
        (2, -1, r"--seed must be in"),
        (2, None, r"needs a seed"),
    ],
)
def test_ensemble_sizes_and_seeds_are_checked(n, seed, pattern) -> None:
    with pytest.raises(ConfigError, match=pattern):
        member_seeds(n, seed)
    assert member_seeds(2, MAX_SEED - 1) == [MAX_SEED - 1, MAX_SEED]


def test_blocks_are_the_gait_cycles() -> None:
    tr = trial("b", 8.0, 0)
    blocks, how = cycle_blocks(tr, "ankle_angle_r")
    # Heel strikes of the synthetic gait: where its phase wraps (the knee-angle detector must
    # find them; the first cycle takes the frames before it).
    phase = gait_phase(tr.time, np.full(tr.time.size, 0.5), 0.0)
    wraps = tr.time[1:][np.diff(np.floor(phase)) > 0]
    cuts = tr.time[1:][np.diff(blocks) != 0]
    assert "gait cycles" in how and np.all(np.diff(blocks) >= 0)
    assert cuts.size >= 3 and cuts.size in (wraps.size - 1, wraps.size, wraps.size - 2)
    for c in cuts:
        assert np.min(np.abs(wraps - c)) < 0.06, c


@pytest.fixture(scope="module")
def ensemble(dask_client):
    train = trial("train", 8.0, 1)
    res = Calibrator(settings()).fit_ensemble(subject({}), [train], n=N, client=dask_client)
    return train, res


def test_members_are_reproducible_fits_and_member0_is_fit(ensemble) -> None:
    train, res = ensemble
    assert res.n_members == N and res.seeds == (0, 1, 2) and res.retried == ()
    single = Calibrator(settings()).fit(subject({}), [train])
    assert res.members[0].params_after == single.params_after
    blocks, _ = cycle_blocks(train, "ankle_angle_r")
    n_blocks = int(blocks.max()) + 1
    for i in range(1, N):
        (kept,) = res.kept_blocks[i]
        assert len(kept) == -(-n_blocks // 2)  # half of the cycles, rounded up
        keep = np.isin(blocks, kept)
        here = Calibrator(replace(settings(), random_state=i)).fit(
            subject({}), [_masked(train, keep)]
        )
        assert res.members[i].params_after == here.params_after, i  # bit for bit
        assert res.members[i].params_after != res.members[0].params_after


def test_the_subject_file_holds_every_member(ensemble, tmp_path) -> None:
    _, res = ensemble
    p = save_subject(res.subject, tmp_path / "ens.toml")
    back = load_subject(p)
    assert back.n_members == N and back.ensemble.seeds == [0, 1, 2]
    for i, m in enumerate(back.members()):
        got = {k: m.data.muscles[k].strength for k in res.members[i].params_after}
        want = {k: v["strength"] for k, v in res.members[i].params_after.items()}
        assert got == pytest.approx(want, rel=1e-12)
    res_table = back.ensemble.residual["ankle_angle_r"]
    assert res_table.source == "out-of-bag" and sum(res_table.frames) > 0


def test_the_band_covers_held_out_frames(ensemble) -> None:
    _, res = ensemble
    test = trial("test", 8.0, 7)  # the same process, other noise
    _est, band = estimate_band(res.subject, test)
    sc = band_scores(band, {"ankle_angle_r": test.torques["ankle_angle_r"]})["ankle_angle_r"]
    # 90 % band of an AR(1) error with a 0.1 s time constant, from 4 out-of-bag cycles of
    # 2 members: the coverage of 800 correlated frames scatters by several percent.
    assert 0.75 <= sc["coverage"] <= 0.99
    # The members alone (no model-error component) cover far less: the noise is not in them.
    alone = res.subject.ensemble.model_copy(update={"residual": {}})
    _, narrow = estimate_band(res.subject.with_ensemble(alone), test)
    sc0 = band_scores(narrow, {"ankle_angle_r": test.torques["ankle_angle_r"]})["ankle_angle_r"]
    assert sc0["coverage"] < sc["coverage"] - 0.3
    assert sc0["band_width_nm"] < sc["band_width_nm"]


def test_each_member_reports_where_its_time_went(ensemble) -> None:
    _, res = ensemble
    assert len(res.member_timing) == N
    for i, t in enumerate(res.member_timing):
        # The fit is the calibration (its annealing inside it); the task is all of it.
        assert 0 < t["anneal_s"] <= t["fit_s"] <= res.member_seconds[i]
        assert t["evaluations"] == res.members[i].n_evaluations
        assert t["threads"] >= 1 and t["estimate_s"] > 0
    assert all(w.startswith("tcp://127.0.0.1:") for w in res.extra["workers"])
    assert res.extra["tasks_s"] > 0
