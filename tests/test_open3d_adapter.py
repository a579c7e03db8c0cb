"""Contract tests of scgp_robust.open3d against Open3D itself, on the same inputs."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

o3d = pytest.importorskip("open3d")

from scgp_robust import open3d as so3d  # noqa: E402
from scgp_robust.models import get_model  # noqa: E402

reg = o3d.pipelines.registration


def cloud(points):
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))


def plane_cloud(n=3000, outliers=0.3, noise=0.002, seed=0):
    rng = np.random.default_rng(seed)
    n_in = int(n * (1 - outliers))
    xy = rng.uniform(-1, 1, (n_in, 2))
    z = 0.3 * xy[:, 0] - 0.2 * xy[:, 1] + 0.5 + rng.normal(0, noise, n_in)
    pts = np.vstack([np.column_stack([xy, z]), rng.uniform(-1, 1, (n - n_in, 3))])
    normal = np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([-0.3, 0.2, 1.0])
    return pts, normal, n_in


def angle_deg(a, b):
    cos = abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(min(1.0, cos))))


# --------------------------------------------------------------------------
# segment_plane
# --------------------------------------------------------------------------


def test_segment_plane_contract_and_agreement_with_open3d():
    pts, normal, n_in = plane_cloud(outliers=0.3)
    pcd = cloud(pts)
    o3d.utility.random.seed(0)
    ref_model, ref_inliers = pcd.segment_plane(0.01, 3, 1000)
    model, inliers = so3d.segment_plane(pcd, 0.01, 3, 1000, seed=0)
    # Same types and shapes as Open3D.
    assert type(model) is type(ref_model) is np.ndarray
    assert model.shape == ref_model.shape == (4,) and model.dtype == np.float64
    assert type(inliers) is type(ref_inliers) is list
    assert all(type(i) is int for i in inliers)
    assert inliers == sorted(inliers)
    assert np.isclose(np.linalg.norm(model[:3]), 1.0)
    # Same plane and (almost) the same inliers on clean data.
    assert angle_deg(model[:3], ref_model[:3]) < 0.5
    assert angle_deg(model[:3], normal) < 0.5
    a, b = set(inliers), set(ref_inliers)
    assert len(a & b) / len(a | b) > 0.97
    # Inliers are exactly the points strictly within the threshold of the model.
    dist = np.abs(pts @ model[:3] + model[3])
    assert np.array_equal(np.flatnonzero(dist < 0.01), np.array(inliers))


def test_segment_plane_accepts_arrays_and_is_deterministic():
    pts, *_ = plane_cloud(outliers=0.6, seed=1)
    pcd = cloud(pts)
    before = np.asarray(pcd.points).copy()
    pts_copy = pts.copy()
    m1, i1 = so3d.segment_plane(pcd, 0.01, seed=5)
    m2, i2 = so3d.segment_plane(pts, 0.01, seed=5)
    m3, i3 = so3d.segment_plane(pts.astype(np.float32), 0.01, seed=5)
    assert np.array_equal(m1, m2) and i1 == i2
    assert angle_deg(m1[:3], m3[:3]) < 0.01 and len(set(i1) ^ set(i3)) < 10
    assert np.array_equal(np.asarray(pcd.points), before)
    assert np.array_equal(pts, pts_copy)


def test_segment_plane_large_cloud_bounded():
    pts, normal, _ = plane_cloud(n=200_000, outliers=0.5, seed=2)
    model, inliers = so3d.segment_plane(pts, 0.01, seed=0)
    assert angle_deg(model[:3], normal) < 0.2
    assert len(inliers) >= 100_000


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.full((10, 3), np.nan), 0.01), "NaN"),
        ((np.zeros((10, 2)), 0.01), "3 coordinates"),
        ((np.zeros((2, 3)), 0.01), "at least 3"),
        ((np.random.default_rng(0).random((10, 3)), 0.0), "distance_threshold"),
        ((np.random.default_rng(0).random((10, 3)), -1.0), "distance_threshold"),
        ((np.random.default_rng(0).random((10, 3)), 0.01, 2), "ransac_n"),
        ((np.random.default_rng(0).random((10, 3)), 0.01, 3, 0), "num_iterations"),
    ],
)
def test_segment_plane_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        so3d.segment_plane(*args)


def test_segment_planes_largest_first_and_disjoint():
    rng = np.random.default_rng(3)
    floor = np.column_stack([rng.uniform(0, 2, (3000, 2)), rng.normal(0, 0.002, 3000)])
    wall = np.column_stack([rng.uniform(0, 2, 1500), rng.normal(0, 0.002, 1500) + 2.0,
                            rng.uniform(0, 1, 1500)])
    noise = rng.uniform(0, 2, (500, 3))
    pts = np.vstack([floor, wall, noise])
    planes = so3d.segment_planes(cloud(pts), 0.01, max_planes=4, min_inliers=200, seed=0)
    assert len(planes) == 2
    sizes = [len(p[1]) for p in planes]
    assert sizes == sorted(sizes, reverse=True)
    assert not set(planes[0][1]) & set(planes[1][1])
    assert angle_deg(planes[0][0][:3], [0, 0, 1]) < 1 and angle_deg(planes[1][0][:3], [0, 1, 0]) < 1
    assert set(range(3000)) <= set(planes[0][1])


def _brute_density(points, cell):
    q = np.floor((points - points.min(axis=0)) / cell)
    _, inverse, counts = np.unique(q, axis=0, return_inverse=True, return_counts=True)
    return counts[inverse.ravel()].astype(float)


@pytest.mark.parametrize(
    "points, cell",
    [
        (np.random.default_rng(0).random((4000, 3)), 0.05),  # small grid: bincount
        (np.random.default_rng(1).random((4000, 3)) * [1e5, 1, 1], 0.05),  # sparse: sort
        (np.random.default_rng(2).random((300, 3)) * 1e15, 1.0),  # product beyond int64
        (np.vstack([np.random.default_rng(3).random((300, 3)),
                    [[1e300, 0, 0], [1e300, 0, 0], [-1e300, 5, 5], [1e20, 0, 0]]]), 0.1),
    ],
)
def test_voxel_density_counts_every_voxel_and_never_warns(points, cell):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        density = so3d.voxel_density(points, cell)
    assert density.dtype == np.float64
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the reference itself overflows on 1e300
        expected = _brute_density(points, cell)
    near = np.all(np.abs(points) < 1e100, axis=1)
    assert np.array_equal(density[near], expected[near])
    assert np.array_equal(density[~near], [2, 2, 1][: int((~near).sum())])


def test_segment_plane_far_points_take_no_part_in_the_fit():
    pts, normal, n_in = plane_cloud(n=2000, outliers=0.3, seed=4)
    far = np.array([[1e300, 0, 0], [-1e200, 1e200, 3], [0, 0, 1e80], [1.7e308, -1.7e308, 0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m_far, i_far = so3d.segment_plane(np.vstack([pts, far]), 0.01, seed=0)
    m, i = so3d.segment_plane(pts, 0.01, seed=0)
    assert np.allclose(m_far, m, atol=1e-9) and i_far == i


@pytest.mark.parametrize("scale, threshold", [(1e12, 1e-300), (1.0, 1e-3), (1.0, 1e300)])
def test_segment_plane_returns_a_plane_only_with_three_inliers_and_never_warns(scale, threshold):
    # Found by the long hypothesis profile: a threshold far below the rounding
    # of the coordinates left one inlier with a nonzero plane, and a far point
    # overflowed the kernel score of the two passes.
    rng = np.random.default_rng(0)
    P = np.vstack([rng.random((30, 3)) * scale, [[1e300, 0.0, 0.0]]])
    for maximize in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            plane, inliers = so3d.segment_plane(P, threshold, seed=0, maximize_consensus=maximize)
        assert (len(inliers) >= 3) == bool(plane.any())


def _ls_refit(model, points, threshold):
    """Open3D's plane refit by least squares, reselected, until the inliers stop changing."""
    plane = get_model("plane")
    mask = np.abs(points @ model[:3] + model[3]) < threshold
    for _ in range(20):
        new = plane.fit(points[mask])
        new_mask = plane.residuals(new, points) < threshold
        if new_mask.sum() < mask.sum():
            break
        model, done, mask = new, np.array_equal(new_mask, mask), new_mask
        if done:
            break
    return model


