"""Physical objects for executing grasps: convex decompositions, masses and the physics settings.

A mesh geom in MuJoCo collides as its convex hull, so a bowl or a mug as one hull is solid and a rim or
handle grasp closes on the hull's lid. File-based objects (YCB, ``--objects DIR``) are therefore split
into convex parts with CoACD (the ``coacd`` wheel), once per mesh and settings, cached as npz beside the
generator's hull cache; the procedural and random shapes are convex by construction and keep their hull;
the hollow shapes (mugs, bowls, cups, bottles, pitchers of ``--objects hollow`` / ``val``) bring their own
exact decomposition (:mod:`datagen.hollow`: revolved wall segments, bottom disk, handle boxes), and so do
the tools (:mod:`datagen.tools`: rods, boxes, a frustum).

Masses: the YCB objects with a published mass (Calli et al. 2015, the YCB benchmark paper) get it; any
other object gets ``density`` (a procedural tool its own, ``ObjectAsset.density``) times the volume of its
parts, clipped to ``mass_range``. The mass is spread
over the parts in proportion to their volumes and MuJoCo computes each part's inertia from its shape, so
a hollow object gets the inertia of its walls (a density on one hull would make it several times too
heavy and too inert).
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from regnet.geometry.gripper import GripperConfig
from regnet.geometry.wrench import ContactPhysics

from ..objects import ObjectAsset, ObjectError, default_cache_dir

__all__ = ["DECOMPOSITION_VERSION", "ObjectPhysics", "PhysicsConfig", "YCB_MASSES", "convex_parts", "object_physics"]

#: Bump when the decomposition settings or the cache format change.
DECOMPOSITION_VERSION = 1

#: Published masses of YCB objects, kilograms (Calli et al., "The YCB object and model set", 2015, Table 1).
YCB_MASSES: dict[str, float] = {
    "002_master_chef_can": 0.414, "003_cracker_box": 0.411, "004_sugar_box": 0.514, "005_tomato_soup_can": 0.349,
    "006_mustard_bottle": 0.603, "007_tuna_fish_can": 0.171, "008_pudding_box": 0.187, "009_gelatin_box": 0.097,
    "010_potted_meat_can": 0.370, "011_banana": 0.066, "012_strawberry": 0.018, "013_apple": 0.068,
    "014_lemon": 0.029, "015_peach": 0.033, "016_pear": 0.049, "017_orange": 0.047, "018_plum": 0.025,
    "021_bleach_cleanser": 1.131, "022_windex_bottle": 1.022, "024_bowl": 0.147, "025_mug": 0.118,
    "026_sponge": 0.0062, "030_fork": 0.034, "031_spoon": 0.030, "032_knife": 0.031, "033_spatula": 0.0515,
    "035_power_drill": 0.895, "036_wood_block": 0.729, "037_scissors": 0.082, "038_padlock": 0.208,
    "040_large_marker": 0.0158, "042_adjustable_wrench": 0.252, "043_phillips_screwdriver": 0.097,
    "044_flat_screwdriver": 0.0984, "048_hammer": 0.665, "050_medium_clamp": 0.059, "051_large_clamp": 0.125,
    "052_extra_large_clamp": 0.202, "053_mini_soccer_ball": 0.123, "054_softball": 0.191, "055_baseball": 0.148,
    "056_tennis_ball": 0.058, "057_racquetball": 0.041, "058_golf_ball": 0.046, "061_foam_brick": 0.028,
    "077_rubiks_cube": 0.0945,
}


@dataclass(frozen=True)
class PhysicsConfig:
    """Physics and execution settings of the grasp simulation (SI units).

    Solver settings follow MuJoCo's advice against slip (elliptic cones, a large ``impratio``, Newton,
    noslip iterations) and were chosen by the tests: a held box does not creep out of the fingers during
    a hold (``tests/test_sim.py``), and fingers closing on a thin wall do not pass through it.
    """

    timestep: float = 0.002
    """Physics step, seconds (contact ``solref`` time constant >= 2 steps)."""
    friction: float = ContactPhysics.friction
    """Sliding friction of every contact (fingers, objects, table; VGN uses 1.0), ``--friction``."""
    torsional_friction: float = ContactPhysics.torsional_friction
    """Torsional friction (condim 4), metres."""
    impratio: float = 10.0
    """Frictional-to-normal impedance ratio (elliptic cones)."""
    noslip_iterations: int = 10
    """Noslip solver iterations (removes the slow creep of a held object)."""
    contact_solref: tuple[float, float] = (0.004, 1.0)
    """Contact stiffness (time constant s, damping ratio) of every geom: 20 N presses a finger ~1-3 mm
    into an object at 0.004 s, 4-6 mm at MuJoCo's default 0.02 s."""
    finger_saturation: float = 0.005
    """A finger's actuator reaches the gripper's ``grip_force`` (:attr:`regnet.geometry.GripperConfig.grip_force`)
    this far behind its target, metres: its position gain is ``grip_force / finger_saturation`` (4000 N/m at
    20 N), so a stronger hand squeezes a thin object with its full force too."""
    finger_mass: float = 0.03
    """Mass of each finger, kg."""
    hand_mass: float = 0.5
    """Mass of the palm body (gravity-compensated), kg."""
    weld_solref: tuple[float, float] = (0.02, 1.0)
    """Softness of the weld that drags the hand to its kinematic target: a soft weld bounds how hard the
    hand can press an object into the table."""
    closing_speed: float = 0.1
    """Speed of each finger's position target while closing, m/s (an unlimited target lets fingers
    tunnel through thin walls)."""
    approach_distance: float = ContactPhysics.approach_distance
    """The pre-grasp pose is this far back along the approach, metres (VGN: 5 cm)."""
    approach_speed: float = 0.1
    """Speed of the straight-line approach, m/s."""
    lift_height: float = 0.10
    """Lift after closing, metres (straight up)."""
    lift_speed: float = 0.1
    """Lift speed, m/s."""
    hold_time: float = 1.0
    """Hold at the top of the lift, seconds."""
    success_rise: float = 0.05
    """A grasp succeeds when a held object rose at least this much, metres, and touches both fingers."""
    max_penetration: float = 0.005
    """A finger pressed deeper than this into an object (a tunnelled or crushed close) fails, metres."""
    min_width: float = ContactPhysics.min_width
    """A close that ends with the fingers nearer than this has closed on nothing, metres."""
    density: float = 500.0
    """Density of objects without a published mass, kg/m^3 (on the volume of their convex parts)."""
    mass_range: tuple[float, float] = (0.02, 1.5)
    """Density-derived masses are clipped to this range, kg."""
    settle_time: float = 3.0
    """Longest settling after an attempt, seconds (rest: every object slower than 5 mm/s and 0.2 rad/s
    for 0.2 s)."""

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            vals = v if isinstance(v, tuple) else (v,)
            if not all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0 for x in vals):
                raise ValueError(f"PhysicsConfig.{k} must be positive and finite, got {v!r}")
        if self.contact_solref[0] < 2 * self.timestep:
            raise ValueError("PhysicsConfig.contact_solref's time constant must be at least two time steps")

    def to_dict(self) -> dict:
        return asdict(self)

    def contact(self, gripper: GripperConfig) -> ContactPhysics:
        """The contact physics of the analytic hold test (:mod:`regnet.geometry.wrench`) for these settings and
        ``gripper``'s grip force (the hand's, not a physics setting: :attr:`GripperConfig.grip_force`)."""
        return ContactPhysics(self.friction, self.torsional_friction, gripper.grip_force, self.approach_distance,
                              self.min_width)


