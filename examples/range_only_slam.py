"""Outlier rejection for range-only SLAM with SCGP (paper section V-A, Figs. 3-5).
===============================================================================

Simulates a survey vehicle ranging to four beacons under heavy interference,
filters the ranges with SCGP (causal sliding window and batch), compares with
a median window and with gating on a prior, locates the beacons from the
inliers and writes the figures.

    python examples/range_only_slam.py --out out --seed 0
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from scgp_robust.applications import (
    RangeOutlierFilter,
    label_scores,
    locate_beacons,
    median_window_filter,
    prior_gating_filter,
    simulate_range_survey,
)
from scgp_robust.applications.plotting import plot_beacon_map, plot_range_labels


def main(argv: list[str] | None = None) -> dict:
    """Run the example; returns the measured numbers and the written figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out"), help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed")
    parser.add_argument("--duration", type=float, default=3600.0, help="mission length (s)")
    parser.add_argument("--prior-sigma", type=float, default=30.0,
                        help="error of the prior beacon map given to the gating baseline (m)")
    args = parser.parse_args(argv)

    survey = simulate_range_survey(args.seed, duration=args.duration)
    truth = survey.is_inlier
    print(f"{survey.n_measurements} ranges to {survey.n_beacons} beacons, "
          f"{100 * (1 - truth.mean()):.0f}% outliers")

    filt = RangeOutlierFilter(range_sigma=survey.range_sigma, max_range=survey.max_range)
    t0 = time.perf_counter()
    causal = filt.filter_causal(survey)
    t_causal = time.perf_counter() - t0
    t0 = time.perf_counter()
    batch = filt.filter_batch(survey)
    t_batch = time.perf_counter() - t0
    median = median_window_filter(survey)
    rng = np.random.default_rng(args.seed + 1000)
    prior = survey.beacons + rng.normal(0.0, args.prior_sigma, survey.beacons.shape)
    gating = prior_gating_filter(survey, prior, gate=2.0 * args.prior_sigma)

    rows = {
        "SCGP causal": causal,
        "SCGP batch": batch,
        "median window (40 s, 40 m)": median,
        f"gating, prior σ={args.prior_sigma:.0f} m": gating,
    }
    results: dict = {"n_measurements": survey.n_measurements, "methods": {}}
    print(f"\n{'method':34s} {'precision':>9s} {'recall':>7s} "
          f"{'beacon err, robust LS':>22s} {'plain LS':>9s}")
    for name, lab in rows.items():
        sc = label_scores(lab, truth)
        est = locate_beacons(survey, lab)
        err = est.errors(survey.beacons)
        err_ls = locate_beacons(survey, lab, loss="linear").errors(survey.beacons)
        results["methods"][name] = {"precision": sc.precision, "recall": sc.recall,
                                    "beacon_errors": err, "beacon_errors_plain_ls": err_ls}
        print(f"{name:34s} {sc.precision:9.3f} {sc.recall:7.3f} "
              f"{np.nanmean(err):10.1f} (max {np.nanmax(err):5.1f}) {np.nanmean(err_ls):9.1f}")
    ref = locate_beacons(survey, truth)
    ref_ls = locate_beacons(survey, truth, loss="linear")
    print(f"{'(true labels)':34s} {'':9s} {'':7s} {np.nanmean(ref.errors(survey.beacons)):10.1f}"
          f" {'':11s} {np.nanmean(ref_ls.errors(survey.beacons)):9.1f}")
    print("beacon errors are means over the beacons; dead reckoning drifts by up to "
          f"{np.hypot(*(survey.dr_trajectory - survey.true_trajectory).T).max():.0f} m")
    print(f"\ncausal filter {t_causal:.1f} s, batch {t_batch:.1f} s")

    est = locate_beacons(survey, causal)
    args.out.mkdir(parents=True, exist_ok=True)
    figs = [
        plot_range_labels(survey, causal, args.out / "range_slam_causal.png",
                          title="Ranges to four beacons, SCGP causal filter"),
        plot_range_labels(survey, median, args.out / "range_slam_median.png",
                          title="Ranges to four beacons, median-window filter"),
        plot_beacon_map(survey, est, args.out / "range_slam_map.png"),
    ]
    for f in figs:
        print("wrote", f)
    results["figures"] = figs
    return results


if __name__ == "__main__":
    main()
