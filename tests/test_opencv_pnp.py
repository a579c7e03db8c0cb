"""PnP and 3-D maps: the P3P solver, the refits, and the cv2-style adapters against cv2.

Ported cases cite their upstream file and test:
``modules/calib3d/test/test_solvepnp_ransac.cpp`` (``CV_solvePnPRansac_Test``
behind ``Calib3d_SolvePnPRansac.accuracy`` / ``accuracy_planar`` /
``accuracy_planar_tag``, ``Calib3d_SolvePnPRansac.concurrency``,
``.input_type``, ``.double_support``, ``.bad_input_points_19253``,
``Calib3d_SolvePnP.refine3pts``) and
``modules/calib3d/test/test_affine3d_estimator.cpp``
(``Calib3d_EstimateAffineTransform.accuracy``: ``test4Points``,
``testNPoints``).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from scgp_robust import _native_loop
from scgp_robust import opencv as so
from scgp_robust._opencv_pnp import _fit_pnp
from scgp_robust.models.pnp import (
    fit_pose,
    p3p,
    pnp_lean_model,
    refine_pose,
    rotation_to_rvec,
    rvec_to_rotation,
    solve_pnp_iterative,
)

cv2 = pytest.importorskip("cv2")


# ------------------------------------------------------------------ helpers
def _rot_err_deg(rvec_a, rvec_b) -> float:
    Ra = cv2.Rodrigues(np.asarray(rvec_a, dtype=np.float64).reshape(3, 1))[0]
    Rb = cv2.Rodrigues(np.asarray(rvec_b, dtype=np.float64).reshape(3, 1))[0]
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


def _scene(seed: int, n: int = 300, outliers: float = 0.4, sigma: float = 0.5, dist=None):
    rng = np.random.default_rng(seed)
    X = np.empty((n, 3))
    X[:, 0:2] = rng.uniform(-1, 1, (n, 2))
    X[:, 2] = rng.uniform(5, 10, n)
    rvec = rng.uniform(1e-3, 1, 3)
    tvec = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.01, 1)])
    K = np.array([[rng.uniform(500, 900), 0, 320], [0, rng.uniform(500, 900), 240], [0, 0, 1.0]])
    uv = cv2.projectPoints(X, rvec, tvec, K, dist)[0].reshape(-1, 2)
    uv += rng.normal(0, sigma, uv.shape)
    out = np.zeros(n, dtype=bool)
    out[rng.choice(n, int(outliers * n), replace=False)] = True
    uv[out] = rng.uniform(uv.min(0), uv.max(0), (int(out.sum()), 2))
    return X, uv, K, rvec, tvec, out


# ---------------------------------------------------------------------- P3P
def test_p3p_true_pose_among_solutions():
    """Random poses and triangles: the true pose is one of the (at most 4) solutions."""
    rng = np.random.default_rng(1)
    M = 400
    R = rvec_to_rotation(rng.normal(size=(M, 3)))
    t = rng.normal(size=(M, 3)) * 0.5 + [0, 0, 6]
    X = rng.uniform(-1, 1, (M, 3, 3))
    Xc = np.einsum("mij,mpj->mpi", R, X) + t[:, None]
    xn = Xc[..., :2] / Xc[..., 2:]
    P, sample = p3p(X, xn)
    assert np.bincount(sample, minlength=M).max() <= 4
    true = np.concatenate([R.reshape(M, 9), t], axis=1)
    err = np.full(M, np.inf)
    np.minimum.at(err, sample, np.abs(P - true[sample]).max(axis=1))
    assert np.mean(err < 1e-6) >= 0.99
    # Every returned pose explains its own sample exactly, in front of the camera.
    Rk = P[:, :9].reshape(-1, 3, 3)
    Xk = np.einsum("kij,kpj->kpi", Rk, X[sample]) + P[:, None, 9:12]
    assert np.all(Xk[..., 2] > 0)
    np.testing.assert_allclose(Xk[..., :2] / Xk[..., 2:], xn[sample], atol=1e-7)
    np.testing.assert_allclose(np.linalg.det(Rk), 1.0, atol=1e-9)


def test_p3p_matches_cv2_solveP3P():
    """Same sample, same solutions as cv2.solveP3P (SOLVEPNP_P3P)."""
    rng = np.random.default_rng(7)
    for _ in range(30):
        X = rng.uniform(-1, 1, (3, 3)) + [0, 0, 6]
        rvec = rng.uniform(-1, 1, 3)
        tvec = rng.uniform(-0.5, 0.5, 3)
        xn = cv2.projectPoints(X, rvec, tvec, np.eye(3), None)[0].reshape(3, 2)
        n, rvecs, tvecs = cv2.solveP3P(X, xn, np.eye(3), None, flags=cv2.SOLVEPNP_P3P)
        P, _ = p3p(X[None], xn[None])
        assert P.shape[0] == n
        for rv, tv in zip(rvecs, tvecs, strict=True):
            Rc = cv2.Rodrigues(rv)[0]
            d = np.abs(P - np.concatenate([Rc.ravel(), tv.ravel()])).max(axis=1)
            assert d.min() < 1e-6


def test_p3p_degenerate_samples_give_no_pose():
    X = np.array([[[0, 0, 5.0], [1, 0, 5.0], [2, 0, 5.0]]])  # collinear
    xn = X[..., :2] / X[..., 2:]
    assert p3p(X, xn)[0].shape == (0, 12)


_P3P_NATIVE = _native_loop.p3p_kernel()
_needs_native_p3p = pytest.mark.skipif(_P3P_NATIVE is None, reason="the compiled P3P was not built")


@_needs_native_p3p
def test_native_p3p_agrees_with_numpy():
    """The compiled P3P: the same poses in the same order as `p3p`, to rounding.

    Samples of a true pose and random ones (many with 4 roots, some with
    near-double roots, where both solvers are only as exact as the root).
    """
    rng = np.random.default_rng(3)
    close = near = total = 0
    for _ in range(50):
        M = 48
        X = rng.uniform(-1, 1, (M, 3, 3)) + [0, 0, rng.uniform(2, 8)]
        R = rvec_to_rotation(rng.uniform(-1, 1, 3))
        Xc = X @ R.T + rng.uniform(-1, 1, 3)
        xn = Xc[..., :2] / Xc[..., 2:]
        xn[M // 2 :] = rng.uniform(-0.3, 0.3, (M - M // 2, 3, 2))
        P, sample = p3p(X, xn)
        Pn, sample_n = _P3P_NATIVE(X, xn)
        assert Pn.dtype == np.float64 and Pn.shape == P.shape and sample_n.dtype == np.int64
        np.testing.assert_array_equal(sample_n, sample)
        d = np.abs(Pn - P).max(axis=1)
        close += int(np.count_nonzero(d < 1e-9))
        near += int(np.count_nonzero(d < 1e-6))
        total += d.shape[0]
        # Where they differ (near-double roots) the compiled pose explains
        # its sample as well as the numpy one.
        Rk = Pn[:, :9].reshape(-1, 3, 3)
        Xk = np.einsum("kij,kpj->kpi", Rk, X[sample]) + Pn[:, None, 9:12]
        assert np.abs(Xk[..., :2] / Xk[..., 2:] - xn[sample]).max() < 1e-5
    assert close >= 0.95 * total and near >= 0.99 * total


@_needs_native_p3p
def test_native_p3p_degenerate_empty_and_bad_shapes():
    X = np.array([[[0, 0, 5.0], [1, 0, 5.0], [2, 0, 5.0]]])  # collinear
    P, sample = _P3P_NATIVE(X, X[..., :2] / X[..., 2:])
    assert P.shape == (0, 12) and sample.shape == (0,)
    P, sample = _P3P_NATIVE(np.empty((0, 3, 3)), np.empty((0, 3, 2)))
    assert P.shape == (0, 12) and sample.shape == (0,)
    with pytest.raises(ValueError):
        _P3P_NATIVE(np.zeros((2, 3, 3)), np.zeros((2, 3, 3)))


def test_refit_memo_returns_what_the_fit_would(monkeypatch):
    """The loop's refits and residuals are memoized per container: same values, fresh arrays."""
    import scgp_robust.models.pnp as pnp_mod

    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, (60, 3)) + [0, 0, 6]
    R = rvec_to_rotation(np.array([0.1, -0.2, 0.3]))
    Xc = X @ R.T + [0.1, 0.0, 0.5]
    data = np.hstack([X, 800.0 * Xc[:, :2] / Xc[:, 2:]])
    lm = pnp_lean_model((800.0, 800.0))
    pts = lm.points(data)
    mask = np.zeros(60, dtype=bool)
    mask[:40] = True
    first = lm.fit(pts, mask)
    again = lm.fit(pts, mask)
    assert again is not first
    np.testing.assert_array_equal(again, first)
    w = rng.uniform(0.5, 1.0, 40)
    np.testing.assert_array_equal(lm.fit(pts, mask, w), lm.fit(pts, mask, w))
    fresh = lm.points(data)  # a new container knows nothing of the first
    assert not fresh.fits and not fresh.residuals
    np.testing.assert_array_equal(lm.fit(fresh, mask), first)
    r1 = lm.sq(first, pts)
    r1[:] = -1.0  # a caller owning its residuals cannot corrupt the memo
    assert np.all(lm.sq(first, pts) >= 0)
    # Over the byte bound nothing more is kept, and the answers stay the same.
    monkeypatch.setattr(pnp_mod, "_MEMO_BYTES", 0)
    full = lm.points(data)
    np.testing.assert_array_equal(lm.fit(full, mask), first)
    assert not full.fits and not full.residuals


