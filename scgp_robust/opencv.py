"""Drop-in replacements of OpenCV's robust estimators, backed by SCGP.

Each adapter has the calling convention and the return contract of its
``cv2`` namesake, and is exported under both spellings:

=================================  =========================================
scgp_robust.opencv                 replaces
=================================  =========================================
``find_homography``                ``cv2.findHomography``
``estimate_affine_2d``             ``cv2.estimateAffine2D``
``estimate_affine_partial_2d``     ``cv2.estimateAffinePartial2D``
``find_fundamental_mat``           ``cv2.findFundamentalMat``
``find_essential_mat``             ``cv2.findEssentialMat``
``recover_pose``                   ``cv2.recoverPose``
``solve_pnp_ransac``               ``cv2.solvePnPRansac`` (both overloads)
``estimate_affine_3d``             ``cv2.estimateAffine3D`` (both overloads)
``estimate_translation_3d``        ``cv2.estimateTranslation3D``
=================================  =========================================

The last three live in `scgp_robust._opencv_pnp` (their contracts are
documented there) and run the same loop through
`scgp_robust.engine_pose`.

Swap ``cv2.findHomography(src, dst, cv2.RANSAC, 3.0)`` for
``scgp_robust.opencv.find_homography(src, dst, cv2.RANSAC, 3.0)`` and keep
the rest of the script: the result is ``(matrix, mask)`` with a float64
matrix (3x3 with ``H[2, 2] = 1``, or 2x3 for the affine maps) and an
``(N, 1)`` uint8 mask of 0/1, or ``(None, zero mask)`` when no model exists.

``method`` means what it means in cv2:

* the robust flags that take a threshold (``RANSAC``, ``RHO``, the
  ``USAC_*`` flags, a ``cv2.UsacParams``) run SCGP at that threshold;
* ``LMEDS`` (and what cv2 runs as least median of squares:
  ``findFundamentalMat``'s ``FM_LMEDS``, ``FM_7POINT`` beyond 7 points,
  ``FM_RANSAC`` below 15 points) uses no threshold: the inlier threshold
  is cv2's, ``max(2.5 * 1.4826 * (1 + 5 / (N - m)) * sqrt(median), 0.001)``
  from the least median of squared residuals over minimal samples, and
  SCGP runs at it;
* ``0`` (``findHomography``) and ``FM_8POINT`` are least squares on every
  point; with exactly the minimal number of points (4, 3, 2 and 7) every
  method solves them exactly, as cv2 does (the 7-point algorithm returns
  each of its 1 or 3 solutions, stacked, as cv2).

The optional keyword ``scores`` (one quality per match, higher is better,
e.g. the third output of `points_from_matches`) feeds the progressive
sampler of the first round. Malformed input (NaN, wrong shapes, mismatched
lengths, non-positive threshold) raises ``ValueError`` instead of
``cv2.error``; too few points or degenerate data give ``(None, zero
mask)``. Results are deterministic (``random_state=0`` by default), like
cv2's. The README lists every remaining difference from cv2 and why.

The fitting itself is the engine's loop for correspondences
(`scgp_robust.engine_fast.fit_correspondences`, which `SCGPEstimator` runs
too for these models); this module only keeps cv2's conventions: argument
parsing and validation, the choice of estimator by ``method``,
``(None, zero mask)`` when no model exists, and ``(N, 1)`` uint8 masks.
Point layouts are converted by `scgp_robust._validation.as_image_point_pairs`,
the conversion `SCGPEstimator` uses too.

``cv2`` itself is imported lazily: the array functions work without it.
Helpers that have to build cv2 objects raise an ``ImportError`` naming the
extra to install (``pip install scgp_robust[opencv]``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._opencv_pnp import (
    estimate_affine_3d,
    estimate_translation_3d,
    estimateAffine3D,
    estimateTranslation3D,
    solve_pnp_ransac,
    solvePnPRansac,
)
from ._validation import (
    as_image_point_pairs,
    as_sample_scores,
    check_fraction,
    check_int,
    check_threshold,
    make_rng,
)
from .engine_fast import DEFAULT_SCHEDULE, fit_correspondences
from .models._kernels2d import _LEAN_MODELS, _scale_like_cv2
from .models.fundamental import lies_on_one_line

__all__ = [
    "find_homography",
    "findHomography",
    "estimate_affine_2d",
    "estimateAffine2D",
    "estimate_affine_partial_2d",
    "estimateAffinePartial2D",
    "find_fundamental_mat",
    "findFundamentalMat",
    "find_essential_mat",
    "findEssentialMat",
    "recover_pose",
    "recoverPose",
    "points_from_matches",
    "filter_matches",
    "DEFAULT_SCHEDULE",
    "solve_pnp_ransac",
    "solvePnPRansac",
    "estimate_affine_3d",
    "estimateAffine3D",
    "estimate_translation_3d",
    "estimateTranslation3D",
]

# cv2's method constants, so that defaults need no cv2 import.
_RANSAC = 8
_LMEDS = 4
_FM_7POINT = 1
_FM_8POINT = 2
_FM_RANSAC = 8
# cv2 hands USAC_DEFAULT (32) ... USAC_MAGSAC (38) to its USAC framework.
_USAC_FLAGS = range(32, 39)
_DBL_EPSILON = float(np.finfo(np.float64).eps)

_EXTRA_HINT = "pip install scgp_robust[opencv]"

# Minimal sample of each model: with fewer points there is no model to find,
# so ``n_hypotheses`` (only a cap on the draws) is not even looked at.
_MIN_SAMPLES = {name: lm.min_samples for name, lm in _LEAN_MODELS.items()}

# The estimators an adapter can run (see `_run`).
_SCGP = "scgp"
_LEAST_MEDIAN = "lmeds"
_LEAST_SQUARES = "least_squares"

# Least median of squares, cv2's rule (ptsetreg.cpp, LMeDSPointSetRegistrator):
# the outlier share its sample count assumes, and the floor of its threshold.
_LMEDS_OUTLIERS = 0.45
_LMEDS_MIN_THRESHOLD = 0.001
# cv2 draws RANSACUpdateNumIters(confidence, 0.45, m, maxIters) samples: 55
# for homographies at 0.995, 25 for affine maps at 0.99. The adapters draw at
# least this many (within maxIters): the threshold is only as good as the
# best sample, and a sample costs one row of residuals.
_LMEDS_MIN_DRAWS = 200
# The median is taken over a seeded subsample of larger sets (its relative
# error there is about 1 / sqrt(4000), under 2 %).
_LMEDS_MAX_POINTS = 4000


def _require_cv2() -> Any:
    """Import cv2, or raise an ImportError that says how to get it."""
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - exercised with cv2 hidden
        raise ImportError(
            f"this function needs OpenCV (cv2), which is not installed; run `{_EXTRA_HINT}`."
        ) from exc
    return cv2


def _zeros_mask(n: int) -> np.ndarray:
    return np.zeros((n, 1), dtype=np.uint8)


def _usac_params(method: Any) -> tuple[float, float, int] | None:
    """``(threshold, confidence, maxIterations)`` of a ``cv2.UsacParams``, else None."""
    if all(hasattr(method, k) for k in ("threshold", "confidence", "maxIterations")):
        return float(method.threshold), float(method.confidence), int(method.maxIterations)
    return None


@dataclass
class _Args:
    """cv2's arguments of one call, validated."""

    model: str
    src: np.ndarray  # (N, 2), float32 or float64, never written
    dst: np.ndarray
    threshold: float
    max_iters: int
    confidence: float
    scores: np.ndarray | None
    names: tuple[str, str]

    @property
    def n(self) -> int:
        return self.src.shape[0]


