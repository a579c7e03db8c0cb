"""A scikit-image-compatible ``ransac`` backed by SCGP.

`ransac` has the signature and return contract of
``skimage.measure.ransac``, so switching is one import::

    # from skimage.measure import ransac
    from scgp_robust.skimage import ransac

    model, inliers = ransac((src, dst), AffineTransform, 3, 2.0, rng=0)

The model classes with an SCGP model of the same residuals run on the
vectorized models of `scgp_robust.models`: ``LineModelND`` (any dimension),
``CircleModel``, and, for 2-D points, ``ProjectiveTransform``,
``AffineTransform`` and ``SimilarityTransform``, and ``EuclideanTransform``
for 3-D points. Every other class -- ``EllipseModel``, 2-D
``EuclideanTransform``, subclasses, user classes with the skimage model
API -- runs through a generic wrapper around the class's own
``from_estimate`` (or deprecated ``estimate``) and ``residuals``, so any
skimage-style model works. Either way the returned model is an instance of
``model_class`` estimated by ``model_class`` itself on SCGP's inliers.

scikit-image is an optional dependency (``pip install scgp_robust[skimage]``,
also part of the ``demo`` extra), imported only when `ransac` is called.

Differences from scikit-image, on purpose
-----------------------------------------
* ``max_trials`` bounds the number of SCGP hypotheses (at most 500 are
  drawn: each votes for every point, so few suffice); ``stop_sample_num``,
  ``stop_residuals_sum`` and ``stop_probability`` are validated as
  scikit-image validates them and otherwise ignored (there is no RANSAC
  stopping rule).
* ``initial_inliers`` are not fitted as the first trial: the first
  hypotheses are drawn from them (progressive sampling).
* The inliers are SCGP's (points with residual strictly below
  ``residual_threshold`` under the refit model), and the model is
  ``model_class`` estimated on them; scikit-image returns the consensus set
  of its best minimal-sample model and the model estimated on that set.
* Data that an SCGP model would use must be finite (a ``ValueError``
  otherwise); scikit-image passes NaN on to the model class.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ._validation import NoModelFoundError
from .models.base import GeometricModel

__all__ = ["ransac"]

_EXTRA_HINT = (
    "install it with `pip install scgp_robust[skimage]` (or the `demo` extra, which includes it)"
)

#: Upper bound on the SCGP hypotheses drawn for any ``max_trials``.
MAX_HYPOTHESES = 500


def _skimage() -> tuple[Any, Any]:
    """Import skimage.measure and skimage.transform, or raise an ImportError naming the extra."""
    try:
        import skimage.measure as measure
        import skimage.transform as transform
    except ImportError as exc:
        raise ImportError(f"scgp_robust.skimage needs scikit-image; {_EXTRA_HINT}.") from exc
    return measure, transform


# --------------------------------------------------------------------------
# The model class's own estimation, in the API it has
# --------------------------------------------------------------------------


def _estimator(model_class: Any, measure: Any) -> Callable[..., Any]:
    """``model_class.from_estimate``, checked as scikit-image 0.26 checks it.

    `ransac` has already passed the class through scikit-image's
    ``add_from_estimate`` where it exists (which wraps a class that has only
    the deprecated ``estimate`` method, with a FutureWarning, and raises
    TypeError for a class with neither); its ``RansacModelProtocol`` check
    follows here, so the messages are scikit-image's. Older versions (no
    ``from_estimate`` anywhere) get the same behaviour from the fallback.
    """
    protocol = getattr(getattr(measure, "fit", None), "RansacModelProtocol", None)
    if protocol is not None:
        if not isinstance(model_class, protocol):
            raise TypeError(
                f"`model_class` {model_class} should be of (protocol) type RansacModelProtocol"
            )
        return model_class.from_estimate
    if not hasattr(model_class, "residuals"):
        raise TypeError(f"`model_class` {model_class} must have a `residuals` method.")
    if hasattr(model_class, "from_estimate"):
        return model_class.from_estimate
    if not hasattr(model_class, "estimate"):
        raise TypeError(
            f"Class {model_class} must have `from_estimate` class method or `estimate` method."
        )

    def from_estimate(*arrays: np.ndarray) -> Any:
        instance = model_class()
        return instance if instance.estimate(*arrays) else None

    return from_estimate


# --------------------------------------------------------------------------
# Model classes with an SCGP model of the same residuals
# --------------------------------------------------------------------------


def _native_model(model_class: Any, arrays: list[np.ndarray], measure: Any, transform: Any):
    """The SCGP model with ``model_class``'s residuals on these data, or None.

    Only the exact scikit-image classes are mapped (a subclass may override
    ``residuals``), and only where the data have the layout the SCGP model
    needs: residuals must be the same function, in the same units, for the
    threshold to mean the same thing.
    """
    from .models.affine import Affine2D, PartialAffine2D
    from .models.circle import Circle2D
    from .models.homography import Homography
    from .models.line import LineND
    from .models.rigid import Rigid3D

    cols = [a.shape[1] if a.ndim == 2 else None for a in arrays]
    if len(arrays) == 1:
        if model_class is measure.LineModelND and cols[0] is not None and cols[0] >= 2:
            return LineND()  # distance to the line in R^d
        if model_class is measure.CircleModel and cols[0] == 2:
            return Circle2D()  # | ||x - c|| - r |
        return None
    if len(arrays) != 2 or cols[0] is None or cols[0] != cols[1]:
        return None
    # Transforms' residuals are the forward error ||T(src) - dst||.
    if cols[0] == 2:
        if model_class is transform.ProjectiveTransform:
            return Homography(residual="reprojection")
        if model_class is transform.AffineTransform:
            return Affine2D()
        if model_class is transform.SimilarityTransform:
            return PartialAffine2D()  # rotation, uniform scale, translation
    if cols[0] == 3 and model_class is transform.EuclideanTransform:
        return Rigid3D()
    return None


class _IndexedModel(GeometricModel):
    """A `GeometricModel` over row indices, for the engine.

    The engine sees one column, the row index of each data point, so the
    caller's arrays reach the model class and the validity callbacks exactly
    as scikit-image passes them (their own dtype and layout, as a tuple of
    arrays), whatever their shape. Two back ends:

    * ``native`` (an SCGP model): hypotheses, fits and residuals are that
      model's, on the float64 stack of the data;
    * generic (``native`` None): each hypothesis is a ``model_class``
      instance from its own ``from_estimate``, kept in a list, and its
      parameter vector is its index in that list (the engine only stores,
      compares and hands back parameters, so an index is enough).

    Samples have the caller's ``min_samples`` points. ``is_data_valid`` and
    ``is_model_valid`` reject samples as scikit-image does, before the
    sample counts as a hypothesis.
    """

    name = "skimage"
    paired = False

    def __init__(
        self,
        arrays: list[np.ndarray],
        estimate: Callable[..., Any],
        sample_size: int,
        native: GeometricModel | None,
        stacked: np.ndarray | None,
        is_data_valid: Callable[..., Any] | None,
        is_model_valid: Callable[..., Any] | None,
    ) -> None:
        self.arrays = arrays
        self.estimate = estimate
        self.native = native
        self.stacked = stacked
        self.is_data_valid = is_data_valid
        self.is_model_valid = is_model_valid
        self.min_samples = int(sample_size)
        # A sample of the native minimal size is solved by the native
        # minimal solver; a larger one by its least squares, as
        # scikit-image estimates a model from min_samples points.
        self.minimal = native is not None and sample_size == native.min_samples
        self.max_solutions = native.max_solutions if self.minimal else 1
        self.instances: list[Any] = []
        # Generic sample models estimated for is_model_valid, reused by solve_minimal.
        self._pending: dict[tuple[int, ...], Any] = {}

    @property
    def n_columns(self) -> int:
        """One column: the row index."""
        return 1

    def __eq__(self, other: object) -> bool:
        return self is other

    def __hash__(self) -> int:
        return id(self)

    @staticmethod
    def _index(data: np.ndarray) -> np.ndarray:
        return np.asarray(data)[..., 0].astype(np.intp)

    def _subset(self, rows: np.ndarray) -> list[np.ndarray]:
        return [a[rows] for a in self.arrays]

    def _register(self, instance: Any) -> np.ndarray:
        if not instance:
            return np.full(1, np.nan)
        self.instances.append(instance)
        return np.array([float(len(self.instances) - 1)])

    def instance(self, params: np.ndarray) -> Any:
        """The generic back end's ``model_class`` instance of ``params``."""
        return self.instances[int(np.asarray(params).ravel()[0])]

    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        idx = self._index(samples)
        bad = np.zeros(idx.shape[0], dtype=bool)
        # scikit-image's order: is_data_valid on every sample first, then
        # the estimate (here the native degeneracy test stands for a failed
        # estimate), then is_model_valid on the estimated model.
        if self.is_data_valid is not None:
            for i in range(idx.shape[0]):
                bad[i] = not self.is_data_valid(*self._subset(idx[i]))
        if self.minimal and not bad.all():
            keep = np.flatnonzero(~bad)
            bad[keep] = np.asarray(self.native.is_degenerate(self.stacked[idx[keep]]), dtype=bool)
        if self.is_model_valid is not None:
            for i in np.flatnonzero(~bad):
                sub = self._subset(idx[i])
                sk = self.estimate(*sub)
                if not sk or not self.is_model_valid(sk, *sub):
                    bad[i] = True
                elif self.native is None:
                    self._pending[tuple(idx[i].tolist())] = sk
        return bad

    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        idx = self._index(samples)
        if self.minimal:
            return self.native.solve_minimal(self.stacked[idx])
        if self.native is not None:
            # Samples that do not solve are dropped (the engine allows it).
            fits = [self.native.fit(self.stacked[r]) for r in idx]
            rows = [np.asarray(f, dtype=np.float64) for f in fits if f is not None]
            return np.array(rows) if rows else np.empty((0, 0))
        rows = []
        for r in idx:
            key = tuple(r.tolist())
            sk = self._pending.pop(key) if key in self._pending else self.estimate(*self._subset(r))
            rows.append(self._register(sk))
        self._pending.clear()
        return np.array(rows, dtype=np.float64).reshape(len(rows), -1)

    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        idx = self._index(data)
        if self.native is not None:
            return self.native.fit(self.stacked[idx], weights)
        if weights is not None:
            # The model class takes no weights: its points are those with any.
            idx = idx[np.asarray(weights) > 0]
        if idx.size < self.min_samples:
            return None
        p = self._register(self.estimate(*self._subset(idx)))
        return None if np.isnan(p[0]) else p

    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        idx = self._index(data)
        if self.native is not None:
            return self.native.residuals(params, self.stacked[idx])
        p = np.asarray(params, dtype=np.float64)
        single = p.ndim == 1
        batch = p.reshape(1, -1) if single else p
        sub = self._subset(idx)
        out = np.empty((batch.shape[0], idx.size))
        for i, row in enumerate(batch):
            if not np.isfinite(row[0]):
                out[i] = np.inf
                continue
            r = np.abs(np.asarray(self.instance(row).residuals(*sub), dtype=np.float64))
            # A NaN residual matches nothing (scikit-image's `r < t` is False for it).
            out[i] = np.where(np.isnan(r), np.inf, r).reshape(-1)
        return out[0] if single else out

    def refine(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        if self.native is None:
            return params
        return self.native.refine(params, self.stacked[self._index(data)])


# --------------------------------------------------------------------------
# ransac
# --------------------------------------------------------------------------


def _as_arrays(data: Any) -> list[np.ndarray]:
    """The data as scikit-image reads them: one array, or a tuple/list of arrays."""
    seq = list(data) if isinstance(data, (tuple, list)) else [data]
    if not seq:
        raise ValueError("data must be an array or a non-empty tuple of arrays.")
    arrays = [np.asarray(d) for d in seq]
    if any(a.ndim == 0 for a in arrays):
        raise ValueError("data arrays must have one row per data point, got a scalar.")
    n = len(arrays[0])
    if any(len(a) != n for a in arrays):
        lengths = ", ".join(str(len(a)) for a in arrays)
        raise ValueError(f"data arrays must have the same number of rows, got {lengths}.")
    return arrays


def _check_number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"`{name}` must be a number, got {value!r}.")
    v = float(value)
    if math.isnan(v):
        raise ValueError(f"`{name}` must not be NaN.")
    return v


