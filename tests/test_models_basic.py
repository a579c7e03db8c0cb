"""Line, plane, hyperplane and circle models: exactness, invariances, degeneracy."""

from __future__ import annotations

import pickle
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from scgp_robust.models import get_model
from scgp_robust.models.base import GeometricModel
from scgp_robust.models.circle import Circle2D
from scgp_robust.models.line import Line2D, LineND
from scgp_robust.models.plane import Hyperplane, Plane3D

# ---------------------------------------------------------------------------
# Ground-truth generators: points exactly on a random model, and its
# canonical parameters computed independently of the code under test.
# ---------------------------------------------------------------------------


def _unit(rng: np.random.Generator, d: int) -> np.ndarray:
    v = rng.standard_normal(d)
    return v / np.linalg.norm(v)


def _first_positive(v: np.ndarray) -> np.ndarray:
    lead = v[np.argmax(np.abs(v) > 1e-12)]
    return v if lead > 0 else -v


def _complement(n: np.ndarray) -> np.ndarray:
    """Orthonormal basis (rows) of the directions orthogonal to ``n``."""
    q, _ = np.linalg.qr(np.column_stack([n, np.eye(len(n))]))
    return q[:, 1 : len(n)].T


def hyperplane_truth(rng, n, d):
    normal = _unit(rng, d)
    offset = rng.uniform(-3, 3)
    coeffs = rng.uniform(-5, 5, size=(n, d - 1))
    pts = -offset * normal + coeffs @ _complement(normal)
    params = np.append(normal, offset)
    return pts, params * (1 if params[np.argmax(np.abs(normal) > 1e-12)] > 0 else -1)


def line_nd_truth(rng, n, d):
    u = _first_positive(_unit(rng, d))
    p = rng.uniform(-3, 3, d)
    p -= (p @ u) * u
    pts = p + rng.uniform(-5, 5, n)[:, None] * u
    return pts, np.concatenate([p, u])


def circle_truth(rng, n, d=2):
    c = rng.uniform(-3, 3, 2)
    r = rng.uniform(0.5, 4)
    t = rng.uniform(0, 2 * np.pi, n)
    return c + r * np.column_stack([np.cos(t), np.sin(t)]), np.array([*c, r])


@dataclass
class Case:
    id: str
    model: GeometricModel
    truth: Callable
    d: int
    # How parameters change when the data are scaled by s / translated by t.
    kind: str  # "hyperplane", "line_nd" or "circle"


CASES = [
    Case("line", Line2D(), hyperplane_truth, 2, "hyperplane"),
    Case("plane", Plane3D(), hyperplane_truth, 3, "hyperplane"),
    Case("hyperplane4", Hyperplane(n_features=4), hyperplane_truth, 4, "hyperplane"),
    Case("hyperplane2", Hyperplane(n_features=2), hyperplane_truth, 2, "hyperplane"),
    Case("line_nd3", LineND(), line_nd_truth, 3, "line_nd"),
    Case("line_nd5", LineND(), line_nd_truth, 5, "line_nd"),
    Case("line_nd2", LineND(), line_nd_truth, 2, "line_nd"),
    Case("circle", Circle2D(), circle_truth, 2, "circle"),
]


@pytest.fixture(params=CASES, ids=[c.id for c in CASES])
def case(request) -> Case:
    return request.param


def _data(case: Case, seed: int = 0, n: int = 60, noise: float = 0.0):
    rng = np.random.default_rng(seed)
    pts, params = case.truth(rng, n, case.d)
    if noise:
        pts = pts + noise * rng.standard_normal(pts.shape)
    return pts, params


def _scaled_params(case: Case, params: np.ndarray, s: float) -> np.ndarray:
    """Parameters of the model after scaling the data by ``s > 0``."""
    out = params.copy()
    if case.kind == "hyperplane":
        out[-1] *= s
    elif case.kind == "line_nd":
        out[: case.d] *= s
    else:
        out *= s
    return out


