"""``python -m datagen.hold_labels``: physical labels of a generated dataset's grasps.

The generator labels a grasp by geometry (collision-free hand, antipodal-looking normals); whether it holds
is decided by what that label never sees. This command gives the grasps of a ``python -m datagen`` folder a
physical verdict, keyed by the dataset's seeds (scene index, grasp index of the view files), so the labels are
a compact file beside the generator's command line rather than data:

``--method sim``
    executes ``--grasps`` grasps of each scene in MuJoCo (:mod:`datagen.sim.world`, the hand, grip force and
    friction of ``benchmarks.clutter``), each from a snapshot of the settled scene that is then restored
    exactly: the same verdict the clutter benchmark gives. About 1.5-4 s per grasp on one core.
``--method analytic``
    the analytic hold test of :mod:`datagen.sim.wrench` for every labelled grasp: milliseconds per scene.

Each scene's verdicts are one line of ``labels-<i>-of-<n>.jsonl`` in ``--out``, written (and fsynced) as the
scene ends; ``--shard i/n`` takes the scenes ``i, i + n, ...`` so that shards run as separate processes or
cluster jobs and write separate files; a rerun with the same arguments resumes after the last finished scene
and gives the same lines (every draw comes from ``SeedSequence([--seed, scene index])``). ``config.json``
holds the settings and the dataset's generator settings, and refuses a rerun with other ones.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from regnet.cli import ArgumentParser, int_in, run
from regnet.core.atomic import write_text_atomic
from regnet.core.inputs import InputError, check_folder, read_json
from regnet.io.labels import shard_lines

from .writer import scene_file_name, view_file_name

__all__ = ["LabelConfig", "SceneGrasps", "build_parser", "label_scene", "main", "read_scene"]

METHODS = ("sim", "analytic")

#: A grasp is executed only when its object rests where the generator labelled it: moved less than this
#: (metres) and turned less than :data:`MAX_TURN` (radians) when the simulation's world settled.
MAX_SHIFT = 0.003
MAX_TURN = 0.05


@dataclass(frozen=True)
class LabelConfig:
    """The settings of one labelling run (written to ``config.json``)."""

    method: str = "sim"
    grasps: int = 24
    """``sim``: grasps executed per scene (drawn without replacement among those whose object did not move)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not 1 <= self.grasps <= 10000:
            raise ValueError(f"grasps must be from 1 to 10,000, got {self.grasps}")


@dataclass
class SceneGrasps:
    """One generated scene as the labels need it (world frame: table top at z = 0)."""

    index: int
    names: list[str]
    """The objects, as the generator's object set names them; ``object_id`` k is ``names[k - 1]``."""
    poses: np.ndarray
    """``(K, 4, 4)`` T_world_object."""
    table_half: tuple[float, float]
    obstacles: object
    grasp_poses: np.ndarray
    """``(G, 4, 4)`` T_world_grasp (finger-base origins)."""
    grasp_object_id: np.ndarray
    """``(G,)`` 1..K."""
    grasp_scores: np.ndarray
    """``(G,)`` the generator's antipodal scores."""


def read_scene(data: Path, index: int) -> SceneGrasps:
    """Scene ``index`` of the generator folder ``data`` (its scene file and view 0: every view of a scene
    holds the same grasps)."""
    from .layout import Obstacles

    with np.load(data / scene_file_name(index), allow_pickle=False) as z:
        sc = {k: z[k] for k in z.files}
    with np.load(data / view_file_name(index, 0), allow_pickle=False) as z:
        gp, gid, gs = (np.asarray(z[k]) for k in ("grasp_poses", "grasp_object_id", "grasp_scores"))
    th = np.asarray(sc["table_half"], np.float64).reshape(-1)
    return SceneGrasps(index, [str(n) for n in np.asarray(sc["object_names"]).reshape(-1)],
                       np.asarray(sc["object_poses"], np.float64).reshape(-1, 4, 4), (float(th[0]), float(th[-1])),
                       Obstacles.from_arrays(sc), gp.astype(np.float64).reshape(-1, 4, 4), gid.astype(np.int64).reshape(-1),
                       gs.astype(np.float64).reshape(-1))


