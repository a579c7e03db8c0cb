"""Geometric models: one family of models per module (see ``base.GeometricModel``)."""

from .base import GeometricModel
from .registry import MODEL_NAMES, get_model

__all__ = ["GeometricModel", "MODEL_NAMES", "get_model"]
