"""A class opening the app together: one ``avpviz app`` server, N concurrent page requests.

Run: ``python benchmarks/bench_classroom.py [--n 10 20 30] [--pool P] [--slider-moves 40]
[--json OUT]``. Loopback only; every loop is bounded (N requests, M slider moves).

For each N a fresh server is started (``avpviz app --pool P``, the default kernel
bound from this machine's memory) and N clients request the page at once, each
reading the whole HTML. Server-side figures, without browsers:

- the time until each page's HTML is complete (Voila streams it as the notebook
  runs; complete = the template's last script, ``avpPageComplete``, arrived);
- failures: a status other than 200, a page cut short, a cell error or an
  output-wait timeout in the page, or a client that gave up (``--timeout``);
- kernel CPU time [s] and resident memory [MB] per page, read from /proc of
  each kernel process of the server once all pages are in; with kernels forked
  from the template (``avpviz.server.kernel_fork``, the default on Linux) also each
  kernel's PSS (shared pages divided among the processes sharing them) and the
  template's own CPU, RSS and PSS, apart and spread over the N pages.
  ``--modes fork no-fork`` runs each N both ways (the default).

Then, with ``--cold`` > 0: sequential cold page loads (no pool, as on Binder) of
the app and of a one-cell notebook served the same way, HTML complete, and each
page kernel's CPU. Then, with ``--slider-moves`` > 0: one real browser page (headless Chromium)
with ``--others`` pages open beside it (requested over HTTP: kernels alive, no
browser drawing them, as a class whose students have the page open and idle),
and the threshold slider's latency over the moves (the readout text and the
histogram rule both updated; bench_app.py's measure). With ``--browsers K``: K
headless Chromium pages opened at once, each waited for until fully drawn (every
lazy panel scrolled into view: ``tests/browser.py``'s ``reveal_panels``). With
``--first-screen``: one real page's kernel CPU and RSS when its first screen is
drawn, and after every panel was shown.

The machine's two cores are shared with other work: wall times are pessimistic.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_app import SLIDER_QUERY, percentile, slider_latency
from browser import FIRST_SCREEN_JS, launch, reveal_panels, serve, server_pid

BAD_MARKERS = (
    "There was an error when executing cell",
    "The server is too busy to finish this page",
    "avp-error-page",
)


def fetch_page(url: str, timeout: float) -> dict:
    """Request the page and read it to the end; status, seconds, whether complete."""
    t0 = time.perf_counter()
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            body = r.read().decode(errors="replace")
            status = r.status
    except urllib.error.HTTPError as e:
        body, status = e.read().decode(errors="replace"), e.code
    except OSError as e:  # gave up: timeout, connection reset
        return {"status": None, "s": time.perf_counter() - t0, "ok": False, "why": str(e)}
    elapsed = time.perf_counter() - t0
    complete = "avpPageComplete = true" in body
    bad = [m for m in BAD_MARKERS if m in body]
    ok = status == 200 and complete and not bad
    why = "" if ok else f"status {status}, complete {complete}, {bad}"
    return {"status": status, "s": elapsed, "ok": ok, "why": why}


def _ppid(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def _usage(proc: Path) -> dict:
    """CPU [s] (its own user + system time, not its children's), RSS and PSS [MB]."""
    ticks = 100.0  # os.sysconf("SC_CLK_TCK") on Linux
    fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / ticks  # utime + stime
    rss = next(
        int(line.split()[1]) / 1024
        for line in (proc / "status").read_text().splitlines()
        if line.startswith("VmRSS")
    )
    # PSS: each shared page divided among the processes that map it (copy-on-write pages
    # of a forked kernel shared with the template and its siblings count a share each).
    pss = next(
        (
            int(line.split()[1]) / 1024
            for line in (proc / "smaps_rollup").read_text().splitlines()
            if line.startswith("Pss:")
        ),
        None,
    )
    return {"cpu_s": cpu, "rss_mb": rss, "pss_mb": pss}


def _descendants(server_pid: int) -> dict[int, tuple[int, bytes]]:
    """pid -> (parent pid, command line) of every process descended from the server."""
    table = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                table[int(proc.name)] = (_ppid(int(proc.name)), (proc / "cmdline").read_bytes())
            except (OSError, ValueError, IndexError):
                continue
    out = {}
    for pid, (ppid, cmd) in table.items():
        parent = ppid
        while parent > 1 and parent != server_pid and parent in table:
            parent = table[parent][0]
        if parent == server_pid:
            out[pid] = (ppid, cmd)
    return out


def voila_cpu(server_pid: int) -> float:
    """CPU [s] of the server's Voila process (``avpviz.server.launch``), its own time only."""
    for pid, (ppid, cmd) in _descendants(server_pid).items():
        if ppid == server_pid and b"avpviz.server.launch" in cmd:
            with contextlib.suppress(OSError, ValueError, StopIteration):
                return _usage(Path(f"/proc/{pid}"))["cpu_s"]
    return float("nan")


def templates_of(server_pid: int) -> dict[int, dict]:
    """The kernel template process(es) of the server (``avpviz.server.kernel_fork``): CPU, RSS, PSS."""
    out = {}
    for pid, (_, cmd) in _descendants(server_pid).items():
        if b"avpviz.server.kernel_fork" in cmd:
            try:
                out[pid] = _usage(Path(f"/proc/{pid}"))
            except (OSError, ValueError, StopIteration):
                continue
    return out


def kernels_of(server_pid: int) -> dict[int, dict]:
    """CPU [s], RSS and PSS [MB] of each kernel of the server.

    A kernel is a process descended from the server that is a child of its
    template (a forked kernel), or whose command line names ipykernel (one
    started the ordinary way). A forked kernel's command line reads as the
    launcher's too (avpviz.server.kernel_fork.set_cmdline); the parent test does not
    depend on that. ``forked`` says which.
    """
    procs = _descendants(server_pid)
    templates = {pid for pid, (_pp, cmd) in procs.items() if b"avpviz.server.kernel_fork" in cmd}
    out = {}
    for pid, (ppid, cmd) in procs.items():
        forked = ppid in templates
        if pid in templates or not (forked or b"ipykernel" in cmd):
            continue
        try:
            out[pid] = {**_usage(Path(f"/proc/{pid}")), "forked": forked}
        except (OSError, ValueError, StopIteration):
            continue
    return out


def rush(url: str, n: int, timeout: float) -> list[dict]:
    """``n`` requests started together (one thread each), all read to the end."""
    results: list[dict | None] = [None] * n
    barrier = threading.Barrier(n)

    def one(i):
        barrier.wait()
        results[i] = fetch_page(url, timeout)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout + 30)
    return [r or {"status": None, "s": timeout, "ok": False, "why": "no answer"} for r in results]


