"""Reading a user's point cloud and bringing it into the network's frame.

Readers: ``.ply`` / ``.pcd`` / ``.xyz`` (open3d), ``.npy`` / ``.npz`` (N x 3 or
N x 6, or arrays named ``points`` / ``colors``), and a depth image with pinhole
intrinsics (optionally an rgb image). Every problem raises :class:`InputError`
with a one-line message that says what to do.

Frames: the network works in a gravity-aligned frame with the table plane at
z = 0 below the objects. :func:`table_frame` estimates it by RANSAC on the
dominant plane (normal pointing to the sensor), or the caller gives
``T_world_input`` (e.g. camera-to-world extrinsics whose world has z up and the
table at z = 0).
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import re
import sys
import tempfile
import warnings
import zipfile
import zlib
from typing import IO, Callable, Iterator, NamedTuple

import numpy as np

from ..core.inputs import InputError, input_file
from ..geometry.frames import ORTHONORMAL_TOL
from .open3d_loader import import_open3d


def _o3d():
    try:
        return import_open3d()
    except ImportError as e:
        raise InputError(f"reading this format needs open3d: {e}; or pass a .npy/.npz file") from None


_NUMERIC = "fiu"  # the dtype kinds a coordinate or colour array may have: float, signed and unsigned int


class ArrayHeader(NamedTuple):
    """The header of one ``.npy`` array: its shape and dtype (nothing of the data is read)."""

    shape: tuple[int, ...]
    dtype: np.dtype


def npy_header(fp: IO[bytes], size: int, name: str) -> ArrayHeader:
    """Reads the ``.npy`` header at the start of ``fp`` (a stream of ``size`` bytes) and checks that
    the stream holds all the data it declares; raises :class:`InputError` naming ``name``."""
    try:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
        else:
            shape, _, dtype = np.lib.format._read_array_header(fp, version)  # noqa: SLF001 - version 3.0
    except Exception as e:  # noqa: BLE001 - numpy raises ValueError, EOFError or SyntaxError for a bad header
        raise InputError(f"{name}: not a numpy array file ({_first_line(e)})") from None
    if dtype.hasobject:
        raise InputError(f"{name}: holds Python objects ({dtype}); only plain numeric arrays are read (no pickle)")
    need = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    have = size - fp.tell()
    if have < need:
        raise InputError(f"{name}: truncated: the header declares a {dtype} array of shape {shape} "
                         f"({need} bytes) but only {max(0, have)} bytes follow")
    return ArrayHeader(tuple(shape), dtype)


def array_headers(path: str | os.PathLike) -> dict[str, ArrayHeader]:
    """``{name: ArrayHeader}`` of every array in an ``.npz`` (or ``{"": header}`` for an ``.npy``),
    read from the headers only; raises :class:`InputError` for a file that is not a complete one."""
    path = os.fspath(path)
    input_file(path)  # a FIFO or a device would block or never end in zipfile's reads
    try:
        if not zipfile.is_zipfile(path):
            with open(path, "rb") as f:
                magic = f.read(6)
                if magic.startswith(b"PK"):
                    raise InputError(f"{path}: a truncated or damaged .npz (its zip directory is missing)")
                if magic != b"\x93NUMPY":
                    raise InputError(f"{path}: not a numpy .npy/.npz file (truncated or another format)")
                f.seek(0)
                return {"": npy_header(f, os.path.getsize(path), path)}
        out = {}
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                with z.open(info) as f:
                    out[name] = npy_header(f, info.file_size, f"{path}: array '{name}'")
        return out
    except (OSError, zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, ValueError, NotImplementedError) as e:
        if isinstance(e, InputError):
            raise
        raise InputError(f"{path}: unreadable ({_first_line(e)})") from None


def load_arrays(path: str | os.PathLike, names: tuple[str, ...] | None = None,
                heads: dict[str, ArrayHeader] | None = None) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` (``names``: only these, default all) or ``{"": array}`` of an ``.npy``,
    after :func:`array_headers` checked the file (``heads``: its result, when the caller has it already);
    a damaged file raises :class:`InputError`."""
    path = os.fspath(path)
    heads = array_headers(path) if heads is None else heads
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            return {"": np.asarray(data)}
        with data:
            return {k: data[k] for k in (names if names is not None else data.files) if k in heads}
    except (OSError, zipfile.BadZipFile, EOFError, ValueError, TypeError) as e:
        raise InputError(f"{path}: unreadable ({_first_line(e)})") from None


