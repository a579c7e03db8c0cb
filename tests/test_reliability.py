"""Reliability: bad input everywhere, no mutation, determinism, threads, memory, pickling.

The bad-input matrix (entry point x bad-input class) is `test_bad_input`;
its expectations are the table of tests/README.md (`_reliability_cases.EXPECTED`),
and `test_readme_table_matches_expectations` keeps the two in step.
"""

from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
import textwrap
import threading
import tracemalloc
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from _reliability_cases import (
    BAD_CLASSES,
    ENTRIES,
    ERR,
    EXPECTED,
    FAIL,
    HAVE_CV2,
    HAVE_O3D,
    KNOWN_BUGS,
    NA,
    OK,
    Entry,
    MatrixEntry,
    _gap_homography,
    _gap_line,
    _gap_plane,
    _gap_rigid,
)
from sklearn.base import clone

from scgp_robust import SCGPEstimator, SCGPRegressor, scgp, scgp_rectangular
from scgp_robust.models.homography import Homography
from scgp_robust.registration import register_correspondences

pytestmark = pytest.mark.filterwarnings("error")

ROOT = Path(__file__).resolve().parents[1]
_ENTRY = {e.name: e for e in ENTRIES}


def _needs(entry: Entry):
    if entry.name.startswith("opencv.") and not HAVE_CV2:
        pytest.skip("OpenCV not installed")
    if entry.name.startswith("open3d.") and not HAVE_O3D:
        pytest.skip("Open3D not installed")


# --------------------------------------------------------------------------
# building the bad inputs


def _bad_input(entry: Entry, cls: str, seed: int = 0):
    """(arrays, threshold, kwargs, expected mask or None) for one cell."""
    prob = entry.problem(seed)
    arrays = [a.copy() for a in prob.arrays]
    thr = prob.threshold
    kw: dict = {}
    truth = prob.truth
    first = arrays[0]
    matrix = isinstance(entry, MatrixEntry)
    if cls == "nan":
        first[3, 0] = np.nan
    elif cls == "inf":
        first[3, 0] = np.inf
    elif cls == "empty":
        arrays = [a[:0] for a in arrays]
        if matrix:
            arrays = [first[:0, :0]]
    elif cls == "fewer_than_minimal":
        arrays = [a[: entry.min_points - 1] for a in arrays]
    elif cls == "mismatched_lengths":
        if matrix:
            arrays = [first[:, :-1]]  # not square
        else:
            arrays[1] = arrays[1][:-1]
    elif cls == "wrong_dimensionality":
        arrays[0] = np.c_[first, first[:, :1]]
        if matrix:
            arrays = [first[None]]  # 3-D
    elif cls == "one_d":
        arrays[0] = first[:, 0]
        if matrix:
            arrays = [first[0]]
    elif cls == "strings":
        arrays[0] = first.astype(str)
    elif cls == "object_non_numbers":
        obj = first.astype(object)
        obj[0, 0] = {"x": 1}
        arrays[0] = obj
    elif cls == "object_numbers":
        arrays[0] = first.astype(object)
    elif cls == "all_identical":
        if matrix:
            arrays = [np.full_like(first, 0.5)]
            truth = np.ones(first.shape[1], bool)
        else:
            arrays = [np.full_like(a, 0.25) for a in arrays]
            truth = np.ones(len(arrays[0]), bool)
    elif cls == "all_collinear":
        arrays = entry.collinear(np.random.default_rng(seed))
    elif cls == "duplicated_points":
        if matrix:
            rows = np.repeat(np.arange(first.shape[0]), 2)
            cols = np.repeat(np.arange(first.shape[1]), 2)
            arrays = [first[np.ix_(rows, cols)]]
        else:
            arrays = [np.repeat(a, 3, axis=0) for a in arrays]
        truth = np.repeat(truth, 2 if matrix else 3)
    elif cls in ("huge_coordinates", "tiny_coordinates"):
        s = (1e300 if matrix else 1e12) if cls == "huge_coordinates" else (
            1e-300 if matrix else 1e-12)
        arrays = [a * s for a in arrays]
        if not matrix:
            thr = thr * s
    elif cls == "threshold_zero":
        thr = 0.0
        if entry.name == "SCGPRegressor":  # exact fits only: make the inliers exact
            X, y = arrays
            y[truth] = 2 * X[truth, 0] + 1
    elif cls == "threshold_negative":
        thr = -1.0
    elif cls == "threshold_nan":
        thr = float("nan")
    elif cls == "threshold_huge":
        thr = 1e300
        if not matrix:
            truth = np.ones(len(truth), bool)
    elif cls in ("n_hypotheses_zero", "n_hypotheses_negative"):
        kw[entry.n_hyp_arg] = 0 if cls == "n_hypotheses_zero" else -5
    else:  # pragma: no cover
        raise AssertionError(cls)
    return arrays, thr, kw, truth


