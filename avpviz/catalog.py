"""The model registry and what each model is, without importing scikit-learn.

:data:`MODELS` names every model the app and ``avpviz reproduce`` can train
(:mod:`avpviz.models` builds them). It lives here so the app's page can list
and name the models without loading scikit-learn (about 1 s of CPU and 70 MB
per kernel, through ``scipy.stats``) before anything is trained;
:mod:`avpviz.models` re-exports every name.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "MODELS",
    "MULTITHREADED",
    "NORMAL_ONLY_MODELS",
    "NYSTROEM_COMPONENTS",
    "PAPER_MODELS",
    "RULE_MODELS",
    "ModelSpec",
]


@dataclass(frozen=True)
class ModelSpec:
    """One entry of the model registry.

    Attributes
    ----------
    key : str
        Short key (``"rf"``).
    name : str
        Display name (``"Random Forest"``).
    exact : bool
        True when the default (fast) variant is the library's exact method
        with default settings, so the fast and exact results coincide.
    note : str
        Honest label of any approximation in the default variant ("" when none).
    normal_only : bool
        True for detectors trained on normal data only (no attack labels).
    rule : bool
        True for the baselines that are rules, not classifiers (a single
        column's threshold, flagging everything): trained and scored on the
        same folds, shown beside the classifiers, never counted among them.
    """

    key: str
    name: str
    exact: bool
    note: str
    normal_only: bool = False
    rule: bool = False


#: Nystroem components of the fast SVC and one-class SVM.
NYSTROEM_COMPONENTS = 300

MODELS: dict[str, ModelSpec] = {
    s.key: s
    for s in (
        ModelSpec("lr", "Logistic Regression", True, ""),
        ModelSpec(
            "rf",
            "Random Forest",
            False,
            "35 trees, each on a bootstrap sample of half the training fold "
            "(library default: 100 trees on full-size bootstraps)",
        ),
        ModelSpec("xgb", "XGBoost", True, ""),
        ModelSpec(
            "knn",
            "K-Nearest Neighbors",
            False,
            "5 neighbours; identical rows merged and rows tied at the 5th distance share the last "
            "places by their counts, so the vote does not depend on row order (library: the "
            "first tied rows in tree order)",
        ),
        ModelSpec(
            "svc",
            "Support Vector Classifier",
            False,
            f"RBF kernel approximated by {NYSTROEM_COMPONENTS} Nystroem components and a linear "
            "SVM (SGD, hinge loss), sigmoid-calibrated on a 20 % holdout of the training fold "
            "(exact: libsvm RBF SVC, 5-fold sigmoid calibration)",
        ),
        ModelSpec(
            "mlp",
            "Multi-Layer Perceptron",
            False,
            "two hidden layers of 64 (library default: one of 100), batches of 1,024 at "
            "learning rate 0.02, at most 8 epochs (default: batches of 200 at 0.001, up to 200)",
        ),
        ModelSpec("nb", "Naive Bayes", True, ""),
        ModelSpec(
            "iforest",
            "Isolation Forest (normal only)",
            True,
            "trained on normal samples only; score = empirical CDF of normal training scores",
            normal_only=True,
        ),
        ModelSpec(
            "ocsvm",
            "One-class SVM (normal only)",
            False,
            f"SGD one-class SVM on {NYSTROEM_COMPONENTS} Nystroem components, nu = 0.05 "
            "(exact: libsvm OneClassSVM); trained on normal samples only",
            normal_only=True,
        ),
        ModelSpec(
            "physres",
            "Physics residual distance (normal only)",
            True,
            "Mahalanobis distance of the model-residual and depth-consistency features from "
            "their normal mean (all columns when the feature set has none); normal samples only",
            normal_only=True,
        ),
        ModelSpec(
            "rule",
            "Best single-column rule",
            True,
            "a depth-1 decision tree: the one column and threshold that best split each training "
            "fold (Gini), e.g. 'attack if ArmDisarm <= 0.5'; its score is the attack share of the "
            "side a row falls on",
            rule=True,
        ),
        ModelSpec(
            "flagall",
            "Flag everything",
            True,
            "calls every row an attack (score 1): the baseline any detector must beat",
            rule=True,
        ),
    )
}

#: The seven classifiers of the paper's Table III, in its column order.
PAPER_MODELS: tuple[str, ...] = ("lr", "rf", "xgb", "knn", "svc", "mlp", "nb")

#: Rules beside the classifiers (baselines, not counted among the classifiers).
RULE_MODELS: tuple[str, ...] = ("rule", "flagall")

#: Detectors trained on normal data only.
NORMAL_ONLY_MODELS: tuple[str, ...] = ("iforest", "ocsvm", "physres")

#: Models that run on several threads themselves (fitted one fold at a time).
MULTITHREADED: frozenset[str] = frozenset({"rf", "knn"})
