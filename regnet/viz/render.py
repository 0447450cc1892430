"""Headless pictures and self-contained exports of clouds with grippers (no display, no plotting library).

* :func:`render_grasps` draws a cloud with solid, shaded grippers (palm and two
  fingers from :meth:`GripperConfig.gripper_mesh_boxes`, a real hand's body
  translucent) coloured by score, a
  colour bar, eye-dome-lit points and a z-buffer, from one or several views
  derived from the table normal (``"oblique"``, ``"top"``, ``"side"``), tiled.
* :func:`export_scene` writes the cloud plus gripper box meshes as ``.ply``
  (any viewer), ``.glb`` (needs trimesh) or ``.html`` (an offline WebGL page:
  orbit, pan, zoom, legend; the viewer is ``regnet/viz/viewer.html``, our own code).
* PNG files are written by :func:`regnet.viz.raster.write_png` (the one 2-D rasteriser).
"""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from ..core.atomic import write_atomic
from ..geometry.grasp_set import GraspSet
from ..geometry.gripper import GripperConfig
from .raster import convex_fragments, draw_text, text_width

__all__ = ["Camera", "SCORE_STOPS", "VIEWS", "export_scene", "gripper_corners", "gripper_quads", "render_grasps",
           "scene_html", "score_colors", "view_camera", "view_cameras"]

# corner k of a box has signs (x, y, z) = bits (4, 2, 1) of k; each face listed counter-clockwise seen from outside
_BOX_QUADS = np.array([(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)])
_BOX_NORMALS = np.array([(-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)], float)
_BOX_FACES = np.concatenate([_BOX_QUADS[:, [0, 1, 2]], _BOX_QUADS[:, [0, 2, 3]]])  # (12, 3) outward triangles
_SIGNS = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)

SCORE_STOPS = ((0.0, (215, 48, 39)), (0.5, (250, 200, 45)), (1.0, (30, 160, 75)))
"""Score colour map: piecewise linear red (0) -> yellow (0.5) -> green (1), uint8 rgb."""

VIEWS = {"oblique": (50.0, 0.0), "top": (90.0, 0.0), "side": (8.0, 90.0)}
"""View name -> (elevation above the table plane, azimuth about the table normal), degrees."""

_BACKGROUND = (255, 255, 255)


def score_colors(scores: np.ndarray) -> np.ndarray:
    """``(n,)`` scores (clipped to [0, 1]) -> ``(n, 3)`` uint8 colours of :data:`SCORE_STOPS`."""
    s = np.clip(np.asarray(scores, float), 0.0, 1.0)
    at = np.array([p for p, _ in SCORE_STOPS])
    rgb = np.array([c for _, c in SCORE_STOPS], float)
    return np.stack([np.interp(s, at, rgb[:, k]) for k in range(3)], axis=-1).round().astype(np.uint8)


def gripper_corners(grasps: GraspSet, gripper: GripperConfig) -> np.ndarray:
    """``(n, 3, 8, 3)``: world corners of the palm and the two fingers of every grasp, metres
    (corner k has the box's signs (x, y, z) = bits (4, 2, 1) of k)."""
    parts = gripper.gripper_mesh_boxes()
    local = np.stack([c + _SIGNS * h for c, h in parts.values()])  # (3, 8, 3)
    T = grasps.poses
    return np.einsum("nij,pkj->npki", T[:, :3, :3], local) + T[:, None, None, :3, 3]


class GripperQuads(NamedTuple):
    """The faces of every gripper box: corners ``(Q, 4, 3)`` (counter-clockwise seen from
    outside, metres), outward unit normals ``(Q, 3)``, the grasp index ``(Q,)`` of each, and
    ``body`` ``(Q,)`` bool: the face is one of the hand's body (:attr:`GripperConfig.body_parts`:
    housing, wrist stub), which :func:`render_grasps` draws translucent."""

    corners: np.ndarray
    normals: np.ndarray
    grasp: np.ndarray
    body: np.ndarray


