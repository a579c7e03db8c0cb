"""`SCGPRegressor`: a drop-in replacement of scikit-learn's ``RANSACRegressor``.

The fit runs the engine's one loop (`scgp_robust.engine_fast._lean_scgp`)
through `_RegressorLoop`, a `_LeanModel` whose data is the column of row
numbers: its minimal solver runs RANSACRegressor's trials (a fitted clone
of the base estimator per sample, the validity checks, the skips and the
stopping rules, counted per trial), its residuals are the loss on the
samples, and the loop's ``draw_limit`` hook asks it how many samples each
round may draw.
"""

from __future__ import annotations

import dataclasses
import hashlib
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
from sklearn.utils.validation import _check_sample_weight, has_fit_parameter, validate_data

from ._threads import fit_with_n_jobs, pairwise_threads, thread_pool
from ._validation import check_numeric, make_rng, naming_arguments
from .affinity import DEFAULT_MEMORY_BUDGET, KERNELS
from .engine import DEFAULT_MAX_SPECTRAL_POINTS
from .engine_fast import _SPECTRAL_ROWS, LoopOptions, _lean_scgp, _LoopStats
from .models._kernels2d import _F32, _LeanModel, _unit_alg_scale
from .models._lean_generic import _identity_frame

__all__ = ["SCGPRegressor"]

# Samples per round of the loop: 24 first (the single-set models' schedule:
# a line at half outliers meets its bound in one round), then rounds of at
# least 16, as many as RANSACRegressor's rules still allow.
_SCHEDULE = {"first": 24, "stage": 16}
# Bytes per (hypothesis, spectral sample) entry of a round: the float32
# squared losses and kernel rows, with the float64 losses they come from.
_BYTES_PER_ENTRY = 24
# Bytes of the squared losses over every sample kept between the minimal
# solver (which needs them for RANSAC's rules) and the loop's scoring of the
# same hypotheses: small sets keep a round's, so scoring it costs no second
# prediction. On large sets the loop asks for few of them again (one
# prediction of 10⁶ samples saved in 147 on scale.py's line), so they are
# not worth an array over the samples each.
_CACHE_BYTES = 2 << 20
# Share of the hypothesis indicator's energy (Σ u²) whose hypotheses give
# the sample indicator outside the spectral subset: each one costs a
# prediction over those samples.
_INDICATOR_ENERGY = 0.999
# The loop's budget of one block of that indicator, in float64 arrays over
# the samples, or _INDICATOR_FLOOR bytes for fewer samples (smaller blocks
# cost a prediction per hypothesis each, but predict the same rows in all).
# The loop counts 24 bytes per (hypothesis, sample) entry (a model's
# float64 residuals of every hypothesis); the regressor's blocks hold about
# 8 (float32 losses and kernel rows, one hypothesis's float64 losses at a
# time), so a block takes a third of it: two thirds of one array.
_INDICATOR_ARRAYS = 2
_INDICATOR_FLOOR = 2 << 20
# Inner fits of the loop's local optimization of each new best: none. Each
# step costs a fit and a prediction over every sample (6 % of a 10⁵-sample
# fit of scale.py's line), and the refit and reselection of SCGP's seed and
# of the strongest hypothesis already reach the inliers: on 45 lines (10²-10⁴
# samples, 30-90 % outliers) 43 masks were identical with one inner fit, and
# the slope errors' median and maximum the same.
_LO_INNER = 0
# Rows per block of a prediction and its losses (so their temporaries stay
# a block's size); the blocks run in threads from twice this many samples
# (below it threads cost more than they save).
_PREDICT_ROWS = 1 << 17


