"""Deterministic, atomic npz files and the resume logic.

Files are standard ``.npz`` archives (``numpy.load(path, allow_pickle=False)``
reads them) written with a fixed zip timestamp, so the same data gives
byte-identical files. Each file is written to a hidden temp file in the same
folder and moved into place with ``os.replace``; a scene counts as done only
when its scene file and all its view files exist, so a run killed at any
point resumes cleanly and never counts a half-written file.
"""

from __future__ import annotations

import io
import json
import os
import re
import zipfile
from pathlib import Path
from typing import Mapping

import numpy as np

__all__ = [
    "TMP_PREFIX",
    "WriteError",
    "atomic_write_bytes",
    "clean_temp_files",
    "npz_bytes",
    "scene_done",
    "scene_file_name",
    "view_file_name",
    "write_json",
    "write_npz",
]

#: Temp files start with this (and end with ``.tmp``).
TMP_PREFIX = ".tmp-"
_TMP_RE = re.compile(r"^\.tmp-.*\.tmp$")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def scene_file_name(index: int) -> str:
    """``scene_XXXXX.npz``."""
    return f"scene_{index:05d}.npz"


def view_file_name(index: int, view: int) -> str:
    """``scene_XXXXX_view_K.npz``."""
    return f"scene_{index:05d}_view_{view}.npz"


def npz_bytes(arrays: Mapping[str, np.ndarray], compress: bool = False) -> bytes:
    """Serialise arrays as an npz archive with a fixed timestamp (no pickles)."""
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=method, allowZip64=True) as zf:
        for key, val in arrays.items():
            a = np.asanyarray(val)
            if a.dtype.hasobject:
                raise TypeError(f"{key}: object arrays are not allowed")
            info = zipfile.ZipInfo(key + ".npy", date_time=_ZIP_DATE)
            info.compress_type = method
            info.external_attr = 0o644 << 16
            b = io.BytesIO()
            np.lib.format.write_array(b, a, allow_pickle=False)
            zf.writestr(info, b.getvalue())
    return buf.getvalue()


class WriteError(OSError):
    """A file could not be written (full disk, permissions, ...); the message names it."""


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temp file in the same folder.

    On any failure (an ``OSError`` such as a full disk, or an interrupt) the temp file is
    removed and ``path`` is untouched; an ``OSError`` becomes a :class:`WriteError` naming ``path``.
    """
    path = Path(path)
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            tmp.unlink()
        except OSError:
            pass
        if isinstance(e, OSError) and not isinstance(e, WriteError):
            raise WriteError(f"cannot write {path}: {e.strerror or e}") from e
        raise


def write_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray], compress: bool = False) -> None:
    """Atomically write an npz file (see :func:`npz_bytes`)."""
    atomic_write_bytes(path, npz_bytes(arrays, compress))


def write_json(path: str | os.PathLike, obj: object) -> None:
    """Atomically write sorted, indented JSON."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def scene_done(out: str | os.PathLike, index: int, views: int) -> bool:
    """True when the scene file and all ``views`` view files exist."""
    out = Path(out)
    if not (out / scene_file_name(index)).is_file():
        return False
    return all((out / view_file_name(index, k)).is_file() for k in range(views))


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists (signal 0; a process of another user counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_temp_files(out: str | os.PathLike) -> int:
    """Remove leftover temp files of killed runs; returns how many."""
    n = 0
    for p in Path(out).iterdir():
        if _TMP_RE.match(p.name) and p.is_file():
            pid = p.name[:-4].rsplit(".", 1)[-1]
            if pid.isdigit() and int(pid) != os.getpid() and pid_alive(int(pid)):
                continue  # another shard is writing it right now
            try:
                p.unlink()
                n += 1
            except OSError:
                pass
    return n
