"""The ``scgp-robust`` command line, run in-process on small files the tests write."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scgp_robust.cli import main
from scgp_robust.io import load_point_cloud, save_point_cloud

cv2 = pytest.importorskip("cv2")
skdata = pytest.importorskip("skimage.data")

H_TRUE = np.array([[0.95, 0.08, 12.0], [-0.05, 0.97, 9.0], [1e-4, 5e-5, 1.0]])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Images (a photo and a warped copy), stereo crops, clouds and broken files."""
    d = tmp_path_factory.mktemp("cli")
    img = cv2.resize(cv2.cvtColor(skdata.coffee(), cv2.COLOR_RGB2GRAY), (320, 213))
    cv2.imwrite(str(d / "a.png"), img)
    cv2.imwrite(str(d / "b.jpg"), cv2.warpPerspective(img, H_TRUE, (320, 213)))
    cv2.imwrite(str(d / "flat.png"), np.full((64, 64), 100, np.uint8))
    left, right, _ = skdata.stereo_motorcycle()
    for name, im in (("left.png", left), ("right.png", right)):
        cv2.imwrite(str(d / name), cv2.cvtColor(im[100:400, 100:600], cv2.COLOR_RGB2BGR))
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (300, 2)), rng.normal(0, 0.002, 300)]
    wall = np.c_[rng.normal(0, 0.002, 150), rng.uniform(-1, 1, (150, 2))]
    cloud = np.vstack([plane, wall, rng.uniform(-1, 1, (60, 3))])
    save_point_cloud(d / "cloud.ply", cloud)
    np.savetxt(d / "cloud.xyz", cloud)
    raw = (d / "cloud.ply").read_bytes()
    (d / "truncated.ply").write_bytes(raw[: len(raw) - 100])
    (d / "garbage.png").write_bytes(rng.integers(0, 256, 500, dtype=np.uint8).tobytes())
    (d / "garbage.xyz").write_bytes(b"\x00\x01 not numbers\n")
    # Collinear points admit no plane.
    np.savetxt(d / "line.xyz", np.c_[np.linspace(0, 1, 20), np.zeros(20), np.zeros(20)])
    return d


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err):
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and lines[0].startswith("scgp-robust: error:")


@pytest.mark.parametrize(
    "command", [[], ["demo"], ["homography"], ["fundamental"], ["plane"], ["register"], ["batch"]]
)
def test_help(capsys, command):
    code, out, _ = run(capsys, *command, "--help")
    assert code == 0
    assert "usage: scgp-robust" in out and "examples" in out
    if command == ["batch"]:
        assert "parallel_config" in out and "register_ray" in out


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["frobnicate"],
        ["homography", "only_one.png"],
        ["plane", "x.ply", "--planes", "0"],
        ["homography", "a.png", "b.png", "--threshold", "-1"],
        ["batch", "x.csv"],
        ["batch", "x.csv", "--task", "bogus"],
        ["batch", "x.csv", "--task", "plane", "--n-jobs", "0"],
        ["demo", "--seed", "x"],
    ],
)
def test_bad_usage_exits_2(capsys, argv):
    code, _, err = run(capsys, *argv)
    assert code == 2 and "usage:" in err


def test_homography(capsys, files, tmp_path):
    code, out, err = run(
        capsys, "homography", files / "a.png", files / "b.jpg", "--json", "--seed", "3",
        "--out", tmp_path / "m.png",
    )
    assert code == 0, err
    res = json.loads(out)
    H = np.asarray(res["matrix"])
    corners = np.array([[0, 0, 1], [320, 0, 1], [320, 213, 1], [0, 213, 1]], float).T
    a, b = H @ corners, H_TRUE @ corners
    assert np.abs(a[:2] / a[2] - b[:2] / b[2]).max() < 2.0
    assert res["inliers"] >= 30 and res["inliers"] <= res["matches"]
    assert (tmp_path / "m.png").stat().st_size > 10_000
    code, out, _ = run(capsys, "homography", files / "a.png", files / "b.jpg")
    assert code == 0 and out.startswith("H =") and "inliers:" in out


