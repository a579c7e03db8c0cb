"""The plane pipeline `segment_plane` and ``SCGPEstimator(model="plane")`` run.

SCGP's planes (`scgp_robust.engine.fit_model` on a seeded subsample, a
density-ordered pass when the plane found is small) seed the consensus
loop of `scgp_robust.engine_points`; a compass climb of the count, the
least-squares fit of its inliers and a guarded EM refit follow, and every
point is classified (`fit_plane`). No Open3D type appears here: the
Open3D adapter adds its calling conventions and its sign, the estimator
its scikit-learn attributes, both on the same plane and inliers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import NoModelFoundError
from .engine_points import PLANE, consensus_search, ransac_share
from .models._linalg import canonical_sign
from .pairwise import single_threaded_blas

__all__ = [
    "PLANE_CONFIDENCE",
    "PLANE_HYPOTHESES",
    "PLANE_ITERATIONS",
    "PlaneResult",
    "fit_plane",
    "voxel_density",
]

#: Points of the seeded subsample that gives the density prior (and, of
#: those, `PLANE_SPECTRAL_POINTS` go to the engine); every point is then
#: classified, and the plane refit, at full resolution.
PLANE_PRIOR_POINTS = 20_000
#: Default plane-hypothesis budget (``num_iterations`` larger than this is
#: capped: every SCGP hypothesis votes for every point, so few suffice).
PLANE_HYPOTHESES = 100
#: `segment_plane`'s ``num_iterations`` and ``probability`` defaults (Open3D's):
#: the consensus loop's sample budget and stopping confidence.
PLANE_ITERATIONS = 1000
PLANE_CONFIDENCE = 0.99999999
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
    normal = evecs[:, 0] * canonical_sign(evecs[:, 0])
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
        XT = np.ascontiguousarray(points.take(idx, axis=0).T)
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
    # (A mean along the rows of (k, 3) is several times slower than along
    # contiguous (3, k) ones.)
    centroid = np.ascontiguousarray(band.compress(inliers, axis=0).T).mean(axis=1)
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
    # C order: the steps' (k, 3) x (3, N) products on the transposed
    # (Fortran-order) copy took 1.7x as long.
    local = np.ascontiguousarray(np.clip(local, -1e30, 1e30), dtype=np.float32)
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
    plane *= canonical_sign(plane[:3])
    return plane + 0.0, best


def _segment_plane_array(
    points: np.ndarray,
    distance_threshold: float,
    n_hypotheses: int,
    rng: np.random.Generator,
    options: dict[str, Any],
    max_iters: int = PLANE_ITERATIONS,
    confidence: float = PLANE_CONFIDENCE,
    info: dict[str, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Plane and strict-inlier mask of ``points``; zeros and an empty mask if none.

    ``info``, when given, receives ``ambiguity`` (of SCGP's first pass)
    and ``n_hypotheses`` (SCGP's hypotheses plus the loop's samples).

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
        prior_points = points.take(sub, axis=0)
    else:
        prior_points = points
    # The engine works on coordinates centred on a robust centre (a few stray
    # points cannot move a median); points beyond `_FAR_COORDINATE` of it are
    # left out of sampling and fitting (their squares would overflow) and
    # only classified by distance at the end.
    # Per coordinate on a contiguous copy: the same medians as along axis 0
    # of the (N, 3) rows, a third faster (no strided partition).
    center = np.median(np.ascontiguousarray(prior_points.T), axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        local = prior_points - center
    # Two flat reductions decide the usual case (no far point) without an
    # (N, 3) temporary.
    if max(float(local.max()), -float(local.min())) <= _FAR_COORDINATE:
        keep = np.ones(local.shape[0], dtype=bool)
    else:
        keep = np.all(np.abs(local) <= _FAR_COORDINATE, axis=1)
        local = local[keep]
    if local.shape[0] < 3:
        return none
    opts = {
        "n_hypotheses": n_hypotheses,
        "max_spectral_points": PLANE_SPECTRAL_POINTS,
        # The paper's rank-1 discretization (Section IV-B): the spectral set
        # is only a start for the refits, and on the synthetic and Motorcycle
        # clouds it gives the same planes as the exact one for a quarter less
        # engine time. (The loop stops at RANSAC's bound by itself.)
        "discretization": "fast",
        # SCGP's plane is a seed of the consensus loop, whose own uniform
        # samples (``max_iters`` at most, to ``confidence``) are sure to
        # sample any plane holding this share of the points: once SCGP's
        # best plane holds that much, more SCGP hypotheses cannot find a
        # structure the loop would miss. Below it (a plane of 10 % at 90 %
        # outliers, a wall's depth slice) SCGP runs its whole budget.
        "stop_share": ransac_share(max_iters, PLANE.min_samples, confidence),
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
        if info is not None:
            info.setdefault("ambiguity", float(result.ambiguity))
            info["n_hypotheses"] = info.get("n_hypotheses", 0) + int(result.n_hypotheses)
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
    # The winner is climbed and refit on its inliers below: the loop's own
    # last refit would fit nearly the same points.
    found = consensus_search(
        PLANE, cloud, t, max_iters=max_iters, confidence=confidence, rng=rng, seeds=seeds,
        refit=False,
    )
    del cloud
    if info is not None:
        info["n_hypotheses"] = info.get("n_hypotheses", 0) + found.n_samples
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
        climbed, _ = _maximize_consensus(points.take(band, axis=0), params, t)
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
        lsq = _weighted_plane(np.ascontiguousarray(points.take(inl, axis=0).T), np.ones(inl.size))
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


@dataclass(frozen=True)
class PlaneResult:
    """What `fit_plane` found.

    Attributes
    ----------
    params : ndarray of shape (4,)
        Unit normal and offset, canonical sign (the first clearly nonzero
        normal component positive); zeros when no plane exists.
    mask : ndarray of shape (N,), bool
        Points strictly within the threshold of ``params`` (all False when
        no plane exists).
    ambiguity : float
        Second over first singular value of SCGP's first pass (1 when it
        found nothing).
    n_hypotheses : int
        SCGP's hypotheses plus the consensus loop's minimal samples.
    """

    params: np.ndarray
    mask: np.ndarray
    ambiguity: float
    n_hypotheses: int


def fit_plane(
    points: np.ndarray,
    threshold: float,
    *,
    rng: np.random.Generator,
    n_hypotheses: int = PLANE_HYPOTHESES,
    max_iters: int = PLANE_ITERATIONS,
    confidence: float = PLANE_CONFIDENCE,
    **options: Any,
) -> PlaneResult:
    """The dominant plane of ``points`` and its inliers, as `segment_plane` finds them.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        Finite float64 coordinates (validated by the caller; not modified).
    threshold : float
        Inlier distance (> 0).
    rng : numpy Generator
        The only source of randomness: the same generator state gives the
        same plane, bit for bit.
    n_hypotheses : int, default `PLANE_HYPOTHESES`
        SCGP's hypotheses for the seeds.
    max_iters : int, default `PLANE_ITERATIONS`
        Minimal samples of the consensus loop at most (``num_iterations``).
    confidence : float, default `PLANE_CONFIDENCE`
        RANSAC's stopping confidence of the loop (``probability``).
    **options
        `segment_plane`'s options (``density_prior``, ``refit``,
        ``maximize_consensus``, ``sample_scores``, `fit_model` keywords).

    Returns
    -------
    PlaneResult
    """
    # Every product here is thin ((k, 3) by (3, n)): a threaded BLAS spends
    # more time waking its threads than computing, badly so on a busy machine.
    info: dict[str, Any] = {}
    with single_threaded_blas():
        params, mask = _segment_plane_array(
            points, threshold, n_hypotheses, rng, dict(options), max_iters, float(confidence),
            info=info,
        )
    return PlaneResult(
        params=params * canonical_sign(params[:3]) + 0.0,
        mask=mask,
        ambiguity=float(info.get("ambiguity", 1.0)),
        n_hypotheses=int(info.get("n_hypotheses", 0)),
    )
