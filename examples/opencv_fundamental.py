"""Fundamental matrix of a real rectified stereo pair: scgp_robust vs cv2.findFundamentalMat.
==========================================================================================

``skimage.data.stereo_motorcycle()`` gives a rectified pair (Middlebury
2014), so a correct match lies on the same row in both images and the true
fundamental matrix is ``[[0, 0, 0], [0, 0, -1], [0, 1, 0]]``. SIFT matches
(Lowe ratio 0.8) go to ``scgp_robust.opencv.find_fundamental_mat`` — the
one-line swap for ``cv2.findFundamentalMat`` — and to cv2's FM_RANSAC and
USAC_MAGSAC. For each the script reports the inliers' row difference
``|y_left - y_right|`` and their Sampson error under the rectified geometry,
and writes a picture of scgp_robust's inlier matches to ``--out``.

Run ``python examples/opencv_fundamental.py`` (a few seconds).
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np
from skimage import data as skdata

import scgp_robust.opencv as scgp_cv
from scgp_robust.models.fundamental import FundamentalMatrix

F_RECTIFIED = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="out", help="output directory")
    parser.add_argument("--nfeatures", type=int, default=2000)
    parser.add_argument("--threshold", type=float, default=1.0, help="Sampson threshold, px")
    args = parser.parse_args()

    left, right, _ = skdata.stereo_motorcycle()
    g1 = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    g2 = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    sift = cv2.SIFT_create(nfeatures=args.nfeatures)
    kp1, des1 = sift.detectAndCompute(g1, None)
    kp2, des2 = sift.detectAndCompute(g2, None)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(des1, des2, k=2)
    p1, p2, scores = scgp_cv.points_from_matches(kp1, kp2, knn, ratio=0.8)
    print(f"{len(kp1)} / {len(kp2)} keypoints, {len(p1)} matches after the ratio test")

    thr = args.threshold
    sampson = FundamentalMatrix().residuals
    masks = {}
    for name, call in [
        (
            "scgp_robust",
            lambda: scgp_cv.find_fundamental_mat(
                p1, p2, cv2.FM_RANSAC, thr, 0.99, 1000, scores=scores
            ),
        ),
        ("cv2.FM_RANSAC", lambda: cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, thr, 0.99, 1000)),
        (
            "cv2.USAC_MAGSAC",
            lambda: cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, thr, 0.99, 1000),
        ),
    ]:
        call()  # warm-up: the first call pays for imports
        t0 = time.perf_counter()
        F, mask = call()
        dt = time.perf_counter() - t0
        if F is None:
            print(f"{name:16s} no model")
            continue
        inl = mask.ravel().astype(bool)
        masks[name] = inl
        dy = np.abs(p1[inl, 1] - p2[inl, 1])
        e = sampson(F_RECTIFIED.ravel(), np.hstack([p1[inl], p2[inl]]))
        print(
            f"{name:16s} inliers {inl.sum():4d}  median |dy| {np.median(dy):.3f} px  "
            f"median Sampson error (rectified truth) {np.median(e):.3f} px  "
            f"max |dy| {dy.max():.2f} px  {1e3 * dt:6.1f} ms"
        )

    inl = masks["scgp_robust"]
    best = [m[0] for m in knn if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
    chosen = [m for m, k in zip(best, inl, strict=True) if k][::3]
    pic = cv2.drawMatches(
        cv2.cvtColor(left, cv2.COLOR_RGB2BGR),
        kp1,
        cv2.cvtColor(right, cv2.COLOR_RGB2BGR),
        kp2,
        chosen,
        None,
        matchColor=(0, 200, 0),
        flags=cv2.DrawMatchesFlags_NOT_DRAW_SINGLE_POINTS,
    )
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "opencv_fundamental.png")
    cv2.imwrite(path, pic)
    print(f"wrote {path} (a third of scgp_robust's inliers: the lines are horizontal)")


if __name__ == "__main__":
    main()
