"""Benchmark: real scans (PCL's test clouds), SCGP against Open3D.

Planes: every cloud of the data folder's README at its thresholds (the
"typical thresholds" column ``a-b cm`` gives ``a``, ``2a`` and ``b``), 10
seeds each, `scgp_robust.open3d.segment_plane` and Open3D's
``segment_plane(t, 3, 1000)`` against the reference: Open3D's
``segment_plane(t, 3, 20000, probability=1.0)`` (no early stop; of two
seeds, the one with more inliers). Columns: inliers, IoU with the
reference (median, min), seeds on the reference plane (IoU >= 0.8: the
two converged reference runs agree to 0.85 at 5 cm on office1, and a
neighbouring slice or another wall has IoU near 0), seed-to-seed
stability (median pairwise IoU), RMS distance of the inliers to the
returned plane, median time and its ratio to Open3D's (same process).

Registration: both pairs of the README, base, with the source rotated by a
random 90-180° about its centre, and at twice the voxel size; FPFH as in
Open3D's global-registration tutorial (normals at 2 voxels, FPFH at 5,
``max_correspondence_distance`` 1.5 voxels, mutual filter on) and Open3D's
``registration_ransac_based_on_feature_matching`` with the tutorial's
checkers and ``RANSACConvergenceCriteria(100000, 0.999)``. Success: rotation
error < 5° and translation error < 2 voxels (of the variant) to the
reference transform.

The references take minutes (20 000 iterations over 250 000 points); they
are cached under ``$XDG_CACHE_HOME/scgp_robust/real_clouds`` (default
``~/.cache``), keyed by file, size, threshold and iterations. Usage::

    python benchmarks/real_clouds.py [DATA] [--quick] [--seeds N] [--out FILE]
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import open3d as o3d  # noqa: E402

from scgp_robust import open3d as so3d  # noqa: E402

reg = o3d.pipelines.registration
DEFAULT_DATA = ROOT / ".." / "shared" / "data" / "real-clouds"
REF_ITERATIONS = 20_000
ON_PLANE_IOU = 0.8
#: Registration pairs: (name, source, target, reference transform, voxel).
PAIRS = (
    ("bun0 -> bun4", "bun0.pcd", "bun4.pcd", "bun0_to_bun4.txt", 0.005),
    (
        "Kinect frames",
        "frame_20121214T142255.814212.pcd",
        "frame_20121214T142256.068683.pcd",
        "frame0_to_frame1.txt",
        0.02,
    ),
)


def plane_clouds(data: Path) -> list[tuple[str, tuple[float, ...]]]:
    """(file, thresholds in m) of every README row whose thresholds are ``a-b cm``."""
    out = []
    for line in (data / "README.md").read_text().splitlines():
        m = re.match(r"\|\s*`([^`]+\.pcd)`.*\|\s*([\d.]+)\s*-\s*([\d.]+)\s*cm\s*\|\s*$", line)
        if m:
            a, b = float(m.group(2)) / 100, float(m.group(3)) / 100
            out.append((m.group(1), tuple(sorted({a, round(2 * a, 6), b}))))
    return out


def read(path: Path):
    return o3d.io.read_point_cloud(str(path), remove_nan_points=True, remove_infinite_points=True)


def reference(path: Path, pcd, t: float, iterations: int) -> np.ndarray:
    """Inlier indices of Open3D's converged plane (cached: it takes minutes)."""
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    cache = cache / "scgp_robust" / "real_clouds"
    key = f"{path.name}-{path.stat().st_size}-{len(pcd.points)}-{t:g}-{iterations}.npy"
    if (cache / key).is_file():
        return np.load(cache / key)
    best = None
    for s in range(2):
        o3d.utility.random.seed(1000 + s)
        _, inl = pcd.segment_plane(t, 3, iterations, 1.0)
        if best is None or len(inl) > len(best):
            best = np.asarray(inl, dtype=np.int64)
    cache.mkdir(parents=True, exist_ok=True)
    np.save(cache / key, best)
    return best


