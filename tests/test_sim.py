"""The grasp simulation (datagen.sim): the hand, execution outcomes, physics that holds, rounds, the CLI."""

from __future__ import annotations

import json
import re
from dataclasses import replace

import numpy as np
import pytest
from conftest import box_asset, grasp

pytest.importorskip("mujoco")

from datagen.objects import ObjectAsset, _hull, make_object_set, procedural_asset  # noqa: E402
from datagen.sim.clutter import ClutterConfig, run_round
from datagen.sim.methods import make_method
from datagen.sim.stats import summarize
from datagen.sim.physics import PhysicsConfig, object_physics  # noqa: E402
from datagen.sim.world import SimWorld  # noqa: E402
from regnet.geometry import GripperConfig  # noqa: E402

G = GripperConfig()
CFG = PhysicsConfig()


def box_world(name="box_small", xy=(0.0, 0.0), cfg=CFG):
    """One procedural object resting on the table."""
    a = procedural_asset(name)
    T = np.eye(4)
    T[:2, 3] = xy
    T[2, 3] = -a.vertices[:, 2].min() + 0.0005
    w = SimWorld([object_physics(a, cfg, decompose=False)], T[None], G, cfg)
    w.settle()
    return w, a


def top_down(a, xy=(0.0, 0.0), dx=0.0):
    """A top-down grasp closing along x across the object, the fingertips 2 cm below its top."""
    top = a.vertices[:, 2].max() - a.vertices[:, 2].min()
    return grasp([0, 0, -1], [1, 0, 0], [xy[0] + dx, xy[1], top + 0.0005 - 0.02 + G.depth])


def test_box_top_down_grasp_is_lifted():
    w, a = box_world()  # 4 x 5 x 6 cm: the 4 cm side between the fingers
    out = w.execute(top_down(a))
    assert out.success and out.reason is None and out.lifted == [0]
    assert abs(out.width - 0.04) < 0.003  # the fingers stopped on the box's faces
    assert not w.active[0]  # a lifted object leaves the scene
    assert not w.on_table().any()


def test_grasp_in_empty_air_is_an_empty_close():
    w, a = box_world()
    out = w.execute(grasp([0, 0, -1], [1, 0, 0], [0.2, 0.2, 0.15]))
    assert not out.success and out.reason == "empty close"
    assert out.width < CFG.min_width
    assert w.active[0] and w.on_table()[0]  # the box was not touched
    assert np.linalg.norm(w.object_poses()[0, :2, 3]) < 1e-3


def test_palm_inside_the_table_fails_at_pregrasp():
    w, a = box_world()
    z0 = w.object_poses()[0].copy()
    out = w.execute(grasp([1, 0, 0], [0, 1, 0], [-0.02, 0.15, 0.0]))  # the hand's slab straddles the table top
    assert not out.success and out.reason == "pre-grasp collision"
    assert np.allclose(w.object_poses()[0], z0, atol=1e-4)  # nothing moved: the attempt never started


def test_held_object_stays_held_through_a_long_hold():
    cfg = replace(CFG, hold_time=3.0)
    w, a = box_world("box_tall", cfg=cfg)  # 4.5 x 6 x 14 cm, grasped 1 cm off its centre line
    out = w.execute(top_down(a, dx=0.0))
    assert out.success
    assert out.creep < 5e-4  # less than half a millimetre in 3 s with the noslip solver


def test_fingers_do_not_pass_through_a_thin_wall():
    # a 3 mm plate standing upright, 8 cm wide and 6 cm tall, grasped across its thickness
    import trimesh

    m = trimesh.creation.box(extents=(0.003, 0.08, 0.06))
    v = np.asarray(m.vertices, float)
    hv, hf = _hull(v)
    a = ObjectAsset("plate", v, np.asarray(m.faces, np.int32), hv, hf)
    T = np.eye(4)
    T[2, 3] = 0.0305
    for cfg in (CFG, replace(CFG, closing_speed=2.0)):
        w = SimWorld([object_physics(a, cfg, decompose=False)], T[None], G, cfg)
        w.settle()
        out = w.execute(grasp([0, 0, -1], [1, 0, 0], [0.0, 0.0, 0.061 - 0.02 + G.depth]))
        assert out.width > 0.0  # never a negative opening
        if out.success:  # a success holds the plate between the fingers, pressed in by at most a few mm
            assert 0.001 < out.width < 0.0035 and out.penetration <= cfg.max_penetration
    assert out.success or out.reason == "penetration"


