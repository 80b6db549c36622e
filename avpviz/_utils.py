"""Private helpers shared by several modules (in the spirit of ``sklearn.utils``).

Not part of the public API: names here may change without notice. Each helper
had two or more copies before; every module now calls the one here, so a fix
lands everywhere. Depends on numpy and :mod:`avpviz.errors` only (layer 0).
"""

from __future__ import annotations

import functools
import math
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from avpviz.errors import AVPDataError

# --------------------------------------------------------------------------- metric names

#: Per-fold metrics, in table order (the paper's Table III rows).
METRICS: tuple[str, ...] = ("precision", "recall", "f1", "accuracy", "roc_auc", "pr_auc")

#: Display label of each metric (the app's sentence case; Table III keeps the paper's "F1 Score").
METRIC_LABELS: dict[str, str] = {
    "precision": "Precision",
    "recall": "Recall",
    "f1": "F1 score",
    "accuracy": "Accuracy",
    "roc_auc": "ROC AUC",
    "pr_auc": "PR AUC",
}

# --------------------------------------------------------------------------- arithmetic


def div_scalar(a: float, b: float) -> float:
    """``a / b``, NaN when ``b`` is 0 (a rate with nothing to count)."""
    return a / b if b else math.nan


def div_array(a: Any, b: Any) -> np.ndarray:
    """Element-wise ``a / b`` [float64], NaN where ``b`` is 0."""
    a = np.asarray(a, dtype=np.float64)
    b = np.broadcast_to(np.asarray(b, dtype=np.float64), a.shape)
    return np.divide(a, b, out=np.full(a.shape, np.nan), where=b != 0)


def precision_recall_f1(
    tp: Any, fp: Any, fn: Any, div: Callable[[Any, Any], Any] = div_scalar
) -> tuple[Any, Any, Any]:
    """Precision ``TP / (TP + FP)``, recall ``TP / (TP + FN)``, F1 ``2 TP / (2 TP + FP + FN)``.

    Parameters
    ----------
    tp, fp, fn : int or ndarray
        Counts of true positives, false positives and false negatives [samples].
    div : callable
        ``div(a, b)``, NaN where ``b`` is 0: :func:`div_scalar` for counts,
        :func:`div_array` for arrays of counts.

    Returns
    -------
    precision, recall, f1 : float or ndarray [-]
        NaN where the denominator is 0 (precision when nothing is flagged).
    """
    return div(tp, tp + fp), div(tp, tp + fn), div(2 * tp, 2 * tp + fp + fn)


# --------------------------------------------------------------------------- runs


def run_starts(run: np.ndarray) -> np.ndarray:
    """For each sample, the index of the first sample of its run (contiguous equal ids) [int64]."""
    n = run.size
    new = np.ones(n, dtype=bool)
    new[1:] = run[1:] != run[:-1]
    return np.maximum.accumulate(np.where(new, np.arange(n), 0))


def run_ends(run: np.ndarray) -> np.ndarray:
    """For each sample, the index of the last sample of its run [int64]."""
    n = run.size
    last = np.ones(n, dtype=bool)
    last[:-1] = run[1:] != run[:-1]
    return np.minimum.accumulate(np.where(last, np.arange(n), n - 1)[::-1])[::-1]


# --------------------------------------------------------------------------- validation


def as_1d(x: Any, name: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != 1:
        raise AVPDataError(f"{name} must be one-dimensional; got shape {arr.shape}")
    return arr


def as_binary(x: Any, name: str) -> np.ndarray:
    """0/1 (or bool) array-like -> int8 array, or AVPDataError."""
    arr = as_1d(x, name)
    if arr.dtype == bool:
        return arr.astype(np.int8)
    try:
        values = arr.astype(np.float64)
    except (TypeError, ValueError):
        raise AVPDataError(f"{name} must be 0 or 1; got non-numeric values") from None
    bad = ~((values == 0) | (values == 1))  # NaN is bad too
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise AVPDataError(
            f"{name} must be 0 or 1; {int(bad.sum())} other values (first {py_scalar(arr[i])!r} at index {i})"
        )
    return values.astype(np.int8)


def as_finite(x: Any, name: str) -> np.ndarray:
    arr = as_1d(x, name)
    try:
        values = arr.astype(np.float64)
    except (TypeError, ValueError):
        raise AVPDataError(f"{name} must be numeric") from None
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise AVPDataError(
            f"{name} must be finite; {int(bad.sum())} NaN/inf values (first at index {i})"
        )
    return values


def check_len(n: int, **arrays: np.ndarray) -> None:
    for name, arr in arrays.items():
        if len(arr) != n:
            raise AVPDataError(
                f"{name} has {len(arr)} values but labels has {n}; lengths must match"
            )


def labels_scores(labels: Any, scores: Any) -> tuple[np.ndarray, np.ndarray]:
    y = as_binary(labels, "labels")
    s = as_finite(scores, "scores")
    check_len(len(y), scores=s)
    if len(y) == 0:
        raise AVPDataError("labels and scores are empty; need at least one sample")
    return y, s


def threshold_value(T: Any, name: str = "T") -> float:
    try:
        value = float(T)
    except (TypeError, ValueError):
        raise AVPDataError(f"{name} must be a number; got {T!r}") from None
    if math.isnan(value):
        raise AVPDataError(f"{name} must not be NaN")
    return value


def positive_int(x: Any, name: str, minimum: int = 1) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer):
        raise AVPDataError(f"{name} must be an integer; got {x!r}")
    if x < minimum:
        raise AVPDataError(f"{name} must be >= {minimum}; got {x}")
    return int(x)


