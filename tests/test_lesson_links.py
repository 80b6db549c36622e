"""docs/lesson.md's links, kernel side: each link sets the state it names, on the bundled data.

The page reads its link in the notebook's last cell (``share.read_url()``); here the same
call gets each link of the lesson plan, on the panels app.ipynb builds over the bundled
data and its shipped results. tests/test_browser_lesson.py opens two of the links in
Chromium (the page hiding panels and headings, the readout, the replay's k of n, the
compared model on the ROC chart); this file checks every link's state.
"""

from __future__ import annotations

import html
import json
import re
import urllib.parse
from pathlib import Path

import pytest

pytest.importorskip("ipywidgets")

from avpviz.ui import AppState
from avpviz.ui.warm import app_page

pytestmark = pytest.mark.slow  # the notebook's panels on the bundled data, per link

LESSON = Path(__file__).resolve().parents[1] / "docs" / "lesson.md"
PANELS = ("data", "model", "train", "threshold", "replay", "export")
NAMES = {"rf": "Random Forest", "nb": "Naive Bayes", "lr": "Logistic Regression"}
SCHEMES = {"stratified": "stratified 5-fold", "runs": "runs held out", "blocked": "time blocks"}


def lesson_links() -> list[str]:
    """The query strings the lesson plan links to, in order (each once)."""
    found = re.findall(r"\]\((\?[^)\s]+)\)", LESSON.read_text())
    return list(dict.fromkeys(found))


def test_the_lesson_plan_has_a_link_per_step():
    links = lesson_links()
    steps = re.findall(r"^## Step \d", LESSON.read_text(), re.M)
    assert len(steps) == 6 and len(links) >= len(steps)


@pytest.fixture(scope="module")
def bundled():
    state = AppState.default()
    if not state.results:
        pytest.skip("no shipped results for the bundled data")
    return state.dataset, dict(state.results)


def _page(bundled):
    """The notebook's cells, in order (avpviz.ui.warm.app_page), over the bundled data."""
    data, results = bundled
    state = AppState(dataset=data, dataset_label="bundled simulated QCar data", results=results)
    share, panels, setup = app_page(state)
    return state, share, panels, setup


@pytest.mark.parametrize("query", lesson_links())
def test_a_lesson_link_sets_the_state_it_names(bundled, query):
    want = {k: v[-1] for k, v in urllib.parse.parse_qs(query[1:]).items()}
    listed = want.get("panels", ",".join(PANELS)).split(",")
    state, share, panels, setup = _page(bundled)
    share.read_url(query)
    assert share.messages == [], share.messages  # nothing in the link refused
    shown = {n for n, p in panels.items() if p.layout.display != "none"}
    assert shown == set(listed)
    assert share.sync.hide == [p for p in PANELS if p not in listed]
    for name in listed:  # the panels the link shows draw as the page would, without error
        panel = panels[name]
        if getattr(panel, "_lazy", False):
            panel.reveal()
        assert panel.error.value == "", (name, panel.error.value)
    thr = panels["threshold"]
    if "model" in want:
        line = thr.chooser.line.value
        assert NAMES[want["model"]] in line and SCHEMES[want.get("cv", "stratified")] in line
    if "T" in want:
        assert f"T = {float(want['T']):.3f}" in thr.fpfn.value
    if "kofn" in want:
        k, n = want["kofn"].split(",")
        assert (panels["replay"].k.value, panels["replay"].n.value) == (int(k), int(n))
    if "compare" in want:
        assert thr.compared_view is not None
        roc = json.dumps(thr.charts.children[2].spec)
        assert "stratified" in roc and "runs held out" in roc
    if "cost" in want:
        assert thr.cost.value == float(want["cost"])
    if want.get("model") == "rf" and want.get("cv", "stratified") == "stratified":
        assert "the paper's setup" in html.unescape(setup.text.value)
    if "range" in want:
        subset, span = want["range"].split(":")
        lo, hi = (float(x) for x in span.split("-"))
        assert panels["model"].subset.value == subset
        assert tuple(panels["model"].range.value) == (lo, hi)
