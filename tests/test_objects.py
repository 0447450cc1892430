"""Tests of the hollow object shapes (``datagen.hollow``) and the ``hollow`` / ``val`` object sets."""

from __future__ import annotations

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("fcl")

from regnet.io.open3d_loader import import_open3d  # noqa: E402
from regnet.geometry import GripperConfig  # noqa: E402

import_open3d()

from datagen.config import GraspConfig  # noqa: E402
from datagen.grasps import SceneCollider, generate_grasps, mesh_antipodal_scores  # noqa: E402
from datagen.hollow import HOLLOW_KINDS, hollow_mesh, hollow_shape  # noqa: E402
from datagen.objects import (  # noqa: E402
    HOLLOW_TRAIN, HOLLOW_VAL, NAMED_SETS, RANDOM_SHAPES, VAL_RANDOM, hollow_asset, make_object_set, random_shape,
    val_random_shape,
)
from datagen.sensor import SceneMeshes  # noqa: E402

GRIPPER = GripperConfig()
ALL_HOLLOW = range(HOLLOW_VAL.stop)


def _inside_hull(points: np.ndarray, part: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(N,) True where a point lies inside the convex hull of ``part`` (P, 3) (halfspace test)."""
    from scipy.spatial import ConvexHull

    eq = ConvexHull(part).equations  # (H, 4): n . x + d <= 0 inside
    return np.all(points @ eq[:, :3].T + eq[:, 3] <= tol, axis=1)


def _upright(asset) -> np.ndarray:
    """(4, 4) pose that stands the asset on the table (its frame axis z up, bottom at z = 0)."""
    T = np.eye(4)
    T[2, 3] = -asset.vertices[:, 2].min()
    return T


def test_same_index_same_mesh_and_indices_differ() -> None:
    a, b = hollow_asset(7), hollow_asset(7)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert all(np.array_equal(p, q) for p, q in zip(a.parts, b.parts))
    assert hollow_shape(7) != hollow_shape(12)  # same kind (cup), different draw
    assert [hollow_shape(i)[0] for i in range(5)] == list(HOLLOW_KINDS)
    with pytest.raises(ValueError, match="index"):
        hollow_shape(-1)


def test_meshes_are_watertight_and_sized_per_kind() -> None:
    for i in ALL_HOLLOW:
        kind, p = hollow_shape(i)
        v, f, _ = hollow_mesh(kind, p)
        m = trimesh.Trimesh(v, f, process=False)
        # each part (revolved body, handle boxes) is a closed surface with positive volume
        for c in m.split(only_watertight=False):
            assert c.is_watertight and c.volume > 0, (i, kind)
        ext = m.extents
        width, height = max(ext[0], ext[1]), ext[2]
        if kind == "mug":
            assert 0.07 <= height <= 0.09 and 0.07 <= 2 * p["r_bottom"] <= 0.09 and 2.5e-3 <= p["wall"] <= 5e-3, i
            assert width <= 0.1 + 0.03 + 1e-9, i  # body plus the handle's reach
        elif kind == "bowl":
            assert 0.10 <= 2 * p["r_top"] <= 0.16 and 0.045 <= height <= 0.08 + p["wall"], i
        elif kind == "cup":
            assert 0.08 <= height <= 0.12 and 0.065 <= width <= 0.09 and p["r_bottom"] < p["r_top"], i
        elif kind == "bottle":
            assert width <= 0.08 + 1e-9 and 0.14 <= height <= 0.26, i  # the body fits the 8 cm gripper
            assert p["r_cap"] > p["r_neck"], i
        else:
            assert 0.14 <= height <= 0.19 and 2 * p["r_bottom"] <= 0.12 + 1e-9, i
            assert p["bar_width"] < 0.08 and p["reach"] - p["bar"] > 0.01, i  # the handle fits the gripper


def test_sets_are_disjoint_named_and_described() -> None:
    hol, val, rnd = (make_object_set(n) for n in ("hollow", "val", "random"))
    assert {"hollow", "val"} <= set(NAMED_SETS)
    assert len(hol.names) == len(HOLLOW_TRAIN) == 160 and len(val.names) == len(HOLLOW_VAL) + VAL_RANDOM == 60
    assert not set(hol.names) & set(val.names) and not set(val.names) & set(rnd.names)
    assert not set(hol.names) & set(rnd.names)
    # the held-out random-family shapes are new shapes, not renamed ones of ``random``
    train_shapes = {repr(random_shape(i)) for i in range(RANDOM_SHAPES)}
    assert not {repr(val_random_shape(i)) for i in range(VAL_RANDOM)} & train_shapes
    # and no held-out hollow mesh equals a training one
    train = {repr(hollow_shape(i)) for i in HOLLOW_TRAIN}
    assert not {repr(hollow_shape(i)) for i in HOLLOW_VAL} & train
    d = val.split_description()
    assert d["hollow_indices"] == [160, 200] and d["val_random"]["indices"] == [0, VAL_RANDOM]
    assert "validation" in d["use"] and hol.split_description()["use"] == "training"
    assert list(val.names) == sorted(val.names)


@pytest.mark.parametrize("index", [0, 1, 2, 3, 4, 160])
def test_decomposition_lies_in_the_mesh_and_keeps_the_inside_free(index: int) -> None:
    a = hollow_asset(index)
    kind = hollow_shape(index)[0]
    lo, hi = a.vertices.min(0), a.vertices.max(0)
    vol = 0.0
    for p in a.parts:
        assert np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9), kind
        vol += trimesh.convex.convex_hull(p).volume
    mesh_vol = trimesh.Trimesh(a.vertices, a.faces, process=False).volume  # overlapping handle ends counted twice
    assert vol == pytest.approx(mesh_vol, rel=0.03), kind  # the parts are the mesh, not its hull
    # surface samples of the mesh lie in some part (the parts cover it)
    pts = trimesh.sample.sample_surface(trimesh.Trimesh(a.vertices, a.faces, process=False), 300, seed=0)[0]
    cover = np.zeros(len(pts), bool)
    for p in a.parts:
        cover |= _inside_hull(pts, p, tol=1e-7)
    assert cover.mean() > 0.99, kind
    bottom = a.vertices[:, 2].min()
    # the revolved axis in the asset frame: the centre in x, y of the first part (the bottom disk)
    body = a.parts[0]
    axis_xy = 0.5 * (body.min(0) + body.max(0))[:2]
    mid = np.array([[axis_xy[0], axis_xy[1], bottom + 0.6 * (hi[2] - bottom)]])
    inside = any(_inside_hull(mid, p)[0] for p in a.parts)
    hull_inside = _inside_hull(mid, a.hull_vertices)[0]
    assert hull_inside  # the hull fills the inside (what the drop simulation uses)
    if kind == "bottle":
        assert inside  # a solid
    else:
        assert not inside, kind  # the cavity is free: a finger can go in


def test_sim_physics_uses_the_exact_parts_only_for_hollow_shapes() -> None:
    pytest.importorskip("mujoco")
    from datagen.sim.physics import PhysicsConfig, object_physics

    cfg = PhysicsConfig()
    mug = object_physics(hollow_asset(0), cfg, decompose=False, cache_dir=None)
    assert len(mug.parts) == len(hollow_asset(0).parts) > 30
    box = object_physics(make_object_set("val").get("vrnd_0000"), cfg, decompose=False, cache_dir=None)
    assert len(box.parts) == 1
    # a mug's mass is its walls', far below the hull's
    hull_vol = trimesh.convex.convex_hull(hollow_asset(0).vertices).volume
    assert sum(mug.volumes) < 0.5 * hull_vol


def _mug_scene(index: int = 0):
    a = hollow_asset(index)
    T = _upright(a)
    v = a.vertices @ T[:3, :3].T + T[:3, 3]
    return a, T, v, SceneMeshes([v], [a.faces.astype(np.int32)], np.full((2, 3), 0.5), 0.4, 0.05)


def test_a_rim_grasp_on_a_mug_is_antipodal_and_free() -> None:
    a, T, v, meshes = _mug_scene(0)
    _, p = hollow_shape(0)
    axis = 0.5 * (a.parts[0].min(0) + a.parts[0].max(0)) + T[:3, 3]
    top = v[:, 2].max()
    r_mid = p["r_top"] - 0.5 * p["wall"]  # the rim, on the side away from the handle (-x)
    a_dir = np.array([0.0, 0.0, -1.0])
    y = np.array([1.0, 0.0, 0.0])  # closing radially
    R = np.stack([a_dir, y, np.cross(a_dir, y)], axis=1)[None]
    center = np.array([axis[0] - r_mid, axis[1], top - 0.02])
    origin = (center - a_dir * GRIPPER.closing_center_offset)[None]
    s, oid, ok = mesh_antipodal_scores(meshes, origin, R, GRIPPER)
    assert ok[0] and oid[0] == 1 and s[0] > 0.9
    col = SceneCollider([a], T[None], 0.4, 0.05, GRIPPER)
    assert not col.collides(origin[0], R[0])  # one finger inside the mug, one outside
    # closing across the middle of the mug's top: the fingers close on both walls (a valid wide grasp) but
    # sinking the palm to the rim collides
    assert col.collides(origin[0] + np.array([0.0, 0.0, -0.03]), R[0])


def test_generated_labels_include_rim_grasps() -> None:
    a, T, v, meshes = _mug_scene(0)
    _, p = hollow_shape(0)
    res = generate_grasps([a], T[None], meshes, GraspConfig(), GRIPPER, np.random.default_rng(0), 0.4, 0.05)
    assert len(res.poses) > 20
    axis = 0.5 * (a.parts[0].min(0) + a.parts[0].max(0)) + T[:3, 3]
    c = res.closing_centers - axis
    r = np.linalg.norm(c[:, :2], axis=1)
    top = v[:, 2].max()
    # grasps whose closing centre is at the upper wall, approaching from above: rim grasps
    rim = (np.abs(r - p["r_top"]) < 0.01) & (res.closing_centers[:, 2] > top - 0.04) & (res.poses[:, 2, 0] < -0.7)
    assert rim.sum() >= 10, (rim.sum(), len(res.poses))  # 4 with centres drawn near the centre of mass


def test_shell_centres_are_area_uniform_and_reach_the_rim() -> None:
    from datagen.grasps import sample_centers

    a, T, v, _ = _mug_scene(0)
    assert a.thin_walled and not hollow_asset(3).thin_walled  # mugs are shells, bottles solids
    top = v[:, 2].max()
    com = T[:3, 3]
    fr = {}
    for uniform in (False, True):
        c = sample_centers(v, a.faces, com, GraspConfig(), np.random.default_rng(0), uniform=uniform)[0]
        fr[uniform] = float(np.mean(c[:, 2] > top - 0.01))
    assert fr[True] > 2 * fr[False], fr


def test_a_bowl_rim_grasp_holds_in_the_simulation_with_the_exact_parts() -> None:
    pytest.importorskip("mujoco")
    from dataclasses import replace

    from datagen.sim.physics import PhysicsConfig, object_physics
    from datagen.sim.world import SimWorld

    cfg = PhysicsConfig()
    bowl = hollow_asset(1)  # 14 cm wide: wider than the gripper opens, only its rim can be grasped
    kind, p = hollow_shape(1)
    assert kind == "bowl" and 2 * p["r_top"] > GRIPPER.width
    T = _upright(bowl)
    T[2, 3] += 0.0005
    axis = 0.5 * (bowl.parts[0].min(0) + bowl.parts[0].max(0)) + T[:3, 3]
    top = bowl.vertices[:, 2].max() + T[2, 3]
    a_dir, y = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
    G = np.eye(4)
    G[:3, :3] = np.stack([a_dir, y, np.cross(a_dir, y)], axis=1)
    G[:3, 3] = [axis[0] - (p["r_top"] - 0.5 * p["wall"]), axis[1], top - 0.025 + GRIPPER.depth]
    res = {}
    for name, asset in (("parts", bowl), ("hull", replace(bowl, name="bowl_hull", parts=None))):
        ob = object_physics(asset, cfg, decompose=False, cache_dir=None)
        w = SimWorld([ob], T[None], GRIPPER, cfg)
        w.settle()
        res[name] = w.execute(G)
    assert res["parts"].success, res["parts"]
    assert not res["hull"].success  # as one hull the bowl is solid: the inner finger lands on its lid


def test_the_ycb_shells_are_thin_walled_and_the_solids_are_not():
    from datagen.objects import YCB_THIN_WALLED, make_object_set

    train, novel = make_object_set("ycb"), make_object_set("ycb-novel")
    assert train.get("024_bowl").thin_walled and train.get("065-a_cups").thin_walled
    assert novel.get("025_mug").thin_walled and novel.get("065-e_cups").thin_walled
    assert not train.get("002_master_chef_can").thin_walled and not novel.get("005_tomato_soup_can").thin_walled
    assert YCB_THIN_WALLED <= set(train.names) | set(novel.names)  # every name is a real YCB object


def test_a_cache_that_is_not_a_folder_is_refused(tmp_path):
    import os

    from datagen.objects import ObjectError, make_object_set

    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "file").write_text("x")
    for bad in ("fifo", "file"):
        with pytest.raises(ObjectError, match=f"--cache .*{bad}: exists and is not a folder"):
            make_object_set("procedural", cache_dir=tmp_path / bad)
