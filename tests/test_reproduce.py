"""``avpviz reproduce``: tables for each scheme, JSON, scores, the report, errors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from avpviz import cli, reproduce, simulate
from avpviz.dataset import bundled_dataset
from avpviz.evaluate import CV_SCHEMES

ROWS = {"normal": 2400, "attack1": 1200, "attack2": 1200}


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    """Small simulated files, each cut into recordings of 400 rows by 2 s gaps, so that the
    recordings scheme has recordings enough for 5 folds (a small run of the simulator logs
    one or two)."""
    d = tmp_path_factory.mktemp("simdata")
    simulate.write_dataset(d, seed=3, rows=ROWS)
    for f in sorted(d.glob("sim-*.csv.gz")):
        frame = pd.read_csv(f)
        frame["Timestamp (s)"] += 2.0 * (np.arange(len(frame)) // 400)
        frame.to_csv(f, index=False, compression="gzip", lineterminator="\r\n")
    return d


@pytest.fixture
def env(sim_dir, tmp_path, monkeypatch):
    """The small files, and an empty result cache of the test's own."""
    monkeypatch.setenv("AVPVIZ_DATA", str(sim_dir))
    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))
    return tmp_path


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory):
    """One result cache (``AVPVIZ_CACHE``; its entries in ``results/``) for the tests that
    check what a run prints and writes, not what it computes or looks up: the first run
    (the whole grid, three models) fills it, the others find their cells there. Reading an
    entry back gives the computed numbers (test_repeat_is_cached_and_identical,
    tests/test_evaluate.py)."""
    return tmp_path_factory.mktemp("shared-cache")


@pytest.fixture
def warm(env, shared_cache, monkeypatch):
    """As ``env``, with the module's shared result cache."""
    monkeypatch.setenv("AVPVIZ_CACHE", str(shared_cache))
    return env


