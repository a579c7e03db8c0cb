"""Figures for the applications (like the paper's Figs. 3, 4, 7 and 8).

matplotlib is imported inside each function, with the non-interactive Agg
backend, so that importing :mod:`scgp_robust.applications` does not need
it. Every function writes one PNG and returns its path.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .data_association import CornerProblem, DataAssociation, leading_eigenvectors
from .range_slam import BeaconEstimate, RangeSurvey

__all__ = [
    "plot_range_labels",
    "plot_beacon_map",
    "plot_corner_problem",
    "plot_eigenvectors",
]


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "plotting needs matplotlib; install it with `pip install scgp_robust[demo]`."
        ) from exc
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_range_labels(
    survey: RangeSurvey,
    labels: np.ndarray,
    path: str | Path,
    *,
    title: str = "SCGP outlier rejection (causal)",
) -> Path:
    """Ranges against time, accepted and rejected, one panel per beacon (Fig. 3).

    Parameters
    ----------
    survey : RangeSurvey
    labels : ndarray of shape (N,), bool
        Inlier labels to show.
    path : str or Path
        Output PNG.
    title : str
        Figure title.

    Returns
    -------
    Path
    """
    plt = _pyplot()
    labels = np.asarray(labels, dtype=bool)
    truth = survey.is_inlier
    n_b = survey.n_beacons
    fig, axes = plt.subplots(n_b, 1, figsize=(10, 2.1 * n_b + 0.8), sharex=True, squeeze=False)
    for b, ax in enumerate(axes[:, 0]):
        m = survey.beacon == b
        t, r = survey.times[m], survey.ranges[m]
        acc, tr = labels[m], truth[m]
        ax.scatter(t[~acc], r[~acc], s=5, c="0.7", marker="x", lw=0.6, label="rejected")
        ax.scatter(t[acc & tr], r[acc & tr], s=4, c="tab:blue", label="accepted (genuine)")
        ax.scatter(t[acc & ~tr], r[acc & ~tr], s=14, c="tab:red", marker="^",
                   label="accepted (outlier)")
        ax.set_ylabel(f"beacon {b}\nrange (m)")
        ax.set_ylim(0, survey.max_range)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3, markerscale=2)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_beacon_map(
    survey: RangeSurvey,
    estimate: BeaconEstimate,
    path: str | Path,
    *,
    title: str = "Beacons located from the SCGP inliers",
) -> Path:
    """Trajectories and beacon positions: truth, dead reckoning, estimate (Fig. 4).

    Returns
    -------
    Path
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 7))
    ax.plot(*survey.true_trajectory.T, c="k", lw=0.8, label="true track")
    ax.plot(*survey.dr_trajectory.T, c="tab:orange", lw=0.8, ls="--", label="dead reckoning")
    if estimate.rotation != 0.0 or estimate.scale != 1.0:
        c, s = np.cos(estimate.rotation), np.sin(estimate.rotation)
        q = survey.dr_trajectory - estimate.origin
        corr = estimate.origin + estimate.scale * np.column_stack(
            [c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]]
        )
        ax.plot(*corr.T, c="tab:green", lw=0.8, label="drift-corrected track")
    ax.scatter(*survey.beacons.T, s=140, marker="*", c="k", label="true beacons", zorder=3)
    ok = np.all(np.isfinite(estimate.positions), axis=1)
    ax.scatter(*estimate.positions[ok].T, s=90, facecolors="none", edgecolors="tab:red", lw=2,
               label="estimated beacons", zorder=4)
    err = estimate.errors(survey.beacons)
    for b in np.flatnonzero(ok):
        ax.annotate(f"{b}: {err[b]:.1f} m", estimate.positions[b], xytext=(8, 8),
                    textcoords="offset points", fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def _draw_corners(ax: Any, corners: Any, color: str, size: float, labels: bool = True) -> None:
    for p, o, t, name in zip(
        corners.positions, corners.orientations, corners.types, corners.labels, strict=True
    ):
        # The walls bound the free space around the bisector: ±45° for a 90°
        # corner, ±135° for a 270° corner.
        half = np.pi / 4 if t == 0 else 3 * np.pi / 4
        for sgn in (-1.0, 1.0):
            a = o + sgn * half
            ax.plot([p[0], p[0] + size * np.cos(a)], [p[1], p[1] + size * np.sin(a)],
                    c=color, lw=2)
        if labels:
            ax.annotate(name, p, xytext=(-0.5 * size * np.cos(o), -0.5 * size * np.sin(o)),
                        textcoords="offset fontsize", fontsize=11, ha="center", va="center",
                        color=color, weight="bold")


def plot_corner_problem(
    problem: CornerProblem,
    association: DataAssociation | None,
    path: str | Path,
    *,
    title: str = "Corner data association",
) -> Path:
    """The map, the scan and the scan placed on the map by the matches (Fig. 7).

    Returns
    -------
    Path
    """
    from .data_association import transform_corners

    plt = _pyplot()
    fig, (ax_map, ax_scan) = plt.subplots(1, 2, figsize=(12, 5.5),
                                          gridspec_kw={"width_ratios": [1.6, 1]})
    span = np.ptp(problem.map.positions, axis=0).max() if len(problem.map) > 1 else 1.0
    size = 0.04 * span
    _draw_corners(ax_map, problem.map, "k", size, labels=len(problem.map) <= 30)
    if association is not None and association.pose is not None:
        placed = transform_corners(problem.scan, association.pose)
        _draw_corners(ax_map, placed, "tab:red", 0.7 * size, labels=False)
        ax_map.plot([], [], c="tab:red", lw=2, label="scan placed by the matches")
        names = ", ".join(association.matched_labels[:8])
        ax_map.set_title(f"map; matches: {names}  (ambiguity {association.ambiguity:.2f})")
        ax_map.legend(loc="lower left", fontsize=8)
    else:
        ax_map.set_title("map")
    ax_map.plot([], [], c="k", lw=2, label="map corners")
    _draw_corners(ax_scan, problem.scan, "tab:blue", size)
    ax_scan.set_title("scan (robot frame)")
    for ax in (ax_map, ax_scan):
        ax.set_aspect("equal")
        ax.margins(0.15)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_eigenvectors(
    associations: Mapping[str, DataAssociation] | Sequence[tuple[str, DataAssociation]],
    path: str | Path,
    *,
    title: str = "Eigenvectors of the hypothesis affinity (cf. paper Fig. 8)",
) -> Path:
    """First and second eigenvector entries per hypothesis, one panel per case (Fig. 8).

    Parameters
    ----------
    associations : mapping or sequence of (name, DataAssociation)
        The cases to show (e.g. full problem and corner 4 removed).
    path : str or Path
        Output PNG.

    Returns
    -------
    Path
    """
    plt = _pyplot()
    items = list(associations.items()) if isinstance(associations, Mapping) else list(associations)
    fig, axes = plt.subplots(len(items), 1, figsize=(11, 3.2 * len(items)), squeeze=False)
    for ax, (name, assoc) in zip(axes[:, 0], items, strict=True):
        k = min(2, assoc.affinity.shape[0])
        w, V = leading_eigenvectors(assoc.affinity, k)
        x = np.arange(len(assoc.labels))
        ax.plot(x, V[:, 0], "-o", c="tab:blue", label=f"first eigenvector (λ₁ = {w[0]:.2f})")
        if k > 1:
            ax.plot(x, V[:, 1], "--s", c="tab:orange", mfc="none",
                    label=f"second eigenvector (λ₂ = {w[1]:.2f})")
        ax.set_xticks(x)
        ax.set_xticklabels(assoc.labels, fontsize=8)
        ax.set_xlim(-0.5, len(x) - 0.5)
        ax.set_ylabel("eigenvector element")
        ax.set_xlabel("hypothesis (map corner, scan corner)")
        ax.set_title(f"{name}: ambiguity |λ₂|/|λ₁| = {assoc.ambiguity:.2f}")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
