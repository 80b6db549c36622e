"""The app in a real browser: Voila serves app.ipynb, playwright drives Chromium.

One page is loaded for the module (each load starts a kernel) and the steps
run in order; each saves a screenshot under ``test-artifacts/``.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from browser import ARTIFACTS, launch_or_skip, open_app_page, reveal_panels, serve, set_threshold  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TIMEOUT = 120_000  # ms; a cold kernel on a busy 2-core machine


@pytest.fixture(scope="module")
def page():
    ARTIFACTS.mkdir(exist_ok=True)
    with playwright_sync.sync_playwright() as pw:
        browser = launch_or_skip(pw)
        with serve() as url:
            yield open_app_page(browser, url, TIMEOUT)
        browser.close()


def shot(page, name, panel: int | None = None):
    """Save a screenshot: one panel (0-based, in page order) or the viewport."""
    path = str(ARTIFACTS / f"{name}.png")
    if panel is None:
        page.screenshot(path=path)
    else:
        page.locator(".avp-panel").nth(panel).screenshot(path=path)


def text(page, css):
    return page.locator(css).first.inner_text()


def test_1_page_renders_every_panel(page):
    for css in (
        ".avp-dataset",
        ".avp-audit table",
        ".avp-convention",
        ".avp-models",
        ".avp-train",
        ".avp-threshold",
        ".avp-fpfn",
        ".avp-margin",
        ".avp-run",
        ".avp-export",
    ):
        assert page.locator(css).count() >= 1, css
    assert "sim-normal" in text(page, ".avp-dataset")
    # Every chart is drawn: they share one Vega bundle, loaded by a separate widget.
    page.wait_for_function(
        "() => { const c = document.querySelectorAll('.avp-chart').length;"
        " return c >= 8 && document.querySelectorAll('.avp-chart svg.marks').length === c; }"
    )
    shot(page, "1-loaded")


def test_2_convention_badge(page):
    page.locator(".avp-convention button", has_text="textbook").click()
    page.wait_for_function("document.querySelector('.avp-matrices').innerText.includes('textbook')")
    assert "unstable" in text(page, ".avp-matrices")  # the paper row stays, flagged
    assert "stable" in text(page, ".avp-matrices")
    shot(page, "2-model", panel=1)


def test_3_training_fills_the_metrics_table(page):
    page.locator(".avp-models select").select_option(label="Naive Bayes (nb)")
    page.locator(".avp-cv select").select_option(label="runs held out")
    page.locator(".avp-train").click()
    page.wait_for_function(
        "['done', 'looked up'].includes(document.querySelector('.avp-progress-text').innerText)",
        timeout=TIMEOUT,
    )
    table = text(page, ".avp-metrics")
    assert "F1 score" in table and "Naive Bayes" in table
    assert re.search(r"0\.\d{3} ± 0\.\d{3}", table)
    page.wait_for_timeout(2000)  # the F1 bar chart re-renders about a second later
    shot(page, "3-trained", panel=2)
    assert "This run" in text(page, ".avp-run-summary")
    # Threshold, Replay and Export follow the model just trained, without a dropdown touched
    page.wait_for_function(
        "() => { const l = [...document.querySelectorAll('.avp-current-model')];"
        " return l.length === 3 && l.every(e => e.innerText.includes('Naive Bayes')"
        " && e.innerText.includes('runs held out')); }"
    )


def test_4_threshold_readout_matches_the_library(page):
    from avpviz import dataset, evaluate
    from avpviz import threshold as th

    select = page.locator(".avp-model-select select")
    wanted = re.compile(r"Naive\sBayes\s·\spaper\sfeatures,\sruns\sheld\sout")  # \s: nbsp too
    option = select.locator("option", has_text=wanted).first.inner_text()
    assert "Naive Bayes" in option.replace("\xa0", " ")  # ipywidgets writes nbsp
    select.select_option(label=option)
    for T in (0.3, 0.75):
        set_threshold(page, T)
        shown = text(page, ".avp-fpfn")
        result = evaluate.cross_validate(
            dataset.bundled_dataset(), models=["nb"], feature_set="paper", cv="runs", seed=0
        )
        mask = result.fold >= 0
        r = th.sweep(result.y[mask], result.scores["nb"][mask]).at(T)
        assert f"FP = {r.fp:,}" in shown
        assert f"FN = {r.fn:,}" in shown
        assert f"FP rate = {r.fpr:.4f}" in shown
        assert f"FN rate = {r.fnr:.4f}" in shown
    shot(page, "4-threshold", panel=3)


#: One move by the keyboard, and what the page shows right after it in the same task,
#: with the messages sent to the kernel meanwhile (none: the page draws it alone).
_MOVE_IN_ONE_TASK_JS = """
(key) => {
  const sent = [];
  const send = WebSocket.prototype.send;
  WebSocket.prototype.send = function (data) { sent.push(String(data).slice(0, 200)); return send.call(this, data); };
  const range = document.querySelector('.avp-threshold .avp-t-range');
  range.dispatchEvent(new KeyboardEvent('keydown', { key, bubbles: true, cancelable: true }));
  const text = document.querySelector('.avp-fpfn').innerText;
  WebSocket.prototype.send = send;
  return { text, sent: sent.length };
}
"""


def test_4b_slider_in_the_page_is_the_library_at_20_random_positions(page):
    from avpviz import dataset, evaluate
    from avpviz import threshold as th
    from avpviz.ui.tables import fpfn_text

    result = evaluate.cross_validate(
        dataset.bundled_dataset(), models=["nb"], feature_set="paper", cv="runs", seed=0
    )
    mask = result.fold >= 0
    sw = th.sweep(result.y[mask], result.scores["nb"][mask])
    rng = np.random.default_rng(22)
    for k in rng.integers(0, 1001, 20):
        set_threshold(page, int(k) / 1000)
        assert text(page, ".avp-fpfn") == fpfn_text(sw.at(int(k) / 1000)), k
    # the keyboard's steps, drawn in the task of the key press, with no kernel message
    set_threshold(page, 0.5)
    for key, T in (
        ("ArrowRight", 0.51),
        ("PageUp", 0.61),
        ("PageDown", 0.51),
        ("ArrowLeft", 0.5),
        ("End", 1.0),
        ("Home", 0.0),
    ):
        page.wait_for_timeout(300)  # past the 250 ms throttle: the kernel is due to hear T
        moved = page.evaluate(_MOVE_IN_ONE_TASK_JS, key)
        assert moved == {"text": fpfn_text(sw.at(T)), "sent": 0}, key
    # the kernel hears the settled T (the share link follows it)
    set_threshold(page, 0.37)
    page.wait_for_function("window.location.search.includes('T=0.37&')")  # exact, not rounded


def test_4c_scenarios_follow_the_slider_and_the_verdict_is_shown(page):
    page.wait_for_selector(".avp-scenarios table", timeout=TIMEOUT)
    seen = []
    for T in (0.1, 0.9):
        set_threshold(page, T)
        shown = page.locator(".avp-scenarios").first.inner_text()
        assert shown.index("laser on a moving car") < shown.index("normal driving")
        seen.append(shown)
    assert seen[0] != seen[1]
    verdict = page.locator(".avp-verdict").first.inner_text()
    assert "Verdict." in verdict
    page.locator(".avp-panel").nth(3).screenshot(path=str(ARTIFACTS / "21-scenarios.png"))


def test_5_malformed_upload_shows_error_and_keeps_data(page, tmp_path):
    before = text(page, ".avp-dataset")
    bad = tmp_path / "broken.csv"
    bad.write_text("Timestamp (s),ArmDisarm\n1,2,3\n")
    page.locator(".avp-upload input[type=file]").set_input_files(str(bad))
    page.wait_for_selector(".avp-error .avp-error-text")
    message = text(page, ".avp-error .avp-error-text")
    # the file's bytes reached the kernel: the message is about its content
    assert message == "broken.csv: line 2 has 3 fields, the header has 2"
    assert "Traceback" not in page.content()
    assert text(page, ".avp-dataset") == before
    shot(page, "5-bad-upload", panel=0)


def test_6_good_upload_is_added_to_the_data_in_use(page, tmp_path):
    from conftest import synthetic_log, to_real_csv

    good = tmp_path / "my-attack.csv"
    to_real_csv(synthetic_log(900, seed=3, label=1), good)
    page.locator(".avp-upload input[type=file]").set_input_files(str(good))
    page.wait_for_function(
        "document.querySelector('.avp-dataset').innerText.includes('my-attack.csv')"
    )
    assert "my-attack.csv (attack, 900 rows)" in text(page, ".avp-dataset")
    assert page.locator(".avp-error .avp-error-text").count() == 0
    shot(page, "6-good-upload", panel=0)
    # the trained model belongs to the bundled data: kept aside, back with that data
    assert "kept aside" in text(page, ".avp-results-note")
    page.locator(".avp-bundled").click()
    page.wait_for_function(
        "document.querySelector('.avp-results-note').innerText.includes('came back')"
    )
    page.wait_for_function(
        "document.querySelector('.avp-current-model').innerText.includes('Naive Bayes')"
    )


def _panel(page, css):
    """The panel (.avp-panel) that holds ``css``."""
    return page.locator(".avp-panel", has=page.locator(css)).first


def test_7_confusion_matrix_equals_the_readout(page):
    set_threshold(page, 0.42)
    shown = text(page, ".avp-fpfn")
    counts = {k: int(v.replace(",", "")) for k, v in re.findall(r"(TP|FN|FP|TN) = ([\d,]+)", shown)}
    cells = page.locator(".avp-confusion td b").all_inner_texts()
    assert [int(c.replace(",", "")) for c in cells] == [counts[k] for k in ("TP", "FN", "FP", "TN")]
    # the ROC and PR markers' labels carry the readout's numbers
    fpr = float(re.search(r"FP rate = ([\d.]+)", shown).group(1))
    recall = float(re.search(r"recall = ([\d.]+)", shown).group(1))
    page.wait_for_function(
        f"(document.querySelector('.avp-roc-chart svg') || {{textContent: ''}})"
        f".textContent.includes('FPR {fpr:.3f}')"
    )
    page.wait_for_function(
        f"(document.querySelector('.avp-pr-chart svg') || {{textContent: ''}})"
        f".textContent.includes('recall {recall:.3f}')"
    )
    set_threshold(page, 1.0)
    assert "flags nothing" in text(page, ".avp-fpfn-note")
    page.wait_for_function(
        "(document.querySelector('.avp-pr-chart svg') || {textContent: ''}).textContent.includes('recall 0.000')"
    )
    set_threshold(page, 0.42)
    # a second model: both curves, each with its operating point
    compare = page.locator(".avp-compare select")
    wanted = re.compile(r"Random\sForest\s·\spaper\sfeatures,\sruns\sheld\sout")
    compare.select_option(label=compare.locator("option", has_text=wanted).first.inner_text())
    page.wait_for_function(
        "() => { const s = document.querySelector('.avp-roc-chart svg');"
        " return s && s.textContent.includes('Random Forest')"
        " && s.querySelectorAll('path.mark-symbol, g.mark-symbol path').length >= 2; }"
    )
    shot(page, "7-confusion-compare", panel=3)
    compare.select_option(label="(none)")


def test_8_error_next_to_k_clears_when_fixed(page):
    replay = _panel(page, ".avp-kofn")
    n = replay.locator(".avp-kofn input").nth(1)
    k = replay.locator(".avp-kofn input").nth(0)
    n.fill("20")
    n.press("Enter")
    k.fill("30")
    k.press("Enter")
    replay.locator(".avp-error-text", has_text="k must not exceed n").wait_for()
    assert "internal error" not in replay.inner_text().lower()
    shot(page, "8-k-above-n", panel=4)
    n.fill("40")
    n.press("Enter")
    page.wait_for_function(
        "() => ![...document.querySelectorAll('.avp-error-text')]"
        ".some(e => e.innerText.includes('k must not exceed n'))"
    )
    k.fill("1")
    k.press("Enter")
    n.fill("1")
    n.press("Enter")


def test_9_layout_at_800_px_one_column_legends_inside(page):
    page.set_viewport_size({"width": 800, "height": 2400})
    page.wait_for_timeout(1500)
    page.locator(".avp-threshold").scroll_into_view_if_needed()
    boxes = page.evaluate(
        """() => [...document.querySelectorAll('.avp-chart')].map(c => {
          const r = c.getBoundingClientRect(), s = c.querySelector('svg.marks');
          const q = s ? s.getBoundingClientRect() : r;
          return {left: r.left, right: r.right, svgRight: q.right, svgLeft: q.left,
                  width: document.documentElement.clientWidth, css: c.className};
        })"""
    )
    assert boxes
    for b in boxes:
        assert b["svgRight"] <= b["width"] + 1, b  # no chart wider than the page
        assert b["svgRight"] <= b["right"] + 1 and b["svgLeft"] >= b["left"] - 1, b  # legend inside
    grid = page.evaluate(
        "getComputedStyle(document.querySelector('.avp-chart-grid')).gridTemplateColumns"
    )
    assert len(grid.split()) == 1, grid  # one column when narrow
    # the tables of sentences wrap inside the panel (number tables may scroll, these must not)
    prose = page.evaluate(
        """() => [...document.querySelectorAll('.avp-prose')].map(t =>
          [t.getBoundingClientRect().right, t.closest('.avp-panel').getBoundingClientRect().right])"""
    )
    assert prose and all(right <= panel + 1 for right, panel in prose), prose
    shot(page, "9-layout-800", panel=3)
    page.set_viewport_size({"width": 1920, "height": 2400})
    page.wait_for_timeout(1000)
    wide = page.evaluate(
        """() => [...document.querySelectorAll('.avp-chart svg.marks')].map(s =>
          s.getBoundingClientRect().right <= document.documentElement.clientWidth + 1)"""
    )
    assert wide and all(wide)
    page.set_viewport_size({"width": 1280, "height": 2400})


def test_10_copied_link_opens_the_same_state_panels_drawn_when_scrolled_near(page):
    set_threshold(page, 0.3)
    page.locator("button.avp-share").click()
    page.wait_for_function("document.querySelector('.avp-share-url').value.includes('T=0.3&')")
    link = page.locator(".avp-share-url").input_value()
    assert "model=nb" in link and "cv=runs" in link and "features=paper" in link
    # the address bar follows the state once the slider rests: a reload restores it
    page.wait_for_function("window.location.search.includes('T=0.3&')")
    # A window of 800 px: the panels below it are drawn when scrolled near (test_12 checks
    # the replay panel's gate on this page, the button fallback on one of its own).
    other = page.context.browser.new_page(viewport={"width": 1280, "height": 800})
    other.set_default_timeout(TIMEOUT)
    other.goto(link, timeout=TIMEOUT)
    other.wait_for_selector(".avp-export", timeout=TIMEOUT)
    _replay_is_drawn_when_scrolled_near(other)
    other.set_viewport_size({"width": 1280, "height": 2400})
    reveal_panels(other, timeout=TIMEOUT)
    other.wait_for_function(
        "document.querySelector('.avp-fpfn').innerText.includes('T = 0.300')", timeout=TIMEOUT
    )
    # the charts too (each takes its params from its spec when drawn)
    for css in (".avp-hist-chart svg", ".avp-roc-chart svg", ".avp-pr-chart svg"):
        other.wait_for_function(
            f"(document.querySelector('{css}') || {{textContent: ''}}).textContent"
            ".includes('T = 0.300')",
            timeout=TIMEOUT,
        )
    line = other.locator(".avp-current-model").first.inner_text()
    assert "Naive Bayes" in line and "runs held out" in line
    assert text(other, ".avp-fpfn") == text(page, ".avp-fpfn")
    other.locator(".avp-panel").nth(3).screenshot(path=str(ARTIFACTS / "10-from-link.png"))
    # a bad link: a plain message, the defaults, the page works
    other.goto(link.split("?")[0] + "?model=zz&T=7", timeout=TIMEOUT)
    other.wait_for_selector(".avp-url-message .avp-warn", timeout=TIMEOUT)
    message = other.locator(".avp-url-message").inner_text()
    assert "model='zz' is not a model key" in message and "T='7' is not a number" in message
    assert "Defaults are shown instead" in message and "Traceback" not in other.content()
    other.locator(".avp-sharebar").screenshot(path=str(ARTIFACTS / "10-bad-link.png"))
    other.close()


def test_11_downloads_are_links_fetched_on_click(page, tmp_path):
    import gzip

    export = _panel(page, ".avp-export")
    export.locator(".avp-export").click()
    link = export.locator("a.avp-download", has_text=".csv.gz").first
    link.wait_for()
    name = link.inner_text()
    assert name == "avpviz-scores-nb-paper-runs.csv.gz"
    style = link.evaluate("a => getComputedStyle(a).textDecorationLine")
    assert "underline" in style  # looks like a link
    assert "KiB" in export.inner_text() or "MiB" in export.inner_text()
    with page.expect_download() as info:
        link.click()
    path = tmp_path / name
    info.value.save_as(path)
    head = gzip.decompress(path.read_bytes()).decode().splitlines()[0]
    assert "score_nb" in head and "score_rf" not in head  # the chosen model only
    export.locator(".avp-report").click()
    report = export.locator(".avp-report-link a.avp-download")
    report.wait_for()
    with page.expect_download() as info:
        report.click()
    html_path = tmp_path / "report.html"
    info.value.save_as(html_path)
    page_text = html_path.read_text()
    assert "Naive Bayes" in page_text and "<svg" in page_text
    shot(page, "11-export", panel=5)


def _replay_is_drawn_when_scrolled_near(small) -> None:
    """On a page 800 px high, just opened: the replay panel waits until scrolled near."""
    replay = _panel(small, ".avp-run")
    gate = replay.locator(".avp-lazy")
    gate.wait_for(state="attached")
    small.wait_for_timeout(1500)  # time enough for a draw the page did not ask for
    # far below the first screen: the controls are there, the chart is not drawn yet
    assert replay.locator(".avp-run").count() == 1
    assert replay.locator(".avp-chart").count() == 0
    assert "Drawing this panel" in gate.inner_text()
    gate.scroll_into_view_if_needed()  # the reader gets there: drawn without a click
    replay.locator(".avp-chart svg.marks").wait_for()
    gate.wait_for(state="hidden")
    assert gate.get_attribute("data-asked") == "near"  # the observer asked, not a click
    assert gate.get_attribute("data-root") == "rendered_cells"  # Voila's scrolling container
    assert replay.locator(".avp-events").inner_text().strip()


def test_12_without_an_intersection_observer_a_panel_offers_a_button(page):
    # Drawn when scrolled near: checked on test_10's page (opened 800 px high), which
    # also draws the rest; here a browser whose observer never fires gets a button.
    browser, url = page.context.browser, page.url.split("?")[0]
    stuck = browser.new_page(viewport={"width": 1280, "height": 800})
    stuck.set_default_timeout(TIMEOUT)
    stuck.add_init_script(
        "window.IntersectionObserver = class { observe() {} unobserve() {} disconnect() {} };"
    )
    stuck.goto(url, timeout=TIMEOUT)
    stuck.wait_for_selector(".avp-export", timeout=TIMEOUT)
    threshold = _panel(stuck, ".avp-threshold")
    button = threshold.locator(".avp-lazy-show")
    button.wait_for(state="visible")
    assert "Drawing this panel" in threshold.locator(".avp-lazy").inner_text()
    threshold.locator(".avp-lazy").screenshot(path=str(ARTIFACTS / "12-placeholder.png"))
    assert threshold.locator(".avp-chart").count() == 0
    button.click()
    threshold.locator(".avp-hist-chart svg.marks").wait_for()
    assert threshold.locator(".avp-lazy").get_attribute("data-asked") == "button"
    stuck.wait_for_function("document.querySelector('.avp-fpfn').innerText.includes('T = ')")
    stuck.wait_for_function(  # histogram, rates, ROC, PR
        "document.querySelectorAll('.avp-chart-grid .avp-chart svg.marks').length === 4"
    )
    # tall enough for the whole panel (Voila scrolls an inner container)
    stuck.set_viewport_size({"width": 1280, "height": 2400})
    stuck.wait_for_timeout(500)  # the page settles before the screenshot
    assert "Traceback" not in stuck.content()
    threshold.screenshot(path=str(ARTIFACTS / "12-drawn-by-button.png"))
    stuck.close()


def test_13_the_page_answers_while_it_trains_and_stop_keeps_what_finished(page):
    # Logistic Regression, then the SVC (the slowest: menu order), trained again
    select = page.locator(".avp-models select")
    labels = [select.locator("option", has_text=f"({k})").first.inner_text() for k in ("lr", "svc")]
    select.select_option(label=labels)
    page.locator(".avp-cv select").select_option(label="runs held out")
    page.locator(".avp-recompute").click()
    page.wait_for_function(
        "document.querySelector('.avp-progress-text').innerText.includes('fold')"
        " && !document.querySelector('.avp-progress-text').innerText.includes('Logistic')",
        timeout=TIMEOUT,
    )
    assert page.locator(".avp-stop").is_enabled() and page.locator(".avp-train").is_disabled()
    # the page's own controls answer while its training runs (no queue behind it)
    select_model = page.locator(".avp-model-select select")
    option = select_model.locator("option", has_text="Naive").first.inner_text()
    select_model.select_option(label=option)
    set_threshold(page, 0.6)
    assert "fold" in text(page, ".avp-progress-text")  # still training
    page.locator(".avp-stop").click()
    page.wait_for_function(
        "[...document.querySelectorAll('.avp-error-text')]"
        ".some(e => e.innerText.includes('Stop pressed'))",
        timeout=TIMEOUT,  # the worker is ended mid-fit; 10 s was missed once under -n 2
    )
    shown = [e.inner_text() for e in page.locator(".avp-error-text").all()]
    message = next(s for s in shown if "Stop pressed" in s)
    chosen = select.evaluate("s => [...s.selectedOptions].map(o => o.text)")
    assert "Kept: Logistic Regression; not trained: Support Vector" in message, chosen
    assert page.locator(".avp-train").is_enabled() and page.locator(".avp-stop").is_disabled()
    assert "not trained (stopped)" in text(page, ".avp-run-summary")


def test_14_sensed_log_upload_fit_and_table(page, tmp_path):
    """The Behaviour panel's sensed-log section: a simulated sensed log (two files on
    separate clocks, gyroscope in deg/s, known truth: Cf 40 / Cr 60 N/rad, 0.12 s delay)
    is fitted, the held-out table, the unit finding and the chart appear; then a broken
    file shows one line and leaves the table as it was."""
    import dataclasses

    from avpviz import sensed, vehicle

    truth = dataclasses.replace(vehicle.QCAR_PHYSICAL, Cf=40.0, Cr=60.0)
    paths = []
    for name, frame in sensed.simulate_sensed(truth, duration=60, seed=5, yaw_unit="deg/s").items():
        frame.to_csv(tmp_path / name, index=False)
        paths.append(str(tmp_path / name))
    page.wait_for_selector(".avp-sensed .avp-sensed-upload input[type=file]")
    page.locator(".avp-sensed-upload input[type=file]").set_input_files(paths)
    page.wait_for_function(
        "document.querySelector('.avp-sensed-map textarea').value.includes('yaw_rate=gz')"
    )
    page.locator(".avp-sensed-fit button, button.avp-sensed-fit").first.click()
    page.wait_for_selector(".avp-sensed-table")
    table = page.locator(".avp-sensed-table").inner_text()
    for model in ("textbook (fitted)", "paper (eq. 15)", "kinematic", "previous"):
        assert model in table
    summary = page.locator(".avp-sensed-summary").inner_text()
    assert "yaw rate looks like deg/s" in summary
    delay = float(re.search(r"delay ([0-9.]+) \+/-", summary).group(1))
    assert abs(delay - 0.12) < 0.02
    page.wait_for_selector(".avp-sensed-chart svg.marks")
    page.locator(".avp-sensed").screenshot(path=str(ARTIFACTS / "sensed-fit.png"))
    # a broken file: one line, the table stays
    bad = tmp_path / "broken.csv"
    bad.write_text("")
    page.locator(".avp-sensed-upload input[type=file]").set_input_files(str(bad))
    page.wait_for_selector(".avp-sensed .avp-error-text")
    assert page.locator(".avp-sensed .avp-error-text").inner_text() == "broken.csv: file is empty"
    assert page.locator(".avp-sensed-table").inner_text() == table
    assert "Traceback" not in page.content()
