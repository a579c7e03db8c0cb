"""Essential matrix: the five-point minimal solver, batched, and the essential projection.

The essential matrix ``E = [t]ₓ R`` of two calibrated views relates
normalized image points (``K⁻¹ x``, homogeneous) by ``x₂ᵀ E x₁ = 0``. It has
5 degrees of freedom: rank 2 with two equal singular values, i.e.
``det E = 0`` and ``2 E Eᵀ E - tr(E Eᵀ) E = 0`` (Demazure's cubic
constraints).

`five_point` solves the minimal problem for a batch of 5-point samples as
Stewénius, Engels and Nistér do ("Recent developments on direct relative
orientation", ISPRS 2006), with every step batched over samples in numpy:

1. the 4-D null space ``E = x X + y Y + z Z + W`` of each ``5 x 9``
   epipolar system (one batched SVD);
2. the ten cubic constraints as a ``10 x 20`` coefficient matrix over the
   monomials of degree <= 3 in ``x, y, z`` (polynomial products by fixed
   multiplication tables, so the whole batch is a few einsums);
3. Gauss-Jordan elimination of the ten cubic monomials (one batched
   ``10 x 10`` solve), which gives the ``10 x 10`` action matrix of
   multiplication by ``x`` on the quotient ring's basis
   ``{x², xy, y², xz, yz, z², x, y, z, 1}``;
4. its eigenvectors (batched ``numpy.linalg.eig``): each real eigenvector
   is a monomial vector evaluated at one solution, so ``x, y, z`` are read
   off it. Up to 10 real solutions per sample.

OpenCV's ``five-point.cpp`` and the compiled loop
(``scgp_robust/_native/essential.hpp``) solve the same constraints by
Nistér's tenth-degree polynomial instead, at about half the cost per
sample in C++; the roots are the same except on near-degenerate samples,
where a near-double root may be lost or split (about one small-motion
sample in 200; the tests compare the solution sets). In numpy the
eigenvalue route batches over samples (one batched ``eig``); a per-root
Sturm bisection would not.

This module imports only numpy (and the models' `_linalg`); it knows nothing of the
loop.
"""

from __future__ import annotations

import math

import numpy as np

from . import _sampson_lm as slm
from ._linalg import mixture_noise
from ._sampson_lm import exp_so3 as _exp_so3
from ._sampson_lm import homogeneous_rows as _homogeneous_rows
from ._sampson_lm import pulled as _pulled
from ._sampson_lm import sampson_batch as _sampson_batch
from ._sampson_lm import skew as _skew

__all__ = [
    "decompose_essential",
    "essential_from_rt",
    "five_point",
    "project_to_essential",
]

# Monomials of degree <= 3 in (x, y, z): the ten cubic ones first (they are
# eliminated), then the quotient basis b = [x², xy, y², xz, yz, z², x, y, z, 1]
# (GRevLex order, as Stewénius lays them out).
_CUBIC = [
    (3, 0, 0), (2, 1, 0), (1, 2, 0), (0, 3, 0), (2, 0, 1),
    (1, 1, 1), (0, 2, 1), (1, 0, 2), (0, 1, 2), (0, 0, 3),
]
_BASIS = [
    (2, 0, 0), (1, 1, 0), (0, 2, 0), (1, 0, 1), (0, 1, 1),
    (0, 0, 2), (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0),
]
_MONO3 = _CUBIC + _BASIS
_IDX3 = {e: i for i, e in enumerate(_MONO3)}
# Degree <= 1: the coefficients of x, y, z, 1 (the null-space basis X, Y, Z, W).
_LIN = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]
# Degree <= 2 (the last ten of _MONO3).
_MONO2 = _BASIS
_IDX2 = {e: i for i, e in enumerate(_MONO2)}


def _add(a: tuple[int, ...], b: tuple[int, ...]) -> tuple[int, int, int]:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