def _no_model() -> tuple[None, None]:
    # scikit-image's words and warning class, so code that filters it still does.
    warnings.warn("No inliers found. Model not fitted", stacklevel=3)
    return None, None


def ransac(
    data: Any,
    model_class: Any,
    min_samples: int,
    residual_threshold: float,
    is_data_valid: Callable[..., Any] | None = None,
    is_model_valid: Callable[..., Any] | None = None,
    max_trials: float = 100,
    stop_sample_num: float = np.inf,
    stop_residuals_sum: float = 0,
    stop_probability: float = 1,
    rng: Any = None,
    initial_inliers: Sequence[bool] | np.ndarray | None = None,
) -> tuple[Any, np.ndarray | None]:
    """Fit a model to data robustly with SCGP, with ``skimage.measure.ransac``'s contract.

    Parameters
    ----------
    data : array or tuple/list of arrays, each with N rows
        As in scikit-image: one array for the measure models, ``(src, dst)``
        for transforms (each data array is passed to the model class and to
        the callbacks as a separate argument). Not modified.
    model_class : type
        A class with the scikit-image model API: a ``from_estimate`` class
        method (or the deprecated ``estimate`` method) and ``residuals``.
    min_samples : int
        Points per sample, in ``(0, N]``. Samples of an SCGP model's minimal
        size use its minimal solver; larger samples its least squares;
        smaller ones (and classes without an SCGP model) the class's own
        ``from_estimate``.
    residual_threshold : float
        A point is an inlier when its residual is strictly below this
        (>= 0; 0 admits no point, ``inf`` every point). Also sets the SCGP
        kernel width.
    is_data_valid : callable, optional
        ``is_data_valid(*random_data) -> bool``; False rejects the sample.
    is_model_valid : callable, optional
        ``is_model_valid(model, *random_data) -> bool`` with ``model`` the
        ``model_class`` estimate of the sample; False rejects it. Also
        checked on the final model (a warning if it fails, as scikit-image).
    max_trials : int, default 100
        Upper bound on SCGP hypotheses (at most `MAX_HYPOTHESES`); 0 fits nothing.
    stop_sample_num, stop_residuals_sum, stop_probability
        Validated as scikit-image does (``stop_probability`` in [0, 1]);
        SCGP has no RANSAC stopping rule.
    rng : {numpy.random.Generator, int, None}, optional
        As in scikit-image (``numpy.random.default_rng(rng)``): the same
        seed gives the same result.
    initial_inliers : array-like of bool, shape (N,), optional
        Points to draw the first hypotheses from.

    Returns
    -------
    model : model_class instance or None
        ``model_class`` estimated on the inliers (what its
        ``from_estimate`` returns, so a falsy ``FailedEstimation`` if that
        fails). None when no inliers were found (with a UserWarning
        "No inliers found. Model not fitted", as scikit-image).
    inliers : ndarray of shape (N,), bool, or None
        Points whose residual under SCGP's refit model is below the threshold.

    Raises
    ------
    ValueError
        For arguments scikit-image rejects (``min_samples`` outside
        ``(0, N]``, negative threshold or ``max_trials``,
        ``stop_probability`` outside [0, 1], ``initial_inliers`` of the
        wrong length) and for mismatched or (where an SCGP model is used)
        non-finite data.
    TypeError
        When ``model_class`` lacks the model API (scikit-image's check).
    ImportError
        When scikit-image is not installed.

    Examples
    --------
    >>> import numpy as np
    >>> from skimage.measure import CircleModel
    >>> t = np.linspace(0, 2 * np.pi, 50)
    >>> xy = np.column_stack([3 + 2 * np.cos(t), 1 + 2 * np.sin(t)])
    >>> xy[:5] = [[40, 40], [-9, 3], [0, 30], [25, -4], [11, 11]]
    >>> model, inliers = ransac(xy, CircleModel, 3, 0.1, rng=0)
    >>> np.round(model.center, 6), round(float(model.radius), 6), int(inliers.sum())
    (array([3., 1.]), 2.0, 45)
    """
    measure, transform = _skimage()
    arrays = _as_arrays(data)
    n = len(arrays[0])
    if (
        isinstance(min_samples, bool)
        or not isinstance(min_samples, numbers.Integral)
        or not 0 < int(min_samples) <= n
    ):
        raise ValueError(
            f"`min_samples` must be an integer in range (0, {n}], got {min_samples!r}."
        )
    min_samples = int(min_samples)
    threshold = _check_number(residual_threshold, "residual_threshold")
    if threshold < 0:
        raise ValueError("`residual_threshold` must be greater than zero")
    trials = _check_number(max_trials, "max_trials")
    if trials < 0:
        raise ValueError("`max_trials` must be greater than zero")
    stop_probability = _check_number(stop_probability, "stop_probability")
    if not 0 <= stop_probability <= 1:
        raise ValueError("`stop_probability` must be in range [0, 1]")
    _check_number(stop_sample_num, "stop_sample_num")
    _check_number(stop_residuals_sum, "stop_residuals_sum")
    scores = None
    if initial_inliers is not None:
        initial = np.asarray(initial_inliers)
        if initial.ndim != 1 or len(initial) != n:
            raise ValueError(
                f"initial_inliers must be a vector of {n} booleans (one per data point), "
                f"got shape {initial.shape}."
            )
        scores = initial.astype(np.float64)
    generator = np.random.default_rng(rng)
    add_from_estimate = getattr(getattr(measure, "fit", None), "add_from_estimate", None)
    original_class = model_class
    if add_from_estimate is not None:
        # Called here, not in a helper: its FutureWarning's stacklevel then
        # points at our caller's line, as it does for skimage's ransac.
        model_class = add_from_estimate(model_class)
    estimate = _estimator(model_class, measure)

    native = _native_model(original_class, arrays, measure, transform)
    if native is not None and min_samples < native.min_samples:
        native = None  # fewer points than it needs: the class's own estimate decides
    stacked = None
    if native is not None:
        stacked = np.hstack([a.astype(np.float64) for a in arrays])
        if not np.all(np.isfinite(stacked)):
            raise ValueError(
                f"data must be finite for {model_class.__name__}; got NaN or infinite values."
            )
        native.validate_data(stacked)
    model = _IndexedModel(
        arrays, estimate, min_samples, native, stacked, is_data_valid, is_model_valid
    )
    if trials < 1 or threshold == 0:
        # No trial, or no residual is below 0: scikit-image ends with no inliers.
        return _no_model()
    index = np.arange(n, dtype=np.float64)[:, None]

    if math.isinf(threshold):
        # Every point is an inlier of any model: the first valid sample decides.
        from .hypotheses import draw_hypotheses

        order = None if scores is None else np.argsort(-scores, kind="stable")
        if draw_hypotheses(model, index, 1, generator, order=order).shape[0] == 0:
            return _no_model()
        mask = np.ones(n, dtype=bool)
    else:
        from .engine import fit_model

        try:
            result = fit_model(
                model,
                index,
                residual_threshold=threshold,
                n_hypotheses=int(min(trials, MAX_HYPOTHESES)),
                sample_scores=scores,
                random_state=generator,
            )
        except NoModelFoundError:
            return _no_model()
        # scikit-image's inliers are strictly below the threshold.
        mask = model.residuals(result.params, index) < threshold
        if not mask.any():
            return _no_model()

    inlier_data = [a[mask] for a in arrays]
    fitted = estimate(*inlier_data)
    if is_model_valid is not None and not is_model_valid(fitted, *inlier_data):
        warnings.warn("Estimated model is not valid. Try increasing max_trials.", stacklevel=2)
    # As scikit-image: a wrapper's model is returned unwrapped.
    return getattr(fitted, "model", fitted), mask
