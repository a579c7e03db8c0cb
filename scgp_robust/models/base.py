"""The interface every geometric model implements.

A model is a stateless description of a family of geometric models: it
knows how to solve for parameters from minimal samples (a batch at a time),
how to refit on many points, and how far every point lies from every
hypothesis. Parameters are plain flat float64 arrays, so batches of
hypotheses are ``(M, P)`` arrays and nothing needs a Python loop.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

__all__ = ["GeometricModel"]


class GeometricModel(ABC):
    """Base class of the geometric models.

    Subclasses set the class attributes and implement the abstract methods.
    All methods are vectorized over a batch of hypotheses and of points.

    Attributes
    ----------
    name : str
        Registry name, e.g. ``"line"``.
    min_samples : int
        Size of a minimal sample.
    max_solutions : int
        Largest number of solutions one minimal sample can give.
    paired : bool
        True when the data are correspondences ``np.hstack([src, dst])``.
    """

    name: str = "model"
    min_samples: int = 1
    max_solutions: int = 1
    paired: bool = False

    @property
    def n_columns(self) -> int | None:
        """Number of data columns the model expects, or None for any (>= 2)."""
        return None

    def validate_data(self, data: np.ndarray) -> None:
        """Raise ``ValueError`` if ``data`` has the wrong number of columns.

        Parameters
        ----------
        data : ndarray of shape (N, k)
            Finite float64 data (already checked for NaN and shape by the
            caller).
        """
        expected = self.n_columns
        if expected is None:
            if data.shape[1] < 2:
                raise ValueError(
                    f"{self.name} model needs points with at least 2 coordinates, "
                    f"got data of shape {data.shape}."
                )
        elif data.shape[1] != expected:
            what = "correspondences (src, dst) stacked as" if self.paired else "points of"
            raise ValueError(
                f"{self.name} model expects {what} {expected} columns, "
                f"got data of shape {data.shape}."
            )

    @abstractmethod
    def is_degenerate(self, samples: np.ndarray) -> np.ndarray:
        """Flag minimal samples that cannot define a unique model.

        Parameters
        ----------
        samples : ndarray of shape (M, min_samples, k)

        Returns
        -------
        ndarray of shape (M,), bool
        """

    @abstractmethod
    def solve_minimal(self, samples: np.ndarray) -> np.ndarray:
        """Solve for model parameters from a batch of minimal samples.

        Parameters
        ----------
        samples : ndarray of shape (M, min_samples, k)

        Returns
        -------
        ndarray of shape (K, P)
            One row per solution; ``K <= M * max_solutions``. Rows for
            samples without a solution are dropped or non-finite.
        """

    @abstractmethod
    def fit(self, data: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
        """Weighted least-squares fit on ``n >= min_samples`` points.

        Parameters
        ----------
        data : ndarray of shape (n, k)
        weights : ndarray of shape (n,), optional
            Non-negative weights; None means equal weights.

        Returns
        -------
        ndarray of shape (P,) or None
            None when the data are degenerate for this model.
        """

    @abstractmethod
    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Distances of every point from every hypothesis, in data units.

        Parameters
        ----------
        params : ndarray of shape (M, P) or (P,)
        data : ndarray of shape (N, k)

        Returns
        -------
        ndarray of shape (M, N), or (N,) when ``params`` is 1-D
            Non-negative float64 residuals.
        """

    def refine(self, params: np.ndarray, data: np.ndarray) -> np.ndarray:
        """Polish a fitted model on its inliers (default: unchanged).

        Parameters
        ----------
        params : ndarray of shape (P,)
        data : ndarray of shape (n, k)
            The inliers.

        Returns
        -------
        ndarray of shape (P,)
        """
        return params

    def lean_model(self, n_columns: int) -> Any:
        """The pieces of this model the engine's loop runs, in its working frame.

        The engine (`scgp_robust.engine.fit_model`) calls it once per fit.
        The default serves every model: closed-form kernels for exact
        ``Line2D``, ``Plane3D`` and ``Hyperplane`` models, otherwise this
        model's own ``is_degenerate``, ``solve_minimal``, ``residuals``,
        ``fit`` and ``refine`` in the caller's coordinates. A model can
        return faster pieces of its own (a `scgp_robust.models._kernels2d._LeanModel`:
        batched minimal solver, squared residuals of a batch of hypotheses
        on every point in one call, weighted fit, working frame).

        Parameters
        ----------
        n_columns : int
            Columns of the data the loop will see.

        Returns
        -------
        _LeanModel
        """
        from ._lean_generic import lean_model_of

        return lean_model_of(self, n_columns)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and vars(self) == vars(other)

    def __hash__(self) -> int:
        return hash((type(self), tuple(sorted(vars(self).items()))))
