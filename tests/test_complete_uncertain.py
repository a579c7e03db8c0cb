"""The homography loop's retry of matches where the winner only extrapolates.

`engine_fast._complete_uncertain` (and its compiled port): inliers bunched
in a band pin a homography down there and leave it loose elsewhere, so a
true match far from them can lie several thresholds off the winner while
the winner's own prediction there is that uncertain.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _real_pairs import REAL_PAIRS, load_pair, transfer_rms

from scgp_robust import engine_fast as ef
from scgp_robust import opencv as so

_H = np.array([[1.1, 0.1, 0.05], [-0.05, 0.95, 0.02], [0.3, -0.2, 1.0]])
_LM = ef._LEAN_MODELS["homography"]
_T2 = 0.01**2  # threshold 0.01 in the working frame's units; noise 0.003


def _map(H: np.ndarray, x: np.ndarray) -> np.ndarray:
    q = np.c_[x, np.ones(len(x))] @ H.T
    return q[:, :2] / q[:, 2:]


def _band_scene(seed: int, far_offset: float = 0.0, spread: bool = False):
    """13 matches in a band (12) and one beside it, one far true match (index 13), 30 outliers.

    ``far_offset`` moves the far match's destination off the map;
    ``spread`` draws the 13 matches over the whole square instead.
    """
    rng = np.random.default_rng(seed)
    if spread:
        near = rng.uniform(-0.9, 0.9, (13, 2))
    else:
        band = np.c_[rng.uniform(-0.9, 0.9, 12), rng.uniform(0.5, 0.6, 12)]
        near = np.vstack([band, [[-0.7, -0.1]]])
    src = np.vstack([near, [[0.8, -0.9]], rng.uniform(-1, 1, (30, 2))])
    dst = _map(_H, src)
    dst[:14] += rng.normal(0, 0.003, (14, 2))
    dst[13, 0] += far_offset
    dst[14:] = rng.uniform(-1.5, 1.5, (30, 2))
    pts = _LM.points(np.c_[src, dst])
    mask = np.zeros(len(src), dtype=bool)
    mask[:13] = True
    params, r2, _ = ef._refit_reselect(_LM, pts, _LM.fit(pts, mask), _T2)
    return pts, ef._Best(ef._consensus(r2, _T2), params, r2)


def test_prediction_rows_are_the_jacobian_of_the_mapped_point() -> None:
    rng = np.random.default_rng(3)
    pts = _LM.points(np.c_[rng.uniform(-1, 1, (5, 2)), rng.uniform(-1, 1, (5, 2))])
    h = _H.ravel().copy()
    J = ef._h_prediction_rows(h, pts, np.arange(5))
    step = 1e-7
    for k in range(9):
        e = np.zeros(9)
        e[k] = step
        x = pts.data[:, :2]
        fd = _map((h + e).reshape(3, 3), x) - _map((h - e).reshape(3, 3), x)
        np.testing.assert_allclose(J[:, :, k], fd / (2 * step), rtol=1e-6, atol=1e-8)
    # H's own direction moves no mapped point (the gauge the covariance leaves out).
    np.testing.assert_allclose(J @ h, 0.0, atol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_far_true_match_the_winner_extrapolates_to_is_recovered(seed: int) -> None:
    pts, best = _band_scene(seed)
    if best.r2[13] <= _T2:
        pytest.skip("the band's fit already reaches the far match on this draw")
    assert math.sqrt(best.r2[13]) > 1.5 * math.sqrt(_T2)  # several thresholds off, not at the edge
    out = ef._complete_uncertain(_LM, pts, best, _T2, np.random.default_rng(0))
    assert out.r2[13] <= _T2
    np.testing.assert_array_equal(out.r2[:14] <= _T2, True)
    assert out.score > best.score
    truth = _map(_H, np.array([[0.8, -0.9], [-0.9, -0.9], [0.9, 0.0]]))
    got = _map(out.params.reshape(3, 3), np.array([[0.8, -0.9], [-0.9, -0.9], [0.9, 0.0]]))
    assert np.abs(got - truth).max() < 0.02


@pytest.mark.parametrize("seed", range(4))
def test_far_match_off_the_map_is_not_adopted(seed: int) -> None:
    pts, best = _band_scene(seed, far_offset=0.5)
    out = ef._complete_uncertain(_LM, pts, best, _T2, np.random.default_rng(0))
    assert out.r2[13] > _T2
    np.testing.assert_array_equal(out.r2 <= _T2, best.r2 <= _T2)


def test_spread_inliers_pin_the_map_down_and_nothing_is_retried() -> None:
    # Spread inliers leave the prediction certain everywhere: a match 3
    # thresholds off is simply an outlier, and the winner comes back as is.
    pts, best = _band_scene(0, far_offset=0.03, spread=True)
    assert best.r2[13] > _T2
    assert ef._complete_uncertain(_LM, pts, best, _T2, np.random.default_rng(0)) is best


@pytest.mark.skipif(not REAL_PAIRS.is_dir(), reason="real pairs not available")
@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("seed", [2, 3])
def test_extreme_zoom_at_one_pixel_keeps_the_far_match(
    native: bool, seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # homogr's ExtremeZoom at 1 px: 13 matches in a band and one far away.
    # Without the retry both loops ended on the band's 13 (3.7 px from the
    # annotation) on these seeds; with the far match the map is 1.06 px off.
    if not native:
        monkeypatch.setenv("SCGP_ROBUST_NATIVE", "0")
    src, dst, gt_src, gt_dst = load_pair("homogr", "ExtremeZoom")
    perm = np.random.default_rng(seed).permutation(len(src))
    H, mask = so.find_homography(src[perm], dst[perm], 8, 1.0, random_state=seed)
    assert int(mask.sum()) == 14
    assert transfer_rms(H, gt_src, gt_dst) < 1.5