def test_segment_plane_normal_is_at_least_as_accurate_as_open3d_with_refit():
    errors = {"open3d+refit": [], "scgp": []}
    for seed in range(6):
        pts, normal, _ = plane_cloud(n=5000, outliers=0.6, noise=0.01, seed=10 + seed)
        o3d.utility.random.seed(seed)
        ref, _ = cloud(pts).segment_plane(0.025, 3, 1000)
        errors["open3d+refit"].append(angle_deg(_ls_refit(np.asarray(ref), pts, 0.025)[:3], normal))
        model, _ = so3d.segment_plane(pts, 0.025, seed=seed)
        errors["scgp"].append(angle_deg(model[:3], normal))
    assert np.mean(errors["scgp"]) <= np.mean(errors["open3d+refit"])


def two_layer_cloud(seed=0, n=6000):
    """A plane scanned as two close parallel layers (60 % at 0, 40 % at +1.5 cm)."""
    rng = np.random.default_rng(seed)
    n_in = int(0.7 * n)
    xy = rng.uniform(-1, 1, (n_in, 2))
    layer = np.where(rng.random(n_in) < 0.6, 0.0, 0.015) + rng.normal(0, 0.002, n_in)
    pts = np.vstack([np.c_[xy, 0.2 + layer], rng.uniform(-1, 1, (n - n_in, 3))])
    return pts, n_in


