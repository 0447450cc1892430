"""PointNet++ segmentation backbone (single-scale grouping), channels-last.

Set abstraction: FPS -> ball query -> group [relative xyz, features] ->
shared MLP (linear + BN + ReLU) -> max over the neighbours. Feature
propagation: three-NN inverse-distance interpolation of the coarse features,
concatenated with the finer level's skip features -> shared MLP. Layer sizes
come from :class:`~regnet.model.config.ModelConfig` (the ``paper`` preset is
the authors' configuration, which is S4G's PointNet++ SSG).

Sampling, neighbour search and interpolation run on the ``regnet`` custom
ops. Features are kept channels-last ``(B, N, C)`` so every layer is one
large matrix multiply; the grouping of channels-last rows is
``torch.index_select`` (measured as fast as ``regnet.ops.group_points`` on the
same data, 15 vs 16 ms for 5120 x 256 -> 1024 x 64, and it supports bf16 and
autograd natively).

Two exact rewrites keep the FLOPs down without changing the function:

* the first layer of each MLP is linear before its BN, so for the grouped
  (or interpolated) features it is applied once per *source* point and then
  gathered (or interpolated), instead of once per neighbour slot;
* in eval mode every BN is folded into the preceding linear layer.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import ops
from .config import ModelConfig


class Dense(nn.Module):
    """Linear (no bias) + BatchNorm + ReLU over the last dimension.

    ``forward(x, extra)`` adds ``extra`` (same space as the linear output,
    i.e. before BN) before normalising; with ``split`` set, the weight is the
    first layer of a concatenated input and can be applied per part.
    """

    def __init__(self, cin: int, cout: int, relu: bool = True):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(cout, cin))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))
        self.bn = nn.BatchNorm1d(cout)
        self.relu = relu

    def running_scale(self) -> Tensor:
        """``(C,)`` BN's per-channel factor with its running statistics: ``weight / sqrt(running_var + eps)``."""
        bn = self.bn
        return bn.weight / torch.sqrt(bn.running_var + bn.eps)

    def affine(self) -> tuple[Tensor, Tensor | None]:
        """``(W, b)`` with the BN folded in (eval) or ``(W, None)`` (training)."""
        if self.training:
            return self.weight, None
        bn = self.bn
        scale = self.running_scale()
        return self.weight * scale[:, None], bn.bias - bn.running_mean * scale

    def finish(self, y: Tensor, bias: Tensor | None) -> Tensor:
        """BN (training) or folded bias (eval), then ReLU, on the pre-BN sum ``y``."""
        if bias is None:
            shape = y.shape
            y = self.bn(y.reshape(-1, shape[-1])).reshape(shape)
        else:
            y = y + bias.to(y.dtype)
        return F.relu(y, inplace=True) if self.relu else y

    def forward(self, x: Tensor) -> Tensor:
        W, b = self.affine()
        if b is None:
            return self.finish(F.linear(x, W), None)
        if self.relu:
            return linear_relu(x, W, b)
        return F.linear(x, W, b)  # eval: BN folded, bias fused into the matmul

    def forward_max(self, x: Tensor, dim: int) -> Tensor:
        """``forward(x).amax(dim)``; the max is taken before BN's affine map
        and ReLU (both monotonic per channel; a negative BN scale turns the max
        of the pre-activation into its min), so they run on ``1/K`` of the
        elements: in eval with the folded bias, in training (with
        :data:`FUSED_TRAINING_MAX`) after the batch statistics of the whole
        pre-activation, which BN needs (:meth:`train_max`)."""
        W, b = self.affine()
        if b is None:
            if FUSED_TRAINING_MAX and self.bn.training:
                return self.train_max(F.linear(x, W), dim)
            return self.forward(x).amax(dim=dim)
        y = F.linear(x, W)
        scale = self.running_scale()
        hi = y.amax(dim=dim)
        if bool((scale < 0).any()):
            hi = torch.where(scale < 0, y.amin(dim=dim), hi)
        out = hi + b.to(hi.dtype)
        return F.relu(out, inplace=True) if self.relu else out

    def train_max(self, y: Tensor, dim: int) -> Tensor:
        """Training-mode ``relu(bn(y)).amax(dim)`` for the pre-BN ``y (..., C)``
        without normalising every element: the batch mean and (biased) variance
        of all of ``y`` per channel (and BN's running-statistics update, as
        ``nn.BatchNorm1d`` does it), then the affine map on the max over ``dim``
        (the min where ``weight / std`` is negative). The same function, so
        the same gradients; the ``(..., C)`` normalised and ReLU tensors and
        their backward are never built."""
        bn = self.bn
        C = y.shape[-1]
        flat = y.reshape(-1, C)
        low = flat.dtype in (torch.bfloat16, torch.float16)  # statistics in float32 under autocast
        var, mean = torch.var_mean(flat.float() if low else flat, dim=0, unbiased=False)
        if bn.track_running_stats:
            with torch.no_grad():
                bn.num_batches_tracked.add_(1)
                m = bn.momentum if bn.momentum is not None else 1.0 / float(bn.num_batches_tracked)
                n = flat.shape[0]
                bn.running_mean.mul_(1 - m).add_(mean, alpha=m)
                bn.running_var.mul_(1 - m).add_(var * (n / max(1, n - 1)), alpha=m)
        scale = bn.weight * torch.rsqrt(var + bn.eps)
        ext = y.amax(dim=dim)
        neg = scale < 0
        if bool(neg.any()):
            ext = torch.where(neg, y.amin(dim=dim), ext)
        out = (ext.to(mean.dtype) - mean) * scale + bn.bias
        out = F.relu(out) if self.relu else out
        return out.to(y.dtype)


