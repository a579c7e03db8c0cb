"""Spectral core of SCGP: dominant eigen/singular vectors and their discretization.

This module knows about matrices only (Olson, Walter and Leonard, "Single-Cluster
Spectral Graph Partitioning for Robotics Applications", RSS 2005, Sections III-IV):

* :func:`scgp` -- a square symmetric affinity ``A`` (items by items). The
  dominant eigenvector of ``A`` is the relaxed maximizer of the average
  consensus ``r(v) = vᵀAv / vᵀv``; it is discretized into a boolean set.
* :func:`scgp_rectangular` -- a rectangular affinity ``A`` (hypotheses by
  points, Section IV-E). The dominant singular pair maximizes
  ``2 uᵀAv / (uᵀu + vᵀv)``; both vectors are discretized jointly.

Conventions shared by both functions
------------------------------------
* The iteration is deterministic: it starts from the all-ones vector (plus a
  fixed vector from ``numpy.random.default_rng(0)`` as the second block
  column, or as a fallback when ``A @ ones`` vanishes). No global random state
  is used.
* float32 matrices are never upcast: the iteration vectors are cast to the
  matrix dtype before every product (a float32 matrix times a float64 vector
  would silently copy the matrix on each product). Small reductions are done
  in float64.
* Candidate sets are the prefixes of the indicator sorted in descending order
  (ties keep index order). Among prefixes with equal objective the *larger*
  one is returned; in particular an all-zero matrix selects everything
  (full mask, score 0, uniform indicator, eigen/singular value 0, ambiguity 0).
  The selected set is never empty; in :func:`scgp_rectangular` this holds for
  rows and columns together, while either part alone may be empty (e.g. when
  no row supports the chosen columns, whose objective is then 0).
* For a matrix with negative entries (typical after removing the chance level
  of consistency, Section IV-D) both signs of the indicator are discretized
  and the one whose set scores higher is kept. When the dominant eigenvalue is
  negative the eigenvector *minimized* the metric and marks the outliers
  (Section III-B); the sign flip is exactly the paper's complement of the
  outlier set. The returned indicator is oriented so that the selected set
  holds its largest entries; for a nonnegative matrix this is the Perron
  vector, whose sum is positive.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import as_matrix, check_int, check_threshold, issparse

__all__ = ["SCGPResult", "RectangularSCGPResult", "scgp", "scgp_rectangular"]

# Work arrays in the blocked loops hold about this many matrix elements, so
# that the discretization never allocates a second full-size matrix.
_BLOCK_ELEMS = 1 << 22
_SYM_TILE = 256
_DISCRETIZATIONS = "'optimal', 'fast' or an integer k"


@dataclass(frozen=True, eq=False)
class SCGPResult:
    """Result of :func:`scgp`.

    Attributes
    ----------
    mask : ndarray of bool, shape (N,)
        The selected (inlier) set.
    indicator : ndarray of float, shape (N,)
        Unit-norm continuous indicator (the dominant eigenvector), oriented so
        that the selected set holds its largest entries.
    score : float
        Average consensus ``r(v) = vᵀAv / vᵀv`` of ``mask`` on ``A``.
    eigenvalue : float
        Dominant eigenvalue of ``A`` itself (without ``shift``).
    n_iter : int
        Number of matrix products performed (0 for an all-zero matrix).
    converged : bool
        Whether the iteration met ``tol`` before ``max_iter``.
    ambiguity : float
        ``|λ₂| / |λ₁|`` in [0, 1] (NaN when not computed).
    """

    mask: np.ndarray
    indicator: np.ndarray
    score: float
    eigenvalue: float
    n_iter: int
    converged: bool
    ambiguity: float


@dataclass(frozen=True, eq=False)
class RectangularSCGPResult:
    """Result of :func:`scgp_rectangular`.

    Attributes
    ----------
    row_mask : ndarray of bool, shape (M,)
        Selected rows (hypotheses).
    col_mask : ndarray of bool, shape (N,)
        Selected columns (points).
    row_indicator, col_indicator : ndarray of float, shapes (M,) and (N,)
        Unit-norm dominant left and right singular vectors, jointly oriented
        so that the selected sets hold their largest entries.
    score : float
        ``2 uᵀAv / (uᵀu + vᵀv)`` of the binary masks.
    singular_value : float
        Dominant singular value of ``A``.
    n_iter : int
        Number of iterations (each one product with ``Aᵀ`` and one with ``A``).
    converged : bool
        Whether the iteration met ``tol`` before ``max_iter``.
    ambiguity : float
        ``σ₂ / σ₁`` in [0, 1] (NaN when not computed).
    """

    row_mask: np.ndarray
    col_mask: np.ndarray
    row_indicator: np.ndarray
    col_indicator: np.ndarray
    score: float
    singular_value: float
    n_iter: int
    converged: bool
    ambiguity: float


# --------------------------------------------------------------------------
# argument checks


def _check_options(max_iter: Any, tol: Any) -> tuple[int, float]:
    max_iter = check_int(max_iter, "max_iter", minimum=1)
    tol = check_threshold(tol, "tol")
    return max_iter, tol


def _check_discretization(discretization: Any, n: int, what: str) -> str | int:
    if isinstance(discretization, str):
        if discretization in ("optimal", "fast"):
            return discretization
        raise ValueError(
            f"discretization must be {_DISCRETIZATIONS} with 1 <= k <= {n} ({what}), "
            f"got {discretization!r}."
        )
    if isinstance(discretization, numbers.Integral) and not isinstance(discretization, bool):
        k = int(discretization)
        if not 1 <= k <= n:
            raise ValueError(
                f"discretization k must be an integer with 1 <= k <= {n} ({what}), got {k}."
            )
        return k
    raise ValueError(
        f"discretization must be {_DISCRETIZATIONS} with 1 <= k <= {n} ({what}), "
        f"got {discretization!r}."
    )


def _value_range(A: Any) -> tuple[float, float]:
    """Smallest and largest entry (implicit zeros of a sparse matrix included)."""
    if issparse(A):
        data = A.data
        lo = float(data.min()) if data.size else 0.0
        hi = float(data.max()) if data.size else 0.0
        if A.nnz < A.shape[0] * A.shape[1]:
            lo, hi = min(lo, 0.0), max(hi, 0.0)
        return lo, hi
    return float(A.min()), float(A.max())


def _check_symmetric(A: Any, scale: float, name: str = "A") -> None:
    """Raise unless ``A`` equals its transpose up to a tolerance relative to max |A|."""
    if scale == 0.0:
        return
    tol = float(np.sqrt(np.finfo(A.dtype).eps)) * scale
    if issparse(A):
        diff = (A - A.T).tocsr()
        worst = float(np.abs(diff.data).max()) if diff.nnz else 0.0
    else:
        # Square tiles keep the transposed reads cache friendly and avoid an
        # N x N temporary (A - A.T on N = 5000 costs ~10x more).
        n = A.shape[0]
        worst = 0.0
        for i in range(0, n, _SYM_TILE):
            for j in range(i, n, _SYM_TILE):
                d = np.subtract(A[i : i + _SYM_TILE, j : j + _SYM_TILE],
                                A[j : j + _SYM_TILE, i : i + _SYM_TILE].T)
                worst = max(worst, float(d.max()), float(-d.min()))
                if worst > tol:
                    break
            if worst > tol:
                break
    if worst > tol:
        raise ValueError(
            f"{name} must be symmetric (|A - A.T| <= {tol:.3g}, relative to max |A| = "
            f"{scale:.3g}); found a difference of {worst:.3g}. Use scgp_rectangular for "
            "non-symmetric or rectangular affinities."
        )



def _rescale_if_huge(A: Any, scale: float) -> tuple[Any, float]:
    """Scale ``A`` by a power of two when its products could overflow or underflow.

    Products and norms of the iteration grow like ``max|A| * size``; past
    about the square root of the largest float they overflow (to inf, with
    warnings), and below the square root of the smallest normal float the
    squared norms underflow to 0. Such a matrix is replaced by a copy scaled
    by an exact power of two (``ldexp``, no rounding), which leaves every
    set and indicator unchanged; the returned factor scales the score and
    eigen/singular value back. Ordinary matrices are returned as they are
    (no copy).
    """
    info = np.finfo(A.dtype)
    high = float(np.sqrt(info.max)) / (4.0 * max(A.shape))
    low = float(np.sqrt(info.tiny)) * 4.0 * max(A.shape)
    if scale == 0.0 or low <= scale <= high:
        return A, 1.0
    exponent = int(np.frexp(scale)[1]) - 1
    if issparse(A):
        M = A.tocsr(copy=True)
        M.data = np.ldexp(M.data, -exponent).astype(A.dtype, copy=False)
    else:
        M = np.ldexp(A, -exponent).astype(A.dtype, copy=False)
    return M, math.ldexp(1.0, exponent)


# --------------------------------------------------------------------------
# iteration helpers


def _orthonormalize(Z: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the columns of ``Z`` (float64), same column count.

    Columns that vanish or are linearly dependent are replaced by fallback
    columns, so an all-zero product (``A @ ones == 0``, or a zero matrix)
    still leaves a valid basis to iterate on.
    """
    n, b = Z.shape
    basis: list[np.ndarray] = []
    for c in list(Z.T) + list(fallback.T):
        if len(basis) == b:
            break
        x = np.array(c, dtype=np.float64)
        n0 = float(np.linalg.norm(x))
        if n0 == 0.0 or not np.isfinite(n0):
            continue
        for _ in range(2):  # twice is enough (Kahan), once is not for near-parallel columns
            for q in basis:
                x -= (q @ x) * q
        nx = float(np.linalg.norm(x))
        if nx <= 1e-12 * n0:
            continue
        basis.append(x / nx)
    return np.column_stack(basis)


