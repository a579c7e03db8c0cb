"""SCGPEstimator and SCGPRegressor: scikit-learn contract and known answers."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.linear_model import LinearRegression, RANSACRegressor
from sklearn.model_selection import GridSearchCV
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer
from sklearn.utils.estimator_checks import parametrize_with_checks

from scgp_robust import SCGPEstimator, SCGPRegressor
from scgp_robust.models.line import Line2D

# RANSACRegressor's own expected failures in scikit-learn's test-suite,
# for the same reason: sample weights are used by the final fit only, so
# weighting is not equivalent to repeating samples.
_REGRESSOR_XFAIL = {
    "check_sample_weight_equivalence_on_dense_data": "sample_weight is used in fits only, "
    "not in the consensus, as in RANSACRegressor",
    "check_sample_weight_equivalence_on_sparse_data": "as above",
}


def _expected_failed_checks(estimator):
    return _REGRESSOR_XFAIL if isinstance(estimator, SCGPRegressor) else {}


@parametrize_with_checks(
    [SCGPEstimator(n_hypotheses=50, random_state=0), SCGPRegressor(max_trials=20, random_state=0)],
    expected_failed_checks=_expected_failed_checks,
)
def test_sklearn_compatible(estimator, check):
    check(estimator)


def corrupted_line(seed=0, n=200, outlier_ratio=0.5, sigma=0.01):
    rng = np.random.default_rng(seed)
    n_out = int(n * outlier_ratio)
    x = rng.uniform(-1, 1, n - n_out)
    inliers = np.c_[x, 0.5 * x + 0.1 + rng.normal(0, sigma, x.size)]
    X = np.vstack([inliers, rng.uniform(-1, 1, (n_out, 2))])
    truth = np.r_[np.ones(n - n_out, bool), np.zeros(n_out, bool)]
    return X, truth


def test_estimator_recovers_line_and_labels():
    X, truth = corrupted_line()
    est = SCGPEstimator(model="line", residual_threshold=0.03, random_state=0).fit(X)
    slope, intercept = Line2D.slope_intercept(est.model_)
    assert abs(slope - 0.5) < 0.01 and abs(intercept - 0.1) < 0.01
    pred = est.predict(X)
    assert set(np.unique(pred)) <= {-1, 1}
    assert np.mean(est.inlier_mask_[truth]) > 0.95
    # Outliers that happen to lie on the line are inliers of the model; few do.
    assert np.mean(est.inlier_mask_[~truth]) < 0.1
    assert np.array_equal(pred == 1, est.inlier_mask_)
    assert est.inlier_scores_.shape == (len(X),) and np.max(est.inlier_scores_) == 1
    assert 0 <= est.ambiguity_ <= 1
    assert est.residual_threshold_ == 0.03


def test_estimator_default_threshold_is_estimated():
    X, truth = corrupted_line(outlier_ratio=0.3)
    est = SCGPEstimator(model="line", random_state=0).fit(X)
    # 2.5 sigma of the inlier noise (0.01), give or take the estimator's bias.
    assert 0.01 < est.residual_threshold_ < 0.06
    assert np.mean(est.inlier_mask_[truth]) > 0.9


def test_vertical_line():
    rng = np.random.default_rng(1)
    y = rng.uniform(-1, 1, 100)
    X = np.vstack(
        [np.c_[np.full(100, 0.3) + rng.normal(0, 0.005, 100), y], rng.uniform(-1, 1, (60, 2))]
    )
    est = SCGPEstimator(model="line", residual_threshold=0.02, random_state=0).fit(X)
    a, b, c = est.model_
    assert abs(abs(a) - 1) < 1e-3 and abs(c / a + 0.3) < 0.01


def test_same_seed_same_result_and_different_seeds_same_inliers():
    X, _ = corrupted_line(sigma=0.005)
    a = SCGPEstimator(model="line", residual_threshold=0.02, random_state=3).fit(X)
    b = SCGPEstimator(model="line", residual_threshold=0.02, random_state=3).fit(X)
    assert np.array_equal(a.model_, b.model_)
    assert np.array_equal(a.inlier_scores_, b.inlier_scores_)
    masks = [
        SCGPEstimator(model="line", residual_threshold=0.02, random_state=s).fit(X).inlier_mask_
        for s in range(5)
    ]
    for m in masks[1:]:
        assert np.array_equal(m, masks[0])


def test_point_order_invariance():
    X, _ = corrupted_line(sigma=0.005)
    perm = np.random.default_rng(7).permutation(len(X))
    a = SCGPEstimator(model="line", residual_threshold=0.02, random_state=0).fit(X)
    b = SCGPEstimator(model="line", residual_threshold=0.02, random_state=0).fit(X[perm])
    assert np.array_equal(a.inlier_mask_[perm], b.inlier_mask_)
    assert np.allclose(a.model_, b.model_, atol=1e-9)


def test_similarity_transform_invariance():
    X, _ = corrupted_line(sigma=0.005)
    theta, s, t = 0.7, 3.0, np.array([5.0, -2.0])
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    Xt = s * X @ R.T + t
    a = SCGPEstimator(model="line", residual_threshold=0.02, random_state=0).fit(X)
    b = SCGPEstimator(model="line", residual_threshold=0.02 * s, random_state=0).fit(Xt)
    assert np.array_equal(a.inlier_mask_, b.inlier_mask_)


def test_plane_and_circle_models():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (300, 2))
    plane = np.c_[xy, 0.2 * xy[:, 0] - 0.1 * xy[:, 1] + 0.3 + rng.normal(0, 0.003, 300)]
    X = np.vstack([plane, rng.uniform(-1, 1, (300, 3))])
    est = SCGPEstimator(model="plane", residual_threshold=0.01, random_state=0).fit(X)
    n = est.model_[:3] / est.model_[2]
    assert np.allclose(n, [-0.2, 0.1, 1.0], atol=0.01)
    ang = rng.uniform(0, 2 * np.pi, 150)
    circle = np.c_[1 + 2 * np.cos(ang), -1 + 2 * np.sin(ang)] + rng.normal(0, 0.01, (150, 2))
    X = np.vstack([circle, rng.uniform(-3, 3, (150, 2))])
    est = SCGPEstimator(model="circle", residual_threshold=0.03, random_state=0).fit(X)
    assert np.allclose(est.model_, [1, -1, 2], atol=0.01)


def test_pipeline_gridsearch_clone_pickle():
    X, truth = corrupted_line()
    pipe = make_pipeline(FunctionTransformer(), SCGPEstimator(model="line", random_state=0))
    labels = pipe.fit_predict(X)
    assert labels.shape == (len(X),)

    def inlier_recall(estimator, X_, y_=None):
        return float(np.mean(estimator.predict(X_)[: len(X_) // 2] == 1))

    search = GridSearchCV(
        SCGPEstimator(model="line", random_state=0),
        {"residual_threshold": [0.001, 0.03]},
        scoring=inlier_recall,
        cv=3,
    ).fit(X)
    assert search.best_params_["residual_threshold"] == 0.03

    est = SCGPEstimator(model="line", residual_threshold=0.03, random_state=0).fit(X)
    copy = clone(est)
    assert not hasattr(copy, "model_") and copy.get_params() == est.get_params()
    restored = pickle.loads(pickle.dumps(est))
    assert np.array_equal(restored.predict(X), est.predict(X))
    assert np.array_equal(restored.decision_function(X), est.decision_function(X))


def test_bad_input_is_a_clear_value_error():
    X, _ = corrupted_line()
    with pytest.raises(ValueError, match="NaN|infinity"):
        SCGPEstimator(model="line").fit(np.r_[X, [[np.nan, 0]]])
    with pytest.raises(ValueError, match="1 sample"):
        SCGPEstimator(model="line").fit(X[:1])
    with pytest.raises(ValueError, match="columns|features"):
        SCGPEstimator(model="line").fit(np.c_[X, X])
    with pytest.raises(ValueError, match="model"):
        SCGPEstimator(model="no-such-model").fit(X)
    with pytest.raises(ValueError, match="residual_threshold"):
        SCGPEstimator(model="line", residual_threshold=-1).fit(X)
    with pytest.raises(ValueError, match="n_hypotheses"):
        SCGPEstimator(model="line", n_hypotheses=0).fit(X)
    with pytest.raises(ValueError, match="degenerate|identical"):
        SCGPEstimator(model="line", residual_threshold=0.1).fit(np.ones((20, 2)))


def test_parameter_validation_is_remembered_only_when_it_passes():
    """Validation of plain values is memoized; a bad value fails on every fit, an
    equal value of a type the constraint refuses is not taken for a valid one, and
    a value changed between fits (set_params) is checked again."""
    X, _ = corrupted_line()
    est = SCGPEstimator(model="line", residual_threshold=0.5, random_state=0)
    for _ in range(2):
        with pytest.raises(ValueError, match="kernel"):
            clone(est).set_params(kernel="nope").fit(X)
        est.fit(X)
    with pytest.raises(ValueError, match="refine"):
        clone(est).set_params(refine=1).fit(X)  # 1 == True, but not a bool
    with pytest.raises(ValueError, match="n_hypotheses"):
        est.set_params(n_hypotheses=-3).fit(X)
    assert est.set_params(n_hypotheses=50).fit(X).inlier_mask_.sum() > 100


def sklearn_corrupted_line():
    """The data of scikit-learn's RANSAC tests (sklearn/linear_model/tests/test_ransac.py)."""
    X = np.arange(-200, 200)
    y = 0.2 * X + 20
    data = np.column_stack([X, y]).astype(float)
    rng = np.random.RandomState(1000)
    outliers = np.unique(rng.randint(len(X), size=200))
    data[outliers, :] += 50 + rng.rand(len(outliers), 2) * 10
    return data[:, :1], data[:, 1], outliers


