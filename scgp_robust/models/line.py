"""Lines: in the plane as ``a x + b y + c = 0``, and in any dimension.

Both models measure orthogonal distances and fit by total least squares,
so vertical lines are as well handled as any other (unlike a regression
of y on x, cf. scikit-learn issue 22560).
"""

from __future__ import annotations

import numpy as np

from ._linalg import (
    as_param_batch,
    canonical_signs,
    coincident_samples,
    normalize_points,
    principal_axes,
)
from .base import GeometricModel
from .plane import Hyperplane

__all__ = ["Line2D", "LineND"]


class Line2D(Hyperplane):
    """Line ``a x + b y + c = 0`` in the plane, with ``a^2 + b^2 = 1``.

    Parameters are ``[a, b, c]``: ``(a, b)`` is the unit normal, with a
    canonical sign (``a > 0``, or ``b > 0`` when ``|a| <= 1e-12``), and
    ``|c|`` is the distance of the line from the origin. Residuals are
    orthogonal distances ``|a x + b y + c|``.

    A minimal sample (two points) is degenerate when the points coincide:
    their distance is at most ``COINCIDENT_RTOL`` (1e-13) times their
    largest coordinate magnitude. ``fit`` is weighted total least squares
    (weighted centroid and smallest principal axis) and returns None when
    fewer than two points have positive weight or they all coincide.

    See Also
    --------
    LineND : lines in any dimension, parametrized by point and direction.

    Examples
    --------
    >>> import numpy as np
    >>> Line2D().solve_minimal(np.array([[[1., 0.], [1., 5.]]]))  # x = 1
    array([[ 1.,  0., -1.]])
    >>> Line2D.slope_intercept(Line2D.from_slope_intercept(2.0, 1.0))
    (2.0, 1.0)
    """

    name = "line"
    min_samples = 2

    def __init__(self) -> None:
        super().__init__(n_features=2)

    @staticmethod
    def slope_intercept(params: np.ndarray) -> tuple[np.ndarray | float, np.ndarray | float]:
        """Slope and y-intercept of ``y = slope * x + intercept``.

        Parameters
        ----------
        params : ndarray of shape (3,) or (M, 3)
            ``[a, b, c]``.

        Returns
        -------
        slope, intercept : float or ndarray of shape (M,)
            ``-a / b`` and ``-c / b``. A vertical line (``b == 0``) has no
            such form: its slope is ``inf`` and its intercept ``nan`` (it
            is the line ``x = -c / a``). Nearly vertical lines give very
            large finite values.
        """
        p = np.asarray(params, dtype=np.float64)
        a, b, c = p[..., 0], p[..., 1], p[..., 2]
        vertical = b == 0
        safe_b = np.where(vertical, 1.0, b)
        slope = np.where(vertical, np.inf, -a / safe_b)
        intercept = np.where(vertical, np.nan, -c / safe_b)
        if p.ndim == 1:
            return float(slope), float(intercept)
        return slope, intercept

    @staticmethod
    def from_slope_intercept(
        slope: float | np.ndarray, intercept: float | np.ndarray
    ) -> np.ndarray:
        """Canonical ``[a, b, c]`` of the line ``y = slope * x + intercept``.

        Parameters
        ----------
        slope, intercept : float or array of shape (M,)
            Finite values.

        Returns
        -------
        ndarray of shape (3,) or (M, 3)
        """
        m = np.asarray(slope, dtype=np.float64)
        q = np.asarray(intercept, dtype=np.float64)
        m, q = np.broadcast_arrays(m, q)
        # slope * x - y + intercept = 0, scaled to a unit normal.
        params = np.stack([m, -np.ones_like(m), q], axis=-1) / np.hypot(m, 1.0)[..., None]
        params = params * canonical_signs(params[..., :2])[..., None] + 0.0
        return params


