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
* Plane: ``num_iterations`` bounds the minimal samples of the consensus
  loop (`scgp_robust.engine_points`) and ``probability`` is RANSAC's
  stopping confidence, as in Open3D (``probability=1``: all
  ``num_iterations`` samples are drawn); SCGP's 100 hypotheses on a 1000-
  point subsample are the loop's seeds, not its budget. ``ransac_n`` must
  be at least 3 like Open3D's, and samples are always minimal 3-point
  samples. ``seed`` makes the result deterministic; with ``seed=None`` the
  result follows Open3D's global seed, ``open3d.utility.random.seed``, as
  Open3D 0.20's does (see `_open3d_rng`). The plane's sign is Open3D's
  (`_open3d_sign`). The returned inliers are exactly the points within
  ``distance_threshold`` of the returned plane; Open3D 0.20 returns the
  inliers of its best 3-point plane together with a least-squares refit of
  them, so some of its inliers lie beyond the threshold of its returned
  plane (``maximize_consensus=True`` does the same, see `segment_plane`).
* Registration: candidates compete by the consensus over the clouds
  (`scgp_robust.registration.register_in_clouds`) and ``criteria``'s
  ``max_iteration`` and ``confidence`` bound the RANSAC triplets drawn
  beside SCGP's motion. ``fitness``, ``inlier_rmse`` and
  ``correspondence_set`` are Open3D's ``evaluate_registration`` of the
  result (nearest target neighbour of every source point within
  ``max_correspondence_distance``), as Open3D 0.20 reports them; pass
  ``result_correspondences="input"`` to count the *input* correspondences
  instead (the convention before 0.3). ``checkers`` are accepted for call
  compatibility (the edge-length and distance checks are built in). When
  no motion is found the result is Open3D's empty ``RegistrationResult()``
  (identity, fitness 0), as Open3D returns.
"""

from __future__ import annotations

import numbers
import sys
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
from .pairwise import single_threaded_blas
from .plane_fit import (
    PLANE_CONFIDENCE,
    PLANE_HYPOTHESES,
    PLANE_ITERATIONS,
    _check_sample_scores,
    _segment_plane_array,
    fit_plane,
    voxel_density,
)
from .registration import register_correspondences, register_in_clouds

__all__ = [
    "segment_plane",
    "segment_planes",
    "registration_based_on_correspondence",
    "registration_based_on_feature_matching",
    "match_features",
    "voxel_density",
]

_EXTRA_HINT = "install it with `pip install scgp_robust[open3d]`"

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


def _is_tensor_cloud(obj: Any) -> bool:
    """True for an ``open3d.t.geometry.PointCloud`` (positions in ``obj.point``)."""
    return (
        type(obj).__name__ == "PointCloud"
        and hasattr(obj, "point")
        and type(obj).__module__.endswith(".t.geometry")
    )


def _points_of(obj: Any, name: str) -> np.ndarray:
    """(N, 3) float64 copy of a PointCloud's (legacy or tensor) points or of an array."""
    if _is_point_cloud(obj):
        return as_points(np.asarray(obj.points), name, dim=3, min_points=0)
    if _is_tensor_cloud(obj):
        # A cloud without points has no "positions" key; Open3D then has no
        # plane either, and the "fewer than 3 points" error below applies.
        if "positions" not in obj.point:
            return np.zeros((0, 3))
        return as_points(obj.point.positions.cpu().numpy(), name, dim=3, min_points=0)
    return as_points(obj, name, dim=3, min_points=0)


def _tensor_result(pcd: Any, plane: np.ndarray, inliers: np.ndarray) -> tuple[Any, Any]:
    """A plane and inlier indices as the tensor API returns them.

    ``t.geometry.PointCloud.segment_plane`` returns a Float64 tensor of
    shape (4,) and an Int64 tensor of indices, on the cloud's device.
    """
    o3d = _open3d()
    device = pcd.device
    model = o3d.core.Tensor(np.ascontiguousarray(plane, dtype=np.float64)).to(device)
    idx = o3d.core.Tensor(np.ascontiguousarray(inliers, dtype=np.int64)).to(device)
    return model, idx


