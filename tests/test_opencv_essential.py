"""Essential matrix and relative pose: the five-point solver, the loop model and the cv2 adapters.

* the five-point solver (`scgp_robust.models.essential.five_point`) against
  known answers (random R, t, points: the true E is among the solutions)
  and against cv2's own five-point solver on the same sample;
* the ``"essential"`` loop model (`fit_correspondences`) and the final
  polish on synthetic scenes;
* `find_essential_mat` / `recover_pose` against cv2 on the same input:
  shapes, dtypes, scales, the ``None`` forms, the overloads, the masks;
  bad input, no mutation, determinism;
* OpenCV's ``modules/calib3d/test/test_usac.cpp`` (``modules/3d`` in 5.x),
  its essential-matrix cases ported: ``usac_Essential.accuracy`` (1500
  points, inlier ratios 0.35 ... 0.85, 0.01 px noise, threshold 1 px,
  confidence 0.99, the USAC flags) and the essential part of
  ``usac_testUsacParams.accuracy`` (two cameras, the default
  ``cv2.UsacParams``, the inlier ratio its 5000 iterations stand for),
  with upstream's ``checkInliersMask`` (every mask inlier's symmetric
  epipolar distance in normalized coordinates below ``thr / f * 1.001``;
  more than 80 % of the true inliers found). numpy's seeded generator
  replaces ``cv::theRNG()``; the adapter runs one estimator for every USAC
  flag, so it is called once per problem.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _scenes import euler_rotation

from scgp_robust import opencv as so
from scgp_robust._opencv_calibrated import _recover_numpy, decompose_essential
from scgp_robust.engine_fast import fit_correspondences
from scgp_robust.models.essential import (
    essential_from_rt,
    five_point,
    refine_essential,
    sampson_distances,
)

cv2 = pytest.importorskip("cv2")


# ------------------------------------------------------------------ scenes
def _rotation(rng: np.random.Generator, max_angle: float = 0.5) -> np.ndarray:
    w = rng.normal(size=3)
    w *= rng.uniform(0.0, max_angle) / np.linalg.norm(w)
    return cv2.Rodrigues(w)[0]


def _scene(
    rng: np.random.Generator,
    n: int = 300,
    outliers: float = 0.3,
    sigma: float = 0.5,
    f: float = 800.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two views of points in front of both cameras: ``(p1, p2, K, R, t, is_inlier)``."""
    K = np.array([[f, 0.0, 640.0], [0.0, f, 480.0], [0.0, 0.0, 1.0]])
    R = _rotation(rng, 0.3)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    n_in = int(round(n * (1 - outliers)))
    X = np.c_[rng.uniform(-2, 2, n_in), rng.uniform(-1.5, 1.5, n_in), rng.uniform(4, 10, n_in)]
    Y = X @ R.T + t
    p1 = (X / X[:, 2:]) @ K.T
    p2 = (Y / Y[:, 2:]) @ K.T
    p1 = p1[:, :2] + rng.normal(0, sigma, (n_in, 2))
    p2 = p2[:, :2] + rng.normal(0, sigma, (n_in, 2))
    n_out = n - n_in
    p1 = np.vstack([p1, rng.uniform([0, 0], [1280, 960], (n_out, 2))])
    p2 = np.vstack([p2, rng.uniform([0, 0], [1280, 960], (n_out, 2))])
    lab = np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]
    perm = rng.permutation(n)
    return p1[perm], p2[perm], K, R, t, lab[perm]


def _rot_err(R1: np.ndarray, R2: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(R1.T @ R2) - 1) / 2))))


def _dir_err(t1: np.ndarray, t2: np.ndarray) -> float:
    t1, t2 = np.ravel(t1), np.ravel(t2)
    c = abs(float(t1 @ t2)) / (np.linalg.norm(t1) * np.linalg.norm(t2))
    return math.degrees(math.acos(min(1.0, c)))


def _same_up_to_sign(A: np.ndarray, B: np.ndarray) -> float:
    a = np.ravel(A) / np.linalg.norm(A)
    b = np.ravel(B) / np.linalg.norm(B)
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


# -------------------------------------------------------- five-point solver
def _minimal_samples(rng: np.random.Generator, m: int):
    x1, x2, Es = [], [], []
    for _ in range(m):
        R = _rotation(rng, 1.0)
        t = rng.normal(size=3)
        X = np.c_[rng.uniform(-1, 1, (5, 2)), rng.uniform(3, 6, 5)]
        Y = X @ R.T + t
        x1.append(X[:, :2] / X[:, 2:])
        x2.append(Y[:, :2] / Y[:, 2:])
        Es.append(essential_from_rt(R, t))
    return np.array(x1), np.array(x2), Es