def _turn(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angle between ``(K, 3, 3)`` rotations, radians."""
    c = (np.einsum("kij,kij->k", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def _physics(scene: SceneGrasps, objects, physics, cache: dict) -> None:
    """Fills ``cache`` (object name -> :class:`~datagen.sim.physics.ObjectPhysics`) for the scene's objects,
    decomposed as ``benchmarks.clutter`` decomposes them."""
    from .sim.physics import object_physics

    for n in scene.names:
        if n not in cache:
            cache[n] = object_physics(objects.get(n), physics, decompose=not objects.built_in,
                                      scale=objects.scale, cache_dir=objects.cache_dir)


def execute_scene(scene: SceneGrasps, objects, physics, gripper, cfg: LabelConfig, cache: dict) -> dict:
    """``--method sim`` for one scene: the settled world, then up to ``cfg.grasps`` grasps executed from its
    snapshot. Returns the scene's line (:func:`label_scene`)."""
    from .sim.world import SimWorld

    _physics(scene, objects, physics, cache)
    world = SimWorld([cache[n] for n in scene.names], scene.poses, gripper, physics, scene.table_half,
                     obstacles=scene.obstacles)
    world.settle()
    world.drop_fallen()
    after = world.object_poses()
    shift = np.linalg.norm(after[:, :3, 3] - scene.poses[:, :3, 3], axis=1)
    turn = _turn(after[:, :3, :3], scene.poses[:, :3, :3])
    still = world.active & (shift < MAX_SHIFT) & (turn < MAX_TURN)
    rng = np.random.default_rng(np.random.SeedSequence([int(cfg.seed), int(scene.index)]))
    order = rng.permutation(len(scene.grasp_poses))
    ok = still[np.clip(scene.grasp_object_id[order] - 1, 0, len(still) - 1)] & (scene.grasp_object_id[order] >= 1)
    pick = order[ok][: cfg.grasps]
    snap = world.snapshot()
    success, reason, target = [], [], []
    for g in pick:
        out = world.execute(scene.grasp_poses[g], settle=False)
        world.restore(snap)
        success.append(int(out.success))
        reason.append(out.reason or "held")
        target.append(-1 if out.target is None else int(out.target) + 1)
    return {"grasp": [int(g) for g in pick], "success": success, "reason": reason, "target": target,
            "moved": [round(float(s), 4) for s in shift], "still": [int(s) for s in still]}


def analytic_scene(scene: SceneGrasps, objects, physics, gripper, cache: dict, surfaces: dict) -> dict:
    """``--method analytic`` for one scene: :func:`datagen.sim.wrench.hold_margins` of every grasp on the
    objects where the generator labelled them."""
    from .sim.wrench import hold_margins

    _physics(scene, objects, physics, cache)
    m = hold_margins([cache[n] for n in scene.names], scene.poses, scene.grasp_poses, gripper, physics, surfaces=surfaces,
                     obstacles=scene.obstacles)
    return {"margin": [round(float(min(x, 1000.0)), 3) for x in m.margin], "reason": m.reasons(),
            "target": [int(t) for t in m.target]}


def label_scene(scene: SceneGrasps, objects, physics, gripper, cfg: LabelConfig, cache: dict,
                surfaces: dict | None = None) -> dict:
    """The JSON line of one scene: ``scene``, ``objects`` and the method's verdicts."""
    body = (execute_scene(scene, objects, physics, gripper, cfg, cache) if cfg.method == "sim"
            else analytic_scene(scene, objects, physics, gripper, cache, {} if surfaces is None else surfaces))
    return {"scene": scene.index, "objects": scene.names, "grasps": int(len(scene.grasp_poses)), **body}


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="python -m datagen.hold_labels", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a python -m datagen output folder")
    p.add_argument("--out", required=True, help="labels folder (created; a rerun with the same arguments resumes)")
    p.add_argument("--method", choices=METHODS, default="sim", help="sim: execute grasps in MuJoCo; analytic: the analytic hold test")
    p.add_argument("--grasps", type=int_in(1, 10000), default=24, help="--method sim: grasps executed per scene (default 24)")
    p.add_argument("--seed", type=int_in(0, 2**63 - 1), default=0, help="draws the executed grasps (default 0)")
    p.add_argument("--scenes", type=int_in(1, 10**7), default=None, help="label only the first N scenes (default: all)")
    p.add_argument("--shard", default="0/1", help="i/n: only the scenes whose index is i mod n (default 0/1)")
    p.add_argument("--no-progress", action="store_true")
    return p


def _main(args) -> int:
    from .__main__ import parse_shard

    try:
        shard_i, shard_n = parse_shard(args.shard)
    except ValueError as e:
        raise InputError(f"--shard: {e}") from None
    data, out = Path(args.data), Path(args.out)
    check_folder(data, "--data")
    manifest = read_json(data / "manifest.json", "--data", what="generator manifest")
    if not isinstance(manifest, dict) or not isinstance(manifest.get("objects"), dict) or "scenes" not in manifest:
        raise InputError(f"--data {data}: manifest.json is not a generator manifest")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    cfg = LabelConfig(args.method, args.grasps, args.seed)

    from regnet.geometry import GripperConfig

    from .objects import ObjectError, make_object_set
    from .sim.physics import PhysicsConfig

    try:
        gripper = GripperConfig.from_dict(manifest["gripper"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"--data {data}: manifest.json has no valid gripper ({e})") from None
    physics = PhysicsConfig()
    spec = manifest["objects"]
    try:
        objects = make_object_set(str(spec.get("kind")), float(spec.get("scale", 1.0)))
    except ObjectError as e:
        raise InputError(f"--data {data}: {e}") from None
    n_scenes = int(manifest["scenes"]) if args.scenes is None else min(args.scenes, int(manifest["scenes"]))
    run_cfg = {"labels": cfg.__dict__, "physics": physics.to_dict(), "gripper": gripper.to_dict(),
               "data": {k: manifest.get(k) for k in ("generator_version", "seed", "seeding", "config", "objects")}}
    run_cfg = json.loads(json.dumps(run_cfg))
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    if cfg_path.exists():
        old = read_json(cfg_path, "--out", what="labels configuration")
        if old != run_cfg:
            raise InputError(f"--out {out}: holds labels with other settings ({cfg_path}); use another folder")
    else:
        write_text_atomic(cfg_path, json.dumps(run_cfg, indent=1), "--out")
    log = out / f"labels-{shard_i}-of-{shard_n}.jsonl"
    kept = list(shard_lines(log))
    if log.is_file() and log.read_text() != "".join(json.dumps(d) + "\n" for d in kept):
        # a line cut by an interruption: keep the finished scenes' lines only (temp file, then rename)
        write_text_atomic(log, "".join(json.dumps(d) + "\n" for d in kept), "--out")
    done = {d["scene"] for d in kept}
    todo = [i for i in range(shard_i, n_scenes, shard_n) if i not in done and (data / scene_file_name(i)).is_file()]
    from tqdm import tqdm

    bar = tqdm(total=len(todo), disable=args.no_progress, unit="scene", file=sys.stderr)
    cache: dict = {}
    surfaces: dict = {}
    held = tried = 0
    with open(log, "a") as fh:
        for i in todo:
            line = label_scene(read_scene(data, i), objects, physics, gripper, cfg, cache, surfaces)
            fh.write(json.dumps(line) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            if cfg.method == "sim":
                held, tried = held + sum(line["success"]), tried + len(line["success"])
                bar.set_postfix(held=f"{held}/{tried}")
            bar.update(1)
    bar.close()
    return 0


def main(argv=None) -> int:
    return run(build_parser(), argv, _main, interrupted="finished scenes are kept, run the same command again to resume")


if __name__ == "__main__":
    sys.exit(main())
