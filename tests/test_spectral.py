"""Tests of the spectral core (scgp_robust.spectral)."""

from __future__ import annotations

import itertools
import tracemalloc
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from scgp_robust.spectral import (
    RectangularSCGPResult,
    SCGPResult,
    scgp,
    scgp_rectangular,
)

# --------------------------------------------------------------------------
# helpers


def planted(seed, n=300, k=60, p_in=0.6, p_out=0.1):
    """Random symmetric 0/1 graph with a planted cluster; zero diagonal, shuffled."""
    rng = np.random.default_rng(seed)
    P = np.full((n, n), p_out)
    P[:k, :k] = p_in
    A = np.triu(rng.random((n, n)) < P, 1).astype(float)
    A = A + A.T
    perm = rng.permutation(n)
    A = A[perm][:, perm]
    truth = np.zeros(n, dtype=bool)
    truth[np.argsort(perm)[:k]] = True
    return A, truth


def planted_rect(seed, m=60, n=300, mi=15, ni=80, p_in=1.0, p_out=0.05):
    rng = np.random.default_rng(seed)
    P = np.full((m, n), p_out)
    P[:mi, :ni] = p_in
    A = (rng.random((m, n)) < P).astype(float)
    rp, cp = rng.permutation(m), rng.permutation(n)
    A = A[rp][:, cp]
    rows = np.zeros(m, dtype=bool)
    rows[np.argsort(rp)[:mi]] = True
    cols = np.zeros(n, dtype=bool)
    cols[np.argsort(cp)[:ni]] = True
    return A, rows, cols


def random_symmetric(rng, n, signed):
    A = rng.random((n, n))
    if signed:
        A -= 0.5
    return (A + A.T) / 2


def r_of(A, mask):
    v = mask.astype(float)
    return float(v @ A @ v / v.sum())


def rect_obj(A, rmask, cmask):
    a, b = rmask.astype(float), cmask.astype(float)
    return 2.0 * float(a @ A @ b) / (a.sum() + b.sum())


def prefixes(x):
    order = np.argsort(-x, kind="stable")
    for k in range(1, x.size + 1):
        mask = np.zeros(x.size, dtype=bool)
        mask[order[:k]] = True
        yield mask


def brute_square(A, x, objective):
    """Best prefix of x (ties -> larger set) under objective(mask)."""
    best_mask, best = None, -np.inf
    for mask in prefixes(x):
        val = objective(mask)
        if val >= best:
            best_mask, best = mask, val
    return best_mask, best


def brute_rect_prefixes(A, x, y, objective):
    m = x.size
    best, best_masks = -np.inf, None
    for mask in prefixes(np.concatenate([x, y])):
        val = objective(mask[:m], mask[m:])
        if val >= best:
            best, best_masks = val, (mask[:m], mask[m:])
    return best_masks, best


# --------------------------------------------------------------------------
# planted clusters and the DC offset (Section IV-D)


@pytest.mark.parametrize("seed", range(5))
def test_planted_cluster_recovered_after_removing_chance_level(seed):
    A, truth = planted(seed)
    res = scgp(A - 0.1)  # the background edge probability is the chance level
    assert isinstance(res, SCGPResult)
    np.testing.assert_array_equal(res.mask, truth)
    assert res.converged
    assert res.score == pytest.approx(r_of(A - 0.1, truth))


@pytest.mark.parametrize("seed", range(3))
def test_planted_cluster_raw_affinity(seed):
    # Sparse background: the plain objective recovers the cluster exactly.
    A, truth = planted(seed, p_out=0.02)
    np.testing.assert_array_equal(scgp(A).mask, truth)
    # Dense background (p_out = 0.1 on every other pair, cross pairs included):
    # the eigenvector still ranks the cluster first, a known size recovers it,
    # but the average consensus of the whole graph beats the cluster's (DC offset).
    A, truth = planted(seed)
    res = scgp(A)
    top = np.argsort(-res.indicator)[: truth.sum()]
    assert truth[top].all()
    np.testing.assert_array_equal(scgp(A, discretization=60).mask, truth)
    assert res.mask.sum() > 200 and res.mask[truth].all()
    assert res.score > r_of(A, truth)


