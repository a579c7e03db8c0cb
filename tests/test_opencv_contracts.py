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