def summarise(
    n: int,
    pages: list[dict],
    kernels: dict[int, dict],
    baseline: int,
    templates: dict[int, dict] | None = None,
) -> dict:
    times = [p["s"] for p in pages if p["ok"]]
    cpu = sorted(k["cpu_s"] for k in kernels.values())
    rss = sorted(k["rss_mb"] for k in kernels.values())
    pss = sorted(k["pss_mb"] for k in kernels.values() if k.get("pss_mb") is not None)
    template_cpu = sum(t["cpu_s"] for t in (templates or {}).values())
    cpu_median = statistics.median(cpu) if cpu else None
    return {
        "n": n,
        "served": len(times),
        "failed": n - len(times),
        "failures": sorted({p["why"] for p in pages if not p["ok"]}),
        "first_s": min(times) if times else None,
        "median_s": statistics.median(times) if times else None,
        "last_s": max(times) if times else None,
        "kernels": len(kernels),
        "kernels_before_rush": baseline,
        "kernel_cpu_s_median": statistics.median(cpu) if cpu else None,
        "kernel_cpu_s_total": sum(cpu),
        "kernel_rss_mb_median": statistics.median(rss) if rss else None,
        "kernel_rss_mb_total": sum(rss),
        "kernel_pss_mb_median": statistics.median(pss) if pss else None,
        "kernel_pss_mb_total": sum(pss),
        "kernels_forked": sum(bool(k.get("forked")) for k in kernels.values()),
        # The template's own work (imports, data) is paid once per server: shown apart,
        # and spread over the n pages of this rush.
        "templates": len(templates or {}),
        "template_cpu_s": template_cpu,
        "template_rss_mb": sum(t["rss_mb"] for t in (templates or {}).values()),
        "template_pss_mb": sum(t["pss_mb"] or 0 for t in (templates or {}).values()),
        "cpu_per_page_with_template_s": (cpu_median + template_cpu / n)
        if cpu_median is not None
        else None,
    }