def two_cliques(c_t, n_t, c_f, n_f):
    """Disjoint cliques, zero diagonal (the paper's convention: r = C (n - 1))."""
    A = np.zeros((n_t + n_f, n_t + n_f))
    A[:n_t, :n_t] = c_t
    A[n_t:, n_t:] = c_f
    np.fill_diagonal(A, 0.0)
    truth = np.zeros(n_t + n_f, dtype=bool)
    truth[:n_t] = True
    return A, truth


@pytest.mark.parametrize(
    "factor, true_wins", [(1.05, True), (0.95, False), (2.0, True), (0.5, False)]
)
def test_dc_offset_boundary_eqn_11(factor, true_wins):
    n_t, n_f, c_f = 10, 30, 1.0
    boundary = (n_f - 1) / (n_t - 1)  # Eqn. 11: C_t / C_f > (N_f - 1) / (N_t - 1)
    c_t = factor * boundary * c_f
    A, truth = two_cliques(c_t, n_t, c_f, n_f)
    # Eqns. 9-10 hold numerically.
    assert r_of(A, truth) == pytest.approx(c_t * n_t * (n_t - 1) / n_t)
    assert r_of(A, ~truth) == pytest.approx(c_f * n_f * (n_f - 1) / n_f)
    res = scgp(A)
    expected = truth if true_wins else ~truth
    np.testing.assert_array_equal(res.mask, expected)
    assert res.score == pytest.approx(max(c_t * (n_t - 1), c_f * (n_f - 1)))
    assert res.eigenvalue == pytest.approx(res.score)
    lo, hi = sorted([c_t * (n_t - 1), c_f * (n_f - 1)])
    assert res.ambiguity == pytest.approx(lo / hi, rel=1e-3)


# --------------------------------------------------------------------------
# negative dominant eigenvalue, shift


def negative_dominant(seed=0, n_in=4, n_out=8, w_in=0.3):
    rng = np.random.default_rng(seed)
    n = n_in + n_out
    A = np.zeros((n, n))
    A[:n_in, :n_in] = w_in
    A[n_in:, n_in:] = -1.0
    noise = 0.02 * rng.standard_normal((n, n))
    A += (noise + noise.T) / 2
    np.fill_diagonal(A, 0.0)
    perm = rng.permutation(n)
    A = A[perm][:, perm]
    truth = np.zeros(n, dtype=bool)
    truth[np.argsort(perm)[:n_in]] = True
    return A, truth


def brute_all_subsets(A):
    n = A.shape[0]
    best, best_mask = -np.inf, None
    for bits in itertools.product([False, True], repeat=n):
        mask = np.array(bits)
        if mask.any():
            val = r_of(A, mask)
            if val > best:
                best, best_mask = val, mask
    return best_mask, best


@pytest.mark.parametrize("seed", range(3))
def test_negative_dominant_eigenvalue_gives_complement(seed):
    A, truth = negative_dominant(seed)
    lam = np.linalg.eigvalsh(A)
    assert abs(lam[0]) > abs(lam[-1])  # dominant eigenvalue is negative
    res = scgp(A)
    assert res.eigenvalue == pytest.approx(lam[0], rel=1e-6)
    best_mask, best = brute_all_subsets(A)
    np.testing.assert_array_equal(best_mask, truth)
    np.testing.assert_array_equal(res.mask, truth)
    assert res.score == pytest.approx(best)
    # The eigenvector marks the outliers; the returned indicator is flipped so
    # that the selected (complemented) set holds its largest entries.
    assert np.abs(res.indicator[~truth]).min() > np.abs(res.indicator[truth]).max()
    assert res.indicator[truth].min() > res.indicator[~truth].max()
    assert np.linalg.norm(res.indicator) == pytest.approx(1.0)


