"""Cross-validation of the classifiers: out-of-fold scores, metrics, timings, cache.

Two schemes (:data:`CV_SCHEMES`):

``"stratified"``
    The paper's protocol (Experiment 2): stratified 5-fold cross-validation
    over all samples, shuffled with a seed. At 600 Hz neighbouring samples are
    near copies, so almost every test sample has a twin a millisecond away in
    the training folds: the scores measure memory more than detection.
``"blocked"``
    Contiguous blocks: the samples of each class, in time order, are cut into
    ``n_splits`` equal contiguous blocks (so every fold holds a fifth of each
    class: label-stratified) and the blocks are dealt to folds with a seed.
    Training drops every sample within ``gap`` samples of a test sample of the
    same run (``gap`` = the feature window, at least :data:`MIN_GAP`), so no training
    sample's features overlap a test sample's, and the two sides of a gap never sit
    in train and test.

:func:`cross_validate` returns a :class:`CVResult`: out-of-fold attack scores
per model, the fold of each sample, per-fold and mean +/- std metrics
(precision, recall, F1 and accuracy of the attack class at the model's
threshold, ROC AUC, PR AUC), fit and predict seconds. Results are cached on
disk per model, keyed by the data's fingerprint, the feature set, the model and
its parameters, the scheme, the number of folds and the seed; a repeat is
instant and adding a model reuses the others. Precomputed results for the
bundled dataset ship in ``data/results/`` and are used as a read-only cache.

Scores are stored on a grid of 1/65535 (16 bits); metrics are computed on the
stored scores, so a cached and a fresh result agree exactly.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sklearn.metrics import average_precision_score, roc_auc_score
from sklearn.model_selection import StratifiedKFold
from threadpoolctl import threadpool_limits

from avpviz import models as _models
from avpviz.dataset import Dataset, segment_runs
from avpviz.errors import AVPDataError
from avpviz.features import FEATURE_SETS, WINDOWS, build_features

__all__ = [
    "CACHE_VERSION",
    "CV_SCHEMES",
    "DETECTOR_THRESHOLD",
    "METRICS",
    "CVResult",
    "default_cache_dir",
    "cross_validate",
    "fold_metrics",
    "make_splits",
    "shipped_dir",
    "shipped_results",
    "table_iii",
]

#: Cross-validation schemes accepted by :func:`make_splits` and :func:`cross_validate`.
CV_SCHEMES: tuple[str, ...] = ("stratified", "blocked")

#: Metrics per fold, in table order.
METRICS: tuple[str, ...] = ("precision", "recall", "f1", "accuracy", "roc_auc", "pr_auc")

_METRIC_LABELS = {
    "precision": "Precision",
    "recall": "Recall",
    "f1": "F1 Score",
    "accuracy": "Accuracy",
    "roc_auc": "ROC AUC",
    "pr_auc": "PR AUC",
}

#: Alarm threshold of the supervised classifiers (class with the larger probability).
CLASSIFIER_THRESHOLD = 0.5
#: Alarm threshold of the normal-only detectors, ``T = 1 - a`` for a target
#: false-alarm rate ``a`` of 1 % on normal data.
DETECTOR_THRESHOLD = 0.99

#: Bumped whenever features, models or metrics change what a cached entry holds.
CACHE_VERSION = "2"

#: Smallest blocked-CV gap [samples], even for features without a window: 0.1 s at
#: 600 Hz, longer than the held steering (8.4 ms) and distance (10 ms) values, so one
#: held reading never sits on both sides of a block edge.
MIN_GAP = 60

_Q = 65535.0  # score grid


# --------------------------------------------------------------------------- splits


def _starts_ends(run: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = run.size
    new = np.ones(n, dtype=bool)
    new[1:] = run[1:] != run[:-1]
    starts = np.maximum.accumulate(np.where(new, np.arange(n), 0))
    last = np.ones(n, dtype=bool)
    last[:-1] = run[1:] != run[:-1]
    ends = np.minimum.accumulate(np.where(last, np.arange(n), n - 1)[::-1])[::-1]
    return starts, ends


def _near(mask: np.ndarray, run: np.ndarray, gap: int) -> np.ndarray:
    """Samples within ``gap`` samples of a ``mask`` sample of the same run (mask included)."""
    if gap <= 0:
        return mask.copy()
    starts, ends = _starts_ends(run)
    c = np.concatenate([[0], np.cumsum(mask)])
    i = np.arange(mask.size)
    lo = np.maximum(i - gap, starts)
    hi = np.minimum(i + gap, ends)
    return (c[hi + 1] - c[lo]) > 0


def _check_classes(y: np.ndarray, n_splits: int) -> np.ndarray:
    classes, counts = np.unique(y, return_counts=True)
    if classes.size < 2:
        raise AVPDataError(
            "cross-validation needs normal and attack samples; found only "
            + ("attack" if classes.size and classes[0] == 1 else "normal"),
            "cv",
        )
    if counts.min() < n_splits:
        c = int(classes[np.argmin(counts)])
        raise AVPDataError(
            f"only {int(counts.min())} {'attack' if c == 1 else 'normal'} samples "
            f"for {n_splits} folds",
            "cv",
        )
    return classes


def make_splits(
    y: Any,
    run: Any,
    scheme: str,
    n_splits: int = 5,
    seed: int = 0,
    gap: int = 0,
    blocks_per_fold: int = 1,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Train/test index pairs of a cross-validation scheme.

    Parameters
    ----------
    y : array_like of int, shape (n,)
        Labels (0 normal, 1 attack).
    run : array_like of int, shape (n,)
        Contiguous segment id of each sample (samples in time order within a run).
    scheme : {"stratified", "blocked"}
        See the module docstring.
    n_splits : int
        Number of folds, at least 2.
    seed : int
        Seed of the shuffle (stratified) or of the dealing of blocks (blocked).
    gap : int
        Blocked only: training leaves out samples within ``gap`` samples of a test
        sample of the same run [samples].
    blocks_per_fold : int
        Blocked only: contiguous blocks per class in each fold.

    Returns
    -------
    list of (train_idx, test_idx)
        Sorted integer indices; the test sets partition ``range(n)``.

    Raises
    ------
    AVPDataError
        Unknown scheme, bad sizes, or a class with fewer samples than blocks.
    """
    if scheme not in CV_SCHEMES:
        raise AVPDataError(
            f"cv scheme must be one of {', '.join(CV_SCHEMES)}, not {scheme!r}", "cv"
        )
    y = np.asarray(y)
    run = np.asarray(run)
    if y.ndim != 1 or run.shape != y.shape:
        raise AVPDataError(
            f"y and run must be 1-D arrays of the same length, got {y.shape} and {run.shape}", "cv"
        )
    n_splits, gap, blocks_per_fold = int(n_splits), int(gap), int(blocks_per_fold)
    if n_splits < 2:
        raise AVPDataError(f"n_splits must be at least 2, got {n_splits}", "cv")
    if gap < 0:
        raise AVPDataError(f"gap must be 0 or more samples, got {gap}", "cv")
    if blocks_per_fold < 1:
        raise AVPDataError(f"blocks_per_fold must be at least 1, got {blocks_per_fold}", "cv")
    classes = _check_classes(y, n_splits)
    n = y.size
    if scheme == "stratified":
        skf = StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=seed)
        return [(tr, te) for tr, te in skf.split(np.zeros((n, 1)), y)]

    rng = np.random.default_rng(seed)
    fold = np.full(n, -1)
    m = n_splits * blocks_per_fold
    for c in classes:
        idx = np.flatnonzero(y == c)
        if idx.size < m:
            raise AVPDataError(
                f"only {idx.size} {'attack' if c == 1 else 'normal'} samples for {m} blocks", "cv"
            )
        edges = np.linspace(0, idx.size, m + 1).round().astype(int)
        deal = rng.permutation(m) % n_splits
        for b in range(m):
            fold[idx[edges[b] : edges[b + 1]]] = deal[b]
    out = []
    for k in range(n_splits):
        test = fold == k
        train = ~_near(test, run, gap)
        out.append((np.flatnonzero(train), np.flatnonzero(test)))
    return out