def _parse(
    model: str,
    src: Any,
    dst: Any,
    threshold: Any,
    max_iters: Any,
    confidence: Any,
    scores: Any,
    n_hypotheses: int | None,
    names: tuple[str, str],
) -> _Args:
    """Validate cv2's arguments (the fast checks first: a call can take 0.2 ms)."""
    a, b = as_image_point_pairs(
        src, dst, homogeneous=model in ("homography", "fundamental"), names=names
    )
    n = a.shape[0]
    if type(threshold) is float and 0.0 < threshold < math.inf:
        t = threshold
    else:
        t = check_threshold(threshold, "ransacReprojThreshold")
    iters = max_iters if type(max_iters) is int and max_iters >= 1 else None
    if iters is None:
        iters = check_int(max_iters, "maxIters", minimum=1)
    if not (type(confidence) is float and 0.0 <= confidence <= 1.0):
        # cv2 accepts any confidence in [0, 1]; 0 stops after the first round.
        if not (isinstance(confidence, (int, float)) and not isinstance(confidence, bool)
                and 0.0 <= float(confidence) <= 1.0):
            check_fraction(confidence, "confidence")
        confidence = float(confidence)
    s = None
    if scores is not None:
        if (
            type(scores) is np.ndarray
            and scores.dtype == np.float64
            and scores.shape == (n,)
            and math.isfinite(float(scores.sum()))
        ):
            s = scores
        else:
            s = as_sample_scores(scores, n, "scores")
    if n_hypotheses is not None and n >= _MIN_SAMPLES[model]:
        iters = min(iters, check_int(n_hypotheses, "n_hypotheses", minimum=1))
    return _Args(model, a, b, t, iters, confidence, s, names)


