"""The lesson page (avpviz.ui.lesson) and the slider's page code (avpviz.slider).

The page code is checked two ways: in Node (when installed), the readout text
against the library's for many count tables, ties of the rounding included;
and in Chromium, a lesson page opened from a file with every request outside
it refused, moved to 20 random slider positions and by the keyboard.
"""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from avpviz import slider
from avpviz import threshold as th
from avpviz.errors import AVPDataError
from avpviz.ui.tables import confusion_html, fpfn_note, fpfn_text

# --------------------------------------------------------------------------- the table


def test_slider_table_counts_are_the_sweep_at_every_grid_position():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 2, 500)
    s = rng.random(500).round(3)  # many scores exactly on the grid: ">" matters there
    sw = th.sweep(y, s)
    table = slider.slider_table([sw], ["m"])
    for k in (0, 1, 250, 500, 999, 1000, *rng.integers(0, 1001, 20)):
        r = sw.at(k / 1000)
        assert (table.tp[0, k], table.fp[0, k]) == (r.tp, r.fp)
    header, buf = table.encode()
    arr = np.frombuffer(buf, dtype="<i4")
    assert (arr[:1001] == table.tp[0]).all() and (arr[1001:] == table.fp[0]).all()
    assert header["n_pos"] == [sw.n_pos] and header["n_neg"] == [sw.n_neg]


def test_slider_table_refuses_bad_input():
    sw = th.sweep([0, 1], [0.2, 0.8])
    with pytest.raises(AVPDataError, match="one name per sweep"):
        slider.slider_table([sw], ["a", "b"])
    with pytest.raises(AVPDataError, match="one scenarios entry"):
        slider.slider_table([sw], ["a"], scenarios=[None, None])
    bad = slider.ScenarioCounts(("x",), ("x",), (1,), np.zeros((1, 5), dtype=np.int64))
    with pytest.raises(AVPDataError, match="scenario counts have shape"):
        slider.slider_table([sw], ["a"], scenarios=[bad])


# --------------------------------------------------------------------------- the page code in Node

_NODE_CHECK = """
const d = JSON.parse(require("fs").readFileSync(process.argv[2]));
const bad = [];
for (const [x, digits, want] of d.formats) {
  const got = AVP_SLIDER.fixed(x, digits);
  if (got !== want) bad.push({ x, digits, want, got });
}
for (const c of d.cases) {
  const header = { steps: 1000, names: ["m"], n_pos: [c.n_pos], n_neg: [c.n_neg], scenarios: [] };
  const table = { header, G: 1001, M: 1, tp: Int32Array.from([c.tp]), fp: Int32Array.from([c.fp]),
    scen: [] };
  const r = AVP_SLIDER.rates(table, 0, 0, c.T, null);
  for (const [what, got] of [["text", AVP_SLIDER.readout(r)], ["matrix", AVP_SLIDER.confusion(r)],
    ["note", AVP_SLIDER.note(r)]]) if (got !== c[what]) bad.push({ what, want: c[what], got });
}
console.log(JSON.stringify(bad.slice(0, 5)));
"""


