"""Browser benchmarks of the app (issue: the app): slider latency, page load, kernel memory.

Run: ``python benchmarks/bench_app.py [--moves 50] [--json OUT]``. Needs Chromium
(see tests/browser.py). Prints a table and, with --json, writes the figures.

- threshold moved -> ``avp-fpfn`` text, the ``avp-confusion`` matrix and the
  four threshold charts (histogram and rates rules, ROC and PR operating points)
  updated: in-page timestamps (``performance.now()`` at the key press, and when
  MutationObservers have seen all six change), over N arrow-key moves of the
  slider; beside it (``--quick``) the in-page time of the update alone, from the
  one ParamBus message to all six updated (no kernel, no network in it);
- page requested -> all panels rendered (every panel's last widget present and
  every chart's SVG drawn), against a one-cell notebook served the same way in
  the same run. ``avpviz app`` keeps one preheated kernel (Voila's pool), so it
  is measured three ways: with the pool refilled (the page opened
  ``--gap`` seconds after the previous load), back to back (the pool still
  refilling), and cold (``--no-preheat``: what Binder's Voila extension does);
- kernel resident memory after training all seven paper models on the
  bundled data (read from /proc of the kernel process), and of the idle
  preheated kernel beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from browser import (
    CHROMIUM_FLAGS,
    FIRST_SCREEN_JS,
    chromium_path,
    launch,
    reveal_panels,
    serve,
    server_pid,
)

WATCH_JS = """
(names) => {
  window.__lat = [];
  const all = {
    text: document.querySelector('.avp-fpfn'),
    matrix: document.querySelector('.avp-confusion-box'),
    hist: document.querySelector('.avp-hist-chart svg') || document.querySelector('.vega-embed svg'),
    rates: document.querySelector('.avp-rates-chart svg'),
    roc: document.querySelector('.avp-roc-chart svg'),
    pr: document.querySelector('.avp-pr-chart svg'),
  };
  const watched = Object.fromEntries(names.map(k => [k, all[k]]));
  // a second call replaces the first one's observers and key listener
  (window.__obs || []).forEach(o => o.disconnect());
  if (window.__onkey) document.removeEventListener('keydown', window.__onkey, true);
  window.__obs = [];
  window.__pending = null;
  const done = () => {
    const p = window.__pending;
    if (p && Object.keys(watched).every(k => p[k])) {
      window.__lat.push(performance.now() - p.t0); window.__pending = null;
    }
  };
  for (const [name, el] of Object.entries(watched)) {
    if (!el) { console.warn('bench: nothing to watch for', name); continue; }
    const obs = new MutationObserver(() => {
      if (window.__pending) { window.__pending[name] = true; done(); }
    });
    obs.observe(el, {subtree: true, attributes: true, childList: true, characterData: true});
    window.__obs.push(obs);
  }
  window.__onkey = () => {
    window.__pending = Object.fromEntries(Object.keys(watched).map(k => [k, !watched[k]]));
    window.__pending.t0 = performance.now();
  };
  document.addEventListener('keydown', window.__onkey, true);
}
"""


#: Where the slider is measured (the share link's query keys, see README).
SLIDER_QUERY = "?model=lr&cv=stratified&features=paper&T=0.4"


def percentile(values, q):
    values = sorted(values)
    k = (len(values) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(values) - 1)
    return values[lo] + (values[hi] - values[lo]) * (k - lo)


def page_load(browser, url, app: bool, first_screen: bool = False) -> float:
    """Seconds from the request to the page ready: the app fully drawn, or the one button.

    With ``first_screen``, the app counts as ready when its first screen is drawn
    (:data:`FIRST_SCREEN_JS`), the lazy panels below it not yet shown.
    """
    page = browser.new_page()
    t0 = time.perf_counter()
    page.goto(url, timeout=180_000)
    if app and first_screen:
        page.wait_for_function(FIRST_SCREEN_JS, timeout=180_000, polling=50)
    elif app:
        reveal_panels(page, timeout=180_000, polling=50)
    else:
        page.wait_for_selector(".widget-button", timeout=180_000)
    elapsed = time.perf_counter() - t0
    page.close(run_before_unload=True)  # as a tab closing: Voila ends its kernel
    return elapsed


def loads(browser, url, app: bool, n: int, gap: float, first_screen: bool = False) -> list[float]:
    """``n`` page loads, each ``gap`` seconds after the previous one closed."""
    out = []
    for _ in range(n):
        time.sleep(gap)
        out.append(page_load(browser, url, app, first_screen))
    return out


#: Everything a move changes: the readout, the matrix and the four charts of the panel.
ALL_WATCHED = ("text", "matrix", "hist", "rates", "roc", "pr")

#: In-page time of each move's update [ms], from the moment the page has the one
#: ParamBus message to the readout, the matrix and the four charts redrawn
#: (avpviz/ui/live.py records it).
BUS_TIMINGS_JS = "() => (globalThis.__avpvizBus || {timings: []}).timings.slice()"


def slider_latency(page, moves: int, watch=ALL_WATCHED) -> list[float]:
    page.evaluate(WATCH_JS, list(watch))
    handle = page.locator(".avp-threshold .avp-t-range").first
    handle.focus()
    lat = []
    for i in range(moves):
        before = len(page.evaluate("window.__lat"))
        page.keyboard.press("ArrowRight" if i % 2 == 0 else "ArrowLeft")
        page.wait_for_function(f"window.__lat.length > {before}", timeout=10_000)
        lat.append(page.evaluate("window.__lat[window.__lat.length - 1]"))
    return lat


def kernel_rss_mb() -> dict[int, float]:
    """RSS of every ipykernel process [MB], by start time (oldest first)."""
    found = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            if "ipykernel_launcher" not in cmd:
                continue
            start = (proc / "stat").read_text().split()[21]
            rss = next(
                int(line.split()[1])
                for line in (proc / "status").read_text().splitlines()
                if line.startswith("VmRSS")
            )
        except (OSError, StopIteration):
            continue
        found[int(start)] = rss / 1024
    return dict(sorted(found.items()))


def one_cell_notebook(path: Path) -> Path:
    path.write_text(
        json.dumps(
            {
                "cells": [
                    {
                        "cell_type": "code",
                        "execution_count": None,
                        "id": "one",
                        "metadata": {},
                        "outputs": [],
                        "source": ["import ipywidgets as W\n", "W.Button(description='ok')"],
                    }
                ],
                "metadata": {
                    "kernelspec": {
                        "name": "python3",
                        "display_name": "Python 3",
                        "language": "python",
                    }
                },
                "nbformat": 4,
                "nbformat_minor": 5,
            }
        )
    )
    return path


def quick(browser, args, env) -> None:
    """Slider latency and warm page loads against the one-cell baseline."""
    n, gap = args.loads, args.gap
    with tempfile.TemporaryDirectory() as tmp:
        one = one_cell_notebook(Path(tmp) / "one.ipynb")
        with serve(notebook=one, env=env) as url:
            base = loads(browser, url, False, n, gap)
    with serve(env=env) as url:
        page_load(browser, url, True)  # the first page: the pool is still filling
        warm = loads(browser, url, True, n, gap)
        warm_first = loads(browser, url, True, n, gap, first_screen=True)
        time.sleep(gap)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        # A model whose scores spread over T, so every step changes the counts (the matrix
        # and the markers move): the default, RF, scores nearly every row 0 or 1 on the
        # bundled data, where a step moves the rule only.
        page.goto(url + SLIDER_QUERY, timeout=180_000)
        reveal_panels(page, timeout=180_000, polling=50)
        page.wait_for_function(
            "document.querySelector('.avp-fpfn').innerText.includes('T = 0.400')"
        )
        time.sleep(gap)  # past the pool's refill
        load_before = os.getloadavg()
        before = len(page.evaluate(BUS_TIMINGS_JS))
        lat = slider_latency(page, args.moves)
        charts = page.evaluate(BUS_TIMINGS_JS)[before:] or [math.nan]
        # what earlier runs measured: the readout and the histogram's rule only
        lat_old = slider_latency(page, args.moves, ("text", "hist"))
        load_after = os.getloadavg()
        page.close(run_before_unload=True)
    med = statistics.median
    figures = {
        "slider_ms_median": med(lat),
        "slider_ms_p95": percentile(lat, 0.95),
        "slider_moves": len(lat),
        "slider_in_page_update_ms_median": med(charts),
        "slider_in_page_update_ms_p95": percentile(charts, 0.95),
        "slider_text_hist_ms_median": med(lat_old),
        "slider_text_hist_ms_p95": percentile(lat_old, 0.95),
        "load_average_1min_before_slider": load_before[0],
        "load_average_1min_after_slider": load_after[0],
        "load_s_app_warm_pool_median": med(warm),
        "load_s_baseline_warm_pool_median": med(base),
        "load_s_over_baseline_warm_pool": med(warm) - med(base),
        "load_s_app_first_screen_warm_pool_median": med(warm_first),
        "load_s_first_screen_over_baseline_warm_pool": med(warm_first) - med(base),
    }
    for k, v in figures.items():
        print(f"{k:36} {v:10.2f}")
    print("loads [s]:", {"warm": warm, "warm_first_screen": warm_first, "baseline": base})
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


def _train_all_seven(page) -> None:
    """Start training the seven paper models (ArmDisarm unticked: not shipped, so they fit)."""
    page.locator(".avp-models select").select_option(
        label=[
            o
            for o in page.locator(".avp-models option").all_inner_texts()
            if o.endswith(("(lr)", "(rf)", "(xgb)", "(knn)", "(svc)", "(mlp)", "(nb)"))
        ]
    )
    page.locator(".avp-panel").nth(2).locator("input[type=checkbox]").uncheck()
    page.locator(".avp-train").click()


def _niced_browser(pw, nice: int):
    """A second headless Chromium whose processes run ``nice`` steps below this one's.

    It holds the other students' pages of ``--slider``: in a class each of them is drawn by
    the student's own machine, not by the one whose key presses are timed; here they share
    its two cores, and without this they would be timed as part of the measured page.
    """
    import stat

    exe = chromium_path()
    if not exe or nice <= 0:
        return launch(pw)
    wrapper = Path(tempfile.mkdtemp(prefix="avpviz-bench-")) / "chromium"
    wrapper.write_text(f'#!/bin/sh\nexec nice -n {int(nice)} {exe} "$@"\n')
    wrapper.chmod(wrapper.stat().st_mode | stat.S_IXUSR)
    return pw.chromium.launch(executable_path=str(wrapper), args=CHROMIUM_FLAGS)


def slider_mode(browser, args, env, pw=None) -> None:
    """Key press to readout, matrix and four charts: quiet, then while 9 other pages train."""
    others_browser = _niced_browser(pw, args.others_nice) if pw is not None else browser
    with serve(env=env, port=args.port) as url:
        if args.server_nice:
            # as a class: the students' browsers do not share the server's CPU; here they
            # do, so the server (Voila and every kernel it forks later) yields to Chromium
            pgid = os.getpgid(server_pid(url))
            os.setpriority(
                os.PRIO_PGRP, pgid, os.getpriority(os.PRIO_PGRP, pgid) + args.server_nice
            )
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto(url + SLIDER_QUERY, timeout=180_000)
        reveal_panels(page, timeout=180_000, polling=50)
        page.wait_for_function(
            "document.querySelector('.avp-fpfn').innerText.includes('T = 0.400')"
        )
        time.sleep(args.gap)  # past the pool's refill
        load_quiet = os.getloadavg()[0]
        quiet = slider_latency(page, args.moves)
        others = []
        for _ in range(args.others):
            other = others_browser.new_page(viewport={"width": 1280, "height": 900})
            other.goto(url, timeout=300_000)
            reveal_panels(other, timeout=300_000, polling=200)
            others.append(other)
        for other in others:
            _train_all_seven(other)
        time.sleep(5)  # the fits are under way
        busy_before = os.getloadavg()[0]
        busy = slider_latency(page, args.moves)
        busy_after = os.getloadavg()[0]
        still = sum(
            not o.evaluate(
                "document.querySelector('.avp-progress-text').innerText.startsWith('done')"
            )
            for o in others
        )
        for o in [page, *others]:
            o.close(run_before_unload=True)
    if others_browser is not browser:
        others_browser.close()
    med = statistics.median
    figures = {
        "slider_quiet_ms_median": med(quiet),
        "slider_quiet_ms_p95": percentile(quiet, 0.95),
        "load_average_1min_quiet": load_quiet,
        "slider_others_training_ms_median": med(busy),
        "slider_others_training_ms_p95": percentile(busy, 0.95),
        "load_average_1min_others_training": max(busy_before, busy_after),
        "other_pages": len(others),
        "other_pages_still_training_after": still,
        "slider_moves": len(quiet),
        "server_nice_added": args.server_nice,
        "other_pages_browser_nice": args.others_nice if pw is not None else 0,
    }
    for k, v in figures.items():
        print(f"{k:36} {v:10.2f}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    parser.add_argument("--moves", type=int, default=50)
    parser.add_argument("--loads", type=int, default=3)
    parser.add_argument("--gap", type=float, default=15.0, help="seconds between page loads")
    parser.add_argument("--json", type=Path)
    parser.add_argument(
        "--quick",
        action="store_true",
        help="only the slider and warm page loads (no cold servers, no training)",
    )
    parser.add_argument(
        "--slider",
        action="store_true",
        help="only the slider: quiet, then while --others pages of the same server train",
    )
    parser.add_argument("--others", type=int, default=9, help="pages training (--slider)")
    parser.add_argument("--port", type=int, default=None, help="the server's port (--slider)")
    parser.add_argument(
        "--others-nice",
        type=int,
        default=10,
        help="niceness of the second Chromium that draws the other pages (--slider; 0: "
        "the same priority as the measured one)",
    )
    parser.add_argument(
        "--server-nice",
        type=int,
        default=0,
        help="niceness added to the server and its kernels (--slider): the browser first",
    )
    return parser


def main():
    parser = _parser()
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    n, gap = args.loads, args.gap
    # A fresh results cache, so training really fits; the Vega bundle is copied over
    # (building it is a one-off 2 s per machine, not part of a page load).
    cache = Path(tempfile.mkdtemp(prefix="avpviz-bench-cache-"))
    from avpviz.ui.vega import _bundle_cache

    if _bundle_cache().is_file():
        shutil.copy(_bundle_cache(), cache / _bundle_cache().name)
    env = {"AVPVIZ_CACHE": str(cache)}
    with sync_playwright() as pw:
        browser = launch(pw)
        if args.slider:
            slider_mode(browser, args, env, pw)
            browser.close()
            return
        if args.quick:
            quick(browser, args, env)
            browser.close()
            return
        with tempfile.TemporaryDirectory() as tmp:
            one = one_cell_notebook(Path(tmp) / "one.ipynb")
            with serve(notebook=one, env=env) as url:
                base = loads(browser, url, False, n, gap)
            with serve(notebook=one, env=env, args=("--no-preheat",)) as url:
                base_cold = loads(browser, url, False, n, 0)
        with serve(env=env, args=("--no-preheat",)) as url:
            cold = loads(browser, url, True, n, 0)
        with serve(env=env) as url:
            first = page_load(browser, url, True)  # requested as soon as the server answers
            back_to_back = loads(browser, url, True, n, 0)
            warm = loads(browser, url, True, n, gap)
            time.sleep(gap)
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(url + SLIDER_QUERY, timeout=180_000)
            reveal_panels(page, timeout=180_000, polling=50)
            # right after the load the pool refills (5 s of notebook run on the other core)
            lat_refill = slider_latency(page, args.moves)
            time.sleep(gap)
            lat = slider_latency(page, args.moves)
            # memory after training all seven paper models in the kernel
            page.locator(".avp-models select").select_option(
                label=[
                    o
                    for o in page.locator(".avp-models option").all_inner_texts()
                    if o.endswith(("(lr)", "(rf)", "(xgb)", "(knn)", "(svc)", "(mlp)", "(nb)"))
                ]
            )
            # untick ArmDisarm: a combination that is not shipped, so the seven really train
            page.locator(".avp-panel").nth(2).locator("input[type=checkbox]").uncheck()
            t0 = time.perf_counter()
            page.locator(".avp-train").click()
            page.wait_for_function(
                "document.querySelector('.avp-progress-text').innerText.startsWith('done')",
                timeout=900_000,
            )
            train_s = time.perf_counter() - t0
            time.sleep(gap)  # the pool's next kernel has run the notebook by now
            rss = kernel_rss_mb()
            page.close(run_before_unload=True)  # as a tab closing: Voila ends its kernel
        browser.close()
    shutil.rmtree(cache, ignore_errors=True)
    med = statistics.median
    # the page's kernel is the one that trained (the largest); the pool's is the newest
    in_use = max(rss.values()) if rss else float("nan")
    idle = [rss[max(rss)]] if len(rss) > 1 else []
    figures = {
        "slider_ms_median": med(lat),
        "slider_ms_p95": percentile(lat, 0.95),
        "slider_moves": len(lat),
        "slider_ms_median_during_refill": med(lat_refill),
        "slider_ms_p95_during_refill": percentile(lat_refill, 0.95),
        "load_s_app_warm_pool_median": med(warm),
        "load_s_baseline_warm_pool_median": med(base),
        "load_s_over_baseline_warm_pool": med(warm) - med(base),
        "load_s_app_back_to_back_median": med(back_to_back),
        "load_s_app_first_after_start": first,
        "load_s_app_cold_median": med(cold),
        "load_s_baseline_cold_median": med(base_cold),
        "load_s_over_baseline_cold": med(cold) - med(base_cold),
        "train_all_seven_s": train_s,
        "kernel_rss_mb_after_training": in_use,
        "idle_pool_kernel_rss_mb": idle[0] if idle else float("nan"),
        "kernels_seen": len(rss),
    }
    for k, v in figures.items():
        print(f"{k:36} {v:10.2f}")
    print("loads [s]:", {"warm": warm, "back_to_back": back_to_back, "cold": cold})
    print("kernel RSS [MB], oldest first:", [round(v) for v in rss.values()])
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
