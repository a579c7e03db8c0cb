"""`SCGPRegressor`: a drop-in replacement of scikit-learn's ``RANSACRegressor``."""

from __future__ import annotations

import warnings
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.linear_model import LinearRegression, RANSACRegressor
from sklearn.linear_model._ransac import _dynamic_max_trials
from sklearn.utils import check_consistent_length, check_random_state
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.metadata_routing import _raise_for_params, _routing_enabled, process_routing
from sklearn.utils.random import sample_without_replacement
from sklearn.utils.validation import _check_sample_weight, has_fit_parameter, validate_data

from ._threads import fit_with_n_jobs, pairwise_threads, thread_pool
from ._validation import check_numeric, naming_arguments
from .affinity import (
    DEFAULT_MEMORY_BUDGET,
    KERNELS,
    chance_level,
    kernel_values,
    remove_chance_level,
)
from .engine import DEFAULT_MAX_SPECTRAL_POINTS
from .spectral import scgp_rectangular

__all__ = ["SCGPRegressor"]

_MAX_REFIT_STEPS = 20
# Losses beyond which a kernel is 0 or negligible, in thresholds: the
# Gaussian's exp(-2 (r/t)²) is 2e-22 at 5 t, below what a float64 sum of
# affinities in [0, 1] can see.
_KERNEL_SUPPORT = {"gaussian": 5.0, "binary": 1.0, "quadratic": 1.0}
# Share of the hypothesis indicator's energy (Σ u²) whose hypotheses give
# the sample indicator of a subsampled affinity.
_INDICATOR_ENERGY = 0.999
# Bytes per (trial, spectral sample) entry while the affinity is built: the
# float64 losses kept per trial, their stacked copy and the float32 kernel
# with its float64 temporaries (measured: 38 at 2000 trials x 4000 samples).
_BYTES_PER_ENTRY = 48
# Rows per thread block of one prediction over all samples (below twice
# this, one call: threads cost more than they save).
_PREDICT_ROWS = 1 << 17


def _losses(estimator, X, y, loss_function) -> np.ndarray:
    """``loss_function(y, estimator.predict(X))`` as float64, in row blocks across threads.

    Predictions and losses are per sample, so the blocks give the same
    values as one call; they run in threads only under an ``n_jobs`` above 1
    (`scgp_robust.pairwise.pairwise_threads`).
    """
    n = X.shape[0]
    n_threads = pairwise_threads() if n >= 2 * _PREDICT_ROWS else 1
    if n_threads == 1:
        return np.asarray(loss_function(y, estimator.predict(X)), dtype=np.float64)
    out = np.empty(n)

    def block(s: int) -> None:
        e = min(n, s + _PREDICT_ROWS)
        out[s:e] = np.asarray(loss_function(y[s:e], estimator.predict(X[s:e])), dtype=np.float64)

    list(thread_pool(n_threads).map(block, range(0, n, _PREDICT_ROWS)))
    return out


def _mad_threshold(y: np.ndarray) -> float:
    """RANSACRegressor's default threshold (MAD of ``y``), kept positive.

    When more than half of ``y`` is one value the MAD is 0 and every point
    with a non-zero residual would be an outlier (scikit-learn issue 16147);
    fall back on the mean absolute deviation, then on a relative epsilon.
    """
    dev = np.abs(y - np.median(y, axis=0))
    mad = float(np.median(dev))
    if mad > 0:
        return mad
    mean_dev = float(np.mean(dev))
    if mean_dev > 0:
        return mean_dev
    return float(1e-12 * max(1.0, float(np.max(np.abs(y)))))


def _rounding_threshold(y: np.ndarray, loss_function) -> float:
    """The loss of a floating-point rounding error: ``residual_threshold=0`` means exact fits.

    A least-squares refit reproduces exact data only up to rounding, so a
    literal ``loss <= 0`` would call nearly every exact point an outlier.
    """
    scale = max(1.0, float(np.max(np.abs(y)))) if y.size else 1.0
    delta = 1024 * np.finfo(np.float64).eps * scale
    floor = float(np.max(np.asarray(loss_function(y, y + delta), dtype=np.float64)))
    return floor if np.isfinite(floor) and floor > 0 else delta


