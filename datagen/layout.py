"""What surrounds the objects of a scene: table size, bin walls, distractor bodies, colours.

:func:`sample_layout` draws a :class:`SceneLayout` from a
:class:`~datagen.config.LayoutConfig` (its docstring documents every
distribution). Bin walls and distractors are :class:`Obstacles`: static boxes
and upright cylinders, world frame, that the drop simulation, the sensor, the
scene cloud and the grasp collision check all use (one description, several
consumers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import LayoutConfig

__all__ = [
    "BIN_COLOR",
    "BIN_ID",
    "BOX",
    "CYLINDER",
    "DISTRACTOR_COLOR",
    "DISTRACTOR_ID",
    "FLOOR_Z",
    "Obstacles",
    "SceneLayout",
    "TABLE_COLOR",
    "TABLE_ID",
    "obstacle_meshes",
    "random_colors",
    "sample_layout",
]

#: Object id of the table (views, scene cloud).
TABLE_ID = 0
#: Object id of bin walls.
BIN_ID = -1
#: Object id of distractor bodies.
DISTRACTOR_ID = -2
#: Obstacle kinds.
BOX, CYLINDER = 0, 1
#: Height of the floor (the MuJoCo floor plane) below the table top, metres.
FLOOR_Z = -0.5

#: Table colour (rgb in [0, 1]) unless colours are randomised.
TABLE_COLOR = np.array([0.62, 0.52, 0.40])
#: Bin colour unless colours are randomised.
BIN_COLOR = np.array([0.45, 0.50, 0.60])
#: Distractor colour unless colours are randomised.
DISTRACTOR_COLOR = np.array([0.35, 0.35, 0.38])


@dataclass(frozen=True)
class Obstacles:
    """Static bodies of a scene (bin walls, distractors), world frame."""

    kind: np.ndarray
    """(B,) int8, :data:`BOX` or :data:`CYLINDER`."""
    size: np.ndarray
    """(B, 3) float64 metres: a box's full extents (x, y, z in its frame); a cylinder's (radius, radius, height)."""
    pose: np.ndarray
    """(B, 4, 4) float64 ``T_world_body``, origin at the body's centre (a cylinder's axis is its z)."""
    part_id: np.ndarray
    """(B,) int16 :data:`BIN_ID` or :data:`DISTRACTOR_ID`."""
    colors: np.ndarray
    """(B, 3) float64 rgb in [0, 1]."""

    def __len__(self) -> int:
        return len(self.kind)

    @staticmethod
    def empty() -> "Obstacles":
        """No obstacles."""
        return Obstacles(np.zeros(0, np.int8), np.zeros((0, 3)), np.zeros((0, 4, 4)), np.zeros(0, np.int16), np.zeros((0, 3)))

    @staticmethod
    def concat(parts: list["Obstacles"]) -> "Obstacles":
        """All obstacles of ``parts``, in order."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return Obstacles.empty()
        return Obstacles(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("kind", "size", "pose", "part_id", "colors")))

    def footprints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Conservative vertical-prism bounds: xy centres (B, 2), radii (B,) and top heights (B,), metres."""
        half_diag = np.where(self.kind == CYLINDER, self.size[:, 0], 0.5 * np.linalg.norm(self.size[:, :2], axis=1))
        top = self.pose[:, 2, 3] + 0.5 * self.size[:, 2]
        return self.pose[:, :2, 3].copy(), half_diag, top

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) True where a point of (N, 3) lies in some obstacle grown by ``margin`` metres."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        out = np.zeros(len(points), bool)
        for kind, size, T in zip(self.kind, self.size, self.pose):
            local = (points - T[:3, 3]) @ T[:3, :3]
            if kind == BOX:
                out |= np.all(np.abs(local) <= 0.5 * size + margin, axis=1)
            else:
                out |= (np.hypot(local[:, 0], local[:, 1]) <= size[0] + margin) & (np.abs(local[:, 2]) <= 0.5 * size[2] + margin)
        return out

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The scene-file arrays (``obstacle_*``)."""
        return {
            "obstacle_kind": self.kind.astype(np.int8),
            "obstacle_size": self.size.astype(np.float32).reshape(-1, 3),
            "obstacle_pose": self.pose.astype(np.float32).reshape(-1, 4, 4),
            "obstacle_id": self.part_id.astype(np.int16),
            "obstacle_colors": self.colors.astype(np.float32).reshape(-1, 3),
        }

    @staticmethod
    def from_arrays(d) -> "Obstacles":
        """Inverse of :meth:`to_arrays` (a scene file's dict; files without obstacles give none)."""
        if "obstacle_kind" not in d:
            return Obstacles.empty()
        return Obstacles(np.asarray(d["obstacle_kind"], np.int8), np.asarray(d["obstacle_size"], np.float64).reshape(-1, 3),
                         np.asarray(d["obstacle_pose"], np.float64).reshape(-1, 4, 4), np.asarray(d["obstacle_id"], np.int16),
                         np.asarray(d["obstacle_colors"], np.float64).reshape(-1, 3))


