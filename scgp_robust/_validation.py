"""Input checks shared by every public entry point.

Every public function validates through here so that bad input gets the
same kind of message everywhere: a ``ValueError`` naming the argument, what
was wrong and what was expected. Validators never modify their input; they
return new arrays.
"""

from __future__ import annotations

import contextlib
import math
import numbers
import re
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np

__all__ = [
    "as_points",
    "as_point_pairs",
    "as_image_point_pairs",
    "as_matrix",
    "check_threshold",
    "check_int",
    "check_fraction",
    "as_sample_scores",
    "make_rng",
    "check_numeric",
    "naming_arguments",
    "check_magnitude",
    "MAX_COORDINATE",
    "NoModelFoundError",
    "InputTypeError",
]


class NoModelFoundError(ValueError):
    """Raised when the data admit no model (all samples degenerate, no inliers)."""


class InputTypeError(ValueError, TypeError):
    """Raised for input that does not hold real numbers (strings, dicts, dates).

    A ``ValueError`` like every other input error of this package; it is also
    a ``TypeError``, which is what scikit-learn's estimator checks expect when
    an object array holds a non-number.
    """


def issparse(x: Any) -> bool:
    """``scipy.sparse.issparse(x)``, without importing scipy.sparse.

    A sparse matrix exists only once scipy.sparse is imported, and its
    import is most of this package's (0.2-0.3 s): the OpenCV adapters and
    the estimators' dense paths never need it.
    """
    sp = sys.modules.get("scipy.sparse")
    return sp is not None and bool(sp.issparse(x))


def check_numeric(x: Any, name: str = "X") -> None:
    """Raise `InputTypeError` unless ``x`` holds real numbers (or can be read as such).

    Numeric arrays, lists of numbers, sparse matrices and object arrays of
    numbers pass (scikit-learn accepts object arrays of numbers); strings,
    bytes, dates, durations and objects that are not numbers are rejected
    with a message naming ``name``. ``x`` is not converted or modified; shape,
    finiteness and complex values are left to the caller's own checks.
    ``None`` passes too (the caller reports it).
    """
    if x is None:
        return
    if issparse(x):
        kind = x.dtype.kind
        arr = None
    else:
        try:
            arr = np.asarray(x)
        except Exception as exc:  # ragged lists and the like
            raise ValueError(f"{name} must be a rectangular array of numbers: {exc}") from None
        kind = arr.dtype.kind
    if kind in "biufc":
        return
    if kind == "O" and arr is not None:
        try:
            arr.astype(np.float64)
        except (TypeError, ValueError) as exc:
            raise InputTypeError(
                f"{name} must hold real numbers; an object array element is not one: {exc}"
            ) from None
        return
    what = {"U": "strings", "S": "bytes", "M": "dates", "m": "time durations"}.get(
        kind, f"values of dtype {getattr(x, 'dtype', kind)}"
    )
    raise InputTypeError(
        f"{name} must hold real numbers, got {what} ({_describe(arr if arr is not None else x)}); "
        "convert them to numbers first."
    )


#: Largest coordinate magnitude the geometric models accept: they square
#: coordinates (norms, normal equations), and squares of larger values overflow.
MAX_COORDINATE = 1e150


def check_magnitude(arr: np.ndarray, name: str = "X", limit: float = MAX_COORDINATE) -> None:
    """Raise ``ValueError`` if a (finite) value of ``arr`` exceeds ``limit`` in magnitude."""
    if arr.size and float(np.max(np.abs(arr))) > limit:
        raise ValueError(
            f"{name} must have coordinates of magnitude at most {limit:g} (their squares must "
            f"be finite), got {float(np.max(np.abs(arr))):g}; rescale the data."
        )


