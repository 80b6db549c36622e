"""docs/lesson.md in a real browser: its links open the page in the state they name, and
every Try of the lesson works on one page, in order.

One Voila server for the module (each page load starts a kernel). Every link's state is
checked kernel side in tests/test_lesson_links.py; here two links that between them use
every path the page adds are opened and checked: the panels listed show and the others are
hidden (with their headings), the model, T, k of n, compared model and cost they name are
the page's. Screenshots go to ``test-artifacts/``.
"""

from __future__ import annotations

import re
import urllib.parse

import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from browser import ARTIFACTS, launch_or_skip, open_app_page, serve  # noqa: E402
from test_lesson_links import NAMES, SCHEMES, lesson_links  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TIMEOUT = 180_000  # ms; a cold kernel on a busy 2-core machine
PANELS = ("data", "model", "train", "threshold", "replay", "export")

# Every lesson link's state is checked kernel side (tests/test_lesson_links.py); these two
# between them take every path the page adds: panels and their headings hidden, the
# current-model line, T in the readout, the replay's k of n, the compared model on the ROC
# chart, the cost box.
BROWSER_LINKS = [
    q for q in lesson_links() if ("kofn=" in q and "T=" in q) or ("compare=" in q and "cost=" in q)
]


def test_the_browser_links_cover_every_page_path():
    keys = {k for q in BROWSER_LINKS for k in urllib.parse.parse_qs(q[1:])}
    assert len(BROWSER_LINKS) == 2 and {"panels", "model", "T", "kofn", "compare", "cost"} <= keys


@pytest.fixture(scope="module")
def browser_url():
    ARTIFACTS.mkdir(exist_ok=True)
    with playwright_sync.sync_playwright() as pw:
        browser = launch_or_skip(pw)
        with serve() as url:
            yield browser, url
        browser.close()


def _visible(page, css: str) -> bool:
    return page.evaluate(
        f"() => {{ const e = document.querySelector('{css}');"
        " return !!e && e.getClientRects().length > 0; }"
    )


@pytest.mark.parametrize("query", BROWSER_LINKS)
def test_a_lesson_link_opens_the_state_it_names(browser_url, query):
    browser, url = browser_url
    want = {k: v[-1] for k, v in urllib.parse.parse_qs(query[1:]).items()}
    listed = want.get("panels", ",".join(PANELS)).split(",")
    page = browser.new_page(viewport={"width": 1280, "height": 2400})
    page.set_default_timeout(TIMEOUT)
    try:
        page.goto(url + query, timeout=TIMEOUT)
        page.wait_for_selector(".avp-export", state="attached", timeout=TIMEOUT)
        # the link is read by the notebook's last cell: wait until the page follows it
        hidden = [p for p in PANELS if p not in listed]
        page.wait_for_function(
            "(hidden) => hidden.every((n) => { const e = document.querySelector('.avp-page-' + n);"
            " return e && e.getClientRects().length === 0; })",
            arg=hidden,
            timeout=TIMEOUT,
        )
        for name in listed:
            assert _visible(page, f".avp-page-{name}"), name
        # a hidden panel's heading goes with it (hidden by the page once the link is read)
        page.wait_for_function(
            "(n) => [...document.querySelectorAll('h2')].filter("
            "(h) => h.getClientRects().length > 0).length === n",
            arg=len(listed),
            timeout=30_000,
        )
        assert "Traceback" not in page.content()
        assert page.locator(".avp-url-message .avp-warn").count() == 0  # nothing refused
        if "model" in want and "threshold" in listed:
            name, scheme = NAMES[want["model"]], SCHEMES[want.get("cv", "stratified")]
            page.wait_for_function(
                "([n, s]) => { const e = document.querySelector('.avp-page-threshold .avp-current-model');"
                " return e && e.innerText.includes(n) && e.innerText.includes(s); }",
                arg=[name, scheme],
                timeout=TIMEOUT,
            )
        if "T" in want and "threshold" in listed:
            page.wait_for_function(
                "(t) => (document.querySelector('.avp-fpfn') || {innerText: ''}).innerText"
                ".includes('T = ' + t)",
                arg=f"{float(want['T']):.3f}",
                timeout=TIMEOUT,
            )
        if "kofn" in want and "replay" in listed:
            k, n = want["kofn"].split(",")
            values = page.locator(".avp-kofn input").evaluate_all("(es) => es.map((e) => e.value)")
            assert values[:2] == [k, n]
        if "compare" in want and "threshold" in listed:
            page.wait_for_function(
                "() => { const s = document.querySelector('.avp-roc-chart svg');"
                " return s && s.textContent.includes('stratified')"
                " && s.textContent.includes('runs held out'); }",
                timeout=TIMEOUT,
            )
        if "cost" in want and "threshold" in listed:
            assert page.locator(".avp-cost input").input_value() == want["cost"]
        slug = re.sub(r"[^a-z0-9]+", "-", query.lower()).strip("-")[:60]
        page.screenshot(path=str(ARTIFACTS / f"lesson-{slug}.png"))
    finally:
        page.close()


