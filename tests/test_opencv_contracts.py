"""cv2's calling conventions at the adapter boundary (point layouts, UsacParams, confidence).

What a user who swaps ``cv2.findHomography`` / ``cv2.findFundamentalMat`` for
the adapters passes today: a 1 x N two-channel Mat as
``cv2.perspectiveTransform`` returns it (``(1, N, 2)``), homogeneous ``(N, 3)``
points (divided by their last coordinate, as cv2's
``convertPointsFromHomogeneous``), the ``cv2.UsacParams`` overload, and any
confidence in [0, 1]. Each layout must give the answer of the plain
``(N, 2)`` call on the same points.
"""

from __future__ import annotations

import numpy as np
import pytest

from scgp_robust.opencv import find_fundamental_mat, find_homography

H_TRUE = np.array([[1.1, 0.05, 10.0], [0.02, 0.95, -5.0], [1e-4, 2e-5, 1.0]])


def _matches(seed: int, n: int = 120):
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 500, (n, 2))
    q = np.c_[src, np.ones(n)] @ H_TRUE.T
    dst = q[:, :2] / q[:, 2:] + rng.normal(0, 0.5, (n, 2))
    dst[: n // 3] = rng.uniform(0, 500, (n // 3, 2))
    return src, dst


@pytest.mark.parametrize("fn", [find_homography, find_fundamental_mat])
@pytest.mark.parametrize("layout", ["1xNx2", "Nx1x2", "list"])
def test_point_layouts_give_the_same_answer(fn, layout: str) -> None:
    src, dst = _matches(0)
    ref, ref_mask = fn(src, dst, 8, 1.0)
    convert = {
        "1xNx2": lambda a: a.reshape(1, -1, 2),
        "Nx1x2": lambda a: a.reshape(-1, 1, 2),
        "list": lambda a: a.tolist(),
    }[layout]
    M, mask = fn(convert(src), convert(dst), 8, 1.0)
    np.testing.assert_allclose(M, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(mask, ref_mask)
    assert mask.shape == (len(src), 1)


@pytest.mark.parametrize("fn", [find_homography, find_fundamental_mat])
def test_homogeneous_points_are_dehomogenized(fn) -> None:
    src, dst = _matches(1)
    w1 = np.random.default_rng(2).uniform(0.5, 2.0, (len(src), 1))
    w2 = np.random.default_rng(3).uniform(0.5, 2.0, (len(src), 1))
    ref, ref_mask = fn(src, dst, 8, 1.0)
    M, mask = fn(np.c_[src, np.ones(len(src))] * w1, np.c_[dst, np.ones(len(dst))] * w2, 8, 1.0)
    # Dehomogenizing rounds the points; F's last Levenberg-Marquardt polish
    # carries that to about 1e-7 of the matrix (its steps are finite
    # differences), far below a pixel.
    np.testing.assert_allclose(M, ref, rtol=1e-6, atol=1e-10)
    np.testing.assert_array_equal(mask, ref_mask)
    M, mask = fn((np.c_[src, np.ones(len(src))] * w1)[None], np.c_[dst, np.ones(len(dst))][None],
                 8, 1.0)
    np.testing.assert_array_equal(mask, ref_mask)


def test_affine_rejects_three_columns() -> None:
    # estimateAffine2D takes 2-D points only (cv2 raises on 3-channel input).
    from scgp_robust.opencv import estimate_affine_2d

    src, dst = _matches(4)
    with pytest.raises(ValueError):
        estimate_affine_2d(np.c_[src, np.ones(len(src))], np.c_[dst, np.ones(len(dst))])


@pytest.mark.parametrize("fn", [find_homography, find_fundamental_mat])
def test_usac_params_overload(fn) -> None:
    cv2 = pytest.importorskip("cv2")
    src, dst = _matches(5)
    params = cv2.UsacParams()
    params.threshold, params.confidence, params.maxIterations = 0.7, 0.999, 700
    M, mask = fn(src, dst, params)
    ref, ref_mask = fn(src, dst, 8, 0.7, 0.999, 700) if fn is find_fundamental_mat else fn(
        src, dst, 8, 0.7, None, 700, 0.999
    )
    np.testing.assert_array_equal(M, ref)
    np.testing.assert_array_equal(mask, ref_mask)
    # The params' threshold, not the 3 px default, decides the mask.
    _, loose = fn(src, dst, 8, 3.0)
    assert mask.sum() < loose.sum()


@pytest.mark.parametrize("confidence", [0, 0.0, 0.5, 1, 1.0])
def test_any_confidence_in_the_unit_interval(confidence) -> None:
    src, dst = _matches(6)
    H, mask = find_homography(src, dst, 8, 3.0, confidence=confidence)
    assert H is not None and mask.sum() >= len(src) // 2


@pytest.mark.parametrize("confidence", [-0.1, 1.5, float("nan"), True, "high"])
def test_confidence_outside_the_unit_interval_is_an_error(confidence) -> None:
    src, dst = _matches(7)
    with pytest.raises(ValueError, match="confidence"):
        find_homography(src, dst, 8, 3.0, confidence=confidence)


# --------------------------------------------------------------------------
# SCGPEstimator reads image points through the adapters' conversion
# --------------------------------------------------------------------------

A_TRUE = np.array([[0.9, -0.2, 15.0], [0.25, 1.1, -8.0]])
S_TRUE = np.array([[0.95, -0.3, 12.0], [0.3, 0.95, 4.0]])


def _model_matches(model: str, seed: int = 8, n: int = 120):
    """Matches of ``model`` with a third of them replaced by uniform outliers."""
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 500, (n, 2))
    if model == "affine":
        dst = src @ A_TRUE[:, :2].T + A_TRUE[:, 2]
    elif model == "similarity":
        dst = src @ S_TRUE[:, :2].T + S_TRUE[:, 2]
    elif model == "homography":
        q = np.c_[src, np.ones(n)] @ H_TRUE.T
        dst = q[:, :2] / q[:, 2:]
    else:  # two views of a random scene
        X = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(4, 8, n)]
        K = np.array([[500.0, 0, 250], [0, 500, 250], [0, 0, 1]])
        a = 0.15
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        x1, x2 = X @ K.T, (X @ R.T + [-1.0, 0.1, 0.2]) @ K.T
        src, dst = x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:]
    dst = dst + rng.normal(0, 0.3, dst.shape)
    dst[: n // 3] = rng.uniform(0, 500, (n // 3, 2))
    return src, dst


_ADAPTER_OF = {
    "homography": lambda s, d: find_homography(s, d, 8, 1.0),
    "fundamental": lambda s, d: find_fundamental_mat(s, d, 8, 1.0),
    "affine": lambda s, d: _affine()[0](s, d, None, 8, 1.0),
    "similarity": lambda s, d: _affine()[1](s, d, None, 8, 1.0),
}


def _affine():
    from scgp_robust.opencv import estimate_affine_2d, estimate_affine_partial_2d

    return estimate_affine_2d, estimate_affine_partial_2d


@pytest.mark.parametrize("model", ["homography", "fundamental", "affine", "similarity"])
@pytest.mark.parametrize("layout", ["1xNx2", "Nx1x2", "list", "homogeneous"])
def test_estimator_takes_the_adapters_layouts(model: str, layout: str) -> None:
    """SCGPEstimator's paired 2-D models read every layout the adapters read, alike."""
    from scgp_robust import SCGPEstimator

    src, dst = _model_matches(model)
    if layout == "homogeneous" and model in ("affine", "similarity"):
        # cv2's estimateAffine2D has no homogeneous layout; neither has the model.
        with pytest.raises(ValueError, match="X"):
            SCGPEstimator(model=model, residual_threshold=1.0).fit(
                np.c_[src, np.ones(len(src))], dst
            )
        return
    convert = {
        "1xNx2": lambda a: a.reshape(1, -1, 2),
        "Nx1x2": lambda a: a.reshape(-1, 1, 2),
        "list": lambda a: a.tolist(),
        "homogeneous": lambda a: np.c_[a, np.ones(len(a))] * 3.0,
    }[layout]

    def fitted(a, b):
        return SCGPEstimator(model=model, residual_threshold=1.0, random_state=0).fit(a, b)

    ref = fitted(src, dst)
    est = fitted(convert(src), convert(dst))
    np.testing.assert_allclose(est.model_, ref.model_, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(est.inlier_mask_, ref.inlier_mask_)
    np.testing.assert_array_equal(est.predict(convert(src), convert(dst)), ref.predict(src, dst))
    assert est.n_features_in_ == 4
    # The same loop and seed as the adapter: its mask, from the same points.
    M, mask = _ADAPTER_OF[model](convert(src), convert(dst))
    np.testing.assert_array_equal(mask.ravel().astype(bool), est.inlier_mask_)
    assert est.inlier_mask_[len(src) // 3 :].mean() > 0.9


def test_estimator_layout_errors_name_the_argument() -> None:
    from scgp_robust import SCGPEstimator

    src, dst = _model_matches("homography")
    est = SCGPEstimator(model="homography", residual_threshold=1.0)
    with pytest.raises(ValueError, match="y"):
        est.fit(src, dst[:-1])
    with pytest.raises(ValueError, match="X"):
        est.fit(np.stack([src, src]), dst)  # (2, N, 2) is two point sets, not one
    bad = dst.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="y"):
        est.fit(src, bad)


# --------------------------------------------------------------------------
# method: what cv2 runs for each flag
# --------------------------------------------------------------------------

_LMEDS_CALLS = {
    "homography": lambda s, d, t: find_homography(s, d, 4, t),
    "affine": lambda s, d, t: _affine()[0](s, d, None, 4, t),
    "similarity": lambda s, d, t: _affine()[1](s, d, None, 4, t),
    "fundamental": lambda s, d, t: find_fundamental_mat(s, d, 4, t),
}


def _lmeds_scale(r2: np.ndarray, m: int) -> float:
    """cv2's LMedS threshold (ptsetreg.cpp) from the squared residuals of one model."""
    n = len(r2)
    med = float(np.partition(r2, n // 2)[n // 2])
    return max(2.5 * 1.4826 * (1 + 5.0 / (n - m)) * np.sqrt(med), 0.001)


@pytest.mark.parametrize("model", ["homography", "affine", "similarity", "fundamental"])
def test_lmeds_uses_no_threshold(model: str) -> None:
    """cv2.LMEDS ignores ransacReprojThreshold: 0.2 px and 50 px give one answer."""
    src, dst = _model_matches(model, seed=11)
    M1, m1 = _LMEDS_CALLS[model](src, dst, 0.2)
    M2, m2 = _LMEDS_CALLS[model](src, dst, 50.0)
    np.testing.assert_array_equal(M1, M2)
    np.testing.assert_array_equal(m1, m2)
    assert m1[len(src) // 3 :].mean() > 0.9 and m1[: len(src) // 3].mean() < 0.1


@pytest.mark.parametrize("model", ["homography", "affine", "similarity"])
def test_lmeds_inliers_are_within_cv2s_median_threshold(model: str) -> None:
    """The mask is cv2's rule: residual within 2.5 * 1.4826 * (1 + 5 / (N - m)) * sqrt(median).

    Measured against the threshold that rule gives for the true model: every
    point well inside it is an inlier, none far outside it is.
    """
    from scgp_robust.models.affine import Affine2D, PartialAffine2D
    from scgp_robust.models.homography import Homography

    geo = {"homography": Homography(residual="reprojection"), "affine": Affine2D(),
           "similarity": PartialAffine2D()}[model]
    truth = {"homography": H_TRUE.ravel(), "affine": A_TRUE.ravel(),
             "similarity": S_TRUE.ravel()}[model]
    for seed in range(3):
        src, dst = _model_matches(model, seed=seed)
        # A threshold of 0.2 px would drop most inliers, were it used.
        M, mask = _LMEDS_CALLS[model](src, dst, 0.2)
        r_true = geo.residuals(truth, np.c_[src, dst])
        t_true = _lmeds_scale(r_true**2, geo.min_samples)
        assert 1.0 < t_true < 3.0  # 0.3 px noise: a threshold of a few noise widths
        r = geo.residuals(M.ravel(), np.c_[src, dst])
        inl = mask.ravel().astype(bool)
        assert r[inl].max() <= 1.5 * t_true
        assert inl[r <= 0.7 * t_true].all()


@pytest.mark.parametrize("model", ["homography", "affine", "similarity", "fundamental"])
def test_lmeds_mask_matches_cv2(model: str) -> None:
    """On the same float32 matches cv2's LMEDS keeps the same points (F: within 5 %)."""
    cv2 = pytest.importorskip("cv2")
    theirs = {
        "homography": lambda s, d: cv2.findHomography(s, d, cv2.LMEDS),
        "affine": lambda s, d: cv2.estimateAffine2D(s, d, method=cv2.LMEDS),
        "similarity": lambda s, d: cv2.estimateAffinePartial2D(s, d, method=cv2.LMEDS),
        "fundamental": lambda s, d: cv2.findFundamentalMat(s, d, cv2.FM_LMEDS),
    }[model]
    for seed in range(3):
        src, dst = (a.astype(np.float32) for a in _model_matches(model, seed=seed))
        _, mask = _LMEDS_CALLS[model](src, dst, 3.0)
        _, ref = theirs(src, dst)
        differ = int(np.count_nonzero(mask.ravel() != ref.ravel()))
        # cv2's F error is the larger epipolar distance, ours the Sampson one.
        assert differ <= (0.05 * len(src) if model == "fundamental" else 1), (seed, differ)


def _stereo7(seed: int, n: int = 7):
    src, dst = _model_matches("fundamental", seed=seed, n=3 * n)
    return src[n : 2 * n].astype(np.float32), dst[n : 2 * n].astype(np.float32)  # inliers only


@pytest.mark.parametrize("method", [1, 2, 4, 8])
def test_seven_points_give_every_solution_like_cv2(method: int) -> None:
    """findFundamentalMat on 7 points returns each 7-point solution, stacked (3k, 3), as cv2."""
    cv2 = pytest.importorskip("cv2")
    shapes = set()
    for seed in range(6):
        src, dst = _stereo7(seed)
        F, mask = find_fundamental_mat(src, dst, method, 3.0)
        Fc, _ = cv2.findFundamentalMat(src, dst, method, 3.0)
        assert F.shape == Fc.shape and mask.shape == (7, 1) and mask.all()
        shapes.add(F.shape)
        ours, ref = F.reshape(-1, 3, 3), Fc.reshape(-1, 3, 3)
        for f in ours:  # the order of the roots may differ
            assert min(np.abs(f - g).max() for g in ref) <= 1e-9 * np.abs(f).max()
            x1, x2 = np.c_[src, np.ones(7)], np.c_[dst, np.ones(7)]
            assert np.abs(np.einsum("ij,jk,ik->i", x2, f, x1)).max() < 1e-6 * np.abs(f).max()
    assert (9, 3) in shapes  # three real roots occur on these seeds


def test_eight_point_method_is_least_squares_like_cv2() -> None:
    cv2 = pytest.importorskip("cv2")
    src, dst = _model_matches("fundamental", seed=2)
    src, dst = src[40:].astype(np.float32), dst[40:].astype(np.float32)  # inliers, 0.3 px noise
    F, mask = find_fundamental_mat(src, dst, cv2.FM_8POINT)
    Fc, _ = cv2.findFundamentalMat(src, dst, cv2.FM_8POINT)
    np.testing.assert_allclose(F, Fc, rtol=0, atol=1e-9 * np.abs(Fc).max())
    assert mask.all() and F[2, 2] == 1.0


def test_fm_ransac_below_15_points_is_least_median_as_in_cv2() -> None:
    """fundam.cpp runs LMedS for FM_RANSAC with fewer than 15 points (and FM_7POINT beyond 7)."""
    src, dst = _model_matches("fundamental", seed=3, n=36)
    src, dst = src[:14], dst[:14]
    lmeds = find_fundamental_mat(src, dst, 4, 3.0)
    for method, thr in ((8, 0.05), (8, 30.0), (1, 3.0), (10, 3.0)):  # 10 = FM_RANSAC | FM_8POINT
        F, mask = find_fundamental_mat(src, dst, method, thr)
        np.testing.assert_array_equal(F, lmeds[0])
        np.testing.assert_array_equal(mask, lmeds[1])
    # From 15 points on FM_RANSAC takes the threshold.
    src, dst = _model_matches("fundamental", seed=3)
    assert find_fundamental_mat(src, dst, 8, 0.3)[1].sum() < find_fundamental_mat(
        src, dst, 8, 3.0
    )[1].sum()


def test_estimate_affine_2d_usac_params_overload() -> None:
    """cv2's estimateAffine2D(from_, to, params): threshold, confidence, maxIterations."""
    cv2 = pytest.importorskip("cv2")
    from scgp_robust.opencv import estimate_affine_2d

    src, dst = _model_matches("affine", seed=5)
    params = cv2.UsacParams()
    params.threshold, params.confidence, params.maxIterations = 0.4, 0.999, 700
    M, mask = estimate_affine_2d(src, dst, params)
    ref, ref_mask = estimate_affine_2d(src, dst, None, 8, 0.4, 700, 0.999)
    np.testing.assert_array_equal(M, ref)
    np.testing.assert_array_equal(mask, ref_mask)
    assert mask.sum() < estimate_affine_2d(src, dst, None, 8, 3.0)[1].sum()


def test_minimal_sets_are_solved_exactly_as_cv2() -> None:
    """With exactly the minimal number of points cv2 solves them without sample checks."""
    cv2 = pytest.importorskip("cv2")
    from scgp_robust.opencv import estimate_affine_2d, estimate_affine_partial_2d

    src = np.array([[1.2, 5.7], [3.4, 3.1], [1.9, 3.6]], np.float32)
    # |det| = 1e-3: the destination triangle is nearly flat, the map is still exact.
    A = np.array([[1.0, 2.0, 0.5], [1.0, 2.001, -0.3]])
    dst = (src @ A[:, :2].T + A[:, 2]).astype(np.float32)
    for method in (8, 4):
        M, mask = estimate_affine_2d(src, dst, None, method)
        Mc, _ = cv2.estimateAffine2D(src, dst, method=method)
        np.testing.assert_allclose(M, Mc, atol=1e-6)
        np.testing.assert_allclose(M, A, atol=1e-3)
        assert mask.all()
    # A zero-scale similarity (every point to one point) is cv2's answer too.
    src3 = np.array([[1, 5], [3, 3], [2, 4]], np.int32)
    dst3 = np.array([[2, -1]] * 3, np.int32)
    for method in (8, 4):
        M, mask = estimate_affine_partial_2d(src3, dst3, None, method)
        Mc, maskc = cv2.estimateAffinePartial2D(src3, dst3, method=method)
        np.testing.assert_allclose(M, [[0, 0, 2], [0, 0, -1]], atol=1e-12)
        np.testing.assert_allclose(Mc, M, atol=1e-6)
        assert mask.all() and maskc.all()


@pytest.mark.parametrize("noise", [0.0, 0.01, 0.1])
@pytest.mark.parametrize("method", [8, 4, 2])
def test_fundamental_on_collinear_pairs_is_none(noise: float, method: int) -> None:
    """20 matches on one 3-D line (collinear in both images) determine no F: (None, zero mask)."""
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 100, 20)
    p1 = np.c_[t, 0.5 * t + 3] + rng.normal(0, noise, (20, 2))
    p2 = np.c_[2 * t + 1, -t + 50] + rng.normal(0, noise, (20, 2))
    F, mask = find_fundamental_mat(p1, p2, method, 3.0)
    assert F is None
    assert mask.shape == (20, 1) and not mask.any()


def test_affine_on_collinear_points_is_none() -> None:
    """Collinear sources fix no affine map; cv2 returns a non-finite matrix for three of them."""
    from scgp_robust.opencv import estimate_affine_2d

    line = np.c_[np.arange(3.0), 2 * np.arange(3.0) + 1]
    for n_points, src in ((3, line), (20, np.c_[np.arange(20.0), 2 * np.arange(20.0)])):
        for method in (8, 4):
            M, mask = estimate_affine_2d(src, src + 5.0, None, method)
            assert M is None and mask.shape == (n_points, 1) and not mask.any()


def test_fundamental_confidence_0_and_1_mean_0_99_as_in_cv2(monkeypatch) -> None:
    """fundam.cpp replaces a confidence outside (DBL_EPSILON, 1 - DBL_EPSILON) by 0.99."""
    import scgp_robust.opencv as so

    src, dst = _model_matches("fundamental", seed=11, n=200)
    dst[:140] = np.random.default_rng(11).uniform(0, 500, (140, 2))  # 30 % inliers
    ref = find_fundamental_mat(src, dst, 8, 1.0, 0.99)
    assert ref[1][140:].all()
    seen = []
    loop = so.fit_correspondences

    def spy(*args, **kwargs):
        seen.append(kwargs["confidence"])
        return loop(*args, **kwargs)

    monkeypatch.setattr(so, "fit_correspondences", spy)
    for confidence in (0, 0.0, 1, 1.0):
        F, mask = find_fundamental_mat(src, dst, 8, 1.0, confidence)
        np.testing.assert_array_equal(F, ref[0])
        np.testing.assert_array_equal(mask, ref[1])
    # Elsewhere in [0, 1] it is the confidence asked for (and findHomography
    # keeps 0 as one round); outside [0, 1] it is an error.
    find_fundamental_mat(src, dst, 8, 1.0, 1e-6)
    find_homography(src, dst, 8, 1.0, confidence=0.0)
    assert seen == [0.99] * 4 + [1e-6, 0.0]
    with pytest.raises(ValueError, match="confidence"):
        find_fundamental_mat(src, dst, 8, 1.0, 1.5)

def test_estimator_fundamental_on_collinear_pairs_finds_no_model() -> None:
    """SCGPEstimator('fundamental') follows the adapter: inliers on one 3-D line, no model."""
    from scgp_robust import SCGPEstimator
    from scgp_robust._validation import NoModelFoundError

    rng = np.random.default_rng(0)
    t = rng.uniform(0, 100, 20)
    p1 = np.c_[t, 0.5 * t + 3] + rng.normal(0, 0.1, (20, 2))
    p2 = np.c_[2 * t + 1, -t + 50] + rng.normal(0, 0.1, (20, 2))
    with pytest.raises(NoModelFoundError):
        SCGPEstimator(model="fundamental", residual_threshold=3.0, random_state=0).fit(p1, p2)
