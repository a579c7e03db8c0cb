"""The public real pairs of ``../shared/data/real-pairs`` for the tests (importable)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: The data folder (see its README); tests skip when it is absent.
REAL_PAIRS = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-pairs"


def load_pair(folder: str, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(src, dst, gt_src, gt_dst)``: the putative matches (label 0) and the annotated ones (1)."""
    rows = np.loadtxt(REAL_PAIRS / folder / f"{name}_pts.txt")
    putative, truth = rows[rows[:, 6] == 0], rows[rows[:, 6] == 1]
    return putative[:, 0:2], putative[:, 3:5], truth[:, 0:2], truth[:, 3:5]


def transfer_rms(H: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """RMS of ``|| H(a) - b ||`` over the rows of ``a`` and ``b`` (homogr's error measure)."""
    q = np.c_[a, np.ones(len(a))] @ H.T
    return float(np.sqrt(np.mean(np.sum((q[:, :2] / q[:, 2:] - b) ** 2, axis=1))))
