"""Working-frame kernels of the paired 2-D models, for the engine's correspondence loop.

The pieces `scgp_robust.engine_fast` needs of each model (homography,
fundamental matrix, affine map, similarity), written for small batches with
as few numpy calls as possible: a call of the loop costs well under a
millisecond, so every numpy call counts (each costs 1-5 us on a busy
machine, whatever the size of its small array). All of them work in one
normalized frame (each image centred and scaled to unit RMS spread, so no
solver needs a normalization of its own):

* `_Points`: the correspondences and the per-point rows every fit reuses;
* minimal solvers, batched over samples (closed form or one batched solve);
* squared residuals of a batch of hypotheses on every point (float32) and
  of one model (float64);
* (weighted) least-squares fits from moment matrices, LAPACK called directly;
* the algebraic scale of each fit (its error over the geometric one);
* the map of working-frame parameters back to pixels;
* `_LeanModel` bundling them, and the registry `_LEAN_MODELS`.

Models know nothing of the loop: this module imports only numpy, scipy and
its sibling models.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from . import _projective as pj
from .essential import five_point
from .fundamental import seven_point_roots

_F32 = np.float32


def _lapack() -> Any:
    """``scipy.linalg.lapack``, imported on first use.

    scipy's import is most of this package's (0.2-0.3 s), and the compiled
    loop never needs it: only the numpy loop's fits and the estimators'
    ambiguity do.
    """
    from scipy.linalg import lapack

    return lapack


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
        lapack = _lapack()
        c, x, info = lapack.dposv(G, _ONES9)
        if info == 0:
            x, info = lapack.dpotrs(c, x)
            if info == 0:
                return _scale_like_cv2(x)
    # Nearly minimal or exact: the eigen test of a one-dimensional null space.
    ev, V = np.linalg.eigh(G)
    if not ev[1] > 1e-12 * ev[-1]:
        return None
    return _scale_like_cv2(V[:, 0])


_ONES9 = np.ones(9)


def _scale_like_cv2(h: np.ndarray) -> np.ndarray | None:
    """Flat ``H`` scaled to ``H[2, 2] = 1`` as cv2 does (unit norm when ``H[2, 2]`` is ~0).

    None when ``H`` is zero or not finite.
    """
    h = h.reshape(9)
    nrm = math.sqrt(float(h @ h))
    if not (nrm > 0 and math.isfinite(nrm)):
        return None
    h8 = float(h[8])
    # A division, not a product with the reciprocal: x * (1 / x) can be
    # 0.9999999999999999, and cv2's H[2, 2] is exactly 1.
    return h / h8 if abs(h8) > 1e-12 * nrm else h / nrm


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
    ev, V, info = _lapack().dsyevd(G)
    if info != 0 or not ev[1] > 1e-12 * ev[-1]:
        return None
    return _rank2_unit(V[:, 0].reshape(3, 3))


def _rank2_unit(F: np.ndarray) -> np.ndarray | None:
    """The nearest rank-2 matrix to ``F`` (zero smallest singular value), unit norm, flat."""
    u, s, vh, info = _lapack().dgesdd(F)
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
    """Affine maps of the samples ``c`` (``(4, M, 3)``; non-collinear sources), ``(K, 6)``.

    A source triangle is degenerate when its area is below
    ``_DEGENERACY_TOL`` relative to its mean squared spread (unit free).
    The destination is not tested: a singular map (rank 1 or 0, as in
    OpenCV's ``usac_Affine2D`` data) sends every triangle to a flat one, and
    is still the map the points determine.
    """
    src = np.moveaxis(c[0:2], 0, -1)
    dst = np.moveaxis(c[2:4], 0, -1)
    p = np.stack([src, dst])
    d = p - p.mean(axis=2, keepdims=True)
    spread = np.einsum("ikjl,ikjl->ik", d, d) * (1.0 / 3.0)
    a = np.abs(pj.triangle_areas(d, np.array([[0, 1, 2]]))[..., 0])
    keep = (a[0] * 2.0 >= _DEGENERACY_TOL * spread[0]) & (spread[0] > 0)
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


def _weighted_affine(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None) -> np.ndarray | None:
    """(Weighted) least-squares affine map ``dst ≈ L src + c`` in any dimension ``d``.

    Centred normal equations; the flat ``(d * (d + 1),)`` rows of ``[L | c]``,
    or None when the sources are degenerate (collinear in 2-D, flat in 3-D).
    """
    k = src.shape[1]
    wn = np.full(src.shape[0], 1.0 / src.shape[0]) if w is None else w / w.sum()
    ms = wn @ src
    md = wn @ dst
    d = src - ms
    dw = d * wn[:, None]
    C = dw.T @ d
    ev = np.linalg.eigvalsh(C)
    if not ev[-1] > 0 or ev[0] < 1e-12 * ev[-1]:
        return None
    L = np.linalg.solve(C, dw.T @ (dst - md)).T  # (d, d)
    A = np.empty((k, k + 1))
    A[:, :k] = L
    A[:, k] = md - L @ ms
    return A.reshape(-1) if np.all(np.isfinite(A)) else None


def _a_fit(pts: _Points, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
    """(Weighted) least-squares affine map (centred normal equations); None if collinear."""
    sel = pts.data[mask]
    if sel.shape[0] < 3:
        return None
    return _weighted_affine(sel[:, 0:2], sel[:, 2:4], w)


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


def _unit_alg_scale(a: np.ndarray, pts: Any, mask: np.ndarray) -> np.ndarray:
    """Unit scales, for every model whose fit minimizes the residual itself.

    The affine maps (transfer error), the total-least-squares lines, planes
    and regressors, the 3-D affine maps and PnP's reprojection fit: the
    polish needs no algebraic rescaling.
    """
    return np.ones(int(np.count_nonzero(mask)))


# ----------------------------------------------------------------- essential
# Points are normalized camera coordinates (K⁻¹ x) and the frame is the
# identity (`_identity_frame`), so the fundamental matrix's
# Sampson distance, its 8-point moment rows and algebraic scale serve E as
# they are; only the minimal solver and the projection of a fit differ.
def _identity_frame(
    data: np.ndarray, sums: np.ndarray, threshold: float
) -> tuple[tuple[np.ndarray, ...], float] | None:
    """The essential matrix's working frame: the coordinates as given.

    Centring or scaling normalized camera coordinates would make E a general
    rank-2 matrix in the frame, which the five-point solver cannot represent.
    None when every point coincides in one image.
    """
    x0, y0, x1, y1 = np.ptp(data, axis=0).tolist()  # one reduction for both images
    if not ((x0 or y0) and (x1 or y1)):
        return None
    return IDENTITY_FRAME, threshold


_EYE3 = np.eye(3)
_EYE3.flags.writeable = False
# E's frame, ``(Ta, Tb, Tb⁻¹)`` all the identity: one read-only tuple shared
# by every call (and by the compiled path, `engine_fast._fit_pairs_compiled`).
IDENTITY_FRAME = (_EYE3, _EYE3, _EYE3)


# Hypotheses a strided prefilter keeps at the least, and the share kept.
_PRESCORE_MIN_KEEP = 24
_PRESCORE_KEEP = 0.25


def _strided_prefilter(
    score_sq: Callable[[np.ndarray, _Points], np.ndarray],
    points: int,
    H: np.ndarray,
    spec: _Points,
    t2: float,
    rng: np.random.Generator,
    first: bool,
) -> np.ndarray:
    """The hypotheses worth scoring on every point: the best by MSAC on a strided subset.

    A preemptive test (Nistér's preemptive RANSAC scores on a few points
    first too) for models with many solutions per sample (the five-point
    solver's 10): ``points`` evenly spaced points of the spectral set, the
    best quarter of the hypotheses (at least ``_PRESCORE_MIN_KEEP``) kept,
    in their drawn order, in every round. Draws no random numbers.
    """
    k = H.shape[0]
    keep = max(_PRESCORE_MIN_KEEP, int(math.ceil(_PRESCORE_KEEP * k)))
    if k <= keep or spec.n <= 2 * points:
        return H
    sub = _Points(spec.data[:: spec.n // points])
    R = score_sq(H, sub)
    # MSAC at the loop's comparison width (engine_fast._SCORE_WIDTH, 1.5).
    q = np.maximum(np.float32(1.0) - R * np.float32(1.0 / (t2 * 2.25)), np.float32(0.0))
    top = np.sort(np.argpartition(-q.sum(axis=1), keep - 1)[:keep])
    return H[top]


def _two_stage_prefilter(
    H: np.ndarray,
    n: int,
    t2: float,
    rng: np.random.Generator,
    score_on: Callable[[np.ndarray, np.ndarray], np.ndarray],
    points: int,
    head: int,
) -> np.ndarray:
    """Preemptive verification by inlier counts on ``points`` random points, in two stages.

    ``score_on(H, idx)`` gives the squared residuals of the hypotheses on
    the points ``idx``. Hypotheses without an inlier among the first
    ``head`` points are dropped before the rest are counted (most wrong
    ones have none); those with at least half the best count (and one
    inlier) are kept (Nistér's preemptive RANSAC, 2003, with a count
    instead of a fixed budget). Sets of at most ``2 * points`` points keep
    every hypothesis. The pose and 3-D map models use it.
    """
    if n <= 2 * points:
        return H
    sub = rng.choice(n, size=points, replace=False)
    counts = np.count_nonzero(score_on(H, sub[:head]) <= t2, axis=1)
    alive = counts > 0
    if not alive.any():
        return H[:0]
    H, counts = H[alive], counts[alive]
    counts += np.count_nonzero(score_on(H, sub[head:]) <= t2, axis=1)
    top = int(counts.max())
    return H[counts >= max(1, (top + 1) // 2)]


def _e_minimal(c: np.ndarray) -> np.ndarray:
    """Five-point essential matrices of the samples ``c`` (``(4, M, 5)``), ``(K, 9)``.

    Up to 10 per sample.
    """
    x1 = np.stack([c[0], c[1]], axis=-1)
    x2 = np.stack([c[2], c[3]], axis=-1)
    return five_point(x1, x2)[0]


def _e_fit(pts: _Points, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
    """(Weighted) 8-point fit on the selected points, projected to the nearest essential matrix."""
    R = pts.epipolar_rows()[mask]
    if R.shape[0] < 8:
        return None
    G = R.T @ R if w is None else (R.T * w) @ R
    # Hartley's normalization of the selected points, applied to the moment
    # matrix: normalized camera coordinates (|x| ~ 0.3 against a third
    # coordinate of 1) make a badly conditioned 8-point system, and the loop's
    # frame must stay the identity for E. With x' = T x the rows become
    # kron(T2, T1) rows, so G' = kron(T2, T1) G kron(T2, T1)ᵀ.
    # The (weighted) moments it needs are entries of G itself: row entry
    # 3 i + j is x2_i x1_j, so 8 is 1, 6 and 7 are x1, y1, 2 and 5 are x2, y2.
    g = G.ravel()
    n = g[80]
    if not n > 0:
        return None
    inv = 1.0 / n
    m1x, m1y, m2x, m2y = g[62] * inv, g[71] * inv, g[26] * inv, g[53] * inv
    v1 = (g[60] + g[70]) * inv - m1x * m1x - m1y * m1y
    v2 = (g[20] + g[50]) * inv - m2x * m2x - m2y * m2y
    s1 = math.sqrt(2.0 / max(v1, 1e-300))
    s2 = math.sqrt(2.0 / max(v2, 1e-300))
    T1 = np.array([[s1, 0.0, -s1 * m1x], [0.0, s1, -s1 * m1y], [0.0, 0.0, 1.0]])
    T2 = np.array([[s2, 0.0, -s2 * m2x], [0.0, s2, -s2 * m2y], [0.0, 0.0, 1.0]])
    # In the normalized points x2'ᵀ F' x1' = 0 with F = T2ᵀ F' T1; their rows
    # are kron(T2, T1) r, so the objective is f'ᵀ (Kr G Krᵀ) f'.
    Kr = (T2[:, None, :, None] * T1[None, :, None, :]).reshape(9, 9)
    Gn = Kr @ G @ Kr.T
    ev, V, info = _lapack().dsyevd(Gn)
    if info != 0 or not ev[1] > 1e-12 * ev[-1]:
        return None
    F = T2.T @ V[:, 0].reshape(3, 3) @ T1
    # The nearest essential matrix: singular values (1, 1, 0) (LAPACK directly).
    u, sv, vh, info = _lapack().dgesdd(F)
    if info != 0 or not sv[1] > 1e-12 * sv[0]:
        return None
    E = (u[:, :2] @ vh[:2]).reshape(9)
    E *= 1.0 / math.sqrt(2.0)
    return E


def _e_to_pixels(e: np.ndarray, frame: tuple[np.ndarray, ...]) -> np.ndarray | None:
    """E is reported in normalized coordinates (as cv2 does): unit norm, ``(3, 3)``."""
    E = e.reshape(3, 3)
    nrm = math.sqrt(float(np.einsum("ij,ij->", E, E)))
    if not (nrm > 0 and math.isfinite(nrm)):
        return None
    return E * (1.0 / nrm)


# ----------------------------------------------------------------- registry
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
    #: Container of the working-frame points, built from the ``(N, D)`` data
    #: (the 2-D models' `_Points`; the pose and 3-D models bring their own).
    points: Callable[[np.ndarray], Any] = _Points
    #: A working frame of the model's own: ``frame(data, sums, threshold)``
    #: normalizes the private ``data`` in place and returns ``(frame,
    #: threshold in working units)`` for ``to_pixels``, or None when the data
    #: are degenerate. None: the 2-D models' frame (each image centred and
    #: scaled to unit RMS spread).
    frame: Callable[[np.ndarray, np.ndarray, float], Any] | None = None
    #: Sampling schedule (``{"first": ..., "stage": ...}``); None: the
    #: engine's ``DEFAULT_SCHEDULE`` entry of ``name``.
    schedule: dict[str, int] | None = None
    #: Preemptive verification: ``prefilter(hypotheses, spec_points, t2, rng,
    #: first)`` keeps the hypotheses worth scoring on the whole spectral set
    #: (``first``: the round that shows the chance level); None: every
    #: hypothesis is scored.
    prefilter: Callable[..., np.ndarray] | None = None
    #: Most solutions of one minimal sample. With one, ``maxIters`` counts
    #: the samples that give a hypothesis (cv2's iterations); otherwise
    #: every sample drawn.
    solutions: int = 1
    #: The loop's end: True, the reweighted (Tukey) polish and the widened
    #: search of the image models; False, a refit and reselection of the
    #: winner's inliers to a fixed point, then ``refine`` (a model whose
    #: answer must be the least-squares fit of its inliers: the single-set
    #: and generic models).
    polish: bool = True
    #: ``refine(params, points, mask)``: the model's own polish of a fit on
    #: the selected points (e.g. a circle's geometric Gauss-Newton), run once
    #: on the winner when ``polish`` is False; None when the model has none.
    refine: Callable[[np.ndarray, Any, np.ndarray], np.ndarray | None] | None = None
    #: Inner fits of the local optimization of each new best (None: the
    #: engine's ``_LO_INNER``).
    lo_inner: int | None = None
    #: Compare candidates by the affinity kernel's consensus (the sum of
    #: the kernel of every residual, which rewards tightness) rather than
    #: MSAC's truncated quadratic: for single-set models, whose uniform
    #: outliers crowd a wide band around any line or plane.
    kernel_consensus: bool = False
    #: RANSAC's stopping bound on the share of inliers above chance: the
    #: points a hypothesis holds by chance (the first round's median share
    #: within the threshold) are not counted as evidence of the structure.
    chance_bound: bool = False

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
        solutions=3,
    ),
    "essential": _LeanModel(
        "essential",
        5,
        _e_minimal,
        _f_score_sq,
        _f_sq,
        _e_fit,
        _f_alg_scale,
        _e_to_pixels,
        min_fit=8,
        frame=_identity_frame,
        prefilter=partial(_strided_prefilter, _f_score_sq, 128),
        solutions=10,
    ),
    "affine": _LeanModel(
        "affine", 3, _a_minimal, _a_score_sq, _a_sq, _a_fit, _unit_alg_scale, _a_to_pixels
    ),
    "partial_affine": _LeanModel(
        "partial_affine", 2, _s_minimal, _a_score_sq, _a_sq, _s_fit, _unit_alg_scale, _a_to_pixels
    ),
}
