"""Post-processing of predicted grasps: threshold, top-k, the view rule, selection, NMS.

One small pure function over :class:`~regnet.geometry.GraspSet`, shared by the
timing benchmark, evaluation and inference. The view rule itself (no observed
point in the palm or fingers, at least ``min_closing_points`` points in the
closing area, the fingertips above the table; the authors' evaluation,
``dataset_utils/eval_score``) lives in :mod:`regnet.geometry.rules`, beside
:class:`~regnet.geometry.GripperConfig`; the RN's collision label uses the
same module.
"""

from __future__ import annotations

import numpy as np

from .geometry.grasp_set import GraspSet
from .geometry.gripper import GripperConfig
from .geometry.rules import view_valid
from .selection import SelectionConfig, select

__all__ = ["postprocess", "view_valid"]


def postprocess(grasps: GraspSet, points: np.ndarray, gripper: GripperConfig, score_threshold: float | None = 0.5,
                top_k: int = 1000, min_closing_points: int = 16, nms: bool = True,
                table_z: float | None = 0.0, T_points_camera: np.ndarray | None = None,
                selection: SelectionConfig | None = None) -> GraspSet:
    """Score threshold -> top ``top_k`` by score -> the view rule -> selection -> NMS.

    Args:
        grasps: the detector's grasps, in the frame of ``points``.
        points: ``(N, 3)`` observed cloud, metres.
        gripper: the gripper.
        score_threshold: keep scores above it (``None`` keeps all).
        top_k: grasps kept by score before the view rule.
        min_closing_points: the view rule's closing-area count.
        nms: finish with :meth:`GraspSet.nms`.
        table_z: table height in that frame, metres (0 in the network's
            gravity-aligned frame), or ``None`` where no table is known (the
            fingertip rule is then skipped).
        T_points_camera: ``(4, 4)`` pose of the camera that saw ``points``, in their frame, or
            ``None`` where it is unknown (the seen-free hand check is then skipped).
        selection: :func:`regnet.selection.select`'s settings (grasps failing its checks are
            demoted behind those that pass; what ``regnet.infer`` does by default), or ``None``
            (the default) for the network's order.

    Returns:
        the surviving grasps, best first.
    """
    if score_threshold is not None:
        grasps = grasps[grasps.scores > score_threshold]
    grasps = grasps.top_k(top_k)
    grasps = grasps[view_valid(points, grasps, gripper, table_z, min_closing_points)]
    if selection is not None:
        grasps, _ = select(grasps, points, gripper, T_points_camera, selection)
    return grasps.nms() if nms else grasps
