"""The paper's seven classifiers and normal-only detectors, as a registry.

:data:`MODELS` maps a short key to a :class:`ModelSpec`; :func:`make_model`
builds a fresh scikit-learn-compatible estimator for a key. Supervised models
(``fit(X, y)``, ``predict_proba``) are pipelines that scale their input where the
method needs it. Normal-only models are :class:`Detector` objects: the paper's
``D = (f, M)`` (section III-A), with ``M`` learnt from normal data only
(``fit(X_normal)``), ``f = score_samples(X)`` in [0, 1] (scikit-learn's name for a per-sample score) and ``alarm(X, T) = f > T``.

Each key has a fast default (what the app and ``avpviz reproduce`` use) and an
exact variant (``exact=True``, each library's textbook estimator). Where they
differ, :attr:`ModelSpec.note` says how, and every results table repeats it.
The benchmark in ``benchmarks/`` measures both on the bundled data.

Mapping of normal-only raw scores to [0, 1]: ``f(x) = F_n(s(x))`` with ``F_n``
the empirical distribution function of the raw scores ``s`` of the normal
training samples, so ``T = 1 - a`` raises alarms on a share ``a`` of normal
data like the training data (up to sampling error).
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.calibration import CalibratedClassifierCV
from sklearn.ensemble import IsolationForest, RandomForestClassifier
from sklearn.kernel_approximation import Nystroem
from sklearn.linear_model import LogisticRegression, SGDClassifier, SGDOneClassSVM
from sklearn.naive_bayes import GaussianNB
from sklearn.neighbors import KNeighborsClassifier, NearestNeighbors
from sklearn.neural_network import MLPClassifier
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

# The registry lives in avpviz.catalog (no scikit-learn import); these names stay here.
from avpviz.catalog import (
    MODELS,
    MULTITHREADED,
    NORMAL_ONLY_MODELS,
    NYSTROEM_COMPONENTS,
    PAPER_MODELS,
    RULE_MODELS,
    ModelSpec,
)
from avpviz.errors import AVPDataError

__all__ = [
    "MODELS",
    "MULTITHREADED",
    "NORMAL_ONLY_MODELS",
    "PAPER_MODELS",
    "RULE_MODELS",
    "Detector",
    "FlagEverything",
    "SingleColumnRule",
    "HoldoutCalibratedClassifier",
    "IsolationForestDetector",
    "ModelSpec",
    "OneClassSVMDetector",
    "PhysicsResidualDetector",
    "TieSharingKNN",
    "attack_scores",
    "describe_model",
    "make_model",
    "model_params",
]


def describe_model(key: str) -> ModelSpec:
    """The :class:`ModelSpec` of ``key`` (raises AVPDataError when unknown)."""
    _check_key(key)
    return MODELS[key]


def _check_key(key: str) -> None:
    if key not in MODELS:
        raise AVPDataError(f"unknown model '{key}'; choose from {', '.join(MODELS)}", "models")


# --------------------------------------------------------------------------- helpers


def _supervised(key: str, seed: int, exact: bool):
    if key == "lr":
        return make_pipeline(StandardScaler(), LogisticRegression(max_iter=1000, random_state=seed))
    if key == "rf":
        if exact:
            return RandomForestClassifier(random_state=seed, n_jobs=-1)
        return RandomForestClassifier(
            n_estimators=35, max_samples=0.5, random_state=seed, n_jobs=-1
        )
    if key == "xgb":
        # Imported here: xgboost costs each page's kernel about 0.5 s and 20 MB at start.
        from xgboost import XGBClassifier

        # One thread: the same trees (hist is deterministic), and no spin-waiting of
        # idle threads on a shared or single-CPU machine.
        return XGBClassifier(random_state=seed, n_jobs=None if exact else 1, verbosity=0)
    if key == "knn":
        if exact:
            return make_pipeline(StandardScaler(), KNeighborsClassifier())
        return make_pipeline(StandardScaler(), TieSharingKNN(n_jobs=-1))
    if key == "svc":
        if exact:
            return make_pipeline(
                StandardScaler(),
                CalibratedClassifierCV(SVC(random_state=seed), ensemble=False),
            )
        # gamma = 1 / p on standardised data is SVC's gamma="scale"; alpha = 1 / (C n)
        # with C = 1 at n ~ 70,000 training rows is about 1.4e-5, of the order used.
        return Pipeline(
            [
                ("scale", StandardScaler()),
                ("rbf", _ScaledNystroem(n_components=NYSTROEM_COMPONENTS, random_state=seed)),
                (
                    "svm",
                    HoldoutCalibratedClassifier(
                        # Plain SGD to its tolerance (about 46 epochs here): averaged SGD
                        # in 10 epochs was 4x faster but 0.017 below the exact SVC's F1
                        # (benchmarks/README.md), so the fidelity was kept.
                        SGDClassifier(loss="hinge", alpha=1e-5, random_state=seed),
                        random_state=seed,
                    ),
                ),
            ]
        )
    if key == "mlp":
        if exact:
            return make_pipeline(StandardScaler(), MLPClassifier(random_state=seed))
        return make_pipeline(
            StandardScaler(),
            MLPClassifier(
                hidden_layer_sizes=(64, 64),
                batch_size=1024,
                learning_rate_init=0.02,
                max_iter=8,
                random_state=seed,
            ),
        )
    if key == "nb":
        return GaussianNB()
    raise AssertionError(key)  # pragma: no cover


class HoldoutCalibratedClassifier(ClassifierMixin, BaseEstimator):
    """A classifier fitted once on part of the data and sigmoid-calibrated on the rest.

    ``CalibratedClassifierCV(ensemble=False)`` fits ``cv + 1`` models; this fits one,
    on a stratified ``1 - holdout`` share, and calibrates it with
    ``CalibratedClassifierCV(FrozenEstimator(model), method)`` on the held-out share
    (Platt scaling, ``p = 1 / (1 + exp(a f + b))``).

    Parameters
    ----------
    estimator : classifier with ``decision_function``
    holdout : float
        Share of rows for the calibration, in (0, 1).
    method : {"sigmoid", "isotonic"}
    random_state : int
    """

    def __init__(
        self, estimator=None, holdout: float = 0.2, method: str = "sigmoid", random_state: int = 0
    ):
        self.estimator = estimator
        self.holdout = holdout
        self.method = method
        self.random_state = random_state

    def fit(self, X, y):
        from sklearn.frozen import FrozenEstimator
        from sklearn.model_selection import train_test_split

        X, y = validate_data(self, X, y)
        check_classification_targets(y)
        fit_idx, cal_idx = train_test_split(
            np.arange(y.size), test_size=self.holdout, stratify=y, random_state=self.random_state
        )
        base = clone(self.estimator).fit(X[fit_idx], y[fit_idx])
        self.calibrated_ = CalibratedClassifierCV(FrozenEstimator(base), method=self.method)
        self.calibrated_.fit(X[cal_idx], y[cal_idx])
        self.classes_ = self.calibrated_.classes_
        return self

    def predict_proba(self, X):
        check_is_fitted(self, "calibrated_")
        return self.calibrated_.predict_proba(validate_data(self, X, reset=False))

    def predict(self, X):
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


class TieSharingKNN(ClassifierMixin, BaseEstimator):
    """k-nearest-neighbour vote in which rows tied at the k-th distance share the last places.

    Scikit-learn's :class:`~sklearn.neighbors.KNeighborsClassifier` keeps the
    first ``k`` of equidistant neighbours in the order its tree stores them,
    so with many identical rows (a parked car logs the same reading thousands
    of times, under both labels) the vote depends on the order of the rows.
    Here identical training rows are merged into one point with its normal and
    attack counts, and the ``k`` places are filled level by level of distance:
    neighbours closer than the k-th distance count fully; the rows at the k-th
    distance fill the remaining places in proportion to their counts. With no
    ties this is the ordinary uniform k-NN vote; with ties it does not depend on
    the row order. (Distinct points at exactly the same distance are looked up
    among the ``2 k`` nearest distinct points only.)

    Parameters
    ----------
    n_neighbors : int
        ``k``.
    n_jobs : int, optional
        Threads of the neighbour queries.
    """

    def __init__(self, n_neighbors: int = 5, n_jobs: int | None = None):
        self.n_neighbors = n_neighbors
        self.n_jobs = n_jobs

    def fit(self, X, y):
        X, y = validate_data(self, X, y, dtype=np.float64)
        check_classification_targets(y)
        y = y.astype(int)
        self.classes_ = np.array([0, 1])
        U, inv, counts = np.unique(X, axis=0, return_inverse=True, return_counts=True)
        self.counts_ = counts.astype(float)
        self.attack_ = np.bincount(inv.ravel(), weights=(y == 1), minlength=U.shape[0])
        self.nn_ = NearestNeighbors(algorithm="kd_tree", n_jobs=self.n_jobs).fit(U)
        return self

    def predict_proba(self, X):
        check_is_fitted(self, "nn_")
        k = int(self.n_neighbors)
        m = min(2 * k, self.counts_.size)
        X = validate_data(self, X, reset=False, dtype=np.float64)
        d, idx = self.nn_.kneighbors(X, n_neighbors=m)
        q = d.shape[0]
        cnt = self.counts_[idx]
        att = self.attack_[idx]
        new = np.ones((q, m), dtype=bool)
        new[:, 1:] = d[:, 1:] > d[:, :-1]
        level = np.cumsum(new, axis=1) - 1
        flat = (np.arange(q)[:, None] * m + level).ravel()
        tot = np.bincount(flat, weights=cnt.ravel(), minlength=q * m).reshape(q, m)
        before = np.cumsum(tot, axis=1) - tot
        T = np.take_along_axis(tot, level, axis=1)
        B = np.take_along_axis(before, level, axis=1)
        # places the level of each point fills, shared by its points in proportion to counts
        share = np.clip(k - B, 0.0, T) / T
        p = np.sum(share * att, axis=1) / np.sum(share * cnt, axis=1)
        return np.column_stack([1.0 - p, p])

    def predict(self, X):
        return (self.predict_proba(X)[:, 1] > 0.5).astype(int)


class _ScaledNystroem(Nystroem):
    """Nystroem RBF map with ``gamma = 1 / n_features`` (SVC's ``"scale"`` on standardised data)."""

    def __init__(self, n_components: int = 100, random_state: int | None = None):
        super().__init__(kernel="rbf", n_components=n_components, random_state=random_state)

    def _get_kernel_params(self):
        # gamma from the fitted width, not written into the parameter (sklearn convention)
        return {"gamma": 1.0 / max(1, self.n_features_in_)}


# --------------------------------------------------------------------------- rules


def _column_label(name: str) -> tuple[str, str]:
    """The real file's header name (without unit) and the unit of a feature column."""
    from avpviz.schema import COLUMNS, UNITS

    for c in COLUMNS:
        if c.name == name and c.real_header:
            return c.real_header.split(" (")[0], UNITS.get(name, "")
    return name, UNITS.get(name, "")


class _Baseline(ClassifierMixin, BaseEstimator):
    """A rule that stands beside the classifiers as a baseline (so told to scikit-learn's checks)."""

    def __sklearn_tags__(self):
        # a baseline: one split (or none) cannot reach the checks' training accuracy
        tags = super().__sklearn_tags__()
        tags.classifier_tags.poor_score = True
        return tags


class SingleColumnRule(_Baseline):
    """The best rule on one column: ``attack if x_j <= c`` (or ``> c``), learnt as a depth-1 tree.

    A :class:`~sklearn.tree.DecisionTreeClassifier` with ``max_depth=1``
    chooses the column ``j`` and threshold ``c`` that split the training rows
    best (Gini impurity); the score of a row is the attack share of the
    training rows on its side, so at ``T = 0.5`` the side with more attack rows
    than normal ones is flagged. :meth:`describe` says the rule in words.

    Parameters
    ----------
    random_state : int
        Seed of the tree's column order (it only breaks ties between equally good splits).
    """

    def __init__(self, random_state: int = 0):
        self.random_state = random_state

    def fit(self, X, y):
        from sklearn.tree import DecisionTreeClassifier

        X, y = validate_data(self, X, y)
        check_classification_targets(y)
        self.tree_ = DecisionTreeClassifier(max_depth=1, random_state=self.random_state).fit(X, y)
        self.classes_ = self.tree_.classes_
        t = self.tree_.tree_
        self.column_ = int(t.feature[0]) if t.node_count > 1 else -1
        self.threshold_ = float(t.threshold[0]) if t.node_count > 1 else float("nan")
        return self

    def predict_proba(self, X):
        check_is_fitted(self, "tree_")
        return self.tree_.predict_proba(validate_data(self, X, reset=False))

    def predict(self, X):
        proba = self.predict_proba(X)
        return self.classes_[np.argmax(proba, axis=1)]

    def describe(self, feature_names=None, threshold: float = 0.5) -> str:
        """The rule in words, e.g. ``"attack if LongitudinalSpeed <= 0.0001 m/s"``.

        Parameters
        ----------
        feature_names : list of str, optional
            Canonical column names (shown with the real file's header and unit).
        threshold : float
            Score threshold [-] at which a side counts as flagged.
        """
        check_is_fitted(self, "tree_")
        t = self.tree_.tree_
        attack = list(self.classes_).index(1) if 1 in self.classes_ else None
        share = t.value[:, 0, :] / t.value[:, 0, :].sum(axis=1, keepdims=True)
        p = share[:, attack] if attack is not None else np.zeros(t.node_count)
        if self.column_ < 0:
            return "attack everywhere" if p[0] > threshold else "never attack"
        name = (
            feature_names[self.column_] if feature_names is not None else f"column {self.column_}"
        )
        label, unit = _column_label(str(name))
        unit = "" if unit in ("", "-") else f" {unit}"
        left, right = p[t.children_left[0]] > threshold, p[t.children_right[0]] > threshold
        c = f"{self.threshold_:.4g}{unit}"
        if left and right:
            return "attack everywhere"
        if left:
            return f"attack if {label} <= {c}"
        if right:
            return f"attack if {label} > {c}"
        return "never attack"


class FlagEverything(_Baseline):
    """Calls every row an attack: ``predict_proba`` is ``[0, 1]`` on every row."""

    def fit(self, X, y):
        X, y = validate_data(self, X, y)
        check_classification_targets(y)
        self.classes_ = np.unique(y)
        return self

    def predict_proba(self, X):
        check_is_fitted(self, "classes_")
        X = validate_data(self, X, reset=False)
        out = np.zeros((X.shape[0], self.classes_.size))
        out[:, -1] = 1.0
        return out

    def predict(self, X):
        proba = self.predict_proba(X)
        return self.classes_[np.argmax(proba, axis=1)]

    def describe(self, feature_names=None, threshold: float = 0.5) -> str:
        """``"attack everywhere"``."""
        return "attack everywhere"


# --------------------------------------------------------------------------- detectors


class Detector(BaseEstimator):
    """The paper's detector ``D = (f, M)``: memory of normal behaviour, score, alarm.

    Subclasses implement :meth:`_fit_raw` (learn ``M`` from normal samples) and
    :meth:`_raw` (raw abnormality, larger is more abnormal). :meth:`score_samples`
    maps the raw value through the empirical CDF of the normal training scores,
    ``f(x) = #{i : s_i <= s(x)} / n``, so ``f`` is in [0, 1] and an alarm at
    ``f > 1 - a`` fires on about a share ``a`` of normal data.
    """

    normal_only = True

    def fit(self, X, y=None, feature_names=None):
        """Learn normal behaviour from ``X``.

        Parameters
        ----------
        X : array_like, shape (n, p)
            Normal samples only. When ``y`` is given, only rows with ``y == 0``
            are used (so a detector can sit where a classifier would).
        y : array_like, optional
            Labels (0 normal, 1 attack).
        feature_names : list of str, optional
            Column names, for detectors that pick columns.
        """
        X = validate_data(self, X, dtype=np.float64)
        if y is not None:
            X = X[np.asarray(y) == 0]
        if X.shape[0] < 2:
            raise AVPDataError(
                f"a detector needs at least 2 normal samples to fit; got n_samples={X.shape[0]}",
                "models",
            )
        self.feature_names_ = list(feature_names) if feature_names is not None else None
        self._fit_raw(X)
        self.train_scores_ = np.sort(self._raw(X))
        return self

    def raw_score(self, X) -> np.ndarray:
        """Raw abnormality (larger is more abnormal), unscaled."""
        check_is_fitted(self, "train_scores_")
        return self._raw(validate_data(self, X, reset=False, dtype=np.float64))

    def score_samples(self, X) -> np.ndarray:
        """Degree of abnormality ``f`` in [0, 1] (empirical CDF of normal training scores)."""
        s = self.raw_score(X)
        ref = self.train_scores_
        return np.searchsorted(ref, s, side="right") / ref.size

    def alarm(self, X, T: float) -> np.ndarray:
        """``f(x) > T`` (boolean)."""
        T = float(T)
        if not 0.0 <= T <= 1.0:
            raise AVPDataError(f"threshold T must lie in [0, 1], got {T!r}", "models")
        return self.score_samples(X) > T

    def predict_proba(self, X) -> np.ndarray:
        """``[1 - f, f]`` so detectors and classifiers share :func:`attack_scores`."""
        f = self.score_samples(X)
        return np.column_stack([1.0 - f, f])

    def _fit_raw(self, X):  # pragma: no cover - abstract
        raise NotImplementedError

    def _raw(self, X):  # pragma: no cover - abstract
        raise NotImplementedError


class IsolationForestDetector(Detector):
    """Isolation forest on normal data; raw score ``-score_samples`` (path-length based)."""

    def __init__(self, n_estimators: int = 100, random_state: int = 0):
        self.n_estimators = n_estimators
        self.random_state = random_state

    def _fit_raw(self, X):
        self.forest_ = IsolationForest(
            n_estimators=self.n_estimators, random_state=self.random_state, n_jobs=1
        ).fit(X)

    def _raw(self, X):
        return -self.forest_.score_samples(X)


class OneClassSVMDetector(Detector):
    """One-class SVM on normal data; raw score ``-decision_function``.

    ``exact=False``: linear SGD one-class SVM on a Nystroem approximation of the
    RBF kernel (linear in the number of rows). ``exact=True``: libsvm's
    :class:`sklearn.svm.OneClassSVM` (quadratic or worse in the rows).
    """

    def __init__(self, nu: float = 0.05, exact: bool = False, random_state: int = 0):
        self.nu = nu
        self.exact = exact
        self.random_state = random_state

    def _fit_raw(self, X):
        if self.exact:
            from sklearn.svm import OneClassSVM

            self.model_ = make_pipeline(StandardScaler(), OneClassSVM(nu=self.nu))
        else:
            self.model_ = make_pipeline(
                StandardScaler(),
                _ScaledNystroem(n_components=NYSTROEM_COMPONENTS, random_state=self.random_state),
                SGDOneClassSVM(nu=self.nu, random_state=self.random_state, tol=1e-4),
            )
        self.model_.fit(X)

    def _raw(self, X):
        return -self.model_.decision_function(X)


#: Prefixes of the features the physics-residual detector uses.
RESIDUAL_PREFIXES: tuple[str, ...] = ("res_", "rms_res_", "d_motion_res", "d_jump", "d_flicker")


class PhysicsResidualDetector(Detector):
    """Distance of the behaviour-model residuals from their normal distribution.

    Raw score: squared Mahalanobis distance ``(z - mu)^T S^-1 (z - mu)`` of the
    residual columns ``z`` (names starting with :data:`RESIDUAL_PREFIXES`), with
    ``mu``, ``S`` the mean and covariance of normal training data (``S``
    regularised by ``1e-6`` times its mean diagonal). Without named residual
    columns (the ``"paper"`` set) all columns are used.
    """

    def __init__(self, prefixes: tuple[str, ...] = RESIDUAL_PREFIXES):
        self.prefixes = prefixes

    def _fit_raw(self, X):
        names = self.feature_names_
        cols = np.arange(X.shape[1])
        if names is not None:
            picked = [i for i, n in enumerate(names) if n.startswith(tuple(self.prefixes))]
            if picked:
                cols = np.asarray(picked)
        self.columns_ = cols
        Z = X[:, cols]
        self.mean_ = Z.mean(axis=0)
        cov = np.atleast_2d(np.cov(Z, rowvar=False))
        ridge = 1e-6 * max(float(np.mean(np.diag(cov))), 1e-12)
        self.precision_ = np.linalg.pinv(cov + ridge * np.eye(cov.shape[0]))

    def _raw(self, X):
        Z = X[:, self.columns_] - self.mean_
        return np.einsum("ij,jk,ik->i", Z, self.precision_, Z)


# --------------------------------------------------------------------------- factory


def make_model(key: str, seed: int = 0, exact: bool = False):
    """A fresh, unfitted model for a registry key.

    Parameters
    ----------
    key : str
        One of :data:`MODELS`.
    seed : int
        Seed of every random step (bootstrap, initial weights, subsample, kernel
        components).
    exact : bool
        The library's exact / default method instead of the fast variant
        (see :attr:`ModelSpec.note`).

    Returns
    -------
    estimator
        Supervised: a scikit-learn classifier or pipeline (``fit(X, y)``,
        ``predict_proba``). Normal-only: a :class:`Detector`
        (``fit(X_normal)``, ``score_samples``, ``alarm``).
    """
    _check_key(key)
    seed = int(seed)
    if key == "iforest":
        return IsolationForestDetector(random_state=seed)
    if key == "ocsvm":
        return OneClassSVMDetector(exact=exact, random_state=seed)
    if key == "physres":
        return PhysicsResidualDetector()
    if key == "rule":
        return SingleColumnRule(random_state=seed)
    if key == "flagall":
        return FlagEverything()
    return _supervised(key, seed, exact)


#: Parameters that change speed or logging, never results (left out of cache keys).
_NOT_RESULTS = ("n_jobs", "nthread", "verbose", "verbosity")


def model_params(model) -> str:
    """A stable text of a model's parameters that affect its results (for cache keys)."""
    params = model.get_params(deep=True)
    items = []
    for k in sorted(params):
        if k.split("__")[-1] in _NOT_RESULTS:
            continue
        v = params[k]
        if isinstance(v, BaseEstimator):
            v = type(v).__name__
        elif isinstance(v, list | tuple) and any(isinstance(e, tuple) for e in v):
            v = [e[0] if isinstance(e, tuple) else e for e in v]
        items.append(f"{k}={v!r}")
    return f"{type(model).__name__}(" + ",".join(items) + ")"


def attack_scores(model, X) -> np.ndarray:
    """Attack-class score in [0, 1] for each row of ``X``.

    ``predict_proba(X)[:, 1]`` (the column of class 1) for classifiers,
    :meth:`Detector.score_samples` for detectors.
    """
    if isinstance(model, Detector):
        return np.asarray(model.score_samples(X), dtype=float)
    proba = model.predict_proba(X)
    classes = list(getattr(model, "classes_", [0, 1]))
    col = classes.index(1) if 1 in classes else proba.shape[1] - 1
    return np.clip(np.asarray(proba[:, col], dtype=float), 0.0, 1.0)
