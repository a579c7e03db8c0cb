"""2-D affine maps and 4-dof similarities between two images, ``dst = A [src; 1]``."""

from __future__ import annotations

import numpy as np

from . import _projective as pj
from .base import GeometricModel

__all__ = ["Affine2D", "PartialAffine2D"]


class _AffineBase(GeometricModel):
    """Shared parts: data layout, forward residual, refinement by refitting."""

    paired = True
    max_solutions = 1

    @property
    def n_columns(self) -> int:
        """Correspondences ``(x, y, x', y')``: 4 columns."""
        return 4

    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Forward (reprojection) error ``||dst - A [src; 1]||`` in pixels.

        The same error ``cv2.estimateAffine2D`` and
        ``cv2.estimateAffinePartial2D`` threshold with ``ransacReprojThreshold``.

        Parameters
        ----------
        params : ndarray of shape (M, 6) or (6,)
        data : ndarray of shape (N, 4)

        Returns
        -------
        ndarray of shape (M, N), or (N,) for 1-D ``params``
        """
        p, single = pj.as_param_batch(params, 6)
        src, dst = pj.split_pairs(data)
        A = p.reshape(-1, 2, 3)
        out = np.empty((A.shape[0], src.shape[0]))
        step = max(1, pj.CHUNK_ELEMENTS // max(1, src.shape[0]))
        for i in range(0, A.shape[0], step):
            out[i : i + step] = pj.affine_residuals(A[i : i + step], src, dst)
        return out[0] if single else out

    def refine(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Least-squares refit on the inliers, kept only if it lowers the cost.

        The forward error is linear in the parameters, so the least-squares
        fit already is the Levenberg-Marquardt optimum.

        Parameters
        ----------
        params : ndarray of shape (6,)
        data : ndarray of shape (n, 4)

        Returns
        -------
        ndarray of shape (6,)
        """
        params = np.asarray(params, dtype=np.float64).reshape(6)
        new = self.fit(data)
        if new is None:
            return params
        r0 = self.residuals(params, data)
        r1 = self.residuals(new, data)
        return new if float(r1 @ r1) < float(r0 @ r0) else params


