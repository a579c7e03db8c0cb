"""Property-based tests (hypothesis) of every public entry point.

Two kinds of properties:

* fuzzing: arbitrary arrays (any shape, NaN/inf, huge and tiny values, any
  threshold) give either a ``ValueError`` or a *valid* answer (inliers
  within the threshold, at least a minimal sample of them, finite
  parameters) -- never another exception, a warning or a garbage model;
* invariance: on well-posed problems (inliers and outliers separated by a
  wide gap) the result does not change under a permutation of the points,
  a similarity transform of the coordinates (threshold scaled with it),
  float32 instead of float64 input, duplicated points, or a repeated seed.

Example counts come from the hypothesis profile (tests/conftest.py).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _reliability_cases import (
    HAVE_CV2,
    HAVE_O3D,
    _gap_circle,
    _gap_homography,
    _gap_line,
    _gap_plane,
    _gap_regression,
    _gap_rigid,
    _planted_matrix,
    _planted_rect,
    _rotation,
)
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from scgp_robust import SCGPEstimator, SCGPRegressor, scgp, scgp_rectangular
from scgp_robust.models import get_model
from scgp_robust.registration import register_correspondences

pytestmark = pytest.mark.filterwarnings("error")

seeds = st.integers(0, 2**32 - 1)

# --------------------------------------------------------------------------
# strategies for arbitrary (bad) input

_special = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1e12, -1e12, 1e-12, 1e300, 5e-324])
_values = st.one_of(
    st.floats(-10, 10, allow_nan=False, width=64),
    st.floats(-1e12, 1e12, allow_nan=False),
    _special,
)
thresholds = st.one_of(
    st.floats(1e-3, 1.0),
    st.sampled_from([0.0, -1.0, np.nan, np.inf, 1e300, 1e-300]),
    st.integers(-3, 3),
)


_ANY_COLS = st.integers(1, 4)


@st.composite
def arrays(draw, n_max: int = 25, cols=_ANY_COLS, dtype=None, elements=_values):
    n = draw(st.integers(0, n_max))
    d = draw(cols)
    kind = draw(st.sampled_from(["clean", "special", "identical", "integer"]))
    if kind == "clean":
        a = draw(hnp.arrays(np.float64, (n, d), elements=st.floats(-5, 5, width=64)))
    elif kind == "special":
        a = draw(hnp.arrays(np.float64, (n, d), elements=elements))
    elif kind == "identical":
        a = np.full((n, d), draw(st.floats(-1e6, 1e6)))
    else:
        a = draw(hnp.arrays(np.int64, (n, d), elements=st.integers(-50, 50))).astype(np.float64)
    shape = draw(st.sampled_from(["2d", "2d", "2d", "1d", "3d"]))
    if shape == "1d":
        a = a.ravel()
    elif shape == "3d" and d:
        a = a[:, None, :]
    if dtype is None:
        dtype = draw(st.sampled_from([np.float64, np.float32, np.int32]))
    with np.errstate(all="ignore"):
        if np.dtype(dtype).kind == "i":
            a = np.where(np.isfinite(a) & (np.abs(a) < 2**31), a, 0).astype(dtype)
        else:
            a = a.astype(dtype)
    return a


def _valid_single(est, X, model_name) -> None:
    """A fitted estimator's answer is a model, not garbage."""
    data = np.asarray(X, dtype=np.float64)
    model = est.geometric_model_
    n = data.shape[0]
    assert est.inlier_mask_.dtype == bool and est.inlier_mask_.shape == (n,)
    assert np.all(np.isfinite(est.model_))
    assert np.count_nonzero(est.inlier_mask_) >= model.min_samples
    r = est.residuals(X)
    assert np.all(np.isfinite(r)) and np.all(r >= 0)
    assert np.all(r[est.inlier_mask_] <= est.residual_threshold_ * (1 + 1e-9))
    assert np.all(np.isfinite(est.inlier_scores_))


# --------------------------------------------------------------------------
# fuzzing


@given(
    model=st.sampled_from(["line", "plane", "circle", "hyperplane", "line_nd"]),
    X=arrays(),
    threshold=st.one_of(st.none(), thresholds),
    n_hypotheses=st.sampled_from([1, 5, 30, 0, -2]),
)
def test_fuzz_single_set_estimator(model, X, threshold, n_hypotheses) -> None:
    est = SCGPEstimator(model, residual_threshold=threshold, n_hypotheses=n_hypotheses,
                        random_state=0)
    try:
        est.fit(X)
    except ValueError:
        return
    _valid_single(est, X, model)


