"""``memory_budget`` bounds the working memory of every entry point that has one.

Each test measures the peak of Python allocations (tracemalloc: numpy's
buffers included) during one fit with a small budget, and checks it
against the budget plus a few arrays of the size of the input, on inputs
where the unbounded form would take far more (the numbers say how much).
The command line's ``register`` and ``batch`` take ``--memory-budget``.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from scgp_robust import SCGPEstimator, SCGPRegressor
from scgp_robust.pairwise import pairwise_threads
from scgp_robust.registration import register_correspondences

MiB = 2**20


def _peak(fn):
    tracemalloc.start()
    try:
        out = fn()
        return tracemalloc.get_traced_memory()[1], out
    finally:
        tracemalloc.stop()


def _rigid(k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    P = rng.uniform(-1, 1, (k, 3))
    Q = P + [0.3, -0.1, 0.2] + rng.normal(0, 0.005, (k, 3))
    bad = rng.random(k) < 0.95
    Q[bad] = rng.uniform(-1.5, 1.5, (int(bad.sum()), 3))
    return P, Q


def test_estimator_budget_bounds_the_affinity_blocks_and_the_indicator() -> None:
    rng = np.random.default_rng(0)
    n = 300_000
    x = rng.uniform(-1, 1, n)
    X = np.c_[x, 0.5 * x + rng.normal(0, 0.002, n)]
    X[n // 2:, 1] = rng.uniform(-1, 1, n - n // 2)
    peaks = {}
    for budget in (4 * MiB, 256 * MiB):
        peaks[budget], est = _peak(lambda b=budget: SCGPEstimator(
            "line", residual_threshold=0.01, random_state=0, memory_budget=b).fit(X))
        assert est.inlier_mask_[: n // 2].mean() > 0.97
    # The indicator over every point from the kept hypotheses is one float32
    # (kept x n) matrix when the budget holds it (55 MiB here at 256 MiB) and
    # column blocks of the budget otherwise. What stays (19 MiB here) is a
    # few arrays over the points: their residuals, masks and scores.
    assert peaks[4 * MiB] < 4 * MiB + 4.5 * X.nbytes, f"peak {peaks[4 * MiB] / MiB:.1f} MiB"
    assert peaks[256 * MiB] > 2 * peaks[4 * MiB]


def test_regressor_budget_shrinks_the_spectral_subset() -> None:
    rng = np.random.default_rng(1)
    n = 10_000
    X = rng.uniform(-10, 10, (n, 1))
    y = 0.7 * X[:, 0] - 2 + rng.normal(0, 0.05, n)
    out = rng.random(n) < 0.7
    y[out] = rng.uniform(-20, 20, int(out.sum()))

    def fit(budget):
        # stop_probability=1: all 100 trials run; the loop keeps the strongest
        # hypotheses' affinity rows over the spectral subset.
        return SCGPRegressor(residual_threshold=0.2, max_trials=100, stop_probability=1.0,
                             random_state=0, memory_budget=budget).fit(X, y)

    small_peak, small = _peak(lambda: fit(2 * MiB))
    large_peak, large = _peak(lambda: fit(1024 * MiB))
    per_sample = 8 * n  # one float64 array over the samples
    assert small_peak < 2 * MiB + 12 * per_sample, f"peak {small_peak / MiB:.1f} MiB"
    # The default subset (4000 samples): 96 kept rows and a round's, float32,
    # with their copies while a round joins them.
    assert large_peak > 2 * 96 * 4000 * 4 and large_peak > 2 * small_peak
    np.testing.assert_allclose(small.estimator_.coef_, [0.7], atol=0.01)
    assert np.count_nonzero(small.inlier_mask_ != large.inlier_mask_) < 0.002 * n


@pytest.mark.parametrize("budget, storage", [(32 * MiB, "sparse"), (1 * MiB, "implicit")])
def test_registration_budget_chooses_the_storage_and_bounds_it(budget, storage) -> None:
    P, Q = _rigid(5000)
    peak, reg = _peak(lambda: register_correspondences(
        P, Q, max_correspondence_distance=0.02, initial_size=5000, memory_budget=budget,
        random_state=0))
    assert reg.storage == storage and reg.n_spectral == 5000
    # The stored matrix within the budget; on top, the block temporaries
    # (about 3 x 4 MiB per block thread) and arrays of the size of the input.
    blocks = 12 * MiB * pairwise_threads()
    assert peak < budget + blocks + 40 * P.nbytes, f"peak {peak / MiB:.1f} MiB"


def test_registration_dense_when_the_budget_allows_it() -> None:
    P, Q = _rigid(3000)
    peak, reg = _peak(lambda: register_correspondences(
        P, Q, max_correspondence_distance=0.02, initial_size=3000, memory_budget=64 * MiB,
        random_state=0))
    assert reg.storage == "dense" and peak > 4 * 3000**2


def test_open3d_adapter_passes_the_budget() -> None:
    o3d = pytest.importorskip("open3d")
    from scgp_robust.open3d import registration_based_on_correspondence

    k = 3000
    P, Q = _rigid(k, seed=2)
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Q))
    corres = o3d.utility.Vector2iVector(np.c_[np.arange(k), np.arange(k)].astype(np.int32))
    peaks = {}
    for budget in (1 * MiB, 256 * MiB):
        peaks[budget], res = _peak(lambda b=budget: registration_based_on_correspondence(
            src, dst, corres, 0.02, seed=0, initial_size=k, memory_budget=b,
            cloud_consensus=False))  # SCGP's motion alone: the part the budget governs
        assert len(res.correspondence_set) > 100
    assert peaks[256 * MiB] > 4 * k**2  # dense at the larger budget
    assert peaks[1 * MiB] < 1 * MiB + 12 * MiB * pairwise_threads() + 40 * P.nbytes


def test_segment_plane_passes_the_budget() -> None:
    pytest.importorskip("open3d")
    from scgp_robust.open3d import segment_plane

    rng = np.random.default_rng(3)
    n = 300_000
    P = rng.uniform(-1, 1, (n, 3))
    P[: n // 2, 2] = 0.05 * P[: n // 2, 1] + rng.normal(0, 0.002, n // 2)
    peak, (_, inliers) = _peak(lambda: segment_plane(P, 0.01, seed=0, memory_budget=1 * MiB))
    assert len(inliers) > 0.45 * n
    assert peak < 1 * MiB + 8 * P.nbytes, f"peak {peak / MiB:.1f} MiB"


def test_cli_register_passes_the_budget(tmp_path, monkeypatch, capsys) -> None:
    import json

    import scgp_robust.registration as registration
    from scgp_robust.cli import main

    P, Q = _rigid(3000, seed=4)
    path = tmp_path / "matches.npz"
    np.savez(path, src=P, dst=Q)
    seen = []
    real = registration.register_correspondences

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        seen.append(kwargs.get("memory_budget"))
        return out

    monkeypatch.setattr(registration, "register_correspondences", spy)
    assert main(["register", str(path), "--threshold", "0.02", "--json",
                 "--memory-budget", str(MiB)]) == 0
    assert seen == [MiB]
    assert json.loads(capsys.readouterr().out)["inliers"] > 100
    assert main(["register", str(path), "--memory-budget", "0"]) == 2  # usage error
    assert "--memory-budget: expected a positive integer" in capsys.readouterr().err
