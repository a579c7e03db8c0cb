"""Register a moved, noisy copy of a real point cloud from FPFH matches with SCGP.
===============================================================================

The Motorcycle cloud (Middlebury 2014, bundled with scikit-image) is
voxel-downsampled, moved by a known rigid motion, perturbed with noise and
shuffled. FPFH features are matched by nearest neighbour and
`scgp_robust.open3d.registration_based_on_feature_matching` — called like
Open3D's ``registration_ransac_based_on_feature_matching`` — finds the
motion; Open3D's RANSAC runs on the same input for comparison.

Usage::

    python examples/open3d_registration.py [--out DIR] [--voxel 0.03]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from scgp_robust.datasets import motorcycle_point_cloud  # noqa: E402
from scgp_robust.open3d import registration_based_on_feature_matching  # noqa: E402

reg = o3d.pipelines.registration


def errors(T, T_true):
    c = (np.trace(T[:3, :3].T @ T_true[:3, :3]) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1))), np.linalg.norm(T[:3, 3] - T_true[:3, 3])


def fpfh(pcd, voxel):
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    return reg.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(5 * voxel, 100))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out"))
    parser.add_argument("--voxel", type=float, default=0.03, help="voxel size (m)")
    parser.add_argument("--noise", type=float, default=0.003, help="noise σ (m)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)

    points, colors = motorcycle_point_cloud(stride=2)
    full = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    full.colors = o3d.utility.Vector3dVector(colors)
    source = full.voxel_down_sample(args.voxel)

    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_euler("xyz", [25, -40, 30], degrees=True).as_matrix()
    T_true[:3, 3] = [0.6, -0.3, 0.4]
    moved = np.asarray(source.points) @ T_true[:3, :3].T + T_true[:3, 3]
    moved += rng.normal(0, args.noise, moved.shape)
    perm = rng.permutation(len(moved))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(moved[perm]))
    target.colors = o3d.utility.Vector3dVector(np.asarray(source.colors)[perm])
    print(f"source/target: {len(source.points)} points (voxel {args.voxel} m)")

    f_src, f_tgt = fpfh(source, args.voxel), fpfh(target, args.voxel)
    dist = 1.5 * args.voxel

    t0 = time.perf_counter()
    ours = registration_based_on_feature_matching(
        source, target, f_src, f_tgt, True, dist, seed=args.seed
    )
    t_ours = time.perf_counter() - t0
    o3d.utility.random.seed(args.seed)
    t0 = time.perf_counter()
    ref = reg.registration_ransac_based_on_feature_matching(
        source, target, f_src, f_tgt, True, dist,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    t_ref = time.perf_counter() - t0
    for name, res, dt in (("scgp_robust", ours, t_ours), ("Open3D RANSAC", ref, t_ref)):
        rot, tr = errors(np.asarray(res.transformation), T_true)
        print(f"{name:>14}: rotation error {rot:.3f}°, translation error {tr * 1000:.1f} mm, "
              f"fitness {res.fitness:.3f}, {len(res.correspondence_set)} inliers, {dt:.3f} s")

    # Pictures: before and after alignment, side view and camera view.
    src_pts = np.asarray(source.points)
    tgt_pts = np.asarray(target.points)
    T = np.asarray(ours.transformation)
    aligned = src_pts @ T[:3, :3].T + T[:3, 3]
    fig, axes = plt.subplots(1, 3, figsize=(18, 5.5))
    axes[0].scatter(src_pts[:, 0], -src_pts[:, 1], c=np.asarray(source.colors), s=1)
    axes[0].set_title("source (camera view, true colours)")
    for ax, pts, title in ((axes[1], src_pts, "before: source (orange), target (blue)"),
                           (axes[2], aligned, "after SCGP registration")):
        ax.scatter(tgt_pts[:, 0], tgt_pts[:, 2], c="tab:blue", s=1, alpha=0.5, label="target")
        ax.scatter(pts[:, 0], pts[:, 2], c="tab:orange", s=1, alpha=0.5, label="source")
        ax.set_title(title)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal")
    axes[0].set_aspect("equal")
    rot, tr = errors(T, T_true)
    fig.suptitle(f"FPFH + SCGP: rotation error {rot:.2f}°, translation error {tr * 1000:.1f} mm")
    fig.tight_layout()
    path = args.out / "open3d_registration.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