def _squared_losses(estimator, X, y, loss_function) -> np.ndarray:
    """``loss_function(y, estimator.predict(X))`` squared, as the loop's float64 residuals.

    A NaN loss is infinitely far and a negative one is 0, so that the
    loop's ``r² <= t²`` is ``loss <= t``. Computed in row blocks (the
    prediction and its loss temporaries stay a block's size, not arrays
    over every sample), in threads only under an ``n_jobs`` above 1
    (`scgp_robust.pairwise.pairwise_threads`); predictions and losses are
    per sample, so the blocks give the values of one call.
    """
    n = X.shape[0]
    out = np.empty(n)

    def block(s: int) -> None:
        e = min(n, s + _PREDICT_ROWS)
        seg = out[s:e]
        loss = np.asarray(loss_function(y[s:e], estimator.predict(X[s:e])), dtype=np.float64)
        if loss.shape != seg.shape:
            raise ValueError(
                f"loss must return one value per sample, shape ({e - s},), got shape {loss.shape}."
            )
        seg[...] = loss
        seg[np.isnan(seg)] = np.inf
        np.maximum(seg, 0.0, out=seg)
        np.multiply(seg, seg, out=seg)

    starts = range(0, n, _PREDICT_ROWS)
    n_threads = pairwise_threads() if n >= 2 * _PREDICT_ROWS else 1
    if n_threads == 1:
        for s in starts:
            block(s)
    else:
        list(thread_pool(n_threads).map(block, starts))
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


class _Rows:
    """Sample indices ``(n, 1)`` as the loop's point container (`_LeanModel.points`).

    The loop's data is the column of row numbers ``0 .. N - 1``: it draws
    minimal samples, subsamples and masks rows, and the regressor's kernels
    read ``X`` and ``y`` at them. ``full`` marks the container of every row
    in order (the loop's ``pts``), whose predictions need no gather of ``X``.
    """

    __slots__ = ("data", "n", "cols", "rows", "full")
    n_total = 0
    loop: _RegressorLoop | None = None

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self.n = data.shape[0]
        self.cols = data.T
        # Only the loop's container of all points has every row (subsets are
        # strict), and it holds them in order: its row numbers are never
        # gathered, so they are not materialized (an array over every sample).
        self.full = self.n == self.n_total
        self.rows = None if self.full else data[:, 0].astype(np.intp)
        if not self.full and self.loop is not None and self.loop.spec is None:
            self.loop.spec = self