def _loss_function(loss: Any, y: np.ndarray):
    if callable(loss):
        return loss
    if loss == "absolute_error":
        if y.ndim == 1:
            return lambda y_true, y_pred: np.abs(y_true - y_pred)
        return lambda y_true, y_pred: np.sum(np.abs(y_true - y_pred), axis=1)
    if y.ndim == 1:
        return lambda y_true, y_pred: (y_true - y_pred) ** 2
    return lambda y_true, y_pred: np.sum((y_true - y_pred) ** 2, axis=1)


def _refit_to_fixed_point(
    estimator, X, y, mask, min_samples, threshold, loss_function, subset_params
) -> tuple[np.ndarray, np.ndarray] | None:
    """Refit on ``mask``, reselect by loss, repeat until the set is stable.

    Returns the final mask and the losses of the model fit on it, or None
    when ``mask`` is too small to fit.
    """
    mask = np.asarray(mask, dtype=bool)
    if np.count_nonzero(mask) < min_samples:
        return None
    for _ in range(_MAX_REFIT_STEPS):
        idx = np.flatnonzero(mask)
        estimator.fit(X[idx], y[idx], **subset_params(idx))
        loss = _losses(estimator, X, y, loss_function)
        new_mask = loss <= threshold
        if np.count_nonzero(new_mask) < min_samples or np.array_equal(new_mask, mask):
            break
        mask = new_mask
    return mask, loss