def test_five_point_known_answer_batched() -> None:
    """For random R, t and points the true E is among each sample's solutions."""
    rng = np.random.default_rng(0)
    x1, x2, Es = _minimal_samples(rng, 60)
    E, sample = five_point(x1, x2)
    assert E.shape[1] == 9 and sample.shape == (E.shape[0],)
    counts = np.bincount(sample, minlength=60)
    assert counts.max() <= 10 and (counts % 2 == 0).all()  # real roots come with even count
    for i, E_true in enumerate(Es):
        best = min(_same_up_to_sign(e, E_true) for e in E[sample == i])
        assert best < 1e-7


def test_five_point_solutions_are_essential() -> None:
    """Every solution: unit norm, det 0, two equal singular values, zero epipolar residuals."""
    rng = np.random.default_rng(1)
    x1, x2, _ = _minimal_samples(rng, 20)
    E, sample = five_point(x1, x2)
    assert np.allclose(np.linalg.norm(E, axis=1), 1.0)
    for e, s in zip(E, sample, strict=True):
        M = e.reshape(3, 3)
        sv = np.linalg.svd(M, compute_uv=False)
        assert sv[2] < 1e-8 and abs(sv[0] - sv[1]) < 1e-6
        h1 = np.c_[x1[s], np.ones(5)]
        h2 = np.c_[x2[s], np.ones(5)]
        assert np.abs(np.einsum("ij,jk,ik->i", h2, M, h1)).max() < 1e-9


def test_five_point_matches_cv2_solver() -> None:
    """Same sample, same solution set as cv2's five-point (findEssentialMat on exactly 5 points)."""
    rng = np.random.default_rng(2)
    x1, x2, _ = _minimal_samples(rng, 15)
    for i in range(15):
        Ec, _ = cv2.findEssentialMat(x1[i], x2[i], np.eye(3), cv2.RANSAC, 0.999, 1e-3)
        ours, _ = five_point(x1[i : i + 1], x2[i : i + 1])
        theirs = Ec.reshape(-1, 3, 3)
        assert len(ours) == len(theirs)
        for e in theirs:
            assert min(_same_up_to_sign(e, o) for o in ours) < 1e-6


def test_five_point_degenerate_and_bad_shapes() -> None:
    x1 = np.zeros((1, 5, 2))
    E, s = five_point(x1, x1)
    assert E.shape == (0, 9) and s.shape == (0,)
    E, s = five_point(np.empty((0, 5, 2)), np.empty((0, 5, 2)))
    assert E.shape == (0, 9)
    with pytest.raises(ValueError, match="shape"):
        five_point(np.zeros((2, 4, 2)), np.zeros((2, 4, 2)))


def test_refine_essential_improves_a_perturbed_model() -> None:
    """The polish moves a perturbed E back towards the truth (noise-free inliers)."""
    rng = np.random.default_rng(3)
    p1, p2, K, R, t, _ = _scene(rng, n=200, outliers=0.0, sigma=0.0)
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    E_true = essential_from_rt(R, t)
    E0 = essential_from_rt(cv2.Rodrigues(np.array([0.002, -0.001, 0.001]))[0] @ R, t)
    E1 = refine_essential(E0, x1, x2, 5e-3)
    assert _same_up_to_sign(E1, E_true) < 0.1 * _same_up_to_sign(E0, E_true)
    assert np.abs(sampson_distances(E1, x1, x2)).max() < 1e-6


def test_pulled_uses_the_leave_one_out_residuals() -> None:
    """`_pulled`'s deleted residuals r / (1 - h) are the leave-one-out residuals of least squares.

    On a weighted linear least-squares problem the identity is exact: the
    residual of point i under the fit without it is r_i / (1 - h_i).
    """
    from scgp_robust.models import essential as me

    rng = np.random.default_rng(3)
    J = rng.normal(size=(40, 5))
    J[7] *= 30.0  # a point with leverage near 1
    w = rng.uniform(0.5, 1.0, 40)
    theta = rng.normal(size=5)
    y = J @ theta + rng.normal(0, 0.1, 40)
    y[7] += 5.0  # and wrong: the fit follows it
    fit = np.linalg.lstsq(J * np.sqrt(w)[:, None], y * np.sqrt(w), rcond=None)[0]
    res = J @ fit - y
    Hinv = np.linalg.inv((J * w[:, None]).T @ J)
    h = w * np.einsum("ij,jk,ik->i", J, Hinv, J)
    for i in (0, 7):
        keep = np.arange(40) != i
        loo = np.linalg.lstsq((J * np.sqrt(w)[:, None])[keep], (y * np.sqrt(w))[keep],
                              rcond=None)[0]
        assert J[i] @ loo - y[i] == pytest.approx(res[i] / (1 - h[i]), rel=1e-9)
    assert abs(res[7]) < 0.5 < 5.0 < abs(res[7] / (1 - h[7]))
    pulled = me._pulled(J, w, res, 1.0)
    np.testing.assert_array_equal(np.flatnonzero(pulled), [7])
    w0 = w.copy()
    w0[7] = 0.0  # outside the biweight: not the polish's to judge
    assert not me._pulled(J, w0, res, 1.0)[7]


