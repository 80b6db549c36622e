"""Panels without a browser: state changes, error lines, the threshold readout."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import synthetic_log, to_real_csv

pytest.importorskip("ipywidgets")

from avpviz import dataset, vehicle
from avpviz import threshold as th
from avpviz.ui import AppState, DataPanel, ModelPanel, ThresholdPanel, TrainPanel
from avpviz.ui.upload import UPLOAD_LIMIT


@pytest.fixture(autouse=True)
def _train_in_process(monkeypatch):
    """Panels train in this process here (a worker costs each training ~2 s of start);
    the tests of the worker path pass ``isolated=True`` (and tests/test_training_worker.py)."""
    monkeypatch.setenv("AVPVIZ_TRAIN_IN_PROCESS", "1")


@pytest.fixture(scope="module")
def small_files(tmp_path_factory):
    """The files of ``small_state``, written once (writing them was most of its cost)."""
    where = tmp_path_factory.mktemp("small")
    to_real_csv(synthetic_log(1500, seed=1, label=0, gaps=(700,)), where / "normal.csv")
    to_real_csv(synthetic_log(1500, seed=2, label=1, gaps=(500,)), where / "attack.csv")
    return where


@pytest.fixture
def small_state(tmp_path, small_files):
    """Two small subsets (normal and attack), no shipped results (the files in tmp_path)."""
    import shutil

    normal, attack = tmp_path / "normal.csv", tmp_path / "attack.csv"
    shutil.copyfile(small_files / "normal.csv", normal)
    shutil.copyfile(small_files / "attack.csv", attack)
    ds = dataset.Dataset().load(normal).load(attack)
    return AppState(dataset=ds, dataset_label="test files")


def test_bad_upload_shows_one_line_and_keeps_dataset(small_state):
    panel = DataPanel(small_state)
    before = small_state.dataset
    panel.uploader.simulate_upload("broken.csv", b"Timestamp (s),ArmDisarm\n1,2,3\n")
    assert small_state.dataset is before
    assert "broken.csv: " in panel.error.value
    assert panel.error.layout.display is None  # visible
    assert "Traceback" not in panel.error.value


def test_upload_above_limit_is_refused_with_the_limit(small_state):
    panel = DataPanel(small_state)
    before = small_state.dataset
    panel.uploader.simulate_upload("huge.csv", b"x" * (UPLOAD_LIMIT + 1))
    assert small_state.dataset is before
    assert "above the 8 MiB upload limit" in panel.error.value


def test_the_server_checks_what_arrived_not_what_the_client_says(small_state, monkeypatch):
    from avpviz.ui import upload

    panel = DataPanel(small_state)
    before = small_state.dataset
    up = panel.uploader
    up.limit = 10 * UPLOAD_LIMIT  # a client may set the synced trait: it is not the check
    # a buffer above the limit that claims to be small, as a hostile page sends it
    up._handle(up, {"kind": "file", "name": "x.csv", "size": 5}, [b"x" * (UPLOAD_LIMIT + 1)])
    assert small_state.dataset is before and "above the 8 MiB upload limit" in panel.error.value
    # hostile content: wrong types, NaN size, no dict: one line or nothing, never a traceback
    up._handle(up, {"kind": "refused", "name": ["a"], "size": float("nan")}, [])
    assert "above the 8 MiB upload limit" in panel.error.value
    up._handle(up, "not a dict", [])
    assert small_state.dataset is before
    # the page's budget: full, the next upload is refused with the reason, data kept
    monkeypatch.setitem(upload._BUDGET, "received", upload.UPLOAD_BUDGET - 10)
    up._handle(up, {"kind": "file", "name": "y.csv"}, [b"a,b\n1,2\n" * 4])
    assert small_state.dataset is before
    assert "limit is 80 MiB: reload the page" in panel.error.value


def test_good_upload_adds_subset(small_state, tmp_path):
    panel = DataPanel(small_state)
    path = tmp_path / "more.csv"
    to_real_csv(synthetic_log(400, seed=5, label=None), path)
    panel.upload_label.value = "attack"
    panel.uploader.simulate_upload("more.csv", path.read_bytes())
    assert small_state.dataset.names == ["normal.csv", "attack.csv", "more.csv"]
    assert small_state.dataset["more.csv"].label == 1
    assert panel.error.value == ""


@pytest.mark.slow
def test_invalid_vehicle_parameter_keeps_previous_params(small_state):
    panel = ModelPanel(small_state)
    before = small_state.params
    panel.fields["m"].value = -1.0
    assert small_state.params == before
    assert "VehicleParams.m must be a finite positive number" in panel.error.value
    panel.fields["m"].value = 3.0
    assert small_state.params.m == 3.0
    assert panel.error.value == ""


def test_convention_shows_stability(small_state):
    panel = ModelPanel(small_state)
    small_state.params = vehicle.QCAR_PAPER
    assert "unstable" in panel.matrices.value and "avp-badge-ok" in panel.matrices.value


def test_convention_toggle_redraws_matrices_and_estimates(small_state):
    panel = ModelPanel(small_state)
    assert panel.convention.value == "paper"
    assert 'font-weight:bold">paper:' in panel.matrices.value
    before = panel.residual.value
    panel.convention.value = "textbook"  # the change event a click on the toggle sends
    assert 'font-weight:bold">textbook:' in panel.matrices.value
    assert 'font-weight:normal">paper:' in panel.matrices.value
    # the one-step estimates are recomputed in the other convention (their RMSE changes)
    assert panel.residual.value != before
    panel.convention.value = "paper"
    assert panel.residual.value == before


@pytest.mark.slow
def test_train_then_threshold_readout_matches_library(small_state):
    train = TrainPanel(small_state)
    panel = ThresholdPanel(small_state)
    train.models.value = ("nb",)
    train.button.click()
    assert train.error.value == ""
    assert "F1 score" in train.metrics.value
    assert panel.view is not None
    for T in (0.2, 0.5, 0.9):
        panel.slider.value = T
        result = next(iter(small_state.results.values()))
        scores = result.scores["nb"]
        mask = np.isfinite(scores)
        r = th.sweep(result.y[mask], scores[mask]).at(T)
        text = panel.fpfn.value
        assert f"FP = {r.fp:,}" in text and f"FN = {r.fn:,}" in text
        assert f"FP rate = {r.fpr:.4f}" in text
        # the rates chart's lines are the readout's rates (pooled), not a fold median
        rates_chart = panel._charts[1].spec
        rows = [row for values in rates_chart["datasets"].values() for row in values]
        at_half = {r["rate"]: r["value"] for r in rows if "value" in r and abs(r["T"] - 0.5) < 1e-9}
        pooled = th.sweep(result.y[mask], scores[mask]).at(0.5)
        assert at_half == pytest.approx({"FP rate": pooled.fpr, "FN rate": pooled.fnr})


def test_train_without_both_classes_says_so(small_state):
    small_state.dataset = small_state.dataset.remove("normal.csv")
    train = TrainPanel(small_state)
    train.button.click()
    assert "training needs normal and attack data" in train.error.value


@pytest.mark.slow
def test_training_more_models_keeps_the_earlier_ones(small_state, tmp_path, monkeypatch):
    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path))
    train = TrainPanel(small_state)
    train.models.value = ("nb",)
    train.button.click()
    train.models.value = ("lr",)
    train.button.click()
    (label,) = small_state.results
    assert label == "paper/stratified"
    assert small_state.results[label].models == ["nb", "lr"]  # kept for the other panels
    assert train.last.models == ["lr"]  # this run holds the chosen model only
    assert "done" in train.progress_text.value and train.progress.value == train.progress.max
    assert "trained now" in train.run_summary.value
    assert small_state.current == (label, "lr")  # every panel now shows it
    # the same settings again: precomputed (the cache), said so, no time claimed
    train.button.click()
    assert train.last.cached["lr"]
    assert "computed before with these settings" in train.run_summary.value
    assert train.progress_text.value == "looked up"
    assert "precomputed" in train.metrics.value
    train.recompute.click()  # really trains
    assert not train.last.cached["lr"] and "trained now" in train.run_summary.value


@pytest.mark.slow
def test_replay_follows_threshold_and_reports_episodes(small_state):
    from avpviz.ui import ReplayPanel

    train = TrainPanel(small_state)
    train.models.value = ("nb",)
    train.button.click()
    replay = ReplayPanel(small_state)
    assert replay.run.value is not None
    small_state.threshold = 0.3  # no event loop here: applied at once
    assert replay._chart.params.threshold == 0.3
    # the synthetic logs carry no laser column: the panel says why there are no delays
    assert "No per-row laser ground truth" in replay.events.value


def test_charts_share_one_copy_of_the_vega_bundle():
    import altair as alt

    from avpviz.ui import vega

    spec = alt.Chart(alt.Data(values=[{"x": 1}])).mark_point().encode(x="x:Q")
    a, b = vega.chart_widget(spec), vega.chart_widget(spec, "avp-extra")
    assert isinstance(a, alt.JupyterChart) and "avp-extra" in b._dom_classes
    bundle = alt.JupyterChart._esm  # what enable_offline() put there
    assert len(bundle) > 100_000
    # each chart carries a small shim; the one loader widget carries the bundle
    assert len(a._esm) < 2_000 and len(b._esm) < 2_000
    assert vega._loader.source == bundle
    assert isinstance(b, vega.shared_bundle_chart_class())


@pytest.mark.slow
def test_model_panel_draws_the_free_run_and_the_baseline(small_state):
    panel = ModelPanel(small_state)
    panel.range.value = (100, 400)
    assert "avp-free-run" in panel.free_box._dom_classes
    assert len(panel.free_box.children) == 2  # v_y and r
    assert "previous-sample RMSE" in panel.residual.value
    assert "free run RMSE, paper" in panel.residual.value
    assert "started from the measured state there" in panel.free_text.value
    assert "602.41 x the step of the logged yaw angle" in panel.spikes.value
    panel.delay.value = 0.12
    assert "command delay 0.12 s" in panel.residual.value
    # the convention labels are short enough for their buttons
    assert all(len(label) <= 24 for label in panel.convention._options_labels)


def test_paper_checks_widget_lists_each_check():
    from avpviz.findings import paper_checks
    from avpviz.ui.paper import paper_checks_widget

    w = paper_checks_widget()
    assert "avp-paper" in w._dom_classes
    assert w.value.count("<tr>") == len(paper_checks()) + 1  # header + one row per check
    assert "78.1%" in w.value and "0.044145" in w.value


def test_threshold_panel_shows_the_paper_beside_avpviz(small_state):
    panel = ThresholdPanel(small_state)
    assert panel.paper in panel.children
    shown = [c for c in panel.paper.children if "avp-paper" in getattr(c, "_dom_classes", ())]
    assert len(shown) == 1 and "Table IV" in shown[0].value


@pytest.mark.slow
def test_train_panel_offers_every_scheme_and_physics_for_detectors(
    small_state, tmp_path, monkeypatch
):
    from avpviz import evaluate

    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path))
    panel = TrainPanel(small_state)
    assert [v for _, v in panel.cv.options] == list(evaluate.CV_SCHEMES)
    panel.models.value = ("physres", "ocsvm")
    assert panel.features.value == "physics"
    panel.cv.value = "runs"
    assert "runs held out" in panel.feature_help.value
    panel.models.value = ("nb",)
    panel.train()
    assert "All attack rows come from one subset (attack.csv)." in panel.metrics.value


# --------------------------------------------------------------------------- training in the panel


@pytest.fixture(scope="module")
def trained_cache(tmp_path_factory):
    """The result cache of ``trained``, one for the module: the first test that asks for it
    trains NB and LR on the small files, the next ones find the same entries (no test of
    ``trained`` asks whether its result was looked up; test_training_more_models_keeps_the_
    earlier_ones does, with a cache of its own)."""
    return tmp_path_factory.mktemp("trained-cache")


@pytest.fixture
def trained(small_state, trained_cache, monkeypatch):
    """small_state with NB and LR trained under stratified CV (the module's cache)."""
    monkeypatch.setenv("AVPVIZ_CACHE", str(trained_cache))
    train = TrainPanel(small_state)
    train.models.value = ("nb", "lr")
    train.button.click()
    assert train.error.value == ""
    return small_state, train


@pytest.mark.slow
def test_one_current_model_followed_by_every_panel(trained):
    from avpviz.ui import ExportPanel, ReplayPanel

    state, _train = trained
    panels = [ThresholdPanel(state), ReplayPanel(state), ExportPanel(state)]
    assert state.current == ("paper/stratified", "nb")  # the first model trained
    for p in panels:
        assert p.chooser.dropdown.value == state.current
        assert "Naive Bayes" in p.chooser.line.value and "stratified 5-fold" in p.chooser.line.value
    panels[1].chooser.dropdown.value = ("paper/stratified", "lr")  # choose in Replay
    assert state.current == ("paper/stratified", "lr")
    for p in panels:
        assert p.chooser.dropdown.value == ("paper/stratified", "lr")
        assert "Logistic Regression" in p.chooser.line.value
    assert panels[0].view.key == "lr"


@pytest.mark.slow
def test_confusion_matrix_equals_readout_and_t1_flags_nothing(trained):
    import re

    state, _ = trained
    panel = ThresholdPanel(state)
    for T in (0.0, 0.37, 1.0):
        panel.slider.value = T
        r = panel.view.sweep.at(T)
        cells = [
            int(x.replace(",", "")) for x in re.findall(r"<b>([\d,]+)</b>", panel.confusion.value)
        ]
        assert cells == [r.tp, r.fn, r.fp, r.tn]
        assert f"TP = {r.tp:,}" in panel.fpfn.value and f"FN = {r.fn:,}" in panel.fpfn.value
        # the ROC and PR markers sit at the readout's numbers, not a downsampled neighbour
        roc, pr = panel._charts[2], panel._charts[3]
        assert roc.params.op0_x == pytest.approx(r.fpr) and roc.params.op0_y == pytest.approx(r.tpr)
        assert pr.params.op0_x == pytest.approx(r.recall)
    assert "flags nothing" in panel.note.value  # T = 1: said in words
    assert panel._charts[3].params.op0_y == -1.0  # precision undefined: marker hidden


@pytest.mark.slow
def test_compare_model_draws_both_curves_with_operating_points(trained):
    state, _ = trained
    panel = ThresholdPanel(state)
    panel.compare.dropdown.value = ("paper/stratified", "lr")
    assert state.compare == ("paper/stratified", "lr")
    roc = panel._charts[2]
    models_drawn = {
        row["model"] for rows in roc.spec["datasets"].values() for row in rows if "model" in row
    }
    assert models_drawn == {"Naive Bayes", "Logistic Regression"}
    panel.slider.value = 0.3
    r2 = panel.compared_view.sweep.at(0.3)
    assert roc.params.op1_x == pytest.approx(r2.fpr) and roc.params.op1_y == pytest.approx(r2.tpr)


@pytest.mark.slow
def test_k_above_n_is_a_plain_sentence_next_to_k_cleared_when_fixed(trained):
    from avpviz.ui import ReplayPanel

    state, _ = trained
    replay = ReplayPanel(state)
    replay.n.value = 20
    replay.k.value = 30
    assert "k must not exceed n" in replay.kofn_error.value
    assert "internal error" not in replay.kofn_error.value.lower()
    assert replay.error.value == ""
    replay.n.value = 40  # valid again
    assert replay.kofn_error.value == "" and replay.kofn_error.layout.display == "none"


def test_internal_error_is_short_and_logged(small_state, caplog):
    panel = ThresholdPanel(small_state)

    def boom():
        raise ZeroDivisionError("secret detail")

    with caplog.at_level("ERROR", logger="avpviz.ui"):
        panel.guard(boom)()
    assert re.search(
        r"went wrong inside the app \(error [0-9a-f]{6}, logged on the server\)", panel.error.value
    )
    assert "secret detail" not in panel.error.value and "Traceback" not in panel.error.value
    assert "secret detail" in caplog.text  # the details are in the log


@pytest.mark.slow
def test_url_state_round_trip_and_bad_values(trained):
    from avpviz.ui import ShareBar

    state, _ = trained
    panel = ThresholdPanel(state)
    share = ShareBar(state)
    share.read_url("model=lr&cv=stratified&features=paper&T=0.3&margin=0.2,0.6")
    assert share.messages == []
    # the charts are rebuilt with the link's T and margin in their spec (what the browser draws)
    params = {p["name"]: p.get("value") for p in panel._charts[0].spec["params"]}
    assert params["threshold"] == 0.3 and (params["margin_lo"], params["margin_hi"]) == (0.2, 0.6)
    assert state.current == ("paper/stratified", "lr")
    assert state.threshold == 0.3 and state.margin == (0.2, 0.6)
    assert share.sync.query == "model=lr&cv=stratified&features=paper&T=0.3&margin=0.2,0.6"
    # a fresh state reads its own link back
    other = AppState(dataset=state.dataset, results=dict(state.results))
    assert other.apply_query(share.sync.query) == []
    assert (other.current, other.threshold, other.margin) == (state.current, 0.3, (0.2, 0.6))
    share.read_url("model=zz&T=7&margin=0.9,0.1&cv=nope")
    text = " ".join(share.messages)
    assert "model='zz' is not a model key" in text and "T='7' is not a number from 0 to 1" in text
    assert "margin='0.9,0.1'" in text and "cv='nope' is not a CV scheme" in text
    assert "Defaults are shown instead" in share.message.value
    assert state.threshold == 0.3  # bad values change nothing


@pytest.mark.slow
def test_url_asks_for_an_untrained_model_presets_train(trained):
    from avpviz.ui import ShareBar

    state, train = trained
    share = ShareBar(state)
    share.read_url("model=rf&cv=blocked")
    assert "is not trained on the data loaded here yet" in share.messages[0]
    assert train.models.value == ("rf",) and train.cv.value == "blocked"


@pytest.mark.slow
def test_new_data_keeps_results_by_fingerprint(trained, tmp_path):
    state, _ = trained
    panel = DataPanel(state)
    before = dict(state.results)
    path = tmp_path / "more.csv"
    to_real_csv(synthetic_log(400, seed=5, label=1), path)
    panel.uploader.simulate_upload("more.csv", path.read_bytes())
    assert state.results == {}
    assert "belong to the previous data and are kept aside" in panel.results_note.value
    assert "model results (trained or precomputed)" in panel.results_note.value
    state.set_dataset(state.dataset.remove("more.csv"), "test files")
    assert state.results.keys() == before.keys()
    assert "came back" in state.results_note
    # the same file twice: said, not silent
    panel.uploader.simulate_upload("more.csv", path.read_bytes())
    panel.uploader.simulate_upload("more.csv", path.read_bytes())
    assert "replaced it" in panel.notice.value


def test_non_numeric_extra_column_is_noted_not_refused(small_state, tmp_path):
    panel = DataPanel(small_state)
    path = tmp_path / "c.csv"
    to_real_csv(synthetic_log(300, seed=4, label=1), path)
    lines = path.read_text().splitlines()
    text = "\n".join([lines[0] + ",Comment"] + [ln + ",x" for ln in lines[1:]])
    panel.uploader.simulate_upload("c.csv", text.encode())
    assert "c.csv" in small_state.dataset.names and panel.error.value == ""
    assert "column 'Comment' is not numbers" in panel.warning.value
    panel.uploader.simulate_upload("u.csv", text.encode("utf-16"))
    assert "u.csv: is UTF-16 text: save it as UTF-8" in panel.error.value
    panel.uploader.simulate_upload("w.csv", text.encode("utf-32-le"))  # no byte-order mark
    assert "w.csv: is UTF-32 text: save it as UTF-8" in panel.error.value


@pytest.mark.slow  # renders every chart to SVG and PNG (~5 s)
def test_export_names_files_for_what_they_hold(trained):
    import gzip
    import io
    import json

    import pandas as pd

    from avpviz.ui import ExportPanel

    state, _ = trained
    state.margin = (0.25, 0.55)
    state.compare = ("paper/stratified", "lr")
    export = ExportPanel(state)
    links = export.prepare()
    names = [w.filename for w in links]
    assert "avpviz-metrics-paper-stratified-2-models.csv" in names
    assert "avpviz-scores-nb-lr-paper-stratified.csv.gz" in names
    margins = next(w for w in links if w.filename.startswith("avpviz-margins-nb"))
    assert "your-margin-0.25-0.55" in margins.filename
    assert pd.read_csv(io.BytesIO(margins.data))["margin"].iloc[0] == "0.25 - 0.55"
    scores = next(w for w in links if w.filename.endswith(".csv.gz"))
    frame = pd.read_csv(io.BytesIO(gzip.decompress(scores.data)))
    assert {"score_nb", "score_lr"} <= set(frame.columns)
    for chart in ("histogram", "rates", "roc", "pr"):
        assert any(n.startswith(f"avpviz-{chart}-nb") and n.endswith(".svg") for n in names)
    assert all("(0 KiB)" not in w.size and w.size for w in links)
    report = export.report()
    page = report.data.decode()
    assert "<svg" in page and "Naive Bayes" in page and "T = 0.500" in page
    assert "normal.csv (normal, " in page  # each subset named with its label and origin
    assert report.filename == "avpviz-report-nb-paper-stratified.html"
    lesson = export.lesson()  # the lesson page of the current result, current model first
    assert lesson.filename == "avpviz-lesson-paper-stratified.html"
    page = lesson.data.decode()
    models = json.loads(page.split('id="avp-lesson-data">')[1].split("</script>")[0])["models"]
    assert [m["name"].split(" · ")[0] for m in models] == ["Naive Bayes", "Logistic Regression"]
    assert models[0]["table"]["n_pos"] == [int(state.results["paper/stratified"].y.sum())]


def test_panels_do_not_import_each_other():
    import ast

    from conftest import REPO

    panels = {"data", "export", "model", "replay", "threshold", "train"}
    for name in panels:
        tree = ast.parse((REPO / "avpviz" / "ui" / f"{name}.py").read_text())
        imported = {
            node.module.rsplit(".", 1)[-1]
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("avpviz.ui.")
        }
        assert not imported & (panels - {name}), (name, imported)


@pytest.mark.slow
def test_simulated_laser_truth_survives_adding_a_file_without_it(
    small_state, tmp_path, monkeypatch
):
    from avpviz import evaluate
    from avpviz.ui import ReplayPanel

    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))
    sim = synthetic_log(1500, seed=7, label=1)
    sim["laser"] = (np.arange(len(sim)) % 500 > 200).astype(int)
    path = tmp_path / "sim.csv"
    sim.to_csv(path, index=False)  # canonical names, laser column kept
    ds = small_state.dataset.load(path, label="attack", name="sim")
    result = evaluate.cross_validate(ds, models=["nb"], cv="stratified")
    assert result.laser is not None
    in_sim = result.subset == "sim"
    assert set(np.unique(result.laser[in_sim])) == {0, 1}  # the truth is kept
    assert np.all(result.laser[~in_sim] == -1)  # unknown, not invented
    state = AppState(dataset=ds, results={"paper/stratified": result})
    replay = ReplayPanel(state)
    replay.run.value = int(result.run[in_sim][0])
    assert "laser on [s]" in replay.events.value
    replay.run.value = int(result.run[~in_sim][0])
    assert "No per-row laser ground truth" in replay.events.value


