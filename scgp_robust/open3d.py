"""Open3D-compatible drop-ins backed by SCGP.

* `segment_plane` / `segment_planes`: like ``PointCloud.segment_plane``;
* `registration_based_on_correspondence`: like
  ``open3d.pipelines.registration.registration_ransac_based_on_correspondence``;
* `registration_based_on_feature_matching`: like
  ``registration_ransac_based_on_feature_matching``.

Open3D is an optional extra (``pip install scgp_robust[open3d]``) and is
imported only when a function needs one of its types: this module imports
without it, and `segment_plane` on a plain ``(N, 3)`` array works without it.

Differences from Open3D, on purpose
-----------------------------------
* Plane: ``num_iterations`` is an upper bound on the number of plane
  hypotheses (SCGP needs a few hundred at most, each of which votes for
  every point); ``probability`` is accepted and ignored (there is no
  RANSAC stopping rule); ``ransac_n`` must be at least 3 like Open3D's, and
  hypotheses are always minimal 3-point samples. ``seed`` makes the result
  deterministic (Open3D 0.20 uses its global seed,
  ``open3d.utility.random.seed``).
* Registration: ``fitness``, ``inlier_rmse`` and ``correspondence_set``
  refer to the *input* correspondences with residual below
  ``max_correspondence_distance`` (as Open3D's RANSAC scores its
  hypotheses). Open3D 0.20 re-evaluates its final answer with nearest
  neighbours in the target cloud instead; pass
  ``result_correspondences="nearest"`` for exactly that convention.
  ``checkers`` and ``criteria`` are accepted for call compatibility and not
  needed: the pairwise affinity already is an edge-length check over all
  pairs. When no motion is found the result is Open3D's empty
  ``RegistrationResult()`` (identity, fitness 0), as Open3D returns.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from ._validation import (
    NoModelFoundError,
    as_points,
    check_fraction,
    check_int,
    check_threshold,
    make_rng,
)
from .registration import register_correspondences

__all__ = [
    "segment_plane",
    "segment_planes",
    "registration_based_on_correspondence",
    "registration_based_on_feature_matching",
    "match_features",
    "voxel_density",
]

_EXTRA_HINT = "install it with `pip install scgp_robust[open3d]`"

#: Points given to the plane engine; larger clouds are subsampled (seeded)
#: for it, and every point is then classified by the refit plane.
PLANE_ENGINE_POINTS = 20_000
#: Default plane-hypothesis budget (``num_iterations`` larger than this is
#: capped: every SCGP hypothesis votes for every point, so few suffice).
PLANE_HYPOTHESES = 100
#: Subsample for the spectral step of plane fitting.
PLANE_SPECTRAL_POINTS = 1000


def _open3d() -> Any:
    """Import Open3D or raise an ImportError that names the extra."""
    try:
        import open3d
    except ImportError as exc:
        raise ImportError(
            f"this function of scgp_robust.open3d needs Open3D; {_EXTRA_HINT}."
        ) from exc
    return open3d


def _is_point_cloud(obj: Any) -> bool:
    # Duck typing avoids importing Open3D only to test a numpy array.
    return type(obj).__name__ == "PointCloud" and hasattr(obj, "points")


def _points_of(obj: Any, name: str) -> np.ndarray:
    """(N, 3) float64 copy of a PointCloud's points or of an array."""
    if _is_point_cloud(obj):
        return as_points(np.asarray(obj.points), name, dim=3, min_points=0)
    return as_points(obj, name, dim=3, min_points=0)


def _as_cloud(o3d: Any, obj: Any, points: np.ndarray) -> Any:
    if _is_point_cloud(obj):
        return obj
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))


# --------------------------------------------------------------------------
# Planes
# --------------------------------------------------------------------------


def _check_ransac_n(ransac_n: Any) -> int:
    return check_int(ransac_n, "ransac_n", minimum=3)


#: Cell size of the density prior, in distance thresholds.
DENSITY_CELL = 3.0


def voxel_density(points: np.ndarray, cell: float) -> np.ndarray:
    """Number of points in each point's voxel of side ``cell`` (a sampling prior).

    Points on a surface are denser than scattered outliers: a voxel that a
    plane crosses holds the plane's points on top of the background. Drawing
    plane hypotheses from dense voxels first (progressive sampling, as
    PROSAC orders by quality) makes clean samples common even at 90 %
    outliers, for the price of one sort of the voxel keys.
    """
    q = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    q -= q.min(axis=0)
    dims = q.max(axis=0) + 1
    if float(np.prod(dims.astype(np.float64))) < 2.0**62:
        key = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    else:  # a huge extent in cells: unique rows instead of one integer key
        _, inverse, counts = np.unique(q, axis=0, return_inverse=True, return_counts=True)
    return counts[inverse.ravel()].astype(np.float64)


