"""The engine's correspondence loop for the calibrated pose and the 3-D maps.

`fit_pose_correspondences` runs `scgp_robust.engine_fast`'s loop (SCGP
seeding from the hypothesis-by-point affinity, RANSAC's confidence bound,
LO, MSAC-type comparison, Tukey polish, widened final LO) on models whose
points are not two 2-D images: the absolute pose of a camera (3-D world
points and their images, `scgp_robust.models.pnp`) and the 3-D affine map
and translation (`scgp_robust.models.affine3d`). Each model brings its own
working frame and point container (`_LeanModel.frame`, `.points`); the
loop itself is the one every 2-D model runs, so an improvement there
reaches these models too.

Layering: the engine layer; it knows the models, nothing of the adapters'
calling conventions.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .engine_fast import (
    CorrespondenceFit,
    _lean_scgp,
    _LoopStats,
    _OneBlasThread,
    _seeded_rng,
)
from .models._kernels2d import _LeanModel

__all__ = ["fit_pose_correspondences"]


def fit_pose_correspondences(
    lm: _LeanModel,
    src: np.ndarray,
    dst: np.ndarray,
    *,
    threshold: float,
    max_iters: int,
    confidence: float,
    random_state: Any = 0,
    diagnostics: bool = False,
) -> CorrespondenceFit:
    """Fit ``lm`` to correspondences ``src -> dst`` with the engine's loop.

    Parameters
    ----------
    lm : _LeanModel
        A model with its own working frame, e.g.
        `scgp_robust.models.pnp.pnp_lean_model` (``src`` world points
        ``(N, 3)``, ``dst`` focal-scaled normalized image points ``(N, 2)``)
        or `scgp_robust.models.affine3d.AFFINE_3D` (``(N, 3)`` both).
    src, dst : ndarray
        Validated, finite float arrays with one row per correspondence
        (never written).
    threshold : float
        Positive inlier threshold in the residual's units (pixels for the
        pose, destination units for the 3-D maps).
    max_iters : int
        Upper bound (>= 1) on the minimal samples drawn.
    confidence : float
        In (0, 1]: RANSAC's stopping bound.
    random_state : int, numpy Generator or None, default=0
    diagnostics : bool, default=False
        Also compute SCGP's point indicator and the ambiguity.

    Returns
    -------
    CorrespondenceFit
        ``params`` is the model in the caller's frame (the pose as the flat
        ``(12,)`` ``[R, t]``; the 3-D affine map ``(3, 4)``; the translation
        ``(3,)``), or None.
    """
    n = src.shape[0]
    data = np.empty((n, src.shape[1] + dst.shape[1]))
    data[:, : src.shape[1]] = src
    data[:, src.shape[1] :] = dst
    if n < lm.min_samples:
        return CorrespondenceFit(None, np.zeros(n, dtype=bool))
    sums = data.sum(axis=0)
    if not math.isfinite(float(sums.sum())):
        raise ValueError("src and dst must be finite (their sums overflow).")
    rng = _seeded_rng(random_state)
    stats = _LoopStats() if diagnostics else None
    with _OneBlasThread(), np.errstate(all="ignore"):
        params, mask = _lean_scgp(
            lm,
            data,
            sums,
            threshold,
            max_iters,
            float(confidence),
            None,
            rng,
            False,
            stats=stats,
        )
    if stats is None:
        return CorrespondenceFit(params, mask)
    return CorrespondenceFit(params, mask, stats.indicator, stats.ambiguity, stats.n_samples)
