"""`SCGPEstimator`: robust geometric model fitting as a scikit-learn outlier detector."""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, OutlierMixin
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted, validate_data

from ._validation import check_magnitude, check_numeric, make_rng, naming_arguments
from .affinity import DEFAULT_MEMORY_BUDGET, KERNELS
from .engine import DEFAULT_MAX_SPECTRAL_POINTS, estimate_threshold, fit_model
from .models.base import GeometricModel
from .models.registry import MODEL_NAMES, get_model

__all__ = ["SCGPEstimator", "resolve_model"]


def resolve_model(model: Any, n_columns: int) -> GeometricModel:
    """Instantiate ``model`` for data with ``n_columns`` columns.

    Dimension-generic models (those with an ``n_features`` attribute left
    at None, such as ``Hyperplane()``) are rebuilt for the data's dimension.
    """
    obj = get_model(model)
    if getattr(obj, "n_features", 0) is None:
        if n_columns < 2:
            raise ValueError(
                f"{obj.name} model needs at least 2 features, got {n_columns} feature(s)."
            )
        obj = type(obj)(n_features=n_columns)
    return obj


def _stack_pairs(model: GeometricModel, X: np.ndarray, Y: Any) -> np.ndarray:
    if not model.paired:
        return X
    if Y is None:
        return X
    check_numeric(Y, "y")
    Y = np.asarray(Y, dtype=np.float64)
    if Y.ndim == 3 and Y.shape[1] == 1:
        Y = Y[:, 0, :]
    if Y.ndim != 2 or Y.shape[0] != X.shape[0] or not np.all(np.isfinite(Y)):
        raise ValueError(
            f"y must be a finite array of shape ({X.shape[0]}, d) matching X, got shape {Y.shape}."
        )
    return np.hstack([X, Y])


