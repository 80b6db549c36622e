"""Cross-validation: split invariants, determinism, metrics, cache, tables, shipped results."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import synthetic_log, to_real_csv
from sklearn.metrics import f1_score, precision_score, recall_score

from avpviz import dataset, evaluate, simulate, store
from avpviz.cvresult import CVResult
from avpviz.dataset import bundled_dataset
from avpviz.errors import AVPDataError
from avpviz.evaluate import cross_validate, fold_metrics, make_splits, table_iii

SMALL_ROWS = {"normal": 2400, "attack1": 1200, "attack2": 1200}
FAST = ["lr", "nb"]


@pytest.fixture(scope="module")
def small_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    simulate.write_dataset(d, seed=7, rows=SMALL_ROWS)
    return d


@pytest.fixture(scope="module")
def small(small_dir):
    return bundled_dataset(small_dir)


@pytest.fixture(scope="module")
def small_recordings_dir(tmp_path_factory):
    """The small files cut into recordings of 400 rows by 2 s gaps (a small run of the
    simulator logs one or two recordings per file, too few for 5 folds)."""
    import pandas as pd

    d = tmp_path_factory.mktemp("sim-rec")
    simulate.write_dataset(d, seed=7, rows=SMALL_ROWS)
    for f in sorted(d.glob("sim-*.csv.gz")):
        frame = pd.read_csv(f)
        frame["Timestamp (s)"] += 2.0 * (np.arange(len(frame)) // 400)
        frame.to_csv(f, index=False, compression="gzip", lineterminator="\r\n")
    return d


@pytest.fixture(scope="module")
def small_recordings(small_recordings_dir):
    return bundled_dataset(small_recordings_dir)


def _labels_runs(seed=0):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(80, 400, size=12)
    run = np.repeat(np.arange(lengths.size), lengths)
    y = np.repeat(np.r_[np.zeros(6, int), np.ones(6, int)], lengths)
    return y, run


# --------------------------------------------------------------------------- splits


@pytest.mark.parametrize("scheme", ["stratified", "blocked"])
def test_test_sets_partition_and_are_stratified(scheme):
    y, run = _labels_runs()
    splits = make_splits(y, run, scheme, n_splits=5, seed=3, gap=10)
    test = np.concatenate([te for _, te in splits])
    np.testing.assert_array_equal(np.sort(test), np.arange(y.size))
    share = y.mean()
    for tr, te in splits:
        assert np.intersect1d(tr, te).size == 0
        assert abs(y[te].mean() - share) < 0.01
        for c in (0, 1):  # each fold holds about a fifth of each class
            assert abs(np.sum(y[te] == c) - np.sum(y == c) / 5) <= 1


@pytest.mark.parametrize("scheme", evaluate.CV_SCHEMES)
def test_splits_deterministic(scheme):
    y, run = _labels_runs()
    a = make_splits(y, run, scheme, seed=11, gap=5)
    b = make_splits(y, run, scheme, seed=11, gap=5)
    for (tr1, te1), (tr2, te2) in zip(a, b, strict=True):
        np.testing.assert_array_equal(tr1, tr2)
        np.testing.assert_array_equal(te1, te2)
    if scheme == "runs":
        # StratifiedGroupKFold assigns groups greedily, largest spread first; the
        # seed only orders groups of equal class spread, so here it changes nothing.
        return
    c = make_splits(y, run, scheme, seed=12, gap=5)
    assert any(not np.array_equal(x[1], z[1]) for x, z in zip(a, c, strict=True))


@pytest.mark.parametrize("gap", [0, 1, 7, 60])
@pytest.mark.parametrize("blocks", [1, 3])
def test_blocked_gap_separates_train_and_test(gap, blocks):
    """No training sample lies within `gap` samples of a test sample of the same run."""
    y, run = _labels_runs(1)
    idx = np.arange(y.size)
    for tr, te in make_splits(y, run, "blocked", seed=0, gap=gap, blocks_per_fold=blocks):
        test_mask = np.zeros(y.size, bool)
        test_mask[te] = True
        for i in tr:
            lo, hi = max(0, i - gap), min(y.size, i + gap + 1)
            near = idx[lo:hi][run[lo:hi] == run[i]]
            assert not test_mask[near].any()
        # and the gap is the only thing left out
        left_out = np.setdiff1d(idx, np.union1d(tr, te))
        for i in left_out:
            lo, hi = max(0, i - gap), min(y.size, i + gap + 1)
            assert test_mask[idx[lo:hi][run[lo:hi] == run[i]]].any()


def _runs_two_subsets():
    # normal: 10 runs; attack subset "a": 6 runs; attack subset "b": one long run
    lengths = [120, 90, 200, 150, 80, 130, 110, 95, 140, 100] + [70, 90, 60, 110, 80, 75] + [1000]
    run = np.repeat(np.arange(len(lengths)), lengths)
    y = np.repeat([0] * 10 + [1] * 7, lengths)
    subset = np.repeat(["n"] * 10 + ["a"] * 6 + ["b"], lengths)
    return y, run, subset


def test_runs_scheme_holds_out_whole_runs_and_chunks_a_single_run():
    y, run, subset = _runs_two_subsets()
    groups, chunked = evaluate.run_groups(y, run, subset, n_splits=5)
    # only the one-run stratum is cut, into 2 x 5 contiguous chunks of 100
    assert chunked == [(1, 1, 1)]  # label 1, subset code of "b" (sorted: a, b, n), 1 run
    b = subset == "b"
    assert np.unique(groups[b]).size == 10
    assert np.all(np.diff(groups[b]) >= 0)
    np.testing.assert_array_equal(np.bincount(groups[b] - groups[b].min()), np.full(10, 100))
    splits = make_splits(y, run, "runs", n_splits=5, seed=0, gap=7, subset=subset)
    fold = np.full(y.size, -1)
    for k, (tr, te) in enumerate(splits):
        fold[te] = k
        # whole runs of "n" and "a": a run is either all in test or absent from it
        for r in np.unique(run[~b]):
            in_test = np.isin(np.flatnonzero(run == r), te)
            assert in_test.all() or not in_test.any()
        # the gap: no training sample within 7 samples of a test chunk of the same run
        test_mask = np.zeros(y.size, bool)
        test_mask[te] = True
        for i in tr[b[tr]]:
            assert not test_mask[max(0, i - 7) : i + 8][b[max(0, i - 7) : i + 8]].any()
    np.testing.assert_array_equal(
        np.sort(np.concatenate([te for _, te in splits])), np.arange(y.size)
    )
    cov = evaluate.fold_coverage(y, subset, fold)
    assert cov["complete"], cov
    assert cov["text"] == "Every test fold holds attack rows of each of a, b."


def test_fold_coverage_says_which_fold_misses_a_subset():
    y = np.array([1, 1, 1, 1, 0, 0])
    subset = np.array(["a", "b", "a", "a", "n", "n"])
    fold = np.array([0, 0, 1, 1, 0, 1])
    cov = evaluate.fold_coverage(y, subset, fold)
    assert not cov["complete"]
    assert cov["per_fold"] == {0: ["a", "b"], 1: ["a"]}
    assert cov["text"] == "Not every test fold holds every attack subset: fold 1 has none of b."


def test_runs_scheme_needs_enough_groups():
    y = np.repeat([0, 1], 50)
    run = np.repeat([0, 1], 50)
    # each class has one run: cut into 2 x 5 chunks, so 20 groups for 5 folds
    assert len(make_splits(y, run, "runs", n_splits=5, subset=np.repeat(["n", "a"], 50))) == 5
    with pytest.raises(AVPDataError, match="subset must have one entry per sample"):
        make_splits(y, run, "runs", subset=np.array(["n"]))


def test_blocked_blocks_are_contiguous_per_class():
    y, run = _labels_runs(2)
    for _, te in make_splits(y, run, "blocked", seed=4, gap=0):
        for c in (0, 1):
            pos = np.flatnonzero(y == c)
            rank = np.searchsorted(pos, te[y[te] == c])
            assert np.all(np.diff(rank) == 1)  # one contiguous block of class c


def test_blocked_gap_does_not_cross_runs():
    # four runs of 100 samples, two per class: with 2 folds each run is one block
    y = np.repeat([0, 0, 1, 1], 100)
    run = np.repeat([0, 1, 2, 3], 100)
    for tr, te in make_splits(y, run, "blocked", n_splits=2, seed=0, gap=30):
        tested_runs = set(np.unique(run[te]))
        assert len(tested_runs) == 2
        # whole runs are tested, so no sample of the other runs is dropped,
        # not even the neighbours across a run boundary
        np.testing.assert_array_equal(tr, np.flatnonzero(~np.isin(run, list(tested_runs))))


@pytest.mark.parametrize(
    "args, match",
    [
        (dict(scheme="random"), "cv scheme must be one of"),
        (dict(n_splits=1), "n_splits must be at least 2"),
        (dict(gap=-1), "gap must be 0 or more"),
        (dict(blocks_per_fold=0), "blocks_per_fold must be at least 1"),
        (dict(y=np.zeros(50, int)), "needs normal and attack samples"),
        (dict(y=np.r_[np.zeros(47, int), np.ones(3, int)]), "only 3 attack samples for 5 folds"),
        (dict(run=np.zeros(10, int)), "same length"),
    ],
)
def test_split_errors(args, match):
    kw = dict(y=np.r_[np.zeros(25, int), np.ones(25, int)], run=np.zeros(50, int), scheme="blocked")
    kw.update(args)
    with pytest.raises(AVPDataError, match=match):
        make_splits(kw.pop("y"), kw.pop("run"), kw.pop("scheme"), **kw)


# --------------------------------------------------------------------------- metrics


def test_fold_metrics_match_sklearn():
    rng = np.random.default_rng(0)
    y = (rng.random(500) < 0.4).astype(int)
    s = np.clip(0.3 * y + rng.random(500) * 0.7, 0, 1)
    m = fold_metrics(y, s, 0.5)
    pred = (s > 0.5).astype(int)
    assert m["precision"] == pytest.approx(precision_score(y, pred))
    assert m["recall"] == pytest.approx(recall_score(y, pred))
    assert m["f1"] == pytest.approx(f1_score(y, pred))
    assert m["tp"] + m["fp"] + m["fn"] + m["tn"] == 500


@pytest.mark.slow
def test_the_importance_auc_is_sklearns_to_the_bit():
    """The permutation importance's ROC AUC (evaluate._roc_auc, without sklearn's checks)
    gives roc_auc_score's float: ties, few distinct scores, float32, one or many rows."""
    from sklearn.metrics import roc_auc_score

    rng = np.random.default_rng(0)
    for i in range(120):
        n = int(rng.integers(2, 800))
        y = (rng.random(n) < rng.uniform(0.05, 0.95)).astype(int)
        y[:2] = (0, 1)
        s = [
            rng.random(n),
            np.round(rng.random(n) * 7) / 7,  # many ties
            np.where(rng.random(n) < 0.5, 0.0, 1.0),  # two values
            np.clip(0.3 * y + 0.2 * rng.standard_normal(n), 0, 1).astype(np.float32),
        ][i % 4]
        assert evaluate._roc_auc(y, s) == roc_auc_score(y, s), i
    with pytest.raises(ValueError, match="NaN"):  # sklearn's own error
        evaluate._roc_auc(np.array([0, 1, 1]), np.array([0.1, np.nan, 0.3]))