def test_polish_does_not_rest_on_one_match(monkeypatch) -> None:
    """A match that alone holds the polished E (leverage near 1) takes no part in its second run.

    Here an inlier 4 px from the epipole: there the epipolar lines sweep
    round with the smallest turn of E, so its Jacobian dwarfs the others'
    and the first polish fits it to a few hundredths of a pixel. A wrong
    match there would be fitted as well (on the essential benchmark one
    11 px from the true E was held at 0.1 px by an E 0.19 degrees off).
    """
    from scgp_robust.models import essential as me

    rng = np.random.default_rng(0)
    p1, p2, K, R, t, _ = _scene(rng, n=100, outliers=0.1, sigma=0.5)
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    E_true, f = essential_from_rt(R, t), K[0, 0]
    c = 2.34 / f
    F = np.linalg.inv(K).T @ E_true @ np.linalg.inv(K)
    e1 = np.linalg.svd(F)[2][-1]
    i = int(np.argmin(np.linalg.norm(p1 - e1[:2] / e1[2], axis=1)))
    assert np.linalg.norm(p1[i] - e1[:2] / e1[2]) < 5.0
    calls = []
    real = me._pulled

    def spy(J, w, res, c):
        calls.append(real(J, w, res, c))
        return calls[-1]

    monkeypatch.setattr(me, "_pulled", spy)
    checked = me._refine_c(E_true, x1, x2, c, 10)
    assert [int(m.sum()) for m in calls] == [1]
    monkeypatch.setattr(me, "_pulled", lambda J, w, res, c: np.zeros(res.shape[0], bool))
    unchecked = me._refine_c(E_true, x1, x2, c, 10)
    held = abs(float(sampson_distances(unchecked, x1[i : i + 1], x2[i : i + 1])[0])) * f
    freed = abs(float(sampson_distances(checked, x1[i : i + 1], x2[i : i + 1])[0])) * f
    assert held < 0.05 < 5 * held < freed


def _behind_matches(rng: np.random.Generator, R: np.ndarray, t: np.ndarray, n: int):
    """Normalized matches of points behind both cameras, on the epipolar lines of ``R`` ≈ R."""
    X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), -rng.uniform(4, 10, n)]
    R_off = cv2.Rodrigues(np.array([0.0, 0.003, 0.0]))[0] @ R  # a pull, 2-3 px
    Y = X @ R_off.T + t
    assert np.all(Y[:, 2] < 0)
    return X[:, :2] / X[:, 2:], Y[:, :2] / Y[:, 2:]


def test_chirality_mask() -> None:
    """Matches behind a camera are rejected, under whichever of E's four poses is right."""
    from scgp_robust.models.essential import (
        _chirality_mask,
        _homogeneous_rows,
        decompose_essential,
    )

    rng = np.random.default_rng(8)
    R = _rotation(rng, 0.3)
    t = np.array([1.0, 0.2, 0.1])
    X = np.c_[rng.uniform(-2, 2, 40), rng.uniform(-1.5, 1.5, 40), rng.uniform(4, 10, 40)]
    far = np.array([[1e7, -2e7, 1e9]])  # no parallax: not judged
    pts = np.r_[X, -X[:10], far]  # -X: behind both cameras
    Y = pts @ R.T + t
    x1, x2 = pts[:, :2] / pts[:, 2:], Y[:, :2] / Y[:, 2:]
    want = np.r_[np.ones(40, bool), np.zeros(10, bool), True]
    R1, R2, tu = decompose_essential(essential_from_rt(R, t))
    for a, b, s in ((R1, R2, 1.0), (R2, R1, -1.0)):
        mask = _chirality_mask(a, b, s * tu[:, 0], _homogeneous_rows(x1), _homogeneous_rows(x2),
                               1e-3)
        np.testing.assert_array_equal(mask, want)


