"""Post-processing of predicted grasps: threshold, top-k, view collision check, NMS.

Small pure functions over :class:`~regnet.geometry.GraspSet`, shared by the
timing benchmark, evaluation and inference. The view collision check follows
the authors' evaluation (``dataset_utils/eval_score``): a grasp is view-valid when
no observed point lies inside the palm or either finger, and its closing area
holds at least ``min_closing_points`` points.
"""

from __future__ import annotations

import numpy as np
import torch

from . import ops
from .geometry.grasp_set import GraspSet
from .geometry.gripper import GripperConfig

VIEW_BOXES = ("palm", "left_finger", "right_finger", "closing")
COLLISION_BOXES = VIEW_BOXES[:3]
"""The gripper boxes that must hold no point (palm and fingers)."""
TABLE_TIP_MARGIN = 0.005
"""The fingertips' lower face may reach this far below the table plane, metres (authors' evaluation)."""


def tips_above_table(tip_z, gripper: GripperConfig, table_z: float = 0.0):
    """The authors' fingertip table rule for fingertip-line heights ``tip_z``
    (``origin + approach * depth``; numpy array or tensor): bool of the same shape."""
    return tip_z - gripper.height / 2 > table_z - TABLE_TIP_MARGIN


def kernel_inputs(points: np.ndarray, grasps: GraspSet) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(xyz (1, N, 3), origins (1, n, 3), rotations (1, n, 3, 3))`` float32 tensors for the gripper kernels."""
    f32 = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None]  # noqa: E731
    return f32(points), f32(grasps.centers), f32(grasps.rotations)


def gripper_counts(points: np.ndarray, grasps: GraspSet, gripper: GripperConfig,
                   names: tuple[str, ...] = VIEW_BOXES) -> np.ndarray:
    """``(n, len(names))`` int64: observed points inside each gripper box of every grasp."""
    if len(grasps) == 0:
        return np.zeros((0, len(names)), dtype=np.int64)
    xyz, c, R = kernel_inputs(points, grasps)
    boxes = torch.from_numpy(gripper.boxes_array(names))
    return ops.gripper_point_counts(xyz, c, R, boxes)[0].numpy()


def view_valid(points: np.ndarray, grasps: GraspSet, gripper: GripperConfig, min_closing_points: int = 16) -> np.ndarray:
    """``(n,)`` bool: collision-free against the observed cloud, with object points between the fingers."""
    counts = gripper_counts(points, grasps, gripper)
    return (counts[:, :3].sum(axis=1) == 0) & (counts[:, 3] >= min_closing_points)


def postprocess(grasps: GraspSet, points: np.ndarray, gripper: GripperConfig, score_threshold: float | None = 0.5,
                top_k: int = 1000, min_closing_points: int = 16, nms: bool = True) -> GraspSet:
    """Score threshold -> top ``top_k`` by score -> view collision check -> NMS.

    Returns the surviving grasps, best first.
    """
    if score_threshold is not None:
        grasps = grasps[grasps.scores > score_threshold]
    grasps = grasps.top_k(top_k)
    grasps = grasps[view_valid(points, grasps, gripper, min_closing_points)]
    return grasps.nms() if nms else grasps