def test_shift_changes_dominant_eigenvalue_not_the_set():
    A, truth = negative_dominant(1, n_in=6, w_in=1.0)
    lam = np.linalg.eigvalsh(A)
    assert abs(lam[0]) > abs(lam[-1])
    assert scgp(A).eigenvalue == pytest.approx(lam[0], rel=1e-6)
    res = scgp(A, shift=4.0)  # A + 4 I: the most positive eigenvalue dominates
    assert res.eigenvalue == pytest.approx(lam[-1], rel=1e-6)
    np.testing.assert_array_equal(res.mask, truth)
    assert res.score == pytest.approx(r_of(A, truth))
    # A shift leaves the eigenvectors, and hence the result, of a planted graph alone.
    B, t2 = planted(0)
    a, b = scgp(B - 0.1), scgp(B - 0.1, shift=5.0)
    np.testing.assert_array_equal(a.mask, b.mask)
    assert a.eigenvalue == pytest.approx(b.eigenvalue, rel=1e-6)
    assert a.score == pytest.approx(b.score)


# --------------------------------------------------------------------------
# ambiguity (Section IV-C)


def test_ambiguity_two_equal_clusters():
    rng = np.random.default_rng(3)
    G = np.triu(rng.random((40, 40)) < 0.6, 1).astype(float)
    G = G + G.T
    p = rng.permutation(40)
    A = np.zeros((100, 100))
    A[:40, :40] = G
    A[40:80, 40:80] = G[p][:, p]  # an isomorphic copy: exactly equal eigenvalues
    perm = rng.permutation(100)
    res = scgp(A[perm][:, perm])
    assert res.ambiguity >= 0.95
    assert 0.0 <= res.ambiguity <= 1.0
    # Two exact cliques: the all-ones start is itself an eigenvector.
    C, _ = two_cliques(1.0, 10, 1.0, 10)
    assert scgp(C).ambiguity >= 0.95
    # Independent random clusters of equal size and density.
    rng = np.random.default_rng(0)
    A = np.zeros((200, 200))
    for s in (slice(0, 100), slice(100, 200)):
        G = np.triu(rng.random((100, 100)) < 0.6, 1).astype(float)
        A[s, s] = G + G.T
    assert scgp(A).ambiguity >= 0.95


@pytest.mark.parametrize("seed", range(3))
def test_ambiguity_one_clear_cluster(seed):
    A, _ = planted(seed, p_out=0.05)
    res = scgp(A)
    assert res.ambiguity <= 0.5
    lam = np.linalg.eigvalsh(A)
    assert res.ambiguity == pytest.approx(abs(lam[-2]) / abs(lam[-1]), abs=0.05)


def test_compute_ambiguity_false():
    A, truth = planted(0, p_out=0.02)
    a, b = scgp(A), scgp(A, compute_ambiguity=False)
    assert np.isnan(b.ambiguity)
    np.testing.assert_array_equal(a.mask, b.mask)
    assert a.eigenvalue == pytest.approx(b.eigenvalue, rel=1e-8)
    np.testing.assert_allclose(a.indicator, b.indicator, atol=1e-5)
    R, _, _ = planted_rect(0)
    c = scgp_rectangular(R, compute_ambiguity=False)
    assert np.isnan(c.ambiguity)
    np.testing.assert_array_equal(c.col_mask, scgp_rectangular(R).col_mask)


# --------------------------------------------------------------------------
# discretizations against brute force


@pytest.mark.parametrize("signed", [False, True])
def test_optimal_equals_brute_force_prefix_search(signed):
    rng = np.random.default_rng(42 + signed)
    for n in list(range(1, 13)) * 4:
        A = random_symmetric(rng, n, signed)
        res = scgp(A)
        x = res.indicator
        # The eigenvector really is the dominant one.
        lam, vec = np.linalg.eigh(A)
        i = int(np.argmax(np.abs(lam)))
        rel = 1e-6 if res.converged else 1e-3  # close |eigenvalues| converge slowly
        assert res.eigenvalue == pytest.approx(lam[i], rel=rel, abs=1e-9)
        mags = np.sort(np.abs(lam))
        if n == 1 or mags[-2] < 0.9 * mags[-1]:
            assert abs(x @ vec[:, i]) == pytest.approx(1.0, abs=1e-5)
        cands = [x, -x] if signed else [x]
        best = max((brute_square(A, c, lambda m, A=A: r_of(A, m)) for c in cands),
                   key=lambda t: t[1])
        assert res.score == pytest.approx(best[1])
        np.testing.assert_array_equal(res.mask, best[0])
        assert res.score == pytest.approx(r_of(A, res.mask))
        # The returned set is the top of the returned indicator.
        if not res.mask.all():
            assert x[res.mask].min() >= x[~res.mask].max()
        if not signed:
            assert x.sum() > 0