# --------------------------------------------------------------------------- metrics


def fold_metrics(
    y: np.ndarray, scores: np.ndarray, threshold: float = CLASSIFIER_THRESHOLD
) -> dict:
    """Attack-class metrics of one fold.

    A sample is flagged when ``score > threshold``. ``precision = TP / (TP + FP)``
    (NaN when nothing is flagged), ``recall = TP / (TP + FN)``,
    ``f1 = 2 TP / (2 TP + FP + FN)``, ``accuracy = (TP + TN) / n``, ROC AUC and PR
    AUC (average precision) of the scores (NaN when the fold has one class).
    """
    y = np.asarray(y).astype(int)
    s = np.asarray(scores, dtype=float)
    flag = s > threshold
    tp = int(np.sum(flag & (y == 1)))
    fp = int(np.sum(flag & (y == 0)))
    fn = int(np.sum(~flag & (y == 1)))
    tn = int(np.sum(~flag & (y == 0)))
    both = 0 < y.sum() < y.size
    return {
        "precision": tp / (tp + fp) if tp + fp else math.nan,
        "recall": tp / (tp + fn) if tp + fn else math.nan,
        "f1": 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else math.nan,
        "accuracy": (tp + tn) / y.size if y.size else math.nan,
        "roc_auc": float(roc_auc_score(y, s)) if both else math.nan,
        "pr_auc": float(average_precision_score(y, s)) if both else math.nan,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
    }