def _start_block(n: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    fallback = rng.standard_normal((n, max(3, b + 1)))
    start = np.column_stack([np.ones(n), fallback[:, : max(1, b - 1)]])[:, :b]
    return _orthonormalize(start, fallback[:, b - 1 :]), fallback


def _order_by_magnitude(values: np.ndarray, rtol: float) -> np.ndarray:
    """Indices sorting ``values`` by decreasing magnitude; near-ties put positive first.

    Without the tie rule a spectrum like ±λ (bipartite graphs) would swap the
    leading Ritz pair from one iteration to the next and never converge.
    """
    order = np.argsort(-np.abs(values), kind="stable")
    if values.size == 2:
        a, b = values[order]
        if abs(abs(a) - abs(b)) <= rtol * max(abs(a), abs(b)) and b > a:
            order = order[::-1]
    return order


def _vec_change(u: np.ndarray, prev: np.ndarray | None) -> float:
    if prev is None:
        return np.inf
    return float(min(np.linalg.norm(u - prev), np.linalg.norm(u + prev)))


def _matmul(A: Any, Q: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """``A @ Q`` as float64, with ``Q`` cast to the matrix dtype first.

    Casting the (small) vectors instead of the matrix keeps a float32 matrix
    float32: float32 @ float64 would silently copy the whole matrix.
    """
    Qt = Q.T.astype(dtype)
    if issparse(A):
        return np.asarray(A @ Qt.T, dtype=np.float64).reshape(A.shape[0], Q.shape[1])
    # b contiguous matrix-vector products beat one (n, b) product with
    # OpenBLAS (measured 2-4x for b = 2 and float32).
    return np.column_stack([A @ q for q in Qt]).astype(np.float64)


# Relative change of the second Ritz value (against the first) below which
# the ambiguity estimate counts as settled.
_SECOND_RTOL = 1e-4

# With a block of two, stop no earlier than this: when the all-ones start is
# itself an eigenvector (a regular graph, two equal cliques) the leading pair
# is converged at once, before the second vector has seen any product.
_MIN_BLOCK_ITER = 3


def _sym_iteration(
    A: Any, shift: float, b: int, max_iter: int, tol: float
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Block power iteration with Rayleigh-Ritz on ``A + shift I``.

    Returns the Ritz values of ``A + shift I`` (by decreasing magnitude), the
    leading Ritz vector, the iteration count and the convergence flag.
    Converged means the leading vector changed by less than ``tol`` (up to
    sign) or its relative residual ``|Au - θu| / |θ|`` is below ``tol``; the
    latter also stops the iteration inside an exactly repeated eigenvalue,
    where the leading vector is free to rotate. A block runs at least
    ``_MIN_BLOCK_ITER`` iterations. The second Ritz value is a lower bound on
    ``|λ₂|`` that converges quickly when λ₂ is isolated (a competing cluster);
    inside a continuous bulk of eigenvalues it converges slowly and is not
    waited for.
    """
    n = A.shape[0]
    dtype = A.dtype
    tie_rtol = 1e3 * float(np.finfo(dtype).eps)
    Q, fallback = _start_block(n, b)
    prev = None
    theta = np.zeros(b)
    u = Q[:, 0]
    converged = False
    it = 0
    prev_second = np.inf
    for it in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        Z = _matmul(A, Q, dtype)
        if shift:
            Z += shift * Q
        H = Q.T @ Z
        H = 0.5 * (H + H.T)
        theta, W = np.linalg.eigh(H)
        order = _order_by_magnitude(theta, tie_rtol)
        theta, W = theta[order], W[:, order]
        U = Q @ W
        AU = Z @ W
        u = U[:, 0]
        resid = float(np.linalg.norm(AU[:, 0] - theta[0] * u))
        change = _vec_change(u, prev)
        # The leading vector can settle long before the second Ritz value
        # (repeated or sign-mirrored second eigenvalues): wait for both.
        second_settled = b == 1 or abs(theta[1] - prev_second) <= _SECOND_RTOL * abs(theta[0])
        settled = b == 1 or (it >= _MIN_BLOCK_ITER and second_settled)
        prev = u
        prev_second = theta[1] if b > 1 else 0.0
        # theta == 0 means the start lies in the null space (A @ ones == 0),
        # not that it is converged: A itself is nonzero here.
        if (change < tol or resid <= tol * abs(theta[0]) != 0.0) and settled:
            converged = True
            break
        Q = _orthonormalize(AU, fallback)
    return theta, u, it, converged


def _rect_iteration(
    A: Any, b: int, max_iter: int, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]:
    """Block alternating power iteration (``v ← Aᵀu``, ``u ← Av``) with a small SVD.

    Returns the Ritz singular values, the leading left and right vectors,
    the iteration count and the convergence flag (see :func:`_sym_iteration`).
    """
    m, n = A.shape
    dtype = A.dtype
    At = A.T
    Qu, fb_u = _start_block(m, b)
    fb_v = np.random.default_rng(1).standard_normal((n, 2))
    prev_u = prev_v = None
    s = np.zeros(b)
    u = Qu[:, 0]
    v = np.zeros(n)
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        Qv = _orthonormalize(_matmul(At, Qu, dtype), fb_v)
        Y = _matmul(A, Qv, dtype)
        B = Qu.T @ Y
        Wu, s, WvT = np.linalg.svd(B)
        Wv = WvT.T
        u = Qu @ Wu[:, 0]
        v = Qv @ Wv[:, 0]
        AV = Y @ Wv
        resid = float(np.linalg.norm(AV[:, 0] - s[0] * u))
        if prev_u is None:
            change = np.inf
        else:
            # u and v flip sign together (their product fixes uᵀAv > 0).
            sgn = 1.0 if u @ prev_u + v @ prev_v >= 0 else -1.0
            change = float(max(np.linalg.norm(u - sgn * prev_u),
                               np.linalg.norm(v - sgn * prev_v)))
        settled = b == 1 or it >= _MIN_BLOCK_ITER
        prev_u, prev_v = u, v
        if (change < tol or resid <= tol * s[0]) and settled:
            converged = True
            break
        Qu = _orthonormalize(AV, fb_u)
    return s, u, v, it, converged


# Dense affinities whose smaller side is at most this are solved directly
# (LAPACK on the smaller Gram matrix): for 40 hypotheses by 200 points the
# alternating iteration's ~25 steps of Python-level block products cost
# ~1.5 ms, the 40x40 eigen-decomposition ~0.05 ms.
_DIRECT_SIDE = 256


def _rect_direct(A: np.ndarray, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``b`` leading singular values and the leading pair of a small dense ``A``.

    From the eigen-decomposition of the smaller Gram matrix, in float64:
    ``A Aᵀ = U S² Uᵀ`` gives ``u`` and ``v = Aᵀu / σ`` (or the transpose).
    Exact where the iteration converges; with a repeated leading value any
    vector of its space is a valid answer for both.
    """
    A64 = np.asarray(A, dtype=np.float64)
    m, n = A64.shape
    tall = m > n
    G = A64.T @ A64 if tall else A64 @ A64.T
    w, W = np.linalg.eigh(G)
    w = np.maximum(w[::-1], 0.0)
    s = np.sqrt(w[:b])
    x = W[:, -1]
    y = (A64 @ x) if tall else (A64.T @ x)
    ny = float(np.linalg.norm(y))
    if ny > 0:
        y = y / ny
    u, v = (y, x) if tall else (x, y)
    return s, u, v


def _orient(*vectors: np.ndarray) -> tuple[np.ndarray, ...]:
    """Flip all vectors together so their joint sum is positive."""
    total = sum(float(x.sum()) for x in vectors)
    if total == 0.0:
        flat = np.concatenate(vectors)
        nz = np.flatnonzero(flat)
        total = float(flat[nz[0]]) if nz.size else 1.0
    if total < 0:
        return tuple(-x for x in vectors)
    return vectors


def _normalize(x: np.ndarray) -> np.ndarray:
    nrm = float(np.linalg.norm(x))
    return x / nrm if nrm > 0 else np.full(x.shape, 1.0 / np.sqrt(x.size))


def _best_prefix(curve: np.ndarray) -> int:
    """Index of the maximum; among equal maxima the last one (the larger set)."""
    return int(curve.size - 1 - np.argmax(curve[::-1]))


def _descending(x: np.ndarray) -> np.ndarray:
    return np.argsort(-x, kind="stable")


def _coo_parts(A: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    return rows, A.indices, A.data


# --------------------------------------------------------------------------
# square discretization


def _square_numerators(A: Any, order: np.ndarray) -> np.ndarray:
    """``vᵀAv`` of every prefix of ``order`` in O(N²) (dense) or O(nnz) (sparse).

    Eqn. 7: adding item j to the prefix raises the numerator by
    ``2 A[j, prefix].sum() + A[j, j]``.
    """
    n = order.size
    pos = np.empty(n, dtype=np.intp)
    pos[order] = np.arange(n)
    if issparse(A):
        rows, cols, data = _coo_parts(A)
        # Each stored entry enters when the later of its two items joins.
        step = np.maximum(pos[rows], pos[cols])
        incr = np.bincount(step, weights=data, minlength=n)
    else:
        incr = np.empty(n)
        in_prefix = np.zeros(n, dtype=A.dtype)
        # The cap bounds the (bs, bs) float64 diagonal block as well.
        bs = max(1, min(n, _BLOCK_ELEMS // n, 512))
        for a0 in range(0, n, bs):
            idx = order[a0 : a0 + bs]
            rows = A[idx]  # permuted row block; columns stay in original order
            before = (rows @ in_prefix).astype(np.float64)
            inner = rows[:, idx].astype(np.float64)
            lower = np.tril(inner, -1).sum(axis=1)
            incr[a0 : a0 + idx.size] = 2.0 * (before + lower) + np.diag(inner)
            in_prefix[idx] = 1
    return np.cumsum(incr)


def _square_score(A: Any, mask: np.ndarray) -> float:
    k = int(mask.sum())
    if k == 0:
        return 0.0
    idx = np.flatnonzero(mask)
    if issparse(A):
        return float(A[idx][:, idx].sum(dtype=np.float64)) / k
    v = mask.astype(A.dtype)
    return float(np.dot((A @ v).astype(np.float64), mask)) / k


def _square_optimal(
    A: Any, u: np.ndarray, both: bool, prefer_flip: bool
) -> tuple[np.ndarray, float, bool]:
    """Best prefix of ``u`` (and, if ``both``, of ``-u``): mask, score, flipped."""
    n = u.size
    order = _descending(u)
    num = _square_numerators(A, order)
    curve = num / np.arange(1, n + 1)
    k = _best_prefix(curve) + 1
    chosen, score, flipped = order[:k], float(curve[k - 1]), False
    if both:
        comp = _complement_curve(num, _row_sums(A)[order], float(num[-1]), double=False)
        s = _best_prefix(comp) + 1
        score_c = float(comp[s - 1])
        if score_c > score or (score_c == score and prefer_flip):
            chosen, score, flipped = order[n - s :], score_c, True
    mask = np.zeros(n, dtype=bool)
    mask[chosen] = True
    return mask, score, flipped


def _square_select(A: Any, x: np.ndarray, mode: str | int) -> tuple[np.ndarray, float]:
    """Mask and score of one orientation ``x`` for ``"fast"`` or an integer k."""
    n = x.size
    order = _descending(x)
    mask = np.zeros(n, dtype=bool)
    if mode == "fast":
        # Section IV-B: r with A replaced by its rank-1 approximation u uᵀ,
        # i.e. (uᵀv)² / vᵀv; a negative overlap is clipped since it only
        # arises for the flipped sign, where it means "anti-aligned".
        c = np.maximum(np.cumsum(x[order]), 0.0)
        k = _best_prefix(c * c / np.arange(1, n + 1)) + 1
    else:
        k = int(mode)
    mask[order[:k]] = True
    return mask, _square_score(A, mask)


# --------------------------------------------------------------------------
# rectangular discretization


def _rect_numerators(A: Any, order: np.ndarray, m: int, n: int) -> np.ndarray:
    """``2 uᵀAv`` of every prefix of ``order`` over the M + N items.

    Item ``t < m`` is row ``t``, item ``m + j`` is column ``j``. An entry
    ``A[i, j]`` enters the numerator (twice) at the step where the later of
    row i and column j joins, so the numerator increments are a row part
    ``S_row[i] = A[i, earlier columns].sum()`` and a column part
    ``S_col[j] = A[earlier rows, j].sum()``; together O(MN).
    """
    total = m + n
    pos = np.empty(total, dtype=np.intp)
    pos[order] = np.arange(total)
    pr, pc = pos[:m], pos[m:]
    if issparse(A):
        rows, cols, data = _coo_parts(A)
        step = np.maximum(pr[rows], pc[cols])
        incr = 2.0 * np.bincount(step, weights=data, minlength=total)
    else:
        row_order = order[order < m]
        col_order = order[order >= m] - m
        pc_sorted = pc[col_order]
        s_row = np.zeros(m)
        s_col = np.zeros(n)
        col_before = np.zeros(n, dtype=A.dtype)
        n_before = 0
        # Small row blocks keep the exactly-masked part (columns interleaved
        # with a block's rows, at most N per block) cheap: its total is bs * N.
        bs = max(1, min(m, _BLOCK_ELEMS // n, 128))
        ones = np.ones(bs, dtype=A.dtype)
        for a0 in range(0, m, bs):
            idx = row_order[a0 : a0 + bs]
            lo, hi = pr[idx[0]], pr[idx[-1]]
            # Columns before the block's first row count for every row of the
            # block, columns after its last row count for every column; only
            # columns interleaved with the block's rows need an exact mask.
            c_lo = int(np.searchsorted(pc_sorted, lo))
            c_hi = int(np.searchsorted(pc_sorted, hi))
            col_before[col_order[n_before:c_lo]] = 1
            n_before = c_lo
            rows = A[idx]
            s_row[idx] = rows @ col_before
            after = col_order[c_hi:]
            if after.size:
                s_col[after] += (ones[: idx.size] @ rows)[after]
            mixed = col_order[c_lo:c_hi]
            if mixed.size:
                sub = rows[:, mixed]
                part = sub * (pc[mixed][None, :] < pr[idx][:, None])
                s_row[idx] += part.sum(axis=1, dtype=np.float64)
                s_col[mixed] += sub.sum(axis=0, dtype=np.float64) - part.sum(
                    axis=0, dtype=np.float64)
        incr = np.empty(total)
        incr[pr] = 2.0 * s_row
        incr[pc] = 2.0 * s_col
    return np.cumsum(incr)


def _complement_curve(num: np.ndarray, mass: np.ndarray, total: float, double: bool) -> np.ndarray:
    """Objective of the complements of all prefixes, indexed by complement size.

    Removing the first ``j`` items (prefix numerator ``num[j-1]``, summed item
    masses ``R_j``) leaves ``T - 2 R_j + num[j-1]`` (square, item mass = row
    sum) or ``2 (T - R_j) + num[j-1]`` (rectangular, mass = row or column
    sum). The complements are the prefixes of the flipped indicator, so both
    signs cost a single O(N²) pass plus O(N) here. Entry ``s - 1`` is the
    complement of size ``s``.
    """
    n = num.size
    removed = np.concatenate([[0.0], np.cumsum(mass)[:-1]])
    kept = np.concatenate([[0.0], num[:-1]])
    body = 2.0 * (total - removed) if double else total - 2.0 * removed
    return ((body + kept) / (n - np.arange(n)))[::-1]


def _row_sums(A: Any) -> np.ndarray:
    if issparse(A):
        return np.asarray(A.sum(axis=1, dtype=np.float64)).ravel()
    return (A @ np.ones(A.shape[1], dtype=A.dtype)).astype(np.float64)


def _col_sums(A: Any) -> np.ndarray:
    if issparse(A):
        return np.asarray(A.sum(axis=0, dtype=np.float64)).ravel()
    return (np.ones(A.shape[0], dtype=A.dtype) @ A).astype(np.float64)


def _col_sums_of_rows(A: Any, col_mask: np.ndarray) -> np.ndarray:
    """``A[:, col_mask].sum(axis=1)`` in float64 without copying columns."""
    w = col_mask.astype(A.dtype)
    return np.asarray(A @ w, dtype=np.float64).ravel()


def _rect_score(A: Any, row_mask: np.ndarray, col_mask: np.ndarray) -> float:
    denom = int(row_mask.sum()) + int(col_mask.sum())
    if denom == 0 or not row_mask.any() or not col_mask.any():
        return 0.0
    return 2.0 * float(_col_sums_of_rows(A, col_mask)[row_mask].sum()) / denom


def _rect_optimal(
    A: Any, x: np.ndarray, y: np.ndarray, both: bool
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Best joint prefix of ``[x; y]`` (and of ``-[x; y]`` if ``both``)."""
    m, n = x.size, y.size
    order = _descending(np.concatenate([x, y]))
    num = _rect_numerators(A, order, m, n)
    curve = num / np.arange(1, m + n + 1)
    k = _best_prefix(curve) + 1
    chosen, score, flipped = order[:k], float(curve[k - 1]), False
    if both:
        mass = np.concatenate([_row_sums(A), _col_sums(A)])[order]
        comp = _complement_curve(num, mass, 0.5 * float(num[-1]), double=True)
        s = _best_prefix(comp) + 1
        if comp[s - 1] > score:
            chosen, score, flipped = order[m + n - s :], float(comp[s - 1]), True
    row_mask = np.zeros(m, dtype=bool)
    col_mask = np.zeros(n, dtype=bool)
    row_mask[chosen[chosen < m]] = True
    col_mask[chosen[chosen >= m] - m] = True
    if not (row_mask.any() and col_mask.any()):
        score = 0.0  # exactly, not the rounding left in a complement's curve
    return row_mask, col_mask, score, flipped


def _rect_select(
    A: Any, x: np.ndarray, y: np.ndarray, mode: str | int
) -> tuple[np.ndarray, np.ndarray, float]:
    """Masks and score of one joint orientation for ``"fast"`` or an integer k."""
    m, n = x.size, y.size
    if isinstance(mode, int):
        col_mask = np.zeros(n, dtype=bool)
        col_mask[_descending(y)[:mode]] = True
        # With the columns fixed, the best row set is a prefix of the rows
        # sorted by their support s_i = A[i, cols].sum(): exactly the rows whose
        # marginal contribution 2 s_i - f* is positive at the optimum f*.
        s = _col_sums_of_rows(A, col_mask)
        r_order = _descending(s)
        curve = 2.0 * np.concatenate([[0.0], np.cumsum(s[r_order])])
        curve /= np.arange(mode, mode + m + 1)
        j = _best_prefix(curve)
        row_mask = np.zeros(m, dtype=bool)
        row_mask[r_order[:j]] = True
        return row_mask, col_mask, float(curve[j])
    w = np.concatenate([x, y])
    order = _descending(w)
    # Rank-1 approximation A ≈ σ u vᵀ in the joint objective:
    # 2σ (uᵀa)(vᵀb) / (|a| + |b|), with negative overlaps clipped.
    is_row = order < m
    ws = w[order]
    cu = np.maximum(np.cumsum(np.where(is_row, ws, 0.0)), 0.0)
    cv = np.maximum(np.cumsum(np.where(is_row, 0.0, ws)), 0.0)
    k = _best_prefix(cu * cv / np.arange(1, m + n + 1)) + 1
    chosen = order[:k]
    row_mask = np.zeros(m, dtype=bool)
    col_mask = np.zeros(n, dtype=bool)
    row_mask[chosen[chosen < m]] = True
    col_mask[chosen[chosen >= m] - m] = True
    return row_mask, col_mask, _rect_score(A, row_mask, col_mask)


# --------------------------------------------------------------------------
# public API


def scgp(
    A: Any,
    *,
    shift: float = 0.0,
    discretization: str | int = "optimal",
    max_iter: int = 100,
    tol: float = 1e-6,
    compute_ambiguity: bool = True,
) -> SCGPResult:
    """Single-cluster spectral graph partitioning of a square symmetric affinity.

    Finds the set ``v`` that (approximately) maximizes the average consensus
    ``r(v) = vᵀAv / vᵀv``: the dominant eigenvector of ``A`` (largest
    ``|eigenvalue|``) is computed by power iteration from the all-ones vector
    and then discretized (Olson et al. 2005, Sections III-IV).

    Parameters
    ----------
    A : array-like or scipy.sparse matrix, shape (N, N)
        Symmetric pairwise affinity (to within ``sqrt(eps) * max|A|`` of the
        matrix dtype). float32 stays float32; other dense numeric input
        becomes float64; sparse input is used in CSR form. ``A`` is never
        modified. The diagonal is used as given (it adds
        ``A[j, j]`` to the numerator of every set containing ``j``; a zero
        diagonal reproduces the paper's ``r(u) = C (n - 1)`` for a clique of
        weight C).
    shift : float, default 0.0
        Iterate on ``A + shift * I`` (Section IV-D, Eqn. 12): same
        eigenvectors, shifted eigenvalues, which changes which eigenvalue
        dominates and how fast the iteration converges. ``eigenvalue``,
        ``score`` and ``ambiguity`` always refer to ``A`` itself.
    discretization : {"optimal", "fast"} or int, default "optimal"
        ``"optimal"``: the prefix of the sorted indicator maximizing ``r``,
        computed incrementally in O(N²) for dense and O(nnz) for sparse ``A``
        (Eqn. 7). ``"fast"``: the O(N log N) approximation of Section IV-B,
        maximizing ``(uᵀv)² / vᵀv``. An integer ``k`` (1 <= k <= N): the ``k``
        largest entries (known set size).
    max_iter : int, default 100
        Maximum number of iterations (matrix products).
    tol : float, default 1e-6
        Stop when the normalized leading vector changes by less than ``tol``
        (up to sign), or its relative residual ``|Au - λu| / |λ|`` drops
        below ``tol``.
    compute_ambiguity : bool, default True
        Iterate on a block of four vectors (orthogonalized at every step, with
        a Rayleigh-Ritz projection) and report ``|λ₂| / |λ₁|`` (Section IV-C).
        This also converges where the two leading eigenvalues are (nearly)
        equal in magnitude, or where λ₂ comes with a mirror ``-λ₂``. ``λ₂`` is
        the second Ritz value once both it and the leading vector settle:
        accurate when λ₂ is isolated (a second cluster competing with the
        first), an underestimate when it lies inside a
        continuous bulk of eigenvalues (noise), where the ambiguity is low
        anyway. ``False`` runs the single-vector power method, at about half
        the cost per iteration, and reports NaN.

    Returns
    -------
    SCGPResult
        ``mask``, ``indicator``, ``score``, ``eigenvalue``, ``n_iter``,
        ``converged``, ``ambiguity``.

    Raises
    ------
    ValueError
        If ``A`` is not a finite, non-empty, square, symmetric real matrix, or
        an option is out of range.

    Notes
    -----
    When the dominant eigenvalue is negative the eigenvector minimized ``r``
    and marks the outliers; the selected set is then taken from the flipped
    indicator, i.e. the complement of the outlier prefixes (Section III-B).
    For a matrix with negative entries both signs are tried and the set with
    the higher ``r`` is kept. Ties between prefixes go to the larger set, so
    an all-zero matrix selects every item.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.zeros((6, 6))
    >>> A[:4, :4] = 1.0                     # a clique of four items
    >>> A[4, 5] = A[5, 4] = 0.5             # a weakly linked pair
    >>> np.fill_diagonal(A, 0.0)
    >>> res = scgp(A)
    >>> res.mask.astype(int)
    array([1, 1, 1, 1, 0, 0])
    >>> round(res.score, 6), round(res.eigenvalue, 6)
    (3.0, 3.0)
    """
    M = as_matrix(A, "A", square=True)
    max_iter, tol = _check_options(max_iter, tol)
    if isinstance(shift, bool) or not isinstance(shift, numbers.Real) or not np.isfinite(shift):
        raise ValueError(f"shift must be a finite real number, got {shift!r}.")
    shift = float(shift)
    n = M.shape[0]
    mode = _check_discretization(discretization, n, "the number of items")
    lo, hi = _value_range(M)
    scale = max(abs(lo), abs(hi))
    _check_symmetric(M, scale)
    M, factor = _rescale_if_huge(M, scale)
    if factor != 1.0:
        lo, hi, scale, shift = lo / factor, hi / factor, scale / factor, shift / factor

    # Four vectors rather than two: a second eigenvalue mirrored by one of the
    # opposite sign (+λ₂ and -λ₂, common in consistency graphs) needs both in
    # the block, or the second Ritz value averages them towards zero.
    b = min(4 if compute_ambiguity else 1, n)
    if scale == 0.0:
        lam = np.zeros(b)
        u = np.full(n, 1.0 / np.sqrt(n))
        n_iter, converged = 0, True
    else:
        theta, u, n_iter, converged = _sym_iteration(M, shift, b, max_iter, tol)
        lam = theta - shift
        u = _orient(_normalize(u))[0]
    lam1 = float(lam[0])

    signed = lo < 0 or lam1 < 0
    # Equal scores follow the eigenvalue sign (negative: u marks the outliers).
    if mode == "optimal":
        best_mask, best_score, flipped = _square_optimal(M, u, signed, lam1 < 0)
        indicator = -u if flipped else u
    else:
        best_mask, best_score = _square_select(M, u, mode)
        indicator = u
        if signed:
            mask2, score2 = _square_select(M, -u, mode)
            if score2 > best_score or (score2 == best_score and lam1 < 0):
                best_mask, best_score, indicator = mask2, score2, -u

    if not compute_ambiguity:
        ambiguity = float("nan")
    elif b < 2 or lam1 == 0.0:
        ambiguity = 0.0
    else:
        ambiguity = float(np.clip(abs(lam[1]) / abs(lam1), 0.0, 1.0))
    return SCGPResult(
        mask=best_mask,
        indicator=indicator,
        score=float(best_score) * factor,
        eigenvalue=lam1 * factor,
        n_iter=int(n_iter),
        converged=bool(converged),
        ambiguity=ambiguity,
    )


def scgp_rectangular(
    A: Any,
    *,
    discretization: str | int = "optimal",
    max_iter: int = 100,
    tol: float = 1e-6,
    compute_ambiguity: bool = True,
) -> RectangularSCGPResult:
    """SCGP of a rectangular (hypotheses by points) affinity (Section IV-E).

    The bipartite graph ``P = [[0, A], [Aᵀ, 0]]`` is never formed: its
    dominant eigenvector is the concatenation of the dominant left and right
    singular vectors of ``A``, found by alternating power iteration
    (``v ← Aᵀu``, ``u ← Av``, normalized) from the all-ones vector. The two
    vectors are discretized jointly to maximize ``2 uᵀAv / (uᵀu + vᵀv)``.

    Parameters
    ----------
    A : array-like or scipy.sparse matrix, shape (M, N)
        Affinity of M hypotheses (rows) to N points (columns). float32 stays
        float32; ``A`` is never modified.
    discretization : {"optimal", "fast"} or int, default "optimal"
        ``"optimal"``: the prefix of the concatenation ``[u; v]`` sorted in
        descending order that maximizes the objective, computed incrementally
        in O(MN) (O(nnz) for sparse ``A``). ``"fast"``: the rank-1
        approximation ``A ≈ σ u vᵀ`` in the objective, i.e. maximize
        ``(uᵀa)(vᵀb) / (|a| + |b|)`` over the same prefixes, O((M+N) log(M+N)).
        An integer ``k`` (1 <= k <= N): keep the ``k`` points (columns) with
        the largest ``v``; the rows are then chosen optimally for those
        columns, which keeps exactly the rows whose contribution
        ``2 A[i, cols].sum()`` exceeds the resulting objective (rows with
        non-positive support are never kept; the row set may be empty).
    max_iter : int, default 100
        Maximum number of iterations (each one product with ``Aᵀ`` and ``A``).
        A dense ``A`` whose smaller side is at most 256 is solved directly
        instead (LAPACK on its smaller Gram matrix: ``n_iter`` 1, converged,
        and an exact ``ambiguity``), where the iteration's Python-level
        steps would cost more than the decomposition.
    tol : float, default 1e-6
        Stop when both normalized vectors change by less than ``tol`` (up to
        a joint sign) or the relative residual ``|Av - σu| / σ`` is below ``tol``.
    compute_ambiguity : bool, default True
        Iterate on a block of two vector pairs and report ``σ₂ / σ₁`` (the
        second Ritz value; see :func:`scgp` for its accuracy). ``False``
        iterates one pair (about half the cost) and reports NaN.

    Returns
    -------
    RectangularSCGPResult
        ``row_mask``, ``col_mask``, ``row_indicator``, ``col_indicator``,
        ``score``, ``singular_value``, ``n_iter``, ``converged``, ``ambiguity``.

    Raises
    ------
    ValueError
        If ``A`` is not a finite, non-empty 2-D real matrix or an option is
        out of range.

    Notes
    -----
    For ``A`` with negative entries both joint signs ``(u, v)`` and
    ``(-u, -v)`` are discretized and the better set is kept. Ties between
    prefixes go to the larger set, so an all-zero ``A`` selects every row
    and column. A set without rows or without columns scores 0, so when no
    joint set has positive consensus (an all-negative ``A``: no point above
    the chance level) the result selects rows only or columns only, with
    ``score`` 0.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.full((4, 6), 0.1)
    >>> A[:2, :3] = 1.0                     # two hypotheses agree on three points
    >>> res = scgp_rectangular(A)
    >>> res.row_mask.astype(int), res.col_mask.astype(int)
    (array([1, 1, 0, 0]), array([1, 1, 1, 0, 0, 0]))
    >>> round(res.score, 6)
    2.4
    """
    M = as_matrix(A, "A")
    max_iter, tol = _check_options(max_iter, tol)
    m, n = M.shape
    mode = _check_discretization(discretization, n, "the number of columns")
    lo, hi = _value_range(M)
    M, factor = _rescale_if_huge(M, max(abs(lo), abs(hi)))
    lo, hi = lo / factor, hi / factor

    b = min(2 if compute_ambiguity else 1, m, n)
    if lo == 0.0 and hi == 0.0:
        s = np.zeros(b)
        u = np.full(m, 1.0 / np.sqrt(m))
        v = np.full(n, 1.0 / np.sqrt(n))
        n_iter, converged = 0, True
    elif isinstance(M, np.ndarray) and min(m, n) <= _DIRECT_SIDE:
        s, u, v = _rect_direct(M, b)
        n_iter, converged = 1, True
        u, v = _orient(_normalize(u), _normalize(v))
    else:
        s, u, v, n_iter, converged = _rect_iteration(M, b, max_iter, tol)
        u, v = _orient(_normalize(u), _normalize(v))
    s1 = float(s[0])

    if mode == "optimal":
        row_mask, col_mask, score, flipped = _rect_optimal(M, u, v, lo < 0)
        row_ind, col_ind = (-u, -v) if flipped else (u, v)
    else:
        row_mask, col_mask, score = _rect_select(M, u, v, mode)
        row_ind, col_ind = u, v
        if lo < 0:
            r2, c2, score2 = _rect_select(M, -u, -v, mode)
            if score2 > score:
                row_mask, col_mask, score, row_ind, col_ind = r2, c2, score2, -u, -v

    if not compute_ambiguity:
        ambiguity = float("nan")
    elif b < 2 or s1 == 0.0:
        ambiguity = 0.0
    else:
        ambiguity = float(np.clip(s[1] / s1, 0.0, 1.0))
    return RectangularSCGPResult(
        row_mask=row_mask,
        col_mask=col_mask,
        row_indicator=row_ind,
        col_indicator=col_ind,
        score=float(score) * factor,
        singular_value=s1 * factor,
        n_iter=int(n_iter),
        converged=bool(converged),
        ambiguity=ambiguity,
    )