def test_rotation_vector_round_trip():
    rng = np.random.default_rng(0)
    for r in [*rng.normal(size=(20, 3)), np.zeros(3), np.array([np.pi - 1e-6, 0, 0])]:
        R = rvec_to_rotation(r)
        np.testing.assert_allclose(R, cv2.Rodrigues(r.reshape(3, 1))[0], atol=1e-12)
        np.testing.assert_allclose(rvec_to_rotation(rotation_to_rvec(R)), R, atol=1e-9)


# ------------------------------------------------------------------- refits
def test_refine3pts_own_lm():
    """Port of Calib3d_SolvePnP.refine3pts (test_solvepnp_ransac.cpp): LM from a guess, 3 points."""
    K = np.array([[605.4, 0, 317.35], [0, 601.2, 242.63], [0, 0, 1.0]])
    L = 0.1
    X = np.array([[-L, -L, 0.0], [L, -L, 0.0], [L, L, 0.0]])
    rv_gt, tv_gt = np.array([0.3, -0.2, 0.75]), np.array([0.15, -0.2, 1.5])
    uv = cv2.projectPoints(X, rv_gt, tv_gt, K, None)[0].reshape(-1, 2)
    img = (uv - K[:2, 2]) * 1.0  # focal-scaled normalized coordinates (no skew)
    start = np.concatenate(
        [rvec_to_rotation(np.array([0.2, -0.1, 0.6])).ravel(), [0.05, -0.05, 1.0]]
    )
    out = refine_pose(start, X, img, (K[0, 0], K[1, 1]))
    assert np.abs(rotation_to_rvec(out[:9].reshape(3, 3)) - rv_gt).max() <= 1e-6
    assert np.abs(out[9:] - tv_gt).max() <= 1e-6