# --------------------------------------------------------------------------- every Try, in a browser


@pytest.fixture(scope="module")
def full_page(browser_url):
    """The whole page, opened once; the Tries run on it in order (as a class would)."""
    browser, url = browser_url
    page = open_app_page(browser, url, TIMEOUT)
    yield page
    page.close()


def _text(page, css: str) -> str:
    return page.locator(css).first.inner_text()


def _wait_text(page, css: str, needle: str) -> None:
    page.wait_for_function(
        "([c, n]) => (document.querySelector(c) || {innerText: ''}).innerText.includes(n)",
        arg=[css, needle],
        timeout=TIMEOUT,
    )


def _wait_change(page, css: str, before: str) -> str:
    page.wait_for_function(
        "([c, b]) => { const e = document.querySelector(c); return e && e.innerText !== b; }",
        arg=[css, before],
        timeout=TIMEOUT,
    )
    return _text(page, css)


def _counts(text: str) -> dict:
    return {k: int(v.replace(",", "")) for k, v in re.findall(r"\b(FP|FN) = ([\d,]+)", text)}


def _f1(table: str, model: str) -> float:
    # the metrics table: a header row of models, then "F1 score  0.987 ± 0.001 ..."
    lines = table.splitlines()
    header = next(ln for ln in lines if model in ln).split("\t")
    row = next(ln for ln in lines if ln.startswith("F1")).split("\t")
    return float(row[header.index(model)].split("±")[0])


def _train(page, models: list[str], cv: str, features: str = "paper") -> str:
    page.locator(".avp-models select").select_option(label=models)
    page.locator(".avp-features select").select_option(label=features)
    page.locator(".avp-cv select").select_option(label=cv)
    first = page.locator(".avp-models select").evaluate("(s) => s.selectedOptions[0].text")
    armed = page.locator(".avp-page-train input[type=checkbox]").first.is_checked()
    before = _text(page, ".avp-run-summary")
    table = _text(page, ".avp-metrics")
    page.locator(".avp-train").click()
    summary = _wait_change(page, ".avp-run-summary", before)
    _wait_change(page, ".avp-metrics", table)  # the table of this run, not the last one
    # and the run is the page's model: its first model, set-up and ArmDisarm choice are
    # in every panel's line (the result menus have followed the run before that)
    want = [first.replace("\xa0", " ").rsplit(" (", 1)[0], features, cv, armed]
    try:
        page.wait_for_function(
            "([name, features, cv, armed]) => {"
            " const e = document.querySelector('.avp-page-threshold .avp-current-model');"
            " const t = e ? e.innerText : '';"
            " return t.includes(name) && t.includes(features + ' features') && t.includes(cv)"
            " && t.includes('without ArmDisarm') !== armed; }",
            arg=want,
            timeout=TIMEOUT,
        )
    except Exception as exc:
        line = _text(page, ".avp-page-threshold .avp-current-model")
        raise AssertionError(f"the page's model line is {line!r}, not the run {want}") from exc
    return summary


