"""``scgp-robust essential IMG1 IMG2 --camera K.yaml``: the essential matrix and relative pose.

The command mirrors ``scgp-robust fundamental`` (SIFT matches and Lowe's
ratio test, or one correspondence file; ``--threshold``, ``--ratio``,
``--out``, ``--save-matrix``, ``--points``, ``--json``, ``--seed``; the same
exit codes and the same chance-level verdict), with the camera's
intrinsics from ``--camera`` (and ``--camera2`` for a second camera):

* a cv2 FileStorage file (``.yml``, ``.yaml``, ``.xml``, ``.json``): the node
  ``K``, ``camera_matrix``, ``cameraMatrix``, ``M1`` or ``intrinsics``, or
  else the first 3x3 matrix node; distortion coefficients from
  ``dist_coeffs``, ``distCoeffs``, ``distortion_coefficients``, ``D`` or
  ``D1`` when present (undistorted with ``cv2.undistortPoints``);
* any other file: a 3x3 text matrix (``numpy.loadtxt``, whitespace or
  commas).

It prints E, the relative pose (R, t from ``recoverPose`` on E's inliers:
the motion ``X2 = R X1 + t`` with unit ``t``), the inlier count and the
pose's count of points in front of both cameras. This module is the
command's implementation; `scgp_robust.cli` registers it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import cli as _cli
from ._validation import NoModelFoundError
from .io import LoadError, load_correspondences, load_image

_K_NODES = ("K", "camera_matrix", "cameraMatrix", "M1", "intrinsics", "K1")
_D_NODES = ("dist_coeffs", "distCoeffs", "distortion_coefficients", "D", "D1", "dist")
_STORAGE_SUFFIXES = (".yml", ".yaml", ".xml", ".json")
_USAC_DEFAULT = 32  # cv2.USAC_DEFAULT: the threshold applies at any match count


def load_camera(path: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Camera matrix (3x3) and distortion coefficients (or None) from a file.

    Parameters
    ----------
    path : str
        A cv2 FileStorage file (``.yml``, ``.yaml``, ``.xml``, ``.json``) or a
        3x3 text matrix.

    Returns
    -------
    K : ndarray of shape (3, 3), float64
    dist : ndarray or None

    Raises
    ------
    LoadError
        The file cannot be read or holds no finite, invertible 3x3 matrix.
    """
    p = Path(path)
    if not p.is_file():
        raise LoadError(f"{path}: no such camera file")
    dist = None
    if p.suffix.lower() in _STORAGE_SUFFIXES:
        try:
            import cv2
        except ImportError:
            raise _cli._missing("OpenCV", "opencv") from None
        try:
            fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        except cv2.error as exc:
            raise LoadError(f"{path}: not a cv2 FileStorage file: {_cli._one_line(exc)}") from None
        if not fs.isOpened():
            raise LoadError(f"{path}: cv2.FileStorage cannot open it")
        try:
            K = _first_matrix(fs, _K_NODES, square=True)
            d = _first_matrix(fs, _D_NODES, square=False)
        finally:
            fs.release()
        if K is None:
            raise LoadError(
                f"{path}: no 3x3 camera matrix (looked for nodes {', '.join(_K_NODES)} and any "
                "3x3 matrix)"
            )
        if d is not None and d.size and np.any(d):
            dist = d.ravel()
    else:
        try:
            K = np.loadtxt(p, delimiter="," if "," in p.read_text() else None, ndmin=2)
        except (ValueError, OSError, UnicodeDecodeError) as exc:
            raise LoadError(f"{path}: not a 3x3 text matrix: {_cli._one_line(exc)}") from None
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or abs(np.linalg.det(K)) < 1e-300:
        raise LoadError(f"{path}: expected a finite, invertible 3x3 camera matrix, got "
                        f"shape {K.shape}")
    return K, dist


def _first_matrix(fs: Any, names: tuple[str, ...], square: bool) -> np.ndarray | None:
    for name in names:
        node = fs.getNode(name)
        if not node.empty():
            m = node.mat()
            if m is not None:
                return np.asarray(m, dtype=np.float64)
    if not square:
        return None
    root = fs.root()
    for name in root.keys():
        m = root.getNode(name).mat()
        if m is not None and np.shape(m) == (3, 3):
            return np.asarray(m, dtype=np.float64)
    return None


