"""Thread counts of the library's own block loops, and the limits they follow.

The pairwise affinity's blocks (`scgp_robust.pairwise`) and the
hypothesis-by-point affinity's (`scgp_robust.affinity`) run in persistent
thread pools (numpy's ufuncs and BLAS release the GIL). Their size follows,
smallest first: 4, the CPUs the process may run on, `limit_threads` (per
thread of the caller; what an estimator's ``n_jobs`` sets),
``OMP_NUM_THREADS`` and the OpenMP limit threadpoolctl reports.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import sys
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

from ._validation import check_int

__all__ = [
    "limit_threads",
    "pairwise_threads",
    "thread_pool",
    "effective_n_jobs",
    "fit_with_n_jobs",
]


# At most this many block threads, whatever the limits allow (the pool's
# size before it followed any limit).
_MAX_THREADS = 4

# A per-thread (per-context) cap set by `limit_threads`: a ContextVar, so that
# batch problems running in threads of one process each keep their own. An
# estimator's ``n_jobs`` is stored unresolved (`_NJobs`) and read through
# joblib only when a block loop asks: most fits (the compiled loops) never
# do, and joblib's reading costs 10-25 µs of a 0.1-0.3 ms fit.
_THREAD_LIMIT: contextvars.ContextVar[int | _NJobs | None] = contextvars.ContextVar(
    "scgp_pairwise_threads", default=None
)


class _NJobs:
    """An estimator's ``n_jobs`` (already checked), resolved by `effective_n_jobs` when first read.

    The fit's block loops may read the cap several times; joblib is asked once.
    """

    __slots__ = ("n_jobs", "_resolved")

    def __init__(self, n_jobs: int | None) -> None:
        self.n_jobs = n_jobs
        self._resolved: int | None = None

    def resolve(self) -> int:
        if self._resolved is None:
            self._resolved = effective_n_jobs(self.n_jobs)
        return self._resolved


@contextlib.contextmanager
def limit_threads(n: int | None) -> Iterator[None]:
    """Cap the block threads of the pairwise affinity inside a ``with`` block.

    The cap holds for the calling thread (and the contexts copied from it),
    so concurrent callers in other threads keep theirs. Without it the
    pool follows the OpenMP limits, as threadpoolctl and ``OMP_NUM_THREADS``
    set them (see `pairwise_threads`).

    Parameters
    ----------
    n : int or None
        Most threads a pairwise product may use; 1 runs the blocks in the
        calling thread. None lifts the cap.

    Examples
    --------
    >>> from scgp_robust.pairwise import limit_threads, pairwise_threads
    >>> with limit_threads(1):
    ...     pairwise_threads()
    1
    """
    if n is not None:
        n = check_int(n, "n", minimum=1)
    token = _THREAD_LIMIT.set(n)
    try:
        yield
    finally:
        _THREAD_LIMIT.reset(token)


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))  # honours taskset and cgroup cpusets
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _env_threads() -> int | None:
    """``OMP_NUM_THREADS`` as an int (its first level, as OpenMP reads a list)."""
    text = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    try:
        value = int(text)
    except ValueError:
        return None
    return value if value >= 1 else None


# OpenMP libraries of the process and the number of modules loaded when they
# were listed: a library loaded later (scikit-learn brings libgomp) is found
# by listing again once more modules are loaded, which stops happening once a
# program has imported what it uses.
_OPENMP_SCAN: tuple[int, list] = (-1, [])


def _openmp_threads() -> int | None:
    """The calling thread's OpenMP limit (``omp_get_max_threads``), via threadpoolctl.

    ``threadpool_limits(n)`` and ``OMP_NUM_THREADS`` both end up there, so
    the pool follows what a user set for the OpenMP code of the process.
    Reading a limit costs about a microsecond; listing the libraries (about
    25 ms) happens only when modules were imported since the last listing.
    """
    global _OPENMP_SCAN
    n_modules, libs = _OPENMP_SCAN
    if n_modules != len(sys.modules):
        try:
            from threadpoolctl import ThreadpoolController

            libs = list(ThreadpoolController().select(user_api="openmp").lib_controllers)
        except Exception:  # pragma: no cover - threadpoolctl missing or broken
            libs = []
        _OPENMP_SCAN = (len(sys.modules), libs)
    limits = []
    for lib in libs:
        try:
            limits.append(int(lib.get_num_threads()))
        except Exception:  # pragma: no cover - a library that cannot report
            continue
    limits = [n for n in limits if n >= 1]
    return min(limits) if limits else None


def pairwise_threads() -> int:
    """Threads the pairwise affinity's block products use in the calling thread.

    The smallest of: 4, the CPUs this process may run on, the cap of
    `limit_threads`, ``OMP_NUM_THREADS`` and the OpenMP limit that
    threadpoolctl reports (``threadpool_limits(1)`` gives 1).

    Returns
    -------
    int
    """
    n = min(_MAX_THREADS, _cpu_count())
    cap = _THREAD_LIMIT.get()
    if isinstance(cap, _NJobs):
        cap = cap.resolve()
    for limit in (cap, _env_threads(), _openmp_threads()):
        if limit is not None:
            n = min(n, limit)
    return max(1, n)


# One pool per thread count: a pool cannot shrink, and callers under
# different limits (threads of one process) must not share more threads
# than their own limit allows.
_POOLS: dict[int, ThreadPoolExecutor] = {}


def thread_pool(n_threads: int) -> ThreadPoolExecutor:
    """The persistent pool of ``n_threads`` block threads (created on first use)."""
    pool = _POOLS.get(n_threads)
    if pool is None:
        pool = _POOLS.setdefault(
            n_threads,
            ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="scgp-pairwise"),
        )
    return pool


def effective_n_jobs(n_jobs: int | None) -> int:
    """scikit-learn's reading of ``n_jobs``: None is 1, -1 all CPUs, -2 all but one, ...

    None follows a surrounding ``joblib.parallel_config(n_jobs=...)`` as
    scikit-learn's estimators do (joblib's `effective_n_jobs`).

    Raises
    ------
    ValueError
        For 0, which means nothing.
    """
    _check_n_jobs(n_jobs)
    try:
        from joblib import effective_n_jobs as joblib_n_jobs
    except ImportError:  # pragma: no cover - joblib comes with scikit-learn
        joblib_n_jobs = None
    if joblib_n_jobs is not None:
        return max(1, int(joblib_n_jobs(n_jobs)))
    if n_jobs is None:
        return 1
    n_jobs = int(n_jobs)
    return n_jobs if n_jobs > 0 else max(1, _cpu_count() + 1 + n_jobs)


def _check_n_jobs(n_jobs: int | None) -> None:
    """Refuse ``n_jobs=0``, which means nothing (scikit-learn's rule)."""
    if n_jobs is not None and int(n_jobs) == 0:
        raise ValueError("n_jobs must be a positive or negative integer or None, got 0.")


def fit_with_n_jobs(fit):
    """Decorate an estimator's ``fit``: its blocks' threads capped by ``self.n_jobs``.

    The parameters are validated first (scikit-learn's
    ``_parameter_constraints``), so a bad ``n_jobs`` gets scikit-learn's
    message; the cap then holds for the whole fit (`limit_threads`).
    """
    import functools

    @functools.wraps(fit)
    def wrapper(self, *args, **kwargs):
        self._validate_params()
        _check_n_jobs(self.n_jobs)
        # The cap, resolved (through joblib) only if a block loop reads it.
        token = _THREAD_LIMIT.set(_NJobs(self.n_jobs))
        try:
            return fit(self, *args, **kwargs)
        finally:
            _THREAD_LIMIT.reset(token)

    return wrapper
