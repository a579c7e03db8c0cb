"""OpenCV's ``test_usac.cpp``, the parts that apply to the adapters, ported to Python.

Upstream: opencv/opencv ``modules/calib3d/test/test_usac.cpp`` (4.x;
``modules/3d/test/test_usac.cpp`` in 5.x), with its data generator
``generatePoints`` and its check ``checkInliersMask`` (every point of the
mask within the threshold of the returned model, ``thr * 1.001``; more than
80 % of the true inliers found). Ported tests:

* ``usac_Homography.accuracy``: 1500 points, inlier ratios 0.1 ... 0.9,
  0.1 px noise, threshold 2, ``maxIters`` from RANSAC's bound with a 1.3
  margin;
* ``usac_Fundamental.accuracy``: 2000 points, ratios 0.25 ... 0.85,
  threshold 1 (Sampson error), margin 1.25;
* ``usac_Fundamental.regression_19639``: 7 matches, three of them at one
  destination point: no matrix;
* ``usac_Affine2D.accuracy``: 2000 points, ratios 0.1 ... 0.9, 0.15 px
  noise, threshold 2, ``refineIters=0``;
* ``usac_testUsacParams.accuracy``: the default ``cv2.UsacParams`` (1.5 px,
  0.99, 5000 iterations) for homography, fundamental matrix and affine map,
  each at the inlier ratio those 5000 iterations stand for.

Not ported: the essential matrix, PnP, SE2/SIM2/SO3/SE3/SIM3 (no adapter).

Deliberate adaptations:

* numpy's seeded generator replaces cv2's ``theRNG()``; the recipes are
  upstream's, including its affine scale matrix ``Matx33d(a, 0, 0, b, 0, 0,
  0, 0, 1)``, whose linear part has rank 1: every inlier destination lies
  on one line through the origin, a singular but valid map (the 3-point
  solver tests only the source triangle for degeneracy, so such samples
  are solved);
* upstream loops over the USAC flags (``USAC_DEFAULT``, ``USAC_ACCURATE``,
  ``USAC_PROSAC``, ``USAC_FAST``, ``USAC_MAGSAC``, and ``USAC_FM_8PTS``
  for F); the adapter runs one estimator for every flag, so it is called
  once per problem (with ``USAC_DEFAULT``), cv2 with every flag;
* ``usac_testUsacParams`` uses 1500 points (the 4.x file; the 5.x one
  uses 150 000).

Run with ``pytest -q tests/test_opencv_host_usac.py`` (about 6 s).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from _scenes import euler_rotation

from scgp_robust.opencv import estimate_affine_2d, find_fundamental_mat, find_homography

try:
    import cv2
except ImportError:
    cv2 = None

USAC_DEFAULT = 32
CV2_FLAGS = [32, 36, 37, 35, 38]  # USAC_DEFAULT, _ACCURATE, _PROSAC, _FAST, _MAGSAC
USAC_FM_8PTS = 34


def generate_points(
    rng: np.random.Generator, kind: str, n: int, inlier_ratio: float, noise: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Upstream's ``generatePoints`` for ``Homogr``, ``Fundam`` and ``Affine`` (one camera).

    Returns
    -------
    pts1, pts2 : ndarray of shape (n, 2)
        The first ``inl_size`` are inliers, the rest uniform in [0, 1000)².
    inl_size : int
    """
    angles = rng.uniform(-math.pi / 6, math.pi / 6, 3)  # pitch, yaw, roll
    R = euler_rotation(*angles)
    t = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(1.0, 2.0)])
    K = np.array([[rng.uniform(100, 1000), 0, 100.0],  # upstream: rng.uniform(100.0, 100.0)
                  [0, rng.uniform(100, 1000), rng.uniform(-100, 100)], [0, 0, 1]])
    inl = int(inlier_ratio * n)
    if kind == "affine":
        pts1 = rng.uniform(0, 1000, (inl, 2))
        # Matx33d sc(a, 0, 0, b, 0, 0, 0, 0, 1): row-major, a rank-1 linear part.
        sc = np.array([[rng.uniform(1, 5), 0, 0], [rng.uniform(1, 4), 0, 0], [0, 0, 1]])
        tr = np.array([[1, 0, rng.uniform(50, 500)], [0, 1, rng.uniform(50, 500)], [0, 0, 1]])
        phi = rng.uniform(0, math.pi)
        rot = np.array([[math.cos(phi), -math.sin(phi), 0],
                        [math.sin(phi), math.cos(phi), 0], [0, 0, 1]])
        A = sc @ tr @ rot
        pts2 = pts1 @ A[:2, :2].T + A[:2, 2]
    else:
        if kind == "homography":  # planar: z = 1
            X = np.c_[rng.uniform(0, 1, (inl, 2)), np.ones(inl)]
        else:
            X = rng.uniform(0, 1, (inl, 3))
        z = (X @ R.T + t)[:, 2]
        if z.min() < 0:  # updateTranslation, as upstream writes it
            t[2] -= z.min() + 1.0
        x1, x2 = X @ K.T, (X @ R.T + t) @ K.T
        pts1, pts2 = x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:]
    out = n - inl
    pts1 = np.vstack([pts1, rng.uniform(0, 1000, (out, 2))])
    pts2 = np.vstack([pts2, rng.uniform(0, 1000, (out, 2))])
    pts1 = pts1 + rng.normal(0, noise, pts1.shape)
    pts2 = pts2 + rng.normal(0, noise, pts2.shape)
    return pts1, pts2, inl


