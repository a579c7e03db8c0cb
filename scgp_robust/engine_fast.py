"""The engine's one SCGP loop, and its entry for the paired 2-D image models.

`_lean_scgp` is the loop every entry point runs: `fit_correspondences`
(homography, fundamental and essential matrices, affine map, similarity:
the OpenCV adapters and `SCGPEstimator` for those models),
`scgp_robust.engine_pose` (the calibrated pose, the 3-D maps) and
`scgp_robust.engine.fit_model` (every other `GeometricModel`:
`SCGPEstimator`'s lines, planes, circles, rigid motions and user models,
the scikit-image adapter, the plane seeds of `scgp_robust.plane_fit`). A
model takes part through a `_LeanModel` (batched minimal solver, squared
residuals of all hypotheses on all points in one call, closed-form or
LAPACK fits, a working frame and the map back), so that a fix reaches
every entry point. `fit_correspondences` works in one normalized frame
(each image centred and scaled to unit RMS spread) with the kernels of
`scgp_robust.models._kernels2d`, and maps the result back to pixels.

The loop (`_lean_scgp`): rounds of minimal samples (progressive along the
match scores first, uniform afterwards) are scored against every match;
SCGP's dominant singular pair of the strongest hypotheses' kernel affinity
(chance level removed) selects a consistent set, which is refit; that seed
and the round's strongest hypothesis are refit and reselected, and each new
best is grown by local optimization (LO-RANSAC's inner fits on subsets of
its inliers through shrinking thresholds). Candidates are compared by a
truncated-quadratic (MSAC) consensus (single-set models: the affinity
kernel's). Rounds go on until RANSAC's confidence bound on the best inlier
share is met or ``max_iters`` samples are drawn, so that 20-100 matches get
the draws they need; below a quarter inliers one round is drawn
progressively along a neighbourhood-consistency ranking. The image models'
winner is polished by reweighted least squares (Tukey's biweight reaching
zero at twice the threshold); the single-set and generic models' answer is
the least-squares fit of its own inliers and the model's ``refine``. For
F, a homography that explains most of the inliers triggers
plane-and-parallax (DEGENSAC's remedy for a dominant plane), judged by the
consensus off the plane. `LoopOptions` carries the knobs `fit_model`
exposes (kernel, chance level, discretization, the paper's single pass).

Why it is written this way: a call costs well under a millisecond, so
every numpy call counts (each costs 1-5 us on a busy machine, whatever the
size of its small array). The steps are SCGP's (progressive/guided minimal
samples, kernel affinity with the chance level removed, dominant singular
pair, threshold to the set of greatest consensus, refit and reselect by
residual, the strongest hypothesis as a second start), written for small
batches with as few numpy calls as possible: closed-form minimal solvers,
float32 affinities, the singular pair from the Gram matrix of the few
hypotheses, moment-matrix least squares from per-point rows computed once
per call.

Layering: this is the engine layer; it knows the models and the samplers,
nothing of scikit-learn or of the adapters' calling conventions.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _native_loop
from ._validation import make_rng
from .hypotheses import neighbourhood_consistency
from .models._kernels2d import (
    _DEGENERACY_TOL,
    _F32,
    _LEAN_MODELS,
    IDENTITY_FRAME,
    _f_sq,
    _h_minimal,
    _h_score_sq,
    _lapack,
    _LeanModel,
    _Points,
)
from .models._linalg import mixture_loglik, mixture_noise
from .models.essential import local_five_point
from .models.fundamental import lies_on_one_line, refine_fundamental

__all__ = [
    "CorrespondenceFit",
    "DEFAULT_CONFIDENCE",
    "DEFAULT_MAX_ITERS",
    "DEFAULT_SCHEDULE",
    "LOOP_MODELS",
    "fit_correspondences",
]

#: Sampling schedule of the adapters (minimal samples drawn per round):
#: ``first`` in the first round (progressive along the match scores when
#: given), then rounds of at least ``stage``, each sized by RANSAC's bound
#: on the best inlier share so far and at most ``_ROUND_GROWTH`` times the
#: samples already drawn. The loop stops when the bound for ``confidence``
#: is met or ``maxIters`` samples are drawn.
DEFAULT_SCHEDULE: dict[str, dict[str, int]] = {
    "homography": {"first": 16, "stage": 16},
    "affine": {"first": 16, "stage": 16},
    "partial_affine": {"first": 12, "stage": 12},
    "fundamental": {"first": 12, "stage": 12},
    # Up to 10 five-point solutions per sample: fewer samples per round.
    "essential": {"first": 8, "stage": 8},
}
# Models whose residual is a 1-D (epipolar) distance rather than a 2-D transfer error.
_EPIPOLAR = ("fundamental", "essential")



_BLAS_LIBS: Any = None


class _OneBlasThread:
    """Limit BLAS to one thread inside a ``with`` block (a no-op without threadpoolctl).

    The products here are small (hypotheses x matches): threads cost more to
    wake than they save, and on a busy machine a multi-threaded BLAS made a
    50 ms call take 0.7 s. threadpoolctl's ``limit`` context costs ~20-50 us
    per call (it re-reads every library's state), a large share of a
    sub-millisecond call; the library controllers are found once instead and
    each block costs one ``get``/``set`` per library (~1 us), none at all
    when BLAS already runs one thread.
    """

    __slots__ = ("_saved",)

    def __init__(self) -> None:
        self._saved: list[tuple[Any, int]] = []

    def __enter__(self) -> _OneBlasThread:
        global _BLAS_LIBS
        if _BLAS_LIBS is None:
            try:
                from threadpoolctl import ThreadpoolController

                _BLAS_LIBS = list(ThreadpoolController().select(user_api="blas").lib_controllers)
            except Exception:  # pragma: no cover - threadpoolctl missing or too old
                _BLAS_LIBS = []
        for lib in _BLAS_LIBS:
            try:
                n = int(lib.get_num_threads())
                if n != 1:
                    lib.set_num_threads(1)
                    self._saved.append((lib, n))
            except Exception:  # pragma: no cover - a library that cannot say
                continue
        return self

    def __exit__(self, *exc: object) -> None:
        for lib, n in self._saved:
            lib.set_num_threads(n)
        self._saved.clear()


# Seeded generators: ``np.random.default_rng(seed)`` hashes the seed anew
# each call (~10-40 us); the seeded PCG64 state is computed once per seed and
# loaded into a per-thread generator (~2 us). Same stream as default_rng(seed).
_SEED_STATES: dict[int, dict[str, Any]] = {}
_THREAD_RNG = threading.local()


def _first_draw(random_state: Any) -> int | np.random.Generator:
    """The compiled loop's seed: ``_seeded_rng(random_state).integers(0, 2**63 - 1)``.

    For a small int seed that first draw is a function of the seed alone,
    cached (setting a generator's state and drawing cost 20-130 µs on a
    call whose caches the caller's other work has evicted); otherwise the
    generator itself, which the compiled call draws from after its input
    checks.
    """
    if type(random_state) is int and 0 <= random_state < 2**32:
        seed = _FIRST_DRAWS.get(random_state)
        if seed is None:
            seed = int(_seeded_rng(random_state).integers(0, 2**63 - 1))
            if len(_FIRST_DRAWS) < 64:
                _FIRST_DRAWS[random_state] = seed
        return seed
    return _seeded_rng(random_state)


_FIRST_DRAWS: dict[int, int] = {}


def _seeded_rng(random_state: Any) -> np.random.Generator:
    """``make_rng(random_state)``, fast for small non-negative int seeds."""
    if type(random_state) is not int or not 0 <= random_state < 2**32:
        return make_rng(random_state)
    state = _SEED_STATES.get(random_state)
    if state is None:
        state = np.random.PCG64(random_state).state
        if len(_SEED_STATES) < 64:
            _SEED_STATES[random_state] = state
    gen = getattr(_THREAD_RNG, "gen", None)
    if gen is None:
        gen = _THREAD_RNG.gen = np.random.Generator(np.random.PCG64(0))
    gen.bit_generator.state = state
    return gen


# Points kept for the spectral step; the rest are classified by residual.
_MAX_SPECTRAL_POINTS = 2048
# Refit/reselect steps per candidate (the set is usually stable after two).
_MAX_REFITS = 6
# Below this share of inliers the problem is hard: the neighbourhood prior
# (two KD-trees, the costliest step) is computed for a second ranking.
_HARD_SHARE = 0.25
# A round draws at most this many times the samples drawn before it.
_ROUND_GROWTH = 4
# Hypotheses the spectral step sees (the strongest by kernel support).
_SPECTRAL_ROWS = 96
# Above this many rows the singular pair comes from the spectral core's
# iteration on the affinity rather than from powers of its Gram matrix.
_GRAM_ROWS = 256
# Samples after which data that gave no hypothesis at all are degenerate.
_MAX_EMPTY_DRAWS = 200
# Local optimization: inner fits per new best, their subset size (in
# multiples of the fit's minimum), and the thresholds (in multiples of the
# inlier threshold) each inner fit is taken through before the refit.
_LO_INNER = 4
_LO_SAMPLE_FACTOR = 7
_LO_WIDENING = (3.0, 2.0, 1.5)
# Candidates are compared by MSAC's truncated quadratic reaching zero at
# this many thresholds (the inlier mask stays at one threshold).
_SCORE_WIDTH = 1.5
# Final reweighted polish: Tukey's biweight reaches zero at _POLISH_TUKEY
# noise scales (estimated from the inliers), within these many thresholds.
_POLISH_TUKEY = 4.685
_POLISH_DOMAIN_MIN = 0.5
_POLISH_DOMAIN_MAX = 3.0
_POLISH_STEPS = 6
# Widened final search: the threshold is the caller's guess of the noise,
# and real matches are often noisier than a tight one. The maps (2-D
# transfer residuals) look out to _WIDEN_MAPS thresholds; F (a 1-D
# epipolar distance, which admits wrong matches far faster as it widens)
# only to _WIDEN_SIGMAS noise scales estimated from the data, at most
# _WIDEN_F_MAX thresholds. The noise scale is fitted on the residuals
# within _NOISE_WINDOW thresholds (Gaussian inliers, uniform outliers).
_WIDEN_MAPS = 3.5
_WIDEN_SIGMAS = 3.0
_WIDEN_F_MAX = 2.0
_NOISE_WINDOW = 5.0
_NOISE_EM_STEPS = 20
# EM steps of the maps' likelihood (`_map_loglik`): on homogr half the fits
# converge within 10 steps, nine in ten within 40. Above _LOGLIK_POINTS
# matches it is taken over every k-th one (the same for both maps compared):
# at 10^4 matches the whole set cost 3 ms a call.
_LOGLIK_EM_STEPS = 100
_LOGLIK_POINTS = 2048
# Inner fits of the widened local optimization: the fit on every widened
# inlier, and for F one random subset too (it moved kusvod2's failures at
# 0.75 px from 0.137 to 0.113; for the homographies it changed no result
# and cost a tenth of the time).
_WIDEN_INNER = {"fundamental": 2, "essential": 2}
# F's last polish on the rank-2 manifold (`_fundamental_polish`): at most
# _F_POLISH_STEPS Levenberg-Marquardt steps per run, until one gains less
# than _F_POLISH_TOL of the robust cost (5 steps: kusvod2's errors of 10 at
# every threshold, 0.3 ms less on the Motorcycle pair's 768 inliers; 3
# raised the 3 px median 0.93 -> 0.97 px).
_F_POLISH_STEPS = 5
_F_POLISH_TOL = 1e-7
# Krylov dimension of the ambiguity's second eigenvalue (its accuracy
# grows fast with it: 10 gives about 1e-3 on the affinities of the loop).
_AMBIGUITY_KRYLOV = 10
# Up to this many hypotheses the ambiguity comes from all eigenvalues of the
# Gram matrix (cheaper there than the Krylov space, and exact).
_AMBIGUITY_EXACT = 24
# Plane and parallax for F: 4-samples tried for the plane among F's
# inliers, the share of them a plane must explain, and epipole pairs tried.
_PARALLAX_H_SAMPLES = 64
_PARALLAX_PLANE_SHARE = 0.5
_PARALLAX_PAIRS = 200
# Share of the samples after the first spectral pass that are drawn along
# SCGP's point indicator: the spectral step's own say in hypothesis
# generation (at 25 % it turned 6 of 10 homogr failures at 3 px into
# successes; the bound below still counts every sample).
# ``maxIters`` counts samples that give a hypothesis; this many times it
# bounds every draw (cv2 tries up to 1000 subsets per iteration).
_MAX_DRAW_FACTOR = 8
# Near-collinear winners (`_complete_line`): scatter eigenvalue ratio, points
# spread along the line, other matches tried, completions grown.
_LINE_MODELS = ("homography", "affine")
_LINE_RATIO = 0.05
_LINE_SPREAD = 6
_LINE_OTHERS = 64
_LINE_GROWN = 3
# The maps between two images (2-D transfer errors on [src | dst] rows):
# their widened search is checked by the likelihood (`_map_loglik`), and
# their RANSAC bound by the share of inlier samples giving a model.
_PLANE_MAPS = ("homography", "affine", "partial_affine")
# Samples of the inliers drawn to see how many give a model (`_inlier_validity`).
_VALIDITY_SAMPLES = 64
# Matches the winner extrapolates to (`_complete_uncertain`): a match outside
# the threshold is retried when its residual is within the threshold plus
# this many standard deviations of the winner's prediction there; at most
# this many, least surprising first.
_UNCERTAIN_SDS = 3.0
_UNCERTAIN_TRIED = 8
_GUIDED_SHARE = 0.25
_GUIDE_EVERY = max(1, round(1 / _GUIDED_SHARE)) if _GUIDED_SHARE > 0 else 1
# The essential matrix's final search on the manifold
# (`scgp_robust.models.essential.local_five_point`): five-point samples of
# the winner's inliers within ``widen`` thresholds per round, the ``polish``
# best polished by Levenberg-Marquardt, up to ``rounds`` rounds, compared by
# MSAC at ``width`` thresholds. Before it, success at N = 100 / 50 %
# outliers was 0.90 and the median rotation errors a third higher
# (benchmarks/README.md). Since the polish leaves out matches behind the
# cameras, 24 samples a round and one polished candidate did what 64 and
# three did (within noise over 60 problems per setting) in 0.65x the time
# of an easy problem, and 12 do what 24 did (the same 60-problem medians
# within 2 %, the same Motorcycle pose) in 0.86x the time at N = 100.
_E_SEARCH = {"samples": 12, "polish": 1, "rounds": 3, "widen": 2.0, "width": 1.5}


def _dominant_pair(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Dominant singular pair ``(u, v, σ)`` of a ``(M, S)`` affinity with few rows.

    Power iteration on the eighth power of the ``M x M`` Gram matrix
    ``A Aᵀ`` (three squarings; deterministic all-ones start): each step
    costs microseconds and multiplies the error by ``(σ₂ / σ₁)¹⁶``, so the
    easy problems converge in one or two steps; ``v = Aᵀu / σ``.
    """
    return _gram_pair(A)[:3]


def _gram_pair(
    A: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
    """`_dominant_pair` and the Gram matrix it used, ``A Aᵀ / max(diag)`` (None if zero).

    The loop keeps the last pass's Gram matrix so that the ambiguity
    (`_ambiguity`) costs a deflation of this small matrix, not a second
    factorization of the affinity.
    """
    G = (A @ A.T).astype(np.float64)
    M = G.shape[0]
    # A Gram matrix's largest entry is on its diagonal.
    top = float(G.diagonal().max()) if M else 0.0
    if not top > 0:
        return np.full(M, 1.0 / math.sqrt(max(M, 1))), np.zeros(A.shape[1]), 0.0, None
    G *= 1.0 / top
    G8 = G @ G
    G8 = G8 @ G8
    G8 = G8 @ G8
    x = G8.sum(axis=1)
    nrm = math.sqrt(float(x @ x))
    if nrm > 0:
        x *= 1.0 / nrm
        for _ in range(50):
            y = G8 @ x
            nrm = math.sqrt(float(y @ y))
            if nrm == 0.0:
                break
            y *= 1.0 / nrm
            diff = y - x
            x = y
            if float(diff @ diff) < 1e-12:
                break
    else:  # pragma: no cover - a Gram matrix with a positive diagonal
        x = np.full(M, 1.0 / math.sqrt(M))
    sigma = math.sqrt(max(float(x @ G @ x) * top, 0.0))
    v = (x.astype(A.dtype) @ A).astype(np.float64)
    if sigma > 0:
        v *= 1.0 / sigma
    return x, v, sigma, G


def _ambiguity(G: np.ndarray | None, x: np.ndarray) -> float:
    """Second over first singular value of the affinity whose normalized Gram matrix is ``G``.

    ``x`` is the dominant eigenvector `_gram_pair` found. The eigenvalues
    of ``G`` are the squared singular values (over a common scale), so the
    ratio is ``sqrt(λ₂ / λ₁)``; ``λ₂`` is the largest eigenvalue of the
    deflated ``D = G - λ₁ x xᵀ``, taken by Rayleigh-Ritz on a Krylov space of
    ``D`` of dimension ``_AMBIGUITY_KRYLOV`` (a thin QR and a tiny symmetric
    eigenproblem): the extreme eigenvalue of a symmetric matrix converges
    fastest in a Krylov space, and the Ritz value never exceeds it. About a
    fifth of the cost of an eigendecomposition of ``G``, run once per fit.
    """
    if G is None or G.shape[0] < 2:
        return 0.0
    lam1 = float(x @ G @ x)
    if not lam1 > 0:
        return 0.0
    M = G.shape[0]
    if M <= _AMBIGUITY_EXACT:
        # A few hypotheses: the eigenvalues themselves cost less than the
        # Krylov space (LAPACK directly: numpy's wrapper costs more than the work).
        ev, _, info = _lapack().dsyevd(G, compute_v=0)
        if info == 0 and ev[-1] > 0:
            return min(math.sqrt(max(float(ev[-2]), 0.0) / float(ev[-1])), 1.0)
        return 0.0
    kernel = _native_loop.ambiguity_kernel()
    if kernel is not None:
        # The same Krylov space and Ritz value, compiled (Lanczos): numpy's
        # dozen small calls took 0.1 ms, a fifth of a small estimator fit.
        return float(kernel(G, x))
    D = G - lam1 * np.outer(x, x)
    k = min(M - 1, _AMBIGUITY_KRYLOV)
    K = np.empty((M, k))
    # Start orthogonal to x (what is left of x after deflation is rounding).
    y = np.ones(M)
    y -= (x @ y) * x
    for j in range(k):
        nrm = math.sqrt(float(y @ y))
        if not nrm > 0:
            # An invariant subspace (or a start orthogonal to everything left):
            # the columns so far span it.
            K = K[:, :j]
            break
        y *= 1.0 / nrm
        K[:, j] = y
        y = D @ y
    if K.shape[1] == 0:
        return 0.0
    Q = np.linalg.qr(K)[0]
    lam2 = float(np.linalg.eigvalsh(Q.T @ D @ Q)[-1])
    return min(math.sqrt(max(lam2, 0.0) / lam1), 1.0)


def _spectral_selection(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Points of the joint prefix of ``[u; v]`` with the greatest average consensus.

    The rank-1 form of SCGP's discretization (``discretization="fast"`` of
    `scgp_robust.spectral.scgp_rectangular`): with ``A ≈ σ u vᵀ`` the
    consensus of a prefix with row part ``a`` and column part ``b`` is
    ``2σ (uᵀa)(vᵀb) / (|a| + |b|)``. Both signs of the pair are tried (the
    prefixes of ``-[u; v]`` are the suffixes of the same order). Returns a
    boolean mask over the columns.
    """
    m = u.shape[0]
    total = m + v.shape[0]
    # Row part and column part of [u; v] as two planes, ordered together.
    W = np.zeros((2, total))
    W[0, :m] = u
    W[1, m:] = v
    order = np.argsort(-(W[0] + W[1]))
    R = W[:, order]
    inv_sizes = 1.0 / np.arange(1, total + 1)
    cp = np.maximum(np.cumsum(R, axis=1), 0.0)
    pos = cp[0] * cp[1]
    pos *= inv_sizes
    cn = np.minimum(np.cumsum(R[:, ::-1], axis=1), 0.0)
    neg = cn[0] * cn[1]
    neg *= inv_sizes
    # The largest prefix among ties (argmax of the reversed array).
    k_pos = int(total - 1 - np.argmax(pos[::-1]))
    k_neg = int(total - 1 - np.argmax(neg[::-1]))
    chosen = np.zeros(total, dtype=bool)
    if neg[k_neg] > pos[k_pos]:
        chosen[order[total - 1 - k_neg :]] = True
    else:
        chosen[order[: k_pos + 1]] = True
    return chosen[m:]


def _refit_reselect(
    lm: _LeanModel, pts: _Points, params: np.ndarray, t2: float, r2: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Alternate 'inliers by residual' and 'least squares on the inliers' to a fixed point.

    Returns the params, their squared residuals over all points and the mask.
    """
    if r2 is None:
        r2 = lm.sq(params, pts)
    mask = r2 <= t2
    count = int(np.count_nonzero(mask))
    for _ in range(_MAX_REFITS):
        if count < lm.fit_size:
            break
        new = lm.fit(pts, mask)
        if new is None:
            break
        r2_new = lm.sq(new, pts)
        new_mask = r2_new <= t2
        new_count = int(np.count_nonzero(new_mask))
        if new_count < count // 2:
            break  # the refit ran away from its support: keep the last good model
        params, r2 = new, r2_new
        if new_count == count and not (new_mask ^ mask).any():
            break
        mask, count = new_mask, new_count
    return params, r2, r2 <= t2


def _consensus(r2: np.ndarray, t2: float) -> float:
    """Robust consensus ``Σ max(0, 1 - r² / t²)`` (MSAC's truncated quadratic, negated).

    Candidates are compared by it rather than by the Gaussian kernel of the
    affinity: a narrow kernel rewards tightness so much that a model fitting
    a compact part of the data almost exactly (the plane of a non-planar
    scene under a degenerate F) outscores the true model with noise on many
    more points.
    """
    q = r2 * (-1.0 / (t2 * _SCORE_WIDTH * _SCORE_WIDTH))
    q += 1.0
    np.maximum(q, 0.0, out=q)
    return float(q.sum())


@dataclass
class _Best:
    """The candidate of greatest kernel consensus so far."""

    score: float
    params: np.ndarray
    r2: np.ndarray

    def mask(self, t2: float) -> np.ndarray:
        return self.r2 <= t2


def _pool_sizes(n: int, m: int, total: int) -> np.ndarray:
    """`scgp_robust.hypotheses.progressive_pool_sizes` in plain Python (the same numbers).

    The schedule has a few dozen entries: scalar arithmetic is cheaper than
    a chain of numpy calls on arrays that small.
    """
    start = min(n, max(2 * m, 8))
    half = max(1, total // 2)
    if n > start:
        if half > 1:
            step = 1.0 / (half - 1)
            fracs = [(i * step) ** 2 for i in range(half - 1)] + [1.0]
        else:
            fracs = [0.0]
        ratio = n / start
        head = [min(max(math.ceil(start * ratio**f), m), n) for f in fracs[:total]]
    else:
        head = [min(max(start, m), n)] * min(half, total)
    return np.array(head + [n] * (total - len(head)), dtype=np.int64)


def _distinct_in_pools(rng: np.random.Generator, pools: np.ndarray, m: int) -> np.ndarray:
    """Row ``i``: ``m`` distinct indices drawn uniformly from ``0 .. pools[i] - 1``.

    Sequential draws without replacement: the ``k``-th index is drawn from
    ``pools - k`` values and shifted past the ones already taken (in
    ascending order), so no row is wasted on a repeat even in the tiny
    first pools of progressive sampling.
    """
    rows = pools.shape[0]
    u = rng.random((rows, m))
    u *= pools[:, None] - np.arange(m)
    idx = u.astype(np.int64)
    for k in range(1, m):
        x = idx[:, k]
        taken = idx[:, :1] if k == 1 else np.sort(idx[:, :k], axis=1)
        if k < 3:
            for j in range(k):
                x += x >= taken[:, j]
        else:
            # The shifts past sorted distinct t_0 < t_1 < ... in one step: the
            # result is x + #{j : t_j - j <= x} (t_j - j is non-decreasing).
            x += np.count_nonzero(taken - _ARANGE[:k] <= x[:, None], axis=1)
    return idx


_ARANGE = np.arange(64)


def _local_optimize(
    lm: _LeanModel,
    pts: _Points,
    cand: _Best,
    t2: float,
    rng: np.random.Generator,
    inner: int | None = None,
    consensus: Callable[[np.ndarray, float], float] = _consensus,
) -> _Best:
    """Grow a new best candidate to the consensus the data support (LO-RANSAC's inner loop).

    SCGP's selection (or a minimal-sample hypothesis) is a seed, not the
    answer: fits on random subsets of its inliers are taken through a
    shrinking threshold (``_LO_WIDENING`` times the threshold down to the
    threshold) and refit/reselected, so that a seed lying on a compact part
    of the structure, or a tight threshold that hides half of it, can still
    reach the whole. Each result is kept when its kernel consensus is larger.
    ``inner`` fits are made: the first on every inlier, the rest on random
    subsets.
    """
    if inner is None:
        inner = _LO_INNER if lm.lo_inner is None else lm.lo_inner
    best = cand
    inl = np.flatnonzero(cand.r2 <= t2)
    k = lm.fit_size
    if inl.shape[0] <= k:
        return best
    sub = min(inl.shape[0] - 1, max(2 * k, inl.shape[0] // 2), _LO_SAMPLE_FACTOR * k)
    for it in range(inner):
        if it == 0:
            mask = cand.r2 <= t2
        else:
            mask = np.zeros(pts.n, dtype=bool)
            mask[rng.choice(inl, size=sub, replace=False)] = True
        params = lm.fit(pts, mask)
        if params is None:
            continue
        r2 = lm.sq(params, pts)
        for widen in _LO_WIDENING:
            mask = r2 <= t2 * (widen * widen)
            if np.count_nonzero(mask) < k:
                break
            new = lm.fit(pts, mask)
            if new is None:
                break
            params, r2 = new, lm.sq(new, pts)
        params, r2, _ = _refit_reselect(lm, pts, params, t2, r2)
        score = consensus(r2, t2)
        if score > best.score:
            best = _Best(score, params, r2)
    return best


def _truncated_scale(q: float, radial: bool) -> float:
    """Noise scale (over the threshold) whose errors, truncated at the threshold, have median ``q``.

    ``q`` is the inliers' median residual over the threshold. Residuals are
    2-D norms (Rayleigh) for the maps and 1-D distances (half-normal) for F.
    Bisection on the log scale; large when ``q`` nears the median of a law
    flat up to the threshold (no scale visible below it).
    """
    if radial:

        def cdf(r: float) -> float:
            return -math.expm1(-0.5 * r * r)

    else:

        def cdf(r: float) -> float:
            return math.erf(r * _SQRT_HALF)

    lo, hi = 1e-3, 1e3
    for _ in range(60):
        s = math.sqrt(lo * hi)
        if cdf(q / s) > 0.5 * cdf(1.0 / s):
            lo = s
        else:
            hi = s
    return math.sqrt(lo * hi)


_SQRT_HALF = math.sqrt(0.5)


def _polish(lm: _LeanModel, pts: _Points, cand: _Best, t2: float) -> _Best:
    """Reweighted least squares of the winner under Tukey's biweight (a final refinement).

    The objective is ``Σ (1 - r²/d²)³₊``, maximized by IRLS: the weights
    ``(1 - r²/d²)²₊`` are divided by each point's frozen algebraic scale, so
    that every step is a weighted linear fit of the geometric error. Like
    MAGSAC's σ-consensus, the matches near the threshold get a little
    weight instead of all or nothing. The width ``d`` is Tukey's 4.685 noise
    scales, the scale estimated from the inliers' median residual allowing
    for their truncation at the threshold (`_truncated_scale`), within
    ``[_POLISH_DOMAIN_MIN, _POLISH_DOMAIN_MAX]`` thresholds: a tight
    threshold (1 px on matches whose noise is about that) hides half the
    inliers, a loose one admits near outliers, and the data say which.
    Each step is kept only while the objective grows; the inliers are then
    reselected at the threshold.
    """
    d = _polish_width(lm, cand.r2, t2)
    dom2 = d * d

    def objective(r2: np.ndarray) -> float:
        q = 1.0 - r2 * (1.0 / dom2)
        np.maximum(q, 0.0, out=q)
        return float((q * q * q).sum())

    params, r2 = cand.params, cand.r2
    best_obj = objective(r2)
    best = (params, r2)
    for _ in range(_POLISH_STEPS):
        dom = r2 <= dom2
        if np.count_nonzero(dom) < lm.fit_size + 1:
            break
        w = 1.0 - r2[dom] * (1.0 / dom2)
        w *= w
        scale = lm.alg_scale(params, pts, dom)
        if not scale.min() > 0:
            break
        w /= scale
        new = lm.fit(pts, dom, w)
        if new is None:
            break
        r2 = lm.sq(new, pts)
        obj = objective(r2)
        if not obj > best_obj:
            break
        rel = (obj - best_obj) / best_obj
        best_obj, best, params = obj, (new, r2), new
        if rel < 1e-4:
            break
    if best[0] is cand.params:
        return cand
    return _Best(_consensus(best[1], t2), best[0], best[1])


def _polish_width(lm: _LeanModel, r2: np.ndarray, t2: float) -> float:
    """Where the polish's biweight reaches zero (`_polish`), from squared residuals ``r2``.

    Tukey's 4.685 noise scales, the scale from the inliers' median residual
    allowing for their truncation at the threshold, within
    ``[_POLISH_DOMAIN_MIN, _POLISH_DOMAIN_MAX]`` thresholds (the largest
    with fewer than 5 inliers).
    """
    t = math.sqrt(t2)
    sigma = _inlier_scale(lm, r2, t2)
    if sigma is None:
        return _POLISH_DOMAIN_MAX * t
    return min(max(_POLISH_TUKEY * sigma, _POLISH_DOMAIN_MIN * t), _POLISH_DOMAIN_MAX * t)


def _inlier_scale(lm: _LeanModel, r2: np.ndarray, t2: float) -> float | None:
    """Noise scale of the inliers, from their median residual allowing for the truncation at ``t``.

    None with fewer than 5 inliers.
    """
    inl = r2[r2 <= t2]
    if inl.shape[0] < 5:
        return None
    # The upper median, as the compiled port takes it.
    med = math.sqrt(float(np.partition(inl, inl.shape[0] // 2)[inl.shape[0] // 2]))
    t = math.sqrt(t2)
    return t * _truncated_scale(med / t, radial=lm.name not in _EPIPOLAR)


def _fundamental_polish(lm: _LeanModel, pts: _Points, best: _Best, t2: float) -> _Best:
    """F's last step: `refine_fundamental` on the rank-2 manifold, at the polish's width.

    The reweighted 8-point polish (`_polish`) often cannot lower the robust
    Sampson cost at all; Levenberg-Marquardt on a minimal parametrization
    can, and leaves out a match that holds F only by its own leverage.
    kusvod2 (5 seeds, compiled loop): median error 0.92 / 0.91 / 1.14 px
    -> 0.85 / 0.74 / 0.93 px at 0.75 / 1.5 / 3 px, failures 0.100 / 0.100
    / 0.125 -> 0.100 / 0.075 / 0.100. The mask follows the polished F
    unless it keeps fewer than the 8-point fit's points (`_adopt`).
    """
    c = _polish_width(lm, best.r2, t2)
    F = refine_fundamental(
        best.params, pts.data[:, 0:2], pts.data[:, 2:4], c,
        iterations=_F_POLISH_STEPS, tol=_F_POLISH_TOL,
    )
    return best if F is None else _adopt(best, F, lm.sq(F, pts), t2, lm.fit_size)


def _adopt(best: _Best, params: np.ndarray, r2: np.ndarray, t2: float, least: int) -> _Best:
    """A final polished model, unless it keeps fewer than ``least`` inliers (then ``best``)."""
    if np.count_nonzero(r2 <= t2) < least:
        return best
    return _Best(_consensus(r2, t2), params, r2)


def _noise_scale(r2: np.ndarray, t2: float, radial: bool) -> float | None:
    """Noise scale of the inliers of a model (`models._linalg.mixture_noise`).

    The residuals within ``_NOISE_WINDOW`` thresholds, Gaussian inliers and
    uniform outliers (``radial``: 2-D residuals). Unlike a quantile of the
    inliers it is not capped by the threshold. None with fewer than 8
    residuals in the window.
    """
    fit = mixture_noise(r2, t2 * _NOISE_WINDOW * _NOISE_WINDOW, radial, 0.25 * t2, _NOISE_EM_STEPS)
    return None if fit is None else fit[0]


def _widening(lm: _LeanModel, r2: np.ndarray, t2: float) -> float:
    """How many thresholds the final search looks out to (1: not widened)."""
    if lm.name not in _EPIPOLAR:
        return _WIDEN_MAPS
    sigma = _noise_scale(r2, t2, radial=False)
    if sigma is None:
        return 1.0
    return min(_WIDEN_SIGMAS * sigma / math.sqrt(t2), _WIDEN_F_MAX)


def _widen(
    lm: _LeanModel, pts: _Points, best: _Best, t2: float, rng: np.random.Generator
) -> _Best:
    """Local optimization of the polished winner at a widened threshold, then its polish there.

    A tight threshold (1 px on matches whose noise is about that) splits
    the inliers into a core the winner fits and a shoulder it does not, and
    the consensus at the threshold then prefers a model of a compact part
    of the scene (a few pixels off elsewhere) to the one explaining every
    match within a few noise scales. The widened comparison is only a
    search: the mask stays at the caller's threshold, and so does the
    returned score.
    """
    k = _widening(lm, best.r2, t2)
    if not k > 1.0:
        return best
    wide2 = t2 * k * k
    seed = _Best(_consensus(best.r2, wide2), best.params, best.r2)
    grown = _local_optimize(lm, pts, seed, wide2, rng, _WIDEN_INNER.get(lm.name, 1))
    if not grown.score > seed.score:
        return best
    out = _polish(lm, pts, grown, wide2)
    # A search near the winner, not a jump to another structure (a shifted
    # copy of the inliers within the widened threshold, as in OpenCV's
    # EstimateAffine2D.testNPoints): the result keeps at least half of the
    # winner's support at the threshold, `_refit_reselect`'s rule.
    if np.count_nonzero(out.r2 <= t2) < np.count_nonzero(best.r2 <= t2) // 2:
        return best
    score = _consensus(out.r2, t2)
    if (
        lm.name in _PLANE_MAPS
        and not score > best.score
        and not _map_loglik(out.r2, pts, t2) > _map_loglik(best.r2, pts, t2)
    ):
        return best
    return _Best(score, out.params, out.r2)


def _map_loglik(r2: np.ndarray, pts: _Points, t2: float) -> float:
    """MLESAC's log-likelihood of a map's squared transfer errors ``r2`` (`mixture_loglik`).

    Gaussian inliers of the scale EM fits, outliers uniform over the
    destination points' bounding box; over every k-th match above
    ``_LOGLIK_POINTS`` of them; -inf without a fit.
    """
    ext = pts.data[:, 2:4].max(axis=0) - pts.data[:, 2:4].min(axis=0)
    step = -(-r2.shape[0] // _LOGLIK_POINTS)
    ll = mixture_loglik(
        r2[::step], float(ext[0] * ext[1]) / math.pi, True, 0.25 * t2, _LOGLIK_EM_STEPS
    )
    return -math.inf if ll is None else ll


def _essential_search(pts: _Points, best: _Best, t2: float, rng: np.random.Generator) -> _Best:
    """The essential matrix's final five-point search and polish on the manifold.

    The loop's refits are linear 8-point fits projected to the manifold; on
    a few dozen noisy matches they stop at imprecise models.
    `local_five_point` draws five-point models of the winner's inliers and
    polishes the best by Levenberg-Marquardt on Tukey-weighted Sampson
    distances. The mask follows the polished E, unless it keeps fewer than
    five points (then the winner stands).
    """
    x1, x2 = pts.data[:, 0:2], pts.data[:, 2:4]
    E = local_five_point(best.params, x1, x2, math.sqrt(t2), rng, **_E_SEARCH)
    return _adopt(best, E, _f_sq(E, pts), t2, 5)


def _thin(rows: np.ndarray) -> bool:
    """Whether matches ``rows`` (``(k, 4)``) lie almost on one line in either image.

    The scatter eigenvalue ratio against ``_LINE_RATIO``, in closed form
    (this runs on every winner).
    """
    if rows.shape[0] < 2:
        return False
    d = rows - rows.mean(axis=0)
    g = np.einsum("ki,kj->ij", d, d)
    for i in (0, 2):
        a, b, c = float(g[i, i]), float(g[i, i + 1]), float(g[i + 1, i + 1])
        mean, dev = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
        if not mean + dev > 0 or mean - dev < _LINE_RATIO * (mean + dev):
            return True
    return False


def _complete_line(
    lm: _LeanModel, pts: _Points, best: _Best, t2: float, rng: np.random.Generator
) -> _Best:
    """Complete a near-collinear winner with each point off its line (degeneracy-aware search).

    A map fitted to matches that lie almost on one line is pinned down
    along the line and guessed everywhere else, and a uniform minimal
    sample rarely pairs the line with the few matches off it (OpenCV's
    ``EKcase``: nine inliers on a line, the tenth far away, 16 of the 23751
    four-samples give the model). When the winner's inliers are that thin
    in either image (scatter eigenvalue ratio below ``_LINE_RATIO``), every
    spread subset of ``m - 1`` of them (up to ``_LINE_SPREAD`` points along
    the line) is completed by each other match in turn (at most
    ``_LINE_OTHERS`` of them), as DEGENSAC completes a planar F with two
    points off the plane; the strongest completions are grown like any
    candidate and replace the winner only when their consensus is larger
    (then polished and widened as the winner was).
    """
    if lm.name not in _LINE_MODELS:
        return best
    m = lm.min_samples
    inl = np.flatnonzero(best.r2 <= t2)
    out = np.flatnonzero(best.r2 > t2)
    if inl.shape[0] < m or out.shape[0] == 0:
        return best
    if not _thin(pts.data[inl]):
        return best
    # Ordered along the line of the thinner image.
    axis_of = None
    for img in (0, 2):
        xy = pts.data[inl, img : img + 2]
        ev, vec = np.linalg.eigh(np.cov(xy.T))
        if axis_of is None or ev[0] < _LINE_RATIO * ev[1]:
            axis_of = xy @ vec[:, 1]
    along = inl[np.argsort(axis_of, kind="stable")]
    pick = np.unique(np.round(np.linspace(0, along.shape[0] - 1, _LINE_SPREAD)).astype(np.int64))
    subsets = np.array(list(itertools.combinations(along[pick], m - 1)), dtype=np.int64)
    if out.shape[0] > _LINE_OTHERS:
        out = np.sort(rng.choice(out, size=_LINE_OTHERS, replace=False))
    samples = np.concatenate(
        [np.repeat(subsets, out.shape[0], axis=0), np.tile(out, subsets.shape[0])[:, None]], axis=1
    )
    hyps = lm.minimal(np.ascontiguousarray(pts.cols[:, samples]))
    if hyps.shape[0] == 0:
        return best
    R = lm.score_sq(hyps, pts)
    grown = best
    inv_w2 = 1.0 / (t2 * _SCORE_WIDTH**2)
    raw = np.maximum(1.0 - R * inv_w2, 0.0).sum(axis=1)
    # LO-RANSAC's rule, as in the loop: only a completion whose raw
    # consensus beats the winner's is worth growing.
    bar = float(np.maximum(1.0 - best.r2 * inv_w2, 0.0).sum())
    top = np.argsort(-raw, kind="stable")[:_LINE_GROWN]
    for k in top[raw[top] > bar]:
        params, r2, _ = _refit_reselect(lm, pts, hyps[k], t2)
        score = _consensus(r2, t2)
        if score > grown.score:
            grown = _local_optimize(lm, pts, _Best(score, params, r2), t2, rng)
    if grown is best:
        return best
    return _widen(lm, pts, _polish(lm, pts, grown, t2), t2, rng)


def _h_prediction_rows(h: np.ndarray, pts: _Points, idx: np.ndarray) -> np.ndarray:
    """Jacobians ``(k, 2, 9)`` of the mapped points ``H(x)`` of matches ``idx`` in H's entries."""
    x = pts.sh[:, idx]
    q = h.reshape(3, 3) @ x
    inv_w = 1.0 / q[2]
    J = np.zeros((idx.shape[0], 2, 9))
    xw = (x * inv_w).T
    J[:, 0, 0:3] = xw
    J[:, 1, 3:6] = xw
    J[:, 0, 6:9] = -(q[0] * inv_w)[:, None] * xw
    J[:, 1, 6:9] = -(q[1] * inv_w)[:, None] * xw
    return J


def _complete_uncertain(
    lm: _LeanModel, pts: _Points, best: _Best, t2: float, rng: np.random.Generator
) -> _Best:
    """Retry the matches where the winning homography only extrapolates.

    Inliers bunched in part of the image (a band of matches, with one or
    two elsewhere) pin a homography down there and leave it loose
    everywhere else: a true match far from them can sit 10 px off the
    winner while the winner's own uncertainty there is as large, so its
    residual says nothing against it. No resampling reaches it, since local
    optimization only draws from the inliers. The uncertainty is the
    first-order one of a least-squares fit to the inliers: the covariance
    of ``H``'s entries is ``σ² (JᵀJ)⁺`` (``J`` the Jacobian of the inliers'
    mapped points, ``σ`` their noise scale, `_inlier_scale`; the
    pseudo-inverse without ``H``'s own direction, which changes no mapped
    point, is ``(JᵀJ + ĥĥᵀ)⁻¹`` on the rest), and the prediction's variance
    at a match is its own Jacobian through it (Hartley and Zisserman,
    ch. 5). Matches outside the threshold where that deviation exceeds
    the noise scale (extrapolation) and within ``_UNCERTAIN_SDS`` of them
    (at most ``_UNCERTAIN_TRIED``, least surprising first) are each added
    to the inliers and refitted; a refit that explains its match replaces
    the winner only when its consensus is larger than the winner's and than
    that of the winner's own inliers refitted at the threshold, then is
    grown, polished and widened as the winner was. ExtremeZoom at 1 px:
    the band's 13 matches, 3.7 px from the annotation, against 14 with the
    far match, 1.06 px.
    """
    if lm.name != "homography":
        return best
    inl = np.flatnonzero(best.r2 <= t2)
    out = np.flatnonzero((best.r2 > t2) & np.isfinite(best.r2))
    sigma = _inlier_scale(lm, best.r2, t2)
    if out.shape[0] == 0 or inl.shape[0] <= lm.fit_size or sigma is None:
        return best
    h = best.params
    Ji = _h_prediction_rows(h, pts, inl).reshape(-1, 9)
    hn = h * (1.0 / math.sqrt(float(h @ h)))
    try:
        L = np.linalg.cholesky(Ji.T @ Ji + np.outer(hn, hn))
    except np.linalg.LinAlgError:
        return best
    Jo = _h_prediction_rows(h, pts, out).reshape(-1, 9)
    # Variance over σ² of each mapped point: |L⁻¹ Jᵀ|² summed over its two rows.
    Z = np.linalg.solve(L, Jo.T)
    sd = sigma * np.sqrt((Z * Z).sum(axis=0).reshape(-1, 2).sum(axis=1))
    excess = np.sqrt(best.r2[out]) - math.sqrt(t2)
    # Only where the prediction is less certain than a measurement
    # (extrapolation): inside the inliers' span a match just past the
    # threshold is noise, not a model that could not reach it.
    near = np.flatnonzero((sd > sigma) & (excess <= _UNCERTAIN_SDS * sd))
    if near.shape[0] == 0:
        return best
    near = near[np.argsort(excess[near] / sd[near], kind="stable")][:_UNCERTAIN_TRIED]
    # A candidate must also beat the winner's own inliers refitted at the
    # threshold: after the widened search the winner's consensus there is
    # not the most its inliers give, and beating it says nothing of the match.
    base_r2 = _refit_reselect(lm, pts, best.params, t2, best.r2)[1]
    to_beat = max(best.score, _consensus(base_r2, t2))
    grown = best
    for j in out[near]:
        mask = best.r2 <= t2
        mask[j] = True
        params = lm.fit(pts, mask)
        if params is None:
            continue
        r2 = lm.sq(params, pts)
        if not r2[j] <= t2:
            continue  # only a refit that explains the match is worth growing
        params, r2, _ = _refit_reselect(lm, pts, params, t2, r2)
        score = _consensus(r2, t2)
        if score > to_beat:
            grown = _local_optimize(lm, pts, _Best(score, params, r2), t2, rng)
            to_beat = grown.score
    if grown is best:
        return best
    return _widen(lm, pts, _polish(lm, pts, grown, t2), t2, rng)


def _samples_needed(count: int, n: int, m: int, log_miss: float, validity: float = 1.0) -> float:
    """RANSAC's bound: samples for ``1 - exp(log_miss)`` confidence of one all-inlier sample.

    ``validity`` is the share of all-inlier samples that give a hypothesis
    (`_inlier_validity`).
    """
    if count <= 0:
        return math.inf
    eps = min(count / n, 1.0)
    p = eps**m * validity
    if p >= 1.0:
        return 1.0
    if p <= 0.0:
        return math.inf
    return log_miss / math.log1p(-p)


def _inlier_validity(lm: _LeanModel, pts: _Points, r2: np.ndarray, t2: float) -> float:
    """Share of minimal samples of the inliers that give a hypothesis (at least 1 / 64).

    RANSAC's bound counts a draw of inliers only as a chance to find the
    model; a sample of true inliers can still fail the minimal solver's
    tests (duplicated matches, inliers bunched on a band, where the
    orientation test fails on noise). ``_VALIDITY_SAMPLES`` (64) samples of
    the inliers, from a generator of their own seeded by the inlier count
    (the loop's stream is not touched).
    """
    inl = np.flatnonzero(r2 <= t2)
    m = lm.min_samples
    if inl.shape[0] < m or _VALIDITY_SAMPLES <= 0:
        return 1.0
    local = np.random.default_rng(inl.shape[0])
    idx = inl[_distinct_in_pools(local, np.full(_VALIDITY_SAMPLES, inl.shape[0]), m)]
    given = lm.minimal(pts.cols[:, idx]).shape[0]
    return max(given, 1) / _VALIDITY_SAMPLES


def _parallax_fundamental(
    pts: _Points, spec: _Points, cand: _Best, t2: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray] | None:
    """Fundamental matrices by plane and parallax when one plane explains most of F's inliers.

    A dominant plane makes F degenerate: any F through that plane's
    homography agrees with every planar match, and a 7-point sample with
    five or more coplanar points gives such a wrong F (DEGENSAC, Chum et al.
    2005). A homography is fitted to F's inliers; if it explains most of
    them, ``F = [e']ₓ H`` is formed with the epipole ``e'`` from pairs of
    matches off the plane (the intersection of the lines ``H x × x'``).
    Returns the candidates and the mask of the matches on the plane, or
    None. Every F through the plane fits the planar matches, so they say
    nothing about which F is right: the caller compares candidates by their
    consensus off the plane.
    """
    hm = _LEAN_MODELS["homography"]
    fmask = cand.r2 <= t2
    idx = np.flatnonzero(fmask)
    n_in = idx.shape[0]
    if n_in < 8:
        return None
    # Homographies from 4-samples of F's inliers (in the common working frame).
    rows = min(_PARALLAX_H_SAMPLES, 4 * n_in)
    samp = idx[_distinct_in_pools(rng, np.full(rows, n_in), 4)]
    H = _h_minimal(pts.cols[:, samp])
    if H.shape[0] == 0:
        return None
    th2 = t2 * 4.0  # a homography only approximates a near-planar structure
    R = _h_score_sq(H, _subset_points(pts, fmask))
    counts = np.count_nonzero(R <= th2, axis=1)
    k = int(np.argmax(counts))
    if counts[k] < _PARALLAX_PLANE_SHARE * n_in:
        return None
    h, r2h, _ = _refit_reselect(hm, pts, H[k], th2)
    on_plane = r2h <= th2
    if np.count_nonzero(on_plane & fmask) < _PARALLAX_PLANE_SHARE * n_in:
        return None
    off = np.flatnonzero(~on_plane)
    if off.shape[0] < 2:
        return None
    rows = min(_PARALLAX_PAIRS, off.shape[0] * (off.shape[0] - 1) // 2)
    pairs = off[_distinct_in_pools(rng, np.full(rows, off.shape[0]), 2)]
    Hm = h.reshape(3, 3)
    x = pts.sh[:, pairs]  # (3, P, 2)
    xp = pts.dh[:, pairs]
    hx = np.einsum("ij,jpk->ipk", Hm, x)
    lines = np.cross(hx, xp, axis=0)  # (3, P, 2)
    e = np.cross(lines[:, :, 0], lines[:, :, 1], axis=0)  # (3, P) epipoles
    nrm = np.sqrt(np.einsum("ip,ip->p", e, e))
    ok = nrm > 0
    if not ok.any():
        return None
    e = e[:, ok] / nrm[ok]
    P = e.shape[1]
    ex = np.zeros((P, 3, 3))
    ex[:, 0, 1], ex[:, 0, 2] = -e[2], e[1]
    ex[:, 1, 0], ex[:, 1, 2] = e[2], -e[0]
    ex[:, 2, 0], ex[:, 2, 1] = -e[1], e[0]
    F = (ex @ Hm).reshape(P, 9)
    F /= np.sqrt(np.einsum("ij,ij->i", F, F))[:, None]
    return F[np.isfinite(F).all(axis=1)], on_plane


def _subset_points(pts: _Points, mask: np.ndarray) -> _Points:
    """The selected correspondences as their own `_Points` (or the model's own container)."""
    return type(pts)(pts.data[mask])


def _draw(
    lm: _LeanModel,
    spec: _Points,
    rows: int,
    rng: np.random.Generator,
    pools: np.ndarray | None,
    order: np.ndarray | None,
    guide_cdf: np.ndarray | None = None,
) -> np.ndarray:
    """Hypotheses from ``rows`` minimal samples: uniform, progressive along ``order``, or
    with every ``1 / _GUIDED_SHARE``-th sample drawn from ``guide_cdf`` (SCGP's indicator)."""
    m = lm.min_samples
    if pools is not None and order is not None:
        idx = order[_distinct_in_pools(rng, pools[:rows], m)]
    else:
        idx = _distinct_in_pools(rng, np.full(rows, spec.n), m)
        if guide_cdf is not None:
            g = np.arange(0, rows, _GUIDE_EVERY)
            pick = np.searchsorted(guide_cdf, rng.random((g.shape[0], m)) * guide_cdf[-1], "right")
            np.minimum(pick, spec.n - 1, out=pick)
            srt = np.sort(pick, axis=1)
            # Rows that picked a point twice keep their uniform sample.
            ok = np.all(srt[:, 1:] != srt[:, :-1], axis=1)
            idx[g[ok]] = pick[ok]
    return lm.minimal(spec.cols[:, idx])


def _guide(v: np.ndarray) -> np.ndarray:
    """Cumulative sampling weights from SCGP's point indicator (a tenth spread uniformly)."""
    vp = np.maximum(v, 0.0)
    total = float(vp.sum())
    n = v.shape[0]
    p = vp * (0.9 / total) + 0.1 / n if total > 0 else np.full(n, 1.0 / n)
    return np.cumsum(p)


# Bytes per (hypothesis, point) entry of an affinity block: the float32
# kernel row and the float64 residual temporaries of a model's own residuals.
_BYTES_PER_ENTRY = 24


def _kernel_rows(R: np.ndarray, gain: np.float32, t2: float, kernel: str) -> np.ndarray:
    """The affinity kernel of squared residuals ``R`` (float32, in place where possible).

    ``"gaussian"``: ``exp(-2 r² / t²)`` (width half the threshold; ``gain``
    is ``-2 / t²`` as float32); ``"binary"``: ``r <= t``; ``"quadratic"``:
    ``max(0, 1 - r² / t²)``. As `scgp_robust.affinity.kernel_values`.
    """
    if kernel == "gaussian":
        R *= gain
        np.exp(R, out=R)
        return R
    if kernel == "binary":
        return (R <= _F32(t2)).astype(_F32)
    R *= _F32(-1.0 / t2)
    R += _F32(1.0)
    np.maximum(R, _F32(0.0), out=R)
    return R


def _kernel_score(r2: np.ndarray, t2: float, kernel: str) -> float:
    """Sum over the points of the kernel of their (float64, squared) residuals."""
    if kernel == "binary":
        return float(np.count_nonzero(r2 <= t2))
    if kernel == "quadratic":
        q = 1.0 - r2 * (1.0 / t2)
        return float(np.maximum(q, 0.0, out=q).sum())
    return float(np.exp(r2 * (-2.0 / t2)).sum())


def _chance(support: np.ndarray, n_spec: int, dc_offset: str | bool) -> np.float32:
    """The chance level of consistency from the first round's row sums (`affinity.chance_level`).

    ``"median"`` (and True): the median over hypotheses of each one's mean
    affinity; ``"mean"``: the mean over every entry; False: none.
    """
    if dc_offset is False or dc_offset is None:
        return _F32(0.0)
    k = support.shape[0]
    if dc_offset == "mean":
        return _F32(float(support.sum(dtype=np.float64)) / (k * n_spec))
    srt = np.sort(support)
    return _F32((0.5 / n_spec) * (float(srt[(k - 1) // 2]) + float(srt[k // 2])))


def _exact_selection(A: np.ndarray, u: np.ndarray, v: np.ndarray, mode: str | int) -> np.ndarray:
    """SCGP's column selection of the affinity ``A`` from its singular pair, exactly.

    ``"optimal"``: the best joint prefix of ``[u; v]`` (or of its negation)
    by the exact objective; an integer ``k``: the ``k`` columns of largest
    indicator and their best rows (`scgp_robust.spectral.scgp_rectangular`'s
    discretizations, on the pair the loop computed).
    """
    if mode == "optimal":
        return _optimal_columns(A, u, v)
    from .spectral import _rect_select

    k = min(int(mode), A.shape[1])
    _, cols, score = _rect_select(A, u, v, k)
    _, cols_neg, score_neg = _rect_select(A, -u, -v, k)
    return cols_neg if score_neg > score else cols


def _optimal_columns(A: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Columns of the prefix (or suffix) of the joint order of ``[u; v]`` of greatest consensus.

    The exact objective ``2 aᵀ A b / (|a| + |b|)`` of every prefix in one
    pass: entry ``A[i, j]`` joins a prefix at the later of its row's and its
    column's positions (a suffix at the earlier), so the numerators are two
    weighted bincounts and their cumulative sums; no loop over the prefixes.
    The largest set among ties, as `_spectral_selection`.
    """
    M, S = A.shape
    total = M + S
    order = np.argsort(-np.concatenate([u, v]), kind="stable")
    pos = np.empty(total, dtype=np.int64)
    pos[order] = np.arange(total)
    pr, pc = pos[:M], pos[M:]
    weights = A.ravel().astype(np.float64)
    sizes = np.arange(1, total + 1, dtype=np.float64)
    late = np.maximum.outer(pr, pc).ravel()
    pre = np.cumsum(np.bincount(late, weights=weights, minlength=total)) / sizes
    early = (total - 1) - np.minimum.outer(pr, pc).ravel()
    suf = np.cumsum(np.bincount(early, weights=weights, minlength=total)) / sizes
    k_pre = int(total - 1 - np.argmax(pre[::-1]))
    k_suf = int(total - 1 - np.argmax(suf[::-1]))
    if suf[k_suf] > pre[k_pre]:
        return pc >= total - 1 - k_suf
    return pc <= k_pre


def _finish(
    lm: _LeanModel,
    best: _Best,
    mask: np.ndarray,
    frame: tuple[Any, ...],
    t2: float,
    kernel: str,
    stats: _LoopStats | None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """The answer in the caller's units and its inliers (None without ``min_samples`` of them)."""
    if np.count_nonzero(mask) < lm.min_samples:
        return None, np.zeros(mask.shape[0], dtype=bool)
    out = _pixels(lm, best.params, frame)
    if out is None:
        return None, np.zeros(mask.shape[0], dtype=bool)
    if stats is not None:
        stats.score = _kernel_score(best.r2, t2, kernel)
    return out, mask


@dataclass(frozen=True)
class LoopOptions:
    """The knobs of the loop that `scgp_robust.engine.fit_model` exposes (defaults: the adapters').

    Attributes
    ----------
    max_spectral_points : int
        Size of the seeded subsample the spectral step sees.
    kernel : {"gaussian", "binary", "quadratic"}
        The affinity kernel (`_kernel_rows`).
    dc_offset : {"median", "mean", True, False}
        Removal of the chance level of consistency (`_chance`).
    discretization : {"optimal", "fast"} or int
        How the singular pair becomes SCGP's selection.
    refine : bool
        False: the paper's SCGP, the least-squares fit of the spectral
        selection with that selection as the inliers (no reselection, local
        optimization or polish).
    max_rounds : int or None
        Spectral passes at most (None: until the confidence bound is met).
    schedule : dict or None
        Samples per round (``{"first": ..., "stage": ...}``) overriding the
        model's.
    memory_budget : int or None
        Bytes of one block of the indicator over the points outside the
        spectral subsample (None: one block).
    spectral_rows : int
        Hypotheses the spectral step sees (those of greatest consensus).
    draw_limit : callable or None
        The caller's own stopping rule, in place of the confidence bound
        (`scgp_robust.regressor.SCGPRegressor`: RANSACRegressor's
        ``max_trials``, ``max_skips``, ``stop_n_inliers``, ``stop_score``
        and ``stop_probability``, counted per trial by its minimal solver).
        ``draw_limit()`` is called before each round and returns how many
        samples the round may draw; 0 ends the loop. The loop then neither
        stops on RANSAC's bound nor gives up after ``_MAX_EMPTY_DRAWS``
        samples without a hypothesis: the caller's rule decides both.
    indicator_energy : float
        In (0, 1]: the indicator of the points outside the spectral
        subsample uses only the hypotheses carrying this share of ``Σ u²``
        (1: all of them). Below 1 for a model whose residuals are costly
        (the regressor: a prediction over the samples per hypothesis).
    stop_share : float or None
        The loop also ends after a round whose best model holds at least
        this share of the spectral set above chance (None: only the
        confidence bound). For a caller whose own RANSAC over all points
        follows and is sure, at its confidence, to sample any structure at
        least this large (the plane pipeline's seeds, `plane_fit`).
    """

    max_spectral_points: int = _MAX_SPECTRAL_POINTS
    kernel: str = "gaussian"
    dc_offset: str | bool = "median"
    discretization: str | int = "fast"
    refine: bool = True
    max_rounds: int | None = None
    schedule: dict[str, int] | None = None
    memory_budget: int | None = None
    spectral_rows: int = _SPECTRAL_ROWS
    draw_limit: Callable[[], int] | None = None
    indicator_energy: float = 1.0
    stop_share: float | None = None


_DEFAULT_OPTIONS = LoopOptions()


@dataclass
class _LoopStats:
    """What `_lean_scgp` reports beyond ``(params, mask)`` when asked (see its ``stats``).

    Attributes
    ----------
    n_samples : int
        Minimal samples that gave a hypothesis (cv2's iterations; for F,
        every sample drawn).
    indicator : ndarray of shape (N,) or None
        The last spectral pass's column indicator ``v`` (oriented positive,
        largest value 1), over every point; None without a spectral pass.
    ambiguity : float
        Second over first singular value of that pass's affinity, in [0, 1].
    """

    n_samples: int = 0
    indicator: np.ndarray | None = None
    ambiguity: float = 0.0
    #: Spectral passes run.
    n_rounds: int = 0
    #: Kernel consensus of the answer (the sum over all points of the
    #: affinity kernel of its residuals); set by the single-set and generic
    #: models' end of the loop.
    score: float = 0.0


def _record_pass(
    stats: _LoopStats,
    lm: _LeanModel,
    pts: _Points | None,
    spec_idx: np.ndarray | None,
    gain: np.float32,
    u: np.ndarray,
    v: np.ndarray,
    sigma: float,
    G: np.ndarray | None,
    H: np.ndarray,
    chance: np.float32,
    *,
    t2: float = 1.0,
    kernel: str = "gaussian",
    memory_budget: int | None = None,
    ambiguity: float | None = None,
    energy: float = 1.0,
) -> None:
    """Fill ``stats`` from the last spectral pass: ambiguity and the indicator over all points.

    Points outside the spectral subsample get ``v = Aᵀu / σ`` from their
    own kernel affinity to the same hypotheses (chance level removed), the
    formula that gave the others theirs; in column blocks whose affinity
    and its temporaries fit ``memory_budget`` bytes (None: one block).
    ``pts`` is only read for those points (None when the pass saw them all).
    With ``energy`` below 1 only the hypotheses carrying that share of
    ``Σ u²`` are used for those points (the rest change them by little,
    and each costs its residuals over them).
    """
    stats.ambiguity = _ambiguity(G, u) if ambiguity is None else ambiguity
    if spec_idx is None:
        full = v.copy()
    else:
        assert pts is not None
        full = np.empty(pts.n)
        full[spec_idx] = v
        rest = np.ones(pts.n, dtype=bool)
        rest[spec_idx] = False
        if energy < 1.0:
            order = np.argsort(-np.abs(u), kind="stable")
            cum = np.cumsum(u[order] ** 2)
            keep = np.sort(order[: int(np.searchsorted(cum, energy * cum[-1])) + 1])
            H, u = H[keep], u[keep]
        # float32 kernel rows plus the float64 temporaries of a model's residuals.
        step = pts.n
        if memory_budget is not None:
            step = max(1, int(memory_budget // (_BYTES_PER_ENTRY * max(1, H.shape[0]))))
        u32 = u.astype(_F32)
        # Blocks of consecutive points, less the subsample's: the indices of
        # all the rest at once would be an int64 array over every point.
        for s0 in range(0, pts.n, step):
            idx = np.flatnonzero(rest[s0 : s0 + step])
            if idx.shape[0] == 0:
                continue
            idx += s0
            A = _kernel_rows(lm.score_sq(H, type(pts)(pts.data[idx])), gain, t2, kernel)
            A -= chance
            vr = (u32 @ A).astype(np.float64)
            if sigma > 0:
                vr *= 1.0 / sigma
            full[idx] = vr
    peak = float(full.max()) if full.shape[0] else 0.0
    if peak > 0:
        full /= peak  # x / x is exactly 1: the peak is 1.0
    stats.indicator = full



_NATIVE_CONSTANTS: dict[tuple[str, int, int], dict[str, Any]] = {}


def _native_config(
    name: str, t2: float, log_miss: float, max_iters: int, schedule: dict[str, int]
) -> dict[str, Any]:
    """The loop's constants, for the compiled port (one source of truth: this module).

    The per-model part is built once (a 30-entry dict cost a few percent of
    an easy problem's time); the call's threshold and budget are added.
    """
    key = (name, schedule["first"], schedule["stage"])
    constants = _NATIVE_CONSTANTS.get(key)
    if constants is None:
        constants = _NATIVE_CONSTANTS[key] = {
            "score_width": _SCORE_WIDTH,
            "degeneracy_tol": _DEGENERACY_TOL,
            "first": schedule["first"],
            "stage": schedule["stage"],
            "spectral_rows": _SPECTRAL_ROWS,
            "max_empty_draws": _MAX_EMPTY_DRAWS,
            "max_refits": _MAX_REFITS,
            "lo_inner": _LO_INNER,
            "lo_sample_factor": _LO_SAMPLE_FACTOR,
            "lo_widening": list(_LO_WIDENING),
            "polish_domain_min": _POLISH_DOMAIN_MIN,
            "polish_domain_max": _POLISH_DOMAIN_MAX,
            "polish_tukey": _POLISH_TUKEY,
            "polish_steps": _POLISH_STEPS,
            "widen_maps": _WIDEN_MAPS,
            "widen_sigmas": _WIDEN_SIGMAS,
            "widen_f_max": _WIDEN_F_MAX,
            "noise_window": _NOISE_WINDOW,
            "loglik_em_steps": _LOGLIK_EM_STEPS,
            "loglik_points": _LOGLIK_POINTS,
            "noise_em_steps": _NOISE_EM_STEPS,
            "widen_inner": _WIDEN_INNER.get(name, 1),
            "hard_share": _HARD_SHARE,
            "round_growth": _ROUND_GROWTH,
            "parallax_h_samples": _PARALLAX_H_SAMPLES,
            "parallax_pairs": _PARALLAX_PAIRS,
            "parallax_plane_share": _PARALLAX_PLANE_SHARE,
            "guide_share": _GUIDED_SHARE,
            "max_draw_factor": _MAX_DRAW_FACTOR,
            "line_ratio": _LINE_RATIO,
            "line_spread": _LINE_SPREAD,
            "line_others": _LINE_OTHERS,
            "line_grown": _LINE_GROWN,
            "uncertain_sds": _UNCERTAIN_SDS,
            "uncertain_tried": _UNCERTAIN_TRIED,
            "validity_samples": _VALIDITY_SAMPLES,
            "f_polish_steps": _F_POLISH_STEPS,
            "f_polish_tol": _F_POLISH_TOL,
        }
    if name == "essential":
        constants.update({f"search_{k}": v for k, v in _E_SEARCH.items()})
    config = dict(constants)
    config["t2"] = t2
    config["log_miss"] = log_miss
    config["max_iters"] = max_iters
    return config


def _prior_order(
    data: np.ndarray, spec_idx: np.ndarray | None, scores: np.ndarray | None
) -> np.ndarray:
    """The spectral set ordered by neighbourhood consistency (plus the scores), best first.

    Computed on the spectral set itself (its neighbourhoods): the ranking
    only orders that set, and on the full input two KD-trees over 10⁴ and
    more points cost several times the rest of the loop.
    """
    sub = data if spec_idx is None else data[spec_idx]
    q = neighbourhood_consistency(sub[:, 0:2], sub[:, 2:4])
    if scores is not None:
        q = q + (scores if spec_idx is None else scores[spec_idx])
    return _spec_order(q, None)


def _spec_order(q: np.ndarray, spec_idx: np.ndarray | None) -> np.ndarray:
    """The spectral set ordered by the quality ``q``, best first.

    ``q`` is over every point and ``spec_idx`` picks the set, or ``q`` is over
    the set itself (``spec_idx=None``).
    """
    return np.argsort(-(q if spec_idx is None else q[spec_idx]), kind="stable")


def _no_model(n: int) -> tuple[None, np.ndarray]:
    """The loop's "no model" result: no parameters, an all-false mask of ``n`` points.

    Built only when returned, not ahead of every call.
    """
    return None, np.zeros(n, dtype=bool)


def _run_native(
    lm: _LeanModel,
    data: np.ndarray,
    spec_idx: np.ndarray | None,
    order: np.ndarray | None,
    rng: np.random.Generator,
    t2: float,
    log_miss: float,
    max_iters: int,
    schedule: dict[str, int],
    frame: tuple[np.ndarray, ...],
    spatial_prior: bool,
    scores: np.ndarray | None,
    stats: _LoopStats | None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """The rest of `_lean_scgp`, compiled (`scgp_robust._native_loop`): same steps and contract."""
    prior = None
    if spatial_prior:

        def prior() -> np.ndarray:
            # The neighbourhood prior, computed only when the loop finds the
            # problem hard (two KD-trees, the costliest step).
            return _prior_order(data, spec_idx, scores)

    config = _native_config(lm.name, t2, log_miss, max_iters, schedule)
    config["last_pass"] = stats is not None
    out = _native_loop.run(lm.name, data, spec_idx, order, rng, prior, config)
    if out is None:
        return _native_result(lm, None, None, 0, None, data, spec_idx, t2, frame, stats)
    params, r2, last, drawn = out
    return _native_result(lm, params, r2, drawn, last, data, spec_idx, t2, frame, stats)


def _native_result(
    lm: _LeanModel,
    params: np.ndarray | None,
    r2: np.ndarray | None,
    drawn: int,
    last: dict[str, Any] | None,
    data: np.ndarray,
    spec_idx: np.ndarray | None,
    t2: float,
    frame: tuple[np.ndarray, ...],
    stats: _LoopStats | None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """The compiled loop's working-frame answer as ``(pixel params or None, mask)``.

    The inliers within ``t2``, too few of them or a non-finite map giving no
    model; ``stats`` (when given) receives the samples drawn and the last
    spectral pass, as in the numpy loop.
    """
    n = data.shape[0]
    _record_native_stats(stats, lm, params, drawn, last, data, spec_idx, t2)
    if params is None:
        return _no_model(n)
    mask = r2 <= t2
    if np.count_nonzero(mask) < lm.min_samples:
        return _no_model(n)
    px = _pixels(lm, params, frame)
    if px is None:
        return _no_model(n)
    return px, mask


def _pixels(lm: _LeanModel, params: np.ndarray, frame: tuple[Any, ...]) -> np.ndarray | None:
    """The working-frame ``params`` in pixels; None when the map fails or is not finite."""
    px = lm.to_pixels(params, frame)
    if px is None or not math.isfinite(float(px.sum())):
        return None
    return px


def _record_native_stats(
    stats: _LoopStats | None,
    lm: _LeanModel,
    params: np.ndarray | None,
    drawn: int,
    last: dict[str, Any] | None,
    data: np.ndarray,
    spec_idx: np.ndarray | None,
    t2: float,
) -> None:
    """The compiled loop's samples and last spectral pass into ``stats`` (None: nothing)."""
    if stats is None:
        return
    if params is None:
        stats.n_samples = 0
        return
    stats.n_samples = int(drawn)
    if last:
        gain = _F32(min(-2.0 / t2, -1e-30))
        pts = None if spec_idx is None else _Points(data)
        _record_pass(
            stats, lm, pts, spec_idx, gain, last["u"], last["v"],
            float(last["sigma"]), last["G"], last["H"], _F32(last["chance"]),
        )


def _lean_scgp(
    lm: _LeanModel,
    data: np.ndarray,
    sums: np.ndarray,
    threshold: float,
    max_iters: int,
    confidence: float,
    scores: np.ndarray | None,
    rng: np.random.Generator,
    spatial_prior: bool,
    least_squares: bool = False,
    *,
    stats: _LoopStats | None = None,
    options: LoopOptions | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """SCGP of one model on correspondences ``data = [a | b]``: ``(pixel params or None, mask)``.

    ``data`` is a private float64 copy (it becomes the working frame in
    place) and ``sums`` its column sums. Rounds of: draw minimal samples
    (progressive along the scores first, uniform afterwards), score every
    hypothesis against every point of the spectral set (Gaussian kernel,
    chance level removed), take the dominant singular pair of the
    strongest hypotheses, select the points of greatest consensus and refit
    them; that seed and the round's strongest hypothesis are refit and
    reselected, and a new best is grown by local optimization. Rounds go on
    until RANSAC's confidence bound on the best inlier share is met (or
    ``max_iters`` samples are drawn), so small and hard sets get the draws
    they need. The winner is polished by reweighted least squares; for F, a
    dominant plane among its inliers triggers plane-and-parallax; a
    homography retries the matches where it only extrapolates.

    ``stats``, when given, receives what an estimator reports beyond the
    model (samples drawn, the last spectral pass's point indicator and its
    ambiguity); computing them draws no random numbers, so the model and
    mask are the same with or without it.
    """
    if lm.frame is not None:
        framed = lm.frame(data, sums, threshold)  # the pose and 3-D models, E
    else:
        framed = _pair_frame(data, sums, threshold, lm.common_scale)
    if framed is None:
        return None, np.zeros(data.shape[0], dtype=bool)
    frame, threshold = framed
    return _lean_scgp_in_frame(
        lm, data, frame, threshold, max_iters, confidence, scores, rng, spatial_prior,
        least_squares, stats=stats, options=options,
    )


def _pair_frame(
    data: np.ndarray, sums: np.ndarray, threshold: float, common_scale: bool
) -> tuple[tuple[np.ndarray, ...], float] | None:
    """The 2-D models' working frame, normalizing ``data`` in place (as `_LeanModel.frame`).

    Each image centred and scaled to unit RMS spread (Hartley's
    normalization of the whole set; one scale for both with
    ``common_scale``). The minimal solvers and least-squares fits then need
    no normalization of their own, and the float32 products lose nothing.
    Residuals scale with the destination scale, and so does the threshold.
    None when every point coincides in one image.
    """
    n = data.shape[0]
    cx, cy, cu, cv = (sums * (1.0 / n)).tolist()
    data -= sums * (1.0 / n)
    sq = np.einsum("ij,ij->j", data, data).tolist()
    ra = math.sqrt((sq[0] + sq[1]) / n)
    rb = math.sqrt((sq[2] + sq[3]) / n)
    if not (ra > 0 and rb > 0):
        return None
    sa, sb = 1.0 / ra, 1.0 / rb
    if common_scale:
        sa = sb = 1.0 / max(ra, rb)
    data *= np.array([sa, sa, sb, sb])
    return _frame_matrices(sa, sb, cx, cy, cu, cv), threshold * sb


def _frame_matrices(
    sa: float, sb: float, cx: float, cy: float, cu: float, cv: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Ta, Tb, Tb⁻¹)`` of `_pair_frame`: image ``k`` maps by ``(p - centre) * scale``."""
    ta = np.array([[sa, 0.0, -sa * cx], [0.0, sa, -sa * cy], [0.0, 0.0, 1.0]])
    tb = np.array([[sb, 0.0, -sb * cu], [0.0, sb, -sb * cv], [0.0, 0.0, 1.0]])
    tb_inv = np.array([[1.0 / sb, 0.0, cu], [0.0, 1.0 / sb, cv], [0.0, 0.0, 1.0]])
    return ta, tb, tb_inv


def _guarded_t2(threshold: float) -> float:
    """The squared working-frame threshold, kept finite and positive.

    A huge threshold (everything is an inlier) must not overflow: t² is
    capped, and the float32 kernel gain kept away from -0 (inf * -0 = NaN
    for points behind the camera, whose kernel must be 0). A threshold far
    below float32 resolution (t² underflowing to 0) means exact fits: t² is
    floored so that the gain -2 / t² stays a finite float32 (an infinite
    gain times a zero residual would be NaN). The compiled `fit_pairs`
    applies the same bounds.
    """
    return min(max(threshold * threshold, 1e-38), 1e300)


def _lean_scgp_in_frame(
    lm: _LeanModel,
    data: np.ndarray,
    frame: tuple[Any, ...],
    threshold: float,
    max_iters: int,
    confidence: float,
    scores: np.ndarray | None,
    rng: np.random.Generator,
    spatial_prior: bool,
    least_squares: bool = False,
    *,
    stats: _LoopStats | None = None,
    options: LoopOptions | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """The loop of `_lean_scgp` on ``data`` already in the working frame ``frame``.

    ``options`` (`LoopOptions`) are the knobs of `scgp_robust.engine.fit_model`;
    None: the adapters' defaults.
    """
    opt = _DEFAULT_OPTIONS if options is None else options
    consensus = _consensus
    if lm.kernel_consensus:

        def consensus(r2: np.ndarray, t2: float) -> float:
            return _kernel_score(r2, t2, opt.kernel)

    n = data.shape[0]
    m = lm.min_samples
    if least_squares:
        # cv2's method 0: the normalized DLT on every point, polished by
        # Levenberg-Marquardt on the reprojection error (the homography model
        # does both).
        from .models.homography import Homography

        model = Homography(residual="reprojection")
        every = np.ones(n, dtype=bool)
        fitted = model.fit(data) if n >= lm.fit_size else None
        if fitted is not None:
            fitted = model.refine(fitted, data)
        out = None if fitted is None else lm.to_pixels(fitted, frame)
        if out is None or not np.all(np.isfinite(out)):
            return _no_model(n)
        return out, every
    spec_idx = None
    if n > opt.max_spectral_points:
        spec_idx = np.sort(rng.choice(n, size=opt.max_spectral_points, replace=False))
    t2 = _guarded_t2(float(threshold))
    gain = _F32(min(-2.0 / t2, -1e-30))
    schedule = opt.schedule or lm.schedule or DEFAULT_SCHEDULE[lm.name]
    log_miss = math.log1p(-confidence) if confidence < 1.0 else -math.inf

    order = _spec_order(scores, spec_idx) if scores is not None else None
    if _native_loop.available(lm.name) and opt is _DEFAULT_OPTIONS:
        return _run_native(
            lm, data, spec_idx, order, rng, t2, log_miss, max_iters, schedule,
            frame, spatial_prior, scores, stats,
        )
    # The numpy loop's working arrays (the compiled one builds its own).
    pts = lm.points(data)
    spec = pts if spec_idx is None else lm.points(data[spec_idx])
    n_spec = spec.n
    first = schedule["first"]
    pools = _pool_sizes(n_spec, m, first) if order is not None else None
    prior_done = not spatial_prior
    A_keep: np.ndarray | None = None
    M_keep = np.empty(0, dtype=_F32)
    H_keep: np.ndarray | None = None
    chance = _F32(0.0)
    best: _Best | None = None
    best_raw = -math.inf
    guide_cdf: np.ndarray | None = None
    # The last spectral pass (u, v, σ, Gram, hypotheses, chance) for `stats`.
    last_pass: tuple[Any, ...] | None = None
    # refine=False (the paper's SCGP): the winner's inliers are its spectral selection.
    best_selection: np.ndarray | None = None
    last_ambiguity: float | None = None
    chance_share = 0.0
    drawn = n_guided = valid = n_rounds = 0
    validity_of: _Best | None = None  # the best whose inlier validity is `validity`
    validity = 1.0
    one_solution = lm.solutions == 1
    max_draws = _MAX_DRAW_FACTOR * max_iters
    size = first
    while valid < max_iters and drawn < max_draws:
        # ``maxIters`` counts the samples that give a hypothesis, as cv2's
        # RANSAC counts only subsets passing its checks: at 1 px on a hard
        # pair, 85 % of uniform samples fail the orientation test.
        rate = valid / drawn if drawn else 1.0
        left = math.ceil((max_iters - valid) / max(rate, 1.0 / _MAX_DRAW_FACTOR))
        size = max(1, min(size, left, max_draws - drawn))
        if opt.draw_limit is not None:
            limit = int(opt.draw_limit())
            if limit <= 0:
                break
            size = min(size, limit)
        new = _draw(lm, spec, size, rng, pools, order, guide_cdf)
        if lm.prefilter is not None and new.shape[0]:
            # Preemptive verification (the model's own: the pose's after the
            # first round, which shows the chance level; the essential
            # matrix's in every round): only hypotheses that hold up on a
            # small subset are scored on the spectral set.
            new = lm.prefilter(new, spec, t2, rng, A_keep is None)
        drawn += size
        if one_solution:
            new = new[: max_iters - valid]
            valid += new.shape[0]
        else:
            valid += size
        if guide_cdf is not None and pools is None:
            n_guided += len(range(0, size, _GUIDE_EVERY))
        pools = order = None  # later rounds are uniform: the bound below assumes it
        if new.shape[0]:
            A_new = lm.score_sq(new, spec)
            if lm.chance_bound and A_keep is None:
                # The share of the points a hypothesis holds by chance (the
                # first round's median): the stopping bound does not count it.
                held = np.sort(np.count_nonzero(A_new <= _F32(t2), axis=1))
                chance_share = float(held[(held.shape[0] - 1) // 2]) / n_spec
            if lm.kernel_consensus:
                # Candidates are compared by the kernel's consensus: the
                # strongest hypothesis and the spectral rows by its row sums.
                A_new = _kernel_rows(A_new, gain, t2, opt.kernel)
                support = msac_rows = A_new.sum(axis=1)
            else:
                # The round's strongest hypothesis by the consensus every
                # candidate is compared with (a narrow kernel's row sum would
                # prefer 9 exact matches to 10 good ones).
                msac = np.maximum(
                    _F32(1.0) - A_new * _F32(1.0 / (t2 * _SCORE_WIDTH**2)), _F32(0.0)
                )
                msac_rows = msac.sum(axis=1)
                A_new = _kernel_rows(A_new, gain, t2, opt.kernel)
                support = A_new.sum(axis=1)
            strongest = new[int(np.argmax(msac_rows))]
            if A_keep is None or H_keep is None:
                # Only the first round shows what agreement by chance looks
                # like: the median over hypotheses of each one's mean affinity.
                chance = _chance(support, n_spec, opt.dc_offset)
                A_keep, H_keep, M_keep = A_new, new, msac_rows
            else:
                A_keep = np.concatenate([A_keep, A_new])
                H_keep = np.concatenate([H_keep, new])
                M_keep = np.concatenate([M_keep, msac_rows])
            rows = opt.spectral_rows
            if A_keep.shape[0] > rows:
                # The spectral step sees the hypotheses of greatest MSAC
                # consensus: the rest sit at the chance level and only dilute
                # the singular pair (the compiled port computes kernel rows
                # only for those that can enter this set).
                top = np.sort(np.argpartition(-M_keep, rows)[:rows])
                A_keep, H_keep, M_keep = A_keep[top], H_keep[top], M_keep[top]
            if A_keep.shape[0] > _GRAM_ROWS:
                # Many rows (the paper's single pass over every hypothesis):
                # the Gram matrix's powers would cost more than the spectral
                # core's iteration on the affinity itself.
                from .spectral import scgp_rectangular

                res = scgp_rectangular(A_keep - chance, discretization=opt.discretization)
                u, v, sigma, G = res.row_indicator, res.col_indicator, res.singular_value, None
                selected = res.col_mask
                last_ambiguity = res.ambiguity
            else:
                u, v, sigma, G = _gram_pair(A_keep - chance)
                if float(u.sum()) + float(v.sum()) < 0:
                    u, v = -u, -v
                if opt.discretization == "fast":
                    selected = _spectral_selection(u, v)
                else:
                    selected = _exact_selection(A_keep - chance, u, v, opt.discretization)
                last_ambiguity = None
            last_pass = (u, v, sigma, G, H_keep, chance)
            n_rounds += 1
            guide_cdf = _guide(v) if _GUIDED_SHARE > 0 else None
            if not opt.refine:
                # The paper's SCGP: a least-squares fit of the spectral
                # selection (or of the points of highest indicator when the
                # selection is too small), no reselection by residual.
                if np.count_nonzero(selected) < lm.fit_size:
                    selected = np.zeros(n_spec, dtype=bool)
                    selected[np.argsort(-v, kind="stable")[: lm.fit_size]] = True
                params = lm.fit(spec, selected)
                if params is None:
                    params = strongest  # the selection is degenerate
                r2 = lm.sq(params, pts)
                score = consensus(r2, t2)
                if best is None or score > best.score:
                    best = _Best(score, params, r2)
                    if spec_idx is None:
                        best_selection = selected
                    else:
                        best_selection = r2 <= t2
                start_points: tuple[np.ndarray | None, ...] = ()
            else:
                seed = (
                    lm.fit(spec, selected) if np.count_nonzero(selected) >= lm.fit_size else None
                )
                start_points = (seed, strongest)
            for start in start_points:
                if start is None:
                    continue
                r2 = lm.sq(start, pts)
                if start is strongest:
                    # LO-RANSAC's trigger: a minimal-sample hypothesis is grown
                    # when its raw consensus beats every raw one before it (a
                    # raw fit never reaches the grown best's score).
                    raw = consensus(r2, t2)
                    if raw <= best_raw:
                        continue
                    best_raw = raw
                params, r2, _ = _refit_reselect(lm, pts, start, t2, r2)
                score = consensus(r2, t2)
                if best is None or score > best.score:
                    best = _local_optimize(
                        lm, pts, _Best(score, params, r2), t2, rng, consensus=consensus
                    )
        if best is None:
            if drawn >= _MAX_EMPTY_DRAWS and opt.draw_limit is None:
                return _no_model(n)  # degenerate data: no minimal sample gives a model
            size = schedule["stage"]
            continue
        if opt.max_rounds is not None and n_rounds >= opt.max_rounds:
            break
        if opt.draw_limit is not None:
            # The caller's rule alone stops the loop (checked before the next
            # round); each round is as large as it allows.
            size = max(schedule["stage"], _ROUND_GROWTH * drawn)
            continue
        count = int(np.count_nonzero(best.r2 <= t2))
        if lm.chance_bound and chance_share < 1.0:
            # Inliers above chance: a wide band around any line holds many
            # uniform outliers, and counting them would stop the loop long
            # before a clean sample of the true structure is likely.
            count = max(1, round((count - chance_share * n) / (1.0 - chance_share)))
        if opt.stop_share is not None and count >= opt.stop_share * n:
            break
        need = _samples_needed(count, n, m, log_miss)
        # RANSAC's bound is for uniform samples: the guided ones do not count.
        uniform = drawn - n_guided
        if uniform >= need and lm.name in _PLANE_MAPS:
            # ... and for samples of inliers that give a model (checked only
            # when the bound is met: samples of spread inliers all do; once
            # per best, whose inliers alone decide it).
            if validity_of is not best:
                validity_of, validity = best, _inlier_validity(lm, pts, best.r2, t2)
            need = _samples_needed(count, n, m, log_miss, validity)
        if uniform >= need:
            break
        if not prior_done and count < _HARD_SHARE * n:
            # A hard problem: rank the matches by neighbourhood consistency
            # too (two KD-trees, so only computed when needed) and draw the
            # next round progressively along the new ranking. The prior is
            # unit free, so it is computed in the working frame.
            prior_done = True
            order = _prior_order(data, spec_idx, scores)
            pools = _pool_sizes(n_spec, m, schedule["stage"] * 4)
            size = schedule["stage"] * 4
            continue
        per_uniform = 1.0 if guide_cdf is None else 1.0 / (1.0 - 1.0 / _GUIDE_EVERY)
        want = max((need - uniform) * per_uniform, schedule["stage"])
        size = int(min(want, _ROUND_GROWTH * drawn))

    if stats is not None:
        stats.n_samples = valid
        stats.n_rounds = n_rounds
        if last_pass is not None:
            _record_pass(stats, lm, pts, spec_idx, gain, *last_pass,
                         t2=t2, kernel=opt.kernel, memory_budget=opt.memory_budget,
                         ambiguity=last_ambiguity, energy=opt.indicator_energy)
    if best is None:
        return _no_model(n)
    if not opt.refine:
        return _finish(lm, best, best_selection, frame, t2, opt.kernel, stats)
    if not lm.polish:
        # The single-set and generic models: the answer is the least-squares
        # fit of its own inliers (then the model's own refinement), so that
        # the same inliers give the same model whatever the path to them.
        params, r2, mask = _refit_reselect(lm, pts, best.params, t2, best.r2)
        if lm.refine is not None and np.count_nonzero(mask) >= lm.fit_size:
            polished = lm.refine(params, pts, mask)
            if polished is not None:
                r2p = lm.sq(polished, pts)
                mask_p = r2p <= t2
                if np.count_nonzero(mask_p) >= np.count_nonzero(mask):
                    params, r2, mask = polished, r2p, mask_p
        return _finish(lm, _Best(0.0, params, r2), mask, frame, t2, opt.kernel, stats)
    if lm.name == "fundamental":
        parallax = _parallax_fundamental(pts, spec, best, t2, rng)
        if parallax is not None and parallax[0].shape[0]:
            F, on_plane = parallax
            off = ~on_plane
            # Candidates are compared by their truncated-quadratic consensus
            # off the plane, the refit of the best one too (a least-squares
            # fit dominated by the planar matches can slide back to the plane).
            R = lm.score_sq(F, spec)
            R *= _F32(-1.0 / t2)
            R += _F32(1.0)
            np.maximum(R, 0, out=R)
            off_spec = off if spec_idx is None else off[spec_idx]
            start = F[int(np.argmax(R[:, off_spec].sum(axis=1)))]
            raw_r2 = lm.sq(start, pts)
            refit = _refit_reselect(lm, pts, start, t2, raw_r2)
            for params, r2 in ((start, raw_r2), refit[:2]):
                if _consensus(r2[off], t2) > _consensus(best.r2[off], t2):
                    best = _Best(_consensus(r2, t2), params, r2)
    best = _widen(lm, pts, _polish(lm, pts, best, t2), t2, rng)
    best = _complete_line(lm, pts, best, t2, rng)
    best = _complete_uncertain(lm, pts, best, t2, rng)
    if lm.name == "fundamental":
        best = _fundamental_polish(lm, pts, best, t2)
    if lm.name == "essential":
        best = _essential_search(pts, best, t2, rng)
    mask = best.r2 <= t2
    if np.count_nonzero(mask) < m:
        return _no_model(n)
    out = _pixels(lm, best.params, frame)
    if out is None:
        return _no_model(n)
    return out, mask


# ------------------------------------------------------------- entry point
#: Model names `fit_correspondences` accepts.
LOOP_MODELS: tuple[str, ...] = tuple(_LEAN_MODELS)
#: Sample budget (``maxIters``) and confidence of each model's cv2 namesake
#: (findHomography, findFundamentalMat, estimateAffine2D, estimateAffinePartial2D),
#: so that an entry point without those arguments answers as the adapter does.
DEFAULT_MAX_ITERS: dict[str, int] = {
    "homography": 2000,
    "fundamental": 1000,
    "essential": 1000,
    "affine": 2000,
    "partial_affine": 2000,
}
DEFAULT_CONFIDENCE: dict[str, float] = {
    "homography": 0.995,
    "fundamental": 0.99,
    "essential": 0.999,
    "affine": 0.99,
    "partial_affine": 0.99,
}


@dataclass(frozen=True)
class CorrespondenceFit:
    """What `fit_correspondences` found.

    Attributes
    ----------
    params : ndarray or None
        The model in pixels: ``(3, 3)`` for a homography (``H[2, 2] = 1``)
        or a fundamental matrix (rank 2, ``F[2, 2] = 1``, unit norm where
        ``F[2, 2]`` is ~0), ``(2, 3)`` for the affine maps; None when no
        model was found (too few points, degenerate data, too few inliers).
    inlier_mask : ndarray of shape (N,), bool
        Points within the threshold (all False without a model).
    indicator : ndarray of shape (N,) or None
        SCGP's continuous point indicator: the last spectral pass's column
        indicator, over every point, largest value 1 (None without a pass:
        least squares, too few points, degenerate data).
    ambiguity : float
        Second over first singular value of that pass's affinity, in [0, 1]:
        near 1 means two equally strong explanations of the data.
    n_samples : int
        Minimal samples that gave a hypothesis (cv2's iterations; for F,
        every sample drawn).
    """

    params: np.ndarray | None
    inlier_mask: np.ndarray
    indicator: np.ndarray | None = None
    ambiguity: float = 0.0
    n_samples: int = 0


def _fit_pairs_compiled(
    model_name: str,
    src: np.ndarray,
    dst: np.ndarray,
    threshold: float,
    max_iters: int,
    confidence: float,
    random_state: Any,
    spatial_prior: bool,
    scores: np.ndarray | None,
    stats: _LoopStats | None,
) -> tuple[np.ndarray | None, np.ndarray] | None:
    """`_lean_scgp` for H, F and E in one compiled call (``fit_pairs``), where it applies.

    The same steps as the Python path (working copy, `_pair_frame`, the
    loop, `_native_result`) without its glue, which cost 45-70 µs of a
    120-300 µs homography. ``scores`` are the caller's, already brought to
    `fit_correspondences`' range. None where it does not apply (other
    models, the numpy loop, a spectral subsample, non-finite input): the
    caller's path then runs, and raises what it raises.
    """
    lm = _LEAN_MODELS[model_name]
    n = src.shape[0]
    kernel = _native_loop.fit_pairs_kernel(model_name)
    if kernel is None or not lm.min_samples <= n <= _MAX_SPECTRAL_POINTS:
        return None
    seed = _first_draw(random_state)
    schedule = lm.schedule or DEFAULT_SCHEDULE[lm.name]
    log_miss = math.log1p(-confidence) if confidence < 1.0 else -math.inf
    config = _native_config(lm.name, 0.0, log_miss, max_iters, schedule)
    config["last_pass"] = stats is not None
    prior = None
    if spatial_prior:

        def prior(data: np.ndarray) -> np.ndarray:
            # The neighbourhood prior of the working-frame pairs (only on hard problems).
            return _prior_order(data, None, scores)

    order = _native_loop.NO_INDICES if scores is None else _spec_order(scores, None)
    out = kernel(
        model_name, src, dst, float(threshold), lm.common_scale, lm.min_samples, order, seed,
        prior, config,
    )
    if out is None:
        return None
    params, mask, scalars, drawn, last, data, px = out
    if scalars is None:  # every point coincides in one image
        return _no_model(n)
    t2 = _guarded_t2(float(threshold) * scalars[1])
    _record_native_stats(stats, lm, params, drawn, last, data, None, t2)
    if params is None or mask is None:
        return _no_model(n)
    if px is None:
        # F and E (H comes mapped): E's frame is the identity, F's `_pair_frame`'s.
        frame = IDENTITY_FRAME if lm.frame is not None else _frame_matrices(*scalars)
        px = _pixels(lm, params, frame)
        if px is None:
            return _no_model(n)
    return px, mask


def fit_correspondences(
    model_name: str,
    src: np.ndarray,
    dst: np.ndarray,
    *,
    threshold: float,
    max_iters: int,
    confidence: float,
    scores: np.ndarray | None = None,
    random_state: Any = 0,
    least_squares: bool = False,
    spatial_prior: bool = True,
    diagnostics: bool = True,
    names: tuple[str, str] = ("src", "dst"),
) -> CorrespondenceFit:
    """Fit one paired 2-D model to correspondences ``src -> dst`` with SCGP.

    The working-frame normalization, the loop (`_lean_scgp`) and the map
    back to pixels; the callers (the OpenCV adapters, `SCGPEstimator`)
    validate their own arguments and turn a missing model into their host
    library's convention.

    Parameters
    ----------
    model_name : {"homography", "fundamental", "essential", "affine", "partial_affine"}
        ``"essential"`` takes normalized camera coordinates (``K⁻¹ x``) and a
        threshold in those units; its frame is the identity.
    src, dst : ndarray of shape (N, 2)
        Corresponding points, float32 or float64 (never written).
    threshold : float
        Positive inlier threshold in destination pixels (forward transfer
        error; Sampson distance for F). Validated by the caller.
    max_iters : int
        Upper bound (>= 1) on the minimal samples drawn.
    confidence : float
        In (0, 1]: sampling stops once, with this probability, one drawn
        sample lies entirely in the best inlier set (RANSAC's bound).
    scores : ndarray of shape (N,), optional
        Finite match qualities, higher is better: the first round samples
        progressively along them.
    random_state : int, numpy Generator or None, default=0
    least_squares : bool, default=False
        One least-squares fit on every point, all reported inliers (cv2's
        ``method=0``; homographies only).
    spatial_prior : bool, default=True
        On hard problems (under a quarter inliers) draw one round along a
        neighbourhood-consistency ranking.
    diagnostics : bool, default=True
        Also return the point indicator and the ambiguity (a deflation of
        the last pass's Gram matrix, and the indicator of the points
        outside the spectral subsample): callers that only need the model
        skip that work. The model and mask do not depend on it.
    names : tuple of str, default=("src", "dst")
        How error messages name ``src`` and ``dst``.

    Returns
    -------
    CorrespondenceFit

    Raises
    ------
    ValueError
        When a coordinate is NaN or infinite.
    """
    n = src.shape[0]
    stats = _LoopStats() if diagnostics else None
    if not least_squares:
        with np.errstate(all="ignore"):
            fast = _fit_pairs_compiled(
                model_name, src, dst, threshold, max_iters, confidence, random_state,
                spatial_prior, _unit_range(scores), stats,
            )
        if fast is not None:
            return _correspondence_fit(model_name, src, dst, *fast, stats)
    # [src | dst] in float64: the working copy (the inputs are never written).
    data = np.empty((n, 4))
    data[:, 0:2] = src
    data[:, 2:4] = dst
    # One floating-point context for the whole call: the checks and the
    # loop compute with infinities and NaNs on purpose (inf - inf in one
    # column gives NaN, not a warning).
    with np.errstate(all="ignore"):
        # Column sums: the centroids, and a finiteness check of every
        # coordinate in one product (a NaN or inf anywhere makes its column
        # sum non-finite).
        sums = np.ones(n) @ data
        if not math.isfinite(float(sums.sum())):
            bad = ~np.isfinite(data)
            for name, cols in ((names[0], bad[:, 0:2]), (names[1], bad[:, 2:4])):
                if cols.any():
                    raise ValueError(
                        f"{name} contains {int(np.count_nonzero(cols))} NaN or infinite "
                        "value(s); all values must be finite."
                    )
            sums = data.sum(axis=0)  # finite values whose sum overflowed
        rng = _seeded_rng(random_state)
        lm = _LEAN_MODELS[model_name]
        if n < lm.min_samples:
            return CorrespondenceFit(None, np.zeros(n, dtype=bool))
        s = _unit_range(scores)
        # The compiled loop calls no BLAS: limiting its threads (a few
        # threadpoolctl calls) would cost a fifth of an easy problem's time.
        native = _native_loop.available(model_name) and not least_squares
        blas = contextlib.nullcontext() if native else _OneBlasThread()
        with blas:
            params, mask = _lean_scgp(
                lm,
                data,
                sums,
                threshold,
                max_iters,
                float(confidence),
                s,
                rng,
                spatial_prior,
                least_squares,
                stats=stats,
            )
    return _correspondence_fit(model_name, src, dst, params, mask, stats)


def _unit_range(scores: np.ndarray | None) -> np.ndarray | None:
    """The caller's match scores brought to the [0, 1] range of the neighbourhood prior.

    The prior may add them to its own [0, 1] values; scores spanning at most
    1 are kept as given. A new array: the caller's is not written.
    """
    if scores is None:
        return None
    lo = float(scores.min())
    span = float(scores.max()) - lo
    return (scores - lo) * (1.0 / span) if span > 1.0 else scores


def _correspondence_fit(
    model_name: str,
    src: np.ndarray,
    dst: np.ndarray,
    params: np.ndarray | None,
    mask: np.ndarray,
    stats: _LoopStats | None,
) -> CorrespondenceFit:
    """`fit_correspondences`' answer from the loop's ``(params, mask)`` and its ``stats``."""
    if (
        model_name == "fundamental"
        and params is not None
        and lies_on_one_line(src[mask], dst[mask])
    ):
        # Inliers on one 3-D line satisfy a whole family of F: the 7-point
        # samples are only checked for coincident points, so the set is.
        return CorrespondenceFit(None, np.zeros(src.shape[0], dtype=bool))
    if stats is None:
        return CorrespondenceFit(params, mask)
    return CorrespondenceFit(params, mask, stats.indicator, stats.ambiguity, stats.n_samples)
