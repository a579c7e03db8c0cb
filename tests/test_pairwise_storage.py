"""The pairwise affinity's three storages are one matrix, and the cheap ones stay cheap.

`scgp_robust.pairwise` holds ``A = K − c (11ᵀ − I)`` dense, as the sparse
upper triangle of ``K`` or not at all (recomputed per product). These tests
compare them on problems all three can hold, above the size at which the
blocks run in threads, and count the passes the matrix-free path makes.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import scgp_robust.pairwise as pw
from scgp_robust.pairwise import limit_threads, pairwise_scgp, rigid_length_affinity
from scgp_robust.registration import register_correspondences

STORAGES = ("dense", "sparse", "implicit")


def _problem(k: int, wrong: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``k`` correspondences of one rigid motion, a share ``wrong`` replaced by random ones."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    P = rng.uniform(-1.0, 1.0, (k, 3))
    Q = P @ R.T + [0.3, -0.1, 0.2] + rng.normal(0.0, 0.005, (k, 3))
    bad = rng.random(k) < wrong
    Q[bad] = rng.uniform(-1.5, 1.5, (int(bad.sum()), 3))
    return P, Q, ~bad


@pytest.fixture(scope="module")
def large() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # 2500² entries: above _THREAD_MIN_ENTRIES, so the row ranges run in threads.
    return _problem(2500, 0.95, seed=1)


def test_sparse_panels_are_the_upper_triangle_of_the_dense_kernel(large) -> None:
    P, Q, _ = large
    dense = rigid_length_affinity(P, Q, 0.02, storage="dense", dc_offset=False).matrix
    sparse = rigid_length_affinity(P, Q, 0.02, storage="sparse", dc_offset=False)
    U = np.vstack([panel.toarray() for panel in sparse.matrix])
    assert np.count_nonzero(np.tril(U)) == 0
    np.testing.assert_array_equal(U, np.triu(dense, 1))
    # The dense kernel is symmetric up to the float32 rounding of its distances.
    np.testing.assert_allclose(U + U.T, dense, atol=1e-4)
    # Half the kernel's nonzeros, 8 bytes each (value and column).
    assert sparse.nbytes < 8 * np.count_nonzero(dense) / 2 + 8 * (P.shape[0] + 64)


@pytest.mark.parametrize("kernel", ["gaussian", "quadratic", "binary"])
def test_products_agree_across_storages(large, kernel) -> None:
    P, Q, _ = large
    X = np.random.default_rng(2).normal(size=(P.shape[0], 3))
    products = {s: rigid_length_affinity(P, Q, 0.02, kernel=kernel, storage=s).matmat(X)
                for s in STORAGES}
    for s in ("sparse", "implicit"):
        np.testing.assert_allclose(products[s], products["dense"], rtol=1e-4, atol=1e-3)


def test_same_selection_in_every_storage(large) -> None:
    P, Q, inlier = large
    results = {s: pairwise_scgp(rigid_length_affinity(P, Q, 0.02, storage=s), max_iter=8)
               for s in STORAGES}
    dense = results["dense"]
    # The selection is the true cluster, up to a few wrong matches consistent by chance.
    assert np.count_nonzero(dense.mask & inlier) >= 0.95 * inlier.sum()
    assert np.count_nonzero(dense.mask & ~inlier) <= 3
    for s in ("sparse", "implicit"):
        np.testing.assert_array_equal(results[s].mask, dense.mask)
        np.testing.assert_allclose(results[s].indicator, dense.indicator, atol=1e-4)
        assert results[s].eigenvalue == pytest.approx(dense.eigenvalue, rel=1e-4)
        assert results[s].ambiguity == pytest.approx(dense.ambiguity, rel=1e-2, abs=1e-3)


def test_registration_identical_whatever_the_budget(large) -> None:
    P, Q, inlier = large
    regs = {}
    for budget in (2**31, 8 * 2**20, 2**16):  # dense, sparse, matrix-free
        reg = register_correspondences(P, Q, max_correspondence_distance=0.02,
                                       initial_size=P.shape[0], memory_budget=budget,
                                       random_state=0)
        regs[reg.storage] = reg
    assert sorted(regs) == sorted(STORAGES)
    for s in ("sparse", "implicit"):
        np.testing.assert_array_equal(regs[s].inlier_mask, regs["dense"].inlier_mask)
        np.testing.assert_allclose(regs[s].transformation, regs["dense"].transformation,
                                   atol=1e-9)
    assert np.count_nonzero(regs["dense"].inlier_mask & inlier) >= 0.95 * inlier.sum()


@pytest.mark.parametrize("storage", ["sparse", "implicit"])
def test_bit_identical_whatever_the_threads(storage, monkeypatch) -> None:
    P, Q, _ = _problem(1200, 0.9, seed=3)
    monkeypatch.setattr(pw, "_THREAD_MIN_ENTRIES", 0)  # threads even at this size
    runs = []
    for n in (1, 3):
        with limit_threads(n):
            res = pairwise_scgp(rigid_length_affinity(P, Q, 0.02, storage=storage))
        runs.append(res)
    for res in runs[1:]:
        np.testing.assert_array_equal(res.indicator, runs[0].indicator)
        assert res.ambiguity == runs[0].ambiguity


def test_matrix_free_passes(large, monkeypatch) -> None:
    """One pass builds (chance level + first power step), then one per further step.

    The second eigenvector rides in the same passes, so the matrix-free
    SCGP costs ``max(power steps, ambiguity steps)`` passes, not their sum.
    """
    P, Q, _ = large
    calls = []
    real = pw._KernelRows.upper

    def counting(self, lo, hi):
        if self.n == P.shape[0]:  # not the prefix scores' subsets
            calls.append(hi - lo)
        return real(self, lo, hi)

    monkeypatch.setattr(pw._KernelRows, "upper", counting)
    A = rigid_length_affinity(P, Q, 0.02, storage="implicit")
    assert sum(calls) == P.shape[0]  # exactly one pass over the rows
    calls.clear()
    res = pairwise_scgp(A, max_iter=8)
    passes = sum(calls) / P.shape[0]
    assert passes == max(res.n_iter, 8) - 1


def test_triangle_tasks_cover_rows_with_balanced_work() -> None:
    for n in (2, 3, 17, 1000, 50_000):
        tasks = pw._triangle_tasks(n)
        assert tasks[0][0] == 0 and tasks[-1][1] == n
        assert all(a[1] == b[0] for a, b in zip(tasks[:-1], tasks[1:], strict=True))
        if n >= 1000:
            work = [sum(n - 1 - i for i in range(lo, hi)) for lo, hi in tasks]
            assert max(work) < 1.2 * n * (n - 1) / 2 / pw._N_TASKS


def test_auto_storage_follows_the_budget(large) -> None:
    P, Q, _ = large
    n = P.shape[0]
    assert rigid_length_affinity(P, Q, 0.02, memory_budget=4 * n * n).storage == "dense"
    sparse = rigid_length_affinity(P, Q, 0.02, memory_budget=4 * n * n - 1)
    assert sparse.storage == "sparse" and sparse.nbytes < 4 * n * n / 10
    # A budget below the sparse estimate: matrix-free.
    small = pw._sparse_bytes(sparse._rows) - 1
    assert rigid_length_affinity(P, Q, 0.02, memory_budget=small).storage == "implicit"
    assert sparse.nbytes < pw._sparse_bytes(sparse._rows)