def gripper_quads(grasps: GraspSet, gripper: GripperConfig) -> GripperQuads:
    """The faces of every grasp's boxes (:attr:`GripperConfig.hand_parts`: palm, two fingers, then the
    body's parts: ``Q = 6 x parts x n``, grasp by grasp, box by box in
    :meth:`GripperConfig.gripper_mesh_boxes` order) as :class:`GripperQuads`."""
    n = len(grasps)
    corners = gripper_corners(grasps, gripper)[:, :, _BOX_QUADS]  # (n, parts, 6, 4, 3)
    parts = corners.shape[1]
    normals = np.einsum("nij,fj->nfi", grasps.poses[:, :3, :3], _BOX_NORMALS)  # (n, 6, 3)
    normals = np.broadcast_to(normals[:, None], (n, parts, 6, 3))
    body = np.repeat(np.isin(gripper.hand_parts, gripper.body_parts), 6)  # (parts * 6,)
    return GripperQuads(corners.reshape(-1, 4, 3), normals.reshape(-1, 3), np.repeat(np.arange(n), 6 * parts),
                        np.tile(body, n))


class Camera(NamedTuple):
    """A pinhole camera: ``rotation`` rows are its x (right), y (down), z (forward)
    axes in the scene frame; ``eye`` (3,) metres; ``focal`` pixels; ``principal`` (2,) pixels."""

    rotation: np.ndarray
    eye: np.ndarray
    focal: float
    principal: np.ndarray

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(..., 3)`` points -> pixel coordinates ``(..., 2)`` and depth ``(...)`` (metres, along z)."""
        c = np.einsum("ij,...j->...i", self.rotation, np.asarray(p, float) - self.eye)  # einsum: no BLAS threads
        z = c[..., 2]
        zs = np.maximum(z, 1e-9)
        return self.focal * c[..., :2] / zs[..., None] + self.principal, z


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _horizontal(up: np.ndarray) -> np.ndarray:
    """The azimuth-0 direction in the table plane: the one that keeps the input frame's x axis
    pointing right (``x_axis x up``; for a camera-frame cloud, the side the sensor looks from)."""
    for axis in np.eye(3):
        d = np.cross(axis, up)
        if np.linalg.norm(d) > 0.3:
            return _unit(d)
    raise AssertionError("unreachable: some axis is not parallel to up")


def view_camera(view: str, centre: np.ndarray, radius: float, up: np.ndarray, fit: np.ndarray,
                width: int, height: int, margin: tuple[int, int, int, int] = (8, 24, 8, 8)) -> Camera:
    """The camera of a named view (:data:`VIEWS`), framed to show ``fit``.

    Args:
        view: a key of :data:`VIEWS`.
        centre: ``(3,)`` point it looks at; radius: scene size (metres): the eye
            sits ``3 * radius`` from ``centre``.
        up: ``(3,)`` unit table normal; the view's elevation is measured from the table plane.
        fit: ``(m, 3)`` points the picture must contain (in front of the eye).
        width, height: image size, pixels; margin: free pixels (left, top, right, bottom).
    """
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}: choose from {', '.join(VIEWS)}")
    elevation, azimuth = np.deg2rad(VIEWS[view])
    d0 = _horizontal(up)
    d = np.cos(azimuth) * d0 + np.sin(azimuth) * np.cross(up, d0)
    back = np.cos(elevation) * d + np.sin(elevation) * up
    z = -back
    x = _unit(np.cross(up, d))
    R = np.stack([x, np.cross(z, x), z])
    eye = centre + 3.0 * radius * back
    c = np.einsum("ij,nj->ni", R, fit - eye)
    c = c[c[:, 2] > 0.05 * radius]
    if len(c) == 0:
        return Camera(R, eye, float(width), np.array([width / 2, height / 2]))
    t = c[:, :2] / c[:, 2:3]
    lo, hi = t.min(axis=0), t.max(axis=0)
    left, top, right, bottom = margin
    avail = np.array([width - left - right, height - top - bottom], float)
    focal = float(np.min(avail / np.maximum(hi - lo, 1e-6)))
    principal = np.array([left, top]) + avail / 2 - focal * (lo + hi) / 2
    return Camera(R, eye, focal, principal)


def _eye_dome(depth: np.ndarray, strength: float = 25.0, empty: float = 0.015) -> np.ndarray:
    """Eye-dome lighting of a depth image: ``(H, W)`` depths (inf = empty) -> shade factors in (0, 1].

    Each pixel darkens by how much nearer its 8 neighbours (2 px away) are in
    log depth; an empty neighbour counts as ``empty`` nearer, so silhouettes
    get an outline. Needs no normals."""
    filled = np.isfinite(depth)
    logd = np.log(np.where(filled, depth, 1.0))
    H, W = depth.shape
    pad = np.pad(logd, 2)
    pad_filled = np.pad(filled, 2)
    response = np.zeros((H, W))
    for dy, dx in ((-2, 0), (2, 0), (0, -2), (0, 2), (-2, -2), (-2, 2), (2, -2), (2, 2)):
        nb = pad[2 + dy : 2 + dy + H, 2 + dx : 2 + dx + W]
        nb_filled = pad_filled[2 + dy : 2 + dy + H, 2 + dx : 2 + dx + W]
        response += np.where(nb_filled, np.maximum(0.0, logd - nb), empty)
    return np.where(filled, np.exp(-strength * response / 8.0), 1.0)


def _point_colors(points: np.ndarray, colors: np.ndarray | None, up: np.ndarray) -> np.ndarray:
    """``(n, 3)`` float rgb in [0, 1]: the given colours, or a blue-grey ramp by height above the lowest points."""
    if colors is not None:
        col = np.asarray(colors)
        return col / 255.0 if col.dtype == np.uint8 else np.clip(np.asarray(col, float), 0.0, 1.0)
    h = np.einsum("nj,j->n", points, up)
    lo, hi = np.percentile(h, [2, 98]) if len(h) else (0.0, 1.0)
    t = np.clip((h - lo) / max(hi - lo, 1e-6), 0.0, 1.0)[:, None]
    return np.array([0.42, 0.47, 0.55]) * (1 - t) + np.array([0.86, 0.84, 0.80]) * t


def _auto_point_size(ij: np.ndarray) -> int:
    """Splat size (1-5 px) that roughly closes the gaps: ``sqrt(2 area / n)`` over the points' pixel extent."""
    if len(ij) < 2:
        return 2
    lo, hi = np.percentile(ij, [2, 98], axis=0)
    area = float(np.prod(np.maximum(hi - lo, 1)))
    return int(np.clip(round(np.sqrt(2 * area / len(ij))), 1, 5))