@pytest.mark.parametrize("use_cv2", [True, False])
def test_fit_pose_both_paths_agree_with_cv2_iterative(use_cv2):
    X, uv, K, rvec, tvec, _ = _scene(3, n=80, outliers=0.0, sigma=0.5)
    img = uv - K[:2, 2]
    f = (K[0, 0], K[1, 1])
    ok, rv_cv, tv_cv = cv2.solvePnP(X, uv, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    start = fit_pose(X, img, f, use_cv2=use_cv2)
    assert start is not None
    pose = solve_pnp_iterative(X, img, f, start, use_cv2=use_cv2)
    # The same least-squares optimum as cv2's LM (both reprojection errors in pixels).
    assert _rot_err_deg(rotation_to_rvec(pose[:9].reshape(3, 3)), rv_cv) < 1e-4
    np.testing.assert_allclose(pose[9:], tv_cv.ravel(), atol=1e-5)
    # Weighted fits exist on both paths (cv2 has none): equal weights, same optimum.
    w = fit_pose(X, img, f, np.full(80, 2.0), use_cv2=use_cv2)
    assert _rot_err_deg(rotation_to_rvec(w[:9].reshape(3, 3)), rv_cv) < 1e-3


@pytest.mark.parametrize("use_cv2", [True, False])
def test_adapter_pipeline_own_and_cv2_refit(use_cv2):
    """The whole pipeline with cv2's refit and with the own one: the same inliers and pose."""
    X, uv, K, rvec, tvec, out = _scene(4, n=200, outliers=0.5, sigma=0.5)
    img = uv - K[:2, 2]
    pose, mask = _fit_pnp(X, img, (K[0, 0], K[1, 1]), 2.0, 2000, 0.99, 0, None, use_cv2=use_cv2)
    assert pose is not None
    assert _rot_err_deg(rotation_to_rvec(pose[:9].reshape(3, 3)), rvec) < 0.5
    assert (
        np.count_nonzero(mask & out) <= 2 and np.count_nonzero(mask & ~out) >= 0.95 * (~out).sum()
    )


# ------------------------------------------------------- adapter contracts
def test_contract_matches_cv2_shapes_and_accuracy():
    X, uv, K, rvec, tvec, out = _scene(5)
    ours = so.solvePnPRansac(X, uv, K, None)
    ref = cv2.solvePnPRansac(X, uv, K, None)
    assert len(ours) == len(ref) == 4
    assert ours[0] is True and ref[0]
    for a, b in ((ours[1], ref[1]), (ours[2], ref[2])):
        assert a.shape == b.shape == (3, 1) and a.dtype == b.dtype == np.float64
    assert ours[3].dtype == ref[3].dtype == np.int32 and ours[3].shape[1] == 1
    assert np.all(np.diff(ours[3].ravel()) > 0)
    assert _rot_err_deg(ours[1], rvec) <= _rot_err_deg(ref[1], rvec) + 0.05
    inl = np.zeros(len(X), dtype=bool)
    inl[ours[3].ravel()] = True
    assert not (inl & out).any() or np.count_nonzero(inl & out) <= 3


def test_failure_form_like_cv2():
    """Collinear world points: no pose. cv2 returns (False, guess, guess, None)."""
    X = np.c_[np.linspace(0, 1, 10), np.zeros(10), np.zeros(10) + 5]
    uv = np.random.default_rng(0).uniform(0, 600, (10, 2))
    K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])
    ref = cv2.solvePnPRansac(X, uv, K, None)
    ours = so.solvePnPRansac(X, uv, K, None)
    assert ref[0] is False and ours[0] is False
    assert ours[3] is None and ref[3] is None
    assert ours[1].shape == (3, 1) and ours[2].shape == (3, 1)
    rv, tv = np.array([[1.0], [2.0], [3.0]]), np.array([[4.0], [5.0], [6.0]])
    ours = so.solve_pnp_ransac(X, uv, K, None, rv, tv, True)
    np.testing.assert_array_equal(ours[1], rv)
    np.testing.assert_array_equal(ours[2], tv)


