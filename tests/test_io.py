"""File loaders: valid files, broken files, and a fuzz that every failure is a LoadError."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scgp_robust.io import LoadError, load_image, load_point_cloud, save_point_cloud

skio = pytest.importorskip("skimage.io")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Small valid files of every supported kind."""
    d = tmp_path_factory.mktemp("io")
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (50, 3))
    img = (rng.uniform(0, 255, (40, 60, 3))).astype(np.uint8)
    skio.imsave(d / "rgb.png", img, check_contrast=False)
    skio.imsave(d / "gray.jpg", img[..., 0], check_contrast=False)
    save_point_cloud(d / "bin.ply", pts, colors=rng.uniform(0, 1, (50, 3)), labels=np.arange(50))
    header = "ply\nformat ascii 1.0\nelement vertex 50\nproperty float x\nproperty float y\n"
    header += "property float z\nelement face 0\nproperty list uchar int vertex_indices\n"
    rows = "\n".join(" ".join(f"{v:.6f}" for v in p) for p in pts)
    (d / "ascii.ply").write_text(header + "end_header\n" + rows + "\n")
    np.savetxt(d / "pts.xyz", pts)
    np.savetxt(d / "pts.csv", pts, delimiter=",", header="x,y,z", comments="")
    np.savetxt(d / "pts.txt", np.c_[pts, np.ones(50)])  # extra columns are ignored
    return d, pts, img


def test_images(files):
    d, _, img = files
    for backend in ("auto", "pillow"):
        gray = load_image(d / "rgb.png", backend=backend)
        assert gray.shape == img.shape[:2] and gray.dtype == np.uint8
        expected = img.astype(float) @ [0.299, 0.587, 0.114]
        # libpng's integer luma (what cv2.imread does for PNG) truncates.
        assert np.abs(gray.astype(float) - expected).max() < 1.01
    assert load_image(str(d / "gray.jpg")).shape == (40, 60)


@pytest.mark.parametrize("fmt", ["png", "jpg", "webp"])
@pytest.mark.parametrize("backend", ["auto", "opencv", "pillow"])
def test_images_read_as_cv2_imread_with_exif_orientation(tmp_path, fmt, backend):
    """One answer whatever is installed: the EXIF-rotated frame of cv2.imread."""
    cv2 = pytest.importorskip("cv2")
    from PIL import Image

    rng = np.random.default_rng(3)
    rgb = cv2.GaussianBlur(rng.uniform(0, 255, (48, 80, 3)).astype(np.uint8), (5, 5), 1.5)
    im = Image.fromarray(rgb)
    exif = im.getexif()
    exif[0x0112] = 6  # orientation: rotate 90 degrees clockwise to display
    path = tmp_path / f"rotated.{fmt}"
    im.save(path, exif=exif.tobytes(), **({"quality": 90} if fmt == "jpg" else {}))
    expected = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert expected.shape == (80, 48)  # cv2 applies the orientation
    got = load_image(path, backend=backend)
    assert got.shape == expected.shape and got.dtype == np.uint8
    exact = backend != "pillow" or fmt in ("png", "jpg")
    tol = 0 if exact else 1  # documented: within one grey level for other formats
    assert np.abs(got.astype(int) - expected).max() <= tol


def test_image_backend_is_checked(files):
    with pytest.raises(ValueError, match="backend"):
        load_image(files[0] / "rgb.png", backend="skimage")


@pytest.mark.parametrize("name", ["bin.ply", "ascii.ply", "pts.xyz", "pts.csv", "pts.txt"])
def test_point_clouds(files, name):
    d, pts, _ = files
    got = load_point_cloud(d / name)
    assert got.shape == (50, 3) and got.dtype == np.float64
    np.testing.assert_allclose(got, pts, atol=1e-5)


def test_ply_colors_and_open3d_backend(files):
    d, pts, _ = files
    got, colors = load_point_cloud(d / "bin.ply", return_colors=True)
    assert colors.shape == (50, 3) and 0 <= colors.min() and colors.max() <= 1
    pytest.importorskip("open3d")
    np.testing.assert_allclose(load_point_cloud(d / "bin.ply", backend="open3d"), pts, atol=1e-6)


def test_pcd(files, tmp_path):
    o3d = pytest.importorskip("open3d")
    _, pts, _ = files
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.io.write_point_cloud(str(tmp_path / "c.pcd"), pcd)
    np.testing.assert_allclose(load_point_cloud(tmp_path / "c.pcd"), pts, atol=1e-6)