@contextlib.contextmanager
def captured_output() -> Iterator[Callable[[], list[str]]]:
    """Captures what is written to stdout and stderr while the block runs: by C/C++ code to file
    descriptors 1 and 2 (RPly's errors) and through Python's ``sys.stdout`` / ``sys.stderr`` (open3d's
    log is printed with Python's print); yields a function returning the captured non-empty lines
    (complete once the block has ended)."""
    lines: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    py_out, py_err = sys.stdout, sys.stderr
    text = io.StringIO()
    with tempfile.TemporaryFile() as tmp:
        try:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
            sys.stdout = sys.stderr = text
            yield lambda: lines
        finally:
            sys.stdout, sys.stderr = py_out, py_err
            _libc_flush()  # C stdio buffers what it writes to a pipe or file: flush it into the capture
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            said = tmp.read().decode("utf-8", "replace") + "\n" + text.getvalue()
            lines += [s.strip() for s in said.splitlines() if s.strip()]


def _libc_flush() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to flush (not Linux / macOS)
        pass


def _strip_ansi(s: str) -> str:
    return re.sub(r"\x1b\[[0-9;]*m", "", s)


def _first_line(e: BaseException) -> str:
    """The first line of an exception's message, printable ASCII, at most 160 characters."""
    lines = [s for s in str(e).strip().splitlines() if s.strip()]
    line = lines[0] if lines else type(e).__name__
    return line.encode("ascii", "backslashreplace").decode()[:160]


def _numeric(a: np.ndarray, what: str) -> np.ndarray:
    """``a`` as float64, refusing bool, complex, string and record arrays."""
    if a.dtype.kind not in _NUMERIC:
        raise InputError(f"{what} holds {a.dtype} values; expected real numbers (float or int)")
    return a.astype(np.float64)


def check_colors(cols: np.ndarray, n: int, what: str = "colors") -> np.ndarray:
    """Colours ``(n, 3)`` float64 in [0, 1] from floats in [0, 1] or integers / floats in 0..255, for a
    cloud of ``n`` points; raises :class:`InputError` (naming ``what``) for another length, NaN or range."""
    cols = _numeric(np.asarray(cols), what)
    if cols.shape != (n, 3):
        raise InputError(f"{what} has shape {cols.shape}; expected ({n}, 3), one rgb row per point")
    if not np.isfinite(cols).all():
        raise InputError(f"{what} holds NaN or inf")
    if cols.max(initial=0) > 1.0:
        cols = cols / 255.0
    if cols.min(initial=0) < 0 or cols.max(initial=0) > 1.0:
        raise InputError(f"{what} lies outside [0, 1] and 0..255 (min {cols.min():.3g}, max {cols.max():.3g})")
    return cols


_PLY_TYPES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
              "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _header(path: str, magic: bytes, end: bytes, what: str) -> tuple[list[str], int]:
    """The text lines of a header that starts with ``magic`` and ends with the line starting with ``end``,
    and the byte offset where the data begins."""
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    if not head.startswith(magic):
        raise InputError(f"{path}: not a {what} file (it does not start with {magic.decode()!r})")
    lines, pos = [], 0
    while True:
        nl = head.find(b"\n", pos)
        if nl < 0:
            raise InputError(f"{path}: the {what} header has no '{end.decode()}' line (truncated or damaged)")
        line = head[pos:nl].decode("ascii", errors="replace").strip()
        lines.append(line)
        pos = nl + 1
        if line.startswith(end.decode()):
            return lines, pos


def _data_lines(path: str, start: int) -> int:
    """Non-empty text lines after byte ``start``."""
    with open(path, "rb") as f:
        f.seek(start)
        return sum(1 for line in f if line.strip())


