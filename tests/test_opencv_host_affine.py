"""OpenCV's own ``estimateAffine2D`` / ``estimateAffinePartial2D`` tests, ported to the adapters.

Upstream sources (opencv/opencv; ``modules/calib3d/test`` in 4.x,
``modules/3d/test`` in 5.x, the same tests):

* ``test_affine2d_estimator.cpp``: ``EstimateAffine2D.test3Points``,
  ``EstimateAffine2D.testNPoints``, ``EstimateAffine2D.testConversion``
  (each for ``RANSAC`` and ``LMEDS``) and
  ``EstimateAffine2D.issue_14259_dont_change_inputs``;
* ``test_affine_partial2d_estimator.cpp``: ``EstimateAffinePartial2D.test2Points``,
  ``testNPoints``, ``testConversion`` (``RANSAC``, ``LMEDS``) and
  ``issue_14259_dont_change_inputs``.

Every scenario runs with ``cv2`` itself (a check that the port is faithful:
it must pass) and with the adapter swapped in, called the same way.

Deliberate adaptations:

* numpy's seeded generator replaces cv2's ``theRNG()``; the data follow the
  upstream recipes (``cv::transform`` on float32 points is emulated in
  float32 arithmetic);
* upstream's ``testConversion`` draws one case per method; here 200 cases
  per method, where an integer source triangle can be collinear: cv2 then
  divides by zero and returns a non-finite matrix, the adapter returns
  ``(None, zero mask)`` (the README's convention for degenerate data), and
  both are checked on exactly those cases;
* ``testNPoints`` keeps upstream's 500 problems for RANSAC (the statistical
  bar: not one wrong model in 500 at 40 % inliers) and runs 200 for LMEDS
  and for the similarity, where upstream runs 500 too (5 ms a problem).

Run with ``pytest -q tests/test_opencv_host_affine.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from scgp_robust.opencv import estimate_affine_2d, estimate_affine_partial_2d

try:
    import cv2
except ImportError:  # the adapters run without cv2; its own runs are skipped
    cv2 = None

RANSAC, LMEDS = 8, 4  # cv2.RANSAC, cv2.LMEDS
METHODS = [RANSAC, LMEDS]  # upstream: CV_ENUM(Method, RANSAC, LMEDS)


def _estimators(kind: str) -> dict[str, Callable | None]:
    if kind == "affine":
        return {"cv2": cv2.estimateAffine2D if cv2 else None, "scgp_robust": estimate_affine_2d}
    return {
        "cv2": cv2.estimateAffinePartial2D if cv2 else None,
        "scgp_robust": estimate_affine_partial_2d,
    }


def _get(kind: str, name: str) -> Callable:
    fn = _estimators(kind)[name]
    if fn is None:
        pytest.skip("cv2 is not installed")
    return fn


def _transform(pts: np.ndarray, aff: np.ndarray) -> np.ndarray:
    """``cv::transform`` of float32 points: the matrix is cast to float32, float32 arithmetic."""
    a = aff.astype(np.float32)
    return (pts @ a[:, :2].T + a[:, 2]).astype(np.float32)


def _three_points(rng: np.random.Generator) -> np.ndarray:
    """Upstream's "points that are not in the same line" (rngIn(1,2), rngIn(5,6), ...)."""
    return np.array([
        [rng.uniform(1, 2), rng.uniform(5, 6)],
        [rng.uniform(3, 4), rng.uniform(3, 4)],
        [rng.uniform(1, 2), rng.uniform(3, 4)],
    ], dtype=np.float32)


def _partial_aff(rng: np.random.Generator) -> np.ndarray:
    """Upstream's ``rngPartialAffMat``: rotation, scale in [0, 3), translation in [-2, 2)."""
    theta, scale = rng.uniform(0, 2 * np.pi), rng.uniform(0, 3)
    tx, ty = rng.uniform(-2, 2, 2)
    c, s = np.cos(theta) * scale, np.sin(theta) * scale
    return np.array([[c, -s, tx], [s, c, ty]])