def test_usac_params_overload():
    X, uv, K, rvec, tvec, _ = _scene(6)
    p = cv2.UsacParams()
    p.threshold = 2.0
    p.maxIterations = 1000
    ref = cv2.solvePnPRansac(X, uv, K, None, params=p)
    by_kw = so.solvePnPRansac(X, uv, K, None, params=p)
    positional = so.solvePnPRansac(X, uv, K, None, None, None, None, p)
    assert len(ref) == len(by_kw) == len(positional) == 5
    np.testing.assert_array_equal(by_kw[1], K)
    assert by_kw[1].dtype == ref[1].dtype == np.float64
    for a, b in zip(by_kw[2:4], positional[2:4], strict=True):
        np.testing.assert_array_equal(a, b)
    assert _rot_err_deg(by_kw[2], rvec) < 0.5 and _rot_err_deg(ref[2], rvec) < 0.5
    assert by_kw[4].dtype == np.int32


def test_distortion_undone_like_cv2():
    dist = np.array([0.1, -0.05, 0.001, 0.001, 0.0])
    X, uv, K, rvec, tvec, _ = _scene(8, dist=dist)
    ours = so.solve_pnp_ransac(X, uv, K, dist, iterationsCount=1000, reprojectionError=2.0)
    ref = cv2.solvePnPRansac(X, uv, K, dist, iterationsCount=1000, reprojectionError=2.0)
    assert ours[0] and ref[0]
    assert _rot_err_deg(ours[1], rvec) < 0.3
    assert _rot_err_deg(ours[1], ref[1]) < 0.3
    # Ignoring the distortion gives a worse pose: it was used.
    plain = so.solve_pnp_ransac(X, uv, K, None, reprojectionError=2.0)
    assert not plain[0] or _rot_err_deg(plain[1], rvec) > _rot_err_deg(ours[1], rvec)


def test_zero_distortion_is_no_distortion():
    X, uv, K, *_ = _scene(9)
    a = so.solve_pnp_ransac(X, uv, K, np.zeros(5))
    b = so.solve_pnp_ransac(X, uv, K, None)
    np.testing.assert_array_equal(a[1], b[1])


