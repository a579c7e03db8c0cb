"""Hyperplanes in any dimension, and planes in 3-D.

A hyperplane in ``R^d`` is stored as ``[n_1, ..., n_d, offset]`` with a
unit normal ``n``: the points ``x`` with ``n . x + offset = 0``. For
``d = 3`` this is the ``[a, b, c, d]`` plane model returned by Open3D's
``PointCloud.segment_plane``. The sign is canonical: the first component
of ``n`` whose magnitude exceeds ``SIGN_TOL`` (1e-12) is positive, so the
same plane always gets the same parameters.
"""

from __future__ import annotations

import numpy as np

from .._validation import check_int
from ._linalg import (
    DEGENERACY_TOL,
    as_param_batch,
    canonical_signs,
    coincident_samples,
    normalize_points,
    principal_axes,
)
from .base import GeometricModel

__all__ = ["Hyperplane", "Plane3D"]


class Hyperplane(GeometricModel):
    """Hyperplane ``n . x + offset = 0`` in ``R^d`` with a unit normal.

    Parameters
    ----------
    n_features : int, optional
        Dimension ``d >= 2`` of the data. It fixes ``min_samples = d`` and
        the expected number of data columns. When None (the registry
        default), the dimension is read from the data given to each method,
        but ``min_samples`` is undefined; the estimator layer constructs
        ``Hyperplane(n_features=X.shape[1])`` before drawing samples.

    Attributes
    ----------
    name : str
        ``"hyperplane"``.
    min_samples : int
        ``n_features``: d points in general position span a hyperplane.

    Notes
    -----
    Parameters are ``[n_1, ..., n_d, offset]``, ``P = d + 1``, with
    ``||n|| = 1`` and the first component of ``n`` larger than 1e-12 in
    magnitude positive. Residuals are orthogonal distances
    ``|n . x + offset|``.

    A minimal sample is degenerate when its points coincide or do not span
    ``d - 1`` dimensions: the ``(d-1)``-th singular value of the centred
    sample is at most ``DEGENERACY_TOL`` (1e-10) times the first. For
    ``d = 3`` the test is the triangle's ``|e1 x e2|`` over its squared
    longest side, i.e. twice its area relative to the squared longest side
    (below 1e-10: collinear). Both are scale and rotation invariant.

    Examples
    --------
    >>> import numpy as np
    >>> model = Hyperplane(n_features=3)
    >>> pts = np.array([[0., 0., 1.], [1., 0., 1.], [0., 1., 1.]])
    >>> model.solve_minimal(pts[None])
    array([[ 0.,  0.,  1., -1.]])
    """

    name = "hyperplane"
    max_solutions = 1

    def __init__(self, n_features: int | None = None) -> None:
        self.n_features = (
            None if n_features is None else check_int(n_features, "n_features", minimum=2)
        )

    @property
    def min_samples(self) -> int:  # type: ignore[override]
        """Minimal sample size, equal to ``n_features``."""
        if self.n_features is None:
            raise ValueError(
                "Hyperplane() has no fixed dimension, so its minimal sample size is "
                "unknown; construct it as Hyperplane(n_features=d) for d-dimensional data."
            )
        return self.n_features

    @property
    def n_columns(self) -> int | None:
        """Expected number of data columns (``n_features``; None: any >= 2)."""
        return self.n_features

    def __repr__(self) -> str:
        if type(self) is Hyperplane:
            return f"Hyperplane(n_features={self.n_features!r})"
        return f"{type(self).__name__}()"

    # -- helpers -----------------------------------------------------------

    def _check_dim(self, d: int, what: str) -> None:
        if d < 2 or (self.n_features is not None and d != self.n_features):
            expected = self.n_features if self.n_features is not None else ">= 2"
            raise ValueError(
                f"{self.name} model expects {what} with {expected} coordinates, got {d}."
            )

    def _sample_normals(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit normals of a batch of samples and their degeneracy flags."""
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 3:
            raise ValueError(
                f"samples must have shape (M, m, d), got shape {samples.shape}."
            )
        M, m, d = samples.shape
        self._check_dim(d, "samples")
        if m < d:
            raise ValueError(f"a hyperplane in {d}-D needs samples of {d} points, got {m}.")
        degenerate = coincident_samples(samples)
        with np.errstate(invalid="ignore", divide="ignore"):
            if m == 2:  # d == 2: the normal is the edge turned by 90 degrees
                e = samples[:, 1] - samples[:, 0]
                normals = np.stack([-e[:, 1], e[:, 0]], axis=1)
                normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            elif m == 3 and d == 3:  # closed form: cross product of two edges
                e1 = samples[:, 1] - samples[:, 0]
                e2 = samples[:, 2] - samples[:, 0]
                normals = np.cross(e1, e2)
                length = np.linalg.norm(normals, axis=1)
                e3 = e2 - e1
                longest_sq = np.max(
                    np.stack([(e1 * e1).sum(1), (e2 * e2).sum(1), (e3 * e3).sum(1)]), axis=0
                )
                degenerate |= ~(length > DEGENERACY_TOL * longest_sq)
                normals /= length[:, None]
            else:  # general d (or more than d points): batched SVD of the centred sample
                centered = samples - samples.mean(axis=1, keepdims=True)
                _, s, vh = np.linalg.svd(centered, full_matrices=True)
                normals = vh[:, -1, :]
                degenerate |= ~(s[:, d - 2] > DEGENERACY_TOL * s[:, 0])
        return normals, degenerate

    @staticmethod
    def _canonical(normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        signs = canonical_signs(normals)
        # "+ 0.0" turns negative zeros into zeros so printed parameters stay tidy.
        return np.concatenate([normals, offsets[:, None]], axis=1) * signs[:, None] + 0.0

    # -- GeometricModel ------------------------------------------------------

    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag samples whose points coincide or are not in general position.

        Parameters
        ----------
        samples : ndarray of shape (M, m, d)
            ``m >= d`` points per sample.

        Returns
        -------
        ndarray of shape (M,), bool
        """
        return self._sample_normals(samples)[1]

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Hyperplanes through a batch of minimal samples.

        Parameters
        ----------
        samples : ndarray of shape (M, d, d)
            ``d`` points per sample (more are accepted and fitted by total
            least squares).

        Returns
        -------
        ndarray of shape (M, d + 1)
            Row ``i`` belongs to sample ``i``; rows of degenerate samples are NaN.
        """
        samples = np.asarray(samples, dtype=np.float64)
        normals, degenerate = self._sample_normals(samples)
        # The centroid of the sample gives a better-conditioned offset than any one point.
        offsets = -np.einsum("md,md->m", normals, samples.mean(axis=1))
        params = self._canonical(normals, offsets)
        params[degenerate] = np.nan
        return params

    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted total-least-squares hyperplane.

        The normal is the axis of least weighted spread about the weighted
        centroid, computed in centred and scaled coordinates.

        Parameters
        ----------
        data : ndarray of shape (n, d)
        weights : ndarray of shape (n,), optional
            Non-negative weights; zero-weight points are ignored.

        Returns
        -------
        ndarray of shape (d + 1,) or None
            None when fewer than ``d`` points have positive weight, when they
            all coincide, or when they do not span ``d - 1`` dimensions (the
            second-smallest principal extent is at most ``DEGENERACY_TOL``
            times the largest), e.g. collinear points for a plane.
        """
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2:
            raise ValueError(f"data must be a 2-D array (n, d), got shape {data.shape}.")
        d = data.shape[1]
        self._check_dim(d, "data")
        norm = normalize_points(data, weights, min_points=d)
        if norm is None:
            return None
        axes, extent = principal_axes(norm.Y, norm.w)
        if d >= 3 and not extent[1] > DEGENERACY_TOL * extent[-1]:
            return None
        normal = axes[:, 0]
        offset = -float(normal @ norm.center)
        return self._canonical(normal[None, :], np.array([offset]))[0]

    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Orthogonal distances of the points from each hyperplane.

        Parameters
        ----------
        params : ndarray of shape (M, d + 1) or (d + 1,)
            Normals need not be unit: distances are divided by their norm.
        data : ndarray of shape (N, d)

        Returns
        -------
        ndarray of shape (M, N), or (N,) when ``params`` is 1-D
        """
        data = np.asarray(data, dtype=np.float64)
        d = data.shape[1]
        batch, single = as_param_batch(params, d + 1, self.name)
        normals = batch[:, :d]
        out = normals @ data.T
        out += batch[:, d:]
        np.abs(out, out=out)
        norms = np.sqrt(np.einsum("md,md->m", normals, normals))
        out /= norms[:, None]
        return out[0] if single else out


class Plane3D(Hyperplane):
    """Plane ``a x + b y + c z + d = 0`` in 3-D with a unit normal.

    The parameters ``[a, b, c, d]`` follow Open3D's ``segment_plane``
    ``plane_model``; ``(a, b, c)`` has unit norm and its first component
    larger than 1e-12 in magnitude is positive.

    Minimal samples are three points; the normal is the cross product of
    two edges. A sample is degenerate when twice its triangle's area over
    its squared longest side is below ``DEGENERACY_TOL`` (1e-10): collinear
    or coincident points. ``fit`` is weighted total least squares and
    returns None for collinear or coincident data.

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[0., 0., 2.], [1., 0., 2.], [0., 1., 2.], [1., 1., 2.]])
    >>> Plane3D().fit(pts)
    array([ 0.,  0.,  1., -2.])
    """

    name = "plane"
    min_samples = 3

    def __init__(self) -> None:
        super().__init__(n_features=3)
