"""Line fitting: SCGP against RANSAC, the paper's Fig. 6 experiment and a harder grid.

Setting (Olson et al., RSS 2005, Fig. 6): 200 points in [-1, 1]², of which
a share lie on a random line with isotropic Gaussian noise σ = 0.1 and the
rest are uniform outliers; every method gets the same number of line
hypotheses (minimal samples of 2 points). Methods:

* ``RANSAC (paper)``: the hypothesis with the most inliers, no refit;
* ``RANSAC + refit``: the same, then a total-least-squares refit on its inliers;
* ``sklearn RANSACRegressor``: ``RANSACRegressor(max_trials=M)`` on y(x);
* ``SCGP``: ``SCGPEstimator(model="line", n_hypotheses=M)``.

All use the inlier threshold 2.5 σ. Errors are absolute slope and
intercept errors (each capped at 10 so that a vertical mis-fit does not
turn a mean into infinity; the cap applies to every method alike).
Success: angle error < 5° and intercept error < 0.1.

Run ``python benchmarks/line_vs_ransac.py`` (about 3 minutes on 2 cores);
``--trials`` and ``--grid-trials`` trade time for precision. ``--timing``
only times the Fig. 6 fit on its own (`fit_timing`): ``SCGPEstimator.fit``,
the engine call it makes (`scgp_robust.engine.fit_model`) and their
difference (validation and the fitted attributes), with no other method
running in between (the table's column times each method between the
others, whose BLAS threads and caches it inherits).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from sklearn.linear_model import RANSACRegressor

from scgp_robust import SCGPEstimator
from scgp_robust.applications.line_fitting import ERROR_CAP, make_line_problem, ransac_line
from scgp_robust.models.line import Line2D

SIGMA = 0.1
THRESHOLD = 2.5 * SIGMA
LINE = Line2D()


def make_problem(rng: np.random.Generator, outlier_ratio: float):
    problem = make_line_problem(rng, outlier_ratio, n_points=200, sigma=SIGMA)
    return problem.points, problem.slope, problem.intercept


def ransac_slope_intercept(X: np.ndarray, n_hypotheses: int, seed: int, refit: bool):
    params = ransac_line(X, n_hypotheses, THRESHOLD, np.random.default_rng(seed), refit=refit)
    return LINE.slope_intercept(params)


def sklearn_line(X: np.ndarray, n_hypotheses: int, seed: int):
    reg = RANSACRegressor(max_trials=n_hypotheses, residual_threshold=THRESHOLD, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reg.fit(X[:, :1], X[:, 1])
    return float(reg.estimator_.coef_[0]), float(reg.estimator_.intercept_)


def scgp_line(X: np.ndarray, n_hypotheses: int, seed: int, **options):
    est = SCGPEstimator(
        model="line",
        residual_threshold=THRESHOLD,
        n_hypotheses=n_hypotheses,
        random_state=seed,
        **options,
    ).fit(X)
    params = est.model_
    if not options.get("refine", True):
        # The paper's SCGP: a least-squares line through the selected points.
        fitted = LINE.fit(X[est.inlier_mask_])
        params = params if fitted is None else fitted
    return LINE.slope_intercept(params)


METHODS = {
    "RANSAC (paper)": lambda X, m, seed: ransac_slope_intercept(X, m, seed, False),
    "RANSAC + refit": lambda X, m, seed: ransac_slope_intercept(X, m, seed, True),
    "sklearn RANSACRegressor": sklearn_line,
    "SCGP": scgp_line,
    # Ablations: what each lever of the engine is worth.
    "SCGP, no chance-level removal": lambda X, m, seed: scgp_line(X, m, seed, dc_offset=False),
    "SCGP as in the paper (one pass, no offset, no reselection)": lambda X, m, seed: scgp_line(
        X, m, seed, dc_offset=False, refine=False, resample_rounds=0
    ),
}


def fit_timing(trials: int, repeats: int, seed0: int) -> dict[str, float]:
    """Median ms of the Fig. 6 SCGP fit: the estimator, the engine, and their paired difference."""
    from scgp_robust.engine import fit_model

    problems = [make_problem(np.random.default_rng(seed0 + t), 0.5)[0] for t in range(trials)]
    for X in problems[:5]:  # warm-up: imports and caches
        scgp_line(X, 40, 0)
    est, eng = [], []
    for _ in range(repeats):
        for t, X in enumerate(problems):
            t0 = time.perf_counter()
            fit_model(LINE, X, residual_threshold=THRESHOLD, n_hypotheses=40, random_state=t)
            t1 = time.perf_counter()
            SCGPEstimator(
                model="line", residual_threshold=THRESHOLD, n_hypotheses=40, random_state=t
            ).fit(X)
            t2 = time.perf_counter()
            eng.append(t1 - t0)
            est.append(t2 - t1)
    e, g = 1000 * np.array(est), 1000 * np.array(eng)
    return {"fit": float(np.median(e)), "engine": float(np.median(g)),
            "overhead": float(np.median(e - g))}


def run_cell(outlier_ratio: float, n_hypotheses: int, trials: int, methods: list[str], seed0: int):
    errs = {name: [] for name in methods}
    times = {name: [] for name in methods}
    for trial in range(trials):
        rng = np.random.default_rng(seed0 + trial)
        X, slope, intercept = make_problem(rng, outlier_ratio)
        for name in methods:
            t0 = time.perf_counter()
            try:
                m, q = METHODS[name](X, n_hypotheses, seed0 + trial)
            except ValueError:
                m, q = np.inf, np.inf
            times[name].append(time.perf_counter() - t0)
            m, q = float(m), float(q)
            e_slope = min(abs(m - slope), ERROR_CAP) if np.isfinite(m) else ERROR_CAP
            e_int = min(abs(q - intercept), ERROR_CAP) if np.isfinite(q) else ERROR_CAP
            angle = np.degrees(abs(np.arctan(m) - np.arctan(slope))) if np.isfinite(m) else 90.0
            errs[name].append((e_slope, e_int, angle < 5 and e_int < 0.1))
    rows = {}
    for name in methods:
        e = np.array(errs[name], dtype=float)
        rows[name] = dict(
            slope_mae=e[:, 0].mean(),
            slope_std=e[:, 0].std(),
            int_mae=e[:, 1].mean(),
            int_std=e[:, 1].std(),
            success=e[:, 2].mean(),
            ms=1000 * float(np.median(times[name])),
        )
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=500, help="trials of the Fig. 6 setting")
    parser.add_argument("--grid-trials", type=int, default=200, help="trials per grid cell")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--ablations", action="store_true", help="also run SCGP without its levers in the grid"
    )
    parser.add_argument(
        "--timing", action="store_true", help="only time the Fig. 6 SCGP fit on its own"
    )
    args = parser.parse_args(argv)
    if args.timing:
        r = fit_timing(min(args.trials, 100), 10, args.seed)
        print(
            f"SCGPEstimator(model='line').fit, Fig. 6 setting: median {r['fit']:.3f} ms; "
            f"engine (fit_model) {r['engine']:.3f} ms; estimator overhead (median of the "
            f"paired differences) {r['overhead']:.3f} ms"
        )
        return {"timing": r}

    print(
        "## Fig. 6 setting: 200 points, 50 % outliers, σ = 0.1, 40 hypotheses, "
        f"{args.trials} trials\n"
    )
    print("| method | slope MAE (std) | intercept MAE (std) | success | median ms |")
    print("| --- | --- | --- | --- | --- |")
    fig6 = run_cell(0.5, 40, args.trials, list(METHODS)[:4], args.seed)
    for name, r in fig6.items():
        print(
            f"| {name} | {r['slope_mae']:.4f} ({r['slope_std']:.4f}) | "
            f"{r['int_mae']:.4f} ({r['int_std']:.4f}) | {r['success']:.3f} | {r['ms']:.2f} |"
        )

    grid_methods = ["RANSAC (paper)", "RANSAC + refit", "SCGP"]
    if args.ablations:
        grid_methods += list(METHODS)[4:]
    print(f"\n## Grid: outlier ratio × hypotheses, {args.grid_trials} trials per cell\n")
    print("| outliers | hypotheses | method | slope MAE | intercept MAE | success | median ms |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    grid = {}
    for ratio in (0.5, 0.7, 0.9):
        for n_hyp in (40, 200, 1000):
            cell = run_cell(ratio, n_hyp, args.grid_trials, grid_methods, args.seed + 10_000)
            grid[(ratio, n_hyp)] = cell
            for name, r in cell.items():
                print(
                    f"| {ratio:.0%} | {n_hyp} | {name} | {r['slope_mae']:.4f} | "
                    f"{r['int_mae']:.4f} | {r['success']:.3f} | {r['ms']:.2f} |"
                )
    return {"fig6": fig6, "grid": grid}


if __name__ == "__main__":
    main()