def _error_names_argument(entry: Entry, cls: str, message: str) -> bool:
    if cls.startswith("threshold"):
        names = [entry.threshold_arg]
    elif cls.startswith("n_hypotheses"):
        names = [entry.n_hyp_arg]
    else:
        # the data argument, or the model whose data they are ("line model needs ...")
        names = list(entry.array_args) + ["correspondences", "model", "segment_plane"]
    if entry.name == "SCGPRegressor":
        names += ["min_samples", "max_trials"]
    return any(re.search(rf"\b{re.escape(n)}\b", message) for n in names if n)


CELLS = [(e.name, c) for e in ENTRIES for c in BAD_CLASSES if EXPECTED[e.name][c] != NA]


def _cell_param(name: str, cls: str):
    marks = []
    if (name, cls) in KNOWN_BUGS:
        marks.append(pytest.mark.xfail(strict=True, reason=KNOWN_BUGS[(name, cls)]))
    return pytest.param(name, cls, id=f"{name}-{cls}", marks=marks)


@pytest.mark.parametrize(("name", "cls"), [_cell_param(n, c) for n, c in CELLS])
def test_bad_input(name: str, cls: str) -> None:
    """Each cell gets the answer of the table: correct, ValueError naming the argument, or
    the host's failure value -- never another exception, a warning or garbage."""
    entry = _ENTRY[name]
    _needs(entry)
    expected = EXPECTED[name][cls]
    arrays, thr, kw, truth = _bad_input(entry, cls)
    if expected == ERR:
        with pytest.raises(ValueError) as info:
            entry.call(arrays, thr, **kw)
        assert _error_names_argument(entry, cls, str(info.value)), str(info.value)
        return
    out = entry.call(arrays, thr, **kw)
    if expected == FAIL:
        assert out.mask is None, "expected the host's failure value"
        return
    assert expected == OK
    assert out.mask is not None
    if cls == "threshold_huge" and isinstance(entry, MatrixEntry):
        assert out.mask.any()  # one power step only: any valid set
        return
    np.testing.assert_array_equal(out.mask, truth)


def test_every_cell_is_an_outcome() -> None:
    for name, row in EXPECTED.items():
        assert set(row) == set(BAD_CLASSES), name
        assert set(row.values()) <= {OK, ERR, FAIL, NA}, name


