"""HoldNet: a small point network that predicts whether a grasp holds, from what the camera saw around it.

The analytic hold test (:mod:`regnet.geometry.wrench`) judges a grasp on the complete object: its surface
at the finger patches, its centre of mass and mass. Of the detector's first grasps on the ``val`` objects,
those it calls holding held 93% of the time when executed in MuJoCo, the others 22-29%
(docs/simulation.md). The camera sees one side only, so the test cannot run at inference time; HoldNet
learns it instead. Its input is one grasp's neighbourhood in the capture (:func:`hold_net_inputs`): the
points within :attr:`HoldNetConfig.radius` of the closing centre, in the grasp frame, each with a flag for
the table plane, and the direction of gravity in the grasp frame (which way the weight hangs from the
closing axis). A PointNet (shared per-point layers, max and mean pooling, a small head) maps it to the
logit of "margin > 1". It is trained on the generator's views with the analytic labels of every grasp of
their scenes (``python -m regnet.train_hold``), and the detector re-ranks its first grasps by its
probability (:mod:`regnet.pipeline.hold`).

Its probabilities are the logit's sigmoid after an affine calibration (:attr:`HoldNet.calibration`, Platt
scaling), fitted by the training command on executed grasps of held-out objects where it has them; files
without one use the identity.

A HoldNet file (``<weights stem>.holdnet.pt`` beside the network's weights) is a ``torch.save`` of tensors
and JSON strings, read with ``weights_only=True`` (nothing unpickled), written atomically.
"""

from __future__ import annotations

import json
import os
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..core.inputs import CheckpointError, check_checkpoint_file
from ..geometry.gripper import GripperConfig
from .checkpoint import save_atomic

__all__ = ["HoldNet", "HoldNetConfig", "fit_calibration", "hold_net_inputs", "load_hold_net", "save_hold_net"]

FORMAT = "regnet-holdnet"
VERSION = 1


@dataclass(frozen=True)
class HoldNetConfig:
    """The input and the layers of a :class:`HoldNet` (lengths in metres)."""

    radius: float = 0.12
    """Points within this of the grasp's closing centre are its neighbourhood."""
    points: int = 512
    """Neighbourhood points sampled per grasp (with repeats where there are fewer)."""
    scale: float = 0.1
    """Coordinates are divided by this (decimetres: values of order 1)."""
    table_height: float = 0.005
    """Points lower than this above the support plane are flagged as the table."""
    width: tuple[int, ...] = (64, 128, 256)
    """Per-point layers."""
    head: tuple[int, ...] = (256, 128)
    """Layers of the head on the pooled features and gravity."""

    def __post_init__(self) -> None:
        if not (self.radius > 0 and self.scale > 0 and self.table_height >= 0):
            raise ValueError("HoldNetConfig: radius and scale must be > 0, table_height >= 0")
        if self.points < 1 or not self.width or any(w < 1 for w in (*self.width, *self.head)):
            raise ValueError("HoldNetConfig: points and every layer width must be >= 1")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "HoldNetConfig":
        d = dict(d)
        d["width"], d["head"] = tuple(int(v) for v in d["width"]), tuple(int(v) for v in d["head"])
        return cls(**d)