def check_ply(path: str) -> int:
    """Checks a PLY header against the file (every declared vertex present, x/y/z properties);
    returns the vertex count. Raises :class:`InputError` with what is wrong."""
    lines, start = _header(path, b"ply", b"end_header", "PLY")
    fmt, elements = None, []  # (name, count, row bytes or None when a list property makes rows variable)
    props: dict[str, list[str]] = {}
    try:
        for line in lines[1:]:
            w = line.split()
            if not w or w[0] in ("comment", "obj_info", "end_header"):
                continue
            if w[0] == "format":
                fmt = w[1]
            elif w[0] == "element":
                elements.append([w[1], int(w[2]), 0])
                props[w[1]] = []
            elif w[0] == "property" and elements:
                if w[1] == "list":
                    elements[-1][2] = None
                    props[elements[-1][0]].append(w[4])
                else:
                    if elements[-1][2] is not None:
                        elements[-1][2] += _PLY_TYPES[w[1]]
                    props[elements[-1][0]].append(w[2])
    except (IndexError, KeyError, ValueError):
        raise InputError(f"{path}: malformed PLY header line {line!r}") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: unknown PLY format {fmt!r}")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise InputError(f"{path}: the PLY header declares no vertex element (is it a point cloud?)")
    k = names.index("vertex")
    n = elements[k][1]
    if n < 0 or not {"x", "y", "z"} <= set(props["vertex"]):
        raise InputError(f"{path}: the PLY vertex element needs x, y and z properties and a count >= 0")
    before = elements[: k + 1]
    if fmt == "ascii":
        need = sum(e[1] for e in before)
        have = _data_lines(path, start)
        if have < need:
            raise InputError(f"{path}: truncated: the PLY header declares {n} vertices but only "
                             f"{have - (need - n)} data rows follow")
    elif all(e[2] is not None for e in before):
        need = sum(e[1] * e[2] for e in before)
        have = os.path.getsize(path) - start
        if have < need:
            raise InputError(f"{path}: truncated: the PLY header declares {n} vertices ({need} bytes) but only "
                             f"{have} bytes of data follow ({max(0, have) // elements[k][2]} complete vertices)")
    return n


def check_pcd(path: str) -> int:
    """Checks a PCD header against the file (every declared point present); returns the point count."""
    lines, start = _header(path, b"", b"DATA", "PCD")
    head = {}
    for line in lines:
        w = line.split()
        if w and not w[0].startswith("#"):
            head[w[0].upper()] = w[1:]
    try:
        n = int(head["POINTS"][0]) if "POINTS" in head else int(head["WIDTH"][0]) * int(head["HEIGHT"][0])
        fields = head["FIELDS"]
        sizes = [int(s) for s in head["SIZE"]]
        counts = [int(c) for c in head.get("COUNT", ["1"] * len(sizes))]
        data = head["DATA"][0].lower()
    except (KeyError, IndexError, ValueError):
        raise InputError(f"{path}: not a PCD file (its header lacks POINTS, FIELDS, SIZE or DATA)") from None
    if not {"x", "y", "z"} <= set(fields) or len(sizes) != len(fields) or len(counts) != len(fields) or n < 0:
        raise InputError(f"{path}: the PCD header needs x, y, z fields with one SIZE and COUNT each")
    row = sum(s * c for s, c in zip(sizes, counts))
    size = os.path.getsize(path) - start
    if data == "ascii":
        have = _data_lines(path, start)
        if have < n:
            raise InputError(f"{path}: truncated: the PCD header declares {n} points but only {have} data rows follow")
    elif data == "binary":
        if size < n * row:
            raise InputError(f"{path}: truncated: the PCD header declares {n} points ({n * row} bytes) but only "
                             f"{size} bytes of data follow ({size // max(1, row)} complete points)")
    elif data == "binary_compressed":
        with open(path, "rb") as f:
            f.seek(start)
            sz = np.frombuffer(f.read(8), "<u4")
        if len(sz) < 2 or size < 8 + int(sz[0]):
            raise InputError(f"{path}: truncated: the compressed PCD data is shorter than its header says")
        if int(sz[1]) != n * row:
            raise InputError(f"{path}: the compressed PCD data unpacks to {int(sz[1])} bytes, not the {n * row} "
                             f"its header declares for {n} points")
    else:
        raise InputError(f"{path}: unknown PCD DATA kind {data!r} (ascii, binary or binary_compressed)")
    return n


def _read_text_columns(path: str) -> np.ndarray:
    """Rows of 3 (x y z) or 6 (x y z r g b) numbers separated by spaces, tabs or commas; '#' comments."""
    with open(path, "rb") as f:
        sample = f.read(1 << 12)
    delim = "," if b"," in sample else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file: "input contained no data"
            arr = np.loadtxt(path, dtype=np.float64, delimiter=delim, ndmin=2, encoding="latin-1")
    except ValueError as e:
        raise InputError(f"{path}: not a text point list ({_first_line(e)}); expected rows of 'x y z' "
                         "or 'x y z r g b' numbers") from None
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.shape[1] not in (3, 6):
        raise InputError(f"{path}: rows have {arr.shape[1]} numbers; expected 3 (x y z) or 6 (x y z r g b)")
    return arr