def _open3d_rng(seed: Any) -> np.random.Generator:
    """The random generator for ``seed``, following Open3D's global seed when None.

    Open3D 0.20 draws its RANSAC samples from one global engine, seeded by
    ``open3d.utility.random.seed`` (its ``SegmentPlaneDeterministic`` test
    seeds it and expects the same plane twice) and otherwise from
    ``std::random_device``. Python sees no getter for that engine, so with
    ``seed=None`` the generator is seeded from two points drawn by
    ``TriangleMesh.sample_points_uniformly``, which draws from the same
    engine: after ``o3d.utility.random.seed(s)`` the result depends only on
    ``s`` and on the Open3D random calls made since, exactly as Open3D's
    own, and each call advances the engine as Open3D's calls do. Open3D is
    consulted only if the caller has already imported it (an array user
    who never did cannot have seeded it); otherwise ``None`` gives fresh
    entropy. An int or Generator ``seed`` is used as given.
    """
    if seed is not None:
        return make_rng(seed)
    o3d = sys.modules.get("open3d")
    if o3d is None:
        return make_rng(None)
    try:
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(np.eye(3)),
            o3d.utility.Vector3iVector(np.array([[0, 1, 2]], dtype=np.int32)),
        )
        draw = np.ascontiguousarray(np.asarray(mesh.sample_points_uniformly(2).points))
    except Exception:  # a partial or very old Open3D: fresh entropy as before
        return make_rng(None)
    # Every bit of the six drawn doubles enters the seed.
    return np.random.default_rng(np.random.SeedSequence(draw.view(np.uint64).ravel().tolist()))


def _open3d_sign(points: np.ndarray, mask: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """``plane`` with the sign Open3D 0.20's ``SegmentPlane`` gives it.

    Open3D returns ``GetPlaneFromPoints(final_inliers)``
    (``cpp/open3d/geometry/PointCloudSegmentation.cpp``): from the
    inliers' centred scatter it takes the three 2x2 principal minors
    ``det_x = yy zz - yz²``, ``det_y = xx zz - xz²``, ``det_z = xx yy - xy²``
    and returns the row of the adjugate of the axis whose minor is largest
    (x if ``det_x`` beats both others, else y if ``det_y > det_z``, else z).
    That row's own entry is the minor itself, which is >= 0, so the normal's
    component along that axis is positive. For planar inliers the minors
    are proportional to the squared normal components, so this is usually,
    not always, the largest-magnitude component: the minors decide here too.
    """
    if not np.any(plane[:3]) or np.count_nonzero(mask) < 3:
        return plane
    # The inliers as contiguous (3, k) rows: numpy's reductions along the
    # long axis of (k, 3) rows are several times slower (0.45 ms of a 10k
    # cloud's call went here).
    QT = np.ascontiguousarray(points.compress(mask, axis=0).T)
    # The choice of axis is invariant to a positive scale of the scatter:
    # scaling to unit magnitude first keeps far clouds from overflowing.
    scale = max(float(QT.max()), -float(QT.min()))
    if not np.isfinite(scale) or scale == 0.0:
        return plane
    QT *= 1.0 / scale
    QT -= QT.mean(axis=1)[:, None]
    S = QT @ QT.T
    det = np.array([
        S[1, 1] * S[2, 2] - S[1, 2] ** 2,
        S[0, 0] * S[2, 2] - S[0, 2] ** 2,
        S[0, 0] * S[1, 1] - S[0, 1] ** 2,
    ])
    if det[0] > det[1] and det[0] > det[2]:
        axis = 0
    elif det[1] > det[2]:
        axis = 1
    else:
        axis = 2
    if plane[axis] < 0:
        return -plane + 0.0
    return plane


def _as_cloud(o3d: Any, obj: Any, points: np.ndarray) -> Any:
    if _is_point_cloud(obj):
        return obj
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))


# --------------------------------------------------------------------------
# Planes
# --------------------------------------------------------------------------


def _check_ransac_n(ransac_n: Any) -> int:
    return check_int(ransac_n, "ransac_n", minimum=3)