def _readme_table() -> dict[str, dict[str, str]]:
    text = (ROOT / "tests" / "README.md").read_text()
    block = text.split("<!-- table:start -->")[1].split("<!-- table:end -->")[0]
    lines = [ln.strip() for ln in block.strip().splitlines() if ln.strip().startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    entries = [h.strip("` ") for h in header[1:]]
    table: dict[str, dict[str, str]] = {e: {} for e in entries}
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        cls = cells[0].strip("` ")
        for e, c in zip(entries, cells[1:], strict=True):
            table[e][cls] = c
    return table


_SHORT = {OK: "ok", ERR: "VE", FAIL: "fail", NA: "–"}


def test_readme_table_matches_expectations() -> None:
    """tests/README.md's table is EXPECTED, cell by cell (so every cell has a test)."""
    table = _readme_table()
    assert set(table) == set(EXPECTED)
    for name, row in EXPECTED.items():
        for cls, outcome in row.items():
            cell = table[name].get(cls, "")
            want = _SHORT[outcome] + ("*" if (name, cls) in KNOWN_BUGS else "")
            assert cell == want, f"README cell {name} x {cls} is {cell!r}, expected {want!r}"


# --------------------------------------------------------------------------
# things the table does not cover: predict inputs, other parameters


@pytest.mark.parametrize(
    "bad",
    [
        np.array([[np.nan, 0.0]]),
        np.zeros((3, 3)),
        np.zeros(3),
        np.array([["a", "b"]]),
        np.array([[{}, 1.0]], dtype=object),
    ],
    ids=["nan", "wrong_dim", "one_d", "strings", "object"],
)
def test_estimator_predict_rejects_bad_input(bad) -> None:
    X, _ = _gap_line(np.random.default_rng(0))
    est = SCGPEstimator("line", residual_threshold=0.05, n_hypotheses=40, random_state=0).fit(X)
    for method in (est.predict, est.decision_function, est.score_samples):
        with pytest.raises(ValueError, match="X|feature|features|2D|NaN"):
            method(bad)


def test_regressor_predict_rejects_object_non_numbers() -> None:
    X = np.linspace(0, 1, 20)[:, None]
    reg = SCGPRegressor(residual_threshold=0.1, random_state=0).fit(X, 2 * X[:, 0])
    bad = X.astype(object)
    bad[0, 0] = {}
    with pytest.raises(ValueError, match="X must hold real numbers"):
        reg.predict(bad)
    with pytest.raises(TypeError):  # also a TypeError, as scikit-learn expects
        reg.predict(bad)


@pytest.mark.parametrize("value", [0, -1, 2.5, "10", None])
def test_estimator_rejects_bad_n_hypotheses_types(value) -> None:
    X, _ = _gap_line(np.random.default_rng(0))
    with pytest.raises(ValueError, match="n_hypotheses"):
        SCGPEstimator("line", residual_threshold=0.05, n_hypotheses=value).fit(X)


@pytest.mark.parametrize("rs", [-1, "seed", 1.5])
def test_bad_random_state_is_a_value_error(rs) -> None:
    X, _ = _gap_line(np.random.default_rng(0))
    with pytest.raises(ValueError, match="random_state"):
        SCGPEstimator("line", residual_threshold=0.05, random_state=rs).fit(X)
    P, Q, _ = _gap_rigid(np.random.default_rng(0))
    with pytest.raises(ValueError, match="random_state"):
        register_correspondences(P, Q, max_correspondence_distance=0.05, random_state=rs)


@pytest.mark.skipif(not HAVE_O3D, reason="Open3D not installed")
def test_segment_plane_far_point_does_not_warn() -> None:
    from scgp_robust.open3d import segment_plane

    P, truth = _gap_plane(np.random.default_rng(0))
    P = np.vstack([P, [1e300, 0.0, 0.0]])
    plane, inliers = segment_plane(P, 0.05, seed=0)
    assert sorted(inliers) == np.flatnonzero(np.r_[truth, False]).tolist()


@pytest.mark.parametrize(
    ("src_scale", "dst_scale"),
    [(1.0, 10**-1.5), (1.0, 1e6), (1e-6, 1e6), (1e6, 1e-6), (1e12, 1e-12)],
)
def test_homography_fit_does_not_depend_on_dst_scale(src_scale, dst_scale) -> None:
    """Residuals are in destination units: scaling one image (threshold with dst) changes
    nothing. The symmetric error's backward term used to stay in source pixels."""
    src, dst, truth = _gap_homography(np.random.default_rng(0), 20, 0)
    est = SCGPEstimator("homography", residual_threshold=2 * dst_scale, n_hypotheses=60,
                        random_state=0).fit(src * src_scale, dst * dst_scale)
    assert est.inlier_mask_.all()
    src, dst, truth = _gap_homography(np.random.default_rng(1))
    for residual in ("symmetric", "reprojection"):
        est = SCGPEstimator(Homography(residual=residual), residual_threshold=2 * dst_scale,
                            n_hypotheses=60, random_state=0)
        est.fit(src * src_scale, dst * dst_scale)
        np.testing.assert_array_equal(est.inlier_mask_, truth)


@pytest.mark.parametrize("storage", ["dense", "sparse", "implicit"])
@pytest.mark.parametrize("discretization", ["optimal", "fast"])
def test_all_consistent_correspondences_are_one_cluster(storage, discretization) -> None:
    """Every pair consistent: kernel 1, chance level 1, signed affinity identically 0.

    All prefixes of the indicator tie at 0; the tie goes to the largest set
    (not to a 1-element cluster, which made exact data raise NoModelFoundError).
    """
    from scgp_robust.pairwise import pairwise_scgp, rigid_length_affinity

    P, Q, _ = _gap_rigid(np.random.default_rng(3), 40, 0)
    aff = rigid_length_affinity(P, Q, 1e300, storage=storage)
    assert aff.offset == 1.0
    res = pairwise_scgp(aff, discretization=discretization)
    assert res.mask.all() and res.score == 0.0
    # Nothing consistent (kernel 0, offset 0): the same tie, and the refit by
    # residual finds no rigid motion, as before.
    rng = np.random.default_rng(4)
    P, Q = rng.uniform(-1, 1, (30, 3)), rng.uniform(-1, 1, (30, 3))
    with pytest.raises(ValueError, match="no rigid motion"):
        register_correspondences(P, Q, max_correspondence_distance=1e-9, random_state=0)


def test_registration_threshold_below_float32_resolution_is_a_value_error() -> None:
    """The pairwise kernel holds coordinates in float32 units of the threshold: a threshold
    of 1e-300 would overflow them (a RuntimeWarning, then inf/NaN affinities)."""
    P, Q, _ = _gap_rigid(np.random.default_rng(5), 20, 0)
    with pytest.raises(ValueError, match="threshold 1e-300 is too small"):
        register_correspondences(P, Q, max_correspondence_distance=1e-300, random_state=0)
    # 1e-15 of the extent still works (float32 cannot resolve it, but nothing overflows).
    with pytest.raises(ValueError, match="no rigid motion"):
        register_correspondences(P, Q, max_correspondence_distance=1e-15, random_state=0)


# --------------------------------------------------------------------------
# no mutation


def _read_only(*arrays):
    out = []
    for a in arrays:
        b = np.array(a)
        b.flags.writeable = False
        out.append(b)
    return out


def _snapshot(*arrays):
    return [a.copy() for a in arrays]


def test_read_only_inputs_are_not_modified_by_any_entry_point() -> None:
    rng = np.random.default_rng(3)
    X, _ = _gap_line(rng)
    P3, _ = _gap_plane(rng)
    src, dst, _ = _gap_homography(rng)
    P, Q, _ = _gap_rigid(rng)
    A = rng.uniform(0, 1, (20, 20))
    A = A + A.T
    B = rng.uniform(-0.5, 1, (15, 25))
    Xr = rng.uniform(-1, 1, (40, 1))
    yr = 2 * Xr[:, 0] + 1
    arrays = _read_only(X, P3, src, dst, P, Q, A, B, Xr, yr)
    before = _snapshot(*arrays)
    X, P3, src, dst, P, Q, A, B, Xr, yr = arrays
    scores = _read_only(np.linspace(1, 0, len(src)))[0]

    scgp(A)
    scgp(A.astype(np.float32))
    scgp_rectangular(B)
    import scipy.sparse as sp

    S = sp.csr_matrix(A)
    S_data = S.data.copy()
    scgp(S)
    assert np.array_equal(S.data, S_data)
    est = SCGPEstimator("line", residual_threshold=0.05, n_hypotheses=40, random_state=0).fit(X)
    est.predict(X)
    SCGPEstimator("plane", residual_threshold=0.05, n_hypotheses=40, random_state=0).fit(P3)
    SCGPEstimator(residual_threshold=None, n_hypotheses=40, random_state=0).fit(P3)
    h = SCGPEstimator("homography", residual_threshold=2.0, n_hypotheses=40, random_state=0)
    h.fit(src, dst, sample_scores=scores)
    h.predict(src, dst)
    SCGPEstimator("rigid", residual_threshold=0.05, n_hypotheses=40, random_state=0).fit(P, Q)
    SCGPRegressor(residual_threshold=0.1, random_state=0).fit(Xr, yr).predict(Xr)
    register_correspondences(P, Q, max_correspondence_distance=0.05, random_state=0)
    if HAVE_CV2:
        from scgp_robust import opencv

        opencv.find_homography(src, dst, 8, 2.0, scores=scores)
        opencv.find_homography(src[:, None, :], dst[:, None, :], 8, 2.0)
        opencv.estimate_affine_2d(src, dst)
        opencv.find_fundamental_mat(src, dst)
    if HAVE_O3D:
        from scgp_robust import open3d as o3d_adapter

        o3d_adapter.segment_plane(P3, 0.05, seed=0)
        o3d_adapter.registration_based_on_correspondence(
            P, Q, np.c_[np.arange(len(P)), np.arange(len(P))], 0.05
        )
    for a, b in zip(arrays, before, strict=True):
        assert np.array_equal(a, b)
        assert not a.flags.writeable


@pytest.mark.skipif(not HAVE_O3D, reason="Open3D not installed")
def test_point_clouds_are_not_modified() -> None:
    import open3d as o3d

    from scgp_robust import open3d as adapter

    P, _ = _gap_plane(np.random.default_rng(4))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pcd.colors = o3d.utility.Vector3dVector(np.full_like(P, 0.5))
    pts, cols = np.asarray(pcd.points).copy(), np.asarray(pcd.colors).copy()
    adapter.segment_plane(pcd, 0.05, seed=0)
    adapter.segment_planes(pcd, 0.05, seed=0) if hasattr(adapter, "segment_planes") else None
    assert np.array_equal(np.asarray(pcd.points), pts)
    assert np.array_equal(np.asarray(pcd.colors), cols)
    assert not pcd.has_normals()


# --------------------------------------------------------------------------
# determinism


def _fit_all(seed: int) -> list[np.ndarray]:
    """Results of every seeded entry point, as arrays (compared bit for bit)."""
    rng = np.random.default_rng(11)
    X, _ = _gap_line(rng)
    P3, _ = _gap_plane(rng)
    src, dst, _ = _gap_homography(rng)
    P, Q, _ = _gap_rigid(rng)
    out = []
    for model, args, t in (("line", (X,), 0.05), ("plane", (P3,), 0.05),
                           ("homography", (src, dst), 2.0), ("rigid", (P, Q), 0.05)):
        e = SCGPEstimator(model, residual_threshold=t, n_hypotheses=50, random_state=seed)
        e.fit(*args)
        out += [e.model_, e.inlier_mask_, e.inlier_scores_, np.array([e.ambiguity_])]
    e = SCGPEstimator("line", residual_threshold=None, n_hypotheses=50, random_state=seed).fit(X)
    out += [e.model_, np.array([e.residual_threshold_])]
    Xr = X[:, :1]
    r = SCGPRegressor(random_state=seed, residual_threshold=0.05).fit(Xr, X[:, 1])
    out += [r.estimator_.coef_, r.inlier_mask_, r.inlier_scores_]
    reg = register_correspondences(P, Q, max_correspondence_distance=0.05, random_state=seed)
    out += [reg.transformation, reg.inlier_mask]
    if HAVE_CV2:
        from scgp_robust.opencv import find_homography

        H, m = find_homography(src, dst, 8, 2.0, random_state=seed)
        out += [H, m]
    if HAVE_O3D:
        from scgp_robust.open3d import segment_plane

        plane, inl = segment_plane(P3, 0.05, seed=seed)
        out += [np.asarray(plane), np.asarray(inl)]
    return out


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return len(a) == len(b) and all(
        x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
        for x, y in zip(a, b, strict=True)
    )


def test_same_seed_gives_bit_identical_results_and_global_state_is_untouched() -> None:
    np.random.seed(123)  # noqa: NPY002 - the global state is what is checked
    state = np.random.get_state()  # noqa: NPY002
    first = _fit_all(5)
    after = np.random.get_state()  # noqa: NPY002
    assert after[0] == state[0] and np.array_equal(after[1], state[1]) and after[2:] == state[2:]
    np.random.seed(999)  # a different global state must not matter  # noqa: NPY002
    import random

    random.seed(999)
    second = _fit_all(5)
    assert _same(first, second)


def test_random_state_objects_are_honoured() -> None:
    X, _ = _gap_line(np.random.default_rng(0))
    a = SCGPEstimator("line", residual_threshold=0.05, random_state=np.random.default_rng(3))
    b = SCGPEstimator("line", residual_threshold=0.05, random_state=np.random.default_rng(3))
    assert np.array_equal(a.fit(X).model_, b.fit(X).model_)
    c = SCGPEstimator("line", residual_threshold=0.05, random_state=np.random.RandomState(3))
    d = SCGPEstimator("line", residual_threshold=0.05, random_state=np.random.RandomState(3))
    assert np.array_equal(c.fit(X).model_, d.fit(X).model_)


@pytest.mark.skipif(not HAVE_O3D, reason="Open3D not installed")
def test_open3d_global_seed_does_not_change_results() -> None:
    import open3d as o3d

    from scgp_robust.open3d import segment_plane

    P, _ = _gap_plane(np.random.default_rng(2))
    o3d.utility.random.seed(1)
    a = segment_plane(P, 0.05, seed=7)
    o3d.utility.random.seed(2)
    b = segment_plane(P, 0.05, seed=7)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]