def test_fold_metrics_one_class_gives_nan_auc():
    m = fold_metrics(np.zeros(10, int), np.linspace(0, 1, 10))
    assert np.isnan(m["roc_auc"]) and np.isnan(m["recall"])


# --------------------------------------------------------------------------- cross_validate


@pytest.mark.parametrize("cv", evaluate.CV_SCHEMES)
@pytest.mark.slow
def test_same_seed_same_numbers(small, small_recordings, cv):
    data = small_recordings if cv == "recordings" else small
    a = cross_validate(data, FAST, "physics", cv, seed=2, cache=False, importance=False)
    b = cross_validate(data, FAST, "physics", cv, seed=2, cache=False, importance=False)
    for k in FAST:
        np.testing.assert_array_equal(a.scores[k], b.scores[k])
        assert a.summary[k] == b.summary[k]
    np.testing.assert_array_equal(a.fold, b.fold)


def test_result_contents(small):
    r = cross_validate(
        small, ["lr", "physres"], "all", "blocked", seed=0, cache=False, importance=False
    )
    assert r.n == small.rows
    assert r.gap == 300
    assert set(np.unique(r.fold)) == set(range(5))
    for k in r.models:
        s = r.scores[k]
        assert np.all((s >= 0) & (s <= 1))
        assert len(r.per_fold[k]) == 5
        assert set(evaluate.METRICS) <= set(r.summary[k])
        assert r.fit_seconds[k] >= 0
    assert r.thresholds == {"lr": 0.5, "physres": evaluate.DETECTOR_THRESHOLD}
    assert r.laser is not None  # simulated ground truth travels with the result
    frame = r.scores_frame()
    assert {"t", "subset", "run", "label", "fold", "laser", "score_lr"} <= set(frame.columns)


