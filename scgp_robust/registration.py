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

from dataclasses import dataclass

import numpy as np

from ._validation import (
    NoModelFoundError,
    as_point_pairs,
    check_int,
    check_threshold,
    make_rng,
)
from .models.rigid import Rigid3D, params_to_matrix
from .pairwise import (
    DEFAULT_MEMORY_BUDGET,
    pairwise_scgp,
    rigid_length_affinity,
    single_threaded_blas,
)

__all__ = ["RigidRegistration", "register_correspondences"]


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
        Bytes the pairwise affinity may take (dense float32, then sparse,
        then matrix-free).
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
