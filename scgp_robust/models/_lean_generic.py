"""Working-frame kernels of the single-set models and of any `GeometricModel`.

The engine has one loop (`scgp_robust.engine_fast._lean_scgp`); a model
takes part through a `_LeanModel`: a batched minimal solver, squared
residuals of all hypotheses on all points in one call, a (weighted) fit,
and a working frame. This module builds one for every `GeometricModel`:

* `_hyperplane_lean`: lines, planes and hyperplanes in closed form, in a
  frame centred on the data and scaled to unit RMS radius (so no solver
  needs a normalization of its own, and the float32 products lose
  nothing); a least-squares fit is one moment matrix, the line's normal
  the closed-form axis of a 2x2 scatter.
* `_generic_lean`: any other model (circles, rigid motions, user models,
  the scikit-image adapter's index model) through its own vectorized
  ``solve_minimal``, ``residuals``, ``fit`` and ``refine``, in the
  identity frame: such a model normalizes its own data, and the loop
  cannot know what a frame would mean for it.

A model may also supply its own: `GeometricModel.lean_model` returns the
`_LeanModel` the engine runs (the default is one of the two above).

Models know nothing of the loop: this module imports only numpy and its
sibling models.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ._kernels2d import _F32, _LeanModel, _unit_alg_scale
from ._linalg import DEGENERACY_TOL, SIGN_TOL

if TYPE_CHECKING:
    from .base import GeometricModel

__all__ = ["lean_model_of"]

#: Samples per round of the single-set models' loop (the first round, then
#: rounds of at least this many, as `scgp_robust.engine_fast.DEFAULT_SCHEDULE`).
#: 24 first: a line at half outliers meets the bound above chance (about 20
#: samples) in one round.
_SCHEDULE = {"first": 24, "stage": 16}
# Two working-frame points (unit RMS spread) closer than this are one point.
_COINCIDENT = 1e-12
# Inner fits of each local optimization: the fit on every inlier through the
# shrinking thresholds. More inner fits on random subsets changed no
# accuracy on the line benchmark and cost a fifth of the fit's time.
_LO_INNER = 1


class _RowPoints:
    """Working-frame points ``(N, D)`` and the views the kernels use.

    ``cols`` is the transpose (so that ``cols[:, idx]`` gathers a batch of
    samples as ``(D, M, m)`` planes, as the loop's sampler expects). The
    hyperplane kernels also use the homogeneous columns ``[x; 1]``
    (``(D + 1, N)``, float64 and a float32 copy, so that a residual is one
    product) and per-point moment rows ``[1, x, x xᵀ]`` (a least-squares fit
    is then one masked sum); each is built on first use.
    """

    __slots__ = ("data", "n", "cols", "_hom", "_hom32", "_moments")

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self.n = data.shape[0]
        self.cols = data.T
        self._hom: np.ndarray | None = None
        self._hom32: np.ndarray | None = None
        self._moments: np.ndarray | None = None

    @property
    def hom(self) -> np.ndarray:
        if self._hom is None:
            h = np.empty((self.data.shape[1] + 1, self.n))
            h[:-1] = self.cols
            h[-1] = 1.0
            self._hom = h
        return self._hom

    @property
    def hom32(self) -> np.ndarray:
        if self._hom32 is None:
            self._hom32 = self.hom.astype(_F32)
        return self._hom32

    def moments(self) -> np.ndarray | None:
        """Moment rows of 2-D or 3-D points (None beyond `_MOMENT_ROWS` or in other dimensions).

        2-D: ``(N, 6)`` rows ``[1, x, y, x², xy, y²]``; 3-D: ``(N, 10)`` rows
        ``[1, x, y, z, x², xy, xz, y², yz, z²]``.
        """
        if self._moments is None:
            d = self.data.shape[1]
            if self.n > _MOMENT_ROWS or d not in (2, 3):
                return None
            R = np.empty((self.n, 1 + d + d * (d + 1) // 2))
            R[:, 0] = 1.0
            R[:, 1 : 1 + d] = self.data
            k = 1 + d
            for i in range(d):
                for j in range(i, d):
                    np.multiply(self.data[:, i], self.data[:, j], out=R[:, k])
                    k += 1
            self._moments = R
        return self._moments


# Up to this many points the line fits sum cached moment rows (one masked
# sum per fit) and single residuals are one product with the homogeneous
# columns; beyond, those copies would cost more memory than they save time.
_MOMENT_ROWS = 1 << 16
#: A plane fit from moments is trusted when the selection's second scatter
#: eigenvalue exceeds this share of the first, far above the moments'
#: rounding (about 1e-16 in the unit frame); a flatter selection is fitted
#: from its centred points, where `Hyperplane.fit`'s 1e-20 test applies.
_MOMENT_SPAN = 1e-8
#: The 3x3 second moments ``Σ x xᵀ`` as entries of a 3-D moment row.
_SCATTER_INDEX = np.array([[4, 5, 6], [5, 7, 8], [6, 8, 9]])


def _unit_frame(
    data: np.ndarray, sums: np.ndarray, threshold: float
) -> tuple[tuple[np.ndarray, float], float] | None:
    """Centre ``data`` on its mean and scale it to unit RMS radius, in place.

    Returns ``((centre, scale), threshold in frame units)``, or None when
    every point coincides (no sample can define a model).
    """
    n = data.shape[0]
    centre = sums * (1.0 / n)
    data -= centre
    scale = math.sqrt(float(np.einsum("ij,ij->", data, data)) / n)
    if not (scale > 0 and math.isfinite(scale)):
        return None
    data *= 1.0 / scale
    return (centre, scale), threshold / scale


# ----------------------------------------------------------- hyperplanes
def _line_minimal(c: np.ndarray) -> np.ndarray:
    """Lines ``[a, b, c]`` (unit normal) through the point pairs ``c`` (``(2, M, 2)``)."""
    e = c[:, :, 1] - c[:, :, 0]  # (2, M): the edge
    length = np.hypot(e[0], e[1])
    if not length.min() > _COINCIDENT:
        keep = length > _COINCIDENT
        e, length, c = e[:, keep], length[keep], c[:, keep]
    # The normal (-e_y, e_x) / |e|, through the midpoint (the best-conditioned
    # point of the pair): n · (p0 + p1) / 2 = (x0 y1 - x1 y0) / |e|.
    P = np.empty((3, e.shape[1]))
    P[0] = -e[1]
    P[1] = e[0]
    P[2] = c[0, :, 0] * c[1, :, 1] - c[0, :, 1] * c[1, :, 0]
    P /= length
    return P.T


def _plane_minimal(c: np.ndarray) -> np.ndarray:
    """Planes ``[n, d]`` (unit normal) through the point triples ``c`` (``(3, M, 3)``)."""
    e1 = c[:, :, 1] - c[:, :, 0]
    e2 = c[:, :, 2] - c[:, :, 0]
    nrm = np.cross(e1, e2, axis=0)  # (3, M)
    length = np.sqrt(np.einsum("im,im->m", nrm, nrm))
    e3 = e2 - e1
    longest = np.maximum(
        np.maximum(np.einsum("im,im->m", e1, e1), np.einsum("im,im->m", e2, e2)),
        np.einsum("im,im->m", e3, e3),
    )
    # Plane3D's test: twice the area over the squared longest side.
    keep = (length > DEGENERACY_TOL * longest) & (length > 0)
    if not keep.all():
        nrm, length, c = nrm[:, keep], length[keep], c[:, keep]
    P = np.empty((nrm.shape[1], 4))
    P[:, :3] = (nrm / length).T
    P[:, 3] = -np.einsum("mi,im->m", P[:, :3], c.sum(axis=2)) * (1.0 / 3.0)
    return P


def _hyperplane_score_sq(H: np.ndarray, pts: _RowPoints) -> np.ndarray:
    """Squared distances ``(K, N)`` of every point from every hyperplane, float32."""
    A = H.astype(_F32) @ pts.hom32
    A *= A
    return A


def _hyperplane_sq(p: np.ndarray, pts: _RowPoints) -> np.ndarray:
    """Squared distances ``(N,)`` of every point from one hyperplane, float64."""
    if pts.n > _MOMENT_ROWS:
        # Many points: no (D + 1, N) homogeneous copy of them (its memory).
        r = p[:-1] @ pts.cols
        r += p[-1]
    else:
        r = p @ pts.hom
    r *= r
    return r


def _hyperplane_fit(
    pts: _RowPoints, mask: np.ndarray, w: np.ndarray | None = None
) -> np.ndarray | None:
    """(Weighted) total least squares on the selected points, in closed form for lines.

    The normal is the axis of least (weighted) scatter about the centroid;
    for a line the minor axis of the 2x2 scatter ``[[a, b], [b, c]]`` is at
    the angle ``atan2(2b, a - c) / 2 + π / 2``, with no eigensolver at all.
    None when the points coincide (or, in 3-D and more, do not span a
    hyperplane, `Hyperplane.fit`'s test).
    """
    R = pts.moments() if w is None else None
    if R is not None and R.shape[1] == 10 and mask.dtype == np.bool_:
        # A plane from the selection's moments in one product (the engine's
        # refits call this dozens of times per call; gathering and centring
        # the points cost about twice as much). In the working frame the
        # cancellation is at rounding level; a selection that is nearly
        # collinear at that level takes the exact path below.
        m = mask.view(np.uint8) @ R
        n = m[0]
        if n >= 3:
            mu = m[1:4] * (1.0 / n)
            C = m[_SCATTER_INDEX]
            C -= mu[:, None] * m[1:4]
            ev, V = np.linalg.eigh(C)
            if ev[-1] > 0 and ev[1] > _MOMENT_SPAN * ev[-1]:
                out = np.empty(4)
                out[:3] = V[:, 0]
                out[3] = -float(V[:, 0] @ mu)
                return out
    if R is not None and R.shape[1] == 6:
        # Moments of the selection in one masked sum; the working frame
        # (centred, unit spread) keeps their cancellation at rounding level.
        n, sx, sy, sxx, sxy, syy = R[mask].sum(axis=0).tolist()
        if n < 2:
            return None
        inv = 1.0 / n
        mx, my = sx * inv, sy * inv
        a, b, c = sxx - sx * mx, sxy - sx * my, syy - sy * my
        if not a + c > _COINCIDENT * _COINCIDENT * n:
            return None
        theta = 0.5 * math.atan2(2.0 * b, a - c)
        nx, ny = -math.sin(theta), math.cos(theta)
        return np.array([nx, ny, -(nx * mx + ny * my)])
    X = pts.data[mask]
    n, d = X.shape
    if n < d:
        return None
    if w is None:
        mu = X.sum(axis=0) * (1.0 / n)
        Y = X - mu
        C = Y.T @ Y
        total = float(n)
    else:
        w = w if w.shape[0] == n else w[mask]
        total = float(w.sum())
        if not total > 0:
            return None
        mu = (w @ X) * (1.0 / total)
        Y = X - mu
        C = (Y.T * w) @ Y
    if d == 2:
        (a, b), (_, c) = C.tolist()
        if not a + c > _COINCIDENT * _COINCIDENT * total:
            return None
        theta = 0.5 * math.atan2(2.0 * b, a - c)  # the major axis
        nx, ny = -math.sin(theta), math.cos(theta)
        mx, my = mu.tolist()
        return np.array([nx, ny, -(nx * mx + ny * my)])
    ev, V = np.linalg.eigh(C)
    if not (ev[-1] > 0 and ev[1] > (DEGENERACY_TOL * DEGENERACY_TOL) * ev[-1]):
        return None
    normal = V[:, 0]
    out = np.empty(d + 1)
    out[:d] = normal
    out[d] = -float(normal @ mu)
    return out


def _hyperplane_to_data(p: np.ndarray, frame: tuple[np.ndarray, float]) -> np.ndarray | None:
    """Working-frame hyperplane to the caller's coordinates, with the canonical sign.

    ``n · (x - c) / s + o = 0`` is ``n · x + (o s - n · c) = 0``: the unit
    normal is unchanged by a translation and an isotropic scale.
    """
    centre, scale = frame
    d = centre.shape[0]
    normal = p[:d]
    nrm = math.sqrt(float(normal @ normal))
    if not (nrm > 0 and math.isfinite(nrm)):
        return None
    out = np.empty(d + 1)
    out[:d] = normal * (1.0 / nrm)
    out[d] = (float(p[d]) * scale) / nrm - float(out[:d] @ centre)
    lead = out[:d][np.abs(out[:d]) > SIGN_TOL]
    if lead.shape[0] and lead[0] < 0:
        out = -out
    out += 0.0  # no negative zeros
    return out if math.isfinite(float(out.sum())) else None


def _hyperplane_lean(model: GeometricModel, d: int) -> _LeanModel:
    """The closed-form `_LeanModel` of ``d``-dimensional hyperplanes (lines for ``d = 2``)."""
    if d == 2:
        minimal: Any = _line_minimal
    elif d == 3:
        minimal = _plane_minimal
    else:
        minimal = _via_solve_minimal(model)
    return _LeanModel(
        model.name,
        d,
        minimal,
        _hyperplane_score_sq,
        _hyperplane_sq,
        _hyperplane_fit,
        _unit_alg_scale,
        _hyperplane_to_data,
        points=_RowPoints,
        frame=_unit_frame,
        schedule=_SCHEDULE,
        polish=False,
        lo_inner=_LO_INNER,
        kernel_consensus=True,
        chance_bound=True,
    )


# ---------------------------------------------------------------- generic
def _via_solve_minimal(model: GeometricModel) -> Any:
    """A batched minimal solver from the model's own ``is_degenerate`` and ``solve_minimal``."""

    def minimal(c: np.ndarray) -> np.ndarray:
        samples = np.ascontiguousarray(np.moveaxis(c, 0, -1))  # (M, m, D)
        keep = ~np.asarray(model.is_degenerate(samples), dtype=bool)
        if not keep.any():
            return np.empty((0, 0))
        P = np.asarray(model.solve_minimal(samples if keep.all() else samples[keep]),
                       dtype=np.float64)
        if P.size == 0:
            return np.empty((0, 0))
        P = P.reshape(P.shape[0], -1)
        return P[np.isfinite(P).all(axis=1)]

    return minimal


def _identity_frame(data: np.ndarray, sums: np.ndarray, threshold: float) -> tuple[Any, float]:
    """The caller's coordinates: a model without a frame of its own normalizes internally."""
    return (), threshold


def _generic_lean(model: GeometricModel) -> _LeanModel:
    """A `_LeanModel` of any `GeometricModel`, from its own vectorized methods.

    Residuals are squared here (float32 for the hypothesis batches), NaN
    counted as infinitely far; fits and refinements that fail or are not
    finite give None, which the loop treats as a degenerate selection.
    """

    def score_sq(H: np.ndarray, pts: _RowPoints) -> np.ndarray:
        R = np.asarray(model.residuals(H, pts.data), dtype=np.float64)
        R = np.square(R).astype(_F32)
        R[np.isnan(R)] = np.inf
        return R

    def sq(p: np.ndarray, pts: _RowPoints) -> np.ndarray:
        r = np.asarray(model.residuals(p, pts.data), dtype=np.float64)
        r = r * r
        r[np.isnan(r)] = np.inf
        return r

    def fit(pts: _RowPoints, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
        sel = pts.data[mask]
        if sel.shape[0] < model.min_samples:
            return None
        if w is not None and w.shape[0] != sel.shape[0]:
            w = w[mask]
        p = model.fit(sel, w)
        if p is None:
            return None
        p = np.asarray(p, dtype=np.float64).reshape(-1)
        return p if math.isfinite(float(p.sum())) else None

    def refine(p: np.ndarray, pts: _RowPoints, mask: np.ndarray) -> np.ndarray | None:
        out = model.refine(p, pts.data[mask])
        if out is None:
            return None
        out = np.asarray(out, dtype=np.float64).reshape(-1)
        return out if math.isfinite(float(out.sum())) else None

    def to_data(p: np.ndarray, frame: Any) -> np.ndarray:
        return np.asarray(p, dtype=np.float64).copy()

    refines = type(model).refine is not _base_refine()
    return _LeanModel(
        # Not the name of a model the loop special-cases (a symmetric-error
        # Homography is not the loop's homography).
        f"generic:{model.name}",
        model.min_samples,
        _via_solve_minimal(model),
        score_sq,
        sq,
        fit,
        _unit_alg_scale,
        to_data,
        points=_RowPoints,
        frame=_identity_frame,
        schedule=_SCHEDULE,
        solutions=max(1, int(getattr(model, "max_solutions", 1))),
        polish=False,
        refine=refine if refines else None,
        lo_inner=_LO_INNER,
        kernel_consensus=True,
        chance_bound=True,
    )


def _base_refine() -> Any:
    from .base import GeometricModel

    return GeometricModel.refine


def lean_model_of(model: GeometricModel, n_columns: int) -> _LeanModel:
    """The `_LeanModel` the engine's loop runs for ``model`` on ``n_columns``-column data.

    Exact `Hyperplane` models (``Line2D``, ``Plane3D``, ``Hyperplane(d)``)
    get the closed-form kernels; every other model the generic wrapper of
    its own methods. A subclass is the user's own model and is wrapped too
    (its methods may differ from the closed forms).
    """
    from .line import Line2D
    from .plane import Hyperplane, Plane3D

    d = getattr(model, "n_features", None) or n_columns
    if type(model) in (Line2D, Plane3D, Hyperplane) and n_columns == d >= 2:
        key = (model.name, n_columns)
        lean = _HYPERPLANES.get(key)
        if lean is None:
            lean = _HYPERPLANES[key] = _hyperplane_lean(model, n_columns)
        return lean
    return _generic_lean(model)


# The closed-form kernels depend only on the name and the dimension: built once.
_HYPERPLANES: dict[tuple[str, int], _LeanModel] = {}
