"""cv2-style adapters of the calibrated pose and the 3-D maps (re-exported by `scgp_robust.opencv`).

* `solve_pnp_ransac` / ``solvePnPRansac`` (both cv2 overloads: the flags
  form and the ``cv2.UsacParams`` form);
* `estimate_affine_3d` / ``estimateAffine3D`` (the RANSAC form and the
  Umeyama ``force_rotation`` form);
* `estimate_translation_3d` / ``estimateTranslation3D``.

Each keeps its cv2 namesake's arguments and return contract (shapes,
dtypes, the failure form) and runs the engine's correspondence loop
(`scgp_robust.engine_pose.fit_pose_correspondences`): the PnP model of
`scgp_robust.models.pnp`, the 3-D maps of `scgp_robust.models.affine3d`.
Malformed input raises ``ValueError`` naming the argument; results are
deterministic (``random_state=0``).

Differences from cv2, and why:

* the pose is refined on the inliers by Levenberg-Marquardt on the
  reprojection error (``cv2.solvePnP(..., SOLVEPNP_ITERATIVE)`` with the
  loop's pose as the guess when cv2 is installed, this package's own
  otherwise) whatever ``flags`` is: ``flags`` only selects cv2's minimal
  solver and final refit, and the loop has one of each (P3P, then LM, the
  maximum-likelihood pose under Gaussian pixel noise);
* ``estimateAffine3D`` and ``estimateTranslation3D`` return the
  least-squares map of the inliers (cv2 returns its best minimal sample's);
  their budget is ``maxIters`` (cv2's fixed 2000, a keyword here).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import _native_loop
from ._opencv_calibrated import normalize_points
from ._validation import _to_float_array, check_fraction, check_int, check_threshold
from .engine_pose import fit_pose_correspondences
from .models._projective import det3_of
from .models.affine3d import AFFINE_3D, TRANSLATION_3D, umeyama
from .models.pnp import (
    pnp_lean_model,
    pose_residuals_sq,
    rotation_to_rvec,
    rvec_to_rotation,
    solve_pnp_iterative,
)

__all__ = [
    "solve_pnp_ransac",
    "solvePnPRansac",
    "estimate_affine_3d",
    "estimateAffine3D",
    "estimate_translation_3d",
    "estimateTranslation3D",
]

_EXTRA_HINT = "pip install scgp_robust[opencv]"
# cv2's flags: SOLVEPNP_* (0 .. 8 over the 4.x and 5.x numberings) and USAC_*.
_PNP_FLAGS = set(range(0, 9)) | set(range(32, 39))
# cv2's estimateAffine3D / estimateTranslation3D draw at most 2000 samples.
_MAX_ITERS_3D = 2000


def _points(x: Any, name: str, dim: int) -> np.ndarray:
    """``(N, dim)`` float64 copy of cv2's layouts ``(N, dim)``, ``(N, 1, dim)``, ``(1, N, dim)``."""
    arr = _to_float_array(x, name)
    if arr.ndim == 3 and arr.shape[1] == 1:
        arr = arr[:, 0, :]
    elif arr.ndim == 3 and arr.shape[0] == 1:
        arr = arr[0]
    elif arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(
            f"{name} must have shape (N, {dim}) (or OpenCV's (N, 1, {dim}) / (1, N, {dim})), "
            f"got shape {arr.shape}."
        )
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(
            f"{name} contains {bad} NaN or infinite value(s); all values must be finite."
        )
    return arr


