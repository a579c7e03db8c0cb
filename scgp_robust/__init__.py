"""scgp_robust: Single-Cluster Spectral Graph Partitioning as a replacement for RANSAC.

The spectral core (`scgp`, `scgp_rectangular`) works on any affinity
matrix; `SCGPEstimator` fits geometric models (lines, planes, circles,
homographies, ...) as a scikit-learn outlier detector; `SCGPRegressor` is a
drop-in replacement of scikit-learn's ``RANSACRegressor``. The optional
adapters `scgp_robust.opencv` and `scgp_robust.open3d` follow the calling
conventions of OpenCV and Open3D.
"""

from ._validation import NoModelFoundError
from .estimators import SCGPEstimator
from .models import MODEL_NAMES, GeometricModel, get_model
from .regressor import SCGPRegressor
from .spectral import RectangularSCGPResult, SCGPResult, scgp, scgp_rectangular

__version__ = "0.1.0"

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