def test_polish_ignores_matches_behind_the_cameras(monkeypatch) -> None:
    """Wrong matches near the epipolar lines but behind the cameras take no part in the polish.

    Without the chirality test they are in the polish (within its Tukey
    width) and move it.
    """
    from scgp_robust.models import essential as me

    rng = np.random.default_rng(5)
    p1, p2, K, R, t, _ = _scene(rng, n=150, outliers=0.0, sigma=0.2)
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    b1, b2 = _behind_matches(rng, R, t, 15)
    E_true, c = essential_from_rt(R, t), 3.0 / K[0, 0]
    assert np.all(np.abs(sampson_distances(E_true, b1, b2)) < 2 * c)
    clean = me._refine_c(E_true, x1, x2, c, 10)
    mixed = me._refine_c(E_true, np.r_[x1, b1], np.r_[x2, b2], c, 10)
    np.testing.assert_array_equal(mixed, clean)
    monkeypatch.setattr(me, "_chirality_mask", lambda R1, R2, t, a, b, s: np.ones(a.shape[1], bool))
    pulled = me._refine_c(E_true, np.r_[x1, b1], np.r_[x2, b2], c, 10)
    assert _same_up_to_sign(pulled, clean) > 1e-4


def test_adapter_pose_ignores_matches_behind_the_cameras() -> None:
    """The compiled polish does the same: the pose with those matches is the pose without them."""
    rng = np.random.default_rng(5)
    p1, p2, K, R, t, _ = _scene(rng, n=150, outliers=0.0, sigma=0.2)
    b1, b2 = _behind_matches(rng, R, t, 15)
    q1 = (np.c_[b1, np.ones(len(b1))] @ K.T)[:, :2]
    q2 = (np.c_[b2, np.ones(len(b2))] @ K.T)[:, :2]
    errors = []
    for a, b in ((p1, p2), (np.r_[p1, q1], np.r_[p2, q2])):
        E, mask = so.find_essential_mat(a, b, K, cv2.RANSAC, 0.999, 1.0, 1000)
        _, Rr, _, _ = cv2.recoverPose(E[:3], a, b, K, mask=mask.copy())
        errors.append(_rot_err(Rr, R))
    assert abs(errors[1] - errors[0]) < 0.01  # degrees, of about 0.07


def test_loop_model_recovers_pose() -> None:
    """fit_correspondences('essential') on normalized points: the true pose, within noise."""
    rng = np.random.default_rng(4)
    p1, p2, K, R, t, lab = _scene(rng, n=400, outliers=0.5, sigma=0.5)
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    fit = fit_correspondences(
        "essential", x1, x2, threshold=1.0 / 800, max_iters=1000, confidence=0.999
    )
    assert fit.params is not None and fit.params.shape == (3, 3)
    _, Rr, tr, _ = cv2.recoverPose(fit.params, p1, p2, K)
    assert _rot_err(Rr, R) < 1.0 and _dir_err(tr, t) < 3.0
    # Most reported inliers are true inliers.
    assert lab[fit.inlier_mask].mean() > 0.95


# ---------------------------------------------------------- cv2 contracts
@pytest.fixture(scope="module")
def problem():
    return _scene(np.random.default_rng(10), n=300, outliers=0.3, sigma=0.5)


@pytest.mark.parametrize(
    "method", [cv2.RANSAC, cv2.LMEDS, cv2.USAC_MAGSAC, cv2.USAC_ACCURATE, cv2.USAC_DEFAULT]
)
def test_contract_against_cv2(problem, method: int) -> None:
    """Shapes, dtypes, scale and mask values as cv2's; the pose within noise of cv2's."""
    p1, p2, K, R, t, _ = problem
    E, mask = so.find_essential_mat(p1, p2, K, method, 0.999, 1.0)
    Ec, mc = cv2.findEssentialMat(p1, p2, K, method, 0.999, 1.0)
    assert E.shape == Ec.shape == (3, 3) and E.dtype == Ec.dtype == np.float64
    assert mask.shape == mc.shape and mask.dtype == mc.dtype == np.uint8
    assert set(np.unique(mask)) <= {0, 1}
    assert math.isclose(np.linalg.norm(E), np.linalg.norm(Ec), rel_tol=1e-4)
    sv = np.linalg.svd(E, compute_uv=False)
    assert sv[2] < 1e-10 * sv[0] and math.isclose(sv[0], sv[1], rel_tol=1e-9)
    _, Rr, tr, _ = cv2.recoverPose(E, p1, p2, K, mask=mask.copy())
    assert _rot_err(Rr, R) < 0.5 and _dir_err(tr, t) < 2.0
    # The mask is the Sampson distance within the threshold (1 px / f), as cv2's.
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    d = np.abs(sampson_distances(E, x1, x2)) * 800.0
    if method != cv2.LMEDS:
        assert np.array_equal(mask.ravel() != 0, d <= 1.0 + 1e-9)
    # cv2 and the adapter agree on the inlier set to within a few points.
    assert abs(int(mask.sum()) - int(mc.sum())) <= 0.1 * mc.sum()


