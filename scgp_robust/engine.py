"""The one fitting loop every entry point runs.

``fit_model`` goes sample → affinity → spectral step → refit → reselect →
resample, for any `GeometricModel`, so that an improvement here reaches
every model, estimator and adapter at once:

1. draw hypotheses from minimal samples (progressively from the best
   points when quality scores are given);
2. score every hypothesis against every point of the spectral set (a
   seeded subsample when there are more than ``max_spectral_points``),
   remove the chance level of consistency, and run `scgp_rectangular`;
3. refit the model on the selected points, then reselect inliers by
   residual over *all* points and refit until the set stops changing;
4. draw further hypotheses guided by the point indicator and repeat, while
   the hypothesis budget lasts and the inlier set keeps changing;
5. return the candidate with the greatest kernel consensus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import NoModelFoundError, make_rng
from .affinity import (
    DEFAULT_MEMORY_BUDGET,
    build_affinity,
    chance_level,
    kernel_values,
    remove_chance_level,
)
from .hypotheses import draw_hypotheses
from .models.base import GeometricModel
from .spectral import scgp_rectangular

__all__ = ["EngineResult", "fit_model", "estimate_threshold", "DEFAULT_MAX_SPECTRAL_POINTS"]

#: Points kept for the spectral step; the rest are classified by residual.
DEFAULT_MAX_SPECTRAL_POINTS = 4000

# Share of the guided draw that stays uniform, so a wrong first pass can
# still be corrected by the next one.
_GUIDED_UNIFORM_SHARE = 0.1
# Hypotheses carrying this much of the left singular vector's energy are
# enough to extend the point indicator to points outside the spectral set.
_INDICATOR_ENERGY = 0.99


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
        SCGP's continuous point indicator, scaled so its largest value is 1.
    ambiguity : float
        Second over first singular value of the final affinity, in [0, 1].
    n_hypotheses : int
        Hypotheses scored in all rounds.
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


def _round_sizes(n_hypotheses: int, resample_rounds: int) -> list[int]:
    """Half the budget for the first pass, the rest in equal guided rounds."""
    if resample_rounds <= 0 or n_hypotheses < 4:
        return [n_hypotheses]
    first = (n_hypotheses + 1) // 2
    rest = n_hypotheses - first
    k = min(resample_rounds, rest)
    sizes = [first] + [rest // k + (1 if i < rest % k else 0) for i in range(k)]
    return [s for s in sizes if s > 0]


def _refit_and_reselect(
    model: GeometricModel,
    data: np.ndarray,
    params: np.ndarray,
    threshold: float,
    max_iter: int,
    polish: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Alternate 'inliers by residual' and 'least squares on inliers' to a fixed point."""
    mask = model.residuals(params, data) <= threshold
    for _ in range(max_iter):
        if np.count_nonzero(mask) < model.min_samples:
            break
        new = model.fit(data[mask])
        if new is None or not np.all(np.isfinite(new)):
            break
        new_mask = model.residuals(new, data) <= threshold
        if np.count_nonzero(new_mask) < np.count_nonzero(mask) // 2:
            break  # the refit ran away from its support: keep the last good model
        params = new
        if np.array_equal(new_mask, mask):
            break
        mask = new_mask
    if polish and np.count_nonzero(mask) >= model.min_samples:
        polished = model.refine(params, data[mask])
        if polished is not None and np.all(np.isfinite(polished)):
            polished_mask = model.residuals(polished, data) <= threshold
            if np.count_nonzero(polished_mask) >= np.count_nonzero(mask):
                params, mask = polished, polished_mask
    return params, mask


