"""Absolute pose (PnP) with outliers: scgp_robust against cv2.solvePnPRansac.

Synthetic scenes in the style of OpenCV's own test
(``modules/calib3d/test/test_solvepnp_ransac.cpp``, ``CV_solvePnPRansac_Test``):
world points uniform in ``[-1, 1] x [-1, 1] x [5, 10]``, a random pose
(each component of ``rvec`` uniform in ``(0.001, 1)``, ``tvec`` in
``(-1, 1) x (-1, 1) x (0.01, 1)``), a random camera (``fx, fy`` uniform in
``(400, 1200)``, the principal point in ``(200, 400)``); Gaussian pixel noise
of ``σ`` on the inliers, and the outliers' image points drawn uniformly in
the bounding box of the inliers' (wrong matches inside the image). Every
method gets the same points, threshold (``3σ``, at least 1.5 px), budget
(``iterationsCount``) and confidence (0.99).

Methods: ``cv2.solvePnPRansac`` with ``SOLVEPNP_ITERATIVE``,
``SOLVEPNP_P3P``, ``SOLVEPNP_AP3P``, ``SOLVEPNP_SQPNP`` and the USAC flags
``USAC_DEFAULT``, ``USAC_MAGSAC``, ``USAC_ACCURATE``; and
``scgp_robust.opencv.solve_pnp_ransac``.

Metrics over the runs of a setting: the rotation error (degrees, the
angle of ``R_est R_trueᵀ``) and the translation error relative to the
scene's distance, ``|t_est - t_true| / median depth of the points``
(medians; a failure counts as infinite; cv2's test style draws ``|t|`` as
small as 0.01, so ``|Δt| / |t|`` would mostly measure how small ``t`` is),
the success rates at 5 and 10 (rotation error below 5° and translation
error below 5 %, resp. 10° and 10 %), the median time of one call and
scgp_robust's time over USAC_MAGSAC's (median over runs of the per-run
ratio, both timed in the same run, best of ``--repeat`` calls each; the
verdict lines also give the ratio of the two median times). BLAS and cv2
run one thread.

``python benchmarks/pnp.py`` (a few minutes) or ``--quick``.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np
from _report import finish  # noqa: E402
from threadpoolctl import threadpool_limits

from scgp_robust.opencv import solve_pnp_ransac

CV2_METHODS: dict[str, int] = {
    "ITERATIVE": cv2.SOLVEPNP_ITERATIVE,
    "P3P": cv2.SOLVEPNP_P3P,
    "AP3P": cv2.SOLVEPNP_AP3P,
    "SQPNP": cv2.SOLVEPNP_SQPNP,
    "USAC_DEFAULT": cv2.USAC_DEFAULT,
    "USAC_MAGSAC": cv2.USAC_MAGSAC,
    "USAC_ACCURATE": cv2.USAC_ACCURATE,
}
SCGP = "scgp_robust"

#: (points, outlier share, pixel noise σ)
SETTINGS: list[tuple[int, float, float]] = [
    (100, 0.1, 0.5),
    (100, 0.5, 1.0),
    (500, 0.3, 2.0),
    (500, 0.5, 1.0),
    (500, 0.7, 1.0),
    (500, 0.9, 0.5),
    (2000, 0.5, 2.0),
    (2000, 0.9, 1.0),
]
QUICK_SETTINGS = [(100, 0.5, 1.0), (500, 0.7, 1.0), (2000, 0.9, 1.0)]


def scene(rng: np.random.Generator, n: int, outliers: float, sigma: float):
    """World points, image points, camera, true (R, t) and the outlier mask (cv2's test style)."""
    X = np.empty((n, 3))
    X[:, 0:2] = rng.uniform(-1.0, 1.0, (n, 2))
    X[:, 2] = rng.uniform(5.0, 10.0, n)
    rvec = rng.uniform(1e-3, 1.0, 3)
    tvec = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.01, 1.0)])
    K = np.array(
        [
            [rng.uniform(400, 1200), 0.0, rng.uniform(200, 400)],
            [0.0, rng.uniform(400, 1200), rng.uniform(200, 400)],
            [0.0, 0.0, 1.0],
        ]
    )
    R = cv2.Rodrigues(rvec)[0]
    uv = cv2.projectPoints(X, rvec, tvec, K, None)[0].reshape(-1, 2)
    uv += rng.normal(0.0, sigma, uv.shape)
    out = np.zeros(n, dtype=bool)
    out[rng.choice(n, size=int(round(outliers * n)), replace=False)] = True
    lo, hi = uv[~out].min(axis=0), uv[~out].max(axis=0)
    uv[out] = rng.uniform(lo, hi, (int(out.sum()), 2))
    return X, uv, K, R, tvec, out


