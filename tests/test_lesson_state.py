"""The page's state as a teacher changes the data: no panel shows a result of other data.

Widget-level (no browser): the panels are built as app.ipynb builds them and driven
through clear / attack-only upload / bundled sequences.
"""

from __future__ import annotations

import ipywidgets as W
import pytest
from conftest import synthetic_log, to_real_csv

pytest.importorskip("ipywidgets")

from avpviz import dataset
from avpviz.ui import (
    AppState,
    DataPanel,
    ExportPanel,
    ModelPanel,
    ReplayPanel,
    ThresholdPanel,
    TrainPanel,
)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Two small files (normal, attack) and one results cache for the module."""
    where = tmp_path_factory.mktemp("lesson-state")
    normal, attack = where / "normal-one.csv", where / "attack-one.csv"
    to_real_csv(synthetic_log(1500, seed=1, label=0, gaps=(700,)), normal)
    to_real_csv(synthetic_log(1500, seed=2, label=1, gaps=(500,)), attack)
    return dataset.Dataset().load(normal).load(attack), where / "cache"


@pytest.fixture(autouse=True)
def _train_in_process(monkeypatch, files):
    monkeypatch.setenv("AVPVIZ_TRAIN_IN_PROCESS", "1")
    monkeypatch.setenv("AVPVIZ_CACHE", str(files[1]))


@pytest.fixture(scope="module")
def results(files):
    """NB and LR with ArmDisarm, NB without, under stratified CV (trained once, cached)."""
    import os

    from avpviz import evaluate
    from avpviz.ui.labels import result_label
    from avpviz.ui.train import merge_results

    os.environ.setdefault("AVPVIZ_CACHE", str(files[1]))
    out = {}
    for keys, armed in ((["nb", "lr"], True), (["nb"], False)):
        r = evaluate.cross_validate(
            files[0], models=keys, cv="stratified", include_armed=armed, cache_dir=files[1]
        )
        label = result_label("paper", "stratified", armed)
        out[label] = merge_results(out.get(label), r)
    return out


def all_text(widget) -> str:
    """Every HTML value, dropdown label and description under ``widget`` (what a page shows)."""
    parts = []
    if isinstance(widget, W.HTML | W.Label):
        parts.append(widget.value)
    if isinstance(widget, W.Dropdown | W.Select | W.SelectMultiple):
        parts.extend(str(label) for label in widget._options_labels)
    for child in getattr(widget, "children", ()):
        parts.append(all_text(child))
    return "\n".join(parts)


@pytest.fixture
def page(files, monkeypatch):
    """The notebook's panels on two small files, NB trained, a choice made, downloads ready.

    The model panel shows no result (lazy here, as in the notebook); the downloads' PNG and
    SVG renderings are replaced by placeholders (only whether links exist is checked).
    """
    from avpviz import charts

    monkeypatch.setattr(charts, "to_png", lambda _c: b"png")
    monkeypatch.setattr(charts, "to_svg", lambda _c: "<svg/>")
    state = AppState(dataset=files[0], dataset_label="files")
    panels = {
        "data": DataPanel(state),
        "model": ModelPanel(state, lazy=True),
        "train": TrainPanel(state),
        "threshold": ThresholdPanel(state),
        "replay": ReplayPanel(state),
        "export": ExportPanel(state),
    }
    panels["train"].models.value = ("nb",)
    panels["train"].button.click()
    panels["threshold"].min_cost.click()
    panels["export"].prepare()
    return state, panels


def _attack_only_bytes(tmp_path) -> bytes:
    path = tmp_path / "only-attack.csv"
    to_real_csv(synthetic_log(900, seed=7, label=1), path)
    return path.read_bytes()


@pytest.mark.slow
def test_the_fixture_shows_the_earlier_data_everywhere(page):
    """The checks below can fail: before the change, every panel shows the run."""
    _state, p = page
    assert "This run" in p["train"].run_summary.value
    assert "attack-one.csv" in all_text(p["train"])  # the fold coverage names the subsets
    assert "minimum total cost" in p["threshold"].choice.value
    assert "Detection margin" in p["threshold"].margin_table.value
    assert p["replay"].chart_box.children and "run " in all_text(p["replay"])
    assert p["export"].links.children


def _assert_nothing_of_the_earlier_data(p, old_names=("normal-one.csv", "attack-one.csv")):
    for name in ("train", "threshold", "replay", "export"):
        text = all_text(p[name])
        for old in old_names:
            assert old not in text, (name, old)
    train, thr, rep, exp = p["train"], p["threshold"], p["replay"], p["export"]
    assert train.last is None and train.run_summary.value == ""
    assert "This run" not in all_text(train) and "done" not in train.progress_text.value
    assert "Nothing trained yet" in train.metrics.value and not train.chart_box.children
    assert thr.view is None and "Train a model first" in thr.fpfn.value
    assert thr.margin_table.value == "" and thr.choice.value == "" and not thr._charts
    assert not rep.chart_box.children and "Train a model first" in rep.events.value
    assert not exp.links.children and exp.summary.value == ""


@pytest.mark.slow
def test_clear_then_attack_only_upload_leaves_no_earlier_result(page, tmp_path):
    state, p = page
    p["data"].clear_button.click()
    assert not len(state.dataset) and state.results == {}
    assert "kept aside" in p["data"].results_note.value  # said where they went
    _assert_nothing_of_the_earlier_data(p)
    p["data"].upload_label.value = "attack"
    p["data"].uploader.simulate_upload("only-attack.csv", _attack_only_bytes(tmp_path))
    assert state.dataset.names == ["only-attack.csv"]
    _assert_nothing_of_the_earlier_data(p)
    p["train"].button.click()  # attack data only: said, and still nothing of the old run
    assert "training needs normal and attack data" in p["train"].error.value
    _assert_nothing_of_the_earlier_data(p)


@pytest.mark.slow
def test_an_upload_to_loaded_data_makes_the_earlier_run_not_current(page, tmp_path):
    state, p = page
    p["data"].upload_label.value = "attack"
    p["data"].uploader.simulate_upload("only-attack.csv", _attack_only_bytes(tmp_path))
    assert state.results == {}  # other data: other results
    # the subsets still loaded may be named; the earlier run's result may not be shown
    _assert_nothing_of_the_earlier_data(p, old_names=())


@pytest.mark.slow
def test_bundled_data_brings_the_shipped_results_and_the_paper_setup(page):
    state, p = page
    p["data"].clear_button.click()
    p["data"].bundled_button.click()
    assert state.current == ("paper/stratified", "rf")
    # the Train panel holds no run of its own, and lists the shipped results of this data
    assert p["train"].last is None and p["train"].run_summary.value == ""
    assert "normal-one.csv" not in all_text(p["train"])
    assert "Random Forest" in p["threshold"].chooser.line.value
    assert p["threshold"].view is not None and p["threshold"].choice.value == ""
    assert "sim-" in all_text(p["replay"])  # the runs of the bundled data


def _seconds(text: str) -> list[float]:
    import re

    return [float(x) for x in re.findall(r"(\d+\.\d) s\b", text)]


@pytest.mark.slow
def test_train_says_what_was_trained_now_and_what_was_looked_up_each_once(page):
    state, p = page
    train = p["train"]
    train.recompute.click()  # trains now: one time, the press's, at least the fitting itself
    first = train.run_summary.value
    assert "trained now: Naive Bayes in" in first and "looked up" not in first
    fit = train.last.fit_seconds["nb"] + train.last.predict_seconds["nb"]
    (said,) = _seconds(first)
    assert said >= round(fit, 1) - 0.05
    assert train.progress_text.value == "done"  # the bar does not repeat the time
    train.button.click()  # the same settings: looked up, nothing trained
    looked = train.run_summary.value
    assert "trained now" not in looked and "looked up in" in looked
    lookup_s, then_s = _seconds(looked)
    # the fit time recorded when the entry was computed (by the fixture's training:
    # Recompute neither reads nor writes the cache), not this press's or the last training's
    assert train.last.cached["nb"]
    recorded = train.last.fit_seconds["nb"] + train.last.predict_seconds["nb"]
    assert then_s == pytest.approx(round(recorded, 1))
    assert train.progress_text.value == "looked up"
    train.recompute.click()  # trains again: its own time, not the look-up's
    again = train.run_summary.value
    assert "trained now: Naive Bayes in" in again and "looked up" not in again
    (said_again,) = _seconds(again)
    fit_again = train.last.fit_seconds["nb"] + train.last.predict_seconds["nb"]
    assert said_again >= round(fit_again, 1) - 0.05


# --------------------------------------------------------------------------- the share link


def _panels(state):
    from avpviz.ui import ShareBar

    return {
        "model": ModelPanel(state, lazy=True),  # its charts: drawn only where a test needs them
        "train": TrainPanel(state, lazy=True),
        "threshold": ThresholdPanel(state),
        "replay": ReplayPanel(state),
        "share": ShareBar(state),
    }


def readout(p) -> dict:
    """What the page shows that a setting can change (the numbers a student reads)."""
    thr, rep, mod = p["threshold"], p["replay"], p["model"]
    return {
        "shown": thr.chooser.line.value,
        "fpfn": thr.fpfn.value,
        "compare": None
        if thr.compared_view is None
        else (thr.compared_view.key, thr.compared_view.sweep.at(0.5).fp),
        "margins": thr.margin_table.value,
        "cost": thr.cost.value,
        "far": thr.false_alarm_target.value,
        "kofn": (rep.k.value, rep.n.value),
        "events": rep.events.value,
        "range": (mod.subset.value, mod.range.value),
        "residual": mod.residual.value,
    }


@pytest.fixture
def linked(files, results):
    """The small data with NB and LR (with ArmDisarm) and NB without ArmDisarm trained."""
    state = AppState(dataset=files[0], dataset_label="files", results=dict(results))
    state.current = ("paper/stratified/no-armed", "nb")
    return state


SETTINGS = {
    "armed": lambda s, p: setattr(s, "current", ("paper/stratified/no-armed", "nb")),
    "model": lambda s, p: setattr(s, "current", ("paper/stratified", "lr")),
    "compare": lambda s, p: setattr(s, "compare", ("paper/stratified", "lr")),
    "T": lambda s, p: setattr(p["threshold"].slider, "value", 0.27),
    "margin": lambda s, p: setattr(p["threshold"].margin, "value", (0.2, 0.7)),
    "cost": lambda s, p: (
        setattr(p["threshold"].cost, "value", 10.0),
        p["threshold"].min_cost.click(),
    ),
    "far": lambda s, p: (
        setattr(p["threshold"].false_alarm_target, "value", 0.05),
        p["threshold"].meet_false_alarm_target.click(),
    ),
    "kofn": lambda s, p: (setattr(p["replay"].n, "value", 5), setattr(p["replay"].k, "value", 3)),
    "range": lambda s, p: (p["model"].reveal(), setattr(p["model"].range, "value", (300, 420))),
}


@pytest.mark.slow  # two pages per setting (~5 s each on a busy 2-core machine)
@pytest.mark.parametrize("setting", list(SETTINGS))
def test_a_link_reopens_with_the_same_readout(linked, setting):
    state = linked
    a = _panels(state)
    SETTINGS[setting](state, a)
    query = a["share"].sync.query
    # a new page on the same server: the same data and results, the link's query
    other = AppState(dataset=state.dataset, dataset_label="files", results=dict(state.results))
    b = _panels(other)
    if setting == "range":
        b["model"].reveal()
    b["share"].read_url(query)
    assert b["share"].messages == []
    assert readout(b) == readout(a), query
    assert b["share"].sync.query == query  # and its own link is the same link


@pytest.mark.slow
def test_each_setting_changes_the_link_and_a_readout(linked):
    """The round trip above is not vacuous: every setting moves the link and a number."""
    state = linked
    base = _panels(state)
    start_query, start = base["share"].sync.query, readout(base)
    for name, change in SETTINGS.items():
        fresh = AppState(dataset=state.dataset, dataset_label="files", results=dict(state.results))
        fresh.current = ("paper/stratified", "nb")
        p = _panels(fresh)
        before_q, before = p["share"].sync.query, readout(p)
        change(fresh, p)
        assert p["share"].sync.query != before_q, name
        assert readout(p) != before, name
    assert start_query and start


@pytest.mark.slow
def test_armdisarm_off_and_a_dear_cost_reopen_after_one_look_up(linked):
    """A new kernel without the result: the link presets Train; one press looks it up."""
    state = AppState(dataset=linked.dataset, dataset_label="files")  # nothing trained yet
    a = _panels(state)
    a["train"].models.value = ("nb",)
    a["train"].include_armed.value = False
    a["train"].button.click()  # the teacher trains it (and the server's cache keeps it)
    a["threshold"].cost.value = 10.0
    a["threshold"].min_cost.click()
    query = a["share"].sync.query
    assert "armed=0" in query and "cost=10" in query
    fresh = AppState(dataset=state.dataset, dataset_label="files")
    b = _panels(fresh)
    b["share"].read_url(query)
    assert "without ArmDisarm is not trained on the data loaded here yet" in b["share"].messages[0]
    assert b["train"].include_armed.value is False and b["train"].models.value == ("nb",)
    b["train"].button.click()
    assert "looked up" in b["train"].run_summary.value  # the cache: nothing trained again
    assert readout(b)["fpfn"] == readout(a)["fpfn"] and b["threshold"].cost.value == 10.0


def test_a_link_shows_only_the_panels_it_names(linked):
    from avpviz.ui import ShareBar

    state = linked
    panels = {"data": DataPanel(state), **_panels(state), "export": ExportPanel(state)}
    share = ShareBar(state)
    share.read_url("panels=data,train,threshold")
    shown = {n for n, p in panels.items() if n != "share" and p.layout.display != "none"}
    assert shown == {"data", "train", "threshold"}
    assert share.sync.hide == ["model", "replay", "export"]
    assert "panels=data,train,threshold" in share.sync.query
    share.read_url("panels=data,nope")
    assert "names no panel list" in share.messages[0]


@pytest.mark.parametrize(
    ("query", "message"),
    [
        ("cost=-1", "cost='-1' is not a number of 0 or more"),
        ("far=2", "far='2' is not a number from 0 to 1"),
        ("kofn=5,3", "kofn='5,3' is not k,n"),
        ("range=zz", "range='zz' is not subset:lo-hi"),
        ("armed=2", "armed='2' is not 0"),
        ("compare=lr:other/runs", "is not a result of the data loaded here"),
        ("data=usb", "data='usb' is not bundled or real"),
    ],
)
def test_a_bad_link_value_is_named_and_changes_nothing(linked, query, message):
    state = linked
    p = _panels(state)
    before = readout(p)
    p["share"].read_url(query)
    assert message in " ".join(p["share"].messages)
    assert readout(p) == before


@pytest.mark.slow
def test_the_offline_download_message_names_no_server_folder(page, monkeypatch):
    from avpviz import fetch
    from avpviz.errors import AVPDataError

    def offline(**_kw):
        raise AVPDataError(
            "cannot download AVP-Normal-Dataset.csv (offline?): download https://x/y.csv by "
            "hand into /root/.cache/avpviz/"
        )

    monkeypatch.setattr(fetch, "fetch_real", offline)
    _state, p = page
    p["data"].fetch_button.click()
    text = p["data"].error.value
    assert "offline?" in text and "https://x/y.csv" in text and "upload it here" in text
    assert ".cache" not in text and "/root" not in text
