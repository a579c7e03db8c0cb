"""Essential matrix and relative pose: scgp_robust against cv2.findEssentialMat.

Methods: cv2's ``RANSAC``, ``LMEDS``, ``USAC_MAGSAC`` and ``USAC_ACCURATE``
and ``scgp_robust.opencv.find_essential_mat`` (``RANSAC`` flag), all with
``prob=0.999`` and ``maxIters=1000`` (cv2's defaults) at the same threshold;
every method's E goes through the same ``cv2.recoverPose`` (with its mask).

Scenes:

* synthetic, in the style of OpenCV's ``test_usac.cpp`` (``generatePoints``):
  a random camera (focal length 500-1000 px, principal point at the centre
  of a 1000 x 1000 image), 3-D points in a box in front of the first camera,
  a second camera rotated by Euler angles in +-15 degrees and translated by a
  random unit direction, pixel noise ``σ`` on both images, outliers uniform
  over both images; settings of 100-2000 points, 10-90 % outliers,
  σ = 0.5-2 px, the threshold ``max(1, σ)`` px;
* the real Middlebury 2014 Motorcycle pair as scikit-image bundles it
  (``skimage.data.stereo_motorcycle``, down-sampled by 4): SIFT matches as
  in ``benchmarks/fundamental.py`` (ratio 0.8, a random 80 % per run), the
  calibration of skimage's docstring (f = 994.978 px, principal point
  (311.193, 254.877), the right camera's principal point 31.086 px further
  right: the right points are shifted by it so one camera matrix serves
  both). The pair is rectified: the true pose is R = I, t along the
  baseline (the x-axis).

Metrics per setting: median rotation error and translation-direction error
(degrees), success rates (both errors < 5 and < 10 degrees), median time of
one ``findEssentialMat`` call and scgp_robust's time over USAC_MAGSAC's in
the same run (median of the per-problem ratios). Run
``python benchmarks/essential.py`` (a few minutes) or with ``--quick``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from scgp_robust.opencv import find_essential_mat

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import finish  # noqa: E402
from fundamental import stereo_matches  # noqa: E402

CV2_METHODS: dict[str, int] = {
    "RANSAC": cv2.RANSAC,
    "LMEDS": cv2.LMEDS,
    "USAC_MAGSAC": cv2.USAC_MAGSAC,
    "USAC_ACCURATE": cv2.USAC_ACCURATE,
}
SCGP = "scgp_robust"
METHODS = [*CV2_METHODS, SCGP]
# (points, outlier share, pixel noise σ)
SETTINGS = [
    (100, 0.1, 0.5),
    (100, 0.5, 1.0),
    (500, 0.1, 1.0),
    (500, 0.5, 0.5),
    (500, 0.5, 2.0),
    (500, 0.7, 1.0),
    (2000, 0.5, 1.0),
    (2000, 0.9, 1.0),
]
QUICK_SETTINGS = [(100, 0.5, 1.0), (500, 0.5, 2.0), (2000, 0.9, 1.0)]
# Middlebury Motorcycle, down-sampled by 4 (skimage's docstring).
MOTO_F = 994.978
MOTO_PP = (311.193, 254.877)
MOTO_DOFFS = 31.086


def _euler(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    a, b, c = np.radians(rng.uniform(-max_deg, max_deg, 3))
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def synthetic(rng: np.random.Generator, n: int, outliers: float, sigma: float):
    """Points in two random calibrated views: ``(p1, p2, K, R, t)``."""
    f = rng.uniform(500.0, 1000.0)
    K = np.array([[f, 0.0, 500.0], [0.0, f, 500.0], [0.0, 0.0, 1.0]])
    n_in = int(round(n * (1.0 - outliers)))
    while True:
        R = _euler(rng, 15.0)
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        X = np.column_stack(
            [rng.uniform(-1.5, 1.5, 4 * n_in), rng.uniform(-1.5, 1.5, 4 * n_in),
             rng.uniform(3.0, 6.0, 4 * n_in)]
        )
        Y = X @ R.T + t
        u1 = (X / X[:, 2:]) @ K.T
        u2 = (Y / Y[:, 2:]) @ K.T
        ok = (Y[:, 2] > 0.5) & np.all((u1[:, :2] >= 0) & (u1[:, :2] <= 1000), axis=1)
        ok &= np.all((u2[:, :2] >= 0) & (u2[:, :2] <= 1000), axis=1)
        if ok.sum() >= n_in:
            break
    idx = np.flatnonzero(ok)[:n_in]
    p1 = u1[idx, :2] + rng.normal(0.0, sigma, (n_in, 2))
    p2 = u2[idx, :2] + rng.normal(0.0, sigma, (n_in, 2))
    n_out = n - n_in
    p1 = np.vstack([p1, rng.uniform(0, 1000, (n_out, 2))])
    p2 = np.vstack([p2, rng.uniform(0, 1000, (n_out, 2))])
    perm = rng.permutation(n)
    return p1[perm], p2[perm], K, R, t


def rotation_error(R: np.ndarray, R_true: np.ndarray) -> float:
    c = (np.trace(R.T @ R_true) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def direction_error(t: np.ndarray, t_true: np.ndarray) -> float:
    t, t_true = np.ravel(t), np.ravel(t_true)
    c = abs(float(t @ t_true)) / (np.linalg.norm(t) * np.linalg.norm(t_true))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def run(method: str, p1, p2, K, threshold: float, seed: int):
    if method == SCGP:
        return find_essential_mat(p1, p2, K, cv2.RANSAC, 0.999, threshold, 1000)
    cv2.setRNGSeed(seed)
    return cv2.findEssentialMat(p1, p2, K, CV2_METHODS[method], 0.999, threshold, 1000)


def evaluate(p1, p2, K, R_true, t_true, threshold: float, seed: int, repeat: int) -> dict:
    """Every method on one problem: ``{method: (rot err, t err, time)}``."""
    out = {}
    for method in METHODS:
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            E, mask = run(method, p1, p2, K, threshold, seed)
            best = min(best, time.perf_counter() - t0)
        if E is None or mask is None or E.shape[0] < 3:
            out[method] = (180.0, 90.0, best)
            continue
        _, R, t, _ = cv2.recoverPose(E[:3], p1, p2, K, mask=mask.copy())
        out[method] = (rotation_error(R, R_true), direction_error(t, t_true), best)
    return out


def summarize(label: str, recs: list[dict], lines: list[str], verdict: list[str]) -> None:
    ratio = [r[SCGP][2] / r["USAC_MAGSAC"][2] for r in recs]
    succ: dict[str, tuple[float, float]] = {}
    med_rot: dict[str, float] = {}
    for method in METHODS:
        a = np.array([r[method] for r in recs])
        worst = np.maximum(a[:, 0], a[:, 1])
        succ[method] = (float(np.mean(worst < 5.0)), float(np.mean(worst < 10.0)))
        med_rot[method] = float(np.median(a[:, 0]))
        extra = f"{np.median(ratio):.2f}" if method == SCGP else ""
        lines.append(
            f"| {label} | {method} | {med_rot[method]:.3f} | {np.median(a[:, 1]):.3f} "
            f"| {succ[method][0]:.2f} | {succ[method][1]:.2f} | {1e3 * np.median(a[:, 2]):.1f} "
            f"| {extra} |"
        )
    best5 = max(succ[m][0] for m in CV2_METHODS)
    best10 = max(succ[m][1] for m in CV2_METHODS)
    ok_s = succ[SCGP][0] >= best5 and succ[SCGP][1] >= best10
    ok_r = med_rot[SCGP] <= med_rot["USAC_MAGSAC"]
    ok_t = np.median(ratio) <= 2.0
    verdict.append(
        f"{label}: success {succ[SCGP][0]:.2f}/{succ[SCGP][1]:.2f} vs best cv2 "
        f"{best5:.2f}/{best10:.2f} [{'ok' if ok_s else 'MISS'}]; median rot "
        f"{med_rot[SCGP]:.3f} vs MAGSAC {med_rot['USAC_MAGSAC']:.3f} [{'ok' if ok_r else 'MISS'}]"
        f"; time ratio {np.median(ratio):.2f} [{'ok' if ok_t else 'MISS'}]"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 settings, 5 trials, 3 runs")
    parser.add_argument("--trials", type=int, default=20, help="synthetic problems per setting")
    parser.add_argument("--runs", type=int, default=10, help="Motorcycle runs (random 80 %%)")
    parser.add_argument("--repeat", type=int, default=1, help="timed calls per method (fastest)")
    parser.add_argument("--features", type=int, default=2000, help="SIFT features (Motorcycle)")
    parser.add_argument("--threshold", type=float, default=1.0, help="Motorcycle threshold, px")
    args = parser.parse_args(argv)
    settings, trials, runs = (
        (QUICK_SETTINGS, 5, 3) if args.quick else (SETTINGS, args.trials, args.runs)
    )
    cv2.setNumThreads(1)
    print("load average at the start (1/5/15 min):", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    lines = [
        "| setting | method | rot err median (deg) | t dir err median (deg) | success < 5 deg "
        "| success < 10 deg | time median (ms) | time / USAC_MAGSAC |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    verdict: list[str] = []
    t_start = time.perf_counter()
    with threadpool_limits(1):
        for n, outl, sigma in settings:
            recs = []
            for k in range(trials):
                rng = np.random.default_rng([n, int(100 * outl), int(10 * sigma), k])
                p1, p2, K, R, t = synthetic(rng, n, outl, sigma)
                recs.append(evaluate(p1, p2, K, R, t, max(1.0, sigma), k, args.repeat))
            summarize(f"N={n}, {int(100 * outl)} % out, σ={sigma}", recs, lines, verdict)
        p1, p2, _, _ = stereo_matches(args.features, 0.8)
        p2 = p2 - np.array([MOTO_DOFFS, 0.0])
        K = np.array([[MOTO_F, 0.0, MOTO_PP[0]], [0.0, MOTO_F, MOTO_PP[1]], [0.0, 0.0, 1.0]])
        recs = []
        for k in range(runs):
            rng = np.random.default_rng([7, k])
            sel = np.sort(rng.choice(len(p1), size=int(0.8 * len(p1)), replace=False))
            recs.append(
                evaluate(p1[sel], p2[sel], K, np.eye(3), np.array([1.0, 0.0, 0.0]),
                         args.threshold, k, args.repeat)
            )
        summarize(f"Motorcycle ({int(0.8 * len(p1))} matches)", recs, lines, verdict)
    finish(lines, verdict, t_start)


if __name__ == "__main__":
    main()