def _camera(K: Any) -> np.ndarray:
    arr = _to_float_array(K, "cameraMatrix")
    if arr.shape != (3, 3):
        raise ValueError(f"cameraMatrix must be a 3x3 matrix, got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise ValueError("cameraMatrix must be finite.")
    if not (arr[0, 0] > 0 and arr[1, 1] > 0) or det3_of(arr) == 0:
        raise ValueError(
            "cameraMatrix must be an invertible intrinsic matrix with positive focal lengths "
            f"fx = K[0, 0] and fy = K[1, 1], got {arr.tolist()}."
        )
    return arr


def _distortion(d: Any) -> np.ndarray | None:
    """Distortion coefficients, or None when absent or all zero."""
    if d is None:
        return None
    arr = _to_float_array(d, "distCoeffs").ravel()
    if arr.shape[0] == 0:
        return None
    if arr.shape[0] not in (4, 5, 8, 12, 14):
        raise ValueError(
            "distCoeffs must hold 4, 5, 8, 12 or 14 coefficients (cv2's models), "
            f"got {arr.shape[0]}."
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("distCoeffs must be finite.")
    return arr if np.any(arr != 0) else None


def _normalized_image(img: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Image points as focal-scaled normalized coordinates ``(fx x_n, fy y_n)`` (pixel units)."""
    if dist is not None:
        try:
            import cv2
        except ImportError as exc:  # pragma: no cover - exercised with cv2 hidden
            raise ImportError(
                "non-zero distCoeffs need OpenCV (cv2.undistortPoints), which is not installed; "
                f"run `{_EXTRA_HINT}` or pass undistorted points with distCoeffs=None."
            ) from exc
        xn = cv2.undistortPoints(img.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    else:
        xn = normalize_points(img, K, None)
    return xn * np.array([K[0, 0], K[1, 1]])


def _vec3(v: Any, name: str) -> np.ndarray:
    arr = _to_float_array(v, name).ravel()
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(
            f"{name} must be 3 finite numbers (a (3, 1) vector), got shape {arr.shape}."
        )
    return arr


def _usac(params: Any) -> tuple[float, float, int]:
    if not all(hasattr(params, k) for k in ("threshold", "confidence", "maxIterations")):
        raise ValueError(
            "params must be a cv2.UsacParams (with threshold, confidence and maxIterations), "
            f"got {params!r}."
        )
    return (
        check_threshold(params.threshold, "params.threshold"),
        check_fraction(params.confidence, "params.confidence"),
        check_int(params.maxIterations, "params.maxIterations"),
    )


def solve_pnp_ransac(
    objectPoints: Any,
    imagePoints: Any,
    cameraMatrix: Any,
    distCoeffs: Any,
    rvec: Any = None,
    tvec: Any = None,
    useExtrinsicGuess: Any = False,
    iterationsCount: Any = 100,
    reprojectionError: float = 8.0,
    confidence: float = 0.99,
    inliers: Any = None,
    flags: int = 0,
    *,
    params: Any = None,
    random_state: Any = 0,
) -> tuple[Any, ...]:
    """Camera pose from 3-D/2-D correspondences with outliers, as ``cv2.solvePnPRansac``.

    Both of cv2's overloads: ``(objectPoints, imagePoints, cameraMatrix,
    distCoeffs, rvec, tvec, useExtrinsicGuess, iterationsCount,
    reprojectionError, confidence, inliers, flags)`` returns ``(retval,
    rvec, tvec, inliers)``; ``(objectPoints, imagePoints, cameraMatrix,
    distCoeffs, rvec, tvec, inliers, params)`` with a ``cv2.UsacParams``
    (by keyword ``params=``, or in the eighth position as cv2 takes it)
    returns ``(retval, cameraMatrix, rvec, tvec, inliers)``.

    Parameters
    ----------
    objectPoints : array-like of shape (N, 3) or (N, 1, 3)
        World points, ``N >= 4``.
    imagePoints : array-like of shape (N, 2) or (N, 1, 2)
        Their images in pixels.
    cameraMatrix : array-like of shape (3, 3)
        Intrinsics ``K``.
    distCoeffs : array-like or None
        cv2's distortion coefficients; non-zero ones are undone with
        ``cv2.undistortPoints`` (which needs OpenCV).
    rvec, tvec : array-like of shape (3, 1), optional
        With ``useExtrinsicGuess``, a starting pose: kept as a candidate
        next to the loop's (the one with more inliers is refined); without
        them the flag is ignored, as cv2 does. Returned unchanged on failure.
    useExtrinsicGuess : bool, default=False
    iterationsCount : int, default=100
        Upper bound on the minimal samples drawn (cv2's meaning).
    reprojectionError : float, default=8.0
        Inlier threshold in pixels.
    confidence : float, default=0.99
        RANSAC's stopping confidence, in (0, 1].
    inliers : ignored
        cv2's output placeholder.
    flags : int, default=SOLVEPNP_ITERATIVE
        A ``SOLVEPNP_*`` or ``USAC_*`` value (validated; see the module notes).
    params : cv2.UsacParams, optional
        The second overload: its ``threshold``, ``confidence`` and
        ``maxIterations`` replace the three arguments above.
    random_state : int, numpy Generator or None, default=0

    Returns
    -------
    retval : bool
        Whether a pose was found.
    cameraMatrix : ndarray of shape (3, 3)
        Only in the ``params`` form: the intrinsics (float64).
    rvec, tvec : ndarray of shape (3, 1), float64
        The pose (``Xc = R(rvec) X + tvec``); on failure the guess (or zeros).
    inliers : ndarray of shape (K, 1), int32, or None
        Indices of the inliers, ascending; None on failure.

    Raises
    ------
    ValueError
        Malformed points, camera matrix, distortion, threshold, confidence,
        count or flags; fewer than 4 points (cv2's assertion); mismatched
        lengths.
    """
    usac_form = params is not None or (
        iterationsCount is not None
        and all(hasattr(iterationsCount, k) for k in ("threshold", "confidence", "maxIterations"))
    )
    if usac_form:
        if params is None:
            params = iterationsCount  # cv2's 8th position in this overload
        threshold, conf, max_iters = _usac(params)
        guess = False
    else:
        threshold = check_threshold(reprojectionError, "reprojectionError")
        conf = check_fraction(confidence, "confidence")
        max_iters = check_int(iterationsCount, "iterationsCount")
        if (
            isinstance(flags, bool)
            or not isinstance(flags, (int, np.integer))
            or int(flags) not in _PNP_FLAGS
        ):
            raise ValueError(f"flags must be a cv2 SOLVEPNP_* or USAC_* value, got {flags!r}.")
        guess = bool(useExtrinsicGuess)
    obj = _points(objectPoints, "objectPoints", 3)
    img = _points(imagePoints, "imagePoints", 2)
    if obj.shape[0] != img.shape[0]:
        raise ValueError(
            f"objectPoints and imagePoints must have the same number of points, "
            f"got {obj.shape[0]} and {img.shape[0]}."
        )
    if obj.shape[0] < 4:
        raise ValueError(
            f"objectPoints and imagePoints need at least 4 points (as cv2), got {obj.shape[0]}."
        )
    K = _camera(cameraMatrix)
    dist = _distortion(distCoeffs)
    guess_pose = None
    if guess and rvec is not None and tvec is not None:
        # cv2 ignores the flag when no guess is passed (empty rvec / tvec).
        r0, t0 = _vec3(rvec, "rvec"), _vec3(tvec, "tvec")
        guess_pose = np.concatenate([rvec_to_rotation(r0).ravel(), t0])
    fail_r = _vec3(rvec, "rvec").reshape(3, 1) if rvec is not None else np.zeros((3, 1))
    fail_t = _vec3(tvec, "tvec").reshape(3, 1) if tvec is not None else np.zeros((3, 1))
    focal = (float(K[0, 0]), float(K[1, 1]))
    scaled = _normalized_image(img, K, dist)
    pose, mask = _fit_pnp(obj, scaled, focal, threshold, max_iters, conf, random_state, guess_pose)
    if pose is None:
        out: tuple[Any, ...] = (False, fail_r, fail_t, None)
    else:
        rv = rotation_to_rvec(pose[:9].reshape(3, 3)).reshape(3, 1)
        idx = np.flatnonzero(mask).astype(np.int32).reshape(-1, 1)
        out = (True, rv, pose[9:12].reshape(3, 1).copy(), idx)
    if usac_form:
        return (out[0], K.copy(), out[1], out[2], out[3])
    return out


def _fit_pnp(
    obj: np.ndarray,
    scaled: np.ndarray,
    focal: tuple[float, float],
    threshold: float,
    max_iters: int,
    confidence: float,
    random_state: Any,
    guess: np.ndarray | None,
    use_cv2: bool | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """The loop's pose, then LM on its inliers: ``(pose (12,) or None, inlier mask)``."""
    # The compiled P3P when built: the numpy solver's fixed cost per round
    # (~350 us for 32-48 samples) was a fifth of a call at 500 points.
    lm = pnp_lean_model(focal, use_cv2=use_cv2, p3p_solver=_native_loop.p3p_kernel())
    fit = fit_pose_correspondences(
        lm,
        obj,
        scaled,
        threshold=threshold,
        max_iters=max_iters,
        confidence=confidence,
        random_state=random_state,
    )
    t2 = threshold * threshold
    pose, mask = fit.params, fit.inlier_mask
    if guess is not None:
        g_mask = pose_residuals_sq(guess, obj, scaled, focal) <= t2
        if pose is None or np.count_nonzero(g_mask) > np.count_nonzero(mask):
            pose, mask = guess, g_mask
    if pose is None or np.count_nonzero(mask) < 4:
        return None, np.zeros(obj.shape[0], dtype=bool)
    refined = solve_pnp_iterative(obj[mask], scaled[mask], focal, pose, use_cv2=use_cv2)
    r_mask = pose_residuals_sq(refined, obj, scaled, focal) <= t2
    # cv2 reports the inliers of the RANSAC model; the refit is kept when it
    # loses none of them (LM on inliers can only tighten a good pose).
    if np.count_nonzero(r_mask) >= np.count_nonzero(mask):
        pose, mask = refined, r_mask
    if not np.all(np.isfinite(pose)):
        return None, np.zeros(obj.shape[0], dtype=bool)
    return pose, mask


# --------------------------------------------------------------- 3-D maps
def _pairs_3d(src: Any, dst: Any) -> tuple[np.ndarray, np.ndarray]:
    a = _points(src, "src", 3)
    b = _points(dst, "dst", 3)
    if a.shape[0] != b.shape[0]:
        raise ValueError(
            f"src and dst must have the same number of points, got {a.shape[0]} and {b.shape[0]}."
        )
    if a.shape[0] == 0:
        raise ValueError("src and dst need at least 1 point, got 0.")
    return a, b


def estimate_affine_3d(
    src: Any,
    dst: Any,
    out: Any = None,
    inliers: Any = None,
    ransacThreshold: float = 3.0,
    confidence: float = 0.99,
    *,
    force_rotation: bool | None = None,
    maxIters: int = _MAX_ITERS_3D,
    random_state: Any = 0,
) -> tuple[Any, ...]:
    """Robust 3-D affine map ``dst ≈ A src + b``, as ``cv2.estimateAffine3D``.

    Both of cv2's overloads: ``(src, dst, out, inliers, ransacThreshold,
    confidence)`` returns ``(retval, out (3, 4) float64, inliers (N, 1)
    uint8)``, or ``(False, None, None)`` when no map exists (fewer than 4
    points, flat sources); ``(src, dst, force_rotation=...)`` (by keyword,
    as cv2 dispatches it) returns Umeyama's least-squares similarity
    ``([R | t] (3, 4), scale)`` on every point, no outlier handling.

    Parameters
    ----------
    src, dst : array-like of shape (N, 3) or (N, 1, 3)
    out, inliers : ignored
        cv2's output placeholders.
    ransacThreshold : float, default=3.0
        Inlier threshold on the 3-D distance, in ``dst`` units.
    confidence : float, default=0.99
    force_rotation : bool, optional
        Selects the Umeyama overload: True never returns a reflection.
    maxIters : int, default=2000
        Upper bound on the minimal samples (cv2's fixed budget).
    random_state : int, numpy Generator or None, default=0

    Returns
    -------
    tuple
        See above.

    Raises
    ------
    ValueError
        Malformed points or parameters, mismatched lengths; for the Umeyama
        form fewer than 3 points or coincident sources.
    """
    a, b = _pairs_3d(src, dst)
    if force_rotation is not None:
        if a.shape[0] < 3:
            raise ValueError(f"src and dst need at least 3 points, got {a.shape[0]}.")
        res = umeyama(a, b, bool(force_rotation))
        if res is None:
            raise ValueError("src points coincide: no similarity is determined.")
        return res
    return _robust_3d(AFFINE_3D, a, b, ransacThreshold, confidence, maxIters, random_state, (3, 4))


def estimate_translation_3d(
    src: Any,
    dst: Any,
    out: Any = None,
    inliers: Any = None,
    ransacThreshold: float = 3.0,
    confidence: float = 0.99,
    *,
    maxIters: int = _MAX_ITERS_3D,
    random_state: Any = 0,
) -> tuple[Any, ...]:
    """Robust 3-D translation ``dst ≈ src + b``, as ``cv2.estimateTranslation3D``.

    Returns ``(retval, out (1, 3) float64, inliers (N, 1) uint8)`` (cv2's
    shapes), or ``(False, None, None)`` when no translation has enough
    support. Arguments as `estimate_affine_3d`.
    """
    a, b = _pairs_3d(src, dst)
    return _robust_3d(
        TRANSLATION_3D, a, b, ransacThreshold, confidence, maxIters, random_state, (1, 3)
    )


def _robust_3d(
    lm: Any,
    a: np.ndarray,
    b: np.ndarray,
    threshold: Any,
    confidence: Any,
    max_iters: Any,
    random_state: Any,
    shape: tuple[int, int],
) -> tuple[Any, ...]:
    t = check_threshold(threshold, "ransacThreshold")
    conf = check_fraction(confidence, "confidence")
    iters = check_int(max_iters, "maxIters")
    if a.shape[0] < max(lm.min_samples, 4 if lm is AFFINE_3D else 1):
        return False, None, None
    fit = fit_pose_correspondences(
        lm, a, b, threshold=t, max_iters=iters, confidence=conf, random_state=random_state
    )
    if fit.params is None or not math.isfinite(float(np.sum(fit.params))):
        return False, None, None
    mask = fit.inlier_mask.astype(np.uint8).reshape(-1, 1)
    return True, np.asarray(fit.params, dtype=np.float64).reshape(shape), mask


# cv2 spellings.
solvePnPRansac = solve_pnp_ransac
estimateAffine3D = estimate_affine_3d
estimateTranslation3D = estimate_translation_3d
