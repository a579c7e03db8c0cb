"""Benchmark: rigid registration from correspondences, SCGP against Open3D's RANSAC.

The real Motorcycle cloud (Middlebury 2014 via scikit-image) is moved by a
known random rigid motion, Gaussian noise is added to the target, and K
correspondences are drawn of which a share is replaced by wrong ones (the
target is a random point of the moved cloud). Methods, on identical inputs:

* ``open3d``: ``registration_ransac_based_on_correspondence`` with
  ``CorrespondenceCheckerBasedOnEdgeLength(0.9)``,
  ``CorrespondenceCheckerBasedOnDistance(d)`` and
  ``RANSACConvergenceCriteria(100000, 0.999)``;
* ``open3d+refit``: the same, then inliers reselected by residual and a
  Kabsch refit until the set is stable;
* ``scgp_robust``: `scgp_robust.open3d.registration_based_on_correspondence`.

Success: rotation error < 5° and translation error < 10 cm. Every trial is
seeded. Usage::

    python benchmarks/registration.py [--quick] [--trials N] [--out FILE]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import open3d as o3d  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from scgp_robust import open3d as so3d  # noqa: E402
from scgp_robust.datasets import motorcycle_point_cloud  # noqa: E402
from scgp_robust.models.rigid import Rigid3D, params_to_matrix  # noqa: E402

reg = o3d.pipelines.registration
NOISE = 0.005  # m, per coordinate, on the target
THRESHOLD = 0.02  # m, max_correspondence_distance (4 sigma) for every method


def make_trial(points, k, wrong_share, seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.normal(0.0, 0.5, 3)
    idx = rng.choice(len(points), k, replace=False)
    src = points[idx]
    dst = src @ R.T + t + rng.normal(0.0, NOISE, (k, 3))
    n_wrong = int(round(wrong_share * k))
    wrong = rng.choice(k, n_wrong, replace=False)
    dst[wrong] = points[rng.choice(len(points), n_wrong)] @ R.T + t
    return src, dst, R, t


def errors(T, R, t):
    c = (np.trace(T[:3, :3].T @ R) - 1.0) / 2.0
    rot = float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return rot, float(np.linalg.norm(T[:3, 3] - t))


def kabsch_refit(T, src, dst, threshold, max_rounds=20):
    """Reselect input correspondences by residual under T and refit until stable."""
    model = Rigid3D()
    data = np.hstack([src, dst])
    params = np.concatenate([T[:3, :3].ravel(), T[:3, 3]])
    mask = model.residuals(params, data) <= threshold
    for _ in range(max_rounds):
        if mask.sum() < 3:
            break
        new = model.fit(data[mask])
        if new is None:
            break
        new_mask = model.residuals(new, data) <= threshold
        if new_mask.sum() < mask.sum():
            break
        params, done = new, np.array_equal(new_mask, mask)
        mask = new_mask
        if done:
            break
    return params_to_matrix(params)


def run(trials, ks, shares, seed0=0):
    points, _ = motorcycle_point_cloud(stride=2)
    rows = []
    for k in ks:
        corres = o3d.utility.Vector2iVector(np.repeat(np.arange(k, dtype=np.int32)[:, None], 2, 1))
        for share in shares:
            stats = {m: {"ok": [], "rot": [], "tr": [], "time": []}
                     for m in ("open3d", "open3d+refit", "scgp_robust")}
            for trial in range(trials):
                seed = seed0 + 1000 * trial + k + int(share * 100)
                src, dst, R, t = make_trial(points, k, share, seed)
                s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
                d = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst))
                o3d.utility.random.seed(seed)
                t0 = time.perf_counter()
                res = reg.registration_ransac_based_on_correspondence(
                    s, d, corres, THRESHOLD,
                    reg.TransformationEstimationPointToPoint(False), 3,
                    [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                     reg.CorrespondenceCheckerBasedOnDistance(THRESHOLD)],
                    reg.RANSACConvergenceCriteria(100000, 0.999),
                )
                t_o3d = time.perf_counter() - t0
                t0 = time.perf_counter()
                T_refit = kabsch_refit(np.asarray(res.transformation), src, dst, THRESHOLD)
                t_refit = t_o3d + time.perf_counter() - t0
                t0 = time.perf_counter()
                ours = so3d.registration_based_on_correspondence(
                    s, d, corres, THRESHOLD, seed=seed
                )
                t_ours = time.perf_counter() - t0
                for name, T, dt in (("open3d", np.asarray(res.transformation), t_o3d),
                                    ("open3d+refit", T_refit, t_refit),
                                    ("scgp_robust", np.asarray(ours.transformation), t_ours)):
                    rot, tr = errors(T, R, t)
                    st = stats[name]
                    st["ok"].append(rot < 5.0 and tr < 0.10)
                    st["rot"].append(rot)
                    st["tr"].append(tr)
                    st["time"].append(dt)
            t_ref = float(np.median(stats["open3d"]["time"]))
            for name, st in stats.items():
                t_med = float(np.median(st["time"]))
                rows.append((k, share, name, float(np.mean(st["ok"])), float(np.median(st["rot"])),
                             float(np.median(st["tr"])), t_med, t_med / t_ref))
            print(f"  done K={k} wrong={share:.0%}", file=sys.stderr)
    return rows


def to_markdown(rows, trials):
    lines = [
        f"Registration on the Motorcycle cloud (noise σ = {NOISE * 1000:.0f} mm, "
        f"max_correspondence_distance = {THRESHOLD * 100:.0f} cm, {trials} seeded trials per row; "
        f"{platform.processor() or platform.machine()}, Open3D {o3d.__version__}).",
        "",
        "| K | wrong | method | success | median rot. err (°) | median transl. err (mm) "
        "| median time (ms) | time / open3d |",
        "|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    for k, share, name, ok, rot, tr, t_med, ratio in rows:
        lines.append(f"| {k} | {share:.0%} | {name} | {ok:.2f} | {rot:.3f} | {tr * 1000:.2f} "
                     f"| {t_med * 1000:.1f} | {ratio:.2f} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=None, help="trials per setting (10)")
    parser.add_argument("--quick", action="store_true", help="3 trials per setting")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args(argv)
    trials = args.trials or (3 if args.quick else 10)
    rows = run(trials, ks=(1000, 5000), shares=(0.5, 0.8, 0.95, 0.99))
    table = to_markdown(rows, trials)
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