def _segment_plane_array(
    points: np.ndarray,
    distance_threshold: float,
    n_hypotheses: int,
    rng: np.random.Generator,
    options: dict[str, Any],
) -> tuple[np.ndarray, np.ndarray]:
    """Plane and strict-inlier mask of ``points``; zeros and an empty mask if none."""
    from .engine import fit_model
    from .models import get_model

    model = get_model("plane")
    n = points.shape[0]
    if n > PLANE_ENGINE_POINTS:
        sub = np.sort(rng.choice(n, size=PLANE_ENGINE_POINTS, replace=False))
        engine_points = points[sub]
    else:
        engine_points = points
    opts = {
        "n_hypotheses": n_hypotheses,
        "max_spectral_points": PLANE_SPECTRAL_POINTS,
        "spectral_max_iter": 5,
    }
    density_prior = options.pop("density_prior", True)
    opts.update(options)
    if density_prior and "sample_scores" not in opts:
        opts["sample_scores"] = voxel_density(engine_points, DENSITY_CELL * distance_threshold)
    try:
        result = fit_model(
            model,
            engine_points,
            residual_threshold=distance_threshold,
            random_state=rng,
            **opts,
        )
    except NoModelFoundError:
        return np.zeros(4), np.zeros(n, dtype=bool)
    params = np.asarray(result.params, dtype=np.float64)
    # Classify every point by the refit plane, refit on them, once more
    # (on a subsample the plane is already right; this only uses all points).
    mask = model.residuals(params, points) < distance_threshold
    for _ in range(2):
        if np.count_nonzero(mask) < 3:
            break
        refit = model.fit(points[mask])
        if refit is None:
            break
        new_mask = model.residuals(refit, points) < distance_threshold
        if np.count_nonzero(new_mask) < np.count_nonzero(mask):
            break
        params, changed = refit, not np.array_equal(new_mask, mask)
        mask = new_mask
        if not changed:
            break
    return params, mask


def segment_plane(
    pcd: Any,
    distance_threshold: float,
    ransac_n: int = 3,
    num_iterations: int = 1000,
    probability: float = 0.99999999,
    *,
    seed: int | np.random.Generator | None = None,
    **options: Any,
) -> tuple[np.ndarray, list[int]]:
    """Segment the dominant plane, with the contract of ``PointCloud.segment_plane``.

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud or array-like of shape (N, 3)
        The cloud (not modified).
    distance_threshold : float
        A point is an inlier when its distance to the plane is below this.
    ransac_n : int, default 3
        Accepted for compatibility (must be ≥ 3, as in Open3D); hypotheses
        are minimal 3-point samples.
    num_iterations : int, default 1000
        Upper bound on the number of plane hypotheses (at most 100 are
        drawn by default).
    probability : float, default 0.99999999
        Accepted for compatibility; SCGP has no RANSAC stopping rule.
    seed : int or numpy Generator, optional
        Makes the result deterministic (bit-identical for the same seed).
    **options
        ``density_prior`` (default True): draw the first hypotheses from
        points in dense voxels (`voxel_density`, cell = 3 thresholds);
        everything else is passed to `scgp_robust.engine.fit_model` (e.g.
        ``kernel``, ``n_hypotheses``, ``max_spectral_points``,
        ``sample_scores``).

    Returns
    -------
    plane_model : ndarray of shape (4,)
        ``[a, b, c, d]`` with unit normal: ``a x + b y + c z + d = 0``,
        least-squares refit on the inliers. All zeros when no plane exists.
    inliers : list of int
        Indices of the points closer than ``distance_threshold``, increasing.

    Raises
    ------
    ValueError
        On a bad cloud (NaN, wrong shape, fewer than 3 points) or bad
        parameters.

    Notes
    -----
    Clouds larger than 20 000 points are handled in bounded memory: the
    engine runs on a seeded subsample (its spectral step on 1000 points),
    and every point is classified by the refit plane.
    """
    points = _points_of(pcd, "pcd")
    if points.shape[0] < 3:
        raise ValueError(f"segment_plane needs at least 3 points, got {points.shape[0]}.")
    distance_threshold = check_threshold(distance_threshold, "distance_threshold")
    _check_ransac_n(ransac_n)
    num_iterations = check_int(num_iterations, "num_iterations", minimum=1)
    check_fraction(probability, "probability")
    rng = make_rng(seed)
    n_hyp = options.pop("n_hypotheses", min(num_iterations, PLANE_HYPOTHESES))
    params, mask = _segment_plane_array(points, distance_threshold, n_hyp, rng, options)
    return params, np.flatnonzero(mask).tolist()