@pytest.mark.slow
def test_recompute_of_the_shown_model_redraws_threshold_and_replay(trained):
    from avpviz.ui import ReplayPanel

    state, train = trained
    panel, replay = ThresholdPanel(state), ReplayPanel(state)
    old_view, old_chart = panel.view, replay._chart
    train.models.value = ("nb",)
    train.recompute.click()  # same model, same settings, new scores
    new = state.results["paper/stratified"].scores["nb"]
    assert panel.view is not old_view and np.array_equal(panel.view.scores, new[np.isfinite(new)])
    assert replay._chart is not old_chart
    # results of other settings arriving leave the shown model alone (no needless rebuild)
    view = panel.view
    state.add_result("paper/blocked", state.results["paper/stratified"])
    assert panel.view is view


@pytest.mark.slow
def test_app_charts_skip_validation_but_their_specs_are_valid(trained):
    import altair as alt
    import jsonschema

    state, _ = trained
    panel = ThresholdPanel(state)
    for chart in panel._charts:  # built without validation (start-up time); valid all the same
        alt.LayerChart.validate(chart.spec)
    broken = {**panel._charts[0].spec, "layer": "not a list"}
    with pytest.raises(jsonschema.ValidationError, match="is not of type 'array'"):
        alt.LayerChart.validate(broken)


