"""The robotics applications of the SCGP paper (Olson et al., RSS 2005, section V).

* :mod:`~scgp_robust.applications.range_slam`: outlier rejection for
  range-only SLAM (V-A): simulation, pairwise range consistency, a causal
  sliding-window and a batch SCGP filter, the median-window and prior-gating
  baselines, and beacon initialisation from the inliers.
* :mod:`~scgp_robust.applications.data_association`: corner data association
  for robot localization (V-C): the paper's Fig. 7 problem, random maps,
  transform-consistency affinities and SCGP association with an ambiguity
  measure.
* :mod:`~scgp_robust.applications.plotting`: the figures (needs matplotlib,
  imported only when a plotting function is called).
"""

from .data_association import (
    CORNER_90,
    CORNER_270,
    CornerProblem,
    CornerSet,
    DataAssociation,
    MatchScores,
    associate_corners,
    corner_affinity,
    corner_hypotheses,
    hypothesis_transforms,
    leading_eigenvectors,
    match_scores,
    paper_corner_problem,
    random_corner_problem,
    transform_corners,
)
from .range_slam import (
    INLIER,
    MULTIPATH,
    SPURIOUS,
    BeaconEstimate,
    LabelScores,
    RangeOutlierFilter,
    RangeSurvey,
    label_scores,
    locate_beacons,
    median_window_filter,
    prior_gating_filter,
    range_consistency_matrix,
    simulate_range_survey,
)

__all__ = [
    "CORNER_90",
    "CORNER_270",
    "CornerProblem",
    "CornerSet",
    "DataAssociation",
    "MatchScores",
    "associate_corners",
    "corner_affinity",
    "corner_hypotheses",
    "hypothesis_transforms",
    "leading_eigenvectors",
    "match_scores",
    "paper_corner_problem",
    "random_corner_problem",
    "transform_corners",
    "INLIER",
    "MULTIPATH",
    "SPURIOUS",
    "BeaconEstimate",
    "LabelScores",
    "RangeOutlierFilter",
    "RangeSurvey",
    "label_scores",
    "locate_beacons",
    "median_window_filter",
    "prior_gating_filter",
    "range_consistency_matrix",
    "simulate_range_survey",
]