# Multiplication tables: (linear x linear -> quadratic) and (quadratic x linear -> cubic),
# flattened so that a product is one matrix product of the outer coefficients.
_T12 = np.zeros((4, 4, 10))
for _p, _a in enumerate(_LIN):
    for _q, _b in enumerate(_LIN):
        _T12[_p, _q, _IDX2[_add(_a, _b)]] = 1.0
_T12 = _T12.reshape(16, 10)
_T23 = np.zeros((10, 4, 20))
for _p, _a in enumerate(_MONO2):
    for _q, _b in enumerate(_LIN):
        _T23[_p, _q, _IDX3[_add(_a, _b)]] = 1.0
_T23 = _T23.reshape(40, 20)
del _p, _q, _a, _b

# The action matrix of multiplication by x on the basis: x · b_i is either a
# cubic monomial (its row after elimination) or another basis monomial.
_ACT_FROM_CUBIC: list[tuple[int, int]] = []  # (basis row, cubic index)
_ACT_FROM_BASIS: list[tuple[int, int]] = []  # (basis row, basis column)
for _i, _e in enumerate(_BASIS):
    _m = _add(_e, (1, 0, 0))
    if _m in _IDX2 and sum(_m) <= 2:
        _ACT_FROM_BASIS.append((_i, _IDX2[_m]))
    else:
        _ACT_FROM_CUBIC.append((_i, _IDX3[_m]))
del _i, _e, _m
_ACT_ROWS_C = np.array([r for r, _ in _ACT_FROM_CUBIC])
_ACT_CUBIC = np.array([c for _, c in _ACT_FROM_CUBIC])
_ACT_ROWS_B = np.array([r for r, _ in _ACT_FROM_BASIS])
_ACT_BASIS = np.array([c for _, c in _ACT_FROM_BASIS])
# Positions of x, y, z and 1 in the basis.
_BX, _BY, _BZ, _B1 = 6, 7, 8, 9

# A sample whose epipolar system has a 5th singular value below this share
# of its largest is degenerate (coincident points, or fewer than five
# independent constraints).
_RANK_TOL = 1e-9
# Eigenvalues whose imaginary part exceeds this share of their modulus are
# complex roots.
_IMAG_TOL = 1e-6


def _lin_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Product of linear polynomials ``(..., 4)`` x ``(..., 4)`` -> quadratic ``(..., 10)``."""
    outer = p[..., :, None] * q[..., None, :]
    return outer.reshape(*outer.shape[:-2], 16) @ _T12


def _quad_lin_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Product of a quadratic ``(..., 10)`` and a linear ``(..., 4)`` polynomial: ``(..., 20)``."""
    outer = p[..., :, None] * q[..., None, :]
    return outer.reshape(*outer.shape[:-2], 40) @ _T23


def _constraint_matrix(basis: np.ndarray) -> np.ndarray:
    """The ``(M, 10, 20)`` coefficients of ``det E`` and ``2 E Eᵀ E - tr(E Eᵀ) E``.

    ``basis`` is ``(M, 4, 9)``: the null vectors ``X, Y, Z, W`` (row-major
    3x3) of each sample, ``E = x X + y Y + z Z + W``.
    """
    M = basis.shape[0]
    E = np.moveaxis(basis, 1, 2).reshape(M, 3, 3, 4)  # entry (i, j): linear polynomial
    # E Eᵀ: (i, j) = Σ_k E_ik E_jk, quadratic: the sum over k inside one
    # contraction, then the multiplication table (fewer temporaries).
    EEt = np.einsum("mikp,mjkq->mijpq", E, E).reshape(M, 3, 3, 16) @ _T12  # (M, 3, 3, 10)
    tr = EEt[:, 0, 0] + EEt[:, 1, 1] + EEt[:, 2, 2]  # (M, 10)
    # 2 (E Eᵀ E)_ij - tr(E Eᵀ) E_ij, cubic: (E Eᵀ E)_ij = Σ_k (E Eᵀ)_ik E_kj.
    P = 2.0 * np.einsum("mikr,mkjq->mijrq", EEt, E)
    P -= tr[:, None, None, :, None] * E[:, :, :, None, :]
    C = P.reshape(M, 9, 40) @ _T23
    # det E = row0 · (row1 x row2).
    r0, r1, r2 = E[:, 0], E[:, 1], E[:, 2]  # (M, 3, 4)
    cof = np.stack(
        [
            _lin_mul(r1[:, 1], r2[:, 2]) - _lin_mul(r1[:, 2], r2[:, 1]),
            _lin_mul(r1[:, 2], r2[:, 0]) - _lin_mul(r1[:, 0], r2[:, 2]),
            _lin_mul(r1[:, 0], r2[:, 1]) - _lin_mul(r1[:, 1], r2[:, 0]),
        ],
        axis=1,
    )  # (M, 3, 10)
    det = _quad_lin_mul(cof, r0).sum(axis=1)  # (M, 20)
    return np.concatenate([det[:, None, :], C], axis=1)