def segment_plane(
    pcd: Any,
    distance_threshold: float,
    ransac_n: int = 3,
    num_iterations: int = PLANE_ITERATIONS,
    probability: float = PLANE_CONFIDENCE,
    *,
    seed: int | np.random.Generator | None = None,
    **options: Any,
) -> tuple[np.ndarray, list[int]]:
    """Segment the dominant plane, with the contract of ``PointCloud.segment_plane``.

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud, open3d.t.geometry.PointCloud or array-like of shape (N, 3)
        The cloud (not modified).
    distance_threshold : float
        A point is an inlier when its distance to the plane is below this.
    ransac_n : int, default 3
        Accepted for compatibility (must be ≥ 3, as in Open3D); hypotheses
        are minimal 3-point samples.
    num_iterations : int, default 1000
        Upper bound on the minimal samples of the consensus loop, honoured
        as given (20 000 draws 20 000 unless ``probability`` stops earlier).
    probability : float, default 0.99999999
        RANSAC's stopping confidence on the best inlier share, as Open3D's
        (1: no early stop).
    seed : int or numpy Generator, optional
        Makes the result deterministic (bit-identical for the same seed).
        None: follow Open3D's global seed (``open3d.utility.random.seed``)
        if Open3D has been imported, as Open3D's own ``segment_plane``
        does; fresh entropy otherwise.
    **options
        ``density_prior`` (default True): draw the first hypotheses from
        points in dense voxels (`voxel_density`, cell = 3 thresholds);
        ``maximize_consensus`` (default False): Open3D's return
        convention, stage 5 below;
        ``refit`` (default ``"em"``): the final plane, stage 4 below;
        ``"ls"`` keeps the least-squares plane of the consensus,
        ``"none"`` the climbed maximizer of the count itself;
        ``sample_scores``: one quality per point, replacing the density
        prior; everything else is passed to `scgp_robust.engine.fit_model`
        (e.g. ``kernel``, ``n_hypotheses``, ``max_spectral_points``,
        ``memory_budget``: bytes of its affinity blocks, default 256 MiB).

    Returns
    -------
    plane_model : ndarray of shape (4,)
        ``[a, b, c, d]`` with unit normal: ``a x + b y + c z + d = 0``,
        signed as Open3D signs it: the component along the axis of the
        largest 2x2 principal minor of the inliers' scatter is positive
        (usually the largest-magnitude component; `_open3d_sign`).
        All zeros when no plane exists. For a tensor cloud, an
        ``open3d.core.Tensor`` (Float64, shape (4,)) on its device, as the
        tensor API returns it.
    inliers : list of int
        Indices of the points closer than ``distance_threshold`` to
        ``plane_model``, increasing (with ``maximize_consensus=True``, to
        the plane of greatest consensus, whose least-squares refit is
        ``plane_model``: Open3D's convention). For a tensor cloud, an Int64
        ``open3d.core.Tensor`` on its device.

    Raises
    ------
    ValueError
        On a bad cloud (NaN, wrong shape, fewer than 3 points) or bad
        parameters.

    Notes
    -----
    1. SCGP (`fit_model`, at most 100 hypotheses, fewer once RANSAC's
       bound on the inliers above chance is met or once its plane holds the
       share the consensus loop's ``num_iterations`` samples are sure, at
       ``probability``, to sample) runs on 1000 points of a seeded,
       median-centred subsample of at most 20 000, with uniform samples.
       If the plane it finds holds so few points that uniform samples are
       rarely clean (a fraction f with 50 f³ < 1), a second pass draws its
       first hypotheses from dense voxels (the density prior).
    2. SCGP's planes seed the consensus loop
       (`scgp_robust.engine_points.consensus_search`): local optimization
       of every seed (without LO-RANSAC's inner minimal-subset fits), then
       rounds of uniform minimal samples scored on a seeded 20 000-point
       subset until RANSAC's bound at ``probability`` is met or
       ``num_iterations`` samples were drawn, LO-RANSAC on every
       new best sample, and the best distinct candidates rescored on all
       points. Candidates compete by the number of points within the
       threshold (Open3D's objective), ties by MSAC's truncated quadratic:
       the densest set (a depth slice, a slab through people) is a seed,
       the answer is the greatest consensus around it.
    3. A compass search over tilt and offset climbs to the count's local
       maximum, so that every seed ends at the same consensus; the plane
       is the least-squares fit of its inliers (as Open3D returns it: the
       maximizer itself tilts inside a wide band to take in its edges).
    4. At full resolution, the plane is refit by EM under MLESAC's model
       (Gaussian inliers plus a uniform background, within 3 thresholds),
       kept unless it holds both ``3 sqrt(count)`` and 5 % fewer points
       than the least-squares plane: with symmetric noise it is the more
       accurate estimate and holds as many points; on quantized or
       layered scans it slides to the densest layer and the consensus
       plane stands.
    5. Only with ``maximize_consensus=True``: a compass search around the
       result looks for a plane with significantly more points strictly
       within the threshold; if it finds one, its inliers are returned
       with their least-squares plane, as Open3D returns them (some then
       lie beyond the threshold of that plane).
    6. Every point is classified by distance to the final plane.

    Memory is bounded for any cloud size (temporaries of a few arrays of
    the points within 3 thresholds of the plane). Points farther than 1e75
    from the median on some axis take no part in sampling or fitting; they
    are classified like every other point.
    """
    points = _points_of(pcd, "pcd")
    if points.shape[0] < 3:
        raise ValueError(f"segment_plane needs at least 3 points, got {points.shape[0]}.")
    distance_threshold = check_threshold(distance_threshold, "distance_threshold")
    _check_ransac_n(ransac_n)
    num_iterations = check_int(num_iterations, "num_iterations", minimum=1)
    check_fraction(probability, "probability")
    rng = _open3d_rng(seed)
    n_hyp = options.pop("n_hypotheses", PLANE_HYPOTHESES)
    # The pipeline SCGPEstimator(model="plane") runs too (same plane and
    # inliers for the same points, threshold and seed; the sign is Open3D's).
    found = fit_plane(
        points, distance_threshold, rng=rng, n_hypotheses=n_hyp, max_iters=num_iterations,
        confidence=float(probability), **options,
    )
    params, mask = found.params, found.mask
    params = _open3d_sign(points, mask, params)
    if _is_tensor_cloud(pcd):
        return _tensor_result(pcd, params, np.flatnonzero(mask))
    return params, np.flatnonzero(mask).tolist()


