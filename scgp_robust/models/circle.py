"""Circles in the plane, ``[cx, cy, r]``."""

from __future__ import annotations

import numpy as np

from ._linalg import (
    DEGENERACY_TOL,
    as_param_batch,
    coincident_samples,
    normalize_points,
    principal_axes,
)
from .base import GeometricModel

__all__ = ["Circle2D"]

# Gauss-Newton polish: a handful of steps suffices from the Taubin estimate,
# which is already within the noise level of the geometric optimum.
_GN_MAX_ITER = 20
_GN_STEP_TOL = 1e-14
# Stop once a step lowers the cost by a relative amount this small: further
# steps move the parameters far below the noise level.
_GN_COST_RTOL = 1e-12


def _taubin(Y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted Taubin fit of centred, scaled points; returns ``[cx, cy, r]``.

    Chernov's formulation: the algebraic circle solves a cubic in the
    generalized eigenvalue, found by Newton's method from zero.
    """
    x, y = Y[:, 0], Y[:, 1]
    z = x * x + y * y
    mxx, myy, mxy = w @ (x * x), w @ (y * y), w @ (x * y)
    mxz, myz, mzz = w @ (x * z), w @ (y * z), w @ (z * z)
    mz = mxx + myy
    cov_xy = mxx * myy - mxy * mxy
    var_z = mzz - mz * mz
    a3 = 4.0 * mz
    a2 = -3.0 * mz * mz - mzz
    a1 = var_z * mz + 4.0 * cov_xy * mz - mxz * mxz - myz * myz
    a0 = mxz * (mxz * myy - myz * mxy) + myz * (myz * mxx - mxz * mxy) - var_z * cov_xy
    eta, poly = 0.0, a0
    for _ in range(100):  # Newton on a scalar cubic: converges in a few steps
        slope = a1 + eta * (2.0 * a2 + 3.0 * a3 * eta)
        new = eta - poly / slope
        if new == eta or not np.isfinite(new):
            break
        new_poly = a0 + new * (a1 + new * (a2 + new * a3))
        if abs(new_poly) >= abs(poly):
            break
        eta, poly = new, new_poly
    det = eta * eta - eta * mz + cov_xy
    cx = (mxz * (myy - eta) - myz * mxy) / det / 2.0
    cy = (myz * (mxx - eta) - mxz * mxy) / det / 2.0
    return np.array([cx, cy, np.sqrt(cx * cx + cy * cy + mz)])


def _geometric_polish(params: np.ndarray, Y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted Gauss-Newton on the geometric residuals ``|Y - c| - r``.

    Steps that do not lower the cost are rejected, so the result is never
    worse than the start.
    """
    def cost_and_parts(p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        diff = Y - p[:2]
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        res = dist - p[2]
        return float(w @ (res * res)), diff, dist, res

    cost, diff, dist, res = cost_and_parts(params)
    for _ in range(_GN_MAX_ITER):
        if cost == 0.0:
            break
        safe = np.where(dist > 0, dist, 1.0)
        J = np.empty((Y.shape[0], 3))
        J[:, :2] = -diff / safe[:, None]
        J[dist == 0, :2] = 0.0
        J[:, 2] = -1.0
        # 3x3 normal equations: the coordinates are normalized, so they are
        # well conditioned, and they cost one pass over the points.
        Jw = J * w[:, None]
        try:
            step = np.linalg.solve(Jw.T @ J, -(Jw.T @ res))
        except np.linalg.LinAlgError:
            break
        trial = params + step
        new = cost_and_parts(trial)
        if not np.isfinite(new[0]) or new[0] > cost:
            break
        params = trial
        gain = cost - new[0]
        cost, diff, dist, res = new
        if (
            np.linalg.norm(step) <= _GN_STEP_TOL * (1.0 + abs(params[2]))
            or gain <= _GN_COST_RTOL * cost
        ):
            break
    params[2] = abs(params[2])
    return params


class Circle2D(GeometricModel):
    """Circle in the plane with centre ``(cx, cy)`` and radius ``r >= 0``.

    Parameters are ``[cx, cy, r]``; residuals are ``| ||x - c|| - r |``.

    Minimal samples are three points, solved by the closed-form
    circumcircle. A sample is degenerate when two of its points coincide
    or all three are collinear: twice the triangle's area over its squared
    longest side is at most ``DEGENERACY_TOL`` (1e-10), a scale-invariant
    test. ``fit`` is the weighted Taubin algebraic fit, polished by
    weighted Gauss-Newton steps on the geometric residuals; it is exact on
    noise-free data and returns None when fewer than three points have
    positive weight or they are coincident or collinear (least principal
    extent at most 1e-10 times the largest).

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[[1., 0.], [0., 1.], [-1., 0.]]])
    >>> Circle2D().solve_minimal(pts)
    array([[0., 0., 1.]])
    """

    name = "circle"
    min_samples = 3
    max_solutions = 1

    @property
    def n_columns(self) -> int | None:
        """Circles take 2-D points."""
        return 2

    def _circumcircles(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 3 or samples.shape[1:] != (3, 2):
            raise ValueError(f"samples must have shape (M, 3, 2), got shape {samples.shape}.")
        p0 = samples[:, 0]
        # Working relative to p0 keeps the products of the size of the triangle.
        b = samples[:, 1] - p0
        c = samples[:, 2] - p0
        bb = (b * b).sum(1)
        cc = (c * c).sum(1)
        e = c - b
        longest_sq = np.maximum(np.maximum(bb, cc), (e * e).sum(1))
        cross = b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]
        degenerate = coincident_samples(samples) | ~(np.abs(cross) > DEGENERACY_TOL * longest_sq)
        with np.errstate(invalid="ignore", divide="ignore"):
            den = 2.0 * cross
            ux = (c[:, 1] * bb - b[:, 1] * cc) / den
            uy = (b[:, 0] * cc - c[:, 0] * bb) / den
        params = np.stack([p0[:, 0] + ux, p0[:, 1] + uy, np.hypot(ux, uy)], axis=1)
        return params, degenerate

    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag samples with coincident or collinear points.

        Parameters
        ----------
        samples : ndarray of shape (M, 3, 2)

        Returns
        -------
        ndarray of shape (M,), bool
        """
        return self._circumcircles(samples)[1]

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Circumcircles of a batch of point triples.

        Parameters
        ----------
        samples : ndarray of shape (M, 3, 2)

        Returns
        -------
        ndarray of shape (M, 3)
            Row ``i`` belongs to sample ``i``; rows of degenerate samples are NaN.
        """
        params, degenerate = self._circumcircles(samples)
        params[degenerate] = np.nan
        return params

    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted circle fit (Taubin, then geometric Gauss-Newton).

        Parameters
        ----------
        data : ndarray of shape (n, 2)
        weights : ndarray of shape (n,), optional
            Non-negative weights; zero-weight points are ignored.

        Returns
        -------
        ndarray of shape (3,) or None
            None for fewer than three positively weighted points, or for
            coincident or collinear points.
        """
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2:
            raise ValueError(f"data must be a 2-D array (n, 2), got shape {data.shape}.")
        self.validate_data(data)
        norm = normalize_points(data, weights, min_points=3)
        if norm is None:
            return None
        _, extent = principal_axes(norm.Y, norm.w)
        if not extent[0] > DEGENERACY_TOL * extent[1]:
            return None
        start = _taubin(norm.Y, norm.w)
        if not np.all(np.isfinite(start)):
            return None
        p = _geometric_polish(start, norm.Y, norm.w)
        return np.array([*(norm.center + norm.scale * p[:2]), norm.scale * p[2]])

    def refine(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Geometric least-squares polish (Gauss-Newton) on the inliers.

        Parameters
        ----------
        params : ndarray of shape (3,)
        data : ndarray of shape (n, 2)

        Returns
        -------
        ndarray of shape (3,)
            The polished circle, or ``params`` when the data are degenerate.
        """
        data = np.asarray(data, dtype=np.float64)
        norm = normalize_points(data, None, min_points=3)
        params = np.asarray(params, dtype=np.float64)
        if norm is None or not np.all(np.isfinite(params)):
            return params
        start = np.array([*(params[:2] - norm.center) / norm.scale, abs(params[2]) / norm.scale])
        p = _geometric_polish(start, norm.Y, norm.w)
        return np.array([*(norm.center + norm.scale * p[:2]), norm.scale * p[2]])

    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Distances of the points from each circle.

        Parameters
        ----------
        params : ndarray of shape (M, 3) or (3,)
        data : ndarray of shape (N, 2)

        Returns
        -------
        ndarray of shape (M, N), or (N,) when ``params`` is 1-D
        """
        data = np.asarray(data, dtype=np.float64)
        batch, single = as_param_batch(params, 3, self.name)
        # Two (M, N) work arrays, no (M, N, 2) temporary.
        dx = np.subtract.outer(batch[:, 0], data[:, 0])
        dy = np.subtract.outer(batch[:, 1], data[:, 1])
        np.multiply(dx, dx, out=dx)
        np.multiply(dy, dy, out=dy)
        dx += dy
        np.sqrt(dx, out=dx)
        dx -= np.abs(batch[:, 2:3])
        np.abs(dx, out=dx)
        return dx[0] if single else dx
