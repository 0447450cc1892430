"""A capture held in memory (arrays, not files): what ``regnet-serve`` requests and ROS bag messages carry.

:func:`capture_from_arrays` checks the arrays of one capture, a depth image with its intrinsics (and
optionally a colour image, a mask and instance ids), or a cloud (and its colours), and returns the
camera-frame cloud the detector takes, exactly as ``regnet-infer --depth ... --intrinsics ...`` builds it
from files (:func:`regnet.io.clouds.depth_to_cloud`, :func:`regnet.io.clouds.pixel_colors`). Every problem
raises :class:`~regnet.core.inputs.InputError` naming the array (``depth``, ``intrinsics``, ...), so a server
answers it with a 400 and one line, a command with exit 2 and one line.

Each grasp is also given as a ROS pose (:func:`ros_pose`): position and quaternion (x, y, z, w).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.inputs import InputError
from .clouds import depth_to_cloud


class Capture(NamedTuple):
    """One capture as the detector takes it."""

    points: np.ndarray
    """``(N, 3)`` metres, camera frame for a depth image."""
    colors: np.ndarray | None
    """``(N, 3)`` rgb in [0, 1], or None."""
    instance: np.ndarray | None
    """``(N,)`` instance ids per point (0 = background), or None."""


def _array(a, name: str, ndim: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "uif" or a.ndim not in ndim:
        raise InputError(f"{name}: expected a {' or '.join(f'{d}-D' for d in ndim)} numeric array, got dtype "
                         f"{a.dtype} and shape {a.shape}")
    return a


def _same_size(a: np.ndarray, name: str, shape: tuple[int, int]) -> None:
    if a.shape[:2] != tuple(shape):
        raise InputError(f"{name}: size {a.shape[1]} x {a.shape[0]} differs from the depth image's "
                         f"{shape[1]} x {shape[0]}")


def depth_metres(depth, depth_scale: float = 1000.0, name: str = "depth") -> np.ndarray:
    """``(H, W)`` float64 metres (0 = no reading) from an integer depth image in units of ``1 / depth_scale``
    metres, or a float image already in metres (``depth_scale`` is then not applied); NaN, inf and
    negative readings become 0."""
    d = _array(depth, name, (2, 3))
    if d.ndim == 3:
        if d.shape[2] != 1:
            raise InputError(f"{name}: a depth image has one channel, this one has {d.shape[2]}")
        d = d[:, :, 0]
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"depth_scale must be a positive number of depth units per metre, got {depth_scale}")
    m = d.astype(np.float64) / (depth_scale if d.dtype.kind in "ui" else 1.0)
    m[~np.isfinite(m) | (m < 0)] = 0.0
    if not (m > 0).any():
        raise InputError(f"{name}: no pixel has a depth reading (all zero)")
    return m


def check_mask_values(m: np.ndarray, name: str) -> None:
    """A mask image is numbers or bools without NaN / inf (0: unused, non-zero: used); InputError naming ``name``."""
    if m.dtype.kind == "f" and not np.isfinite(m).all():
        raise InputError(f"{name}: holds NaN or inf; a mask is 0 (unused) or non-zero (used)")


def check_instances(seg: np.ndarray, inst: np.ndarray, name: str) -> None:
    """A segmentation image: integer ids, none negative, and some pixel with a depth reading (``inst``, the ids
    of those pixels) holding an id of 1 or more (0 is the background); InputError naming ``name``."""
    if seg.dtype.kind not in "ui":
        raise InputError(f"{name}: instance ids must be integers, got {seg.dtype}")
    if seg.dtype.kind == "i" and (seg < 0).any():
        raise InputError(f"{name}: holds negative ids (min {int(seg.min())}); ids are 0 (background) or 1 and more")
    if not (inst > 0).any():
        raise InputError(f"{name}: no pixel with a depth reading has an instance id of 1 or more (0 is the background)")


def capture_from_arrays(depth=None, intrinsics=None, depth_scale: float = 1000.0, rgb=None, mask=None,
                        segmentation=None, points=None, colors=None) -> Capture:
    """The cloud of a depth image (with ``intrinsics`` fx fy cx cy, pixels; optional ``rgb`` (H, W, 3),
    ``mask`` (H, W: non-zero pixels are used) and ``segmentation`` (H, W instance ids)), or of ``points``
    (N, 3) metres with optional ``colors`` (N, 3) in [0, 1] or 0-255. Exactly one of ``depth`` and
    ``points``."""
    if (depth is None) == (points is None):
        raise InputError("give either depth (with intrinsics) or points")
    if points is not None:
        for name, v in (("intrinsics", intrinsics), ("rgb", rgb), ("mask", mask), ("segmentation", segmentation)):
            if v is not None:
                raise InputError(f"{name} needs depth (it refers to the depth image's pixels); a cloud takes colors")
        pts = _array(points, "points", (2,))
        if pts.shape[1:] != (3,):
            raise InputError(f"points must have shape (N, 3), got {pts.shape}")
        cols = None
        if colors is not None:
            cols = _array(colors, "colors", (2,))
            if cols.shape != pts.shape:
                raise InputError(f"colors must have shape {pts.shape} like points, got {cols.shape}")
            cols = cols.astype(np.float64) / (255.0 if cols.dtype.kind in "ui" else 1.0)
        return Capture(pts.astype(np.float64), cols, None)
    if colors is not None:
        raise InputError("colors go with points; a depth image takes rgb")
    if intrinsics is None:
        raise InputError("depth needs intrinsics (fx, fy, cx, cy in pixels)")
    k = _array(intrinsics, "intrinsics", (1, 2)).reshape(-1)
    if k.shape != (4,):
        raise InputError(f"intrinsics must be 4 numbers (fx, fy, cx, cy), got {k.size}")
    d = depth_metres(depth, depth_scale)
    if mask is not None:
        m = _array(mask, "mask", (2, 3))
        _same_size(m, "mask", d.shape)
        check_mask_values(m, "mask")
        d = np.where((m if m.ndim == 2 else m[:, :, 0]) != 0, d, 0.0)
        if not (d > 0).any():
            raise InputError("mask: no masked pixel has a depth reading")
    try:
        pts, flat = depth_to_cloud(d, tuple(float(v) for v in k))
    except InputError as e:
        raise InputError(str(e).replace("--intrinsics", "intrinsics")) from None
    cols = None
    if rgb is not None:
        c = _array(rgb, "rgb", (3,))
        _same_size(c, "rgb", d.shape)
        if c.shape[2] < 3:
            raise InputError(f"rgb: expected a colour image with 3 channels, got shape {c.shape}")
        scale = 65535.0 if c.dtype == np.uint16 else 255.0 if c.dtype.kind in "ui" else 1.0
        cols = c.reshape(-1, c.shape[2])[flat, :3] / scale  # pixel_colors' scaling, on the pixels with depth only
    inst = None
    if segmentation is not None:
        s = _array(segmentation, "segmentation", (2,))
        _same_size(s, "segmentation", d.shape)
        inst = s.reshape(-1)[flat].astype(np.int64) if s.dtype.kind in "ui" else np.zeros(0, np.int64)
        check_instances(s, inst, "segmentation")
    return Capture(pts, cols, inst)


def ros_pose(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(position (n, 3), quaternion (n, 4) as x, y, z, w)`` of ``(n, 4, 4)`` poses (geometry_msgs/Pose's
    order; the quaternion with w >= 0)."""
    from scipy.spatial.transform import Rotation

    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if not len(poses):
        return np.zeros((0, 3)), np.zeros((0, 4))
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # scalar last: x, y, z, w
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)
    return poses[:, :3, 3].copy(), q
