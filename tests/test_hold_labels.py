"""Physical labels: the analytic hold test (datagen.sim.wrench) against hand-computed wrenches, the labels
command (datagen.hold_labels: executed and analytic, shards, resume, bad input) and the agreement figures
(benchmarks.label_agreement) against brute-force definitions."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from conftest import grasp

pytest.importorskip("mujoco")
trimesh = pytest.importorskip("trimesh")

from benchmarks.label_agreement import agreement, fit_logistic, object_fold  # noqa: E402
from regnet.eval.protocol import roc_auc  # noqa: E402
from datagen.hold_labels import main as labels_main  # noqa: E402
from regnet.io.labels import hold_label_lines as load_labels  # noqa: E402
from datagen.sim.physics import ObjectPhysics, PhysicsConfig  # noqa: E402
from datagen.sim.wrench import GRAVITY, HOLD_REASONS, WrenchConfig, hold_margins, object_surface  # noqa: E402
from regnet.geometry import GripperConfig  # noqa: E402

G = GripperConfig()
CFG = PhysicsConfig()
FINE = WrenchConfig(spacing=0.0005, max_samples=400000)  # dense samples: patch centres within 0.1 mm


def box(name: str, size, mass: float) -> ObjectPhysics:
    m = trimesh.creation.box(extents=size)
    return ObjectPhysics(name, ((np.asarray(m.vertices, float), np.asarray(m.faces, np.int32)),), (float(m.volume),), mass, "test")


def pose(xyz) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = xyz
    return T


def test_surface_samples_lie_on_the_parts_with_outward_normals_and_the_volume_weighted_centre() -> None:
    a, b = trimesh.creation.box(extents=(0.02, 0.02, 0.02)), trimesh.creation.box(extents=(0.04, 0.02, 0.02))
    b.apply_translation([0.03, 0.0, 0.0])
    ob = ObjectPhysics("two", ((a.vertices, a.faces.astype(np.int32)), (b.vertices, b.faces.astype(np.int32))),
                       (a.volume, b.volume), 0.1, "test")
    p, n, com = object_surface(ob, 0.002, 20000)
    in_a = np.all(np.abs(p) <= 0.01 + 1e-9, axis=1)
    in_b = np.all(np.abs(p - [0.03, 0, 0]) <= [0.02 + 1e-9, 0.01 + 1e-9, 0.01 + 1e-9], axis=1)
    assert np.all(in_a | in_b)
    # on a face of its box, the normal is that face's outward axis
    for c, h, sel in (([0, 0, 0], [0.01, 0.01, 0.01], in_a & ~in_b), ([0.03, 0, 0], [0.02, 0.01, 0.01], in_b & ~in_a)):
        q = p[sel] - c
        axis = np.argmax(np.abs(q) / h, axis=1)
        want = np.zeros_like(q)
        want[np.arange(len(q)), axis] = np.sign(q[np.arange(len(q)), axis])
        assert np.allclose(n[sel], want, atol=1e-9)
    # mass spread by volume: (8 * 0 + 16 * 0.03) / 24
    assert np.allclose(com, [0.02, 0.0, 0.0], atol=1e-12)
    # area-uniform: b's 40 cm^2 and a's 4 cm^2 face at x = 1 cm (inside b's box test) of 64 cm^2 in all
    assert abs(in_b.mean() - 44 / 64) < 0.04


def test_top_grasp_through_the_centre_carries_2_mu_f_over_its_weight() -> None:
    ob = box("b", (0.04, 0.04, 0.04), 0.1)
    T = grasp([0, 0, -1], [0, 1, 0], [0, 0, 0.07])  # finger base 3 cm above the box's top: 3 cm of fingers on it
    m = hold_margins([ob], pose([0, 0, 0.02])[None], T[None], G, CFG, FINE)
    assert HOLD_REASONS[m.reason[0]] == "holds" and m.target[0] == 1
    # the weight along the approach, shared by both contacts' friction (the sampled patches' centres are
    # off the centre of mass by a fraction of a millimetre: a small torque)
    assert m.margin[0] == pytest.approx(2 * CFG.friction * G.grip_force / (0.1 * GRAVITY), rel=2e-3)
    # the patches span z 1-4 cm, so their centres sit 5 mm above the centre of mass (along the weight: no torque)
    assert m.width[0] == pytest.approx(0.04, abs=1e-3) and m.lever[0] == pytest.approx(0.005, abs=1e-3)


@pytest.mark.parametrize("length", [0.06, 0.10, 0.14])
def test_side_grasp_off_the_centre_of_mass_pays_torsion(length: float) -> None:
    # a bar along x grasped from its end (horizontal approach along +x, closing along y, the palm 1 mm off
    # the end face): the longer the bar, the farther its weight hangs beyond the contacts along the approach,
    # a torque about the closing axis that only torsional friction resists
    ob = box("b", (length, 0.04, 0.04), 0.5)
    o = -0.5 * length - 0.001
    T = grasp([1, 0, 0], [0, 1, 0], [o, 0.0, 0.02])
    m = hold_margins([ob], pose([0, 0, 0.02])[None], T[None], G, CFG, FINE)
    L = -0.5 * (-0.5 * length + o + G.depth)  # the centre of mass (x = 0) beyond the patches' centre
    w = 0.5 * GRAVITY
    use = np.hypot(0.5 * w / CFG.friction, 0.5 * L * w / CFG.torsional_friction) / G.grip_force
    # (the patch centre is a mean of random surface samples: within a millimetre of the true one)
    assert m.margin[0] == pytest.approx(1.0 / use, rel=4e-2)
    assert m.lever[0] == pytest.approx(L, abs=1.5e-3)
    assert (m.margin[0] > 1.0) == (HOLD_REASONS[m.reason[0]] == "holds")


def test_failures_of_the_sweep_the_close_and_the_contacts() -> None:
    ob = box("b", (0.04, 0.04, 0.04), 0.1)
    top = grasp([0, 0, -1], [0, 1, 0], [0, 0, 0.07])
    # nothing between the fingers
    m = hold_margins([ob], pose([0.3, 0, 0.02])[None], top[None], G, CFG)
    assert HOLD_REASONS[m.reason[0]] == "empty" and m.margin[0] == 0
    # a second box beside the first inside the closing area: each finger meets another object
    a, b = box("a", (0.02, 0.02, 0.04), 0.05), box("c", (0.02, 0.02, 0.04), 0.05)
    m = hold_margins([a, b], np.stack([pose([0, 0.015, 0.02]), pose([0, -0.015, 0.02])]), top[None], G, CFG)
    assert HOLD_REASONS[m.reason[0]] == "two objects"
    # an object above the palm on the approach path (within the 5 cm the hand travels)
    blocker = box("k", (0.02, 0.1, 0.004), 0.05)
    m = hold_margins([ob, blocker], np.stack([pose([0, 0, 0.02]), pose([0, 0, 0.16])]), top[None], G, CFG)
    assert HOLD_REASONS[m.reason[0]] == "approach collision"
    m = hold_margins([ob, blocker], np.stack([pose([0, 0, 0.02]), pose([0, 0, 0.2])]), top[None], G, CFG)
    assert HOLD_REASONS[m.reason[0]] == "holds"  # 4 cm higher, beyond the sweep


def test_a_steep_wedge_at_the_fingertips_is_squeezed_out() -> None:
    # a prism whose width along y grows towards the fingertips (towards -z, the approach) and beyond them: the
    # fingers touch it with their tips on faces tilted 60 degrees from the closing axis, beyond the friction
    # angle (45 degrees), or 20 degrees, within it
    def wedge(half_angle_deg: float) -> ObjectPhysics:
        t = np.tan(np.radians(half_angle_deg))
        h = 0.02
        prof = np.array([[0.0, 0.0], [h * t, -h], [-h * t, -h]])  # (y, z): apex up
        v = np.array([[x, y, z] for x in (-0.02, 0.02) for y, z in prof])
        hull = trimesh.convex.convex_hull(v)
        return ObjectPhysics("w", ((np.asarray(hull.vertices), np.asarray(hull.faces, np.int32)),), (float(hull.volume),), 0.05, "test")

    # fingertips at z = 0.02, halfway down the wedge (z 0.01 to 0.03): they meet its faces (tilted by the half angle from the
    # closing axis) with their edge
    T = grasp([0, 0, -1], [0, 1, 0], [0, 0, 0.08])
    steep = hold_margins([wedge(60.0)], pose([0, 0, 0.03])[None], T[None], G, CFG)
    gentle = hold_margins([wedge(20.0)], pose([0, 0, 0.03])[None], T[None], G, CFG)
    assert HOLD_REASONS[steep.reason[0]] == "squeezed out" and steep.margin[0] == 0
    assert HOLD_REASONS[gentle.reason[0]] == "holds"


def test_auc_and_logistic_against_their_definitions() -> None:
    rng = np.random.default_rng(0)
    s = np.round(rng.normal(size=60), 1)  # ties
    y = rng.random(60) < 1 / (1 + np.exp(-2 * s))
    pairs = [(a, b) for a, b in itertools.product(s[y], s[~y])]
    brute = np.mean([1.0 if a > b else 0.5 if a == b else 0.0 for a, b in pairs])
    assert roc_auc(s, y) == pytest.approx(brute, abs=1e-12)
    assert np.isnan(roc_auc(s, np.ones(60, bool)))
    x = rng.normal(size=20000)
    y = rng.random(20000) < 1 / (1 + np.exp(-(0.5 + 2.0 * x)))
    a, b = fit_logistic(x, y.astype(float))
    assert a == pytest.approx(0.5, abs=0.08) and b == pytest.approx(2.0, abs=0.1)
    assert object_fold("013_apple", 5) == object_fold("013_apple", 5) and 0 <= object_fold("x", 3) < 3


def test_agreement_folds_keep_every_object_in_one_fold() -> None:
    rng = np.random.default_rng(1)
    names = np.array([f"obj{k}" for k in range(12)])
    obj = names[rng.integers(0, 12, 600)]
    margin = np.exp(rng.normal(size=600))
    held = rng.random(600) < 1 / (1 + np.exp(-3 * np.log(margin)))
    rows = {"held": held, "object": obj, "margin": margin, "antipodal": rng.random(600), "verdict": np.where(margin > 1, "holds", "slips"),
            "reason": np.where(held, "held", "slipped during lift"), "dataset": np.array(["d"] * 600)}
    s = agreement(rows, 4)
    assert sum(f["grasps"] for f in s["per_fold"]) == 600
    assert sum(f["objects"] for f in s["per_fold"]) == 12  # no object in two folds
    assert s["auc_analytic"]["pooled"] == pytest.approx(roc_auc(np.log(margin), held), abs=1e-3)
    assert s["auc_analytic"]["pooled"] > 0.75 > s["auc_antipodal"]["pooled"]
    assert sum(r["n"] for r in s["reliability_calibrated"]) == 600


@pytest.mark.slow
def test_labels_command_executes_resumes_shards_and_refuses(procedural_views, tmp_path, capsys) -> None:
    data = procedural_views(1, 0)
    out = tmp_path / "sim"
    args = ["--data", str(data), "--out", str(out), "--method", "sim", "--grasps", "3", "--no-progress"]
    assert labels_main(args + ["--shard", "0/2"]) == 0
    assert labels_main(args + ["--shard", "1/2"]) == 0
    lab = load_labels(out)
    assert sorted(lab) == [0, 1]
    for d in lab.values():
        assert len(d["grasp"]) == len(d["success"]) == len(d["reason"]) <= 3
        assert all(r == "held" if s else r != "held" for s, r in zip(d["success"], d["reason"]))
        assert len(set(d["grasp"])) == len(d["grasp"]) and all(0 <= g < d["grasps"] for g in d["grasp"])
    before = (out / "labels-0-of-2.jsonl").read_text()
    # a line cut by an interruption is run again, and gives the same line
    lines = before.splitlines()
    (out / "labels-0-of-2.jsonl").write_text(lines[0][: len(lines[0]) // 2])
    assert labels_main(args + ["--shard", "0/2"]) == 0
    assert load_labels(out)[0] == json.loads(lines[0])
    # other settings in the same folder, a missing folder, a bad shard: one line, exit 2
    capsys.readouterr()
    assert labels_main(["--data", str(data), "--out", str(out), "--method", "sim", "--grasps", "4", "--no-progress"]) == 2
    assert "other settings" in capsys.readouterr().err
    assert labels_main(["--data", str(tmp_path / "none"), "--out", str(tmp_path / "x")]) == 2
    assert labels_main(["--data", str(data), "--out", str(tmp_path / "y"), "--shard", "3/2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--data" in err[0] and "--shard" in err[1]
    # the analytic labels of the same scenes: one verdict per grasp
    an = tmp_path / "an"
    assert labels_main(["--data", str(data), "--out", str(an), "--method", "analytic", "--no-progress"]) == 0
    for i, d in load_labels(an).items():
        assert len(d["margin"]) == len(d["reason"]) == d["grasps"] == lab[i]["grasps"]
        assert all(r in HOLD_REASONS for r in d["reason"])
        assert all((m > 1.0) == (r == "holds") for m, r in zip(d["margin"], d["reason"]))


@pytest.mark.slow
def test_training_targets_are_the_grasps_that_hold(procedural_views, tmp_path, capsys) -> None:
    from regnet.core.inputs import InputError
    from regnet.io.views import hold_targets, read_hold_labels, view_files
    from regnet.model.dataset import ViewDataset
    from regnet.model.training import TrainConfig, hold_labels

    data = procedural_views(1, 0)
    an = tmp_path / "an"
    assert labels_main(["--data", str(data), "--out", str(an), "--method", "analytic", "--no-progress"]) == 0
    margins = read_hold_labels(an, data)
    keep, score = hold_targets(margins[0])
    assert 0 < keep.sum() < len(keep)  # some grasps of the procedural scene carry their object, some do not
    assert np.all(score[keep] > 0) and np.all(score[keep] < 1) and np.all(score[~keep] == 0)
    cfg = TrainConfig(data=(str(data),), out=str(tmp_path / "run"), hold_labels=(str(an),))
    files = view_files(data)
    ds = ViewDataset(data, 512, G, files=files, hold=hold_labels(cfg, files))
    plain = ViewDataset(data, 512, G, files=files)
    _, _, t = ds[0]
    _, _, t0 = plain[0]
    assert t.scores.shape[0] == int(keep.sum()) < t0.scores.shape[0]
    assert np.allclose(t.scores.numpy(), score[keep])
    assert np.allclose(t.closing_centers.numpy(), t0.closing_centers.numpy()[keep])
    # hold_target "score": every labelled grasp stays in G (the RN's y is the geometric one), scored by holding
    sc = ViewDataset(data, 512, G, files=files, hold=hold_labels(cfg, files), hold_target="score")
    _, _, ts = sc[0]
    assert np.allclose(ts.closing_centers.numpy(), t0.closing_centers.numpy())
    assert np.allclose(ts.scores.numpy(), score) and not np.allclose(ts.scores.numpy(), t0.scores.numpy())
    with pytest.raises(InputError, match="--hold-target score: .*give --hold-labels"):
        TrainConfig(data=(str(data),), out="x", hold_target="score")  # without --hold-labels it would change nothing
    # refused: a count that does not match --data, executed labels, labels of another dataset
    with pytest.raises(InputError, match="hold_labels|hold-labels"):
        TrainConfig(data=(str(data),), out="x", hold_labels=(str(an), str(an)))
    sim = tmp_path / "sim"
    assert labels_main(["--data", str(data), "--out", str(sim), "--method", "sim", "--grasps", "1", "--scenes", "1", "--no-progress"]) == 0
    with pytest.raises(InputError, match="not analytic"):
        read_hold_labels(sim, data)
    other = procedural_views(1, 1)
    with pytest.raises(InputError, match="another dataset"):
        read_hold_labels(an, other)
    # and a training step of regnet.train on them: the labels folder is recorded in the checkpoint
    from regnet.model.checkpoint import load_checkpoint
    from regnet.train import main as train_main

    run = tmp_path / "run"
    assert train_main(["--data", str(data), "--hold-labels", str(an), "--out", str(run), "--epochs", "1", "--max-steps", "1",
                       "--preset", "small", "--points", "2048", "--batch-size", "2", "--quiet", "--no-augment"]) == 0
    _, meta = load_checkpoint(run / "last.pt")
    assert meta["train_config"]["hold_labels"] == [str(an)] and meta["train_config"]["hold_target"] == "set"
    run2 = tmp_path / "run2"
    assert train_main(["--data", str(data), "--hold-labels", str(an), "--hold-target", "score", "--out", str(run2),
                       "--epochs", "1", "--max-steps", "1", "--preset", "small", "--points", "2048", "--batch-size", "2",
                       "--quiet", "--no-augment"]) == 0
    assert load_checkpoint(run2 / "last.pt")[1]["train_config"]["hold_target"] == "score"


def test_the_swept_hand_stays_out_of_walls_and_the_table() -> None:
    from datagen.layout import BOX, Obstacles

    ob = box("b", (0.04, 0.04, 0.04), 0.1)
    top = grasp([0, 0, -1], [0, 1, 0], [0, 0, 0.07])
    # a wall 1 cm beside the left finger's path (its outer face is at y = 5 cm) and one across it
    for y, verdict in ((0.065, "holds"), (0.045, "approach collision")):
        T = pose([0, y, 0.1])
        wall = Obstacles(np.array([BOX], np.int8), np.array([[0.2, 0.01, 0.2]]), T[None], np.array([-1], np.int16), np.zeros((1, 3)))
        m = hold_margins([ob], pose([0, 0, 0.02])[None], top[None], G, CFG, obstacles=wall)
        assert HOLD_REASONS[m.reason[0]] == verdict
    # a side grasp whose finger slab would sweep 2 mm below the table top
    low = grasp([1, 0, 0], [0, 0, 1], [-0.021, 0.0, 0.002])  # the closing axis vertical: the lower finger under the table
    assert HOLD_REASONS[hold_margins([ob], pose([0, 0, 0.02])[None], low[None], G, CFG).reason[0]] == "approach collision"
    assert HOLD_REASONS[hold_margins([ob], pose([0, 0, 0.02])[None], low[None], G, CFG, table_z=None).reason[0]] != "approach collision"
