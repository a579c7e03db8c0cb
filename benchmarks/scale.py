"""Benchmark: time and peak memory against problem size, each entry point beside its peer.

* ``regressor``: `SCGPRegressor` vs ``sklearn.linear_model.RANSACRegressor``
  (default arguments, one feature, 10 % inliers on a line, uniform
  outliers), N = 10³ ... 10⁶ (10⁷ with ``--large``);
* ``homography``: `scgp_robust.opencv.find_homography` vs
  ``cv2.findHomography(..., USAC_MAGSAC)``, 50 % of the matches on one
  homography (0.5 px noise), threshold 2 px, 10² ... 5·10⁴ matches;
* ``plane``: `scgp_robust.open3d.segment_plane` vs Open3D's
  ``PointCloud.segment_plane`` (1000 iterations), 40 % of the points on a
  plane (σ = 1 cm), threshold 2.5 cm, 10⁴ ... 10⁶ points;
* ``registration``: `scgp_robust.registration.register_correspondences` vs
  Open3D's ``registration_ransac_based_on_correspondence`` (10,000
  iterations, confidence 0.999), 5 % correct correspondences,
  K = 10² ... 5·10³ (2·10⁴ with ``--large``);
* ``storage``: `register_correspondences` with the spectral step on all
  K = 5·10³ ... 2·10⁴ (5·10⁴ with ``--large``) correspondences
  (``initial_size=K``, 5 % correct) in each storage of the pairwise
  affinity: dense (a ``memory_budget`` holding the ``4 K²``-byte matrix),
  sparse (the default budget, or just below the dense size) and
  matrix-free (a 1 MiB budget), the ratios to dense and the exponents;
* ``batch``: throughput of ``scgp-robust batch`` on homography problems
  from ``.npz`` correspondence files, for each backend (sequential, loky,
  Dask LocalCluster, Ray local; the last two when installed).

Time: the median of ``--repeat`` calls, both methods timed in this process
one after the other (the machine is shared, so only the ratio is a fair
number), with the growth exponent (slope of log time against log N).
Peak memory: in a fresh child process, the peak resident set during the
fit (``VmHWM``, reset just before it) over the resident set before it, so
that memory allocated by C++ (OpenCV, Open3D) counts as much as numpy's
(Linux only). Usage::

    python benchmarks/scale.py [--quick] [--large] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


# ------------------------------------------------------------------ problems
def regressor_problem(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-10, 10, (n, 1))
    y = 0.7 * X[:, 0] - 2 + rng.normal(0, 0.05, n)
    out = rng.random(n) < 0.9
    y[out] = rng.uniform(-20, 20, int(out.sum()))
    return X, y


def homography_problem(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    H = np.array([[0.95, 0.08, 20.0], [-0.05, 1.02, -15.0], [1e-4, -5e-5, 1.0]])
    src = rng.uniform(0, 1000, (n, 2))
    q = np.c_[src, np.ones(n)] @ H.T
    dst = q[:, :2] / q[:, 2:] + rng.normal(0, 0.5, (n, 2))
    out = rng.random(n) < 0.5
    dst[out] = rng.uniform(0, 1000, (int(out.sum()), 2))
    return src.astype(np.float32), dst.astype(np.float32)


def plane_problem(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (n, 3))
    on = rng.random(n) < 0.4
    pts[on, 2] = 0.1 * pts[on, 0] - 0.2 * pts[on, 1] + rng.normal(0, 0.01, int(on.sum()))
    return pts


def registration_problem(k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    P = rng.uniform(-1, 1, (k, 3))
    angle = 0.6
    R = np.array([[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0],
                  [0, 0, 1]])
    Q = P @ R.T + np.array([0.3, -0.1, 0.2]) + rng.normal(0, 0.005, (k, 3))
    wrong = rng.random(k) >= 0.05
    Q[wrong] = rng.uniform(-1.5, 1.5, (int(wrong.sum()), 3))
    return P, Q


# ---------------------------------------------------------------- the calls
def _call(entry: str, method: str, n: int) -> Callable[[], Any]:
    """A no-argument call fitting problem ``n`` with ``method`` (data built once)."""
    if entry == "regressor":
        X, y = regressor_problem(n)
        if method == "scgp_robust":
            from scgp_robust import SCGPRegressor

            return lambda: SCGPRegressor(residual_threshold=0.2, random_state=0).fit(X, y)
        from sklearn.linear_model import RANSACRegressor

        return lambda: RANSACRegressor(residual_threshold=0.2, random_state=0).fit(X, y)
    if entry == "homography":
        src, dst = homography_problem(n)
        if method == "scgp_robust":
            from scgp_robust.opencv import find_homography

            return lambda: find_homography(src, dst, 8, 2.0, random_state=0)
        import cv2

        return lambda: cv2.findHomography(src, dst, cv2.USAC_MAGSAC, 2.0)
    if entry == "plane":
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(plane_problem(n)))
        if method == "scgp_robust":
            from scgp_robust.open3d import segment_plane

            return lambda: segment_plane(pcd, 0.025, 3, 1000, seed=0)
        return lambda: pcd.segment_plane(0.025, 3, 1000)
    if entry == "registration":
        P, Q = registration_problem(n)
        if method == "scgp_robust":
            from scgp_robust.registration import register_correspondences

            return lambda: register_correspondences(P, Q, max_correspondence_distance=0.02,
                                                    random_state=0)
        import open3d as o3d

        reg = o3d.pipelines.registration
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Q))
        corres = o3d.utility.Vector2iVector(np.c_[np.arange(n), np.arange(n)])
        est = reg.TransformationEstimationPointToPoint(False)
        # The tutorial's 100,000 iterations take 20 s at K = 1000 and 5 %
        # correct: 10,000 keeps the peer's row in minutes.
        crit = reg.RANSACConvergenceCriteria(10000, 0.999)
        return lambda: reg.registration_ransac_based_on_correspondence(
            src, tgt, corres, 0.02, est, 3, [], crit
        )
    if entry == "storage":
        from scgp_robust.pairwise import DEFAULT_MEMORY_BUDGET
        from scgp_robust.registration import register_correspondences

        P, Q = registration_problem(n)
        budget = {"dense": 4 * n * n + 2**20, "sparse": min(DEFAULT_MEMORY_BUDGET, 4 * n * n - 1),
                  "implicit": 2**20}[method]
        return lambda: register_correspondences(
            P, Q, max_correspondence_distance=0.02, initial_size=n, memory_budget=budget,
            random_state=0)
    raise ValueError(entry)


#: Sizes of the storage rows (and the extra one with --large).
STORAGE_SIZES = ((5000, 20_000), (50_000,))

ENTRIES: dict[str, tuple[str, tuple[int, ...], tuple[int, ...]]] = {
    # entry: (peer, sizes, extra sizes with --large)
    "regressor": ("RANSACRegressor", (10**3, 10**4, 10**5, 10**6), (10**7,)),
    "homography": ("cv2 USAC_MAGSAC", (100, 1000, 10_000, 50_000), ()),
    "plane": ("Open3D", (10**4, 10**5, 10**6), ()),
    "registration": ("Open3D RANSAC", (100, 1000, 5000), (20_000,)),
}


def _status_kib(field: str) -> int:
    """A ``/proc/self/status`` memory field (VmRSS, VmHWM), in KiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def _reset_peak() -> None:
    """Reset the peak RSS (VmHWM) to the current RSS (Linux >= 4.0)."""
    Path("/proc/self/clear_refs").write_text("5")


