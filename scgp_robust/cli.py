"""The ``scgp-robust`` command-line tool.

Subcommands::

    scgp-robust demo [--out DIR] [--quick]           # built-in data, no arguments needed
    scgp-robust homography IMG1 IMG2 [--threshold PX] [--out match.png]
    scgp-robust homography MATCHES.npz|MATCHES.csv [--threshold PX]
    scgp-robust fundamental IMG1 IMG2 [--threshold PX] [--out match.png]
    scgp-robust essential IMG1 IMG2 --camera K.yaml [--threshold PX] [--out match.png]
    scgp-robust plane CLOUD [--planes K] [--out labelled.ply]
    scgp-robust register SRC DST [--voxel V] [--out aligned.ply]
    scgp-robust register MATCHES.npz|MATCHES.csv [--threshold D]
    scgp-robust batch PAIRS.csv --task homography|fundamental|plane|register
                      [--n-jobs N] [--backend loky|threading|sequential|dask|ray]
                      [--out FILE [--resume]] [--ordered] [--save-masks DIR]

Every subcommand takes ``--seed`` (default 0) and ``--json``. Exit codes:

* 0: a model was found (printed on stdout).
* 1: a one-line message on stderr (no traceback): an unreadable input file,
  a missing optional dependency, or an output (``--out``,
  ``--save-matrix``) that could not be written. In the last case the result
  has been computed and printed first. ``batch``: some problem's status is
  ``"error"``, or the batch stopped (a broken backend, an unwritable mask).
* 2: bad usage (argparse's message), including an output file name whose
  extension names no format the command writes; checked before computing.
* 3: no reliable model: the input admits none, or (homography,
  fundamental) the estimated model is no better than chance: it keeps no
  more than twice as many matches as the same estimator keeps on the same
  matches with their pairing shuffled, or the spectral ambiguity is at
  least 0.95 (two equally good answers) while the model holds less than
  half the matches. ``--json`` then prints an object
  with ``"status": "no_model"`` and the reason.
* 130: interrupted (Ctrl-C); ``batch --resume`` continues.
* 141: stdout was closed early (``scgp-robust batch ... | head``): the
  command stops quietly, as Unix tools killed by SIGPIPE do.

Correspondence files
--------------------
Matches a user already has (their own features, another matcher, a learned
one) go in instead of images or clouds: ``homography`` / ``fundamental`` /
``register`` take one file in place of the two, and so does a ``batch``
row. A ``.npz`` holds arrays ``src`` and ``dst`` of shape (N, 2), or (N, 3)
for ``register``, and optionally ``scores`` (N,), higher is better, which
guides the sampling (``numpy.savez(path, src=..., dst=..., scores=...)``;
read without pickles). A ``.csv`` has one match per line,
``x1,y1,x2,y2[,score]`` (``x1,y1,z1,x2,y2,z2`` for ``register``), with an
optional header naming those columns in any order. ``register`` ignores
scores (its consistency is pairwise) and defaults ``--threshold`` to 3 % of
the target points' bounding-box diagonal.

Running ``batch`` on a cluster
------------------------------
``batch`` runs its problems with `scgp_robust.batch`, on joblib's
backends, so the same command scales from a laptop to a cluster:

* ``--backend loky`` (default) or ``threading``: local processes / threads,
  ``--n-jobs`` of them (default: all cores); ``sequential`` runs in the
  calling process.
* ``--backend dask``: ``pip install 'scgp_robust[dask]'``; the command
  opens ``dask.distributed.Client(ADDRESS)`` for ``--scheduler ADDRESS``
  (e.g. ``tcp://10.0.0.5:8786``, the scheduler of ``dask scheduler`` /
  ``dask worker`` or of dask-jobqueue), or starts a local cluster of
  ``--n-jobs`` single-thread worker processes, and submits the problems as
  Dask futures (joblib's Dask backend waits forever once a worker dies).
* ``--backend ray``: ``pip install 'scgp_robust[ray]'``; the command calls
  ``ray.init(address=ADDRESS)`` (``--scheduler auto`` joins a running
  ``ray start`` cluster; without it, a local instance of ``--n-jobs``
  CPUs) and ``ray.util.joblib.register_ray()``, then runs inside
  ``joblib.parallel_config(backend="ray")``. Its joblib backend returns
  no generator, so results arrive in waves of twice the workers.

Dask and Ray are imported only when asked for; without them the command
exits with a one-line message naming the package to install. The input
files must be readable at the same paths on every worker (a shared file
system); relative paths are made absolute before dispatch. Results are
identical whatever the backend, ``--n-jobs`` and the order of completion:
problem ``i`` is always seeded with ``--seed + i`` and runs with
``--threads`` threads (default 1) for BLAS, OpenMP, OpenCV and the pairwise
pool.

Failures and resuming
---------------------
Any exception in a problem is that row's ``"error"``. A worker that dies
(``kill -9``, a segmentation fault, the out-of-memory killer) takes down
the problems it and its pool were running; those are run again, one at a
time, each alone, so that only a problem whose worker dies again (``1 +
--retries`` times) is reported, and the rest of the batch goes on; ten
such in a row stop the batch (a broken backend). With ``--n-jobs 1`` or
the in-process backends a hard crash ends the batch itself.

``--resume`` appends to ``--out`` the rows it lacks, whatever the status
of those it has (delete a row's line to run it again); the file must come
from the same list and task (each row's inputs and task are checked; the
other options are not recorded, so give the same ones). Lines are written
whole; an incomplete last line, which a kill in the middle of a write
leaves, is removed, and no complete line is ever rewritten. What is
guaranteed: with ``--no-timing`` each line depends only on its row and the
options, so an interrupted run (``kill -9`` included) resumed, as often as
needed, ends with exactly the lines of an uninterrupted run, each row
once, in completion order; with ``--ordered`` in every run, the same
bytes. Without ``--no-timing`` the same holds except for the ``time_s``
values.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._validation import NoModelFoundError
from .batch import BACKENDS
from .io import (
    CORRESPONDENCE_SUFFIXES,
    POINT_CLOUD_SUFFIXES,
    LoadError,
    check_point_cloud_suffix,
    load_correspondences,
    load_image,
    load_point_cloud,
    save_point_cloud,
)

__all__ = [
    "main", "build_parser", "solve", "NoReliableModel", "TASKS", "EXIT_OK", "EXIT_ERROR",
    "EXIT_USAGE", "EXIT_NO_MODEL", "IMAGE_SUFFIXES", "MATRIX_SUFFIXES", "PICTURE_SUFFIXES",
]

PROG = "scgp-robust"
#: Problems the ``batch`` subcommand (and `solve`) knows.
TASKS = ("homography", "fundamental", "plane", "register")
#: Exit codes (see the module docstring).
EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_NO_MODEL = 0, 1, 2, 3
EXIT_BROKEN_PIPE = 141
#: Files ``batch FOLDER`` takes as images for the homography and fundamental tasks.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp", ".pgm", ".ppm")
#: ``--save-matrix`` formats: numpy binary, text (numpy.loadtxt), cv2.FileStorage YAML.
MATRIX_SUFFIXES = (".npy", ".txt", ".yml", ".yaml")
#: ``--out`` picture formats of the image commands (matplotlib's savefig).
PICTURE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg")
#: Quality verdict: a model must keep more than this many times the matches
#: the same estimator keeps on shuffled (meaningless) pairs ...
CHANCE_FACTOR = 2.0
#: ... and its spectral ambiguity (second / first singular value) must be below this.
MAX_AMBIGUITY = 0.95
# Shuffles of the matches that measure the chance level of the consensus.
_N_SHUFFLES = 5
# cv2.RANSAC == cv2.FM_RANSAC == 8 and cv2.USAC_DEFAULT == 32: the numbers
# keep correspondence files free of an OpenCV import. F takes USAC_DEFAULT
# because cv2's FM_RANSAC is least median of squares below 15 matches,
# which would ignore --threshold.
_ROBUST = 8
_USAC_DEFAULT = 32
# Default inlier thresholds of the match tasks, in pixels.
_DEFAULT_THRESHOLD = {"homography": 3.0, "fundamental": 1.0}
# Default registration distance of correspondence files, as a fraction of the
# target points' bounding-box diagonal: what the cloud command's default
# (1.5 voxels of 2 %) amounts to.
_REGISTER_FRACTION = 0.03


class CLIError(Exception):
    """An expected failure: reported as one line on stderr, exit code 1."""


class NoReliableModel(NoModelFoundError):
    """A model was estimated but the evidence for it is too weak (exit code 3).

    Parameters
    ----------
    message : str
    result : dict
        The JSON result of the problem (candidate matrix and ``quality``).
    """

    def __init__(self, message: str, result: dict) -> None:
        super().__init__(message)
        self.result = result


class OutputError(Exception):
    """An output file could not be written after the result was printed (exit code 1)."""


def _missing(package: str, extra: str) -> CLIError:
    return CLIError(f"this command needs {package}: pip install 'scgp_robust[{extra}]'")


# --------------------------------------------------------------------------- problems


def _sift(img1: np.ndarray, img2: np.ndarray, ratio: float, n_features: int):
    try:
        import cv2  # noqa: F401 - only to report a missing OpenCV clearly
    except ImportError:
        raise _missing("OpenCV", "opencv") from None
    from .demo import sift_matches

    return sift_matches(img1, img2, ratio=ratio, n_features=n_features)


def _chance_inliers(
    fn: Any, method: int, p1: np.ndarray, p2: np.ndarray, scores: np.ndarray, thr: float,
    seed: int,
) -> int:
    """Most matches the estimator keeps when the pairing is shuffled (no true model).

    Shuffling the second image's points keeps both images' keypoint
    distributions and the match scores but destroys every correspondence, so
    what the estimator keeps then is what it keeps by chance.
    """
    rng = np.random.default_rng(seed)
    best = 0
    for k in range(_N_SHUFFLES):
        perm = rng.permutation(len(p2))
        _, mask = fn(p1, p2[perm], method, thr, scores=scores, random_state=seed + k)
        best = max(best, int(np.count_nonzero(mask)))
    return best


def _ambiguity(kind: str, p1: np.ndarray, p2: np.ndarray, scores: np.ndarray, thr: float,
               seed: int) -> float | None:
    """SCGP's ambiguity (second / first singular value) of the matches' affinity."""
    from .estimators import SCGPEstimator

    try:
        est = SCGPEstimator(model=kind, residual_threshold=thr, refine=False, random_state=seed)
        est.fit(p1, p2, sample_scores=scores)
    except ValueError:  # NoModelFoundError, degenerate data
        return None
    amb = getattr(est, "ambiguity_", None)
    return None if amb is None or not np.isfinite(amb) else float(amb)


def _quality(inliers: int, chance: int, ambiguity: float | None, matches: int) -> dict:
    reasons = []
    if inliers <= CHANCE_FACTOR * chance:
        reasons.append(
            f"{inliers} inliers, no more than {CHANCE_FACTOR:g} x the {chance} kept by chance "
            "(same matches, pairing shuffled)"
        )
    # Two equally good answers need two disjoint supports: a model holding
    # half the matches leaves no room for a second one as large, and the
    # ambiguity of a pass over a few near-duplicate hypotheses (an easy
    # problem stops after one small round) is then noise.
    if ambiguity is not None and ambiguity >= MAX_AMBIGUITY and 2 * inliers < matches:
        reasons.append(f"ambiguity {ambiguity:.2f} >= {MAX_AMBIGUITY:g}")
    return {
        "verdict": "unreliable" if reasons else "reliable",
        "inliers": inliers,
        "chance_inliers": chance,
        "inlier_ratio_to_chance": (inliers / chance) if chance else None,
        "ambiguity": ambiguity,
        "reason": "; ".join(reasons) if reasons else None,
    }


def _image_problem(
    kind: str,
    paths: Sequence[str],
    *,
    threshold: float | None,
    seed: int,
    ratio: float = 0.9,
    n_features: int = 4000,
    keep: bool = False,
    with_points: bool = False,
    masks: bool = False,
) -> dict:
    img1, img2 = load_image(paths[0]), load_image(paths[1])
    p1, p2, scores = _sift(img1, img2, ratio, n_features)
    return _fit_matches(
        kind, paths, p1, p2, scores, threshold=threshold, seed=seed, keep=keep,
        with_points=with_points, masks=masks, images=(img1, img2),
        noun="feature matches", where="between the images",
    )


def _matches_problem(
    kind: str,
    path: str,
    *,
    threshold: float | None,
    seed: int,
    keep: bool = False,
    with_points: bool = False,
    masks: bool = False,
) -> dict:
    """A homography or fundamental matrix from a correspondence file (.npz / .csv)."""
    p1, p2, scores = load_correspondences(path, dim=2)
    return _fit_matches(
        kind, [path], p1, p2, scores, threshold=threshold, seed=seed, keep=keep,
        with_points=with_points, masks=masks, noun="matches", where=f"in {path}",
    )


def _fit_matches(
    kind: str,
    inputs: Sequence[str],
    p1: np.ndarray,
    p2: np.ndarray,
    scores: np.ndarray | None,
    *,
    threshold: float | None,
    seed: int,
    keep: bool,
    with_points: bool,
    masks: bool,
    noun: str,
    where: str,
    images: tuple | None = None,
) -> dict:
    """Fit and judge a homography / fundamental matrix on matches (images or a file).

    The result dict of the single-problem command's ``--json``; ``_arrays``
    (with ``keep``) for its pictures and matrix file, ``_masks`` (with
    ``masks``) for ``batch --save-masks``.
    """
    from .opencv import find_fundamental_mat, find_homography

    # 7 matches give up to three fundamental matrices (cv2's 7-point rule,
    # which the adapter follows): a unique F needs 8.
    need = 4 if kind == "homography" else 8
    thr = float(threshold if threshold is not None else _DEFAULT_THRESHOLD[kind])
    if len(p1) < need:
        raise NoModelFoundError(f"only {len(p1)} {noun} {where}; a {kind} needs at least {need}")
    fn = find_homography if kind == "homography" else find_fundamental_mat
    method = _ROBUST if kind == "homography" else _USAC_DEFAULT
    t0 = time.perf_counter()
    M, mask = fn(p1, p2, method, thr, scores=scores, random_state=seed)
    elapsed = time.perf_counter() - t0
    if M is None:
        raise NoModelFoundError(f"no {kind} found among {len(p1)} {noun}")
    mask = mask.ravel().astype(bool)
    inliers = int(mask.sum())
    quality = _quality(
        inliers, _chance_inliers(fn, method, p1, p2, scores, thr, seed),
        _ambiguity(kind, p1, p2, scores, thr, seed), len(p1),
    )
    out: dict[str, Any] = {
        "task": kind,
        "inputs": [str(p) for p in inputs],
        "status": "ok",
        "matrix": np.asarray(M).tolist(),
        "matches": int(len(p1)),
        "inliers": inliers,
        "inlier_indices": np.flatnonzero(mask).tolist(),
        "threshold": thr,
        "quality": quality,
        "time_s": elapsed,
    }
    if with_points:
        out["points1"] = p1.tolist()
        out["points2"] = p2.tolist()
        out["match_scores"] = None if scores is None else np.asarray(scores).tolist()
    if keep:
        img1, img2 = images if images is not None else (None, None)
        out["_arrays"] = (img1, img2, p1, p2, mask, np.asarray(M, dtype=np.float64))
    if masks:
        out["_masks"] = {"mask": mask, "src": np.asarray(p1, dtype=np.float64),
                         "dst": np.asarray(p2, dtype=np.float64),
                         "matrix": np.asarray(M, dtype=np.float64)}
    if quality["verdict"] != "reliable":
        out["status"] = "no_model"
        raise NoReliableModel(f"no reliable {kind}: {quality['reason']}", out)
    return out


def _auto_scale(points: np.ndarray, fraction: float) -> float:
    diag = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    if not diag > 0:
        raise NoModelFoundError("all points of the cloud coincide; no model can be fitted")
    return fraction * diag


def _plane_problem(
    paths: Sequence[str], *, threshold: float | None, seed: int, planes: int = 1,
    keep: bool = False, masks: bool = False,
) -> dict:
    from .open3d import segment_planes

    points, attrs = load_point_cloud(paths[0], return_attributes=True)
    if len(points) < 3:
        raise NoModelFoundError(f"the cloud has {len(points)} point(s); a plane needs 3")
    thr = float(threshold) if threshold is not None else _auto_scale(points, 0.005)
    t0 = time.perf_counter()
    found = segment_planes(points, thr, max_planes=planes, min_inliers=3, seed=seed)
    elapsed = time.perf_counter() - t0
    if not found:
        raise NoModelFoundError("no plane with at least 3 inliers was found")
    labels = np.full(len(points), -1, dtype=np.int64)
    for k, (_model, idx) in enumerate(found):
        labels[np.asarray(idx, dtype=np.int64)] = k
    out = {
        "task": "plane",
        "inputs": [str(paths[0])],
        "status": "ok",
        "points": int(len(points)),
        "threshold": thr,
        "planes": [
            {"model": [float(v) for v in model], "inliers": len(idx)} for model, idx in found
        ],
        "inliers": int(sum(len(idx) for _, idx in found)),
        "time_s": elapsed,
    }
    if keep:
        out["_arrays"] = (points, attrs, labels)
    if masks:
        out["_masks"] = {"mask": labels >= 0, "labels": labels}
    return out


def _register_problem(
    paths: Sequence[str], *, voxel: float | None, seed: int, threshold: float | None = None,
    keep: bool = False, memory_budget: int | None = None,
) -> dict:
    try:
        import open3d as o3d
    except ImportError:
        raise _missing("Open3D", "open3d") from None
    from .demo import fpfh
    from .open3d import registration_based_on_feature_matching

    src_pts, src_attrs = load_point_cloud(paths[0], return_attributes=True)
    dst_pts = load_point_cloud(paths[1])
    v = float(voxel) if voxel is not None else _auto_scale(dst_pts, 0.02)
    dist = float(threshold) if threshold is not None else 1.5 * v
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_pts)).voxel_down_sample(v)
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst_pts)).voxel_down_sample(v)
    if len(src.points) < 3 or len(dst.points) < 3:
        raise NoModelFoundError(
            f"after voxel down-sampling ({v:g}) only {len(src.points)} / {len(dst.points)} "
            "points are left; use a smaller --voxel"
        )
    f_src, f_dst = fpfh(src, v), fpfh(dst, v)
    t0 = time.perf_counter()
    res = registration_based_on_feature_matching(
        src, dst, f_src, f_dst, True, dist, seed=seed, result_correspondences="nearest",
        **_budget(memory_budget),
    )
    elapsed = time.perf_counter() - t0
    T = np.asarray(res.transformation)
    if res.fitness <= 0:
        raise NoModelFoundError("no rigid motion is consistent with the FPFH feature matches")
    out = {
        "task": "register",
        "inputs": [str(p) for p in paths],
        "status": "ok",
        "transformation": T.tolist(),
        "fitness": float(res.fitness),
        "inlier_rmse": float(res.inlier_rmse),
        "inliers": int(len(res.correspondence_set)),
        "voxel": v,
        "max_correspondence_distance": dist,
        "time_s": elapsed,
    }
    if keep:
        out["_arrays"] = (src_pts, src_attrs, T)
    return out


def _budget(memory_budget: int | None) -> dict:
    """``--memory-budget`` as keyword arguments of the registration (none: its default)."""
    return {} if memory_budget is None else {"memory_budget": int(memory_budget)}


def _register_matches_problem(
    path: str, *, threshold: float | None, seed: int, keep: bool = False, masks: bool = False,
    memory_budget: int | None = None,
) -> dict:
    """A rigid motion from a file of 3-D correspondences (.npz / .csv)."""
    from .registration import register_correspondences

    P, Q, _scores = load_correspondences(path, dim=3)  # no scores: the affinity is pairwise
    if len(P) < 3:
        raise NoModelFoundError(f"only {len(P)} matches in {path}; a rigid motion needs 3")
    thr = float(threshold) if threshold is not None else _auto_scale(Q, _REGISTER_FRACTION)
    t0 = time.perf_counter()
    res = register_correspondences(P, Q, max_correspondence_distance=thr, random_state=seed,
                                   **_budget(memory_budget))
    elapsed = time.perf_counter() - t0
    T = np.asarray(res.transformation, dtype=np.float64)
    out: dict[str, Any] = {
        "task": "register",
        "inputs": [str(path)],
        "status": "ok",
        "transformation": T.tolist(),
        "fitness": float(res.fitness),
        "inlier_rmse": float(res.inlier_rmse),
        "matches": int(len(P)),
        "inliers": int(np.count_nonzero(res.inlier_mask)),
        "inlier_indices": np.flatnonzero(res.inlier_mask).tolist(),
        "max_correspondence_distance": thr,
        "ambiguity": float(res.ambiguity),
        "time_s": elapsed,
    }
    if keep:
        out["_arrays"] = (P, Q, T)
    if masks:
        out["_masks"] = {"mask": np.asarray(res.inlier_mask, dtype=bool), "src": P, "dst": Q,
                         "transformation": T}
    return out


def _is_correspondence_file(path: str) -> bool:
    return Path(path).suffix.lower() in CORRESPONDENCE_SUFFIXES


def solve(task: str, paths: Sequence[str], *, seed: int = 0, **options: Any) -> dict:
    """Solve one problem of ``task`` on files: what ``batch`` runs for each CSV row.

    Parameters
    ----------
    task : {"homography", "fundamental", "plane", "register"}
    paths : sequence of str
        Two images (homography, fundamental), one cloud (plane), two clouds
        (register), or, for homography, fundamental and register, one
        correspondence file (``.npz`` with ``src``, ``dst`` and optionally
        ``scores``, or ``.csv``; see `scgp_robust.io.load_correspondences`).
    seed : int
    **options
        ``threshold``; ``planes`` (plane); ``voxel`` (register of clouds);
        ``memory_budget`` (register: bytes of the pairwise affinity);
        ``masks``: add ``_masks``, the arrays ``batch --save-masks`` writes.

    Returns
    -------
    dict
        JSON-serialisable result (matrix or planes, inlier counts, timing),
        and ``_masks`` (arrays) when asked for.

    Raises
    ------
    LoadError
        An input file cannot be read.
    NoModelFoundError
        No model; its subclass `NoReliableModel` (homography, fundamental)
        carries the candidate's result, with ``quality``, in ``.result``.
    CLIError
        A missing optional dependency.
    """
    masks = bool(options.get("masks"))
    if task in ("homography", "fundamental", "register") and len(paths) == 1:
        if not _is_correspondence_file(paths[0]):
            raise LoadError(f"{paths[0]}: --task {task} takes two files, or one correspondence "
                            f"file ({', '.join(CORRESPONDENCE_SUFFIXES)})")
        if task == "register":
            return _register_matches_problem(
                paths[0], threshold=options.get("threshold"), seed=seed, masks=masks,
                memory_budget=options.get("memory_budget"),
            )
        return _matches_problem(
            task, paths[0], threshold=options.get("threshold"), seed=seed, masks=masks
        )
    if task in ("homography", "fundamental"):
        return _image_problem(
            task, paths, threshold=options.get("threshold"), seed=seed, masks=masks
        )
    if task == "plane":
        return _plane_problem(
            paths, threshold=options.get("threshold"), seed=seed,
            planes=int(options.get("planes") or 1), masks=masks,
        )
    if task == "register":
        # No masks: its FPFH matches are internal, on voxel-down-sampled clouds.
        return _register_problem(
            paths, voxel=options.get("voxel"), threshold=options.get("threshold"), seed=seed,
            memory_budget=options.get("memory_budget"),
        )
    raise ValueError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")


def _batch_item(index: int, task: str, paths: list[str], seed: int, options: dict,
                masks: bool = False) -> dict:
    """One batch problem; never raises, so one bad row does not stop the batch."""
    head = {"index": index, "inputs": paths}
    try:
        result = solve(task, paths, seed=seed, masks=masks, **options)
    except NoReliableModel as exc:
        result = {k: v for k, v in exc.result.items() if k not in ("inputs", "_arrays")}
        return {**head, **result, "status": "no_model", "error": _one_line(exc)}
    except NoModelFoundError as exc:
        return {**head, "task": task, "status": "no_model", "error": _one_line(exc)}
    except (LoadError, CLIError, ValueError, ImportError) as exc:
        return {**head, "status": "error", "error": _one_line(exc)}
    except (KeyboardInterrupt, GeneratorExit):
        raise
    except BaseException as exc:  # a bug on one problem must not lose the thousands of others
        return {**head, "status": "error",
                "error": f"internal error: {type(exc).__name__}: {_one_line(exc)}"}
    result.pop("inputs", None)
    return {**head, "status": "ok", **result}


# --------------------------------------------------------------------------- output helpers


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _emit_json(obj: Any) -> None:
    print(json.dumps(obj, default=_json_default))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def _fmt_matrix(M: Any) -> str:
    return "\n".join("  [" + "  ".join(f"{v: .6g}" for v in row) + "]" for row in np.asarray(M))


# --------------------------------------------------------------------------- commands


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import format_summary, run_demo

    tasks = args.tasks.split(",") if args.tasks else None
    results = run_demo(
        args.out, quick=args.quick, seed=args.seed, tasks=tasks,
        progress=not args.no_progress and not args.json,
    )
    if args.json:
        summary = json.loads((Path(args.out) / "summary.json").read_text())
        summary["out"] = str(args.out)
        _emit_json(summary)
    else:
        print(format_summary(results))
        pictures = [f for r in results for f in r.figures]
        print(f"\n{len(pictures)} pictures and summary.json written to {args.out}/")
        for r in results:
            if r.status == "failed":
                print(f"failed: {r.task}: {r.note}", file=sys.stderr)
    return 1 if any(r.status == "failed" for r in results) else 0


def _check_writable(path: Path) -> None:
    """Raise the OSError that writing ``path`` would raise, with a clear cause."""
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; give a file name")
    parent = path.parent
    if not parent.is_dir():
        raise FileNotFoundError(f"folder {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise PermissionError(f"no permission to write in {parent}; choose another folder")


def _write_outputs(outputs: list[tuple[str, str, Any]]) -> list[str]:
    """Write each ``(what, path, writer)``; return one message per failure (never raise)."""
    errors = []
    for what, path, writer in outputs:
        target = Path(path)
        try:
            _check_writable(target)
            writer(target)
        except ImportError as exc:
            name = (getattr(exc, "name", None) or "matplotlib").split(".")[0]
            errors.append(f"cannot write {what} {path}: it needs {name}: "
                          "pip install 'scgp_robust[demo]'")
        except OSError as exc:
            detail = exc.strerror if exc.filename and exc.strerror else _one_line(exc)
            errors.append(f"cannot write {what} {path}: {detail}")
        except Exception as exc:  # cv2.error from FileStorage, matplotlib's ValueError
            errors.append(f"cannot write {what} {path}: {_one_line(exc)}")
    return errors


def _save_matrix(path: Path, M: np.ndarray, name: str) -> None:
    """Write a matrix as .npy (numpy.load), .txt (numpy.loadtxt) or cv2.FileStorage YAML."""
    suffix = path.suffix.lower()
    if suffix == ".npy":
        with open(path, "wb") as fh:  # np.save would append .npy to another name
            np.save(fh, M)
    elif suffix == ".txt":
        np.savetxt(path, M, fmt="%.17g")  # every float64 bit survives the text
    else:
        import cv2

        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise OSError(f"cv2.FileStorage cannot open {path}")
        try:
            fs.write(name, M)
        finally:
            fs.release()


def _report(res: dict, errors: list[str], status: int, message: str | None = None) -> int:
    """Exit code after the result was printed: write errors (1) outrank no-model (3)."""
    if errors:
        print(f"{PROG}: error: " + "; ".join(errors), file=sys.stderr)
        return EXIT_ERROR
    if message:
        print(f"{PROG}: {message}", file=sys.stderr)
    return status


def cmd_images(args: argparse.Namespace) -> int:
    kind = args.command
    status, message = EXIT_OK, None
    try:
        if args.img2 is None:  # a correspondence file (checked by _check_args)
            res = _matches_problem(
                kind, args.img1, threshold=args.threshold, seed=args.seed,
                keep=bool(args.save_matrix), with_points=args.points,
            )
        else:
            res = _image_problem(
                kind, [args.img1, args.img2], threshold=args.threshold, seed=args.seed,
                ratio=args.ratio, keep=bool(args.out or args.save_matrix),
                with_points=args.points,
            )
    except NoReliableModel as exc:
        res, status, message = exc.result, EXIT_NO_MODEL, _one_line(exc)
    arrays = res.pop("_arrays", None)
    name = "H" if kind == "homography" else "F"
    outputs = []
    if args.out is not None:
        from .demo import plot_matches

        img1, img2, p1, p2, mask, _M = arrays
        verdict = "" if status == EXIT_OK else " (NOT RELIABLE)"
        outputs.append(("picture", args.out, lambda path: plot_matches(
            img1, img2, p1, p2, mask, path,
            title=f"{kind} by SCGP{verdict}: {res['inliers']} of {res['matches']} matches are "
            f"inliers (threshold {res['threshold']:g} px)",
            seed=args.seed,
        )))
        res["picture"] = str(args.out)
    if args.save_matrix is not None and status == EXIT_OK:
        # An unreliable matrix is printed, but not saved where a pipeline would use it.
        outputs.append(("matrix", args.save_matrix,
                        lambda path: _save_matrix(path, arrays[5], name)))
        res["matrix_file"] = str(args.save_matrix)
    errors = _write_outputs(outputs)
    if args.json:
        if errors:
            res["output_errors"] = errors
        _emit_json(res)
    else:
        q = res["quality"]
        print(f"{name} =\n{_fmt_matrix(res['matrix'])}")
        print(f"inliers: {res['inliers']} of {res['matches']} matches "
              f"(threshold {res['threshold']:g} px, {1000 * res['time_s']:.0f} ms)")
        amb = "n/a" if q["ambiguity"] is None else f"{q['ambiguity']:.2f}"
        print(f"quality: {q['verdict']} ({q['chance_inliers']} matches kept by chance, "
              f"ambiguity {amb})")
        for what, path, _ in outputs:
            if not any(e.startswith(f"cannot write {what} {path}:") for e in errors):
                print(f"{what}: {path}")
    return _report(res, errors, status, message)


def _attributes_for_output(attrs: dict) -> dict:
    colors = attrs.get("colors")
    normals = attrs.get("normals")
    rest = {k: v for k, v in attrs.items() if k not in ("colors", "normals")}
    return {"colors": colors, "normals": normals, "attributes": rest}


def cmd_plane(args: argparse.Namespace) -> int:
    res = _plane_problem(
        [args.cloud], threshold=args.threshold, seed=args.seed, planes=args.planes,
        keep=args.out is not None,
    )
    arrays = res.pop("_arrays", None)
    outputs = []
    if args.out is not None:
        points, attrs, labels = arrays
        kw = _attributes_for_output(attrs)
        kw["attributes"].pop("label", None)  # the new labels replace an input's
        outputs.append(("labelled cloud", args.out,
                        lambda path: save_point_cloud(path, points, labels=labels, **kw)))
        res["output"] = str(args.out)
    errors = _write_outputs(outputs)
    if args.json:
        if errors:
            res["output_errors"] = errors
        _emit_json(res)
    else:
        print(f"{res['points']} points, threshold {res['threshold']:.4g}")
        for k, plane in enumerate(res["planes"]):
            a, b, c, d = plane["model"]
            print(f"plane {k}: {a:+.5f} x {b:+.5f} y {c:+.5f} z {d:+.5f} = 0, "
                  f"{plane['inliers']} inliers")
        if args.out is not None and not errors:
            print(f"labelled cloud (property 'label': plane index, -1 for none): {args.out}")
    return _report(res, errors, EXIT_OK)


def transform_attributes(points: np.ndarray, attrs: dict, T: np.ndarray) -> tuple:
    """Apply the rigid motion ``T`` (4 x 4) to points and normals; copy the rest.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    attrs : dict
        As returned by ``load_point_cloud(..., return_attributes=True)``.
    T : ndarray of shape (4, 4)

    Returns
    -------
    points : ndarray of shape (N, 3)
    attrs : dict
        ``normals`` rotated (a rigid motion keeps them unit and normal);
        colours and scalar attributes unchanged.
    """
    R, t = T[:3, :3], T[:3, 3]
    out = dict(attrs)
    if attrs.get("normals") is not None:
        out["normals"] = np.asarray(attrs["normals"], dtype=np.float64) @ R.T
    return np.asarray(points, dtype=np.float64) @ R.T + t, out


def cmd_register(args: argparse.Namespace) -> int:
    if args.dst is None:  # a correspondence file (checked by _check_args)
        res = _register_matches_problem(args.src, threshold=args.threshold, seed=args.seed,
                                        memory_budget=args.memory_budget)
        if args.json:
            _emit_json(res)
        else:
            print(f"T (source -> target) =\n{_fmt_matrix(res['transformation'])}")
            print(f"inliers: {res['inliers']} of {res['matches']} matches, inlier RMSE "
                  f"{res['inlier_rmse']:.4g} (distance {res['max_correspondence_distance']:.4g}, "
                  f"{1000 * res['time_s']:.0f} ms)")
        return EXIT_OK
    res = _register_problem(
        [args.src, args.dst], voxel=args.voxel, threshold=args.threshold, seed=args.seed,
        keep=args.out is not None, memory_budget=args.memory_budget,
    )
    arrays = res.pop("_arrays", None)
    outputs = []
    if args.out is not None:
        src_pts, attrs, T = arrays
        moved, moved_attrs = transform_attributes(src_pts, attrs, T)
        kw = _attributes_for_output(moved_attrs)
        outputs.append(("aligned cloud", args.out,
                        lambda path: save_point_cloud(path, moved, **kw)))
        res["output"] = str(args.out)
    errors = _write_outputs(outputs)
    if args.json:
        if errors:
            res["output_errors"] = errors
        _emit_json(res)
    else:
        print(f"T (source -> target) =\n{_fmt_matrix(res['transformation'])}")
        print(f"fitness {res['fitness']:.3f}, inlier RMSE {res['inlier_rmse']:.4g}, "
              f"voxel {res['voxel']:.4g}, {1000 * res['time_s']:.0f} ms")
        if args.out is not None and not errors:
            print(f"aligned source cloud (with its colours, normals, attributes): {args.out}")
    return _report(res, errors, EXIT_OK)


def _absolute(base: Path, name: str) -> str:
    """``name`` (``~`` expanded) resolved against ``base``, as an absolute path.

    Workers of a cluster run in other folders (a Dask worker in its scratch
    space), so a relative path would name another file, or none, there.
    Symbolic links are kept: the path is the one the user wrote.
    """
    return os.path.abspath(base / os.path.expanduser(name))


def _folder_problems(folder: Path, task: str, pairing: str) -> list[list[str]]:
    """The problems of a folder: every cloud (plane) or pair of files, and every .npz."""
    folder = Path(os.path.abspath(folder))
    suffixes = POINT_CLOUD_SUFFIXES if task in ("plane", "register") else IMAGE_SUFFIXES

    def listed(wanted: Sequence[str]) -> list[Path]:
        return sorted(
            (f for f in folder.iterdir()
             if f.is_file() and not f.name.startswith(".") and f.suffix.lower() in wanted),
            key=lambda f: f.name,
        )

    files = listed(suffixes)
    kind = "point clouds" if task in ("plane", "register") else "images"
    if task == "plane":
        problems = [[str(f)] for f in files]
    elif pairing == "consecutive":
        problems = [[str(a), str(b)] for a, b in zip(files[:-1], files[1:], strict=True)]
    else:
        problems = [[str(a), str(b)] for i, a in enumerate(files) for b in files[i + 1:]]
    matches = [] if task == "plane" else listed((".npz",))
    problems += [[str(f)] for f in matches]
    if not problems:
        also = "" if task == "plane" else " and no .npz correspondence files"
        raise LoadError(
            f"{folder}: the folder holds {len(files)} {kind} ({', '.join(suffixes)}){also}; "
            f"--task {task} needs at least {1 if task == 'plane' else 2}"
        )
    return problems


_HEADER_NAMES = {"img1", "img2", "src", "dst", "cloud", "image1", "image2", "source", "target",
                 "matches", "correspondences", "file", "path"}


def _read_problems(path: str, task: str, pairing: str = "all") -> list[list[str]]:
    """Rows of absolute file paths from the batch CSV (relative to its folder), or a folder's."""
    p = Path(path)
    if p.is_dir():
        return _folder_problems(p, task, pairing)
    if not p.is_file():
        raise LoadError(f"{p}: no such file")
    try:
        text = p.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError) as exc:
        raise LoadError(f"{p}: not a readable CSV file ({_one_line(exc)})") from None
    width = 1 if task == "plane" else 2
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    rows = [r for r in rows if not r[0].lstrip().startswith("#")]
    if rows and all(c.strip().lower() in _HEADER_NAMES for c in rows[0][:width] if c.strip()):
        rows = rows[1:]  # header line
    if not rows:
        raise LoadError(f"{p}: the CSV file lists no problems")
    base = Path(os.path.abspath(p.parent))
    files = "clouds" if task == "register" else "images"
    problems = []
    for lineno, r in enumerate(rows, 1):
        cells = [c.strip() for c in r[:width]]
        while len(cells) > 1 and not cells[-1]:
            cells.pop()  # "matches.npz," has one path
        if not all(cells):
            raise LoadError(f"{p}: row {lineno} has an empty path")
        if width == 2 and len(cells) == 1 and not _is_correspondence_file(cells[0]):
            raise LoadError(
                f"{p}: row {lineno} has 1 path; --task {task} needs two {files} per row, or "
                f"one correspondence file ({', '.join(CORRESPONDENCE_SUFFIXES)})"
            )
        problems.append([_absolute(base, c) for c in cells])
    return problems