def test_maximize_consensus_follows_a_significant_consensus_like_open3d():
    pts, n_in = two_layer_cloud()
    default_plane, default_inliers = so3d.segment_plane(pts, 0.01, seed=0)
    model, inliers = so3d.segment_plane(pts, 0.01, seed=0, maximize_consensus=True)
    o3d.utility.random.seed(0)
    ref, ref_inliers = cloud(pts).segment_plane(0.01, 3, 1000)
    # The densest set is one layer (60 % of the plane's points); the plane of
    # greatest count (Open3D's objective) lies between the layers and holds
    # both. The default ends there too (the consensus loop; the EM refit,
    # which slides to the dominant layer, loses the consensus and is not
    # kept), and both find it more completely than Open3D's 1000 iterations.
    assert len(default_inliers) > 0.85 * n_in and len(default_inliers) > len(ref_inliers)
    assert len(inliers) > 0.85 * n_in and len(inliers) > len(ref_inliers)
    assert len(set(inliers) & set(default_inliers)) > 0.9 * len(default_inliers)
    # The default already holds the consensus, so the compass search finds no
    # significant gain and returns the same plane (Open3D's sign: the axis of
    # the largest scatter minor is z here, so the normal points up).
    assert np.array_equal(model, default_plane) and model[2] > 0
    assert angle_deg(model[:3], [0, 0, 1]) < 0.5 and 0.205 < abs(model[3]) < 0.21
    # Default: the inliers are exactly the points within the threshold of the plane.
    dist = np.abs(pts @ default_plane[:3] + default_plane[3])
    assert np.array_equal(np.flatnonzero(dist < 0.01), np.array(default_inliers))