def test_only_the_fingers_inner_faces_hold():
    # a flat box 12 x 12 x 3 cm (wider than the 8 cm opening): a top-down grasp lands on its top with the
    # fingertips and closes on nothing between the fingers
    a = box_asset("flat_wide", (0.12, 0.12, 0.03))
    T = np.eye(4)
    T[2, 3] = 0.0155
    w = SimWorld([object_physics(a, CFG, decompose=False)], T[None], G, CFG)
    w.settle()
    w.trace = []
    out = w.execute(grasp([0, 0, -1], [1, 0, 0], [0.0, 0.0, 0.03 + G.depth - 0.01]))
    closed = next(r for r in w.trace if r["phase"] == "closed")
    assert "flat_wide" not in closed["touching"]  # the tips press on its top: no inner-face contact
    assert not out.success and out.reason == "empty close"
    # the same hand on a 4 cm box: both inner faces touch it after the close
    w, b = box_world()
    w.trace = []
    assert w.execute(top_down(b)).success
    closed = next(r for r in w.trace if r["phase"] == "closed")
    assert closed["touching"][b.name] == ["left", "right"]


def test_penetration_during_the_hold_fails_the_attempt():
    # an object pressed into a finger after the close (here: reported so from the moment the lift ends) is
    # no success, however high it rose
    w, a = box_world()
    touching, phase = w._touching, []
    w._record = lambda p: phase.append(p)
    w._touching = lambda: (touching()[0], 0.02 if "lifted" in phase else touching()[1])
    out = w.execute(top_down(a))
    assert not out.success and out.reason == "penetration" and out.penetration == 0.02
    assert w.active[0]  # not taken out of the scene


def _cup() -> ObjectAsset:
    """An open cup 10 cm wide (wider than the gripper opens), 4-5 mm walls: only its rim can be grasped."""
    import trimesh

    prof = np.array([(0, 0), (0.05, 0), (0.05, 0.06), (0.045, 0.06), (0.045, 0.005), (0, 0.005)])
    m = trimesh.creation.revolve(prof, sections=32)
    v = np.asarray(m.vertices, float)
    v -= [0.0, 0.0, 0.03]
    hv, hf = _hull(v)
    return ObjectAsset("cup_test", v, np.asarray(m.faces, np.int32), hv, hf)


def test_rim_grasp_needs_the_decomposition(tmp_path):
    a = _cup()
    T = np.eye(4)
    T[2, 3] = 0.0305
    rim = grasp([0, 0, -1], [1, 0, 0], [0.0475, 0.0, 0.061 - 0.025 + G.depth])  # one finger inside, one outside
    res = {}
    for decompose in (True, False):
        ob = object_physics(a, CFG, decompose=decompose, cache_dir=tmp_path)
        assert len(ob.parts) > 4 if decompose else len(ob.parts) == 1
        w = SimWorld([ob], T[None], G, CFG)
        w.settle()
        res[decompose] = w.execute(rim)
    assert res[True].success
    assert not res[False].success  # as one hull the cup is solid: the inner finger lands on its lid
    assert list(tmp_path.glob("coacd/cup_test_*.npz"))  # computed once, cached


def test_mass_from_the_ycb_table_or_density():
    cfg = CFG
    ob = object_physics(procedural_asset("box_small"), cfg, decompose=False)
    assert ob.mass_source == "density" and abs(ob.mass - 500.0 * 0.04 * 0.05 * 0.06) < 1e-6
    a = procedural_asset("box_small")
    mug = ObjectAsset("025_mug", a.vertices, a.faces, a.hull_vertices, a.hull_faces)
    m = object_physics(mug, cfg, decompose=False, scale=0.5)
    assert m.mass_source == "YCB" and abs(m.mass - 0.118 * 0.125) < 1e-9


