"""`fit_model`: SCGP of any `GeometricModel`, through the engine's one loop.

There is one SCGP loop, `scgp_robust.engine_fast._lean_scgp`; every entry
point runs it (`SCGPEstimator` for every model, `scgp_robust.skimage.ransac`,
the plane seeds of `scgp_robust.plane_fit`, the OpenCV and Open3D
adapters, the command line). This module is its entry for a
`GeometricModel`: the model's working-frame pieces (`GeometricModel.lean_model`:
batched minimal solver, squared residuals of all hypotheses on all points in
one call, weighted closed-form or LAPACK fit, the working frame) go into
the loop, which

1. draws rounds of minimal samples (progressively along ``sample_scores``
   first, uniformly afterwards, a share guided by SCGP's point indicator);
2. scores every hypothesis against every point of the spectral set (a
   seeded subsample beyond ``max_spectral_points``), removes the chance
   level of consistency and takes the dominant singular pair of the
   strongest hypotheses' affinity: SCGP's selection seeds a refit;
3. refits and reselects that seed and the round's strongest hypothesis,
   grows each new best by local optimization (LO-RANSAC), and compares
   candidates by a truncated-quadratic (MSAC) consensus;
4. goes on until RANSAC's confidence bound on the best inlier share is
   met or ``n_hypotheses`` samples gave hypotheses;
5. ends with the least-squares fit of the winner's inliers (reselected to
   a fixed point) and the model's own ``refine``.

`estimate_threshold` gives a threshold from the data when none is known.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from numbers import Integral
from typing import Any

import numpy as np

from ._threads import _MAX_THREADS, pairwise_threads, thread_pool
from ._validation import NoModelFoundError, make_rng
from .affinity import _THREAD_MIN_ENTRIES, DEFAULT_MEMORY_BUDGET, KERNELS
from .engine_fast import LoopOptions, _lean_scgp, _LoopStats, _OneBlasThread, _seeded_rng
from .hypotheses import draw_hypotheses
from .models.base import GeometricModel

__all__ = [
    "EngineResult",
    "fit_model",
    "estimate_threshold",
    "DEFAULT_CONFIDENCE",
    "DEFAULT_MAX_SPECTRAL_POINTS",
]

#: Points kept for the spectral step; the rest are classified by residual.
DEFAULT_MAX_SPECTRAL_POINTS = 4000
#: RANSAC's stopping confidence of `fit_model`: sampling stops once, with
#: this probability, one drawn sample lies entirely in the best inlier set.
DEFAULT_CONFIDENCE = 0.99
# Thresholds below this share of the largest coordinate are near its rounding
# level: the inliers are then taken by the model's residuals in data units.
_ROUNDING = 1e-6


@dataclass(frozen=True)
class EngineResult:
    """What `fit_model` found.

    Attributes
    ----------
    params : ndarray of shape (P,)
        The refit model.
    inlier_mask : ndarray of shape (N,), bool
        Points within the residual threshold of ``params`` (or the spectral
        selection when refinement is off).
    inlier_scores : ndarray of shape (N,)
        SCGP's continuous point indicator (the last spectral pass's column
        indicator, over every point), scaled so its largest value is 1.
    ambiguity : float
        Second over first singular value of the last pass's affinity, in [0, 1].
    n_hypotheses : int
        Minimal samples that gave a hypothesis, over all rounds.
    score : float
        Kernel consensus of ``params``: the sum over all points of the kernel
        of their residuals.
    n_rounds : int
        Spectral passes run.
    """

    params: np.ndarray
    inlier_mask: np.ndarray
    inlier_scores: np.ndarray
    ambiguity: float
    n_hypotheses: int
    score: float
    n_rounds: int


# Bytes per entry of a block of a model's own residuals: its float64
# residuals, their squares and the float32 copy.
_BLOCK_BYTES = 24


def _in_blocks(
    score_sq: Callable[[np.ndarray, Any], np.ndarray], memory_budget: int
) -> Callable[[np.ndarray, Any], np.ndarray]:
    """``score_sq`` of a model's own residuals, in row blocks within ``memory_budget``.

    Large batches (as `scgp_robust.affinity.build_affinity`) run their blocks
    in `scgp_robust._threads.pairwise_threads` threads, which follow an
    estimator's ``n_jobs``: a model's Python residuals are the costly step
    of its loop. The blocks do not depend on the thread count, so neither
    does the result.
    """

    def blocked(H: np.ndarray, pts: Any) -> np.ndarray:
        n_hyp, n = H.shape[0], pts.n
        large = n_hyp * n >= _THREAD_MIN_ENTRIES
        per_row = max(1, _BLOCK_BYTES * n * (_MAX_THREADS if large else 1))
        block = int(max(1, min(n_hyp, memory_budget // per_row)))
        if large:
            block = max(1, min(block, -(-n_hyp // 16)))  # several blocks per thread
        if block >= n_hyp:
            return score_sq(H, pts)
        out = np.empty((n_hyp, n), dtype=np.float32)

        def fill(start: int) -> None:
            out[start : start + block] = score_sq(H[start : start + block], pts)

        starts = range(0, n_hyp, block)
        n_threads = pairwise_threads() if large else 1
        if n_threads > 1:
            list(thread_pool(n_threads).map(fill, starts))
        else:
            for start in starts:
                fill(start)
        return out

    return blocked


def _check_options(kernel: object, discretization: object, dc_offset: object) -> None:
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, got {kernel!r}.")
    if not (
        discretization in ("optimal", "fast")
        or (isinstance(discretization, Integral) and not isinstance(discretization, bool)
            and discretization >= 1)
    ):
        raise ValueError(
            f"discretization must be 'optimal', 'fast' or a positive int, got {discretization!r}."
        )
    if dc_offset not in (True, False, None, "median", "mean"):
        raise ValueError(f"dc_offset must be True, False, 'median' or 'mean', got {dc_offset!r}.")


def fit_model(
    model: GeometricModel,
    data: np.ndarray,
    *,
    residual_threshold: float,
    n_hypotheses: int = 200,
    kernel: str = "gaussian",
    discretization: str | int = "optimal",
    dc_offset: str | bool = "median",
    refine: bool = True,
    resample_rounds: int = 2,
    sample_scores: np.ndarray | None = None,
    max_spectral_points: int = DEFAULT_MAX_SPECTRAL_POINTS,
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
    random_state: object = None,
    confidence: float = DEFAULT_CONFIDENCE,
    stop_share: float | None = None,
) -> EngineResult:
    """Fit ``model`` to ``data`` with SCGP (the engine's one loop).

    Parameters
    ----------
    model : GeometricModel
    data : ndarray of shape (N, k)
        Validated, finite float64 data (paired models: ``hstack([src, dst])``);
        never written.
    residual_threshold : float
        Inlier threshold in data units; also sets the kernel width.
    n_hypotheses : int
        Hypothesis budget: at most this many minimal samples that give a
        hypothesis are drawn; fewer once RANSAC's bound for ``confidence``
        is met.
    kernel : {"gaussian", "binary", "quadratic"}
        See `scgp_robust.affinity.kernel_values`.
    discretization : {"optimal", "fast"} or int
        How each pass's singular pair becomes SCGP's selection (see
        `scgp_robust.spectral.scgp_rectangular`).
    dc_offset : {"median", "mean", True, False}
        Removal of the chance level of consistency; see
        `scgp_robust.affinity.chance_level`.
    refine : bool
        True: the selection seeds refits, reselection by residual and local
        optimization, and the answer is the least-squares fit of its own
        inliers, polished by the model's ``refine``. False: the paper's
        SCGP, the fit of the spectral selection, which is the inlier set.
    resample_rounds : int
        0: a single spectral pass over all ``n_hypotheses`` (the paper's
        setting, no stopping rule). Otherwise rounds follow the confidence
        bound (the first of 16 samples, then as the bound asks), a quarter of
        each round's samples guided by SCGP's point indicator.
    sample_scores : ndarray of shape (N,), optional
        Quality of each point (higher is better), e.g. match scores: turns
        on progressive sampling in the first round.
    max_spectral_points : int
        Size of the seeded subsample used for the spectral step.
    memory_budget : int
        Bytes of one block of the indicator over the points outside the
        spectral subsample.
    random_state : None, int or numpy Generator
    confidence : float
        In (0, 1]: RANSAC's stopping confidence (1: draw all ``n_hypotheses``).
    stop_share : float, optional
        Also stop after a round whose best model holds this share of the
        spectral points above chance (`engine_fast.LoopOptions.stop_share`):
        for a caller that verifies the model with its own RANSAC.

    Returns
    -------
    EngineResult

    Raises
    ------
    ValueError
        For fewer points than a minimal sample, or an unknown option.
    NoModelFoundError
        When no non-degenerate sample exists or no model has enough inliers.
    """
    n_points = data.shape[0]
    m = model.min_samples
    if n_points < m:
        raise ValueError(f"{model.name} model needs at least {m} points, got {n_points}.")
    _check_options(kernel, discretization, dc_offset)
    budget = int(n_hypotheses)
    if budget < 1:
        raise ValueError(f"n_hypotheses must be a positive int, got {n_hypotheses!r}.")
    if not 0.0 < float(confidence) <= 1.0:
        raise ValueError(f"confidence must be in (0, 1], got {confidence!r}.")
    t = float(residual_threshold)
    rng = _seeded_rng(random_state)
    lm = model.lean_model(data.shape[1])
    if lm.name.startswith("generic:"):
        lm = dataclasses.replace(lm, score_sq=_in_blocks(lm.score_sq, int(memory_budget)))
    # The loop's private float64 copy (the working frame is made in place).
    work = np.array(data, dtype=np.float64, order="C")
    sums = work.sum(axis=0)
    single = int(resample_rounds) <= 0
    options = LoopOptions(
        max_spectral_points=int(max_spectral_points),
        kernel=kernel,
        dc_offset=dc_offset,
        discretization=discretization if isinstance(discretization, str) else int(discretization),
        refine=bool(refine),
        max_rounds=1 if single else None,
        schedule={"first": budget, "stage": budget} if single else None,
        memory_budget=int(memory_budget),
        stop_share=None if stop_share is None else float(stop_share),
        # The paper's single pass: the spectral step sees every hypothesis.
        **({"spectral_rows": budget} if single else {}),
    )
    scores = None if sample_scores is None else np.asarray(sample_scores, dtype=np.float64)
    stats = _LoopStats()
    # One BLAS thread: the loop's products are small (at most 96 hypotheses),
    # and on a busy machine waking BLAS threads for them costs milliseconds.
    with _OneBlasThread(), np.errstate(all="ignore"):
        params, mask = _lean_scgp(
            lm, work, sums, t, budget, float(confidence), scores, rng, False,
            stats=stats, options=options,
        )
    if params is None:
        if stats.n_samples == 0:
            raise NoModelFoundError(
                f"no non-degenerate minimal sample of {m} points was found for the "
                f"{model.name} model; the data may be degenerate (e.g. all points "
                "identical or collinear)."
            )
        raise NoModelFoundError(
            f"no {model.name} model has at least {m} inliers within the residual threshold "
            f"{t:g}; consider a larger threshold."
        )
    if t < _ROUNDING * float(np.abs(data).max()):
        # A threshold at the rounding level of the coordinates: the working
        # frame's residuals cannot resolve it, the model's own can.
        mask = np.asarray(model.residuals(params, data)) <= t
        if np.count_nonzero(mask) < m:
            raise NoModelFoundError(
                f"no {model.name} model has at least {m} inliers within the residual "
                f"threshold {t:g}; consider a larger threshold."
            )
    indicator = stats.indicator if stats.indicator is not None else np.zeros(n_points)
    return EngineResult(
        params=np.asarray(params, dtype=np.float64).reshape(-1),
        inlier_mask=mask,
        inlier_scores=indicator,
        ambiguity=float(stats.ambiguity),
        n_hypotheses=int(stats.n_samples),
        score=float(stats.score) if math.isfinite(stats.score) else 0.0,
        n_rounds=int(stats.n_rounds),
    )


def estimate_threshold(
    model: GeometricModel,
    data: np.ndarray,
    *,
    n_hypotheses: int = 200,
    random_state: object = None,
) -> float:
    """Estimate a residual threshold from the data by least median of squares.

    The threshold is ``2.5 σ`` with Rousseeuw's LMedS scale
    ``σ = 1.4826 (1 + 5 / (N - p)) sqrt(min_i median_j r_ij²)`` over random
    minimal-sample hypotheses ``i``. It assumes more than half of the points
    are inliers; give an explicit threshold when they are not.

    Parameters
    ----------
    model : GeometricModel
    data : ndarray of shape (N, k)
    n_hypotheses : int
        Hypotheses tried.
    random_state : None, int or numpy Generator

    Returns
    -------
    float
        A positive threshold in data units.

    Raises
    ------
    NoModelFoundError
        When no non-degenerate minimal sample exists.
    """
    rng = make_rng(random_state)
    n_points = data.shape[0]
    if n_points > DEFAULT_MAX_SPECTRAL_POINTS:
        data = data[rng.choice(n_points, size=DEFAULT_MAX_SPECTRAL_POINTS, replace=False)]
    hyp = draw_hypotheses(model, data, n_hypotheses, rng)
    if hyp.shape[0] == 0:
        raise NoModelFoundError(
            f"no non-degenerate minimal sample was found for the {model.name} model, "
            "so no residual threshold could be estimated."
        )
    med = min(
        float(np.min(np.median(model.residuals(hyp[i : i + 256], data) ** 2, axis=1)))
        for i in range(0, hyp.shape[0], 256)
    )
    dof = max(1, data.shape[0] - model.min_samples)
    sigma = 1.4826 * (1.0 + 5.0 / dof) * np.sqrt(med)
    spread = float(np.max(np.ptp(data, axis=0)))
    # Exact data (over half the points fit exactly) still needs a positive threshold.
    floor = 1e-9 * max(spread, np.finfo(float).tiny)
    return float(max(2.5 * sigma, floor))