def test_fundamental(capsys, files):
    code, out, err = run(capsys, "fundamental", files / "left.png", files / "right.png", "--json")
    assert code == 0, err
    res = json.loads(out)
    F = np.asarray(res["matrix"])
    assert F.shape == (3, 3) and abs(np.linalg.det(F)) < 1e-6 * np.abs(F).max() ** 3
    assert res["inliers"] >= 50


@pytest.mark.parametrize("name", ["cloud.ply", "cloud.xyz"])
def test_plane(capsys, files, tmp_path, name):
    out_ply = tmp_path / "labelled.ply"
    code, out, err = run(
        capsys, "plane", files / name, "--planes", "2", "--threshold", "0.01", "--json",
        "--out", out_ply,
    )
    assert code == 0, err
    res = json.loads(out)
    assert [p["inliers"] >= 140 for p in res["planes"]] == [True, True]
    normals = np.abs([p["model"][:3] for p in res["planes"]])
    assert normals[0][2] > 0.99 and normals[1][0] > 0.99  # the floor, then the wall
    assert load_point_cloud(out_ply).shape == (510, 3)
    assert b"property int label" in out_ply.read_bytes()[:400]


def test_register(capsys, tmp_path):
    pytest.importorskip("open3d")
    from scgp_robust.datasets import motorcycle_point_cloud

    pts, _ = motorcycle_point_cloud(stride=8)
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    t = np.array([0.3, -0.1, 0.2])
    save_point_cloud(tmp_path / "src.ply", pts)
    np.savetxt(tmp_path / "dst.xyz", pts @ R.T + t)
    code, out, err = run(
        capsys, "register", tmp_path / "src.ply", tmp_path / "dst.xyz", "--voxel", "0.05",
        "--json", "--out", tmp_path / "aligned.ply",
    )
    assert code == 0, err
    T = np.asarray(json.loads(out)["transformation"])
    assert np.abs(T[:3, :3] - R).max() < 0.02 and np.linalg.norm(T[:3, 3] - t) < 0.05
    assert load_point_cloud(tmp_path / "aligned.ply").shape == pts.shape


@pytest.mark.parametrize(
    "argv",
    [
        ["homography", "{d}/missing.png", "{d}/a.png"],
        ["homography", "{d}/garbage.png", "{d}/a.png"],
        ["fundamental", "{d}/a.png", "{d}/garbage.png"],
        ["plane", "{d}/truncated.ply"],
        ["plane", "{d}/garbage.xyz"],
        ["plane", "{d}/missing.pcd"],
        ["register", "{d}/cloud.ply", "{d}/truncated.ply"],
        ["batch", "{d}/missing.csv", "--task", "plane"],
        ["batch", "{d}/garbage.png", "--task", "plane"],
    ],
)
def test_errors_exit_1_with_one_line(capsys, files, argv):
    code, out, err = run(capsys, *(a.format(d=files) for a in argv))
    assert_one_line_error(code, err)


@pytest.mark.parametrize(
    "argv",
    [
        ["homography", "{d}/a.png", "{d}/flat.png"],  # no features: no model
        ["plane", "{d}/line.xyz", "--threshold", "0.01"],  # collinear: no plane
    ],
)
def test_no_model_exits_3_with_one_line(capsys, files, argv):
    code, out, err = run(capsys, *(a.format(d=files) for a in argv))
    assert code == 3 and out == ""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("scgp-robust: no model:"), err


def _write_csv(d: Path, rows: list[str], name: str = "pairs.csv") -> Path:
    path = d / name
    path.write_text("img1,img2\n" + "\n".join(rows) + "\n")
    return path


def _strip_times(lines: list[dict]) -> list[dict]:
    return [{k: v for k, v in item.items() if k != "time_s"} for item in lines]