@contextlib.contextmanager
def naming_arguments(*names: str) -> Iterator[None]:
    """Make a plain ``ValueError`` raised inside name the argument(s) it is about.

    For wrapping third-party validators (scikit-learn's ``validate_data``)
    whose messages do not always say which argument was wrong, e.g.
    "Expected 2D array, got 1D array instead". Messages that already name
    one of ``names`` are left as they are. numpy's floating-point warnings
    are silenced inside (the finiteness check sums the input).
    """
    try:
        # inf + -inf in scikit-learn's finiteness check must not warn.
        with np.errstate(invalid="ignore", over="ignore"):
            yield
    except ValueError as exc:
        if type(exc) is not ValueError:
            raise
        msg = str(exc)
        if any(re.search(rf"\b{re.escape(n)}\b", msg) for n in names):
            raise
        raise ValueError(f"invalid {' or '.join(names)}: {msg}") from exc


def _describe(x: Any) -> str:
    shape = getattr(x, "shape", None)
    dtype = getattr(x, "dtype", None)
    if shape is not None:
        return f"array of shape {shape} and dtype {dtype}"
    return f"{type(x).__name__}"


def _to_float_array(x: Any, name: str) -> np.ndarray:
    """Convert to a float64 ndarray (a copy), rejecting non-numeric input."""
    if x is None:
        raise ValueError(f"{name} must be an array of numbers, got None.")
    try:
        arr = np.asarray(x)
    except Exception as exc:  # ragged lists and the like
        raise ValueError(f"{name} must be a rectangular array of numbers: {exc}") from None
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ValueError(f"{name} must hold real numbers, got {_describe(arr)}.")
    if np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{name} must hold real numbers, got complex values.")
    out = np.array(arr, dtype=np.float64, copy=True)
    return out


