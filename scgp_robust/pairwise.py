"""Square pairwise consistency of rigid correspondences, and its SCGP.

Two correspondences ``(p_i, q_i)`` and ``(p_j, q_j)`` that both obey one
rigid motion preserve their distance: ``‖p_i − p_j‖ = ‖q_i − q_j‖``. The
affinity between them is a kernel of the length discrepancy

    r_ij = | ‖p_i − p_j‖ − ‖q_i − q_j‖ |,

the paper's data-association use of SCGP (Section V-C) with a continuous
consistency instead of a boolean one. Wrong correspondences are consistent
with each other only by chance, but there are many of them: summed over
all pairs that chance level outweighs a small inlier cluster (the "DC
offset" of Section IV-D, inequality (11)). We subtract it: every
off-diagonal entry loses the mean off-diagonal affinity ``c``, so that
only consistency *above chance* counts and the matrix becomes signed,

    A = K − c (11ᵀ − I),   diag(A) = 0.

Memory
------
``K`` correspondences give ``K²`` pairs (TEASER++ needed ~50 GB at 30 000).
The kernel matrix is never held in float64. It is computed in float32 row
blocks (distances by the ``‖a‖² + ‖b‖² − 2 a·b`` identity on centred
coordinates, a BLAS product) and stored in one of three ways, the first
that fits ``memory_budget``:

``"dense"``
    the signed float32 matrix (``4 K²`` bytes);
``"sparse"``
    the strict upper triangle ``U`` of the truncated kernel as float32 CSR
    panels (the kernels have compact support, so most wrong pairs are
    exact zeros; ``K = U + Uᵀ``, so half of them are stored), with the
    offset applied implicitly as a rank-one correction;
``"implicit"``
    nothing stored: every product with ``A`` recomputes the blocks of the
    upper triangle (matrix-free, ``O(K)`` memory, ``O(K²/2)`` kernel
    evaluations per product). The power iteration multiplies its two
    vectors (dominant and second eigenvector) in one pass, and its first
    product is the pass that sums the kernel for the chance level.

All three give the same matrix, so the results agree up to float32
summation order; the sums are added in a fixed order of row ranges, so
they do not depend on the number of threads.

Measured (`benchmarks/scale.py`, 5 % correct matches): at K = 20 000 the
sparse panels take 36 MiB (a peak of 49 MiB while built) where the dense
matrix takes 1.5 GiB; at K = 50 000 the sparse build peaks at 253 MiB,
within the default budget, where the dense matrix takes 9.3 GiB.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ._threads import (
    _cpu_count,  # noqa: F401 - re-exported, as before the move
    limit_threads,
    pairwise_threads,
    thread_pool,
)
from ._validation import as_point_pairs, check_int, check_threshold
from .spectral import _best_prefix

__all__ = [
    "DEFAULT_MEMORY_BUDGET",
    "PAIRWISE_KERNELS",
    "PairwiseAffinity",
    "PairwiseSCGPResult",
    "rigid_length_affinity",
    "pairwise_scgp",
    "shuffled_chance_level",
    "single_threaded_blas",
    "limit_threads",
    "pairwise_threads",
]

#: Default memory budget for the pairwise affinity, in bytes (512 MiB).
DEFAULT_MEMORY_BUDGET = 512 * 2**20

#: Kernels ``k(r)`` of the length discrepancy ``r`` with threshold ``t``:
#: ``"gaussian"`` ``exp(−2 r²/t²)`` (σ = t/2) truncated to zero beyond
#: ``r = 1.5 t`` (where it is 0.011); ``"quadratic"`` ``max(0, 1 − r²/t²)``;
#: ``"binary"`` ``r ≤ t``. All have compact support, which is what makes the
#: sparse storage exact.
PAIRWISE_KERNELS = ("gaussian", "quadratic", "binary")
_GAUSSIAN_CUTOFF = 1.5

# Rows per block are chosen so that one block's float32 temporaries stay
# near this many bytes: large enough for BLAS and ufunc efficiency, small
# enough to stay in cache and to keep the working set bounded.
_BLOCK_BYTES = 4 * 2**20

# Relative float32 rounding of the ‖a‖² + ‖b‖² − 2ab identity; above this
# ratio of (scene extent / threshold) the distances are computed from
# coordinate differences instead (slower, exact to float32 rounding).
_GEMM_MAX_EXTENT_RATIO = 2000.0

# Largest scene extent, in thresholds, of the float32 kernel: coordinate
# differences up to twice this, squared and summed over three axes, stay
# below float32's maximum (3.4e38). Float32 resolves lengths to about 1e-7
# of the extent, so far below this ratio the kernel can no longer tell one
# threshold apart anyway; beyond it the coordinates would overflow.
_MAX_EXTENT_RATIO = 1e18


_CONTROLLER = None


def _controller():
    global _CONTROLLER
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER


def single_threaded_blas() -> contextlib.AbstractContextManager:
    """A context in which BLAS runs on one thread.

    Our products are thin (K × 5 by 5 × K, or matrix-vector): a threaded
    BLAS spends more time waking and spinning its threads than computing,
    and it competes with our own block threads. threadpoolctl ships with
    scikit-learn; without it this is a no-op.
    """
    try:
        return _controller().limit(limits=1, user_api="blas")
    except Exception:  # pragma: no cover - threadpoolctl missing or broken
        return contextlib.nullcontext()


# Below this many matrix entries in a call, threads cost more than they save.
_THREAD_MIN_ENTRIES = 1 << 22


def _map_blocks(fn: Callable[[int, int], object], n_rows: int, block: int) -> list:
    """Apply ``fn(start, stop)`` to row blocks, results in block order.

    Large calls (by rows x rows entries) run in a persistent thread pool of
    `pairwise_threads` threads: numpy's ufuncs and BLAS release the GIL, so
    the blocks overlap; collecting results in block order keeps every
    reduction deterministic, whatever the number of threads.
    """
    bounds = [(s, min(n_rows, s + block)) for s in range(0, n_rows, block)]
    return _map_ranges(fn, bounds, n_rows * n_rows)


def _map_ranges(
    fn: Callable[[int, int], object], bounds: list[tuple[int, int]], n_entries: int
) -> list:
    """`_map_blocks` over given ``(start, stop)`` ranges touching ``n_entries`` entries."""
    if len(bounds) == 1 or n_entries < _THREAD_MIN_ENTRIES:
        return [fn(s, e) for s, e in bounds]
    n_threads = pairwise_threads()
    if n_threads == 1:
        return [fn(s, e) for s, e in bounds]
    return list(thread_pool(n_threads).map(lambda se: fn(*se), bounds))


# Row ranges of the upper triangle processed as one task (one partial sum,
# one sparse panel). A fixed count, not one per thread, so that the sums are
# added in the same order whatever the number of threads; 16 keeps the
# threads busy to the end and a sparse panel's build-time copy small.
_N_TASKS = 16


def _triangle_tasks(n: int) -> list[tuple[int, int]]:
    """Row ranges holding about equal shares of the strict upper triangle."""
    work = np.cumsum(np.arange(n - 1, -1, -1, dtype=np.float64))  # entries up to row i
    cuts = np.searchsorted(work, work[-1] * np.arange(1, _N_TASKS) / _N_TASKS) + 1
    edges = np.unique(np.r_[0, np.minimum(cuts, n), n])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _upper_rows(n: int, start: int) -> int:
    """Rows of an upper-triangle block starting at ``start`` that fit `_BLOCK_BYTES`."""
    return int(max(1, _BLOCK_BYTES // (8 * max(1, n - start))))


class _KernelRows:
    """Computes float32 rows of the (unsigned, zero-diagonal) length-consistency kernel."""

    def __init__(self, P: np.ndarray, Q: np.ndarray, threshold: float, kernel: str):
        if kernel not in PAIRWISE_KERNELS:
            raise ValueError(
                f"kernel must be one of {', '.join(PAIRWISE_KERNELS)}, got {kernel!r}."
            )
        self.n = P.shape[0]
        self.kernel = kernel
        self.threshold = threshold
        Pc = P - P.mean(axis=0)
        Qc = Q - Q.mean(axis=0)
        extent = float(max(np.abs(Pc).max(initial=0.0), np.abs(Qc).max(initial=0.0)))
        if extent > _MAX_EXTENT_RATIO * threshold:
            raise ValueError(
                f"threshold {threshold:g} is too small for points of extent {extent:g}: the "
                f"consistency kernel works in float32 units of the threshold and holds at "
                f"most {_MAX_EXTENT_RATIO:g} of them; use a threshold of at least "
                f"{extent / _MAX_EXTENT_RATIO:g}."
            )
        self.use_gemm = extent <= _GEMM_MAX_EXTENT_RATIO * threshold
        # Work in units of the threshold: the kernel then depends on r alone.
        self.P = (Pc / threshold).astype(np.float32)
        self.Q = (Qc / threshold).astype(np.float32)
        if self.use_gemm:
            ones = np.ones((self.n, 1), dtype=np.float32)
            pn = np.einsum("ij,ij->i", self.P, self.P)[:, None].astype(np.float32)
            qn = np.einsum("ij,ij->i", self.Q, self.Q)[:, None].astype(np.float32)
            # [p, |p|², 1] · [−2p, 1, |p|²]ᵀ = |p_i|² − 2 p_i·p_j + |p_j|²
            self.Pl = np.hstack([self.P, pn, ones])
            self.Pr = np.ascontiguousarray(np.hstack([-2.0 * self.P, ones, pn]).T)
            self.Ql = np.hstack([self.Q, qn, ones])
            self.Qr = np.ascontiguousarray(np.hstack([-2.0 * self.Q, ones, qn]).T)
        self.support = _GAUSSIAN_CUTOFF if kernel == "gaussian" else 1.0

    def subset(self, order: np.ndarray) -> _KernelRows:
        """The same kernel restricted to the correspondences ``order``, in that order."""
        sub = object.__new__(_KernelRows)
        sub.__dict__.update(self.__dict__)
        sub.n = int(order.shape[0])
        sub.P = self.P[order]
        sub.Q = self.Q[order]
        if self.use_gemm:
            sub.Pl = self.Pl[order]
            sub.Pr = np.ascontiguousarray(self.Pr[:, order])
            sub.Ql = self.Ql[order]
            sub.Qr = np.ascontiguousarray(self.Qr[:, order])
        return sub

    def block_rows(self) -> int:
        return int(max(1, min(self.n, _BLOCK_BYTES // (8 * max(1, self.n)))))

    def _dist(self, side: int, lo: int, hi: int, cols: slice, out: np.ndarray) -> None:
        """Pairwise distances on the source (side 0) or target (side 1) points."""
        if self.use_gemm:
            L, R = (self.Pl, self.Pr) if side == 0 else (self.Ql, self.Qr)
            np.matmul(L[lo:hi], R[:, cols], out=out)
            np.maximum(out, 0.0, out=out)
        else:
            X = self.P if side == 0 else self.Q
            out[...] = 0.0
            for c in range(3):
                diff = X[lo:hi, c, None] - X[None, cols, c]
                diff *= diff
                out += diff
        np.sqrt(out, out=out)

    def _sq_discrepancy(self, lo: int, hi: int, cols: slice) -> np.ndarray:
        """Squared length discrepancies ``r²`` (units of the threshold) of rows ``lo:hi``."""
        n_cols = len(range(*cols.indices(self.n)))
        a = np.empty((hi - lo, n_cols), dtype=np.float32)
        b = np.empty_like(a)
        self._dist(0, lo, hi, cols, a)
        self._dist(1, lo, hi, cols, b)
        a -= b
        np.square(a, out=a)
        return a

    def _values(self, d2: np.ndarray) -> np.ndarray:
        """Kernel values of squared discrepancies (any shape), in place.

        ``r ≤ s`` is tested as ``r² ≤ s²``: float32 squaring is monotone and
        ``s²`` (2.25, 1) is exact, so the support is the same as on ``r``.
        """
        if self.kernel == "gaussian":
            far = d2 > np.float32(_GAUSSIAN_CUTOFF**2)
            # Clipped before the exponential: far entries are zeroed anyway,
            # and exp's underflow path costs half again as much.
            np.minimum(d2, np.float32(_GAUSSIAN_CUTOFF**2 + 1.0), out=d2)
            d2 *= np.float32(-2.0)
            np.exp(d2, out=d2)
            np.copyto(d2, np.float32(0.0), where=far)
        elif self.kernel == "quadratic":
            np.subtract(np.float32(1.0), d2, out=d2)
            np.maximum(d2, np.float32(0.0), out=d2)
        else:
            np.less_equal(d2, np.float32(1.0), out=d2, casting="unsafe")
        return d2

    def rows(self, lo: int, hi: int, cols: slice | None = None) -> np.ndarray:
        """Kernel values of rows ``lo:hi`` against columns ``cols`` (all by default)."""
        cols = slice(0, self.n) if cols is None else cols
        a = self._values(self._sq_discrepancy(lo, hi, cols))
        # Self-consistency carries no information (paper IV-D: it only shifts
        # the spectrum), so the diagonal is zero.
        start = cols.start or 0
        diag = np.arange(max(lo, start), min(hi, start + a.shape[1]))
        a[diag - lo, diag - start] = 0.0
        return a

    def upper(self, lo: int, hi: int) -> np.ndarray:
        """Rows ``lo:hi`` against columns ``lo:n``, zero on and below the diagonal.

        The strict upper triangle of the block row: ``K`` is symmetric, so
        a product with it needs only these entries (``K = U + Uᵀ``), half
        of the kernel evaluations.
        """
        a = self._values(self._sq_discrepancy(lo, hi, slice(lo, self.n)))
        h = hi - lo
        a[:, :h][np.tril_indices(h)] = 0.0
        return a

    def upper_sparse(self, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nonzeros of `upper` as ``(counts per row, column indices int32, values float32)``.

        The support is found on the squared discrepancies and the kernel
        evaluated on the nonzeros only (a few percent of the pairs when
        most correspondences are wrong).
        """
        d2 = self._sq_discrepancy(lo, hi, slice(lo, self.n))
        h, w = d2.shape
        d2[:, :h][np.tril_indices(h)] = np.inf
        inside = d2 <= np.float32(self.support**2)
        counts = np.count_nonzero(inside, axis=1).astype(np.int64)
        flat = np.flatnonzero(inside)
        vals = self._values(d2.ravel()[flat])
        row_of = np.repeat(np.arange(h, dtype=np.int64), counts)
        cols = (flat - row_of * w + lo).astype(np.int32)
        return counts, cols, vals


