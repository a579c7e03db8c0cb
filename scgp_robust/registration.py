"""Rigid registration from putative correspondences with pairwise SCGP (pure arrays).

The pipeline is the paper's data-association use of SCGP (Section V-C):

1. the signed length-consistency affinity of the correspondences, with the
   chance level removed (`scgp_robust.pairwise.rigid_length_affinity`);
2. its dominant eigenvector, discretized into the most consistent cluster
   (`scgp_robust.pairwise.pairwise_scgp`);
3. a Kabsch fit on the cluster, weighted by the indicator;
4. reselection of every correspondence with residual
   ``‖R p + t − q‖ ≤ max_correspondence_distance`` and an unweighted refit,
   repeated until the inlier set stops changing.

Large inputs are handled progressively: the spectral step first runs on a
seeded subsample of ``initial_size`` correspondences (then 4x, 16x, ...
that many, up to all of them), and a stage's result is kept
when its refit motion has at least ``confident_inliers`` inliers among *all*
correspondences (wrong correspondences agree with a wrong motion only by
rare chance, so that much support does not arise by accident); otherwise
the next, larger stage runs. Easy
problems (many inliers) therefore cost ``O(initial_size²)``, hard ones
(few inliers, where every correspondence counts) ``O(K²)`` in time, and
always a bounded amount of memory.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ._validation import (
    NoModelFoundError,
    as_point_pairs,
    check_int,
    check_threshold,
    make_rng,
)
from .models.rigid import COLLINEAR_RTOL as COLLINEAR
from .models.rigid import Rigid3D, params_to_matrix
from .pairwise import (
    DEFAULT_MEMORY_BUDGET,
    pairwise_scgp,
    rigid_length_affinity,
    single_threaded_blas,
)

__all__ = [
    "RigidRegistration",
    "register_correspondences",
    "CloudRegistration",
    "register_in_clouds",
]


@dataclass
class RigidRegistration:
    """Result of `register_correspondences`.

    Attributes
    ----------
    transformation : ndarray of shape (4, 4)
        Homogeneous rigid transformation mapping source onto target.
    inlier_mask : ndarray of shape (K,), bool
        Correspondences with residual ``≤ max_correspondence_distance``.
    fitness : float
        Fraction of correspondences that are inliers.
    inlier_rmse : float
        Root mean square residual of the inliers (0 when there are none).
    ambiguity : float
        ``|λ₂| / |λ₁|`` of the pairwise affinity in [0, 1]: near one, two
        motions are about equally supported.
    inlier_scores : ndarray of shape (K,)
        The spectral indicator (0 for correspondences outside the spectral
        subsample).
    n_spectral : int
        Number of correspondences the final spectral step used.
    storage : str
        Storage of that step's affinity ("dense", "sparse" or "implicit").
    """

    transformation: np.ndarray
    inlier_mask: np.ndarray
    fitness: float
    inlier_rmse: float
    ambiguity: float
    inlier_scores: np.ndarray
    n_spectral: int
    storage: str


_MODEL = Rigid3D()


def _refit_loop(
    data: np.ndarray, params: np.ndarray, threshold: float, max_refits: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reselect by residual and refit until the inlier set is stable."""
    residuals = _MODEL.residuals(params, data)
    mask = residuals <= threshold
    for _ in range(max_refits):
        if np.count_nonzero(mask) < _MODEL.min_samples:
            break
        new = _MODEL.fit(data[mask])
        if new is None:
            break
        new_res = _MODEL.residuals(new, data)
        new_mask = new_res <= threshold
        # Keep the refit only if it does not lose support (it can, when the
        # inliers hug the threshold), then stop once the set is stable.
        if np.count_nonzero(new_mask) < np.count_nonzero(mask):
            break
        params, residuals, changed = new, new_res, not np.array_equal(new_mask, mask)
        mask = new_mask
        if not changed:
            break
    return params, mask, residuals


