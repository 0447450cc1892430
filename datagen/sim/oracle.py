"""Which objects this gripper can hold at all: an oracle search of executed grasps in resting poses.

A detector is not to blame for an object no grasp of its gripper holds (a box whose every side is wider
than the opening, lying flat). For one object, :func:`search_pose` drops it alone on the table from a random
orientation and lets it come to rest, samples the generator's collision-free grasp set on its complete
mesh there (:func:`datagen.grasps.generate_grasps`, the training data's candidates) and a grid of
collision-free straight-down grasps over its footprint (:func:`top_down_candidates`, which the generator's
sampler rarely finds on a thin object lying flat), and executes in MuJoCo
(:meth:`~datagen.sim.world.SimWorld.execute`, the benchmark's hand, force and friction) the
``OracleConfig.by_margin`` grasps of largest analytic hold margin (:func:`datagen.sim.wrench.hold_margins`)
and ``OracleConfig.at_random`` others drawn at random, each from a snapshot of the resting scene. The pose
is holdable when one of them holds. :func:`search_object` repeats that over ``OracleConfig.poses`` seeded
drops; the object is **holdable** when more than half of its resting poses are (:attr:`ObjectOracle.holdable`).

A search proves holdability (an executed grasp held); "not holdable" means none of the executed grasps of
a broad search held, not a proof. ``benchmarks.clutter --oracle`` reports completion over the holdable
objects beside completion over all.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from regnet.geometry import GripperConfig
from regnet.geometry.frames import random_rotations

from ..objects import ObjectAsset
from .physics import ObjectPhysics, PhysicsConfig
from .world import SimWorld

__all__ = ["ObjectOracle", "OracleConfig", "PoseOracle", "search_object", "search_pose"]


@dataclass(frozen=True)
class OracleConfig:
    """Settings of the oracle search."""

    poses: int = 6
    """Resting poses per object (seeded drops from random orientations)."""
    by_margin: int = 12
    """Grasps executed per pose in order of analytic hold margin, largest first."""
    at_random: int = 6
    """Other grasps executed per pose, drawn at random from the rest of the grasp set."""
    top_down_spacing: float = 0.01
    """Spacing of the grid of top-down candidates over the object's footprint, metres (0: none)."""
    top_down_yaws: int = 12
    """Closing directions of each top-down candidate, evenly over 180 degrees."""
    drop_height: float = 0.1
    """The object's lowest point starts this far above the table, metres (high enough that it tumbles as a
    dropped object does, rather than settling on whichever face was drawn lowest)."""
    seed: int = 0
    """Pose ``p`` of object ``name`` draws from ``SeedSequence([seed, crc32(name), p])``."""

    def __post_init__(self) -> None:
        if self.poses < 1 or self.by_margin < 0 or self.at_random < 0 or self.by_margin + self.at_random < 1:
            raise ValueError("OracleConfig: poses >= 1 and at least one executed grasp per pose")
        if not self.drop_height >= 0:
            raise ValueError("OracleConfig.drop_height must be >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PoseOracle:
    """One resting pose's search."""

    candidates: int
    """Collision-free candidates there: the generator's grasp set and the top-down grid's."""
    executed: int
    held: int
    """How many of the executed grasps held."""
    best_margin: float
    """The largest analytic hold margin of the grasp set (0: none)."""
    height: float = 0.0
    """Height of the resting object's highest point above the table, metres (0: it fell off)."""

    @property
    def holdable(self) -> bool:
        return self.held > 0


@dataclass
class ObjectOracle:
    """One object's search over its resting poses."""

    name: str
    poses: list[PoseOracle]

    @property
    def holdable_poses(self) -> int:
        return sum(p.holdable for p in self.poses)

    @property
    def holdable(self) -> bool:
        """Holdable in most of its resting poses (more than half)."""
        return 2 * self.holdable_poses > len(self.poses)

    def to_dict(self) -> dict:
        return {"name": self.name, "holdable": self.holdable, "holdable_poses": self.holdable_poses,
                "poses": [asdict(p) for p in self.poses]}


def top_down_candidates(vertices: np.ndarray, gripper: GripperConfig, spacing: float, yaws: int,
                        clearance: float = 0.002) -> np.ndarray:
    """``(n, 4, 4)`` straight-down grasps (T_world_grasp) over the footprint of an object resting on the table
    (``vertices (V, 3)``, world frame, the table at z = 0): closing centres on a ``spacing`` grid over its
    points' bounding rectangle, ``yaws`` closing directions each, at two heights: the fingertips ``clearance``
    above the table (a thin object is held at its widest section only there) and the closing centre at half
    the object's height (where that keeps the fingertips higher). The generator's sampler seeds grasps at
    surface points with their normals and rarely finds these on a thin object lying flat (a lying marker, a
    plate): the oracle adds them before the collision check."""
    g = gripper
    lo, hi = vertices[:, :2].min(0), vertices[:, :2].max(0)
    xs = np.arange(lo[0], hi[0] + 1e-9, spacing)
    ys = np.arange(lo[1], hi[1] + 1e-9, spacing)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    top = float(vertices[:, 2].max())
    heights = sorted({clearance + g.depth, max(clearance + g.depth, 0.5 * top + g.closing_center_offset)})
    out = []
    for a in np.arange(yaws) * (np.pi / yaws):
        R = np.column_stack([[0.0, 0.0, -1.0], [np.cos(a), np.sin(a), 0.0], [np.sin(a), -np.cos(a), 0.0]])
        for z in heights:
            T = np.tile(np.eye(4), (X.size, 1, 1))
            T[:, :3, :3] = R
            T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = X.ravel(), Y.ravel(), z
            out.append(T)
    return np.concatenate(out) if out else np.zeros((0, 4, 4))


def search_pose(asset: ObjectAsset, phys: ObjectPhysics, gripper: GripperConfig, physics: PhysicsConfig,
                cfg: OracleConfig, rng: np.random.Generator, surfaces: dict | None = None) -> PoseOracle:
    """One resting pose of ``asset`` (module docstring), drawn with ``rng``."""
    from ..config import GraspConfig
    from ..grasps import generate_grasps
    from .clutter import scene_meshes
    from .wrench import hold_margins

    T = np.eye(4)
    T[:3, :3] = random_rotations(1, rng)[0]
    T[2, 3] = cfg.drop_height - float((asset.vertices @ T[:3, :3].T)[:, 2].min())
    world = SimWorld([phys], T[None], gripper, physics)
    world.settle()
    world.drop_fallen()
    if not world.active[0]:
        return PoseOracle(0, 0, 0, 0.0)
    meshes, _ = scene_meshes(world, [asset])
    poses = world.object_poses()
    height = round(float(meshes.vertices[0][:, 2].max()), 4)
    g = generate_grasps([asset], poses, meshes, GraspConfig(), gripper, rng, world.table_half, meshes.table_thickness)
    cand = [g.poses]
    if cfg.top_down_spacing > 0:
        from scipy.spatial import cKDTree

        from ..grasps import SceneCollider

        td = top_down_candidates(meshes.vertices[0], gripper, cfg.top_down_spacing, cfg.top_down_yaws)
        # the object within reach of the closing centre (in the table plane: straight down, it is above the origin)
        near = cKDTree(meshes.vertices[0][:, :2]).query(td[:, :2, 3])[0] < 0.5 * gripper.width
        td = td[near]
        col = SceneCollider([asset], poses, world.table_half, meshes.table_thickness, gripper)
        cand.append(td[[not col.collides(T[:3, 3], T[:3, :3]) for T in td]] if len(td) else td)
    G = np.concatenate(cand)
    n = len(G)
    if n == 0:
        return PoseOracle(0, 0, 0, 0.0, height)
    m = hold_margins([phys], poses, G, gripper, physics, surfaces=surfaces).margin
    order = np.lexsort((np.arange(n), -m))
    first = order[: cfg.by_margin]
    rest = order[cfg.by_margin:]
    pick = np.concatenate([first, rng.permutation(rest)[: cfg.at_random]])
    snap = world.snapshot()
    held = 0
    for j in pick:
        held += int(world.execute(G[j], settle=False).success)
        world.restore(snap)
    return PoseOracle(n, len(pick), held, round(float(m.max()), 3), height)


def search_object(asset: ObjectAsset, phys: ObjectPhysics, gripper: GripperConfig, physics: PhysicsConfig,
                  cfg: OracleConfig) -> ObjectOracle:
    """Every resting pose of ``asset``'s search, each seeded by ``cfg.seed``, the object's name and the pose."""
    import zlib

    surfaces: dict = {}
    out = []
    for p in range(cfg.poses):
        rng = np.random.default_rng(np.random.SeedSequence([int(cfg.seed), zlib.crc32(asset.name.encode()), p]))
        out.append(search_pose(asset, phys, gripper, physics, cfg, rng, surfaces))
    return ObjectOracle(asset.name, out)
