"""The compiled path of `engine_fast.fit_correspondences` for H, F and E (``fit_pairs``).

For homographies, fundamental and essential matrices on every point, one
compiled call does the working copy, the frame and the loop that the
Python path does step by step. These tests hold it to that path: the same
model (to rounding: the frame's sums are added in another order), the same
inliers and generator use, diagnostics of the same loop, and the same
refusals.
"""

from __future__ import annotations

import numpy as np
import pytest
from _scenes import STEREO_K, stereo_projections

from scgp_robust import _native_loop, engine_fast

pytestmark = pytest.mark.skipif(
    _native_loop.fit_pairs_kernel("homography") is None,
    reason="the compiled loop is not built or is switched off",
)

H_TRUE = np.array([[1.05, 0.08, 20.0], [-0.05, 0.97, -10.0], [2e-4, -1e-4, 1.0]])


def _homography_scene(n: int, share: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 640, (n, 2))
    q = np.c_[src, np.ones(n)] @ H_TRUE.T
    dst = q[:, :2] / q[:, 2:] + rng.normal(0, 0.7, (n, 2))
    bad = rng.permutation(n)[: n - int(round(share * n))]
    dst[bad] = rng.uniform(0, 640, (bad.size, 2))
    return src, dst


def _fundamental_scene(n: int, share: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x1, x2 = stereo_projections(rng, n)
    x2 = x2 + rng.normal(0, 0.5, x2.shape)
    bad = rng.permutation(n)[: n - int(round(share * n))]
    x2[bad] = rng.uniform(x2.min(0), x2.max(0), (bad.size, 2))
    return x1, x2


def _essential_scene(n: int, share: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalized camera coordinates (``K⁻¹ x``) of a fundamental-matrix scene."""
    x1, x2 = _fundamental_scene(n, share, seed)
    f, c = STEREO_K[0, 0], STEREO_K[0:2, 2]
    return (x1 - c) / f, (x2 - c) / f


def _fit(model: str, src, dst, t: float, random_state, diagnostics: bool, scores=None):
    return engine_fast.fit_correspondences(
        model, src, dst, threshold=t, max_iters=2000, confidence=0.995,
        random_state=random_state, diagnostics=diagnostics, scores=scores,
    )


def _python_path(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_native_loop, "fit_pairs_kernel", lambda model: None)


def _unit(M: np.ndarray) -> np.ndarray:
    m = M.reshape(-1) / np.linalg.norm(M)
    return m if m[np.argmax(np.abs(m))] > 0 else -m


_CASES = [
    ("homography", 30, 0.8, 3.0),
    ("homography", 200, 0.5, 1.0),
    ("homography", 300, 0.2, 3.0),  # hard: the neighbourhood prior runs
    ("fundamental", 60, 0.8, 1.0),
    ("fundamental", 300, 0.4, 1.5),
]


@pytest.mark.parametrize("with_scores", [False, True])
@pytest.mark.parametrize("diagnostics", [False, True])
@pytest.mark.parametrize(("model", "n", "share", "t"), _CASES)
def test_compiled_path_gives_the_python_paths_answer(
    monkeypatch: pytest.MonkeyPatch, model: str, n: int, share: float, t: float,
    diagnostics: bool, with_scores: bool,
) -> None:
    scene = _homography_scene if model == "homography" else _fundamental_scene
    for seed in range(3):
        src, dst = scene(n, share, seed)
        # Match qualities as a matcher's ratio margins give them: spanning
        # more than 1 (so that the loop rescales them), noisy, and higher
        # for the matches the scene made correct.
        scores = None
        if with_scores:
            q = np.random.default_rng(seed + 50).normal(0, 1, n)
            scores = 3.0 * q - 4.0 * (np.arange(n) % 5 == 0)
        fast = _fit(model, src, dst, t, seed, diagnostics, scores)
        with monkeypatch.context() as m:
            _python_path(m)
            slow = _fit(model, src, dst, t, seed, diagnostics, scores)
        assert fast.params is not None and slow.params is not None
        np.testing.assert_array_equal(fast.inlier_mask, slow.inlier_mask)
        np.testing.assert_allclose(_unit(fast.params), _unit(slow.params), rtol=0, atol=1e-8)
        if diagnostics:
            # A rounding-level difference of the frame can flip a borderline
            # sample test and so add a round: the diagnostics describe the
            # same loop, not necessarily the same last pass.
            assert fast.n_samples == pytest.approx(slow.n_samples, rel=0.05)
            assert fast.indicator.shape == (n,) and fast.indicator.max() == 1.0
            assert 0.0 <= fast.ambiguity <= 1.0
            if fast.n_samples == slow.n_samples:
                np.testing.assert_allclose(fast.indicator, slow.indicator, rtol=0, atol=1e-6)
                assert fast.ambiguity == pytest.approx(slow.ambiguity, abs=1e-6)
        else:
            assert fast.indicator is None and fast.n_samples == slow.n_samples == 0


@pytest.mark.parametrize("diagnostics", [False, True])
@pytest.mark.parametrize(("n", "share"), [(40, 0.8), (300, 0.5)])
def test_essential_matrices_are_the_python_paths_bit_for_bit(
    monkeypatch: pytest.MonkeyPatch, n: int, share: float, diagnostics: bool
) -> None:
    """E's frame is the identity: the compiled call copies, and nothing rounds differently."""
    for seed in range(3):
        x1, x2 = _essential_scene(n, share, seed)
        t = 1.0 / STEREO_K[0, 0]
        fast = _fit("essential", x1, x2, t, seed, diagnostics)
        with monkeypatch.context() as m:
            _python_path(m)
            slow = _fit("essential", x1, x2, t, seed, diagnostics)
        assert fast.params is not None
        assert fast.params.tobytes() == slow.params.tobytes()
        np.testing.assert_array_equal(fast.inlier_mask, slow.inlier_mask)
        assert fast.n_samples == slow.n_samples
        if diagnostics:
            np.testing.assert_array_equal(fast.indicator, slow.indicator)
            assert fast.ambiguity == slow.ambiguity


def test_hard_problems_rank_the_working_frame(monkeypatch: pytest.MonkeyPatch) -> None:
    """The neighbourhood prior sees the normalized pairs, as on the Python path."""
    seen: list[np.ndarray] = []
    original = engine_fast._prior_order

    def spy(data, spec_idx, scores):
        seen.append(data.copy())
        return original(data, spec_idx, scores)

    monkeypatch.setattr(engine_fast, "_prior_order", spy)
    src, dst = _homography_scene(300, 0.2, 0)
    fit = _fit("homography", src, dst, 3.0, 0, False)
    assert fit.params is not None
    assert len(seen) == 1
    d = seen[0]
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=1e-12)
    for cols in (slice(0, 2), slice(2, 4)):
        assert np.sqrt((d[:, cols] ** 2).sum(axis=1).mean()) == pytest.approx(1.0)


def test_a_generator_is_drawn_from_alike(monkeypatch: pytest.MonkeyPatch) -> None:
    src, dst = _homography_scene(80, 0.7, 1)
    fast_rng = np.random.default_rng(5)
    _fit("homography", src, dst, 2.0, fast_rng, False)
    with monkeypatch.context() as m:
        _python_path(m)
        slow_rng = np.random.default_rng(5)
        _fit("homography", src, dst, 2.0, slow_rng, False)
    assert fast_rng.integers(1 << 62) == slow_rng.integers(1 << 62)


def test_an_int_random_state_seeds_as_its_generator_would(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The cached first draw of an int seed is the draw its generator makes."""
    src, dst = _homography_scene(90, 0.6, 3)
    for seed in (0, 7, 2**31):
        by_int = _fit("homography", src, dst, 2.0, seed, False)
        engine_fast._FIRST_DRAWS.clear()
        monkeypatch.setattr(engine_fast, "_first_draw", engine_fast._seeded_rng)
        by_generator = _fit("homography", src, dst, 2.0, seed, False)
        monkeypatch.undo()
        assert by_int.params.tobytes() == by_generator.params.tobytes()
        np.testing.assert_array_equal(by_int.inlier_mask, by_generator.inlier_mask)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_is_refused_without_drawing(bad: float) -> None:
    src, dst = _homography_scene(40, 0.8, 2)
    dst[7, 1] = bad
    rng = np.random.default_rng(3)
    with pytest.raises(ValueError, match="dst contains 1 NaN or infinite"):
        _fit("homography", src, dst, 2.0, rng, False)
    assert rng.integers(1 << 62) == np.random.default_rng(3).integers(1 << 62)


def test_huge_finite_coordinates_take_the_python_path() -> None:
    """Column sums that overflow: the compiled call declines, the caller's path decides."""
    src, dst = _homography_scene(40, 0.8, 2)
    src[0] = 1.6e308
    src[1] = 1.6e308
    schedule = engine_fast.DEFAULT_SCHEDULE["homography"]
    config = engine_fast._native_config("homography", 0.0, -5.0, 100, schedule)
    kernel = _native_loop.fit_pairs_kernel("homography")
    rng = np.random.default_rng(0)
    order = np.empty(0, dtype=np.int64)
    assert kernel("homography", src, dst, 2.0, False, 4, order, rng, None, config) is None
    fit = _fit("homography", src, dst, 2.0, 0, False)  # does not raise
    assert fit.inlier_mask.shape == (40,)


def test_coincident_points_give_no_model() -> None:
    src = np.full((12, 2), 5.0)
    dst = np.random.default_rng(0).uniform(0, 100, (12, 2))
    for model in ("homography", "fundamental", "essential"):
        fit = _fit(model, src, dst, 2.0, 0, True)
        assert fit.params is None
        assert not fit.inlier_mask.any()


def test_inputs_are_not_written_and_any_layout_is_read() -> None:
    src, dst = _homography_scene(120, 0.6, 4)
    # float32 rows and a strided view: the compiled call copies both.
    wide = np.zeros((120, 4))
    wide[:, 0:2] = dst
    src32 = src.astype(np.float32)
    before = (src32.copy(), wide.copy())
    a = _fit("homography", src32, wide[:, 0:2], 2.0, 0, False)
    b = _fit("homography", src32.astype(np.float64), np.ascontiguousarray(dst), 2.0, 0, False)
    np.testing.assert_array_equal(src32, before[0])
    np.testing.assert_array_equal(wide, before[1])
    assert a.params.tobytes() == b.params.tobytes()
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)


def test_switching_the_compiled_loop_off_switches_this_path_off(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("SCGP_ROBUST_NATIVE", "0")
    assert _native_loop.fit_pairs_kernel("homography") is None
    src, dst = _homography_scene(60, 0.7, 0)
    assert _fit("homography", src, dst, 2.0, 0, False).params is not None