def test_fast_equals_brute_force_of_its_objective():
    rng = np.random.default_rng(7)
    for n in list(range(1, 13)) * 3:
        A = random_symmetric(rng, n, signed=False)
        res = scgp(A, discretization="fast")
        x = res.indicator
        mask, _ = brute_square(A, x, lambda m, x=x: float(x[m].sum()) ** 2 / m.sum())
        np.testing.assert_array_equal(res.mask, mask)
        assert res.score == pytest.approx(r_of(A, mask))


def test_fast_signed_keeps_better_orientation():
    rng = np.random.default_rng(8)
    for n in range(2, 13):
        A = random_symmetric(rng, n, signed=True)
        res = scgp(A, discretization="fast")
        assert res.score == pytest.approx(r_of(A, res.mask))
        x = res.indicator
        for c in (x, -x):
            mask, _ = brute_square(A, c, lambda m, c=c: max(float(c[m].sum()), 0.0) ** 2 / m.sum())
            assert res.score >= r_of(A, mask) - 1e-12


def test_integer_k_returns_top_k():
    rng = np.random.default_rng(9)
    A = random_symmetric(rng, 20, signed=False)
    for k in (1, 5, 20):
        res = scgp(A, discretization=k)
        assert res.mask.sum() == k
        top = np.argsort(-res.indicator, kind="stable")[:k]
        assert res.mask[top].all()
        assert res.score == pytest.approx(r_of(A, res.mask))
    assert scgp(A, discretization=np.int64(3)).mask.sum() == 3


@pytest.mark.parametrize("signed", [False, True])
def test_rectangular_optimal_equals_brute_force(signed):
    rng = np.random.default_rng(11 + signed)
    for _ in range(40):
        m, n = rng.integers(1, 8, size=2)
        A = rng.random((m, n)) - (0.5 if signed else 0.0)
        res = scgp_rectangular(A)
        x, y = res.row_indicator, res.col_indicator
        cands = [(x, y), (-x, -y)] if signed else [(x, y)]
        best = max((brute_rect_prefixes(A, a, b, lambda r, c, A=A: rect_obj(A, r, c))
                    for a, b in cands), key=lambda t: t[1])
        assert res.score == pytest.approx(best[1])
        np.testing.assert_array_equal(res.row_mask, best[0][0])
        np.testing.assert_array_equal(res.col_mask, best[0][1])
        assert res.score == pytest.approx(rect_obj(A, res.row_mask, res.col_mask))


def test_rectangular_fast_and_k_against_brute_force():
    rng = np.random.default_rng(13)
    for _ in range(30):
        m, n = rng.integers(1, 8, size=2)
        A = rng.random((m, n))
        res = scgp_rectangular(A, discretization="fast")
        x, y = res.row_indicator, res.col_indicator

        def fast_obj(r, c, x=x, y=y):
            return float(x[r].sum()) * float(y[c].sum()) / (r.sum() + c.sum())

        (rm, cm), _ = brute_rect_prefixes(A, x, y, fast_obj)
        np.testing.assert_array_equal(res.row_mask, rm)
        np.testing.assert_array_equal(res.col_mask, cm)
        assert res.score == pytest.approx(rect_obj(A, rm, cm))
        # Integer k: the top-k columns, then the best row set for them (all row subsets).
        k = int(rng.integers(1, n + 1))
        res = scgp_rectangular(A - 0.4, discretization=k)
        assert res.col_mask.sum() == k
        top = np.argsort(-res.col_indicator, kind="stable")[:k]
        assert res.col_mask[top].all()
        best, best_rows = -np.inf, None
        for bits in itertools.product([False, True], repeat=m):
            rows = np.array(bits)
            val = rect_obj(A - 0.4, rows, res.col_mask)
            if val > best + 1e-12:
                best, best_rows = val, rows
        assert res.score == pytest.approx(best)
        np.testing.assert_array_equal(res.row_mask, best_rows)
        if best_rows.any():
            support = (A - 0.4)[:, res.col_mask].sum(axis=1)
            assert (support[res.row_mask] > 0).all()


