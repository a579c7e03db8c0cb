"""3-D affine maps and translations between point sets, for the engine's correspondence loop.

Data are correspondences ``[src | dst]`` of shape ``(N, 6)``; the affine
model maps ``dst ≈ A src + b``, parameters ``[A | b]`` row-major (12
values, the ``3 x 4`` matrix of ``cv2.estimateAffine3D``); the translation
model maps ``dst ≈ src + b`` (3 values, ``cv2.estimateTranslation3D``).
Residuals are squared 3-D distances in destination units.

* minimal solvers batched over samples: 4 points (one batched ``4 x 4``
  solve; samples whose source tetrahedron is flat are skipped) and 1 point;
* (weighted) least squares: centred normal equations / the weighted mean;
* a working frame of their own (each cloud centred, scaled to unit RMS
  spread; one common scale for the translation, which is not covariant
  with two) and the map back;
* `umeyama`: the similarity of cv2's ``estimateAffine3D(src, dst,
  force_rotation)`` overload (no outliers, closed form).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import numpy as np

from ._kernels2d import _F32, _LeanModel, _two_stage_prefilter, _unit_alg_scale, _weighted_affine

__all__ = ["AFFINE_3D", "TRANSLATION_3D", "Points3D", "umeyama"]

# A 4-point sample is degenerate when 6 |volume| of its source tetrahedron
# is below this times its mean squared spread to the power 3/2 (unit free).
_FLAT_TOL = 1e-3


class Points3D:
    """Working-frame 3-D correspondences ``[src | dst]`` ``(N, 6)`` and their float32 rows.

    ``cols`` is the transpose (one gather gives a batch of samples);
    ``sh32`` the homogeneous source ``(4, N)`` and ``d32`` the destination
    ``(3, N)`` in float32.
    """

    __slots__ = ("data", "n", "cols", "sh32", "d32")

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self.n = n = data.shape[0]
        self.cols = np.ascontiguousarray(data.T)
        sh = np.ones((4, n), dtype=_F32)
        sh[0:3] = self.cols[0:3]
        self.sh32 = sh
        self.d32 = self.cols[3:6].astype(_F32)


# ------------------------------------------------------------------- affine
def _affine_minimal(c: np.ndarray) -> np.ndarray:
    """Affine maps ``(K, 12)`` of 4-point samples ``c`` (``(6, M, 4)``), non-flat sources only."""
    src = np.moveaxis(c[0:3], 0, -1)  # (M, 4, 3)
    dst = np.moveaxis(c[3:6], 0, -1)
    d = src - src.mean(axis=1, keepdims=True)
    spread = np.einsum("mpi,mpi->m", d, d) * 0.25
    vol6 = np.abs(np.linalg.det(d[:, 1:] - d[:, :1]))
    keep = (vol6 >= _FLAT_TOL * spread**1.5) & (spread > 0)
    if not keep.any():
        return np.empty((0, 12))
    X = np.ones((int(keep.sum()), 4, 4))
    X[:, :, 0:3] = src[keep]
    try:
        At = np.linalg.solve(X, dst[keep])  # (K, 4, 3): dst = X @ At
    except np.linalg.LinAlgError:
        return np.empty((0, 12))
    A = np.swapaxes(At, 1, 2).reshape(-1, 12)
    return A[np.isfinite(A).all(axis=1)]


def _affine_score_sq(A: np.ndarray, pts: Points3D) -> np.ndarray:
    """Squared 3-D errors ``(K, S)`` of affine maps, float32."""
    K = A.shape[0]
    q = (A.astype(_F32).reshape(3 * K, 4) @ pts.sh32).reshape(K, 3, pts.n)
    q -= pts.d32
    return np.einsum("kan,kan->kn", q, q)


def _affine_sq(a: np.ndarray, pts: Points3D) -> np.ndarray:
    """Squared 3-D errors ``(N,)`` of one affine map, float64."""
    e = a.reshape(3, 4)[:, 0:3] @ pts.cols[0:3]
    e += a.reshape(3, 4)[:, 3:4]
    e -= pts.cols[3:6]
    e *= e
    return e.sum(axis=0)


def _affine_fit(pts: Points3D, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
    """(Weighted) least-squares affine map (centred normal equations); None if flat."""
    sel = pts.data[mask]
    if sel.shape[0] < 4:
        return None
    return _weighted_affine(sel[:, 0:3], sel[:, 3:6], w)


def _frame(common: bool) -> Any:
    """Working frame: each cloud centred and scaled to unit RMS spread (``common``: one scale)."""

    def frame(data: np.ndarray, sums: np.ndarray, threshold: float) -> Any:
        n = data.shape[0]
        c = sums * (1.0 / n)
        data -= c
        sq = np.einsum("ij,ij->j", data, data)
        ra = math.sqrt(float(sq[0:3].sum()) / n)
        rb = math.sqrt(float(sq[3:6].sum()) / n)
        if common:
            ra = rb = max(ra, rb)
        if not (ra > 0 and rb > 0):
            return None
        data[:, 0:3] *= 1.0 / ra
        data[:, 3:6] *= 1.0 / rb
        return (c[0:3], ra, c[3:6], rb), threshold / rb

    return frame


def _affine_to_world(a: np.ndarray, frame: tuple[Any, ...]) -> np.ndarray | None:
    """Working-frame ``[A | b]`` to the caller's: ``dst = rb (A (src - ca) / ra + b) + cb``."""
    ca, ra, cb, rb = frame
    A = a.reshape(3, 4)
    L = A[:, 0:3] * (rb / ra)
    out = np.empty((3, 4))
    out[:, 0:3] = L
    out[:, 3] = rb * A[:, 3] + cb - L @ ca
    return out if np.all(np.isfinite(out)) else None