def _broken(tmp_path, files):
    d, _, _ = files
    raw_ply = (d / "bin.ply").read_bytes()
    raw_ascii = (d / "ascii.ply").read_bytes()
    raw_png = (d / "rgb.png").read_bytes()
    cases = {
        "empty.ply": b"",
        "truncated.ply": raw_ply[:-7],
        "header_only.ply": raw_ply[: raw_ply.index(b"end_header")],
        "truncated_ascii.ply": raw_ascii[: len(raw_ascii) // 2],
        "garbage.ply": os.urandom(300),
        "noxyz.ply": b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float q\nend_header\n1\n",
        "garbage.xyz": b"hello world\nfoo bar baz\n",
        "binary.csv": os.urandom(200),
        "two_columns.xyz": b"1 2\n3 4\n",
        "nan.xyz": b"1 2 nan\n",
        "garbage.pcd": os.urandom(100),
        "cloud.obj": b"v 1 2 3\n",
        "garbage.png": os.urandom(200),
        "truncated.png": raw_png[: len(raw_png) // 2],
        "empty.png": b"",
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    return cases


def test_broken_files_raise_load_error(tmp_path, files):
    for name in _broken(tmp_path, files):
        loader = load_image if name.endswith(".png") else load_point_cloud
        with pytest.raises(LoadError) as info:
            loader(tmp_path / name)
        message = str(info.value)
        assert "\n" not in message and name in message
    with pytest.raises(LoadError, match="no such file"):
        load_point_cloud(tmp_path / "missing.ply")
    with pytest.raises(LoadError, match="no such file"):
        load_image(tmp_path / "missing.png")
    with pytest.raises(LoadError, match="not a regular file"):
        load_image(tmp_path)
    assert issubclass(LoadError, ValueError)


def test_truncated_ply_with_open3d_backend_is_an_error(tmp_path, files):
    """Open3D alone returns a partial cloud for a cut file; the header check catches it."""
    pytest.importorskip("open3d")
    d, _, _ = files
    raw = (d / "bin.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(raw[:-20])
    with pytest.raises(LoadError, match="truncated"):
        load_point_cloud(tmp_path / "cut.ply")


def test_save_point_cloud_validates(tmp_path):
    with pytest.raises(ValueError):
        save_point_cloud(tmp_path / "x.ply", np.zeros((3, 2)))
    with pytest.raises(ValueError):
        save_point_cloud(tmp_path / "x.ply", np.zeros((3, 3)), labels=np.zeros(2))


_FUZZ = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@_FUZZ
@given(data=st.binary(min_size=0, max_size=400), suffix=st.sampled_from(
    [".ply", ".xyz", ".csv", ".txt", ".pcd", ".png", ".jpg"]))
def test_fuzz_random_bytes(tmp_path_factory, data, suffix):
    path = tmp_path_factory.mktemp("fuzz") / f"f{suffix}"
    path.write_bytes(data)
    loader = load_image if suffix in (".png", ".jpg") else load_point_cloud
    try:
        out = loader(path)
    except LoadError as exc:
        assert "\n" not in str(exc)
    else:  # random bytes can be a valid text table; then the result is well formed
        assert out.ndim == 2 and np.all(np.isfinite(out.astype(float)))


@_FUZZ
@given(cut=st.floats(0.0, 0.999), which=st.sampled_from(["bin.ply", "ascii.ply", "rgb.png",
                                                         "pts.csv"]))
def test_fuzz_truncations(tmp_path_factory, files, cut, which):
    d, pts, _ = files
    raw = (d / which).read_bytes()
    path = tmp_path_factory.mktemp("cut") / which
    path.write_bytes(raw[: int(cut * len(raw))])
    loader = load_image if which.endswith(".png") else load_point_cloud
    try:
        out = loader(path)
    except LoadError:
        return
    # A text table cut at a line end is a valid, shorter table.
    assert which == "pts.csv" and out.shape[1] == 3 and len(out) < len(pts) + 1


@_FUZZ
@given(pos=st.integers(0, 10_000), byte=st.integers(0, 255))
def test_fuzz_corrupted_ply_header(tmp_path_factory, files, pos, byte):
    d, _, _ = files
    raw = bytearray((d / "bin.ply").read_bytes())
    end = raw.index(b"end_header") + len(b"end_header")
    raw[pos % end] = byte
    path = tmp_path_factory.mktemp("hdr") / "c.ply"
    path.write_bytes(bytes(raw))
    try:
        out = load_point_cloud(path)
    except LoadError:
        return
    assert out.shape[1] == 3


# --------------------------------------------------------------------------- correspondences


def test_correspondences_npz_and_csv(tmp_path):
    from scgp_robust.io import load_correspondences

    rng = np.random.default_rng(3)
    src, dst, scores = rng.uniform(0, 100, (20, 2)), rng.uniform(0, 100, (20, 2)), rng.random(20)
    np.savez(tmp_path / "m.npz", src=src.astype(np.float32), dst=dst[:, None, :], scores=scores)
    np.savez(tmp_path / "plain.npz", src=src.astype(int), dst=dst)
    np.savetxt(tmp_path / "m.csv", np.c_[src, dst, scores], delimiter=",")
    np.savetxt(tmp_path / "plain.csv", np.c_[src, dst], delimiter=",")
    # A header names the columns, in any order.
    np.savetxt(tmp_path / "named.csv", np.c_[scores, dst, src], delimiter=",",
               header="score,x2,y2,x1,y1", comments="")
    (tmp_path / "empty.csv").write_text("# nothing matched\n")
    a, b, s = load_correspondences(tmp_path / "m.npz", dim=2)
    assert a.dtype == b.dtype == s.dtype == np.float64
    np.testing.assert_array_equal(a, src.astype(np.float32))
    np.testing.assert_array_equal(b, dst)
    np.testing.assert_array_equal(s, scores)
    a, b, s = load_correspondences(tmp_path / "plain.npz", dim=2)
    np.testing.assert_array_equal(a, src.astype(int))
    assert s is None
    for name, with_scores in (("m.csv", True), ("plain.csv", False), ("named.csv", True)):
        a, b, s = load_correspondences(tmp_path / name, dim=2)
        np.testing.assert_allclose(a, src, rtol=1e-15)
        np.testing.assert_allclose(b, dst, rtol=1e-15)
        assert (s is not None) == with_scores
    a, b, s = load_correspondences(tmp_path / "empty.csv", dim=2)
    assert a.shape == b.shape == (0, 2) and s is None
    P = rng.normal(size=(9, 3))
    np.savetxt(tmp_path / "p.csv", np.c_[P, P + 1], delimiter=",",
               header="x1,y1,z1,x2,y2,z2", comments="")
    a, b, _ = load_correspondences(tmp_path / "p.csv", dim=3)
    np.testing.assert_allclose(b - a, 1.0, rtol=1e-12)


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("missing.npz", None, "no such file"),
        ("garbage.npz", b"\x00 not a zip", "not a zip archive"),
        ("truncated.npz", b"PK\x03\x04 cut", "not a readable .npz"),
        ("nodst.npz", {"src": np.zeros((4, 2))}, "no array 'dst'"),
        ("pickled.npz", {"src": np.array([None] * 4), "dst": np.zeros((4, 2))},
         "not a readable .npz"),
        ("shape.npz", {"src": np.zeros((4, 3)), "dst": np.zeros((4, 3))}, r"expected \(N, 2\)"),
        ("lengths.npz", {"src": np.zeros((4, 2)), "dst": np.zeros((5, 2))}, "src has 4 points"),
        ("nan.npz", {"src": np.full((4, 2), np.nan), "dst": np.zeros((4, 2))}, "NaN"),
        ("text.npz", {"src": np.array([["a", "b"]] * 4), "dst": np.zeros((4, 2))}, "numbers"),
        ("scores.npz", {"src": np.zeros((4, 2)), "dst": np.zeros((4, 2)),
                        "scores": np.zeros(3)}, "one per match"),
        ("width.csv", "1,2,3\n", "has 3 columns"),
        ("ragged.csv", "1,2,3,4\n1,2,3\n", "line 2 has 3 columns"),
        ("word.csv", "1,2,3,4\n1,2,x,4\n", "line 2 holds a value that is not a number"),
        ("header.csv", "a,b,c,d\n1,2,3,4\n", "expected the columns x1,y1,x2,y2"),
        ("latin1.csv", "x1,y1,x2,y2\n\xe9".encode("latin-1"), "not a readable CSV"),
        ("m.txt", "1,2,3,4\n", "not '.txt'"),
    ],
)
def test_bad_correspondence_files(tmp_path, name, content, match):
    from scgp_robust.io import load_correspondences

    path = tmp_path / name
    if isinstance(content, dict):
        with open(path, "wb") as fh:  # object arrays need pickles, which the reader refuses
            np.savez(fh, **content)
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(LoadError, match=match):
        load_correspondences(path, dim=2)
