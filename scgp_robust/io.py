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
    "POINT_CLOUD_SUFFIXES",
]

#: File name endings `load_point_cloud` accepts.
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


def _to_gray_uint8(img: np.ndarray, p: Path) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype == object or img.ndim not in (2, 3) or img.size == 0:
        raise LoadError(f"{p}: not an image (decoded array of shape {img.shape})")
    source = img.dtype
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[..., :3]
        if img.shape[2] == 3:
            # ITU-R 601 luma, as cv2.cvtColor(..., COLOR_RGB2GRAY) uses.
            img = img.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
        elif img.shape[2] == 1:
            img = img[..., 0]
        else:
            raise LoadError(f"{p}: unsupported image with {img.shape[2]} channels")
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    if source == np.uint8:
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
    img = img.astype(np.float64)
    if not np.all(np.isfinite(img)):
        raise LoadError(f"{p}: image holds NaN or infinite values")
    if np.issubdtype(source, np.integer) and np.iinfo(source).max > 255:
        img = img * (255.0 / np.iinfo(source).max)  # 16-bit images
    elif img.max(initial=0) <= 1.0:
        img = img * 255.0  # float images in [0, 1]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as a grayscale ``uint8`` array.

    scikit-image (Pillow) is tried first because it reports truncated files
    as errors where OpenCV's decoders may silently return a partial image;
    OpenCV reads what Pillow does not (e.g. some TIFF or EXR variants).

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    ndarray of shape (H, W), uint8

    Raises
    ------
    LoadError
        When the file is missing, empty, truncated or not an image, or no
        image library is installed.
    """
    p = _check_file(path)
    errors = []
    try:
        import warnings

        from skimage import io as skio

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            img = skio.imread(str(p))
        return _to_gray_uint8(img, p)
    except ImportError:
        errors.append("scikit-image is not installed")
    except LoadError:
        raise
    except Exception as exc:  # Pillow/imageio raise many types for bad files
        message = _one_line(exc)
        if "truncated" in message:
            # A known format cut short: OpenCV would only print libpng/libjpeg
            # noise on stderr and maybe return a partial image.
            raise LoadError(f"{p}: image file is truncated") from None
        if message.startswith("Could not find a backend"):
            message = "unknown image format"
        errors.append(message)
    try:
        import cv2
    except ImportError:
        cv2 = None
    if cv2 is not None:
        try:
            buf = np.fromfile(str(p), dtype=np.uint8)
            img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        except Exception as exc:  # cv2.error and friends
            img = None
            errors.append(_one_line(exc))
        if img is not None and img.size:
            return _to_gray_uint8(img, p)
    elif not errors or errors[0] == "scikit-image is not installed":
        raise LoadError(
            f"{p}: reading images needs scikit-image or OpenCV "
            "(pip install 'scgp_robust[demo]' or 'scgp_robust[opencv]')"
        )
    detail = f" ({errors[0]})" if errors and "not installed" not in errors[0] else ""
    raise LoadError(f"{p}: not a readable image{detail}")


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


def _read_ply_numpy(p: Path, want_colors: bool) -> tuple[np.ndarray, np.ndarray | None]:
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
        cols = {n: table[:, i] for i, n in enumerate(pnames)}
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
        cols = {n: arr[n].astype(np.float64) for n in pnames}
    points = _finish_points(np.column_stack([cols["x"], cols["y"], cols["z"]]), p)
    colors = None
    if want_colors and {"red", "green", "blue"} <= set(cols):
        rgb = np.column_stack([cols["red"], cols["green"], cols["blue"]])
        colors = rgb / 255.0 if rgb.max(initial=0) > 1 else rgb
    return points, colors


def _read_open3d(p: Path, want_colors: bool) -> tuple[np.ndarray, np.ndarray | None]:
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
    colors = np.asarray(pcd.colors) if want_colors and pcd.has_colors() else None
    return _finish_points(points, p), colors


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


def _read_text(p: Path) -> np.ndarray:
    delimiter = "," if p.suffix.lower() == ".csv" else None
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise LoadError(f"{p}: not a text file of x y z columns") from None
    except OSError as exc:
        raise LoadError(f"{p}: cannot read ({_one_line(exc)})") from None
    if "\x00" in text:
        raise LoadError(f"{p}: not a text file of x y z columns (binary data)")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise LoadError(f"{p}: holds no points")

    def parse(rows: list[str]) -> np.ndarray:
        out = np.loadtxt(rows, delimiter=delimiter, dtype=np.float64, ndmin=2)
        return out

    try:
        table = parse(lines)
    except ValueError:
        # One header line of column names is common in .csv/.txt exports.
        try:
            table = parse(lines[1:]) if len(lines) > 1 else None
        except ValueError:
            table = None
        if table is None:
            raise LoadError(
                f"{p}: not a table of numbers (expected rows of x y z"
                f"{', comma separated' if delimiter else ''})"
            ) from None
    return _finish_points(table, p)


def load_point_cloud(
    path: str | os.PathLike,
    *,
    return_colors: bool = False,
    backend: str = "auto",
) -> np.ndarray | tuple[np.ndarray, np.ndarray | None]:
    """Read a point cloud file as an ``(N, 3)`` float64 array.

    Parameters
    ----------
    path : str or path-like
        ``.ply``, ``.pcd``, ``.xyz``, ``.txt`` or ``.csv``.
    return_colors : bool, default False
        Also return the RGB colours in [0, 1] (None when the file has none;
        always None for text files).
    backend : {"auto", "numpy", "open3d"}, default "auto"
        PLY reader: "auto" uses the strict numpy parser and falls back to
        Open3D for layouts it does not handle; "open3d" forces Open3D (still
        checked for emptiness). ``.pcd`` always needs Open3D.

    Returns
    -------
    points : ndarray of shape (N, 3), float64
    colors : ndarray of shape (N, 3) or None
        Only with ``return_colors=True``.

    Raises
    ------
    LoadError
        Missing, empty, truncated, garbage or unsupported file.
    """
    if backend not in ("auto", "numpy", "open3d"):
        raise ValueError(f"backend must be 'auto', 'numpy' or 'open3d', got {backend!r}.")
    p = _check_file(path)
    suffix = p.suffix.lower()
    colors = None
    try:
        if suffix == ".ply":
            if backend == "open3d":
                points, colors = _read_open3d(p, return_colors)
            else:
                try:
                    points, colors = _read_ply_numpy(p, return_colors)
                except _Unsupported:
                    if backend == "numpy":
                        raise LoadError(
                            f"{p}: PLY layout with list properties before the vertices "
                            "needs the open3d backend"
                        ) from None
                    points, colors = _read_open3d(p, return_colors)
        elif suffix == ".pcd":
            points, colors = _read_open3d(p, return_colors)
        elif suffix in (".xyz", ".txt", ".csv"):
            points = _read_text(p)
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
    return (points, colors) if return_colors else points


def save_point_cloud(
    path: str | os.PathLike,
    points: Any,
    *,
    colors: Any = None,
    labels: Any = None,
) -> Path:
    """Write points (with optional colours and integer labels) as a binary PLY file.

    Parameters
    ----------
    path : str or path-like
        Output file; its suffix should be ``.ply``.
    points : array-like of shape (N, 3)
    colors : array-like of shape (N, 3), optional
        RGB in [0, 1] (stored as uchar).
    labels : array-like of shape (N,), optional
        Integer labels stored as an int ``label`` property (e.g. the plane
        index, -1 for unassigned points).

    Returns
    -------
    Path
        The written file.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}.")
    n = pts.shape[0]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        col = np.asarray(colors, dtype=np.float64)
        if col.shape != (n, 3):
            raise ValueError(f"colors must have shape ({n}, 3), got {col.shape}.")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != (n,):
            raise ValueError(f"labels must have shape ({n},), got {lab.shape}.")
        fields.append(("label", "<i4"))
    arr = np.empty(n, dtype=fields)
    arr["x"], arr["y"], arr["z"] = pts.T
    if colors is not None:
        rgb = np.clip(np.rint(col * 255.0), 0, 255).astype(np.uint8)
        arr["red"], arr["green"], arr["blue"] = rgb.T
    if labels is not None:
        arr["label"] = lab.astype(np.int32)
    ply_types = {"<f4": "float", "u1": "uchar", "<i4": "int"}
    header = ["ply", "format binary_little_endian 1.0", "comment written by scgp_robust"]
    header.append(f"element vertex {n}")
    header += [f"property {ply_types[t]} {name}" for name, t in fields]
    header.append("end_header")
    out = Path(os.fspath(path))
    with open(out, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(arr.tobytes())
    return out