def test_round_is_summarised():
    objs = make_object_set("procedural")
    r1 = run_round(0, objs, make_method("random", seed=1), G, ClutterConfig(protocol="vgn-packed", seed=3))
    assert 3 <= len(r1.objects) <= 5 and r1.attempts  # a packed placement that keeps colliding is left out
    assert r1.end in ("clear", "nothing detected", "failures in a row")
    assert all(a.target in r1.objects for a in r1.attempts if a.reason != "pre-grasp collision")
    s = summarize([r1])
    assert s["attempts"] == len(r1.attempts) and s["successes"] == r1.successes
    assert s["completion_rate"] == pytest.approx(100.0 * sum(len(a.lifted) for a in r1.attempts) / len(r1.objects), abs=0.01)
    assert sum(s["failures"].values()) == len(r1.attempts) - r1.successes
    assert sum(v["successes"] for v in s["per_object"].values()) == r1.successes
    assert s["round_ends"][r1.end] == 1 and sum(s["round_ends"].values()) == 1  # every way a round ends is counted


def _cli(*args):
    from benchmarks.clutter import main

    return main(list(args))


@pytest.mark.slow
def test_cli_resumes_to_the_same_figures(tmp_path, capsys):
    """An interrupted run (1 round, then resumed to 2) gives exactly the rounds of an uninterrupted one: the
    round's seed stream, the scene, the physics and the method's answers are the same."""
    common = ["--protocol", "vgn", "--scene", "packed", "--objects", "procedural", "--method", "random", "--no-progress"]
    a, b = tmp_path / "a", tmp_path / "b"
    assert _cli("--out", str(a), "--rounds", "1", *common) == 0
    assert "| random | vgn-packed | 1 |" in capsys.readouterr().out
    assert _cli("--out", str(a), "--rounds", "2", *common) == 0  # resumes: runs round 1 only
    assert _cli("--out", str(b), "--rounds", "2", *common, "--render", str(tmp_path / "pics")) == 0
    other = [x if x != "random" else "baseline" for x in common]
    assert _cli("--out", str(b), "--rounds", "2", *other) == 2
    assert "other settings" in capsys.readouterr().err  # a folder holds one run

    def rounds(folder):
        out = []
        for line in (folder / "rounds.jsonl").read_text().splitlines():
            r = json.loads(line)
            r.pop("seconds")
            for t in r["attempts"]:
                t.pop("seconds_detect"), t.pop("seconds_physics")
            out.append(r)
        return out

    ra, rb = rounds(a), rounds(b)
    assert [r["index"] for r in ra] == [0, 1] and ra == rb
    sa, sb = json.loads((a / "summary.json").read_text()), json.loads((b / "summary.json").read_text())
    timing = ("seconds_per_attempt", "seconds_detect_per_attempt", "seconds_per_attempt_total")
    assert {k: v for k, v in sa.items() if k not in timing} == {k: v for k, v in sb.items() if k not in timing}
    assert len(list((tmp_path / "pics").glob("round_*_attempt_*.png"))) >= sum(len(r["attempts"]) for r in rb)