def _batch_line(index: int, paths: list[str], result: dict, masks_dir: Path | None,
                timing: bool) -> dict:
    """The JSON line of one row (index and inputs first); writes its mask file first."""
    body = {k: v for k, v in result.items() if k not in ("index", "inputs", "_masks")}
    if not timing:
        body.pop("time_s", None)
    line = {"index": index, "inputs": paths, **body}
    arrays = result.get("_masks")
    if masks_dir is not None and arrays:
        target = masks_dir / f"{index:06d}.npz"
        # Written before its line, through a temporary name: a line in --out
        # means its complete mask file exists, which --resume relies on.
        part = target.with_name(target.name + ".part")
        try:
            with open(part, "wb") as fh:
                np.savez(fh, **arrays)
            os.replace(part, target)
        except OSError as exc:
            raise CLIError(f"cannot write the mask file {target}: "
                           f"{exc.strerror or _one_line(exc)}") from None
        line["mask_file"] = str(target)
    return line


def _check_resumed(done: dict[int, dict], problems: list[list[str]], out: Path,
                   source: str, task: str) -> None:
    """Refuse to resume into a results file of another batch (its options are not recorded)."""
    for index, row in sorted(done.items()):
        if row.get("task") not in (None, task):
            raise CLIError(f"--resume: row {index} of {out} is a {row['task']} result, not "
                           f"{task}; the file belongs to another batch")
        if index >= len(problems):
            raise CLIError(f"--resume: {out} has a result for row {index}, but {source} lists "
                           f"{len(problems)} problems; the file belongs to another batch")
        if row["inputs"] != problems[index]:
            raise CLIError(
                f"--resume: row {index} of {out} is for {row['inputs']}, but problem {index} "
                f"of {source} is {problems[index]}; the file belongs to another batch (or the "
                "list changed)"
            )


