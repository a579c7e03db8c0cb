"""Homography on real photos: scgp_robust.opencv.find_homography against cv2.findHomography.

For each scikit-image photo and several seeded warps, SIFT features of the
photo and of its warped copy (with a little sensor noise) are matched once
(knnMatch, k = 2; not timed). Three settings:

* ``(a) ratio 0.8``: Lowe's ratio test at 0.8, moderate warp (rotation ±20°,
  scale 0.8–1.2, corner jitter ±5 %);
* ``(b) no ratio``: the same warps, every best match kept (about half are
  outliers);
* ``(c) strong warp``: no ratio test, rotation ±60°, scale 0.5–1.5, corner
  jitter ±15 % (roughly 8–60 % inliers).

Every method sees the same matches, sorted best first by the ratio-test
margin ``1 - d1/d2`` (which is what PROSAC-style samplers, cv2.RHO among
them, expect); scgp_robust also receives those margins as ``scores``.
Methods: cv2.findHomography with RANSAC, LMEDS, RHO, USAC_DEFAULT,
USAC_MAGSAC, USAC_ACCURATE at 3 px (cv2's defaults otherwise), and
scgp_robust.opencv.find_homography at 3 px.

Metrics per setting, over all problems: success rate (mean error of the
four image corners < 5 px), median corner error (a failure counts as an
infinite error), precision and recall of the returned mask against the
true inliers (forward error under the true homography ≤ 3 px), median
time of one call, and the median over problems of scgp_robust's time over
USAC_MAGSAC's on the same problem. Each call is timed ``--repeat`` times
and the fastest kept (both libraries run single-threaded: the machine is
shared). Run ``python benchmarks/homography.py`` (a few minutes) or with
``--quick``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from skimage import data as skdata
from threadpoolctl import threadpool_limits

from scgp_robust.opencv import find_homography

IMAGES = ("astronaut", "coffee", "chelsea", "rocket", "brick", "camera")
THRESHOLD = 3.0
SUCCESS_PX = 5.0

CV2_METHODS: dict[str, int] = {
    "RANSAC": cv2.RANSAC,
    "LMEDS": cv2.LMEDS,
    "RHO": cv2.RHO,
    "USAC_DEFAULT": cv2.USAC_DEFAULT,
    "USAC_MAGSAC": cv2.USAC_MAGSAC,
    "USAC_ACCURATE": cv2.USAC_ACCURATE,
}
SCGP = "scgp_robust"


@dataclass
class Problem:
    """Matched points of one image pair with the true homography."""

    setting: str
    name: str
    src: np.ndarray
    dst: np.ndarray
    scores: np.ndarray
    H: np.ndarray
    corners: np.ndarray
    inliers: np.ndarray


def gray(name: str) -> np.ndarray:
    """A scikit-image photo as uint8 gray."""
    img = getattr(skdata, name)()
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def random_warp(shape: tuple[int, int], rng: np.random.Generator, strong: bool):
    """A homography (rotation, scale, corner jitter) and the canvas that holds the result."""
    h, w = shape
    rot = np.deg2rad(rng.uniform(-60, 60) if strong else rng.uniform(-20, 20))
    scale = rng.uniform(0.5, 1.5) if strong else rng.uniform(0.8, 1.2)
    jitter = 0.15 if strong else 0.05
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
    c = corners.mean(axis=0)
    R = scale * np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    moved = (corners - c) @ R.T + c
    moved += rng.uniform(-jitter, jitter, (4, 2)) * np.array([w, h])
    H = cv2.getPerspectiveTransform(corners.astype(np.float32), moved.astype(np.float32))
    # Shift so the warped photo lies inside its canvas.
    lo = moved.min(axis=0)
    T = np.array([[1, 0, -lo[0]], [0, 1, -lo[1]], [0, 0, 1]], dtype=np.float64)
    H = T @ H
    size = np.ceil(moved.max(axis=0) - lo).astype(int)
    return H / H[2, 2], (int(size[0]), int(size[1])), corners


def transfer(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = np.c_[pts, np.ones(len(pts))] @ H.T
    return q[:, :2] / q[:, 2:3]


def make_problems(
    images: tuple[str, ...], n_warps: int, seed: int, sift: cv2.SIFT
) -> list[Problem]:
    """Features and matches of every (image, warp, setting), computed once."""
    problems = []
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    for i_img, name in enumerate(images):
        img = gray(name)
        kp1, des1 = sift.detectAndCompute(img, None)
        xy1 = cv2.KeyPoint_convert(kp1).astype(np.float64)
        for strong in (False, True):
            for k in range(n_warps):
                rng = np.random.default_rng([seed, i_img, k, int(strong)])
                H, size, corners = random_warp(img.shape, rng, strong)
                warped = cv2.warpPerspective(img, H, size, flags=cv2.INTER_LINEAR)
                noise = rng.normal(0, 2.0, warped.shape)
                warped = np.clip(warped + noise, 0, 255).astype(np.uint8)
                kp2, des2 = sift.detectAndCompute(warped, None)
                if des2 is None or len(kp2) < 10:
                    continue
                xy2 = cv2.KeyPoint_convert(kp2).astype(np.float64)
                knn = matcher.knnMatch(des1, des2, k=2)
                knn = [m for m in knn if len(m) == 2]
                q = np.array([m[0].queryIdx for m in knn])
                t = np.array([m[0].trainIdx for m in knn])
                d1 = np.array([m[0].distance for m in knn])
                d2 = np.array([m[1].distance for m in knn])
                ratio = d1 / np.maximum(d2, 1e-12)
                variants = (
                    [("(c) strong warp", np.ones(len(knn), bool))]
                    if strong
                    else [
                        ("(a) ratio 0.8", ratio < 0.8),
                        ("(b) no ratio", np.ones(len(knn), bool)),
                    ]
                )
                for setting, keep in variants:
                    sel = np.flatnonzero(keep)
                    sel = sel[np.argsort(ratio[sel], kind="stable")]  # best first
                    src, dst = xy1[q[sel]], xy2[t[sel]]
                    err = np.linalg.norm(transfer(H, src) - dst, axis=1)
                    problems.append(
                        Problem(
                            setting,
                            f"{name}#{k}",
                            src,
                            dst,
                            1.0 - ratio[sel],
                            H,
                            corners,
                            err <= THRESHOLD,
                        )
                    )
    return problems


def run_method(method: str, p: Problem) -> tuple[np.ndarray | None, np.ndarray | None]:
    src32 = p.src.astype(np.float32)
    dst32 = p.dst.astype(np.float32)
    if method == SCGP:
        return find_homography(src32, dst32, cv2.RANSAC, THRESHOLD, scores=p.scores)
    return cv2.findHomography(src32, dst32, CV2_METHODS[method], THRESHOLD)


def timed(fn: Callable[[], object], repeat: int) -> tuple[object, float]:
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def evaluate(problems: list[Problem], methods: list[str], repeat: int) -> dict:
    """Run every method on every problem; per-problem records."""
    rec: dict = {}
    for p in problems:
        for method in methods:
            (H, mask), dt = timed(lambda m=method, p=p: run_method(m, p), repeat)
            if H is None or mask is None or not np.all(np.isfinite(H)):
                err = np.inf
                mask = np.zeros(len(p.src), bool)
            else:
                with np.errstate(all="ignore"):
                    e = np.linalg.norm(transfer(H, p.corners) - transfer(p.H, p.corners), axis=1)
                err = float(np.mean(e)) if np.all(np.isfinite(e)) else np.inf
                mask = mask.ravel().astype(bool)
            tp = np.count_nonzero(mask & p.inliers)
            prec = tp / max(1, np.count_nonzero(mask))
            recall = tp / max(1, np.count_nonzero(p.inliers))
            rec.setdefault((p.setting, method), []).append(
                {"err": err, "prec": prec, "recall": recall, "time": dt, "problem": p.name}
            )
    return rec


def table(rec: dict, problems: list[Problem], methods: list[str], ref: str = "USAC_MAGSAC"):
    """Markdown table, one block of rows per setting."""
    lines = [
        "| setting | method | success | median corner err (px) | precision | recall "
        "| median time (ms) | time / USAC_MAGSAC |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    summary = {}
    for setting in sorted({p.setting for p in problems}):
        ps = [p for p in problems if p.setting == setting]
        share = np.array([p.inliers.mean() for p in ps])
        n = np.array([len(p.src) for p in ps])
        lines.append(
            f"| {setting}: {len(ps)} problems, {int(np.median(n))} matches, inliers "
            f"{100 * share.min():.0f}–{100 * share.max():.0f} % (median "
            f"{100 * np.median(share):.0f} %) | | | | | | | |"
        )
        ref_t = np.array([r["time"] for r in rec[(setting, ref)]])
        for method in methods:
            rs = rec[(setting, method)]
            err = np.array([r["err"] for r in rs])
            t = np.array([r["time"] for r in rs])
            succ = float(np.mean(err < SUCCESS_PX))
            med = float(np.median(err))
            ratio = float(np.median(t / ref_t))
            summary[(setting, method)] = {
                "success": succ,
                "median_err": med,
                "time": float(np.median(t)),
                "ratio": ratio,
            }
            lines.append(
                f"| | {method} | {succ:.3f} | {med:.2f} | "
                f"{np.mean([r['prec'] for r in rs]):.3f} | "
                f"{np.mean([r['recall'] for r in rs]):.3f} | "
                f"{1e3 * np.median(t):.1f} | {ratio:.2f} |"
            )
    return "\n".join(lines), summary


def check_bar(summary: dict, methods: list[str]) -> list[str]:
    """The acceptance bar, setting by setting."""
    out = []
    for setting in sorted({s for s, _ in summary}):
        best = max(summary[(setting, m)]["success"] for m in methods if m != SCGP)
        s = summary[(setting, SCGP)]
        mag = summary[(setting, "USAC_MAGSAC")]
        ok1 = s["success"] >= best
        ok2 = s["median_err"] <= mag["median_err"]
        ok3 = s["ratio"] <= 3.0
        out.append(
            f"{setting}: success {s['success']:.3f} vs best cv2 {best:.3f} "
            f"[{'ok' if ok1 else 'MISS'}]; median err {s['median_err']:.2f} vs MAGSAC "
            f"{mag['median_err']:.2f} [{'ok' if ok2 else 'MISS'}]; time ratio "
            f"{s['ratio']:.2f} [{'ok' if ok3 else 'MISS'}]"
        )
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 warps per image, 1 repeat")
    parser.add_argument("--warps", type=int, default=10, help="seeded warps per image")
    parser.add_argument("--repeat", type=int, default=3, help="timed calls per method")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--nfeatures", type=int, default=2000, help="SIFT feature budget")
    args = parser.parse_args(argv)
    warps, repeat = (2, 1) if args.quick else (args.warps, args.repeat)
    cv2.setNumThreads(1)
    print("load average at the start (1/5/15 min):", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    methods = [*CV2_METHODS, SCGP]
    with threadpool_limits(1):
        t0 = time.perf_counter()
        sift = cv2.SIFT_create(nfeatures=args.nfeatures)
        problems = make_problems(IMAGES, warps, args.seed, sift)
        print(f"features and matches of {len(problems)} problems: {time.perf_counter() - t0:.1f} s")
        find_homography(problems[0].src, problems[0].dst)  # warm imports
        rec = evaluate(problems, methods, repeat)
    text, summary = table(rec, problems, methods)
    print(text)
    print()
    print("\n".join(check_bar(summary, methods)))
    print(
        f"total {time.perf_counter() - t0:.1f} s; load average at the end (1/5/15 min): "
        + " ".join(f"{x:.2f}" for x in os.getloadavg())
    )


if __name__ == "__main__":
    main()