def read_cloud(path: str, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray | None]:
    """``(points (N, 3) float64 metres, colors (N, 3) in [0, 1] or None)`` from a file.

    PLY and PCD headers are checked against the file before open3d reads it (a truncated file or a header
    that declares more points than the file holds is refused, not filled with zeros); ``.xyz`` /
    ``.xyzrgb`` are read as text (spaces, tabs or commas); ``.npy`` / ``.npz`` must hold real numbers
    (not bool, complex or objects). Raises :class:`InputError` saying what is wrong."""
    input_file(path)
    ext = os.path.splitext(path)[1].lower()
    cols = None
    if ext in (".ply", ".pcd", ".pts"):
        declared = check_ply(path) if ext == ".ply" else check_pcd(path) if ext == ".pcd" else None
        o3d = _o3d()
        with captured_output() as said:  # open3d reports a failed read only as a warning on stdout
            pc = o3d.io.read_point_cloud(path)
        complaint = [s for s in said() if "warning" in s.lower() or "error" in s.lower()]
        if complaint:  # e.g. "RPly: Error reading 'x' of 'vertex' number 4": the points it returns are not the file's
            raise InputError(f"{path}: unreadable ({' / '.join(_strip_ansi(s) for s in complaint[:2])[:200]})")
        pts = np.asarray(pc.points, dtype=np.float64)
        if pc.has_colors():
            cols = np.asarray(pc.colors, dtype=np.float64)
        if len(pts) == 0 and os.path.getsize(path) > 0 and declared != 0:
            raise InputError(f"{path}: no points could be read (is it a valid point-cloud {ext[1:].upper()}?)")
        if declared is not None and len(pts) != declared:
            raise InputError(f"{path}: {len(pts)} points could be read of the {declared} its header declares")
    elif ext in (".xyz", ".xyzrgb"):
        arr = _read_text_columns(path)
        pts = arr[:, :3]
        cols = arr[:, 3:6] if arr.shape[1] == 6 else None
    elif ext in (".npy", ".npz"):
        data = load_arrays(path)
        if "" in data:  # an .npy
            arr = data[""]
        elif "points" in data:
            arr, cols = data["points"], data.get("colors")
        else:
            raise InputError(f"{path}: an .npz needs an array named 'points' (N, 3) [and 'colors'], "
                             f"got {sorted(data)}")
        if arr.ndim != 2 or arr.shape[1] not in (3, 6):
            raise InputError(f"{path}: expected an N x 3 or N x 6 array, got shape {arr.shape}")
        arr = _numeric(arr, path if "" in data else f"{path}: 'points'")
        pts = arr[:, :3]
        if arr.shape[1] == 6 and cols is None:
            cols = arr[:, 3:6]
    else:
        raise InputError(f"{path}: unknown format {ext or '(no extension)'}; use .ply, .pcd, .xyz, .npy or .npz")
    if cols is not None:
        cols = check_colors(cols, len(pts), f"{path}: the colour array")
    return pts * scale, cols


def read_image(path: str, what: str) -> np.ndarray:
    """An image file as an array: ``.npy`` (2-D, or 3-D with 3/4 channels) or PNG/JPEG (open3d)."""
    input_file(path, what)
    if path.lower().endswith(".npy"):
        try:
            with open(path, "rb") as f:
                npy_header(f, os.path.getsize(path), f"{what} {path}")  # truncated / object arrays: named
            a = np.load(path, allow_pickle=False)
        except InputError:
            raise
        except Exception as e:  # noqa: BLE001  (numpy's many ways to fail on a damaged file)
            raise InputError(f"{what} {path}: unreadable .npy ({_first_line(e)})") from None
    else:
        check_image_file(path, what)
        o3d = _o3d()
        with captured_output() as said:  # open3d reports a damaged image only as a warning
            img = o3d.io.read_image(path)
        a = np.asarray(img)
        complaint = [_strip_ansi(s) for s in said() if "warning" in s.lower() or "error" in s.lower()]
        if a.size == 0 or complaint:
            raise InputError(f"{what} {path}: unreadable image (truncated or damaged"
                             f"{': ' + ' / '.join(complaint[:2])[:160] if complaint else ''})")
    if a.dtype.kind not in "buif" or a.ndim not in (2, 3):
        raise InputError(f"{what} {path}: expected a 2-D numeric image, got dtype {a.dtype} and shape {a.shape}")
    return a


