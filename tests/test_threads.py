"""The pairwise affinity's thread pool follows the limits a user sets."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import scgp_robust.pairwise as pw
from scgp_robust.pairwise import limit_threads, pairwise_threads, rigid_length_affinity


def _threads_used(monkeypatch) -> set[str]:
    """Names of the threads that ran the blocks of one large `_map_blocks` call."""
    monkeypatch.setattr(pw, "_THREAD_MIN_ENTRIES", 0)
    names = set()

    def block(s, e):
        names.add(threading.current_thread().name)
        return s

    assert pw._map_blocks(block, 64, 4) == list(range(0, 64, 4))
    return names


def test_default_is_bounded_by_cpus_and_four():
    assert 1 <= pairwise_threads() <= min(4, pw._cpu_count())


def test_limit_threads_caps_and_restores(monkeypatch):
    before = pairwise_threads()
    with limit_threads(1):
        assert pairwise_threads() == 1
        assert _threads_used(monkeypatch) == {threading.current_thread().name}
        with limit_threads(None):  # lifted inside
            assert pairwise_threads() == before
    assert pairwise_threads() == before
    with pytest.raises(ValueError, match="n must be an integer"):
        with limit_threads(0):
            pass


def test_limit_is_per_thread():
    seen = {}
    with limit_threads(1):
        t = threading.Thread(target=lambda: seen.setdefault("other", pairwise_threads()))
        t.start()
        t.join()
        assert pairwise_threads() == 1
    assert seen["other"] == pairwise_threads()


def test_follows_omp_num_threads(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert pairwise_threads() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "1,2")  # nested levels: the first counts
    assert pairwise_threads() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "junk")  # ignored, as OpenMP ignores it
    assert pairwise_threads() >= 1


def test_follows_threadpoolctl(monkeypatch):
    threadpoolctl = pytest.importorskip("threadpoolctl")
    pytest.importorskip("sklearn")  # loads libgomp, the OpenMP runtime limits are set on
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    with threadpoolctl.threadpool_limits(limits=1):
        assert pairwise_threads() == 1
        assert _threads_used(monkeypatch) == {threading.current_thread().name}


def test_same_matrix_whatever_the_threads():
    rng = np.random.default_rng(0)
    P = rng.uniform(-1, 1, (2100, 3))
    Q = P + rng.normal(0, 0.01, P.shape)
    x = rng.normal(size=len(P))
    products = []
    for n in (1, None):
        with limit_threads(n):
            A = rigid_length_affinity(P, Q, 0.05, storage="implicit")
            products.append(A.matvec(x))
    np.testing.assert_array_equal(products[0], products[1])