def test_model_panel_opens_where_the_car_drives():
    import pandas as pd

    from avpviz.ui.model import moving_range

    v = np.zeros(1000)
    v[50:120] = 1.0  # too short for a 200-sample window
    v[400:700] = 0.8
    assert moving_range(pd.DataFrame({"v_x": v})) == (400, 600)
    assert moving_range(pd.DataFrame({"v_x": np.zeros(1000)})) == (0, 200)  # never drives
    assert moving_range(pd.DataFrame({"v_x": np.ones(50)})) == (0, 49)  # shorter than a window


def _pooled_sweep(state):
    result = state.results[state.current[0]]
    s = result.scores[state.current[1]]
    ok = np.isfinite(s)
    return th.sweep(result.y[ok], s[ok])


@pytest.mark.parametrize("how", ["cost", "false_alarm_rate", "f1"])
@pytest.mark.slow
def test_threshold_buttons_move_the_slider_to_the_library_choice(trained, how):
    state, _train = trained
    panel = ThresholdPanel(state)
    panel.cost.value, panel.false_alarm_target.value = 3.0, 0.05
    sw = _pooled_sweep(state)
    want = {
        "cost": lambda: th.threshold_min_cost(sw, 3.0),
        "false_alarm_rate": lambda: th.threshold_for_fpr(sw, 0.05),
        "f1": lambda: th.threshold_max_f1(sw),
    }[how]()
    button = {
        "cost": panel.min_cost,
        "false_alarm_rate": panel.meet_false_alarm_target,
        "f1": panel.max_f1,
    }[how]
    panel.slider.value = 0.123 if abs(want.threshold - 0.123) > 1e-3 else 0.9
    button.click()
    assert panel.choice_error.value == ""
    expected = min(max(want.threshold, 0.0), 1.0) if np.isfinite(want.threshold) else 0.0
    assert panel.slider.value == pytest.approx(expected, abs=1e-6)
    r = sw.at(panel.slider.value)
    assert f"FP = {r.fp:,}" in panel.fpfn.value and f"FN = {r.fn:,}" in panel.fpfn.value


