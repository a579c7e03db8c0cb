"""RANSAC's bound for the two-image maps counts the samples of inliers that give a model.

`engine_fast._inlier_validity` (and its compiled port): a sample of true
inliers can fail the minimal solver's tests (duplicated matches, inliers
bunched on a band), so the bound asks for more draws when it does.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _real_pairs import REAL_PAIRS, load_pair, transfer_rms

from scgp_robust import engine_fast as ef
from scgp_robust import opencv as so

_LM = ef._LEAN_MODELS["homography"]
_H = np.array([[1.05, 0.08, 0.1], [-0.05, 0.97, -0.1], [0.2, -0.1, 1.0]])


def _mapped(x: np.ndarray) -> np.ndarray:
    q = np.c_[x, np.ones(len(x))] @ _H.T
    return q[:, :2] / q[:, 2:]


def test_spread_inliers_nearly_all_give_a_model() -> None:
    src = np.random.default_rng(0).uniform(-1, 1, (40, 2))
    pts = _LM.points(np.c_[src, _mapped(src)])
    assert ef._inlier_validity(_LM, pts, np.zeros(40), 1e-4) >= 0.95


def test_duplicated_inliers_give_fewer_models() -> None:
    # 20 matches, each twice: a 4-sample holds four distinct matches with
    # probability 38/39 * 36/38 * 34/37 = 0.85; a sample with a twin is degenerate.
    src = np.random.default_rng(1).uniform(-1, 1, (20, 2))
    src = np.repeat(src, 2, axis=0)
    pts = _LM.points(np.c_[src, _mapped(src)])
    v = ef._inlier_validity(_LM, pts, np.zeros(40), 1e-4)
    assert 0.7 <= v < 1.0
    assert v == ef._inlier_validity(_LM, pts, np.zeros(40), 1e-4)  # its own fixed stream


def test_samples_needed_grows_as_the_validity_falls() -> None:
    log_miss = math.log1p(-0.995)
    full = ef._samples_needed(14, 51, 4, log_miss)
    half = ef._samples_needed(14, 51, 4, log_miss, 0.5)
    p = (14 / 51) ** 4
    assert full == pytest.approx(log_miss / math.log1p(-p))
    assert half == pytest.approx(log_miss / math.log1p(-0.5 * p))
    assert 2.0 <= half / full < 2.01


@pytest.mark.parametrize("native", [True, False])
def test_the_validity_draws_leave_the_loop_alone(
    native: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The check draws from a generator of its own: with it or without it
    # (where it does not move the bound) the loop's draws are the same.
    if not native:
        monkeypatch.setenv("SCGP_ROBUST_NATIVE", "0")
    rng = np.random.default_rng(2)
    src = rng.uniform(0, 640, (200, 2))
    dst = _mapped(src / 640) * 640 + rng.normal(0, 0.5, (200, 2))
    dst[:80] = rng.uniform(0, 640, (80, 2))
    H, mask = so.find_homography(src, dst, 8, 2.0, random_state=3)
    monkeypatch.setattr(ef, "_VALIDITY_SAMPLES", 0)  # no check at all
    monkeypatch.setattr(ef, "_NATIVE_CONSTANTS", {})  # the compiled loop's copy of the constants
    H0, mask0 = so.find_homography(src, dst, 8, 2.0, random_state=3)
    assert H.tobytes() == H0.tobytes()
    np.testing.assert_array_equal(mask, mask0)


@pytest.mark.skipif(not REAL_PAIRS.is_dir(), reason="real pairs not available")
def test_extreme_zoom_seed_one_at_one_pixel() -> None:
    # homogr's ExtremeZoom at 1 px: 14 inliers of 51 among many duplicated
    # matches; this seed met the plain bound after 4765 draws on a wrong
    # 10-match map (171 px from the annotation), with 85 % of the draws
    # failing the orientation test and a third of the inliers' samples too.
    src, dst, gt_src, gt_dst = load_pair("homogr", "ExtremeZoom")
    perm = np.random.default_rng(1).permutation(len(src))
    H, mask = so.find_homography(src[perm], dst[perm], 8, 1.0, random_state=1)
    assert int(mask.sum()) == 14
    assert transfer_rms(H, gt_src, gt_dst) < 1.5
