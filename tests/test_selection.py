"""Tests for regnet.pipeline.selection: the seen-free hand check, the antipodal score on the view, the demotion."""

from __future__ import annotations

import numpy as np
import pytest

from regnet.geometry.rules import antipodal_scores
from regnet.geometry import GraspSet, GripperConfig, grasp_pose
from regnet.pipeline.capture import PreparedCapture
from regnet.pipeline.postprocess import NetworkPass, PostprocessConfig, postprocess
from regnet.pipeline.selection import (Ranked, SelectionConfig, angular_spacing, hand_samples, hidden_fraction,
                                      rank, selection_features, view_antipodal)

G = GripperConfig()
FX = 200.0  # pixels per unit of x/z: one pixel is 0.005 rad


def select(grasps: GraspSet, points: np.ndarray, gripper: GripperConfig, T_points_camera: np.ndarray | None,
           cfg: SelectionConfig = SelectionConfig(), cell: float | None = None,
           normal_points: np.ndarray | None = None, normal_labels: np.ndarray | None = None) -> Ranked:
    """The grasps ordered by the ranking key, best first: :func:`rank` of their :func:`selection_features`
    (arguments as that function's; the two steps the pipeline runs, composed for the tests)."""
    if len(grasps) == 0:
        return Ranked(grasps, np.zeros(0), np.zeros(0, dtype=bool))
    return rank(grasps, selection_features(grasps, points, gripper, T_points_camera, cfg, cell, normal_points,
                                           normal_labels), cfg)


def rays(size: int = 200, fx: float = FX) -> np.ndarray:
    """``(size*size, 3)`` unit ray directions of a pinhole camera looking along +z."""
    u = (np.arange(size) - (size - 1) / 2) / fx
    uu, vv = np.meshgrid(u, u, indexing="ij")
    d = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def square_scene_depth(uv: np.ndarray) -> np.ndarray:
    """Depth (z) along the rays ``uv = (x/z, y/z)`` of a wall at z = 1 behind a square patch at z = 0.7
    covering |x/z|, |y/z| <= 0.1."""
    return np.where(np.all(np.abs(uv) <= 0.1, axis=1), 0.7, 1.0)


def square_scene_cloud() -> np.ndarray:
    d = rays()
    uv = d[:, :2] / d[:, 2:]
    return d / d[:, 2:] * square_scene_depth(uv)[:, None]


R_ALONG_Z = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
"""A grasp frame approaching along the camera's +z, closing along its x (columns: approach, closing, minor)."""


