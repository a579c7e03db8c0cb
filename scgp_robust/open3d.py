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
from .engine_points import PLANE, consensus_search
from .models._linalg import canonical_signs
from .pairwise import single_threaded_blas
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

#: Points of the seeded subsample that gives the density prior (and, of
#: those, `PLANE_SPECTRAL_POINTS` go to the engine); every point is then
#: classified, and the plane refit, at full resolution.
PLANE_PRIOR_POINTS = 20_000
#: Default plane-hypothesis budget (``num_iterations`` larger than this is
#: capped: every SCGP hypothesis votes for every point, so few suffice).
PLANE_HYPOTHESES = 100
#: Points the plane engine (and its spectral step) works on.
PLANE_SPECTRAL_POINTS = 1000
#: Bound on full-resolution EM (reweighted least-squares) steps per band. A
#: true plane converges in 3-7 (10k synthetic clouds); on a wrong candidate or
#: between overlapping structures EM crawls (σ and π shrinking together), and
#: more steps cost time without changing which candidate wins.
PLANE_REFIT_ITER = 12
#: The EM refit runs on a seeded subset of at most this many band points: the
#: normal's statistical error from 20 000 points is far below what the
#: refit corrects (the background's tilt), and a table top of a stereo scan
#: holds several times more.
PLANE_REFIT_POINTS = 20_000
#: Points within this many thresholds of the plane enter the EM refit.
_REFIT_REACH = 3.0
#: The EM refit has converged when the plane moves by less than this many
#: thresholds over its band (the error left is of that order, a hundredth of
#: the statistical error of a normal from thousands of points).
_REFIT_TOL = 1e-3
#: Smallest inlier noise the EM refit estimates, in thresholds (exact data).
_SIGMA_FLOOR = 1e-3
#: A weighted point set spans a plane when its second principal variance
#: exceeds this fraction of the first.
_PLANE_SPAN_TOL = 1e-20
#: Points farther than this from the cloud's median on some axis take no part in
#: sampling or fitting: the plane model squares coordinates (and the norm of a
#: cross product squares them again), so 1e75 keeps every product finite.
_FAR_COORDINATE = 1e75
#: The consensus search looks at points within this many thresholds.
_CONSENSUS_BAND = 3.0
#: A plane must hold this many sqrt(count) more points within the threshold
#: than the EM refit's to replace it (the search's gain on symmetric noise
#: stays below 0.8; on the Motorcycle floor it is 8.2 at 1 cm, 2.6 at 2 cm).
_CONSENSUS_GAIN = 3.0
#: The EM refit is kept while it holds at least this share of the consensus
#: plane's points (see `_segment_plane_array`).
_EM_KEEP_SHARE = 0.95
#: Bound on the steps of the consensus (compass) search.
_CONSENSUS_MAX_STEPS = 200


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
    P = points[mask]
    # The choice of axis is invariant to a positive scale of the scatter:
    # scaling to unit magnitude first keeps far clouds from overflowing.
    scale = float(np.max(np.abs(P)))
    if not np.isfinite(scale) or scale == 0.0:
        return plane
    Q = P / scale
    Q -= Q.mean(axis=0)
    S = Q.T @ Q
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


#: Cell size of the density prior, in distance thresholds.
DENSITY_CELL = 3.0
#: Voxel indices below this are exact float64 integers and safe to cast to int64.
_EXACT_CELLS = 2.0**52