_SUBPROCESS = textwrap.dedent(
    """
    import hashlib, sys
    sys.path.insert(0, {tests!r})
    import numpy as np
    np.random.seed({global_seed})
    from test_reliability import _fit_all
    h = hashlib.sha256()
    for a in _fit_all(5):
        h.update(str(a.dtype).encode()); h.update(str(a.shape).encode()); h.update(a.tobytes())
    print(h.hexdigest())
    """
)


def test_results_are_identical_across_processes() -> None:
    digests = []
    for global_seed, hashseed in ((0, "0"), (1, "12345")):
        env = dict(os.environ, PYTHONHASHSEED=hashseed, OMP_NUM_THREADS="1")
        code = _SUBPROCESS.format(tests=str(ROOT / "tests"), global_seed=global_seed)
        # Run from tests/: `python -c` puts the working directory first on
        # sys.path, and from an unpacked sdist that would import its source
        # tree (without the compiled loop) instead of the installed package.
        res = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300,
            cwd=ROOT / "tests",
        )
        assert res.returncode == 0, res.stderr[-2000:]
        digests.append(res.stdout.strip().splitlines()[-1])
    assert digests[0] == digests[1]
    h = __import__("hashlib").sha256()
    for a in _fit_all(5):
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    assert h.hexdigest() == digests[0]