class LineND(GeometricModel):
    """Line in ``R^d`` (``d >= 2``), given by a point and a unit direction.

    Parameters are ``[p_1, ..., p_d, u_1, ..., u_d]`` (``P = 2 d``): ``p``
    is the foot of the perpendicular from the origin (so ``p . u = 0``),
    and ``u`` is a unit direction whose first component larger than 1e-12
    in magnitude is positive. The dimension is read from the data.
    Residuals are distances from the line.

    A minimal sample (two points) is degenerate when the points coincide
    (distance at most ``COINCIDENT_RTOL`` = 1e-13 times the largest
    coordinate magnitude). ``fit`` uses the weighted centroid and the
    principal axis of the weighted scatter; it returns None when fewer than
    two points have positive weight or they all coincide.

    Examples
    --------
    >>> import numpy as np
    >>> LineND().solve_minimal(np.array([[[1., 1., 0.], [1., 1., 3.]]]))
    array([[1., 1., 0., 0., 0., 1.]])
    """

    name = "line_nd"
    min_samples = 2
    max_solutions = 1

    @staticmethod
    def _foot(points: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Foot of the perpendicular from the origin to lines through ``points``."""
        along = np.einsum("md,md->m", points, directions)
        return points - along[:, None] * directions

    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag samples whose two points coincide.

        Parameters
        ----------
        samples : ndarray of shape (M, 2, d)

        Returns
        -------
        ndarray of shape (M,), bool
        """
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 3 or samples.shape[1] < 2:
            raise ValueError(f"samples must have shape (M, 2, d), got shape {samples.shape}.")
        return coincident_samples(samples)

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Lines through pairs of points.

        Parameters
        ----------
        samples : ndarray of shape (M, 2, d)

        Returns
        -------
        ndarray of shape (M, 2 d)
            Row ``i`` belongs to sample ``i``; rows of degenerate samples are NaN.
        """
        samples = np.asarray(samples, dtype=np.float64)
        degenerate = self.is_degenerate(samples)
        e = samples[:, 1] - samples[:, 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            u = e / np.linalg.norm(e, axis=1, keepdims=True)
        u = u * canonical_signs(u)[:, None] + 0.0
        # The midpoint is the best-conditioned point of the sample to project.
        p = self._foot(0.5 * (samples[:, 0] + samples[:, 1]), u)
        params = np.concatenate([p, u], axis=1)
        params[degenerate] = np.nan
        return params

    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted total-least-squares line.

        Parameters
        ----------
        data : ndarray of shape (n, d)
        weights : ndarray of shape (n,), optional
            Non-negative weights; zero-weight points are ignored.

        Returns
        -------
        ndarray of shape (2 d,) or None
            None for fewer than two positively weighted points or coincident points.
        """
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2:
            raise ValueError(f"data must be a 2-D array (n, d), got shape {data.shape}.")
        self.validate_data(data)
        norm = normalize_points(data, weights, min_points=2)
        if norm is None:
            return None
        axes, _ = principal_axes(norm.Y, norm.w)
        u = axes[:, -1]
        u = u * canonical_signs(u) + 0.0
        p = self._foot(norm.center[None, :], u[None, :])[0]
        return np.concatenate([p, u])

    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Distances of the points from each line.

        Parameters
        ----------
        params : ndarray of shape (M, 2 d) or (2 d,)
            Directions need not be unit, nor points the feet of perpendiculars.
        data : ndarray of shape (N, d)

        Returns
        -------
        ndarray of shape (M, N), or (N,) when ``params`` is 1-D

        Notes
        -----
        Each distance is ``||B (x - o) - B (q - o)||`` with ``B`` the ``d - 1``
        rows of a Householder reflector orthogonal to the direction and ``o``
        the data's mean. Every row of ``B`` costs one ``(M, d) @ (d, N)``
        product and no ``(M, N, d)`` array is formed. Unlike the expansion
        ``|x|^2 - 2 x . q + ...`` this does not cancel catastrophically, so
        points on a line get residuals at rounding level of the data's
        spread, not at the square root of it.
        """
        data = np.asarray(data, dtype=np.float64)
        d = data.shape[1]
        batch, single = as_param_batch(params, 2 * d, self.name)
        u = batch[:, d:]
        u = u / np.linalg.norm(u, axis=1, keepdims=True)
        # Householder vector sending e_0 to -+u; rows 1..d-1 of the reflector
        # form an orthonormal basis of the directions orthogonal to u.
        v = u.copy()
        v[:, 0] += np.where(u[:, 0] < 0, -1.0, 1.0)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        origin = data.mean(axis=0)
        # A column of ones folds the "- B p" term into the same matrix product.
        x1 = np.ones((data.shape[0], d + 1))
        np.subtract(data, origin, out=x1[:, :d])
        p = batch[:, :d] - origin
        out = np.zeros((batch.shape[0], data.shape[0]))
        row = np.empty((batch.shape[0], d + 1))
        for k in range(1, d):  # loop over coordinates of the complement only
            np.multiply(-2.0 * v[:, k : k + 1], v, out=row[:, :d])
            row[:, k] += 1.0
            row[:, d] = -np.einsum("md,md->m", row[:, :d], p)
            proj = row @ x1.T
            proj *= proj
            out += proj
        np.sqrt(out, out=out)
        return out[0] if single else out