@given(
    model=st.sampled_from(["homography", "affine", "partial_affine", "rigid"]),
    src=arrays(cols=st.sampled_from([2, 3])),
    dst=arrays(cols=st.sampled_from([2, 3])),
    threshold=thresholds,
)
def test_fuzz_paired_estimator(model, src, dst, threshold) -> None:
    est = SCGPEstimator(model, residual_threshold=threshold, n_hypotheses=20, random_state=0)
    try:
        est.fit(src, dst)
    except ValueError:
        return
    assert np.count_nonzero(est.inlier_mask_) >= est.geometric_model_.min_samples
    r = est.residuals(src, dst)
    assert np.all(np.isfinite(est.model_))
    assert np.all(r[est.inlier_mask_] <= est.residual_threshold_ * (1 + 1e-9))


@given(X=arrays(), y=arrays(cols=st.just(1)), threshold=st.one_of(st.none(), thresholds))
def test_fuzz_regressor(X, y, threshold) -> None:
    y = y.ravel() if y.ndim > 1 else y
    reg = SCGPRegressor(residual_threshold=threshold, max_trials=20, random_state=0)
    try:
        reg.fit(X, y)
    except ValueError:
        return
    pred = reg.predict(X)
    assert np.all(np.isfinite(pred))
    assert reg.inlier_mask_.sum() >= 1


@given(
    A=hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=12),
                 elements=_values),
    symmetrize=st.booleans(),
    tol=thresholds,
    discretization=st.sampled_from(["optimal", "fast", 1, 3, 0, "bad"]),
)
def test_fuzz_scgp(A, symmetrize, tol, discretization) -> None:
    if symmetrize and A.ndim == 2 and A.shape[0] == A.shape[1]:
        with np.errstate(all="ignore"):
            A = (A + A.T) / 2
    try:
        r = scgp(A, tol=tol, discretization=discretization)
    except ValueError:
        return
    assert r.mask.shape == (A.shape[0],) and r.mask.any()
    assert np.all(np.isfinite(r.indicator)) and abs(np.linalg.norm(r.indicator) - 1) < 1e-6
    assert 0 <= r.ambiguity <= 1


@given(
    A=hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=12),
                 elements=_values),
    discretization=st.sampled_from(["optimal", "fast", 1, 2, 0]),
)
def test_fuzz_scgp_rectangular(A, discretization) -> None:
    try:
        r = scgp_rectangular(A, discretization=discretization)
    except ValueError:
        return
    assert r.col_mask.shape == (A.shape[1],)
    # No columns only when no joint set beats the empty one (score 0).
    assert r.col_mask.any() or r.score == 0
    assert np.all(np.isfinite(r.row_indicator)) and np.all(np.isfinite(r.col_indicator))
    assert 0 <= r.ambiguity <= 1


@given(P=arrays(cols=st.sampled_from([3, 3, 2])), Q=arrays(cols=st.sampled_from([3, 3, 4])),
       threshold=thresholds)
def test_fuzz_register_correspondences(P, Q, threshold) -> None:
    try:
        r = register_correspondences(P, Q, max_correspondence_distance=threshold,
                                     random_state=0)
    except ValueError:
        return
    T = r.transformation
    assert T.shape == (4, 4) and np.all(np.isfinite(T))
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
    assert r.inlier_mask.sum() >= 3


@pytest.mark.skipif(not HAVE_CV2, reason="OpenCV not installed")
@given(src=arrays(cols=st.just(2)), dst=arrays(cols=st.just(2)), threshold=thresholds)
def test_fuzz_find_homography(src, dst, threshold) -> None:
    from scgp_robust.opencv import find_homography

    try:
        H, mask = find_homography(src, dst, 8, threshold)
    except ValueError:
        return
    n = len(src)
    assert mask.shape == (n, 1) and mask.dtype == np.uint8
    if H is None:
        assert not mask.any()
    else:
        assert H.shape == (3, 3) and np.all(np.isfinite(H)) and mask.sum() >= 4


@pytest.mark.skipif(not HAVE_O3D, reason="Open3D not installed")
@given(P=arrays(cols=st.sampled_from([3, 3, 2])), threshold=thresholds,
       iters=st.sampled_from([1, 10, 0, -1]))
def test_fuzz_segment_plane(P, threshold, iters) -> None:
    from scgp_robust.open3d import segment_plane

    try:
        plane, inliers = segment_plane(P, threshold, num_iterations=iters, seed=0)
    except ValueError:
        return
    plane = np.asarray(plane)
    assert plane.shape == (4,) and np.all(np.isfinite(plane))
    if inliers:
        assert len(inliers) >= 3 and abs(np.linalg.norm(plane[:3]) - 1) < 1e-9
        assert inliers == sorted(set(inliers))
    else:
        assert not plane.any()


