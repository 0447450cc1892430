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

import os

import numpy as np

from ._open3d import import_open3d


class InputError(ValueError):
    """Bad user input; the message is meant for the user as is."""


def _o3d():
    try:
        return import_open3d()
    except ImportError as e:
        raise InputError(f"reading this format needs open3d: {e}; or pass a .npy/.npz file") from None


def read_cloud(path: str, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray | None]:
    """``(points (N, 3) float64 metres, colors (N, 3) in [0, 1] or None)`` from a file."""
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    cols = None
    if ext in (".ply", ".pcd", ".xyz", ".xyzrgb", ".pts"):
        o3d = _o3d()
        pc = o3d.io.read_point_cloud(path)
        pts = np.asarray(pc.points, dtype=np.float64)
        if pc.has_colors():
            cols = np.asarray(pc.colors, dtype=np.float64)
        if len(pts) == 0 and os.path.getsize(path) > 0 and ext == ".ply":
            raise InputError(f"{path}: no points could be read (is it a valid point-cloud PLY?)")
    elif ext in (".npy", ".npz"):
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as e:  # noqa: BLE001
            raise InputError(f"{path}: unreadable numpy file ({e})") from None
        if isinstance(data, np.lib.npyio.NpzFile):
            if "points" not in data.files:
                raise InputError(f"{path}: an .npz needs an array named 'points' (N, 3) [and 'colors'], got {data.files}")
            arr = np.asarray(data["points"])
            cols = np.asarray(data["colors"]) if "colors" in data.files else None
        else:
            arr = np.asarray(data)
        if arr.ndim != 2 or arr.shape[1] not in (3, 6):
            raise InputError(f"{path}: expected an N x 3 or N x 6 array, got shape {arr.shape}")
        pts = arr[:, :3].astype(np.float64)
        if arr.shape[1] == 6 and cols is None:
            cols = arr[:, 3:6].astype(np.float64)
    else:
        raise InputError(f"{path}: unknown format {ext or '(no extension)'}; use .ply, .pcd, .xyz, .npy or .npz")
    if cols is not None:
        cols = cols.astype(np.float64)
        if cols.max(initial=0) > 1.0:
            cols = cols / 255.0
    return pts * scale, cols


def cloud_from_depth(depth_path: str, intrinsics: tuple[float, float, float, float], depth_scale: float = 1000.0,
                     rgb_path: str | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Camera-frame cloud from a depth image (values / depth_scale = metres) and pinhole intrinsics."""
    o3d = _o3d()
    for p in (depth_path, rgb_path):
        if p is not None and not os.path.exists(p):
            raise InputError(f"{p}: no such file")
    depth = np.asarray(o3d.io.read_image(depth_path), dtype=np.float64)
    if depth.ndim != 2 or depth.size == 0:
        raise InputError(f"{depth_path}: not a single-channel depth image")
    fx, fy, cx, cy = intrinsics
    if fx <= 0 or fy <= 0:
        raise InputError("--intrinsics: fx and fy must be positive")
    v, u = np.nonzero(depth > 0)
    z = depth[v, u] / depth_scale
    pts = np.column_stack([(u - cx) * z / fx, (v - cy) * z / fy, z])
    cols = None
    if rgb_path:
        rgb = np.asarray(o3d.io.read_image(rgb_path))
        if rgb.shape[:2] != depth.shape:
            raise InputError(f"{rgb_path}: size {rgb.shape[:2]} differs from the depth image {depth.shape}")
        cols = rgb[v, u, :3].astype(np.float64) / 255.0
    return pts, cols


def check_cloud(points: np.ndarray, name: str = "the cloud") -> np.ndarray:
    """Drops non-finite points; raises for empty, all-NaN or millimetre-scaled clouds."""
    if len(points) == 0:
        raise InputError(f"{name} is empty")
    finite = np.isfinite(points).all(axis=1)
    if not finite.any():
        raise InputError(f"{name} has no finite points (all NaN or inf)")
    ext = np.ptp(points[finite], axis=0).max()
    if ext > 20.0:
        raise InputError(f"{name} spans {ext:.0f} units: it looks like millimetres; pass --scale 0.001 to use metres")
    return finite


def table_frame(points: np.ndarray, seed: int = 0, distance: float = 0.01) -> np.ndarray:
    """``T_world_input (4, 4)``: z along the dominant plane's normal (towards the sensor at the
    input origin), the plane at z = 0, origin under the inliers' centroid. Raises if no plane is found."""
    o3d = _o3d()
    o3d.utility.random.seed(seed)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if len(points) < 100:
        raise InputError(f"too few points ({len(points)}) to find the table plane; need at least 100")
    (a, b, c, d), inliers = pc.segment_plane(distance_threshold=distance, ransac_n=3, num_iterations=1000)
    if len(inliers) < max(100, 0.1 * len(points)):
        raise InputError("no table plane found (the largest plane holds under 10% of the points); "
                         "pass --extrinsics T.txt (camera to world, z up, table at z = 0)")
    n = np.array([a, b, c], float)
    n /= np.linalg.norm(n)
    p0 = points[inliers].mean(axis=0)
    if np.dot(n, -p0) < 0:  # the sensor is at the input origin: the normal points to it
        n = -n
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - n[1] * n
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    R = np.stack([x, y, n])  # rows: world axes in input coordinates
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ p0
    return T


def read_extrinsics(path: str) -> np.ndarray:
    """A 4 x 4 camera-to-world matrix from a text file."""
    try:
        T = np.loadtxt(path, dtype=np.float64)
    except Exception as e:  # noqa: BLE001
        raise InputError(f"--extrinsics {path}: unreadable ({e})") from None
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InputError(f"--extrinsics {path}: expected a finite 4 x 4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
        raise InputError(f"--extrinsics {path}: the rotation part is not a rotation")
    return T
