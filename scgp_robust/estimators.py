"""`SCGPEstimator`: robust geometric model fitting as a scikit-learn outlier detector."""

from __future__ import annotations

import functools
import math
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, OutlierMixin
from sklearn.utils._param_validation import Interval, StrOptions, validate_parameter_constraints
from sklearn.utils.validation import check_is_fitted, validate_data

from ._threads import fit_with_n_jobs
from ._validation import (
    NoModelFoundError,
    as_image_point_pairs,
    check_magnitude,
    check_numeric,
    make_rng,
    naming_arguments,
)
from .affinity import DEFAULT_MEMORY_BUDGET, KERNELS
from .engine import DEFAULT_MAX_SPECTRAL_POINTS, estimate_threshold, fit_model
from .engine_fast import DEFAULT_CONFIDENCE, DEFAULT_MAX_ITERS, fit_correspondences
from .models.affine import Affine2D, PartialAffine2D
from .models.base import GeometricModel
from .models.fundamental import FundamentalMatrix
from .models.homography import Homography
from .models.registry import MODEL_NAMES, get_model
from .plane_fit import PLANE_CONFIDENCE, PLANE_HYPOTHESES, PLANE_ITERATIONS, fit_plane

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


#: Hypothesis budget of `fit_model` when ``n_hypotheses="auto"``.
_GENERIC_HYPOTHESES = 200


def _correspondence_loop(model: Any) -> tuple[str, GeometricModel] | None:
    """The engine's correspondence loop that fits ``model``, and the model it fits, or None.

    The paired 2-D models by name run `scgp_robust.engine_fast`'s loop (the
    one the OpenCV adapters run), with the residual that loop thresholds:
    for homographies cv2's forward error, so ``"homography"`` becomes
    ``Homography(residual="reprojection")``. A model object runs it only
    when it is exactly the configuration the loop implements (default
    tolerances, forward error); any other configuration (a symmetric
    error, another degeneracy tolerance, the 8-point solver, a subclass)
    is the user's explicit choice and runs `fit_model` (the same loop,
    through the model's own methods).
    """
    if isinstance(model, str):
        key = model.lower()
        if key == "homography":
            return "homography", Homography(residual="reprojection")
        if key == "fundamental":
            return "fundamental", FundamentalMatrix()
        if key == "affine":
            return "affine", Affine2D()
        if key in ("partial_affine", "similarity"):
            return "partial_affine", PartialAffine2D()
        return None
    kind = type(model)
    if kind is Homography and (
        model.residual == "reprojection"
        and model.degeneracy_tol == 1e-2
        and model.allow_reflection
    ):
        return "homography", model
    if kind is FundamentalMatrix and model.method == "7point" and model.degeneracy_tol == 1e-2:
        return "fundamental", model
    if kind is Affine2D and model.degeneracy_tol == 1e-2:
        return "affine", model
    if kind is PartialAffine2D:
        return "partial_affine", model
    return None


def _is_finite_float64_matrix(X: Any) -> bool:
    """``X`` is a non-empty 2-D float64 ndarray of finite values (validation would keep it)."""
    if type(X) is not np.ndarray or X.dtype != np.float64 or X.ndim != 2 or 0 in X.shape:
        return False
    # One sum checks every value (a NaN or inf makes it non-finite); a finite
    # sum that overflows only sends the array through the full validation.
    with np.errstate(over="ignore", invalid="ignore"):
        return math.isfinite(float(X.sum()))


def _image_pairs(model: GeometricModel, X: Any, Y: Any) -> np.ndarray | None:
    """``[X | Y]`` as one new ``(N, 4)`` float64 array for the paired 2-D image models, else None.

    Their points come in every layout the OpenCV adapters take (``(N, 2)``,
    ``(N, 1, 2)``, ``(1, N, 2)``; homogeneous ``(N, 3)`` for homographies
    and fundamental matrices), through the adapters' own conversion
    (`scgp_robust._validation.as_image_point_pairs`), so both entry points
    read a point set the same way. Values are finite.
    """
    if not (model.paired and model.n_columns == 4):
        return None
    check_numeric(X, "X")
    check_numeric(Y, "y")
    # scikit-learn takes object arrays of numbers (check_numeric vetted them).
    X, Y = (
        v.astype(np.float64) if isinstance(v, np.ndarray) and v.dtype == object else v
        for v in (X, Y)
    )
    a, b = as_image_point_pairs(
        X, Y, homogeneous=isinstance(model, (Homography, FundamentalMatrix)), names=("X", "y")
    )
    data = np.empty((a.shape[0], 4))
    data[:, 0:2] = a
    data[:, 2:4] = b
    return data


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


