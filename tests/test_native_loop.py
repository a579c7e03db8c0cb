"""The compiled correspondence loop (`scgp_robust._lean_native`) against the numpy one.

The compiled loop is a port of `engine_fast._lean_scgp` for homographies,
fundamental and essential matrices, not a bit-identical copy (its own random stream), so
these tests compare behaviour: the same model on problems with one clear
answer, the same contracts (no model on degenerate data, masks within the
threshold, determinism for a seed, the caller's arrays untouched), and the
paths only large or hard inputs take (the spectral subsample above 2048
points, the neighbourhood prior below a quarter inliers, a confidence of 1).
"""

from __future__ import annotations

import numpy as np
import pytest
from _scenes import euler_rotation, stereo_projections

from scgp_robust import _native_loop
from scgp_robust import opencv as so
from scgp_robust.engine_fast import fit_correspondences
from scgp_robust.models.essential import essential_from_rt, five_point

pytestmark = pytest.mark.skipif(
    not _native_loop.available("homography"), reason="the compiled loop was not built"
)

_RANSAC = 8
H_TRUE = np.array([[1.05, 0.08, 20.0], [-0.05, 0.97, -10.0], [2e-4, -1e-4, 1.0]])


def _homography_matches(seed: int, n: int, outliers: float, noise: float = 0.5):
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 640, (n, 2))
    q = np.c_[src, np.ones(n)] @ H_TRUE.T
    dst = q[:, :2] / q[:, 2:] + rng.normal(0, noise, (n, 2))
    out = rng.choice(n, int(outliers * n), replace=False)
    dst[out] = rng.uniform(0, 640, (out.size, 2))
    truth = np.ones(n, dtype=bool)
    truth[out] = False
    return src, dst, truth


def _fundamental_matches(seed: int, n: int, outliers: float, noise: float = 0.3):
    rng = np.random.default_rng(seed)
    src, dst = stereo_projections(rng, n)
    dst = dst + rng.normal(0, noise, (n, 2))
    out = rng.choice(n, int(outliers * n), replace=False)
    dst[out] = rng.uniform(0, 640, (out.size, 2))
    truth = np.ones(n, dtype=bool)
    truth[out] = False
    return src, dst, truth


def _essential_matches(seed: int, n: int, outliers: float, noise: float = 0.5):
    """Pixel matches of two calibrated views: ``(p1, p2, K, E_true, is_inlier)``."""
    rng = np.random.default_rng(seed)
    f = 800.0
    K = np.array([[f, 0.0, 640.0], [0.0, f, 480.0], [0.0, 0.0, 1.0]])
    w = rng.normal(size=3)
    w *= 0.3 / np.linalg.norm(w)
    th = np.linalg.norm(w)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / th
    R = np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * (k @ k)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    n_in = int(round(n * (1 - outliers)))
    X = np.c_[rng.uniform(-2, 2, n_in), rng.uniform(-1.5, 1.5, n_in), rng.uniform(4, 10, n_in)]
    Y = X @ R.T + t
    p1 = ((X / X[:, 2:]) @ K.T)[:, :2] + rng.normal(0, noise, (n_in, 2))
    p2 = ((Y / Y[:, 2:]) @ K.T)[:, :2] + rng.normal(0, noise, (n_in, 2))
    p1 = np.vstack([p1, rng.uniform([0, 0], [1280, 960], (n - n_in, 2))])
    p2 = np.vstack([p2, rng.uniform([0, 0], [1280, 960], (n - n_in, 2))])
    truth = np.r_[np.ones(n_in, bool), np.zeros(n - n_in, bool)]
    perm = rng.permutation(n)
    return p1[perm], p2[perm], K, essential_from_rt(R, t), truth[perm]


def _both(monkeypatch, fn, *args, **kwargs):
    """The same call through the compiled loop and through the numpy loop."""
    compiled = fn(*args, **kwargs)
    monkeypatch.setenv("SCGP_ROBUST_NATIVE", "0")
    assert not _native_loop.available("homography")
    numpy = fn(*args, **kwargs)
    monkeypatch.delenv("SCGP_ROBUST_NATIVE")
    return compiled, numpy


