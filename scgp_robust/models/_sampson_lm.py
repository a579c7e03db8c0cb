"""Robust Levenberg-Marquardt on Sampson distances, over a manifold of two-view matrices.

The essential matrix (`models.essential`) and the fundamental matrix
(`models.fundamental`) end the same way: their linear refits (the 8-point
algorithm, then a projection to the model's manifold) are not the
maximum-likelihood answer, so both are polished by Levenberg-Marquardt on
Tukey's biweight of the signed Sampson distances, over a minimal
parametrization of their manifold. Each model brings a `Manifold` (its
matrix, its tangent steps, its update); the loop, the Jacobian, the
robust cost and the leverage test (`pulled`) are here, once.

This module imports only numpy; it knows nothing of the loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

# A match whose deleted residual exceeds this many Tukey widths takes no
# part in the polish's second run (`pulled`).
LEVERAGE_WIDTHS = 1.0
# Forward-difference step of the matrix along a coordinate (the models are unit norm).
_EPS = 1e-7


class Manifold(Protocol):
    """A minimal parametrization of a 3x3 two-view matrix around a state."""

    #: Degrees of freedom (the length of a step).
    dim: int

    def matrix(self, state: Any) -> np.ndarray:
        """The ``(3, 3)`` matrix of ``state``."""

    def tangent(self, state: Any) -> Any:
        """What the steps at ``state`` need (e.g. a basis of a tangent plane)."""

    def perturbed(self, state: Any, tangent: Any, j: int, eps: float) -> np.ndarray:
        """The matrix of ``state`` moved by ``eps`` along coordinate ``j``."""

    def retract(self, state: Any, tangent: Any, step: np.ndarray) -> Any:
        """The state moved by a full step ``(dim,)``."""


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[v]ₓ``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotation of the rotation vector ``w``."""
    th = math.sqrt(float(w @ w))
    if th < 1e-12:
        return np.eye(3) + skew(w)
    k = skew(w / th)
    return np.eye(3) + math.sin(th) * k + (1.0 - math.cos(th)) * (k @ k)


def homogeneous_rows(x: np.ndarray) -> np.ndarray:
    """``(N, 2)`` points as ``(3, N)`` homogeneous rows."""
    h = np.ones((3, x.shape[0]))
    h[0:2] = x.T
    return h


