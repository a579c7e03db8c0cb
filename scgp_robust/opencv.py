"""Drop-in replacements of OpenCV's robust estimators, backed by SCGP.

Each adapter has the calling convention and the return contract of its
``cv2`` namesake, and is exported under both spellings:

=================================  =========================================
scgp_robust.opencv                 replaces
=================================  =========================================
``find_homography``                ``cv2.findHomography``
``estimate_affine_2d``             ``cv2.estimateAffine2D``
``estimate_affine_partial_2d``     ``cv2.estimateAffinePartial2D``
``find_fundamental_mat``           ``cv2.findFundamentalMat``
=================================  =========================================

Swap ``cv2.findHomography(src, dst, cv2.RANSAC, 3.0)`` for
``scgp_robust.opencv.find_homography(src, dst, cv2.RANSAC, 3.0)`` and keep
the rest of the script: the result is ``(matrix, mask)`` with a float64
matrix (3x3 with ``H[2, 2] = 1``, or 2x3 for the affine maps) and an
``(N, 1)`` uint8 mask of 0/1, or ``(None, zero mask)`` when no model exists.

Differences from cv2, all deliberate:

* ``method`` selects least squares on every point (``0``, homographies)
  or the robust estimator, which is always SCGP (every robust flag).
* The optional keyword ``scores`` (one quality per match, higher is
  better, e.g. the third output of `points_from_matches`) feeds the
  progressive sampler of the first round.

* Malformed input (NaN, wrong shapes, mismatched lengths, non-positive
  threshold) raises ``ValueError`` instead of ``cv2.error``; too few points
  or hard data give ``(None, zero mask)`` instead of an exception.
* Results are deterministic (``random_state=0`` by default), like cv2's.

The loop (`_lean_scgp`, in one normalized working frame with closed-form
minimal solvers): rounds of minimal samples (progressive along ``scores``
first, uniform afterwards) are scored against every match; SCGP's dominant
singular pair of the strongest hypotheses' kernel affinity (chance level
removed) selects a consistent set, which is refit; that seed and the
round's strongest hypothesis are refit and reselected, and each new best is
grown by local optimization (LO-RANSAC's inner fits on subsets of its
inliers through shrinking thresholds). Candidates are compared by a
truncated-quadratic (MSAC) consensus. Rounds go on until RANSAC's
confidence bound on the best inlier share is met or ``maxIters`` samples
are drawn, so that 20-100 matches get the draws they need; below a quarter
inliers one round is drawn progressively along a neighbourhood-consistency
ranking. The winner is polished by reweighted least squares (Tukey's
biweight reaching zero at twice the threshold). For F, a homography that
explains most of the inliers triggers plane-and-parallax (DEGENSAC's
remedy for a dominant plane), judged by the consensus off the plane.

``cv2`` itself is imported lazily: the array functions work without it.
Helpers that have to build cv2 objects raise an ``ImportError`` naming the
extra to install (``pip install scgp_robust[opencv]``).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import lapack as _lapack

from ._validation import (
    as_point_pairs,
    as_sample_scores,
    check_fraction,
    check_int,
    check_threshold,
    make_rng,
)
from .hypotheses import neighbourhood_consistency
from .models import _projective as pj
from .models.fundamental import seven_point_roots

__all__ = [
    "find_homography",
    "findHomography",
    "estimate_affine_2d",
    "estimateAffine2D",
    "estimate_affine_partial_2d",
    "estimateAffinePartial2D",
    "find_fundamental_mat",
    "findFundamentalMat",
    "points_from_matches",
    "filter_matches",
    "DEFAULT_SCHEDULE",
]

# cv2's method constants, so that defaults need no cv2 import.
_RANSAC = 8
_FM_RANSAC = 8
_LMEDS = 4

_EXTRA_HINT = "pip install scgp_robust[opencv]"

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
}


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


def _require_cv2() -> Any:
    """Import cv2, or raise an ImportError that says how to get it."""
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - exercised with cv2 hidden
        raise ImportError(
            f"this function needs OpenCV (cv2), which is not installed; run `{_EXTRA_HINT}`."
        ) from exc
    return cv2


def _zeros_mask(n: int) -> np.ndarray:
    return np.zeros((n, 1), dtype=np.uint8)


def _as_xy(x: Any) -> np.ndarray | None:
    """``x`` as an ``(N, 2)`` float array view, or None when it needs the full checks.

    The fast path of the validation: float32/float64 arrays in cv2's
    ``(N, 2)`` or ``(N, 1, 2)`` layouts (everything else, lists included, goes
    through `as_point_pairs` and its error messages). Finiteness is checked
    later on the working copy, in one reduction.
    """
    if type(x) is not np.ndarray or x.dtype not in _FAST_DTYPES:
        return None
    if x.ndim == 2 and x.shape[1] == 2:
        return x
    if x.ndim == 3 and x.shape[1] == 1 and x.shape[2] == 2:
        return x.reshape(x.shape[0], 2)
    return None


_FAST_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def _fit(
    model: str,
    src: Any,
    dst: Any,
    threshold: Any,
    max_iters: Any,
    confidence: Any,
    scores: Any,
    random_state: Any,
    n_hypotheses: int | None,
    names: tuple[str, str],
    spatial_prior: bool = True,
    least_squares: bool = False,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Validate, run the lean SCGP loop, and map failure to OpenCV's ``(None, zeros)``.

    ``least_squares`` is cv2's ``method=0``: one fit on every point, all of
    them reported as inliers.
    """
    a, b = _as_xy(src), _as_xy(dst)
    if a is None or b is None or a.shape[0] != b.shape[0]:
        a, b = as_point_pairs(src, dst, dim=2, min_points=0, names=names)
    n = a.shape[0]
    # [src | dst] in float64: the working copy (the inputs are never written).
    data = np.empty((n, 4))
    data[:, 0:2] = a
    data[:, 2:4] = b
    # Column sums: the centroids, and a finiteness check of every coordinate
    # in one product (a NaN or inf anywhere makes its column sum non-finite).
    # (inf and -inf in one column give NaN: expected here, not a warning.)
    with np.errstate(invalid="ignore", over="ignore"):
        sums = np.ones(n) @ data
        finite = math.isfinite(float(sums.sum()))
    if not finite:
        bad = ~np.isfinite(data)
        for name, cols in ((names[0], bad[:, 0:2]), (names[1], bad[:, 2:4])):
            if cols.any():
                raise ValueError(
                    f"{name} contains {int(np.count_nonzero(cols))} NaN or infinite "
                    "value(s); all values must be finite."
                )
        sums = data.sum(axis=0)  # finite values whose sum overflowed
    if type(threshold) is float and 0.0 < threshold < math.inf:
        t = threshold
    else:
        t = check_threshold(threshold, "ransacReprojThreshold")
    iters = max_iters if type(max_iters) is int and max_iters >= 1 else None
    if iters is None:
        iters = check_int(max_iters, "maxIters", minimum=1)
    if not (type(confidence) is float and 0.0 < confidence <= 1.0):
        check_fraction(confidence, "confidence")
    s = None
    if scores is not None:
        if (
            type(scores) is np.ndarray
            and scores.dtype == np.float64
            and scores.shape == (n,)
            and math.isfinite(float(scores.sum()))
        ):
            s = scores
        else:
            s = as_sample_scores(scores, n, "scores")
    rng = _seeded_rng(random_state)
    lm = _LEAN_MODELS[model]
    if n < lm.min_samples:
        return None, _zeros_mask(n)
    if n_hypotheses is not None:
        iters = min(iters, check_int(n_hypotheses, "n_hypotheses", minimum=1))
    if s is not None:
        # Bring the caller's scores to the [0, 1] range of the neighbourhood
        # prior they may be added to (a new array: the caller's is not written).
        lo = float(s.min())
        span = float(s.max()) - lo
        s = (s - lo) * (1.0 / span) if span > 1.0 else s
    with _OneBlasThread(), np.errstate(all="ignore"):
        params, mask = _lean_scgp(
            lm, data, sums, t, iters, float(confidence), s, rng, spatial_prior, least_squares
        )
    if params is None:
        return None, _zeros_mask(n)
    return params, mask.view(np.uint8).reshape(n, 1)


