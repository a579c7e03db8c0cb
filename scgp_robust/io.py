"""File loaders and writers for the command-line tool and the demo.

Every loader raises `LoadError` (a ``ValueError``) with a one-line message
for a missing, empty, truncated or garbage file, and never another
exception type, so that the CLI can turn any bad file into "exit code 1
and one line on stderr".

* Images (`load_image`): any format Pillow (through scikit-image) or
  OpenCV reads, returned as a grayscale ``uint8`` array.
* Point clouds (`load_point_cloud`): ``.ply`` (ascii, binary little or big
  endian), ``.pcd`` (Open3D), ``.xyz`` / ``.txt`` / ``.csv`` (text, the first
  three columns are x, y, z).
* Correspondences (`load_correspondences`): ``.npz`` with arrays ``src``,
  ``dst`` and optionally ``scores``, or a CSV of coordinates.
* `save_point_cloud` writes a binary PLY with optional colours and labels,
  with numpy only (so ``plane --out`` works without Open3D).

PLY files are read by a small strict numpy parser first: it checks the
header and that the file holds every vertex it announces, which Open3D's
reader does not report (it prints a warning on stdout, where it would
corrupt ``--json`` output, and returns a partial or empty cloud). Layouts
the parser does not handle (list properties before the vertices) go to
Open3D when it is installed.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "LoadError",
    "load_image",
    "load_point_cloud",
    "save_point_cloud",
    "check_point_cloud_suffix",
    "POINT_CLOUD_SUFFIXES",
    "IMAGE_BACKENDS",
    "load_correspondences",
    "CORRESPONDENCE_SUFFIXES",
]

#: File name endings `load_point_cloud` reads and `save_point_cloud` writes.
POINT_CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".txt", ".csv")

# PLY scalar types -> numpy type codes (without byte order).
_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
# A header longer than this is not a PLY header (guards against reading a
# huge garbage file line by line).
_MAX_HEADER_BYTES = 1 << 16


class LoadError(ValueError):
    """A file could not be read: missing, empty, truncated or not of the expected kind."""


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _check_file(path: Any) -> Path:
    """Return ``path`` as a Path to an existing, non-empty regular file."""
    try:
        p = Path(os.fspath(path))
    except TypeError:
        raise LoadError(f"expected a file path, got {type(path).__name__}") from None
    if not p.exists():
        raise LoadError(f"{p}: no such file")
    if not p.is_file():
        raise LoadError(f"{p}: not a regular file")
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise LoadError(f"{p}: cannot read ({_one_line(exc)})") from None
    if size == 0:
        raise LoadError(f"{p}: file is empty")
    return p


# --------------------------------------------------------------------------- images

#: Backends `load_image` accepts.
IMAGE_BACKENDS = ("auto", "opencv", "pillow")


def _looks_truncated(raw: bytes) -> bool:
    """True for a PNG without its IEND chunk or a JPEG without its end marker.

    OpenCV's decoders print libpng/libjpeg warnings on stderr and may return
    a partial image for such files, so they are refused before decoding.
    """
    tail = raw[-64:]
    if raw.startswith(b"\x89PNG\r\n\x1a\n"):
        return b"IEND" not in tail
    if raw.startswith(b"\xff\xd8\xff"):
        return b"\xff\xd9" not in tail
    return False


def _to_gray_uint8(img: np.ndarray, p: Path) -> np.ndarray:
    """A decoded array as grayscale uint8 (only for arrays not decoded as gray)."""
    img = np.asarray(img)
    if img.dtype == object or img.ndim not in (2, 3) or img.size == 0:
        raise LoadError(f"{p}: not an image (decoded array of shape {img.shape})")
    if img.dtype == np.uint16:
        # cv2.imread(..., IMREAD_GRAYSCALE) keeps the high byte of 16-bit images.
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 3:
        if img.shape[2] in (3, 4):
            rgb = img[..., :3].astype(np.int64)
            # OpenCV's fixed-point ITU-R 601 luma (cv2.cvtColor RGB2GRAY).
            img = (rgb @ np.array([4899, 9617, 1868]) + 8192) >> 14
        elif img.shape[2] == 1:
            img = img[..., 0]
        else:
            raise LoadError(f"{p}: unsupported image with {img.shape[2]} channels")
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def _read_opencv(cv2: Any, raw: bytes) -> np.ndarray | None:
    try:
        # imdecode (unlike imread) also reads non-ASCII paths on Windows; both
        # apply the EXIF orientation and decode to gray the same way.
        img = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    except Exception:  # cv2.error for some malformed headers
        return None
    if img is None or not img.size:
        return None
    return np.ascontiguousarray(img)


def _read_pillow(raw: bytes, p: Path) -> np.ndarray:
    """Decode with Pillow as ``cv2.imread(path, cv2.IMREAD_GRAYSCALE)`` would.

    The EXIF orientation is applied (as OpenCV does), JPEGs are decoded to
    gray by libjpeg itself (``draft``), PNGs through libpng's integer luma
    and other formats through OpenCV's: the result equals OpenCV's for PNG
    and JPEG, and is within one grey level of it otherwise.
    """
    import io as _io

    from PIL import Image, ImageOps

    with Image.open(_io.BytesIO(raw)) as im:
        fmt = im.format
        if fmt == "JPEG" and im.mode in ("RGB", "YCbCr", "L"):
            im.draft("L", im.size)
        im.load()
        im = ImageOps.exif_transpose(im)
        if im.mode == "P" or im.mode == "PA" or im.mode == "LA":
            im = im.convert("RGBA" if "A" in im.mode or "transparency" in im.info else "RGB")
        elif im.mode == "CMYK" or im.mode == "YCbCr":
            im = im.convert("RGB")
        arr = np.asarray(im)
    if fmt == "PNG" and arr.ndim == 3 and arr.dtype == np.uint8:
        rgb = arr[..., :3].astype(np.int64)
        # libpng's png_set_rgb_to_gray with OpenCV's 0.299 / 0.587 weights.
        return ((rgb @ np.array([9797, 19234, 3737])) >> 15).astype(np.uint8)
    if arr.dtype == np.int32 and arr.ndim == 2:  # Pillow's "I" mode for 16-bit files
        arr = np.clip(arr, 0, 65535).astype(np.uint16)
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    return _to_gray_uint8(arr, p)


def load_image(path: str | os.PathLike, *, backend: str = "auto") -> np.ndarray:
    """Read an image file as a grayscale ``uint8`` array, as ``cv2.imread`` does.

    The result is ``cv2.imread(path, cv2.IMREAD_GRAYSCALE)`` whichever
    optional libraries are installed: the EXIF orientation is applied, so a
    homography estimated on it is in the frame of ``cv2.warpPerspective``
    applied to ``cv2.imread``'s image. OpenCV decodes when installed;
    without it Pillow decodes and reproduces OpenCV's conversion (equal for
    PNG and JPEG, within one grey level for other formats).

    Parameters
    ----------
    path : str or path-like
    backend : {"auto", "opencv", "pillow"}, default "auto"
        "auto" uses OpenCV when installed, else Pillow.

    Returns
    -------
    ndarray of shape (H, W), uint8

    Raises
    ------
    LoadError
        When the file is missing, empty, truncated or not an image, or no
        image library is installed.
    """
    if backend not in IMAGE_BACKENDS:
        raise ValueError(f"backend must be one of {IMAGE_BACKENDS}, got {backend!r}.")
    p = _check_file(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise LoadError(f"{p}: cannot read ({_one_line(exc)})") from None
    if _looks_truncated(raw):
        raise LoadError(f"{p}: image file is truncated")
    cv2 = None
    if backend != "pillow":
        try:
            import cv2
        except ImportError:
            if backend == "opencv":
                raise LoadError(
                    f"{p}: backend 'opencv' needs OpenCV (pip install 'scgp_robust[opencv]')"
                ) from None
    if cv2 is not None:
        img = _read_opencv(cv2, raw)
        if img is None:
            raise LoadError(f"{p}: not a readable image (OpenCV cannot decode it)")
        return img
    try:
        import PIL  # noqa: F401 - only to report a missing Pillow clearly
    except ImportError:
        raise LoadError(
            f"{p}: reading images needs OpenCV or Pillow "
            "(pip install 'scgp_robust[opencv]' or 'scgp_robust[demo]')"
        ) from None
    try:
        return _read_pillow(raw, p)
    except LoadError:
        raise
    except Exception as exc:  # Pillow raises many types for bad files
        message = _one_line(exc)
        if "truncated" in message:
            raise LoadError(f"{p}: image file is truncated") from None
        if message.startswith("cannot identify image file"):
            message = "unknown image format"
        raise LoadError(f"{p}: not a readable image ({message})") from None


# --------------------------------------------------------------------------- point clouds


def _finish_points(points: Any, p: Path) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise LoadError(f"{p}: expected at least 3 columns (x, y, z), got shape {pts.shape}")
    pts = np.ascontiguousarray(pts[:, :3])
    if pts.shape[0] == 0:
        raise LoadError(f"{p}: the point cloud holds no points")
    if not np.all(np.isfinite(pts)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(pts), axis=1)))
        raise LoadError(f"{p}: {bad} point(s) have NaN or infinite coordinates")
    return pts


def _parse_ply_header(raw: bytes, p: Path) -> tuple[str, list, int]:
    """Return (format, elements, data offset); elements are (name, count, properties)."""
    if not raw.startswith(b"ply"):
        raise LoadError(f"{p}: not a PLY file (no 'ply' magic)")
    end = raw.find(b"end_header", 0, _MAX_HEADER_BYTES)
    if end < 0:
        raise LoadError(f"{p}: PLY header has no end_header line (truncated or not PLY)")
    nl = raw.find(b"\n", end)
    if nl < 0:
        raise LoadError(f"{p}: PLY file ends right after its header")
    try:
        header = raw[:end].decode("ascii")
    except UnicodeDecodeError:
        raise LoadError(f"{p}: PLY header is not ASCII text") from None
    fmt = None
    elements: list[tuple[str, int, list]] = []
    for line in header.splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            try:
                count = int(words[2])
            except ValueError:
                raise LoadError(f"{p}: bad PLY element line {line!r}") from None
            if count < 0:
                raise LoadError(f"{p}: negative element count in {line!r}")
            elements.append((words[1], count, []))
        elif words[0] == "property" and elements:
            if len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            elif len(words) == 5 and words[1] == "list":
                elements[-1][2].append((words[4], "list"))
            else:
                raise LoadError(f"{p}: bad PLY property line {line!r}")
        else:
            raise LoadError(f"{p}: unexpected PLY header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise LoadError(f"{p}: unknown PLY format {fmt!r}")
    return fmt, elements, nl + 1


class _Unsupported(Exception):
    """A valid PLY layout the numpy parser does not read (handed to Open3D)."""


def _read_ply_numpy(p: Path, want: bool) -> tuple[np.ndarray, dict | None]:
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise LoadError(f"{p}: cannot read ({_one_line(exc)})") from None
    fmt, elements, offset = _parse_ply_header(raw, p)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise LoadError(f"{p}: PLY file has no vertex element")
    vi = names.index("vertex")
    _, count, props = elements[vi]
    pnames = [n for n, _ in props]
    if not {"x", "y", "z"} <= set(pnames):
        raise LoadError(f"{p}: PLY vertices lack x, y, z properties")
    before = elements[:vi]
    if any(t == "list" for _, t in props) or any(
        t == "list" for e in before for _, t in e[2]
    ):
        raise _Unsupported
    if fmt == "ascii":
        lines = raw[offset:].split(b"\n")
        skip = sum(e[1] for e in before)
        rows = [ln for ln in lines[skip : skip + count]]
        # Every vertex line must be complete: a line cut short (with no newline
        # after it) may still parse, with a digit missing, so it is an error.
        if len(rows) < count or len(lines) <= skip + count or (count and not rows[-1].strip()):
            raise LoadError(f"{p}: PLY file is truncated (expected {count} vertices)")
        try:
            table = np.array(
                [np.array(r.split(), dtype=np.float64) for r in rows], dtype=np.float64
            )
        except (ValueError, UnicodeDecodeError):
            raise LoadError(f"{p}: PLY vertex data is not numeric") from None
        if count and (table.ndim != 2 or table.shape[1] != len(props)):
            raise LoadError(f"{p}: PLY vertex rows do not have {len(props)} values")
        table = table.reshape(count, len(props))
        # Integer columns in their declared type; float ones keep the text's
        # full float64 precision even when declared "float".
        cols = {n: table[:, i] if t.startswith("f") else table[:, i].astype(t)
                for i, (n, t) in enumerate(props)}
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        for e in before:
            offset += e[1] * int(np.dtype([(n, order + t) for n, t in e[2]]).itemsize)
        dtype = np.dtype([(n, order + t) for n, t in props])
        need = count * dtype.itemsize
        if len(raw) < offset + need:
            raise LoadError(
                f"{p}: PLY file is truncated (expected {count} vertices, "
                f"{need} bytes of vertex data, found {max(len(raw) - offset, 0)})"
            )
        arr = np.frombuffer(raw, dtype=dtype, count=count, offset=offset)
        cols = {n: arr[n].astype(arr.dtype[n].newbyteorder("=")) for n in pnames}
    points = _finish_points(np.column_stack([cols["x"], cols["y"], cols["z"]]), p)
    return points, (_split_attributes(cols) if want else None)


def _split_attributes(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-point columns (other than x, y, z) as ``colors``, ``normals`` and the rest."""
    cols = {k: np.asarray(v) for k, v in cols.items() if k not in ("x", "y", "z")}
    out: dict[str, np.ndarray] = {}
    if {"nx", "ny", "nz"} <= set(cols):
        out["normals"] = np.column_stack([cols.pop(k) for k in ("nx", "ny", "nz")]).astype(
            np.float64
        )
    if {"red", "green", "blue"} <= set(cols):
        rgb = np.column_stack([cols.pop(k) for k in ("red", "green", "blue")])
        if np.issubdtype(rgb.dtype, np.integer):
            rgb = rgb / float(np.iinfo(rgb.dtype).max)  # uchar 0..255, ushort 0..65535
        else:
            rgb = rgb.astype(np.float64)
            if rgb.max(initial=0) > 1:  # float colours written on a 0..255 scale
                rgb = rgb / 255.0
        out["colors"] = rgb
    out.update(cols)
    return out


