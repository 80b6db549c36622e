"""What a detector flags in each attack scenario: the moving car, the parked car, normal driving.

Pooled metrics (F1, recall) mix the scenarios of the AVP data: the laser on a
moving car and on a parked, disarmed car, whose rows differ in columns that
have nothing to do with the camera (``ArmDisarm``, speeds, throttle, yaw angle
are 0 when the car stands). This module splits a result's out-of-fold scores by
subset, with the subset's kind read from its rows
(:func:`avpviz.dataset.scenario_kinds`), moving car first:

- :func:`scenario_rates` keeps each scenario's scores sorted, so the share of
  its rows flagged at any threshold ``T`` is one binary search
  (:meth:`ScenarioRates.at`), and :meth:`ScenarioRates.on_grid` gives the
  counts for a whole grid of thresholds at once (arrays a page can hold and
  look up without a kernel);
- :func:`scenario_episodes` counts laser episodes detected per scenario, with
  delays (simulated subsets only: the real files have no laser column);
- :func:`scenario_summary` puts both in one JSON-ready list, and
  :func:`format_scenarios` in lines of text.

A row is flagged when ``score > T`` (as everywhere in :mod:`avpviz.threshold`).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from avpviz import events
from avpviz._utils import threshold_value
from avpviz.errors import AVPDataError

__all__ = [
    "KIND_LABELS",
    "ScenarioRates",
    "best_for",
    "format_scenarios",
    "scenario_episodes",
    "scenario_rates",
    "scenario_summary",
]

#: How each kind of subset is named in tables and sentences.
KIND_LABELS: dict[str, str] = {
    "moving": "laser on a moving car",
    "parked": "laser on a parked car",
    "attack": "attack",
    "normal": "normal driving",
}

_RANK = {"moving": 0, "parked": 1, "attack": 2, "normal": 3}


# id(subset array) -> (weak reference to it, names, codes): a page asks for the split of the
# same result once per model and per table; ``astype(str)`` on 90k object rows costs ~15 ms.
_SUBSET_CODES: dict[int, tuple[weakref.ref, np.ndarray, np.ndarray]] = {}


def _subset_codes(result) -> tuple[np.ndarray, np.ndarray]:
    """(sorted subset names, each row's index into them) of ``result``, kept per result."""
    arr = result.subset
    hit = _SUBSET_CODES.get(id(arr)) if isinstance(arr, np.ndarray) else None
    if hit is not None and hit[0]() is arr:
        return hit[1], hit[2]
    names, codes = np.unique(np.asarray(arr).astype(str), return_inverse=True)
    codes = codes.ravel()
    if isinstance(arr, np.ndarray):
        for k in [k for k, v in _SUBSET_CODES.items() if v[0]() is None]:
            del _SUBSET_CODES[k]
        _SUBSET_CODES[id(arr)] = (weakref.ref(arr), names, codes)
    return names, codes


def _kinds(result) -> dict[str, str]:
    """Subset -> kind: the result's own (read from the data), else by label only."""
    names, codes = _subset_codes(result)
    have = dict(getattr(result, "scenarios", {}) or {})
    out = {}
    for i, n in enumerate(names.tolist()):
        if n in have:
            out[n] = have[n]
        else:
            lab = np.asarray(result.y)[codes == i]
            out[n] = "normal" if (lab == 0).all() else "attack"
    return dict(sorted(out.items(), key=lambda kv: (_RANK.get(kv[1], 9), kv[0])))


def _rows_of(result, name: str) -> np.ndarray:
    """Boolean mask of ``result``'s rows in subset ``name``."""
    names, codes = _subset_codes(result)
    i = int(np.searchsorted(names, name))
    return codes == i if i < names.size and names[i] == name else np.zeros(codes.size, bool)


@dataclass(frozen=True)
class ScenarioRates:
    """Out-of-fold scores of one model split by scenario (subset), sorted for lookups.

    Attributes
    ----------
    model : str
    names : tuple of str
        Subsets, moving-car attack first, then parked, other attacks, normal.
    kinds : tuple of str
        ``"moving"``, ``"parked"``, ``"attack"`` or ``"normal"`` per subset.
    rows : numpy.ndarray of int
        Tested rows per subset.
    sorted_scores : tuple of numpy.ndarray
        Each subset's scores, ascending.
    threshold : float
        The model's own alarm threshold (0.5 for classifiers and rules).
    """

    model: str
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    rows: np.ndarray
    sorted_scores: tuple[np.ndarray, ...]
    threshold: float

    def flagged(self, T: float) -> np.ndarray:
        """Rows flagged (``score > T``) per subset."""
        T = threshold_value(T)
        return np.array(
            [s.size - np.searchsorted(s, T, side="right") for s in self.sorted_scores],
            dtype=np.int64,
        )

    def at(self, T: float | None = None) -> list[dict[str, Any]]:
        """Per subset: ``subset``, ``kind``, ``rows``, ``flagged``, ``share`` at ``T``."""
        T = self.threshold if T is None else T
        f = self.flagged(T)
        return [
            {
                "subset": n,
                "kind": k,
                "rows": int(r),
                "flagged": int(c),
                "share": float(c / r) if r else math.nan,
            }
            for n, k, r, c in zip(self.names, self.kinds, self.rows, f, strict=True)
        ]

    def on_grid(self, thresholds: Any) -> np.ndarray:
        """Rows flagged per subset at every threshold of a grid, shape (subsets, thresholds)."""
        g = np.asarray(thresholds, dtype=float).ravel()
        if g.size == 0 or not np.isfinite(g).all():
            raise AVPDataError("the threshold grid must be finite and not empty", "scenarios")
        return np.stack([s.size - np.searchsorted(s, g, side="right") for s in self.sorted_scores])


def scenario_rates(result, key: str) -> ScenarioRates:
    """Split ``key``'s out-of-fold scores by scenario (see :class:`ScenarioRates`).

    Parameters
    ----------
    result : avpviz.evaluate.CVResult
    key : str
        A model of ``result``.
    """
    if key not in result.scores:
        raise AVPDataError(
            f"model '{key}' is not in this result ({', '.join(result.models)})", "scenarios"
        )
    s = np.asarray(result.scores[key], dtype=float)
    kinds = _kinds(result)
    tested = np.isfinite(s)
    sorted_scores = tuple(np.sort(s[tested & _rows_of(result, n)]) for n in kinds)
    return ScenarioRates(
        model=key,
        names=tuple(kinds),
        kinds=tuple(kinds.values()),
        rows=np.array([x.size for x in sorted_scores], dtype=np.int64),
        sorted_scores=sorted_scores,
        threshold=float(result.thresholds.get(key, 0.5)),
    )


def scenario_episodes(result, key: str, T: float | None = None) -> dict[str, dict] | None:
    """Laser episodes detected per attack subset at ``T``, with the delays [s].

    An episode is a laser-on stretch (:func:`avpviz.events.episodes`); it is
    detected when a row inside it is flagged (raw alarms, no filter). Needs
    laser truth on every row (simulated subsets only): None otherwise.

    Returns
    -------
    dict or None
        Subset -> ``{"episodes", "detected", "delay_median_s", "delay_max_s"}``.
    """
    if result.laser is None or (np.asarray(result.laser) < 0).any():
        return None
    s = np.asarray(result.scores[key], dtype=float)
    if not np.isfinite(s).all():
        return None
    T = float(result.thresholds.get(key, 0.5)) if T is None else threshold_value(T)
    ev = events.event_metrics(result.t, result.y, s, T, laser=result.laser, run=result.run)
    names, codes = _subset_codes(result)
    out: dict[str, dict] = {}
    for n, kind in _kinds(result).items():
        if kind == "normal":
            continue
        eps = [p for p in ev["per_episode"] if names[codes[p["start_idx"]]] == n]
        d = np.array([p["delay_s"] for p in eps if p["detected"]])
        out[n] = {
            "episodes": len(eps),
            "detected": int(d.size),
            "delay_median_s": float(np.median(d)) if d.size else math.nan,
            "delay_max_s": float(d.max()) if d.size else math.nan,
        }
    return out


def scenario_summary(result, key: str, T: float | None = None) -> list[dict[str, Any]]:
    """:meth:`ScenarioRates.at` with the episodes of :func:`scenario_episodes` merged in."""
    rows = scenario_rates(result, key).at(T)
    eps = scenario_episodes(result, key, T)
    for r in rows:
        e = None if eps is None else eps.get(r["subset"])
        r["episodes"] = None if e is None else e["episodes"]
        r["detected"] = None if e is None else e["detected"]
        r["delay_median_s"] = math.nan if e is None else e["delay_median_s"]
    return rows


def format_scenarios(rows: list[dict[str, Any]], title: str = "") -> str:
    """Lines of text of :func:`scenario_summary`, moving car first."""
    lines = [title] if title else []
    for r in rows:
        label = KIND_LABELS.get(r["kind"], r["kind"])
        share = "n/a" if not np.isfinite(r["share"]) else f"{r['share']:6.1%}"
        text = f"  {label} ({r['subset']}): {share} of {r['rows']:,} rows flagged"
        if r.get("episodes"):
            text += f"; {r['detected']}/{r['episodes']} laser episodes detected"
            if r["detected"]:
                text += f", median delay {r['delay_median_s'] * 1e3:.0f} ms"
        lines.append(text)
    return "\n".join(lines)


def _gap(rows: list[dict[str, Any]], kind: str) -> tuple[float, float, str] | None:
    """(share of ``kind`` attack rows flagged, share of normal rows flagged, subsets)."""
    att = [r for r in rows if r["kind"] == kind]
    nor = [r for r in rows if r["kind"] == "normal"]
    if not att or not nor:
        return None
    a_rows, a_flag = sum(r["rows"] for r in att), sum(r["flagged"] for r in att)
    n_rows, n_flag = sum(r["rows"] for r in nor), sum(r["flagged"] for r in nor)
    if not a_rows or not n_rows:
        return None
    return a_flag / a_rows, n_flag / n_rows, ", ".join(r["subset"] for r in att)


def best_for(result, keys: list[str], kind: str = "moving") -> tuple[str, float, float] | None:
    """The model of ``keys`` that best separates ``kind`` attack rows from normal rows.

    At each model's own threshold: the largest share of ``kind`` attack rows
    flagged minus the share of normal rows flagged (ties: the first key).

    Returns
    -------
    (key, attack share flagged, normal share flagged) or None
        None when the result has no ``kind`` attack subset or no normal rows.
    """
    best = None
    for k in keys:
        g = _gap(scenario_rates(result, k).at(), kind)
        if g is None:
            return None
        if best is None or g[0] - g[1] > best[1] - best[2]:
            best = (k, g[0], g[1])
    return best
