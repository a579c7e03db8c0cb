"""Rigid motion in 3D (rotation and translation) from point correspondences.

Data are correspondences ``np.hstack([src, dst])`` of shape ``(N, 6)``;
the model maps ``src`` onto ``dst``: ``dst ≈ R @ src + t``. Parameters are
``R`` row-major (9 values) followed by ``t`` (3 values).

Both the minimal solver (3 correspondences, batched) and the weighted fit
are the Kabsch / Umeyama solution without scaling: the SVD of the weighted
cross-covariance, with the sign of the smallest singular direction flipped
when needed so that ``det(R) = +1`` (never a reflection).
"""

from __future__ import annotations

import numpy as np

from ._linalg import COINCIDENT_RTOL, as_param_batch, check_weights
from .base import GeometricModel

__all__ = ["Rigid3D", "kabsch", "params_to_matrix", "matrix_to_params"]

#: A sample (or data set) is collinear when its second principal extent,
#: relative to its first, is below this. For three points this is about the
#: triangle's height over its longest side; below it the rotation about the
#: line is fixed only by noise.
COLLINEAR_RTOL = 1e-6


def params_to_matrix(params: np.ndarray) -> np.ndarray:
    """Turn rigid parameters ``[R (9, row-major), t (3)]`` into a 4×4 matrix.

    Parameters
    ----------
    params : ndarray of shape (12,)

    Returns
    -------
    ndarray of shape (4, 4)
        Homogeneous transformation ``[[R, t], [0, 0, 0, 1]]``.
    """
    params = np.asarray(params, dtype=np.float64).reshape(12)
    T = np.eye(4)
    T[:3, :3] = params[:9].reshape(3, 3)
    T[:3, 3] = params[9:]
    return T


