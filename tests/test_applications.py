"""Tests of the paper's applications: range-only outlier rejection and corner data association."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from scgp_robust.applications import (
    RangeOutlierFilter,
    associate_corners,
    corner_affinity,
    corner_hypotheses,
    label_scores,
    leading_eigenvectors,
    locate_beacons,
    match_scores,
    median_window_filter,
    paper_corner_problem,
    prior_gating_filter,
    random_corner_problem,
    range_consistency_matrix,
    simulate_range_survey,
    transform_corners,
)
from scgp_robust.applications.data_association import CornerProblem

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


# ------------------------------------------------------------------ range-only SLAM


@pytest.fixture(scope="module")
def survey():
    return simulate_range_survey(0)


@pytest.fixture(scope="module")
def labels(survey):
    filt = RangeOutlierFilter(range_sigma=survey.range_sigma, max_range=survey.max_range)
    return {"causal": filt.filter_causal(survey), "batch": filt.filter_batch(survey)}


def test_survey_has_heavy_interference(survey):
    outlier_frac = 1.0 - survey.is_inlier.mean()
    assert outlier_frac > 0.25
    assert survey.n_measurements > 1500
    # Multipath and spurious ranges are both present.
    assert np.count_nonzero(survey.kind == 1) > 300
    assert np.count_nonzero(survey.kind == 2) > 50
    # Dead reckoning drifts noticeably.
    drift = np.hypot(*(survey.dr_trajectory - survey.true_trajectory).T).max()
    assert drift > 20.0


@pytest.mark.parametrize("mode", ["causal", "batch"])
def test_scgp_precision_recall(survey, labels, mode):
    sc = label_scores(labels[mode], survey.is_inlier)
    assert sc.precision >= 0.95, sc
    assert sc.recall >= 0.9, sc


def test_scgp_beats_median_window(survey, labels):
    med = label_scores(median_window_filter(survey), survey.is_inlier)
    ours = label_scores(labels["causal"], survey.is_inlier)
    assert ours.precision > med.precision + 0.05
    assert ours.recall > med.recall + 0.05


def test_prior_gating_baseline_runs(survey):
    prior = survey.beacons + np.random.default_rng(0).normal(0, 30, survey.beacons.shape)
    g = prior_gating_filter(survey, prior, gate=60.0)
    assert g.shape == (survey.n_measurements,) and g.dtype == bool
    with pytest.raises(ValueError, match="beacon_prior"):
        prior_gating_filter(survey, prior[:2])


def test_beacons_located_from_inliers(survey, labels):
    est = locate_beacons(survey, labels["causal"])
    err = est.errors(survey.beacons)
    assert np.all(err < 25.0), err
    # No better than the true labels allow, by more than a few metres.
    ref = locate_beacons(survey, survey.is_inlier).errors(survey.beacons)
    assert np.mean(err) < np.mean(ref) + 5.0


def test_causal_labels_ignore_the_future():
    s = simulate_range_survey(3, duration=500.0)
    filt = RangeOutlierFilter()
    base = filt.filter_causal(s)
    cut = s.n_measurements // 2
    rng = np.random.default_rng(0)
    altered = s.ranges.copy()
    altered[cut:] = rng.uniform(0, s.max_range, s.n_measurements - cut)
    other = filt.filter_causal(s.with_ranges(altered))
    np.testing.assert_array_equal(base[:cut], other[:cut])
    assert not np.array_equal(base[cut:], other[cut:])


def test_update_matches_filter_causal():
    s = simulate_range_survey(4, duration=300.0)
    filt = RangeOutlierFilter()
    batch = filt.filter_causal(s)
    filt.reset()
    step = [filt.update(s.times[i], s.dr_positions[i], s.ranges[i], int(s.beacon[i]),
                        s.odometry[i]) for i in range(s.n_measurements)]
    np.testing.assert_array_equal(batch, step)
    with pytest.raises(ValueError, match="time order"):
        filt.update(s.times[0] - 1.0, (0.0, 0.0), 10.0, int(s.beacon[-1]))


def test_determinism():
    a, b = simulate_range_survey(7, duration=400.0), simulate_range_survey(7, duration=400.0)
    np.testing.assert_array_equal(a.ranges, b.ranges)
    np.testing.assert_array_equal(a.dr_positions, b.dr_positions)
    np.testing.assert_array_equal(a.kind, b.kind)
    fa, fb = RangeOutlierFilter().filter_causal(a), RangeOutlierFilter().filter_causal(b)
    np.testing.assert_array_equal(fa, fb)
    c = simulate_range_survey(8, duration=400.0)
    assert not np.array_equal(a.ranges[:50], c.ranges[:50])


def test_range_consistency_matrix_is_symmetric_and_vectorized():
    rng = np.random.default_rng(0)
    p = rng.uniform(-100, 100, (30, 2))
    b = np.array([40.0, 10.0])
    r = np.hypot(*(p - b).T)
    A = range_consistency_matrix(p, r, weighting="none")
    np.testing.assert_array_equal(A, A.T)
    assert np.all(np.diag(A) == 0)
    off = ~np.eye(30, dtype=bool)
    assert np.all(A[off] == 1.0)  # exact ranges to one beacon always intersect
    r2 = r.copy()
    r2[0] += 500.0  # cannot change by more than the distance travelled
    A2 = range_consistency_matrix(p, r2, weighting="none")
    assert A2[0, 1:].sum() == 0
    W = range_consistency_matrix(p, r2, max_range=2500.0)
    assert np.all(W[0, 1:] < 0) and np.all(W[1:, 1:][off[1:, 1:]] > 0)
    with pytest.raises(ValueError, match="max_range"):
        range_consistency_matrix(p, r, weighting="chance")


# ------------------------------------------------------------------ data association


def test_paper_problem_structure():
    prob = paper_corner_problem()
    hyps = corner_hypotheses(prob.scan, prob.map)
    assert hyps.shape == (20, 2)
    A = corner_affinity(prob.scan, prob.map, kernel="boolean", support_weighting=False)
    labels = [prob.map.labels[m] + prob.scan.labels[s] for s, m in hyps]
    pairs = {labels[i] + labels[j] for i, j in np.argwhere(np.triu(A > 0, 1))}
    expected = {"d1e2", "d1f3", "d1g4", "e2f3", "e2g4", "f3g4",
                "a2b3", "a2c4", "b3c4", "g1h2", "g1i3", "h2i3"}
    assert pairs == expected


def test_paper_problem_association_and_ambiguity():
    full = associate_corners(paper_corner_problem())
    assert full.matched_labels == ["d1", "e2", "f3", "g4"]
    assert full.ambiguity <= 0.5
    removed = associate_corners(paper_corner_problem(remove_corner=4))
    assert removed.ambiguity >= 0.9
    assert sorted(removed.matched_labels) in (["d1", "e2", "f3"], ["g1", "h2", "i3"])
    # The paper's plain boolean test: correct, but only 2/3 between the two clusters.
    plain = associate_corners(paper_corner_problem(), kernel="boolean", support_weighting=False)
    assert plain.matched_labels == ["d1", "e2", "f3", "g4"]
    assert plain.ambiguity == pytest.approx(2.0 / 3.0, abs=1e-6)
    np.testing.assert_allclose(full.pose, paper_corner_problem().true_pose, atol=1e-9)


def test_eigenvectors_show_both_explanations():
    removed = associate_corners(paper_corner_problem(remove_corner=4))
    w, V = leading_eigenvectors(removed.affinity, 2)
    assert w[0] == pytest.approx(w[1])
    top = [{removed.labels[i] for i in np.argsort(-V[:, k])[:3]} for k in range(2)]
    assert {frozenset(t) for t in top} == {frozenset({"d1", "e2", "f3"}),
                                           frozenset({"g1", "h2", "i3"})}


def test_association_invariant_to_rigid_transform_of_scan():
    for prob in (paper_corner_problem(), random_corner_problem(5)):
        a = associate_corners(prob)
        moved = CornerProblem(map=prob.map, scan=transform_corners(prob.scan, (2.1, -7.0, 3.5)),
                              true_matches=prob.true_matches, true_pose=prob.true_pose)
        b = associate_corners(moved)
        np.testing.assert_array_equal(a.matches, b.matches)
        assert a.ambiguity == pytest.approx(b.ambiguity, abs=1e-6)


def test_random_maps_precision_recall():
    p, r = [], []
    for seed in range(8):
        prob = random_corner_problem(seed)
        a = associate_corners(prob)
        m = match_scores(a.matches, prob.true_matches)
        p.append(m.precision)
        r.append(m.recall)
        assert a.ambiguity < 0.9
    assert np.mean(p) >= 0.95 and np.mean(r) >= 0.9, (p, r)


def test_remove_corner_validation():
    with pytest.raises(ValueError, match="remove_corner"):
        paper_corner_problem(remove_corner=9)


# ------------------------------------------------------------------ examples


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_example_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    "name, argv",
    [("data_association", ["--n-random", "4"]), ("range_only_slam", ["--duration", "900"])],
)
def test_examples_write_pngs(tmp_path, name, argv):
    pytest.importorskip("matplotlib")
    res = _load(name).main(["--out", str(tmp_path), "--seed", "1", *argv])
    assert len(res["figures"]) >= 3
    for f in res["figures"]:
        assert Path(f).is_file() and Path(f).stat().st_size > 1000