def test_sample_scores_are_per_point_of_the_whole_cloud():
    pts, normal, n_in = plane_cloud(n=30_000, outliers=0.5, seed=5)  # above the prior subsample
    scores = np.r_[np.ones(n_in), np.zeros(len(pts) - n_in)]
    model, inliers = so3d.segment_plane(pts, 0.01, seed=0, sample_scores=scores)
    assert angle_deg(model[:3], normal) < 0.2
    planes = so3d.segment_planes(pts, 0.01, max_planes=2, seed=0, sample_scores=scores)
    assert angle_deg(planes[0][0][:3], normal) < 0.2
    with pytest.raises(ValueError, match="sample_scores"):
        so3d.segment_plane(pts, 0.01, seed=0, sample_scores=scores[:-1])


def test_segment_plane_finds_the_motorcycle_floor_for_every_seed():
    # Regression: drawing the first hypotheses from dense voxels (the motorcycle
    # is near the camera, so denser than the floor) lost the floor for 7 of 20
    # seeds at 1 cm. The floor's normal is Open3D's with 10^4 iterations.
    from scgp_robust.datasets import motorcycle_point_cloud

    pts, _ = motorcycle_point_cloud(stride=2)
    floor = np.array([0.0073, -0.9664, -0.2569])
    sets = []
    for seed in range(8):
        model, inliers = so3d.segment_plane(pts, 0.01, seed=seed)
        assert angle_deg(model[:3], floor) < 0.5, seed
        sets.append(set(inliers))
    assert min(len(a & sets[0]) / len(a | sets[0]) for a in sets) > 0.99


@pytest.mark.parametrize("outliers", [0.3, 0.9])
def test_consensus_search_leaves_symmetric_noise_alone(outliers):
    pts, *_ = plane_cloud(n=4000, outliers=outliers, noise=0.004, seed=7)
    m0, i0 = so3d.segment_plane(pts, 0.01, seed=1)
    m1, i1 = so3d.segment_plane(pts, 0.01, seed=1, maximize_consensus=True)
    assert np.array_equal(m0, m1) and i0 == i1


# --------------------------------------------------------------------------
# registration
# --------------------------------------------------------------------------


def registration_problem(k=500, outliers=0.0, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 1, (k, 3))
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(0, 0.3, 3)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    tgt = src @ R.T + t + rng.normal(0, noise, (k, 3))
    corres = np.column_stack([np.arange(k), np.arange(k)])
    n_out = int(outliers * k)
    corres[:n_out, 1] = rng.permutation(k)[:n_out]
    return src, tgt, corres, T


def test_registration_contract_and_agreement_with_open3d():
    src, tgt, corres, T = registration_problem(k=300)
    s, t = cloud(src), cloud(tgt)
    cv = o3d.utility.Vector2iVector(corres.astype(np.int32))
    ref = reg.registration_ransac_based_on_correspondence(
        s, t, cv, 0.01, reg.TransformationEstimationPointToPoint(False), 3, [],
        reg.RANSACConvergenceCriteria(1000, 0.999),
    )
    res = so3d.registration_based_on_correspondence(s, t, cv, 0.01)
    assert type(res) is type(ref)
    assert res.transformation.shape == (4, 4) and res.transformation.dtype == np.float64
    assert np.allclose(res.transformation, T, atol=1e-9)
    assert np.allclose(res.transformation, ref.transformation, atol=1e-6)
    assert res.fitness == pytest.approx(ref.fitness) == pytest.approx(1.0)
    assert res.inlier_rmse < 1e-9
    got = np.asarray(res.correspondence_set)
    assert got.shape == (300, 2) and got.dtype == np.int32
    assert sorted(map(tuple, got)) == sorted(map(tuple, np.asarray(ref.correspondence_set)))
    # The "nearest" convention is Open3D's final evaluation exactly.
    near = so3d.registration_based_on_correspondence(
        s, t, cv, 0.01, result_correspondences="nearest"
    )
    ev = reg.evaluate_registration(s, t, 0.01, near.transformation)
    assert near.fitness == ev.fitness and len(near.correspondence_set) == len(ev.correspondence_set)