@dataclass
class PairwiseAffinity:
    """The signed pairwise consistency matrix ``A = K − c (11ᵀ − I)`` of K correspondences.

    Attributes
    ----------
    n : int
        Number of correspondences ``K``.
    storage : {"dense", "sparse", "implicit"}
        How ``A`` is held (see the module notes).
    offset : float
        The chance level ``c`` subtracted from every off-diagonal entry.
    matrix : ndarray or list of scipy.sparse.csr_matrix or None
        ``"dense"``: the signed float32 matrix itself. ``"sparse"``: the
        strict upper triangle ``U`` of the unsigned float32 kernel
        (``K = U + Uᵀ``; the offset is applied implicitly) as float32 CSR
        panels of consecutive rows, each of shape ``(rows, K)``, in row
        order. ``"implicit"``: None.
    nbytes : int
        Bytes held by ``matrix``.
    """

    n: int
    storage: str
    offset: float
    matrix: np.ndarray | list | None
    nbytes: int
    _rows: _KernelRows
    # (S, K @ S) for the start block `_start_block(n)`, when the build pass
    # computed it (matrix-free: it is the first power step, for free).
    _start: tuple[np.ndarray, np.ndarray] | None = None

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """Return ``A @ x`` as float32 (``x`` is cast to float32, never the matrix to float64)."""
        x = np.asarray(x, dtype=np.float32)
        return self.matmat(x[:, None])[:, 0]

    def matmat(self, X: np.ndarray) -> np.ndarray:
        """Return ``A @ X`` for a block of vectors ``X`` of shape (K, b), as float32.

        Stored or not, the matrix is read (or recomputed) once for all
        ``b`` columns: for the matrix-free storage ``b`` vectors cost
        about as much as one.
        """
        X = np.ascontiguousarray(X, dtype=np.float32)
        if self.storage == "dense":
            return self.matrix @ X
        Y = _kernel_matmat(self, X).astype(np.float32)
        if self.offset != 0.0:
            Y -= np.float32(self.offset) * (X.sum(axis=0, dtype=np.float64).astype(np.float32) - X)
        return Y

    def prefix_scores(self, order: np.ndarray) -> np.ndarray:
        """Average consensus ``r(v_k) = v_kᵀ A v_k / k`` of the prefixes of ``order``.

        Parameters
        ----------
        order : ndarray of int, shape (L,)
            Correspondence indices, best first.

        Returns
        -------
        ndarray of shape (L,), float64
            Entry ``k − 1`` is the score of the set ``order[:k]``.
        """
        L = order.shape[0]
        lower = np.zeros(L)  # lower[k] = sum_{j<k} A[order[k], order[j]]
        if self.storage == "dense":
            # lower[k] = sum of row order[k] over the columns ranked before it:
            # a masked row sum, without gathering an L × L submatrix.
            rank = np.full(self.n, L, dtype=np.int64)
            rank[order] = np.arange(L)
            block = self._rows.block_rows()

            def lower_sums(s: int, e: int) -> np.ndarray:
                rows = self.matrix[order[s:e]]
                mask = rank[None, :] < rank[order[s:e], None]
                return np.add.reduce(rows, axis=1, where=mask, dtype=np.float64)

            lower = np.concatenate(_map_blocks(lower_sums, L, block))
        else:
            # Recompute the kernel among the ordered set only: O(L²) time,
            # block-sized memory, for every storage.
            rows = self._rows.subset(order)
            block = rows.block_rows()

            def lower_sums(s: int, e: int) -> np.ndarray:
                blk = rows.rows(s, e, slice(0, e))
                # Keep only columns j < row index k.
                blk = np.tril(blk, k=s - 1)
                return blk.sum(axis=1, dtype=np.float64)

            lower = np.concatenate(_map_blocks(lower_sums, L, block))
            k = np.arange(L, dtype=np.float64)
            lower -= self.offset * k
        totals = np.cumsum(2.0 * lower)
        return totals / np.arange(1, L + 1)