def register_correspondences(
    P: np.ndarray,
    Q: np.ndarray,
    *,
    max_correspondence_distance: float,
    kernel_threshold: float | None = None,
    kernel: str = "gaussian",
    dc_offset: bool | str | float = "auto",
    discretization: str = "optimal",
    max_iter: int = 8,
    max_refits: int = 20,
    initial_size: int = 500,
    confident_inliers: int = 20,
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
    random_state: int | np.random.Generator | None = None,
) -> RigidRegistration:
    """Estimate the rigid motion ``Q ≈ R P + t`` from putative correspondences.

    Parameters
    ----------
    P, Q : array-like of shape (K, 3)
        Source and target points of the ``K`` correspondences (row ``i`` of
        ``P`` is claimed to match row ``i`` of ``Q``). Not modified.
    max_correspondence_distance : float
        Inlier threshold on the residual ``‖R p + t − q‖``, in data units.
    kernel_threshold : float, optional
        Scale of the length-consistency kernel; defaults to
        ``max_correspondence_distance`` (length discrepancies of inlier
        pairs are about as large as their residuals).
    kernel : {"gaussian", "quadratic", "binary"}, default "gaussian"
    dc_offset : {"auto", "mean", "shuffle"}, bool or float, default "auto"
        Removal of the chance level of consistency (see
        `scgp_robust.pairwise.rigid_length_affinity`). Without it, SCGP
        fails once wrong correspondences are the vast majority.
    discretization : {"optimal", "fast"}, default "optimal"
    max_iter : int, default 8
        Power iterations (a few already fix the ranking).
    max_refits : int, default 20
        Bound on the reselect-and-refit rounds.
    initial_size : int, default 500
        Size of the first spectral subsample; later stages are four times
        larger, up to all correspondences (a stage within 1.5x of ``K``
        uses all of them).
    confident_inliers : int, default 20
        Inliers (among all correspondences) the subsample's motion must have
        to be accepted without a spectral step on all correspondences.
    memory_budget : int, default 512 MiB
        Bytes the stored pairwise affinity may take: the dense float32
        matrix (``4 K²`` bytes) if it fits, else the sparse upper triangle
        of its kernel (8 bytes per consistent pair, 36 MiB at K = 20 000
        with 95 % wrong matches) if its estimate fits, else nothing
        (matrix-free: about 8 passes over the ``K²/2`` pairs). Block
        temporaries of about 12 MiB per block thread come on top.
    random_state : int, numpy Generator or None
        Seeds the subsample; the result is bit-identical for the same seed.

    Returns
    -------
    RigidRegistration

    Raises
    ------
    ValueError
        On NaN/inf, wrong shapes, mismatched lengths, fewer than 3
        correspondences or non-positive thresholds.
    NoModelFoundError
        When no three consistent, non-collinear correspondences exist.
    """
    P, Q = as_point_pairs(P, Q, dim=3, min_points=3, names=("P", "Q"))
    threshold = check_threshold(max_correspondence_distance, "max_correspondence_distance")
    kthr = threshold if kernel_threshold is None else check_threshold(
        kernel_threshold, "kernel_threshold"
    )
    initial_size = check_int(initial_size, "initial_size", minimum=3)
    confident_inliers = check_int(confident_inliers, "confident_inliers", minimum=3)
    max_refits = check_int(max_refits, "max_refits", minimum=0)
    rng = make_rng(random_state)
    data = np.hstack([P, Q])
    n = data.shape[0]

    # Geometric stages (x4) up to all correspondences.
    sizes = []
    size = initial_size
    while size * 1.5 < n:
        sizes.append(size)
        size *= 4
    sizes.append(n)
    best = None
    for size in sizes:
        if size < n:
            subset = np.sort(rng.choice(n, size=size, replace=False))
        else:
            subset = np.arange(n)
        with single_threaded_blas():
            affinity = rigid_length_affinity(
                P[subset], Q[subset], kthr, kernel=kernel, dc_offset=dc_offset,
                memory_budget=memory_budget,
            )
            spectral = pairwise_scgp(
                affinity, discretization=discretization, max_iter=max_iter
            )
        del affinity
        selected = subset[spectral.mask]
        params = None
        if selected.size >= _MODEL.min_samples:
            weights = np.maximum(spectral.indicator[spectral.mask], 0.0)
            if not weights.sum() > 0:
                weights = None
            params = _MODEL.fit(data[selected], weights)
        if params is None:
            continue
        params, mask, residuals = _refit_loop(data, params, threshold, max_refits)
        n_inliers = int(np.count_nonzero(mask))
        rmse = float(np.sqrt(np.mean(residuals[mask] ** 2))) if n_inliers else 0.0
        scores = np.zeros(n)
        scores[subset] = spectral.indicator
        candidate = (n_inliers, -rmse, params, mask, spectral, scores, size)
        if best is None or candidate[:2] > best[:2]:
            best = candidate
        if size == n or n_inliers >= confident_inliers:
            break
    if best is None or best[0] < _MODEL.min_samples:
        raise NoModelFoundError(
            "no rigid motion found: fewer than 3 mutually consistent, non-collinear "
            "correspondences within max_correspondence_distance."
        )
    n_inliers, neg_rmse, params, mask, spectral, scores, size = best
    return RigidRegistration(
        transformation=params_to_matrix(params),
        inlier_mask=mask,
        fitness=n_inliers / n,
        inlier_rmse=-neg_rmse,
        ambiguity=float(spectral.ambiguity),
        inlier_scores=scores,
        n_spectral=size,
        storage=spectral.storage,
    )