def segment_planes(
    pcd: Any,
    distance_threshold: float,
    max_planes: int = 5,
    min_inliers: int | None = None,
    ransac_n: int = 3,
    num_iterations: int = 1000,
    *,
    seed: int | np.random.Generator | None = None,
    **options: Any,
) -> list[tuple[np.ndarray, list[int]]]:
    """Segment several planes, largest first, each removed before the next.

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud or array-like of shape (N, 3)
    distance_threshold : float
    max_planes : int, default 5
    min_inliers : int, optional
        Stop when the next plane has fewer inliers (default: 1 % of the
        points, at least 3).
    ransac_n, num_iterations
        As in `segment_plane`.
    seed : int or numpy Generator, optional
    **options
        Passed to `segment_plane`'s engine.

    Returns
    -------
    list of (plane_model, inliers)
        Each as `segment_plane` returns it, with indices into the original
        cloud; disjoint inlier sets, sorted by decreasing size.
    """
    points = _points_of(pcd, "pcd")
    n = points.shape[0]
    if n < 3:
        raise ValueError(f"segment_planes needs at least 3 points, got {n}.")
    distance_threshold = check_threshold(distance_threshold, "distance_threshold")
    max_planes = check_int(max_planes, "max_planes", minimum=1)
    _check_ransac_n(ransac_n)
    num_iterations = check_int(num_iterations, "num_iterations", minimum=1)
    if min_inliers is None:
        min_inliers = max(3, int(np.ceil(0.01 * n)))
    min_inliers = check_int(min_inliers, "min_inliers", minimum=3)
    rng = make_rng(seed)
    n_hyp = options.pop("n_hypotheses", min(num_iterations, PLANE_HYPOTHESES))
    remaining = np.arange(n)
    planes: list[tuple[np.ndarray, list[int]]] = []
    while len(planes) < max_planes and remaining.size >= max(3, min_inliers):
        params, mask = _segment_plane_array(
            points[remaining], distance_threshold, n_hyp, rng, dict(options)
        )
        if np.count_nonzero(mask) < min_inliers:
            break
        planes.append((params, remaining[mask].tolist()))
        remaining = remaining[~mask]
    planes.sort(key=lambda p: -len(p[1]))
    return planes


# --------------------------------------------------------------------------
# Registration
# --------------------------------------------------------------------------


def _as_correspondences(corres: Any, n_source: int, n_target: int) -> np.ndarray:
    """Validate correspondences into a (K, 2) int64 array."""
    if type(corres).__name__ == "Vector2iVector":
        arr = np.asarray(corres)
    else:
        try:
            arr = np.asarray(corres)
        except Exception as exc:
            raise ValueError(f"corres must be a (K, 2) array of indices: {exc}") from None
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ValueError(f"corres must hold integer indices, got dtype {arr.dtype}.")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(
            f"corres must have shape (K, 2) (source index, target index), got {arr.shape}."
        )
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ValueError("corres must hold integer indices, got non-integer values.")
    arr = arr.astype(np.int64)
    for col, size, what in ((0, n_source, "source"), (1, n_target, "target")):
        if arr.shape[0] and (arr[:, col].min() < 0 or arr[:, col].max() >= size):
            bad = int(np.count_nonzero((arr[:, col] < 0) | (arr[:, col] >= size)))
            raise ValueError(
                f"corres has {bad} {what} index(es) outside [0, {size}) "
                f"(the {what} cloud has {size} points)."
            )
    return arr


def _check_estimation(estimation_method: Any) -> None:
    if estimation_method is None:
        return
    if type(estimation_method).__name__ != "TransformationEstimationPointToPoint":
        raise ValueError(
            "only TransformationEstimationPointToPoint (without scaling) is supported, "
            f"got {type(estimation_method).__name__}."
        )
    if getattr(estimation_method, "with_scaling", False):
        raise ValueError(
            "TransformationEstimationPointToPoint(with_scaling=True) is not supported."
        )