def test_progress_calls(small, tmp_path):
    calls = []
    cross_validate(small, FAST, "paper", "stratified", cache=True, cache_dir=tmp_path,
                   progress=lambda m, f, n: calls.append((m, f, n)), use_shipped=False,
                   importance=False)  # fmt: skip
    assert calls == [(m, f, 5) for m in FAST for f in range(6)]
    calls.clear()
    cross_validate(small, FAST, "paper", "stratified", cache=True, cache_dir=tmp_path,
                   progress=lambda m, f, n: calls.append((m, f, n)), use_shipped=False,
                   importance=False)  # fmt: skip
    assert calls == [(m, 5, 5) for m in FAST]


@pytest.mark.slow
def test_cache_repeat_and_reuse(small, tmp_path):
    first = cross_validate(
        small, ["lr"], "physics", "blocked", cache_dir=tmp_path, use_shipped=False, importance=False
    )
    assert first.cached == {"lr": False}
    again = cross_validate(
        small,
        ["lr", "nb"],
        "physics",
        "blocked",
        cache_dir=tmp_path,
        use_shipped=False,
        importance=False,
    )
    assert again.cached == {"lr": True, "nb": False}
    np.testing.assert_array_equal(first.scores["lr"], again.scores["lr"])
    assert first.summary["lr"] == again.summary["lr"]
    # a different seed, scheme or feature set is a different entry
    other = cross_validate(
        small,
        ["lr"],
        "physics",
        "blocked",
        seed=1,
        cache_dir=tmp_path,
        use_shipped=False,
        importance=False,
    )
    assert other.cached == {"lr": False}
    other = cross_validate(
        small, ["lr"], "paper", "blocked", cache_dir=tmp_path, use_shipped=False, importance=False
    )
    assert other.cached == {"lr": False}
    # no cache: nothing read
    fresh = cross_validate(small, ["lr"], "physics", "blocked", cache=False, importance=False)
    assert fresh.cached == {"lr": False}
    np.testing.assert_array_equal(fresh.scores["lr"], first.scores["lr"])