@pytest.mark.parametrize("args, needle", [
    (["--rounds", "0"], "--rounds"),
    (["--method", "nope"], "--method"),
    (["--method", "os:no_such_fn"], "--method"),
    (["--friction", "-1"], "--friction"),
    (["--objects", "/no/such/dir"], "--objects"),
    (["--method", "random", "--weights", "x.pt"], "--weights"),
    (["--method", "baseline", "--hold-model"], "--hold-model"),
    (["--method", "random", "--hold-model", "--min-hold", "0.3"], "--hold-model"),
    (["--hold-model", "--min-hold", "1.5"], "--min-hold"),
    (["--no-hold-model", "--min-hold", "0.3"], "--min-hold"),
    (["--give-up-object", "-1"], "--give-up-object"),
    (["--gripper", "ufo"], "--gripper ufo: not a preset"),
    (["--gripper", "robotiq-2f140"], "opening 14.0 cm is too far"),
    (["--method", "random", "--any-gripper"], "--any-gripper"),
    (["--method", "baseline", "--max-torque", "3"], "--max-torque"),
    (["--max-torque", "0"], "--max-torque"),
])
def test_cli_bad_input_exits_2(tmp_path, capsys, args, needle):
    assert _cli("--out", str(tmp_path / "o"), *args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines


def test_a_mistyped_method_leaves_no_run_folder_and_a_damaged_one_is_one_line(tmp_path, capsys):
    out = tmp_path / "o"
    assert _cli("--out", str(out), "--method", "nope", "--objects", "procedural") == 2
    assert not out.exists()  # the corrected rerun is not refused as "another run"
    capsys.readouterr()
    for damage, needle in (("config_cut", "config.json"), ("config_folder", "config.json"), ("rounds_folder", "rounds.jsonl")):
        d = tmp_path / damage
        d.mkdir()
        if damage == "config_cut":
            (d / "config.json").write_text('{"clutter": {"protocol": "pa')
        elif damage == "config_folder":
            (d / "config.json").mkdir()
        else:
            (d / "rounds.jsonl").mkdir()
        assert _cli("--out", str(d), "--method", "random", "--objects", "procedural", "--no-progress") == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and "--out" in lines[0] and needle in lines[0], lines


def test_a_folder_of_broken_or_tiny_meshes_is_one_line(tmp_path, capsys):
    import trimesh

    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "bad.stl").write_text("solid garbage")
    (tmp_path / "tiny").mkdir()
    trimesh.creation.box(extents=(1e-5, 1e-5, 1e-5)).export(tmp_path / "tiny" / "cube.stl")
    for folder, needle in (("broken", "cannot read mesh"), ("tiny", "too small")):
        assert _cli("--out", str(tmp_path / f"o_{folder}"), "--objects", str(tmp_path / folder), "--method", "random",
                    "--rounds", "1", "--no-progress", "--cache", str(tmp_path / "cache")) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and "--objects" in lines[0] and needle in lines[0], lines


@pytest.mark.parametrize("output, needle", [
    (None, "NoneType"),
    ("grasps", "str"),
    (np.zeros((5, 3)), "shape (5, 3)"),
    (np.full((1, 4, 4), np.nan), "NaN"),
    (np.diag([2.0, 1.0, 1.0, 1.0])[None], "not rigid"),
    (np.diag([1.0, 1.0, -1.0, 1.0])[None], "not rigid"),
    ([["a"] * 4] * 4, "not an array of numbers"),
])
def test_a_method_that_returns_no_grasps_is_named(output, needle):
    from datagen.sim.methods import MethodError, method_poses

    with pytest.raises(MethodError, match=re.escape(needle)):
        method_poses(output if not isinstance(output, list) else [output])
    assert method_poses(np.eye(4)[None]).shape == (1, 4, 4) and method_poses([]).shape == (0, 4, 4)


def reflected_poses(depth, intrinsics, rgb, gripper):
    """A --method module:function for the test below: one reflected 'pose'."""
    return np.diag([1.0, 1.0, -1.0, 1.0])[None]


@pytest.mark.slow
def test_cli_names_the_method_whose_output_is_not_grasps(tmp_path, capsys):
    assert _cli("--out", str(tmp_path / "o"), "--method", "test_sim:reflected_poses", "--objects", "procedural",
                "--protocol", "single", "--rounds", "1", "--no-progress") == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--method test_sim:reflected_poses" in lines[0] and "not rigid" in lines[0], lines


def test_objects_from_a_folder_of_meshes(tmp_path):
    import trimesh

    for name, ext in (("brick", (0.04, 0.06, 0.05)), ("slab", (0.05, 0.03, 0.07))):
        trimesh.creation.box(extents=ext).export(tmp_path / f"{name}.stl")
    objs = make_object_set(str(tmp_path), cache_dir=tmp_path / "cache")
    cfg = ClutterConfig(protocol="vgn-packed", seed=0)
    r = run_round(0, objs, make_method("random", seed=0), G, cfg)
    assert set(r.objects) <= {"brick", "slab"} and len(r.objects) >= 3  # 5 drawn with replacement from 2
    assert list((tmp_path / "cache" / "coacd").glob("brick_*.npz"))  # file-based objects are decomposed and cached


