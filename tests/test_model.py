"""The REGNet network: shapes, losses and gradients, codings, overfitting, determinism, checkpoints."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from regnet import GripperConfig, ModelConfig, RegNet, SceneTargets, load_checkpoint, save_checkpoint
from regnet.core.inputs import CheckpointError
from regnet.geometry import frames, rotation_distance
from regnet.model import SAConfig, coding
from regnet.model.config import VARIANTS
from regnet.io.synthetic import known_grasp_scene, tabletop_cloud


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
    # the other twins: same names, same results
    y = r / np.linalg.norm(r, axis=1, keepdims=True)
    for a, b in zip(coding.horizontal_basis(torch.from_numpy(y)), frames.horizontal_basis(y)):
        np.testing.assert_allclose(a.numpy(), b, atol=1e-10)
    assert bool(coding.horizontal_basis(torch.from_numpy(y))[2][:3].all())  # the vertical axes are degenerate
    np.testing.assert_allclose(coding.wrap_angle(torch.from_numpy(3 * theta)).numpy(), frames.wrap_angle(3 * theta),
                               atol=1e-12)
    rc, tc = coding.canonicalize_r_theta(torch.from_numpy(r), torch.from_numpy(theta))
    rn, tn = frames.canonicalize_r_theta(r, theta)
    np.testing.assert_allclose(rc.numpy(), rn, atol=1e-12)
    np.testing.assert_allclose(np.cos(tc.numpy() - tn), 1.0, atol=1e-12)
    g = GripperConfig(depth=0.05)
    o = rng.normal(size=(2000, 3))
    c_t = coding.closing_center_from_origin(torch.from_numpy(o), R_t, g)
    np.testing.assert_allclose(c_t.numpy(), frames.closing_center_from_origin(o, R_np, g), atol=1e-10)
    np.testing.assert_allclose(coding.origin_from_closing_center(c_t, R_t, g).numpy(), o, atol=1e-12)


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
    r, theta = coding.canonicalize_r_theta(r / r.norm(dim=1, keepdim=True), theta)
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
    r, theta = coding.canonicalize_r_theta(r / r.norm(dim=1, keepdim=True), theta)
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
    assert out.stage2.closing_centers.shape == (B, K, 3) and out.stage2.r.shape == (B, K, 3) and out.stage2.theta.shape == (B, K)
    k2 = int(out.refine_mask.sum())
    assert k2 > 0
    assert out.refine_logits.shape == (k2, 2) and out.refine_residuals.shape == (k2, 8)
    assert out.refined.closing_centers.shape == (k2, 3)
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
    switch = {"use_rgb": True, "use_anchors": True, "use_refine": True, "region_features": True}
    switch.update(VARIANTS[variant].switches)  # the registry's switches are what the network builds
    assert (model.rn is not None) == switch["use_refine"]
    assert (out.anchor_logits is not None) == switch["use_anchors"]
    assert model.backbone.sa[0].mlp[0].weight.shape[1] == (6 if switch["use_rgb"] else 3)
    assert cfg.region_features == switch["region_features"] and cfg.variant == variant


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


@pytest.mark.slow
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
    gs, stages = model.detect_with_stages(s["points"], s["colors"], num_centers=64)
    assert len(gs) >= 16, stages
    assert stages["kept"] == len(gs) and stages["input_points"] == 2048 and not hasattr(model, "last_stages")
    d = np.linalg.norm(gs.closing_centers[:, None] - s["grasp_closing_centers"][None], axis=-1)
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
    assert list(VARIANTS) == ["w_rn", "wo_rn", "direct_region", "direct_single", "xyz_only"]
    assert ModelConfig.preset("small", "xyz_only", use_refine=False).variant == "custom"  # no registry entry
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


# --------------------------------------------------------------------------- ground-truth assignment


def _two_grasp_targets():
    """Two ground-truth grasps 1 cm and 2 cm from a centre at the origin, with different closing axes."""
    r = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return SceneTargets(
        confidence=torch.ones(4), closing_centers=torch.tensor([[0.01, 0.0, 0.0], [0.0, 0.02, 0.0]]), r=r,
        theta=torch.tensor([0.3, -1.2]), scores=torch.tensor([0.9, 0.4]),
    )


@pytest.mark.parametrize("use_anchors", [True, False])
def test_min_loss_assignment_picks_the_grasp_the_prediction_is_closest_to(use_anchors):
    from regnet.model.targets import match_centers, match_min_loss

    t = _two_grasp_targets()
    p_a = torch.zeros(1, 1, 3)
    dirs = coding.anchors(8) if use_anchors else None
    M = 8 if use_anchors else 1
    S = 0.08
    lambdas = (0.2, 10.0, 5.0, 1.0)

    def prediction_of(j: int):
        """GRN output that is exactly ground truth j under its own anchor."""
        res = torch.zeros(1, 1, M, 8)
        a = int(coding.assign_anchor(t.r[j], dirs)) if use_anchors else 0
        res[0, 0, a] = coding.encode_grn(t.closing_centers[j], t.r[j], t.theta[j], t.scores[j], p_a[0, 0],
                                         dirs[a] if use_anchors else None, S)
        logits = torch.zeros(1, 1, M)
        return logits, res

    # nearest-centre assignment ignores the prediction: always the 1 cm grasp
    assert torch.equal(match_centers(p_a, [t], 0.04).r[0, 0], t.r[0])
    for j in (0, 1):
        m = match_min_loss(p_a, *prediction_of(j), [t], 0.04, dirs, S, lambdas)
        assert bool(m.valid[0, 0])
        torch.testing.assert_close(m.r[0, 0], t.r[j])
        torch.testing.assert_close(m.closing_centers[0, 0], t.closing_centers[j])
        assert float(m.score[0, 0]) == pytest.approx(float(t.scores[j]))
    # outside the radius nothing matches, whatever the prediction
    m = match_min_loss(p_a, *prediction_of(1), [t], 0.015, dirs, S, lambdas)
    torch.testing.assert_close(m.r[0, 0], t.r[0])  # the 2 cm grasp is out of reach
    assert not bool(match_min_loss(p_a, *prediction_of(0), [t], 0.005, dirs, S, lambdas).valid[0, 0])


def test_min_loss_assignment_equals_brute_force_loss_minimum():
    """The chosen grasp minimises the eq. 4 loss computed one candidate at a time by the model itself."""
    from regnet.model.targets import match_min_loss

    g = torch.Generator().manual_seed(3)
    G, K = 30, 6
    r = torch.nn.functional.normalize(torch.randn(G, 3, generator=g), dim=-1)
    r, th = coding.canonicalize_r_theta(r, (torch.rand(G, generator=g) * 2 - 1) * math.pi)
    t = SceneTargets(torch.ones(8), torch.rand(G, 3, generator=g) * 0.06, r, th, torch.rand(G, generator=g))
    p_a = torch.rand(1, K, 3, generator=g) * 0.06
    res = torch.randn(1, K, 8, 8, generator=g) * 0.5
    logits = torch.randn(1, K, 8, generator=g)
    model = RegNet(tiny())
    cfg = model.config
    m = match_min_loss(p_a, logits, res, [t], cfg.match_radius, model.anchor_dirs, cfg.center_scale,
                       (cfg.lambda_cls, cfg.lambda_center, cfg.lambda_r, cfg.lambda_theta))
    for k in range(K):
        d = (t.closing_centers - p_a[0, k]).norm(dim=-1)
        best, arg = math.inf, None
        for j in torch.nonzero(d <= cfg.match_radius).squeeze(1).tolist():
            one = SceneTargets(t.confidence, t.closing_centers[j : j + 1], t.r[j : j + 1], t.theta[j : j + 1], t.scores[j : j + 1])
            mm = match_centers_all(p_a[:, k : k + 1], one)
            loss = model._grn_loss(logits[:, k : k + 1], res[:, k : k + 1], p_a[:, k : k + 1], mm)
            # the choice leaves the score term out
            v = float(loss["grn"]) - cfg.lambda_score * float(loss["grn_score"])
            if v < best:
                best, arg = v, j
        assert bool(m.valid[0, k]) == (arg is not None)
        if arg is not None:
            torch.testing.assert_close(m.closing_centers[0, k], t.closing_centers[arg])


def match_centers_all(p_a, t):
    from regnet.model.targets import match_centers

    return match_centers(p_a, [t], 1.0)


def test_refine_labels_against_the_whole_ground_truth_set():
    from regnet.model.targets import match_refine

    t = _two_grasp_targets()
    cfg = ModelConfig.preset("small")
    thr = (cfg.refine_angle_threshold, cfg.refine_theta_threshold, cfg.refine_center_threshold)
    # proposal 0: grasp 1 exactly; 1: grasp 0 moved 1 cm and turned 10 deg about z; 2: far away;
    # 3: at grasp 0's centre with grasp 1's axis (close in centre, wrong in orientation to 0, > 2.5 cm from 1)
    a = math.radians(10)
    r_turned = torch.tensor([math.cos(a), math.sin(a), 0.0])
    cc = t.closing_centers
    c2 = torch.stack([cc[1], cc[0] + torch.tensor([0.0, 0.0, 0.01]), torch.tensor([0.5, 0.5, 0.5]),
                      cc[0] + torch.tensor([0.0, -0.02, 0.0])])
    r2 = torch.stack([t.r[1], r_turned, t.r[0], t.r[1]])
    t2 = torch.stack([t.theta[1], t.theta[0], t.theta[0], t.theta[1]])
    y, m = match_refine(c2, r2, t2, torch.zeros(4, dtype=torch.int64), [t], *thr)
    assert y.tolist() == [True, True, False, False]
    torch.testing.assert_close(m.closing_centers[:2], torch.stack([cc[1], cc[0]]))
    # the same proposals in cloud 1 of a batch whose cloud 1 has no grasps: all negative
    empty = SceneTargets(torch.ones(4), torch.zeros(0, 3), torch.zeros(0, 3), torch.zeros(0), torch.zeros(0))
    y, _ = match_refine(c2, r2, t2, torch.ones(4, dtype=torch.int64), [t, empty], *thr)
    assert not y.any()
    # a flipped closing axis with pi - theta is the same grasp
    y, _ = match_refine(c2[:1], -r2[:1], math.pi - t2[:1], torch.zeros(1, dtype=torch.int64), [t], *thr)
    assert bool(y[0])


def test_config_rejects_unknown_target_assignment():
    with pytest.raises(ValueError, match="target_assignment"):
        ModelConfig.preset("small", target_assignment="random")


def test_scene_free_label_is_the_scene_check_of_the_evaluation():
    from regnet.model.targets import scene_free

    g = GripperConfig()
    # a 4 cm cube of points centred 10 cm above the table
    u = torch.linspace(-0.02, 0.02, 9)
    cube = torch.cartesian_prod(u, u, u) + torch.tensor([0.0, 0.0, 0.1])
    a, y = torch.tensor([0.0, 0.0, -1.0]), torch.tensor([1.0, 0.0, 0.0])
    R = torch.stack([a, y, torch.linalg.cross(a, y)], dim=-1)
    r, th = coding.r_theta_from_rotation(R)
    c2 = torch.tensor([[0.0, 0.0, 0.1],     # top-down around the cube: free
                       [0.03, 0.0, 0.1],    # moved 3 cm along the closing axis: a finger inside the cube
                       [0.0, 0.3, 0.02]])   # away from the cube, fingertips 1.5 cm below the table
    rr, tt = r.expand(3, 3), th.expand(3)
    t = SceneTargets(torch.ones(1), torch.zeros(0, 3), torch.zeros(0, 3), torch.zeros(0), torch.zeros(0), cube)
    free = scene_free(c2, rr, tt, torch.zeros(3, dtype=torch.int64), [t], g)
    assert free.tolist() == [True, False, False]
    # the evaluation agrees on the first two, seen from above where only the +x half of the top is visible
    from regnet.eval.protocol import evaluate_grasps
    from regnet.geometry.grasp_set import GraspSet

    Rn = R.numpy().astype(np.float64)
    poses = np.stack([np.eye(4)] * 2)
    poses[:, :3, :3] = Rn
    poses[:, :3, 3] = c2[:2].numpy() - Rn[:, 0] * g.depth / 2
    pts = cube.numpy()
    tally = evaluate_grasps(GraspSet.from_poses(poses, gripper=g), pts[(pts[:, 2] > 0.115) & (pts[:, 0] > 0)], pts, np.zeros_like(pts), g,
                            min_closing_points=1)
    assert (tally.view_valid, tally.scene_valid) == (2, 1)
    # no scene cloud: only the table rule applies
    t0 = SceneTargets(torch.ones(1), torch.zeros(0, 3), torch.zeros(0, 3), torch.zeros(0), torch.zeros(0))
    assert scene_free(c2, rr, tt, torch.zeros(3, dtype=torch.int64), [t0], g).tolist() == [True, True, False]


def test_wider_refine_crop_keeps_the_closing_count_and_adds_the_finger_surroundings():
    xyz, rgb, targets, _ = scene_batch(1, 2048)
    narrow = RegNet(tiny(refine_samples=64)).eval()
    wide = RegNet(tiny(refine_samples=64, refine_crop_margin=0.02)).eval()
    g = wide.gripper
    stage = gt_stage(targets[0], xyz.shape[0])
    l0, i0, c0, _ = narrow.crop(xyz, stage)
    l1, i1, c1, _ = wide.crop(xyz, stage)
    assert torch.equal(c0, c1)  # the >refine_min_points rule still counts the closing area
    lo = torch.tensor([-g.depth / 2 - 0.02, -g.width / 2 - g.finger_thickness - 0.02, -g.height / 2 - 0.02])
    hi = -lo
    inside = (l1 > lo - 1e-6).all(-1) & (l1 < hi + 1e-6).all(-1)
    assert bool(inside.all())
    in_closing = (l1.abs() <= torch.tensor([g.depth / 2, g.width / 2, g.height / 2]) + 1e-6).all(-1)
    assert int((~in_closing).sum()) > 0  # it sees past the closing area
    with pytest.raises(ValueError, match="refine_crop_margin"):
        tiny(refine_crop_margin=-0.01)


@pytest.mark.parametrize("margin", [0.0, 0.01, 0.02])
def test_the_network_crops_the_boxes_of_its_gripper(margin):
    """The RN's crop and the closing-area count use GripperConfig.refine_box (one definition)."""
    g = GripperConfig(width=0.07, depth=0.05, finger_thickness=0.012, height=0.02)
    model = RegNet(tiny(refine_crop_margin=margin), g)
    f32 = lambda a: torch.from_numpy(a.astype(np.float32))  # noqa: E731
    for lo, hi, box in ((model.closing_lo, model.closing_hi, g.refine_box()),
                        (model.crop_lo, model.crop_hi, g.refine_box(margin))):
        assert torch.equal(lo, f32(box[0])) and torch.equal(hi, f32(box[1]))
    # the closing box about the closing centre is the grasp frame's closing box moved by depth / 2
    np.testing.assert_allclose(g.refine_box()[0] + [g.closing_center_offset, 0, 0], g.boxes()["closing"][0])