class MLP(nn.Sequential):
    """A stack of :class:`Dense` layers; the first may be applied in parts."""

    def __init__(self, channels: list[int], dropout: float = 0.0):
        layers: list[nn.Module] = []
        for a, b in zip(channels[:-1], channels[1:]):
            layers.append(Dense(a, b))
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
        super().__init__(*layers)

    def rest(self, x: Tensor, max_dim: int | None = None) -> Tensor:
        """All layers after the first; with ``max_dim``, followed by a max over that dimension."""
        layers = list(self)[1:]
        if max_dim is None:
            rows = x.numel() // max(1, x.shape[-1])
            if layers and rows > CHUNK_ROWS and not self.training and not torch.is_grad_enabled():
                return self._rest_chunked(x, layers)
            for m in layers:
                x = m(x)
            return x
        if not layers:
            return x.amax(dim=max_dim)
        for m in layers[:-1]:
            x = m(x)
        return layers[-1].forward_max(x, max_dim)


    @staticmethod
    def _rest_chunked(x: Tensor, layers: list[nn.Module]) -> Tensor:
        """Inference: ``layers`` over blocks of :data:`CHUNK_ROWS` rows (every layer acts on rows alone),
        each block through every layer while it is in the CPU's cache."""
        folded = _folded(layers)
        flat = x.reshape(-1, x.shape[-1])
        out: Tensor | None = None
        for s in range(0, flat.shape[0], CHUNK_ROWS):
            y = _apply_folded(flat[s : s + CHUNK_ROWS], folded)
            if out is None:
                out = y.new_empty(flat.shape[0], y.shape[-1])
            out[s : s + len(y)] = y
        return out.view(*x.shape[:-1], -1)


def _folded(layers: list[nn.Module]) -> list[tuple[Tensor, Tensor, bool, Tensor | None]]:
    """Inference: each :class:`Dense` of ``layers`` as ``(W, b, relu, negative)`` with its BN folded in
    (``negative``: the channels whose BN scale is negative, None when none is), dropout skipped; folded
    once per call rather than once per block (measured: 14 of the first set abstraction's 60 ms went to
    refolding 128 times)."""
    out = []
    for m in layers:
        if isinstance(m, nn.Dropout):
            continue
        W, b = m.affine()
        neg = m.running_scale() < 0
        out.append((W, b, m.relu, neg if bool(neg.any()) else None))
    return out