def _read_open3d(p: Path, want: bool) -> tuple[np.ndarray, dict | None]:
    try:
        import open3d as o3d
    except ImportError:
        raise LoadError(
            f"{p}: reading {p.suffix} files needs open3d (pip install 'scgp_robust[open3d]')"
        ) from None
    # Open3D reports read errors as printed warnings and an empty cloud:
    # silence the print (it would corrupt --json output), check emptiness.
    with _quiet_open3d(o3d):
        try:
            pcd = o3d.io.read_point_cloud(str(p), format="auto")
        except Exception as exc:
            raise LoadError(f"{p}: cannot read point cloud ({_one_line(exc)})") from None
        points = np.asarray(pcd.points)
        if points.size == 0:
            raise LoadError(f"{p}: not a readable point cloud (no points, truncated or garbage)")
        attrs: dict | None = None
        if want:
            attrs = {}
            if pcd.has_normals():
                attrs["normals"] = np.asarray(pcd.normals).copy()
            if pcd.has_colors():
                attrs["colors"] = np.asarray(pcd.colors).copy()
            attrs.update(_open3d_extra_fields(o3d, p, len(points)))
    return _finish_points(points, p), attrs


def _open3d_extra_fields(o3d: Any, p: Path, n: int) -> dict[str, np.ndarray]:
    """Scalar per-point fields (e.g. PCD ``intensity``, ``label``) the legacy reader drops."""
    try:
        tpcd = o3d.t.io.read_point_cloud(str(p))
        keys = [k for k in tpcd.point if k not in ("positions", "colors", "normals")]
        fields = {k: tpcd.point[k].numpy() for k in keys}
    except Exception:  # an Open3D without the tensor API: points, colours, normals only
        return {}
    out = {}
    for k, v in fields.items():
        v = np.asarray(v)
        if v.shape[0] == n and (v.ndim == 1 or (v.ndim == 2 and v.shape[1] == 1)):
            out[k] = v.reshape(n)
    return out


