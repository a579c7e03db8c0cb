"""``n_jobs`` on the estimators: scikit-learn's reading, threads really used, same results."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from sklearn.linear_model import LinearRegression

from scgp_robust import SCGPEstimator, SCGPRegressor
from scgp_robust._threads import effective_n_jobs
from scgp_robust.models.registry import get_model
from scgp_robust.pairwise import limit_threads, pairwise_threads


def _two_threads_possible() -> bool:
    with limit_threads(2):
        return pairwise_threads() >= 2


needs_two = pytest.mark.skipif(
    not _two_threads_possible(),
    reason="fewer than 2 block threads allowed here (CPUs, OMP_NUM_THREADS or threadpoolctl)",
)


class _RecordingPlane(type(get_model("plane"))):
    """The plane model, recording the threads its residuals run in."""

    threads: set[str] = set()  # noqa: RUF012 - reset by each test run

    def residuals(self, params, data):
        _RecordingPlane.threads.add(threading.current_thread().name)
        return super().residuals(params, data)


class _RecordingRegression(LinearRegression):
    """LinearRegression recording the threads of its predictions and the thread count."""

    seen: set[str] = set()  # noqa: RUF012 - shared by the clones the regressor makes
    counts: set[int] = set()  # noqa: RUF012

    def predict(self, X):
        _RecordingRegression.seen.add(threading.current_thread().name)
        _RecordingRegression.counts.add(pairwise_threads())
        return super().predict(X)


def _plane_points(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    P = rng.uniform(-1, 1, (n, 3))
    on = rng.random(n) < 0.5
    P[on, 2] = 0.2 * P[on, 0] - 0.1 * P[on, 1] + rng.normal(0, 0.005, int(on.sum()))
    return P


def _line_samples(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-10, 10, (n, 1))
    y = 0.7 * X[:, 0] - 2 + rng.normal(0, 0.05, n)
    out = rng.random(n) < 0.7
    y[out] = rng.uniform(-20, 20, int(out.sum()))
    return X, y


def test_effective_n_jobs_reads_as_scikit_learn() -> None:
    from joblib import parallel_config

    assert effective_n_jobs(None) == 1
    assert effective_n_jobs(3) == 3
    assert effective_n_jobs(-1) >= 1
    with parallel_config(n_jobs=2):
        assert effective_n_jobs(None) == 2
    with pytest.raises(ValueError, match="n_jobs"):
        effective_n_jobs(0)


@pytest.mark.parametrize("cls", [SCGPEstimator, SCGPRegressor])
def test_n_jobs_is_validated(cls) -> None:
    X, y = _line_samples(200)
    for bad in ("2", 1.5):
        with pytest.raises(ValueError, match="n_jobs"):
            cls(n_jobs=bad).fit(X, y) if cls is SCGPRegressor else cls("line", n_jobs=bad).fit(
                np.c_[X, y]
            )
    with pytest.raises(ValueError, match="n_jobs"):
        cls(n_jobs=0).fit(X, y) if cls is SCGPRegressor else cls("line", n_jobs=0).fit(np.c_[X, y])
    assert cls().get_params()["n_jobs"] is None


@needs_two
def test_estimator_n_jobs_uses_threads_and_gives_the_same_result() -> None:
    # 400 hypotheses x 4000 spectral points: above the threaded-block size.
    P = _plane_points(20_000)
    fits = {}
    for n_jobs in (None, 1, 2, -1):
        _RecordingPlane.threads = set()
        est = SCGPEstimator(_RecordingPlane(), residual_threshold=0.02, n_hypotheses=400,
                            random_state=0, n_jobs=n_jobs).fit(P)
        fits[n_jobs] = (est, set(_RecordingPlane.threads))
    main = threading.current_thread().name
    assert fits[None][1] == {main} and fits[1][1] == {main}
    assert any(name.startswith("scgp-pairwise") for name in fits[2][1])
    for n_jobs in (1, 2, -1):
        est = fits[n_jobs][0]
        np.testing.assert_array_equal(est.model_, fits[None][0].model_)
        np.testing.assert_array_equal(est.inlier_mask_, fits[None][0].inlier_mask_)
        np.testing.assert_array_equal(est.inlier_scores_, fits[None][0].inlier_scores_)


@needs_two
def test_regressor_n_jobs_uses_threads_and_gives_the_same_result() -> None:
    X, y = _line_samples(300_000)
    fits = {}
    for n_jobs in (None, 2):
        _RecordingRegression.seen, _RecordingRegression.counts = set(), set()
        reg = SCGPRegressor(_RecordingRegression(), min_samples=2, residual_threshold=0.2,
                            max_trials=20, random_state=0, n_jobs=n_jobs).fit(X, y)
        fits[n_jobs] = (reg, set(_RecordingRegression.seen), set(_RecordingRegression.counts))
    main = threading.current_thread().name
    assert fits[None][1] == {main} and fits[None][2] == {1}
    assert any(name.startswith("scgp-pairwise") for name in fits[2][1]) and fits[2][2] == {2}
    a, b = fits[None][0], fits[2][0]
    np.testing.assert_array_equal(a.estimator_.coef_, b.estimator_.coef_)
    np.testing.assert_array_equal(a.inlier_mask_, b.inlier_mask_)
    np.testing.assert_array_equal(a.inlier_scores_, b.inlier_scores_)
    assert a.n_trials_ == b.n_trials_


def test_n_jobs_cap_follows_omp_num_threads(monkeypatch) -> None:
    """n_jobs is a cap: the environment's OpenMP limit still holds inside the fit."""
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    X, y = _line_samples(2000)
    _RecordingRegression.counts = set()
    SCGPRegressor(_RecordingRegression(), min_samples=2, residual_threshold=0.2, max_trials=5,
                  random_state=0, n_jobs=-1).fit(X, y)
    assert _RecordingRegression.counts == {1}


def test_the_cap_is_read_inside_the_fit_and_only_when_asked(monkeypatch) -> None:
    """``n_jobs`` caps the block threads of the fit; joblib reads it only if a block loop asks."""
    from joblib import parallel_config

    from scgp_robust import _threads, estimators

    rng = np.random.default_rng(0)
    src = rng.uniform(0, 500, (60, 2))
    dst = src * 1.1 + 5.0 + rng.normal(0, 0.3, src.shape)
    seen: list[int] = []
    original = estimators.fit_correspondences

    def reading(*args, **kwargs):
        seen.append(pairwise_threads())
        return original(*args, **kwargs)

    free = pairwise_threads()
    monkeypatch.setattr(estimators, "fit_correspondences", reading)
    SCGPEstimator(model="homography", residual_threshold=2.0, n_jobs=1).fit(src, dst)
    SCGPEstimator(model="homography", residual_threshold=2.0, n_jobs=2).fit(src, dst)
    with parallel_config(n_jobs=2):
        SCGPEstimator(model="homography", residual_threshold=2.0).fit(src, dst)
    assert seen == [1, min(2, free), min(2, free)]
    # Outside the fit the cap is gone again.
    assert _threads._THREAD_LIMIT.get() is None
    monkeypatch.setattr(estimators, "fit_correspondences", original)

    def no_joblib(n_jobs):
        raise AssertionError("n_jobs was resolved though no block loop asked")

    monkeypatch.setattr(_threads, "effective_n_jobs", no_joblib)
    est = SCGPEstimator(model="homography", residual_threshold=2.0).fit(src, dst)
    assert est.inlier_mask_.sum() >= 50
