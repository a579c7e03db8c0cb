"""scikit-image's own ransac tests, ported to `scgp_robust.skimage.ransac`, and its contract.

Upstream: scikit-image/scikit-image, ``tests/skimage/measure/test_fit.py``
(``skimage/measure/tests/test_fit.py`` before the move), the version with
0.26's ``from_estimate`` API. Every ``test_ransac_*`` / custom-class test of
that file is ported below under its upstream name, with upstream's
expectations; where the outcome is a model, scikit-image's own ``ransac``
runs on the same input too and the two are compared. Not ported:
``test_ransac_dynamic_max_trials`` and ``..._clipping``, which test
scikit-image's private ``_dynamic_max_trials`` (SCGP has no RANSAC stopping
rule), and the tests of the model classes themselves (they do not call
``ransac``).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

pytest.importorskip("skimage")

from numpy.testing import assert_almost_equal, assert_equal  # noqa: E402
from skimage import measure as skm  # noqa: E402
from skimage import transform as skt  # noqa: E402
from skimage._shared.testing import assert_stacklevel  # noqa: E402
from skimage.measure import CircleModel, EllipseModel, LineModelND  # noqa: E402
from skimage.measure.fit import add_from_estimate  # noqa: E402
from skimage.transform import AffineTransform  # noqa: E402

from scgp_robust.skimage import ransac  # noqa: E402

# --------------------------------------------------------------------------
# Ported upstream tests
# --------------------------------------------------------------------------


def test_ransac_shape():
    """Upstream ``test_ransac_shape``: a circle with three gross outliers."""
    model0 = CircleModel((10, 12), 3)
    t = np.linspace(0, 2 * np.pi, 1000)
    data0 = model0.predict_xy(t)
    outliers = (10, 30, 200)
    data0[outliers[0], :] = (1000, 1000)
    data0[outliers[1], :] = (-50, 50)
    data0[outliers[2], :] = (-100, -10)

    model_est, inliers = ransac(data0, CircleModel, 3, 5, rng=1)
    ransac(data0, CircleModel, 3, 5, rng=1)

    assert isinstance(model_est, CircleModel)
    assert_almost_equal(model0.center, model_est.center)
    assert_almost_equal(model0.radius, model_est.radius)
    # Upstream checks `outlier not in inliers` on the boolean mask, which
    # only tests the values True/False; the intended check is by index:
    assert not inliers[list(outliers)].any() and inliers.sum() == 997
    # scikit-image's own answer on the same data.
    ref, ref_inliers = skm.ransac(data0, CircleModel, 3, 5, rng=1)
    assert_almost_equal(ref.center, model_est.center)
    assert_equal(ref_inliers, inliers)


@pytest.fixture
def ransac_params():
    rng = np.random.default_rng(12373240)
    src = 100 * rng.random((50, 2))
    model = AffineTransform(scale=(0.5, 0.3), rotation=1, translation=(10, 20))
    dst = model(src)
    outliers = (0, 5, 20)
    dst[outliers[0]] = (10000, 10000)
    dst[outliers[1]] = (-100, 100)
    dst[outliers[2]] = (50, 50)
    return src, dst, model, outliers, rng


def test_ransac_geometric(ransac_params):
    """Upstream ``test_ransac_geometric``: an affine map from samples of 2 (fewer than
    its 3-point minimum: the class's own ``from_estimate`` makes the hypotheses)."""
    src, dst, model0, outliers, rng = ransac_params
    src_copy, dst_copy = src.copy(), dst.copy()
    model_est, inliers = ransac((src, dst), AffineTransform, 2, 20, rng=rng)
    assert isinstance(model_est, AffineTransform)
    assert_almost_equal(model0.params, model_est.params)
    assert np.all(np.nonzero(~inliers)[0] == outliers)
    # Not mutated.
    assert_equal(src, src_copy)
    assert_equal(dst, dst_copy)
    # The native path (3-point samples) gives the same answer.
    model3, inliers3 = ransac((src, dst), AffineTransform, 3, 20, rng=0)
    assert_almost_equal(model0.params, model3.params)
    assert_equal(inliers3, inliers)


def test_custom_estimate_warning(ransac_params):
    """Upstream ``test_custom_estimate_warning``: a class with only ``estimate``
    works, with scikit-image's FutureWarning once, pointing at the caller."""
    src, dst, model0, outliers, rng = ransac_params

    class C:
        """Custom class"""

        def __init__(self):
            self._model = AffineTransform()

        @property
        def params(self):
            return self._model.params

        def estimate(self, src, dst):
            self._model = AffineTransform.from_estimate(src, dst)
            return bool(self._model)

        def residuals(self, src, dst):
            return self._model.residuals(src, dst)

    msg = (
        "Passing custom classes without `from_estimate` has been deprecated "
        "since version 0.26 and will be removed in version 2.2. "
        "Add `from_estimate` class method to custom class to avoid this "
        "warning."
    )
    with pytest.warns(FutureWarning, match=msg) as record:
        model_est, inliers = ransac((src, dst), C, 2, 20, rng=rng)
    assert_stacklevel(record)
    assert len(record) == 1
    assert_almost_equal(model0.params, model_est.params)
    assert isinstance(model_est, C)

    # Upstream's check of the patched class itself (skimage's helper).
    with pytest.warns(FutureWarning, match=msg):
        patched_class = add_from_estimate(C)
    assert bool(patched_class.from_estimate(src, dst))
    bad_tf = patched_class.from_estimate(np.ones_like(src), dst)
    assert not bool(bad_tf)
    assert str(bad_tf) == "`C` estimation failed"


def test_ransac_model_class_protocol(ransac_params):
    """Upstream ``test_ransac_model_class_protocol``: TypeError for classes off the protocol."""
    src, dst, model0, outliers, rng = ransac_params

    class D:
        """Class without `residuals` method."""

        @classmethod
        def from_estimate(cls, data):
            return cls()

    with pytest.raises(TypeError, match="`model_class` "):
        ransac((src, dst), D, 2, 20, rng=rng)

    class E:
        """Class without `from_estimate` or `estimate`"""

        def residuals(self, data):
            return data

    with pytest.raises(TypeError, match="Class .* must have `from_estimate` "):
        ransac((src, dst), E, 2, 20, rng=rng)


def test_custom_from_estimate_classmethod(ransac_params):
    """Upstream ``test_custom_from_estimate_classmethod``: ``from_estimate`` is a class method."""
    src, dst, model0, outliers, rng = ransac_params

    class F:
        def from_estimate(self, data):
            return self

        def residuals(self, data):
            return data

    with pytest.raises(TypeError, match="`from_estimate` must be a class method"):
        ransac((src, dst), F, 2, 20, rng=rng)


def test_ransac_is_data_valid():
    """Upstream ``test_ransac_is_data_valid``: a callback that rejects every sample.

    Upstream passes ``np.empty((10, 2))``, whose uninitialized values may be
    NaN, which we reject with a ValueError (README, "Differences"); zeros
    keep the test's point: no sample passes, so no model.
    """

    def is_data_valid(data):
        return data.shape[0] > 2

    calls = []

    def counting(data):
        calls.append(data.shape)
        return is_data_valid(data)

    with pytest.warns(UserWarning, match="No inliers found"):
        model, inliers = ransac(
            np.zeros((10, 2)), LineModelND, 2, np.inf, is_data_valid=counting, rng=1
        )
    assert_equal(model, None)
    assert_equal(inliers, None)
    # The callback saw samples of min_samples points, as in scikit-image.
    assert calls and set(calls) == {(2, 2)}
    # And a positive finite threshold on data with a line takes the same path.
    x = np.linspace(0, 1, 10)
    with pytest.warns(UserWarning, match="No inliers found"):
        assert ransac(np.c_[x, 2 * x], LineModelND, 2, 0.1, is_data_valid=is_data_valid) == (
            None,
            None,
        )


def test_ransac_is_model_valid():
    """Upstream ``test_ransac_is_model_valid``: a callback that rejects every model."""

    def is_model_valid(model, data):
        return False

    with pytest.warns(UserWarning, match="No inliers found"):
        model, inliers = ransac(
            np.zeros((10, 2), dtype=np.float64),
            LineModelND,
            2,
            np.inf,
            is_model_valid=is_model_valid,
            rng=1,
        )
    assert_equal(model, None)
    assert_equal(inliers, None)
    # On data where models exist the callback is what rejects them, and it
    # receives the class's own model of the sample.
    seen = []

    def recording(model, data):
        seen.append(type(model))
        return False

    x = np.linspace(0, 1, 10)
    with pytest.warns(UserWarning, match="No inliers found"):
        assert ransac(np.c_[x, 2 * x], LineModelND, 2, 0.1, is_model_valid=recording) == (
            None,
            None,
        )
    assert seen and set(seen) == {LineModelND}


def test_ransac_invalid_input():
    """Upstream ``test_ransac_invalid_input``: scikit-image's ValueErrors (``model_class=None``)."""
    with pytest.raises(ValueError):
        ransac(np.zeros((10, 2)), None, min_samples=2, residual_threshold=-0.5)
    with pytest.raises(ValueError):
        ransac(np.zeros((10, 2)), None, min_samples=2, residual_threshold=0, max_trials=-1)
    with pytest.raises(ValueError):
        ransac(np.zeros((10, 2)), None, min_samples=2, residual_threshold=0, stop_probability=-1)
    with pytest.raises(ValueError):
        ransac(
            np.zeros((10, 2)), None, min_samples=2, residual_threshold=0, stop_probability=1.01
        )
    with pytest.raises(ValueError):
        ransac(np.zeros((10, 2)), None, min_samples=0, residual_threshold=0)
    with pytest.raises(ValueError):
        ransac(np.zeros((10, 2)), None, min_samples=11, residual_threshold=0)
    with pytest.raises(ValueError):
        ransac(np.zeros((10, 2)), None, min_samples=-1, residual_threshold=0)


def test_ransac_sample_duplicates():
    """Upstream ``test_ransac_sample_duplicates``: no sample repeats a point.

    Upstream's zero threshold admits no inlier, so it ends in "No inliers
    found" (ours without sampling: no residual is below 0). The duplicate
    check is then exercised at a positive threshold, where our samples do
    reach the class (1-D data, through the generic wrapper).
    """
    sizes = []

    class DummyModel:
        """Dummy model to check for duplicates."""

        @classmethod
        def from_estimate(cls, data):
            assert_equal(np.unique(data).size, data.size)
            sizes.append(data.size)
            return cls()

        def residuals(self, data):
            return np.ones(len(data), dtype=np.float64)

    data = np.arange(4)
    with pytest.warns(UserWarning, match="No inliers found"):
        ransac(data, DummyModel, min_samples=3, residual_threshold=0.0, max_trials=10)
    with pytest.warns(UserWarning, match="No inliers found"):
        ransac(data, DummyModel, min_samples=3, residual_threshold=0.5, max_trials=10)
    # Samples had 3 points (larger calls are SCGP's refits on selected sets).
    assert 3 in sizes


def test_ransac_with_no_final_inliers():
    """Upstream ``test_ransac_with_no_final_inliers``: a zero threshold admits no point."""
    data = np.random.default_rng(0).random((5, 2))
    with pytest.warns(UserWarning, match="No inliers found. Model not fitted"):
        model, inliers = ransac(
            data, model_class=LineModelND, min_samples=3, residual_threshold=0, rng=1523427
        )
    assert inliers is None
    assert model is None
    with pytest.warns(UserWarning, match="No inliers found. Model not fitted"):
        assert skm.ransac(data, LineModelND, 3, 0, rng=1523427) == (None, None)


def test_ransac_non_valid_best_model():
    """Upstream ``test_ransac_non_valid_best_model`` (scikit-image GH #5572): the
    final model fails ``is_model_valid`` and a warning says so."""

    def is_model_valid(model, *random_data) -> bool:
        tilt = abs(np.arccos(np.dot(model.direction, [0, 0, 1])))
        return tilt <= (10 / 180 * np.pi)

    rng = np.random.RandomState(1)
    data = np.linspace([0, 0, 0], [0.3, 0, 1], 1000) + rng.rand(1000, 3) - 0.5
    with pytest.warns(UserWarning, match="Estimated model is not valid"):
        model, inliers = ransac(
            data,
            LineModelND,
            min_samples=2,
            residual_threshold=0.3,
            max_trials=50,
            rng=0,
            is_model_valid=is_model_valid,
        )
    assert isinstance(model, LineModelND) and inliers.dtype == bool


# --------------------------------------------------------------------------
# The contract beyond upstream's tests: every supported class against
# scikit-image's own ransac on the same input
# --------------------------------------------------------------------------


def _pairs(tform, n=120, outlier_share=0.3, dim=2, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 100, (n, dim))
    dst = tform(src) + rng.normal(0, noise, (n, dim))
    bad = rng.choice(n, int(outlier_share * n), replace=False)
    dst[bad] = rng.uniform(0, 100, (bad.size, dim))
    truth = np.ones(n, dtype=bool)
    truth[bad] = False
    return src, dst, truth


TRANSFORMS = [
    (skt.ProjectiveTransform(np.array([[1.1, 0.1, 3.0], [-0.05, 0.9, 4.0], [1e-4, 2e-4, 1.0]])), 4),
    (skt.AffineTransform(scale=(1.2, 0.8), rotation=0.3, shear=0.1, translation=(5, -3)), 3),
    (skt.SimilarityTransform(scale=1.3, rotation=-0.4, translation=(2, 7)), 2),
    (skt.EuclideanTransform(rotation=0.7, translation=(-4, 9)), 2),  # 2-D: generic wrapper
]


@pytest.mark.parametrize(("tform", "k"), TRANSFORMS, ids=[type(t).__name__ for t, _ in TRANSFORMS])
def test_transforms_agree_with_skimage(tform, k):
    src, dst, truth = _pairs(tform)
    model, inliers = ransac((src, dst), type(tform), k, 0.5, max_trials=200, rng=0)
    ref, ref_inliers = skm.ransac((src, dst), type(tform), k, 0.5, max_trials=2000, rng=0)
    assert type(model) is type(tform)
    assert_equal(inliers, truth)
    assert_equal(ref_inliers, truth)
    # The same inliers give the same model, estimated by the class itself.
    np.testing.assert_allclose(model.params, ref.params, rtol=1e-9, atol=1e-9)
    # Same rng, same result.
    again, again_inliers = ransac((src, dst), type(tform), k, 0.5, max_trials=200, rng=0)
    assert_equal(again.params, model.params)
    assert_equal(again_inliers, inliers)


def test_euclidean_3d_agrees_with_skimage():
    tform = skt.EuclideanTransform(
        rotation=(0.2, -0.4, 0.9), translation=(1, 2, 3), dimensionality=3
    )
    src, dst, truth = _pairs(tform, dim=3)
    model, inliers = ransac((src, dst), skt.EuclideanTransform, 3, 0.5, rng=1)
    ref, ref_inliers = skm.ransac(
        (src, dst), skt.EuclideanTransform, 3, 0.5, max_trials=2000, rng=1
    )
    assert_equal(inliers, truth)
    assert_equal(ref_inliers, truth)
    np.testing.assert_allclose(model.params, ref.params, atol=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_line_nd_agrees_with_skimage_and_keeps_its_origin(dim):
    """LineModelND's origin is scikit-image's (a point of the inliers' centroid
    line), not the SCGP model's foot of the perpendicular."""
    rng = np.random.default_rng(dim)
    t = rng.uniform(-5, 5, 150)
    direction = rng.normal(size=dim)
    direction /= np.linalg.norm(direction)
    pts = 3.0 + t[:, None] * direction + rng.normal(0, 0.01, (150, dim))
    pts[:50] = rng.uniform(-5, 8, (50, dim))
    truth = np.abs(LineModelND(np.full(dim, 3.0), direction).residuals(pts)) < 0.05
    model, inliers = ransac(pts, LineModelND, 2, 0.05, rng=0)
    ref, ref_inliers = skm.ransac(pts, LineModelND, 2, 0.05, max_trials=1000, rng=0)
    # A random point can lie within the threshold of the fitted line and not
    # of the true one (and of one minimal-sample line and not of the refit):
    # both sets are the truth to within a few such points.
    assert np.count_nonzero(inliers != truth) <= 3
    assert np.count_nonzero(ref_inliers != truth) <= 3
    # scikit-image's origin convention: the centroid of the inliers.
    np.testing.assert_allclose(model.origin, pts[inliers].mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(ref.origin, pts[ref_inliers].mean(axis=0), atol=1e-12)
    assert abs(abs(model.direction @ ref.direction) - 1) < 1e-6
    assert np.max(np.abs(ref.residuals(model.origin[None]))) < 0.01


def test_ellipse_through_the_generic_wrapper_agrees_with_skimage():
    t = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    truth_model = EllipseModel((20, 30), (12, 6), 0.4)
    xy = truth_model.predict_xy(t) + np.random.default_rng(0).normal(0, 0.02, (80, 2))
    xy[::8] += 15.0  # 10 gross outliers
    model, inliers = ransac(xy, EllipseModel, 5, 0.2, rng=0)
    ref, ref_inliers = skm.ransac(xy, EllipseModel, 5, 0.2, max_trials=500, rng=0)
    assert isinstance(model, EllipseModel)
    assert_equal(inliers, ref_inliers)
    assert inliers.sum() == 70 and not inliers[::8].any()
    np.testing.assert_allclose(model.center, ref.center, atol=1e-9)
    np.testing.assert_allclose(model.axis_lengths, ref.axis_lengths, atol=1e-9)


def test_larger_samples_use_least_squares_and_reach_the_callbacks():
    rng = np.random.default_rng(4)
    t = rng.uniform(0, 2 * np.pi, 200)
    xy = np.c_[5 + 2 * np.cos(t), -1 + 2 * np.sin(t)] + rng.normal(0, 0.01, (200, 2))
    xy[:60] = rng.uniform(-5, 10, (60, 2))
    shapes = []

    def is_data_valid(data):
        shapes.append(data.shape)
        return True

    model, inliers = ransac(xy, CircleModel, 6, 0.05, is_data_valid=is_data_valid, rng=0)
    assert set(shapes) == {(6, 2)}
    assert inliers[60:].all() and inliers[:60].sum() <= 3
    np.testing.assert_allclose(model.center, [5, -1], atol=0.01)


def test_initial_inliers_and_rng_types():
    src, dst, truth = _pairs(skt.AffineTransform(rotation=0.2, translation=(1, 1)), seed=3)
    a = ransac((src, dst), skt.AffineTransform, 3, 0.5, rng=np.random.default_rng(5))
    b = ransac((src, dst), skt.AffineTransform, 3, 0.5, rng=5)
    assert_equal(a[0].params, b[0].params)
    assert_equal(a[1], b[1])
    c = ransac((src, dst), skt.AffineTransform, 3, 0.5, rng=5, initial_inliers=truth)
    assert_equal(c[1], truth)
    with pytest.raises(ValueError, match="initial_inliers"):
        ransac((src, dst), skt.AffineTransform, 3, 0.5, initial_inliers=truth[:-1])


def test_bad_input_gets_a_clear_value_error():
    xy = np.random.default_rng(0).uniform(size=(20, 2))
    bad = xy.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        ransac(bad, CircleModel, 3, 0.1)
    with pytest.raises(ValueError, match="same number of rows"):
        ransac((xy, xy[:-1]), skt.AffineTransform, 3, 0.1)
    with pytest.raises(ValueError, match="residual_threshold"):
        ransac(xy, CircleModel, 3, float("nan"))
    with pytest.raises(ValueError, match="min_samples"):
        ransac(xy, CircleModel, 2.5, 0.1)
    with pytest.raises(ValueError, match="2 columns|shape"):
        ransac(np.c_[xy, xy], CircleModel, 3, 0.1)


def test_max_trials_zero_and_infinite_threshold_follow_skimage():
    x = np.linspace(0, 1, 20)
    pts = np.c_[x, 3 * x + 1]
    with pytest.warns(UserWarning, match="No inliers found"):
        assert ransac(pts, LineModelND, 2, 0.1, max_trials=0) == (None, None)
    model, inliers = ransac(pts, LineModelND, 2, np.inf, rng=0)
    ref, ref_inliers = skm.ransac(pts, LineModelND, 2, np.inf, rng=0)
    assert inliers.all() and ref_inliers.all()
    np.testing.assert_allclose(model.origin, ref.origin)


def test_importing_scgp_robust_does_not_import_skimage_and_missing_skimage_names_the_extra():
    code = textwrap.dedent(
        """
        import sys
        import scgp_robust, scgp_robust.skimage
        assert "skimage" not in sys.modules, "imported at import time"
        sys.modules["skimage"] = None  # as if not installed
        import numpy as np
        try:
            scgp_robust.skimage.ransac(np.zeros((5, 2)), object, 2, 1.0)
        except ImportError as exc:
            assert "pip install scgp_robust[skimage]" in str(exc), exc
        else:
            raise SystemExit("no ImportError")
        """
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_warnings_are_only_skimages():
    """A clean fit emits no warning (in particular no deprecation from our use of the classes)."""
    src, dst, _ = _pairs(skt.SimilarityTransform(scale=2.0), seed=9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ransac((src, dst), skt.SimilarityTransform, 2, 0.5, rng=0)
        ransac(CircleModel((1, 2), 3).predict_xy(np.arange(30.0)), CircleModel, 3, 0.5, rng=0)