@pytest.mark.slow
def test_margin_table_shows_the_library_counts(trained):
    state, _train = trained
    panel = ThresholdPanel(state)
    panel.margin.value = (0.25, 0.7)  # not one of the paper margins the table also lists
    result = state.results[state.current[0]]
    s = result.scores[state.current[1]]
    ok = np.isfinite(s)
    rows = th.margin_table(result.y[ok], s[ok], margins=[(0.25, 0.7)])
    text = panel.margin_table.value
    r = rows[0]
    assert f"{r['normal_misclassified']:,} / {r['n_normal']:,}" in text
    assert f"{r['attack_misclassified']:,} / {r['n_attack']:,}" in text
    assert f"{r['fp_rate']:.4f}" in text


# --------------------------------------------------------------------------- start-up


@pytest.mark.slow
def test_the_page_start_imports_no_sklearn_scipy_xgboost_or_altair():
    """The start-up contract: app.ipynb's code cells, run as Voila runs them, in a fresh
    interpreter, import none of the heavy libraries; those wait for training, the first
    sweep (the Threshold panel shown) or the first chart."""
    import json
    import os
    import subprocess
    import sys

    from conftest import REPO

    nb = json.loads((REPO / "app.ipynb").read_text())
    cells = ["".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code"]
    heavy = ["sklearn", "scipy", "xgboost", "altair", "avpviz.models", "avpviz.charts"]
    script = (
        "import json, sys\n"
        f"for cell in json.loads({json.dumps(json.dumps(cells))}):\n"
        "    exec(cell, globals())\n"
        # a lazy module object is in sys.modules before it loads: count loaded ones only
        "loaded = [m for m in json.loads(sys.argv[1]) if m in sys.modules\n"
        "          and type(sys.modules[m]).__name__ != '_LazyModule']\n"
        "print(json.dumps({'loaded': loaded, 'results': len(state.results)}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script, json.dumps(heavy)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "QUERY_STRING": ""},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["results"] > 0  # the shipped results were loaded: the check is not vacuous
    assert got["loaded"] == []


def _notebook_panels(state):
    from avpviz.ui import ModelPanel, ReplayPanel

    return {
        "model": ModelPanel(state, lazy=True),
        "train": TrainPanel(state, lazy=True),
        "threshold": ThresholdPanel(state, lazy=True),
        "replay": ReplayPanel(state, lazy=True),
    }


@pytest.mark.slow
def test_lazy_panels_draw_when_shown_from_the_state_as_it_is_then(trained):
    state, _ = trained
    panels = _notebook_panels(state)
    for name, p in panels.items():
        assert p.gate is not None and p.gate in p.children, name
        assert p.gate.layout.display is None, name  # the placeholder is visible
    th_panel = panels["threshold"]
    assert th_panel.view is None and th_panel._charts == [] and th_panel.fpfn.value == ""
    assert panels["model"].chart_box.children == () and panels["replay"]._chart is None
    # the state moves before the panels are shown (as a link does: T, margin, model)
    state.current = ("paper/stratified", "lr")
    state.threshold = 0.3
    state.margin = (0.3, 0.6)
    assert th_panel.slider.value == 0.3 and th_panel.margin.value == (0.3, 0.6)
    for p in panels.values():
        p.gate._on_message(p.gate, {"kind": "show"}, [])  # what the browser sends
        assert p.gate.layout.display == "none"
    assert th_panel.view.key == "lr"
    r = th_panel.view.sweep.at(0.3)
    assert f"FP = {r.fp:,}" in th_panel.fpfn.value and "T = 0.300" in th_panel.fpfn.value
    # the charts are built with T and the margin in their spec (a param set before the
    # browser draws a chart is lost, so the spec must hold them)
    hist = th_panel._charts[0]
    assert hist.params.threshold == 0.3
    assert (hist.params.margin_lo, hist.params.margin_hi) == (0.3, 0.6)
    assert th_panel.paper.children  # the paper's checks come with the charts
    assert len(panels["model"].chart_box.children) == 2
    assert panels["replay"]._chart is not None and panels["replay"]._chart.params.threshold == 0.3
    assert "avp-chart" in panels["train"].chart_box.children[0]._dom_classes
    # a second request (the button after the observer) draws nothing twice
    charts_before = list(th_panel._charts)
    th_panel.gate._on_message(th_panel.gate, {"kind": "show"}, [])
    assert th_panel._charts == charts_before


@pytest.mark.slow
def test_lazy_panel_ignores_other_messages_and_shows_build_errors_in_words(trained):
    state, _ = trained
    panel = ThresholdPanel(state, lazy=True)
    for junk in ({"kind": "draw"}, {"kind": ["show"]}, ["show"], "show", None):
        panel.gate._on_message(panel.gate, junk, [])
    assert panel.view is None and panel.gate.layout.display is None

    def broken(*_a, **_k):
        raise RuntimeError("/secret/path exploded")

    panel.show_model = broken
    panel.gate._on_message(panel.gate, {"kind": "show"}, [])
    assert re.search(
        r"went wrong inside the app \(error [0-9a-f]{6}, logged on the server\)", panel.error.value
    )
    assert "/secret/path" not in panel.error.value and "Traceback" not in panel.error.value
    assert panel.gate.layout.display is None  # still offered: the next request tries again
    del panel.show_model
    panel.gate._on_message(panel.gate, {"kind": "show"}, [])
    assert panel.view is not None and panel.error.value == ""  # drawn, the message cleared
    assert panel.gate.layout.display == "none"


@pytest.mark.slow
def test_lazy_threshold_choice_buttons_draw_the_panel_first(trained):
    state, _ = trained
    panel = ThresholdPanel(state, lazy=True)
    panel.max_f1.click()
    assert panel.view is not None
    assert "maximum F1" in panel.choice.value and panel.choice_error.value == ""
    assert panel.slider.value == pytest.approx(
        min(max(th.threshold_max_f1(panel.view.sweep).threshold, 0.0), 1.0)
    )


@pytest.mark.slow
def test_memory_is_handed_back_after_training_even_when_it_fails(small_state, monkeypatch):
    import sys

    import avpviz.ui.train as train_module
    from avpviz.server.process import release_memory

    if sys.platform.startswith("linux"):
        assert release_memory() is True  # glibc's malloc_trim ran
    calls = []
    monkeypatch.setattr(train_module, "release_memory", lambda: calls.append(1) or True)
    panel = TrainPanel(small_state)
    panel.models.value = ("nb",)

    def broken(*_a, **_k):
        raise RuntimeError("fold exploded")

    monkeypatch.setattr(train_module.evaluate, "cross_validate", broken)
    monkeypatch.setattr(train_module.training_worker, "cross_validate_isolated", broken)
    panel.button.click()  # guarded: the message in words
    assert re.search(
        r"went wrong inside the app \(error [0-9a-f]{6}, logged on the server\)", panel.error.value
    )
    assert calls == [1] and panel.button.disabled is False


@pytest.mark.slow
def test_a_lazy_train_panel_shows_its_run_even_when_trained_before_drawn(
    small_state, tmp_path, monkeypatch
):
    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))
    panel = TrainPanel(small_state, lazy=True)
    assert panel.metrics.value == "" and panel.gate.layout.display is None
    panel.models.value = ("nb",)
    panel.button.click()
    assert panel.error.value == ""
    assert "Naive Bayes" in panel.metrics.value and panel.gate.layout.display == "none"


