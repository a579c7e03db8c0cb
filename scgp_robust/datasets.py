"""Real data sets for examples, tests and benchmarks.

Only data that ship with an installed dependency are used, so nothing is
downloaded: the Middlebury 2014 *Motorcycle* stereo pair bundled with
scikit-image (the ``demo`` extra).
"""

from __future__ import annotations

import numpy as np

from ._validation import check_int, check_threshold

__all__ = ["motorcycle_point_cloud", "MOTORCYCLE_CALIBRATION"]

#: Calibration of the full-resolution Middlebury 2014 "Motorcycle" pair
#: (``calib.txt`` of the data set): focal length and principal point in
#: pixels, baseline in millimetres, ``doffs`` = x-difference of the two
#: principal points in pixels, image width in pixels.
MOTORCYCLE_CALIBRATION: dict[str, float] = {
    "f": 3979.911,
    "cx": 1244.772,
    "cy": 1019.507,
    "doffs": 124.343,
    "baseline_mm": 193.001,
    "width": 2964.0,
    "height": 2000.0,
}


def motorcycle_point_cloud(
    scale: float = 1.0,
    max_disparity_nan: float | None = None,
    stride: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project the Middlebury *Motorcycle* stereo pair to a coloured 3D cloud.

    scikit-image ships the pair (``skimage.data.stereo_motorcycle()``) with
    its ground-truth disparity, down-sampled from 2964 × 2000 to 741 × 500
    pixels. The full-resolution calibration (f = 3979.911 px,
    baseline = 193.001 mm, doffs = 124.343 px, principal point
    (1244.772, 1019.507) px) is scaled by the width ratio 741 / 2964 = 0.25
    for all pixel quantities (f, doffs, cx, cy); the baseline is a length and
    is unchanged. A point at pixel (u, v) with disparity d is

    ``Z = baseline · f / (d + doffs)``, ``X = (u − cx) · Z / f``,
    ``Y = (v − cy) · Z / f``

    in the left camera frame (x right, y down, z forward). Pixels whose
    disparity is missing (NaN, infinite or not positive) are skipped.

    Parameters
    ----------
    scale : float, default 1.0
        Multiplies the coordinates, which are in metres at 1.0 (use 1000 for
        millimetres).
    max_disparity_nan : float, optional
        Disparities above this value (in bundled-image pixels) are treated
        as missing, like NaN. None keeps every finite positive disparity.
    stride : int, default 1
        Keep every ``stride``-th pixel in both image directions (4 gives
        about 21 000 points instead of about 340 000).

    Returns
    -------
    points : ndarray of shape (N, 3), float64
        Coordinates in metres times ``scale``.
    colors : ndarray of shape (N, 3), float64
        RGB colours of the left image in [0, 1].

    Raises
    ------
    ImportError
        If scikit-image is not installed (``pip install scgp_robust[demo]``).
    """
    scale = check_threshold(scale, "scale")
    stride = check_int(stride, "stride", minimum=1)
    if max_disparity_nan is not None:
        max_disparity_nan = check_threshold(max_disparity_nan, "max_disparity_nan")
    try:
        from skimage import data as skdata
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "motorcycle_point_cloud needs scikit-image; install it with "
            "`pip install scgp_robust[demo]`."
        ) from exc

    left, _right, disparity = skdata.stereo_motorcycle()
    disparity = np.asarray(disparity, dtype=np.float64)
    height, width = disparity.shape
    cal = MOTORCYCLE_CALIBRATION
    ratio = width / cal["width"]  # 741 / 2964 = 0.25; heights agree (500 / 2000)
    f = cal["f"] * ratio
    doffs = cal["doffs"] * ratio
    cx = cal["cx"] * ratio
    cy = cal["cy"] * ratio
    baseline_m = cal["baseline_mm"] / 1000.0

    v, u = np.mgrid[0:height:stride, 0:width:stride]
    d = disparity[::stride, ::stride]
    valid = np.isfinite(d) & (d > 0)
    if max_disparity_nan is not None:
        valid &= d <= max_disparity_nan
    d = d[valid]
    u = u[valid].astype(np.float64)
    v = v[valid].astype(np.float64)
    z = baseline_m * f / (d + doffs)
    x = (u - cx) * z / f
    y = (v - cy) * z / f
    points = np.column_stack([x, y, z]) * scale
    colors = left[::stride, ::stride][valid].astype(np.float64) / 255.0
    return points, colors
