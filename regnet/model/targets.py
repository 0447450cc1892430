"""Ground-truth targets for the three stages.

A scene's labels (:class:`SceneTargets`) are the per-point confidence c_p of
eq. 1 and the collision-free grasp set G with closing-area centres,
canonical ``(r, theta)`` and antipodal scores. The GRN target of a centre
``p_a`` is the grasp of G whose closing-area centre is nearest to ``p_a``,
if within ``match_radius`` (else the centre has no target and is left out of
the regression and of the RN); its anchor class is the anchor with the
smallest angle to ``r`` (eq. 3). An RN proposal is positive (y = 1) when its
orientation, approach angle and centre are within the thresholds of
:class:`~regnet.model.config.ModelConfig` of its centre's ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..geometry.frames import r_theta_from_rotation
from ..geometry.gripper import GripperConfig
from . import coding


@dataclass
class SceneTargets:
    """Labels of one cloud (all tensors float32 unless noted)."""

    confidence: Tensor
    """``(N,)`` c_p in [0, 1] for every input point."""
    centers: Tensor
    """``(G, 3)`` closing-area centres of the grasps in G, metres."""
    r: Tensor
    """``(G, 3)`` unit closing axes, canonical ``r_x >= 0``."""
    theta: Tensor
    """``(G,)`` approach angles, radians in (-pi, pi]."""
    scores: Tensor
    """``(G,)`` antipodal scores in [0, 1]."""

    @classmethod
    def from_poses(cls, confidence, poses, scores, gripper: GripperConfig) -> "SceneTargets":
        """From ``T_world_grasp (G, 4, 4)`` (finger-base origins) and scores."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(poses):
            r, theta = r_theta_from_rotation(poses[:, :3, :3])
            centers = poses[:, :3, 3] + poses[:, :3, 0] * (gripper.depth / 2)
        else:
            r, theta, centers = np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
        return cls(
            torch.as_tensor(np.asarray(confidence), dtype=torch.float32),
            torch.as_tensor(centers, dtype=torch.float32),
            torch.as_tensor(r, dtype=torch.float32),
            torch.as_tensor(theta, dtype=torch.float32),
            torch.as_tensor(np.asarray(scores), dtype=torch.float32),
        )


@dataclass
class Matched:
    """Ground truth matched to every centre ``(B, K)``."""

    valid: Tensor  # (B, K) bool
    center: Tensor  # (B, K, 3)
    r: Tensor  # (B, K, 3)
    theta: Tensor  # (B, K)
    score: Tensor  # (B, K)


def match_centers(p_a: Tensor, targets: list[SceneTargets], radius: float) -> Matched:
    """Nearest ground-truth closing-area centre within ``radius`` of each ``p_a (B, K, 3)``."""
    B, K = p_a.shape[:2]
    valid = torch.zeros(B, K, dtype=torch.bool)
    center = torch.zeros(B, K, 3)
    r = torch.zeros(B, K, 3)
    r[..., 0] = 1.0
    theta = torch.zeros(B, K)
    score = torch.zeros(B, K)
    for b, t in enumerate(targets):
        if t.centers.shape[0] == 0:
            continue
        d = torch.cdist(p_a[b].detach().float(), t.centers)
        dmin, j = d.min(dim=1)
        valid[b] = dmin <= radius
        center[b], r[b], theta[b], score[b] = t.centers[j], t.r[j], t.theta[j], t.scores[j]
    return Matched(valid, center, r, theta, score)


def refine_labels(c2: Tensor, r2: Tensor, theta2: Tensor, gt_center: Tensor, gt_r: Tensor, gt_theta: Tensor,
                  angle_thr: float, theta_thr: float, center_thr: float) -> Tensor:
    """y of eq. 6: proposal close to its ground truth in orientation, angle and centre."""
    r_al, t_al = coding.align_sign(gt_r, gt_theta, r2)
    ok_r = coding.angle_between(r2, r_al) < angle_thr
    ok_t = coding.wrap(t_al - theta2).abs() < theta_thr
    ok_c = (c2 - gt_center).norm(dim=-1) < center_thr
    return ok_r & ok_t & ok_c
