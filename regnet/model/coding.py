"""Grasp coding in torch: (c, r, theta) frames, anchors, eq. 3 and eq. 5.

These mirror :mod:`regnet.geometry.frames` (numpy, float64) for batched
tensors inside the network, under the same names (``wrap_angle``,
``horizontal_basis``, ``rotation_from_r_theta``, ``r_theta_from_rotation``,
``canonicalize_r_theta``, ``closing_center_from_origin``,
``origin_from_closing_center``); the tests check that both agree.

Conventions (see the frame figure in docs/conventions.md):

* ``c`` is the paper's grasp centre, the centre of the gripper closing area
  (between the fingers, ``depth / 2`` in front of the finger base). The
  authors' code stores the finger-base origin instead; GraspSet stores
  origins, and :func:`origin_from_closing_center` converts.
* ``r`` is the unit closing axis (finger to finger), canonical with
  ``r_x >= 0``; ``theta`` in ``(-pi, pi]`` rotates the horizontal ``X'`` about
  ``r`` to the approach: ``a = cos(theta) x0 + sin(theta) z0``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from ..geometry.frames import DEGENERATE_EPS

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry.gripper import GripperConfig


def anchors(num: int) -> Tensor:
    """``(num, 3)`` unit anchor orientations: the paper's 8 corners
    ``(+-1, +-1, +-1)/sqrt(3)`` or the code's 4 with ``x > 0``."""
    s = 1.0 / math.sqrt(3.0)
    signs = [(x, y, z) for x in (1, -1) for y in (1, -1) for z in (1, -1)]
    if num == 4:
        signs = [v for v in signs if v[0] > 0]
    return torch.tensor(signs, dtype=torch.float32) * s


def wrap_angle(theta: Tensor) -> Tensor:
    """Angles ``(...)`` wrapped into ``(-pi, pi]``, radians."""
    return math.pi - torch.remainder(math.pi - theta, 2 * math.pi)