def hold_net_inputs(points: np.ndarray, grasp_poses: np.ndarray, gripper: GripperConfig, cfg: HoldNetConfig,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """HoldNet's input for each grasp.

    Args:
        points: ``(N, 3)`` the capture's points, world frame (z up, the support plane at z = 0), metres.
        grasp_poses: ``(n, 4, 4)`` ``T_world_grasp`` (x approach, y closing axis, origin at the finger base).
        gripper: the gripper (its closing-centre offset).
        cfg: the network's input settings.
        seed: the sampling of the neighbourhood points (each grasp's draw also depends on its pose only).

    Returns:
        ``(x (n, cfg.points, 4), gravity (n, 3))`` float32: each neighbourhood point in the grasp frame divided
        by ``cfg.scale`` and its table flag (a grasp with no point near it gets zeros), and the unit gravity
        direction ``(0, 0, -1)`` in the grasp frame.
    """
    from scipy.spatial import cKDTree

    T = np.asarray(grasp_poses, np.float64).reshape(-1, 4, 4)
    P = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(T)
    x = np.zeros((n, cfg.points, 4), np.float32)
    gravity = (-T[:, 2, :3]).astype(np.float32)  # R^T (0, 0, -1): minus the third row of R
    if n == 0 or len(P) == 0:
        return x, gravity
    centres = T[:, :3, 3] + T[:, :3, 0] * gripper.closing_center_offset
    for i, near in enumerate(cKDTree(P).query_ball_point(centres, cfg.radius)):
        if not near:
            continue
        near = np.asarray(near, np.int64)
        # each grasp's draw is seeded by its own pose: the same input whatever the grasps' order
        rng = np.random.default_rng([int(seed), zlib.crc32(np.round(T[i], 4).tobytes())])
        pick = near[rng.choice(len(near), cfg.points, replace=len(near) < cfg.points)]
        x[i, :, :3] = (P[pick] - T[i, :3, 3]) @ T[i, :3, :3] / cfg.scale
        x[i, :, 3] = P[pick, 2] < cfg.table_height
    return x, gravity


class HoldNet(nn.Module):
    """PointNet classifier of "the grasp holds" (module docstring); ``forward`` gives logits."""

    def __init__(self, config: HoldNetConfig | None = None, gripper: GripperConfig | None = None,
                 meta: dict | None = None):
        super().__init__()
        self.config = config or HoldNetConfig()
        self.gripper = gripper or GripperConfig()
        self.meta = dict(meta or {})
        self.calibration: tuple[float, float] = (1.0, 0.0)
        """``(a, b)``: P(holds) = sigmoid(a * logit + b) (Platt scaling; the identity until fitted)."""
        layers: list[nn.Module] = []
        c = 4
        for w in self.config.width:
            layers += [nn.Linear(c, w), nn.LayerNorm(w), nn.ReLU()]
            c = w
        self.point = nn.Sequential(*layers)
        head: list[nn.Module] = []
        h = 2 * c + 3
        for w in self.config.head:
            head += [nn.Linear(h, w), nn.ReLU()]
            h = w
        head.append(nn.Linear(h, 1))
        self.head = nn.Sequential(*head)

    def forward(self, x: torch.Tensor, gravity: torch.Tensor) -> torch.Tensor:
        """``x (B, P, 4)``, ``gravity (B, 3)`` -> ``(B,)`` logits of holding."""
        f = self.point(x)
        return self.head(torch.cat([f.max(dim=1).values, f.mean(dim=1), gravity], dim=1)).squeeze(1)

    @torch.no_grad()
    def probabilities(self, points: np.ndarray, grasp_poses: np.ndarray, seed: int = 0,
                      batch: int = 256) -> np.ndarray:
        """``(n,)`` P(holds) of grasps ``T_world_grasp (n, 4, 4)`` on the capture's ``points (N, 3)`` (world
        frame, support plane at z = 0)."""
        x, g = hold_net_inputs(points, grasp_poses, self.gripper, self.config, seed)
        if len(x) == 0:
            return np.zeros(0)
        was = self.training
        self.eval()
        z = torch.cat([self(torch.from_numpy(x[i:i + batch]), torch.from_numpy(g[i:i + batch]))
                       for i in range(0, len(x), batch)])
        self.train(was)
        if self.calibration == (1.0, 0.0):
            return torch.sigmoid(z).double().numpy()
        a, b = self.calibration
        return torch.sigmoid(a * z.double() + b).numpy()

    def fits(self, gripper: GripperConfig) -> bool:
        """Whether it was trained for ``gripper``."""
        return self.gripper == gripper


def fit_calibration(logits: np.ndarray, y: np.ndarray, l2: float = 1e-3, iters: int = 50) -> tuple[float, float]:
    """Platt scaling: ``(a, b)`` maximising the likelihood of outcomes ``y`` under sigmoid(a * logit + b)
    (Newton's method, a little L2 towards the identity); the identity where ``y`` holds one class only or the
    fit would reverse the order (a <= 0)."""
    z, y = np.asarray(logits, float), np.asarray(y, float)
    if len(z) < 2 or y.min() == y.max():
        return 1.0, 0.0
    A = np.column_stack([z, np.ones_like(z)])
    prior = np.array([1.0, 0.0])

    def loss(w):  # the negative log-likelihood and the L2 term
        t = A @ w
        return float(np.sum(np.logaddexp(0.0, t) - y * t) + 0.5 * l2 * np.sum((w - prior) ** 2))

    w = prior.copy()
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-np.clip(A @ w, -30, 30)))
        grad = A.T @ (p - y) + l2 * (w - prior)
        H = A.T @ (A * (p * (1 - p))[:, None]) + l2 * np.eye(2)
        step, f0 = np.linalg.solve(H, grad), loss(w)
        t = 1.0
        while loss(w - t * step) > f0 and t > 1e-6:  # damped: a full Newton step overshoots from far
            t *= 0.5
        w = w - t * step
        if np.abs(t * step).max() < 1e-9:
            break
    return (float(w[0]), float(w[1])) if w[0] > 0 and np.all(np.isfinite(w)) else (1.0, 0.0)


def save_hold_net(path: str | os.PathLike, net: HoldNet, extra_state: dict[str, Any] | None = None) -> Path:
    """Writes ``net`` (weights, config, gripper, meta) atomically; ``extra_state``: tensors for resuming."""
    blob = {"format": FORMAT, "version": VERSION, "config": json.dumps(net.config.to_dict(), sort_keys=True),
            "gripper": json.dumps(net.gripper.to_dict(), sort_keys=True), "meta": json.dumps(net.meta, sort_keys=True),
            "calibration": json.dumps([float(v) for v in net.calibration]),
            "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}}
    if extra_state is not None:
        blob["extra_state"] = extra_state
    return save_atomic(path, blob)


def load_hold_net(path: str | os.PathLike, with_extra: bool = False, flag: str = "--hold-model"):
    """Reads a HoldNet file (CheckpointError naming ``flag``, the file and what is wrong); with ``with_extra``
    also returns its ``extra_state`` (or None)."""
    check_checkpoint_file(path, flag)
    p = Path(path)
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # a torn, foreign or pickled file
        raise CheckpointError(f"{p}: not a HoldNet file ({type(e).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{p}: not a HoldNet file (format {blob.get('format') if isinstance(blob, dict) else None!r})")
    if blob.get("version") != VERSION:
        raise CheckpointError(f"{p}: HoldNet file version {blob.get('version')!r}, this code reads {VERSION}")
    try:
        net = HoldNet(HoldNetConfig.from_dict(json.loads(blob["config"])),
                      GripperConfig.from_dict(json.loads(blob["gripper"])), json.loads(blob["meta"]))
        net.load_state_dict(blob["state_dict"])
        if "calibration" in blob:  # (files of 2026-12-24 have none: the identity)
            a, b = (float(v) for v in json.loads(blob["calibration"]))
            if not (np.isfinite(a) and np.isfinite(b) and a > 0):
                raise ValueError(f"calibration {a}, {b}: the slope must be a finite positive number")
            net.calibration = (a, b)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{p}: malformed HoldNet file ({type(e).__name__}: {str(e)[:120]})") from None
    net.eval()
    return (net, blob.get("extra_state")) if with_extra else net
