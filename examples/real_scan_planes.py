"""The dominant plane of real scans (PCL's test clouds), SCGP beside Open3D.
=========================================================================

The pictures of the "Real scans" tables in ``benchmarks/README.md``
(``benchmarks/real_clouds.py`` measures them over 10 seeds): the plane
`scgp_robust.open3d.segment_plane` returns on PCL's stereo table scene
and on its Kinect office scan, next to Open3D's
``PointCloud.segment_plane(t, 3, 1000)`` with the same seed. Inliers are
red, the other points grey, seen from the camera and from above (the
office's depth is quantized in steps of several centimetres: at 1-2 cm
the plane of greatest consensus is one depth slice of the back wall, at
5 cm a plane across the wall's slices).

The clouds are read from ``../shared/data/real-clouds`` next to the
repository (or ``--data``, or the environment variable
``SCGP_REAL_CLOUDS``); without them the example says so and draws
nothing. Usage::

    python examples/real_scan_planes.py [--out DIR] [--data DIR] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402

from scgp_robust.open3d import segment_plane  # noqa: E402

try:
    ROOT = Path(__file__).resolve().parents[1]
except NameError:  # sphinx-gallery runs examples from examples/, without __file__
    ROOT = Path.cwd().resolve().parent
DEFAULT_DATA = Path(
    os.environ.get("SCGP_REAL_CLOUDS", ROOT / ".." / "shared" / "data" / "real-clouds")
)
#: (file, threshold in metres, title): the mug's table at the tutorial's
#: 1 cm, the office at 2 cm (one depth slice) and 5 cm (across slices).
SCENES = (
    ("table_scene_mug_stereo_textured.pcd", 0.01, "table with a mug (stereo), 1 cm"),
    ("office1.pcd", 0.02, "office (Kinect), 2 cm"),
    ("office1.pcd", 0.05, "office (Kinect), 5 cm"),
)
#: Points drawn per panel (a seeded subset: scatter plots of 460 000
#: points take seconds and show nothing more).
SHOWN = 60_000
INLIER, OTHER = np.array([0.85, 0.1, 0.1]), np.array([0.72, 0.72, 0.72])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out"))
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    missing = [f for f, _, _ in SCENES if not (args.data / f).is_file()]
    if missing:
        print(f"PCL's clouds are not in {args.data} ({', '.join(sorted(set(missing)))} "
              "missing): nothing to draw.")
        return
    args.out.mkdir(parents=True, exist_ok=True)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    clouds = {}
    fig, axes = plt.subplots(len(SCENES), 4, figsize=(20, 4.6 * len(SCENES)))
    for row, (name, t, title) in enumerate(SCENES):
        if name not in clouds:
            clouds[name] = o3d.io.read_point_cloud(
                str(args.data / name), remove_nan_points=True, remove_infinite_points=True
            )
        pcd = clouds[name]
        points = np.asarray(pcd.points)
        t0 = time.perf_counter()
        plane, inliers = segment_plane(pcd, t, 3, 1000, seed=args.seed)
        t_ours = time.perf_counter() - t0
        o3d.utility.random.seed(args.seed)
        t0 = time.perf_counter()
        plane_o3d, inliers_o3d = pcd.segment_plane(t, 3, 1000)
        t_o3d = time.perf_counter() - t0
        a, b = set(inliers), set(inliers_o3d)
        print(f"{name} at {t * 100:g} cm: scgp_robust {len(a)} inliers in {t_ours:.2f} s, "
              f"Open3D {len(b)} in {t_o3d:.2f} s, IoU {len(a & b) / max(1, len(a | b)):.3f}")
        shown = np.random.default_rng(0).choice(len(points), min(SHOWN, len(points)),
                                                replace=False)
        for k, (label, idx, model, dt) in enumerate((
            ("scgp_robust", inliers, plane, t_ours),
            ("Open3D, 1000 iterations", inliers_o3d, np.asarray(plane_o3d), t_o3d),
        )):
            mask = np.zeros(len(points), dtype=bool)
            mask[np.asarray(idx, dtype=np.int64)] = True
            rgb = np.where(mask[shown, None], INLIER, OTHER)
            p = points[shown]
            camera, above = axes[row, 2 * k], axes[row, 2 * k + 1]
            camera.scatter(p[:, 0], -p[:, 1], c=rgb, s=0.4, linewidths=0)
            camera.set_title(f"{title}\n{label}: {mask.sum()} inliers, {dt:.2f} s", fontsize=10)
            camera.set_xlabel("x (m)")
            camera.set_ylabel("−y (m)")
            above.scatter(p[:, 0], p[:, 2], c=rgb, s=0.4, linewidths=0)
            above.set_title(f"from above; plane {np.round(model, 3) + 0.0}", fontsize=10)
            above.set_xlabel("x (m)")
            above.set_ylabel("z, depth (m)")
            for ax in (camera, above):
                ax.set_aspect("equal")
    fig.tight_layout()
    path = args.out / "real_scan_planes.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
