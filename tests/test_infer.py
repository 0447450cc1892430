"""regnet.infer: frames, formats, pictures, and a clear error for every mistake."""

from __future__ import annotations

import json

import numpy as np
import pytest

from regnet import GraspSet, GripperConfig, ModelConfig, RegNet, save_checkpoint
from regnet._open3d import import_open3d
from regnet.cloud_io import InputError, table_frame
from regnet.infer import GraspDetector, main, write_output
from regnet.testing import known_grasp_scene


def camera_pose() -> np.ndarray:
    """T_world_camera: 0.6 m above the table, looking down at 50 degrees."""
    a = np.deg2rad(50)
    z = np.array([0.0, np.cos(a), -np.sin(a)])  # optical axis
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = [0.0, -0.45, 0.55]
    return T


def camera_cloud(n: int = 6000, seed: int = 0):
    s = known_grasp_scene(n, seed)
    T_wc = camera_pose()
    T_cw = np.linalg.inv(T_wc)
    rng = np.random.default_rng(seed)
    pc = s["points"] @ T_cw[:3, :3].T + T_cw[:3, 3] + rng.normal(0, 0.001, (n, 3))
    return pc, s, T_wc


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch_seed = 0
    import torch

    torch.manual_seed(torch_seed)
    cfg = ModelConfig.preset("small", num_points=2048)
    return save_checkpoint(tmp_path_factory.mktemp("w") / "m.pt", RegNet(cfg).eval())


def test_table_frame_from_a_camera_frame_cloud():
    pc, s, T_wc = camera_cloud()
    T = table_frame(pc, seed=0)
    pw = pc @ T[:3, :3].T + T[:3, 3]
    table = s["points"][:, 2] < 0.002
    assert np.abs(pw[table, 2]).max() < 0.006  # the table is the plane z = 0
    assert np.median(pw[~table, 2]) > 0.02  # objects stand above it
    # and the estimated world z axis is the scene's true up direction, in camera coordinates
    np.testing.assert_allclose(T[2, :3], np.linalg.inv(T_wc)[:3, :3] @ np.array([0, 0, 1.0]), atol=0.02)


def test_detector_returns_grasps_in_the_input_frame(weights):
    pc, s, T_wc = camera_cloud()
    det = GraspDetector.from_pretrained(weights)
    gs = det(pc, s["colors"], T_world_input=T_wc, score_threshold=0.0)
    st = det.last_stages
    assert st["frame"] == "given extrinsics" and st["points_after_crop"] > 1000
    # every returned grasp passed the view check in the world frame; mapped back to
    # the camera frame, the same check on the camera-frame cloud still holds
    from regnet.postprocess import view_valid

    assert view_valid(pc, gs, det.gripper).all()


def test_output_formats_round_trip(tmp_path):
    g = GripperConfig()
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = [[0, 0, 0.1], [0.1, 0, 0.1], [0, 0.1, 0.2]]
    gs = GraspSet.from_poses(T, scores=[0.9, 0.8, 0.7], gripper=g)
    write_output(str(tmp_path / "g.json"), gs, g, {"kept": 3})
    doc = json.loads((tmp_path / "g.json").read_text())
    assert len(doc["grasps"]) == 3 and doc["gripper"] == g.to_dict() and doc["stages"] == {"kept": 3}
    np.testing.assert_allclose(np.array([d["pose"] for d in doc["grasps"]]), gs.poses)
    write_output(str(tmp_path / "g.npz"), gs, g, {})
    np.testing.assert_allclose(GraspSet.load(tmp_path / "g.npz").array, gs.array)
    write_output(str(tmp_path / "g.npy"), gs, g, {})
    arr = np.load(tmp_path / "g.npy")
    assert arr.shape == (3, 17)
    np.testing.assert_allclose(GraspSet.from_graspnet_array(arr, g).poses, gs.poses, atol=1e-6)


def _run(capsys, argv):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_end_to_end(weights, tmp_path, capsys):
    pc, s, _ = camera_cloud()
    np.save(tmp_path / "c.npy", np.column_stack([pc, s["colors"]]))
    code, out, err = _run(capsys, [str(tmp_path / "c.npy"), "--weights", str(weights), "--score-threshold", "0",
                                   "--output", str(tmp_path / "g.json"), "--render", str(tmp_path / "g.png"),
                                   "--verbose"])
    assert code == 0, err
    assert "grasps (input frame)" in out and "points_after_crop" in out
    assert json.loads((tmp_path / "g.json").read_text())["stages"]["frame"] == "RANSAC table plane"
    assert (tmp_path / "g.png").stat().st_size > 1000