def grasps_at(origins, R=R_ALONG_Z) -> GraspSet:
    T = np.tile(np.eye(4), (len(origins), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = origins
    return GraspSet.from_poses(T, gripper=G)


def analytic_hidden(gs: GraspSet, margin: float, cell: float):
    """Per grasp: the share of hand samples whose ray meets the scene nearer than the sample by more
    than ``margin`` (the exact answer), and the share of samples within two cells of the patch's edge
    (where a binned depth buffer may differ)."""
    hs = hand_samples(G)
    exact, edge = [], []
    for T in gs.poses:
        q = hs @ T[:3, :3].T + T[:3, 3]
        uv = q[:, :2] / q[:, 2:]
        exact.append(np.mean(square_scene_depth(uv) < q[:, 2] - margin))
        edge.append(np.mean(np.any(np.abs(np.abs(uv) - 0.1) < 2 * cell, axis=1)))
    return np.array(exact), np.array(edge)


def test_angular_spacing_is_one_pixel():
    assert angular_spacing(square_scene_cloud()) == pytest.approx(1 / FX, rel=0.02)


def test_hidden_fraction_against_the_exact_scene():
    cloud = square_scene_cloud()
    gs = grasps_at([[0.15, 0.15, 0.5],  # in front of the wall, nothing between it and the camera
                    [0.0, 0.0, 0.8],  # behind the patch: every sample hidden
                    [0.07, 0.0, 0.8],  # straddling the patch's edge
                    [0.0, 0.0, 0.6]])  # in front of the patch
    frac = hidden_fraction(cloud, gs, G, np.eye(4))
    exact, edge = analytic_hidden(gs, 0.005, 2 / FX)
    assert frac[0] == 0.0 and frac[3] == 0.0
    assert frac[1] == 1.0
    assert 0.1 < exact[2] < 0.9  # the straddling case is a real mixture
    assert np.all(np.abs(frac - exact) <= edge + 1e-9)


def test_hidden_fraction_is_frame_independent():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q, rng.normal(size=3)  # T_world_camera
    cloud = square_scene_cloud()
    gs = grasps_at([[0.15, 0.15, 0.5], [0.0, 0.0, 0.8], [0.07, 0.0, 0.8]])
    base = hidden_fraction(cloud, gs, G, np.eye(4))
    moved = hidden_fraction(cloud @ T[:3, :3].T + T[:3, 3], gs.transform(T), G, T)
    np.testing.assert_allclose(moved, base, atol=1e-9)


def test_hidden_fraction_margin_and_empty_cells():
    cloud = square_scene_cloud()
    # 4 mm behind the wall's surface at most: within a 5 cm margin nothing is hidden
    gs = grasps_at([[0.0, 0.0, 0.8]])
    assert hidden_fraction(cloud, gs, G, np.eye(4), margin=0.2)[0] == 0.0
    # rays outside the cloud's field of view count as seen
    far = grasps_at([[2.0, 0.0, 1.5]])
    assert hidden_fraction(cloud, far, G, np.eye(4))[0] == 0.0


def sphere_scene(center=(0.0, 0.0, 0.6), radius=0.025):
    """Observed points (a 0.0025 rad ray grid) of a ball in front of a wall at z = 1, and the ball's points
    with their exact normals."""
    d = rays(400, 400.0)
    c = np.asarray(center)
    b = d @ c
    disc = b**2 - (c @ c - radius**2)
    t = np.where(disc > 0, b - np.sqrt(np.clip(disc, 0, None)), np.inf)
    t = np.minimum(t, 1.0 / d[:, 2])
    p = d * t[:, None]
    on_ball = np.abs(np.linalg.norm(p - c, axis=1) - radius) < 1e-6
    n = (p[on_ball] - c) / radius
    return p, p[on_ball], n


def test_view_antipodal_matches_exact_normals():
    cloud, ball, normals = sphere_scene()
    rng = np.random.default_rng(0)
    origins, rots = [], []
    for a in rng.uniform(0, np.pi, 6):  # approach along +z, closing axis turned about it
        ca, sa = np.cos(a), np.sin(a)
        R = np.array([[0.0, ca, -sa], [0.0, sa, ca], [1.0, 0.0, 0.0]])
        rots.append(R)
        origins.append(np.array([0.0, 0.0, 0.6]) - R[:, 0] * G.depth / 2)
    T = np.tile(np.eye(4), (len(rots), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = np.array(rots), np.array(origins)
    gs = GraspSet.from_poses(T, gripper=G)
    est = view_antipodal(cloud, gs, G)
    exact = antipodal_scores(cloud[np.abs(np.linalg.norm(cloud - [0, 0, 0.6], axis=1) - 0.025) < 1e-6],
                             normals, gs, G)
    assert np.all(exact > 0.5)  # a ball closed across its silhouette is antipodal from every side
    np.testing.assert_allclose(est, exact, atol=0.1)


def test_select_demotes_a_hand_in_unseen_space():
    cloud, _, _ = sphere_scene()
    c = np.array([0.0, 0.0, 0.6])
    front = grasps_at([c - [0, 0, G.depth / 2]])  # from the camera's side
    R_back = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    R_back[:, 2] = np.cross(R_back[:, 0], R_back[:, 1])
    back = grasps_at([c + [0, 0, G.depth / 2]], R_back)  # from behind the ball: the palm lies in its shadow
    gs = GraspSet.concatenate([front.with_scores(0.6), back.with_scores(0.9)])
    assert hidden_fraction(cloud, gs, G, np.eye(4))[1] > 0
    plain = SelectionConfig(antipodal_weight=0.0)  # the network's score as the key
    out, keys, passed = select(gs, cloud, G, np.eye(4), plain)[:3]
    np.testing.assert_array_equal(passed, [True, False])
    np.testing.assert_allclose(keys, [0.6, 0.45])  # the failing grasp's key halved, after the other
    np.testing.assert_array_equal(out.scores, gs.scores)  # the scores stay the network's P(y=1)
    np.testing.assert_allclose(out.origins, gs.origins)
    # without a camera only the antipodal check runs: both pass, the network's order stays
    out, keys, passed = select(gs, cloud, G, None, plain)[:3]
    assert passed.all() and np.allclose(keys, [0.9, 0.6]) and np.allclose(out.scores, [0.9, 0.6])
    # a stricter antipodal bound fails both: both demoted, the order kept
    out, keys, passed = select(gs, cloud, G, np.eye(4), SelectionConfig(min_antipodal=1.0, antipodal_weight=0.0))[:3]
    assert not passed.any() and np.allclose(keys, [0.45, 0.3])
    # the same through the pipeline, on a capture whose every point is object 1
    n = len(cloud)
    cap = PreparedCapture(np.eye(4), cloud, None, np.ones(n, np.int64), [], np.ones(n, np.int64))
    cfg = PostprocessConfig(nms=False, selection=plain, keep_failed=True)
    ranked, st = postprocess([NetworkPass(gs, np.eye(4))], cap, cloud, G, cfg, np.eye(4), table_z=None)
    np.testing.assert_allclose(ranked.rank_keys, [0.6, 0.45])
    np.testing.assert_array_equal(ranked.grasps.scores, [0.6, 0.9])
    np.testing.assert_array_equal(ranked.passed, [True, False])
    assert st["selection_passed"] == 1 and st["kept"] == 2
    # by default the failing grasp of an object that has a passing one is not returned
    ranked, st = postprocess([NetworkPass(gs, np.eye(4))], cap, cloud, G, PostprocessConfig(nms=False, selection=plain),
                             np.eye(4), table_z=None)
    np.testing.assert_allclose(ranked.rank_keys, [0.6])
    assert ranked.passed.all() and st["kept"] == 1 and st["objects_without_passing_grasp"] == 0
    unranked, _ = postprocess([NetworkPass(gs, np.eye(4))], cap, cloud, G, PostprocessConfig(nms=False, selection=None),
                              table_z=None)
    np.testing.assert_allclose(unranked.rank_keys, [0.9, 0.6])
    assert unranked.passed is None and np.array_equal(unranked.grasps.scores, unranked.rank_keys)


def test_select_ranks_by_the_score_mixed_with_the_antipodal_score_in_view():
    cloud, _, _ = sphere_scene()
    c = np.array([0.0, 0.0, 0.6])
    on = grasps_at([c - [0, 0, G.depth / 2]])  # closes across the ball: antipodal in view
    off = grasps_at([c + [0, 0.018, -G.depth / 2]])  # the closing area over the ball's flank: normals across it
    gs = GraspSet.concatenate([on.with_scores(0.6), off.with_scores(0.9)])
    anti = view_antipodal(cloud, gs, G)
    assert anti[0] > 0.5 and anti[0] - anti[1] > 0.1
    w = 0.7
    out, keys, passed = select(gs, cloud, G, np.eye(4), SelectionConfig(min_antipodal=0.0, antipodal_weight=w))[:3]
    key = (1 - w) * gs.scores + w * anti
    assert passed.all()
    order = np.argsort(-key)
    np.testing.assert_allclose(keys, key[order])
    np.testing.assert_array_equal(out.scores, gs.scores[order])
    np.testing.assert_allclose(out.origins, gs.origins[order])
    # the weight decides the order: the network's score alone keeps the flank grasp first
    out = select(gs, cloud, G, np.eye(4), SelectionConfig(min_antipodal=0.0, antipodal_weight=0.0)).grasps
    np.testing.assert_allclose(out.origins, gs.origins[[1, 0]])
    # a failing grasp's key is demoted
    out, keys, passed = select(gs, cloud, G, np.eye(4), SelectionConfig(min_antipodal=1.0, antipodal_weight=w))[:3]
    assert not passed.any()
    np.testing.assert_allclose(keys, 0.5 * key[order])
    np.testing.assert_allclose(out.origins, gs.origins[order])


@pytest.mark.parametrize("kw", [dict(max_hidden=-0.1), dict(min_antipodal=1.5), dict(demote=1.0),
                                dict(margin=float("nan")), dict(cell_factor=0.0), dict(samples=1),
                                dict(normal_radius=0.0), dict(antipodal_weight=1.5),
                                dict(antipodal_weight=float("nan"))])
def test_selection_config_refuses_bad_values(kw):
    with pytest.raises(ValueError):
        SelectionConfig(**kw)


def test_empty_inputs():
    out, keys, passed = select(GraspSet.empty(G), np.zeros((0, 3)), G, np.eye(4))[:3]
    assert len(out) == 0 and keys.shape == passed.shape == (0,)
    assert hidden_fraction(np.zeros((0, 3)), grasps_at([[0, 0, 0.5]]), G, np.eye(4)).tolist() == [0.0]


def test_normals_at_chosen_points_match_the_full_estimate():
    from regnet.geometry.rules import estimate_normals

    cloud, _, _ = sphere_scene()
    pick = np.random.default_rng(1).choice(len(cloud), 300, replace=False)
    np.testing.assert_allclose(estimate_normals(cloud, 0.01, 30, pick), estimate_normals(cloud, 0.01, 30)[pick],
                               atol=1e-5)
    assert estimate_normals(cloud, 0.01, 30, np.zeros(0, np.int64)).shape == (0, 3)


def test_nms_keeps_the_better_ranking_key_not_the_better_score():
    from regnet.pipeline.postprocess import per_object_nms
    from regnet.pipeline.selection import Ranked

    c = np.array([0.0, 0.0, 0.6])
    gs = grasps_at([c, c + [0.005, 0, 0], c + [0.3, 0, 0]]).with_scores([0.9, 0.6, 0.5]).with_object_ids([1, 1, 2])
    keys = np.array([0.4, 0.7, 0.3])  # the selection prefers grasp 1 to its near twin 0
    out = per_object_nms(Ranked(gs, keys, np.array([False, True, True])), per_object=0)
    np.testing.assert_array_equal(out.grasps.origins, gs.origins[[1, 2]])  # grasp 0 suppressed by 1, best key first
    np.testing.assert_array_equal(out.rank_keys, [0.7, 0.3])
    np.testing.assert_array_equal(out.grasps.scores, [0.6, 0.5])  # the scores travel with their grasps
    np.testing.assert_array_equal(out.passed, [True, True])
    # one per object, merged by the key
    out = per_object_nms(Ranked(gs, np.array([0.4, 0.2, 0.3]), None), per_object=1)
    np.testing.assert_array_equal(out.rank_keys, [0.4, 0.3])
    assert out.passed is None


@pytest.mark.parametrize("kw", [dict(keep_threshold=1.0), dict(fallback_threshold=-0.1), dict(top_k=0),
                                dict(min_closing_points=-1), dict(nms_translation=float("nan")), dict(top_k=2.5)])
def test_postprocess_config_refuses_bad_values(kw):
    with pytest.raises(ValueError):
        PostprocessConfig(**kw)
    # the lower tier exists only below the keep threshold
    assert PostprocessConfig(keep_threshold=0.1, fallback_threshold=0.2).network_threshold == 0.1
    assert PostprocessConfig(keep_threshold=0.5, fallback_threshold=0.2, last_resort=False).tiers
    assert not PostprocessConfig(fallback_threshold=None, last_resort=False).tiers


def test_gravity_lever_is_the_horizontal_arm_about_the_closing_axis():
    from regnet.pipeline.selection import SelectionConfig, SelectionFeatures, gravity_levers, rank

    g = GripperConfig()
    # a bar of points along x from 0 to 0.2 m, 2 cm tall (object 1), and a cube far away (object 2)
    bar = np.stack(np.meshgrid(np.linspace(0, 0.2, 41), np.linspace(-0.01, 0.01, 5), np.linspace(0, 0.02, 5)),
                   -1).reshape(-1, 3)
    cube = np.random.default_rng(0).uniform(-0.02, 0.02, (200, 3)) + [1.0, 1.0, 0.02]
    pts, labels = np.concatenate([bar, cube]), np.r_[np.ones(len(bar), int), np.full(len(cube), 2)]
    down = np.array([0.0, 0.0, -1.0])

    def pose(centre, closing):
        y = np.asarray(closing, float) / np.linalg.norm(closing)
        R = np.stack([down, y, np.cross(down, y)], axis=1)
        return grasp_pose(np.asarray(centre, float) - down * g.closing_center_offset, R)

    # closing across the bar 2 cm from its end: arm 8 cm; along the bar: arm 0 (its centre line); beside the
    # bar's middle, 3 cm off its axis, the closing axis at 45 degrees: the brute-force projection
    T = np.stack([pose([0.02, 0.0, 0.01], [0, 1, 0]), pose([0.02, 0.0, 0.01], [1, 0, 0]),
                  pose([0.1, 0.03, 0.01], [1, 1, 0]), pose([1.0, 1.0, 0.02], [0, 1, 0])])
    gs = GraspSet.from_poses(T, scores=[0.9, 0.8, 0.7, 0.6], object_ids=np.array([1, 1, 1, 2]), gripper=g)
    com = np.array([0.1, 0.0, 0.01])
    u = [np.cross([0, 0, 1.0], gs.rotations[i][:, 1]) for i in range(4)]
    want = [abs((com - gs.closing_centers[i]) @ u[i] / np.linalg.norm(u[i])) for i in range(3)]
    got = gravity_levers(gs, pts, labels)
    np.testing.assert_allclose(got[:3], want, atol=1e-9)
    assert got[0] == pytest.approx(0.08, abs=1e-9) and got[1] == pytest.approx(0.0, abs=1e-9)
    assert got[3] < 0.005  # the cube grasped at its centre
    # a vertical closing axis: gravity has no torque about it
    side = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # approach +x, closing +z
    v = GraspSet.from_poses(grasp_pose(np.array([0.0, 0.0, 0.01]), side)[None], object_ids=1, gripper=g)
    assert gravity_levers(v, pts, labels)[0] == 0.0
    # rank demotes the long lever: grasp 0 (8 cm) falls behind grasp 1 although it scores higher
    feats = SelectionFeatures(np.ones(4), None, got)
    r = rank(gs, feats, SelectionConfig(antipodal_weight=0.0, max_lever=0.05))
    assert r.grasps.scores.tolist() == [0.8, 0.7, 0.6, 0.9] and r.passed.tolist() == [True, True, True, False]
    assert SelectionConfig().max_lever is None  # off by default (docs/simulation.md)
    r = rank(gs, feats, SelectionConfig(antipodal_weight=0.0))
    assert r.grasps.scores.tolist() == [0.9, 0.8, 0.7, 0.6]
    with pytest.raises(ValueError, match="max_lever"):
        SelectionConfig(max_lever=0.0)


def _antipodal_loop(crop, normals, grasps):
    """The authors' antipodal score written one grasp at a time (the reference for the vectorised rule)."""
    local, idx, count = crop
    n_local = np.einsum("kpi,kij->kpj", normals[idx], grasps.rotations)
    out = np.zeros(len(grasps))
    for k in range(len(grasps)):
        m = min(int(count[k]), idx.shape[1])
        if m < 2:
            continue
        y, ny = local[k, :m, 1], np.abs(n_local[k, :m, 1])
        ymax, ymin = y.max(), y.min()
        d = min((ymax - ymin) / 3, 0.005)
        left, right = y > ymax - d, y < ymin + d
        if left.any() and right.any():
            out[k] = ny[left].mean() * ny[right].mean()
    return out


def test_antipodal_from_crop_matches_the_per_grasp_loop():
    from regnet.geometry.rules import antipodal_from_crop

    rng = np.random.default_rng(3)
    n, P, N = 300, 40, 500
    T = np.tile(np.eye(4), (n, 1, 1))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    T[:, :3, :3] = np.stack([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                             [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                             [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]).transpose(2, 0, 1)
    grasps = GraspSet.from_poses(T, gripper=GripperConfig())
    local = rng.uniform(-0.04, 0.04, size=(n, P, 3)).astype(np.float32)
    local[::7, :, 1] = local[::7, :1, 1]  # every point at one y: a band of zero width
    idx = rng.integers(0, N, size=(n, P))
    count = rng.integers(0, 2 * P, size=n)  # some crops overflow max_points, some hold 0 or 1 point
    count[:5] = [0, 1, 2, P, 2 * P]
    normals = rng.normal(size=(N, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    got = antipodal_from_crop((local, idx, count), normals, grasps)
    want = _antipodal_loop((local, idx, count), normals, grasps)
    assert (want > 0).sum() > n // 2 and (want == 0).any()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)


def test_failed_grasps_are_dropped_but_every_object_keeps_its_best_one():
    from regnet.pipeline.postprocess import first_of_each_object, passed_or_object_has_none
    from regnet.pipeline.selection import Ranked

    g = GraspSet.from_poses(np.tile(np.eye(4), (6, 1, 1)), object_ids=np.array([1, 2, 1, 2, 3, 2]))
    ranked = Ranked(g, np.array([0.9, 0.45, 0.8, 0.4, 0.35, 0.3]),
                    np.array([True, False, False, False, False, False]))
    # object 1 has a passing grasp: its failing one goes; objects 2 and 3 have none: all theirs stay (for now)
    assert passed_or_object_has_none(ranked).tolist() == [True, True, False, True, True, True]
    # after NMS and the hand check, each of those keeps its first (best) grasp
    assert first_of_each_object(g.object_ids).tolist() == [True, True, False, False, True, False]
    assert first_of_each_object(np.zeros(0, np.int64)).tolist() == []


def test_an_object_whose_passing_grasps_all_collide_at_full_resolution_keeps_its_best_failing_one():
    from regnet.pipeline.capture import STRUCTURE
    from regnet.pipeline.postprocess import finish
    from regnet.pipeline.selection import SelectionFeatures

    G = GripperConfig()
    T = np.tile(np.eye(4), (3, 1, 1))
    T[1, :3, 3] = [0.3, 0.0, 0.0]  # object 1's failing grasp, elsewhere
    T[2, :3, 3] = [0.0, 0.5, 0.0]  # object 2's passing grasp
    gs = GraspSet.from_poses(T, scores=np.array([0.9, 0.8, 0.7]), object_ids=np.array([1, 1, 2]), gripper=G)
    palm = G.boxes()["palm"].mean(axis=0)
    full = np.array([palm, [5.0, 5.0, 5.0]])  # a structure point in grasp 0's palm at full resolution
    cap = PreparedCapture(np.eye(4), full, None, np.array([STRUCTURE, STRUCTURE]), [], np.array([STRUCTURE, STRUCTURE]))
    feats = SelectionFeatures(np.array([0.9, 0.1, 0.9]), np.zeros(3))  # grasp 1 fails the antipodal check
    cfg = PostprocessConfig(selection=SelectionConfig())
    st = {}
    out = finish(gs, cap, full, G, cfg, np.eye(4), feats, st)
    # object 1's passing grasp is rejected by the full-resolution check: its failing grasp serves it instead
    assert sorted(out.grasps.object_ids.tolist()) == [1, 2]
    np.testing.assert_allclose(out.grasps.origins[out.grasps.object_ids == 1], [[0.3, 0.0, 0.0]])
    assert st["full_resolution_rejects"] == 1 and st["objects_without_passing_grasp"] == 1
    # with every grasp kept, the same two survive, in the same order
    every = finish(gs, cap, full, G, PostprocessConfig(selection=SelectionConfig(), keep_failed=True), np.eye(4), feats, {})
    np.testing.assert_allclose(every.grasps.origins, out.grasps.origins)


def test_gravity_torque_is_the_estimated_weight_times_the_lever_over_the_torsional_capacity():
    from dataclasses import replace

    from regnet.geometry.wrench import GRAVITY
    from regnet.pipeline.selection import (SelectionConfig, SelectionFeatures, gravity_levers, gravity_torques,
                                           object_boxes, rank)

    g = GripperConfig()
    # object 1: a bar 20 x 2 cm, 2 cm tall (its observed box 8e-6 m^3); object 2: a block 16 x 8 cm, 10 cm tall
    bar = np.stack(np.meshgrid(np.linspace(0, 0.2, 41), np.linspace(-0.01, 0.01, 5), np.linspace(0, 0.02, 5)),
                   -1).reshape(-1, 3)
    block = np.stack(np.meshgrid(np.linspace(0.5, 0.66, 33), np.linspace(-0.04, 0.04, 17), np.linspace(0, 0.1, 11)),
                     -1).reshape(-1, 3)
    pts, labels = np.concatenate([bar, block]), np.r_[np.ones(len(bar), int), np.full(len(block), 2)]
    boxes = object_boxes(pts, labels, np.array([1, 2]))
    assert boxes[1][2] == pytest.approx(0.2 * 0.02 * 0.02, rel=1e-6) and boxes[2][2] == pytest.approx(0.16 * 0.08 * 0.1, rel=1e-6)
    assert boxes[2][1] == pytest.approx(0.16) and np.allclose(boxes[2][0], [0.58, 0.0, 0.05])
    down = np.array([0.0, 0.0, -1.0])

    def pose(centre, closing):
        y = np.asarray(closing, float) / np.linalg.norm(closing)
        return grasp_pose(np.asarray(centre, float) - down * g.closing_center_offset,
                          np.stack([down, y, np.cross(down, y)], axis=1))

    # each object grasped 6 cm from its centre of mass across its long side, and at its centre
    T = np.stack([pose([0.04, 0.0, 0.01], [0, 1, 0]), pose([0.1, 0.0, 0.01], [0, 1, 0]),
                  pose([0.52, 0.0, 0.05], [0, 1, 0]), pose([0.58, 0.0, 0.05], [0, 1, 0])])
    gs = GraspSet.from_poses(T, scores=[0.9, 0.8, 0.7, 0.6], object_ids=np.array([1, 1, 2, 2]), gripper=g)
    lever = gravity_levers(gs, pts, labels)
    vol = np.array([boxes[1][2], boxes[1][2], boxes[2][2], boxes[2][2]])
    want = 500.0 * vol * GRAVITY * lever / (2 * 0.005 * g.grip_force)  # the formula, written out
    got = gravity_torques(gs, pts, labels, g)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # the same 6 cm lever: the bar's torque is a small fraction of the capacity, the block's almost twice it
    assert lever[0] == pytest.approx(0.06, abs=1e-9) and lever[2] == pytest.approx(0.06, abs=1e-9)
    assert got[0] < 0.2 and 1.5 < got[2] and got[1] == pytest.approx(0.0, abs=1e-9)
    # a stronger grip resists more: the ratio falls with the grip force
    np.testing.assert_allclose(gravity_torques(gs, pts, labels, replace(g, grip_force=70.0)), got * 20.0 / 70.0, rtol=1e-9)
    # rank demotes only the block's far grasp; off by default
    feats = SelectionFeatures(np.ones(4), None, lever, got)
    r = rank(gs, feats, SelectionConfig(antipodal_weight=0.0, max_torque=1.0))
    assert r.grasps.scores.tolist() == [0.9, 0.8, 0.6, 0.7] and r.passed.tolist() == [True, True, True, False]
    assert SelectionConfig().max_torque is None
    assert rank(gs, feats, SelectionConfig(antipodal_weight=0.0)).grasps.scores.tolist() == [0.9, 0.8, 0.7, 0.6]
    with pytest.raises(ValueError, match="max_torque"):
        SelectionConfig(max_torque=-1.0)


def test_the_detector_config_switches_the_torque_check_on():
    from regnet.core.inputs import InputError
    from regnet.pipeline.config import DetectorConfig

    assert DetectorConfig().max_torque is None
    assert DetectorConfig(max_torque=3).max_torque == 3.0
    with pytest.raises(InputError, match="max_torque"):
        DetectorConfig(max_torque=0.0)
    from regnet.pipeline.detector import GraspDetector
    from regnet.pipeline.selection import SelectionConfig

    det = GraspDetector.from_pretrained(hold=False, config=DetectorConfig(max_torque=3.0))
    assert det.selection.max_torque == 3.0 and det.postprocess_config().selection.max_torque == 3.0
    assert GraspDetector.from_pretrained(hold=False).selection.max_torque is None
    own = GraspDetector.from_pretrained(hold=False, selection=SelectionConfig(max_torque=2.0))
    assert own.selection.max_torque == 2.0  # a selection given whole keeps its own check
    assert GraspDetector.from_pretrained(hold=False, config=DetectorConfig(max_torque=3.0, selection=False)).selection is None
