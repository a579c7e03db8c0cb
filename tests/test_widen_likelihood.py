"""The maps' widened final search, and the likelihood that decides a conflict with the threshold.

`engine_fast._widen` grows the polished winner at 3.5 thresholds. A map
that wins there but holds a smaller consensus at the caller's threshold is
kept only when MLESAC's likelihood (`models._linalg.mixture_loglik`) says
it explains the data better.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _real_pairs import REAL_PAIRS, load_pair, transfer_rms

from scgp_robust import engine_fast as ef
from scgp_robust import opencv as so
from scgp_robust.models._linalg import mixture_loglik, mixture_noise


@pytest.mark.parametrize("radial", [True, False])
def test_mixture_loglik_is_the_fitted_mixtures_likelihood(radial: bool) -> None:
    rng = np.random.default_rng(0)
    sigma, w2 = 0.5, 100.0
    if radial:
        inl = np.sum(rng.normal(0, sigma, (300, 2)) ** 2, axis=1)
        out = rng.uniform(0, w2, 200)  # uniform in the squared norm: uniform in the disk
    else:
        inl = rng.normal(0, sigma, 300) ** 2
        out = rng.uniform(0, math.sqrt(w2), 200) ** 2
    beyond = np.array([2 * w2, 5 * w2, np.inf])
    r2 = np.concatenate([inl, out, beyond])
    s, share = mixture_noise(r2, w2, radial, 1.0, 200)
    assert s == pytest.approx(sigma, rel=0.1)
    assert share == pytest.approx(0.6, abs=0.05)
    var, p_out = s * s, (1 / w2 if radial else 1 / math.sqrt(w2))
    x = r2[r2 <= w2]
    if radial:
        p_in = np.exp(-x / (2 * var)) / (2 * var)
    else:
        p_in = np.exp(-x / (2 * var)) * math.sqrt(2 / (math.pi * var))
    want = np.log(share * p_in + (1 - share) * p_out).sum() + 3 * math.log((1 - share) * p_out)
    assert mixture_loglik(r2, w2, radial, 1.0, 200) == pytest.approx(want, rel=1e-12)


def test_mixture_loglik_without_a_fit_is_none() -> None:
    assert mixture_loglik(np.zeros(20), 0.0, True, 1.0, 10) is None
    assert mixture_loglik(np.full(20, 50.0), 1.0, True, 1.0, 10) is None  # nothing in the window


def test_tighter_map_of_the_same_matches_is_more_likely() -> None:
    rng = np.random.default_rng(1)
    n = 200
    lm = ef._LEAN_MODELS["homography"]
    pts = lm.points(np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, 2))])
    tight = np.concatenate([np.sum(rng.normal(0, 0.003, (120, 2)) ** 2, 1), np.full(80, 0.5)])
    loose = np.concatenate([np.sum(rng.normal(0, 0.01, (120, 2)) ** 2, 1), np.full(80, 0.5)])
    assert ef._map_loglik(tight, pts, 1e-4) > ef._map_loglik(loose, pts, 1e-4)


@pytest.mark.skipif(not REAL_PAIRS.is_dir(), reason="real pairs not available")
@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("threshold", [2.0, 3.0, 5.0])
def test_eiffel_keeps_the_facade_at_loose_thresholds(
    native: bool, threshold: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    # homogr's Eiffel: within 3.5 thresholds of the facade's homography lie
    # matches of the rest of the (non-planar) scene. The widened search
    # found a map between the two, with more matches within 7-17 px but
    # fewer within the threshold (55 against 67 at 2 px), 5.2 px from the
    # annotation; the facade's map is within 2 px of it.
    if not native:
        monkeypatch.setenv("SCGP_ROBUST_NATIVE", "0")
    src, dst, gt_src, gt_dst = load_pair("homogr", "Eiffel")
    H, _ = so.find_homography(src, dst, 8, threshold, random_state=0)
    assert transfer_rms(H, gt_src, gt_dst) < 2.0


@pytest.mark.skipif(not REAL_PAIRS.is_dir(), reason="real pairs not available")
def test_eiffel_is_decided_by_the_likelihood(monkeypatch: pytest.MonkeyPatch) -> None:
    # The same fit with the likelihood always preferring the widened map:
    # the between-structures map of before comes back.
    monkeypatch.setenv("SCGP_ROBUST_NATIVE", "0")
    real = ef._map_loglik
    seen: list[float] = []

    def favour_widened(r2: np.ndarray, pts, t2: float) -> float:
        seen.append(real(r2, pts, t2))
        return math.inf if len(seen) % 2 == 1 else -math.inf  # called (widened, winner)

    monkeypatch.setattr(ef, "_map_loglik", favour_widened)
    src, dst, gt_src, gt_dst = load_pair("homogr", "Eiffel")
    H, _ = so.find_homography(src, dst, 8, 3.0, random_state=0)
    assert seen  # the conflict arose
    assert transfer_rms(H, gt_src, gt_dst) > 4.0


def test_only_the_two_image_maps_take_the_likelihood(monkeypatch: pytest.MonkeyPatch) -> None:
    # The likelihood reads [src | dst] rows and 2-D residuals: PnP's and the
    # 3-D models' rows are other things, and their widened search goes without it.
    def refuse(*args, **kwargs):
        raise AssertionError("_map_loglik called")

    monkeypatch.setattr(ef, "_map_loglik", refuse)
    rng = np.random.default_rng(0)
    P = rng.uniform(-1, 1, (80, 3))
    A = np.c_[np.eye(3) + rng.normal(0, 0.2, (3, 3)), [0.3, -0.2, 0.1]]
    Q = P @ A[:, :3].T + A[:, 3] + rng.normal(0, 0.01, (80, 3))
    Q[:30] = rng.uniform(-2, 2, (30, 3))
    assert so.estimate_affine_3d(P, Q, ransacThreshold=0.03)[0] == 1
    X = rng.uniform(-1, 1, (80, 3)) + [0, 0, 5]
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    q = X @ K.T
    x = q[:, :2] / q[:, 2:] + rng.normal(0, 0.5, (80, 2))
    x[:30] = rng.uniform(0, 640, (30, 2))
    assert so.solve_pnp_ransac(X, x, K, None, reprojectionError=3.0)[0]


def test_large_sets_take_the_likelihood_over_every_kth_match() -> None:
    rng = np.random.default_rng(4)
    n = 5000  # above _LOGLIK_POINTS (2048): every third match
    lm = ef._LEAN_MODELS["homography"]
    pts = lm.points(np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, 2))])
    r2 = np.concatenate([np.sum(rng.normal(0, 0.003, (3000, 2)) ** 2, 1), rng.uniform(0, 1, 2000)])
    ext = pts.data[:, 2:4].max(axis=0) - pts.data[:, 2:4].min(axis=0)
    want = mixture_loglik(r2[::3], ext[0] * ext[1] / math.pi, True, 0.25e-4, ef._LOGLIK_EM_STEPS)
    assert ef._map_loglik(r2, pts, 1e-4) == want