def iou(a: np.ndarray, b: np.ndarray, n: int) -> float:
    ma = np.zeros(n, dtype=bool)
    mb = np.zeros(n, dtype=bool)
    ma[a] = True
    mb[b] = True
    return np.count_nonzero(ma & mb) / max(1, np.count_nonzero(ma | mb))


def rms(points: np.ndarray, plane: np.ndarray, inliers: np.ndarray) -> float:
    d = points[inliers] @ plane[:3] + plane[3]
    return float(np.sqrt(np.mean(d**2))) if len(d) else float("nan")


def run_planes(data: Path, seeds: int, ref_iterations: int) -> list[tuple]:
    rows = []
    for name, thresholds in plane_clouds(data):
        pcd = read(data / name)
        points = np.asarray(pcd.points)
        n = len(points)
        for t in thresholds:
            ref = reference(data / name, pcd, t, ref_iterations)
            acc: dict[str, dict[str, list]] = {}
            for s in range(seeds):
                o3d.utility.random.seed(s)
                t0 = time.perf_counter()
                m_o, inl_o = pcd.segment_plane(t, 3, 1000)
                t1 = time.perf_counter()
                m_s, inl_s = so3d.segment_plane(pcd, t, 3, 1000, seed=s)
                t2 = time.perf_counter()
                for key, m, inl, dt in (
                    ("open3d", np.asarray(m_o), np.asarray(inl_o), t1 - t0),
                    ("scgp_robust", np.asarray(m_s), np.asarray(inl_s, dtype=np.int64), t2 - t1),
                ):
                    a = acc.setdefault(key, {"inl": [], "iou": [], "rms": [], "time": []})
                    a["inl"].append(inl)
                    a["iou"].append(iou(inl, ref, n))
                    a["rms"].append(rms(points, m, inl))
                    a["time"].append(dt)
            t_o3d = np.median(acc["open3d"]["time"])
            for key, a in acc.items():
                sets = a["inl"]
                pair = [iou(x, y, n) for i, x in enumerate(sets) for y in sets[i + 1 :]]
                rows.append((
                    name, t, key, len(ref), np.median([len(x) for x in sets]),
                    np.median(a["iou"]), np.min(a["iou"]),
                    int(np.sum(np.array(a["iou"]) >= ON_PLANE_IOU)), seeds,
                    np.median(pair) if pair else 1.0, np.median(a["rms"]),
                    np.median(a["time"]), np.median(a["time"]) / t_o3d,
                ))
            print(f"  done {name} at {t} m", file=sys.stderr)
    return rows


def features(pcd, voxel: float):
    down = pcd.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    fpfh = reg.compute_fpfh_feature(
        down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    )
    return down, fpfh


def errors(T: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    c = (np.trace(T[:3, :3].T @ ref[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1)))), float(
        np.linalg.norm(T[:3, 3] - ref[:3, 3])
    )