class SCGPEstimator(OutlierMixin, BaseEstimator):
    """Robust geometric model fitting by Single-Cluster Spectral Graph Partitioning.

    Every hypothesis drawn from a minimal sample votes for every point
    through a kernel of its residual; the dominant singular pair of that
    hypothesis-by-point affinity, thresholded to the set of greatest average
    consensus, selects the inliers (Olson et al., RSS 2005). The model is
    then refit by least squares and the inliers reselected by residual.

    As an outlier detector, ``predict`` gives +1 for inliers and -1 for
    outliers of the fitted model.

    It detects points off **one model**: an outlier is a point far from the
    single line, plane, circle, homography, ... that the inliers share, in
    that model's residual. It is not a density or distance-based outlier
    detector like ``IsolationForest`` or ``LocalOutlierFactor``: a point in
    a dense cluster off the model is an outlier, an isolated point on the
    model an inlier, and data with no such model (or several equally
    strong ones, see ``ambiguity_``) have no meaningful answer.

    Parameters
    ----------
    model : str or GeometricModel, default="hyperplane"
        A registry name (``"line"``, ``"line_nd"``, ``"plane"``,
        ``"hyperplane"``, ``"circle"``, ``"homography"``, ``"affine"``,
        ``"partial_affine"``, ``"fundamental"``, ``"rigid"``) or a model
        object. ``"hyperplane"`` adapts to the number of features.
    residual_threshold : float, default=None
        Inlier threshold in data units (orthogonal distance for lines and
        planes, pixels for image models). None estimates it by least median
        of squares (``2.5 σ``, see `scgp_robust.engine.estimate_threshold`),
        which assumes more than half of the points are inliers.
    n_hypotheses : int, default=200
        Hypothesis budget, including guided resampling rounds.
    kernel : {"gaussian", "binary", "quadratic"}, default="gaussian"
        Kernel turning residuals into affinities; the gaussian width is half
        the threshold.
    discretization : {"optimal", "fast"} or int, default="optimal"
        How the singular vectors become sets (see `scgp_rectangular`).
    dc_offset : {"median", "mean"} or bool, default="median"
        Removal of the chance level of consistency (the paper's DC offset),
        see `scgp_robust.affinity.chance_level`.
        Without it large diffuse sets win as the hypothesis budget grows.
    refine : bool, default=True
        Reselect inliers by residual under the refit model and refit until
        the set stops changing.
    resample_rounds : int, default=2
        Rounds of hypotheses drawn from the points with the highest
        indicator after the first pass.
    max_spectral_points : int, default=4000
        Larger data are subsampled (seeded) for the spectral step; every
        point is still classified by the refit model.
    memory_budget : int, default=268435456
        Bytes allowed for affinity temporaries.
    random_state : int, numpy Generator or None, default=None
        Seed of the hypothesis sampling.
    contamination : "auto" or float in (0, 0.5], default="auto"
        Where ``predict`` cuts, as in ``IsolationForest`` and
        ``LocalOutlierFactor``: ``"auto"`` labels the fitted model's inliers
        (residual within ``residual_threshold_``); a float labels that
        share of the training data with the largest residuals as outliers
        (``offset_`` is that percentile of ``score_samples`` on the
        training data). The fitted model, ``inlier_mask_`` and the scores
        do not depend on it.

    Attributes
    ----------
    model_ : ndarray of shape (P,)
        Parameters of the fitted model (layout documented by the model).
    geometric_model_ : GeometricModel
        The model object used.
    inlier_mask_ : ndarray of shape (n_samples,), bool
        Inliers of the training data.
    inlier_scores_ : ndarray of shape (n_samples,)
        SCGP's continuous point indicator, largest value 1.
    ambiguity_ : float
        Second over first singular value: near 1 means two equally good
        explanations of the data.
    n_hypotheses_ : int
        Hypotheses scored.
    residual_threshold_ : float
        Threshold used.
    offset_ : float
        ``decision_function = score_samples - offset_``; equals
        ``-residual_threshold_`` with ``contamination="auto"``, else the
        ``100 * contamination`` percentile of the training scores.
    n_features_in_ : int
        Number of columns seen in ``fit`` (both images' for paired models).

    See Also
    --------
    SCGPRegressor : drop-in replacement of ``RANSACRegressor``.
    scgp_robust.scgp_rectangular : the spectral step on its own.

    Examples
    --------
    >>> import numpy as np
    >>> from scgp_robust import SCGPEstimator
    >>> rng = np.random.default_rng(0)
    >>> x = rng.uniform(-1, 1, 100)
    >>> inliers = np.c_[x, 0.5 * x + 0.1 + rng.normal(0, 0.01, 100)]
    >>> X = np.vstack([inliers, rng.uniform(-1, 1, (100, 2))])
    >>> est = SCGPEstimator(model="line", residual_threshold=0.03, random_state=0).fit(X)
    >>> bool(est.inlier_mask_[:100].mean() > 0.95)
    True
    """

    _parameter_constraints: dict = {
        "model": [StrOptions(set(MODEL_NAMES)), GeometricModel],
        "residual_threshold": [Interval(Real, 0, None, closed="neither"), None],
        "n_hypotheses": [Interval(Integral, 1, None, closed="left")],
        "kernel": [StrOptions(set(KERNELS))],
        "discretization": [
            StrOptions({"optimal", "fast"}),
            Interval(Integral, 1, None, closed="left"),
        ],
        "dc_offset": [StrOptions({"mean", "median"}), "boolean"],
        "refine": ["boolean"],
        "resample_rounds": [Interval(Integral, 0, None, closed="left")],
        "max_spectral_points": [Interval(Integral, 2, None, closed="left")],
        "memory_budget": [Interval(Integral, 1 << 20, None, closed="left")],
        "random_state": ["random_state", np.random.Generator],
        "contamination": [StrOptions({"auto"}), Interval(Real, 0, 0.5, closed="right")],
    }

    def __init__(
        self,
        model: str | GeometricModel = "hyperplane",
        *,
        residual_threshold: float | None = None,
        n_hypotheses: int = 200,
        kernel: str = "gaussian",
        discretization: str | int = "optimal",
        dc_offset: str | bool = "median",
        refine: bool = True,
        resample_rounds: int = 2,
        max_spectral_points: int = DEFAULT_MAX_SPECTRAL_POINTS,
        memory_budget: int = DEFAULT_MEMORY_BUDGET,
        random_state: Any = None,
        contamination: str | float = "auto",
    ) -> None:
        self.model = model
        self.residual_threshold = residual_threshold
        self.n_hypotheses = n_hypotheses
        self.kernel = kernel
        self.discretization = discretization
        self.dc_offset = dc_offset
        self.refine = refine
        self.resample_rounds = resample_rounds
        self.max_spectral_points = max_spectral_points
        self.memory_budget = memory_budget
        self.random_state = random_state
        self.contamination = contamination

    def fit(self, X: Any, y: Any = None, *, sample_scores: Any = None) -> SCGPEstimator:
        """Fit the model to ``X`` (single-set models) or to pairs ``(X, y)``.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Points; for paired models the source points, or source and
            destination stacked as ``(n_samples, 2 d)`` when ``y`` is None.
        y : array-like of shape (n_samples, d), optional
            Destination points of paired models; ignored by single-set
            models (accepted for pipeline compatibility).
        sample_scores : array-like of shape (n_samples,), optional
            Quality of each point or match (higher is better): hypotheses are
            then drawn progressively from the best ones first.

        Returns
        -------
        self : SCGPEstimator
        """
        self._validate_params()
        check_numeric(X, "X")
        model = get_model(self.model)
        with naming_arguments("X"):
            X = validate_data(self, X, dtype=np.float64, reset=True)
        if model.paired and y is not None:
            data = _stack_pairs(model, X, y)
            self.n_features_in_ = data.shape[1]
        else:
            data = X
        model = resolve_model(self.model, data.shape[1])
        model.validate_data(data)
        check_magnitude(data, "X" if data is X else "X and y")
        n = data.shape[0]
        if n < model.min_samples:
            raise ValueError(
                f"{model.name} model needs at least {model.min_samples} samples, got {n} sample(s)."
            )
        scores = None
        if sample_scores is not None:
            scores = np.asarray(sample_scores, dtype=np.float64)
            if scores.shape != (n,) or not np.all(np.isfinite(scores)):
                raise ValueError(
                    f"sample_scores must be a finite array of shape ({n},), got {scores.shape}."
                )
        rng = make_rng(self.random_state)
        if self.residual_threshold is None:
            threshold = estimate_threshold(model, data, random_state=rng)
        else:
            threshold = float(self.residual_threshold)
        result = fit_model(
            model,
            data,
            residual_threshold=threshold,
            n_hypotheses=self.n_hypotheses,
            kernel=self.kernel,
            discretization=self.discretization,
            dc_offset=self.dc_offset,
            refine=self.refine,
            resample_rounds=self.resample_rounds,
            sample_scores=scores,
            max_spectral_points=self.max_spectral_points,
            memory_budget=self.memory_budget,
            random_state=rng,
        )
        self.geometric_model_ = model
        self.model_ = result.params
        self.inlier_mask_ = result.inlier_mask
        self.inlier_scores_ = result.inlier_scores
        self.ambiguity_ = result.ambiguity
        self.n_hypotheses_ = result.n_hypotheses
        self.residual_threshold_ = threshold
        self._set_offset(data)
        return self

    def _set_offset(self, data: np.ndarray) -> None:
        """``offset_`` from ``contamination``, IsolationForest's rule, on the training data."""
        if self.contamination == "auto":
            self.offset_ = -self.residual_threshold_
        else:
            scores = -self.geometric_model_.residuals(self.model_, data)
            self.offset_ = float(np.percentile(scores, 100.0 * self.contamination))

    def _prepared(self, X: Any, y: Any) -> np.ndarray:
        check_is_fitted(self)
        check_numeric(X, "X")
        model = self.geometric_model_
        if model.paired and y is not None:
            X = np.asarray(X, dtype=np.float64)
            if X.ndim == 3 and X.shape[1] == 1:
                X = X[:, 0, :]
            data = _stack_pairs(model, X, y)
            with naming_arguments("X", "y"):
                return validate_data(self, data, dtype=np.float64, reset=False)
        with naming_arguments("X"):
            return validate_data(self, X, dtype=np.float64, reset=False)

    def residuals(self, X: Any, y: Any = None) -> np.ndarray:
        """Residuals of ``X`` (and ``y`` for paired models) under the fitted model.

        Returns
        -------
        ndarray of shape (n_samples,)
        """
        data = self._prepared(X, y)
        return self.geometric_model_.residuals(self.model_, data)

    def score_samples(self, X: Any, y: Any = None) -> np.ndarray:
        """Negated residuals: the higher, the more of an inlier.

        Returns
        -------
        ndarray of shape (n_samples,)
        """
        return -self.residuals(X, y)

    def decision_function(self, X: Any, y: Any = None) -> np.ndarray:
        """Threshold minus residual: positive for inliers, negative for outliers.

        Returns
        -------
        ndarray of shape (n_samples,)
        """
        return self.score_samples(X, y) - self.offset_

    def predict(self, X: Any, y: Any = None) -> np.ndarray:
        """+1 for inliers of the fitted model, -1 for outliers.

        Returns
        -------
        ndarray of shape (n_samples,), int
        """
        inlier = self.decision_function(X, y) >= 0
        return np.where(inlier, 1, -1)

    def fit_predict(self, X: Any, y: Any = None, **kwargs: Any) -> np.ndarray:
        """Fit, then label the training data (+1 inlier, -1 outlier).

        Returns
        -------
        ndarray of shape (n_samples,), int
        """
        return self.fit(X, y, **kwargs).predict(X, y if get_model(self.model).paired else None)

    def __sklearn_tags__(self):  # noqa: D105 - scikit-learn's tag protocol
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = False
        tags.non_deterministic = False
        return tags