def errors(kind: str, model: np.ndarray, pts1: np.ndarray, pts2: np.ndarray) -> np.ndarray:
    """Upstream's ``getError``: reprojection error (H, affine as H) or Sampson error (F)."""
    M = np.vstack([model, [0, 0, 1]]) if model.shape == (2, 3) else model
    x1, x2 = np.c_[pts1, np.ones(len(pts1))], np.c_[pts2, np.ones(len(pts2))]
    if kind == "fundamental":
        l2, l1 = x1 @ M.T, x2 @ M
        num = np.abs(np.einsum("ij,ij->i", x2, l2))
        return num / np.sqrt(l1[:, 0] ** 2 + l1[:, 1] ** 2 + l2[:, 0] ** 2 + l2[:, 1] ** 2)
    q = x1 @ M.T
    return np.linalg.norm(q[:, :2] / q[:, 2:] - pts2, axis=1)


def inlier_mask_problems(kind: str, inl_size: int, thr: float, pts1, pts2, model, mask) -> list:
    """Upstream's ``checkInliersMask``, as a list of what is wrong (empty: passed)."""
    if model is None or mask is None:
        return ["empty model"]
    m = np.asarray(mask).ravel() != 0
    e = errors(kind, np.asarray(model, np.float64), pts1, pts2)
    problems = []
    outside = int(np.count_nonzero(e[m] >= thr * 1.001))  # ASSERT_LT(getError, thr)
    if outside:
        problems.append(f"{outside} inliers beyond {thr}")
    if not m.sum() > 0.8 * inl_size:  # "RANSAC found at least 80 % of inliers"
        problems.append(f"{int(m.sum())} of {inl_size} inliers found")
    return problems


def _max_iters(ratio: float, sample: int, margin: float, conf: float = 0.99) -> int:
    return int(margin * math.log(1 - conf) / math.log(1 - ratio**sample))


def _ratios(start: float) -> list[float]:
    """``for (double inl_ratio = start; inl_ratio < 0.91; inl_ratio += 0.1)``."""
    out, r = [], start
    while r < 0.91:
        out.append(r)
        r += 0.1
    return out


def _need_cv2() -> None:
    if cv2 is None:
        pytest.skip("cv2 is not installed")


@functools.cache
def _run_accuracy(kind: str, name: str, seed: int) -> dict[float, list]:
    """One upstream accuracy loop; failures per inlier ratio (cached: two tests read one run)."""
    n, start, sample, margin, thr, noise = {
        "homography": (1500, 0.1, 4, 1.3, 2.0, 0.1),
        "fundamental": (2000, 0.25, 7, 1.25, 1.0, 0.1),
        "affine": (2000, 0.1, 3, 1.3, 2.0, 0.15),
    }[kind]
    rng = np.random.default_rng(seed)
    failed: dict[float, list] = {}
    for ratio in _ratios(start):
        pts1, pts2, inl = generate_points(rng, kind, n, ratio, noise)
        flags = [USAC_DEFAULT] if name == "scgp_robust" else CV2_FLAGS
        if kind == "fundamental" and name == "cv2":
            flags = [*flags, USAC_FM_8PTS]
        for flag in flags:
            it = _max_iters(ratio, 8 if flag == USAC_FM_8PTS else sample, margin)
            if kind == "homography":
                fn = find_homography if name == "scgp_robust" else cv2.findHomography
                M, mask = fn(pts1, pts2, flag, thr, maxIters=it, confidence=0.99)
            elif kind == "fundamental":
                fn = find_fundamental_mat if name == "scgp_robust" else cv2.findFundamentalMat
                M, mask = fn(pts1, pts2, flag, thr, 0.99, it)
            else:
                fn = estimate_affine_2d if name == "scgp_robust" else cv2.estimateAffine2D
                M, mask = fn(pts1, pts2, method=flag, ransacReprojThreshold=thr, maxIters=it,
                             confidence=0.99, refineIters=0)
            problems = inlier_mask_problems(kind, inl, thr, pts1, pts2, M, mask)
            if problems:
                failed.setdefault(round(ratio, 2), []).append((flag, problems))
    return failed


