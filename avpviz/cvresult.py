"""One cross-validation run's results: :class:`CVResult`, its summary, merging two.

A plain record of out-of-fold scores, folds, per-fold metrics and timings, shared by
:mod:`avpviz.evaluate` (which makes it), :mod:`avpviz.store` (which saves and reads it) and
the panels. It imports neither, so the two can import it without a circle.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from avpviz import _utils
from avpviz import catalog as _catalog
from avpviz.errors import AVPDataError

__all__ = ["CVResult", "merge_results", "summarize"]

#: Folds of every scheme (the paper's 5-fold cross-validation).
N_SPLITS = 5

#: Metrics per fold, in table order.
METRICS: tuple[str, ...] = _utils.METRICS


def summarize(per_fold: list[dict]) -> dict:
    out = {}
    for m in METRICS:
        v = np.array([f[m] for f in per_fold], dtype=float)
        v = v[np.isfinite(v)]
        out[m] = {
            "mean": float(v.mean()) if v.size else math.nan,
            "std": float(v.std(ddof=1)) if v.size > 1 else (0.0 if v.size else math.nan),
        }
    return out


# --------------------------------------------------------------------------- result


@dataclass
class CVResult:
    """Out-of-fold results of one cross-validation run.

    Attributes
    ----------
    scheme, feature_set : str
    seed : int
    models : list of str
        Model keys, in the order run.
    y, run, subset, t : numpy.ndarray, shape (n,)
        Labels, run ids, subset names, timestamps [s].
    laser : numpy.ndarray or None
        Per-row laser ground truth (simulated data; -1 on rows of subsets
        without it), else None.
    fold : numpy.ndarray of int
        Test fold of each sample (-1: never tested).
    scores : mapping of str -> numpy.ndarray
        Out-of-fold attack scores in [0, 1] per model (NaN where not tested): a dict,
        or for shipped results a :class:`avpviz.store.StoredScores`.
    per_fold : dict of str -> list of dict
        Metrics per fold (see :func:`fold_metrics`), with ``fit_seconds``,
        ``predict_seconds`` and ``n_train``, ``n_test``.
    summary : dict of str -> dict
        ``model -> metric -> {"mean", "std"}`` over folds (std with ddof 1).
    fit_seconds, predict_seconds : dict of str -> float
        Totals over folds [s] (as measured when first computed; cached entries
        keep the original figures).
    notes : dict of str -> str
        Honest label of each model's approximation ("" when exact).
    thresholds : dict of str -> float
        Alarm threshold behind precision, recall, F1 and accuracy.
    n_splits : int
    include_armed : bool
    gap : int
        Samples left out at block edges (blocked scheme) [samples].
    fingerprint : str
        Data fingerprint.
    cached : dict of str -> bool
        Whether each model came from the cache.
    feature_names : list of str
    exact : bool
    entries : dict of str -> str
        Cache entry name of each model.
    scenarios : dict of str -> str
        What each subset records (:func:`avpviz.dataset.scenario_kinds`:
        ``"moving"``, ``"parked"`` or ``"normal"``), moving first.
    drop_columns : tuple of str
        Paper columns left out of the features.
    """

    scheme: str
    feature_set: str
    seed: int
    models: list[str]
    y: np.ndarray
    run: np.ndarray
    subset: np.ndarray
    t: np.ndarray
    laser: np.ndarray | None
    fold: np.ndarray
    scores: Mapping[str, np.ndarray]
    per_fold: dict[str, list[dict]]
    summary: dict[str, dict]
    fit_seconds: dict[str, float]
    predict_seconds: dict[str, float]
    notes: dict[str, str]
    thresholds: dict[str, float] = field(default_factory=dict)
    n_splits: int = N_SPLITS
    include_armed: bool = True
    gap: int = 0
    fingerprint: str = ""
    cached: dict[str, bool] = field(default_factory=dict)
    feature_names: list[str] = field(default_factory=list)
    exact: bool = False
    entries: dict[str, str] = field(default_factory=dict)
    scenarios: dict[str, str] = field(default_factory=dict)
    drop_columns: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.y.size)

    def scores_frame(self) -> pd.DataFrame:
        """Out-of-fold scores with label, subset, run, t, fold (and laser) per sample."""
        cols = {
            "t": self.t,
            "subset": self.subset,
            "run": self.run,
            "label": self.y,
            "fold": self.fold,
        }
        if self.laser is not None:
            cols["laser"] = self.laser
        for m in self.models:
            cols[f"score_{m}"] = self.scores[m]
        return pd.DataFrame(cols)

    def to_json(self, scores: bool = False) -> dict:
        """JSON-serialisable dict of every figure (per-sample arrays only with ``scores``)."""
        out = {
            "scheme": self.scheme,
            "feature_set": self.feature_set,
            "seed": self.seed,
            "n_splits": self.n_splits,
            "include_armed": self.include_armed,
            "exact": self.exact,
            "gap": self.gap,
            "fingerprint": self.fingerprint,
            "n": self.n,
            "n_attack": int(np.sum(self.y == 1)),
            "feature_names": list(self.feature_names),
            "models": list(self.models),
            "model_names": {
                m: _catalog.MODELS[m].name for m in self.models if m in _catalog.MODELS
            },
            "notes": dict(self.notes),
            "thresholds": dict(self.thresholds),
            "summary": self.summary,
            "per_fold": self.per_fold,
            "fit_seconds": self.fit_seconds,
            "predict_seconds": self.predict_seconds,
            "cached": self.cached,
            "scenarios": dict(self.scenarios),
            "drop_columns": list(self.drop_columns),
        }
        if scores:
            out["arrays"] = {
                "y": self.y.tolist(),
                "run": self.run.tolist(),
                "subset": [str(s) for s in self.subset],
                "t": self.t.tolist(),
                "laser": None if self.laser is None else self.laser.tolist(),
                "fold": self.fold.tolist(),
                "scores": {
                    m: [None if not np.isfinite(v) else float(v) for v in s]
                    for m, s in self.scores.items()
                },
            }
        return _utils.json_clean(out)

    @classmethod
    def from_json(cls, d: dict) -> CVResult:
        """Inverse of ``to_json(scores=True)``."""
        try:
            a = d["arrays"]
            return cls(
                scheme=d["scheme"],
                feature_set=d["feature_set"],
                seed=int(d["seed"]),
                models=list(d["models"]),
                y=np.asarray(a["y"], dtype=np.int8),
                run=np.asarray(a["run"], dtype=np.int64),
                subset=np.asarray(a["subset"], dtype=object),
                t=np.asarray(a["t"], dtype=float),
                laser=None if a.get("laser") is None else np.asarray(a["laser"], dtype=np.int8),
                fold=np.asarray(a["fold"], dtype=np.int64),
                scores={
                    m: np.asarray([np.nan if v is None else v for v in s], dtype=float)
                    for m, s in a["scores"].items()
                },
                per_fold=d["per_fold"],
                summary=d["summary"],
                fit_seconds=d["fit_seconds"],
                predict_seconds=d["predict_seconds"],
                notes=d["notes"],
                thresholds=d.get("thresholds", {}),
                n_splits=int(d.get("n_splits", 5)),
                include_armed=bool(d.get("include_armed", True)),
                gap=int(d.get("gap", 0)),
                fingerprint=d.get("fingerprint", ""),
                cached=d.get("cached", {}),
                feature_names=d.get("feature_names", []),
                exact=bool(d.get("exact", False)),
                scenarios=dict(d.get("scenarios", {})),
                drop_columns=tuple(d.get("drop_columns", ())),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise AVPDataError(
                f"not a saved CV result (missing or bad entry {exc})", "cv"
            ) from None


#: The per-model fields of a :class:`CVResult` (dicts keyed by model).
_PER_MODEL_FIELDS: tuple[str, ...] = (
    "scores",
    "per_fold",
    "summary",
    "fit_seconds",
    "predict_seconds",
    "notes",
    "thresholds",
    "cached",
    "entries",
)


def merge_results(old: CVResult, new: CVResult) -> CVResult:
    """``old`` with the models of ``new`` added, or replaced where both have one.

    The caller checks that both come from the same data and folds; the set-up
    fields (scheme, folds, labels) are those of ``old``.
    """
    keys = list(dict.fromkeys([*old.models, *new.models]))
    merged: dict[str, Any] = {n: {**getattr(old, n), **getattr(new, n)} for n in _PER_MODEL_FIELDS}
    return dataclasses.replace(old, models=keys, **merged)


def select_models(result: CVResult, keys: list[str]) -> CVResult:
    """``result`` with only the models ``keys`` (each one of ``result.models``), in that order."""
    missing = [k for k in keys if k not in result.models]
    if missing:
        raise KeyError(f"not in this result: {', '.join(missing)}")
    picked: dict[str, Any] = {
        n: {k: getattr(result, n)[k] for k in keys if k in getattr(result, n)}
        for n in _PER_MODEL_FIELDS
    }
    return dataclasses.replace(result, models=list(keys), **picked)
