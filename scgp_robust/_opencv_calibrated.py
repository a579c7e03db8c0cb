"""Calibrated two-view geometry with cv2's conventions: ``findEssentialMat`` and ``recoverPose``.

The implementation behind `scgp_robust.opencv.find_essential_mat` and
`scgp_robust.opencv.recover_pose` (re-exported there under the cv2
spellings too). It keeps only cv2's calling conventions: the overloads,
the normalization of the points by the intrinsics (and the distortion, by
``cv2.undistortPoints``), the threshold divided by the mean focal length,
the choice of estimator by ``method`` and the shapes and dtypes of the
results. The fitting is the engine's correspondence loop
(`scgp_robust.engine_fast.fit_correspondences` with the ``"essential"``
model: Stewénius' five-point solver, Sampson distance in normalized
coordinates, 8-point refits projected to the essential manifold).

What cv2 does, checked on cv2 5.1 (``modules/geometry/src/five-point.cpp``
in 5.x, ``modules/calib3d/src/five-point.cpp`` in 4.x):

* ``RANSAC`` and the ``USAC_*`` flags take the threshold; any other method
  (``LMEDS``, ``0``) is least median of squares, whose threshold is
  ``max(2.5 * 1.4826 * (1 + 5 / (N - 5)) * sqrt(median), 0.001)`` in
  normalized units;
* with exactly 5 points RANSAC / LMEDS return every five-point solution
  stacked ``(3k, 3)``; below 5 points ``(None, None)``;
* E has unit Frobenius norm (RANSAC, LMEDS) or singular values ``(1, 1, 0)``
  (USAC);
* the mask is ``(N, 1)`` uint8 of 0/1.

``recoverPose`` is a thin wrapper: with cv2 installed the cheirality check
is cv2's own ``recoverPose`` on the validated arrays; without it, the same
steps (`decompose_essential`, linear triangulation, points in front of
both cameras and nearer than ``distanceThresh``) in numpy.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from . import _native_loop
from ._validation import (
    _to_float_array,
    as_image_point_pairs,
    as_sample_scores,
    check_fraction,
    check_int,
    check_threshold,
    make_rng,
)
from .engine_fast import _distinct_in_pools, fit_correspondences
from .models._kernels2d import _e_minimal, _f_sq, _Points
from .models._projective import det3_of, inverse3
from .models.essential import decompose_essential, five_point

__all__ = [
    "decompose_essential",
    "find_essential_mat",
    "recover_pose",
]

_RANSAC = 8
_LMEDS = 4
_USAC_FLAGS = range(32, 39)
# cv2's recoverPose without distanceThresh uses 50 (in units of the baseline).
_DEFAULT_DISTANCE = 50.0
# Least median of squares as cv2's LMeDSPointSetRegistrator (see opencv.py).
_LMEDS_OUTLIERS = 0.45
_LMEDS_MIN_THRESHOLD = 0.001
_LMEDS_MIN_DRAWS = 200
_LMEDS_MAX_POINTS = 4000
_EXTRA_HINT = "pip install scgp_robust[opencv]"


def _cv2_or_none() -> Any:
    try:
        import cv2
    except ImportError:  # pragma: no cover - exercised with cv2 hidden
        return None
    return cv2


def _require_cv2(what: str) -> Any:
    cv2 = _cv2_or_none()
    if cv2 is None:  # pragma: no cover - exercised with cv2 hidden
        raise ImportError(
            f"{what} needs OpenCV (cv2), which is not installed; run `{_EXTRA_HINT}`."
        )
    return cv2


# ------------------------------------------------------------ validation
def _camera_matrix(K: Any, name: str) -> np.ndarray:
    """A finite ``3 x 3`` intrinsic matrix with non-zero focal lengths, float64 (a copy)."""
    arr = _to_float_array(K, name)
    if arr.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 camera matrix, got shape {arr.shape}.")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values; all values must be finite.")
    if arr[0, 0] == 0 or arr[1, 1] == 0 or abs(det3_of(arr)) < 1e-300:
        raise ValueError(f"{name} must be invertible with non-zero focal lengths fx and fy.")
    return arr


def _dist_coeffs(d: Any, name: str) -> np.ndarray | None:
    """Distortion coefficients (4, 5, 8, 12 or 14 values), or None when absent or all zero."""
    if d is None:
        return None
    arr = _to_float_array(d, name).ravel()
    if arr.size == 0:
        return None
    if arr.size not in (4, 5, 8, 12, 14):
        raise ValueError(
            f"{name} must hold 4, 5, 8, 12 or 14 distortion coefficients, got {arr.size}."
        )
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values; all values must be finite.")
    return arr if arr.any() else None


def _is_matrix3(x: Any) -> bool:
    if x is None or isinstance(x, (numbers.Number, str)):
        return False
    try:
        return np.shape(x) == (3, 3)
    except Exception:  # noqa: BLE001 - anything that has no shape is not a matrix
        return False


def _looks_like_points(x: Any) -> bool:
    try:
        shape = np.shape(x)
    except Exception:  # noqa: BLE001 - no shape: not points
        return False
    return len(shape) in (2, 3) and shape[-1] == 2


def _is_usac_params(x: Any) -> bool:
    return all(hasattr(x, k) for k in ("threshold", "confidence", "maxIterations"))


def _points(points1: Any, points2: Any) -> tuple[np.ndarray, np.ndarray]:
    a, b = as_image_point_pairs(points1, points2, names=("points1", "points2"))
    if a.shape[0] == 0:
        raise ValueError("points1 and points2 must hold at least one point each, got 0.")
    return a, b


def normalize_points(points: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Pixels to normalized camera coordinates ``K⁻¹ x``.

    Undistorted by ``cv2.undistortPoints`` when ``dist`` is given.
    """
    if dist is not None:
        cv2 = _require_cv2("undistorting points (non-zero distCoeffs)")
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, K, dist).reshape(-1, 2).astype(np.float64)
    Ki = inverse3(K)
    q = points @ Ki[:, 0:2].T
    q += Ki[:, 2]
    return q[:, 0:2] / q[:, 2:3]