def voxel_density(points: np.ndarray, cell: float) -> np.ndarray:
    """Number of points in each point's voxel of side ``cell`` (a sampling prior).

    Points on a surface are denser than scattered outliers: a voxel that a
    plane crosses holds the plane's points on top of the background. Drawing
    plane hypotheses from dense voxels first (progressive sampling, as
    PROSAC orders by quality) makes clean samples common even at 90 %
    outliers, for the price of one sort of the voxel keys.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        Finite coordinates (any magnitude).
    cell : float
        Voxel side, > 0.

    Returns
    -------
    ndarray of shape (N,), float64
        Points sharing each point's voxel (itself included).

    Notes
    -----
    Voxel indices are counted from the cloud's minimum corner. Points whose
    index does not fit exactly in a float64 integer (beyond 2**52 cells,
    e.g. one stray point at 1e300) or overflows to infinity are "far": they
    are grouped among themselves by their (rounded) float index, never cast
    to int64, so no key wraps around and nothing warns.
    """
    n = points.shape[0]
    if n == 0:
        return np.zeros(0)
    # Overflow (a cloud spanning more than ~1e308) only makes an index
    # infinite, which the far branch handles; it is not an error here.
    with np.errstate(over="ignore", invalid="ignore"):
        qf = np.floor((points - points.min(axis=0)) / cell)
    near = np.all(qf < _EXACT_CELLS, axis=1)  # False for inf too
    counts = np.empty(n, dtype=np.float64)
    if np.any(near):
        q = qf[near].astype(np.int64)
        dims = q.max(axis=0) + 1
        # Near indices are < 2**52 per axis, but their product may not fit one key.
        cells = float(np.prod(dims.astype(np.float64)))
        if cells <= max(8.0 * q.shape[0], 2.0**20):
            # A grid this small is counted directly: no sort.
            key = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
            counts[near] = np.bincount(key, minlength=int(cells))[key]
        elif cells < 2.0**62:
            key = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
            _, inverse, c = np.unique(key, return_inverse=True, return_counts=True)
            counts[near] = c[inverse.ravel()]
        else:  # a huge extent in cells: unique rows instead of one integer key
            _, inverse, c = np.unique(q, axis=0, return_inverse=True, return_counts=True)
            counts[near] = c[inverse.ravel()]
    if not np.all(near):
        _, inverse, c = np.unique(qf[~near], axis=0, return_inverse=True, return_counts=True)
        counts[~near] = c[inverse.ravel()]
    return counts