def run(method: str, X, uv, K, threshold: float, iters: int):
    if method == SCGP:
        return solve_pnp_ransac(
            X, uv, K, None, iterationsCount=iters, reprojectionError=threshold, confidence=0.99
        )
    return cv2.solvePnPRansac(
        X,
        uv,
        K,
        None,
        iterationsCount=iters,
        reprojectionError=threshold,
        confidence=0.99,
        flags=CV2_METHODS[method],
    )


def errors(res, R, t, depth: float) -> tuple[float, float]:
    """Rotation error (degrees) and translation error over the scene's median depth."""
    ok, rvec, tvec = res[0], res[1], res[2]
    if not ok or rvec is None or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return np.inf, np.inf
    Re = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    cos = np.clip((np.trace(Re @ R.T) - 1.0) / 2.0, -1.0, 1.0)
    rot = float(np.degrees(np.arccos(cos)))
    tr = float(np.linalg.norm(np.ravel(tvec) - t) / depth)
    return rot, tr


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 settings, 5 runs")
    parser.add_argument("--runs", type=int, default=15, help="seeded scenes per setting")
    parser.add_argument("--iters", type=int, default=5000, help="iterationsCount of every method")
    parser.add_argument(
        "--repeat", type=int, default=3, help="timed calls of scgp_robust and USAC_MAGSAC"
    )
    args = parser.parse_args(argv)
    settings, runs = (QUICK_SETTINGS, 5) if args.quick else (SETTINGS, args.runs)
    repeat = 1 if args.quick else args.repeat
    cv2.setNumThreads(1)
    print("load average at the start (1/5/15 min):", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    methods = [*CV2_METHODS, SCGP]
    lines = [
        "| points | outliers | σ (px) | method | rot. err. median (°) | transl. err. median "
        "| success < 5 | success < 10 | time (ms) | time / USAC_MAGSAC |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    verdict = []
    t_start = time.perf_counter()
    with threadpool_limits(1):
        for n, share, sigma in settings:
            threshold = max(3.0 * sigma, 1.5)
            rec: dict[str, list[tuple[float, float, float]]] = {m: [] for m in methods}
            ratios = []
            for k in range(runs):
                rng = np.random.default_rng([n, int(100 * share), int(10 * sigma), k])
                X, uv, K, R, t, _ = scene(rng, n, share, sigma)
                depth = float(np.median((X @ R.T + t)[:, 2]))
                times = {}
                for method in methods:
                    # The ratio's two methods are timed best of `repeat`
                    # calls (the machine is shared); the others once.
                    reps = repeat if method in (SCGP, "USAC_MAGSAC") else 1
                    best = np.inf
                    for _ in range(reps):
                        t0 = time.perf_counter()
                        res = run(method, X, uv, K, threshold, args.iters)
                        best = min(best, time.perf_counter() - t0)
                    times[method] = best
                    rec[method].append((*errors(res, R, t, depth), times[method]))
                ratios.append(times[SCGP] / times["USAC_MAGSAC"])
            summary = {}
            for method in methods:
                r = np.array(rec[method])
                s5 = float(np.mean((r[:, 0] < 5) & (r[:, 1] < 0.05)))
                s10 = float(np.mean((r[:, 0] < 10) & (r[:, 1] < 0.10)))
                summary[method] = (np.median(r[:, 0]), np.median(r[:, 1]), s5, s10)
                ratio_txt = f"{np.median(ratios):.2f}" if method == SCGP else ""
                lines.append(
                    f"| {n} | {100 * share:.0f} % | {sigma:g} | {method} "
                    f"| {np.median(r[:, 0]):.3f} | {np.median(r[:, 1]):.4f} "
                    f"| {s5:.2f} | {s10:.2f} | {1e3 * np.median(r[:, 2]):.1f} | {ratio_txt} |"
                )
            best5 = max(summary[m][2] for m in CV2_METHODS)
            best10 = max(summary[m][3] for m in CV2_METHODS)
            mine = summary[SCGP]
            ok_s = mine[2] >= best5 and mine[3] >= best10
            ok_r = mine[0] <= summary["ITERATIVE"][0]
            ok_t = float(np.median(ratios)) <= 2.0
            of_medians = float(
                np.median(np.array(rec[SCGP])[:, 2]) / np.median(np.array(rec["USAC_MAGSAC"])[:, 2])
            )
            verdict.append(
                f"N={n} outliers={100 * share:.0f}% σ={sigma:g}: success "
                f"{mine[2]:.2f}/{mine[3]:.2f} vs best cv2 {best5:.2f}/{best10:.2f} "
                f"[{'ok' if ok_s else 'MISS'}]; rot. err. "
                f"{mine[0]:.3f}° vs ITERATIVE {summary['ITERATIVE'][0]:.3f}° "
                f"[{'ok' if ok_r else 'MISS'}]; time ratio {np.median(ratios):.2f} "
                f"[{'ok' if ok_t else 'MISS'}] (ratio of the median times {of_medians:.2f})"
            )
    finish(lines, verdict, t_start)


if __name__ == "__main__":
    main()