# --------------------------------------------------------------------------
# Candidates competing by consensus over the clouds
# --------------------------------------------------------------------------

#: Source points the cloud consensus is counted on (a seeded subset, so that
#: scoring a candidate costs one bounded k-d tree query).
CLOUD_SCORE_POINTS = 3000
#: Source points the ICP steps use (the first of the scoring subset, which
#: is in random order): each step is one k-d tree query of them.
_ICP_POINTS = 1500
#: Source points of the widened ICP steps (the first of ICP's): they only
#: have to bring the motion into the basin of the last reach, which runs on
#: all `_ICP_POINTS`; a step from 500 pairs is within sqrt(3) of the
#: precision of one from 1500, for a third of the k-d tree query.
_ICP_WIDE_POINTS = 500
#: Triplets drawn per RANSAC batch.
_TRIPLET_BATCH = 8192
#: Open3D's ``CorrespondenceCheckerBasedOnEdgeLength(0.9)``: each edge of a
#: triplet must keep 90 % of its length in the other cloud.
_EDGE_SIMILARITY = 0.9
_EDGE_SIMILARITY_2 = _EDGE_SIMILARITY**2
#: The edges (0, 1), (0, 2), (1, 2) of a triplet, as heads and tails.
_EDGE_HEADS = np.array([1, 2, 2])
_EDGE_TAILS = np.array([0, 0, 1])
#: A hypothesis whose correspondence inliers lie in a candidate's inlier set
#: for more than this share refits to that candidate (or to part of it):
#: it is not refit.
_SAME_INLIERS = 0.9
#: Candidates (distinct motions of greatest correspondence consensus) judged
#: by the consensus over the clouds.
_CLOUD_CANDIDATES = 24
#: ICP (point-to-point) steps of the local optimization over the clouds.
_ICP_STEPS = 5
#: Reach of the ICP steps, in thresholds, in order.
_ICP_SCHEDULE = (3.0, 2.0, 1.5, 1.0)
#: A widened ICP reach ends when a step moves the source by less than this
#: many thresholds (on synthetic matches its steps shrink to 0.005-0.05
#: thresholds there and then only undo what the wrong neighbours did).
_ICP_WIDE_STOP = 0.05
#: The last ICP reach (at the threshold) has converged when a step moves the
#: source by less than this many thresholds: the steps shrink geometrically,
#: so what is left is of that order, far below the threshold the consensus
#: counts at (1e-3 took up to 15 steps for no change in the 60 real-pair
#: registrations of benchmarks/real_clouds.py beyond 0.01 degrees).
_ICP_TOL = 1e-2
#: ICP's result replaces a candidate when its count exceeds the
#: candidate's by this many sqrt(count) (see `register_in_clouds`).
_ICP_GAIN = 3.0
#: ICP is abandoned when, entering its last reach, it has gained less than
#: this share of the margin keeping its result needs (see `register_in_clouds`).
_ICP_ABANDON = 0.5
#: Candidates the ICP local optimization runs on.
_ICP_CANDIDATES = 2