def test_registration_with_outliers_arrays_and_vectors_agree():
    src, tgt, corres, T = registration_problem(k=1000, outliers=0.95, noise=0.001, seed=1)
    res_a = so3d.registration_based_on_correspondence(src, tgt, corres, 0.005, seed=0)
    res_v = so3d.registration_based_on_correspondence(
        cloud(src), cloud(tgt), o3d.utility.Vector2iVector(corres.astype(np.int32)), 0.005, seed=0
    )
    assert np.array_equal(res_a.transformation, res_v.transformation)
    assert np.allclose(res_a.transformation, T, atol=5e-3)
    assert res_a.fitness == pytest.approx(len(res_a.correspondence_set) / 1000)
    inl = np.asarray(res_a.correspondence_set)
    assert np.all(inl[:, 0] == inl[:, 1])  # only the right ones


def test_registration_no_mutation():
    src, tgt, corres, _ = registration_problem(k=200, outliers=0.5)
    s, t = cloud(src), cloud(tgt)
    cv = o3d.utility.Vector2iVector(corres.astype(np.int32))
    before = (np.asarray(s.points).copy(), np.asarray(t.points).copy(), np.asarray(cv).copy())
    corres_copy = corres.copy()
    so3d.registration_based_on_correspondence(s, t, cv, 0.01)
    so3d.registration_based_on_correspondence(src, tgt, corres, 0.01)
    assert np.array_equal(np.asarray(s.points), before[0])
    assert np.array_equal(np.asarray(t.points), before[1])
    assert np.array_equal(np.asarray(cv), before[2]) and np.array_equal(corres, corres_copy)


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda c: c[:, :1], r"\(K, 2\)"),
        (lambda c: c + [0, 10_000], "target index"),
        (lambda c: c - [1, 0], "source index"),
        (lambda c: c[:2], "at least 3"),
        (lambda c: c + 0.5, "integer"),
    ],
)
def test_registration_bad_correspondences(bad, match):
    src, tgt, corres, _ = registration_problem(k=50)
    with pytest.raises(ValueError, match=match):
        so3d.registration_based_on_correspondence(src, tgt, bad(corres), 0.01)


def test_registration_bad_parameters():
    src, tgt, corres, _ = registration_problem(k=50)
    with pytest.raises(ValueError, match="max_correspondence_distance"):
        so3d.registration_based_on_correspondence(src, tgt, corres, 0.0)
    with pytest.raises(ValueError, match="NaN"):
        so3d.registration_based_on_correspondence(np.full((50, 3), np.nan), tgt, corres, 0.01)
    with pytest.raises(ValueError, match="with_scaling"):
        so3d.registration_based_on_correspondence(
            src, tgt, corres, 0.01, reg.TransformationEstimationPointToPoint(True)
        )
    with pytest.raises(ValueError, match="ransac_n"):
        so3d.registration_based_on_correspondence(src, tgt, corres, 0.01, None, 2)


def test_registration_failure_returns_empty_result():
    line = np.outer(np.linspace(0, 1, 30), [1.0, 1.0, 1.0])
    corres = np.column_stack([np.arange(30), np.arange(30)])
    res = so3d.registration_based_on_correspondence(line, line, corres, 0.01)
    assert res.fitness == 0.0 and np.array_equal(res.transformation, np.eye(4))