def test_regressor_swap_gives_ransacs_inliers():
    X, y, outliers = sklearn_corrupted_line()
    kwargs = dict(min_samples=2, residual_threshold=5, random_state=0)
    ransac = RANSACRegressor(LinearRegression(), **kwargs).fit(X, y)
    scgp = SCGPRegressor(LinearRegression(), **kwargs).fit(X, y)
    reference = np.ones(len(X), bool)
    reference[outliers] = False
    assert np.array_equal(ransac.inlier_mask_, reference)
    assert np.array_equal(scgp.inlier_mask_, reference)
    assert np.allclose(scgp.estimator_.coef_, [0.2]) and np.isclose(scgp.estimator_.intercept_, 20)
    assert scgp.n_trials_ >= 1 and scgp.score(X[reference], y[reference]) > 0.999


def test_regressor_accepts_every_ransac_argument():
    import inspect

    ransac_params = set(inspect.signature(RANSACRegressor).parameters)
    assert ransac_params <= set(inspect.signature(SCGPRegressor).parameters)
    X, y, outliers = sklearn_corrupted_line()
    reg = SCGPRegressor(
        estimator=LinearRegression(),
        min_samples=0.01,
        residual_threshold=5.0,
        is_data_valid=lambda Xs, ys: True,
        is_model_valid=lambda e, Xs, ys: True,
        max_trials=50,
        max_skips=10,
        stop_n_inliers=1000,
        stop_score=2.0,
        stop_probability=0.999,
        loss="squared_error",
        random_state=np.random.RandomState(0),
    ).fit(X, y)
    reference = np.ones(len(X), bool)
    reference[outliers] = False
    assert np.array_equal(reg.inlier_mask_, reference)