def test_audit_says_when_a_file_cannot_tell_computed_from_sensed():
    # The audit table's last column: 'computed' on a driving log whose lateral states
    # follow the identities, 'not simply computed' when they are sensed (noise added),
    # 'cannot tell' for a car that never moves (all 0: the identities hold trivially),
    # the same verdict as the command line's audit text.
    from avpviz.ui.data import derived_verdict

    driving = synthetic_log(2000, seed=3)
    sensed = driving.copy()
    sensed["v_y"] = sensed["v_y"] + np.random.default_rng(0).normal(0, 0.01, len(sensed))
    parked = driving.copy()
    for col in ("v_x", "v", "v_y", "psi", "r"):
        parked[col] = 0.0
    verdicts = [derived_verdict(dataset.derived_findings(f)) for f in (driving, sensed, parked)]
    assert verdicts == ["computed", "not simply computed", "cannot tell (never moves)"]
    text = dataset.format_audit(dataset.audit(parked, "parked"))
    assert "cannot tell computed from sensed" in text


# --------------------------------------------------------------------------- training in a worker


@pytest.mark.slow  # starts a training worker
def test_train_panel_in_a_worker_gives_the_in_process_numbers(small_state, tmp_path, monkeypatch):
    monkeypatch.delenv("AVPVIZ_TRAIN_IN_PROCESS")
    panels = {}
    for isolated in (True, False):
        monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / f"cache-{isolated}"))
        panel = TrainPanel(small_state, isolated=None if isolated else False)
        assert panel.isolated is isolated  # the default is the worker
        panel.models.value = ("nb", "lr")
        panel.button.click()
        assert panel.error.value == ""
        assert panel.progress.value == panel.progress.max == 10
        assert panel.progress_text.value == "done"
        assert "trained now: Naive Bayes, Logistic Regression in" in panel.run_summary.value
        panels[isolated] = panel
    a, b = panels[True].last, panels[False].last
    assert a.models == b.models == ["nb", "lr"] and not any(a.cached.values())
    for k in a.models:
        assert np.array_equal(a.scores[k], b.scores[k], equal_nan=True)
        assert a.summary[k] == b.summary[k]
    assert np.array_equal(a.fold, b.fold) and np.array_equal(a.y, b.y)
    # the table differs in its timings only (fit seconds, measured in each process)
    assert "F1 score" in panels[True].metrics.value and a.fit_seconds["lr"] > 0


