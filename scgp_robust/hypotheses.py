"""Drawing minimal samples and turning them into model hypotheses.

Three ways to draw, all seeded by a private ``numpy.random.Generator``:

* uniform: every point equally likely (RANSAC's classic sampling);
* progressive: when every point has a quality score (e.g. a feature
  match's ratio-test score), hypothesis ``i`` of ``T`` draws from the
  ``n_i`` best points, ``n_i`` growing from a few times the minimal sample
  to all points (the idea of PROSAC, Chum & Matas 2005);
* guided: points drawn with probability proportional to given weights,
  e.g. SCGP's indicator after a first pass (iterative spectral resampling).

For correspondences, `neighbourhood_consistency` gives a quality score
that needs no descriptor: a smooth map keeps neighbours together, so an
inlier shares many of its nearest neighbours in both sets and an outlier
almost none. It makes progressive sampling work where the descriptor
scores alone do not (repetitive texture, very few inliers).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .models.base import GeometricModel

__all__ = [
    "draw_index_samples",
    "progressive_pool_sizes",
    "draw_hypotheses",
    "neighbourhood_consistency",
]

# Rounds of redrawing rows that picked one point twice before falling back
# to exact per-row sampling (only tiny point sets ever get that far).
_MAX_REDRAW_ROUNDS = 8


def _rows_with_repeats(idx: np.ndarray) -> np.ndarray:
    s = np.sort(idx, axis=1)
    return np.any(s[:, 1:] == s[:, :-1], axis=1)


def draw_index_samples(
    n_points: int,
    sample_size: int,
    n_samples: int,
    rng: np.random.Generator,
    *,
    probabilities: np.ndarray | None = None,
    pool_sizes: np.ndarray | None = None,
) -> np.ndarray:
    """Draw ``n_samples`` index sets of ``sample_size`` distinct points.

    Parameters
    ----------
    n_points : int
        Number of points to draw from.
    sample_size : int
        Points per sample (distinct within a sample).
    n_samples : int
        Number of samples.
    rng : numpy.random.Generator
        Source of randomness.
    probabilities : ndarray of shape (n_points,), optional
        Drawing probabilities (guided sampling). Must sum to 1.
    pool_sizes : ndarray of shape (n_samples,), optional
        For progressive sampling: sample ``i`` draws uniformly from the
        indices ``0 .. pool_sizes[i] - 1`` (the caller orders points best
        first).

    Returns
    -------
    ndarray of shape (n_samples, sample_size), int64
    """
    if sample_size > n_points:
        raise ValueError(
            f"cannot draw samples of {sample_size} distinct points from {n_points} points."
        )

    def draw(count: int, rows: np.ndarray | None) -> np.ndarray:
        if probabilities is not None:
            return rng.choice(n_points, size=(count, sample_size), p=probabilities)
        if pool_sizes is not None:
            sizes = pool_sizes if rows is None else pool_sizes[rows]
            u = rng.random((count, sample_size))
            return np.minimum((u * sizes[:, None]).astype(np.int64), sizes[:, None] - 1)
        return rng.integers(0, n_points, size=(count, sample_size))

    idx = draw(n_samples, None).astype(np.int64)
    if sample_size == 1:
        return idx
    bad = _rows_with_repeats(idx)
    for _ in range(_MAX_REDRAW_ROUNDS):
        if not bad.any():
            return idx
        rows = np.flatnonzero(bad)
        idx[rows] = draw(rows.size, rows)
        bad[rows] = _rows_with_repeats(idx[rows])
    # Few points relative to the sample size: draw the stragglers exactly.
    for r in np.flatnonzero(bad):
        if pool_sizes is not None:
            pool = int(max(pool_sizes[r], sample_size))
            idx[r] = rng.choice(pool, size=sample_size, replace=False)
        elif probabilities is not None:
            support = int(np.count_nonzero(probabilities))
            if support >= sample_size:
                idx[r] = rng.choice(n_points, size=sample_size, replace=False, p=probabilities)
            else:
                idx[r] = rng.choice(n_points, size=sample_size, replace=False)
        else:
            idx[r] = rng.choice(n_points, size=sample_size, replace=False)
    return idx


def progressive_pool_sizes(n_points: int, sample_size: int, n_samples: int) -> np.ndarray:
    """Pool sizes of progressive sampling: from a few best points to all.

    The pool grows from ``max(2 * sample_size, 8)`` points to ``n_points``
    over the first half of the samples (``log`` of the pool size growing
    quadratically, so the first draws dwell on the best points) and stays at all points
    for the second half, so that good-quality matches are tried early and
    the draw never depends on the scores alone.

    Parameters
    ----------
    n_points, sample_size, n_samples : int

    Returns
    -------
    ndarray of shape (n_samples,), int64
    """
    start = min(n_points, max(2 * sample_size, 8))
    half = max(1, n_samples // 2)
    if n_points > start:
        # The exponent grows quadratically: many draws stay among the best
        # few dozen points (where clean samples are likely even when most
        # points are outliers) before the pool opens up, as in PROSAC.
        frac = np.linspace(0.0, 1.0, num=half) ** 2
        growth = start * (n_points / start) ** frac
    else:
        growth = np.full(half, start)
    sizes = np.full(n_samples, n_points, dtype=np.int64)
    sizes[: min(half, n_samples)] = np.ceil(growth[: min(half, n_samples)]).astype(np.int64)
    return np.clip(sizes, sample_size, n_points)


def draw_hypotheses(
    model: GeometricModel,
    data: np.ndarray,
    n_hypotheses: int,
    rng: np.random.Generator,
    *,
    order: np.ndarray | None = None,
    probabilities: np.ndarray | None = None,
    max_draw_factor: int = 10,
) -> np.ndarray:
    """Draw up to ``n_hypotheses`` model hypotheses from non-degenerate minimal samples.

    Degenerate samples are rejected and redrawn, up to ``max_draw_factor``
    times the requested number of samples in all, so that degenerate data
    end in an empty result rather than a hang.

    Parameters
    ----------
    model : GeometricModel
    data : ndarray of shape (N, k)
    n_hypotheses : int
    rng : numpy.random.Generator
    order : ndarray of shape (N,), optional
        Point indices best first: turns on progressive sampling.
    probabilities : ndarray of shape (N,), optional
        Guided sampling probabilities (ignored when ``order`` is given).
    max_draw_factor : int
        Bound on the samples drawn, as a multiple of ``n_hypotheses``.

    Returns
    -------
    ndarray of shape (K, P)
        ``K <= n_hypotheses`` finite hypotheses.
    """
    n_points = data.shape[0]
    m = model.min_samples
    if n_points < m or n_hypotheses <= 0:
        return np.empty((0, 0))
    pools = progressive_pool_sizes(n_points, m, n_hypotheses) if order is not None else None
    found: list[np.ndarray] = []
    n_found = 0
    drawn = 0
    budget = max_draw_factor * n_hypotheses
    attempt = 0
    while n_found < n_hypotheses and drawn < budget:
        want = n_hypotheses - n_found
        # Overdraw a little: some samples are degenerate and some solve to nothing.
        count = int(min(budget - drawn, max(want + want // 4 + 4, 8)))
        if pools is not None:
            start = min(attempt * count, n_hypotheses - 1)
            sizes = pools[np.minimum(np.arange(start, start + count), n_hypotheses - 1)]
            local = draw_index_samples(n_points, m, count, rng, pool_sizes=sizes)
            idx = order[local]
        else:
            idx = draw_index_samples(n_points, m, count, rng, probabilities=probabilities)
        drawn += count
        attempt += 1
        samples = data[idx]
        keep = ~np.asarray(model.is_degenerate(samples), dtype=bool)
        if not keep.any():
            continue
        params = np.asarray(model.solve_minimal(samples[keep]), dtype=np.float64)
        if params.size == 0:
            continue
        params = params.reshape(params.shape[0], -1)
        params = params[np.all(np.isfinite(params), axis=1)]
        if params.shape[0]:
            found.append(params[:want])
            n_found += min(params.shape[0], want)
    if not found:
        return np.empty((0, 0))
    return np.concatenate(found, axis=0)[:n_hypotheses]


def neighbourhood_consistency(src: np.ndarray, dst: np.ndarray, k: int = 8) -> np.ndarray:
    """Share of each correspondence's ``k`` nearest neighbours kept in both sets.

    For correspondence ``i``, the ``k`` nearest other correspondences are
    found among the sources and among the destinations; the score is the
    size of the overlap over ``k``. Under any locally smooth map (rigid,
    similarity, affine, homography, a fundamental-matrix scene away from
    depth edges) an inlier keeps its inlier neighbours, while a wrong match
    lands among unrelated points: on real image matches inliers score about
    0.4-0.6 and outliers 0.05-0.1 (the idea of locality-preserving matching,
    Ma et al. 2019, and of GMS, Bian et al. 2017).

    Parameters
    ----------
    src, dst : ndarray of shape (N, d)
        Corresponding points, any dimension ``d``.
    k : int
        Neighbourhood size (clipped to ``N - 1``).

    Returns
    -------
    ndarray of shape (N,), float64 in [0, 1]
        Zeros when ``N < 3``.
    """
    n = src.shape[0]
    k = min(int(k), n - 1)
    if k < 2:
        return np.zeros(n)
    if src.shape[1] == 2 == dst.shape[1]:
        native = _native_consistency()
        if native is not None:
            # One float64 copy of the pairs (the compiled kernel takes (N, 4) rows).
            return native(np.concatenate([src, dst], axis=1, dtype=np.float64), k)
    from scipy.spatial import cKDTree

    a = _other_neighbours(cKDTree(src).query(src, k=k + 1)[1])
    b = _other_neighbours(cKDTree(dst).query(dst, k=k + 1)[1])
    shared = (a[:, :, None] == b[:, None, :]).any(axis=2).sum(axis=1)
    return shared / float(k)


def _native_consistency() -> Any:
    from . import _native_loop

    return _native_loop.consistency_kernel()


def _other_neighbours(idx: np.ndarray) -> np.ndarray:
    """Drop each row's own index from its ``k + 1`` nearest (an exact duplicate may
    come first), or the farthest when the point itself is not among them."""
    n, k1 = idx.shape
    own = idx == np.arange(n)[:, None]
    own[~own.any(axis=1), k1 - 1] = True
    return idx[~own].reshape(n, k1 - 1)