def horizontal_basis(y: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(x0, z0, degenerate)`` for unit closing axes ``y (..., 3)``: ``x0``
    horizontal, ``z0 = x0 x y`` (``z0_z >= 0``), and the ``(...)`` bool mask
    where ``|(y_x, y_y)| < DEGENERATE_EPS`` and ``x0`` is ``(1, 0, 0)``
    projected orthogonal to ``y`` instead."""
    nxy = torch.sqrt(y[..., 0] ** 2 + y[..., 1] ** 2)
    degenerate = nxy < DEGENERATE_EPS
    safe = torch.where(degenerate, torch.ones_like(nxy), nxy)
    x0 = torch.stack([y[..., 1] / safe, -y[..., 0] / safe, torch.zeros_like(nxy)], dim=-1)
    ex = torch.zeros_like(y)
    ex[..., 0] = 1.0
    fb = ex - y[..., :1] * y
    fb = fb / fb.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x0 = torch.where(degenerate[..., None], fb, x0)
    z0 = torch.linalg.cross(x0, y)
    z0 = z0 / z0.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return x0, z0, degenerate


def rotation_from_r_theta(r: Tensor, theta: Tensor) -> Tensor:
    """``R = [a | y | a x y]`` ``(..., 3, 3)`` from ``r (..., 3)`` and ``theta (...)``."""
    y = r / r.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x0, z0, _ = horizontal_basis(y)
    a = torch.cos(theta)[..., None] * x0 + torch.sin(theta)[..., None] * z0
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.stack([a, y, torch.linalg.cross(a, y)], dim=-1)


def r_theta_from_rotation(R: Tensor) -> tuple[Tensor, Tensor]:
    """Inverse of :func:`rotation_from_r_theta`, canonical ``r_x >= 0``."""
    y = R[..., :, 1]
    y = y / y.norm(dim=-1, keepdim=True)
    a = R[..., :, 0]
    x0, z0, _ = horizontal_basis(y)
    theta = torch.atan2((a * z0).sum(-1), (a * x0).sum(-1))
    return canonicalize_r_theta(y, theta)


def canonicalize_r_theta(r: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
    """``(r, theta)`` -> the same parallel-jaw grasp with ``r_x >= 0``.

    ``(-r, pi - theta)`` has the same approach and closing line (``-theta`` in
    the degenerate branch where ``r`` is vertical)."""
    flip = r[..., 0] < 0
    y = r / r.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    degenerate = torch.sqrt(y[..., 0] ** 2 + y[..., 1] ** 2) < DEGENERATE_EPS
    t_flip = torch.where(degenerate, -theta, math.pi - theta)
    return torch.where(flip[..., None], -r, r), wrap_angle(torch.where(flip, t_flip, theta))


def angle_between(r1: Tensor, r2: Tensor) -> Tensor:
    """Angle (radians) between the lines spanned by ``r1`` and ``r2`` (sign-free)."""
    c = (r1 * r2).sum(-1) / (r1.norm(dim=-1) * r2.norm(dim=-1)).clamp_min(1e-12)
    return torch.acos(c.abs().clamp(max=1.0))


def origin_from_closing_center(closing_center: Tensor, R: Tensor, gripper: "GripperConfig") -> Tensor:
    """Finger-base frame origins ``(..., 3)`` from closing-area centres ``(..., 3)``
    and rotations ``R (..., 3, 3)``: ``c - a * gripper.depth / 2``, metres."""
    return closing_center - R[..., :, 0] * gripper.closing_center_offset


def closing_center_from_origin(origin: Tensor, R: Tensor, gripper: "GripperConfig") -> Tensor:
    """Closing-area centres ``(..., 3)`` from finger-base origins ``(..., 3)``
    and rotations ``R (..., 3, 3)``: ``o + a * gripper.depth / 2``, metres."""
    return origin + R[..., :, 0] * gripper.closing_center_offset


# --------------------------------------------------------------------------- eq. 3


def assign_anchor(r_gt: Tensor, anchor_dirs: Tensor) -> Tensor:
    """``o_{p_a}``: index of the anchor with the smallest angle to ``r_gt (..., 3)``."""
    r = r_gt / r_gt.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return (r @ anchor_dirs.T).argmax(dim=-1)


def encode_grn(closing_center: Tensor, r: Tensor, theta: Tensor, score: Tensor, p_a: Tensor,
               anchor_r: Tensor | None, scale: float) -> Tensor:
    """Ground-truth residuals of eq. 3 ``(..., 8)``: [res_c(3), res_r(3), theta, s].

    ``res_c = (c - p_a) / S`` for the closing-area centre ``c``;
    ``res_r = r/|r| - r_o/|r_o|`` for the assigned anchor ``r_o`` (or
    ``r/|r|`` itself without anchors); ``res_theta = theta`` and
    ``res_s = s`` (direct regression, as the paper says).
    """
    ru = r / r.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    res_r = ru if anchor_r is None else ru - anchor_r / anchor_r.norm(dim=-1, keepdim=True)
    return torch.cat([(closing_center - p_a) / scale, res_r, theta[..., None], score[..., None]], dim=-1)


def decode_grn(res: Tensor, p_a: Tensor, anchor_r: Tensor | None, scale: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Inverse of :func:`encode_grn`: ``(closing_center, r (unit), theta (wrapped), score)``."""
    closing_center = res[..., 0:3] * scale + p_a
    r = res[..., 3:6] if anchor_r is None else res[..., 3:6] + anchor_r / anchor_r.norm(dim=-1, keepdim=True)
    r = r / r.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return closing_center, r, wrap_angle(res[..., 6]), res[..., 7]


# --------------------------------------------------------------------------- eq. 5


def encode_refine(closing_center: Tensor, r: Tensor, theta: Tensor, score: Tensor, c2: Tensor, r2: Tensor,
                  theta2: Tensor, s2: Tensor, scale: float) -> Tensor:
    """Ground-truth RN residuals of eq. 5 ``(..., 8)`` of the ground truth
    (closing-area centre, r, theta, score) relative to the proposal (c2, r2, theta2, s2).

    The ground truth is first expressed in the sign of ``r`` closest to ``r2``
    (a parallel-jaw grasp is the same with ``(-r, pi - theta)``), so the
    residuals are small whenever the grasps are close.
    """
    r, theta = align_sign(r, theta, r2)
    ru = r / r.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    r2u = r2 / r2.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.cat(
        [(closing_center - c2) / scale, ru - r2u, wrap_angle(theta - theta2)[..., None], (score - s2)[..., None]],
        dim=-1,
    )


def decode_refine(res: Tensor, c2: Tensor, r2: Tensor, theta2: Tensor, s2: Tensor,
                  scale: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Refined ``(closing_center, r (unit, canonical), theta, score)`` from RN residuals."""
    r2u = r2 / r2.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    r = r2u + res[..., 3:6]
    r = r / r.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    r, theta = canonicalize_r_theta(r, wrap_angle(theta2 + res[..., 6]))
    return c2 + res[..., 0:3] * scale, r, theta, s2 + res[..., 7]


def align_sign(r: Tensor, theta: Tensor, ref: Tensor) -> tuple[Tensor, Tensor]:
    """``(r, theta)`` or its equivalent ``(-r, pi - theta)``, whichever has ``r . ref >= 0``."""
    flip = (r * ref).sum(-1) < 0
    y = r / r.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    degenerate = torch.sqrt(y[..., 0] ** 2 + y[..., 1] ** 2) < DEGENERATE_EPS
    t_flip = torch.where(degenerate, -theta, math.pi - theta)
    return torch.where(flip[..., None], -r, r), wrap_angle(torch.where(flip, t_flip, theta))