def _warm_modules(task: str, problems: Sequence[Sequence[str]]) -> tuple[str, ...]:
    """Modules a worker imports before limiting its threads (their native libraries)."""
    pairs = any(len(p) == 2 for p in problems)
    extra = {"homography": ("cv2",), "fundamental": ("cv2",), "register": ("open3d",)}
    return ("sklearn", *(extra.get(task, ()) if pairs else ()))


def _progress(total: int, done: int, task: str, enabled: bool) -> Any:
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=done, desc=f"batch {task}", unit="problem")


def cmd_batch(args: argparse.Namespace) -> int:
    try:
        import joblib  # noqa: F401 - the runner's base
    except ImportError:
        raise _missing("joblib", "demo") from None
    from .batch import (
        BatchError,
        Job,
        LineWriter,
        backend_session,
        describe,
        read_results,
        run_jobs,
    )

    problems = _read_problems(args.pairs, args.task, args.pairing)
    out = Path(args.out) if args.out else None
    done: dict[int, dict] = {}
    try:
        if out is not None:
            _check_writable(out)
            if args.resume:
                done = read_results(out)
                _check_resumed(done, problems, out, args.pairs, args.task)
        masks_dir = None
        if args.save_masks:
            masks_dir = Path(os.path.abspath(args.save_masks))
            masks_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(_one_line(exc)) from None
    except BatchError as exc:
        raise CLIError(_one_line(exc)) from None
    options = {"threshold": args.threshold, "planes": args.planes, "voxel": args.voxel,
               "memory_budget": args.memory_budget}
    todo = [Job(i, (i, args.task, paths, args.seed + i, options, masks_dir is not None))
            for i, paths in enumerate(problems) if i not in done]
    n_error = sum(row["status"] == "error" for row in done.values())
    if todo:
        bar = None

        def notice(exc: BaseException, n: int) -> None:
            print(f"{PROG}: a worker failed ({describe(exc, 200)}); running its {n} "
                  f"unfinished problem{'s' if n > 1 else ''} again, each alone", file=sys.stderr)

        writer = LineWriter(out, append=args.resume)
        try:
            with backend_session(args.backend, n_jobs=args.n_jobs,
                                 scheduler=args.scheduler) as session:
                bar = _progress(len(problems), len(done), args.task, not args.no_progress)
                results = run_jobs(
                    _batch_item, todo, session=session, threads=args.threads,
                    retries=args.retries, ordered=args.ordered,
                    warm=_warm_modules(args.task, [problems[j.index] for j in todo]),
                    on_worker_death=notice,
                )
                with contextlib.closing(results):  # on a broken pipe too: stops the workers
                    for index, result in results:
                        line = _batch_line(index, problems[index], result, masks_dir,
                                           not args.no_timing)
                        n_error += line["status"] == "error"
                        writer.write(json.dumps(line, default=_json_default))
                        if bar is not None:
                            bar.update(1)
        except BatchError as exc:
            raise CLIError(_one_line(exc)) from None
        finally:
            if bar is not None:
                bar.close()
            writer.close()
    elif not args.no_progress:
        print(f"{PROG}: all {len(problems)} problems are already in {out}", file=sys.stderr)
    if n_error:
        print(f"{PROG}: error: {n_error} of {len(problems)} problems failed (see their "
              "'error' field)", file=sys.stderr)
        return 1
    return 0


