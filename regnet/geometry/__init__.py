"""Grasp geometry for REGNet: gripper boxes, grasp frames and grasp sets.

Numpy (float64); only :mod:`.rules` counts points with the compiled kernels,
so ``import regnet.geometry`` imports no torch: the rule functions below are
imported from :mod:`.rules` on first use (module ``__getattr__``).

* :mod:`.gripper` -- :class:`GripperConfig`, the gripper boxes in the grasp
  frame (x = approach, y = closing axis, z = x × y, origin at the finger base),
  and the box names (:data:`BOX_NAMES`, :data:`HAND_BOXES`, :data:`CLOSING_BOX`).
* :mod:`.rules` -- point counts in the boxes, the fingertip table rule, the
  view rule and the antipodal score, used by inference, evaluation, timing and
  the RN's labels.
* :mod:`.frames` -- the paper's ``(c, r, theta)`` representation, poses,
  origin <-> closing-centre conversion, rotation distances.
* :mod:`.grasp_set` -- :class:`GraspSet`, a batch of grasps with NMS, I/O and
  graspnetAPI conversion.

Units: metres and radians throughout.
"""

from .frames import (
    DEGENERATE_EPS,
    ORTHONORMAL_TOL,
    canonicalize_r_theta,
    check_rotation,
    closing_center_from_origin,
    grasp_pose,
    horizontal_basis,
    invert_pose,
    offset_along_approach,
    origin_from_closing_center,
    points_grasp_to_world,
    points_world_to_grasp,
    pose_to_origin_rotation,
    project_to_rotation,
    r_theta_from_rotation,
    random_rotations,
    rotation_distance,
    rotation_from_r_theta,
    wrap_angle,
)
from .grasp_set import COLUMNS, GRASPNET_COLUMNS, NUM_COLUMNS, GraspSet
from .gripper import BOX_NAMES, CLOSING_BOX, HAND_BOXES, GripperConfig, points_in_box

_RULES = ("TABLE_TIP_MARGIN", "antipodal_from_crop", "antipodal_scores", "closing_crop", "estimate_normals",
          "fingertips_above_table", "gripper_counts", "hand_above_table", "hand_free", "hand_lowest_z", "tips_above_table",
          "view_valid")
"""Names of :mod:`.rules` (torch and the compiled kernels), imported on first use."""


def __getattr__(name: str):
    if name in _RULES or name == "rules":
        import importlib

        rules = importlib.import_module(f"{__name__}.rules")
        return rules if name == "rules" else getattr(rules, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_RULES])


__all__ = [
    "BOX_NAMES",
    "CLOSING_BOX",
    "HAND_BOXES",
    "TABLE_TIP_MARGIN",
    "antipodal_from_crop",
    "antipodal_scores",
    "closing_crop",
    "estimate_normals",
    "fingertips_above_table",
    "gripper_counts",
    "hand_above_table",
    "hand_free",
    "hand_lowest_z",
    "tips_above_table",
    "view_valid",
    "COLUMNS",
    "DEGENERATE_EPS",
    "GRASPNET_COLUMNS",
    "NUM_COLUMNS",
    "ORTHONORMAL_TOL",
    "GraspSet",
    "GripperConfig",
    "canonicalize_r_theta",
    "check_rotation",
    "closing_center_from_origin",
    "grasp_pose",
    "horizontal_basis",
    "invert_pose",
    "offset_along_approach",
    "origin_from_closing_center",
    "points_grasp_to_world",
    "points_in_box",
    "points_world_to_grasp",
    "pose_to_origin_rotation",
    "project_to_rotation",
    "r_theta_from_rotation",
    "random_rotations",
    "rotation_distance",
    "rotation_from_r_theta",
    "wrap_angle",
]
