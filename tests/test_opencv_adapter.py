"""scgp_robust.opencv: the cv2 calling and return contract, adapter by adapter."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
from _scenes import stereo_fundamental, stereo_projections

from scgp_robust import engine_fast as ef
from scgp_robust import opencv as so
from scgp_robust.models import _kernels2d as k2
from scgp_robust.models.fundamental import FundamentalMatrix

cv2 = pytest.importorskip("cv2")

H_TRUE = np.array([[1.05, 0.08, 20.0], [-0.05, 0.97, -10.0], [2e-4, -1e-4, 1.0]])
A_TRUE = np.array([[0.9, -0.2, 15.0], [0.25, 1.1, -8.0]])
S_TRUE = np.array([[0.95, -0.3, 12.0], [0.3, 0.95, 4.0]])  # similarity


def project(H, pts):
    q = np.c_[pts, np.ones(len(pts))] @ H.T
    return q[:, :2] / q[:, 2:3]


def paired(seed, n=120, outliers=0.3, kind="homography", noise=0.3):
    """Synthetic matches: transformed inliers with noise, uniform outliers far off."""
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 640, (n, 2))
    if kind == "homography":
        dst = project(H_TRUE, src)
    elif kind == "affine":
        dst = src @ A_TRUE[:, :2].T + A_TRUE[:, 2]
    else:
        dst = src @ S_TRUE[:, :2].T + S_TRUE[:, 2]
    dst = dst + rng.normal(0, noise, dst.shape)
    n_out = int(outliers * n)
    out = rng.choice(n, n_out, replace=False)
    # Outliers moved by at least 30 px so that "true inlier" is unambiguous.
    shift = rng.uniform(30, 200, (n_out, 2)) * rng.choice([-1, 1], (n_out, 2))
    dst[out] += shift
    truth = np.ones(n, bool)
    truth[out] = False
    return src, dst, truth


def stereo(seed, n=150, outliers=0.3, noise=0.3):
    """Two-view matches of a random 3D scene (general motion), with outliers."""
    rng = np.random.default_rng(seed)
    x1, x2 = stereo_projections(rng, n)
    x1 = x1 + rng.normal(0, noise, x1.shape)
    x2 = x2 + rng.normal(0, noise, x2.shape)
    n_out = int(outliers * n)
    out = rng.choice(n, n_out, replace=False)
    x2[out] = rng.uniform(0, 640, (n_out, 2))
    truth = np.ones(n, bool)
    truth[out] = False
    return x1, x2, stereo_fundamental(), truth


ADAPTERS = {
    "homography": (so.find_homography, lambda s, d: cv2.findHomography(s, d, cv2.RANSAC, 3.0)),
    "affine": (so.estimate_affine_2d, lambda s, d: cv2.estimateAffine2D(s, d)),
    "similarity": (so.estimate_affine_partial_2d, lambda s, d: cv2.estimateAffinePartial2D(s, d)),
}
SHAPES = {"homography": (3, 3), "affine": (2, 3), "similarity": (2, 3), "fundamental": (3, 3)}


def check_mask(mask, n):
    assert isinstance(mask, np.ndarray)
    assert mask.shape == (n, 1) and mask.dtype == np.uint8
    assert set(np.unique(mask)) <= {0, 1}


# ------------------------------------------------------------ cv2 agreement


@pytest.mark.parametrize("kind", ["homography", "affine", "similarity"])
def test_same_outputs_as_cv2_and_true_inliers(kind):
    src, dst, truth = paired(1, kind=kind)
    ours, theirs = ADAPTERS[kind]
    M, mask = ours(src, dst, cv2.RANSAC, 3.0)
    Mc, maskc = theirs(src, dst)
    assert type(M) is type(Mc) is np.ndarray
    assert M.shape == Mc.shape == SHAPES[kind] and M.dtype == Mc.dtype == np.float64
    check_mask(mask, len(src))
    assert mask.dtype == maskc.dtype and mask.shape == maskc.shape
    np.testing.assert_array_equal(mask.ravel().astype(bool), truth)
    if kind == "homography":
        assert M[2, 2] == 1.0
        corners = np.array([[0.0, 0], [640, 0], [640, 640], [0, 640]])
        assert np.abs(project(M, corners) - project(H_TRUE, corners)).max() < 1.0
    else:
        ref = A_TRUE if kind == "affine" else S_TRUE
        np.testing.assert_allclose(M, ref, atol=0.3)


def test_fundamental_same_outputs_as_cv2():
    x1, x2, F_true, truth = stereo(2)
    F, mask = so.find_fundamental_mat(x1, x2, cv2.FM_RANSAC, 1.0, 0.99, 1000)
    Fc, maskc = cv2.findFundamentalMat(x1, x2, cv2.FM_RANSAC, 1.0, 0.99, 1000)
    assert F.shape == Fc.shape == (3, 3) and F.dtype == Fc.dtype == np.float64
    assert abs(F[2, 2] - 1.0) < 1e-12 and abs(Fc[2, 2] - 1.0) < 1e-12
    check_mask(mask, len(x1))
    assert np.linalg.svd(F, compute_uv=False)[2] < 1e-9 * np.linalg.norm(F)
    # the true inliers (a random outlier may fall within 1 px of its epipolar
    # line by chance), at least as well as cv2, and F agrees with the truth
    agree = np.mean(mask.ravel().astype(bool) == truth)
    assert agree > 0.95 and agree >= np.mean(maskc.ravel().astype(bool) == truth) - 0.02
    inl = mask.ravel().astype(bool)
    sampson = FundamentalMatrix().residuals(F_true.ravel(), np.hstack([x1, x2]))
    assert np.median(sampson[inl]) < 0.5


def test_cv2_spellings_and_thresholded_methods_alike():
    assert so.findHomography is so.find_homography
    assert so.estimateAffine2D is so.estimate_affine_2d
    assert so.estimateAffinePartial2D is so.estimate_affine_partial_2d
    assert so.findFundamentalMat is so.find_fundamental_mat
    src, dst, _ = paired(3)
    a = so.findHomography(src, dst, cv2.RANSAC, 3.0)
    # Every robust flag that takes a threshold runs SCGP at it (method 0 is
    # cv2's least squares, LMEDS takes no threshold: tests/test_opencv_contracts.py).
    for method in (cv2.RHO, cv2.USAC_MAGSAC):
        b = so.findHomography(src, dst, method, 3.0)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    # keyword spelling of cv2
    H, mask = so.findHomography(
        srcPoints=src,
        dstPoints=dst,
        method=cv2.RANSAC,
        ransacReprojThreshold=3.0,
        maxIters=2000,
        confidence=0.995,
    )
    np.testing.assert_array_equal(H, a[0])
    M, inl = so.estimateAffine2D(src, dst, None, cv2.RANSAC, 3.0, 2000, 0.99, 10)
    assert M.shape == (2, 3) and inl.shape == (len(src), 1)


# ---------------------------------------------------- None-on-failure


@pytest.mark.parametrize("kind,minimal", [("homography", 4), ("affine", 3), ("similarity", 2)])
def test_too_few_points_gives_none_and_zero_mask(kind, minimal):
    ours, theirs = ADAPTERS[kind]
    src, dst, _ = paired(4, n=20, outliers=0.0, kind=kind)
    for n in range(0, minimal):
        M, mask = ours(src[:n], dst[:n])
        assert M is None
        check_mask(mask, n)
        assert not mask.any()
    M, mask = ours(src[:minimal], dst[:minimal])
    Mc, _ = theirs(src[:minimal].astype(np.float32), dst[:minimal].astype(np.float32))
    assert (M is None) == (Mc is None)


def test_fundamental_too_few_points():
    x1, x2, _, _ = stereo(5, n=20, outliers=0.0)
    for n in (0, 3, 6):
        F, mask = so.find_fundamental_mat(x1[:n], x2[:n])
        Fc, _ = cv2.findFundamentalMat(x1[:n], x2[:n], cv2.FM_RANSAC, 3.0, 0.99)
        assert F is None and Fc is None
        check_mask(mask, n)


@pytest.mark.parametrize("kind", ["homography", "affine"])
def test_degenerate_data_like_cv2(kind):
    ours, theirs = ADAPTERS[kind]
    line = np.c_[np.arange(20.0), 2 * np.arange(20.0)]
    for src in (line, np.ones((12, 2))):
        M, mask = ours(src, src)
        Mc, maskc = theirs(src, src)
        assert M is None and Mc is None
        check_mask(mask, len(src))
        np.testing.assert_array_equal(mask, maskc)


def test_fundamental_degenerate_like_cv2():
    pts = np.ones((12, 2))
    F, mask = so.find_fundamental_mat(pts, pts)
    Fc, maskc = cv2.findFundamentalMat(pts, pts, cv2.FM_RANSAC, 3.0, 0.99)
    assert F is None and Fc is None
    np.testing.assert_array_equal(mask, maskc)


def test_hard_random_data_never_raises():
    rng = np.random.default_rng(6)
    a, b = rng.uniform(0, 500, (40, 2)), rng.uniform(0, 500, (40, 2))
    for fn in (
        so.find_homography,
        so.estimate_affine_2d,
        so.estimate_affine_partial_2d,
        so.find_fundamental_mat,
    ):
        M, mask = fn(a, b, ransacReprojThreshold=0.5)
        check_mask(mask, 40)
        if M is None:
            assert not mask.any()


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "fn",
    [
        so.find_homography,
        so.estimate_affine_2d,
        so.estimate_affine_partial_2d,
        so.find_fundamental_mat,
    ],
)
def test_bad_input_is_value_error(fn):
    src, dst, _ = paired(7, n=30)
    nan = src.copy()
    nan[3, 1] = np.nan
    inf = dst.copy()
    inf[0, 0] = np.inf
    cases = [
        (nan, dst, {}),
        (src, inf, {}),
        (src, dst[:-1], {}),  # mismatched lengths
        (np.c_[src, src, src], np.c_[dst, dst, dst], {}),  # (N, 6)
        (src.ravel(), dst.ravel(), {}),  # 1-D
        (np.stack([src, src]), np.stack([dst, dst]), {}),  # (2, N, 2)
        (src, dst, {"ransacReprojThreshold": 0.0}),
        (src, dst, {"ransacReprojThreshold": -1.0}),
        (src, dst, {"ransacReprojThreshold": float("nan")}),
        (src, dst, {"scores": np.ones(5)}),
        (src, dst, {"scores": np.full(30, np.nan)}),
        (src, dst, {"confidence": 1.5}),
        (src, dst, {"maxIters": 0}),
        ([["a", "b"]] * 30, dst, {}),
    ]
    for a, b, kw in cases:
        with pytest.raises(ValueError):
            fn(a, b, **kw)


# ------------------------------------------------------------- input forms


@pytest.mark.parametrize("kind", ["homography", "affine", "similarity"])
def test_input_layouts_give_the_same_result(kind):
    ours, _ = ADAPTERS[kind]
    src, dst, _ = paired(8, kind=kind)
    src32, dst32 = src.astype(np.float32), dst.astype(np.float32)
    ref = ours(src32, dst32)
    for a, b in [
        (src32.reshape(-1, 1, 2), dst32.reshape(-1, 1, 2)),
        (src32.tolist(), dst32.tolist()),
        (src32.astype(np.float64), dst32.astype(np.float64)),
    ]:
        M, mask = ours(a, b)
        np.testing.assert_allclose(M, ref[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(mask, ref[1])
    # integer pixel coordinates are accepted too
    M, mask = ours(np.round(src).astype(np.int32), np.round(dst).astype(np.int32))
    assert M is not None and M.dtype == np.float64


def test_read_only_inputs_unchanged_and_deterministic():
    src, dst, _ = paired(9)
    scores = np.linspace(1, 0, len(src))
    for arr in (src, dst, scores):
        arr.flags.writeable = False
    copies = (src.copy(), dst.copy(), scores.copy())
    for fn in (
        so.find_homography,
        so.estimate_affine_2d,
        so.estimate_affine_partial_2d,
        so.find_fundamental_mat,
    ):
        r1 = fn(src, dst, scores=scores)
        r2 = fn(src, dst, scores=scores)
        np.testing.assert_array_equal(r1[0], r2[0])
        np.testing.assert_array_equal(r1[1], r2[1])
    for arr, ref in zip((src, dst, scores), copies, strict=True):
        np.testing.assert_array_equal(arr, ref)


def test_scores_help_at_low_inlier_ratio():
    """15 % inliers: the best-scored matches are mostly inliers, the rest random."""
    rng = np.random.default_rng(10)
    src, dst, truth = paired(10, n=400, outliers=0.85)
    scores = np.where(truth, rng.uniform(0.3, 1.0, 400), rng.uniform(0.0, 0.5, 400))
    H, mask = so.find_homography(src, dst, cv2.RANSAC, 3.0, scores=scores)
    assert H is not None
    assert np.mean(mask.ravel().astype(bool) == truth) > 0.98


# ------------------------------------------------------------------ matches


def keypoints_and_matches(src, dst):
    kp1 = [cv2.KeyPoint(float(x), float(y), 3.0) for x, y in src]
    kp2 = [cv2.KeyPoint(float(x), float(y), 3.0) for x, y in dst]
    n = len(src)
    knn = [
        [cv2.DMatch(i, i, 0, 1.0 + i % 5), cv2.DMatch(i, (i + 1) % n, 0, 10.0)] for i in range(n)
    ]
    return kp1, kp2, knn


def test_points_from_matches_and_ratio():
    src, dst, _ = paired(11, n=50)
    kp1, kp2, knn = keypoints_and_matches(src, dst)
    p1, p2, s = so.points_from_matches(kp1, kp2, knn)
    assert p1.shape == p2.shape == (50, 2) and p1.dtype == np.float64
    np.testing.assert_allclose(p1, src, atol=1e-3)
    np.testing.assert_allclose(s, 1 - np.array([(1.0 + i % 5) / 10 for i in range(50)]))
    p1, p2, s = so.points_from_matches(kp1, kp2, knn, ratio=0.25)
    assert len(p1) == 20  # distances 1.0 and 2.0 over 10.0
    plain = [m[0] for m in knn]
    p1, p2, s = so.points_from_matches(kp1, kp2, plain)
    np.testing.assert_allclose(s, [-m.distance for m in plain])
    p1, _, _ = so.points_from_matches(src, dst, plain)  # arrays as keypoints
    np.testing.assert_array_equal(p1, src)
    with pytest.raises(ValueError):
        so.points_from_matches(kp1, kp2[:10], plain)  # index out of range
    with pytest.raises(ValueError):
        so.points_from_matches(kp1, kp2, knn, ratio=0.0)


def test_filter_matches_returns_inlier_dmatches():
    src, dst, truth = paired(12, n=80)
    kp1, kp2, knn = keypoints_and_matches(src, dst)
    inl, H = so.filter_matches(kp1, kp2, knn, "homography")
    assert H.shape == (3, 3)
    assert all(isinstance(m, cv2.DMatch) for m in inl)
    assert sorted(m.queryIdx for m in inl) == np.flatnonzero(truth).tolist()
    inl, A = so.filter_matches(kp1, kp2, np.c_[np.arange(80), np.arange(80)], "affine")
    assert A.shape == (2, 3) and len(inl) > 0
    with pytest.raises(ValueError):
        so.filter_matches(kp1, kp2, knn, "circle")


def test_works_without_cv2():
    code = textwrap.dedent(
        """
        import sys
        sys.modules["cv2"] = None  # import cv2 now raises ImportError
        import numpy as np
        from scgp_robust.opencv import find_homography, filter_matches
        src = np.random.default_rng(0).uniform(0, 100, (30, 2))
        H, mask = find_homography(src, src + 3.0)
        assert H is not None and mask.all()
        try:
            filter_matches(src, src, np.c_[np.arange(30), np.arange(30)])
        except ImportError as exc:
            assert "scgp_robust[opencv]" in str(exc)
        else:
            raise AssertionError("no ImportError")
        """
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# ------------------------------------------------------------ lean SCGP loop


def test_distinct_sampler_stays_in_its_pools():
    rng = np.random.default_rng(0)
    pools = np.array([4, 5, 8, 8, 20, 100] * 50)
    for m in (2, 4, 7):
        ok = pools >= m
        idx = ef._distinct_in_pools(rng, pools[ok], m)
        srt = np.sort(idx, axis=1)
        assert np.all(srt[:, 1:] != srt[:, :-1])
        assert idx.min() >= 0 and np.all(idx.max(axis=1) < pools[ok])
    # a pool of exactly m points gives that whole pool, in some order
    whole = np.sort(ef._distinct_in_pools(rng, np.full(9, 4), 4), axis=1)
    np.testing.assert_array_equal(whole, [[0, 1, 2, 3]] * 9)


def test_dominant_pair_is_the_top_singular_pair():
    rng = np.random.default_rng(1)
    A = (rng.random((20, 300)) + np.outer(rng.random(20), rng.random(300))).astype(np.float32)
    A -= np.float32(0.3)
    u, v, sigma = ef._dominant_pair(A)
    U, S, Vt = np.linalg.svd(A.astype(np.float64))
    assert abs(sigma - S[0]) < 1e-4 * S[0]
    sign = np.sign(u @ U[:, 0])
    np.testing.assert_allclose(sign * u, U[:, 0], atol=1e-4)
    np.testing.assert_allclose(sign * v, Vt[0], atol=1e-4)


@pytest.mark.parametrize("scored", [False, True])
def test_hard_problem_without_or_with_scores(scored):
    """20 % inliers: the loop goes past its first round (prior, guided rounds)."""
    src, dst, truth = paired(13, n=300, outliers=0.8)
    scores = np.where(truth, 0.6, 0.4) + np.random.default_rng(13).uniform(-0.3, 0.3, 300)
    H, mask = so.find_homography(src, dst, cv2.RANSAC, 3.0, scores=scores if scored else None)
    assert H is not None
    assert np.mean(mask.ravel().astype(bool) == truth) > 0.98


def test_max_iters_caps_the_hypotheses():
    src, dst, truth = paired(14, n=100, outliers=0.2)
    H, mask = so.find_homography(src, dst, cv2.RANSAC, 3.0, maxIters=8)
    assert H is not None and np.mean(mask.ravel().astype(bool) == truth) > 0.95


def test_closed_form_minimal_homography_matches_cv2():
    rng = np.random.default_rng(2)
    src = rng.uniform(-1, 1, (40, 4, 2))
    H = np.array([[1.1, 0.1, 0.2], [-0.05, 0.9, -0.1], [0.05, -0.03, 1.0]])
    q = np.c_[src.reshape(-1, 2), np.ones(160)] @ H.T
    dst = (q[:, :2] / q[:, 2:]).reshape(40, 4, 2)
    c = np.concatenate([src, dst], axis=2).transpose(2, 0, 1)  # (4, M, 4) planes
    Hs = k2._h_minimal(np.ascontiguousarray(c))
    assert Hs.shape[0] >= 35  # the few near-degenerate random samples are dropped
    np.testing.assert_allclose(Hs, np.tile(H.ravel(), (Hs.shape[0], 1)), atol=1e-9)
    # collinear samples are degenerate
    line = np.zeros((4, 3, 4))
    line[0] = line[2] = np.arange(4.0)
    line[1] = line[3] = 2 * np.arange(4.0)
    assert k2._h_minimal(line).shape[0] == 0


def test_seeded_generator_is_default_rng():
    a = ef._seeded_rng(7).random(5)
    b = ef._seeded_rng(7).random(5)
    np.testing.assert_array_equal(a, np.random.default_rng(7).random(5))
    np.testing.assert_array_equal(a, b)
    g = np.random.default_rng(3)
    assert ef._seeded_rng(g) is g


def test_blas_limit_is_restored():
    threadpoolctl = pytest.importorskip("threadpoolctl")

    def blas_threads():
        return [
            i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"
        ]

    before = blas_threads()
    with ef._OneBlasThread():
        assert all(t == 1 for t in blas_threads())
    assert blas_threads() == before


def test_seven_point_solutions_hold_the_true_fundamental_matrix():
    x1, x2, F_true, _ = stereo(3, n=70, outliers=0.0, noise=0.0)
    # A working frame like the adapter's: centred, unit spread (F transforms accordingly).
    T = np.array([[1 / 200, 0, -320 / 200], [0, 1 / 200, -240 / 200], [0, 0, 1]])
    a = (x1 - [320, 240]) / 200
    b = (x2 - [320, 240]) / 200
    F_frame = np.linalg.inv(T).T @ F_true @ np.linalg.inv(T)
    F_frame = (F_frame / np.linalg.norm(F_frame)).ravel()
    idx = np.arange(70).reshape(10, 7)
    c = np.concatenate([a, b], axis=1).T[:, idx]  # (4, M, 7) planes
    F = k2._f_minimal(np.ascontiguousarray(c))
    assert F.shape[1] == 9 and F.shape[0] >= 10  # 1 to 3 per sample
    np.testing.assert_allclose(np.linalg.norm(F, axis=1), 1.0)
    dets = np.abs(np.linalg.det(F.reshape(-1, 3, 3)))
    assert dets.max() < 1e-10
    # every sample's solutions include the truth (up to sign)
    close = np.minimum(np.abs(F - F_frame).max(axis=1), np.abs(F + F_frame).max(axis=1))
    assert np.count_nonzero(close < 1e-6) >= 10


def test_minimal_homography_degeneracy_rule():
    """A sample is kept iff 2 min|area| / mean squared spread >= tol in both images
    and its four triangles keep (or all flip) their orientation."""
    rng = np.random.default_rng(5)
    s = rng.normal(size=(2000, 4, 4))
    s[:, 3] = s[:, 0] + rng.normal(scale=0.05, size=(2000, 4))  # many thin triangles
    kept = k2._h_minimal(np.ascontiguousarray(s.transpose(2, 0, 1))).shape[0]
    tri = np.array([[0, 1, 2], [1, 2, 3], [0, 2, 3], [0, 1, 3]])
    oks, areas = [], []
    for img in (s[..., 0:2], s[..., 2:4]):
        d = img - img.mean(axis=1, keepdims=True)
        spread = np.einsum("mjl,mjl->m", d, d) / 4
        a, b, c = d[:, tri[:, 0]], d[:, tri[:, 1]], d[:, tri[:, 2]]
        u, v = b - a, c - a
        area = 0.5 * (u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0])
        oks.append(2 * np.abs(area).min(axis=1) / spread >= k2._DEGENERACY_TOL)
        areas.append(area)
    flips = np.count_nonzero(areas[0] * areas[1] < 0, axis=1)
    expected = oks[0] & oks[1] & ((flips == 0) | (flips == 4))
    assert 100 < expected.sum() < 1900
    assert kept == int(expected.sum())


@pytest.mark.parametrize("fn", ["find_homography", "estimate_affine_2d", "find_fundamental_mat"])
def test_inf_and_minus_inf_in_one_column_raise_without_warning(fn) -> None:
    # Found by the long property run: inf + -inf in the finiteness check warned.
    from scgp_robust import opencv as scgp_cv

    src = np.zeros((9, 2))
    dst = np.r_[np.zeros((8, 2)), [[np.inf, -np.inf]]]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="NaN or infinite"):
            getattr(scgp_cv, fn)(src, dst)


def test_threshold_whose_square_underflows_is_exact_fitting() -> None:
    from scgp_robust import opencv as scgp_cv

    src = np.random.default_rng(0).random((10, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        H, mask = scgp_cv.find_homography(src, 2 * src + 1, 8, 1e-300)
    assert mask.shape == (10, 1) and mask.dtype == np.uint8
    assert H is None or H.shape == (3, 3)