def _run(args: _Args, estimator: str, random_state: Any) -> tuple[np.ndarray | None, np.ndarray]:
    """Fit as cv2 would with this estimator; ``(None, zeros)`` when no model exists.

    ``estimator`` is ``"scgp"`` (SCGP at the threshold), ``"lmeds"`` (SCGP
    at cv2's least-median-of-squares threshold) or ``"least_squares"`` (one
    fit on every point, all reported inliers). With exactly the minimal
    number of points every estimator solves them exactly, as cv2 does.
    """
    n = args.n
    if n < _MIN_SAMPLES[args.model]:
        return None, _zeros_mask(n)
    if n == _MIN_SAMPLES[args.model] or (
        estimator == _LEAST_SQUARES and args.model != "homography"
    ):
        params = _solve_all(args)
        if params is None or _no_fundamental(args):
            return None, _zeros_mask(n)
        return params, np.ones((n, 1), dtype=np.uint8)
    if args.model == "partial_affine" and _coincident(args.dst):
        # Every point maps to one point: the zero-scale similarity
        # [[0, 0, x], [0, 0, y]] fits them all exactly, and cv2 finds it (its
        # 2-point samples have no collinearity test). The loop's samplers
        # reject a destination without spread, so it is solved here.
        params = _solve_all(args)
        if params is not None:
            return params, np.ones((n, 1), dtype=np.uint8)
    threshold = args.threshold
    if estimator == _LEAST_MEDIAN:
        lmeds = _lmeds_threshold(args, random_state)
        if lmeds is None:
            return None, _zeros_mask(n)
        threshold = lmeds
    fit = fit_correspondences(
        args.model,
        args.src,
        args.dst,
        threshold=threshold,
        max_iters=args.max_iters,
        confidence=args.confidence,
        scores=args.scores,
        random_state=random_state,
        least_squares=estimator == _LEAST_SQUARES,
        diagnostics=False,  # cv2 returns no indicator: skip its cost
        names=args.names,
    )
    if fit.params is None:  # (the loop also rejects F on one 3-D line)
        return None, _zeros_mask(n)
    return fit.params, fit.inlier_mask.view(np.uint8).reshape(n, 1)


def _no_fundamental(args: _Args) -> bool:
    """A fundamental matrix from points on one 3-D line: an arbitrary answer.

    For the direct solves (``FM_8POINT``, exactly 7 points); the loop
    applies the same rule to its inliers. The README promises
    ``(None, zero mask)`` for degenerate data.
    """
    if args.model != "fundamental" or args.n <= 7:
        return False  # 7 points: the 7-point solver's own sample test has run
    return lies_on_one_line(args.src, args.dst)


def _coincident(p: np.ndarray) -> bool:
    """Every point of ``p`` is the same point."""
    return bool(np.all(p == p[0]))


def _solve_all(args: _Args) -> np.ndarray | None:
    """The model of every point: cv2's ``runKernel`` on the whole set.

    Exact for the minimal number of points (cv2 solves them without its
    sample checks, so a near-singular but valid map is still found);
    least squares for more (``FM_8POINT``, or the zero-scale similarity
    of `_run`). None when the points determine no model: coincident or
    collinear source points (cv2 would divide by zero), or a degenerate
    7- or 8-point set.
    """
    a = np.asarray(args.src, dtype=np.float64)
    b = np.asarray(args.dst, dtype=np.float64)
    if args.model == "homography":  # exactly 4 points: the DLT fits them exactly
        fit = fit_correspondences(
            "homography", a, b, threshold=args.threshold, max_iters=1, confidence=1.0,
            least_squares=True, diagnostics=False, names=args.names,
        )
        return fit.params
    if args.model == "fundamental":
        return _fundamental_all(a, b)
    if args.model == "partial_affine":
        return _similarity_all(a, b)
    return _affine_all(a, b)


