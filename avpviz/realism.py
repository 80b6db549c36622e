"""How much a simulated AVP log looks like a real one, measured.

:func:`compare` computes the same statistics on a simulated and a real log
(sampling, per-signal update periods, value ranges, zero or empty distance
share, speed / steering / throttle distributions, run and gap lengths, the
released-data conventions) and checks each difference against a stated
tolerance. The tolerances are those the bundled simulated moving-attack
subset is held to against the real subset-2 file (``data/DATA.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

from avpviz.errors import AVPDataError

__all__ = ["METRICS", "compare", "compare_files", "format_comparison", "measure"]

_NEEDED = ("t", "v_x", "d_obs", "delta", "v_cmd", "throttle")


def _runs(frame: pd.DataFrame) -> np.ndarray:
    if "run" in frame:
        return frame["run"].to_numpy()
    from avpviz.dataset import segment_runs

    return segment_runs(frame["t"].to_numpy(float))


def _in_run_steps(frame: pd.DataFrame) -> np.ndarray:
    t = frame["t"].to_numpy(float)
    same = np.diff(_runs(frame)) == 0
    return np.diff(t)[same]


def _update_period(frame: pd.DataFrame, column: str) -> float:
    """Median time between changes of a held signal [s], within runs."""
    x = frame[column].to_numpy(float)
    t = frame["t"].to_numpy(float)
    run = _runs(frame)
    x = np.where(np.isnan(x), -1e9, x)  # an empty reading counts as a value
    change = np.flatnonzero((np.diff(x) != 0) & (np.diff(run) == 0)) + 1
    if change.size < 2:
        return float("nan")
    same = np.diff(run[change]) == 0
    periods = np.diff(t[change])[same]
    return float(np.median(periods)) if periods.size else float("nan")


def _valid_d(frame: pd.DataFrame) -> np.ndarray:
    d = frame["d_obs"].to_numpy(float)
    return d[d > 0]


def _q(x: np.ndarray, q: float) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.quantile(x, q)) if x.size else float("nan")


def _run_seconds(frame: pd.DataFrame) -> np.ndarray:
    t = frame["t"].to_numpy(float)
    run = _runs(frame)
    return np.array([t[run == k][-1] - t[run == k][0] for k in np.unique(run)])


def _gaps(frame: pd.DataFrame) -> np.ndarray:
    t = frame["t"].to_numpy(float)
    return np.diff(t)[np.diff(_runs(frame)) != 0]


def _convention_share(frame: pd.DataFrame) -> float:
    """Share of rows with ``LateralSpeed = |v_x tan(Steering)|`` (1e-4 m/s)."""
    if "v_y" not in frame:
        return float("nan")
    expected = np.abs(frame["v_x"].to_numpy(float) * np.tan(frame["delta"].to_numpy(float)))
    return float(np.mean(np.abs(frame["v_y"].to_numpy(float) - expected) <= 1e-4 + 1e-3 * expected))


def _gate_share(frame: pd.DataFrame) -> float:
    """Share of rows where ``SystemCmdSpeed`` is 0 exactly when the distance is 0 or empty."""
    d = frame["d_obs"].to_numpy(float)
    no_d = np.isnan(d) | (d == 0)
    return float(np.mean((frame["v_cmd"].to_numpy(float) == 0) == no_d))


#: (metric, unit, function of a frame, absolute tolerance). Tolerances are
#: chosen so that they separate "same testbed behaviour" from "different":
#: e.g. 1 ms on the 8.4 ms steering period, 0.1 on the zero-distance share.
METRICS: tuple[tuple[str, str, Callable[[pd.DataFrame], float], float], ...] = (
    ("median time step", "ms", lambda f: 1e3 * float(np.median(_in_run_steps(f))), 0.1),
    ("time step 5th percentile", "ms", lambda f: 1e3 * _q(_in_run_steps(f), 0.05), 0.2),
    ("time step 95th percentile", "ms", lambda f: 1e3 * _q(_in_run_steps(f), 0.95), 0.2),
    ("steering update period (median)", "ms", lambda f: 1e3 * _update_period(f, "delta"), 1.0),
    ("distance update period (median)", "ms", lambda f: 1e3 * _update_period(f, "d_obs"), 2.0),
    (
        "distance 0 or empty",
        "share",
        lambda f: float(np.mean(~(f["d_obs"].to_numpy(float) > 0))),
        0.10,
    ),
    ("valid distance min", "m", lambda f: _q(_valid_d(f), 0.0), 0.10),
    ("valid distance median", "m", lambda f: _q(_valid_d(f), 0.5), 0.25),
    ("valid distance max", "m", lambda f: _q(_valid_d(f), 1.0), 0.20),
    ("speed max", "m/s", lambda f: _q(f["v_x"], 1.0), 0.25),
    ("speed 1st percentile", "m/s", lambda f: _q(f["v_x"], 0.01), 0.10),
    ("moving (|v_x| > 0.05 m/s)", "share", lambda f: float(np.mean(np.abs(f["v_x"]) > 0.05)), 0.12),
    ("speed 90th percentile", "m/s", lambda f: _q(f["v_x"], 0.9), 0.30),
    ("steering 5th percentile", "rad", lambda f: _q(f["delta"], 0.05), 0.10),
    ("steering median", "rad", lambda f: _q(f["delta"], 0.5), 0.10),
    ("steering 95th percentile", "rad", lambda f: _q(f["delta"], 0.95), 0.10),
    ("steering max |delta|", "rad", lambda f: float(np.nanmax(np.abs(f["delta"]))), 0.001),
    ("steering at the clip", "share", lambda f: float(np.mean(np.abs(f["delta"]) >= 0.4999)), 0.01),
    ("throttle min", "-", lambda f: _q(f["throttle"], 0.0), 0.25),
    ("throttle max", "-", lambda f: _q(f["throttle"], 1.0), 0.15),
    ("throttle 5th percentile", "-", lambda f: _q(f["throttle"], 0.05), 0.10),
    ("throttle 95th percentile", "-", lambda f: _q(f["throttle"], 0.95), 0.15),
    ("speed command 0 iff distance 0", "share", _gate_share, 0.01),
    ("LateralSpeed = |v_x tan(delta)|", "share", _convention_share, 0.01),
    ("run duration (median)", "s", lambda f: float(np.median(_run_seconds(f))), 3.0),
    (
        "gap between runs (median)",
        "s",
        lambda f: float(np.median(_gaps(f))) if _gaps(f).size else float("nan"),
        5.0,
    ),
)


def _check(frame: Any, what: str) -> pd.DataFrame:
    if not isinstance(frame, pd.DataFrame):
        raise AVPDataError(f"{what} must be a pandas DataFrame, got {type(frame).__name__}")
    missing = [c for c in _NEEDED if c not in frame]
    if missing:
        raise AVPDataError(f"{what} log lacks column(s) {', '.join(missing)}")
    if len(frame) < 2:
        raise AVPDataError(f"{what} log has fewer than 2 rows")
    return frame


def measure(frame: pd.DataFrame) -> dict[str, float]:
    """All :data:`METRICS` of one log (canonical columns), by metric name."""
    frame = _check(frame, "the")
    return {name: func(frame) for name, _, func, _ in METRICS}


def compare(sim: pd.DataFrame, real: pd.DataFrame) -> list[dict]:
    """Compare a simulated log with a real one, metric by metric.

    Parameters
    ----------
    sim, real : pandas.DataFrame
        Logs in canonical columns (as :func:`avpviz.dataset.read_log` returns;
        ``run`` is derived from the timestamps when absent).

    Returns
    -------
    list of dict
        One row per metric: ``metric``, ``unit``, ``sim``, ``real``,
        ``tolerance`` (absolute), ``ok`` (``|sim - real| <= tolerance``; a
        metric that cannot be computed on both is not ok).

    Raises
    ------
    AVPDataError
        A log that is not a DataFrame, lacks a needed column or is too short.
    """
    s = measure(_check(sim, "simulated"))
    r = measure(_check(real, "real"))
    rows = []
    for name, unit, _, tol in METRICS:
        a, b = s[name], r[name]
        ok = bool(np.isfinite(a) and np.isfinite(b) and abs(a - b) <= tol + 1e-12)
        rows.append({"metric": name, "unit": unit, "sim": a, "real": b, "tolerance": tol, "ok": ok})
    return rows


def compare_files(sim_path: Any, real_path: Any) -> list[dict]:
    """:func:`compare` on two files read with :func:`avpviz.dataset.read_log`."""
    from avpviz.dataset import read_log

    return compare(read_log(sim_path), read_log(real_path))


def format_comparison(rows: list[dict]) -> str:
    """A fixed-width text table of :func:`compare` rows (also valid Markdown)."""
    header = ("metric", "unit", "simulated", "real", "tolerance", "ok")
    body = [
        (
            r["metric"],
            r["unit"],
            f"{r['sim']:.4g}",
            f"{r['real']:.4g}",
            f"±{r['tolerance']:g}",
            "yes" if r["ok"] else "NO",
        )
        for r in rows
    ]
    widths = [max(len(str(x)) for x in col) for col in zip(header, *body, strict=True)]

    def line(cells: tuple) -> str:
        return "| " + " | ".join(str(c).ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    n_ok = sum(r["ok"] for r in rows)
    return "\n".join(
        [line(header), sep, *map(line, body), "", f"{n_ok} of {len(rows)} within tolerance"]
    )