def _kernel_matmat(affinity: PairwiseAffinity, X: np.ndarray) -> np.ndarray:
    """``K @ X`` (float64) of the unsigned kernel, from its upper triangle ``U``.

    ``K X = U X + Uᵀ X``: each task of `_triangle_tasks` returns its rows'
    ``U X`` and its columns' ``Uᵀ X``, and the tasks' sums are added in task
    order, so the result does not depend on the number of threads.
    """
    n, b = X.shape
    tasks = _triangle_tasks(n)
    if affinity.storage == "sparse":
        panels = affinity.matrix

        def task(i: int, _: int) -> tuple[np.ndarray, np.ndarray]:
            lo, hi = tasks[i]
            U = panels[i]
            return U @ X, U.T @ X[lo:hi]

        parts = _map_ranges(task, [(i, i + 1) for i in range(len(tasks))], n * n // 8)
        Y = np.zeros((n, b))
        for (lo, hi), (rows_part, cols_part) in zip(tasks, parts, strict=True):
            Y[lo:hi] += rows_part
            Y += cols_part
        return Y

    rows = affinity._rows

    def task(lo: int, hi: int) -> np.ndarray:
        acc = np.zeros((n - lo, b))
        s = lo
        while s < hi:
            e = min(hi, s + _upper_rows(n, s))
            U = rows.upper(s, e)
            acc[s - lo : e - lo] += U @ X[s:]
            acc[s - lo :] += U.T @ X[s:e]
            s = e
        return acc

    Y = np.zeros((n, b))
    for (lo, _), acc in zip(tasks, _map_ranges(task, tasks, n * n // 2), strict=True):
        Y[lo:] += acc
    return Y


def _start_block(n: int) -> np.ndarray:
    """The power iteration's deterministic start, float32 of shape (n, 2).

    Column 0: all ones (the dominant start). Column 1: golden-angle phases
    with their mean removed and unit norm (orthogonal to the first), the
    start of the second eigenvector, for the ambiguity.
    """
    v = np.cos(np.arange(n) * 2.399963)
    v -= v.mean()
    nv = float(np.linalg.norm(v))
    if nv > 0:
        v /= nv
    return np.column_stack([np.ones(n), v]).astype(np.float32)


#: Pairs of each cloud sampled for the shuffled chance level.
_SHUFFLE_PAIRS = 20_000
#: Multiple of the shuffled chance level that the "auto" offset may reach.
_AUTO_SHUFFLE_FACTOR = 2.0


def _pair_lengths(X: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``‖X[i] − X[j]‖`` per pair, in float64 (the values `np.linalg.norm` gives).

    Rows gathered with ``take`` and the three squares summed as columns:
    fancy indexing and a reduction along the short axis of (n, 3) rows
    cost five times more (1.5 of the 3.4 ms of a chance level).
    """
    d = X.take(i, axis=0).astype(np.float64)
    d -= X.take(j, axis=0)
    np.square(d, out=d)
    return np.sqrt(d[:, 0] + d[:, 1] + d[:, 2])


def shuffled_chance_level(rows: _KernelRows, n_pairs: int = _SHUFFLE_PAIRS) -> float:
    """Expected kernel value between two *random* correspondences.

    Lengths ``‖p_i − p_j‖`` of random source pairs are compared with
    lengths ``‖q_a − q_b‖`` of independent random target pairs: this is
    the consistency two wrong correspondences have by chance when their
    targets are unrelated to their sources, whatever the share of inliers.
    Computed from histograms of the two length samples (bin = t / 16)
    convolved with the kernel. The pairs are drawn with a fixed seed in a
    canonical (sorted) order of the correspondences, so the value does not
    depend on the order of the input or on the caller's random state.
    """
    n = rows.n
    order = np.lexsort(np.hstack([rows.P, rows.Q]).T[::-1])
    gen = np.random.default_rng(0x5C6B)
    i, j, a, b = (order[gen.integers(0, n, n_pairs)] for _ in range(4))
    keep_p = i != j
    keep_q = a != b
    x = _pair_lengths(rows.P, i[keep_p], j[keep_p])
    y = _pair_lengths(rows.Q, a[keep_q], b[keep_q])
    if x.size == 0 or y.size == 0:
        return 0.0
    h = 1.0 / 16.0
    top = float(max(x.max(), y.max()))
    h = max(h, top / 2e6)  # bound the histogram length for huge extents
    nb = int(top / h) + 2
    hx = np.bincount((x / h).astype(np.int64), minlength=nb).astype(np.float64)
    hy = np.bincount((y / h).astype(np.int64), minlength=nb).astype(np.float64)
    w = int(np.ceil(rows.support / h))
    r = np.abs(np.arange(-w, w + 1)) * h
    if rows.kernel == "gaussian":
        kv = np.where(r <= _GAUSSIAN_CUTOFF, np.exp(-2.0 * r * r), 0.0)
    elif rows.kernel == "quadratic":
        kv = np.maximum(0.0, 1.0 - r * r)
    else:
        kv = (r <= 1.0).astype(np.float64)
    smooth = np.convolve(hy, kv)[w : w + nb]
    return float(hx @ smooth) / (x.size * y.size)


def _estimate_density(rows: _KernelRows, n_probe: int = 256) -> float:
    """Fraction of nonzero kernel entries, from evenly spaced probe rows."""
    n = rows.n
    idx = np.unique(np.linspace(0, n - 1, min(n, n_probe)).astype(np.int64))
    nnz = 0
    for i in idx:
        nnz += int(np.count_nonzero(rows.rows(int(i), int(i) + 1)))
    return nnz / max(1, idx.size * max(1, n - 1))


def rigid_length_affinity(
    P: np.ndarray,
    Q: np.ndarray,
    threshold: float,
    *,
    kernel: str = "gaussian",
    dc_offset: bool | str | float = "auto",
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
    storage: str = "auto",
) -> PairwiseAffinity:
    """Build the signed length-consistency affinity of rigid correspondences.

    Parameters
    ----------
    P, Q : array-like of shape (K, 3)
        Corresponding source and target points (``Q ≈ R P + t`` for inliers).
    threshold : float
        Kernel scale ``t`` in data units: the length discrepancy at which two
        correspondences stop counting as consistent (see `PAIRWISE_KERNELS`).
        About the residual threshold of the registration.
    kernel : {"gaussian", "quadratic", "binary"}, default "gaussian"
    dc_offset : {"auto", "mean", "shuffle"}, bool or float, default "auto"
        The chance level ``c`` subtracted from every off-diagonal entry.
        ``"mean"``: the mean off-diagonal kernel value; exact when nearly
        all correspondences are wrong, whatever their structure, but it
        also contains the inliers' own consistency, and so it wipes out
        the cluster when almost all correspondences are right.
        ``"shuffle"``: `shuffled_chance_level`, the consistency of random,
        unrelated correspondences; independent of the inlier share, but
        low when the wrong matches are structured (e.g. feature matches
        on repeated geometry). ``"auto"`` (and True): the mean, capped at
        twice the shuffled level, which keeps the mean where outliers
        dominate and falls back towards the shuffled level where inliers
        do. A float: subtract that value. False: no offset.
    memory_budget : int, default 512 MiB
        Bytes the stored matrix may take. The dense float32 matrix is used
        when ``4 K²`` bytes fit, else the sparse upper triangle when its
        estimated size (`_sparse_bytes`, build copies included) fits, else
        the matrix-free form. Block temporaries (about 12 MiB per block
        thread, `_BLOCK_BYTES`) come on top.
    storage : {"auto", "dense", "sparse", "implicit"}, default "auto"
        Force a storage (mainly for tests); "auto" applies the budget.

    Returns
    -------
    PairwiseAffinity

    Raises
    ------
    ValueError
        On NaN/inf, mismatched or wrongly shaped inputs, fewer than 2
        correspondences, a non-positive threshold, a threshold below
        1e-18 of the points' extent (see ``_MAX_EXTENT_RATIO``) or an
        unknown option.
    """
    P, Q = as_point_pairs(P, Q, dim=3, min_points=2, names=("P", "Q"))
    threshold = check_threshold(threshold, "threshold")
    memory_budget = check_int(memory_budget, "memory_budget", minimum=1)
    if storage not in ("auto", "dense", "sparse", "implicit"):
        raise ValueError(
            f"storage must be 'auto', 'dense', 'sparse' or 'implicit', got {storage!r}."
        )
    if dc_offset is True:
        dc_offset = "auto"
    if dc_offset is False or dc_offset is None:
        dc_offset = 0.0
    if isinstance(dc_offset, str):
        if dc_offset not in ("auto", "mean", "shuffle"):
            raise ValueError(
                "dc_offset must be 'auto', 'mean', 'shuffle', a bool or a number, "
                f"got {dc_offset!r}."
            )
    else:
        dc_offset = check_threshold(dc_offset, "dc_offset", allow_zero=True)

    rows = _KernelRows(P, Q, threshold, kernel)
    n = rows.n
    block = rows.block_rows()
    n_pairs = n * (n - 1)

    def resolve(total: float | None) -> float:
        if not isinstance(dc_offset, str):
            return float(dc_offset)
        if dc_offset == "mean":
            return float(total) / n_pairs
        shuffled = shuffled_chance_level(rows)
        if dc_offset == "shuffle":
            return shuffled
        return min(float(total) / n_pairs, _AUTO_SHUFFLE_FACTOR * shuffled)

    needs_total = dc_offset in ("auto", "mean")

    if storage == "auto":
        if 4 * n * n <= memory_budget:
            storage = "dense"
        else:
            storage = "sparse" if _sparse_bytes(rows) <= memory_budget else "implicit"

    if storage == "dense":
        A = np.empty((n, n), dtype=np.float32)

        def fill(s: int, e: int) -> float:
            A[s:e] = rows.rows(s, e)
            return float(A[s:e].sum(dtype=np.float64))

        total = float(np.sum(_map_blocks(fill, n, block)))
        offset = resolve(total)
        if offset != 0.0:

            def shift(s: int, e: int) -> None:
                A[s:e] -= np.float32(offset)

            _map_blocks(shift, n, block)
            A[np.arange(n), np.arange(n)] = 0.0
        return PairwiseAffinity(n, "dense", offset, A, A.nbytes, rows)

    if storage == "sparse":
        import scipy.sparse as sp

        tasks = _triangle_tasks(n)

        def panel(lo: int, hi: int) -> tuple[sp.csr_matrix, float]:
            parts = []
            s = lo
            while s < hi:
                e = min(hi, s + _upper_rows(n, s))
                parts.append(rows.upper_sparse(s, e))
                s = e
            indptr = np.zeros(hi - lo + 1, dtype=np.int64)
            np.cumsum(np.concatenate([p[0] for p in parts]), out=indptr[1:])
            indices = np.concatenate([p[1] for p in parts])
            data = np.concatenate([p[2] for p in parts])
            del parts
            if indptr[-1] < np.iinfo(np.int32).max:
                indptr = indptr.astype(np.int32)
            U = sp.csr_matrix((data, indices, indptr), shape=(hi - lo, n))
            return U, 2.0 * float(data.sum(dtype=np.float64))

        built = _map_ranges(panel, tasks, n * n // 2)
        panels = [p[0] for p in built]
        offset = resolve(float(sum(p[1] for p in built)))
        nbytes = sum(U.data.nbytes + U.indices.nbytes + U.indptr.nbytes for U in panels)
        return PairwiseAffinity(n, "sparse", offset, panels, nbytes, rows)

    # Matrix-free: the pass that sums the kernel for the chance level is the
    # power iteration's first product, kept for `pairwise_scgp`.
    start = _start_block(n)
    affinity = PairwiseAffinity(n, "implicit", 0.0, None, 0, rows)
    total = None
    if needs_total:
        KS = _kernel_matmat(affinity, start)
        total = float(KS[:, 0].sum())
        affinity._start = (start, KS)
    affinity.offset = resolve(total)
    return affinity


def _sparse_bytes(rows: _KernelRows) -> int:
    """Estimated peak bytes of the sparse storage (stored panels and build copies).

    4-byte value + 4-byte column per nonzero of the upper triangle, plus
    the concatenation copy of the panels being built (one per thread, of
    ``1 / _N_TASKS`` of the matrix each), with a 1.25x margin for the
    density estimate.
    """
    n = rows.n
    nnz = _estimate_density(rows) * n * (n - 1) / 2
    copies = 1.0 + 2.0 * min(pairwise_threads(), _N_TASKS) / _N_TASKS
    return int(1.25 * 8 * nnz * copies) + 8 * (n + _N_TASKS)


@dataclass
class PairwiseSCGPResult:
    """Result of `pairwise_scgp`.

    Attributes
    ----------
    mask : ndarray of shape (K,), bool
        The selected cluster (discretized indicator).
    indicator : ndarray of shape (K,), float64
        Dominant eigenvector, unit norm, oriented so that its best prefix
        is the cluster (inliers large and positive).
    score : float
        Average consensus ``vᵀAv / vᵀv`` of the selected set.
    eigenvalue : float
        Rayleigh quotient of the indicator.
    n_iter : int
        Power iterations used.
    converged : bool
        Whether the iteration met ``tol``.
    ambiguity : float
        ``|λ₂| / |λ₁|`` in [0, 1] (NaN if not computed): near one, two
        explanations of the data are about equally good.
    storage : str
        Storage of the affinity that was used.
    """

    mask: np.ndarray
    indicator: np.ndarray
    score: float
    eigenvalue: float
    n_iter: int
    converged: bool
    ambiguity: float
    storage: str


def _power(
    matvec: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, max_iter: int, tol: float
) -> tuple[np.ndarray, float, int, bool]:
    x = x0 / np.linalg.norm(x0)
    lam = 0.0
    for it in range(1, max_iter + 1):
        y = matvec(x).astype(np.float64)
        lam = float(x @ y)
        ny = float(np.linalg.norm(y))
        if not ny > 0:
            return x, 0.0, it, True
        y /= ny
        # Compare up to sign: a negative dominant eigenvalue flips x every step.
        delta = min(np.linalg.norm(y - x), np.linalg.norm(y + x))
        x = y
        if delta < tol:
            return x, lam, it, True
    return x, lam, max_iter, False


def _power_pair(
    affinity: PairwiseAffinity, max_iter: int, tol: float, second_iter: int
) -> tuple[np.ndarray, float, int, bool, float | None]:
    """Power iteration of the dominant eigenvector, with the second one alongside.

    The dominant iterate is exactly `_power`'s from the all-ones vector.
    The second (``second_iter`` > 0) is iterated in the same products,
    orthogonalized against the current dominant iterate each step (orthogonal
    iteration on two vectors): one pass over the matrix serves both, which
    for the matrix-free storage halves the passes against a deflated
    iteration run after the first. Each stops on ``tol``; the second also
    after ``second_iter`` steps.

    Returns
    -------
    x, lam, n_iter, converged
        As `_power`.
    lam2 : float or None
        ``|v·Av − lam (x·v)²|`` of the last second iterate ``v`` (its
        Rayleigh quotient with the dominant direction deflated), None when
        not computed.
    """
    n = affinity.n
    S = _start_block(n)
    if affinity._start is not None and np.array_equal(affinity._start[0], S):
        KS = affinity._start[1]
        AS = KS - affinity.offset * (S.sum(axis=0, dtype=np.float64) - S)
    else:
        AS = affinity.matmat(S if second_iter > 0 else S[:, :1]).astype(np.float64)
    root = np.sqrt(n)
    x = np.full(n, 1.0 / root)
    y = AS[:, 0] / root  # A x for the unit start
    v = S[:, 1].astype(np.float64) if second_iter > 0 else None
    w = AS[:, 1] if second_iter > 0 else None
    lam, it, conv, x_done = 0.0, 0, False, False
    lam2, it2 = None, 0
    while True:
        if not x_done:
            it += 1
            lam = float(x @ y)
            ny = float(np.linalg.norm(y))
            if not ny > 0:
                lam, conv, x_done = 0.0, True, True
            else:
                y /= ny
                # Compare up to sign: a negative dominant eigenvalue flips x every step.
                delta = min(np.linalg.norm(y - x), np.linalg.norm(y + x))
                x = y
                conv = delta < tol
                x_done = conv or it >= max_iter
        if v is not None:
            it2 += 1
            xv = float(x @ v)
            lam2 = abs(float(v @ w) - lam * xv * xv)
            w = w - x * float(x @ w)
            nw = float(np.linalg.norm(w))
            if not nw > 0:
                v = None
            else:
                w /= nw
                delta2 = min(np.linalg.norm(w - v), np.linalg.norm(w + v))
                v = w
                if delta2 < tol or it2 >= second_iter:
                    v = None
        if x_done and v is None:
            return x, lam, it, conv, lam2
        cols = ([] if x_done else [x]) + ([] if v is None else [v])
        Z = affinity.matmat(np.column_stack(cols)).astype(np.float64)
        if not x_done:
            y = Z[:, 0]
        if v is not None:
            w = Z[:, -1]


def pairwise_scgp(
    affinity: PairwiseAffinity,
    *,
    discretization: str = "optimal",
    max_iter: int = 10,
    tol: float = 1e-4,
    compute_ambiguity: bool = True,
) -> PairwiseSCGPResult:
    """Single-cluster spectral partitioning of a pairwise affinity.

    The dominant eigenvector of ``A`` (power iteration from the all-ones
    vector, in float32; a few iterations fix the ranking) is discretized
    into the cluster that maximizes the average consensus
    ``r(v) = vᵀAv / vᵀv`` over the prefixes of its sorted entries (paper,
    Section III-B). ``A`` is signed, so its largest-magnitude eigenvalue
    can be negative; the iteration is then re-run shifted by that
    magnitude, which makes the largest *positive* eigenvalue dominant.

    Parameters
    ----------
    affinity : PairwiseAffinity
        From `rigid_length_affinity`.
    discretization : {"optimal", "fast"}, default "optimal"
        ``"optimal"``: exact ``r(v)`` of every prefix among the ``L`` best
        entries, ``L = min(K, max(256, 4 k))`` with ``k`` the "fast" set
        size (larger sets are never better in practice, and reselection by
        residual follows anyway). ``"fast"``: the rank-one approximation
        ``(Σ u_S)² / |S|`` (paper, Section IV-B), O(K log K). Either way,
        among equally good prefixes the largest wins, so correspondences
        that are all mutually consistent (signed affinity identically 0)
        form one cluster.
    max_iter : int, default 10
    tol : float, default 1e-4
        Stop when the unit iterate moves less than this.
    compute_ambiguity : bool, default True
        Estimate ``|λ₂| / |λ₁|`` by a deflated power iteration.

    Returns
    -------
    PairwiseSCGPResult
    """
    if discretization not in ("optimal", "fast"):
        raise ValueError(f"discretization must be 'optimal' or 'fast', got {discretization!r}.")
    max_iter = check_int(max_iter, "max_iter", minimum=1)
    n = affinity.n
    ones = np.ones(n)
    want_second = compute_ambiguity and n > 1
    x, lam, it, conv, lam2 = _power_pair(
        affinity, max_iter, tol, max(5, max_iter) if want_second else 0
    )
    if lam < 0:
        lam2 = None  # the iteration below is shifted: deflate afresh
        shift = -lam
        x, _, it2, conv = _power(
            lambda v: affinity.matvec(v) + np.float32(shift) * v.astype(np.float32),
            ones,
            max_iter,
            tol,
        )
        it += it2
        lam = float(x @ affinity.matvec(x).astype(np.float64))

    def discretize(u: np.ndarray) -> tuple[float, np.ndarray]:
        order = np.argsort(-u, kind="stable")
        cs = np.cumsum(u[order])
        fast = cs * cs / np.arange(1, n + 1)
        # Ties go to the larger set: when every pair is consistent (kernel 1
        # everywhere, chance level 1, signed affinity 0) every prefix scores 0
        # and the whole set is the answer.
        k = _best_prefix(fast) + 1
        if discretization == "optimal":
            L = min(n, max(256, 4 * k))
            scores = affinity.prefix_scores(order[:L])
            k = _best_prefix(scores) + 1
            return float(scores[k - 1]), order[:k]
        return float(affinity.prefix_scores(order[:k])[-1]), order[:k]

    # Orientation: the cluster's entries are the large ones, so the sign of
    # the third moment points at it (the sum can be dominated by many small
    # outlier entries of the other sign). Should that orientation give no
    # cluster above chance, the other one is tried too.
    sign = 1.0 if float(np.sum(x**3)) >= 0 else -1.0
    score, selected = discretize(sign * x)
    if not score > 0:
        score_neg, selected_neg = discretize(-sign * x)
        if score_neg > score:
            sign, score, selected = -sign, score_neg, selected_neg
    mask = np.zeros(n, dtype=bool)
    mask[selected] = True
    indicator = sign * x

    ambiguity = float("nan")
    if compute_ambiguity and n > 1 and lam != 0 and lam2 is not None:
        ambiguity = float(min(1.0, lam2 / abs(lam)))
    elif compute_ambiguity and n > 1 and lam != 0:
        u32 = indicator.astype(np.float32)

        def deflated(v: np.ndarray) -> np.ndarray:
            v = np.asarray(v, dtype=np.float32)
            return affinity.matvec(v) - np.float32(lam) * u32 * np.float32(u32 @ v)

        # A deterministic start with no component along the indicator.
        start = np.cos(np.arange(n) * 2.399963)  # golden-angle phases
        start -= indicator * (indicator @ start)
        if np.linalg.norm(start) > 0:
            y, lam2, _, _ = _power(deflated, start, max(5, max_iter), tol)
            lam2 = abs(float(y @ deflated(y).astype(np.float64)))
            ambiguity = float(min(1.0, lam2 / abs(lam)))
        else:
            ambiguity = 0.0
    return PairwiseSCGPResult(
        mask=mask,
        indicator=indicator,
        score=score,
        eigenvalue=lam,
        n_iter=it,
        converged=conv,
        ambiguity=ambiguity,
        storage=affinity.storage,
    )