def test_lmeds_threshold_from_the_data(problem) -> None:
    """LMEDS takes no threshold: the mask is the same for any threshold argument."""
    p1, p2, K, R, t, lab = problem
    E1, m1 = so.find_essential_mat(p1, p2, K, cv2.LMEDS, 0.999, 1.0)
    E2, m2 = so.find_essential_mat(p1, p2, K, cv2.LMEDS, 0.999, 7.0)
    assert np.array_equal(E1, E2) and np.array_equal(m1, m2)
    # method 0 is least median of squares in cv2's findEssentialMat too.
    E0, m0 = so.find_essential_mat(p1, p2, K, 0, 0.999, 1.0)
    assert np.array_equal(E0, E1)
    assert lab[m1.ravel() != 0].mean() > 0.9


def test_few_points_forms_as_cv2(problem) -> None:
    """5 points: every solution stacked (RANSAC, LMEDS); < 5: (None, None); 0: an error."""
    p1, p2, K, *_ = problem
    for method in (cv2.RANSAC, cv2.LMEDS):
        E, mask = so.find_essential_mat(p1[:5], p2[:5], K, method)
        Ec, mc = cv2.findEssentialMat(p1[:5], p2[:5], K, method)
        assert E.shape == Ec.shape and E.shape[1] == 3 and E.shape[0] % 3 == 0
        assert mask.shape == mc.shape == (5, 1) and mask.sum() == 5
        for e in Ec.reshape(-1, 3, 3):
            assert min(_same_up_to_sign(e, o) for o in E.reshape(-1, 3, 3)) < 1e-6
    E, mask = so.find_essential_mat(p1[:5], p2[:5], K, cv2.USAC_MAGSAC)
    assert E.shape == (3, 3)
    assert so.find_essential_mat(p1[:4], p2[:4], K) == (None, None)
    assert cv2.findEssentialMat(p1[:4], p2[:4], K) == (None, None)
    with pytest.raises(ValueError, match="at least one point"):
        so.find_essential_mat(p1[:0], p2[:0], K)


def test_overloads_agree(problem) -> None:
    """focal/pp, keyword, two-camera (no distortion) and K forms give one answer, bit for bit."""
    p1, p2, K, *_ = problem
    E, m = so.find_essential_mat(p1, p2, K)
    for E2, m2 in (
        so.find_essential_mat(p1, p2, 800.0, (640.0, 480.0)),
        so.find_essential_mat(p1, p2, focal=800.0, pp=(640.0, 480.0)),
        so.findEssentialMat(p1, p2, cameraMatrix=K, method=cv2.RANSAC, prob=0.999,
                            threshold=1.0, maxIters=1000),
        so.find_essential_mat(p1, p2, K, None, K, None),
        so.find_essential_mat(p1, p2, K, np.zeros(5), K, np.zeros(5), cv2.RANSAC, 0.999, 1.0),
        so.find_essential_mat(p1.reshape(-1, 1, 2), p2.reshape(-1, 1, 2), K),
        # cv2 4.x's overload without maxIters: an array in its place is the mask.
        so.find_essential_mat(p1, p2, K, cv2.RANSAC, 0.999, 1.0, np.zeros((len(p1), 1))),
    ):
        assert np.array_equal(E, E2) and np.array_equal(m, m2)
    # focal/pp defaults (1, (0, 0)) are cv2's: the points are taken as normalized.
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    En, mn = so.find_essential_mat(x1, x2, threshold=1.0 / 800.0)
    # Equal up to the polish's convergence tolerance (the two normalizations round apart).
    assert _same_up_to_sign(En, E) < 1e-5 and abs(int(mn.sum()) - int(m.sum())) <= 2


