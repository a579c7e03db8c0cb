"""Hypothesis sampling, kernels, affinity construction and the fitting loop."""

from __future__ import annotations

import numpy as np
import pytest

from scgp_robust import NoModelFoundError
from scgp_robust.affinity import build_affinity, chance_level, kernel_values, remove_chance_level
from scgp_robust.engine import estimate_threshold, fit_model
from scgp_robust.hypotheses import draw_hypotheses, draw_index_samples, progressive_pool_sizes
from scgp_robust.models import get_model


@pytest.mark.parametrize("n_points,size", [(3, 3), (5, 4), (1000, 2), (10, 7)])
def test_index_samples_are_distinct_within_rows(n_points, size):
    rng = np.random.default_rng(0)
    idx = draw_index_samples(n_points, size, 500, rng)
    assert idx.shape == (500, size)
    assert idx.min() >= 0 and idx.max() < n_points
    assert all(len(set(row)) == size for row in idx.tolist())


def test_guided_and_progressive_samples_follow_their_distribution():
    rng = np.random.default_rng(0)
    p = np.zeros(100)
    p[:10] = 0.1
    idx = draw_index_samples(100, 3, 300, rng, probabilities=p)
    assert idx.max() < 10
    sizes = progressive_pool_sizes(1000, 4, 200)
    assert sizes[0] == 8 and sizes[-1] == 1000 and np.all(np.diff(sizes) >= 0)
    idx = draw_index_samples(1000, 4, 200, rng, pool_sizes=sizes)
    assert np.all(idx.max(axis=1) < sizes)


def test_too_large_sample_is_refused():
    with pytest.raises(ValueError, match="distinct"):
        draw_index_samples(3, 4, 10, np.random.default_rng(0))


def test_degenerate_data_end_in_no_hypotheses_not_a_hang():
    line = get_model("line")
    data = np.ones((50, 2))
    assert draw_hypotheses(line, data, 100, np.random.default_rng(0)).size == 0
    with pytest.raises(NoModelFoundError, match="degenerate"):
        fit_model(line, data, residual_threshold=0.1, random_state=0)


@pytest.mark.parametrize("kernel", ["gaussian", "binary", "quadratic"])
def test_kernels(kernel):
    r = np.array([0.0, 0.5, 1.0, 2.0])
    k = kernel_values(r, 1.0, kernel)
    assert k.dtype == np.float32 and k[0] == 1 and np.all(np.diff(k) <= 0)
    expected = {
        "gaussian": np.exp(-2 * r**2),
        "binary": (r <= 1).astype(float),
        "quadratic": np.maximum(0, 1 - r**2),
    }[kernel]
    assert np.allclose(k, expected, atol=1e-7)
    with pytest.raises(ValueError, match="kernel"):
        kernel_values(r, 1.0, "cosine")


def test_blocked_affinity_equals_one_shot():
    rng = np.random.default_rng(0)
    line = get_model("line")
    data = rng.uniform(-1, 1, (3000, 2))
    params = line.solve_minimal(data[rng.integers(0, 3000, (300, 2))])
    params = params[np.all(np.isfinite(params), axis=1)]
    whole = build_affinity(line.residuals, params, data, 0.1)
    blocked = build_affinity(line.residuals, params, data, 0.1, memory_budget=200_000)
    assert whole.dtype == np.float32 and np.array_equal(whole, blocked)


def test_chance_level_ignores_strong_structure():
    A = np.zeros((20, 100), dtype=np.float32)
    A[:, :] = 0.1  # every hypothesis agrees with a tenth by chance ...
    A[:5, :60] = 1.0  # ... and five right ones with the 60 inliers
    assert chance_level(A, "median") == pytest.approx(0.1)
    assert chance_level(A, "mean") > 0.2  # the mean counts the structure too
    assert chance_level(A, False) == 0
    B = remove_chance_level(A.copy(), 0.1)
    assert np.allclose(B[10], 0)


def test_fit_model_large_input_is_subsampled_and_classified():
    rng = np.random.default_rng(0)
    n = 50_000
    xy = rng.uniform(-1, 1, (n // 2, 2))
    plane = np.c_[xy, 0.3 * xy[:, 0] + 0.01 * rng.normal(size=n // 2)]
    data = np.vstack([plane, rng.uniform(-1, 1, (n // 2, 3))])
    res = fit_model(get_model("plane"), data, residual_threshold=0.03, random_state=0)
    normal = res.params[:3] / np.linalg.norm(res.params[:3])
    assert abs(abs(normal @ np.array([-0.3, 0, 1]) / np.hypot(0.3, 1)) - 1) < 1e-4
    assert res.inlier_mask.shape == (n,) and res.inlier_mask[: n // 2].mean() > 0.97
    assert res.inlier_scores.shape == (n,) and np.isfinite(res.inlier_scores).all()


def test_estimated_threshold_tracks_the_noise():
    rng = np.random.default_rng(0)
    for sigma in (0.001, 0.01, 0.1):
        x = rng.uniform(-10, 10, 300)
        data = np.c_[x, x + rng.normal(0, sigma, 300)]
        data = np.vstack([data, rng.uniform(-10, 10, (100, 2))])
        t = estimate_threshold(get_model("line"), data, random_state=0)
        assert 1.0 * sigma < t < 5 * sigma


def test_an_easy_fit_stops_at_the_confidence_bound():
    """The one loop stops once RANSAC's bound on the best inlier share is met: an easy
    fit draws far fewer samples than its budget, in one pass; confidence=1 draws all."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, 300)
    data = np.vstack([np.c_[x, 0.5 * x + 0.1 + rng.normal(0, 0.01, 300)],
                      rng.uniform(-1, 1, (100, 2))])
    kw = dict(residual_threshold=0.03, n_hypotheses=100, random_state=0)
    easy = fit_model(get_model("line"), data, **kw)
    assert easy.n_rounds == 1 and easy.n_hypotheses < 50
    every = fit_model(get_model("line"), data, confidence=1.0, **kw)
    assert every.n_hypotheses == 100 and every.n_rounds >= 2
    # The same seed gives the same answer.
    same = fit_model(get_model("line"), data, **kw)
    assert np.array_equal(same.params, easy.params)
    for res in (easy, every):
        assert res.inlier_mask[:300].mean() > 0.97 and res.inlier_mask[300:].mean() < 0.1