def run_registration(data: Path, seeds: int) -> list[tuple]:
    rows = []
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    for name, a, b, tf, voxel in PAIRS:
        src0, tgt = read(data / a), read(data / b)
        T_ref = np.loadtxt(data / tf)
        for variant in ("base", "rotated 90-180°", "2x voxel"):
            v = 2 * voxel if variant == "2x voxel" else voxel
            thr = 1.5 * v
            tgt_down, tgt_f = features(tgt, v)
            acc: dict[str, dict[str, list]] = {}
            for s in range(seeds):
                src = o3d.geometry.PointCloud(src0)
                T_pre = np.eye(4)
                if variant.startswith("rotated"):
                    r = np.random.default_rng(s)
                    axis = r.normal(size=3)
                    axis /= np.linalg.norm(axis)
                    angle = np.radians(r.uniform(90, 180))
                    T_pre[:3, :3] = o3d.geometry.get_rotation_matrix_from_axis_angle(axis * angle)
                    c = src.get_center()
                    T_pre[:3, 3] = c - T_pre[:3, :3] @ c
                    src.transform(T_pre)
                truth = T_ref @ np.linalg.inv(T_pre)
                src_down, src_f = features(src, v)
                o3d.utility.random.seed(s)
                t0 = time.perf_counter()
                r_o = reg.registration_ransac_based_on_feature_matching(
                    src_down, tgt_down, src_f, tgt_f, True, thr,
                    reg.TransformationEstimationPointToPoint(False), 3,
                    [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                     reg.CorrespondenceCheckerBasedOnDistance(thr)],
                    reg.RANSACConvergenceCriteria(100000, 0.999),
                )
                t1 = time.perf_counter()
                r_s = so3d.registration_based_on_feature_matching(
                    src_down, tgt_down, src_f, tgt_f, True, thr, seed=s
                )
                t2 = time.perf_counter()
                for key, res, dt in (("open3d", r_o, t1 - t0), ("scgp_robust", r_s, t2 - t1)):
                    e_r, e_t = errors(np.asarray(res.transformation), truth)
                    x = acc.setdefault(key, {"rot": [], "tr": [], "ok": [], "fit": [], "time": []})
                    x["rot"].append(e_r)
                    x["tr"].append(e_t)
                    x["ok"].append(e_r < 5.0 and e_t < 2 * v)
                    x["fit"].append(res.fitness)
                    x["time"].append(dt)
            t_o3d = np.median(acc["open3d"]["time"])
            for key, x in acc.items():
                rows.append((
                    name, variant, key, int(np.sum(x["ok"])), seeds, np.median(x["rot"]),
                    np.median(x["tr"]) * 1000, np.median(x["fit"]), np.median(x["time"]),
                    np.median(x["time"]) / t_o3d,
                ))
            print(f"  done {name} {variant}", file=sys.stderr)
    return rows


def to_markdown(planes: list[tuple], regs: list[tuple], seeds: int, ref_iterations: int) -> str:
    out = [
        f"### Planes on PCL's scans ({seeds} seeds; reference: Open3D, {ref_iterations} "
        "iterations, probability 1)",
        "",
        "| cloud | threshold (m) | method | reference inliers | inliers | IoU with ref. (median) "
        "| IoU (min) | seeds on the ref. plane | seed-to-seed IoU | RMS (mm) | median time (s) "
        "| time / open3d |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, t, key, n_ref, n, i_med, i_min, on, k, stab, r, dt, ratio in planes:
        out.append(
            f"| {name} | {t:g} | {key} | {n_ref} | {n:.0f} | {i_med:.3f} | {i_min:.3f} "
            f"| {on}/{k} | {stab:.3f} | {r * 1000:.2f} | {dt:.3f} | {ratio:.2f} |"
        )
    out += [
        "",
        f"### Registration, FPFH + Open3D's tutorial settings ({seeds} seeds)",
        "",
        "| pair | variant | method | success | rotation err. (°, median) "
        "| translation err. (mm, median) | fitness (median) | median time (s) | time / open3d |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, variant, key, ok, k, e_r, e_t, fit, dt, ratio in regs:
        out.append(
            f"| {name} | {variant} | {key} | {ok}/{k} | {e_r:.2f} | {e_t:.1f} | {fit:.3f} "
            f"| {dt:.3f} | {ratio:.2f} |"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--seeds", type=int, default=None, help="seeds per setting (10)")
    parser.add_argument("--quick", action="store_true", help="3 seeds per setting")
    parser.add_argument("--ref-iterations", type=int, default=REF_ITERATIONS)
    parser.add_argument("--planes-only", action="store_true")
    parser.add_argument("--registration-only", action="store_true")
    parser.add_argument("--out", type=Path, default=None, help="also write the tables here")
    args = parser.parse_args(argv)
    seeds = args.seeds or (3 if args.quick else 10)
    planes = [] if args.registration_only else run_planes(args.data, seeds, args.ref_iterations)
    regs = [] if args.planes_only else run_registration(args.data, seeds)
    table = to_markdown(planes, regs, seeds, args.ref_iterations)
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
