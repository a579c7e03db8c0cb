"""The ``scgp-robust demo``: SCGP against the usual robust estimators on built-in data.

Every task runs on data that ship with an installed package, so nothing is
downloaded:

* line: the paper's Fig. 6 setting (synthetic), against RANSAC with the
  same hypotheses;
* homography: ``skimage.data.astronaut()`` and a warped copy, against
  ``cv2.findHomography`` with USAC_MAGSAC;
* fundamental: ``skimage.data.stereo_motorcycle()``, against
  ``cv2.findFundamentalMat`` with USAC_MAGSAC;
* plane: the Motorcycle point cloud, against Open3D's ``segment_plane``;
* registration: the Motorcycle cloud and a moved, resampled, noisy copy,
  against Open3D's ``registration_ransac_based_on_correspondence``;
* range SLAM: a simulated range-only survey (paper, Section V-A), against
  a median-window filter;
* data association: the paper's corner association (Section V-C).

A task whose optional dependency (OpenCV, Open3D, scikit-image) is missing
is reported as skipped. `run_demo` returns the summary; the CLI prints it
as a table and writes ``summary.json`` and one PNG per task.

Errors are measured against the known truth wherever there is one:

* homography: mean transfer error (px) of a grid over the image between
  the estimated and the true homography;
* fundamental: the pair is rectified, so a correct match has
  ``y_left = y_right`` and the true F is ``[e₁]ₓ``; the error is the median
  Sampson distance (px), under the *estimated* F, of the matches that are
  correct by that test (``|y_left − y_right| ≤ 1 px``);
* plane: RMS distance (mm) of the inliers to the plane (no ground truth);
* registration: rotation error (degrees) of the estimated motion (the
  translation error is in ``summary.json``);
* range SLAM: labelling error of the ranges (1 - F1 against the simulated
  truth); the mean beacon position error after locating the beacons from
  the accepted ranges is in ``summary.json``.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MethodResult",
    "TaskResult",
    "TASKS",
    "run_demo",
    "format_summary",
    "sift_matches",
    "plot_matches",
]


@dataclass
class MethodResult:
    """One method's result on one task.

    Attributes
    ----------
    name : str
    error : float or None
        The task's error measure (see the module docstring); None if unknown.
    inliers : int or None
    time_s : float
        Wall time of the estimation alone (features excluded).
    detail : dict
        Further numbers (written to ``summary.json``).
    """

    name: str
    error: float | None
    inliers: int | None
    time_s: float
    detail: dict = field(default_factory=dict)


@dataclass
class TaskResult:
    """Outcome of one demo task.

    Attributes
    ----------
    task : str
    status : {"ok", "skipped", "failed"}
    metric : str
        What ``error`` measures, with its unit.
    scgp, baseline : MethodResult or None
    note : str
        Why a task was skipped or failed, or a remark.
    figures : list of str
        File names of the pictures written (relative to the output folder).
    """

    task: str
    status: str
    metric: str = ""
    scgp: MethodResult | None = None
    baseline: MethodResult | None = None
    note: str = ""
    figures: list = field(default_factory=list)


class _Skip(Exception):
    """A task cannot run here (missing optional dependency or module)."""


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _need(module: str, extra: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise _Skip(f"needs {module.split('.')[0]} (pip install 'scgp_robust[{extra}]')") from None


#: How the demo times a method: one cold call (imports, allocator and cache
#: warm-up; its result is the one reported), then the median of up to
#: `TIMING_REPEATS` warm calls within `TIMING_BUDGET_S`, as the benchmarks do.
TIMING_REPEATS = 5
TIMING_BUDGET_S = 3.0
TIMING_NOTE = (
    "ms: median of up to 5 warm calls after one cold call (estimation only: "
    "features, down-sampling and I/O excluded)"
)


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    """Run ``fn`` cold once, return its result and the median time of warm calls.

    A single cold call measures first-call costs (lazy imports, BLAS thread
    start-up, page faults) that a user running many problems pays once; the
    methods compared here would be ranked by them, not by their speed.
    """
    out = fn()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < TIMING_REPEATS and (
        not times or time.perf_counter() - start < TIMING_BUDGET_S
    ):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return out, float(np.median(times))


# --------------------------------------------------------------------------- shared image helpers


def sift_matches(
    img1: np.ndarray, img2: np.ndarray, *, ratio: float = 0.9, n_features: int = 3000
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SIFT keypoints of two grayscale images, matched with Lowe's ratio test.

    Parameters
    ----------
    img1, img2 : ndarray of shape (H, W), uint8
    ratio : float, default 0.9
        A loose ratio keeps many wrong matches: a robust estimator's job.
    n_features : int, default 3000

    Returns
    -------
    pts1, pts2 : ndarray of shape (N, 2)
    scores : ndarray of shape (N,)
        Match qualities, higher is better (``1 - d1 / d2``).
    """
    import cv2

    from .opencv import points_from_matches

    sift = cv2.SIFT_create(nfeatures=n_features)
    k1, d1 = sift.detectAndCompute(img1, None)
    k2, d2 = sift.detectAndCompute(img2, None)
    if d1 is None or d2 is None or len(k1) < 2 or len(k2) < 2:
        empty = np.empty((0, 2))
        return empty, empty, np.empty(0)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    knn = [m for m in knn if len(m) == 2]
    return points_from_matches(k1, k2, knn, ratio=ratio)