# ------------------------------------------------------------------ lean SCGP
# The adapters run their own compact SCGP loop instead of the generic engine:
# a cv2 call costs well under a millisecond, so every numpy call counts (each
# costs 1-5 us on a busy machine, whatever the size of its small array). The
# steps are the engine's (progressive/guided minimal samples, kernel
# affinity with the chance level removed, dominant singular pair, threshold
# to the set of greatest consensus, refit and reselect by residual, the
# strongest hypothesis as a second start, one final polish), written for
# small batches with as few numpy calls as possible: closed-form minimal
# solvers, float32 affinities, the singular pair from the Gram matrix of the
# few hypotheses, moment-matrix least squares from per-point rows computed
# once per call, and a stopping rule that ends the easy problems after one
# spectral pass.

_F32 = np.float32
# The four triangles of a 4-point sample (cv2's checkSubset uses the same).
_TRIPLES4 = np.array([[0, 1, 2], [1, 2, 3], [0, 2, 3], [0, 1, 3]])
# For the adjugate of [x0 x1 x2]: row i is x_(i+1) x x_(i+2).
_ADJ_PAIRS = np.array([[1, 2, 0], [2, 0, 1]])
# D(i, j, k) = x_i (y_j - y_k) + x_j (y_k - y_i) + x_k (y_i - y_j) = xᵀ S y for the
# triangles of _TRIPLES4, laid out as x @ _AREA_FORMS -> (triangle, q).
_AREA_FORMS = np.zeros((4, 4, 4))  # p, triangle, q
for _t, (_i, _j, _k) in enumerate(_TRIPLES4):
    for _a, _b, _c in ((_i, _j, _k), (_j, _k, _i), (_k, _i, _j)):
        _AREA_FORMS[_a, _t, _b] += 1.0
        _AREA_FORMS[_a, _t, _c] -= 1.0
_AREA_FORMS = _AREA_FORMS.reshape(4, 16)
del _t, _i, _j, _k, _a, _b, _c
_CENTRING4 = np.eye(4) - 0.25
# Smallest normalized triangle area of a sample (the models' default).
_DEGENERACY_TOL = 1e-2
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
# Samples after which data that gave no hypothesis at all are degenerate.
_MAX_EMPTY_DRAWS = 200
# Local optimization: inner fits per new best, their subset size (in
# multiples of the fit's minimum), and the thresholds (in multiples of the
# inlier threshold) each inner fit is taken through before the refit.
_LO_INNER = 4
_LO_SAMPLE_FACTOR = 7
_LO_WIDENING = (3.0, 2.0, 1.5)
# Final reweighted polish: the biweight reaches zero at this many thresholds.
_REFIT_WIDTH = 1.0
_SCORE_WIDTH = 1.5
_POLISH_DOMAIN = 2.0
_POLISH_STEPS = 6
# Plane and parallax for F: 4-samples tried for the plane among F's
# inliers, the share of them a plane must explain, and epipole pairs tried.
_PARALLAX_H_SAMPLES = 64
_PARALLAX_PLANE_SHARE = 0.5
_PARALLAX_PAIRS = 200

# The 9x9 DLT moment matrix from the 12x12 Gram matrix of the per-point rows
# X = [P, u P, v P, (u² + v²) P] (P = [x, y, 1]): G = [[Z, 0, -Zu], [0, Z, -Zv],
# [-Zuᵀ, -Zvᵀ, Zr]] with Z = PᵀP, Zu = Pᵀ diag(u) P, ... One gather and one
# sign product build it (index 3 of the flat Gram, X[:,0]·X[:,3], is a
# placeholder for the zero blocks).
_G_IDX = np.empty((9, 9), dtype=np.int64)
_G_SIGN = np.zeros((9, 9))
for _i in range(3):
    for _j in range(3):
        for _blk, _col, _sgn in (
            ((0, 0), _j, 1.0),
            ((1, 1), _j, 1.0),
            ((0, 2), 3 + _j, -1.0),
            ((1, 2), 6 + _j, -1.0),
            ((2, 2), 9 + _j, 1.0),
        ):
            _G_IDX[3 * _blk[0] + _i, 3 * _blk[1] + _j] = 12 * _i + _col
            _G_SIGN[3 * _blk[0] + _i, 3 * _blk[1] + _j] = _sgn
        _G_IDX[6 + _j, _i] = 12 * _i + 3 + _j
        _G_SIGN[6 + _j, _i] = -1.0
        _G_IDX[6 + _j, 3 + _i] = 12 * _i + 6 + _j
        _G_SIGN[6 + _j, 3 + _i] = -1.0
        _G_IDX[3 * 0 + _i, 3 + _j] = _G_IDX[3 + _i, _j] = 3
del _i, _j, _blk, _col, _sgn
# Moments of the rank tests, from the flat Gram of the rows X above:
# Σx², Σxy, Σy², Σx, Σy, n (source) and Σu², Σuv, Σv², Σu, Σv (destination;
# column 5 of X is u, column 8 is v).
_RANK_IDX = np.array([0, 1, 13, 2, 14, 26, 65, 68, 104, 29, 32])


class _Points:
    """Working-frame correspondences and the arrays the residuals need.

    ``data`` is ``[src | dst]``, ``(N, 4)``; ``cols`` its transpose, so that
    one gather ``cols[:, idx]`` gives every coordinate of a batch of samples
    as contiguous ``(4, M, m)`` planes. ``sh`` and ``dh`` are the homogeneous
    points as ``(3, N)`` rows (float64 for the single-model residuals, float32
    copies for the hypothesis-by-point products). The least-squares rows of
    each model are built on first use and reused by every refit.
    """

    __slots__ = ("data", "n", "cols", "sh", "dh", "sh32", "dh32", "_dlt", "_epipolar")

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self.n = n = data.shape[0]
        h = np.empty((6, n))
        h[0:2] = data[:, 0:2].T
        h[3:5] = data[:, 2:4].T
        h[2] = 1.0
        h[5] = 1.0
        self.cols = h[[0, 1, 3, 4]]
        self.sh = h[0:3]
        self.dh = h[3:6]
        h32 = h.astype(_F32)
        self.sh32 = h32[0:3]
        self.dh32 = h32[3:6]
        # Built on first use, one cache each (a point set serves one model,
        # but a shared slot would hand one model the other's rows).
        self._dlt: np.ndarray | None = None
        self._epipolar: np.ndarray | None = None

    def dlt_rows(self) -> np.ndarray:
        """``(N, 12)`` rows ``[P, u P, v P, (u² + v²) P]`` of the homography moments."""
        if self._dlt is None:
            # E = [x, y, 1, u, v, u² + v²]: P = E[:, 0:3] and [1, u, v, u² + v²] =
            # E[:, 2:6], so every row is one outer product.
            d = self.data
            E = np.empty((self.n, 6))
            E[:, 0:2] = d[:, 0:2]
            E[:, 2] = 1.0
            E[:, 3:5] = d[:, 2:4]
            E[:, 5] = np.einsum("ij,ij->i", d[:, 2:4], d[:, 2:4])
            self._dlt = (E[:, 2:6, None] * E[:, None, 0:3]).reshape(self.n, 12)
        return self._dlt

    def epipolar_rows(self) -> np.ndarray:
        """``(N, 9)`` rows of ``dstᵀ F src = 0`` (row-major ``F``)."""
        if self._epipolar is None:
            self._epipolar = pj.fundamental_rows(self.data[:, 0:2], self.data[:, 2:4])
        return self._epipolar


