"""Find the floor and the other planes of a real point cloud with SCGP.
====================================================================

The cloud is the Middlebury 2014 *Motorcycle* stereo pair that scikit-image
ships, back-projected to 3D (`scgp_robust.datasets.motorcycle_point_cloud`).
`scgp_robust.open3d.segment_planes` is called exactly like Open3D's
``PointCloud.segment_plane``, and the result is drawn with matplotlib.

Usage::

    python examples/open3d_planes.py [--out DIR] [--threshold 0.02]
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

from scgp_robust.datasets import motorcycle_point_cloud  # noqa: E402
from scgp_robust.open3d import segment_plane, segment_planes  # noqa: E402

PLANE_COLOURS = np.array(
    [[0.90, 0.10, 0.10], [0.10, 0.45, 0.90], [0.10, 0.70, 0.20], [0.95, 0.60, 0.05],
     [0.60, 0.20, 0.80], [0.00, 0.70, 0.70]]
)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out"))
    parser.add_argument("--threshold", type=float, default=0.02, help="distance threshold (m)")
    parser.add_argument("--stride", type=int, default=2, help="pixel stride of the cloud")
    parser.add_argument("--max-planes", type=int, default=5)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    points, colors = motorcycle_point_cloud(stride=args.stride)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.colors = o3d.utility.Vector3dVector(colors)
    print(f"Motorcycle cloud: {len(points)} points")

    # The floor, as PointCloud.segment_plane would return it ...
    t0 = time.perf_counter()
    floor, floor_inliers = segment_plane(pcd, args.threshold, 3, 1000, seed=0)
    t_scgp = time.perf_counter() - t0
    o3d.utility.random.seed(0)
    t0 = time.perf_counter()
    ref, ref_inliers = pcd.segment_plane(args.threshold, 3, 1000)
    t_o3d = time.perf_counter() - t0
    a, b = set(floor_inliers), set(ref_inliers)
    print(f"floor: {np.round(floor, 4)} with {len(floor_inliers)} inliers in {t_scgp:.3f} s")
    print(f"Open3D: {np.round(ref, 4)} with {len(ref_inliers)} inliers in {t_o3d:.3f} s; "
          f"IoU {len(a & b) / len(a | b):.3f}")

    # ... and then the other planes, each removed before the next.
    t0 = time.perf_counter()
    planes = segment_planes(pcd, args.threshold, max_planes=args.max_planes, seed=0)
    print(f"{len(planes)} planes in {time.perf_counter() - t0:.2f} s")
    labels = np.full(len(points), -1)
    for i, (model, inliers) in enumerate(planes):
        labels[inliers] = i
        print(f"  plane {i}: {np.round(model, 3)}  {len(inliers)} points")

    # Pictures: the coloured cloud and the planes, seen from the camera
    # (x right, y down) and from the side.
    shown = labels >= 0
    plane_rgb = colors * 0.35 + 0.65
    plane_rgb[shown] = PLANE_COLOURS[labels[shown] % len(PLANE_COLOURS)]
    fig, axes = plt.subplots(1, 3, figsize=(18, 5.5))
    axes[0].scatter(points[:, 0], -points[:, 1], c=colors, s=0.3, linewidths=0)
    axes[0].set_title("Motorcycle cloud (camera view)")
    axes[1].scatter(points[:, 0], -points[:, 1], c=plane_rgb, s=0.3, linewidths=0)
    axes[1].set_title(f"{len(planes)} planes by SCGP (floor in red)")
    axes[2].scatter(points[:, 2], -points[:, 1], c=plane_rgb, s=0.3, linewidths=0)
    axes[2].set_title("side view (z forward, up)")
    for ax in axes[:2]:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("−y (m)")
        ax.set_aspect("equal")
    axes[2].set_xlabel("z (m)")
    axes[2].set_ylabel("−y (m)")
    axes[2].set_aspect("equal")
    fig.tight_layout()
    path = args.out / "open3d_planes.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
