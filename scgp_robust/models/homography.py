"""Planar homography between two images, ``dst ~ H src``."""

from __future__ import annotations

import numpy as np

from . import _projective as pj
from .base import GeometricModel

__all__ = ["Homography"]

# The four triangles of a 4-point sample; cv2's homography checkSubset uses
# the same set for its orientation test.
_TRIPLES4 = np.array([[0, 1, 2], [1, 2, 3], [0, 2, 3], [0, 1, 3]])


class Homography(GeometricModel):
    """Planar projective transformation ``dst ~ H @ [src, 1]``.

    Parameters are the row-major 3x3 ``H`` (``P = 9``), scaled so that
    ``H[2, 2] = 1``; where ``|H[2, 2]|`` is at rounding level relative to
    ``||H||`` (the origin maps to infinity) the matrix has unit Frobenius
    norm instead. Data are ``np.hstack([src, dst])`` of shape ``(N, 4)``.

    Parameters
    ----------
    residual : {"symmetric", "reprojection"}
        ``"symmetric"`` (default): symmetric transfer error
        ``sqrt((||dst - H src||^2 + ||J (src - H^-1 dst)||^2) / 2)`` in
        destination pixels, where ``J`` is the Jacobian of ``H`` at ``src``:
        the backward error is measured in the source image and carried into
        destination pixels by ``H``'s local linear map, so both terms (and
        the threshold) are in one unit whatever the relative scale of the
        two images. For inliers it is about the forward error (the two
        terms agree to first order); it differs for outliers and also
        rejects destinations that map behind the source camera.
        ``"reprojection"``: cv2's forward error ``||dst - H src||`` (what
        ``cv2.findHomography`` thresholds with ``ransacReprojThreshold``).
    degeneracy_tol : float
        Smallest accepted triangle area among any three of the four sample
        points, measured after Hartley normalization of each image (mean
        distance sqrt(2) from the centroid), so the test is invariant to the
        units. 1e-2 rejects triples whose third point lies within about 1 %
        of the spread from the line through the other two, which also
        catches several matches sharing one keypoint.
    allow_reflection : bool
        The orientation test requires the four triangles of a sample to keep
        (or, when True, all to flip) their orientation between the images.
        Mixed flips are impossible for a plane seen from the front by both
        cameras. True (default) matches cv2, which accepts mirrored images.

    Notes
    -----
    Residuals scale with the destination image and nothing else: scaling
    ``src`` by ``a`` and ``dst`` by ``b`` (``H`` conjugated accordingly)
    multiplies every residual by ``b``, so a threshold scaled by ``b``
    selects the same inliers; every tolerance of the solvers is relative
    (Hartley normalization of each image).

    Points mapped onto or beyond the line at infinity get the finite
    residual ``_projective.residual_cap(src, dst)`` (1e12 times the largest
    coordinate magnitude of ``data``), never inf or NaN. Since ``H`` is only
    defined up to a sign, "beyond" means on the other side of the
    hypothesis's line at infinity than the majority of the points in
    ``data``.
    """

    name = "homography"
    min_samples = 4
    max_solutions = 1
    paired = True

    def __init__(
        self,
        residual: str = "symmetric",
        degeneracy_tol: float = 1e-2,
        allow_reflection: bool = True,
    ) -> None:
        if residual not in ("symmetric", "reprojection"):
            raise ValueError(
                f"residual must be 'symmetric' or 'reprojection', got {residual!r}."
            )
        self.residual = residual
        self.degeneracy_tol = pj.check_tol(degeneracy_tol)
        self.allow_reflection = bool(allow_reflection)

    @property
    def n_columns(self) -> int:
        """Correspondences ``(x, y, x', y')``: 4 columns."""
        return 4

    def __repr__(self) -> str:
        return (
            f"Homography(residual={self.residual!r}, degeneracy_tol={self.degeneracy_tol!r}, "
            f"allow_reflection={self.allow_reflection!r})"
        )

    # ------------------------------------------------------------------ samples
    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag 4-point samples that cannot define a plausible homography.

        A sample is degenerate when, in either image, all points coincide or
        any triple is near-collinear (normalized triangle area below
        ``degeneracy_tol``), or when the orientations of the four triangles
        are not preserved consistently (see ``allow_reflection``).

        Parameters
        ----------
        samples : ndarray of shape (M, 4, 4)

        Returns
        -------
        ndarray of shape (M,), bool
        """
        samples = np.asarray(samples, dtype=np.float64)
        src, dst = pj.split_pairs(samples)
        src_n, _, ok_s = pj.hartley_normalize(src)
        dst_n, _, ok_d = pj.hartley_normalize(dst)
        a_s = pj.triangle_areas(src_n, _TRIPLES4)
        a_d = pj.triangle_areas(dst_n, _TRIPLES4)
        tol = self.degeneracy_tol
        flat = (np.abs(a_s) < tol).any(axis=-1) | (np.abs(a_d) < tol).any(axis=-1)
        flips = np.count_nonzero(a_s * a_d < 0, axis=-1)
        if self.allow_reflection:
            bad_orient = (flips != 0) & (flips != 4)
        else:
            bad_orient = flips != 0
        return ~ok_s | ~ok_d | flat | bad_orient

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Exact homographies of a batch of 4-point samples.

        Each image is Hartley-normalized per sample; the homography is then
        the closed-form solution of the 8x8 DLT system written through
        projective bases: ``P`` maps the canonical frame
        ``(e1, e2, e3, (1, 1, 1))`` onto the four source points, ``Q`` onto the
        destination points, and ``H = Q adj(P)``. This gives the same unique
        null vector as the 8x9 DLT (and needs no ``H[2,2] = 1`` assumption),
        with only 3x3 arithmetic.

        Parameters
        ----------
        samples : ndarray of shape (M, 4, 4)

        Returns
        -------
        ndarray of shape (K, 9)
            One row per non-degenerate sample, in sample order.
        """
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 3 or samples.shape[1:] != (4, 4):
            raise ValueError(f"samples must have shape (M, 4, 4), got {samples.shape}.")
        keep = ~self.is_degenerate(samples)
        samples = samples[keep]
        if samples.shape[0] == 0:
            return np.empty((0, 9))
        src, dst = pj.split_pairs(samples)
        src_n, Ts, _ = pj.hartley_normalize(src)
        dst_n, Td, _ = pj.hartley_normalize(dst)
        P = _basis(src_n)
        Q = _basis(dst_n)
        Hn = Q @ pj.adjugates(P)
        H = pj.inverse_normalization(Td) @ Hn @ Ts
        H = pj.normalize_homographies(H).reshape(-1, 9)
        return H[np.all(np.isfinite(H), axis=1)]

    # ---------------------------------------------------------------- fitting
    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted normalized DLT on ``n >= 4`` correspondences.

        Minimizes ``sum_i w_i ||A_i h||^2`` over unit ``h`` in Hartley-normalized
        coordinates (weighted centroid and scale), by SVD of the weighted
        ``2n x 9`` system.

        Parameters
        ----------
        data : ndarray of shape (n, 4)
        weights : ndarray of shape (n,), optional
            Non-negative; points with zero weight are ignored.

        Returns
        -------
        ndarray of shape (9,) or None
            None when fewer than 4 points have positive weight, when either
            image's points are (numerically) collinear or coincident, or
            when the DLT null space is not one-dimensional.
        """
        data = np.asarray(data, dtype=np.float64)
        self.validate_data(data)
        w = pj.check_weights(weights, data.shape[0])
        sel = w > 0
        if np.count_nonzero(sel) < 4:
            return None
        data, w = data[sel], w[sel]
        src, dst = pj.split_pairs(data)
        src_n, Ts, ok_s = pj.hartley_normalize(src, w)
        dst_n, Td, ok_d = pj.hartley_normalize(dst, w)
        if not (ok_s and ok_d) or _collinear(src_n, w) or _collinear(dst_n, w):
            return None
        A = pj.homography_dlt_rows(src_n, dst_n) * np.repeat(np.sqrt(w), 2)[:, None]
        V, s = pj.null_vectors(A, 1)
        if s[-2] <= 1e-10 * s[0]:
            return None
        Hn = V[0].reshape(3, 3)
        H = pj.inverse_normalization(Td) @ Hn @ Ts
        H = pj.normalize_homographies(H[None])[0].reshape(9)
        return H if np.all(np.isfinite(H)) else None

    # -------------------------------------------------------------- residuals
    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Transfer error of every correspondence under every homography, destination pixels.

        ``"symmetric"``: ``sqrt((||dst - H src||^2 + ||J (src - H^-1 dst)||^2) / 2)``
        with ``J`` the Jacobian of ``H`` at ``src`` (see
        `_projective.symmetric_squared_transfer`); ``"reprojection"``:
        ``||dst - H src||``. Points mapped
        onto or beyond the line at infinity (in either direction for the
        symmetric error), singular ``H`` for the symmetric error, and
        non-finite ``H`` get ``_projective.residual_cap(src, dst)``.

        Parameters
        ----------
        params : ndarray of shape (M, 9) or (9,)
        data : ndarray of shape (N, 4)

        Returns
        -------
        ndarray of shape (M, N), or (N,) for 1-D ``params``
        """
        p, single = pj.as_param_batch(params, 9)
        data = np.asarray(data, dtype=np.float64)
        src, dst = pj.split_pairs(data)
        H = p.reshape(-1, 3, 3)
        # Hypotheses with non-finite entries (failed solves) are kept out of
        # the arithmetic and scored as matching nothing.
        finite = np.all(np.isfinite(p), axis=1)
        if not finite.all():
            H = np.where(finite[:, None, None], H, np.eye(3))
        out = np.empty((H.shape[0], data.shape[0]))
        cap = pj.residual_cap(src, dst)
        symmetric = self.residual == "symmetric"
        Hb = pj.adjugates(H) if symmetric else None
        # Blocks of hypotheses sized so the temporaries stay in cache: the
        # work is a dozen elementwise passes, bound by memory traffic.
        step = max(1, pj.CHUNK_ELEMENTS // max(1, data.shape[0]))
        for i in range(0, H.shape[0], step):
            sl = slice(i, i + step)
            if symmetric:
                err = pj.symmetric_squared_transfer(H[sl], Hb[sl], src, dst)
            else:
                err = pj.squared_transfer(H[sl], src, dst)
            np.sqrt(err, out=err)
            # fmin, not minimum: NaN (behind / at infinity) becomes the cap too.
            np.fmin(err, cap, out=err)
            out[sl] = err
        out[~finite] = cap
        return out[0] if single else out

    def refine(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Levenberg-Marquardt polish of ``H`` on its inliers.

        Minimizes the sum of squared residuals of the configured kind
        (``scipy.optimize.least_squares(method="lm")`` for the symmetric
        error, a closed-form-Jacobian LM for the forward one), in
        Hartley-normalized parametrization with the largest entry held fixed
        (8 free parameters) and residuals in normalized destination units,
        so nothing depends on the units of either image. The result is kept
        only if it lowers the cost.

        Parameters
        ----------
        params : ndarray of shape (9,)
        data : ndarray of shape (n, 4)
            The inliers.

        Returns
        -------
        ndarray of shape (9,)
        """
        from scipy.optimize import least_squares

        params = np.asarray(params, dtype=np.float64).reshape(9)
        data = np.asarray(data, dtype=np.float64)
        if data.shape[0] < 5 or not np.all(np.isfinite(params)):
            return params
        norms = pj.pair_normalizations(data)
        if norms is None:
            return params
        Ts, Td, Tsi, Tdi = norms
        src, dst = pj.split_pairs(data)
        Hn = Td @ params.reshape(3, 3) @ Tsi
        Hn = Hn / np.linalg.norm(Hn)
        flat = Hn.reshape(9)
        k = int(np.argmax(np.abs(flat)))
        free = np.arange(9) != k
        fixed = flat[k]
        symmetric = self.residual == "symmetric"

        def to_H(x: np.ndarray) -> np.ndarray:
            f = np.empty(9)
            f[free] = x
            f[k] = fixed
            return Tdi @ f.reshape(3, 3) @ Ts

        # The symmetric residuals, in units of the normalized destination
        # (pixels times its Hartley scale): O(1) values whatever the units,
        # so the cap for points pushed to infinity is a plain ratio.
        unit = Td[0, 0]
        big = pj.LARGE_RESIDUAL_RATIO

        def fun(x: np.ndarray) -> np.ndarray:
            H = to_H(x)
            q = src @ H[:, :2].T + H[:, 2]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                fx = q[:, :2] / q[:, 2:3]
                r = fx - dst
                Hi = pj.adjugates(H)
                qb = dst @ Hi[:, :2].T + Hi[:, 2]
                eb = src - qb[:, :2] / qb[:, 2:3]
                # Backward error carried into destination units by the
                # Jacobian (A - H(src) h3^T) / w at src, as in `residuals`.
                rb = (eb @ H[:2, :2].T - fx * (eb @ H[2, :2])[:, None]) / q[:, 2:3]
                r = np.concatenate([r.ravel(), rb.ravel()]) * (np.sqrt(0.5) * unit)
            return np.nan_to_num(r, nan=big, posinf=big, neginf=-big)

        x0 = flat[free]
        if not symmetric:
            # The forward error has a cheap closed-form Jacobian: a small
            # hand-written LM beats scipy's finite differences by ~10x.
            x = _lm_forward(x0, k, fixed, src, dst, Ts, Td)
            if x is None:
                return params
            H = pj.normalize_homographies(to_H(x)[None])[0].reshape(9)
            return H if np.all(np.isfinite(H)) else params
        r0 = fun(x0)
        cost0 = float(r0 @ r0)
        try:
            sol = least_squares(fun, x0, method="lm", max_nfev=200)
        except (ValueError, np.linalg.LinAlgError):
            return params
        cost1 = float(sol.fun @ sol.fun)
        if not np.isfinite(cost1) or cost1 >= cost0:
            return params
        H = pj.normalize_homographies(to_H(sol.x)[None])[0].reshape(9)
        return H if np.all(np.isfinite(H)) else params


def _lm_forward(
    x0: np.ndarray,
    k: int,
    fixed: float,
    src: np.ndarray,
    dst: np.ndarray,
    Ts: np.ndarray,
    Td: np.ndarray,
    max_iter: int = 20,
) -> np.ndarray | None:
    """Levenberg-Marquardt on the forward error in normalized coordinates.

    ``Hn`` (entry ``k`` held at ``fixed``) maps normalized sources to
    normalized destinations; the normalized residual is the pixel residual
    times the destination scale, a constant, so both have the same minimizer.
    Returns the free entries, or None when the start is not improved.
    """
    s_n = np.c_[src, np.ones(len(src))] @ Ts.T  # (n, 3) normalized homogeneous
    d_n = dst * Td[0, 0] + Td[:2, 2]
    free = np.arange(9) != k

    def residual(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        h = np.empty(9)
        h[free] = x
        h[k] = fixed
        q = s_n @ h.reshape(3, 3).T
        w = q[:, 2]
        if np.any(np.abs(w) < 1e-12):
            return None
        iw = 1.0 / w
        u = q[:, 0] * iw
        v = q[:, 1] * iw
        return np.concatenate([u - d_n[:, 0], v - d_n[:, 1]]), np.c_[u, v], iw

    def jacobian(uv: np.ndarray, iw: np.ndarray) -> np.ndarray:
        n = s_n.shape[0]
        J = np.zeros((2 * n, 9))
        sw = s_n * iw[:, None]
        J[:n, 0:3] = sw
        J[n:, 3:6] = sw
        J[:n, 6:9] = -uv[:, :1] * sw
        J[n:, 6:9] = -uv[:, 1:] * sw
        return J[:, free]

    x = np.asarray(x0, dtype=np.float64).copy()
    cur = residual(x)
    if cur is None:
        return None
    r, uv, iw = cur
    cost = float(r @ r)
    cost0 = cost
    lam = 1e-3
    for _ in range(max_iter):
        J = jacobian(uv, iw)
        JtJ = J.T @ J
        g = J.T @ r
        improved = False
        for _ in range(10):
            A = JtJ + lam * np.diag(np.diag(JtJ) + 1e-12)
            try:
                step = np.linalg.solve(A, -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            nxt = residual(x + step)
            if nxt is not None:
                c = float(nxt[0] @ nxt[0])
                if np.isfinite(c) and c < cost:
                    x = x + step
                    r, uv, iw = nxt
                    rel = (cost - c) / max(cost, 1e-300)
                    cost = c
                    lam = max(lam * 0.3, 1e-12)
                    improved = True
                    break
            lam *= 10.0
        if not improved or rel < 1e-10:
            break
    return x if cost < cost0 else None


def _basis(pts: np.ndarray) -> np.ndarray:
    """Matrices ``P`` mapping ``e1, e2, e3, (1,1,1)`` to four points, ``(M, 4, 2) -> (M, 3, 3)``.

    ``P = B diag(lam)`` with ``B = [p0 p1 p2]`` and ``lam = adj(B) p3`` (the
    ``det(B)`` factor of ``B^-1`` is a harmless projective scale).
    """
    M = pts.shape[0]
    B = np.empty((M, 3, 3))
    B[:, :2, :] = np.swapaxes(pts[:, :3, :], 1, 2)
    B[:, 2, :] = 1.0
    p3 = np.empty((M, 3))
    p3[:, :2] = pts[:, 3]
    p3[:, 2] = 1.0
    lam = np.einsum("mij,mj->mi", pj.adjugates(B), p3)
    return B * lam[:, None, :]


def _collinear(pts_n: np.ndarray, w: np.ndarray, tol: float = 1e-6) -> bool:
    """True when weighted normalized points are (numerically) on one line.

    Uses the ratio of the principal axes of the weighted scatter matrix, so
    the test is independent of units.
    """
    c = np.average(pts_n, axis=0, weights=w)
    d = pts_n - c
    S = (d * w[:, None]).T @ d
    ev = np.linalg.eigvalsh(S)
    return not ev[1] > 0 or np.sqrt(max(ev[0], 0.0) / ev[1]) < tol