def test_batch_parallel_equals_sequential(capsys, files):
    csv_path = _write_csv(
        files, ["a.png,b.jpg", "b.jpg,a.png", "a.png,flat.png", "left.png,right.png"]
    )
    results = {}
    for label, extra in (
        ("one", ["--n-jobs", "1"]),
        ("loky2", ["--n-jobs", "2", "--backend", "loky"]),
        ("threads", ["--n-jobs", "2", "--backend", "threading"]),
    ):
        code, out, err = run(
            capsys, "batch", csv_path, "--task", "homography", "--seed", "5", "--no-progress",
            *extra,
        )
        assert code == 0, err
        # Written as they complete: the same lines, in any order.
        lines = sorted((json.loads(line) for line in out.splitlines()), key=lambda r: r["index"])
        results[label] = _strip_times(lines)
    one = results["one"]
    assert [r["status"] for r in one] == ["ok", "ok", "no_model", "ok"]
    assert [r["index"] for r in one] == [0, 1, 2, 3]
    assert results["loky2"] == one and results["threads"] == one


def test_batch_plane_and_errors(capsys, files, tmp_path):
    csv_path = tmp_path / "clouds.csv"
    csv_path.write_text(
        f"cloud\n{files / 'cloud.ply'}\n{files / 'cloud.xyz'}\n{files / 'truncated.ply'}\n"
    )
    out_file = tmp_path / "res.jsonl"
    code, out, err = run(
        capsys, "batch", csv_path, "--task", "plane", "--planes", "2", "--threshold", "0.01",
        "--backend", "sequential", "--out", out_file,
    )
    assert_one_line_error(code, "\n".join(ln for ln in err.splitlines() if "error" in ln))
    items = [json.loads(line) for line in out_file.read_text().splitlines()]
    assert [i["status"] for i in items] == ["ok", "ok", "error"]
    assert "truncated" in items[2]["error"]
    assert items[0]["planes"] == items[1]["planes"] or len(items[0]["planes"]) == 2


def test_batch_missing_distributed_backend(capsys, files):
    csv_path = _write_csv(files, ["a.png,b.jpg"], "one.csv")
    for backend, module in (("dask", "dask.distributed"), ("ray", "ray")):
        try:
            __import__(module)
        except ImportError:
            code, _, err = run(capsys, "batch", csv_path, "--task", "homography",
                               "--backend", backend)
            assert_one_line_error(code, err)
            assert "pip install" in err


def test_demo_quick(capsys, tmp_path):
    out_dir = tmp_path / "demo"
    code, out, err = run(
        capsys, "demo", "--quick", "--out", out_dir, "--no-progress",
        "--tasks", "line,homography,plane,data association",
    )
    assert code == 0, err
    assert "| line (Fig. 6)" in out and "compared with" in out
    summary = json.loads((out_dir / "summary.json").read_text())
    tasks = {t["task"]: t for t in summary["tasks"]}
    assert tasks["homography"]["status"] == "ok"
    assert tasks["homography"]["scgp"]["error"] < 1.0
    for t in summary["tasks"]:
        assert t["status"] in ("ok", "skipped")
        for fig in t["figures"]:
            assert (out_dir / fig).stat().st_size > 20_000
    assert {"line_fitting.png", "homography.png"} <= {p.name for p in out_dir.glob("*.png")}


def test_demo_json(capsys, tmp_path):
    code, out, _ = run(capsys, "demo", "--quick", "--out", tmp_path, "--tasks", "line", "--json")
    assert code == 0
    assert json.loads(out)["tasks"][0]["scgp"]["error"] < 0.1


def test_console_script(files):
    exe = shutil.which("scgp-robust", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("the console script is not installed next to this interpreter")
    proc = subprocess.run(
        [exe, "plane", str(files / "cloud.xyz"), "--json", "--threshold", "0.01"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["planes"][0]["inliers"] >= 140
    proc = subprocess.run([exe, "plane", str(files / "nope.ply")], capture_output=True, text=True)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1
    assert "Traceback" not in proc.stderr
