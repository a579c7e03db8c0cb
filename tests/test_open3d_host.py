"""Open3D's own ``SegmentPlane*`` unit tests, ported to run against `scgp_robust.open3d`.

Upstream (isl-org/Open3D, read at the versions stored for this project):

* ``cpp/tests/geometry/PointCloud.cpp``: ``TEST(PointCloud, SegmentPlane)``,
  ``SegmentPlaneKnownPlane``, ``SegmentPlaneSpecialCase`` and
  ``SegmentPlaneDeterministic`` (legacy ``geometry::PointCloud``);
* ``cpp/tests/t/geometry/PointCloud.cpp``: the same four as
  ``TEST_P(PointCloudPermuteDevices, SegmentPlane*)`` on the tensor
  ``t::geometry::PointCloud`` (CPU device here).

Each test below calls our function where the upstream test calls
``SegmentPlane``, keeps the upstream expectation, and also runs Open3D
itself on the same input where the expectation is a comparison (so a
mismatch shows which side moved). ``fragment.pcd`` comes from
``$SCGP_HOST_TEST_DATA`` or ``../shared/data/host-tests`` relative to the
repository root; the tests that need it skip when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from scgp_robust import open3d as so3d  # noqa: E402

_ROOT = Path(__file__).resolve().parents[1]
HOST_DATA = Path(
    os.environ.get("SCGP_HOST_TEST_DATA", _ROOT / ".." / "shared" / "data" / "host-tests")
)
FRAGMENT = HOST_DATA / "fragment.pcd"

#: The plane every upstream fragment.pcd test expects, to 0.1 per coefficient.
FRAGMENT_PLANE = np.array([-0.06, -0.10, 0.99, -1.06])

#: Points sampled from the plane x + y + z + 1 = 0 (upstream's KnownPlane data).
KNOWN_PLANE_POINTS = np.array(
    [[2.0, 1.0, -4.0], [1.0, 3.0, -5.0], [-2.0, -1.0, 2.0], [-2.0, -2.0, 3.0], [10.0, 10.0, -21.0]]
)

needs_fragment = pytest.mark.skipif(
    not FRAGMENT.is_file(), reason=f"Open3D's fragment.pcd not found in {HOST_DATA}"
)


@pytest.fixture(scope="module")
def fragment():
    cloud = o3d.io.read_point_cloud(str(FRAGMENT))
    # EXPECT_EQ(pcd.points_.size(), 113662)
    assert len(cloud.points) == 113662
    return cloud


def tensor_cloud(points):
    return o3d.t.geometry.PointCloud(o3d.core.Tensor(np.asarray(points, dtype=np.float64)))


def legacy_cloud(points):
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))


# --------------------------------------------------------------------------
# cpp/tests/geometry/PointCloud.cpp
# --------------------------------------------------------------------------


@needs_fragment
@pytest.mark.parametrize("ransac_n", [3, 10])
def test_segment_plane(fragment, ransac_n):
    """``TEST(PointCloud, SegmentPlane)``: fragment.pcd, 0.01, ransac_n 3 and 10, 1000 iterations.

    ``ExpectEQ(plane_model, Eigen::Vector4d(-0.06, -0.10, 0.99, -1.06), 0.1)``
    compares the coefficients *with their sign*, so the plane must be signed
    as Open3D signs it.
    """
    model, inliers = so3d.segment_plane(fragment, 0.01, ransac_n, 1000, seed=0)
    np.testing.assert_allclose(model, FRAGMENT_PLANE, atol=0.1)
    # Open3D itself on the same cloud, for the record of which side holds.
    o3d.utility.random.seed(0)
    ref, ref_inliers = fragment.segment_plane(0.01, ransac_n, 1000)
    np.testing.assert_allclose(ref, FRAGMENT_PLANE, atol=0.1)
    assert np.sign(model[2]) == np.sign(ref[2])
    # The same floor: most inliers are shared. (Open3D's own answers at 1000
    # iterations differ from seed to seed by as much: on this cloud the
    # shared share of the smaller set was 0.87-0.99 over seeds 0-2.)
    assert len(set(inliers) & set(ref_inliers)) > 0.8 * min(len(inliers), len(ref_inliers))


@pytest.mark.parametrize("ransac_n", [3, 4])
def test_segment_plane_known_plane(ransac_n):
    """``TEST(PointCloud, SegmentPlaneKnownPlane)``: five points of x + y + z + 1 = 0, all inliers.

    ``ExpectEQ(pcd.SelectByIndex(inliers)->points_, ref)`` with
    ``SegmentPlane(0.01, 3, 10)`` and ``SegmentPlane(0.01, 4, 10)``.
    """
    pcd = legacy_cloud(KNOWN_PLANE_POINTS)
    model, inliers = so3d.segment_plane(pcd, 0.01, ransac_n, 10, seed=0)
    selected = np.asarray(pcd.select_by_index(inliers).points)
    np.testing.assert_array_equal(selected, KNOWN_PLANE_POINTS)
    o3d.utility.random.seed(0)
    ref, ref_inliers = pcd.segment_plane(0.01, ransac_n, 10)
    assert inliers == ref_inliers
    np.testing.assert_allclose(model, ref, atol=1e-9)


def test_segment_plane_special_case():
    """``TEST(PointCloud, SegmentPlaneSpecialCase)``: probability 1 is valid; 0, -1 and 1.5 throw.

    Open3D throws a RuntimeError (``LogError``); ours is a ValueError, as
    the project's contract for bad input requires (README, "Differences").
    """
    pcd = legacy_cloud(KNOWN_PLANE_POINTS)
    _, inliers = so3d.segment_plane(pcd, 0.01, 3, 10, 1, seed=0)
    selected = np.asarray(pcd.select_by_index(inliers).points)
    np.testing.assert_array_equal(selected, KNOWN_PLANE_POINTS)
    for probability in (0, -1, 1.5):
        with pytest.raises(RuntimeError):
            pcd.segment_plane(0.01, 3, 10, probability)
        with pytest.raises(ValueError, match="probability"):
            so3d.segment_plane(pcd, 0.01, 3, 10, probability)


@needs_fragment
def test_segment_plane_deterministic(fragment):
    """``TEST(PointCloud, SegmentPlaneDeterministic)``: after ``utility::random::Seed``
    the same call gives the same plane and the same inliers.

    Ported from the issue's description of the upstream test (the stored
    copies of the upstream file predate it): the global seed is set before
    each of two calls without a ``seed`` argument.
    """
    runs = []
    for _ in range(2):
        o3d.utility.random.seed(0)
        runs.append(so3d.segment_plane(fragment, 0.01, 3, 1000))
    np.testing.assert_allclose(runs[0][0], FRAGMENT_PLANE, atol=0.1)
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    # Open3D behaves the same way on the same cloud.
    refs = []
    for _ in range(2):
        o3d.utility.random.seed(0)
        refs.append(fragment.segment_plane(0.01, 3, 1000))
    np.testing.assert_array_equal(refs[0][0], refs[1][0])
    assert refs[0][1] == refs[1][1]


def test_global_seed_is_followed_and_advanced_like_open3d():
    """The other half of following Open3D's global seed: the seed's value
    matters, each call advances Open3D's engine as an Open3D call does, and
    an explicit ``seed`` ignores the global one."""
    # No plane at all: the answer depends on which samples are drawn.
    pts = np.random.default_rng(3).uniform(-1, 1, (500, 3))
    pcd = legacy_cloud(pts)
    mesh = o3d.geometry.TriangleMesh.create_box()

    def after(seed_value):
        o3d.utility.random.seed(seed_value)
        plane = so3d.segment_plane(pcd, 0.05, n_hypotheses=20)[0]
        return plane, np.asarray(mesh.sample_points_uniformly(4).points)

    (a, draw_a), (b, _), (c, _) = after(7), after(7), after(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    o3d.utility.random.seed(7)
    fresh = np.asarray(mesh.sample_points_uniformly(4).points)
    assert not np.array_equal(draw_a, fresh)  # our call consumed Open3D's engine
    o3d.utility.random.seed(1)
    d = so3d.segment_plane(pcd, 0.05, seed=5, n_hypotheses=20)[0]
    o3d.utility.random.seed(2)
    e = so3d.segment_plane(pcd, 0.05, seed=5, n_hypotheses=20)[0]
    np.testing.assert_array_equal(d, e)


# --------------------------------------------------------------------------
# cpp/tests/t/geometry/PointCloud.cpp (tensor clouds, CPU:0)
# --------------------------------------------------------------------------


@needs_fragment
def test_tensor_segment_plane(fragment):
    """``TEST_P(PointCloudPermuteDevices, SegmentPlane)``: the tensor cloud of fragment.pcd.

    The tensor API returns a Float64 (4,) tensor and Int64 indices on the
    cloud's device; both must match that layout, and the plane upstream's.
    """
    pcd = o3d.t.geometry.PointCloud.from_legacy(fragment, o3d.core.float64)
    o3d.utility.random.seed(0)
    ref, ref_inliers = pcd.segment_plane(0.01, 3, 1000)
    model, inliers = so3d.segment_plane(pcd, 0.01, 3, 1000, seed=0)
    for ours, theirs in ((model, ref), (inliers, ref_inliers)):
        assert type(ours) is type(theirs)
        assert ours.dtype == theirs.dtype and ours.device == theirs.device
    assert tuple(model.shape) == (4,) and inliers.ndim == 1
    np.testing.assert_allclose(model.numpy(), FRAGMENT_PLANE, atol=0.1)
    np.testing.assert_allclose(ref.numpy(), FRAGMENT_PLANE, atol=0.1)
    # A float32 tensor cloud (Open3D's default dtype) gives the same plane.
    pcd32 = o3d.t.geometry.PointCloud.from_legacy(fragment)
    model32, _ = so3d.segment_plane(pcd32, 0.01, 3, 1000, seed=0)
    np.testing.assert_allclose(model32.numpy(), FRAGMENT_PLANE, atol=0.1)


@pytest.mark.parametrize("ransac_n", [3, 4])
def test_tensor_segment_plane_known_plane(ransac_n):
    """``TEST_P(PointCloudPermuteDevices, SegmentPlaneKnownPlane)``: every point is an inlier."""
    pcd = tensor_cloud(KNOWN_PLANE_POINTS)
    model, inliers = so3d.segment_plane(pcd, 0.01, ransac_n, 10, seed=0)
    selected = pcd.select_by_index(inliers).point.positions.numpy()
    np.testing.assert_array_equal(selected, KNOWN_PLANE_POINTS)
    o3d.utility.random.seed(0)
    ref, ref_inliers = pcd.segment_plane(0.01, ransac_n, 10)
    np.testing.assert_array_equal(inliers.numpy(), ref_inliers.numpy())
    np.testing.assert_allclose(model.numpy(), ref.numpy(), atol=1e-9)


def test_tensor_segment_plane_special_case():
    """``TEST_P(PointCloudPermuteDevices, SegmentPlaneSpecialCase)``: probability 1 is valid,
    0, -1 and 1.5 raise."""
    pcd = tensor_cloud(KNOWN_PLANE_POINTS)
    _, inliers = so3d.segment_plane(pcd, 0.01, 3, 10, 1, seed=0)
    np.testing.assert_array_equal(np.sort(inliers.numpy()), np.arange(5))
    for probability in (0, -1, 1.5):
        with pytest.raises(RuntimeError):
            pcd.segment_plane(0.01, 3, 10, probability)
        with pytest.raises(ValueError, match="probability"):
            so3d.segment_plane(pcd, 0.01, 3, 10, probability)


@needs_fragment
def test_tensor_segment_plane_deterministic(fragment):
    """``TEST_P(PointCloudPermuteDevices, SegmentPlaneDeterministic)``: the global seed, twice."""
    pcd = o3d.t.geometry.PointCloud.from_legacy(fragment)
    runs = []
    for _ in range(2):
        o3d.utility.random.seed(0)
        runs.append(so3d.segment_plane(pcd, 0.01, 3, 1000))
    np.testing.assert_array_equal(runs[0][0].numpy(), runs[1][0].numpy())
    np.testing.assert_array_equal(runs[0][1].numpy(), runs[1][1].numpy())


# --------------------------------------------------------------------------
# The sign rule itself, against Open3D on clouds where it is not the
# largest component
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_plane_sign_is_open3ds_on_exact_planes(seed):
    """On exact planes both return the same plane, so the coefficients must match with sign.

    Normals are drawn with two components of nearly equal magnitude (and
    random signs), where a "largest component positive" shortcut and
    Open3D's scatter-minor rule may disagree.
    """
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.5, 1.0)
    normal = np.array([a, a * rng.uniform(0.97, 1.03), rng.uniform(-0.3, 0.3)])
    normal *= rng.choice([-1.0, 1.0], 3)
    normal /= np.linalg.norm(normal)
    u = np.cross(normal, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    st = rng.uniform(-1, 1, (300, 2)) * rng.uniform(0.5, 2.0, 2)
    pts = st[:, :1] * u + st[:, 1:] * v + rng.normal(0, 1, 3) - 0.4 * normal
    pcd = legacy_cloud(pts)
    o3d.utility.random.seed(seed)
    ref, ref_inliers = pcd.segment_plane(0.01, 3, 100)
    model, inliers = so3d.segment_plane(pcd, 0.01, 3, 100, seed=seed)
    assert inliers == ref_inliers == list(range(300))
    np.testing.assert_allclose(model, ref, atol=1e-7)
