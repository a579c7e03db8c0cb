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
    np.testing.assert_allclose(M, ref, rtol=1e-9, atol=1e-12)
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
