"""Corner data association for robot localization with SCGP (paper section V-C, Figs. 7-8).
========================================================================================

Solves the paper's Fig. 7 problem (correct association d1/e2/f3/g4), the same
with scan corner 4 removed (ambiguous: the eigenvalue ratio says so), and a
batch of random maps with noise and spurious corners.

    python examples/data_association.py --out out --seed 0
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from scgp_robust.applications import (
    associate_corners,
    match_scores,
    paper_corner_problem,
    random_corner_problem,
)
from scgp_robust.applications.plotting import plot_corner_problem, plot_eigenvectors


def main(argv: list[str] | None = None) -> dict:
    """Run the example; returns the measured numbers and the written figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out"), help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first random map")
    parser.add_argument("--n-random", type=int, default=20, help="number of random maps")
    args = parser.parse_args(argv)

    full, removed = paper_corner_problem(), paper_corner_problem(remove_corner=4)
    cases = {}
    print(f"{'case':34s} {'matches':18s} {'ambiguity':>9s}")
    for name, prob in [("Fig. 7", full), ("Fig. 7, corner 4 removed", removed)]:
        for kernel, sw in [("boolean", False), ("gaussian", True)]:
            a = associate_corners(prob, kernel=kernel, support_weighting=sw)
            tag = f"{name} [{kernel}{', support' if sw else ''}]"
            print(f"{tag:34s} {'/'.join(a.matched_labels):18s} {a.ambiguity:9.3f}")
            cases[tag] = a
    a_full, a_removed = associate_corners(full), associate_corners(removed)

    scores = []
    for seed in range(args.seed, args.seed + args.n_random):
        prob = random_corner_problem(seed)
        a = associate_corners(prob)
        m = match_scores(a.matches, prob.true_matches)
        err = (np.hypot(*(a.pose[1:] - prob.true_pose[1:])) if a.pose is not None else np.nan)
        scores.append((m.precision, m.recall, a.ambiguity, err, len(a.hypotheses)))
    s = np.asarray(scores)
    print(f"\nrandom maps ({args.n_random}, 40 corners, 3 spurious, σ = 5 cm / 2°): "
          f"precision {s[:, 0].mean():.3f} (min {s[:, 0].min():.2f}), "
          f"recall {s[:, 1].mean():.3f} (min {s[:, 1].min():.2f}), "
          f"ambiguity {s[:, 2].mean():.2f}, position error {np.nanmean(s[:, 3]):.3f} m, "
          f"{s[:, 4].mean():.0f} hypotheses")

    args.out.mkdir(parents=True, exist_ok=True)
    last = random_corner_problem(args.seed)
    figs = [
        plot_corner_problem(full, a_full, args.out / "data_association_fig7.png",
                            title="Paper Fig. 7 problem"),
        plot_eigenvectors({"Fig. 7 problem": a_full, "corner 4 removed": a_removed},
                          args.out / "data_association_fig8.png"),
        plot_corner_problem(last, associate_corners(last),
                            args.out / "data_association_random.png",
                            title=f"Random corner map (seed {args.seed})"),
    ]
    for f in figs:
        print("wrote", f)
    return {
        "full": a_full,
        "removed": a_removed,
        "cases": cases,
        "random": {"precision": s[:, 0].mean(), "recall": s[:, 1].mean()},
        "figures": figs,
    }


if __name__ == "__main__":
    main()