def gt_stage(t: SceneTargets, B: int):
    """The ground-truth grasps of one scene as a stage-2 proposal set ``(B, K)``."""
    from regnet.model.network import Stage

    k = min(16, t.closing_centers.shape[0])
    c = t.closing_centers[:k].float()[None].expand(B, -1, -1)
    r = t.r[:k].float()[None].expand(B, -1, -1)
    th = t.theta[:k].float()[None].expand(B, -1)
    return Stage(c, r, th, torch.ones(B, k))


# --------------------------------------------------------------------------- ranking of the refined grasps


def test_refined_grasps_are_kept_and_ordered_by_the_configured_rank():
    from regnet.model.network import rank_refined

    score = torch.tensor([0.9, 0.7, 0.6, 0.2])
    p1 = torch.tensor([0.4, 0.55, 0.9, 0.8])
    logits = torch.stack([torch.zeros(4), torch.log(p1 / (1 - p1))], dim=1)  # softmax(logits)[:, 1] = p1
    key, keep = rank_refined(score, logits, "score", 0.5)  # the paper's: s > 0.5 and the y-class 1
    assert torch.equal(key, score) and keep.tolist() == [False, True, True, False]
    key, keep = rank_refined(score, logits, "y_probability", 0.5)
    torch.testing.assert_close(key, p1)
    assert keep.tolist() == [False, True, True, True] and key.argmax() == 2
    key, keep = rank_refined(score, logits, "score_x_y_probability", 0.5)
    torch.testing.assert_close(key, score * p1)
    assert keep.tolist() == [False, True, True, True]
    with pytest.raises(ValueError, match="refine_rank"):
        tiny(refine_rank="loudest")


@pytest.mark.parametrize("target", ["ground_truth", "scene_quality"])
def test_scene_quality_score_target_reaches_every_refined_proposal(target):
    """One proposal on a ground-truth grasp (y = 1, quality 0.8), one far from it (y = 0, quality 0)."""
    model = RegNet(tiny(refine_score_target=target, target_assignment="min_loss"))
    gt = SceneTargets(confidence=torch.ones(4), closing_centers=torch.tensor([[0.0, 0.0, 0.2]]),
                      r=torch.tensor([[1.0, 0.0, 0.0]]), theta=torch.tensor([0.3]), scores=torch.tensor([0.8]))
    c2 = torch.tensor([[0.0, 0.0, 0.2], [0.3, 0.0, 0.2]])
    r2 = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    t2, s2 = torch.tensor([0.3, 0.3]), torch.tensor([0.5, 0.5])
    res = torch.zeros(2, 8)
    res[:, 7] = torch.tensor([0.3, 0.1])  # the near proposal's refined score is exactly its quality 0.8
    res.requires_grad_(True)
    losses = model._rn_loss(torch.zeros(2, 2), res, (c2, r2, t2, s2), None, torch.ones(2, dtype=torch.bool), [gt], 2)
    assert float(losses["refine_pos_frac"]) == 0.5
    losses["refine"].backward()
    g = res.grad[:, 7]
    assert float(g[0]) == 0.0  # on target either way
    if target == "ground_truth":  # the far proposal's score is never trained
        assert "refine_score" not in losses and float(g[1]) == 0.0
    else:  # pulled down towards 0: its refined score 0.6 must drop by 0.6
        torch.testing.assert_close(losses["refine_score"], torch.tensor(0.5 * 0.6 ** 2 / 2))
        assert float(g[1]) > 0.0


def test_fused_training_max_is_the_same_function_with_the_same_gradients(monkeypatch):
    """The backbone in training mode with the neighbour max before BN's affine map and ReLU, or after them."""
    from regnet.model import backbone

    torch.manual_seed(0)  # the network's initial weights (unseeded, they depended on the tests run before)
    cfg = tiny(use_rgb=True)
    xyz, rgb, _, _ = scene_batch(2, cfg.num_points)
    base = backbone.PointNet2(cfg).train()
    with torch.no_grad():  # BN scales of both signs: the min branch must be taken where the scale is negative
        for m in base.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.weight.copy_(torch.linspace(-1.0, 1.5, m.weight.numel()))
                m.bias.copy_(torch.linspace(-0.2, 0.3, m.bias.numel()))

    def run(fused: bool, threads: int):
        monkeypatch.setattr(backbone, "FUSED_TRAINING_MAX", fused)
        old = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            net = copy.deepcopy(base)
            out = net(xyz, rgb)
            (out * torch.linspace(-1, 1, out.shape[-1])).sum().backward()
        finally:
            torch.set_num_threads(old)
        return (out.detach(), {k: p.grad.clone() for k, p in net.named_parameters()},
                {k: b.clone() for k, b in net.named_buffers()})

    threads = torch.get_num_threads()
    (o0, g0, b0), (o1, g1, b1) = run(False, threads), run(True, threads)
    _, g_other, _ = run(False, 1 if threads > 1 else 2)  # the same path, its sums in another order
    torch.testing.assert_close(o1, o0, rtol=1e-3, atol=1e-4)  # float32: BN statistics summed in another order
    # The gradients through five BN layers in training mode are ill-conditioned in float32 (their statistics'
    # gradients cancel): the unfused path alone moves by up to 5% of a gradient's largest entry between 1 and 2
    # threads. The fused path must stay within three times that spread of the unfused one (plus 0.2%); a wrong
    # max / min branch moves a gradient by its own size.
    for k in g0:
        spread = float((g_other[k] - g0[k]).abs().max())
        assert float((g1[k] - g0[k]).abs().max()) <= 3 * spread + 2e-3 * float(g0[k].abs().max()) + 1e-6, k
    for k in b0:
        torch.testing.assert_close(b1[k], b0[k], rtol=1e-5, atol=1e-6, msg=k)


@pytest.mark.parametrize("momentum", [0.1, None])
def test_train_max_equals_bn_relu_max_in_float64(momentum):
    from regnet.model.backbone import Dense

    g = torch.Generator().manual_seed(0)
    layer = Dense(5, 6).double().train()
    layer.bn.momentum = momentum
    with torch.no_grad():
        # both signs (a zero scale would tie every slot: amax then splits its gradient among the ties)
        layer.bn.weight.copy_(torch.tensor([1.0, -0.5, 2.0, -1.5, 0.3, 0.7]))
        layer.bn.bias.copy_(torch.linspace(-0.5, 0.5, 6))
    x = torch.randn(2, 7, 9, 5, generator=g, dtype=torch.float64)
    ref, fused = copy.deepcopy(layer), copy.deepcopy(layer)
    want = ref(x).amax(dim=2)
    got = fused.train_max(torch.nn.functional.linear(x, fused.weight), 2)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    w = torch.randn(want.shape, generator=g, dtype=torch.float64)
    (want * w).sum().backward()
    (got * w).sum().backward()
    for (k, a), b in zip(ref.named_parameters(), fused.parameters()):
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-10, atol=1e-12, msg=k)
    for (k, a), b in zip(ref.bn.named_buffers(), fused.bn.buffers()):
        torch.testing.assert_close(b, a, rtol=1e-12, atol=1e-12, msg=k)


@pytest.mark.parametrize("use_rgb", [False, True])
@pytest.mark.parametrize("chunk", [48, 4096])
def test_inference_in_cached_blocks_equals_the_whole_tensor_path(monkeypatch, use_rgb, chunk):
    """Eval without autograd runs the set abstractions, the feature propagation's MLPs, the region pooling
    and the RN's point MLP in blocks of CHUNK_ROWS rows (backbone.grouped_mlp_max); with autograd on, the
    same model runs the whole-tensor path. Both compute the same function; a block size of 48 rows does not
    divide the groups of any layer, so blocks also end mid-item."""
    from regnet.model import backbone

    monkeypatch.setattr(backbone, "CHUNK_ROWS", chunk)
    cfg = tiny(use_rgb=use_rgb, refine_samples=32)
    torch.manual_seed(0)
    model = RegNet(cfg)
    for m in model.modules():  # BN statistics far from the identity, some scales negative: the fold matters
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(-1.5, 1.5)
    model.eval()
    xyz = torch.from_numpy(np.stack([tabletop_cloud(2048, seed=s) for s in (1, 2)])).float()
    rgb = torch.rand(2, 2048, 3, generator=torch.Generator().manual_seed(0)) if use_rgb else None
    with torch.no_grad():
        fast = model(xyz, rgb, generator=torch.Generator().manual_seed(3))
    with torch.enable_grad():
        ref = model(xyz, rgb, generator=torch.Generator().manual_seed(3))
    assert fast.refine_logits is not None and len(fast.refine_logits) > 4
    for a, b in [(fast.confidence, ref.confidence), (fast.residuals, ref.residuals),
                 (fast.refine_logits, ref.refine_logits), (fast.refine_residuals, ref.refine_residuals)]:
        b = b.detach()
        assert b.abs().max() > 0
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * float(b.abs().max()))
    assert torch.equal(fast.center_idx, ref.center_idx)
    # the region pooling on its own, with features of unit scale (an untrained backbone's are tiny)
    feats = torch.randn(2, 2048, 24, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        fast = model.region_features(xyz, feats, ref.p_a.detach(), ref.center_idx)
    with torch.enable_grad():
        want = model.region_features(xyz, feats, ref.p_a.detach(), ref.center_idx)
    assert torch.equal(fast, want)