def _check_finite(arr: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(
            f"{name} contains {bad} NaN or infinite value(s); all values must be finite."
        )


def as_points(
    x: Any,
    name: str = "X",
    *,
    dim: int | None = None,
    min_dim: int = 1,
    min_points: int = 1,
) -> np.ndarray:
    """Validate a point set and return it as a new ``(N, d)`` float64 array.

    Accepts lists, integer and float arrays, and OpenCV's ``(N, 1, d)``
    layout.

    Parameters
    ----------
    x : array-like
        The points.
    name : str
        Argument name used in error messages.
    dim : int, optional
        Required number of coordinates per point.
    min_dim : int
        Smallest number of coordinates accepted when ``dim`` is None.
    min_points : int
        Smallest number of points accepted.

    Returns
    -------
    ndarray of shape (N, d)
    """
    arr = _to_float_array(x, name)
    if arr.ndim == 3 and arr.shape[1] == 1:
        arr = arr[:, 0, :]
    if arr.ndim != 2:
        expected = f"(N, {dim})" if dim is not None else "(N, d)"
        raise ValueError(
            f"{name} must be a 2-D array of shape {expected} (or OpenCV's (N, 1, d)), "
            f"got {arr.ndim}-D array of shape {arr.shape}."
        )
    if dim is not None and arr.shape[1] != dim:
        raise ValueError(
            f"{name} must have {dim} coordinates per point (shape (N, {dim})), "
            f"got shape {arr.shape}."
        )
    if arr.shape[1] < min_dim:
        raise ValueError(
            f"{name} must have at least {min_dim} coordinate(s) per point, got shape {arr.shape}."
        )
    if arr.shape[0] < min_points:
        raise ValueError(f"{name} needs at least {min_points} point(s), got {arr.shape[0]}.")
    _check_finite(arr, name)
    return arr


def as_point_pairs(
    src: Any,
    dst: Any,
    *,
    dim: int = 2,
    min_points: int = 1,
    names: tuple[str, str] = ("src", "dst"),
) -> tuple[np.ndarray, np.ndarray]:
    """Validate two corresponding point sets of equal length.

    Returns
    -------
    src, dst : ndarray of shape (N, dim)
    """
    a = as_points(src, names[0], dim=dim, min_points=0)
    b = as_points(dst, names[1], dim=dim, min_points=0)
    if a.shape[0] != b.shape[0]:
        raise ValueError(
            f"{names[0]} and {names[1]} must hold the same number of points, "
            f"got {a.shape[0]} and {b.shape[0]}."
        )
    if a.shape[0] < min_points:
        raise ValueError(f"at least {min_points} correspondences are needed, got {a.shape[0]}.")
    return a, b


_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
# cv2's convertPointsFromHomogeneous takes a last coordinate at or below
# FLT_EPSILON in magnitude as 1 (the point is left undivided).
_HOMOGENEOUS_EPS = float(np.finfo(np.float32).eps)


def _image_point_layout(x: Any, homogeneous: bool) -> Any:
    """OpenCV's other layouts of 2-D points as ``(N, 2)``; anything else unchanged.

    A 1 x N two-channel Mat (``(1, N, 2)``, as ``cv2.perspectiveTransform``
    returns it) and an N x 1 one (``(N, 1, 2)``) are N points. With
    ``homogeneous``, ``(N, 3)``, ``(N, 1, 3)`` and ``(1, N, 3)`` are
    homogeneous points, divided by their last coordinate as cv2's
    ``convertPointsFromHomogeneous`` does. Malformed input is returned as it
    is, for `as_point_pairs` to describe.
    """
    try:
        arr = np.asarray(x)
    except Exception:  # noqa: BLE001 - ragged lists and the like: as_points says what
        return x
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number) or arr.ndim not in (2, 3):
        return x
    c = arr.shape[-1]
    if c not in (2, 3):
        return x
    if arr.ndim == 3:
        if arr.shape[0] == 1:
            arr = arr[0]
        elif arr.shape[1] == 1:
            arr = arr[:, 0]
        else:
            return x
    if c == 2:
        return arr
    if not homogeneous or np.issubdtype(arr.dtype, np.complexfloating):
        return x
    pts = arr.astype(np.float64)
    w = pts[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(np.abs(w) > _HOMOGENEOUS_EPS, 1.0 / w, 1.0)
    return pts[:, 0:2] * scale


def as_image_point_pairs(
    src: Any,
    dst: Any,
    *,
    homogeneous: bool = False,
    names: tuple[str, str] = ("src", "dst"),
) -> tuple[np.ndarray, np.ndarray]:
    """Two corresponding sets of 2-D image points, in any of OpenCV's layouts, as ``(N, 2)``.

    The one conversion of image points for the paired 2-D models: the
    OpenCV adapters and `scgp_robust.SCGPEstimator` both call it.

    Parameters
    ----------
    src, dst : array-like
        Points of shape ``(N, 2)``, ``(N, 1, 2)`` (OpenCV's N x 1 two-channel
        Mat) or ``(1, N, 2)`` (a 1 x N Mat, as ``cv2.perspectiveTransform``
        returns it); lists and integer arrays too. With ``homogeneous``, also
        ``(N, 3)``, ``(N, 1, 3)`` or ``(1, N, 3)`` homogeneous points,
        divided by their last coordinate (one of at most ``FLT_EPSILON`` in
        magnitude is taken as 1), as cv2's ``findHomography`` and
        ``findFundamentalMat`` do. Each set is converted on its own.
    homogeneous : bool, default=False
        Accept homogeneous 3-column points.
    names : tuple of str
        Argument names for the error messages.

    Returns
    -------
    src, dst : ndarray of shape (N, 2)
        Finite values. float32 and float64 arrays in the 2-column layouts
        are returned as views of the input (never write to them); anything
        else as a new float64 array.

    Raises
    ------
    ValueError
        For NaN or infinite values, other shapes, mismatched lengths and
        non-numeric input, naming the argument.
    """
    a, b = _image_view(src), _image_view(dst)
    if a is not None and b is not None and a.shape[0] == b.shape[0]:
        # One reduction per set checks every value (inf - inf is NaN here,
        # not a warning); non-finite input gets as_points' message below.
        with np.errstate(over="ignore", invalid="ignore"):
            if math.isfinite(float(a.sum())) and math.isfinite(float(b.sum())):
                return a, b
    return as_point_pairs(
        _image_point_layout(src, homogeneous),
        _image_point_layout(dst, homogeneous),
        dim=2,
        min_points=0,
        names=names,
    )


def _image_view(x: Any) -> np.ndarray | None:
    """``x`` as an ``(N, 2)`` view when it is a float array in a 2-column layout, else None."""
    if type(x) is not np.ndarray or x.dtype not in _FLOAT_DTYPES:
        return None
    if x.ndim == 2 and x.shape[1] == 2:
        return x
    if x.ndim == 3 and x.shape[2] == 2 and (x.shape[1] == 1 or x.shape[0] == 1):
        return x.reshape(-1, 2)
    return None


def as_matrix(A: Any, name: str = "A", *, square: bool = False) -> Any:
    """Validate an affinity matrix (dense or scipy.sparse).

    Dense input is returned as a float32 or float64 ndarray (float32 is kept
    as float32, integer and boolean input become float64); sparse input is
    returned in CSR form.
    """
    if issparse(A):
        import scipy.sparse as sp

        M = sp.csr_matrix(A)
        if M.dtype not in (np.float32, np.float64):
            M = M.astype(np.float64)
        data = M.data
        if not np.all(np.isfinite(data)):
            raise ValueError(f"{name} contains NaN or infinite values; all must be finite.")
    else:
        arr = np.asarray(A) if A is not None else None
        if (
            arr is None
            or arr.dtype == object
            or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool)
            or np.issubdtype(arr.dtype, np.complexfloating)
        ):
            raise ValueError(f"{name} must be a real numeric matrix, got {_describe(A)}.")
        if arr.dtype not in (np.float32, np.float64):
            arr = arr.astype(np.float64)
        M = arr
        if M.ndim != 2:
            raise ValueError(f"{name} must be a 2-D matrix, got shape {M.shape}.")
        _check_finite(M, name)
    if M.shape[0] == 0 or M.shape[1] == 0:
        raise ValueError(f"{name} must not be empty, got shape {M.shape}.")
    if square and M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be square, got shape {M.shape}.")
    return M