@pytest.mark.slow  # every scheme, both feature sets, three models (~5 s)
def test_reproduce_simulated_writes_tables_json_scores(warm, capsys):
    env = warm
    js, sc = env / "out.json", env / "scores.csv"
    code = cli.main(
        [
            "reproduce",
            "--simulated",
            "--models",
            "lr,nb,physres",
            "--json",
            str(js),
            "--scores",
            str(sc),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    for scheme in CV_SCHEMES:
        assert f"Table III: {scheme} 5-fold CV, 'paper'" in out
        assert f"Table III: {scheme} 5-fold CV, 'physics'" in out  # the detector
    assert out.count("Table IV: detection margins") == len(CV_SCHEMES)
    assert "Verdict: Recordings held out, laser on a moving car (sim-attack-1" in out
    assert "What the protocol hides (each finding with its source):" in out
    doc = json.loads(js.read_text())
    assert set(doc["results"]) == set(CV_SCHEMES)
    assert doc["verdict"]["key"] == "verdict"
    assert [r["kind"] for r in doc["scenarios"]["recordings"]["lr"]["rows"]] == [
        "moving", "parked", "normal",
    ]  # fmt: skip
    for d in doc["detectors"].values():
        assert d["feature_set"] == "physics" and set(d["summary"]) == {"physres"}
    for f in doc["report"]["findings"]:
        assert f["text"] and f["source"] in {"data", "simulator"} and f["source_text"]
    for r in doc["results"].values():
        assert set(r["summary"]) == {"lr", "nb"}
        for m in ("precision", "recall", "f1", "accuracy", "roc_auc", "pr_auc"):
            assert m in r["summary"]["lr"]
        assert len(r["per_fold"]["lr"]) == 5
        assert "lr" in r["fit_seconds"] and "lr" in r["predict_seconds"]
    assert doc["report"]["findings"] and doc["report"]["markdown"].startswith("#")
    assert doc["dataset"]["rows"] == sum(ROWS.values())
    assert {r["margin"] for r in doc["table_iv"]["blocked"]["rows"]} == {
        "0.4 - 0.5", "0.3 - 0.5", "0.4 - 0.6", "0.3 - 0.6",
    }  # fmt: skip
    scores = pd.read_csv(sc)
    assert len(scores) == 2 * len(CV_SCHEMES) * sum(ROWS.values())  # (classifiers, detectors)
    assert {"cv", "label", "subset", "run", "fold", "score_lr", "score_nb", "score_physres"} <= set(
        scores.columns
    )
    assert scores["fold"].between(0, 4).all()
    assert scores.loc[scores["features"] == "paper", "score_lr"].between(0, 1).all()
    assert scores.loc[scores["features"] == "physics", "score_physres"].between(0, 1).all()


@pytest.mark.slow
def test_repeat_is_cached_and_identical(env, capsys):
    args = [
        "reproduce",
        "--simulated",
        "--models",
        "lr",
        "--cv",
        "blocked",
        "--features",
        "physics",
    ]
    assert cli.main(args + ["--json", str(env / "a.json")]) == 0
    assert cli.main(args + ["--json", str(env / "b.json")]) == 0
    a = json.loads((env / "a.json").read_text())
    b = json.loads((env / "b.json").read_text())
    assert a["results"]["blocked"]["cached"] == {"lr": False}
    assert b["results"]["blocked"]["cached"] == {"lr": True}
    assert a["results"]["blocked"]["summary"] == b["results"]["blocked"]["summary"]
    assert a["report"] is None  # one scheme asked for: no report grid
    capsys.readouterr()


@pytest.mark.slow  # the report's grid of 8 CVs (~4 s; looked up after the first test)
def test_findings_are_sentences(sim_dir, shared_cache):
    ds = bundled_dataset(sim_dir)
    rep = reproduce.protocol_report(ds, ["lr", "nb"], cache_dir=shared_cache / "results")
    assert len(rep["findings"]) >= 5
    for f in rep["findings"]:
        assert f.text.endswith(".") and f.text.count(". ") <= 1  # one sentence (decimals aside)
        assert f.source_text.startswith(("data as loaded", "simulator assumption"))
    assert rep["findings"][0].key == "verdict"
    assert "stratified" in next(f for f in rep["findings"] if f.key == "neighbour_leak").text
    assert set(rep["f1"]) == {f"{fs}/{s}" for fs in ("paper", "physics") for s in CV_SCHEMES}
    assert "| features / CV |" in rep["markdown"]


@pytest.mark.slow
def test_neighbour_leak_measure(sim_dir):
    ds = bundled_dataset(sim_dir)
    out = reproduce.reproduce(
        ds, ["nb"], "physics", ["stratified", "blocked"], cache=False, report=False
    )
    strat, _ = reproduce._neighbour_in_train(out["results"]["stratified"])
    blocked, _ = reproduce._neighbour_in_train(out["results"]["blocked"])
    assert strat > 0.9  # shuffled folds: almost every test sample has a training neighbour
    assert blocked == 0.0
    assert np.isfinite(out["results"]["blocked"].summary["nb"]["f1"]["mean"])


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--models", "lr,svm"], "unknown model 'svm'"),
        (["--cv", "kfold"], "unknown cv scheme 'kfold'"),
        (["--features", "raw"], "unknown feature set 'raw'"),
        (["--models", "lr,lr"], "listed twice"),
    ],
)
def test_bad_arguments_exit_2(env, capsys, argv, match):
    code = cli.main(["reproduce", "--simulated", *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("avpviz reproduce:")
    assert len(err.strip().splitlines()) == 1
    import re

    assert re.search(match, err)


def test_missing_real_files_exit_2(env, capsys, tmp_path):
    code = cli.main(["reproduce", "--data", str(tmp_path), "--models", "lr"])
    err = capsys.readouterr().err
    assert code == 2
    assert "AVP-Normal-Dataset.csv not found" in err and "avpviz fetch" in err
    code = cli.main(["reproduce", "--data", str(tmp_path / "nope"), "--models", "lr"])
    assert code == 2
    assert "is not a folder" in capsys.readouterr().err


@pytest.mark.slow
def test_unwritable_json_exit_2(warm, capsys):
    code = cli.main(
        [
            "reproduce",
            "--simulated",
            "--models",
            "nb",
            "--json",
            str(warm / "no" / "dir" / "x.json"),
        ]
    )
    assert code == 2
    assert "cannot write JSON" in capsys.readouterr().err


@pytest.mark.slow  # two reproduce runs, one with the report's grid
def test_cv_runs_only_the_asked_schemes_and_names_sources(warm, capsys):
    """The issue's 'done when': --cv stratified,runs prints both tables and sourced findings."""
    js = warm / "o.json"
    code = cli.main(
        [
            "reproduce",
            "--simulated",
            "--models",
            "lr,nb",
            "--cv",
            "stratified,runs",
            "--json",
            str(js),
        ]
    )
    out = capsys.readouterr()
    assert code == 0
    assert "Table III: stratified 5-fold" in out.out and "Table III: runs 5-fold" in out.out
    assert "Table III: blocked" not in out.out
    assert "blocked" not in out.err  # nothing ran under the scheme not asked for
    assert "physics/" not in out.err  # nor the report's grid
    doc = json.loads(js.read_text())
    assert doc["report"] is None and set(doc["results"]) == {"stratified", "runs"}
    assert doc["findings"] and all(f["text"] and f["source_text"] for f in doc["findings"])
    assert "Findings from the schemes run" in out.out
    # --report builds the grid behind the report even when one scheme is asked for
    assert cli.main(["reproduce", "--simulated", "--models", "nb", "--cv", "runs", "--report"]) == 0
    out = capsys.readouterr()
    assert "physics/blocked:nb" in out.err and "What the protocol hides" in out.out


@pytest.mark.slow
def test_report_adds_only_the_missing_models_to_a_cell(sim_dir):
    from avpviz import evaluate
    from avpviz.errors import AVPDataError

    ds = bundled_dataset(sim_dir)
    lr = evaluate.cross_validate(ds, ["lr"], "paper", "runs", cache=False)
    nb = evaluate.cross_validate(ds, ["nb"], "paper", "runs", cache=False)
    both = reproduce._merge(lr, nb)
    assert both.models == ["lr", "nb"]
    np.testing.assert_array_equal(both.scores["nb"], nb.scores["nb"])
    other = evaluate.cross_validate(ds, ["nb"], "paper", "stratified", cache=False)
    with pytest.raises(AVPDataError, match="cannot merge results of different data or folds"):
        reproduce._merge(lr, other)