def _summary(per_fold: list[dict]) -> dict:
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
    scores : dict of str -> numpy.ndarray
        Out-of-fold attack scores in [0, 1] per model (NaN where not tested).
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
    scores: dict[str, np.ndarray]
    per_fold: dict[str, list[dict]]
    summary: dict[str, dict]
    fit_seconds: dict[str, float]
    predict_seconds: dict[str, float]
    notes: dict[str, str]
    thresholds: dict[str, float] = field(default_factory=dict)
    n_splits: int = 5
    include_armed: bool = True
    gap: int = 0
    fingerprint: str = ""
    cached: dict[str, bool] = field(default_factory=dict)
    feature_names: list[str] = field(default_factory=list)
    exact: bool = False
    entries: dict[str, str] = field(default_factory=dict)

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
            "model_names": {m: _models.MODELS[m].name for m in self.models if m in _models.MODELS},
            "notes": dict(self.notes),
            "thresholds": dict(self.thresholds),
            "summary": self.summary,
            "per_fold": self.per_fold,
            "fit_seconds": self.fit_seconds,
            "predict_seconds": self.predict_seconds,
            "cached": self.cached,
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
        return _clean(out)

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
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise AVPDataError(
                f"not a saved CV result (missing or bad entry {exc})", "cv"
            ) from None


def _clean(obj):
    """NaN/inf -> None, numpy scalars -> Python, recursively."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _unclean(obj):
    """None -> NaN inside metric dicts (inverse of :func:`_clean` for numbers)."""
    if isinstance(obj, dict):
        return {k: _unclean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unclean(v) for v in obj]
    return math.nan if obj is None else obj


# --------------------------------------------------------------------------- cache


def default_cache_dir() -> Path:
    """Default result cache: ``$AVPVIZ_CACHE/results`` or the user cache's ``results``."""
    from avpviz import fetch

    return Path(fetch.default_cache_dir()) / "results"


def shipped_dir() -> Path:
    """Folder of the precomputed results for the bundled dataset (``data/results``)."""
    from avpviz.dataset import data_dir

    return data_dir() / "results"


def _hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _entry_name(common: str, key: str, params: str) -> str:
    return f"{common}-{key}-{hashlib.sha256(params.encode()).hexdigest()[:10]}.npz"


def _fold_hash(fold: np.ndarray) -> str:
    return hashlib.sha256(np.asarray(fold, dtype=np.int8).tobytes()).hexdigest()[:16]