# --------------------------------------------------------------------------
# concurrency


def test_threads_give_the_same_results_as_sequential_fits() -> None:
    rng = np.random.default_rng(21)
    X, _ = _gap_line(rng)
    P3, _ = _gap_plane(rng)
    src, dst, _ = _gap_homography(rng)
    P, Q, _ = _gap_rigid(rng)
    Xr = X[:, :1]
    jobs = []
    for seed in range(3):
        jobs += [
            lambda s=seed: SCGPEstimator("line", residual_threshold=0.05, n_hypotheses=50,
                                         random_state=s).fit(X).model_,
            lambda s=seed: SCGPEstimator("plane", residual_threshold=0.05, n_hypotheses=50,
                                         random_state=s).fit(P3).inlier_mask_,
            lambda s=seed: SCGPEstimator("homography", residual_threshold=2.0,
                                         n_hypotheses=50, random_state=s).fit(src, dst).model_,
            lambda s=seed: SCGPRegressor(residual_threshold=0.05, random_state=s)
            .fit(Xr, X[:, 1]).estimator_.coef_,
            lambda s=seed: register_correspondences(
                P, Q, max_correspondence_distance=0.05, random_state=s).transformation,
            lambda s=seed: scgp(np.cov(P3.T @ P3 + s)).indicator,
        ]
        if HAVE_CV2:
            from scgp_robust.opencv import find_homography

            jobs.append(lambda s=seed: find_homography(src, dst, 8, 2.0, random_state=s)[0])
        if HAVE_O3D:
            from scgp_robust.open3d import segment_plane

            jobs.append(lambda s=seed: np.asarray(segment_plane(P3, 0.05, seed=s)[0]))
    sequential = [np.asarray(j()) for j in jobs]
    barrier = threading.Barrier(4)

    def run(job):
        try:
            barrier.wait(timeout=5)
        except threading.BrokenBarrierError:
            pass
        return np.asarray(job())

    for _ in range(2):
        with ThreadPoolExecutor(max_workers=4) as pool:
            threaded = list(pool.map(run, jobs))
        for a, b in zip(sequential, threaded, strict=True):
            assert a.tobytes() == b.tobytes()