def _extend_indicator(
    model: GeometricModel,
    params: np.ndarray,
    row_indicator: np.ndarray,
    data: np.ndarray,
    threshold: float,
    kernel: str,
    chance: float,
    memory_budget: int,
) -> np.ndarray:
    """``v = Aᵀu`` over every point, using the hypotheses that carry ``u``'s energy."""
    u = row_indicator
    order = np.argsort(-np.abs(u), kind="stable")
    energy = np.cumsum(u[order] ** 2)
    total = energy[-1] if energy.size else 0.0
    if total <= 0:
        return np.zeros(data.shape[0])
    keep = order[: int(np.searchsorted(energy, _INDICATOR_ENERGY * total) + 1)]
    weights = u[keep].astype(np.float32)
    v = np.empty(data.shape[0])
    # Column blocks whose float32 affinity and its float64 residual
    # temporaries fit the budget: a (kept hypotheses x all points) matrix
    # would be 4 bytes per entry over every point (200 MB at 10⁶ points).
    step = int(max(1, memory_budget // (36 * max(1, keep.size))))
    for s in range(0, data.shape[0], step):
        A = build_affinity(
            model.residuals, params[keep], data[s : s + step], threshold, kernel,
            memory_budget=memory_budget,
        )
        A -= np.float32(chance)
        v[s : s + step] = weights @ A
    return v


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
    max_refine_iter: int = 20,
    resample_rounds: int = 2,
    sample_scores: np.ndarray | None = None,
    max_spectral_points: int = DEFAULT_MAX_SPECTRAL_POINTS,
    spectral_max_iter: int = 30,
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
    random_state: object = None,
    stop_on_agreement: bool = False,
) -> EngineResult:
    """Fit ``model`` to ``data`` with SCGP.

    Parameters
    ----------
    model : GeometricModel
    data : ndarray of shape (N, k)
        Validated, finite float64 data (paired models: ``hstack([src, dst])``).
    residual_threshold : float
        Inlier threshold in data units; also sets the kernel width.
    n_hypotheses : int
        Hypothesis budget over all rounds.
    kernel : {"gaussian", "binary", "quadratic"}
        See `scgp_robust.affinity.kernel_values`.
    discretization : {"optimal", "fast"} or int
        Passed to `scgp_rectangular`.
    dc_offset : {"median", "mean", True, False}
        Removal of the chance level of consistency; see
        `scgp_robust.affinity.chance_level`.
    refine : bool
        Reselect inliers by residual under the refit model and refit until
        the set stops changing, then polish with the model's ``refine``.
    max_refine_iter : int
        Bound on reselect/refit steps.
    resample_rounds : int
        Guided resampling rounds after the first pass (0: a single pass).
    sample_scores : ndarray of shape (N,), optional
        Quality of each point (higher is better), e.g. match scores: turns
        on progressive sampling in the first round.
    max_spectral_points : int
        Size of the seeded subsample used for the spectral step.
    spectral_max_iter : int
        Power-iteration bound (a few iterations already fix the ranking).
    memory_budget : int
        Bytes allowed for affinity temporaries.
    random_state : None, int or numpy Generator
    stop_on_agreement : bool
        Skip the resampling rounds when, after a pass, the spectral
        selection and the hypothesis of greatest consensus refine to the
        same inlier set (needs ``refine``): two independent routes to one
        fixed point leave the guided rounds nothing to correct. Off by
        default; adapters where the answer is refined again downstream
        turn it on for speed.

    Returns
    -------
    EngineResult

    Raises
    ------
    NoModelFoundError
        When no non-degenerate sample exists or no model has enough inliers.
    """
    rng = make_rng(random_state)
    n_points = data.shape[0]
    m = model.min_samples
    if n_points < m:
        raise ValueError(f"{model.name} model needs at least {m} points, got {n_points}.")
    t = float(residual_threshold)

    if n_points > max_spectral_points:
        spectral_idx = np.sort(rng.choice(n_points, size=max_spectral_points, replace=False))
    else:
        spectral_idx = np.arange(n_points)
    sdata = data[spectral_idx]
    n_spec = sdata.shape[0]
    order = None
    if sample_scores is not None:
        order = np.argsort(-np.asarray(sample_scores)[spectral_idx], kind="stable")

    params_all = np.empty((0, 0))
    A_raw = np.empty((0, n_spec), dtype=np.float32)
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    best_spectral = None
    last_mask = None
    probabilities = None
    n_rounds = 0
    for round_index, size in enumerate(_round_sizes(n_hypotheses, resample_rounds)):
        new = draw_hypotheses(
            model,
            sdata,
            size,
            rng,
            order=order if round_index == 0 else None,
            probabilities=probabilities,
        )
        if new.shape[0] == 0:
            if round_index == 0:
                raise NoModelFoundError(
                    f"no non-degenerate minimal sample of {m} points was found for the "
                    f"{model.name} model; the data may be degenerate (e.g. all points "
                    "identical or collinear)."
                )
            break
        A_new = build_affinity(model.residuals, new, sdata, t, kernel, memory_budget=memory_budget)
        params_all = new if params_all.size == 0 else np.concatenate([params_all, new])
        A_raw = np.concatenate([A_raw, A_new]) if A_raw.shape[0] else A_new
        if round_index == 0:
            # Later rounds are guided towards the structure found, so only the
            # first round's hypotheses tell what agreement by chance looks like.
            chance = chance_level(A_new, dc_offset)
        A = remove_chance_level(A_raw.copy(), chance)
        spectral = scgp_rectangular(
            A, discretization=discretization, max_iter=spectral_max_iter, compute_ambiguity=True
        )
        n_rounds += 1

        selected = np.flatnonzero(spectral.col_mask)
        if selected.size < m:
            selected = np.argsort(-spectral.col_indicator, kind="stable")[:m]
        strongest = params_all[int(np.argmax(A_raw.sum(axis=1, dtype=np.float64)))]
        params = model.fit(sdata[selected])
        if params is None or not np.all(np.isfinite(params)):
            params = strongest  # the spectral selection is degenerate
        candidates = [params]
        if refine and not np.array_equal(params, strongest):
            # The hypothesis of greatest consensus competes too, so that an
            # unlucky first pass is never worse than RANSAC with a refit.
            candidates.append(strongest)
        candidate_masks = []
        for params in candidates:
            if refine:
                # The nonlinear polish is the costliest step and rarely changes
                # which candidate wins: it runs once, on the winner, below.
                params, mask = _refit_and_reselect(model, data, params, t, max_refine_iter, False)
            elif n_spec == n_points:
                mask = np.zeros(n_points, dtype=bool)
                mask[spectral_idx[selected]] = True
            else:
                mask = model.residuals(params, data) <= t
            residuals = model.residuals(params, data)
            score = float(kernel_values(residuals, t, kernel).sum(dtype=np.float64))
            candidate_masks.append(mask)
            if best is None or score > best[0]:
                best = (score, params, mask)
                best_spectral = (spectral, params_all, chance)
        mask = best[2]
        if last_mask is not None and np.array_equal(mask, last_mask):
            break
        if (
            stop_on_agreement
            and len(candidate_masks) == 2
            and np.array_equal(candidate_masks[0], candidate_masks[1])
        ):
            break
        last_mask = mask
        v = np.maximum(spectral.col_indicator, 0.0)
        if v.sum() <= 0:
            probabilities = None
        else:
            probabilities = (
                1 - _GUIDED_UNIFORM_SHARE
            ) * v / v.sum() + _GUIDED_UNIFORM_SHARE / n_spec
            probabilities = probabilities / probabilities.sum()

    assert best is not None and best_spectral is not None
    score, params, mask = best
    if refine and np.count_nonzero(mask) >= m:
        polished = model.refine(params, data[mask])
        if polished is not None and np.all(np.isfinite(polished)):
            residuals = model.residuals(polished, data)
            polished_mask = residuals <= t
            if np.count_nonzero(polished_mask) >= np.count_nonzero(mask):
                params, mask = polished, polished_mask
                score = float(kernel_values(residuals, t, kernel).sum(dtype=np.float64))
    if np.count_nonzero(mask) < m:
        raise NoModelFoundError(
            f"no {model.name} model has at least {m} inliers within the residual threshold "
            f"{t:g}; consider a larger threshold."
        )
    spectral, hyp, chance = best_spectral
    if n_spec == n_points:
        scores = np.asarray(spectral.col_indicator, dtype=np.float64).copy()
    else:
        scores = _extend_indicator(
            model, hyp, spectral.row_indicator, data, t, kernel, chance, memory_budget
        )
    peak = np.max(np.abs(scores)) if scores.size else 0.0
    if peak > 0:
        scores = scores / peak
    return EngineResult(
        params=np.asarray(params, dtype=np.float64),
        inlier_mask=np.asarray(mask, dtype=bool),
        inlier_scores=scores,
        ambiguity=float(spectral.ambiguity),
        n_hypotheses=int(params_all.shape[0]),
        score=score,
        n_rounds=n_rounds,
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