def sampson_batch(Fb: np.ndarray, h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """Signed Sampson distances ``(K, N)`` of a batch ``(K, 3, 3)`` of matrices (two products)."""
    K = Fb.shape[0]
    n = h1.shape[1]
    L2 = (Fb.reshape(3 * K, 3) @ h1).reshape(K, 3, n)  # F x1
    L1 = (np.swapaxes(Fb, 1, 2).reshape(3 * K, 3) @ h2).reshape(K, 3, n)  # Fᵀ x2
    e = np.einsum("kin,in->kn", L2, h2)
    den = L2[:, 0] ** 2 + L2[:, 1] ** 2 + L1[:, 0] ** 2 + L1[:, 1] ** 2
    with np.errstate(all="ignore"):
        return np.where(den > 0, e / np.sqrt(den), np.inf)


def tukey_cost(res: np.ndarray, c: float) -> float:
    """Sum of Tukey's biweight loss ``1 - (1 - (r/c)²)³`` (1 beyond ``c``)."""
    q = 1.0 - (res / c) ** 2
    q = np.where(np.abs(res) < c, q, 0.0)
    return float(np.sum(1.0 - q**3))


def tukey_weights(res: np.ndarray, c: float) -> np.ndarray:
    """Tukey's IRLS weights ``(1 - (r/c)²)²``, zero beyond ``c``."""
    return np.where(np.abs(res) < c, (1.0 - (res / c) ** 2) ** 2, 0.0)


def sampson_gradient(M: np.ndarray, h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """Gradients ``(N, 9)`` of the signed Sampson distances with respect to ``M`` (row-major).

    ``r = e / √D`` with ``e = x₂ᵀ M x₁`` and ``D`` the squared norm of the
    first two entries of ``M x₁`` and of ``Mᵀ x₂``: ``∂e/∂M_ab = x₂_a x₁_b``
    and ``∂D/∂M_ab = 2 (l_a [a < 2] x₁_b + x₂_a m_b [b < 2])``.
    """
    l = M @ h1  # noqa: E741 - epipolar lines in the second image, (3, N)
    m = M.T @ h2  # in the first
    e = np.einsum("in,in->n", l, h2)
    den = l[0] ** 2 + l[1] ** 2 + m[0] ** 2 + m[1] ** 2
    with np.errstate(all="ignore"):
        s = 1.0 / np.sqrt(den)
        k = e * s * s * s  # e / D^(3/2); the factor 2 of dD cancels the 1/2
    G = (h2.T[:, :, None] * h1.T[:, None, :]) * s[:, None, None]  # (N, 3, 3)
    lk = l[0:2] * k
    mk = m[0:2] * k
    G[:, 0:2, :] -= lk.T[:, :, None] * h1.T[:, None, :]
    G[:, :, 0:2] -= h2.T[:, :, None] * mk.T[:, None, :]
    return G.reshape(-1, 9)


def jacobian(
    manifold: Manifold, state: Any, h1: np.ndarray, h2: np.ndarray
) -> tuple[np.ndarray, Any]:
    """The Jacobian ``(N, dim)`` of the Sampson distances at ``state``, and its tangent.

    By the chain rule through the 3x3 matrix: the analytic gradients of
    the distances (`sampson_gradient`) times the forward differences of the
    matrix along each coordinate. Differencing the distances themselves
    took ``dim`` passes over the points per step; this takes one.
    """
    tangent = manifold.tangent(state)
    M0 = manifold.matrix(state)
    steps = np.empty((manifold.dim, 9))
    for j in range(manifold.dim):
        steps[j] = (manifold.perturbed(state, tangent, j, _EPS) - M0).reshape(9)
    steps *= 1.0 / _EPS
    return sampson_gradient(M0, h1, h2) @ steps.T, tangent


def levenberg_marquardt(
    manifold: Manifold,
    state: Any,
    h1: np.ndarray,
    h2: np.ndarray,
    c: float,
    iterations: int,
    tol: float = 1e-7,
) -> tuple[Any, np.ndarray]:
    """Reweighted LM on Tukey's biweight at width ``c``: ``(state, its residuals)``.

    Each step is kept only if the robust cost falls; at most ``iterations``
    Gauss-Newton systems, four damping trials each, until a step gains
    less than ``tol`` of the cost.
    """
    res = sampson_batch(manifold.matrix(state)[None], h1, h2)[0]
    f0 = tukey_cost(res, c)
    lam = 1e-3
    for _ in range(iterations):
        w = tukey_weights(res, c)
        if np.count_nonzero(w) < 8:
            break
        J, tangent = jacobian(manifold, state, h1, h2)
        Jw = J * w[:, None]
        H = Jw.T @ J
        g = Jw.T @ res
        improved = False
        rel = 0.0
        for _ in range(4):
            try:
                step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            except np.linalg.LinAlgError:
                break
            new = manifold.retract(state, tangent, step)
            res_new = sampson_batch(manifold.matrix(new)[None], h1, h2)[0]
            f_new = tukey_cost(res_new, c)
            if np.isfinite(f_new) and f_new < f0:
                state, res, improved = new, res_new, True
                rel = (f0 - f_new) / max(f0, 1e-300)
                f0 = f_new
                lam = max(lam * 0.3, 1e-9)
                break
            lam *= 10.0
        if not improved or rel < tol:
            break
    return state, res


def pulled(J: np.ndarray, w: np.ndarray, res: np.ndarray, c: float) -> np.ndarray:
    """Matches the polish fits only because each pulls the model there: deleted residual > ``c``.

    With the reweighted Gauss-Newton system ``H = Jᵀ W J`` at the polished
    model, a match's leverage is ``h = w J H⁻¹ Jᵀ`` and its residual with
    the match left out is about ``r / (1 - h)`` (the deleted residual of
    regression diagnostics). A wrong match near the epipolar lines of a
    slightly turned model can hold a leverage near 1: the model turns to
    fit it and its residual is small, while without it the match is
    thresholds away. On cv2-style essential-matrix scenes with 90 inliers
    and 10 wrong matches one such match decided the median rotation error
    (0.1 px of an E 0.19° off, 11 px of the true E); on kusvod2's `graff`
    one match (leverage 0.97) held 0.4 px of an F twice as far from the
    annotations as the F 11 px from it. False where ``H`` is singular.
    """
    try:
        Hinv = np.linalg.inv((J * w[:, None]).T @ J)
    except np.linalg.LinAlgError:
        return np.zeros(res.shape[0], dtype=bool)
    h = w * np.einsum("ij,jk,ik->i", J, Hinv, J)
    with np.errstate(divide="ignore", invalid="ignore"):
        deleted = np.where(h < 1.0, np.abs(res) / (1.0 - h), np.inf)
    return (w > 0) & (deleted > LEVERAGE_WIDTHS * c)


def polish(
    manifold: Manifold,
    state: Any,
    h1: np.ndarray,
    h2: np.ndarray,
    c: float,
    iterations: int,
    leverage: Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray] = pulled,
    tol: float = 1e-7,
) -> Any:
    """`levenberg_marquardt`, then again without the matches ``leverage`` flags (`pulled`).

    A polish must not rest on one match: the matches the first run fits
    only because each pulls the model there take no part in a second.
    """
    state, res = levenberg_marquardt(manifold, state, h1, h2, c, iterations, tol)
    w = tukey_weights(res, c)
    if np.count_nonzero(w) >= 8:
        J, _ = jacobian(manifold, state, h1, h2)
        out = leverage(J, w, res, c)
        if out.any():
            state, _ = levenberg_marquardt(
                manifold, state, h1[:, ~out], h2[:, ~out], c, iterations, tol
            )
    return state