# --------------------------------------------------------------------------
# invariance on well-posed problems

sizes = st.tuples(st.integers(20, 50), st.integers(0, 20))


def _fit(model, args, t, seed=0, n_hypotheses=60):
    return SCGPEstimator(model, residual_threshold=t, n_hypotheses=n_hypotheses,
                         random_state=seed).fit(*args)


_SINGLE = {"line": (_gap_line, 0.05), "plane": (_gap_plane, 0.05), "circle": (_gap_circle, 0.05)}


@given(model=st.sampled_from(sorted(_SINGLE)), seed=seeds, size=sizes, data=st.data())
def test_permutation_invariance_single_set(model, seed, size, data) -> None:
    gen, t = _SINGLE[model]
    X, truth = gen(np.random.default_rng(seed), *size)
    perm = np.asarray(data.draw(st.permutations(range(len(X)))))
    a = _fit(model, (X,), t)
    b = _fit(model, (X[perm],), t)
    assert np.array_equal(a.inlier_mask_, truth)
    assert np.array_equal(b.inlier_mask_, truth[perm])
    # Same inliers, same least-squares model (up to summation order).
    np.testing.assert_allclose(a.residuals(X), b.residuals(X), atol=1e-7 * t)


@given(seed=seeds, size=sizes, data=st.data())
def test_permutation_invariance_homography(seed, size, data) -> None:
    src, dst, truth = _gap_homography(np.random.default_rng(seed), *size)
    perm = np.asarray(data.draw(st.permutations(range(len(src)))))
    # A 4-point model at 50 % inliers: 60 hypotheses fail about once in 800
    # problems (no clean, well-spread sample; measured), which a property run
    # of 1000 examples would hit. The property is invariance, not the budget.
    a = _fit("homography", (src, dst), 2.0, n_hypotheses=200)
    b = _fit("homography", (src[perm], dst[perm]), 2.0, n_hypotheses=200)
    assert np.array_equal(a.inlier_mask_, truth)
    assert np.array_equal(b.inlier_mask_, truth[perm])
    np.testing.assert_allclose(a.residuals(src, dst), b.residuals(src, dst), atol=1e-3)


@given(seed=seeds, size=sizes, data=st.data())
def test_permutation_invariance_regressor(seed, size, data) -> None:
    X, y, truth = _gap_regression(np.random.default_rng(seed), *size)
    perm = np.asarray(data.draw(st.permutations(range(len(X)))))
    a = SCGPRegressor(residual_threshold=0.1, random_state=0).fit(X, y)
    b = SCGPRegressor(residual_threshold=0.1, random_state=0).fit(X[perm], y[perm])
    assert np.array_equal(a.inlier_mask_, truth)
    assert np.array_equal(b.inlier_mask_, truth[perm])
    np.testing.assert_allclose(a.predict(X), b.predict(X), atol=1e-9)


@given(seed=seeds, data=st.data())
def test_permutation_invariance_registration(seed, data) -> None:
    P, Q, truth = _gap_rigid(np.random.default_rng(seed), 30, 15)
    perm = np.asarray(data.draw(st.permutations(range(len(P)))))
    a = register_correspondences(P, Q, max_correspondence_distance=0.05, random_state=0)
    b = register_correspondences(P[perm], Q[perm], max_correspondence_distance=0.05,
                                 random_state=0)
    assert np.array_equal(a.inlier_mask, truth)
    assert np.array_equal(b.inlier_mask, truth[perm])
    np.testing.assert_allclose(a.transformation, b.transformation, atol=1e-9)


@given(seed=seeds, data=st.data(), rect=st.booleans())
def test_permutation_invariance_scgp(seed, data, rect) -> None:
    rng = np.random.default_rng(seed)
    if rect:
        A, truth = _planted_rect(rng)
        pr = np.asarray(data.draw(st.permutations(range(A.shape[0]))))
        pc = np.asarray(data.draw(st.permutations(range(A.shape[1]))))
        a, b = scgp_rectangular(A), scgp_rectangular(A[np.ix_(pr, pc)])
        assert np.array_equal(a.col_mask, truth) and np.array_equal(b.col_mask, truth[pc])
        np.testing.assert_allclose(b.col_indicator, a.col_indicator[pc], atol=1e-5)
    else:
        A, truth = _planted_matrix(rng)
        p = np.asarray(data.draw(st.permutations(range(A.shape[0]))))
        a, b = scgp(A), scgp(A[np.ix_(p, p)])
        assert np.array_equal(a.mask, truth) and np.array_equal(b.mask, truth[p])
        np.testing.assert_allclose(b.indicator, a.indicator[p], atol=1e-5)
        assert abs(a.eigenvalue - b.eigenvalue) <= 1e-9 * abs(a.eigenvalue)


