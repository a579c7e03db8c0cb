"""F's last step: Levenberg-Marquardt on robust Sampson distances over the rank-2 manifold.

`models.fundamental.refine_fundamental` (and its compiled port, which the
adapters run) replaces a reweighted 8-point polish that often could not
lower the robust cost at all. These tests check what it promises: a lower
Tukey cost and a model nearer the truth, rank 2 and unit norm, no
dependence on the order of the points, clear refusals, and on a real pair
(kusvod2's `graff`, read from ``../shared/data/real-pairs``) the answer
that a single high-leverage match used to pull away.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _scenes import stereo_fundamental, stereo_projections

from scgp_robust import opencv as so
from scgp_robust.models import _sampson_lm as slm
from scgp_robust.models.fundamental import refine_fundamental

_REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-pairs"


def _normalized_scene(seed: int, n: int = 150, noise: float = 0.5, wrong: int = 0):
    """Matches of the stereo scene in a common Hartley frame.

    ``(x1, x2, clean1, clean2, F_true, scale)``: noisy matches (the first
    ``wrong`` of them replaced by uniform ones), the noise-free points in
    the same frame, the true F there and the frame's scale (units per px).
    """
    rng = np.random.default_rng(seed)
    clean1, clean2 = stereo_projections(rng, n)
    src = clean1 + rng.normal(0, noise, clean1.shape)
    dst = clean2 + rng.normal(0, noise, clean2.shape)
    dst[:wrong] = rng.uniform(0, 640, (wrong, 2))
    s = 1.0 / np.std(np.r_[src, dst])
    m1, m2 = src.mean(axis=0), dst.mean(axis=0)
    T1 = np.array([[s, 0, -s * m1[0]], [0, s, -s * m1[1]], [0, 0, 1]])
    T2 = np.array([[s, 0, -s * m2[0]], [0, s, -s * m2[1]], [0, 0, 1]])
    F = np.linalg.inv(T2).T @ stereo_fundamental() @ np.linalg.inv(T1)
    return (
        (src - m1) * s, (dst - m2) * s, (clean1 - m1) * s, (clean2 - m2) * s,
        F / np.linalg.norm(F), s,
    )


def _sampson(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    h1, h2 = slm.homogeneous_rows(x1), slm.homogeneous_rows(x2)
    return slm.sampson_batch(np.asarray(F).reshape(1, 3, 3), h1, h2)[0]


def _eight_point(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """The linear 8-point fit projected to rank 2 (the loop's refit)."""
    A = np.c_[x2[:, :1] * np.c_[x1, np.ones(len(x1))], x2[:, 1:] * np.c_[x1, np.ones(len(x1))],
              np.c_[x1, np.ones(len(x1))]]
    F = np.linalg.svd(A)[2][-1].reshape(3, 3)
    u, s, vh = np.linalg.svd(F)
    F = (u * [s[0], s[1], 0.0]) @ vh
    return F / np.linalg.norm(F)


@pytest.mark.parametrize("seed", range(4))
def test_refine_fundamental_lowers_the_cost_and_stays_rank_two(seed: int) -> None:
    x1, x2, clean1, clean2, F_true, s = _normalized_scene(seed, wrong=15)
    c = 3.0 * s  # 3 px
    # From a perturbed truth (2-5 px off) back near it (0.12-0.32 px measured).
    start = F_true + np.random.default_rng(seed).normal(0, 1e-2, (3, 3))
    F = refine_fundamental(start, x1, x2, c)
    assert F is not None and F.shape == (9,)
    assert np.linalg.norm(F) == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.svd(F.reshape(3, 3), compute_uv=False)[2] < 1e-12
    assert slm.tukey_cost(_sampson(F, x1, x2), c) < slm.tukey_cost(_sampson(start, x1, x2), c)
    assert np.sqrt(np.mean(_sampson(start, clean1, clean2) ** 2)) / s > 2.0
    assert np.sqrt(np.mean(_sampson(F, clean1, clean2) ** 2)) / s < 0.4


def test_refine_fundamental_is_more_accurate_than_the_eight_point_fit() -> None:
    """The robust Sampson optimum beats the linear fit of the same inliers, on average.

    Not on every draw (the 8-point fit of 150 exact inliers is a strong
    estimate): over 20 scenes the noise-free points' RMS distance falls by
    about a tenth (0.120 -> 0.109 px measured on 30), and on most scenes.
    """
    before, after = [], []
    for seed in range(20):
        x1, x2, clean1, clean2, _, s = _normalized_scene(seed)
        start = _eight_point(x1, x2)
        F = refine_fundamental(start, x1, x2, 3.0 * s)
        before.append(np.sqrt(np.mean(_sampson(start, clean1, clean2) ** 2)))
        after.append(np.sqrt(np.mean(_sampson(F, clean1, clean2) ** 2)))
    before, after = np.array(before), np.array(after)
    assert after.mean() < 0.95 * before.mean()
    assert np.count_nonzero(after < before) >= 12


def test_sampson_gradient_and_jacobian_match_finite_differences() -> None:
    """The polish's chain-rule Jacobian: analytic distance gradients times matrix differences."""
    from scgp_robust.models.fundamental import _Rank2Manifold

    x1, x2, _, _, F, _ = _normalized_scene(0, wrong=10)
    h1, h2 = slm.homogeneous_rows(x1), slm.homogeneous_rows(x2)
    M = F + 0.01
    G = slm.sampson_gradient(M, h1, h2)
    central = np.empty_like(G)
    for k in range(9):
        d = np.zeros(9)
        d[k] = 1e-6
        up = slm.sampson_batch((M.reshape(9) + d).reshape(1, 3, 3), h1, h2)[0]
        down = slm.sampson_batch((M.reshape(9) - d).reshape(1, 3, 3), h1, h2)[0]
        central[:, k] = (up - down) / 2e-6
    np.testing.assert_allclose(G, central, rtol=0, atol=1e-8 * np.abs(central).max())
    U, sv, Vt = np.linalg.svd(M)
    U[:, 2] *= np.sign(np.linalg.det(U))
    Vt[2] *= np.sign(np.linalg.det(Vt))
    manifold, state = _Rank2Manifold(), (U, sv[1] / sv[0], Vt)
    res = slm.sampson_batch(manifold.matrix(state)[None], h1, h2)[0]
    J, _ = slm.jacobian(manifold, state, h1, h2)
    steps = np.array([manifold.perturbed(state, None, j, 1e-7) for j in range(7)])
    forward = ((slm.sampson_batch(steps, h1, h2) - res) / 1e-7).T
    np.testing.assert_allclose(J, forward, rtol=0, atol=1e-5 * np.abs(forward).max())


def test_refine_fundamental_is_invariant_to_point_order() -> None:
    x1, x2, _, _, _, s = _normalized_scene(7, wrong=20)
    start = _eight_point(x1[20:], x2[20:])
    F = refine_fundamental(start, x1, x2, 3.0 * s)
    perm = np.random.default_rng(1).permutation(len(x1))
    Fp = refine_fundamental(start, x1[perm], x2[perm], 3.0 * s)
    np.testing.assert_allclose(Fp, F, rtol=0, atol=1e-9)


def test_refine_fundamental_refuses_what_is_not_a_fundamental_matrix() -> None:
    x1, x2, _, _, F_true, s = _normalized_scene(2)
    bad = F_true.copy()
    bad[0, 0] = np.nan
    assert refine_fundamental(bad, x1, x2, s) is None
    assert refine_fundamental(np.zeros((3, 3)), x1, x2, s) is None
    rank1 = np.outer([1.0, 2.0, 3.0], [0.5, -1.0, 2.0])
    assert refine_fundamental(rank1, x1, x2, s) is None
    # Too few points to polish: the start comes back, at unit norm.
    F = refine_fundamental(3.0 * F_true, x1[:5], x2[:5], s)
    np.testing.assert_allclose(F, F_true.reshape(9), atol=1e-12)
    x1_before = x1.copy()
    refine_fundamental(F_true, x1, x2, s)
    np.testing.assert_array_equal(x1, x1_before)


def _pair(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = np.loadtxt(_REAL / "kusvod2" / f"{name}_pts.txt")
    putative, annotated = rows[rows[:, 6] == 0], rows[rows[:, 6] == 1]
    return putative[:, 0:2], putative[:, 3:5], annotated


def _annotation_error(F: np.ndarray, annotated: np.ndarray) -> float:
    """RMS symmetric epipolar distance of the annotated correspondences (the data's README)."""
    h1 = np.c_[annotated[:, 0:2], np.ones(len(annotated))]
    h2 = np.c_[annotated[:, 3:5], np.ones(len(annotated))]
    l2, l1 = h1 @ F.T, h2 @ F
    e = np.abs(np.einsum("ij,ij->i", h2, l2))
    d = 0.5 * (e / np.hypot(l2[:, 0], l2[:, 1]) + e / np.hypot(l1[:, 0], l1[:, 1]))
    return float(np.sqrt(np.mean(d * d)))


@pytest.mark.skipif(not (_REAL / "kusvod2").is_dir(), reason="real pairs not available")
def test_graff_is_not_pulled_by_one_match() -> None:
    """kusvod2's `graff` at 3 px: one wrong match (leverage 0.97) used to hold F.

    With it the reweighted 8-point polish kept an F 1.0-1.7 px from the
    annotations on two seeds of five (0.76 px without it); the manifold
    polish and its leverage test give 0.6-0.7 px on every seed.
    """
    src, dst, annotated = _pair("graff")
    for seed in range(5):
        perm = np.random.default_rng(seed).permutation(len(src))
        F, mask = so.find_fundamental_mat(src[perm], dst[perm], 8, 3.0, 0.99, 2000,
                                          random_state=seed)
        assert _annotation_error(F, annotated) < 0.8
