"""The results store: entries round-trip, damaged or mismatched entries are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from avpviz import store


def test_entry_round_trip_on_the_score_grid(tmp_path):
    scores = np.array([0.0, 0.25, np.nan, 1.0, 0.123456789])
    fold = np.array([0, 1, -1, 0, 1])
    store.save_entry(tmp_path / "e.npz", scores, fold, {"per_fold": [{"f1": None}], "x": 1})
    got, fh, info = store.load_entry(tmp_path / "e.npz")
    np.testing.assert_allclose(got, np.round(scores * 65535) / 65535, equal_nan=True)
    assert fh == store.fold_hash(fold)
    assert info["x"] == 1 and np.isnan(info["per_fold"][0]["f1"])  # None comes back as NaN
    hit = store.find_entry("e.npz", fold, [tmp_path / "missing", tmp_path])
    assert hit is not None and hit[1]["x"] == 1
    # other folds or another length: not this entry
    assert store.find_entry("e.npz", fold[::-1], [tmp_path]) is None
    assert store.find_entry("e.npz", np.zeros(4, int), [tmp_path]) is None


def test_stored_scores_are_the_entries_scores_made_on_first_read(tmp_path):
    """The shipped results' scores (StoredScores): load_entry's arrays, bit for bit, each
    made once when first read; asking which models there are makes none."""
    rng = np.random.default_rng(0)
    entries = {}
    for key, scores in {
        "a": rng.random(50),
        "b": np.where(rng.random(50) < 0.2, np.nan, rng.random(50)),
    }.items():
        store.save_entry(tmp_path / f"{key}.npz", scores, np.zeros(50, int), {})
        entries[key] = store.load_entry(tmp_path / f"{key}.npz", stored=True).scores
        # kept as stored: 2 bytes a score, 4 where NaN (never tested) needs SCORE_GRID + 1
        assert entries[key].dtype == (np.uint32 if key == "b" else np.uint16)
    got = store.StoredScores(entries)
    assert "a" in got and "c" not in got and list(got) == ["a", "b"] and len(got) == 2
    assert got._made == {}  # listing and asking made nothing
    for key in ("a", "b"):
        want = store.load_entry(tmp_path / f"{key}.npz").scores
        assert got[key].dtype == want.dtype and got[key].tobytes() == want.tobytes()
        assert got[key] is got[key]  # the same array on every read, as a dict gives
    assert set(got._made) == {"a", "b"}
    assert dict(got).keys() == {"a", "b"}
    with pytest.raises(KeyError):
        got["c"]


def test_damaged_entry_is_none(tmp_path):
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    assert store.load_entry(tmp_path / "bad.npz") is None
    assert store.load_entry(tmp_path / "absent.npz") is None


def test_shipped_results_refuse_another_fingerprint_and_a_damaged_manifest(tmp_path):
    (tmp_path / "manifest.json").write_text("{not json")
    assert store.shipped_results(tmp_path) == {}
    (tmp_path / "manifest.json").write_text(json.dumps({"fingerprint": "abc", "meta": "m.npz"}))
    assert store.shipped_results(tmp_path, fingerprint="def") == {}
    assert store.shipped_results(tmp_path, fingerprint="abc") == {}  # meta file missing


def test_write_shipped_needs_one_dataset(tmp_path):
    with pytest.raises(ValueError, match="nothing to ship"):
        store.write_shipped({}, tmp_path)