def peak_memory(entry: str, method: str, n: int) -> float:
    """Peak RSS of a fresh process during one fit over its RSS before it, in MiB.

    The data and the imports are in place before the fit (the peak is reset
    after them), so only the fit's own working memory counts.
    """
    code = (
        "import sys, json\n"
        f"sys.path.insert(0, {str(ROOT / 'benchmarks')!r})\n"
        "import scale\n"
        f"call = scale._call({entry!r}, {method!r}, {n})\n"
        "before = scale._status_kib('VmRSS')\n"
        "scale._reset_peak()\n"
        "call()\n"
        "print(json.dumps((scale._status_kib('VmHWM') - before) / 1024))\n"
    )
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=3600, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def timed(call: Callable[[], Any], repeat: int) -> float:
    call()  # warm-up: imports, caches
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def exponent(sizes: list[int], times: list[float]) -> float:
    return float(np.polyfit(np.log(sizes), np.log(times), 1)[0])


def run_entry(entry: str, large: bool, repeat: int) -> list[str]:
    peer, sizes, extra = ENTRIES[entry]
    sizes = list(sizes) + (list(extra) if large else [])
    rows = [f"### {entry} (peer: {peer})", "",
            "| N | scgp_robust ms | peer ms | time ratio | scgp_robust peak MiB | peer peak MiB"
            " | memory ratio |", "| --- | --- | --- | --- | --- | --- | --- |"]
    ours_t, peer_t = [], []
    for n in sizes:
        reps = repeat if n <= 10**5 else 1
        t_ours = timed(_call(entry, "scgp_robust", n), reps)
        t_peer = timed(_call(entry, "peer", n), reps)
        m_ours = peak_memory(entry, "scgp_robust", n)
        m_peer = peak_memory(entry, "peer", n)
        ours_t.append(t_ours)
        peer_t.append(t_peer)
        ratio = f"{m_ours / m_peer:.2f}" if m_peer > 1 else "-"
        rows.append(f"| {n:,} | {t_ours * 1e3:.1f} | {t_peer * 1e3:.1f} | {t_ours / t_peer:.2f} |"
                    f" {m_ours:.1f} | {m_peer:.1f} | {ratio} |")
        print(rows[-1], flush=True)
    rows += ["", f"Growth exponent of the time: scgp_robust {exponent(sizes, ours_t):.2f}, "
             f"peer {exponent(sizes, peer_t):.2f}.", ""]
    return rows


