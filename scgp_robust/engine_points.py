"""The consensus loop of single-set point models (planes first).

SCGP's selection is the *densest* mutually consistent set; on real scans
that can be a compact wrong structure (one depth-quantization slice of a
wall, a slab through people) while a larger one holds more points. This
loop takes SCGP's planes as seeds and ends at the structure of greatest
consensus the data support, with the steps the correspondence loop of
`scgp_robust.engine_fast` uses for 2-D models:

1. every seed (SCGP's plane) is locally optimized (see 3.; without the
   inner fits on minimal subsets, which correct a minimal sample's noise)
   and becomes the first best model;
2. rounds of minimal samples drawn uniformly, scored in one float32 batch
   against a seeded random subset of the points (scaled to the whole
   cloud) -- after a preemptive test on 1024 of them that only samples
   able to beat the best raw consensus pass -- until RANSAC's confidence
   bound on the best inlier share is met or ``max_iters`` samples were
   drawn;
3. LO-RANSAC: a sample whose raw consensus beats every raw one before it
   is grown by local optimization (refits on its inliers, inner fits on
   random subsets of them, a widening-then-narrowing threshold schedule),
   unless its inliers are those of an earlier result (it would climb back
   there);
4. the best few distinct candidates are rescored on *all* points and the
   winner refit there once more (unless the caller refits it itself).

Candidates compete by consensus: the number of points within the
threshold (the objective of RANSAC and of Open3D's ``segment_plane``),
ties broken by MSAC's truncated quadratic. A model plugs in through
`PointModel` (minimal solver, batched distances, weighted fit); `PLANE`
is the plane.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .models._linalg import canonical_sign

__all__ = [
    "PointModel", "PlaneModel", "PLANE", "PointFit", "consensus_search", "ransac_bound",
    "ransac_share",
]

#: Points the candidates are scored on (a seeded uniform subset, scaled):
#: at 20 000 the count of a plane holding 5 % of a cloud has a relative
#: standard error of 3 %, and near ties are settled on all points at the end.
SCORE_POINTS = 20_000
#: Minimal samples scored per batch (one (batch, 3) x (3, SCORE_POINTS) product).
BATCH = 256
#: Inner random-subset fits per local optimization (LO-RANSAC's inner RANSAC).
LO_INNER = 8
#: Inner subset size: a small sample of the inliers moves the model more
#: than a refit on all of them, which is what lets LO leave a compact part.
LO_INNER_SIZE = 24
#: The threshold schedule of the local optimization, in thresholds: wide
#: reselections pull a seed on part of a structure towards all of it, the
#: last one is at the caller's threshold. Starting at 5 (not 3) brings every
#: seed of office1 at 5 cm to the same plane (10 of 10 on Open3D's
#: converged one, against 9 of 10 and a different local maximum).
LO_SCHEDULE = (5.0, 3.0, 2.0, 1.5, 1.0)
#: Least-squares fits inside the local optimization use at most this many of
#: the selected points (a random subset): beyond a few thousand the fit's
#: statistical error is far below the threshold, and LO only has to move the
#: model to the right structure; the final refit uses every inlier.
LO_FIT_POINTS = 2000
#: Points of the final refit (the statistical error of a plane from 20 000
#: points is far below any threshold).
FINAL_FIT_POINTS = 20_000
#: Distinct candidates rescored on all points at the end.
FINAL_CANDIDATES = 4
#: Points of the preemptive test of each sample batch (a systematic subset
#: of the scoring points: every k-th, drawing nothing from the generator): a
#: sample is scored on all of them only if its count there is within
#: `PREVIEW_Z` binomial standard deviations of the best raw share so far,
#: i.e. only if it could trigger a local optimization.
PREVIEW_POINTS = 1024
#: A sample able to beat the best raw consensus fails the preemptive test
#: with probability below 3e-4 (one-sided normal tail at 3.5 sigma); most
#: samples through clutter hold far less and stop there (at 90 % outliers
#: on a 10 000-point synthetic cloud: a median of 58 points of 1024 against
#: a floor of 117; 0.45 % of random samples pass).
PREVIEW_Z = 3.5
#: Two candidates are the same when their inlier sets (on the scoring subset)
#: overlap by more than this share (IoU).
_SAME = 0.9


class PointModel(Protocol):
    """What a single-set point model supplies to `consensus_search`.

    Parameters are flat float64 vectors; every method is vectorized.
    """

    min_samples: int

    def solve(self, samples: np.ndarray) -> np.ndarray:
        """Models of minimal samples ``(B, m, d)`` as ``(B, P)``; NaN rows when degenerate."""

    def distances(self, params: np.ndarray, XT: np.ndarray) -> np.ndarray:
        """Absolute distances ``(B, n)`` of the columns of ``XT`` (d, n) to ``params`` (B, P)."""

    def fit(self, XT: np.ndarray) -> np.ndarray | None:
        """Least-squares model of the columns of ``XT`` (d, n), or None when degenerate."""


class PlaneModel:
    """Planes ``[a, b, c, d]`` with unit normal, ``a x + b y + c z + d = 0``."""

    min_samples = 3
    #: A sample spans a plane when its cross product is at least this
    #: fraction of the product of its edge lengths (sine of its smallest angle).
    _COLLINEAR = 1e-6

    def solve(self, samples: np.ndarray) -> np.ndarray:
        """Planes through the three points of each sample (NaN rows when collinear)."""
        a = samples[:, 1] - samples[:, 0]
        b = samples[:, 2] - samples[:, 0]
        n = np.cross(a, b)
        norm = np.linalg.norm(n, axis=1)
        scale = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            n = n / norm[:, None]
            ok = norm > self._COLLINEAR * scale
        out = np.full((samples.shape[0], 4), np.nan)
        out[ok, :3] = n[ok]
        out[ok, 3] = -np.einsum("ij,ij->i", n[ok], samples[ok, 0])
        return out

    def distances(self, params: np.ndarray, XT: np.ndarray) -> np.ndarray:
        """``|n · x + d|`` for every plane and point, in ``XT``'s dtype (inf, never a warning)."""
        with np.errstate(over="ignore", invalid="ignore"):
            coef = params[:, :3].astype(XT.dtype)
            d = coef @ XT
            d += params[:, 3:].astype(XT.dtype)
            np.abs(d, out=d)
        return d

    def fit(self, XT: np.ndarray) -> np.ndarray | None:
        """Total-least-squares plane of the columns of ``XT`` (3, n), or None when they span none.

        Columns, not rows: the loop keeps its points as (3, n) and gathers a
        fit's points with ``take`` along the columns, and the scatter
        ``Y Yᵀ`` of contiguous rows is one fast product (the LO calls this a
        score of times per start; a row layout cost twice the time).
        """
        if XT.shape[1] < 3:
            return None
        c = XT.mean(axis=1)
        Y = XT - c[:, None]
        evals, evecs = np.linalg.eigh(Y @ Y.T)
        if not evals[1] > 1e-20 * evals[2]:
            return None
        out = np.empty(4)
        # One vector's sign (LO calls this fit a score of times per start).
        out[:3] = evecs[:, 0] * canonical_sign(evecs[:, 0])
        out[3] = -(out[:3] @ c)
        return out + 0.0