def check_threshold(
    value: Any, name: str = "residual_threshold", *, allow_zero: bool = False
) -> float:
    """Return ``value`` as a positive finite float, or raise ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive real number, got {value!r}.")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}.")
    return v


def check_int(value: Any, name: str, *, minimum: int = 1, maximum: int | None = None) -> int:
    """Return ``value`` as an int within bounds, or raise ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, numbers.Real) and float(value).is_integer():
            value = int(value)
        else:
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}.")
    v = int(value)
    if v < minimum or (maximum is not None and v > maximum):
        bound = f"between {minimum} and {maximum}" if maximum is not None else f">= {minimum}"
        raise ValueError(f"{name} must be an integer {bound}, got {v}.")
    return v


def check_fraction(value: Any, name: str, *, inclusive_high: bool = True) -> float:
    """Return ``value`` as a float in (0, 1] (or (0, 1)), or raise ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number in (0, 1], got {value!r}.")
    v = float(value)
    ok = 0 < v <= 1 if inclusive_high else 0 < v < 1
    if not ok:
        interval = "(0, 1]" if inclusive_high else "(0, 1)"
        raise ValueError(f"{name} must be in {interval}, got {value!r}.")
    return v


def as_sample_scores(x: Any, n: int, name: str = "sample_scores") -> np.ndarray:
    """Validate per-point quality scores: a new finite float64 array of shape ``(n,)``.

    Accepts ``(n,)`` and ``(n, 1)`` input (OpenCV's column layout).
    """
    arr = _to_float_array(x, name)
    if arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), one per point, got shape {arr.shape}.")
    _check_finite(arr, name)
    return arr


def make_rng(random_state: Any) -> np.random.Generator:
    """Turn a ``random_state`` argument into a private numpy Generator.

    ``None`` gives fresh entropy; an int seeds a new Generator; a Generator
    is used as given; a legacy ``RandomState`` seeds a new Generator from
    its stream. The global numpy random state is never touched.
    """
    if random_state is None:
        return np.random.default_rng()
    if isinstance(random_state, np.random.Generator):
        return random_state
    if isinstance(random_state, np.random.RandomState):
        return np.random.default_rng(random_state.randint(0, 2**31 - 1))
    if isinstance(random_state, numbers.Integral) and not isinstance(random_state, bool):
        if int(random_state) < 0:
            raise ValueError(f"random_state must be a non-negative integer, got {random_state}.")
        return np.random.default_rng(int(random_state))
    raise ValueError(
        "random_state must be None, a non-negative int, a numpy Generator or RandomState, "
        f"got {random_state!r}."
    )