def test_regressor_mad_zero_threshold_and_errors():
    # Over half the targets are identical, so the MAD is 0 (scikit-learn issue 16147).
    X = np.arange(100, dtype=float)[:, None]
    y = np.zeros(100)
    y[:30] = np.arange(30) * 3.0
    reg = SCGPRegressor(random_state=0).fit(X, y)
    assert reg.residual_threshold_ > 0 and reg.inlier_mask_[30:].all()
    with pytest.raises(ValueError, match="min_samples"):
        SCGPRegressor(min_samples=500).fit(X, y)
    with pytest.raises(ValueError, match="could not find a valid consensus set"):
        SCGPRegressor(is_data_valid=lambda Xs, ys: False, random_state=0).fit(X, y)
    with pytest.raises(ValueError, match="max_skips"):
        SCGPRegressor(is_model_valid=lambda e, Xs, ys: False, max_skips=3, random_state=0).fit(X, y)
    with pytest.raises(ValueError, match="min_samples"):
        SCGPRegressor(estimator=GridSearchCV(LinearRegression(), {"fit_intercept": [True]})).fit(
            X, y
        )


def test_regressor_custom_loss_values_and_shape():
    """A callable loss is RANSACRegressor's: NaN is an outlier, the caller's arrays are
    not written (even by a loss that returns one of them), one value per sample."""
    X, y, outliers = sklearn_corrupted_line()
    y_before = y.copy()
    kwargs = dict(min_samples=2, residual_threshold=5, random_state=0)

    def loss(y_true, y_pred):
        out = np.abs(y_true - y_pred)
        out[::50] = np.nan
        return out

    reg = SCGPRegressor(loss=loss, **kwargs).fit(X, y)
    nan_rows = np.zeros(len(y), bool)
    nan_rows[::50] = True
    assert not reg.inlier_mask_[nan_rows].any() and not reg.inlier_mask_[outliers].any()
    SCGPRegressor(loss=lambda y_true, y_pred: y_true, residual_threshold=1e9,
                  random_state=0).fit(X, y)
    assert np.array_equal(y, y_before)
    with pytest.raises(ValueError, match="one value per sample"):
        SCGPRegressor(loss=lambda y_true, y_pred: np.abs(y_true - y_pred)[:, None],
                      **kwargs).fit(X, y)