@pytest.mark.slow  # starts training workers
def test_a_worker_killed_mid_training_leaves_the_panel_usable(small_state, tmp_path, monkeypatch):
    import functools

    import avpviz.ui.train as train_module
    from avpviz.server import training_worker

    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))
    panel = TrainPanel(small_state, isolated=True)
    panel.models.value = ("nb",)
    # the results the kill must leave alone: trained here, in this process (a worker's
    # result is the in-process one: test_train_panel_in_a_worker_gives_the_in_process_numbers)
    panel.isolated = False
    panel.button.click()
    panel.isolated = True
    assert panel.error.value == ""
    before = dict(small_state.results)
    (label,) = before
    first = panel.last
    # SIGKILL, as the out-of-memory killer sends, while Logistic Regression fits fold 3
    killed = functools.partial(training_worker.TrainingRun, _test={"kill_at": ("lr", 2)})
    monkeypatch.setattr(train_module.training_worker, "TrainingRun", killed)
    panel.models.value = ("nb", "lr")
    panel.recompute.click()
    shown = panel.error.value
    assert "Training stopped: the server" in shown and "ran out of memory" in shown
    assert "killed by signal 9" in shown and "train fewer models" in shown
    assert "Traceback" not in shown and "Something went wrong" not in shown
    assert "Kept: Naive Bayes; not trained: Logistic Regression" in shown
    assert panel.progress_text.value == "Logistic Regression: fold 3 of 5 (stopped)"
    # everything already there is kept, and what finished before the kill (NB, retrained)
    assert list(small_state.results) == list(before)
    assert small_state.results[label].models == ["nb"] and panel.last is not first
    assert panel.last.models == ["nb"] and not panel.last.cached["nb"]
    assert panel.button.disabled is False and "Naive Bayes" in panel.metrics.value
    assert (
        "not trained (stopped): Logistic Regression" in panel.run_summary.value
    )  # issue 24 wording
    monkeypatch.undo()  # the next training works, and clears the message
    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))
    panel.button.click()
    assert panel.error.value == "" and panel.last.models == ["nb", "lr"]
    assert small_state.results[label].models == ["nb", "lr"]