def _n_points_problem(rng: np.random.Generator, aff: np.ndarray, method: int):
    """testNPoints' data: 100 points, the last 40 (LMEDS) or 60 (RANSAC) shifted away.

    ``outliers.reshape(1) += 15`` moves both coordinates; then uniform noise
    in [0, 20) per coordinate.
    """
    n = 100
    m = 3 * n // 5 if method == LMEDS else 2 * n // 5  # "LMEDS can't handle > 50 % outliers"
    fpts = rng.uniform(0, 100, (n, 2)).astype(np.float32)
    tpts = _transform(fpts, aff)
    tpts[m:] += np.float32(15.0)
    tpts[m:] += rng.uniform(0, 20, (n - m, 2)).astype(np.float32)
    return fpts.reshape(1, n, 2), tpts.reshape(1, n, 2), m


def _n_points_failures(kind: str, name: str, method: int, repeats: int, seed: int) -> list:
    fn = _get(kind, name)
    rng = np.random.default_rng(seed)
    failures = []
    for i in range(repeats):
        aff = rng.uniform(-2, 2, (2, 3)) if kind == "affine" else _partial_aff(rng)
        fpts, tpts, m = _n_points_problem(rng, aff, method)
        est, inliers = fn(fpts, tpts, None, method)
        inl = np.asarray(inliers).ravel()
        if est is None:
            failures.append((i, "empty"))
            continue
        err = float(np.abs(est - aff).max())
        # inliers_good: exactly m inliers, and they are the first m points.
        if err > 1e-4 or np.count_nonzero(inl == 1) != m or inl[:m].sum() != m:
            failures.append((i, err, int(np.count_nonzero(inl)), int(inl[:m].sum())))
    return failures


# --------------------------------------------------------------------------
# test_affine2d_estimator.cpp
# --------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_affine2d_3points(name: str, method: int) -> None:
    """EstimateAffine2D.test3Points: 500 random maps in [1, 3), exact to 1e-3, 3 inliers.

    The destination triangle can be nearly flat (|det| down to ~1e-3 of the
    map): cv2 solves three points without its sample checks, and so must
    the adapter.
    """
    fn = _get("affine", name)
    rng = np.random.default_rng(0)
    bad = []
    for i in range(500):
        aff = rng.uniform(1, 3, (2, 3))
        fpts = _three_points(rng)
        tpts = _transform(fpts, aff)
        est, inliers = fn(fpts.reshape(1, 3, 2), tpts.reshape(1, 3, 2), None, method)
        if est is None or np.abs(est - aff).max() > 1e-3 or np.count_nonzero(inliers) != 3:
            bad.append((i, float(np.linalg.det(aff[:, :2]))))
    assert not bad, f"(case, det) failing: {bad}"


@pytest.mark.parametrize(("method", "repeats"), [(RANSAC, 500), (LMEDS, 200)])
@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_affine2d_n_points(name: str, method: int, repeats: int) -> None:
    """EstimateAffine2D.testNPoints: 40 % inliers (RANSAC) / 60 % (LMEDS), exact to 1e-4.

    Each problem must give the map to 1e-4 and exactly the unshifted points
    as inliers; upstream runs 500 problems per method and tolerates no
    failure (LMEDS here: 200).
    """
    failures = _n_points_failures("affine", name, method, repeats, seed=1)
    assert not failures, f"{len(failures)} of {repeats} failed: {failures[:5]}"


def _integer_case(rng: np.random.Generator, kind: str) -> tuple[np.ndarray, ...]:
    """testConversion's data: integer points (``Point2f`` rounded to ``Point``), integer map."""
    fpts = np.rint(_three_points(rng).astype(np.float64)).astype(np.int32)
    if kind == "affine":
        aff = np.floor(rng.uniform(1, 3, (2, 3)))  # cv::randu on CV_32S in [1, 3): 1 or 2
    else:
        aff = np.rint(_partial_aff(rng))  # convertTo(CV_32S) rounds each entry
    tpts = (fpts @ aff[:, :2].T + aff[:, 2]).astype(np.int32)  # exact in integers
    return fpts, tpts, aff


