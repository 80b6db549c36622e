"""The results store: the disk cache and the shipped results, one read/write API.

An *entry* is one model's out-of-fold scores for one cross-validation set-up:
a compressed ``.npz`` holding the scores on a 16-bit grid and a JSON ``info``
blob (per-fold metrics, seconds, the model's parameters, and a hash of the
test fold of every sample, checked on reading). Entries are named by
:func:`entry_name` from a key of everything that changes them (see
:func:`avpviz.evaluate.cv_key`), so a name is a cache key.

Two places hold entries:

- the **cache** (:func:`default_cache_dir`, ``$AVPVIZ_CACHE/results`` or the
  user cache), read and written by :func:`avpviz.evaluate.cross_validate`;
- the **shipped results** (:func:`shipped_dir`, ``data/results/`` in the
  package), read-only at run time, rebuilt by ``make results``
  (:func:`write_shipped`). A ``manifest.json`` lists the set-ups and names the
  fingerprint of the data they were computed on; :func:`shipped_results`
  returns nothing for data with another fingerprint, so results of old data are
  never shown beside new data.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from avpviz._utils import files_stamp, json_clean, json_unclean

__all__ = [
    "CACHE_VERSION",
    "SCORE_GRID",
    "Entry",
    "StoredScores",
    "default_cache_dir",
    "dequantize",
    "entry_name",
    "find_entry",
    "fold_hash",
    "hash_key",
    "load_entry",
    "save_entry",
    "shipped_dir",
    "shipped_results",
    "write_shipped",
]

#: Bumped whenever features, models, metrics, fold making or the row order change what an
#: entry holds (old entries are then never read).
CACHE_VERSION = "3"

#: Scores are stored as integers ``round(s * SCORE_GRID)`` (16 bits); NaN as ``SCORE_GRID + 1``.
SCORE_GRID = 65535.0


def default_cache_dir() -> Path:
    """Default result cache: ``$AVPVIZ_CACHE/results`` or the user cache's ``results``."""
    from avpviz import fetch

    return Path(fetch.default_cache_dir()) / "results"


def shipped_dir() -> Path:
    """Folder of the precomputed results for the bundled dataset (``data/results``)."""
    from avpviz.dataset import data_dir

    return data_dir() / "results"


def hash_key(obj: Any) -> str:
    """16 hex digits of the SHA-256 of ``obj`` as sorted JSON."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def entry_name(common: str, key: str, params: str) -> str:
    """File name of a model's entry: ``<set-up key>-<model>-<params hash>.npz``."""
    return f"{common}-{key}-{hashlib.sha256(params.encode()).hexdigest()[:10]}.npz"


def fold_hash(fold: np.ndarray) -> str:
    """Hash of the test fold of every sample (int8)."""
    return hashlib.sha256(np.asarray(fold, dtype=np.int8).tobytes()).hexdigest()[:16]