def _corner_error(H: np.ndarray) -> float:
    c = np.array([[0, 0, 1], [640, 0, 1], [640, 640, 1], [0, 640, 1]], float)
    a, b = c @ H.T, c @ H_TRUE.T
    return float(np.abs(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]).max())


@pytest.mark.parametrize("seed", range(4))
def test_homography_agrees_with_the_numpy_loop(monkeypatch, seed: int) -> None:
    src, dst, truth = _homography_matches(seed, 300, 0.5)
    (Hc, mc), (Hn, mn) = _both(monkeypatch, so.find_homography, src, dst, _RANSAC, 3.0,
                               random_state=seed)
    assert _corner_error(Hc) < 2.0 and _corner_error(Hn) < 2.0
    mc, mn = mc.ravel().astype(bool), mn.ravel().astype(bool)
    # One clear structure: both loops find it, up to matches at the threshold.
    assert np.count_nonzero(mc ^ mn) <= 3
    assert np.count_nonzero(mc & ~truth) <= 3 and np.count_nonzero(truth & ~mc) <= 6


@pytest.mark.parametrize("seed", range(3))
def test_fundamental_agrees_with_the_numpy_loop(monkeypatch, seed: int) -> None:
    src, dst, truth = _fundamental_matches(seed, 250, 0.4)
    (Fc, mc), (Fn, mn) = _both(monkeypatch, so.find_fundamental_mat, src, dst, _RANSAC, 1.0,
                               random_state=seed)
    for F in (Fc, Fn):
        assert F is not None and abs(np.linalg.det(F)) < 1e-8 * np.abs(F).max() ** 3
    mc, mn = mc.ravel().astype(bool), mn.ravel().astype(bool)
    assert np.count_nonzero(mc ^ mn) <= 5
    assert np.count_nonzero(truth & ~mc) <= 0.05 * truth.sum()


def _unit_rows(E: np.ndarray) -> np.ndarray:
    """Rows of ``E`` (``(K, 9)``) at unit norm with a fixed sign (largest entry positive)."""
    E = E / np.linalg.norm(E, axis=1, keepdims=True)
    big = np.abs(E).argmax(axis=1)
    return E * np.sign(E[np.arange(E.shape[0]), big])[:, None]


@pytest.mark.parametrize("kind", ["geometric", "small_motion", "random"])
def test_five_point_kernel_agrees_with_numpy(kind: str) -> None:
    """The compiled five-point solver finds the numpy solver's solutions, as sets.

    The compiled one goes through Nistér's tenth-degree polynomial, numpy's
    through the action matrix's eigenvalues; small motions (rotations of a
    few degrees, short baselines: the relative-pose case) are where the
    polynomial is worst conditioned.
    """
    from scgp_robust import _lean_native

    rng = np.random.default_rng(3)
    M = 300
    if kind != "random":
        X = np.c_[rng.uniform(-1, 1, (5 * M, 2)), rng.uniform(3, 6, 5 * M)].reshape(M, 5, 3)
        if kind == "geometric":
            Q = np.linalg.qr(rng.normal(size=(M, 3, 3)))[0]
            t = rng.normal(size=(M, 1, 3))
        else:
            # OpenCV's test_usac.cpp style: Euler angles within ±15 degrees.
            Q = np.array([euler_rotation(*a) for a in rng.uniform(-0.26, 0.26, (M, 3))])
            t = 0.1 * rng.normal(size=(M, 1, 3))
        R = Q * np.sign(np.linalg.det(Q))[:, None, None]
        Y = np.einsum("mij,mkj->mki", R, X) + t
        x1, x2 = X[:, :, :2] / X[:, :, 2:], Y[:, :, :2] / Y[:, :, 2:]
    else:
        x1, x2 = rng.normal(0, 0.3, (M, 5, 2)), rng.normal(0, 0.3, (M, 5, 2))
    En, sn = five_point(x1, x2)
    Ec, sc = _lean_native.five_point(x1, x2)
    assert Ec.shape[1] == 9 and sc.dtype == np.int64
    # Near-double roots (two real roots a rounding apart, or a complex pair at
    # the realness tolerance) may be counted differently: allow one sample in 100.
    differ = 0
    for s in range(M):
        a, b = _unit_rows(En[sn == s]), _unit_rows(Ec[sc == s])
        if a.shape != b.shape:
            differ += 1
            continue
        if a.shape[0] == 0:
            continue
        d = np.abs(a[:, None, :] - b[None, :, :]).max(axis=2)
        if not (d.min(axis=1).max() < 1e-6 and d.min(axis=0).max() < 1e-6):
            differ += 1
    assert differ <= M // 100
    # Every compiled solution satisfies its sample's epipolar constraints.
    h1 = np.concatenate([x1, np.ones((M, 5, 1))], axis=2)[sc]
    h2 = np.concatenate([x2, np.ones((M, 5, 1))], axis=2)[sc]
    r = np.einsum("kni,kij,knj->kn", h2, Ec.reshape(-1, 3, 3), h1)
    assert np.abs(r).max() < 1e-9