def _apply_folded(x: Tensor, folded: list, max_dim: int | None = None) -> Tensor:
    """``x`` through :func:`_folded` layers; with ``max_dim``, the last layer's output maxed over that
    dimension (before its bias and ReLU, as :meth:`Dense.forward_max`)."""
    last = len(folded) - 1
    for i, (W, b, relu, neg) in enumerate(folded):
        if i == last and max_dim is not None:
            y = F.linear(x, W.to(x.dtype))
            hi = y.amax(dim=max_dim)
            if neg is not None:
                hi = torch.where(neg, y.amin(dim=max_dim), hi)
            out = hi + b.to(hi.dtype)
            return F.relu(out, inplace=True) if relu else out
        x = linear_relu(x, W, b) if relu else F.linear(x, W, b)
    return x if max_dim is None else x.amax(dim=max_dim)


_FUSED = getattr(getattr(torch.ops, "mkldnn", None), "_linear_pointwise", None)
USE_FUSED = True
"""Use the fused oneDNN linear + ReLU at inference (set False to count FLOPs:
torch's FLOP counter does not see inside the fused op)."""
FUSED_TRAINING_MAX = False
"""In training, take the neighbour max of the last shared-MLP layer before
BN's affine map and ReLU (:meth:`Dense.train_max`; False: normalise every
neighbour slot, then max, as written in the paper). Same results, but off:
measured slower on this CPU (``python -m benchmarks.train_step --threads 1``,
small preset, 4 views: 4.79 vs 4.17 s per fp32 step, 3.81 vs 2.67 s bf16; its
per-channel ``var_mean`` and max/min passes over the (points x neighbours x
channels) tensor cost more in the forward pass than BN's own kernel)."""


CHUNK_ROWS = 4096
"""Rows (centre x neighbour) per block of the set abstraction's inference path
(:meth:`SetAbstraction._grouped_mlp_chunked`): 4096 x 128 fp32 activations are 2 MiB. Measured on a
2-core AMD EPYC (Zen 3), fp32, the first set abstraction's 64 -> 64 -> 128 MLP and max over 2048 x 32
rows: 26 ms as whole tensors, 12 ms in blocks of 128 centres (1.6 GFLOP: 135 GFLOP/s against a 185
GFLOP/s 2048^3 matmul); four passes batched: 131 vs 46 ms."""


def linear_relu(x: Tensor, W: Tensor, b: Tensor) -> Tensor:
    """``relu(x W^T + b)`` for inference: oneDNN's fused matmul + bias + ReLU
    where torch ships it (measured 53 vs 93 ms bf16, 141 vs 153 ms fp32 for
    327,680 x 128 -> 256), else the plain two-pass version."""
    rows = x.numel() // max(1, x.shape[-1])
    # the fused op pays off on large activations only (measured: slower on the small preset's layers)
    if USE_FUSED and _FUSED is not None and rows >= 65536 and not x.requires_grad and x.device.type == "cpu":
        dt = _compute_dtype() if torch.is_autocast_enabled("cpu") else x.dtype
        if dt in (torch.float32, torch.bfloat16):
            try:
                return _FUSED(x.to(dt).contiguous(), W.to(dt), b.to(dt), "relu", [], "")
            except RuntimeError:
                pass
    return F.relu(F.linear(x, W, b), inplace=True)


def _compute_dtype() -> torch.dtype:
    """bf16 (or fp16) inside CPU autocast, else float32."""
    return torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else torch.float32


def gather_points(xyz: Tensor, idx: Tensor) -> Tensor:
    """``xyz (B, N, C)`` at ``idx (B, M)`` -> ``(B, M, C)``."""
    return torch.gather(xyz, 1, idx[..., None].expand(-1, -1, xyz.shape[-1]))