class SCGPRegressor(RANSACRegressor):
    """SCGP robust regression with the interface of ``RANSACRegressor``.

    Every argument of `sklearn.linear_model.RANSACRegressor` is accepted
    with the same meaning, so replacing the class name is the whole change.
    Hypotheses are fits of ``estimator`` on random minimal samples, as in
    RANSAC; instead of keeping the single best one, every hypothesis scores
    every sample through a kernel of its loss, and the dominant singular pair
    of that affinity selects the consensus set (Olson et al., RSS 2005). The
    final estimator is refit on it, inliers are reselected by
    ``loss <= residual_threshold`` and the refit repeated until stable.

    Parameters
    ----------
    estimator : object, default=None
        Base estimator with ``fit``, ``score`` and ``predict``;
        ``LinearRegression()`` when None.
    min_samples : int (>= 1) or float ([0, 1]), default=None
        Minimal sample size; a float is a fraction of the samples. None
        means ``X.shape[1] + 1`` (only for ``LinearRegression``).
    residual_threshold : float, default=None
        Largest loss of an inlier. None uses the median absolute deviation
        of ``y`` (kept positive when that is 0, unlike RANSACRegressor).
        0 means exact fits, up to floating-point rounding (the loss of an
        error of ``1024 eps max|y|``).
    is_data_valid : callable, default=None
        ``is_data_valid(X_subset, y_subset) -> bool``; False skips a sample.
    is_model_valid : callable, default=None
        ``is_model_valid(estimator, X_subset, y_subset) -> bool``.
    max_trials : int, default=100
        Hypothesis budget (random minimal samples drawn).
    max_skips : int, default=np.inf
        Largest number of skipped samples (invalid data or model, or no
        inliers) before drawing stops.
    stop_n_inliers : int, default=np.inf
        Stop drawing once a hypothesis has this many inliers.
    stop_score : float, default=np.inf
        Stop drawing once a hypothesis's inliers score this much.
    stop_probability : float in [0, 1], default=0.99
        Stop drawing once an outlier-free sample has been drawn with this
        probability (RANSAC's dynamic bound).
    loss : {"absolute_error", "squared_error"} or callable, default="absolute_error"
        Per-sample loss ``loss(y_true, y_pred) -> (n_samples,)``.
    random_state : int, RandomState instance or None, default=None
    kernel : {"gaussian", "binary", "quadratic"}, default="gaussian"
        Kernel of the loss giving the affinity (width from the threshold).
    dc_offset : {"median", "mean"} or bool, default="median"
        Removal of the chance level of consistency (the paper's DC offset).
    max_spectral_points : int, default=4000
        Above this many samples, the affinity (and so the memory kept per
        hypothesis) covers a seeded random subset of this size, as in
        `SCGPEstimator`; every sample is still classified by its loss, and
        the hypothesis of greatest consensus is judged over all of them.
        Memory is then ``O(max_trials * max_spectral_points)`` instead of
        ``O(max_trials * n_samples)``.
    memory_budget : int, default=268435456
        Bytes the spectral step's affinity may take while it is built
        (about 48 bytes per trial and spectral sample): with more
        ``max_trials`` than fit, the spectral subset shrinks below
        ``max_spectral_points`` (at the defaults it never does). Beyond it
        the fit holds a few float64 arrays of ``n_samples`` (the current
        trial's losses and mask, the best one's), as RANSACRegressor does.
    n_jobs : int or None, default=None
        Threads that predict and score each trial over the samples, in
        blocks of 131072 rows (scikit-learn's reading: None is 1 unless
        inside ``joblib.parallel_config``, -1 all CPUs, at most 4;
        ``OMP_NUM_THREADS`` and threadpoolctl's limits still cap it). The
        estimator's ``predict`` must then be safe to call from several
        threads, as scikit-learn's are. The result does not depend on it.

    Attributes
    ----------
    estimator_ : object
        The final estimator, fit on the inliers.
    inlier_mask_ : ndarray of shape (n_samples,), bool
    inlier_scores_ : ndarray of shape (n_samples,)
        SCGP's continuous sample indicator, largest value 1 (with a
        subsampled affinity, the kept hypotheses' affinities with every
        sample weighted by the hypothesis indicator, which is the same
        indicator on the subset).
    ambiguity_ : float
        Second over first singular value of the affinity.
    n_trials_ : int
        Samples drawn.
    n_skips_no_inliers_, n_skips_invalid_data_, n_skips_invalid_model_ : int
        Samples skipped for each reason.
    n_features_in_ : int

    Examples
    --------
    >>> import numpy as np
    >>> from scgp_robust import SCGPRegressor
    >>> X = np.arange(-200, 200, dtype=float)[:, None]
    >>> y = 0.2 * X[:, 0] + 20
    >>> y[::3] += 50
    >>> reg = SCGPRegressor(min_samples=2, residual_threshold=5, random_state=0).fit(X, y)
    >>> bool(np.all(reg.inlier_mask_ == (np.arange(400) % 3 != 0)))
    True
    """

    _parameter_constraints: dict = {
        **RANSACRegressor._parameter_constraints,
        "kernel": [StrOptions(set(KERNELS))],
        "dc_offset": [StrOptions({"mean", "median"}), "boolean"],
        "stop_score": [Interval(Real, None, None, closed="both")],
        "max_spectral_points": [Interval(Integral, 2, None, closed="left")],
        "memory_budget": [Interval(Integral, 1 << 20, None, closed="left")],
        "n_jobs": [Integral, None],
    }

    def __init__(
        self,
        estimator: Any = None,
        *,
        min_samples: int | float | None = None,
        residual_threshold: float | None = None,
        is_data_valid: Any = None,
        is_model_valid: Any = None,
        max_trials: int = 100,
        max_skips: int | float = np.inf,
        stop_n_inliers: int | float = np.inf,
        stop_score: float = np.inf,
        stop_probability: float = 0.99,
        loss: Any = "absolute_error",
        random_state: Any = None,
        kernel: str = "gaussian",
        dc_offset: str | bool = "median",
        max_spectral_points: int = DEFAULT_MAX_SPECTRAL_POINTS,
        memory_budget: int = DEFAULT_MEMORY_BUDGET,
        n_jobs: int | None = None,
    ) -> None:
        super().__init__(
            estimator,
            min_samples=min_samples,
            residual_threshold=residual_threshold,
            is_data_valid=is_data_valid,
            is_model_valid=is_model_valid,
            max_trials=max_trials,
            max_skips=max_skips,
            stop_n_inliers=stop_n_inliers,
            stop_score=stop_score,
            stop_probability=stop_probability,
            loss=loss,
            random_state=random_state,
        )
        self.kernel = kernel
        self.dc_offset = dc_offset
        self.max_spectral_points = max_spectral_points
        self.memory_budget = memory_budget
        self.n_jobs = n_jobs

    def predict(self, X: Any, **params: Any) -> np.ndarray:
        """Predict with the final estimator (see ``RANSACRegressor.predict``).

        Returns
        -------
        ndarray of shape (n_samples,) or (n_samples, n_targets)
        """
        check_numeric(X, "X")
        return super().predict(X, **params)

    def score(self, X: Any, y: Any, **params: Any) -> float:
        """Score of the final estimator (see ``RANSACRegressor.score``).

        Returns
        -------
        float
        """
        check_numeric(X, "X")
        check_numeric(y, "y")
        return super().score(X, y, **params)

    def _skips(self) -> int:
        return self.n_skips_no_inliers_ + self.n_skips_invalid_data_ + self.n_skips_invalid_model_

    @fit_with_n_jobs
    def fit(self, X: Any, y: Any, sample_weight: Any = None, **fit_params: Any) -> SCGPRegressor:
        """Fit the estimator robustly with SCGP.

        Parameters
        ----------
        X : {array-like, sparse matrix} of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_targets)
        sample_weight : array-like of shape (n_samples,), default=None
            Passed to every fit of the estimator (which must accept it).
        **fit_params : dict
            Routed to the estimator's ``fit`` (metadata routing only).

        Returns
        -------
        self : SCGPRegressor

        Raises
        ------
        ValueError
            If no valid consensus set could be found, with RANSACRegressor's
            messages.
        """
        self._validate_params()
        check_numeric(X, "X")
        check_numeric(y, "y")
        _raise_for_params(fit_params, self, "fit")
        with naming_arguments("X", "y"):
            X, y = validate_data(
                self,
                X,
                y,
                validate_separately=(
                    dict(accept_sparse="csr", ensure_all_finite=False),
                    dict(ensure_2d=False),
                ),
            )
            check_consistent_length(X, y)
        estimator = clone(self.estimator) if self.estimator is not None else LinearRegression()
        n_samples = X.shape[0]
        if self.min_samples is None:
            if not isinstance(estimator, LinearRegression):
                raise ValueError(
                    "`min_samples` needs to be explicitly set when estimator "
                    "is not a LinearRegression."
                )
            min_samples = X.shape[1] + 1
        elif 0 < self.min_samples < 1:
            min_samples = int(np.ceil(self.min_samples * n_samples))
        else:
            min_samples = int(self.min_samples)
        if min_samples > n_samples:
            raise ValueError(
                f"`min_samples` may not be larger than number of samples: n_samples = {n_samples}."
            )
        threshold = (
            _mad_threshold(y) if self.residual_threshold is None else float(self.residual_threshold)
        )
        loss_function = _loss_function(self.loss, y)
        if threshold == 0:
            threshold = _rounding_threshold(y, loss_function)
        random_state = check_random_state(self.random_state)
        try:
            estimator.set_params(random_state=random_state)
        except ValueError:
            pass
        if sample_weight is not None and not has_fit_parameter(estimator, "sample_weight"):
            raise ValueError(
                f"{type(estimator).__name__} does not support sample_weight. Sample"
                " weights are only used for the calibration itself."
            )
        if sample_weight is not None:
            fit_params["sample_weight"] = sample_weight
        if _routing_enabled():
            routed = process_routing(self, "fit", **fit_params).estimator.fit
        else:
            routed = (
                {"sample_weight": _check_sample_weight(sample_weight, X)}
                if sample_weight is not None
                else {}
            )

        def subset_params(idx: np.ndarray) -> dict:
            return {
                k: (v[idx] if hasattr(v, "__len__") and len(v) == n_samples else v)
                for k, v in routed.items()
            }

        threshold_k = threshold if threshold > 0 else np.finfo(float).tiny
        spec_idx = None
        # The spectral subset: max_spectral_points, fewer if max_trials rows
        # of it would not fit the memory budget.
        n_spectral = min(
            self.max_spectral_points,
            max(2, self.memory_budget // (_BYTES_PER_ENTRY * max(1, self.max_trials))),
        )
        if n_samples > n_spectral:
            spec_idx = np.sort(
                sample_without_replacement(n_samples, n_spectral, random_state=random_state)
            )
        losses, hypotheses, top_mask = self._draw_hypotheses(
            estimator, X, y, min_samples, threshold, threshold_k, loss_function, random_state,
            subset_params, spec_idx,
        )
        if not losses:
            if self._skips() > self.max_skips:
                raise ValueError(
                    "RANSAC skipped more iterations than `max_skips` without"
                    " finding a valid consensus set. Iterations were skipped"
                    " because each randomly chosen sub-sample failed the"
                    " passing criteria. See estimator attributes for"
                    " diagnostics (n_skips*)."
                )
            raise ValueError(
                "RANSAC could not find a valid consensus set. All"
                " `max_trials` iterations were skipped because each"
                " randomly chosen sub-sample failed the passing criteria."
                " See estimator attributes for diagnostics (n_skips*)."
            )
        if self._skips() > self.max_skips:
            warnings.warn(
                "RANSAC found a valid consensus set but exited"
                " early due to skipping more iterations than"
                " `max_skips`. See estimator attributes for"
                " diagnostics (n_skips*).",
                ConvergenceWarning,
                stacklevel=2,
            )

        A = kernel_values(np.vstack(losses), threshold_k, self.kernel)
        del losses
        chance = chance_level(A, self.dc_offset)
        spectral = scgp_rectangular(remove_chance_level(A, chance), max_iter=30)
        del A
        selected = spectral.col_mask
        if spec_idx is not None:
            selected = np.zeros(n_samples, dtype=bool)
            selected[spec_idx[spectral.col_mask]] = True
        # Two starting sets compete: SCGP's selection and the inliers of the
        # hypothesis of greatest consensus, so that a structured outlier
        # cluster that wins the spectral objective cannot beat a larger true set.
        starts = [selected, top_mask]
        best = None
        for start in starts:
            fitted = _refit_to_fixed_point(
                estimator, X, y, start, min_samples, threshold, loss_function, subset_params
            )
            if fitted is None:
                continue
            mask, loss = fitted
            consensus = float(kernel_values(loss, threshold_k, self.kernel).sum(dtype=np.float64))
            if best is None or consensus > best[0]:
                best = (consensus, mask)
        if best is None:
            raise ValueError(
                "RANSAC could not find a valid consensus set: no candidate set had "
                f"`min_samples` = {min_samples} inliers."
            )
        mask = best[1]
        idx = np.flatnonzero(mask)
        estimator.fit(X[idx], y[idx], **subset_params(idx))
        self.estimator_ = estimator
        self.inlier_mask_ = mask
        if spec_idx is None:
            scores = np.asarray(spectral.col_indicator, dtype=np.float64)
        else:
            scores = self._indicator(
                hypotheses, spectral.row_indicator, X, y, threshold_k, loss_function, chance
            )
        peak = np.max(np.abs(scores))
        self.inlier_scores_ = scores / peak if peak > 0 else scores
        self.ambiguity_ = float(spectral.ambiguity)
        self.residual_threshold_ = threshold
        return self

    def _indicator(
        self, hypotheses, u, X, y, threshold, loss_function, chance
    ) -> np.ndarray:
        """``Aᵀu`` over every sample, from the kept hypotheses (the subsampled case).

        Only the hypotheses carrying 99.9 % of ``Σ u²`` are used: the rest
        change the indicator by little, and each one costs a prediction
        over every sample.
        """
        u = np.asarray(u, dtype=np.float64)
        order = np.argsort(-np.abs(u), kind="stable")
        energy = np.cumsum(u[order] ** 2)
        keep = order[: int(np.searchsorted(energy, _INDICATOR_ENERGY * energy[-1])) + 1]
        # Σ u_i (k_i - chance): the chance term is one offset for every sample,
        # and each k_i is non-zero only within the kernel's support.
        v = np.full(X.shape[0], -chance * float(u[keep].sum()))
        for i in keep:
            rows = self._supported(hypotheses[i], X, y, threshold, loss_function)
            v[rows[0]] += u[i] * rows[1]
        return v

    def _supported(self, hypothesis, X, y, threshold, loss_function):
        """Samples within the kernel's support of ``hypothesis``, and their kernel values."""
        loss = _losses(hypothesis, X, y, loss_function)
        idx = np.flatnonzero(loss <= _KERNEL_SUPPORT[self.kernel] * threshold)
        return idx, kernel_values(loss[idx], threshold, self.kernel).astype(np.float64)

    def _draw_hypotheses(
        self, estimator, X, y, min_samples, threshold, threshold_k, loss_function, random_state,
        subset_params, spec_idx,
    ) -> tuple[list[np.ndarray], list[Any], np.ndarray | None]:
        """RANSAC's sampling loop.

        Returns each valid hypothesis's losses (on the ``spec_idx`` subset
        when given), the hypotheses themselves when subsampled (for the
        indicator over every sample; else an empty list), and the inlier
        mask of the hypothesis of greatest kernel consensus over every
        sample.
        """
        self.n_skips_no_inliers_ = 0
        self.n_skips_invalid_data_ = 0
        self.n_skips_invalid_model_ = 0
        self.n_trials_ = 0
        n_samples = X.shape[0]
        max_trials = self.max_trials
        losses: list[np.ndarray] = []
        hypotheses: list[Any] = []
        top_consensus, top_mask = -np.inf, None
        n_inliers_best = 0
        score_best = -np.inf
        while self.n_trials_ < max_trials:
            self.n_trials_ += 1
            if self._skips() > self.max_skips:
                break
            subset = sample_without_replacement(n_samples, min_samples, random_state=random_state)
            X_subset, y_subset = X[subset], y[subset]
            if self.is_data_valid is not None and not self.is_data_valid(X_subset, y_subset):
                self.n_skips_invalid_data_ += 1
                continue
            hypothesis = clone(estimator)
            hypothesis.fit(X_subset, y_subset, **subset_params(subset))
            if self.is_model_valid is not None and not self.is_model_valid(
                hypothesis, X_subset, y_subset
            ):
                self.n_skips_invalid_model_ += 1
                continue
            loss = _losses(hypothesis, X, y, loss_function)
            if not np.all(np.isfinite(loss)):
                loss = np.where(np.isfinite(loss), loss, np.inf)
            inliers = loss <= threshold
            n_inliers = int(np.count_nonzero(inliers))
            if n_inliers == 0:
                self.n_skips_no_inliers_ += 1
                continue
            near = loss[loss <= _KERNEL_SUPPORT[self.kernel] * threshold_k]
            consensus = float(kernel_values(near, threshold_k, self.kernel).sum(dtype=np.float64))
            if consensus > top_consensus:
                top_consensus, top_mask = consensus, inliers
            if spec_idx is None:
                losses.append(loss)
            else:
                losses.append(loss[spec_idx])
                hypotheses.append(hypothesis)
            if self.stop_score < np.inf:
                idx = np.flatnonzero(inliers)
                score_best = max(score_best, hypothesis.score(X[idx], y[idx]))
            if n_inliers > n_inliers_best:
                n_inliers_best = n_inliers
                max_trials = min(
                    max_trials,
                    _dynamic_max_trials(
                        n_inliers_best, n_samples, min_samples, self.stop_probability
                    ),
                )
            if n_inliers_best >= self.stop_n_inliers or score_best >= self.stop_score:
                break
        return losses, hypotheses, top_mask
