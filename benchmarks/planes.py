"""Benchmark: plane segmentation, SCGP against Open3D's ``PointCloud.segment_plane``.

* Synthetic: 10 000 points, one plane with Gaussian noise σ = 0.01 through
  the unit cube, uniform outliers (30 / 60 / 90 %) in the cube; threshold
  2.5 σ for every method.
* Real: the Motorcycle cloud (Middlebury 2014 via scikit-image); the floor
  found by each method and the IoU of the inlier sets.
* Scaling: 10⁵ and 10⁶ synthetic points (time, and peak traced memory in
  a separate run so that tracing does not slow the timed one).

Methods: ``open3d`` (``segment_plane(2.5σ, 3, 1000)``), ``open3d+refit``
(its inliers refit by least squares, reselected by distance and refit until
stable) and ``scgp_robust`` (`scgp_robust.open3d.segment_plane`). Success:
normal error < 2°. Medians over seeded runs. Usage::

    python benchmarks/planes.py [--quick] [--trials N] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import open3d as o3d  # noqa: E402

from scgp_robust import open3d as so3d  # noqa: E402
from scgp_robust.datasets import motorcycle_point_cloud  # noqa: E402
from scgp_robust.models import get_model  # noqa: E402

SIGMA = 0.01
THRESHOLD = 2.5 * SIGMA
PLANE = get_model("plane")


def synthetic(n, outliers, seed):
    rng = np.random.default_rng(seed)
    n_in = int(round(n * (1 - outliers)))
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    ab = rng.uniform(-0.5, 0.5, (n_in, 2))
    plane = 0.5 + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(0, SIGMA, (n_in, 1)) * normal
    pts = np.vstack([plane, rng.uniform(0, 1, (n - n_in, 3))])
    truth = np.zeros(n, dtype=bool)
    truth[:n_in] = True
    return pts, normal, truth


def ls_refit(model, points, threshold, rounds=20):
    """Least-squares refit on the inliers, reselect by distance, until stable."""
    mask = np.abs(points @ model[:3] + model[3]) < threshold
    for _ in range(rounds):
        if mask.sum() < 3:
            break
        new = PLANE.fit(points[mask])
        if new is None:
            break
        new_mask = PLANE.residuals(new, points) < threshold
        if new_mask.sum() < mask.sum():
            break
        model, done = new, np.array_equal(new_mask, mask)
        mask = new_mask
        if done:
            break
    return np.asarray(model), np.flatnonzero(mask)


def angle(a, b):
    c = abs(a[:3] @ b[:3]) / np.linalg.norm(a[:3]) / np.linalg.norm(b[:3])
    return float(np.degrees(np.arccos(min(1.0, c))))


def methods(pcd, points, threshold, seed):
    """(name, plane, inlier indices, seconds) for the three methods."""
    o3d.utility.random.seed(seed)
    t0 = time.perf_counter()
    m, inl = pcd.segment_plane(threshold, 3, 1000)
    t_o3d = time.perf_counter() - t0
    t0 = time.perf_counter()
    m_r, inl_r = ls_refit(np.asarray(m), points, threshold)
    t_ref = t_o3d + time.perf_counter() - t0
    t0 = time.perf_counter()
    m_s, inl_s = so3d.segment_plane(pcd, threshold, 3, 1000, seed=seed)
    t_s = time.perf_counter() - t0
    return [("open3d", np.asarray(m), np.asarray(inl), t_o3d),
            ("open3d+refit", m_r, inl_r, t_ref),
            ("scgp_robust", m_s, np.asarray(inl_s), t_s)]


def run_synthetic(trials):
    rows = []
    for outliers in (0.3, 0.6, 0.9):
        acc = {}
        for trial in range(trials):
            seed = 100 * trial + int(outliers * 10)
            pts, normal, truth = synthetic(10_000, outliers, seed)
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            for name, m, inl, dt in methods(pcd, pts, THRESHOLD, seed):
                found = np.zeros(len(pts), dtype=bool)
                found[inl.astype(np.int64)] = True
                tp = np.count_nonzero(found & truth)
                a = acc.setdefault(name, {"err": [], "prec": [], "rec": [], "time": []})
                a["err"].append(angle(m, normal))
                a["prec"].append(tp / max(1, found.sum()))
                a["rec"].append(tp / truth.sum())
                a["time"].append(dt)
        t_ref = np.median(acc["open3d"]["time"])
        for name, a in acc.items():
            err = np.array(a["err"])
            rows.append((outliers, name, err.mean(), np.median(err), np.mean(err < 2.0),
                         np.median(a["prec"]), np.median(a["rec"]), np.median(a["time"]),
                         np.median(a["time"]) / t_ref))
        print(f"  done synthetic {outliers:.0%}", file=sys.stderr)
    return rows


def run_real(trials, thresholds=(0.01, 0.02)):
    points, _ = motorcycle_point_cloud(stride=2)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    rows = []
    for thr in thresholds:
        acc = {}
        for trial in range(trials):
            res = methods(pcd, points, thr, seed=trial)
            ref = set(res[0][2].tolist())
            for name, m, inl, dt in res:
                s = set(inl.tolist())
                a = acc.setdefault(name, {"iou": [], "n": [], "time": [], "err": []})
                a["iou"].append(len(s & ref) / max(1, len(s | ref)))
                a["n"].append(len(s))
                a["time"].append(dt)
                a["err"].append(angle(m, res[0][1]))
        t_ref = np.median(acc["open3d"]["time"])
        for name, a in acc.items():
            rows.append((thr, name, np.median(a["n"]), np.median(a["iou"]), np.median(a["err"]),
                         np.median(a["time"]), np.median(a["time"]) / t_ref))
        print(f"  done real {thr}", file=sys.stderr)
    return rows, len(points)


def run_scaling(sizes=(100_000, 1_000_000)):
    rows = []
    for n in sizes:
        pts, normal, _ = synthetic(n, 0.6, seed=1)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        o3d.utility.random.seed(0)
        t0 = time.perf_counter()
        m_o, _ = pcd.segment_plane(THRESHOLD, 3, 1000)
        t_o = time.perf_counter() - t0
        t0 = time.perf_counter()
        m_s, _ = so3d.segment_plane(pts, THRESHOLD, seed=0)
        t_s = time.perf_counter() - t0
        tracemalloc.start()
        so3d.segment_plane(pts, THRESHOLD, seed=0)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        rows.append((n, t_o, angle(m_o, normal), t_s, angle(m_s, normal), peak))
        print(f"  done scaling {n}", file=sys.stderr)
    return rows


def to_markdown(syn, real, n_real, scaling, trials):
    out = [
        f"### Synthetic planes (10 000 points, σ = {SIGMA}, threshold 2.5σ, {trials} seeded runs)",
        "",
        "| outliers | method | mean normal err (°) | median normal err (°) | success (<2°) "
        "| precision | recall | median time (ms) | time / open3d |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for o, name, mean, med, ok, p, r, t, ratio in syn:
        out.append(f"| {o:.0%} | {name} | {mean:.3f} | {med:.3f} | {ok:.2f} | {p:.3f} | {r:.3f} "
                   f"| {t * 1000:.1f} | {ratio:.2f} |")
    out += [
        "",
        f"### Motorcycle cloud ({n_real} points): the floor",
        "",
        "| threshold (m) | method | inliers | IoU with open3d | angle to open3d's normal (°) "
        "| median time (ms) | time / open3d |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for thr, name, n, iou, err, t, ratio in real:
        out.append(f"| {thr} | {name} | {n:.0f} | {iou:.3f} | {err:.3f} | {t * 1000:.1f} "
                   f"| {ratio:.2f} |")
    out += [
        "",
        "### Scaling (60 % outliers)",
        "",
        "| points | open3d time (s) | open3d err (°) | scgp_robust time (s) | scgp_robust err (°) "
        "| scgp_robust peak traced memory (MB) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for n, t_o, e_o, t_s, e_s, peak in scaling:
        out.append(f"| {n} | {t_o:.2f} | {e_o:.3f} | {t_s:.2f} | {e_s:.3f} | {peak / 1e6:.0f} |")
    return "\n".join(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=None, help="runs per setting (10)")
    parser.add_argument("--quick", action="store_true", help="3 runs per setting")
    parser.add_argument("--out", type=Path, default=None, help="also write the tables here")
    args = parser.parse_args(argv)
    trials = args.trials or (3 if args.quick else 10)
    syn = run_synthetic(trials)
    real, n_real = run_real(max(1, trials // 2))
    scaling = run_scaling()
    table = to_markdown(syn, real, n_real, scaling, trials)
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