def test_damaged_cache_entry_is_recomputed(small, tmp_path):
    def run():
        kw = {"cache_dir": tmp_path, "use_shipped": False, "importance": False}
        return cross_validate(small, ["nb"], "paper", "stratified", **kw)

    r = run()
    (tmp_path / r.entries["nb"]).write_bytes(b"not a zip")
    again = run()
    assert again.cached == {"nb": False}
    np.testing.assert_array_equal(r.scores["nb"], again.scores["nb"])


def test_frame_input_and_json_round_trip(small):
    frame = small.frame()
    r = cross_validate(frame, ["nb"], "paper", "stratified", cache=False, importance=False)
    back = CVResult.from_json(json.loads(json.dumps(r.to_json(scores=True))))
    np.testing.assert_array_equal(back.scores["nb"], r.scores["nb"])
    np.testing.assert_array_equal(back.fold, r.fold)
    assert back.summary == r.to_json()["summary"]
    assert "arrays" not in r.to_json()


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(cv="loo"), "cv scheme must be one of"),
        (dict(feature_set="raw"), "feature set must be one of"),
        (dict(models=["lr", "svm"]), "unknown model 'svm'"),
        (dict(models=[]), "no models chosen"),
        (dict(models=["lr", "lr"]), "listed twice"),
    ],
)
def test_cross_validate_errors(small, kw, match):
    args = dict(models=FAST, cache=False)
    args.update(kw)
    with pytest.raises(AVPDataError, match=match):
        cross_validate(small, **args)


def test_cross_validate_needs_both_classes(small):
    with pytest.raises(AVPDataError, match="training needs normal and attack"):
        cross_validate(small.remove("sim-normal"), FAST, cache=False)
    frame = small.frame().drop(columns=["label"])
    with pytest.raises(AVPDataError, match="no 'label' column"):
        cross_validate(frame, FAST, cache=False)