@dataclass(frozen=True)
class ObjectPhysics:
    """One object as the simulation sees it: convex parts in the asset frame, and its mass."""

    name: str
    parts: tuple[tuple[np.ndarray, np.ndarray], ...]
    """Convex parts, each ``(vertices (V, 3) float64 metres, faces (F, 3) int32)``, asset frame."""
    volumes: tuple[float, ...]
    """Volume of each part, m^3."""
    mass: float
    """Total mass, kg."""
    mass_source: str
    """Where the mass comes from (``"YCB"`` or ``"density"``)."""


#: CoACD's settings (fast ones: seconds per YCB object instead of minutes; 1-28 parts).
COACD_SETTINGS = dict(threshold=0.1, preprocess_resolution=30, resolution=1000, mcts_iterations=60,
                      mcts_max_depth=2, max_convex_hull=32, seed=0)


def _hull_volume(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    import trimesh

    h = trimesh.convex.convex_hull(v)
    return np.asarray(h.vertices, np.float64), np.asarray(h.faces, np.int32), float(abs(h.volume))


def convex_parts(asset: ObjectAsset, decompose: bool, cache_dir: str | os.PathLike | None = "default"
                 ) -> list[tuple[np.ndarray, np.ndarray]]:
    """The convex parts of ``asset``: its own exact parts when it has them (:attr:`ObjectAsset.parts`,
    the hollow shapes), else CoACD's decomposition when ``decompose`` (cached on disk, keyed by the
    mesh's bytes and the settings), else its hull."""
    if asset.parts is not None:  # an exact decomposition built with the shape (the hollow shapes)
        return [_hull_volume(p)[:2] for p in asset.parts]
    if not decompose:
        return [(asset.hull_vertices, asset.hull_faces)]
    key = hashlib.sha1(asset.vertices.astype(np.float64).tobytes() + asset.faces.astype(np.int64).tobytes()
                       + repr((sorted(COACD_SETTINGS.items()), DECOMPOSITION_VERSION)).encode()).hexdigest()[:16]
    cache = Path(default_cache_dir() if cache_dir == "default" else cache_dir) / "coacd" if cache_dir is not None else None
    path = None if cache is None else cache / f"{asset.name}_{key}.npz"
    if path is not None and path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                nv, nf = z["part_vertex_counts"], z["part_face_counts"]
                v, f = z["vertices"], z["faces"]
                ov, of = np.concatenate([[0], np.cumsum(nv)]), np.concatenate([[0], np.cumsum(nf)])
                return [(v[ov[i]:ov[i + 1]].astype(np.float64), f[of[i]:of[i + 1]].astype(np.int32)) for i in range(len(nv))]
        except Exception:  # noqa: BLE001 - a corrupt cache is rebuilt
            pass
    try:
        import coacd
    except ImportError:  # pragma: no cover - dependency missing
        raise ObjectError("convex decomposition needs the package coacd: pip install coacd") from None
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(asset.vertices, asset.faces), **COACD_SETTINGS)
    out = [(np.asarray(v, np.float64), np.asarray(f, np.int32)) for v, f in parts if len(v) >= 4]
    if not out:
        out = [(asset.hull_vertices, asset.hull_faces)]
    if path is not None:
        try:
            cache.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            with open(tmp, "wb") as fh:
                np.savez(fh, vertices=np.concatenate([v for v, _ in out]), faces=np.concatenate([f for _, f in out]),
                         part_vertex_counts=np.array([len(v) for v, _ in out]), part_face_counts=np.array([len(f) for _, f in out]))
            os.replace(tmp, path)
        except OSError:
            pass  # an unwritable cache only costs time
    return out