class _RegressorLoop:
    """The regressor's `_LeanModel` pieces and RANSACRegressor's per-trial rules.

    A hypothesis is a fitted clone of the base estimator, and its params
    are its index in ``models`` (``(1,)`` float64). The minimal solver runs
    RANSACRegressor's trial: ``is_data_valid``, a fit on the sample,
    ``is_model_valid``, the loss on every sample (a trial without inliers is
    skipped), the dynamic trial bound of ``stop_probability``,
    ``stop_n_inliers`` and ``stop_score``; it counts ``n_trials`` and the
    skips exactly as `SCGPRegressor`'s attributes report them, and stops
    taking samples once a rule says so. `draw_limit` tells the loop how many
    samples its next round may draw.
    """

    def __init__(
        self, reg: SCGPRegressor, estimator: Any, X: Any, y: np.ndarray, min_samples: int,
        threshold: float, loss_function: Any, subset_params: Any, round_cap: int,
        cache_bytes: int,
    ) -> None:
        self.reg, self.estimator, self.X, self.y = reg, estimator, X, y
        self.min_samples, self.threshold = min_samples, threshold
        self.loss_function, self.subset_params = loss_function, subset_params
        self.n = X.shape[0]
        self.models: list[Any] = []
        # Squared losses over every sample of the latest hypotheses (the
        # minimal solver computes them for RANSAC's rules, and the loop
        # scores the same hypotheses again), the oldest dropped beyond
        # ``cache_bytes``.
        self.cache: dict[int, np.ndarray] = {}
        self.cache_bytes = cache_bytes
        self.cached = 0
        # Fits by the digest of their rows: the loop refits the same set
        # several times (a reselection that changes nothing, local
        # optimization's first fit, the final refit), and a fit on the same
        # rows is the same estimator.
        self.fits: dict[bytes, int] = {}
        # The loop's spectral subset (its first container of a strict subset
        # of the rows, made before any sample is drawn), and the current
        # batch's float32 squared losses on it, from the minimal solver's
        # losses over every sample.
        self.spec: _Rows | None = None
        self.spec_sq: dict[int, np.ndarray] = {}
        self.round_cap = round_cap
        self.max_trials = reg.max_trials
        self.n_trials = self.n_valid = 0
        self.skips = {"no_inliers": 0, "invalid_data": 0, "invalid_model": 0}
        self.n_inliers_best = 0
        self.score_best = -np.inf
        self.stopped = False

    # ------------------------------------------------ RANSACRegressor's rules
    def _n_skips(self) -> int:
        return sum(self.skips.values())

    def draw_limit(self) -> int:
        """Samples the loop's next round may draw (0: a stopping rule was met)."""
        if not self.stopped and self.n_trials < self.max_trials and (
            self._n_skips() > self.reg.max_skips
        ):
            # RANSACRegressor counts the trial that finds too many skips.
            self.n_trials += 1
            self.stopped = True
        if self.stopped:
            return 0
        return max(0, min(self.max_trials - self.n_trials, self.round_cap))

    def minimal(self, c: np.ndarray) -> np.ndarray:
        """RANSACRegressor's trials on the samples ``c`` (``(1, M, m)`` row numbers)."""
        reg, X, y = self.reg, self.X, self.y
        ids = []
        self.spec_sq.clear()
        for sample in c[0]:
            if self.stopped or self.n_trials >= self.max_trials:
                break
            self.n_trials += 1
            if self._n_skips() > reg.max_skips:
                self.stopped = True
                break
            subset = sample.astype(np.intp)
            X_subset, y_subset = X[subset], y[subset]
            if reg.is_data_valid is not None and not reg.is_data_valid(X_subset, y_subset):
                self.skips["invalid_data"] += 1
                continue
            hypothesis = clone(self.estimator)
            hypothesis.fit(X_subset, y_subset, **self.subset_params(subset))
            if reg.is_model_valid is not None and not reg.is_model_valid(
                hypothesis, X_subset, y_subset
            ):
                self.skips["invalid_model"] += 1
                continue
            sq = _squared_losses(hypothesis, X, y, self.loss_function)
            inliers = sq <= self.threshold * self.threshold
            n_inliers = int(np.count_nonzero(inliers))
            if n_inliers == 0:
                self.skips["no_inliers"] += 1
                continue
            self.n_valid += 1
            ids.append(len(self.models))
            self._remember(len(self.models), sq)
            if self.spec is not None:
                # The loop scores this batch on the spectral subset next.
                self.spec_sq[len(self.models)] = sq[self.spec.rows].astype(_F32)
            self.models.append(hypothesis)
            if reg.stop_score < np.inf:
                idx = np.flatnonzero(inliers)
                self.score_best = max(self.score_best, hypothesis.score(X[idx], y[idx]))
            if n_inliers > self.n_inliers_best:
                self.n_inliers_best = n_inliers
                self.max_trials = min(
                    self.max_trials,
                    _dynamic_max_trials(n_inliers, self.n, self.min_samples,
                                        reg.stop_probability),
                )
            if self.n_inliers_best >= reg.stop_n_inliers or self.score_best >= reg.stop_score:
                self.stopped = True
                break
        return np.array(ids, dtype=np.float64).reshape(-1, 1)

    # ----------------------------------------------------- the loop's kernels
    def _remember(self, i: int, sq: np.ndarray) -> None:
        """Keep hypothesis ``i``'s squared losses over every sample, within ``cache_bytes``."""
        if sq.nbytes > self.cache_bytes:
            return
        while self.cached + sq.nbytes > self.cache_bytes:
            self.cached -= self.cache.pop(next(iter(self.cache))).nbytes
        self.cache[i] = sq
        self.cached += sq.nbytes

    def sq(self, p: np.ndarray, pts: _Rows, Xy: tuple[Any, np.ndarray] | None = None) -> np.ndarray:
        """Squared losses ``(n,)`` of hypothesis ``p`` on the rows of ``pts``, float64.

        ``Xy`` is those rows of ``X`` and ``y``, gathered once for a batch.
        The array may be the cache's: the loop never writes its residuals.
        """
        i = int(p[0])
        sq = self.cache.get(i)
        if sq is not None:
            return sq if pts.full else sq[pts.rows]
        if pts.full:
            sq = _squared_losses(self.models[i], self.X, self.y, self.loss_function)
            self._remember(i, sq)
            return sq
        if Xy is None:
            Xy = self.X[pts.rows], self.y[pts.rows]
        return _squared_losses(self.models[i], Xy[0], Xy[1], self.loss_function)

    def score_sq(self, H: np.ndarray, pts: _Rows) -> np.ndarray:
        """Squared losses ``(K, n)`` of the hypotheses ``H`` on the rows of ``pts``, float32."""
        out = np.empty((H.shape[0], pts.n), dtype=np.float32)
        on_spec = pts is self.spec
        Xy = None
        if not pts.full and not all(i in self.cache or (on_spec and i in self.spec_sq)
                                    for i in H[:, 0].astype(np.intp).tolist()):
            Xy = self.X[pts.rows], self.y[pts.rows]  # one gather for every hypothesis
        for k in range(H.shape[0]):
            i = int(H[k, 0])
            if on_spec and i in self.spec_sq:
                out[k] = self.spec_sq[i]
            else:
                out[k] = self.sq(H[k], pts, Xy)
        return out

    def fit(self, pts: _Rows, mask: np.ndarray, w: np.ndarray | None = None) -> np.ndarray | None:
        """A clone of the estimator fitted on the selected rows (None below ``min_samples``)."""
        rows = np.flatnonzero(mask) if pts.full else pts.rows[mask]
        if rows.shape[0] < self.min_samples:
            return None
        return np.array([self.fit_rows(rows)], dtype=np.float64)

    def fit_rows(self, rows: np.ndarray) -> int:
        """The index of a clone of the estimator fitted on ``rows`` (sorted row numbers)."""
        key = hashlib.blake2b(np.ascontiguousarray(rows, dtype=np.intp), digest_size=16).digest()
        i = self.fits.get(key)
        if i is None:
            model = clone(self.estimator)
            model.fit(self.X[rows], self.y[rows], **self.subset_params(rows))
            i = self.fits[key] = len(self.models)
            self.models.append(model)
        return i

    def lean_model(self) -> _LeanModel:
        return _LeanModel(
            # Not a name the loop special-cases; no frame, no polish: the
            # answer is the fit of its own inliers, as RANSACRegressor's.
            "generic:regressor",
            self.min_samples,
            self.minimal,
            self.score_sq,
            self.sq,
            self.fit,
            _unit_alg_scale,
            _index_params,
            points=_Rows,
            frame=_identity_frame,
            schedule=_SCHEDULE,
            polish=False,
            lo_inner=_LO_INNER,
            kernel_consensus=True,
        )