def _bad_calls():
    X, uv, K, *_ = _scene(10, n=40)
    nan = uv.copy()
    nan[3, 1] = np.nan
    return [
        ("imagePoints", dict(imagePoints=nan)),
        ("objectPoints", dict(objectPoints=X[:, :2])),
        ("same number", dict(imagePoints=uv[:-1])),
        ("at least 4", dict(objectPoints=X[:3], imagePoints=uv[:3])),
        ("cameraMatrix", dict(cameraMatrix=np.eye(2))),
        ("cameraMatrix", dict(cameraMatrix=np.diag([-1.0, 1.0, 1.0]))),
        ("distCoeffs", dict(distCoeffs=np.ones(3))),
        ("reprojectionError", dict(reprojectionError=-1.0)),
        ("confidence", dict(confidence=1.5)),
        ("iterationsCount", dict(iterationsCount=0)),
        ("flags", dict(flags=99)),
        ("params", dict(params=object())),
        ("objectPoints", dict(objectPoints=X.astype(str))),
    ], (X, uv, K)


@pytest.mark.parametrize("case", range(13))
def test_bad_input_value_error(case):
    calls, (X, uv, K) = _bad_calls()
    word, kw = calls[case]
    args = dict(objectPoints=X, imagePoints=uv, cameraMatrix=K, distCoeffs=None)
    args.update(kw)
    with pytest.raises(ValueError, match=word):
        so.solve_pnp_ransac(**args)


def test_no_mutation_and_read_only_inputs():
    X, uv, K, *_ = _scene(11)
    dist = np.zeros(5)
    rv, tv = np.zeros((3, 1)), np.array([[0.0], [0.0], [5.0]])
    arrays = [X, uv, K, dist, rv, tv]
    copies = [a.copy() for a in arrays]
    for a in arrays:
        a.setflags(write=False)
    so.solve_pnp_ransac(X, uv, K, dist, rv, tv, True)
    so.estimate_affine_3d(X, X + 1)
    so.estimate_translation_3d(X, X + 1)
    for a, c in zip(arrays, copies, strict=True):
        np.testing.assert_array_equal(a, c)


def test_deterministic():
    X, uv, K, *_ = _scene(12, outliers=0.7)
    a = so.solve_pnp_ransac(X, uv, K, None, iterationsCount=500, random_state=3)
    b = so.solve_pnp_ransac(X, uv, K, None, iterationsCount=500, random_state=3)
    for x, y in zip(a[1:], b[1:], strict=True):
        np.testing.assert_array_equal(x, y)


# -------------------------------------------------- ports of cv2's tests
def _cv2_style_case(rng: np.random.Generator, points: np.ndarray, distortion: bool):
    """One case of CV_solvePnPRansac_Test::runTest: camera, pose, 5 % swapped projections."""
    K = np.array(
        [
            [rng.uniform(1e-3, 100), 0, rng.uniform(1e-3, 100)],
            [0, rng.uniform(1e-3, 100), rng.uniform(1e-3, 100)],
            [0, 0, 1.0],
        ]
    )
    dist = np.zeros(4)
    if distortion:
        dist[:3] = rng.uniform(0, 1e-6, 3)
    for _ in range(10):  # generatePose: every point in front of the camera
        rvec = rng.uniform(1e-3, 1.0, 3)
        tvec = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(1e-2, 1.0)])
        if np.all((points @ cv2.Rodrigues(rvec)[0].T + tvec)[:, 2] > 0):
            break
    uv = cv2.projectPoints(points, rvec, tvec, K, dist)[0].reshape(-1, 2)
    n_out = 0
    if points.shape[0] > 4:
        for i in range(points.shape[0]):
            if rng.uniform() > 0.95:
                uv[i] = uv[rng.integers(0, points.shape[0] - 1)]
                n_out += 1
    return uv, K, dist, rvec, tvec, n_out


