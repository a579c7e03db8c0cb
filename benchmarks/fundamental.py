"""Fundamental matrix on a real rectified stereo pair: scgp_robust against cv2.findFundamentalMat.

The pair is ``skimage.data.stereo_motorcycle()`` (Middlebury 2014: left,
right and the left disparity). For several SIFT feature budgets, features
are matched once (knnMatch, k = 2, Lowe ratio 0.8 — or none with
``--no-ratio``; not timed); each seeded run then takes a random 80 % of the
matches, sorted best first by the ratio margin ``1 - d1/d2``, and gives the
same points to every method. scgp_robust also receives the margins as
``scores``.

Ground truth: the pair is rectified, so the true fundamental matrix is
``F = [[0, 0, 0], [0, 0, -1], [0, 1, 0]]`` (matching points share their
row), and the disparity map says where each left pixel lands
(``x_right = x_left - d``). A match is a true inlier when it is within 1 px
of its row and, where the disparity is known, 2 px of it.

Metrics, medians over runs: the median Sampson error of each method's
inliers under the true (rectified) geometry — the bar — and under the
method's own F, the number of inliers, their precision against the
disparity ground truth, the time of one call, and scgp_robust's time over
USAC_MAGSAC's in the same run. Run ``python benchmarks/fundamental.py``
(about a minute) or with ``--quick``.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np
from _report import finish  # noqa: E402
from skimage import data as skdata
from threadpoolctl import threadpool_limits

from scgp_robust.models.fundamental import FundamentalMatrix
from scgp_robust.opencv import find_fundamental_mat

CV2_METHODS: dict[str, int] = {
    "FM_RANSAC": cv2.FM_RANSAC,
    "FM_LMEDS": cv2.FM_LMEDS,
    "USAC_DEFAULT": cv2.USAC_DEFAULT,
    "USAC_MAGSAC": cv2.USAC_MAGSAC,
    "USAC_ACCURATE": cv2.USAC_ACCURATE,
}
SCGP = "scgp_robust"
F_RECTIFIED = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_F = FundamentalMatrix()


def stereo_matches(nfeatures: int, ratio: float | None):
    """Matched points of the motorcycle pair, best first, with margins and truth labels."""
    left, right, disp = skdata.stereo_motorcycle()
    g1 = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    g2 = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    sift = cv2.SIFT_create(nfeatures=nfeatures)
    kp1, d1 = sift.detectAndCompute(g1, None)
    kp2, d2 = sift.detectAndCompute(g2, None)
    knn = [m for m in cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2) if len(m) == 2]
    r = np.array([m[0].distance / max(m[1].distance, 1e-12) for m in knn])
    keep = np.ones(len(knn), bool) if ratio is None else r < ratio
    idx = np.flatnonzero(keep)
    idx = idx[np.argsort(r[idx], kind="stable")]
    xy1 = cv2.KeyPoint_convert(kp1).astype(np.float64)
    xy2 = cv2.KeyPoint_convert(kp2).astype(np.float64)
    p1 = xy1[[knn[i][0].queryIdx for i in idx]]
    p2 = xy2[[knn[i][0].trainIdx for i in idx]]
    col = np.clip(np.round(p1[:, 0]).astype(int), 0, disp.shape[1] - 1)
    row = np.clip(np.round(p1[:, 1]).astype(int), 0, disp.shape[0] - 1)
    d = disp[row, col]
    # Where the disparity is unknown (occlusions, about 7 % of the matches)
    # only the row is checked.
    known = np.isfinite(d)
    dx_ok = np.abs(p1[:, 0] - np.where(known, d, 0.0) - p2[:, 0]) <= 2.0
    truth = (np.abs(p1[:, 1] - p2[:, 1]) <= 1.0) & (~known | dx_ok)
    return p1, p2, 1.0 - r[idx], truth


def sampson(F: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    return _F.residuals(F.reshape(9), np.hstack([p1, p2]))


def run(method: str, p1, p2, scores, threshold: float):
    a, b = p1.astype(np.float32), p2.astype(np.float32)
    if method == SCGP:
        return find_fundamental_mat(a, b, cv2.FM_RANSAC, threshold, 0.99, 1000, scores=scores)
    return cv2.findFundamentalMat(a, b, CV2_METHODS[method], threshold, 0.99, 1000)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 budgets, 3 runs, 1 repeat")
    parser.add_argument("--budgets", type=int, nargs="+", default=[500, 1000, 2000, 4000])
    parser.add_argument("--runs", type=int, default=10, help="seeded runs per budget")
    parser.add_argument("--repeat", type=int, default=3, help="timed calls per method")
    parser.add_argument("--threshold", type=float, default=1.0, help="Sampson threshold, px")
    parser.add_argument("--no-ratio", action="store_true", help="keep every best match")
    args = parser.parse_args(argv)
    budgets, runs, repeat = (
        ([500, 2000], 3, 1) if args.quick else (args.budgets, args.runs, args.repeat)
    )
    cv2.setNumThreads(1)
    print("load average at the start (1/5/15 min):", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    methods = [*CV2_METHODS, SCGP]
    lines = [
        "| features | matches (true inl. %) | method | inlier Sampson err vs truth, median "
        "(px) | own Sampson err (px) | inliers | precision | time (ms) | time / USAC_MAGSAC |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    verdict = []
    t_start = time.perf_counter()
    with threadpool_limits(1):
        for budget in budgets:
            p1, p2, scores, truth = stereo_matches(budget, None if args.no_ratio else 0.8)
            rec: dict[str, list] = {m: [] for m in methods}
            for k in range(runs):
                rng = np.random.default_rng([budget, k])
                sel = np.sort(rng.choice(len(p1), size=int(0.8 * len(p1)), replace=False))
                a, b, s, tr = p1[sel], p2[sel], scores[sel], truth[sel]
                times = {}
                for method in methods:
                    best = np.inf
                    for _ in range(repeat):
                        t0 = time.perf_counter()
                        F, mask = run(method, a, b, s, args.threshold)
                        best = min(best, time.perf_counter() - t0)
                    times[method] = best
                    if F is None or mask is None:
                        rec[method].append((np.inf, np.inf, 0, 0.0, best, np.nan))
                        continue
                    F = F[:3].reshape(3, 3)
                    inl = mask.ravel().astype(bool)
                    e_true = float(np.median(sampson(F_RECTIFIED, a[inl], b[inl])))
                    e_own = float(np.median(sampson(F, a[inl], b[inl])))
                    prec = float(np.mean(tr[inl])) if inl.any() else 0.0
                    rec[method].append((e_true, e_own, int(inl.sum()), prec, best, np.nan))
                ratio_run = times[SCGP] / times["USAC_MAGSAC"]
                rec[SCGP][-1] = rec[SCGP][-1][:5] + (ratio_run,)
            for method in methods:
                r = np.array(rec[method], dtype=np.float64)
                ratio_txt = f"{np.nanmedian(r[:, 5]):.2f}" if method == SCGP else ""
                lines.append(
                    f"| {budget} | {int(0.8 * len(p1))} ({100 * truth.mean():.0f} %) | {method} "
                    f"| {np.median(r[:, 0]):.4f} | {np.median(r[:, 1]):.4f} "
                    f"| {np.median(r[:, 2]):.0f} | {np.median(r[:, 3]):.3f} "
                    f"| {1e3 * np.median(r[:, 4]):.1f} | {ratio_txt} |"
                )
            mine = np.median(np.array(rec[SCGP])[:, 0])
            mag = np.median(np.array(rec["USAC_MAGSAC"])[:, 0])
            verdict.append(
                f"{budget} features: scgp inlier Sampson error {mine:.5f} px vs USAC_MAGSAC "
                f"{mag:.5f} px [{'ok' if mine <= mag else 'MISS'}]"
            )
    finish(lines, verdict, t_start)


if __name__ == "__main__":
    main()