class _quiet_open3d:
    """Lower Open3D's console verbosity to errors-only for a block."""

    def __init__(self, o3d: Any) -> None:
        self.o3d = o3d
        self.level = None

    def __enter__(self) -> None:
        util = self.o3d.utility
        try:
            self.level = util.get_verbosity_level()
            util.set_verbosity_level(util.VerbosityLevel.Error)
        except Exception:  # very old Open3D: leave its logging alone
            self.level = None

    def __exit__(self, *exc: object) -> None:
        if self.level is not None:
            self.o3d.utility.set_verbosity_level(self.level)


def _read_text(p: Path, want: bool = False) -> tuple[np.ndarray, dict | None]:
    delimiter = "," if p.suffix.lower() == ".csv" else None
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise LoadError(f"{p}: not a text file of x y z columns") from None
    except OSError as exc:
        raise LoadError(f"{p}: cannot read ({_one_line(exc)})") from None
    if "\x00" in text:
        raise LoadError(f"{p}: not a text file of x y z columns (binary data)")
    all_lines = [ln for ln in text.splitlines() if ln.strip()]
    lines = [ln for ln in all_lines if not ln.lstrip().startswith("#")]
    if not lines:
        raise LoadError(f"{p}: holds no points")

    def parse(rows: list[str]) -> np.ndarray:
        out = np.loadtxt(rows, delimiter=delimiter, dtype=np.float64, ndmin=2)
        return out

    header = None
    if all_lines[0].lstrip().startswith("#"):
        header = all_lines[0].lstrip()[1:]
    try:
        table = parse(lines)
    except ValueError:
        # One header line of column names is common in .csv/.txt exports.
        try:
            table = parse(lines[1:]) if len(lines) > 1 else None
            header = lines[0]
        except ValueError:
            table = None
        if table is None:
            raise LoadError(
                f"{p}: not a table of numbers (expected rows of x y z"
                f"{', comma separated' if delimiter else ''})"
            ) from None
    points = _finish_points(table, p)
    if not want:
        return points, None
    names = [c.strip() for c in header.split(delimiter)] if header else []
    if len(names) != table.shape[1] or names[:3] != ["x", "y", "z"]:
        # Unnamed extra columns are kept, copied as they are, under their index.
        names = ["x", "y", "z"] + [f"column{i}" for i in range(3, table.shape[1])]
    cols = {}
    for i, name in enumerate(names):
        col = table[:, i]
        if name in _INTEGER_TEXT_COLUMNS and np.all(col == np.rint(col)):
            col = col.astype(np.int32)
        cols[name] = col
    return points, _split_attributes(cols)