def test_five_point_kernel_bad_shapes_and_degenerate() -> None:
    from scgp_robust import _lean_native

    with pytest.raises(ValueError, match="shape"):
        _lean_native.five_point(np.zeros((2, 4, 2)), np.zeros((2, 4, 2)))
    E, s = _lean_native.five_point(np.empty((0, 5, 2)), np.empty((0, 5, 2)))
    assert E.shape == (0, 9) and s.shape == (0,)
    x = np.tile(np.array([[0.1, 0.2]]), (1, 5, 1))  # five coincident points
    E, s = _lean_native.five_point(x, x)
    assert E.shape == (0, 9)


def test_ambiguity_kernel_agrees_with_numpy(monkeypatch) -> None:
    """`_lean_native.ambiguity` is `engine_fast._ambiguity`'s Krylov step: the same Ritz
    value (to rounding) on Gram matrices above the exact size, including rank-deficient
    ones (an invariant Krylov subspace) and two equal structures (ambiguity 1)."""
    from scgp_robust import _lean_native, engine_fast

    rng = np.random.default_rng(0)
    cases = []
    for M in (25, 40, 96):
        A = rng.random((M, 300))
        cases.append(A @ A.T)
    B = rng.random((2, 300))
    low = rng.random((30, 2)) @ B  # rank 2
    cases.append(low @ low.T)
    twin = np.kron(np.eye(2), np.ones((15, 15)))  # two identical blocks: ratio 1
    cases.append(twin + 1e-9 * np.eye(30))
    for G in cases:
        w, V = np.linalg.eigh(G)
        x = V[:, -1]
        monkeypatch.setattr(_native_loop, "ambiguity_kernel", lambda: None)
        numpy_value = engine_fast._ambiguity(G, x)
        monkeypatch.undo()
        assert _native_loop.ambiguity_kernel() is _lean_native.ambiguity
        compiled = engine_fast._ambiguity(G, x)
        assert compiled == pytest.approx(numpy_value, abs=1e-9)
        assert compiled == pytest.approx(np.sqrt(max(w[-2], 0) / w[-1]), abs=2e-3)
    with pytest.raises(ValueError, match="ambiguity"):
        _lean_native.ambiguity(np.eye(3), np.ones(4))


@pytest.mark.parametrize("seed", range(3))
def test_essential_agrees_with_the_numpy_loop(monkeypatch, seed: int) -> None:
    p1, p2, K, E_true, truth = _essential_matches(seed, 300, 0.5, noise=0.3)
    (Ec, mc), (En, mn) = _both(monkeypatch, so.find_essential_mat, p1, p2, K, _RANSAC, 0.999,
                               1.0, 1000, random_state=seed)
    for E in (Ec, En):
        assert E.shape == (3, 3)
        a, b = E.ravel() / np.linalg.norm(E), E_true.ravel()
        assert min(np.linalg.norm(a - b), np.linalg.norm(a + b)) < 0.05
    mc, mn = mc.ravel().astype(bool), mn.ravel().astype(bool)
    assert np.count_nonzero(mc ^ mn) <= 5
    assert np.count_nonzero(truth & ~mc) <= 0.05 * truth.sum()