# --------------------------------------------------------------------------- tables, shipped


@pytest.mark.slow
def test_table_iii_layout(small):
    r = cross_validate(
        small, ["lr", "rf", "nb", "iforest"], "paper", "stratified", cache=False, importance=False
    )
    text = table_iii(r)
    lines = text.splitlines()
    assert "stratified 5-fold" in lines[0]
    assert lines[1].split("|")[0].strip() == "Metrics"
    for label in ("Precision", "Recall", "F1 Score", "Accuracy", "ROC AUC", "PR AUC"):
        row = next(line for line in lines if line.startswith(label))
        assert row.count("*") >= 1  # the best of the row is marked
    assert "RFa" in lines[1]  # RF is approximated: footnote mark
    assert "a) RF:" in text
    assert "score > 0.99" in text
    with pytest.raises(AVPDataError, match="unknown metric"):
        table_iii(r, metrics=["auc"])


@pytest.mark.slow  # ship(): the report's grid and the other normal mix (~8 s)
def test_shipped_results_round_trip(small_recordings_dir, tmp_path, monkeypatch):
    import shutil

    from avpviz.reproduce import ship

    data = tmp_path / "data"
    shutil.copytree(small_recordings_dir, data)
    monkeypatch.setenv("AVPVIZ_DATA", str(data))
    # the report's other-normal-mix table simulates data of the default size; a smaller
    # one (recordings enough for 5 folds: every scheme runs on 6,000/3,000/1,000 rows as on
    # 12,000/6,000/2,000, at three quarters of the cost) writes the same files and sections
    monkeypatch.setattr(
        simulate, "DEFAULT_ROWS", {"normal": 6000, "attack1": 3000, "attack2": 1000}
    )
    out = ship(models=FAST)
    assert out == data / "results"
    report = (out / "REPORT.md").read_text()
    assert report.startswith("# What the paper's protocol hides")
    assert "## Table III under both normal mixes" in report
    shipped = store.shipped_results()
    assert set(shipped) == {f"{fs}/{s}" for fs in ("paper", "physics") for s in evaluate.CV_SCHEMES}
    # checked against the data in use: another fingerprint gets nothing
    same = store.shipped_results(fingerprint=bundled_dataset().fingerprint())
    assert set(same) == set(shipped)
    assert store.shipped_results(fingerprint="0" * 16) == {}
    ds = bundled_dataset()
    fresh = cross_validate(ds, FAST, "physics", "blocked", cache=False)
    got = shipped["physics/blocked"]
    for k in FAST:
        np.testing.assert_array_equal(got.scores[k], fresh.scores[k])
        assert got.summary[k] == fresh.summary[k]
    np.testing.assert_array_equal(got.y, fresh.y)
    np.testing.assert_array_equal(got.fold, fresh.fold)
    np.testing.assert_array_equal(got.subset, fresh.subset)
    # the shipped entries serve as a read-only cache for the same data
    hit = cross_validate(ds, FAST, "physics", "blocked", cache_dir=tmp_path / "empty")
    assert hit.cached == {k: True for k in FAST}
    assert not (tmp_path / "empty").exists()


def test_shipped_results_empty_without_manifest(tmp_path):
    assert store.shipped_results(tmp_path) == {}


def test_cache_key_includes_the_gap(small, tmp_path, monkeypatch):
    first = cross_validate(
        small, ["nb"], "paper", "blocked", cache_dir=tmp_path, use_shipped=False, importance=False
    )
    assert first.gap == evaluate.MIN_GAP  # paper features have no window of their own
    monkeypatch.setattr(evaluate, "MIN_GAP", 10)
    again = cross_validate(
        small, ["nb"], "paper", "blocked", cache_dir=tmp_path, use_shipped=False, importance=False
    )
    assert again.gap == 10
    assert again.cached == {"nb": False}


# --------------------------------------------------------------------------- load order