# Text columns that `save_point_cloud` writes as integers.
_INTEGER_TEXT_COLUMNS = ("label",)


def load_point_cloud(
    path: str | os.PathLike,
    *,
    return_colors: bool = False,
    return_attributes: bool = False,
    backend: str = "auto",
) -> Any:
    """Read a point cloud file as an ``(N, 3)`` float64 array.

    Parameters
    ----------
    path : str or path-like
        ``.ply``, ``.pcd``, ``.xyz``, ``.txt`` or ``.csv``.
    return_colors : bool, default False
        Also return the RGB colours in [0, 1] (None when the file has none).
    return_attributes : bool, default False
        Also return every other per-point attribute as a dict: ``"colors"``
        ((N, 3) in [0, 1]), ``"normals"`` ((N, 3)) and each further scalar
        property under its name in its stored type (PLY properties such as
        ``intensity`` or ``label``, PCD fields; the extra columns of a text
        file under their header names, or ``column3``, ``column4``, ...).
        Used to write a result with everything the input had.
    backend : {"auto", "numpy", "open3d"}, default "auto"
        PLY reader: "auto" uses the strict numpy parser and falls back to
        Open3D for layouts it does not handle; "open3d" forces Open3D (still
        checked for emptiness). ``.pcd`` always needs Open3D.

    Returns
    -------
    points : ndarray of shape (N, 3), float64
    colors : ndarray of shape (N, 3) or None
        Only with ``return_colors=True``.
    attributes : dict of str to ndarray
        Only with ``return_attributes=True`` (last).

    Raises
    ------
    LoadError
        Missing, empty, truncated, garbage or unsupported file.
    """
    if backend not in ("auto", "numpy", "open3d"):
        raise ValueError(f"backend must be 'auto', 'numpy' or 'open3d', got {backend!r}.")
    p = _check_file(path)
    suffix = p.suffix.lower()
    want = return_colors or return_attributes
    try:
        if suffix == ".ply":
            if backend == "open3d":
                points, attrs = _read_open3d(p, want)
            else:
                try:
                    points, attrs = _read_ply_numpy(p, want)
                except _Unsupported:
                    if backend == "numpy":
                        raise LoadError(
                            f"{p}: PLY layout with list properties before the vertices "
                            "needs the open3d backend"
                        ) from None
                    points, attrs = _read_open3d(p, want)
        elif suffix == ".pcd":
            points, attrs = _read_open3d(p, want)
        elif suffix in (".xyz", ".txt", ".csv"):
            points, attrs = _read_text(p, want)
        else:
            raise LoadError(
                f"{p}: unknown point cloud type {suffix or '(no suffix)'!r}; "
                f"expected one of {', '.join(POINT_CLOUD_SUFFIXES)}"
            )
    except LoadError:
        raise
    except (MemoryError, RecursionError, ValueError, OSError, TypeError, IndexError) as exc:
        # Last line of defence: a parser bug or an odd file must still be a LoadError.
        raise LoadError(f"{p}: cannot read point cloud ({_one_line(exc)})") from None
    out: list[Any] = [points]
    if return_colors:
        out.append(attrs.get("colors") if attrs else None)
    if return_attributes:
        out.append(attrs or {})
    return out[0] if len(out) == 1 else tuple(out)


