"""OpenCV's ``test_fundam.cpp`` fundamental-matrix tests, ported to `find_fundamental_mat`.

Upstream: opencv/opencv ``modules/calib3d/test/test_fundam.cpp`` (4.x; in
5.x the file keeps only the conversion tests):

* ``Calib3d_FindFundamentalMat.accuracy``, i.e. ``CV_FundamentalMatTest``:
  random 3-D points in ``[0, 10)² x [10, 20)`` seen by two cameras (focal
  length in [1, 3), principal point near (5, 5) f, the second camera
  rotated by a random Rodrigues vector in ``[0, 2 pi)³`` and translated by
  ``[0, 10)³``), no noise; float32 or float64 points as ``(N, 2)``,
  ``(1, N, 2)`` or ``(N, 1, 2)``, or homogeneous ``(N, 3)`` layouts;
  ``method = 1 << (rand % 4)`` (``FM_7POINT``, ``FM_8POINT``,
  ``FM_LMEDS``, ``FM_RANSAC``), sometimes or-ed with ``FM_8POINT``;
  ``N = round(exp(U(1, 7)))`` points (7 for ``FM_7POINT``); called as
  ``findFundamentalMat(p1, p2, method, 0.01, 0, mask)``. It checks that a
  matrix is found, ``F[2, 2] = 1`` and ``det F = 0`` (to 1e-2), and that
  every point the mask marks as an inlier (every point for ``FM_7POINT`` /
  ``FM_8POINT``) has the normalized algebraic error
  ``|x2' F x1| / (|x1| |x2|)`` (homogeneous norms) below 1e-2; with 7
  points the first of the stacked solutions is checked.
* ``Calib3d_FindFundamentalMat.Crash``: 7 points matched to themselves,
  ``FM_LMEDS``: must not crash.

Deliberate adaptations: numpy's seeded generator replaces the test
system's RNG and 500 cases are drawn (upstream's count comes from the
test system); every case runs with cv2 too, as a check of the port.

Run with ``pytest -q tests/test_opencv_host_fundam.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scgp_robust.opencv import find_fundamental_mat

try:
    import cv2
except ImportError:
    cv2 = None

FM_7POINT, FM_8POINT, FM_LMEDS, FM_RANSAC = 1, 2, 4, 8
ERR_LEVEL = 1e-2  # get_success_error_level
IMG_SIZE, CUBE_SIZE, MIN_F, MAX_F = 10, 10, 1.0, 3.0


def _rodrigues(r: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(r))
    k = r / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * kx @ kx


def _intrinsics(rng: np.random.Generator) -> np.ndarray:
    f = rng.uniform() * (MAX_F - MIN_F) + MIN_F
    cx = (IMG_SIZE * 0.5 + rng.uniform() * 4 - 2) * f
    cy = (IMG_SIZE * 0.5 + rng.uniform() * 4 - 2) * f
    return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])


def _case(rng: np.random.Generator) -> dict:
    """One CV_FundamentalMatTest case (get_test_array_types_and_sizes, fill_array, prepare)."""
    depth = np.float32 if rng.integers(2) == 0 else np.float64
    pt_count = round(math.exp(rng.uniform() * 6 + 1))
    dims = int(rng.integers(2)) + 2
    method = 1 << int(rng.integers(4))
    if method == FM_7POINT:
        pt_count = 7
    else:
        pt_count = max(pt_count, 8 + (method == FM_8POINT))
        if pt_count >= 8 and rng.integers(2):
            method |= FM_8POINT
    layout = "single" if rng.integers(2) == 0 else ("1xN" if rng.integers(2) else "Nx1")
    X = np.c_[rng.uniform(0, CUBE_SIZE, (pt_count, 2)), rng.uniform(0, CUBE_SIZE, pt_count)
              + CUBE_SIZE]
    R = _rodrigues(rng.uniform(0, 2 * math.pi, 3))
    t = rng.uniform(0, CUBE_SIZE, 3)
    A1, A2 = _intrinsics(rng), _intrinsics(rng)
    pts = []
    for Rt, A in ((np.eye(3, 4), A1), (np.c_[R, t], A2)):
        q = np.c_[X, np.ones(pt_count)] @ (A @ Rt).T  # test_projectPoints, sigma = 0
        xy = q[:, :2] / q[:, 2:]
        p = np.c_[xy, np.ones(pt_count)] if dims == 3 else xy
        p = p.astype(depth)
        pts.append({"single": p, "1xN": p[None], "Nx1": p[:, None]}[layout])
    # Ground truth: F0 = A2^-T [t]x R A1^-1, scaled to F0[2, 2] = 1.
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    F0 = np.linalg.inv(A2).T @ tx @ R @ np.linalg.inv(A1)
    return {"p1": pts[0], "p2": pts[1], "method": method, "F0": F0 / F0[2, 2],
            "n": pt_count}


def _validate(case: dict, F: np.ndarray | None, mask: np.ndarray | None) -> list[str]:
    """prepare_to_validation: what fails in this case (empty: passed)."""
    if F is None:
        return ["no matrix"]
    F = np.asarray(F, np.float64)[:3]  # "if (Fsrc.rows > 3) Fsrc = Fsrc.rowRange(0, 3)"
    n = case["n"]
    status = np.ones(n, bool) if case["method"] <= FM_8POINT else np.asarray(mask).ravel() != 0
    p1 = np.asarray(case["p1"], np.float64).reshape(n, -1)
    p2 = np.asarray(case["p2"], np.float64).reshape(n, -1)
    x1 = np.c_[p1[:, :2] / p1[:, 2:] if p1.shape[1] == 3 else p1, np.ones(n)]
    x2 = np.c_[p2[:, :2] / p2[:, 2:] if p2.shape[1] == 3 else p2, np.ones(n)]
    norms = 1.0 / (np.linalg.norm(x1, axis=1) * np.linalg.norm(x2, axis=1))
    t0 = np.abs(np.einsum("ij,jk,ik->i", x2, case["F0"], x1)) * norms
    t = np.abs(np.einsum("ij,jk,ik->i", x2, F, x1)) * norms
    problems = []
    bad = status & ~(t0 > ERR_LEVEL) & ~(t < ERR_LEVEL)
    if bad.any():
        worst = float(t[bad].max())
        problems.append(f"{int(bad.sum())} inliers with error >= {ERR_LEVEL}, max {worst:.3g}")
    if abs(F[2, 2] - 1) > ERR_LEVEL:
        problems.append(f"F[2, 2] = {F[2, 2]:.3g}")
    if abs(np.linalg.det(F)) > ERR_LEVEL:
        problems.append(f"det F = {np.linalg.det(F):.3g}")
    return problems


CASES = 500


@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_find_fundamental_mat_accuracy(name: str) -> None:
    """Calib3d_FindFundamentalMat.accuracy (CV_FundamentalMatTest), 500 random cases."""
    if name == "cv2" and cv2 is None:
        pytest.skip("cv2 is not installed")
    fn = cv2.findFundamentalMat if name == "cv2" else find_fundamental_mat
    rng = np.random.default_rng(0)
    failures, methods = [], set()
    for i in range(CASES):
        case = _case(rng)
        methods.add(case["method"])
        # findFundamentalMat(_input0, _input1, method, MAX(sigma*3, 0.01), 0, mask)
        F, mask = fn(case["p1"], case["p2"], case["method"], 0.01, 0)
        problems = _validate(case, F, mask)
        if problems:
            failures.append((i, case["method"], case["n"], problems))
    assert methods == {1, 2, 4, 6, 8, 10}  # every method of the recipe was drawn
    assert not failures, f"{len(failures)} of {CASES} failed: {failures[:5]}"


@pytest.mark.parametrize("name", ["cv2", "scgp_robust"])
def test_find_fundamental_mat_crash(name: str) -> None:
    """Calib3d_FindFundamentalMat.Crash: seven points matched to themselves, FM_LMEDS.

    Upstream only asks for no crash. Matches of points to themselves fix no
    F (their 7 x 9 system has rank 6: only the symmetric part of F is
    constrained), so the adapter returns ``(None, zero mask)``.
    """
    m1 = np.float32([[245, 128], [284, 226], [140, 60], [133, 127], [71, 218], [152, 138],
                     [181, 106]])
    m2 = m1.copy()
    if name == "cv2":
        if cv2 is None:
            pytest.skip("cv2 is not installed")
        cv2.findFundamentalMat(m1, m2, cv2.FM_LMEDS, 1, 0.99)
        return
    F, mask = find_fundamental_mat(m1, m2, FM_LMEDS, 1, 0.99)
    assert F is None and mask.shape == (7, 1) and not mask.any()