def registration_based_on_correspondence(
    source: Any,
    target: Any,
    corres: Any,
    max_correspondence_distance: float,
    estimation_method: Any = None,
    ransac_n: int = 3,
    checkers: Any = None,
    criteria: Any = None,
    *,
    seed: int | np.random.Generator | None = None,
    result_correspondences: str = "input",
    **options: Any,
) -> Any:
    """Global registration from putative correspondences, with pairwise SCGP.

    Same call as ``registration_ransac_based_on_correspondence``. The
    affinity between correspondences ``i`` and ``j`` is a kernel of
    ``| ‖pᵢ − pⱼ‖ − ‖qᵢ − qⱼ‖ |`` with the chance level removed; its
    dominant eigenvector is discretized into the consistent set, a
    weighted Kabsch fit is made on it, and inliers are reselected by
    residual and refit (see `scgp_robust.registration`).

    Parameters
    ----------
    source, target : open3d.geometry.PointCloud or array-like of shape (N, 3)
        Not modified.
    corres : open3d.utility.Vector2iVector or array-like of shape (K, 2)
        ``(source index, target index)`` pairs.
    max_correspondence_distance : float
        Inlier threshold on ``‖T p − q‖``.
    estimation_method : TransformationEstimationPointToPoint, optional
        Only point-to-point without scaling is supported.
    ransac_n : int, default 3
        Must be ≥ 3 (as in Open3D); the minimal set is always 3.
    checkers, criteria
        Accepted for call compatibility; not needed.
    seed : int or numpy Generator, optional
        Seeds the spectral subsample (bit-identical results per seed).
    result_correspondences : {"input", "nearest"}, default "input"
        ``"input"``: fitness, RMSE and ``correspondence_set`` over the input
        correspondences. ``"nearest"``: Open3D 0.20's final evaluation
        (nearest target neighbour of every transformed source point).
    **options
        Passed to `scgp_robust.registration.register_correspondences`
        (``kernel``, ``initial_size``, ``memory_budget``, ...).

    Returns
    -------
    open3d.pipelines.registration.RegistrationResult
    """
    o3d = _open3d()
    P_all = _points_of(source, "source")
    Q_all = _points_of(target, "target")
    threshold = check_threshold(max_correspondence_distance, "max_correspondence_distance")
    _check_estimation(estimation_method)
    _check_ransac_n(ransac_n)
    if result_correspondences not in ("input", "nearest"):
        raise ValueError(
            f"result_correspondences must be 'input' or 'nearest', got {result_correspondences!r}."
        )
    c = _as_correspondences(corres, P_all.shape[0], Q_all.shape[0])
    if c.shape[0] < 3:
        raise ValueError(f"at least 3 correspondences are needed, got {c.shape[0]}.")
    reg = o3d.pipelines.registration
    try:
        found = register_correspondences(
            P_all[c[:, 0]],
            Q_all[c[:, 1]],
            max_correspondence_distance=threshold,
            random_state=seed,
            **options,
        )
    except NoModelFoundError:
        return reg.RegistrationResult()
    if result_correspondences == "nearest":
        return reg.evaluate_registration(
            _as_cloud(o3d, source, P_all),
            _as_cloud(o3d, target, Q_all),
            threshold,
            found.transformation,
        )
    result = reg.RegistrationResult()
    result.transformation = found.transformation
    result.fitness = float(found.fitness)
    result.inlier_rmse = float(found.inlier_rmse)
    result.correspondence_set = o3d.utility.Vector2iVector(
        c[found.inlier_mask].astype(np.int32)
    )
    return result


def _feature_matrix(feature: Any, n_points: int, name: str) -> np.ndarray:
    """(n_points, dim) float array of an Open3D Feature or an array."""
    if type(feature).__name__ == "Feature" and hasattr(feature, "data"):
        F = np.asarray(feature.data).T
    else:
        F = np.asarray(feature)
        if F.ndim == 2 and F.shape[0] != n_points and F.shape[1] == n_points:
            F = F.T  # Open3D's (dim, N) layout given as an array
    F = as_points(F, name, min_points=0)
    if F.shape[0] != n_points:
        raise ValueError(
            f"{name} must have one feature per point ({n_points}), got {F.shape[0]}."
        )
    return F