def check_point_cloud_suffix(path: str | os.PathLike) -> str:
    """Return the lower-case suffix of an output path, or raise for an unknown one.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    str
        One of `POINT_CLOUD_SUFFIXES`.

    Raises
    ------
    ValueError
        For any other suffix (the CLI checks ``--out`` with it before computing).
    """
    suffix = Path(os.fspath(path)).suffix.lower()
    if suffix not in POINT_CLOUD_SUFFIXES:
        raise ValueError(
            f"cannot write a point cloud as {suffix or '(no suffix)'!r}: "
            f"the file name must end in one of {', '.join(POINT_CLOUD_SUFFIXES)}"
        )
    return suffix


# PLY has no 64-bit integers: they are stored as int (after a range check) or double.
_PLY_WRITE_TYPES = {
    "i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
    "f4": "float", "f8": "double",
}


def _storable(name: str, values: Any, n: int) -> np.ndarray:
    """A per-point attribute as a 1-D array of a type every writer stores exactly."""
    v = np.asarray(values)
    if v.shape != (n,):
        raise ValueError(f"attribute {name!r} must have shape ({n},), got {v.shape}.")
    if v.dtype == bool:
        return v.astype(np.uint8)
    if v.dtype.kind in "iu" and v.dtype.itemsize == 8:
        if n == 0 or (v.min() >= np.iinfo(np.int32).min and v.max() <= np.iinfo(np.int32).max):
            return v.astype(np.int32)
        return v.astype(np.float64)
    if v.dtype.kind == "f" and v.dtype.itemsize not in (4, 8):
        return v.astype(np.float64)
    if v.dtype.kind not in "iuf":
        raise ValueError(f"attribute {name!r} must be numeric, got dtype {v.dtype}.")
    return v.astype(v.dtype.newbyteorder("="))