@pytest.mark.slow  # starts a training worker
def test_an_error_in_the_worker_is_the_same_one_line_message(small_state, tmp_path):
    # three attack rows for five folds: cross_validate's own check, in the worker
    tiny = tmp_path / "tiny.csv"
    to_real_csv(synthetic_log(3, seed=4, label=1), tiny)
    small_state.dataset = small_state.dataset.remove("attack.csv").load(tiny)
    messages = {}
    for isolated in (True, False):
        panel = TrainPanel(small_state, isolated=isolated)
        panel.button.click()
        messages[isolated] = panel.error.value
    assert messages[True] == messages[False]
    assert "cv: only 3 attack samples for 5 folds" in messages[True]
    assert panel.progress_text.value == "(stopped)"  # stopped before any model started


@pytest.mark.slow
def test_docs_behaviour_panel_figures_are_the_panels_on_the_bundled_data():
    # docs/behaviour.md quotes what the Behaviour model panel shows on its default range of
    # the bundled data; they went stale once when the data changed.
    import re

    from conftest import REPO

    state = AppState(dataset=dataset.bundled_dataset(), dataset_label="bundled")
    panel = ModelPanel(state)
    assert panel.subset.value == "sim-normal"
    cells = re.findall(r"<td>([^<]*)</td>", panel.residual.value)
    v_y_one_step, v_y_previous = float(cells[1]), float(cells[2])
    step = re.search(
        r"the largest step here, ([0-9.]+) rad, reads as ([0-9.]+) rad/s", panel.spikes.value
    )
    readme = " ".join((REPO / "docs" / "behaviour.md").read_text().split())
    assert f"v_y RMSE {v_y_one_step:.3g} m/s for the paper model's one-step estimate" in readme
    assert (
        f"{v_y_one_step:.3g}" == f"{v_y_previous:.3g}"
    )  # "the same as the baseline's to three figures"
    assert f"the largest step, {step.group(1)} rad, reads as {step.group(2)} rad/s" in readme


# --------------------------------------------------------------------------- sensed logs


def _sensed_files(yaw_unit="deg/s", seed=7):
    import dataclasses

    from avpviz import sensed, vehicle

    truth = dataclasses.replace(vehicle.QCAR_PHYSICAL, Cf=40.0, Cr=60.0)
    files = sensed.simulate_sensed(truth, duration=60, seed=seed, yaw_unit=yaw_unit)
    return {k: v.to_csv(index=False).encode() for k, v in files.items()}


