"""Shared helpers of the 2-D correspondence models (homography, affine, fundamental).

Everything here is batched: a leading ``(M, ...)`` axis runs over
hypotheses or samples, and nothing loops over points or samples in Python.

The helpers cover Hartley normalization, batched null vectors of DLT
systems, scale-invariant triangle areas for degeneracy tests, and the
point-transfer arithmetic shared by the residual functions (which must stay
finite: a point mapped to infinity gets ``LARGE_RESIDUAL``, never inf/NaN).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "LARGE_RESIDUAL",
    "split_pairs",
    "as_param_batch",
    "check_weights",
    "check_tol",
    "hartley_normalize",
    "inverse_normalization",
    "null_vectors",
    "triangle_areas",
    "homography_dlt_rows",
    "fundamental_rows",
    "apply_homographies",
    "affine_residuals",
    "normalize_homographies",
    "squared_transfer",
    "adjugates",
    "det3",
    "CHUNK_ELEMENTS",
]

# A residual standing for "no meaningful correspondence" (point mapped to or
# beyond the line at infinity). Finite so that kernels, sorts and means never
# meet inf or NaN; its square (1e24) still fits in float32.
LARGE_RESIDUAL = 1e12

_SQRT2 = np.sqrt(2.0)

# Elements per (rows, N) temporary when residuals are computed block-wise
# (256 KB of float64: the dozen temporaries of a block stay in L2 cache).
CHUNK_ELEMENTS = 1 << 15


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
    x, y = src_n[..., 0], src_n[..., 1]
    u, v = dst_n[..., 0], dst_n[..., 1]
    return np.stack([u * x, u * y, u, v * x, v * y, v, x, y, np.ones_like(x)], axis=-1)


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


def apply_homographies(H: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map ``(N, 2)`` points through ``(M, 3, 3)`` homographies.

    One BLAS product ``(3M, 3) @ (3, N)`` instead of an ``(M, N, 3)``
    broadcast, so the only temporaries are a few ``(M, N)`` arrays.

    Returns
    -------
    x, y : ndarray of shape (M, N)
        Mapped coordinates. NaN for points mapped onto or beyond the line
        at infinity (the homogeneous scale is ~0 or has the minority sign,
        see ``_row_sign``): NaN propagates silently through the arithmetic
        of the callers, which turn it into ``LARGE_RESIDUAL`` with
        ``np.fmin``. May be +-inf (overflow, warning suppressed) next to
        the line at infinity, never NaN for a valid point.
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
    return x, y


def squared_transfer(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``||dst - H src||^2`` of shape (M, N); NaN for points behind, maybe inf (see above)."""
    x, y = apply_homographies(H, src)
    with np.errstate(over="ignore", invalid="ignore"):
        x -= dst[:, 0]
        y -= dst[:, 1]
        x *= x
        y *= y
        x += y
    return x


def adjugates(H: np.ndarray) -> np.ndarray:
    """Adjugates of ``(..., 3, 3)`` matrices: ``H^-1`` up to scale, never singular-failing."""
    a = H
    adj = np.empty_like(a)
    adj[..., 0, 0] = a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1]
    adj[..., 0, 1] = a[..., 0, 2] * a[..., 2, 1] - a[..., 0, 1] * a[..., 2, 2]
    adj[..., 0, 2] = a[..., 0, 1] * a[..., 1, 2] - a[..., 0, 2] * a[..., 1, 1]
    adj[..., 1, 0] = a[..., 1, 2] * a[..., 2, 0] - a[..., 1, 0] * a[..., 2, 2]
    adj[..., 1, 1] = a[..., 0, 0] * a[..., 2, 2] - a[..., 0, 2] * a[..., 2, 0]
    adj[..., 1, 2] = a[..., 0, 2] * a[..., 1, 0] - a[..., 0, 0] * a[..., 1, 2]
    adj[..., 2, 0] = a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]
    adj[..., 2, 1] = a[..., 0, 1] * a[..., 2, 0] - a[..., 0, 0] * a[..., 2, 1]
    adj[..., 2, 2] = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    return adj


def det3(a: np.ndarray) -> np.ndarray:
    """Closed-form determinants of ``(..., 3, 3)`` matrices."""
    return (
        a[..., 0, 0] * (a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1])
        - a[..., 0, 1] * (a[..., 1, 0] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 0])
        + a[..., 0, 2] * (a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0])
    )


def affine_residuals(A: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Forward error ``||dst - A [src; 1]||`` of ``(M, 2, 3)`` maps, shape (M, N)."""
    M = A.shape[0]
    N = src.shape[0]
    ph = np.empty((3, N))
    ph[0] = src[:, 0]
    ph[1] = src[:, 1]
    ph[2] = 1.0
    q = (A.reshape(2 * M, 3) @ ph).reshape(M, 2, N)
    x = q[:, 0]
    y = q[:, 1]
    x -= dst[:, 0]
    y -= dst[:, 1]
    x *= x
    y *= y
    x += y
    np.sqrt(x, out=x)
    # Non-finite hypotheses (failed solves the caller forgot to drop) must
    # not leak NaN into affinities.
    np.nan_to_num(x, copy=False, nan=LARGE_RESIDUAL, posinf=LARGE_RESIDUAL)
    np.minimum(x, LARGE_RESIDUAL, out=x)
    return x