# --------------------------------------------------------------------------- parser


class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    pass


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="seed of the hypothesis sampling")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON on stdout")


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (v > 0 and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _int_at_least(minimum: int, what: str):
    """An argparse type: an integer >= ``minimum``, described as ``what`` in errors."""

    def check(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return v

    return check


_positive_int = _int_at_least(1, "a positive integer")
_non_negative_int = _int_at_least(0, "an integer >= 0")


def _ratio(text: str) -> float:
    v = _positive(text)
    if v > 1:
        raise argparse.ArgumentTypeError(f"expected a ratio in (0, 1], got {text!r}")
    return v


def _suffix_type(suffixes: Sequence[str], what: str):
    """An argparse type accepting a path whose extension is one of ``suffixes``."""

    def check(text: str) -> str:
        suffix = Path(text).suffix.lower()
        if suffix not in suffixes:
            raise argparse.ArgumentTypeError(
                f"cannot write {what} as {suffix or '(no extension)'!r}: the file name must end "
                f"in one of {', '.join(suffixes)}"
            )
        return text

    return check


def _cloud_out(text: str) -> str:
    try:
        check_point_cloud_suffix(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _n_jobs(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v == 0:
        raise argparse.ArgumentTypeError("--n-jobs must not be 0 (use -1 for all cores)")
    return v


_BATCH_EPILOG = """\
The CSV lists one problem per row: two paths (homography, fundamental:
IMG1,IMG2; register: SRC,DST clouds) or one correspondence file (.npz with
arrays src, dst and optionally scores; .csv with columns x1,y1,x2,y2[,score],
for register x1,y1,z1,x2,y2,z2) for those three tasks, one cloud for plane.
Relative paths are relative to the CSV file, made absolute before dispatch;
a header line (img1,img2 / src,dst / cloud / matches) and lines starting
with # are skipped.

A folder instead of a CSV: its files (not sub-folders, not hidden files)
sorted by name; images (.png .jpg .jpeg .tif .tiff .bmp .webp .pgm .ppm)
for homography and fundamental, clouds (.ply .pcd .xyz .txt .csv) for plane
and register. plane solves every cloud; the pair tasks solve every pair
(a, b) with a before b in name order, or with --pairing consecutive each
file with the next (scan_000 -> scan_001 -> ...), then each .npz file.

Output: JSON lines (one JSON object per line, https://jsonlines.org), one
per problem, written as each completes (--ordered: in input order), on
stdout or --out, whatever --json says. Each has "index" (0-based row),
"inputs" (absolute paths), "status" ("ok"; "no_model": no model or no
reliable one, with "error" saying why; "error": an unreadable file, an
internal error, or a worker that died also when the problem ran alone,
with "error"), for "ok" the fields of the single-problem command's --json
output, and with --save-masks "mask_file". Exit code 1 if some problem has
status "error", else 0 (also when some have no model); 141 when the reader
closes the pipe early (| head), without a traceback; 130 on Ctrl-C.

--save-masks DIR writes DIR/NNNNNN.npz for row NNNNNN, before its line:
"mask" (bool, one per match or point); for matches "src", "dst" and
"matrix" or "transformation"; for plane "labels" (plane index, -1 none).
Registration of two clouds has none (its FPFH matches are internal).

--resume appends to --out the rows it lacks (whatever the status of those
it has: delete a line to run its row again), after checking the file is
this list's and task's (give the same options: they are not recorded);
an incomplete last line (a kill in mid-write) is removed,
complete lines are never rewritten. With --no-timing a resumed run ends
with exactly the lines of an uninterrupted one, each row once; with
--ordered in every run, the same bytes.

Failures: any exception in a problem is its row's error. A dead worker
(kill -9, segfault, out-of-memory killer) takes down the problems it was
running: they are run again alone, one at a time, and only one whose worker
dies again (1 + --retries times) is reported; the batch goes on. Ten in a
row stop it (exit 1; fix the backend, then --resume). --n-jobs 1 and the
in-process backends (sequential, threading) cannot survive a hard crash.

Parallel and distributed runs:
  --backend loky|threading|sequential   local, --n-jobs workers (all cores)
  --backend dask [--scheduler tcp://HOST:8786]
        dask.distributed.Client(ADDRESS), or a local cluster of --n-jobs
        single-thread workers; the problems go as Dask futures (joblib's
        Dask backend hangs when a worker dies); pip install 'scgp_robust[dask]'
  --backend ray [--scheduler auto|ray://HOST:10001]
        ray.init(address=ADDRESS) (a local instance of --n-jobs CPUs
        without it), ray.util.joblib.register_ray() and
        joblib.parallel_config(backend="ray"); results in waves of twice
        the workers (no generator there); pip install 'scgp_robust[ray]'
Workers must see the files at the same paths. Problem i is seeded with
--seed + i and runs --threads threads, so results do not depend on the
backend, --n-jobs or the order of completion.

examples:
  scgp-robust batch pairs.csv --task homography --n-jobs 4 > results.jsonl
  scgp-robust batch matches/ --task homography --save-masks masks --out h.jsonl
  scgp-robust batch clouds.csv --task plane --planes 3 --out planes.jsonl --resume
  scgp-robust batch pairs.csv --task fundamental --backend dask --scheduler tcp://10.0.0.5:8786
  scgp-robust batch pairs.csv --task homography --backend ray --scheduler auto
"""


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``scgp-robust`` (exposed for documentation tools).

    Returns
    -------
    argparse.ArgumentParser
    """
    from . import __version__

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Robust model fitting with Single-Cluster Spectral Graph Partitioning "
        "(SCGP, Olson et al. RSS 2005): a replacement for RANSAC.",
        epilog="examples:\n  scgp-robust demo --out demo_out\n"
        "  scgp-robust homography a.jpg b.jpg --out matches.png\n"
        "  scgp-robust plane scan.ply --planes 3 --out labelled.ply\n"
        "run 'scgp-robust COMMAND --help' for the options of a command.",
        formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "demo", help="run SCGP against RANSAC/MAGSAC/Open3D on built-in data",
        description="Line fitting, homography, fundamental matrix, plane segmentation, "
        "registration and the paper's two applications on built-in data (nothing is "
        "downloaded). Prints a summary table, writes PNG pictures and summary.json.",
        epilog="examples:\n  scgp-robust demo\n  scgp-robust demo --out results --quick\n"
        "  scgp-robust demo --tasks line,homography --json",
        formatter_class=_Formatter,
    )
    p.add_argument("--out", default="demo_out", help="output folder")
    p.add_argument("--quick", action="store_true", help="smaller problems (about 15 s)")
    p.add_argument("--tasks", help="comma-separated subset: line,homography,fundamental,"
                   "plane,registration,range SLAM,data association")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _common(p)
    p.set_defaults(func=cmd_demo)

    for kind, thr, desc in (
        ("homography", 3.0, "Homography between two images of a plane (or a rotating camera)"),
        ("fundamental", 1.0, "Fundamental matrix of two views of a scene"),
    ):
        p = sub.add_parser(
            kind, help=f"{kind} between two images (SIFT matches + SCGP)",
            description=f"{desc}: SIFT features (OpenCV), Lowe's ratio test, then SCGP. "
            "Prints the matrix and the inlier count.",
            epilog=f"examples:\n  scgp-robust {kind} left.png right.png\n"
            f"  scgp-robust {kind} a.jpg b.jpg --threshold {thr * 2:g} --out matches.png\n"
            f"  scgp-robust {kind} a.jpg b.jpg --save-matrix {kind[0].upper()}.yml\n"
            f"  scgp-robust {kind} a.jpg b.jpg --json | jq .inliers\n"
            f"  scgp-robust {kind} matches.npz --json   # your own matches: src, dst[, scores]\n\n"
            "The JSON object has status ('ok' or 'no_model'), matrix, matches, inliers,\n"
            "inlier_indices, threshold, time_s and quality: verdict ('reliable' or\n"
            "'unreliable'), chance_inliers (most matches kept with the pairing shuffled),\n"
            "ambiguity (SCGP's second / first singular value) and reason.\n"
            "Exit codes: 0 reliable model, 1 unreadable input or unwritable output\n"
            "(after printing the result), 2 bad usage, 3 no reliable model.",
            formatter_class=_Formatter,
        )
        p.add_argument("img1", help="first image, read as cv2.imread(path, "
                       "cv2.IMREAD_GRAYSCALE) reads it (EXIF orientation applied); or, alone, "
                       "a correspondence file: .npz with arrays src, dst (N x 2) and "
                       "optionally scores (N,), or .csv with columns x1,y1,x2,y2[,score]")
        p.add_argument("img2", nargs="?", help="second image")
        p.add_argument("--threshold", type=_positive, default=thr,
                       help="inlier threshold in pixels" + (
                           " (forward reprojection error)" if kind == "homography"
                           else " (Sampson distance)"))
        p.add_argument("--ratio", type=_ratio, default=0.9, help="Lowe's ratio test, in (0, 1]")
        p.add_argument("--out", type=_suffix_type(PICTURE_SUFFIXES, "a picture"),
                       help="write a picture of the matches (.png, .jpg, .pdf, .svg; needs "
                       "matplotlib)")
        p.add_argument("--save-matrix", metavar="FILE",
                       type=_suffix_type(MATRIX_SUFFIXES, "a matrix"),
                       help=f"write the 3x3 {'H' if kind == 'homography' else 'F'} as .npy "
                       "(numpy.load), .txt (numpy.loadtxt) or .yml/.yaml (cv2.FileStorage, "
                       f"node '{'H' if kind == 'homography' else 'F'}'); not written when "
                       "the model is not reliable")
        p.add_argument("--points", action="store_true",
                       help="with --json: also the matched points (points1, points2) and "
                       "their match scores")
        _common(p)
        p.set_defaults(func=cmd_images, _parser=p)

    # Calibrated two views (E and the relative pose): implemented in _cli_essential.
    from ._cli_essential import add_parser as _add_essential_parser

    _add_essential_parser(sub)

    p = sub.add_parser(
        "plane", help="segment planes of a point cloud",
        description="Segment the K largest planes of a point cloud (.ply, .pcd, .xyz, .txt, "
        ".csv), each removed before the next.",
        epilog="examples:\n  scgp-robust plane scan.ply\n"
        "  scgp-robust plane scan.xyz --planes 3 --threshold 0.01 --out labelled.ply",
        formatter_class=_Formatter,
    )
    p.add_argument("cloud", help="point cloud file")
    p.add_argument("--planes", type=_positive_int, default=1, help="number of planes K")
    p.add_argument("--threshold", type=_positive, default=None,
                   help="inlier distance in cloud units (default: 0.5%% of the bounding-box "
                   "diagonal)")
    p.add_argument("--out", type=_cloud_out,
                   help="write the cloud with every attribute of the input and a 'label' "
                   "(plane index, -1 for none), in float64, as .ply, .pcd, .xyz, .txt or .csv "
                   "(by the extension)")
    _common(p)
    p.set_defaults(func=cmd_plane)

    p = sub.add_parser(
        "register", help="rigid registration of two point clouds (FPFH + SCGP)",
        description="Global rigid registration: voxel down-sampling, FPFH features (Open3D), "
        "mutual feature matches, then pairwise SCGP on their length consistency.",
        epilog="examples:\n  scgp-robust register scan1.ply scan2.ply\n"
        "  scgp-robust register src.pcd dst.pcd --voxel 0.05 --out aligned.ply --json\n"
        "  scgp-robust register matches.npz --threshold 0.05   # 3-D matches: src, dst",
        formatter_class=_Formatter,
    )
    p.add_argument("src", help="source cloud (moved onto the target); or, alone, a "
                   "correspondence file: .npz with arrays src, dst (N x 3), or .csv with "
                   "columns x1,y1,z1,x2,y2,z2")
    p.add_argument("dst", nargs="?", help="target cloud")
    p.add_argument("--voxel", type=_positive, default=None,
                   help="voxel size (default: 2%% of the target's bounding-box diagonal)")
    p.add_argument("--threshold", type=_positive, default=None,
                   help="inlier distance (default: 1.5 voxels; for a correspondence file 3%% "
                   "of the target points' bounding-box diagonal)")
    p.add_argument("--out", type=_cloud_out,
                   help="write the aligned source cloud with its colours, normals (rotated) "
                   "and other attributes, in float64, as .ply, .pcd, .xyz, .txt or .csv")
    p.add_argument("--memory-budget", type=_positive_int, default=None, metavar="BYTES",
                   help="bytes the pairwise affinity may take (default 512 MiB): dense, "
                   "else its sparse upper triangle, else recomputed (slower)")
    _common(p)
    p.set_defaults(func=cmd_register, _parser=p)

    p = sub.add_parser(
        "batch", help="many problems from a CSV, in parallel (joblib, Dask, Ray)",
        description="Solve many problems listed in a CSV file (e.g. verifying thousands of "
        "image pairs for structure from motion), one JSON line per problem.",
        epilog=_BATCH_EPILOG,
        formatter_class=_Formatter,
    )
    p.add_argument("pairs", help="CSV file of problems, or a folder (see below)")
    p.add_argument("--pairing", choices=("all", "consecutive"), default="all",
                   help="with a folder: every pair of files, or each file with the next")
    p.add_argument("--task", required=True, choices=TASKS)
    p.add_argument("--n-jobs", type=_n_jobs, default=-1,
                   help="parallel workers (-1: all cores); with dask or ray and no "
                   "--scheduler, the size of the local cluster")
    p.add_argument("--backend", default="loky", choices=BACKENDS, help="joblib backend")
    p.add_argument("--scheduler", help="Dask scheduler or Ray cluster address")
    p.add_argument("--threshold", type=_positive, default=None,
                   help="inlier threshold (default: as in the single-problem command)")
    p.add_argument("--planes", type=_positive_int, default=1, help="planes per cloud (plane)")
    p.add_argument("--voxel", type=_positive, default=None, help="voxel size (register)")
    p.add_argument("--memory-budget", type=_positive_int, default=None, metavar="BYTES",
                   help="register: bytes the pairwise affinity may take (default 512 MiB)")
    p.add_argument("--out", help="write the JSON lines to this file instead of stdout")
    p.add_argument("--ordered", action="store_true",
                   help="write the results in input order (default: as they complete)")
    p.add_argument("--resume", action="store_true",
                   help="append to --out, skipping the rows it already has")
    p.add_argument("--no-timing", action="store_true",
                   help="leave out time_s, so that the output depends only on the inputs "
                   "and options")
    p.add_argument("--save-masks", metavar="DIR",
                   help="write each row's inlier mask to DIR/NNNNNN.npz (NNNNNN: the row "
                   "index)")
    p.add_argument("--threads", type=_positive_int, default=1,
                   help="threads per problem (BLAS, OpenMP, OpenCV, the pairwise pool)")
    p.add_argument("--retries", type=_non_negative_int, default=0,
                   help="extra runs of a problem whose worker died when it ran alone")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _common(p)
    p.set_defaults(func=cmd_batch, _parser=p)
    return parser


def _check_args(args: argparse.Namespace) -> None:
    """Usage errors argparse cannot see alone (exit 2 through ``parser.error``)."""
    sub = getattr(args, "_parser", None)
    if sub is None:
        return
    one = {"homography": ("img1", "img2"), "fundamental": ("img1", "img2"),
           "essential": ("img1", "img2"), "register": ("src", "dst")}.get(args.command)
    if one is not None and getattr(args, one[1]) is None:
        first = getattr(args, one[0])
        files = "clouds" if args.command == "register" else "images"
        if not _is_correspondence_file(first):
            sub.error(f"{args.command} needs two {files}, or one correspondence file "
                      f"({', '.join(CORRESPONDENCE_SUFFIXES)}); got only {first}")
        if getattr(args, "out", None) is not None:
            sub.error(f"--out needs the two {files}; with a correspondence file use --json "
                      "(inlier_indices)" + (" or --save-matrix" if files == "images" else ""))
        if getattr(args, "voxel", None) is not None:
            sub.error("--voxel down-samples clouds; a correspondence file is used as it is")
    if args.command == "batch":
        if args.resume and not args.out:
            sub.error("--resume needs --out (the file to resume)")
        if args.scheduler and args.backend not in ("dask", "ray"):
            sub.error(f"--scheduler applies to --backend dask or ray, not {args.backend}")


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``scgp-robust`` with ``argv`` (default ``sys.argv[1:]``).

    Parameters
    ----------
    argv : sequence of str, optional

    Returns
    -------
    int
        Exit code: 0 success, 1 unreadable input / unwritable output /
        missing dependency, 2 bad usage, 3 no (reliable) model, 141 stdout
        closed early.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(None if argv is None else list(argv))
        _check_args(args)
    except SystemExit as exc:  # --help (0) and usage errors (2)
        return int(exc.code) if isinstance(exc.code, int) else EXIT_USAGE
    try:
        return int(args.func(args))
    except BrokenPipeError:
        return _broken_pipe()
    except NoModelFoundError as exc:
        if getattr(args, "json", False) and args.command != "batch":
            paths = [getattr(args, k) for k in ("img1", "img2", "cloud", "src", "dst")
                     if getattr(args, k, None) is not None]
            try:
                _emit_json({"task": args.command, "inputs": paths, "status": "no_model",
                            "error": _one_line(exc)})
            except BrokenPipeError:
                return _broken_pipe()
        print(f"{PROG}: no model: {_one_line(exc)}", file=sys.stderr)
        return EXIT_NO_MODEL
    except (LoadError, CLIError) as exc:
        message = _one_line(exc)
    except ImportError as exc:
        message = f"missing optional dependency: {_one_line(exc)}"
    except ValueError as exc:  # invalid input caught by the library's validators
        message = _one_line(exc)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if os.environ.get("SCGP_ROBUST_DEBUG"):
            raise
        message = (f"internal error: {type(exc).__name__}: {_one_line(exc)} "
                   "(set SCGP_ROBUST_DEBUG=1 for the traceback)")
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return EXIT_ERROR


def _broken_pipe() -> int:
    """The reader of stdout went away (``| head``): stop quietly.

    Python would otherwise report the failed flush of stdout at exit;
    pointing stdout at devnull is the recipe of the ``signal`` module's docs.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # no real stdout (captured in tests)
        pass
    return EXIT_BROKEN_PIPE


if __name__ == "__main__":  # pragma: no cover - `python -m scgp_robust.cli`
    sys.exit(main())