def _nearest(queries: np.ndarray, base: np.ndarray, block_bytes: int = 32 * 2**20) -> np.ndarray:
    """Index of the nearest row of ``base`` for every row of ``queries`` (Euclidean).

    Brute force by blocks of a float32 product (``‖b‖² − 2 q·b``; ``‖q‖²``
    does not change the argmin): FPFH's 33 dimensions are too many for a
    k-d tree to prune well, and a BLAS product is many times faster.
    """
    base32 = np.ascontiguousarray(base, dtype=np.float32)
    bn = np.einsum("ij,ij->i", base32, base32)
    out = np.empty(queries.shape[0], dtype=np.int64)
    rows = max(1, block_bytes // (4 * max(1, base32.shape[0])))
    for s in range(0, queries.shape[0], rows):
        q = np.asarray(queries[s : s + rows], dtype=np.float32)
        d = q @ base32.T
        d *= -2.0
        d += bn
        out[s : s + rows] = np.argmin(d, axis=1)
    return out


def match_features(
    source_feature: np.ndarray, target_feature: np.ndarray, mutual_filter: bool
) -> np.ndarray:
    """Nearest-neighbour feature matches, as Open3D's feature-matching RANSAC builds them.

    Parameters
    ----------
    source_feature : ndarray of shape (N, dim)
    target_feature : ndarray of shape (M, dim)
    mutual_filter : bool
        Keep only pairs that are each other's nearest neighbour (falling
        back to all source → target matches when fewer than 9 survive, as
        Open3D does with ``ransac_n = 3``).

    Returns
    -------
    ndarray of shape (K, 2), int64
        ``(source index, target index)`` pairs.
    """
    src_to_tgt = _nearest(source_feature, target_feature)
    corres = np.column_stack([np.arange(source_feature.shape[0]), src_to_tgt])
    if mutual_filter:
        tgt_to_src = _nearest(target_feature, source_feature)
        keep = tgt_to_src[src_to_tgt] == np.arange(source_feature.shape[0])
        if np.count_nonzero(keep) >= 9:
            corres = corres[keep]
    return corres.astype(np.int64)


def registration_based_on_feature_matching(
    source: Any,
    target: Any,
    source_feature: Any,
    target_feature: Any,
    mutual_filter: bool,
    max_correspondence_distance: float,
    estimation_method: Any = None,
    ransac_n: int = 3,
    checkers: Any = None,
    criteria: Any = None,
    *,
    seed: int | np.random.Generator | None = None,
    result_correspondences: str = "input",
    **options: Any,
) -> Any:
    """Global registration from feature matches (e.g. FPFH), with pairwise SCGP.

    Same call as ``registration_ransac_based_on_feature_matching``: every
    source point is matched to its nearest target point in feature space
    (optionally mutual nearest neighbours), then
    `registration_based_on_correspondence` runs on those matches.

    Parameters
    ----------
    source, target : open3d.geometry.PointCloud or array-like of shape (N, 3)
    source_feature, target_feature : open3d.pipelines.registration.Feature or array
        Features with one column (Open3D's ``(dim, N)`` layout) or one row
        per point.
    mutual_filter : bool
    max_correspondence_distance : float
    estimation_method, ransac_n, checkers, criteria, seed, result_correspondences, **options
        As in `registration_based_on_correspondence`.

    Returns
    -------
    open3d.pipelines.registration.RegistrationResult
    """
    _open3d()
    P_all = _points_of(source, "source")
    Q_all = _points_of(target, "target")
    if not isinstance(mutual_filter, (bool, np.bool_, numbers.Integral)):
        raise ValueError(f"mutual_filter must be a bool, got {mutual_filter!r}.")
    Fs = _feature_matrix(source_feature, P_all.shape[0], "source_feature")
    Ft = _feature_matrix(target_feature, Q_all.shape[0], "target_feature")
    if Fs.shape[1] != Ft.shape[1]:
        raise ValueError(
            f"source and target features must have the same dimension, "
            f"got {Fs.shape[1]} and {Ft.shape[1]}."
        )
    if P_all.shape[0] < 3 or Q_all.shape[0] < 1:
        raise ValueError("feature matching needs at least 3 source and 1 target point.")
    corres = match_features(Fs, Ft, bool(mutual_filter))
    return registration_based_on_correspondence(
        source,
        target,
        corres,
        max_correspondence_distance,
        estimation_method,
        ransac_n,
        checkers,
        criteria,
        seed=seed,
        result_correspondences=result_correspondences,
        **options,
    )