def plot_matches(
    img1: np.ndarray,
    img2: np.ndarray,
    pts1: np.ndarray,
    pts2: np.ndarray,
    inliers: np.ndarray,
    path: str | Path,
    *,
    title: str,
    max_lines: int = 150,
    seed: int = 0,
    polygons: list | None = None,
    xlabel: str = "x (px): first image | second image",
) -> Path:
    """Side-by-side picture of matches: inliers green, rejected matches red.

    Parameters
    ----------
    img1, img2 : ndarray, grayscale
    pts1, pts2 : ndarray of shape (N, 2)
    inliers : ndarray of shape (N,), bool
    path : str or Path
    title : str
    xlabel : str
        Label of the x axis.
    max_lines : int
        At most this many lines of each kind are drawn (a random subset), so
        that the picture stays readable.
    polygons : list of (points (K, 2) in image 2, style dict), optional
        Outlines drawn on the second image (e.g. the image border mapped by
        the estimated and the true homography).

    Returns
    -------
    Path
    """
    plt = _plt()
    h1, w1 = img1.shape[:2]
    h2, w2 = img2.shape[:2]
    canvas = np.full((max(h1, h2), w1 + w2), 255, dtype=np.uint8)
    canvas[:h1, :w1] = img1
    canvas[:h2, w1:] = img2
    fig, ax = plt.subplots(figsize=(12, 12 * canvas.shape[0] / canvas.shape[1] + 0.8))
    ax.imshow(canvas, cmap="gray", vmin=0, vmax=255)
    rng = np.random.default_rng(seed)
    inliers = np.asarray(inliers, dtype=bool)
    for sel, color, label in ((~inliers, "tab:red", "rejected"), (inliers, "lime", "inliers")):
        idx = np.flatnonzero(sel)
        if idx.size > max_lines:
            idx = rng.choice(idx, max_lines, replace=False)
        if idx.size:
            xs = np.stack([pts1[idx, 0], pts2[idx, 0] + w1])
            ys = np.stack([pts1[idx, 1], pts2[idx, 1]])
            ax.plot(xs, ys, color=color, lw=0.6, alpha=0.7)
            ax.plot([], [], color=color, lw=2, label=f"{label} ({int(sel.sum())})")
    for poly, style in polygons or []:
        closed = np.vstack([poly, poly[:1]])
        ax.plot(closed[:, 0] + w1, closed[:, 1], **style)
    ax.set_xlim(0, w1 + w2)
    ax.set_ylim(canvas.shape[0], 0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("y (px)")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=9, framealpha=0.9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


# --------------------------------------------------------------------------- tasks


def task_line(out: Path, quick: bool, seed: int) -> TaskResult:
    """Fig. 6: line fitting, SCGP vs RANSAC with the same hypothesis budget."""
    from .applications.line_fitting import plot_line_run, run_line_experiment

    trials = 30 if quick else 200
    exp = run_line_experiment(trials, seed=seed)  # times each of its trials itself
    plot_line_run(exp, out / "line_fitting.png")
    rows = {}
    for method in ("SCGP", "RANSAC"):
        r = exp.table[method]
        rows[method] = MethodResult(
            name=method if method == "SCGP" else "RANSAC (same 40 hypotheses)",
            error=r["slope_mae"],
            inliers=None,
            time_s=r["ms"] / 1000.0,
            detail=dict(r),
        )
    return TaskResult(
        task="line (Fig. 6)",
        status="ok",
        metric=f"slope MAE over {trials} trials",
        scgp=rows["SCGP"],
        baseline=rows["RANSAC"],
        figures=["line_fitting.png"],
    )


def task_homography(out: Path, quick: bool, seed: int) -> TaskResult:
    """A real photo and a perspective-warped copy: SIFT matches, homography."""
    cv2 = _need("cv2", "opencv")
    skdata = _need("skimage.data", "demo")
    from .opencv import find_homography

    img = cv2.cvtColor(skdata.astronaut(), cv2.COLOR_RGB2GRAY)
    h, w = img.shape
    H_true = np.array([[0.85, 0.18, 40.0], [-0.12, 0.92, 60.0], [3e-4, 2e-4, 1.0]])
    warped = cv2.warpPerspective(img, H_true, (w, h))
    rng = np.random.default_rng(seed)
    # Sensor noise, so the copy is not a pixel-exact resampling.
    warped = np.clip(warped + rng.normal(0, 3, warped.shape), 0, 255).astype(np.uint8)
    src, dst, scores = sift_matches(img, warped, n_features=1500 if quick else 3000)
    gy, gx = np.mgrid[0:h:32, 0:w:32]
    grid = np.c_[gx.ravel(), gy.ravel()].astype(np.float64)

    def transfer_error(H: np.ndarray | None) -> float | None:
        if H is None:
            return None
        a = cv2.perspectiveTransform(grid[:, None], H)[:, 0]
        b = cv2.perspectiveTransform(grid[:, None], H_true)[:, 0]
        return float(np.mean(np.linalg.norm(a - b, axis=1)))

    true_in = (
        np.linalg.norm(cv2.perspectiveTransform(src[:, None], H_true)[:, 0] - dst, axis=1) <= 3
    )
    (H_s, m_s), t_s = _timed(
        lambda: find_homography(src, dst, cv2.RANSAC, 3.0, scores=scores, random_state=seed)
    )
    (H_c, m_c), t_c = _timed(lambda: cv2.findHomography(src, dst, cv2.USAC_MAGSAC, 3.0))
    m_s = m_s.ravel().astype(bool)
    m_c = (m_c.ravel().astype(bool) if m_c is not None else np.zeros(len(src), bool))

    def detail(mask: np.ndarray) -> dict:
        return {
            "matches": int(len(src)),
            "true_inliers": int(true_in.sum()),
            "precision": float((mask & true_in).sum() / max(mask.sum(), 1)),
            "recall": float((mask & true_in).sum() / max(true_in.sum(), 1)),
        }

    border = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
    polys = [(cv2.perspectiveTransform(border[:, None], H_true)[:, 0],
              {"color": "yellow", "ls": "--", "lw": 2, "label": "true border"})]
    if H_s is not None:
        polys.append((cv2.perspectiveTransform(border[:, None], H_s)[:, 0],
                      {"color": "cyan", "lw": 1.5, "label": "SCGP border"}))
    e_s, e_c = transfer_error(H_s), transfer_error(H_c)
    plot_matches(
        img, warped, src, dst, m_s, out / "homography.png",
        title=(
            f"Homography by SCGP: {int(m_s.sum())} of {len(src)} SIFT matches kept, "
            f"transfer error {e_s:.2f} px (MAGSAC {e_c:.2f} px)"
            if e_s is not None and e_c is not None
            else "Homography by SCGP"
        ),
        polygons=polys, seed=seed, xlabel="x (px): original photo | warped, noisy copy",
    )
    return TaskResult(
        task="homography",
        status="ok",
        metric="mean transfer error vs true H (px)",
        scgp=MethodResult("SCGP find_homography", e_s, int(m_s.sum()), t_s, detail(m_s)),
        baseline=MethodResult("cv2 USAC_MAGSAC", e_c, int(m_c.sum()), t_c, detail(m_c)),
        figures=["homography.png"],
    )


def _sampson(F: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    x1 = np.c_[p1, np.ones(len(p1))]
    x2 = np.c_[p2, np.ones(len(p2))]
    Fx1 = x1 @ F.T
    Ftx2 = x2 @ F
    num = np.sum(x2 * Fx1, axis=1)
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-300))