def _set_t(page, value: float) -> str:
    box = page.locator(".avp-threshold .avp-t-input")  # the slider's number box
    box.click()
    box.fill(f"{value}")
    box.press("Enter")
    _wait_text(page, ".avp-fpfn", f"T = {value:.3f}")
    return _text(page, ".avp-fpfn")


def test_try_walk_opening_is_the_papers_setup(full_page):
    page = full_page
    assert "This is the paper's setup: Random Forest on the paper features" in _text(
        page, ".avp-setup"
    )
    line = page.locator(".avp-page-threshold .avp-current-model").inner_text()
    assert "Random Forest" in line and "stratified 5-fold" in line
    page.screenshot(path=str(ARTIFACTS / "try-0-opening.png"))


def test_try_walk_1_to_5_data_and_model(full_page):
    page = full_page
    audit = _text(page, ".avp-audit")
    assert "computed" in audit and "cannot tell (never moves)" in audit  # Try 1
    page.locator(".avp-convention button", has_text="textbook").click()  # Try 2
    _wait_text(page, ".avp-matrices", "stable")
    assert "unstable" in _text(page, ".avp-matrices")
    page.locator(".avp-preset select").select_option(label="physical (Cf = Cr = 65 N/rad)")  # Try 3
    _wait_text(page, ".avp-free-text", "leaves the chart")
    assert "stands still there" in _text(page, ".avp-paper-range")  # Try 4
    page.locator(".avp-method select").select_option(index=2)  # Try 5
    _wait_text(page, ".avp-residual", "literal eq. 16")
    page.locator(".avp-panel").nth(1).screenshot(path=str(ARTIFACTS / "try-1-5-model.png"))


def test_try_walk_6_to_9_training(full_page):
    page = full_page
    rf, nb = "Random Forest (rf)", "Naive Bayes (nb)"
    summary = _train(page, [rf, nb], "stratified 5-fold (paper)")  # Try 6
    assert "looked up" in summary
    strat = {m: _f1(_text(page, ".avp-metrics"), m) for m in ("Random Forest", "Naive Bayes")}
    _train(page, [rf, nb], "runs held out")
    runs = {m: _f1(_text(page, ".avp-metrics"), m) for m in ("Random Forest", "Naive Bayes")}
    assert strat["Random Forest"] - runs["Random Forest"] > 0.15
    assert abs(strat["Naive Bayes"] - runs["Naive Bayes"]) < 0.03
    _train(page, ["Logistic Regression (lr)"], "time blocks per class")  # Try 7
    assert "none of" in _text(page, ".avp-metrics")
    _train(page, [rf], "runs held out", features="physics")  # Try 8
    assert _f1(_text(page, ".avp-metrics"), "Random Forest") > runs["Random Forest"] + 0.1
    page.locator(".avp-page-train input[type=checkbox]").first.uncheck()  # Try 9
    summary = _train(page, [nb], "runs held out")
    # trained now, or looked up when the server's cache has it from an earlier lesson
    assert "no ArmDisarm" in summary and ("trained now" in summary or "looked up" in summary)
    _wait_text(page, ".avp-page-threshold .avp-current-model", "without ArmDisarm")
    without = _counts(_set_t(page, 0.5))
    page.locator(".avp-page-train input[type=checkbox]").first.check()
    _train(page, [nb], "runs held out")
    _wait_text(page, ".avp-page-threshold .avp-current-model", "runs held out")
    page.wait_for_function(
        "() => !document.querySelector('.avp-page-threshold .avp-current-model')"
        ".innerText.includes('without ArmDisarm')"
    )
    with_armed = _counts(_text(page, ".avp-fpfn"))
    assert without["FP"] > 5 * with_armed["FP"] and without["FN"] < with_armed["FN"] / 2
    page.locator(".avp-panel").nth(2).screenshot(path=str(ARTIFACTS / "try-6-9-train.png"))


