"""The engine's correspondence loop: one loop behind SCGPEstimator and the OpenCV adapters.

`SCGPEstimator` for the paired 2-D models and `scgp_robust.opencv` both run
`engine_fast.fit_correspondences`; these tests check that they give the
same answer bit for bit (so an improvement of the loop reaches both), and
the estimator's extra outputs (indicator, ambiguity) that only the loop
can supply. The adapters' array functions need no cv2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _scenes import stereo_projections

from scgp_robust import SCGPEstimator, engine_fast
from scgp_robust import opencv as so
from scgp_robust.engine import fit_model
from scgp_robust.models.affine import Affine2D
from scgp_robust.models.homography import Homography

_RANSAC = 8  # cv2.RANSAC / cv2.FM_RANSAC
_REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-pairs"

H_TRUE = np.array([[1.05, 0.08, 20.0], [-0.05, 0.97, -10.0], [2e-4, -1e-4, 1.0]])
A_TRUE = np.array([[0.9, -0.2, 15.0], [0.25, 1.1, -8.0]])
S_TRUE = np.array([[0.95, -0.3, 12.0], [0.3, 0.95, 4.0]])


def _matches(seed: int, kind: str, n: int = 150, outliers: float = 0.4, noise: float = 0.5):
    """Noisy matches of a known model with uniform outliers; F from a random 3-D scene."""
    rng = np.random.default_rng(seed)
    if kind == "fundamental":
        src, dst = stereo_projections(rng, n)
    else:
        src = rng.uniform(0, 640, (n, 2))
        if kind == "homography":
            q = np.c_[src, np.ones(n)] @ H_TRUE.T
            dst = q[:, :2] / q[:, 2:]
        else:
            M = A_TRUE if kind == "affine" else S_TRUE
            dst = src @ M[:, :2].T + M[:, 2]
    dst = dst + rng.normal(0, noise, dst.shape)
    out = rng.choice(n, int(outliers * n), replace=False)
    dst[out] = rng.uniform(0, 640, (out.size, 2))
    return src, dst


def _adapter(kind: str, src, dst, t: float, seed: int):
    if kind == "homography":
        return so.find_homography(src, dst, _RANSAC, t, random_state=seed)
    if kind == "fundamental":
        return so.find_fundamental_mat(src, dst, _RANSAC, t, random_state=seed)
    if kind == "affine":
        return so.estimate_affine_2d(src, dst, ransacReprojThreshold=t, random_state=seed)
    return so.estimate_affine_partial_2d(src, dst, ransacReprojThreshold=t, random_state=seed)


def _assert_same_answer(est: SCGPEstimator, kind: str, M: np.ndarray, mask: np.ndarray, X, Y):
    """The estimator's model and mask are the adapter's (F: the same matrix, unit norm)."""
    if kind == "fundamental":
        F = M.reshape(9) / np.linalg.norm(M)
        F = F if F[np.argmax(np.abs(F))] > 0 else -F
        np.testing.assert_allclose(est.model_, F, rtol=0, atol=1e-15)
    else:
        assert est.model_.tobytes() == M.reshape(-1).tobytes()
    np.testing.assert_array_equal(est.inlier_mask_, mask.ravel() == 1)
    # The mask is the fitted model's residual within the threshold, so predict agrees.
    np.testing.assert_array_equal(est.predict(X, Y) == 1, est.inlier_mask_)


@pytest.mark.parametrize("kind", ["homography", "fundamental", "affine", "partial_affine"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_estimator_gives_the_adapters_answer(kind: str, seed: int) -> None:
    src, dst = _matches(seed, kind)
    t = 1.0 if kind == "fundamental" else 2.0
    M, mask = _adapter(kind, src, dst, t, seed)
    assert M is not None
    est = SCGPEstimator(kind, residual_threshold=t, random_state=seed).fit(src, dst)
    _assert_same_answer(est, kind, M, mask, src, dst)
    # and the stacked form of fit(X) is the same fit
    stacked = SCGPEstimator(kind, residual_threshold=t, random_state=seed).fit(np.c_[src, dst])
    assert stacked.model_.tobytes() == est.model_.tobytes()


def test_similarity_is_partial_affine_and_float32_inputs_agree() -> None:
    src, dst = _matches(4, "partial_affine")
    a = SCGPEstimator("similarity", residual_threshold=2.0, random_state=4).fit(src, dst)
    b = SCGPEstimator("partial_affine", residual_threshold=2.0, random_state=4).fit(src, dst)
    assert a.model_.tobytes() == b.model_.tobytes()
    src32, dst32 = src.astype(np.float32), dst.astype(np.float32)
    M, mask = so.find_homography(src32, dst32, _RANSAC, 2.0, random_state=1)
    est = SCGPEstimator("homography", residual_threshold=2.0, random_state=1).fit(src32, dst32)
    _assert_same_answer(est, "homography", M, mask, src32, dst32)


def test_estimator_and_adapter_share_the_loop() -> None:
    """Both are `fit_correspondences`: the same model, mask and sample count, with scores
    and a capped budget too (no monkeypatching, no timing)."""
    src, dst = _matches(5, "homography", n=400, outliers=0.7)
    scores = np.random.default_rng(5).uniform(size=len(src))
    fit = engine_fast.fit_correspondences(
        "homography", src, dst, threshold=2.0, max_iters=300, confidence=0.995,
        scores=scores, random_state=3,
    )
    est = SCGPEstimator("homography", residual_threshold=2.0, n_hypotheses=300,
                        random_state=3).fit(src, dst, sample_scores=scores)
    M, mask = so.find_homography(src, dst, _RANSAC, 2.0, maxIters=300, scores=scores,
                                 random_state=3)
    assert fit.params.tobytes() == M.tobytes() == est.model_.reshape(3, 3).tobytes()
    np.testing.assert_array_equal(fit.inlier_mask, mask.ravel() == 1)
    np.testing.assert_array_equal(est.inlier_mask_, fit.inlier_mask)
    assert est.n_hypotheses_ == fit.n_samples <= 300
    np.testing.assert_array_equal(est.inlier_scores_, fit.indicator)
    assert est.ambiguity_ == fit.ambiguity


@pytest.mark.skipif(not _REAL.is_dir(), reason="real pairs not available")
def test_estimator_gives_the_adapters_answer_on_real_pairs() -> None:
    for folder, kind, t, names in (
        ("homogr", "homography", 3.0, ("ExtremeZoom", "LePoint3", "adam")),
        ("kusvod2", "fundamental", 1.5, ("box", "graff", "plant")),
    ):
        for name in names:
            path = _REAL / folder / f"{name}_pts.txt"
            if not path.exists():
                continue
            rows = np.loadtxt(path)
            rows = rows[rows[:, 6] == 0]
            src, dst = np.ascontiguousarray(rows[:, 0:2]), np.ascontiguousarray(rows[:, 3:5])
            for seed in (0, 1):
                M, mask = _adapter(kind, src, dst, t, seed)
                est = SCGPEstimator(kind, residual_threshold=t, random_state=seed)
                est.fit(src, dst)
                _assert_same_answer(est, kind, M, mask, src, dst)


def test_homography_residual_is_the_forward_error() -> None:
    src, dst = _matches(6, "homography")
    est = SCGPEstimator("homography", residual_threshold=2.0, random_state=0).fit(src, dst)
    assert est.geometric_model_.residual == "reprojection"
    H = est.model_.reshape(3, 3)
    q = np.c_[src, np.ones(len(src))] @ H.T
    forward = np.linalg.norm(dst - q[:, :2] / q[:, 2:], axis=1)
    np.testing.assert_allclose(est.residuals(src, dst), forward, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(est.decision_function(src, dst), 2.0 - forward, atol=1e-9)
    np.testing.assert_allclose(est.score_samples(src, dst), -forward, atol=1e-9)


def test_model_objects_of_the_loops_configuration_run_it() -> None:
    src, dst = _matches(7, "homography")
    by_name = SCGPEstimator("homography", residual_threshold=2.0, random_state=0).fit(src, dst)
    obj = SCGPEstimator(Homography(residual="reprojection"), residual_threshold=2.0,
                        random_state=0).fit(src, dst)
    assert obj.model_.tobytes() == by_name.model_.tobytes()
    # Another configuration is the user's explicit choice: the generic loop fits it.
    for model, (a, b) in ((Homography(), (src, dst)),
                          (Affine2D(degeneracy_tol=0.05), _matches(7, "affine"))):
        est = SCGPEstimator(model, residual_threshold=2.0, n_hypotheses=100,
                            random_state=0).fit(a, b)
        ref = fit_model(model, np.c_[a, b], residual_threshold=2.0, n_hypotheses=100,
                        random_state=0)
        assert est.geometric_model_ is model
        assert est.model_.tobytes() == ref.params.tobytes()
        np.testing.assert_array_equal(est.inlier_mask_, ref.inlier_mask)


@pytest.mark.parametrize("n", [300, 3000])
def test_indicator_and_ambiguity(n: int) -> None:
    """The last pass's column indicator, over every point (beyond the 2048 of the spectral
    subsample too), largest value 1, higher on the inliers; ambiguity in [0, 1]."""
    src, dst = _matches(8, "homography", n=n, outliers=0.5)
    q = np.c_[src, np.ones(n)] @ H_TRUE.T
    truth = np.linalg.norm(dst - q[:, :2] / q[:, 2:], axis=1) < 3.0
    est = SCGPEstimator("homography", residual_threshold=2.0, random_state=0).fit(src, dst)
    s = est.inlier_scores_
    assert s.shape == (n,) and np.all(np.isfinite(s)) and s.max() == 1.0
    # SCGP's indicator: high on the inliers the strongest hypotheses agree on,
    # near zero (the chance level removed) on the outliers.
    assert np.all(truth[np.argsort(-s)[: n // 10]])
    assert np.abs(np.median(s[~truth])) < 0.05 < s[truth].mean()
    assert 0.0 <= est.ambiguity_ < 0.9  # one structure (two would be near 1)


def test_ambiguity_is_the_singular_value_ratio() -> None:
    rng = np.random.default_rng(0)
    for M, S, blocks in ((96, 300, False), (40, 1000, True), (5, 30, True), (96, 50, False)):
        A = rng.random((M, S)) ** 3 - 0.05
        if blocks:  # two competing structures: a large ratio
            A[: M // 2, : S // 2] += 1.0
            A[M // 2 :, S // 2 :] += 0.9
        A = A.astype(np.float32)
        x, _, _, G = engine_fast._gram_pair(A)
        s = np.linalg.svd(A.astype(np.float64), compute_uv=False)
        assert abs(engine_fast._ambiguity(G, x) - s[1] / s[0]) < 2e-3
    assert engine_fast._ambiguity(None, np.ones(3)) == 0.0


def test_no_model_is_a_value_error_naming_the_model() -> None:
    with pytest.raises(ValueError, match="homography model"):
        SCGPEstimator("homography", residual_threshold=1.0).fit(np.ones((30, 2)), np.ones((30, 2)))
    with pytest.raises(ValueError, match="degenerate"):
        SCGPEstimator("affine", residual_threshold=1.0).fit(np.ones((30, 2)), np.ones((30, 2)))


def test_estimated_threshold_runs_the_loop() -> None:
    src, dst = _matches(9, "affine", outliers=0.3)
    est = SCGPEstimator("affine", random_state=0).fit(src, dst)
    assert 0 < est.residual_threshold_ < 5.0
    assert est.n_hypotheses_ < 2000  # the confidence bound stopped the loop


@pytest.mark.parametrize("radial", [True, False])
def test_noise_scale_recovers_the_inlier_scale_past_the_threshold(radial: bool) -> None:
    # Inliers with sigma = 1.2 px, outliers spread uniformly, threshold 1 px:
    # the inliers' quantiles under the threshold cannot see sigma, the
    # mixture fit can.
    rng = np.random.default_rng(0)
    sigma, t = 1.2, 1.0
    dims = 2 if radial else 1
    inl = (rng.normal(0, sigma, (400, dims)) ** 2).sum(axis=1)
    window = engine_fast._NOISE_WINDOW * t
    if radial:
        out = rng.uniform(0, window**2, 300)
    else:
        out = rng.uniform(0, window, 300) ** 2
    r2 = rng.permutation(np.r_[inl, out, rng.uniform(window**2, 100.0, 50)])
    est = engine_fast._noise_scale(r2, t * t, radial)
    assert est == pytest.approx(sigma, rel=0.1)
    assert engine_fast._noise_scale(r2[:5], t * t, radial) is None


def test_tight_threshold_on_noisy_matches_finds_the_whole_plane() -> None:
    # 1.5 px noise and a 1 px threshold: the consensus at the threshold alone
    # can prefer a map fitting a lucky compact core. The widened final
    # search must give about the model a 3 px threshold gives.
    rng = np.random.default_rng(3)
    H = np.array([[0.9, 0.1, 30.0], [-0.08, 1.05, -12.0], [2e-4, 1e-4, 1.0]])
    src = rng.uniform(0, 640, (150, 2))
    q = np.c_[src, np.ones(150)] @ H.T
    clean = q[:, :2] / q[:, 2:]
    dst = clean + rng.normal(0, 1.5, clean.shape)
    dst[100:] = rng.uniform(0, 640, (50, 2))
    grid = np.stack(np.meshgrid(np.linspace(0, 640, 5), np.linspace(0, 640, 5)), -1).reshape(-1, 2)

    def corner_error(M: np.ndarray) -> float:
        a = np.c_[grid, np.ones(len(grid))] @ M.T
        b = np.c_[grid, np.ones(len(grid))] @ H.T
        return float(np.sqrt(np.mean(np.sum((a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]) ** 2, 1))))

    def fit(threshold: float, seed: int) -> engine_fast.CorrespondenceFit:
        return engine_fast.fit_correspondences(
            "homography", src, dst, threshold=threshold, max_iters=2000,
            confidence=0.995, random_state=seed,
        )

    for seed in range(5):
        tight, loose = fit(1.0, seed), fit(3.0, seed)
        assert corner_error(tight.params) < max(1.5 * corner_error(loose.params), 1.0)
        # The mask stays at the caller's threshold.
        q = np.c_[src, np.ones(150)] @ tight.params.T
        r = np.linalg.norm(q[:, :2] / q[:, 2:] - dst, axis=1)
        np.testing.assert_array_equal(tight.inlier_mask, r <= 1.0 + 1e-9)
