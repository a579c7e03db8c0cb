"""What the command line writes: every format round-trips, every failure is reported.

Each file the CLI writes is read back with another reader (Open3D, numpy,
cv2) and compared with what it should hold to 1e-12 relative, on clouds in
UTM-like coordinates (x ~ 500 000 m), where float32 would be off by ~0.03 m.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scgp_robust.cli import main
from scgp_robust.io import POINT_CLOUD_SUFFIXES, load_point_cloud, save_point_cloud

cv2 = pytest.importorskip("cv2")
skdata = pytest.importorskip("skimage.data")

RTOL = 1e-12
UTM = np.array([500_000.0, 4_100_000.0, 120.0])
H_TRUE = np.array([[0.95, 0.08, 12.0], [-0.05, 0.97, 9.0], [1e-4, 5e-5, 1.0]])


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img


@pytest.fixture(scope="module")
def d(tmp_path_factory):
    """A two-plane cloud far from the origin with colours, normals, intensity; images."""
    d = tmp_path_factory.mktemp("files")
    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(-1, 1, (300, 2)), rng.normal(0, 0.002, 300)]
    wall = np.c_[rng.normal(0, 0.002, 150), rng.uniform(-1, 1, (150, 2))]
    pts = np.vstack([plane, wall, rng.uniform(-1, 1, (60, 3))]) + UTM
    normals = rng.normal(size=pts.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    colors = rng.integers(0, 256, pts.shape) / 255.0
    intensity = rng.uniform(0, 1, len(pts)).astype(np.float32)
    save_point_cloud(d / "utm.ply", pts, colors=colors, normals=normals,
                     attributes={"intensity": intensity})
    img = cv2.resize(_gray(skdata.coffee()), (320, 213))
    cv2.imwrite(str(d / "a.png"), img)
    cv2.imwrite(str(d / "b.png"), cv2.warpPerspective(img, H_TRUE, (320, 213)))
    cv2.imwrite(str(d / "coffee.png"), _gray(skdata.coffee()))
    cv2.imwrite(str(d / "rocket.png"), _gray(skdata.rocket()))
    return d, pts, colors, normals, intensity


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_close(a, b):
    np.testing.assert_allclose(np.asarray(a, dtype=np.float64), b, rtol=RTOL, atol=0)


# --------------------------------------------------------------------------- point clouds


@pytest.mark.parametrize("suffix", POINT_CLOUD_SUFFIXES)
def test_plane_out_round_trips_every_format(capsys, d, tmp_path, suffix):
    d, pts, colors, normals, intensity = d
    out = tmp_path / f"labelled{suffix}"
    code, stdout, err = run(capsys, "plane", d / "utm.ply", "--planes", "2", "--threshold",
                            "0.01", "--json", "--out", out)
    assert code == 0, err
    res = json.loads(stdout)
    got, attrs = load_point_cloud(out, return_attributes=True)
    assert_close(got, pts)
    assert_close(attrs["normals"], normals)
    assert_close(attrs["colors"], colors)
    np.testing.assert_allclose(attrs["intensity"], intensity, rtol=1e-7)
    labels = attrs["label"]
    assert np.issubdtype(labels.dtype, np.integer)
    assert [int(np.sum(labels == k)) for k in range(2)] == [p["inliers"] for p in res["planes"]]
    # Each point labelled k lies within the threshold of plane k.
    for k, plane in enumerate(res["planes"]):
        m = np.asarray(plane["model"])
        assert np.abs(pts[labels == k] @ m[:3] + m[3]).max() <= 0.01 * (1 + 1e-9)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz"])
def test_open3d_reads_what_the_cli_writes(capsys, d, tmp_path, suffix):
    o3d = pytest.importorskip("open3d")
    d, pts, colors, normals, _ = d
    out = tmp_path / f"labelled{suffix}"
    code, _, err = run(capsys, "plane", d / "utm.ply", "--threshold", "0.01", "--out", out)
    assert code == 0, err
    pcd = o3d.io.read_point_cloud(str(out))
    assert_close(np.asarray(pcd.points), pts)
    if suffix != ".xyz":  # Open3D's .xyz holds coordinates only
        assert_close(np.asarray(pcd.normals), normals)
        assert_close(np.asarray(pcd.colors), colors)


def test_numpy_reads_the_text_formats(capsys, d, tmp_path):
    d, pts, _, normals, _ = d
    for suffix, kwargs in ((".xyz", {}), (".txt", {}), (".csv", {"delimiter": ","})):
        out = tmp_path / f"c{suffix}"
        code, _, err = run(capsys, "plane", d / "utm.ply", "--threshold", "0.01", "--out", out)
        assert code == 0, err
        header = out.read_text().splitlines()[0].lstrip("# ").split(kwargs.get("delimiter"))
        table = np.loadtxt(out, skiprows=1, **kwargs)
        assert header[:6] == ["x", "y", "z", "nx", "ny", "nz"]
        assert_close(table[:, :3], pts)
        assert_close(table[:, 3:6], normals)


def test_register_out_keeps_every_attribute_transformed(capsys, tmp_path):
    pytest.importorskip("open3d")
    from scgp_robust.datasets import motorcycle_point_cloud

    pts, colors = motorcycle_point_cloud(stride=8)
    rng = np.random.default_rng(0)
    normals = rng.normal(size=pts.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    intensity = rng.integers(0, 1000, len(pts)).astype(np.uint16)
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    save_point_cloud(tmp_path / "src.ply", pts, colors=colors, normals=normals,
                     attributes={"intensity": intensity})
    np.savetxt(tmp_path / "dst.xyz", pts @ R.T + [0.3, -0.1, 0.2])
    for suffix in (".ply", ".pcd"):
        out = tmp_path / f"aligned{suffix}"
        code, stdout, err = run(capsys, "register", tmp_path / "src.ply", tmp_path / "dst.xyz",
                                "--voxel", "0.05", "--json", "--out", out)
        assert code == 0, err
        T = np.asarray(json.loads(stdout)["transformation"])
        got, attrs = load_point_cloud(out, return_attributes=True)
        assert_close(got, pts @ T[:3, :3].T + T[:3, 3])
        assert_close(attrs["normals"], normals @ T[:3, :3].T)
        assert_close(attrs["colors"], np.rint(colors * 255) / 255)
        np.testing.assert_array_equal(attrs["intensity"], intensity)


@pytest.mark.parametrize("name", ["labelled.obj", "labelled", "labelled.las"])
def test_unknown_cloud_extension_exits_2_before_computing(capsys, d, tmp_path, name):
    d = d[0]
    for argv in (["plane", d / "utm.ply"], ["register", d / "utm.ply", d / "utm.ply"]):
        code, out, err = run(capsys, *argv, "--out", tmp_path / name)
        assert code == 2 and out == "" and "usage:" in err
        assert ".ply, .pcd, .xyz" in err
    assert not (tmp_path / name).exists()


def _bad_outputs(tmp_path: Path, suffix: str) -> dict[str, Path]:
    (tmp_path / f"folder{suffix}").mkdir()
    return {
        "missing folder": tmp_path / "nowhere" / f"x{suffix}",
        "a folder": tmp_path / f"folder{suffix}",
    }


def _assert_printed_then_one_error(code: int, out: str, err: str, path: Path) -> None:
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("scgp-robust: error: cannot write"), err
    assert str(path) in lines[0] and "Traceback" not in err
    assert out.strip(), "the result must be printed before the write error"


def test_bad_cloud_out_prints_the_result_then_one_line(capsys, d, tmp_path):
    d = d[0]
    for why, path in _bad_outputs(tmp_path, ".ply").items():
        code, out, err = run(capsys, "plane", d / "utm.ply", "--threshold", "0.01", "--json",
                             "--out", path)
        _assert_printed_then_one_error(code, out, err, path)
        res = json.loads(out)
        assert res["planes"] and res["output_errors"], why
        code, out, err = run(capsys, "plane", d / "utm.ply", "--threshold", "0.01",
                             "--out", path)
        _assert_printed_then_one_error(code, out, err, path)
        assert "plane 0:" in out
    assert "create it first" in run(
        capsys, "plane", d / "utm.ply", "--out", tmp_path / "nowhere" / "x.ply")[2]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root may write anywhere")
def test_unwritable_folder(capsys, d, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        code, out, err = run(capsys, "plane", d[0] / "utm.ply", "--out", ro / "x.ply")
        _assert_printed_then_one_error(code, out, err, ro / "x.ply")
        assert "permission" in err.lower()
    finally:
        ro.chmod(0o755)


# --------------------------------------------------------------------------- images, matrices


@pytest.mark.parametrize("suffix", [".npy", ".txt", ".yml", ".yaml"])
def test_save_matrix_round_trips(capsys, d, tmp_path, suffix):
    d = d[0]
    path = tmp_path / f"H{suffix}"
    code, out, err = run(capsys, "homography", d / "a.png", d / "b.png", "--json",
                         "--save-matrix", path)
    assert code == 0, err
    H = np.asarray(json.loads(out)["matrix"])
    if suffix == ".npy":
        got = np.load(path)
    elif suffix == ".txt":
        got = np.loadtxt(path)
    else:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        got = fs.getNode("H").mat()
        fs.release()
    assert got.shape == (3, 3) and got.dtype == np.float64
    assert_close(got, H)


def test_fundamental_save_matrix_node_is_F(capsys, tmp_path):
    left, right, _ = skdata.stereo_motorcycle()
    for name, im in (("l.png", left), ("r.png", right)):
        cv2.imwrite(str(tmp_path / name), cv2.cvtColor(im[100:400, 100:600], cv2.COLOR_RGB2BGR))
    code, out, err = run(capsys, "fundamental", tmp_path / "l.png", tmp_path / "r.png",
                         "--json", "--save-matrix", tmp_path / "F.yml")
    assert code == 0, err
    fs = cv2.FileStorage(str(tmp_path / "F.yml"), cv2.FILE_STORAGE_READ)
    assert_close(fs.getNode("F").mat(), np.asarray(json.loads(out)["matrix"]))
    fs.release()


def test_json_has_inliers_points_and_quality(capsys, d):
    d = d[0]
    code, out, err = run(capsys, "homography", d / "a.png", d / "b.png", "--json", "--points")
    assert code == 0, err
    res = json.loads(out)
    p1, p2 = np.asarray(res["points1"]), np.asarray(res["points2"])
    assert p1.shape == p2.shape == (res["matches"], 2)
    idx = np.asarray(res["inlier_indices"])
    assert len(idx) == res["inliers"] and len(np.unique(idx)) == len(idx)
    # The inliers are exactly the matches within the threshold of the returned H.
    H = np.asarray(res["matrix"])
    proj = cv2.perspectiveTransform(p1[:, None], H)[:, 0]
    err_px = np.linalg.norm(proj - p2, axis=1)
    assert err_px[idx].max() <= res["threshold"] * 1.001
    q = res["quality"]
    assert q["verdict"] == "reliable" and res["status"] == "ok"
    assert res["inliers"] > 2 * q["chance_inliers"] and 0 <= q["ambiguity"] < 0.95


def test_unrelated_images_are_no_reliable_model(capsys, d, tmp_path):
    d = d[0]
    code, out, err = run(capsys, "homography", d / "coffee.png", d / "rocket.png", "--json",
                         "--save-matrix", tmp_path / "H.npy")
    assert code == 3, err
    res = json.loads(out)
    assert res["status"] == "no_model" and res["quality"]["verdict"] == "unreliable"
    assert "no reliable homography" in err and res["quality"]["reason"]
    assert not (tmp_path / "H.npy").exists()  # an unreliable matrix is not saved
    code, out, err = run(capsys, "homography", d / "coffee.png", d / "rocket.png")
    assert code == 3 and "quality: unreliable" in out


def test_no_model_json_prints_status(capsys, d, tmp_path):
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((64, 64), 100, np.uint8))
    code, out, err = run(capsys, "homography", d[0] / "a.png", flat, "--json")
    assert code == 3
    res = json.loads(out)
    assert res["status"] == "no_model" and res["task"] == "homography" and res["error"]
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1


@pytest.mark.parametrize("name", ["m.gif", "m", "m.npy"])
def test_unknown_picture_extension_exits_2(capsys, d, tmp_path, name):
    code, out, err = run(capsys, "homography", d[0] / "a.png", d[0] / "b.png",
                         "--out", tmp_path / name)
    assert code == 2 and out == "" and "usage:" in err
    code, out, err = run(capsys, "homography", d[0] / "a.png", d[0] / "b.png",
                         "--save-matrix", tmp_path / "H.csv")
    assert code == 2 and out == "" and ".npy, .txt, .yml" in err


def test_bad_picture_and_matrix_out(capsys, d, tmp_path):
    d = d[0]
    for path in _bad_outputs(tmp_path, ".png").values():
        code, out, err = run(capsys, "homography", d / "a.png", d / "b.png", "--out", path)
        _assert_printed_then_one_error(code, out, err, path)
        assert out.startswith("H =")
    path = tmp_path / "nowhere" / "H.yml"
    code, out, err = run(capsys, "homography", d / "a.png", d / "b.png", "--json",
                         "--save-matrix", path)
    _assert_printed_then_one_error(code, out, err, path)
    assert json.loads(out)["status"] == "ok"


def test_missing_matplotlib_names_the_extra(capsys, d, tmp_path, monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    path = tmp_path / "m.png"
    code, out, err = run(capsys, "homography", d[0] / "a.png", d[0] / "b.png", "--out", path)
    _assert_printed_then_one_error(code, out, err, path)
    assert "pip install 'scgp_robust[demo]'" in err and "matplotlib" in err


@pytest.mark.parametrize("ratio", ["2", "0", "-0.5", "nan"])
def test_bad_ratio_is_usage(capsys, d, ratio):
    code, _, err = run(capsys, "homography", d[0] / "a.png", d[0] / "b.png", "--ratio", ratio)
    assert code == 2 and "usage:" in err


# --------------------------------------------------------------------------- batch


def test_batch_folder(capsys, d, tmp_path):
    d = d[0]
    folder = tmp_path / "imgs"
    folder.mkdir()
    for name in ("a.png", "b.png", "rocket.png"):
        (folder / name).write_bytes((d / name).read_bytes())
    (folder / "notes.md").write_text("not an image")
    (folder / ".hidden.png").write_bytes(b"")
    code, out, err = run(capsys, "batch", folder, "--task", "homography", "--no-progress")
    assert code == 0, err
    # Results stream as they complete: their row index gives the order.
    items = sorted((json.loads(line) for line in out.splitlines()), key=lambda i: i["index"])
    pairs = [[Path(p).name for p in i["inputs"]] for i in items]
    assert pairs == [["a.png", "b.png"], ["a.png", "rocket.png"], ["b.png", "rocket.png"]]
    assert [i["status"] for i in items] == ["ok", "no_model", "no_model"]
    code, out, _ = run(capsys, "batch", folder, "--task", "homography", "--no-progress",
                       "--pairing", "consecutive")
    assert code == 0 and len(out.splitlines()) == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run(capsys, "batch", empty, "--task", "plane")
    assert code == 1 and "holds 0 point clouds" in err


def test_batch_into_closed_pipe_has_no_traceback(d, tmp_path):
    d = d[0]
    csv_path = tmp_path / "pairs.csv"
    csv_path.write_text("img1,img2\n" + "\n".join([f"{d / 'a.png'},{d / 'b.png'}"] * 8) + "\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "scgp_robust.cli", "batch", str(csv_path), "--task",
         "homography", "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )
    first = proc.stdout.readline()  # what `| head -1` reads before closing the pipe
    proc.stdout.close()
    _, err = proc.communicate(timeout=300)
    assert json.loads(first)["status"] == "ok"
    assert b"Traceback" not in err and b"BrokenPipeError" not in err, err.decode()
    assert proc.returncode == 141


def test_batch_survives_an_internal_error_in_one_problem(capsys, d, tmp_path, monkeypatch):
    import scgp_robust.cli as cli

    real = cli.solve

    def flaky(task, paths, **kw):
        if Path(paths[0]).name == "rocket.png":
            raise RuntimeError("boom")
        return real(task, paths, **kw)

    monkeypatch.setattr(cli, "solve", flaky)
    csv_path = tmp_path / "pairs.csv"
    rows = [f"{d[0] / 'rocket.png'},{d[0] / 'a.png'}", f"{d[0] / 'a.png'},{d[0] / 'b.png'}"]
    csv_path.write_text("\n".join(rows) + "\n")
    code, out, err = run(capsys, "batch", csv_path, "--task", "homography", "--no-progress",
                         "--backend", "sequential")
    items = [json.loads(line) for line in out.splitlines()]
    assert [i["status"] for i in items] == ["error", "ok"]
    assert "internal error: RuntimeError: boom" in items[0]["error"]
    assert code == 1 and "1 of 2 problems" in err