def py_scalar(v: Any) -> Any:
    """A numpy scalar as the Python number (for messages and JSON)."""
    return v.item() if isinstance(v, np.generic) else v


# --------------------------------------------------------------------------- JSON


def json_clean(obj: Any) -> Any:
    """NaN/inf -> None, numpy scalars -> Python, keys -> str, recursively (standard JSON)."""
    if isinstance(obj, dict):
        return {str(k): json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def json_unclean(obj: Any) -> Any:
    """None -> NaN inside metric dicts (inverse of :func:`json_clean` for numbers)."""
    if isinstance(obj, dict):
        return {k: json_unclean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_unclean(v) for v in obj]
    return math.nan if obj is None else obj


def files_stamp(paths) -> tuple:
    """(path, size, mtime [ns], inode) of each file, sorted: equal while no file changed.

    A missing file reads ``(path, None)``. What the readers that keep what they read
    (:func:`avpviz.dataset.bundled_dataset`, :func:`avpviz.store.shipped_results`)
    compare before using their copy.
    """
    import os

    out: list[tuple] = []
    for path in sorted(str(p) for p in paths):
        try:
            st = os.stat(path)
        except OSError:
            out.append((path, None))
            continue
        out.append((path, st.st_size, st.st_mtime_ns, st.st_ino))
    return tuple(out)


# --------------------------------------------------------------------------- memo

#: Argument kinds a memo key holds by value; anything else (arrays, frames, results,
#: datasets) is held by identity.
_BY_VALUE = (str, int, float, bool, bytes, type(None))


def _identity_key(obj: Any, held: list) -> Any:
    """A hashable key of ``obj``: scalars by value, containers item by item, other
    objects by identity (appended to ``held``). None when an object cannot be weakly
    referenced (then the call is not memoized)."""
    if isinstance(obj, _BY_VALUE):
        return (type(obj).__name__, obj)
    if isinstance(obj, (tuple, list)):
        items = [_identity_key(o, held) for o in obj]
        return None if None in items else (type(obj).__name__, *items)
    if isinstance(obj, dict):
        pairs = [(_identity_key(k, held), _identity_key(v, held)) for k, v in obj.items()]
        return None if any(None in p for p in pairs) else ("dict", *pairs)
    try:
        weakref.ref(obj)
    except TypeError:
        return None
    held.append(obj)
    return ("id", id(obj))


def memo_on_identity(maxsize: int = 32) -> Callable:
    """Memoize a pure function on the identity of its array, frame and result arguments.

    For functions of inputs that are never changed in place (the app's datasets and
    cross-validation results): a call with the same objects (scalars and containers
    compared by value) returns the result computed before, the same object, which
    callers must not change. The server's fork parent computes the default page's once
    and every kernel forked from it finds them (:mod:`avpviz.ui.warm`). Entries hold
    their objects weakly: an object gone (an upload replaced) is never matched by a new
    one that got its ``id``, and is not kept alive. ``fn.__wrapped__`` computes anew.
    """

    def decorate(fn: Callable) -> Callable:
        memo: OrderedDict = OrderedDict()
        lock = threading.Lock()  # a kernel's training thread may call it too

        @functools.wraps(fn)
        def memoized(*args: Any, **kwargs: Any) -> Any:
            held: list = []
            key = _identity_key((args, kwargs), held)
            if key is None:
                return fn(*args, **kwargs)
            with lock:
                hit = memo.get(key)
                if hit is not None and all(ref() is not None for ref in hit[0]):
                    memo.move_to_end(key)
                    return hit[1]
            out = fn(*args, **kwargs)  # outside the lock: it may call other memoized ones
            with lock:
                memo[key] = ([weakref.ref(o) for o in held], out)
                while len(memo) > maxsize:
                    memo.popitem(last=False)
            return out

        return memoized

    return decorate
