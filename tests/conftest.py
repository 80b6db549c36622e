"""Shared fixtures.

The real AVP files have no licence and are never committed; tests that need
them read ``../shared/avp-real/`` beside the repository and skip when it is
absent (a user's fresh clone will not have it).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DIR = REPO.parent / "shared" / "avp-real"
REAL_ATTACK_1 = REAL_DIR / "AVP-Abnormal-Dataset-1.csv"


def pytest_configure(config):
    """One empty result cache for the run, shared by the xdist workers and the servers
    they start (they inherit the environment): a run neither reads nor fills the user's
    cache, so it costs what it costs on a clean machine (CI)."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return
    # Training workers yield the CPU to pages (avpviz.server.training_worker); here the
    # other tests are not pages, and a niced worker waits behind them (a walk through the
    # lesson took 109 s instead of 30). tests/test_training_nice.py sets its own value.
    os.environ.setdefault("AVPVIZ_TRAINING_NICE", "0")
    if os.environ.get("AVPVIZ_CACHE"):
        return
    path = tempfile.mkdtemp(prefix="avpviz-test-cache-")
    os.environ["AVPVIZ_CACHE"] = path
    config._avpviz_cache = path


def pytest_unconfigure(config):
    path = getattr(config, "_avpviz_cache", None)
    if path:
        shutil.rmtree(path, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    """The costliest files first, each file's tests in their own order.

    ``make test`` hands whole files to two xdist workers (``--dist loadfile
    --no-loadscope-reorder``) in this order: a browser module started last would run
    alone at the end while the other worker idles. A file's cost is guessed from its
    marks (a browser test costs a page, a slow one about a second or more).
    """

    def file_of(item) -> str:
        return item.nodeid.split("::")[0]

    cost: dict[str, float] = {}
    for item in items:
        weight = 4.0 if item.get_closest_marker("browser") else 0.0
        weight += 1.0 if item.get_closest_marker("slow") else 0.0
        cost[file_of(item)] = cost.get(file_of(item), 0.0) + weight
    items.sort(key=lambda item: -cost[file_of(item)])  # stable: each file's order kept


@pytest.fixture
def real_attack_file() -> Path:
    """Path of the real subset-2 file, or skip."""
    if not REAL_ATTACK_1.is_file():
        pytest.skip(f"real AVP file not present at {REAL_ATTACK_1}")
    return REAL_ATTACK_1


def synthetic_log(n: int = 600, seed: int = 0, label: int | None = 1, gaps=()):
    """A small, physically plausible log in canonical names (not real data).

    ``gaps``: sample indices before which a 10 s gap is inserted.
    """
    import numpy as np
    import pandas as pd

    rng = np.random.default_rng(seed)
    dt = rng.choice([0.0016, 0.0017, 0.0017, 0.0020], size=n)
    dt[0] = 0.0
    for g in gaps:
        dt[g] += 10.0
    t = 35.0 + np.cumsum(dt)
    v_x = np.clip(1.0 + 0.3 * np.sin(t) + 0.01 * rng.standard_normal(n), 0, None)
    delta = np.clip(0.3 * np.sin(0.7 * t), -0.5, 0.5)
    psi = np.arctan(v_x * np.tan(delta))
    frame = pd.DataFrame(
        {
            "t": t,
            "armed": np.ones(n, int),
            "v_des": np.full(n, 1.2),
            "v_x": v_x,
            "v_y": np.abs(v_x * np.tan(delta)),
            "v": v_x,
            "d_obs": np.where(rng.random(n) < 0.5, 0.0, rng.uniform(1, 2.4, n)),
            "delta": delta,
            "v_cmd": np.full(n, 1.25),
            "delta_cmd": delta,
            "psi": psi,
            "r": 602.41 * np.diff(psi, prepend=psi[0]),
            "throttle": 0.6 + 0.05 * rng.standard_normal(n),
        }
    )
    if label is not None:
        frame["label"] = label
    return frame


def to_real_csv(frame, path, newline: str = "\r\n") -> None:
    """Write a canonical frame with the real AVP header (as the real files are)."""
    from avpviz import schema

    header = {c.name: c.real_header for c in schema.COLUMNS}
    frame.rename(columns=header).to_csv(path, index=False, lineterminator=newline)


@pytest.fixture(scope="module")
def browser():
    """Chromium through playwright, one per module (skips when none is found)."""
    playwright_sync = pytest.importorskip("playwright.sync_api")
    from browser import ARTIFACTS, launch_or_skip

    ARTIFACTS.mkdir(exist_ok=True)
    with playwright_sync.sync_playwright() as pw:
        b = launch_or_skip(pw)
        yield b
        b.close()