class Affine2D(_AffineBase):
    """Full 6-dof affine map ``dst = A @ [src, 1]`` (cv2.estimateAffine2D's model).

    Parameters are the row-major 2x3 ``A`` (``P = 6``). Data are
    ``np.hstack([src, dst])`` of shape ``(N, 4)``.

    Parameters
    ----------
    degeneracy_tol : float
        Smallest accepted area of the sample triangle in either image after
        Hartley normalization (unit-free; 1e-2 rejects triples whose third
        point lies within about 1 % of the spread from the line through the
        other two, and coincident points).
    """

    name = "affine"
    min_samples = 3

    def __init__(self, degeneracy_tol: float = 1e-2) -> None:
        self.degeneracy_tol = pj.check_tol(degeneracy_tol)

    def __repr__(self) -> str:
        return f"Affine2D(degeneracy_tol={self.degeneracy_tol!r})"

    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag 3-point samples whose source points are collinear or coincident.

        The destination is not tested: a singular map sends every triangle
        to a flat one (or a point) and is still determined by the sample.

        Parameters
        ----------
        samples : ndarray of shape (M, 3, 4)

        Returns
        -------
        ndarray of shape (M,), bool
        """
        samples = np.asarray(samples, dtype=np.float64)
        src, dst = pj.split_pairs(samples)
        tri = np.array([[0, 1, 2]])
        src_n, _, ok_s = pj.hartley_normalize(src)
        a_s = np.abs(pj.triangle_areas(src_n, tri)[..., 0])
        return ~ok_s | (a_s < self.degeneracy_tol)

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Exact affine maps of a batch of 3-point samples.

        With edge vectors ``E_s = [s1 - s0, s2 - s0]`` and ``E_d`` likewise,
        the linear part is ``L = E_d adj(E_s) / det(E_s)`` and the
        translation ``t = d0 - L s0``; working on differences keeps large
        coordinates accurate without a general solver.

        Parameters
        ----------
        samples : ndarray of shape (M, 3, 4)

        Returns
        -------
        ndarray of shape (K, 6)
        """
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 3 or samples.shape[1:] != (3, 4):
            raise ValueError(f"samples must have shape (M, 3, 4), got {samples.shape}.")
        samples = samples[~self.is_degenerate(samples)]
        src, dst = pj.split_pairs(samples)
        Es = np.swapaxes(src[:, 1:] - src[:, :1], 1, 2)  # (K, 2, 2), columns = edges
        Ed = np.swapaxes(dst[:, 1:] - dst[:, :1], 1, 2)
        det = Es[:, 0, 0] * Es[:, 1, 1] - Es[:, 0, 1] * Es[:, 1, 0]
        adj = np.empty_like(Es)
        adj[:, 0, 0] = Es[:, 1, 1]
        adj[:, 1, 1] = Es[:, 0, 0]
        adj[:, 0, 1] = -Es[:, 0, 1]
        adj[:, 1, 0] = -Es[:, 1, 0]
        L = (Ed @ adj) / det[:, None, None]
        t = dst[:, 0] - np.einsum("kij,kj->ki", L, src[:, 0])
        A = np.concatenate([L, t[:, :, None]], axis=2).reshape(-1, 6)
        return A[np.all(np.isfinite(A), axis=1)]

    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted least squares ``min sum_i w_i ||dst_i - A [src_i; 1]||^2``.

        Solved in centred coordinates: ``L = C_ds C_ss^-1``, ``t = d̄ - L s̄``
        with weighted means and scatter matrices.

        Parameters
        ----------
        data : ndarray of shape (n, 4)
        weights : ndarray of shape (n,), optional

        Returns
        -------
        ndarray of shape (6,) or None
            None with fewer than 3 positively weighted points or when the
            points are collinear or coincident in either image.
        """
        data = np.asarray(data, dtype=np.float64)
        self.validate_data(data)
        w = pj.check_weights(weights, data.shape[0])
        sel = w > 0
        if np.count_nonzero(sel) < 3:
            return None
        src, dst = pj.split_pairs(data[sel])
        w = w[sel]
        ms = np.average(src, axis=0, weights=w)
        md = np.average(dst, axis=0, weights=w)
        cs = src - ms
        cd = dst - md
        Css = (cs * w[:, None]).T @ cs
        Cds = (cd * w[:, None]).T @ cs
        if _flat(Css) or _flat((cd * w[:, None]).T @ cd):
            return None
        L = np.linalg.solve(Css.T, Cds.T).T
        t = md - L @ ms
        A = np.concatenate([L, t[:, None]], axis=1).reshape(6)
        return A if np.all(np.isfinite(A)) else None


class PartialAffine2D(_AffineBase):
    """4-dof similarity (rotation, uniform scale, translation), cv2.estimateAffinePartial2D's model.

    Written in complex numbers as ``dst = a * src + b``; stored as its 2x3
    matrix ``[[Re a, -Im a, Re b], [Im a, Re a, Im b]]`` row-major
    (``P = 6``). Reflections are not part of the model. Registered as
    ``"partial_affine"`` and ``"similarity"``.
    """

    name = "partial_affine"
    min_samples = 2

    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag 2-point samples whose points coincide in either image.

        Two points carry no intrinsic scale, so coincidence is judged at the
        rounding level of the coordinates: ``|p1 - p0| <= 1e-9 max(|p0|, |p1|)``.

        Parameters
        ----------
        samples : ndarray of shape (M, 2, 4)

        Returns
        -------
        ndarray of shape (M,), bool
        """
        samples = np.asarray(samples, dtype=np.float64)
        src, dst = pj.split_pairs(samples)

        def close(p: np.ndarray) -> np.ndarray:
            d = np.linalg.norm(p[:, 1] - p[:, 0], axis=-1)
            mag = np.abs(p).max(axis=(1, 2))
            return d <= 1e-9 * mag + 1e-300

        return close(src) | close(dst)

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Exact similarities of a batch of 2-point samples: ``a = Δd / Δs``, ``b = d0 - a s0``.

        Parameters
        ----------
        samples : ndarray of shape (M, 2, 4)

        Returns
        -------
        ndarray of shape (K, 6)
        """
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 3 or samples.shape[1:] != (2, 4):
            raise ValueError(f"samples must have shape (M, 2, 4), got {samples.shape}.")
        samples = samples[~self.is_degenerate(samples)]
        s = samples[..., 0] + 1j * samples[..., 1]
        d = samples[..., 2] + 1j * samples[..., 3]
        a = (d[:, 1] - d[:, 0]) / (s[:, 1] - s[:, 0])
        b = d[:, 0] - a * s[:, 0]
        A = _similarity_matrix(a, b)
        return A[np.all(np.isfinite(A), axis=1)]

    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted least-squares similarity (Umeyama without reflection).

        In complex form the least-squares solution is closed:
        ``a = sum w conj(s̃) d̃ / sum w |s̃|^2`` on centred points, ``b = d̄ - a s̄``;
        a complex scale is a rotation times a positive scale, so no
        reflection can appear.

        Parameters
        ----------
        data : ndarray of shape (n, 4)
        weights : ndarray of shape (n,), optional

        Returns
        -------
        ndarray of shape (6,) or None
            None with fewer than 2 positively weighted points or when all
            of them coincide in either image.
        """
        data = np.asarray(data, dtype=np.float64)
        self.validate_data(data)
        w = pj.check_weights(weights, data.shape[0])
        sel = w > 0
        if np.count_nonzero(sel) < 2:
            return None
        data, w = data[sel], w[sel]
        s = data[:, 0] + 1j * data[:, 1]
        d = data[:, 2] + 1j * data[:, 3]
        wn = w / w.sum()
        ms = wn @ s
        md = wn @ d
        cs = s - ms
        cd = d - md
        ss = float(wn @ (cs.real**2 + cs.imag**2))
        dd = float(wn @ (cd.real**2 + cd.imag**2))
        mag_s = float(np.abs(data[:, :2]).max())
        mag_d = float(np.abs(data[:, 2:]).max())
        # All points coincident (to rounding) in either image: no scale.
        if ss <= (1e-9 * mag_s) ** 2 + 1e-300 or dd <= (1e-9 * mag_d) ** 2 + 1e-300:
            return None
        a = (wn @ (np.conj(cs) * cd)) / ss
        b = md - a * ms
        A = _similarity_matrix(np.atleast_1d(a), np.atleast_1d(b))[0]
        return A if np.all(np.isfinite(A)) else None


def _similarity_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-major 2x3 matrices of ``z -> a z + b`` for complex arrays ``a, b``: ``(K, 6)``."""
    return np.stack([a.real, -a.imag, b.real, a.imag, a.real, b.imag], axis=-1)


def _flat(C: np.ndarray, tol: float = 1e-6) -> bool:
    """True when a 2x2 scatter matrix is (numerically) of rank < 2: collinear points."""
    ev = np.linalg.eigvalsh(C)
    return not ev[1] > 0 or np.sqrt(max(ev[0], 0.0) / ev[1]) < tol