@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_usac_homography_accuracy(name: str) -> None:
    """usac_Homography.accuracy: inliers within 2 px, > 80 % of them found, ratios 0.1-0.9."""
    if name == "cv2":
        _need_cv2()
    assert _run_accuracy("homography", name, seed=0) == {}


@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_usac_fundamental_accuracy(name: str) -> None:
    """usac_Fundamental.accuracy: Sampson error within 1 px, > 80 % found, ratios 0.25-0.85."""
    if name == "cv2":
        _need_cv2()
    assert _run_accuracy("fundamental", name, seed=1) == {}


REGRESSION_19639_X = np.array([[941, 890], [596, 940], [898, 941], [894, 933], [586, 938],
                               [902, 933], [887, 935]], np.float64).reshape(7, 1, 2)
REGRESSION_19639_Y = np.array([[1416, 806], [1157, 852], [1380, 855], [1378, 843],
                               [1145, 849], [1378, 843], [1378, 843]], np.float64).reshape(7, 1, 2)


@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_usac_fundamental_regression_19639(name: str) -> None:
    """usac_Fundamental.regression_19639: USAC_MAGSAC, 3 px, 0.99 on 7 degenerate matches: empty."""
    if name == "cv2":
        _need_cv2()
        F, _ = cv2.findFundamentalMat(REGRESSION_19639_X, REGRESSION_19639_Y, cv2.USAC_MAGSAC,
                                      3, 0.99)
        assert F is None
        return
    F, mask = find_fundamental_mat(REGRESSION_19639_X, REGRESSION_19639_Y, 38, 3, 0.99)
    assert F is None and mask.shape == (7, 1) and not mask.any()


@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_usac_affine2d_inliers_within_threshold(name: str) -> None:
    """usac_Affine2D.accuracy, its first check: every point of the mask within 2 px."""
    if name == "cv2":
        _need_cv2()
    failed = _run_accuracy("affine", name, seed=2)
    beyond = {r: p for r, p in failed.items() if any("beyond" in s for _, f in p for s in f)}
    assert beyond == {}


@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_usac_affine2d_accuracy(name: str) -> None:
    """usac_Affine2D.accuracy as upstream states it: also > 80 % of the inliers found."""
    if name == "cv2":
        _need_cv2()
    assert _run_accuracy("affine", name, seed=2) == {}


def _usac_params_ratio(params: object, sample: int) -> float:
    """Upstream's getInlierRatio: the share that maxIterations samples reach at the confidence."""
    it, conf = params.maxIterations, params.confidence  # type: ignore[attr-defined]
    return (1 - math.exp(math.log(1 - conf) / it)) ** (1 / sample)


@pytest.mark.parametrize("kind", ["homography", "fundamental", "affine"])
@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_usac_params_accuracy(name: str, kind: str) -> None:
    """usac_testUsacParams.accuracy: ``findHomography(p1, p2, params)`` & co. with the defaults.

    The threshold of the params (1.5 px) bounds every inlier's error, and
    more than 80 % of the inliers are found (the affine map is upstream's
    singular one; on this draw the loop finds all 145 inliers).
    """
    if cv2 is None:
        pytest.skip("cv2 is not installed")  # the params object is cv2's
    params = cv2.UsacParams()
    sample = {"homography": 4, "fundamental": 7, "affine": 3}[kind]
    rng = np.random.default_rng(3 + sample)
    pts1, pts2, inl = generate_points(rng, kind, 1500, _usac_params_ratio(params, sample), 0.1)
    fn = {
        "homography": (find_homography, cv2.findHomography),
        "fundamental": (find_fundamental_mat, cv2.findFundamentalMat),
        "affine": (estimate_affine_2d, cv2.estimateAffine2D),
    }[kind][name == "cv2"]
    M, mask = fn(pts1, pts2, params)
    assert inlier_mask_problems(kind, inl, params.threshold, pts1, pts2, M, mask) == []