def batch_rows(idx: Tensor, N: int) -> Tensor:
    """``idx (B, *S)``, rows of each batch item's ``N``, as rows of the flattened ``(B * N, ...)``: ``(B, *S)``."""
    B = idx.shape[0]
    return idx + (torch.arange(B, device=idx.device) * N).view(B, *([1] * (idx.dim() - 1)))


def gather_rows(f: Tensor, idx: Tensor) -> Tensor:
    """``f (B, N, C)`` at ``idx (B, *S)`` -> ``(B, *S, C)`` (one index_select)."""
    B, N, C = f.shape
    return f.reshape(B * N, C).index_select(0, batch_rows(idx, N).reshape(-1)).view(*idx.shape, C)


class SetAbstraction(nn.Module):
    def __init__(self, npoint: int, radius: float, nsample: int, in_channels: int, mlp: tuple[int, ...]):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.in_channels = in_channels
        self.mlp = MLP([3 + in_channels, *mlp])  # input order: [relative xyz, features]

    def forward(self, xyz: Tensor, features: Tensor | None) -> tuple[Tensor, Tensor]:
        """``xyz (B, N, 3)``, ``features (B, N, C)`` -> ``(B, M, 3)``, ``(B, M, C')``."""
        idx = ops.furthest_point_sample(xyz, self.npoint)
        new_xyz = gather_points(xyz, idx)
        nbr, _ = ops.ball_query(xyz, new_xyz, self.radius, self.nsample)
        first: Dense = self.mlp[0]
        W, b = first.affine()
        dt = _compute_dtype()
        if b is not None and not torch.is_grad_enabled():
            return new_xyz, self._grouped_mlp_chunked(xyz, new_xyz, nbr, features, W, b, dt)
        rel = (gather_rows(xyz, nbr) - new_xyz[:, :, None]).to(dt)  # (B, M, K, 3)
        if features is not None:
            # first layer per source point (bias folded in at eval), gathered, plus
            # the relative-xyz part accumulated in place: one pass over (M, K, C1)
            y = gather_rows(F.linear(features, W[:, 3:], b).to(dt), nbr)
            C1 = y.shape[-1]
            y.view(-1, C1).addmm_(rel.view(-1, 3), W[:, :3].t().to(dt))
        else:
            y = F.linear(rel, W[:, :3].to(dt), None if b is None else b.to(dt))
        y = F.relu(y, inplace=True) if b is not None else first.finish(y, None)
        return new_xyz, self.mlp.rest(y, max_dim=2)

    def _grouped_mlp_chunked(self, xyz: Tensor, new_xyz: Tensor, nbr: Tensor, features: Tensor | None, W: Tensor,
                             b: Tensor, dt: torch.dtype) -> Tensor:
        """Inference (BN folded, no autograd): the same grouping, shared MLP and neighbour max as the
        whole-tensor path, through :func:`grouped_mlp_max`."""
        B, N, _ = xyz.shape
        M, K = nbr.shape[1], nbr.shape[2]
        flat = batch_rows(nbr, N).reshape(B * M, K)
        pts = xyz.reshape(B * N, 3)
        centres = new_xyz.reshape(B * M, 1, 3)
        proj = None if features is None else F.linear(features, W[:, 3:], b).to(dt).reshape(B * N, -1)

        def rel(s: int, e: int) -> Tensor:
            ix = flat[s:e]
            return pts.index_select(0, ix.reshape(-1)).view(*ix.shape, 3) - centres[s:e]

        return grouped_mlp_max(self.mlp, W, b, dt, flat, rel, proj).view(B, M, -1)