def _rot2(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


similarity = st.tuples(
    st.floats(0, 2 * np.pi),  # rotation angle (2-D) / seed of a 3-D rotation
    st.integers(-6, 6),  # log10 of the scale
    st.floats(-1e3, 1e3),  # translation (times the scale)
)


@given(model=st.sampled_from(sorted(_SINGLE)), seed=seeds, size=sizes, sim=similarity)
def test_similarity_invariance_single_set(model, seed, size, sim) -> None:
    gen, t = _SINGLE[model]
    X, truth = gen(np.random.default_rng(seed), *size)
    angle, log_s, shift = sim
    s = 10.0**log_s
    d = X.shape[1]
    R = _rot2(angle) if d == 2 else _rotation(np.random.default_rng(int(angle * 1e6)))
    Y = s * (X @ R.T) + s * shift * np.ones(d) / np.sqrt(d)
    a = _fit(model, (X,), t)
    b = _fit(model, (Y,), s * t)
    assert np.array_equal(a.inlier_mask_, truth)
    assert np.array_equal(b.inlier_mask_, truth)
    # The model moves with the points: residuals scale by s.
    np.testing.assert_allclose(b.residuals(Y) / s, a.residuals(X), atol=1e-6 * t)


@given(seed=seeds, size=sizes, sim1=similarity, sim2=similarity)
def test_similarity_invariance_homography(seed, size, sim1, sim2) -> None:
    """A similarity of each image, with its own scale (1e-3 to 1e3): residuals are in
    destination units, so the threshold scales with the destination image only."""
    src, dst, truth = _gap_homography(np.random.default_rng(seed), *size)

    def move(p, sim):
        angle, log_s, shift = sim
        scale = 10.0 ** (log_s / 2)
        return scale * (p @ _rot2(angle).T) + scale * shift, scale

    src2, _ = move(src, sim1)
    dst2, s2 = move(dst, sim2)
    a = _fit("homography", (src, dst), 2.0, n_hypotheses=200)  # see the permutation test
    b = _fit("homography", (src2, dst2), 2.0 * s2, n_hypotheses=200)
    assert np.array_equal(a.inlier_mask_, truth)
    assert np.array_equal(b.inlier_mask_, truth)


@given(seed=seeds, sim=similarity)
def test_similarity_invariance_registration(seed, sim) -> None:
    P, Q, truth = _gap_rigid(np.random.default_rng(seed), 30, 15)
    angle, log_s, shift = sim
    s = 10.0**log_s
    R = _rotation(np.random.default_rng(int(angle * 1e6)))
    P2, Q2 = s * (P @ R.T) + s * shift, s * (Q @ R.T) + s * shift
    a = register_correspondences(P, Q, max_correspondence_distance=0.05, random_state=0)
    b = register_correspondences(P2, Q2, max_correspondence_distance=0.05 * s, random_state=0)
    assert np.array_equal(a.inlier_mask, truth) and np.array_equal(b.inlier_mask, truth)
    # Conjugated motion: same rotation up to R, translation scaled.
    np.testing.assert_allclose(R.T @ b.transformation[:3, :3] @ R, a.transformation[:3, :3],
                               atol=1e-6)


@given(model=st.sampled_from(sorted(_SINGLE) + ["homography"]), seed=seeds, size=sizes)
def test_float32_input_equals_its_float64_copy(model, seed, size) -> None:
    rng = np.random.default_rng(seed)
    if model == "homography":
        src, dst, truth = _gap_homography(rng, *size)
        args, t = (src, dst), 2.0
    else:
        gen, t = _SINGLE[model]
        X, truth = gen(rng, *size)
        args = (X,)
    a32 = tuple(a.astype(np.float32) for a in args)
    a64 = tuple(a.astype(np.float64) for a in a32)
    e32, e64, ref = _fit(model, a32, t), _fit(model, a64, t), _fit(model, args, t)
    assert e32.model_.tobytes() == e64.model_.tobytes()
    assert np.array_equal(e32.inlier_mask_, e64.inlier_mask_)
    assert np.array_equal(e32.inlier_mask_, truth) and np.array_equal(ref.inlier_mask_, truth)


@given(seed=seeds, factor=st.floats(1e-300, 1e300), rect=st.booleans())
def test_scgp_scale_invariance(seed, factor, rect) -> None:
    rng = np.random.default_rng(seed)
    if rect:
        A, truth = _planted_rect(rng)
        r = scgp_rectangular(A * factor)
        assert np.array_equal(r.col_mask, truth)
    else:
        A, truth = _planted_matrix(rng)
        r = scgp(A * factor)
        assert np.array_equal(r.mask, truth)
    for f32 in (A.astype(np.float32),):
        r32 = scgp_rectangular(f32) if rect else scgp(f32)
        assert np.array_equal(r32.col_mask if rect else r32.mask, truth)


@given(model=st.sampled_from(sorted(_SINGLE)), seed=seeds, size=sizes, k=st.integers(2, 4))
def test_duplicated_points_keep_their_labels(model, seed, size, k) -> None:
    gen, t = _SINGLE[model]
    X, truth = gen(np.random.default_rng(seed), *size)
    est = _fit(model, (np.repeat(X, k, axis=0),), t)
    assert np.array_equal(est.inlier_mask_, np.repeat(truth, k))


@given(model=st.sampled_from(sorted(_SINGLE)), seed=seeds, fit_seed=seeds,
       log_s=st.integers(-12, 12))
def test_coordinate_scale_invariance(model, seed, fit_seed, log_s) -> None:
    gen, t = _SINGLE[model]
    X, truth = gen(np.random.default_rng(seed), 30, 15)
    s = 10.0**log_s
    est = _fit(model, (X * s,), t * s, seed=fit_seed)
    assert np.array_equal(est.inlier_mask_, truth)


@given(seed=seeds, fit_seed=st.one_of(seeds, st.builds(np.random.default_rng, seeds)))
def test_same_seed_same_result(seed, fit_seed) -> None:
    X, _ = _gap_line(np.random.default_rng(seed), 30, 20)
    if isinstance(fit_seed, np.random.Generator):
        state = fit_seed.bit_generator.state
        a = _fit("line", (X,), 0.05, seed=fit_seed)
        fit_seed.bit_generator.state = state
        b = _fit("line", (X,), 0.05, seed=fit_seed)
    else:
        a, b = _fit("line", (X,), 0.05, seed=fit_seed), _fit("line", (X,), 0.05, seed=fit_seed)
    for attr in ("model_", "inlier_mask_", "inlier_scores_"):
        assert getattr(a, attr).tobytes() == getattr(b, attr).tobytes()


@given(model=st.sampled_from(["line", "plane", "circle", "homography", "rigid"]), seed=seeds)
def test_inputs_are_never_modified(model, seed) -> None:
    rng = np.random.default_rng(seed)
    if model == "homography":
        *args, _ = _gap_homography(rng, 20, 5)
        t = 2.0
    elif model == "rigid":
        *args, _ = _gap_rigid(rng, 20, 5)
        t = 0.05
    else:
        gen, t = _SINGLE[model]
        X, _ = gen(rng, 20, 5)
        args = [X]
    frozen = []
    for a in args:
        a = a.copy()
        a.flags.writeable = False
        frozen.append(a)
    copies = [a.copy() for a in frozen]
    est = _fit(model, frozen, t, n_hypotheses=20)
    est.predict(*frozen)
    for a, c in zip(frozen, copies, strict=True):
        assert np.array_equal(a, c)


@given(model=st.sampled_from(["line", "plane"]), seed=seeds, size=sizes)
def test_estimated_threshold_is_positive_and_finds_the_structure(model, seed, size) -> None:
    gen, _ = _SINGLE[model]
    X, truth = gen(np.random.default_rng(seed), size[0], min(size[1], size[0] // 2))
    est = SCGPEstimator(model, residual_threshold=None, n_hypotheses=60, random_state=0).fit(X)
    assert 0 < est.residual_threshold_ < 0.25  # the outliers' gap
    # All inliers lie within the estimated threshold of the true model; none beyond it count.
    assert not est.inlier_mask_[~truth].any()
    assert est.inlier_mask_[truth].mean() > 0.5


@given(seed=seeds, threshold=st.floats(0, 1e300, allow_nan=False))
def test_any_positive_threshold_gives_a_valid_line(seed, threshold) -> None:
    X, _ = _gap_line(np.random.default_rng(seed), 25, 10)
    assume(threshold != 0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            est = _fit("line", (X,), threshold, n_hypotheses=30)
        except ValueError as exc:
            assert "threshold" in str(exc) or "inliers" in str(exc)
            return
    _valid_single(est, X, "line")
    if threshold >= 10:  # farther than every point from any line through the data
        assert est.inlier_mask_.all()


def test_models_registry_covers_fuzzed_models() -> None:
    for name in ("line", "plane", "circle", "line_nd", "homography", "affine",
                 "partial_affine", "rigid"):
        assert get_model(name).min_samples >= 1