# --------------------------------------------------------------------------
# rectangular


@pytest.mark.parametrize("seed", range(3))
def test_rectangular_planted_block(seed):
    A, rows, cols = planted_rect(seed)
    res = scgp_rectangular(A)
    assert isinstance(res, RectangularSCGPResult)
    np.testing.assert_array_equal(res.row_mask, rows)
    np.testing.assert_array_equal(res.col_mask, cols)
    assert res.converged
    s = np.linalg.svd(A, compute_uv=False)
    assert res.singular_value == pytest.approx(s[0], abs=1e-6)
    assert res.ambiguity == pytest.approx(s[1] / s[0], abs=0.02)
    assert np.linalg.norm(res.row_indicator) == pytest.approx(1.0)
    assert np.linalg.norm(res.col_indicator) == pytest.approx(1.0)
    assert res.row_indicator.sum() > 0 and res.col_indicator.sum() > 0
    # Indicators are the dominant singular vectors.
    U, _, Vt = np.linalg.svd(A)
    assert abs(res.row_indicator @ U[:, 0]) == pytest.approx(1.0, abs=1e-6)
    assert abs(res.col_indicator @ Vt[0]) == pytest.approx(1.0, abs=1e-6)
    # Chance level removed (signed) and a known number of points.
    np.testing.assert_array_equal(scgp_rectangular(A - 0.05).col_mask, cols)
    res_k = scgp_rectangular(A, discretization=int(cols.sum()))
    np.testing.assert_array_equal(res_k.col_mask, cols)
    np.testing.assert_array_equal(res_k.row_mask, rows)


def test_rectangular_ambiguity_matches_svd():
    rng = np.random.default_rng(5)
    A = rng.random((30, 50))
    A[:10, :20] += 2.0
    A[10:20, 20:40] += 1.6
    res = scgp_rectangular(A, tol=1e-10, max_iter=500)
    s = np.linalg.svd(A, compute_uv=False)
    assert res.converged
    assert res.singular_value == pytest.approx(s[0], rel=1e-9)
    assert res.ambiguity == pytest.approx(s[1] / s[0], rel=1e-4)


def test_rectangular_two_equal_blocks_ambiguous():
    B = np.random.default_rng(0).random((5, 8)) + 1.0
    A = np.zeros((10, 16))
    A[:5, :8] = B
    A[5:, 8:] = B
    assert scgp_rectangular(A).ambiguity >= 0.95


# --------------------------------------------------------------------------
# input kinds: sparse, float32, read-only


def test_sparse_equals_dense_square():
    A, truth = planted(1)
    A = A - 0.1 * (A > 0)  # keep it sparse but signed-free: weights 0.9
    dense = scgp(A)
    for fmt in (sp.csr_matrix, sp.csc_matrix, sp.coo_matrix):
        sres = scgp(fmt(A))
        np.testing.assert_array_equal(sres.mask, dense.mask)
        assert sres.eigenvalue == pytest.approx(dense.eigenvalue, rel=1e-10)
        assert sres.score == pytest.approx(dense.score, rel=1e-10)
        assert sres.ambiguity == pytest.approx(dense.ambiguity, rel=1e-8)
        np.testing.assert_allclose(sres.indicator, dense.indicator, atol=1e-10)
    for disc in ("fast", 40):
        np.testing.assert_array_equal(scgp(sp.csr_matrix(A), discretization=disc).mask,
                                      scgp(A, discretization=disc).mask)
    # Signed sparse matrix (implicit zeros remain zeros).
    rng = np.random.default_rng(2)
    S = sp.random(80, 80, density=0.1, random_state=rng, data_rvs=lambda k: rng.random(k) - 0.3)
    S = (S + S.T).tocsr()
    a, b = scgp(S), scgp(S.toarray())
    np.testing.assert_array_equal(a.mask, b.mask)
    assert a.score == pytest.approx(b.score)