# ---------------------------------------------------------------- homography
def _h_minimal(c: np.ndarray) -> np.ndarray:
    """Homographies of the samples ``c`` (``(4, M, 4)``: x, y, u, v planes), ``(K, 9)``.

    Plausible samples only, with the tests of `Homography.is_degenerate`: no
    triple of either image has a triangle area below ``_DEGENERACY_TOL``
    (relative to the sample's mean squared spread, so the test is unit
    free), and the four triangles keep or all flip their orientation. The
    solve is the closed form through projective bases from the same
    triangle areas: with ``B = [x0 x1 x2]`` (homogeneous columns) and
    ``B λ = x3``, Cramer's rule gives ``λ ∝ (D123, -D023, D013)``, and
    ``H = Q P⁻¹ ∝ B' diag(λ'/λ) adj(B)`` with the rows of ``adj(B)`` the
    cross products ``x1 × x2, x2 × x0, x0 × x1``. No linear solve at all, and
    the working frame (centred, unit spread) keeps it well conditioned.
    """
    M = c.shape[1]
    P = c.reshape(2, 2, M, 4)  # image, coordinate, sample, point
    # Doubled signed areas D(i, j, k) of the four triangles, both images, as
    # bilinear forms D_t = xᵀ S_t y (one product and one contraction).
    D = np.einsum("imtq,imq->imt", (P[:, 0] @ _AREA_FORMS).reshape(2, M, 4, 4), P[:, 1])
    # 4x the mean squared spread of each sample about its centroid: pᵀ (I - J/4) p.
    spread4 = np.einsum("icmp,icmp->im", P @ _CENTRING4, P)
    # 2 min|area| / spread >= tol  <=>  min |D| >= tol * spread4 / 4 (and > 0)
    ok = np.abs(D).min(axis=2) >= np.maximum((0.25 * _DEGENERACY_TOL) * spread4, 1e-300)
    keep = ok[0] & ok[1]
    flips = np.count_nonzero(D[0] * D[1] < 0, axis=1)
    keep &= (flips & 3) == 0  # 0 or 4 flipped triangles
    if not keep.all():
        if not keep.any():
            return np.empty((0, 9))
        D = D[:, keep]
        P = P[:, :, keep]
    K = P.shape[2]
    ratio = D[1, :, 1:] / D[0, :, 1:]  # λ'/λ (the signs of Cramer's rule cancel)
    # adj(B) rows x_j × x_k = (y_j - y_k, x_k - x_j, x_j y_k - x_k y_j), scaled by λ'/λ.
    J = P[0][:, :, _ADJ_PAIRS]  # (2, K, 2, 3): coordinate, sample, (j, k), row
    xj, xk = J[0, :, 0], J[0, :, 1]
    yj, yk = J[1, :, 0], J[1, :, 1]
    C = np.stack([yj - yk, xk - xj, xj * yk - xk * yj])  # (3, K, 3): column, sample, row
    C *= ratio
    Bq = np.ones((3, K, 3))
    Bq[0:2] = P[1, :, :, 0:3]
    H = np.einsum("akr,bkr->kab", Bq, C).reshape(K, 9)
    h22 = H[:, 8]
    good = np.abs(h22) > 1e-12 * np.abs(H).max(axis=1)
    if not good.all():
        H, h22 = H[good], h22[good]
    return H / h22[:, None]


def _h_score_sq(H: np.ndarray, pts: _Points) -> np.ndarray:
    """Squared forward errors ``(K, S)`` in float32; inf behind the camera."""
    K = H.shape[0]
    q = (H.astype(_F32).reshape(3 * K, 3) @ pts.sh32).reshape(K, 3, pts.n)
    w = q[:, 2]
    e = q[:, 0:2]
    e *= np.reciprocal(w)[:, None]  # one reciprocal and a product: cheaper than two divisions
    e -= pts.dh32[0:2]
    r = np.einsum("kan,kan->kn", e, e)
    r[w <= 0] = np.inf
    return r


def _h_sq(h: np.ndarray, pts: _Points) -> np.ndarray:
    """Squared forward errors ``(N,)`` of one homography, float64; inf behind."""
    q = h.reshape(3, 3) @ pts.sh
    w = q[2]
    front = w > 0
    n_front = int(np.count_nonzero(front))
    if 2 * n_front < pts.n:
        # H is defined up to sign: the majority side of its line at infinity
        # is the front (as in the models' residuals).
        q = -q
        w = q[2]
        front = w > 0
        n_front = int(np.count_nonzero(front))
    e = q[0:2] / w
    e -= pts.dh[0:2]
    e *= e
    r2 = e[0]
    r2 += e[1]
    if n_front < pts.n:
        r2[~front] = np.inf
    return r2


def _moments_rank_deficient(z: list[float], tol: float = 1e-6) -> bool:
    """Source or destination points of a fit on one line or at one spot.

    ``z`` holds the moments ``_RANK_IDX`` (working frame, unit spread):
    the smaller eigenvalue of each image's scatter matrix relative to the
    larger.
    """
    sxx, sxy, syy, sx, sy, n, suu, suv, svv, su, sv = z
    inv = 1.0 / n
    for a, b, c in (
        (sxx - sx * sx * inv, sxy - sx * sy * inv, syy - sy * sy * inv),
        (suu - su * su * inv, suv - su * sv * inv, svv - sv * sv * inv),
    ):
        half = 0.5 * (a + c)
        root = math.sqrt(max(0.25 * (a - c) ** 2 + b * b, 0.0))
        big = half + root
        if not big > 0 or max(half - root, 0.0) < tol * tol * big:
            return True
    return False