@dataclass
class CloudRegistration:
    """Result of `register_in_clouds`.

    ``fitness``, ``inlier_rmse`` and ``correspondence_set`` are computed on
    first access (one nearest-neighbour query of the whole source cloud):
    a caller that evaluates the motion its own way, as the Open3D adapter
    does with Open3D's ``evaluate_registration``, does not pay for them.

    Attributes
    ----------
    transformation : ndarray of shape (4, 4)
    inlier_mask : ndarray of shape (K,), bool
        Input correspondences within the threshold of the motion.
    n_samples : int
        Minimal samples (triplets) drawn.
    seed_won : bool
        Whether the winner descends from SCGP's motion.
    fitness : float
        Share of source points whose nearest target point lies within
        ``max_correspondence_distance`` after the motion (Open3D's
        ``evaluate_registration``).
    inlier_rmse : float
        RMS distance of those nearest neighbours.
    correspondence_set : ndarray of shape (M, 2), int64
        ``(source index, nearest target index)`` of those points.
    """

    transformation: np.ndarray
    inlier_mask: np.ndarray
    n_samples: int
    seed_won: bool
    _evaluate: Callable[[], tuple[float, float, np.ndarray]] = field(repr=False, compare=False)

    @cached_property
    def _evaluation(self) -> tuple[float, float, np.ndarray]:
        result = self._evaluate()
        self._evaluate = _evaluated  # the clouds and the k-d tree are no longer held
        return result

    def __getstate__(self) -> dict:
        # Pickled evaluated: the closure over the clouds does not pickle.
        self._evaluation  # noqa: B018 - computes and caches the evaluation
        return self.__dict__.copy()

    @property
    def fitness(self) -> float:
        """Share of source points with a target point within the threshold."""
        return self._evaluation[0]

    @property
    def inlier_rmse(self) -> float:
        """RMS distance of those nearest neighbours (0 when there are none)."""
        return self._evaluation[1]

    @property
    def correspondence_set(self) -> np.ndarray:
        """``(source index, nearest target index)`` pairs within the threshold, int64."""
        return self._evaluation[2]


def _evaluated() -> tuple[float, float, np.ndarray]:
    raise AssertionError("a CloudRegistration is evaluated once")  # pragma: no cover


def _cloud_bound(share: float, confidence: float) -> float:
    if confidence >= 1.0 or share <= 0.0:
        return np.inf
    clean = share**3
    if clean >= 1.0:
        return 1.0
    return float(np.log1p(-confidence) / np.log1p(-clean))