def test_regressor_multioutput_sparse_and_weights():
    import scipy.sparse as sp

    X, y, outliers = sklearn_corrupted_line()
    Y = np.c_[y, 2 * y]
    reg = SCGPRegressor(min_samples=2, residual_threshold=15, random_state=0).fit(X, Y)
    assert reg.predict(X).shape == (len(X), 2)
    assert not reg.inlier_mask_[outliers].any()
    sparse = SCGPRegressor(min_samples=2, residual_threshold=5, random_state=0).fit(
        sp.csr_matrix(X), y
    )
    assert not sparse.inlier_mask_[outliers].any()
    weighted = SCGPRegressor(min_samples=2, residual_threshold=5, random_state=0).fit(
        X, y, sample_weight=np.ones(len(y))
    )
    assert np.array_equal(weighted.inlier_mask_, sparse.inlier_mask_)


def test_tiny_threshold_does_not_warn() -> None:
    # Found by the long property run: -2 r²/t² overflowed with t = 2e-156.
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (40, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            SCGPEstimator("line", residual_threshold=2.29e-156, random_state=0).fit(X)
        except ValueError:
            pass  # no model within such a threshold is a valid answer


def test_contamination_sets_offset_like_isolation_forest():
    """``contamination`` follows IsolationForest's rule: ``offset_`` is the
    ``100 * contamination`` percentile of the training scores, so that share
    of the training data is predicted -1; "auto" keeps the model's inliers."""
    from sklearn.ensemble import IsolationForest

    X, truth = corrupted_line(seed=3, outlier_ratio=0.3)
    auto = SCGPEstimator(model="line", residual_threshold=0.03, random_state=0).fit(X)
    assert auto.offset_ == -auto.residual_threshold_
    assert np.array_equal(auto.predict(X) == 1, auto.inlier_mask_)
    for c in (0.1, 0.3, 0.5):
        est = SCGPEstimator(
            model="line", residual_threshold=0.03, random_state=0, contamination=c
        ).fit(X)
        iso = IsolationForest(contamination=c, random_state=0).fit(X)
        # The same share of outliers as scikit-learn's own detector labels.
        n_out = np.count_nonzero(est.predict(X) == -1)
        assert n_out == np.count_nonzero(iso.predict(X) == -1) == int(round(c * len(X)))
        assert est.offset_ == np.percentile(est.score_samples(X), 100 * c)
        # Only the cut moves: the fit is the "auto" fit.
        assert np.array_equal(est.model_, auto.model_)
        assert np.array_equal(est.inlier_mask_, auto.inlier_mask_)
        # The points cut are the ones farthest from the one model.
        order = np.argsort(est.residuals(X))
        assert set(np.flatnonzero(est.predict(X) == -1)) == set(order[-n_out:])
    # At the true outlier share, the cut is the model's (nearly).
    est = SCGPEstimator(model="line", residual_threshold=0.03, random_state=0, contamination=0.3)
    labels = est.fit_predict(X) == 1
    assert np.count_nonzero(labels != truth) <= 0.05 * len(X)


@pytest.mark.parametrize("bad", [0.0, 0.6, -0.1, 1, "high"])
def test_contamination_out_of_range_is_a_value_error(bad):
    X, _ = corrupted_line()
    with pytest.raises(ValueError, match="contamination"):
        SCGPEstimator(model="line", residual_threshold=0.03, contamination=bad).fit(X)


def _noisy_line(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-10, 10, (n, 1))
    y = 0.7 * X[:, 0] - 2 + rng.normal(0, 0.05, n)
    outlier = rng.random(n) < 0.4
    y[outlier] = rng.uniform(-20, 20, int(outlier.sum()))
    return X, y, ~outlier


def test_regressor_subsampled_affinity_gives_the_full_answer():
    # Above max_spectral_points the affinity covers a subset; the inliers,
    # classified by loss over every sample, are those of the full affinity.
    X, y, truth = _noisy_line(3000)
    kwargs = dict(residual_threshold=0.2, max_trials=60, random_state=0)
    full = SCGPRegressor(**kwargs).fit(X, y)
    sub = SCGPRegressor(max_spectral_points=500, **kwargs).fit(X, y)
    assert sub.inlier_mask_.shape == (3000,)
    np.testing.assert_array_equal(sub.inlier_mask_, full.inlier_mask_)
    assert np.mean(sub.inlier_mask_ == truth) > 0.98
    # The indicator covers every sample and separates them as the full one does.
    assert sub.inlier_scores_.shape == (3000,) and sub.inlier_scores_.max() == 1.0
    assert sub.inlier_scores_[truth].min() > sub.inlier_scores_[~truth].mean()


def test_regressor_memory_does_not_grow_with_trials_times_samples():
    # 200,000 samples and 100 trials: keeping every trial's float64 losses
    # would take 160 MB; the subsampled affinity keeps 100 x 4000. The peak
    # stays within twice RANSACRegressor's on the same fit (1.5x measured;
    # 2.2x before the losses were computed in blocks and cached squared).
    X, y, _ = _noisy_line(200_000, seed=1)
    kwargs = dict(residual_threshold=0.2, max_trials=100, stop_n_inliers=10**9,
                  stop_probability=1.0, random_state=0)
    scgp = SCGPRegressor(**kwargs)
    peak = _traced_peak(lambda: scgp.fit(X, y))
    ransac_peak = _traced_peak(lambda: RANSACRegressor(**kwargs).fit(X, y))
    assert scgp.n_trials_ >= 50
    mib = 2.0**20
    assert peak < 40 * X.nbytes, f"peak {peak / mib:.0f} MiB for {X.nbytes / mib:.1f} MiB of X"
    assert peak < 2 * ransac_peak, f"peak {peak / mib:.1f} MiB, RANSAC's {ransac_peak / mib:.1f}"


def _traced_peak(call) -> int:
    import tracemalloc

    tracemalloc.start()
    try:
        call()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
