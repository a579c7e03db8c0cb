"""Synthetic scenes shared by the tests (importable, like `_reliability_cases`)."""

from __future__ import annotations

import numpy as np


def stereo_projections(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free two-view projections of ``n`` random 3-D points (a fundamental-matrix scene).

    The points lie 4 to 8 units in front of a 500 px camera; the second view
    is rotated 0.15 rad about y and translated. Draws two uniform arrays
    from ``rng``, nothing else.
    """
    X = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(4, 8, n)]
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    a = 0.15
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    x1 = X @ K.T
    x2 = (X @ R.T + [-1.0, 0.1, 0.2]) @ K.T
    return x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:]