@dataclass(frozen=True)
class SceneLayout:
    """Everything of a scene but its objects."""

    table_half: tuple[float, float]
    """Half sides (x, y) of the table top, metres (top at z = 0)."""
    table_color: np.ndarray
    """(3,) rgb in [0, 1]."""
    obstacles: Obstacles
    """Bin walls and distractors."""
    bin_inner_half: float | None
    """The smaller inner half side of the bin, metres (None: no bin)."""
    bin_yaw: float
    """Yaw of the bin, radians (0 without a bin)."""
    bin_height: float
    """Wall height above the table top, metres (0 without a bin)."""


def _pose(yaw: float, center) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = center
    return T


def random_colors(n: int, rng: np.random.Generator, max_saturation: float = 1.0) -> np.ndarray:
    """``n`` rgb colours in [0, 1]: hue ``U(0, 1)``, saturation ``U(0, max_saturation)``, value ``U(0.2, 1)``; (n, 3)."""
    h = rng.uniform(0.0, 1.0, n)
    s = rng.uniform(0.0, max_saturation, n)
    v = rng.uniform(0.2, 1.0, n)
    i = np.floor(h * 6.0).astype(int) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    table = np.stack([np.stack(c, axis=1) for c in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))])
    return table[i, np.arange(n)]


def _bin(cfg: LayoutConfig, rng: np.random.Generator, color: np.ndarray) -> tuple[Obstacles, float, float, float]:
    """Four walls around the table centre; returns them, the smaller inner half side, the yaw and the height."""
    ix, iy = rng.uniform(*cfg.bin_inner_half_range, size=2)
    h = float(rng.uniform(*cfg.bin_wall_height_range))
    t = float(rng.uniform(*cfg.bin_wall_thickness_range))
    yaw = float(np.deg2rad(rng.uniform(-cfg.bin_yaw_deg, cfg.bin_yaw_deg)))
    R = _pose(yaw, np.zeros(3))[:3, :3]
    sizes, poses = [], []
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        if sx:
            sizes.append([t, 2 * (iy + t), h])
            local = [sx * (ix + 0.5 * t), 0.0, 0.5 * h]
        else:
            sizes.append([2 * ix, t, h])
            local = [0.0, sy * (iy + 0.5 * t), 0.5 * h]
        poses.append(_pose(yaw, R @ np.asarray(local)))
    ob = Obstacles(np.full(4, BOX, np.int8), np.asarray(sizes, float), np.stack(poses), np.full(4, BIN_ID, np.int16), np.tile(color, (4, 1)))
    return ob, float(min(ix, iy)), yaw, h