def five_point(x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Essential matrices of a batch of 5-point samples (Stewénius' five-point solver).

    Parameters
    ----------
    x1, x2 : ndarray of shape (M, 5, 2)
        Normalized image coordinates (``K⁻¹ x``, without the trailing 1) of
        each sample's five correspondences in the first and second view.

    Returns
    -------
    E : ndarray of shape (K, 9)
        Row-major essential matrices with unit Frobenius norm, up to 10 per
        sample (the real roots), satisfying ``x2ᵀ E x1 = 0`` on the sample.
    sample : ndarray of shape (K,), int
        The sample each solution came from. Degenerate samples (fewer than
        five independent epipolar constraints) give none.
    """
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    if x1.ndim != 3 or x1.shape[1:] != (5, 2) or x2.shape != x1.shape:
        raise ValueError(
            f"x1 and x2 must both have shape (M, 5, 2); got {x1.shape} and {x2.shape}."
        )
    M = x1.shape[0]
    empty = (np.empty((0, 9)), np.empty(0, dtype=np.int64))
    if M == 0:
        return empty
    h1 = np.concatenate([x1, np.ones((M, 5, 1))], axis=2)
    h2 = np.concatenate([x2, np.ones((M, 5, 1))], axis=2)
    # Row of x2ᵀ E x1 = 0 for row-major E: kron(x2, x1).
    Q = (h2[:, :, :, None] * h1[:, :, None, :]).reshape(M, 5, 9)
    # The null space: the last 4 columns of the complete QR of Qᵀ (a batched
    # QR costs a fifth of a batched SVD); the diagonal of R tests the rank.
    with np.errstate(all="ignore"):
        Qf, Rf = np.linalg.qr(np.swapaxes(Q, 1, 2), mode="complete")  # (M, 9, 9), (M, 9, 5)
    d = np.abs(np.diagonal(Rf[:, :5, :5], axis1=1, axis2=2))
    ok = np.isfinite(d).all(axis=1) & (d.min(axis=1) > _RANK_TOL * d.max(axis=1))
    if not ok.all():
        if not ok.any():
            return empty
        Qf, idx = Qf[ok], np.flatnonzero(ok)
    else:
        idx = np.arange(M)
    basis = np.swapaxes(Qf[:, :, 5:9], 1, 2)  # (M, 4, 9): X, Y, Z, W
    A = _constraint_matrix(basis)
    B = _eliminate(A)
    if B is None:
        return empty
    B, keep = B
    basis, idx = basis[keep], idx[keep]
    K = B.shape[0]
    act = np.zeros((K, 10, 10))
    act[:, _ACT_ROWS_C] = -B[:, _ACT_CUBIC]
    act[:, _ACT_ROWS_B, _ACT_BASIS] = 1.0
    with np.errstate(all="ignore"):
        w, V = np.linalg.eig(act)  # V[:, :, k]: eigenvector of eigenvalue w[:, k]
    real = np.abs(w.imag) <= _IMAG_TOL * np.maximum(np.abs(w), 1.0)
    real &= np.abs(V[:, _B1, :]) > 1e-12 * np.abs(V).max(axis=1)
    s_idx, r_idx = np.nonzero(real)
    if s_idx.shape[0] == 0:
        return empty
    vec = V[s_idx, :, r_idx]  # (S, 10)
    one = vec[:, _B1]
    x = (vec[:, _BX] / one).real
    y = (vec[:, _BY] / one).real
    z = (vec[:, _BZ] / one).real
    coef = np.stack([x, y, z, np.ones_like(x)], axis=1)  # (S, 4)
    E = np.einsum("sk,skp->sp", coef, basis[s_idx])
    nrm = np.sqrt(np.einsum("sp,sp->s", E, E))
    good = np.isfinite(nrm) & (nrm > 0)
    E = E[good] / nrm[good, None]
    return E, idx[s_idx[good]]


def _eliminate(A: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Gauss-Jordan on the cubic monomials: ``B`` with ``[I | B]`` row-equivalent to ``A``.

    Batched solve of the ``10 x 10`` cubic block; a sample whose block is
    singular (a non-generic configuration) is dropped. Returns ``(B,
    kept)`` or None when every sample is dropped.
    """
    M = A.shape[0]
    lhs, rhs = A[:, :, :10], A[:, :, 10:]
    try:
        B = np.linalg.solve(lhs, rhs)
        keep = np.isfinite(B).all(axis=(1, 2))
    except np.linalg.LinAlgError:
        # One singular block spoils the batched call: solve one at a time.
        B = np.full((M, 10, 10), np.nan)
        keep = np.zeros(M, dtype=bool)
        for i in range(M):
            try:
                B[i] = np.linalg.solve(lhs[i], rhs[i])
                keep[i] = bool(np.isfinite(B[i]).all())
            except np.linalg.LinAlgError:
                continue
    if not keep.any():
        return None
    kept = np.flatnonzero(keep)
    return (B if keep.all() else B[kept]), kept


def project_to_essential(F: np.ndarray) -> np.ndarray | None:
    """The nearest essential matrix to ``F`` in Frobenius norm, unit norm, flat ``(9,)``.

    The singular values ``(s₁, s₂, s₃)`` are replaced by ``(1, 1, 0)``
    (Hartley and Zisserman, Result 9.18: the nearest matrix with two equal
    singular values and a zero one has ``(s₁ + s₂)/2`` twice). None when
    ``F`` is not finite or rank < 2.
    """
    F = np.asarray(F, dtype=np.float64).reshape(3, 3)
    if not np.isfinite(F).all():
        return None
    U, s, Vt = np.linalg.svd(F)
    if not s[1] > 1e-12 * max(s[0], 1e-300):
        return None
    E = (U[:, :2] @ Vt[:2]).reshape(9)
    return E * (1.0 / math.sqrt(2.0))


def essential_from_rt(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``E = [t]ₓ R`` (unit Frobenius norm) for the motion ``X₂ = R X₁ + t``."""
    t = np.asarray(t, dtype=np.float64).reshape(3)
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    E = tx @ np.asarray(R, dtype=np.float64).reshape(3, 3)
    return E / np.linalg.norm(E)


def sampson_distances(E: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Signed Sampson distances ``(N,)`` of normalized points ``(N, 2)`` under one ``E``."""
    E = np.asarray(E, dtype=np.float64).reshape(3, 3)
    l2 = x1 @ E[:, :2].T + E[:, 2]  # E x1, (N, 3)
    l1 = x2 @ E[:2, :] + E[2, :]  # Eᵀ x2, (N, 3)
    e = np.einsum("ij,ij->i", l2[:, :2], x2) + l2[:, 2]
    den = l2[:, 0] ** 2 + l2[:, 1] ** 2 + l1[:, 0] ** 2 + l1[:, 1] ** 2
    with np.errstate(all="ignore"):
        return e / np.sqrt(den)


def decompose_essential(E: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(R1, R2, t)`` of ``E`` as ``cv2.decomposeEssentialMat``: the poses are ``(R1 | R2, ±t)``.

    ``E = U diag(1, 1, 0) Vᵀ`` with ``U``, ``V`` proper rotations;
    ``R1 = U W Vᵀ``, ``R2 = U Wᵀ Vᵀ`` (``W`` the quarter turn about z),
    ``t`` the last column of ``U`` (unit length).
    """
    U, _, Vt = np.linalg.svd(np.asarray(E, dtype=np.float64).reshape(3, 3))
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    R1 = U @ W @ Vt
    R2 = U @ W.T @ Vt
    t = U[:, 2:3].copy()
    return R1, R2, t


def refine_essential(
    E: np.ndarray,
    x1: np.ndarray,
    x2: np.ndarray,
    threshold: float,
    *,
    iterations: int = 10,
) -> np.ndarray:
    """Polish ``E`` on the essential manifold: Levenberg-Marquardt on robust Sampson distances.

    The linear 8-point refit (with the projection to two equal singular
    values) is not the maximum-likelihood E; cv2's USAC ends with a
    nonlinear polish too. Here ``E = [t]ₓ R`` is parametrized by a rotation
    increment (3) and a tangent step of the unit ``t`` (2), and the sum of
    Tukey's biweight of the Sampson distances is minimized by reweighted
    Levenberg-Marquardt (`_sampson_lm`: a chain-rule Jacobian; the weights
    reach zero at ``c``, 4.685 noise scales estimated from the inliers' median
    distance, within 1-3 thresholds). Each step is kept only if the robust
    cost falls. Returns a unit-norm flat ``(9,)`` E (``E`` itself when no
    step helped or too few points support it).
    """
    E = np.asarray(E, dtype=np.float64).reshape(3, 3)
    r = sampson_distances(E, x1, x2)
    inl = np.abs(r) <= threshold
    if np.count_nonzero(inl) < 8:
        return E.reshape(9) / np.linalg.norm(E)
    med = float(np.median(np.abs(r[inl])))
    c = min(max(4.685 * med / 0.6745, threshold), 3.0 * threshold)
    return _refine_c(E, x1, x2, c, iterations)


# Matches with more parallax than this many noise scales (``c / 4.685``)
# that triangulate behind a camera take no part in the polish.
_CHIRAL_SIGMAS = 3.0
def _chirality_mask(
    R1: np.ndarray, R2: np.ndarray, t: np.ndarray, h1: np.ndarray, h2: np.ndarray,
    min_sin: float,
) -> np.ndarray:
    """Whether each match (homogeneous ``(3, n)`` rows ``h1``, ``h2``) may be an inlier of E's pose.

    Of the four poses ``(R1 | R2, ±t)``, the one with the most matches in
    front of both cameras is E's; a match is rejected when it lies behind
    either camera under it with rays more than ``min_sin`` (a sine) apart.
    A wrong match near its epipolar line has a Sampson distance like an
    inlier's but a depth that is anywhere, behind the cameras about half the
    time, and with the leverage of a point off the scene's structure it
    pulls a polish off (on synthetic scenes with half the matches wrong,
    1-2 of them within two thresholds raised the median rotation error of
    least squares by half). Matches with less parallax than the noise are
    not judged: far points change sides with the noise.
    """
    bb = np.einsum("ij,ij->j", h2, h2)
    bt = t @ h2
    best = None
    for R in (R1, R2):
        a = R @ h1
        aa = np.einsum("ij,ij->j", a, a)
        ab = np.einsum("ij,ij->j", a, h2)
        at = t @ a
        det = aa * bb - ab * ab
        judged = det > min_sin * min_sin * aa * bb
        with np.errstate(all="ignore"):
            l1 = (ab * bt - at * bb) / det
            l2 = (aa * bt - ab * at) / det
        plus = judged & (l1 > 0) & (l2 > 0)
        minus = judged & (l1 < 0) & (l2 < 0)
        for front in (plus, minus):
            count = int(np.count_nonzero(front))
            if best is None or count > best[0]:
                best = (count, front | ~judged)
    return best[1]


class _EssentialManifold:
    """``E = [t]ₓ R``: a rotation increment (3) and a tangent step of the unit ``t`` (2)."""

    dim = 5

    def matrix(self, state: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        R, t = state
        return _skew(t) @ R

    def tangent(self, state: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        return np.linalg.svd(state[1].reshape(1, 3))[2][1:].T  # (3, 2)

    def perturbed(
        self, state: tuple[np.ndarray, np.ndarray], B: np.ndarray, j: int, eps: float
    ) -> np.ndarray:
        R, t = state
        if j < 3:
            dw = np.zeros(3)
            dw[j] = eps
            return _skew(t) @ (_exp_so3(dw) @ R)
        tj = t + eps * B[:, j - 3]
        return _skew(tj / np.linalg.norm(tj)) @ R

    def retract(
        self, state: tuple[np.ndarray, np.ndarray], B: np.ndarray, step: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        R, t = state
        t_new = t + B @ step[3:]
        t_new /= np.linalg.norm(t_new)
        return _exp_so3(step[:3]) @ R, t_new


def _refine_c(
    E: np.ndarray, x1: np.ndarray, x2: np.ndarray, c: float, iterations: int
) -> np.ndarray:
    """`refine_essential` at the Tukey width ``c``, without the matches behind a camera.

    After a first polish, the matches it fits only because each pulls E
    there (`_pulled`) are left out and the polish runs again.
    """
    E = np.asarray(E, dtype=np.float64).reshape(3, 3)
    r = sampson_distances(E, x1, x2)
    R, R2, t = decompose_essential(E)
    t = t[:, 0]
    if np.einsum("ij,ij->", _skew(t) @ R, E) < 0:
        t = -t
    near = np.abs(r) <= 2.0 * c  # the points that can matter during the polish
    h1 = _homogeneous_rows(x1[near])
    h2 = _homogeneous_rows(x2[near])
    ok = _chirality_mask(R, R2, t, h1, h2, _CHIRAL_SIGMAS * c / 4.685)
    manifold = _EssentialManifold()
    R, t = slm.polish(manifold, (R, t), h1[:, ok], h2[:, ok], c, iterations, leverage=_pulled)
    out = manifold.matrix((R, t)).reshape(9)
    return out / np.linalg.norm(out)


# Relative consensus gain of a round of `local_five_point` that earns another.
_ROUND_GAIN = 5e-3


def _msac(E: np.ndarray, x1: np.ndarray, x2: np.ndarray, t2w: float) -> np.ndarray:
    """Truncated-quadratic consensus of a batch ``(K, 9)`` of E (squared width ``t2w``)."""
    r = _sampson_batch(E.reshape(-1, 3, 3), _homogeneous_rows(x1), _homogeneous_rows(x2))
    return np.maximum(1.0 - r * r / t2w, 0.0).sum(axis=1)


def local_five_point(
    E: np.ndarray,
    x1: np.ndarray,
    x2: np.ndarray,
    threshold: float,
    rng: np.random.Generator,
    *,
    samples: int = 48,
    polish: int = 1,
    rounds: int = 1,
    widen: float = 2.0,
    width: float = 1.5,
) -> np.ndarray:
    """A last local search around ``E``: five-point models of its inliers, each polished.

    The loop's refits are linear (8-point, projected): on a few dozen noisy
    matches they can stop at an imprecise model holding half its support,
    and the translation direction suffers most. Here ``samples`` random
    5-subsets of the points within ``widen`` thresholds of the current best
    give five-point models (mostly clean samples: those points are mostly
    inliers); the ``polish`` of greatest truncated-quadratic consensus
    (reaching zero at ``width`` thresholds, the loop's comparison) are
    polished by `refine_essential` and replace the best when their
    consensus is larger; up to ``rounds`` rounds, until one gains less than
    0.5 %.
    The result gets a second polish at the fitted noise's width
    (`_wider_polish`). Returns a flat, unit-norm E.
    """
    E = np.asarray(E, dtype=np.float64).reshape(9)
    t2w = (threshold * width) ** 2
    start = refine_essential(E, x1, x2, threshold)
    best, best_q = start, float(_msac(start, x1, x2, t2w)[0])
    for _ in range(rounds):
        # Each round searches around the current best (LO until it stops improving).
        idx = np.flatnonzero(np.abs(sampson_distances(best, x1, x2)) <= widen * threshold)
        if idx.shape[0] < 6:
            break
        picks = np.argsort(rng.random((samples, idx.shape[0])), axis=1)[:, :5]
        sub = idx[picks]
        cand, _ = five_point(x1[sub], x2[sub])
        if cand.shape[0] == 0:
            break
        # Ranked on (at most 256 of) the widened inliers: the candidates come
        # from them, and points far from the best rarely count for any.
        rank = idx[:: max(1, idx.shape[0] // 256)]
        q = _msac(cand, x1[rank], x2[rank], t2w)
        before = best_q
        for i in np.argsort(-q)[:polish]:
            polished = refine_essential(cand[i], x1, x2, threshold)
            pq = float(_msac(polished, x1, x2, t2w)[0])
            if pq > best_q:
                best, best_q = polished, pq
        # Another round only after a real gain (rounding-level ones would
        # otherwise buy every round).
        if not best_q > before * (1.0 + _ROUND_GAIN):
            break
    return _wider_polish(best, x1, x2, threshold)


def _mixture_fit(r: np.ndarray, window: float, steps: int = 30) -> tuple[float, float] | None:
    """``(σ, inlier share)`` of 1-D residuals within ``window`` (Gaussian + uniform, by EM)."""
    return mixture_noise(r * r, window * window, False, (0.25 * window / 5.0) ** 2, steps)


def _mixture_loglik(r: np.ndarray, sigma: float, share: float, window: float) -> float:
    a = np.abs(r)
    p = share * np.exp(-0.5 * (a / sigma) ** 2) * math.sqrt(2.0 / math.pi) / sigma
    p = np.where(a <= window, p + (1.0 - share) / window, (1.0 - share) / window)
    return float(np.log(p).sum())


def _wider_polish(E: np.ndarray, x1: np.ndarray, x2: np.ndarray, threshold: float) -> np.ndarray:
    """Polish again with Tukey's width from the fitted noise (not capped by the threshold).

    `refine_essential` takes its width from the inliers' median, which a
    tight threshold truncates; with few outliers a width of 4.685 real noise
    scales (from a Gaussian-plus-uniform fit of the residuals within 5
    thresholds, as MLESAC models them) is more accurate, with many it admits
    outliers. The two are compared by that mixture's likelihood (its
    parameters fitted once, at ``E``), and the more likely is kept.
    """
    window = 5.0 * threshold
    r = sampson_distances(E, x1, x2)
    fit = _mixture_fit(r, window)
    if fit is None:
        return E
    sigma, share = fit
    c = min(max(4.685 * sigma, threshold), window)
    alt = _refine_c(E, x1, x2, c, 10)
    if _mixture_loglik(sampson_distances(alt, x1, x2), sigma, share, window) > _mixture_loglik(
        r, sigma, share, window
    ):
        return alt
    return E