def _save_entry(path: Path, scores: np.ndarray, fold: np.ndarray, info: dict) -> None:
    # The folds are stored as a hash (checked on reading): the array would double
    # the size of an entry and is rebuilt from the labels and the seed anyway.
    info = {**info, "fold_hash": _fold_hash(fold)}
    q = np.where(np.isfinite(scores), np.round(np.clip(scores, 0, 1) * _Q), _Q + 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
    np.savez_compressed(
        tmp,
        scores=q.astype(np.uint32 if q.max(initial=0) > _Q else np.uint16),
        info=np.frombuffer(json.dumps(_clean(info)).encode(), dtype=np.uint8),
    )
    os.replace(tmp, path)  # atomic: a reader never sees half a file


def _load_entry(path: Path) -> tuple[np.ndarray, str, dict] | None:
    """Scores, fold hash and info of a stored entry (None when missing or damaged)."""
    try:
        with np.load(path) as z:
            q = z["scores"].astype(float)
            info = json.loads(z["info"].tobytes().decode())
        fold_hash = str(info.pop("fold_hash"))
    except (OSError, ValueError, KeyError, json.JSONDecodeError):
        return None  # a damaged entry is recomputed
    scores = np.where(q > _Q, np.nan, q / _Q)
    return scores, fold_hash, _unclean(info)


# --------------------------------------------------------------------------- run


def _frame_of(data: Dataset | pd.DataFrame) -> tuple[pd.DataFrame, str]:
    if isinstance(data, Dataset):
        data.check_trainable()
        return data.frame(), data.fingerprint()
    if isinstance(data, pd.DataFrame):
        if "label" not in data:
            raise AVPDataError("the frame has no 'label' column (0 normal, 1 attack)", "cv")
        frame = data
        if "run" not in frame:
            frame = frame.assign(run=segment_runs(frame["t"].to_numpy(float)))
        h = pd.util.hash_pandas_object(frame.drop(columns=["subset"], errors="ignore"), index=False)
        return frame, hashlib.sha256(h.to_numpy().tobytes()).hexdigest()[:16]
    raise AVPDataError(
        f"cross-validation needs a Dataset or DataFrame, got {type(data).__name__}", "cv"
    )


def _check_models(models: Iterable[str]) -> list[str]:
    if isinstance(models, str):
        models = [m for m in models.split(",") if m.strip()]
    keys = [m.strip() for m in models]
    if not keys:
        raise AVPDataError("no models chosen", "models")
    for k in keys:
        _models.describe_model(k)
    if len(set(keys)) != len(keys):
        raise AVPDataError(f"a model is listed twice: {','.join(keys)}", "models")
    return keys


def cross_validate(
    data: Dataset | pd.DataFrame,
    models: Iterable[str] = _models.PAPER_MODELS,
    feature_set: str = "paper",
    cv: str = "stratified",
    seed: int = 0,
    n_splits: int = 5,
    include_armed: bool = True,
    progress: Callable[[str, int, int], Any] | None = None,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    exact: bool = False,
    windows: tuple[int, int] = WINDOWS,
    use_shipped: bool = True,
    n_jobs: int | None = None,
) -> CVResult:
    """Cross-validate models on a dataset and collect out-of-fold scores and metrics.

    Parameters
    ----------
    data : Dataset or pandas.DataFrame
        A :class:`~avpviz.dataset.Dataset`, or a frame with canonical columns,
        ``label`` and (optionally) ``run`` and ``subset``.
    models : iterable of str
        Registry keys (:data:`avpviz.models.MODELS`). Normal-only detectors
        train on the normal samples of each training fold.
    feature_set : {"paper", "physics", "all"}
    cv : {"stratified", "blocked"}
    seed : int
        Seed of the folds and of every model.
    n_splits : int
    include_armed : bool
        Keep ``ArmDisarm`` in the paper columns.
    progress : callable, optional
        ``progress(model, fold, n_folds)`` before each fit, and once per model
        with ``fold == n_folds`` when it is done (cached models: only that call).
    cache : bool
        Read and write the on-disk cache.
    cache_dir : path, optional
        Default :func:`default_cache_dir`.
    exact : bool
        The libraries' exact estimators instead of the fast variants.
    windows : (int, int)
        Feature windows (see :func:`avpviz.features.build_features`).
    use_shipped : bool
        Also read entries from :func:`shipped_dir` (read-only).
    n_jobs : int, optional
        Folds fitted side by side (threads) for single-threaded models; default
        the number of CPUs, at most 2. With ``n_jobs > 1``, ``progress`` reports
        the number of folds done so far instead of the fold about to start.

    Returns
    -------
    CVResult
    """
    if cv not in CV_SCHEMES:
        raise AVPDataError(f"cv scheme must be one of {', '.join(CV_SCHEMES)}, not {cv!r}", "cv")
    if feature_set not in FEATURE_SETS:
        raise AVPDataError(
            f"feature set must be one of {', '.join(FEATURE_SETS)}, not {feature_set!r}", "features"
        )
    keys = _check_models(models)
    seed, n_splits = int(seed), int(n_splits)
    jobs = min(2, os.cpu_count() or 1) if n_jobs is None else max(1, int(n_jobs))
    frame, fingerprint = _frame_of(data)
    y = frame["label"].to_numpy().astype(np.int8)
    run = frame["run"].to_numpy().astype(np.int64)
    feats = build_features(frame, feature_set, include_armed=include_armed, windows=windows)
    gap = max(feats.window, MIN_GAP) if cv == "blocked" else 0
    splits = make_splits(y, run, cv, n_splits=n_splits, seed=seed, gap=gap)
    fold = np.full(y.size, -1, dtype=np.int64)
    for k, (_, te) in enumerate(splits):
        fold[te] = k

    common = _hash(
        {
            "v": CACHE_VERSION,
            "data": fingerprint,
            "features": feature_set,
            "armed": bool(include_armed),
            "windows": list(windows) if feature_set != "paper" else None,
            "cv": cv,
            "gap": gap,
            "seed": seed,
            "n_splits": n_splits,
        }
    )
    where = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    readers = [where] + ([shipped_dir()] if use_shipped else [])

    X = feats.X
    result_scores, per_fold, fit_s, pred_s, notes, thr, cached = {}, {}, {}, {}, {}, {}, {}
    entries: dict[str, str] = {}
    for key in keys:
        spec = _models.MODELS[key]
        proto = _models.make_model(key, seed=seed, exact=exact)
        name = _entry_name(common, key, _models.model_params(proto))
        entries[key] = name
        thr[key] = DETECTOR_THRESHOLD if spec.normal_only else CLASSIFIER_THRESHOLD
        notes[key] = "" if (exact or spec.exact) and not spec.normal_only else spec.note
        if exact and spec.normal_only:
            notes[key] = "trained on normal samples only"
        hit = None
        if cache:
            for d in readers:
                hit = _load_entry(d / name)
                if hit is not None and hit[1] == _fold_hash(fold) and hit[0].size == y.size:
                    break
                hit = None
        if hit is not None:
            scores, _, info = hit
            per_fold[key] = info["per_fold"]
            fit_s[key] = float(info["fit_seconds"])
            pred_s[key] = float(info["predict_seconds"])
            result_scores[key] = scores
            cached[key] = True
            if progress is not None:
                progress(key, n_splits, n_splits)
            continue

        scores = np.full(y.size, np.nan)

        def run_fold(k: int, key=key, spec=spec) -> tuple[np.ndarray, dict]:
            tr, te = splits[k]
            model = _models.make_model(key, seed=seed, exact=exact)
            t0 = time.perf_counter()
            if spec.normal_only:
                model.fit(X[tr[y[tr] == 0]], feature_names=feats.names)
            else:
                model.fit(X[tr], y[tr])
            t1 = time.perf_counter()
            s = _models.attack_scores(model, X[te])
            t2 = time.perf_counter()
            s = np.round(np.clip(s, 0.0, 1.0) * _Q) / _Q
            m = fold_metrics(y[te], s, thr[key])
            m.update(
                fit_seconds=t1 - t0,
                predict_seconds=t2 - t1,
                n_train=int(tr.size),
                n_test=int(te.size),
            )
            return s, m

        # Models that use their own threads (forest, neighbours) run fold by fold; the
        # single-threaded ones fit their folds side by side in threads (numpy, libsvm,
        # liblinear and the SGD solvers release the GIL). Results do not depend on it.
        workers = 1 if key in _models.MULTITHREADED else jobs
        done: list[tuple[np.ndarray, dict] | None] = [None] * n_splits
        # One BLAS thread: on a shared or 1-CPU machine idle BLAS threads spin-wait
        # (measured here: an MLP fit 30x slower with two BLAS threads under load).
        # Convergence warnings of capped iterations are expected and labelled in the note.
        with warnings.catch_warnings(), threadpool_limits(limits=1, user_api="blas"):
            warnings.simplefilter("ignore")
            if workers == 1:
                for k in range(n_splits):
                    if progress is not None:
                        progress(key, k, n_splits)
                    done[k] = run_fold(k)
            else:
                if progress is not None:
                    progress(key, 0, n_splits)
                with ThreadPoolExecutor(max_workers=workers) as pool:
                    futures = {pool.submit(run_fold, k): k for k in range(n_splits)}
                    for i, fut in enumerate(as_completed(futures), start=1):
                        done[futures[fut]] = fut.result()
                        if progress is not None and i < n_splits:
                            progress(key, i, n_splits)
        folds_info: list[dict] = []
        for k, (_, te) in enumerate(splits):
            s_k, m_k = done[k]
            scores[te] = s_k
            folds_info.append(m_k)
        per_fold[key] = folds_info
        fit_s[key] = float(sum(f["fit_seconds"] for f in folds_info))
        pred_s[key] = float(sum(f["predict_seconds"] for f in folds_info))
        result_scores[key] = scores
        cached[key] = False
        if cache:
            try:
                _save_entry(
                    where / name,
                    scores,
                    fold,
                    {
                        "per_fold": folds_info,
                        "fit_seconds": fit_s[key],
                        "predict_seconds": pred_s[key],
                        "model": key,
                        "params": _models.model_params(proto),
                    },
                )
            except OSError:
                pass  # a read-only cache only costs the next run its time
        if progress is not None:
            progress(key, n_splits, n_splits)

    subset = (
        frame["subset"].astype(str).to_numpy(dtype=object)
        if "subset" in frame
        else np.full(y.size, "data", dtype=object)
    )
    # Laser truth where a subset has it (simulated), -1 where it is unknown (real files).
    laser = frame["laser"].fillna(-1).to_numpy() if "laser" in frame else None
    return CVResult(
        scheme=cv,
        feature_set=feature_set,
        seed=seed,
        models=keys,
        y=y,
        run=run,
        subset=subset,
        t=frame["t"].to_numpy(float),
        laser=None if laser is None else laser.astype(np.int8),
        fold=fold,
        scores=result_scores,
        per_fold=per_fold,
        summary={k: _summary(per_fold[k]) for k in keys},
        fit_seconds=fit_s,
        predict_seconds=pred_s,
        notes=notes,
        thresholds=thr,
        n_splits=n_splits,
        include_armed=bool(include_armed),
        gap=gap,
        fingerprint=fingerprint,
        cached=cached,
        feature_names=list(feats.names),
        exact=bool(exact),
        entries=entries,
    )


# --------------------------------------------------------------------------- tables


def table_iii(result: CVResult, metrics: Iterable[str] = METRICS, std: bool = True) -> str:
    """The paper's Table III layout: metrics as rows, models as columns, mean +/- std.

    The best model of each row is marked with ``*``. Models with an approximation
    carry a footnote mark (``a``, ``b``, ...) explained under the table, and the
    normal-only detectors are labelled with their alarm threshold.

    Parameters
    ----------
    result : CVResult
    metrics : iterable of str
        Rows, from :data:`METRICS`.
    std : bool
        Show ``± std`` over folds.

    Returns
    -------
    str
        Plain text, no trailing newline.
    """
    metrics = list(metrics)
    for m in metrics:
        if m not in METRICS:
            raise AVPDataError(f"unknown metric '{m}'; choose from {', '.join(METRICS)}", "table")
    keys = list(result.models)
    marks, foot = {}, []
    for k in keys:
        note = result.notes.get(k, "")
        if note:
            mark = "abcdefghijklmnop"[len(foot)]
            marks[k] = mark
            foot.append(f"  {mark}) {k.upper()}: {note}")
    heads = [k.upper() + marks.get(k, "") for k in keys]
    cells: list[list[str]] = []
    for m in metrics:
        means = np.array([result.summary[k][m]["mean"] for k in keys], dtype=float)
        best = np.nanmax(means) if np.isfinite(means).any() else np.nan
        row = []
        for k, mu in zip(keys, means, strict=True):
            sd = result.summary[k][m]["std"]
            if not np.isfinite(mu):
                txt = "n/a"
            else:
                txt = f"{mu:.3f}" + (f" ± {sd:.3f}" if std and np.isfinite(sd) else "")
                txt += "*" if np.isfinite(best) and round(mu, 3) == round(best, 3) else " "
            row.append(txt)
        cells.append(row)
    label_w = max(len(_METRIC_LABELS[m]) for m in metrics)
    widths = [max(len(h), *(len(r[j]) for r in cells)) for j, h in enumerate(heads)]
    armed = "with" if result.include_armed else "without"
    title = (
        f"Table III: {result.scheme} {result.n_splits}-fold CV, '{result.feature_set}' features "
        f"({armed} ArmDisarm), seed {result.seed}, {result.n:,} samples"
        + (f", gap {result.gap} samples" if result.scheme == "blocked" else "")
    )
    lines = [title]
    lines.append(
        "Metrics".ljust(label_w)
        + " | "
        + " | ".join(h.rjust(w) for h, w in zip(heads, widths, strict=True))
    )
    lines.append("-" * len(lines[-1]))
    for m, row in zip(metrics, cells, strict=True):
        lines.append(
            _METRIC_LABELS[m].ljust(label_w)
            + " | "
            + " | ".join(c.rjust(w) for c, w in zip(row, widths, strict=True))
        )
    lines.append("* best in the row (mean over folds ± std).")
    det = [k.upper() for k in keys if _models.MODELS.get(k) and _models.MODELS[k].normal_only]
    if det:
        lines.append(
            f"Normal-only detectors ({', '.join(det)}) alarm at score > {DETECTOR_THRESHOLD:g} "
            "(1 % target false-alarm rate); classifiers at > 0.5."
        )
    if foot:
        lines.append("Approximations (fast defaults; exact variants selectable):")
        lines += foot
    return "\n".join(lines)


# --------------------------------------------------------------------------- shipped


def shipped_results(directory: str | os.PathLike | None = None) -> dict[str, CVResult]:
    """Precomputed results for the bundled dataset, ready for the app.

    Reads ``manifest.json`` and the entries it lists in ``data/results/``
    (written by ``python -m avpviz.reproduce --ship``). Keys are
    ``"<feature_set>/<scheme>"`` (e.g. ``"paper/stratified"``). Empty when
    nothing ships.
    """
    d = Path(directory) if directory is not None else shipped_dir()
    manifest = d / "manifest.json"
    if not manifest.is_file():
        return {}
    try:
        man = json.loads(manifest.read_text())
        meta_file = d / man["meta"]
        with np.load(meta_file, allow_pickle=False) as z:
            meta = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, json.JSONDecodeError):
        return {}
    names = np.asarray([str(s) for s in man["subset_names"]], dtype=object)
    base = {
        "y": meta["y"].astype(np.int8),
        "run": meta["run"].astype(np.int64),
        "subset": names[meta["subset"].astype(int)],
        "t": meta["t"].astype(float),
        "laser": meta["laser"].astype(np.int8) if "laser" in meta else None,
    }
    out: dict[str, CVResult] = {}
    for entry in man["results"]:
        scores, per_fold, fit_s, pred_s = {}, {}, {}, {}
        fold = meta.get(f"fold_{entry['feature_set']}_{entry['scheme']}")
        ok = fold is not None
        fold = None if fold is None else fold.astype(np.int64)
        for key, file in entry["files"].items():
            hit = _load_entry(d / file) if ok else None
            if hit is None or hit[1] != _fold_hash(fold):
                ok = False
                break
            scores[key], _, info = hit
            per_fold[key] = info["per_fold"]
            fit_s[key] = float(info["fit_seconds"])
            pred_s[key] = float(info["predict_seconds"])
        if not ok or fold is None:
            continue
        keys = list(entry["files"])
        out[f"{entry['feature_set']}/{entry['scheme']}"] = CVResult(
            scheme=entry["scheme"],
            feature_set=entry["feature_set"],
            seed=int(entry["seed"]),
            models=keys,
            fold=fold,
            scores=scores,
            per_fold=per_fold,
            summary={k: _summary(per_fold[k]) for k in keys},
            fit_seconds=fit_s,
            predict_seconds=pred_s,
            notes={k: entry["notes"].get(k, "") for k in keys},
            thresholds={k: float(v) for k, v in entry["thresholds"].items()},
            n_splits=int(entry["n_splits"]),
            include_armed=bool(entry["include_armed"]),
            gap=int(entry["gap"]),
            fingerprint=man["fingerprint"],
            cached={k: True for k in keys},
            feature_names=list(entry.get("feature_names", [])),
            **base,
        )
    return out
