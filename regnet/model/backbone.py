"""PointNet++ segmentation backbone (single-scale grouping) on regnet.ops.

Set abstraction: FPS -> ball query -> group [relative xyz, features] ->
shared 1x1 conv + BN + ReLU -> max over neighbours. Feature propagation:
three-NN inverse-distance interpolation of the coarse features, concatenated
with the finer level's skip features -> 1x1 conv + BN + ReLU. Layer sizes are
those of :class:`~regnet.model.config.ModelConfig` (the paper preset is the
authors' configuration, official code notes §2.1). Every sampling, grouping
and interpolation step goes through the ``regnet`` custom ops, which work in
float32; under bf16 autocast the convolutions run in bf16 and the gathers in
float32.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .. import ops
from .config import ModelConfig


def mlp2d(channels: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(channels[:-1], channels[1:]):
        layers += [nn.Conv2d(a, b, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def mlp1d(channels: list[int], dropout: float = 0.0) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(channels[:-1], channels[1:]):
        layers += [nn.Conv1d(a, b, 1, bias=False), nn.BatchNorm1d(b), nn.ReLU(inplace=True)]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


def gather_points(xyz: Tensor, idx: Tensor) -> Tensor:
    """``xyz (B, N, 3)`` at ``idx (B, M)`` -> ``(B, M, 3)``."""
    return torch.gather(xyz, 1, idx[..., None].expand(-1, -1, xyz.shape[-1]))


class SetAbstraction(nn.Module):
    def __init__(self, npoint: int, radius: float, nsample: int, in_channels: int, mlp: tuple[int, ...]):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.mlp = mlp2d([in_channels + 3, *mlp])

    def forward(self, xyz: Tensor, features: Tensor | None) -> tuple[Tensor, Tensor]:
        """``xyz (B, N, 3)``, ``features (B, C, N)`` -> ``(B, M, 3)``, ``(B, C', M)``."""
        idx = ops.furthest_point_sample(xyz, self.npoint)
        new_xyz = gather_points(xyz, idx)
        nbr, _ = ops.ball_query(xyz, new_xyz, self.radius, self.nsample)
        rel = ops.group_points(xyz.transpose(1, 2).contiguous(), nbr) - new_xyz.transpose(1, 2)[..., None]
        grouped = rel if features is None else torch.cat([rel, ops.group_points(features.float().contiguous(), nbr)], 1)
        return new_xyz, self.mlp(grouped).amax(dim=-1)


class FeaturePropagation(nn.Module):
    def __init__(self, in_channels: int, mlp: tuple[int, ...]):
        super().__init__()
        self.mlp = mlp1d([in_channels, *mlp])

    def forward(self, xyz_dense: Tensor, xyz_sparse: Tensor, f_dense: Tensor | None, f_sparse: Tensor) -> Tensor:
        d2, idx = ops.three_nn(xyz_dense, xyz_sparse)
        w = ops.three_nn_weights(d2)
        up = ops.three_interpolate(f_sparse.float().contiguous(), idx, w)
        x = up if f_dense is None else torch.cat([up, f_dense.to(up.dtype)], dim=1)
        return self.mlp(x)


class PointNet2(nn.Module):
    """Backbone: ``(xyz (B, N, 3), feats (B, C0, N) or None)`` -> per-point features ``(B, D, N)``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c0 = cfg.in_channels
        self.sa = nn.ModuleList()
        widths = [c0]
        c = c0
        for s in cfg.sa:
            self.sa.append(SetAbstraction(s.npoint, s.radius, s.nsample, c, s.mlp))
            c = s.mlp[-1]
            widths.append(c)
        self.fp = nn.ModuleList()
        # FP i goes from level L-i to L-i-1 (coarsest first)
        for i, mlp in enumerate(cfg.fp):
            skip = widths[len(cfg.sa) - 1 - i]
            self.fp.append(FeaturePropagation(c + skip, mlp))
            c = mlp[-1]

    def forward(self, xyz: Tensor, feats: Tensor | None) -> Tensor:
        xyzs, fs = [xyz], [feats]
        for sa in self.sa:
            x, f = sa(xyzs[-1], fs[-1])
            xyzs.append(x)
            fs.append(f)
        f = fs[-1]
        L = len(self.sa)
        for i, fp in enumerate(self.fp):
            f = fp(xyzs[L - 1 - i], xyzs[L - i], fs[L - 1 - i], f)
        return f