def save_entry(path: str | os.PathLike, scores: np.ndarray, fold: np.ndarray, info: dict) -> None:
    """Write one entry atomically (a reader never sees half a file).

    Parameters
    ----------
    path : path
    scores : numpy.ndarray of float, shape (n,)
        Scores in [0, 1], NaN where not tested.
    fold : numpy.ndarray of int, shape (n,)
        Test fold of each sample; stored as a hash (the array would double the
        size of an entry and is rebuilt from the labels and the seed anyway).
    info : dict
        JSON-serialisable details (per-fold metrics, seconds, parameters).
    """
    path = Path(path)
    info = {**info, "fold_hash": fold_hash(fold)}
    q = np.where(np.isfinite(scores), np.round(np.clip(scores, 0, 1) * SCORE_GRID), SCORE_GRID + 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
    np.savez_compressed(
        tmp,
        scores=q.astype(np.uint32 if q.max(initial=0) > SCORE_GRID else np.uint16),
        info=np.frombuffer(json.dumps(json_clean(info)).encode(), dtype=np.uint8),
    )
    os.replace(tmp, path)


class Entry(NamedTuple):
    """One stored entry: scores [0, 1] (NaN where a row was not scored), fold hash, info."""

    scores: np.ndarray
    fold_hash: str
    info: dict


def dequantize(q: np.ndarray) -> np.ndarray:
    """Scores [0, 1] from their stored integers: ``q / SCORE_GRID``, NaN where ``q > SCORE_GRID``."""
    q = q.astype(float)
    return np.where(q > SCORE_GRID, np.nan, q / SCORE_GRID)


def load_entry(path: str | os.PathLike, stored: bool = False) -> Entry | None:
    """Scores, fold hash and info of a stored entry (None when missing or damaged).

    With ``stored``, the scores are the stored integers (:func:`dequantize` makes them
    the scores).
    """
    try:
        with np.load(Path(path)) as z:
            q = z["scores"]
            info = json.loads(z["info"].tobytes().decode())
        fh = str(info.pop("fold_hash"))
    except (OSError, ValueError, KeyError, json.JSONDecodeError):
        return None  # a damaged entry is recomputed
    return Entry(q if stored else dequantize(q), fh, json_unclean(info))


class StoredScores(Mapping):
    """Scores per model, kept as stored (16-bit integers) until a model's are first read.

    The shipped results hold every set-up (8 of them, 12 models each): 68 MB as
    float64, 17 MB as stored. The server's fork parent reads them once and every
    kernel it forks counts them in its memory, while a page reads a handful (the
    shown set-up's models). A model's scores are made on first read, by
    :func:`dequantize` (the arrays :func:`load_entry` gives, bit for bit), and kept:
    the same array on every read, as a dict gives.
    """

    def __init__(self, stored: dict[str, np.ndarray]):
        self._stored = stored
        self._made: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        made = self._made.get(key)
        if made is None:
            made = self._made[key] = dequantize(self._stored[key])
        return made

    def __contains__(self, key: object) -> bool:  # without making the scores
        return key in self._stored

    def __iter__(self) -> Iterator[str]:
        return iter(self._stored)

    def __len__(self) -> int:
        return len(self._stored)

    def __repr__(self) -> str:
        return f"StoredScores({list(self._stored)})"


def find_entry(
    name: str, fold: np.ndarray, directories: list[Path], stored: bool = False
) -> tuple[np.ndarray, dict] | None:
    """The first stored entry ``name`` whose folds and length match ``fold``.

    Returns
    -------
    (scores, info) or None
        The scores as stored with ``stored`` (:func:`load_entry`).
    """
    want = fold_hash(fold)
    for d in directories:
        hit = load_entry(Path(d) / name, stored=stored)
        if hit is not None and hit.fold_hash == want and hit.scores.size == np.asarray(fold).size:
            return hit.scores, hit.info
    return None


# --------------------------------------------------------------------------- shipped


def shipped_results(
    directory: str | os.PathLike | None = None, fingerprint: str | None = None
) -> dict:
    """Precomputed results, ready for the app.

    Parameters
    ----------
    directory : path, optional
        Default :func:`shipped_dir`.
    fingerprint : str, optional
        Fingerprint of the data in use (:meth:`avpviz.dataset.Dataset.fingerprint`).
        When given and not the one in the manifest, nothing is returned.

    Returns
    -------
    dict of str -> avpviz.cvresult.CVResult
        Keys ``"<feature_set>/<scheme>"`` (e.g. ``"paper/runs"``). Empty when
        nothing ships, the manifest is damaged, or the fingerprint differs.

    Read once per process while the folder's files are unchanged (size, time and
    inode of each); every call returns a new dict of the same results. Kernels forked
    from the server's fork parent find them read already.
    """
    d = Path(directory) if directory is not None else shipped_dir()
    files = [p for p in d.rglob("*") if p.is_file()] if d.is_dir() else []
    key = (str(d), fingerprint, files_stamp(files))
    if _SHIPPED_READ.get("key") != key:
        _SHIPPED_READ.clear()
        _SHIPPED_READ.update(key=key, results=_read_shipped(d, fingerprint))
    return dict(_SHIPPED_READ["results"])


# The last shipped results read, with the stamp of their files.
_SHIPPED_READ: dict = {}


def _read_shipped(d: Path, fingerprint: str | None) -> dict:
    from avpviz.cvresult import CVResult, summarize

    manifest = d / "manifest.json"
    if not manifest.is_file():
        return {}
    try:
        man = json.loads(manifest.read_text())
        if fingerprint is not None and man["fingerprint"] != fingerprint:
            return {}
        with np.load(d / man["meta"], allow_pickle=False) as z:
            meta = {k: z[k] for k in z.files}
        names = np.asarray([str(s) for s in man["subset_names"]], dtype=object)
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError):
        return {}
    base = {
        "y": meta["y"].astype(np.int8),
        "run": meta["run"].astype(np.int64),
        "subset": names[meta["subset"].astype(int)],
        "t": meta["t"].astype(float),
        "laser": meta["laser"].astype(np.int8) if "laser" in meta else None,
        "scenarios": {str(k): str(v) for k, v in man.get("scenarios", {}).items()},
    }
    out: dict = {}
    for entry in man.get("results", []):
        fold = meta.get(f"fold_{entry['feature_set']}_{entry['scheme']}")
        if fold is None:
            continue
        fold = fold.astype(np.int64)
        scores, per_fold, fit_s, pred_s = {}, {}, {}, {}
        ok = True
        for key, file in entry["files"].items():
            hit = find_entry(file, fold, [d], stored=True)
            if hit is None:
                ok = False
                break
            scores[key], info = hit
            per_fold[key] = info["per_fold"]
            fit_s[key] = float(info["fit_seconds"])
            pred_s[key] = float(info["predict_seconds"])
        if not ok:
            continue
        keys = list(entry["files"])
        out[f"{entry['feature_set']}/{entry['scheme']}"] = CVResult(
            scheme=entry["scheme"],
            feature_set=entry["feature_set"],
            seed=int(entry["seed"]),
            models=keys,
            fold=fold,
            scores=StoredScores(scores),
            per_fold=per_fold,
            summary={k: summarize(per_fold[k]) for k in keys},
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


def write_shipped(
    grid: dict, directory: str | os.PathLike | None = None, report_markdown: str | None = None
) -> Path:
    """Write results as the shipped set: entries, ``meta-<fingerprint>.npz``, manifest.

    Parameters
    ----------
    grid : dict of (feature_set, scheme) -> avpviz.cvresult.CVResult
        All on the same data (one fingerprint).
    directory : path, optional
        Default :func:`shipped_dir`. Stale entries (not in the new manifest) are removed.
    report_markdown : str, optional
        Written as ``REPORT.md`` beside them.

    Returns
    -------
    pathlib.Path
        The directory.
    """
    d = Path(directory) if directory is not None else shipped_dir()
    d.mkdir(parents=True, exist_ok=True)
    results = list(grid.items())
    if not results:
        raise ValueError("nothing to ship")
    any_r = results[0][1]
    if any(r.fingerprint != any_r.fingerprint for _, r in results):
        raise ValueError("shipped results must all come from the same data")
    names = sorted(set(any_r.subset))
    meta = f"meta-{any_r.fingerprint}.npz"
    arrays = {
        "y": any_r.y.astype(np.int8),
        "run": any_r.run.astype(np.int32),
        "subset": np.array([names.index(s) for s in any_r.subset], dtype=np.int8),
        "t": any_r.t,
    }
    if any_r.laser is not None:
        arrays["laser"] = any_r.laser.astype(np.int8)
    entries, keep = [], {meta, "manifest.json", "REPORT.md"}
    for (fs, scheme), r in results:
        arrays[f"fold_{fs}_{scheme}"] = r.fold.astype(np.int8)
        for k in r.models:
            save_entry(
                d / r.entries[k],
                r.scores[k],
                r.fold,
                {
                    "per_fold": r.per_fold[k],
                    "fit_seconds": r.fit_seconds[k],
                    "predict_seconds": r.predict_seconds[k],
                    "model": k,
                },
            )
            keep.add(r.entries[k])
        entries.append(
            {
                "feature_set": fs,
                "scheme": scheme,
                "seed": r.seed,
                "n_splits": r.n_splits,
                "include_armed": r.include_armed,
                "gap": r.gap,
                "files": {k: r.entries[k] for k in r.models},
                "notes": r.notes,
                "thresholds": r.thresholds,
                "feature_names": r.feature_names,
            }
        )
    np.savez_compressed(d / meta, **arrays)

    manifest = {
        "fingerprint": any_r.fingerprint,
        "meta": meta,
        "subset_names": names,
        "scenarios": dict(getattr(any_r, "scenarios", {}) or {}),
        "cache_version": CACHE_VERSION,
        "results": entries,
    }
    (d / "manifest.json").write_text(json.dumps(json_clean(manifest), indent=1))
    if report_markdown is not None:
        (d / "REPORT.md").write_text(report_markdown)
    for f in d.iterdir():  # entries of older data would only take space
        if f.suffix == ".npz" and f.name not in keep:
            f.unlink()
    return d