def essential_problem(
    paths: list[str],
    camera: str,
    camera2: str | None = None,
    *,
    threshold: float = 1.0,
    seed: int = 0,
    ratio: float = 0.9,
    n_features: int = 4000,
    keep: bool = False,
    with_points: bool = False,
) -> dict:
    """E and the relative pose of two images (or one correspondence file): the command's result.

    Raises
    ------
    NoModelFoundError
        Too few matches or no E; its subclass `scgp_robust.cli.NoReliableModel`
        when the model keeps no more than twice the matches kept by chance.
    """
    from .opencv import find_essential_mat, recover_pose

    K1, d1 = load_camera(camera)
    K2, d2 = load_camera(camera2) if camera2 else (K1, d1)
    if len(paths) == 1:
        p1, p2, scores = load_correspondences(paths[0], dim=2)
        images = None
        noun, where = "matches", f"in {paths[0]}"
    else:
        img1, img2 = load_image(paths[0]), load_image(paths[1])
        p1, p2, scores = _cli._sift(img1, img2, ratio, n_features)
        images = (img1, img2)
        noun, where = "feature matches", "between the images"
    # Five matches give up to ten essential matrices: a unique E needs six.
    if len(p1) < 6:
        raise NoModelFoundError(f"only {len(p1)} {noun} {where}; an essential matrix needs 6")

    def fit(a: np.ndarray, b: np.ndarray, random_state: int) -> tuple[Any, Any]:
        return find_essential_mat(a, b, K1, d1, K2, d2, _USAC_DEFAULT, 0.999, threshold,
                                  scores=scores, random_state=random_state)

    t0 = time.perf_counter()
    E, mask = fit(p1, p2, seed)
    elapsed = time.perf_counter() - t0
    if E is None or mask is None:
        raise NoModelFoundError(f"no essential matrix found among {len(p1)} {noun}")
    # The pose: cv2's cheirality check on E's inliers, in normalized coordinates.
    from ._opencv_calibrated import normalize_points

    x1 = normalize_points(np.asarray(p1, np.float64), K1, d1)
    x2 = normalize_points(np.asarray(p2, np.float64), K2, d2)
    front, R, t, pose_mask = recover_pose(E, x1, x2, np.eye(3), mask=mask)
    inl = mask.ravel().astype(bool)
    inliers = int(inl.sum())
    rng = np.random.default_rng(seed)
    chance = 0
    for k in range(_cli._N_SHUFFLES):
        perm = rng.permutation(len(p2))
        _, m = fit(p1, p2[perm], seed + k)
        chance = max(chance, 0 if m is None else int(np.count_nonzero(m)))
    quality = _cli._quality(inliers, chance, None, len(p1))
    out: dict[str, Any] = {
        "task": "essential",
        "inputs": [str(p) for p in paths],
        "camera": str(camera),
        "camera2": None if camera2 is None else str(camera2),
        "status": "ok",
        "matrix": np.asarray(E).tolist(),
        "R": np.asarray(R).tolist(),
        "t": np.asarray(t).ravel().tolist(),
        "points_in_front": int(front),
        "matches": int(len(p1)),
        "inliers": inliers,
        "inlier_indices": np.flatnonzero(inl).tolist(),
        "threshold": float(threshold),
        "quality": quality,
        "time_s": elapsed,
    }
    if with_points:
        out["points1"] = np.asarray(p1).tolist()
        out["points2"] = np.asarray(p2).tolist()
        out["match_scores"] = None if scores is None else np.asarray(scores).tolist()
    if keep:
        img1, img2 = images if images is not None else (None, None)
        out["_arrays"] = (img1, img2, p1, p2, inl, np.asarray(E, dtype=np.float64))
    del pose_mask
    if quality["verdict"] != "reliable":
        out["status"] = "no_model"
        raise _cli.NoReliableModel(f"no reliable essential matrix: {quality['reason']}", out)
    return out


