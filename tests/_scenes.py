"""Synthetic scenes shared by the tests (importable, like `_reliability_cases`)."""

from __future__ import annotations

import math

import numpy as np

#: The two-view scene's camera and the second view's motion.
STEREO_K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
_A = 0.15
STEREO_R = np.array([[np.cos(_A), 0, np.sin(_A)], [0, 1, 0], [-np.sin(_A), 0, np.cos(_A)]])
STEREO_T = np.array([-1.0, 0.1, 0.2])


def stereo_projections(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free two-view projections of ``n`` random 3-D points (a fundamental-matrix scene).

    The points lie 4 to 8 units in front of a 500 px camera (`STEREO_K`);
    the second view is rotated 0.15 rad about y (`STEREO_R`) and translated
    (`STEREO_T`). Draws two uniform arrays from ``rng``, nothing else.
    """
    X = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(4, 8, n)]
    x1 = X @ STEREO_K.T
    x2 = (X @ STEREO_R.T + STEREO_T) @ STEREO_K.T
    return x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:]


def stereo_fundamental() -> np.ndarray:
    """The scene's true fundamental matrix, ``K⁻ᵀ [t]ₓ R K⁻¹``."""
    t = STEREO_T
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ki = np.linalg.inv(STEREO_K)
    return Ki.T @ tx @ STEREO_R @ Ki


def euler_rotation(pitch: float, yaw: float, roll: float) -> np.ndarray:
    """OpenCV's test helper eulerAnglesToRotationMatrix: ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cx, sx = math.cos(roll), math.sin(roll)
    cy, sy = math.cos(pitch), math.sin(pitch)
    cz, sz = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx
