"""The REGNet network: shapes, losses and gradients, codings, overfitting, determinism, checkpoints."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from regnet import GripperConfig, ModelConfig, RegNet, SceneTargets, load_checkpoint, save_checkpoint
from regnet.checkpoint import CheckpointError
from regnet.geometry import frames, rotation_distance
from regnet.model import SAConfig, coding
from regnet.model.config import VARIANTS
from regnet.testing import known_grasp_scene, tabletop_cloud


def tiny(variant: str = "w_rn", **kw) -> ModelConfig:
    """The small preset shrunk further so tests run in seconds."""
    base = dict(
        num_points=2048,
        sa=(SAConfig(512, 0.03, 16, (16, 32)), SAConfig(128, 0.1, 16, (32, 64)), SAConfig(32, 0.3, 16, (64, 64))),
        fp=((64,), (64,), (32, 32)),
        score_mlp=(32,),
        region_samples=16,
        num_centers_train=16,
        num_centers_test=32,
        grn_hidden=(64, 32, 32),
        refine_min_points=2,
        refine_samples=8,
        refine_mlp=(32,),
        refine_hidden=(64, 32),
    )
    base.update(kw)
    return ModelConfig.preset("small", variant=variant, **base)


def scene_batch(B: int, n: int, seed: int = 0):
    scenes = [known_grasp_scene(n, seed + b) for b in range(B)]
    g = GripperConfig()
    xyz = torch.from_numpy(np.stack([s["points"] for s in scenes]))
    rgb = torch.from_numpy(np.stack([s["colors"] for s in scenes]))
    targets = [SceneTargets.from_poses(s["confidence"], s["grasp_poses"], s["grasp_scores"], g) for s in scenes]
    return xyz, rgb, targets, scenes


# --------------------------------------------------------------------------- codings


def test_torch_frames_match_numpy_geometry():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(2000, 3))
    r[:5] = [[0, 0, 1], [0, 0, -1], [1e-12, 0, 1], [1, 0, 0], [0, -1, 0]]
    theta = rng.uniform(-math.pi, math.pi, 2000)
    R_np = frames.rotation_from_r_theta(r, theta)
    R_t = coding.rotation_from_r_theta(torch.from_numpy(r), torch.from_numpy(theta))
    np.testing.assert_allclose(R_t.numpy(), R_np, atol=1e-10)
    r_c, t_c = coding.r_theta_from_rotation(R_t)
    r_n, t_n = frames.r_theta_from_rotation(R_np)
    np.testing.assert_allclose(r_c.numpy(), r_n, atol=1e-9)
    np.testing.assert_allclose(np.cos(t_c.numpy() - t_n), 1.0, atol=1e-9)


def test_anchor_sets():
    a8, a4 = coding.anchors(8), coding.anchors(4)
    assert a8.shape == (8, 3) and a4.shape == (4, 3)
    torch.testing.assert_close(a8.norm(dim=1), torch.ones(8))
    assert set(map(tuple, (a8 * math.sqrt(3)).round().int().tolist())) == {
        (x, y, z) for x in (1, -1) for y in (1, -1) for z in (1, -1)
    }
    assert bool((a4[:, 0] > 0).all())


@pytest.mark.parametrize("num_anchors", [8, 4, 0])
def test_grn_encoding_decodes_back_exactly(num_anchors):
    g = torch.Generator().manual_seed(1)
    n = 1000
    r = torch.randn(n, 3, generator=g, dtype=torch.float64)
    theta = (torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    r, theta = coding.canonicalize(r / r.norm(dim=1, keepdim=True), theta)
    c = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.05
    s = torch.rand(n, generator=g, dtype=torch.float64)
    p_a = c + torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.02
    if num_anchors:
        dirs = coding.anchors(num_anchors).double()
        o = coding.assign_anchor(r, dirs)
        # o is the anchor of minimum angle, as eq. 3 says
        ang = torch.acos((r @ dirs.T).clamp(-1, 1))
        assert torch.equal(o, ang.argmin(1))
        anchor = dirs[o]
    else:
        anchor = None
    res = coding.encode_grn(c, r, theta, s, p_a, anchor, 0.08)
    c2, r2, t2, s2 = coding.decode_grn(res, p_a, anchor, 0.08)
    torch.testing.assert_close(c2, c)
    torch.testing.assert_close(r2, r)
    torch.testing.assert_close(torch.cos(t2 - theta), torch.ones(n, dtype=torch.float64))
    torch.testing.assert_close(s2, s)


def test_refine_encoding_decodes_back_exactly_and_handles_the_flip():
    g = torch.Generator().manual_seed(2)
    n = 1000
    r = torch.randn(n, 3, generator=g, dtype=torch.float64)
    theta = (torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    r, theta = coding.canonicalize(r / r.norm(dim=1, keepdim=True), theta)
    # proposals near the ground truth, half of them expressed with the opposite sign of r
    r2 = r + 0.05 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    t2 = theta + 0.1 * torch.randn(n, generator=g, dtype=torch.float64)
    flip = torch.arange(n) % 2 == 0
    r2 = torch.where(flip[:, None], -r2, r2)
    t2 = torch.where(flip, math.pi - t2, t2)
    c, c2 = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.1, torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.1
    s, s2 = torch.rand(n, generator=g, dtype=torch.float64), torch.rand(n, generator=g, dtype=torch.float64)
    res = coding.encode_refine(c, r, theta, s, c2, r2, t2, s2, 0.08)
    # aligned residuals stay small although half the proposals carry -r
    assert float(res[:, 3:6].norm(dim=1).max()) < 0.5
    c3, r3, t3, s3 = coding.decode_refine(res, c2, r2, t2, s2, 0.08)
    torch.testing.assert_close(c3, c)
    torch.testing.assert_close(r3, r)
    torch.testing.assert_close(torch.cos(t3 - theta), torch.ones(n, dtype=torch.float64))
    torch.testing.assert_close(s3, s)


# --------------------------------------------------------------------------- forward, losses, gradients


@pytest.mark.parametrize("B", [1, 2])
def test_shapes_and_dtypes_of_every_stage(B):
    cfg = tiny()
    model = RegNet(cfg)
    xyz, rgb, targets, _ = scene_batch(B, cfg.num_points)
    out = model(xyz, rgb, targets)
    K = cfg.num_centers_train
    assert out.confidence.shape == (B, cfg.num_points) and out.confidence.dtype == torch.float32
    assert out.center_idx.shape == (B, K) and out.center_idx.dtype == torch.int64
    assert out.anchor_logits.shape == (B, K, 8)
    assert out.residuals.shape == (B, K, 8, 8)
    assert out.stage2.center.shape == (B, K, 3) and out.stage2.r.shape == (B, K, 3) and out.stage2.theta.shape == (B, K)
    k2 = int(out.refine_mask.sum())
    assert k2 > 0
    assert out.refine_logits.shape == (k2, 2) and out.refine_residuals.shape == (k2, 8)
    assert out.refined.center.shape == (k2, 3)
    torch.testing.assert_close(out.stage2.r.norm(dim=-1), torch.ones(B, K))
    assert bool((out.stage2.r[..., 0] >= 0).all())
    for k, v in out.losses.items():
        assert torch.isfinite(v), k


def _grad_norms(model: RegNet, loss: torch.Tensor) -> dict[str, float]:
    model.zero_grad(set_to_none=True)
    loss.backward(retain_graph=True)
    parts = {"backbone": model.backbone, "score_head": model.score_head, "grn": model.grn, "rn": model.rn}
    return {
        k: sum(float(p.grad.abs().sum()) for p in m.parameters() if p.grad is not None) for k, m in parts.items()
    }


def test_each_loss_backpropagates_to_the_parameters_it_should():
    cfg = tiny()
    torch.manual_seed(0)
    model = RegNet(cfg)
    xyz, rgb, targets, _ = scene_batch(2, cfg.num_points)
    out = model(xyz, rgb, targets)
    g = _grad_norms(model, out.losses["score"])
    assert g["backbone"] > 0 and g["score_head"] > 0 and g["grn"] == 0 and g["rn"] == 0
    g = _grad_norms(model, out.losses["grn"])
    assert g["backbone"] > 0 and g["grn"] > 0 and g["score_head"] == 0 and g["rn"] == 0
    g = _grad_norms(model, out.losses["refine"])
    # the RN takes the stage-2 grasp detached and the pooled backbone features of
    # the region and closing area: L3 trains the RN and the backbone, not the GRN
    assert g["rn"] > 0 and g["backbone"] > 0 and g["grn"] == 0 and g["score_head"] == 0


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_table_iii_variant_runs_and_trains(variant):
    cfg = tiny(variant)
    model = RegNet(cfg)
    xyz, rgb, targets, _ = scene_batch(2, cfg.num_points)
    out = model(xyz, rgb if cfg.use_rgb else None, targets)
    assert torch.isfinite(out.losses["total"])
    out.losses["total"].backward()
    assert (model.rn is not None) == (variant in ("w_rn", "xyz_only"))
    assert (out.anchor_logits is not None) == (variant not in ("direct_region", "direct_single"))
    if variant == "xyz_only":
        assert model.backbone.sa[0].mlp[0].weight.shape[1] == 3


def test_paper_preset_layer_sizes():
    cfg = ModelConfig.preset("paper")
    model = RegNet(cfg)
    sa = model.backbone.sa
    assert [s.npoint for s in sa] == [5120, 1024, 256] and [s.radius for s in sa] == [0.02, 0.08, 0.32]
    assert [s.mlp[0].weight.shape[1] for s in sa] == [6, 259, 515]
    assert [fp.mlp[0].weight.shape[1] for fp in model.backbone.fp] == [1536, 1280, 515]
    assert model.backbone.fp[-1].mlp[-1].weight.shape[0] == 256
    assert cfg.region_radius == 0.04 and cfg.region_samples == 256 and cfg.num_anchors == 8
    assert model.grn.cls[-1].out_features == 8 and model.grn.reg[-1].out_features == 64


# --------------------------------------------------------------------------- overfitting a known scene


def test_small_model_overfits_a_known_scene_and_detects_its_grasps():
    torch.manual_seed(0)
    cfg = ModelConfig.preset(
        "small", num_points=2048,
        sa=(SAConfig(512, 0.03, 32, (32, 32, 64)), SAConfig(128, 0.08, 32, (64, 64, 128)),
            SAConfig(32, 0.25, 32, (128, 128, 256))),
        fp=((128, 128), (128, 64), (64, 64, 64)), score_mlp=(64, 32), score_dropout=0.0, region_samples=32,
        refine_min_points=4, refine_samples=16, refine_mlp=(64, 64), refine_hidden=(128, 64), grn_hidden=(128, 64, 64),
    )
    s = known_grasp_scene(2048, seed=0)
    t = SceneTargets.from_poses(s["confidence"], s["grasp_poses"], s["grasp_scores"], GripperConfig())
    x, c = torch.from_numpy(s["points"])[None], torch.from_numpy(s["colors"])[None]
    model = RegNet(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(400):
        out = model(x, c, [t], generator=gen)
        opt.zero_grad()
        out.losses["total"].backward()
        opt.step()
        losses.append(float(out.losses["total"].detach()))
    assert np.mean(losses[:5]) / np.mean(losses[-5:]) > 10.0
    gs = model.detect(s["points"], s["colors"], num_centers=64)
    assert len(gs) >= 16, model.last_stages
    d = np.linalg.norm(gs.closing_centers[:, None] - s["grasp_centers"][None], axis=-1)
    R_gt = s["grasp_poses"][:, :3, :3]
    ang = np.stack([rotation_distance(np.broadcast_to(R, R_gt.shape), R_gt) for R in gs.rotations])
    close = ((d < 0.01) & (ang < np.deg2rad(20))).any(axis=1)
    assert close.mean() >= 0.75, (close.mean(), np.median(d.min(1)))


# --------------------------------------------------------------------------- determinism, no_grad, bf16


def test_same_seed_same_output_and_detect_is_deterministic():
    cfg = tiny()
    xyz = tabletop_cloud(3000, 5, 3)
    rgb = np.random.default_rng(0).uniform(0, 1, (3000, 3)).astype(np.float32)
    outs = []
    for _ in range(2):
        torch.manual_seed(7)
        model = RegNet(cfg).eval()
        with torch.no_grad():
            out = model(torch.from_numpy(xyz[:2048])[None], torch.from_numpy(rgb[:2048])[None])
        outs.append(out)
    assert torch.equal(outs[0].confidence, outs[1].confidence)
    assert torch.equal(outs[0].residuals, outs[1].residuals)
    torch.manual_seed(7)
    model = RegNet(cfg).eval()
    a = model.detect(xyz, rgb, seed=3, score_threshold=0.0)
    b = model.detect(xyz, rgb, seed=3, score_threshold=0.0)
    assert np.array_equal(a.array, b.array)


def test_runs_under_no_grad_and_bf16_autocast():
    cfg = tiny()
    torch.manual_seed(0)
    model = RegNet(cfg).eval()
    xyz, rgb, _, _ = scene_batch(1, cfg.num_points)
    with torch.no_grad():
        ref = model(xyz, rgb)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model(xyz, rgb)
    assert low.confidence.dtype == torch.float32
    assert float((low.confidence - ref.confidence).abs().max()) < 0.1
    assert torch.isfinite(low.residuals).all()


def test_detect_rejects_bad_input():
    model = RegNet(tiny()).eval()
    with pytest.raises(ValueError, match="points must have shape"):
        model.detect(np.zeros((10, 2)), np.zeros((10, 2)))
    with pytest.raises(ValueError, match="points is empty"):
        model.detect(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="NaN"):
        model.detect(np.full((10, 3), np.nan), np.zeros((10, 3)))
    with pytest.raises(ValueError, match="colors are required"):
        model.detect(np.zeros((10, 3)))
    with pytest.raises(ValueError, match=r"colors must be finite and in \[0, 1\]"):
        model.detect(np.zeros((10, 3)), np.full((10, 3), 7.0))


# --------------------------------------------------------------------------- checkpoints


def test_checkpoint_round_trip_and_errors(tmp_path):
    cfg = tiny("wo_rn")
    torch.manual_seed(0)
    model = RegNet(cfg, GripperConfig(width=0.07)).eval()
    path = save_checkpoint(tmp_path / "m.pt", model, meta={"epochs": 3})
    loaded, meta = load_checkpoint(path)
    assert meta == {"epochs": 3}
    assert loaded.config == cfg and loaded.gripper == GripperConfig(width=0.07)
    for (k, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k
    # weights_only loading: the file holds no pickled classes
    torch.load(path, weights_only=True)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="not a readable regnet checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="different ModelConfig"):
        load_checkpoint(path, expect_config=tiny("w_rn"))
    blob = torch.load(path, weights_only=True)
    blob["model_config"] = tiny("w_rn").to_json()  # weights of another variant
    torch.save(blob, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="do not match"):
        load_checkpoint(tmp_path / "mismatch.pt")


def test_model_config_round_trip_and_validation():
    for name in ("paper", "small"):
        for v in VARIANTS:
            cfg = ModelConfig.preset(name, variant=v)
            assert ModelConfig.from_json(cfg.to_json()) == cfg
            assert cfg.variant == v
    with pytest.raises(ValueError, match="unknown preset"):
        ModelConfig.preset("huge")
    with pytest.raises(ValueError, match="unknown variant"):
        ModelConfig.preset("small", variant="nope")
    with pytest.raises(ValueError, match="num_anchors"):
        ModelConfig(num_anchors=5)
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        ModelConfig.from_dict({"bogus": 1})


def test_balanced_refine_ce_weighs_both_classes_equally():
    import torch.nn.functional as F

    logits = torch.randn(10, 2, generator=torch.Generator().manual_seed(0))
    y = torch.zeros(10, dtype=torch.bool)
    y[3] = True
    w = torch.tensor([0.5 / 9, 0.5 / 1])
    got = F.cross_entropy(logits, y.long(), weight=w, reduction="sum")
    ce = F.cross_entropy(logits, y.long(), reduction="none")
    torch.testing.assert_close(got, 0.5 * ce[y].mean() + 0.5 * ce[~y].mean())