def _apply(R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    return X @ R.T + t


def _kabsch_pair(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch for one point set (``B ≈ A Rᵀ + t``), without the batched version's overhead.

    The ICP steps call it on every step; `models.rigid.kabsch` also
    computes the source's spread (an SVD of the whole set) for degeneracy
    tests, which ICP on a whole cloud does not need.
    """
    # On contiguous (3, n) rows: numpy's means and products along the long
    # axis of (n, 3) rows are several times slower.
    AT, BT = np.ascontiguousarray(A.T), np.ascontiguousarray(B.T)
    ca, cb = AT.mean(axis=1), BT.mean(axis=1)
    AT -= ca[:, None]
    BT -= cb[:, None]
    U, _, Vt = np.linalg.svd(AT @ BT.T)
    V = Vt.T
    if np.linalg.det(V @ U.T) < 0:
        V[:, 2] = -V[:, 2]
    R = V @ U.T
    return R, cb - R @ ca


def register_in_clouds(
    P: np.ndarray,
    Q: np.ndarray,
    source: np.ndarray,
    target: np.ndarray,
    *,
    max_correspondence_distance: float,
    max_iters: int = 100_000,
    confidence: float = 0.999,
    random_state: int | np.random.Generator | None = None,
    **spectral_options,
) -> CloudRegistration:
    """Rigid motion of greatest consensus over the clouds, seeded by SCGP.

    SCGP's motion (`register_correspondences`) on the correspondences
    ``(P, Q)`` is one candidate. RANSAC triplets of correspondences,
    pre-checked by edge length as Open3D checks them, add candidates until
    RANSAC's confidence bound on the best correspondence-inlier share is
    met or ``max_iters`` triplets were drawn. The candidates of greatest
    correspondence consensus then compete by the consensus over the
    *clouds*: the share of source points whose nearest target point is
    within the threshold, the measure Open3D reports as ``fitness``. With
    few correct matches a wrong cluster of consistent matches can hold more
    correspondences than the true motion, but it does not lay the source
    on the target. The best candidates are locally optimized by
    point-to-point ICP within the threshold, kept only when the consensus
    grows.

    Parameters
    ----------
    P, Q : ndarray of shape (K, 3)
        Source and target points of the correspondences.
    source, target : ndarray of shape (N, 3), (M, 3)
        The whole clouds.
    max_correspondence_distance : float
    max_iters : int, default 100000
        Upper bound on triplets (Open3D's ``max_iteration``).
    confidence : float, default 0.999
        RANSAC's stopping confidence (Open3D's ``confidence``).
    random_state : int, numpy Generator or None
    **spectral_options
        Passed to `register_correspondences`.

    Returns
    -------
    CloudRegistration

    Raises
    ------
    NoModelFoundError
        When no candidate motion exists.
    """
    from scipy.spatial import cKDTree

    from .models.rigid import kabsch

    P, Q = as_point_pairs(P, Q, dim=3, min_points=3, names=("P", "Q"))
    threshold = check_threshold(max_correspondence_distance, "max_correspondence_distance")
    max_iters = check_int(max_iters, "max_iters", minimum=0)
    rng = make_rng(random_state)
    k = P.shape[0]
    data = np.hstack([P, Q])
    tree = cKDTree(target)
    n_src = source.shape[0]
    score_idx = (
        rng.choice(n_src, size=CLOUD_SCORE_POINTS, replace=False)
        if n_src > CLOUD_SCORE_POINTS
        else rng.permutation(n_src)
    )
    S = source.take(score_idx, axis=0)
    S_icp = S[:_ICP_POINTS]
    S_wide = S[:_ICP_WIDE_POINTS]

    def cloud_score(R: np.ndarray, t: np.ndarray, X: np.ndarray = S) -> tuple[int, float]:
        d, _ = tree.query(_apply(R, t, X), distance_upper_bound=threshold)
        inside = d < threshold
        c = int(np.count_nonzero(inside))
        rmse = float(np.sqrt(np.mean(d[inside] ** 2))) if c else np.inf
        return c, -rmse

    candidates: list[tuple[np.ndarray, np.ndarray, bool]] = []
    try:
        seed = register_correspondences(
            P, Q, max_correspondence_distance=threshold, random_state=rng, **spectral_options
        )
        T0 = seed.transformation
        candidates.append((T0[:3, :3], T0[:3, 3], True))
        seed_count = int(np.count_nonzero(seed.inlier_mask))
        # Correspondence inlier sets of the candidates (for de-duplication).
        cand_masks = [np.asarray(seed.inlier_mask, dtype=bool)]
    except NoModelFoundError:
        seed_count = 0
        cand_masks = []

    # RANSAC over triplets of correspondences, in vectorized batches, in
    # coordinates centred on the matches (float32 keeps the residuals exact
    # to far below the threshold there).
    # Means and sums along the long axis of (K, 3) rows are several times
    # slower in numpy than along contiguous (3, K) ones: the loop keeps both.
    PT64 = np.ascontiguousarray(P.T)
    center = PT64.mean(axis=1)
    PT = np.ascontiguousarray((P - center).T, dtype=np.float32)
    QT = np.ascontiguousarray((Q - center).T, dtype=np.float32)
    drawn = 0
    best_count = seed_count
    pool_R: list[np.ndarray] = []
    pool_t: list[np.ndarray] = []
    pool_c: list[np.ndarray] = []
    while drawn < max_iters:
        bound = _cloud_bound(best_count / k, confidence)
        if drawn >= bound:
            break
        # No more triplets than the bound still asks for.
        b = int(min(_TRIPLET_BATCH, max_iters - drawn, max(64.0, np.ceil(bound - drawn))))
        idx = rng.integers(0, k, size=(b, 3))
        drawn += b
        # The edge checks one edge at a time, each on the triplets that
        # passed the ones before (compared squared): most random triplets
        # fail the first, so the later edges and the gathers of the
        # triplets' points cost a fraction of the batch. A repeated index
        # gives an edge of length 0, which fails ``lp > 0``.
        for head, tail in zip(_EDGE_HEADS, _EDGE_TAILS, strict=True):
            # Both clouds' edges from one gather of the (K, 6) pairs (``take``
            # gathers rows several times faster than indexing).
            e = data.take(idx[:, head], axis=0)
            e -= data.take(idx[:, tail], axis=0)
            lp = np.einsum("ij,ij->i", e[:, :3], e[:, :3])
            lq = np.einsum("ij,ij->i", e[:, 3:], e[:, 3:])
            idx = idx[(lp > _EDGE_SIMILARITY_2 * lq) & (lq > _EDGE_SIMILARITY_2 * lp) & (lp > 0)]
            if idx.shape[0] == 0:
                break
        if idx.shape[0] == 0:
            continue
        ps, qs = P.take(idx, axis=0), Q.take(idx, axis=0)
        R, t, spread = kabsch(ps, qs)
        good = spread[:, 1] > COLLINEAR * np.maximum(spread[:, 0], 1e-300)
        # Open3D's CorrespondenceCheckerBasedOnDistance: the triplet's own
        # matches must lie within the threshold of its motion.
        own = np.einsum("mij,mkj->mki", R, ps) + t[:, None, :] - qs
        good &= np.all(np.sum(own**2, axis=2) < threshold**2, axis=1)
        R, t = R[good], t[good]
        if R.shape[0] == 0:
            continue
        # Squared residuals of every match under every motion, in float32
        # (one batched product): only their count within the threshold matters.
        t_c = t + R @ center - center  # the same motion in the centred frame
        moved = np.matmul(R.astype(np.float32), PT) + t_c.astype(np.float32)[:, :, None]
        moved -= QT
        np.square(moved, out=moved)
        counts = np.count_nonzero(moved.sum(axis=1) < np.float32(threshold**2), axis=1)
        best_count = max(best_count, int(counts.max()))
        pool_R.append(R)
        pool_t.append(t)
        pool_c.append(counts)
        # Only the strongest hypotheses can become candidates: keep the pool small.
        if sum(c.size for c in pool_c) > 8 * _CLOUD_CANDIDATES:
            R_all, t_all = np.concatenate(pool_R), np.concatenate(pool_t)
            c_all = np.concatenate(pool_c)
            keep = np.argsort(-c_all, kind="stable")[: 4 * _CLOUD_CANDIDATES]
            pool_R, pool_t, pool_c = [R_all[keep]], [t_all[keep]], [c_all[keep]]
    # Two motions are the same candidate when they move the source's points
    # by less than a threshold (RMS over its extent) from each other.
    radius = float(np.sqrt(np.mean(np.sum(np.square(PT64 - center[:, None]), axis=0))))

    def same(R1: np.ndarray, t1: np.ndarray, R2: np.ndarray, t2: np.ndarray) -> bool:
        return np.linalg.norm(R1 - R2) * radius + np.linalg.norm(t1 - t2) < threshold

    if pool_c:
        R_all, t_all = np.concatenate(pool_R), np.concatenate(pool_t)
        c_all = np.concatenate(pool_c)
        seen: list[tuple[np.ndarray, np.ndarray]] = []
        for j in np.argsort(-c_all, kind="stable"):
            # A triplet's motion that no correspondence beyond its own three
            # supports (the edge and distance checks guarantee those) is no
            # evidence of a motion: once a candidate exists, such triplets
            # are not refit and scored on the clouds (at 95 % wrong matches
            # they were most of the candidates and of the cloud stage's time).
            if (
                len(candidates) >= _CLOUD_CANDIDATES + 1
                or c_all[j] < 3
                or (c_all[j] == 3 and candidates)
            ):
                break
            if any(same(R_all[j], t_all[j], a, b) for a, b in seen):
                continue
            seen.append((R_all[j], t_all[j]))
            # A hypothesis on a candidate's matches refits to that candidate:
            # the refit below is the costly step, so skip it.
            diff = _apply(R_all[j], t_all[j], P) - Q
            raw = np.einsum("ij,ij->i", diff, diff) < threshold**2
            n_raw = np.count_nonzero(raw)
            if any(np.count_nonzero(raw & cm) > _SAME_INLIERS * n_raw for cm in cand_masks):
                continue
            # Refit on the hypothesis's correspondence inliers (a local
            # optimization on the matches) before judging it on the clouds.
            params = np.r_[R_all[j].ravel(), t_all[j]]
            params, mask_j, _ = _refit_loop(data, params, threshold, 5)
            Rj, tj = params[:9].reshape(3, 3), params[9:]
            if any(same(Rj, tj, c[0], c[1]) for c in candidates):
                continue
            candidates.append((Rj, tj, False))
            cand_masks.append(mask_j)
    if not candidates:
        raise NoModelFoundError(
            "no rigid motion found: no three consistent, non-collinear correspondences."
        )
    scored = sorted(
        ((cloud_score(R, t), i) for i, (R, t, _) in enumerate(candidates)), reverse=True
    )
    best = None
    n_score = S.shape[0]
    for s, i in scored[:_ICP_CANDIDATES]:
        R, t, from_seed = candidates[i]
        # ICP's result is kept only for a significant gain over the
        # candidate's count, which no motion can make when the candidate is
        # within that margin of the whole scoring set; and it cannot become
        # the winner (but by a tie of RMS) when the best candidate already
        # holds every scoring point.
        margin = _ICP_GAIN * np.sqrt(max(s[0], 1))
        if s[0] + margin >= n_score or (best is not None and best[0][0] >= n_score):
            if best is None or s > best[0]:
                best = (s, R, t, from_seed)
            continue
        # ICP as the consensus-maximizing local optimization, through a
        # widening-then-narrowing reach (as the correspondence loop's LO):
        # a candidate slid along a wall is a few thresholds off, beyond
        # the reach of ICP at the threshold itself. The result is kept
        # only if its consensus at the threshold grows.
        R1, t1 = R, t
        abandoned = False
        for width in _ICP_SCHEDULE:
            reach = width * threshold
            last = width == _ICP_SCHEDULE[-1]
            # The wide reaches only have to bring the motion into the basin;
            # the last one, at the threshold, converges.
            for step_index in range(_ICP_STEPS * (3 if last else 1)):
                X = S_icp if last else S_wide
                d, j = tree.query(_apply(R1, t1, X), distance_upper_bound=reach)
                inside = d < reach
                n_inside = int(np.count_nonzero(inside))
                if last and step_index == 0:
                    # At the threshold the neighbours inside are ICP's
                    # consensus (on the first ICP points of the scoring
                    # subset, scaled to all of it). Its last reach only
                    # converges from here, gaining little (at most a third
                    # of a small count, a few percent of a large one, in
                    # the logged synthetic and real-pair runs): if the
                    # widened reaches brought less than half the gain that
                    # keeping the result needs, it is abandoned.
                    gain = n_inside * (n_score / S_icp.shape[0]) - s[0]
                    if gain < _ICP_ABANDON * margin:
                        abandoned = True
                        break
                if n_inside < 3:
                    break
                R2, t2 = _kabsch_pair(
                    X.compress(inside, axis=0), target.take(j.compress(inside), axis=0)
                )
                step = np.linalg.norm(R2 - R1) * radius + np.linalg.norm(t2 - t1)
                R1, t1 = R2, t2
                # The wide reaches stop once a step is small against the
                # threshold (they only have to reach the basin), the last
                # one once it has converged.
                if step < (_ICP_TOL if last else _ICP_WIDE_STOP) * threshold:
                    break
        # ICP replaces the candidate only for a significant gain (a Poisson
        # margin of its count): when the candidate already lays the source
        # on the target, its fit on the matches is the more accurate one
        # (nearest neighbours within a widened reach pair wrong points).
        if not abandoned:
            s1 = cloud_score(R1, t1)
            if s1[0] > s[0] + margin:
                R, t, s = R1, t1, s1
        if best is None or s > best[0]:
            best = (s, R, t, from_seed)
    _, R, t, from_seed = best
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    diff = _apply(R, t, P) - Q
    residual = np.sqrt(np.einsum("ij,ij->i", diff, diff))

    def evaluate() -> tuple[float, float, np.ndarray]:
        d, j = tree.query(_apply(R, t, source), distance_upper_bound=threshold)
        inside = d < threshold
        n_in = int(np.count_nonzero(inside))
        return (
            n_in / max(1, n_src),
            float(np.sqrt(np.mean(d[inside] ** 2))) if n_in else 0.0,
            np.column_stack([np.flatnonzero(inside), j[inside]]).astype(np.int64),
        )

    return CloudRegistration(
        transformation=T,
        inlier_mask=residual < threshold,
        n_samples=drawn,
        seed_won=bool(from_seed),
        _evaluate=evaluate,
    )