@pytest.mark.slow
def test_sensed_section_upload_map_fit(small_state):
    from avpviz import fit

    panel = ModelPanel(small_state)
    sec = panel.sensed
    assert "avp-sensed" in sec._dom_classes
    for name, data in _sensed_files().items():
        sec.upload.simulate_upload(name, data)
    assert "imu.csv" in sec.files.value and "commands.csv" in sec.files.value
    # guessed from the headers, one line per role
    assert sec.maps.value.splitlines() == [
        "time=stamp:s",
        "speed=speed:m/s",
        "steering=steering:rad",
        "yaw_rate=gz:rad/s",
    ]
    sec.window.value = 2.0
    sec.fit_button.click()
    res = sec.result
    assert isinstance(res, fit.FitResult)
    assert sec.error.layout.display == "none"
    assert "yaw rate looks like deg/s" in sec.summary.value  # the guess said rad/s
    assert abs(res.delay - 0.12) < 0.02
    assert "avp-sensed-table" in sec.table.value
    for model in fit.MODELS:
        assert model in sec.table.value
    assert f"{res.table.loc['textbook (fitted)', 'free_rmse_r']:.4g}" in sec.table.value
    assert len(sec.chart_box.children) == 1


@pytest.mark.slow
def test_sensed_section_bad_input_changes_nothing(small_state):
    panel = ModelPanel(small_state)
    sec = panel.sensed
    sec.fit_button.click()
    assert "upload a sensed log first" in sec.error.value
    for name, data in _sensed_files("rad/s").items():
        sec.upload.simulate_upload(name, data)
    sec.window.value = 2.0
    sec.fit_button.click()
    good, table = sec.result, sec.table.value
    assert good is not None
    # a broken file: one line, the files and the fit stay
    sec.upload.simulate_upload("broken.csv", b"")
    assert "broken.csv: file is empty" in sec.error.value
    assert len(sec.tables) == 2
    # a bad mapping: one line, the shown fit stays
    sec.maps.value = "time=stamp\nspeed=speed\nsteering=nope\nyaw_rate=gz"
    sec.fit_button.click()
    assert "no file has the column &#x27;nope&#x27;" in sec.error.value
    assert "Traceback" not in sec.error.value
    assert sec.result is good and sec.table.value == table


def test_sensed_example_button(small_state):
    panel = ModelPanel(small_state)
    sec = panel.sensed
    sec.example.click()
    assert [t.attrs["name"] for t in sec.tables] == ["simulated-commands.csv", "simulated-imu.csv"]
    assert "simulated example" in sec.files.value


def test_sensed_section_internal_error_is_one_line(small_state, monkeypatch):
    from avpviz import sensed

    sec = ModelPanel(small_state).sensed
    sec.example.click()

    def boom(*_a, **_k):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(sensed, "join", boom)
    sec.fit_button.click()
    assert re.search(
        r"went wrong inside the app \(error [0-9a-f]{6}, logged on the server\)", sec.error.value
    )
    assert "Traceback" not in sec.error.value and "boom" not in sec.error.value
    assert sec.result is None


@pytest.mark.slow  # starts training workers
def test_training_on_a_kernel_loop_leaves_the_page_live_and_stop_keeps_what_finished(
    small_state, tmp_path, monkeypatch
):
    import asyncio
    import time

    monkeypatch.setenv("AVPVIZ_CACHE", str(tmp_path / "cache"))
    panel = TrainPanel(small_state, isolated=True)
    panel.models.value = ("nb", "lr")

    async def lesson():
        start = time.monotonic()
        panel.button.click()  # as the kernel's message loop calls it: returns at once
        assert time.monotonic() - start < 1.0 and panel._run is not None
        assert panel.button.disabled and not panel.stop_button.disabled
        # the loop is free: another control's callback runs while the worker trains
        panel.cv.value = "runs"
        assert "runs" in panel.feature_help.value.lower() or panel.cv.value == "runs"
        again = TrainPanel(small_state, isolated=True)  # another panel answers too
        again.button.click()  # ... its own training starts (and is stopped below)
        again.stop_button.click()
        assert "Training stopped (Stop pressed)" in again.error.value
        deadline = time.monotonic() + 120
        while "Logistic Regression" not in panel.progress_text.value:
            assert time.monotonic() < deadline and panel._run is not None
            await asyncio.sleep(0.05)
        panel.stop_button.click()

    asyncio.run(lesson())
    shown = panel.error.value
    assert "Training stopped (Stop pressed). Kept: Naive Bayes; not trained: Logistic" in shown
    assert panel._run is None and panel.stop_button.disabled and not panel.button.disabled
    assert panel.last.models == ["nb"] and small_state.results  # the finished model is kept
    # stratified, as chosen when Train was pressed (the menu changed during the run)
    assert panel.last.scheme == "stratified"


def _client_update(widget, state) -> None:
    """What the kernel does with a widget update a client sent over the websocket."""
    widget._handle_msg({"content": {"data": {"method": "update", "state": state}}, "buffers": []})


def test_hostile_widget_values_get_the_controls_own_message(small_state, caplog):
    import logging

    train = TrainPanel(small_state)
    panel = ThresholdPanel(small_state)
    train.models.value = ("nb",)
    train.button.click()
    slider, before = panel.slider, panel.slider.value
    sent = []
    slider._send = lambda msg, buffers=None: sent.append(msg)
    hostile = [float("nan"), float("inf"), "0.5", True, "x" * 10**6, [0.1]]
    with caplog.at_level(logging.WARNING, logger="avpviz.ui"):
        for value in hostile:
            _client_update(slider, {"value": value})
            assert slider.value == before  # nothing changed
            shown = panel.error.value
            assert "Threshold: " in shown and "the value was not changed" in shown
            assert "Traceback" not in shown and len(shown) < 400
    assert len(sent) == len(hostile)  # the kept value went back to the browser each time
    assert sum("refused a client's update" in r.getMessage() for r in caplog.records) == 6
    _client_update(slider, {"value": 0.25})  # an ordinary value goes through
    assert slider.value == 0.25
    # text: huge strings refused, a state that is not a dict too
    text = train.progress_text
    _client_update(text, {"value": "y" * (10**5 + 1)})
    assert text.value != "y" * (10**5 + 1)
    _client_update(train.models, {"index": ["a", None]})
    assert train.models.value == ("nb",) and "Models: [&#x27;a&#x27;, None] is not a number" in (
        train.error.value
    )