PLANE = PlaneModel()


@dataclass(frozen=True)
class PointFit:
    """What `consensus_search` found.

    Attributes
    ----------
    params : ndarray of shape (P,) or None
        The winner, in the caller's coordinates (None when no model exists).
    count : int
        Points of the whole cloud within the threshold of ``params``.
    n_samples : int
        Minimal samples drawn (RANSAC's bound counts these).
    seed_won : bool
        Whether the winner descends from a seed rather than a sample.
    """

    params: np.ndarray | None
    count: int
    n_samples: int
    seed_won: bool


def ransac_bound(inlier_share: float, min_samples: int, confidence: float) -> float:
    """Samples RANSAC needs to draw one clean sample with probability ``confidence``.

    ``log(1 - p) / log(1 - w^m)``; infinite for ``p = 1`` (no early stop, as
    Open3D with ``probability=1``) and when no inlier is known yet.
    """
    if confidence >= 1.0 or inlier_share <= 0.0:
        return np.inf
    if confidence <= 0.0:
        return 0.0
    clean = inlier_share**min_samples
    if clean >= 1.0:
        return 1.0
    return float(np.log1p(-confidence) / np.log1p(-clean))


def ransac_share(samples: int, min_samples: int, confidence: float) -> float:
    """Smallest inlier share whose `ransac_bound` at ``confidence`` is at most ``samples``.

    Uniform sampling with this budget draws a clean sample of any structure
    holding this share of the points (or more) with probability at least
    ``confidence``. 1 when no share below 1 is sure (``confidence`` 1, no
    samples).
    """
    if samples <= 0 or confidence >= 1.0:
        return 1.0
    if confidence <= 0.0:
        return 0.0
    clean = -np.expm1(np.log1p(-confidence) / samples)
    return float(min(1.0, clean ** (1.0 / min_samples)))