def test_no_module_level_mutable_state_changes_during_fits() -> None:
    """Module globals of scgp_robust are the same objects with the same values after fits."""
    import importlib

    names = ["scgp_robust._validation", "scgp_robust.spectral", "scgp_robust.engine",
             "scgp_robust.affinity", "scgp_robust.hypotheses", "scgp_robust.estimators",
             "scgp_robust.regressor", "scgp_robust.pairwise", "scgp_robust.registration",
             "scgp_robust.models.registry"]
    if HAVE_CV2:
        names.append("scgp_robust.opencv")
    if HAVE_O3D:
        names.append("scgp_robust.open3d")
    mods = [importlib.import_module(n) for n in names]

    def state():
        snap = {}
        for m in mods:
            for k, v in vars(m).items():
                if isinstance(v, (dict, list, set, np.ndarray)):
                    snap[(m.__name__, k)] = (id(v), repr(v))
        return snap

    before = state()
    _fit_all(1)
    assert state() == before


# --------------------------------------------------------------------------
# memory


def _peak(fn) -> tuple[int, object]:
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        out = fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak, out


def test_million_point_plane_stays_within_the_memory_budget() -> None:
    """10⁶ points: chunked/subsampled, never an (hypotheses x points) float64 allocation."""
    rng = np.random.default_rng(0)
    n = 1_000_000
    P = rng.uniform(-1, 1, (n, 3))
    P[: n // 2, 2] = 0.1 * P[: n // 2, 0] + 0.2 + rng.normal(0, 0.002, n // 2)
    budget = 64 * 2**20
    data_bytes = P.nbytes  # the validated float64 copy of the input
    est = SCGPEstimator("plane", residual_threshold=0.01, n_hypotheses=100, random_state=0,
                        memory_budget=budget)
    peak, est = _peak(lambda: est.fit(P))
    assert est.inlier_mask_[: n // 2].mean() > 0.97 and est.inlier_mask_[n // 2:].mean() < 0.03
    # 100 x 10⁶ float64 residuals alone would be 800 MB.
    assert peak < budget + 6 * data_bytes, f"peak {peak / 2**20:.0f} MiB"


@pytest.mark.skipif(not HAVE_O3D, reason="Open3D not installed")
def test_million_point_segment_plane_array_stays_within_budget() -> None:
    from scgp_robust.open3d import segment_plane

    rng = np.random.default_rng(1)
    n = 1_000_000
    P = rng.uniform(-1, 1, (n, 3))
    P[: n // 2, 2] = 0.05 * P[: n // 2, 1] + rng.normal(0, 0.002, n // 2)
    peak, (plane, inliers) = _peak(lambda: segment_plane(P, 0.01, seed=0))
    assert len(inliers) > 0.45 * n
    from scgp_robust.affinity import DEFAULT_MEMORY_BUDGET

    assert peak < DEFAULT_MEMORY_BUDGET + 8 * P.nbytes, f"peak {peak / 2**20:.0f} MiB"


def test_twenty_thousand_correspondences_stay_within_the_budget() -> None:
    """TEASER++ issue 11: ~50 GB at 30 000 correspondences. Here 20 000, 64 MiB budget."""
    rng = np.random.default_rng(2)
    K = 20_000
    P = rng.uniform(-1, 1, (K, 3))
    Q = P + [0.3, -0.2, 0.1]
    n_out = int(0.9 * K)
    Q[:n_out] = rng.uniform(-1, 1, (n_out, 3))
    budget = 64 * 2**20
    peak, reg = _peak(lambda: register_correspondences(
        P, Q, max_correspondence_distance=0.02, memory_budget=budget, random_state=0))
    assert reg.inlier_mask[n_out:].mean() > 0.95
    dense = 4 * K * K  # 1.6 GB for a dense float32 affinity
    assert peak < budget + 40 * P.nbytes < dense / 4, f"peak {peak / 2**20:.0f} MiB"


# --------------------------------------------------------------------------
# serialization


@pytest.mark.parametrize("model", ["line", "plane", "circle", "homography", "rigid"])
def test_fitted_estimator_pickles_and_predicts_identically(model) -> None:
    from _reliability_cases import ENTRIES as entries

    entry = next(e for e in entries if e.name == f"SCGPEstimator({model!r})")
    prob = entry.problem(0)
    est = SCGPEstimator(model, residual_threshold=prob.threshold, n_hypotheses=50,
                        random_state=0).fit(*prob.arrays)
    back = pickle.loads(pickle.dumps(est))
    for method in ("predict", "decision_function", "score_samples", "residuals"):
        a = getattr(est, method)(*prob.arrays)
        b = getattr(back, method)(*prob.arrays)
        assert a.tobytes() == b.tobytes()
    assert np.array_equal(est.model_, back.model_)
    fresh = clone(est)
    assert not hasattr(fresh, "model_") and fresh.get_params() == est.get_params()
    with pytest.raises(Exception, match="not fitted"):
        fresh.predict(*prob.arrays)


def test_fitted_regressor_pickles_and_clones() -> None:
    X = np.linspace(-1, 1, 50)[:, None]
    y = 3 * X[:, 0] - 1
    y[::5] += 4
    reg = SCGPRegressor(residual_threshold=0.1, random_state=0).fit(X, y)
    back = pickle.loads(pickle.dumps(reg))
    assert reg.predict(X).tobytes() == back.predict(X).tobytes()
    assert reg.score(X, y) == back.score(X, y)
    fresh = clone(reg)
    assert not hasattr(fresh, "estimator_") and fresh.get_params()["kernel"] == reg.kernel


def test_no_warning_flood_on_degenerate_data() -> None:
    """Degenerate data raise once; nothing is emitted as warnings."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(ValueError, match="degenerate"):
            SCGPEstimator("plane", residual_threshold=0.1).fit(np.ones((1000, 3)))
        with pytest.raises(ValueError, match="degenerate"):
            SCGPEstimator("homography", residual_threshold=1).fit(
                np.ones((500, 2)), np.ones((500, 2)))
    assert not caught, [str(w.message) for w in caught]


def test_error_messages_name_what_was_expected() -> None:
    X, _ = _gap_line(np.random.default_rng(0))
    with pytest.raises(ValueError, match=re.escape("line model needs at least 2")):
        SCGPEstimator("line", residual_threshold=0.1).fit(X[:1])
    with pytest.raises(ValueError, match="expects points of 2 columns"):
        SCGPEstimator("line", residual_threshold=0.1).fit(np.c_[X, X])
    with pytest.raises(ValueError, match="same number of points"):
        register_correspondences(X[:, :1] @ np.ones((1, 3)), np.ones((5, 3)),
                                 max_correspondence_distance=0.1)