def segment_planes(
    pcd: Any,
    distance_threshold: float,
    max_planes: int = 5,
    min_inliers: int | None = None,
    ransac_n: int = 3,
    num_iterations: int = PLANE_ITERATIONS,
    probability: float = PLANE_CONFIDENCE,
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
        As in `segment_plane` (None follows Open3D's global seed).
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
    rng = _open3d_rng(seed)
    check_fraction(probability, "probability")
    n_hyp = options.pop("n_hypotheses", PLANE_HYPOTHESES)
    scores = _check_sample_scores(options.pop("sample_scores", None), n)
    remaining = np.arange(n)
    planes: list[tuple[np.ndarray, list[int]]] = []
    while len(planes) < max_planes and remaining.size >= max(3, min_inliers):
        opts = dict(options)
        if scores is not None:  # each plane's call sees the scores of the points left
            opts["sample_scores"] = scores[remaining]
        with single_threaded_blas():
            params, mask = _segment_plane_array(
                points[remaining], distance_threshold, n_hyp, rng, opts, num_iterations,
                float(probability),
            )
        if np.count_nonzero(mask) < min_inliers:
            break
        params = _open3d_sign(points[remaining], mask, params)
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
    result_correspondences: str = "nearest",
    **options: Any,
) -> Any:
    """Global registration from putative correspondences, with pairwise SCGP.

    Same call as ``registration_ransac_based_on_correspondence``. The
    affinity between correspondences ``i`` and ``j`` is a kernel of
    ``| ‖pᵢ − pⱼ‖ − ‖qᵢ − qⱼ‖ |`` with the chance level removed; its
    dominant eigenvector is discretized into the consistent set, a
    weighted Kabsch fit is made on it, and inliers are reselected by
    residual and refit (see `scgp_robust.registration`). That motion seeds
    the consensus over the clouds: with RANSAC triplets of the
    correspondences (edge-length and distance checked as Open3D checks
    them, until its confidence bound or ``criteria.max_iteration``), the
    candidates compete by the share of source points whose nearest target
    point lies within the threshold, and the best are locally optimized by
    ICP (`scgp_robust.registration.register_in_clouds`). With few correct
    matches a cluster of consistent wrong ones can hold more
    correspondences than the true motion, but it does not lay the source
    on the target.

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
    checkers : list, optional
        Accepted for call compatibility (the edge-length and distance
        checks are built in).
    criteria : RANSACConvergenceCriteria, optional
        Its ``max_iteration`` bounds the RANSAC triplets and its
        ``confidence`` is their stopping confidence (default: Open3D's
        100000 and 0.999).
    seed : int or numpy Generator, optional
        Seeds the spectral subsample (bit-identical results per seed).
        None follows Open3D's global seed (``open3d.utility.random.seed``),
        as Open3D's RANSAC registration does.
    result_correspondences : {"nearest", "input"}, default "nearest"
        ``"nearest"``: Open3D's evaluation (``evaluate_registration``: the
        nearest target neighbour of every transformed source point within
        the threshold), as Open3D 0.20 reports its result. ``"input"``:
        fitness, RMSE and ``correspondence_set`` over the input
        correspondences within the threshold.
    **options
        ``cloud_consensus`` (default True): candidates compete by the
        consensus over the clouds (`scgp_robust.registration.register_in_clouds`:
        SCGP's motion, RANSAC triplets within ``criteria``'s budget and
        confidence, ICP local optimization); False: SCGP's motion alone,
        as before. The rest is passed to
        `scgp_robust.registration.register_correspondences` (``kernel``,
        ``initial_size``, ``memory_budget``, ...).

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
    max_iters, confidence = _criteria(criteria)
    cloud_consensus = options.pop("cloud_consensus", True)
    try:
        if cloud_consensus:
            found = register_in_clouds(
                P_all[c[:, 0]],
                Q_all[c[:, 1]],
                P_all,
                Q_all,
                max_correspondence_distance=threshold,
                max_iters=max_iters,
                confidence=confidence,
                random_state=_open3d_rng(seed),
                **options,
            )
        else:
            found = register_correspondences(
                P_all[c[:, 0]],
                Q_all[c[:, 1]],
                max_correspondence_distance=threshold,
                random_state=_open3d_rng(seed),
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
    mask = found.inlier_mask
    n_in = int(np.count_nonzero(mask))
    residual = np.linalg.norm(
        P_all[c[:, 0]] @ found.transformation[:3, :3].T + found.transformation[:3, 3]
        - Q_all[c[:, 1]],
        axis=1,
    )
    result.fitness = n_in / c.shape[0]
    result.inlier_rmse = float(np.sqrt(np.mean(residual[mask] ** 2))) if n_in else 0.0
    result.correspondence_set = o3d.utility.Vector2iVector(c[mask].astype(np.int32))
    return result


def _criteria(criteria: Any) -> tuple[int, float]:
    """``(max_iteration, confidence)`` of Open3D's criteria (its defaults when None)."""
    if criteria is None:
        return 100_000, 0.999
    max_iters = check_int(getattr(criteria, "max_iteration", 100_000), "max_iteration", minimum=0)
    confidence = check_fraction(float(getattr(criteria, "confidence", 0.999)), "confidence")
    return max_iters, float(confidence)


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


def _nearest(queries: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Index of the nearest row of ``base`` for every row of ``queries`` (Euclidean, exact).

    A k-d tree, as Open3D's ``KDTreeFlann`` in its feature matching: on
    FPFH (33 dimensions) of the Kinect frames (6000 points each) it takes
    0.1 s where a blocked float32 BLAS product took 0.55 s on the same
    machine, and it agrees with Open3D's matches exactly (the float32
    product differed on 0.1 % of them by rounding).
    """
    from scipy.spatial import cKDTree

    _, idx = cKDTree(np.asarray(base, dtype=np.float64)).query(
        np.asarray(queries, dtype=np.float64)
    )
    return np.asarray(idx, dtype=np.int64)


def match_features(
    source_feature: np.ndarray,
    target_feature: np.ndarray,
    mutual_filter: bool,
    mutual_consistency_ratio: float = 0.1,
) -> np.ndarray:
    """Nearest-neighbour feature matches, as Open3D's feature-matching RANSAC builds them.

    Parameters
    ----------
    source_feature : ndarray of shape (N, dim)
    target_feature : ndarray of shape (M, dim)
    mutual_filter : bool
        Keep only pairs that are each other's nearest neighbour.
    mutual_consistency_ratio : float, default 0.1
        Open3D's fallback rule (``CorrespondencesFromFeatures`` in
        ``cpp/open3d/pipelines/registration/Feature.cpp``, 0.18 to 0.20,
        which ``registration_ransac_based_on_feature_matching`` calls with
        this default): the mutual set is kept when it holds at least
        ``int(ratio * N)`` pairs, otherwise every source → target match is
        returned.

    Returns
    -------
    ndarray of shape (K, 2), int64
        ``(source index, target index)`` pairs.
    """
    n_src = source_feature.shape[0]
    src_to_tgt = _nearest(source_feature, target_feature)
    corres = np.column_stack([np.arange(n_src), src_to_tgt])
    if mutual_filter:
        tgt_to_src = _nearest(target_feature, source_feature)
        keep = tgt_to_src[src_to_tgt] == np.arange(n_src)
        # Open3D computes the bound in float32 and truncates it to an int.
        if np.count_nonzero(keep) >= int(np.float32(mutual_consistency_ratio) * np.float32(n_src)):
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
    result_correspondences: str = "nearest",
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