def test_sparse_equals_dense_rectangular():
    A, rows, cols = planted_rect(2)
    for disc in ("optimal", "fast", 80):
        d = scgp_rectangular(A, discretization=disc)
        s = scgp_rectangular(sp.csr_matrix(A), discretization=disc)
        np.testing.assert_array_equal(s.row_mask, d.row_mask)
        np.testing.assert_array_equal(s.col_mask, d.col_mask)
        assert s.score == pytest.approx(d.score)
        assert s.singular_value == pytest.approx(d.singular_value, rel=1e-10)
    S = A - 0.05
    np.testing.assert_array_equal(scgp_rectangular(sp.csr_matrix(S)).col_mask,
                                  scgp_rectangular(S).col_mask)


def test_float32_matches_float64_and_input_untouched():
    A, truth = planted(2)
    A = A - 0.1
    A32 = A.astype(np.float32)
    A32.flags.writeable = False
    A.flags.writeable = False
    before = A32.copy()
    r32, r64 = scgp(A32), scgp(A)
    np.testing.assert_array_equal(r32.mask, r64.mask)
    np.testing.assert_array_equal(r32.mask, truth)
    assert r32.eigenvalue == pytest.approx(r64.eigenvalue, rel=1e-4)
    np.testing.assert_array_equal(A32, before)
    for disc in ("fast", 60):
        np.testing.assert_array_equal(scgp(A32, discretization=disc).mask,
                                      scgp(A, discretization=disc).mask)
    R, rows, cols = planted_rect(1)
    R32 = R.astype(np.float32)
    R32.flags.writeable = False
    R.flags.writeable = False
    a, b = scgp_rectangular(R32), scgp_rectangular(R)
    np.testing.assert_array_equal(a.row_mask, b.row_mask)
    np.testing.assert_array_equal(a.col_mask, b.col_mask)
    np.testing.assert_array_equal(a.col_mask, cols)
    assert a.singular_value == pytest.approx(b.singular_value, rel=1e-5)
    S = sp.csr_matrix(A32)
    data = S.data.copy()
    scgp(S)
    np.testing.assert_array_equal(S.data, data)


def test_float32_matrix_is_never_upcast():
    # A float64 copy of the matrix would need 2x its bytes; the blocked
    # discretization and the vector casts must stay well below that.
    rng = np.random.default_rng(0)
    n = 1500
    A = rng.random((n, n), dtype=np.float32)
    A = (A + A.T) * np.float32(0.5)
    R = rng.random((600, 2500), dtype=np.float32)
    for fn, M in ((scgp, A), (scgp_rectangular, R)):
        fn(M, max_iter=3)  # warm up imports and caches
        tracemalloc.start()
        fn(M, max_iter=3)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert peak < 1.2 * M.nbytes, (fn.__name__, peak, M.nbytes)


def test_deterministic():
    A, _ = planted(4)
    a, b = scgp(A - 0.1), scgp(A - 0.1)
    np.testing.assert_array_equal(a.indicator, b.indicator)
    assert a.score == b.score and a.ambiguity == b.ambiguity
    state = np.random.get_state()[1].copy()  # noqa: NPY002 - the global state is the point
    scgp_rectangular(planted_rect(0)[0])
    np.testing.assert_array_equal(np.random.get_state()[1], state)  # noqa: NPY002


# --------------------------------------------------------------------------
# degenerate matrices