@pytest.fixture(scope="module")
def parked_files(tmp_path_factory):
    """Three small logs sharing one parked stretch (identical rows under both labels).

    750 rows each, 300 of them parked (the 1,500 and 600 of before cost half as much again
    for the same finding: every model's F1 the same in all six orders, to the bit, at
    either size, and the order-dependent k-NN's moving by 0.21 at either size; 2026-12-22).
    """
    from conftest import synthetic_log, to_real_csv

    d = tmp_path_factory.mktemp("parked")
    files = []
    parked = dict(v_x=0.0, v_y=0.0, v=0.0, delta=0.0, delta_cmd=0.0, psi=0.0, r=0.0, d_obs=0.0)
    parked.update(throttle=0.0, v_des=0.0, v_cmd=0.0, armed=0)
    for i, (name, label) in enumerate(
        [("normal.csv", 0), ("attack-1.csv", 1), ("attack-2.csv", 1)]
    ):
        f = synthetic_log(n=750, seed=i, label=None)
        for c, v in parked.items():
            f.loc[f.index[200:500], c] = v
        to_real_csv(f, d / name)
        files.append((d / name, label))
    return files


def _f1_in_every_order(files, keys):
    import itertools

    from avpviz.dataset import Dataset

    out = []
    for perm in itertools.permutations(files):
        ds = Dataset()
        for path, label in perm:
            ds = ds.load(path, label=label)
        r = cross_validate(ds, keys, "paper", "stratified", cache=False, importance=False)
        np.testing.assert_array_equal(r.subset, ds.frame()["subset"].to_numpy())  # as loaded
        out.append({k: r.summary[k]["f1"]["mean"] for k in keys})
    return out


@pytest.mark.slow
def test_every_load_order_gives_the_same_f1(parked_files):
    """The same three files in all six orders: every model's F1 within 0.005."""
    from avpviz.models import PAPER_MODELS

    f1 = _f1_in_every_order(parked_files, PAPER_MODELS)
    for k in PAPER_MODELS:
        values = [v[k] for v in f1]
        assert max(values) - min(values) <= 0.005, (k, values)


@pytest.mark.slow
def test_load_order_check_catches_order_dependent_knn(parked_files, monkeypatch):
    """Without the canonical order and with the library's k-NN, the F1 moves with the order."""
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from avpviz import models

    monkeypatch.setattr(evaluate, "canonical_order", lambda frame: np.arange(len(frame)))
    monkeypatch.setattr(
        models,
        "_supervised",
        lambda key, seed, exact: make_pipeline(StandardScaler(), KNeighborsClassifier()),
    )
    values = [v["knn"] for v in _f1_in_every_order(parked_files, ["knn"])]
    assert max(values) - min(values) > 0.05


def test_runs_scheme_cuts_the_real_parked_file_into_chunks():
    """The real parked attack file is one run: held out chunk by chunk, and said so."""
    from conftest import REAL_DIR

    from avpviz.dataset import read_subset

    parked = REAL_DIR / "AVP-Abnormal-Dataset-2.csv"
    moving = REAL_DIR / "AVP-Abnormal-Dataset-1.csv"
    if not (parked.is_file() and moving.is_file()):
        pytest.skip(f"real AVP files not present in {REAL_DIR}")
    frames = [read_subset(p, label=1).frame for p in (moving, parked)]
    sizes = [len(f) for f in frames]
    run = np.concatenate([frames[0]["run"].to_numpy(), 1000 + frames[1]["run"].to_numpy()])
    subset = np.repeat(["moving", "parked"], sizes)
    y = np.ones(run.size, int)
    assert np.unique(frames[1]["run"]).size == 1
    groups, chunked = evaluate.run_groups(y, run, subset, n_splits=5)
    names = sorted({"moving", "parked"})
    assert [(names[s], n) for _, s, n in chunked] == [("parked", 1)]
    assert np.unique(groups[subset == "parked"]).size == 10


def test_a_fold_left_without_training_rows_is_a_sentence(tmp_path):
    """Two short files with the window features: the gap beside the test rows takes every
    training row of a fold; the user gets a sentence, not scikit-learn's empty-array error."""
    to_real_csv(synthetic_log(600, seed=1, label=0, gaps=(300,)), tmp_path / "normal.csv")
    to_real_csv(synthetic_log(600, seed=2, label=1, gaps=(300,)), tmp_path / "attack.csv")
    data = dataset.Dataset().load(tmp_path / "normal.csv").load(tmp_path / "attack.csv")
    with pytest.raises(AVPDataError, match=r"has no training rows once the \d+ samples beside"):
        cross_validate(data, ["nb"], "all", "runs", cache=False, importance=False)