def save_point_cloud(
    path: str | os.PathLike,
    points: Any,
    *,
    colors: Any = None,
    normals: Any = None,
    labels: Any = None,
    attributes: dict[str, Any] | None = None,
) -> Path:
    """Write a point cloud in the format its file name says: PLY, PCD or text.

    Coordinates and normals are written as float64 whatever the reader
    will do with them, so a cloud in UTM-like coordinates (x ≈ 500 000 m)
    comes back to the last bit. Formats, chosen by the suffix:

    * ``.ply``: binary little-endian PLY (``double x y z``, ``double nx ny nz``,
      ``uchar red green blue``, attributes in their type).
    * ``.pcd``: ASCII PCD v0.7 (``normal_x ...``, packed ``rgb``); ASCII
      because Open3D's binary PCD reader does not read 8-byte fields.
    * ``.xyz``, ``.txt``: whitespace-separated columns after a ``# x y z ...``
      line naming them; ``.csv``: comma-separated with a header line. Colours
      are floats in [0, 1]. Open3D reads the first three columns of ``.xyz``.

    Written with numpy only, so ``plane --out`` works without Open3D.

    Parameters
    ----------
    path : str or path-like
        Output file; its suffix (one of `POINT_CLOUD_SUFFIXES`) picks the format.
    points : array-like of shape (N, 3)
    colors : array-like of shape (N, 3), optional
        RGB in [0, 1] (stored as uchar in PLY and PCD).
    normals : array-like of shape (N, 3), optional
    labels : array-like of shape (N,), optional
        Integer labels stored as an int ``label`` property (e.g. the plane
        index, -1 for unassigned points); replaces a ``label`` in ``attributes``.
    attributes : dict of str to array-like of shape (N,), optional
        Further per-point scalars (e.g. ``intensity``), written in their type
        (bool as uchar, 64-bit integers as int when they fit, else double).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ValueError
        Bad shapes, a non-numeric attribute or an unknown suffix.
    OSError
        The file cannot be written (missing folder, a folder, no permission).
    """
    suffix = check_point_cloud_suffix(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}.")
    n = pts.shape[0]
    cols: dict[str, np.ndarray] = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != (n, 3):
            raise ValueError(f"normals must have shape ({n}, 3), got {nrm.shape}.")
        cols.update(nx=nrm[:, 0], ny=nrm[:, 1], nz=nrm[:, 2])
    col = None
    if colors is not None:
        col = np.asarray(colors, dtype=np.float64)
        if col.shape != (n, 3):
            raise ValueError(f"colors must have shape ({n}, 3), got {col.shape}.")
    extra = {k: _storable(k, v, n) for k, v in (attributes or {}).items()
             if k not in ("colors", "normals")}
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != (n,):
            raise ValueError(f"labels must have shape ({n},), got {lab.shape}.")
        extra["label"] = lab.astype(np.int32)
    clash = set(extra) & {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "rgb"}
    if clash:
        raise ValueError(f"attribute names {sorted(clash)} are reserved for points/normals/colors.")
    out = Path(os.fspath(path))
    if suffix == ".ply":
        _write_ply(out, cols, col, extra)
    elif suffix == ".pcd":
        _write_pcd(out, cols, col, extra)
    else:
        _write_text(out, cols, col, extra, delimiter="," if suffix == ".csv" else " ")
    return out


def _uchar(colors: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(colors * 255.0), 0, 255).astype(np.uint8)


