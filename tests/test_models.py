"""Model registry, supervised models and the normal-only detectors D = (f, M)."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.calibration import CalibratedClassifierCV

from avpviz import models
from avpviz.errors import AVPDataError
from avpviz.models import (
    MODELS,
    NORMAL_ONLY_MODELS,
    PAPER_MODELS,
    RULE_MODELS,
    Detector,
    attack_scores,
    make_model,
    model_params,
)


@pytest.fixture(scope="module")
def toy():
    """Two overlapping Gaussian classes in 6 dimensions."""
    rng = np.random.default_rng(0)
    n = 1200
    y = (rng.random(n) < 0.5).astype(int)
    X = rng.standard_normal((n, 6)).astype(np.float32)
    X[:, :3] += 1.2 * y[:, None]
    return X, y


#: Supervised keys of the registry (the paper's seven and any added later), rules excluded.
SUPERVISED = tuple(k for k, spec in MODELS.items() if not spec.normal_only and not spec.rule)


def test_registry():
    assert set(PAPER_MODELS) <= set(SUPERVISED)
    assert set(NORMAL_ONLY_MODELS) == set(MODELS) - set(SUPERVISED) - set(RULE_MODELS)
    assert RULE_MODELS == ("rule", "flagall")
    assert PAPER_MODELS == ("lr", "rf", "xgb", "knn", "svc", "mlp", "nb")
    for key, spec in MODELS.items():
        assert spec.key == key
        assert spec.name
        assert spec.normal_only == (key in NORMAL_ONLY_MODELS)
        assert spec.rule == (key in RULE_MODELS)
        # every approximation is labelled
        assert spec.exact or spec.note


@pytest.mark.parametrize("key", SUPERVISED)
@pytest.mark.slow
def test_supervised_scores_in_unit_interval_and_deterministic(toy, key):
    X, y = toy
    a = attack_scores(make_model(key, seed=1).fit(X[:900], y[:900]), X[900:])
    b = attack_scores(make_model(key, seed=1).fit(X[:900], y[:900]), X[900:])
    assert a.shape == (300,)
    assert np.all((a >= 0) & (a <= 1))
    np.testing.assert_array_equal(a, b)
    # better than chance on a separable toy problem
    assert np.mean((a > 0.5) == y[900:]) > 0.7


@pytest.mark.parametrize("key", ["lr", "knn", "svc", "mlp"])
def test_scaling_models_are_pipelines(key):
    model = make_model(key)
    assert type(model).__name__ == "Pipeline"
    assert type(model.steps[0][1]).__name__ == "StandardScaler"


@pytest.mark.parametrize("exact", [False, True])
def test_svc_probabilities_come_from_calibration(exact):
    model = make_model("svc", exact=exact)
    final = model.steps[-1][1]
    if exact:
        assert isinstance(final, CalibratedClassifierCV)
        assert final.ensemble is False
        assert final.estimator.probability in (False, "deprecated")  # not probability=True
    else:
        assert isinstance(final, models.HoldoutCalibratedClassifier)
        rng = np.random.default_rng(0)
        X = rng.standard_normal((400, 3))
        final.fit(X, (X[:, 0] > 0).astype(int))
        assert isinstance(final.calibrated_, CalibratedClassifierCV)


def _library_default(key: str, seed: int):
    """The library's own estimator for a key labelled exact, built here, not by the registry."""
    from sklearn.dummy import DummyClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.naive_bayes import GaussianNB
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.tree import DecisionTreeClassifier
    from xgboost import XGBClassifier

    return {
        # max_iter raised from 100 so that lbfgs converges: the same optimum, not another model
        "lr": make_pipeline(StandardScaler(), LogisticRegression(max_iter=1000, random_state=seed)),
        "xgb": XGBClassifier(random_state=seed, verbosity=0),
        "nb": GaussianNB(),
        "rule": DecisionTreeClassifier(max_depth=1, random_state=seed),
        "flagall": DummyClassifier(strategy="constant", constant=1),
    }[key]


@pytest.mark.parametrize("key", [k for k in SUPERVISED + RULE_MODELS if MODELS[k].exact])
@pytest.mark.slow
def test_models_labelled_exact_give_the_library_default_scores(toy, key):
    """A key labelled exact must score like the library's default estimator (independently built)."""
    X, y = toy
    ours = attack_scores(make_model(key, seed=3).fit(X[:900], y[:900]), X[900:])
    lib = attack_scores(_library_default(key, 3).fit(X[:900], y[:900]), X[900:])
    np.testing.assert_allclose(ours, lib, rtol=1e-6, atol=1e-7)


def test_model_params_change_with_seed():
    assert model_params(make_model("rf", seed=0)) != model_params(make_model("rf", seed=1))


@pytest.mark.parametrize("key", NORMAL_ONLY_MODELS)
def test_detectors_map_to_unit_interval_and_alarm(toy, key):
    X, y = toy
    det = make_model(key, seed=0)
    assert isinstance(det, Detector)
    det.fit(X[y == 0])
    s = det.score_samples(X)
    assert np.all((s >= 0) & (s <= 1))
    np.testing.assert_array_equal(det.alarm(X, 0.9), s > 0.9)
    np.testing.assert_allclose(attack_scores(det, X), s)
    # attacks (shifted) look more abnormal than normal samples on average
    assert s[y == 1].mean() > s[y == 0].mean()


