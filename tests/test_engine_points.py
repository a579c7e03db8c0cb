"""The point consensus loop (`scgp_robust.engine_points`) and what it changed in the Open3D adapter.

Known answers on synthetic clouds where the densest structure is not the
one of greatest consensus, the budget contract (``num_iterations`` and
``probability`` honoured, no cap), and small regressions on PCL's real
scans (``../shared/data/real-clouds``; skipped when absent).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from scgp_robust import engine_points, plane_fit
from scgp_robust import open3d as so3d
from scgp_robust.engine_points import PLANE, consensus_search, ransac_bound

_ROOT = Path(__file__).resolve().parents[1]
REAL = Path(os.environ.get("SCGP_REAL_CLOUDS", _ROOT / ".." / "shared" / "data" / "real-clouds"))


def angle_deg(a, b):
    a, b = np.asarray(a, float)[:3], np.asarray(b, float)[:3]
    c = abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(min(1.0, c))))


def slab_and_floor(seed=0, n=20_000):
    """A floor (35 % of the points, 4 x 4 m) and a dense slab through "people".

    The slab holds 25 % of the points in a 0.3 x 0.3 m patch of a tilted
    plane (the densest mutually consistent set by far), the rest is clutter
    in the room's volume. The floor holds more points: it is the answer.
    """
    rng = np.random.default_rng(seed)
    n_floor, n_slab = int(0.35 * n), int(0.25 * n)
    floor = np.c_[rng.uniform(-2, 2, (n_floor, 2)), rng.normal(0, 0.003, n_floor)]
    u = rng.uniform(-0.15, 0.15, (n_slab, 2))
    tilt = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.2]])
    slab = u @ tilt + [0.5, 0.3, 1.0] + rng.normal(0, 0.003, (n_slab, 3))
    clutter = rng.uniform([-2, -2, 0], [2, 2, 2], (n - n_floor - n_slab, 3))
    return np.vstack([floor, slab, clutter]), n_floor


@pytest.mark.parametrize("seed", range(4))
def test_the_plane_of_greatest_consensus_beats_a_dense_slab(seed):
    pts, n_floor = slab_and_floor(seed)
    model, inliers = so3d.segment_plane(pts, 0.01, seed=seed)
    assert angle_deg(model, [0, 0, 1]) < 0.5 and abs(model[3]) < 0.005
    assert len(inliers) >= 0.95 * n_floor


def test_segment_planes_takes_the_floor_first():
    pts, n_floor = slab_and_floor(1)
    planes = so3d.segment_planes(pts, 0.01, max_planes=2, seed=0)
    assert angle_deg(planes[0][0], [0, 0, 1]) < 0.5
    assert angle_deg(planes[1][0], [-0.5, -0.2, 1]) < 2.0


def test_ransac_bound():
    assert ransac_bound(0.5, 3, 0.99) == pytest.approx(np.log(0.01) / np.log(1 - 0.125))
    assert ransac_bound(0.5, 3, 1.0) == np.inf  # Open3D's probability=1: no early stop
    assert ransac_bound(0.0, 3, 0.99) == np.inf
    assert ransac_bound(1.0, 3, 0.99) == 1.0


def test_ransac_share_inverts_the_bound():
    """`ransac_share` is the share whose bound is the budget; 1 when nothing is sure."""
    for samples, confidence in ((1000, 0.99999999), (50, 0.99), (20_000, 0.999)):
        share = engine_points.ransac_share(samples, 3, confidence)
        assert 0 < share < 1
        assert ransac_bound(share, 3, confidence) == pytest.approx(samples, rel=1e-9)
        assert ransac_bound(share * 1.01, 3, confidence) < samples
    assert engine_points.ransac_share(1000, 3, 1.0) == 1.0
    assert engine_points.ransac_share(0, 3, 0.99) == 1.0


def test_seed_engine_stops_once_the_loop_is_sure_to_sample_its_plane():
    """SCGP's seed engine stops after the round whose plane holds the share the loop's
    own budget is sure to sample (`fit_model`'s ``stop_share``); a small plane
    (90 % outliers) keeps SCGP's whole budget."""
    from scgp_robust.engine import fit_model
    from scgp_robust.models import get_model

    rng = np.random.default_rng(3)
    n_in = 400
    plane = np.c_[rng.uniform(-1, 1, (n_in, 2)), rng.normal(0, 0.005, n_in)]
    pts = np.vstack([plane, rng.uniform(-1, 1, (1000 - n_in, 3))])
    share = engine_points.ransac_share(1000, 3, 0.99999999)
    fewer = 0
    for state in range(6):
        runs = [fit_model(get_model("plane"), pts, residual_threshold=0.0125, n_hypotheses=100,
                          random_state=state, stop_share=stop) for stop in (None, share)]
        assert runs[1].n_rounds <= runs[0].n_rounds
        assert np.count_nonzero(runs[1].inlier_mask) == np.count_nonzero(runs[0].inlier_mask)
        assert angle_deg(runs[1].params, [0, 0, 1]) < 1.0
        fewer += runs[1].n_rounds < runs[0].n_rounds
    assert fewer > 0
    sparse = np.vstack([plane[:100], rng.uniform(-1, 1, (900, 3))])
    a = fit_model(get_model("plane"), sparse, residual_threshold=0.0125, n_hypotheses=100,
                  random_state=0, stop_share=share)
    b = fit_model(get_model("plane"), sparse, residual_threshold=0.0125, n_hypotheses=100,
                  random_state=0)
    assert a.n_rounds == b.n_rounds and np.array_equal(a.params, b.params)


def test_budget_is_honoured_without_a_cap():
    rng = np.random.default_rng(0)
    pts = np.vstack([np.c_[rng.uniform(-1, 1, (100, 2)), np.zeros(100)],
                     rng.uniform(-1, 1, (900, 3))])
    found = consensus_search(PLANE, pts, 0.01, max_iters=20_000, confidence=1.0,
                             rng=np.random.default_rng(1))
    assert found.n_samples == 20_000
    found = consensus_search(PLANE, pts, 0.01, max_iters=777, confidence=1.0,
                             rng=np.random.default_rng(1))
    assert found.n_samples == 777
    # A clean plane stops at RANSAC's bound, far below the budget.
    clean = np.c_[rng.uniform(-1, 1, (3000, 2)), np.zeros(3000)]
    found = consensus_search(PLANE, clean, 0.01, max_iters=20_000, confidence=0.999,
                             rng=np.random.default_rng(1))
    assert found.n_samples <= engine_points.BATCH and found.count == 3000


@pytest.fixture
def consensus_kwargs(monkeypatch):
    """The keyword arguments of the plane pipeline's last `consensus_search` call."""
    seen: dict = {}
    real = plane_fit.consensus_search

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(plane_fit, "consensus_search", spy)
    return seen


def test_segment_plane_passes_num_iterations_and_probability(consensus_kwargs):
    seen = consensus_kwargs
    pts, _ = slab_and_floor(0, n=1000)
    so3d.segment_plane(pts, 0.01, 3, 20_000, 1.0, seed=0)
    assert seen["max_iters"] == 20_000 and seen["confidence"] == 1.0
    so3d.segment_planes(pts, 0.01, max_planes=1, num_iterations=321, probability=0.9, seed=0)
    assert seen["max_iters"] == 321 and seen["confidence"] == 0.9


@pytest.mark.parametrize("seed", range(3))
def test_estimator_plane_is_segment_plane(seed):
    """SCGPEstimator(model="plane") runs segment_plane's pipeline: the same plane and inliers
    for the same points, threshold and seed (the sign is the model's canonical one there)."""
    from scgp_robust import SCGPEstimator

    pts, n_floor = slab_and_floor(seed, n=4000)
    plane, inliers = so3d.segment_plane(pts, 0.01, seed=seed)
    est = SCGPEstimator(model="plane", residual_threshold=0.01, random_state=seed).fit(pts)
    assert np.array_equal(np.flatnonzero(est.inlier_mask_), inliers)
    sign = np.sign(est.model_[:3] @ plane[:3])
    np.testing.assert_allclose(sign * est.model_, plane, rtol=0, atol=1e-12)
    # ... which is the floor, not the denser slab the spectral step alone prefers.
    assert angle_deg(est.model_, [0, 0, 1]) < 0.5 and est.inlier_mask_.sum() >= 0.95 * n_floor
    assert np.array_equal(est.predict(pts) == 1, est.inlier_mask_)
    assert est.inlier_scores_.max() == pytest.approx(1.0, abs=1e-3)
    assert 0.0 <= est.ambiguity_ <= 1.0 and est.n_hypotheses_ > 0


def test_estimator_plane_budget_is_num_iterations(consensus_kwargs):
    """n_hypotheses is segment_plane's num_iterations ("auto": Open3D's 1000)."""
    from scgp_robust import SCGPEstimator

    seen = consensus_kwargs
    pts, _ = slab_and_floor(0, n=1000)
    SCGPEstimator(model="plane", residual_threshold=0.01, random_state=0).fit(pts)
    assert seen["max_iters"] == 1000
    SCGPEstimator(model="plane", residual_threshold=0.01, n_hypotheses=77, random_state=0).fit(pts)
    assert seen["max_iters"] == 77


@pytest.mark.parametrize("seed", range(3))
def test_preemptive_test_changes_no_result(seed, monkeypatch):
    """The preemptive test only skips samples that could not trigger LO: with it turned
    off (an infinite margin) the loop returns the same plane on the slab-and-floor cloud."""
    pts, _ = slab_and_floor(seed, n=30_000)
    runs = []
    for z in (engine_points.PREVIEW_Z, np.inf):
        monkeypatch.setattr(engine_points, "PREVIEW_Z", z)
        found = consensus_search(PLANE, pts, 0.01, max_iters=1000, confidence=0.99999999,
                                 rng=np.random.default_rng(seed))
        runs.append((found.params, found.count, found.n_samples))
    assert np.array_equal(runs[0][0], runs[1][0]) and runs[0][1:] == runs[1][1:]
    assert angle_deg(runs[0][0], [0, 0, 1]) < 0.5


def test_seeds_are_kept_when_samples_find_nothing_better():
    rng = np.random.default_rng(3)
    pts = np.vstack([np.c_[rng.uniform(-1, 1, (100, 2)), np.zeros(100)],
                     rng.uniform(-1, 1, (9900, 3))])  # 1 % inliers: samples are rarely clean
    found = consensus_search(PLANE, pts, 0.01, max_iters=50, confidence=0.99,
                             rng=np.random.default_rng(0), seeds=[np.array([0, 0, 1, 0.002])])
    assert found.seed_won and angle_deg(found.params, [0, 0, 1]) < 0.5 and found.count >= 100


class _CountingPlane:
    """`PLANE` that counts its least-squares fits (the local optimization's work)."""

    min_samples = PLANE.min_samples

    def __init__(self):
        self.fits = 0

    def solve(self, samples):
        return PLANE.solve(samples)

    def distances(self, params, XT):
        return PLANE.distances(params, XT)

    def fit(self, XT):
        self.fits += 1
        return PLANE.fit(XT)


def test_a_seed_on_an_earlier_result_is_not_optimized_again():
    """A second seed on the structure the first one's local optimization reached competes
    as it is: no fit is spent on it, and the plane, count and samples are those of one seed."""
    pts, _ = slab_and_floor(4)
    seed = np.array([0.0, 0.0, 1.0, 0.001])
    runs, fits = [], []
    for seeds in ([seed], [seed, seed.copy()]):
        model = _CountingPlane()
        runs.append(consensus_search(model, pts, 0.01, max_iters=200, confidence=0.99,
                                     rng=np.random.default_rng(1), seeds=seeds))
        fits.append(model.fits)
    assert fits[0] == fits[1] > 0
    assert np.array_equal(runs[0].params, runs[1].params)
    assert (runs[0].count, runs[0].n_samples) == (runs[1].count, runs[1].n_samples)
    assert angle_deg(runs[0].params, [0, 0, 1]) < 0.5


def test_final_refit_can_be_left_to_the_caller():
    """``refit=False`` returns the best finalist as scored on all points; the refit, when
    on, only replaces it by a plane of greater consensus."""
    pts, n_floor = slab_and_floor(5, n=30_000)
    found = {
        refit: consensus_search(PLANE, pts, 0.01, max_iters=300, confidence=0.99,
                                rng=np.random.default_rng(2), refit=refit)
        for refit in (True, False)
    }
    for f in found.values():
        d = np.abs(pts @ f.params[:3] + f.params[3])
        # float32 scoring: the count may differ from float64 distances at the threshold
        assert abs(f.count - np.count_nonzero(d < 0.01)) <= 2
        assert angle_deg(f.params, [0, 0, 1]) < 0.5 and f.count >= 0.95 * n_floor
    assert found[True].count >= found[False].count


def test_scoring_subset_is_seeded_and_deterministic():
    pts, _ = slab_and_floor(2, n=50_000)  # above engine_points.SCORE_POINTS
    a = consensus_search(PLANE, pts, 0.01, max_iters=300, confidence=0.99,
                         rng=np.random.default_rng(5))
    b = consensus_search(PLANE, pts, 0.01, max_iters=300, confidence=0.99,
                         rng=np.random.default_rng(5))
    assert np.array_equal(a.params, b.params) and a.count == b.count
    assert pts.shape[0] > engine_points.SCORE_POINTS


# --------------------------------------------------------------------------
# PCL's real scans
# --------------------------------------------------------------------------

OFFICE = REAL / "office1.pcd"
needs_office = pytest.mark.skipif(not OFFICE.is_file(), reason=f"office1.pcd not in {REAL}")


@pytest.fixture(scope="module")
def office_subsample():
    o3d = pytest.importorskip("open3d")
    pcd = o3d.io.read_point_cloud(str(OFFICE), remove_nan_points=True,
                                  remove_infinite_points=True)
    return np.asarray(pcd.points)[::3]


@needs_office
@pytest.mark.parametrize("threshold", [0.01, 0.02])
def test_office1_back_wall_slice_on_a_subsample(office_subsample, threshold):
    """The back wall's largest depth slice (z = 5.05 m, RMS 0) on every seed.

    Open3D with 20 000 iterations and probability 1 returns it on the full
    scan at 1 and 2 cm (42 448 points); before the consensus loop a
    neighbouring slice or the side wall was returned on 3-4 seeds of 10.
    """
    pts = office_subsample
    on_slice = np.abs(pts[:, 2] - 5.05) < 1e-6
    for seed in range(3):
        model, inliers = so3d.segment_plane(pts, threshold, seed=seed)
        assert angle_deg(model, [0, 0, 1]) < 0.1 and model[2] > 0, seed
        assert abs(model[3] + 5.05) < 1e-3, seed
        assert np.count_nonzero(on_slice[inliers]) == np.count_nonzero(on_slice), seed


BUNNY = REAL / "bun0.pcd"
needs_bunny = pytest.mark.skipif(not BUNNY.is_file(), reason=f"bun0.pcd not in {REAL}")


@needs_bunny
def test_bunny_feature_registration_with_few_correct_matches():
    """bun0 -> bun4 with FPFH at 5 mm (~17 correct matches of ~380): within 5° and 1 cm."""
    o3d = pytest.importorskip("open3d")
    reg = o3d.pipelines.registration

    def prep(name):
        pcd = o3d.io.read_point_cloud(str(REAL / name)).voxel_down_sample(0.005)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.01, max_nn=30))
        f = reg.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(
            radius=0.025, max_nn=100))
        return pcd, f

    (src, fs), (tgt, ft) = prep("bun0.pcd"), prep("bun4.pcd")
    truth = np.loadtxt(REAL / "bun0_to_bun4.txt")
    for seed in range(2):
        result = so3d.registration_based_on_feature_matching(
            src, tgt, fs, ft, True, 0.0075, seed=seed)
        T = np.asarray(result.transformation)
        c = (np.trace(T[:3, :3].T @ truth[:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(np.clip(c, -1, 1))) < 5.0, seed
        assert np.linalg.norm(T[:3, 3] - truth[:3, 3]) < 0.01, seed
        # Open3D's convention by default: fitness over nearest neighbours.
        ev = reg.evaluate_registration(src, tgt, 0.0075, result.transformation)
        assert result.fitness == pytest.approx(ev.fitness)
        assert result.inlier_rmse == pytest.approx(ev.inlier_rmse)