class _Scorer:
    """Consensus of models on a fixed point set: count within ``t``, then MSAC."""

    #: Up to this many rows, MSAC is computed for every row; above, only for
    #: the rows tied at the batch's greatest count (the only ones its
    #: argmax can pick): the truncated quadratic costs five more passes.
    _ALL_MSAC = 8

    def __init__(self, model: PointModel, XT: np.ndarray, threshold: float) -> None:
        self.model = model
        self.XT = XT
        self.t = XT.dtype.type(threshold)

    def counts(self, params: np.ndarray, XT: np.ndarray | None = None) -> np.ndarray:
        """Points of ``XT`` (default: the scoring set) within the threshold, per row."""
        with np.errstate(over="ignore", invalid="ignore"):
            d = self.model.distances(params, self.XT if XT is None else XT)
            return np.count_nonzero(d < self.t, axis=1)

    def __call__(
        self, params: np.ndarray, top_only: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """(count, MSAC gain) per row; MSAC is -inf for rows below the batch's top count.

        Small batches get every row's MSAC (their rows are compared with
        other scores one by one) unless ``top_only``: the caller only takes
        the batch's best row.
        """
        # Distances of far points may overflow to inf: their gain is 0, not a warning.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            d = self.model.distances(params, self.XT)
            count = np.count_nonzero(d < self.t, axis=1)
            msac = np.full(count.shape, -np.inf)
            rows = (
                np.arange(count.size)
                if count.size <= self._ALL_MSAC and not top_only
                else np.flatnonzero(count == count.max(initial=0))
            )
            # MSAC's truncated quadratic as a gain in [0, 1] per point.
            e = d[rows]
            e /= self.t
            np.square(e, out=e)
            np.subtract(1.0, e, out=e)
            np.maximum(e, 0.0, out=e)
            msac[rows] = e.sum(axis=1, dtype=np.float64)
        return count, msac


def _better(a: tuple[int, float], b: tuple[int, float]) -> bool:
    return a[0] > b[0] or (a[0] == b[0] and a[1] > b[1])


def consensus_search(
    model: PointModel,
    points: np.ndarray,
    threshold: float,
    *,
    max_iters: int,
    confidence: float,
    rng: np.random.Generator,
    seeds: Sequence[np.ndarray] = (),
    score_points: int = SCORE_POINTS,
    refit: bool = True,
) -> PointFit:
    """The model of greatest consensus, seeded by ``seeds`` (e.g. SCGP's models).

    Parameters
    ----------
    model : PointModel
    points : ndarray of shape (N, d)
        Finite float64 coordinates, ideally centred (not modified).
    threshold : float
        Inlier distance (> 0).
    max_iters : int
        Upper bound on minimal samples (``num_iterations``), honoured as given.
    confidence : float
        RANSAC's stopping confidence in [0, 1] (1: draw all ``max_iters``).
    rng : numpy Generator
    seeds : sequence of ndarray
        Models to start from; each is locally optimized first.
    score_points : int, default `SCORE_POINTS`
        Size of the seeded subset candidates are scored on.
    refit : bool, default True
        Refit the winner on its inliers over the whole cloud, kept if its
        consensus gains. A caller that refits the winner itself (the plane
        pipeline: after its compass climb, on the climbed plane's inliers)
        turns this off: the two refits would fit nearly the same points.

    Returns
    -------
    PointFit
    """
    n = points.shape[0]
    m = model.min_samples
    t = float(threshold)
    if n > score_points:
        sub = np.sort(rng.choice(n, size=score_points, replace=False))
        S = points[sub]
    else:
        S = points
    # float32 halves the scoring's memory traffic; a threshold or extent
    # beyond its range (exact or tiny data, huge coordinates) stays float64.
    extent = float(np.max(np.abs(S))) if S.size else 0.0
    dtype = np.float32 if 1e-30 < t < 1e30 and extent < 1e30 and extent / t < 1e30 else np.float64
    XT = np.ascontiguousarray(S.T, dtype=dtype)
    # The fits' copy, float64 (3, ns): a fit gathers its points from it
    # with ``take``, several times faster than fancy row indexing.
    ST = XT if dtype == np.float64 else np.ascontiguousarray(S.T, dtype=np.float64)
    score = _Scorer(model, XT, t)
    ns = S.shape[0]
    # The preemptive test's points: every k-th scoring point (the scoring
    # subset is already a seeded random one when the cloud is larger).
    XT_pv = (
        np.ascontiguousarray(XT[:, :: ns // PREVIEW_POINTS][:, :PREVIEW_POINTS])
        if ns >= 2 * PREVIEW_POINTS
        else None
    )

    def fit_selected(sel: np.ndarray) -> np.ndarray | None:
        idx = np.flatnonzero(sel)
        if idx.size > LO_FIT_POINTS:
            # With replacement: a least-squares fit does not mind, and it
            # spares a permutation of every selected index.
            idx = idx[rng.integers(0, idx.size, size=LO_FIT_POINTS)]
        return model.fit(ST.take(idx, axis=1))

    def local_optimization(
        params: np.ndarray, inner: bool = True
    ) -> tuple[np.ndarray, tuple[int, float]]:
        """LO-RANSAC from ``params``: the best of refits, inner fits and the schedule.

        ``inner=False`` skips the inner fits on small random subsets of the
        start's inliers (LO-RANSAC's inner RANSAC, which corrects the
        imprecision of a *minimal* sample): for a seed, already a
        least-squares fit of SCGP's selection refit to a fixed point.
        """
        best_p = params
        c, g = score(params[None])
        best_s = (int(c[0]), float(g[0]))
        trials: list[np.ndarray] = []
        d = model.distances(params[None], XT)[0]
        inl = np.flatnonzero(d < t)
        if inner and inl.size >= m:
            for _ in range(LO_INNER):
                k = min(inl.size, max(m, LO_INNER_SIZE))
                pick = rng.choice(inl, size=k, replace=False)
                p = model.fit(ST.take(pick, axis=1))
                if p is not None:
                    trials.append(p)
        # The inner fits compete first (one batched score); the threshold
        # schedule then runs from the start and from the best inner fit.
        if trials:
            ci, gi = score(np.vstack(trials), top_only=True)
            k_best = max(range(len(trials)), key=lambda i: (int(ci[i]), float(gi[i])))
            trials = [trials[k_best]]
        trials.append(params)
        for start in trials:
            p = start
            for width in LO_SCHEDULE:
                d = model.distances(p[None], XT)[0]
                sel = d < width * t
                if np.count_nonzero(sel) < m:
                    break
                q = fit_selected(sel)
                if q is None:
                    break
                p = q
            cand = np.vstack([start, p])
            cs, gs = score(cand)
            for j in range(2):
                s = (int(cs[j]), float(gs[j]))
                if _better(s, best_s):
                    best_s, best_p = s, cand[j]
        # Refit on the winner's own inliers until that stops helping.
        for _ in range(3):
            d = model.distances(best_p[None], XT)[0]
            sel = d < t
            if np.count_nonzero(sel) < m:
                break
            q = fit_selected(sel)
            if q is None:
                break
            cq, gq = score(q[None])
            s = (int(cq[0]), float(gq[0]))
            if not _better(s, best_s):
                break
            best_s, best_p = s, q
        return best_p, best_s

    candidates: list[tuple[tuple[int, float], np.ndarray, bool]] = []
    # Inlier masks (on the scoring set) of the local optimizations' results.
    optimized: list[np.ndarray] = []

    def grow(start: np.ndarray, raw: tuple[int, float], from_seed: bool) -> None:
        """A candidate from ``start``: its local optimization, unless it is on a result's structure.

        A start whose inliers are those of an earlier local optimization's
        result (by the finalists' `_SAME` overlap) would climb back to that
        result: it competes as it is, and LO's cost (most of a call on a
        clean cloud) is not paid twice for one structure.
        """
        mask = model.distances(start[None], XT)[0] < t
        n_mask = np.count_nonzero(mask)
        for other in optimized:
            if np.count_nonzero(mask & other) > _SAME * (n_mask + np.count_nonzero(other)
                                                        - np.count_nonzero(mask & other)):
                candidates.append((raw, start, from_seed))
                return
        # A seed is a least-squares model of many points, not a minimal
        # sample: the inner fits, which correct a minimal sample's noise,
        # are skipped (the threshold schedule, which moves a start off a
        # compact part of a structure, runs as for a sample). On office1 at
        # 1, 2 and 5 cm over 30 seeds every plane stayed on the reference
        # (29 of 30 at 5 cm with the inner fits), for 1-2 ms less per call.
        p, s = local_optimization(start, inner=not from_seed)
        candidates.append((s, p, from_seed))
        optimized.append(model.distances(p[None], XT)[0] < t)

    # Seeds are hypotheses too: a sample must beat their raw consensus
    # before it earns a local optimization (LO-RANSAC's trigger).
    best_raw = (-1, -np.inf)
    for s0 in seeds:
        if s0 is None or not np.all(np.isfinite(s0)):
            continue
        s0 = np.asarray(s0, dtype=np.float64)
        c0, g0 = score(s0[None])
        raw0 = (int(c0[0]), float(g0[0]))
        if _better(raw0, best_raw):
            best_raw = raw0
        grow(s0, raw0, True)
    best = max(candidates, key=lambda c: c[0], default=None)
    drawn = 0
    while drawn < max_iters:
        share = best[0][0] / ns if best is not None else 0.0
        bound = ransac_bound(share, m, confidence)
        if drawn >= bound:
            break
        # No more samples than the bound still asks for (a batch is cheap,
        # but a large clean structure needs only a few dozen).
        b = int(min(BATCH, max_iters - drawn, max(16.0, np.ceil(bound - drawn))))
        idx = rng.integers(0, ns, size=(b, m))
        drawn += b
        hyp = model.solve(S.take(idx, axis=0))
        ok = np.all(np.isfinite(hyp), axis=1)
        if not np.any(ok):
            continue
        hyp = hyp[ok]
        if XT_pv is not None and best_raw[0] > 0:
            # Preemptive test (as SPRT in USAC, on a fixed subset): only a
            # sample whose count there is compatible with a share at least
            # the best raw one's can trigger LO below.
            w = min(best_raw[0] / ns, 1.0)
            n_pv = XT_pv.shape[1]
            mean = w * n_pv
            floor = mean - PREVIEW_Z * np.sqrt(mean * (1.0 - w)) - 1.0
            hyp = hyp[score.counts(hyp, XT_pv) >= floor]
            if hyp.shape[0] == 0:
                continue
        cs, gs = score(hyp)
        # LO-RANSAC's trigger, in draw order: a sample beating every raw one before it.
        order = np.lexsort((gs, cs))[::-1]
        j = int(order[0])
        s = (int(cs[j]), float(gs[j]))
        if not _better(s, best_raw):
            continue
        best_raw = s
        grow(hyp[j], s, False)
        if best is None or _better(candidates[-1][0], best[0]):
            best = candidates[-1]
    if best is None:
        return PointFit(None, 0, drawn, False)

    # The best distinct candidates, rescored on every point.
    candidates.sort(key=lambda c: c[0], reverse=True)
    finalists: list[tuple[np.ndarray, bool, np.ndarray]] = []
    for _, p, from_seed in candidates:
        mask = model.distances(p[None], XT)[0] < t
        if any(
            np.count_nonzero(mask & f[2]) > _SAME * np.count_nonzero(mask | f[2]) for f in finalists
        ):
            continue
        finalists.append((p, from_seed, mask))
        if len(finalists) == FINAL_CANDIDATES:
            break
    # The whole cloud in the subset's dtype (the extent test above holds for
    # it too, up to the subset's sampling of the extremes: recheck).
    if S is points:
        full = score  # the scoring set is the whole cloud: no second copy of it
    else:
        if dtype == np.float32 and float(np.max(np.abs(points))) >= 1e30 * min(1.0, t):
            dtype = np.float64
        full = _Scorer(model, np.ascontiguousarray(points.T, dtype=dtype), t)
    params = np.vstack([f[0] for f in finalists])
    cs, gs = full(params)
    k = max(range(len(finalists)), key=lambda i: (int(cs[i]), float(gs[i])))
    p, from_seed = finalists[k][0], finalists[k][1]
    best_s = (int(cs[k]), float(gs[k]))
    # A last refit on the winner's inliers over the whole cloud (at most
    # `FINAL_FIT_POINTS` of them, drawn at random), kept only if it gains.
    for _ in range(2 if refit else 0):
        idx = np.flatnonzero(model.distances(p[None], full.XT)[0] < t)
        if idx.size > FINAL_FIT_POINTS:
            idx = idx[rng.integers(0, idx.size, size=FINAL_FIT_POINTS)]
        q = model.fit(np.ascontiguousarray(points.take(idx, axis=0).T)) if idx.size >= m else None
        if q is None:
            break
        cq, gq = full(q[None])
        s = (int(cq[0]), float(gq[0]))
        if not _better(s, best_s):
            break
        best_s, p = s, q
    return PointFit(p, best_s[0], drawn, from_seed)