def task_fundamental(out: Path, quick: bool, seed: int) -> TaskResult:
    """The rectified Middlebury Motorcycle pair: fundamental matrix from SIFT matches."""
    cv2 = _need("cv2", "opencv")
    skdata = _need("skimage.data", "demo")
    from .opencv import find_fundamental_mat

    left, right, _disp = skdata.stereo_motorcycle()
    L = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    R = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    p1, p2, scores = sift_matches(L, R, n_features=1500 if quick else 3000)
    dy = np.abs(p1[:, 1] - p2[:, 1])
    correct = dy <= 1.0
    thr = 1.0
    (F_s, m_s), t_s = _timed(
        lambda: find_fundamental_mat(p1, p2, cv2.FM_RANSAC, thr, scores=scores,
                                     random_state=seed)
    )
    (F_c, m_c), t_c = _timed(
        lambda: cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, thr, 0.999, 10000)
    )
    m_s = m_s.ravel().astype(bool)
    m_c = m_c.ravel().astype(bool) if m_c is not None else np.zeros(len(p1), bool)
    if F_c is not None:
        F_c = F_c[:3]  # cv2 may stack several 7-point solutions

    def result(name: str, F: np.ndarray | None, mask: np.ndarray, t: float) -> MethodResult:
        err = float(np.median(_sampson(F, p1[correct], p2[correct]))) if F is not None else None
        return MethodResult(
            name, err, int(mask.sum()), t,
            {
                "matches": int(len(p1)),
                "correct_matches": int(correct.sum()),
                "precision": float((mask & correct).sum() / max(mask.sum(), 1)),
                "recall": float((mask & correct).sum() / max(correct.sum(), 1)),
                "inlier_median_dy_px": float(np.median(dy[mask])) if mask.any() else None,
            },
        )

    r_s = result("SCGP find_fundamental_mat", F_s, m_s, t_s)
    r_c = result("cv2 USAC_MAGSAC", F_c, m_c, t_c)

    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(12, 8.5), height_ratios=[2.2, 1])
    canvas = np.hstack([L, R])
    ax = axes[0]
    ax.imshow(canvas, cmap="gray")
    rng = np.random.default_rng(seed)
    for sel, color, label in ((~m_s, "tab:red", "rejected"), (m_s, "lime", "SCGP inliers")):
        idx = np.flatnonzero(sel)
        if idx.size > 200:
            idx = rng.choice(idx, 200, replace=False)
        if idx.size:
            ax.plot(np.stack([p1[idx, 0], p2[idx, 0] + L.shape[1]]),
                    np.stack([p1[idx, 1], p2[idx, 1]]), color=color, lw=0.6, alpha=0.7)
        ax.plot([], [], color=color, lw=2, label=f"{label} ({int(sel.sum())})")
    ax.set_title(
        f"Fundamental matrix on the rectified Motorcycle pair: {len(p1)} SIFT matches, "
        f"{int(correct.sum())} with |y_L − y_R| ≤ 1 px"
    )
    ax.set_xlabel("x (px): left image | right image")
    ax.set_ylabel("y (px)")
    ax.legend(loc="lower right", fontsize=9)
    bx = axes[1]
    bins = np.logspace(-3, np.log10(max(dy.max(), 10) + 1), 40)
    bx.hist(np.maximum(dy[m_s], 1e-3), bins=bins, alpha=0.6, color="tab:green",
            label=f"SCGP inliers (precision {r_s.detail['precision']:.3f})")
    bx.hist(np.maximum(dy[m_c], 1e-3), bins=bins, histtype="step", lw=2, color="tab:blue",
            label=f"MAGSAC inliers (precision {r_c.detail['precision']:.3f})")
    bx.axvline(1.0, color="k", ls="--", lw=1, label="1 px (correct-match test)")
    bx.set_xscale("log")
    bx.set_xlabel("|y_left − y_right| of the selected matches (px)")
    bx.set_ylabel("matches")
    bx.set_title("Vertical disparity of the kept matches (0 for a correct match, rectified pair)")
    bx.legend(fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "fundamental.png", dpi=100)
    plt.close(fig)
    return TaskResult(
        task="fundamental",
        status="ok",
        metric="median Sampson error of correct matches (px)",
        scgp=r_s,
        baseline=r_c,
        figures=["fundamental.png"],
    )


