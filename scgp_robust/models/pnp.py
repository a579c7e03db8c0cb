"""Absolute pose of a calibrated camera (PnP): P3P minimal solver, reprojection errors, refit.

Parameters of a pose are a flat float64 ``(12,)`` vector: ``R`` row-major
(9 values) then ``t`` (3), so that a world point ``X`` is seen at
``Xc = R X + t`` in the camera frame (cv2's convention for ``rvec, tvec``).

* `p3p`: Grunert's P3P (as reviewed by Haralick et al., IJCV 1994: the
  quartic in the ratio of two depths), vectorized over samples in numpy:
  the quartics' roots come from Ferrari's formula (polished by Newton
  steps; the companion-matrix eigenvalues where the formula divides by
  ~0), each real root gives the three depths, and the pose maps the
  world triangle onto the camera one through two orthonormal frames (no
  SVD). Up to 4 poses per sample. It is the same family of solvers as
  cv2's ``SOLVEPNP_P3P`` (Gao et al. 2003: a quartic from the law of
  cosines), not Lambda Twist. ``scgp_robust._lean_native.p3p`` is the same
  solver compiled (`pnp_lean_model`'s ``p3p_solver``).
* `refine_pose`: Gauss-Newton / Levenberg-Marquardt on the rotation vector
  and the translation, on (weighted) reprojection errors in pixels.
* `fit_pose`: a pose from ``n >= 4`` points with no starting guess (the
  loop's refits): ``cv2.solvePnP(..., SOLVEPNP_SQPNP)`` when cv2 is
  installed (and `refine_pose` from there when the points are weighted,
  which cv2 cannot); without cv2 the best of the P3P poses of a few spread
  triples, refined by `refine_pose`.
* `solve_pnp_iterative`: the final refit on the inliers from the loop's
  pose, ``cv2.solvePnP(..., SOLVEPNP_ITERATIVE, useExtrinsicGuess=True)``
  or `refine_pose`.
* `pnp_lean_model`: the `_LeanModel` of the engine's correspondence loop
  for one camera (its focal lengths), with its own working frame.

Image points are handled as *focal-scaled* normalized coordinates
``(fx x_n, fy y_n)`` (``x_n`` = ``K⁻¹`` applied, or cv2's
``undistortPoints``): residuals are then reprojection errors in pixels,
as cv2 measures them, and the threshold needs no conversion. Points
behind the camera (``Z <= 0``) have an infinite residual.

Models know nothing of the loop: this module imports numpy, scipy and its
sibling kernels only (cv2 lazily, for the optional refit).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from ._kernels2d import _F32, _LeanModel, _two_stage_prefilter, _unit_alg_scale

__all__ = [
    "p3p",
    "pose_residuals_sq",
    "refine_pose",
    "fit_pose",
    "solve_pnp_iterative",
    "rotation_to_rvec",
    "rvec_to_rotation",
    "pnp_lean_model",
    "PosePoints",
]

# A sample is degenerate when its world triangle is flat: twice its area
# over its summed squared sides below this (unit free; 0.433 for an
# equilateral triangle), or two bearings nearly coincide.
_P3P_FLAT_TOL = 1e-4
# Imaginary parts of quartic roots below this (relative to 1 + |root|) are
# rounding: the root is real (a double root splits into a complex pair).
_ROOT_IMAG_TOL = 1e-6
# Levenberg-Marquardt of `refine_pose`.
_LM_MAX_ITER = 20
_LM_TOL = 1e-10
# Iterations of each reweighted step of the engine's polish.
_POLISH_LM_ITER = 1
# Points of the preemptive verification of each round's poses.
_PREEMPT_POINTS = 128
_PREEMPT_FIRST = 64
# Spread triples tried by `fit_pose` without cv2.
_FIT_TRIPLES = 4


# ----------------------------------------------------------------- rotations
def rvec_to_rotation(rvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation vectors ``(..., 3)`` to matrices ``(..., 3, 3)``."""
    r = np.asarray(rvec, dtype=np.float64)
    theta = np.sqrt(np.einsum("...i,...i->...", r, r))
    small = theta < 1e-12
    safe = np.where(small, 1.0, theta)
    k = r / safe[..., None]
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s = np.sin(theta)[..., None, None]
    c = (1.0 - np.cos(theta))[..., None, None]
    R = np.eye(3) + s * K + c * (K @ K)
    if np.any(small):
        # First order near the identity: I + [r]x.
        Ks = np.zeros(r.shape[:-1] + (3, 3))
        Ks[..., 0, 1], Ks[..., 0, 2] = -r[..., 2], r[..., 1]
        Ks[..., 1, 0], Ks[..., 1, 2] = r[..., 2], -r[..., 0]
        Ks[..., 2, 0], Ks[..., 2, 1] = -r[..., 1], r[..., 0]
        R = np.where(small[..., None, None], np.eye(3) + Ks, R)
    return R


