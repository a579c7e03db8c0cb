"""Line fitting with SCGP against RANSAC: the paper's Fig. 6 (Olson et al., RSS 2005).
===================================================================================

Plots one typical run (points, true inliers, SCGP fit, RANSAC fit, truth)
next to the slope and intercept mean absolute errors over many trials, and
prints the MAE table. The experiment itself lives in
`scgp_robust.applications.line_fitting`, shared with ``scgp-robust demo``.

Run::

    python examples/line_fitting.py --trials 500 --out line_fitting.png
"""

from __future__ import annotations

import argparse

from scgp_robust.applications.line_fitting import (
    format_line_table,
    plot_line_run,
    run_line_experiment,
)


def main(argv: list[str] | None = None) -> None:
    """Run the experiment, print the table, write the picture."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=500, help="random problems")
    parser.add_argument("--hypotheses", type=int, default=40, help="hypotheses per method")
    parser.add_argument("--outliers", type=float, default=0.5, help="outlier ratio")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="line_fitting.png", help="output PNG")
    args = parser.parse_args(argv)
    exp = run_line_experiment(
        args.trials, outlier_ratio=args.outliers, n_hypotheses=args.hypotheses, seed=args.seed
    )
    print(format_line_table(exp))
    print(f"\npicture of one typical run: {plot_line_run(exp, args.out)}")


if __name__ == "__main__":
    main()