@pytest.mark.parametrize("case, words", [
    ("missing", "no such file"),
    ("format", "unknown format"),
    ("empty", "is empty"),
    ("nan", "no finite points"),
    ("few", "too few points"),
    ("mm", "looks like millimetres"),
    ("noplane", "no table plane found"),
    ("badweights", "not a readable regnet checkpoint"),
    ("noweights", "weights file not found"),
])
def test_cli_errors(case, words, tmp_path, capsys, weights):
    rng = np.random.default_rng(0)
    f = tmp_path / "c.npy"
    w = str(weights)
    if case == "missing":
        f = tmp_path / "nope.ply"
    elif case == "format":
        f = tmp_path / "c.txt"
        f.write_text("1 2 3\n")
    elif case == "empty":
        np.save(f, np.zeros((0, 3)))
    elif case == "nan":
        np.save(f, np.full((50, 3), np.nan))
    elif case == "few":
        np.save(f, rng.normal(size=(20, 3)))
    elif case == "mm":
        np.save(f, camera_cloud()[0] * 1000)
    elif case == "noplane":
        np.save(f, rng.normal(0, 0.3, (3000, 3)))
    elif case == "badweights":
        np.save(f, camera_cloud()[0])
        bad = tmp_path / "bad.pt"
        bad.write_bytes(b"garbage")
        w = str(bad)
    elif case == "noweights":
        np.save(f, camera_cloud()[0])
        w = str(tmp_path / "none.pt")
    code, out, err = _run(capsys, [str(f), "--weights", w])
    assert code == 2
    assert words in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_shipped_weights_find_grasps_on_objects_in_a_camera_frame_cloud(tmp_path):
    # Generator views of YCB objects, moved into their camera's frame: no extrinsics
    # given, so the table frame comes from RANSAC; grasps come back in camera
    # coordinates and must lie on the objects.
    from datagen.__main__ import main as datagen_main

    out = tmp_path / "ycb"
    assert datagen_main(["--out", str(out), "--scenes", "3", "--objects", "ycb", "--seed", "2", "--no-progress"]) == 0
    det = GraspDetector.from_pretrained()  # the shipped weights
    found = 0
    for f in sorted(out.glob("*_view_*.npz")):
        d = np.load(f)
        T_cw = np.linalg.inv(d["camera_pose"].astype(np.float64))
        pc = d["points"] @ T_cw[:3, :3].T + T_cw[:3, 3]
        gs = det(pc, d["colors"] / 255.0)
        if len(gs):
            obj = pc[d["object_id"] > 0]
            dist = np.linalg.norm(gs.closing_centers[:, None] - obj[None], axis=-1).min(axis=1)
            # the closing centre lies inside the grasped object: within half the 8 cm opening of its surface,
            # and in practice within 3 cm of the points the camera saw
            assert (dist < 0.03).all(), dist
            found += 1
    assert found >= 9  # of the 12 views


def test_top_level_api():
    import regnet

    assert regnet.GraspDetector is GraspDetector
    det = regnet.GraspDetector.from_pretrained()
    assert det.model.config.variant == "xyz_only"  # the shipped weights use geometry only (model card)
    assert not det.model.config.use_rgb and det.model.config.refine_crop_margin == 0.01


def test_depth_image_input(tmp_path):
    o3d = import_open3d()

    from regnet.cloud_io import cloud_from_depth

    depth = np.zeros((40, 50), np.uint16)
    depth[10:20, 5:15] = 800  # 0.8 m in millimetres
    o3d.io.write_image(str(tmp_path / "d.png"), o3d.geometry.Image(depth))
    rgb = np.zeros((40, 50, 3), np.uint8)
    rgb[..., 1] = 200
    o3d.io.write_image(str(tmp_path / "c.png"), o3d.geometry.Image(rgb))
    pts, cols = cloud_from_depth(str(tmp_path / "d.png"), (100.0, 100.0, 25.0, 20.0), 1000.0, str(tmp_path / "c.png"))
    assert pts.shape == (100, 3) and np.allclose(pts[:, 2], 0.8)
    # pixel (u=5, v=10) back-projects to ((5 - 25) * 0.8 / 100, (10 - 20) * 0.8 / 100, 0.8)
    assert np.allclose(pts[0], [-0.16, -0.08, 0.8])
    assert np.allclose(cols[:, 1], 200 / 255)
    with pytest.raises(InputError, match="no such file"):
        cloud_from_depth(str(tmp_path / "none.png"), (1, 1, 0, 0))