def test_tiny_and_degenerate_matrices_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = scgp(np.array([[5.0]]))
        assert r.mask.tolist() == [True] and r.eigenvalue == 5.0 and r.score == 5.0
        assert r.ambiguity == 0.0 and r.converged
        r = scgp(np.array([[-2.0]]))
        assert r.mask.tolist() == [True] and r.eigenvalue == -2.0
        assert r.indicator.tolist() in ([1.0], [-1.0])
        # All zeros: no structure, every item kept (ties go to the larger set).
        for Z in (np.zeros((1, 1)), np.zeros((7, 7)), sp.csr_matrix((7, 7))):
            r = scgp(Z)
            assert r.mask.all() and r.score == 0.0 and r.eigenvalue == 0.0
            assert r.ambiguity == 0.0 and r.converged and r.n_iter == 0
            np.testing.assert_allclose(r.indicator, 1 / np.sqrt(Z.shape[0]))
            assert scgp(Z, discretization="fast").mask.all()
            assert scgp(Z, discretization=1).mask.sum() == 1
        for Z in (np.zeros((1, 1)), np.zeros((3, 5)), sp.csr_matrix((3, 5))):
            r = scgp_rectangular(Z)
            assert r.row_mask.all() and r.col_mask.all() and r.score == 0.0
            assert r.singular_value == 0.0 and r.ambiguity == 0.0
        r = scgp_rectangular(np.array([[3.0]]))
        assert r.row_mask.tolist() == [True] and r.col_mask.tolist() == [True]
        assert r.score == pytest.approx(3.0) and r.singular_value == pytest.approx(3.0)
        r = scgp_rectangular(np.array([[1.0, 2.0, 0.5]]))
        assert r.singular_value == pytest.approx(np.linalg.norm([1, 2, 0.5]))
        # Negative-only matrices.
        N = -np.random.default_rng(0).random((6, 6))
        N = N + N.T
        r = scgp(N)
        assert r.eigenvalue < 0 and r.mask.sum() >= 1
        best, _ = brute_all_subsets(N)
        assert r.score <= r_of(N, best) + 1e-12
        r = scgp_rectangular(-np.ones((4, 5)))
        assert r.score == 0.0  # rows or columns alone score 0; nothing beats it
        # A @ ones == 0 (a graph Laplacian): the deterministic fallback start.
        W = np.zeros((8, 8))  # a star: Laplacian eigenvalues 0, 1 (x6), 8
        W[0, 1:] = W[1:, 0] = 1.0
        L = np.diag(W.sum(axis=1)) - W
        assert not (L @ np.ones(8)).any()
        lam = np.linalg.eigvalsh(L)
        for amb in (True, False):
            r = scgp(L, compute_ambiguity=amb)
            assert r.eigenvalue == pytest.approx(lam[-1], rel=1e-6)
            assert r.converged


def test_bipartite_plus_minus_spectrum_converges():
    # Eigenvalues come in ± pairs: a single power iteration would oscillate.
    rng = np.random.default_rng(1)
    B = rng.random((6, 9))
    A = np.block([[np.zeros((6, 6)), B], [B.T, np.zeros((9, 9))]])
    r = scgp(A)
    s = np.linalg.svd(B, compute_uv=False)
    assert r.converged
    assert r.eigenvalue == pytest.approx(s[0], rel=1e-8)
    assert r.ambiguity == pytest.approx(1.0, abs=1e-6)
    assert r.indicator.sum() > 0


def test_max_iter_respected():
    A, _ = planted(0)
    r = scgp(A - 0.1, max_iter=1)
    assert r.n_iter == 1 and not r.converged
    assert r.mask.dtype == bool and r.mask.shape == (300,)
    # max_iter bounds the iteration, which sparse (and large dense) input runs.
    r = scgp_rectangular(sp.csr_matrix(planted_rect(0)[0]), max_iter=2, tol=1e-14)
    assert r.n_iter == 2 and not r.converged


def test_small_dense_rectangular_is_solved_directly():
    """A dense affinity with a side of at most 256 is solved by LAPACK on its
    smaller Gram matrix: one step, converged, and the same selection and
    singular pair as the alternating iteration (run on the sparse copy)."""
    for seed in range(3):
        A = planted_rect(seed)[0]
        for M in (A, A.T.copy()):
            direct = scgp_rectangular(M)
            iterated = scgp_rectangular(sp.csr_matrix(M), tol=1e-12, max_iter=2000)
            assert direct.n_iter == 1 and direct.converged
            np.testing.assert_array_equal(direct.row_mask, iterated.row_mask)
            np.testing.assert_array_equal(direct.col_mask, iterated.col_mask)
            np.testing.assert_allclose(direct.singular_value, iterated.singular_value, rtol=1e-9)
            np.testing.assert_allclose(direct.col_indicator, iterated.col_indicator, atol=1e-6)
            # The iteration's second Ritz value is an estimate; the direct one is exact.
            sv = np.linalg.svd(M, compute_uv=False)
            np.testing.assert_allclose(direct.ambiguity, sv[1] / sv[0], rtol=1e-9)