def _affine_all(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Least-squares affine map (exact on 3 points); None for collinear sources."""
    ca = a - a.mean(axis=0)
    # Collinear up to rounding (the smaller singular value of the centred
    # source points at rounding level of the larger) determine no map.
    sv = np.linalg.svd(ca, compute_uv=False)
    if not sv[0] > 0 or sv[1] <= 16 * np.finfo(float).eps * sv[0]:
        return None
    X = np.c_[a, np.ones(a.shape[0])]
    At, *_ = np.linalg.lstsq(X, b, rcond=None)
    A = np.ascontiguousarray(At.T)
    return A if np.all(np.isfinite(A)) else None


def _similarity_all(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Least-squares similarity (exact on 2 points); None for coincident sources.

    In complex numbers ``w = alpha z + beta``: ``alpha`` is the least-squares
    ratio of the centred coordinates, 0 when every destination coincides.
    """
    z = a[:, 0] + 1j * a[:, 1]
    w = b[:, 0] + 1j * b[:, 1]
    dz = z - z.mean()
    den = float(np.real(np.vdot(dz, dz)))
    if not den > 0:
        return None
    alpha = np.vdot(dz, w - w.mean()) / den
    beta = w.mean() - alpha * z.mean()
    A = np.array([[alpha.real, -alpha.imag, beta.real], [alpha.imag, alpha.real, beta.imag]])
    return A if np.all(np.isfinite(A)) else None


def _fundamental_all(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """cv2's F of a whole set: every 7-point solution stacked ``(3k, 3)``, or the 8-point fit.

    Each matrix is scaled to ``F[2, 2] = 1`` as cv2 does. None for a
    degenerate set (coincident points, points on a line in both images,
    a null space the data do not pin down).
    """
    from .models.fundamental import FundamentalMatrix

    if a.shape[0] == 7:
        flat = _seven_point(a, b)
    else:
        one = FundamentalMatrix("8point").fit(np.hstack([a, b]))
        flat = np.empty((0, 9)) if one is None else one[None]
    out = [_scale_like_cv2(f) for f in flat]
    kept = [f.reshape(3, 3) for f in out if f is not None]
    return np.vstack(kept) if kept else None


# Relative singular value / determinant below which 7 matches fix no finite set of F.
_SEVEN_POINT_RANK_TOL = 1e-9


def _seven_point(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Every 7-point solution ``(k, 9)``, as cv2's ``run7Point``; none for degenerate matches.

    cv2 solves 7 points without a sample test. The adapter returns nothing
    when the matches do not determine finitely many matrices: the 7 x 9
    system (Hartley-normalized images) has rank below 7 (a duplicated
    match, identical images), or every matrix of its 2-D null space is
    singular (several matches at one point of an image), so the cubic
    vanishes. Well-posed sets with one far point are still solved (a sample
    test on normalized distances would call the others coincident).
    """
    from .models import _projective as pj
    from .models.fundamental import _rank2, seven_point_roots

    src_n, Ts, ok_s = pj.hartley_normalize(a)
    dst_n, Td, ok_d = pj.hartley_normalize(b)
    if not (ok_s and ok_d):
        return np.empty((0, 9))
    V, sv = pj.null_vectors(pj.fundamental_rows(src_n, dst_n)[None], 2)
    if not sv[0, 6] > _SEVEN_POINT_RANK_TOL * sv[0, 0]:
        return np.empty((0, 9))
    F1, F2 = V[:, 0], V[:, 1]
    # det(cos t F1 + sin t F2) for unit F1, F2 orthogonal: at most ~0.2 in size;
    # identically ~0 when the whole pencil is singular.
    t = np.linspace(0.0, np.pi, 7)[:, None]
    pencil = (np.cos(t) * F1 + np.sin(t) * F2).reshape(-1, 3, 3)
    if not np.abs(pj.det3(pencil)).max() > _SEVEN_POINT_RANK_TOL:
        return np.empty((0, 9))
    Fn, _ = seven_point_roots(F1, F2)
    if Fn.shape[0] == 0:
        return Fn
    # Each root is rank 2 up to rounding (_rank2 removes that); back to pixels.
    F = np.swapaxes(Td, -1, -2) @ _rank2(Fn.reshape(-1, 3, 3)) @ Ts
    F = F.reshape(-1, 9)
    return F[np.all(np.isfinite(F), axis=1)]


def _lmeds_threshold(args: _Args, random_state: Any) -> float | None:
    """cv2's least-median-of-squares inlier threshold, or None without a model.

    As cv2's ``LMeDSPointSetRegistrator``: over minimal samples, the least
    median (the ``N // 2``-th smallest) of the squared residuals; its
    Rousseeuw scale ``2.5 * 1.4826 * (1 + 5 / (N - m)) * sqrt(median)``,
    at least 0.001. The residuals are the ones the threshold applies to
    (forward error; Sampson distance for F).
    """
    from .hypotheses import draw_hypotheses

    geo = _geometric_model(args.model)
    n, m = args.n, geo.min_samples
    # cv2's count of samples for LMedS (RANSACUpdateNumIters, at least 3),
    # raised to _LMEDS_MIN_DRAWS within maxIters.
    miss = math.log(max(1.0 - args.confidence, np.finfo(float).tiny))
    clean = math.log(1.0 - (1.0 - _LMEDS_OUTLIERS) ** m)
    cv2_draws = args.max_iters if -miss >= args.max_iters * -clean else round(miss / clean)
    draws = min(max(cv2_draws, 3, _LMEDS_MIN_DRAWS), max(args.max_iters, 3))
    rng = random_state if isinstance(random_state, np.random.Generator) else make_rng(
        random_state
    )
    data = np.hstack([args.src, args.dst]).astype(np.float64)
    if n > _LMEDS_MAX_POINTS:
        data = data[np.sort(rng.choice(n, size=_LMEDS_MAX_POINTS, replace=False))]
    hyp = draw_hypotheses(geo, data, draws, rng)
    if hyp.shape[0] == 0:
        return None
    k = data.shape[0] // 2
    least = math.inf
    for i in range(0, hyp.shape[0], 256):  # bounded memory: 256 rows of residuals
        r = geo.residuals(hyp[i : i + 256], data)
        r *= r
        least = min(least, float(np.partition(r, k, axis=1)[:, k].min()))
    if not math.isfinite(least):
        return None
    sigma = 2.5 * 1.4826 * (1.0 + 5.0 / (n - m)) * math.sqrt(least)
    return max(sigma, _LMEDS_MIN_THRESHOLD)


def _geometric_model(name: str) -> Any:
    """The model whose residual the adapter thresholds (cv2's error measure)."""
    from .models.affine import Affine2D, PartialAffine2D
    from .models.fundamental import FundamentalMatrix
    from .models.homography import Homography

    if name == "homography":
        return Homography(residual="reprojection")
    if name == "fundamental":
        return FundamentalMatrix()
    if name == "affine":
        return Affine2D()
    return PartialAffine2D()


def _robust(method: Any) -> str:
    """The estimator cv2 runs for ``findHomography`` / ``estimateAffine*``'s ``method``."""
    return _LEAST_MEDIAN if method == _LMEDS else _SCGP


def find_homography(
    srcPoints: Any,
    dstPoints: Any,
    method: int = 0,
    ransacReprojThreshold: float = 3.0,
    mask: Any = None,
    maxIters: int = 2000,
    confidence: float = 0.995,
    *,
    scores: Any = None,
    random_state: Any = 0,
    n_hypotheses: int | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Homography between two planes, like ``cv2.findHomography``.

    Parameters
    ----------
    srcPoints, dstPoints : array-like of shape (N, 2), (N, 1, 2) or (1, N, 2)
        Corresponding points (float32, float64, int or lists); homogeneous
        ``(N, 3)`` points are divided by their last coordinate, as in cv2.
    method : int or cv2.UsacParams, default=0
        ``0`` is cv2's least squares on every point (the mask is all ones);
        ``cv2.LMEDS`` is least median of squares: the threshold is not used,
        the inliers are the points within cv2's median-based threshold
        (module docstring); every other robust method (``cv2.RANSAC``,
        ``cv2.RHO``, the ``cv2.USAC_*`` flags) runs SCGP at
        ``ransacReprojThreshold``. A ``cv2.UsacParams`` in this place (cv2's
        overload ``findHomography(src, dst, params)``) runs SCGP with its
        ``threshold``, ``confidence`` and ``maxIterations``. Four points are
        solved exactly whatever the method, as in cv2.
    ransacReprojThreshold : float, default=3.0
        Largest forward reprojection error ``||dst - H src||`` (pixels) of an
        inlier, as in cv2; also sets the kernel width.
    mask : ignored
        cv2's optional output array; the mask is returned instead.
    maxIters : int, default=2000
        Upper bound on the minimal samples drawn.
    confidence : float, default=0.995
        Sampling stops once, with this probability, at least one drawn
        sample lies entirely in the best inlier set found (RANSAC's bound),
        or after ``maxIters`` samples.
    scores : array-like of shape (N,), optional
        Match qualities, higher is better (see `points_from_matches`):
        hypotheses are drawn progressively from the best matches first.
    random_state : int, numpy Generator or None, default=0
        Seed of the sampling; the default makes results reproducible.
    n_hypotheses : int, optional
        Hypothesis budget; default ``DEFAULT_SCHEDULE["homography"]``.

    Returns
    -------
    H : ndarray of shape (3, 3), float64, or None
        ``dst ~ H src`` with ``H[2, 2] = 1``; None with fewer than 4 points
        or when no model is found.
    mask : ndarray of shape (N, 1), uint8
        1 for inliers (forward error at most the threshold), else 0.

    Raises
    ------
    ValueError
        For malformed input: NaN/inf, wrong shapes, mismatched lengths,
        non-positive threshold.

    Examples
    --------
    >>> import numpy as np
    >>> from scgp_robust.opencv import find_homography
    >>> src = np.random.default_rng(0).uniform(0, 100, (30, 2))
    >>> H, mask = find_homography(src, src + [5.0, -2.0], 8, 3.0)
    >>> np.round(H[:2, 2], 6).tolist(), int(mask.sum())
    ([5.0, -2.0], 30)
    """
    del mask  # compatibility only
    usac = _usac_params(method)
    if usac is not None:
        # cv2's overload findHomography(src, dst, params): its threshold,
        # confidence and iteration bound apply.
        ransacReprojThreshold, confidence, maxIters = usac
        method = _RANSAC
    args = _parse(
        "homography", srcPoints, dstPoints, ransacReprojThreshold, maxIters, confidence,
        scores, n_hypotheses, ("srcPoints", "dstPoints"),
    )
    estimator = _LEAST_SQUARES if method == 0 else _robust(method)
    return _run(args, estimator, random_state)


def _estimate_affine(
    model: str,
    from_: Any,
    to: Any,
    method: Any,
    ransacReprojThreshold: float,
    maxIters: int,
    confidence: float,
    refineIters: int,
    scores: Any,
    random_state: Any,
    n_hypotheses: int | None,
) -> tuple[np.ndarray | None, np.ndarray]:
    check_int(refineIters, "refineIters", minimum=0)
    args = _parse(
        model, from_, to, ransacReprojThreshold, maxIters, confidence, scores, n_hypotheses,
        ("from_", "to"),
    )
    params, m = _run(args, _robust(method), random_state)
    if params is None:
        return None, m
    return params.reshape(2, 3).copy(), m


def estimate_affine_2d(
    from_: Any,
    to: Any,
    inliers: Any = None,
    method: int = _RANSAC,
    ransacReprojThreshold: float = 3.0,
    maxIters: int = 2000,
    confidence: float = 0.99,
    refineIters: int = 10,
    *,
    scores: Any = None,
    random_state: Any = 0,
    n_hypotheses: int | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Full 6-dof affine map between two point sets, like ``cv2.estimateAffine2D``.

    Parameters
    ----------
    from_, to : array-like of shape (N, 2), (N, 1, 2) or (1, N, 2)
        Corresponding points.
    inliers : ignored, or cv2.UsacParams
        cv2's optional output array; the mask is returned instead. A
        ``cv2.UsacParams`` here (cv2's overload
        ``estimateAffine2D(from_, to, params)``) runs SCGP with its
        ``threshold``, ``confidence`` and ``maxIterations``.
    method : int, default=cv2.RANSAC
        ``cv2.LMEDS`` is least median of squares (no threshold used, see
        `find_homography`); every other method runs SCGP at
        ``ransacReprojThreshold``. Three points are solved exactly.
    ransacReprojThreshold : float, default=3.0
        Largest reprojection error ``||to - A [from_; 1]||`` of an inlier.
    maxIters : int, default=2000
        Upper bound on the minimal samples drawn.
    confidence : float, default=0.99
        RANSAC's confidence bound for stopping (see `find_homography`).
    refineIters : int, default=10
        Accepted for compatibility (validated); the final least-squares
        refit of SCGP is exact for this linear model.
    scores, random_state, n_hypotheses
        See `find_homography`.

    Returns
    -------
    A : ndarray of shape (2, 3), float64, or None
        ``to = A [from_; 1]``; None with fewer than 3 points or no model.
    inliers : ndarray of shape (N, 1), uint8

    Raises
    ------
    ValueError
        For malformed input.
    """
    usac = _usac_params(inliers)
    if usac is None:
        usac = _usac_params(method)
    if usac is not None:
        ransacReprojThreshold, confidence, maxIters = usac
        method = _RANSAC
    return _estimate_affine(
        "affine", from_, to, method, ransacReprojThreshold, maxIters, confidence, refineIters,
        scores, random_state, n_hypotheses,
    )


def estimate_affine_partial_2d(
    from_: Any,
    to: Any,
    inliers: Any = None,
    method: int = _RANSAC,
    ransacReprojThreshold: float = 3.0,
    maxIters: int = 2000,
    confidence: float = 0.99,
    refineIters: int = 10,
    *,
    scores: Any = None,
    random_state: Any = 0,
    n_hypotheses: int | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """4-dof similarity (rotation, scale, translation), like ``cv2.estimateAffinePartial2D``.

    Parameters and returns as `estimate_affine_2d` (cv2 has no
    ``cv2.UsacParams`` overload of this one); the 2x3 matrix is
    ``[[s cos a, -s sin a, tx], [s sin a, s cos a, ty]]``, with ``s = 0``
    when every destination point coincides (cv2 finds that map too). None
    with fewer than 2 points or no model.
    """
    del inliers
    return _estimate_affine(
        "partial_affine", from_, to, method, ransacReprojThreshold, maxIters, confidence,
        refineIters, scores, random_state, n_hypotheses,
    )


def _fundamental_estimator(method: Any, n: int) -> str:
    """What cv2's ``findFundamentalMat`` runs for ``method`` on ``n`` points.

    fundam.cpp: ``FM_8POINT`` is the 8-point fit of every point; the USAC
    flags take the threshold; ``FM_RANSAC`` (alone or with the 8-point bit)
    does too from 15 points on; everything else (``FM_LMEDS``, ``FM_7POINT``
    beyond 7 points, ``FM_RANSAC`` below 15) is least median of squares.
    """
    if method == _FM_8POINT:
        return _LEAST_SQUARES
    if method in _USAC_FLAGS:
        return _SCGP
    if isinstance(method, (int, np.integer)) and (int(method) & ~3) == _FM_RANSAC and n >= 15:
        return _SCGP
    return _LEAST_MEDIAN


def find_fundamental_mat(
    points1: Any,
    points2: Any,
    method: int = _FM_RANSAC,
    ransacReprojThreshold: float = 3.0,
    confidence: float = 0.99,
    maxIters: Any = 1000,
    mask: Any = None,
    *,
    scores: Any = None,
    random_state: Any = 0,
    n_hypotheses: int | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Fundamental matrix of two views, like ``cv2.findFundamentalMat``.

    Parameters
    ----------
    points1, points2 : array-like of shape (N, 2), (N, 1, 2) or (1, N, 2)
        Corresponding points, ``[p2, 1] F [p1, 1]^T = 0``; homogeneous
        ``(N, 3)`` points are divided by their last coordinate, as in cv2.
    method : int or cv2.UsacParams, default=cv2.FM_RANSAC
        As in cv2: ``FM_7POINT`` with 7 points and ``FM_8POINT`` fit every
        point (all inliers); ``FM_RANSAC`` from 15 points on and the
        ``USAC_*`` flags run SCGP at ``ransacReprojThreshold``;
        ``FM_LMEDS``, and what cv2 runs as least median of squares
        (``FM_7POINT`` beyond 7 points, ``FM_RANSAC`` below 15), use no
        threshold (see `find_homography`). Seven points are solved exactly
        whatever the method. A ``cv2.UsacParams`` (cv2's overload
        ``findFundamentalMat(p1, p2, params)``) runs SCGP with its
        threshold, confidence and iteration bound.
    ransacReprojThreshold : float, default=3.0
        Largest Sampson distance (pixels) of an inlier.
    confidence : float, default=0.99
        RANSAC's confidence bound for stopping (see `find_homography`);
        0 and 1 mean 0.99, as in cv2's ``findFundamentalMat``.
    maxIters : int, default=1000
        Upper bound on the minimal samples drawn. An array in this position is
        taken as cv2's older ``mask`` argument (the overload
        ``findFundamentalMat(p1, p2, method, thr, confidence, mask)``).
    mask : ignored
        cv2's optional output array.
    scores, random_state, n_hypotheses
        See `find_homography`.

    Returns
    -------
    F : ndarray of shape (3, 3), float64, or None
        Rank 2, scaled to ``F[2, 2] = 1`` like cv2 (unit Frobenius norm when
        ``F[2, 2]`` is ~0); with exactly 7 points, each of the 1 or 3
        solutions of the 7-point algorithm, stacked ``(3k, 3)`` as cv2.
        None with fewer than 7 points or no model. (cv2 returns ``(None,
        None)`` below 7 points; the adapter returns a zero mask so the mask
        is always an array.)
    mask : ndarray of shape (N, 1), uint8

    Raises
    ------
    ValueError
        For malformed input.
    """
    del mask
    if isinstance(maxIters, np.ndarray) or maxIters is None:
        maxIters = 1000  # cv2's overload with ``mask`` in sixth position
    usac = _usac_params(method)
    if usac is not None:
        # cv2's overload findFundamentalMat(p1, p2, params).
        ransacReprojThreshold, confidence, maxIters = usac
        method = min(_USAC_FLAGS)
    elif (
        isinstance(confidence, (int, float, np.floating))
        and not isinstance(confidence, bool)
        and (0.0 <= confidence < _DBL_EPSILON or 1.0 - _DBL_EPSILON < confidence <= 1.0)
    ):
        # fundam.cpp: "if (confidence < DBL_EPSILON || confidence > 1 - DBL_EPSILON)
        # confidence = 0.99" (its own tests pass 0). Outside [0, 1] stays an error.
        confidence = 0.99
    args = _parse(
        "fundamental", points1, points2, ransacReprojThreshold, confidence=confidence,
        max_iters=maxIters, scores=scores, n_hypotheses=n_hypotheses,
        names=("points1", "points2"),
    )
    return _run(args, _fundamental_estimator(method, args.n), random_state)


# cv2 spellings.
findHomography = find_homography
estimateAffine2D = estimate_affine_2d
estimateAffinePartial2D = estimate_affine_partial_2d
findFundamentalMat = find_fundamental_mat

# Calibrated two-view geometry (essential matrix, relative pose): the
# implementation is in its own module, re-exported here.
from ._opencv_calibrated import find_essential_mat, recover_pose  # noqa: E402

findEssentialMat = find_essential_mat
recoverPose = recover_pose


# ------------------------------------------------------------------ matches
def _keypoint_xy(keypoints: Any, name: str) -> np.ndarray:
    """``(K, 2)`` float64 coordinates of cv2.KeyPoint objects or of a point array."""
    if isinstance(keypoints, np.ndarray):
        arr = np.asarray(keypoints, dtype=np.float64)
        if arr.ndim == 3 and arr.shape[1] == 1:
            arr = arr[:, 0]
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(
                f"{name} must be cv2.KeyPoint objects or an (K, 2) array, "
                f"got an array of shape {keypoints.shape}."
            )
        return arr
    try:
        return np.array([kp.pt for kp in keypoints], dtype=np.float64).reshape(-1, 2)
    except (AttributeError, TypeError) as exc:
        raise ValueError(
            f"{name} must be a sequence of cv2.KeyPoint (objects with .pt) or a (K, 2) array."
        ) from exc


def _select_matches(matches: Any, ratio: float | None) -> tuple[list[Any], np.ndarray]:
    """Best match of each item and its quality score (higher is better).

    Items are cv2.DMatch objects (``match`` output) or sequences of them
    (``knnMatch`` output). With at least two neighbours the score is the
    Lowe margin ``1 - d1 / d2``; otherwise it is ``-distance``.
    """
    if isinstance(matches, np.ndarray):
        # (M, 2) index pairs (queryIdx, trainIdx): needs cv2 to build DMatch objects.
        idx = np.asarray(matches)
        if idx.ndim != 2 or idx.shape[1] != 2 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(
                "matches must be a list of cv2.DMatch, knnMatch's list of lists, or an "
                f"(M, 2) integer array of (queryIdx, trainIdx), got shape {idx.shape}."
            )
        cv2 = _require_cv2()
        matches = [cv2.DMatch(int(q), int(t), 0.0) for q, t in idx]
    kept: list[Any] = []
    scores: list[float] = []
    for item in matches:
        if hasattr(item, "queryIdx"):
            best, second = item, None
        else:
            seq = list(item)
            if not seq:
                continue  # knnMatch gives an empty list for an unmatched query
            best = seq[0]
            second = seq[1] if len(seq) > 1 else None
            if not hasattr(best, "queryIdx"):
                raise ValueError("matches must hold cv2.DMatch objects (or lists of them).")
        d1 = float(best.distance)
        if second is not None and float(second.distance) > 0:
            r = d1 / float(second.distance)
            if ratio is not None and not r < ratio:
                continue
            scores.append(1.0 - r)
        else:
            # A plain match (or a lone neighbour) cannot be ratio-tested: kept.
            scores.append(-d1)
        kept.append(best)
    return kept, np.asarray(scores, dtype=np.float64)


def points_from_matches(
    keypoints1: Any,
    keypoints2: Any,
    matches: Sequence[Any],
    *,
    ratio: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Turn keypoints and matches into point arrays and match scores.

    Parameters
    ----------
    keypoints1, keypoints2 : sequence of cv2.KeyPoint or ndarray of shape (K, 2)
        Query and train keypoints.
    matches : list of cv2.DMatch, or knnMatch's list of lists
        With ``knnMatch(..., k=2)`` output the first neighbour is the match
        and the ratio of the two distances gives its score.
    ratio : float, optional
        Lowe's ratio test: keep a knn match only when
        ``d1 < ratio * d2`` (e.g. 0.8). Needs knnMatch output.

    Returns
    -------
    pts1, pts2 : ndarray of shape (N, 2), float64
        Matched points (``queryIdx`` into ``keypoints1``, ``trainIdx`` into
        ``keypoints2``), in the order of ``matches``.
    scores : ndarray of shape (N,)
        Match qualities, higher is better: ``1 - d1 / d2`` for knn matches,
        ``-distance`` for plain ones. Pass them as ``scores=`` to the
        adapters.
    """
    if ratio is not None:
        ratio = check_fraction(ratio, "ratio")
    xy1 = _keypoint_xy(keypoints1, "keypoints1")
    xy2 = _keypoint_xy(keypoints2, "keypoints2")
    kept, scores = _select_matches(matches, ratio)
    q = np.array([m.queryIdx for m in kept], dtype=np.int64)
    t = np.array([m.trainIdx for m in kept], dtype=np.int64)
    if q.size and (
        q.min() < 0 or q.max() >= xy1.shape[0] or t.min() < 0 or t.max() >= xy2.shape[0]
    ):
        raise ValueError("a match refers to a keypoint index out of range.")
    return xy1[q].reshape(-1, 2), xy2[t].reshape(-1, 2), scores


_FILTER_MODELS = {
    "homography": find_homography,
    "affine": estimate_affine_2d,
    "partial_affine": estimate_affine_partial_2d,
    "similarity": estimate_affine_partial_2d,
    "fundamental": find_fundamental_mat,
}


def filter_matches(
    keypoints1: Any,
    keypoints2: Any,
    matches: Sequence[Any],
    model: str = "homography",
    *,
    ratio: float | None = None,
    ransacReprojThreshold: float = 3.0,
    random_state: Any = 0,
    **kwargs: Any,
) -> tuple[list[Any], np.ndarray | None]:
    """Keep the matches consistent with one geometric model.

    Parameters
    ----------
    keypoints1, keypoints2 : sequence of cv2.KeyPoint or ndarray of shape (K, 2)
    matches : list of cv2.DMatch, or knnMatch's list of lists
    model : {"homography", "affine", "partial_affine", "fundamental"}
    ratio : float, optional
        Lowe's ratio test applied first (knnMatch output).
    ransacReprojThreshold : float, default=3.0
    random_state : int, numpy Generator or None, default=0
    **kwargs
        Passed to the adapter (``n_hypotheses``, ``maxIters``, ...).

    Returns
    -------
    inlier_matches : list of cv2.DMatch
        The (best-neighbour) matches that are inliers of the model.
    matrix : ndarray or None
        The model, as the matching adapter returns it.
    """
    if model not in _FILTER_MODELS:
        raise ValueError(f"model must be one of {', '.join(_FILTER_MODELS)}, got {model!r}.")
    if ratio is not None:
        ratio = check_fraction(ratio, "ratio")
    xy1 = _keypoint_xy(keypoints1, "keypoints1")
    xy2 = _keypoint_xy(keypoints2, "keypoints2")
    kept, scores = _select_matches(matches, ratio)
    pts1, pts2, _ = points_from_matches(xy1, xy2, kept)
    fn = _FILTER_MODELS[model]
    # Filtering is robust fitting at ransacReprojThreshold: find_homography's
    # default (cv2's method=0) is least squares on every match, which would
    # keep them all, and cv2's FM_RANSAC is least median of squares (no
    # threshold) below 15 matches.
    kwargs.setdefault("method", min(_USAC_FLAGS) if model == "fundamental" else _RANSAC)
    M, mask = fn(
        pts1,
        pts2,
        ransacReprojThreshold=ransacReprojThreshold,
        scores=scores if len(kept) else None,
        random_state=random_state,
        **kwargs,
    )
    inl = [m for m, keep in zip(kept, mask.ravel(), strict=True) if keep]
    return inl, M