@pytest.mark.parametrize("kind", ["accuracy", "accuracy_planar", "accuracy_planar_tag"])
def test_cv2_solvePnPRansac_accuracy(kind):
    """Port of Calib3d_SolvePnPRansac.accuracy / accuracy_planar / accuracy_planar_tag.

    CV_solvePnPRansac_Test (test_solvepnp_ransac.cpp): noise-free projections
    with 5 % of them swapped for another point's, threshold 0.5 px,
    iterationsCount = the number of points; a case succeeds when every
    inlier is found and |Δrvec|, |Δtvec| < 1e-2; upstream requires 70 % of
    1000 cases per mode (without and with tiny distortion), here 12 each.
    """
    rng = np.random.default_rng(
        {"accuracy": 0, "accuracy_planar": 1, "accuracy_planar_tag": 2}[kind]
    )
    if kind == "accuracy":
        points = np.c_[rng.uniform(-1, 1, (500, 2)), rng.uniform(5, 10, 500)]
    elif kind == "accuracy_planar":
        rv, tv = rng.uniform(1e-3, 1.0, 3), np.array([0.1, -0.2, 0.5])
        plane = np.c_[rng.uniform(-1, 1, (30, 2)), np.zeros(30)]
        points = plane @ cv2.Rodrigues(rv)[0].T + tv + [0, 0, 5]
    else:
        h = rng.uniform(0.01, 1.0) / 2
        points = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0.0]])
    for mode in (False, True):
        ok = 0
        for _ in range(12):
            uv, K, dist, rvec, tvec, n_out = _cv2_style_case(rng, points, mode)
            res = so.solve_pnp_ransac(
                points, uv, K, dist, None, None, False, len(points), 0.5, 0.99
            )
            if not res[0]:
                continue
            found = len(res[3]) + n_out >= len(points)
            close = (
                np.linalg.norm(res[1].ravel() - rvec) < 1e-2
                and np.linalg.norm(res[2].ravel() - tvec) < 1e-2
            )
            ok += found and close
        assert ok >= 0.7 * 12, (kind, mode, ok)


def test_cv2_concurrency():
    """Port of Calib3d_SolvePnPRansac.concurrency: one thread and ten concurrent calls agree."""
    rng = np.random.default_rng(20121010)
    count = 7 * 13
    obj = rng.uniform(-100, 100, (count, 3)).astype(np.float32)
    K = np.diag(rng.uniform(0.5, 1, 3)).astype(np.float32)
    K[2, 2] = 1
    K[0, 2], K[1, 2] = rng.uniform(0.5, 1, 2)
    rvec, tvec = rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)
    img = cv2.projectPoints(obj, rvec, tvec, K, np.zeros(8))[0].reshape(-1, 2)
    ref = so.solve_pnp_ransac(obj, img, K, np.zeros(8))
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda _: so.solve_pnp_ransac(obj, img, K, np.zeros(8)), range(10)))
    for res in results:
        assert res[0] == ref[0]
        np.testing.assert_array_equal(res[1], ref[1])
        np.testing.assert_array_equal(res[2], ref[2])


def _input_type_points():
    p3, p2 = [], []
    for i in range(0, 10, 2):
        p3 += [(5 + i, 3, 2), (5 + i, 3 + i, 2 + i)]
        p2 += [(0, i), (-i, i)]
    K = np.array(
        [
            [5.4794130238156129e002, 0.0, 2.9835545700043139e002],
            [0.0, 5.4817724002728005e002, 2.3062194051986233e002],
            [0.0, 0.0, 1.0],
        ]
    )
    return np.array(p3), np.array(p2), K


def test_cv2_input_type():
    """Port of Calib3d_SolvePnPRansac.input_type: every layout gives the same pose (and True)."""
    p3, p2, K = _input_type_points()
    layouts = [
        (p3.tolist(), p2.tolist()),
        (p3.astype(np.float32), p2.astype(np.float32)),
        (p3.reshape(-1, 1, 3), p2.reshape(-1, 1, 2)),
        (p3.reshape(1, -1, 3), p2.reshape(1, -1, 2)),
        (p3.astype(np.int32), p2.astype(np.int32)),
    ]
    first = so.solve_pnp_ransac(*layouts[0], K, None)
    assert first[0]
    for obj, img in layouts[1:]:
        res = so.solve_pnp_ransac(obj, img, K, None)
        assert res[0]
        assert np.abs(res[1] - first[1]).max() <= 1e-6
        assert np.abs(res[2] - first[2]).max() <= 1e-6


def test_cv2_double_support():
    """Port of Calib3d_SolvePnPRansac.double_support: float32 and float64 agree (P3P flag)."""
    p3, p2, K = _input_type_points()
    args = (K, None, None, None, True, 100, 8.0, 0.999, None, cv2.SOLVEPNP_P3P)
    a = so.solve_pnp_ransac(p3.astype(np.float32), p2.astype(np.float32), *args)
    b = so.solve_pnp_ransac(p3, p2, *args)
    assert np.abs(a[1] - b[1]).max() <= 1e-3 and np.abs(a[2] - b[2]).max() <= 1e-3