def test_first_new_grasp_skips_repeats_of_failed_grasps_flip_included():
    from datagen.sim.policy import first_new_grasp

    def pose(x, yaw_deg=0.0, flip=False):
        a = np.deg2rad(yaw_deg)
        T = np.eye(4)
        T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        if flip:  # 180 degrees about the approach (x): the same grasp, fingers swapped
            T[:3, :3] = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])
        T[0, 3] = x
        return T

    poses = np.stack([pose(0.0), pose(0.01, 10), pose(0.0, 45), pose(0.05)])
    assert first_new_grasp(poses, []) == 0
    assert first_new_grasp(poses, [pose(0.0, 0, flip=True)]) == 2  # 0 and 1 repeat it; 45 degrees is another grasp
    assert first_new_grasp(poses, [pose(0.0), pose(0.0, 45)]) == 3
    assert first_new_grasp(poses[:3], [pose(0.0), pose(0.0, 45)]) is None
    assert first_new_grasp(np.zeros((0, 4, 4)), []) is None


def test_first_new_grasp_gives_up_on_a_spot_after_n_failures_there():
    from datagen.sim.policy import first_new_grasp

    down = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)  # approach (the pose's x) pointing down

    def pose(R, x, y, z=0.1):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [x, y, z]
        return T

    kw = dict(spot_radius=0.04, center_offset=0.02)  # closing centre 2 cm along the approach
    failed = [pose(down, 0.0, 0.0), pose(down, 0.02, 0.02)]  # closing centres (0, 0, .08), (.02, .02, .08)
    cands = np.stack([pose(np.eye(3), 0.01, 0.01, 0.08),  # centre (.03, .01, .08): 3.2 and 1.4 cm away; 90 degrees
                      pose(down, 0.05, 0.03),  # centre (.05, .03, .08): 5.8 cm and 3.2 cm: near one failure
                      pose(down, 0.2, 0.0)])  # far from both
    assert first_new_grasp(cands, failed, same_grasp=False, spot_failures=0, **kw) == 0  # no memory: the first
    assert first_new_grasp(cands, failed, same_grasp=True, spot_failures=0, **kw) == 0  # repeats no failed grasp
    assert first_new_grasp(cands, failed, same_grasp=False, spot_failures=2, **kw) == 1  # two failures at 0's spot
    assert first_new_grasp(cands, failed, same_grasp=False, spot_failures=1, **kw) == 2  # one is enough at N = 1
    assert first_new_grasp(cands[:2], failed, same_grasp=False, spot_failures=1, **kw) is None
    assert first_new_grasp(cands, failed, same_grasp=False, spot_failures=3, **kw) == 0  # only two failed
    assert first_new_grasp(cands, [], same_grasp=False, spot_failures=2, **kw) == 0
    # grasps marked to skip (on an object given up on) are skipped with or without failures remembered
    assert first_new_grasp(cands, [], skip=np.array([True, False, False]), **kw) == 1
    assert first_new_grasp(cands, failed, same_grasp=False, spot_failures=1, skip=np.array([False, False, True]),
                           **kw) is None


def test_nearest_objects_is_the_object_with_the_nearest_vertex():
    from datagen.sensor import SceneMeshes
    from datagen.sim.clutter import nearest_objects

    rng = np.random.default_rng(0)
    verts = [rng.normal(c, 0.01, (50, 3)) for c in ([0, 0, 0.05], [0.1, 0, 0.05], [0, 0.2, 0.02])]
    meshes = SceneMeshes(verts, [np.zeros((0, 3), np.int32)] * 3, np.zeros((4, 3)), 0.4, 0.05)
    pts = rng.uniform(-0.1, 0.3, (40, 3))
    brute = [int(np.argmin([min(np.linalg.norm(v - p, axis=1)) for v in verts])) for p in pts]
    assert nearest_objects(pts, meshes).tolist() == brute
    assert nearest_objects(pts[:0], meshes).shape == (0,)
    empty = SceneMeshes([], [], np.zeros((1, 3)), 0.4, 0.05)
    assert nearest_objects(pts[:2], empty).tolist() == [-1, -1]