# -------------------------------------------------------------- translation
def _translation_minimal(c: np.ndarray) -> np.ndarray:
    """Translations ``(M, 3)`` of 1-point samples ``c`` (``(6, M, 1)``)."""
    return (c[3:6, :, 0] - c[0:3, :, 0]).T.copy()


def _translation_score_sq(T: np.ndarray, pts: Points3D) -> np.ndarray:
    """Squared 3-D errors ``(K, S)`` of translations, float32."""
    diff = pts.d32 - pts.sh32[0:3]  # (3, S)
    q = diff[None] - T.astype(_F32)[:, :, None]
    return np.einsum("kan,kan->kn", q, q)


def _translation_sq(t: np.ndarray, pts: Points3D) -> np.ndarray:
    e = pts.cols[3:6] - pts.cols[0:3]
    e -= t[:, None]
    e *= e
    return e.sum(axis=0)


def _translation_fit(
    pts: Points3D, mask: np.ndarray, w: np.ndarray | None = None
) -> np.ndarray | None:
    sel = pts.data[mask]
    if sel.shape[0] < 1:
        return None
    diff = sel[:, 3:6] - sel[:, 0:3]
    return diff.mean(axis=0) if w is None else (w / w.sum()) @ diff


def _translation_to_world(t: np.ndarray, frame: tuple[Any, ...]) -> np.ndarray | None:
    """``dst - cb = r (src - ca) / r + r t`` with one scale ``r``: ``b = r t + cb - ca``."""
    ca, _, cb, rb = frame
    out = rb * t + cb - ca
    return out if np.all(np.isfinite(out)) else None


def _prefilter_3d(
    score_sq: Any,
    H: np.ndarray,
    pts: Points3D,
    t2: float,
    rng: np.random.Generator,
    first: bool,
) -> np.ndarray:
    """Preemptive verification of a round's maps, as the pose model's (`models.pnp`).

    Inliers are counted on 64 random points, maps with none are dropped,
    64 more are counted for the rest, and those with half the best count
    are kept for scoring on the whole spectral set.
    """
    if first:
        return H  # the first round shows the chance level: every map scored
    return _two_stage_prefilter(
        H, pts.n, t2, rng, lambda G, idx: score_sq(G, _subset32(pts, idx)),
        _PREEMPT_POINTS, _PREEMPT_POINTS // 2,
    )


def _subset32(pts: Points3D, idx: np.ndarray) -> Points3D:
    """The float32 rows of the points ``idx`` (all the batched scores read)."""
    small = Points3D.__new__(Points3D)
    small.n = idx.shape[0]
    small.sh32 = pts.sh32[:, idx]
    small.d32 = pts.d32[:, idx]
    return small


_PREEMPT_POINTS = 128
_SCHEDULE = {"first": 16, "stage": 16}

#: The engine loop's 3-D affine model (4-point minimal sample).
AFFINE_3D = _LeanModel(
    "affine_3d",
    4,
    _affine_minimal,
    _affine_score_sq,
    _affine_sq,
    _affine_fit,
    _unit_alg_scale,
    _affine_to_world,
    points=Points3D,
    frame=_frame(common=False),
    schedule=_SCHEDULE,
    prefilter=partial(_prefilter_3d, _affine_score_sq),
)

#: The engine loop's 3-D translation model (1-point minimal sample).
TRANSLATION_3D = _LeanModel(
    "translation_3d",
    1,
    _translation_minimal,
    _translation_score_sq,
    _translation_sq,
    _translation_fit,
    _unit_alg_scale,
    _translation_to_world,
    min_fit=1,
    points=Points3D,
    frame=_frame(common=True),
    schedule=_SCHEDULE,
)


def umeyama(
    src: np.ndarray, dst: np.ndarray, force_rotation: bool = True
) -> tuple[np.ndarray, float] | None:
    """Least-squares similarity ``dst ≈ c R src + t`` (Umeyama 1991), as cv2's overload returns it.

    Returns ``([R | t] (3, 4), c)``, ``R`` a rotation (``force_rotation``) or
    possibly a reflection, or None when the source points coincide.
    """
    n = src.shape[0]
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    var = float(np.einsum("ij,ij->", a, a)) / n
    if not var > 0:
        return None
    C = b.T @ a / n
    U, S, Vt = np.linalg.svd(C)
    D = np.ones(3)
    if force_rotation and np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2] = -1.0
    R = (U * D) @ Vt
    c = float((S * D).sum()) / var
    T = np.empty((3, 4))
    T[:, 0:3] = R
    T[:, 3] = md - c * R @ ms
    return (T, c) if np.all(np.isfinite(T)) and math.isfinite(c) else None