def matrix_to_params(T: np.ndarray) -> np.ndarray:
    """Turn a 4×4 (or 3×4) rigid transformation into parameters ``[R, t]`` (12,)."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[:3, :3].ravel(), T[:3, 3]])


def kabsch(
    src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched, weighted Kabsch: the rotation and translation best mapping src onto dst.

    Minimizes ``sum_i w_i ‖R src_i + t − dst_i‖²`` over rotations ``R``
    (``det R = +1``) and translations ``t``, for every batch element.

    Parameters
    ----------
    src, dst : ndarray of shape (M, n, 3)
    weights : ndarray of shape (M, n) or (n,), optional
        Non-negative weights (each batch element needs a positive sum).

    Returns
    -------
    R : ndarray of shape (M, 3, 3)
    t : ndarray of shape (M, 3)
    spread : ndarray of shape (M, 3)
        Singular values of the centred source (its principal RMS extents,
        decreasing), for degeneracy tests.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if weights is None:
        w = np.full(src.shape[:2], 1.0 / src.shape[1])
    else:
        w = np.broadcast_to(np.asarray(weights, dtype=np.float64), src.shape[:2])
        w = w / w.sum(axis=1, keepdims=True)
    cs = np.einsum("mn,mnd->md", w, src)
    cd = np.einsum("mn,mnd->md", w, dst)
    s0 = src - cs[:, None, :]
    d0 = dst - cd[:, None, :]
    # H = sum_i w_i s_i d_iᵀ; R = V diag(1, 1, det(V Uᵀ)) Uᵀ with H = U S Vᵀ.
    H = np.einsum("mn,mni,mnj->mij", w, s0, d0)
    U, _, Vt = np.linalg.svd(H)
    det = np.linalg.det(np.einsum("mji,mkj->mik", Vt, U))
    D = np.ones((src.shape[0], 3))
    D[:, 2] = np.where(det < 0, -1.0, 1.0)
    R = np.einsum("mji,mj,mkj->mik", Vt, D, U)
    t = cd - np.einsum("mij,mj->mi", R, cs)
    spread = np.linalg.svd(s0 * np.sqrt(w)[:, :, None], compute_uv=False)
    return R, t, spread


class Rigid3D(GeometricModel):
    """Rigid motion ``dst = R src + t`` in 3D, from correspondences.

    Data: ``(N, 6)`` = ``np.hstack([src, dst])``. Parameters: ``R``
    row-major (9) then ``t`` (3). Residual: ``‖R src + t − dst‖`` in data
    units. A sample is degenerate when its source or destination points are
    coincident or collinear (the rotation about the line is then free).
    """

    name = "rigid"
    min_samples = 3
    max_solutions = 1
    paired = True

    @property
    def n_columns(self) -> int:
        """Six columns: source xyz then destination xyz."""
        return 6

    @staticmethod
    def _collinear(points: np.ndarray) -> np.ndarray:
        """Flag point sets (M, n, 3) that are coincident or collinear, scale-invariantly."""
        centred = points - points.mean(axis=1, keepdims=True)
        sv = np.linalg.svd(centred, compute_uv=False)
        magnitude = np.max(np.abs(points), axis=(1, 2), initial=0.0)
        coincident = ~(sv[:, 0] > COINCIDENT_RTOL * magnitude * np.sqrt(points.shape[1]))
        # Not written as `sv1 < tol * sv0` alone: NaN must count as degenerate.
        flat = ~(sv[:, 1] > COLLINEAR_RTOL * sv[:, 0])
        return coincident | flat

    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag samples whose source or destination points are collinear or coincident.

        Parameters
        ----------
        samples : ndarray of shape (M, m, 6)

        Returns
        -------
        ndarray of shape (M,), bool
        """
        samples = np.asarray(samples, dtype=np.float64)
        bad = ~np.all(np.isfinite(samples), axis=(1, 2))
        safe = np.where(bad[:, None, None], 0.0, samples)
        return bad | self._collinear(safe[:, :, :3]) | self._collinear(safe[:, :, 3:])

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Kabsch on each minimal sample of 3 correspondences.

        Parameters
        ----------
        samples : ndarray of shape (M, 3, 6)

        Returns
        -------
        ndarray of shape (K, 12)
            One row per non-degenerate sample.
        """
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 3 or samples.shape[2] != 6:
            raise ValueError(
                f"rigid samples must have shape (M, m, 6), got shape {samples.shape}."
            )
        samples = samples[~self.is_degenerate(samples)]
        if samples.shape[0] == 0:
            return np.empty((0, 12))
        R, t, _ = kabsch(samples[:, :, :3], samples[:, :, 3:])
        return np.concatenate([R.reshape(-1, 9), t], axis=1)

    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted Kabsch fit on ``n >= 3`` correspondences.

        Parameters
        ----------
        data : ndarray of shape (n, 6)
        weights : ndarray of shape (n,), optional
            Non-negative weights; None means equal weights.

        Returns
        -------
        ndarray of shape (12,) or None
            None when fewer than 3 correspondences have positive weight or
            when they are collinear or coincident.
        """
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2 or data.shape[1] != 6:
            raise ValueError(f"rigid data must have shape (n, 6), got shape {data.shape}.")
        w = check_weights(weights, data.shape[0])
        keep = w > 0
        if np.count_nonzero(keep) < self.min_samples:
            return None
        data = data[keep]
        w = w[keep]
        if not np.all(np.isfinite(data)):
            return None
        # Centre before the degeneracy test so that far-away data are judged by their shape.
        wn = w / w.sum()
        if self._weighted_collinear(data[:, :3], wn) or self._weighted_collinear(data[:, 3:], wn):
            return None
        R, t, _ = kabsch(data[None, :, :3], data[None, :, 3:], wn[None, :])
        return np.concatenate([R[0].ravel(), t[0]])

    @staticmethod
    def _weighted_collinear(points: np.ndarray, w: np.ndarray) -> bool:
        centre = w @ points
        centred = (points - centre) * np.sqrt(w)[:, None]
        sv = np.linalg.svd(centred, compute_uv=False)
        magnitude = float(np.max(np.abs(points)))
        if not sv[0] > COINCIDENT_RTOL * magnitude:
            return True
        return not sv[1] > COLLINEAR_RTOL * sv[0]

    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Distances ``‖R src + t − dst‖`` for every hypothesis and correspondence.

        Parameters
        ----------
        params : ndarray of shape (M, 12) or (12,)
        data : ndarray of shape (N, 6)

        Returns
        -------
        ndarray of shape (M, N), or (N,) when ``params`` is 1-D
        """
        batch, single = as_param_batch(params, 12, "rigid")
        data = np.asarray(data, dtype=np.float64)
        src = data[:, :3]
        dst = data[:, 3:]
        n = data.shape[0]
        m = batch.shape[0]
        out = np.empty((m, n))
        R = batch[:, :9].reshape(m, 3, 3)
        t = batch[:, 9:]
        # Direct differences (not the |a|² + |b|² − 2ab expansion) keep
        # residuals exact to rounding; blocks of hypotheses bound the (m, n, 3)
        # temporary to about 32 MB.
        block = max(1, (1 << 22) // max(1, 3 * n))
        for start in range(0, m, block):
            stop = min(m, start + block)
            moved = np.einsum("mij,nj->mni", R[start:stop], src)
            moved += t[start:stop, None, :]
            moved -= dst[None, :, :]
            out[start:stop] = np.sqrt(np.einsum("mni,mni->mn", moved, moved))
        return out[0] if single else out