def test_usac_params_and_distortion_overloads(problem) -> None:
    """The UsacParams form takes its threshold; distortion is undone with cv2.undistortPoints."""
    p1, p2, K, R, t, _ = problem
    params = cv2.UsacParams()
    E, m = so.find_essential_mat(p1, p2, K, K, None, None, params)
    assert E.shape == (3, 3) and math.isclose(np.linalg.norm(E), math.sqrt(2.0))
    E15, m15 = so.find_essential_mat(p1, p2, K, cv2.USAC_DEFAULT, params.confidence,
                                     params.threshold, params.maxIterations)
    assert np.array_equal(E, E15) and np.array_equal(m, m15)
    # Distorted pixels: distort the ideal points with k1, then ask for undistortion.
    dist = np.array([-0.1, 0.01, 0.0, 0.0, 0.0])
    xn1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    xn2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    q1 = cv2.projectPoints(np.c_[xn1, np.ones(len(xn1))], np.zeros(3), np.zeros(3), K, dist)[0]
    q2 = cv2.projectPoints(np.c_[xn2, np.ones(len(xn2))], np.zeros(3), np.zeros(3), K, dist)[0]
    Ed, md = so.find_essential_mat(q1.reshape(-1, 2), q2.reshape(-1, 2), K, dist, K, dist)
    _, Rr, tr, _ = cv2.recoverPose(Ed, p1, p2, K, mask=md.copy())
    assert _rot_err(Rr, R) < 0.5 and _dir_err(tr, t) < 2.0


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((np.eye(2),), {}, "cameraMatrix"),
        ((np.zeros((3, 3)),), {}, "invertible"),
        ((np.full((3, 3), np.nan),), {}, "finite"),
        ((np.eye(3), cv2.RANSAC, 0.999, 0.0), {}, "threshold"),
        ((np.eye(3), cv2.RANSAC, 0.999, -1.0), {}, "threshold"),
        ((np.eye(3), cv2.RANSAC, 1.5), {}, "prob"),
        ((np.eye(3), cv2.RANSAC, 0.999, 1.0, 0), {}, "maxIters"),
        ((np.eye(3), "ransac"), {}, "method"),
        ((np.eye(3),), {"bogus": 1}, "bogus"),
        ((), {"focal": -1.0}, "focal"),
        ((), {"focal": 1.0, "pp": (1.0, 2.0, 3.0)}, "pp"),
        ((np.eye(3), np.zeros(3), np.eye(3), None), {}, "distortion"),
    ],
)
def test_bad_input_value_error(problem, args, kwargs, match) -> None:
    p1, p2, *_ = problem
    with pytest.raises(ValueError, match=match):
        so.find_essential_mat(p1, p2, *args, **kwargs)


@pytest.mark.parametrize("which", ["nan", "inf", "lengths", "columns", "strings"])
def test_bad_points_value_error(problem, which: str) -> None:
    p1, p2, K, *_ = problem
    a, b = p1.copy(), p2.copy()
    if which == "nan":
        a[3, 0] = np.nan
    elif which == "inf":
        b[7, 1] = np.inf
    elif which == "lengths":
        b = b[:-1]
    elif which == "columns":
        a = np.c_[a, a]
    else:
        a = a.astype(str)
    with pytest.raises(ValueError, match="points"):
        so.find_essential_mat(a, b, K)


def test_no_mutation_and_read_only_input(problem) -> None:
    p1, p2, K, *_ = problem
    a, b, k = p1.copy(), p2.copy(), K.copy()
    for arr in (a, b, k):
        arr.setflags(write=False)
    E, m = so.find_essential_mat(a, b, k)
    assert np.array_equal(a, p1) and np.array_equal(b, p2) and np.array_equal(k, K)
    mask = m.copy()
    so.recover_pose(E, a, b, k, mask=mask)
    assert np.array_equal(mask, m)


def test_determinism(problem) -> None:
    p1, p2, K, *_ = problem
    E1, m1 = so.find_essential_mat(p1, p2, K, random_state=7)
    E2, m2 = so.find_essential_mat(p1, p2, K, random_state=7)
    assert np.array_equal(E1, E2) and np.array_equal(m1, m2)
    E3, _ = so.find_essential_mat(p1, p2, K, random_state=np.random.default_rng(7))
    assert E3.shape == (3, 3)


def test_degenerate_data_fail_form() -> None:
    """Every match at one point (cv2 fails an assertion): (None, zero mask)."""
    p = np.ones((20, 2))
    E, mask = so.find_essential_mat(p, p + 1.0, np.eye(3))
    assert E is None and mask.shape == (20, 1) and mask.sum() == 0


