"""Recordings held out: recording ids, folds, the plan in words, and the seed-0 data."""

from __future__ import annotations

import gzip
import shutil

import numpy as np
import pytest

from avpviz import evaluate, simulate
from avpviz.errors import AVPDataError
from avpviz.evaluate import make_splits, recording_ids


def _stretch(n: int, t0: float, dt: float = 0.0017) -> np.ndarray:
    return t0 + dt * np.arange(n)


def _known():
    """Normal: 6 recordings (the 3rd with a 0.5 s gap inside); attack "a": 3; attack "b": 1."""
    parts, y, sub, rec = [], [], [], []
    t0 = 0.0
    lengths = {"n": [200, 150, 300, 180, 220, 160], "a": [90, 120, 100], "b": [700]}
    r = 0
    for name, lens in lengths.items():
        t0 = 0.0  # every subset starts its own clock, like separate files
        for n in lens:
            t = _stretch(n, t0)
            if name == "n" and n == 300:
                t[150:] += 0.5  # a gap of 0.5 s: the same recording
            parts.append(t)
            y += [int(name != "n")] * n
            sub += [name] * n
            rec += [r] * n
            r += 1
            t0 = t[-1] + 2.5  # a gap of 2.5 s: a new recording
    return np.concatenate(parts), np.array(y), np.array(sub), np.array(rec)


def test_recording_ids_cut_at_long_gaps_subsets_and_labels_only():
    t, y, sub, rec = _known()
    got = recording_ids(t, y, sub)
    # same partition as the known one (ids may be numbered differently)
    assert np.unique(np.column_stack([got, rec]), axis=0).shape[0] == np.unique(rec).size
    assert np.unique(got).size == np.unique(rec).size == 10
    # the 0.5 s gap does not cut; a gap of just over 1 s does
    assert recording_ids(np.r_[0.0, 1.0, 2.0]).tolist() == [0, 0, 0]
    assert recording_ids(np.r_[0.0, 1.001, 2.0]).tolist() == [0, 1, 1]
    # time stepping back (a second file of the same subset) starts a recording
    assert recording_ids(np.r_[0.0, 0.1, 0.0, 0.1]).tolist() == [0, 0, 1, 1]


def _fold_of(splits, n):
    fold = np.full(n, -1)
    for k, (tr, te) in enumerate(splits):
        assert np.intersect1d(tr, te).size == 0
        assert np.union1d(tr, te).size == n  # no gap: everything else trains
        fold[te] = k
    assert (fold >= 0).all()
    return fold


def test_each_recording_in_one_test_fold_and_few_recordings_one_per_fold():
    t, y, sub, rec = _known()
    run = recording_ids(t)  # any run ids: recordings come from t
    splits = make_splits(y, run, "recordings", n_splits=5, seed=0, subset=sub, t=t)
    fold = _fold_of(splits, y.size)
    for r in np.unique(rec):
        assert np.unique(fold[rec == r]).size == 1, r
    # "a" has 3 recordings for 5 folds: three different folds (leave-one-recording-out)
    a_folds = [int(fold[rec == r][0]) for r in np.unique(rec[sub == "a"])]
    assert len(set(a_folds)) == 3
    # "b" is one recording: one fold holds all of it, the others none
    assert np.unique(fold[sub == "b"]).size == 1
    # normal: 6 recordings over 5 folds, every fold tests some
    assert np.unique(fold[sub == "n"]).size == 5
    plan = evaluate.recording_plan(y, recording_ids(t, y, sub), sub, fold, t)
    b = next(s for s in plan["strata"] if s["subset"] == "b")
    assert b["held_out_whole"] and b["recordings"] == 1
    assert "b (attack) is one recording, 1.2 s, tested whole in fold" in plan["text"]
    assert "cannot be both trained on and tested" in plan["text"]
    assert "a (attack) has 3 recordings, one per fold" in plan["text"]


def test_recording_splits_deterministic_and_seeded():
    t, y, sub, _ = _known()
    run = np.zeros(y.size, int)
    a = make_splits(y, run, "recordings", seed=3, subset=sub, t=t)
    b = make_splits(y, run, "recordings", seed=3, subset=sub, t=t)
    for (tr1, te1), (tr2, te2) in zip(a, b, strict=True):
        np.testing.assert_array_equal(tr1, tr2)
        np.testing.assert_array_equal(te1, te2)
    folds = {tuple(_fold_of(make_splits(y, run, "recordings", seed=s, subset=sub, t=t), y.size))
             for s in range(6)}  # fmt: skip
    assert len(folds) > 1


def test_recording_splits_errors():
    t, y, sub, _ = _known()
    run = np.zeros(y.size, int)
    with pytest.raises(AVPDataError, match="only 10 recordings for 12 folds"):
        make_splits(y, run, "recordings", n_splits=12, subset=sub, t=t)
    only_b = sub != "a"
    with pytest.raises(AVPDataError, match="every attack row is in one recording"):
        make_splits(y[only_b], run[only_b], "recordings", subset=sub[only_b], t=t[only_b])
    with pytest.raises(AVPDataError, match="t must have one entry per sample"):
        make_splits(y, run, "recordings", subset=sub, t=t[:-1])
    with pytest.raises(AVPDataError, match="finite timestamps"):
        recording_ids(np.r_[0.0, np.nan])
    with pytest.raises(AVPDataError, match="recording gap must be positive"):
        recording_ids(t, gap_s=0)
    with pytest.raises(AVPDataError, match="y must have one entry per sample"):
        recording_ids(t, y[:-1])


def test_without_t_every_run_is_a_recording():
    y = np.repeat([0] * 6 + [1] * 5, 50)
    run = np.repeat(np.arange(11), 50)
    fold = _fold_of(make_splits(y, run, "recordings", seed=0), y.size)
    for r in range(11):
        assert np.unique(fold[run == r]).size == 1


# --------------------------------------------------------------------------- seed-0 data


@pytest.fixture(scope="module")
def seed0_real_names(tmp_path_factory):
    """``avpviz simulate --seed 0`` output laid out with the real file names (plain CSV)."""
    src = tmp_path_factory.mktemp("sim0")
    simulate.write_dataset(src, seed=0)
    out = tmp_path_factory.mktemp("real-names")
    for sim, real in (
        ("sim-normal.csv.gz", "AVP-Normal-Dataset.csv"),
        ("sim-attack-1.csv.gz", "AVP-Abnormal-Dataset-1.csv"),
        ("sim-attack-2.csv.gz", "AVP-Abnormal-Dataset-2.csv"),
    ):
        with gzip.open(src / sim, "rb") as f, open(out / real, "wb") as g:
            shutil.copyfileobj(f, g)
    return out


@pytest.mark.slow
def test_seed0_no_recording_in_two_test_folds(seed0_real_names):
    from avpviz.reproduce import load_data

    data = load_data(seed0_real_names)
    r = evaluate.cross_validate(
        data, ["nb"], cv="recordings", cache=False, use_shipped=False, importance=False
    )
    rec = recording_ids(r.t, r.y, r.subset)
    # the same recordings a reader finds from the time steps alone, per subset
    for s in np.unique(r.subset):
        m = r.subset == s
        assert np.unique(rec[m]).size == 1 + int(np.sum(np.diff(r.t[m]) > 1.0))
    for k in np.unique(rec):
        assert np.unique(r.fold[rec == k]).size == 1
    parked = r.subset == "Subset 3"
    assert np.unique(r.fold[parked]).size == 1  # the parked recording too
    assert r.gap == 0
    assert r.scheme == "recordings"