def _view(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-like view of a cloud in the left camera frame (x right, y down)."""
    return points[:, 0] / points[:, 2], -points[:, 1] / points[:, 2]


def task_plane(out: Path, quick: bool, seed: int) -> TaskResult:
    """Plane segmentation on the real Motorcycle cloud (3 planes, largest first)."""
    o3d = _need("open3d", "open3d")
    _need("skimage.data", "demo")
    from .datasets import motorcycle_point_cloud
    from .open3d import segment_planes

    points, colors = motorcycle_point_cloud(stride=6 if quick else 4)
    thr = 0.01  # 1 cm, in metres
    k = 3
    planes_s, t_s = _timed(lambda: segment_planes(points, thr, max_planes=k, seed=seed))

    def o3d_planes() -> list:
        o3d.utility.random.seed(seed)
        remaining = np.arange(len(points))
        found = []
        for _ in range(k):
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[remaining]))
            model, idx = pcd.segment_plane(thr, 3, 1000)
            found.append((np.asarray(model), remaining[np.asarray(idx, dtype=np.int64)]))
            remaining = np.delete(remaining, idx)
        return found

    planes_c, t_c = _timed(o3d_planes)
    t_c1 = t_c / k

    def rms_mm(model: np.ndarray, idx: Any) -> float:
        idx = np.asarray(idx, dtype=np.int64)
        d = points[idx] @ model[:3] + model[3]
        return float(1000 * np.sqrt(np.mean(d**2))) if idx.size else float("nan")

    def result(name: str, planes: list, t: float) -> MethodResult:
        model, idx = planes[0]
        return MethodResult(
            name, rms_mm(model, idx), len(idx), t,
            {
                "points": int(len(points)),
                "plane": [float(v) for v in model],
                "planes_inliers": [len(i) for _, i in planes],
                "time_all_planes_s": t,
            },
        )

    # The time column is per plane, comparable with one segment_plane call.
    r_s = result("SCGP segment_plane", planes_s, t_s / max(len(planes_s), 1))
    r_c = result("Open3D segment_plane", planes_c, t_c1)
    n_s = np.asarray(planes_s[0][0][:3])
    n_c = np.asarray(planes_c[0][0][:3])
    angle = float(np.degrees(np.arccos(min(1.0, abs(float(n_s @ n_c))))))
    r_s.detail["angle_to_open3d_deg"] = angle

    plt = _plt()
    u, v = _view(points)
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2), sharey=True)
    palette = ["tab:red", "tab:blue", "tab:orange"]
    for ax, planes, label in ((axes[0], planes_s, "SCGP"), (axes[1], planes_c, "Open3D RANSAC")):
        ax.scatter(u, v, c=colors, s=1.5, alpha=0.35, rasterized=True)
        for j, (_model, idx) in enumerate(planes):
            idx = np.asarray(idx, dtype=np.int64)
            ax.scatter(
                u[idx], v[idx], s=1.5, c=palette[j % 3], label=f"plane {j + 1}: {len(idx)} pts"
            )
        ax.set_aspect("equal")
        ax.set_xlabel("x / z (camera view)")
        ax.set_title(f"{label}: {len(planes)} planes, threshold 1 cm")
        ax.legend(loc="lower left", fontsize=8, markerscale=6, framealpha=0.9)
    axes[0].set_ylabel("−y / z")
    fig.suptitle(
        f"Plane segmentation of the Motorcycle cloud ({len(points)} points); "
        f"dominant planes {angle:.2f}° apart"
    )
    fig.tight_layout()
    fig.savefig(out / "plane.png", dpi=100)
    plt.close(fig)
    return TaskResult(
        task="plane",
        status="ok",
        metric="RMS inlier distance (mm), dominant plane",
        scgp=r_s,
        baseline=r_c,
        figures=["plane.png"],
    )


def fpfh(pcd: Any, voxel: float) -> Any:
    """Normals and FPFH features of a (down-sampled) Open3D cloud.

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud
        Modified: normals are estimated in place.
    voxel : float
        Voxel size; the normal radius is 2 voxels, the feature radius 5.

    Returns
    -------
    open3d.pipelines.registration.Feature
    """
    import open3d as o3d

    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    return o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    )


def rotation_error_deg(R_est: np.ndarray, R_true: np.ndarray) -> float:
    """Angle of ``R_est R_trueᵀ`` in degrees."""
    c = (np.trace(R_est @ R_true.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def task_registration(out: Path, quick: bool, seed: int) -> TaskResult:
    """Global registration of the Motorcycle cloud onto a moved, resampled, noisy copy."""
    o3d = _need("open3d", "open3d")
    _need("skimage.data", "demo")
    from .datasets import motorcycle_point_cloud
    from .open3d import match_features, registration_based_on_feature_matching

    reg = o3d.pipelines.registration
    rng = np.random.default_rng(seed)
    points, _ = motorcycle_point_cloud(stride=4)
    voxel = 0.05 if quick else 0.03
    T_true = np.eye(4)
    T_true[:3, :3] = o3d.geometry.get_rotation_matrix_from_xyz((0.15, 0.5, -0.1))
    T_true[:3, 3] = [0.4, -0.2, 0.3]
    # Two different 70 % subsets, so no point exists in both clouds; noise on the target.
    pick_s = rng.random(len(points)) < 0.7
    pick_t = rng.random(len(points)) < 0.7
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[pick_s]))
    tgt_pts = points[pick_t] + rng.normal(0, voxel / 6, (int(pick_t.sum()), 3))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt_pts))
    tgt.transform(T_true)
    src = src.voxel_down_sample(voxel)
    tgt = tgt.voxel_down_sample(voxel)
    f_s, f_t = fpfh(src, voxel), fpfh(tgt, voxel)
    dist = 1.5 * voxel
    res_s, t_s = _timed(
        lambda: registration_based_on_feature_matching(
            src, tgt, f_s, f_t, True, dist, seed=seed, result_correspondences="nearest"
        )
    )
    corres = match_features(np.asarray(f_s.data).T, np.asarray(f_t.data).T, True)

    def o3d_ransac() -> Any:
        o3d.utility.random.seed(seed)
        return reg.registration_ransac_based_on_correspondence(
            src, tgt, o3d.utility.Vector2iVector(corres), dist,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(100000, 0.999),
        )

    res_c, t_c = _timed(o3d_ransac)

    def result(name: str, res: Any, t: float) -> MethodResult:
        T = np.asarray(res.transformation)
        return MethodResult(
            name, rotation_error_deg(T[:3, :3], T_true[:3, :3]), len(res.correspondence_set), t,
            {
                "translation_error_mm": float(1000 * np.linalg.norm(T[:3, 3] - T_true[:3, 3])),
                "fitness": float(res.fitness),
                "inlier_rmse_mm": float(1000 * res.inlier_rmse),
                "correspondences": int(len(corres)),
                "voxel_m": voxel,
            },
        )

    r_s = result("SCGP registration", res_s, t_s)
    r_c = result("Open3D RANSAC", res_c, t_c)

    plt = _plt()
    P = np.asarray(src.points)
    Q = np.asarray(tgt.points)
    fig, axes = plt.subplots(1, 3, figsize=(15, 5), sharex=True, sharey=True)
    panels = [("before (identity)", np.eye(4), None),
              (f"SCGP: rot. err {r_s.error:.2f}°, "
               f"trans. err {r_s.detail['translation_error_mm']:.1f} mm", res_s.transformation,
               r_s),
              (f"Open3D RANSAC: rot. err {r_c.error:.2f}°, "
               f"trans. err {r_c.detail['translation_error_mm']:.1f} mm", res_c.transformation,
               r_c)]
    for ax, (title, T, _r) in zip(axes, panels, strict=True):
        T = np.asarray(T)
        moved = P @ T[:3, :3].T + T[:3, 3]
        ax.scatter(Q[:, 0], Q[:, 2], s=1, c="tab:blue", alpha=0.4, label="target", rasterized=True)
        ax.scatter(moved[:, 0], moved[:, 2], s=1, c="tab:orange", alpha=0.4,
                   label="source (moved)", rasterized=True)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal")
        ax.legend(loc="upper right", markerscale=8, fontsize=8)
    axes[0].set_ylabel("z (m), top view")
    fig.suptitle(
        f"FPFH registration of the Motorcycle cloud: {len(P)} / {len(Q)} points, "
        f"{len(corres)} mutual feature matches"
    )
    fig.tight_layout()
    fig.savefig(out / "registration.png", dpi=100)
    plt.close(fig)
    return TaskResult(
        task="registration",
        status="ok",
        metric="rotation error (deg)",
        scgp=r_s,
        baseline=r_c,
        figures=["registration.png"],
    )


def task_range_slam(out: Path, quick: bool, seed: int) -> TaskResult:
    """Range-only SLAM outlier rejection (paper, Section V-A), batch filter."""
    try:
        from .applications import range_slam as rs
    except ImportError as exc:
        raise _Skip(f"range_slam application not available ({exc})") from None
    survey = rs.simulate_range_survey(seed, duration=1800.0 if quick else 3600.0)
    truth = survey.is_inlier
    filt = rs.RangeOutlierFilter()
    lab_s, t_s = _timed(lambda: filt.filter_batch(survey))
    lab_c, t_c = _timed(lambda: rs.median_window_filter(survey))

    def result(name: str, labels: np.ndarray, t: float) -> tuple[MethodResult, Any]:
        scores = rs.label_scores(labels, truth)
        est = rs.locate_beacons(survey, labels)
        errs = est.errors(survey.beacons)
        mean_err = float(np.nanmean(errs)) if np.isfinite(errs).any() else None
        # The filter's job is labelling ranges; beacon error is dominated by the
        # dead-reckoning drift, so it goes in the details, not the headline.
        f1 = 2 * scores.precision * scores.recall / max(scores.precision + scores.recall, 1e-12)
        return (
            MethodResult(
                name, 1.0 - f1, scores.n_accepted, t,
                {"precision": scores.precision, "recall": scores.recall,
                 "mean_beacon_error_m": mean_err,
                 "genuine": scores.n_true, "measurements": int(survey.n_measurements),
                 "beacon_errors_m": [float(e) for e in errs]},
            ),
            est,
        )

    (r_s, est_s), (r_c, est_c) = result("SCGP filter", lab_s, t_s), result(
        "median window", lab_c, t_c
    )
    figure = "range_slam.png"
    plotted = False
    try:
        from .applications import plotting

        fn = getattr(plotting, "plot_range_slam", None)
        if fn is not None:
            fn(survey, lab_s, out / figure)
            plotted = True
    except ImportError:
        pass
    except Exception:  # their helper's signature may differ: fall back to ours
        plotted = False
    if not plotted:
        _plot_range_slam(survey, lab_s, lab_c, est_s, est_c, r_s, r_c, out / figure)
    return TaskResult(
        task="range SLAM",
        status="ok",
        metric="range labelling error, 1 - F1",
        scgp=r_s,
        baseline=r_c,
        figures=[figure],
    )


def _plot_range_slam(survey, lab_s, lab_c, est_s, est_c, r_s, r_c, path: Path) -> None:
    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 5.5), width_ratios=[1, 1.4])
    ax.plot(*survey.true_trajectory.T, color="0.3", lw=0.8, label="true track")
    ax.plot(*survey.dr_trajectory.T, color="tab:orange", lw=0.8, ls="--", label="dead reckoning")
    ax.scatter(*survey.beacons.T, marker="*", s=250, c="k", label="beacons (truth)", zorder=5)
    ax.scatter(*est_s.positions.T, marker="x", s=120, c="tab:green", lw=3, zorder=6,
               label=f"SCGP estimate ({r_s.detail['mean_beacon_error_m']:.1f} m)")
    ax.scatter(*est_c.positions.T, marker="+", s=140, c="tab:red", lw=2.5, zorder=6,
               label=f"median-window estimate ({r_c.detail['mean_beacon_error_m']:.1f} m)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Survey and beacons located from the accepted ranges")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    b = 0
    sel = survey.beacon == b
    t = survey.times[sel]
    r = survey.ranges[sel]
    truth = survey.is_inlier[sel]
    acc = lab_s[sel]
    bx.scatter(t[~truth & ~acc], r[~truth & ~acc], s=6, c="0.7", label="outlier, rejected")
    bx.scatter(t[~truth & acc], r[~truth & acc], s=14, c="tab:red", marker="x",
               label="outlier, accepted")
    bx.scatter(t[truth & ~acc], r[truth & ~acc], s=14, c="tab:orange", marker="v",
               label="genuine, rejected")
    bx.scatter(t[truth & acc], r[truth & acc], s=6, c="tab:green", label="genuine, accepted")
    bx.set_xlabel("time (s)")
    bx.set_ylabel(f"range to beacon {b} (m)")
    bx.set_title(
        f"SCGP labels of the ranges to beacon {b}\n(all beacons: precision "
        f"{r_s.detail['precision']:.2f}, recall {r_s.detail['recall']:.2f}; median window "
        f"{r_c.detail['precision']:.2f} / {r_c.detail['recall']:.2f})", fontsize=10,
    )
    bx.legend(fontsize=8, loc="upper right", markerscale=1.5, framealpha=0.9)
    fig.suptitle("Range-only SLAM: outlier rejection (Olson et al. 2005, Sec. V-A)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _one_point_ransac(da: Any, problem: Any, position_tol: float = 0.3) -> tuple:
    """Baseline: every single correspondence proposes a pose (exhaustive 1-point RANSAC).

    The pose with the most scan corners landing within ``position_tol`` of
    a map corner of the same type wins; its nearest pairs are the matches.
    """
    scan, cmap = problem.scan, problem.map
    hyps = da.corner_hypotheses(scan, cmap)
    if hyps.shape[0] == 0:
        return np.zeros((0, 2), np.int64), None
    poses = da.hypothesis_transforms(scan, cmap, hyps)
    best = (-1, None, None)
    for pose in poses:
        moved = da.transform_corners(scan, pose)
        d = np.linalg.norm(moved.positions[:, None] - cmap.positions[None], axis=2)
        d[moved.types[:, None] != cmap.types[None]] = np.inf
        nearest = np.argmin(d, axis=1)
        ok = d[np.arange(len(scan)), nearest] <= position_tol
        if ok.sum() > best[0]:
            best = (int(ok.sum()), np.c_[np.flatnonzero(ok), nearest[ok]], pose)
    return best[1], best[2]


def task_data_association(out: Path, quick: bool, seed: int) -> TaskResult:
    """Corner data association with its ambiguity (paper, Section V-C)."""
    try:
        from .applications import data_association as da
    except ImportError as exc:
        raise _Skip(f"data_association application not available ({exc})") from None
    n = 20 if quick else 60
    problems = [da.random_corner_problem(seed + k) for k in range(n)]

    def evaluate(name: str, solver: Callable[[Any], tuple]) -> MethodResult:
        t0 = time.perf_counter()
        outs = [solver(p) for p in problems]
        elapsed = (time.perf_counter() - t0) / n
        errs, prec, rec, n_matches = [], [], [], 0
        for p, (matches, pose) in zip(problems, outs, strict=True):
            sc = da.match_scores(matches, p.true_matches)
            prec.append(sc.precision)
            rec.append(sc.recall)
            n_matches += sc.n_matches
            errs.append(np.inf if pose is None else float(np.hypot(*(pose[1:] - p.true_pose[1:]))))
        errs = np.asarray(errs)
        return MethodResult(
            name, float(np.median(errs)), n_matches, elapsed,
            {"problems": n, "mean_precision": float(np.mean(prec)),
             "mean_recall": float(np.mean(rec)),
             "wrong_poses": int(np.count_nonzero(errs > 0.5)),
             "note": "error: median pose position error (m); time per problem"},
        )

    def scgp_solver(p: Any) -> tuple:
        r = da.associate_corners(p)
        return r.matches, r.pose

    r_s = evaluate("SCGP associate_corners", scgp_solver)
    r_c = evaluate("1-point RANSAC", lambda p: _one_point_ransac(da, p))

    full = da.associate_corners(da.paper_corner_problem())
    amb_problem = da.paper_corner_problem(remove_corner=4)
    amb = da.associate_corners(amb_problem)
    r_s.detail.update({
        "paper_matches": full.matched_labels,
        "paper_ambiguity": full.ambiguity,
        "paper_without_corner_4_matches": amb.matched_labels,
        "paper_without_corner_4_ambiguity": amb.ambiguity,
    })

    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(16, 5), width_ratios=[1.1, 1, 1])
    problem = da.paper_corner_problem()
    ax = axes[0]
    cm = problem.map
    kinds = ((da.CORNER_90, "s", "90° corner"), (da.CORNER_270, "^", "270° corner"))
    for ctype, marker, name in kinds:
        sel = cm.types == ctype
        ax.scatter(*cm.positions[sel].T, marker=marker, s=80, c="0.4", label=f"map {name}")
    for k, lab in enumerate(cm.labels):
        ax.annotate(lab, cm.positions[k], xytext=(6, 6), textcoords="offset points", fontsize=11)
    if full.pose is not None:
        moved = da.transform_corners(problem.scan, full.pose)
        ax.scatter(*moved.positions.T, s=160, facecolors="none", edgecolors="tab:green", lw=2,
                   label="scan placed by SCGP")
        for k, lab in enumerate(moved.labels):
            ax.annotate(lab, moved.positions[k], xytext=(-14, -14), textcoords="offset points",
                        color="tab:green", fontsize=11, weight="bold")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Paper's example: SCGP picks {'/'.join(full.matched_labels)}")
    ax.legend(fontsize=8, loc="best")
    bx = axes[1]
    x = np.arange(len(full.labels))
    bx.bar(x, full.indicator, color=np.where(full.mask, "tab:green", "0.6"))
    bx.set_xticks(x, full.labels, rotation=90)
    bx.set_ylabel("SCGP indicator")
    bx.set_xlabel("hypothesis (map corner, scan corner)")
    bx.set_title(f"All 4 scan corners: ambiguity λ₂/λ₁ = {full.ambiguity:.2f}\n"
                 "(green: selected hypotheses)")
    cx = axes[2]
    vals, vecs = da.leading_eigenvectors(amb.affinity, 2)
    xa = np.arange(len(amb.labels))
    cx.bar(xa - 0.2, vecs[:, 0], 0.4, color="tab:blue", label=f"1st eigenvector (λ₁={vals[0]:.2f})")
    cx.bar(xa + 0.2, vecs[:, 1], 0.4, color="tab:orange",
           label=f"2nd eigenvector (λ₂={vals[1]:.2f})")
    cx.set_xticks(xa, amb.labels, rotation=90)
    cx.set_xlabel("hypothesis (map corner, scan corner)")
    cx.set_title(f"Corner 4 removed: ambiguity λ₂/λ₁ = {amb.ambiguity:.2f}\n"
                 "(two equally good explanations)")
    cx.set_ylim(0, 1.3 * max(float(np.max(vecs[:, :2])), 1e-9))
    cx.set_ylabel("eigenvector entry")
    cx.legend(fontsize=8, loc="upper left")
    fig.suptitle(
        f"Data association (Olson et al. 2005, Sec. V-C); {n} random scans: SCGP precision "
        f"{r_s.detail['mean_precision']:.2f}, 1-point RANSAC {r_c.detail['mean_precision']:.2f}"
    )
    fig.tight_layout()
    fig.savefig(out / "data_association.png", dpi=100)
    plt.close(fig)
    return TaskResult(
        task="data association",
        status="ok",
        metric=f"median pose error over {n} scans (m)",
        scgp=r_s,
        baseline=r_c,
        note=f"paper example: {'/'.join(full.matched_labels)} (ambiguity "
        f"{full.ambiguity:.2f}); without corner 4: ambiguity {amb.ambiguity:.2f}",
        figures=["data_association.png"],
    )


#: The demo's tasks in running order: (name, function(out_dir, quick, seed) -> TaskResult).
TASKS: list[tuple[str, Callable[[Path, bool, int], TaskResult]]] = [
    ("line", task_line),
    ("homography", task_homography),
    ("fundamental", task_fundamental),
    ("plane", task_plane),
    ("registration", task_registration),
    ("range SLAM", task_range_slam),
    ("data association", task_data_association),
]


def run_demo(
    out_dir: str | Path = "demo_out",
    *,
    quick: bool = False,
    seed: int = 0,
    tasks: list[str] | None = None,
    progress: bool = True,
) -> list[TaskResult]:
    """Run the demo tasks, write their pictures and ``summary.json`` into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Created if needed.
    quick : bool, default False
        Smaller problems (for tests and a first look).
    seed : int, default 0
    tasks : list of str, optional
        Names from `TASKS` to run (default: all).
    progress : bool, default True
        Show a tqdm progress bar on stderr (plain when tqdm is missing).

    Returns
    -------
    list of TaskResult
        One per task; a task that could not run has status "skipped" (a
        missing optional dependency) or "failed" (an error, whose message is
        in ``note``), and never stops the others.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    chosen = [(n, f) for n, f in TASKS if tasks is None or n in tasks]
    if tasks is not None:
        unknown = set(tasks) - {n for n, _ in TASKS}
        if unknown:
            raise ValueError(
                f"unknown demo task(s) {sorted(unknown)}; expected {[n for n, _ in TASKS]}"
            )
    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(chosen), desc="scgp-robust demo", unit="task", leave=True)
        except ImportError:
            bar = None
    results: list[TaskResult] = []
    for name, fn in chosen:
        if bar is not None:
            bar.set_postfix_str(name)
        try:
            res = fn(out, quick, seed)
        except _Skip as why:
            res = TaskResult(task=name, status="skipped", note=str(why))
        except Exception as exc:  # one broken task must not hide the others' results
            last = traceback.extract_tb(exc.__traceback__)[-1]
            res = TaskResult(
                task=name,
                status="failed",
                note=f"{type(exc).__name__}: {' '.join(str(exc).split())} "
                f"({Path(last.filename).name}:{last.lineno})",
            )
        results.append(res)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    summary = {
        "quick": quick,
        "seed": seed,
        "timing": TIMING_NOTE,
        "tasks": [asdict(r) for r in results],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    return results


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None or not np.isfinite(value):
        return "–"
    if value != 0 and (abs(value) < 10 ** -(digits - 1) or abs(value) >= 1e5):
        return f"{value:.2e}"
    return f"{value:.{digits}f}"


def _ms(seconds: float) -> str:
    ms = 1000.0 * seconds
    return f"{ms:.2f}" if ms < 10 else f"{ms:.0f}"


def format_summary(results: list[TaskResult]) -> str:
    """The summary table: task, method, error, inliers, time, and the comparison beside it.

    Returns
    -------
    str
        A Markdown table (readable as plain text too).
    """
    header = [
        "task", "error measure", "SCGP", "error", "inliers", "ms",
        "compared with", "error", "inliers", "ms",
    ]
    rows = []
    for r in results:
        if r.status != "ok" or r.scgp is None:
            rows.append([r.task, r.status.upper(), r.note, "", "", "", "", "", "", ""])
            continue
        b = r.baseline
        rows.append([
            r.task, r.metric, r.scgp.name, _fmt(r.scgp.error),
            "–" if r.scgp.inliers is None else str(r.scgp.inliers), _ms(r.scgp.time_s),
            b.name if b else "", _fmt(b.error) if b else "",
            ("–" if b.inliers is None else str(b.inliers)) if b else "",
            _ms(b.time_s) if b else "",
        ])
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(header)]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    out = [line(header), "| " + " | ".join("-" * w for w in widths) + " |"]
    out += [line(row) for row in rows]
    out.append("")
    out.append(TIMING_NOTE + "; line and data association: mean per trial / problem.")
    return "\n".join(out)