def check_image_file(path: str, what: str) -> None:
    """Refuses a PNG that is truncated or damaged (every chunk complete, its CRC right, up to IEND) or a
    JPEG without its end marker, before a decoder that fills the missing rows with black reads it; and a
    file that is neither."""
    with open(path, "rb") as f:
        data = f.read()
    name = f"{what} {path}"
    if data.startswith(b"\xff\xd8"):
        if b"\xff\xd9" not in data[-4096:]:
            raise InputError(f"{name}: truncated JPEG (no end-of-image marker)")
        return
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise InputError(f"{name}: not a PNG or JPEG image (nor a .npy array)")
    pos = 8
    while True:
        if pos + 12 > len(data):
            raise InputError(f"{name}: truncated PNG (it ends at byte {len(data):,}, before its IEND chunk)")
        n = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + n
        if end > len(data):
            raise InputError(f"{name}: truncated PNG (its {kind.decode('latin-1')} chunk needs {n:,} bytes, "
                             f"{len(data) - pos - 12:,} remain)")
        if zlib.crc32(data[pos + 4:end - 4]) != int.from_bytes(data[end - 4:end], "big"):
            raise InputError(f"{name}: damaged PNG (the CRC of its {kind.decode('latin-1')} chunk is wrong)")
        if kind == b"IEND":
            return
        pos = end


def check_colour_image(path: str, what: str) -> None:
    """Without decoding the pixels: a colour image file that is complete (:func:`check_image_file` for PNG and
    JPEG) and has colour (a PNG's IHDR colour type is not grey, a ``.npy`` has 3 or 4 channels); InputError
    naming ``what`` and the file. Decoding then cannot fail on a file the command accepted."""
    name = f"{what} {path}"
    if path.lower().endswith(".npy"):
        with open(path, "rb") as f:
            shape = npy_header(f, os.path.getsize(path), name).shape
        if len(shape) != 3 or shape[2] not in (3, 4):
            raise InputError(f"{name}: shape {tuple(shape)} is not a colour image (H x W x 3 or 4)")
        return
    check_image_file(path, what)
    with open(path, "rb") as f:
        head = f.read(26)
    if head.startswith(b"\x89PNG\r\n\x1a\n") and len(head) == 26 and head[25] in (0, 4):
        raise InputError(f"{name}: a greyscale PNG; --rgb takes the colour image")


def image_size(path: str, what: str) -> tuple[int, int] | None:
    """``(height, width)`` of a PNG (its IHDR chunk) or ``.npy`` (its header) without decoding the pixels;
    None for other formats. Raises InputError for a missing file or a damaged header."""
    input_file(path, what)
    if path.lower().endswith(".npy"):
        with open(path, "rb") as f:
            shape = npy_header(f, os.path.getsize(path), f"{what} {path}").shape
        return (int(shape[0]), int(shape[1])) if len(shape) >= 2 else None
    with open(path, "rb") as f:
        head = f.read(24)
    if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
        return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")
    return None


def read_depth(path: str, depth_scale: float = 1000.0) -> np.ndarray:
    """``(H, W)`` float64 depth in metres (0 = no reading) from a uint16 PNG or a ``.npy`` array
    (values / ``depth_scale`` = metres; float ``.npy`` in metres take ``depth_scale`` 1)."""
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"--depth-scale must be a positive number of depth units per metre, got {depth_scale}")
    a = read_image(path, "--depth")
    if a.ndim == 3:
        if a.shape[2] != 1:
            raise InputError(f"--depth {path}: a depth image has one channel, this one has {a.shape[2]}")
        a = a[:, :, 0]
    if a.dtype.kind == "b" or a.dtype.itemsize == 1:
        raise InputError(f"--depth {path}: {a.dtype} pixels (an 8-bit image) hold no depth; give the sensor's "
                         "16-bit PNG or a .npy of depth values")
    d = a.astype(np.float64) / depth_scale
    d[~np.isfinite(d) | (d < 0)] = 0.0
    if not (d > 0).any():
        raise InputError(f"--depth {path}: no pixel has a depth reading (all zero)")
    med = float(np.median(d[d > 0]))
    if med > MAX_EXTENT:
        raise InputError(f"--depth {path}: the median reading is {med:.3g} m at --depth-scale {depth_scale:g} "
                         "(depth units per metre): is --depth-scale right (1000 for millimetres, 1 for metres)?")
    return d