# --------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.ones((3, 4)), "square"),
        (np.array([[0.0, 1.0], [0.0, 0.0]]), "symmetric"),
        (np.array([[0.0, np.nan], [np.nan, 0.0]]), "NaN or infinite"),
        (np.array([[np.inf]]), "NaN or infinite"),
        (np.zeros((0, 0)), "empty"),
        (np.ones(3), "2-D"),
        (np.array([["a", "b"], ["b", "a"]]), "real numeric"),
        (np.array([[1, None], [None, 1]], dtype=object), "real numeric"),
        (None, "real numeric"),
        (sp.csr_matrix(np.array([[0.0, 1.0], [0.0, 0.0]])), "symmetric"),
    ],
)
def test_scgp_bad_matrix(bad, match):
    with pytest.raises(ValueError, match=match):
        scgp(bad)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.array([[1.0, np.nan]]), "NaN or infinite"),
        (np.zeros((0, 3)), "empty"),
        (np.ones((2, 2, 2)), "2-D"),
        (np.array([["x"]]), "real numeric"),
    ],
)
def test_rectangular_bad_matrix(bad, match):
    with pytest.raises(ValueError, match=match):
        scgp_rectangular(bad)


@pytest.mark.parametrize("fn", [scgp, scgp_rectangular])
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"discretization": "best"}, "'optimal', 'fast' or an integer k"),
        ({"discretization": None}, "'optimal', 'fast' or an integer k"),
        ({"discretization": 2.5}, "'optimal', 'fast' or an integer k"),
        ({"discretization": True}, "'optimal', 'fast' or an integer k"),
        ({"discretization": 0}, "1 <= k <= 4"),
        ({"discretization": 5}, "1 <= k <= 4"),
        ({"max_iter": 0}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"tol": 0.0}, "tol"),
        ({"tol": -1e-3}, "tol"),
        ({"tol": float("nan")}, "tol"),
    ],
)
def test_bad_options(fn, kwargs, match):
    A = np.eye(4)
    with pytest.raises(ValueError, match=match):
        fn(A, **kwargs)


@pytest.mark.parametrize("shift", [float("nan"), float("inf"), "1", None, True])
def test_bad_shift(shift):
    with pytest.raises(ValueError, match="shift"):
        scgp(np.eye(3), shift=shift)


def test_symmetry_tolerance_is_relative():
    A = np.array([[0.0, 1e6], [1e6 * (1 + 1e-12), 0.0]])
    assert scgp(A).mask.all()  # rounding-level asymmetry is accepted
    A32 = np.array([[0.0, 1.0], [1.0 + 1e-5, 0.0]], dtype=np.float32)
    assert scgp(A32).mask.all()
    with pytest.raises(ValueError, match="symmetric"):
        scgp(np.array([[0.0, 1.0], [1.01, 0.0]]))


def test_ambiguity_with_mirrored_second_eigenvalue():
    """λ₂ = +1 and -1 together (as in the corner problem) must not average to 0."""
    rng = np.random.default_rng(5)
    Q, _ = np.linalg.qr(rng.standard_normal((20, 20)))
    values = np.zeros(20)
    values[:4] = [3.0, 1.0, -1.0, -1.0]
    A = (Q * values) @ Q.T
    A = 0.5 * (A + A.T)
    assert scgp(A).ambiguity == pytest.approx(1 / 3, abs=1e-3)



@pytest.mark.parametrize(
    "A", [[[-1.0]], [[-1.0, -2.0]], [[-1.0], [-3.0]], [[-1.0, -1.0], [-1.0, -1.0]]]
)
def test_rectangular_all_negative_selects_no_joint_set(A) -> None:
    # Nothing is above the chance level: no joint set beats a one-sided one.
    r = scgp_rectangular(np.array(A))
    assert r.score == 0.0 and not (r.row_mask.any() and r.col_mask.any())


def test_rectangular_one_sided_set_scores_exactly_zero() -> None:
    # Found by the long property run: a tiny negative constant matrix left
    # rounding (6e-126) in the complement's score of a rows-only set.
    r = scgp_rectangular(np.full((2, 6), -8.04495694e-112))
    assert not (r.row_mask.any() and r.col_mask.any())
    assert r.score == 0.0
