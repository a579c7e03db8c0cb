"""Line fitting with SCGP against RANSAC: the experiment of Olson et al. (RSS 2005), Fig. 6.

200 points in [-1, 1]², half of them on a random line (slope in [-1, 1],
intercept in [-0.5, 0.5]) with isotropic Gaussian noise σ = 0.1, the rest
uniform outliers. Both methods get the same 40 line hypotheses budget
(minimal samples of 2 points) and the inlier threshold 2.5 σ:

* ``RANSAC``: the hypothesis with the most inliers, as in the paper (no refit);
* ``SCGP``: `scgp_robust.SCGPEstimator` with ``model="line"``.

The errors are the absolute slope and intercept errors, each capped at 10
(as in ``benchmarks/line_vs_ransac.py``) so that one vertical mis-fit does
not turn a mean into infinity. The demo and ``examples/line_fitting.py``
share this module.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scgp_robust._validation import check_fraction, check_int, check_threshold
from scgp_robust.estimators import SCGPEstimator
from scgp_robust.models.line import Line2D

__all__ = [
    "LineProblem",
    "LineFitExperiment",
    "make_line_problem",
    "ransac_line",
    "scgp_line",
    "run_line_experiment",
    "plot_line_run",
    "format_line_table",
]

_LINE = Line2D()
#: Cap of the slope and intercept errors (applied to every method alike).
ERROR_CAP = 10.0


@dataclass(frozen=True)
class LineProblem:
    """One random line-fitting problem.

    Attributes
    ----------
    points : ndarray of shape (N, 2)
    slope, intercept : float
        The true line ``y = slope x + intercept``.
    inlier_mask : ndarray of shape (N,), bool
        Points generated on the line.
    sigma : float
        Noise standard deviation of the inliers.
    """

    points: np.ndarray
    slope: float
    intercept: float
    inlier_mask: np.ndarray
    sigma: float


def make_line_problem(
    rng: np.random.Generator,
    outlier_ratio: float = 0.5,
    n_points: int = 200,
    sigma: float = 0.1,
) -> LineProblem:
    """Draw one problem of the Fig. 6 setting.

    Parameters
    ----------
    rng : numpy Generator
    outlier_ratio : float, default 0.5
    n_points : int, default 200
    sigma : float, default 0.1
        Isotropic noise of the inliers (along and across the line).

    Returns
    -------
    LineProblem
    """
    outlier_ratio = check_fraction(outlier_ratio, "outlier_ratio", inclusive_high=False)
    n_points = check_int(n_points, "n_points", minimum=4)
    sigma = check_threshold(sigma, "sigma")
    slope = float(rng.uniform(-1, 1))
    intercept = float(rng.uniform(-0.5, 0.5))
    n_out = int(round(outlier_ratio * n_points))
    n_in = n_points - n_out
    x = rng.uniform(-1, 1, n_in)
    direction = np.array([1.0, slope]) / np.hypot(1.0, slope)
    normal = np.array([-direction[1], direction[0]])
    on_line = np.c_[x, slope * x + intercept]
    noisy = (
        on_line
        + rng.normal(0, sigma, (n_in, 1)) * normal
        + rng.normal(0, sigma, (n_in, 1)) * direction
    )
    points = np.vstack([noisy, rng.uniform(-1, 1, (n_out, 2))])
    truth = np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]
    perm = rng.permutation(n_points)
    return LineProblem(points[perm], slope, intercept, truth[perm], sigma)


def ransac_line(
    points: np.ndarray,
    n_hypotheses: int,
    threshold: float,
    rng: np.random.Generator,
    refit: bool = False,
) -> np.ndarray:
    """Plain RANSAC over ``n_hypotheses`` minimal samples (vectorized).

    Returns
    -------
    ndarray of shape (3,)
        Line parameters ``[a, b, c]`` (``a x + b y + c = 0``, unit normal).
    """
    idx = rng.integers(0, len(points), size=(n_hypotheses, 2))
    idx = idx[idx[:, 0] != idx[:, 1]]
    samples = points[idx]
    samples = samples[~_LINE.is_degenerate(samples)]
    params = _LINE.solve_minimal(samples)
    counts = (_LINE.residuals(params, points) <= threshold).sum(axis=1)
    best = params[int(np.argmax(counts))]
    if refit:
        fitted = _LINE.fit(points[_LINE.residuals(best, points) <= threshold])
        if fitted is not None:
            best = fitted
    return best


def scgp_line(points: np.ndarray, n_hypotheses: int, threshold: float, seed: int) -> np.ndarray:
    """SCGP line fit with the same hypothesis budget.

    Returns
    -------
    ndarray of shape (3,)
    """
    est = SCGPEstimator(
        model="line", residual_threshold=threshold, n_hypotheses=n_hypotheses, random_state=seed
    ).fit(points)
    return est.model_


def _errors(params: np.ndarray, problem: LineProblem) -> tuple[float, float]:
    m, q = _LINE.slope_intercept(params)
    m, q = float(m), float(q)
    e_slope = min(abs(m - problem.slope), ERROR_CAP) if np.isfinite(m) else ERROR_CAP
    e_int = min(abs(q - problem.intercept), ERROR_CAP) if np.isfinite(q) else ERROR_CAP
    return e_slope, e_int


@dataclass
class LineFitExperiment:
    """Result of `run_line_experiment`.

    Attributes
    ----------
    table : dict
        ``{method: {"slope_mae", "slope_std", "intercept_mae",
        "intercept_std", "ms"}}`` over all trials.
    typical : LineProblem
        The problem of the typical run (the first trial).
    typical_fits : dict
        ``{method: params}`` on the typical problem.
    trials, n_hypotheses : int
    threshold : float
    """

    table: dict
    typical: LineProblem
    typical_fits: dict
    trials: int
    n_hypotheses: int
    threshold: float
    errors: dict = field(repr=False, default_factory=dict)


METHODS = ("SCGP", "RANSAC")


def run_line_experiment(
    trials: int = 200,
    *,
    outlier_ratio: float = 0.5,
    n_hypotheses: int = 40,
    sigma: float = 0.1,
    seed: int = 0,
) -> LineFitExperiment:
    """Run the Fig. 6 comparison over ``trials`` random problems.

    Trial ``k`` uses the problem seed ``seed + k`` and the same seed for
    both methods' sampling, so runs are reproducible.

    Returns
    -------
    LineFitExperiment
    """
    trials = check_int(trials, "trials", minimum=1)
    threshold = 2.5 * sigma
    errs: dict[str, list] = {m: [] for m in METHODS}
    times: dict[str, list] = {m: [] for m in METHODS}
    typical_fits: dict[str, np.ndarray] = {}
    typical = None
    for k in range(trials):
        problem = make_line_problem(np.random.default_rng(seed + k), outlier_ratio, sigma=sigma)
        for method in METHODS:
            t0 = time.perf_counter()
            try:
                if method == "SCGP":
                    params = scgp_line(problem.points, n_hypotheses, threshold, seed + k)
                else:
                    params = ransac_line(
                        problem.points, n_hypotheses, threshold, np.random.default_rng(seed + k)
                    )
            except ValueError:  # no model: count as the capped error
                params = np.array([np.nan, np.nan, np.nan])
            times[method].append(time.perf_counter() - t0)
            errs[method].append(_errors(params, problem))
            if k == 0:
                typical_fits[method] = params
        if k == 0:
            typical = problem
    table = {}
    for method in METHODS:
        e = np.asarray(errs[method])
        table[method] = {
            "slope_mae": float(e[:, 0].mean()),
            "slope_std": float(e[:, 0].std()),
            "intercept_mae": float(e[:, 1].mean()),
            "intercept_std": float(e[:, 1].std()),
            "ms": 1000.0 * float(np.median(times[method])),
        }
    assert typical is not None
    return LineFitExperiment(
        table=table,
        typical=typical,
        typical_fits=typical_fits,
        trials=trials,
        n_hypotheses=n_hypotheses,
        threshold=threshold,
        errors={m: np.asarray(v) for m, v in errs.items()},
    )


def format_line_table(exp: LineFitExperiment) -> str:
    """The MAE table as Markdown (the paper's Fig. 6 numbers).

    Returns
    -------
    str
    """
    lines = [
        f"Fig. 6 setting: {exp.trials} trials, {exp.n_hypotheses} hypotheses, "
        f"threshold {exp.threshold:g}",
        "",
        "| method | slope MAE (std) | intercept MAE (std) | median ms |",
        "| --- | --- | --- | --- |",
    ]
    for method, r in exp.table.items():
        lines.append(
            f"| {method} | {r['slope_mae']:.4f} ({r['slope_std']:.4f}) | "
            f"{r['intercept_mae']:.4f} ({r['intercept_std']:.4f}) | {r['ms']:.2f} |"
        )
    return "\n".join(lines)


def plot_line_run(exp: LineFitExperiment, path: str | Path) -> Path:
    """Plot the typical run (points, true inliers, SCGP, RANSAC, truth) and the MAE bars.

    Parameters
    ----------
    exp : LineFitExperiment
    path : str or Path
        Output PNG.

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prob = exp.typical
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.8), width_ratios=[1.25, 1])
    pts, truth = prob.points, prob.inlier_mask
    ax.scatter(*pts[~truth].T, s=12, c="0.6", label="outliers", zorder=1)
    ax.scatter(*pts[truth].T, s=12, c="tab:blue", label="true inliers", zorder=2)
    xs = np.array([-1.0, 1.0])
    ax.plot(xs, prob.slope * xs + prob.intercept, "k--", lw=2, label="truth", zorder=3)
    styles = {"SCGP": ("tab:green", "-"), "RANSAC": ("tab:red", "-.")}
    for method, params in exp.typical_fits.items():
        m, q = _LINE.slope_intercept(params)
        if np.isfinite(m):
            e_s, e_i = _errors(params, prob)
            color, ls = styles.get(method, ("tab:purple", ":"))
            ax.plot(
                xs, m * xs + q, color=color, ls=ls, lw=2, zorder=4,
                label=f"{method} (slope err {e_s:.3f}, int. err {e_i:.3f})",
            )
    ax.set(xlim=(-1.05, 1.05), ylim=(-1.05, 1.05), xlabel="x", ylabel="y", aspect="equal")
    ax.set_title(f"One typical run: {truth.sum()} inliers, {(~truth).sum()} outliers, σ = "
                 f"{prob.sigma:g}")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)

    methods = list(exp.table)
    x = np.arange(2)
    width = 0.38
    for i, method in enumerate(methods):
        r = exp.table[method]
        color = styles.get(method, ("tab:purple", ":"))[0]
        bx.bar(
            x + (i - 0.5) * width,
            [r["slope_mae"], r["intercept_mae"]],
            width,
            yerr=[r["slope_std"], r["intercept_std"]],
            capsize=4,
            color=color,
            alpha=0.85,
            label=method,
        )
    bx.set_xticks(x, ["slope", "intercept"])
    bx.set_ylabel("mean absolute error (± std)")
    bx.set_ylim(bottom=0)
    bx.set_title(f"MAE over {exp.trials} trials, {exp.n_hypotheses} hypotheses each")
    bx.legend()
    bx.grid(axis="y", alpha=0.3)
    fig.suptitle("Line fitting: SCGP vs RANSAC (Olson et al. 2005, Fig. 6)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