def depth_to_cloud(depth: np.ndarray, intrinsics: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Back-projects ``(H, W)`` metres with pinhole ``(fx, fy, cx, cy)`` pixels (OpenCV camera frame).

    Returns:
        ``(points (N, 3) metres, pixels (N,) flat pixel index v * W + u)`` of the pixels with a reading.
    """
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    if not all(np.isfinite([fx, fy, cx, cy])) or fx <= 0 or fy <= 0:
        raise InputError(f"--intrinsics: fx and fy must be positive and all four finite, got {intrinsics}")
    H, W = depth.shape[:2]
    for f, n, name in ((fx, W, "fx"), (fy, H, "fy")):
        fov = 2.0 * np.degrees(np.arctan(n / (2.0 * f)))
        if f < n / 20.0:  # wider than ~169 degrees: no depth camera; a focal length in metres or millimetres
            raise InputError(f"--intrinsics: {name} {f:g} pixels gives a {fov:.1f}-degree field of view across {n} "
                             "pixels; the intrinsics are in pixels (fx fy cx cy of the depth image)")
    if not (-20 * W <= cx <= 21 * W and -20 * H <= cy <= 21 * H):  # a crop's may lie outside it, not this far
        raise InputError(f"--intrinsics: the principal point ({cx:g}, {cy:g}) lies far outside the {W} x {H} image; "
                         "the intrinsics are fx fy cx cy, in pixels")
    flat = np.flatnonzero(depth.reshape(-1) > 0)
    v, u = np.divmod(flat, depth.shape[1])
    z = depth.reshape(-1)[flat]
    return np.column_stack([(u - cx) * z / fx, (v - cy) * z / fy, z]), flat


def cloud_from_depth(depth_path: str, intrinsics: tuple[float, float, float, float], depth_scale: float = 1000.0,
                     rgb_path: str | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Camera-frame cloud (and colours in [0, 1]) from a depth image and pinhole intrinsics
    (:func:`read_depth`, :func:`depth_to_cloud`)."""
    depth = read_depth(depth_path, depth_scale)
    pts, flat = depth_to_cloud(depth, intrinsics)
    cols = None
    if rgb_path:
        cols = pixel_colors(read_image(rgb_path, "--rgb"), depth.shape, rgb_path)[flat]
    return pts, cols


def pixel_colors(rgb: np.ndarray, shape: tuple[int, int], path: str) -> np.ndarray:
    """``(H * W, 3)`` rgb in [0, 1] of an image that must have the depth image's ``shape``."""
    if rgb.shape[:2] != tuple(shape):
        raise InputError(f"--rgb {path}: size {rgb.shape[1]} x {rgb.shape[0]} differs from the depth image's "
                         f"{shape[1]} x {shape[0]}")
    if rgb.ndim != 3 or rgb.shape[2] < 3:
        raise InputError(f"--rgb {path}: expected a colour image with 3 channels, got shape {rgb.shape}")
    if rgb.dtype.kind not in "uif":
        raise InputError(f"--rgb {path}: {rgb.dtype} pixels are not colours")
    c = rgb[:, :, :3].reshape(-1, 3).astype(np.float64)
    return c / (65535.0 if rgb.dtype == np.uint16 else 255.0 if rgb.dtype.kind in "ui" else 1.0)


def column_bounds(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)``: each column's min and max of a non-empty ``(N, C)`` array, one column at a time (numpy's
    ``a.min(axis=0)`` over a few columns is about 30x slower: 30 vs 1 ms for 919,343 x 3 float64)."""
    return (np.array([a[:, j].min() for j in range(a.shape[1])]),
            np.array([a[:, j].max() for j in range(a.shape[1])]))


def finite_rows(a: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: rows of ``(N, C)`` whose every value is finite (column by column: 6x faster than
    ``np.isfinite(a).all(axis=1)``)."""
    f = np.isfinite(a)
    out = f[:, 0].copy()
    for j in range(1, a.shape[1]):
        out &= f[:, j]
    return out