def _write_ply(out: Path, cols: dict, colors: np.ndarray | None, extra: dict) -> None:
    table = dict(cols)
    if colors is not None:
        rgb = _uchar(colors)
        table.update(red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
    table.update(extra)
    fields = [(k, "<" + v.dtype.str[1:]) for k, v in table.items()]
    n = len(cols["x"])
    arr = np.empty(n, dtype=fields)
    for k, v in table.items():
        arr[k] = v
    header = ["ply", "format binary_little_endian 1.0", "comment written by scgp_robust",
              f"element vertex {n}"]
    header += [f"property {_PLY_WRITE_TYPES[t[1:]]} {k}" for k, t in fields]
    header.append("end_header")
    with open(out, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(arr.tobytes())


def _text_format(v: np.ndarray) -> str:
    # %.17g prints every float64 so that it parses back to the same bits.
    return "%d" if v.dtype.kind in "iu" else ("%.9g" if v.dtype.itemsize == 4 else "%.17g")


def _write_columns(fh: Any, table: dict, delimiter: str) -> None:
    # ``table`` always holds x, y, z (the callers build it from the points).
    values = np.column_stack([v.astype(np.float64) if v.dtype.kind == "f" else v.astype(object)
                              for v in table.values()])
    if len(values):
        fmt = delimiter.join(_text_format(v) for v in table.values())
        np.savetxt(fh, values, fmt=fmt, delimiter=delimiter)


def _write_pcd(out: Path, cols: dict, colors: np.ndarray | None, extra: dict) -> None:
    names = {"nx": "normal_x", "ny": "normal_y", "nz": "normal_z"}
    table = {names.get(k, k): v for k, v in cols.items()}
    if colors is not None:
        rgb = _uchar(colors).astype(np.uint32)
        table["rgb"] = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    table.update(extra)
    n = len(cols["x"])
    kinds = {"f": "F", "i": "I", "u": "U"}
    header = [
        "# .PCD v0.7 - Point Cloud Data file format (written by scgp_robust)",
        "VERSION 0.7",
        "FIELDS " + " ".join(table),
        "SIZE " + " ".join(str(v.dtype.itemsize) for v in table.values()),
        "TYPE " + " ".join(kinds[v.dtype.kind] for v in table.values()),
        "COUNT " + " ".join("1" for _ in table),
        f"WIDTH {n}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {n}", "DATA ascii",
    ]
    with open(out, "w", encoding="ascii", newline="\n") as fh:
        fh.write("\n".join(header) + "\n")
        _write_columns(fh, table, " ")


def _write_text(
    out: Path, cols: dict, colors: np.ndarray | None, extra: dict, delimiter: str
) -> None:
    table = dict(cols)
    if colors is not None:
        table.update(red=colors[:, 0], green=colors[:, 1], blue=colors[:, 2])
    table.update(extra)
    # Our reader and Open3D's .xyz reader skip the "#" line; a .csv header is a plain line.
    head = delimiter.join(table)
    with open(out, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(("" if delimiter == "," else "# ") + head + "\n")
        _write_columns(fh, table, delimiter)


# --------------------------------------------------------------------------- correspondences

#: File name endings `load_correspondences` reads.
CORRESPONDENCE_SUFFIXES = (".npz", ".csv")

# Column names of a correspondence CSV with a header, for 2D and 3D points.
_CORRESPONDENCE_COLUMNS = {
    2: ("x1", "y1", "x2", "y2"),
    3: ("x1", "y1", "z1", "x2", "y2", "z2"),
}
_SCORE_COLUMNS = ("score", "scores")


def load_correspondences(
    path: str | os.PathLike, *, dim: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read putative correspondences (matches) from a ``.npz`` or ``.csv`` file.

    Parameters
    ----------
    path : str or path-like
        ``.npz``: arrays ``src`` and ``dst`` of shape (N, dim) (or OpenCV's
        (N, 1, dim)), row ``i`` of ``src`` matched to row ``i`` of ``dst``,
        and optionally ``scores`` of shape (N,), higher is better (e.g. the
        negated descriptor distance or a matcher's confidence). Written by
        ``numpy.savez(path, src=..., dst=..., scores=...)``; read without
        pickles.

        ``.csv``: one match per line, comma-separated: ``x1,y1,x2,y2`` (dim
        2) or ``x1,y1,z1,x2,y2,z2`` (dim 3), then optionally a score. A
        header line naming the columns (these names and ``score``, in any
        order) is allowed; lines starting with ``#`` and blank lines are
        skipped.
    dim : {2, 3}
        Coordinates per point: 2 for image points (homography, fundamental
        matrix), 3 for 3-D points (rigid registration).

    Returns
    -------
    src, dst : ndarray of shape (N, dim), float64
    scores : ndarray of shape (N,), float64, or None

    Raises
    ------
    LoadError
        A missing, empty or unreadable file, another extension, missing
        arrays or columns, wrong shapes, mismatched lengths, or values that
        are not finite numbers.

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "m.npz")
    >>> np.savez(path, src=np.zeros((5, 2)), dst=np.ones((5, 2)))
    >>> src, dst, scores = load_correspondences(path, dim=2)
    >>> src.shape, dst[0].tolist(), scores
    ((5, 2), [1.0, 1.0], None)
    """
    if dim not in _CORRESPONDENCE_COLUMNS:
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    p = _check_file(path)
    suffix = p.suffix.lower()
    if suffix == ".npz":
        src, dst, scores = _read_npz_matches(p)
    elif suffix == ".csv":
        src, dst, scores = _read_csv_matches(p, dim)
    else:
        raise LoadError(
            f"{p}: correspondences are read from {' or '.join(CORRESPONDENCE_SUFFIXES)} "
            f"files, not {suffix or '(no extension)'!r}"
        )
    src = _match_points(src, "src", dim, p)
    dst = _match_points(dst, "dst", dim, p)
    if len(src) != len(dst):
        raise LoadError(f"{p}: src has {len(src)} points but dst has {len(dst)}; "
                        "one dst point is expected per src point")
    if scores is not None:
        scores = _numeric(scores, "scores", p)
        if scores.ndim == 2 and scores.shape[1] == 1:
            scores = scores[:, 0]
        if scores.shape != (len(src),):
            raise LoadError(f"{p}: scores has shape {scores.shape}; expected ({len(src)},), "
                            "one per match")
    return src, dst, scores


def _numeric(values: Any, name: str, p: Path) -> np.ndarray:
    a = np.asarray(values)
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer)
                               or np.issubdtype(a.dtype, np.floating)):
        raise LoadError(f"{p}: {name} holds {a.dtype} values; expected numbers")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise LoadError(f"{p}: {name} holds NaN or infinite values")
    return a


def _match_points(values: Any, name: str, dim: int, p: Path) -> np.ndarray:
    a = _numeric(values, name, p)
    if a.ndim == 3 and a.shape[1] == 1:  # OpenCV's (N, 1, dim)
        a = a[:, 0, :]
    if a.ndim != 2 or a.shape[1] != dim:
        raise LoadError(f"{p}: {name} has shape {a.shape}; expected (N, {dim}), "
                        f"{dim} coordinates per point")
    return a


def _read_npz_matches(p: Path) -> tuple[Any, Any, Any]:
    try:
        with open(p, "rb") as fh:
            magic = fh.read(6)
    except OSError as exc:
        raise LoadError(f"{p}: cannot read ({_one_line(exc)})") from None
    if magic == b"\x93NUMPY":
        raise LoadError(f"{p}: a single .npy array, not a .npz archive; expected "
                        "numpy.savez(path, src=..., dst=...)")
    if not magic.startswith(b"PK"):
        raise LoadError(f"{p}: not a .npz file (not a zip archive); expected "
                        "numpy.savez(path, src=..., dst=...)")
    try:
        with np.load(p, allow_pickle=False) as npz:
            names = set(npz.files)
            missing = [k for k in ("src", "dst") if k not in names]
            if missing:
                raise LoadError(
                    f"{p}: the .npz file has no array {' or '.join(map(repr, missing))} "
                    f"(it holds {', '.join(sorted(names)) or 'no arrays'}); expected src, dst "
                    "and optionally scores"
                )
            return npz["src"], npz["dst"], npz["scores"] if "scores" in names else None
    except LoadError:
        raise
    except Exception as exc:  # BadZipFile, pickled object arrays, truncated members
        raise LoadError(f"{p}: not a readable .npz file ({_one_line(exc)})") from None


def _read_csv_matches(p: Path, dim: int) -> tuple[Any, Any, Any]:
    import csv

    try:
        text = p.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError) as exc:
        raise LoadError(f"{p}: not a readable CSV file ({_one_line(exc)})") from None
    columns = _CORRESPONDENCE_COLUMNS[dim]
    rows = []
    for lineno, cells in enumerate(csv.reader(text.splitlines()), 1):
        cells = [c.strip() for c in cells]
        if not any(cells) or cells[0].startswith("#"):
            continue
        rows.append((lineno, cells))
    if not rows:
        return np.zeros((0, dim)), np.zeros((0, dim)), None
    order = list(range(2 * dim))
    score_col = None
    first_line, first = rows[0]
    if not _all_numbers(first):
        names = [c.lower() for c in first]
        unknown = [c for c in names if c not in columns + _SCORE_COLUMNS]
        if unknown or not set(columns) <= set(names):
            raise LoadError(
                f"{p}: line {first_line} is a header naming {', '.join(first)}; expected "
                f"the columns {','.join(columns)} and optionally score"
            )
        order = [names.index(c) for c in columns]
        score_col = next((names.index(c) for c in _SCORE_COLUMNS if c in names), None)
        width = len(names)
        rows = rows[1:]
    else:
        width = len(first)
        if width not in (2 * dim, 2 * dim + 1):
            raise LoadError(
                f"{p}: line {first_line} has {width} columns; expected {2 * dim} "
                f"({','.join(columns)}) or {2 * dim + 1} (with a score)"
            )
        score_col = 2 * dim if width == 2 * dim + 1 else None
    table = np.empty((len(rows), width))
    for k, (lineno, cells) in enumerate(rows):
        if len(cells) != width:
            raise LoadError(f"{p}: line {lineno} has {len(cells)} columns; expected {width}")
        try:
            table[k] = [float(c) for c in cells]
        except ValueError:
            raise LoadError(f"{p}: line {lineno} holds a value that is not a number") from None
    src, dst = table[:, order[:dim]], table[:, order[dim:]]
    return src, dst, None if score_col is None else table[:, score_col]


def _all_numbers(cells: list[str]) -> bool:
    try:
        [float(c) for c in cells]
    except ValueError:
        return False
    return True