def _assert_params_close(case: Case, est, expected, s: float = 1.0, tol: float = 1e-9) -> None:
    """Compare parameters, scale-dependent entries relative to ``s``, directions absolutely."""
    ones = np.ones(np.shape(expected)[-1])
    atol = tol * _scaled_params(case, ones, s)
    est, expected = np.broadcast_arrays(np.asarray(est), np.asarray(expected))
    assert np.all(np.abs(est - expected) <= atol), (est, expected)


def _minimal_samples(pts: np.ndarray, m: int, n_samples: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    idx = np.stack([rng.choice(len(pts), m, replace=False) for _ in range(n_samples)])
    return pts[idx]


def _rigid(rng: np.random.Generator, d: int) -> tuple[np.ndarray, np.ndarray]:
    q, r = np.linalg.qr(rng.standard_normal((d, d)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q, rng.uniform(-10, 10, d)


# ---------------------------------------------------------------------------
# Registry and basic attributes
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, cls",
    [
        ("line", Line2D),
        ("line_nd", LineND),
        ("plane", Plane3D),
        ("hyperplane", Hyperplane),
        ("circle", Circle2D),
        ("LINE", Line2D),
    ],
)
def test_registry_returns_these_classes(name, cls):
    model = get_model(name)
    assert type(model) is cls
    assert model.name == name.lower()


def test_attributes():
    assert (Line2D().min_samples, Line2D().n_columns, Line2D.min_samples) == (2, 2, 2)
    assert (Plane3D().min_samples, Plane3D().n_columns, Plane3D.min_samples) == (3, 3, 3)
    assert (Circle2D().min_samples, Circle2D().n_columns) == (3, 2)
    assert (LineND().min_samples, LineND().n_columns) == (2, None)
    h = Hyperplane(n_features=5)
    assert (h.min_samples, h.n_columns) == (5, 5)
    assert Hyperplane().n_columns is None
    with pytest.raises(ValueError, match="n_features"):
        Hyperplane().min_samples  # noqa: B018
    with pytest.raises(ValueError):
        Hyperplane(n_features=1)
    assert repr(h) == "Hyperplane(n_features=5)" and repr(Plane3D()) == "Plane3D()"
    assert h == Hyperplane(n_features=5) and h != Hyperplane(n_features=4)
    for model in (Line2D(), LineND(), Plane3D(), h, Circle2D()):
        assert pickle.loads(pickle.dumps(model)) == model
        hash(model)


def test_validate_data_rejects_wrong_columns():
    with pytest.raises(ValueError, match="3 columns"):
        Plane3D().validate_data(np.zeros((5, 2)))
    with pytest.raises(ValueError):
        Circle2D().validate_data(np.zeros((5, 3)))
    with pytest.raises(ValueError):
        LineND().validate_data(np.zeros((5, 1)))
    Hyperplane().validate_data(np.zeros((5, 7)))
    with pytest.raises(ValueError):
        Plane3D().fit(np.zeros((5, 2)))


# ---------------------------------------------------------------------------
# Exact recovery on noise-free data
# ---------------------------------------------------------------------------


def test_solve_minimal_exact(case):
    pts, params = _data(case)
    m = case.model.min_samples
    samples = _minimal_samples(pts, m, 25)
    assert not case.model.is_degenerate(samples).any()
    est = case.model.solve_minimal(samples)
    assert est.shape == (25, len(params))
    np.testing.assert_allclose(est, np.broadcast_to(params, est.shape), atol=1e-9, rtol=0)


def test_fit_exact_unweighted_and_weighted(case):
    pts, params = _data(case)
    np.testing.assert_allclose(case.model.fit(pts), params, atol=1e-9, rtol=0)
    w = np.random.default_rng(3).uniform(0.1, 5.0, len(pts))
    np.testing.assert_allclose(case.model.fit(pts, w), params, atol=1e-9, rtol=0)
    # Exactly min_samples points is enough.
    few = pts[: case.model.min_samples]
    np.testing.assert_allclose(case.model.fit(few), params, atol=1e-9, rtol=0)


def test_zero_weights_exclude_points(case):
    pts, params = _data(case, noise=0.01)
    rng = np.random.default_rng(4)
    outliers = rng.uniform(-50, 50, size=(30, case.d))
    w_in = rng.uniform(0.5, 2.0, len(pts))
    both = np.vstack([pts, outliers])
    w = np.concatenate([w_in, np.zeros(len(outliers))])
    np.testing.assert_allclose(
        case.model.fit(both, w), case.model.fit(pts, w_in), atol=1e-9, rtol=0
    )


def test_weights_change_the_fit_and_are_validated(case):
    pts, _ = _data(case, noise=0.05)
    w = np.linspace(0.1, 3.0, len(pts))
    assert not np.allclose(case.model.fit(pts, w), case.model.fit(pts), atol=1e-9)
    # Integer weights act as repeated points.
    reps = np.arange(1, len(pts) + 1) % 3 + 1
    np.testing.assert_allclose(
        case.model.fit(pts, reps.astype(float)),
        case.model.fit(np.repeat(pts, reps, axis=0)),
        atol=1e-9,
        rtol=0,
    )
    for bad in (-w, np.full(len(pts), np.nan), w[:-1]):
        with pytest.raises(ValueError, match="weights"):
            case.model.fit(pts, bad)


def test_noise_free_residuals_are_zero_and_offsets_are_distances(case):
    pts, params = _data(case)
    res = case.model.residuals(params, pts)
    assert res.shape == (len(pts),)
    assert res.max() < 1e-12 * 10
    # Moving points by known distances off the model shows up exactly.
    rng = np.random.default_rng(5)
    shift = rng.uniform(0.0, 2.0, len(pts))
    if case.kind == "hyperplane":
        moved = pts + shift[:, None] * params[: case.d]
    elif case.kind == "line_nd":
        u = params[case.d :]
        perp = rng.standard_normal(pts.shape)
        perp -= (perp @ u)[:, None] * u
        moved = pts + shift[:, None] * perp / np.linalg.norm(perp, axis=1, keepdims=True)
    else:
        radial = (pts - params[:2]) / params[2]
        shift = np.minimum(shift, 0.9 * params[2])
        moved = pts + (shift * rng.choice([-1, 1], len(pts)))[:, None] * radial
    np.testing.assert_allclose(case.model.residuals(params, moved), shift, atol=1e-12)


# ---------------------------------------------------------------------------
# Invariances
# ---------------------------------------------------------------------------


def test_shuffle_invariance(case):
    pts, _ = _data(case, noise=0.05)
    w = np.random.default_rng(6).uniform(0.2, 1.0, len(pts))
    perm = np.random.default_rng(7).permutation(len(pts))
    np.testing.assert_allclose(case.model.fit(pts[perm]), case.model.fit(pts), atol=1e-9)
    np.testing.assert_allclose(
        case.model.fit(pts[perm], w[perm]), case.model.fit(pts, w), atol=1e-9
    )


def test_rigid_motion_transforms_the_model(case):
    pts, _ = _data(case, noise=0.05)
    rng = np.random.default_rng(8)
    R, t = _rigid(rng, case.d)
    moved = pts @ R.T + t
    fit, fit_moved = case.model.fit(pts), case.model.fit(moved)
    np.testing.assert_allclose(
        case.model.residuals(fit_moved, moved), case.model.residuals(fit, pts), atol=1e-9
    )
    # Probes away from the data pin the whole model down, not just its inliers.
    probes = rng.uniform(-20, 20, size=(50, case.d))
    np.testing.assert_allclose(
        case.model.residuals(fit_moved, probes @ R.T + t),
        case.model.residuals(fit, probes),
        atol=1e-9,
    )


@pytest.mark.parametrize("s", [1e-3, 7.5, 1e4])
def test_scaling_scales_residuals(case, s):
    pts, _ = _data(case, noise=0.05)
    fit, fit_scaled = case.model.fit(pts), case.model.fit(s * pts)
    _assert_params_close(case, fit_scaled, _scaled_params(case, fit, s), s)
    np.testing.assert_allclose(
        case.model.residuals(fit_scaled, s * pts),
        s * case.model.residuals(fit, pts),
        rtol=1e-8,
        atol=1e-12 * s,
    )


@pytest.mark.parametrize("s", [1e12, 1e-12])
def test_extreme_scales(case, s):
    pts, params = _data(case)
    expected = _scaled_params(case, params, s)
    _assert_params_close(case, case.model.fit(s * pts), expected, s)
    samples = _minimal_samples(s * pts, case.model.min_samples, 10)
    assert not case.model.is_degenerate(samples).any()
    _assert_params_close(case, case.model.solve_minimal(samples), expected, s)
    assert case.model.residuals(expected, s * pts).max() < 1e-11 * s


def test_far_from_origin(case):
    """Data of size one a million units away: centring keeps the fit accurate."""
    pts, _ = _data(case, noise=0.01)
    t = np.full(case.d, 1e6)
    fit, fit_far = case.model.fit(pts), case.model.fit(pts + t)
    np.testing.assert_allclose(
        case.model.residuals(fit_far, pts + t), case.model.residuals(fit, pts), atol=1e-7
    )


# ---------------------------------------------------------------------------
# Batches
# ---------------------------------------------------------------------------


def test_batched_residuals_match_rows(case):
    pts, _ = _data(case, noise=0.1)
    params = case.model.solve_minimal(_minimal_samples(pts, case.model.min_samples, 9))
    batch = case.model.residuals(params, pts)
    assert batch.shape == (9, len(pts)) and batch.dtype == np.float64
    assert np.all(batch >= 0)
    rows = np.stack([case.model.residuals(p, pts) for p in params])
    np.testing.assert_allclose(batch, rows, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError):
        case.model.residuals(params[:, :-1], pts)


def test_residuals_match_brute_force(case):
    rng = np.random.default_rng(9)
    pts, _ = _data(case, noise=0.1)
    pts = pts + 1e3  # off the origin, where expanded formulas would cancel
    params = case.model.solve_minimal(_minimal_samples(pts, case.model.min_samples, 6))
    d = case.d
    if case.kind == "hyperplane":
        expected = np.abs(params[:, :d] @ pts.T + params[:, d:])
    elif case.kind == "line_nd":
        diff = pts[None] - params[:, None, :d]
        along = np.einsum("mnd,md->mn", diff, params[:, d:])
        expected = np.linalg.norm(diff - along[..., None] * params[:, None, d:], axis=2)
    else:
        expected = np.abs(np.linalg.norm(pts[None] - params[:, None, :2], axis=2) - params[:, 2:])
    np.testing.assert_allclose(case.model.residuals(params, pts), expected, atol=1e-9, rtol=0)
    # Unnormalized directions/normals give the same distances (lines and planes).
    if case.kind != "circle":
        scaled = params.copy()
        sl = slice(0, d) if case.kind == "hyperplane" else slice(d, 2 * d)
        scaled[:, sl] *= 3.0
        if case.kind == "hyperplane":
            scaled[:, d] *= 3.0
        np.testing.assert_allclose(
            case.model.residuals(scaled, pts), expected, atol=1e-9, rtol=0
        )
    del rng


# ---------------------------------------------------------------------------
# Degeneracy
# ---------------------------------------------------------------------------


def test_coincident_samples_are_degenerate(case):
    pts, _ = _data(case)
    m = case.model.min_samples
    samples = _minimal_samples(pts, m, 6)
    samples[:3, 1] = samples[:3, 0]  # a repeated point
    samples[3] = samples[3, :1]  # all the same point
    samples[4] = 0.0
    flags = case.model.is_degenerate(samples)
    np.testing.assert_array_equal(flags, [True] * 5 + [False])
    est = case.model.solve_minimal(samples)
    assert not np.isfinite(est[:5]).all(axis=1).any()
    assert np.isfinite(est[5]).all()


@pytest.mark.parametrize("model", [Plane3D(), Circle2D(), Hyperplane(n_features=4)], ids=repr)
@pytest.mark.parametrize("scale", [1.0, 1e12, 1e-12])
def test_collinear_samples_are_degenerate(model, scale):
    rng = np.random.default_rng(10)
    m, d = model.min_samples, model.n_columns
    base = rng.uniform(-1, 1, d)
    direction = _unit(rng, d)
    # Points on a line (for d = 4 also: in a 2-D plane, still rank deficient).
    t = rng.uniform(-3, 3, size=(20, m))
    collinear = scale * (base + t[..., None] * direction)
    if d == 4:
        other = _unit(rng, d)
        collinear = collinear + scale * rng.uniform(-1, 1, (20, m, 1)) * other
    assert model.is_degenerate(collinear).all()
    assert not np.isfinite(model.solve_minimal(collinear)).all(axis=1).any()
    # A thin but genuine triangle / simplex is accepted at every scale.
    good = collinear.copy()
    good[:, -1] += scale * 1e-6 * _complement(direction)[0]
    if d == 4:
        good = scale * rng.uniform(-1, 1, (20, m, d))
        good[:, -1, :] = good[:, 0, :] + 1e-6 * (good[:, -1, :] - good[:, 0, :])
        good[:, -1, :] += scale * 1e-6 * _unit(rng, d)
    assert not model.is_degenerate(good).any()


def test_fit_returns_none_on_degenerate_data(case):
    pts, _ = _data(case)
    model = case.model
    assert model.fit(pts[: model.min_samples - 1]) is None
    assert model.fit(np.repeat(pts[:1], 20, axis=0)) is None
    assert model.fit(np.zeros((20, case.d))) is None
    assert model.fit(pts, np.zeros(len(pts))) is None
    # Enough points, but too few of them with positive weight.
    w = np.zeros(len(pts))
    w[: model.min_samples - 1] = 1.0
    assert model.fit(pts, w) is None
    # Identical points up to rounding noise of their coordinates.
    jitter = 1e6 + 1e-9 * np.random.default_rng(0).standard_normal((20, case.d))
    assert model.fit(jitter) is None


def test_collinear_data_fit_none_for_plane_circle_hyperplane():
    rng = np.random.default_rng(11)
    for model, d in ((Plane3D(), 3), (Circle2D(), 2), (Hyperplane(n_features=4), 4)):
        line = rng.uniform(-1, 1, d) + rng.uniform(-5, 5, 40)[:, None] * _unit(rng, d)
        for s in (1.0, 1e12, 1e-12):
            assert model.fit(s * line) is None, (model, s)
    # Lines have nothing to be collinear about.
    line2 = np.column_stack([np.arange(5.0), 2 * np.arange(5.0)])
    assert Line2D().fit(line2) is not None and LineND().fit(line2) is not None


# ---------------------------------------------------------------------------
# Model-specific behaviour
# ---------------------------------------------------------------------------


def test_vertical_and_horizontal_lines():
    y = np.linspace(-5, 5, 11)
    vertical = np.column_stack([np.full_like(y, 2.5), y])
    np.testing.assert_allclose(Line2D().fit(vertical), [1, 0, -2.5], atol=1e-12)
    np.testing.assert_allclose(Line2D().solve_minimal(vertical[None, [0, 7]]), [[1, 0, -2.5]])
    np.testing.assert_allclose(Line2D().residuals([1, 0, -2.5], [[4.0, 100.0]]), [1.5])
    horizontal = vertical[:, ::-1]
    np.testing.assert_allclose(Line2D().fit(horizontal), [0, 1, -2.5], atol=1e-12)
    np.testing.assert_allclose(LineND().fit(vertical), [2.5, 0, 0, 1], atol=1e-12)
    slope, intercept = Line2D.slope_intercept(np.array([1.0, 0.0, -2.5]))
    assert slope == np.inf and np.isnan(intercept)


def test_sign_convention_is_stable():
    pts, params = hyperplane_truth(np.random.default_rng(12), 30, 2)
    est = Line2D().solve_minimal(np.stack([pts[[0, 1]], pts[[1, 0]]]))
    np.testing.assert_allclose(est[0], est[1], atol=1e-12)
    assert est[0, 0] > 0
    est = LineND().solve_minimal(np.stack([pts[[0, 1]], pts[[1, 0]]]))
    np.testing.assert_allclose(est[0], est[1], atol=1e-12)
    assert abs(est[0, :2] @ est[0, 2:]) < 1e-12  # foot of the perpendicular


def test_slope_intercept_round_trip():
    m = np.array([0.0, 2.0, -0.5, 1e3])
    q = np.array([1.0, -3.0, 0.25, 7.0])
    params = Line2D.from_slope_intercept(m, q)
    assert params.shape == (4, 3)
    np.testing.assert_allclose(np.hypot(params[:, 0], params[:, 1]), 1.0)
    assert np.all(params[:, 0] >= 0)
    slope, intercept = Line2D.slope_intercept(params)
    np.testing.assert_allclose(slope, m, rtol=1e-12)
    np.testing.assert_allclose(intercept, q, rtol=1e-12)
    x = np.linspace(-3, 3, 7)
    on_line = np.column_stack([x, 2.0 * x - 3.0])
    fit = Line2D().fit(on_line)
    np.testing.assert_allclose(fit, Line2D.from_slope_intercept(2.0, -3.0), atol=1e-12)
    assert Line2D.slope_intercept(fit) == pytest.approx((2.0, -3.0), abs=1e-12)


def test_hyperplane_without_dimension_reads_it_from_the_data():
    rng = np.random.default_rng(13)
    pts, params = hyperplane_truth(rng, 40, 6)
    model = Hyperplane()
    np.testing.assert_allclose(model.fit(pts), params, atol=1e-9)
    np.testing.assert_allclose(model.solve_minimal(pts[None, :6]), params[None], atol=1e-9)
    with pytest.raises(ValueError):
        Hyperplane(n_features=3).fit(pts)
    with pytest.raises(ValueError, match="6 points"):
        model.solve_minimal(pts[None, :5])
    # More points than minimal: a batched total-least-squares solve.
    five, plane = hyperplane_truth(rng, 5, 3)
    np.testing.assert_allclose(Plane3D().solve_minimal(five[None])[0], plane, atol=1e-9)


def test_plane_matches_open3d_layout():
    pts = np.array([[0, 0, 2], [1, 0, 2], [0, 1, 2], [3, 4, 2]], dtype=float)
    np.testing.assert_allclose(Plane3D().fit(pts), [0, 0, 1, -2], atol=1e-12)
    np.testing.assert_allclose(Plane3D().residuals([0, 0, 1, -2], [[5, 5, 5.5]]), [3.5])


def test_circle_fit_is_geometric_and_refine_polishes():
    rng = np.random.default_rng(14)
    t = rng.uniform(0, np.pi / 2, 40)  # a short arc: algebraic fits are biased here
    pts = np.array([1.0, -2.0]) + 3.0 * np.column_stack([np.cos(t), np.sin(t)])
    pts += 0.05 * rng.standard_normal(pts.shape)
    model = Circle2D()
    fit = model.fit(pts)
    cost = np.sum(model.residuals(fit, pts) ** 2)
    # Perturbing the fit in any direction does not lower the geometric cost.
    for delta in 1e-4 * np.vstack([np.eye(3), -np.eye(3)]):
        assert np.sum(model.residuals(fit + delta, pts) ** 2) >= cost
    start = fit + np.array([0.3, -0.2, 0.1])
    np.testing.assert_allclose(model.refine(start, pts), fit, atol=1e-7)
    assert model.refine(fit, pts[:2]) is not None


def test_inputs_are_not_modified(case):
    pts, _ = _data(case, noise=0.05)
    w = np.ones(len(pts))
    pts_copy, w_copy = pts.copy(), w.copy()
    samples = _minimal_samples(pts, case.model.min_samples, 4)
    samples_copy = samples.copy()
    params = case.model.fit(pts, w)
    params_copy = params.copy()
    case.model.solve_minimal(samples)
    case.model.is_degenerate(samples)
    case.model.residuals(params, pts)
    case.model.refine(params, pts)
    np.testing.assert_array_equal(pts, pts_copy)
    np.testing.assert_array_equal(w, w_copy)
    np.testing.assert_array_equal(samples, samples_copy)
    np.testing.assert_array_equal(params, params_copy)