def slider_with_others(args) -> dict:
    from playwright.sync_api import sync_playwright

    with serve(args=("--pool", str(args.pool))) as url:
        others = rush(url, args.others, args.timeout)
        with sync_playwright() as pw:
            browser = launch(pw)
            page = browser.new_page(viewport={"width": 1280, "height": 2400})
            # bench_app's operating point: a model whose counts change at every step (the
            # default model scores nearly every row 0 or 1, so its matrix never moves)
            page.goto(url + SLIDER_QUERY, timeout=180_000)
            page.wait_for_selector(".avp-threshold", timeout=180_000)
            page.wait_for_function("window.avpPageComplete === true", timeout=180_000)
            reveal_panels(page, timeout=180_000)
            page.wait_for_function(
                "document.querySelector('.avp-fpfn').innerText.includes('T = 0.400')"
            )
            time.sleep(2)
            lat = slider_latency(page, args.slider_moves)
            disconnected = page.locator(".avp-disconnected").count()
            browser.close()
    return {
        "others_open": sum(p["ok"] for p in others),
        "moves": len(lat),
        "slider_ms_median": statistics.median(lat),
        "slider_ms_p95": percentile(lat, 0.95),
        "slider_ms_max": max(lat),
        "disconnected_messages": disconnected,
    }


def cold_pages(loads: int, timeout: float, extra: tuple[str, ...] = ()) -> dict:
    """Sequential cold page loads (``--pool 0``, as on Binder): the app against a one-cell
    notebook served the same way, HTML complete, and the page kernel's CPU."""
    import tempfile

    from bench_app import one_cell_notebook

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, nb in (("app", None), ("one_cell", one_cell_notebook(Path(tmp) / "one.ipynb"))):
            with serve(notebook=nb, args=("--pool", "0", *extra)) as url:
                pid = server_pid(url)
                times, cpus = [], []
                for _ in range(loads):
                    time.sleep(2)
                    before = kernels_of(pid)
                    page = fetch_page(url, timeout)
                    if page["ok"]:
                        times.append(page["s"])
                    new = [k for p, k in kernels_of(pid).items() if p not in before]
                    cpus += [k["cpu_s"] for k in new]
                out[name] = {
                    "s_median": statistics.median(times) if times else None,
                    "kernel_cpu_s_median": statistics.median(cpus) if cpus else None,
                    "failed": loads - len(times),
                    "template_cpu_s": sum(t["cpu_s"] for t in templates_of(pid).values()),
                }
    if out["app"]["s_median"] and out["one_cell"]["s_median"]:
        out["app_over_baseline_s"] = out["app"]["s_median"] - out["one_cell"]["s_median"]
    return out


def _settled(pid: int, kernel: int, quiet: float = 1.5, timeout: float = 120.0) -> dict:
    """The kernel's CPU and RSS once its CPU time stops growing for ``quiet`` seconds."""
    last, since, deadline = None, time.monotonic(), time.monotonic() + timeout
    while time.monotonic() < deadline:
        now = kernels_of(pid).get(kernel)
        if now is None:
            break
        if last is None or now["cpu_s"] != last["cpu_s"]:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return now
        time.sleep(0.25)
    return last or {"cpu_s": None, "rss_mb": None}


def first_screen(
    timeout: float, extra: tuple[str, ...] = (), port: int | None = None, pool: int = 0
) -> dict:
    """One headless Chromium page (1280 x 720): the page kernel's CPU [s] and RSS [MB] once
    the first screen is drawn (lazy panels more than a screen below it still waiting), and
    once every panel was scrolled into view and drawn (the full page).

    ``pool`` 0: a kernel started for the page; 1: the page takes the preheated kernel, whose
    CPU counts from its start, the preheat (the notebook run before any page) included.
    Unchecked: the one run of ``pool`` 1 (2026-12-18) gave equal first-screen and full-page
    figures, i.e. it read a kernel that did not draw the page; do not quote it yet.
    """
    from playwright.sync_api import sync_playwright

    with serve(args=("--pool", str(pool), *extra), port=port) as url, sync_playwright() as pw:
        pid = server_pid(url)
        browser = launch(pw)
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        if pool:
            time.sleep(20)  # the pool filled, as before a lesson
        before = kernels_of(pid) if not pool else {}
        t0 = time.perf_counter()
        page.goto(url, timeout=timeout * 1000)
        page.wait_for_function(FIRST_SCREEN_JS, timeout=timeout * 1000, polling=50)
        # the page's kernel: new (pool 0), or the oldest (the preheated one it took)
        kernel = next(k for k in sorted(kernels_of(pid)) if k not in before)
        first = _settled(pid, kernel)
        first_s = time.perf_counter() - t0
        waiting = page.locator(".avp-lazy:visible").count()
        reveal_panels(page, timeout=timeout * 1000)
        drawn = _settled(pid, kernel)
        drawn_s = time.perf_counter() - t0
        browser.close()
    return {
        "first_screen_s": first_s,
        "first_screen_cpu_s": first["cpu_s"],
        "first_screen_rss_mb": first["rss_mb"],
        "panels_waiting": waiting,
        "all_drawn_s": drawn_s,
        "all_drawn_cpu_s": drawn["cpu_s"],
        "all_drawn_rss_mb": drawn["rss_mb"],
    }