def _method_estimator(method: Any) -> str:
    if isinstance(method, bool) or not isinstance(method, numbers.Integral):
        raise ValueError(
            f"method must be cv2.RANSAC, cv2.LMEDS or a cv2.USAC_* flag (an int), got {method!r}."
        )
    m = int(method)
    if m == _RANSAC or m in _USAC_FLAGS:
        return "scgp"
    return "lmeds"


def _confidence(prob: Any) -> float:
    if isinstance(prob, (int, float, np.floating)) and not isinstance(prob, bool):
        p = float(prob)
        if 0.0 <= p <= 1.0:
            return p
    return check_fraction(prob, "prob")


# ------------------------------------------------------ findEssentialMat
def _parse_find_args(args: tuple[Any, ...], kwargs: dict[str, Any]) -> dict[str, Any]:
    """cv2's four overloads of ``findEssentialMat`` as one set of named arguments."""
    names_k = ("cameraMatrix", "method", "prob", "threshold", "maxIters", "mask")
    names_f = ("focal", "pp", "method", "prob", "threshold", "maxIters", "mask")
    names_2 = (
        "cameraMatrix1", "distCoeffs1", "cameraMatrix2", "distCoeffs2",
        "method", "prob", "threshold", "mask",
    )
    names_u = ("cameraMatrix1", "cameraMatrix2", "dist_coeff1", "dist_coeff2", "params", "mask")
    if "params" in kwargs or "dist_coeff1" in kwargs or (
        len(args) >= 5 and _is_usac_params(args[4])
    ):
        form, names = "usac", names_u
    elif "cameraMatrix1" in kwargs or "distCoeffs1" in kwargs or (
        len(args) >= 2
        and _is_matrix3(args[0])
        and (args[1] is None or not isinstance(args[1], (numbers.Number, str)))
    ):
        form, names = "two", names_2
    elif "cameraMatrix" in kwargs or (
        len(args) >= 1 and not isinstance(args[0], numbers.Real) and args[0] is not None
    ):
        form, names = "camera", names_k
    else:
        form, names = "focal", names_f
    return _bind("findEssentialMat", form, names, args, kwargs, leading=2)


