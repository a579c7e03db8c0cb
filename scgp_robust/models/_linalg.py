"""Small numerical helpers shared by the point-set models (line, plane, circle).

Everything here works on whole arrays: weighted centring and scaling of a
point set, principal axes with accurate spreads, canonical signs of batches
of vectors and scale-invariant coincidence tests on batches of samples.

Tolerances
----------
COINCIDENT_RTOL
    Points whose spread is at most ``COINCIDENT_RTOL`` times their largest
    coordinate magnitude are treated as one point. Below that the
    differences are a few hundred units in the last place of the
    coordinates, i.e. rounding noise, and carry no geometric information.
DEGENERACY_TOL
    Relative rank tolerance. A sample (or a data set) is flat in a
    direction when its extent in that direction, divided by its largest
    extent, is below ``DEGENERACY_TOL``. For three points this is, up to a
    factor close to one, the triangle's area over its squared longest side.
SIGN_TOL
    Components of a unit vector at most this large count as zero when the
    canonical sign is chosen (they are rounding noise of a zero component).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = [
    "COINCIDENT_RTOL",
    "DEGENERACY_TOL",
    "SIGN_TOL",
    "Normalized",
    "check_weights",
    "normalize_points",
    "principal_axes",
    "canonical_sign",
    "canonical_signs",
    "coincident_samples",
    "mixture_noise",
    "as_param_batch",
]

COINCIDENT_RTOL = 1e-13
DEGENERACY_TOL = 1e-10
SIGN_TOL = 1e-12


class Normalized(NamedTuple):
    """A point set centred on its weighted centroid and scaled to unit RMS radius.

    Attributes
    ----------
    Y : ndarray of shape (n, d)
        ``(X - center) / scale`` for the points of positive weight.
    w : ndarray of shape (n,)
        Their weights, normalised to sum to one.
    center : ndarray of shape (d,)
        Weighted centroid in the original coordinates.
    scale : float
        Weighted RMS distance from the centroid (> 0).
    """

    Y: np.ndarray
    w: np.ndarray
    center: np.ndarray
    scale: float


def check_weights(weights: np.ndarray | None, n: int) -> np.ndarray:
    """Return ``weights`` as a float64 vector of length ``n`` (ones if None).

    Raises
    ------
    ValueError
        If the weights have the wrong shape, are not finite or are negative.
    """
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"weights must have shape ({n},), got shape {w.shape}.")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite and non-negative.")
    return w


def normalize_points(
    data: np.ndarray, weights: np.ndarray | None, min_points: int
) -> Normalized | None:
    """Centre and scale the positively weighted points of ``data``.

    Working in these coordinates makes every later step independent of the
    data's position and unit, so data around 1e12 or of size 1e-12 are
    solved as accurately as data of size one.

    Parameters
    ----------
    data : ndarray of shape (n, d)
    weights : ndarray of shape (n,) or None
    min_points : int
        Fewest points of positive weight accepted.

    Returns
    -------
    Normalized or None
        None when fewer than ``min_points`` points have positive weight or
        when all of them coincide (to ``COINCIDENT_RTOL``).
    """
    data = np.asarray(data, dtype=np.float64)
    if data.ndim != 2:
        raise ValueError(f"data must be a 2-D array (n, d), got shape {data.shape}.")
    w = check_weights(weights, data.shape[0])
    keep = w > 0
    if np.count_nonzero(keep) < min_points:
        return None
    if not keep.all():
        # Zero-weight points must not even enter the coordinate magnitude.
        data = data[keep]
        w = w[keep]
    w = w / w.sum()
    center = w @ data
    centered = data - center
    scale = float(np.sqrt(w @ np.einsum("ij,ij->i", centered, centered)))
    magnitude = float(np.max(np.abs(data)))
    if not np.isfinite(scale) or scale <= COINCIDENT_RTOL * magnitude:
        return None
    return Normalized(centered / scale, w, center, scale)


def principal_axes(Y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axes of a centred, weighted point set and its RMS extent along each.

    Parameters
    ----------
    Y : ndarray of shape (n, d)
        Centred points (weighted mean zero).
    w : ndarray of shape (n,)
        Weights summing to one.

    Returns
    -------
    axes : ndarray of shape (d, d)
        Orthonormal axes as columns, by increasing extent.
    extent : ndarray of shape (d,)
        Weighted RMS coordinate along each axis.

    Notes
    -----
    The axes come from the d-by-d weighted scatter matrix (cheap for many
    points), but the extents are measured again on the projected points:
    eigenvalues of the scatter are only accurate to ``eps`` in absolute
    terms, so their square roots cannot resolve relative extents below
    about 1e-8, whereas the projections resolve them down to ``eps``.
    That is what makes the ``DEGENERACY_TOL`` rank test meaningful.
    """
    scatter = (Y * w[:, None]).T @ Y
    _, axes = np.linalg.eigh(scatter)
    Z = Y @ axes
    extent = np.sqrt(w @ (Z * Z))
    return axes, extent


