"""Shared helpers of the 2-D correspondence models (homography, affine, fundamental).

Everything here is batched: a leading ``(M, ...)`` axis runs over
hypotheses or samples, and nothing loops over points or samples in Python.

The helpers cover Hartley normalization, batched null vectors of DLT
systems, scale-invariant triangle areas for degeneracy tests, and the
point-transfer arithmetic shared by the residual functions (which must stay
finite: a point mapped to infinity gets the ``residual_cap`` of the data,
never inf/NaN).

Scale
-----
Residuals are covariant with the coordinates: scaling the data by ``s``
(and the parameters with it) scales every residual by ``s``, so a threshold
scaled by ``s`` selects the same inliers at 1e-12 as at 1e12. No tolerance
here is absolute, and "no meaningful correspondence" is a multiple of the
data's magnitude, not a fixed number of pixels.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "LARGE_RESIDUAL_RATIO",
    "MAX_RESIDUAL",
    "residual_cap",
    "split_pairs",
    "as_param_batch",
    "check_weights",
    "check_tol",
    "hartley_normalize",
    "inverse_normalization",
    "pair_normalizations",
    "null_vectors",
    "triangle_areas",
    "homography_dlt_rows",
    "fundamental_rows",
    "apply_homographies",
    "affine_residuals",
    "normalize_homographies",
    "squared_transfer",
    "symmetric_squared_transfer",
    "adjugates",
    "det3",
    "CHUNK_ELEMENTS",
]

#: The residual standing for "no meaningful correspondence" (a point mapped
#: onto or beyond the line at infinity, a failed hypothesis) is this many
#: times the largest coordinate magnitude of the data (`residual_cap`). It
#: must be relative: an absolute value (it once was 1e12) lies *below* a
#: threshold of data at 1e12, which then accepts every such point.
LARGE_RESIDUAL_RATIO = 1e12

#: Ceiling of `residual_cap`, so that squares of residuals, and sums of a
#: few of them (LMedS medians, costs), stay finite in float64. It binds only
#: beyond coordinates of ~1e141, where the ratio to the data shrinks towards
#: 1e3 at the estimators' 1e150 coordinate limit.
MAX_RESIDUAL = 1e153

_SQRT2 = np.sqrt(2.0)

# Elements per (rows, N) temporary when residuals are computed block-wise
# (256 KB of float64: the dozen temporaries of a block stay in L2 cache).
CHUNK_ELEMENTS = 1 << 15


def residual_cap(src: np.ndarray, dst: np.ndarray) -> float:
    """The finite residual of "no meaningful correspondence" for ``src``/``dst`` data.

    ``LARGE_RESIDUAL_RATIO`` times the largest finite coordinate magnitude
    of either image (``MAX_RESIDUAL`` at most), so it scales with the data
    and stays far above any threshold that means something for them. Both
    images count: the destination alone can be degenerate (e.g. all at the
    origin) while mapped sources are not.

    Parameters
    ----------
    src, dst : ndarray of shape (N, 2)

    Returns
    -------
    float
        Positive and finite.
    """
    mag = 0.0
    for a in (src, dst):
        if a.size:
            mag = max(mag, float(np.max(np.abs(a), initial=0.0, where=np.isfinite(a))))
    mag = max(mag, np.finfo(np.float64).tiny)
    return float(min(LARGE_RESIDUAL_RATIO * mag, MAX_RESIDUAL))


def split_pairs(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split ``(..., 4)`` correspondences into ``src`` and ``dst`` ``(..., 2)`` views."""
    data = np.asarray(data, dtype=np.float64)
    return data[..., 0:2], data[..., 2:4]


def as_param_batch(params: np.ndarray, n_params: int) -> tuple[np.ndarray, bool]:
    """Return ``params`` as a float64 ``(M, n_params)`` array and whether it was 1-D."""
    p = np.asarray(params, dtype=np.float64)
    single = p.ndim == 1
    p = p.reshape(1, -1) if single else p
    if p.ndim != 2 or p.shape[1] != n_params:
        raise ValueError(
            f"params must have shape ({n_params},) or (M, {n_params}), got {np.shape(params)}."
        )
    return p, single


def check_tol(value: float, name: str = "degeneracy_tol") -> float:
    """Return ``value`` as a finite float >= 0, or raise ``ValueError``."""
    v = float(value)
    if not np.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}.")
    return v