def test_essential_engine_equals_adapter() -> None:
    """The final five-point search runs in the engine: ``fit_correspondences`` and
    `find_essential_mat` give the same E and mask (on both loops)."""
    cv2 = pytest.importorskip("cv2")

    p1, p2, K, _, _ = _essential_matches(4, 250, 0.4)
    E, mask = so.find_essential_mat(p1, p2, K, _RANSAC, 0.999, 1.0, 1000, random_state=3)
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    fit = fit_correspondences("essential", x1, x2, threshold=1.0 / 800, max_iters=1000,
                              confidence=0.999, random_state=3)
    # The adapter normalizes the pixels itself, so the two inputs differ by
    # rounding; the polish's accept/reject decisions can turn on that (a
    # difference of 5e-7 of a unit-norm E, below a thousandth of a pixel).
    np.testing.assert_allclose(fit.params, E, atol=1e-6)
    np.testing.assert_array_equal(fit.inlier_mask, mask.ravel().astype(bool))


def test_mask_is_within_the_threshold() -> None:
    src, dst, _ = _homography_matches(5, 200, 0.3)
    H, mask = so.find_homography(src, dst, _RANSAC, 2.0, random_state=1)
    q = np.c_[src, np.ones(len(src))] @ H.T
    err = np.linalg.norm(q[:, :2] / q[:, 2:] - dst, axis=1)
    np.testing.assert_array_equal(mask.ravel().astype(bool), err <= 2.0 + 1e-9)


def test_same_seed_same_result_and_inputs_untouched() -> None:
    src, dst, _ = _homography_matches(6, 200, 0.6)
    s0, d0 = src.copy(), dst.copy()
    a = so.find_homography(src, dst, _RANSAC, 3.0, random_state=11)
    b = so.find_homography(src, dst, _RANSAC, 3.0, random_state=11)
    assert a[0].tobytes() == b[0].tobytes() and np.array_equal(a[1], b[1])
    np.testing.assert_array_equal(src, s0)
    np.testing.assert_array_equal(dst, d0)


def test_essential_same_seed_same_result() -> None:
    p1, p2, K, _, _ = _essential_matches(5, 200, 0.5)
    a = so.find_essential_mat(p1, p2, K, _RANSAC, 0.999, 1.0, 1000, random_state=11)
    b = so.find_essential_mat(p1, p2, K, _RANSAC, 0.999, 1.0, 1000, random_state=11)
    assert a[0].tobytes() == b[0].tobytes() and np.array_equal(a[1], b[1])


@pytest.mark.parametrize("fn", [so.find_homography, so.find_fundamental_mat])
def test_degenerate_data_give_no_model(fn) -> None:
    # Every point on one line in both images: no homography or F is determined.
    x = np.linspace(0, 100, 40)
    src = np.c_[x, 2 * x + 1]
    H, mask = fn(src, src * 1.5 + 3, _RANSAC, 1.0)
    assert H is None and mask.shape == (40, 1) and not mask.any()


def test_spectral_subsample_and_neighbourhood_prior() -> None:
    # 3000 matches (over the 2048-point spectral set) at 20 % inliers (under a
    # quarter: the loop asks for the neighbourhood-consistency ranking).
    src, dst, truth = _homography_matches(7, 3000, 0.8, noise=0.3)
    H, mask = so.find_homography(src, dst, _RANSAC, 2.0, random_state=0)
    assert _corner_error(H) < 2.0
    mask = mask.ravel().astype(bool)
    assert np.count_nonzero(truth & ~mask) <= 0.03 * truth.sum()


def test_confidence_one_draws_max_iters() -> None:
    # RANSAC's bound never holds at confidence 1: the loop draws maxIters samples.
    from scgp_robust.engine_fast import fit_correspondences

    src, dst, _ = _homography_matches(8, 100, 0.3)
    fit = fit_correspondences("homography", src, dst, threshold=3.0, max_iters=300,
                              confidence=1.0, random_state=0)
    assert fit.n_samples == 300
    fit = fit_correspondences("homography", src, dst, threshold=3.0, max_iters=300,
                              confidence=0.99, random_state=0)
    assert fit.n_samples < 300