def _distractors(cfg: LayoutConfig, rng: np.random.Generator, table_half: tuple[float, float], clear_radius: float,
                 randomize_colors: bool) -> Obstacles:
    """Robot-like boxes and cylinders around the table (see :class:`~datagen.config.LayoutConfig`)."""
    n = int(rng.integers(cfg.distractor_count_range[0], cfg.distractor_count_range[1] + 1))
    kinds, sizes, poses = [], [], []
    for _ in range(n):
        kind = BOX if rng.random() < 0.5 else CYLINDER
        if kind == BOX:
            sx, sy = rng.uniform(0.04, 0.15, 2)
            foot = 0.5 * float(np.hypot(sx, sy))
        else:
            r = float(rng.uniform(0.03, 0.08))
            sx = sy = r
            foot = r
        top = float(rng.uniform(*cfg.distractor_height_range))
        dist = max(float(rng.uniform(*cfg.distractor_radius_range)), clear_radius + foot + 0.01)
        phi = float(rng.uniform(0.0, 2 * np.pi))
        xy = dist * np.array([np.cos(phi), np.sin(phi)])
        on_table = abs(xy[0]) + foot <= table_half[0] and abs(xy[1]) + foot <= table_half[1]
        bottom = 0.0 if on_table else FLOOR_Z
        height = top - bottom
        kinds.append(kind)
        sizes.append([sx, sy, height] if kind == BOX else [sx, sx, height])
        poses.append(_pose(float(rng.uniform(0.0, np.pi)), [xy[0], xy[1], 0.5 * (top + bottom)]))
    colors = random_colors(n, rng) if randomize_colors else np.tile(DISTRACTOR_COLOR, (n, 1))
    return Obstacles(np.asarray(kinds, np.int8), np.asarray(sizes, float).reshape(-1, 3), np.asarray(poses).reshape(-1, 4, 4),
                     np.full(n, DISTRACTOR_ID, np.int16), colors.reshape(-1, 3))


def sample_layout(cfg: LayoutConfig, table_half_extent: float, drop_half: float, rng: np.random.Generator) -> SceneLayout:
    """Draw a scene's table, bin, distractors and table colour (distributions: :class:`~datagen.config.LayoutConfig`).

    Args:
        cfg: the layout distribution.
        table_half_extent: the fixed table half side, metres (used unless ``cfg.randomize_table``).
        drop_half: half side of the square the objects are dropped over, metres (distractors stay outside it).
        rng: this scene's layout generator.
    """
    if cfg.randomize_table:
        hx, hy = (float(x) for x in rng.uniform(*cfg.table_half_range, size=2))
    else:
        hx = hy = float(table_half_extent)
    table_color = random_colors(1, rng, max_saturation=0.5)[0] if cfg.randomize_colors else TABLE_COLOR.copy()
    parts, inner, yaw, height = [], None, 0.0, 0.0
    clear = float(np.sqrt(2.0) * drop_half)
    if rng.random() < cfg.bin_probability:
        color = random_colors(1, rng)[0] if cfg.randomize_colors else BIN_COLOR
        walls, inner, yaw, height = _bin(cfg, rng, color)
        parts.append(walls)
        ext = walls.size[0, 1] / 2, walls.size[2, 0] / 2 + walls.size[0, 0]  # outer half sides (y of an x wall, ...)
        clear = max(clear, float(np.hypot(*ext)))
    if rng.random() < cfg.distractor_probability:
        parts.append(_distractors(cfg, rng, (hx, hy), clear, cfg.randomize_colors))
    return SceneLayout((hx, hy), table_color, Obstacles.concat(parts), inner, yaw, height)


def obstacle_meshes(ob: Obstacles) -> list[tuple[np.ndarray, np.ndarray]]:
    """World-frame triangle meshes of the obstacles: per body (vertices (V, 3) float64, faces (F, 3) int32)."""
    import trimesh

    out = []
    for kind, size, T in zip(ob.kind, ob.size, ob.pose):
        if kind == BOX:
            m = trimesh.creation.box(extents=size, transform=T)
        else:
            m = trimesh.creation.cylinder(radius=float(size[0]), height=float(size[2]), sections=32, transform=T)
        out.append((np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int32)))
    return out