def cmd_essential(args: argparse.Namespace) -> int:
    """Run ``scgp-robust essential``: print E, R, t and the inliers (exit codes as the CLI's)."""
    status, message = _cli.EXIT_OK, None
    paths = [args.img1] if args.img2 is None else [args.img1, args.img2]
    try:
        res = essential_problem(
            paths, args.camera, args.camera2, threshold=args.threshold, seed=args.seed,
            ratio=args.ratio, keep=bool(args.out or args.save_matrix), with_points=args.points,
        )
    except _cli.NoReliableModel as exc:
        res, status, message = exc.result, _cli.EXIT_NO_MODEL, _cli._one_line(exc)
    arrays = res.pop("_arrays", None)
    outputs = []
    if args.out is not None:
        from .demo import plot_matches

        img1, img2, p1, p2, mask, _E = arrays
        verdict = "" if status == _cli.EXIT_OK else " (NOT RELIABLE)"
        outputs.append(("picture", args.out, lambda path: plot_matches(
            img1, img2, p1, p2, mask, path,
            title=f"essential matrix by SCGP{verdict}: {res['inliers']} of {res['matches']} "
            f"matches are inliers (threshold {res['threshold']:g} px)",
            seed=args.seed,
        )))
        res["picture"] = str(args.out)
    if args.save_matrix is not None and status == _cli.EXIT_OK:
        outputs.append(("matrix", args.save_matrix,
                        lambda path: _cli._save_matrix(path, arrays[5], "E")))
        res["matrix_file"] = str(args.save_matrix)
    errors = _cli._write_outputs(outputs)
    if args.json:
        if errors:
            res["output_errors"] = errors
        _cli._emit_json(res)
    else:
        q = res["quality"]
        print(f"E =\n{_cli._fmt_matrix(res['matrix'])}")
        print(f"R =\n{_cli._fmt_matrix(res['R'])}")
        print("t = [" + "  ".join(f"{v: .6g}" for v in res["t"]) + "]")
        print(f"inliers: {res['inliers']} of {res['matches']} matches "
              f"(threshold {res['threshold']:g} px, {1000 * res['time_s']:.0f} ms); "
              f"{res['points_in_front']} in front of both cameras")
        print(f"quality: {q['verdict']} ({q['chance_inliers']} matches kept by chance)")
        for what, path, _ in outputs:
            if not any(e.startswith(f"cannot write {what} {path}:") for e in errors):
                print(f"{what}: {path}")
    return _cli._report(res, errors, status, message)


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``essential`` on the subparsers ``sub`` of `scgp_robust.cli.build_parser`."""
    p = sub.add_parser(
        "essential", help="essential matrix and relative pose of two calibrated images",
        description="Essential matrix of two views by a calibrated camera: SIFT features "
        "(OpenCV), Lowe's ratio test, then SCGP (five-point samples). Prints E, the relative "
        "pose R, t (X2 = R X1 + t, |t| = 1) and the inlier count.",
        epilog="examples:\n  scgp-robust essential left.png right.png --camera K.yaml\n"
        "  scgp-robust essential a.jpg b.jpg --camera K.txt --threshold 2 --out matches.png\n"
        "  scgp-robust essential a.jpg b.jpg --camera K1.yml --camera2 K2.yml --save-matrix E.yml\n"
        "  scgp-robust essential matches.npz --camera K.yaml --json | jq .R\n\n"
        "--camera: a cv2 FileStorage file (.yml/.yaml/.xml/.json; node K, camera_matrix,\n"
        "cameraMatrix, M1 or intrinsics, or the first 3x3 matrix; distortion from\n"
        "dist_coeffs, distCoeffs, distortion_coefficients or D, undone with\n"
        "cv2.undistortPoints) or a 3x3 text matrix (numpy.loadtxt).\n"
        "The JSON object has status, matrix (E), R, t, points_in_front, matches, inliers,\n"
        "inlier_indices, threshold, time_s and quality (as for fundamental).\n"
        "Exit codes: 0 reliable model, 1 unreadable input or unwritable output\n"
        "(after printing the result), 2 bad usage, 3 no reliable model.",
        formatter_class=_cli._Formatter,
    )
    p.add_argument("img1", help="first image (or, alone, a correspondence file: .npz with "
                   "arrays src, dst and optionally scores, or .csv x1,y1,x2,y2[,score])")
    p.add_argument("img2", nargs="?", help="second image")
    p.add_argument("--camera", required=True, metavar="K_FILE",
                   help="camera matrix (and distortion) of the first camera, or of both")
    p.add_argument("--camera2", metavar="K_FILE", help="camera of the second image, if "
                   "another")
    p.add_argument("--threshold", type=_cli._positive, default=1.0,
                   help="inlier threshold in pixels (Sampson distance; divided by the mean "
                   "focal length, as cv2.findEssentialMat does)")
    p.add_argument("--ratio", type=_cli._ratio, default=0.9, help="Lowe's ratio test, in (0, 1]")
    p.add_argument("--out", type=_cli._suffix_type(_cli.PICTURE_SUFFIXES, "a picture"),
                   help="write a picture of the matches (.png, .jpg, .pdf, .svg; needs "
                   "matplotlib)")
    p.add_argument("--save-matrix", metavar="FILE",
                   type=_cli._suffix_type(_cli.MATRIX_SUFFIXES, "a matrix"),
                   help="write the 3x3 E as .npy, .txt or .yml/.yaml (cv2.FileStorage, node "
                   "'E'); not written when the model is not reliable")
    p.add_argument("--points", action="store_true",
                   help="with --json: also the matched points and their match scores")
    _cli._common(p)
    p.set_defaults(func=cmd_essential, _parser=p)
    return p