_ISA_SCRIPT = """
import json, sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_native_loop import _homography_matches, _fundamental_matches, _essential_matches, _RANSAC
from scgp_robust import _lean_native, opencv as so
out = {{"avx2": bool(_lean_native.avx2)}}
src, dst, _ = _homography_matches(3, 300, 0.5)
H, m = so.find_homography(src, dst, _RANSAC, 3.0, random_state=1)
out["H"], out["mH"] = H.ravel().tolist(), m.ravel().tolist()
src, dst, _ = _fundamental_matches(2, 250, 0.4)
F, m = so.find_fundamental_mat(src, dst, _RANSAC, 1.0, random_state=1)
out["F"], out["mF"] = (F / np.linalg.norm(F)).ravel().tolist(), m.ravel().tolist()
p1, p2, K, _, _ = _essential_matches(1, 250, 0.4, noise=0.3)
E, m = so.find_essential_mat(p1, p2, K, _RANSAC, 0.999, 1.0, 1000, random_state=1)
out["E"], out["mE"] = E.ravel().tolist(), m.ravel().tolist()
print(json.dumps(out))
"""


def test_avx2_build_agrees_with_the_baseline_build(tmp_path) -> None:
    """The loop is compiled twice (baseline and AVX2+FMA, picked by the CPU):
    on a clear problem both give the same masks and matrices to rounding."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    import scgp_robust

    script = _ISA_SCRIPT.format(tests=str(Path(__file__).parent))
    # The child imports the package this process imported (the installed
    # wheel, not a source tree in the working directory without the build).
    home = str(Path(scgp_robust.__file__).resolve().parent.parent)
    runs = []
    for flag in ("1", "0"):
        env = dict(os.environ, SCGP_ROBUST_NATIVE_AVX2=flag,
                   PYTHONPATH=os.pathsep.join([home, os.environ.get("PYTHONPATH", "")]))
        done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                              text=True, cwd=tmp_path)
        assert done.returncode == 0, done.stderr[-2000:]
        runs.append(json.loads(done.stdout))
    fast, base = runs
    assert base["avx2"] is False
    if not fast["avx2"]:
        pytest.skip("this CPU (or compiler) has no AVX2 build to compare")
    for key in ("mH", "mF", "mE"):
        assert fast[key] == base[key]
    np.testing.assert_allclose(fast["H"], base["H"], rtol=1e-6, atol=1e-9)
    for key in ("F", "E"):
        F1, F2 = np.array(fast[key]), np.array(base[key])
        assert min(np.abs(F1 - F2).max(), np.abs(F1 + F2).max()) < 1e-6


def _nearest_by_brute_force(xy: np.ndarray, k: int) -> np.ndarray:
    """The k nearest other points of each point, ties to the lower index."""
    d = ((xy[:, None, :] - xy[None, :, :]) ** 2).sum(axis=-1)
    np.fill_diagonal(d, np.inf)
    index = np.arange(xy.shape[0])
    return np.array([np.lexsort((index, row))[:k] for row in d])


@pytest.mark.parametrize("layout", ["uniform", "grid", "line", "clustered"])
@pytest.mark.parametrize("n", [5, 60, 700])
def test_compiled_consistency_matches_brute_force(layout: str, n: int) -> None:
    # The grid search of the compiled neighbours is exact, ties included:
    # gridded points (many equal distances), a line (a one-cell-high grid)
    # and two tight clusters far apart (most cells empty).
    from scgp_robust._native_loop import consistency_kernel

    rng = np.random.default_rng(n)
    data = rng.uniform(0, 640, (n, 4))
    if layout == "grid":
        data = np.round(data / 80) * 80
    elif layout == "line":
        data[:, 1] = 7.0
        data[:, 3] = 0.5 * data[:, 2]
    elif layout == "clustered":
        data[: n // 2] = rng.normal(0, 1e-3, (n // 2, 4))
    k = min(8, n - 1)
    a = _nearest_by_brute_force(data[:, :2], k)
    b = _nearest_by_brute_force(data[:, 2:], k)
    expected = (a[:, :, None] == b[:, None, :]).any(axis=2).sum(axis=1) / k
    kernel = consistency_kernel()
    assert kernel is not None
    np.testing.assert_array_equal(kernel(data, k), expected)