def check_cloud(points: np.ndarray, name: str = "the cloud") -> np.ndarray:
    """Drops non-finite points; raises for empty, all-NaN or millimetre-scaled clouds."""
    if len(points) == 0:
        raise InputError(f"{name} is empty")
    finite = finite_rows(points)
    if not finite.any():
        raise InputError(f"{name} has no finite points (all NaN or inf)")
    lo, hi = column_bounds(points if finite.all() else points[finite])  # no copy of an all-finite cloud
    ext = (hi - lo).max()
    if ext > MAX_EXTENT:
        raise InputError(f"{name} spans {ext:.3g} units: it looks like millimetres; give metres (regnet-infer: "
                         "--scale 0.001)")
    return finite


MAX_EXTENT = 20.0
"""A capture spanning more than this many metres (a depth whose median is farther) is in other units."""


def check_cloud_extent(points: np.ndarray, name: str, fix: str) -> None:
    """Refuses a cloud whose finite points span more than :data:`MAX_EXTENT` metres, saying ``fix``
    (``--scale 0.001`` for a cloud file, ``--depth-scale`` for a depth image); an empty or all-NaN cloud
    passes (the detector names it)."""
    finite = points[finite_rows(points)] if len(points) else points
    if len(finite):
        lo, hi = column_bounds(finite)
        ext = float((hi - lo).max())
        if ext > MAX_EXTENT:
            # a few far points (a sensor's 1e38 fill value) are not a unit error: say which it is
            q_lo, q_hi = np.percentile(finite, 0.5, axis=0), np.percentile(finite, 99.5, axis=0)
            core = float((q_hi - q_lo).max())
            if core <= MAX_EXTENT:
                med = np.median(finite, axis=0)
                far = int((np.abs(finite - med).max(axis=1) > MAX_EXTENT).sum())
                raise InputError(f"{name}: {far:,} of {len(finite):,} points ({100.0 * far / len(finite):.2g}%) lie more "
                                 f"than {MAX_EXTENT:g} m from the rest, which spans {core:.3g} m: remove those outliers "
                                 "(a sensor's fill value?)")
            raise InputError(f"{name}: the points span {ext:.3g} m, far more than a table-top capture: it looks "
                             f"like millimetres; check {fix}")


EXTRINSICS_MAX_BYTES = 1 << 16
"""An ``--extrinsics`` / ``--camera-pose`` text file holds at most this many bytes (64 KiB)."""


def read_extrinsics(path: str, flag: str = "--extrinsics") -> np.ndarray:
    """A rigid 4 x 4 matrix from a text file (4 rows of 4 numbers, spaces or commas): a rotation
    (orthonormal, det +1, to
    :data:`~regnet.geometry.frames.ORTHONORMAL_TOL`), a translation, and the last row 0 0 0 1. ``flag`` names the file
    in errors (``--extrinsics``: camera to world; ``--camera-pose``: camera to the cloud's frame)."""
    input_file(path, flag, EXTRINSICS_MAX_BYTES, "4 x 4 matrix text file")
    try:
        with open(path, "rb") as f:
            delim = "," if b"," in f.read(1 << 12) else None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file: "input contained no data"
            T = np.loadtxt(path, dtype=np.float64, delimiter=delim, encoding="latin-1", max_rows=5)
    except (OSError, ValueError) as e:
        raise InputError(f"{flag} {path}: unreadable ({_first_line(e)})") from None
    return check_rigid(T, f"{flag} {path}")


def check_rigid(T: np.ndarray, name: str) -> np.ndarray:
    """``T`` as a float64 rigid ``(4, 4)`` transform: finite, a rotation (orthonormal, det +1, to
    :data:`~regnet.geometry.frames.ORTHONORMAL_TOL`) and the last row 0 0 0 1; else :class:`InputError` naming ``name``."""
    T = np.asarray(T)
    if T.shape != (4, 4) or T.dtype.kind not in "uif":
        raise InputError(f"{name}: expected a 4 x 4 matrix, got shape {T.shape}")
    T = T.astype(np.float64)
    if not np.isfinite(T).all():
        raise InputError(f"{name}: holds NaN or inf")
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > ORTHONORMAL_TOL:
        raise InputError(f"{name}: not a rigid transform: the last row is "
                         f"{' '.join(f'{v:g}' for v in T[3])}, it must be 0 0 0 1")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > ORTHONORMAL_TOL or abs(np.linalg.det(R) - 1.0) > ORTHONORMAL_TOL:
        raise InputError(f"{name}: the upper-left 3 x 3 block is not a rotation (orthonormal with determinant +1)")
    return T