def test_cv2_bad_input_points_19253():
    """Port of Calib3d_SolvePnPRansac.bad_input_points_19253: 5 non-coplanar inliers, True."""
    pts2d = np.array(
        [
            -5.38358629e-01,
            -5.09638414e-02,
            -5.07192254e-01,
            -2.20743284e-01,
            -5.43107152e-01,
            -4.90474701e-02,
            -5.54325163e-01,
            -1.86715424e-01,
            -5.59334219e-01,
            -4.01909500e-02,
            -5.43504596e-01,
            -4.61776406e-02,
        ],
        dtype=np.float32,
    ).reshape(6, 2)
    pts3d = np.array(
        [
            -3.01153604e-02,
            -1.55665115e-01,
            4.50000018e-01,
            4.27827090e-01,
            4.28645730e-01,
            1.08600008e00,
            -3.14165242e-02,
            -1.52656138e-01,
            4.50000018e-01,
            -1.46217480e-01,
            5.57961613e-02,
            7.17000008e-01,
            -4.89348806e-02,
            -1.38795510e-01,
            4.47000027e-01,
            -3.13065052e-02,
            -1.52636901e-01,
            4.51000035e-01,
        ],
        dtype=np.float32,
    ).reshape(6, 3)
    res = so.solve_pnp_ransac(pts3d, pts2d, np.eye(3), None, None, None, False, 100, 4 / 460, 0.99)
    assert res[0] is True
    assert len(res[3]) == 5


def test_lean_model_score_and_single_residuals_agree():
    """The float32 batch residuals and the float64 single-pose ones are the same errors."""
    X, uv, K, rvec, tvec, _ = _scene(13, n=50, outliers=0.0)
    lm = pnp_lean_model((K[0, 0], K[1, 1]))
    data = np.c_[X, uv - K[:2, 2]]
    pts = lm.points(data)
    pose = np.concatenate([cv2.Rodrigues(rvec)[0].ravel(), tvec])
    r64 = lm.sq(pose, pts)
    r32 = lm.score_sq(pose[None], pts)[0]
    np.testing.assert_allclose(r32, r64, rtol=1e-3, atol=1e-3)
    behind = pose.copy()
    behind[9:] = [0, 0, -20.0]
    assert np.all(np.isinf(lm.sq(behind, pts))) and np.all(np.isinf(lm.score_sq(behind[None], pts)))


# ------------------------------------------------------------- 3-D maps
def test_cv2_affine3d_test4Points():
    """Port of CV_Affine3D_EstTest::test4Points (test_affine3d_estimator.cpp): exact, 1e-3."""
    rng = np.random.default_rng(0)
    for _ in range(10):
        aff = rng.uniform(1, 3, (3, 4))
        f = np.array(
            [
                [rng.uniform(1, 2), rng.uniform(1, 2), rng.uniform(5, 6)],
                [rng.uniform(3, 4), rng.uniform(3, 4), rng.uniform(5, 6)],
                [rng.uniform(1, 2), rng.uniform(3, 4), rng.uniform(5, 6)],
                [rng.uniform(3, 4), rng.uniform(1, 2), rng.uniform(5, 6)],
            ],
            np.float32,
        )
        t = (f @ aff[:, :3].T + aff[:, 3]).astype(np.float32)
        ok, est, inl = so.estimateAffine3D(f.reshape(1, 4, 3), t.reshape(1, 4, 3))
        assert ok and np.abs(est - aff).max() <= 1e-3


def test_cv2_affine3d_testNPoints():
    """Port of CV_Affine3D_EstTest::testNPoints: 40 % shifted outliers, 1e-4, exact inlier mask."""
    rng = np.random.default_rng(1)
    n, m = 100, 60
    for _ in range(5):
        aff = rng.uniform(-2, 2, (3, 4))
        f = rng.uniform(0, 100, (n, 3)).astype(np.float32)
        t = (f @ aff[:, :3].T + aff[:, 3]).astype(np.float32)
        t[m:] += 15
        t[m:] += 20 * rng.uniform(0, 1, (n - m, 3)).astype(np.float32)
        ok, est, inl = so.estimateAffine3D(f, t)
        ref = cv2.estimateAffine3D(f, t)
        assert ok and ref[0]
        assert np.abs(est - aff).max() <= 1e-4
        assert est.shape == ref[1].shape == (3, 4) and est.dtype == ref[1].dtype
        assert inl.shape == ref[2].shape == (n, 1) and inl.dtype == ref[2].dtype == np.uint8
        assert inl.sum() == m and inl[:m].sum() == m


