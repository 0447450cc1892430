"""Ray-cast depth views with a Kinect-like noise model, and the complete scene cloud.

Rendering uses open3d's ``t.geometry.RaycastingScene`` (Embree) on the posed
object meshes plus the table box. One ray per pixel of a pinhole camera
(OpenCV convention: x right, y down, z forward).

Noise model (all parameters in :class:`datagen.config.NoiseConfig`):

1. **lateral**: each pixel's ray is jittered by ``N(0, lateral_px)`` pixels
   and the hit is assigned to the un-jittered pixel; near grazing incidence a
   further ``N(0, lateral_angle_px * theta/(pi/2 - theta))`` pixel offset is
   applied in the image plane;
2. **axial** (Nguyen, Izadi & Lovell 2012): depth += ``N(0, sigma_z)``,
   ``sigma_z = a0 + a1 (z - z0)^2 + a2/sqrt(z) * theta^2/(pi/2 - theta)^2``
   with ``theta`` the incidence angle between ray and surface normal;
3. **grazing dropout**: ``theta > grazing_max_deg`` is dropped;
4. **edge dropout**: where the 3x3 depth jump exceeds ``edge_jump`` the far
   side is dropped with probability ``edge_drop_background`` and the near
   side with ``edge_drop_foreground`` (flying pixels, projector shadow);
5. ``random_dropout`` of all pixels and a ``[min_range, max_range]`` gate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from regnet._open3d import import_open3d

from .config import CameraConfig, NoiseConfig, WorkspaceConfig

__all__ = [
    "SceneMeshes",
    "View",
    "look_at_pose",
    "render_view",
    "sample_camera_poses",
    "sample_scene_cloud",
    "sample_surface",
    "table_mesh",
]

#: Threads open3d may use per ray cast (0 = all cores); worker processes set 1.
_RAY_THREADS = 0


def set_ray_threads(n: int) -> None:
    """Limit open3d ray casting to ``n`` threads (0 = automatic)."""
    global _RAY_THREADS
    _RAY_THREADS = int(n)


#: Table colour (rgb in [0, 1]) before noise.
TABLE_COLOR = np.array([0.62, 0.52, 0.40])


def table_mesh(half: float, thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """Box mesh of the table, top face at ``z = 0`` (vertices (8,3), faces (12,3))."""
    x = np.array([-half, half])
    z = np.array([-thickness, 0.0])
    v = np.array([[x[i], x[j], z[k]] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.float64)
    # vertex index = 4i + 2j + k ; outward-wound triangles
    f = np.array(
        [
            [0, 1, 3], [0, 3, 2],  # x = -half
            [4, 6, 7], [4, 7, 5],  # x = +half
            [0, 4, 5], [0, 5, 1],  # y = -half
            [2, 3, 7], [2, 7, 6],  # y = +half
            [0, 2, 6], [0, 6, 4],  # z = bottom
            [1, 5, 7], [1, 7, 3],  # z = top (0)
        ],
        dtype=np.int32,
    )
    return v, f


@dataclass
class SceneMeshes:
    """The posed scene: one world-frame mesh per object plus the table."""

    vertices: list[np.ndarray]
    """Per object, (V_k, 3) float64 world vertices, metres."""
    faces: list[np.ndarray]
    """Per object, (F_k, 3) int32 triangles."""
    colors: np.ndarray
    """(K + 1, 3) rgb in [0, 1]; row 0 is the table, row k the object with id k."""
    table_half: float
    """Half side of the table, metres."""
    table_thickness: float
    """Table thickness, metres."""

    def __post_init__(self) -> None:
        o3d = import_open3d()

        self._rc = o3d.t.geometry.RaycastingScene(nthreads=_RAY_THREADS)
        tv, tf = table_mesh(self.table_half, self.table_thickness)
        ids = [self._rc.add_triangles(o3d.core.Tensor(tv.astype(np.float32)), o3d.core.Tensor(tf.astype(np.uint32)))]
        for v, f in zip(self.vertices, self.faces):
            ids.append(self._rc.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32))))
        # geometry id -> object id (0 = table); open3d assigns 0, 1, 2, ...
        lut = np.full(max(ids) + 2, -1, dtype=np.int32)
        lut[np.asarray(ids)] = np.arange(len(ids))
        self._lut = lut

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast rays; returns ``t`` (N,) (inf on miss, in units of ``|dir|``),
        object id (N,) int32 (-1 on miss) and the unit face normal (N, 3)."""
        o3d = import_open3d()

        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        ans = self._rc.cast_rays(o3d.core.Tensor(rays), nthreads=_RAY_THREADS)
        t = ans["t_hit"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        obj = np.full(len(t), -1, dtype=np.int32)
        obj[hit] = self._lut[gid[hit]]
        n = ans["primitive_normals"].numpy().astype(np.float64)
        return t, obj, n


@dataclass
class View:
    """One rendered view, world frame."""

    points: np.ndarray
    """(N, 3) float64 noisy points, metres."""
    colors: np.ndarray
    """(N, 3) float64 rgb in [0, 1]."""
    object_id: np.ndarray
    """(N,) int32, 0 = table."""
    camera_pose: np.ndarray
    """(4, 4) ``T_world_camera`` (OpenCV axes)."""


def look_at_pose(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``T_world_camera`` of an OpenCV camera at ``eye`` looking at ``target`` (world up = +z)."""
    f = np.asarray(target, float) - np.asarray(eye, float)
    f /= np.linalg.norm(f)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(f, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, f, eye
    return T


def sample_camera_poses(n: int, cam: CameraConfig, rng: np.random.Generator) -> np.ndarray:
    """``n`` camera poses spread in azimuth around the table, (n, 4, 4)."""
    phi0 = rng.uniform(0.0, 2 * np.pi)
    out = np.empty((n, 4, 4))
    for k in range(n):
        phi = phi0 + 2 * np.pi * k / n + np.deg2rad(rng.uniform(-cam.azimuth_jitter_deg, cam.azimuth_jitter_deg))
        el = np.deg2rad(rng.uniform(*cam.elevation_range_deg))
        d = rng.uniform(*cam.distance_range)
        target = np.array([rng.uniform(-cam.look_at_jitter, cam.look_at_jitter), rng.uniform(-cam.look_at_jitter, cam.look_at_jitter), 0.0])
        eye = target + d * np.array([np.cos(el) * np.cos(phi), np.cos(el) * np.sin(phi), np.sin(el)])
        out[k] = look_at_pose(eye, target)
    return out


def _neighbour_extrema(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3x3 min and max of an image (edges replicated)."""
    p = np.pad(z, 1, mode="edge")
    H, W = z.shape
    mn = np.full_like(z, np.inf)
    mx = np.full_like(z, -np.inf)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            s = p[dy : dy + H, dx : dx + W]
            np.minimum(mn, s, out=mn)
            np.maximum(mx, s, out=mx)
    return mn, mx


def render_view(
    scene: SceneMeshes,
    T_wc: np.ndarray,
    cam: CameraConfig,
    noise: NoiseConfig,
    workspace: WorkspaceConfig,
    rng: np.random.Generator,
) -> View:
    """Render one noisy single view (see the module docstring), cropped to the workspace."""
    H, W = cam.height, cam.width
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    u, v = u.ravel(), v.ravel()
    n_pix = u.size
    if noise.enabled and noise.lateral_px > 0:
        uj = u + rng.normal(0.0, noise.lateral_px, n_pix)
        vj = v + rng.normal(0.0, noise.lateral_px, n_pix)
    else:
        uj, vj = u, v
    d_cam = np.stack([(uj - cam.cx) / cam.fx, (vj - cam.cy) / cam.fy, np.ones(n_pix)], axis=1)
    R, o = T_wc[:3, :3], T_wc[:3, 3]
    d_world = d_cam @ R.T
    t, obj, nrm = scene.cast(np.broadcast_to(o, d_world.shape), d_world)
    valid = np.isfinite(t)
    vi = np.flatnonzero(valid)  # from here on only the pixels that hit something
    z = t[vi]  # camera-frame depth (d_cam z = 1)
    dv_ = d_world[vi]
    cos_t = np.abs(np.sum(dv_ * nrm[vi], axis=1)) / np.linalg.norm(dv_, axis=1)
    theta = np.arccos(np.clip(cos_t, 0.0, 1.0))
    nv = len(vi)
    if noise.enabled:
        th = np.minimum(theta, np.deg2rad(89.0))
        g = th**2 / (0.5 * np.pi - th) ** 2
        sigma = noise.axial_a0 + noise.axial_a1 * (z - noise.axial_z0) ** 2 + noise.axial_a2 / np.sqrt(z) * g
        z_noisy = z + rng.normal(0.0, 1.0, nv) * sigma
        # extra lateral offset at grazing angles, in the image plane
        lat = noise.lateral_angle_px * th / (0.5 * np.pi - th)
        du = rng.normal(0.0, 1.0, nv) * lat
        dv = rng.normal(0.0, 1.0, nv) * lat
        keep = theta < np.deg2rad(noise.grazing_max_deg)
        zc = np.full(n_pix, 1e3)
        zc[vi] = z
        mn, mx = _neighbour_extrema(zc.reshape(H, W))
        far_side = (zc - mn.ravel() > noise.edge_jump)[vi]
        near_side = (mx.ravel() - zc > noise.edge_jump)[vi]
        r = rng.random(nv)
        keep &= ~(far_side & (r < noise.edge_drop_background))
        keep &= ~(near_side & ~far_side & (r < noise.edge_drop_foreground))
        keep &= rng.random(nv) >= noise.random_dropout
        keep &= (z_noisy > noise.min_range) & (z_noisy < noise.max_range)
        pc = np.stack([(uj[vi] - cam.cx + du) / cam.fx, (vj[vi] - cam.cy + dv) / cam.fy, np.ones(nv)], axis=1) * z_noisy[:, None]
    else:
        keep = z > 0
        pc = d_cam[vi] * z[:, None]
    pw = pc @ R.T + o
    ws = workspace
    keep &= (pw[:, 0] >= ws.x_range[0]) & (pw[:, 0] <= ws.x_range[1])
    keep &= (pw[:, 1] >= ws.y_range[0]) & (pw[:, 1] <= ws.y_range[1])
    keep &= (pw[:, 2] >= ws.z_range[0]) & (pw[:, 2] <= ws.z_range[1])
    idx = np.flatnonzero(keep)
    oid = obj[vi][idx]
    shade = 0.7 + 0.3 * cos_t[idx]
    col_noise = rng.normal(0.0, noise.color_noise, (len(idx), 3)) if noise.enabled else 0.0
    rgb = np.clip(scene.colors[oid] * shade[:, None] + col_noise, 0.0, 1.0)
    return View(pw[idx], rgb, oid.astype(np.int32), T_wc.copy())


def sample_surface(v: np.ndarray, f: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-weighted uniform surface samples: points (n,3), unit face normals (n,3), face index (n,)."""
    tri = v[f]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cr, axis=1)
    fn = cr / np.maximum(area2, 1e-30)[:, None]
    cdf = np.cumsum(area2)
    fi = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    fi = np.minimum(fi, len(f) - 1)
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    t = tri[fi]
    p = (1 - r1)[:, None] * t[:, 0] + (r1 * (1 - r2))[:, None] * t[:, 1] + (r1 * r2)[:, None] * t[:, 2]
    return p, fn[fi], fi


def mesh_area(v: np.ndarray, f: np.ndarray) -> float:
    """Surface area of a triangle mesh, m^2."""
    tri = v[f]
    return 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def sample_scene_cloud(
    scene: SceneMeshes, density: float, workspace: WorkspaceConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The complete scene cloud: object surfaces plus the table top inside the
    workspace, ``density`` points per m^2, with exact (face) normals.

    Returns:
        points (M, 3), unit normals (M, 3), object id (M,) int32 (0 = table).
    """
    pts, nrm, ids = [], [], []
    for k, (v, f) in enumerate(zip(scene.vertices, scene.faces), start=1):
        n = max(16, int(round(mesh_area(v, f) * density)))
        p, nn, _ = sample_surface(v, f, n, rng)
        pts.append(p)
        nrm.append(nn)
        ids.append(np.full(n, k, np.int32))
    x0, x1 = max(workspace.x_range[0], -scene.table_half), min(workspace.x_range[1], scene.table_half)
    y0, y1 = max(workspace.y_range[0], -scene.table_half), min(workspace.y_range[1], scene.table_half)
    n = max(16, int(round((x1 - x0) * (y1 - y0) * density)))
    pts.append(np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), np.zeros(n)], axis=1))
    nrm.append(np.tile([0.0, 0.0, 1.0], (n, 1)))
    ids.append(np.zeros(n, np.int32))
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(ids)
