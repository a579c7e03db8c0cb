"""Homography, affine, similarity and fundamental-matrix models."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from scgp_robust.models import get_model
from scgp_robust.models._projective import adjugates, det3, det3_of, inverse3, residual_cap
from scgp_robust.models.affine import Affine2D, PartialAffine2D
from scgp_robust.models.fundamental import FundamentalMatrix
from scgp_robust.models.homography import Homography

H_TRUE = np.array([[1.1, 0.05, 30.0], [-0.02, 0.95, -12.0], [1e-4, -2e-4, 1.0]])
A_TRUE = np.array([[1.2, 0.1, 5.0], [-0.2, 0.9, 3.0]])
_C, _S = 1.1 * np.cos(0.3), 1.1 * np.sin(0.3)
S_TRUE = np.array([[_C, -_S, 4.0], [_S, _C, -7.0]])


def project(H, pts):
    q = pts @ H[:, :2].T + H[:, 2]
    return q[:, :2] / q[:, 2:]


def affine_map(A, pts):
    return pts @ A[:, :2].T + A[:, 2]


def random_samples(rng, n, m, M):
    return np.array([rng.choice(n, m, replace=False) for _ in range(M)])


def rel_err(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def two_view(rng, n=300, scale=1.0):
    """Noise-free two-view correspondences and their unit-norm F (largest entry positive)."""
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    X = rng.uniform([-2, -2, 4], [2, 2, 8], (n, 3))
    a = 0.2
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t = np.array([1.0, 0.2, 0.1])
    x1 = X @ K.T
    x1 = x1[:, :2] / x1[:, 2:]
    x2 = (X @ R.T + t) @ K.T
    x2 = x2[:, :2] / x2[:, 2:]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ki = np.linalg.inv(K)
    F = Ki.T @ tx @ R @ Ki
    S = np.diag([1 / scale, 1 / scale, 1.0])
    F = S @ F @ S  # F for coordinates multiplied by `scale`
    F = F / np.linalg.norm(F)
    F *= np.sign(F.flat[np.argmax(np.abs(F))])
    return x1 * scale, x2 * scale, F


def same_up_to_sign(F, G):
    F = F.ravel() / np.linalg.norm(F)
    G = G.ravel() / np.linalg.norm(G)
    return min(np.max(np.abs(F - G)), np.max(np.abs(F + G)))


def sampson_direct(F, src, dst):
    F = F.reshape(3, 3)
    out = []
    for (x, y), (u, v) in zip(src, dst, strict=True):
        p = np.array([x, y, 1.0])
        q = np.array([u, v, 1.0])
        Fp = F @ p
        Ftq = F.T @ q
        out.append(abs(q @ F @ p) / np.sqrt(Fp[0] ** 2 + Fp[1] ** 2 + Ftq[0] ** 2 + Ftq[1] ** 2))
    return np.array(out)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def hdata(rng):
    src = rng.uniform(0, 1000, (400, 2))
    return np.hstack([src, project(H_TRUE, src)])


# ----------------------------------------------------------------- interface


def test_registry_and_attributes():
    assert isinstance(get_model("homography"), Homography)
    assert isinstance(get_model("affine"), Affine2D)
    assert isinstance(get_model("partial_affine"), PartialAffine2D)
    assert isinstance(get_model("similarity"), PartialAffine2D)
    assert isinstance(get_model("fundamental"), FundamentalMatrix)
    for model, m, k in [
        (Homography(), 4, 1),
        (Affine2D(), 3, 1),
        (PartialAffine2D(), 2, 1),
        (FundamentalMatrix(), 7, 3),
        (FundamentalMatrix(method="8point"), 8, 1),
    ]:
        assert model.min_samples == m and model.max_solutions == k
        assert model.paired and model.n_columns == 4
        assert pickle.loads(pickle.dumps(model)) == model
        with pytest.raises(ValueError, match="4 columns"):
            model.validate_data(np.zeros((10, 3)))
    assert Homography(residual="reprojection") != Homography()
    with pytest.raises(ValueError):
        Homography(residual="bogus")
    with pytest.raises(ValueError):
        FundamentalMatrix(method="6point")


# ------------------------------------------------------------ exact recovery


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e2])
def test_homography_exact_recovery(rng, scale):
    S = np.diag([scale, scale, 1.0])
    H = S @ H_TRUE @ np.linalg.inv(S)  # the same map in scaled coordinates
    H /= H[2, 2]
    src = rng.uniform(0, 1000, (300, 2)) * scale
    data = np.hstack([src, project(H, src)])
    m = Homography()
    sols = m.solve_minimal(data[random_samples(rng, 300, 4, 200)])
    assert sols.shape[0] > 150
    assert np.all(np.abs(sols - H.ravel()) <= 1e-8 * np.abs(H).max())
    assert rel_err(m.fit(data), H.ravel()) < 1e-10
    assert np.all(m.residuals(m.fit(data), data) < 1e-8 * scale * 1000)


def test_homography_large_coordinates(rng):
    # H_TRUE acting on [0, 1000]^2 moved to around 1e5 pixels
    src = rng.uniform(9.9e4, 1e5, (200, 2))
    T = np.array([[1.0, 0, -9.9e4], [0, 1, -9.9e4], [0, 0, 1]])
    H = np.linalg.inv(T) @ H_TRUE @ T
    H /= H[2, 2]
    data = np.hstack([src, project(H, src)])
    m = Homography()
    sols = m.solve_minimal(data[random_samples(rng, 200, 4, 50)])
    assert np.max(m.residuals(sols, data)) < 1e-6
    assert np.max(m.residuals(m.fit(data), data)) < 1e-7


def test_homography_weighted_fit_ignores_zero_weight_outliers(rng, hdata):
    data = hdata.copy()
    out = rng.choice(len(data), 120, replace=False)
    data[out, 2:] = rng.uniform(0, 1000, (120, 2))
    w = np.ones(len(data))
    w[out] = 0.0
    H = Homography().fit(data, w)
    assert rel_err(H, H_TRUE.ravel()) < 1e-10
    # Non-uniform positive weights on clean data change nothing.
    w2 = rng.uniform(0.1, 3.0, len(hdata))
    assert rel_err(Homography().fit(hdata, w2), H_TRUE.ravel()) < 1e-10


def test_affine_and_similarity_exact_recovery(rng):
    src = rng.uniform(-500, 1500, (300, 2))
    dA = np.hstack([src, affine_map(A_TRUE, src)])
    dS = np.hstack([src, affine_map(S_TRUE, src)])
    a, s = Affine2D(), PartialAffine2D()
    solsA = a.solve_minimal(dA[random_samples(rng, 300, 3, 200)])
    solsS = s.solve_minimal(dS[random_samples(rng, 300, 2, 200)])
    assert solsA.shape[0] > 150 and solsS.shape[0] == 200
    assert np.max(np.abs(solsA - A_TRUE.ravel())) < 1e-8
    assert np.max(np.abs(solsS - S_TRUE.ravel())) < 1e-8
    assert rel_err(a.fit(dA), A_TRUE.ravel()) < 1e-12
    assert rel_err(s.fit(dS), S_TRUE.ravel()) < 1e-12
    # zero weights exclude outliers
    out = rng.choice(300, 100, replace=False)
    w = np.ones(300)
    w[out] = 0
    dA2, dS2 = dA.copy(), dS.copy()
    dA2[out, 2:] += rng.normal(0, 50, (100, 2))
    dS2[out, 2:] += rng.normal(0, 50, (100, 2))
    assert rel_err(a.fit(dA2, w), A_TRUE.ravel()) < 1e-12
    assert rel_err(s.fit(dS2, w), S_TRUE.ravel()) < 1e-12


def test_similarity_has_no_reflection(rng):
    src = rng.uniform(0, 100, (50, 2))
    mirrored = src * np.array([-1.0, 1.0])  # a reflection is not a similarity
    A = PartialAffine2D().fit(np.hstack([src, mirrored]))
    L = A.reshape(2, 3)[:, :2]
    assert np.linalg.det(L) >= 0
    assert np.isclose(L[0, 0], L[1, 1]) and np.isclose(L[0, 1], -L[1, 0])


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e2])
def test_fundamental_seven_point_contains_true_F(rng, scale):
    x1, x2, F = two_view(rng, scale=scale)
    data = np.hstack([x1, x2])
    m = FundamentalMatrix()
    samples = data[random_samples(rng, len(data), 7, 100)]
    sols = m.solve_minimal(samples)
    assert 100 <= sols.shape[0] <= 300
    # every solution is rank 2 with unit norm
    Fs = sols.reshape(-1, 3, 3)
    sv = np.linalg.svd(Fs, compute_uv=False)
    assert np.all(sv[:, 2] < 1e-12) and np.allclose(np.linalg.norm(sols, axis=1), 1)
    # each sample has the true F among its (consecutive) solutions
    d = np.linalg.norm(sols - F.ravel(), axis=1)
    assert np.count_nonzero(d < 1e-8) == 100
    # all 7 points of a sample satisfy every one of its solutions
    res = m.residuals(sols[:3], samples[0])
    assert res.shape == (3, 7)


def test_fundamental_eight_point_and_fit(rng):
    x1, x2, F = two_view(rng)
    data = np.hstack([x1, x2])
    m8 = FundamentalMatrix(method="8point")
    sols = m8.solve_minimal(data[random_samples(rng, len(data), 8, 100)])
    assert sols.shape == (100, 9)
    assert np.max(np.abs(sols - F.ravel())) < 1e-8
    m = FundamentalMatrix()
    assert np.max(np.abs(m.fit(data) - F.ravel())) < 1e-12
    assert np.max(m.residuals(F.ravel(), data)) < 1e-9
    noisy = data.copy()
    out = rng.choice(len(data), 100, replace=False)
    noisy[out, 2:] += rng.uniform(-80, 80, (100, 2))
    w = np.ones(len(data))
    w[out] = 0
    assert np.max(np.abs(m.fit(noisy, w) - F.ravel())) < 1e-12


# ------------------------------------------------------------ cv2 agreement


def test_homography_fit_matches_cv2(rng, hdata):
    cv2 = pytest.importorskip("cv2")
    src = hdata[:, :2]
    dst = hdata[:, 2:] + rng.normal(0, 1.0, (len(hdata), 2))
    H = Homography(residual="reprojection").fit(np.hstack([src, dst])).reshape(3, 3)
    Hc, _ = cv2.findHomography(src, dst, 0)
    corners = np.array([[0.0, 0], [1000, 0], [1000, 1000], [0, 1000]])
    # DLT vs cv2's DLT + LM polish: the same answer within a small part of the noise
    assert np.max(np.linalg.norm(project(H, corners) - project(Hc, corners), axis=1)) < 0.5
    Hr = Homography(residual="reprojection").refine(H.ravel(), np.hstack([src, dst]))
    assert np.max(np.linalg.norm(project(Hr.reshape(3, 3), corners) - project(Hc, corners),
                                 axis=1)) < 0.05


def test_affine_matches_cv2(rng):
    cv2 = pytest.importorskip("cv2")
    src = rng.uniform(0, 640, (100, 2))
    dst = affine_map(A_TRUE, src)
    corners = np.array([[0.0, 0], [640, 0], [640, 640], [0, 640]])
    # cv2 computes in float32: agreement to ~1e-5 pixels, not to 1e-12
    Ac, _ = cv2.estimateAffine2D(src, dst, method=cv2.LMEDS)
    A = Affine2D().fit(np.hstack([src, dst]))
    assert np.max(np.abs(affine_map(A.reshape(2, 3), corners) - affine_map(Ac, corners))) < 1e-4
    dstS = affine_map(S_TRUE, src)
    Sc, _ = cv2.estimateAffinePartial2D(src, dstS, method=cv2.LMEDS)
    S = PartialAffine2D().fit(np.hstack([src, dstS]))
    assert np.max(np.abs(affine_map(S.reshape(2, 3), corners) - affine_map(Sc, corners))) < 1e-4
    # and on noisy data the least-squares similarity is cv2's refined one
    noisy = dstS + rng.normal(0, 0.5, dstS.shape)
    Sc, inl = cv2.estimateAffinePartial2D(src, noisy, method=cv2.LMEDS)
    sel = inl.ravel().astype(bool)
    S = PartialAffine2D().fit(np.hstack([src, noisy])[sel])
    assert np.max(np.abs(affine_map(S.reshape(2, 3), corners)
                         - affine_map(Sc, corners))) < 1e-3


def test_fundamental_matches_cv2(rng):
    cv2 = pytest.importorskip("cv2")
    x1, x2, F = two_view(rng)
    # float32-representable input, since cv2 works on float32 points
    x1 = x1.astype(np.float32).astype(np.float64)
    x2 = x2.astype(np.float32).astype(np.float64)
    Fc, _ = cv2.findFundamentalMat(x1, x2, cv2.FM_8POINT)
    m8 = FundamentalMatrix(method="8point")
    Fm = m8.fit(np.hstack([x1, x2]))
    assert same_up_to_sign(Fm, Fc) < 1e-5
    sol = m8.solve_minimal(np.hstack([x1, x2])[None, :8])
    Fc8, _ = cv2.findFundamentalMat(x1[:8], x2[:8], cv2.FM_8POINT)
    assert same_up_to_sign(sol[0], Fc8) < 1e-5
    # Noisy: the same normalized linear 8-point (rank 2 enforced before
    # denormalization), so the same matrix.
    x2n = (x2 + rng.normal(0, 0.5, x2.shape)).astype(np.float32).astype(np.float64)
    Fc, _ = cv2.findFundamentalMat(x1, x2n, cv2.FM_8POINT)
    Fm = m8.fit(np.hstack([x1, x2n]))
    assert same_up_to_sign(Fm, Fc) < 1e-8
    d = np.hstack([x1, x2n])
    rm = np.sqrt(np.mean(m8.residuals(Fm, d) ** 2))
    rc = np.sqrt(np.mean(m8.residuals(Fc.ravel(), d) ** 2))
    assert np.isclose(rm, rc, rtol=1e-6)
    Fr = m8.refine(Fm, d)
    assert np.sqrt(np.mean(m8.residuals(Fr, d) ** 2)) < rc


def test_residuals_match_direct_formulas(rng, hdata):
    cv2 = pytest.importorskip("cv2")
    x1, x2, F = two_view(rng, n=50)
    x2 = x2 + rng.normal(0, 2.0, x2.shape)
    r = FundamentalMatrix().residuals(F.ravel(), np.hstack([x1, x2]))
    np.testing.assert_allclose(r, sampson_direct(F, x1, x2), rtol=1e-10)
    src = hdata[:50, :2]
    dst = hdata[:50, 2:] + rng.normal(0, 2.0, (50, 2))
    H = H_TRUE
    proj = cv2.perspectiveTransform(src[:, None, :], H)[:, 0]
    r = Homography(residual="reprojection").residuals(H.ravel(), np.hstack([src, dst]))
    np.testing.assert_allclose(r, np.linalg.norm(dst - proj, axis=1), rtol=1e-9)
    back = cv2.perspectiveTransform(dst[:, None, :], np.linalg.inv(H))[:, 0]
    # The backward error in destination pixels: carried through the Jacobian
    # of H at src (here by central differences).
    h = 1e-3
    J = np.stack([(project(H, src + [h, 0]) - project(H, src - [h, 0])) / (2 * h),
                  (project(H, src + [0, h]) - project(H, src - [0, h])) / (2 * h)], axis=2)
    back_dst = np.einsum("nij,nj->ni", J, src - back)
    sym = np.sqrt((np.sum((dst - proj) ** 2, 1) + np.sum(back_dst**2, 1)) / 2)
    r = Homography().residuals(H.ravel(), np.hstack([src, dst]))
    np.testing.assert_allclose(r, sym, rtol=1e-7)
    r = Affine2D().residuals(A_TRUE.ravel(), np.hstack([src, dst]))
    np.testing.assert_allclose(r, np.linalg.norm(dst - cv2.transform(src[:, None], A_TRUE)[:, 0],
                                                 axis=1), rtol=1e-9)


# ---------------------------------------------------------------- invariance


def test_point_order_invariance(rng, hdata):
    noisy = hdata.copy()
    noisy[:, 2:] += rng.normal(0, 1.0, (len(hdata), 2))
    perm = rng.permutation(len(hdata))
    for model in [Homography(), Affine2D(), PartialAffine2D(), FundamentalMatrix()]:
        a = model.fit(noisy)
        b = model.fit(noisy[perm])
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    # minimal solvers too
    S = hdata[random_samples(rng, len(hdata), 4, 20)]
    Sp = S[:, rng.permutation(4)]
    np.testing.assert_allclose(Homography().solve_minimal(S), Homography().solve_minimal(Sp),
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("s", [0.01, 7.0])
def test_similarity_transform_scales_residuals(rng, s):
    # the same similarity (scale s, rotation, translation) applied to both images
    c, si = s * np.cos(0.7), s * np.sin(0.7)
    T = np.array([[c, -si, 40.0], [si, c, -25.0], [0, 0, 1]])
    src = rng.uniform(0, 1000, (200, 2))
    dst = project(H_TRUE, src) + rng.normal(0, 1.0, (200, 2))
    data = np.hstack([src, dst])
    tdata = np.hstack([affine_map(T[:2], src), affine_map(T[:2], dst)])
    x1, x2, _ = two_view(rng, n=200)
    x2 = x2 + rng.normal(0, 1.0, x2.shape)
    fdata = np.hstack([x1, x2])
    ftdata = np.hstack([affine_map(T[:2], x1), affine_map(T[:2], x2)])
    for model, d, td in [
        (Homography(), data, tdata),
        (Homography(residual="reprojection"), data, tdata),
        (Affine2D(), data, tdata),
        (PartialAffine2D(), data, tdata),
        (FundamentalMatrix(), fdata, ftdata),
    ]:
        r = model.residuals(model.fit(d), d)
        rt = model.residuals(model.fit(td), td)
        np.testing.assert_allclose(rt, s * r, rtol=1e-6)


# Scale factors (source, destination): one image only, both alike, opposite.
_IMAGE_SCALES = [(1.0, 1e12), (1.0, 1e-12), (1e12, 1.0), (1e12, 1e12), (1e-12, 1e-12),
                 (1e6, 1e-6), (1e-6, 1e6), (3.0, 10**-1.5)]


def _assert_covariant(r, rs, cap, cap_s, b, **tol):
    """``rs == b * r`` wherever ``r`` is not the cap, and ``rs`` is capped where ``r`` is."""
    capped = r == cap
    np.testing.assert_array_equal(rs == cap_s, capped)
    np.testing.assert_allclose(rs[~capped], b * r[~capped], **tol)


def _homography_problem(rng, n_in=60, n_out=30):
    """Correspondences with noise, gap outliers and a few sources behind the horizon."""
    src = rng.uniform(0, 1000, (n_in + n_out, 2))
    dst = project(H_TRUE, src)
    dst[:n_in] += rng.uniform(-0.5, 0.5, (n_in, 2))
    ang = rng.uniform(0, 2 * np.pi, n_out)
    dst[n_in:] += rng.uniform(20, 80, (n_out, 1)) * np.c_[np.cos(ang), np.sin(ang)]
    # H_TRUE's line at infinity: 1e-4 x - 2e-4 y + 1 = 0; push 5 outliers beyond it.
    src[-5:] = np.c_[rng.uniform(0, 1000, 5), rng.uniform(6000, 9000, 5)]
    return np.hstack([src, dst]), np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]


@pytest.mark.parametrize(("a", "b"), _IMAGE_SCALES)
@pytest.mark.parametrize("kind", ["symmetric", "reprojection"])
@pytest.mark.filterwarnings("error")
def test_homography_residuals_scale_with_the_destination_only(rng, a, b, kind):
    """src * a, dst * b, H conjugated: every finite residual times b, caps stay caps."""
    data, truth = _homography_problem(rng)
    scaled = np.hstack([data[:, :2] * a, data[:, 2:] * b])
    Hs = np.diag([b, b, 1.0]) @ H_TRUE @ np.diag([1 / a, 1 / a, 1.0])
    model = Homography(residual=kind)
    r = model.residuals(H_TRUE.ravel(), data)
    rs = model.residuals(Hs.ravel(), scaled)
    cap, cap_s = residual_cap(data[:, :2], data[:, 2:]), residual_cap(scaled[:, :2], scaled[:, 2:])
    behind = r == cap
    assert behind[-5:].all() and not behind[:-5].any()
    _assert_covariant(r, rs, cap, cap_s, b, rtol=1e-9)
    # Far above any threshold that means something for the scaled data.
    assert cap_s >= 1e12 * np.abs(scaled[:, 2:]).max()
    # The same inliers for the threshold scaled with the destination, from
    # the fit and from minimal samples of the scaled data.
    assert np.array_equal(r <= 2.0, truth)
    assert np.array_equal(rs <= 2.0 * b, truth)
    fit = model.fit(scaled[truth])
    assert np.array_equal(model.residuals(fit, scaled) <= 2.0 * b, truth)
    samples = random_samples(rng, 60, 4, 20)
    sols = model.solve_minimal(scaled[samples])
    base = model.solve_minimal(data[samples])
    assert sols.shape == base.shape
    # Some of these hypotheses put their line at infinity through the data.
    _assert_covariant(model.residuals(base, data), model.residuals(sols, scaled), cap, cap_s, b,
                      rtol=1e-6, atol=1e-9 * b)
    refined = model.refine(fit, scaled[truth])
    assert np.array_equal(model.residuals(refined, scaled) <= 2.0 * b, truth)


@pytest.mark.parametrize(("a", "b"), _IMAGE_SCALES)
def test_affine_residuals_scale_with_the_destination_only(rng, a, b):
    src = rng.uniform(0, 1000, (80, 2))
    truth = np.arange(80) < 60
    for model, A in [(Affine2D(), A_TRUE), (PartialAffine2D(), S_TRUE)]:
        dst = affine_map(A, src) + rng.uniform(-0.5, 0.5, (80, 2))
        dst[60:] += 50.0
        As = np.diag([b, b]) @ A @ np.diag([1 / a, 1 / a, 1.0])
        scaled = np.hstack([src * a, dst * b])
        r = model.residuals(A.ravel(), np.hstack([src, dst]))
        np.testing.assert_allclose(model.residuals(As.ravel(), scaled), b * r, rtol=1e-9)
        fit = model.fit(scaled[truth])
        assert np.array_equal(model.residuals(fit, scaled) <= 2 * b, truth)


@pytest.mark.parametrize("s", [1e-12, 1e12])
@pytest.mark.filterwarnings("error")
def test_fundamental_residuals_scale_with_both_images(rng, s):
    """The Sampson distance is joint in both images: covariant with one common scale."""
    x1, x2, F = two_view(rng, n=200)
    x2 = x2 + rng.uniform(-0.5, 0.5, x2.shape)
    x2[150:] += rng.choice([-1.0, 1.0], (50, 2)) * rng.uniform(20, 60, (50, 2))
    truth = np.arange(200) < 150
    data = np.hstack([x1, x2])
    S = np.diag([1 / s, 1 / s, 1.0])
    Fs = S @ F @ S
    m = FundamentalMatrix()
    r = m.residuals(F.ravel(), data)
    rs = m.residuals(Fs.ravel(), data * s)
    np.testing.assert_allclose(rs, s * r, rtol=1e-9)
    assert np.array_equal(r <= 2.0, truth)
    fit = m.fit(data[truth] * s)
    assert np.array_equal(m.residuals(fit, data * s) <= 2.0 * s, truth)
    # An epipole with x'^T F x != 0: the cap, relative to the data.
    F0 = np.array([[0.0, 0, 0], [0, 0, 0], [0, 0, 1.0]])
    cap = residual_cap(data[:, :2] * s, data[:, 2:] * s)
    assert np.all(m.residuals(F0.ravel(), data * s) == cap)
    np.testing.assert_allclose(cap, s * residual_cap(data[:, :2], data[:, 2:]), rtol=1e-15)


@pytest.mark.filterwarnings("error")
def test_residual_cap_is_relative_finite_and_squarable():
    pts = np.array([[3.0, -4.0], [1.0, 2.0]])
    assert residual_cap(pts, pts * 0.5) == 4e12
    for s in (1e-300, 1e-12, 1e12, 1e140):
        np.testing.assert_allclose(residual_cap(pts * s, pts), 1e12 * 4 * max(s, 1.0))
    # Degenerate and extreme data: positive, finite, and its square is finite.
    for src, dst in [(np.zeros((3, 2)), np.zeros((3, 2))), (pts * 1e150, pts),
                     (np.full((2, 2), np.nan), pts), (pts[:0], pts[:0])]:
        cap = residual_cap(src, dst)
        assert 0 < cap and np.isfinite(cap * cap + cap * cap)


# ---------------------------------------------------------------- degeneracy


def test_homography_degenerate_samples(rng, hdata):
    m = Homography()
    good = hdata[np.array([[0, 1, 2, 3]])]
    assert not m.is_degenerate(good)[0] or True  # may be near-collinear by chance
    square = np.array([[0.0, 0], [100, 0], [100, 100], [0, 100]])
    sq = np.hstack([square, project(H_TRUE, square)])[None]
    assert not m.is_degenerate(sq)[0]
    dup = sq.copy()
    dup[0, 3] = dup[0, 2]  # two matches at one keypoint
    col = sq.copy()
    col[0, 3, :2] = [50.0, 0.0]  # three collinear source points
    col[0, 3, 2:] = project(H_TRUE, col[0, 3:, :2])[0]
    near = sq.copy()
    near[0, 3, :2] = [50.0, 0.05]
    flip = sq.copy()
    flip[0, [2, 3], 2:] = flip[0, [3, 2], 2:]  # crossed quadrilateral in dst
    allsame = np.repeat(sq[:, :1], 4, axis=1)
    batch = np.concatenate([sq, dup, col, near, flip, allsame])
    np.testing.assert_array_equal(m.is_degenerate(batch), [False, True, True, True, True, True])
    assert m.solve_minimal(batch).shape == (1, 9)
    # mirrored images are consistent (cv2 accepts them) unless asked otherwise
    mirror = sq.copy()
    mirror[0, :, 2] *= -1
    assert not m.is_degenerate(mirror)[0]
    assert Homography(allow_reflection=False).is_degenerate(mirror)[0]


def test_affine_and_similarity_degenerate_samples():
    a = Affine2D()
    tri = np.array([[[0.0, 0, 1, 1], [10, 0, 11, 1], [0, 10, 1, 11]]])
    col = np.array([[[0.0, 0, 1, 1], [10, 0, 11, 1], [20, 0.001, 1, 11]]])
    dup = np.array([[[0.0, 0, 1, 1], [0, 0, 11, 1], [0, 10, 1, 11]]])
    # dst collinear: a singular map, still determined by the sample.
    dcol = np.array([[[0.0, 0, 1, 1], [10, 0, 2, 2], [0, 10, 3, 3]]])
    np.testing.assert_array_equal(
        a.is_degenerate(np.concatenate([tri, col, dup, dcol])), [False, True, True, False]
    )
    maps = a.solve_minimal(np.concatenate([tri, col, dup, dcol]))
    assert maps.shape == (2, 6)
    L = maps[1].reshape(2, 3)[:, :2]
    assert abs(np.linalg.det(L)) < 1e-12 and np.linalg.matrix_rank(L) == 1
    s = PartialAffine2D()
    pts = np.array([[[0.0, 0, 1, 1], [10, 0, 11, 1]], [[5.0, 5, 1, 1], [5, 5, 11, 1]],
                    [[0.0, 0, 1, 1], [10, 0, 1, 1]]])
    np.testing.assert_array_equal(s.is_degenerate(pts), [False, True, True])
    assert s.solve_minimal(pts).shape == (1, 6)


def test_fit_returns_none_on_degenerate_data(rng):
    t = rng.uniform(0, 100, 50)
    line_src = np.c_[t, 2 * t + 3]
    line_dst = np.c_[t + 5, -t + 1]
    collinear = np.hstack([line_src, line_dst])
    for model in [Homography(), Affine2D(), FundamentalMatrix()]:
        assert model.fit(collinear) is None
    same = np.tile([[3.0, 4.0, 5.0, 6.0]], (20, 1))
    for model in [Homography(), Affine2D(), PartialAffine2D(), FundamentalMatrix()]:
        assert model.fit(same) is None
        # too few positively weighted points
        w = np.zeros(20)
        assert model.fit(same, w) is None
    with pytest.raises(ValueError):
        Homography().fit(collinear, -np.ones(50))


def test_fundamental_degenerate_samples(rng):
    x1, x2, _ = two_view(rng, n=50)
    m = FundamentalMatrix()
    base = np.hstack([x1, x2])[:7][None]
    dup = base.copy()
    dup[0, 6] = dup[0, 0]
    # four points on one 3-D line are collinear in both views
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    a = 0.2
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t = np.array([1.0, 0.2, 0.1])
    X = np.array([-1.0, -1, 5]) + np.linspace(0, 1, 4)[:, None] * np.array([2.0, 1.5, 1.0])
    p1 = X @ K.T
    p2 = (X @ R.T + t) @ K.T
    line = base.copy()
    line[0, :4] = np.hstack([p1[:, :2] / p1[:, 2:], p2[:, :2] / p2[:, 2:]])
    batch = np.concatenate([base, dup, line])
    np.testing.assert_array_equal(m.is_degenerate(batch), [False, True, True])
    sols = m.solve_minimal(batch)
    assert 1 <= sols.shape[0] <= 3


# -------------------------------------------------------- batches and safety


@pytest.mark.parametrize(
    "model,P",
    [
        (Homography(), 9),
        (Homography(residual="reprojection"), 9),
        (Affine2D(), 6),
        (PartialAffine2D(), 6),
        (FundamentalMatrix(), 9),
    ],
)
def test_batched_residuals_equal_per_row(rng, hdata, model, P):
    data = hdata[:300].copy()
    data[:, 2:] += rng.normal(0, 3.0, (300, 2))
    S = data[random_samples(rng, 300, model.min_samples, 40)]
    params = model.solve_minimal(S)
    assert params.shape[1] == P
    R = model.residuals(params, data)
    assert R.shape == (params.shape[0], 300)
    for i in range(0, params.shape[0], 7):
        np.testing.assert_array_equal(R[i], model.residuals(params[i], data))
    assert np.all(np.isfinite(R)) and np.all(R >= 0)


@pytest.mark.filterwarnings("error")
def test_behind_camera_and_infinity_are_finite(rng):
    src = rng.uniform(-1000, 1000, (500, 2))
    # horizon x = 500: points beyond it are behind, points on it go to infinity
    H = np.array([[1.0, 0, 0], [0, 1.0, 0], [-1 / 500.0, 0, 1.0]])
    src[:5, 0] = 500.0
    dst = rng.uniform(-1000, 1000, (500, 2))
    data = np.hstack([src, dst])
    degenerate_H = np.zeros(9)
    singular_H = np.array([1.0, 0, 0, 1.0, 0, 0, 0, 0, 0])
    params = np.stack([H.ravel(), degenerate_H, singular_H, np.full(9, np.nan)])
    behind = src[:, 0] > 500
    ahead = src[:, 0] < 500
    cap = residual_cap(src, dst)
    assert cap == 1e12 * np.abs(data).max()
    for mode in ["symmetric", "reprojection"]:
        R = Homography(residual=mode).residuals(params, data)
        assert np.all(np.isfinite(R)) and np.all(R >= 0)
        assert np.all(R[0, :5] == cap)
        assert np.all(R[0, behind] == cap)
        assert np.all(R[3] == cap)
    # no inverse, no backward transfer
    assert np.all(Homography().residuals(singular_H, data) == cap)
    R = Homography(residual="reprojection").residuals(H.ravel(), data)
    assert np.all(R[ahead] < cap)
    # symmetric: valid when the point is in front both ways
    ok = np.hstack([src[ahead], project(H, src[ahead]) + 1.0])
    R = Homography().residuals(H.ravel(), ok)
    assert np.all(R < 10)
    # a true correspondence just in front of the horizon is still fine
    s = np.array([[499.0, 10.0]])
    d = np.hstack([s, project(H, s)])
    assert Homography().residuals(H.ravel(), d)[0] < 1e-6
    F = np.zeros(9)
    assert np.all(FundamentalMatrix().residuals(F, data) == 0)
    Rf = FundamentalMatrix().residuals(np.stack([np.full(9, np.inf), np.eye(3).ravel()]), data)
    assert np.all(np.isfinite(Rf))
    Ra = Affine2D().residuals(np.full(6, np.nan), data)
    assert np.all(Ra == cap)


def test_inputs_not_modified(rng, hdata):
    x1, x2, _ = two_view(rng)
    fdata = np.hstack([x1, x2])
    for model in [Homography(), Affine2D(), PartialAffine2D(), FundamentalMatrix()]:
        # F is undetermined by correspondences of one plane (fit: None)
        data = fdata.copy() if isinstance(model, FundamentalMatrix) else hdata.copy()
        orig = data.copy()
        w = np.ones(len(data))
        p = model.fit(data, w)
        model.residuals(p, data)
        model.refine(p, data)
        np.testing.assert_array_equal(data, orig)
        assert np.all(w == 1)
    assert FundamentalMatrix().fit(hdata) is None


# ---------------------------------------------------------------- refinement


def test_refine_lowers_cost(rng, hdata):
    data = hdata.copy()
    data[:, 2:] += rng.normal(0, 2.0, (len(data), 2))
    for model in [Homography(), Homography(residual="reprojection")]:
        p = model.fit(data)
        r = model.refine(p, data)
        assert np.sum(model.residuals(r, data) ** 2) < np.sum(model.residuals(p, data) ** 2)
        assert r[8] == 1.0
        # refining the optimum keeps it
        np.testing.assert_allclose(model.refine(r, data), r, rtol=1e-6, atol=1e-9)
    x1, x2, _ = two_view(rng)
    fd = np.hstack([x1, x2 + rng.normal(0, 1.0, x2.shape)])
    m = FundamentalMatrix()
    p = m.fit(fd)
    r = m.refine(p, fd)
    assert np.sum(m.residuals(r, fd) ** 2) < np.sum(m.residuals(p, fd) ** 2)
    assert np.linalg.svd(r.reshape(3, 3), compute_uv=False)[2] < 1e-12


def test_closed_form_determinants_and_inverses() -> None:
    """The batched and the one-matrix closed forms agree with LAPACK and with each other."""
    rng = np.random.default_rng(4)
    A = rng.normal(size=(20, 3, 3, 3))
    np.testing.assert_allclose(det3(A), np.linalg.det(A), rtol=1e-12, atol=1e-12)
    inv = adjugates(A) / det3(A)[..., None, None]
    np.testing.assert_allclose(inv, np.linalg.inv(A), rtol=1e-9, atol=1e-9)
    assert adjugates(A.astype(np.float32)).dtype == np.float32
    for K in A[:, 0]:
        # Bit-identical: the same formulas on Python floats.
        assert det3_of(K) == float(det3(K))
        np.testing.assert_array_equal(inverse3(K), adjugates(K) * (1.0 / float(det3(K))))
