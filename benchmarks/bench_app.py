"""Browser benchmarks of the app (issue: the app): slider latency, page load, kernel memory.

Run: ``python benchmarks/bench_app.py [--moves 50] [--json OUT]``. Needs Chromium
(see tests/browser.py). Prints a table and, with --json, writes the figures.

- threshold moved -> ``avp-fpfn`` text and the histogram's threshold rule
  updated: in-page timestamps (``performance.now()`` at the key press, and
  when a MutationObserver sees both the readout text and the chart's SVG
  change), over N arrow-key moves of the slider;
- page requested -> all panels rendered, against a one-cell notebook served
  the same way in the same run;
- kernel resident memory after training all seven paper models on the
  bundled data (read from /proc of the kernel process).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from browser import launch, serve

WATCH_JS = """
() => {
  window.__lat = [];
  const fpfn = document.querySelector('.avp-fpfn');
  const svg = document.querySelector('.avp-hist-chart svg') || document.querySelector('.vega-embed svg');
  window.__pending = null;
  const done = () => {
    const p = window.__pending;
    if (p && p.text && p.chart) { window.__lat.push(performance.now() - p.t0); window.__pending = null; }
  };
  new MutationObserver(() => { if (window.__pending) { window.__pending.text = true; done(); } })
    .observe(fpfn, {subtree: true, childList: true, characterData: true});
  new MutationObserver(() => { if (window.__pending) { window.__pending.chart = true; done(); } })
    .observe(svg, {subtree: true, attributes: true, childList: true});
  document.addEventListener('keydown', () => { window.__pending = {t0: performance.now(), text: false, chart: false}; }, true);
}
"""


def percentile(values, q):
    values = sorted(values)
    k = (len(values) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(values) - 1)
    return values[lo] + (values[hi] - values[lo]) * (k - lo)


def page_load(browser, url, ready_css, extra_wait_css=None) -> float:
    page = browser.new_page()
    t0 = time.perf_counter()
    page.goto(url, timeout=180_000)
    page.wait_for_selector(ready_css, timeout=180_000)
    if extra_wait_css:
        page.wait_for_selector(extra_wait_css, timeout=180_000)
    elapsed = time.perf_counter() - t0
    page.close()
    return elapsed


def slider_latency(page, moves: int) -> list[float]:
    page.evaluate(WATCH_JS)
    handle = page.locator(".avp-threshold .ui-slider-handle, .avp-threshold .noUi-handle").first
    handle.focus()
    lat = []
    for i in range(moves):
        before = len(page.evaluate("window.__lat"))
        page.keyboard.press("ArrowRight" if i % 2 == 0 else "ArrowLeft")
        page.wait_for_function(f"window.__lat.length > {before}", timeout=10_000)
        lat.append(page.evaluate("window.__lat[window.__lat.length - 1]"))
    return lat


def kernel_rss_mb() -> float:
    """RSS of the newest ipykernel process [MB]."""
    best = None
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
        if best is None or int(start) > best[0]:
            best = (int(start), rss / 1024)
    return best[1] if best else float("nan")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--moves", type=int, default=50)
    parser.add_argument("--loads", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    figures = {}
    with sync_playwright() as pw:
        browser = launch(pw)
        with tempfile.TemporaryDirectory() as tmp:
            one = Path(tmp) / "one.ipynb"
            one.write_text(
                json.dumps(
                    {
                        "cells": [
                            {
                                "cell_type": "code",
                                "execution_count": None,
                                "metadata": {},
                                "outputs": [],
                                "source": [
                                    "import ipywidgets as W\n",
                                    "W.Button(description='ok')",
                                ],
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
            with serve(notebook=one) as url:
                base = [page_load(browser, url, ".widget-button") for _ in range(args.loads)]
        with serve() as url:
            app = [
                page_load(browser, url, ".avp-export", ".avp-hist-chart svg")
                for _ in range(args.loads)
            ]
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(url, timeout=180_000)
            page.wait_for_selector(".avp-hist-chart svg", timeout=180_000)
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
            rss = kernel_rss_mb()
            page.close()
        browser.close()
    figures = {
        "slider_ms_median": statistics.median(lat),
        "slider_ms_p95": percentile(lat, 0.95),
        "slider_moves": len(lat),
        "load_s_app_median": statistics.median(app),
        "load_s_baseline_median": statistics.median(base),
        "load_s_over_baseline": statistics.median(app) - statistics.median(base),
        "train_all_seven_s": train_s,
        "kernel_rss_mb_after_training": rss,
    }
    for k, v in figures.items():
        print(f"{k:32} {v:10.2f}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
