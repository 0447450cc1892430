"""Grippers: the presets of real hands, the hand's body, detection re-checked with another hand, the MuJoCo hand."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from conftest import assert_exit_2, grasp

from regnet import ModelConfig, RegNet, save_checkpoint
from regnet.core.defaults import DEFAULT_WEIGHTS, default_weights
from regnet.core.inputs import InputError
from regnet.geometry import GraspSet, GripperConfig
from regnet.geometry.gripper import BODY_BOXES, HAND_BOXES
from regnet.geometry.presets import (GRIPPER_PRESETS, describe, gripper_from_spec, gripper_name,
                                     weights_gripper_problem)
from regnet.geometry.rules import hand_above_table, hand_free, view_valid

G = GripperConfig()
PANDA = GRIPPER_PRESETS["panda"].config


def test_every_preset_is_valid_and_says_where_its_numbers_come_from():
    assert GRIPPER_PRESETS["regnet"].config == G and gripper_name(G) == "regnet"
    for name, p in GRIPPER_PRESETS.items():
        g = p.config
        assert g.grasp_problem() is None and gripper_name(g) == name and p.title
        assert GripperConfig.from_dict(g.to_dict()) == g  # round-trips through JSON
        differs = {k for k, v in g.to_dict().items() if v != G.to_dict()[k]}
        assert differs <= set(p.sources), (name, differs - set(p.sources))  # every non-default number has a source
    # the makers' datasheet figures, as the issue states them
    assert (PANDA.width, PANDA.grip_force) == (0.08, 70.0)
    assert GRIPPER_PRESETS["robotiq-2f85"].config.width == 0.085
    assert GRIPPER_PRESETS["robotiq-2f140"].config.width == 0.14
    for name in ("panda", "robotiq-2f85", "robotiq-2f140", "regnet-wrist"):  # a hand on a wrist has a body
        assert GRIPPER_PRESETS[name].config.hand_parts == HAND_BOXES + BODY_BOXES


def test_a_checkpoint_written_before_the_body_and_the_force_loads_as_regnets_hand():
    old = {"width": 0.08, "depth": 0.06, "finger_thickness": 0.01, "height": 0.01, "palm_depth": 0.06}
    g = GripperConfig.from_dict(old)
    assert g == G and g.hand_parts == HAND_BOXES and g.grip_force == 20.0
    assert set(g.boxes()) == {"palm", "left_finger", "right_finger", "closing"}  # no body: the same boxes as before


@pytest.mark.parametrize("fields, words", [
    ({"housing_depth": 0.05}, "housing_depth and housing_width, housing_height must all be positive"),
    ({"wrist_length": 0.1, "wrist_radius": 0.0}, "wrist_length and wrist_radius"),
    ({"grip_force": 0.0}, "grip_force must be a positive finite force in newtons"),
    ({"grip_force": 20_000.0}, "larger than 10000 newtons"),
    ({"housing_width": -0.1}, "housing_width must be a finite length >= 0"),
    ({"width": 80.0}, "metres, not millimetres"),
])
def test_bad_body_or_force_values_are_refused_by_name(fields, words):
    with pytest.raises(ValueError, match=words):
        GripperConfig(**fields)


def test_a_gripper_is_named_by_preset_or_json_file_on_top_of_a_preset(tmp_path):
    assert gripper_from_spec("panda") == PANDA
    f = tmp_path / "mine.json"
    f.write_text(json.dumps({"preset": "panda", "grip_force": 40}))
    mine = gripper_from_spec(str(f))
    assert mine.grip_force == 40.0 and mine.width == PANDA.width and mine.housing_width == PANDA.housing_width
    f.write_text(json.dumps(describe(PANDA)))  # an output's own gripper JSON names it back
    assert gripper_from_spec(str(f)) == PANDA
    for text, words in (({"preset": "ufo"}, "preset 'ufo' is not one of"), ({"width": "wide"}, "width must be a real"),
                        ({"widht": 0.08}, "unknown GripperConfig key"), ([1, 2], "a JSON object"),
                        ({"width": 0.001}, "can hold nothing")):
        f.write_text(json.dumps(text))
        with pytest.raises(InputError, match=f"--gripper {f}: .*{words}"):
            gripper_from_spec(str(f))
    with pytest.raises(InputError, match="--gripper pandas: not a preset"):
        gripper_from_spec("pandas")


def _box_cloud(size=(0.06, 0.03, 0.05), spacing=0.003) -> np.ndarray:
    """Points on the surface of a box standing on the table (z up), centred over the origin."""
    axes = [np.arange(-s / 2, s / 2 + 1e-9, spacing) for s in size]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    half = np.asarray(size) / 2
    on = np.any(np.isclose(np.abs(g), half, atol=1e-9), axis=1)
    return g[on] + [0.0, 0.0, size[2] / 2]


def test_a_grasp_that_fits_the_default_hand_is_refused_for_a_narrower_one():
    pts = _box_cloud((0.06, 0.03, 0.05))  # 6 cm across the closing axis
    T = grasp([0, 0, -1], [1, 0, 0], [0.0, 0.0, 0.05 - 0.02 + G.depth])  # top-down, closing along x, 2 cm deep
    g = GraspSet.from_poses(T[None], gripper=G)
    assert view_valid(pts, g, G, table_z=0.0)[0]  # 8 cm opening: the box fits between the fingers
    narrow = GripperConfig(width=0.05)
    assert not hand_free(pts, g.for_gripper(narrow), narrow)[0]  # 5 cm: the fingers are inside the box
    assert not view_valid(pts, g.for_gripper(narrow), narrow, table_z=0.0)[0]


def test_the_body_behind_the_palm_keeps_the_hand_off_the_table_and_out_of_the_cloud():
    # the hand flat on the table, approaching sideways 6 mm above it: REGNet's 1 cm slab fits, a real hand's
    # housing (6 cm tall) reaches into the table
    T = grasp([1, 0, 0], [0, 1, 0], [-0.03, 0.0, 0.006])
    for name, above in (("regnet", True), ("regnet-wrist", False), ("panda", False), ("robotiq-2f85", False)):
        hand = GRIPPER_PRESETS[name].config
        assert hand_above_table(GraspSet.from_poses(T[None], gripper=hand), hand)[0] == above, name
    # a point behind the palm, in the housing only: the body collides with it, REGNet's hand does not
    hand = GRIPPER_PRESETS["regnet-wrist"].config
    lo, hi = hand.boxes()["housing"]
    behind = T[:3, :3] @ (0.5 * (lo + hi)) + T[:3, 3]
    for h, free in ((G, True), (hand, False)):
        assert hand_free(behind[None], GraspSet.from_poses(T[None], gripper=h), h)[0] == free


def test_for_gripper_keeps_the_closing_centres_and_takes_the_hands_size():
    T = grasp([0, 0, -1], [1, 0, 0], [0.0, 0.0, 0.1])
    g = GraspSet.from_poses(np.stack([T, T]), scores=[0.9, 0.4], gripper=G)
    p = g.for_gripper(PANDA)
    assert p.gripper == PANDA and np.allclose(p.widths, PANDA.width) and np.allclose(p.depths, PANDA.depth)
    np.testing.assert_allclose(p.closing_centers, g.closing_centers, atol=1e-12)
    np.testing.assert_allclose(p.rotations, g.rotations)
    np.testing.assert_array_equal(p.scores, g.scores)
    assert g.for_gripper(G) is g


def test_weights_refuse_a_hand_too_different_unless_asked():
    assert weights_gripper_problem(G, PANDA) is None
    assert weights_gripper_problem(G, GRIPPER_PRESETS["robotiq-2f85"].config) is None
    assert "opening 14.0 cm is too far from the 8.0 cm" in weights_gripper_problem(G, GRIPPER_PRESETS["robotiq-2f140"].config)
    assert "finger length" in weights_gripper_problem(G, GripperConfig(depth=0.02))


def test_the_detector_checks_every_grasp_with_the_users_hand_and_says_which_hands(tmp_path):
    from test_infer import camera_cloud

    from regnet.pipeline.detector import GraspDetector

    torch.manual_seed(0)
    model = RegNet(ModelConfig.preset("small", num_points=2048)).eval()
    pc, _, T_wc = camera_cloud()
    with pytest.raises(InputError, match="opening 14.0 cm is too far"):
        GraspDetector(model, gripper=GRIPPER_PRESETS["robotiq-2f140"].config)
    assert GraspDetector(model, gripper=GRIPPER_PRESETS["robotiq-2f140"].config, any_gripper=True).gripper.width == 0.14
    # the default weights' proposals checked with the Panda hand (the hold model, fitted for the default hand, is
    # not used with it, and the output says so)
    base = GraspDetector.from_pretrained(hold=False)(pc, T_world_input=T_wc)
    res = GraspDetector.from_pretrained(DEFAULT_WEIGHTS, gripper=PANDA)(pc, T_world_input=T_wc)
    assert res.stages["gripper"] == {"checked": describe(PANDA), "weights": describe(G)}
    assert base.stages["gripper"]["checked"]["preset"] == "regnet" and "another gripper" in res.stages["hold"]
    assert res.grasps.gripper == PANDA and np.allclose(res.grasps.widths, PANDA.width)
    assert res.stages["objects_with_grasps"] == base.stages["objects_with_grasps"] == res.stages["objects"] == 3
    world = res.grasps.transform(res.T_world_input)
    cloud = pc @ T_wc[:3, :3].T + T_wc[:3, 3]
    table = cloud[:, 2] < 0.004  # the support plane's band: the hand is judged against the plane there
    assert hand_free(cloud[~table], world, PANDA).all() and hand_above_table(world, PANDA, margin=1e-6).all()
    # some of the slab hand's grasps are refused for the Panda's body: the check is the user's hand's
    slab = base.grasps.transform(base.T_world_input)
    as_panda = slab.for_gripper(PANDA)
    assert not (hand_free(cloud[~table], as_panda, PANDA) & hand_above_table(as_panda, PANDA, margin=1e-6)).all()


def test_the_panda_gets_its_own_shipped_weights_and_any_other_hand_the_default_ones():
    from regnet.model.checkpoint import load_checkpoint
    from regnet.pipeline.detector import GraspDetector

    path = default_weights("panda")
    assert path != DEFAULT_WEIGHTS and path.parent == DEFAULT_WEIGHTS.parent and path.exists()
    assert load_checkpoint(path)[0].gripper == PANDA  # trained for exactly the preset's hand
    assert default_weights(None) == default_weights("regnet") == default_weights("robotiq-2f85") == DEFAULT_WEIGHTS
    det = GraspDetector.from_pretrained(gripper=PANDA)
    assert det.weights_path == path and det.model.gripper == PANDA and det.gripper == PANDA
    assert det.hold_model is None  # no HoldNet shipped for it: its HoldNet was tried on val and not adopted
    stronger = dataclasses.replace(PANDA, grip_force=140.0)  # not the preset: the default weights, re-checked
    det = GraspDetector.from_pretrained(gripper=stronger, hold=False)
    assert det.weights_path == DEFAULT_WEIGHTS and det.model.gripper == G and det.gripper == stronger


def test_infer_takes_a_preset_and_refuses_a_hand_the_weights_do_not_fit(tmp_path, capsys):
    from regnet.infer import main

    torch.manual_seed(0)
    weights = save_checkpoint(tmp_path / "m.pt", RegNet(ModelConfig.preset("small", num_points=2048)).eval())
    from test_infer import camera_cloud

    pc, _, _ = camera_cloud()
    cloud = tmp_path / "c.npy"
    np.save(cloud, pc)
    assert_exit_2(main, [cloud, "--weights", weights, "--gripper", "robotiq-2f140"], capsys,
                  "--gripper robotiq-2f140: its opening 14.0 cm is too far")
    assert_exit_2(main, [cloud, "--weights", weights, "--gripper", "ufo"], capsys, "--gripper ufo: not a preset")
    out = tmp_path / "g.json"
    assert main([str(cloud), "--weights", str(weights), "--gripper", "panda", "--views", "1", "--score-threshold", "0",
                 "--output", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["gripper"] == PANDA.to_dict() and doc["stages"]["gripper"]["checked"]["preset"] == "panda"
    assert doc["stages"]["gripper"]["weights"]["preset"] == "regnet"


def test_the_mujoco_hand_has_the_presets_dimensions_and_force():
    pytest.importorskip("mujoco")
    import mujoco

    from datagen.objects import procedural_asset
    from datagen.sim.physics import PhysicsConfig, object_physics
    from datagen.sim.world import SimWorld

    cfg = PhysicsConfig()
    a = procedural_asset("box_small")
    T = np.eye(4)
    T[2, 3] = -a.vertices[:, 2].min() + 0.0005
    for hand in (G, PANDA, GRIPPER_PRESETS["robotiq-2f85"].config):
        w = SimWorld([object_physics(a, cfg, decompose=False)], T[None], hand, cfg)
        m = w.model
        boxes = hand.boxes()
        for part in ("palm", *hand.body_parts):  # geoms of the hand body, in the grasp frame
            gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, part)
            lo, hi = boxes[part]
            np.testing.assert_allclose(m.geom_size[gid], 0.5 * (hi - lo), atol=1e-12)
            np.testing.assert_allclose(m.geom_pos[gid], 0.5 * (lo + hi), atol=1e-12)
        for side in ("left", "right"):
            gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{side}_finger")
            np.testing.assert_allclose(m.geom_size[gid], [hand.depth / 2, hand.finger_thickness / 2, hand.height / 2])
            aid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{side}_actuator")
            np.testing.assert_allclose(m.actuator_forcerange[aid], [-hand.grip_force, hand.grip_force])
            assert m.actuator_gainprm[aid, 0] == pytest.approx(hand.grip_force / cfg.finger_saturation)
            np.testing.assert_allclose(m.actuator_ctrlrange[aid], [0.0, hand.width / 2])
        assert (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "housing") >= 0) == ("housing" in hand.hand_parts)


def test_the_drawing_shows_the_body():
    from regnet.viz.render import gripper_quads

    T = grasp([0, 0, -1], [1, 0, 0], [0.0, 0.0, 0.1])
    for hand in (G, PANDA):
        q = gripper_quads(GraspSet.from_poses(T[None], gripper=hand), hand)
        assert len(q.corners) == 6 * len(hand.hand_parts)  # every face of every part, the body's included
        top = q.corners[..., 2].max()  # the hand points down: its highest face is the back of its body
        assert top == pytest.approx(0.1 + hand.palm_depth + hand.housing_depth + hand.wrist_length)


def test_the_body_is_drawn_translucent_and_exported_whole(tmp_path):
    from regnet.viz.render import export_scene, render_grasps, view_cameras

    T = grasp([0, 0, -1], [1, 0, 0], [0.0, 0.0, 0.1])  # pointing down: the housing is the top view's nearest part
    xy = np.stack(np.meshgrid(np.linspace(-0.25, 0.25, 300), np.linspace(-0.25, 0.25, 300)), -1).reshape(-1, 2)
    table = np.column_stack([xy, np.zeros(len(xy))])
    grey = np.full((len(table), 3), 0.5)
    gs = GraspSet.from_poses(T[None], scores=np.array([1.0]), gripper=PANDA)
    (cam,) = view_cameras(table, gs, PANDA, 200, 200, views=("top",))
    # a point of the housing outside the palm, the fingers and the wrist: the housing alone covers the table there
    at = np.array([0.8 * PANDA.housing_width / 2, 0.0, 0.1 + PANDA.palm_depth + PANDA.housing_depth])  # closing: x
    uv, _ = cam.project(at)
    px = {a: render_grasps(table, grey, gs, PANDA, 200, 200, views=("top",), body_opacity=a)[int(uv[1]), int(uv[0])]
          .astype(float) for a in (0.0, 0.25, 1.0)}
    assert px[0.0][0] == px[0.0][1] == px[0.0][2]  # not drawn: the grey table
    assert px[1.0][1] > px[1.0][0] + 40  # solid: the score's green
    np.testing.assert_allclose(px[0.25], 0.75 * px[0.0] + 0.25 * px[1.0], atol=2)  # a quarter of the way
    export_scene(tmp_path / "s.ply", table[:100], None, gs, PANDA)  # every part's corners, coloured
    head = (tmp_path / "s.ply").read_bytes()[:400].decode(errors="ignore")
    assert f"element vertex {100 + 8 * len(PANDA.hand_parts)}" in head
    assert f"element face {12 * len(PANDA.hand_parts)}" in head


def test_a_clutter_run_executes_with_the_presets_hand_and_records_it(tmp_path, capsys):
    pytest.importorskip("mujoco")
    from benchmarks.clutter import main

    out = tmp_path / "run"
    assert main(["--out", str(out), "--protocol", "single", "--rounds", "1", "--objects", "procedural",
                 "--method", "baseline", "--gripper", "panda", "--no-progress"]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["gripper"] == PANDA.to_dict() and "grip_force" not in cfg["clutter"]["physics"]
    assert main(["--out", str(out), "--protocol", "single", "--rounds", "1", "--objects", "procedural",
                 "--method", "baseline", "--gripper", "regnet-wrist", "--no-progress"]) == 2  # another hand, another run
    assert "other settings" in capsys.readouterr().err
    # regnet with the Panda and no --weights: the Panda's own shipped weights, and the run says so
    own = tmp_path / "own"
    assert main(["--out", str(own), "--protocol", "single", "--rounds", "1", "--objects", "procedural",
                 "--gripper", "panda", "--no-progress"]) == 0  # no --threads: it would stay set for later tests
    cfg = json.loads((own / "config.json").read_text())
    assert cfg["weights"] is None and cfg["shipped_weights"] == default_weights("panda").name
    assert "hold_model" not in cfg  # none beside them


def test_the_oracle_of_one_hand_is_refused_for_another(tmp_path, capsys):
    from benchmarks.oracle import read_holdable

    (tmp_path / "summary.json").write_text(json.dumps({"holdable": {"a": True}}))
    old = {"width": 0.08, "depth": 0.06, "finger_thickness": 0.01, "height": 0.01, "palm_depth": 0.06}
    (tmp_path / "config.json").write_text(json.dumps({"gripper": old}))  # an oracle run of REGNet's hand
    assert read_holdable(tmp_path, G) == {"a": True}
    with pytest.raises(InputError, match="searched with another hand"):
        read_holdable(tmp_path, PANDA)