def check_weights(weights: np.ndarray | None, n: int) -> np.ndarray:
    """Return non-negative float64 weights of shape ``(n,)`` (ones when None)."""
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape[0] != n:
        raise ValueError(f"weights must have shape ({n},), got {np.shape(weights)}.")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite and non-negative.")
    return w


def hartley_normalize(
    pts: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hartley-normalize batches of 2-D points.

    Translates each point set to its (weighted) centroid and scales it so the
    mean distance from the centroid is sqrt(2). Solvers that work on the
    normalized points are invariant to the units and the origin of the
    input, which is what keeps coordinates from 1e-3 to 1e5 pixels usable.

    Parameters
    ----------
    pts : ndarray of shape (..., n, 2)
    weights : ndarray of shape (..., n), optional

    Returns
    -------
    pts_n : ndarray of shape (..., n, 2)
        Normalized points.
    T : ndarray of shape (..., 3, 3)
        Normalizing similarity, ``pts_n ~ T @ [pts, 1]``.
    ok : ndarray of shape (...), bool
        False where all points coincide (to rounding), so no scale exists.
    """
    pts = np.asarray(pts, dtype=np.float64)
    if weights is None:
        c = pts.mean(axis=-2)
        d = np.linalg.norm(pts - c[..., None, :], axis=-1).mean(axis=-1)
    else:
        w = np.asarray(weights, dtype=np.float64)
        wsum = w.sum(axis=-1)
        wsafe = np.where(wsum > 0, wsum, 1.0)
        c = np.einsum("...n,...nk->...k", w, pts) / wsafe[..., None]
        d = np.einsum("...n,...n->...", w, np.linalg.norm(pts - c[..., None, :], axis=-1))
        d = d / wsafe
    # A spread at the rounding level of the coordinates is no spread at all.
    mag = np.abs(c).max(axis=-1)
    ok = d > 1e-12 * mag + 1e-300
    s = np.where(ok, _SQRT2 / np.where(ok, d, 1.0), 1.0)
    pts_n = (pts - c[..., None, :]) * s[..., None, None]
    T = np.zeros(pts.shape[:-2] + (3, 3))
    T[..., 0, 0] = s
    T[..., 1, 1] = s
    T[..., 0, 2] = -s * c[..., 0]
    T[..., 1, 2] = -s * c[..., 1]
    T[..., 2, 2] = 1.0
    return pts_n, T, ok


def inverse_normalization(T: np.ndarray) -> np.ndarray:
    """Closed-form inverse of the similarities returned by ``hartley_normalize``."""
    s = T[..., 0, 0]
    Ti = np.zeros_like(T)
    Ti[..., 0, 0] = 1.0 / s
    Ti[..., 1, 1] = 1.0 / s
    Ti[..., 0, 2] = -T[..., 0, 2] / s
    Ti[..., 1, 2] = -T[..., 1, 2] / s
    Ti[..., 2, 2] = 1.0
    return Ti


def pair_normalizations(
    data: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Hartley normalizations of both images of ``(n, 4)`` correspondences.

    Returns ``(Ts, Td, Ts_inv, Td_inv)``, or None when either image is
    degenerate (all points identical), for the nonlinear polishes, which
    work in normalized coordinates so that nothing depends on image units.
    """
    src, dst = split_pairs(data)
    _, Ts, ok_s = hartley_normalize(src)
    _, Td, ok_d = hartley_normalize(dst)
    if not (ok_s and ok_d):
        return None
    return Ts, Td, inverse_normalization(Ts), inverse_normalization(Td)


def null_vectors(A: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Right null vectors of (batches of) linear systems, by SVD.

    ``np.linalg.svd(A, full_matrices=False)`` on a wide ``r x c`` system
    (``r < c``, e.g. the 8x9 minimal DLT) returns only ``r`` right singular
    vectors and silently drops the null vector. Zero rows are appended until
    the system is square, which keeps the thin SVD cheap for tall systems
    while always returning all ``c`` right singular vectors.

    Parameters
    ----------
    A : ndarray of shape (..., r, c)
    k : int
        Number of null vectors (right singular vectors of the smallest
        singular values) to return.

    Returns
    -------
    V : ndarray of shape (..., k, c)
        Last ``k`` right singular vectors, smallest singular value last.
    s : ndarray of shape (..., c)
        All ``c`` singular values, descending (zeros for padded rows).
    """
    r, c = A.shape[-2:]
    if r < c:
        pad = np.zeros(A.shape[:-2] + (c - r, c))
        A = np.concatenate([A, pad], axis=-2)
    _, s, vh = np.linalg.svd(A, full_matrices=False)
    return vh[..., c - k :, :], s


def triangle_areas(pts: np.ndarray, triples: np.ndarray) -> np.ndarray:
    """Signed areas of point triples (positive: counter-clockwise).

    Parameters
    ----------
    pts : ndarray of shape (..., n, 2)
    triples : int ndarray of shape (T, 3)

    Returns
    -------
    ndarray of shape (..., T)
    """
    a = pts[..., triples[:, 0], :]
    b = pts[..., triples[:, 1], :]
    c = pts[..., triples[:, 2], :]
    u = b - a
    v = c - a
    return 0.5 * (u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0])


def homography_dlt_rows(src_n: np.ndarray, dst_n: np.ndarray) -> np.ndarray:
    """DLT equations of ``dst ~ H src``: two rows per point.

    Parameters
    ----------
    src_n, dst_n : ndarray of shape (..., n, 2)
        (Normalized) coordinates.

    Returns
    -------
    ndarray of shape (..., 2n, 9)
        Rows ordered point by point (x-equation, then y-equation).
    """
    x, y = src_n[..., 0], src_n[..., 1]
    u, v = dst_n[..., 0], dst_n[..., 1]
    one = np.ones_like(x)
    zero = np.zeros_like(x)
    r1 = np.stack([-x, -y, -one, zero, zero, zero, u * x, u * y, u], axis=-1)
    r2 = np.stack([zero, zero, zero, -x, -y, -one, v * x, v * y, v], axis=-1)
    A = np.stack([r1, r2], axis=-2)  # (..., n, 2, 9)
    return A.reshape(A.shape[:-3] + (-1, 9))


def fundamental_rows(src_n: np.ndarray, dst_n: np.ndarray) -> np.ndarray:
    """Epipolar equations ``dst^T F src = 0``, one row per point (row-major F).

    Returns
    -------
    ndarray of shape (..., n, 9)
    """
    # [u P, v P, P] with P = [x, y, 1]: two products into one buffer (this
    # runs per round on the OpenCV adapter's hot path).
    A = np.empty(src_n.shape[:-1] + (9,))
    A[..., 6:8] = src_n
    A[..., 8] = 1.0
    np.multiply(A[..., 6:9], dst_n[..., 0:1], out=A[..., 0:3])
    np.multiply(A[..., 6:9], dst_n[..., 1:2], out=A[..., 3:6])
    return A


def normalize_homographies(H: np.ndarray) -> np.ndarray:
    """Scale ``(M, 3, 3)`` homographies to ``H[2, 2] = 1``.

    Where ``|H[2, 2]|`` is at rounding level relative to ``||H||`` (the
    origin is mapped to infinity), unit Frobenius norm is used instead,
    with the sign that makes the largest-magnitude entry positive.
    Non-finite input stays non-finite (callers drop those rows).
    """
    H = np.asarray(H, dtype=np.float64)
    fro = np.sqrt(np.einsum("...ij,...ij->...", H, H))
    h22 = H[..., 2, 2]
    use22 = np.abs(h22) > 1e-13 * fro
    flat = H.reshape(H.shape[:-2] + (9,))
    idx = np.argmax(np.abs(flat), axis=-1)
    big = np.take_along_axis(flat, idx[..., None], axis=-1)[..., 0]
    alt = np.where(big < 0, -fro, fro)
    denom = np.where(use22, h22, alt)
    with np.errstate(divide="ignore", invalid="ignore"):
        return H / denom[..., None, None]


def _row_sign(w: np.ndarray) -> np.ndarray:
    """Per-hypothesis orientation of a homogeneous scale ``w`` of shape (M, N).

    A homography is defined up to a sign, so "in front" cannot be read off
    the parameters alone; the side of the line at infinity holding the
    majority of the points is taken as the front (w > 0 wins ties).
    """
    pos = np.count_nonzero(w > 0, axis=1)
    return np.where(2 * pos >= w.shape[1], 1.0, -1.0)[:, None]


def apply_homographies(
    H: np.ndarray, pts: np.ndarray, return_iw: bool = False
) -> tuple[np.ndarray, ...]:
    """Map ``(N, 2)`` points through ``(M, 3, 3)`` homographies.

    One BLAS product ``(3M, 3) @ (3, N)`` instead of an ``(M, N, 3)``
    broadcast, so the only temporaries are a few ``(M, N)`` arrays.

    Returns
    -------
    x, y : ndarray of shape (M, N)
        Mapped coordinates. NaN for points mapped onto or beyond the line
        at infinity (the homogeneous scale is ~0 or has the minority sign,
        see ``_row_sign``): NaN propagates silently through the arithmetic
        of the callers, which turn it into `residual_cap` with
        ``np.fmin``. May be +-inf (overflow, warning suppressed) next to
        the line at infinity, never NaN for a valid point.
    iw : ndarray of shape (M, N)
        Only with ``return_iw``: ``1 / (h3 . [p, 1])`` for the rows of ``H``
        as given (not oriented), NaN where ``x`` and ``y`` are.
    """
    M = H.shape[0]
    N = pts.shape[0]
    ph = np.empty((3, N))
    ph[0] = pts[:, 0]
    ph[1] = pts[:, 1]
    ph[2] = 1.0
    q = (H.reshape(3 * M, 3) @ ph).reshape(M, 3, N)
    # Orient each hypothesis so that its front (majority side) has w > 0;
    # then one comparison finds the points behind or at infinity.
    neg = _row_sign(q[:, 2])[:, 0] < 0
    if neg.any():
        q[neg] *= -1.0
    w = q[:, 2]
    # "~0" relative to the size of the terms making up w: beyond this the
    # mapped point is numerically at infinity.
    wscale = (
        np.abs(H[:, 2, 0]) * np.abs(pts[:, 0]).max(initial=0.0)
        + np.abs(H[:, 2, 1]) * np.abs(pts[:, 1]).max(initial=0.0)
        + np.abs(H[:, 2, 2])
    )[:, None]
    iw = np.full_like(w, np.nan)
    np.divide(1.0, w, out=iw, where=w > 1e-12 * wscale)
    x = q[:, 0]
    y = q[:, 1]
    with np.errstate(over="ignore"):
        x *= iw
        y *= iw
    if not return_iw:
        return x, y
    if neg.any():
        iw[neg] *= -1.0  # back to the orientation of H itself
    return x, y, iw


def _squared_distance_to(x: np.ndarray, y: np.ndarray, dst: np.ndarray) -> None:
    """``x <- (x - dst_x)^2 + (y - dst_y)^2`` in place (overflow gives inf)."""
    with np.errstate(over="ignore", invalid="ignore"):
        x -= dst[:, 0]
        y -= dst[:, 1]
        x *= x
        y *= y
        x += y


def squared_transfer(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``||dst - H src||^2`` of shape (M, N); NaN for points behind, maybe inf (see above)."""
    x, y = apply_homographies(H, src)
    _squared_distance_to(x, y, dst)
    return x


def symmetric_squared_transfer(
    H: np.ndarray, Hb: np.ndarray, src: np.ndarray, dst: np.ndarray
) -> np.ndarray:
    """Squared symmetric transfer error in destination units, shape (M, N).

    ``(||dst - H src||^2 + ||J (src - H^-1 dst)||^2) / 2``, where ``J`` is
    the Jacobian of ``p -> H p`` at ``src``,
    ``J = (A - H(src) h3^T) / (h3 . [src, 1])`` with ``A = H[:2, :2]``.
    The backward error is measured in the source image and carried into
    the destination image by ``J``, so both terms are in one unit and the
    sum scales with the destination image only. Without ``J`` the backward
    term stays in source pixels: shrinking the destination by 0.03 (the
    threshold with it) leaves that term unchanged while the threshold
    shrinks, and exact inliers are lost.

    To first order ``J (src - H^-1 dst)`` equals ``-(dst - H src)``, so for
    inliers this is about the forward error; the two terms differ for
    outliers, and the backward one catches points whose destination maps
    behind the source camera.

    Parameters
    ----------
    H, Hb : ndarray of shape (M, 3, 3)
        Homographies and their inverses (up to scale, e.g. adjugates).
    src, dst : ndarray of shape (N, 2)

    Returns
    -------
    ndarray of shape (M, N)
        NaN (points behind or at infinity either way, singular ``H``) or
        inf (overflow) where the caller must cap.
    """
    x, y, iw = apply_homographies(H, src, return_iw=True)
    bx, by = apply_homographies(Hb, dst)
    # Singular H has no inverse: no backward transfer.
    singular = det3(H) == 0
    if singular.any():
        iw[singular] = np.nan
    with np.errstate(over="ignore", invalid="ignore"):
        # e_b = src - H^-1 dst, in source units (in place of bx, by).
        np.subtract(src[:, 0], bx, out=bx)
        np.subtract(src[:, 1], by, out=by)
        h = H[:, :, :, None]  # (M, 3, 3, 1): entries broadcast over points
        t = h[:, 2, 0] * bx + h[:, 2, 1] * by  # h3 . e_b
        jx = h[:, 0, 0] * bx + h[:, 0, 1] * by - x * t
        jy = h[:, 1, 0] * bx + h[:, 1, 1] * by - y * t
        jx *= iw
        jy *= iw
        jx *= jx
        jy *= jy
        jx += jy
        x -= dst[:, 0]
        y -= dst[:, 1]
        x *= x
        y *= y
        x += y
        x += jx
    x *= 0.5
    return x


def _adjugate_terms(m: Any) -> list[list[Any]]:
    """The adjugate's entries of ``m``, indexed ``m[i][j]``: floats or arrays over a batch."""
    return [
        [
            m[1][1] * m[2][2] - m[1][2] * m[2][1],
            m[0][2] * m[2][1] - m[0][1] * m[2][2],
            m[0][1] * m[1][2] - m[0][2] * m[1][1],
        ],
        [
            m[1][2] * m[2][0] - m[1][0] * m[2][2],
            m[0][0] * m[2][2] - m[0][2] * m[2][0],
            m[0][2] * m[1][0] - m[0][0] * m[1][2],
        ],
        [
            m[1][0] * m[2][1] - m[1][1] * m[2][0],
            m[0][1] * m[2][0] - m[0][0] * m[2][1],
            m[0][0] * m[1][1] - m[0][1] * m[1][0],
        ],
    ]


def _det_terms(m: Any) -> Any:
    """The determinant of ``m``, indexed ``m[i][j]``: a float or an array over a batch."""
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


def _rows_first(a: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` as a ``(3, 3, ...)`` view: ``m[i][j]`` is the batch of entries ``(i, j)``."""
    return np.moveaxis(a, (-2, -1), (0, 1))


def adjugates(H: np.ndarray) -> np.ndarray:
    """Adjugates of ``(..., 3, 3)`` matrices: ``H^-1`` up to scale, never singular-failing."""
    adj = np.empty_like(H)
    for i, row in enumerate(_adjugate_terms(_rows_first(H))):
        for j, entry in enumerate(row):
            adj[..., i, j] = entry
    return adj


def det3(a: np.ndarray) -> np.ndarray:
    """Closed-form determinants of ``(..., 3, 3)`` matrices."""
    return _det_terms(_rows_first(a))


# One 3 x 3 matrix (a camera's intrinsics, per call of an adapter): the same
# formulas on Python floats, the same values. On a (3, 3) array they are
# about 80 numpy scalar operations: K's inverse took 18 us that way, 2.6 us
# on floats (LAPACK's solve: 80-110 us when the caches were cold).
def det3_of(K: np.ndarray) -> float:
    """`det3` of one ``(3, 3)`` matrix, as a Python float."""
    return float(_det_terms(K.tolist()))


def inverse3(K: np.ndarray) -> np.ndarray:
    """``adjugates(K) * (1 / det3(K))`` of one invertible ``(3, 3)`` matrix."""
    k = K.tolist()
    s = 1.0 / _det_terms(k)
    return np.array([[x * s for x in row] for row in _adjugate_terms(k)])


def affine_residuals(A: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Forward error ``||dst - A [src; 1]||`` of ``(M, 2, 3)`` maps, shape (M, N).

    Capped at `residual_cap` of the data (also where a map's entries are
    not finite), so it is covariant with the coordinates and never inf/NaN.
    """
    M = A.shape[0]
    N = src.shape[0]
    ph = np.empty((3, N))
    ph[0] = src[:, 0]
    ph[1] = src[:, 1]
    ph[2] = 1.0
    q = (A.reshape(2 * M, 3) @ ph).reshape(M, 2, N)
    x = q[:, 0]
    y = q[:, 1]
    _squared_distance_to(x, y, dst)
    np.sqrt(x, out=x)
    # Non-finite hypotheses (failed solves the caller forgot to drop) must
    # not leak NaN into affinities; fmin also turns NaN into the cap.
    np.fmin(x, residual_cap(src, dst), out=x)
    return x