def _collinear(p: np.ndarray) -> bool:
    d = (p[1:] - p[0]).astype(np.int64)
    return d[0, 0] * d[1, 1] - d[0, 1] * d[1, 0] == 0


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_affine2d_conversion(name: str, method: int) -> None:
    """EstimateAffine2D.testConversion: integer points and maps (det often 0), 201 cases.

    Non-collinear integer sources: the map to 1e-3 with 3 inliers, whatever
    the determinant of the map (a third of these maps are singular).
    Collinear ones (upstream's single draw avoids them): cv2 returns a
    non-finite matrix, the adapter ``(None, zero mask)``.
    """
    fn = _get("affine", name)
    rng = np.random.default_rng(2)
    solved = singular_maps = collinear = 0
    for i in range(201):
        fpts, tpts, aff = _integer_case(rng, "affine")
        if i == 200:  # the one collinear triple the recipe can draw (p = 1/64 a case)
            fpts = np.array([[1, 5], [3, 3], [2, 4]], np.int32)
            tpts = (fpts @ aff[:, :2].T + aff[:, 2]).astype(np.int32)
        est, inliers = fn(fpts, tpts, None, method)
        if _collinear(fpts):
            collinear += 1
            if name == "cv2":
                assert est is None or not np.all(np.isfinite(est)), i
            else:
                assert est is None and not np.any(inliers), i
            continue
        assert est is not None, f"case {i}: empty (det {np.linalg.det(aff[:, :2]):g})"
        np.testing.assert_allclose(est, aff, rtol=0, atol=1e-3, err_msg=f"case {i}")
        assert np.count_nonzero(inliers) == 3, i
        solved += 1
        singular_maps += abs(np.linalg.det(aff[:, :2])) < 0.5
    assert solved > 150 and singular_maps > 40 and collinear >= 1


@pytest.mark.parametrize("kind", ["affine", "partial"])
@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_issue_14259_dont_change_inputs(name: str, kind: str) -> None:
    """EstimateAffine2D / EstimateAffinePartial2D.issue_14259_dont_change_inputs.

    Five float32 points (a 5 x 1 two-channel Mat), one outlier (index 2):
    the inputs are unchanged and the outlier is not an inlier.
    """
    fn = _get(kind, name)
    pts0 = np.float32([[0, 0], [0, 8], [4, 0], [8, 8], [8, 0]]).reshape(5, 1, 2)
    pts1 = np.float32([[0.1, 0.1], [0.1, 8.1], [0, 4], [8.1, 8.1], [8.1, 0.1]]).reshape(5, 1, 2)
    copies = pts0.copy(), pts1.copy()
    _, inliers = fn(pts0, pts1)
    np.testing.assert_array_equal(pts0, copies[0])
    np.testing.assert_array_equal(pts1, copies[1])
    assert int(np.asarray(inliers).ravel()[2]) == 0


# --------------------------------------------------------------------------
# test_affine_partial2d_estimator.cpp
# --------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_affine_partial2d_2points(name: str, method: int) -> None:
    """EstimateAffinePartial2D.test2Points: 500 random similarities from two points, to 1e-3."""
    fn = _get("partial", name)
    rng = np.random.default_rng(3)
    bad = []
    for i in range(500):
        aff = _partial_aff(rng)
        fpts = _three_points(rng)[:2]
        tpts = _transform(fpts, aff)
        est, inliers = fn(fpts.reshape(1, 2, 2), tpts.reshape(1, 2, 2), None, method)
        if est is None or np.abs(est - aff).max() > 1e-3 or np.count_nonzero(inliers) != 2:
            bad.append(i)
    assert not bad, f"cases failing: {bad}"


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_affine_partial2d_n_points(name: str, method: int) -> None:
    """EstimateAffinePartial2D.testNPoints: as the affine one, 200 problems per method."""
    failures = _n_points_failures("partial", name, method, 200, seed=4)
    assert not failures, f"{len(failures)} of 200 failed: {failures[:5]}"


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_affine_partial2d_conversion(name: str, method: int) -> None:
    """EstimateAffinePartial2D.testConversion: integer points, rounded similarities, 200 cases.

    Rounding a similarity of scale below ~0.7 gives the zero map
    ``[[0, 0, tx], [0, 0, ty]]`` (every point to one point), which cv2
    finds; collinear sources still determine a similarity. Every case is
    solved to 1e-3 with 3 inliers.
    """
    fn = _get("partial", name)
    rng = np.random.default_rng(5)
    zero_scale = 0
    for i in range(200):
        fpts, tpts, aff = _integer_case(rng, "partial")
        est, inliers = fn(fpts, tpts, None, method)
        assert est is not None, f"case {i}: empty ({aff.tolist()})"
        np.testing.assert_allclose(est, aff, rtol=0, atol=1e-3, err_msg=f"case {i}")
        assert np.count_nonzero(inliers) == 3, i
        zero_scale += not np.any(aff[:, :2])
    assert zero_scale > 20