def grouped_mlp_max(mlp: MLP, W: Tensor, b: Tensor, dt: torch.dtype, idx: Tensor, rel, proj: Tensor | None) -> Tensor:
    """Inference (BN folded into ``W``, ``b``; no autograd) of ``mlp`` on groups and the max over each group:
    ``(R, C')`` for ``R`` groups of ``K`` rows, row ``(g, k)`` being ``[rel(g)[k], source row idx[g, k]]``.

    Args:
        mlp: the shared MLP; its first layer's folded ``W (C1, 3 + C)``, ``b (C1,)`` are given.
        idx: ``(R, K)`` rows of ``proj`` per group.
        rel: ``rel(start, end) -> (end - start, K, 3)``, the xyz part of groups ``start:end``.
        proj: ``(S, C1)`` the first layer's feature part applied once per source row (``F.linear(f, W[:, 3:], b)``;
            a linear layer commutes with the gather), or None when the rows have xyz only.

    Runs over blocks of :data:`CHUNK_ROWS` (group x neighbour) rows, so each block's activations stay in
    the CPU's cache through every layer instead of an ``(R, K, C)`` tensor per layer going through memory.
    Rows are independent, so the blocks change nothing beyond the matmuls' rounding (tested against the
    whole-tensor path); a block never spans two batch items when ``CHUNK_ROWS / K`` divides the groups per
    item (powers of two), so a batched pass equals its passes run one at a time.
    """
    R, K = idx.shape
    W_xyz = W[:, :3].to(dt)
    folded = _folded(list(mlp)[1:])
    step = max(1, CHUNK_ROWS // K)
    out: Tensor | None = None
    for s in range(0, R, step):
        e = min(R, s + step)
        r = rel(s, e).to(dt).reshape(-1, 3)
        if proj is None:
            y = F.linear(r, W_xyz, b.to(dt))
        else:
            y = proj.index_select(0, idx[s:e].reshape(-1))
            y.addmm_(r, W_xyz.t())
        y = _apply_folded(F.relu(y, inplace=True).view(e - s, K, -1), folded, max_dim=1)
        if out is None:
            out = y.new_empty(R, y.shape[-1])
        out[s:e] = y
    if out is None:
        out = torch.empty(0, mlp[-1].weight.shape[0], dtype=dt)
    return out


class FeaturePropagation(nn.Module):
    def __init__(self, sparse_channels: int, dense_channels: int, mlp: tuple[int, ...]):
        super().__init__()
        self.cs = sparse_channels
        self.mlp = MLP([sparse_channels + dense_channels, *mlp])  # input order: [interpolated, skip]

    def forward(self, xyz_dense: Tensor, xyz_sparse: Tensor, f_dense: Tensor | None, f_sparse: Tensor) -> Tensor:
        d2, idx = ops.three_nn(xyz_dense, xyz_sparse)
        w = ops.three_nn_weights(d2)
        first: Dense = self.mlp[0]
        W, b = first.affine()
        proj = F.linear(f_sparse, W[:, : self.cs])  # (B, m, C1): first layer before interpolating
        up = ops.three_interpolate(proj.float().transpose(1, 2).contiguous(), idx, w).transpose(1, 2)  # (B, n, C1)
        if f_dense is not None:
            y = F.linear(f_dense, W[:, self.cs :], b)
            y += up.to(y.dtype)
        else:
            y = up.to(_compute_dtype()).contiguous()
            if b is not None:
                y += b.to(y.dtype)
        y = F.relu(y, inplace=True) if b is not None else first.finish(y, None)
        return self.mlp.rest(y)


class PointNet2(nn.Module):
    """Backbone: ``(xyz (B, N, 3), feats (B, N, C0) or None)`` -> per-point features ``(B, N, D)``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c = cfg.in_channels
        widths = [c]
        self.sa = nn.ModuleList()
        for s in cfg.sa:
            self.sa.append(SetAbstraction(s.npoint, s.radius, s.nsample, c, s.mlp))
            c = s.mlp[-1]
            widths.append(c)
        self.fp = nn.ModuleList()
        for i, mlp in enumerate(cfg.fp):  # coarsest level first
            skip = widths[len(cfg.sa) - 1 - i]
            self.fp.append(FeaturePropagation(c, skip, mlp))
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
