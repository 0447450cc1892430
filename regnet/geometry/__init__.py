"""Grasp geometry for REGNet: gripper boxes, grasp frames and grasp sets.

Numpy (float64); only :mod:`.rules` counts points with the compiled kernels.

* :mod:`.gripper` -- :class:`GripperConfig`, the gripper boxes in the grasp
  frame (x = approach, y = closing axis, z = x × y, origin at the finger base).
* :mod:`.rules` -- the box groups by name, the fingertip table rule and the
  view rule, used by inference, evaluation, timing and the RN's labels.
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
    pose_to_center_rotation,
    pose_to_origin_rotation,
    project_to_rotation,
    r_theta_from_rotation,
    random_rotations,
    rotation_distance,
    rotation_from_r_theta,
    wrap_angle,
)
from .grasp_set import COLUMNS, GRASPNET_COLUMNS, NUM_COLUMNS, GraspSet
from .gripper import BOX_NAMES, GripperConfig, points_in_box
from .rules import (
    CLOSING_BOX,
    HAND_BOXES,
    TABLE_TIP_MARGIN,
    VIEW_BOXES,
    fingertips_above_table,
    gripper_counts,
    hand_free,
    tips_above_table,
    view_valid,
)

__all__ = [
    "BOX_NAMES",
    "CLOSING_BOX",
    "HAND_BOXES",
    "TABLE_TIP_MARGIN",
    "VIEW_BOXES",
    "fingertips_above_table",
    "gripper_counts",
    "hand_free",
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
    "pose_to_center_rotation",
    "pose_to_origin_rotation",
    "project_to_rotation",
    "r_theta_from_rotation",
    "random_rotations",
    "rotation_distance",
    "rotation_from_r_theta",
    "wrap_angle",
]
