"""Fundamental matrix of two uncalibrated views, ``dst^T F src = 0``."""

from __future__ import annotations

import math

import numpy as np

from . import _projective as pj
from . import _sampson_lm as slm
from .base import GeometricModel

__all__ = ["FundamentalMatrix"]

class FundamentalMatrix(GeometricModel):
    """Fundamental matrix ``F`` with ``[dst, 1] F [src, 1]^T = 0``.

    Parameters are the row-major 3x3 ``F`` (``P = 9``) with unit Frobenius
    norm, rank 2, and the sign that makes its largest-magnitude entry
    positive. Data are ``np.hstack([src, dst])`` of shape ``(N, 4)``.

    Parameters
    ----------
    method : {"7point", "8point"}
        Minimal solver: the 7-point algorithm (``min_samples = 7``, up to 3
        solutions per sample) or the linear 8-point algorithm
        (``min_samples = 8``, one solution).
    degeneracy_tol : float
        Unit-free tolerance (Hartley-normalized coordinates, mean distance
        sqrt(2) from the centroid) of the sample degeneracy test, see
        ``is_degenerate``.

    Notes
    -----
    The residual is the Sampson distance in pixels,
    ``|x'^T F x| / sqrt((Fx)_1^2 + (Fx)_2^2 + (F^T x')_1^2 + (F^T x')_2^2)``:
    the first-order estimate of how far (jointly, in both images) a
    correspondence must move to satisfy the epipolar constraint. It is the
    square root of the Sampson squared error, so a threshold is in pixels
    like the one of ``cv2.findFundamentalMat``.

    It is covariant with a common scale of the two images (scaling both by
    ``s`` scales every residual by ``s``; a capped residual is
    ``_projective.residual_cap``, relative to the data too). Being a joint
    displacement in both images, it is not covariant with a scale of one
    image alone: give both images the same units.
    """

    name = "fundamental"
    paired = True

    def __init__(self, method: str = "7point", degeneracy_tol: float = 1e-2) -> None:
        if method not in ("7point", "8point"):
            raise ValueError(f"method must be '7point' or '8point', got {method!r}.")
        self.method = method
        self.degeneracy_tol = pj.check_tol(degeneracy_tol)

    @property
    def min_samples(self) -> int:  # type: ignore[override]
        """7 for the 7-point solver, 8 for the 8-point solver."""
        return 7 if self.method == "7point" else 8

    @property
    def max_solutions(self) -> int:  # type: ignore[override]
        """3 real roots of the 7-point cubic at most; 1 for the 8-point solver."""
        return 3 if self.method == "7point" else 1

    @property
    def n_columns(self) -> int:
        """Correspondences ``(x, y, x', y')``: 4 columns."""
        return 4

    def __repr__(self) -> str:
        return f"FundamentalMatrix(method={self.method!r}, degeneracy_tol={self.degeneracy_tol!r})"

    # ------------------------------------------------------------------ samples
    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag samples that cannot determine ``F`` (cheap tests only).

        After Hartley normalization of each image, a sample is degenerate
        when two of its points lie closer than ``degeneracy_tol / 10`` in
        either image (several matches at one keypoint), or when four or more
        points lie within ``degeneracy_tol`` of one line in *both* images
        (points on a 3-D line: they give only three independent epipolar
        constraints, so the system loses rank). Dominant-plane degeneracy
        (five or more points related by one homography) is not tested.

        Parameters
        ----------
        samples : ndarray of shape (M, m, 4)

        Returns
        -------
        ndarray of shape (M,), bool
        """
        samples = np.asarray(samples, dtype=np.float64)
        src, dst = pj.split_pairs(samples)
        src_n, _, ok_s = pj.hartley_normalize(src)
        dst_n, _, ok_d = pj.hartley_normalize(dst)
        m = samples.shape[1]
        i, j = np.triu_indices(m, 1)
        tol = self.degeneracy_tol

        def line_dists(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            e = p[:, j] - p[:, i]  # (M, pairs, 2)
            length = np.linalg.norm(e, axis=-1)
            r = p[:, None, :, :] - p[:, i][:, :, None, :]  # (M, pairs, m, 2)
            cross = np.abs(e[..., None, 0] * r[..., 1] - e[..., None, 1] * r[..., 0])
            safe = np.where(length > 0, length, 1.0)
            return length, cross / safe[..., None]

        len_s, dist_s = line_dists(src_n)
        len_d, dist_d = line_dists(dst_n)
        coincident = (len_s < 0.1 * tol).any(axis=1) | (len_d < 0.1 * tol).any(axis=1)
        on_line = (dist_s < tol) & (dist_d < tol)
        on_3d_line = (np.count_nonzero(on_line, axis=2) >= 4).any(axis=1)
        return ~ok_s | ~ok_d | coincident | on_3d_line

    def is_degenerate_set(self, data: np.ndarray) -> bool:
        """Whether a whole set of correspondences lies on one 3-D line (it determines no F).

        The set-level form of `is_degenerate`'s line test, for an inlier set
        of any size: in *both* images the RMS distance of the points from
        their best-fitting line is below ``degeneracy_tol`` times their RMS
        distance from the centroid (unit free). Points on one 3-D line, seen
        by two cameras, satisfy the epipolar constraint of a whole family of
        matrices; a fit to them is arbitrary however small the noise. Sets
        of fewer than ``min_samples`` points are degenerate too.

        Parameters
        ----------
        data : ndarray of shape (N, 4)

        Returns
        -------
        bool
        """
        data = np.asarray(data, dtype=np.float64)
        if data.shape[0] < self.min_samples:
            return True
        src, dst = pj.split_pairs(data)
        return lies_on_one_line(src, dst, self.degeneracy_tol)

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Fundamental matrices of a batch of minimal samples.

        7-point: the 2-D null space ``{F1, F2}`` of the normalized ``7 x 9``
        system (batched SVD), then the real roots of the cubic
        ``det(lam F1 + mu F2) = 0``. The cubic is sampled at four values of
        ``t`` along a direction chosen per sample so that its leading
        coefficient is the largest of four candidates (no root at infinity),
        and its roots are the eigenvalues of a batch of 3x3 companion
        matrices. 8-point: the null vector of the normalized ``8 x 9``
        system, projected to rank 2.

        Parameters
        ----------
        samples : ndarray of shape (M, 7, 4) or (M, 8, 4)

        Returns
        -------
        ndarray of shape (K, 9)
            ``K <= 3 M`` (7-point) or ``K <= M`` (8-point); degenerate
            samples and complex roots give no row. Solutions of one sample
            are consecutive, samples in order.
        """
        samples = np.asarray(samples, dtype=np.float64)
        m = self.min_samples
        if samples.ndim != 3 or samples.shape[1:] != (m, 4):
            raise ValueError(f"samples must have shape (M, {m}, 4), got {samples.shape}.")
        samples = samples[~self.is_degenerate(samples)]
        if samples.shape[0] == 0:
            return np.empty((0, 9))
        src, dst = pj.split_pairs(samples)
        src_n, Ts, _ = pj.hartley_normalize(src)
        dst_n, Td, _ = pj.hartley_normalize(dst)
        A = pj.fundamental_rows(src_n, dst_n)
        if self.method == "8point":
            V, _ = pj.null_vectors(A, 1)
            Fn = V[:, 0].reshape(-1, 3, 3)
            Tsr, Tdr = Ts, Td
        else:
            V, _ = pj.null_vectors(A, 2)
            Fn, owner = seven_point_roots(V[:, 0], V[:, 1])
            Fn = Fn.reshape(-1, 3, 3)
            Tsr, Tdr = Ts[owner], Td[owner]
        # Rank 2 is enforced on the normalized F (the closest rank-2 matrix
        # in pixel units would weigh entries of wildly different scales);
        # the similarity transforms then preserve the rank.
        Fn = _rank2(Fn)
        F = np.swapaxes(Tdr, 1, 2) @ Fn @ Tsr
        F = _finish(F)
        return F[np.all(np.isfinite(F), axis=1)]

    # ---------------------------------------------------------------- fitting
    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted normalized 8-point fit on ``n >= 8`` correspondences, rank 2.

        Minimizes ``sum_i w_i (x_i'^T F x_i)^2`` over unit ``F`` in weighted
        Hartley-normalized coordinates (SVD of the weighted ``n x 9``
        system), then projects to rank 2 (closest in Frobenius norm).

        Parameters
        ----------
        data : ndarray of shape (n, 4)
        weights : ndarray of shape (n,), optional

        Returns
        -------
        ndarray of shape (9,) or None
            None with fewer than 8 positively weighted points, coincident
            points in either image, or a null space of dimension > 1.
        """
        data = np.asarray(data, dtype=np.float64)
        self.validate_data(data)
        w = pj.check_weights(weights, data.shape[0])
        sel = w > 0
        if np.count_nonzero(sel) < 8:
            return None
        data, w = data[sel], w[sel]
        src, dst = pj.split_pairs(data)
        src_n, Ts, ok_s = pj.hartley_normalize(src, w)
        dst_n, Td, ok_d = pj.hartley_normalize(dst, w)
        if not (ok_s and ok_d):
            return None
        A = pj.fundamental_rows(src_n, dst_n) * np.sqrt(w)[:, None]
        V, s = pj.null_vectors(A, 1)
        if s[-2] <= 1e-10 * s[0]:
            return None
        F = Td.T @ _rank2(V[0].reshape(1, 3, 3))[0] @ Ts
        F = _finish(F[None])[0]
        return F if np.all(np.isfinite(F)) else None

    # -------------------------------------------------------------- residuals
    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Sampson distance of every correspondence to every ``F``, in pixels.

        ``|x'^T F x| / sqrt(l1^2 + l2^2 + l1'^2 + l2'^2)`` with ``l = F x``
        and ``l' = F^T x'``. A zero denominator (the point is an epipole of
        ``F``) gives 0 when ``x'^T F x = 0`` and ``_projective.residual_cap``
        of the data otherwise, as do non-finite ``F`` and overflow.

        Parameters
        ----------
        params : ndarray of shape (M, 9) or (9,)
        data : ndarray of shape (N, 4)

        Returns
        -------
        ndarray of shape (M, N), or (N,) for 1-D ``params``
        """
        p, single = pj.as_param_batch(params, 9)
        src, dst = pj.split_pairs(data)
        finite = np.all(np.isfinite(p), axis=1)
        F = np.where(finite[:, None], p, 0.0).reshape(-1, 3, 3)
        # Scale-free residual, but a huge or tiny F could over/underflow the
        # squares: bring every row to unit norm first.
        nrm = np.sqrt(np.einsum("mij,mij->m", F, F))
        F = F / np.where(nrm > 0, nrm, 1.0)[:, None, None]
        N = src.shape[0]
        xs = np.empty((3, N))
        xs[:2] = src.T
        xs[2] = 1.0
        xd = np.empty((3, N))
        xd[:2] = dst.T
        xd[2] = 1.0
        out = np.empty((F.shape[0], N))
        cap = pj.residual_cap(src, dst)
        step = max(1, pj.CHUNK_ELEMENTS // max(1, N))
        for i in range(0, F.shape[0], step):
            Fc = F[i : i + step]
            k = Fc.shape[0]
            l = (Fc.reshape(3 * k, 3) @ xs).reshape(k, 3, N)  # epipolar lines in dst
            lt = (np.swapaxes(Fc, 1, 2).reshape(3 * k, 3) @ xd).reshape(k, 3, N)
            # Overflow (coordinates beyond ~1e150) gives inf/NaN, capped below.
            with np.errstate(over="ignore", invalid="ignore"):
                e = l[:, 0] * dst[:, 0] + l[:, 1] * dst[:, 1] + l[:, 2]
                den = l[:, 0] ** 2 + l[:, 1] ** 2 + lt[:, 0] ** 2 + lt[:, 1] ** 2
                pos = den > 0
                r = np.abs(e)
                np.divide(r, np.sqrt(den), out=r, where=pos)
            r[~pos & (e != 0)] = cap
            np.fmin(r, cap, out=r)
            out[i : i + step] = r
        out[~finite] = cap
        return out[0] if single else out

    def refine(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Levenberg-Marquardt polish of the Sampson error on the inliers.

        ``F`` is parametrized by its 9 entries and projected to rank 2 inside
        the cost, so every evaluated matrix is a valid fundamental matrix;
        the result is kept only if it lowers the cost.

        Parameters
        ----------
        params : ndarray of shape (9,)
        data : ndarray of shape (n, 4)

        Returns
        -------
        ndarray of shape (9,)
        """
        from scipy.optimize import least_squares

        params = np.asarray(params, dtype=np.float64).reshape(9)
        data = np.asarray(data, dtype=np.float64)
        if data.shape[0] < 9 or not np.all(np.isfinite(params)):
            return params
        norms = pj.pair_normalizations(data)
        if norms is None:
            return params
        # Work on the normalized F = Td^-T F Ts^-1 so that all entries have
        # comparable magnitude (LM's finite differences need it).
        Ts, Td, Tsi, Tdi = norms

        def to_F(x: np.ndarray) -> np.ndarray:
            return _finish((Td.T @ _rank2(x.reshape(1, 3, 3))[0] @ Ts)[None])[0]

        def fun(x: np.ndarray) -> np.ndarray:
            return self.residuals(to_F(x), data)

        Fn = Tdi.T @ params.reshape(3, 3) @ Tsi
        x0 = (Fn / np.linalg.norm(Fn)).ravel()
        r0 = self.residuals(params, data)
        cost0 = float(r0 @ r0)
        try:
            sol = least_squares(fun, x0, method="lm", max_nfev=200)
        except (ValueError, np.linalg.LinAlgError):
            return params
        F = to_F(sol.x)
        r1 = self.residuals(F, data)
        cost1 = float(r1 @ r1)
        return F if np.isfinite(cost1) and cost1 < cost0 else params


def seven_point_roots(F1: np.ndarray, F2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rank-deficient members of the pencils ``λ F1 + μ F2`` (the 7-point cubic).

    ``det(λ F1 + μ F2) = k3 λ³ + k2 λ² μ + k1 λ μ² + k0 μ³`` comes from four
    determinants (at ``(λ, μ) = (1, 0), (0, 1), (1, ±1)``) and is
    dehomogenized on the side of its larger end coefficient (``t F1 + F2``
    when ``|k3| >= |k0|``, else ``F1 + t F2``), so that no root sits at
    infinity; its real roots are the eigenvalues of the companion matrices
    (a batched eigenvalue call is cheaper than a closed form's masked array
    operations). A complex pair whose imaginary part is at rounding level (a
    double root) counts as two real roots.

    Parameters
    ----------
    F1, F2 : ndarray of shape (M, 9)
        Row-major bases of the pencils.

    Returns
    -------
    F : ndarray of shape (K, 9)
        Up to three solutions per pencil, consecutive, pencils in order.
    owner : int ndarray of shape (K,)
        Index of the pencil each solution belongs to.
    """
    D = pj.det3(np.stack([F1, F2, F1 + F2, F1 - F2], axis=1).reshape(-1, 4, 3, 3))  # (M, 4)
    k3 = D[:, 0]
    k0 = D[:, 1]
    s = D[:, 2] - k3 - k0  # k2 + k1
    dm = D[:, 3] - k3 + k0  # k1 - k2
    c = np.stack([k0, 0.5 * (s + dm), 0.5 * (s - dm), k3], axis=1)  # increasing powers of t
    flip = np.abs(k0) > np.abs(k3)
    if flip.any():
        c[flip] = c[flip, ::-1]
    lead = c[:, 3]
    ok = np.abs(lead) > 1e-14 * np.abs(c).max(axis=1)
    comp = np.zeros((c.shape[0], 3, 3))
    comp[:, 0, :] = c[:, 2::-1] / -np.where(ok, lead, 1.0)[:, None]
    comp[:, 1, 0] = 1.0
    comp[:, 2, 1] = 1.0
    roots = np.linalg.eigvals(comp)
    t = roots.real
    # Double roots come out with imaginary parts ~sqrt(eps); keep them.
    valid = (np.abs(roots.imag) <= 1e-7 * np.maximum(1.0, np.abs(t))) & ok[:, None]
    owner, which = np.nonzero(valid)
    if owner.shape[0] == 0:
        return np.empty((0, 9)), owner
    tt = t[owner, which][:, None]
    fo = flip[owner][:, None]
    return np.where(fo, 1.0, tt) * F1[owner] + np.where(fo, tt, 1.0) * F2[owner], owner


def _off_line(p: np.ndarray) -> float:
    """RMS distance of the points ``p`` (N, 2) from their best line, over their RMS radius.

    ``sqrt(λ_min / (λ_min + λ_max))`` of their 2x2 covariance, in closed
    form (``λ_min = det / λ_max``, free of cancellation): the adapters run
    it on every fundamental matrix's inliers. 0 for coincident points (no
    spread: no line to be off).
    """
    c = p - p.mean(axis=0)
    sxx, sxy, syy = (c.T @ c).ravel()[[0, 1, 3]].tolist()
    trace = sxx + syy
    if not trace > 0:
        return 0.0
    big = 0.5 * trace + math.hypot(0.5 * (sxx - syy), sxy)
    small = max(sxx * syy - sxy * sxy, 0.0) / big
    return math.sqrt(small / trace)


def lies_on_one_line(src: np.ndarray, dst: np.ndarray, tol: float = 1e-2) -> bool:
    """Whether correspondences lie near one line in both images (one 3-D line: no unique F).

    See `FundamentalMatrix.is_degenerate_set`; this is its test without the
    model object, for the adapters' per-call check.
    """
    return _off_line(src) < tol and _off_line(dst) < tol


class _Rank2Manifold:
    """``F = U diag(1, s, 0) Vᵀ`` (Bartoli and Sturm's orthonormal representation).

    A rotation increment of ``U`` (3) and of ``V`` (3), both on the right,
    and a step of the singular-value ratio ``s`` (1): the 7 degrees of
    freedom of a rank-2 matrix up to scale.
    """

    dim = 7

    def matrix(self, state: tuple[np.ndarray, float, np.ndarray]) -> np.ndarray:
        U, s, Vt = state
        return (U * np.array([1.0, s, 0.0])) @ Vt

    def tangent(self, state: tuple[np.ndarray, float, np.ndarray]) -> None:
        return None

    def perturbed(
        self, state: tuple[np.ndarray, float, np.ndarray], tangent: None, j: int, eps: float
    ) -> np.ndarray:
        step = np.zeros(7)
        step[j] = eps
        return self.matrix(self.retract(state, tangent, step))

    def retract(
        self, state: tuple[np.ndarray, float, np.ndarray], tangent: None, step: np.ndarray
    ) -> tuple[np.ndarray, float, np.ndarray]:
        U, s, Vt = state
        return U @ slm.exp_so3(step[0:3]), s + float(step[6]), slm.exp_so3(step[3:6]).T @ Vt


def refine_fundamental(
    F: np.ndarray,
    x1: np.ndarray,
    x2: np.ndarray,
    c: float,
    *,
    iterations: int = 10,
    tol: float = 1e-7,
) -> np.ndarray | None:
    """Polish ``F`` on the rank-2 manifold: Levenberg-Marquardt on robust Sampson distances.

    The 8-point refit and its projection to rank 2 are not the
    maximum-likelihood F, and a reweighted 8-point step (the polish of the
    maps) does not even lower the robust Sampson cost reliably: on kusvod2's
    `graff` its first step raised the cost and was refused. Here ``F`` is
    parametrized minimally (`_Rank2Manifold`) and the sum of Tukey's
    biweight of the Sampson distances (zero at ``c``) is minimized by
    reweighted Levenberg-Marquardt, as `models.essential.refine_essential`
    does on the essential manifold; the matches the first run fits only
    because each pulls F there (`_sampson_lm.pulled`) take no part in a
    second. Only the matches within ``2 c`` of ``F`` take part at all.

    Parameters
    ----------
    F : ndarray of shape (9,) or (3, 3)
        The starting F (rank 2 or near it), on ``x2ᵀ F x1 = 0``.
    x1, x2 : ndarray of shape (N, 2)
        Corresponding points; best in a normalized frame (the Jacobian's
        differences of F assume entries of comparable size).
    c : float
        Width of the biweight, in the units of the points.
    iterations : int, default=10
        Gauss-Newton systems at most, per run.
    tol : float, default=1e-7
        A run ends at the first step that lowers the cost by less than this
        share of it.

    Returns
    -------
    ndarray of shape (9,) or None
        A unit-norm, rank-2 F (row-major); None when ``F`` is not finite or
        its rank is below 2.
    """
    F = np.asarray(F, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(F)):
        return None
    U, sv, Vt = np.linalg.svd(F)
    if not sv[1] > 1e-12 * sv[0]:
        return None
    # Proper rotations: the third column of U (row of Vᵀ) meets the zero
    # singular value, so its sign leaves F unchanged.
    if np.linalg.det(U) < 0:
        U[:, 2] = -U[:, 2]
    if np.linalg.det(Vt) < 0:
        Vt[2] = -Vt[2]
    h1 = slm.homogeneous_rows(np.asarray(x1, dtype=np.float64))
    h2 = slm.homogeneous_rows(np.asarray(x2, dtype=np.float64))
    manifold = _Rank2Manifold()
    state = (U, float(sv[1] / sv[0]), Vt)
    r = slm.sampson_batch(manifold.matrix(state)[None], h1, h2)[0]
    near = np.abs(r) <= 2.0 * c  # the points that can matter during the polish
    state = slm.polish(manifold, state, h1[:, near], h2[:, near], c, iterations, tol=tol)
    out = manifold.matrix(state).reshape(9)
    return out / np.linalg.norm(out)


def _rank2(F: np.ndarray) -> np.ndarray:
    """Closest rank-2 matrices (Frobenius norm) of ``(K, 3, 3)``; non-finite rows stay NaN."""
    if F.shape[0] == 0:
        return F
    good = np.all(np.isfinite(F), axis=(1, 2))
    Fg = np.where(good[:, None, None], F, np.eye(3))
    u, s, vh = np.linalg.svd(Fg)
    s[:, 2] = 0.0
    return np.where(good[:, None, None], (u * s[:, None, :]) @ vh, np.nan)


def _finish(F: np.ndarray) -> np.ndarray:
    """Unit Frobenius norm and sign (largest entry positive): ``(K, 3, 3) -> (K, 9)``."""
    if F.shape[0] == 0:
        return np.empty((0, 9))
    flat = F.reshape(-1, 9)
    nrm = np.linalg.norm(flat, axis=1)
    idx = np.argmax(np.abs(flat), axis=1)
    sign = np.sign(np.take_along_axis(flat, idx[:, None], axis=1))[:, 0]
    sign = np.where(sign == 0, 1.0, sign)
    with np.errstate(divide="ignore", invalid="ignore"):
        return flat * (sign / nrm)[:, None]