def _index_params(p: np.ndarray, frame: Any) -> np.ndarray:
    return np.asarray(p, dtype=np.float64).copy()


class SCGPRegressor(RANSACRegressor):
    """SCGP robust regression with the interface of ``RANSACRegressor``.

    Every argument of `sklearn.linear_model.RANSACRegressor` is accepted
    with the same meaning, so replacing the class name is the whole change.
    The fit runs the engine's one SCGP loop
    (`scgp_robust.engine_fast._lean_scgp`, as every other entry point):
    its minimal solver is RANSACRegressor's trial (``is_data_valid``, a fit
    of a clone of ``estimator`` on a random minimal sample,
    ``is_model_valid``, the loss on every sample, a skip without inliers),
    and its stopping rule RANSACRegressor's (``max_trials``,
    ``max_skips``, ``stop_n_inliers``, ``stop_score``, the dynamic bound of
    ``stop_probability``), counted per trial. Instead of keeping the single
    best hypothesis, each round's hypotheses score the samples through a
    kernel of their loss, and the dominant singular pair of that affinity
    (chance level removed) selects a consensus set (Olson et al., RSS
    2005); that selection and the round's strongest hypothesis are refit
    and reselected by ``loss <= residual_threshold`` to a fixed point,
    candidates compared by the kernel's consensus over every sample. After
    the first round a quarter of the samples are drawn along SCGP's sample
    indicator. The final estimator is fit on the inliers of
    the winner, reselected to a fixed point.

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
        Above this many samples, the affinity covers a seeded random subset
        of this size, as in `SCGPEstimator`; every sample is still
        classified by its loss, and candidates are judged over all of them.
        The loop keeps the affinity rows of at most 96 hypotheses (those of
        greatest consensus), so its memory does not grow with
        ``max_trials``.
    memory_budget : int, default=268435456
        Bytes the spectral step's affinity may take (24 bytes per
        hypothesis and spectral sample, for the 96 kept hypotheses and a
        round as many again): a smaller budget shrinks the spectral subset
        below ``max_spectral_points`` (at the default it never does) and
        caps the samples a round draws. Beyond it the fit holds a few
        float64 arrays of ``n_samples`` (the current trial's losses, the
        best candidate's, a few recent hypotheses' kept so the loop does not
        predict them twice), as RANSACRegressor holds some.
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
        SCGP's continuous sample indicator of the last spectral pass,
        largest value 1 (with a subsampled affinity, the samples outside
        the subset get the affinities of the hypotheses carrying 99.9 % of
        the hypothesis indicator's energy, weighted by it: the formula that
        gives the subset its indicator).
    ambiguity_ : float
        Second over first singular value of the last pass's affinity.
    n_trials_ : int
        Trials run (minimal samples drawn and checked), counted as
        RANSACRegressor counts them.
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
        # The parameters were validated by `fit_with_n_jobs`.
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

        # The spectral subset: max_spectral_points, fewer if the loop's
        # affinity (its kept hypotheses and a round as many again) would not
        # fit the memory budget.
        n_spectral = min(
            n_samples,
            self.max_spectral_points,
            max(2, self.memory_budget // (_BYTES_PER_ENTRY * 2 * _SPECTRAL_ROWS)),
        )
        loop = _RegressorLoop(
            self, estimator, X, y, min_samples, threshold, loss_function, subset_params,
            # A round's hypotheses x spectral samples (float32 kernel rows and
            # their float64 losses) within the memory budget.
            round_cap=max(1, self.memory_budget // (_BYTES_PER_ENTRY * n_spectral)),
            cache_bytes=min(self.memory_budget // 8, _CACHE_BYTES),
        )
        options = LoopOptions(
            max_spectral_points=int(n_spectral),
            kernel=self.kernel,
            dc_offset=self.dc_offset,
            # The indicator over the samples outside the spectral subset, in
            # blocks of a few float64 arrays over the samples (each block
            # gathers its rows of X once per kept hypothesis).
            memory_budget=int(min(
                self.memory_budget, max(_INDICATOR_ARRAYS * 8 * n_samples, _INDICATOR_FLOOR)
            )),
            draw_limit=loop.draw_limit,
            indicator_energy=_INDICATOR_ENERGY,
        )
        rows_type = type("_Rows", (_Rows,), {"n_total": n_samples, "loop": loop})
        lm = dataclasses.replace(loop.lean_model(), points=rows_type)
        data = np.arange(n_samples, dtype=np.float64).reshape(-1, 1)
        stats = _LoopStats()
        params, mask = _lean_scgp(
            lm, data, data.sum(axis=0), threshold, max(1, int(self.max_trials)), 1.0, None,
            make_rng(random_state), False, stats=stats, options=options,
        )
        self.n_trials_ = loop.n_trials
        self.n_skips_no_inliers_ = loop.skips["no_inliers"]
        self.n_skips_invalid_data_ = loop.skips["invalid_data"]
        self.n_skips_invalid_model_ = loop.skips["invalid_model"]
        if loop.n_valid == 0:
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
        if params is None:
            raise ValueError(
                "RANSAC could not find a valid consensus set: no candidate set had "
                f"`min_samples` = {min_samples} inliers."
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
        # The final estimator is fitted on exactly the reported inliers (the
        # loop's last refit may be one reselection behind them; usually it
        # is that fit).
        self.estimator_ = loop.models[loop.fit_rows(np.flatnonzero(mask))]
        self.inlier_mask_ = mask
        scores = stats.indicator if stats.indicator is not None else np.zeros(n_samples)
        self.inlier_scores_ = np.asarray(scores, dtype=np.float64)
        self.ambiguity_ = float(stats.ambiguity)
        self.residual_threshold_ = threshold
        return self
