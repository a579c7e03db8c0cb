"""The compiled SCGP loop of the OpenCV adapters (homography, fundamental, essential), when built.

``scgp_robust._lean_native`` is a C++ port of `scgp_robust.opencv._lean_scgp`
(``scgp_robust/_native/lean.cpp``), built by the package's ``setup.py``
(pybind11). It is optional: where it was not built (no compiler at install
time), the numpy loop runs instead, with the same steps and defaults. Set
``SCGP_ROBUST_NATIVE=0`` in the environment to force the numpy loop.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np

try:  # pragma: no cover - depends on the build
    from . import _lean_native
except ImportError:  # pragma: no cover - built without a compiler
    _lean_native = None

__all__ = [
    "ambiguity_kernel", "available", "consistency_kernel", "fit_pairs_kernel", "five_point_kernel",
    "p3p_kernel",
    "run",
]

_MODELS = ("homography", "fundamental", "essential")

# The compiled calls' "no index array" (no spectral subsample, no order).
NO_INDICES = np.empty(0, dtype=np.int64)
NO_INDICES.flags.writeable = False


def _kernel(name: str) -> Callable[..., Any] | None:
    """The compiled function ``name``, or None: not built, switched off, or an older build.

    An extension built before the function was added (an old in-place
    build) lacks it; the numpy code runs then.
    """
    if _lean_native is None or os.environ.get("SCGP_ROBUST_NATIVE", "1") == "0":
        return None
    return getattr(_lean_native, name, None)


def available(model: str) -> bool:
    """Whether the compiled loop serves ``model`` here."""
    return model in _MODELS and _kernel("run") is not None


def fit_pairs_kernel(model: str) -> Callable[..., Any] | None:
    """Compiled `scgp_robust.engine_fast.fit_correspondences` path for ``model``, if built.

    The working copy, the frame, the loop and the mask in one call (see
    ``fit_pairs`` in ``lean.cpp``); None for the models the compiled loop
    does not serve.
    """
    return _kernel("fit_pairs") if model in _MODELS else None


def consistency_kernel() -> Callable[[np.ndarray, int], np.ndarray] | None:
    """Compiled `scgp_robust.hypotheses.neighbourhood_consistency` of (N, 4) rows, if built."""
    return _kernel("consistency")


def five_point_kernel() -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None:
    """Compiled `scgp_robust.models.essential.five_point` (same contract), if built."""
    return _kernel("five_point")


def ambiguity_kernel() -> Callable[[np.ndarray, np.ndarray], float] | None:
    """Compiled Krylov step of `scgp_robust.engine_fast._ambiguity` (same result), if built."""
    return _kernel("ambiguity")


def p3p_kernel() -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None:
    """Compiled `scgp_robust.models.pnp.p3p` (same contract), if built."""
    return _kernel("p3p")


def run(
    model: str,
    data: np.ndarray,
    spec_idx: np.ndarray | None,
    order: np.ndarray | None,
    rng: np.random.Generator,
    prior: Callable[[], np.ndarray] | None,
    config: dict[str, Any],
) -> tuple[np.ndarray, np.ndarray, dict[str, Any], int] | None:
    """Run the compiled loop on working-frame ``data`` (``(N, 4)``, float64).

    Returns ``(params, r2, last, n_samples)``: working-frame parameters,
    squared residuals of every point, the last spectral pass (``u``, ``v``,
    ``sigma``, its Gram matrix ``G``, kept hypotheses ``H``, ``chance``; empty
    without a pass) and the samples drawn; or None when no model was found. The compiled loop
    draws from its own generator, seeded from ``rng``, so a fixed
    ``random_state`` fixes the result.
    """
    assert _lean_native is not None
    seed = int(rng.integers(0, 2**63 - 1))
    out = _lean_native.run(
        model,
        data,
        NO_INDICES if spec_idx is None else spec_idx.astype(np.int64, copy=False),
        NO_INDICES if order is None else order.astype(np.int64, copy=False),
        seed,
        prior,
        config,
    )
    if out[0] is None:
        return None
    return out