@pytest.mark.skipif(shutil.which("node") is None, reason="Node.js not installed")
def test_page_code_writes_the_library_readout_character_for_character(tmp_path):
    rng = np.random.default_rng(2)
    # exact ties of the rounding (j / 2^(d+1)) and ordinary values
    values = [j / 32 for j in range(33)] + [j / 8 for j in range(9)] + list(rng.random(300))
    formats = [[float(x), d, f"{float(x):.{d}f}"] for x in values for d in (1, 2, 3, 4)]
    cases = []
    for n_pos, n_neg in ((32, 32), (64, 96), (1000, 7), (5, 0), (0, 3), (12345, 67890)):
        y = np.r_[np.ones(n_pos), np.zeros(n_neg)]
        sw = th.sweep(y, rng.random(n_pos + n_neg).round(2))
        for k in (0, 500, 1000, *rng.integers(0, 1001, 15)):
            r = sw.at(int(k) / 1000)
            cases.append(
                {
                    "tp": r.tp,
                    "fp": r.fp,
                    "n_pos": n_pos,
                    "n_neg": n_neg,
                    "T": int(k) / 1000,
                    "text": fpfn_text(r),
                    "matrix": confusion_html(r),
                    "note": fpfn_note(r),
                }
            )
    (tmp_path / "cases.json").write_text(json.dumps({"formats": formats, "cases": cases}))
    (tmp_path / "check.js").write_text(slider.SLIDER_JS + _NODE_CHECK)
    out = subprocess.run(
        ["node", str(tmp_path / "check.js"), str(tmp_path / "cases.json")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(out.stdout) == []
    # the check can fail: Number.toFixed alone rounds the tie 1/32 up, Python to even
    assert (
        f"{1 / 32:.4f}" == "0.0312"
        and "0.0313"
        in subprocess.run(
            ["node", "-e", "console.log((1/32).toFixed(4))"], capture_output=True, text=True
        ).stdout
    )


# --------------------------------------------------------------------------- the lesson page


@pytest.fixture(scope="module")
def lesson(tmp_path_factory, monkeypatch_module):
    """Two shipped models' lesson page, with per-scenario counts built here from the subsets."""
    from avpviz.ui import AppState, lesson

    state = AppState.default()
    label = "paper/stratified"
    result = state.results[label]

    class BySubset:  # the interface of avpviz.scenarios.ScenarioRates, from the subsets
        def __init__(self, result, key):
            s, sub = result.scores[key], np.asarray(result.subset).astype(str)
            ok = np.isfinite(s)
            self.names = sorted(set(sub[ok]))
            self.kinds = [
                "attack" if result.y[ok][sub[ok] == n].all() else "normal" for n in self.names
            ]
            self.sorted = [np.sort(s[ok & (sub == n)]) for n in self.names]
            self.rows = [x.size for x in self.sorted]

        def on_grid(self, g):
            return np.stack([x.size - np.searchsorted(x, g, side="right") for x in self.sorted])

    monkeypatch_module.setattr(slider, "scenario_rates_of", BySubset)
    page = lesson.lesson_html(
        state.results, state.dataset, [(label, "lr"), (label, "nb")], 0.4, "test page"
    )
    path = tmp_path_factory.mktemp("lesson") / "lesson.html"
    path.write_text(page, encoding="utf-8")
    return path, result, BySubset


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


@pytest.mark.slow
def test_lesson_page_is_one_file_under_the_size_limit(lesson):
    path, _result, _ = lesson
    text = path.read_text()
    assert len(text.encode()) < 3 * 2**20
    assert "https://" not in text.split('id="avp-lesson-data"')[0]  # nothing fetched from hosts
    assert "<script src" not in text and "window.vegaEmbed" in text
    assert "Table III" in text and "sim-normal" in text  # the run's table and the data audit


def test_lesson_refuses_bad_input():
    from avpviz.ui import lesson

    with pytest.raises(AVPDataError, match="at least one trained model"):
        lesson.lesson_html({})
    with pytest.raises(AVPDataError, match="threshold must be a number"):
        lesson.lesson_html({"x": None}, threshold=float("nan"))
    with pytest.raises(AVPDataError, match="has no scores"):
        lesson.lesson_models({}, [("paper/stratified", "lr")])


@pytest.mark.browser
def test_lesson_page_offline_slider_matches_the_library(lesson, browser):
    path, result, by_subset = lesson
    ok = np.isfinite(result.scores["lr"])
    sw = th.sweep(result.y[ok], result.scores["lr"][ok])
    refused = []
    page = browser.new_page()
    page.set_default_timeout(60_000)

    def refuse(route):
        refused.append(route.request.url)
        route.abort()

    page.route(lambda url: not url.startswith("file://"), refuse)
    page_errors: list[str] = []
    page.on("pageerror", lambda e: page_errors.append(str(e)))
    page.goto(path.as_uri())
    page.wait_for_selector("body.avp-ready")
    page.wait_for_function("document.querySelectorAll('.avp-chart svg.marks').length === 4")
    readout = page.locator(".avp-fpfn")
    assert readout.inner_text() == fpfn_text(sw.at(0.4))
    box = page.locator(".avp-t-input")
    rng = np.random.default_rng(22)
    for k in rng.integers(0, 1001, 20):
        T = int(k) / 1000
        box.fill(f"{T:.3f}")
        box.press("Enter")
        assert readout.inner_text() == fpfn_text(sw.at(T)), T
    # per-scenario rows flagged, from the payload's counts
    scen = by_subset(result, "lr")
    k = int(rng.integers(0, 1001))
    box.fill(f"{k / 1000:.3f}")
    box.press("Enter")
    flagged = scen.on_grid(np.array([k / 1000]))[:, 0]
    table = page.locator(".avp-scenarios").inner_text()
    for name, f, n in zip(scen.names, flagged, scen.rows, strict=True):
        assert f"{name})\t{f:,} / {n:,}" in table, (name, table)
    # keyboard: arrows 0.01, PageUp/PageDown 0.1, Home/End
    page.locator(".avp-t-range").focus()
    for key, T in (
        ("Home", 0.0),
        ("ArrowRight", 0.01),
        ("PageUp", 0.11),
        ("End", 1.0),
        ("PageDown", 0.9),
        ("ArrowLeft", 0.89),
    ):
        page.keyboard.press(key)
        assert readout.inner_text() == fpfn_text(sw.at(T)), key
    # the charts follow: the ROC and PR markers' labels carry the readout's numbers
    r = sw.at(0.89)
    page.wait_for_function(
        "(document.querySelector('.avp-roc-chart svg') || {textContent: ''})"
        f".textContent.includes('FPR {r.fpr:.3f}')"
    )
    page.wait_for_function(
        "(document.querySelector('.avp-pr-chart svg') || {textContent: ''})"
        f".textContent.includes('recall {r.recall:.3f}')"
    )
    assert page_errors == []  # no chart refused a param
    # another model: its own counts
    page.locator(".avp-model-select select").select_option(index=1)
    page.wait_for_function(
        "document.querySelector('.avp-current-model').innerText.includes('Naive Bayes')"
    )
    nb = result.scores["nb"]
    sw_nb = th.sweep(result.y[np.isfinite(nb)], nb[np.isfinite(nb)])
    page.wait_for_function(
        f"document.querySelector('.avp-fpfn').innerText === {json.dumps(fpfn_text(sw_nb.at(0.89)))}"
    )
    page.locator(".avp-max-f1").click()
    best = max(range(1001), key=lambda k: (sw_nb.at(k / 1000).f1, -k))
    assert readout.inner_text() == fpfn_text(sw_nb.at(best / 1000))
    page.close()
    assert refused == []


def test_cli_lesson_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    from avpviz.cli import main

    out = tmp_path / "x.html"
    assert main(["lesson", "--simulated", "--models", "lr,zz", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "avpviz lesson: --models: unknown model 'zz'; choose from "
        + ", ".join(__import__("avpviz.catalog", fromlist=["MODELS"]).MODELS)
    )
    assert main(["lesson", "--simulated", "--threshold", "1.5", "--out", str(out)]) == 2
    assert "threshold must be a number in [0, 1]" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.browser
@pytest.mark.slow
def test_cli_lesson_page_works_offline(tmp_path, browser):
    """``avpviz lesson --simulated``: the file it writes, opened with every request refused."""
    from avpviz import dataset, evaluate
    from avpviz.cli import main

    out = tmp_path / "lesson.html"
    assert (
        main(
            ["lesson", "--simulated", "--models", "lr,nb", "--threshold", "0.3", "--out", str(out)]
        )
        == 0
    )
    result = evaluate.cross_validate(
        dataset.bundled_dataset(), models=["lr", "nb"], feature_set="paper", cv="stratified"
    )
    ok = np.isfinite(result.scores["lr"])
    sw = th.sweep(result.y[ok], result.scores["lr"][ok])
    refused = []
    page = browser.new_page()
    page.set_default_timeout(60_000)
    page.route(
        lambda url: not url.startswith("file://"),
        lambda route: (refused.append(route.request.url), route.abort()),
    )
    page.goto(out.as_uri())
    page.wait_for_selector("body.avp-ready")
    assert page.locator(".avp-fpfn").inner_text() == fpfn_text(sw.at(0.3))
    box = page.locator(".avp-t-input")
    box.fill("0.731")
    box.press("Enter")
    assert page.locator(".avp-fpfn").inner_text() == fpfn_text(sw.at(0.731))
    page.close()
    assert refused == []
