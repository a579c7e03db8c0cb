"""Real image pairs: homogr (homographies) and kusvod2 (fundamental matrices).

The two public sets of the robust-estimation literature (CMP Prague, as
distributed with MAGSAC's ``data/`` folder; see the README of the data
folder). Every method gets the putative matches (label 0) only; the
annotated correspondences (label 1) are the ground truth:

* homography ``A -> B``: RMS over the annotated points of the transfer error
  ``|| H(x1) - x2 ||`` (px); a run fails above 10 px or without a model;
* fundamental matrix: RMS over the annotated points of the symmetric
  epipolar distance ``(d(x2, F x1) + d(x1, Fᵀ x2)) / 2`` (px); a run fails
  above 5 px or without a model.

Each (pair, seed) shuffles the matches with that seed, for every method
(cv2's samplers are seeded internally, so the order is what varies their
draws), and scgp_robust also gets ``random_state=seed``. No method gets
match scores: the files carry none. Methods: cv2's RANSAC, LMEDS, RHO,
USAC_DEFAULT, USAC_MAGSAC, USAC_ACCURATE (F: FM_RANSAC, FM_LMEDS and the
USAC ones), scgp_robust, and where installed pydegensac, pymagsac
(MAGSAC++) and poselib (optional benchmark extras, never runtime
dependencies). All run single-threaded; each call is timed ``--repeat``
times and the fastest kept. The time ratio is the median over problems of
``time(method) / time(USAC_MAGSAC)`` on the same problem, in this run.

``python benchmarks/real_pairs.py [DATA_DIR]`` (default
``../shared/data/real-pairs``, relative to the repository root); ``--quick``
runs 2 seeds; ``--details`` prints per-pair errors of scgp_robust and
USAC_MAGSAC.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from scgp_robust import SCGPEstimator
from scgp_robust.opencv import find_fundamental_mat, find_homography

REPO = Path(__file__).resolve().parent.parent
DEFAULT_DATA = REPO.parent / "shared" / "data" / "real-pairs"
H_THRESHOLDS = (1.0, 2.0, 3.0, 5.0)
F_THRESHOLDS = (0.75, 1.5, 3.0)
H_FAIL_PX = 10.0
F_FAIL_PX = 5.0
SCGP = "scgp_robust"
# The estimator runs the adapter's loop: the issue asks for its answer, within
# 1.5x the adapter's time.
ESTIMATOR = "SCGPEstimator"
PEER = "USAC_MAGSAC"
USAC_PEERS = ("USAC_DEFAULT", "USAC_MAGSAC", "USAC_ACCURATE")


@dataclass
class Pair:
    """Putative matches of one image pair and its annotated correspondences."""

    name: str
    src: np.ndarray
    dst: np.ndarray
    gt_src: np.ndarray
    gt_dst: np.ndarray


def load_set(folder: Path) -> list[Pair]:
    """Every ``NAME_pts.txt`` of ``folder`` (``x1 y1 1 x2 y2 1 label`` rows)."""
    pairs = []
    for path in sorted(folder.glob("*_pts.txt")):
        rows = np.loadtxt(path)
        putative = rows[rows[:, 6] == 0]
        truth = rows[rows[:, 6] == 1]
        pairs.append(
            Pair(
                path.name[: -len("_pts.txt")],
                np.ascontiguousarray(putative[:, 0:2]),
                np.ascontiguousarray(putative[:, 3:5]),
                truth[:, 0:2],
                truth[:, 3:5],
            )
        )
    if not pairs:
        raise SystemExit(f"no *_pts.txt files in {folder}")
    return pairs


def homography_error(H: np.ndarray | None, pair: Pair) -> float:
    """RMS transfer error of the annotated points under ``H`` (inf without a model)."""
    if H is None or not np.all(np.isfinite(H)):
        return float("inf")
    x = np.c_[pair.gt_src, np.ones(len(pair.gt_src))] @ np.asarray(H, float).T
    with np.errstate(all="ignore"):
        d = x[:, :2] / x[:, 2:3] - pair.gt_dst
        e = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    return e if np.isfinite(e) else float("inf")


def fundamental_error(F: np.ndarray | None, pair: Pair) -> float:
    """RMS symmetric epipolar distance of the annotated points (inf without a model)."""
    if F is None or np.asarray(F).shape != (3, 3) or not np.all(np.isfinite(F)):
        return float("inf")
    F = np.asarray(F, float)
    x1 = np.c_[pair.gt_src, np.ones(len(pair.gt_src))]
    x2 = np.c_[pair.gt_dst, np.ones(len(pair.gt_dst))]
    l2 = x1 @ F.T  # epipolar lines in image 2
    l1 = x2 @ F  # epipolar lines in image 1
    alg = np.abs(np.sum(x2 * l2, axis=1))
    with np.errstate(all="ignore"):
        d = 0.5 * (alg / np.hypot(l2[:, 0], l2[:, 1]) + alg / np.hypot(l1[:, 0], l1[:, 1]))
        e = float(np.sqrt(np.mean(d * d)))
    return e if np.isfinite(e) else float("inf")


Method = Callable[[np.ndarray, np.ndarray, float, int], "np.ndarray | None"]


def _image_size(pts: np.ndarray) -> tuple[float, float]:
    """A stand-in image size for methods that want one (the files carry none)."""
    return float(pts[:, 0].max() + 1.0), float(pts[:, 1].max() + 1.0)


def homography_methods() -> dict[str, Method]:
    """Every homography estimator available here, by name."""
    methods: dict[str, Method] = {}
    for name in ("RANSAC", "LMEDS", "RHO", "USAC_DEFAULT", "USAC_MAGSAC", "USAC_ACCURATE"):
        flag = getattr(cv2, name)
        methods[name] = lambda s, d, t, seed, f=flag: cv2.findHomography(s, d, f, t)[0]
    methods[SCGP] = lambda s, d, t, seed: find_homography(s, d, cv2.RANSAC, t, random_state=seed)[0]
    methods[ESTIMATOR] = _estimator_homography
    methods.update(_optional_methods("homography"))
    return methods


def _estimator_homography(s: np.ndarray, d: np.ndarray, t: float, seed: int) -> np.ndarray:
    """`SCGPEstimator(model="homography")`, a new estimator per problem as a loop makes them."""
    est = SCGPEstimator(model="homography", residual_threshold=t, random_state=seed).fit(s, d)
    return np.asarray(est.model_).reshape(3, 3)


def fundamental_methods() -> dict[str, Method]:
    """Every fundamental-matrix estimator available here, by name."""
    methods: dict[str, Method] = {}
    flags = {
        "RANSAC": cv2.FM_RANSAC,
        "LMEDS": cv2.FM_LMEDS,
        "USAC_DEFAULT": cv2.USAC_DEFAULT,
        "USAC_MAGSAC": cv2.USAC_MAGSAC,
        "USAC_ACCURATE": cv2.USAC_ACCURATE,
    }
    for name, flag in flags.items():
        methods[name] = lambda s, d, t, seed, f=flag: _first_f(
            cv2.findFundamentalMat(s, d, f, t, 0.99, 2000)[0]
        )
    methods[SCGP] = lambda s, d, t, seed: find_fundamental_mat(
        s, d, cv2.FM_RANSAC, t, 0.99, 2000, random_state=seed
    )[0]
    methods.update(_optional_methods("fundamental"))
    return methods


def _first_f(F: np.ndarray | None) -> np.ndarray | None:
    """cv2 may stack several 7-point solutions (9x3) on tiny sets: keep the first."""
    if F is None or F.size < 9:
        return None
    return F[:3]


def _optional_methods(kind: str) -> dict[str, Method]:
    """pydegensac, pymagsac and poselib, when installed."""
    out: dict[str, Method] = {}
    if importlib.util.find_spec("pydegensac") is not None:
        import pydegensac

        if kind == "homography":
            out["pydegensac"] = lambda s, d, t, seed: pydegensac.findHomography(
                s, d, t, 0.99, 2000
            )[0]
        else:
            out["pydegensac"] = lambda s, d, t, seed: pydegensac.findFundamentalMatrix(
                s, d, t, 0.99, 2000
            )[0]
    if importlib.util.find_spec("pymagsac") is not None:
        import pymagsac

        def magsac(s: np.ndarray, d: np.ndarray, t: float, seed: int) -> np.ndarray | None:
            w1, h1 = _image_size(s)
            w2, h2 = _image_size(d)
            corr = np.ascontiguousarray(np.c_[s, d])
            fn = pymagsac.findHomography if kind == "homography" else pymagsac.findFundamentalMatrix
            M, _ = fn(corr, w1, h1, w2, h2, np.empty(0), 0, True, t, 0.99, 50, 2000)
            return None if M is None or np.asarray(M).size != 9 else np.asarray(M)

        out["pymagsac++"] = magsac
    if importlib.util.find_spec("poselib") is not None:
        import poselib

        def pose(s: np.ndarray, d: np.ndarray, t: float, seed: int) -> np.ndarray | None:
            if kind == "homography":
                opt = {"max_reproj_error": t, "max_iterations": 2000, "seed": seed}
                M, info = poselib.estimate_homography(s, d, opt)
            else:
                opt = {"max_epipolar_error": t, "max_iterations": 2000, "seed": seed}
                M, info = poselib.estimate_fundamental(s, d, opt)
            return M if info.get("num_inliers", 0) > 0 else None

        out["poselib"] = pose
    return out


def run_set(
    pairs: list[Pair],
    methods: dict[str, Method],
    thresholds: tuple[float, ...],
    error: Callable[[np.ndarray | None, Pair], float],
    seeds: int,
    repeat: int,
    first_seed: int = 0,
) -> dict[float, dict[str, dict[str, list]]]:
    """Errors and times per threshold, method and (pair, seed), seeds ``first_seed ..``."""
    results: dict[float, dict[str, dict[str, list]]] = {}
    for t in thresholds:
        per = {m: {"err": [], "time": [], "pair": []} for m in methods}
        for pair in pairs:
            for seed in range(first_seed, first_seed + seeds):
                perm = np.random.default_rng(seed).permutation(len(pair.src))
                s = np.ascontiguousarray(pair.src[perm])
                d = np.ascontiguousarray(pair.dst[perm])
                for name, fn in methods.items():
                    best = float("inf")
                    M = None
                    for _ in range(repeat):
                        t0 = time.perf_counter()
                        try:
                            M = fn(s, d, t, seed)
                        except cv2.error:
                            M = None
                        best = min(best, time.perf_counter() - t0)
                    per[name]["err"].append(error(M, pair))
                    per[name]["time"].append(best)
                    per[name]["pair"].append(pair.name)
        results[t] = per
    return results


def summarize(
    title: str,
    results: dict[float, dict[str, dict[str, list]]],
    fail_px: float,
    details: bool,
) -> list[str]:
    """Markdown tables, one per threshold, and the verdict against the issue's bars."""
    lines = [f"### {title}", ""]
    verdicts = []
    for t, per in results.items():
        lines += [
            f"Threshold {t:g} px.",
            "",
            "| method | failure rate | median RMS px | mean RMS of successes px "
            "| median ms | time / USAC_MAGSAC |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        peer_time = np.asarray(per[PEER]["time"])
        stats = {}
        for name, r in per.items():
            err = np.asarray(r["err"])
            ok = err <= fail_px
            fail = 1.0 - ok.mean()
            med = float(np.median(err))
            mean_ok = float(err[ok].mean()) if ok.any() else float("nan")
            tm = np.asarray(r["time"])
            ratio = float(np.median(tm / peer_time))
            stats[name] = (fail, med, ratio)
            lines.append(
                f"| {name} | {fail:.3f} | {med:.2f} | {mean_ok:.2f} | "
                f"{1000 * np.median(tm):.2f} | {ratio:.2f} |"
            )
        lines.append("")
        fail, med, ratio = stats[SCGP]
        best_usac = min(stats[p][0] for p in USAC_PEERS)
        ok_fail = fail <= best_usac + 1e-12
        ok_med = med <= stats[PEER][1] + 0.05
        ok_time = ratio <= 2.0
        verdicts.append(
            f"- {title} at {t:g} px: failure {fail:.3f} vs best USAC {best_usac:.3f} "
            f"({'ok' if ok_fail else 'NOT MET'}); median {med:.2f} vs MAGSAC "
            f"{stats[PEER][1]:.2f} + 0.05 ({'ok' if ok_med else 'NOT MET'}); "
            f"time {ratio:.2f}x ({'ok' if ok_time else 'NOT MET'})"
        )
        if ESTIMATOR in per:
            est_ratio = float(np.median(np.asarray(per[ESTIMATOR]["time"])
                                        / np.asarray(per[SCGP]["time"])))
            same = np.mean(np.isclose(per[ESTIMATOR]["err"], per[SCGP]["err"],
                                      rtol=1e-9, atol=1e-9))
            verdicts.append(
                f"- {title} at {t:g} px: {ESTIMATOR} time / find_homography {est_ratio:.2f}x "
                f"({'ok' if est_ratio <= 1.5 else 'NOT MET'}), the same error on "
                f"{same:.3f} of the problems"
            )
        if details:
            lines += _details(per, fail_px)
    return lines + ["Bars:", ""] + verdicts + [""]


def _details(per: dict[str, dict[str, list]], fail_px: float) -> list[str]:
    """Per-pair median errors of scgp_robust and USAC_MAGSAC."""
    out = [
        "| pair | scgp_robust median (fails) | USAC_MAGSAC median (fails) |",
        "| --- | --- | --- |",
    ]
    names = per[SCGP]["pair"]
    for pair in dict.fromkeys(names):
        cells = []
        for m in (SCGP, PEER):
            e = np.array([x for x, p in zip(per[m]["err"], names, strict=True) if p == pair])
            cells.append(f"{np.median(e):.2f} ({int(np.sum(e > fail_px))})")
        out.append(f"| {pair} | {cells[0]} | {cells[1]} |")
    return out + [""]


def main(argv: list[str] | None = None) -> None:
    """Run both sets and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("data", nargs="?", default=str(DEFAULT_DATA), help="real-pairs folder")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0,
                        help="seeds first-seed .. first-seed + seeds - 1 (the issue's: 0)")
    parser.add_argument("--repeat", type=int, default=3, help="timed calls per problem")
    parser.add_argument("--quick", action="store_true", help="2 seeds, 1 timed call")
    parser.add_argument("--details", action="store_true", help="per-pair errors")
    parser.add_argument("--only", choices=("homogr", "kusvod2"), help="run one set")
    args = parser.parse_args(argv)
    seeds, repeat = (2, 1) if args.quick else (args.seeds, args.repeat)
    data = Path(args.data)
    cv2.setNumThreads(1)
    first = args.first_seed
    print(f"load average {os.getloadavg()[0]:.1f}; seeds {first}..{first + seeds - 1};"
          f" repeat {repeat}")
    out: list[str] = []
    sets = {
        "homogr": ("homogr (homography)", homography_methods, H_THRESHOLDS, homography_error,
                   H_FAIL_PX),
        "kusvod2": ("kusvod2 (fundamental)", fundamental_methods, F_THRESHOLDS,
                    fundamental_error, F_FAIL_PX),
    }
    with threadpool_limits(1):
        for name, (title, methods, thresholds, error, fail_px) in sets.items():
            if args.only in (None, name):
                res = run_set(load_set(data / name), methods(), thresholds, error, seeds, repeat,
                              first)
                out += summarize(title, res, fail_px, args.details)
    print("\n".join(out))


if __name__ == "__main__":
    main()