def run_storage(sizes: list[int], repeat: int) -> list[str]:
    """`register_correspondences` at each K in each pairwise storage, ratios to dense."""
    methods = ("dense", "sparse", "implicit")
    rows = ["### registration storages: spectral step on all K (5 % correct)", "",
            "| K | dense s | sparse s | matrix-free s | sparse / dense | matrix-free / dense"
            " | dense peak MiB | sparse peak MiB | matrix-free peak MiB | same inliers |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    times: dict[str, list[float]] = {m: [] for m in methods}
    for n in sizes:
        reps = repeat if n <= 5000 else 1
        t, mem, masks = {}, {}, {}
        for m in methods:
            call = _call("storage", m, n)
            if reps > 1:
                masks[m] = call().inlier_mask
                t[m] = timed(call, reps)
            else:  # one timed call (the large sizes run for seconds: no warm-up needed)
                t0 = time.perf_counter()
                masks[m] = call().inlier_mask
                t[m] = time.perf_counter() - t0
            times[m].append(t[m])
            mem[m] = peak_memory("storage", m, n)
        same = all(np.array_equal(masks[m], masks["dense"]) for m in methods)
        rows.append(f"| {n:,} | {t['dense']:.2f} | {t['sparse']:.2f} | {t['implicit']:.2f} |"
                    f" {t['sparse'] / t['dense']:.2f} | {t['implicit'] / t['dense']:.2f} |"
                    f" {mem['dense']:.0f} | {mem['sparse']:.0f} | {mem['implicit']:.0f} |"
                    f" {'yes' if same else 'NO'} |")
        print(rows[-1], flush=True)
    rows += ["", "Growth exponent of the time: " + ", ".join(
        f"{m} {exponent(sizes, times[m]):.2f}" for m in methods) + ".", ""]
    return rows


def run_batch(n_problems: int) -> list[str]:
    """``scgp-robust batch`` throughput on .npz homography problems, per backend."""
    import importlib.util

    rows = [f"### batch: {n_problems} homography problems (200 matches each), 2 jobs", "",
            "| backend | wall s | problems / s | same results as sequential |",
            "| --- | --- | --- | --- |"]
    backends = ["sequential", "loky"]
    if importlib.util.find_spec("distributed") is not None:
        backends.append("dask")
    if importlib.util.find_spec("ray") is not None:
        backends.append("ray")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        lines = []
        for i in range(n_problems):
            src, dst = homography_problem(200, seed=i)
            np.savez(folder / f"p{i:05d}.npz", src=src, dst=dst)
            lines.append(f"p{i:05d}.npz")
        (folder / "problems.csv").write_text("matches\n" + "\n".join(lines) + "\n")
        reference = None
        for backend in backends:
            out = folder / f"{backend}.jsonl"
            cmd = [sys.executable, "-m", "scgp_robust.cli", "batch", str(folder / "problems.csv"),
                   "--task", "homography", "--backend", backend, "--n-jobs", "2",
                   "--no-timing", "--ordered", "--no-progress", "--out", str(out)]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, timeout=3600)
            wall = time.perf_counter() - t0
            results = [json.loads(x) for x in out.read_text().splitlines()]
            if reference is None:
                reference = results
            same = "yes" if results == reference else "NO"
            rows.append(f"| {backend} | {wall:.1f} | {n_problems / wall:.0f} | {same} |")
            print(rows[-1], flush=True)
    return rows + [""]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="the two smallest sizes, 200 batch problems")
    parser.add_argument("--large", action="store_true", help="also 10^7 samples and K = 20,000")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--batch-problems", type=int, default=2000)
    parser.add_argument("--only", nargs="*", choices=[*ENTRIES, "storage", "batch"])
    args = parser.parse_args(argv)
    if args.quick:
        for name, (peer, sizes, _) in ENTRIES.items():
            ENTRIES[name] = (peer, sizes[:2], ())
        args.batch_problems = min(args.batch_problems, 200)
        args.repeat = min(args.repeat, 3)
    chosen = args.only or [*ENTRIES, "storage", "batch"]
    print(f"load average {os.getloadavg()[0]:.1f}\n")
    report: list[str] = []
    for name in chosen:
        try:
            if name == "batch":
                report += run_batch(args.batch_problems)
            elif name == "storage":
                sizes = [1000, 5000] if args.quick else (
                    list(STORAGE_SIZES[0]) + (list(STORAGE_SIZES[1]) if args.large else []))
                report += run_storage(sizes, args.repeat)
            else:
                report += run_entry(name, args.large, args.repeat)
        except ImportError as exc:  # a peer's library is not installed
            report += [f"### {name}: skipped ({exc})", ""]
    report.append(f"Load average at the end: {os.getloadavg()[0]:.1f}.")
    print("\n".join(report))


if __name__ == "__main__":
    main()