@pytest.mark.slow
def test_a_robot_that_gives_up_on_an_object_stops_after_n_failures_on_it():
    """A method whose only grasps close in the air beside one box: every attempt is an empty close on it; with
    --give-up-object 2 the round ends after two, with "only failed grasps"."""
    from regnet.geometry.frames import invert_pose

    objs = make_object_set("procedural")
    seen = {}

    def method(depth, intrinsics, rgb, gripper):
        T_cw = invert_pose(seen["T_wc"])
        return np.stack([T_cw @ grasp([0, 0, -1], [1, 0, 0], [0.0, 0.0, 0.35])] * 3)  # above the table's middle

    def on_attempt(k, img, T_wc, T_wg, att, end):
        seen["T_wc"] = T_wc

    run_round(0, objs, lambda *a: np.zeros((0, 4, 4)), G, ClutterConfig(protocol="paper", seed=3), on_attempt)
    r = run_round(0, objs, method, G, ClutterConfig(protocol="paper", seed=3, give_up_object=2))
    assert [a.reason for a in r.attempts] == ["empty close"] * 2 and r.end == "only failed grasps"
    plain = run_round(0, objs, method, G, ClutterConfig(protocol="paper", seed=3))
    assert len(plain.attempts) == 15 and plain.end == "attempt limit"  # the protocol's limit without the memory
    with pytest.raises(ValueError, match="give_up_object"):
        ClutterConfig(give_up_object=-1)


def test_single_protocol_writes_real_like_frames_that_benchmarks_real_reads(tmp_path):
    from benchmarks.clutter import main

    out, frames = tmp_path / "run", tmp_path / "frames"
    assert main(["--out", str(out), "--protocol", "single", "--rounds", "1", "--method", "random", "--objects", "procedural",
                 "--camera", "d415", "--placement", "any", "--stereo-effects", "--frames", str(frames), "--no-progress"]) == 0
    rounds = [json.loads(line) for line in (out / "rounds.jsonl").read_text().splitlines()]
    assert [len(r["objects"]) for r in rounds] == [1] and all(len(r["attempts"]) <= 1 for r in rounds)
    depth = sorted(frames.glob("depth_*.npy"))
    assert len(depth) == sum(len(r["attempts"]) for r in rounds) >= 1
    d = np.load(depth[0])
    from datagen.config import CAMERAS

    cam = CAMERAS["d415"]
    assert d.dtype == np.uint16 and d.shape == (cam.height, cam.width) and 250 < np.median(d[d > 0]) < 2000  # mm
    fx, fy, cx, cy = (float(v) for v in (frames / "intrinsics.txt").read_text().split())
    assert np.allclose([fx, fy, cx, cy], [cam.fx, cam.fy, cam.cx, cam.cy], rtol=1e-5)
    from regnet.io.frame import read_capture

    pts = read_capture(str(depth[0]), (fx, fy, cx, cy)).points
    assert len(pts) > 1000 and 0.25 < np.median(pts[:, 2]) < 2.0


def test_the_baseline_goes_through_the_one_post_processing():
    """The simulation's baseline is regnet-evaluate's: its raw samples pass the same pipeline (objects, view
    rule, selection, per-object NMS), so no two of its grasps on one object are NMS duplicates and every grasp
    closes on an object; it returns what that pipeline returns, in the camera's frame."""
    from datagen.sim.methods import baseline_method
    from regnet.core.defaults import NMS_ROTATION_DEG, NMS_TRANSLATION
    from regnet.eval.baselines import sample_and_evaluate
    from regnet.eval.protocol import postprocessed
    from regnet.geometry import GripperConfig
    from regnet.io.frame import capture_from_depth
    from regnet.io.synthetic import DEPTH_INTRINSICS, depth_camera_pose, depth_capture

    gripper = GripperConfig()
    depth = depth_capture(0) / 1000.0
    g = baseline_method(seed=0)(depth, DEPTH_INTRINSICS, None, gripper)
    cap = capture_from_depth(depth, DEPTH_INTRINSICS)
    raw = []
    det = postprocessed(lambda p, c: raw.append(sample_and_evaluate(p, gripper, seed=0)) or raw[-1], gripper,
                        world_frame=True)
    want = det(cap.points, None).grasps
    assert len(g) == len(want) > 0 and np.allclose(g.poses, want.poses) and len(g) < len(raw[0])
    assert (g.object_ids > 0).all()
    world = g.transform(depth_camera_pose())
    assert np.all(world.closing_centers[:, 2] > -0.005)  # nothing closes below the table (z = 0)
    for o in np.unique(g.object_ids):
        one = g[g.object_ids == o]
        assert len(one.nms(NMS_TRANSLATION, np.deg2rad(NMS_ROTATION_DEG))) == len(one)