def canonical_signs(vectors: np.ndarray, tol: float = SIGN_TOL) -> np.ndarray:
    """Signs that make the first clearly nonzero component of each vector positive.

    Parameters
    ----------
    vectors : ndarray of shape (..., d)
        Unit vectors (or NaN rows).
    tol : float
        Components with magnitude at most ``tol`` count as zero.

    Returns
    -------
    ndarray of shape (...,)
        +1.0 or -1.0 (+1.0 for all-zero or NaN rows).
    """
    significant = np.abs(vectors) > tol
    first = np.argmax(significant, axis=-1)
    lead = np.take_along_axis(vectors, first[..., None], axis=-1)[..., 0]
    return np.where(lead < 0, -1.0, 1.0)


def canonical_sign(vector: np.ndarray, tol: float = SIGN_TOL) -> float:
    """`canonical_signs` of one vector, as a float, without the array machinery.

    For fits called many times per call (a plane's local optimization),
    where the vectorized version's handful of numpy calls cost more than
    the fit's own product.
    """
    for x in np.asarray(vector).tolist():
        if abs(x) > tol:
            return -1.0 if x < 0 else 1.0
    return 1.0


def mixture_noise(
    r2: np.ndarray, w2: float, radial: bool, var: float, steps: int
) -> tuple[float, float] | None:
    """``(σ, inlier share)`` of residuals by EM on a Gaussian-plus-uniform mixture.

    ``r2`` are squared residuals; those within ``w2`` are modelled as
    inliers with Gaussian errors (their squared 2-D norms exponential when
    ``radial``, their 1-D distances half-normal otherwise) and outliers
    spread uniformly (in the squared norm for 2-D residuals, in the
    distance for 1-D ones), as MLESAC models them. ``var`` starts the
    variance; at most ``steps`` EM steps, until it moves by less than 1e-6
    of itself. None with fewer than 8 residuals in the window.
    """
    s = r2[r2 <= w2]
    if s.shape[0] < 8:
        return None
    p_out = 1.0 / w2 if radial else 1.0 / math.sqrt(w2)
    share = 0.5
    for _ in range(steps):
        if radial:
            p_in = np.exp(s * (-0.5 / var)) * (0.5 / var)
        else:
            p_in = np.exp(s * (-0.5 / var)) * math.sqrt(2.0 / (math.pi * var))
        w = share * p_in
        w /= w + (1.0 - share) * p_out
        total = float(w.sum())
        if not total > 0:
            return None
        new = float(w @ s) / total * (0.5 if radial else 1.0)
        share = min(max(total / s.shape[0], 1e-3), 1.0 - 1e-3)
        done = abs(new - var) <= 1e-6 * var
        var = max(new, 1e-300)
        if done:
            break
    return math.sqrt(var), share


def mixture_loglik(
    r2: np.ndarray, w2: float, radial: bool, var: float, steps: int
) -> float | None:
    """Log-likelihood of every residual under the mixture `mixture_noise` fits (MLESAC's score).

    The residuals beyond ``w2`` count as outliers of the same uniform
    density as those within it. None when `mixture_noise` gives no fit or
    ``w2`` is not positive.
    """
    if not w2 > 0:
        return None
    fit = mixture_noise(r2, w2, radial, var, steps)
    if fit is None:
        return None
    sigma, share = fit
    var = sigma * sigma
    p_out = 1.0 / w2 if radial else 1.0 / math.sqrt(w2)
    s = r2[r2 <= w2]
    c = 0.5 / var if radial else math.sqrt(2.0 / (math.pi * var))
    p = np.exp(s * (-0.5 / var)) * (share * c)
    p += (1.0 - share) * p_out
    beyond = r2.shape[0] - s.shape[0]
    return float(np.log(p).sum()) + beyond * math.log((1.0 - share) * p_out)


def coincident_samples(samples: np.ndarray) -> np.ndarray:
    """Flag samples whose points all coincide (scale-invariant).

    Parameters
    ----------
    samples : ndarray of shape (M, m, d)

    Returns
    -------
    ndarray of shape (M,), bool
        True when the largest distance from the first point is at most
        ``COINCIDENT_RTOL`` times the largest coordinate magnitude.
    """
    diffs = samples[:, 1:, :] - samples[:, :1, :]
    spread = np.sqrt(np.max(np.einsum("mid,mid->mi", diffs, diffs), axis=1, initial=0.0))
    magnitude = np.max(np.abs(samples), axis=(1, 2), initial=0.0)
    return ~(spread > COINCIDENT_RTOL * magnitude)


def as_param_batch(params: np.ndarray, n_params: int, name: str) -> tuple[np.ndarray, bool]:
    """Return ``params`` as an ``(M, n_params)`` array and whether it was 1-D."""
    params = np.asarray(params, dtype=np.float64)
    single = params.ndim == 1
    batch = params[None, :] if single else params
    if batch.ndim != 2 or batch.shape[1] != n_params:
        raise ValueError(
            f"{name} parameters must have shape ({n_params},) or (M, {n_params}), "
            f"got shape {params.shape}."
        )
    return batch, single