def _distances(params: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Point-plane distances; a far point's may overflow to inf, never a warning."""
    with np.errstate(over="ignore", invalid="ignore"):
        return np.abs(points @ params[:3] + params[3])


def _near_mask(points: np.ndarray, center: np.ndarray) -> np.ndarray | None:
    """Points within `_FAR_COORDINATE` of ``center`` on every axis; None if all are."""
    # The usual case is decided by two flat reductions, without an (N, 3) temporary.
    if float(points.max()) - float(center.min()) <= _FAR_COORDINATE and (
        float(center.max()) - float(points.min()) <= _FAR_COORDINATE
    ):
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        return np.all(np.abs(points - center) <= _FAR_COORDINATE, axis=1)


def _weighted_plane(XT: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """Weighted total-least-squares plane of the columns of ``XT`` (3, n), or None.

    The same estimate as ``Plane3D.fit(XT.T, w)`` for well-spread points,
    with less bookkeeping (it runs once per reweighting step on the whole
    band; the (3, n) layout keeps every product a BLAS call). None when the
    weighted points do not span a plane.
    """
    total = float(w.sum())
    if not total > 0:
        return None
    centroid = (XT @ w) / total
    YT = XT - centroid[:, None]
    scatter = (YT * w) @ YT.T
    evals, evecs = np.linalg.eigh(scatter)
    if not evals[1] > _PLANE_SPAN_TOL * evals[2]:
        return None  # collinear or coincident: no plane
    normal = evecs[:, 0] * canonical_signs(evecs[:, 0])
    return np.r_[normal, -(normal @ centroid)] + 0.0


def _mixture_refit(
    points: np.ndarray,
    near: np.ndarray | None,
    params: np.ndarray,
    threshold: float,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Maximum-likelihood plane near ``params`` under inliers-plus-background, over all points.

    The points within `_REFIT_REACH` thresholds of the plane are modelled as
    MLESAC does (Torr & Zisserman 2000): a fraction ``π`` of inliers with
    Gaussian distances ``N(0, σ²)`` and a background uniform across the
    slab. EM alternates the posterior inlier probability of every point
    with the weighted least-squares plane, ``σ`` and ``π``. The weights fade
    out by the data's own noise and background level instead of cutting at
    the threshold, so the background inside the slab does not tilt the
    plane: on 10k-point clouds with 30-90 % outliers (20 seeds) the normal
    error is 0.031 / 0.050 / 0.117° against 0.049 / 0.075 / 0.30° for least
    squares on the hard inliers (Open3D + refit).
    """
    width = 2.0 * _REFIT_REACH * threshold  # of the slab: the background's density is 1/width
    for _ in range(2):  # a second band, in case the plane moved out of the first
        band = _distances(params, points) < _REFIT_REACH * threshold
        if near is not None:
            band &= near
        idx = np.flatnonzero(band)
        if rng is not None and idx.size > PLANE_REFIT_POINTS:
            idx = np.sort(rng.choice(idx, size=PLANE_REFIT_POINTS, replace=False))
        XT = np.ascontiguousarray(points[idx].T)
        if XT.shape[1] < 3:
            break
        center = XT.mean(axis=1)
        # Steps are measured as the largest move of the plane over the band:
        # offset at its centre plus tilt times its RMS radius.
        radius = float(np.sqrt(np.sum(XT.var(axis=1))))
        start = params
        sigma, inlier_share = threshold / 2.0, 0.5  # the engine's kernel width; no prior share
        r = np.empty(XT.shape[1])
        g = np.empty(XT.shape[1])
        for _ in range(PLANE_REFIT_ITER):
            np.dot(params[:3], XT, out=r)  # in place: large bands pay per allocation
            r += params[3]
            np.multiply(r, 1.0 / sigma, out=g)
            np.square(g, out=g)
            g *= -0.5
            np.exp(g, out=g)
            g *= inlier_share / (np.sqrt(2.0 * np.pi) * sigma)
            g /= g + (1.0 - inlier_share) / width  # posterior inlier probability
            refit = _weighted_plane(XT, g)
            if refit is None:
                break
            dn = float(np.linalg.norm(refit[:3] - params[:3]))
            move = abs((refit[:3] - params[:3]) @ center + refit[3] - params[3]) + radius * dn
            params = refit
            total = float(g.sum())
            np.dot(params[:3], XT, out=r)
            r += params[3]
            np.square(r, out=r)
            # σ and π stay where the model stays defined: a floor on σ for
            # exact data, π strictly inside (0, 1).
            sigma = max(float(np.sqrt((g @ r) / total)), _SIGMA_FLOOR * threshold)
            inlier_share = min(max(total / XT.shape[1], 1e-6), 1.0 - 1e-6)
            if move < _REFIT_TOL * threshold:
                break
        dn = float(np.linalg.norm(params[:3] - start[:3]))
        move = abs((params[:3] - start[:3]) @ center + params[3] - start[3]) + radius * dn
        if move < 0.5 * threshold:
            break  # the band still covers every point that matters to the fit
    return params


def _maximize_consensus(
    band: np.ndarray, params: np.ndarray, threshold: float
) -> tuple[np.ndarray, int]:
    """Compass search for the plane with the most points within ``threshold``.

    The search moves the plane's tilt (two slopes about the inliers'
    centroid) and offset, keeping a step that raises the count and halving
    the steps otherwise. ``band`` holds the points near ``params``: a plane
    this close cannot reach the others.

    Returns
    -------
    plane : ndarray of shape (4,)
        Unit normal, canonical sign.
    count : int
        Points of ``band`` within ``threshold`` of it, as counted by the
        search (float32; the caller recounts exactly).
    """
    normal = params[:3]
    dist = band @ normal + params[3]
    inliers = np.abs(dist) < threshold
    if np.count_nonzero(inliers) < 3:
        return params, int(np.count_nonzero(inliers))
    centroid = band[inliers].mean(axis=0)
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    # In the frame (u, v, normal) at the centroid, the plane with slopes
    # (a, b) and shift s is h = a x + b y + s, and a point's distance to it
    # is |h - a x - b y - s| / sqrt(1 + a² + b²): one small float32 product
    # per step for all trial planes.
    frame = np.column_stack([u, v, normal])
    # Coordinates in thresholds, (3, N) so that each trial plane's distances
    # are one contiguous row, in float32 for speed. A coordinate beyond 1e30
    # thresholds is clipped (still no plane through the band comes near it),
    # so the cast never overflows.
    with np.errstate(over="ignore", invalid="ignore"):
        local = ((band - centroid) @ frame).T / threshold
    local = np.clip(local, -1e30, 1e30).astype(np.float32)
    xy = local[:2, inliers].astype(np.float64)
    radius = max(float(np.sqrt(np.mean(np.sum(xy**2, axis=0)))), 1.0)
    # A slope step moves the plane by half a threshold at the inliers' RMS
    # distance from their centroid; steps are halved down to 1/8 of that.
    steps = np.array([1.0 / radius, 1.0 / radius, 1.0]) * 0.5
    moves = np.vstack([np.diag(steps), -np.diag(steps)])

    def counts(x: np.ndarray) -> np.ndarray:
        # x: (K, 3) rows of (slope along u, slope along v, shift in thresholds)
        coef = np.column_stack([-x[:, 0], -x[:, 1], np.ones(len(x))]).astype(np.float32)
        d = coef @ local
        d -= x[:, 2:].astype(np.float32)
        np.abs(d, out=d)
        limit = np.sqrt(1.0 + x[:, 0] ** 2 + x[:, 1] ** 2)
        return np.count_nonzero(d < limit[:, None].astype(np.float32), axis=1)

    x = np.zeros(3)
    best = int(counts(x[None])[0])
    scale = 1.0
    for _ in range(_CONSENSUS_MAX_STEPS):
        if scale < 1.0 / 8:
            break
        trial = x + scale * moves
        c = counts(trial)
        k = int(np.argmax(c))
        if c[k] > best:
            best, x = int(c[k]), trial[k]
        else:
            scale /= 2
    n = frame @ np.array([-x[0], -x[1], 1.0])
    norm = float(np.linalg.norm(n))
    n /= norm
    plane = np.r_[n, -(n @ centroid) - x[2] * threshold / norm]
    plane *= canonical_signs(plane[:3])
    return plane + 0.0, best


def _segment_plane_array(
    points: np.ndarray,
    distance_threshold: float,
    n_hypotheses: int,
    rng: np.random.Generator,
    options: dict[str, Any],
    max_iters: int = 1000,
    confidence: float = 0.99999999,
) -> tuple[np.ndarray, np.ndarray]:
    """Plane and strict-inlier mask of ``points``; zeros and an empty mask if none.

    Stages (see `segment_plane`'s Notes): density prior on a seeded, median-
    centred subsample of at most `PLANE_PRIOR_POINTS`; the SCGP engine on
    `PLANE_SPECTRAL_POINTS` of them; the EM refit over all points; the
    consensus search; classification of all points.
    """
    from .engine import fit_model
    from .models import get_model

    model = get_model("plane")
    n = points.shape[0]
    t = distance_threshold
    none = np.zeros(4), np.zeros(n, dtype=bool)
    if n > PLANE_PRIOR_POINTS:
        sub = np.sort(rng.choice(n, size=PLANE_PRIOR_POINTS, replace=False))
        prior_points = points[sub]
    else:
        prior_points = points
    # The engine works on coordinates centred on a robust centre (a few stray
    # points cannot move a median); points beyond `_FAR_COORDINATE` of it are
    # left out of sampling and fitting (their squares would overflow) and
    # only classified by distance at the end.
    center = np.median(prior_points, axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        local = prior_points - center
    keep = np.all(np.abs(local) <= _FAR_COORDINATE, axis=1)
    if not np.all(keep):
        local = local[keep]
    if local.shape[0] < 3:
        return none
    opts = {
        "n_hypotheses": n_hypotheses,
        "max_spectral_points": PLANE_SPECTRAL_POINTS,
        "spectral_max_iter": 5,
        # The paper's rank-1 discretization (Section IV-B): the spectral set
        # is only a start for the refits, and on the synthetic and Motorcycle
        # clouds it gives the same planes as the exact one for a quarter less
        # engine time.
        "discretization": "fast",
        # The plane is refit at full resolution below, so when the first
        # pass is unambiguous the guided rounds would only repeat it.
        "stop_on_agreement": True,
    }
    density_prior = options.pop("density_prior", True)
    maximize = options.pop("maximize_consensus", False)
    refit = options.pop("refit", "em")
    opts.update(options)
    scores = _check_sample_scores(opts.pop("sample_scores", None), n)
    if scores is not None:
        scores = (scores if n <= PLANE_PRIOR_POINTS else scores[sub])[keep]
    # The engine sees only its spectral set: its own full-resolution stages
    # (reselection over all points, the indicator of every point) are done
    # once below, or not needed by this contract.
    n_engine = min(local.shape[0], int(opts["max_spectral_points"]))
    pick = (
        np.sort(rng.choice(local.shape[0], size=n_engine, replace=False))
        if n_engine < local.shape[0]
        else np.arange(local.shape[0])
    )
    engine_points = local[pick]
    near = _near_mask(points, center)

    def engine_plane(engine_scores: np.ndarray | None) -> np.ndarray | None:
        """SCGP's plane, in the median-centred coordinates (a seed of the consensus loop)."""
        try:
            result = fit_model(
                model, engine_points, residual_threshold=t, random_state=rng,
                sample_scores=engine_scores, **opts,
            )
        except NoModelFoundError:
            return None
        return np.asarray(result.params, dtype=np.float64).copy()

    if scores is not None:
        seeds = [engine_plane(scores[pick])]
    else:
        # Uniform samples first: on real scans point density follows the
        # sensor (near surfaces are dense), and drawing from dense voxels
        # first can bury the dominant plane under hypotheses of a small near
        # object. Against a diffuse background, though, the density prior
        # is what makes clean samples common. So when the plane found holds
        # fewer points than uniform sampling can rely on -- a fraction f
        # with f³ times the first round's hypotheses (half the budget) below
        # one clean sample -- the density-ordered pass seeds the loop too.
        seeds = [engine_plane(None)]
        first = seeds[0]
        cutoff = (2.0 / max(1, n_hypotheses)) ** (1.0 / 3.0)
        if density_prior and (
            first is None
            or np.count_nonzero(_distances(first, engine_points) < t) < cutoff * n_engine
        ):
            density = voxel_density(local, DENSITY_CELL * t)
            seeds.append(engine_plane(density[pick]))
    seeds = [s for s in seeds if s is not None]
    # SCGP's planes seed the consensus loop over the whole cloud (in the same
    # centred coordinates; far points take no part): its budget is the
    # caller's num_iterations and RANSAC's confidence bound.
    with np.errstate(over="ignore", invalid="ignore"):
        cloud = points - center if near is None else points[near] - center
    found = consensus_search(
        PLANE, cloud, t, max_iters=max_iters, confidence=confidence, rng=rng, seeds=seeds,
    )
    del cloud
    if found.params is None:
        return none
    params = found.params.copy()
    params[3] -= params[:3] @ center  # back to the caller's coordinates
    count = found.count
    # The loop's local optimization ends near the count's maximum; a compass
    # search over tilt and offset climbs to it (on a seeded subset of the
    # band when it is large), so that every seed ends at the same plane.
    band = np.flatnonzero(_distances(params, points) < _CONSENSUS_BAND * t)
    if near is not None:
        band = band[near[band]]
    if band.size > PLANE_REFIT_POINTS:
        band = np.sort(rng.choice(band, size=PLANE_REFIT_POINTS, replace=False))
    if band.size >= 3:
        climbed, _ = _maximize_consensus(points[band], params, t)
        n_climbed = int(np.count_nonzero(_distances(climbed, points) < t))
        if n_climbed > count:
            params, count = climbed, n_climbed
    # The count's maximizer is not itself a good plane when the threshold is
    # wide for the noise: it tilts inside the band to take in points at
    # its edges (the mug's table at 2 cm: RMS 14 mm to it, 2 mm to the
    # table). Its inliers are the consensus; their least-squares plane, as
    # Open3D returns it, is the model.
    inl = np.flatnonzero(_distances(params, points) < t)
    if near is not None:
        inl = inl[near[inl]]
    if inl.size > PLANE_REFIT_POINTS:
        inl = rng.choice(inl, size=PLANE_REFIT_POINTS, replace=False)
    if refit != "none" and inl.size >= 3:
        lsq = _weighted_plane(np.ascontiguousarray(points[inl].T), np.ones(inl.size))
        if lsq is not None:
            params, count = lsq, int(np.count_nonzero(_distances(lsq, points) < t))
    if refit == "em":
        # The EM refit is the efficient estimate when the inliers' noise is
        # symmetric, and then it holds as many points as the least-squares
        # plane (within Poisson noise). On quantized or layered scans it
        # slides towards the densest layer and loses the consensus: then the
        # least-squares plane of the consensus stands.
        # "Loses" means more than a Poisson margin and more than
        # `_EM_KEEP_SHARE` of the points: on real scans with asymmetric
        # noise EM holds a few percent fewer points of the same surface (the
        # Motorcycle floor at 1 cm: 2 %), a different layer or slice loses
        # tens of percent (office1's wall at 5 cm: 32 %), and a gate at the
        # Poisson margin alone flipped between the two from seed to seed.
        em = _mixture_refit(points, near, params, t, rng)
        n_em = int(np.count_nonzero(_distances(em, points) < t))
        if n_em + _CONSENSUS_GAIN * np.sqrt(count) >= count or n_em >= _EM_KEEP_SHARE * count:
            params = em
    mask = _distances(params, points) < t
    if np.count_nonzero(mask) < 3:
        # Fewer points than a plane needs lie within the threshold (e.g. a
        # threshold far below the coordinates' rounding): no plane, as when
        # none is found.
        return none
    if not maximize:
        return params, mask
    # Open3D's objective, on request. The EM refit is the efficient estimate
    # when the inliers' noise is symmetric; then no nearby plane holds
    # significantly more points within the threshold (on the synthetic
    # clouds of benchmarks/planes.py the search below gains at most
    # 0.8 sqrt(count)). When one does, as on the floor of the Motorcycle
    # cloud at a 1 cm threshold (stereo depth is quantized, and the noise is
    # not symmetric), take its inliers and, as Open3D does, their
    # least-squares plane: the plane of greatest count itself sits off the
    # centre of its inliers (RMS distance 5.7 mm there, against 4.6 mm for
    # their least-squares plane). "Significantly" is `_CONSENSUS_GAIN`
    # standard deviations of a Poisson count.
    in_band = _distances(params, points) < _CONSENSUS_BAND * t
    if near is not None:
        in_band &= near
    count = int(np.count_nonzero(mask))
    margin = count + _CONSENSUS_GAIN * np.sqrt(count)
    plane, best = _maximize_consensus(points[in_band], params, t)
    if best > margin:
        new_mask = _distances(plane, points) < t
        if np.count_nonzero(new_mask) > margin:
            fit_mask = new_mask if near is None else new_mask & near
            XT = np.ascontiguousarray(points[fit_mask].T)
            refit = _weighted_plane(XT, np.ones(XT.shape[1]))
            params, mask = (plane if refit is None else refit), new_mask
    return params, mask


def _check_sample_scores(scores: Any, n: int) -> np.ndarray | None:
    """``sample_scores`` as a float64 vector of one finite value per point."""
    if scores is None:
        return None
    scores = np.asarray(scores, dtype=np.float64).ravel()
    if scores.shape[0] != n:
        raise ValueError(f"sample_scores must have one value per point ({n}), "
                         f"got {scores.shape[0]}.")
    if not np.isfinite(scores).all():
        raise ValueError("sample_scores must be finite.")
    return scores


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
    1. SCGP (`fit_model`, 100 hypotheses, fewer when its two candidates
       agree after the first pass) runs on 1000 points of a seeded,
       median-centred subsample of at most 20 000, with uniform samples.
       If the plane it finds holds so few points that uniform samples are
       rarely clean (a fraction f with 50 f³ < 1), a second pass draws its
       first hypotheses from dense voxels (the density prior).
    2. SCGP's planes seed the consensus loop
       (`scgp_robust.engine_points.consensus_search`): local optimization
       of every seed, then rounds of uniform minimal samples scored on a
       seeded 20 000-point subset until RANSAC's bound at ``probability``
       is met or ``num_iterations`` samples were drawn, LO-RANSAC on every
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
    # Every product here is thin ((k, 3) by (3, n)): a threaded BLAS spends
    # more time waking its threads than computing, badly so on a busy machine.
    with single_threaded_blas():
        params, mask = _segment_plane_array(
            points, distance_threshold, n_hyp, rng, options, num_iterations, float(probability)
        )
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
    num_iterations: int = 1000,
    probability: float = 0.99999999,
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