_PLAIN_TYPES = (str, int, float, bool, type(None))


def _check_constraints(cls: type, params: dict[str, Any]) -> None:
    """``BaseEstimator._validate_params`` without `get_params`: the constrained values only."""
    validate_parameter_constraints(cls._parameter_constraints, params, caller_name=cls.__name__)


@functools.lru_cache(maxsize=256)
def _plain_values_pass(
    cls: type, names: tuple[str, ...], typed: tuple[tuple[type, Any], ...]
) -> None:
    """`_check_constraints` of plain values, remembered once passed (a failure raises, uncached)."""
    _check_constraints(cls, {name: value for name, (_, value) in zip(names, typed, strict=True)})


class SCGPEstimator(OutlierMixin, BaseEstimator):
    """Robust geometric model fitting by Single-Cluster Spectral Graph Partitioning.

    Every hypothesis drawn from a minimal sample votes for every point
    through a kernel of its residual; the dominant singular pair of that
    hypothesis-by-point affinity, thresholded to the set of greatest average
    consensus, selects the inliers (Olson et al., RSS 2005). The model is
    then refit by least squares and the inliers reselected by residual.
    Every model runs the engine's one loop (`scgp_robust.engine_fast`),
    the one the OpenCV and Open3D adapters run: rounds of minimal samples
    until RANSAC's confidence bound is met (at most ``n_hypotheses``),
    SCGP's selection as the seed of refits and local optimization.

    As an outlier detector, ``predict`` gives +1 for inliers and -1 for
    outliers of the fitted model.

    The paired 2-D models (``"homography"``, ``"fundamental"``,
    ``"affine"``, ``"partial_affine"``/``"similarity"``) run the engine's
    correspondence loop, the one `scgp_robust.opencv` runs: the same
    ``random_state`` and threshold give the same model and inliers as
    ``find_homography(src, dst, cv2.RANSAC, t, random_state=s)`` (and its
    siblings), at about the same speed. For them the loop compares
    candidates by a truncated-quadratic consensus and polishes the winner
    by reweighted least squares (F last by Levenberg-Marquardt on the
    rank-2 manifold), with the adapters' settings:
    ``kernel``, ``discretization``, ``dc_offset``, ``refine``,
    ``resample_rounds``, ``max_spectral_points`` and ``memory_budget``
    (`scgp_robust.engine.fit_model`'s options, which every other model
    takes) do not apply to them.

    ``model="plane"`` runs the pipeline of `scgp_robust.open3d.segment_plane`
    (`scgp_robust.plane_fit.fit_plane`: SCGP's planes seed a consensus loop
    that ends at the plane of greatest consensus): the same points,
    threshold and ``random_state`` give the same plane (up to sign: here
    the model's canonical one) and inliers as ``segment_plane(X, t,
    seed=random_state)``. ``n_hypotheses`` is its ``num_iterations``
    (``"auto"``: 1000, stopping earlier at RANSAC's bound with Open3D's
    confidence); ``inlier_scores_`` is the gaussian kernel of each point's
    distance to the plane; `fit_model`'s options do not apply.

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
        planes; for image models pixels of the destination image: cv2's
        forward error ``||dst - H src||`` for homographies and affine maps,
        the Sampson distance for fundamental matrices). None estimates it
        by least median of squares (``2.5 σ``, see
        `scgp_robust.engine.estimate_threshold`), which assumes more than
        half of the points are inliers.
    n_hypotheses : int or "auto", default="auto"
        Hypothesis budget: at most that many minimal samples that give a
        hypothesis, fewer once RANSAC's confidence bound is met (0.99; for
        single-set models on the share of inliers above chance, the points a
        wrong model holds by chance not counted). ``"auto"``: 200; for the
        paired 2-D models cv2's ``maxIters`` default, 2000, or 1000 for
        fundamental matrices, and cv2's confidence (0.995 for homographies).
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
        the set stops changing (with local optimization of each new best);
        False: the paper's SCGP, the fit of the spectral selection.
    resample_rounds : int, default=2
        0: the paper's single spectral pass over all ``n_hypotheses``
        (no stopping rule). Otherwise rounds follow the confidence bound,
        a quarter of each round's samples guided by SCGP's point indicator.
    max_spectral_points : int, default=4000
        Larger data are subsampled (seeded) for the spectral step; every
        point is still classified by the refit model.
    memory_budget : int, default=268435456
        Bytes of the blocks of a model's own residuals (all threads
        together) and of the column blocks in which the indicator over the
        samples outside the spectral subsample is summed; the loop's
        float32 affinity is at most 96 hypotheses by
        ``min(n_samples, max_spectral_points)`` besides.
        The paired 2-D models' settings do not use it.
    n_jobs : int or None, default=None
        Threads that build the blocks of a model's own residuals (models
        other than the closed-form lines, planes and paired 2-D models;
        scikit-learn's reading:
        None is 1 unless inside ``joblib.parallel_config``, -1 all CPUs,
        at most 4); ``OMP_NUM_THREADS`` and threadpoolctl's limits still
        cap it. The result does not depend on it.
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
        Parameters of the fitted model (layout documented by the model;
        e.g. row-major ``H`` with ``H[2, 2] = 1``).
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
        Hypotheses scored (the paired 2-D models: minimal samples drawn).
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
        "n_hypotheses": [Interval(Integral, 1, None, closed="left"), StrOptions({"auto"})],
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
        "n_jobs": [Integral, None],
    }

    def __init__(
        self,
        model: str | GeometricModel = "hyperplane",
        *,
        residual_threshold: float | None = None,
        n_hypotheses: int | str = "auto",
        kernel: str = "gaussian",
        discretization: str | int = "optimal",
        dc_offset: str | bool = "median",
        refine: bool = True,
        resample_rounds: int = 2,
        max_spectral_points: int = DEFAULT_MAX_SPECTRAL_POINTS,
        memory_budget: int = DEFAULT_MEMORY_BUDGET,
        random_state: Any = None,
        contamination: str | float = "auto",
        n_jobs: int | None = None,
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
        self.n_jobs = n_jobs

    def _validate_params(self) -> None:
        """scikit-learn's parameter validation, memoized for plain values.

        The check (about 65 µs, half of it `get_params`' signature
        inspection) is a pure function of the values and was half the time
        of a small homography fit by a new estimator, as a loop over image
        pairs makes them: tuples of plain values that passed are remembered
        (`_plain_values_pass`), other values are checked every time.
        """
        names = tuple(self._parameter_constraints)
        values = tuple(getattr(self, name) for name in names)
        if all(type(v) in _PLAIN_TYPES for v in values):
            # The types too: 1 == 1.0 == True, but only some of them are valid.
            _plain_values_pass(type(self), names, tuple((type(v), v) for v in values))
        else:
            _check_constraints(type(self), dict(zip(names, values, strict=True)))

    @fit_with_n_jobs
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
        # The parameters were validated by `fit_with_n_jobs`.
        check_numeric(X, "X")
        model = get_model(self.model)
        data = _image_pairs(model, X, y) if y is not None else None
        if data is not None:
            # Validated and converted (any of OpenCV's layouts): what
            # validate_data would record for the stacked (N, 4) array.
            self.n_features_in_ = 4
            self.__dict__.pop("feature_names_in_", None)
        else:
            if _is_finite_float64_matrix(X):
                # What validate_data does to such an array (it returns it as
                # is): its bookkeeping alone costs as much as a small fit.
                self.n_features_in_ = X.shape[1]
                self.__dict__.pop("feature_names_in_", None)
            else:
                with naming_arguments("X"):
                    X = validate_data(self, X, dtype=np.float64, reset=True)
            data = X
            if model.paired and y is not None:
                data = _stack_pairs(model, X, y)
                self.n_features_in_ = data.shape[1]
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
        loop = _correspondence_loop(self.model) if data.shape[1] == 4 else None
        if loop is not None:
            model = loop[1]
        if self.residual_threshold is None:
            rng = make_rng(self.random_state)
            threshold = estimate_threshold(model, data, random_state=rng)
        else:
            # The seed itself, not a generator made from it, so that an int
            # seed draws the stream the OpenCV adapters draw for it.
            rng = self.random_state
            threshold = float(self.residual_threshold)
        if loop is not None:
            self._fit_correspondences(loop[0], model, data, threshold, scores, rng)
            return self
        if isinstance(self.model, str) and self.model.lower() == "plane":
            self._fit_plane(model, data, threshold, scores, rng)
            return self
        result = fit_model(
            model,
            data,
            residual_threshold=threshold,
            n_hypotheses=(
                _GENERIC_HYPOTHESES if self.n_hypotheses == "auto" else self.n_hypotheses
            ),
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
        self._set_fitted(model, result.params, result.inlier_mask, result.inlier_scores,
                         result.ambiguity, result.n_hypotheses, threshold, data)
        return self

    def _fit_correspondences(
        self,
        name: str,
        model: GeometricModel,
        data: np.ndarray,
        threshold: float,
        scores: np.ndarray | None,
        random_state: Any,
    ) -> None:
        """Fit a paired 2-D model with the engine's correspondence loop and set the attributes."""
        auto = self.n_hypotheses == "auto"
        max_iters = DEFAULT_MAX_ITERS[name] if auto else self.n_hypotheses
        fit = fit_correspondences(
            name,
            data[:, 0:2],
            data[:, 2:4],
            threshold=threshold,
            max_iters=int(max_iters),
            confidence=DEFAULT_CONFIDENCE[name],
            scores=scores,
            random_state=random_state,
            names=("X", "y"),
        )
        # (The loop returns no F whose inliers lie on one 3-D line.)
        if fit.params is None or fit.indicator is None:
            raise NoModelFoundError(
                f"no {model.name} model was found: no minimal sample of {model.min_samples} "
                "points gave a model with that many inliers within the residual threshold "
                f"{threshold:g}; the data may be degenerate (all points identical or "
                "collinear in one image), or consider a larger threshold."
            )
        params = fit.params.reshape(-1)
        if name == "fundamental":
            # The model's layout: unit Frobenius norm, largest entry positive
            # (the adapter scales to F[2, 2] = 1 as cv2 does; same matrix).
            params = params / np.linalg.norm(params)
            if params[int(np.argmax(np.abs(params)))] < 0:
                params = -params
        self._set_fitted(model, params, fit.inlier_mask, fit.indicator, fit.ambiguity,
                         fit.n_samples, threshold, data)

    def _fit_plane(
        self,
        model: GeometricModel,
        data: np.ndarray,
        threshold: float,
        scores: np.ndarray | None,
        random_state: Any,
    ) -> None:
        """Fit a plane with the pipeline `scgp_robust.open3d.segment_plane` runs; set attributes.

        ``n_hypotheses`` is its ``num_iterations`` (``"auto"``: Open3D's
        1000); SCGP's seeds use at most `PLANE_HYPOTHESES` of them.
        ``inlier_scores_`` is the gaussian kernel of each point's distance
        to the plane (width half the threshold, the affinity's
        kernel): the consensus indicator of the one winning hypothesis.
        """
        iters = PLANE_ITERATIONS if self.n_hypotheses == "auto" else int(self.n_hypotheses)
        found = fit_plane(
            data,
            threshold,
            rng=make_rng(random_state),
            n_hypotheses=min(PLANE_HYPOTHESES, iters),
            max_iters=iters,
            confidence=PLANE_CONFIDENCE,
            **({} if scores is None else {"sample_scores": scores}),
        )
        if np.count_nonzero(found.mask) < model.min_samples:
            raise NoModelFoundError(
                f"no plane model has at least {model.min_samples} inliers within the residual "
                f"threshold {threshold:g}: the points may be degenerate (all identical or "
                "collinear), or consider a larger threshold."
            )
        residuals = model.residuals(found.params, data)
        with np.errstate(over="ignore", under="ignore"):
            scores_ = np.exp(-2.0 * (residuals / threshold) ** 2)
        self._set_fitted(model, found.params, found.mask, scores_, found.ambiguity,
                         found.n_hypotheses, threshold, data)

    def _set_fitted(
        self,
        model: GeometricModel,
        params: np.ndarray,
        mask: np.ndarray,
        scores: np.ndarray,
        ambiguity: float,
        n_hypotheses: int,
        threshold: float,
        data: np.ndarray,
    ) -> None:
        """The fitted attributes, the same whichever loop found the model."""
        self.geometric_model_ = model
        self.model_ = params
        self.inlier_mask_ = mask
        self.inlier_scores_ = scores
        self.ambiguity_ = ambiguity
        self.n_hypotheses_ = n_hypotheses
        self.residual_threshold_ = threshold
        self._set_offset(data)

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
        pairs = _image_pairs(model, X, y) if y is not None else None
        if pairs is not None:
            with naming_arguments("X", "y"):
                return validate_data(self, pairs, dtype=np.float64, reset=False)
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