#: Parts smaller than this are dropped (slivers of the decomposition), m^3 (a 2 mm cube).
MIN_PART_VOLUME = 8e-9


def object_physics(asset: ObjectAsset, cfg: PhysicsConfig, decompose: bool, scale: float = 1.0,
                   cache_dir: str | os.PathLike | None = "default") -> ObjectPhysics:
    """Parts, volumes and mass of ``asset`` (module docstring); ``scale`` is the factor the object set
    applied to the mesh file (a published mass scales with its cube). Raises ObjectError for an object too
    small to simulate (no part of at least :data:`MIN_PART_VOLUME`)."""
    parts = []
    for v, _ in convex_parts(asset, decompose, cache_dir):
        hv, hf, vol = _hull_volume(v)
        if vol >= MIN_PART_VOLUME:
            parts.append((hv, hf, vol))
    if not parts:
        raise ObjectError(f"object {asset.name}: too small to simulate (volume below {MIN_PART_VOLUME * 1e9:.0f} mm^3)")
    total = sum(p[2] for p in parts)
    if asset.name in YCB_MASSES:
        mass, source = YCB_MASSES[asset.name] * float(scale) ** 3, "YCB"
    else:
        rho = cfg.density if asset.density is None else asset.density  # a tool's own (datagen.tools)
        mass, source = float(np.clip(rho * total, *cfg.mass_range)), "density"
    return ObjectPhysics(asset.name, tuple((v, f) for v, f, _ in parts), tuple(p[2] for p in parts), mass, source)
