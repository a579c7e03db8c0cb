"""Known failures of the anchor libraries, each reproduced on scgp_robust (and passing).

One named test per issue; the docstring cites it. Inputs follow what the
issues report (duplicated points, the crashing MAGSAC input, constant y, ...).
"""

from __future__ import annotations

import tracemalloc
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from _reliability_cases import _H, HAVE_CV2, HAVE_O3D, _apply_h, _gap_plane

from scgp_robust import NoModelFoundError, SCGPEstimator, SCGPRegressor
from scgp_robust.registration import register_correspondences

pytestmark = pytest.mark.filterwarnings("error")
needs_cv2 = pytest.mark.skipif(not HAVE_CV2, reason="OpenCV not installed")
needs_o3d = pytest.mark.skipif(not HAVE_O3D, reason="Open3D not installed")


# --------------------------------------------------------------------------
# OpenCV


@needs_cv2
def test_opencv_25546_duplicated_points_give_right_homography_and_no_outlier_inliers() -> None:
    """opencv/opencv#25546: with many duplicated points (27 copies of one target point with
    varying sources) findHomography returned a bad H and outliers in the inlier mask."""
    from scgp_robust.opencv import find_homography

    rng = np.random.default_rng(25546)
    src = rng.uniform(0, 1000, (40, 2))
    dst = _apply_h(_H, src) + rng.normal(0, 0.3, (40, 2))
    src = np.repeat(src, 3, axis=0)  # every true match duplicated three times
    dst = np.repeat(dst, 3, axis=0)
    bad_src = rng.uniform(0, 1000, (27, 2))
    bad_dst = np.tile([[583.2965087890625, 931.1444091796875]], (27, 1))  # one target point
    S = np.vstack([src, bad_src]).astype(np.float32)
    D = np.vstack([dst, bad_dst]).astype(np.float32)
    H, mask = find_homography(S, D, 8, 3.0)
    assert H is not None
    proj = _apply_h(H, S.astype(np.float64))
    err = np.linalg.norm(proj - D, axis=1)
    # every reported inlier really is one, and the true matches all are
    assert np.all(err[mask[:, 0] == 1] <= 3.0 + 1e-9)
    assert mask[:120].all()
    assert mask[120:].sum() <= 1  # at most the one bad source that happens to map there
    np.testing.assert_allclose(_apply_h(H, bad_src), _apply_h(_H, bad_src), atol=3.0)


@needs_cv2
def test_opencv_19639_magsac_input_that_crashed_returns_cleanly() -> None:
    """opencv/opencv#19639: findFundamentalMat(x, y, USAC_MAGSAC, 3, 0.99) segfaulted on
    these 7 correspondences (three target points identical). We return a model or the
    failure value, for the fundamental matrix and the homography alike."""
    import cv2

    from scgp_robust.opencv import find_fundamental_mat, find_homography

    x = np.array([[941, 890], [596, 940], [898, 941], [894, 933], [586, 938], [902, 933],
                  [887, 935]])
    y = np.array([[1416, 806], [1157, 852], [1380, 855], [1378, 843], [1145, 849],
                  [1378, 843], [1378, 843]])
    F, mask = find_fundamental_mat(x, y, cv2.USAC_MAGSAC, 3, 0.99)
    assert mask is not None and mask.shape == (7, 1)
    assert F is None and not mask.any() or F.shape[-1] == 3 and np.all(np.isfinite(F))
    H, hmask = find_homography(x, y, cv2.USAC_MAGSAC, 3.0)
    assert hmask.shape == (7, 1)
    assert H is None and not hmask.any() or np.all(np.isfinite(H))


@needs_cv2
def test_opencv_5551_mask_is_fresh_and_zero_when_no_inliers() -> None:
    """opencv/opencv#5551: findHomography left a caller's mask untouched (stale) when no
    solution was found. Our mask is always returned, sized (N, 1) and zeroed on failure;
    the caller's array is never written."""
    from scgp_robust.opencv import find_homography

    stale = np.ones((10, 1), np.uint8)
    H, mask = find_homography(np.ones((10, 2)), np.ones((10, 2)), 8, 3.0, mask=stale)
    assert H is None
    assert mask.shape == (10, 1) and not mask.any()
    assert stale.all() and mask is not stale
    H, mask = find_homography(np.zeros((3, 2)), np.zeros((3, 2)), 8, 3.0, stale)
    assert H is None and mask.shape == (3, 1) and not mask.any()


# --------------------------------------------------------------------------
# scikit-learn


def test_sklearn_16147_zero_mad_default_threshold_keeps_inliers() -> None:
    """scikit-learn#16147: when more than half of y is one value, the MAD of y is 0, the
    default threshold is 0 and every point with a non-zero residual is an outlier."""
    rng = np.random.default_rng(16147)
    X = rng.uniform(0, 10, (100, 1))
    y = np.zeros(100)
    y[60:] = rng.uniform(1, 5, 40)  # 60 % of y is exactly 0: MAD = 0
    assert np.median(np.abs(y - np.median(y))) == 0
    reg = SCGPRegressor(random_state=0).fit(X, y)
    assert reg.residual_threshold_ > 0
    assert reg.inlier_mask_[:60].all() and reg.inlier_mask_[60:].mean() < 0.2
    assert abs(reg.estimator_.coef_[0]) < 1e-2


