"""Entry points and bad-input classes shared by the reliability tests.

Every entry point knows how to build a small well-posed problem with a
known answer (inliers and outliers separated by a wide gap, so that any
correct fit finds exactly the true inlier set) and how to call the public
function on it. `EXPECTED` is the table of tests/README.md: for each entry
point and bad-input class, what the caller gets.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from typing import Any

import numpy as np

HAVE_CV2 = importlib.util.find_spec("cv2") is not None
HAVE_O3D = importlib.util.find_spec("open3d") is not None

# Outcomes
OK = "ok"  # the correct answer (checked against the known truth)
ERR = "ValueError"  # ValueError naming the argument
FAIL = "failure"  # the host's failure convention (OpenCV: None and a zero mask)
NA = "n/a"

BAD_CLASSES = (
    "nan",
    "inf",
    "empty",
    "fewer_than_minimal",
    "mismatched_lengths",
    "wrong_dimensionality",
    "one_d",
    "strings",
    "object_non_numbers",
    "object_numbers",
    "all_identical",
    "all_collinear",
    "duplicated_points",
    "huge_coordinates",
    "tiny_coordinates",
    "threshold_zero",
    "threshold_negative",
    "threshold_nan",
    "threshold_huge",
    "n_hypotheses_zero",
    "n_hypotheses_negative",
)


# --------------------------------------------------------------------------
# well-posed problems with a gap between inliers and outliers


def _gap_line(rng: np.random.Generator, n_in: int = 40, n_out: int = 20):
    x = rng.uniform(-1, 1, n_in)
    normal = np.array([0.5, -1.0]) / np.hypot(0.5, 1.0)
    inl = np.c_[x, 0.5 * x + 0.1] + rng.uniform(-0.004, 0.004, (n_in, 1)) * normal
    side = rng.choice([-1.0, 1.0], n_out)
    d = side * rng.uniform(0.25, 0.8, n_out)
    xo = rng.uniform(-1, 1, n_out)
    out = np.c_[xo, 0.5 * xo + 0.1] + d[:, None] * normal
    return np.vstack([inl, out]), np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]


def _gap_plane(rng: np.random.Generator, n_in: int = 60, n_out: int = 30):
    n = np.array([0.2, -0.1, -1.0])
    n /= np.linalg.norm(n)
    base = rng.uniform(-1, 1, (n_in + n_out, 2))
    pts = np.c_[base, 0.2 * base[:, 0] - 0.1 * base[:, 1] + 0.3]
    off = np.r_[
        rng.uniform(-0.004, 0.004, n_in),
        rng.choice([-1.0, 1.0], n_out) * rng.uniform(0.25, 0.8, n_out),
    ]
    return pts + off[:, None] * n, np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]


def _gap_circle(rng: np.random.Generator, n_in: int = 40, n_out: int = 20):
    t = rng.uniform(0, 2 * np.pi, n_in + n_out)
    r = np.r_[1 + rng.uniform(-0.004, 0.004, n_in), rng.uniform(0.2, 0.7, n_out)]
    r[n_in::2] = rng.uniform(1.3, 1.8, r[n_in::2].size)
    pts = np.c_[0.3 + r * np.cos(t), -0.2 + r * np.sin(t)]
    return pts, np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]


_H = np.array([[1.1, 0.1, 5.0], [0.05, 0.95, -3.0], [2e-4, -1e-4, 1.0]])


def _apply_h(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.c_[p, np.ones(len(p))] @ H.T
    return q[:, :2] / q[:, 2:]


def _gap_homography(rng: np.random.Generator, n_in: int = 40, n_out: int = 20):
    src = rng.uniform(0, 100, (n_in + n_out, 2))
    dst = _apply_h(_H, src)
    dst[:n_in] += rng.uniform(-0.1, 0.1, (n_in, 2))
    ang = rng.uniform(0, 2 * np.pi, n_out)
    dst[n_in:] += rng.uniform(15, 40, n_out)[:, None] * np.c_[np.cos(ang), np.sin(ang)]
    return src, dst, np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _gap_rigid(rng: np.random.Generator, n_in: int = 40, n_out: int = 20):
    P = rng.uniform(-1, 1, (n_in + n_out, 3))
    R, t = _rotation(rng), rng.uniform(-1, 1, 3)
    Q = P @ R.T + t
    Q[:n_in] += rng.uniform(-0.002, 0.002, (n_in, 3))
    d = rng.normal(size=(n_out, 3))
    Q[n_in:] += rng.uniform(0.3, 1.0, (n_out, 1)) * d / np.linalg.norm(d, axis=1, keepdims=True)
    return P, Q, np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]


def _gap_regression(rng: np.random.Generator, n_in: int = 50, n_out: int = 20):
    X = rng.uniform(-1, 1, (n_in + n_out, 1))
    y = 2 * X[:, 0] + 1
    y[:n_in] += rng.uniform(-0.01, 0.01, n_in)
    y[n_in:] += rng.choice([-1.0, 1.0], n_out) * rng.uniform(0.5, 2.0, n_out)
    return X, y, np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]


def _planted_matrix(rng: np.random.Generator, n: int = 30, k: int = 10) -> tuple:
    A = rng.uniform(0, 0.2, (n, n))
    A[:k, :k] += 0.8
    A = (A + A.T) / 2
    np.fill_diagonal(A, 0.0)
    return A, np.r_[np.ones(k, bool), np.zeros(n - k, bool)]


def _planted_rect(rng: np.random.Generator, m: int = 20, n: int = 30, k: int = 10) -> tuple:
    A = rng.uniform(0, 0.2, (m, n))
    A[: m // 2, :k] += 0.8
    return A, np.r_[np.ones(k, bool), np.zeros(n - k, bool)]


# --------------------------------------------------------------------------
# entry points


@dataclass
class Problem:
    """Inputs of one call (positional arrays) plus the known inlier mask."""

    arrays: list[np.ndarray]
    truth: np.ndarray
    threshold: float
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class Outcome:
    mask: np.ndarray | None  # None: the host's failure value
    params: Any = None


class Entry:
    """One public entry point."""

    name: str = ""
    min_points: int = 1
    dim: int = 2
    paired: bool = False
    threshold_arg: str = "residual_threshold"
    n_hyp_arg: str | None = "n_hypotheses"
    #: argument names of the positional arrays, for error messages
    array_args: tuple[str, ...] = ("X",)
    expected: dict[str, str] = {}

    def problem(self, seed: int = 0) -> Problem:
        raise NotImplementedError

    def call(self, arrays: list[Any], threshold: Any, **kw: Any) -> Outcome:
        raise NotImplementedError

    def collinear(self, rng: np.random.Generator) -> list[np.ndarray] | None:
        return None


class EstimatorEntry(Entry):
    def __init__(self, model: str, dim: int, min_points: int, gen, paired: bool = False):
        self.model = model
        self.name = f"SCGPEstimator({model!r})"
        self.dim = dim
        self.min_points = min_points
        self.gen = gen
        self.paired = paired
        self.array_args = ("X", "y") if paired else ("X",)

    def problem(self, seed: int = 0) -> Problem:
        rng = np.random.default_rng(seed)
        out = self.gen(rng)
        thr = {"homography": 2.0, "rigid": 0.05}.get(self.model, 0.05)
        return Problem(list(out[:-1]), out[-1], thr)

    def call(self, arrays, threshold, n_hypotheses=60, random_state=0, **kw):
        from scgp_robust import SCGPEstimator

        est = SCGPEstimator(
            model=self.model,
            residual_threshold=threshold,
            n_hypotheses=n_hypotheses,
            random_state=random_state,
            **kw,
        )
        est.fit(*arrays)
        return Outcome(est.inlier_mask_, est.model_)

    def collinear(self, rng):
        x = rng.uniform(-1, 1, 40)
        if self.model == "plane":
            return [np.c_[x, 2 * x + 1, -x]]
        if self.model == "circle":
            return [np.c_[x, 0.5 * x + 0.1]]
        if self.model == "homography":
            return [np.c_[x, 2 * x] * 50, np.c_[3 * x, x + 1] * 50]
        if self.model == "rigid":
            line = np.c_[x, 2 * x, -x]
            return [line, line + 1.0]
        return None


class RegressorEntry(Entry):
    name = "SCGPRegressor"
    dim = 1
    min_points = 2
    paired = True
    threshold_arg = "residual_threshold"
    n_hyp_arg = "max_trials"
    array_args = ("X", "y")

    def problem(self, seed: int = 0) -> Problem:
        X, y, truth = _gap_regression(np.random.default_rng(seed))
        return Problem([X, y], truth, 0.1)

    def call(self, arrays, threshold, max_trials=50, random_state=0, **kw):
        from scgp_robust import SCGPRegressor

        reg = SCGPRegressor(
            residual_threshold=threshold, max_trials=max_trials, random_state=random_state, **kw
        )
        reg.fit(*arrays)
        return Outcome(reg.inlier_mask_, (reg.estimator_.coef_, reg.estimator_.intercept_))


class RegistrationEntry(Entry):
    name = "register_correspondences"
    dim = 3
    min_points = 3
    paired = True
    threshold_arg = "max_correspondence_distance"
    n_hyp_arg = None
    array_args = ("P", "Q")

    def problem(self, seed: int = 0) -> Problem:
        P, Q, truth = _gap_rigid(np.random.default_rng(seed))
        return Problem([P, Q], truth, 0.05)

    def call(self, arrays, threshold, random_state=0, **kw):
        from scgp_robust.registration import register_correspondences

        r = register_correspondences(
            *arrays, max_correspondence_distance=threshold, random_state=random_state, **kw
        )
        return Outcome(r.inlier_mask, r.transformation)

    def collinear(self, rng):
        x = rng.uniform(-1, 1, 40)
        line = np.c_[x, 2 * x, -x]
        return [line, line + 1.0]


class FindHomographyEntry(Entry):
    name = "opencv.find_homography"
    dim = 2
    min_points = 4
    paired = True
    threshold_arg = "ransacReprojThreshold"
    n_hyp_arg = "maxIters"
    array_args = ("srcPoints", "dstPoints")

    def problem(self, seed: int = 0) -> Problem:
        src, dst, truth = _gap_homography(np.random.default_rng(seed))
        return Problem([src, dst], truth, 2.0)

    def call(self, arrays, threshold, maxIters=2000, random_state=0, **kw):
        from scgp_robust.opencv import find_homography

        H, mask = find_homography(
            *arrays,
            method=8,  # cv2.RANSAC: the robust fit (method 0 is least squares, as cv2)
            ransacReprojThreshold=threshold,
            maxIters=maxIters,
            random_state=random_state,
            **kw,
        )
        n = len(arrays[0]) if np.ndim(arrays[0]) else 0
        assert isinstance(mask, np.ndarray) and mask.dtype == np.uint8
        assert mask.shape == (n, 1), mask.shape
        if H is None:
            assert not mask.any(), "failure must come with an all-zero mask"
            return Outcome(None)
        assert H.shape == (3, 3) and np.all(np.isfinite(H))
        return Outcome(mask[:, 0].astype(bool), H)

    def collinear(self, rng):
        x = rng.uniform(-1, 1, 40)
        return [np.c_[x, 2 * x] * 50, np.c_[3 * x, x + 1] * 50]


class SegmentPlaneEntry(Entry):
    name = "open3d.segment_plane"
    dim = 3
    min_points = 3
    threshold_arg = "distance_threshold"
    n_hyp_arg = "num_iterations"
    array_args = ("pcd",)

    def problem(self, seed: int = 0) -> Problem:
        P, truth = _gap_plane(np.random.default_rng(seed))
        return Problem([P], truth, 0.05)

    def call(self, arrays, threshold, num_iterations=1000, seed=0, **kw):
        from scgp_robust.open3d import segment_plane

        plane, inliers = segment_plane(
            arrays[0], threshold, num_iterations=num_iterations, seed=seed, **kw
        )
        n = len(arrays[0])
        plane = np.asarray(plane)
        assert plane.shape == (4,) and isinstance(inliers, list)
        if not inliers:
            assert not plane.any(), "no plane must come with the zero model"
            return Outcome(None)
        mask = np.zeros(n, bool)
        mask[inliers] = True
        return Outcome(mask, plane)

    def collinear(self, rng):
        x = rng.uniform(-1, 1, 40)
        return [np.c_[x, 2 * x + 1, -x]]


class MatrixEntry(Entry):
    """`scgp` / `scgp_rectangular`: classes map onto matrix inputs.

    "threshold" is ``tol`` and "n_hypotheses" is ``max_iter``; coordinates
    are matrix entries (huge: x1e300, tiny: x1e-300); "fewer than minimal"
    and "all collinear" do not apply.
    """

    threshold_arg = "tol"
    n_hyp_arg = "max_iter"
    array_args = ("A",)

    def __init__(self, rectangular: bool):
        self.rectangular = rectangular
        self.name = "scgp_rectangular" if rectangular else "scgp"
        self.paired = False

    def problem(self, seed: int = 0) -> Problem:
        rng = np.random.default_rng(seed)
        A, truth = _planted_rect(rng) if self.rectangular else _planted_matrix(rng)
        return Problem([A], truth, 1e-6)

    def call(self, arrays, threshold, max_iter=100, **kw):
        from scgp_robust import scgp, scgp_rectangular

        fn = scgp_rectangular if self.rectangular else scgp
        r = fn(arrays[0], tol=threshold, max_iter=max_iter, **kw)
        mask = r.col_mask if self.rectangular else r.mask
        assert np.isfinite(r.score) or abs(r.score) == np.inf
        return Outcome(mask, r)


ENTRIES: list[Entry] = [
    MatrixEntry(rectangular=False),
    MatrixEntry(rectangular=True),
    EstimatorEntry("line", 2, 2, _gap_line),
    EstimatorEntry("plane", 3, 3, _gap_plane),
    EstimatorEntry("circle", 2, 3, _gap_circle),
    EstimatorEntry("homography", 2, 4, _gap_homography, paired=True),
    EstimatorEntry("rigid", 3, 3, _gap_rigid, paired=True),
    RegressorEntry(),
    RegistrationEntry(),
    FindHomographyEntry(),
    SegmentPlaneEntry(),
]

# --------------------------------------------------------------------------
# the table


def _row(**overrides: str) -> dict[str, str]:
    row = {
        "nan": ERR,
        "inf": ERR,
        "empty": ERR,
        "fewer_than_minimal": ERR,
        "mismatched_lengths": ERR,
        "wrong_dimensionality": ERR,
        "one_d": ERR,
        "strings": ERR,
        "object_non_numbers": ERR,
        "object_numbers": ERR,
        "all_identical": ERR,
        "all_collinear": ERR,
        "duplicated_points": OK,
        "huge_coordinates": OK,
        "tiny_coordinates": OK,
        "threshold_zero": ERR,
        "threshold_negative": ERR,
        "threshold_nan": ERR,
        "threshold_huge": OK,
        "n_hypotheses_zero": ERR,
        "n_hypotheses_negative": ERR,
    }
    row.update(overrides)
    return row


_sklearn = dict(object_numbers=OK)
EXPECTED: dict[str, dict[str, str]] = {
    "scgp": _row(
        fewer_than_minimal=NA, all_identical=OK, all_collinear=NA, object_numbers=ERR
    ),
    "scgp_rectangular": _row(
        fewer_than_minimal=NA,
        mismatched_lengths=NA,
        all_identical=OK,
        all_collinear=NA,
    ),
    "SCGPEstimator('line')": _row(mismatched_lengths=NA, all_collinear=NA, **_sklearn),
    "SCGPEstimator('plane')": _row(mismatched_lengths=NA, **_sklearn),
    "SCGPEstimator('circle')": _row(mismatched_lengths=NA, **_sklearn),
    # Three columns are cv2's homogeneous layout (the adapters' conversion), not an error.
    "SCGPEstimator('homography')": _row(wrong_dimensionality=NA, **_sklearn),
    "SCGPEstimator('rigid')": _row(**_sklearn),
    # RANSACRegressor accepts residual_threshold=0 (exact fits only).
    "SCGPRegressor": _row(
        all_identical=OK, all_collinear=NA, threshold_zero=OK, wrong_dimensionality=NA,
        **_sklearn,
    ),
    "register_correspondences": _row(n_hypotheses_zero=NA, n_hypotheses_negative=NA),
    # Three columns are cv2's homogeneous layout for findHomography, not an error.
    "opencv.find_homography": _row(
        empty=FAIL, fewer_than_minimal=FAIL, all_identical=FAIL, all_collinear=FAIL,
        wrong_dimensionality=NA,
    ),
    "open3d.segment_plane": _row(
        mismatched_lengths=NA, fewer_than_minimal=ERR, all_identical=FAIL, all_collinear=FAIL
    ),
}

#: Cells that currently fail because of a bug in a module owned by someone
#: else: (entry point, class) -> the bug. The test is a strict xfail with
#: that reason, and the README cell carries a "*" (none at present).
KNOWN_BUGS: dict[tuple[str, str], str] = {}
