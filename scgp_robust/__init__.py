"""scgp_robust: Single-Cluster Spectral Graph Partitioning as a replacement for RANSAC.

The spectral core (`scgp`, `scgp_rectangular`) works on any affinity
matrix; `SCGPEstimator` fits geometric models (lines, planes, circles,
homographies, ...) as a scikit-learn outlier detector; `SCGPRegressor` is a
drop-in replacement of scikit-learn's ``RANSACRegressor``. The optional
adapters `scgp_robust.opencv` and `scgp_robust.open3d` follow the calling
conventions of OpenCV and Open3D.
"""

from typing import TYPE_CHECKING, Any

from ._validation import NoModelFoundError
from .models import MODEL_NAMES, GeometricModel, get_model
from .spectral import RectangularSCGPResult, SCGPResult, scgp, scgp_rectangular

if TYPE_CHECKING:  # pragma: no cover
    from .estimators import SCGPEstimator
    from .regressor import SCGPRegressor

__version__ = "0.1.0"

# The scikit-learn estimators are imported on first use (PEP 562): importing
# scikit-learn takes about a second, which a script that only calls
# `scgp_robust.opencv.find_homography` should not pay.
_LAZY = {"SCGPEstimator": ".estimators", "SCGPRegressor": ".regressor"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "scgp",
    "scgp_rectangular",
    "SCGPResult",
    "RectangularSCGPResult",
    "SCGPEstimator",
    "SCGPRegressor",
    "GeometricModel",
    "get_model",
    "MODEL_NAMES",
    "NoModelFoundError",
    "__version__",
]