# -------------------------------------------------------------- recoverPose
def test_recover_pose_forms_against_cv2(problem) -> None:
    """Every overload of recoverPose returns cv2's tuple, with cv2's values on the same E."""
    p1, p2, K, R, t, _ = problem
    E, mask = so.find_essential_mat(p1, p2, K)
    ours = so.recover_pose(E, p1, p2, K)
    theirs = cv2.recoverPose(E, p1, p2, K)
    assert ours[0] == theirs[0]
    for a, b in zip(ours[1:], theirs[1:], strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
        assert np.allclose(a, b, atol=1e-9)
    # The mask restricts the points that are checked.
    r_m = so.recoverPose(E, p1, p2, K, mask=mask)
    c_m = cv2.recoverPose(E, p1, p2, K, mask=mask.copy())
    assert r_m[0] == c_m[0] and np.array_equal(r_m[3], c_m[3])
    assert set(np.unique(ours[3])) == {0, 255} and set(np.unique(r_m[3])) == {0, 1}
    # focal / pp.
    r_f = so.recover_pose(E, p1, p2, focal=800.0, pp=(640.0, 480.0))
    assert r_f[0] == ours[0] and np.allclose(r_f[1], ours[1])
    # distanceThresh: five outputs, the triangulated points (4, N).
    r_d = so.recover_pose(E, p1, p2, K, 50.0)
    c_d = cv2.recoverPose(E, p1, p2, K, distanceThresh=50.0)
    assert len(r_d) == len(c_d) == 5 and r_d[4].shape == c_d[4].shape == (4, len(p1))
    assert r_d[0] == c_d[0]
    # Two cameras: (retval, E, R, t, mask), E estimated on normalized points.
    r_two = so.recover_pose(p1, p2, K, None, K, None, threshold=1.0 / 800.0)
    assert len(r_two) == 5 and r_two[1].shape == (3, 3) and r_two[4].shape == (len(p1), 1)
    assert _rot_err(r_two[2], R) < 0.5


def test_recover_pose_numpy_fallback_equals_cv2(problem) -> None:
    """The own cheirality check (used without cv2) picks cv2's pose and count."""
    p1, p2, K, *_ = problem
    E, mask = so.find_essential_mat(p1, p2, K)
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    m = mask.ravel() != 0
    good, R, t, ok, Q = _recover_numpy(E, x1, x2, m, 50.0)
    c = cv2.recoverPose(E, x1, x2, np.eye(3), distanceThresh=50.0, mask=mask.copy())
    assert good == c[0]
    assert np.allclose(R, c[1], atol=1e-9) and np.allclose(t, c[2], atol=1e-9)
    assert np.array_equal(ok, c[3].ravel() != 0)
    # The whole adapter without cv2's recoverPose: cv2's tuple, values and mask.
    import scgp_robust._opencv_calibrated as oc

    saved = oc._cv2_or_none
    oc._cv2_or_none = lambda: None
    try:
        ours = so.recover_pose(E, p1, p2, K)
    finally:
        oc._cv2_or_none = saved
    theirs = cv2.recoverPose(E, p1, p2, K)
    assert ours[0] == theirs[0] and np.array_equal(ours[3], theirs[3])
    assert np.allclose(ours[1], theirs[1], atol=1e-9) and np.allclose(ours[2], theirs[2], atol=1e-9)


def test_decompose_matches_cv2() -> None:
    rng = np.random.default_rng(11)
    for _ in range(5):
        E = essential_from_rt(_rotation(rng, 1.0), rng.normal(size=3)).reshape(3, 3)
        R1, R2, t = decompose_essential(E)
        c1, c2, ct = cv2.decomposeEssentialMat(E)
        assert min(np.abs(R1 - c1).max(), np.abs(R1 - c2).max()) < 1e-9
        assert min(np.abs(R2 - c1).max(), np.abs(R2 - c2).max()) < 1e-9
        assert min(np.abs(t - ct).max(), np.abs(t + ct).max()) < 1e-9


def test_recover_pose_bad_input(problem) -> None:
    p1, p2, K, *_ = problem
    E = np.eye(3)
    with pytest.raises(ValueError, match="E must"):
        so.recover_pose(np.ones((3, 4)), p1, p2, K)
    with pytest.raises(ValueError, match="mask"):
        so.recover_pose(E, p1, p2, K, mask=np.ones(3))
    with pytest.raises(ValueError, match="cameraMatrix"):
        so.recover_pose(E, p1, p2, cameraMatrix=np.eye(2))
    with pytest.raises(ValueError, match="distanceThresh"):
        so.recover_pose(E, p1, p2, K, -1.0)


# ------------------------------------------------- test_usac.cpp, ported


def _generate_essential(rng, n: int, ratio: float, noise: float, two_calib: bool):
    """Upstream's generatePoints for TestSolver::Essen (points1, points2, K1, K2, inl_size)."""
    R = euler_rotation(*rng.uniform(-math.pi / 6, math.pi / 6, 3))
    t = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(1.0, 2.0)])

    def calib() -> np.ndarray:
        return np.array([[rng.uniform(100, 1000), 0, 100.0],
                         [0, rng.uniform(100, 1000), rng.uniform(-100, 100)], [0, 0, 1]])

    K1 = calib()
    K2 = calib() if two_calib else K1
    inl = int(ratio * n)
    X = rng.uniform(0, 1, (inl, 3))
    z = (X @ R.T + t)[:, 2]
    if z.min() < 0:
        t[2] -= z.min() + 1.0
    x1, x2 = X @ K1.T, (X @ R.T + t) @ K2.T
    pts1, pts2 = x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:]
    pts1 = np.vstack([pts1, rng.uniform(0, 1000, (n - inl, 2))])
    pts2 = np.vstack([pts2, rng.uniform(0, 1000, (n - inl, 2))])
    pts1 = pts1 + rng.normal(0, noise, pts1.shape)
    pts2 = pts2 + rng.normal(0, noise, pts2.shape)
    return pts1, pts2, K1, K2, inl


