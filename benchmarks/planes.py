"""Benchmark: plane segmentation, SCGP against Open3D's ``PointCloud.segment_plane``.

* Synthetic: 10 000 points, one plane with Gaussian noise σ = 0.01 through
  the unit cube, uniform outliers (30 / 60 / 90 %) in the cube; threshold
  2.5 σ for every method.
* Real: the Motorcycle cloud (Middlebury 2014 via scikit-image); the floor
  found by each method and the IoU of the inlier sets with Open3D's, seed
  by seed, with Open3D's own answers for other seeds (its row), and with a
  converged Open3D (10⁴ iterations, no early stop).
* Scaling: 10⁵ and 10⁶ synthetic points (time, and peak traced memory in
  a separate run so that tracing does not slow the timed one).

Methods: ``open3d`` (``segment_plane(2.5σ, 3, 1000)``), ``open3d+refit``
(its inliers refit by least squares, reselected by distance and refit until
stable) and ``scgp_robust`` (`scgp_robust.open3d.segment_plane`). Success:
normal error < 2°. Medians over seeded runs; each time is the fastest of
`REPEATS` calls on the same input. Usage::

    python benchmarks/planes.py [--quick] [--trials N] [--out FILE]
    python benchmarks/planes.py --stability   # Open3D's floor across seeds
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
#: Timed calls per method and trial; the fastest is kept.
REPEATS = 3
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


def _fastest(fn, repeats):
    """(first result, fastest of ``repeats`` timed calls): the machine is shared."""
    result, best = None, np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        result = out if result is None else result
    return result, best


def methods(pcd, points, threshold, seed, repeats=REPEATS):
    """(name, plane, inlier indices, seconds) for the three methods.

    Each method is timed ``repeats`` times on the same input (Open3D
    reseeded each time) and the fastest time is kept, for both libraries
    alike; the answer is the first call's.
    """
    def run_o3d():
        o3d.utility.random.seed(seed)
        return pcd.segment_plane(threshold, 3, 1000)

    (m, inl), t_o3d = _fastest(run_o3d, repeats)
    (m_r, inl_r), t_fit = _fastest(lambda: ls_refit(np.asarray(m), points, threshold), repeats)
    t_ref = t_o3d + t_fit
    (m_s, inl_s), t_s = _fastest(
        lambda: so3d.segment_plane(pcd, threshold, 3, 1000, seed=seed), repeats
    )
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


def iou(a, b):
    return len(a & b) / max(1, len(a | b))


def run_real(trials, thresholds=(0.01, 0.02), ref_iterations=10_000, ref_seeds=2):
    """The floor of the Motorcycle cloud: IoU with Open3D run by run, and with a converged Open3D.

    Open3D's own answer varies with its seed at 1000 iterations; its row
    reports the IoU between runs with different seeds (all pairs). The
    reference "open3d 10⁴" is Open3D with ``ref_iterations`` iterations and
    no early stop (``probability=1``), whose answers agree across seeds.
    """
    points, _ = motorcycle_point_cloud(stride=2)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    rows = []
    for thr in thresholds:
        refs = []
        for s in range(ref_seeds):
            o3d.utility.random.seed(1000 + s)
            m, inl = pcd.segment_plane(thr, 3, ref_iterations, 1.0)
            refs.append(set(inl))
        acc = {}
        runs = [methods(pcd, points, thr, seed=trial) for trial in range(trials)]
        o3d_sets = [set(r[0][2].tolist()) for r in runs]
        for trial, res in enumerate(runs):
            ref = o3d_sets[trial]
            for name, m, inl, dt in res:
                s = set(inl.tolist())
                a = acc.setdefault(name, {"iou": [], "n": [], "time": [], "err": [], "conv": []})
                if name == "open3d":
                    a["iou"] += [iou(s, o) for k, o in enumerate(o3d_sets) if k > trial]
                else:
                    a["iou"].append(iou(s, ref))
                a["conv"] += [iou(s, r) for r in refs]
                a["n"].append(len(s))
                a["time"].append(dt)
                a["err"].append(angle(m, res[0][1]))
        t_ref = np.median(acc["open3d"]["time"])
        for name, a in acc.items():
            rows.append((thr, name, np.median(a["n"]), np.median(a["iou"]), np.min(a["iou"]),
                         np.median(a["conv"]), np.median(a["err"]), np.median(a["time"]),
                         np.median(a["time"]) / t_ref))
        print(f"  done real {thr}", file=sys.stderr)
    return rows, len(points)


def run_stability(seeds=8, iterations=(1000, 10_000), thresholds=(0.01, 0.02)):
    """How much Open3D's floor varies with its seed, and where scgp_robust's lies.

    For each threshold and iteration count (no early stop beyond 1000:
    ``probability=1``), Open3D runs with ``seeds`` seeds; the rows give the
    pairwise IoU of its inlier sets and the IoU of scgp_robust's floor (by
    default, and with Open3D's objective, ``maximize_consensus=True``) with
    each of them.
    """
    points, _ = motorcycle_point_cloud(stride=2)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    rows = []
    for thr in thresholds:
        ours = {
            "scgp_robust": set(so3d.segment_plane(points, thr, seed=0)[1]),
            "scgp_robust, maximize_consensus=True": set(
                so3d.segment_plane(points, thr, seed=0, maximize_consensus=True)[1]
            ),
        }
        for iters in iterations:
            sets = []
            for s in range(seeds):
                o3d.utility.random.seed(s)
                _, inl = pcd.segment_plane(thr, 3, iters, 0.99999999 if iters <= 1000 else 1.0)
                sets.append(set(inl))
            pair = [iou(a, b) for k, a in enumerate(sets) for b in sets[k + 1:]]
            counts = [len(a) for a in sets]
            rows.append((thr, iters, "open3d (other seeds)", np.median(pair), np.min(pair),
                         min(counts), max(counts)))
            for name, s in ours.items():
                v = [iou(s, a) for a in sets]
                rows.append((thr, iters, name, np.median(v), np.min(v), len(s), len(s)))
        print(f"  done stability {thr}", file=sys.stderr)
    return rows


def stability_markdown(rows, seeds):
    out = [
        f"### Open3D's floor across {seeds} seeds (Motorcycle cloud)",
        "",
        "| threshold (m) | open3d iterations | compared | IoU median | IoU min | inliers |",
        "|---:|---:|---|---:|---:|---:|",
    ]
    for thr, iters, name, med, lo, n0, n1 in rows:
        n = f"{n0}" if n0 == n1 else f"{n0}–{n1}"
        out.append(f"| {thr} | {iters} | {name} | {med:.3f} | {lo:.3f} | {n} |")
    return "\n".join(out)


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
        f"### Motorcycle cloud ({n_real} points): the floor, {trials} Open3D seeds",
        "",
        "| threshold (m) | method | inliers | IoU with open3d (median) | IoU with open3d (min) "
        "| IoU with open3d 10⁴ it. | angle to open3d's normal (°) | median time (ms) "
        "| time / open3d |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for thr, name, n, iou_med, iou_min, conv, err, t, ratio in real:
        out.append(f"| {thr} | {name} | {n:.0f} | {iou_med:.3f} | {iou_min:.3f} | {conv:.3f} "
                   f"| {err:.3f} | {t * 1000:.1f} | {ratio:.2f} |")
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
    parser.add_argument("--stability", action="store_true",
                        help="only the Open3D seed-stability table (about 2 minutes)")
    args = parser.parse_args(argv)
    trials = args.trials or (3 if args.quick else 10)
    if args.stability:
        table = stability_markdown(run_stability(), 8)
        print(table)
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(table + "\n")
        return
    syn = run_synthetic(trials)
    real, n_real = run_real(trials)
    scaling = run_scaling()
    table = to_markdown(syn, real, n_real, scaling, trials)
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
