"""Kernels and the hypothesis-by-point affinity matrix.

The affinity ``A[i, j] = k(r_ij)`` scores point ``j`` under hypothesis
``i``. It is stored in float32 and built in blocks of hypotheses so that
the float64 residual temporaries never exceed a memory budget.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ._threads import _MAX_THREADS, pairwise_threads, thread_pool

__all__ = [
    "KERNELS",
    "kernel_values",
    "build_affinity",
    "chance_level",
    "remove_chance_level",
    "DEFAULT_MEMORY_BUDGET",
]

#: Default working-set budget for affinity construction, in bytes.
DEFAULT_MEMORY_BUDGET = 256 * 2**20

KERNELS = ("gaussian", "binary", "quadratic")


def kernel_values(residuals: np.ndarray, threshold: float, kernel: str = "gaussian") -> np.ndarray:
    """Map residuals to affinities in [0, 1], as float32.

    Parameters
    ----------
    residuals : ndarray
        Non-negative residuals in data units.
    threshold : float
        The residual threshold ``t`` in data units.
    kernel : {"gaussian", "binary", "quadratic"}
        ``"gaussian"``: ``exp(-r² / 2σ²)`` with ``σ = t / 2``, so a point at
        the threshold scores ``exp(-2) ≈ 0.14`` and the kernel width is
        about 1–1.5 noise standard deviations for the usual ``t ≈ 2.5–3σ``
        (the width that measured best). ``"binary"``: ``r <= t``.
        ``"quadratic"``: the truncated quadratic ``max(0, 1 - r² / t²)``.

    Returns
    -------
    ndarray of the same shape, float32
    """
    r = np.asarray(residuals)
    if kernel == "binary":
        return (r <= threshold).astype(np.float32)
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, got {kernel!r}.")
    # A residual far beyond a tiny threshold overflows r / t to inf, whose
    # kernel value is exactly 0: that is the right answer, not a warning.
    with np.errstate(over="ignore"):
        z = np.square(r / threshold, dtype=np.float64)
        if kernel == "gaussian":
            # exp(-r²/(2 (t/2)²)) = exp(-2 r²/t²)
            return np.exp(-2.0 * z).astype(np.float32)
        return np.maximum(0.0, 1.0 - z).astype(np.float32)


def build_affinity(
    residual_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    params: np.ndarray,
    data: np.ndarray,
    threshold: float,
    kernel: str = "gaussian",
    *,
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
) -> np.ndarray:
    """Build the float32 affinity of every hypothesis with every point.

    Parameters
    ----------
    residual_fn : callable
        ``residual_fn(params_block, data) -> (m, N)`` residuals (a model's
        ``residuals`` method).
    params : ndarray of shape (M, P)
    data : ndarray of shape (N, k)
    threshold : float
    kernel : str
        See `kernel_values`.
    memory_budget : int
        Bytes allowed for the blocks' temporaries, all threads together
        (the float32 output itself, ``4 M N`` bytes, is the caller's to
        bound). Large affinities are built in
        `scgp_robust.pairwise.pairwise_threads` threads, which follow
        `scgp_robust.pairwise.limit_threads` (an estimator's ``n_jobs``),
        ``OMP_NUM_THREADS`` and threadpoolctl; ``residual_fn`` must then be
        safe to call from several threads (the library's models are).

    Returns
    -------
    ndarray of shape (M, N), float32
    """
    n_hyp = params.shape[0]
    n_points = data.shape[0]
    out = np.empty((n_hyp, n_points), dtype=np.float32)
    # A block costs its float64 residuals plus a few same-sized temporaries;
    # blocks in flight at once (one per thread, at most _MAX_THREADS) share
    # the budget. The blocks of a large matrix do not depend on the number
    # of threads (a product's rounding can depend on its shape), so neither
    # does the result.
    large = n_hyp * n_points >= _THREAD_MIN_ENTRIES
    per_row = max(1, 32 * n_points * (_MAX_THREADS if large else 1))
    block = int(max(1, min(n_hyp, memory_budget // per_row)))
    if large:
        # Several blocks per thread, so that the threads end together.
        block = max(1, min(block, -(-n_hyp // 16)))
    n_threads = pairwise_threads() if large else 1

    def fill(start: int) -> None:
        stop = min(n_hyp, start + block)
        r = residual_fn(params[start:stop], data)
        out[start:stop] = kernel_values(r, threshold, kernel)

    starts = range(0, n_hyp, block)
    if n_threads > 1 and len(starts) > 1:
        # Each block writes its own rows: the result is the same for any
        # number of threads.
        list(thread_pool(n_threads).map(fill, starts))
    else:
        for start in starts:
            fill(start)
    return out


# Below this many affinity entries, threads cost more than they save.
_THREAD_MIN_ENTRIES = 1 << 18


def chance_level(A: np.ndarray, method: str | bool = "median") -> float:
    """Estimate the affinity a hypothesis has with a point by chance.

    Parameters
    ----------
    A : ndarray of shape (M, N)
        Affinities of hypotheses drawn without guidance (uniformly or
        progressively), so that most of them are wrong.
    method : {"median", "mean", True, False}
        ``"median"`` (and True): the median over hypotheses of each one's
        mean affinity. A wrong hypothesis agrees with points by chance only,
        and as long as fewer than half of the hypotheses are right, the
        median is such a one, however strong the right ones are.
        ``"mean"``: the mean affinity over all pairs, which also counts the
        true structure and so over-penalizes large inlier sets.
        False: no correction (0).

    Returns
    -------
    float
    """
    if method is False or method is None:
        return 0.0
    if method is True or method == "median":
        return float(np.median(A.mean(axis=1, dtype=np.float64)))
    if method == "mean":
        return float(A.mean(dtype=np.float64))
    raise ValueError(f"dc_offset must be True, False, 'median' or 'mean', got {method!r}.")


def remove_chance_level(A: np.ndarray, level: float) -> np.ndarray:
    """Subtract the chance level of consistency from an affinity, in place.

    A random hypothesis scores some points by chance; summed over many
    hypotheses this background favours large diffuse sets (the paper's "DC
    offset", Section IV-D). Subtracting it leaves a signed matrix in which
    only consistency above chance counts.

    Parameters
    ----------
    A : ndarray of shape (M, N), float32
        Modified in place and returned.
    level : float
        The chance level, e.g. from `chance_level`.

    Returns
    -------
    ndarray
        ``A``.
    """
    if level:
        A -= np.asarray(level, dtype=A.dtype)
    return A
