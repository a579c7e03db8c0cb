"""``scgp-robust essential IMG1 IMG2 --camera K.yaml``, run in-process on files the tests write."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scgp_robust._cli_essential import load_camera
from scgp_robust.cli import main
from scgp_robust.io import LoadError

cv2 = pytest.importorskip("cv2")
skdata = pytest.importorskip("skimage.data")

# Middlebury Motorcycle as skimage bundles it (down-sampled by 4): its docstring's calibration.
K_LEFT = np.array([[994.978, 0.0, 311.193], [0.0, 994.978, 254.877], [0.0, 0.0, 1.0]])
K_RIGHT = K_LEFT + np.array([[0.0, 0.0, 31.086], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_essential")
    left, right, _ = skdata.stereo_motorcycle()
    # A crop keeps the test fast; the principal points move with it.
    for name, im in (("left.png", left), ("right.png", right)):
        cv2.imwrite(str(d / name), cv2.cvtColor(im[100:400, 100:600], cv2.COLOR_RGB2BGR))
    shift = np.array([[0.0, 0.0, -100.0], [0.0, 0.0, -100.0], [0.0, 0.0, 0.0]])
    k1, k2 = K_LEFT + shift, K_RIGHT + shift
    fs = cv2.FileStorage(str(d / "K.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", k1)
    fs.write("dist_coeffs", np.zeros(5))
    fs.release()
    fs = cv2.FileStorage(str(d / "K2.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("some_matrix", k2)  # not a known node name: the first 3x3 matrix is taken
    fs.release()
    np.savetxt(d / "K.txt", k1)
    np.savetxt(d / "K_comma.txt", k1, delimiter=",")
    np.savetxt(d / "bad.txt", np.eye(2))
    # Correspondences in a file: a synthetic scene with the known pose.
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, (200, 2)), rng.uniform(4, 8, 200)]
    R = cv2.Rodrigues(np.array([0.02, -0.05, 0.01]))[0]
    t = np.array([0.5, 0.1, 0.05])
    Y = X @ R.T + t
    u1 = (X / X[:, 2:]) @ k1.T
    u2 = (Y / Y[:, 2:]) @ k1.T
    np.savez(d / "matches.npz", src=u1[:, :2] + rng.normal(0, 0.3, (200, 2)),
             dst=u2[:, :2] + rng.normal(0, 0.3, (200, 2)))
    return d, R, t / np.linalg.norm(t)


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _angle(R1, R2) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(np.asarray(R1).T @ R2) - 1) / 2, -1, 1))))


def test_essential_images_two_cameras(capsys, files):
    d, _, _ = files
    code, out, err = run(capsys, "essential", d / "left.png", d / "right.png",
                         "--camera", d / "K.yaml", "--camera2", d / "K2.yml", "--json")
    assert code == 0, err
    res = json.loads(out)
    assert res["status"] == "ok" and res["task"] == "essential"
    assert np.asarray(res["matrix"]).shape == (3, 3)
    # The rectified pair: R = I, t along the baseline (x-axis).
    assert _angle(res["R"], np.eye(3)) < 1.0
    t = np.asarray(res["t"])
    assert abs(abs(t[0]) - 1.0) < 0.01
    assert res["inliers"] > 0.5 * res["matches"]
    assert res["quality"]["verdict"] == "reliable"


def test_essential_text_camera_and_outputs(capsys, files, tmp_path):
    d, _, _ = files
    out_png, out_yml = tmp_path / "m.png", tmp_path / "E.yml"
    code, out, err = run(capsys, "essential", d / "left.png", d / "right.png",
                         "--camera", d / "K_comma.txt", "--save-matrix", out_yml, "--out", out_png)
    assert code == 0, err
    assert out.startswith("E =") and "R =" in out and "t = [" in out
    fs = cv2.FileStorage(str(out_yml), cv2.FILE_STORAGE_READ)
    E = fs.getNode("E").mat()
    fs.release()
    assert E.shape == (3, 3)
    assert out_png.exists() or "matplotlib" in err


def test_essential_correspondence_file_known_pose(capsys, files):
    d, R, t = files
    code, out, err = run(capsys, "essential", d / "matches.npz", "--camera", d / "K.txt",
                         "--json", "--seed", "3")
    assert code == 0, err
    res = json.loads(out)
    assert _angle(res["R"], R) < 1.0
    assert np.degrees(np.arccos(min(1.0, abs(float(np.dot(res["t"], t)))))) < 3.0
    # Same seed, same answer.
    code2, out2, _ = run(capsys, "essential", d / "matches.npz", "--camera", d / "K.txt",
                         "--json", "--seed", "3")
    res2 = json.loads(out2)
    assert code2 == 0 and res2["matrix"] == res["matrix"] and res2["inliers"] == res["inliers"]


def test_essential_usage_and_errors(capsys, files):
    d, _, _ = files
    code, _, err = run(capsys, "essential", d / "left.png", d / "right.png")
    assert code == 2 and "--camera" in err
    code, _, err = run(capsys, "essential", d / "left.png", "--camera", d / "K.txt")
    assert code == 2 and "two images" in err
    code, _, err = run(capsys, "essential", d / "left.png", d / "right.png",
                       "--camera", d / "bad.txt")
    assert code == 1 and "3x3" in err and "Traceback" not in err
    code, _, err = run(capsys, "essential", d / "left.png", d / "right.png",
                       "--camera", d / "missing.yaml")
    assert code == 1 and "no such camera file" in err
    code, _, err = run(capsys, "essential", d / "left.png", d / "right.png",
                       "--camera", d / "K.txt", "--threshold", "-1")
    assert code == 2


def test_load_camera_forms(files):
    d, _, _ = files
    K, dist = load_camera(str(d / "K.yaml"))
    assert K.shape == (3, 3) and dist is None  # all-zero distortion is no distortion
    K2, _ = load_camera(str(d / "K2.yml"))
    assert K2[0, 2] == pytest.approx(K[0, 2] + 31.086)
    Kt, _ = load_camera(str(d / "K.txt"))
    assert np.allclose(Kt, K)
    with pytest.raises(LoadError, match="3x3"):
        load_camera(str(d / "bad.txt"))