def test_affine3d_failure_and_umeyama_like_cv2():
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (30, 3))
    assert so.estimate_affine_3d(X[:3], X[:3] * 2) == cv2.estimateAffine3D(X[:3], X[:3] * 2)
    flat = np.c_[X[:, :2], np.zeros(30)]
    assert so.estimate_affine_3d(flat, flat + 1)[0] is False
    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.5]))[0]
    Y = 1.7 * X @ R.T + [1, 2, 3] + rng.normal(0, 0.01, X.shape)
    for force in (True, False):
        T, c = so.estimateAffine3D(X, Y, force_rotation=force)
        T_cv, c_cv = cv2.estimateAffine3D(X, Y, force_rotation=force)
        np.testing.assert_allclose(T, T_cv, atol=1e-9)
        assert abs(c - c_cv) < 1e-9
    mirror = X * [1, 1, -1]
    T1, _ = so.estimateAffine3D(X, mirror, force_rotation=True)
    T2, _ = so.estimateAffine3D(X, mirror, force_rotation=False)
    assert np.linalg.det(T1[:, :3]) > 0 > np.linalg.det(T2[:, :3])


def test_translation3d_like_cv2():
    rng = np.random.default_rng(3)
    X = rng.uniform(-10, 10, (80, 3))
    Y = X + [1.0, -2.0, 0.5] + rng.normal(0, 0.1, X.shape)
    Y[:30] += rng.uniform(5, 20, (30, 3))
    ok, t, inl = so.estimateTranslation3D(X, Y)
    ref = cv2.estimateTranslation3D(X, Y)
    assert ok and ref[0]
    assert t.shape == ref[1].shape == (1, 3) and t.dtype == ref[1].dtype
    assert inl.shape == ref[2].shape and inl.dtype == ref[2].dtype == np.uint8
    assert np.abs(t - [1.0, -2.0, 0.5]).max() < 0.05
    assert inl[:30].sum() == 0 and inl[30:].sum() == 50


@pytest.mark.parametrize(
    "call, word",
    [
        (lambda X: so.estimate_affine_3d(X, X[:-1]), "same number"),
        (lambda X: so.estimate_affine_3d(X[:, :2], X[:, :2]), "src"),
        (lambda X: so.estimate_affine_3d(X, X, ransacThreshold=0), "ransacThreshold"),
        (lambda X: so.estimate_translation_3d(X, X, confidence=0), "confidence"),
        (lambda X: so.estimate_translation_3d(X[:0], X[:0]), "at least 1"),
        (lambda X: so.estimate_affine_3d(X[:2], X[:2], force_rotation=True), "at least 3"),
    ],
)
def test_3d_bad_input(call, word):
    X = np.random.default_rng(0).uniform(-1, 1, (20, 3))
    with pytest.raises(ValueError, match=word):
        call(X)


def test_pnp_without_cv2_own_refit_and_distortion_names_the_extra():
    """Without OpenCV the pose is found with the own P3P start and LM; distortion needs cv2."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import sys
        sys.modules["cv2"] = None
        import numpy as np
        from scgp_robust.models.pnp import rvec_to_rotation
        import scgp_robust.opencv as so
        rng = np.random.default_rng(0)
        X = np.c_[rng.uniform(-1, 1, (150, 2)), rng.uniform(5, 10, 150)]
        R, t = rvec_to_rotation(np.array([0.2, -0.3, 0.1])), np.array([0.1, -0.2, 0.5])
        K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])
        q = (X @ R.T + t) @ K.T
        uv = q[:, :2] / q[:, 2:] + rng.normal(0, 0.5, (150, 2))
        uv[:50] = rng.uniform(0, 640, (50, 2))
        ok, rvec, tvec, inl = so.solve_pnp_ransac(X, uv, K, None, iterationsCount=500)
        Re = rvec_to_rotation(rvec.ravel())
        err = np.degrees(np.arccos(np.clip((np.trace(Re @ R.T) - 1) / 2, -1, 1)))
        assert ok and err < 0.5 and inl.dtype == np.int32, (ok, err)
        try:
            so.solve_pnp_ransac(X, uv, K, np.array([0.1, 0, 0, 0, 0]))
        except ImportError as exc:
            assert "scgp_robust[opencv]" in str(exc), str(exc)
        else:
            raise AssertionError("no ImportError for distortion without cv2")
        assert sys.modules["cv2"] is None
        print("ok")
        """
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.startswith("ok")