@pytest.mark.parametrize("key", NORMAL_ONLY_MODELS)
@pytest.mark.parametrize("rate", [0.05, 0.2])
@pytest.mark.slow
def test_threshold_gives_target_false_alarm_rate(key, rate):
    """T = 1 - a fires on a share a of held-out normal data, within sampling error."""
    rng = np.random.default_rng(5)
    train = rng.standard_normal((4000, 4))
    held = rng.standard_normal((20000, 4))
    det = make_model(key, seed=0).fit(train)
    observed = det.alarm(held, 1 - rate).mean()
    # binomial error of the training ECDF (n = 4000) dominates
    sigma = np.sqrt(rate * (1 - rate) / 4000) + np.sqrt(rate * (1 - rate) / 20000)
    assert abs(observed - rate) < 4 * sigma


def test_detector_fit_with_labels_uses_normal_rows_only(toy):
    X, y = toy
    a = make_model("physres").fit(X, y).score_samples(X)
    b = make_model("physres").fit(X[y == 0]).score_samples(X)
    np.testing.assert_array_equal(a, b)


def test_physres_picks_residual_columns():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((500, 3))
    det = make_model("physres").fit(X, feature_names=["v_x", "res_v_y", "rms_res_r_60"])
    np.testing.assert_array_equal(det.columns_, [1, 2])
    det_all = make_model("physres").fit(X, feature_names=["v_x", "v", "d_obs"])
    np.testing.assert_array_equal(det_all.columns_, [0, 1, 2])


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda X, y: make_model("nope"), "unknown model 'nope'"),
        (lambda X, y: models.describe_model("svm"), "unknown model 'svm'"),
        (lambda X, y: make_model("iforest").fit(X[:1]), "at least 2 normal samples"),
        (lambda X, y: make_model("physres").fit(X).alarm(X, 1.5), r"T must lie in \[0, 1\]"),
    ],
)
def test_errors(toy, call, match):
    X, y = toy
    with pytest.raises(AVPDataError, match=match):
        call(X, y)


# --------------------------------------------------------------------------- k-NN ties


def test_tie_sharing_knn_is_plain_knn_without_ties():
    from sklearn.neighbors import KNeighborsClassifier

    from avpviz.models import TieSharingKNN

    rng = np.random.default_rng(0)
    X = rng.normal(size=(800, 3))
    y = (X[:, 0] + rng.normal(size=800) > 0).astype(int)
    Q = rng.normal(size=(200, 3))
    np.testing.assert_allclose(
        TieSharingKNN().fit(X, y).predict_proba(Q),
        KNeighborsClassifier().fit(X, y).predict_proba(Q),
    )


def test_tie_sharing_knn_shares_the_last_places_by_count():
    from avpviz.models import TieSharingKNN

    # at distance 0: 2 attack + 1 normal (all counted); at distance 1: 2 attack + 2 normal
    # share the 2 remaining places -> 1 attack, 1 normal; so 3 of 5 vote attack
    X = np.r_[np.zeros((3, 1)), np.ones((4, 1)), [[5.0]]]
    y = np.array([1, 1, 0, 0, 0, 1, 1, 1])
    np.testing.assert_allclose(TieSharingKNN().fit(X, y).predict_proba([[0.0]]), [[0.4, 0.6]])
    # identical rows only: the vote is the label share, whatever their order
    for perm in (np.arange(10), np.arange(10)[::-1]):
        Xz, yz = np.zeros((10, 2)), np.array([0] * 4 + [1] * 6)[perm]
        np.testing.assert_allclose(
            TieSharingKNN().fit(Xz, yz).predict_proba([[0.0, 0.0]]), [[0.4, 0.6]]
        )


def test_library_knn_depends_on_row_order_and_ours_does_not():
    from sklearn.neighbors import KNeighborsClassifier

    from avpviz.models import TieSharingKNN

    X = np.zeros((12, 1))
    y = np.array([0] * 6 + [1] * 6)
    q = [[0.0]]
    lib = [KNeighborsClassifier().fit(X, yy).predict_proba(q)[0, 1] for yy in (y, y[::-1])]
    ours = [TieSharingKNN().fit(X, yy).predict_proba(q)[0, 1] for yy in (y, y[::-1])]
    assert lib[0] != lib[1]  # the first five rows in tree order win
    assert ours == [0.5, 0.5]


# --------------------------------------------------------------------------- rules


def test_single_column_rule_finds_the_column_and_says_it_in_words():
    rng = np.random.default_rng(0)
    n = 600
    speed = np.where(np.arange(n) < 200, 0.0, rng.uniform(0.5, 1.5, n))
    y = (speed == 0).astype(int)
    noise = rng.standard_normal((n, 2))
    X = np.column_stack([noise[:, 0], speed, noise[:, 1]])
    rule = make_model("rule", seed=0).fit(X, y)
    assert rule.column_ == 1
    assert 0 < rule.threshold_ < 0.5
    names = ["armed", "v_x", "psi"]
    assert rule.describe(names) == f"attack if LongitudinalSpeed <= {rule.threshold_:.4g} m/s"
    np.testing.assert_array_equal(attack_scores(rule, X) > 0.5, y == 1)
    # the other side: attacks above the threshold
    rule2 = make_model("rule").fit(X, 1 - y)
    assert rule2.describe(names).startswith("attack if LongitudinalSpeed > ")
    assert rule.describe().startswith("attack if column 1 <= ")


def test_rule_without_a_split_and_flag_everything():
    X = np.zeros((20, 2))
    y = np.r_[np.zeros(5, int), np.ones(15, int)]
    rule = make_model("rule").fit(X, y)  # constant columns: no split
    assert rule.column_ == -1
    assert rule.describe(["v_x", "psi"]) == "attack everywhere"
    assert make_model("rule").fit(X, 1 - y).describe() == "never attack"
    flag = make_model("flagall").fit(np.ones((30, 3)), np.r_[np.zeros(10, int), np.ones(20, int)])
    np.testing.assert_array_equal(attack_scores(flag, np.ones((4, 3))), np.ones(4))
    assert flag.describe() == "attack everywhere"