def _raster_faces(quads: GripperQuads, which: np.ndarray, cam: Camera, width: int, height: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The nearest front face of ``quads[which]`` at every pixel: depth ``(npix,)`` (inf: none) and the
    face's index into ``quads`` ``(npix,)`` (-1: none)."""
    npix = width * height
    zbuf, face = np.full(npix, np.inf), np.full(npix, -1)
    centres = quads.corners.mean(axis=1)
    vis = which & (np.einsum("qi,qi->q", quads.normals, cam.eye - centres) > 0)  # back faces culled
    qi = np.nonzero(vis)[0]
    quv, qz = cam.project(quads.corners[qi])
    ahead = (qz > 1e-6).all(1)
    qi, quv, qz = qi[ahead], quv[ahead], qz[ahead]
    frag = convex_fragments(quv, qz, width, height)
    np.minimum.at(zbuf, frag.pixel, frag.depth)
    win = frag.depth <= zbuf[frag.pixel]
    face[frag.pixel[win]] = qi[frag.polygon[win]]
    return zbuf, face


def _outline(face: np.ndarray, width: int, height: int) -> np.ndarray:
    """``(npix,)`` bool: pixels where the visible face (``-1``: none) changes to a neighbour's."""
    vf = face.reshape(height, width)
    edge = np.zeros((height, width), bool)
    edge[:, 1:] |= vf[:, 1:] != vf[:, :-1]
    edge[:, :-1] |= vf[:, 1:] != vf[:, :-1]
    edge[1:, :] |= vf[1:, :] != vf[:-1, :]
    edge &= vf >= 0
    return edge.reshape(-1)


def _render_tile(pts: np.ndarray, pcol: np.ndarray, quads: GripperQuads, qcol: np.ndarray, cam: Camera,
                 width: int, height: int, point_size: int | None, ghost: float, body_opacity: float) -> np.ndarray:
    """One view: points and gripper faces through one z-buffer; occluded grippers shown at ``ghost`` opacity;
    the hands' bodies (housing, wrist) laid over the rest at ``body_opacity``."""
    npix = width * height
    uv, z = cam.project(pts)
    front = (z > 1e-6) & (uv[:, 0] > -8) & (uv[:, 0] < width + 8) & (uv[:, 1] > -8) & (uv[:, 1] < height + 8)
    ij = np.floor(uv[front]).astype(np.int64)
    zf, cf = z[front], np.nonzero(front)[0]
    if point_size is None:
        point_size = _auto_point_size(ij)
    off = np.arange(point_size) - (point_size - 1) // 2
    px, py = np.broadcast_arrays(ij[:, 0, None, None] + off[None, :, None], ij[:, 1, None, None] + off[None, None, :])
    px, py = px.reshape(len(ij), point_size ** 2), py.reshape(len(ij), point_size ** 2)
    ok = (px >= 0) & (px < width) & (py >= 0) & (py < height)
    pix = (py * width + px)[ok]
    pdepth = np.broadcast_to(zf[:, None], ok.shape)[ok]
    pid = np.broadcast_to(cf[:, None], ok.shape)[ok]
    zpt = np.full(npix, np.inf)
    np.minimum.at(zpt, pix, pdepth)
    win = pdepth <= zpt[pix]
    img = np.empty((npix, 3))
    img[:] = np.array(_BACKGROUND) / 255.0
    img[pix[win]] = pcol[pid[win]]
    img *= _eye_dome(zpt.reshape(height, width)).reshape(-1, 1)

    if len(quads.grasp):
        light = _unit(np.array([-0.45, -0.75, -1.0]))  # camera frame: from the upper left, behind the viewer
        lambert = np.clip((quads.normals @ cam.rotation.T) @ light, 0.0, 1.0)
        shaded = qcol[quads.grasp] / 255.0 * (0.45 + 0.55 * lambert)[:, None]
        # the palm and fingers: solid, through the points' z-buffer
        zg, face = _raster_faces(quads, ~quads.body, cam, width, height)
        has = face >= 0
        front_g = has & (zg < zpt)
        behind = has & ~front_g
        img[front_g] = shaded[face[front_g]]
        img[behind] = (1 - ghost) * img[behind] + ghost * shaded[face[behind]]
        img[_outline(np.where(front_g, face, -1), width, height)] *= 0.45  # between boxes, faces, grippers
        # the body (housing, wrist): translucent over whatever is nearer the camera than it is not
        if quads.body.any() and body_opacity > 0:
            zb, bface = _raster_faces(quads, quads.body, cam, width, height)
            front_b = (bface >= 0) & (zb < np.minimum(zpt, zg))
            img[front_b] = (1 - body_opacity) * img[front_b] + body_opacity * shaded[bface[front_b]]
            img[_outline(np.where(front_b, bface, -1), width, height)] *= 1 - 0.55 * body_opacity
    return (np.clip(img, 0.0, 1.0) * 255).round().astype(np.uint8).reshape(height, width, 3)


_COLORBAR_WIDTH = 64


def _draw_colorbar(img: np.ndarray, x: int, y: int, h: int) -> None:
    """The score colour bar (16 px wide, ``h`` tall, 1 at the top) with its title and labels, at ``(x, y)``."""
    draw_text(img, "SCORE", x - 4, y - 18)
    s = np.linspace(1.0, 0.0, h)
    img[y : y + h, x : x + 16] = score_colors(s)[:, None, :]
    img[y - 1, x - 1 : x + 17] = img[y + h, x - 1 : x + 17] = 0
    img[y - 1 : y + h + 1, x - 1] = img[y - 1 : y + h + 1, x + 16] = 0
    for v in (0.0, 0.5, 1.0):
        ty = y + int(round((1 - v) * (h - 1)))
        img[ty, x + 16 : x + 20] = 0
        draw_text(img, f"{v:.1f}", x + 22, ty - 5)


def _all_quads(grasps: GraspSet, gripper: GripperConfig) -> GripperQuads:
    if len(grasps):
        return gripper_quads(grasps, gripper)
    return GripperQuads(np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, bool))


