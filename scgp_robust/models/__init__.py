"""Geometric models: one family of models per module (see ``base.GeometricModel``)."""

from .base import GeometricModel

__all__ = ["GeometricModel"]
