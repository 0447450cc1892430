"""Headless drawing and export of clouds with grippers (no display, no plotting library).

* :func:`write_png` writes an ``(H, W, 3)`` uint8 image (numpy + zlib), atomically.
* :func:`render_grasps` draws a cloud and grippers (real dimensions from the
  GripperConfig, coloured by score from red to green) from a virtual camera.
* :func:`export_scene` writes the cloud plus gripper box meshes as ``.ply``
  (vertices with colours + faces; any viewer) or ``.glb`` (needs trimesh).
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np

from .geometry.grasp_set import GraspSet
from .geometry.gripper import GripperConfig

_BOX_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
_BOX_FACES = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
              (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]


def write_png(path: str | os.PathLike, img: np.ndarray) -> None:
    """Writes an ``(H, W, 3)`` uint8 image as PNG (temp file, then rename)."""
    img = np.ascontiguousarray(img, np.uint8)
    H, W, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(H))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", W, H, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    tmp = f"{os.fspath(path)}.tmp"
    Path(tmp).write_bytes(png)
    os.replace(tmp, path)


def gripper_corners(grasps: GraspSet, gripper: GripperConfig) -> np.ndarray:
    """``(n, 3, 8, 3)``: world corners of the palm and the two fingers of every grasp."""
    parts = gripper.gripper_mesh_boxes()
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    local = np.stack([c + signs * h for c, h in parts.values()])  # (3, 8, 3)
    R, t = grasps.rotations, grasps.centers
    return np.einsum("nij,pkj->npki", R, local) + t[:, None, None, :]


def score_colors(scores: np.ndarray) -> np.ndarray:
    """Red (low) -> green (high) uint8 colours for scores in [0, 1]."""
    s = np.clip(np.asarray(scores, float), 0, 1)[:, None]
    return (np.array([220, 40, 40]) * (1 - s) + np.array([40, 200, 60]) * s).astype(np.uint8)


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rows: camera x (right), y (down), z (forward) for a camera at ``eye`` looking at ``target``."""
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    return np.stack([r, -np.cross(r, f), f])


def render_grasps(points: np.ndarray, colors: np.ndarray | None, grasps: GraspSet, gripper: GripperConfig,
                  width: int = 800, height: int = 600, up: np.ndarray | None = None) -> np.ndarray:
    """An ``(H, W, 3)`` picture: points splatted with a z-buffer, grippers as wireframes.

    ``up`` is the scene's up direction in the points' frame (default +z)."""
    pts = np.asarray(points, float)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float) / np.linalg.norm(up)
    centre = np.median(pts, axis=0)
    ext = np.percentile(np.linalg.norm(pts - centre, axis=1), 95) + 1e-6
    side = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    eye = centre + up * 1.6 * ext - side * 1.6 * ext
    M = _look_at(eye, centre, up)  # the eye sits 45 degrees off the up axis, never on it
    fpx = 0.9 * width

    def project(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = (p - eye) @ M.T
        z = np.maximum(c[..., 2], 1e-6)
        return np.stack([fpx * c[..., 0] / z + width / 2, fpx * c[..., 1] / z + height / 2], -1), c[..., 2]

    img = np.full((height, width, 3), 255, np.uint8)
    zbuf = np.full((height, width), np.inf)
    uv, z = project(pts)
    col = np.full((len(pts), 3), 120, np.uint8) if colors is None else np.asarray(colors)
    if col.dtype != np.uint8:
        col = (np.clip(col, 0, 1) * 255).astype(np.uint8)
    order = np.argsort(-z)  # far to near, so near points win
    for du in (0, 1):
        for dv in (0, 1):
            x = uv[order, 0].astype(int) + du
            y = uv[order, 1].astype(int) + dv
            ok = (x >= 0) & (x < width) & (y >= 0) & (y < height) & (z[order] > 0)
            img[y[ok], x[ok]] = col[order][ok]
            zbuf[y[ok], x[ok]] = np.minimum(zbuf[y[ok], x[ok]], z[order][ok])
    if len(grasps):
        corners = gripper_corners(grasps, gripper)
        cols = score_colors(grasps.scores)
        for g in np.argsort(grasps.scores):  # best drawn last (on top)
            cuv, _ = project(corners[g].reshape(-1, 3))
            cuv = cuv.reshape(3, 8, 2)
            for part in cuv:
                for a, b in _BOX_EDGES:
                    _line(img, part[a], part[b], cols[g])
    return img


def _line(img: np.ndarray, p0: np.ndarray, p1: np.ndarray, color) -> None:
    H, W, _ = img.shape
    n = int(max(abs(p1[0] - p0[0]), abs(p1[1] - p0[1]), 1))
    if n > 4 * (H + W):
        return
    t = np.linspace(0, 1, n + 1)[:, None]
    q = (p0 + (p1 - p0) * t).astype(int)
    ok = (q[:, 0] >= 0) & (q[:, 0] < W) & (q[:, 1] >= 0) & (q[:, 1] < H)
    img[q[ok, 1], q[ok, 0]] = color


def export_scene(path: str | os.PathLike, points: np.ndarray, colors: np.ndarray | None, grasps: GraspSet,
                 gripper: GripperConfig) -> None:
    """The cloud with one box mesh per gripper part: ``.ply`` (binary, vertices + faces) or ``.glb``."""
    path = os.fspath(path)
    pts = np.asarray(points, np.float32)
    col = np.full((len(pts), 3), 160, np.uint8) if colors is None else np.asarray(colors)
    if col.dtype != np.uint8:
        col = (np.clip(col, 0, 1) * 255).astype(np.uint8)
    corners = gripper_corners(grasps, gripper).reshape(-1, 8, 3) if len(grasps) else np.zeros((0, 8, 3))
    gcol = np.repeat(score_colors(grasps.scores), 3 * 8, axis=0) if len(grasps) else np.zeros((0, 3), np.uint8)
    faces = (np.array(_BOX_FACES)[None] + 8 * np.arange(len(corners))[:, None, None]).reshape(-1, 3) + len(pts)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".glb":
        try:
            import trimesh
        except ImportError as e:
            raise ValueError("exporting .glb needs trimesh (pip install trimesh); .ply works without it") from e
        scene = trimesh.Scene([trimesh.PointCloud(pts, colors=col)])
        if len(corners):
            scene.add_geometry(trimesh.Trimesh(corners.reshape(-1, 3), faces - len(pts), vertex_colors=gcol, process=False))
        data = scene.export(file_type="glb")
    elif ext == ".ply":
        verts = np.concatenate([pts, corners.reshape(-1, 3).astype(np.float32)])
        vcol = np.concatenate([col, gcol]).astype(np.uint8)
        header = ("ply\nformat binary_little_endian 1.0\n"
                  f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
                  "property uchar red\nproperty uchar green\nproperty uchar blue\n"
                  f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
        vdt = np.dtype([("p", "<f4", 3), ("c", "u1", 3)])
        v = np.empty(len(verts), vdt)
        v["p"], v["c"] = verts, vcol
        fdt = np.dtype([("n", "u1"), ("i", "<i4", 3)])
        f = np.empty(len(faces), fdt)
        f["n"], f["i"] = 3, faces
        data = header + v.tobytes() + f.tobytes()
    else:
        raise ValueError(f"--export must end in .ply or .glb, got {path!r}")
    tmp = f"{path}.tmp"
    Path(tmp).write_bytes(data)
    os.replace(tmp, path)