def test_try_walk_10_to_14_threshold(full_page):
    page = full_page
    page.locator(".avp-setup-paper").click()  # back to the paper's setup: one click
    _wait_text(page, ".avp-setup", "This is the paper's setup")
    _wait_text(page, ".avp-page-threshold .avp-current-model", "Random Forest")
    page.wait_for_timeout(2000)  # the slider's table of the new model reaches the page
    low, high = _counts(_set_t(page, 0.2)), _counts(_set_t(page, 0.8))  # Try 10
    assert high["FP"] < low["FP"] and high["FN"] > low["FN"]
    cost = page.locator(".avp-cost input")  # Try 11
    cost.fill("1")
    cost.press("Enter")
    page.locator(".avp-min-cost").click()
    _wait_text(page, ".avp-choice", "costing 1 and")
    t1 = float(re.search(r"T = (\d+\.\d+)", _text(page, ".avp-choice"))[1])
    cost.fill("10")
    cost.press("Enter")
    page.locator(".avp-min-cost").click()
    _wait_text(page, ".avp-choice", "costing 10 and")
    t10 = float(re.search(r"T = (\d+\.\d+)", _text(page, ".avp-choice"))[1])
    assert t10 > t1 + 0.05
    cost.fill("-1")
    cost.press("Enter")
    page.locator(".avp-min-cost").click()
    page.wait_for_function(
        "() => [...document.querySelectorAll('.avp-page-threshold .avp-error')].some("
        "(e) => e.innerText.includes('must be a number of 0 or more'))",
        timeout=30_000,
    )
    far = page.locator(".avp-target-far input")  # Try 12
    far.fill("0.01")
    far.press("Enter")
    page.locator(".avp-for-far").click()
    _wait_text(page, ".avp-choice", "FP rate ≤ 0.01")
    page.wait_for_timeout(500)
    fpr = float(re.search(r"FP rate = ([\d.]+)", _text(page, ".avp-fpfn"))[1])
    assert fpr <= 0.01
    before = _text(page, ".avp-margin-table")  # Try 13
    handle = page.locator(".avp-margin .noUi-handle").last
    for _ in range(5):
        handle.press("ArrowRight")
    _wait_change(page, ".avp-margin-table", before)
    _wait_text(page, ".avp-margin-table", "0.4 - 0.55")  # five steps of 0.01, the first row
    page.locator(".avp-setup-runs").click()  # Try 14
    _wait_text(page, ".avp-setup", "runs held out")
    page.locator(".avp-compare select").select_option(
        label=page.locator(
            ".avp-compare option",
            has_text=re.compile(r"Random\sForest\s·\spaper\sfeatures,\sstratified"),
        ).first.inner_text()
    )
    page.wait_for_function(
        "() => { const s = document.querySelector('.avp-roc-chart svg');"
        " return s && s.textContent.includes('stratified') && s.textContent.includes('runs held out'); }",
        timeout=TIMEOUT,
    )
    page.locator(".avp-panel").nth(3).screenshot(path=str(ARTIFACTS / "try-10-14-threshold.png"))


def test_try_walk_15_replay(full_page):
    page = full_page

    def pooled() -> float:
        m = re.search(
            r"normal runs pooled: \d+ alarm onsets in [\d.]+ min \(([\d.]+) per",
            _text(page, ".avp-events"),
        )
        return float(m[1])

    _set_t(page, 0.5)
    page.wait_for_timeout(1000)  # the replay follows T once the slider rests
    before = pooled()
    n = page.locator(".avp-kofn input").nth(1)
    k = page.locator(".avp-kofn input").nth(0)
    n.fill("10")
    n.press("Enter")
    k.fill("5")
    k.press("Enter")
    page.wait_for_function(
        "(b) => { const m = (document.querySelector('.avp-events') || {innerText: ''}).innerText"
        ".match(/pooled: \\d+ alarm onsets in [\\d.]+ min \\(([\\d.]+) per/);"
        " return m && parseFloat(m[1]) < b / 3; }",
        arg=before,
        timeout=TIMEOUT,
    )
    # the address bar (the share link) follows: a reload keeps k of n
    page.wait_for_function("() => window.location.search.includes('kofn=5,10')", timeout=10_000)
    page.locator(".avp-panel").nth(4).screenshot(path=str(ARTIFACTS / "try-15-replay.png"))