def _drawn(n: int, width: int, height: int) -> np.ndarray | slice:
    """The points a ``width x height`` tile draws: all, or a seeded subset of ``2 * width * height``
    (more cannot show; a 900k-point capture draws 3x faster and looks the same)."""
    limit = 2 * width * height
    if n <= limit:
        return slice(None)
    return np.sort(np.random.default_rng(0).choice(n, limit, replace=False))


def view_cameras(points: np.ndarray, grasps: GraspSet, gripper: GripperConfig, width: int = 800, height: int = 600,
                 up: np.ndarray | None = None, views: Sequence[str] = ("oblique",)) -> list[Camera]:
    """The cameras :func:`render_grasps` draws its tiles with (same arguments), one per view.

    Each looks at the cloud's median from ``3 x`` its 95th-percentile radius and
    frames the points inside their 1-99% range per axis plus every gripper corner;
    the last tile keeps a right margin free for the colour bar. A camera's pixel
    coordinates are those of its own tile (tile k starts at column ``k * width``)."""
    if not views:
        raise ValueError("views must name at least one view")
    pts = np.asarray(points, float).reshape(-1, 3)[_drawn(len(points), width, height)]
    up = np.array([0.0, 0.0, 1.0]) if up is None else _unit(np.asarray(up, float))
    gc = _all_quads(grasps, gripper).corners.reshape(-1, 3)
    if len(pts):
        centre = np.median(pts, axis=0)
        radius = float(np.percentile(np.linalg.norm(pts - centre, axis=1), 95)) + 1e-3
        lo, hi = np.percentile(pts, [1, 99], axis=0)
        inlier = pts[(pts >= lo).all(1) & (pts <= hi).all(1)]
    else:
        centre = gc.mean(axis=0) if len(gc) else np.zeros(3)
        radius, inlier = 0.2, np.zeros((0, 3))
    fit = np.concatenate([inlier[:: max(1, len(inlier) // 20_000)], gc])  # framing needs no more
    if len(fit) == 0:
        fit = centre[None]
    return [view_camera(view, centre, radius, up, fit, width, height,
                        margin=(8, 24, _COLORBAR_WIDTH if k == len(views) - 1 else 8, 8))
            for k, view in enumerate(views)]


def render_grasps(points: np.ndarray, colors: np.ndarray | None, grasps: GraspSet, gripper: GripperConfig,
                  width: int = 800, height: int = 600, up: np.ndarray | None = None,
                  views: Sequence[str] = ("oblique",), point_size: int | None = None, ghost: float = 0.3,
                  body_opacity: float = 0.25) -> np.ndarray:
    """A picture of a cloud with its grasps, one ``width x height`` tile per view, tiled left to right.

    Args:
        points: ``(N, 3)`` metres; colors: ``(N, 3)`` in [0, 1] or uint8, or None
            (then shaded blue-grey -> sand by height along ``up``).
        grasps: drawn as solid palm + finger boxes of ``gripper``, coloured by
            score (:func:`score_colors`, colour bar on the right of the last tile),
            flat-shaded, outlined; parts hidden behind points show at ``ghost`` opacity.
            A hand's body (:attr:`GripperConfig.body_parts`: housing and wrist stub, 20 cm
            of a real hand behind its fingers) is laid over the picture at ``body_opacity``
            (0: not drawn, 1: solid) where nothing nearer the camera hides it, so the
            fingers and the objects stay visible through it.
        up: the table normal in the points' frame (default +z); every view is
            derived from it and the cloud's extent (:data:`VIEWS`, :func:`view_cameras`).
        views: names from :data:`VIEWS`.
        point_size: splat size, pixels (None: from the points' density in each view).
            Points are eye-dome lit (no normals needed); above ``2 * width * height``
            points a seeded random subset of that many is drawn.

    Returns:
        ``(height, width * len(views), 3)`` uint8.
    """
    cams = view_cameras(points, grasps, gripper, width, height, up, views)
    keep = _drawn(len(points), width, height)
    pts = np.asarray(points, float).reshape(-1, 3)[keep]
    up = np.array([0.0, 0.0, 1.0]) if up is None else _unit(np.asarray(up, float))
    pcol = _point_colors(pts, None if colors is None else np.asarray(colors)[keep], up)
    quads = _all_quads(grasps, gripper)
    qcol = score_colors(grasps.scores) if len(grasps) else np.zeros((0, 3), np.uint8)
    tiles = []
    for k, (view, cam) in enumerate(zip(views, cams)):
        tile = _render_tile(pts, pcol, quads, qcol, cam, width, height, point_size, ghost, body_opacity)
        draw_text(tile, view, 8, 8)
        if k == len(views) - 1:
            label = f"{len(grasps)} grasps"
            draw_text(tile, label, width - 8 - text_width(label), 8)
            bar = min(height // 2, height - 44 - 10)
            if bar >= 10 and width >= 2 * _COLORBAR_WIDTH:  # no room for a bar in a thumbnail
                _draw_colorbar(tile, width - _COLORBAR_WIDTH + 8, 44, bar)
        tiles.append(tile)
    return np.concatenate(tiles, axis=1)


def _uint8_colors(colors: np.ndarray | None, n: int) -> np.ndarray:
    """``(n, 3)`` uint8 from colours in [0, 1] or uint8; mid grey where None."""
    if colors is None:
        return np.full((n, 3), 160, np.uint8)
    col = np.asarray(colors)
    return col if col.dtype == np.uint8 else (np.clip(col, 0, 1) * 255).round().astype(np.uint8)


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype).tobytes()).decode("ascii")


def scene_html(points: np.ndarray, colors: np.ndarray | None, grasps: GraspSet, gripper: GripperConfig,
               up: np.ndarray | None = None, max_points: int = 200_000, seed: int = 0,
               title: str = "regnet grasps") -> str:
    """A self-contained offline HTML page (``regnet/viz/viewer.html``, hand-written WebGL): the cloud
    and solid grippers coloured by score, orbit / pan / zoom with the mouse, a legend.

    Args:
        points: ``(N, 3)`` metres; a seeded random subset of ``max_points`` is kept
            if there are more (browsers slow down beyond a few hundred thousand).
        colors: ``(N, 3)`` in [0, 1] or uint8, or None (grey).
        up: the table normal in the points' frame (default +z): the orbit's vertical axis.

    The page writes its state into ``document.title``: ``"<title>: ok ..."`` once drawn,
    ``"<title>: error: ..."`` on any script error (for headless checks)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    col = _uint8_colors(colors, len(pts))
    if len(pts) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(pts), max_points, replace=False))
        pts, col = pts[keep], col[keep]
    up = np.array([0.0, 0.0, 1.0]) if up is None else _unit(np.asarray(up, float))
    if len(grasps):
        q = gripper_quads(grasps, gripper)
        tri = np.concatenate([q.corners[:, [0, 1, 2]], q.corners[:, [0, 2, 3]]], axis=1)  # (Q, 6, 3)
        tri_n = np.repeat(q.normals[:, None], 6, axis=1)
        tri_c = np.repeat(score_colors(grasps.scores)[q.grasp][:, None], 6, axis=1)
    else:
        tri, tri_n, tri_c = np.zeros((0, 6, 3)), np.zeros((0, 6, 3)), np.zeros((0, 6, 3), np.uint8)
    every = np.concatenate([pts, tri.reshape(-1, 3)]) if len(pts) or len(tri) else np.zeros((1, 3))
    centre = np.median(pts, axis=0) if len(pts) else every.mean(axis=0)
    radius = float(np.percentile(np.linalg.norm(every - centre, axis=1), 95)) + 1e-3
    scores = grasps.scores if len(grasps) else np.zeros(0)
    scene = {
        "title": title, "n_points": len(pts), "n_grasps": len(grasps),
        "score_range": [float(scores.min()), float(scores.max())] if len(scores) else None,
        "up": up.tolist(), "centre": centre.tolist(), "radius": radius, "azimuth0": _horizontal(up).tolist(),
        "stops": [[p, list(c)] for p, c in SCORE_STOPS],
        "points": _b64(pts - centre, "<f4"), "colors": _b64(col, "u1"),
        "tri": _b64(tri.reshape(-1, 3) - centre, "<f4"), "tri_normals": _b64(tri_n.reshape(-1, 3), "<f4"),
        "tri_colors": _b64(tri_c.reshape(-1, 3), "u1"),
    }
    template = (Path(__file__).parent / "viewer.html").read_text()
    return template.replace("__REGNET_SCENE__", json.dumps(scene).replace("</", "<\\/"))


def export_scene(path: str | os.PathLike, points: np.ndarray, colors: np.ndarray | None, grasps: GraspSet,
                 gripper: GripperConfig, up: np.ndarray | None = None) -> None:
    """The cloud with one box mesh per gripper part: ``.ply`` (binary, vertices + faces), ``.glb``
    (needs trimesh) or ``.html`` (:func:`scene_html`; ``up`` is the table normal, default +z).
    Written to a temp file, then renamed: nothing half-written is left behind."""
    path = os.fspath(path)
    pts = np.asarray(points, np.float32)
    col = _uint8_colors(colors, len(pts))
    corners = gripper_corners(grasps, gripper).reshape(-1, 8, 3) if len(grasps) else np.zeros((0, 8, 3))
    parts = len(gripper.hand_parts)  # palm, two fingers and the body's parts: 8 corners each
    gcol = np.repeat(score_colors(grasps.scores), parts * 8, axis=0) if len(grasps) else np.zeros((0, 3), np.uint8)
    faces = (_BOX_FACES[None] + 8 * np.arange(len(corners))[:, None, None]).reshape(-1, 3) + len(pts)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".html":
        data = scene_html(points, colors, grasps, gripper, up=up).encode("utf-8")
    elif ext == ".glb":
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
        raise ValueError(f"--export must end in .ply, .glb or .html, got {path!r}")
    write_atomic(path, lambda tmp: Path(tmp).write_bytes(data), "--export")
