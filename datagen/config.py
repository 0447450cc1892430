"""Typed configuration of the synthetic grasp dataset generator.

Every length is in metres, every angle in radians unless a field says
otherwise. The frame called *world* below is the frame the network consumes:
gravity along ``-z``, the table top is the plane ``z = 0``, ``x``/``y`` are
centred on the table.

The gripper is **not** configured here: all gripper geometry comes from
:class:`regnet.geometry.GripperConfig` (the one gripper config of the
project), passed next to these configs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = [
    "CameraConfig",
    "GenConfig",
    "GraspConfig",
    "NoiseConfig",
    "SCENE_TYPES",
    "SceneConfig",
    "WorkspaceConfig",
]


@dataclass(frozen=True)
class CameraConfig:
    """Kinect-v2-like pinhole depth camera and how the 4 views are placed.

    The camera frame is OpenCV's: ``x`` right, ``y`` down, ``z`` forward
    (viewing direction). ``camera_pose`` in the files is ``T_world_camera``.
    """

    width: int = 512
    """Image width, pixels."""
    height: int = 424
    """Image height, pixels."""
    fx: float = 365.5
    """Focal length along x, pixels."""
    fy: float = 365.5
    """Focal length along y, pixels."""
    cx: float = 255.5
    """Principal point x, pixels."""
    cy: float = 211.5
    """Principal point y, pixels."""
    distance_range: tuple[float, float] = (0.6, 0.95)
    """Camera distance to its look-at point, metres (uniform)."""
    elevation_range_deg: tuple[float, float] = (35.0, 75.0)
    """Camera elevation above the table plane, degrees (uniform)."""
    azimuth_jitter_deg: float = 25.0
    """View ``k`` looks from azimuth ``phi0 + k * 360/views + U(-j, j)``, degrees."""
    look_at_jitter: float = 0.05
    """Look-at point = table centre + U(-j, j) in x and y, metres."""

    def intrinsics(self) -> list[list[float]]:
        """The 3x3 intrinsic matrix ``K`` as nested lists (pixels)."""
        return [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]


@dataclass(frozen=True)
class NoiseConfig:
    """Depth-sensor noise model (see ``sensor.py``).

    Axial noise follows Nguyen, Izadi & Lovell (2012):
    ``sigma_z(z, theta) = a0 + a1 (z - z0)^2 + a2 / sqrt(z) * theta^2 / (pi/2 - theta)^2``.
    Lateral noise is produced by jittering each pixel's ray.
    """

    enabled: bool = True
    """Apply the noise model at all (False gives clean ray-cast points)."""
    axial_a0: float = 0.0012
    """Constant term of the axial standard deviation, metres."""
    axial_a1: float = 0.0019
    """Quadratic depth term of the axial std, metres per metre^2."""
    axial_z0: float = 0.4
    """Depth at which the quadratic term vanishes, metres."""
    axial_a2: float = 0.0001
    """Grazing-angle term of the axial std, metres * sqrt(metre)."""
    lateral_px: float = 0.8
    """Std of the ray jitter (lateral noise), pixels."""
    lateral_angle_px: float = 0.035
    """Extra lateral std ``* theta / (pi/2 - theta)``, pixels."""
    grazing_max_deg: float = 80.0
    """Drop points seen at an incidence angle above this, degrees."""
    edge_jump: float = 0.02
    """Depth jump in a 3x3 neighbourhood that marks a discontinuity, metres."""
    edge_drop_background: float = 1.0
    """Drop probability of the far side of a discontinuity (shadow/flying pixels)."""
    edge_drop_foreground: float = 0.3
    """Drop probability of the near side of a discontinuity."""
    random_dropout: float = 0.005
    """Probability of dropping any valid pixel."""
    min_range: float = 0.3
    """Closest valid depth, metres."""
    max_range: float = 4.5
    """Farthest valid depth, metres."""
    color_noise: float = 0.02
    """Std of the per-point rgb noise (rgb in [0, 1])."""


@dataclass(frozen=True)
class WorkspaceConfig:
    """Crop applied to every view (points outside are discarded), metres, world frame."""

    x_range: tuple[float, float] = (-0.25, 0.25)
    """Kept x interval, metres."""
    y_range: tuple[float, float] = (-0.25, 0.25)
    """Kept y interval, metres."""
    z_range: tuple[float, float] = (-0.01, 0.5)
    """Kept z interval (table top at 0), metres."""


#: Scene types: name -> (min objects, max objects, drop xy half-range m,
#: first drop height m, height step per object m).
SCENE_TYPES: dict[str, tuple[int, int, float, float, float]] = {
    "mixed": (5, 20, 0.12, 0.10, 0.06),
    "simple": (1, 5, 0.12, 0.10, 0.06),
    "semi-dense": (6, 10, 0.12, 0.10, 0.06),
    "dense": (11, 15, 0.14, 0.10, 0.06),
    "stacked": (6, 10, 0.03, 0.10, 0.06),
}


@dataclass(frozen=True)
class SceneConfig:
    """MuJoCo drop simulation of the objects onto the table."""

    scene_type: str = "mixed"
    """One of :data:`SCENE_TYPES` (object count and drop region)."""
    table_half_extent: float = 0.4
    """Half side of the square table, metres (table top at z = 0)."""
    table_thickness: float = 0.05
    """Table thickness, metres."""
    timestep: float = 0.004
    """Physics step, seconds."""
    impratio: float = 10.0
    """Frictional-to-normal impedance ratio (with elliptic cones)."""
    friction: tuple[float, float, float] = (0.8, 0.005, 0.002)
    """Sliding, torsional and rolling friction (condim 6)."""
    density: float = 600.0
    """Object density, kg/m^3."""
    rest_linear: float = 0.005
    """Rest test: linear speed below this, m/s."""
    rest_angular: float = 0.2
    """Rest test: angular speed below this, rad/s."""
    rest_duration: float = 0.2
    """Rest test must hold for this long, seconds."""
    max_time: float = 5.0
    """Simulated time cap, seconds."""
    stack_bin_half: float = 0.08
    """Half side of the temporary bin the ``stacked`` scenes are dropped into, metres."""
    min_objects_on_table: int = 1
    """Re-drop (new seed stream) if fewer objects stay on the table."""

    def __post_init__(self) -> None:
        if self.scene_type not in SCENE_TYPES:
            raise ValueError(f"scene_type must be one of {sorted(SCENE_TYPES)}, got {self.scene_type!r}")

    @property
    def object_count_range(self) -> tuple[int, int]:
        """(min, max) number of objects dropped for this scene type."""
        lo, hi = SCENE_TYPES[self.scene_type][:2]
        return lo, hi


@dataclass(frozen=True)
class GraspConfig:
    """Grasp candidate sampling, antipodal scoring and the c_p label."""

    centers_per_object: int = 300
    """Grasp centres (surface seed points) sampled per object."""
    pool_per_object: int = 2000
    """Surface samples per object the centres are drawn from."""
    center_sigma_scale: float = 0.5
    """Centre density ~ exp(-d^2 / (2 s^2)), s = this * largest half-extent; d = distance to the centre of mass."""
    min_normal_z: float = -0.5
    """Seed points whose outward normal has z below this (facing the table) are skipped."""
    curvature_radius: float = 0.01
    """Neighbourhood radius of the Darboux frame (normal covariance), metres."""
    roll_angles_deg: tuple[float, ...] = (0.0, 45.0, 90.0, 135.0)
    """Rotations of the closing axis about the approach, degrees."""
    tilt_angles_deg: tuple[float, ...] = (-20.0, 0.0, 20.0)
    """Tilts of the approach about the closing axis, degrees."""
    depth_fractions: tuple[float, ...] = (0.15, 0.4, 0.65)
    """The seed point sits at x = f * gripper.depth in the grasp frame (how deep it is in the closing area)."""
    max_grasps_per_center: int = 4
    """Keep at most this many collision-free grasps per centre (highest score first)."""
    min_score: float = 0.0
    """Grasps with antipodal score below this are not put into G."""
    max_candidates_per_center: int = 24
    """Only the best-scoring this many candidates with valid contacts of each centre are collision-checked."""
    prefilter_spacing: float = 0.006
    """Mean spacing of the surface points used by the point pre-filter, metres."""
    d_th: float = 0.02
    """Distance threshold of the point grasp confidence (paper eq. 1), metres."""


@dataclass(frozen=True)
class GenConfig:
    """Everything that defines a dataset, except the gripper and the object set."""

    seed: int = 0
    """Base seed; scene ``i`` uses ``numpy.random.SeedSequence([seed, i])``."""
    views: int = 4
    """Views per scene."""
    scene_points_per_m2: float = 40000.0
    """Area density of the complete scene cloud (objects and cropped table), points per m^2."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Camera model and view placement."""
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    """Depth noise model."""
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    """Crop of the views."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """Physics / scene composition."""
    grasp: GraspConfig = field(default_factory=GraspConfig)
    """Grasp sampling and labels."""

    def __post_init__(self) -> None:
        if int(self.views) != self.views or self.views < 1:
            raise ValueError(f"views must be a positive integer, got {self.views!r}")
        if not math.isfinite(self.scene_points_per_m2) or self.scene_points_per_m2 <= 0:
            raise ValueError("scene_points_per_m2 must be positive")

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe nested dict of every field."""
        return asdict(self)