def _symmetric_violations(thr: float, x1, x2, E, mask) -> int:
    """Mask inliers whose symmetric epipolar distance (upstream's getError) is >= thr * 1.001."""
    h1, h2 = np.c_[x1, np.ones(len(x1))], np.c_[x2, np.ones(len(x2))]
    l2, l1 = h1 @ E.T, h2 @ E
    e = np.einsum("ij,ij->i", h2, l2)
    err = np.sqrt(e**2 / (l1[:, 0] ** 2 + l1[:, 1] ** 2) + e**2 / (l2[:, 0] ** 2 + l2[:, 1] ** 2))
    return int(np.count_nonzero(err[np.asarray(mask).ravel() != 0] >= thr * 1.001))


def _check_inliers_mask(inl_size: int, thr: float, x1, x2, E, mask) -> list[str]:
    """Upstream's checkInliersMask for TestSolver::Essen, with the mask's own distance.

    Upstream checks each mask inlier's symmetric epipolar distance against
    the threshold, but cv2's masks (RANSAC's and USAC's alike, checked on
    cv2 5.1) hold the points whose Sampson distance is within it, and the
    symmetric distance is at least twice the Sampson distance (up to the
    two lines' normals): near the epipole true inliers exceed it. On these
    numpy-generated scenes cv2's own masks fail upstream's form (17, 10, 23
    ... points per ratio), so the check here is the Sampson distance within
    ``thr * 1.001``, and `_symmetric_violations` is compared with cv2's.
    """
    assert E is not None and mask is not None
    err = np.abs(sampson_distances(E, x1, x2))
    m = np.asarray(mask).ravel() != 0
    problems = []
    if np.count_nonzero(err[m] >= thr * 1.001):
        problems.append(f"{int(np.count_nonzero(err[m] >= thr * 1.001))} inliers beyond {thr}")
    if not m.sum() > 0.8 * inl_size:
        problems.append(f"{int(m.sum())} of {inl_size} inliers found")
    return problems


def test_usac_essential_accuracy() -> None:
    """usac_Essential.accuracy: 1500 points, ratios 0.35-0.85, 0.01 px noise, thr 1, conf 0.99."""
    rng = np.random.default_rng(2020)
    failed = {}
    ratio = 0.35
    while ratio < 0.91:
        pts1, pts2, K1, _, inl = _generate_essential(rng, 1500, ratio, 0.01, False)
        E, mask = so.find_essential_mat(pts1, pts2, K1, cv2.USAC_DEFAULT, 0.99, 1.0)
        x1 = np.linalg.solve(K1, np.c_[pts1, np.ones(len(pts1))].T).T[:, :2]
        x2 = np.linalg.solve(K1, np.c_[pts2, np.ones(len(pts2))].T).T[:, :2]
        thr = 1.0 / ((K1[0, 0] + K1[1, 1]) / 2)
        problems = _check_inliers_mask(inl, thr, x1, x2, E, mask)
        Ec, mc = cv2.findEssentialMat(pts1, pts2, K1, cv2.USAC_DEFAULT, 0.99, 1.0)
        assert not _check_inliers_mask(inl, thr, x1, x2, Ec, mc)  # cv2 passes the same check
        if _symmetric_violations(thr, x1, x2, E, mask) > _symmetric_violations(
            thr, x1, x2, Ec, mc
        ):
            problems.append("more symmetric-distance violations than cv2")
        if problems:
            failed[round(ratio, 2)] = problems
        ratio += 0.1
    assert not failed


def test_usac_params_essential() -> None:
    """usac_testUsacParams.accuracy, the essential part: two cameras, default UsacParams."""
    rng = np.random.default_rng(2021)
    params = cv2.UsacParams()
    ratio = (1 - math.exp(math.log(1 - params.confidence) / params.maxIterations)) ** (1 / 5)
    pts1, pts2, K1, K2, inl = _generate_essential(rng, 1500, ratio, 0.01, True)
    d = np.zeros(4)
    E, mask = so.findEssentialMat(pts1, pts2, K1, K2, d, d, params)
    x1 = np.linalg.solve(K1, np.c_[pts1, np.ones(len(pts1))].T).T[:, :2]
    x2 = np.linalg.solve(K2, np.c_[pts2, np.ones(len(pts2))].T).T[:, :2]
    thr = params.threshold / ((K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1]) / 4)
    assert not _check_inliers_mask(inl, thr, x1, x2, E, mask)