def test_feature_matching_with_fpfh():
    from scgp_robust.datasets import motorcycle_point_cloud

    pts, _ = motorcycle_point_cloud(stride=8)
    src = cloud(pts).voxel_down_sample(0.03)
    rng = np.random.default_rng(0)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [10, -20, 15], degrees=True).as_matrix()
    T[:3, 3] = [0.3, -0.2, 0.1]
    tgt_pts = np.asarray(src.points) @ T[:3, :3].T + T[:3, 3]
    tgt_pts = tgt_pts + rng.normal(0, 0.002, tgt_pts.shape)
    tgt = cloud(tgt_pts[rng.permutation(len(tgt_pts))])
    feats = []
    for pc in (src, tgt):
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1, max_nn=30))
        feats.append(reg.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(0.25, 100)))
    res = so3d.registration_based_on_feature_matching(
        src, tgt, feats[0], feats[1], True, 0.045, seed=0
    )
    assert isinstance(res, reg.RegistrationResult)
    cos = (np.trace(res.transformation[:3, :3].T @ T[:3, :3]) - 1) / 2
    R_err = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert R_err < 2.0
    assert np.linalg.norm(res.transformation[:3, 3] - T[:3, 3]) < 0.05
    # Arrays in Open3D's (dim, N) layout are accepted too.
    res2 = so3d.registration_based_on_feature_matching(
        src, tgt, np.asarray(feats[0].data), np.asarray(feats[1].data), True, 0.045, seed=0
    )
    assert np.array_equal(res.transformation, res2.transformation)


def test_match_features_mutual():
    F = np.eye(5)
    G = np.eye(5)[[1, 0, 2, 4, 3]]
    c = so3d.match_features(F, G, mutual_filter=False)
    assert c.tolist() == [[0, 1], [1, 0], [2, 2], [3, 4], [4, 3]]


@pytest.mark.parametrize("mutual", [False, True])
def test_match_features_are_open3d_s_on_fpfh_sized_features(mutual):
    """33-dimensional histogram-like features (FPFH's size): exactly Open3D's matches."""
    reg = o3d.pipelines.registration
    rng = np.random.default_rng(1)
    T = rng.gamma(0.5, 20.0, size=(1500, 33))
    S = np.vstack([T[:600] + rng.normal(0, 2.0, (600, 33)), rng.gamma(0.5, 20.0, (900, 33))])
    fs, ft = reg.Feature(), reg.Feature()
    fs.data, ft.data = S.T.copy(), T.T.copy()
    theirs = np.asarray(reg.correspondences_from_features(fs, ft, mutual))
    assert so3d.match_features(S, T, mutual_filter=mutual).tolist() == theirs.tolist()


@pytest.mark.parametrize("n_mutual", [9, 10, 11, 40])
def test_mutual_filter_falls_back_below_ten_percent_of_the_source_like_open3d(n_mutual):
    """Open3D 0.18-0.20 keeps the mutual set when it holds >= int(0.1 N) pairs.

    100 source points: the first ``n_mutual`` match a target point each way,
    the others all match one target point whose nearest source is point 0.
    """
    reg = o3d.pipelines.registration
    rng = np.random.default_rng(0)
    n = 100
    T = rng.normal(size=(n_mutual + 1, 8)) * 10
    S = np.vstack([T[:n_mutual] + 0.01, T[n_mutual] + rng.normal(size=(n - n_mutual, 8)) * 0.1])
    T[n_mutual] = T[n_mutual] + 50.0  # far from every source point but nearest to the crowd
    ours = so3d.match_features(S, T, mutual_filter=True)
    fs, ft = reg.Feature(), reg.Feature()
    fs.data, ft.data = S.T.copy(), T.T.copy()
    theirs = np.asarray(reg.correspondences_from_features(fs, ft, True))
    assert ours.tolist() == theirs.tolist()
    assert len(ours) == (n_mutual if n_mutual >= 10 else n)


# --------------------------------------------------------------------------
# Missing Open3D
# --------------------------------------------------------------------------


def test_import_error_names_the_extra_when_open3d_is_missing():
    code = textwrap.dedent(
        """
        import sys
        sys.modules["open3d"] = None
        import numpy as np
        import scgp_robust.open3d as so3d  # importing the adapter module must work
        pts = np.random.default_rng(0).random((10, 3))
        try:
            corres = np.c_[np.arange(10), np.arange(10)]
            so3d.registration_based_on_correspondence(pts, pts, corres, 0.1)
        except ImportError as exc:
            print("IMPORT-ERROR:", exc)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "IMPORT-ERROR:" in out.stdout
    assert "pip install scgp_robust[open3d]" in out.stdout
