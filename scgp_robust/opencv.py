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
=================================  =========================================

Swap ``cv2.findHomography(src, dst, cv2.RANSAC, 3.0)`` for
``scgp_robust.opencv.find_homography(src, dst, cv2.RANSAC, 3.0)`` and keep
the rest of the script: the result is ``(matrix, mask)`` with a float64
matrix (3x3 with ``H[2, 2] = 1``, or 2x3 for the affine maps) and an
``(N, 1)`` uint8 mask of 0/1, or ``(None, zero mask)`` when no model exists.

Differences from cv2, all deliberate:

* ``method`` selects least squares on every point (``0``, homographies)
  or the robust estimator, which is always SCGP (every robust flag).
* The optional keyword ``scores`` (one quality per match, higher is
  better, e.g. the third output of `points_from_matches`) feeds the
  progressive sampler of the first round.

* Malformed input (NaN, wrong shapes, mismatched lengths, non-positive
  threshold) raises ``ValueError`` instead of ``cv2.error``; too few points
  or hard data give ``(None, zero mask)`` instead of an exception.
* Results are deterministic (``random_state=0`` by default), like cv2's.

The fitting itself is the engine's loop for correspondences
(`scgp_robust.engine_fast.fit_correspondences`, which `SCGPEstimator` runs
too for these models); this module only keeps cv2's conventions: argument
parsing and validation, ``(None, zero mask)`` when no model exists, and
``(N, 1)`` uint8 masks. See `scgp_robust.engine_fast` for the loop's steps.
Point layouts are converted by `scgp_robust._validation.as_image_point_pairs`,
the conversion `SCGPEstimator` uses too.

``cv2`` itself is imported lazily: the array functions work without it.
Helpers that have to build cv2 objects raise an ``ImportError`` naming the
extra to install (``pip install scgp_robust[opencv]``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ._validation import (
    as_image_point_pairs,
    as_sample_scores,
    check_fraction,
    check_int,
    check_threshold,
)
from .engine_fast import DEFAULT_SCHEDULE, fit_correspondences
from .models._kernels2d import _LEAN_MODELS

__all__ = [
    "find_homography",
    "findHomography",
    "estimate_affine_2d",
    "estimateAffine2D",
    "estimate_affine_partial_2d",
    "estimateAffinePartial2D",
    "find_fundamental_mat",
    "findFundamentalMat",
    "points_from_matches",
    "filter_matches",
    "DEFAULT_SCHEDULE",
]

# cv2's method constants, so that defaults need no cv2 import.
_RANSAC = 8
_FM_RANSAC = 8
_LMEDS = 4

_EXTRA_HINT = "pip install scgp_robust[opencv]"

# Minimal sample of each model: with fewer points there is no model to find,
# so ``n_hypotheses`` (only a cap on the draws) is not even looked at.
_MIN_SAMPLES = {name: lm.min_samples for name, lm in _LEAN_MODELS.items()}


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


def _fit(
    model: str,
    src: Any,
    dst: Any,
    threshold: Any,
    max_iters: Any,
    confidence: Any,
    scores: Any,
    random_state: Any,
    n_hypotheses: int | None,
    names: tuple[str, str],
    spatial_prior: bool = True,
    least_squares: bool = False,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Validate cv2's arguments, run the engine's loop, and map failure to ``(None, zeros)``.

    ``least_squares`` is cv2's ``method=0``: one fit on every point, all of
    them reported as inliers.
    """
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
    fit = fit_correspondences(
        model,
        a,
        b,
        threshold=t,
        max_iters=iters,
        confidence=confidence,
        scores=s,
        random_state=random_state,
        least_squares=least_squares,
        spatial_prior=spatial_prior,
        diagnostics=False,  # cv2 returns no indicator: skip its cost
        names=names,
    )
    if fit.params is None:
        return None, _zeros_mask(n)
    return fit.params, fit.inlier_mask.view(np.uint8).reshape(n, 1)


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
        any robust method (``cv2.RANSAC``, ``cv2.LMEDS``, ``cv2.RHO``, the
        ``cv2.USAC_*`` flags) runs SCGP. A ``cv2.UsacParams`` in this place
        (cv2's overload ``findHomography(src, dst, params)``) runs SCGP with
        its ``threshold``, ``confidence`` and ``maxIterations``.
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
    params, m = _fit(
        "homography",
        srcPoints,
        dstPoints,
        ransacReprojThreshold,
        maxIters,
        confidence,
        scores,
        random_state,
        n_hypotheses,
        ("srcPoints", "dstPoints"),
        least_squares=method == 0,
    )
    if params is None:
        return None, m
    return params, m


def _estimate_affine(
    model: str,
    from_: Any,
    to: Any,
    ransacReprojThreshold: float,
    maxIters: int,
    confidence: float,
    refineIters: int,
    scores: Any,
    random_state: Any,
    n_hypotheses: int | None,
) -> tuple[np.ndarray | None, np.ndarray]:
    check_int(refineIters, "refineIters", minimum=0)
    params, m = _fit(
        model,
        from_,
        to,
        ransacReprojThreshold,
        maxIters,
        confidence,
        scores,
        random_state,
        n_hypotheses,
        ("from_", "to"),
    )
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
    from_, to : array-like of shape (N, 2) or (N, 1, 2)
        Corresponding points.
    inliers : ignored
        cv2's optional output array; the mask is returned instead.
    method : int, default=cv2.RANSAC
        Accepted for drop-in compatibility and ignored (always SCGP).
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
    del inliers, method
    return _estimate_affine(
        "affine",
        from_,
        to,
        ransacReprojThreshold,
        maxIters,
        confidence,
        refineIters,
        scores,
        random_state,
        n_hypotheses,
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

    Parameters and returns as `estimate_affine_2d`; the 2x3 matrix is
    ``[[s cos a, -s sin a, tx], [s sin a, s cos a, ty]]``. None with fewer
    than 2 points or no model.
    """
    del inliers, method
    return _estimate_affine(
        "partial_affine",
        from_,
        to,
        ransacReprojThreshold,
        maxIters,
        confidence,
        refineIters,
        scores,
        random_state,
        n_hypotheses,
    )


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
        Accepted for drop-in compatibility (always SCGP with the 7-point
        solver). A ``cv2.UsacParams`` (cv2's overload
        ``findFundamentalMat(p1, p2, params)``) sets the threshold, the
        confidence and the iteration bound.
    ransacReprojThreshold : float, default=3.0
        Largest Sampson distance (pixels) of an inlier.
    confidence : float, default=0.99
        RANSAC's confidence bound for stopping (see `find_homography`).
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
        Rank 2, scaled to ``F[2, 2] = 1`` like cv2's RANSAC (unit Frobenius
        norm when ``F[2, 2]`` is ~0); None with fewer than 7 points or no
        model. (cv2 returns ``(None, None)`` below 7 points; the adapter
        returns a zero mask so the mask is always an array.)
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
    params, m = _fit(
        "fundamental",
        points1,
        points2,
        ransacReprojThreshold,
        maxIters,
        confidence,
        scores,
        random_state,
        n_hypotheses,
        ("points1", "points2"),
    )
    if params is None:
        return None, m
    return params, m


# cv2 spellings.
findHomography = find_homography
estimateAffine2D = estimate_affine_2d
estimateAffinePartial2D = estimate_affine_partial_2d
findFundamentalMat = find_fundamental_mat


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
    # Filtering is robust fitting: find_homography's default (cv2's method=0)
    # is least squares on every match, which would keep them all.
    kwargs.setdefault("method", _RANSAC)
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