def _h_fit(pts: _Points, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
    """DLT on the ``n >= 4`` selected correspondences, from the 9x9 moment matrix.

    ``AᵀA`` of the DLT system is gathered from the Gram matrix of the
    selected rows of `_Points.dlt_rows` (one product): far cheaper than an
    SVD of the ``2n x 9`` system, with the same minimizer. The working frame
    is centred and scaled (Hartley's normalization for the whole set). The
    null vector comes from two steps of inverse iteration (the smallest
    eigenvalue of a DLT moment matrix is the noise level, orders of
    magnitude below the next one, so two steps reach rounding level) on one
    Cholesky factorization, called through LAPACK directly (numpy's
    wrappers cost several times the 9x9 work). Exact data, whose moment
    matrix is singular to rounding, take the eigendecomposition instead.
    None when the points do not determine ``H`` (collinear or coincident in
    either image).
    """
    X = pts.dlt_rows()[mask]
    n = X.shape[0]
    if n < 4:
        return None
    Z = X.T @ X if w is None else (X.T * w) @ X
    G = Z.ravel()[_G_IDX]
    G *= _G_SIGN
    if n >= 8:
        if _moments_rank_deficient(Z.ravel()[_RANK_IDX].tolist()):
            return None
        c, x, info = _lapack.dposv(G, _ONES9)
        if info == 0:
            x, info = _lapack.dpotrs(c, x)
            if info == 0:
                return _scale_like_cv2(x)
    # Nearly minimal or exact: the eigen test of a one-dimensional null space.
    ev, V = np.linalg.eigh(G)
    if not ev[1] > 1e-12 * ev[-1]:
        return None
    return _scale_like_cv2(V[:, 0])


_ONES9 = np.ones(9)


def _h_fit_svd(pts: _Points) -> np.ndarray | None:
    """DLT on every point by the SVD of the ``2N x 9`` system (cv2's ``method=0``).

    Slower than the moment-matrix fit of the loop, but accurate to rounding
    on exact data, where the squared system loses half the digits.
    """
    x, y, u, v = pts.cols
    n = pts.n
    A = np.zeros((2 * n, 9))
    A[0::2, 0], A[0::2, 1], A[0::2, 2] = x, y, 1.0
    A[1::2, 3], A[1::2, 4], A[1::2, 5] = x, y, 1.0
    A[0::2, 6], A[0::2, 7], A[0::2, 8] = -u * x, -u * y, -u
    A[1::2, 6], A[1::2, 7], A[1::2, 8] = -v * x, -v * y, -v
    _, sv, vt = np.linalg.svd(A, full_matrices=True)
    if sv.shape[0] < 9 or not sv[7] > 1e-12 * sv[0]:
        return None  # the points do not determine H (collinear or coincident)
    return _scale_like_cv2(vt[8])


def _scale_like_cv2(h: np.ndarray) -> np.ndarray | None:
    """Flat ``H`` scaled to ``H[2, 2] = 1`` as cv2 does (unit norm when ``H[2, 2]`` is ~0).

    None when ``H`` is zero or not finite.
    """
    h = h.reshape(9)
    nrm = math.sqrt(float(h @ h))
    if not (nrm > 0 and math.isfinite(nrm)):
        return None
    h8 = float(h[8])
    return h * (1.0 / h8) if abs(h8) > 1e-12 * nrm else h * (1.0 / nrm)


def _h_to_pixels(h: np.ndarray, frame: tuple[np.ndarray, ...]) -> np.ndarray | None:
    """Working-frame homography to pixels: ``Tb⁻¹ H Ta`` (``T`` maps pixels to the frame)."""
    ta, _, tb_inv = frame
    out = _scale_like_cv2(tb_inv @ (h.reshape(3, 3) @ ta))
    return None if out is None else out.reshape(3, 3)


# --------------------------------------------------------------- fundamental
_PAIRS7 = np.triu_indices(7, 1)


def _f_minimal(c: np.ndarray) -> np.ndarray:
    """7-point fundamental matrices of the samples ``c`` (``(4, M, 7)``), up to 3 each, ``(K, 9)``.

    The 2-D null space of each ``7 x 9`` system (working frame: centred and
    scaled, so well conditioned) comes from one batched ``7 x 7`` solve (the
    last two entries of ``f`` set to ``(1, 0)`` and ``(0, 1)``), cheaper
    than a batched SVD; the real roots of the cubic are those of
    `scgp_robust.models.fundamental.seven_point_roots`.
    Samples with coincident points (one keypoint matched twice) are
    skipped: their system is singular.
    """
    M = c.shape[1]
    # Coincident points have equal keys x + y / sqrt(2): sorting the keys of each
    # sample finds candidates cheaply; only those get the exact pairwise test.
    keys = np.sort(c[1::2] * _SQRT_HALF + c[0::2], axis=2)  # (2, M, 7)
    close = (keys[:, :, 1:] - keys[:, :, :-1] < 1e-8).any(axis=2)
    suspect = close[0] | close[1]
    if suspect.any():
        P = c.reshape(2, 2, M, 7)
        d = P[..., _PAIRS7[0]] - P[..., _PAIRS7[1]]  # (2, 2, M, 21)
        keep = ~(np.einsum("icmk,icmk->imk", d, d) < 1e-18).any(axis=(0, 2))
        if not keep.any():
            return np.empty((0, 9))
        c = c[:, keep]
    xyuv = np.moveaxis(c, 0, -1)  # (M, 7, 4) view
    A = pj.fundamental_rows(xyuv[..., 0:2], xyuv[..., 2:4])  # (M, 7, 9)
    try:
        Xs = np.linalg.solve(A[:, :, :7], -A[:, :, 7:])  # (M, 7, 2)
    except np.linalg.LinAlgError:
        # An exactly singular sample (rare): the batched SVD copes.
        V, _ = pj.null_vectors(A, 2)
        F1, F2 = V[:, 0], V[:, 1]
    else:
        FF = np.zeros((2, A.shape[0], 9))
        FF[:, :, :7] = Xs.transpose(2, 0, 1)
        FF[0, :, 7] = 1.0
        FF[1, :, 8] = 1.0
        F1, F2 = FF
    F, _ = seven_point_roots(F1, F2)
    if F.shape[0] == 0:
        return F
    F /= np.sqrt(np.einsum("ij,ij->i", F, F))[:, None]
    return F[np.isfinite(F).all(axis=1)]


_SQRT_HALF = math.sqrt(0.5)


def _f_score_sq(F: np.ndarray, pts: _Points) -> np.ndarray:
    """Squared Sampson distances ``(K, S)`` in float32.

    Both families of epipolar lines (``F x`` and ``Fᵀ x'``) go into one
    buffer, so the denominator is a single contraction.
    """
    K = F.shape[0]
    n = pts.n
    Ff = F.astype(_F32)
    L = np.empty((2, K, 3, n), dtype=_F32)
    np.matmul(Ff.reshape(3 * K, 3), pts.sh32, out=L[0].reshape(3 * K, n))
    Ft = Ff.reshape(K, 3, 3).transpose(0, 2, 1).reshape(3 * K, 3)
    np.matmul(Ft, pts.dh32, out=L[1].reshape(3 * K, n))
    e = np.einsum("kan,an->kn", L[0], pts.dh32)  # x'ᵀ F x
    Q = L[:, :, 0:2]
    den = np.einsum("ikan,ikan->kn", Q, Q)
    e *= e
    e /= den
    e[~(den > 0)] = np.inf
    return e


def _f_sampson_parts(
    f: np.ndarray, sh: np.ndarray, dh: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Algebraic error ``x'ᵀ F x`` and Sampson denominator of ``(3, N)`` points, float64."""
    F = f.reshape(3, 3)
    l = F @ sh  # noqa: E741 - epipolar lines in the second image
    lt = F.T @ dh
    e = np.einsum("ij,ij->j", l, dh)
    den = np.einsum("ij,ij->j", l[0:2], l[0:2])
    den += np.einsum("ij,ij->j", lt[0:2], lt[0:2])
    return e, den


def _f_sq(f: np.ndarray, pts: _Points) -> np.ndarray:
    """Squared Sampson distances ``(N,)`` of one F, float64."""
    e, den = _f_sampson_parts(f, pts.sh, pts.dh)
    e *= e
    e /= den
    e[~(den > 0)] = np.inf
    return e


def _f_from_moments(G: np.ndarray) -> np.ndarray | None:
    """Rank-2, unit-norm F minimizing ``fᵀ G f`` over unit ``f`` (8-point), or None.

    LAPACK's symmetric eigensolver and 3x3 SVD are called directly: numpy's
    wrappers cost more than the work on matrices this small.
    """
    ev, V, info = _lapack.dsyevd(G)
    if info != 0 or not ev[1] > 1e-12 * ev[-1]:
        return None
    return _rank2_unit(V[:, 0].reshape(3, 3))


def _rank2_unit(F: np.ndarray) -> np.ndarray | None:
    """The nearest rank-2 matrix to ``F`` (zero smallest singular value), unit norm, flat."""
    u, s, vh, info = _lapack.dgesdd(F)
    if info != 0:
        return None
    s[2] = 0.0
    F = ((u * s) @ vh).reshape(9)
    nrm = math.sqrt(float(F @ F))
    if not (nrm > 0 and math.isfinite(nrm)):
        return None
    return F * (1.0 / nrm)


def _f_fit(pts: _Points, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
    """8-point algorithm on the selected points, from the 9x9 moment matrix; rank 2, unit norm.

    The working frame is centred and scaled, i.e. Hartley-normalized for
    the whole set.
    """
    R = pts.epipolar_rows()[mask]
    if R.shape[0] < 8:
        return None
    return _f_from_moments(R.T @ R if w is None else (R.T * w) @ R)


def _f_to_pixels(f: np.ndarray, frame: tuple[np.ndarray, ...]) -> np.ndarray | None:
    """Working-frame F to pixels: ``Tbᵀ F Ta`` (rank 2 restored after the products)."""
    ta, tb, _ = frame
    F = _rank2_unit(tb.T @ f.reshape(3, 3) @ ta)
    out = None if F is None else _scale_like_cv2(F)
    return None if out is None else out.reshape(3, 3)


# ------------------------------------------------------------------- affine
def _a_minimal(c: np.ndarray) -> np.ndarray:
    """Affine maps of the samples ``c`` (``(4, M, 3)``; non-collinear in both images), ``(K, 6)``.

    A triangle is degenerate when its area is below ``_DEGENERACY_TOL``
    relative to its mean squared spread (unit free).
    """
    src = np.moveaxis(c[0:2], 0, -1)
    dst = np.moveaxis(c[2:4], 0, -1)
    p = np.stack([src, dst])
    d = p - p.mean(axis=2, keepdims=True)
    spread = np.einsum("ikjl,ikjl->ik", d, d) * (1.0 / 3.0)
    a = np.abs(pj.triangle_areas(d, np.array([[0, 1, 2]]))[..., 0])
    keep = (a * 2.0 >= _DEGENERACY_TOL * spread).all(axis=0) & (spread > 0).all(axis=0)
    if not keep.any():
        return np.empty((0, 6))
    X = np.ones((int(keep.sum()), 3, 3))
    X[:, :, :2] = src[keep]
    try:
        At = np.linalg.solve(X, dst[keep])  # (K, 3, 2): dst = X @ At
    except np.linalg.LinAlgError:
        return np.empty((0, 6))
    A = np.swapaxes(At, 1, 2).reshape(-1, 6)
    return A[np.all(np.isfinite(A), axis=1)]


def _a_score_sq(A: np.ndarray, pts: _Points) -> np.ndarray:
    """Squared forward errors ``(K, S)`` of affine maps, float32."""
    K = A.shape[0]
    q = (A.astype(_F32).reshape(2 * K, 3) @ pts.sh32).reshape(K, 2, pts.n)
    q -= pts.dh32[0:2]
    q *= q
    r = q[:, 0]
    r += q[:, 1]
    return r


def _a_sq(a: np.ndarray, pts: _Points) -> np.ndarray:
    """Squared forward errors ``(N,)`` of one affine map, float64."""
    e = a.reshape(2, 3) @ pts.sh
    e -= pts.dh[0:2]
    e *= e
    r2 = e[0]
    r2 += e[1]
    return r2


def _a_fit(pts: _Points, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
    """(Weighted) least-squares affine map (centred normal equations); None if collinear."""
    sel = pts.data[mask]
    if sel.shape[0] < 3:
        return None
    src, dst = sel[:, 0:2], sel[:, 2:4]
    wn = np.full(sel.shape[0], 1.0 / sel.shape[0]) if w is None else w / w.sum()
    ms = wn @ src
    md = wn @ dst
    d = src - ms
    dw = d * wn[:, None]
    C = dw.T @ d
    ev = np.linalg.eigvalsh(C)
    if not ev[1] > 0 or ev[0] < 1e-12 * ev[1]:
        return None
    L = np.linalg.solve(C, dw.T @ (dst - md)).T  # (2, 2)
    A = np.empty((2, 3))
    A[:, :2] = L
    A[:, 2] = md - L @ ms
    return A.reshape(6) if np.all(np.isfinite(A)) else None


def _a_to_pixels(a: np.ndarray, frame: tuple[np.ndarray, ...]) -> np.ndarray:
    """Working-frame affine map to pixels: the top rows of ``Tb⁻¹ [A; 0 0 1] Ta``."""
    ta, _, tb_inv = frame
    A = np.eye(3)
    A[:2] = a.reshape(2, 3)
    return (tb_inv @ A @ ta)[:2].copy()


def _s_minimal(c: np.ndarray) -> np.ndarray:
    """Similarities ``w = alpha z + beta`` (complex) of samples ``c`` ``(4, M, 2)``, ``(K, 6)``."""
    z = c[0] + 1j * c[1]
    w = c[2] + 1j * c[3]
    dz = z[:, 1] - z[:, 0]
    dw = w[:, 1] - w[:, 0]
    scale = np.abs(z).max(axis=1) + np.abs(w).max(axis=1) + 1e-300
    keep = (np.abs(dz) > 1e-9 * scale) & (np.abs(dw) > 1e-9 * scale)
    if not keep.any():
        return np.empty((0, 6))
    alpha = dw[keep] / dz[keep]
    beta = w[keep, 0] - alpha * z[keep, 0]
    return _similarity_params(alpha, beta)


def _similarity_params(alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """``[[a, -b, tx], [b, a, ty]]`` rows for complex ``alpha = a + ib`` and ``beta``."""
    a, b = alpha.real, alpha.imag
    P = np.stack([a, -b, beta.real, b, a, beta.imag], axis=-1)
    return P[np.all(np.isfinite(P), axis=-1)]


def _s_fit(pts: _Points, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
    """(Weighted) least-squares similarity (closed form in complex numbers)."""
    sel = pts.data[mask]
    if sel.shape[0] < 2:
        return None
    z = sel[:, 0] + 1j * sel[:, 1]
    wz = sel[:, 2] + 1j * sel[:, 3]
    wn = np.full(sel.shape[0], 1.0 / sel.shape[0]) if w is None else w / w.sum()
    mz, mw = wn @ z, wn @ wz
    dz = z - mz
    den = float(np.real(np.vdot(dz * wn, dz)))
    if not den > 1e-24 * (abs(mz) ** 2 + 1e-300):
        return None
    alpha = np.vdot(dz * wn, wz - mw) / den
    p = _similarity_params(np.array([alpha]), np.array([mw - alpha * mz]))
    return p[0] if p.shape[0] else None


def _h_alg_scale(h: np.ndarray, pts: _Points, mask: np.ndarray) -> np.ndarray:
    """Squared ratio of the DLT's algebraic error to the transfer error: ``(h₃ᵀx)²``."""
    d = h[6:9] @ pts.sh[:, mask]
    return d * d


def _f_alg_scale(f: np.ndarray, pts: _Points, mask: np.ndarray) -> np.ndarray:
    """Squared ratio of the 8-point's algebraic error to the Sampson distance: its denominator."""
    return _f_sampson_parts(f, pts.sh[:, mask], pts.dh[:, mask])[1]


def _unit_alg_scale(a: np.ndarray, pts: _Points, mask: np.ndarray) -> np.ndarray:
    """Affine maps: the least-squares error is the transfer error."""
    return np.ones(int(np.count_nonzero(mask)))


# --------------------------------------------------------------------- loop
@dataclass(frozen=True)
class _LeanModel:
    """The pieces of one model that the lean SCGP loop needs (working frame)."""

    name: str
    min_samples: int
    minimal: Callable[[np.ndarray], np.ndarray]
    score_sq: Callable[[np.ndarray, _Points], np.ndarray]
    sq: Callable[[np.ndarray, _Points], np.ndarray]
    fit: Callable[..., np.ndarray | None]
    #: Squared ratio of the fit's algebraic error to the residual, per point
    #: (frozen during one reweighted step of the polish).
    alg_scale: Callable[[np.ndarray, _Points, np.ndarray], np.ndarray]
    to_pixels: Callable[[np.ndarray, tuple[np.ndarray, ...]], np.ndarray | None]
    #: One scale for both images (the Sampson error mixes them); otherwise
    #: each image gets its own and the residual is in destination units.
    common_scale: bool = False
    #: Points a least-squares fit needs (the 8-point algorithm for F).
    min_fit: int = 0

    @property
    def fit_size(self) -> int:
        return max(self.min_fit, self.min_samples)


_LEAN_MODELS: dict[str, _LeanModel] = {
    "homography": _LeanModel(
        "homography", 4, _h_minimal, _h_score_sq, _h_sq, _h_fit, _h_alg_scale, _h_to_pixels
    ),
    "fundamental": _LeanModel(
        "fundamental",
        7,
        _f_minimal,
        _f_score_sq,
        _f_sq,
        _f_fit,
        _f_alg_scale,
        _f_to_pixels,
        common_scale=True,
        min_fit=8,
    ),
    "affine": _LeanModel(
        "affine", 3, _a_minimal, _a_score_sq, _a_sq, _a_fit, _unit_alg_scale, _a_to_pixels
    ),
    "partial_affine": _LeanModel(
        "partial_affine", 2, _s_minimal, _a_score_sq, _a_sq, _s_fit, _unit_alg_scale, _a_to_pixels
    ),
}


def _dominant_pair(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Dominant singular pair ``(u, v, σ)`` of a ``(M, S)`` affinity with few rows.

    Power iteration on the eighth power of the ``M x M`` Gram matrix
    ``A Aᵀ`` (three squarings; deterministic all-ones start): each step
    costs microseconds and multiplies the error by ``(σ₂ / σ₁)¹⁶``, so the
    easy problems converge in one or two steps; ``v = Aᵀu / σ``.
    """
    G = (A @ A.T).astype(np.float64)
    M = G.shape[0]
    # A Gram matrix's largest entry is on its diagonal.
    top = float(G.diagonal().max()) if M else 0.0
    if not top > 0:
        return np.full(M, 1.0 / math.sqrt(max(M, 1))), np.zeros(A.shape[1]), 0.0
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
    return x, v, sigma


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
    lm: _LeanModel, pts: _Points, cand: _Best, t2: float, rng: np.random.Generator
) -> _Best:
    """Grow a new best candidate to the consensus the data support (LO-RANSAC's inner loop).

    SCGP's selection (or a minimal-sample hypothesis) is a seed, not the
    answer: fits on random subsets of its inliers are taken through a
    shrinking threshold (``_LO_WIDENING`` times the threshold down to the
    threshold) and refit/reselected, so that a seed lying on a compact part
    of the structure, or a tight threshold that hides half of it, can still
    reach the whole. Each result is kept when its kernel consensus is larger.
    """
    best = cand
    inl = np.flatnonzero(cand.r2 <= t2)
    k = lm.fit_size
    if inl.shape[0] <= k:
        return best
    sub = min(inl.shape[0] - 1, max(2 * k, inl.shape[0] // 2), _LO_SAMPLE_FACTOR * k)
    for it in range(_LO_INNER):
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
        params, r2, _ = _refit_reselect(lm, pts, params, t2 * _REFIT_WIDTH**2, r2)
        score = _consensus(r2, t2)
        if score > best.score:
            best = _Best(score, params, r2)
    return best


def _polish(lm: _LeanModel, pts: _Points, cand: _Best, t2: float) -> _Best:
    """Reweighted least squares of the winner under Tukey's biweight (a final refinement).

    The objective is ``Σ (1 - r²/d²)³₊`` with ``d = _POLISH_DOMAIN``
    thresholds, maximized by IRLS: the weights ``(1 - r²/d²)²₊`` are divided
    by each point's frozen algebraic scale, so that every step is a weighted
    linear fit of the geometric error. Like MAGSAC's σ-consensus, the
    matches near the threshold get a little weight instead of all or
    nothing, which is what keeps a tight threshold (1 px on real matches
    whose noise is about that) from fitting a handful of points exactly.
    Each step is kept only while the objective grows; the inliers are then
    reselected at the threshold.
    """
    dom2 = t2 * (_POLISH_DOMAIN * _POLISH_DOMAIN)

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


def _samples_needed(count: int, n: int, m: int, log_miss: float) -> float:
    """RANSAC's bound: samples for ``1 - exp(log_miss)`` confidence of one all-inlier sample."""
    if count <= 0:
        return math.inf
    eps = min(count / n, 1.0)
    p = eps**m
    if p >= 1.0:
        return 1.0
    if p <= 0.0:
        return math.inf
    return log_miss / math.log1p(-p)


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
    """The selected correspondences as their own `_Points`."""
    return _Points(pts.data[mask])


def _draw(
    lm: _LeanModel,
    spec: _Points,
    rows: int,
    rng: np.random.Generator,
    pools: np.ndarray | None,
    order: np.ndarray | None,
) -> np.ndarray:
    """Hypotheses from ``rows`` minimal samples: uniform, or progressive along ``order``."""
    m = lm.min_samples
    if pools is not None and order is not None:
        idx = order[_distinct_in_pools(rng, pools[:rows], m)]
    else:
        idx = _distinct_in_pools(rng, np.full(rows, spec.n), m)
    return lm.minimal(spec.cols[:, idx])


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
    dominant plane among its inliers triggers plane-and-parallax.
    """
    n = data.shape[0]
    m = lm.min_samples
    none = (None, np.zeros(n, dtype=bool))
    # Working frame: each image centred and scaled to unit RMS spread
    # (Hartley's normalization of the whole set). The minimal solvers and
    # least-squares fits then need no normalization of their own, and the
    # float32 products lose nothing. Residuals scale with the destination
    # scale, and so does the threshold.
    cx, cy, cu, cv = (sums * (1.0 / n)).tolist()
    data -= sums * (1.0 / n)
    sq = np.einsum("ij,ij->j", data, data).tolist()
    ra = math.sqrt((sq[0] + sq[1]) / n)
    rb = math.sqrt((sq[2] + sq[3]) / n)
    if not (ra > 0 and rb > 0):
        return none  # every point coincides in one image
    sa, sb = 1.0 / ra, 1.0 / rb
    if lm.common_scale:
        sa = sb = 1.0 / max(ra, rb)
    data *= np.array([sa, sa, sb, sb])
    ta = np.array([[sa, 0.0, -sa * cx], [0.0, sa, -sa * cy], [0.0, 0.0, 1.0]])
    tb = np.array([[sb, 0.0, -sb * cu], [0.0, sb, -sb * cv], [0.0, 0.0, 1.0]])
    tb_inv = np.array([[1.0 / sb, 0.0, cu], [0.0, 1.0 / sb, cv], [0.0, 0.0, 1.0]])
    frame = (ta, tb, tb_inv)
    threshold = threshold * sb
    pts = _Points(data)
    if least_squares:
        every = np.ones(n, dtype=bool)
        fitted = _h_fit_svd(pts) if n >= lm.fit_size else None
        if fitted is not None:
            # cv2 polishes its least-squares H by Levenberg-Marquardt on the
            # reprojection error; so does the homography model.
            from .models.homography import Homography

            fitted = Homography(residual="reprojection").refine(fitted, pts.data)
        out = None if fitted is None else lm.to_pixels(fitted, frame)
        if out is None or not np.all(np.isfinite(out)):
            return none
        return out, every
    if n > _MAX_SPECTRAL_POINTS:
        spec_idx = np.sort(rng.choice(n, size=_MAX_SPECTRAL_POINTS, replace=False))
        spec = _Points(data[spec_idx])
    else:
        spec_idx = None
        spec = pts
    n_spec = spec.n
    # A huge threshold (everything is an inlier) must not overflow: t² is
    # capped, and the float32 kernel gain kept away from -0 (inf * -0 = NaN
    # for points behind the camera, whose kernel must be 0).
    # A threshold far below float32 resolution (t² underflowing to 0) means
    # exact fits: t² is floored so that the gain -2 / t² stays a finite
    # float32 (an infinite gain times a zero residual would be NaN).
    t2 = min(max(float(threshold) * float(threshold), 1e-38), 1e300)
    gain = _F32(min(-2.0 / t2, -1e-30))
    schedule = DEFAULT_SCHEDULE[lm.name]
    log_miss = math.log1p(-confidence) if confidence < 1.0 else -math.inf

    def quality_order(q: np.ndarray) -> np.ndarray:
        return np.argsort(-(q if spec_idx is None else q[spec_idx]), kind="stable")

    order = quality_order(scores) if scores is not None else None
    first = schedule["first"]
    pools = _pool_sizes(n_spec, m, first) if order is not None else None
    prior_done = not spatial_prior
    A_keep: np.ndarray | None = None
    H_keep: np.ndarray | None = None
    chance = _F32(0.0)
    best: _Best | None = None
    drawn = 0
    size = first
    while drawn < max_iters:
        size = max(1, min(size, max_iters - drawn))
        new = _draw(lm, spec, size, rng, pools, order)
        drawn += size
        pools = order = None  # later rounds are uniform: the bound below assumes it
        if new.shape[0]:
            A_new = lm.score_sq(new, spec)
            # The round's strongest hypothesis by the consensus every
            # candidate is compared with (a narrow kernel's row sum would
            # prefer 9 exact matches to 10 good ones).
            msac = np.maximum(_F32(1.0) - A_new * _F32(1.0 / (t2 * _SCORE_WIDTH**2)), _F32(0.0))
            strongest = new[int(np.argmax(msac.sum(axis=1)))]
            A_new *= gain
            np.exp(A_new, out=A_new)
            support = A_new.sum(axis=1)
            if A_keep is None or H_keep is None:
                # Only the first round shows what agreement by chance looks
                # like: the median over hypotheses of each one's mean affinity.
                srt = np.sort(support)
                k = srt.shape[0]
                chance = _F32((0.5 / n_spec) * (float(srt[(k - 1) // 2]) + float(srt[k // 2])))
                A_keep, H_keep = A_new, new
            else:
                A_keep = np.concatenate([A_keep, A_new])
                H_keep = np.concatenate([H_keep, new])
            if A_keep.shape[0] > _SPECTRAL_ROWS:
                # The spectral step sees the strongest hypotheses: the rest sit
                # at the chance level and only dilute the singular pair.
                top = np.argpartition(-A_keep.sum(axis=1), _SPECTRAL_ROWS)[:_SPECTRAL_ROWS]
                A_keep, H_keep = A_keep[top], H_keep[top]
            u, v, _ = _dominant_pair(A_keep - chance)
            if float(u.sum()) + float(v.sum()) < 0:
                u, v = -u, -v
            selected = _spectral_selection(u, v)
            seed = lm.fit(spec, selected) if np.count_nonzero(selected) >= lm.fit_size else None
            for start in (seed, strongest):
                if start is None:
                    continue
                r2 = lm.sq(start, pts)
                if start is strongest and best is not None and _consensus(r2, t2) <= best.score:
                    continue
                params, r2, _ = _refit_reselect(lm, pts, start, t2 * _REFIT_WIDTH**2, r2)
                score = _consensus(r2, t2)
                if best is None or score > best.score:
                    best = _local_optimize(lm, pts, _Best(score, params, r2), t2, rng)
        if best is None:
            if drawn >= _MAX_EMPTY_DRAWS:
                return none  # degenerate data: no minimal sample gives a model
            size = schedule["stage"]
            continue
        count = int(np.count_nonzero(best.r2 <= t2))
        need = _samples_needed(count, n, m, log_miss)
        if drawn >= need:
            break
        if not prior_done and count < _HARD_SHARE * n:
            # A hard problem: rank the matches by neighbourhood consistency
            # too (two KD-trees, so only computed when needed) and draw the
            # next round progressively along the new ranking. The prior is
            # unit free, so it is computed in the working frame.
            prior_done = True
            q = neighbourhood_consistency(data[:, 0:2], data[:, 2:4])
            order = quality_order(q if scores is None else q + scores)
            pools = _pool_sizes(n_spec, m, schedule["stage"] * 4)
            size = schedule["stage"] * 4
            continue
        size = int(min(max(need - drawn, schedule["stage"]), _ROUND_GROWTH * drawn))

    if best is None:
        return none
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
            refit = _refit_reselect(lm, pts, start, t2 * _REFIT_WIDTH**2, raw_r2)
            for params, r2 in ((start, raw_r2), refit[:2]):
                if _consensus(r2[off], t2) > _consensus(best.r2[off], t2):
                    best = _Best(_consensus(r2, t2), params, r2)
    best = _polish(lm, pts, best, t2)
    mask = best.r2 <= t2
    if np.count_nonzero(mask) < m:
        return none
    out = lm.to_pixels(best.params, frame)
    if out is None or not np.all(np.isfinite(out)):
        return none
    return out, mask


def find_homography(
    srcPoints: Any,
    dstPoints: Any,
    method: int = 0,
    ransacReprojThreshold: float = 3.0,
    mask: Any = None,
    maxIters: int = 2000,
    confidence: float = 0.995,
    *,
    scores: Any = None,
    random_state: Any = 0,
    n_hypotheses: int | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Homography between two planes, like ``cv2.findHomography``.

    Parameters
    ----------
    srcPoints, dstPoints : array-like of shape (N, 2) or (N, 1, 2)
        Corresponding points (float32, float64, int or lists).
    method : int, default=0
        ``0`` is cv2's least squares on every point (the mask is all ones);
        any robust method (``cv2.RANSAC``, ``cv2.LMEDS``, ``cv2.RHO``, the
        ``cv2.USAC_*`` flags) runs SCGP.
    ransacReprojThreshold : float, default=3.0
        Largest forward reprojection error ``||dst - H src||`` (pixels) of an
        inlier, as in cv2; also sets the kernel width.
    mask : ignored
        cv2's optional output array; the mask is returned instead.
    maxIters : int, default=2000
        Upper bound on the minimal samples drawn.
    confidence : float, default=0.995
        Sampling stops once, with this probability, at least one drawn
        sample lies entirely in the best inlier set found (RANSAC's bound),
        or after ``maxIters`` samples.
    scores : array-like of shape (N,), optional
        Match qualities, higher is better (see `points_from_matches`):
        hypotheses are drawn progressively from the best matches first.
    random_state : int, numpy Generator or None, default=0
        Seed of the sampling; the default makes results reproducible.
    n_hypotheses : int, optional
        Hypothesis budget; default ``DEFAULT_SCHEDULE["homography"]``.

    Returns
    -------
    H : ndarray of shape (3, 3), float64, or None
        ``dst ~ H src`` with ``H[2, 2] = 1``; None with fewer than 4 points
        or when no model is found.
    mask : ndarray of shape (N, 1), uint8
        1 for inliers (forward error at most the threshold), else 0.

    Raises
    ------
    ValueError
        For malformed input: NaN/inf, wrong shapes, mismatched lengths,
        non-positive threshold.

    Examples
    --------
    >>> import numpy as np
    >>> from scgp_robust.opencv import find_homography
    >>> src = np.random.default_rng(0).uniform(0, 100, (30, 2))
    >>> H, mask = find_homography(src, src + [5.0, -2.0], 8, 3.0)
    >>> np.round(H[:2, 2], 6).tolist(), int(mask.sum())
    ([5.0, -2.0], 30)
    """
    del mask  # compatibility only
    params, m = _fit(
        "homography",
        srcPoints,
        dstPoints,
        ransacReprojThreshold,
        maxIters,
        confidence,
        scores,
        random_state,
        n_hypotheses,
        ("srcPoints", "dstPoints"),
        least_squares=method == 0,
    )
    if params is None:
        return None, m
    return params, m


def _estimate_affine(
    model: str,
    from_: Any,
    to: Any,
    ransacReprojThreshold: float,
    maxIters: int,
    confidence: float,
    refineIters: int,
    scores: Any,
    random_state: Any,
    n_hypotheses: int | None,
) -> tuple[np.ndarray | None, np.ndarray]:
    check_int(refineIters, "refineIters", minimum=0)
    params, m = _fit(
        model,
        from_,
        to,
        ransacReprojThreshold,
        maxIters,
        confidence,
        scores,
        random_state,
        n_hypotheses,
        ("from_", "to"),
    )
    if params is None:
        return None, m
    return params.reshape(2, 3).copy(), m


def estimate_affine_2d(
    from_: Any,
    to: Any,
    inliers: Any = None,
    method: int = _RANSAC,
    ransacReprojThreshold: float = 3.0,
    maxIters: int = 2000,
    confidence: float = 0.99,
    refineIters: int = 10,
    *,
    scores: Any = None,
    random_state: Any = 0,
    n_hypotheses: int | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Full 6-dof affine map between two point sets, like ``cv2.estimateAffine2D``.

    Parameters
    ----------
    from_, to : array-like of shape (N, 2) or (N, 1, 2)
        Corresponding points.
    inliers : ignored
        cv2's optional output array; the mask is returned instead.
    method : int, default=cv2.RANSAC
        Accepted for drop-in compatibility and ignored (always SCGP).
    ransacReprojThreshold : float, default=3.0
        Largest reprojection error ``||to - A [from_; 1]||`` of an inlier.
    maxIters : int, default=2000
        Upper bound on the minimal samples drawn.
    confidence : float, default=0.99
        RANSAC's confidence bound for stopping (see `find_homography`).
    refineIters : int, default=10
        Accepted for compatibility (validated); the final least-squares
        refit of SCGP is exact for this linear model.
    scores, random_state, n_hypotheses
        See `find_homography`.

    Returns
    -------
    A : ndarray of shape (2, 3), float64, or None
        ``to = A [from_; 1]``; None with fewer than 3 points or no model.
    inliers : ndarray of shape (N, 1), uint8

    Raises
    ------
    ValueError
        For malformed input.
    """
    del inliers, method
    return _estimate_affine(
        "affine",
        from_,
        to,
        ransacReprojThreshold,
        maxIters,
        confidence,
        refineIters,
        scores,
        random_state,
        n_hypotheses,
    )


def estimate_affine_partial_2d(
    from_: Any,
    to: Any,
    inliers: Any = None,
    method: int = _RANSAC,
    ransacReprojThreshold: float = 3.0,
    maxIters: int = 2000,
    confidence: float = 0.99,
    refineIters: int = 10,
    *,
    scores: Any = None,
    random_state: Any = 0,
    n_hypotheses: int | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """4-dof similarity (rotation, scale, translation), like ``cv2.estimateAffinePartial2D``.

    Parameters and returns as `estimate_affine_2d`; the 2x3 matrix is
    ``[[s cos a, -s sin a, tx], [s sin a, s cos a, ty]]``. None with fewer
    than 2 points or no model.
    """
    del inliers, method
    return _estimate_affine(
        "partial_affine",
        from_,
        to,
        ransacReprojThreshold,
        maxIters,
        confidence,
        refineIters,
        scores,
        random_state,
        n_hypotheses,
    )


def find_fundamental_mat(
    points1: Any,
    points2: Any,
    method: int = _FM_RANSAC,
    ransacReprojThreshold: float = 3.0,
    confidence: float = 0.99,
    maxIters: Any = 1000,
    mask: Any = None,
    *,
    scores: Any = None,
    random_state: Any = 0,
    n_hypotheses: int | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Fundamental matrix of two views, like ``cv2.findFundamentalMat``.

    Parameters
    ----------
    points1, points2 : array-like of shape (N, 2) or (N, 1, 2)
        Corresponding points, ``[p2, 1] F [p1, 1]^T = 0``.
    method : int, default=cv2.FM_RANSAC
        Accepted for drop-in compatibility and ignored (always SCGP with the
        7-point solver).
    ransacReprojThreshold : float, default=3.0
        Largest Sampson distance (pixels) of an inlier.
    confidence : float, default=0.99
        RANSAC's confidence bound for stopping (see `find_homography`).
    maxIters : int, default=1000
        Upper bound on the minimal samples drawn. An array in this position is
        taken as cv2's older ``mask`` argument (the overload
        ``findFundamentalMat(p1, p2, method, thr, confidence, mask)``).
    mask : ignored
        cv2's optional output array.
    scores, random_state, n_hypotheses
        See `find_homography`.

    Returns
    -------
    F : ndarray of shape (3, 3), float64, or None
        Rank 2, scaled to ``F[2, 2] = 1`` like cv2's RANSAC (unit Frobenius
        norm when ``F[2, 2]`` is ~0); None with fewer than 7 points or no
        model. (cv2 returns ``(None, None)`` below 7 points; the adapter
        returns a zero mask so the mask is always an array.)
    mask : ndarray of shape (N, 1), uint8

    Raises
    ------
    ValueError
        For malformed input.
    """
    del method, mask
    if isinstance(maxIters, np.ndarray) or maxIters is None:
        maxIters = 1000  # cv2's overload with ``mask`` in sixth position
    params, m = _fit(
        "fundamental",
        points1,
        points2,
        ransacReprojThreshold,
        maxIters,
        confidence,
        scores,
        random_state,
        n_hypotheses,
        ("points1", "points2"),
    )
    if params is None:
        return None, m
    return params, m


# cv2 spellings.
findHomography = find_homography
estimateAffine2D = estimate_affine_2d
estimateAffinePartial2D = estimate_affine_partial_2d
findFundamentalMat = find_fundamental_mat


# ------------------------------------------------------------------ matches
def _keypoint_xy(keypoints: Any, name: str) -> np.ndarray:
    """``(K, 2)`` float64 coordinates of cv2.KeyPoint objects or of a point array."""
    if isinstance(keypoints, np.ndarray):
        arr = np.asarray(keypoints, dtype=np.float64)
        if arr.ndim == 3 and arr.shape[1] == 1:
            arr = arr[:, 0]
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(
                f"{name} must be cv2.KeyPoint objects or an (K, 2) array, "
                f"got an array of shape {keypoints.shape}."
            )
        return arr
    try:
        return np.array([kp.pt for kp in keypoints], dtype=np.float64).reshape(-1, 2)
    except (AttributeError, TypeError) as exc:
        raise ValueError(
            f"{name} must be a sequence of cv2.KeyPoint (objects with .pt) or a (K, 2) array."
        ) from exc


def _select_matches(matches: Any, ratio: float | None) -> tuple[list[Any], np.ndarray]:
    """Best match of each item and its quality score (higher is better).

    Items are cv2.DMatch objects (``match`` output) or sequences of them
    (``knnMatch`` output). With at least two neighbours the score is the
    Lowe margin ``1 - d1 / d2``; otherwise it is ``-distance``.
    """
    if isinstance(matches, np.ndarray):
        # (M, 2) index pairs (queryIdx, trainIdx): needs cv2 to build DMatch objects.
        idx = np.asarray(matches)
        if idx.ndim != 2 or idx.shape[1] != 2 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(
                "matches must be a list of cv2.DMatch, knnMatch's list of lists, or an "
                f"(M, 2) integer array of (queryIdx, trainIdx), got shape {idx.shape}."
            )
        cv2 = _require_cv2()
        matches = [cv2.DMatch(int(q), int(t), 0.0) for q, t in idx]
    kept: list[Any] = []
    scores: list[float] = []
    for item in matches:
        if hasattr(item, "queryIdx"):
            best, second = item, None
        else:
            seq = list(item)
            if not seq:
                continue  # knnMatch gives an empty list for an unmatched query
            best = seq[0]
            second = seq[1] if len(seq) > 1 else None
            if not hasattr(best, "queryIdx"):
                raise ValueError("matches must hold cv2.DMatch objects (or lists of them).")
        d1 = float(best.distance)
        if second is not None and float(second.distance) > 0:
            r = d1 / float(second.distance)
            if ratio is not None and not r < ratio:
                continue
            scores.append(1.0 - r)
        else:
            # A plain match (or a lone neighbour) cannot be ratio-tested: kept.
            scores.append(-d1)
        kept.append(best)
    return kept, np.asarray(scores, dtype=np.float64)


def points_from_matches(
    keypoints1: Any,
    keypoints2: Any,
    matches: Sequence[Any],
    *,
    ratio: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Turn keypoints and matches into point arrays and match scores.

    Parameters
    ----------
    keypoints1, keypoints2 : sequence of cv2.KeyPoint or ndarray of shape (K, 2)
        Query and train keypoints.
    matches : list of cv2.DMatch, or knnMatch's list of lists
        With ``knnMatch(..., k=2)`` output the first neighbour is the match
        and the ratio of the two distances gives its score.
    ratio : float, optional
        Lowe's ratio test: keep a knn match only when
        ``d1 < ratio * d2`` (e.g. 0.8). Needs knnMatch output.

    Returns
    -------
    pts1, pts2 : ndarray of shape (N, 2), float64
        Matched points (``queryIdx`` into ``keypoints1``, ``trainIdx`` into
        ``keypoints2``), in the order of ``matches``.
    scores : ndarray of shape (N,)
        Match qualities, higher is better: ``1 - d1 / d2`` for knn matches,
        ``-distance`` for plain ones. Pass them as ``scores=`` to the
        adapters.
    """
    if ratio is not None:
        ratio = check_fraction(ratio, "ratio")
    xy1 = _keypoint_xy(keypoints1, "keypoints1")
    xy2 = _keypoint_xy(keypoints2, "keypoints2")
    kept, scores = _select_matches(matches, ratio)
    q = np.array([m.queryIdx for m in kept], dtype=np.int64)
    t = np.array([m.trainIdx for m in kept], dtype=np.int64)
    if q.size and (
        q.min() < 0 or q.max() >= xy1.shape[0] or t.min() < 0 or t.max() >= xy2.shape[0]
    ):
        raise ValueError("a match refers to a keypoint index out of range.")
    return xy1[q].reshape(-1, 2), xy2[t].reshape(-1, 2), scores


_FILTER_MODELS = {
    "homography": find_homography,
    "affine": estimate_affine_2d,
    "partial_affine": estimate_affine_partial_2d,
    "similarity": estimate_affine_partial_2d,
    "fundamental": find_fundamental_mat,
}


def filter_matches(
    keypoints1: Any,
    keypoints2: Any,
    matches: Sequence[Any],
    model: str = "homography",
    *,
    ratio: float | None = None,
    ransacReprojThreshold: float = 3.0,
    random_state: Any = 0,
    **kwargs: Any,
) -> tuple[list[Any], np.ndarray | None]:
    """Keep the matches consistent with one geometric model.

    Parameters
    ----------
    keypoints1, keypoints2 : sequence of cv2.KeyPoint or ndarray of shape (K, 2)
    matches : list of cv2.DMatch, or knnMatch's list of lists
    model : {"homography", "affine", "partial_affine", "fundamental"}
    ratio : float, optional
        Lowe's ratio test applied first (knnMatch output).
    ransacReprojThreshold : float, default=3.0
    random_state : int, numpy Generator or None, default=0
    **kwargs
        Passed to the adapter (``n_hypotheses``, ``maxIters``, ...).

    Returns
    -------
    inlier_matches : list of cv2.DMatch
        The (best-neighbour) matches that are inliers of the model.
    matrix : ndarray or None
        The model, as the matching adapter returns it.
    """
    if model not in _FILTER_MODELS:
        raise ValueError(f"model must be one of {', '.join(_FILTER_MODELS)}, got {model!r}.")
    if ratio is not None:
        ratio = check_fraction(ratio, "ratio")
    xy1 = _keypoint_xy(keypoints1, "keypoints1")
    xy2 = _keypoint_xy(keypoints2, "keypoints2")
    kept, scores = _select_matches(matches, ratio)
    pts1, pts2, _ = points_from_matches(xy1, xy2, kept)
    fn = _FILTER_MODELS[model]
    M, mask = fn(
        pts1,
        pts2,
        ransacReprojThreshold=ransacReprojThreshold,
        scores=scores if len(kept) else None,
        random_state=random_state,
        **kwargs,
    )
    inl = [m for m, keep in zip(kept, mask.ravel(), strict=True) if keep]
    return inl, M
