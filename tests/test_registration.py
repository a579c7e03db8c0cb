"""Rigid3D, the pairwise length-consistency affinity and correspondence registration."""

from __future__ import annotations

import pickle
import tracemalloc

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scgp_robust import registration
from scgp_robust._validation import NoModelFoundError
from scgp_robust.models import get_model
from scgp_robust.models.rigid import Rigid3D, matrix_to_params, params_to_matrix
from scgp_robust.pairwise import pairwise_scgp, rigid_length_affinity
from scgp_robust.registration import (
    RigidRegistration,
    register_correspondences,
    register_in_clouds,
)


def make_problem(k=600, outliers=0.8, noise=0.002, seed=0, extent=2.0):
    """Correspondences with a known motion: the first inliers are right, the rest random."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(0.0, 0.5, 3)
    P = rng.uniform(0.0, extent, (k, 3))
    Q = P @ R.T + t + rng.normal(0.0, noise, (k, 3))
    n_out = int(round(outliers * k))
    wrong = rng.choice(k, n_out, replace=False)
    Q[wrong] = rng.uniform(0.0, extent, (n_out, 3)) @ R.T + t
    inlier = np.ones(k, dtype=bool)
    inlier[wrong] = False
    return P, Q, R, t, inlier


def rotation_error_deg(R_est, R_true):
    c = (np.trace(R_est.T @ R_true) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


# --------------------------------------------------------------------------
# Rigid3D
# --------------------------------------------------------------------------


def test_registry_returns_rigid():
    model = get_model("rigid")
    assert isinstance(model, Rigid3D)
    assert model.paired and model.min_samples == 3 and model.n_columns == 6


@pytest.mark.parametrize("offset", [0.0, 1e4])
def test_rigid_exact_recovery_noise_free(offset):
    rng = np.random.default_rng(1)
    R = Rotation.random(random_state=2).as_matrix()
    t = rng.normal(size=3) * 10
    P = rng.normal(size=(50, 3)) + offset
    Q = P @ R.T + t
    data = np.hstack([P, Q])
    model = Rigid3D()
    params = model.fit(data)
    scale = 1.0 + offset
    assert np.allclose(params[:9], R.ravel(), atol=1e-9)
    assert np.allclose(params[9:], t, atol=1e-9 * scale)
    assert model.residuals(params, data).max() < 1e-9 * scale
    # Minimal solver on every triple of a few points.
    samples = data[np.array([[0, 1, 2], [3, 4, 5], [10, 20, 30]])]
    sols = model.solve_minimal(samples)
    assert sols.shape == (3, 12)
    assert np.allclose(sols[:, :9], R.ravel(), atol=1e-9)


def test_rigid_weighted_fit_ignores_zero_weights_and_planar_data():
    rng = np.random.default_rng(3)
    R = Rotation.random(random_state=4).as_matrix()
    t = np.array([1.0, -2.0, 0.5])
    P = rng.normal(size=(30, 3))
    P[:, 2] = 0.0  # coplanar source: still a unique rotation (no reflection)
    Q = P @ R.T + t
    Q[:5] += 10.0  # corrupted, but given zero weight
    w = np.ones(30)
    w[:5] = 0.0
    params = Rigid3D().fit(np.hstack([P, Q]), w)
    assert np.allclose(params_to_matrix(params)[:3, :3], R, atol=1e-9)
    assert np.isclose(np.linalg.det(params[:9].reshape(3, 3)), 1.0)
    assert np.allclose(matrix_to_params(params_to_matrix(params)), params)


def test_rigid_degeneracy():
    model = Rigid3D()
    line = np.outer(np.arange(3.0), [1.0, 2.0, 3.0])
    good = np.random.default_rng(0).normal(size=(3, 3))
    samples = np.stack(
        [
            np.hstack([line, good]),  # collinear source
            np.hstack([good, np.ones((3, 3))]),  # coincident target
            np.hstack([good, good]),
        ]
    )
    assert model.is_degenerate(samples).tolist() == [True, True, False]
    assert model.solve_minimal(samples).shape == (1, 12)
    assert model.fit(np.hstack([np.outer(np.arange(5.0), [1, 0, 0])] * 2)) is None
    assert model.fit(np.hstack([good, good])[:2]) is None


def test_rigid_residual_shapes_and_validation():
    model = Rigid3D()
    data = np.random.default_rng(0).normal(size=(7, 6))
    eye = matrix_to_params(np.eye(4))
    assert model.residuals(eye, data).shape == (7,)
    assert model.residuals(np.stack([eye, eye]), data).shape == (2, 7)
    with pytest.raises(ValueError, match="6 columns"):
        model.validate_data(np.zeros((5, 4)))
    with pytest.raises(ValueError):
        model.residuals(np.zeros(5), data)


# --------------------------------------------------------------------------
# Pairwise affinity
# --------------------------------------------------------------------------


def test_storages_agree():
    P, Q, *_ , inlier = make_problem(k=300, outliers=0.9)
    results = {}
    for storage in ("dense", "sparse", "implicit"):
        A = rigid_length_affinity(P, Q, 0.01, storage=storage)
        assert A.storage == storage
        results[storage] = pairwise_scgp(A)
    dense = results["dense"]
    assert np.array_equal(dense.mask, inlier)
    for other in ("sparse", "implicit"):
        assert np.array_equal(results[other].mask, dense.mask)
        assert np.allclose(results[other].indicator, dense.indicator, atol=1e-4)
        assert np.isclose(results[other].score, dense.score, rtol=1e-4)


def test_chance_level_makes_matrix_signed():
    P, Q, *_ = make_problem(k=200, outliers=0.9)
    A = rigid_length_affinity(P, Q, 0.01, storage="dense", dc_offset="mean")
    assert A.offset > 0
    assert A.matrix.dtype == np.float32
    assert np.all(np.diag(A.matrix) == 0)
    off = A.matrix[~np.eye(200, dtype=bool)]
    assert abs(off.mean(dtype=np.float64)) < 1e-5  # mean off-diagonal removed
    plain = rigid_length_affinity(P, Q, 0.01, storage="dense", dc_offset=False)
    assert plain.offset == 0 and plain.matrix.min() >= 0


def test_shuffled_chance_level_matches_background_and_ignores_inliers():
    # All wrong: the shuffled level estimates the mean off-diagonal affinity.
    P, Q, *_ = make_problem(k=1500, outliers=1.0, seed=11)
    mean = rigid_length_affinity(P, Q, 0.02, dc_offset="mean").offset
    shuffled = rigid_length_affinity(P, Q, 0.02, dc_offset="shuffle").offset
    assert shuffled == pytest.approx(mean, rel=0.15)
    # All right: the mean is the inliers' own consistency, the shuffled level is not,
    # and "auto" keeps the cluster.
    P, Q, *_ = make_problem(k=300, outliers=0.0, noise=0.0, seed=12)
    auto = rigid_length_affinity(P, Q, 0.02)
    assert auto.offset < 0.2 * rigid_length_affinity(P, Q, 0.02, dc_offset="mean").offset
    assert pairwise_scgp(auto).mask.all()
    # Independent of the order of the correspondences.
    perm = np.random.default_rng(0).permutation(300)
    assert rigid_length_affinity(P[perm], Q[perm], 0.02).offset == auto.offset


def test_pairwise_rejects_bad_input():
    P, Q, *_ = make_problem(k=20)
    with pytest.raises(ValueError, match="kernel"):
        rigid_length_affinity(P, Q, 0.01, kernel="nope")
    with pytest.raises(ValueError, match="storage"):
        rigid_length_affinity(P, Q, 0.01, storage="nope")
    with pytest.raises(ValueError, match="threshold"):
        rigid_length_affinity(P, Q, 0.0)
    with pytest.raises(ValueError, match="dc_offset"):
        rigid_length_affinity(P, Q, 0.01, dc_offset="median")


def test_memory_stays_under_budget_for_20000_correspondences():
    budget = 256 * 2**20
    P, Q, R, t, inlier = make_problem(k=20_000, outliers=0.99, extent=10.0, seed=5)
    tracemalloc.start()
    try:
        reg = register_correspondences(
            P, Q, max_correspondence_distance=0.01, memory_budget=budget,
            initial_size=20_000, random_state=0,
        )
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert reg.n_spectral == 20_000 and reg.storage in ("sparse", "implicit")
    assert peak < budget, f"peak {peak / 2**20:.0f} MiB over the {budget / 2**20:.0f} MiB budget"
    # A dense float64 K×K matrix would have been 3.2 GB.
    assert rotation_error_deg(reg.transformation[:3, :3], R) < 1.0


# --------------------------------------------------------------------------
# register_correspondences
# --------------------------------------------------------------------------


@pytest.mark.parametrize("outliers", [0.5, 0.9, 0.99])
def test_registration_recovers_motion(outliers):
    P, Q, R, t, inlier = make_problem(k=1500, outliers=outliers, seed=7)
    reg = register_correspondences(P, Q, max_correspondence_distance=0.01, random_state=0)
    assert isinstance(reg, RigidRegistration)
    assert reg.transformation.shape == (4, 4)
    assert rotation_error_deg(reg.transformation[:3, :3], R) < 0.5
    assert np.linalg.norm(reg.transformation[:3, 3] - t) < 0.01
    assert np.array_equal(reg.transformation[3], [0, 0, 0, 1])
    assert (reg.inlier_mask & inlier).sum() >= 0.95 * inlier.sum()
    assert (reg.inlier_mask & ~inlier).sum() <= 2
    assert np.isclose(reg.fitness, reg.inlier_mask.mean())
    assert 0 < reg.inlier_rmse < 0.01
    assert 0.0 <= reg.ambiguity <= 1.0


def test_registration_invariant_to_correspondence_order():
    P, Q, *_ = make_problem(k=800, outliers=0.9, seed=8)
    perm = np.random.default_rng(0).permutation(800)
    a = register_correspondences(P, Q, max_correspondence_distance=0.01)
    b = register_correspondences(P[perm], Q[perm], max_correspondence_distance=0.01)
    assert np.allclose(a.transformation, b.transformation, atol=1e-9)
    assert np.array_equal(a.inlier_mask[perm], b.inlier_mask)


def test_registration_deterministic_for_seed():
    # K > 1.5 * initial_size: the seeded subsample path.
    P, Q, *_ = make_problem(k=3000, outliers=0.8, seed=9)
    a = register_correspondences(P, Q, max_correspondence_distance=0.01, random_state=3)
    b = register_correspondences(P, Q, max_correspondence_distance=0.01, random_state=3)
    assert np.array_equal(a.transformation, b.transformation)
    assert np.array_equal(a.inlier_mask, b.inlier_mask)
    assert np.array_equal(a.inlier_scores, b.inlier_scores)


def test_registration_does_not_mutate_inputs():
    P, Q, *_ = make_problem(k=300, outliers=0.5)
    P32 = P.astype(np.float32)
    P_copy, Q_copy, P32_copy = P.copy(), Q.copy(), P32.copy()
    register_correspondences(P32, Q, max_correspondence_distance=0.01)
    register_correspondences(P.tolist(), Q, max_correspondence_distance=0.01)
    assert np.array_equal(P, P_copy) and np.array_equal(Q, Q_copy)
    assert np.array_equal(P32, P32_copy)


@pytest.mark.parametrize(
    "P, Q, thr, match",
    [
        (np.full((5, 3), np.nan), np.zeros((5, 3)), 0.1, "NaN"),
        (np.zeros((5, 3)), np.zeros((6, 3)), 0.1, "same number"),
        (np.zeros((5, 2)), np.zeros((5, 2)), 0.1, "3 coordinates"),
        (np.zeros((5, 3, 2)), np.zeros((5, 3, 2)), 0.1, "2-D"),
        (np.zeros((2, 3)), np.zeros((2, 3)), 0.1, "at least 3"),
        (np.eye(3), np.eye(3), 0.0, "max_correspondence_distance"),
        (np.eye(3), np.eye(3), -1.0, "max_correspondence_distance"),
        (np.eye(3), np.eye(3), float("inf"), "max_correspondence_distance"),
    ],
)
def test_registration_bad_input(P, Q, thr, match):
    with pytest.raises(ValueError, match=match):
        register_correspondences(P, Q, max_correspondence_distance=thr)


def test_registration_no_model_found():
    line = np.outer(np.linspace(0, 1, 20), [1.0, 2.0, 3.0])
    with pytest.raises(NoModelFoundError):
        register_correspondences(line, line + 1.0, max_correspondence_distance=0.01)


def test_cloud_registration_skips_futile_icp_and_evaluates_on_access(monkeypatch):
    """When the seed already lays every scoring point on the target, ICP runs no step (no
    motion could gain the margin keeping its result needs); fitness, RMSE and the pairs are
    those of a direct nearest-neighbour evaluation of the motion, computed when first read."""
    from scipy.spatial import cKDTree

    P, Q, R, t, _ = make_problem(k=2000, outliers=0.0, noise=0.001, seed=11)
    steps = []
    kabsch_pair = registration._kabsch_pair
    monkeypatch.setattr(registration, "_kabsch_pair",
                        lambda A, B: steps.append(len(A)) or kabsch_pair(A, B))
    found = register_in_clouds(P, Q, P, Q, max_correspondence_distance=0.01, random_state=0)
    assert steps == []
    assert found.seed_won and rotation_error_deg(found.transformation[:3, :3], R) < 0.1
    d, j = cKDTree(Q).query(P @ found.transformation[:3, :3].T + found.transformation[:3, 3])
    inside = d < 0.01
    assert found.fitness == inside.mean() == 1.0
    assert found.inlier_rmse == pytest.approx(np.sqrt(np.mean(d[inside] ** 2)))
    assert found.correspondence_set.dtype == np.int64
    assert np.array_equal(found.correspondence_set, np.c_[np.flatnonzero(inside), j[inside]])
    again = pickle.loads(pickle.dumps(found))
    assert again.fitness == found.fitness and again.inlier_rmse == found.inlier_rmse
    assert np.array_equal(again.transformation, found.transformation)
