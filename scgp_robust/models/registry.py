"""Look up a geometric model by name, or accept a model object as is."""

from __future__ import annotations

import importlib
from typing import Any

from .base import GeometricModel

__all__ = ["get_model", "MODEL_NAMES"]

# name -> (module inside scgp_robust.models, class name). Imported on first
# use so that a model with heavy helpers costs nothing until asked for.
_MODELS: dict[str, tuple[str, str]] = {
    "line": ("line", "Line2D"),
    "line_nd": ("line", "LineND"),
    "plane": ("plane", "Plane3D"),
    "hyperplane": ("plane", "Hyperplane"),
    "circle": ("circle", "Circle2D"),
    "homography": ("homography", "Homography"),
    "affine": ("affine", "Affine2D"),
    "partial_affine": ("affine", "PartialAffine2D"),
    "similarity": ("affine", "PartialAffine2D"),
    "fundamental": ("fundamental", "FundamentalMatrix"),
    "rigid": ("rigid", "Rigid3D"),
}

MODEL_NAMES: tuple[str, ...] = tuple(_MODELS)

# The classes of the names looked up so far (an import per lookup cost more
# than a small fit's bookkeeping should).
_CLASSES: dict[str, type[GeometricModel]] = {}


def get_model(model: Any) -> GeometricModel:
    """Return a model instance for a registry name or a model object.

    Parameters
    ----------
    model : str or GeometricModel
        A name from ``MODEL_NAMES`` or an instance of a ``GeometricModel``
        subclass (user-defined models are welcome).

    Returns
    -------
    GeometricModel
    """
    if isinstance(model, GeometricModel):
        return model
    if isinstance(model, type) and issubclass(model, GeometricModel):
        return model()
    if isinstance(model, str):
        key = model.lower()
        if key not in _MODELS:
            raise ValueError(
                f"unknown model {model!r}; expected one of {', '.join(MODEL_NAMES)} "
                "or a GeometricModel instance."
            )
        cls = _CLASSES.get(key)
        if cls is None:
            module_name, class_name = _MODELS[key]
            module = importlib.import_module(f"{__package__}.{module_name}")
            cls = _CLASSES[key] = getattr(module, class_name)
        return cls()
    raise ValueError(
        f"model must be a name ({', '.join(MODEL_NAMES)}) or a GeometricModel instance, "
        f"got {model!r}."
    )
