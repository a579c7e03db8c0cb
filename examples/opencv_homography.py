"""Homography between a real photo and a warped copy: scgp_robust vs cv2.findHomography.
=====================================================================================

SIFT features of ``skimage.data.astronaut()`` (or ``--image``) and of a
perspective-warped, noisy copy are matched without a ratio test (so about
half of the matches are wrong). The homography is estimated with
``scgp_robust.opencv.find_homography`` — the one-line swap for
``cv2.findHomography`` — and with cv2's RANSAC and USAC_MAGSAC, and a
picture of the inlier (green) and outlier (red) matches of scgp_robust is
written to ``--out`` (default ``./out``).

Run ``python examples/opencv_homography.py`` (a few seconds).
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np
from skimage import data as skdata

import scgp_robust.opencv as scgp_cv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--image", default="astronaut", help="a scikit-image photo name")
    parser.add_argument("--out", default="out", help="output directory")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    img = getattr(skdata, args.image)()
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    h, w = gray.shape
    rng = np.random.default_rng(args.seed)
    corners = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    jitter = rng.uniform(-0.12, 0.12, (4, 2)) * [w, h]
    moved = corners + jitter.astype(np.float32)
    moved = (moved - moved.min(axis=0)).astype(np.float32)
    H_true = cv2.getPerspectiveTransform(corners, moved)
    size = tuple(int(v) for v in np.ceil(moved.max(axis=0)))
    warped = cv2.warpPerspective(gray, H_true, size)
    warped = np.clip(warped + rng.normal(0, 2, warped.shape), 0, 255).astype(np.uint8)

    sift = cv2.SIFT_create(nfeatures=2000)
    kp1, des1 = sift.detectAndCompute(gray, None)
    kp2, des2 = sift.detectAndCompute(warped, None)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(des1, des2, k=2)
    # No ratio test: every best match, with its ratio margin as a quality score.
    src, dst, scores = scgp_cv.points_from_matches(kp1, kp2, knn)
    print(f"{len(kp1)} / {len(kp2)} keypoints, {len(src)} matches")

    def corner_error(H):
        if H is None:
            return float("inf")
        a = cv2.perspectiveTransform(corners[None], H)[0]
        b = cv2.perspectiveTransform(corners[None], H_true)[0]
        return float(np.linalg.norm(a - b, axis=1).mean())

    results = {}
    for name, call in [
        ("scgp_robust", lambda: scgp_cv.find_homography(src, dst, cv2.RANSAC, 3.0, scores=scores)),
        ("cv2.RANSAC", lambda: cv2.findHomography(src, dst, cv2.RANSAC, 3.0)),
        ("cv2.USAC_MAGSAC", lambda: cv2.findHomography(src, dst, cv2.USAC_MAGSAC, 3.0)),
    ]:
        call()  # warm-up: the first call pays for imports and allocations
        t0 = time.perf_counter()
        H, mask = call()
        dt = time.perf_counter() - t0
        results[name] = (H, mask)
        n_in = 0 if mask is None else int(mask.sum())
        print(
            f"{name:16s} inliers {n_in:4d}  corner error {corner_error(H):7.3f} px  "
            f"{1e3 * dt:6.1f} ms"
        )

    # The same, for users holding cv2 objects: the inlier DMatch list directly.
    inlier_matches, H = scgp_cv.filter_matches(kp1, kp2, knn, "homography")
    _, mask = results["scgp_robust"]
    best = [m[0] for m in knn if m]
    inl = [m for m, k in zip(best, mask.ravel(), strict=True) if k]
    out = [m for m, k in zip(best, mask.ravel(), strict=True) if not k]
    assert len(inlier_matches) == len(inl)
    rgb1 = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    rgb2 = cv2.cvtColor(warped, cv2.COLOR_GRAY2BGR)
    pic = cv2.drawMatches(
        rgb1,
        kp1,
        rgb2,
        kp2,
        out[::4],
        None,
        matchColor=(0, 0, 255),
        singlePointColor=None,
        flags=cv2.DrawMatchesFlags_NOT_DRAW_SINGLE_POINTS,
    )
    pic = cv2.drawMatches(
        rgb1,
        kp1,
        rgb2,
        kp2,
        inl[::2],
        pic,
        matchColor=(0, 200, 0),
        flags=cv2.DrawMatchesFlags_DRAW_OVER_OUTIMG | cv2.DrawMatchesFlags_NOT_DRAW_SINGLE_POINTS,
    )
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "opencv_homography.png")
    cv2.imwrite(path, pic)
    print(f"wrote {path} (green: half of the inliers, red: a quarter of the outliers)")


if __name__ == "__main__":
    main()