def rotation_to_rvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` to its rotation vector ``(3,)`` (angle in [0, π])."""
    R = np.asarray(R, dtype=np.float64)
    cos = min(max(0.5 * (float(np.trace(R)) - 1.0), -1.0), 1.0)
    theta = math.acos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * w
    if math.pi - theta > 1e-4:
        return w * (theta / (2.0 * math.sin(theta)))
    # Near π the antisymmetric part vanishes: the axis is the dominant column of R + I.
    B = 0.5 * (R + np.eye(3))
    i = int(np.argmax(np.diag(B)))
    axis = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
    axis /= np.linalg.norm(axis)
    if float(axis @ w) < 0:
        axis = -axis
    return axis * theta


# ---------------------------------------------------------------------- P3P
def _bearings(xn: np.ndarray) -> np.ndarray:
    """Unit bearing vectors ``(..., 3)`` of normalized image points ``(..., 2)``."""
    b = np.empty(xn.shape[:-1] + (3,))
    b[..., 0:2] = xn
    b[..., 2] = 1.0
    b *= (1.0 / np.sqrt(1.0 + np.einsum("...i,...i->...", xn, xn)))[..., None]
    return b


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of ``(..., 3)`` arrays (``np.cross`` costs ~10x more on small batches)."""
    # Same shapes (np.broadcast_shapes alone costs more than the products).
    out = np.empty(a.shape)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _frames(P: np.ndarray) -> np.ndarray:
    """Orthonormal frames ``(M, 3, 3)`` (columns e1, e2, n) of triangles ``(M, 3 points, xyz)``."""
    d1 = P[:, 1] - P[:, 0]
    d2 = P[:, 2] - P[:, 0]
    e1 = d1 / np.sqrt(np.einsum("mi,mi->m", d1, d1))[:, None]
    nrm = _cross(d1, d2)
    nrm /= np.sqrt(np.einsum("mi,mi->m", nrm, nrm))[:, None]
    e2 = _cross(nrm, e1)
    return np.stack([e1, e2, nrm], axis=2)


def _quartic_real_roots(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real roots of quartics ``A (M, 5)`` (highest degree first): ``(sample index, root)``.

    Ferrari's method, vectorized: the depressed quartic ``y⁴ + p y² + q y + r``
    is split into two quadratics through the largest root ``m`` of the
    resolvent cubic ``8m³ + 8p m² + (2p² - 8r) m - q² = 0`` (positive when
    ``q != 0``). Quadratics whose discriminant is negative beyond rounding
    give no root; each real root is then polished by two Newton steps on
    the quartic. Quartics that are (nearly) biquadratic (``m`` ~ 0), where
    the split divides by ``sqrt(2m)``, take the batched companion-matrix
    eigenvalues instead. Samples whose leading coefficient vanishes are
    dropped.
    """
    lead = A[:, 0]
    ok = np.abs(lead) > 1e-12 * np.abs(A).max(axis=1)
    idx = np.flatnonzero(ok)
    if idx.shape[0] == 0:
        return np.empty(0, dtype=np.int64), np.empty(0)
    c = A[idx] / lead[idx, None]  # monic: x⁴ + a x³ + b x² + c x + d
    a1, b1, c1, d1 = c[:, 1], c[:, 2], c[:, 3], c[:, 4]
    aa = a1 * a1
    p = b1 - 0.375 * aa
    q = c1 - 0.5 * a1 * b1 + 0.125 * aa * a1
    r = d1 - 0.25 * a1 * c1 + 0.0625 * aa * b1 - (3.0 / 256.0) * aa * aa
    # Resolvent m³ + p m² + (p²/4 - r) m - q²/8 = 0; m = t - p/3 gives t³ + P t + Q.
    c2, c1r, c0 = p, 0.25 * p * p - r, -0.125 * q * q
    P = c1r - c2 * c2 / 3.0
    Q = 2.0 * c2 * c2 * c2 / 27.0 - c2 * c1r / 3.0 + c0
    disc = 0.25 * Q * Q + P * P * P / 27.0
    sq = np.sqrt(np.maximum(disc, 0.0))
    one = np.cbrt(-0.5 * Q + sq) + np.cbrt(-0.5 * Q - sq)
    Pn = np.minimum(P, -1e-300)
    with np.errstate(over="ignore", invalid="ignore"):
        # Only where disc <= 0 (then P < 0 and the ratio is within [-1, 1]).
        arg = np.clip((1.5 * Q / Pn) * np.sqrt(-3.0 / Pn), -1.0, 1.0)
    three = 2.0 * np.sqrt(-Pn / 3.0) * np.cos(np.arccos(arg) / 3.0)
    m = np.where(disc > 0, one, three) - c2 / 3.0
    for _ in range(2):  # polish the resolvent root
        f = ((m + c2) * m + c1r) * m + c0
        df = (3.0 * m + 2.0 * c2) * m + c1r
        m = m - np.where(np.abs(df) > 1e-300, f / np.where(df == 0, 1.0, df), 0.0)
    scale = 1.0 + np.abs(p) + np.sqrt(np.abs(r))
    split = m > 1e-10 * scale
    s2 = np.sqrt(2.0 * np.where(split, m, 1.0))
    h = 0.5 * p + m
    g = q / (2.0 * s2)
    roots = np.empty((idx.shape[0], 4))
    valid = np.zeros((idx.shape[0], 4), dtype=bool)
    tol = 1e-9 * scale * scale
    for k, sign in enumerate((1.0, -1.0)):
        # y² - sign s y + (h + sign g) = 0
        dq = s2 * s2 - 4.0 * (h + sign * g)
        real = dq >= -tol
        rt = np.sqrt(np.maximum(dq, 0.0))
        roots[:, 2 * k] = 0.5 * (sign * s2 + rt)
        roots[:, 2 * k + 1] = 0.5 * (sign * s2 - rt)
        valid[:, 2 * k] = valid[:, 2 * k + 1] = real & split
    roots -= 0.25 * a1[:, None]
    rows, cols = np.nonzero(valid)
    x = roots[rows, cols]
    rows_out = idx[rows]
    cc = c[rows]
    # Biquadratic-like quartics: the companion matrix.
    rest = np.flatnonzero(~split)
    if rest.shape[0]:
        C = np.zeros((rest.shape[0], 4, 4))
        C[:, 0, :] = -c[rest, 1:]
        C[:, 1, 0] = C[:, 2, 1] = C[:, 3, 2] = 1.0
        ev = np.linalg.eigvals(C)
        real = np.abs(ev.imag) <= _ROOT_IMAG_TOL * (1.0 + np.abs(ev.real))
        r2, c2i = np.nonzero(real)
        x = np.concatenate([x, ev.real[r2, c2i]])
        rows_out = np.concatenate([rows_out, idx[rest[r2]]])
        cc = np.concatenate([cc, c[rest[r2]]])
    for _ in range(2):
        f = (((x + cc[:, 1]) * x + cc[:, 2]) * x + cc[:, 3]) * x + cc[:, 4]
        df = ((4.0 * x + 3.0 * cc[:, 1]) * x + 2.0 * cc[:, 2]) * x + cc[:, 3]
        x = x - np.where(np.abs(df) > 1e-300, f / np.where(df == 0, 1.0, df), 0.0)
    return rows_out, x


def p3p(world: np.ndarray, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses of calibrated cameras from 3 points each (Grunert's P3P), batched.

    Parameters
    ----------
    world : ndarray of shape (M, 3, 3)
        Three world points per sample (sample, point, xyz).
    image : ndarray of shape (M, 3, 2)
        Their normalized image coordinates (``K⁻¹`` applied).

    Returns
    -------
    params : ndarray of shape (K, 12)
        Up to 4 poses per sample, ``[R (row-major), t]`` with ``Xc = R X + t``
        and every sample point in front of the camera. Degenerate samples
        (collinear world points, coincident bearings) give none.
    sample : ndarray of shape (K,), int
        The sample each pose comes from.

    Notes
    -----
    With ``a = |P2 - P3|``, ``b = |P1 - P3|``, ``c = |P1 - P2|``, the cosines
    ``cos α = j2·j3``, ``cos β = j1·j3``, ``cos γ = j1·j2`` of the bearings
    and depths ``s2 = u s1``, ``s3 = v s1``, the law of cosines gives a
    quartic in ``v`` (Haralick et al. 1994, Grunert's solution), ``u`` from
    ``v``, and ``s1² = b² / (1 + v² - 2 v cos β)``.
    """
    world = np.asarray(world, dtype=np.float64)
    j = _bearings(np.asarray(image, dtype=np.float64))
    P1, P2, P3 = world[:, 0], world[:, 1], world[:, 2]
    a2 = np.einsum("mi,mi->m", P2 - P3, P2 - P3)
    b2 = np.einsum("mi,mi->m", P1 - P3, P1 - P3)
    c2 = np.einsum("mi,mi->m", P1 - P2, P1 - P2)
    cross = _cross(P2 - P1, P3 - P1)
    area2 = np.sqrt(np.einsum("mi,mi->m", cross, cross))
    ca = np.einsum("mi,mi->m", j[:, 1], j[:, 2])
    cb = np.einsum("mi,mi->m", j[:, 0], j[:, 2])
    cg = np.einsum("mi,mi->m", j[:, 0], j[:, 1])
    keep = (area2 > _P3P_FLAT_TOL * (a2 + b2 + c2)) & (
        np.maximum(np.maximum(ca, cb), cg) < 1.0 - 1e-12
    )
    if not keep.all():
        sel = np.flatnonzero(keep)
        world, j = world[sel], j[sel]
        a2, b2, c2, ca, cb, cg = a2[sel], b2[sel], c2[sel], ca[sel], cb[sel], cg[sel]
    else:
        sel = None
    if world.shape[0] == 0:
        return np.empty((0, 12)), np.empty(0, dtype=np.int64)
    p = (a2 - c2) / b2  # (a² - c²) / b²
    q = (a2 + c2) / b2
    ab = a2 / b2
    cbb = c2 / b2
    ca2, cb2, cg2 = ca * ca, cb * cb, cg * cg
    A = np.empty((world.shape[0], 5))
    A[:, 0] = (p - 1.0) ** 2 - 4.0 * cbb * ca2
    A[:, 1] = 4.0 * (p * (1.0 - p) * cb - (1.0 - q) * ca * cg + 2.0 * cbb * ca2 * cb)
    A[:, 2] = 2.0 * (
        p * p
        - 1.0
        + 2.0 * p * p * cb2
        + 2.0 * (1.0 - cbb) * ca2
        - 4.0 * q * ca * cb * cg
        + 2.0 * (1.0 - ab) * cg2
    )
    A[:, 3] = 4.0 * (-p * (1.0 + p) * cb + 2.0 * ab * cg2 * cb - (1.0 - q) * ca * cg)
    A[:, 4] = (1.0 + p) ** 2 - 4.0 * ab * cg2
    rows, v = _quartic_real_roots(A)
    if rows.shape[0] == 0:
        return np.empty((0, 12)), np.empty(0, dtype=np.int64)
    pr, car, cbr, cgr = p[rows], ca[rows], cb[rows], cg[rows]
    den = 2.0 * (cgr - v * car)
    u = ((pr - 1.0) * v * v - 2.0 * pr * cbr * v + 1.0 + pr) / np.where(den == 0, 1.0, den)
    s1sq = b2[rows] / (1.0 + v * v - 2.0 * v * cbr)
    good = (v > 0) & (u > 0) & (s1sq > 0) & (den != 0) & np.isfinite(u) & np.isfinite(s1sq)
    rows, u, v, s1sq = rows[good], u[good], v[good], s1sq[good]
    if rows.shape[0] == 0:
        return np.empty((0, 12)), np.empty(0, dtype=np.int64)
    s1 = np.sqrt(s1sq)
    depths = np.stack([s1, u * s1, v * s1], axis=1)  # (K, 3)
    cam = j[rows] * depths[:, :, None]  # (K, 3 points, xyz)
    # The world triangle's frame and centroid once per sample (a sample has
    # up to 4 poses); R maps the world frame onto the camera one.
    Fw = np.swapaxes(_frames(world), 1, 2)[rows]
    R = _frames(cam) @ Fw
    params = np.empty((rows.shape[0], 12))
    params[:, 0:9] = R.reshape(-1, 9)
    params[:, 9:12] = cam.sum(axis=1) * (1.0 / 3.0) - np.einsum(
        "kij,kj->ki", R, (world.sum(axis=1) * (1.0 / 3.0))[rows]
    )
    fin = np.isfinite(params).all(axis=1)
    sample = rows if sel is None else sel[rows]
    return params[fin], sample[fin]


# -------------------------------------------------------------- residuals
def pose_residuals_sq(
    params: np.ndarray,
    world: np.ndarray,
    image: np.ndarray,
    focal: tuple[float, float] = (1.0, 1.0),
) -> np.ndarray:
    """Squared reprojection errors ``(N,)`` of one pose, float64; inf behind the camera.

    ``image`` holds focal-scaled normalized coordinates ``(fx x_n, fy y_n)``
    (``focal = (fx, fy)``), so the errors are in pixels.
    """
    R = params[:9].reshape(3, 3)
    Xc = world @ R.T + params[9:12]
    z = Xc[:, 2]
    front = z > 0
    zs = np.where(front, z, 1.0)
    ex = Xc[:, 0] * (focal[0] / zs) - image[:, 0]
    ey = Xc[:, 1] * (focal[1] / zs) - image[:, 1]
    r2 = ex * ex + ey * ey
    r2[~front] = np.inf
    return r2


def _rotation_of(r: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for one rotation vector ``(3,)`` (scalar arithmetic: ~10x the batched)."""
    x, y, z = float(r[0]), float(r[1]), float(r[2])
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-12:
        return np.array([[1.0, -z, y], [z, 1.0, -x], [-y, x, 1.0]])
    x, y, z = x / theta, y / theta, z / theta
    s, c = math.sin(theta), math.cos(theta)
    v = 1.0 - c
    return np.array(
        [
            [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
            [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
            [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
        ]
    )


def _reprojection(
    R: np.ndarray, t: np.ndarray, WT: np.ndarray, IT: np.ndarray, focal: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(RX (3, N), Xc (3, N), 1/z with 1 behind, errors (2, N) with 0 behind)`` of a pose.

    Planes (``WT`` the world points ``(3, N)``, ``IT`` the image ``(2, N)``):
    every operation runs on contiguous rows.
    """
    RX = R @ WT
    Xc = RX + t[:, None]
    z = Xc[2]
    front = z > 0
    inv = 1.0 / np.where(front, z, 1.0)
    e = Xc[0:2] * inv
    e *= focal[:, None]
    e -= IT
    if not front.all():
        e[:, ~front] = 0.0
    return RX, Xc, inv, e


def refine_pose(
    params: np.ndarray,
    world: np.ndarray,
    image: np.ndarray,
    focal: tuple[float, float] = (1.0, 1.0),
    weights: np.ndarray | None = None,
    max_iter: int = _LM_MAX_ITER,
) -> np.ndarray:
    """Levenberg-Marquardt on the (weighted) squared reprojection errors of a pose.

    The rotation is updated on the left, ``R <- exp([δω]x) R``, so the
    Jacobian of ``Xc = R X + t`` is ``[-[R X]x, I]``; the image Jacobian is
    the pinhole's, in pixels. Points behind the camera get no derivative and
    a large constant cost. Returns the refined ``(12,)`` pose (the start when
    no step lowers the cost).
    """
    fx, fy = float(focal[0]), float(focal[1])
    fxy = np.array([fx, fy])
    R = params[:9].reshape(3, 3).copy()
    t = params[9:12].copy()
    n = world.shape[0]
    WT = np.ascontiguousarray(world.T)
    IT = np.ascontiguousarray(image.T)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    sw = np.sqrt(w)
    wsum = float(w.sum())

    def cost_of(e: np.ndarray, Xc: np.ndarray) -> float:
        q = e * e
        c = float(w @ (q[0] + q[1]))
        behind = Xc[2] <= 0
        if behind.any():
            c += 1e12 * float(w[behind].sum()) / max(wsum, 1e-300)
        return c

    RX, Xc, inv, e = _reprojection(R, t, WT, IT, fxy)
    cost = cost_of(e, Xc)
    lam = 1e-4
    # The whitened system as planes: J[:, 0:n] the u-derivatives, J[:, n:] the v ones.
    J = np.zeros((6, 2 * n))
    Ju, Jv = J[:, :n], J[:, n:]
    ew = np.empty(2 * n)
    for _ in range(max_iter):
        a, b, c = RX
        s = sw * (Xc[2] > 0) * inv  # whitening and 1/z in one factor
        x, y = Xc[0] * inv, Xc[1] * inv  # projections
        # du/d(ω, t) and dv/d(ω, t), closed form (δXc = δω x RX + δt).
        fs, gs = fx * s, fy * s
        np.multiply(-fs * x, b, out=Ju[0])
        np.multiply(fs, c + x * a, out=Ju[1])
        np.multiply(-fs, b, out=Ju[2])
        Ju[3] = fs
        np.multiply(-fs, x, out=Ju[5])
        np.multiply(-gs, c + y * b, out=Jv[0])
        np.multiply(gs * y, a, out=Jv[1])
        np.multiply(gs, a, out=Jv[2])
        Jv[4] = gs
        np.multiply(-gs, y, out=Jv[5])
        np.multiply(e[0], sw, out=ew[:n])
        np.multiply(e[1], sw, out=ew[n:])
        H = J @ J.T
        g = J @ ew
        d = H.diagonal().copy()
        improved = done = False
        for _ in range(6):
            A = H + np.diag(lam * (d + 1e-12 * (d.max() + 1e-300)))
            try:
                delta = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            # The reduction the linear model predicts: at a minimum it is
            # rounding, and no trial step can lower the cost (each costs a
            # reprojection of every point).
            pred = -float(g @ delta) - 0.5 * float(delta @ (H @ delta))
            if not pred > _LM_TOL * max(cost, 1e-300):
                done = True
                break
            R_new = _rotation_of(delta[0:3]) @ R
            t_new = t + delta[3:6]
            RX_n, Xc_n, inv_n, e_n = _reprojection(R_new, t_new, WT, IT, fxy)
            c_new = cost_of(e_n, Xc_n)
            if c_new < cost:
                done = cost - c_new <= _LM_TOL * max(cost, 1e-300)
                R, t, cost, RX, Xc, inv, e = R_new, t_new, c_new, RX_n, Xc_n, inv_n, e_n
                lam = max(lam * 0.1, 1e-12)
                improved = True
                break
            lam *= 10.0
        if done or not improved:
            break
    return np.concatenate([R.ravel(), t])


def _spread_triples(world: np.ndarray, k: int) -> np.ndarray:
    """``k`` deterministic triples of well-spread points ``(k, 3)`` of ``world`` ``(n, 3)``."""
    n = world.shape[0]
    c = world.mean(axis=0)
    d0 = np.einsum("ni,ni->n", world - c, world - c)
    a = int(np.argmax(d0))
    da = np.einsum("ni,ni->n", world - world[a], world - world[a])
    b = int(np.argmax(da))
    cr = _cross(np.broadcast_to(world[b] - world[a], world.shape), world - world[a])  # (n, 3)
    c3 = int(np.argmax(np.einsum("ni,ni->n", cr, cr)))
    triples = [(a, b, c3)]
    # Evenly spaced triples of the points in input order: the extremes above
    # may be outliers of a mostly-inlier set.
    for i in range(1, k):
        off = (i * n) // (2 * k)
        triples.append((off % n, (off + n // 3) % n, (off + (2 * n) // 3) % n))
    return np.array(triples, dtype=np.int64)


def fit_pose(
    world: np.ndarray,
    image: np.ndarray,
    focal: tuple[float, float] = (1.0, 1.0),
    weights: np.ndarray | None = None,
    *,
    use_cv2: bool | None = None,
    max_iter: int = _LM_MAX_ITER,
) -> np.ndarray | None:
    """A pose from ``n >= 4`` points with no starting guess, or None.

    With cv2 (``use_cv2`` True, or None and cv2 importable): the start is
    ``cv2.solvePnP(..., SOLVEPNP_SQPNP)`` (globally optimal for its
    object-space error, ~20-40 us, planar or not); unweighted fits return it
    as it is, weighted ones refine it by `refine_pose` (cv2 has no weights).
    Without cv2: the P3P poses of `_FIT_TRIPLES` spread triples, the one of
    least truncated reprojection cost on all points, refined by
    `refine_pose`. ``image`` holds focal-scaled normalized coordinates.
    """
    n = world.shape[0]
    if n < 4:
        return None
    start: np.ndarray | None = None
    if use_cv2 is None or use_cv2:
        cv2 = _cv2()
        if cv2 is not None:
            start = _cv2_pose(cv2, world, image, focal, "SOLVEPNP_SQPNP")
        elif use_cv2:
            raise ImportError(
                "fit_pose(use_cv2=True) needs OpenCV: pip install scgp_robust[opencv]."
            )
        if start is not None and weights is None:
            return start
    if start is None:
        start = _p3p_start(world, image, focal)
        if start is None:
            return None
    out = refine_pose(start, world, image, focal, weights, max_iter)
    return out if np.all(np.isfinite(out)) else None


def _p3p_start(
    world: np.ndarray, image: np.ndarray, focal: tuple[float, float]
) -> np.ndarray | None:
    """The P3P pose of a few spread triples of least truncated reprojection cost, or None."""
    tri = _spread_triples(world, _FIT_TRIPLES)
    xn = image / np.asarray(focal)
    cand, _ = p3p(world[tri], xn[tri])
    if cand.shape[0] == 0:
        return None
    R = cand[:, :9].reshape(-1, 3, 3)
    Xc = np.einsum("kij,nj->kni", R, world) + cand[:, None, 9:12]
    z = Xc[..., 2]
    zs = np.where(z > 0, z, 1.0)
    ex = Xc[..., 0] * (focal[0] / zs) - image[:, 0]
    ey = Xc[..., 1] * (focal[1] / zs) - image[:, 1]
    r2 = np.where(z > 0, ex * ex + ey * ey, np.inf)
    # Truncated at a multiple of the best candidate's median: robust to the
    # few outliers a loop's inlier set holds.
    tau = max(float(np.min(np.median(r2, axis=1))), 1e-18) * 9.0
    cost = np.minimum(r2, tau).sum(axis=1)
    return cand[int(np.argmin(cost))]


def solve_pnp_iterative(
    world: np.ndarray,
    image: np.ndarray,
    focal: tuple[float, float],
    start: np.ndarray,
    *,
    use_cv2: bool | None = None,
) -> np.ndarray:
    """Levenberg-Marquardt of the reprojection error from ``start`` on all points given.

    ``cv2.solvePnP(..., useExtrinsicGuess=True, flags=SOLVEPNP_ITERATIVE)``
    when cv2 is used (what cv2's ``solvePnPRansac`` runs on its inliers),
    `refine_pose` otherwise; the start when the refinement fails.
    """
    cv2 = _cv2() if use_cv2 is None or use_cv2 else None
    if use_cv2 and cv2 is None:
        raise ImportError(
            "solve_pnp_iterative(use_cv2=True) needs OpenCV: pip install scgp_robust[opencv]."
        )
    if cv2 is not None and world.shape[0] >= 4:
        out = _cv2_pose(cv2, world, image, focal, "SOLVEPNP_ITERATIVE", start)
        if out is not None:
            return out
        return start
    out = refine_pose(start, world, image, focal)
    return out if np.all(np.isfinite(out)) else start


_CV2: Any = None


def _cv2() -> Any:
    """cv2 if importable (cached), else None."""
    global _CV2
    if _CV2 is None:
        try:
            import cv2
        except ImportError:  # pragma: no cover - depends on the install
            _CV2 = False
        else:
            _CV2 = cv2
    return _CV2 or None


def _cv2_pose(
    cv2: Any,
    world: np.ndarray,
    image: np.ndarray,
    focal: tuple[float, float],
    method: str,
    start: np.ndarray | None = None,
) -> np.ndarray | None:
    """``cv2.solvePnP`` with flag ``method`` for focal-scaled image points, or None.

    With ``start`` (a ``(12,)`` pose) the call uses it as the extrinsic guess.
    """
    # The loop makes dozens of fits per call, each ~50 us in cv2: the
    # Python around it is kept to a few cheap calls (a cached K, cv2's
    # Rodrigues, no copies of contiguous points).
    K = _K_CACHE.get(focal)
    if K is None:
        K = np.array([[focal[0], 0.0, 0.0], [0.0, focal[1], 0.0], [0.0, 0.0, 1.0]])
        if len(_K_CACHE) < 64:
            _K_CACHE[focal] = K
    extra: tuple[Any, ...] = ()
    if start is not None:
        rvec = cv2.Rodrigues(start[:9].reshape(3, 3))[0]
        extra = (rvec, start[9:12].reshape(3, 1).copy(), True)
    if not world.flags.c_contiguous:
        world = np.ascontiguousarray(world)
    if not image.flags.c_contiguous:
        image = np.ascontiguousarray(image)
    try:
        ok, rvec, tvec = cv2.solvePnP(world, image, K, None, *extra, flags=getattr(cv2, method))
    except cv2.error:
        return None
    if not ok:
        return None
    out = np.empty(12)
    out[:9] = cv2.Rodrigues(rvec)[0].ravel()
    out[9:] = tvec.ravel()
    return out if math.isfinite(float(out.sum())) else None


_K_CACHE: dict[tuple[float, float], np.ndarray] = {}


# ------------------------------------------------------ the loop's kernels
class PosePoints:
    """Working-frame 3-D/2-D correspondences: ``data = [X, Y, Z, fx x_n, fy y_n]``, ``(N, 5)``.

    ``cols`` is the transpose, so that one gather ``cols[:, idx]`` gives every
    coordinate of a batch of samples; ``wh`` the homogeneous world points
    ``(4, N)`` (``wh32`` and the image points ``img32`` ``(2, N)`` in float32
    for the hypothesis-by-point products); ``world`` and ``image`` contiguous
    ``(N, 3)`` / ``(N, 2)`` rows for the fits. Same constructor as `_kernels2d._Points`
    (the loop builds subsets with ``type(pts)(data[mask])``).

    ``fits`` and ``residuals`` memoize `_pnp_fit` (by the inlier indices and
    weights) and `_pnp_sq` (by the pose's bytes) on these points: the loop
    refits the same inlier set again and again (`_refit_reselect` stops on a
    set it has just fitted, and `_local_optimize`'s first fit is that set
    again), about half of its fits per call at 500 points / 70 % outliers.
    Both are deterministic, so a hit returns exactly what the call would.
    A container lives for one call of the loop; `_MEMO_BYTES` bounds its memos.
    """

    __slots__ = (
        "data", "n", "cols", "wh", "wh32", "img32", "world", "image", "fits", "residuals",
        "memo_bytes",
    )

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self.n = n = data.shape[0]
        self.cols = np.ascontiguousarray(data.T)
        # Contiguous (N, 3) / (N, 2) copies: a fit's masked rows are then
        # contiguous for cv2 without a further copy.
        self.world = np.ascontiguousarray(data[:, 0:3])
        self.image = np.ascontiguousarray(data[:, 3:5])
        wh = np.ones((4, n))
        wh[0:3] = self.cols[0:3]
        self.wh = wh
        self.wh32 = wh.astype(_F32)
        self.img32 = self.cols[3:5].astype(_F32)
        self.fits: dict[bytes, np.ndarray | None] = {}
        self.residuals: dict[bytes, np.ndarray] = {}
        self.memo_bytes = 0


def _pnp_minimal(
    c: np.ndarray,
    focal: tuple[float, float],
    solver: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] = p3p,
) -> np.ndarray:
    """P3P poses ``(K, 12)`` of samples ``c`` (``(5, M, 3)``: X, Y, Z, fx x_n, fy y_n planes).

    ``solver`` has `p3p`'s contract (the compiled one when the adapter has it).
    """
    # Contiguous (M, 3, k) copies: the solver's many small operations run
    # several times faster on them than on the gathered planes' views.
    world = np.ascontiguousarray(np.moveaxis(c[0:3], 0, -1))
    xn = np.ascontiguousarray(np.moveaxis(c[3:5], 0, -1) * (1.0 / np.asarray(focal)))
    return solver(world, xn)[0]


def _pnp_score_sq(P: np.ndarray, pts: PosePoints, focal: tuple[float, float]) -> np.ndarray:
    """Squared reprojection errors ``(K, S)`` of poses ``P`` in float32 pixels; inf behind."""
    K = P.shape[0]
    M = np.empty((K, 3, 4), dtype=_F32)
    M[:, :, 0:3] = P[:, :9].reshape(K, 3, 3)
    M[:, :, 3] = P[:, 9:12]
    M[:, 0] *= _F32(focal[0])
    M[:, 1] *= _F32(focal[1])
    q = (M.reshape(3 * K, 4) @ pts.wh32).reshape(K, 3, pts.n)
    w = q[:, 2]
    e = q[:, 0:2]
    with np.errstate(divide="ignore", invalid="ignore"):
        e *= np.reciprocal(w)[:, None]
    e -= pts.img32
    r = np.einsum("kan,kan->kn", e, e)
    r[~(w > 0)] = np.inf
    return r


def _pnp_prefilter(
    P: np.ndarray,
    pts: PosePoints,
    t2: float,
    rng: np.random.Generator,
    first: bool,
    focal: tuple[float, float],
) -> np.ndarray:
    """The poses worth scoring on every point: preemptive verification on a random subset.

    Each pose's inliers among `_PREEMPT_POINTS` random points are counted;
    those with at least half the best count (and one inlier) are kept. At
    10 % inliers a correct pose holds about 13 of 128 points and a pose of
    a contaminated sample one or two, so the correct ones survive while the
    hypothesis-by-point work of a round shrinks many times (Nistér's
    preemptive RANSAC, 2003, with a count instead of a fixed budget). The
    count is taken in two stages: poses with no inlier among the first
    `_PREEMPT_FIRST` points are dropped before the rest are scored (most
    wrong poses have none). The subset is shared by the round, so at 10 %
    inliers it holds no inlier at all, and drops every correct pose of
    the round, with probability 0.9⁶⁴ = 0.1 % (with 32 points, 3 %: 2 of 30
    scenes at 90 % outliers failed in `benchmarks/pnp.py`).
    """
    if first:
        return P  # the first round shows the chance level: every pose scored
    return _two_stage_prefilter(
        P, pts.n, t2, rng, lambda H, idx: _pnp_score_sq(H, _subset32(pts, idx), focal),
        _PREEMPT_POINTS, _PREEMPT_FIRST,
    )


def _subset32(pts: PosePoints, idx: np.ndarray) -> PosePoints:
    """The float32 rows of the points ``idx`` (all `_pnp_score_sq` reads)."""
    small = PosePoints.__new__(PosePoints)
    small.n = idx.shape[0]
    small.wh32 = pts.wh32[:, idx]
    small.img32 = pts.img32[:, idx]
    return small


def _pnp_sq(p: np.ndarray, pts: PosePoints, focal: tuple[float, float]) -> np.ndarray:
    """Squared reprojection errors ``(N,)`` of one pose in pixels, float64; inf behind.

    `pose_residuals_sq` on the container's coordinate rows (contiguous planes:
    a few fused row operations instead of ``(N, 3)`` column arithmetic),
    memoized in ``pts.residuals`` (a copy is returned: callers may own it).
    """
    key = p.tobytes()
    hit = pts.residuals.get(key)
    if hit is not None:
        return hit.copy()
    M = np.empty((3, 4))
    M[:, 0:3] = p[:9].reshape(3, 3)
    M[:, 3] = p[9:12]
    M[0] *= focal[0]
    M[1] *= focal[1]
    q = M @ pts.wh  # (3, N): [fx X, fy Y, Z] in the camera
    z = q[2]
    e = q[0:2]
    e /= z
    e -= pts.cols[3:5]
    e *= e
    r2 = e[0]
    r2 += e[1]
    r2[~(z > 0)] = np.inf
    if pts.memo_bytes + r2.nbytes <= _MEMO_BYTES:
        pts.residuals[key] = r2.copy()
        pts.memo_bytes += r2.nbytes
    return r2


# Bytes each `PosePoints` may hold in its memos (keys and residual
# vectors): a call makes 30-200 fits, so at 500 points the memos take
# well under 1 MB; on 10⁵ points they stop growing after some 80 entries
# (misses then only cost the work the memo saves).
_MEMO_BYTES = 64 << 20


def _pnp_fit(
    pts: PosePoints,
    mask: np.ndarray,
    w: np.ndarray | None = None,
    *,
    focal: tuple[float, float],
    use_cv2: bool | None,
) -> np.ndarray | None:
    """The loop's refit of the points ``mask`` (boolean or indices), weighted by ``w``, or None.

    Memoized in ``pts.fits`` by the indices (in their order) and weights, so
    the same inlier set is solved once per call (a copy is returned).
    """
    # Boolean indexing of (N, k) rows costs ~8x a take on the indices.
    idx = np.flatnonzero(mask) if mask.dtype == bool else mask
    if idx.shape[0] < 4:
        return None
    key = idx.astype(np.int64, copy=False).tobytes()
    if w is not None:
        key += b"w" + np.asarray(w, dtype=np.float64).tobytes()
    if key in pts.fits:
        hit = pts.fits[key]
        return None if hit is None else hit.copy()
    out = _pnp_fit_uncached(pts, idx, w, focal=focal, use_cv2=use_cv2)
    if pts.memo_bytes + len(key) <= _MEMO_BYTES:
        pts.fits[key] = None if out is None else out.copy()
        pts.memo_bytes += len(key)
    return out


def _pnp_fit_uncached(
    pts: PosePoints,
    idx: np.ndarray,
    w: np.ndarray | None,
    *,
    focal: tuple[float, float],
    use_cv2: bool | None,
) -> np.ndarray | None:
    """`_pnp_fit` without its memo, on the inlier indices ``idx``."""
    world, image = pts.world.take(idx, axis=0), pts.image.take(idx, axis=0)
    cv2 = _cv2() if use_cv2 is not False else None
    if cv2 is not None:
        if w is None:
            # The loop's unweighted refits (dozens per call): straight to cv2.
            return _cv2_pose(cv2, world, image, focal, "SOLVEPNP_SQPNP")
        # The polish's weighted steps start where `fit_pose` would, from the
        # unweighted SQPnP of the same points, taken from the memo: the
        # polish's domain rarely changes between its steps, its weights do.
        start = _pnp_fit(pts, idx, None, focal=focal, use_cv2=use_cv2)
        if start is not None:
            out = refine_pose(start, world, image, focal, w, _POLISH_LM_ITER)
            return out if np.all(np.isfinite(out)) else None
        # SQPnP failed: `fit_pose` falls back to its own P3P start.
    # Weighted fits are the polish's reweighted steps, each a small move from
    # the last: a few iterations suffice.
    return fit_pose(
        world,
        image,
        focal,
        w,
        use_cv2=use_cv2,
        max_iter=_LM_MAX_ITER if w is None else _POLISH_LM_ITER,
    )


def _pnp_frame(
    data: np.ndarray, sums: np.ndarray, threshold: float
) -> tuple[tuple[Any, ...], float] | None:
    """Working frame of a pose problem: the world centred and scaled to unit RMS spread.

    The image is left as it is (focal-scaled normalized coordinates, so the
    threshold stays in pixels). A pose ``(R, t')`` there is ``(R, t'/s - R c)``
    in the world (`_pnp_to_world`). None when every world point coincides.
    """
    n = data.shape[0]
    c = sums[0:3] * (1.0 / n)
    data[:, 0:3] -= c
    rms = math.sqrt(float(np.einsum("ij,ij->", data[:, 0:3], data[:, 0:3])) / n)
    if not rms > 0:
        return None
    data[:, 0:3] *= 1.0 / rms
    return (c, 1.0 / rms), threshold


def _pnp_to_world(p: np.ndarray, frame: tuple[Any, ...]) -> np.ndarray | None:
    c, s = frame
    R = p[:9].reshape(3, 3)
    t = p[9:12] * (1.0 / s) - R @ c
    out = np.concatenate([p[:9], t])
    return out if np.all(np.isfinite(out)) else None


def pnp_lean_model(
    focal: tuple[float, float] = (1.0, 1.0),
    *,
    use_cv2: bool | None = None,
    p3p_solver: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
) -> _LeanModel:
    """The engine loop's model of the absolute pose of a camera with focal lengths ``focal``.

    ``use_cv2``: refit with ``cv2.solvePnP`` (True), with `fit_pose`'s own
    start and Levenberg-Marquardt (False), or cv2 when importable (None).
    ``p3p_solver``: the minimal solver, with `p3p`'s contract (None: `p3p`;
    the adapter passes the compiled one, `scgp_robust._native_loop.p3p_kernel`,
    which this layer does not import).
    """
    f = (float(focal[0]), float(focal[1]))
    fit: Callable[..., np.ndarray | None] = partial(_pnp_fit, focal=f, use_cv2=use_cv2)
    return _LeanModel(
        "pnp",
        3,
        partial(_pnp_minimal, focal=f, solver=p3p if p3p_solver is None else p3p_solver),
        partial(_pnp_score_sq, focal=f),
        partial(_pnp_sq, focal=f),
        fit,
        _unit_alg_scale,
        _pnp_to_world,
        min_fit=4,
        points=PosePoints,
        frame=_pnp_frame,
        schedule=PNP_SCHEDULE,
        prefilter=partial(_pnp_prefilter, focal=f),
        solutions=4,
    )


#: Samples of the first round and of each later one (see `engine_fast.DEFAULT_SCHEDULE`).
#: A first round of 48 ends the sampling at 50 % inliers (RANSAC's bound
#: asks 35), where 32 needed a second round and its local optimization.
PNP_SCHEDULE: dict[str, int] = {"first": 48, "stage": 32}