def _bind(
    fname: str,
    form: str,
    names: tuple[str, ...],
    args: tuple[Any, ...],
    kwargs: dict[str, Any],
    leading: int = 0,
) -> dict[str, Any]:
    """cv2's argument binding of one overload ``form``: positional ``args`` to ``names``.

    ``leading`` arguments the Python signature already took count in the
    message (findEssentialMat's ``points1, points2``). The result holds
    ``form`` too.
    """
    if len(args) > len(names):
        if leading:
            raise ValueError(
                f"{fname} takes at most {len(names) + leading} positional arguments in this "
                f"form, got {len(args) + leading}."
            )
        raise ValueError(
            f"{fname} takes at most {len(names)} arguments in this form, got {len(args)}."
        )
    out: dict[str, Any] = dict(zip(names, args, strict=False))
    for k, v in kwargs.items():
        if k not in names:
            raise ValueError(f"unexpected argument {k!r} for {fname}'s {form} form.")
        if k in out:
            raise ValueError(f"argument {k!r} given twice.")
        out[k] = v
    out["form"] = form
    return out


def find_essential_mat(
    points1: Any,
    points2: Any,
    *args: Any,
    random_state: Any = 0,
    scores: Any = None,
    **kwargs: Any,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Essential matrix of two calibrated views, like ``cv2.findEssentialMat``.

    Accepts cv2's overloads, positionally or by cv2's argument names:

    * ``(points1, points2, cameraMatrix, method=RANSAC, prob=0.999,
      threshold=1.0, maxIters=1000, mask=None)``;
    * ``(points1, points2, focal=1.0, pp=(0, 0), method, prob, threshold,
      maxIters, mask)``: ``K = [[f, 0, ppx], [0, f, ppy], [0, 0, 1]]``;
    * ``(points1, points2, cameraMatrix1, distCoeffs1, cameraMatrix2,
      distCoeffs2, method, prob, threshold, mask)``: two cameras, points
      undistorted with ``cv2.undistortPoints`` when coefficients are given,
      the threshold divided by the mean focal length of the averaged
      camera matrix, as cv2 does;
    * ``(points1, points2, cameraMatrix1, cameraMatrix2, dist_coeff1,
      dist_coeff2, params, mask)`` with a ``cv2.UsacParams`` (its threshold,
      confidence and maxIterations; the threshold divided by the mean of
      the four focal lengths).

    Parameters
    ----------
    points1, points2 : array-like of shape (N, 2), (N, 1, 2) or (1, N, 2)
        Corresponding pixel coordinates, ``x2ᵀ K2⁻ᵀ E K1⁻¹ x1 = 0``.
    *args, **kwargs
        The rest of cv2's arguments, as listed above. ``method``:
        ``cv2.RANSAC`` and the ``cv2.USAC_*`` flags run SCGP at
        ``threshold`` (largest Sampson distance in pixels of an inlier);
        any other value (``cv2.LMEDS``) is least median of squares, whose
        threshold comes from the data as in cv2. ``prob`` is RANSAC's
        confidence bound for stopping; ``maxIters`` bounds the minimal
        samples (an array in its place is cv2 4.x's older ``mask``
        argument); ``mask`` is cv2's output argument (ignored).
    random_state : int, numpy Generator or None, default=0
        Seed of the sampling (the same seed gives the same result).
    scores : array-like of shape (N,), optional
        Match qualities (higher is better) for the progressive first round.

    Returns
    -------
    E : ndarray of shape (3, 3), float64, or None
        Unit Frobenius norm for RANSAC / LMEDS, singular values ``(1, 1, 0)``
        for the USAC flags (as cv2). With exactly 5 points and RANSAC or
        LMEDS, every five-point solution stacked as ``(3k, 3)``, as cv2.
        None when no model exists.
    mask : ndarray of shape (N, 1), uint8, or None
        1 for the inliers (Sampson distance within the threshold). None with
        fewer than 5 points (cv2's ``(None, None)``); a zero mask when the
        data admit no model.

    Raises
    ------
    ValueError
        For malformed input (NaN, shapes, lengths, a camera matrix that is
        not 3x3 and invertible, a non-positive threshold, unknown arguments).
    """
    a, b = _points(points1, points2)
    n = a.shape[0]
    opts = _parse_find_args(args, kwargs)
    form = opts["form"]
    method: Any = opts.get("method", _RANSAC)
    prob: Any = opts.get("prob", 0.999)
    threshold: Any = opts.get("threshold", 1.0)
    max_iters: Any = opts.get("maxIters", 1000)
    if isinstance(max_iters, np.ndarray) or max_iters is None:
        max_iters = 1000  # cv2 4.x's overload (..., method, prob, threshold, mask)
    if form == "camera":
        K1 = K2 = _camera_matrix(opts["cameraMatrix"], "cameraMatrix")
        d1 = d2 = None
        focal = 0.5 * (K1[0, 0] + K1[1, 1])
    elif form == "focal":
        f = opts.get("focal", 1.0)
        pp = opts.get("pp", (0.0, 0.0))
        f = check_threshold(f, "focal")
        ppa = _to_float_array(pp, "pp").ravel()
        if ppa.shape != (2,) or not np.isfinite(ppa).all():
            raise ValueError(f"pp must be a finite principal point (x, y), got {pp!r}.")
        K1 = K2 = np.array([[f, 0.0, ppa[0]], [0.0, f, ppa[1]], [0.0, 0.0, 1.0]])
        d1 = d2 = None
        focal = f
    else:
        K1 = _camera_matrix(opts.get("cameraMatrix1"), "cameraMatrix1")
        K2 = _camera_matrix(opts.get("cameraMatrix2"), "cameraMatrix2")
        if form == "two":
            d1 = _dist_coeffs(opts.get("distCoeffs1"), "distCoeffs1")
            d2 = _dist_coeffs(opts.get("distCoeffs2"), "distCoeffs2")
            cm0 = 0.5 * (K1 + K2)
            focal = 0.5 * (cm0[0, 0] + cm0[1, 1])
        else:
            d1 = _dist_coeffs(opts.get("dist_coeff1"), "dist_coeff1")
            d2 = _dist_coeffs(opts.get("dist_coeff2"), "dist_coeff2")
            params = opts.get("params")
            if not _is_usac_params(params):
                raise ValueError(f"params must be a cv2.UsacParams, got {type(params).__name__}.")
            threshold = float(params.threshold)
            prob = float(params.confidence)
            max_iters = int(params.maxIterations)
            method = min(_USAC_FLAGS)
            focal = 0.25 * (K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1])
    estimator = _method_estimator(method)
    usac = int(method) in _USAC_FLAGS
    t = check_threshold(threshold, "threshold")
    iters = check_int(max_iters, "maxIters", minimum=1)
    conf = _confidence(prob)
    s = None if scores is None else as_sample_scores(scores, n, "scores")
    if n < 5:
        return None, None
    x1 = normalize_points(a, K1, d1)
    x2 = normalize_points(b, K2, d2)
    # Two sums first (a finite total is the common case), the exact test only after.
    if not math.isfinite(float(x1.sum()) + float(x2.sum())) and not (
        np.isfinite(x1).all() and np.isfinite(x2).all()
    ):
        raise ValueError("points1 / points2 map to non-finite normalized coordinates.")
    t_norm = t / abs(focal)
    E, mask = _estimate(x1, x2, estimator, t_norm, iters, conf, s, random_state, usac)
    return E, mask


def _estimate(
    x1: np.ndarray,
    x2: np.ndarray,
    estimator: str,
    threshold: float,
    max_iters: int,
    confidence: float,
    scores: np.ndarray | None,
    random_state: Any,
    usac: bool,
) -> tuple[np.ndarray | None, np.ndarray]:
    """E of normalized points by SCGP (at ``threshold``) or cv2's least-median threshold."""
    n = x1.shape[0]
    scale = math.sqrt(2.0) if usac else 1.0
    if n == 5:
        E, _ = five_point(x1[None], x2[None])
        if E.shape[0] == 0:
            return None, np.zeros((n, 1), dtype=np.uint8)
        if usac:
            E = E[:1]
        return (E.reshape(-1, 3, 3) * scale).reshape(-1, 3), np.ones((n, 1), dtype=np.uint8)
    if estimator == "lmeds":
        lm = _lmeds_threshold(x1, x2, max_iters, confidence, random_state)
        if lm is None:
            return None, np.zeros((n, 1), dtype=np.uint8)
        threshold = lm
    fit = fit_correspondences(
        "essential",
        x1,
        x2,
        threshold=threshold,
        max_iters=max_iters,
        confidence=confidence,
        scores=scores,
        random_state=random_state,
        diagnostics=False,
        names=("points1", "points2"),
    )
    if fit.params is None:
        return None, np.zeros((n, 1), dtype=np.uint8)
    # The engine ends E with the five-point search and polish on the
    # manifold (`engine_fast._essential_search`); the mask follows it.
    E = fit.params.reshape(3, 3)
    return E * scale, fit.inlier_mask.view(np.uint8).reshape(n, 1)


def _lmeds_threshold(
    x1: np.ndarray, x2: np.ndarray, max_iters: int, confidence: float, random_state: Any
) -> float | None:
    """cv2's least-median-of-squares threshold for E (normalized units), or None.

    ``LMeDSPointSetRegistrator``: over five-point samples, the least median
    (the ``N // 2``-th smallest) squared Sampson distance; its Rousseeuw
    scale ``2.5 * 1.4826 * (1 + 5 / (N - 5)) * sqrt(median)``, at least
    0.001. cv2 draws ``RANSACUpdateNumIters(prob, 0.45, 5, maxIters)``
    samples; at least ``_LMEDS_MIN_DRAWS`` are drawn here (within
    ``maxIters``): the threshold is only as good as the best sample.
    """
    n, m = x1.shape[0], 5
    miss = math.log(max(1.0 - confidence, np.finfo(float).tiny))
    clean = math.log(1.0 - (1.0 - _LMEDS_OUTLIERS) ** m)
    cv2_draws = max_iters if -miss >= max_iters * -clean else round(miss / clean)
    draws = min(max(cv2_draws, 3, _LMEDS_MIN_DRAWS), max(max_iters, 3))
    rng = random_state if isinstance(random_state, np.random.Generator) else make_rng(
        random_state
    )
    data = np.hstack([x1, x2])
    if n > _LMEDS_MAX_POINTS:
        data = data[np.sort(rng.choice(n, size=_LMEDS_MAX_POINTS, replace=False))]
    pts = _Points(data)
    idx = _distinct_in_pools(rng, np.full(draws, pts.n), m)
    kernel = _native_loop.five_point_kernel()
    if kernel is None:
        E = _e_minimal(pts.cols[:, idx])
    else:  # the compiled solver: the same solutions, a third of the time
        E = kernel(pts.data[idx, 0:2], pts.data[idx, 2:4])[0]
    if E.shape[0] == 0:
        return None
    k = pts.n // 2
    least = math.inf
    for e in E:
        r2 = _f_sq(e, pts)
        least = min(least, float(np.partition(r2, k)[k]))
    if not math.isfinite(least):
        return None
    sigma = 2.5 * 1.4826 * (1.0 + 5.0 / (n - m)) * math.sqrt(least)
    return max(sigma, _LMEDS_MIN_THRESHOLD)


# ------------------------------------------------------------ recoverPose


def _triangulate(P1: np.ndarray, P2: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of normalized points, ``(4, N)`` homogeneous.

    The method of ``cv2.triangulatePoints``.
    """
    A = np.stack(
        [
            x1[:, 0:1] * P1[2] - P1[0],
            x1[:, 1:2] * P1[2] - P1[1],
            x2[:, 0:1] * P2[2] - P2[0],
            x2[:, 1:2] * P2[2] - P2[1],
        ],
        axis=1,
    )  # (N, 4, 4)
    _, _, Vt = np.linalg.svd(A)
    return Vt[:, 3, :].T


def _recover_numpy(
    E: np.ndarray, x1: np.ndarray, x2: np.ndarray, mask: np.ndarray | None, dist: float
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """cv2's recoverPose on normalized points: the pose with the most points in front."""
    R1, R2, t = decompose_essential(E)
    P0 = np.hstack([np.eye(3), np.zeros((3, 1))])
    best: tuple[int, Any, Any, Any, Any] | None = None
    for R, tt in ((R1, t), (R2, t), (R1, -t), (R2, -t)):
        P = np.hstack([R, tt])
        Q = _triangulate(P0, P, x1, x2)
        with np.errstate(all="ignore"):
            ok = Q[2] * Q[3] > 0
            Qn = Q / Q[3]
            ok &= Qn[2] < dist
            Q2 = P @ Qn
            ok &= (Q2[2] > 0) & (Q2[2] < dist)
        if mask is not None:
            ok &= mask
        good = int(np.count_nonzero(ok))
        if best is None or good > best[0]:
            best = (good, R, tt, ok, Q)
    assert best is not None
    return best


def _parse_recover_args(args: tuple[Any, ...], kwargs: dict[str, Any]) -> dict[str, Any]:
    """cv2's four overloads of ``recoverPose`` as named arguments."""
    first = args[0] if args else kwargs.get("E", kwargs.get("points1"))
    two = "cameraMatrix1" in kwargs or "distCoeffs1" in kwargs or (
        first is not None and not _is_matrix3(first) and _looks_like_points(first)
    )
    if two:
        names: tuple[str, ...] = (
            "points1", "points2", "cameraMatrix1", "distCoeffs1", "cameraMatrix2",
            "distCoeffs2", "E", "R", "t", "method", "prob", "threshold", "mask",
        )
        form = "two"
    else:
        rest = args[3:]
        if "distanceThresh" in kwargs or (
            len(rest) >= 2 and _is_matrix3(rest[0]) and isinstance(rest[1], numbers.Real)
        ):
            names = ("E", "points1", "points2", "cameraMatrix", "distanceThresh", "R", "t",
                     "mask", "triangulatedPoints")
            form = "distance"
        elif "cameraMatrix" in kwargs or (rest and _is_matrix3(rest[0])):
            names = ("E", "points1", "points2", "cameraMatrix", "R", "t", "mask")
            form = "camera"
        else:
            names = ("E", "points1", "points2", "R", "t", "focal", "pp", "mask")
            form = "focal"
    return _bind("recoverPose", form, names, args, kwargs)


def _input_mask(mask: Any, n: int) -> np.ndarray | None:
    if mask is None:
        return None
    arr = np.asarray(mask)
    if arr.size == 0:
        return None
    if arr.size != n:
        raise ValueError(f"mask must hold one value per point ({n}), got {arr.size}.")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ValueError(f"mask must hold numbers, got dtype {arr.dtype}.")
    return arr.reshape(n) != 0


def _essential_input(E: Any) -> np.ndarray:
    arr = _to_float_array(E, "E")
    if arr.ndim == 2 and arr.shape[1] == 3 and arr.shape[0] % 3 == 0 and arr.shape[0] > 3:
        arr = arr[:3]  # cv2 takes the first of stacked solutions
    if arr.shape != (3, 3):
        raise ValueError(f"E must be a 3x3 essential matrix, got shape {arr.shape}.")
    if not np.isfinite(arr).all():
        raise ValueError("E contains NaN or infinite values; all values must be finite.")
    return arr


def recover_pose(*args: Any, **kwargs: Any) -> tuple[Any, ...]:
    """Relative pose from an essential matrix and the points, like ``cv2.recoverPose``.

    cv2's overloads, positionally or by cv2's argument names:

    * ``(E, points1, points2, cameraMatrix[, R, t, mask])`` →
      ``(retval, R, t, mask)``;
    * ``(E, points1, points2[, R, t, focal=1.0, pp=(0, 0), mask])`` →
      ``(retval, R, t, mask)``;
    * ``(E, points1, points2, cameraMatrix, distanceThresh[, R, t, mask,
      triangulatedPoints])`` → ``(retval, R, t, mask, triangulatedPoints)``;
    * ``(points1, points2, cameraMatrix1, distCoeffs1, cameraMatrix2,
      distCoeffs2[, E, R, t, method=RANSAC, prob=0.999, threshold=1.0,
      mask])`` → ``(retval, E, R, t, mask)``: E estimated by
      `find_essential_mat` on the undistorted normalized points (so, as in
      cv2, ``threshold`` is in normalized units here), then the pose.

    A thin wrapper: the cheirality check is cv2's own when cv2 is installed,
    the same steps in numpy otherwise. ``R``, ``t`` and ``triangulatedPoints``
    given as arguments are cv2's output arrays (ignored).

    Returns
    -------
    retval : int
        Points (among ``mask``'s inliers when a mask is given) in front of
        both cameras and nearer than ``distanceThresh`` (50 by default).
    R : ndarray of shape (3, 3), float64
    t : ndarray of shape (3, 1), float64, unit length
    mask : ndarray of shape (N, 1), uint8
        ``mask`` (all points when None) restricted to those points: as in
        cv2, the passing points are 255 without an input mask and keep the
        input's value (1 for findEssentialMat's masks) with one.
    triangulatedPoints : ndarray of shape (4, N), float64 (distance form only)
    E : ndarray of shape (3, 3) (two-camera form only)

    Raises
    ------
    ValueError
        For malformed input. The two-camera form raises it too when no
        essential matrix exists (cv2 fails an assertion there).
    """
    opts = _parse_recover_args(args, kwargs)
    form = opts["form"]
    if form == "two":
        a, b = _points(opts.get("points1"), opts.get("points2"))
        K1 = _camera_matrix(opts.get("cameraMatrix1"), "cameraMatrix1")
        K2 = _camera_matrix(opts.get("cameraMatrix2"), "cameraMatrix2")
        d1 = _dist_coeffs(opts.get("distCoeffs1"), "distCoeffs1")
        d2 = _dist_coeffs(opts.get("distCoeffs2"), "distCoeffs2")
        x1 = normalize_points(a, K1, d1)
        x2 = normalize_points(b, K2, d2)
        E, mask = find_essential_mat(
            x1, x2, np.eye(3), opts.get("method", _RANSAC), opts.get("prob", 0.999),
            opts.get("threshold", 1.0),
        )
        if E is None or mask is None or E.shape != (3, 3):
            raise ValueError("no essential matrix exists for these points (degenerate data).")
        retval, R, t, mask_out, _ = _recover(E, x1, x2, mask, _DEFAULT_DISTANCE)
        return retval, E, R, t, mask_out
    E = _essential_input(opts.get("E"))
    a, b = _points(opts.get("points1"), opts.get("points2"))
    n = a.shape[0]
    if form == "focal":
        f = check_threshold(opts.get("focal", 1.0), "focal")
        ppa = _to_float_array(opts.get("pp", (0.0, 0.0)), "pp").ravel()
        if ppa.shape != (2,) or not np.isfinite(ppa).all():
            raise ValueError("pp must be a finite principal point (x, y).")
        K = np.array([[f, 0.0, ppa[0]], [0.0, f, ppa[1]], [0.0, 0.0, 1.0]])
    else:
        K = _camera_matrix(opts.get("cameraMatrix"), "cameraMatrix")
    dist = _DEFAULT_DISTANCE
    if form == "distance":
        dist = check_threshold(opts.get("distanceThresh"), "distanceThresh")
    mask = _input_mask(opts.get("mask"), n)
    x1 = normalize_points(a, K, None)
    x2 = normalize_points(b, K, None)
    retval, R, t, mask_out, Q = _recover(E, x1, x2, mask, dist)
    if form == "distance":
        return retval, R, t, mask_out, Q
    return retval, R, t, mask_out


def _recover(
    E: np.ndarray, x1: np.ndarray, x2: np.ndarray, mask: Any, dist: float
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The cheirality check on normalized points: cv2's own when installed, else numpy's.

    The output mask follows cv2: without an input mask the points that pass
    are 255 (cv2's comparison result), with one they keep its value (a 0/1
    mask from findEssentialMat stays 0/1).
    """
    n = x1.shape[0]
    m = _input_mask(mask, n)
    # The caller's values as uint8 (bool masks as 0/1); never the caller's array.
    raw = None if m is None else np.where(
        m, np.asarray(mask).reshape(n).astype(np.int64) & 255, 0
    ).astype(np.uint8)
    if raw is not None and np.asarray(mask).dtype == bool:
        raw = m.astype(np.uint8)
    cv2 = _cv2_or_none()
    if cv2 is not None:
        kw = {} if raw is None else {"mask": raw.reshape(n, 1).copy()}
        retval, R, t, mask_out, Q = cv2.recoverPose(
            np.ascontiguousarray(E, dtype=np.float64),
            np.ascontiguousarray(x1, dtype=np.float64),
            np.ascontiguousarray(x2, dtype=np.float64),
            np.eye(3),
            distanceThresh=dist,
            **kw,
        )
        return (
            int(retval),
            np.asarray(R, dtype=np.float64),
            np.asarray(t, dtype=np.float64),
            np.asarray(mask_out, dtype=np.uint8).reshape(n, 1),
            np.asarray(Q, dtype=np.float64),
        )
    good, R, t, ok, Q = _recover_numpy(E, x1, x2, m, dist)
    out = np.where(ok, 255 if raw is None else raw, 0).astype(np.uint8).reshape(n, 1)
    return good, R, t, out, Q