def test_restore_replays_the_same_outcome():
    # two boxes; a grasp that lifts one, restored and executed again, gives the same outcome and end state,
    # and a grasp executed after the restore sees the scene as it was before the first
    a, b = procedural_asset("box_small"), procedural_asset("box_tall")
    T = np.tile(np.eye(4), (2, 1, 1))
    T[0, :2, 3], T[1, :2, 3] = (0.0, 0.0), (0.15, 0.0)
    for i, o in enumerate((a, b)):
        T[i, 2, 3] = -o.vertices[:, 2].min() + 0.0005
    w = SimWorld([object_physics(o, CFG, decompose=False) for o in (a, b)], T, G, CFG)
    w.settle()
    snap = w.snapshot()
    first = w.execute(top_down(a))
    after = w.object_poses()
    assert first.success and first.lifted == [0] and not w.active[0]
    w.restore(snap)
    assert w.active.all() and w.on_table().all()
    again = w.execute(top_down(a))
    assert (again.success, again.lifted, again.reason) == (first.success, first.lifted, first.reason)
    assert again.width == first.width and np.array_equal(w.object_poses(), after)
    w.restore(snap)
    other = w.execute(top_down(b, xy=(0.15, 0.0)))
    assert other.success and other.lifted == [1] and w.active[0]


def test_labelled_candidates_leave_the_round_unchanged():
    # a method whose first grasp is the random method's and whose next two close in empty air, 30 cm up
    from regnet.geometry.frames import invert_pose

    objs = make_object_set("procedural")
    base = make_method("random", seed=1)
    seen = {}

    def method(depth, intrinsics, rgb, gripper):
        first = base(depth, intrinsics, rgb, gripper).poses
        T_cw = invert_pose(seen["T_wc"])
        air = [T_cw @ grasp([0, 0, -1], [1, 0, 0], [0.2 * s, 0.2, 0.3]) for s in (-1, 1)]
        return np.concatenate([first, np.stack(air)])

    cfg = ClutterConfig(protocol="vgn-packed", seed=3)
    labels = []

    def on_candidates(k, img, T_wc, poses, outcomes, targets):
        labels.append((k, len(poses), [(o.success, o.reason) for o in outcomes]))
        assert len(targets) == len(outcomes) and targets[1:] == [None, None]  # the grasps in the air close on nothing

    def on_attempt(k, img, T_wc, T_wg, att, end):
        seen["T_wc"] = T_wc

    # the camera is drawn before the first image: find it with one unlabelled attempt's hook
    r0 = run_round(0, objs, lambda *a: np.zeros((0, 4, 4)), G, cfg, on_attempt)
    assert r0.end == "nothing detected" and not r0.attempts
    plain = run_round(0, objs, method, G, cfg)
    labelled = run_round(0, objs, method, G, cfg, label_candidates=3, on_candidates=on_candidates)
    strip = lambda r: [{k: v for k, v in a.items() if not k.startswith("seconds")} for a in r.to_dict()["attempts"]]  # noqa: E731
    assert strip(plain) == strip(labelled) and plain.end == labelled.end
    assert [k for k, _, _ in labels] == list(range(len(labelled.attempts)))
    for (k, n, outs), att in zip(labels, labelled.attempts):
        assert n == 3 and outs[0] == (att.success, att.reason)  # the executed grasp's label is its attempt
        assert outs[1:] == [(False, "empty close")] * 2