def test_sklearn_22560_vertical_line_is_found_with_orthogonal_distances() -> None:
    """scikit-learn#22560: RANSACRegressor cannot fit vertical lines (vertical residuals).
    The line model measures orthogonal distance."""
    rng = np.random.default_rng(22560)
    yv = rng.uniform(-5, 5, 60)
    inl = np.c_[2.0 + rng.normal(0, 0.01, 60), yv]
    out = rng.uniform(-5, 5, (40, 2))
    out = out[np.abs(out[:, 0] - 2.0) > 0.2]
    X = np.vstack([inl, out])
    est = SCGPEstimator("line", residual_threshold=0.05, random_state=0).fit(X)
    a, b, c = est.model_
    assert abs(abs(a) - 1) < 1e-4 and abs(b) < 1e-2 and abs(-c / a - 2.0) < 0.01
    assert est.inlier_mask_[:60].all() and not est.inlier_mask_[60:].any()


def test_sklearn_pr7914_trials_without_inliers_are_skipped_not_fatal() -> None:
    """scikit-learn PR 7914 (issue 7908): a first trial with no inliers stopped the fit
    with an error. With min_samples=3 and a tiny threshold most trials have no inliers."""
    rng = np.random.default_rng(7914)
    X = rng.uniform(-1, 1, (40, 1))
    y = 3 * X[:, 0] - 1
    y[20:] = rng.uniform(-4, 4, 20)
    reg = SCGPRegressor(min_samples=3, residual_threshold=1e-9, max_trials=300,
                        stop_probability=1.0, random_state=0).fit(X, y)
    assert reg.n_skips_no_inliers_ > 0
    assert reg.inlier_mask_[:20].all() and not reg.inlier_mask_[20:].any()


# --------------------------------------------------------------------------
# scikit-image

_SKIMAGE_4816 = np.array(
    [[943.0, 1374.5], [1518.0, 3293.5], [749.0, 3450.5], [2237.0, 3578.5], [1022.0, 3668.5]]
)


def test_skimage_4816_no_sample_with_inliers_is_a_clean_error_or_a_valid_model() -> None:
    """scikit-image#4816: ransac crashed (IndexError) when the best model had no inliers
    (5 points, min_samples=3, residual_threshold=2.2)."""
    X, y = _SKIMAGE_4816[:, 1:], _SKIMAGE_4816[:, 0]
    try:
        reg = SCGPRegressor(min_samples=3, residual_threshold=2.2, random_state=1523427)
        reg.fit(X, y)
    except ValueError as exc:
        assert "consensus" in str(exc)
    else:
        loss = np.abs(reg.predict(X) - y)
        assert reg.inlier_mask_.sum() >= 3 and np.all(loss[reg.inlier_mask_] <= 2.2)
    est = SCGPEstimator("line", residual_threshold=2.2, random_state=0).fit(_SKIMAGE_4816)
    assert est.inlier_mask_.sum() >= 2
    assert np.all(est.residuals(_SKIMAGE_4816)[est.inlier_mask_] <= 2.2)


def test_skimage_5572_invalid_model_is_never_returned_as_valid() -> None:
    """scikit-image#5572: ransac returned a model failing is_model_valid. A validity check
    that rejects everything is an error here, and degenerate data give no model."""
    rng = np.random.default_rng(5572)
    X = rng.uniform(0, 1, (100, 1))
    y = 0.3 * X[:, 0] + rng.uniform(-0.5, 0.5, 100)
    with pytest.raises(ValueError, match="consensus"):
        SCGPRegressor(residual_threshold=0.3, is_model_valid=lambda *a: False,
                      random_state=0).fit(X, y)
    # The estimator's analogue: collinear points admit no unique plane -> no model.
    t = np.linspace(0, 1, 1000)
    with pytest.raises(NoModelFoundError):
        SCGPEstimator("plane", residual_threshold=0.3, random_state=0).fit(
            np.c_[t, 0.3 * t, -t])


# --------------------------------------------------------------------------
# Open3D


@needs_o3d
def test_open3d_5647_7475_same_seed_same_plane_across_runs_and_threads() -> None:
    """isl-org/Open3D#5647 and #7475: segment_plane gave different results for the same seed
    from run to run and with multithreading."""
    from scgp_robust.open3d import segment_plane

    P, _ = _gap_plane(np.random.default_rng(5647), 3000, 2000)
    ref = segment_plane(P, 0.02, seed=42)
    runs = [segment_plane(P, 0.02, seed=42) for _ in range(3)]
    with ThreadPoolExecutor(max_workers=4) as pool:
        threaded = list(pool.map(lambda _: segment_plane(P, 0.02, seed=42), range(8)))
    for plane, inliers in runs + threaded:
        assert np.asarray(plane).tobytes() == np.asarray(ref[0]).tobytes()
        assert inliers == ref[1]


# --------------------------------------------------------------------------
# TEASER++


def test_teaser_11_memory_stays_bounded_at_30000_correspondences() -> None:
    """MIT-SPARK/TEASER-plusplus#11: memory grew quadratically with the number of
    correspondences (about 50 GB at 30 000). Here 30 000 at 90 % outliers, 64 MiB budget."""
    rng = np.random.default_rng(11)
    K = 30_000
    P = rng.uniform(-1, 1, (K, 3))
    Q = P + [0.2, 0.1, -0.3]
    n_out = 27_000
    Q[:n_out] = rng.uniform(-1, 1, (n_out, 3))
    tracemalloc.start()
    try:
        reg = register_correspondences(P, Q, max_correspondence_distance=0.02,
                                       memory_budget=64 * 2**20, random_state=0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert reg.inlier_mask[n_out:].mean() > 0.95
    assert peak < 256 * 2**20, f"peak {peak / 2**20:.0f} MiB (dense would be 3.6 GB)"