def browsers_together(k: int, timeout: float, port: int | None = None) -> dict:
    """``k`` headless Chromium pages opened at once: seconds until each is fully drawn
    (every panel and chart, bench_app.py's test), pages not drawn in time, banners shown."""
    from playwright.sync_api import sync_playwright

    with serve(args=("--pool", "1"), port=port) as url, sync_playwright() as pw:
        time.sleep(15)  # the pool filled, as before a lesson
        browser = launch(pw)
        pages = [browser.new_page(viewport={"width": 1280, "height": 2400}) for _ in range(k)]
        t0 = time.perf_counter()
        for page in pages:  # navigations start together; each is awaited below
            page.evaluate(f"window.location.href = {url!r}")
        drawn, missing, banners = [], 0, 0
        for page in pages:
            try:
                reveal_panels(page, timeout=timeout * 1000, polling=200)
                drawn.append(time.perf_counter() - t0)
            except Exception:  # not drawn in time: half-drawn or never
                missing += 1
            banners += page.locator(".avp-disconnected").count()
        browser.close()
    return {
        "browsers": k,
        "drawn": len(drawn),
        "not_drawn": missing,
        "banners": banners,
        "median_s": statistics.median(drawn) if drawn else None,
        "last_s": max(drawn) if drawn else None,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="*", default=[10, 20, 30])
    parser.add_argument("--pool", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=300.0, help="client give-up [s]")
    parser.add_argument("--others", type=int, default=10)
    parser.add_argument("--slider-moves", type=int, default=40)
    parser.add_argument("--cold", type=int, default=3, help="sequential cold loads of each")
    parser.add_argument("--browsers", type=int, default=0, help="real pages opened together")
    parser.add_argument(
        "--first-screen", action="store_true", help="one real page: kernel CPU, first screen"
    )
    parser.add_argument(
        "--modes",
        nargs="*",
        choices=("fork", "no-fork"),
        default=["fork", "no-fork"],
        help="kernels forked from the template (the default) and started as usual",
    )
    parser.add_argument(
        "--first-screen-pool", type=int, default=0, help="1: the page takes a preheated kernel"
    )
    parser.add_argument("--port", type=int, default=None, help="the server's port")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    rows = []
    result: dict = {"rush": rows}
    for mode in args.modes:
        extra = ("--no-fork",) if mode == "no-fork" else ()
        for n in args.n:
            with serve(args=("--pool", str(args.pool), *extra)) as url:
                pid = server_pid(url)
                time.sleep(15 if args.pool else 2)  # let the pool fill, as before a lesson
                before = kernels_of(pid)
                voila = voila_cpu(pid)
                pages = rush(url, n, args.timeout)
                voila = voila_cpu(pid) - voila
                # Pages' kernels: those started by the rush (a page that took a preheated
                # kernel is among the refills' count instead; medians are robust to that).
                kernels = {k: v for k, v in kernels_of(pid).items() if k not in before}
                row = {
                    "mode": mode,
                    **summarise(n, pages, kernels, len(before), templates_of(pid)),
                    # the Voila server's own CPU over the rush (it renders every page)
                    "voila_cpu_s": voila,
                    "loadavg": os.getloadavg(),
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
        if args.cold > 0:
            cold = {**cold_pages(args.cold, args.timeout, extra), "loadavg": os.getloadavg()}
            result[f"cold_{mode}"] = cold
            print(json.dumps({"cold": mode, **cold}), flush=True)
    if args.first_screen:
        for mode in args.modes:
            extra = ("--no-fork",) if mode == "no-fork" else ()
            shot = {
                **first_screen(args.timeout, extra, args.port, args.first_screen_pool),
                "loadavg": os.getloadavg(),
            }
            result[f"first_screen_{mode}"] = shot
            print(json.dumps({"first_screen": mode, **shot}), flush=True)
    if args.browsers > 0:
        result["browsers"] = browsers_together(args.browsers, args.timeout, args.port)
        print(json.dumps(result["browsers"]), flush=True)
    if args.slider_moves > 0:
        result["slider"] = slider_with_others(args)
        print(json.dumps(result["slider"]), flush=True)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
